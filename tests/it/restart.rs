//! A restarted single server keeps watching: the real binary stopped (SIGTERM, or kill -9)
//! 0.3 s before a fault on a slow straight line in `auto`, started again on the same
//! database, and the vehicle resumed from where the server says it left off. The fault must be
//! isolated within 2 s, as if nothing had happened: the detector comes back armed, with its
//! friction estimate, instead of re-settling and re-estimating from the faulted samples (which
//! absorbs the fault).

use crate::common::{ADMIN, ProcessLog, get_json_at, serve_process};
use serde_json::{Value, json};
use std::time::Duration;
use ugv_fdi::client::{AlarmStream, VehicleStream};
use ugv_fdi::dynamics::{ActuatorFault, Sample};
use ugv_fdi::server::store::Database;
use ugv_fdi::sim::trajectory::{Heading, Path, Trajectory};
use ugv_fdi::sim::{SimConfig, Simulator};

/// The fault: actuator 2, from 24 s.
const FAULT: (u8, f64, f64) = (2, 24.0, 0.35);

ugv_fdi::on_both_backends!(
    a_server_stopped_before_a_fault_goes_on_watching_after_it,
    a_server_killed_before_a_fault_goes_on_watching_from_its_last_snapshot,
);

/// A slow straight line (0.3 m/s), β = 1.5, with the fault.
fn slow_line() -> Vec<Sample> {
    let mut cfg = SimConfig::new(Trajectory::new(
        Path::Line {
            speed: 0.3,
            direction: 0.7,
        },
        Heading::Fixed(0.2),
    ));
    cfg.plant.friction = 1.5;
    cfg.duration = 32.0;
    cfg.seed = 45;
    let (j, t, m) = FAULT;
    cfg.faults.push(ActuatorFault::bias(j, t, m));
    Simulator::new(cfg).map(|r| r.sample).collect()
}

struct Served {
    child: tokio::process::Child,
    url: String,
    _log: ProcessLog,
}

async fn start(db: &Database) -> Served {
    let db_arg = match db {
        Database::Sqlite(p) => p.display().to_string(),
        Database::Postgres(u) => u.clone(),
    };
    let args = [
        "--bind",
        "127.0.0.1:0",
        "--db",
        &db_arg,
        "--admin-token",
        ADMIN,
        "--snapshot-every",
        "1",
    ];
    let (child, url, log) = serve_process(&args, "ugv_fdi=info,warn", None).await;
    Served {
        child,
        url,
        _log: log,
    }
}

async fn vehicle(s: &Served) -> Value {
    get_json_at(&s.url, "/vehicles/ugv1").await
}

/// Streams `samples` in frames of 50, each acked.
async fn stream(ws: &mut VehicleStream, samples: &[Sample]) {
    for frame in samples.chunks(50) {
        let ack = ws.send(frame).await.unwrap();
        assert_eq!(ack.accepted, frame.len());
    }
}

/// The run up to 0.3 s before the fault, then `stop`, a new server on the same database,
/// and the rest of the run from the resume point: the fault's raise on the new server.
async fn run_across_a_restart(db: &Database, kill: bool) {
    let run = slow_line();
    let s = start(db).await;
    let r = reqwest::Client::new()
        .put(format!("{}/api/v1/vehicles/ugv1", s.url))
        .bearer_auth(ADMIN)
        .json(&json!({"friction": "auto"}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 201);
    let token = r.json::<Value>().await.unwrap()["token"]
        .as_str()
        .unwrap()
        .to_string();
    let stop_at = run.iter().position(|x| x.t >= FAULT.1 - 0.3).unwrap();
    let mut ws = VehicleStream::connect(&s.url, "ugv1", &token, true)
        .await
        .unwrap();
    // Most of the run at once, then its last frame a moment later, so that the periodic
    // snapshot (every 1 s of wall time while samples come) is of the very end.
    stream(&mut ws, &run[..stop_at - 5]).await;
    tokio::time::sleep(Duration::from_millis(1200)).await;
    stream(&mut ws, &run[stop_at - 5..stop_at]).await;
    let before = vehicle(&s).await;
    assert_eq!(before["state"], "healthy", "{before}");
    assert_eq!(before["friction"]["source"], "estimated", "{before}");
    let mut served = s;
    if kill {
        // The saver writes once a second: the last snapshot is in the database by then.
        tokio::time::sleep(Duration::from_millis(1500)).await;
        served.child.kill().await.unwrap();
    } else {
        let pid = served.child.id().unwrap().to_string();
        let sent = std::process::Command::new("kill")
            .args(["-TERM", &pid])
            .status()
            .unwrap();
        assert!(sent.success());
        let exit = tokio::time::timeout(Duration::from_secs(20), served.child.wait())
            .await
            .expect("the server stops within 20 s of SIGTERM")
            .unwrap();
        assert!(exit.success(), "{exit:?}");
    }
    drop(ws);

    let s = start(db).await;
    let after = vehicle(&s).await;
    // Back armed, with its estimate, where the last snapshot left it.
    assert_eq!(after["state"], "healthy", "{after}");
    assert_eq!(after["friction"]["source"], "estimated", "{after}");
    let resume = after["last_t"].as_f64().expect("a resume point");
    if !kill {
        assert_eq!(resume, run[stop_at - 1].t, "the shutdown's own snapshot");
    }
    assert!(resume > 20.0 && resume < FAULT.1, "{after}");
    let mut sub = AlarmStream::connect(&s.url, ADMIN, None).await.unwrap();
    let mut ws = VehicleStream::connect(&s.url, "ugv1", &token, true)
        .await
        .unwrap();
    assert_eq!(ws.resume_after, Some(resume));
    let from = run.iter().position(|x| x.t > resume).unwrap();
    stream(&mut ws, &run[from..]).await;
    let raised = tokio::time::timeout(Duration::from_secs(10), async {
        loop {
            let e = sub.next_alarm().await.unwrap();
            if e.event == ugv_fdi::alarm::EventKind::Raised {
                return e.alarm;
            }
        }
    })
    .await
    .expect("a raise after the restart");
    assert_eq!(
        raised.kind,
        ugv_fdi::alarm::AlarmKind::Actuator(FAULT.0),
        "{raised:?}"
    );
    let t = raised.raised_t.unwrap();
    assert!(
        (FAULT.1..=FAULT.1 + 2.0).contains(&t),
        "isolated at {t}, the fault at {}",
        FAULT.1
    );
    ws.close().await;
    drop(s);
}

async fn a_server_stopped_before_a_fault_goes_on_watching_after_it(db: Database) {
    run_across_a_restart(&db, false).await;
}

async fn a_server_killed_before_a_fault_goes_on_watching_from_its_last_snapshot(db: Database) {
    run_across_a_restart(&db, true).await;
}
