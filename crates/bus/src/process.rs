//! What every navstack process does around its node: its command line, loading the mission, logging,
//! opening the session (waiting for its router), stopping cleanly on Ctrl-C or SIGTERM, and turning the
//! outcome into an exit status (0 success or a clean stop, 1 failure, 2 bad input) with the error chain
//! printed once.

use std::future::Future;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, SystemTime};

use clap::{Args, ValueEnum};
use navcore::mission::Mission;
use tokio::sync::watch;
use zenoh::Session;

use crate::clock::Timing;
use crate::driver::{ClockMode, DriverConfig, WallClock};
use crate::gate::Rejections;
use crate::session::{self, BusArgs};
use crate::BusError;

/// Which clock a process runs on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Clock {
    /// world-sim's lockstep grants: simulation, reproducible, faster than real time.
    Lockstep,
    /// UTC from the mission epoch, times `--time-scale`: field and rehearsal.
    Wall,
}

/// The command line every navstack process shares.
#[derive(Clone, Debug, Args)]
pub struct ProcessArgs {
    /// Mission file (TOML), the same for every process of a run.
    #[arg(long, value_name = "FILE")]
    pub mission: PathBuf,
    /// Overrides the mission's seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// The clock: world-sim's lockstep grants, or the wall clock.
    #[arg(long, value_enum, default_value_t = Clock::Lockstep)]
    pub clock: Clock,
    /// Wall clock: mission seconds per UTC second.
    #[arg(long, value_name = "K", default_value_t = 1.0)]
    pub time_scale: f64,
    /// Wall clock: the UTC instant of mission time 0, RFC 3339 (e.g. 2026-12-15T06:00:00Z); the same
    /// for every process of the mission. Default: the next whole second.
    #[arg(long, value_name = "RFC3339")]
    pub epoch: Option<String>,
    /// Lockstep: how long a step may take (wall-clock seconds) before the run is declared stalled.
    #[arg(long, value_name = "SECONDS", default_value_t = 30.0)]
    pub step_timeout_s: f64,
    /// Lockstep: how long a member may be away from the bus (a partition, a router restarting) before
    /// the run gives up on it (s).
    #[arg(long, value_name = "SECONDS", default_value_t = 60.0)]
    pub partition_grace_s: f64,
    /// Write this process's status (payloads accepted and refused, per key) to FILE as JSON, every
    /// second and when it stops.
    #[arg(long, value_name = "FILE")]
    pub status_file: Option<PathBuf>,
    #[command(flatten)]
    pub bus: BusArgs,
}

impl ProcessArgs {
    /// The clock these flags describe; errors name the flag.
    pub fn clock_mode(&self) -> Result<ClockMode, ProcessError> {
        let seconds = |flag: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(Duration::from_secs_f64(v))
            } else {
                Err(ProcessError::BadInput(format!(
                    "--{flag}: expected a positive number of seconds, got {v}"
                )))
            }
        };
        let step_timeout = seconds("step-timeout-s", self.step_timeout_s)?;
        let grace = seconds("partition-grace-s", self.partition_grace_s)?;
        if !(self.time_scale.is_finite() && self.time_scale > 0.0) {
            return Err(ProcessError::BadInput(format!(
                "--time-scale: expected a positive factor, got {}",
                self.time_scale
            )));
        }
        match self.clock {
            Clock::Lockstep => {
                if self.epoch.is_some() || self.time_scale != 1.0 {
                    return Err(ProcessError::BadInput(
                        "--epoch and --time-scale are for the wall clock: add --clock wall".into(),
                    ));
                }
                Ok(ClockMode::Lockstep(Timing {
                    step_timeout,
                    grace,
                }))
            }
            Clock::Wall => Ok(ClockMode::Wall(WallClock {
                epoch: match &self.epoch {
                    Some(text) => parse_epoch(text)?,
                    None => WallClock::next_whole_second(),
                },
                time_scale: self.time_scale,
            })),
        }
    }
}

