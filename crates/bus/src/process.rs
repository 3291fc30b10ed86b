//! What every navstack process does around its own work: its command line, loading the mission,
//! logging, opening the session, shutting down on Ctrl-C, and turning the outcome into an exit status
//! (0 success, 1 failure, 2 bad input) with the error chain printed once.

use std::future::Future;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use clap::Args;
use navcore::mission::Mission;
use tokio::sync::watch;
use zenoh::Session;

use crate::session::{self, BusArgs};
use crate::BusError;

/// The command line every navstack process shares.
#[derive(Clone, Debug, Args)]
pub struct ProcessArgs {
    /// Mission file (TOML), the same for every process of a run.
    #[arg(long, value_name = "FILE")]
    pub mission: PathBuf,
    /// Overrides the mission's seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// How long a simulation step may take (wall-clock seconds) before the run is declared stalled.
    #[arg(long, value_name = "SECONDS", default_value_t = 30.0)]
    pub step_timeout_s: f64,
    #[command(flatten)]
    pub bus: BusArgs,
}

/// Why a process stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum ProcessError {
    /// The bus failed (a member lost, a step stalled, Zenoh refused something).
    #[error(transparent)]
    Bus(#[from] BusError),
    /// A message that does not decode.
    #[error("on `{key}`: {source}")]
    Decode {
        /// Where it came from.
        key: String,
        /// Why it does not decode.
        source: wire::DecodeError,
    },
    /// Input the user must fix (exit status 2).
    #[error("{0}")]
    BadInput(String),
    /// Anything else that stops the process, with what happened.
    #[error("{0}")]
    Failed(String),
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

    /// A shutdown that is never requested, for tests.
    pub fn never() -> Self {
        let (tx, rx) = watch::channel(false);
        std::mem::forget(tx);
        Self(rx)
    }
}

/// What a process's `run` gets.
pub struct Context {
    /// The validated mission (seed override applied).
    pub mission: Mission,
    /// The open session.
    pub session: Session,
    /// Resolves on Ctrl-C.
    pub shutdown: Shutdown,
    /// How long a simulation step may take.
    pub step_timeout: Duration,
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
    Mission::parse(&text, stem)
        .map_err(|e| ProcessError::BadInput(format!("mission file `{}`: {e}", path.display())))
}

/// Logs to stderr; `NAVSTACK_LOG` (e.g. `info`, `bus=debug`) sets the filter, warnings by default.
pub fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_env("NAVSTACK_LOG")
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn"));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .try_init();
}

/// Runs a process: load the mission, open the session, call `body`, report. `name` prefixes errors.
pub fn main<F, Fut>(name: &str, args: ProcessArgs, body: F) -> ExitCode
where
    F: FnOnce(Context) -> Fut,
    Fut: Future<Output = Result<(), ProcessError>>,
{
    init_logging();
    let result = (|| {
        let mut mission = load_mission(&args.mission)?;
        if let Some(seed) = args.seed {
            mission.seed = seed;
        }
        if !(args.step_timeout_s.is_finite() && args.step_timeout_s > 0.0) {
            return Err(ProcessError::BadInput(format!(
                "--step-timeout-s: expected a positive number of seconds, got {}",
                args.step_timeout_s
            )));
        }
        let runtime = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .map_err(|e| ProcessError::Failed(format!("starting the async runtime: {e}")))?;
        runtime.block_on(async {
            let session = session::open(&args.bus).await?;
            let (tx, rx) = watch::channel(false);
            tokio::spawn(async move {
                if tokio::signal::ctrl_c().await.is_ok() {
                    let _ = tx.send(true);
                }
            });
            let context = Context {
                mission,
                session: session.clone(),
                shutdown: Shutdown(rx),
                step_timeout: Duration::from_secs_f64(args.step_timeout_s),
            };
            let outcome = body(context).await;
            let _ = session.close().await;
            outcome
        })
    })();
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {name}: {err}");
            match err {
                ProcessError::BadInput(_) => ExitCode::from(2),
                _ => ExitCode::FAILURE,
            }
        }
    }
}

/// Member names of the processes of a mission, as used in liveliness tokens and clock reports.
pub mod members {
    /// The truth and clock process.
    pub const WORLD_SIM: &str = "world-sim";
    /// The beacon's planner.
    pub const BEACON_PLANNER: &str = "beacon-planner";
    /// The acoustic channel emulator.
    pub const CHANNEL: &str = "acoustic-channel-emulator";
    /// The launcher's evaluator (scores the run, writes the report).
    pub const EVALUATOR: &str = "evaluator";

    /// The localizer of the AUV `auv`.
    pub fn localizer(auv: &str) -> String {
        format!("localizer-{auv}")
    }
}
