//! The real drivers on the simulated bottle: the world exposes its MuJoCo hand as an Allegro
//! Hand v4 on cannelloni UDP and its skin as a XELA server; the `hand` service starts the hand
//! as it would a real one and closes the PD loop over CAN, the `tactile` service reads the
//! server, in wall time; encoder, policy and supervisor run a trial on top, each in its own
//! process.
#![allow(clippy::unwrap_used, clippy::expect_used, reason = "test helpers: a panic is the failure report")]

use std::collections::HashMap;
use std::path::Path;

use blindswitch_integration::{shipped_model, Proc, TestRig};
use blindswitch_schemas::{decode, DeviceState, DeviceStatus, HandState, TactileFeatures};

/// The largest joint-angle error of a driver reading against the world's truth, taken as the
/// distance from the span each joint covered between the two world frames around the reading:
/// the encoder's quantisation (half a count, 4.4e-5 rad), and a little more where a joint
/// turned within the frame.
const MEDIAN_TOLERANCE_RAD: f64 = 2.0 * blindswitch_allegro::RAD_PER_COUNT;
/// Measured (debug build, 2 cores, one emulated rig at a time): median 4e-5 rad, p95 0.0009,
/// p99 0.0015, max 0.002 to 0.009 rad. With two rigs at once the last percent reached 0.07 rad:
/// a world behind the wall clock catches up in a burst.
const P95_TOLERANCE_RAD: f64 = 0.01;
/// How far (in 10 ms frames) the world's stamps may lag the driver's wall-clock stamps when the
/// machine is loaded (the test suite runs in parallel on 2 cores).
const LAG_FRAMES: i64 = 20;

/// The emulated rig runs in wall time: two of them at once on a 2-core machine starve each
/// other's worlds of real time. The tests that run one take turns.
static ONE_RIG_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

