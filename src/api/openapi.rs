//! The OpenAPI 3.1 description, generated rather than written: the paths from each handler's
//! `#[utoipa::path]`, registered with its route by [`super::routes`], so that no route goes
//! undocumented; the schemas from the types the handlers take and return; every number's range
//! from the [`Ranged`] table that validation reads. Every error answer is problem+json.

use super::error::Problem;
use super::vehicle_query::Sort;
use crate::alarm::{KindName, StatusFilter};
use crate::detector::POSITION_BOUND;
use crate::detector::friction::FrictionConfig;
use crate::detector::{DetectorConfig, Holds, ObserverPoles, SampleLimits, ThresholdModel};
use crate::dynamics::NoiseModel;
use crate::parameters::{Range, Ranged};
use crate::server::vehicle::VehicleState;
use crate::wire::{BodyParams, MAX_REFERENCE_POINTS};
use serde_json::{Value, json};
use std::sync::OnceLock;
use utoipa::{OpenApi, ToSchema};

#[derive(OpenApi)]
#[openapi(
    info(
        title = "ugv-fdi",
        description = "Actuator fault detection and isolation for fleets of four-mecanum-wheel UGVs. \
            Operator endpoints take `Authorization: Bearer <token>`: a named token (`POST /tokens`) \
            or the bootstrap admin token, and each needs the role its description names (viewer, \
            operator or admin); a token limited to some vehicles sees no other (404). A vehicle's \
            ingest endpoints take its device token. WebSocket endpoints also take `?access_token=` from a browser on the \
            server's own origin. Every error is application/problem+json."
    ),
    security(("operator" = [])),
    components(schemas(Problem, KindName, StatusFilter, Sort, VehicleState)),
    tags(
        (name = "vehicles", description = "registration and live status"),
        (name = "ingest", description = "samples from a vehicle (its device token)"),
        (name = "alarms", description = "the alarm history, acknowledgement and the live alarm stream"),
        (name = "fleet", description = "the operator's view of the whole fleet: the summary and the live fleet stream"),
        (name = "access", description = "named operator tokens and the audit trail"),
        (name = "meta", description = "health, metrics and this document"),
    )
)]
pub struct ApiDoc;

/// The description, as served.
pub fn json() -> &'static str {
    static JSON: OnceLock<String> = OnceLock::new();
    JSON.get_or_init(|| spec().to_string())
}

/// Where `value` holds an array that the description of `schema` (a component's name) says
/// is not one: serde reads a struct from an array of its fields, in order, and a struct whose
/// fields all have defaults from an empty one, which the description does not admit.
pub fn misplaced_array(schema: &str, value: &Value) -> Option<String> {
    static SPEC: OnceLock<Value> = OnceLock::new();
    let spec = SPEC.get_or_init(spec);
    let root = &spec["components"]["schemas"][schema];
    walk(
        &spec["components"]["schemas"],
        root,
        value,
        &mut String::new(),
    )
}

fn walk(schemas: &Value, schema: &Value, value: &Value, at: &mut String) -> Option<String> {
    if let Some(name) = schema["$ref"].as_str() {
        let name = name.rsplit('/').next().unwrap_or_default();
        return walk(schemas, &schemas[name], value, at);
    }
    if let Some(alternatives) = schema["oneOf"].as_array().or(schema["anyOf"].as_array()) {
        // An optional field is `oneOf: [T, null]`: a null is that, anything else is T.
        if value.is_null() {
            return None;
        }
        let not_null = alternatives.iter().find(|a| a["type"] != "null")?;
        return walk(schemas, not_null, value, at);
    }
    let types: Vec<&str> = match &schema["type"] {
        Value::String(t) => vec![t.as_str()],
        Value::Array(ts) => ts.iter().filter_map(Value::as_str).collect(),
        _ => Vec::new(),
    };
    match value {
        Value::Array(items) => {
            if !types.is_empty() && !types.contains(&"array") {
                return Some(if at.is_empty() {
                    "the body".into()
                } else {
                    at.clone()
                });
            }
            for (i, item) in items.iter().enumerate() {
                let len = at.len();
                at.push_str(&format!("[{i}]"));
                let found = walk(schemas, &schema["items"], item, at);
                at.truncate(len);
                if found.is_some() {
                    return found;
                }
            }
            None
        }
        Value::Object(fields) => {
            for (k, v) in fields {
                let len = at.len();
                if !at.is_empty() {
                    at.push('.');
                }
                at.push_str(k);
                let found = walk(schemas, &schema["properties"][k], v, at);
                at.truncate(len);
                if found.is_some() {
                    return found;
                }
            }
            None
        }
        _ => None,
    }
}

