//! Survey AUV paths: waypoints followed at constant speed, then retraced backwards (and forwards again)
//! for as long as the mission lasts; and the lawn-mower pattern that generates such waypoints.

use crate::geometry::{self, Vec2};

/// A planned survey path: the AUV runs along the waypoints at `speed_mps`, and after the last waypoint
/// it retraces the path backwards to the first, and so on.
#[derive(Clone, Debug, PartialEq)]
pub struct SurveyPath {
    waypoints_m: Vec<Vec2>,
    speed_mps: f64,
    /// Arc length from the first waypoint to each waypoint (m); `cumulative_m[0] == 0`.
    cumulative_m: Vec<f64>,
}

impl SurveyPath {
    /// A path through `waypoints_m` (at least one) at `speed_mps` (≥ 0). A single waypoint, or waypoints
    /// that all coincide, make a stationary AUV.
    pub fn new(waypoints_m: Vec<Vec2>, speed_mps: f64) -> Self {
        assert!(
            !waypoints_m.is_empty(),
            "a survey path needs at least one waypoint"
        );
        let mut cumulative_m = Vec::with_capacity(waypoints_m.len());
        let mut total = 0.0;
        cumulative_m.push(0.0);
        for pair in waypoints_m.windows(2) {
            total += (pair[1] - pair[0]).norm();
            cumulative_m.push(total);
        }
        Self {
            waypoints_m,
            speed_mps,
            cumulative_m,
        }
    }

    /// The waypoints, in order.
    pub fn waypoints_m(&self) -> &[Vec2] {
        &self.waypoints_m
    }

    /// The cruising speed (m/s).
    pub fn speed_mps(&self) -> f64 {
        self.speed_mps
    }

    /// Length of one pass from the first to the last waypoint (m).
    pub fn length_m(&self) -> f64 {
        *self.cumulative_m.last().expect("at least one waypoint")
    }

    /// Where the AUV is `t_s` seconds after the mission starts (at the first waypoint).
    pub fn position_at(&self, t_s: f64) -> Vec2 {
        let length = self.length_m();
        if length <= 0.0 {
            return self.waypoints_m[0];
        }
        // Distance along the path, folded so that every second pass runs backwards.
        let travelled = (self.speed_mps * t_s.max(0.0)) % (2.0 * length);
        let s = if travelled > length {
            2.0 * length - travelled
        } else {
            travelled
        };
        // The segment [i, i + 1] that holds s.
        let i = match self.cumulative_m.partition_point(|&c| c <= s) {
            0 => 0,
            n => (n - 1).min(self.waypoints_m.len() - 2),
        };
        let seg = self.cumulative_m[i + 1] - self.cumulative_m[i];
        if seg <= 0.0 {
            return self.waypoints_m[i];
        }
        let f = (s - self.cumulative_m[i]) / seg;
        self.waypoints_m[i] + (self.waypoints_m[i + 1] - self.waypoints_m[i]) * f
    }
}

/// To which side of the first leg's direction the pattern steps between legs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StepSide {
    /// Counter-clockwise of the leg direction (e.g. +y for legs along +x).
    Left,
    /// Clockwise of the leg direction.
    Right,
}

/// A lawn-mower survey: `legs` parallel legs of `leg_m`, alternating direction, `spacing_m` apart.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lawnmower {
    /// Start of the first leg (m).
    pub origin_m: Vec2,
    /// Length of each leg (m).
    pub leg_m: f64,
    /// Distance between adjacent legs (m).
    pub spacing_m: f64,
    /// Number of legs.
    pub legs: usize,
    /// Direction of the first leg, radians from east.
    pub leg_heading_rad: f64,
    /// Side to which the pattern steps after each leg.
    pub step_side: StepSide,
}

impl Lawnmower {
    /// The pattern's waypoints: two per leg (its start and its end).
    pub fn waypoints(&self) -> Vec<Vec2> {
        let along = geometry::unit(self.leg_heading_rad);
        let across = match self.step_side {
            StepSide::Left => Vec2::new(-along.y, along.x),
            StepSide::Right => Vec2::new(along.y, -along.x),
        };
        let mut points = Vec::with_capacity(2 * self.legs);
        let mut start = self.origin_m;
        for leg in 0..self.legs {
            let direction = if leg % 2 == 0 { along } else { -along };
            let end = start + direction * self.leg_m;
            points.push(start);
            points.push(end);
            start = end + across * self.spacing_m;
        }
        points
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: Vec2, b: Vec2) -> bool {
        (a - b).norm() < 1e-9
    }

    #[test]
    fn follows_waypoints_at_constant_speed_then_retraces() {
        let path = SurveyPath::new(
            vec![
                Vec2::new(0.0, 0.0),
                Vec2::new(100.0, 0.0),
                Vec2::new(100.0, 50.0),
            ],
            2.0,
        );
        assert_eq!(path.length_m(), 150.0);
        assert!(close(path.position_at(0.0), Vec2::new(0.0, 0.0)));
        assert!(close(path.position_at(25.0), Vec2::new(50.0, 0.0)));
        assert!(close(path.position_at(50.0), Vec2::new(100.0, 0.0)));
        assert!(close(path.position_at(60.0), Vec2::new(100.0, 20.0)));
        assert!(close(path.position_at(75.0), Vec2::new(100.0, 50.0)));
        // Back along the path after the last waypoint...
        assert!(close(path.position_at(85.0), Vec2::new(100.0, 30.0)));
        assert!(close(path.position_at(125.0), Vec2::new(50.0, 0.0)));
        assert!(close(path.position_at(150.0), Vec2::new(0.0, 0.0)));
        // ...and forwards again.
        assert!(close(path.position_at(175.0), Vec2::new(50.0, 0.0)));
    }

    #[test]
    fn a_single_waypoint_is_stationary() {
        let path = SurveyPath::new(vec![Vec2::new(3.0, 4.0)], 1.5);
        assert!(close(path.position_at(1000.0), Vec2::new(3.0, 4.0)));
    }

    #[test]
    fn lawnmower_steps_to_the_chosen_side() {
        let left = Lawnmower {
            origin_m: Vec2::new(0.0, 0.0),
            leg_m: 500.0,
            spacing_m: 40.0,
            legs: 3,
            leg_heading_rad: 0.0,
            step_side: StepSide::Left,
        };
        let expected = [
            (0.0, 0.0),
            (500.0, 0.0),
            (500.0, 40.0),
            (0.0, 40.0),
            (0.0, 80.0),
            (500.0, 80.0),
        ];
        let got = left.waypoints();
        assert_eq!(got.len(), expected.len());
        for (g, e) in got.iter().zip(expected) {
            assert!(close(*g, Vec2::new(e.0, e.1)), "{g:?} != {e:?}");
        }
        // First leg towards -x, stepping right of it, which is +y.
        let right = Lawnmower {
            origin_m: Vec2::new(-50.0, 0.0),
            leg_heading_rad: std::f64::consts::PI,
            step_side: StepSide::Right,
            ..left
        };
        let got = right.waypoints();
        assert!(close(got[1], Vec2::new(-550.0, 0.0)));
        assert!(close(got[2], Vec2::new(-550.0, 40.0)));
        assert!(close(got[3], Vec2::new(-50.0, 40.0)));
    }
}
