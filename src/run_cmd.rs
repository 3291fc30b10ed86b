//! `navstack run`: the whole stack as separate OS processes on a Zenoh router embedded here on loopback,
//! then the report (DESIGN.md 5.1, 5.4).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime};

use anyhow::{bail, Context};
use bus::clock::Timing;
use bus::driver::{drive, ClockMode, DriverConfig, WallClock};
use bus::gate::Rejections;
use bus::process::{members, Clock, Shutdown};
use bus::secure::SecureBus;
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use navcore::mission::{Mission, Mode};
use serde::Serialize;
use tokio::process::{Child, Command};

use crate::cli::RunArgs;
use crate::missions;
use crate::plot::{self, Figure, Series};
use navcore::metrics::ErrorStats;
use navstack::evaluator::{AuvSample, Evaluator, LinkCount, Observations};

/// How long a step may take before the run is declared stalled (wall-clock).
const STEP_TIMEOUT: Duration = Duration::from_secs(30);

/// The most restarts of crashed processes in one wall-clock mission.
const MAX_RESTARTS: u32 = 5;

/// One process of the run, as the launcher starts (and on the wall clock restarts) it.
struct Process {
    name: String,
    subcommand: &'static str,
    /// Its arguments, `--mission` and the bus and clock flags included.
    args: Vec<String>,
    child: Child,
    log: PathBuf,
    status_file: PathBuf,
    restarts: u32,
    /// Payloads refused by earlier incarnations (restarted processes), per key.
    carried: BTreeMap<String, u64>,
    /// Frames refused by earlier incarnations, per kind.
    carried_frames: BTreeMap<String, u64>,
    /// The network namespace it runs in (`rehearse --netns`), or the launcher's.
    netns: Option<String>,
    /// A vehicle's bus: it runs until the other processes have stopped, and is then asked to stop.
    outlives: bool,
}

impl Process {
    fn spawn(
        exe: &Path,
        subcommand: &str,
        args: &[String],
        log: &Path,
        netns: Option<&str>,
    ) -> anyhow::Result<Child> {
        let log_file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(log)
            .with_context(|| format!("creating `{}`", log.display()))?;
        // `ip netns exec` enters the namespace and execs the process: the child's pid is its own.
        let mut command = match netns {
            Some(netns) => {
                let mut c = Command::new("ip");
                c.args(["netns", "exec", netns]).arg(exe);
                c
            }
            None => Command::new(exe),
        };
        command
            .arg(subcommand)
            .args(args)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(log_file)
            .kill_on_drop(true)
            .spawn()
            .with_context(|| format!("starting `{subcommand}`"))
    }
}

#[derive(Serialize)]
struct Stats {
    rms: f64,
    max: f64,
}

#[derive(Serialize)]
struct AuvReport {
    id: String,
    true_error_m: Stats,
    ekf_sigma_m: Stats,
    model_error_m: Stats,
    /// Steps for which the localizer published no estimate (down, restarting): scored with the last
    /// estimate before.
    steps_without_estimate: usize,
}

#[derive(Serialize)]
pub(crate) struct ProcessReport {
    pub name: String,
    /// None for a process on another host (`navstack evaluate`).
    pub pid: Option<u32>,
    pub exit_code: Option<i32>,
    /// Times the launcher restarted it (wall clock only).
    pub restarts: u32,
    /// Payloads it received and refused (bad version, bad encoding, wrong sender, stale), all
    /// incarnations.
    pub rejected_inputs: u64,
    /// The same, per key.
    pub rejected_by_key: BTreeMap<String, u64>,
    /// Of those, the acoustic frames refused for their tag or freshness (`[security]
    /// frame_key_file`), per kind: `unauthenticated` (no tag, or a wrong one: forged, altered, from
    /// another address), `replayed` (a sequence number already accepted), `out_of_window` (a time too
    /// far from the receiver's clock). Absent when none were.
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub frames_rejected: BTreeMap<String, u64>,
    /// Wall clock: how late its inputs arrived after the time in their header (ms; the last
    /// incarnation's): for a localizer's dead reckoning and receptions, one bus hop plus the
    /// publisher's waking.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub input_lateness_ms: Option<serde_json::Value>,
}

#[derive(Serialize)]
pub(crate) struct Report {
    mission: String,
    seed: u64,
    mode: Mode,
    clock: &'static str,
    time_scale: f64,
    /// Whether the mission ran to its end (false: interrupted; the report holds what was seen).
    pub completed: bool,
    sim_time_s: f64,
    wall_time_s: f64,
    real_time_factor: f64,
    auvs: Vec<AuvReport>,
    links: Vec<LinkCount>,
    processes: Vec<ProcessReport>,
    /// Payloads the run's own evaluator refused.
    evaluator_rejected_inputs: u64,
    /// Clock steps, microsteps included (lockstep; 0 on the wall clock).
    steps: u64,
    /// The clock's fold of every member's per-step digest: equal runs have equal digests (lockstep).
    digest: String,
}

/// What a run produced, for its report.
pub(crate) struct Launched {
    pub obs: Observations,
    pub processes: Vec<ProcessReport>,
    pub evaluator_rejected: u64,
    pub completed: bool,
}

pub fn run(args: &RunArgs) -> anyhow::Result<()> {
    run_layout(args, None)
}

/// The field layout of DESIGN 1.1 on one machine, for `navstack rehearse`.
#[derive(Clone, Debug)]
pub(crate) struct Rehearsal {
    /// The modems' protocol.
    pub modem: acoustic_modem_gateway::driver::ModemKind,
    /// Modems already listening (`HOST`, `BASE`: node n's modem on port BASE + n + 1), instead of
    /// modem-sim.
    pub modem_endpoint: Option<navstack::modem_sim::Listen>,
    /// `--netns`: the namespaces of the water and of each vehicle, made already; the launcher is in
    /// the water's.
    pub netns: Option<crate::netns::Layout>,
}

/// The least `[ranging] ping_delay_s` over a modem: the Micro-Modem needs its cycle command half a
/// second before the PPS edge it transmits on (see the gateway's driver), the bus hop and the
/// planner's decision come first.
pub(crate) const MODEM_PING_DELAY_S: f64 = 1.0;

/// The mission text a rehearsal runs: `text` with `[modem] kind` set to the modem used and
/// `[ranging] ping_delay_s` at least [`MODEM_PING_DELAY_S`].
fn rehearsal_text(text: &str, origin: &str, rehearsal: &Rehearsal) -> anyhow::Result<String> {
    let mut table: toml::Table = text
        .parse()
        .map_err(|e| missions::BadInput(format!("mission `{origin}`: {e}")))?;
    let section = |table: &mut toml::Table, name: &str| -> anyhow::Result<toml::Table> {
        match table.remove(name) {
            None => Ok(toml::Table::new()),
            Some(toml::Value::Table(t)) => Ok(t),
            Some(_) => Err(missions::BadInput(format!(
                "mission `{origin}`: `{name}` is not a table"
            ))
            .into()),
        }
    };
    let mut ranging = section(&mut table, "ranging")?;
    let delay = ranging
        .get("ping_delay_s")
        .and_then(|v| v.as_float().or_else(|| v.as_integer().map(|i| i as f64)))
        .unwrap_or(0.0);
    if delay < MODEM_PING_DELAY_S {
        ranging.insert(
            "ping_delay_s".into(),
            toml::Value::Float(MODEM_PING_DELAY_S),
        );
    }
    table.insert("ranging".into(), toml::Value::Table(ranging));
    let mut modem = section(&mut table, "modem")?;
    modem.insert(
        "kind".into(),
        toml::Value::String(rehearsal.modem.name().into()),
    );
    table.insert("modem".into(), toml::Value::Table(modem));
    Ok(toml::to_string(&table)?)
}

