//! Robots live over ROS 2 (`serve --zenoh`), with real peers and no ROS install: PyPI's
//! eclipse-zenoh publishes the fixture bag's drive as Odometry and JointState serialised by
//! PyPI's rosbags (tests/ros2/robot.py), in rmw_zenoh's key layout for one robot and
//! zenoh-bridge-ros2dds's for another, in either order, with duplicates and bad payloads; it
//! reads the server's DiagnosticArray back with rosbags.

use crate::common::{ADMIN, TestServer, config, get_json, http, metrics_text, register};
use serde_json::{Value, json};
use std::path::{Path, PathBuf};
use std::time::Duration;
use ugv_fdi::alarm::AlarmKind;
use ugv_fdi::detector::Transition;
use ugv_fdi::ros2::bag::{self, Topics};
use ugv_fdi::server::ros2::ZenohConfig;
use ugv_fdi::server::store::Backend;
use ugv_fdi::server::store::scratch::ScratchDatabase;
use ugv_fdi::wire::{DEFAULT_JOINTS, VehicleConfig};

const BAG: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/data/circle-fault-wheel2.mcap"
);
const ROBOT: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/ros2/robot.py");
/// The fixture's registration: its true friction.
pub const REGISTRATION: &str = r#"{"friction": 0.9}"#;
/// Data seconds played: the fault starts at 30 s.
const UNTIL: f64 = 40.0;

/// A Python with eclipse-zenoh and rosbags (`.ci/run` installs both in target/ci-venv), or a
/// loud SKIPPED line (a failure under `CI=true`).
pub fn python(label: &str) -> Option<PathBuf> {
    let venv = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/ci-venv/bin/python");
    let python = std::env::var_os("UGV_FDI_PYTHON").map_or(venv, PathBuf::from);
    let ok = std::process::Command::new(&python)
        .args(["-c", "import zenoh, rosbags"])
        .output()
        .is_ok_and(|o| o.status.success());
    if ok {
        return Some(python);
    }
    let why = format!("{} lacks eclipse-zenoh or rosbags", python.display());
    if std::env::var("CI").as_deref() == Ok("true") {
        panic!("CI=true and {label} cannot run: {why}");
    }
    eprintln!("\n******** SKIPPED {label}: {why} (set UGV_FDI_PYTHON) ********\n");
    None
}

/// A port free on loopback now.
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// The fixture's samples as the robot plays them (`[t, x, y, θ, θ̇, τ1..τ4]` a line), and
/// the time the detector raises its fault when it reads the bag itself.
pub fn fixture(dir: &Path) -> (PathBuf, f64) {
    let b = bag::read(&std::fs::read(BAG).unwrap(), &Topics::default()).unwrap();
    let path = dir.join("samples.jsonl");
    let mut text = String::new();
    let cfg: VehicleConfig = serde_json::from_str(REGISTRATION).unwrap();
    let mut det = cfg.detector().unwrap();
    let mut raised = Vec::new();
    for s in &b.samples {
        let row = [&[s.t][..], &s.y, &s.tau].concat();
        text.push_str(&serde_json::to_string(&row).unwrap());
        text.push('\n');
        let step = det.push(s).unwrap();
        for e in step.events(s.t).iter() {
            if e.transition == Transition::Raised && e.kind == AlarmKind::Actuator(2) {
                raised.push(e.t);
            }
        }
    }
    std::fs::write(&path, text).unwrap();
    assert_eq!(raised.len(), 1, "the bag's own verdict: {raised:?}");
    (path, raised[0])
}

/// Runs the robot with `cfg` (its samples and joints filled in) and returns what it printed.
pub async fn run_robot(python: &Path, dir: &Path, cfg: Value) -> Value {
    let out = spawn_robot(python, dir, cfg);
    let out = tokio::time::timeout(Duration::from_secs(120), out.wait_with_output())
        .await
        .expect("the robot finished within 120 s")
        .unwrap();
    assert!(
        out.status.success(),
        "robot.py failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "robot.py printed no JSON ({e}): {}",
            String::from_utf8_lossy(&out.stdout)
        )
    })
}

/// Starts the robot with `cfg` (its samples and joints filled in), its output piped.
pub fn spawn_robot(python: &Path, dir: &Path, mut cfg: Value) -> tokio::process::Child {
    let (samples, _) = fixture(dir);
    cfg["samples"] = json!(samples);
    cfg["joints"] = json!(DEFAULT_JOINTS);
    // The fixture's driver order: rear_right, front_left, rear_left, front_right.
    cfg["driver_order"] = json!([3, 0, 2, 1]);
    let file = dir.join(format!("robot-{}.json", rand_suffix()));
    std::fs::write(&file, cfg.to_string()).unwrap();
    tokio::process::Command::new(python)
        .arg(ROBOT)
        .arg(&file)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .kill_on_drop(true)
        .spawn()
        .unwrap()
}

