//! The Python package (`python/`) on the real bus: its own tests, a client that reads the hand
//! and commands it on an open and a secured bus, and its policy host in closed loop, checked
//! tick by tick against the Rust policy on a recorded trial and run through a protocol.
//!
//! The package is installed by `scripts/install-python.sh` (`make test` runs it) into the
//! virtual environment `target/python`, from `pip install ./python` like a user's.

#![allow(clippy::unwrap_used, clippy::expect_used, reason = "tests: a panic is the failure report")]
#![allow(clippy::disallowed_methods, reason = "tests wait for real processes in wall time")]

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use blindswitch_integration::{blindswitch_bin, shipped_model, wait_for, Proc, TestRig};

const SECOND: Duration = Duration::from_secs(1);

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The virtual environment's Python, with the package installed.
fn python() -> Command {
    let bin = repo().join("target/python/bin/python");
    assert!(
        bin.exists(),
        "{} is missing: run scripts/install-python.sh (make test does) before the tests",
        bin.display()
    );
    let mut cmd = Command::new(bin);
    cmd.env("BLINDSWITCH_BIN", blindswitch_bin()).env_remove("BS_TLS_DIR").stdin(Stdio::null());
    cmd
}

fn spawn_python(args: &[&str]) -> Proc {
    let mut child = python().args(args).stdout(Stdio::piped()).stderr(Stdio::inherit()).spawn().unwrap();
    let stdout = child.stdout.take().unwrap();
    Proc::from_child(child, stdout)
}

/// The Python policy host with the shipped variant I on `rig`, with `extra` arguments.
fn spawn_host(rig: &TestRig, extra: &[&str]) -> Proc {
    let model = shipped_model("variant-i");
    let mut args = vec!["-m", "blindswitch.policy_host", "--model", model.to_str().unwrap()];
    args.extend(["--connect", &rig.hub, "--rig-id", &rig.id]);
    args.extend(extra);
    spawn_python(&args)
}

fn stats(rig: &TestRig, service: &str) -> serde_json::Value {
    rig.live_services().into_iter().find(|(n, _)| n == service).map(|(_, s)| s).unwrap_or_default()
}

fn received(rig: &TestRig, service: &str) -> u64 {
    stats(rig, service)["received"].as_u64().unwrap_or(0)
}

#[test]
fn the_python_package_s_own_tests_pass() {
    let out = python()
        .args(["-m", "unittest", "discover", "-v", "-s"])
        .arg(repo().join("python/tests"))
        .current_dir(repo().join("python/tests"))
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{text}");
    assert!(text.contains("OK") && !text.contains("skipped"), "{text}");
}

/// Runs `python/examples/hand_io.py` on `rig` with the extra arguments; its stdout lines.
fn hand_io(rig: &TestRig, extra: &[&str]) -> (bool, Vec<serde_json::Value>) {
    let mut cmd = python();
    cmd.arg(repo().join("python/examples/hand_io.py"))
        .args(["--connect", &rig.hub, "--rig-id", &rig.id, "--count", "3", "--commands", "25"])
        .args(extra);
    let out = cmd.stderr(Stdio::inherit()).output().unwrap();
    let lines = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{l}: {e}")))
        .collect();
    (out.status.success(), lines)
}

fn check_states(rig: &TestRig, lines: &[serde_json::Value]) {
    assert_eq!(lines.len(), 4, "three states and the count: {lines:?}");
    let stamps: Vec<u64> = lines[..3].iter().map(|l| l["stamp_ns"].as_u64().unwrap()).collect();
    for (pair, l) in stamps.windows(2).zip(&lines[1..]) {
        assert_eq!(pair[1] - pair[0], 10_000_000, "100 Hz states, decoded: {l}");
    }
    for l in &lines[..3] {
        assert_eq!(l["source"], format!("{}/world", rig.id), "{l}");
        let q: Vec<f64> = serde_json::from_value(l["position_rad"].clone()).unwrap();
        assert!(q.len() == 16 && q.iter().all(|v| v.is_finite() && v.abs() < 3.2), "{l}");
    }
    assert_eq!(lines[3]["published"], 25);
}

