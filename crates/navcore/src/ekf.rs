//! The survey AUV's localizer: a 2-D position EKF fed by dead reckoning and one-way-travel-time ranges to
//! the beacon (DESIGN.md section 1, survey-auv-localizer).
//!
//! The state is the AUV's position in the local east/north frame; dead reckoning moves it by the measured
//! velocity and grows its variance by α per second in each axis (the paper's model of DR error), and a range
//! to the beacon (whose position comes in the ping) shrinks it along the bearing. This is the estimator the
//! planner's error ellipse ([`crate::ellipse::ErrorEllipse`]) models: with ranges every τ its covariance
//! follows the paper's eqs. 2–4 up to linearisation.

use nalgebra::Matrix2;

use crate::geometry::Vec2;

/// Why the filter refused an input. The state is unchanged whenever one of these is returned.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum EkfError {
    /// A prediction to a time before the filter's own: dead reckoning cannot run backwards, and an input
    /// out of order is a bug upstream that must not pass silently.
    #[error(
        "time went backwards: the filter is at t = {from_s} s, asked to predict to t = {to_s} s"
    )]
    TimeWentBackwards {
        /// The filter's time (s).
        from_s: f64,
        /// The requested time (s).
        to_s: f64,
    },
    /// A range from a beacon exactly at the estimate: h(x) = |x − b| has no gradient there.
    #[error(
        "the beacon at ({}, {}) m is exactly at the estimate: a range there has no bearing",
        .beacon_m.x, .beacon_m.y
    )]
    NoBearing {
        /// The beacon's position (m).
        beacon_m: Vec2,
    },
    /// An input is NaN or infinite.
    #[error("{what} is not finite")]
    NonFinite {
        /// The argument at fault.
        what: &'static str,
    },
    /// A finite input outside its domain (a negative variance growth, a non-positive range σ).
    #[error("{what} must be {expected}, got {value}")]
    OutOfDomain {
        /// The argument at fault.
        what: &'static str,
        /// Its value.
        value: f64,
        /// What it must be.
        expected: &'static str,
    },
}

/// What [`RangeEkf::update_range`] did with a range, and the figures it decided on (for logs and
/// consistency monitoring).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RangeOutcome {
    /// The range passed the gate and was fused.
    Accepted {
        /// Measured minus predicted range (m).
        innovation_m: f64,
        /// Normalised innovation squared, innovation² / S (dimensionless; χ² with 1 degree of freedom
        /// when the filter is consistent).
        nis: f64,
    },
    /// The range failed the gate (an outlier or a multipath arrival) and was discarded.
    Rejected {
        /// Measured minus predicted range (m).
        innovation_m: f64,
        /// Normalised innovation squared (dimensionless).
        nis: f64,
    },
}

/// A 2-D position EKF driven by dead reckoning ([`Self::predict`]) and ranges to a beacon at a known
/// position ([`Self::update_range`]).
#[derive(Clone, Debug, PartialEq)]
pub struct RangeEkf {
    /// The estimate (m).
    position_m: Vec2,
    /// Its covariance (m²), kept symmetric.
    covariance_m2: Matrix2<f64>,
    /// The time of the estimate (s).
    t_s: f64,
    /// Ranges with NIS above this are rejected.
    gate_nis: f64,
    /// Ranges fused so far.
    ranges_accepted: u32,
    /// Ranges gated out so far.
    ranges_rejected: u32,
}

/// Checks that `value` is finite.
fn finite(what: &'static str, value: f64) -> Result<f64, EkfError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(EkfError::NonFinite { what })
    }
}

/// Checks that both components of `v` are finite.
fn finite_vec(what: &'static str, v: Vec2) -> Result<Vec2, EkfError> {
    if v.x.is_finite() && v.y.is_finite() {
        Ok(v)
    } else {
        Err(EkfError::NonFinite { what })
    }
}

