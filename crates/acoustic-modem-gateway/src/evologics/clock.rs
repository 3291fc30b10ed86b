//! The S2C System Clock (a free-running 32-bit microsecond counter) against the mission clock.
//!
//! One reading of the counter (`AT?CLOCK`) and the mission time it was taken at fix the offset. A
//! counter value is then placed on the mission clock at the occurrence nearest a reference time (the
//! `now` of the call that saw it): the counter wraps every 2³² µs ≈ 71.6 min, so any timestamp within
//! ±35.8 min of `now` is placed without ambiguity.

/// 2³²: the counter's period (µs).
const PERIOD_US: i128 = 1 << 32;

/// A reading of the modem's counter at a known mission time.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct ClockAnchor {
    /// Mission time of the reading (ns).
    mission_ns: u64,
    /// The counter then (µs).
    modem_us: u32,
}

impl ClockAnchor {
    /// The counter read `modem_us` at mission time `mission_ns`.
    pub(crate) fn new(mission_ns: u64, modem_us: u32) -> Self {
        ClockAnchor {
            mission_ns,
            modem_us,
        }
    }

    /// The counter at `mission_ns`, unwrapped (relative to the reading's own value), nearest µs.
    fn unwrapped_at(self, mission_ns: u64) -> i128 {
        let elapsed_ns = i128::from(mission_ns) - i128::from(self.mission_ns);
        i128::from(self.modem_us) + div_round(elapsed_ns, 1000)
    }

    /// The counter value at mission time `mission_ns` (what `AT*SENDIMS` takes).
    pub(crate) fn counter_at(self, mission_ns: u64) -> u32 {
        // rem_euclid by 2^32 fits u32.
        self.unwrapped_at(mission_ns).rem_euclid(PERIOD_US) as u32
    }

    /// The mission time (ns) of counter value `timestamp_us`, taking its occurrence nearest `near_ns`;
    /// `None` before the mission epoch.
    pub(crate) fn mission_time_of(self, timestamp_us: u32, near_ns: u64) -> Option<u64> {
        let near = self.unwrapped_at(near_ns);
        let mut diff = (i128::from(timestamp_us) - near).rem_euclid(PERIOD_US);
        if diff >= PERIOD_US / 2 {
            diff -= PERIOD_US;
        }
        let unwrapped = near + diff;
        let ns = i128::from(self.mission_ns) + (unwrapped - i128::from(self.modem_us)) * 1000;
        u64::try_from(ns).ok()
    }
}

/// `a / b` rounded to nearest (halves up), for `b > 0`.
fn div_round(a: i128, b: i128) -> i128 {
    let q = a.div_euclid(b);
    if a.rem_euclid(b) * 2 >= b {
        q + 1
    } else {
        q
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_wrap() {
        let a = ClockAnchor::new(10_000_000_000, u32::MAX - 999);
        // 1 ms later the counter has wrapped to 0.
        assert_eq!(a.counter_at(10_001_000_000), 0);
        assert_eq!(a.mission_time_of(0, 10_002_000_000), Some(10_001_000_000));
        assert_eq!(
            a.mission_time_of(u32::MAX - 999, 10_002_000_000),
            Some(10_000_000_000)
        );
        // Before the epoch.
        assert_eq!(
            a.mission_time_of(u32::MAX - 20_000_000, 10_000_000_000),
            None
        );
        // Sub-µs rounds to nearest.
        assert_eq!(a.counter_at(10_000_000_499), u32::MAX - 999);
        assert_eq!(a.counter_at(10_000_000_500), u32::MAX - 998);
    }

    #[test]
    fn far_from_the_anchor() {
        let a = ClockAnchor::new(0, 5);
        // Three wraps later, a timestamp near `now` lands near now.
        let now = 3 * (PERIOD_US as u64) * 1000 + 7_000;
        assert_eq!(
            a.mission_time_of(10, now),
            Some(3 * (PERIOD_US as u64) * 1000 + 5_000)
        );
    }
}
