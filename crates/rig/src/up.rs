//! `up`, `service` and `hub`: running a rig's hub and services, and keeping them up.

use std::process::Stdio;
use std::time::Duration;

use anyhow::Context;
use blindswitch_bus::cli::BusArgs;
use blindswitch_bus::{shutdown, Hub};
use serde::Deserialize;
use tokio::process::{Child, Command};
use tokio::task::JoinSet;
use tokio_util::sync::CancellationToken;

use crate::registry;

/// How long services get to close their files and sessions before they are killed.
const GRACE: Duration = Duration::from_secs(5);
/// A service that ran this long before it failed starts again after the first backoff step:
/// its failure is taken as a new one, not the next of a crash loop.
const HEALTHY_RUN: Duration = Duration::from_secs(60);

/// The profile section of `up` itself.
pub const SECTION: &str = "up";

/// What `up` does when one of its services stops on its own: section `[up]` of a rig profile.
///
/// ```toml
/// [up]
/// restart = "on-failure"   # or "no" (the default)
/// restart_backoff_s = 1.0
/// restart_backoff_max_s = 30.0
/// ```
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct UpSettings {
    /// Whether a service that failed (an error, a panic, a process killed or exited non-zero)
    /// is started again.
    pub restart: Restart,
    /// Wait before the first restart, in seconds; it doubles with each failure in a row.
    pub restart_backoff_s: f64,
    /// The longest wait between restarts, in seconds.
    pub restart_backoff_max_s: f64,
}

impl Default for UpSettings {
    fn default() -> Self {
        Self { restart: Restart::No, restart_backoff_s: 1.0, restart_backoff_max_s: 30.0 }
    }
}

/// Restart policy of a service (docker compose's names).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Restart {
    /// A service that stopped stays stopped; the rig stays up, and it can be started by hand
    /// (`blindswitch service NAME`).
    No,
    /// A service that failed is started again after a backoff; one that stopped cleanly (it
    /// was told to) is not.
    OnFailure,
}

/// The waits between restarts of one service: `restart_backoff_s` doubling up to
/// `restart_backoff_max_s`, back to the start after a run of [`HEALTHY_RUN`].
#[derive(Debug)]
struct Backoff {
    settings: UpSettings,
    next: Duration,
    restarts: u32,
}

impl Backoff {
    fn new(settings: &UpSettings) -> Self {
        Self { settings: settings.clone(), next: secs(settings.restart_backoff_s), restarts: 0 }
    }

    /// After a run of `ran` that failed: the wait before starting again, or `None` when the
    /// policy leaves the service stopped.
    fn after_failure(&mut self, ran: Duration) -> Option<Duration> {
        if self.settings.restart == Restart::No {
            return None;
        }
        let first = secs(self.settings.restart_backoff_s);
        if ran >= HEALTHY_RUN {
            self.next = first;
        }
        let wait = self.next;
        self.next = (wait * 2).min(secs(self.settings.restart_backoff_max_s)).max(first);
        self.restarts += 1;
        Some(wait)
    }
}

fn secs(s: f64) -> Duration {
    Duration::try_from_secs_f64(s).unwrap_or(Duration::ZERO)
}

/// Checks the `[up]` section: a bad key or value is refused before anything starts.
pub fn settings(
    profile: &blindswitch_bus::RigProfile,
) -> Result<UpSettings, blindswitch_bus::profile::ProfileError> {
    let settings: UpSettings = profile.section(SECTION)?;
    for (field, value) in [
        ("restart_backoff_s", settings.restart_backoff_s),
        ("restart_backoff_max_s", settings.restart_backoff_max_s),
    ] {
        if !(value.is_finite() && value >= 0.0) {
            return Err(blindswitch_bus::profile::ProfileError::Invalid {
                origin: profile.origin.clone(),
                field: format!("up.{field}"),
                value: value.to_string(),
                reason: "a wait in seconds, 0 or more".into(),
            });
        }
    }
    Ok(settings)
}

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

