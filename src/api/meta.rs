//! /healthz, /metrics and /openapi.json.

use super::AppState;
use crate::alarm::{AlarmStatus, EventKind, KindName, StatusFilter};
use crate::server::metrics::Gauges;
use axum::Json;
use axum::extract::State;
use axum::http::{StatusCode, header};
use axum::response::IntoResponse;
use serde_json::{Value, json};
use std::time::{Duration, Instant};

/// A database that does not answer within this is reported unreachable.
const PING_TIMEOUT: Duration = Duration::from_secs(2);

/// 200 while the database answers, 503 when it does not. Detection goes on without it (alarm
/// changes wait in the alarm log's queue and are retried), but nothing new is durable.
pub async fn healthz(State(state): State<AppState>) -> impl IntoResponse {
    let started = Instant::now();
    let ping = tokio::time::timeout(PING_TIMEOUT, state.store.ping()).await;
    let (reachable, error) = match ping {
        Ok(Ok(())) => (true, None),
        Ok(Err(e)) => {
            tracing::warn!("health check: the database did not answer: {e}");
            (false, Some("the database returned an error"))
        }
        Err(_) => (false, Some("the database did not answer in time")),
    };
    let mut database = json!({
        "backend": state.store.pool_status().backend.as_str(),
        "reachable": reachable,
        "latency_ms": started.elapsed().as_secs_f64() * 1e3,
    });
    if let Some(e) = error {
        database["error"] = json!(e);
    }
    let status = if reachable {
        StatusCode::OK
    } else {
        StatusCode::SERVICE_UNAVAILABLE
    };
    let body = json!({
        "status": if reachable { "ok" } else { "degraded" },
        "vehicles": state.fleet.len(),
        "database": database,
    });
    (status, Json(body))
}

/// Prometheus text. Readable without a token: it names no vehicle and no secret.
pub async fn metrics(State(state): State<AppState>) -> impl IntoResponse {
    (
        [(header::CONTENT_TYPE, "text/plain; version=0.0.4")],
        state.metrics.render(Gauges {
            vehicles: state.fleet.len(),
            ingest_connections: state.in_use(&state.ingest_permits),
            subscriber_connections: state.in_use(&state.subscriber_permits),
            pool: state.store.pool_status(),
            max_connections: state.connection_limit,
        }),
    )
}

pub async fn openapi() -> Json<Value> {
    Json(spec())
}

fn problem_responses(codes: &[&str]) -> Value {
    let mut m = serde_json::Map::new();
    for c in codes {
        m.insert(
            c.to_string(),
            json!({"description": "problem", "content": {"application/problem+json": {"schema": {"$ref": "#/components/schemas/Problem"}}}}),
        );
    }
    Value::Object(m)
}

fn op(summary: &str, ok: (&str, &str), errors: &[&str], extra: Value) -> Value {
    let mut responses = problem_responses(errors);
    responses[ok.0] = json!({"description": ok.1});
    let mut o = json!({"summary": summary});
    if let Value::Object(m) = extra {
        for (k, v) in m {
            // More responses add to the problem responses; they never replace them.
            if let ("responses", Value::Object(more)) = (k.as_str(), &v) {
                for (code, r) in more {
                    responses[code] = r.clone();
                }
            } else {
                o[k] = v;
            }
        }
    }
    o["responses"] = responses;
    o
}

fn id_param(name: &str, kind: &str) -> Value {
    let schema = match kind {
        // Alarm ids are positive 64-bit integers.
        "integer" => {
            json!({"type": "integer", "format": "int64", "minimum": 1, "maximum": i64::MAX})
        }
        // Vehicle ids: see `vehicles::valid_id`.
        _ => json!({"type": "string", "pattern": "^[A-Za-z0-9_.-]{1,64}$"}),
    };
    json!({"name": name, "in": "path", "required": true, "schema": schema})
}

fn query(name: &str, kind: &str, desc: &str) -> Value {
    json!({"name": name, "in": "query", "required": false, "schema": {"type": kind}, "description": desc})
}

/// A query parameter that takes one of a closed set of names.
fn query_enum(name: &str, names: &[&str], desc: &str) -> Value {
    json!({"name": name, "in": "query", "required": false, "schema": {"type": "string", "enum": names}, "description": desc})
}