#[test]
fn python_reads_the_hand_and_commands_it_on_an_open_bus() {
    let rig = TestRig::new("it-py-open", 200);
    let _hub = rig.spawn(&["hub"]);
    let _world = rig.spawn(&["service", "world"]);
    rig.wait_live("world");
    // What Python publishes, as the Rust tools decode it.
    let echo = rig.spawn(&["topic", "echo", "hand/command", "--count", "1"]);
    std::thread::sleep(SECOND);
    let before = received(&rig, "world");
    let (ok, lines) = hand_io(&rig, &[]);
    assert!(ok, "{lines:?}");
    check_states(&rig, &lines);
    let command = echo.line_where(10 * SECOND, |l| l.starts_with('{')).expect("the command, echoed");
    let command: serde_json::Value = serde_json::from_str(&command).unwrap();
    assert_eq!(command["mode"], 1, "{command}");
    assert_eq!(command["source"], format!("{}/example", rig.id));
    assert_eq!(command["target_rad"], serde_json::json!(vec![0.25; 16]));
    assert_eq!(command["stamp_ns"], lines[2]["stamp_ns"]);
    let got = wait_for(5 * SECOND, || (received(&rig, "world") >= before + 25).then_some(()));
    assert!(got.is_some(), "the world decoded {} of Python's 25 commands", received(&rig, "world") - before);
}

#[test]
fn python_reads_the_hand_on_a_secured_bus_and_commands_it_only_as_the_policy() {
    let rig = TestRig::secure("it-py-sec");
    let _hub = rig.spawn(&["hub"]);
    let _world = rig.spawn(&["service", "world"]);
    rig.wait_live("world");
    let tls = rig.tls_dir();
    let tls = tls.to_str().unwrap();
    // The viewer reads the hand; its commands never reach the world.
    let before = received(&rig, "world");
    let (ok, lines) = hand_io(&rig, &["--tls-dir", tls, "--identity", "viewer"]);
    assert!(ok, "{lines:?}");
    check_states(&rig, &lines);
    std::thread::sleep(SECOND);
    assert_eq!(received(&rig, "world"), before, "a viewer's command from Python arrived");
    // The policy's certificate commands it.
    let (ok, lines) = hand_io(&rig, &["--tls-dir", tls, "--identity", "policy"]);
    assert!(ok, "{lines:?}");
    check_states(&rig, &lines);
    let got = wait_for(5 * SECOND, || (received(&rig, "world") >= before + 25).then_some(()));
    assert!(got.is_some(), "the world got {} of the policy's 25 commands", received(&rig, "world") - before);
    // No certificate of the rig's CA, no session.
    let out = python()
        .args(["-c", "import sys; from blindswitch import bus; bus.open_session(sys.argv[1])", &rig.hub])
        .output()
        .unwrap();
    assert!(!out.status.success(), "a session without a certificate joined the secured hub");
}

fn table_rows(out: &str) -> Vec<String> {
    out.lines().filter(|l| l.contains("host=python") || l.contains("variant-i@")).map(str::to_owned).collect()
}

#[test]
fn the_python_policy_host_computes_the_rust_policy_s_outputs_and_runs_the_smoke_protocol() {
    let rig = TestRig::new("it-py-host", 200);
    let model = shipped_model("variant-i");
    let mut services = rig.start_loop(&model);
    // One trial with the Rust policy, recorded: the reference the NumPy model is held to (a
    // bottle off the window: grasp, tries, slides and the flick, about 200 ticks).
    let one = rig.protocol("one", &[("trained-a", 0.0225)], 90.0);
    let out = rig.run(&["eval", "--external", "--protocol", one.to_str().unwrap()]);
    assert!(out.contains("Table I"), "{out}");
    let trials = rig.dir.path().join("trials");
    let recording = blindswitch_integration::only_recording(&trials);
    let replay =
        python().args(["-m", "blindswitch.replay", "--model"]).arg(&model).arg(&recording).output().unwrap();
    let text = String::from_utf8_lossy(&replay.stdout);
    assert!(replay.status.success(), "{text}{}", String::from_utf8_lossy(&replay.stderr));
    let ticks: u64 = text.split(": ").nth(1).and_then(|s| s.split(' ').next()).unwrap().parse().unwrap();
    assert!(ticks > 50, "{text}");
    assert!(text.contains("recorded by variant-i@") && !text.contains("host=python"), "{text}");
    println!("{text}");

    // The Rust policy leaves; the Python host takes its place, and the protocol runs with it.
    let mut rust_policy = services.pop().unwrap();
    assert!(rust_policy.terminate());
    let host = spawn_host(&rig, &[]);
    rig.wait_live("policy");
    let smoke = repo().join("deploy/protocols/smoke.toml");
    let out = rig.run(&["eval", "--external", "--protocol", smoke.to_str().unwrap()]);
    let rows = table_rows(&out);
    assert!(rows.iter().any(|r| r.contains("host=python")), "{out}");
    let results: Vec<serde_json::Value> =
        serde_json::from_str(rig.run(&["results", "--json"]).trim()).unwrap();
    let hosted: Vec<_> =
        results.iter().filter(|r| r["model_id"].as_str().unwrap().ends_with("+host=python")).collect();
    assert_eq!(hosted.len(), 6, "{results:?}");
    let completes = hosted.iter().filter(|r| r["outcome"] == "complete").count();
    assert!(hosted.iter().all(|r| r["outcome"] != "aborted"), "{hosted:?}");
    // The shipped variant I completes all six smoke trials with the Rust policy on this rig
    // (docs/emulated.md); the same function computed in NumPy must not do worse than 5.
    assert!(completes >= 5, "{completes} of 6 complete with the Python policy: {hosted:?}");
    // The results query from Python: the same trials.
    let script = "import sys, json; from blindswitch import bus; s = bus.open_session(sys.argv[1]); \
                  print(json.dumps(sorted((r['object'], r['position_m'], r['outcome']) for r in bus.results(s, sys.argv[2], variant='I') if r['model_id'].endswith('+host=python'))))";
    let out = python().args(["-c", script, &rig.hub, &rig.id]).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let from_python: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let mut from_rust: Vec<_> =
        hosted.iter().map(|r| serde_json::json!([r["object"], r["position_m"], r["outcome"]])).collect();
    from_rust.sort_by_key(|v| v.to_string());
    let mut from_python: Vec<_> = from_python.as_array().unwrap().clone();
    from_python.sort_by_key(|v| v.to_string());
    assert_eq!(from_python, from_rust);
    let host_stats = stats(&rig, "policy");
    assert!(host_stats["steps"].as_u64().unwrap() > 300, "{host_stats}");
    drop(host);
}

