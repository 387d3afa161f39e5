//! The web dashboard in a real headless Chromium: while a smoke evaluation runs through
//! separate service processes, the page's live trial clock advances, and once the trials are
//! stored its Table I shows the counts the supervisor stored, its trial list and a trial page
//! load. The browser is Debian's Chromium driven by Playwright (`tests/browser/dashboard.py`,
//! installed by scripts/install-test-tools.sh); the screenshots are kept under
//! target/tmp/dashboard/.
#![allow(clippy::unwrap_used, clippy::expect_used, reason = "test helpers: a panic is the failure report")]

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use blindswitch_integration::{shipped_model, TestRig};

const SECOND: Duration = Duration::from_secs(1);

#[test]
fn the_dashboard_in_chromium_shows_the_live_trial_and_the_stored_table() {
    let rig = TestRig::new("it-dashboard", 200);
    let _services = rig.start_loop(&shipped_model("variant-i"));
    let dashboard = rig.spawn(&["dashboard", "--http", "127.0.0.1:0"]);
    let line = dashboard
        .line_where(20 * SECOND, |l| l.starts_with("dashboard of rig it-dashboard on "))
        .expect("the dashboard prints its address");
    let url = line.rsplit(' ').next().unwrap().to_owned();

    // Three trials of a smoke evaluation, asked of the running supervisor.
    let trials = [("trained-a", 0.0), ("untrained-e", 0.0), ("trained-a", 0.0225)];
    let protocol = rig.protocol("dash", &trials, 90.0);
    let db = rig.dir.path().join("results.sqlite");
    let mut eval = rig
        .command(&[
            "eval",
            "--external",
            "--protocol",
            protocol.to_str().unwrap(),
            "--db",
            db.to_str().unwrap(),
        ])
        .stdout(Stdio::null())
        .spawn()
        .unwrap();

    let shots = Path::new(env!("CARGO_TARGET_TMPDIR")).join("dashboard");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("browser").join("dashboard.py");
    let out = Command::new("python3")
        .arg(&script)
        .arg(&url)
        .arg(trials.len().to_string())
        .arg(&shots)
        .stderr(Stdio::inherit())
        .output()
        .expect("run tests/browser/dashboard.py");
    assert!(eval.wait().unwrap().success(), "the evaluation failed");
    assert!(out.status.success(), "the browser script failed: {}", out.status);
    let seen: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    eprintln!("the page showed: {seen}\nscreenshots in {}", shots.display());

    assert_eq!(seen["errors"], serde_json::json!([]), "the page raised errors");
    let live = &seen["live"]["time_s"];
    assert!(
        live[1].as_f64().unwrap() > live[0].as_f64().unwrap(),
        "the live trial time did not advance: {seen}"
    );

    // Table I on the page: the counts the supervisor stored, per set.
    let rows: Vec<serde_json::Value> =
        serde_json::from_str(rig.run(&["results", "--json", "--db", db.to_str().unwrap()]).trim()).unwrap();
    assert_eq!(rows.len(), trials.len(), "{rows:?}");
    assert_eq!(seen["table_note"], format!("{} trials stored", trials.len()));
    let table = seen["table"].as_array().unwrap();
    assert_eq!(table.len(), 1, "one model, one row: {table:?}");
    let count = |set: &str, f: &dyn Fn(&str) -> bool| {
        let of_set: Vec<_> = rows.iter().filter(|r| r["object_set"] == set).collect();
        format!("{}/{}", of_set.iter().filter(|r| f(r["outcome"].as_str().unwrap())).count(), of_set.len())
    };
    // The page's row: trained complete, trained opened, untrained complete, untrained opened.
    let expected = [
        count("trained", &|o| o == "complete"),
        count("trained", &|o| o == "complete" || o == "partial"),
        count("untrained", &|o| o == "complete"),
        count("untrained", &|o| o == "complete" || o == "partial"),
    ];
    assert_eq!(table[0], serde_json::json!(expected), "{seen}");

    assert_eq!(seen["trials_listed"], trials.len());
    let page = &seen["trial_page"];
    assert!(page["title"].as_str().unwrap().starts_with("Trial "), "{page}");
    assert!(page["facts"].as_str().unwrap().contains("reason"), "{page}");
    assert!(page["mcap"].as_str().unwrap().ends_with("/recording.mcap"), "{page}");
    for name in ["dashboard-live.png", "dashboard-results.png", "dashboard-trial.png"] {
        assert!(shots.join(name).metadata().unwrap().len() > 10_000, "{name} is a picture");
    }
    drop(dashboard);
}