pub(crate) fn run_layout(args: &RunArgs, rehearsal: Option<&Rehearsal>) -> anyhow::Result<()> {
    let started = Instant::now();
    let mut mission = missions::load(args.mission.as_deref())?;
    let rehearsal_mission = match rehearsal {
        None => None,
        Some(r) => {
            let (text, origin) = match &args.mission {
                Some(path) => (
                    std::fs::read_to_string(path)
                        .with_context(|| format!("reading `{}`", path.display()))?,
                    path.display().to_string(),
                ),
                None => (
                    missions::DEFAULT_MISSION.to_owned(),
                    "config/default.toml".to_owned(),
                ),
            };
            let text = rehearsal_text(&text, &origin, r)?;
            mission = Mission::parse(&text, &mission.name)
                .map_err(|e| missions::BadInput(format!("mission `{origin}`: {e}")))?;
            if mission.ranging.ping_delay_s > MODEM_PING_DELAY_S {
                eprintln!(
                    "navstack: pings leave {} s after each decision ([ranging] ping_delay_s)",
                    mission.ranging.ping_delay_s
                );
            }
            if r.modem == acoustic_modem_gateway::driver::ModemKind::MicroModem {
                navstack::processes::whole_second_pings(&mission, 0)
                    .map_err(|e| missions::BadInput(e.to_string()))?;
            }
            Some(text)
        }
    };
    // Pings are stamped with their transmit time, ahead of when they are published: within what a
    // wall-clock receiver accepts (2 s of wall time ahead of its clock).
    if args.clock == Clock::Wall && mission.ranging.ping_delay_s >= 1.8 * args.time_scale {
        return Err(missions::BadInput(format!(
            "--time-scale {}: pings stamped {} s ahead ([ranging] ping_delay_s) would be more than 2 s of wall time early for their receivers; use a time scale of at least {}",
            args.time_scale,
            mission.ranging.ping_delay_s,
            (mission.ranging.ping_delay_s / 1.8 * 100.0).ceil() / 100.0
        ))
        .into());
    }
    if let Some(seed) = args.seed {
        mission.seed = seed;
    }
    if !(args.time_scale.is_finite() && args.time_scale > 0.0) {
        return Err(missions::BadInput(format!(
            "--time-scale: expected a positive factor, got {}",
            args.time_scale
        ))
        .into());
    }
    if args.clock == Clock::Lockstep && args.time_scale != 1.0 {
        return Err(missions::BadInput(
            "--time-scale is for the wall clock: add --clock wall".into(),
        )
        .into());
    }
    if !(args.partition_grace_s.is_finite() && args.partition_grace_s > 0.0) {
        return Err(missions::BadInput(format!(
            "--partition-grace-s: expected a positive number of seconds, got {}",
            args.partition_grace_s
        ))
        .into());
    }
    wire::table::NodeTable::new(mission.auvs.iter().map(|a| a.id.as_str()))
        .map_err(|e| missions::BadInput(format!("the mission's AUVs: {e}")))?;
    let out = match &args.out {
        Some(dir) => dir.clone(),
        None => PathBuf::from("runs").join(format!("{}-{}", mission.name, timestamp())),
    };
    for dir in ["logs", "status", "state"] {
        std::fs::create_dir_all(out.join(dir))
            .with_context(|| format!("creating `{}`", out.join(dir).display()))?;
    }
    // Every process reads the same file, kept with the results.
    let mission_file = out.join("mission.toml");
    match (&rehearsal_mission, &args.mission) {
        (Some(text), _) => std::fs::write(&mission_file, text),
        (None, Some(path)) => std::fs::copy(path, &mission_file).map(|_| ()),
        (None, None) => std::fs::write(&mission_file, missions::DEFAULT_MISSION),
    }
    .with_context(|| format!("writing `{}`", mission_file.display()))?;
    copy_frame_key(args.mission.as_deref(), &mission, &out)?;

    // A lockstep run's peers talk to one another directly, so the router carries little: its zenoh
    // runs on one thread, as every process's does, and the evaluator runs on that thread too (see
    // `block_on_zenoh_thread`; the default mission's launcher: 4.6 s → 2.5 s of CPU with ten AUVs).
    // Elsewhere every message crosses the router, which keeps zenoh's threads.
    let one_thread = peer_mesh(args, rehearsal) && !args.in_process;
    if one_thread {
        bus::session::configure_zenoh_runtime();
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let launched = if args.in_process {
        if args.clock == Clock::Wall {
            return Err(missions::BadInput(
                "--in-process runs on the lockstep clock: drop --clock wall".into(),
            )
            .into());
        }
        let (_, obs) = navstack::in_process::run(&mission)?;
        Launched {
            obs,
            processes: Vec::new(),
            evaluator_rejected: 0,
            completed: true,
        }
    } else {
        let work = {
            let (mission, mission_file, out, args) = (
                mission.clone(),
                mission_file.clone(),
                out.clone(),
                args.clone(),
            );
            let rehearsal = rehearsal.cloned();
            async move { launch(&mission, &mission_file, &out, &args, rehearsal.as_ref()).await }
        };
        if one_thread {
            bus::session::block_on_zenoh_thread(&runtime, work).map_err(anyhow::Error::msg)??
        } else {
            runtime.block_on(work)?
        }
    };
    let wall_time_s = started.elapsed().as_secs_f64();
    let report = write_outputs(
        &mission,
        launched,
        args.clock,
        args.time_scale,
        wall_time_s,
        &out,
    )?;
    if args.json {
        // The report is on disk already: a reader that stopped early (`| head`) loses only its copy.
        let mut stdout = std::io::stdout().lock();
        match writeln!(stdout, "{}", serde_json::to_string_pretty(&report)?) {
            Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => return Err(e.into()),
            _ => {}
        }
    } else {
        print_summary(&report, &out);
    }
    if !report.completed {
        bail!(
            "interrupted: the partial report is in `{}`",
            out.join("report.json").display()
        );
    }
    Ok(())
}

/// `navstack rehearse`: the field layout on one machine (DESIGN 1.1, 5.6).
pub fn rehearse(args: &crate::cli::RehearseArgs) -> anyhow::Result<()> {
    if args.netns && args.modem_endpoint.is_some() {
        return Err(missions::BadInput(
            "--netns with --modem-endpoint: modems already listening are outside the rehearsal's namespaces, out of the vehicles' reach; drop one of them".into(),
        )
        .into());
    }
    let mission = missions::load(args.mission.as_deref())?;
    let modem = args.modem.unwrap_or(mission.modem.kind);
    if let Some(listen) = &args.modem_endpoint {
        let last = u32::from(listen.base) + mission.auvs.len() as u32 + 1;
        if last > u32::from(u16::MAX) {
            return Err(missions::BadInput(format!(
                "--modem-endpoint `tcp:{}:{}`: the last node's modem would be on port {last}, past 65535",
                listen.host, listen.base
            ))
            .into());
        }
    }
    if mission.ranging.mode == navcore::mission::RangingMode::Twtt
        && modem == navcore::mission::ModemKind::MicroModem
    {
        check_two_way_airtime(&mission)?;
    }
    let modem_endpoint = args.modem_endpoint.clone();
    let run_args = RunArgs {
        mission: args.mission.clone(),
        out: Some(args.out.clone().unwrap_or_else(|| {
            PathBuf::from("runs").join(format!("{}-rehearsal-{}", mission.name, timestamp()))
        })),
        seed: args.seed,
        json: args.json,
        reverse_start: false,
        clock: Clock::Wall,
        time_scale: args.time_scale,
        listen: Vec::new(),
        partition_grace_s: 60.0,
        in_process: false,
        no_record: false,
        secure: args.secure,
    };
    // Made here, before any thread starts (this thread then moves into the water's namespace), and
    // removed when the rehearsal returns, however it ends.
    let namespaces = if args.netns {
        let table = wire::table::NodeTable::new(mission.auvs.iter().map(|a| a.id.as_str()))
            .map_err(|e| missions::BadInput(format!("the mission's AUVs: {e}")))?;
        let namespaces = crate::netns::Namespaces::create(table.nodes())?;
        namespaces.enter_water()?;
        Some(namespaces)
    } else {
        None
    };
    run_layout(
        &run_args,
        Some(&Rehearsal {
            modem,
            modem_endpoint,
            netns: namespaces.as_ref().map(|n| n.layout.clone()),
        }),
    )
}

/// Two-way ranging with Micro-Modems: the ping, the exchange and the report must share one period
/// (modem-sim's packet durations, those of the real modem). Refused when they cannot fit even with the
/// AUVs next to the beacon; a warning when they fit only closer than the planner's maximum range
/// (beyond it the report runs into the next ping and is lost at the beacon, which cannot hear while it
/// transmits).
fn check_two_way_airtime(mission: &Mission) -> anyhow::Result<()> {
    let cfg =
        modem_sim::micromodem::MicroModemConfig::new(1, 0, modem_sim::micromodem::Generation::Mm2);
    let rate = mission.modem.rate;
    let c = mission.channel.sound_speed_mps;
    let report = wire::acoustic::MAX_REPORT_BYTES;
    let tau_s = mission.model.tau_s;
    let at = |range_m: f64| wire::s_from_ns(cfg.two_way_period_ns(rate, report, range_m, c));
    let (near_s, far_s) = (at(0.0), at(mission.planner.max_range_m));
    let what = format!(
        "two-way ranging with Micro-Modems: the rate-0 ping, the interrogation and its reply, and a \
         report at `[modem] rate` {rate} take {near_s:.2} s of the {tau_s} s period, plus four travel \
         times ({far_s:.2} s in all at the planner's maximum range of {} m)",
        mission.planner.max_range_m
    );
    if near_s > tau_s {
        return Err(missions::BadInput(format!(
            "{what}: they cannot fit; choose a faster `[modem] rate` or a longer `model.tau_s`"
        ))
        .into());
    }
    if far_s > tau_s {
        eprintln!(
            "warning: {what}: past {:.0} m the reports run into the next ping and are lost at the beacon; a faster `[modem] rate` avoids it",
            (tau_s - near_s) / 4.0 * c
        );
    }
    Ok(())
}

/// `navstack router`: a Zenoh router until Ctrl-C or SIGTERM.
pub fn router(args: &crate::cli::RouterArgs) -> anyhow::Result<()> {
    let mut listen = args.listen.clone();
    if listen.is_empty() && args.zenoh_config.is_none() {
        listen.push("tcp/0.0.0.0:7447".to_owned());
    }
    let bus_args = bus::session::BusArgs {
        connect: args.connect.clone(),
        listen: listen.clone(),
        mode: bus::session::Mode::Router,
        zenoh_config: args.zenoh_config.clone(),
        multicast_scouting: false,
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    runtime.block_on(async {
        let session = bus::session::open(&bus_args).await?;
        match &args.zenoh_config {
            Some(file) if listen.is_empty() => eprintln!(
                "navstack router listening as `{}` says; Ctrl-C to stop",
                file.display()
            ),
            _ => eprintln!("navstack router listening on {listen:?}; Ctrl-C to stop"),
        }
        Shutdown::on_signals().requested().await;
        session
            .close()
            .await
            .map_err(|e| anyhow::anyhow!("closing the router: {e}"))?;
        Ok(())
    })
}

/// `navstack vehicle-bus` (hidden; `rehearse --netns` starts one in each vehicle's namespace): the
/// vehicle's router, the relays of [`relayed_keys`] between it and the water's router, and a census of
/// every key that goes by on the vehicle's bus (its status file), until SIGTERM.
pub fn vehicle_bus(args: &crate::cli::VehicleBusArgs) -> anyhow::Result<()> {
    let mission = missions::load(Some(&args.mission))?;
    let table = wire::table::NodeTable::new(mission.auvs.iter().map(|a| a.id.as_str()))
        .map_err(|e| missions::BadInput(format!("the mission's AUVs: {e}")))?;
    if !table.nodes().contains(&args.node) {
        return Err(missions::BadInput(format!(
            "--node `{}`: not a node of mission `{}` (nodes: {})",
            args.node,
            mission.name,
            table.nodes().join(", ")
        ))
        .into());
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    runtime.block_on(async {
        let shutdown = Shutdown::on_signals();
        let router = bus::session::open(&bus::session::BusArgs {
            connect: Vec::new(),
            listen: vec![args.listen.clone()],
            mode: bus::session::Mode::Router,
            zenoh_config: args.router_config.clone(),
            multicast_scouting: false,
        })
        .await?;
        let water = bus::session::open_waiting(&bus::session::BusArgs {
            zenoh_config: args.water_config.clone(),
            ..bus::session::BusArgs::client(&args.water)
        })
        .await?;
        let relays = relay_vehicle(&water, &router, &mission.name, &args.node).await?;
        let census = Arc::new(Mutex::new(BTreeMap::<String, u64>::new()));
        let counts = census.clone();
        let _census = router
            .declare_subscriber(wire::keys::all(&mission.name))
            .callback(move |sample| {
                if let Ok(mut counts) = counts.lock() {
                    *counts.entry(sample.key_expr().to_string()).or_insert(0) += 1;
                }
            })
            .await
            .map_err(|e| anyhow::anyhow!("subscribing to the vehicle's bus: {e}"))?;
        eprintln!(
            "navstack vehicle-bus `{}` listening on {}, relaying to the water at {}",
            args.node, args.listen, args.water
        );
        let write_status = || -> anyhow::Result<()> {
            let Some(path) = &args.status_file else {
                return Ok(());
            };
            let keys = census.lock().map(|c| c.clone()).unwrap_or_default();
            let json = serde_json::json!({ "node": args.node, "keys_seen": keys });
            // Whole or not at all: a reader never sees half a file.
            let tmp = path.with_extension("json.tmp");
            std::fs::write(&tmp, serde_json::to_string_pretty(&json)? + "\n")
                .and_then(|()| std::fs::rename(&tmp, path))
                .with_context(|| format!("writing `{}`", path.display()))
        };
        let mut stop = shutdown.clone();
        let mut tick = tokio::time::interval(Duration::from_secs(1));
        loop {
            tokio::select! {
                () = stop.requested() => break,
                _ = tick.tick() => write_status()?,
            }
        }
        write_status()?;
        drop(relays);
        let _ = water.close().await;
        router
            .close()
            .await
            .map_err(|e| anyhow::anyhow!("closing the vehicle's router: {e}"))?;
        Ok(())
    })
}

/// Whether the run's processes are peers of one another (lockstep, not secure, not a rehearsal): see
/// `common_args`.
fn peer_mesh(args: &RunArgs, rehearsal: Option<&Rehearsal>) -> bool {
    args.clock == Clock::Lockstep && !args.secure && rehearsal.is_none()
}

/// The flags every process of the run gets, after its own: `name`'s, on the bus at `endpoint` (or,
/// in a lockstep run's mesh with `sockets`, at the router's Unix socket, listening on its own).
fn common_args(
    mission: &Mission,
    mission_file: &Path,
    (name, endpoint): (&str, &str),
    sockets: Option<&bus::session::UnixSockets>,
    args: &RunArgs,
    epoch: Option<SystemTime>,
) -> Vec<String> {
    let (connect, listen) = match sockets {
        Some(sockets) => (sockets.endpoint("router"), sockets.endpoint(name)),
        None => (endpoint.to_owned(), "tcp/127.0.0.1:0".to_owned()),
    };
    let mut common = vec![
        "--mission".to_owned(),
        mission_file.display().to_string(),
        "--connect".to_owned(),
        connect,
        "--seed".to_owned(),
        mission.seed.to_string(),
    ];
    match epoch {
        Some(epoch) => common.extend([
            "--clock".to_owned(),
            "wall".to_owned(),
            "--time-scale".to_owned(),
            args.time_scale.to_string(),
            "--epoch".to_owned(),
            bus::process::format_epoch(epoch),
        ]),
        // Lockstep: peers of one another (through the router's gossip), so that a message goes from
        // its publisher to its subscribers directly, not through the router: the clock's round trips
        // are the run's critical path (default mission 2.5 s → 2.2 s, ten AUVs 13.2 s → 11.3 s). A
        // message lost while peers connect is recovered by the clock's re-grants; on the wall clock,
        // where nothing is re-sent, every process stays a client of the router.
        None => {
            common.extend([
                "--partition-grace-s".to_owned(),
                args.partition_grace_s.to_string(),
            ]);
            // A secure bus has no mesh: peers' links to one another would bypass the router's
            // access list.
            if !args.secure {
                common.extend([
                    "--mode".to_owned(),
                    "peer".to_owned(),
                    "--listen".to_owned(),
                    listen,
                ]);
            }
        }
    }
    common
}

/// The keys a rehearsal relays between the water's bus (world-sim, modem-sim, the evaluator) and
/// `node`'s bus: (onto the vehicle's bus, off it). Onto it, the vehicle's own sensors (world-sim stands
/// for them); off it, what the evaluator scores and counts (a topside station's view). Nothing of one
/// vehicle reaches another's bus: only modem frames cross between vehicles.
fn relayed_keys(mission: &str, node: &str) -> (Vec<String>, Vec<String>) {
    let off = |mut extra: Vec<String>| {
        extra.extend([
            wire::keys::acoustic_tx(mission, node),
            wire::keys::acoustic_rx(mission, node),
            wire::keys::modem_link(mission, node),
        ]);
        extra
    };
    if node == wire::table::BEACON {
        (
            vec![wire::keys::beacon_nav(mission)],
            off(vec![
                wire::keys::beacon_command(mission),
                wire::keys::planner_state(mission),
                wire::keys::planned_path(mission),
            ]),
        )
    } else {
        (
            vec![wire::keys::dead_reckoning(mission, node)],
            off(vec![wire::keys::estimate(mission, node)]),
        )
    }
}

/// The relays of [`relayed_keys`] between the water's bus and `node`'s; they stop when dropped.
async fn relay_vehicle(
    water: &zenoh::Session,
    vehicle: &zenoh::Session,
    mission: &str,
    node: &str,
) -> Result<Vec<zenoh::pubsub::Subscriber<()>>, bus::BusError> {
    let (onto, off) = relayed_keys(mission, node);
    let mut relays = Vec::new();
    for key in onto {
        relays.push(bus::session::relay(water, vehicle, &key).await?);
    }
    for key in off {
        relays.push(bus::session::relay(vehicle, water, &key).await?);
    }
    Ok(relays)
}

/// A free base port for `count` modems (ports BASE + 1 ..= BASE + count free on loopback now), below
/// the kernel's ephemeral range, so that no connection the run's processes open in the meantime takes
/// one of them before modem-sim binds it.
fn free_modem_base(count: u16) -> anyhow::Result<u16> {
    let ephemeral_low: u16 = std::fs::read_to_string("/proc/sys/net/ipv4/ip_local_port_range")
        .ok()
        .and_then(|t| t.split_whitespace().next().and_then(|p| p.parse().ok()))
        .unwrap_or(32768);
    let (low, high) = (10_000u16, ephemeral_low.saturating_sub(count + 1));
    if high <= low {
        bail!("no room below the ephemeral ports ({ephemeral_low}) for {count} simulated modems");
    }
    // Start somewhere that depends on this process, so that rehearsals side by side do not all
    // probe the same ports first.
    let span = u32::from(high - low);
    let start = (std::process::id() * 97) % span;
    for k in 0..span.min(2000) {
        let base = low + ((start + k * 37) % span) as u16;
        let free =
            (1..=count).all(|a| std::net::TcpListener::bind(("127.0.0.1", base + a)).is_ok());
        if free {
            return Ok(base);
        }
    }
    bail!("no {count} free loopback ports in a row for the simulated modems")
}

/// The modems' base port inside the water's namespace (`rehearse --netns`), where every port is free.
const MODEM_BASE_NETNS: u16 = 4000;

/// A process to start: its name (log and status file), subcommand and own flags.
struct Spec {
    name: String,
    subcommand: &'static str,
    own: Vec<String>,
    /// The bus it joins, with every node process's common flags (the mission, the clock); none for a
    /// vehicle's bus itself.
    bus: Option<String>,
    /// Its network namespace (`rehearse --netns`).
    netns: Option<String>,
    /// Its Zenoh configuration (a secure bus's user: `--zenoh-config`).
    zenoh_config: Option<PathBuf>,
}

impl Spec {
    /// A node process on the bus at `endpoint`.
    fn node(name: &str, subcommand: &'static str, own: Vec<String>, endpoint: &str) -> Self {
        Spec {
            name: name.to_owned(),
            subcommand,
            own,
            bus: Some(endpoint.to_owned()),
            netns: None,
            zenoh_config: None,
        }
    }
}

async fn launch(
    mission: &Mission,
    mission_file: &Path,
    out: &Path,
    args: &RunArgs,
    rehearsal: Option<&Rehearsal>,
) -> anyhow::Result<Launched> {
    let shutdown = Shutdown::on_signals();
    let netns = rehearsal.and_then(|r| r.netns.as_ref());
    // With --netns the vehicles reach the water's router over their links to the water, on the
    // water's end of each (the launcher is in the water's namespace: `rehearse`).
    let mut listen = args.listen.clone();
    if netns.is_some() {
        listen.push(format!("tcp/0.0.0.0:{}", crate::netns::ROUTER_PORT));
    }
    // A secure bus: its users' credentials are written before the router opens (it reads them then),
    // their client configurations once its endpoint is known.
    let secure = if args.secure {
        let users = match rehearsal {
            None => navstack::secure::run_users(mission, args.clock == Clock::Lockstep)?,
            Some(_) => {
                // With --netns each vehicle's bus is a process, a client of the water's router.
                let relays = match netns {
                    None => Vec::new(),
                    Some(_) => {
                        wire::table::NodeTable::new(mission.auvs.iter().map(|a| a.id.as_str()))?
                            .nodes()
                            .iter()
                            .map(|node| {
                                let (onto, off) = relayed_keys(&mission.name, node);
                                (node.clone(), onto, off)
                            })
                            .collect()
                    }
                };
                navstack::secure::water_users(mission, &relays)?
            }
        };
        let secure = SecureBus::new(&out.join("zenoh"), &mission.name, users);
        secure
            .write_credentials()
            .with_context(|| format!("writing `{}`", secure.credentials_file().display()))?;
        Some(secure)
    } else {
        None
    };
    // A lockstep run's peer mesh (see `common_args`), over Unix sockets where their paths fit.
    let mesh = peer_mesh(args, rehearsal);
    let sockets = if mesh {
        let names = members::of_simulation(mission.auvs.iter().map(|a| a.id.as_str()));
        // A `TMPDIR` that cannot be written costs the run its sockets, not the run.
        bus::session::UnixSockets::new(names.iter().map(String::as_str)).unwrap_or_else(|e| {
            eprintln!("navstack: {e}; the processes use loopback TCP instead");
            None
        })
    } else {
        None
    };
    if let Some(sockets) = &sockets {
        listen.push(sockets.endpoint("router"));
    }
    let (router, endpoint) = bus::session::open_loopback_router(
        &listen,
        mesh,
        secure.as_ref().map(SecureBus::router).as_ref(),
    )
    .await?;
    if let Some(secure) = &secure {
        let listening: Vec<String> = std::iter::once(endpoint.clone())
            .chain(listen.iter().cloned())
            .collect();
        secure
            .write_configs(&endpoint, &listening)
            .with_context(|| {
                format!(
                    "writing the Zenoh configurations to `{}`",
                    out.join("zenoh").display()
                )
            })?;
    }
    // Everything of the mission that reaches the router (in a rehearsal, what the vehicles' buses
    // relay to the water: a topside station's view), from before the first process starts.
    let recording = if args.no_record {
        None
    } else {
        Some(
            navstack::recording::Recording::start(
                &router,
                &[wire::keys::all(&mission.name)],
                &out.join("run.mcap"),
                Some(&navstack::recording::RunInfo {
                    name: mission.name.clone(),
                    mission_toml: std::fs::read_to_string(mission_file)
                        .with_context(|| format!("reading `{}`", mission_file.display()))?,
                    seed: mission.seed,
                    clock: clock_name(args.clock).to_owned(),
                    time_scale: args.time_scale,
                }),
            )
            .await?,
        )
    };
    let wall = args.clock == Clock::Wall;
    // On the wall clock every process shares an epoch a little ahead, so that all have started by then
    // (in a rehearsal, and the modems configured: a few seconds of dialogue at 19200 baud).
    let lead = Duration::from_secs(if rehearsal.is_some() { 3 } else { 1 });
    let epoch = wall.then(|| WallClock::next_whole_second() + lead);
    let mut specs = vec![Spec::node(
        members::WORLD_SIM,
        "world-sim",
        if wall {
            vec![]
        } else {
            vec!["--member".into(), members::EVALUATOR.into()]
        },
        &endpoint,
    )];
    // A rehearsal's vehicle buses and the relays between them and the water's.
    let mut vehicle_routers = Vec::new();
    let mut relays = Vec::new();
    let mut buses = BTreeMap::from([("water".to_owned(), endpoint.clone())]);
    match rehearsal {
        None => {
            specs.push(Spec::node(
                members::BEACON_PLANNER,
                "beacon-planner",
                vec![],
                &endpoint,
            ));
            specs.push(Spec::node(
                members::CHANNEL,
                "acoustic-channel-emulator",
                vec![],
                &endpoint,
            ));
            for auv in &mission.auvs {
                specs.push(Spec::node(
                    &members::localizer(&auv.id),
                    "survey-auv-localizer",
                    vec!["--auv".into(), auv.id.clone()],
                    &endpoint,
                ));
            }
        }
        Some(r) => {
            let table = wire::table::NodeTable::new(mission.auvs.iter().map(|a| a.id.as_str()))?;
            let nodes = table.nodes().len() as u16;
            let modems = match &r.modem_endpoint {
                Some(listen) => listen.clone(),
                None => {
                    // In its own namespace modem-sim has every port to itself, and listens on the
                    // water's end of every vehicle's link.
                    let (host, base) = match netns {
                        Some(_) => ("0.0.0.0", MODEM_BASE_NETNS),
                        None => ("127.0.0.1", free_modem_base(nodes)?),
                    };
                    specs.push(Spec::node(
                        "modem-sim",
                        "modem-sim",
                        vec![
                            "--modem".into(),
                            r.modem.name().into(),
                            "--listen".into(),
                            format!("tcp:{host}:{base}"),
                            "--links-file".into(),
                            out.join("status")
                                .join("modem-links.json")
                                .display()
                                .to_string(),
                        ],
                        &endpoint,
                    ));
                    navstack::modem_sim::Listen {
                        host: host.to_owned(),
                        base,
                    }
                }
            };
            for (n, node) in table.nodes().iter().enumerate() {
                let vehicle = netns.map(|layout| &layout.vehicles[n]);
                // A secure rehearsal: each vehicle's bus has its own users (its processes and the
                // observer), in `<out>/zenoh/<node>/`.
                let vehicle_secure = match &secure {
                    None => None,
                    Some(_) => {
                        let users = navstack::secure::vehicle_users(mission, node)?;
                        let bus =
                            SecureBus::new(&out.join("zenoh").join(node), &mission.name, users);
                        bus.write_credentials().with_context(|| {
                            format!("writing `{}`", bus.credentials_file().display())
                        })?;
                        Some(bus)
                    }
                };
                let bus_endpoint = match vehicle {
                    // The vehicle's router is a process of its namespace, on its own loopback.
                    Some(v) => {
                        let bus_endpoint = format!("tcp/127.0.0.1:{}", crate::netns::ROUTER_PORT);
                        let mut own = vec![
                            "--mission".into(),
                            mission_file.display().to_string(),
                            "--node".into(),
                            node.clone(),
                            "--listen".into(),
                            bus_endpoint.clone(),
                            "--water".into(),
                            format!("tcp/{}:{}", v.water_addr, crate::netns::ROUTER_PORT),
                        ];
                        if let (Some(water), Some(mine)) = (&secure, &vehicle_secure) {
                            mine.write_configs(&bus_endpoint, std::slice::from_ref(&bus_endpoint))
                                .with_context(|| {
                                    format!("writing `{node}`'s Zenoh configurations")
                                })?;
                            own.extend([
                                "--router-config".into(),
                                mine.router_file().display().to_string(),
                                "--water-config".into(),
                                water
                                    .client_file(&navstack::secure::vehicle_bus(node))
                                    .display()
                                    .to_string(),
                            ]);
                        }
                        specs.push(Spec {
                            name: format!("vehicle-bus-{node}"),
                            subcommand: "vehicle-bus",
                            own,
                            bus: None,
                            netns: Some(v.netns.clone()),
                            zenoh_config: None,
                        });
                        bus_endpoint
                    }
                    None => {
                        let (bus, bus_endpoint) = bus::session::open_loopback_router(
                            &[],
                            false,
                            vehicle_secure.as_ref().map(SecureBus::router).as_ref(),
                        )
                        .await?;
                        if let Some(mine) = &vehicle_secure {
                            mine.write_configs(&bus_endpoint, std::slice::from_ref(&bus_endpoint))
                                .with_context(|| {
                                    format!("writing `{node}`'s Zenoh configurations")
                                })?;
                        }
                        relays.extend(relay_vehicle(&router, &bus, &mission.name, node).await?);
                        vehicle_routers.push(bus);
                        bus_endpoint
                    }
                };
                // Node n's modem is modem address n + 1, reached (with --netns) on the water's end
                // of the vehicle's link.
                let modem_host = match vehicle {
                    Some(v) if r.modem_endpoint.is_none() => v.water_addr.to_string(),
                    _ => modems.host.clone(),
                };
                let device = u8::try_from(n + 1)
                    .ok()
                    .and_then(|address| {
                        navstack::modem_sim::Listen {
                            host: modem_host,
                            base: modems.base,
                        }
                        .endpoint(address)
                    })
                    .with_context(|| format!("no modem port for node `{node}`"))?;
                let in_vehicle = |mut spec: Spec| {
                    spec.netns = vehicle.map(|v| v.netns.clone());
                    spec.zenoh_config = vehicle_secure.as_ref().map(|b| b.client_file(&spec.name));
                    spec
                };
                if n == 0 {
                    specs.push(in_vehicle(Spec::node(
                        members::BEACON_PLANNER,
                        "beacon-planner",
                        vec![],
                        &bus_endpoint,
                    )));
                } else {
                    specs.push(in_vehicle(Spec::node(
                        &members::localizer(node),
                        "survey-auv-localizer",
                        vec!["--auv".into(), node.clone()],
                        &bus_endpoint,
                    )));
                }
                specs.push(in_vehicle(Spec::node(
                    &members::gateway(node),
                    "acoustic-modem-gateway",
                    vec![
                        "--node".into(),
                        node.clone(),
                        "--modem".into(),
                        r.modem.name().into(),
                        "--device".into(),
                        format!("tcp:{}", device),
                    ],
                    &bus_endpoint,
                )));
                buses.insert(node.clone(), bus_endpoint);
            }
            // Where each bus is and the mission's epoch, for tools that watch a vehicle or bring their
            // own modems (and the tests that check that no message crosses between vehicles). With
            // --netns each endpoint is inside the bus's namespace (`ip netns exec NETNS ...`).
            let path = out.join("buses.json");
            let mut layout = serde_json::json!({
                "buses": buses,
                "epoch": epoch.map(bus::process::format_epoch),
                "modem_base": modems.base,
                "modem_host": modems.host,
            });
            if let Some(netns) = netns {
                let mut names = BTreeMap::from([("water".to_owned(), netns.water.clone())]);
                for (node, v) in table.nodes().iter().zip(&netns.vehicles) {
                    names.insert(node.clone(), v.netns.clone());
                }
                layout["netns"] = serde_json::json!(names);
            }
            std::fs::write(&path, serde_json::to_string_pretty(&layout)? + "\n")
                .with_context(|| format!("writing `{}`", path.display()))?;
        }
    }
    if args.reverse_start {
        specs.reverse();
    }
    // Each process is this same executable running one of its process subcommands, so that the stack
    // needs nothing but `navstack` (the standalone binaries are the same code, for the field).
    let exe = std::env::current_exe().context("locating the navstack executable")?;
    let mut processes = Vec::new();
    for spec in specs {
        let log = out.join("logs").join(format!("{}.log", spec.name));
        let status_file = out.join("status").join(format!("{}.json", spec.name));
        let mut process_args = spec.own;
        if let Some(bus_endpoint) = &spec.bus {
            process_args.extend(common_args(
                mission,
                mission_file,
                (&spec.name, bus_endpoint),
                sockets.as_ref().filter(|_| *bus_endpoint == endpoint),
                args,
                epoch,
            ));
            // A secure bus's user: a vehicle's process has its own bus's configuration, the others the
            // water's (or the run's).
            let config = spec
                .zenoh_config
                .clone()
                .or_else(|| secure.as_ref().map(|b| b.client_file(&spec.name)));
            if let Some(config) = config {
                process_args.extend(["--zenoh-config".to_owned(), config.display().to_string()]);
            }
        }
        process_args.extend([
            "--status-file".to_owned(),
            status_file.display().to_string(),
        ]);
        let child = Process::spawn(
            &exe,
            spec.subcommand,
            &process_args,
            &log,
            spec.netns.as_deref(),
        )?;
        processes.push(Process {
            name: spec.name,
            subcommand: spec.subcommand,
            args: process_args,
            child,
            log,
            status_file,
            restarts: 0,
            carried: BTreeMap::new(),
            carried_frames: BTreeMap::new(),
            outlives: spec.bus.is_none(),
            netns: spec.netns,
        });
    }

    let total_s = mission.model.steps as f64 * mission.model.tau_s;
    let progress = if args.json {
        ProgressBar::hidden()
    } else {
        ProgressBar::with_draw_target(Some(total_s as u64), ProgressDrawTarget::stderr())
    };
    progress.set_style(
        ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} s of mission time {msg}")
            .expect("a valid template")
            .progress_chars("=> "),
    );
    progress.set_prefix(mission.name.clone());
    let bar = progress.clone();
    let mut evaluator = Evaluator::new(mission, move |t_s| {
        bar.set_position(t_s.min(total_s) as u64)
    })?;
    let last_estimates = evaluator.last_estimates();
    let driver = DriverConfig {
        mission: mission.name.clone(),
        end_ns: bus::process::mission_end_ns(mission),
        clock: match epoch {
            Some(epoch) => ClockMode::Wall(WallClock {
                epoch,
                time_scale: args.time_scale,
            }),
            None => ClockMode::Lockstep(Timing {
                step_timeout: STEP_TIMEOUT,
                grace: Duration::from_secs_f64(args.partition_grace_s),
            }),
        },
        status_file: None,
    };
    let rejections = Rejections::new();
    // On the wall clock, the instant the mission ends (less a little, for the processes' own exits).
    let ends_at = epoch.map(|epoch| {
        let end = epoch + Duration::from_secs_f64(wire::s_from_ns(driver.end_ns) / args.time_scale)
            - Duration::from_millis(500);
        let ahead = end.duration_since(SystemTime::now()).unwrap_or_default();
        std::time::Instant::now() + ahead
    });
    // Run until the evaluator has seen the end, a process fails (lockstep) or fails too often (wall), or
    // a signal. On a signal the children are asked to stop first (world-sim then stops the clock for
    // everyone), and the evaluator after them, so that no process takes the evaluator's stopping for a
    // failure of the run.
    let (stop_evaluator, evaluator_shutdown) = Shutdown::manual();
    let mut signal = shutdown.clone();
    let mut signalled = false;
    let outcome: anyhow::Result<bus::driver::Finished> = {
        let evaluation = drive(
            &mut evaluator,
            &router,
            &driver,
            rejections.clone(),
            evaluator_shutdown,
        );
        tokio::pin!(evaluation);
        let give_up = tokio::time::sleep(Duration::from_secs(3600 * 24 * 365));
        tokio::pin!(give_up);
        loop {
            tokio::select! {
                result = &mut evaluation => break result.map_err(anyhow::Error::from),
                () = signal.requested(), if !signalled => {
                    signalled = true;
                    // Lockstep: world-sim alone, whose master then stops every member with an
                    // "interrupted" Stop; signalled at once, a member's stopping could reach the master
                    // before world-sim's own signal and read as a member failing. The rest are signalled
                    // in `finish` if they have not stopped by then.
                    for p in &processes {
                        if wall || p.name == members::WORLD_SIM {
                            if let Some(pid) = p.child.id() {
                                terminate(pid);
                            }
                        }
                    }
                    // Lockstep: world-sim's Stop ends the evaluator; the wall clock has none to wait for.
                    let wait = if wall { Duration::ZERO } else { Duration::from_secs(10) };
                    give_up.as_mut().reset(tokio::time::Instant::now() + wait);
                }
                () = &mut give_up, if signalled => {
                    let _ = stop_evaluator.send(true);
                }
                (i, status) = first_failure(&mut processes, ends_at), if !signalled => {
                    let total: u32 = 1 + processes.iter().map(|p| p.restarts).sum::<u32>();
                    let p = &mut processes[i];
                    if p.name == members::WORLD_SIM && wall {
                        // The simulated truth lives in it: a new world-sim would start the mission over.
                        break Err(anyhow::anyhow!(
                            "process `{}` exited with {status}: {} (world-sim holds the simulated truth and is not restarted)",
                            p.name,
                            last_line(&p.log)
                        ));
                    }
                    if !wall || total > MAX_RESTARTS {
                        break Err(anyhow::anyhow!(
                            "process `{}` exited with {status}: {}{}",
                            p.name,
                            last_line(&p.log),
                            if wall { format!(" (after {MAX_RESTARTS} restarts)") } else { String::new() }
                        ));
                    }
                    restart(p, &exe, &last_estimates, mission, out).await?;
                }
            }
        }
    };
    progress.finish_and_clear();
    let mut reports = finish(
        &mut processes,
        !signalled && outcome.as_ref().is_ok_and(|f| !f.interrupted),
        wall,
    )
    .await;
    if args.reverse_start {
        // The report lists the processes in the same order whatever order they started in.
        reports.reverse();
    }
    let finished = outcome.map_err(|e| {
        let logs = out.join("logs");
        e.context(format!(
            "the run stopped (process logs in `{}`)",
            logs.display()
        ))
    })?;
    let completed = !finished.interrupted && !signalled;
    if completed && !wall {
        match &finished.stop {
            Some(stop) if stop.completed => {}
            Some(stop) => bail!(
                "the run stopped: {} (process logs in `{}`)",
                stop.reason,
                out.join("logs").display()
            ),
            None => bail!("the run ended without a stop message"),
        }
    }
    if completed {
        if let Some(failed) = reports.iter().find(|p| p.exit_code != Some(0)) {
            bail!(
                "process `{}` exited with {:?} after the run",
                failed.name,
                failed.exit_code
            );
        }
    }
    drop(relays);
    drop(vehicle_routers);
    if let Some(recording) = recording {
        // The processes' last statuses, sent as they exited, may still be on their way.
        recording
            .settle(Duration::from_millis(30), Duration::from_millis(500))
            .await;
        let summary = recording.finish()?;
        tracing::info!(
            samples = summary.samples,
            bytes = summary.bytes,
            "recorded {}",
            summary.path.display()
        );
    }
    // Closing the router first sends on what it still holds for each subscriber, and Zenoh waits up
    // to a keep-alive period (2.5 s) per batch for a subscriber that does not read, blocking the
    // closing thread: a slow observer would hold the run's end (measured: 1.7 to 2.5 s with one taking
    // 5 ms a sample). So it closes on a thread of its own, which nothing waits for: the launcher goes
    // on with the report, and what an observer has not taken by the time it exits is lost to it.
    if let Err(e) = std::thread::Builder::new()
        .name("router-close".into())
        .spawn(move || drop(router))
    {
        tracing::warn!("closing the router on a thread of its own: {e}");
    }
    Ok(Launched {
        obs: evaluator.observations(finished.stop),
        processes: reports,
        evaluator_rejected: rejections.rejected_total(),
        completed,
    })
}

/// Restarts a process that died, on the wall clock: a localizer resumes from its last published
/// estimate; the others start afresh and catch up with the mission's time.
async fn restart(
    p: &mut Process,
    exe: &Path,
    last_estimates: &navstack::evaluator::LastEstimates,
    mission: &Mission,
    out: &Path,
) -> anyhow::Result<()> {
    let (by_key, frames) = read_status(&p.status_file);
    for (key, n) in by_key {
        *p.carried.entry(key).or_insert(0) += n;
    }
    for (kind, n) in frames {
        *p.carried_frames.entry(kind).or_insert(0) += n;
    }
    let _ = std::fs::remove_file(&p.status_file);
    let mut args = p.args.clone();
    if p.subcommand == "survey-auv-localizer" {
        let j = mission
            .auvs
            .iter()
            .position(|a| members::localizer(&a.id) == p.name);
        let estimate = j.and_then(|j| last_estimates.lock().ok().and_then(|l| l[j]));
        if let Some(estimate) = estimate {
            let file = out.join("state").join(format!("{}.estimate", p.name));
            std::fs::write(&file, wire::encode(&estimate))
                .with_context(|| format!("writing `{}`", file.display()))?;
            args.extend(["--resume-from".to_owned(), file.display().to_string()]);
        }
    }
    p.restarts += 1;
    eprintln!(
        "navstack: restarting `{}` (restart {} of at most {MAX_RESTARTS} in this mission)",
        p.name, p.restarts
    );
    p.child = Process::spawn(exe, p.subcommand, &args, &p.log, p.netns.as_deref())?;
    Ok(())
}

/// A status file, if it is there and reads.
fn status_json(path: &Path) -> Option<serde_json::Value> {
    std::fs::read_to_string(path)
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
}

/// The mission's frame key file (`[security] frame_key_file`), relative to the mission file, copied to
/// the same place relative to the run's copy of it (mode 0600), so that the processes find it there.
fn copy_frame_key(
    mission_path: Option<&Path>,
    mission: &Mission,
    out: &Path,
) -> anyhow::Result<()> {
    let Some(file) = &mission.security.frame_key_file else {
        return Ok(());
    };
    let relative = Path::new(file);
    if relative.is_absolute() {
        return Ok(());
    }
    if !relative.components().all(|c| {
        matches!(
            c,
            std::path::Component::Normal(_) | std::path::Component::CurDir
        )
    }) {
        return Err(missions::BadInput(format!(
            "[security] frame_key_file `{file}`: give a path inside the mission file's directory, or an absolute one (the run copies the mission file to its own directory)"
        ))
        .into());
    }
    let from = mission_path
        .and_then(Path::parent)
        .unwrap_or(Path::new("."))
        .join(relative);
    let to = out.join(relative);
    if let Some(dir) = to.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("creating `{}`", dir.display()))?;
    }
    std::fs::copy(&from, &to).with_context(|| {
        format!(
            "copying the frame key `{}` to `{}`",
            from.display(),
            to.display()
        )
    })?;
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&to, std::fs::Permissions::from_mode(0o600))
        .with_context(|| format!("making `{}` private", to.display()))?;
    Ok(())
}

