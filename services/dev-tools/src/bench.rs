//! `bench bus`: round-trip latency between two processes over TCP loopback, through the
//! typed runtime and through raw Zenoh, so the runtime's overhead is visible.
#![allow(clippy::disallowed_methods, reason = "benchmarks measure wall time")]

use std::process::Stdio;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use blindswitch_bus::cli::BusArgs;
use blindswitch_bus::{shutdown, Node, RigProfile};
use blindswitch_schemas::keys::Topic;
use blindswitch_schemas::{encode, Ping};
use tokio::io::{AsyncBufReadExt, BufReader};
use tokio::process::Command;

/// How long one round trip may take before it counts as lost.
const LOST_AFTER: Duration = Duration::from_secs(1);

/// Benchmarks.
///
/// Examples:
///   blindswitch-dev bench bus
///   blindswitch-dev bench bus --count 10000 --sizes 64,4500,65536 --json
///   blindswitch-dev bench sim
///   blindswitch-dev bench train              # s/epoch, batch 40 x 600 steps
///   blindswitch-dev bench infer              # us per online step
///   blindswitch-dev bench hand               # the hand driver's 333 Hz loop over cannelloni
#[derive(Debug, clap::Args)]
#[command(verbatim_doc_comment)]
pub struct BenchArgs {
    #[command(subcommand)]
    which: Benchmark,
}

