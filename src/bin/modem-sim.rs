//! modem-sim: simulated acoustic modems and the water between them, for rehearsals.

use clap::Parser;

#[derive(Debug, Parser)]
#[command(name = "modem-sim", version, about)]
struct Cli {
    #[command(flatten)]
    args: navstack::modem_sim::ModemSimArgs,
}

fn main() -> std::process::ExitCode {
    navstack::modem_sim::main(Cli::parse().args)
}
