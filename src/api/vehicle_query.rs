//! `GET /vehicles?state=&q=&sort=&limit=&cursor=`: which vehicles, in which order, a page at a
//! time. A page is cut by keyset: the cursor is the sort key of the page's last vehicle, so
//! that the next page starts after it however the fleet changed in between (a vehicle whose
//! key changed meanwhile may move across the cut, as on any live list).

use super::error::ApiError;
use crate::server::registry::VehicleHandle;
use crate::server::vehicle::VehicleState;
use std::sync::Arc;
use std::time::UNIX_EPOCH;

/// Vehicles a page at most.
pub const MAX_LIMIT: usize = 1000;
/// Milliseconds since the epoch fit in 44 bits until the year 2527; the state's rank sits
/// above them in a severity key.
const TIME_BITS: u32 = 44;
const TIME_MAX: u64 = (1 << TIME_BITS) - 1;

/// 1 + milliseconds since the epoch, 0 for never.
fn millis(t: Option<std::time::SystemTime>) -> u64 {
    t.and_then(|t| t.duration_since(UNIX_EPOCH).ok())
        .map_or(0, |d| (d.as_millis() as u64 + 1).min(TIME_MAX))
}

/// The order of a listing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum Sort {
    /// Fault, unisolated, stale, out of service, initializing, healthy; the latest to enter
    /// its state first within each, then by id.
    #[default]
    Severity,
    /// By id.
    Id,
    /// The longest silent first (never seen before any), by id among equals.
    LastSeen,
}

/// The filters and the page of `GET /vehicles` (for the description; the query is read by
/// [`ListQuery::parse`], which takes `state` more than once).
#[derive(utoipa::IntoParams)]
#[into_params(parameter_in = Query)]
#[allow(dead_code)]
pub struct ListParams {
    /// Only vehicles in these states (repeat for several).
    state: Option<Vec<VehicleState>>,
    /// Only ids that start with this.
    #[param(max_length = 64)]
    q: Option<String>,
    /// The order, `severity` by default.
    sort: Option<Sort>,
    /// Vehicles a page; every match when absent.
    #[param(minimum = 1, maximum = 1000)]
    limit: Option<usize>,
    /// `next_cursor` of the previous page.
    #[param(pattern = "^[0-9]{1,19}~[A-Za-z0-9_.-]{1,64}$")]
    cursor: Option<String>,
}

/// Where a page starts: after the vehicle of this key and id.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord)]
pub struct Cursor {
    key: u64,
    id: String,
}

impl Cursor {
    fn parse(s: &str) -> Option<Self> {
        let (key, id) = s.split_once('~')?;
        let digits = !key.is_empty() && key.len() <= 19 && key.bytes().all(|b| b.is_ascii_digit());
        if !digits || !crate::wire::VehicleId::is_valid(id) {
            return None;
        }
        Some(Self {
            key: key.parse().ok()?,
            id: id.to_string(),
        })
    }

    /// The cursor's text, `key~id`.
    pub fn text(&self) -> String {
        format!("{}~{}", self.key, self.id)
    }
}

/// A parsed listing query.
#[derive(Debug, Default)]
pub struct ListQuery {
    states: Vec<VehicleState>,
    prefix: Option<String>,
    sort: Sort,
    limit: Option<usize>,
    after: Option<Cursor>,
}