impl RangeEkf {
    /// Starts at `position_m` with standard deviation `sigma_m` in every direction at time `t_s`; ranges
    /// whose normalised innovation squared exceeds `gate_nis` (e.g. 9.0 for 3 σ; `f64::INFINITY` disables
    /// gating) are rejected.
    ///
    /// The arguments come from a validated mission (finite position and time, `sigma_m` ≥ 0, `gate_nis`
    /// > 0); they are not checked here beyond a debug assertion.
    pub fn new(position_m: Vec2, sigma_m: f64, t_s: f64, gate_nis: f64) -> Self {
        debug_assert!(position_m.iter().all(|c| c.is_finite()) && t_s.is_finite());
        debug_assert!(sigma_m.is_finite() && sigma_m >= 0.0 && gate_nis > 0.0);
        Self {
            position_m,
            covariance_m2: Matrix2::identity() * (sigma_m * sigma_m),
            t_s,
            gate_nis,
            ranges_accepted: 0,
            ranges_rejected: 0,
        }
    }

    /// Starts from a known estimate: `position_m` with `covariance_m2` at `t_s` (a process resuming from
    /// its last published estimate).
    pub fn with_covariance(
        position_m: Vec2,
        covariance_m2: Matrix2<f64>,
        t_s: f64,
        gate_nis: f64,
    ) -> Self {
        Self {
            covariance_m2,
            ..Self::new(position_m, 0.0, t_s, gate_nis)
        }
    }

    /// Dead reckoning up to `t_s` (≥ the filter's time; earlier times are an error, equal is a no-op): moves
    /// by `velocity_mps` × Δt and adds α Δt to each axis's variance (process noise Q = α Δt I).
    ///
    /// The velocity is the DR's average over the interval, in the east/north frame. A negative α or any
    /// non-finite input is an error and leaves the state unchanged.
    pub fn predict(
        &mut self,
        t_s: f64,
        velocity_mps: Vec2,
        alpha_m2_per_s: f64,
    ) -> Result<(), EkfError> {
        finite("t_s", t_s)?;
        finite_vec("velocity_mps", velocity_mps)?;
        finite("alpha_m2_per_s", alpha_m2_per_s)?;
        if alpha_m2_per_s < 0.0 {
            return Err(EkfError::OutOfDomain {
                what: "alpha_m2_per_s",
                value: alpha_m2_per_s,
                expected: "≥ 0 m²/s",
            });
        }
        if t_s < self.t_s {
            return Err(EkfError::TimeWentBackwards {
                from_s: self.t_s,
                to_s: t_s,
            });
        }
        let dt_s = t_s - self.t_s;
        if dt_s == 0.0 {
            return Ok(());
        }
        // x ← x + v Δt (F = I); P ← F P Fᵀ + Q = P + α Δt I.
        self.position_m += velocity_mps * dt_s;
        let q_m2 = alpha_m2_per_s * dt_s;
        self.covariance_m2[(0, 0)] += q_m2;
        self.covariance_m2[(1, 1)] += q_m2;
        self.t_s = t_s;
        Ok(())
    }

    /// Shifts the estimate by `delta_m` without touching its covariance or its time.
    ///
    /// This is for dead-reckoning corrections: a localizer that must fuse a range as soon as it arrives
    /// predicts up to it with the latest velocity it knows, and only learns the velocity measured over
    /// that interval afterwards. The correction (v_measured − v_used) × (time predicted with v_used) makes
    /// the mean exactly what dead reckoning with the measured velocity gives; the covariance needs none,
    /// since the process noise α Δt of [`Self::predict`] does not depend on the velocity.
    ///
    /// `delta_m` must be finite (the caller computes it from inputs [`Self::predict`] has already
    /// accepted); this is only checked by a debug assertion.
    pub fn translate(&mut self, delta_m: Vec2) {
        debug_assert!(delta_m.iter().all(|c| c.is_finite()));
        self.position_m += delta_m;
    }