/// Parses an RFC 3339 UTC instant.
pub fn parse_epoch(text: &str) -> Result<SystemTime, ProcessError> {
    humantime::parse_rfc3339_weak(text).map_err(|e| {
        ProcessError::BadInput(format!(
            "--epoch: expected an RFC 3339 instant such as 2026-12-15T06:00:00Z, got {text:?}: {e}"
        ))
    })
}

/// Formats an instant as RFC 3339 (what `--epoch` takes).
pub fn format_epoch(epoch: SystemTime) -> String {
    humantime::format_rfc3339_nanos(epoch).to_string()
}

/// Why a process stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum ProcessError {
    /// The bus failed (a member lost, a step stalled, Zenoh refused something).
    #[error(transparent)]
    Bus(#[from] BusError),
    /// The node broke one of its own invariants.
    #[error(transparent)]
    Node(wire::node::NodeError),
    /// Input the user must fix (exit status 2): a flag, the mission file.
    #[error("{0}")]
    BadInput(String),
    /// Anything else that stops the process, with what happened.
    #[error("{0}")]
    Failed(String),
    /// A signal asked the process to stop (a clean stop, exit status 0).
    #[error("interrupted")]
    Interrupted,
}

/// Resolves once the process has been asked to stop (Ctrl-C, SIGTERM).
#[derive(Clone, Debug)]
pub struct Shutdown(watch::Receiver<bool>);

impl Shutdown {
    /// Waits until shutdown is requested.
    pub async fn requested(&mut self) {
        while !*self.0.borrow() {
            if self.0.changed().await.is_err() {
                // The sender lives as long as the process: never asked.
                std::future::pending::<()>().await;
            }
        }
    }

    /// Whether shutdown has been requested.
    pub fn is_requested(&self) -> bool {
        *self.0.borrow()
    }

    /// A shutdown that is never requested, for tests.
    pub fn never() -> Self {
        let (tx, rx) = watch::channel(false);
        std::mem::forget(tx);
        Self(rx)
    }

    /// A shutdown requested by sending `true` on the returned sender, for tests and embedders.
    pub fn manual() -> (watch::Sender<bool>, Self) {
        let (tx, rx) = watch::channel(false);
        (tx, Self(rx))
    }

    /// A shutdown requested by Ctrl-C (SIGINT) or SIGTERM. Call inside a tokio runtime.
    pub fn on_signals() -> Self {
        let (tx, rx) = watch::channel(false);
        tokio::spawn(async move {
            let terminate = async {
                #[cfg(unix)]
                match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
                    Ok(mut s) => {
                        s.recv().await;
                    }
                    Err(_) => std::future::pending::<()>().await,
                }
                #[cfg(not(unix))]
                std::future::pending::<()>().await;
            };
            tokio::select! {
                _ = tokio::signal::ctrl_c() => {}
                () = terminate => {}
            }
            let _ = tx.send(true);
            // Keep the sender alive: receivers wait on it.
            std::future::pending::<()>().await;
        });
        Self(rx)
    }
}

/// What a process's `run` gets.
pub struct Context {
    /// The validated mission (seed override applied).
    pub mission: Mission,
    /// The open session.
    pub session: Session,
    /// Resolves on Ctrl-C or SIGTERM.
    pub shutdown: Shutdown,
    /// The driver's configuration: clock, the mission's end, the status file.
    pub driver: DriverConfig,
    /// The process's counts of accepted and refused payloads.
    pub rejections: Rejections,
}

