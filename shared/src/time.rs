//! UTC: calendar dates, ISO 8601 text, and the GPS time scale, in one place.

/// Days from 1970-01-01 of a proleptic Gregorian date (H. Hinnant's `days_from_civil`).
pub fn days_from_civil(y: i64, m: i64, d: i64) -> i64 {
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let mp = (m + 9) % 12;
    let doy = (153 * mp + 2) / 5 + d - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

/// UTC ns since the UNIX epoch of a calendar date and a time of day, if the fields are sane.
pub fn utc_ns(
    year: i64,
    month: u32,
    day: u32,
    hour: u32,
    minute: u32,
    second: u32,
    nano: i64,
) -> Option<i64> {
    if !(1980..=2200).contains(&year)
        || !(1..=12).contains(&month)
        || !(1..=31).contains(&day)
        || hour > 23
        || minute > 59
        || second > 60
    {
        return None;
    }
    let secs = days_from_civil(year, month as i64, day as i64) * 86_400
        + hour as i64 * 3600
        + minute as i64 * 60
        + second as i64;
    Some(secs * 1_000_000_000 + nano)
}

/// GPS time (weeks and ms of week since 1980-01-06) as UTC ns: GPS time runs ahead of UTC by
/// the leap seconds since 1980 (18 s since 2017; none announced since).
pub fn gps_week_ms_to_utc_ns(week: u32, ms_of_week: u32) -> i64 {
    const GPS_EPOCH_UNIX_S: i64 = 315_964_800;
    const LEAP_S: i64 = 18;
    (GPS_EPOCH_UNIX_S + week as i64 * 604_800 - LEAP_S) * 1_000_000_000
        + ms_of_week as i64 * 1_000_000
}

/// `YYYY-MM-DDTHH:MM:SS[.frac][Z]` (UTC; a space may replace the `T`) → ns since the epoch.
pub fn parse_utc(s: &str) -> Option<i128> {
    let s = s.strip_suffix('Z').unwrap_or(s);
    let (date, time) = s.split_once(['T', ' '])?;
    let mut d = date.split('-');
    let (y, mo, da) = (
        d.next()?.parse::<i64>().ok()?,
        d.next()?.parse::<i64>().ok()?,
        d.next()?.parse::<i64>().ok()?,
    );
    if d.next().is_some() || !(1..=12).contains(&mo) || !(1..=31).contains(&da) {
        return None;
    }
    let mut t = time.split(':');
    let (h, mi) = (
        t.next()?.parse::<i64>().ok()?,
        t.next()?.parse::<i64>().ok()?,
    );
    let sec: f64 = t.next().map_or(Some(0.0), |x| x.parse().ok())?;
    if t.next().is_some()
        || !(0..24).contains(&h)
        || !(0..60).contains(&mi)
        || !(0.0..61.0).contains(&sec)
    {
        return None;
    }
    let whole = days_from_civil(y, mo, da) * 86_400 + h * 3600 + mi * 60;
    Some(whole as i128 * 1_000_000_000 + (sec * 1e9).round() as i128)
}

/// ISO 8601 UTC text of ns since the epoch, to the ms (`2026-12-15T01:02:03.250Z`).
pub fn format_utc(unix_ns: i64) -> String {
    let secs = unix_ns.div_euclid(1_000_000_000);
    let ms = unix_ns.rem_euclid(1_000_000_000) / 1_000_000;
    let days = secs.div_euclid(86_400);
    let rem = secs.rem_euclid(86_400);
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let mo = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(mo <= 2);
    format!(
        "{y:04}-{mo:02}-{d:02}T{:02}:{:02}:{:02}.{ms:03}Z",
        rem / 3600,
        (rem / 60) % 60,
        rem % 60
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn utc_round_trips_and_matches_known_dates() {
        let ns = parse_utc("2026-12-14T18:42:40.250Z").unwrap();
        assert_eq!(format_utc(ns as i64), "2026-12-14T18:42:40.250Z");
        assert_eq!(parse_utc("1970-01-01T00:00:00Z"), Some(0));
        assert_eq!(
            parse_utc("2000-03-01 00:00:01"),
            Some(951_868_801_000_000_000)
        );
        assert!(parse_utc("2026-13-01T00:00:00Z").is_none());
        assert_eq!(format_utc(0), "1970-01-01T00:00:00.000Z");
        assert_eq!(days_from_civil(2000, 3, 1), 11_017);
        // 2026-12-15T01:02:03Z
        assert_eq!(
            utc_ns(2026, 12, 15, 1, 2, 3, 0),
            Some(1_797_296_523_000_000_000)
        );
        assert_eq!(utc_ns(2026, 13, 1, 0, 0, 0, 0), None);
        // GPS week 2396, 172 923 s into the week = 2025-12-09T00:01:45Z (leap 18 s).
        assert_eq!(
            format_utc(gps_week_ms_to_utc_ns(2396, 172_923_000)),
            "2025-12-09T00:01:45.000Z"
        );
    }
}
