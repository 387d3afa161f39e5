//! `blindswitch-dev`: the developer's tools, kept out of the user's `blindswitch`: the
//! benchmarks (`bench`), the fuzzer of every decoder of outside input (`fuzz`) and the long
//! evaluation with every service's memory and open files sampled (`soak`, which runs the
//! `blindswitch` built beside this program).

mod bench;
mod bench_model;
mod fuzz;
mod soak;

use std::process::ExitCode;

use blindswitch_bus::cli::{init_logging, BusArgs};
use clap::{Parser, Subcommand};

/// The blindswitch developer's tools: benchmarks, fuzzing, soak.
///
/// The benchmarks' reference figures are in docs/reference.md; build in release
/// (`make bench`, `make fuzz`).
///
/// Examples:
///   blindswitch-dev bench bus              # round-trip latency over the bus, typed vs raw Zenoh
///   blindswitch-dev bench sim              # the simulator's real-time factor
///   blindswitch-dev bench train            # seconds per training epoch
///   blindswitch-dev fuzz --inputs 20000    # every decoder of outside input, random inputs
///   blindswitch-dev soak --trials 80       # memory and open files over a long evaluation
#[derive(Debug, Parser)]
#[command(name = "blindswitch-dev", version, verbatim_doc_comment)]
struct Cli {
    #[command(flatten)]
    bus: BusArgs,
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    Bench(bench::BenchArgs),
    /// Every decoder of outside input (CDR, control JSON, protocol and profile TOML, model
    /// files, MCAP, CAN frames, cannelloni, candump, XELA) fed random and mutated inputs.
    Fuzz(fuzz::FuzzArgs),
    /// A long evaluation (1000 trials) with every service's memory and open files sampled.
    Soak(soak::SoakArgs),
}

fn main() -> ExitCode {
    init_logging();
    let cli = Cli::parse();
    let runtime = match tokio::runtime::Builder::new_multi_thread().enable_all().build() {
        Ok(runtime) => runtime,
        Err(e) => {
            eprintln!("error: cannot start the async runtime: {e}");
            return ExitCode::FAILURE;
        }
    };
    let result = runtime.block_on(async move {
        match cli.command {
            Command::Bench(args) => bench::bench(&cli.bus, args).await,
            Command::Fuzz(args) => fuzz::run(args),
            Command::Soak(args) => soak::soak(&cli.bus, args).await,
        }
    });
    // Zenoh's background tasks can outlive main; do not wait for them.
    runtime.shutdown_timeout(std::time::Duration::from_millis(200));
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_command_line_is_consistent() {
        use clap::CommandFactory;
        super::Cli::command().debug_assert();
    }
}
