//! The four processes: command line, the checks that need the mission (before any network), the node,
//! the driver. world-sim is also the lockstep clock's master.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use crate::device::Device;
use acoustic_channel_emulator::ChannelNode;
use acoustic_modem_gateway::driver::{DriverConfig, ModemKind};
use acoustic_modem_gateway::node::GatewayNode;
use beacon_planner::PlannerNode;
use bus::clock::Master;
use bus::driver::{drive, drive_with_local, ClockMode};
use bus::process::{self, Context, ProcessArgs, ProcessError};
use bus::BusError;
use survey_auv_localizer::{Localizer, LocalizerNode};
use wire::nav::Estimate;
use wire::table::NodeTable;
use world_sim::WorldNode;

fn table(mission: &navcore::mission::Mission) -> Result<NodeTable, ProcessError> {
    NodeTable::new(mission.auvs.iter().map(|a| a.id.as_str()))
        .map_err(|e| ProcessError::BadInput(e.to_string()))
}

/// world-sim's command line (also `navstack world-sim`).
#[derive(Clone, Debug, clap::Args)]
pub struct WorldSimArgs {
    #[command(flatten)]
    pub process: ProcessArgs,
    /// A clock member beyond the mission's processes, e.g. the launcher's `evaluator` (repeatable).
    #[arg(long = "member", value_name = "NAME")]
    pub members: Vec<String>,
    /// How long to wait for every member to join (s).
    #[arg(long, value_name = "SECONDS", default_value_t = 30.0)]
    pub join_timeout_s: f64,
}

/// world-sim: the truth and the sensors on either clock; in lockstep also the clock's master, which
/// waits for every member to join, runs the mission and tells everyone it is over.
pub fn world_sim(args: WorldSimArgs) -> ExitCode {
    let join_timeout = Duration::from_secs_f64(args.join_timeout_s.max(0.1));
    let extra = args.members;
    process::main(
        "world-sim",
        args.process,
        |mission| table(mission).map(|_| ()),
        move |ctx| async move {
            let mut node = WorldNode::new(&ctx.mission);
            let ClockMode::Lockstep(timing) = ctx.driver.clock else {
                return drive_node(node, ctx).await;
            };
            let mut members = table(&ctx.mission)?.members();
            members.extend(extra);
            let mut master = Master::new(
                &ctx.session,
                &ctx.mission.name,
                members,
                timing,
                ctx.rejections.clone(),
            )
            .await?;
            let end_ns = ctx.driver.end_ns;
            let mut interrupt = ctx.shutdown.clone();
            let clock = async move {
                let mut outcome = tokio::select! {
                    outcome = async {
                        master.wait_joined(join_timeout).await?;
                        master.run(0, end_ns, |_, _| {}).await
                    } => outcome.map_err(ProcessError::Bus),
                    () = interrupt.requested() => Err(ProcessError::Interrupted),
                };
                // A Ctrl-C at a terminal signals every process of the group at once: a member's
                // stopping on it can reach the master just before world-sim's own signal. Give that
                // signal a moment to arrive before calling the member's stop a failure.
                if let Err(ProcessError::Bus(BusError::MemberStopped { .. })) = &outcome {
                    if !interrupt.is_requested() {
                        let _ =
                            tokio::time::timeout(Duration::from_millis(500), interrupt.requested())
                                .await;
                    }
                }
                if interrupt.is_requested() && outcome.is_err() {
                    outcome = Err(ProcessError::Interrupted);
                }
                match outcome {
                    Ok(summary) => {
                        master
                            .stop(true, "mission complete", summary.steps, summary.digest)
                            .await?;
                        Ok(())
                    }
                    // A signal (here, or one that stopped a member just before ours came): a clean stop
                    // for everyone.
                    Err(ProcessError::Interrupted) => {
                        master.stop(false, "interrupted", 0, 0).await?;
                        Ok(())
                    }
                    Err(err) => {
                        // Tell the others why; the error itself is what this process reports.
                        let _ = master.stop(false, &err.to_string(), 0, 0).await;
                        Err(err)
                    }
                }
            };
            let world = drive(
                &mut node,
                &ctx.session,
                &ctx.driver,
                ctx.rejections.clone(),
                ctx.shutdown.clone(),
            );
            let (clock, world) = tokio::join!(clock, world);
            clock?;
            world.map(|_| ())
        },
    )
}

