//! `POST /silences`, `GET /silences`, `DELETE /silences/{id}`: alarms a silence covers are
//! stored, streamed and shown with `silenced_by`, and reach no webhook or Alertmanager until
//! it ends ([`crate::server::silences`]).

use super::AppState;
use super::error::ApiError;
use super::extract::{JsonObject, Operator, Viewer};
use crate::alarm::{AlarmKind, KindName};
use crate::server::access::{Scope, now_ms};
use crate::server::clock::{format_unix_millis, parse_rfc3339_utc, unix_millis};
use crate::server::silences::{SilenceRow, VehiclePattern};
use axum::Json;
use axum::extract::rejection::PathRejection;
use axum::extract::{Path, State};
use axum::http::StatusCode;
use serde::{Deserialize, Serialize};

/// A silence at most this long: a longer one is a retirement (`PUT /vehicles/{id}/service`).
const MAX_DAYS: i64 = 90;

/// A new silence.
#[derive(Debug, Deserialize, utoipa::ToSchema)]
#[serde(deny_unknown_fields)]
pub struct NewSilence {
    /// The vehicles: an id, a prefix ending in `*` (`site-a-*`), or `*` for every vehicle.
    #[schema(pattern = "^([A-Za-z0-9_.-]{1,64}\\*?|\\*)$")]
    pub vehicle: String,
    /// One kind of alarm; every kind when absent.
    #[schema(value_type = Option<KindName>, required = false)]
    pub kind: Option<String>,
    /// One actuator, 1 to 4 (of actuator faults); every actuator when absent.
    #[schema(minimum = 1, maximum = 4, required = false)]
    pub actuator: Option<u8>,
    /// From when (RFC 3339 UTC); now when absent.
    #[schema(format = DateTime, required = false, pattern = "^[0-9]{4}-[0-9]{2}-[0-9]{2}T[0-9]{2}:[0-9]{2}:[0-9]{2}(\\.[0-9]{1,9})?(Z|\\+00:00)$")]
    pub starts_at: Option<String>,
    /// Until when (RFC 3339 UTC): after the start and in the future, at most 90 days on.
    #[schema(format = DateTime, pattern = "^[0-9]{4}-[0-9]{2}-[0-9]{2}T[0-9]{2}:[0-9]{2}:[0-9]{2}(\\.[0-9]{1,9})?(Z|\\+00:00)$")]
    pub ends_at: String,
    /// Why: 1 to 2000 characters.
    #[schema(min_length = 1, max_length = 2000, pattern = "\\S")]
    pub comment: String,
}

/// A silence.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct Silence {
    /// Its id (`DELETE /silences/{id}`).
    pub id: i64,
    /// The vehicles it covers.
    pub vehicle: String,
    /// The kind it covers; null for every kind.
    #[schema(value_type = Option<KindName>)]
    pub kind: Option<KindName>,
    /// The actuator it covers; null for every actuator.
    pub actuator: Option<u8>,
    /// From when.
    pub starts_at: String,
    /// Until when (its end, or when it was ended early).
    pub ends_at: String,
    /// Why.
    pub comment: String,
    /// Who made it.
    pub created_by: String,
    /// When.
    pub created_at: String,
}

impl From<&SilenceRow> for Silence {
    fn from(s: &SilenceRow) -> Self {
        Silence {
            id: s.id,
            vehicle: s.vehicles.as_str().into(),
            kind: s.kind,
            actuator: s.actuator,
            starts_at: format_unix_millis(s.starts_ms),
            ends_at: format_unix_millis(s.until_ms()),
            comment: s.comment.clone(),
            created_by: s.created_by.clone(),
            created_at: format_unix_millis(s.created_ms),
        }
    }
}

/// `GET /silences`.
#[derive(Debug, Serialize, utoipa::ToSchema)]
pub struct SilenceList {
    /// The silences not yet over (in force, or to come), by id.
    pub items: Vec<Silence>,
}

/// `{id}` of a silence.
#[derive(Deserialize, utoipa::IntoParams)]
#[into_params(parameter_in = Path)]
pub struct SilencePath {
    /// The silence's id.
    #[param(minimum = 1)]
    pub id: i64,
}