/// The description: what the routes generated, completed with the security schemes, the
/// problem+json of every error and the ranges.
pub fn spec() -> Value {
    let (_, doc) = super::routes().split_for_parts();
    let mut spec = serde_json::to_value(doc).unwrap_or_default();
    let bearer = |who: &str| json!({"type": "http", "scheme": "bearer", "description": who});
    spec["components"]["securitySchemes"] = json!({
        "operator": bearer("a named token (`POST /tokens`), or the bootstrap admin token (`serve --admin-token`)"),
        "device": bearer("the vehicle's device token, returned once by its registration"),
    });
    roles(&mut spec);
    problems(&mut spec);
    let schemas = &mut spec["components"]["schemas"];
    apply::<BodyParams>(schemas);
    apply::<NoiseModel>(schemas);
    apply::<ObserverPoles>(schemas);
    apply::<ThresholdModel>(schemas);
    apply::<Holds>(schemas);
    apply::<FrictionConfig>(schemas);
    apply::<SampleLimits>(schemas);
    apply::<DetectorConfig>(schemas);
    let path = &mut schemas["VehicleConfig"]["properties"]["reference_path"];
    path["maxItems"] = MAX_REFERENCE_POINTS.into();
    path["items"] = json!({
        "type": "array", "minItems": 2, "maxItems": 2,
        "items": {"type": "number", "minimum": -POSITION_BOUND, "maximum": POSITION_BOUND},
        "description": "[x, y], m",
    });
    spec
}

/// The operation id of a route (its method and path template, as routed).
pub fn operation_id(method: &axum::http::Method, template: &str) -> Option<&'static str> {
    static IDS: OnceLock<Vec<(String, String, String)>> = OnceLock::new();
    let ids = IDS.get_or_init(|| {
        let spec = spec();
        let mut ids = Vec::new();
        for (path, item) in spec["paths"].as_object().into_iter().flatten() {
            for (m, op) in item.as_object().into_iter().flatten() {
                if let Some(id) = op["operationId"].as_str() {
                    ids.push((m.to_uppercase(), path.clone(), id.to_string()));
                }
            }
        }
        ids
    });
    ids.iter()
        .find(|(m, p, _)| m == method.as_str() && p == template)
        .map(|(_, _, id)| id.as_str())
}

/// Each operator operation's role (its `x-role`) said in its description, with the two
/// refusals every such operation can give.
fn roles(spec: &mut Value) {
    let Some(paths) = spec["paths"].as_object_mut() else {
        return;
    };
    for op in paths.values_mut().filter_map(Value::as_object_mut) {
        for op in op.values_mut() {
            let Some(role) = op["x-role"].as_str().map(str::to_string) else {
                continue;
            };
            let said = match role.as_str() {
                "admin" => "Role: **admin**.".to_string(),
                r => format!("Role: **{r}** or above."),
            };
            op["description"] = match op["description"].as_str() {
                Some(d) => format!("{d}\n\n{said}").into(),
                None => said.into(),
            };
            op["security"] = json!([{"operator": []}]);
            let responses = &mut op["responses"];
            // The operation's own reasons for a 403, after the two every one has.
            let own = responses["403"]["description"]
                .as_str()
                .map(|d| format!(", or {d}"))
                .unwrap_or_default();
            responses["401"] = json!({"description":
                "no valid token: none, an unknown one, or one revoked or expired"});
            responses["403"] = json!({"description": format!(
                "the token's role is below {role}, or it is a device token{own}"
            )});
        }
    }
}

/// Every 4xx and 5xx answer is a [`Problem`] in application/problem+json.
fn problems(spec: &mut Value) {
    let problem =
        json!({"application/problem+json": {"schema": {"$ref": "#/components/schemas/Problem"}}});
    let Some(paths) = spec["paths"].as_object_mut() else {
        return;
    };
    for op in paths.values_mut().filter_map(Value::as_object_mut) {
        for op in op.values_mut() {
            let Some(responses) = op["responses"].as_object_mut() else {
                continue;
            };
            for (code, r) in responses.iter_mut() {
                if code.starts_with('4') || code.starts_with('5') {
                    r["content"] = problem.clone();
                }
            }
        }
    }
}

/// Writes `T`'s ranges into its component schema.
fn apply<T: Ranged + ToSchema>(schemas: &mut Value) {
    let name = T::name();
    let schema = &mut schemas[name.as_ref()];
    assert!(schema.is_object(), "no component schema {name}");
    for p in T::PARAMETERS {
        let (field, element) = match p.name.split_once('[') {
            Some((f, _)) => (f, true),
            None => (p.name, false),
        };
        let property = &mut schema["properties"][field];
        assert!(property.is_object(), "{name} has no property {field}");
        if element {
            let len = T::PARAMETERS
                .iter()
                .filter(|q| q.name.starts_with(&format!("{field}[")))
                .count();
            property["minItems"] = len.into();
            property["maxItems"] = len.into();
            bound(&mut property["items"], &p.range);
        } else {
            bound(property, &p.range);
        }
    }
}

fn bound(schema: &mut Value, r: &Range) {
    let lo = if r.lo_open {
        "exclusiveMinimum"
    } else {
        "minimum"
    };
    schema[lo] = r.lo.into();
    schema["maximum"] = r.hi.into();
    let said = format!("Range: {}.", r.expected);
    schema["description"] = match schema["description"].as_str() {
        Some(d) if d.contains(&said) => d.into(),
        Some(d) => format!("{d} {said}").into(),
        None => said.into(),
    };
}

#[cfg(test)]
mod tests;
