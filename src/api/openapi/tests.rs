use super::*;
use crate::detector::POSITION_BOUND;
use crate::wire::MAX_REFERENCE_POINTS;
use crate::wire::VehicleConfig;

/// Follows `$ref`s and the non-null branch of a nullable `oneOf`.
fn resolve<'a>(spec: &'a Value, schema: &'a Value) -> &'a Value {
    if let Some(r) = schema["$ref"].as_str() {
        let name = r.trim_start_matches("#/components/schemas/");
        return resolve(spec, &spec["components"]["schemas"][name]);
    }
    if let Some(branches) = schema["oneOf"].as_array()
        && let [only] = branches
            .iter()
            .filter(|b| b["type"] != "null")
            .collect::<Vec<_>>()[..]
    {
        return resolve(spec, only);
    }
    schema
}

fn is_number(schema: &Value) -> bool {
    schema["type"] == "number"
        || schema["type"]
            .as_array()
            .is_some_and(|t| t.contains(&json!("number")))
}

/// Every number a vehicle's configuration holds: its path (`detector.holds.grace`,
/// `detector.poles.position[0]`) and its schema.
fn numbers(spec: &Value, schema: &Value, path: &str, out: &mut Vec<(String, Value)>) {
    let schema = resolve(spec, schema);
    if path == "reference_path" {
        // A list, not a parameter: its own test below.
        return;
    }
    if let Some(branches) = schema["oneOf"].as_array() {
        for b in branches {
            numbers(spec, b, path, out);
        }
    } else if let Some(props) = schema["properties"].as_object() {
        for (k, v) in props {
            let p = if path.is_empty() {
                k.clone()
            } else {
                format!("{path}.{k}")
            };
            numbers(spec, v, &p, out);
        }
    } else if schema["items"].is_object() {
        let n = schema["maxItems"].as_u64().expect("a fixed-size array") as usize;
        for i in 0..n {
            numbers(spec, &schema["items"], &format!("{path}[{i}]"), out);
        }
    } else if is_number(schema) {
        out.push((path.to_string(), schema.clone()));
    }
}

/// A configuration with `path` set to `x`, the rest at its defaults (arrays filled in).
fn config_with(path: &str, x: f64) -> Value {
    let mut v = json!({});
    let mut slot = &mut v;
    for part in path.split('.') {
        match part.split_once('[') {
            Some((key, i)) => {
                let i: usize = i.trim_end_matches(']').parse().unwrap();
                let arr = &mut slot[key];
                if !arr.is_array() {
                    // Valid elements everywhere else: the defaults, or mid-range.
                    let fill = match key {
                        "position" => json!([-2.0, -2.5]),
                        _ => json!([0.1, 0.1, 0.1, 0.1]),
                    };
                    *arr = fill;
                }
                slot = &mut arr[i];
            }
            None => slot = &mut slot[part],
        }
    }
    *slot = x.into();
    v
}

fn outcome(config: &Value) -> Result<(), String> {
    let c: VehicleConfig = serde_json::from_value(config.clone()).map_err(|e| e.to_string())?;
    c.detector().map(|_| ()).map_err(|e| e.name)
}

#[test]
fn every_number_of_a_configuration_has_the_range_its_validation_enforces() {
    let spec = spec();
    let root = json!({"$ref": "#/components/schemas/VehicleConfig"});
    let mut found = Vec::new();
    numbers(&spec, &root, "", &mut found);
    assert!(found.len() >= 50, "{} numbers", found.len());
    for (path, schema) in found {
        let hi = schema["maximum"]
            .as_f64()
            .unwrap_or_else(|| panic!("{path}: no maximum"));
        let (lo, open) = match (
            schema["minimum"].as_f64(),
            schema["exclusiveMinimum"].as_f64(),
        ) {
            (Some(lo), None) => (lo, false),
            (None, Some(lo)) => (lo, true),
            other => panic!("{path}: minimum {other:?}"),
        };
        assert!(
            schema["description"]
                .as_str()
                .is_some_and(|d| d.contains("Range:")),
            "{path}"
        );
        let inside_lo = if open { lo.next_up() } else { lo };
        let outside_lo = if open { lo } else { lo.next_down() };
        for x in [inside_lo, hi] {
            assert_eq!(outcome(&config_with(&path, x)), Ok(()), "{path} = {x}");
        }
        for x in [outside_lo, hi.next_up(), f64::MAX, -f64::MAX] {
            assert_eq!(
                outcome(&config_with(&path, x)),
                Err(path.clone()),
                "{path} = {x}"
            );
        }
    }
}

#[test]
fn every_error_answer_is_a_problem() {
    let spec = spec();
    let mut errors = 0;
    for (path, item) in spec["paths"].as_object().unwrap() {
        for (method, op) in item.as_object().unwrap() {
            for (code, r) in op["responses"].as_object().unwrap() {
                assert!(
                    r["description"].as_str().is_some_and(|d| !d.is_empty()),
                    "{method} {path} {code}"
                );
                if code.starts_with('4') || code.starts_with('5') {
                    errors += 1;
                    assert_eq!(
                        r["content"]["application/problem+json"]["schema"]["$ref"],
                        "#/components/schemas/Problem",
                        "{method} {path} {code}"
                    );
                }
            }
        }
    }
    assert!(errors > 30, "{errors} error answers");
}