/// beacon-planner's command line (also `navstack beacon-planner`).
#[derive(Clone, Debug, clap::Args)]
pub struct BeaconPlannerArgs {
    #[command(flatten)]
    pub process: ProcessArgs,
}

/// beacon-planner: pings and decides on every navigation fix.
pub fn beacon_planner(args: BeaconPlannerArgs) -> ExitCode {
    process::main(
        "beacon-planner",
        args.process,
        |mission| table(mission).map(|_| ()),
        |ctx| async move { drive_node(PlannerNode::new(&ctx.mission), ctx).await },
    )
}

/// acoustic-channel-emulator's command line (also `navstack acoustic-channel-emulator`).
#[derive(Clone, Debug, clap::Args)]
pub struct ChannelArgs {
    #[command(flatten)]
    pub process: ProcessArgs,
}

/// acoustic-channel-emulator: the water between the vehicles.
pub fn acoustic_channel_emulator(args: ChannelArgs) -> ExitCode {
    process::main(
        "acoustic-channel-emulator",
        args.process,
        |mission| table(mission).map(|_| ()),
        |ctx| async move {
            let node = ChannelNode::new(&ctx.mission)
                .map_err(|e| ProcessError::BadInput(e.to_string()))?;
            drive_node(node, ctx).await
        },
    )
}

/// survey-auv-localizer's command line (also `navstack survey-auv-localizer`).
#[derive(Clone, Debug, clap::Args)]
pub struct LocalizerArgs {
    #[command(flatten)]
    pub process: ProcessArgs,
    /// The AUV's id, as in the mission file.
    #[arg(long, value_name = "ID")]
    pub auv: String,
    /// Start from this estimate instead of the mission's start (a restarted process): a file holding
    /// one encoded `Estimate`, the last this AUV's localizer published (`navstack run` writes it when it
    /// restarts the process).
    #[arg(long, value_name = "FILE")]
    pub resume_from: Option<PathBuf>,
}

/// survey-auv-localizer: one AUV's estimate.
pub fn survey_auv_localizer(args: LocalizerArgs) -> ExitCode {
    let auv = args.auv;
    let resume_from = args.resume_from;
    let check_auv = auv.clone();
    process::main(
        "survey-auv-localizer",
        args.process,
        move |mission| {
            Localizer::new(mission, &check_auv)
                .map(|_| ())
                .map_err(|e| ProcessError::BadInput(format!("--auv: {e}")))
        },
        |ctx| async move {
            let localizer = match &resume_from {
                None => Localizer::new(&ctx.mission, &auv),
                Some(path) => {
                    let bytes = std::fs::read(path).map_err(|e| {
                        ProcessError::BadInput(format!(
                            "--resume-from `{}`: cannot read it: {e}",
                            path.display()
                        ))
                    })?;
                    let estimate: Estimate = wire::node::decode_checked(&bytes).map_err(|e| {
                        ProcessError::BadInput(format!("--resume-from `{}`: {e}", path.display()))
                    })?;
                    tracing::warn!(
                        t_s = wire::s_from_ns(estimate.header.t_ns),
                        "resuming from the last published estimate"
                    );
                    Localizer::resume(&ctx.mission, &auv, &estimate)
                }
            }
            .map_err(|e| ProcessError::BadInput(e.to_string()))?;
            let node = LocalizerNode::from_localizer(localizer, &ctx.mission.name, &auv);
            drive_node(node, ctx).await
        },
    )
}

/// acoustic-modem-gateway's command line (also `navstack acoustic-modem-gateway`).
#[derive(Clone, Debug, clap::Args)]
pub struct GatewayArgs {
    #[command(flatten)]
    pub process: ProcessArgs,
    /// The node whose modem this is: `beacon` or an AUV's id.
    #[arg(long, value_name = "NODE")]
    pub node: String,
    /// The modem's protocol: micromodem or evologics (default: the mission's `[modem] kind`).
    #[arg(long, value_name = "KIND")]
    pub modem: Option<ModemKind>,
    /// Where the modem is: `tcp:HOST:PORT` or `serial:/dev/PATH[:BAUD]` (19200 baud by default).
    #[arg(long, value_name = "DEVICE")]
    pub device: Device,
}

