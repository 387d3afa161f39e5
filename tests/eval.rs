//! Closed-loop evaluation through separate processes: hub, world, encoder, policy and
//! supervisor each run as their own `blindswitch service` process, and `eval --external`
//! asks the supervisor to run a protocol.
#![allow(clippy::unwrap_used, clippy::expect_used, reason = "test helpers: a panic is the failure report")]

use std::path::{Path, PathBuf};
use std::time::Duration;

use blindswitch_integration::{shipped_model, signal, wait_for, Proc, TestRig};

const SECOND: Duration = Duration::from_secs(1);
const STARTED: u64 = 1;
const ABORTED: u64 = 5;

fn protocol(rig: &TestRig, name: &str, trials: &[(&str, f64)]) -> PathBuf {
    rig.protocol(name, trials, 90.0)
}

/// Hub, world, supervisor, encoder and policy, each in its own process.
struct Services {
    procs: Vec<(String, Proc)>,
}

impl Services {
    fn start(rig: &TestRig, policy_model: &Path) -> Self {
        let mut s = Services { procs: vec![("hub".into(), rig.spawn(&["hub"]))] };
        for name in ["world", "supervisor", "encoder"] {
            s.procs.push((name.into(), rig.spawn(&["service", name])));
        }
        s.start_policy(rig, policy_model);
        for name in ["world", "supervisor", "encoder", "policy"] {
            rig.wait_live(name);
        }
        s
    }

    fn start_policy(&mut self, rig: &TestRig, model: &Path) {
        let set = format!("policy.model={:?}", model.display().to_string());
        self.procs.push(("policy".into(), rig.spawn(&["--set", &set, "service", "policy"])));
    }

    /// Starts a service again (as `start` did, the policy with its model).
    fn restart(&mut self, rig: &TestRig, name: &str) {
        match name {
            "policy" => self.start_policy(rig, &shipped_model("variant-i")),
            _ => self.procs.push((name.into(), rig.spawn(&["service", name]))),
        }
        rig.wait_live(name);
    }

    fn kill(&mut self, name: &str) {
        let at = self.procs.iter().position(|(n, _)| n == name).unwrap();
        let (_, mut p) = self.procs.remove(at);
        signal(p.child.id(), "KILL");
        let _ = p.child.wait();
    }
}

fn results(rig: &TestRig, args: &[&str]) -> Vec<serde_json::Value> {
    let mut all = vec!["results", "--json"];
    all.extend_from_slice(args);
    serde_json::from_str(rig.run(&all).trim()).unwrap()
}

fn db(rig: &TestRig) -> String {
    rig.dir.path().join("results.sqlite").display().to_string()
}

#[test]
fn a_full_trial_ends_stored_recorded_and_queryable() {
    let rig = TestRig::new("it-eval-full", 200);
    let _services = Services::start(&rig, &shipped_model("variant-i"));
    let p = protocol(&rig, "one", &[("trained-a", 0.0)]);
    let out = rig.run(&["eval", "--external", "--protocol", p.to_str().unwrap(), "--db", &db(&rig)]);
    assert!(out.contains("Table I"), "{out}");
    // Beside the figures, what the host took of the machine meanwhile (a VM's steal).
    assert!(!cfg!(target_os = "linux") || out.contains("the host took"), "{out}");
    // ... and the encoder's and the policy's step times, timed inside each and asked of them.
    let steps = out.lines().find(|l| l.contains("us per frame")).unwrap_or_else(|| panic!("{out}"));
    assert!(steps.contains("the policy on the bus") && steps.contains("us per tick"), "{steps}");

    // The live supervisor answers the result query, with filters.
    let rows = results(&rig, &[]);
    assert_eq!(rows.len(), 1, "{rows:?}");
    let r = &rows[0];
    assert_eq!(r["object"], "trained-a");
    assert_eq!(r["model_name"], "variant-i");
    assert_eq!(r["variant"], "I");
    assert!(["complete", "partial", "failure"].contains(&r["outcome"].as_str().unwrap()), "{r}");
    assert!(r["model_id"].as_str().unwrap().starts_with("variant-i@"));
    // The judge saw every 10 ms sample of world and hand state (two streams at 100 Hz).
    assert_eq!(r["samples_lost"], 0, "{r}");
    let per_s = r["samples"].as_f64().unwrap() / r["duration_s"].as_f64().unwrap();
    assert!((190.0..=210.0).contains(&per_s), "{per_s} samples a second: {r}");
    assert_eq!(results(&rig, &["--variant", "II"]).len(), 0);
    assert_eq!(results(&rig, &["--objects", "trained", "--model", "variant-i"]).len(), 1);
    // ... and the same from the database file.
    assert_eq!(results(&rig, &["--db", &db(&rig)]), rows);
    // The outcome map: the trial's letter under its bottle, from the live supervisor too.
    let letter = &r["outcome"].as_str().unwrap()[..1];
    let map = rig.run(&["results", "--by-position", "--db", &db(&rig)]);
    assert!(map.contains(&format!("| variant-i | `{letter}` |")), "{map}");
    assert!(map.contains("- trained-a: +0.0"), "{map}");
    assert_eq!(rig.run(&["results", "--by-position"]), map);

    // The recording holds the trial: its events, the policy's outputs and commands.
    let rec = blindswitch_recording::read(Path::new(r["recording"].as_str().unwrap())).unwrap();
    let count = |suffix: &str| rec.messages.iter().filter(|m| m.topic.ends_with(suffix)).count();
    assert!(count("/policy/output") > 10, "policy outputs recorded");
    assert!(count("/hand/command") > 10);
    assert!(count("/tactile/features") > 10);
    assert!(count("/supervisor/events") >= 2, "the trial's reset and start events");
    assert_eq!(count("/tactile/raw"), 0, "raw frames are left out of trial recordings");
}

