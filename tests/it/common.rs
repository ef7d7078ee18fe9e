//! A real server on an ephemeral port with a scratch database (SQLite or PostgreSQL), and
//! helpers around it. Server tests are written once as `async fn NAME(db: Database)` and run
//! on both backends by `ugv_fdi::on_both_backends!`.
#![allow(dead_code)]

use serde_json::{Value, json};
use std::time::Duration;
use tokio::sync::oneshot;
use ugv_fdi::client::AlarmStream;
use ugv_fdi::client::drive;
use ugv_fdi::dynamics::ActuatorFault;
use ugv_fdi::dynamics::Sample;
use ugv_fdi::server::store::Database;
use ugv_fdi::server::{self, ServerConfig};
use ugv_fdi::sim::trajectory::Trajectory;
use ugv_fdi::sim::{SimConfig, Simulator};

pub const ADMIN: &str = "admin-secret";

pub struct TestServer {
    pub url: String,
    pub db: Database,
    stop: Option<oneshot::Sender<()>>,
    task: Option<tokio::task::JoinHandle<Result<(), server::ServerError>>>,
}

pub fn config(db: &Database) -> ServerConfig {
    let mut c = ServerConfig {
        db: db.clone(),
        stale_after: Duration::from_secs(30),
        ..ServerConfig::default()
    };
    c.api.admin_token = Some(ADMIN.into());
    c
}

impl TestServer {
    pub async fn start(cfg: ServerConfig) -> Self {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let url = format!("http://{}", listener.local_addr().unwrap());
        let (tx, rx) = oneshot::channel();
        let db = cfg.db.clone();
        let task = tokio::spawn(server::run(listener, cfg, async {
            let _ = rx.await;
        }));
        Self {
            url,
            db,
            stop: Some(tx),
            task: Some(task),
        }
    }

    /// Graceful shutdown; returns once the server has committed everything and exited.
    pub async fn stop(mut self) {
        if let Some(tx) = self.stop.take() {
            let _ = tx.send(());
        }
        if let Some(t) = self.task.take() {
            t.await.unwrap().unwrap();
        }
    }

    pub fn api(&self, path: &str) -> String {
        format!("{}/api/v1{path}", self.url)
    }
}

/// The next alarm event, as the JSON the stream carries it in (without its `type`).
pub async fn next_json(sub: &mut AlarmStream) -> Value {
    serde_json::to_value(sub.next_alarm().await.unwrap()).unwrap()
}

/// The Prometheus text of the server at `base` (`http://HOST:PORT`).
pub async fn metrics_text(base: &str) -> String {
    http()
        .get(format!("{base}/metrics"))
        .send()
        .await
        .unwrap()
        .text()
        .await
        .unwrap()
}

/// The value of one series (name and labels, as rendered) in a Prometheus text.
pub fn sample(text: &str, series: &str) -> f64 {
    text.lines()
        .find_map(|l| l.strip_prefix(series)?.strip_prefix(' '))
        .unwrap_or_else(|| panic!("{series} missing in\n{text}"))
        .parse()
        .unwrap()
}

/// Every series of a Prometheus text (name and labels, without values), with each `le` as
/// the number it is (a library may spell 2.5e-7 as `0.00000025…`); comments and `# EOF` left
/// out.
pub fn series(text: &str) -> std::collections::BTreeSet<String> {
    text.lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .map(|l| {
            let s = l.rsplit_once(' ').map_or(l, |(s, _)| s);
            match s.split_once("le=\"") {
                Some((head, rest)) => {
                    let (le, tail) = rest.split_once('"').unwrap();
                    let le = match le {
                        "+Inf" => le.to_string(),
                        _ => format!("{:e}", le.parse::<f64>().unwrap()),
                    };
                    format!("{head}le=\"{le}\"{tail}")
                }
                None => s.to_string(),
            }
        })
        .collect()
}

/// The series of `tests/data/NAME`, as [`series`] reads them.
pub fn series_file(name: &str) -> std::collections::BTreeSet<String> {
    let path = format!("{}/tests/data/{name}", env!("CARGO_MANIFEST_DIR"));
    series(&std::fs::read_to_string(path).unwrap())
}

