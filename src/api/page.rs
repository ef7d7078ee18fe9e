//! What the paged listings (`GET /alarms`, `/audit`, `/vehicles/{id}/friction`) share in
//! their queries: a `since` time, a `limit` and an id `cursor`, each refused with 400 naming
//! what is wrong.

use super::error::ApiError;
use crate::server::clock::parse_rfc3339_utc;
use std::time::SystemTime;

/// `since`, an RFC 3339 UTC time.
pub fn since(text: Option<&str>) -> Result<Option<SystemTime>, ApiError> {
    text.map(|s| {
        parse_rfc3339_utc(s).ok_or_else(|| {
            ApiError::BadRequest(format!(
                "since must be an RFC 3339 UTC time such as 2026-12-13T08:00:00Z; got {s:?}"
            ))
        })
    })
    .transpose()
}

/// `limit`, `default` when absent, 1 to `max`.
pub fn limit(given: Option<i64>, default: i64, max: i64) -> Result<i64, ApiError> {
    let limit = given.unwrap_or(default);
    if !(1..=max).contains(&limit) {
        return Err(ApiError::BadRequest(format!(
            "limit must be 1 to {max}; got {limit}"
        )));
    }
    Ok(limit)
}

/// `cursor`, the previous page's `next_cursor`: a number.
pub fn cursor(text: Option<&str>) -> Result<Option<i64>, ApiError> {
    text.map(|c| {
        c.parse::<i64>()
            .map_err(|_| ApiError::BadRequest(format!("invalid cursor {c:?}")))
    })
    .transpose()
}

/// The next page's cursor: the last item's key, when the page is full.
pub fn next<T>(items: &[T], limit: i64, key: impl Fn(&T) -> i64) -> Option<String> {
    (items.len() as i64 == limit)
        .then(|| items.last().map(|i| key(i).to_string()))
        .flatten()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_part_of_a_page_is_checked() {
        assert!(since(Some("2026-12-13T08:00:00Z")).unwrap().is_some());
        assert!(since(None).unwrap().is_none());
        assert!(matches!(
            since(Some("yesterday")),
            Err(ApiError::BadRequest(_))
        ));
        assert_eq!(limit(None, 50, 500).unwrap(), 50);
        assert!(limit(Some(0), 50, 500).is_err() && limit(Some(501), 50, 500).is_err());
        assert_eq!(cursor(Some("12")).unwrap(), Some(12));
        assert!(cursor(Some("12a")).is_err());
        assert_eq!(next(&[1, 2], 2, |i| *i), Some("2".into()));
        assert_eq!(next(&[1], 2, |i| *i), None);
    }
}