/// The shipped model with its head replaced: it always predicts the posture the hand starts
/// in, so the hand never moves and the cap never opens.
fn still_model(rig: &TestRig) -> PathBuf {
    let mut world =
        vec![("hub".to_owned(), rig.spawn(&["hub"])), ("world".into(), rig.spawn(&["service", "world"]))];
    rig.wait_live("world");
    rig.run(&["sim", "reset", "--object", "trained-a", "--offset", "0.0"]);
    let line = rig.run(&["topic", "echo", "hand/state", "--count", "1"]);
    let state: serde_json::Value = serde_json::from_str(line.lines().next().unwrap()).unwrap();
    for (_, p) in &mut world {
        p.terminate();
    }
    let mut model = blindswitch_model::Model::load(&shipped_model("variant-i")).unwrap();
    let w = model.lstm.params.range("head.w");
    let b = model.lstm.params.range("head.b");
    model.lstm.params.data[w].iter_mut().for_each(|v| *v = 0.0);
    let (at, _) = model.meta.offset_of(blindswitch_inputs::Modality::Joints).unwrap();
    for j in 0..16 {
        let rad = state["position_rad"][j].as_f64().unwrap() as f32;
        model.lstm.params.data[b.start + at + j] = model.meta.bounds.joints.scale(j, rad);
    }
    model.meta.name = "still".into();
    let path = rig.dir.path().join("still.safetensors");
    model.save(&path).unwrap();
    path
}

#[test]
fn a_policy_that_never_opens_fails_at_exactly_the_limit() {
    let rig = TestRig::new("it-eval-limit", 200);
    let model = still_model(&rig);
    let _services = Services::start(&rig, &model);
    let p = protocol(&rig, "limit", &[("trained-a", 0.0)]);
    rig.run(&["eval", "--external", "--protocol", p.to_str().unwrap(), "--db", &db(&rig)]);
    let rows = results(&rig, &[]);
    assert_eq!(rows.len(), 1);
    assert_eq!(rows[0]["outcome"], "failure", "{}", rows[0]);
    assert_eq!(rows[0]["duration_s"].as_f64().unwrap(), 90.0, "the limit is trial time, exactly");
    assert!(rows[0]["opened_s"].is_null());
}

/// Starts `eval --external` on `trials` and waits until its first trial has started; returns
/// the trial-event echo and the `eval` process.
fn eval_until_the_first_trial_starts(rig: &TestRig, name: &str, trials: &[(&str, f64)]) -> (Proc, Proc) {
    let p = protocol(rig, name, trials);
    let events = rig.spawn(&["topic", "echo", "supervisor/events", "--count", "100"]);
    let eval = rig.spawn(&["eval", "--external", "--protocol", p.to_str().unwrap(), "--db", &db(rig)]);
    events.line_where(30 * SECOND, |l| event_kind(l) == STARTED).expect("the first trial starts");
    std::thread::sleep(Duration::from_millis(500));
    (events, eval)
}