#[test]
fn a_trial_on_the_emulated_hand_runs_through_the_hand_driver_and_is_stored() {
    let _turn = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let rig = TestRig::emulated("it-emulated");
    let mut procs: Vec<Proc> = vec![rig.spawn(&["hub"])];
    let services = ["world", "hand", "tactile", "supervisor", "encoder", "policy"];
    for name in services {
        procs.push(rig.spawn(&["service", name]));
    }
    for name in services {
        rig.wait_live(name);
    }
    let p = rig.protocol("emulated", &[("trained-a", 0.0)], 12.0);
    let db = rig.dir.path().join("results.sqlite").display().to_string();
    let _ = shipped_model("variant-i");
    rig.run(&["eval", "--external", "--protocol", p.to_str().unwrap(), "--db", &db]);
    let rows: Vec<serde_json::Value> = serde_json::from_str(rig.run(&["results", "--json"]).trim()).unwrap();
    assert_eq!(rows.len(), 1, "{rows:?}");
    let outcome = rows[0]["outcome"].as_str().unwrap();
    assert!(["complete", "partial", "failure"].contains(&outcome), "not aborted: {}", rows[0]);

    // The recording holds both the driver's readings and the world's truth.
    let rec = blindswitch_recording::read(Path::new(rows[0]["recording"].as_str().unwrap())).unwrap();
    let of = |suffix: &'static str| rec.messages.iter().filter(move |m| m.topic.ends_with(suffix));
    let readings: Vec<HandState> = of("/hand/state").map(|m| decode(&m.data).unwrap()).collect();
    let truth: HashMap<u64, HandState> =
        of("/world/hand").map(|m| decode::<HandState>(&m.data).unwrap()).map(|s| (s.stamp_ns, s)).collect();
    assert!(readings.len() > 500, "about 100 Hz of hand/state over the trial: {}", readings.len());
    assert!(readings.iter().all(|s| s.source.ends_with("/hand")), "hand/state comes from the hand driver");
    // The world runs in wall time as well as a loaded machine lets it: its stamps may lag the
    // wall clock the driver stamps by. So each reading is held against the world's truth at
    // the best-matching frame within LAG_WINDOW of its stamp, and that lag is reported.
    let mut errors: Vec<f64> = Vec::new();
    let mut lags_ms: Vec<f64> = Vec::new();
    for r in &readings {
        let best = (-LAG_FRAMES..=LAG_FRAMES)
            .filter_map(|k| {
                // The reading is a snapshot of the world at some instant between two of its
                // 10 ms frames: its distance from the span the joint covered between them.
                let stamp = r.stamp_ns.checked_add_signed(k * 10_000_000)?;
                let (a, b) = (truth.get(&stamp)?, truth.get(&(stamp + 10_000_000))?);
                let off = |j: usize| {
                    let (lo, hi) =
                        (a.position_rad[j].min(b.position_rad[j]), a.position_rad[j].max(b.position_rad[j]));
                    (lo - r.position_rad[j]).max(r.position_rad[j] - hi).max(0.0)
                };
                Some(((0..16).map(off).fold(0.0, f64::max), k))
            })
            .min_by(|a, b| a.0.total_cmp(&b.0).then(a.1.abs().cmp(&b.1.abs())));
        if let Some((e, k)) = best {
            errors.push(e);
            lags_ms.push(k as f64 * -10.0);
        }
    }
    assert!(errors.len() > 400, "hand/state and world/hand share their 10 ms grid: {} pairs", errors.len());
    errors.sort_by(f64::total_cmp);
    lags_ms.sort_by(f64::total_cmp);
    let median = errors[errors.len() / 2];
    let p95 = errors[errors.len() * 95 / 100];
    let p99 = errors[errors.len() * 99 / 100];
    let span_s =
        |stamps: Vec<u64>| (stamps.iter().max().unwrap() - stamps.iter().min().unwrap()) as f64 * 1e-9;
    eprintln!(
        "driver vs world (largest joint error per reading): median {median:.5} rad, p95 {p95:.5} rad, p99 {p99:.5} rad, max {:.5} rad; \
         world lag median {} ms; hand/state {} over {:.1} s, world/hand {} over {:.1} s",
        errors[errors.len() - 1],
        lags_ms[lags_ms.len() / 2],
        readings.len(),
        span_s(readings.iter().map(|r| r.stamp_ns).collect()),
        truth.len(),
        span_s(truth.keys().copied().collect()),
    );
    assert!(median < MEDIAN_TOLERANCE_RAD, "median {median}");
    assert!(p95 < P95_TOLERANCE_RAD, "p95 {p95}");

    // Torques really came from the driver over CAN: the world applied non-zero ones.
    assert!(truth.values().any(|t| t.torque.iter().any(|x| x.abs() > 0.01)));
    // The driver's status: running, with its loop's figures.
    let statuses: Vec<DeviceStatus> = of("/hand/status").map(|m| decode(&m.data).unwrap()).collect();
    let last = statuses.last().expect("hand/status is published once a second");
    assert!(matches!(last.state, DeviceState::Ok | DeviceState::Holding), "{last:?}");
    assert!(statuses.iter().any(|s| s.detail.contains("period median")), "{statuses:?}");
    assert!(last.readings > 1000, "{last:?}");

    // The skin came through the XELA server and the tactile driver: its status is good, and
    // the encoder had a feature vector for every 100 ms tick of the trial.
    let skin: Vec<DeviceStatus> = of("/tactile/status").map(|m| decode(&m.data).unwrap()).collect();
    let last = skin.last().expect("tactile/status is published once a second");
    assert_eq!(last.state, DeviceState::Ok, "{last:?}");
    assert!(last.detail.contains("server to bus median"), "{last:?}");
    assert_eq!(last.dropped, 0, "{last:?}");
    eprintln!("tactile: {}", last.detail);
    let features: Vec<TactileFeatures> = of("/tactile/features").map(|m| decode(&m.data).unwrap()).collect();
    let ticks = features.iter().filter(|f| f.stamp_ns % 100_000_000 == 0).count();
    let span_ticks = (readings.last().unwrap().stamp_ns - readings[0].stamp_ns) / 100_000_000;
    // Nearly every tick: under the suite's load the trial recorder's bounded queue may drop a
    // few of the features it records (counted in its overflow), not the encoder.
    assert!(ticks as f64 >= 0.9 * span_ticks as f64, "{ticks} tick features over {span_ticks} ticks");

    // The emulated hand goes dead (the world is killed): within the position timeout the
    // driver zeroes the torques and says so on the bus.
    let echo = rig.spawn(&["topic", "echo", "hand/status"]);
    assert!(
        echo.line_where(std::time::Duration::from_secs(10), |_| true).is_some(),
        "hand/status once a second"
    );
    let mut world = procs.remove(1);
    blindswitch_integration::signal(world.child.id(), "KILL");
    let _ = world.child.wait();
    let stale = echo.line_where(std::time::Duration::from_secs(10), |l| l.contains("\"state\":3"));
    assert!(stale.as_ref().is_some_and(|l| l.contains("torques set to zero")), "{stale:?}");
    for mut p in procs {
        p.terminate();
    }
}

