//! The reference in docs/ keeps up with the program: every endpoint of `/openapi.json` is in
//! docs/api.md, and every subcommand of `--help`, with each of its options, has its section
//! in docs/cli.md.

use clap::CommandFactory;
use std::collections::BTreeSet;

fn read(path: &str) -> String {
    let path = format!("{}/{path}", env!("CARGO_MANIFEST_DIR"));
    std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{path}: {e}"))
}

/// "`GET /vehicles/{id}/stream[?ack_every=N]`" → "GET /vehicles/{id}/stream".
fn documented_endpoints(text: &str) -> BTreeSet<String> {
    let mut found = BTreeSet::new();
    for quoted in text.split('`').skip(1).step_by(2) {
        let Some((method, rest)) = quoted.split_once(' ') else {
            continue;
        };
        if !["GET", "PUT", "POST", "DELETE", "PATCH"].contains(&method) {
            continue;
        }
        let path = rest.split(['?', '[', ' ']).next().unwrap_or_default();
        found.insert(format!("{method} {path}"));
    }
    found
}

#[test]
fn every_endpoint_of_the_openapi_description_is_in_docs_api_md() {
    let spec = ugv_fdi::api::openapi::spec();
    let documented = documented_endpoints(&read("docs/api.md"));
    let mut missing = Vec::new();
    let mut n = 0;
    for (path, item) in spec["paths"].as_object().unwrap() {
        let path = path.strip_prefix("/api/v1").unwrap_or(path);
        for method in item.as_object().unwrap().keys() {
            let endpoint = format!("{} {path}", method.to_uppercase());
            n += 1;
            if !documented.contains(&endpoint) {
                missing.push(endpoint);
            }
        }
    }
    assert!(n >= 15, "{n} endpoints");
    assert!(missing.is_empty(), "not in docs/api.md: {missing:?}");
}

#[test]
fn every_subcommand_and_its_options_are_in_docs_cli_md() {
    let cli = read("docs/cli.md");
    let sections: Vec<(&str, &str)> = cli
        .split("\n## ")
        .skip(1)
        .map(|s| s.split_once('\n').unwrap_or((s, "")))
        .collect();
    let mut missing = Vec::new();
    let command = ugv_fdi::cli::Cli::command();
    for sub in command.get_subcommands() {
        let name = sub.get_name();
        let Some((_, body)) = sections.iter().find(|(title, _)| title.trim() == name) else {
            missing.push(format!("## {name}"));
            continue;
        };
        for arg in sub.get_arguments().filter(|a| !a.is_hide_set()) {
            if let Some(long) = arg.get_long()
                && !body.contains(&format!("--{long}"))
            {
                missing.push(format!("{name} --{long}"));
            }
        }
    }
    assert!(command.get_subcommands().count() >= 10);
    assert!(missing.is_empty(), "not in docs/cli.md: {missing:?}");
}
