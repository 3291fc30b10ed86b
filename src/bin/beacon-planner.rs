//! beacon-planner: plans the beacon's path and pings every τ.

use std::process::ExitCode;

use clap::Parser;

/// The beacon vehicle's planner.
#[derive(Debug, Parser)]
#[command(name = "beacon-planner", version, about)]
struct Args {
    #[command(flatten)]
    process: bus::process::ProcessArgs,
}

fn main() -> ExitCode {
    let args = Args::parse();
    bus::process::main("beacon-planner", args.process, |ctx| async move {
        let config = beacon_planner::Config {
            mission: ctx.mission,
            step_timeout: ctx.step_timeout,
        };
        beacon_planner::run(config, ctx.session, ctx.shutdown).await
    })
}
