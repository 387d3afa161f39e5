//! `blindswitch reproduce --quick`: the whole chain (collect, dataset, cue probe, autoencoders,
//! four variants, evaluation, table, document, figures) at small size, killed in the middle,
//! resumed, and run once more with nothing to do.

#![allow(clippy::unwrap_used, clippy::expect_used, reason = "tests: a panic is the failure report")]
#![allow(clippy::disallowed_methods, reason = "tests wait for real processes in wall time")]

use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::Duration;

use blindswitch_integration::{signal, wait_for, TestRig};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The summary's rows: (stage, what happened).
fn summary(stdout: &str) -> Vec<(String, String)> {
    let start = stdout.lines().position(|l| l.starts_with("stage ")).expect("the summary");
    stdout
        .lines()
        .skip(start + 1)
        .take_while(|l| !l.starts_with("wall time"))
        .map(|l| {
            let mut parts = l.split_whitespace();
            (parts.next().unwrap().to_owned(), parts.next().unwrap_or("").to_owned())
        })
        .collect()
}

#[test]
fn the_quick_chain_resumes_after_a_kill_and_then_has_nothing_left_to_do() {
    // Its own rig profile: the collection's and the evaluation's hubs on a free port.
    let rig = TestRig::new("it-repro", 200);
    let out = rig.dir.path().join("quick");
    let out_arg = out.to_str().unwrap();
    let args = ["reproduce", "--quick", "--out", out_arg];

    // Killed once the autoencoders are trained: the stages before are kept, the one running
    // is stopped cleanly.
    let first = rig.command(&args).current_dir(repo()).stdout(Stdio::piped()).spawn().unwrap();
    let stamp = out.join("stages/autoencoders.json");
    assert!(wait_for(Duration::from_secs(240), || stamp.exists().then_some(())).is_some(), "no autoencoders");
    std::thread::sleep(Duration::from_millis(300));
    signal(first.id(), "TERM");
    let stopped = first.wait_with_output().unwrap();
    let text = String::from_utf8_lossy(&stopped.stdout);
    assert!(!stopped.status.success(), "a stopped run exits non-zero: {text}");
    let rows = summary(&text);
    for stage in ["collect", "dataset", "cues", "autoencoders"] {
        assert!(rows.contains(&(stage.to_owned(), "ran".to_owned())), "{stage}: {text}");
    }
    assert!(rows.iter().any(|(_, what)| what == "waiting"), "{text}");

    // The same command goes on where it stopped and finishes.
    let resumed = rig.command(&args).current_dir(repo()).output().unwrap();
    let text = String::from_utf8_lossy(&resumed.stdout);
    assert!(resumed.status.success(), "{text}{}", String::from_utf8_lossy(&resumed.stderr));
    let rows = summary(&text);
    assert_eq!(rows.len(), 13, "{text}");
    for (stage, what) in &rows {
        let before = ["collect", "dataset", "cues", "autoencoders"].contains(&stage.as_str());
        assert_eq!(what, if before { "skipped" } else { "ran" }, "{stage}: {text}");
    }
    let table = std::fs::read_to_string(out.join("table.txt")).unwrap();
    for variant in ["variant-i ", "variant-ii ", "variant-iii ", "variant-iv "] {
        assert!(table.contains(variant), "{table}");
    }
    assert!(std::fs::read_to_string(out.join("results.md")).unwrap().contains("Table I"));
    for png in ["cues.png", "attention.png", "pca.png"] {
        let bytes = std::fs::read(out.join("figures").join(png)).unwrap();
        assert!(bytes.starts_with(b"\x89PNG"), "{png}");
    }
    let trials: Vec<serde_json::Value> = serde_json::from_str(
        rig.run(&["results", "--db", out.join("results.sqlite").to_str().unwrap(), "--json"]).trim(),
    )
    .unwrap();
    assert_eq!(trials.len(), 8, "two quick trials for each of four variants: {trials:?}");

    // Nothing changed: nothing runs.
    let again = rig.command(&args).current_dir(repo()).output().unwrap();
    let text = String::from_utf8_lossy(&again.stdout);
    assert!(again.status.success(), "{text}");
    assert!(summary(&text).iter().all(|(_, what)| what == "skipped"), "{text}");
    assert_eq!(std::fs::read_to_string(out.join("table.txt")).unwrap(), table);

    // A stage named by --force runs again, and only it: its inputs are the same, so what
    // follows it keeps its stamp.
    let forced = rig
        .command(&["reproduce", "--quick", "--out", out_arg, "--force", "variant-iii"])
        .current_dir(repo())
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&forced.stdout);
    let ran: Vec<_> = summary(&text).into_iter().filter(|(_, w)| w == "ran").map(|(s, _)| s).collect();
    assert_eq!(ran, ["variant-iii"], "{text}");
    let bad =
        rig.command(&["reproduce", "--quick", "--out", out_arg, "--force", "variant-v"]).output().unwrap();
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("variant-v: no such stage"));
}