/// The `kind` of a trial event echoed as JSON.
fn event_kind(line: &str) -> u64 {
    serde_json::from_str::<serde_json::Value>(line).unwrap()["kind"].as_u64().unwrap()
}

/// The record carried by the next `aborted` event.
fn next_abort(events: &Proc) -> serde_json::Value {
    let aborted = events.line_where(30 * SECOND, |l| event_kind(l) == ABORTED).expect("the trial is aborted");
    abort_record(&aborted)
}

/// The record an echoed `aborted` event carries.
fn abort_record(line: &str) -> serde_json::Value {
    let event: serde_json::Value = serde_json::from_str(line).unwrap();
    serde_json::from_str(event["detail"].as_str().unwrap()).unwrap()
}

/// How far a held joint may move once its hold has begun: a held hand settles onto its hold
/// against the bottle, converging. Measured 2026-12-24 on this test's rig (the policy killed
/// mid-trial): 0.0036 rad over the first 0.5 s of the hold and 0.0056 rad in all over 3.8 s,
/// the top joint speed decaying from 0.014 to 0.0001 rad/s (the 2e-3 this was failed CI at
/// 0.00202). A hand that drifted or jumped would exceed it within a second (the settle onto
/// the last command, before the hold, is 0.04 rad).
const STILL_RAD: f64 = 0.01;

/// Asserts that no joint of `states` (echoed `HandState`s) is further than `bound` rad from
/// where it is in the first of them.
fn assert_still(states: &[serde_json::Value], bound: f64, what: &str) {
    let first = &states[0]["position_rad"];
    for s in states {
        for j in 0..16 {
            let d = (s["position_rad"][j].as_f64().unwrap() - first[j].as_f64().unwrap()).abs();
            assert!(d < bound, "joint {j} moved {d} rad {what}");
        }
    }
}

#[test]
fn a_killed_policy_aborts_the_trial_the_hand_holds_and_the_next_trial_runs_when_it_is_back() {
    let rig = TestRig::new("it-eval-kill", 200);
    let mut services = Services::start(&rig, &shipped_model("variant-i"));
    // Far from the window: the first trial is long, so the policy dies in the middle of it.
    let (events, mut eval) =
        eval_until_the_first_trial_starts(&rig, "kill", &[("trained-a", 0.045), ("trained-a", 0.0)]);
    services.kill("policy");
    let detail = next_abort(&events);
    assert_eq!(detail["outcome"], "aborted");
    assert!(detail["reason"].as_str().unwrap().contains("policy died"), "{detail}");

    // Nobody commands the hand now: it holds where it was, it does not jump or drift. Until
    // the driver's watchdog holds (300 ms of sim time after the last command) it may still
    // settle onto that command (PD lag, a few hundredths of a radian), and the echo may begin
    // before the last command was taken (how soon after the kill it subscribes is the
    // machine's load: on a loaded machine the first 300 ms were still moving at over
    // 0.05 rad/s). A second of sim time on, the hold has settled: still, and slow.
    let lines = rig.run(&["topic", "echo", "hand/state", "--count", "150"]);
    let states: Vec<serde_json::Value> = lines.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_still(&states, 0.1, "(a jump) while no policy ran");
    assert_still(&states[100..], STILL_RAD, "while no policy ran");
    for s in &states[100..] {
        for j in 0..16 {
            let v = s["velocity_rad_s"][j].as_f64().unwrap().abs();
            assert!(v < 0.05, "joint {j} at {v} rad/s a second into the hold");
        }
    }

    // The policy comes back; the supervisor runs the next trial with it.
    services.start_policy(&rig, &shipped_model("variant-i"));
    let rows = first_aborted_then_one_that_ran(&rig, &mut eval);
    assert_eq!(rows[1]["position_m"].as_f64().unwrap(), 0.0);
}

/// Kills `name` in the middle of a long first trial: the trial is aborted naming it; once it
/// is back the second trial runs.
fn a_killed_service_aborts_the_trial_naming_it_and_the_next_runs_when_it_is_back(name: &str) {
    let rig = TestRig::new(&format!("it-eval-kill-{name}"), 200);
    let mut services = Services::start(&rig, &shipped_model("variant-i"));
    let (events, mut eval) =
        eval_until_the_first_trial_starts(&rig, "kill", &[("trained-a", 0.045), ("trained-a", 0.0)]);
    services.kill(name);
    let detail = next_abort(&events);
    let reason = detail["reason"].as_str().unwrap();
    assert!(reason.starts_with(&format!("the {name} died at ")), "{detail}");
    services.restart(&rig, name);
    first_aborted_then_one_that_ran(&rig, &mut eval);
}

