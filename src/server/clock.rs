//! Server wall-clock time as RFC 3339 UTC text with millisecond precision
//! (`2026-12-13T08:16:09.123Z`): it sorts lexicographically, which the alarm queries rely on.

use std::time::{SystemTime, UNIX_EPOCH};

pub fn now_rfc3339() -> String {
    format_system_time(SystemTime::now())
}

/// Milliseconds since the Unix epoch now: how the store keeps the times of tokens and the audit.
pub fn now_unix_millis() -> i64 {
    unix_millis(SystemTime::now())
}

/// Milliseconds since the Unix epoch, negative before it (a `since` of year 605 is valid, and
/// before everything).
pub fn unix_millis(t: SystemTime) -> i64 {
    match t.duration_since(UNIX_EPOCH) {
        Ok(d) => i64::try_from(d.as_millis()).unwrap_or(i64::MAX),
        Err(e) => i64::try_from(e.duration().as_millis()).map_or(i64::MIN, |ms| -ms),
    }
}

/// A server time as RFC 3339 text.
pub fn format_system_time(t: SystemTime) -> String {
    let d = t.duration_since(UNIX_EPOCH).unwrap_or_default();
    format_unix_millis(d.as_millis() as i64)
}

/// Serializes a server time kept as a `SystemTime` (cheap to take on every frame) as the RFC
/// 3339 text of [`format_system_time`], when it is read.
pub fn serialize_rfc3339<S: serde::Serializer>(
    t: &Option<SystemTime>,
    s: S,
) -> Result<S::Ok, S::Error> {
    match t {
        Some(t) => s.serialize_str(&format_system_time(*t)),
        None => s.serialize_none(),
    }
}

/// Formats milliseconds since the Unix epoch (civil-from-days, proleptic Gregorian).
pub fn format_unix_millis(ms: i64) -> String {
    let secs = ms.div_euclid(1000);
    let milli = ms.rem_euclid(1000);
    let days = secs.div_euclid(86_400);
    let rem = secs.rem_euclid(86_400);
    let (h, m, s) = (rem / 3600, rem % 3600 / 60, rem % 60);
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!("{year:04}-{month:02}-{day:02}T{h:02}:{m:02}:{s:02}.{milli:03}Z")
}

/// Accepts what [`format_unix_millis`] produces and the same without fraction or with `+00:00`.
pub fn is_rfc3339_utc(text: &str) -> bool {
    parse_rfc3339_utc(text).is_some()
}

/// The instant of an RFC 3339 UTC text that [`is_rfc3339_utc`] accepts, to the millisecond
/// (a leap second is the second before it).
pub fn parse_rfc3339_utc(text: &str) -> Option<SystemTime> {
    let b = text.as_bytes();
    let number = |r: std::ops::Range<usize>| -> Option<u32> {
        let d = b.get(r)?;
        d.iter()
            .all(u8::is_ascii_digit)
            .then(|| d.iter().fold(0, |n, c| n * 10 + u32::from(c - b'0')))
    };
    let sep = [(4, b'-'), (7, b'-'), (10, b'T'), (13, b':'), (16, b':')];
    if !sep.iter().all(|&(i, c)| b.get(i) == Some(&c)) {
        return None;
    }
    let (year, month, day) = (number(0..4)?, number(5..7)?, number(8..10)?);
    let (hour, minute, second) = (number(11..13)?, number(14..16)?, number(17..19)?);
    let leap = year % 4 == 0 && (year % 100 != 0 || year % 400 == 0);
    let days = match month {
        1 | 3 | 5 | 7 | 8 | 10 | 12 => 31,
        4 | 6 | 9 | 11 => 30,
        2 if leap => 29,
        2 => 28,
        _ => return None,
    };
    // Seconds up to 60: RFC 3339 allows a leap second.
    if !(1..=days).contains(&day) || hour > 23 || minute > 59 || second > 60 {
        return None;
    }
    let rest = &text[19..];
    let (millis, rest) = match rest.strip_prefix('.') {
        Some(f) => {
            let digits = f.bytes().take_while(u8::is_ascii_digit).count();
            if !(1..=9).contains(&digits) {
                return None;
            }
            let ms = f
                .bytes()
                .take(digits)
                .chain(std::iter::repeat(b'0'))
                .take(3);
            let ms = ms.fold(0u64, |n, c| n * 10 + u64::from(c - b'0'));
            (ms, &f[digits..])
        }
        None => (0, rest),
    };
    if rest != "Z" && rest != "+00:00" {
        return None;
    }
    // Days from civil (proleptic Gregorian), the inverse of `format_unix_millis`.
    let (y, m) = (i64::from(year) - i64::from(month <= 2), i64::from(month));
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let mp = (m + 9) % 12;
    let doy = (153 * mp + 2) / 5 + i64::from(day) - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    let days = era * 146_097 + doe - 719_468;
    let secs = days * 86_400 + i64::from(hour * 3600 + minute * 60 + second.min(59));
    let ms = i128::from(secs) * 1000 + i128::from(millis);
    let magnitude = std::time::Duration::from_millis(u64::try_from(ms.unsigned_abs()).ok()?);
    // Years before 1970 are times too (the alarm filters take any RFC 3339 UTC time).
    if ms >= 0 {
        UNIX_EPOCH.checked_add(magnitude)
    } else {
        UNIX_EPOCH.checked_sub(magnitude)
    }
}

