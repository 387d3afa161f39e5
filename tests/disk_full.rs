//! A full disk under the trial recordings or under the results database: a clear error, the
//! trial marked, nothing corrupt. Each test mounts a small tmpfs (root or CAP_SYS_ADMIN, as
//! on CI); where this machine cannot mount one it says so and checks nothing.
#![allow(clippy::unwrap_used, clippy::expect_used, reason = "test helpers: a panic is the failure report")]

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};

use blindswitch_integration::{shipped_model, TestRig};

/// A tmpfs mounted on a folder, unmounted when dropped.
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(dir: &Path, size: &str) -> Option<Self> {
        std::fs::create_dir_all(dir).unwrap();
        let out = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(dir)
            .stdin(Stdio::null())
            .output()
            .ok()?;
        if out.status.success() {
            Some(Self(dir.to_owned()))
        } else {
            eprintln!("skipped: cannot mount a tmpfs here: {}", String::from_utf8_lossy(&out.stderr));
            None
        }
    }

    /// Fills what is left of it.
    fn fill(&self) {
        let mut filler = std::fs::File::create(self.0.join("filler")).unwrap();
        let block = vec![0u8; 4096];
        while std::io::Write::write_all(&mut filler, &block).is_ok() {}
    }

    fn free(&self) {
        std::fs::remove_file(self.0.join("filler")).unwrap();
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg("-l").arg(&self.0).status();
    }
}

fn eval(rig: &TestRig, protocol: &Path, db: &Path) -> Output {
    let model = shipped_model("variant-i").display().to_string();
    rig.command(&[
        "eval",
        "--models",
        &model,
        "--protocol",
        protocol.to_str().unwrap(),
        "--db",
        db.to_str().unwrap(),
    ])
    .env("BS_LOG", "warn,zenoh=error")
    .output()
    .unwrap()
}

fn results(rig: &TestRig, db: &Path) -> Vec<serde_json::Value> {
    serde_json::from_str(rig.run(&["results", "--json", "--db", db.to_str().unwrap()]).trim()).unwrap()
}

/// Three short trials (the cap opens at once): about 0.45 MB of recording each.
const TRIALS: [(&str, f64); 3] = [("trained-a", 0.0), ("trained-a", 0.0075), ("trained-a", -0.0075)];

#[test]
fn a_full_disk_under_the_recordings_marks_the_trials_keeps_their_outcomes_and_leaves_readable_files() {
    let rig = TestRig::new("it-full-recordings", 200);
    // The rig's trial recordings go to <dir>/trials: room for one and a half.
    let Some(_disk) = Tmpfs::mount(&rig.dir.path().join("trials"), "700k") else { return };
    let p = rig.protocol("full", &TRIALS, 90.0);
    let db = rig.dir.path().join("results.sqlite");
    let out = eval(&rig, &p, &db);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "the outcomes stand: {stderr}");
    assert!(stderr.contains("warning: the recordings of"), "{stderr}");
    assert!(stderr.contains("No space left on device"), "the OS's reason, not only the library's: {stderr}");

    let rows = results(&rig, &db);
    assert_eq!(rows.len(), 3, "{rows:?}");
    assert!(rows.iter().all(|r| r["outcome"] == "complete"), "{rows:?}");
    assert_eq!(rows[0]["recording_error"], "", "the first fits");
    let marked: Vec<_> = rows.iter().filter(|r| r["recording_error"] != "").collect();
    assert!(!marked.is_empty(), "{rows:?}");
    for r in &marked {
        assert!(r["recording_error"].as_str().unwrap().contains("No space left on device"), "{r}");
    }
    // Every file left is an MCAP file that reads back (whole, or to its last chunk); none is
    // an empty leftover.
    for entry in std::fs::read_dir(rig.dir.path().join("trials")).unwrap() {
        let path = entry.unwrap().path();
        let said = rig.run(&["inspect", path.to_str().unwrap()]);
        assert!(said.contains("hand/state"), "{}: {said}", path.display());
    }
}

#[test]
fn a_full_disk_under_the_database_stops_the_evaluation_saying_so_and_the_database_stays_whole() {
    let rig = TestRig::new("it-full-db", 200);
    let Some(disk) = Tmpfs::mount(&rig.dir.path().join("db"), "300k") else { return };
    let db = rig.dir.path().join("db").join("results.sqlite");
    let first = rig.protocol("full", &TRIALS[..1], 90.0);
    assert!(eval(&rig, &first, &db).status.success());

    disk.fill();
    let all = rig.protocol("full", &TRIALS, 90.0);
    let out = eval(&rig, &all, &db);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    let error: Vec<&str> = stderr.lines().filter(|l| l.starts_with("error:")).collect();
    assert_eq!(error.len(), 1, "{stderr}");
    assert!(error[0].contains("2 of the 2 trials run are not in the results database"), "{}", error[0]);
    assert!(error[0].contains("database or disk is full"), "{}", error[0]);

    disk.free();
    let conn = rusqlite::Connection::open(&db).unwrap();
    let check: String = conn.query_row("PRAGMA integrity_check", [], |r| r.get(0)).unwrap();
    assert_eq!(check, "ok");
    drop(conn);
    assert_eq!(results(&rig, &db).len(), 1, "what was stored is there, nothing half-written");
    // With room again the same command finishes the evaluation.
    assert!(eval(&rig, &all, &db).status.success());
    let rows = results(&rig, &db);
    assert_eq!(rows.iter().filter(|r| r["outcome"] != "aborted").count(), 3, "{rows:?}");
}
