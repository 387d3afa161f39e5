//! What every blindswitch binary shares on its command line: which rig, how to reach its bus,
//! and logging. Each flag also reads an environment variable, so a compose file or a remote
//! host sets them once.

use std::path::PathBuf;

use crate::profile::{BusOverrides, ProfileError, RigProfile, ZenohMode};

/// Rig and bus flags.
#[derive(Debug, Clone, clap::Args)]
pub struct BusArgs {
    /// Rig profile: a built-in name (sim, emulated, real) or a path to a .toml file.
    #[arg(long, env = "BS_RIG", default_value = "sim", global = true)]
    pub rig: String,
    /// Replace the rig id of the profile (the second chunk of every key).
    #[arg(long, env = "BS_RIG_ID", global = true)]
    pub rig_id: Option<String>,
    /// Zenoh endpoints to connect to, comma-separated (e.g. tcp/10.0.0.5:7447 for a remote hub).
    #[arg(long, env = "BS_ZENOH_CONNECT", value_delimiter = ',', global = true)]
    pub connect: Vec<String>,
    /// Zenoh endpoints to listen on, comma-separated (peers only).
    #[arg(long, env = "BS_ZENOH_LISTEN", value_delimiter = ',', global = true)]
    pub listen: Vec<String>,
    /// Zenoh mode: peer (same machine as the hub) or client (another machine).
    #[arg(long, env = "BS_ZENOH_MODE", global = true)]
    pub mode: Option<ZenohMode>,
    /// A full Zenoh config file (JSON5); the flags above override it.
    #[arg(long, env = "BS_ZENOH_CONFIG", global = true)]
    pub zenoh_config: Option<PathBuf>,
    /// Endpoints the hub listens on, comma-separated.
    #[arg(long, env = "BS_HUB_LISTEN", value_delimiter = ',', global = true)]
    pub hub_listen: Vec<String>,
    /// Secure the bus with the certificates in this folder (`blindswitch certs init`): mutual
    /// TLS, every session a client of the hub, the hub's access control on.
    #[arg(long, env = "BS_TLS_DIR", global = true)]
    pub tls_dir: Option<PathBuf>,
    /// The certificate a tool presents on a secured bus: operator (default), viewer,
    /// supervisor, ... (services always present their own).
    #[arg(long, env = "BS_IDENTITY", global = true)]
    pub identity: Option<String>,
    /// Let the hub (or a peer) listen beyond loopback without TLS. Anyone who reaches the port
    /// can then command the hand: for an isolated network only, and logged at every start.
    #[arg(long, env = "BS_INSECURE_OPEN_BUS", global = true)]
    pub insecure_open_bus: bool,
    /// The object catalog (the bottles) instead of the profile's, e.g.
    /// deploy/objects/stress.toml.
    #[arg(long, env = "BS_CATALOG", global = true)]
    pub catalog: Option<PathBuf>,
    /// Override a service setting of the profile, e.g. `--set world.pace=wall` (repeatable;
    /// the value is TOML, or else taken as a string).
    #[arg(
        long = "set",
        env = "BS_SET",
        value_delimiter = ';',
        global = true,
        value_name = "SECTION.KEY=VALUE"
    )]
    pub sets: Vec<String>,
}

impl BusArgs {
    /// The rig profile with these flags applied.
    pub fn profile(&self) -> Result<RigProfile, ProfileError> {
        let mut profile = RigProfile::load(&self.rig)?;
        profile.apply(&BusOverrides {
            rig_id: self.rig_id.clone(),
            mode: self.mode,
            connect: self.connect.clone(),
            listen: self.listen.clone(),
            hub_listen: self.hub_listen.clone(),
            zenoh_config: self.zenoh_config.clone(),
            tls_dir: self.tls_dir.clone(),
            identity: self.identity.clone(),
            catalog: self.catalog.clone(),
            insecure_open_bus: self.insecure_open_bus,
        })?;
        for set in &self.sets {
            profile.set(set)?;
        }
        Ok(profile)
    }

    /// Adds a setting for the services started with these flags (written as a `--set`, so
    /// child processes get it through `BS_SET`).
    pub fn push_setting(&mut self, setting: &crate::Setting) {
        self.sets.push(setting.to_assignment());
    }

