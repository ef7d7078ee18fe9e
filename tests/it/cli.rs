//! The offline commands, run as a user would: the real binary on real files.

use std::ffi::OsStr;
use std::process::{Command, Output};
use ugv_fdi::dynamics::ActuatorFault;
use ugv_fdi::samplelog;
use ugv_fdi::sim::trajectory::{Heading, Path, Trajectory};
use ugv_fdi::sim::{SimConfig, Simulator};

fn run<S: AsRef<OsStr>>(args: impl IntoIterator<Item = S>) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ugv-fdi"))
        .args(args)
        .output()
        .unwrap()
}

/// Runs the binary and insists that it succeeds.
fn run_ok<S: AsRef<OsStr>>(args: impl IntoIterator<Item = S>) -> Output {
    let out = run(args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn tmp(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("ugv-fdi-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

fn write_log(path: &std::path::Path, fault: Option<(u8, f64)>, ndjson: bool) {
    let tr = Trajectory::new(
        Path::FigureEight {
            size: 2.0,
            speed: 0.8,
        },
        Heading::AlongPath,
    );
    let mut cfg = SimConfig::new(tr);
    cfg.duration = 45.0;
    cfg.seed = 3;
    if let Some((j, t)) = fault {
        cfg.faults.push(ActuatorFault::bias(j, t, 0.3));
    }
    let samples = Simulator::new(cfg).map(|r| r.sample);
    if ndjson {
        let text: String = samples
            .map(|s| serde_json::to_string(&s).unwrap() + "\n")
            .collect();
        std::fs::write(path, text).unwrap();
    } else {
        let file = std::fs::File::create(path).unwrap();
        samplelog::write_csv(file, samples, ugv_fdi::dynamics::TorqueMeaning::Point).unwrap();
    }
}

fn events(stdout: &[u8]) -> Vec<serde_json::Value> {
    std::str::from_utf8(stdout)
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

#[test]
fn detect_reports_the_fault_from_csv_and_ndjson() {
    for ndjson in [false, true] {
        let log = tmp(if ndjson { "fault.ndjson" } else { "fault.csv" });
        write_log(&log, Some((3, 30.0)), ndjson);
        let out = run_ok([OsStr::new("detect"), "--input".as_ref(), log.as_os_str()]);
        let all = events(&out.stdout);
        let (ev, updates): (Vec<_>, Vec<_>) = all.iter().partition(|e| e["event"] != "updated");
        assert_eq!(ev.len(), 1, "{ev:?}");
        assert_eq!(ev[0]["event"], "raised");
        assert_eq!(ev[0]["kind"], "actuator_fault");
        assert_eq!(ev[0]["actuator"], 3);
        let t = ev[0]["t"].as_f64().unwrap();
        assert!((30.0..32.0).contains(&t), "{t}");
        assert_eq!(ev[0]["residuals"].as_array().unwrap().len(), 4);
        assert_eq!(ev[0]["thresholds"].as_array().unwrap().len(), 4);
        let c = ev[0]["confidence"].as_f64().unwrap();
        assert!((0.5..=1.0).contains(&c), "{c}");
        // The fault's size follows, at most once a second, and ends near the 0.3 N·m injected.
        assert!(!updates.is_empty(), "{all:?}");
        let times: Vec<f64> = updates.iter().map(|u| u["t"].as_f64().unwrap()).collect();
        assert!(
            times[0] > t && times.windows(2).all(|w| w[1] - w[0] >= 0.99),
            "{times:?}"
        );
        let last = &updates.last().unwrap()["magnitude"];
        let torque = last["torque"].as_f64().unwrap();
        assert!((torque - 0.3).abs() <= 0.06, "{last}");
        assert!(last["std"].as_f64().unwrap() > 0.0, "{last}");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(stderr.contains("1 alarm(s) raised"), "{stderr}");
    }
}

#[test]
fn calibrate_then_detect_with_its_thresholds() {
    let clean = tmp("clean.csv");
    write_log(&clean, None, false);
    let out = run_ok([
        OsStr::new("calibrate"),
        "--input".as_ref(),
        clean.as_os_str(),
    ]);
    let cal: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let th: Vec<f64> = serde_json::from_value(cal["thresholds"].clone()).unwrap();
    let max: Vec<f64> = serde_json::from_value(cal["max_residuals"].clone()).unwrap();
    for (t, m) in th.iter().zip(&max) {
        assert!((t - 1.5 * m).abs() < 1e-12 || *t > 1.5 * m);
    }
    let th_file = tmp("thresholds.json");
    std::fs::write(&th_file, &out.stdout).unwrap();

    let faulty = tmp("faulty.csv");
    write_log(&faulty, Some((2, 30.0)), false);
    let out = run_ok([
        OsStr::new("detect"),
        "--input".as_ref(),
        faulty.as_os_str(),
        "--thresholds".as_ref(),
        th_file.as_os_str(),
    ]);
    let ev = events(&out.stdout);
    assert_eq!(ev[0]["actuator"], 2);
    let used: Vec<f64> = serde_json::from_value(ev[0]["thresholds"].clone()).unwrap();
    assert_eq!(used, th);
}

/// Runs `detect` on a log with this text, expects failure, returns stderr.
fn detect_fails(text: &str) -> String {
    let bad = tmp("bad.log");
    std::fs::write(&bad, text).unwrap();
    let out = run([OsStr::new("detect"), "--input".as_ref(), bad.as_os_str()]);
    assert!(!out.status.success(), "accepted {text:?}");
    String::from_utf8_lossy(&out.stderr).into_owned()
}

#[test]
fn malformed_rows_stop_with_the_line_number() {
    let h = "t,x,y,theta,theta_dot,tau1,tau2,tau3,tau4\n";
    let err = detect_fails(&format!("{h}0,0,0,0,0,0,0,0,0\n0.01,0,0,0,0,0,0,0\n"));
    assert!(err.contains("line 3"), "{err}");
    let err = detect_fails(&format!(
        "{h}0,0,0,0,0,0,0,0,0\n0.02,0,0,0,0,0,0,0,0\n0.01,0,0,0,0,0,0,0,0\n"
    ));
    assert!(err.contains("line 4") && err.contains("time"), "{err}");
    let err = detect_fails("{\"t\": 0, \"y\": [0, 0, NaN, 0], \"tau\": [0, 0, 0, 0]}\n");
    assert!(err.contains("line 1"), "{err}");
}

#[test]
fn params_file_and_friction_flag() {
    let params = tmp("params.json");
    std::fs::write(&params, r#"{"mass": 7.5}"#).unwrap();
    let args = [
        "design",
        "--theta",
        "0.7",
        "--theta-dot",
        "-0.4",
        "--friction",
        "0.9",
    ];
    let params_arg = [OsStr::new("--params"), params.as_os_str()];
    let out = run_ok(args.iter().map(OsStr::new).chain(params_arg));
    let d: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(d["params"]["mass"], 7.5);
    assert_eq!(d["params"]["inertia"], 0.0945);
    assert_eq!(d["beta_bar"], 0.9);
    assert_eq!(d["polytope"]["all_hurwitz"], true);
    assert_eq!(d["observers"].as_array().unwrap().len(), 4);
    // -β̄/m on the diagonal of Ā.
    assert!((d["Abar"][3][3].as_f64().unwrap() + 0.9 / 7.5).abs() < 1e-12);

    std::fs::write(&params, r#"{"mass": -1}"#).unwrap();
    let out = run([
        OsStr::new("design"),
        "--params".as_ref(),
        params.as_os_str(),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("mass"));
}

#[test]
fn demo_runs_the_swarm_through_a_real_server() {
    let db = tmp("demo.db");
    let out = run_ok([
        OsStr::new("demo"),
        "--bind".as_ref(),
        "127.0.0.1:0".as_ref(),
        "--as-fast-as-possible".as_ref(),
        "--db".as_ref(),
        db.as_os_str(),
    ]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("Dashboard: http://127.0.0.1:"), "{text}");
    let raised: Vec<&str> = text.lines().filter(|l| l.contains("RAISED")).collect();
    assert_eq!(raised.len(), 2, "{text}");
    assert!(
        raised
            .iter()
            .any(|l| l.contains("ugv2") && l.contains("actuator 2")),
        "{text}"
    );
    assert!(
        raised
            .iter()
            .any(|l| l.contains("ugv5") && l.contains("actuator 3")),
        "{text}"
    );
    assert_eq!(text.matches("| ok |").count(), 5, "{text}");
    assert!(db.exists());
}