/// Reads what [`serialize_rfc3339`] wrote.
pub fn deserialize_rfc3339<'de, D: serde::Deserializer<'de>>(
    d: D,
) -> Result<Option<SystemTime>, D::Error> {
    let text: Option<String> = serde::Deserialize::deserialize(d)?;
    text.map(|t| {
        parse_rfc3339_utc(&t)
            .ok_or_else(|| serde::de::Error::custom(format!("not an RFC 3339 UTC time: {t:?}")))
    })
    .transpose()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_instants() {
        assert_eq!(format_unix_millis(0), "1970-01-01T00:00:00.000Z");
        assert_eq!(
            format_unix_millis(951_782_400_123),
            "2000-02-29T00:00:00.123Z"
        );
        assert_eq!(
            format_unix_millis(1_797_146_169_000),
            "2026-12-13T07:16:09.000Z"
        );
        assert!(is_rfc3339_utc("2026-12-13T08:16:09Z"));
        assert!(is_rfc3339_utc(&now_rfc3339()));
        assert!(!is_rfc3339_utc("yesterday"));
        assert!(is_rfc3339_utc("2024-02-29T23:59:60.5+00:00"));
        for ms in [0, 951_782_400_123, 1_797_146_169_000, 1_797_146_169_999] {
            let back = parse_rfc3339_utc(&format_unix_millis(ms)).unwrap();
            assert_eq!(
                back,
                UNIX_EPOCH + std::time::Duration::from_millis(ms as u64)
            );
        }
        assert!(is_rfc3339_utc("0605-11-02T02:31:40Z"));
        assert!(is_rfc3339_utc("0000-01-01T00:00:00Z"));
        let before = UNIX_EPOCH - std::time::Duration::from_millis(1500);
        assert_eq!(parse_rfc3339_utc("1969-12-31T23:59:58.500Z"), Some(before));
        let t = parse_rfc3339_utc("2026-12-13T07:16:09.5+00:00").unwrap();
        assert_eq!(
            t,
            UNIX_EPOCH + std::time::Duration::from_millis(1_797_146_169_500)
        );
        for impossible in [
            "2026-13-45T99:99:99Z",
            "2026-00-10T00:00:00Z",
            "2026-02-29T00:00:00Z",
            "2026-04-31T00:00:00Z",
            "2026-12-13T24:00:00Z",
            "2026-12-13T08:60:00Z",
            "2026-12-13T08:16:61Z",
            "2026-12-13T08:16:09garbageZ",
            "2026-12-13T08:16:09.Z",
            "2026-12-13T08:16:09+01:00",
            "2026-12-13T08:16:09",
            "2026-12-13T08:16:09.1234567890Z",
        ] {
            assert!(!is_rfc3339_utc(impossible), "{impossible}");
        }
    }

    #[test]
    fn times_before_the_epoch_are_negative_milliseconds() {
        let t = |s| parse_rfc3339_utc(s).map(unix_millis).unwrap();
        assert_eq!(t("1970-01-01T00:00:01.5Z"), 1500);
        assert_eq!(t("1969-12-31T23:59:59Z"), -1000);
        // The case schemathesis found: a valid date-time of the year 605.
        assert!(t("0605-11-02T02:31:40Z") < -40_000_000_000_000);
        assert_eq!(
            unix_millis(UNIX_EPOCH + std::time::Duration::from_millis(7)),
            7
        );
    }
}
