//! Clients that try to take the server down, against the real binary in a process of its own
//! (so that its memory and descriptors are its own to measure). Each case ends with the server
//! alive, its RSS and descriptors back near where they started, and every accepted sample
//! counted.

use futures_util::{SinkExt, StreamExt};
use serde_json::{Value, json};
use std::time::{Duration, Instant};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio_tungstenite::tungstenite::Message as WsMessage;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use ugv_fdi::server::store::Database;

const ADMIN: &str = "hostile-admin";
const HEADER_TIMEOUT_S: f64 = 2.0;

ugv_fdi::on_both_backends!(
    a_ping_flood_without_reading_costs_bounded_memory_and_is_closed,
    a_fleet_viewer_that_floods_pings_without_reading_is_closed,
    partial_headers_are_closed_within_the_header_timeout,
    idle_sockets_over_the_limit_do_not_stop_a_streaming_vehicle,
    a_second_stream_of_a_vehicle_replaces_the_first,
    a_shutdown_acks_the_frames_it_took_then_closes_streams_with_1001,
);

/// `ugv-fdi serve` in a child process on an ephemeral port.
struct Served {
    child: tokio::process::Child,
    url: String,
    addr: std::net::SocketAddr,
    pid: u32,
}

impl Served {
    async fn start(db: &Database, extra: &[&str]) -> Self {
        let db_arg = match db {
            Database::Sqlite(p) => p.display().to_string(),
            Database::Postgres(u) => u.clone(),
        };
        let header = HEADER_TIMEOUT_S.to_string();
        let mut args = vec!["--bind", "127.0.0.1:0", "--db", &db_arg];
        args.extend(["--admin-token", ADMIN, "--header-timeout", &header]);
        args.extend(["--send-timeout", "2"]);
        args.extend(extra);
        let (child, url, _) =
            crate::common::serve_process(&args, "ugv_fdi::cli::serve=info,warn", None).await;
        let pid = child.id().unwrap();
        let addr = url.trim_start_matches("http://").parse().unwrap();
        Self {
            child,
            url,
            addr,
            pid,
        }
    }

    fn api(&self, path: &str) -> String {
        format!("{}/api/v1{path}", self.url)
    }

    /// Resident memory, KiB.
    fn rss_kib(&self) -> u64 {
        let status = std::fs::read_to_string(format!("/proc/{}/status", self.pid)).unwrap();
        status
            .lines()
            .find_map(|l| l.strip_prefix("VmRSS:"))
            .and_then(|v| v.split_whitespace().next()?.parse().ok())
            .unwrap()
    }

    fn descriptors(&self) -> usize {
        std::fs::read_dir(format!("/proc/{}/fd", self.pid))
            .unwrap()
            .count()
    }

    async fn register(&self, id: &str) -> String {
        let r = client()
            .put(self.api(&format!("/vehicles/{id}")))
            .bearer_auth(ADMIN)
            .json(&json!({"friction": 1.2}))
            .send()
            .await
            .unwrap();
        assert_eq!(r.status(), 201);
        r.json::<Value>().await.unwrap()["token"]
            .as_str()
            .unwrap()
            .to_string()
    }

    async fn healthz(&self) -> Option<u16> {
        let r = client()
            .get(format!("{}/healthz", self.url))
            .timeout(Duration::from_secs(2))
            .send()
            .await
            .ok()?;
        Some(r.status().as_u16())
    }

    async fn metric(&self, name: &str) -> f64 {
        crate::common::metric(&self.url, name).await
    }

    async fn samples_processed(&self, id: &str) -> u64 {
        let v: Value = client()
            .get(self.api(&format!("/vehicles/{id}")))
            .bearer_auth(ADMIN)
            .send()
            .await
            .unwrap()
            .json()
            .await
            .unwrap();
        v["samples_processed"].as_u64().unwrap()
    }

