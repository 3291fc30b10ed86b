//! UTC civil time ↔ Unix time, for the Micro-Modem's clock sentences and times of arrival.
//!
//! Proleptic Gregorian calendar, no leap seconds (as Unix time). Times are `i128` nanoseconds so no
//! input can overflow.

pub(crate) const NS_PER_S: i128 = 1_000_000_000;
const S_PER_DAY: i128 = 86_400;
pub(crate) const NS_PER_DAY: i128 = S_PER_DAY * NS_PER_S;

/// A UTC calendar date and time of day, to the second.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Civil {
    pub year: i64,
    pub month: u32,
    pub day: u32,
    pub hour: u32,
    pub minute: u32,
    pub second: u32,
}

/// Days since 1970-01-01 of a (valid) date.
pub(crate) fn days_from_civil(year: i64, month: u32, day: u32) -> i64 {
    // Count years from March so that the leap day ends the year.
    let y = if month <= 2 { year - 1 } else { year };
    let era = y.div_euclid(400);
    let year_of_era = y.rem_euclid(400); // 0..=399
    let m = i64::from(month);
    let month_from_march = if m > 2 { m - 3 } else { m + 9 }; // 0..=11
    let day_of_year = (153 * month_from_march + 2) / 5 + i64::from(day) - 1; // 0..=365
    let day_of_era = year_of_era * 365 + year_of_era / 4 - year_of_era / 100 + day_of_year;
    era * 146_097 + day_of_era - 719_468
}

/// The date of a day count since 1970-01-01.
pub(crate) fn civil_from_days(days: i64) -> (i64, u32, u32) {
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let day_of_era = z.rem_euclid(146_097); // 0..=146096
    let year_of_era =
        (day_of_era - day_of_era / 1460 + day_of_era / 36_524 - day_of_era / 146_096) / 365;
    let day_of_year = day_of_era - (365 * year_of_era + year_of_era / 4 - year_of_era / 100);
    let mp = (5 * day_of_year + 2) / 153; // month from March, 0..=11
    let day = (day_of_year - (153 * mp + 2) / 5 + 1) as u32;
    let month = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    let year = year_of_era + era * 400 + i64::from(month <= 2);
    (year, month, day)
}

fn is_leap(year: i64) -> bool {
    (year % 4 == 0 && year % 100 != 0) || year % 400 == 0
}

fn days_in_month(year: i64, month: u32) -> u32 {
    match month {
        1 | 3 | 5 | 7 | 8 | 10 | 12 => 31,
        4 | 6 | 9 | 11 => 30,
        2 if is_leap(year) => 29,
        2 => 28,
        _ => 0,
    }
}

/// The civil time of a Unix time (ns), to the whole second at or before it.
pub(crate) fn civil_from_unix_ns(unix_ns: i128) -> Civil {
    let secs = unix_ns.div_euclid(NS_PER_S);
    let days = secs.div_euclid(S_PER_DAY);
    let of_day = secs.rem_euclid(S_PER_DAY) as u32;
    // Any i128 ns value divided down to days fits an i64.
    let (year, month, day) = civil_from_days(days as i64);
    Civil {
        year,
        month,
        day,
        hour: of_day / 3600,
        minute: of_day / 60 % 60,
        second: of_day % 60,
    }
}

/// The Unix time (ns) of a civil time, if it is a valid one (second 60 is taken as a leap second,
/// i.e. the next minute's second 0).
pub(crate) fn unix_ns_from_civil(c: Civil) -> Option<i128> {
    let valid = (1..=12).contains(&c.month)
        && c.day >= 1
        && c.day <= days_in_month(c.year, c.month)
        && c.hour < 24
        && c.minute < 60
        && c.second <= 60
        && (-1_000_000..=1_000_000).contains(&c.year);
    if !valid {
        return None;
    }
    let days = i128::from(days_from_civil(c.year, c.month, c.day));
    let secs = days * S_PER_DAY + i128::from(c.hour * 3600 + c.minute * 60 + c.second);
    Some(secs * NS_PER_S)
}

/// Parse a decimal fraction's digits (after the point) as nanoseconds; digits past the ninth are
/// truncated. `None` for a non-digit.
fn fraction_ns(digits: &str) -> Option<i128> {
    if !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    let mut ns: i128 = 0;
    for i in 0..9 {
        let d = digits.as_bytes().get(i).map_or(0, |b| b - b'0');
        ns = ns * 10 + i128::from(d);
    }
    Some(ns)
}

fn number(digits: &str) -> Option<u32> {
    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    digits.parse().ok()
}

/// Parse a Micro-Modem time of arrival to Unix ns: `yyyyMMddHHmmss[.f…]` (MM2) or `HHmmss[.f…]`
/// (MM1, time of day only: the date is taken so that the result is the nearest to `now_unix_ns`,
/// which handles a midnight between the arrival and its report).
pub(crate) fn parse_toa(text: &str, now_unix_ns: i128) -> Option<i128> {
    let (whole, frac) = match text.split_once('.') {
        Some((w, f)) => (w, fraction_ns(f)?),
        None => (text, 0),
    };
    if !whole.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    match whole.len() {
        14 => {
            let civil = Civil {
                year: i64::from(number(&whole[0..4])?),
                month: number(&whole[4..6])?,
                day: number(&whole[6..8])?,
                hour: number(&whole[8..10])?,
                minute: number(&whole[10..12])?,
                second: number(&whole[12..14])?,
            };
            Some(unix_ns_from_civil(civil)? + frac)
        }
        6 => {
            let (h, m, s) = (
                number(&whole[0..2])?,
                number(&whole[2..4])?,
                number(&whole[4..6])?,
            );
            if h >= 24 || m >= 60 || s > 60 {
                return None;
            }
            let of_day = i128::from(h * 3600 + m * 60 + s) * NS_PER_S + frac;
            let midnight = now_unix_ns.div_euclid(NS_PER_DAY) * NS_PER_DAY;
            [midnight - NS_PER_DAY, midnight, midnight + NS_PER_DAY]
                .into_iter()
                .map(|day| day + of_day)
                .min_by_key(|t| (t - now_unix_ns).abs())
        }
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn day_counts_round_trip_over_centuries() {
        for days in (-800_000..800_000).step_by(97) {
            let (y, m, d) = civil_from_days(days);
            assert_eq!(days_from_civil(y, m, d), days, "{y}-{m}-{d}");
        }
        assert_eq!(days_from_civil(1970, 1, 1), 0);
        assert_eq!(days_from_civil(2000, 3, 1), 11_017);
        assert_eq!(civil_from_days(19_782), (2024, 2, 29));
    }

    #[test]
    fn toa_formats() {
        let t = parse_toa("20131008181917.655045", 0).unwrap();
        assert_eq!(t, 1_381_256_357_655_045_000);
        assert_eq!(parse_toa("20131308181917.6", 0), None);
        assert_eq!(parse_toa("2013100818191.6", 0), None);
        assert_eq!(parse_toa("181917.x", 0), None);
    }
}
