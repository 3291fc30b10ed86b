//! acoustic-channel-emulator: the water between the vehicles, in simulation.

use clap::Parser;

#[derive(Debug, Parser)]
#[command(name = "acoustic-channel-emulator", version, about)]
struct Cli {
    #[command(flatten)]
    args: navstack::processes::ChannelArgs,
}

fn main() -> std::process::ExitCode {
    navstack::processes::acoustic_channel_emulator(Cli::parse().args)
}