/// The value of one series of the server at `base`.
pub async fn metric(base: &str, series: &str) -> f64 {
    sample(&metrics_text(base).await, series)
}

pub fn http() -> reqwest::Client {
    reqwest::Client::new()
}

/// Posts samples to a vehicle's batch endpoint, 500 at a time; every sample of each batch
/// must be accepted.
pub async fn post_samples(s: &TestServer, id: &str, token: &str, samples: &[Sample]) {
    for chunk in samples.chunks(500) {
        let r = http()
            .post(s.api(&format!("/vehicles/{id}/samples")))
            .bearer_auth(token)
            .json(&chunk)
            .send()
            .await
            .unwrap();
        let status = r.status();
        let body: Value = r.json().await.unwrap();
        assert_eq!(status, 200, "{body}");
        assert_eq!(body["accepted"], chunk.len(), "{body}");
    }
}

/// The paper's five-UGV swarm streamed to `s` at 15× speed, in the background: ugv2 and ugv5
/// fault at 50 s of its time.
pub fn paper_swarm_at_15x(
    s: &TestServer,
    duration: f64,
    binary: bool,
) -> tokio::task::JoinHandle<Result<drive::Report, drive::DriveError>> {
    let conn = drive::Connection {
        servers: vec![s.url.clone()],
        admin_token: Some(ADMIN.into()),
        pace: drive::Pace::Speed(15.0),
        binary,
        progress: false,
        on_alarm: None,
    };
    tokio::spawn(drive::run(
        conn,
        ugv_fdi::sim::formation::paper_swarm(duration, 3),
    ))
}

/// Registers a vehicle and returns its device token.
pub async fn register(s: &TestServer, id: &str, config: Value) -> String {
    let r = http()
        .put(s.api(&format!("/vehicles/{id}")))
        .bearer_auth(ADMIN)
        .json(&config)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 201, "{}", r.text().await.unwrap());
    let v: Value = r.json().await.unwrap();
    v["token"].as_str().unwrap().to_string()
}

/// An operator's GET: the status and the body (null when it is not JSON).
pub async fn get_with_status(s: &TestServer, path: &str) -> (u16, Value) {
    let r = http()
        .get(s.api(path))
        .bearer_auth(ADMIN)
        .send()
        .await
        .unwrap();
    (r.status().as_u16(), r.json().await.unwrap_or(Value::Null))
}

pub async fn get_json(s: &TestServer, path: &str) -> Value {
    let (status, body) = get_with_status(s, path).await;
    assert_eq!(status, 200, "{path}: {body}");
    body
}

/// A faulted run: circle at 1 m/s, actuator 3 biased by 0.4 N·m from 15 s to 25 s.
pub fn faulted_run(seed: u64, duration: f64) -> Vec<Sample> {
    let mut cfg = SimConfig::new(Trajectory::turning_circle(2.0, 1.0));
    cfg.duration = duration;
    cfg.seed = seed;
    cfg.faults.push(ActuatorFault::bias(3, 15.0, 0.4));
    cfg.faults.push(ActuatorFault::bias(3, 25.0, -0.4));
    Simulator::new(cfg).map(|r| r.sample).collect()
}

pub fn default_config() -> Value {
    json!({"friction": 1.2})
}

/// Waits for a condition with a generous limit (liveness, not speed).
pub async fn eventually<F, Fut>(what: &str, mut f: F)
where
    F: FnMut() -> Fut,
    Fut: Future<Output = bool>,
{
    eventually_some(what, || {
        let done = f();
        async move { done.await.then_some(()) }
    })
    .await
}

/// The first `Some` of `f`, waited for with the same limit as [`eventually`].
pub async fn eventually_some<T, F, Fut>(what: &str, mut f: F) -> T
where
    F: FnMut() -> Fut,
    Fut: Future<Output = Option<T>>,
{
    for _ in 0..400 {
        if let Some(v) = f().await {
            return v;
        }
        tokio::time::sleep(Duration::from_millis(25)).await;
    }
    panic!("timed out waiting for {what}");
}