fn time(field: &str, text: &str) -> Result<i64, ApiError> {
    parse_rfc3339_utc(text).map(unix_millis).ok_or_else(|| {
        ApiError::BadRequest(format!(
            "{field} must be an RFC 3339 UTC time such as 2027-01-01T00:00:00Z; got {text:?}"
        ))
    })
}

/// The row of a valid request by `by` within `scope`, or what is wrong with it.
fn validate(s: NewSilence, by: &str, scope: &Scope, now: i64) -> Result<SilenceRow, ApiError> {
    let vehicles = VehiclePattern::parse(&s.vehicle).ok_or_else(|| {
        ApiError::BadRequest(format!(
            "vehicle must be an id, a prefix ending in `*`, or `*`; got {:?}",
            s.vehicle
        ))
    })?;
    if let Some(p) = scope.as_prefix()
        && !vehicles.within(p)
    {
        return Err(ApiError::Forbidden(format!(
            "a token limited to {p:?} silences only vehicles that start with {p:?}"
        )));
    }
    let kind = s
        .kind
        .as_deref()
        .map(str::parse::<KindName>)
        .transpose()
        .map_err(|e| ApiError::BadRequest(e.to_string()))?;
    if let Some(j) = s.actuator {
        AlarmKind::from_parts(KindName::ActuatorFault, Some(i64::from(j)))
            .map_err(|e| ApiError::BadRequest(format!("actuator: {e}")))?;
        if kind.is_some_and(|k| k != KindName::ActuatorFault) {
            return Err(ApiError::BadRequest(
                "an actuator is silenced only with kind actuator_fault".into(),
            ));
        }
    }
    let starts_ms = s
        .starts_at
        .as_deref()
        .map(|t| time("starts_at", t))
        .transpose()?;
    let starts_ms = starts_ms.unwrap_or(now);
    let ends_ms = time("ends_at", &s.ends_at)?;
    if ends_ms <= starts_ms.max(now) {
        return Err(ApiError::BadRequest(
            "ends_at must be after starts_at and in the future".into(),
        ));
    }
    if ends_ms - starts_ms > MAX_DAYS * 86_400_000 {
        return Err(ApiError::BadRequest(format!(
            "a silence lasts at most {MAX_DAYS} days; a vehicle out for longer is retired"
        )));
    }
    if s.comment.trim().is_empty() || s.comment.chars().count() > 2000 {
        return Err(ApiError::BadRequest(
            "comment must be 1 to 2000 characters, not all spaces".into(),
        ));
    }
    Ok(SilenceRow {
        id: 0,
        vehicles,
        kind: kind.or(s.actuator.map(|_| KindName::ActuatorFault)),
        actuator: s.actuator,
        starts_ms,
        ends_ms,
        comment: s.comment,
        created_by: by.into(),
        created_ms: now,
        ended_ms: None,
    })
}

/// Silence alarms for a while (201): they are still detected, stored, streamed and shown,
/// with `silenced_by`, but sent to no webhook or Alertmanager until the silence ends.
#[utoipa::path(
    post,
    path = "/silences",
    operation_id = "create_silence",
    tag = "alarms",
    request_body = NewSilence,
    extensions(("x-role" = json!("operator"))),
    responses(
        (status = 201, description = "made", body = Silence),
        (status = 400, description = "an invalid vehicle, kind, actuator, time or comment"),
        (status = 403, description = "vehicles beyond the token's scope"),
        (status = 413, description = "body over the size limit"),
    )
)]
pub async fn create(
    State(state): State<AppState>,
    operator: Operator,
    body: Result<JsonObject<NewSilence>, ApiError>,
) -> Result<(StatusCode, Json<Silence>), ApiError> {
    let JsonObject(body) = body?;
    let caller = &operator.caller;
    let row = validate(body, &caller.name, &caller.scope, now_ms())?;
    let detail = serde_json::to_value(Silence::from(&row)).ok();
    let row = state.silences.create(row, &operator.audit(detail)).await?;
    Ok((StatusCode::CREATED, Json(Silence::from(&row))))
}