#[test]
fn a_killed_encoder_aborts_the_trial_naming_it_and_the_next_runs_when_it_is_back() {
    a_killed_service_aborts_the_trial_naming_it_and_the_next_runs_when_it_is_back("encoder");
}

#[test]
fn a_killed_world_aborts_the_trial_naming_it_and_the_next_runs_when_it_is_back() {
    a_killed_service_aborts_the_trial_naming_it_and_the_next_runs_when_it_is_back("world");
}

/// Waits for a two-trial `eval` to finish and checks its first trial was aborted and its
/// second was not; returns the stored rows.
fn first_aborted_then_one_that_ran(rig: &TestRig, eval: &mut Proc) -> Vec<serde_json::Value> {
    let done = wait_for(120 * SECOND, || eval.child.try_wait().unwrap()).expect("eval finishes");
    assert!(done.success());
    let rows = results(rig, &["--db", &db(rig)]);
    assert_eq!(rows.len(), 2, "{rows:?}");
    assert_eq!(rows[0]["outcome"], "aborted");
    assert_ne!(rows[1]["outcome"], "aborted", "{}", rows[1]);
    rows
}

#[test]
fn a_supervisor_killed_mid_trial_leaves_an_intact_database_a_readable_recording_and_the_trial_stored_aborted()
{
    let rig = TestRig::new("it-eval-kill-supervisor", 200);
    let mut services = Services::start(&rig, &shipped_model("variant-i"));
    let trials = [("trained-a", 0.045), ("trained-a", 0.0)];
    let (_events, mut eval) = eval_until_the_first_trial_starts(&rig, "killsup", &trials);
    std::thread::sleep(Duration::from_secs(1));
    services.kill("supervisor");
    // Within its 10 s grace for a supervisor's token to come back (a hub restart).
    let status = wait_for(30 * SECOND, || eval.child.try_wait().unwrap()).expect("eval notices");
    assert!(!status.success(), "an interrupted evaluation says so");

    // The database is whole and holds no result for the cut trial; its recording reads back
    // to the last chunk the supervisor flushed.
    let conn = rusqlite::Connection::open(db(&rig)).unwrap();
    let check: String = conn.query_row("PRAGMA integrity_check", [], |r| r.get(0)).unwrap();
    assert_eq!(check, "ok");
    drop(conn);
    assert!(results(&rig, &["--db", &db(&rig)]).is_empty(), "no result for a trial nobody judged");
    let cut: Vec<PathBuf> = std::fs::read_dir(rig.dir.path().join("trials"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
        .collect();
    assert_eq!(cut.len(), 1, "{cut:?}");
    let inspected = rig.run(&["inspect", cut[0].to_str().unwrap()]);
    assert!(inspected.contains("hand/state") && inspected.contains("complete: no"), "{inspected}");

    // Back, the supervisor stores the cut trial as aborted, saying why; the evaluation run
    // again runs both trials.
    services.restart(&rig, "supervisor");
    let p = protocol(&rig, "killsup", &trials);
    rig.run(&["eval", "--external", "--protocol", p.to_str().unwrap(), "--db", &db(&rig)]);
    let rows = results(&rig, &["--db", &db(&rig)]);
    assert_eq!(rows.len(), 3, "{rows:?}");
    assert_eq!(rows[0]["outcome"], "aborted");
    assert_eq!(rows[0]["position_m"].as_f64().unwrap(), 0.045);
    assert!(
        rows[0]["reason"].as_str().unwrap().contains("the supervisor stopped during this trial"),
        "{}",
        rows[0]
    );
    assert_eq!(rows[0]["recording"].as_str().unwrap(), cut[0].display().to_string());
    assert!(rows[1..].iter().all(|r| r["outcome"] != "aborted"), "{rows:?}");
}

#[test]
fn rerunning_an_interrupted_evaluation_runs_only_the_missing_trials() {
    let rig = TestRig::new("it-eval-resume", 200);
    let mut services = Services::start(&rig, &shipped_model("variant-i"));
    let p = protocol(&rig, "resume", &[("trained-a", 0.0), ("trained-b", 0.0), ("trained-c", 0.0)]);
    let events = rig.spawn(&["topic", "echo", "supervisor/events", "--count", "100"]);
    let mut eval = rig.spawn(&["eval", "--external", "--protocol", p.to_str().unwrap(), "--db", &db(&rig)]);
    events.line_where(60 * SECOND, |l| event_kind(l) == 4).expect("the first trial finishes");
    services.kill("supervisor");
    let status = wait_for(30 * SECOND, || eval.child.try_wait().unwrap()).expect("eval notices");
    assert!(!status.success(), "an interrupted evaluation says so");
    let stored = results(&rig, &["--db", &db(&rig)]);
    assert!(!stored.is_empty() && stored.len() < 3, "{stored:?}");

    services.procs.push(("supervisor".into(), rig.spawn(&["service", "supervisor"])));
    rig.wait_live("supervisor");
    let out = rig.run(&["eval", "--external", "--protocol", p.to_str().unwrap(), "--db", &db(&rig)]);
    let rows = results(&rig, &["--db", &db(&rig)]);
    let finished: Vec<_> = rows.iter().filter(|r| r["outcome"] != "aborted").collect();
    assert_eq!(finished.len(), 3, "{rows:?}");
    let objects: std::collections::HashSet<_> =
        finished.iter().map(|r| r["object"].as_str().unwrap()).collect();
    assert_eq!(objects.len(), 3, "each trial once: {rows:?}");
    for r in stored.iter().filter(|r| r["outcome"] != "aborted") {
        assert!(rows.contains(r), "a stored trial is kept, not run again");
    }
    assert!(out.contains("already stored"), "{out}");
}

/// The children of a process: every process in /proc whose parent it is. (Its threads'
/// `task/*/children` lists miss a child whose spawning thread has gone.)
fn live_children(pid: u32) -> Vec<u32> {
    let parent = format!("PPid:\t{pid}\n");
    std::fs::read_dir("/proc")
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| e.file_name().to_str()?.parse::<u32>().ok())
        .filter(|c| std::fs::read_to_string(format!("/proc/{c}/status")).is_ok_and(|s| s.contains(&parent)))
        .filter(|c| alive(*c))
        .collect()
}

fn alive(pid: u32) -> bool {
    // A child reparented to an init that does not reap stays a zombie: dead all the same.
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .is_ok_and(|stat| stat.rsplit(')').next().is_some_and(|rest| !rest.trim_start().starts_with('Z')))
}

#[test]
fn a_killed_eval_takes_the_services_it_started_with_it() {
    let rig = TestRig::new("it-eval-orphans", 200);
    let p = protocol(&rig, "orphans", &[("trained-a", 0.0), ("trained-b", 0.0)]);
    let model = shipped_model("variant-i").display().to_string();
    let mut eval =
        rig.spawn(&["eval", "--models", &model, "--protocol", p.to_str().unwrap(), "--db", &db(&rig)]);
    // eval starts world and supervisor, waits for them, then encoder and policy for the model.
    rig.wait_live("policy");
    let children = live_children(eval.child.id());
    assert!(children.len() >= 4, "eval started world, encoder, policy and supervisor: {children:?}");
    signal(eval.child.id(), "KILL");
    let _ = eval.child.wait();
    let orphans = wait_for(10 * SECOND, || {
        let left: Vec<u32> = children.iter().copied().filter(|c| alive(*c)).collect();
        left.is_empty().then_some(())
    });
    let left: Vec<u32> = children.iter().copied().filter(|c| alive(*c)).collect();
    let what: Vec<String> = left
        .iter()
        .map(|p| std::fs::read_to_string(format!("/proc/{p}/cmdline")).unwrap_or_default().replace('\0', " "))
        .collect();
    assert!(orphans.is_some(), "services outlived their SIGKILLed eval: {what:?}");
}

#[test]
fn eval_stops_and_says_so_when_a_service_it_started_dies() {
    let rig = TestRig::new("it-eval-dies", 200);
    let trials: Vec<(&str, f64)> =
        ["trained-a", "trained-b", "trained-c", "trained-d"].map(|o| (o, 0.0)).to_vec();
    let p = protocol(&rig, "dies", &trials);
    let model = shipped_model("variant-i").display().to_string();
    let mut eval = rig
        .command(&["eval", "--models", &model, "--protocol", p.to_str().unwrap(), "--db", &db(&rig)])
        .env("BS_LOG", "error") // read only at the end: a full pipe would stall the rig
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    rig.wait_live("policy");
    let world = live_children(eval.id())
        .into_iter()
        .find(|c| std::fs::read_to_string(format!("/proc/{c}/cmdline")).unwrap_or_default().contains("world"))
        .expect("eval started a world");
    signal(world, "KILL");
    let status = wait_for(20 * SECOND, || eval.try_wait().unwrap()).expect("eval stops when its world dies");
    let mut stderr = String::new();
    std::io::Read::read_to_string(eval.stderr.as_mut().unwrap(), &mut stderr).unwrap();
    assert!(!status.success(), "a run cut short is not a success: {stderr}");
    assert!(stderr.contains("the world service exited"), "{stderr}");
}

/// What a trial's outcome is made of: everything but ids, paths and wall-clock times.
fn outcome_fields(rows: &[serde_json::Value]) -> Vec<String> {
    let keys = [
        "object",
        "position_m",
        "seed",
        "outcome",
        "opened_s",
        "rest_s",
        "duration_s",
        "reason",
        "samples_lost",
        // The world's digest of the whole tick stream and its deadline fallbacks: the same
        // outcome could come from another stream; the same digest cannot.
        "digest",
        "deadline_misses",
    ];
    rows.iter().map(|r| keys.iter().map(|k| format!("{k}={}", r[*k])).collect::<Vec<_>>().join(" ")).collect()
}

/// Keeps both cores busy until dropped.
struct Burn {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

impl Burn {
    fn start(threads: usize) -> Self {
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let threads = (0..threads)
            .map(|_| {
                let stop = stop.clone();
                std::thread::spawn(move || {
                    let mut x = 0u64;
                    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                        x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
                    }
                })
            })
            .collect();
        Self { stop, threads }
    }
}

impl Drop for Burn {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

#[test]
fn the_same_protocol_and_model_give_the_same_trials_to_the_tick_on_a_busy_machine_too() {
    let run = |name: &str, busy: bool| {
        let rig = TestRig::new(name, 200);
        if busy {
            // And a world deadline no loaded machine can meet: the world must wait for the
            // policy on the bus, not for the clock on the wall.
            let text = std::fs::read_to_string(&rig.profile).unwrap();
            assert!(text.contains("deadline_ms = 1000\n"), "{text}");
            std::fs::write(&rig.profile, text.replace("deadline_ms = 1000\n", "deadline_ms = 1\n")).unwrap();
        }
        let _services = Services::start(&rig, &shipped_model("variant-i"));
        // A first trial that needs a slide, then one already in the window; 15 s of trial
        // time each are enough for a grasp, flicks and a slide.
        let p = protocol(&rig, "repeat", &[("trained-a", -0.0225), ("trained-b", 0.0075)]);
        let text = std::fs::read_to_string(&p).unwrap().replace("trial_s = 90.0", "trial_s = 15.0");
        std::fs::write(&p, text).unwrap();
        let _burn = busy.then(|| Burn::start(3));
        rig.run(&["eval", "--external", "--protocol", p.to_str().unwrap(), "--db", &db(&rig)]);
        outcome_fields(&results(&rig, &["--db", &db(&rig)]))
    };
    let quiet = run("it-eval-repeat-quiet", false);
    assert_eq!(quiet.len(), 2, "{quiet:?}");
    assert!(quiet.iter().all(|r| !r.contains("outcome=\"aborted\"")), "{quiet:?}");
    assert!(quiet.iter().all(|r| r.contains("deadline_misses=0") && !r.contains("digest=\"\"")), "{quiet:?}");
    assert_eq!(run("it-eval-repeat-busy", true), quiet, "the closed loop repeats itself");
}

#[test]
fn two_rigs_side_by_side_give_the_same_trials_as_one_rig() {
    let models =
        format!("{},{}", shipped_model("variant-i").display(), shipped_model("variant-iv").display());
    let run = |name: &str, lanes: &str| {
        let rig = TestRig::new(name, 200);
        let p = protocol(&rig, "lanes", &[("trained-a", 0.0075), ("trained-b", -0.0075)]);
        let out = rig.run(&[
            "eval",
            "--lanes",
            lanes,
            "--models",
            &models,
            "--protocol",
            p.to_str().unwrap(),
            "--db",
            &db(&rig),
        ]);
        let rows = results(&rig, &["--db", &db(&rig)]);
        let mut fields: Vec<String> = rows
            .iter()
            .zip(outcome_fields(&rows))
            .map(|(r, f)| format!("model={} {f}", r["model_name"]))
            .collect();
        fields.sort();
        (out, fields)
    };
    let (_, one) = run("it-eval-one-lane", "1");
    let (out, two) = run("it-eval-two-lanes", "2");
    assert!(out.contains("rig it-eval-two-lanes-1: ") && out.contains("rig it-eval-two-lanes-2: "), "{out}");
    assert!(out.contains("on 2 rigs side by side"), "{out}");
    // Each lane's step times come through, named by its rig.
    assert!(out.lines().any(|l| l.starts_with("[it-eval-two-lanes-") && l.contains("us per frame")), "{out}");
    assert_eq!(one.len(), 4, "{one:?}");
    assert_eq!(two, one, "the same trials, to the tick, on two rigs as on one");
}

#[test]
fn a_protocol_that_names_a_bottle_the_world_lacks_is_refused_before_any_trial() {
    let rig = TestRig::new("it-eval-unknown", 200);
    let p = protocol(&rig, "unknown", &[("trained-a", 0.0), ("trained-z", 0.0)]);
    let model = shipped_model("variant-i").display().to_string();
    let out = rig
        .command(&["eval", "--models", &model, "--protocol", p.to_str().unwrap(), "--db", &db(&rig)])
        .env("BS_LOG", "error")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    assert!(
        stderr.contains("set[1].objects[0]")
            && stderr.contains("\"trained-z\" is not a bottle of this world"),
        "{stderr}"
    );
    assert!(stderr.contains("untrained-j"), "the error lists the bottles there are: {stderr}");
    let stored = if Path::new(&db(&rig)).exists() { results(&rig, &["--db", &db(&rig)]) } else { vec![] };
    assert!(stored.is_empty(), "no trial runs or is stored: {stored:?}");
}

#[test]
fn a_stalled_policy_freezes_the_lockstep_world_and_its_trial_is_aborted_naming_the_tick() {
    let rig = TestRig::new("it-eval-stall", 200);
    // The supervisor's wall-clock patience with a silent world, shorter than Zenoh's lease
    // (10 s), so the stopped policy is still on the bus when the trial is given up.
    let mut text = std::fs::read_to_string(&rig.profile).unwrap();
    assert!(text.trim_end().ends_with("policy_wait_s = 60.0"), "[supervisor] is the profile's last section");
    text.push_str("stall_s = 4.0\n");
    std::fs::write(&rig.profile, text).unwrap();
    let services = Services::start(&rig, &shipped_model("variant-i"));
    let p = protocol(&rig, "stall", &[("trained-a", 0.045), ("trained-b", 0.0)]);
    let text = std::fs::read_to_string(&p).unwrap().replace("trial_s = 90.0", "trial_s = 15.0");
    std::fs::write(&p, text).unwrap();
    let events = rig.spawn(&["topic", "echo", "supervisor/events", "--count", "100"]);
    let mut eval = rig.spawn(&["eval", "--external", "--protocol", p.to_str().unwrap(), "--db", &db(&rig)]);
    events.line_where(30 * SECOND, |l| event_kind(l) == STARTED).expect("the first trial starts");
    std::thread::sleep(Duration::from_millis(500));
    // Alive but silent: a policy process that stops answering (SIGSTOP) keeps its token.
    let policy = services.procs.iter().find(|(n, _)| n == "policy").unwrap().1.child.id();
    signal(policy, "STOP");
    let aborted = events.line_where(30 * SECOND, |l| event_kind(l) == ABORTED);
    signal(policy, "CONT");
    let detail = abort_record(&aborted.expect("the trial is aborted"));
    let reason = detail["reason"].as_str().unwrap();
    assert!(
        reason.starts_with("world sent no state for 4 s: it waits for the policy's command of the tick at "),
        "{reason}"
    );

    // The policy answers again: the next trial runs with it.
    first_aborted_then_one_that_ran(&rig, &mut eval);
}

#[test]
fn a_stalled_policy_in_wall_clock_pace_has_the_hand_held_still_and_its_trial_aborted_naming_the_gap() {
    let rig = TestRig::new("it-eval-stall-wall", 200);
    // The world at real time, as on the real rig: it does not wait for the policy.
    let text =
        std::fs::read_to_string(&rig.profile).unwrap().replace("[world]\n", "[world]\npace = \"wall\"\n");
    std::fs::write(&rig.profile, text).unwrap();
    let services = Services::start(&rig, &shipped_model("variant-i"));
    let p = protocol(&rig, "stall-wall", &[("trained-a", 0.045), ("trained-b", 0.0)]);
    let events = rig.spawn(&["topic", "echo", "supervisor/events", "--count", "100"]);
    let mut eval = rig.spawn(&["eval", "--external", "--protocol", p.to_str().unwrap(), "--db", &db(&rig)]);
    events.line_where(30 * SECOND, |l| event_kind(l) == STARTED).expect("the first trial starts");
    let commands = rig.spawn(&["topic", "echo", "hand/command", "--count", "100000"]);
    std::thread::sleep(Duration::from_millis(1500));
    let policy = services.procs.iter().find(|(n, _)| n == "policy").unwrap().1.child.id();
    signal(policy, "STOP");
    // The world goes on at real time without commands: the hand's watchdog holds it.
    let lines = rig.run(&["topic", "echo", "hand/state", "--count", "150"]);
    let aborted = events.line_where(30 * SECOND, |l| event_kind(l) == ABORTED).expect("the trial is aborted");
    // Every command published before the stall has reached the echo by now (2 s on).
    let before = commands.lines.try_iter().count();
    signal(policy, "CONT");
    let states: Vec<serde_json::Value> = lines.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_still(&states[50..], STILL_RAD, "while the policy was stalled");
    let detail = abort_record(&aborted);
    let reason = detail["reason"].as_str().unwrap();
    assert!(reason.starts_with("no command from the policy for 1.0 s"), "{reason}");

    // The policy answers again: the next trial runs with it.
    let next = events.line_where(60 * SECOND, |l| event_kind(l) == STARTED).expect("the next trial starts");
    first_aborted_then_one_that_ran(&rig, &mut eval);
    // Woken after its trial was aborted, the policy commands none of that trial's ticks it
    // slept through: nobody owns that trial any more (until the next one starts, the hand
    // driver holds).
    let stamp =
        |line: &str| serde_json::from_str::<serde_json::Value>(line).unwrap()["stamp_ns"].as_u64().unwrap();
    let next_start = stamp(&next);
    assert!(before > 0, "the policy commanded the trial before it stalled");
    let late: Vec<u64> = commands.lines.try_iter().map(|l| stamp(&l)).filter(|s| *s < next_start).collect();
    assert!(late.is_empty(), "commands for the aborted trial's ticks after the policy woke: {late:?}");
}

#[test]
fn a_second_supervisor_on_a_rig_is_refused_and_the_first_goes_on_serving() {
    let rig = TestRig::new("it-two-supervisors", 200);
    let mut procs = vec![rig.spawn(&["hub"]), rig.spawn(&["service", "supervisor"])];
    rig.wait_live("supervisor");
    let mut second = rig
        .command(&["service", "supervisor"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("run a second supervisor");
    // A second supervisor that is not refused runs for good: give it 20 s, then fail.
    let status = wait_for(20 * SECOND, || second.try_wait().unwrap());
    if status.is_none() {
        let _ = second.kill();
    }
    let mut said = String::new();
    std::io::Read::read_to_string(second.stderr.as_mut().unwrap(), &mut said).unwrap();
    assert!(status.is_some_and(|s| !s.success()), "a second supervisor must not start: {said}");
    assert!(said.contains("another supervisor is already on rig it-two-supervisors"), "{said}");
    let rows = rig.run(&["results", "--json"]);
    assert_eq!(rows.trim(), "[]", "the first supervisor still answers");
    for p in &mut procs {
        p.terminate();
    }
}

#[test]
fn the_hub_restarted_under_a_running_evaluation_and_the_evaluation_goes_on() {
    let rig = TestRig::new("it-eval-hub", 200);
    let mut services = Services::start(&rig, &shipped_model("variant-i"));
    let (_events, mut eval) =
        eval_until_the_first_trial_starts(&rig, "hub", &[("trained-a", 0.0), ("trained-b", 0.0)]);
    services.kill("hub");
    std::thread::sleep(Duration::from_millis(1000));
    services.procs.push(("hub".into(), rig.spawn(&["hub"])));
    let done = wait_for(120 * SECOND, || eval.child.try_wait().unwrap()).expect("eval finishes");
    assert!(done.success());
    // The services and `eval`'s own session reconnected: every trial is stored, and the one
    // after the restart ran (peers that had met go on without the hub, so the first may too).
    let rows = results(&rig, &["--db", &db(&rig)]);
    assert_eq!(rows.len(), 2, "{rows:?}");
    assert_ne!(rows[1]["outcome"], "aborted", "the trial after the restart runs: {}", rows[1]);
    eprintln!("after a hub restart: {}", outcome_fields(&rows).join(" | "));
}
