//! `eval --lanes N`: the models split over N rigs that run side by side, each its own hub,
//! world, supervisor, encoder and policy, all storing into the one results database. A
//! trial's outcome depends on its protocol slot, seed and model only (the world is reset for
//! every trial), so the table is the one a single rig gives, sooner: on this machine the
//! closed loop waits on round trips between processes more than on the CPU.
//!
//! Each lane is an [`eval::run`](crate::eval) of this process on its own bus (a rig id of its
//! own, a hub on a free loopback port); only the services it starts are processes of their
//! own.

use anyhow::bail;
use blindswitch_bus::cli::BusArgs;

use crate::eval::{Evaluation, Report};

/// Runs `evaluation`'s models on `lanes` rigs at once and prints the table of the results
/// database.
pub(crate) async fn eval_lanes(bus: &BusArgs, lanes: usize, evaluation: &Evaluation) -> anyhow::Result<()> {
    let started = blindswitch_bus::clock::wall_instant();
    let profile = bus.profile()?;
    if profile.zenoh.tls.is_some() {
        bail!("--lanes starts a hub per rig on loopback TCP: it does not run on a secured (TLS) rig profile; use --lanes 1");
    }
    let models = &evaluation.models;
    let lanes = lanes.min(models.len()).max(1);
    let mut runs = Vec::new();
    for k in 0..lanes {
        let group: Vec<_> = models.iter().skip(k).step_by(lanes).cloned().collect();
        let port = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
        let lane = format!("{}-{}", profile.rig, k + 1);
        let mut b = bus.clone();
        b.rig_id = Some(lane.clone());
        b.hub_listen = vec![format!("tcp/127.0.0.1:{port}")];
        b.connect = vec![format!("tcp/127.0.0.1:{port}")];
        let names: Vec<String> = group.iter().map(|m| m.display().to_string()).collect();
        println!("rig {lane}: {}", names.join(", "));
        let part = Evaluation { models: group, ..evaluation.clone() };
        runs.push(async move {
            let result = crate::eval::run(&b, &part, &Report::Lane(lane.clone())).await;
            (lane, result)
        });
    }
    let protocol = &evaluation.protocol;
    let db = &evaluation.db;
    let planned = protocol.plan().len() * models.len();
    let pb = crate::progress::bar(planned, &format!("{lanes} rigs"));
    let ticker = tokio::spawn({
        let (pb, db, protocol) = (pb.clone(), db.clone(), protocol.name.clone());
        async move {
            loop {
                pb.set_position(blindswitch_results::store::stored_count(&db, Some(&protocol)) as u64);
                tokio::time::sleep(std::time::Duration::from_secs(1)).await;
            }
        }
    });
    let results = futures_util::future::join_all(runs).await;
    ticker.abort();
    pb.finish_and_clear();
    let failed: Vec<String> = results
        .into_iter()
        .filter_map(|(lane, result)| result.err().map(|e| format!("rig {lane}: {e:#}")))
        .collect();
    if !failed.is_empty() {
        bail!("the evaluation failed on {}; run the same command again to resume", failed.join("; "));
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