impl ListQuery {
    /// Reads the raw query string; an unknown or repeated parameter (other than `state`) is
    /// refused.
    pub fn parse(raw: Option<&str>) -> Result<Self, ApiError> {
        let mut q = Self::default();
        let mut seen: Vec<String> = Vec::new();
        let bad = |m: String| Err(ApiError::BadRequest(m));
        for (k, v) in form_urlencoded::parse(raw.unwrap_or("").as_bytes()) {
            if k != "state" {
                if seen.iter().any(|s| *s == k) {
                    return bad(format!("{k} is given more than once"));
                }
                seen.push(k.to_string());
            }
            match &*k {
                "state" => {
                    q.states
                        .push(v.parse().map_err(|e: crate::alarm::UnknownName| {
                            ApiError::BadRequest(e.to_string())
                        })?)
                }
                "q" if v.chars().count() > 64 => return bad("q is at most 64 characters".into()),
                "q" => q.prefix = Some(v.into_owned()),
                "sort" => {
                    // The spelling of the description: Sort's own serde names.
                    use serde::de::IntoDeserializer;
                    let de: serde::de::value::StrDeserializer<'_, serde::de::value::Error> =
                        v.as_ref().into_deserializer();
                    q.sort = match serde::Deserialize::deserialize(de) {
                        Ok(sort) => sort,
                        Err(_) => {
                            return bad(format!(
                                "sort must be one of severity, id, last_seen; got {v:?}"
                            ));
                        }
                    }
                }
                "limit" => match v.parse::<usize>() {
                    Ok(n) if (1..=MAX_LIMIT).contains(&n) => q.limit = Some(n),
                    _ => return bad(format!("limit must be 1 to {MAX_LIMIT}; got {v:?}")),
                },
                "cursor" => match Cursor::parse(&v) {
                    Some(c) => q.after = Some(c),
                    None => return bad(format!("invalid cursor {v:?}")),
                },
                _ => {
                    return bad(format!(
                        "unknown parameter {k:?}: the listing takes state, q, sort, limit and cursor"
                    ));
                }
            }
        }
        Ok(q)
    }

    /// The page of `fleet` this query asks for, the cursor of the next page, and how many
    /// vehicles match in all.
    pub fn page(
        &self,
        fleet: Vec<Arc<VehicleHandle>>,
    ) -> (Vec<Arc<VehicleHandle>>, Option<Cursor>, usize) {
        let mut keyed: Vec<(Cursor, Arc<VehicleHandle>)> = fleet
            .into_iter()
            .filter(|h| self.prefix.as_ref().is_none_or(|p| h.id.starts_with(p)))
            .filter_map(|h| {
                let (state, since, seen) =
                    h.with_status(|s| (s.state, s.state_since, s.last_seen_at));
                if !self.states.is_empty() && !self.states.contains(&state) {
                    return None;
                }
                let key = match self.sort {
                    // The latest change first: the time counts down within the state's rank.
                    Sort::Severity => {
                        (u64::from(state.severity()) << TIME_BITS) | (TIME_MAX - millis(since))
                    }
                    Sort::Id => 0,
                    Sort::LastSeen => millis(seen),
                };
                let id = h.id.clone();
                Some((Cursor { key, id }, h))
            })
            .collect();
        let total = keyed.len();
        keyed.sort_by(|a, b| a.0.cmp(&b.0));
        let start = match &self.after {
            Some(c) => keyed.partition_point(|(k, _)| k <= c),
            None => 0,
        };
        let end = self
            .limit
            .map_or(keyed.len(), |n| (start + n).min(keyed.len()));
        let next = (end < keyed.len() && end > start).then(|| keyed[end - 1].0.clone());
        let page = keyed.drain(start..end).map(|(_, h)| h).collect();
        (page, next, total)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err(raw: &str) -> String {
        match ListQuery::parse(Some(raw)) {
            Err(ApiError::BadRequest(m)) => m,
            other => panic!("{raw}: {other:?}"),
        }
    }

    #[test]
    fn the_query_takes_several_states_and_refuses_what_it_does_not_know() {
        let q = ListQuery::parse(Some("state=fault&state=stale&sort=id&limit=20&q=ugv")).unwrap();
        assert_eq!(q.states, [VehicleState::Fault, VehicleState::Stale]);
        assert_eq!(q.sort, Sort::Id);
        assert_eq!(q.limit, Some(20));
        assert_eq!(q.prefix.as_deref(), Some("ugv"));
        assert!(err("state=broken").contains("out_of_service"));
        assert!(err("limit=0").contains("1 to 1000"));
        assert!(err("limit=1001").contains("1 to 1000"));
        assert!(err("limit=1&limit=2").contains("more than once"));
        assert!(err("sort=speed").contains("severity"));
        assert!(err("cursor=12").contains("cursor"));
        assert!(err("cursor=1~a b").contains("cursor"));
        assert!(err("page=2").contains("unknown parameter"));
        let c = ListQuery::parse(Some("cursor=3~ugv-7"))
            .unwrap()
            .after
            .unwrap();
        assert_eq!(c.text(), "3~ugv-7");
        assert!(ListQuery::parse(None).unwrap().limit.is_none());
    }
}
