//! acoustic-channel-emulator: the water between the vehicles, in simulation.

use clap::Parser;

/// Delivers acoustic frames with propagation delay, dropout and range noise.
#[derive(Debug, Parser)]
#[command(name = "acoustic-channel-emulator", version, about)]
struct Cli {
    #[command(flatten)]
    args: acoustic_channel_emulator::Args,
}

fn main() -> std::process::ExitCode {
    acoustic_channel_emulator::main(Cli::parse().args)
}