    /// The same settings as environment variables, for child processes.
    pub fn to_env(&self) -> Vec<(&'static str, String)> {
        let mut env = vec![("BS_RIG", self.rig.clone())];
        if let Some(id) = &self.rig_id {
            env.push(("BS_RIG_ID", id.clone()));
        }
        if !self.connect.is_empty() {
            env.push(("BS_ZENOH_CONNECT", self.connect.join(",")));
        }
        if !self.listen.is_empty() {
            env.push(("BS_ZENOH_LISTEN", self.listen.join(",")));
        }
        if let Some(mode) = self.mode {
            env.push(("BS_ZENOH_MODE", mode.as_str().to_owned()));
        }
        if let Some(path) = &self.zenoh_config {
            env.push(("BS_ZENOH_CONFIG", path.display().to_string()));
        }
        if !self.hub_listen.is_empty() {
            env.push(("BS_HUB_LISTEN", self.hub_listen.join(",")));
        }
        if let Some(dir) = &self.tls_dir {
            env.push(("BS_TLS_DIR", dir.display().to_string()));
        }
        if let Some(identity) = &self.identity {
            env.push(("BS_IDENTITY", identity.clone()));
        }
        if let Some(path) = &self.catalog {
            env.push(("BS_CATALOG", path.display().to_string()));
        }
        if self.insecure_open_bus {
            env.push(("BS_INSECURE_OPEN_BUS", "true".to_owned()));
        }
        if !self.sets.is_empty() {
            env.push(("BS_SET", self.sets.join(";")));
        }
        env
    }
}

/// What a service binary needs to run: its profile, its node on the bus, and the token that
/// SIGINT/SIGTERM cancel. Every `bs-*` binary starts with this.
pub async fn start_service(
    bus: &BusArgs,
    service: &str,
) -> Result<(RigProfile, crate::Node, tokio_util::sync::CancellationToken), crate::BusError> {
    let profile = bus.profile()?;
    let cancel = crate::shutdown::on_signals();
    let node = crate::Node::start_cancellable(&profile, service, &cancel).await?;
    Ok((profile, node, cancel))
}

/// Logs to stderr, filtered by `BS_LOG` (or `RUST_LOG`); Zenoh's own logs only from warnings.
pub fn init_logging() {
    let filter = std::env::var("BS_LOG")
        .or_else(|_| std::env::var("RUST_LOG"))
        // cdr_encoding logs every string it cannot read; the subscriber says which message it dropped.
        .unwrap_or_else(|_| {
            "info,zenoh=warn,zenoh_transport=warn,zenoh_link_tcp=warn,cdr_encoding=error".to_owned()
        });
    let _ = tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::new(filter))
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_writer(std::io::stderr)
        .try_init();
}

/// How many threads run the async tasks of a process that runs one service.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Workers {
    /// One: for a service whose work is one message loop (a frame or a tick in, a message
    /// out). A second worker only adds wakeups that cross threads: a sample that Zenoh's
    /// receive thread queues wakes the parked worker on the other core, which then steals the
    /// task. Zenoh's own threads are not these.
    One,
    /// One per core: for a service that also writes files or a database.
    PerCore,
}

/// How a process that runs one service is scheduled against the other processes of its
/// machine.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Priority {
    /// On the control loop's path (a frame or a tick in, a message out): the default.
    Loop,
    /// Off the loop's path (judging, recording, storing): [`BACKGROUND_NICE`] nicer than it
    /// was started (as `nice -n 10` would start it). On a
    /// machine with few cores every frame wakes these too; at the default priority they take
    /// the core a loop service is waiting for, a nicer one yields it. They still get every
    /// cycle the loop leaves: nice weighs who goes first, it reserves nothing.
    Background,
}

/// How much nicer a [`Priority::Background`] service's process makes itself.
pub const BACKGROUND_NICE: i32 = 10;

/// The async runtime of a process that runs one service (a `bs-*` binary, `blindswitch
/// service`), with the process lowered to the service's priority first, so that every thread
/// it starts (the runtime's, Zenoh's) inherits it.
pub fn service_runtime(workers: Workers, priority: Priority) -> std::io::Result<tokio::runtime::Runtime> {
    if priority == Priority::Background {
        lower_priority(BACKGROUND_NICE)?;
    }
    let mut builder = tokio::runtime::Builder::new_multi_thread();
    if workers == Workers::One {
        builder.worker_threads(1);
    }
    builder.enable_all().build()
}

/// The calling thread's nice value (on Linux a thread's own, inherited by the threads it
/// starts).
#[allow(unsafe_code, reason = "getpriority has no safe wrapper in nix")]
fn nice_value() -> i32 {
    // SAFETY: getpriority takes plain integers and touches no memory of ours. (It returns -1
    // on error too; for the calling thread it cannot fail.)
    unsafe { libc::getpriority(libc::PRIO_PROCESS, 0) }
}

