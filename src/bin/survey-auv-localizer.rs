//! survey-auv-localizer: one survey AUV's dead reckoning and range-only EKF.

use std::process::ExitCode;

use clap::Parser;

/// Localizes one survey AUV from its dead reckoning and ranges to the beacon.
#[derive(Debug, Parser)]
#[command(name = "survey-auv-localizer", version, about)]
struct Args {
    #[command(flatten)]
    process: bus::process::ProcessArgs,
    /// The AUV's id, as in the mission file.
    #[arg(long, value_name = "ID")]
    auv: String,
}

fn main() -> ExitCode {
    let args = Args::parse();
    bus::process::main("survey-auv-localizer", args.process, |ctx| async move {
        let config = survey_auv_localizer::Config {
            mission: ctx.mission,
            auv: args.auv,
            step_timeout: ctx.step_timeout,
        };
        survey_auv_localizer::run(config, ctx.session, ctx.shutdown).await
    })
}
