//! world-sim: the truth, the dead-reckoning sensors and the clock of a simulated mission (one per run).

use clap::Parser;

/// The simulated world and its lockstep clock.
#[derive(Debug, Parser)]
#[command(name = "world-sim", version, about)]
struct Cli {
    #[command(flatten)]
    args: world_sim::Args,
}

fn main() -> std::process::ExitCode {
    world_sim::main(Cli::parse().args)
}
