//! world as a service: resets over the control plane, and lockstep sim time with a command
//! source in another process.
#![allow(clippy::unwrap_used, clippy::expect_used, reason = "test helpers: a panic is the failure report")]
#![allow(clippy::disallowed_methods, reason = "tests wait for real processes in wall time")]

use std::time::{Duration, Instant};

use blindswitch_integration::TestRig;

const SECOND: Duration = Duration::from_secs(1);
use blindswitch_schemas::timing::TICK_NS;

#[test]
fn the_reset_query_puts_the_world_in_the_requested_state() {
    let rig = TestRig::new("it-reset", 200);
    let mut up = rig.spawn(&["up", "--only", "world"]);
    rig.wait_live("world");

    // Listen first: after a reset world publishes the new world's first state and then,
    // with no command source, waits for its first tick's command (up to first_deadline_ms,
    // 10 s), so a subscriber that comes after the reset could see nothing for 10 s.
    let echo = rig.spawn(&["topic", "echo", "world/state", "--count", "100000"]);
    // A wait, not a timing check: on a loaded machine the world's first state can take a
    // while (its MuJoCo model compiles in the debug build).
    echo.line_where(30 * SECOND, |_| true).expect("world publishes before any reset");

    let reply = rig.run(&["sim", "reset", "--object", "untrained-f", "--offset", "0.012", "--seed", "5"]);
    let reply: serde_json::Value = serde_json::from_str(reply.trim()).unwrap();
    assert_eq!(reply["request"]["object"], "untrained-f");
    let start_ns = reply["start_ns"].as_u64().unwrap();
    assert_eq!(start_ns % TICK_NS, 0, "a reset world starts on a tick");

    let line = echo
        .line_where(10 * SECOND, |l| {
            let v: serde_json::Value = serde_json::from_str(l).unwrap();
            v["stamp_ns"].as_u64().unwrap() >= start_ns
        })
        .expect("no WorldState after the reset");
    let state: serde_json::Value = serde_json::from_str(&line).unwrap();
    assert_eq!(state["object"], "untrained-f");
    assert!((state["slide_offset_m"].as_f64().unwrap() - 0.012).abs() < 0.002, "{state}");
    assert_eq!(state["opened"], false);

    // A bad request is refused with a reason, and the world keeps running.
    let out = rig.command(&["sim", "reset", "--object", "no-such-bottle"]).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("no-such-bottle") && err.contains("catalog"), "{err}");
    let out = rig.command(&["sim", "reset", "--offset", "0.5"]).output().unwrap();
    assert!(!out.status.success(), "an offset beyond the slide is refused");
    assert!(rig.live_services().iter().any(|(n, _)| n == "world"));
    assert!(up.terminate());
}

#[test]
fn a_catalog_given_on_the_command_line_adds_its_bottles_to_the_world_and_the_tools() {
    let stress = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/objects/stress.toml");
    let rig = TestRig::new("it-catalog", 200);
    let listed = rig.run(&["sim", "objects"]);
    assert!(listed.contains("untrained-j") && !listed.contains("stress-k"), "{listed}");
    let listed = rig.run(&["sim", "objects", "--catalog", stress]);
    assert!(
        listed.contains("untrained-j") && listed.contains("stress-k") && listed.contains("stress-n"),
        "{listed}"
    );

    // A world started with --catalog knows the added bottles: a reset to one is taken.
    let mut up = rig.spawn(&["up", "--only", "world", "--catalog", stress]);
    rig.wait_live("world");
    let reply = rig.run(&["sim", "reset", "--object", "stress-l", "--offset", "0.01"]);
    let reply: serde_json::Value = serde_json::from_str(reply.trim()).unwrap();
    assert_eq!(reply["request"]["object"], "stress-l");
    assert!(up.terminate());
}

#[test]
fn in_lockstep_the_world_waits_for_every_tick_of_a_slow_command_source() {
    let rig = TestRig::new("it-lockstep", 200);
    let mut up = rig.spawn(&["up", "--only", "world"]);
    rig.wait_live("world");

    // A command source that takes 40 ms of wall time per tick: at 100 ms of sim time per
    // tick the world may run at most 2.5x real time, and must not skip a tick.
    let started = Instant::now();
    let out = rig.run_dev(&["bench", "sim-commander", "--ticks", "25", "--think-ms", "40"]);
    let wall = started.elapsed();
    let summary: serde_json::Value =
        serde_json::from_str(out.lines().find(|l| l.starts_with('{')).unwrap()).unwrap();
    assert_eq!(summary["ticks"], 25);
    // World-sim runs free until it has seen the first command; from then on it waits for
    // every tick, so the commander sees each one in turn.
    let gaps: Vec<u64> =
        summary["tick_gaps"].as_array().unwrap().iter().map(|g| g.as_u64().unwrap()).collect();
    assert_eq!(gaps.len(), 24);
    assert!(gaps[3..].iter().all(|g| *g == 1), "a tick was skipped in lockstep: {gaps:?}");
    assert!(wall >= Duration::from_millis(25 * 40), "took only {wall:?}");
    assert!(up.terminate());
}