    /// Alive, and back near where it started: memory within `rss_slack_kib`, descriptors
    /// within what the database pool may open meanwhile (8 connections, up to 3 descriptors
    /// each on SQLite), far below the hundreds a leak of the probe's sockets would leave.
    async fn assert_recovered(&self, rss0: u64, fds0: usize, rss_slack_kib: u64) {
        let mut last = (0, 0);
        for _ in 0..100 {
            assert_eq!(self.healthz().await, Some(200), "the server answers");
            last = (self.rss_kib(), self.descriptors());
            if last.0 <= rss0 + rss_slack_kib && last.1 <= fds0 + 8 * 3 {
                return;
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        panic!(
            "RSS {} KiB (from {rss0}), descriptors {} (from {fds0})",
            last.0, last.1
        );
    }

    /// Asks for a graceful shutdown (SIGINT), without waiting for it.
    fn interrupt(&self) {
        let _ = std::process::Command::new("kill")
            .args(["-INT", &self.pid.to_string()])
            .status();
    }

    async fn stop(self) {
        self.interrupt();
        self.exited().await;
    }

    /// Waits for the exit a shutdown began, which must be clean.
    async fn exited(mut self) {
        let status = tokio::time::timeout(Duration::from_secs(30), self.child.wait())
            .await
            .expect("a clean exit")
            .unwrap();
        assert!(status.success(), "{status}");
    }
}

fn client() -> reqwest::Client {
    reqwest::Client::new()
}

/// A WebSocket to `path` with `token`, over a socket with a small receive buffer, so that a
/// client that does not read stops taking data quickly.
async fn small_socket(
    s: &Served,
    path: &str,
    token: &str,
) -> tokio_tungstenite::WebSocketStream<TcpStream> {
    let sock = tokio::net::TcpSocket::new_v4().unwrap();
    sock.set_recv_buffer_size(4096).unwrap();
    let stream = sock.connect(s.addr).await.unwrap();
    let mut req = format!("ws://{}/api/v1{path}", s.addr)
        .into_client_request()
        .unwrap();
    req.headers_mut()
        .insert("authorization", format!("Bearer {token}").parse().unwrap());
    let (ws, _) = tokio_tungstenite::client_async(req, stream).await.unwrap();
    ws
}

/// A vehicle's stream over a small socket.
async fn vehicle_socket(
    s: &Served,
    id: &str,
    token: &str,
) -> tokio_tungstenite::WebSocketStream<TcpStream> {
    small_socket(s, &format!("/vehicles/{id}/stream"), token).await
}

/// The samples of one text frame, from time `t0` on, 10 ms apart.
fn frame(t0: f64, n: usize) -> WsMessage {
    let samples: Vec<Value> = (0..n)
        .map(|k| json!({"t": t0 + k as f64 * 0.01, "y": [0.0, 0.0, 0.0, 0.0], "tau": [0.0, 0.0, 0.0, 0.0]}))
        .collect();
    WsMessage::Text(serde_json::to_string(&samples).unwrap().into())
}

/// The next message that is not a pong or a ping.
async fn next_data(ws: &mut tokio_tungstenite::WebSocketStream<TcpStream>) -> Option<WsMessage> {
    loop {
        match ws.next().await? {
            Ok(WsMessage::Ping(_) | WsMessage::Pong(_)) => continue,
            Ok(m) => return Some(m),
            Err(_) => return None,
        }
    }
}

async fn a_ping_flood_without_reading_costs_bounded_memory_and_is_closed(db: Database) {
    let s = Served::start(&db, &[]).await;
    let token = s.register("flood").await;
    let ws = vehicle_socket(&s, "flood", &token).await;
    flood_until_closed(&s, ws).await;
    s.stop().await;
}

/// The fleet stream takes no more from a viewer that never reads than a vehicle's stream does.
async fn a_fleet_viewer_that_floods_pings_without_reading_is_closed(db: Database) {
    let s = Served::start(&db, &[]).await;
    for k in 0..20 {
        s.register(&format!("v{k}")).await;
    }
    let mut ws = small_socket(&s, "/fleet/stream", ADMIN).await;
    ws.send(WsMessage::Text(
        json!({"type": "subscribe", "fleet": true, "ids": ["v1", "v2"]})
            .to_string()
            .into(),
    ))
    .await
    .unwrap();
    flood_until_closed(&s, ws).await;
    s.stop().await;
}

/// Pings, as fast as the socket takes them (masked frames written straight to the socket, 64
/// KiB at a time), never reading a pong: the server's memory stays bounded, it closes the
/// connection within the send timeout, and it comes back to where it was.
async fn flood_until_closed(s: &Served, mut ws: tokio_tungstenite::WebSocketStream<TcpStream>) {
    assert!(
        matches!(next_data(&mut ws).await, Some(WsMessage::Text(_))),
        "hello"
    );
    let (rss0, fds0) = (s.rss_kib(), s.descriptors());
    let mut ping = vec![0x89, 0x80 | 125, 1, 2, 3, 4];
    ping.extend((0..125u8).map(|k| k ^ [1, 2, 3, 4][usize::from(k % 4)]));
    let chunk = ping.repeat(64 * 1024 / ping.len());
    let start = Instant::now();
    let mut peak = rss0;
    let mut closed = None;
    while start.elapsed() < Duration::from_secs(30) {
        let raw = ws.get_mut();
        match tokio::time::timeout(Duration::from_millis(100), raw.write_all(&chunk)).await {
            Ok(Ok(())) | Err(_) => {}
            Ok(Err(_)) => {
                closed = Some(start.elapsed());
                break;
            }
        }
        peak = peak.max(s.rss_kib());
    }
    assert!(
        peak < rss0 + 20 * 1024,
        "RSS grew from {rss0} KiB to {peak} KiB"
    );
    // Closed after the send timeout (2 s here) once the socket stopped taking pongs.
    let closed = closed.expect("the server never closed a peer that does not read");
    assert!(closed < Duration::from_secs(15), "closed after {closed:?}");
    drop(ws);
    s.assert_recovered(rss0, fds0, 20 * 1024).await;
}

/// 300 sockets that send half a request line and stop, each closed within the header timeout.
async fn stall_headers(s: &Served) {
    let mut sockets = Vec::new();
    for _ in 0..300 {
        let mut c = TcpStream::connect(s.addr).await.unwrap();
        c.write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\nX-Slow: ")
            .await
            .unwrap();
        sockets.push(c);
    }
    let sent = Instant::now();
    let deadline = Duration::from_secs_f64(HEADER_TIMEOUT_S + 2.0);
    let mut closes = Vec::new();
    for mut c in sockets {
        closes.push(tokio::spawn(async move {
            let mut buf = [0u8; 512];
            loop {
                match c.read(&mut buf).await {
                    Ok(0) | Err(_) => return,
                    Ok(_) => {}
                }
            }
        }));
    }
    for c in closes {
        let left = deadline.saturating_sub(sent.elapsed());
        tokio::time::timeout(left, c)
            .await
            .expect("closed within the header timeout + 2 s")
            .unwrap();
    }
}

async fn partial_headers_are_closed_within_the_header_timeout(db: Database) {
    let s = Served::start(&db, &[]).await;
    let fds0 = s.descriptors();
    // The first round leaves what the allocator keeps of 300 connections' buffers (tens of
    // MB under a loaded machine's thread arenas); a leak grows with every round after it.
    stall_headers(&s).await;
    s.assert_recovered(u64::MAX / 2, fds0, 0).await;
    let rss1 = s.rss_kib();
    stall_headers(&s).await;
    assert!(s.metric("ugv_fdi_connections_timed_out_total").await >= 600.0);
    s.assert_recovered(rss1, fds0, 10 * 1024).await;
    s.stop().await;
}

async fn idle_sockets_over_the_limit_do_not_stop_a_streaming_vehicle(db: Database) {
    let s = Served::start(&db, &["--max-connections", "200"]).await;
    assert_eq!(s.metric("ugv_fdi_max_connections").await, 200.0);
    let token = s.register("steady").await;
    let mut ws = vehicle_socket(&s, "steady", &token).await;
    assert!(
        matches!(next_data(&mut ws).await, Some(WsMessage::Text(_))),
        "hello"
    );
    let (rss0, fds0) = (s.rss_kib(), s.descriptors());

    // 300 sockets that never send a byte: the first take the free places, the rest are closed
    // at once.
    let mut idle = Vec::new();
    for _ in 0..300 {
        if let Ok(c) = TcpStream::connect(s.addr).await {
            idle.push(c);
        }
    }
    // The vehicle already streaming goes on, every frame acknowledged.
    let mut accepted = 0;
    for k in 0..20 {
        ws.send(frame(k as f64 * 0.1, 10)).await.unwrap();
        let ack: Value = match next_data(&mut ws).await {
            Some(WsMessage::Text(t)) => serde_json::from_str(&t).unwrap(),
            other => panic!("{other:?}"),
        };
        assert_eq!(ack["type"], "ack", "{ack}");
        accepted += ack["accepted"].as_u64().unwrap();
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert_eq!(accepted, 200);
    // Once the idle sockets have timed out, /healthz answers again.
    let since = Instant::now();
    loop {
        if s.healthz().await == Some(200) {
            break;
        }
        assert!(
            since.elapsed() < Duration::from_secs_f64(HEADER_TIMEOUT_S + 4.0),
            "/healthz did not come back"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert!(s.metric("ugv_fdi_connections_refused_total").await >= 100.0);
    drop(idle);
    assert_eq!(s.samples_processed("steady").await, accepted);
    drop(ws);
    s.assert_recovered(rss0, fds0, 20 * 1024).await;
    s.stop().await;
}

async fn a_second_stream_of_a_vehicle_replaces_the_first(db: Database) {
    let s = Served::start(&db, &[]).await;
    let token = s.register("twice").await;
    let mut first = vehicle_socket(&s, "twice", &token).await;
    assert!(matches!(
        next_data(&mut first).await,
        Some(WsMessage::Text(_))
    ));
    first.send(frame(0.0, 5)).await.unwrap();
    assert!(
        matches!(next_data(&mut first).await, Some(WsMessage::Text(_))),
        "ack"
    );

    let mut second = vehicle_socket(&s, "twice", &token).await;
    let hello: Value = match next_data(&mut second).await {
        Some(WsMessage::Text(t)) => serde_json::from_str(&t).unwrap(),
        other => panic!("{other:?}"),
    };
    // It resumes after what the first stream delivered.
    assert_eq!(hello["last_t"], 0.04);
    match next_data(&mut first).await {
        Some(WsMessage::Close(Some(c))) => {
            assert_eq!(u16::from(c.code), 1008);
            assert!(c.reason.contains("replaced"), "{}", c.reason);
        }
        other => panic!("the first stream was not closed: {other:?}"),
    }
    second.send(frame(0.05, 5)).await.unwrap();
    assert!(matches!(
        next_data(&mut second).await,
        Some(WsMessage::Text(_))
    ));
    assert_eq!(s.samples_processed("twice").await, 10);

    // Many at once: the last to be claimed stays (which one that is depends on the order
    // their upgrades ran), the others are told why.
    let mut many = Vec::new();
    for _ in 0..50 {
        many.push(vehicle_socket(&s, "twice", &token).await);
    }
    let mut replaced = 0;
    for ws in many.iter_mut() {
        assert!(
            matches!(next_data(ws).await, Some(WsMessage::Text(_))),
            "hello"
        );
        if let Ok(Some(WsMessage::Close(Some(c)))) =
            tokio::time::timeout(Duration::from_secs(2), next_data(ws)).await
        {
            replaced += usize::from(c.reason.contains("replaced"));
        }
    }
    assert_eq!(replaced, 49);
    s.stop().await;
}

/// A vehicle acking every 10 frames has 3 taken and not yet acknowledged when the server is
/// told to stop: it gets their ack, then 1001, and the server exits cleanly.
async fn a_shutdown_acks_the_frames_it_took_then_closes_streams_with_1001(db: Database) {
    let s = Served::start(&db, &[]).await;
    let token = s.register("leaving").await;
    let mut ws = small_socket(&s, "/vehicles/leaving/stream?ack_every=10", &token).await;
    assert!(
        matches!(next_data(&mut ws).await, Some(WsMessage::Text(_))),
        "hello"
    );
    for k in 0..3 {
        ws.send(frame(k as f64 * 0.05, 5)).await.unwrap();
    }
    crate::common::eventually("the three frames are processed", || async {
        s.samples_processed("leaving").await == 15
    })
    .await;
    s.interrupt();
    let ack: Value = match next_data(&mut ws).await {
        Some(WsMessage::Text(t)) => serde_json::from_str(&t).unwrap(),
        other => panic!("no ack before the close: {other:?}"),
    };
    assert_eq!(ack["type"], "ack");
    assert_eq!(
        (ack["frames"].as_u64(), ack["accepted"].as_u64()),
        (Some(3), Some(15))
    );
    match next_data(&mut ws).await {
        Some(WsMessage::Close(Some(c))) => {
            assert_eq!(u16::from(c.code), 1001);
            assert_eq!(c.reason.as_str(), "server shutting down");
        }
        other => panic!("not closed for the shutdown: {other:?}"),
    }
    s.exited().await;
}
