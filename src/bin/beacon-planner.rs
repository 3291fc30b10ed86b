//! beacon-planner: plans the beacon's path and pings every τ.

use clap::Parser;

/// The beacon vehicle's planner.
#[derive(Debug, Parser)]
#[command(name = "beacon-planner", version, about)]
struct Cli {
    #[command(flatten)]
    args: beacon_planner::Args,
}

fn main() -> std::process::ExitCode {
    beacon_planner::main(Cli::parse().args)
}
