//! The command line (DESIGN.md 5.1). Parsing only: every command's work lives in its own module.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};
use navcore::planner::Strategy;

/// Single-beacon range-only navigation for teams of survey AUVs.
#[derive(Debug, Parser)]
#[command(name = "navstack", version, about)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the whole stack as separate processes on an embedded Zenoh router, and report.
    Run(RunArgs),
    /// Rehearse the field layout on this machine: a bus per vehicle, real modem gateways talking to
    /// simulated modems (modem-sim) or real ones, every process on the wall clock; the same report.
    Rehearse(RehearseArgs),
    /// Run a Zenoh router for processes started by hand, on this or other hosts, until Ctrl-C.
    Router(RouterArgs),
    /// A rehearsal's vehicle bus in its network namespace (`rehearse --netns` starts one per vehicle):
    /// the vehicle's router, and the simulation-only relays between it and the water's bus.
    #[command(name = "vehicle-bus", hide = true)]
    VehicleBus(VehicleBusArgs),
    /// Score a run whose processes were started by hand (on any hosts): report, tracks and plots.
    Evaluate(EvaluateArgs),
    /// Print a mission's messages as they pass, decoded (acoustic frames too): one JSON object a line.
    Echo(EchoArgs),
    /// Record a mission's bus from outside into an MCAP file (what `navstack run` writes as run.mcap),
    /// until the mission stops or Ctrl-C.
    Record(RecordArgs),
    /// Republish a recording on its keys, byte for byte, at its pace × --speed or as fast as possible.
    Replay(ReplayArgs),
    /// The report, tracks and plots of a run from its recording alone (run.mcap, or `navstack record`'s).
    Report(ReportArgs),
    /// A live page of a mission in the browser: vehicles, estimates with their error ellipses, the
    /// beacon's path, pings as they happen, each AUV's error over time.
    View(ViewArgs),
    /// The world-sim process (the same as the `world-sim` binary).
    #[command(name = "world-sim")]
    WorldSim(navstack::processes::WorldSimArgs),
    /// The beacon-planner process (the same as the `beacon-planner` binary).
    #[command(name = "beacon-planner")]
    BeaconPlanner(navstack::processes::BeaconPlannerArgs),
    /// The acoustic-channel-emulator process (the same as the `acoustic-channel-emulator` binary).
    #[command(name = "acoustic-channel-emulator")]
    AcousticChannelEmulator(navstack::processes::ChannelArgs),
    /// The survey-auv-localizer process (the same as the `survey-auv-localizer` binary).
    #[command(name = "survey-auv-localizer")]
    SurveyAuvLocalizer(navstack::processes::LocalizerArgs),
    /// The acoustic-modem-gateway process (the same as the `acoustic-modem-gateway` binary).
    #[command(name = "acoustic-modem-gateway")]
    AcousticModemGateway(navstack::processes::GatewayArgs),
    /// The modem-sim process (the same as the `modem-sim` binary).
    #[command(name = "modem-sim")]
    ModemSim(navstack::modem_sim::ModemSimArgs),
    /// Plan the beacon's path offline with the error model alone, and report the errors it predicts.
    Plan(PlanArgs),
    /// Run a mission for many seeds and mission values, in-process and in parallel, and tabulate the
    /// true error (mean, standard deviation, worst case).
    Sweep(SweepArgs),
    /// Reproduce published experiments.
    #[command(subcommand)]
    Experiment(ExperimentCommand),
    /// Write a new frame key (256 random bits, 64 hexadecimal digits, mode 0600) for a mission's
    /// `[security] frame_key_file`.
    Keygen(KeygenArgs),
    /// Write the field's Zenoh configurations for a mission (DESIGN 5.8): per vehicle, its router's
    /// and one per user of its bus, with mutual TLS and the access list (`config/zenoh/` holds the
    /// default mission's).
    FieldConfig(FieldConfigArgs),
    /// Issue the field's TLS certificates for a mission: a new CA, one per vehicle's router, one per
    /// user (private keys mode 0600; never over an existing file).
    FieldCerts(FieldCertsArgs),
}