#[test]
fn a_commander_on_the_bus_is_waited_for_past_the_deadline() {
    let rig = TestRig::new("it-lockstep-live", 200);
    let mut up = rig.spawn(&["up", "--only", "world"]);
    rig.wait_live("world");

    // 1.5 s of thinking per tick against the rig's 1 s deadline: a commander with a liveliness
    // token (the bench's node) is waited for, so no tick passes without its command, however
    // slow the machine or the link. The deadline was the old rule and made trials depend on
    // the machine's load.
    let out = rig.run_dev(&["bench", "sim-commander", "--ticks", "6", "--think-ms", "1500"]);
    let summary: serde_json::Value =
        serde_json::from_str(out.lines().find(|l| l.starts_with('{')).unwrap()).unwrap();
    let gaps: Vec<u64> =
        summary["tick_gaps"].as_array().unwrap().iter().map(|g| g.as_u64().unwrap()).collect();
    assert_eq!(gaps.len(), 5);
    // Until world has taken a command it runs free, so the gaps up to the first command it
    // takes can be anything: a first command sent before the commander had a route is lost,
    // and a command that arrives while world runs free attaches it at the next tick boundary,
    // one or two ticks on (seen on CI: [671, 2, 1, 1, 1]). From the first tick it waited for
    // on, every gap is one; a world that did not wait for its live commander would pass a
    // tick at every 1 s deadline of the 1.5 s thought, a gap of two each time.
    let waited_from = gaps.iter().position(|g| *g == 1).unwrap_or(gaps.len());
    assert!(waited_from <= 2, "world never waited for its live commander: {gaps:?}");
    assert!(
        gaps[waited_from..].iter().all(|g| *g == 1),
        "a tick passed without its live commander: {gaps:?}"
    );

    // The commander has left: nobody is waited for, world runs free again.
    let stamp = |l: &str| serde_json::from_str::<serde_json::Value>(l).unwrap()["stamp_ns"].as_u64().unwrap();
    let last = summary["last_tick_ns"].as_u64().unwrap();
    let echo = rig.spawn(&["topic", "echo", "world/state", "--count", "100000"]);
    echo.line_where(30 * SECOND, |l| stamp(l) > last + 20 * TICK_NS).expect("world runs free");
    assert!(up.terminate());
}

#[test]
fn a_commander_whose_token_comes_after_its_first_command_is_waited_for() {
    use blindswitch_schemas::codec::{decode, encode};
    use blindswitch_schemas::{CommandMode, HandCommand, HandState};

    let rig = TestRig::new("it-late-token", 200);
    let mut up = rig.spawn(&["up", "--only", "world"]);
    rig.wait_live("world");

    // A commander with a session of its own, so that the test decides when its liveliness
    // token reaches the bus: seen on CI, the token of a commander came after its first
    // command (the two take different paths), and world gave the next tick only its 1 s
    // deadline while the commander was thinking for 1.5 s.
    let mut config = zenoh::Config::default();
    let set = |config: &mut zenoh::Config, key: &str, value: serde_json::Value| {
        config.insert_json5(key, &value.to_string()).unwrap();
    };
    set(&mut config, "mode", "client".into());
    set(&mut config, "connect/endpoints", serde_json::json!([rig.hub]));
    set(&mut config, "scouting/multicast/enabled", false.into());
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build().unwrap();
    let stamps_seen_while_thinking = runtime.block_on(async {
        let session = zenoh::open(config).await.unwrap();
        let states = session.declare_subscriber("bs/it-late-token/hand/state").await.unwrap();
        let commands = session.declare_publisher("bs/it-late-token/hand/command").await.unwrap();
        let next_state = || async {
            let sample = tokio::time::timeout(30 * SECOND, states.recv_async()).await.unwrap().unwrap();
            decode::<HandState>(&sample.payload().to_bytes()).unwrap()
        };
        let mut seq = 0;
        let mut command = |tick: u64, hold: &HandState| {
            seq += 1;
            encode(&HandCommand {
                stamp_ns: tick,
                seq,
                source: "it-late-token/latecomer".into(),
                mode: CommandMode::Position,
                target_rad: hold.position_rad,
                effort: [0.0; 16],
            })
            .unwrap()
        };
        // World runs free until this first command names its commander.
        let first = next_state().await;
        commands.put(command(first.stamp_ns / TICK_NS * TICK_NS, &first)).await.unwrap();
        tokio::time::sleep(Duration::from_millis(300)).await;
        // World now waits at a tick with the deadline, nobody being seen alive. The token
        // comes during that wait.
        let token = session.liveliness().declare_token("bs/it-late-token/latecomer/alive").await.unwrap();
        let mut newest = first;
        while let Ok(Some(sample)) = states.try_recv() {
            newest = decode::<HandState>(&sample.payload().to_bytes()).unwrap();
        }
        let mut tick = newest.stamp_ns;
        assert_eq!(tick % TICK_NS, 0, "world is not waiting at a tick: {tick}");
        let mut seen = Vec::new();
        for _ in 0..3 {
            // Thinking for longer than the deadline (the live deadline is 5 s).
            tokio::time::sleep(Duration::from_millis(1500)).await;
            let mut latest = newest.stamp_ns;
            while let Ok(Some(sample)) = states.try_recv() {
                latest = latest.max(decode::<HandState>(&sample.payload().to_bytes()).unwrap().stamp_ns);
            }
            seen.push((tick, latest));
            commands.put(command(tick, &newest)).await.unwrap();
            loop {
                newest = next_state().await;
                if newest.stamp_ns >= tick + TICK_NS {
                    break;
                }
            }
            tick = newest.stamp_ns;
        }
        token.undeclare().await.unwrap();
        session.close().await.unwrap();
        seen
    });
    for (tick, latest) in &stamps_seen_while_thinking {
        assert!(latest <= tick, "world went past tick {tick} (to {latest}) without its commander's command");
    }
    assert!(up.terminate());
}

