//! acoustic-channel-emulator: the water between the vehicles, in simulation.

use std::process::ExitCode;

use clap::Parser;

/// Delivers acoustic frames with propagation delay, dropout and range noise.
#[derive(Debug, Parser)]
#[command(name = "acoustic-channel-emulator", version, about)]
struct Args {
    #[command(flatten)]
    process: bus::process::ProcessArgs,
}

fn main() -> ExitCode {
    let args = Args::parse();
    bus::process::main(
        "acoustic-channel-emulator",
        args.process,
        |ctx| async move {
            let config = acoustic_channel_emulator::Config {
                mission: ctx.mission,
                step_timeout: ctx.step_timeout,
            };
            acoustic_channel_emulator::run(config, ctx.session, ctx.shutdown).await
        },
    )
}