/// `navstack field-config`'s command line.
#[derive(Debug, clap::Args)]
pub struct FieldConfigArgs {
    /// Mission file (TOML). Without one, the built-in default mission.
    pub mission: Option<std::path::PathBuf>,
    /// The directory to write `<node>/*.json5` to.
    #[arg(long, value_name = "DIR")]
    pub out: std::path::PathBuf,
}

/// `navstack field-certs`'s command line.
#[derive(Debug, clap::Args)]
pub struct FieldCertsArgs {
    /// Mission file (TOML). Without one, the built-in default mission.
    pub mission: Option<std::path::PathBuf>,
    /// The directory to write `certs/` to (the processes' working directory in the field).
    #[arg(long, value_name = "DIR")]
    pub out: std::path::PathBuf,
    /// How long the certificates are valid, from yesterday (days).
    #[arg(long, value_name = "DAYS", default_value_t = 400)]
    pub days: u32,
}

/// `navstack keygen`'s command line.
#[derive(Debug, clap::Args)]
pub struct KeygenArgs {
    /// Where to write the key; it must not exist yet.
    #[arg(long, value_name = "FILE")]
    pub out: std::path::PathBuf,
}

#[derive(Debug, Subcommand)]
pub enum ExperimentCommand {
    /// Tables II–IV and Figs. 1–3 of Chitre (OCEANS 2010), the paper's numbers beside ours.
    Paper(PaperArgs),
    /// The paper's rows beside the planning options beyond it (DESIGN 5.10: the covariance model, a
    /// cost-to-go, the max objective) on both paper scenarios, every plan scored by sqrt(trace P).
    Beyond(BeyondArgs),
}

/// `navstack experiment beyond`'s command line.
#[derive(Debug, Args)]
pub struct BeyondArgs {
    /// Print the result as JSON instead of a markdown table.
    #[arg(long)]
    pub json: bool,
    /// Also run each configuration in-process online (the scenario's own channel, seed 1) and report
    /// the true error.
    #[arg(long)]
    pub runs: bool,
}

/// Overrides of a mission's planner settings, for one run.
#[derive(Debug, Args)]
pub struct PlannerOverrides {
    /// Search strategy: "greedy" or "laL" (L-level look-ahead, e.g. "la4").
    #[arg(long, value_parser = parse_strategy)]
    pub strategy: Option<Strategy>,
    /// A: number of turn angles in the decision set.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=64))]
    pub actions: Option<u32>,
    /// s_B: the beacon's speed (m/s).
    #[arg(long, value_parser = parse_positive, allow_negative_numbers = true)]
    pub beacon_speed: Option<f64>,
}

#[derive(Debug, Args)]
pub struct PlanArgs {
    /// Mission file (TOML). Without one, the built-in default mission (config/default.toml).
    pub mission: Option<PathBuf>,
    #[command(flatten)]
    pub overrides: PlannerOverrides,
    /// Print the result as JSON (DESIGN.md 5.2) instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Write the beacon's path and every AUV's ellipse per step as CSV.
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
    /// Search every path instead of the exact branch and bound (same decisions, much slower).
    #[arg(long)]
    pub exhaustive: bool,
    /// The planner's error model (`[planner] model`): "ellipse" (the paper's) or "covariance" (each
    /// AUV's 2×2 filter covariance; the errors reported are then sqrt(trace P)).
    #[arg(long, value_parser = parse_model)]
    pub model: Option<navcore::options::ErrorModel>,
    /// The objective (`[planner] objective`): "sum" (weighted sum over the AUVs) or "max" (the worst
    /// AUV at each step).
    #[arg(long, value_parser = parse_objective)]
    pub objective: Option<navcore::options::Objective>,
    /// K, the steps of the terminal cost-to-go at every leaf (`[planner] cost_to_go_steps`; 0: the
    /// paper).
    #[arg(long, value_parser = clap::value_parser!(u32).range(0..=navcore::options::MAX_COST_TO_GO_STEPS as i64))]
    pub cost_to_go_steps: Option<u32>,
    /// How the cost-to-go's rollout steers the beacon (`[planner] cost_to_go_policy`): "straight"
    /// (straight on) or "greedy" (the cheapest turn at each step: A times the work).
    #[arg(long, value_parser = parse_policy)]
    pub cost_to_go_policy: Option<navcore::options::RolloutPolicy>,
}