/// Starts the hub (unless `--no-hub`) and the profile's services, and runs until told to stop.
pub async fn up(bus: &BusArgs, args: UpArgs) -> anyhow::Result<()> {
    let profile = bus.profile()?;
    let names = if args.only.is_empty() { profile.services.clone() } else { args.only.clone() };
    registry::check(&profile, &names)?;
    // Each after what it needs, from the specs; the profile's order only within a loop.
    let names = registry::start_order(&names)?;
    let restart = settings(&profile)?;
    let cancel = shutdown::on_signals();
    if let Some(limit) = args.run_for {
        shutdown::cancel_after(&cancel, limit);
    }
    let hub = if args.no_hub { None } else { Some(Hub::start(&profile, &registry::access_table()).await?) };
    let hub_text = if args.no_hub { "joined".to_owned() } else { profile.hub.listen.join(",") };

    if args.process_per_service {
        let mut children = Vec::new();
        for name in &names {
            let child = spawn_service(bus, name)?;
            println!("service {name} pid {}", child.id().unwrap_or(0));
            children.push((name.clone(), child));
        }
        println!("up: rig {} hub {hub_text} services {} (one process each)", profile.rig, names.join(","));
        supervise_children(bus, children, &restart, cancel.clone()).await;
    } else {
        let mut tasks = JoinSet::new();
        for name in names.clone() {
            let profile = profile.clone();
            let cancel = cancel.child_token();
            let mut backoff = Backoff::new(&restart);
            tasks.spawn(async move {
                loop {
                    let started = blindswitch_bus::clock::wall_instant();
                    // Its own task, so that a panic is a failure of this service, not of `up`.
                    let run = tokio::spawn({
                        let (name, profile, cancel) = (name.clone(), profile.clone(), cancel.clone());
                        async move { registry::run(&name, &profile, cancel).await }
                    });
                    let failure = match run.await {
                        Ok(Ok(())) => None,
                        Ok(Err(e)) => Some(format!("failed: {e:#}")),
                        Err(e) => Some(format!("panicked: {e}")),
                    };
                    let Some(failure) = failure else {
                        tracing::info!(service = %name, "stopped");
                        return;
                    };
                    tracing::error!(service = %name, "{failure}");
                    if cancel.is_cancelled() || !wait_to_restart(&name, &mut backoff, started, &cancel).await
                    {
                        return;
                    }
                }
            });
        }
        println!("up: rig {} hub {hub_text} services {} (one process)", profile.rig, names.join(","));
        while tasks.join_next().await.is_some() {}
    }
    // A service that died leaves the hub and the others running: the rig stays up until it is
    // told to stop, so a crashed service can be started again by hand (`blindswitch service`),
    // or by `up` itself with `[up] restart = "on-failure"`.
    cancel.cancelled().await;
    if let Some(hub) = hub {
        hub.close().await;
    }
    Ok(())
}

/// Starts service `name` in a process of its own: this program again, as `PROGRAM service NAME`,
/// with the bus settings in its environment, stopped when this process dies.
pub fn spawn_service(bus: &BusArgs, name: &str) -> anyhow::Result<Child> {
    let exe = std::env::current_exe().context("cannot find this program to start services")?;
    let mut command = Command::new(exe);
    command.arg("service").arg(name).envs(bus.to_env()).stdin(Stdio::null()).kill_on_drop(true);
    stop_with_parent(&mut command);
    command.spawn().with_context(|| format!("cannot start the {name} process"))
}

/// The child gets SIGTERM when this process dies, however it dies: `kill_on_drop` covers a
/// clean exit, not a SIGKILL, after which orphaned services would join the next rig on the
/// same hub and answer its trials.
pub fn stop_with_parent(command: &mut Command) {
    #[allow(unsafe_code, reason = "pre_exec runs between fork and exec; prctl is async-signal-safe")]
    // SAFETY: the closure only calls prctl(PR_SET_PDEATHSIG), which allocates nothing and
    // touches no lock.
    unsafe {
        command.pre_exec(|| {
            nix::sys::prctl::set_pdeathsig(nix::sys::signal::Signal::SIGTERM).map_err(std::io::Error::from)
        });
    }
}

/// Waits out the backoff before a failed service's next start (printing it, as `up` prints
/// every start); false when the policy leaves it stopped or `up` is told to stop meanwhile.
async fn wait_to_restart(
    name: &str,
    backoff: &mut Backoff,
    started: std::time::Instant,
    cancel: &CancellationToken,
) -> bool {
    let Some(wait) = backoff.after_failure(started.elapsed()) else {
        println!("service {name} stopped; not restarted ([up] restart = \"no\")");
        return false;
    };
    println!("service {name} failed; restart {} in {:.1} s", backoff.restarts, wait.as_secs_f64());
    tokio::select! {
        () = tokio::time::sleep(wait) => true,
        () = cancel.cancelled() => false,
    }
}

