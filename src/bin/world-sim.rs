//! world-sim: the truth, the dead-reckoning sensors and the clock of a simulated mission (one per run).

use std::process::ExitCode;
use std::time::Duration;

use clap::Parser;

/// The simulated world and its lockstep clock.
#[derive(Debug, Parser)]
#[command(name = "world-sim", version, about)]
struct Args {
    #[command(flatten)]
    process: bus::process::ProcessArgs,
    /// A clock member beyond the mission's processes, e.g. the launcher's `evaluator` (repeatable).
    #[arg(long = "member", value_name = "NAME")]
    members: Vec<String>,
    /// How long to wait for every member to join (s).
    #[arg(long, value_name = "SECONDS", default_value_t = 30.0)]
    join_timeout_s: f64,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let join_timeout = Duration::from_secs_f64(args.join_timeout_s.max(0.1));
    bus::process::main("world-sim", args.process, |ctx| async move {
        let config = world_sim::Config {
            mission: ctx.mission,
            step_timeout: ctx.step_timeout,
            join_timeout,
            extra_members: args.members,
        };
        world_sim::run(config, ctx.session, ctx.shutdown)
            .await
            .map(|_| ())
    })
}