fn parse_policy(s: &str) -> Result<navcore::options::RolloutPolicy, String> {
    s.parse()
}

fn parse_model(s: &str) -> Result<navcore::options::ErrorModel, String> {
    s.parse()
}

fn parse_objective(s: &str) -> Result<navcore::options::Objective, String> {
    s.parse()
}

#[derive(Debug, Args)]
pub struct RouterArgs {
    /// Endpoint to listen on (repeatable; default tcp/0.0.0.0:7447, or the --zenoh-config file's).
    #[arg(long = "listen", short = 'l', value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Another router to connect to, e.g. on the ship's network (repeatable).
    #[arg(long = "connect", short = 'e', value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// A Zenoh JSON5 configuration file; the flags above override it.
    #[arg(long, value_name = "FILE", env = "ZENOH_CONFIG")]
    pub zenoh_config: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub struct VehicleBusArgs {
    /// Mission file (TOML): its name and nodes.
    #[arg(long, value_name = "FILE")]
    pub mission: PathBuf,
    /// The vehicle's node (`beacon` or an AUV's id).
    #[arg(long)]
    pub node: String,
    /// Where the vehicle's router listens, e.g. tcp/127.0.0.1:7447.
    #[arg(long, value_name = "ENDPOINT")]
    pub listen: String,
    /// The water's router, e.g. tcp/10.77.1.1:7447.
    #[arg(long, value_name = "ENDPOINT")]
    pub water: String,
    /// A secure rehearsal: the vehicle's router's Zenoh configuration (its users and access list).
    #[arg(long, value_name = "FILE", requires = "water_config")]
    pub router_config: Option<PathBuf>,
    /// A secure rehearsal: this bus's client configuration on the water's router.
    #[arg(long, value_name = "FILE", requires = "router_config")]
    pub water_config: Option<PathBuf>,
    /// Write every key seen on the vehicle's bus, with its count, to FILE as JSON, every second and
    /// when it stops.
    #[arg(long, value_name = "FILE")]
    pub status_file: Option<PathBuf>,
}

#[derive(Clone, Debug, Args)]
pub struct RunArgs {
    /// Mission file (TOML). Without one, the built-in default mission (config/default.toml).
    pub mission: Option<PathBuf>,
    /// Directory for the results (default: `runs/<mission>-<UTC time>/`).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Overrides the mission's seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Print report.json to stdout instead of the summary table (and no progress bar).
    #[arg(long)]
    pub json: bool,
    /// Start the processes in reverse order (for determinism tests: results must not depend on it).
    #[arg(long, hide = true)]
    pub reverse_start: bool,
    /// The clock: lockstep (simulation, reproducible, as fast as the processes go) or wall (every
    /// process on UTC from a shared epoch, as in the field; crashed processes are restarted).
    #[arg(long, value_enum, default_value_t = bus::process::Clock::Lockstep)]
    pub clock: bus::process::Clock,
    /// Wall clock: mission seconds per UTC second (e.g. 100 runs the 2-hour mission in 72 s).
    #[arg(long, value_name = "K", default_value_t = 1.0)]
    pub time_scale: f64,
    /// Make the run's router also listen on ENDPOINT, for outside tools (repeatable), e.g.
    /// tcp/0.0.0.0:7447.
    #[arg(long = "listen", value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Lockstep: how long a process may be away from the bus before the run gives up on it (s).
    #[arg(long, value_name = "SECONDS", default_value_t = 60.0)]
    pub partition_grace_s: f64,
    /// Every process's node in this one process on the in-memory lockstep clock: the same report
    /// (digest included) as the multi-process run, without processes or a bus.
    #[arg(long, conflicts_with_all = ["listen", "reverse_start"])]
    pub in_process: bool,
    /// Do not record the run's bus into `run.mcap`.
    #[arg(long)]
    pub no_record: bool,
    /// A secure bus (DESIGN 5.8): every session logs in with its own user and password, and the
    /// router lets each process publish only its own keys and subscribe only to what it reads. The
    /// credentials (`credentials.txt`, with the subscribe-only `observer`) and every Zenoh
    /// configuration are written to `<out>/zenoh/`. The processes are clients of the router, with no
    /// peer mesh (which would bypass the access list).
    #[arg(long, conflicts_with = "in_process")]
    pub secure: bool,
}

#[derive(Debug, Args)]
pub struct RehearseArgs {
    /// Mission file (TOML). Without one, the built-in default mission (config/default.toml).
    pub mission: Option<PathBuf>,
    /// The modems' protocol (default: the mission's `[modem] kind`).
    #[arg(long, value_name = "KIND")]
    pub modem: Option<acoustic_modem_gateway::driver::ModemKind>,
    /// Mission seconds per UTC second (1: real time, as in the field).
    #[arg(long, value_name = "K", default_value_t = 1.0)]
    pub time_scale: f64,
    /// Put each vehicle and the water in a Linux network namespace of its own.
    #[arg(long)]
    pub netns: bool,
    /// Directory for the results (default: `runs/<mission>-rehearsal-<UTC time>/`).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Overrides the mission's seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Print report.json to stdout instead of the summary table.
    #[arg(long)]
    pub json: bool,
    /// Use modems already listening at `tcp:HOST:BASE` (node n's on port BASE + n + 1: the beacon's
    /// on BASE + 1) instead of starting modem-sim.
    #[arg(long, value_name = "tcp:HOST:BASE")]
    pub modem_endpoint: Option<navstack::modem_sim::Listen>,
    /// Secure buses (DESIGN 5.8), as `navstack run --secure`: on the water's and on every vehicle's,
    /// each process logs in as itself and may publish and read only its own keys. Credentials and
    /// configurations in `<out>/zenoh/` (the water's) and `<out>/zenoh/<node>/` (each vehicle's).
    #[arg(long)]
    pub secure: bool,
}

/// How a tool outside the mission (`echo`, `record`) reaches its bus.
#[derive(Debug, Args)]
pub struct ObserverArgs {
    /// The bus to reach: a run's `--listen` endpoint, a router, a vehicle's router (repeatable).
    #[arg(
        long = "connect",
        short = 'e',
        value_name = "ENDPOINT",
        required_unless_present = "zenoh_config"
    )]
    pub connect: Vec<String>,
    /// The mission's name (the mission file's `name`).
    #[arg(long, default_value = "default")]
    pub mission: String,
    /// A Zenoh JSON5 configuration file; the flags above override it.
    #[arg(long, value_name = "FILE", env = "ZENOH_CONFIG")]
    pub zenoh_config: Option<PathBuf>,
}

