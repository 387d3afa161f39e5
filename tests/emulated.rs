//! The real hand driver on the simulated bottle: the world exposes its MuJoCo hand as an
//! Allegro Hand v4 on cannelloni UDP, `bs-hand` (the `hand` service) starts it as it would a
//! real hand and closes the PD loop over CAN, in wall time; encoder, policy and supervisor run
//! a trial on top, each in its own process.
#![allow(clippy::unwrap_used, clippy::expect_used, reason = "test helpers: a panic is the failure report")]

use std::collections::HashMap;
use std::path::Path;

use blindswitch_integration::{shipped_model, Proc, TestRig};
use blindswitch_schemas::{decode, DeviceState, DeviceStatus, HandState};

/// Joint-angle error that the driver's readings may have against the world's truth, joint by
/// joint at the same 10 ms stamp: most joints stand still, so the median is the encoder's
/// quantisation (half a count, 4.4e-5 rad); moving joints add their motion within one position
/// period (the reading is the newest set, up to 4 ms after the world's frame). Measured: median
/// 3e-5 rad, p99 0.0026 rad, max 0.0053 rad.
const MEDIAN_TOLERANCE_RAD: f64 = blindswitch_allegro::RAD_PER_COUNT;
const P99_TOLERANCE_RAD: f64 = 0.01;

#[test]
fn a_trial_on_the_emulated_hand_runs_through_the_hand_driver_and_is_stored() {
    let rig = TestRig::emulated("it-emulated");
    let mut procs: Vec<Proc> = vec![rig.spawn(&["hub"])];
    for name in ["world", "hand", "supervisor", "encoder", "policy"] {
        procs.push(rig.spawn(&["service", name]));
    }
    for name in ["world", "hand", "supervisor", "encoder", "policy"] {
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
    let mut errors: Vec<f64> = Vec::new();
    for r in &readings {
        if let Some(t) = truth.get(&r.stamp_ns) {
            errors.extend((0..16).map(|j| (r.position_rad[j] - t.position_rad[j]).abs()));
        }
    }
    assert!(
        errors.len() > 16 * 400,
        "hand/state and world/hand share their 10 ms grid: {} pairs",
        errors.len() / 16
    );
    errors.sort_by(f64::total_cmp);
    let median = errors[errors.len() / 2];
    let p99 = errors[errors.len() * 99 / 100];
    let span_s = |stamps: Vec<u64>| {
        eprintln!("  {} .. {}", stamps.iter().min().unwrap(), stamps.iter().max().unwrap());
        (stamps.iter().max().unwrap() - stamps.iter().min().unwrap()) as f64 * 1e-9
    };
    eprintln!("row {}", rows[0]);
    eprintln!(
        "driver vs world: median {median:.5} rad, p99 {p99:.5} rad, max {:.5} rad; hand/state {} over {:.1} s, world/hand {} over {:.1} s",
        errors[errors.len() - 1],
        readings.len(),
        span_s(readings.iter().map(|r| r.stamp_ns).collect()),
        truth.len(),
        span_s(truth.keys().copied().collect()),
    );
    assert!(median < MEDIAN_TOLERANCE_RAD, "median {median}");
    assert!(p99 < P99_TOLERANCE_RAD, "p99 {p99}");

    // Torques really came from the driver over CAN: the world applied non-zero ones.
    assert!(truth.values().any(|t| t.torque.iter().any(|x| x.abs() > 0.01)));
    // The driver's status: running, with its loop's figures.
    let statuses: Vec<DeviceStatus> = of("/hand/status").map(|m| decode(&m.data).unwrap()).collect();
    let last = statuses.last().expect("hand/status is published once a second");
    assert!(matches!(last.state, DeviceState::Ok | DeviceState::Holding), "{last:?}");
    assert!(statuses.iter().any(|s| s.detail.contains("period median")), "{statuses:?}");
    assert!(last.readings > 1000, "{last:?}");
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

    // dump: frames sent to its local port come out as candump lines.
    let port = std::net::UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let out = rig.dir.path().join("dump.log");
    let spec = format!("cannelloni:127.0.0.1:9@127.0.0.1:{port}");
    let mut dump =
        rig.spawn(&["can", "dump", "--bus", &spec, "--count", "3", "--out", out.to_str().unwrap()]);
    let mut sender = Cannelloni::connect(format!("127.0.0.1:{port}").parse().unwrap(), None).unwrap();
    let done = blindswitch_integration::wait_for(Duration::from_secs(10), || {
        sender.send_all(&want).unwrap();
        std::thread::sleep(Duration::from_millis(100));
        dump.child.try_wait().unwrap()
    });
    assert!(done.is_some_and(|s| s.success()), "can dump ends after 3 frames");
    let dumped = candump::parse_log(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(dumped.iter().map(|l| l.frame).collect::<Vec<_>>(), want);
}