/// A status file's refusal counts: per key, and the acoustic frames refused for their tag or
/// freshness per kind (none if it is missing or unreadable).
fn read_status(path: &Path) -> (BTreeMap<String, u64>, BTreeMap<String, u64>) {
    let Some(json) = status_json(path) else {
        return (BTreeMap::new(), BTreeMap::new());
    };
    let counts = |field: &str| -> BTreeMap<String, u64> {
        json[field]
            .as_object()
            .map(|o| {
                o.iter()
                    .map(|(k, v)| (k.clone(), v.as_u64().unwrap_or(0)))
                    .collect()
            })
            .unwrap_or_default()
    };
    (counts("rejected_by_key"), counts("frames_rejected"))
}

/// Waits until some process exits unsuccessfully (never resolves while all run or exit cleanly);
/// returns its index and exit status.
///
/// With `ends_at` (the wall clock: when the mission ends), an exit before then counts too, even a
/// clean one (a process stopped by a signal someone else sent): the mission still needs it.
async fn first_failure(
    processes: &mut [Process],
    ends_at: Option<std::time::Instant>,
) -> (usize, String) {
    loop {
        let early = ends_at.is_some_and(|end| std::time::Instant::now() < end);
        for (i, p) in processes.iter_mut().enumerate() {
            if let Ok(Some(status)) = p.child.try_wait() {
                if !status.success() || early {
                    return (i, status.to_string());
                }
            }
        }
        // Polling a handful of children; a child's exit is not on the simulation's critical path.
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// Asks `pid` to stop (SIGTERM: every process stops cleanly on it).
fn terminate(pid: u32) {
    if let Ok(pid) = i32::try_from(pid) {
        // SAFETY: kill(2) with a pid we started and a valid signal number has no memory effects.
        unsafe {
            libc::kill(pid, libc::SIGTERM);
        }
    }
}

/// Waits for every process to exit (after a normal end they do so by themselves; otherwise they are
/// asked to stop with SIGTERM, and killed if they have not within 10 s).
///
/// The vehicles' buses go last, once everything else has exited: until then they carry the other
/// processes' last words (their final estimates and statuses).
async fn finish(processes: &mut [Process], ended: bool, wall: bool) -> Vec<ProcessReport> {
    if !ended {
        for p in processes.iter().filter(|p| !p.outlives) {
            if let Some(pid) = p.child.id() {
                terminate(pid);
            }
        }
    }
    let mut statuses = BTreeMap::new();
    for outlives in [false, true] {
        for (i, p) in processes.iter_mut().enumerate() {
            if p.outlives != outlives {
                continue;
            }
            if outlives {
                if let Some(pid) = p.child.id() {
                    terminate(pid);
                }
            }
            let pid = p.child.id();
            let status = match tokio::time::timeout(Duration::from_secs(10), p.child.wait()).await {
                Ok(Ok(status)) => Some(status),
                _ => {
                    let _ = p.child.start_kill();
                    p.child.wait().await.ok()
                }
            };
            statuses.insert(i, (pid, status));
        }
    }
    let mut reports = Vec::new();
    for (i, p) in processes.iter_mut().enumerate() {
        let (pid, status) = statuses.remove(&i).unwrap_or_default();
        let (mut by_key, mut frames_rejected) = read_status(&p.status_file);
        for (key, n) in &p.carried {
            *by_key.entry(key.clone()).or_insert(0) += n;
        }
        for (kind, n) in &p.carried_frames {
            *frames_rejected.entry(kind.clone()).or_insert(0) += n;
        }
        reports.push(ProcessReport {
            name: p.name.clone(),
            pid,
            exit_code: status.and_then(|s| s.code()),
            restarts: p.restarts,
            rejected_inputs: by_key.values().sum(),
            rejected_by_key: by_key,
            frames_rejected,
            input_lateness_ms: wall
                .then(|| status_json(&p.status_file).map(|j| j["input_lateness_ms"].clone()))
                .flatten(),
        });
    }
    reports
}

fn last_line(log: &Path) -> String {
    std::fs::read_to_string(log)
        .ok()
        .and_then(|text| {
            text.lines()
                .rev()
                .find(|l| !l.trim().is_empty())
                .map(str::to_owned)
        })
        .unwrap_or_else(|| format!("no output (see `{}`)", log.display()))
}

/// Writes `report.json`, the tracks and the plot of a run on `clock` (at `time_scale`) into `out`.
pub(crate) fn write_outputs(
    mission: &Mission,
    launched: Launched,
    clock: Clock,
    time_scale: f64,
    wall_time_s: f64,
    out: &Path,
) -> anyhow::Result<Report> {
    let obs = &launched.obs;
    let tau_s = mission.model.tau_s;
    let mut auvs = Vec::new();
    for (j, auv) in mission.auvs.iter().enumerate() {
        let samples = &obs.auvs[j];
        let stats = |values: Vec<f64>| {
            let st = ErrorStats::from_errors(values);
            Stats {
                rms: st.rms_m,
                max: st.max_m,
            }
        };
        auvs.push(AuvReport {
            id: auv.id.clone(),
            true_error_m: stats(samples.iter().map(AuvSample::true_error_m).collect()),
            ekf_sigma_m: stats(samples.iter().map(|s| s.ekf_sigma_m).collect()),
            model_error_m: stats(samples.iter().map(|s| s.model_error_m).collect()),
            steps_without_estimate: samples.iter().filter(|s| !s.fresh).count(),
        });
        let path = out.join(format!("track-{}.csv", auv.id));
        let mut csv = BufWriter::new(
            File::create(&path).with_context(|| format!("creating `{}`", path.display()))?,
        );
        writeln!(
            csv,
            "step,t_s,true_x_m,true_y_m,est_x_m,est_y_m,true_error_m,ekf_sigma_m,model_error_m"
        )?;
        for (i, s) in samples.iter().enumerate() {
            let k = i + 1;
            writeln!(
                csv,
                "{k},{},{},{},{},{},{},{},{}",
                k as f64 * tau_s,
                s.truth_m[0],
                s.truth_m[1],
                s.estimate_m[0],
                s.estimate_m[1],
                s.true_error_m(),
                s.ekf_sigma_m,
                s.model_error_m
            )?;
        }
        csv.flush()?;
    }
    let path = out.join("track-beacon.csv");
    let mut csv = BufWriter::new(
        File::create(&path).with_context(|| format!("creating `{}`", path.display()))?,
    );
    writeln!(csv, "step,t_s,x_m,y_m")?;
    for (k, p) in obs.beacon_m.iter().enumerate() {
        writeln!(csv, "{k},{},{},{}", k as f64 * tau_s, p[0], p[1])?;
    }
    csv.flush()?;

    plot::write_figure(&figure(mission, obs), &out.join("run"))?;
    let sim_time_s = if launched.completed {
        mission.model.steps as f64 * tau_s
    } else {
        obs.sim_time_s
    };
    let report = Report {
        mission: mission.name.clone(),
        seed: mission.seed,
        mode: mission.planner.mode,
        clock: clock_name(clock),
        time_scale,
        completed: launched.completed,
        sim_time_s,
        wall_time_s,
        real_time_factor: sim_time_s / wall_time_s,
        auvs,
        links: obs.links.clone(),
        processes: launched.processes,
        evaluator_rejected_inputs: launched.evaluator_rejected,
        steps: obs.stop.as_ref().map_or(0, |s| s.steps),
        digest: format!("{:016x}", obs.stop.as_ref().map_or(0, |s| s.digest)),
    };
    let path = out.join("report.json");
    std::fs::write(&path, serde_json::to_string_pretty(&report)? + "\n")
        .with_context(|| format!("writing `{}`", path.display()))?;
    Ok(report)
}

/// The clock's name in reports and recordings.
pub(crate) fn clock_name(clock: Clock) -> &'static str {
    match clock {
        Clock::Lockstep => "lockstep",
        Clock::Wall => "wall",
    }
}

fn figure(mission: &Mission, obs: &Observations) -> Figure {
    let tau_s = mission.model.tau_s;
    let mut paths = Vec::new();
    let mut errors = Vec::new();
    for (j, auv) in mission.auvs.iter().enumerate() {
        let s = &obs.auvs[j];
        paths.push(Series {
            label: format!("True path ({})", auv.id),
            points: s.iter().map(|x| (x.truth_m[0], x.truth_m[1])).collect(),
        });
        paths.push(Series {
            label: format!("Estimated path ({})", auv.id),
            points: s
                .iter()
                .map(|x| (x.estimate_m[0], x.estimate_m[1]))
                .collect(),
        });
        let t = |i: usize| (i + 1) as f64 * tau_s;
        errors.push(Series {
            label: format!("True error ({})", auv.id),
            points: s
                .iter()
                .enumerate()
                .map(|(i, x)| (t(i), x.true_error_m()))
                .collect(),
        });
        errors.push(Series {
            label: format!("EKF 1-sigma ({})", auv.id),
            points: s
                .iter()
                .enumerate()
                .map(|(i, x)| (t(i), x.ekf_sigma_m))
                .collect(),
        });
        errors.push(Series {
            label: format!("Model error ({})", auv.id),
            points: s
                .iter()
                .enumerate()
                .map(|(i, x)| (t(i), x.model_error_m))
                .collect(),
        });
    }
    paths.push(Series {
        label: "Beacon path".into(),
        points: obs.beacon_m.iter().map(|p| (p[0], p[1])).collect(),
    });
    Figure {
        title: format!("navstack run: {}", mission.name),
        paths,
        markers: vec![],
        regions: plot::geofence_regions(mission),
        errors,
    }
}

/// Prints the summary table of a report. The report is on disk already: a reader that stopped early
/// (`| head`) loses only its copy, and no error is made of it.
pub(crate) fn print_summary(report: &Report, out: &Path) {
    use std::fmt::Write as _;
    let mut text = String::new();
    let _ = writeln!(
        text,
        "mission {} ({:?}, seed {}): {:.0} s simulated in {:.2} s of wall time (real-time factor {:.0}), {} clock steps",
        report.mission, report.mode, report.seed, report.sim_time_s, report.wall_time_s, report.real_time_factor, report.steps
    );
    let _ = writeln!(
        text,
        "{:<10} {:>18} {:>18} {:>18}",
        "AUV", "true error (m)", "EKF 1-sigma (m)", "model error (m)"
    );
    let _ = writeln!(
        text,
        "{:<10} {:>18} {:>18} {:>18}",
        "", "RMS / max", "RMS / max", "RMS / max"
    );
    for a in &report.auvs {
        let _ = writeln!(
            text,
            "{:<10} {:>18} {:>18} {:>18}",
            a.id,
            format!("{:.2} / {:.2}", a.true_error_m.rms, a.true_error_m.max),
            format!("{:.2} / {:.2}", a.ekf_sigma_m.rms, a.ekf_sigma_m.max),
            format!("{:.2} / {:.2}", a.model_error_m.rms, a.model_error_m.max)
        );
    }
    for l in &report.links {
        let _ = writeln!(
            text,
            "link {} -> {}: {} sent, {} delivered, {} dropped",
            l.from, l.to, l.sent, l.delivered, l.dropped
        );
    }
    let _ = writeln!(text, "results in {}", out.display());
    let mut stdout = std::io::stdout().lock();
    let _ = stdout
        .write_all(text.as_bytes())
        .and_then(|()| stdout.flush());
}

/// UTC `YYYYmmdd-HHMMSS` for run directory names (the wall clock is used for naming only).
pub(crate) fn timestamp() -> String {
    // RFC 3339 `YYYY-mm-ddTHH:MM:SS.nnnnnnnnnZ`, reduced to its digits.
    let rfc = bus::process::format_epoch(std::time::SystemTime::now());
    let digits: String = rfc.chars().take(19).filter(char::is_ascii_digit).collect();
    format!("{}-{}", &digits[..8], &digits[8..])
}