#[test]
fn the_lerobot_export_without_lerobot_says_what_to_install_and_writes_nothing() {
    // make test-interop runs the export with LeRobot; here, the package's own environment has
    // none: the command names it, fails, and leaves no dataset behind.
    let dir = tempfile::tempdir().unwrap();
    let (demos, out) = (dir.path().join("demos"), dir.path().join("lerobot"));
    std::fs::create_dir(&demos).unwrap();
    let python = repo().join("target/python/bin/python");
    let run = Command::new(blindswitch_bin())
        .args(["dataset", "export", "--format", "lerobot", "--demos"])
        .args([demos.as_os_str(), "--out".as_ref(), out.as_os_str(), "--python".as_ref(), python.as_os_str()])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success());
    assert!(stderr.contains("pip install lerobot") && stderr.contains("blindswitch.lerobot"), "{stderr}");
    assert!(!out.exists());
}

#[test]
fn the_python_policy_stops_commanding_once_the_supervisor_of_its_trial_is_killed() {
    // As security.rs checks it for the Rust policy.
    let rig = TestRig::new("it-py-orphan", 200);
    blindswitch_integration::assert_policy_stops_when_its_supervisor_is_killed(&rig, || {
        spawn_host(&rig, &[])
    });
}

#[test]
fn the_python_policy_runs_a_trial_on_a_secured_bus_as_the_policy_identity() {
    // The remote recipe of docs/python.md: every session a client of the hub over mutual
    // TLS, the host presenting the policy's certificate, the hub's access control on.
    let rig = TestRig::secure("it-py-tls");
    let _hub = rig.spawn(&["hub"]);
    let _world = rig.spawn(&["service", "world"]);
    let _supervisor = rig.spawn(&["service", "supervisor"]);
    let _encoder = rig.spawn(&["service", "encoder"]);
    let tls = rig.tls_dir();
    let _host = spawn_host(&rig, &["--tls-dir", tls.to_str().unwrap()]);
    for name in ["world", "supervisor", "encoder", "policy"] {
        rig.wait_live(name);
    }
    let protocol = rig.protocol("tls", &[("trained-a", 0.0)], 90.0);
    let out = rig.run(&["eval", "--external", "--protocol", protocol.to_str().unwrap()]);
    assert!(out.contains("Table I"), "{out}");
    let rows: Vec<serde_json::Value> = serde_json::from_str(rig.run(&["results", "--json"]).trim()).unwrap();
    assert_eq!(rows.len(), 1, "{rows:?}");
    assert!(rows[0]["model_id"].as_str().unwrap().ends_with("+host=python"), "{rows:?}");
    assert!(["complete", "partial"].contains(&rows[0]["outcome"].as_str().unwrap()), "{rows:?}");
}
