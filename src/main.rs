//! `navstack`: plans a beacon vehicle's path so that survey AUVs stay localised with acoustic ranges to
//! it alone (Chitre, OCEANS 2010). See the README for the commands.

use std::process::ExitCode;

use clap::Parser;
use navstack::processes;

mod cli;
mod echo_cmd;
mod evaluate_cmd;
mod experiment;
mod missions;
mod netns;
mod plan_cmd;
mod plot;
mod record_cmd;
mod replay_cmd;
mod report_cmd;
mod run_cmd;
mod summary;
mod sweep_cmd;
mod view_cmd;

/// `navstack keygen`: a new frame key from the system's entropy, created private (0600), never over
/// an existing file.
fn keygen(args: &cli::KeygenArgs) -> anyhow::Result<()> {
    use anyhow::Context;
    use std::io::{Read, Write};
    use std::os::unix::fs::OpenOptionsExt;
    let mut key = [0u8; wire::auth::KEY_BYTES];
    std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut key))
        .context("reading /dev/urandom")?;
    let mut file = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(&args.out)
        .with_context(|| format!("creating `{}` (it must not exist yet)", args.out.display()))?;
    file.write_all(wire::auth::FrameKey::text(&key).as_bytes())
        .with_context(|| format!("writing `{}`", args.out.display()))?;
    eprintln!(
        "navstack: wrote a frame key to `{}`; give it to every vehicle of the mission, and nobody else",
        args.out.display()
    );
    Ok(())
}

fn field_config(args: &cli::FieldConfigArgs) -> anyhow::Result<()> {
    use anyhow::Context;
    let mission = missions::load(args.mission.as_deref())?;
    let files = navstack::secure::field_configs(&mission)?;
    for (relative, text) in &files {
        let path = args.out.join(relative);
        if let Some(parent) = path.parent() {
            std::fs::create_dir_all(parent)
                .with_context(|| format!("creating `{}`", parent.display()))?;
        }
        std::fs::write(&path, text).with_context(|| format!("writing `{}`", path.display()))?;
    }
    eprintln!(
        "navstack: wrote {} Zenoh configurations for mission `{}` to `{}`",
        files.len(),
        mission.name,
        args.out.display()
    );
    Ok(())
}

fn field_certs(args: &cli::FieldCertsArgs) -> anyhow::Result<()> {
    let mission = missions::load(args.mission.as_deref())?;
    let written = navstack::secure::field_certs(&mission, &args.out, args.days)?;
    eprintln!(
        "navstack: issued {} files for mission `{}` under `{}`; keep certs/ca-key.pem offline, and give each host only its own keys",
        written.len(),
        mission.name,
        args.out.join("certs").display()
    );
    Ok(())
}

fn main() -> ExitCode {
    let cli = cli::Cli::parse();
    if matches!(
        cli.command,
        cli::Command::Plan(_)
            | cli::Command::Sweep(_)
            | cli::Command::Experiment(_)
            | cli::Command::Report(_)
    ) {
        // Commands without sockets: output piped into `head` and the like ends them quietly, as Unix
        // tools do, rather than a panic in `println!`. (Where sockets are written, SIGPIPE stays
        // ignored, so that a peer gone is an error, not death.)
        // SAFETY: restoring a signal's default disposition before any thread starts.
        unsafe {
            libc::signal(libc::SIGPIPE, libc::SIG_DFL);
        }
    }
    if matches!(
        cli.command,
        cli::Command::Run(_)
            | cli::Command::Rehearse(_)
            | cli::Command::Router(_)
            | cli::Command::VehicleBus(_)
            | cli::Command::Echo(_)
            | cli::Command::Record(_)
            | cli::Command::Replay(_)
            | cli::Command::View(_)
            | cli::Command::Evaluate(_)
    ) {
        // The commands on a bus log as the processes do (warnings, or `NAVSTACK_LOG`): the
        // launcher's own and its embedded router's. The processes (and modem-sim) set this up for
        // themselves in `process::main`. The others stay quiet: a sweep's in-process nodes would
        // repeat one warning per run.
        bus::process::init_logging();
    }
    let result = match cli.command {
        // The processes of `navstack run`: the launcher starts this same executable once per process.
        cli::Command::WorldSim(args) => return processes::world_sim(args),
        cli::Command::BeaconPlanner(args) => return processes::beacon_planner(args),
        cli::Command::AcousticChannelEmulator(args) => {
            return processes::acoustic_channel_emulator(args)
        }
        cli::Command::SurveyAuvLocalizer(args) => return processes::survey_auv_localizer(args),
        cli::Command::AcousticModemGateway(args) => return processes::acoustic_modem_gateway(args),
        cli::Command::ModemSim(args) => return navstack::modem_sim::main(args),
        cli::Command::Run(args) => run_cmd::run(&args),
        cli::Command::Rehearse(args) => run_cmd::rehearse(&args),
        cli::Command::Router(args) => run_cmd::router(&args),
        cli::Command::VehicleBus(args) => run_cmd::vehicle_bus(&args),
        cli::Command::Evaluate(args) => evaluate_cmd::run(&args),
        cli::Command::Echo(args) => echo_cmd::run(&args),
        cli::Command::Record(args) => record_cmd::run(&args),
        cli::Command::Replay(args) => replay_cmd::run(&args),
        cli::Command::Report(args) => report_cmd::run(&args),
        cli::Command::View(args) => view_cmd::run(&args),
        cli::Command::Plan(args) => plan_cmd::run(&args),
        cli::Command::Sweep(args) => sweep_cmd::run(&args),
        cli::Command::Experiment(cli::ExperimentCommand::Paper(args)) => {
            experiment::run_paper(&args)
        }
        cli::Command::Experiment(cli::ExperimentCommand::Beyond(args)) => {
            experiment::run_beyond(&args)
        }
        cli::Command::Keygen(args) => keygen(&args),
        cli::Command::FieldConfig(args) => field_config(&args),
        cli::Command::FieldCerts(args) => field_certs(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            if err.chain().any(|cause| cause.is::<missions::BadInput>()) {
                ExitCode::from(2)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}
