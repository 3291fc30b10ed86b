//! acoustic-modem-gateway: a vehicle's bus to its acoustic modem, in the field and in rehearsals.

use clap::Parser;

#[derive(Debug, Parser)]
#[command(name = "acoustic-modem-gateway", version, about)]
struct Cli {
    #[command(flatten)]
    args: navstack::processes::GatewayArgs,
}

fn main() -> std::process::ExitCode {
    navstack::processes::acoustic_modem_gateway(Cli::parse().args)
}
