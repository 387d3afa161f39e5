//! `eval --lanes N`: the models split over N rigs that run side by side, each its own hub,
//! world, supervisor, encoder and policy (a child `eval` per rig), all storing into the one
//! results database. A trial's outcome depends on its protocol slot, seed and model only (the
//! world is reset for every trial), so the table is the one a single rig gives, sooner: on
//! this machine the closed loop waits on round trips between processes more than on the CPU.

use std::path::PathBuf;
use std::process::Stdio;

use anyhow::{bail, Context};
use blindswitch_bus::cli::BusArgs;
use blindswitch_supervisor::protocol::Protocol;
use tokio::io::{AsyncBufReadExt, BufReader};

/// Runs `models` on `lanes` rigs at once and prints the table of the results database.
pub(crate) async fn eval_lanes(
    bus: &BusArgs,
    lanes: usize,
    models: &[PathBuf],
    protocol_path: &std::path::Path,
    protocol: &Protocol,
    db: &std::path::Path,
) -> anyhow::Result<()> {
    let started = blindswitch_bus::clock::wall_instant();
    let profile = bus.profile()?;
    if profile.zenoh.tls.is_some() {
        bail!("--lanes starts a hub per rig on loopback TCP: it does not run on a secured (TLS) rig profile; use --lanes 1");
    }
    let lanes = lanes.min(models.len()).max(1);
    let exe = std::env::current_exe().context("cannot find this program to start the lanes")?;
    let mut children = Vec::new();
    let mut forwards = tokio::task::JoinSet::new();
    for k in 0..lanes {
        let group: Vec<String> =
            models.iter().skip(k).step_by(lanes).map(|m| m.display().to_string()).collect();
        let port = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
        let lane = format!("{}-{}", profile.rig, k + 1);
        let mut b = bus.clone();
        b.rig_id = Some(lane.clone());
        b.hub_listen = vec![format!("tcp/127.0.0.1:{port}")];
        b.connect = vec![format!("tcp/127.0.0.1:{port}")];
        let mut command = tokio::process::Command::new(&exe);
        command
            .arg("eval")
            .arg("--models")
            .arg(group.join(","))
            .arg("--protocol")
            .arg(protocol_path)
            .arg("--db")
            .arg(db)
            .envs(b.to_env())
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .kill_on_drop(true);
        crate::up::stop_with_parent(&mut command);
        let mut child = command.spawn().with_context(|| format!("cannot start the eval of rig {lane}"))?;
        println!("rig {lane}: {}", group.join(", "));
        // What a lane says about its trials and errors comes through, named; its own table
        // (of the database so far) does not: the table of all lanes follows at the end.
        if let Some(out) = child.stdout.take() {
            let lane = lane.clone();
            forwards.spawn(async move {
                let mut lines = BufReader::new(out).lines();
                while let Ok(Some(line)) = lines.next_line().await {
                    let keep = [
                        "aborted:",
                        "already stored",
                        "latency",
                        "step time inside",
                        "; policy ",
                        "wall time",
                        "warning",
                    ];
                    if keep.iter().any(|k| line.contains(k)) {
                        println!("[{lane}] {line}");
                    }
                }
            });
        }
        if let Some(err) = child.stderr.take() {
            let lane = lane.clone();
            forwards.spawn(async move {
                let mut lines = BufReader::new(err).lines();
                while let Ok(Some(line)) = lines.next_line().await {
                    eprintln!("[{lane}] {line}");
                }
            });
        }
        children.push((lane, child));
    }
    let planned = protocol.plan().len() * models.len();
    let pb = crate::progress::bar(planned, &format!("{lanes} rigs"));
    let mut failed = Vec::new();
    for (lane, mut child) in children {
        let status = loop {
            if let Some(status) = child.try_wait()? {
                break status;
            }
            pb.set_position(blindswitch_results::store::stored_count(db, Some(&protocol.name)) as u64);
            tokio::time::sleep(std::time::Duration::from_secs(1)).await;
        };
        if !status.success() {
            failed.push(format!("rig {lane} ({status})"));
        }
    }
    while forwards.join_next().await.is_some() {}
    pb.finish_and_clear();
    if !failed.is_empty() {
        bail!(
            "the evaluation on {} failed (its error is above); run the same command again to resume",
            failed.join(", ")
        );
    }
    let store = blindswitch_results::store::Store::open(db)?;
    let rows = store.query(&Default::default())?;
    println!("\nTable I: {} ({} trials per model), simulation", protocol.name, protocol.plan().len());
    print!("{}", blindswitch_results::table::render(&blindswitch_results::table::table(&rows)));
    println!(
        "wall time {:.1} s on {lanes} rigs side by side; results in {}",
        started.elapsed().as_secs_f64(),
        db.display()
    );
    Ok(())
}