/// The PNG's pixels (RGB8) and its size.
fn rgb_png(path: &std::path::Path) -> (u32, u32, Vec<u8>) {
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(path).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!(info.color_type, png::ColorType::Rgb, "{}", path.display());
    buf.truncate(info.buffer_size());
    (info.width, info.height, buf)
}

#[test]
fn sim_snapshot_is_rendered_by_mujoco_offscreen_and_shows_the_lid_move() {
    let rig = TestRig::new("it-snapshot", 200);
    let mut pictures = Vec::new();
    for (pose, lid) in [("grasp", "(closed)"), ("flick", "(open)")] {
        let out = rig.dir.path().join(format!("{pose}.png"));
        let said = rig.run(&["sim", "snapshot", "--pose", pose, "--out", out.to_str().unwrap()]);
        assert!(said.contains("(rendered by MuJoCo)") && said.trim_end().ends_with(lid), "{said}");
        let (w, h, rgb) = rgb_png(&out);
        assert_eq!((w, h), (1280, 624));
        // A rendering, not the outline drawing: lit and shaded, so thousands of colours, on
        // MuJoCo's black background below the white title band.
        let colours: std::collections::HashSet<&[u8]> = rgb.chunks_exact(3).collect();
        assert!(colours.len() > 2000, "{} colours in {pose}", colours.len());
        let px = |x: u32, y: u32| &rgb[((y * w + x) * 3) as usize..((y * w + x) * 3 + 3) as usize];
        assert_eq!(px(4, h - 4), [0, 0, 0]);
        assert_eq!(px(w - 4, 4), [255, 255, 255]);
        pictures.push(rgb);
    }
    // The lid is orange: shut, the front view sees little more than its edge (about 260
    // pixels); flipped open it faces the camera (about 4000), elsewhere in the picture.
    let lid = |rgb: &[u8]| -> Vec<usize> {
        rgb.chunks_exact(3)
            .enumerate()
            .filter(|(_, p)| p[0] > 120 && p[1] > 40 && p[1] < 110 && p[2] < 50)
            .map(|(i, _)| i)
            .collect()
    };
    let (shut, open) = (lid(&pictures[0]), lid(&pictures[1]));
    assert!(
        shut.len() > 100 && open.len() > 5 * shut.len(),
        "lid pixels: {} shut, {} open",
        shut.len(),
        open.len()
    );
    let moved = open.iter().filter(|i| shut.binary_search(i).is_err()).count();
    assert!(moved > open.len() / 2, "{moved} of {} lid pixels moved", open.len());
}

#[test]
fn bench_sim_times_every_run_of_both_modes_and_the_world_misses_no_tick() {
    let rig = TestRig::new("it-bench-sim", 200);
    // JSON on stdout alone: what the host took goes to stderr.
    let out = rig.run_dev(&["bench", "sim", "--runs", "3", "--seconds", "2", "--json"]);
    let report: serde_json::Value = serde_json::from_str(out.trim()).unwrap();
    assert_eq!(report["runs"], 3, "{report}");
    assert_eq!(
        report["deadline_misses"], 0,
        "in lockstep with a commander that answers every tick: {report}"
    );
    for mode in ["alone", "lockstep"] {
        let runs: Vec<f64> = report[format!("{mode}_rtf_runs")]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r.as_f64().unwrap())
            .collect();
        assert_eq!(runs.len(), 3, "{mode}: {report}");
        assert!(runs.iter().all(|r| r.is_finite() && *r > 0.0), "{mode}: {report}");
        // The reported figure is the middle run.
        let mut sorted = runs.clone();
        sorted.sort_by(f64::total_cmp);
        assert_eq!(report[format!("{mode}_rtf")].as_f64().unwrap(), sorted[1], "{mode}: {report}");
    }
}
