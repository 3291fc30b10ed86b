//! The error ellipse of one survey AUV (paper, section II-A, eqs. 2–4).

use crate::geometry::{self, Vec2};

/// The planner's model of one survey AUV's position error: a 2-D Gaussian with standard deviation `ε`
/// along the bearing from the beacon (the direction a range fixes) and `ε̄` across it.
///
/// Variances are stored rather than deviations because every update works on squares, and the direction
/// θ is stored as the beacon-to-AUV vector of the last range (of any length), so that the change of
/// bearing γ comes from a dot and a cross product, without trigonometry or square roots.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ErrorEllipse {
    /// ε², the variance along [`Self::axis`] (m²).
    pub eps_sq_m2: f64,
    /// ε̄², the variance across [`Self::axis`] (m²).
    pub epsbar_sq_m2: f64,
    /// A vector along θ, the direction of the smallest error (the bearing from the beacon at the last
    /// range). Any non-zero length: only its direction matters.
    pub axis: Vec2,
}

impl ErrorEllipse {
    /// A circle of radius `error_m` in every direction, with θ = 0 (paper, eqs. 9–10).
    pub fn circle(error_m: f64) -> Self {
        let var = error_m * error_m;
        Self {
            eps_sq_m2: var,
            epsbar_sq_m2: var,
            axis: Vec2::new(1.0, 0.0),
        }
    }

    /// An ellipse from its deviations and direction (e.g. decoded from an error report).
    pub fn from_parts(eps_m: f64, epsbar_m: f64, theta_rad: f64) -> Self {
        Self {
            eps_sq_m2: eps_m * eps_m,
            epsbar_sq_m2: epsbar_m * epsbar_m,
            axis: geometry::unit(theta_rad),
        }
    }

    /// ε, in metres.
    pub fn eps_m(&self) -> f64 {
        self.eps_sq_m2.sqrt()
    }

    /// ε̄, in metres.
    pub fn epsbar_m(&self) -> f64 {
        self.epsbar_sq_m2.sqrt()
    }

    /// θ, in radians from east.
    pub fn theta_rad(&self) -> f64 {
        geometry::angle(self.axis)
    }

    /// ε² + ε̄², this AUV's term of the planner's cost (m²).
    #[inline]
    pub fn cost_m2(&self) -> f64 {
        self.eps_sq_m2 + self.epsbar_sq_m2
    }

    /// The reported error, sqrt(ε² + ε̄²) (m).
    pub fn error_m(&self) -> f64 {
        self.cost_m2().sqrt()
    }

    /// The ellipse after a range received along `beacon_to_auv` (any non-zero length), eqs. 2–4: θ becomes
    /// the new bearing, ε becomes σ, and the information across the new bearing is what the old ellipse
    /// held in that direction, plus the dead-reckoning growth ατ:
    ///
    /// ε̄'² = (ε ε̄)² / ((ε cos γ)² + (ε̄ sin γ)²) + ατ.
    ///
    /// With a = the old axis and b = the new one, cos γ = a·b / (|a||b|) and sin γ = a×b / (|a||b|), so
    /// ε̄'² = ε² ε̄² |a|²|b|² / (ε² (a·b)² + ε̄² (a×b)²) + ατ: one division, no square root. A zero
    /// `beacon_to_auv` (the beacon on top of the AUV) has no bearing: the old one is kept (γ = 0).
    #[inline]
    pub fn after_range(&self, beacon_to_auv: Vec2, sigma_sq_m2: f64, alpha_tau_m2: f64) -> Self {
        let axis = if beacon_to_auv == Vec2::zeros() {
            self.axis
        } else {
            beacon_to_auv
        };
        let dot = self.axis.dot(&axis);
        let cross = self.axis.perp(&axis);
        let norms_sq = self.axis.norm_squared() * axis.norm_squared();
        let denom = self.eps_sq_m2 * dot * dot + self.epsbar_sq_m2 * cross * cross;
        Self {
            eps_sq_m2: sigma_sq_m2,
            epsbar_sq_m2: self.eps_sq_m2 * self.epsbar_sq_m2 * norms_sq / denom + alpha_tau_m2,
            axis,
        }
    }

