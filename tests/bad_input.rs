//! Bad input from the person at the keyboard: each command given a missing file, a file of
//! the wrong kind, a model of another kind or a profile with a typo says so in one `error:`
//! line that names the file (and the field where there is one), exits with 2, and writes
//! nothing.
#![allow(clippy::unwrap_used, clippy::expect_used, reason = "test helpers: a panic is the failure report")]

use std::path::Path;
use std::process::{Command, Stdio};

use blindswitch_integration::{blindswitch_bin, shipped_model};

/// Runs `blindswitch args` from the repository root; returns its exit code and stderr.
fn run(args: &[&str]) -> (Option<i32>, String) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let out = Command::new(blindswitch_bin())
        .args(args)
        .current_dir(root)
        .env("BS_LOG", "error")
        .stdin(Stdio::null())
        .output()
        .expect("run blindswitch");
    (out.status.code(), String::from_utf8_lossy(&out.stderr).into_owned())
}

#[test]
fn every_kind_of_bad_file_is_one_error_line_naming_it_exit_2_and_nothing_written() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("results.sqlite");
    let db = db.to_str().unwrap();
    let level = format!("1={db}");
    let model = shipped_model("variant-i");
    let model = model.to_str().unwrap();
    let iv = shipped_model("variant-iv");
    let iv = iv.to_str().unwrap();
    let profile = "deploy/rigs/sim.toml";
    let smoke = "deploy/protocols/smoke.toml";
    // (arguments, what the error line must contain)
    let cases: &[(&[&str], &[&str])] = &[
        (&["inspect", "missing.mcap"], &["missing.mcap", "No such file"]),
        (&["inspect", profile], &[profile, "not an MCAP file"]),
        (&["analyze", "attention", "--model", model, "--recording", profile], &[profile, "not an MCAP file"]),
        (
            &["eval", "--models", profile, "--protocol", smoke, "--db", db],
            &[profile, "not a safetensors model file"],
        ),
        (
            &["eval", "--models", "models/autoencoders.safetensors", "--protocol", smoke, "--db", db],
            &["models/autoencoders.safetensors", "metadata field"],
        ),
        (
            &["eval", "--models", model, "--protocol", profile, "--db", db],
            &[profile, "unknown field `clock`"],
        ),
        (&["eval", "--models", model, "--protocol", "missing.toml", "--db", db], &["missing.toml"]),
        (&["train", "missing.toml"], &["missing.toml", "No such file"]),
        (&["dataset", "inspect", "--dataset", "missing-dataset"], &["missing-dataset"]),
        (
            &[
                "--set",
                "supervisor.polcy_wait_s=1",
                "eval",
                "--models",
                model,
                "--protocol",
                smoke,
                "--db",
                db,
            ],
            &["[supervisor]", "unknown field `polcy_wait_s`", "policy_wait_s"],
        ),
        (&["--rig", "missing-rig.toml", "services"], &["missing-rig.toml"]),
        (&["results", "--db", db], &[db, "no such results database"]),
        (&["analyze", "sensitivity", "--level", &level], &["level 1", db, "no such database file"]),
        (&["analyze", "attention", "--model", iv], &[iv, "variant IV has no attention"]),
        (&["bench", "bus", "--count", "10"], &["blindswitch-dev bench bus --count 10"]),
        (&["--set", "recoder.dir=x", "up", "--for", "1s"], &["`[recoder]`", "not a section"]),
        (&["--set", "up.restart=sometimes", "up", "--for", "1s"], &["section [up]", "on-failure"]),
        // A recording is never written over (the recorder's typed error, through the CLI).
        (
            &["--rig-id", "it-bad-record", "record", "--out", profile, "--for", "1s"],
            &[profile, "exists already"],
        ),
        (
            &["up", "--only", "wrold", "--for", "1s"],
            &["services[0] = \"wrold\"", "not a service of this build"],
        ),
    ];
    for (args, says) in cases {
        let (code, stderr) = run(args);
        let errors: Vec<&str> = stderr.lines().filter(|l| l.starts_with("error:")).collect();
        assert_eq!(code, Some(2), "{args:?}: exit {code:?}, said {stderr}");
        assert_eq!(errors.len(), 1, "{args:?}: one error line, got {stderr}");
        for s in *says {
            assert!(errors[0].contains(s), "{args:?}: {:?} does not say {s:?}", errors[0]);
        }
        assert!(!Path::new(db).exists(), "{args:?} wrote the results database");
    }
}

#[test]
fn a_model_that_no_trial_is_stored_for_is_refused_with_exit_2_naming_the_stored_models() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("results.sqlite");
    // An empty results database, made the way the supervisor makes one.
    drop(blindswitch_results::store::Store::open(&db).unwrap());
    let (code, stderr) = run(&["results", "--db", db.to_str().unwrap(), "--model", "nope"]);
    assert_eq!(code, Some(2), "exit {code:?}, said {stderr}");
    assert!(stderr.contains("--model nope") && stderr.contains("models with trials: none"), "{stderr}");
}

#[test]
fn a_reader_that_stops_early_ends_the_listing_quietly() {
    // `blindswitch sim objects | head -1`: the reader goes away before the listing is written
    // (here at once: the read end is closed before the child has started to print).
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut child = Command::new(blindswitch_bin())
        .args(["sim", "objects"])
        .current_dir(root)
        .env("BS_LOG", "error")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run blindswitch");
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "exit {:?}: {stderr}", out.status);
    assert!(!stderr.contains("panicked"), "{stderr}");
}

#[test]
fn the_device_drivers_refuse_a_sim_clock_profile_with_one_line_naming_it() {
    let rig_id = format!("refuse{}", std::process::id());
    for (service, says) in [
        ("hand", "the hand driver runs on a real device, in wall time"),
        ("tactile", "the tactile driver reads a real server, in wall time"),
    ] {
        let (code, stderr) = run(&["--rig", "sim", "--rig-id", &rig_id, "service", service]);
        assert_ne!(code, Some(0), "{service} ran on a sim-clock profile: {stderr}");
        let errors: Vec<&str> = stderr.lines().filter(|l| l.starts_with("error:")).collect();
        assert_eq!(errors.len(), 1, "{stderr}");
        assert!(errors[0].contains("embedded:sim") && errors[0].contains(says), "{stderr}");
    }
}