#[test]
fn the_description_names_every_endpoint_and_its_security() {
    let spec = spec();
    let paths = spec["paths"].as_object().unwrap();
    for p in [
        "/api/v1/vehicles",
        "/api/v1/vehicles/{id}",
        "/api/v1/vehicles/{id}/samples",
        "/api/v1/vehicles/{id}/stream",
        "/api/v1/alarms",
        "/api/v1/alarms/{id}",
        "/api/v1/alarms/{id}/ack",
        "/api/v1/alarms/{id}/notes",
        "/api/v1/alarms/{id}/assignee",
        "/api/v1/vehicles/{id}/residuals",
        "/api/v1/vehicles/{id}/friction",
        "/api/v1/alarms/stream",
        "/api/v1/fleet/summary",
        "/api/v1/fleet/stream",
        "/api/v1/tokens",
        "/api/v1/tokens/{id}",
        "/api/v1/audit",
        "/api/v1/silences",
        "/api/v1/silences/{id}",
        "/api/v1/vehicles/{id}/service",
        "/api/v1/whoami",
        "/foxglove",
        "/healthz",
        "/metrics",
        "/openapi.json",
    ] {
        assert!(paths.contains_key(p), "{p}");
    }
    assert_eq!(paths.len(), 25);
    let mut ids: Vec<&str> = paths
        .values()
        .flat_map(|item| item.as_object().unwrap().values())
        .map(|op| op["operationId"].as_str().unwrap())
        .collect();
    let n = ids.len();
    ids.sort();
    ids.dedup();
    assert_eq!(ids.len(), n, "operation ids are unique: {ids:?}");
    assert_eq!(spec["security"], json!([{"operator": []}]));
    assert_eq!(paths["/healthz"]["get"]["security"], json!([{}]));
    // Every operator operation names its role, in its description too.
    for (path, item) in paths {
        for (method, op) in item.as_object().unwrap() {
            let secured =
                op["security"] != json!([{}]) && op["security"] != json!([{"device": []}]);
            let role = op["x-role"].as_str();
            assert_eq!(secured, role.is_some(), "{method} {path}: {op}");
            if let Some(r) = role {
                assert!(["viewer", "operator", "admin"].contains(&r), "{path}: {r}");
                let d = op["description"].as_str().unwrap();
                assert!(d.contains(&format!("Role: **{r}**")), "{path}: {d}");
                assert!(
                    op["responses"]["403"]["description"]
                        .as_str()
                        .unwrap()
                        .contains(r)
                );
            }
        }
    }
    assert_eq!(
        paths["/api/v1/vehicles/{id}/samples"]["post"]["security"],
        json!([{"device": []}])
    );
}

#[test]
fn a_reference_path_is_bounded_as_described() {
    let spec = spec();
    let p = &spec["components"]["schemas"]["VehicleConfig"]["properties"]["reference_path"];
    assert_eq!(p["maxItems"], MAX_REFERENCE_POINTS);
    assert_eq!(p["items"]["items"]["maximum"], POSITION_BOUND);
    let with = |path: Value| outcome(&json!({"reference_path": path}));
    assert_eq!(with(json!([[0.0, 1.0], [-1e7, 1e7]])), Ok(()));
    assert_eq!(
        with(json!([[0.0, 1.0], [0.0, 1.0000001e7]])),
        Err("reference_path[1]".into())
    );
    let long: Vec<[f64; 2]> = vec![[0.0, 0.0]; MAX_REFERENCE_POINTS + 1];
    assert_eq!(with(json!(long)), Err("reference_path".into()));
    assert!(with(json!([[0.0, 1.0, 2.0]])).is_err(), "a point is [x, y]");
}

#[test]
fn an_array_where_an_object_is_described_is_found() {
    let at = |v: Value| misplaced_array("VehicleConfig", &v);
    assert_eq!(
        at(json!({"detector": {"limits": []}})),
        Some("detector.limits".into())
    );
    assert_eq!(at(json!({"params": [1.0, 2.0]})), Some("params".into()));
    assert_eq!(
        at(json!({"detector": {"holds": [1, 2, 3]}})),
        Some("detector.holds".into())
    );
    assert_eq!(at(json!([])), Some("the body".into()));
    // Arrays where arrays are described, and nulls, pass.
    assert_eq!(
        at(json!({"reference_path": [[0.0, 0.0], [1.0, 1.0]]})),
        None
    );
    assert_eq!(
        at(json!({"detector": {"thresholds": [0.1, 0.1, 0.1, 0.1]}})),
        None
    );
    assert_eq!(
        at(json!({"detector": null, "params": null, "friction": "auto"})),
        None
    );
    assert_eq!(
        at(json!({"reference_path": [[0.0, 0.0], {"x": 1}]})),
        None,
        "serde refuses that one"
    );
}