async fn supervise_children(
    bus: &BusArgs,
    children: Vec<(String, Child)>,
    restart: &UpSettings,
    cancel: CancellationToken,
) {
    let mut waits = JoinSet::new();
    for (name, child) in children {
        let cancel = cancel.clone();
        let bus = bus.clone();
        let mut backoff = Backoff::new(restart);
        waits.spawn(async move {
            let mut child = Some(child);
            loop {
                // Just started (or just failed to start): a failure's backoff counts from here.
                let started = blindswitch_bus::clock::wall_instant();
                if let Some(mut running) = child.take() {
                    let pid = running.id();
                    tokio::select! {
                        status = running.wait() => match status {
                            Ok(s) if s.success() => {
                                tracing::info!(service = %name, "process exited");
                                return;
                            }
                            Ok(s) => tracing::error!(service = %name, "process exited: {s}"),
                            Err(e) => tracing::error!(service = %name, "lost the process: {e}"),
                        },
                        () = cancel.cancelled() => {
                            if let Some(pid) = pid {
                                terminate(pid);
                            }
                            if tokio::time::timeout(GRACE, running.wait()).await.is_err() {
                                tracing::warn!(service = %name, "did not stop in {GRACE:?}; killing it");
                                let _ = running.kill().await;
                            }
                            return;
                        }
                    }
                }
                if !wait_to_restart(&name, &mut backoff, started, &cancel).await {
                    return;
                }
                // A start that fails is a failed run: the backoff grows and it is tried again.
                match spawn_service(&bus, &name) {
                    Ok(next) => {
                        println!("service {name} pid {}", next.id().unwrap_or(0));
                        child = Some(next);
                    }
                    Err(e) => tracing::error!(service = %name, "{e:#}"),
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

impl ServiceArgs {
    /// The service to run.
    pub fn name(&self) -> &str {
        &self.name
    }
}

/// Runs one service in this process until told to stop (the child of [`spawn_service`]).
pub async fn service(bus: &BusArgs, args: ServiceArgs) -> anyhow::Result<()> {
    let profile = bus.profile()?;
    registry::check(&profile, std::slice::from_ref(&args.name))?;
    let cancel = shutdown::on_signals();
    registry::run(&args.name, &profile, cancel).await
}

/// Run the rig's hub alone (a Zenoh router), e.g. on the rig machine for remote services.
/// (`router` is an alias.) Beyond loopback it listens over TLS only, with the rig's access
/// control; without TLS it refuses unless given --insecure-open-bus.
///
/// Examples:
///   blindswitch hub --rig real                      # tls/0.0.0.0:7447, certificates in tls/
///   blindswitch hub --rig sim-secure --hub-listen tls/0.0.0.0:7447
///   blindswitch hub --rig real --print-config > hub.json5 && zenohd -c hub.json5
///   # GPU host: a hub of its own chained to the rig's, its encoder and policy its clients
///   blindswitch hub --rig sim-secure --tls-dir relay --hub-listen tls/127.0.0.1:7447 --chain tls/RIG_HOST:7447
#[derive(Debug, clap::Args)]
#[command(verbatim_doc_comment)]
pub struct HubArgs {
    /// Print the hub's whole Zenoh config (TLS and access control included) as JSON, for a
    /// plain `zenohd -c`, and exit.
    #[arg(long)]
    print_config: bool,
    /// Chain this hub to the rig's hub at ENDPOINT (on a GPU host: its encoder and policy
    /// talk to each other through this hub, and only what the rig needs crosses the link).
    /// On a secured bus it presents the `relay` certificate, to which the rig's hub grants
    /// what an encoder and a policy may do.
    #[arg(long, value_name = "ENDPOINT")]
    chain: Vec<String>,
}

/// Runs the rig's hub alone (or prints its config) until told to stop.
pub async fn hub(bus: &BusArgs, args: HubArgs) -> anyhow::Result<()> {
    let mut profile = bus.profile()?;
    profile.hub.connect.extend(args.chain);
    if args.print_config {
        profile.check_open_hub()?;
        let config = blindswitch_bus::config::hub_config(
            &profile.hub,
            profile.zenoh.tls.as_ref(),
            &profile.rig,
            &registry::access_table(),
        )?;
        println!("{config}");
        return Ok(());
    }
    let cancel = shutdown::on_signals();
    let hub = Hub::start(&profile, &registry::access_table()).await?;
    println!("hub: listening on {}", profile.hub.listen.join(","));
    if !profile.hub.connect.is_empty() {
        println!("hub: chained to {}", profile.hub.connect.join(","));
    }
    cancel.cancelled().await;
    hub.close().await;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_backoff_doubles_to_its_cap_and_starts_over_after_a_healthy_run() {
        let on =
            UpSettings { restart: Restart::OnFailure, restart_backoff_s: 1.0, restart_backoff_max_s: 5.0 };
        let mut b = Backoff::new(&on);
        let quick = Duration::from_millis(100);
        let waits: Vec<f64> =
            (0..5).filter_map(|_| b.after_failure(quick)).map(|d| d.as_secs_f64()).collect();
        assert_eq!(waits, [1.0, 2.0, 4.0, 5.0, 5.0]);
        assert_eq!(b.after_failure(HEALTHY_RUN).map(|d| d.as_secs_f64()), Some(1.0));
        assert_eq!(b.restarts, 6);
        let mut never = Backoff::new(&UpSettings::default());
        assert_eq!(never.after_failure(quick), None);
    }
}