/// Makes the calling thread `by` nicer (at most 19), and with it every thread it starts
/// afterwards. Only ever lowering the priority needs no privilege.
#[allow(unsafe_code, reason = "setpriority has no safe wrapper in nix")]
fn lower_priority(by: i32) -> std::io::Result<()> {
    let to = (nice_value() + by).min(19);
    // SAFETY: setpriority takes plain integers and touches no memory of ours.
    match unsafe { libc::setpriority(libc::PRIO_PROCESS, 0, to) } {
        0 => Ok(()),
        _ => Err(std::io::Error::other(format!(
            "cannot lower this service's priority to nice {to}: {}",
            std::io::Error::last_os_error()
        ))),
    }
}

/// What a service binary says of itself in `--help`.
#[derive(Debug, Clone, Copy)]
pub struct ServiceBinary {
    /// The binary's name, e.g. `bs-policy`.
    pub bin: &'static str,
    /// The service it runs: its name on the bus, its threads and its priority.
    pub spec: crate::ServiceSpec,
    /// One line on what it does.
    pub about: &'static str,
    /// An example command line.
    pub example: &'static str,
}

/// The whole `main` of a service binary that takes only the bus flags: parses them, logs to
/// stderr, joins the bus as the service and runs `run` until SIGINT/SIGTERM cancel it. Every
/// `bs-*` binary but the recorder (which has flags of its own) is this one call.
pub fn service_main<F, Fut, E>(binary: ServiceBinary, run: F) -> Result<(), E>
where
    F: FnOnce(crate::Node, RigProfile, tokio_util::sync::CancellationToken) -> Fut,
    Fut: std::future::Future<Output = Result<(), E>>,
    E: From<crate::BusError> + From<std::io::Error>,
{
    use clap::{Args, FromArgMatches};
    // The flags first: augmenting sets the command's about to BusArgs' own doc line.
    let command = BusArgs::augment_args(clap::Command::new(binary.bin))
        .version(env!("CARGO_PKG_VERSION"))
        .about(binary.about)
        .after_help(format!("Example: {}", binary.example));
    let matches = command.get_matches();
    let bus = match BusArgs::from_arg_matches(&matches) {
        Ok(bus) => bus,
        Err(e) => e.exit(),
    };
    init_logging();
    let runtime = service_runtime(binary.spec.workers, binary.spec.priority)?;
    runtime.block_on(async {
        let (profile, node, cancel) = start_service(&bus, binary.spec.name).await?;
        run(node, profile, cancel).await
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_loop_service_runs_on_one_worker_and_the_others_on_one_per_core() {
        let one = service_runtime(Workers::One, Priority::Loop).unwrap();
        assert_eq!(one.metrics().num_workers(), 1);
        // block_in_place (Zenoh closes a dropped session with it) needs a multi-thread runtime.
        one.block_on(async {
            tokio::task::spawn(async { tokio::task::block_in_place(|| 7) }).await.unwrap()
        });
        let cores = std::thread::available_parallelism().map_or(1, std::num::NonZero::get);
        assert_eq!(service_runtime(Workers::PerCore, Priority::Loop).unwrap().metrics().num_workers(), cores);
    }

    #[test]
    fn a_background_service_s_threads_run_nicer_and_a_loop_service_s_do_not() {
        // Each on a thread of its own: the nice value is the thread's, and it is lowered.
        let started = nice_value();
        let nicer = (started + BACKGROUND_NICE).min(19);
        let (main, worker, blocking) = std::thread::spawn(|| {
            let runtime = service_runtime(Workers::PerCore, Priority::Background).unwrap();
            let worker = runtime.block_on(async { tokio::spawn(async { nice_value() }).await.unwrap() });
            let blocking = runtime.block_on(async { tokio::task::spawn_blocking(nice_value).await.unwrap() });
            (nice_value(), worker, blocking)
        })
        .join()
        .unwrap();
        assert_eq!((main, worker, blocking), (nicer, nicer, nicer));
        let loop_worker = std::thread::spawn(|| {
            let runtime = service_runtime(Workers::One, Priority::Loop).unwrap();
            runtime.block_on(async { tokio::spawn(async { nice_value() }).await.unwrap() })
        })
        .join()
        .unwrap();
        assert_eq!(loop_worker, started);
    }

    #[test]
    fn a_catalog_flag_replaces_the_profile_s_and_reaches_child_processes() {
        use clap::Parser;
        #[derive(clap::Parser)]
        struct Cli {
            #[command(flatten)]
            bus: BusArgs,
        }
        let cli = Cli::parse_from(["bs", "--rig", "sim", "--catalog", "lab/stress.toml"]);
        assert_eq!(cli.bus.profile().unwrap().catalog, Some(PathBuf::from("lab/stress.toml")));
        assert!(cli.bus.to_env().contains(&("BS_CATALOG", "lab/stress.toml".to_owned())));
        let cli = Cli::parse_from(["bs", "--rig", "sim"]);
        assert_eq!(cli.bus.profile().unwrap().catalog, None);
    }
}