impl ObserverArgs {
    /// A client of the bus at `--connect`.
    pub fn bus(&self) -> bus::session::BusArgs {
        observer_bus(&self.connect, &self.zenoh_config)
    }
}

impl EvaluateArgs {
    /// A client of the run's bus.
    pub fn bus(&self) -> bus::session::BusArgs {
        observer_bus(&self.connect, &self.zenoh_config)
    }
}

impl ViewArgs {
    /// A client of the bus at `--connect`.
    pub fn bus(&self) -> bus::session::BusArgs {
        observer_bus(&self.connect, &self.zenoh_config)
    }
}

fn observer_bus(connect: &[String], zenoh_config: &Option<PathBuf>) -> bus::session::BusArgs {
    bus::session::BusArgs {
        connect: connect.to_vec(),
        listen: Vec::new(),
        mode: bus::session::Mode::Client,
        zenoh_config: zenoh_config.clone(),
        multicast_scouting: false,
    }
}

#[derive(Debug, Args)]
pub struct EchoArgs {
    /// Key expression: relative to the mission's root (`auv/*/estimate`) or absolute
    /// (`navstack/...`). Default: everything of the mission (`navstack/<mission>/**`; the lockstep
    /// clock's `sim/@grant/*` and `sim/@ready/*` only when named).
    pub key: Option<String>,
    #[command(flatten)]
    pub observer: ObserverArgs,
    /// Stop after this many messages.
    #[arg(long, value_name = "N")]
    pub count: Option<u64>,
}