    /// Adds `variance_m2` to each axis's variance (uncertainty the model's α does not cover, such as an
    /// interval without velocity measurements). A negative or non-finite variance is an error and
    /// leaves the state unchanged.
    pub fn inflate(&mut self, variance_m2: f64) -> Result<(), EkfError> {
        let variance_m2 = finite("variance", variance_m2)?;
        if variance_m2 < 0.0 {
            return Err(EkfError::NonFinite { what: "variance" });
        }
        self.covariance_m2 += Matrix2::identity() * variance_m2;
        Ok(())
    }

    /// A range `range_m` (standard deviation `sigma_m`) from a beacon at `beacon_m`, measured at the
    /// filter's current time (predict to the reception time first): h(x) = |x − b|, H = (x − b)ᵀ/|x − b|;
    /// Joseph-form covariance update; innovation gating.
    ///
    /// A beacon exactly at the estimate (no defined bearing), a non-finite input or a `sigma_m` ≤ 0 is an
    /// error, not a NaN state: the state is then unchanged and neither counter moves. A gated-out range
    /// leaves the state unchanged too, but counts as rejected.
    pub fn update_range(
        &mut self,
        beacon_m: Vec2,
        range_m: f64,
        sigma_m: f64,
    ) -> Result<RangeOutcome, EkfError> {
        finite_vec("beacon_m", beacon_m)?;
        finite("range_m", range_m)?;
        finite("sigma_m", sigma_m)?;
        if sigma_m <= 0.0 {
            return Err(EkfError::OutOfDomain {
                what: "sigma_m",
                value: sigma_m,
                expected: "> 0 m",
            });
        }

        // Linearise about the estimate x̂:
        //   d = x̂ − b, ĥ = |d| (the predicted range), H = dᵀ/|d| (the unit bearing from the beacon, 1×2).
        // hypot does not underflow, so any d ≠ 0 gives a finite unit H; d = 0 has no bearing at all.
        let d = self.position_m - beacon_m;
        let predicted_m = d.x.hypot(d.y);
        if predicted_m == 0.0 {
            return Err(EkfError::NoBearing { beacon_m });
        }
        let h = d / predicted_m;
        let p = self.covariance_m2;
        let r_m2 = sigma_m * sigma_m;

        // Innovation y = z − ĥ, its variance S = H P Hᵀ + R (scalar, ≥ R > 0), NIS = y² / S.
        let innovation_m = range_m - predicted_m;
        let p_h = p * h;
        let s_m2 = h.dot(&p_h) + r_m2;
        let nis = innovation_m * innovation_m / s_m2;
        if nis > self.gate_nis {
            self.ranges_rejected = self.ranges_rejected.saturating_add(1);
            return Ok(RangeOutcome::Rejected { innovation_m, nis });
        }

        // Gain K = P Hᵀ / S (2×1); x̂ ← x̂ + K y.
        // Joseph form P ← (I − K H) P (I − K H)ᵀ + K R Kᵀ: algebraically the same as (I − K H) P, but
        // symmetric and positive semi-definite by construction, whatever the rounding in K. The last
        // line removes the asymmetry that rounding leaves in the products.
        let k = p_h / s_m2;
        let a = Matrix2::identity() - k * h.transpose();
        let joseph = a * p * a.transpose() + k * k.transpose() * r_m2;
        self.position_m += k * innovation_m;
        self.covariance_m2 = (joseph + joseph.transpose()) * 0.5;
        self.ranges_accepted = self.ranges_accepted.saturating_add(1);
        Ok(RangeOutcome::Accepted { innovation_m, nis })
    }

    /// The estimate (m).
    pub fn position_m(&self) -> Vec2 {
        self.position_m
    }

    /// The estimate's covariance (m²), symmetric.
    pub fn covariance_m2(&self) -> Matrix2<f64> {
        self.covariance_m2
    }

    /// The time of the estimate (s).
    pub fn t_s(&self) -> f64 {
        self.t_s
    }

