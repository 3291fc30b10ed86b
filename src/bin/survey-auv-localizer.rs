//! survey-auv-localizer: one survey AUV's dead reckoning and range-only EKF.

use clap::Parser;

/// Localizes one survey AUV from its dead reckoning and ranges to the beacon.
#[derive(Debug, Parser)]
#[command(name = "survey-auv-localizer", version, about)]
struct Cli {
    #[command(flatten)]
    args: survey_auv_localizer::Args,
}

fn main() -> std::process::ExitCode {
    survey_auv_localizer::main(Cli::parse().args)
}