#[derive(Debug, Args)]
pub struct ViewArgs {
    /// The bus to reach: a run's `--listen` endpoint, a router, a vehicle's router, a replay
    /// (repeatable). The view waits for it.
    #[arg(
        long = "connect",
        short = 'e',
        value_name = "ENDPOINT",
        default_value = "tcp/127.0.0.1:7447"
    )]
    pub connect: Vec<String>,
    /// The mission's name (the mission file's `name`).
    #[arg(long, default_value = "default")]
    pub mission: String,
    /// A Zenoh JSON5 configuration file; the flags above override it.
    #[arg(long, value_name = "FILE", env = "ZENOH_CONFIG")]
    pub zenoh_config: Option<PathBuf>,
    /// Where the page is served (`127.0.0.1:0`: a free port, printed on stderr).
    #[arg(long, value_name = "ADDR", default_value = "127.0.0.1:8080")]
    pub http: String,
}

#[derive(Debug, Args)]
pub struct RecordArgs {
    #[command(flatten)]
    pub observer: ObserverArgs,
    /// The MCAP file to write.
    #[arg(long, value_name = "FILE.mcap")]
    pub out: PathBuf,
}

/// How fast `navstack replay` goes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Speed {
    /// The recorded pace × this factor.
    Times(f64),
    /// As fast as the bus takes the samples.
    Max,
}

fn parse_speed(s: &str) -> Result<Speed, String> {
    if s == "max" {
        return Ok(Speed::Max);
    }
    match s.parse::<f64>() {
        Ok(x) if x.is_finite() && x >= 1e-3 => Ok(Speed::Times(x)),
        _ => Err(format!(
            "expected a factor of at least 0.001 or `max`, got `{s}`"
        )),
    }
}

#[derive(Debug, Args)]
pub struct ReplayArgs {
    /// The recording (MCAP, as `navstack run` or `navstack record` write it).
    #[arg(value_name = "FILE.mcap")]
    pub recording: PathBuf,
    /// A router to publish through (repeatable). Without one, replay is a router itself on --listen.
    #[arg(long = "connect", short = 'e', value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Without --connect: where subscribers reach the replay (repeatable).
    #[arg(
        long = "listen",
        short = 'l',
        value_name = "ENDPOINT",
        default_value = "tcp/127.0.0.1:7447"
    )]
    pub listen: Vec<String>,
    /// The pace: the recorded one × X (2 is twice as fast), or `max`, as fast as the bus takes them.
    #[arg(long, value_name = "X|max", default_value = "1", value_parser = parse_speed)]
    pub speed: Speed,
    /// Wait until something subscribes to one of the recording's keys (at most 60 s), then replay.
    #[arg(long)]
    pub wait: bool,
    /// A Zenoh JSON5 configuration file; the flags above override it.
    #[arg(long, value_name = "FILE", env = "ZENOH_CONFIG")]
    pub zenoh_config: Option<PathBuf>,
}

