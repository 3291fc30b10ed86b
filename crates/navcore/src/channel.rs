//! The acoustic channel's maths (DESIGN.md section 1, acoustic-channel-emulator): when a frame arrives,
//! whether it is lost, and the error of the range it yields. The emulator process owns the timing and the
//! bus; everything here is a pure function of its arguments and of a [`RandomStream`].
//!
//! Every random draw is made at a counter derived from the frame number only, from a child stream per
//! purpose, so a frame's fate does not depend on other links, other frames' draws, or the order in which
//! the emulator handles them. Pass one stream per link (e.g. `RandomStream::new(seed, "channel")
//! .child(link)`); [`DropoutModel::is_lost`] and [`range_error_m`] may share it, since they draw from
//! different children of it.

use crate::geometry::Vec2;
use crate::rng::RandomStream;

/// Child-stream labels, one per purpose, so that the draws of one frame are independent of each other.
mod purpose {
    /// Whether the frame is lost.
    pub const LOSS: u64 = 1;
    /// The Gilbert–Elliott state transition before the frame.
    pub const BURST_TRANSITION: u64 = 2;
    /// The Gaussian part of the range error.
    pub const RANGE_GAUSSIAN: u64 = 3;
    /// Whether the range is an outlier.
    pub const OUTLIER_CHOICE: u64 = 4;
    /// The outlier's value.
    pub const OUTLIER_VALUE: u64 = 5;
}

/// Fixed-point iterations are capped here; with |v| ≪ c each one gains about log10(c/|v|) ≈ 3 digits, so
/// the cap is only reached with |v| ≥ c, where the problem has no meaning.
const MAX_ITERATIONS: usize = 64;

/// When a signal sent at `tx_time_s` from `tx_m` reaches a receiver at `rx_m` at tx time moving with
/// constant `rx_velocity_mps`: solves |rx(t) − tx| = c (t − tx_time) by fixed-point iteration (converges
/// since |v| ≪ c); returns arrival time (s).
///
/// The iteration is Δt ← |rx + v Δt − tx| / c from Δt = |rx − tx| / c, a contraction with factor |v|/c; it
/// stops when Δt no longer changes by more than a few ulps. A static receiver gives exactly
/// tx_time + |rx − tx| / c. `sound_speed_mps` must be positive (a validated mission's c).
pub fn arrival_time_s(
    tx_time_s: f64,
    tx_m: Vec2,
    rx_m: Vec2,
    rx_velocity_mps: Vec2,
    sound_speed_mps: f64,
) -> f64 {
    let offset_m = rx_m - tx_m;
    let mut travel_s = offset_m.x.hypot(offset_m.y) / sound_speed_mps;
    for _ in 0..MAX_ITERATIONS {
        let at_arrival_m = offset_m + rx_velocity_mps * travel_s;
        let next_s = at_arrival_m.x.hypot(at_arrival_m.y) / sound_speed_mps;
        let converged = (next_s - travel_s).abs() <= 4.0 * f64::EPSILON * next_s;
        travel_s = next_s;
        if converged {
            break;
        }
    }
    tx_time_s + travel_s
}

/// What is wrong with a loss model's parameters (for the mission parser to report against its key).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{parameter} must be {expected}, got {value}")]
pub struct DropoutError {
    /// The parameter at fault, as named in [`DropoutModel`].
    pub parameter: &'static str,
    /// Its value.
    pub value: f64,
    /// What it must be.
    pub expected: &'static str,
}

