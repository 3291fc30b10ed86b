//! Sans-IO core of navstack: the model and the planners of Chitre (OCEANS 2010), "Path planning for
//! cooperative underwater range-only navigation using a single beacon".
//!
//! Nothing in this crate reads a clock, a file, a socket or a global random source: time, randomness and
//! configuration come in as arguments, so the processes of the stack and the tests call the same pure code.
//!
//! The main types, in the order data flows through them:
//! - [`mission::Mission`]: a mission file (TOML) parsed with unknown keys rejected, then validated into typed
//!   values. Everything else is built from it.
//! - [`survey::SurveyPath`]: where a survey AUV plans to be at any time (waypoints followed at constant
//!   speed, retraced backwards after the last one; [`survey::Lawnmower`] generates the waypoints).
//! - [`ellipse::ErrorEllipse`]: the planner's model of one AUV's position error (the paper's eqs. 2–4).
//! - [`beacon::BeaconState`] and [`beacon::TurnSet`]: the beacon's kinematics (eqs. 5–7) and the A turn
//!   angles it chooses from.
//! - [`scenario::Scenario`]: the planning problem — AUV positions per step, parameters, constraints (eq. 8).
//! - [`planner::Planner`]: the greedy / LA-L decision (exact branch and bound), beside
//!   [`planner::decide_exhaustive`], the plain exhaustive search it is tested against.
//! - [`plan::plan_mission`]: runs a planner over a whole mission; [`metrics`] scores the result.
//! - [`rng::RandomStream`]: counter-based random numbers, a pure function of (seed, stream, counter), so
//!   that simulated noise does not depend on the order in which processes handle events.
//! - [`channel`]: the acoustic channel's maths for the emulator — arrival times, loss models (constant,
//!   range-dependent, Gilbert–Elliott bursts) and range noise with outliers.
//! - [`ekf::RangeEkf`]: the survey AUV's localizer, a position EKF fed by dead reckoning and ranges to the
//!   beacon, with innovation gating.

pub mod beacon;
pub mod channel;
mod crew;
pub mod ekf;
pub mod ellipse;
pub mod geometry;
mod lanes;
pub mod metrics;
pub mod mission;
pub mod options;
pub mod plan;
pub mod planner;
pub mod rng;
pub mod scenario;
pub mod survey;

pub use geometry::Vec2;
/// 2×2 matrices (covariances), as the EKF takes them.
pub use nalgebra::Matrix2;