/// The silences not yet over: in force, or to come.
#[utoipa::path(
    get,
    path = "/silences",
    operation_id = "list_silences",
    tag = "alarms",
    extensions(("x-role" = json!("viewer"))),
    responses(
        (status = 200, description = "the silences", body = SilenceList),
    )
)]
pub async fn list(State(state): State<AppState>, viewer: Viewer) -> Json<SilenceList> {
    let scope = &viewer.caller.scope;
    let items = state
        .silences
        .current(now_ms())
        .iter()
        .filter(|s| scope.as_prefix().is_none_or(|p| s.vehicles.within(p)))
        .map(Silence::from)
        .collect();
    Json(SilenceList { items })
}

/// End a silence now (204): the alarms it held that are still active are notified at once.
#[utoipa::path(
    delete,
    path = "/silences/{id}",
    operation_id = "end_silence",
    tag = "alarms",
    params(SilencePath),
    extensions(("x-role" = json!("operator"))),
    responses(
        (status = 204, description = "ended"),
        (status = 400, description = "an invalid id"),
        (status = 404, description = "no silence of that id that is not over"),
    )
)]
pub async fn end(
    State(state): State<AppState>,
    operator: Operator,
    path: Result<Path<SilencePath>, PathRejection>,
) -> Result<StatusCode, ApiError> {
    let Path(SilencePath { id }) = path?;
    let gone = || ApiError::NotFound(format!("no silence {id} that is not over"));
    let scope = &operator.caller.scope;
    let current = state.silences.current(now_ms());
    let s = current.iter().find(|s| s.id == id).ok_or_else(gone)?;
    if scope.as_prefix().is_some_and(|p| !s.vehicles.within(p)) {
        return Err(gone());
    }
    let detail = serde_json::json!({"vehicle": s.vehicles.as_str()});
    if !state
        .silences
        .end(id, &operator.audit(Some(detail)))
        .await?
    {
        return Err(gone());
    }
    Ok(StatusCode::NO_CONTENT)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn new(vehicle: &str, kind: Option<&str>, actuator: Option<u8>, ends: &str) -> NewSilence {
        NewSilence {
            vehicle: vehicle.into(),
            kind: kind.map(Into::into),
            actuator,
            starts_at: None,
            ends_at: ends.into(),
            comment: "on the bench".into(),
        }
    }

    const NOW: i64 = 1_798_156_800_000; // 2026-12-25T00:00:00Z
    const LATER: &str = "2026-12-25T02:00:00Z";

    #[test]
    fn a_silence_request_is_checked_field_by_field() {
        let all = Scope::all();
        let ok = validate(new("ugv*", None, Some(2), LATER), "alice", &all, NOW).unwrap();
        assert_eq!(
            ok.kind,
            Some(KindName::ActuatorFault),
            "an actuator is a fault's"
        );
        assert_eq!((ok.starts_ms, ok.ends_ms - ok.starts_ms), (NOW, 7_200_000));
        let bad = [
            new("a b", None, None, LATER),
            new("ugv1", Some("flat_tyre"), None, LATER),
            new("ugv1", None, Some(5), LATER),
            new("ugv1", Some("stale"), Some(1), LATER),
            new("ugv1", None, None, "2026-12-24T00:00:00Z"),
            new("ugv1", None, None, "2027-06-01T00:00:00Z"),
            new("ugv1", None, None, "soon"),
        ];
        for b in bad {
            let what = format!("{b:?}");
            assert!(
                matches!(
                    validate(b, "alice", &all, NOW),
                    Err(ApiError::BadRequest(_))
                ),
                "{what}"
            );
        }
        let blank = NewSilence {
            comment: "  ".into(),
            ..new("ugv1", None, None, LATER)
        };
        assert!(validate(blank, "alice", &all, NOW).is_err());
    }

    #[test]
    fn a_scoped_operator_silences_only_its_vehicles() {
        let site = Scope::prefix(Some("site-a-".into()));
        assert!(validate(new("site-a-7", None, None, LATER), "a", &site, NOW).is_ok());
        assert!(validate(new("site-a-*", None, None, LATER), "a", &site, NOW).is_ok());
        for wider in ["*", "site-*", "site-b-1"] {
            let r = validate(new(wider, None, None, LATER), "a", &site, NOW);
            assert!(matches!(r, Err(ApiError::Forbidden(_))), "{wider}");
        }
    }
}
