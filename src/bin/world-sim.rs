//! world-sim: the truth, the dead-reckoning sensors and the clock of a simulated mission (one per run).

use clap::Parser;

#[derive(Debug, Parser)]
#[command(name = "world-sim", version, about)]
struct Cli {
    #[command(flatten)]
    args: navstack::processes::WorldSimArgs,
}

fn main() -> std::process::ExitCode {
    navstack::processes::world_sim(Cli::parse().args)
}
