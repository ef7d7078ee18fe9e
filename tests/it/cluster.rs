//! The cluster (`serve --cluster`): real `ugv-fdi serve` processes on the machine's NATS
//! JetStream and PostgreSQL, each test in its own cluster name (stream and buckets) and
//! database, removed at the end. A node is killed with SIGKILL, as a crashed box would be.

use crate::common::ADMIN;
use serde_json::Value;
use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use ugv_fdi::alarm::{AlarmKind, EventKind};
use ugv_fdi::client::{AlarmStream, drive};
use ugv_fdi::server::store::Backend;
use ugv_fdi::server::store::Database;
use ugv_fdi::server::store::scratch::ScratchDatabase;

const NATS: &str = "nats://127.0.0.1:4222";
/// Short leases, so that a dead node's partitions move within a couple of seconds.
const LEASE_TTL: &str = "1.5";

/// The machine's NATS for the tests.
fn nats_url() -> String {
    std::env::var("UGV_FDI_TEST_NATS").unwrap_or_else(|_| NATS.into())
}

/// NATS at `url`, or a loud SKIPPED line (a failure under `CI=true`).
async fn nats(label: &str, url: &str) -> Option<async_nats::Client> {
    match async_nats::connect(url).await {
        Ok(c) => Some(c),
        Err(e) if std::env::var("CI").as_deref() == Ok("true") => {
            panic!("CI=true and the cluster tests cannot reach NATS at {url}: {e}")
        }
        Err(e) => {
            eprintln!(
                "\n******** SKIPPED {label}: NATS at {url}: {e} (set UGV_FDI_TEST_NATS) ********\n"
            );
            None
        }
    }
}

struct Node {
    child: tokio::process::Child,
    url: String,
    id: String,
    log: crate::common::ProcessLog,
}

impl Node {
    /// `/healthz`, asked as a supervisor's probe would: a request that fails is tried again
    /// a few times, and then the failure comes with the node's last output (a node that
    /// exited says why there).
    async fn health(&self) -> Value {
        let mut tries = 0;
        loop {
            match reqwest::get(format!("{}/healthz", self.url)).await {
                Ok(r) => return r.json().await.unwrap(),
                Err(e) if tries < 5 => {
                    eprintln!("{}: /healthz: {e}; trying again", self.id);
                    tries += 1;
                    tokio::time::sleep(Duration::from_millis(200)).await;
                }
                Err(e) => panic!(
                    "{} at {}: /healthz: {e:?}\nits last output:\n{}",
                    self.id,
                    self.url,
                    self.log.tail()
                ),
            }
        }
    }
}

/// One cluster at a time: three nodes of one test already load two cores, and five clusters
/// at once (13 nodes beside the other tests) starve nodes past their 1.5 s leases, which
/// then move between live nodes, as they should on so slow a machine, and the tests that
/// count moves see more than they caused.
static ONE_CLUSTER_AT_A_TIME: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

/// Nodes of one cluster, its database and its NATS names.
struct Cluster {
    name: String,
    nats_url: String,
    db: ScratchDatabase,
    nats: async_nats::Client,
    nodes: Vec<Option<Node>>,
    args: Vec<String>,
    /// Held until the nodes are gone (fields drop in order).
    _turn: tokio::sync::MutexGuard<'static, ()>,
}

impl Cluster {
    /// `n` nodes, each started with `args` besides the cluster's own; `None` when skipped.
    async fn start(label: &str, n: usize, args: &[&str]) -> Option<Self> {
        Self::start_on(&nats_url(), label, n, args).await
    }

    /// The same on the NATS at `url`.
    async fn start_on(url: &str, label: &str, n: usize, args: &[&str]) -> Option<Self> {
        let nats = nats(label, url).await?;
        let db = ScratchDatabase::for_test(Backend::Postgres, label).await?;
        let turn = ONE_CLUSTER_AT_A_TIME.lock().await;
        // One test leaves the name to the database, as an operator would.
        let name = match label {
            "cluster-registry" => String::new(),
            _ => format!("it_{}_{}", label.replace('-', "_"), std::process::id()),
        };
        let mut c = Self {
            name,
            nats_url: url.to_string(),
            db,
            nats,
            nodes: Vec::new(),
            args: args.iter().map(|a| a.to_string()).collect(),
            _turn: turn,
        };
        for _ in 0..n {
            c.add_node().await;
            if c.name.is_empty() {
                let h = c.live().next().unwrap().health().await;
                c.name = h["cluster"]["name"].as_str().unwrap().to_string();
                assert!(c.name.starts_with("ugv-fdi-"), "{h}");
            }
        }
        c.wait_until_settled().await;
        Some(c)
    }