fn rand_suffix() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .unwrap()
        .as_nanos() as u64
}

/// The registration of a robot bound at `namespace`, the fixture's friction.
pub fn bound(namespace: &str) -> Value {
    let mut v: Value = serde_json::from_str(REGISTRATION).unwrap();
    v["ros2"] = json!({"namespace": namespace});
    v
}

/// The actuator faults raised for `vehicle`, as (actuator, raised_t).
pub fn actuator_faults(alarms: &Value) -> Vec<(u64, f64)> {
    alarms["items"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|a| a["kind"] == "actuator_fault")
        .map(|a| {
            (
                a["actuator"].as_u64().unwrap(),
                a["raised_t"].as_f64().unwrap(),
            )
        })
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_robot_on_zenoh_is_watched_in_both_layouts_and_hears_its_verdict() {
    let label = "ros2-live";
    let Some(python) = python(label) else { return };
    let Some(db) = ScratchDatabase::for_test(Backend::Sqlite, label).await else {
        return;
    };
    let dir = tempdir();
    let port = free_port();
    let mut cfg = config(db.database());
    cfg.zenoh = Some(ZenohConfig {
        listen: vec![format!("tcp/127.0.0.1:{port}")],
        ..ZenohConfig::default()
    });
    let s = TestServer::start(cfg).await;
    register(&s, "robot7", bound("/robot7")).await;
    register(&s, "robot8", bound("/robot8")).await;
    let (_, raised_in_bag) = fixture(&dir);
    let robot = json!({
        "connect": [format!("tcp/127.0.0.1:{port}")],
        "robots": [
            {"namespace": "/robot7", "layout": "rmw_zenoh", "domain": 0},
            {"namespace": "/robot8", "layout": "bridge", "domain": 0},
        ],
        "until": UNTIL,
        "speed": 8.0,
        "seed": 43,
        "duplicates": 0.02,
        "bad": true,
        "linger": 3.0,
    });
    let out = run_robot(&python, &dir, robot).await;
    let base = out["base_ns"].as_f64().unwrap() / 1e9;
    let published = &out["published"];
    let pairs = published["pairs"].as_u64().unwrap();
    assert!(
        published["joint_first"].as_u64().unwrap() > pairs / 3,
        "{published}"
    );
    assert!(published["duplicates"].as_u64().unwrap() > 0, "{published}");
    for (vehicle, ns, layout) in [
        ("robot7", "/robot7", "rmw_zenoh"),
        ("robot8", "/robot8", "bridge"),
    ] {
        // The fault is isolated as the bag's reading isolates it: wheel 2, once, within two
        // samples of the same time (the stamps from the robot's clock, not from arrival).
        let alarms = get_json(&s, &format!("/alarms?vehicle={vehicle}")).await;
        let faults = actuator_faults(&alarms);
        assert_eq!(faults.len(), 1, "{vehicle}: {alarms}");
        let (actuator, t) = faults[0];
        assert_eq!(actuator, 2, "{vehicle}: {alarms}");
        assert!(
            (t - base - raised_in_bag).abs() <= 0.02,
            "{vehicle}: raised at {} s of the drive; the bag's reading raises at {raised_in_bag}",
            t - base
        );
        let status = get_json(&s, &format!("/vehicles/{vehicle}")).await;
        assert_eq!(status["state"], "fault", "{status}");
        let counts = &status["ros2"];
        assert_eq!(counts["layout"], layout, "{status}");
        assert_eq!(counts["paired"].as_u64(), Some(pairs), "{counts}");
        assert_eq!(
            status["samples_processed"].as_u64(),
            Some(pairs),
            "{status}"
        );
        assert_eq!(counts["unpaired"], 0, "{counts}");
        assert!(
            counts["dropped"].as_u64().unwrap() >= published["duplicates"].as_u64().unwrap() / 2,
            "{counts}"
        );
        // Two malformed payloads and a JointState without the wheels' joints each, and under
        // rmw_zenoh one message of the wrong type: counted, and nothing stopped (every pair
        // after them was processed).
        let bad = if layout == "rmw_zenoh" { 4 } else { 3 };
        assert_eq!(counts["decode_errors"].as_u64(), Some(bad), "{counts}");
        assert!(counts["last_error"].is_string(), "{counts}");
        // The verdict, as a ROS 2 node deserialises it: wheel 2 (the bag's
        // front_right_wheel_joint) ERROR with its alarm and size; the others OK.
        let d = &out["diagnostics"][ns];
        assert!(d["arrays"].as_u64().unwrap() >= 2, "{vehicle}: {d}");
        assert!(d.get("undecodable").is_none(), "{d}");
        let last = d["last"].as_array().unwrap();
        assert_eq!(last.len(), 5, "{d}");
        for (k, st) in last.iter().take(4).enumerate() {
            assert_eq!(
                st["name"],
                format!("ugv_fdi: {}", DEFAULT_JOINTS[k]),
                "{st}"
            );
            assert_eq!(st["hardware_id"], vehicle, "{st}");
            let want = if k == 1 { 2 } else { 0 };
            assert_eq!(st["level"], want, "{vehicle}: {st}");
        }
        let fr = &last[1]["values"];
        let alarm_id = alarms["items"]
            .as_array()
            .unwrap()
            .iter()
            .find(|a| a["kind"] == "actuator_fault")
            .unwrap()["id"]
            .to_string();
        assert_eq!(fr["alarm_id"].as_str(), Some(alarm_id.as_str()), "{fr}");
        let torque: f64 = fr["fault_torque"].as_str().unwrap().parse().unwrap();
        assert!((torque - 0.4).abs() < 0.05, "the fault's size: {torque}");
        assert_eq!(last[4]["name"], "ugv_fdi: detector");
        assert_eq!(last[4]["level"], 0, "{}", last[4]);
    }
    let text = metrics_text(&s.url).await;
    assert!(
        text.contains(r#"ugv_fdi_ros2_messages_total{vehicle="robot7",outcome="decode_error"} 4"#),
        "{}",
        text.lines()
            .filter(|l| l.contains("ros2"))
            .collect::<Vec<_>>()
            .join("\n")
    );
    // Unbound: the watch stops and its series go.
    let r = http()
        .put(s.api("/vehicles/robot8"))
        .bearer_auth(ADMIN)
        .json(&serde_json::from_str::<Value>(REGISTRATION).unwrap())
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    crate::common::eventually("robot8's series to go", || async {
        !metrics_text(&s.url).await.contains(r#"vehicle="robot8""#)
    })
    .await;
    s.stop().await;
}

pub fn tempdir() -> PathBuf {
    let d = std::env::temp_dir().join(format!(
        "ugv-fdi-ros2-{}-{}",
        std::process::id(),
        rand_suffix()
    ));
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Waits until `vehicle` is in `state`, read from the server.
async fn wait_for_state(s: &TestServer, vehicle: &str, state: &str) -> Value {
    crate::common::eventually_some(&format!("{vehicle} to be {state}"), || async {
        let v = get_json(s, &format!("/vehicles/{vehicle}")).await;
        (v["state"] == state).then_some(v)
    })
    .await
}

/// The commands by hand: `replay --zenoh` plays the bag as a robot under rmw_zenoh into
/// `serve --zenoh-listen`, and `ros2 topics` lists what is on Zenoh, bound to the vehicle.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn replay_plays_a_bag_onto_zenoh_and_ros2_topics_lists_it_bound() {
    let Some(db) = ScratchDatabase::for_test(Backend::Sqlite, "ros2-cli").await else {
        return;
    };
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let mut cfg = config(db.database());
    cfg.zenoh = Some(ZenohConfig {
        listen: vec![endpoint.clone()],
        ..ZenohConfig::default()
    });
    let s = TestServer::start(cfg).await;
    register(&s, "robot9", bound("/site/robot9")).await;
    let bin = env!("CARGO_BIN_EXE_ugv-fdi");
    let replay = tokio::process::Command::new(bin)
        .args(["replay", "--input", BAG, "--zenoh", &endpoint])
        .args(["--namespace", "/site/robot9", "--speed", "15"])
        .kill_on_drop(true)
        .output();
    let topics = async {
        tokio::time::sleep(Duration::from_millis(500)).await;
        tokio::process::Command::new(bin)
            .args(["ros2", "topics", "--zenoh", &endpoint, "--seconds", "1.5"])
            .args(["--server", &s.url])
            .env("UGV_FDI_ADMIN_TOKEN", ADMIN)
            .output()
            .await
    };
    let (replay, topics) = tokio::join!(replay, topics);
    let (replay, topics) = (replay.unwrap(), topics.unwrap());
    assert!(
        replay.status.success(),
        "{}",
        String::from_utf8_lossy(&replay.stderr)
    );
    let table = String::from_utf8_lossy(&topics.stdout);
    assert!(
        topics.status.success(),
        "{}",
        String::from_utf8_lossy(&topics.stderr)
    );
    let row = |name: &str| {
        table
            .lines()
            .find(|l| l.split_whitespace().next() == Some(name))
            .unwrap_or_else(|| panic!("no {name} in\n{table}"))
            .to_string()
    };
    let odom = row("/site/robot9/odom");
    assert!(
        odom.contains("nav_msgs/msg/Odometry") && odom.contains("rmw_zenoh"),
        "{odom}"
    );
    assert!(odom.ends_with("robot9 (nav_msgs/msg/Odometry)"), "{odom}");
    let rate: f64 = odom.split_whitespace().nth(3).unwrap().parse().unwrap();
    // 100 Hz of the bag at 15×.
    assert!((1000.0..2000.0).contains(&rate), "{odom}");
    let joints = row("/site/robot9/joint_states");
    assert!(
        joints.ends_with("robot9 (sensor_msgs/msg/JointState)"),
        "{joints}"
    );
    let diagnostics = row("/site/robot9/diagnostics");
    assert!(
        diagnostics.contains("diagnostic_msgs/msg/DiagnosticArray"),
        "{diagnostics}"
    );
    let v = wait_for_state(&s, "robot9", "fault").await;
    assert_eq!(v["isolated_actuator"], 2, "{v}");
    assert_eq!(v["ros2"]["paired"], 6000, "{v}");
    s.stop().await;
}

/// docs/ros2.md's TLS setup, run as written there (its openssl commands and its two JSON5
/// files, with a scratch directory for /etc and localhost for the host): the server listens
/// on TLS, a robot (`replay`, in the bridge's layout) connects with the CA, and is watched.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_documented_tls_setup_carries_a_robot() {
    let has_openssl = std::process::Command::new("openssl")
        .arg("version")
        .output();
    if !has_openssl.is_ok_and(|o| o.status.success()) {
        if std::env::var("CI").as_deref() == Ok("true") {
            panic!("CI=true and the TLS setup cannot run: no openssl command");
        }
        eprintln!("\n******** SKIPPED the TLS setup: no openssl command ********\n");
        return;
    }
    let Some(db) = ScratchDatabase::for_test(Backend::Sqlite, "ros2-tls").await else {
        return;
    };
    let dir = tempdir();
    let doc =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/docs/ros2.md")).unwrap();
    let tls = doc.split("### TLS").nth(1).unwrap();
    let blocks = |lang: &str| -> Vec<String> {
        tls.split(&format!("```{lang}\n"))
            .skip(1)
            .map(|b| b.split("```").next().unwrap().to_string())
            .collect()
    };
    let port = free_port();
    let local = |text: &str| {
        text.replace("/etc/ugv-fdi/", &format!("{}/", dir.display()))
            .replace("/etc/zenoh/", &format!("{}/", dir.display()))
            .replace("fdi.example:7448", &format!("localhost:{port}"))
            .replace("fdi.example", "localhost")
    };
    let script = local(&blocks("sh")[0]);
    let made = std::process::Command::new("sh")
        .args(["-euc", &script])
        .current_dir(&dir)
        .output()
        .unwrap();
    assert!(
        made.status.success(),
        "{}",
        String::from_utf8_lossy(&made.stderr)
    );
    let json5 = blocks("json5");
    let (server, robot) = (dir.join("server.json5"), dir.join("robot.json5"));
    std::fs::write(&server, local(&json5[0])).unwrap();
    std::fs::write(&robot, local(&json5[1])).unwrap();
    let mut cfg = config(db.database());
    cfg.zenoh = Some(ZenohConfig {
        file: Some(server),
        ..ZenohConfig::default()
    });
    let s = TestServer::start(cfg).await;
    register(&s, "robot5", bound("/robot5")).await;
    let replay = tokio::process::Command::new(env!("CARGO_BIN_EXE_ugv-fdi"))
        .args(["replay", "--input", BAG, "--zenoh-config"])
        .arg(&robot)
        .args([
            "--namespace",
            "/robot5",
            "--layout",
            "bridge",
            "--speed",
            "30",
        ])
        .kill_on_drop(true)
        .output()
        .await
        .unwrap();
    assert!(
        replay.status.success(),
        "{}",
        String::from_utf8_lossy(&replay.stderr)
    );
    let v = wait_for_state(&s, "robot5", "fault").await;
    assert_eq!(v["isolated_actuator"], 2, "{v}");
    assert_eq!(v["ros2"]["layout"], "bridge", "{v}");
    // A robot without the CA is not let in.
    let plain = dir.join("no-ca.json5");
    std::fs::write(
        &plain,
        local(&json5[1]).replace("root_ca_certificate", "unused"),
    )
    .unwrap();
    let before = get_json(&s, "/vehicles/robot5").await["ros2"]["received"].clone();
    let refused = tokio::process::Command::new(env!("CARGO_BIN_EXE_ugv-fdi"))
        .args(["replay", "--input", BAG, "--zenoh-config"])
        .arg(&plain)
        .args([
            "--namespace",
            "/robot5",
            "--layout",
            "bridge",
            "--as-fast-as-possible",
        ])
        .kill_on_drop(true)
        .output();
    let _ = tokio::time::timeout(Duration::from_secs(20), refused).await;
    let after = get_json(&s, "/vehicles/robot5").await["ros2"]["received"].clone();
    assert_eq!(before, after, "a robot without the CA was heard");
    s.stop().await;
}