/// Loads and validates the mission file at `path`; errors name the file.
pub fn load_mission(path: &Path) -> Result<Mission, ProcessError> {
    let text = std::fs::read_to_string(path).map_err(|e| {
        ProcessError::BadInput(format!(
            "mission file `{}`: cannot read it: {e}",
            path.display()
        ))
    })?;
    let stem = path
        .file_stem()
        .and_then(|s| s.to_str())
        .unwrap_or("mission");
    let mut mission = Mission::parse(&text, stem)
        .map_err(|e| ProcessError::BadInput(format!("mission file `{}`: {e}", path.display())))?;
    if let Some(file) = &mission.security.frame_key_file {
        let key_path = path.parent().unwrap_or(Path::new(".")).join(file);
        let text = std::fs::read_to_string(&key_path).map_err(|e| {
            ProcessError::BadInput(format!(
                "mission file `{}`: [security] frame_key_file `{}`: cannot read it: {e}",
                path.display(),
                key_path.display()
            ))
        })?;
        let key = wire::auth::parse_key(&text).map_err(|e| {
            ProcessError::BadInput(format!(
                "mission file `{}`: [security] frame_key_file `{}`: {e}",
                path.display(),
                key_path.display()
            ))
        })?;
        mission.security.frame_key = Some(navcore::mission::FrameKeyBytes(key));
    }
    Ok(mission)
}

/// The end of a mission (ns): one period after its last step, when every process of a wall-clock run
/// stops and after which no payload is accepted.
pub fn mission_end_ns(mission: &Mission) -> u64 {
    wire::ns_from_s((mission.model.steps as f64 + 1.0) * mission.model.tau_s)
}

/// Logs to stderr; `NAVSTACK_LOG` (e.g. `info`, `bus=debug`) sets the filter, warnings by default.
pub fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_env("NAVSTACK_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn"));
    // Colours only on a terminal: `navstack run` writes every process's stderr to a log file.
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_writer(std::io::stderr)
        .try_init();
}

/// Runs a process: load the mission, check `check` (arguments that need the mission, before any
/// network), open the session, call `body`, report. `name` prefixes errors.
pub fn main<C, F, Fut>(name: &str, args: ProcessArgs, check: C, body: F) -> ExitCode
where
    C: FnOnce(&Mission) -> Result<(), ProcessError>,
    F: FnOnce(Context) -> Fut + Send + 'static,
    Fut: Future<Output = Result<(), ProcessError>> + Send + 'static,
{
    init_logging();
    session::configure_zenoh_runtime();
    let result = (|| {
        let mut mission = load_mission(&args.mission)?;
        if let Some(seed) = args.seed {
            mission.seed = seed;
        }
        let clock = args.clock_mode()?;
        check(&mission)?;
        // Only waits: the process's work runs on zenoh's thread (`block_on_zenoh_thread`).
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(1)
            .enable_all()
            .build()
            .map_err(|e| ProcessError::Failed(format!("starting the async runtime: {e}")))?;
        let work = async move {
            let shutdown = Shutdown::on_signals();
            let mut interrupt = shutdown.clone();
            let session = tokio::select! {
                session = session::open_waiting(&args.bus) => session?,
                () = interrupt.requested() => return Ok(()),
            };
            let context = Context {
                driver: DriverConfig {
                    mission: mission.name.clone(),
                    end_ns: mission_end_ns(&mission),
                    clock,
                    status_file: args.status_file.clone(),
                },
                mission,
                session: session.clone(),
                shutdown,
                rejections: Rejections::new(),
            };
            let outcome = body(context).await;
            let _ = session.close().await;
            outcome
        };
        let outcome = session::block_on_zenoh_thread(&runtime, work)
            .unwrap_or_else(|e| Err(ProcessError::Failed(e)));
        // A blocking read still waiting in a pool (a serial port's, which returns only when the
        // modem sends something) must not keep the process from exiting: returning from `main`
        // does not wait for zenoh's pools, and ours is shut down without waiting long.
        runtime.shutdown_timeout(Duration::from_millis(500));
        outcome
    })();
    match result {
        Ok(()) | Err(ProcessError::Interrupted) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {name}: {err}");
            match err {
                ProcessError::BadInput(_) => ExitCode::from(2),
                _ => ExitCode::FAILURE,
            }
        }
    }
}

/// Member names of the processes of a mission (the node table's, re-exported).
pub use wire::table::members;