    /// Starts one more node.
    async fn add_node(&mut self) -> usize {
        let k = self.nodes.len();
        let id = format!("n{}", k + 1);
        let db = match self.db.database() {
            Database::Postgres(u) => u.clone(),
            Database::Sqlite(_) => unreachable!("a cluster runs on PostgreSQL"),
        };
        let mut args = vec!["--bind", "127.0.0.1:0", "--db", &db, "--admin-token", ADMIN];
        args.extend(["--cluster", &self.nats_url, "--node-id", &id]);
        args.extend(["--lease-ttl", LEASE_TTL, "--partitions", "16"]);
        if !self.name.is_empty() {
            args.extend(["--cluster-name", &self.name]);
        }
        args.extend(self.args.iter().map(String::as_str));
        let echo = Some((id.clone(), "cluster:"));
        let (child, url, log) =
            crate::common::serve_process(&args, "ugv_fdi=info,warn", echo).await;
        self.nodes.push(Some(Node {
            child,
            url,
            id,
            log,
        }));
        k
    }

    fn live(&self) -> impl Iterator<Item = &Node> {
        self.nodes.iter().flatten()
    }

    fn urls(&self) -> Vec<String> {
        self.live().map(|n| n.url.clone()).collect()
    }

    /// SIGKILL: no handover, no last snapshot, leases left to expire.
    async fn kill(&mut self, k: usize) {
        let mut node = self.nodes[k].take().expect("a live node");
        node.child.kill().await.unwrap();
        eprintln!("killed {}", node.id);
    }

    /// SIGTERM, and the node's exit: a clean shutdown.
    async fn stop(&mut self, k: usize) {
        let mut node = self.nodes[k].take().expect("a live node");
        let pid = node.child.id().unwrap().to_string();
        let sent = std::process::Command::new("kill")
            .args(["-TERM", &pid])
            .status()
            .unwrap();
        assert!(sent.success());
        let exit = tokio::time::timeout(Duration::from_secs(30), node.child.wait()).await;
        assert!(
            exit.expect("the node stops").unwrap().success(),
            "{} did not stop cleanly",
            node.id
        );
        eprintln!("stopped {}", node.id);
    }

