//! `up`, `service` and `hub`: running a rig's hub and services.

use std::process::Stdio;
use std::time::Duration;

use anyhow::Context;
use blindswitch_bus::cli::BusArgs;
use blindswitch_bus::{shutdown, Hub};
use tokio::process::{Child, Command};
use tokio::task::JoinSet;
use tokio_util::sync::CancellationToken;

use crate::registry;

/// How long services get to close their files and sessions before they are killed.
const GRACE: Duration = Duration::from_secs(5);

/// Start the rig's hub and services.
///
/// By default every service runs in this process, each as its own task with its own Zenoh
/// session; with --process-per-service each gets its own OS process. Stops on Ctrl-C or
/// SIGTERM, letting every service close its files.
///
/// Examples:
///   blindswitch up
///   blindswitch up --process-per-service
///   blindswitch up --rig deploy/rigs/sim.toml --only recorder --for 30s
///   blindswitch up --no-hub --connect tcp/10.0.0.5:7447     # join a hub on another machine
#[derive(Debug, clap::Args)]
#[command(verbatim_doc_comment)]
pub struct UpArgs {
    /// Run each service in its own OS process.
    #[arg(long)]
    process_per_service: bool,
    /// Start only these services (comma-separated), not all those of the profile.
    #[arg(long, value_delimiter = ',')]
    only: Vec<String>,
    /// Do not start a hub: join one that already runs (see --connect).
    #[arg(long)]
    no_hub: bool,
    /// Stop after this long (e.g. 30s, 5m); default: until Ctrl-C.
    #[arg(long = "for", value_parser = humantime::parse_duration)]
    run_for: Option<Duration>,
}

pub async fn up(bus: &BusArgs, args: UpArgs) -> anyhow::Result<()> {
    let profile = bus.profile()?;
    let names = if args.only.is_empty() { profile.services.clone() } else { args.only.clone() };
    registry::check(&profile, &names)?;
    let cancel = shutdown::on_signals();
    if let Some(limit) = args.run_for {
        shutdown::cancel_after(&cancel, limit);
    }
    let hub = if args.no_hub { None } else { Some(Hub::start(&profile).await?) };
    let hub_text = if args.no_hub { "joined".to_owned() } else { profile.hub.listen.join(",") };

    if args.process_per_service {
        let mut children = Vec::new();
        for name in &names {
            let child = spawn_service(bus, name)?;
            println!("service {name} pid {}", child.id().unwrap_or(0));
            children.push((name.clone(), child));
        }
        println!("up: rig {} hub {hub_text} services {} (one process each)", profile.rig, names.join(","));
        supervise_children(children, cancel.clone()).await;
    } else {
        let mut tasks = JoinSet::new();
        for name in names.clone() {
            let profile = profile.clone();
            let cancel = cancel.child_token();
            tasks.spawn(async move {
                let result = registry::run(&name, &profile, cancel).await;
                (name, result)
            });
        }
        println!("up: rig {} hub {hub_text} services {} (one process)", profile.rig, names.join(","));
        while let Some(done) = tasks.join_next().await {
            match done {
                Ok((name, Ok(()))) => tracing::info!(service = %name, "stopped"),
                Ok((name, Err(e))) => tracing::error!(service = %name, "failed: {e:#}"),
                Err(e) => tracing::error!("a service task panicked: {e}"),
            }
        }
    }
    // A service that died leaves the hub and the others running: the rig stays up until it is
    // told to stop, so a crashed service can be started again by hand (`blindswitch service`).
    cancel.cancelled().await;
    if let Some(hub) = hub {
        hub.close().await;
    }
    Ok(())
}

pub(crate) fn spawn_service(bus: &BusArgs, name: &str) -> anyhow::Result<Child> {
    let exe = std::env::current_exe().context("cannot find this program to start services")?;
    let mut command = Command::new(exe);
    command.arg("service").arg(name).envs(bus.to_env()).stdin(Stdio::null()).kill_on_drop(true);
    stop_with_parent(&mut command);
    command.spawn().with_context(|| format!("cannot start the {name} process"))
}

/// The child gets SIGTERM when this process dies, however it dies: `kill_on_drop` covers a
/// clean exit, not a SIGKILL, after which orphaned services would join the next rig on the
/// same hub and answer its trials.
fn stop_with_parent(command: &mut Command) {
    #[allow(unsafe_code, reason = "pre_exec runs between fork and exec; prctl is async-signal-safe")]
    // SAFETY: the closure only calls prctl(PR_SET_PDEATHSIG), which allocates nothing and
    // touches no lock.
    unsafe {
        command.pre_exec(|| {
            nix::sys::prctl::set_pdeathsig(nix::sys::signal::Signal::SIGTERM).map_err(std::io::Error::from)
        });
    }
}

async fn supervise_children(children: Vec<(String, Child)>, cancel: CancellationToken) {
    let mut waits = JoinSet::new();
    for (name, mut child) in children {
        let cancel = cancel.clone();
        waits.spawn(async move {
            let pid = child.id();
            tokio::select! {
                status = child.wait() => {
                    match status {
                        Ok(s) if s.success() => tracing::info!(service = %name, "process exited"),
                        Ok(s) => tracing::error!(service = %name, "process exited: {s}"),
                        Err(e) => tracing::error!(service = %name, "lost the process: {e}"),
                    }
                }
                _ = cancel.cancelled() => {
                    if let Some(pid) = pid {
                        terminate(pid);
                    }
                    if tokio::time::timeout(GRACE, child.wait()).await.is_err() {
                        tracing::warn!(service = %name, "did not stop in {GRACE:?}; killing it");
                        let _ = child.kill().await;
                    }
                }
            }
        });
    }
    while waits.join_next().await.is_some() {}
}

fn terminate(pid: u32) {
    use nix::sys::signal::{kill, Signal};
    use nix::unistd::Pid;
    if let Ok(pid) = i32::try_from(pid) {
        let _ = kill(Pid::from_raw(pid), Signal::SIGTERM);
    }
}

/// Run one service in this process (what `up --process-per-service` starts).
///
/// Example:
///   blindswitch service recorder --rig sim
#[derive(Debug, clap::Args)]
#[command(verbatim_doc_comment)]
pub struct ServiceArgs {
    /// The service to run.
    name: String,
}

pub async fn service(bus: &BusArgs, args: ServiceArgs) -> anyhow::Result<()> {
    let profile = bus.profile()?;
    registry::check(&profile, std::slice::from_ref(&args.name))?;
    let cancel = shutdown::on_signals();
    registry::run(&args.name, &profile, cancel).await
}

/// Run the rig's hub alone (a Zenoh router), e.g. on the rig machine for remote services.
/// (`router` is an alias.)
///
/// Example:
///   blindswitch hub --hub-listen tcp/0.0.0.0:7447
#[derive(Debug, clap::Args)]
#[command(verbatim_doc_comment)]
pub struct HubArgs {}

pub async fn hub(bus: &BusArgs, _args: HubArgs) -> anyhow::Result<()> {
    let profile = bus.profile()?;
    let cancel = shutdown::on_signals();
    let hub = Hub::start(&profile).await?;
    println!("hub: listening on {}", profile.hub.listen.join(","));
    cancel.cancelled().await;
    hub.close().await;
    Ok(())
}