/// Loss models, configurable per mission: what fraction of frames a receiver misses, and how the
/// misses are spread over range and time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum DropoutModel {
    /// Each frame and receiver lost with probability p.
    Constant {
        /// p, per frame and receiver.
        probability: f64,
    },
    /// p(r) = p0 + (p_max − p0) (r / r_max)^exponent for r ≤ r_max; beyond r_max nothing is heard (p = 1).
    RangeDependent {
        /// p0, the loss probability at range 0.
        at_zero: f64,
        /// p_max, the loss probability at `max_range_m`.
        at_max_range: f64,
        /// How fast the probability rises with range (1 linear, 2 quadratic, …).
        exponent: f64,
        /// r_max (m).
        max_range_m: f64,
    },
    /// Gilbert–Elliott bursts: a two-state Markov chain per link (good/bad), with per-state loss
    /// probabilities; parametrised by the mean burst length (frames) and the long-run fraction of time in
    /// the bad state.
    ///
    /// The chain leaves the bad state with probability r = 1 / `mean_burst_frames` per frame (so a stay in
    /// it lasts `mean_burst_frames` on average, geometrically distributed), and enters it with
    /// g = r π / (1 − π) for π = `bad_fraction`, which makes π the stationary share of the bad state.
    /// g ≤ 1 needs π ≤ L / (1 + L) for L = `mean_burst_frames`; [`Self::check`] enforces it (g is clamped
    /// to 1 otherwise, and [`Self::mean_loss`] reports the clamped chain).
    Burst {
        /// Loss probability in the good state.
        loss_good: f64,
        /// Loss probability in the bad state.
        loss_bad: f64,
        /// L, the mean length of a stay in the bad state (frames, ≥ 1).
        mean_burst_frames: f64,
        /// π, the long-run fraction of frames in the bad state, in [0, 1).
        bad_fraction: f64,
    },
}

/// Per-link state of a loss model (only Burst has any), advanced once per frame on that link.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LinkState {
    /// Whether the link's Gilbert–Elliott chain is in the bad state (links start good).
    pub in_burst: bool,
}

/// `p` clamped into [0, 1] (NaN becomes 0).
fn clamp_probability(p: f64) -> f64 {
    if p >= 1.0 {
        1.0
    } else if p > 0.0 {
        p
    } else {
        0.0
    }
}

fn probability(parameter: &'static str, value: f64) -> Result<(), DropoutError> {
    if (0.0..=1.0).contains(&value) {
        Ok(())
    } else {
        Err(DropoutError {
            parameter,
            value,
            expected: "a probability in [0, 1]",
        })
    }
}

impl DropoutModel {
    /// Checks the parameters: probabilities in [0, 1], a positive finite exponent and range, a mean burst
    /// of at least one frame, and a bad fraction the chain can reach (π ≤ L / (1 + L), π < 1).
    pub fn check(&self) -> Result<(), DropoutError> {
        match *self {
            DropoutModel::Constant { probability: p } => probability("probability", p),
            DropoutModel::RangeDependent {
                at_zero,
                at_max_range,
                exponent,
                max_range_m,
            } => {
                probability("at_zero", at_zero)?;
                probability("at_max_range", at_max_range)?;
                if !(exponent.is_finite() && exponent > 0.0) {
                    return Err(DropoutError {
                        parameter: "exponent",
                        value: exponent,
                        expected: "a positive number",
                    });
                }
                if !(max_range_m.is_finite() && max_range_m > 0.0) {
                    return Err(DropoutError {
                        parameter: "max_range_m",
                        value: max_range_m,
                        expected: "a positive number of metres",
                    });
                }
                Ok(())
            }
            DropoutModel::Burst {
                loss_good,
                loss_bad,
                mean_burst_frames,
                bad_fraction,
            } => {
                probability("loss_good", loss_good)?;
                probability("loss_bad", loss_bad)?;
                if !(mean_burst_frames.is_finite() && mean_burst_frames >= 1.0) {
                    return Err(DropoutError {
                        parameter: "mean_burst_frames",
                        value: mean_burst_frames,
                        expected: "a finite number of frames ≥ 1",
                    });
                }
                let reachable = mean_burst_frames / (1.0 + mean_burst_frames);
                if !((0.0..1.0).contains(&bad_fraction) && bad_fraction <= reachable) {
                    return Err(DropoutError {
                        parameter: "bad_fraction",
                        value: bad_fraction,
                        expected:
                            "in [0, 1) and at most mean_burst_frames / (1 + mean_burst_frames)",
                    });
                }
                Ok(())
            }
        }
    }

