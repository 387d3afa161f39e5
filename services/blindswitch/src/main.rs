//! `blindswitch`: start a rig's services, inspect the bus, record, evaluate, analyse.

mod analyze;
mod bus_tools;
mod calibrate;
mod can;
mod dataset;
mod graph;
mod judge;
mod reproduce;
mod results;
mod sim;
mod train;

use std::process::ExitCode;

use blindswitch_bus::cli::{init_logging, BusArgs};
use blindswitch_collect::operator;
use blindswitch_observe::{dashboard, foxglove, metrics};
use blindswitch_rig::{certs, eval, registry, up};
use clap::{Parser, Subcommand};

/// Blind, touch-driven switching manipulation with an Allegro Hand: the blindswitch rig.
///
/// Every command works on a rig profile (--rig, default `sim`) and reaches the rig's bus through
/// its hub, by default on tcp/127.0.0.1:7447.
///
/// Examples:
///   blindswitch up                       # hub + every service of the sim rig, one process
///   blindswitch services                 # which services are alive, with their counters
///   blindswitch metrics                  # the same for Prometheus, on :9464/metrics
///   blindswitch dashboard                # the live trial and Table I in a browser, :8080
///   blindswitch topic echo hand/state    # print HandState messages as JSON
///   blindswitch record --out run.mcap    # record the rig to a file Foxglove opens
///   blindswitch foxglove                 # the rig live in Foxglove (ws://127.0.0.1:8765)
///   blindswitch sim snapshot --pose flick # a picture of the simulated hand and bottle
///   blindswitch can decode session.log   # a candump log of the hand's CAN bus, decoded
///   blindswitch collect                  # 40 teacher demonstrations, one MCAP file each
///   blindswitch dataset build            # demos/ -> dataset/ (safetensors + manifest)
///   blindswitch train deploy/train/autoencoders.toml deploy/train/variant-i.toml
///   blindswitch eval                     # the shipped models in closed loop, Table I
///   blindswitch results                  # Table I from the stored trials
///   blindswitch analyze pca --model models/variant-i.safetensors --png pca.png
///   blindswitch certs init --dir tls     # a CA and one certificate per identity (secured bus)
///
/// The benchmarks, the fuzzer and the soak test are the developer tools' (`blindswitch-dev`).
#[derive(Debug, Parser)]
#[command(name = "blindswitch", version, verbatim_doc_comment)]
struct Cli {
    #[command(flatten)]
    bus: BusArgs,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    Up(up::UpArgs),
    Service(up::ServiceArgs),
    #[command(alias = "router")]
    Hub(up::HubArgs),
    Services(bus_tools::ServicesArgs),
    Graph(graph::GraphArgs),
    Metrics(metrics::MetricsArgs),
    Dashboard(dashboard::DashboardArgs),
    Foxglove(foxglove::FoxgloveArgs),
    Topic(bus_tools::TopicArgs),
    Record(bus_tools::RecordArgs),
    Inspect(bus_tools::InspectArgs),
    Sim(sim::SimArgs),
    Can(can::CanArgs),
    Certs(certs::CertsArgs),
    Collect(blindswitch_collect::CollectArgs),
    Dataset(dataset::DatasetArgs),
    Train(train::TrainArgs),
    Eval(eval::EvalArgs),
    Judge(judge::JudgeArgs),
    ScriptedOperator(operator::ScriptedOperatorArgs),
    Tactile(calibrate::TactileArgs),
    Analyze(analyze::AnalyzeArgs),
    Results(results::ResultsArgs),
    Reproduce(reproduce::ReproduceArgs),
    // The developer's tools moved to `blindswitch-dev`; these say where, rather than clap's
    // "unrecognized subcommand".
    #[command(hide = true)]
    Bench(Moved),
    #[command(hide = true)]
    Fuzz(Moved),
    #[command(hide = true)]
    Soak(Moved),
}

/// The arguments of a command that moved to `blindswitch-dev`, whatever they are.
#[derive(Debug, clap::Args)]
struct Moved {
    #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
    rest: Vec<String>,
}

impl Moved {
    fn refuse(self, command: &str) -> anyhow::Result<()> {
        let rest = self.rest.iter().map(|a| format!(" {a}")).collect::<String>();
        Err(BadArgument(format!(
            "`blindswitch {command}` is a developer tool, now `blindswitch-dev {command}{rest}` \
             (built beside this program: cargo build --release -p blindswitch-dev-tools)"
        ))
        .into())
    }
}

/// `blindswitch results --list | head`: when the reader of stdout goes away, `println!`
/// panics with "failed printing to stdout: Broken pipe". A shell pipeline asked for the
/// first lines and got them, so the tool stops quietly (as ripgrep does) instead of printing
/// a panic after them. Only that panic: every other one keeps its report. (Restoring
/// SIGPIPE's default would do the same for printing, but it would also let a write to a
/// closed Zenoh socket kill a service.)
fn stop_quietly_on_a_closed_stdout() {
    let report = std::panic::take_hook();
    std::panic::set_hook(Box::new(move |info| {
        let payload = info.payload();
        let message = payload
            .downcast_ref::<String>()
            .map(String::as_str)
            .or_else(|| payload.downcast_ref::<&str>().copied());
        if message.is_some_and(|m| m.starts_with("failed printing to stdout") && m.contains("Broken pipe")) {
            std::process::exit(0);
        }
        report(info);
    }));
}

