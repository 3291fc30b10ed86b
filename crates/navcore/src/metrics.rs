//! Scores of a mission: per-AUV error statistics and beacon-to-AUV distances.

use serde::Serialize;

/// RMS and maximum of an error over a mission's steps.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ErrorStats {
    /// sqrt(mean(e²)) (m).
    pub rms_m: f64,
    /// max(e) (m).
    pub max_m: f64,
}

impl ErrorStats {
    /// The statistics of `errors_m` (NaN for no samples).
    pub fn from_errors(errors_m: impl IntoIterator<Item = f64>) -> Self {
        let (mut n, mut sum_sq, mut max) = (0usize, 0.0, f64::NEG_INFINITY);
        for e in errors_m {
            n += 1;
            sum_sq += e * e;
            max = max.max(e);
        }
        if n == 0 {
            return Self {
                rms_m: f64::NAN,
                max_m: f64::NAN,
            };
        }
        Self {
            rms_m: (sum_sq / n as f64).sqrt(),
            max_m: max,
        }
    }
}

/// Minimum, mean and maximum of the beacon-to-AUV distance.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct DistanceStats {
    /// Smallest distance (m).
    pub min_m: f64,
    /// Mean distance (m).
    pub mean_m: f64,
    /// Largest distance (m).
    pub max_m: f64,
}

impl DistanceStats {
    /// The statistics of `distances_m` (NaN for no samples).
    pub fn from_distances(distances_m: impl IntoIterator<Item = f64>) -> Self {
        let (mut n, mut sum, mut min, mut max) = (0usize, 0.0, f64::INFINITY, f64::NEG_INFINITY);
        for d in distances_m {
            n += 1;
            sum += d;
            min = min.min(d);
            max = max.max(d);
        }
        if n == 0 {
            return Self {
                min_m: f64::NAN,
                mean_m: f64::NAN,
                max_m: f64::NAN,
            };
        }
        Self {
            min_m: min,
            mean_m: sum / n as f64,
            max_m: max,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn error_stats_are_rms_and_max() {
        let s = ErrorStats::from_errors([3.0, 4.0]);
        assert!((s.rms_m - 12.5f64.sqrt()).abs() < 1e-12);
        assert_eq!(s.max_m, 4.0);
    }

    #[test]
    fn distance_stats_are_min_mean_max() {
        let s = DistanceStats::from_distances([100.0, 300.0, 200.0]);
        assert_eq!((s.min_m, s.mean_m, s.max_m), (100.0, 200.0, 300.0));
    }
}
