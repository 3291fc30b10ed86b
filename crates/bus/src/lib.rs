//! navstack's Zenoh bus: how a process joins it, and the lockstep simulation clock that keeps a
//! multi-process run reproducible.
//!
//! - [`session`]: [`session::BusArgs`] (the `--connect`/`--listen`/`--mode`/`--zenoh-config` flags every
//!   process shares), [`session::open`], and [`session::open_loopback_router`] for the router the launcher
//!   embeds. Multicast scouting is off unless asked for; endpoints are explicit.
//! - [`clock`]: [`clock::Master`] grants steps and [`clock::Member`] takes them. A member subscribes
//!   through its `Member`, so that each step hands it exactly the messages the other members published
//!   before that step (counted per key expression, so a lost message stalls loudly instead of changing the
//!   result), in a deterministic order. The master jumps the clock to the next event any member asked
//!   for, or runs a zero-length microstep when messages are still in flight. A member that vanishes
//!   (liveliness) or a step that stalls stops the run with an error naming the member and the step.
//! - [`gate`]: the check every payload passes (origin, sequence, time) and the per-key counts of what
//!   was refused.
//! - [`driver`]: runs any [`wire::node::Node`] on the lockstep clock or on the wall clock;
//!   [`memory`]: the same lockstep steps in memory, every node in one process (the test driver).
//! - [`secure`]: the secure bus's users, passwords and access-control list (DESIGN 5.8).
//! - [`process`]: what every process's `main` does around its node: [`process::ProcessArgs`] (including
//!   `--clock`, `--time-scale`, `--epoch`), the mission file, logging, Ctrl-C and SIGTERM, exit statuses.

pub mod clock;
pub mod driver;
pub mod gate;
pub mod memory;
pub mod process;
pub mod secure;
pub mod session;

pub use zenoh::Session;

/// What can go wrong on the bus.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    /// Zenoh refused an operation.
    #[error("zenoh: {context}: {source}")]
    Zenoh {
        /// What we were doing.
        context: String,
        /// Zenoh's error.
        source: zenoh::Error,
    },
    /// Members did not join in time.
    #[error("members did not join within {timeout_s} s: missing {missing:?}")]
    JoinTimeout {
        /// The wait (s).
        timeout_s: f64,
        /// Who never sent its first Ready.
        missing: Vec<String>,
    },
    /// A member's liveliness token disappeared and did not come back within the grace period: its
    /// process died or lost the bus.
    #[error(
        "member `{member}` left the bus during step {step} and was not back within {grace_s} s"
    )]
    MemberLost {
        /// The member.
        member: String,
        /// The step in progress.
        step: u64,
        /// The grace period (s).
        grace_s: f64,
    },
    /// A member stopped (a signal, its own failure) before the run ended: its last status said so.
    #[error("member `{member}` stopped during step {step}")]
    MemberStopped {
        /// The member.
        member: String,
        /// The step in progress.
        step: u64,
    },
    /// A step did not complete in time.
    #[error("step {step} (t = {t_s} s) stalled for {timeout_s:.1} s waiting for {waiting_for:?}")]
    Stalled {
        /// The step.
        step: u64,
        /// Its simulated time (s).
        t_s: f64,
        /// The wait (s).
        timeout_s: f64,
        /// What was missing: members' Ready or messages on key expressions.
        waiting_for: Vec<String>,
    },
    /// A protocol rule was broken (a member confused about steps, a microstep loop).
    #[error("lockstep protocol: {0}")]
    Protocol(String),
    /// The bus configuration is unusable.
    #[error("bus configuration: {0}")]
    Config(String),
}

impl BusError {
    pub(crate) fn zenoh(context: impl Into<String>) -> impl FnOnce(zenoh::Error) -> BusError {
        let context = context.into();
        move |source| BusError::Zenoh { context, source }
    }
}