fn main() -> ExitCode {
    stop_quietly_on_a_closed_stdout();
    init_logging();
    let cli = Cli::parse();
    let runtime = match &cli.command {
        Command::Service(args) => registry::service_runtime(args.name()),
        _ => tokio::runtime::Builder::new_multi_thread().enable_all().build(),
    };
    let runtime = match runtime {
        Ok(runtime) => runtime,
        Err(e) => {
            eprintln!("error: cannot start the async runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    let result = runtime.block_on(async move {
        match cli.command {
            Command::Up(args) => up::up(&cli.bus, args).await,
            Command::Service(args) => up::service(&cli.bus, args).await,
            Command::Hub(args) => up::hub(&cli.bus, args).await,
            Command::Services(args) => bus_tools::services(&cli.bus, args).await,
            Command::Graph(args) => graph::graph(args),
            Command::Metrics(args) => metrics::metrics(&cli.bus, args).await,
            Command::Dashboard(args) => {
                let supervisor = cli
                    .bus
                    .profile()?
                    .section::<blindswitch_supervisor::SupervisorSettings>(blindswitch_supervisor::SERVICE)?;
                dashboard::dashboard(&cli.bus, args, supervisor.recordings).await
            }
            Command::Foxglove(args) => foxglove::foxglove(&cli.bus, args).await,
            Command::Topic(args) => bus_tools::topic(&cli.bus, args).await,
            Command::Record(args) => bus_tools::record(&cli.bus, args).await,
            Command::Inspect(args) => bus_tools::inspect(args),
            Command::Sim(args) => sim::sim(&cli.bus, args).await,
            Command::Can(args) => can::can(args),
            Command::Certs(args) => certs::certs(&cli.bus, args),
            Command::Collect(args) => blindswitch_collect::collect(&cli.bus, args).await,
            Command::Dataset(args) => dataset::dataset(args),
            Command::Train(args) => train::train(args).await,
            Command::Eval(args) => eval::eval(&cli.bus, args).await,
            Command::Judge(args) => judge::judge(&cli.bus, args).await,
            Command::ScriptedOperator(args) => operator::scripted(&cli.bus, args).await,
            Command::Tactile(args) => calibrate::tactile(&cli.bus, args).await,
            Command::Analyze(args) => analyze::analyze(args),
            Command::Results(args) => results::results(&cli.bus, args).await,
            Command::Reproduce(args) => reproduce::reproduce(args).await,
            Command::Bench(moved) => moved.refuse("bench"),
            Command::Fuzz(moved) => moved.refuse("fuzz"),
            Command::Soak(moved) => moved.refuse("soak"),
        }
    });
    // Zenoh's background tasks can outlive main; do not wait for them.
    runtime.shutdown_timeout(std::time::Duration::from_millis(200));
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", one_line(&format!("{e:#}")));
            exit_code(&e)
        }
    }
}

/// An error as one line. TOML's parse errors span several (the location, a snippet with a
/// caret, the message): the location and the message are kept, joined.
fn one_line(message: &str) -> String {
    let lines: Vec<&str> = message.lines().map(str::trim).filter(|l| !l.is_empty()).collect();
    match lines.as_slice() {
        [] => String::new(),
        [only] => (*only).to_owned(),
        [first, .., last] => format!("{first}: {last}"),
    }
}

/// A command-line argument that names nothing there is (a model no trial is stored for): the
/// person's mistake, so exit code 2 as for any bad input.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct BadArgument(pub String);

/// 2 for bad input from the person at the keyboard (a file that is missing, of the wrong kind
/// or wrong inside; a profile, protocol or request a service refuses), as clap gives for a
/// bad argument; 1 for anything else.
fn exit_code(e: &anyhow::Error) -> ExitCode {
    use blindswitch_bus::BusError;
    // Errors that are the input's fault, wherever in the chain they were wrapped.
    let bad_input = e.chain().any(|cause| {
        cause.is::<blindswitch_bus::profile::ProfileError>()
            || cause.is::<blindswitch_supervisor::protocol::ProtocolError>()
            || cause.is::<blindswitch_model::ModelFileError>()
            || cause.is::<blindswitch_recording::RecordingError>()
            || cause.is::<blindswitch_training::TrainError>()
            || cause.is::<blindswitch_dataset::LoadError>()
            || cause.is::<blindswitch_dataset::DemoError>()
            || cause.is::<blindswitch_xela::MapError>()
            || cause.is::<BadArgument>()
            || cause.is::<blindswitch_rig::registry::RegistryError>()
            || cause.downcast_ref::<blindswitch_recorder::CaptureError>().is_some_and(|e| e.is_bad_input())
            || cause.downcast_ref::<blindswitch_analysis::AnalysisError>().is_some_and(|e| e.is_bad_input())
            || matches!(
                cause.downcast_ref::<BusError>(),
                Some(BusError::Profile(_) | BusError::Refused { .. })
            )
            || cause
                .downcast_ref::<std::io::Error>()
                .is_some_and(|io| io.kind() == std::io::ErrorKind::NotFound)
    });
    if bad_input {
        ExitCode::from(2)
    } else {
        ExitCode::FAILURE
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_command_line_is_consistent() {
        use clap::CommandFactory;
        super::Cli::command().debug_assert();
    }

    #[test]
    fn a_toml_parse_error_becomes_one_line_with_its_location_and_message() {
        let e = toml::from_str::<toml::Table>("a = 1\nb = = 2\n").unwrap_err();
        let text = format!("protocol p.toml: {e}");
        assert!(text.lines().count() > 1, "{text}");
        let line = super::one_line(&text);
        assert!(
            !line.contains('\n') && line.starts_with("protocol p.toml: TOML parse error at line 2"),
            "{line}"
        );
        assert_eq!(super::one_line("plain"), "plain");
    }
}