/// The OpenAPI 3.1 description of every endpoint.
pub fn spec() -> Value {
    let sample = json!({
        "type": "object", "required": ["t", "y", "tau"], "additionalProperties": false,
        "properties": {
            "t": {"type": "number", "description": "vehicle time, s"},
            "y": {"type": "array", "items": {"type": "number"}, "minItems": 4, "maxItems": 4, "description": "[x m, y m, theta rad, theta_dot rad/s]"},
            "tau": {"type": "array", "items": {"type": "number"}, "minItems": 4, "maxItems": 4, "description": "commanded wheel torques, N·m: the command at t, or the mean over the interval since the previous sample when the vehicle is registered with torque = interval_mean"}
        }
    });
    let body = |schema: Value| json!({"required": true, "content": {"application/json": {"schema": schema}}});
    json!({
        "openapi": "3.1.0",
        "info": {"title": "ugv-fdi", "version": env!("CARGO_PKG_VERSION"),
                 "description": "Actuator fault detection and isolation for mecanum-wheel UGV fleets. Operator endpoints take `Authorization: Bearer <admin token>`; ingest endpoints take the vehicle's device token. WebSocket endpoints also accept `?access_token=` from a same-origin browser."},
        "components": {
            "securitySchemes": {"bearer": {"type": "http", "scheme": "bearer"}},
            "schemas": {
                "Problem": {"type": "object", "properties": {"type": {"type": "string"}, "title": {"type": "string"}, "status": {"type": "integer"}, "detail": {"type": "string"}}},
                "Sample": sample,
                "VehicleConfig": {"type": "object", "properties": {
                    "params": {"type": "object", "properties": {"mass": {"type": "number"}, "inertia": {"type": "number"}, "wheel_radius": {"type": "number"}, "half_width": {"type": "number"}, "half_length": {"type": "number"}}},
                    "friction": {"oneOf": [{"type": "number"}, {"const": "auto"}]},
                    "detector": {"type": "object", "description": "DetectorConfig: poles, thresholds, threshold_model, holds, residual_filter, gap_limit, ..."},
                    "noise": {"type": "object", "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "theta": {"type": "number"}, "theta_dot": {"type": "number"}}},
                    "torque": {"enum": ["point", "interval_mean"], "description": "what the samples' tau are: the command at each sample's time (point, the default), or the mean command over the interval the sample closes (interval_mean: for robots that control faster than they stream, e.g. 100 Hz control, 10-50 Hz telemetry). Applies to JSON and binary samples alike."}
                }},
                "Alarm": {"type": "object", "properties": {
                    "id": {"type": "integer"}, "seq": {"type": "integer"}, "vehicle": {"type": "string"},
                    "kind": {"enum": KindName::NAMES}, "actuator": {"type": ["integer", "null"]},
                    "status": {"enum": AlarmStatus::NAMES},
                    "raised_t": {"type": ["number", "null"]}, "raised_at": {"type": "string"}, "cleared_t": {"type": ["number", "null"]},
                    "cleared_at": {"type": ["string", "null"]}, "acked_at": {"type": ["string", "null"]}, "acked_by": {"type": ["string", "null"]},
                    "comment": {"type": ["string", "null"]}, "residuals": {"type": ["array", "null"]}, "thresholds": {"type": ["array", "null"]}
                }},
                "BatchResult": {"type": "object", "properties": {"accepted": {"type": "integer"}, "last_t": {"type": ["number", "null"]}, "rejected_count": {"type": "integer", "description": "every sample refused; rejected lists the first 100"},
                    "rejected": {"type": "array", "items": {"type": "object", "properties": {"index": {"type": "integer"}, "t": {"type": ["number", "null"]}, "reason": {"type": "string"}}}}}}
            }
        },
        "security": [{"bearer": []}],
        "paths": {
            "/api/v1/vehicles": {"get": op("List vehicles with live status", ("200", "{items: [status]}"), &["401", "403"], json!({}))},
            "/api/v1/vehicles/{id}": {
                "parameters": [id_param("id", "string")],
                "put": op("Register (201, returns the device token once) or update (200) a vehicle", ("200", "updated"), &["400", "401", "403", "413"],
                          json!({"requestBody": {"required": false, "description": "every field optional; no body registers with the defaults", "content": {"application/json": {"schema": {"$ref": "#/components/schemas/VehicleConfig"}}}}, "responses": {"201": {"description": "created: {id, token, ...status}"}}})),
                "get": op("A vehicle's live status: state, isolated actuator, residuals, thresholds, friction, last sample, counts", ("200", "status"), &["401", "403", "404"], json!({})),
                "delete": op("Delete a vehicle", ("204", "deleted"), &["401", "403", "404"], json!({}))
            },
            "/api/v1/vehicles/{id}/samples": {"post": op("Post a batch of samples (JSON array or NDJSON); device token", ("200", "BatchResult"), &["400", "401", "403", "404", "413"],
                json!({"parameters": [id_param("id", "string")], "requestBody": body(json!({"type": "array", "items": {"$ref": "#/components/schemas/Sample"}}))}))},
            "/api/v1/vehicles/{id}/stream": {"get": op("Vehicle sample stream (WebSocket). Text frames: a sample or an array; binary frames: 72-byte records of 9 little-endian f64 (t, x, y, theta, theta_dot, tau1..tau4). Server sends hello {last_t} then an ack {last_t, accepted, rejected} per frame. Close codes 1007 invalid frame, 1009 too big, 1008 deleted, 1001 shutdown.", ("101", "switching protocols"), &["401", "403", "404", "426", "503"],
                json!({"parameters": [id_param("id", "string"), query("access_token", "string", "device token for clients that cannot set headers")]}))},
            "/api/v1/alarms": {"get": op("Alarm history, newest first, cursor pagination: {items, next_cursor}", ("200", "page"), &["400", "401", "403"],
                json!({"parameters": [query("vehicle", "string", ""), query_enum("status", StatusFilter::NAMES, "one status, or ACTIVE / CLEARED for both of a kind"), query_enum("kind", KindName::NAMES, "every actuator of actuator_fault, or one kind"), json!({"name": "since", "in": "query", "required": false, "schema": {"type": "string", "format": "date-time", "pattern": "^[0-9]{4}-[0-9]{2}-[0-9]{2}T[0-9]{2}:[0-9]{2}:[0-9]{2}(\\.[0-9]{1,9})?(Z|\\+00:00)$"}, "description": "raised at or after (RFC 3339 UTC)"}), json!({"name": "limit", "in": "query", "required": false, "schema": {"type": "integer", "minimum": 1, "maximum": 500}, "description": "default 50"}), json!({"name": "cursor", "in": "query", "required": false, "schema": {"type": "string", "pattern": "^[0-9]+$"}, "description": "next_cursor of the previous page"})]}))},
            "/api/v1/alarms/{id}/ack": {"post": op("Acknowledge an alarm (once: a second acknowledgement is 409 and the first stands)", ("200", "the alarm"), &["400", "401", "403", "404", "409"],
                json!({"parameters": [id_param("id", "integer")], "requestBody": body(json!({"type": "object", "required": ["by"], "additionalProperties": false, "properties": {"by": {"type": "string", "minLength": 1, "maxLength": 200, "pattern": "\\S"}, "comment": {"type": ["string", "null"], "maxLength": 2000}}}))}))},
            "/api/v1/alarms/stream": {"get": op(&format!("Live alarm events (WebSocket): hello {{last_seq}}, then {{type: alarm, seq, event ({}), alarm}}; since_seq replays from the store first; {{type: resync}} after falling behind", EventKind::NAMES.join(" | ")), ("101", "switching protocols"), &["400", "401", "403", "426", "503"],
                json!({"parameters": [query("since_seq", "integer", "replay events after this seq"), query("access_token", "string", "operator token for browsers (same origin only)")]}))},
            "/healthz": {"get": op("Health: the server and its database", ("200", "{status: ok, vehicles, database: {backend, reachable, latency_ms}}; 503 with status degraded when the database does not answer"), &[], json!({"security": []}))},
            "/metrics": {"get": op("Prometheus metrics", ("200", "text/plain"), &[], json!({"security": []}))},
            "/openapi.json": {"get": op("This document", ("200", "OpenAPI JSON"), &[], json!({"security": []}))}
        }
    })
}