    /// Whether frame number `frame` on a link is lost, given the range and the link's state (updated in
    /// place), drawing from `stream` at counters derived from `frame` only (so the result does not depend
    /// on other links).
    ///
    /// For Burst, the chain first makes its transition into frame `frame`, then the frame is lost with the
    /// new state's probability; call this once per frame on the link, in frame order, for the chain to be
    /// the one described (the draws themselves depend only on `frame`).
    pub fn is_lost(
        &self,
        stream: &RandomStream,
        frame: u64,
        range_m: f64,
        link: &mut LinkState,
    ) -> bool {
        let p = match *self {
            DropoutModel::Constant { .. } | DropoutModel::RangeDependent { .. } => {
                self.mean_loss(range_m)
            }
            DropoutModel::Burst {
                loss_good,
                loss_bad,
                mean_burst_frames,
                bad_fraction,
            } => {
                let (enter, leave) = burst_transitions(mean_burst_frames, bad_fraction);
                let u = stream.child(purpose::BURST_TRANSITION).uniform(frame);
                link.in_burst = if link.in_burst { u >= leave } else { u < enter };
                clamp_probability(if link.in_burst { loss_bad } else { loss_good })
            }
        };
        stream.child(purpose::LOSS).bernoulli(frame, p)
    }

    /// The long-run loss probability at range `range_m` (for tests and reports).
    pub fn mean_loss(&self, range_m: f64) -> f64 {
        match *self {
            DropoutModel::Constant { probability } => clamp_probability(probability),
            DropoutModel::RangeDependent {
                at_zero,
                at_max_range,
                exponent,
                max_range_m,
            } => {
                let r_m = range_m.max(0.0);
                if r_m > max_range_m {
                    return 1.0;
                }
                let fraction = (r_m / max_range_m).powf(exponent);
                clamp_probability(at_zero + (at_max_range - at_zero) * fraction)
            }
            DropoutModel::Burst {
                loss_good,
                loss_bad,
                mean_burst_frames,
                bad_fraction,
            } => {
                let (enter, leave) = burst_transitions(mean_burst_frames, bad_fraction);
                // Stationary share of the bad state: π = g / (g + r).
                let bad = if enter + leave > 0.0 {
                    enter / (enter + leave)
                } else {
                    0.0
                };
                bad * clamp_probability(loss_bad) + (1.0 - bad) * clamp_probability(loss_good)
            }
        }
    }
}

/// The Gilbert–Elliott transition probabilities per frame, (good → bad, bad → good), clamped into [0, 1].
fn burst_transitions(mean_burst_frames: f64, bad_fraction: f64) -> (f64, f64) {
    let leave = clamp_probability(1.0 / mean_burst_frames);
    let bad = clamp_probability(bad_fraction);
    let enter = if bad >= 1.0 {
        1.0
    } else {
        clamp_probability(leave * bad / (1.0 - bad))
    };
    (enter, leave)
}

/// Range noise: Gaussian with σ, and with probability `outlier_probability` an outlier drawn uniformly from
/// [−outlier_max_m, +outlier_max_m] added instead. Returns the error to add to the true range (m).
///
/// The draws come from children of `stream` at counter `frame`, independent of [`DropoutModel::is_lost`]
/// on the same stream.
pub fn range_error_m(
    stream: &RandomStream,
    frame: u64,
    sigma_m: f64,
    outlier_probability: f64,
    outlier_max_m: f64,
) -> f64 {
    if stream
        .child(purpose::OUTLIER_CHOICE)
        .bernoulli(frame, outlier_probability)
    {
        let u = stream.child(purpose::OUTLIER_VALUE).uniform(frame);
        (2.0 * u - 1.0) * outlier_max_m
    } else {
        sigma_m * stream.child(purpose::RANGE_GAUSSIAN).normal(frame)
    }
}