    /// sqrt of the covariance trace: the 1-σ radial error the stack reports (the counterpart of
    /// [`crate::ellipse::ErrorEllipse::error_m`]).
    pub fn sigma_m(&self) -> f64 {
        (self.covariance_m2[(0, 0)] + self.covariance_m2[(1, 1)]).sqrt()
    }

    /// The error ellipse as (minor σ, major σ, direction of the minor axis in radians from east, in
    /// (−π/2, π/2]), from the eigen-decomposition of the covariance: the (ε, ε̄, θ) of an error report,
    /// as [`crate::ellipse::ErrorEllipse::from_parts`] takes them.
    ///
    /// For P = [[a, b], [b, c]]: λ = (a + c)/2 ± sqrt(((a − c)/2)² + b²), and the major axis is at
    /// ½ atan2(2b, a − c), so the minor one is at ½ atan2(−2b, c − a). A circle reports direction 0.
    pub fn ellipse(&self) -> (f64, f64, f64) {
        let (a, b, c) = (
            self.covariance_m2[(0, 0)],
            self.covariance_m2[(0, 1)],
            self.covariance_m2[(1, 1)],
        );
        let mean_m2 = 0.5 * (a + c);
        let radius_m2 = (0.5 * (a - c)).hypot(b);
        let minor_m2 = (mean_m2 - radius_m2).max(0.0);
        let major_m2 = mean_m2 + radius_m2;
        let mut minor_dir_rad = 0.5 * (-2.0 * b).atan2(c - a);
        if minor_dir_rad <= -std::f64::consts::FRAC_PI_2 {
            minor_dir_rad += std::f64::consts::PI;
        }
        // + 0.0 turns a −0 (from atan2 of −0) into 0.
        (minor_m2.sqrt(), major_m2.sqrt(), minor_dir_rad + 0.0)
    }

    /// Ranges fused so far.
    pub fn ranges_accepted(&self) -> u32 {
        self.ranges_accepted
    }

    /// Ranges gated out so far.
    pub fn ranges_rejected(&self) -> u32 {
        self.ranges_rejected
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ellipse_of_a_rotated_covariance() {
        // P = R diag(1, 16) Rᵀ with R the rotation by 30°: minor σ 1 along 30°, major σ 4.
        let theta = 30f64.to_radians();
        let r = nalgebra::Rotation2::new(theta).into_inner();
        let mut f = RangeEkf::new(Vec2::zeros(), 1.0, 0.0, f64::INFINITY);
        f.covariance_m2 = r * Matrix2::new(1.0, 0.0, 0.0, 16.0) * r.transpose();
        let (minor, major, dir) = f.ellipse();
        assert!((minor - 1.0).abs() < 1e-12, "{minor}");
        assert!((major - 4.0).abs() < 1e-12, "{major}");
        assert!((dir - theta).abs() < 1e-12, "{dir}");
    }

    #[test]
    fn translate_moves_the_mean_only() {
        let mut f = RangeEkf::new(Vec2::new(1.0, 2.0), 3.0, 5.0, 9.0);
        f.predict(7.0, Vec2::new(0.5, 0.0), 0.1).unwrap();
        let (covariance, t_s) = (f.covariance_m2(), f.t_s());
        f.translate(Vec2::new(-0.25, 4.0));
        assert_eq!(f.position_m(), Vec2::new(1.75, 6.0));
        assert_eq!((f.covariance_m2(), f.t_s()), (covariance, t_s));
    }

    #[test]
    fn ellipse_direction_is_in_half_open_interval() {
        let mut f = RangeEkf::new(Vec2::zeros(), 1.0, 0.0, f64::INFINITY);
        // Minor axis along north (x variance larger): π/2, not −π/2.
        f.covariance_m2 = Matrix2::new(4.0, 0.0, 0.0, 1.0);
        assert_eq!(f.ellipse(), (1.0, 2.0, std::f64::consts::FRAC_PI_2));
        // A circle: direction 0.
        f.covariance_m2 = Matrix2::identity();
        assert_eq!(f.ellipse(), (1.0, 1.0, 0.0));
    }
}