    /// The index of the node whose actor processes `vehicle`.
    async fn processing(&self, vehicle: &str) -> usize {
        let end = Instant::now() + Duration::from_secs(10);
        loop {
            let s = get(
                &self.live().next().unwrap().url,
                &format!("/vehicles/{vehicle}"),
            )
            .await;
            if let Some(id) = s["processed_by"].as_str() {
                return self
                    .nodes
                    .iter()
                    .position(|n| n.as_ref().is_some_and(|n| n.id == id))
                    .unwrap();
            }
            assert!(Instant::now() < end, "nobody processes {vehicle}: {s}");
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }

    /// Until every live node holds the leases it should, and they cover every partition.
    async fn wait_until_settled(&self) {
        let end = Instant::now() + Duration::from_secs(20);
        loop {
            let mut owned = 0;
            let mut held = true;
            for n in self.live() {
                let h = n.health().await;
                held &= h["cluster"]["leases_held"] == true;
                owned += h["cluster"]["partitions_owned"].as_u64().unwrap_or(0);
            }
            if held && owned == 16 {
                return;
            }
            assert!(
                Instant::now() < end,
                "the leases did not settle ({owned} of 16 owned)"
            );
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }

    /// A counter of every live node's `/metrics`, summed.
    async fn metric(&self, name: &str) -> u64 {
        let mut sum = 0.0;
        for n in self.live() {
            let series = format!("ugv_fdi_{name}{{node=\"{}\"}}", n.id);
            sum += crate::common::metric(&n.url, &series).await;
        }
        sum as u64
    }

    /// Stops the nodes and removes the cluster's stream and buckets.
    async fn finish(mut self) {
        for n in self.nodes.iter_mut().flatten() {
            let _ = n.child.kill().await;
        }
        let js = async_nats::jetstream::new(self.nats.clone());
        let _ = js.delete_stream(format!("{}_samples", self.name)).await;
        for b in ["leases", "nodes", "snapshots", "statuses", "vehicles"] {
            let _ = js.delete_stream(format!("KV_{}_{b}", self.name)).await;
        }
    }
}

use crate::common::get_json_at as get;

/// The paper's swarm at `speed`×, its vehicles round-robin over the nodes.
fn swarm(
    c: &Cluster,
    speed: f64,
) -> tokio::task::JoinHandle<Result<drive::Report, drive::DriveError>> {
    let conn = drive::Connection {
        servers: c.urls(),
        admin_token: Some(ADMIN.into()),
        pace: drive::Pace::Speed(speed),
        binary: true,
        progress: false,
        on_alarm: None,
    };
    tokio::spawn(drive::run(
        conn,
        ugv_fdi::sim::formation::paper_swarm(80.0, 3),
    ))
}

/// Until `vehicle` has been processed up to vehicle time `t`, read on any live node.
async fn wait_for_time(c: &Cluster, vehicle: &str, t: f64) {
    let end = Instant::now() + Duration::from_secs(60);
    loop {
        let s = get(
            &c.live().next().unwrap().url,
            &format!("/vehicles/{vehicle}"),
        )
        .await;
        if s["last_t"].as_f64().is_some_and(|last| last >= t) {
            return;
        }
        assert!(Instant::now() < end, "{vehicle} never reached t = {t}: {s}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// Every event of the alarm log, replayed from a node's `/alarms/stream?since_seq=0`.
/// (seq, event, vehicle, kind, raised_t, the fault's size as a string) of every event.
type Logged = (i64, EventKind, String, AlarmKind, Option<f64>, String);

async fn event_log(base: &str) -> Vec<Logged> {
    let mut ws = AlarmStream::connect(base, ADMIN, Some(0)).await.unwrap();
    let mut events = Vec::new();
    while let Ok(Ok(e)) = tokio::time::timeout(Duration::from_millis(500), ws.next_alarm()).await {
        events.push((
            e.seq,
            e.event,
            e.alarm.vehicle.clone(),
            e.alarm.kind,
            e.alarm.raised_t,
            format!("{:?}", e.alarm.magnitude),
        ));
    }
    events
}

/// The fault alarms in a node's history: (vehicle, kind, raised_t).
async fn fault_history(base: &str) -> Vec<(String, AlarmKind, f64)> {
    let page = get(base, "/alarms?kind=actuator_fault&limit=100").await;
    let mut v: Vec<_> = page["items"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| {
            let alarm: ugv_fdi::alarm::Alarm = serde_json::from_value(a.clone()).unwrap();
            (alarm.vehicle, alarm.kind, alarm.raised_t.unwrap())
        })
        .collect();
    v.sort_by(|a, b| a.0.cmp(&b.0));
    v
}

/// Exactly ugv2/actuator 2 and ugv5/actuator 3, each raised once, within 2 s of 50 s; the
/// same history on every live node, and each raise once in the event log with no update.
async fn assert_the_two_faults_once(c: &Cluster) {
    let mut histories = Vec::new();
    for n in c.live() {
        histories.push(fault_history(&n.url).await);
    }
    let h = &histories[0];
    assert_eq!(h.len(), 2, "{h:?}");
    assert_eq!((h[0].0.as_str(), h[0].1), ("ugv2", AlarmKind::Actuator(2)));
    assert_eq!((h[1].0.as_str(), h[1].1), ("ugv5", AlarmKind::Actuator(3)));
    for (_, _, t) in h {
        assert!((50.0..=52.0).contains(t), "raised at {t}");
    }
    assert!(
        histories.iter().all(|x| x == h),
        "the nodes disagree: {histories:?}"
    );
    let log = event_log(&c.live().next().unwrap().url).await;
    let faults: Vec<_> = log.iter().filter(|e| e.3.is_fault()).collect();
    let raised = faults.iter().filter(|e| e.1 == EventKind::Raised).count();
    assert_eq!(raised, 2, "{faults:?}");
    // Updates are the faults' sizes, each a new one: a change committed twice (a raise
    // replayed as a refresh, or a resize) would repeat its alarm's size.
    for (i, e) in faults.iter().enumerate() {
        if e.1 == EventKind::Updated {
            let same = |f: &&&Logged| f.2 == e.2 && f.3 == e.3 && f.5 == e.5;
            assert!(
                !faults[..i].iter().any(|f| same(&f)),
                "{e:?} repeats: {faults:?}"
            );
            assert!(e.5.starts_with("Some"), "{e:?}");
        }
    }
    // The log has no gap: seqs 1..=n.
    for (i, e) in log.iter().enumerate() {
        assert_eq!(e.0, i as i64 + 1, "{log:?}");
    }
}

/// Every vehicle's samples processed once: the mirrors on every node say 8,001 (80 s at
/// 100 Hz, the first at t = 0).
async fn assert_every_sample_processed_once(c: &Cluster) {
    let end = Instant::now() + Duration::from_secs(10);
    loop {
        let mut counts: HashMap<String, Vec<u64>> = HashMap::new();
        for n in c.live() {
            let page = get(&n.url, "/vehicles").await;
            for v in page["items"].as_array().unwrap() {
                counts
                    .entry(v["id"].as_str().unwrap().to_string())
                    .or_default()
                    .push(v["samples_processed"].as_u64().unwrap());
            }
        }
        let live = c.live().count();
        let done = counts.len() == 5
            && counts
                .values()
                .all(|v| v.len() == live && v.iter().all(|&n| n == 8001));
        if done {
            return;
        }
        assert!(Instant::now() < end, "samples processed: {counts:?}");
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

/// A live subscriber on a node: the fault alarms raised it has received, (vehicle, kind).
struct Subscriber {
    raised: Arc<Mutex<Vec<(String, AlarmKind)>>>,
    task: tokio::task::JoinHandle<()>,
}

fn subscribe(base: &str) -> Subscriber {
    let base = base.to_string();
    let raised: Arc<Mutex<Vec<(String, AlarmKind)>>> = Arc::default();
    let into = raised.clone();
    let task = tokio::spawn(async move {
        let mut ws = AlarmStream::connect(&base, ADMIN, None).await.unwrap();
        while let Ok(e) = ws.next_alarm().await {
            if e.event == EventKind::Raised && e.alarm.kind.is_fault() {
                into.lock().unwrap().push((e.alarm.vehicle, e.alarm.kind));
            }
        }
    });
    Subscriber { raised, task }
}

impl Subscriber {
    fn received(self) -> Vec<(String, AlarmKind)> {
        self.task.abort();
        let mut v = self.raised.lock().unwrap().clone();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        v
    }
}

/// The swarm at 5×; once ugv2 reached vehicle time `t`, SIGKILL of the node processing it.
/// Its vehicles move to the others; then the alarms and the samples are checked. Returns
/// the node killed.
async fn swarm_losing_the_node_of_ugv2_at(c: &mut Cluster, t: f64) -> usize {
    let run = swarm(c, 5.0);
    wait_for_time(c, "ugv2", t).await;
    let victim = c.processing("ugv2").await;
    c.kill(victim).await;
    let report = run
        .await
        .unwrap()
        .expect("the vehicles reconnect to the other nodes");
    assert!(report.agree(), "{}", report.table());
    assert_the_two_faults_once(c).await;
    assert_every_sample_processed_once(c).await;
    victim
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn three_nodes_lose_one_before_the_faults_and_raise_each_once() {
    let Some(mut c) = Cluster::start("cluster-kill-before", 3, &["--snapshot-every", "1"]).await
    else {
        return;
    };
    let subscribers: Vec<_> = c.live().map(|n| subscribe(&n.url)).collect();
    // ugv2's partition moves, restored from its snapshot.
    let victim = swarm_losing_the_node_of_ugv2_at(&mut c, 40.0).await;
    // A node's own series, as the hand-written text had them (tests/data, from ea91613).
    let node = c.live().next().unwrap();
    let own: std::collections::BTreeSet<String> =
        crate::common::series(&crate::common::metrics_text(&node.url).await)
            .into_iter()
            .filter(|s| s.contains("cluster_"))
            .map(|s| s.replace(&format!("node=\"{}\"", node.id), "node=\"n1\""))
            .collect();
    assert_eq!(
        own,
        crate::common::series_file("metrics-cluster-series.txt")
    );
    assert!(c.metric("cluster_vehicles_restored_total").await >= 1);
    assert_eq!(c.metric("cluster_cold_starts_total").await, 0);
    for (k, s) in subscribers.into_iter().enumerate() {
        let raised = s.received();
        if k == victim {
            continue;
        }
        assert_eq!(
            raised,
            [
                ("ugv2".into(), AlarmKind::Actuator(2)),
                ("ugv5".into(), AlarmKind::Actuator(3))
            ],
            "the subscriber on node {}",
            k + 1
        );
    }
    c.finish().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_node_killed_after_the_faults_duplicates_and_loses_no_alarm() {
    // No snapshot before the kill: the new owner replays ugv2 from its first sample, through
    // the raise the dead node had committed.
    let Some(mut c) = Cluster::start("cluster-kill-after", 3, &["--snapshot-every", "600"]).await
    else {
        return;
    };
    swarm_losing_the_node_of_ugv2_at(&mut c, 55.0).await;
    assert!(
        c.metric("cluster_cold_starts_total").await >= 1,
        "ugv2 had no snapshot"
    );
    c.finish().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn nodes_joining_and_leaving_move_partitions_and_no_sample_is_lost_or_doubled() {
    let Some(mut c) = Cluster::start("cluster-join", 3, &["--snapshot-every", "1"]).await else {
        return;
    };
    let run = swarm(&c, 5.0);
    wait_for_time(&c, "ugv1", 30.0).await;
    let k = c.add_node().await;
    c.wait_until_settled().await;
    let joined = c.nodes[k].as_ref().unwrap().health().await;
    assert!(
        joined["cluster"]["partitions_owned"].as_u64().unwrap() > 0,
        "{joined}"
    );
    // The node processing ugv5 leaves as an operator stops it: it hands its partitions over
    // (last snapshots written) before it closes its streams.
    wait_for_time(&c, "ugv5", 55.0).await;
    let leaving = c.processing("ugv5").await;
    c.stop(leaving).await;
    let report = run.await.unwrap().unwrap();
    assert!(report.agree(), "{}", report.table());
    c.wait_until_settled().await;
    assert_the_two_faults_once(&c).await;
    assert_every_sample_processed_once(&c).await;
    assert!(
        c.metric("cluster_releases_total").await >= 1,
        "partitions moved to the new node"
    );
    assert!(c.metric("cluster_vehicles_restored_total").await >= 1);
    assert_eq!(c.metric("cluster_cold_starts_total").await, 0);
    c.finish().await;
}

async fn put(base: &str, id: &str, body: Value) -> (u16, Value) {
    let r = reqwest::Client::new()
        .put(format!("{base}/api/v1/vehicles/{id}"))
        .bearer_auth(ADMIN)
        .json(&body)
        .send()
        .await
        .unwrap();
    (r.status().as_u16(), r.json().await.unwrap_or(Value::Null))
}

async fn post(base: &str, id: &str, token: &str, samples: &[ugv_fdi::dynamics::Sample]) -> Value {
    let r = reqwest::Client::new()
        .post(format!("{base}/api/v1/vehicles/{id}/samples"))
        .bearer_auth(token)
        .json(&samples)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    r.json().await.unwrap()
}

/// Until `check` holds of the vehicle's status on every live node (null: not registered).
async fn until_every_node(c: &Cluster, id: &str, what: &str, check: impl Fn(&Value) -> bool) {
    let end = Instant::now() + Duration::from_secs(15);
    loop {
        let mut seen = Vec::new();
        for n in c.live() {
            let r = reqwest::Client::new()
                .get(format!("{}/api/v1/vehicles/{id}", n.url))
                .bearer_auth(ADMIN)
                .send()
                .await
                .unwrap();
            seen.push(if r.status() == 404 {
                Value::Null
            } else {
                r.json().await.unwrap()
            });
        }
        if seen.iter().all(&check) {
            return;
        }
        assert!(Instant::now() < end, "{what}: {seen:?}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

fn circle(n: usize) -> Vec<ugv_fdi::dynamics::Sample> {
    use ugv_fdi::sim::{SimConfig, Simulator, trajectory::Trajectory};
    let sim = SimConfig::new(Trajectory::turning_circle(2.0, 1.0));
    Simulator::new(sim).take(n).map(|r| r.sample).collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn registrations_changes_and_deletions_reach_every_node_and_the_owner() {
    let Some(c) = Cluster::start("cluster-registry", 2, &["--stale-after", "1"]).await else {
        return;
    };
    let (a, b) = (c.urls()[0].clone(), c.urls()[1].clone());
    // A dotted id: one subject token, one key.
    let id = "ugv.7";
    let (code, reg) = put(&a, id, serde_json::json!({})).await;
    assert_eq!(code, 201, "{reg}");
    let token = reg["token"].as_str().unwrap().to_string();
    let samples = circle(300);
    let ack = post(&b, id, &token, &samples[..200]).await;
    assert_eq!(
        (ack["accepted"].as_u64(), ack["last_t"].as_f64()),
        (Some(200), Some(samples[199].t))
    );
    // Any node resumes the vehicle where the stream ends.
    let ws = ugv_fdi::client::VehicleStream::connect(&a, id, &token, true)
        .await
        .unwrap();
    assert_eq!(ws.resume_after, Some(samples[199].t));
    ws.close().await;
    // Samples that reached the stream through another node after this stream read where to
    // resume (a publish NATS took late, after the vehicle had given up on it): the vehicle
    // sends them again, and they are accepted and held once. (JSON, as they were posted: the
    // same text parses to the same bits.)
    let mut again = ugv_fdi::client::VehicleStream::connect(&a, id, &token, false)
        .await
        .unwrap();
    assert_eq!(again.resume_after, Some(samples[199].t));
    let ack = post(&b, id, &token, &samples[200..220]).await;
    assert_eq!(ack["accepted"], 20, "{ack}");
    let ack = again.send(&samples[200..250]).await.unwrap();
    assert_eq!(
        (ack.accepted, ack.rejected_count, ack.last_t),
        (50, 0, Some(samples[249].t)),
        "{ack:?}"
    );
    again.close().await;
    until_every_node(&c, id, "250 samples shown everywhere", |s| {
        s["samples_processed"] == 250
    })
    .await;
    // The flight recorder is the owner's; every node answers from it.
    let recent = format!("/vehicles/{id}/residuals");
    let (ra, rb) = (get(&a, &recent).await, get(&b, &recent).await);
    assert!(
        ra["points"].as_array().is_some_and(|p| p.len() >= 15),
        "{ra} / {rb}"
    );
    assert_eq!(ra, rb);

    // A new configuration, sent to either node: a fresh detector on the owner, a fresh
    // resume point on every node (the vehicle may restart its clock). A stream open across
    // it carries on under the new registration.
    let mut open = ugv_fdi::client::VehicleStream::connect(&a, id, &token, true)
        .await
        .unwrap();
    let (code, status) = put(&b, id, serde_json::json!({"friction": 0.9})).await;
    assert_eq!(code, 200, "{status}");
    until_every_node(&c, id, "the new configuration everywhere", |s| {
        s["samples_processed"] == 0 && s["config"]["friction"] == 0.9
    })
    .await;
    let ws = ugv_fdi::client::VehicleStream::connect(&b, id, &token, true)
        .await
        .unwrap();
    assert_eq!(ws.resume_after, None);
    ws.close().await;
    let ack = open.send(&samples[..50]).await.unwrap();
    assert_eq!(ack.accepted, 50, "{ack:?}");
    let ack = post(&a, id, &token, &samples[50..100]).await;
    assert_eq!(ack["accepted"], 50, "{ack}");
    until_every_node(&c, id, "100 samples of the new registration", |s| {
        s["samples_processed"] == 100
    })
    .await;

    // Silent for a second: the owner raises stale, every node lists it.
    until_every_node(&c, id, "stale everywhere", |s| s["state"] == "stale").await;
    for base in [&a, &b] {
        let page = get(
            base,
            &format!("/alarms?vehicle={id}&kind=stale&status=ACTIVE"),
        )
        .await;
        assert_eq!(page["items"].as_array().unwrap().len(), 1, "{page}");
    }
    // Deleted through the node that does not process it: gone everywhere, its alarm cleared.
    let owner = c.processing(id).await;
    let other = c.urls()[1 - owner].clone();
    let r = reqwest::Client::new()
        .delete(format!("{other}/api/v1/vehicles/{id}"))
        .bearer_auth(ADMIN)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 204);
    until_every_node(&c, id, "deleted everywhere", Value::is_null).await;
    // The stream still open is told.
    match open.send(&samples[100..110]).await {
        Err(ugv_fdi::client::ClientError::Closed(c)) => assert_eq!(c.code, 1008, "{c:?}"),
        other => panic!("a deleted vehicle's stream goes on: {other:?}"),
    }
    let end = Instant::now() + Duration::from_secs(10);
    loop {
        let page = get(&a, &format!("/alarms?vehicle={id}&status=ACTIVE")).await;
        if page["items"].as_array().unwrap().is_empty() {
            break;
        }
        assert!(
            Instant::now() < end,
            "the deleted vehicle's alarms stay active: {page}"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let r = post_refused(&a, id, &token).await;
    assert_eq!(r, 401);
    c.finish().await;
}

async fn post_refused(base: &str, id: &str, token: &str) -> u16 {
    reqwest::Client::new()
        .post(format!("{base}/api/v1/vehicles/{id}/samples"))
        .bearer_auth(token)
        .json(&circle(1))
        .send()
        .await
        .unwrap()
        .status()
        .as_u16()
}

/// A NATS server of the test's own, on file storage, that the test may stop and start.
struct PrivateNats {
    dir: std::path::PathBuf,
    port: u16,
    child: Option<tokio::process::Child>,
}

impl PrivateNats {
    /// `None` (after a SKIPPED line, a failure under `CI=true`) without `nats-server`.
    async fn start(label: &str) -> Option<Self> {
        let port = {
            let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
            l.local_addr().unwrap().port()
        };
        let dir = std::env::temp_dir().join(format!("ugv-fdi-{label}-{}", std::process::id()));
        let mut n = Self {
            dir,
            port,
            child: None,
        };
        if let Err(e) = n.run() {
            if std::env::var("CI").as_deref() == Ok("true") {
                panic!("CI=true and nats-server cannot start: {e}");
            }
            eprintln!("\n******** SKIPPED {label}: nats-server: {e} ********\n");
            return None;
        }
        n.wait_until_up().await;
        Some(n)
    }

    fn url(&self) -> String {
        format!("nats://127.0.0.1:{}", self.port)
    }

    fn run(&mut self) -> std::io::Result<()> {
        let child = tokio::process::Command::new("nats-server")
            .args(["-js", "-a", "127.0.0.1", "-p", &self.port.to_string()])
            .arg("-sd")
            .arg(&self.dir)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .kill_on_drop(true)
            .spawn()?;
        self.child = Some(child);
        Ok(())
    }

    async fn wait_until_up(&self) {
        let end = Instant::now() + Duration::from_secs(10);
        while async_nats::connect(self.url()).await.is_err() {
            assert!(Instant::now() < end, "nats-server did not come up");
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    async fn stop(&mut self) {
        if let Some(mut c) = self.child.take() {
            c.kill().await.unwrap();
        }
    }
}

impl Drop for PrivateNats {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_nats_restart_mid_run_loses_no_sample_and_no_alarm() {
    let Some(mut nats) = PrivateNats::start("cluster-nats-restart").await else {
        return;
    };
    let url = nats.url();
    let Some(c) =
        Cluster::start_on(&url, "cluster-nats-restart", 2, &["--snapshot-every", "1"]).await
    else {
        return;
    };
    let run = swarm(&c, 5.0);
    wait_for_time(&c, "ugv1", 30.0).await;
    // Three seconds without NATS: publishes fail (1011), leases lapse, then all comes back.
    nats.stop().await;
    tokio::time::sleep(Duration::from_secs(3)).await;
    nats.run().unwrap();
    nats.wait_until_up().await;
    let report = run
        .await
        .unwrap()
        .expect("the vehicles reconnect once NATS is back");
    assert!(report.agree(), "{}", report.table());
    c.wait_until_settled().await;
    assert_the_two_faults_once(&c).await;
    assert_every_sample_processed_once(&c).await;
    c.finish().await;
    nats.stop().await;
}

/// A robot on Zenoh (tests/ros2/robot.py, listening) and two nodes that connect to it: only
/// the node whose actor runs the vehicle consumes its topics. That node is SIGKILLed before
/// the fault; the other takes the vehicle, and its topics with it, and the fault is isolated
/// once, with nothing processed twice.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_robots_topics_move_with_its_vehicle_when_the_node_consuming_them_is_killed() {
    use crate::ros2_live::{actuator_faults, bound, free_port, python, spawn_robot, tempdir};
    let label = "cluster-ros2";
    let Some(python) = python(label) else { return };
    let dir = tempdir();
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let go = dir.join("go");
    let robot = serde_json::json!({
        "listen": [endpoint],
        "robots": [{"namespace": "/robot7", "layout": "rmw_zenoh", "domain": 0}],
        "until": 40.0,
        "speed": 4.0,
        "seed": 7,
        "go_file": go,
        "linger": 3.0,
    });
    let robot = spawn_robot(&python, &dir, robot);
    let Some(mut c) = Cluster::start(label, 2, &["--zenoh", &endpoint]).await else {
        return;
    };
    let first = c.live().next().unwrap().url.clone();
    let r = crate::common::http()
        .put(format!("{first}/api/v1/vehicles/robot7"))
        .bearer_auth(ADMIN)
        .json(&bound("/robot7"))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 201, "{}", r.text().await.unwrap());
    let owner = c.processing("robot7").await;
    // Both nodes have met the robot, and the owner has subscribed (its first verdict, STALE,
    // reaches the robot through the same session).
    tokio::time::sleep(Duration::from_secs(2)).await;
    std::fs::write(&go, "go").unwrap();
    // Ten seconds of the drive (2.5 s here), then the consuming node dies.
    let end = Instant::now() + Duration::from_secs(30);
    let started = loop {
        let s = get(&first, "/vehicles/robot7").await;
        if let Some(t) = s["last_t"].as_f64() {
            break t;
        }
        assert!(Instant::now() < end, "no sample arrived: {s}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    wait_for_time(&c, "robot7", started + 10.0).await;
    // One node at a time: the other has received none of the robot's messages.
    let other = c.nodes[1 - owner].as_ref().unwrap().url.clone();
    let received = r#"ugv_fdi_ros2_messages_total{vehicle="robot7",outcome="received"}"#;
    let owners = crate::common::metrics_text(&c.nodes[owner].as_ref().unwrap().url).await;
    assert!(crate::common::sample(&owners, received) > 0.0, "{owners}");
    let others = crate::common::metrics_text(&other).await;
    assert!(!others.contains(received), "{others}");
    c.kill(owner).await;
    let out = tokio::time::timeout(Duration::from_secs(90), robot.wait_with_output())
        .await
        .expect("the robot finished")
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out: Value = serde_json::from_slice(&out.stdout).unwrap();
    let survivor = c.live().next().unwrap().url.clone();
    let alarms = get(&survivor, "/alarms?vehicle=robot7").await;
    let faults = actuator_faults(&alarms);
    assert_eq!(faults.len(), 1, "isolated once: {alarms}");
    assert_eq!(faults[0].0, 2, "{alarms}");
    let base = out["base_ns"].as_f64().unwrap() / 1e9;
    assert!((30.0..=32.0).contains(&(faults[0].1 - base)), "{alarms}");
    let status = get(&survivor, "/vehicles/robot7").await;
    assert_ne!(
        status["processed_by"].as_str(),
        Some(format!("n{}", owner + 1).as_str()),
        "{status}"
    );
    // Nothing twice: every sample the detector took was a new one (a repeat is refused as
    // time not increasing), and no more than the robot sent.
    let pairs = out["published"]["pairs"].as_u64().unwrap();
    assert_eq!(status["samples_rejected"], 0, "{status}");
    assert!(
        status["samples_processed"].as_u64().unwrap() <= pairs,
        "{status}"
    );
    assert_eq!(status["ros2"]["layout"], "rmw_zenoh", "{status}");
    // The new owner's verdict reached the robot: wheel 2 ERROR.
    let last = &out["diagnostics"]["/robot7"]["last"];
    assert_eq!(last[1]["level"], 2, "{last}");
    assert_eq!(last[0]["level"], 0, "{last}");
    c.finish().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tokens_silences_and_service_states_reach_every_node() {
    let Some(c) = Cluster::start("cluster-access", 2, &[]).await else {
        return;
    };
    let (a, b) = (c.urls()[0].clone(), c.urls()[1].clone());
    let http = reqwest::Client::new();
    let r = http
        .post(format!("{a}/api/v1/tokens"))
        .bearer_auth(ADMIN)
        .json(&serde_json::json!({"name": "nina", "role": "viewer"}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 201);
    let made: Value = r.json().await.unwrap();
    let nina = made["token"].as_str().unwrap().to_string();
    // Made on a, known on b at its first use.
    let r = http
        .get(format!("{b}/api/v1/whoami"))
        .bearer_auth(&nina)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    assert_eq!(r.json::<Value>().await.unwrap()["name"], "nina");
    // Revoked on a: nina's alarm stream on b closes with 1008.
    let mut stream = AlarmStream::connect(&b, &nina, None).await.unwrap();
    let r = http
        .delete(format!("{a}/api/v1/tokens/{}", made["id"]))
        .bearer_auth(ADMIN)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 204);
    let closed = tokio::time::timeout(Duration::from_secs(5), stream.next_alarm())
        .await
        .expect("closed within a second or so");
    match closed {
        Err(ugv_fdi::client::ClientError::Closed(c)) => {
            assert_eq!((c.code, c.reason.as_str()), (1008, "token revoked"))
        }
        other => panic!("expected a close, got {other:?}"),
    }
    // A silence made on a is listed on b; a service state set on a is the vehicle's on
    // every node, whichever owns it.
    let (code, _) = put(&a, "svc-1", serde_json::json!({})).await;
    assert_eq!(code, 201);
    let ends = ugv_fdi::server::clock::format_system_time(
        std::time::SystemTime::now() + Duration::from_secs(600),
    );
    let r = http
        .post(format!("{a}/api/v1/silences"))
        .bearer_auth(ADMIN)
        .json(&serde_json::json!({"vehicle": "svc-*", "ends_at": ends, "comment": "cluster"}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 201);
    let end = Instant::now() + Duration::from_secs(10);
    loop {
        let v: Value = http
            .get(format!("{b}/api/v1/silences"))
            .bearer_auth(ADMIN)
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        if v["items"].as_array().unwrap().len() == 1 {
            break;
        }
        assert!(Instant::now() < end, "the silence never reached b: {v}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let r = http
        .put(format!("{a}/api/v1/vehicles/svc-1/service"))
        .bearer_auth(ADMIN)
        .json(&serde_json::json!({"state": "retired"}))
        .send()
        .await
        .unwrap();
    assert_eq!(r.status(), 200);
    until_every_node(&c, "svc-1", "retired everywhere", |s| {
        s["service"] == "retired"
    })
    .await;
}
