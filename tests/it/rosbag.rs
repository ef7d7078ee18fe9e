//! ROS 2 bags in MCAP, read as a user would: the real binary on the fixture written by the ROS
//! 2 reference MCAP writer (tests/data/circle-fault-wheel2.mcap: actuator 2 biased +0.4 N·m
//! from t = 30 s, true friction 0.9, wheels published in the driver's order, not the model's).

use crate::common::{ADMIN, TestServer, config};
use std::process::Output;
use ugv_fdi::server::store::Database;

ugv_fdi::on_both_backends!(replay_streams_a_bag_to_the_server_and_it_isolates_the_wheel,);

const BAG: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/data/circle-fault-wheel2.mcap"
);

fn detect(args: &[&str]) -> Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_ugv-fdi"))
        .args(["detect", "--input", BAG, "--friction", "0.9"])
        .args(args)
        .output()
        .unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn detect_isolates_wheel_2_of_the_bag_within_2_s_and_nothing_before() {
    let out = detect(&[]);
    assert!(out.status.success(), "{}", stderr(&out));
    let events: Vec<_> = events(&out)
        .into_iter()
        .filter(|e| e["event"] != "updated")
        .collect();
    assert_eq!(events.len(), 1, "{events:?}");
    let e = &events[0];
    assert_eq!(
        (&e["event"], &e["kind"], &e["actuator"]),
        (&"raised".into(), &"actuator_fault".into(), &2.into())
    );
    let t = e["t"].as_f64().unwrap();
    assert!((30.0..=32.0).contains(&t), "raised at {t}");
    // 60 s at 100 Hz, every Odometry paired, log time from the first stamp.
    assert!(
        stderr(&out).contains("6000 samples over 59.99 s"),
        "{}",
        stderr(&out)
    );
}

fn events(out: &Output) -> Vec<serde_json::Value> {
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect()
}

#[test]
fn joints_are_mapped_by_name_so_the_fault_follows_the_name() {
    // Call the model's wheels 2 and 3 by each other's names: the fault moves to actuator 3.
    let out = detect(&[
        "--joints",
        "front_left_wheel_joint,rear_left_wheel_joint,front_right_wheel_joint,rear_right_wheel_joint",
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let first = &events(&out)[0];
    assert_eq!(
        (&first["event"], &first["actuator"]),
        (&"raised".into(), &3.into()),
        "{first}"
    );
    let t = first["t"].as_f64().unwrap();
    assert!((30.0..=32.0).contains(&t), "raised at {t}");
}

#[test]
fn a_missing_topic_or_joint_is_named() {
    let out = detect(&["--odom-topic", "/nope"]);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("\"/nope\"") && err.contains("/joint_states"),
        "{err}"
    );

    let out = detect(&[
        "--joints",
        "front_left_wheel_joint,wheel_b,rear_left_wheel_joint,rear_right_wheel_joint",
    ]);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("\"wheel_b\" (actuator 2)") && err.contains("front_right_wheel_joint"),
        "{err}"
    );

    let out = detect(&["--joint-topic", "/odom"]);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("nav_msgs/msg/Odometry") && err.contains("sensor_msgs/msg/JointState"),
        "{err}"
    );

    let out = detect(&["--joints", "a,b,c"]);
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("--joints names 4 joints, got 3"), "{err}");
}

async fn replay_streams_a_bag_to_the_server_and_it_isolates_the_wheel(db: Database) {
    let s = TestServer::start(config(&db)).await;
    let out = tokio::process::Command::new(env!("CARGO_BIN_EXE_ugv-fdi"))
        .args([
            "replay",
            "--server",
            &s.url,
            "--as-fast-as-possible",
            "--friction",
            "0.9",
        ])
        .args(["--vehicle", "bagged", "--input", BAG])
        .env("UGV_FDI_ADMIN_TOKEN", ADMIN)
        .output()
        .await
        .unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let alarms = crate::common::get_json_at(&s.url, "/alarms?vehicle=bagged").await;
    let items = alarms["items"].as_array().unwrap();
    assert_eq!(items.len(), 1, "{alarms}");
    assert_eq!(
        (&items[0]["kind"], &items[0]["actuator"]),
        (&"actuator_fault".into(), &2.into())
    );
    let t = items[0]["raised_t"].as_f64().unwrap();
    assert!((30.0..=32.0).contains(&t), "raised at {t}");
    s.stop().await;
}