#[derive(Debug, clap::Subcommand)]
enum Benchmark {
    /// Round-trip latency of typed messages between two processes, next to raw Zenoh.
    Bus {
        /// Round trips measured per path and size.
        #[arg(long, default_value_t = 2000)]
        count: usize,
        /// Round trips before measuring.
        #[arg(long, default_value_t = 200)]
        warmup: usize,
        /// Message sizes on the wire, in bytes (4500 is about one tactile frame).
        #[arg(long, value_delimiter = ',', default_values_t = [64usize, 4500])]
        sizes: Vec<usize>,
        /// How the two processes meet: `peer` (directly, as services on the rig machine),
        /// `hub` (both clients of a hub, plain TCP) or `tls` (both clients of a secured hub:
        /// mutual TLS, access control, certificates made for the run).
        #[arg(long, value_enum, default_value_t = BusTransport::Peer)]
        transport: BusTransport,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Seconds per training epoch of the attention-LSTM (forward + backward + Adam), default
    /// shape, synthetic data.
    Train {
        /// Sequences per batch.
        #[arg(long, default_value_t = 40)]
        batch: usize,
        /// Steps per sequence.
        #[arg(long, default_value_t = 600)]
        steps: usize,
        /// Epochs measured.
        #[arg(long, default_value_t = 10)]
        epochs: usize,
        /// Shards computed in parallel (threads).
        #[arg(long, default_value_t = 2)]
        shards: usize,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Microseconds per online step of the attention-LSTM at batch 1.
    Infer {
        /// Steps measured.
        #[arg(long, default_value_t = 100_000)]
        steps: usize,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// The hand driver service's control loop against an emulated Allegro Hand streaming
    /// every 3 ms over cannelloni on loopback: cycles per second, the period between
    /// position sets, and positions in -> torques out.
    Hand {
        /// Seconds measured.
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// The echo side of `bench bus` (started by it, in another process).
    #[command(hide = true)]
    BusEcho,
    /// Sim seconds per wall second of a 90 s trial: the world alone, and world in lockstep
    /// with a command source in another process; the median of several runs of each.
    Sim {
        /// Sim seconds per run.
        #[arg(long, default_value_t = 90.0)]
        seconds: f64,
        /// Runs of each mode (the lockstep runs follow each other in one session).
        #[arg(long, default_value_t = 5, value_parser = clap::value_parser!(u32).range(1..))]
        runs: u32,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// A command source for world in lockstep: answers every policy tick's HandState
    /// with a HandCommand stamped for that tick (started by `bench sim`, or by hand).
    #[command(hide = true)]
    SimCommander {
        /// Stop after this many ticks (default: run until stopped).
        #[arg(long)]
        ticks: Option<u64>,
        /// Wall time to spend on each tick before answering, in milliseconds (a slow policy).
        #[arg(long, default_value_t = 0)]
        think_ms: u64,
        /// Time the ticks after the world's free start in spans of this many ticks, and
        /// report each span's wall time (`bench sim`).
        #[arg(long)]
        span_ticks: Option<u64>,
    },
}

pub async fn bench(bus: &BusArgs, args: BenchArgs) -> anyhow::Result<()> {
    // The benchmarks that time something say what the host took meanwhile.
    let timed = match &args.which {
        Benchmark::Bus { json, .. }
        | Benchmark::Train { json, .. }
        | Benchmark::Infer { json, .. }
        | Benchmark::Sim { json, .. }
        | Benchmark::Hand { json, .. } => Some(*json),
        Benchmark::BusEcho | Benchmark::SimCommander { .. } => None,
    };
    let start = blindswitch_rig::host::CpuTimes::now();
    let result = run(bus, args).await;
    if let (Ok(()), Some(json)) = (&result, timed) {
        blindswitch_rig::host::report_since(start, json);
    }
    result
}

async fn run(bus: &BusArgs, args: BenchArgs) -> anyhow::Result<()> {
    match args.which {
        Benchmark::Bus { count, warmup, sizes, transport, json } => {
            bus_bench(bus, count, warmup, &sizes, transport, json).await
        }
        Benchmark::Train { batch, steps, epochs, shards, json } => {
            crate::bench_model::train_bench(batch, steps, epochs, shards, json)
        }
        Benchmark::Infer { steps, json } => crate::bench_model::infer_bench(steps, json),
        Benchmark::BusEcho => bus_echo(bus).await,
        Benchmark::Sim { seconds, runs, json } => sim_bench(bus, seconds, runs, json).await,
        Benchmark::Hand { seconds, json } => hand_bench(bus, seconds, json).await,
        Benchmark::SimCommander { ticks, think_ms, span_ticks } => {
            sim_commander(bus, ticks, think_ms, span_ticks).await
        }
    }
}

/// A scripted motion for benchmarks: the grasp posture with a slow sine on every joint.
fn scripted(base: &[f64; 16], t_ns: u64) -> [f64; 16] {
    let t = t_ns as f64 * 1e-9;
    std::array::from_fn(|j| base[j] + 0.1 * (0.5 * t + j as f64).sin())
}

fn grasp_posture() -> anyhow::Result<[f64; 16]> {
    let catalog = blindswitch_sim::Catalog::embedded();
    let bottle = catalog.get("trained-a").context("trained-a is not in the catalog")?;
    Ok(blindswitch_sim::Scene::new(bottle)?.placement.grasp_rad)
}

async fn sim_commander(
    bus: &BusArgs,
    ticks: Option<u64>,
    think_ms: u64,
    span_ticks: Option<u64>,
) -> anyhow::Result<()> {
    use blindswitch_schemas::timing::TICK_NS;
    use blindswitch_schemas::{CommandMode, HandCommand, HandState};
    let profile = bus.profile()?;
    let node = Node::start(&profile, "commander").await?;
    let mut states = node.subscribe_latest::<HandState>(Topic::HandState).await?;
    let commands = node.publisher::<HandCommand>(Topic::HandCommand).await?;
    let base = grasp_posture()?;
    let cancel = shutdown::on_signals();
    println!("ready");
    let mut answered = 0;
    let mut first_tick = None;
    let mut last_tick = None;
    let mut gaps: Vec<u64> = Vec::new();
    // The spans timed for `bench sim`, from the first tick past the world's free start: in
    // sim time and in this process's wall time, so that the benchmark needs no watcher of its
    // own on the bus and the world serves the same subscribers as without it. Each is a line
    // as soon as it ends, so the benchmark can stop both sides once it has enough.
    let mut span_start: Option<(u64, Instant)> = None;
    while ticks.is_none_or(|n| answered < n) {
        let state = tokio::select! {
            s = states.recv() => s?,
            _ = cancel.cancelled() => break,
        };
        let tick = state.stamp_ns / TICK_NS * TICK_NS;
        if last_tick == Some(tick) {
            continue;
        }
        if let Some(last) = last_tick {
            gaps.push(tick.saturating_sub(last) / TICK_NS);
        }
        first_tick.get_or_insert(tick);
        last_tick = Some(tick);
        if let Some(every) = span_ticks {
            match span_start {
                None if tick > 2 * TICK_NS => span_start = Some((tick, Instant::now())),
                Some((from, at)) if tick - from >= every * TICK_NS => {
                    let now = Instant::now();
                    println!(
                        "{}",
                        serde_json::json!({"span_sim_ns": tick - from, "span_wall_s": (now - at).as_secs_f64()})
                    );
                    span_start = Some((tick, now));
                }
                _ => {}
            }
        }
        if think_ms > 0 {
            tokio::time::sleep(Duration::from_millis(think_ms)).await;
        }
        let mut command = HandCommand {
            mode: CommandMode::Position,
            target_rad: scripted(&base, tick),
            ..Default::default()
        };
        commands.publish(tick, &mut command).await?;
        answered += 1;
    }
    // In lockstep every tick is answered in turn (gaps of 1). Until world has seen the first
    // command it runs free, so the first gaps can be larger.
    println!(
        "{}",
        serde_json::json!({"ticks": answered, "first_tick_ns": first_tick, "last_tick_ns": last_tick, "tick_gaps": gaps})
    );
    node.close().await;
    Ok(())
}

async fn sim_bench(bus: &BusArgs, seconds: f64, runs: u32, json: bool) -> anyhow::Result<()> {
    use blindswitch_schemas::timing::{FRAME_NS, TICK_NS};
    let sim_ns = (seconds * 1e9) as u64;
    let sim_ticks = sim_ns.div_ceil(TICK_NS).max(1);
    let progress = blindswitch_rig::progress::bar(2 * runs as usize, "bench sim");
    progress.set_message("world alone");

    // (a) The world alone: physics, the hand driver at 333 Hz, the skin at 100 Hz, scripted
    // 10 Hz commands; no bus. One rig, `runs` spans of `seconds` one after the other.
    let catalog = blindswitch_sim::Catalog::embedded();
    let bottle = catalog.get("trained-a").context("trained-a is not in the catalog")?;
    let scene = blindswitch_sim::Scene::new(bottle)?;
    let base = scene.placement.grasp_rad;
    let world = blindswitch_sim::World::with_scene(scene, 0.0, 0)?;
    let mut rig = blindswitch_sim::Rig::new(world, Default::default(), Default::default());
    let mut alone = Vec::new();
    for _ in 0..runs {
        let until = rig.time_ns() + sim_ticks * TICK_NS;
        let t0 = Instant::now();
        while rig.time_ns() < until {
            if rig.time_ns() % TICK_NS == 0 {
                rig.set_targets(&scripted(&base, rig.time_ns()));
            }
            rig.advance(FRAME_NS)?;
            let _ = rig.world_mut().tactile();
        }
        alone.push((sim_ticks * TICK_NS) as f64 * 1e-9 / t0.elapsed().as_secs_f64());
        progress.inc(1);
    }

    // (b) world in lockstep on the bus, with the commander in another process, which times
    // `runs` spans of `seconds` (so the world has no subscriber of the benchmark's own).
    progress.set_message("world in lockstep");
    let mut profile = bus.profile()?;
    let port = free_port()?;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    profile.apply(&blindswitch_bus::BusOverrides::own_hub("bench-sim", &endpoint))?;
    let hub = blindswitch_bus::Hub::start(&profile, &blindswitch_rig::registry::access_table()).await?;
    let cancel = tokio_util::sync::CancellationToken::new();
    let world_node = Node::start(&profile, blindswitch_world::SERVICE).await?;
    let world_profile = profile.clone();
    let world_cancel = cancel.clone();
    // On a runtime of its own, the one a world process runs on (`blindswitch service world`).
    let (done, world) = tokio::sync::oneshot::channel();
    std::thread::Builder::new().name("world".into()).spawn(move || {
        let report = blindswitch_rig::registry::service_runtime(blindswitch_world::SERVICE)
            .context("cannot start the world's runtime")
            .and_then(|runtime| {
                runtime.block_on(blindswitch_world::run(world_node, &world_profile, world_cancel))
            });
        let _ = done.send(report);
    })?;
    let span = sim_ticks.to_string();
    let (mut child, mut lines) = spawn_helper(
        "commander",
        &[
            "bench",
            "sim-commander",
            "--rig",
            &bus.rig,
            "--rig-id",
            "bench-sim",
            "--connect",
            &endpoint,
            "--span-ticks",
            &span,
        ],
    )
    .await?;
    let mut lockstep = Vec::new();
    while lockstep.len() < runs as usize {
        let line = lines.next_line().await.context("cannot read the commander's spans")?;
        let line = line.context("the commander ended before it had timed every span")?;
        let span: serde_json::Value = serde_json::from_str(&line)
            .with_context(|| format!("the commander's span is not JSON: {line}"))?;
        let sim =
            span["span_sim_ns"].as_u64().with_context(|| format!("a span without span_sim_ns: {line}"))?;
        let wall =
            span["span_wall_s"].as_f64().with_context(|| format!("a span without span_wall_s: {line}"))?;
        lockstep.push(sim as f64 * 1e-9 / wall);
        progress.inc(1);
    }
    // Killed, not stopped: a commander leaving the bus while the world still publishes to it
    // has Zenoh log every sample that arrives after its subscriber went.
    let _ = child.start_kill();
    cancel.cancel();
    let report = world.await.context("the world thread ended without a report")??;
    hub.close().await;
    progress.finish_and_clear();

    let (alone_rtf, lockstep_rtf) = (RunRange::of(&alone), RunRange::of(&lockstep));
    if json {
        println!(
            "{}",
            serde_json::json!({"sim_s": seconds, "runs": runs,
                "alone_rtf": alone_rtf.median, "alone_rtf_runs": alone,
                "lockstep_rtf": lockstep_rtf.median, "lockstep_rtf_runs": lockstep,
                "deadline_misses": report.deadline_misses})
        );
    } else {
        println!(
            "sim real-time factor: {runs} runs of {seconds} s of sim time each (trained-a, scripted 10 Hz commands)"
        );
        println!("{:<34} {:>8} {:>8} {:>8}", "mode", "median", "min", "max");
        for (mode, rtf) in [("(a) world alone", alone_rtf), ("(b) lockstep, commander process", lockstep_rtf)]
        {
            println!("{mode:<34} {:>7.1}x {:>7.1}x {:>7.1}x", rtf.median, rtf.min, rtf.max);
        }
        println!("deadline misses in (b): {}", report.deadline_misses);
    }
    Ok(())
}

/// Median and range of a benchmark's runs (the bus's `Spread` is median and p99 of samples).
#[derive(Debug, Clone, Copy)]
struct RunRange {
    median: f64,
    min: f64,
    max: f64,
}

impl RunRange {
    /// Of a non-empty list.
    fn of(values: &[f64]) -> RunRange {
        let mut sorted = values.to_vec();
        sorted.sort_by(f64::total_cmp);
        let n = sorted.len();
        let median = if n % 2 == 1 { sorted[n / 2] } else { (sorted[n / 2 - 1] + sorted[n / 2]) / 2.0 };
        RunRange { median, min: sorted[0], max: sorted[n - 1] }
    }
}

fn raw_key(profile: &RigProfile, dir: &str) -> String {
    profile.rig.untyped_key(if dir == "ping" { Topic::BenchPing } else { Topic::BenchPong })
}

/// The echo process: returns every typed ping as a typed pong and every raw ping as raw bytes.
async fn bus_echo(bus: &BusArgs) -> anyhow::Result<()> {
    let profile = bus.profile()?;
    let node = Node::start(&profile, "bench-echo").await?;
    let mut pings = node.subscribe_queue::<Ping>(Topic::BenchPing, 1024).await?;
    let pongs = node.publisher::<Ping>(Topic::BenchPong).await?;

    let session = node.session().clone();
    let raw_pong = session
        .declare_publisher(raw_key(&profile, "pong"))
        .express(true)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let (tx, mut rx) = tokio::sync::mpsc::channel::<Vec<u8>>(1024);
    // Forward through a channel: publishing inside a Zenoh callback can stall its receive path.
    let _raw_ping = session
        .declare_subscriber(raw_key(&profile, "ping"))
        .callback(move |s| {
            let _ = tx.try_send(s.payload().to_bytes().into_owned());
        })
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    println!("ready");
    let cancel = shutdown::on_signals();
    loop {
        tokio::select! {
            ping = pings.recv() => pongs.put(&ping?).await?,
            bytes = rx.recv() => match bytes {
                Some(b) => raw_pong.put(b).await.map_err(|e| anyhow::anyhow!("{e}"))?,
                None => break,
            },
            _ = cancel.cancelled() => break,
        }
    }
    drop(raw_pong);
    node.close().await;
    Ok(())
}

struct Stats {
    path: &'static str,
    size: usize,
    median_us: f64,
    p99_us: f64,
    mean_us: f64,
    lost: usize,
}

fn stats(path: &'static str, size: usize, mut samples: Vec<Duration>, lost: usize) -> Stats {
    samples.sort();
    let us = |d: Duration| d.as_secs_f64() * 1e6;
    let at = |q: f64| {
        samples.get(((samples.len() as f64 - 1.0) * q).round() as usize).copied().unwrap_or_default()
    };
    let mean = samples.iter().map(|d| us(*d)).sum::<f64>() / samples.len().max(1) as f64;
    Stats { path, size, median_us: us(at(0.5)), p99_us: us(at(0.99)), mean_us: mean, lost }
}

/// Starts this program with `args` in another process and waits for it to print `ready`.
/// A helper process started from this program, and the lines of its stdout after "ready".
async fn spawn_helper(
    what: &str,
    args: &[&str],
) -> anyhow::Result<(tokio::process::Child, tokio::io::Lines<BufReader<tokio::process::ChildStdout>>)> {
    let exe =
        std::env::current_exe().with_context(|| format!("cannot find this program to start the {what}"))?;
    let mut child = Command::new(exe)
        .args(args)
        .stdout(Stdio::piped())
        .stdin(Stdio::null())
        .kill_on_drop(true)
        .spawn()
        .with_context(|| format!("cannot start the {what}"))?;
    let stdout = child.stdout.take().with_context(|| format!("the {what} has no stdout"))?;
    let mut lines = BufReader::new(stdout).lines();
    match tokio::time::timeout(Duration::from_secs(30), lines.next_line()).await {
        Ok(Ok(Some(line))) if line == "ready" => Ok((child, lines)),
        other => bail!("the {what} did not get ready: {other:?}"),
    }
}

fn free_port() -> anyhow::Result<u16> {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").context("cannot find a free port")?;
    Ok(listener.local_addr()?.port())
}

/// How the two processes of `bench bus` meet.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum BusTransport {
    /// Directly, peer to peer over TCP.
    Peer,
    /// Through a hub, both clients, TCP.
    Hub,
    /// Through a secured hub, both clients, mutual TLS and access control.
    Tls,
}

async fn bus_bench(
    bus: &BusArgs,
    count: usize,
    warmup: usize,
    sizes: &[usize],
    transport: BusTransport,
    json: bool,
) -> anyhow::Result<()> {
    let mut profile = bus.profile()?;
    let port = free_port()?;
    let proto = if transport == BusTransport::Tls { "tls" } else { "tcp" };
    let endpoint = format!("{proto}/127.0.0.1:{port}");
    let certs = tempfile::tempdir().context("a folder for the run's certificates")?;
    let mut args = vec!["bench".to_owned(), "bus-echo".into(), "--rig".into(), bus.rig.clone()];
    if let Some(id) = &bus.rig_id {
        args.extend(["--rig-id".into(), id.clone()]);
    }
    let _hub = match transport {
        BusTransport::Peer => {
            // Two peers talking directly, as services do once the hub has introduced them.
            profile.zenoh.connect = vec![];
            profile.zenoh.listen = vec![endpoint.clone()];
            args.extend(["--connect".into(), endpoint.clone(), "--listen".into(), "tcp/127.0.0.1:0".into()]);
            None
        }
        BusTransport::Hub | BusTransport::Tls => {
            if transport == BusTransport::Tls {
                blindswitch_rig::certs::init(certs.path(), &profile.rig, &[], false, 1)?;
                profile.zenoh.tls =
                    Some(blindswitch_bus::profile::TlsSettings { dir: certs.path().into(), identity: None });
                args.extend(["--tls-dir".into(), certs.path().display().to_string()]);
            }
            profile.zenoh.mode = Some(blindswitch_bus::ZenohMode::Client);
            profile.zenoh.connect = vec![endpoint.clone()];
            profile.zenoh.listen = vec![];
            profile.hub.listen = vec![endpoint.clone()];
            args.extend([
                "--mode".into(),
                "client".into(),
                "--connect".into(),
                endpoint.clone(),
                "--hub-listen".into(),
                endpoint.clone(),
                "--listen".into(),
                format!("{proto}/127.0.0.1:0"),
            ]);
            Some(blindswitch_bus::Hub::start(&profile, &blindswitch_rig::registry::access_table()).await?)
        }
    };
    let node = Node::start(&profile, "bench").await?;
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let (mut child, _lines) = spawn_helper("echo process", &args).await?;

    let pings = node.publisher::<Ping>(Topic::BenchPing).await?;
    let mut pongs = node.subscribe_queue::<Ping>(Topic::BenchPong, 1024).await?;
    let session = node.session().clone();
    let raw_ping = session
        .declare_publisher(raw_key(&profile, "ping"))
        .express(true)
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let (tx, mut raw_pongs) = tokio::sync::mpsc::channel::<usize>(1024);
    let _raw_pong = session
        .declare_subscriber(raw_key(&profile, "pong"))
        .callback(move |s| {
            let _ = tx.try_send(s.payload().len());
        })
        .await
        .map_err(|e| anyhow::anyhow!("{e}"))?;

    let mut results = Vec::new();
    for &size in sizes {
        // Raw Zenoh: the same number of bytes, no encoding or decoding.
        let bytes = vec![0x5au8; size];
        let mut samples = Vec::with_capacity(count);
        let mut lost = 0;
        for i in 0..warmup + count {
            let t0 = Instant::now();
            raw_ping.put(bytes.clone()).await.map_err(|e| anyhow::anyhow!("{e}"))?;
            match tokio::time::timeout(LOST_AFTER, raw_pongs.recv()).await {
                Ok(Some(_)) if i >= warmup => samples.push(t0.elapsed()),
                Ok(Some(_)) => {}
                Ok(None) => bail!("raw pong subscription ended"),
                Err(_) if i >= warmup => lost += 1,
                Err(_) => {}
            }
        }
        results.push(stats("raw zenoh", size, samples, lost));

        // Typed: encode, publish, decode and validate on both sides.
        // The source is part of the wire size; the publisher writes this same one.
        let mut ping = Ping { source: node.source().to_owned(), ..Default::default() };
        let base = encode(&ping)?.len();
        ping.payload = vec![0x5a; size.saturating_sub(base)];
        let mut samples = Vec::with_capacity(count);
        let mut lost = 0;
        for i in 0..warmup + count {
            let t0 = Instant::now();
            pings.publish(0, &mut ping).await?;
            let want = ping.seq;
            let got = tokio::time::timeout(LOST_AFTER, async {
                loop {
                    let pong = pongs.recv().await?;
                    if pong.seq == want {
                        return Ok::<_, blindswitch_bus::BusError>(());
                    }
                }
            })
            .await;
            match got {
                Ok(Ok(())) if i >= warmup => samples.push(t0.elapsed()),
                Ok(Ok(())) => {}
                Ok(Err(e)) => return Err(e.into()),
                Err(_) if i >= warmup => lost += 1,
                Err(_) => {}
            }
        }
        results.push(stats("typed", size.max(base), samples, lost));
    }
    let _ = child.start_kill();
    node.close().await;

    if json {
        let rows: Vec<_> = results
            .iter()
            .map(|s| {
                serde_json::json!({"path": s.path, "bytes": s.size, "median_us": s.median_us,
                    "p99_us": s.p99_us, "mean_us": s.mean_us, "lost": s.lost, "count": count})
            })
            .collect();
        println!("{}", serde_json::Value::Array(rows));
    } else {
        let how = match transport {
            BusTransport::Peer => "peer to peer, TCP",
            BusTransport::Hub => "both clients of a hub, TCP",
            BusTransport::Tls => "both clients of a secured hub, mutual TLS + access control",
        };
        println!("bus round trip: 2 processes on loopback, {how}, {count} round trips per row");
        println!(
            "{:<10} {:>7} {:>10} {:>10} {:>10} {:>6}",
            "path", "bytes", "median_us", "p99_us", "mean_us", "lost"
        );
        for s in &results {
            println!(
                "{:<10} {:>7} {:>10.1} {:>10.1} {:>10.1} {:>6}",
                s.path, s.size, s.median_us, s.p99_us, s.mean_us, s.lost
            );
        }
    }
    Ok(())
}

/// An emulated Allegro Hand on its own thread, streaming a slow sine on every joint every
/// 3 ms of wall time, until `stop`.
fn emulated_hand(
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
) -> anyhow::Result<(std::net::SocketAddr, std::thread::JoinHandle<anyhow::Result<()>>)> {
    let mut can = blindswitch_can::Cannelloni::listen("127.0.0.1:0".parse()?)?;
    let at = can.local_addr()?;
    let thread = std::thread::spawn(move || -> anyhow::Result<()> {
        let mut hand = blindswitch_allegro_can::Emulator::new(0);
        let t0 = Instant::now();
        let mut next = t0;
        while !stop.load(std::sync::atomic::Ordering::Relaxed) {
            // A socket timeout is rounded up to the kernel's tick (4 ms at 250 Hz): sleep to
            // the next millisecond instead, then take what came without waiting.
            std::thread::sleep(next.saturating_duration_since(Instant::now()));
            let now_ns = t0.elapsed().as_nanos() as u64;
            let t = now_ns as f64 * 1e-9;
            hand.serve(&mut can, now_ns, &std::array::from_fn(|j| 0.3 + 0.1 * (t + j as f64).sin()))?;
            next += Duration::from_millis(1);
        }
        Ok(())
    });
    Ok((at, thread))
}

async fn hand_bench(bus: &BusArgs, seconds: f64, json: bool) -> anyhow::Result<()> {
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let (at, emulator) = emulated_hand(stop.clone())?;
    let mut profile = RigProfile::load("emulated")?;
    let port = free_port()?;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    profile.apply(&blindswitch_bus::BusOverrides {
        zenoh_config: bus.zenoh_config.clone(),
        ..blindswitch_bus::BusOverrides::own_hub("bench-hand", &endpoint)
    })?;
    profile.set_value(&blindswitch_hand::HandSettings::override_bus(&format!("cannelloni:{at}")))?;
    let hub = blindswitch_bus::Hub::start(&profile, &blindswitch_rig::registry::access_table()).await?;
    let cancel = tokio_util::sync::CancellationToken::new();
    let node = Node::start(&profile, blindswitch_hand::SERVICE).await?;
    let (p, c) = (profile.clone(), cancel.clone());
    let driver = tokio::spawn(async move { blindswitch_hand::run(node, &p, c).await });
    tokio::time::sleep(Duration::from_secs_f64(seconds)).await;
    cancel.cancel();
    let report = driver.await.context("hand driver task")??;
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    emulator.join().map_err(|_| anyhow::anyhow!("the emulated hand panicked"))??;
    hub.close().await;
    let s = &report.stats;
    let rate = s.cycles as f64 / seconds;
    if json {
        println!(
            "{}",
            serde_json::json!({
                "seconds": seconds, "cycles": s.cycles, "cycles_per_s": rate,
                "period_us": {"median": s.period_us.median, "p99": s.period_us.p99},
                "processing_us": {"median": s.processing_us.median, "p99": s.processing_us.p99},
                "stalls": s.stalls, "published": report.published,
            })
        );
    } else {
        println!("hand driver loop, emulated Allegro v4 over cannelloni on loopback, {seconds} s:");
        println!(
            "  {:.0} cycles/s ({} cycles, {} stalls, {} HandState published)",
            rate, s.cycles, s.stalls, report.published
        );
        println!(
            "  period between position sets: median {:.0} us, p99 {:.0} us (the hand streams every 3000 us)",
            s.period_us.median, s.period_us.p99
        );
        println!(
            "  positions in -> torques out:  median {:.1} us, p99 {:.1} us",
            s.processing_us.median, s.processing_us.p99
        );
    }
    Ok(())
}
