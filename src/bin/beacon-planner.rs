//! beacon-planner: plans the beacon's path and pings every τ.

use clap::Parser;

#[derive(Debug, Parser)]
#[command(name = "beacon-planner", version, about)]
struct Cli {
    #[command(flatten)]
    args: navstack::processes::BeaconPlannerArgs,
}

fn main() -> std::process::ExitCode {
    navstack::processes::beacon_planner(Cli::parse().args)
}