#[derive(Debug, Args)]
pub struct ReportArgs {
    /// The recording (MCAP, as `navstack run` or `navstack record` write it).
    #[arg(value_name = "FILE.mcap")]
    pub recording: PathBuf,
    /// The mission file, if the recording does not hold it (`navstack record`'s do not).
    #[arg(long, value_name = "FILE")]
    pub mission: Option<PathBuf>,
    /// The run's seed, if it is not the recorded one or the mission file's (for the report).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Directory for report.json, the tracks and the plots (default: DIR/STEM-report beside
    /// DIR/STEM.mcap).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Print report.json to stdout instead of the summary table.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct EvaluateArgs {
    /// The mission file the run's processes were given.
    #[arg(long, value_name = "FILE")]
    pub mission: PathBuf,
    /// The run's router (repeatable).
    #[arg(
        long = "connect",
        short = 'e',
        value_name = "ENDPOINT",
        required_unless_present = "zenoh_config"
    )]
    pub connect: Vec<String>,
    /// A Zenoh JSON5 configuration file (a secure bus's: its user, or its TLS certificates); `--connect`
    /// overrides its endpoints. In lockstep its user must be allowed the clock member `evaluator`'s keys.
    #[arg(long, value_name = "FILE", env = "ZENOH_CONFIG")]
    pub zenoh_config: Option<PathBuf>,
    /// Directory for report.json, the tracks and the plots.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// The run's clock: lockstep (join as clock member `evaluator`: give world-sim
    /// `--member evaluator`) or wall (observe from `--epoch` to the mission's end).
    #[arg(long, value_enum, default_value_t = bus::process::Clock::Lockstep)]
    pub clock: bus::process::Clock,
    /// Wall clock: the run's epoch, RFC 3339.
    #[arg(long, value_name = "RFC3339")]
    pub epoch: Option<String>,
    /// Wall clock: the run's time scale.
    #[arg(long, value_name = "K", default_value_t = 1.0)]
    pub time_scale: f64,
    /// The run's seed, if it overrode the mission's (for the report).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Lockstep: how long a member may be away from the bus before the evaluator gives up (s).
    #[arg(long, value_name = "SECONDS", default_value_t = 60.0)]
    pub partition_grace_s: f64,
    /// Print report.json to stdout instead of the summary table.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct SweepArgs {
    /// Mission file (TOML). Without one, the built-in default mission (config/default.toml).
    pub mission: Option<PathBuf>,
    /// Seeds per combination: the mission's seed (or --seed) and the N - 1 after it.
    #[arg(long, value_name = "N", default_value_t = 20)]
    pub seeds: u64,
    /// The first seed, instead of the mission's.
    #[arg(long)]
    pub seed: Option<u64>,
    /// A swept mission value: a dotted key and its values, e.g.
    /// channel.dropout_probability=0,0.1,0.2 (repeatable: every combination is run).
    #[arg(long = "set", value_name = "KEY=V1,V2,...", value_parser = crate::sweep_cmd::parse_set)]
    pub set: Vec<crate::sweep_cmd::Sweep>,
    /// Runs at once (default: one per core).
    #[arg(long, value_name = "J", value_parser = clap::value_parser!(u16).range(1..))]
    pub jobs: Option<u16>,
    /// Directory for sweep.csv, runs.csv, sweep.json and the plot (default: `runs/sweep-<mission>-<UTC time>/`).
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Print sweep.json to stdout instead of the table (and no progress bar).
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, Args)]
pub struct PaperArgs {
    /// Print the result as JSON instead of markdown tables.
    #[arg(long)]
    pub json: bool,
    /// Directory for the figures.
    #[arg(long, value_name = "DIR", default_value = "runs/paper")]
    pub out: PathBuf,
}

fn parse_strategy(s: &str) -> Result<Strategy, String> {
    s.parse()
        .map_err(|e: navcore::planner::StrategyParseError| e.to_string())
}

fn parse_positive(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        _ => Err(format!("expected a positive number, got {s:?}")),
    }
}