/// The Micro-Modem transmits synchronously on a PPS edge, a whole UTC second: every ping's transmit
/// time (epoch + kτ + ping delay) must be one, or every ping would be refused.
pub fn whole_second_pings(
    mission: &navcore::mission::Mission,
    epoch_unix_ns: i64,
) -> Result<(), ProcessError> {
    let whole = |s: f64| (s - s.round()).abs() < 1e-9;
    let (tau, delay) = (mission.model.tau_s, mission.ranging.ping_delay_s);
    if !whole(tau) || !whole(delay) || epoch_unix_ns.rem_euclid(1_000_000_000) != 0 {
        return Err(ProcessError::BadInput(format!(
            "the Micro-Modem pings on whole UTC seconds: model.tau_s ({tau}), ranging.ping_delay_s \
             ({delay}) and the epoch's fraction of a second ({} ns) must be whole seconds",
            epoch_unix_ns.rem_euclid(1_000_000_000)
        )));
    }
    Ok(())
}

/// acoustic-modem-gateway: a vehicle's bus to its modem, on the wall clock.
pub fn acoustic_modem_gateway(args: GatewayArgs) -> ExitCode {
    let node_name = args.node;
    let check_node = node_name.clone();
    let device = args.device;
    let kind = args.modem;
    let lockstep = args.process.clock == process::Clock::Lockstep;
    process::main(
        "acoustic-modem-gateway",
        args.process,
        move |mission| {
            if lockstep {
                return Err(ProcessError::BadInput(
                    "the gateway talks to a modem on the wall clock: add --clock wall".into(),
                ));
            }
            let table = table(mission)?;
            if table.address(&check_node).is_none() {
                return Err(ProcessError::BadInput(format!(
                    "--node: `{check_node}` is not one of the mission's nodes (beacon, {})",
                    table.auvs().join(", ")
                )));
            }
            Ok(())
        },
        move |ctx| async move {
            let ClockMode::Wall(wall) = ctx.driver.clock else {
                return Err(ProcessError::BadInput("--clock wall is needed".into()));
            };
            let mission = &ctx.mission;
            let table = table(mission)?;
            let address = table.address(&node_name).unwrap_or_default();
            let epoch_unix_ns = wall
                .epoch
                .duration_since(std::time::UNIX_EPOCH)
                .map_err(|_| ProcessError::BadInput("--epoch is before 1970".into()))?
                .as_nanos() as i64;
            let mut config = DriverConfig::new(address, epoch_unix_ns);
            config.sound_speed_mps = mission.channel.sound_speed_mps;
            config.long_rate = mission.modem.rate;
            config.micromodem2 = mission.modem.micromodem2;
            // The beacon's pings at rate 0 (robust, and one frame); an AUV's reports at [modem] rate,
            // so that a ping and a report fit one period.
            config.short_at_rate0 = address == wire::table::BEACON_ADDRESS;
            config.command_timeout_ns = wire::ns_from_s(mission.modem.command_timeout_s);
            let kind = kind.unwrap_or(mission.modem.kind);
            if kind == ModemKind::MicroModem && address == wire::table::BEACON_ADDRESS {
                whole_second_pings(mission, epoch_unix_ns)?;
            }
            let hang_ns = config.command_timeout_ns.saturating_mul(2);
            let (to_device, commands) = tokio::sync::mpsc::unbounded_channel();
            let (events, local) = tokio::sync::mpsc::unbounded_channel();
            let mut node = GatewayNode::new(
                &mission.name,
                &table,
                &node_name,
                &device.to_string(),
                acoustic_modem_gateway::driver::driver(kind, config),
                Box::new(move |command| {
                    // The link task is gone only when the process is stopping.
                    let _ = to_device.send(command);
                }),
                hang_ns,
            )
            .map_err(ProcessError::BadInput)?;
            tracing::info!(node = %node_name, modem = %kind, %device, "gateway starting");
            let link = tokio::spawn(crate::device::run(device, events, commands));
            let outcome = drive_with_local(
                &mut node,
                &ctx.session,
                &ctx.driver,
                ctx.rejections,
                ctx.shutdown,
                local,
            )
            .await;
            drop(node);
            let _ = link.await;
            outcome.map(|_| ())
        },
    )
}

/// Drives `node` until the run ends.
async fn drive_node<N: wire::node::Node>(mut node: N, ctx: Context) -> Result<(), ProcessError> {
    drive(
        &mut node,
        &ctx.session,
        &ctx.driver,
        ctx.rejections,
        ctx.shutdown,
    )
    .await
    .map(|_| ())
}
