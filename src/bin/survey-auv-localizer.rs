//! survey-auv-localizer: one survey AUV's dead reckoning and range-only EKF.

use clap::Parser;

#[derive(Debug, Parser)]
#[command(name = "survey-auv-localizer", version, about)]
struct Cli {
    #[command(flatten)]
    args: navstack::processes::LocalizerArgs,
}

fn main() -> std::process::ExitCode {
    navstack::processes::survey_auv_localizer(Cli::parse().args)
}
