#!/usr/bin/env python3
"""Drive `blindswitch dashboard` in a real headless Chromium (Playwright on the system's
Chromium): the live view's trial time must advance during a trial, Table I must show the
counts the supervisor stored once `expected` trials are stored, the trials list and a trial
page must load. Prints one JSON object (what the page showed) on stdout; saves screenshots.

usage: dashboard.py URL EXPECTED_TRIALS SCREENSHOT_DIR
"""
import json
import os
import re
import shutil
import sys
import time

from playwright.sync_api import sync_playwright


def chromium():
    for name in ("chromium-headless-shell", "chromium"):
        path = shutil.which(name)
        if path:
            return path
    sys.exit("dashboard.py: no chromium on PATH (scripts/install-test-tools.sh installs Debian's)")


def seconds(text):
    m = re.match(r"\s*([0-9.]+) s", text or "")
    return float(m.group(1)) if m else None


def main():
    url, expected, shots = sys.argv[1], int(sys.argv[2]), sys.argv[3]
    os.makedirs(shots, exist_ok=True)
    seen = {"errors": []}
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium(), args=["--no-sandbox"])
        page = browser.new_page(viewport={"width": 1400, "height": 1100})
        page.on("pageerror", lambda e: seen["errors"].append(str(e)))
        page.on("console", lambda m: m.type == "error" and seen["errors"].append(m.text))
        page.goto(url)

        # The live view: two readings of the trial clock in the same trial, the second later.
        first = None
        deadline = time.time() + 60
        while time.time() < deadline:
            trial = page.text_content("#trial-id")
            t = seconds(page.text_content("#trial-time"))
            if t is not None:
                if first is None or first[0] != trial or t < first[1]:
                    first = (trial, t)
                elif t > first[1]:
                    seen["live"] = {"trial": trial, "time_s": [first[1], t]}
                    break
            time.sleep(0.1)
        page.screenshot(path=os.path.join(shots, "dashboard-live.png"), full_page=True)

        # Table I once every trial is stored.
        deadline = time.time() + 240
        while time.time() < deadline:
            note = page.text_content("#table-note") or ""
            m = re.search(r"(\d+) trials? stored", note)
            if m and int(m.group(1)) >= expected:
                break
            time.sleep(0.25)
        seen["table_note"] = page.text_content("#table-note")
        seen["table"] = page.eval_on_selector_all(
            "#table1 tbody tr", "rows => rows.map(r => JSON.parse(r.dataset.counts))"
        )
        page.screenshot(path=os.path.join(shots, "dashboard-results.png"), full_page=True)

        # The trials list and the page of its first trial.
        page.goto(url + "#/trials")
        page.wait_for_selector("#trials tbody tr a", timeout=20000)
        seen["trials_listed"] = page.locator("#trials tbody tr").count()
        page.click("#trials tbody tr a")
        page.wait_for_function("document.querySelector('#one-facts').children.length > 0", timeout=20000)
        page.wait_for_function("document.querySelector('#one-joints').dataset.drawn === '1'", timeout=20000)
        seen["trial_page"] = {
            "title": page.text_content("#one-title"),
            "facts": page.text_content("#one-facts"),
            "mcap": page.get_attribute("#one-mcap", "href"),
        }
        page.screenshot(path=os.path.join(shots, "dashboard-trial.png"), full_page=True)
        browser.close()
    print(json.dumps(seen))


if __name__ == "__main__":
    main()