    /// The ellipse after a period without a range (a dropout, or out of range): both axes grow by ατ.
    #[inline]
    pub fn after_no_range(&self, alpha_tau_m2: f64) -> Self {
        Self {
            eps_sq_m2: self.eps_sq_m2 + alpha_tau_m2,
            epsbar_sq_m2: self.epsbar_sq_m2 + alpha_tau_m2,
            axis: self.axis,
        }
    }

    /// The AUV's 2×2 covariance P this ellipse stands for: ε² along [`Self::axis`], ε̄² across it, as
    /// (P_xx, P_xy, P_yy) (m²).
    pub fn covariance(&self) -> (f64, f64, f64) {
        let a = self.axis;
        let n = a.norm_squared();
        let (cc, cs, ss) = if n > 0.0 {
            (a.x * a.x / n, a.x * a.y / n, a.y * a.y / n)
        } else {
            (1.0, 0.0, 0.0)
        };
        let (l1, l2) = (self.eps_sq_m2, self.epsbar_sq_m2);
        (l1 * cc + l2 * ss, (l1 - l2) * cs, l1 * ss + l2 * cc)
    }

    /// The ellipse of a covariance (P_xx, P_xy, P_yy): its eigen-decomposition, with ε² the smaller
    /// eigenvalue and [`Self::axis`] its eigenvector. When P is a multiple of the identity (no
    /// direction of its own) `axis_hint` is kept.
    pub fn from_covariance(pxx: f64, pxy: f64, pyy: f64, axis_hint: Vec2) -> Self {
        let half_trace = 0.5 * (pxx + pyy);
        let half_diff = 0.5 * (pxx - pyy);
        let disc = half_diff.hypot(pxy);
        let minor = (half_trace - disc).max(0.0);
        let major = (half_trace + disc).max(minor);
        // (P − λ I) v = 0: v = (P_xy, λ − P_xx) or (λ − P_yy, P_xy); the longer is the better
        // conditioned.
        let v1 = Vec2::new(pxy, minor - pxx);
        let v2 = Vec2::new(minor - pyy, pxy);
        let v = if v1.norm_squared() >= v2.norm_squared() {
            v1
        } else {
            v2
        };
        let axis = if disc <= 1e-12 * half_trace.abs() || v.norm_squared() == 0.0 {
            axis_hint
        } else {
            v
        };
        Self {
            eps_sq_m2: minor,
            epsbar_sq_m2: major,
            axis,
        }
    }

    /// The covariance model of a range received along `beacon_to_auv` (any non-zero length): the
    /// AUV's EKF predicts P += ατ I over the period, then updates with the unit bearing u and
    /// R = σ²: P ← P − P u uᵀ P / (uᵀ P u + σ²). With v = |v| u the update is the same with v and
    /// R |v|², so no square root is needed. A zero `beacon_to_auv` has no bearing: prediction only.
    #[inline]
    pub fn after_range_covariance(
        &self,
        beacon_to_auv: Vec2,
        sigma_sq_m2: f64,
        alpha_tau_m2: f64,
    ) -> Self {
        let predicted = self.after_no_range(alpha_tau_m2);
        let v = beacon_to_auv;
        let v_sq = v.norm_squared();
        if v_sq == 0.0 {
            return predicted;
        }
        let (pxx, pxy, pyy) = predicted.covariance();
        let pv = Vec2::new(pxx * v.x + pxy * v.y, pxy * v.x + pyy * v.y);
        let s = v.dot(&pv) + sigma_sq_m2 * v_sq;
        Self::from_covariance(
            pxx - pv.x * pv.x / s,
            pxy - pv.x * pv.y / s,
            pyy - pv.y * pv.y / s,
            v,
        )
    }
}