/// The last lines a server process wrote (stdout and stderr), to show when it misbehaves.
#[derive(Clone, Default)]
pub struct ProcessLog(std::sync::Arc<std::sync::Mutex<std::collections::VecDeque<String>>>);

impl ProcessLog {
    const KEPT: usize = 60;

    fn push(&self, line: String) {
        let mut lines = self.0.lock().unwrap_or_else(|e| e.into_inner());
        if lines.len() == Self::KEPT {
            lines.pop_front();
        }
        lines.push_back(line);
    }

    /// The lines kept, oldest first, one a line.
    pub fn tail(&self) -> String {
        let lines = self.0.lock().unwrap_or_else(|e| e.into_inner());
        lines
            .iter()
            .map(String::as_str)
            .collect::<Vec<_>>()
            .join("\n")
    }
}

/// `ugv-fdi serve ARGS` in a process of its own (killed when dropped), with `RUST_LOG=log`;
/// returns it, the URL it listens on, read from its log, and the last lines of its output.
/// The rest of its output is drained (or a full pipe would stall it); with `echo`, its
/// warnings and errors, the lines holding `echo.1` and all of its stderr go to stderr,
/// prefixed with `echo.0`.
pub async fn serve_process(
    args: &[&str],
    log: &str,
    echo: Option<(String, &'static str)>,
) -> (tokio::process::Child, String, ProcessLog) {
    use tokio::io::{AsyncBufReadExt, BufReader};
    let mut child = tokio::process::Command::new(env!("CARGO_BIN_EXE_ugv-fdi"))
        .arg("serve")
        .args(args)
        .env("RUST_LOG", log)
        .env_remove("UGV_FDI_ADMIN_TOKEN")
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .kill_on_drop(true)
        .spawn()
        .unwrap();
    let kept = ProcessLog::default();
    let mut errors = BufReader::new(child.stderr.take().unwrap()).lines();
    let (tag, also) = match echo {
        Some((tag, also)) => (Some(tag), also),
        None => (None, ""),
    };
    tokio::spawn({
        let (kept, tag) = (kept.clone(), tag.clone());
        async move {
            while let Ok(Some(line)) = errors.next_line().await {
                if let Some(tag) = &tag {
                    eprintln!("[{tag}] {line}");
                }
                kept.push(format!("stderr: {line}"));
            }
        }
    });
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let url = tokio::time::timeout(Duration::from_secs(30), async {
        while let Some(line) = lines.next_line().await.unwrap() {
            kept.push(line.clone());
            if let Some(rest) = line.split("listening on ").nth(1) {
                return rest.split_whitespace().next().unwrap().to_string();
            }
        }
        panic!("the server ended before listening:\n{}", kept.tail());
    })
    .await
    .unwrap_or_else(|_| panic!("the server did not listen within 30 s:\n{}", kept.tail()));
    tokio::spawn({
        let kept = kept.clone();
        async move {
            while let Ok(Some(line)) = lines.next_line().await {
                if let Some(tag) = &tag
                    && (line.contains("WARN") || line.contains("ERROR") || line.contains(also))
                {
                    eprintln!("[{tag}] {line}");
                }
                kept.push(line);
            }
        }
    });
    (child, url, kept)
}

/// An operator's GET of `path` under `/api/v1` of the server at `base`, as JSON.
pub async fn get_json_at(base: &str, path: &str) -> Value {
    http()
        .get(format!("{base}/api/v1{path}"))
        .bearer_auth(ADMIN)
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap()
}

/// Makes a named token with the bootstrap admin (`{"name", "role", ...}`): its id and secret.
pub async fn make_token(s: &TestServer, body: Value) -> (i64, String) {
    let r = http()
        .post(s.api("/tokens"))
        .bearer_auth(ADMIN)
        .json(&body)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 201, "{}", r.text().await.unwrap());
    let v: Value = r.json().await.unwrap();
    assert_eq!(v["name"], body["name"]);
    assert_eq!(v["role"], body["role"]);
    (
        v["id"].as_i64().unwrap(),
        v["token"].as_str().unwrap().into(),
    )
}