#[test]
fn can_replay_puts_a_candump_log_on_a_cannelloni_bus_and_can_dump_writes_one() {
    use blindswitch_can::{candump, CanBus, Cannelloni};
    use std::time::Duration;
    let rig = TestRig::new("it-can", 200);
    let log = "(1.000000) can0 104#\n(1.000500) can0 200#R\n(1.003000) can0 18C#0D02F3FD00000100\n";
    let file = rig.dir.path().join("session.log");
    std::fs::write(&file, log).unwrap();

    // replay: every frame arrives, in order.
    let mut listener = Cannelloni::listen("127.0.0.1:0".parse().unwrap()).unwrap();
    let bus = format!("cannelloni:{}", listener.local_addr().unwrap());
    rig.run(&["can", "replay", file.to_str().unwrap(), "--bus", &bus]);
    let want: Vec<_> = candump::parse_log(log).unwrap().into_iter().map(|l| l.frame).collect();
    let got: Vec<_> = (0..3).map(|_| listener.recv(Duration::from_secs(5)).unwrap().unwrap()).collect();
    assert_eq!(got, want);

    // dump: frames its peer sends to its local port come out as candump lines. The peer sends
    // from the address the spec names, as a cannelloni daemon does from its `-l` port (the
    // dump reads nobody else's datagrams).
    let free = || std::net::UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let (port, peer) = (free(), free());
    let out = rig.dir.path().join("dump.log");
    let spec = format!("cannelloni:127.0.0.1:{peer}@127.0.0.1:{port}");
    let mut dump =
        rig.spawn(&["can", "dump", "--bus", &spec, "--count", "3", "--out", out.to_str().unwrap()]);
    let mut sender = Cannelloni::connect(
        format!("127.0.0.1:{port}").parse().unwrap(),
        Some(format!("127.0.0.1:{peer}").parse().unwrap()),
    )
    .unwrap();
    let done = blindswitch_integration::wait_for(Duration::from_secs(10), || {
        sender.send_all(&want).unwrap();
        std::thread::sleep(Duration::from_millis(100));
        dump.child.try_wait().unwrap()
    });
    assert!(done.is_some_and(|s| s.success()), "can dump ends after 3 frames");
    let dumped = candump::parse_log(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(dumped.iter().map(|l| l.frame).collect::<Vec<_>>(), want);
}

#[test]
fn an_operator_places_the_bottle_and_judges_the_cap_when_the_supervisor_cannot_see_it() {
    let _turn = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    use std::time::Duration;
    let rig = TestRig::emulated("it-operator");
    let mut procs: Vec<Proc> = vec![rig.spawn(&["hub"])];
    for name in ["world", "hand", "tactile", "encoder", "policy"] {
        procs.push(rig.spawn(&["service", name]));
    }
    procs.push(rig.spawn(&["--set", "supervisor.judge=\"operator\"", "service", "supervisor"]));
    for name in ["world", "hand", "tactile", "encoder", "policy", "supervisor"] {
        rig.wait_live(name);
    }
    let judge = |verdict: &str| rig.command(&["judge", verdict]).output().unwrap();
    let said = |out: &std::process::Output| String::from_utf8_lossy(&out.stdout).into_owned();
    let refused = judge("placed");
    assert!(!refused.status.success(), "no trial is running yet");
    assert!(String::from_utf8_lossy(&refused.stderr).contains("no trial is running"));

    let p = rig.protocol("operator", &[("trained-a", 0.0), ("trained-b", 0.0225)], 30.0);
    let db = rig.dir.path().join("results.sqlite").display().to_string();
    let eval = rig.spawn(&["eval", "--external", "--protocol", p.to_str().unwrap(), "--db", &db]);
    let prompt = eval.line_where(Duration::from_secs(30), |l| l.contains("place trained-a at +0.0 mm"));
    assert!(prompt.is_some(), "eval shows the operator's prompt");
    assert!(!judge("opened").status.success(), "the cap cannot open before the trial started");
    assert!(said(&judge("placed")).contains("the trial starts"));
    std::thread::sleep(Duration::from_millis(1500));
    let opened = said(&judge("opened"));
    assert!(opened.contains("opened at"), "{opened}");
    // The hand's rest is judged from hand/state for observe_s after the word; then trial 2.
    let prompt = eval.line_where(Duration::from_secs(30), |l| l.contains("place trained-b at +22.5 mm"));
    assert!(prompt.is_some());
    assert!(said(&judge("placed")).contains("the trial starts"));
    std::thread::sleep(Duration::from_millis(500));
    assert!(said(&judge("not-opened")).contains("failure at"));
    let mut eval = eval;
    let done = blindswitch_integration::wait_for(Duration::from_secs(30), || eval.child.try_wait().unwrap());
    assert!(done.is_some_and(|s| s.success()));

    let rows: Vec<serde_json::Value> = serde_json::from_str(rig.run(&["results", "--json"]).trim()).unwrap();
    assert_eq!(rows.len(), 2, "{rows:?}");
    let first = rows.iter().find(|r| r["object"] == "trained-a").unwrap();
    assert!(["complete", "partial"].contains(&first["outcome"].as_str().unwrap()), "{first}");
    let opened_s = first["opened_s"].as_f64().unwrap();
    assert!((1.0..4.0).contains(&opened_s), "the operator's word is the opening time: {first}");
    let second = rows.iter().find(|r| r["object"] == "trained-b").unwrap();
    assert_eq!(second["outcome"], "failure");
    assert!(
        second["reason"].as_str().unwrap().contains("the operator judged the cap not opened"),
        "{second}"
    );
    for mut p in procs {
        p.terminate();
    }
}

#[test]
#[allow(clippy::disallowed_methods, reason = "the wait is bounded in wall time")]
fn a_trial_waits_for_the_rigs_devices_and_is_aborted_naming_the_driver_whose_device_never_came() {
    let _turn = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    // No world: nothing answers on the hand's CAN port or at the XELA server's address, as
    // on a real rig whose hand is off and whose XELA server was never started.
    let rig = TestRig::emulated("it-no-devices");
    let mut procs: Vec<Proc> = vec![rig.spawn(&["hub"])];
    for name in ["hand", "tactile", "encoder", "policy"] {
        procs.push(rig.spawn(&["service", name]));
    }
    procs.push(rig.spawn(&[
        "--set",
        "supervisor.judge=\"operator\"",
        "--set",
        "supervisor.device_wait_s=2.0",
        "service",
        "supervisor",
    ]));
    for name in ["hand", "tactile", "encoder", "policy", "supervisor"] {
        rig.wait_live(name);
    }
    let p = rig.protocol("no-devices", &[("trained-a", 0.0)], 30.0);
    let db = rig.dir.path().join("results.sqlite").display().to_string();
    let started = std::time::Instant::now();
    // The rig as `eval` knows it has no world either (`eval` waits for the profile's services).
    let text = std::fs::read_to_string(&rig.profile).unwrap();
    let no_world = rig.dir.path().join("no-world.toml");
    std::fs::write(&no_world, text.replace("services = [\"world\", ", "services = [")).unwrap();
    let eval = rig
        .command(&["eval", "--external", "--protocol", p.to_str().unwrap(), "--db", &db])
        .env("BS_RIG", &no_world)
        .output()
        .unwrap();
    assert!(eval.status.success(), "{}", String::from_utf8_lossy(&eval.stderr));
    let rows: Vec<serde_json::Value> = serde_json::from_str(rig.run(&["results", "--json"]).trim()).unwrap();
    assert_eq!(rows.len(), 1, "{rows:?}");
    assert_eq!(rows[0]["outcome"], "aborted", "{}", rows[0]);
    let reason = rows[0]["reason"].as_str().unwrap();
    assert!(reason.starts_with("the rig was not ready after 2 s: the "), "{reason}");
    assert!(
        reason.contains("hand driver reports") || reason.contains("tactile driver reports"),
        "names the driver and what it says: {reason}"
    );
    assert!(started.elapsed() < std::time::Duration::from_secs(20), "the wait is bounded");
    eprintln!("stored reason: {reason}");
    for mut p in procs {
        p.terminate();
    }
}

/// The real rig's whole pipeline, rehearsed on the emulated devices: `collect` with the
/// operator's teacher over the real drivers and `scripted-operator` in its own process
/// answering from the simulator (the teacher and collect read nothing of it), then
/// `dataset build`, a short training, and `eval` of that model on the emulated rig.
#[test]
#[allow(clippy::disallowed_methods, reason = "the wall time of the rehearsal is what it reports")]
fn the_real_rigs_pipeline_collects_trains_and_evaluates_on_the_emulated_devices() {
    let _turn = ONE_RIG_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    use std::time::Duration;
    let started = std::time::Instant::now();
    let rig = TestRig::emulated("it-rehearsal");
    let dir = rig.dir.path();
    let d = |p: &str| dir.join(p).display().to_string();
    let mut procs: Vec<Proc> = vec![rig.spawn(&["hub"]), rig.spawn(&["service", "world"])];
    rig.wait_live("world");

    // A zero file made for another hand: the hand driver refuses it in one line.
    let text = std::fs::read_to_string(&rig.profile).unwrap();
    let other_zero = dir.join("zero-other.yaml");
    std::fs::write(&other_zero, "hand_info:\n  serial: 'SAH030C034R'\n  which_hand: 'Right'\n").unwrap();
    let other = dir.join("other-hand.toml");
    let shipped_zero = blindswitch_integration::repo_path("deploy/calibration/emu0/zero.yaml");
    std::fs::write(
        &other,
        text.replace(
            &format!("{:?}", shipped_zero.display().to_string()),
            &format!("{:?}", other_zero.display().to_string()),
        ),
    )
    .unwrap();
    let refused = rig.command(&["service", "hand"]).env("BS_RIG", &other).output().unwrap();
    assert!(!refused.status.success(), "a hand driver on another hand's zeros must not run");
    let said = String::from_utf8_lossy(&refused.stderr);
    let line = said.lines().find(|l| l.contains("zero-other.yaml")).unwrap_or_else(|| panic!("{said}"));
    assert!(line.contains("SAH030C034R") && line.contains("SIM00000"), "{line}");
    eprintln!("refused: {line}");

    for name in ["hand", "tactile"] {
        procs.push(rig.spawn(&["service", name]));
    }
    for name in ["hand", "tactile"] {
        rig.wait_live(name);
    }
    let protocol = dir.join("demos.toml");
    std::fs::write(
        &protocol,
        "name = \"rehearsal\"\nbottles = [\"trained-a\"]\nmarkers_mm = [38.0, 50.0, 62.0]\nwindow_mm = 50.0\n\
         repetitions = 1\nlimit_s = 60.0\n",
    )
    .unwrap();
    let p = protocol.to_str().unwrap();
    let mut operator = rig.spawn(&["scripted-operator", "--protocol", p, "--demos", "3"]);
    let collect = rig.command(&["collect", "--protocol", p, "--out", &d("demos")]).output().unwrap();
    let transcript = String::from_utf8_lossy(&collect.stdout).into_owned();
    assert!(collect.status.success(), "{transcript}\n{}", String::from_utf8_lossy(&collect.stderr));
    eprintln!("collect:\n{transcript}");
    assert!(
        transcript.contains("teacher: place trained-a on marker M1 (+38.0 mm from the index finger)"),
        "{transcript}"
    );
    assert!(transcript.contains("operator: placed: the demonstration starts"), "{transcript}");
    assert!(transcript.contains("teacher: attempt 1: did the cap open?"), "{transcript}");
    let done =
        blindswitch_integration::wait_for(Duration::from_secs(10), || operator.child.try_wait().unwrap());
    assert!(done.is_some_and(|s| s.success()), "the operator saw three demonstrations end");
    let mut answers = Vec::new();
    while let Ok(line) = operator.lines.try_recv() {
        answers.push(line);
    }
    eprintln!("operator:\n{}", answers.join("\n"));
    assert!(answers.iter().any(|l| l.contains("is on marker M3 (+12.0 mm from the window)")), "{answers:?}");

    // Kept demonstrations name their rig and calibration; the recording holds every question
    // and answer and the calibration files.
    let sidecars: Vec<serde_json::Value> = std::fs::read_dir(dir.join("demos"))
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "json") && !p.ends_with("collection.json"))
        .map(|p| serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap())
        .collect();
    assert!(sidecars.len() >= 2, "at least two of three demonstrations kept: {sidecars:?}");
    for s in &sidecars {
        assert_eq!((s["rig"].as_str(), s["opened"].as_bool()), (Some("emulated"), Some(true)), "{s}");
        assert_eq!(s["calibration"].as_str().map(str::len), Some(12), "{s}");
    }
    let recording = dir.join("demos").join(sidecars[0]["recording"].as_str().unwrap());
    let rec = blindswitch_recording::read(&recording).unwrap();
    assert!(
        rec.metadata.get("calibration.hand").is_some_and(|h| h.contains("SIM00000")),
        "{:?}",
        rec.metadata.keys()
    );
    let kinds: Vec<blindswitch_schemas::TrialEventKind> = rec
        .messages
        .iter()
        .filter(|m| m.topic.ends_with("/teacher/events"))
        .map(|m| decode::<blindswitch_schemas::TrialEvent>(&m.data).unwrap().kind)
        .collect();
    use blindswitch_schemas::TrialEventKind::{Answered, Asked, Finished, Started};
    for kind in [Asked, Answered, Started, Finished] {
        assert!(kinds.contains(&kind), "{kind:?} is in the recording: {kinds:?}");
    }
    // The same command again goes on where the collection stopped: here, nothing is left.
    let again = rig.run(&["collect", "--protocol", p, "--out", &d("demos")]);
    assert!(again.contains("3 demonstrations, 0 to go"), "{again}");
    for mut p in procs {
        p.terminate();
    }

    rig.run(&["dataset", "build", "--demos", &d("demos"), "--out", &d("dataset"), "--val-fraction", "0.34"]);
    let repo = blindswitch_integration::repo_path("deploy/train");
    let ae = repo.join("autoencoders.toml").display().to_string();
    rig.run(&["train", &ae, "--dataset", &d("dataset"), "--epochs", "3", "--out", &d("ae.safetensors")]);
    let policy = repo.join("variant-i.toml").display().to_string();
    let model = d("variant-i.safetensors");
    let args = ["train", &policy, "--dataset", &d("dataset"), "--autoencoders", &d("ae.safetensors")];
    rig.run(&[&args[..], &["--epochs", "30", "--out", &model]].concat());
    let meta = blindswitch_model::Model::load(Path::new(&model)).unwrap().meta.provenance;
    assert_eq!((meta.rig.as_str(), meta.dataset.as_str()), ("emulated", d("dataset").as_str()));
    assert_eq!(meta.calibrations.len(), 1);

    let trial = rig.protocol("rehearsal-eval", &[("trained-a", 0.0)], 12.0);
    let db = d("rehearsal.sqlite");
    let eval = rig
        .command(&["eval", "--models", &model, "--protocol", trial.to_str().unwrap(), "--db", &db])
        .output()
        .unwrap();
    assert!(eval.status.success(), "{}", String::from_utf8_lossy(&eval.stderr));
    assert!(
        !String::from_utf8_lossy(&eval.stderr).contains("warning: "),
        "an emulated model on the emulated rig"
    );
    let rows: Vec<serde_json::Value> =
        serde_json::from_str(rig.run(&["results", "--json", "--db", &db]).trim()).unwrap();
    assert_eq!(rows.len(), 1, "{rows:?}");
    assert_ne!(rows[0]["outcome"], "aborted", "{}", rows[0]);
    eprintln!("eval: {}; rehearsal {:.0} s wall", rows[0], started.elapsed().as_secs_f64());
}
