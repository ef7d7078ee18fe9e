//! `ugv-fdi scenario`, run as a user would: the real binary, at reduced length, into a
//! temporary directory; each summary is checked against what the paper's figure shows.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use ugv_fdi::server::store::Database;

ugv_fdi::on_both_backends!(logs_replay_offline_and_through_the_server_with_the_same_alarms,);

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ugv-fdi"))
}

fn out_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("ugv-fdi-scenario-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

fn check(out: Output) -> Output {
    assert!(
        out.status.success(),
        "exit {:?}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// Runs a scenario and returns its directory and summary.json (which stdout repeats).
fn scenario(name: &str, tag: &str, args: &[&str]) -> (PathBuf, Value) {
    let dir = out_dir(tag);
    let out = check(
        bin()
            .args(["scenario", name, "--out"])
            .arg(&dir)
            .args(args)
            .output()
            .unwrap(),
    );
    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    let printed: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(printed, summary);
    assert_eq!(summary["scenario"], name);
    for f in summary["files"].as_array().unwrap() {
        assert!(
            dir.join(f.as_str().unwrap()).is_file(),
            "{f} listed, not written"
        );
    }
    (dir, summary)
}

/// An SVG that a browser can open: the root element, its title, axis labels and a trace.
fn assert_svg(path: &Path, needles: &[&str]) {
    let text = std::fs::read_to_string(path).unwrap();
    assert!(text.trim_start().starts_with("<svg"), "{}", path.display());
    assert!(text.trim_end().ends_with("</svg>"), "{}", path.display());
    assert!(
        text.contains("<polyline"),
        "{} draws no line",
        path.display()
    );
    for n in needles {
        assert!(text.contains(n), "{} lacks {n:?}", path.display());
    }
}

fn csv_rows(path: &Path) -> (Vec<String>, usize) {
    let text = std::fs::read_to_string(path).unwrap();
    let mut lines = text.lines();
    let header = lines.next().unwrap().split(',').map(String::from).collect();
    (header, lines.count())
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

#[test]
fn list_names_every_scenario_with_one_line() {
    let out = check(bin().args(["scenario", "--list"]).output().unwrap());
    let text = String::from_utf8(out.stdout).unwrap();
    let names: Vec<&str> = text
        .lines()
        .map(|l| l.split_whitespace().next().unwrap())
        .collect();
    assert_eq!(
        names,
        [
            "friction-estimate",
            "circle",
            "circle-fault",
            "friction-free",
            "friction-known",
            "friction-mismatch",
            "swarm",
            "mismatch-sweep"
        ]
    );
}

#[test]
fn circle_fault_isolates_actuator_3_after_50_s_and_nothing_before() {
    let (dir, s) = scenario("circle-fault", "circle-fault", &["--duration", "60"]);
    let r = &s["results"];
    assert_eq!(r["isolated_actuator"], 3, "{r}");
    assert_eq!(r["alarms_before_onset"], 0);
    assert_eq!(r["verdict_within_2s"], "isolated");
    let t = f(&r["detection_time"]);
    assert!(t > 50.0 && t < 52.0, "{t}");
    let raised = r["alarms_raised"].as_array().unwrap();
    assert_eq!(raised.len(), 1, "{raised:?}");
    assert_eq!(raised[0]["actuator"], 3);
    // Until the fault, every residual stays under its threshold.
    for (m, d) in r["max_residuals_before_onset"]
        .as_array()
        .unwrap()
        .iter()
        .zip(r["thresholds"].as_array().unwrap())
    {
        assert!(f(m) < f(d));
    }
    assert_svg(
        &dir.join("fig4-trajectory.svg"),
        &["Fig. 4", "x (m)", "y (m)", "reference", "after the fault"],
    );
    assert_svg(
        &dir.join("fig5-fault-flags.svg"),
        &["Fig. 5", "actuator 3", "fault flag (0/1)", "time (s)"],
    );
    assert_svg(
        &dir.join("residuals.svg"),
        &["observer 4", "residual (m)", "δ1", "fault onset"],
    );
    // The flags CSV holds every sample, and flag 3 rises exactly once, after the onset.
    let (header, rows) = csv_rows(&dir.join("fig5-fault-flags.csv"));
    assert_eq!(
        header,
        [
            "t",
            "fault_1",
            "fault_2",
            "fault_3",
            "fault_4",
            "unisolated"
        ]
    );
    assert_eq!(rows, 6001);
    let text = std::fs::read_to_string(dir.join("fig5-fault-flags.csv")).unwrap();
    let first = text
        .lines()
        .skip(1)
        .map(|l| {
            l.split(',')
                .map(|v| v.parse::<f64>().unwrap())
                .collect::<Vec<_>>()
        })
        .find(|v| v[1..].iter().any(|&x| x != 0.0))
        .unwrap();
    assert_eq!(first[3], 1.0);
    assert!((first[0] - t).abs() < 1e-9);
}

#[test]
fn the_same_seed_gives_the_same_files_and_another_seed_does_not() {
    let a = scenario(
        "circle-fault",
        "seed-a",
        &["--duration", "55", "--seed", "7"],
    )
    .0;
    let b = scenario(
        "circle-fault",
        "seed-b",
        &["--duration", "55", "--seed", "7"],
    )
    .0;
    let c = scenario(
        "circle-fault",
        "seed-c",
        &["--duration", "55", "--seed", "8"],
    )
    .0;
    let read = |d: &Path| std::fs::read(d.join("residuals.csv")).unwrap();
    assert_eq!(read(&a), read(&b));
    assert_ne!(read(&a), read(&c));
    assert_eq!(
        std::fs::read(a.join("fig4-trajectory.svg")).unwrap(),
        std::fs::read(b.join("fig4-trajectory.svg")).unwrap()
    );
}

#[test]
fn swarm_raises_exactly_ugv2_actuator_2_and_ugv5_actuator_3() {
    let (dir, s) = scenario("swarm", "swarm", &["--duration", "60"]);
    let vehicles = s["results"]["vehicles"].as_array().unwrap();
    assert_eq!(vehicles.len(), 5);
    for v in vehicles {
        let raised = v["alarms_raised"].as_array().unwrap();
        let got: Vec<(String, u64)> = raised
            .iter()
            .map(|a| {
                (
                    a["kind"].as_str().unwrap().to_string(),
                    a["actuator"].as_u64().unwrap_or(0),
                )
            })
            .collect();
        let want = match v["vehicle"].as_str().unwrap() {
            "ugv2" => vec![("actuator_fault".to_string(), 2)],
            "ugv5" => vec![("actuator_fault".to_string(), 3)],
            _ => vec![],
        };
        assert_eq!(got, want, "{}", v["vehicle"]);
        for a in raised {
            assert!(f(&a["t"]) >= 50.0);
        }
    }
    assert_svg(
        &dir.join("fig9-formation.svg"),
        &["Fig. 9", "UGV5", "formation every"],
    );
    assert_svg(
        &dir.join("fig10-ugv2-fault-flags.svg"),
        &["UGV2", "actuator 4"],
    );
    assert_svg(
        &dir.join("fig11-ugv5-fault-flags.svg"),
        &["UGV5", "actuator 1"],
    );
}

fn residual_means(s: &Value) -> Vec<f64> {
    s["results"]["runs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| f(&r["residual_mean"]))
        .collect()
}

#[test]
fn friction_bias_grows_with_friction_when_ignored_and_vanishes_when_known() {
    let (dir, free) = scenario("friction-free", "free", &["--duration", "30"]);
    let (_, known) = scenario("friction-known", "known", &["--duration", "30"]);
    let (_, wrong) = scenario("friction-mismatch", "mismatch", &["--duration", "30"]);
    let free_m = residual_means(&free);
    let known_m = residual_means(&known);
    let wrong_m = residual_means(&wrong);
    // β = 0.5, 1.0, 1.5 with β̄ = 0: the bias is proportional to β.
    assert!(free_m[0] < free_m[1] && free_m[1] < free_m[2], "{free_m:?}");
    assert!((free_m[2] / free_m[0] - 3.0).abs() < 0.3, "{free_m:?}");
    // β̄ = β: only noise is left, the same for every friction and far below the ignored case.
    let (lo, hi) = known_m
        .iter()
        .fold((f64::MAX, 0.0f64), |(l, h), &m| (l.min(m), h.max(m)));
    assert!(hi / lo < 1.2, "{known_m:?}");
    assert!(hi < free_m[0] / 10.0, "{known_m:?} vs {free_m:?}");
    // β̄ = 1.2: the bias follows |β̄ - β| = 0.7, 0.2, 0.3.
    assert!(
        wrong_m[1] < wrong_m[2] && wrong_m[2] < wrong_m[0],
        "{wrong_m:?}"
    );
    assert!(wrong_m[1] > 3.0 * hi, "{wrong_m:?}");
    assert_svg(
        &dir.join("fig6-residual-friction-free.svg"),
        &["Fig. 6", "residual r1 (m)", "β = 1.5", "threshold"],
    );
}

#[test]
fn friction_estimates_converge_to_each_true_friction() {
    let (dir, s) = scenario("friction-estimate", "estimate", &["--duration", "30"]);
    let runs = s["results"]["runs"].as_array().unwrap();
    let betas: Vec<f64> = runs.iter().map(|r| f(&r["friction"])).collect();
    assert_eq!(betas, [0.5, 1.0, 1.5]);
    for r in runs {
        let beta = f(&r["friction"]);
        let ls = f(&r["least_squares"]["final"]);
        let eq17 = f(&r["eq17"]["final"]);
        assert!(
            (ls - beta).abs() < 0.01 * beta,
            "least squares {ls} for {beta}"
        );
        assert!(
            (eq17 - beta).abs() < 0.05 * beta,
            "eq. 17 {eq17} for {beta}"
        );
        assert!(f(&r["least_squares"]["within_5pct_from"]) < 15.0);
    }
    let (header, rows) = csv_rows(&dir.join("fig1-friction-estimate.csv"));
    assert_eq!(header.len(), 7);
    assert_eq!(rows, 3001);
    assert_svg(
        &dir.join("fig1-friction-estimate.svg"),
        &["Fig. 1", "eq. 17", "least squares", "β̂ (N·s/m)", "true β"],
    );
}

#[test]
fn circle_observer_follows_the_true_state_and_stays_quiet() {
    let (dir, s) = scenario("circle", "circle", &["--duration", "30"]);
    let r = &s["results"];
    assert_eq!(r["alarms_raised"].as_array().unwrap().len(), 0);
    assert!(f(&r["armed_at"]) < 5.0);
    for e in r["tracking"]["observer1_estimation_after_5s"]
        .as_array()
        .unwrap()
    {
        let limit = if e["state"] == "theta_dot" {
            0.01
        } else {
            0.002
        };
        assert!(f(&e["mean_abs_error"]) < limit, "{e}");
    }
    assert_svg(
        &dir.join("fig2-trajectory.svg"),
        &["Fig. 2", "x (m)", "reference"],
    );
    assert_svg(
        &dir.join("fig3-estimates.svg"),
        &["Fig. 3", "θ̇ (rad/s)", "ẏ (m/s)", "observer 1", "true"],
    );
    let (header, _) = csv_rows(&dir.join("fig3-estimates.csv"));
    assert_eq!(header.len(), 13);
}

fn merit<'a>(table: &'a [Value], detector: &str, ratio: Option<f64>) -> &'a Value {
    table
        .iter()
        .find(|m| m["detector"] == detector && m["ratio"].as_f64() == ratio)
        .unwrap_or_else(|| panic!("no row {detector} {ratio:?}"))
}

#[test]
fn mismatch_sweep_is_most_accurate_at_the_true_friction() {
    let (dir, s) = scenario(
        "mismatch-sweep",
        "sweep",
        &["--duration", "40", "--replicates", "1"],
    );
    let r = &s["results"];
    assert_eq!(r["runs"], 90);
    let table = r["table"].as_array().unwrap();
    assert_eq!(table.len(), 11);
    let exact = f(&merit(table, "fixed", Some(1.0))["accuracy"]);
    assert!(exact >= 0.95, "{exact}");
    for m in table.iter().filter(|m| m["detector"] != "auto") {
        assert!(exact >= f(&m["accuracy"]), "β̄ = β {exact} below {m}");
    }
    // Ignoring friction, or a factor of two either way, costs a great deal.
    for (d, ratio) in [
        ("friction-free", Some(0.0)),
        ("fixed", Some(0.25)),
        ("fixed", Some(2.0)),
    ] {
        assert!(
            f(&merit(table, d, ratio)["accuracy"]) < exact - 0.3,
            "{d} {ratio:?}"
        );
    }
    assert!(f(&merit(table, "fixed", Some(1.0))["false_alarm_rate"]) == 0.0);
    let (header, rows) = csv_rows(&dir.join("runs.csv"));
    assert_eq!(header[..3], ["detector", "case", "ratio"]);
    assert_eq!(rows, 90 * 11);
    assert_eq!(csv_rows(&dir.join("cases.csv")).1, 90);
    assert_svg(
        &dir.join("mismatch-sweep.svg"),
        &[
            "β̄/β",
            "accuracy",
            "false alarms",
            "mean delay (s)",
            "auto (estimated β̄)",
        ],
    );
}

#[test]
fn mismatch_sweep_results_do_not_depend_on_the_number_of_threads() {
    let args = |jobs: &'static str| ["--duration", "20", "--replicates", "1", "--jobs", jobs];
    let (a, sa) = scenario("mismatch-sweep", "sweep-j1", &args("1"));
    let (b, sb) = scenario("mismatch-sweep", "sweep-j2", &args("2"));
    assert_eq!(
        std::fs::read(a.join("runs.csv")).unwrap(),
        std::fs::read(b.join("runs.csv")).unwrap()
    );
    assert_eq!(sa["results"]["table"], sb["results"]["table"]);
    assert_eq!(sa["results"]["timing"]["threads"], 1);
}

/// Splits a command line from a summary into its arguments after `ugv-fdi`.
fn args_of(cmd: &str) -> Vec<String> {
    let mut it = cmd.split_whitespace();
    assert_eq!(it.next(), Some("ugv-fdi"));
    it.map(String::from).collect()
}

fn detect_raised(dir: &Path, cmd: &str) -> Vec<(String, Option<u64>, f64)> {
    let out = check(bin().current_dir(dir).args(args_of(cmd)).output().unwrap());
    String::from_utf8(out.stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<Value>(l).unwrap())
        .filter(|e| e["event"] == "raised")
        .map(|e| {
            (
                e["kind"].as_str().unwrap().to_string(),
                e["actuator"].as_u64(),
                f(&e["t"]),
            )
        })
        .collect()
}

fn summary_raised(alarms: &Value) -> Vec<(String, Option<u64>, f64)> {
    alarms
        .as_array()
        .unwrap()
        .iter()
        .map(|a| {
            (
                a["kind"].as_str().unwrap().to_string(),
                a["actuator"].as_u64(),
                f(&a["t"]),
            )
        })
        .collect()
}

async fn logs_replay_offline_and_through_the_server_with_the_same_alarms(db: Database) {
    // Each backend's run has directories of its own: the two run in parallel.
    let tag = |name: &str| format!("{name}-{}", db.backend());
    let (dir, s) = scenario(
        "circle-fault",
        &tag("replay"),
        &["--duration", "60", "--log"],
    );
    let replay = &s["results"]["replay"];
    assert_eq!(replay["log"], "log/circle-fault.csv");
    let offline = summary_raised(&s["results"]["alarms_raised"]);
    assert_eq!(
        detect_raised(&dir, replay["detect"].as_str().unwrap()),
        offline
    );

    // A scenario with thresholds of its own writes them beside the log.
    let (free_dir, free) = scenario(
        "friction-free",
        &tag("replay-free"),
        &["--duration", "40", "--log"],
    );
    for run in free["results"]["runs"].as_array().unwrap() {
        let cmd = run["replay"]["detect"].as_str().unwrap();
        assert!(cmd.contains("--thresholds log/"), "{cmd}");
        let raised = detect_raised(&free_dir, cmd);
        assert_eq!(
            raised.len() as u64,
            run["alarms_raised"].as_u64().unwrap(),
            "{cmd}"
        );
    }

    let server = crate::common::TestServer::start(crate::common::config(&db)).await;
    let mut args = args_of(replay["server"].as_str().unwrap());
    let at = args.iter().position(|a| a == "--server").unwrap();
    args[at + 1] = server.url.clone();
    let out = tokio::process::Command::new(env!("CARGO_BIN_EXE_ugv-fdi"))
        .current_dir(&dir)
        .env("UGV_FDI_ADMIN_TOKEN", crate::common::ADMIN)
        .args(&args)
        .output()
        .await
        .unwrap();
    let out = check(out);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("circle-fault: actuator_fault 3 @ "), "{text}");
    let alarms = crate::common::get_json(&server, "/alarms?vehicle=circle-fault").await;
    let alarms = alarms["items"]
        .as_array()
        .unwrap_or_else(|| panic!("{alarms}"));
    let online: Vec<(String, Option<u64>, f64)> = alarms
        .iter()
        .filter(|a| a["kind"] != "stale")
        .map(|a| {
            (
                a["kind"].as_str().unwrap().to_string(),
                a["actuator"].as_u64(),
                f(&a["raised_t"]),
            )
        })
        .collect();
    assert_eq!(online, offline);
    server.stop().await;
}

#[test]
fn bad_requests_fail_with_a_reason() {
    let out = bin()
        .args(["scenario", "no-such", "--out"])
        .arg(out_dir("bad"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("unknown scenario") && err.contains("mismatch-sweep"),
        "{err}"
    );

    let out = bin()
        .args(["scenario", "circle-fault", "--duration", "40", "--out"])
        .arg(out_dir("short"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--duration must be over"));

    for bad in ["-5", "NaN", "inf"] {
        let out = bin()
            .args(["scenario", "circle", "--duration", bad, "--out"])
            .arg(out_dir("neg"))
            .output()
            .unwrap();
        assert!(!out.status.success(), "{bad}");
    }
    let out = bin()
        .args(["scenario", "circle", "--replicates", "3", "--out"])
        .arg(out_dir("replicates"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("mismatch-sweep only"));
    let out = bin().args(["scenario", "circle"]).output().unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--out"));
}
