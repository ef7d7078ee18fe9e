//! The dashboard in a real browser (Debian's headless Chromium, driven over the DevTools
//! protocol) against a real server fed by the simulator: what a person would see.

use crate::common::*;
use base64::Engine;
use futures_util::{SinkExt, StreamExt};
use serde_json::{Value, json};
use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::Duration;
use tokio_tungstenite::tungstenite::Message;
use ugv_fdi::server::store::Database;

ugv_fdi::on_both_backends!(dashboard_shows_the_fleet_and_a_live_fault_and_acknowledges_it,);

/// Debian's Chromium, or `None` after a loud SKIPPED line (a failure under `CI=true`).
pub(crate) fn chromium(test: &str) -> Option<PathBuf> {
    let found = ["/usr/bin/chromium", "/usr/bin/chromium-browser"]
        .into_iter()
        .map(PathBuf::from)
        .find(|p| p.exists());
    if found.is_none() {
        if std::env::var("CI").as_deref() == Ok("true") {
            panic!("Chromium is required in CI (.ci/run installs Debian's chromium)");
        }
        eprintln!(
            "\n!!!!! SKIPPED {test}: no Chromium at /usr/bin/chromium; `apt-get install chromium` to run it !!!!!\n"
        );
    }
    found
}

pub(crate) struct Browser {
    child: Child,
    ws: tokio_tungstenite::WebSocketStream<
        tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>,
    >,
    id: u64,
    /// DevTools events received while waiting for answers, oldest first.
    events: Vec<Value>,
}

impl Browser {
    pub(crate) async fn launch(exe: &PathBuf, url: &str) -> Self {
        // A profile of its own per browser: tests on both backends run in parallel.
        static BROWSERS: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
        let n = BROWSERS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let profile =
            std::env::temp_dir().join(format!("ugv-fdi-chromium-{}-{n}", std::process::id()));
        let _ = std::fs::remove_dir_all(&profile);
        let mut child = Command::new(exe)
            .args([
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-quic",
                "--no-first-run",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
                "--remote-debugging-port=0",
                "--window-size=1280,900",
            ])
            .arg(format!("--user-data-dir={}", profile.display()))
            .arg(url)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start chromium");
        let stderr = child.stderr.take().unwrap();
        let port = tokio::task::spawn_blocking(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                if let Some(rest) = line.split("ws://127.0.0.1:").nth(1) {
                    return rest.split('/').next().unwrap().parse::<u16>().unwrap();
                }
            }
            panic!("chromium did not print its DevTools address");
        })
        .await
        .unwrap();
        let mut page = None;
        for _ in 0..100 {
            let list: Value = reqwest::get(format!("http://127.0.0.1:{port}/json/list"))
                .await
                .unwrap()
                .json()
                .await
                .unwrap();
            page = list
                .as_array()
                .unwrap()
                .iter()
                .find(|t| t["type"] == "page")
                .map(|t| t["webSocketDebuggerUrl"].as_str().unwrap().to_string());
            if page.is_some() {
                break;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        let (ws, _) = tokio_tungstenite::connect_async(page.expect("a page target"))
            .await
            .unwrap();
        Self {
            child,
            ws,
            id: 0,
            events: Vec::new(),
        }
    }

    /// Sends a command without waiting for its answer; returns its id.
    pub(crate) async fn send(&mut self, method: &str, params: Value) -> u64 {
        self.id += 1;
        let msg = json!({"id": self.id, "method": method, "params": params}).to_string();
        self.ws.send(Message::Text(msg.into())).await.unwrap();
        self.id
    }

    /// The next message from DevTools.
    pub(crate) async fn receive(&mut self) -> Value {
        while let Some(Ok(m)) = self.ws.next().await {
            if let Message::Text(t) = m {
                return serde_json::from_str(&t).unwrap();
            }
        }
        panic!("DevTools connection closed");
    }

    pub(crate) async fn call(&mut self, method: &str, params: Value) -> Value {
        let id = self.send(method, params).await;
        loop {
            let v = self.receive().await;
            if v["id"] == id {
                assert!(v.get("error").is_none(), "{method}: {v}");
                return v["result"].clone();
            }
            if v.get("method").is_some() {
                self.events.push(v);
            }
        }
    }

    /// Every event up to now, taken.
    pub(crate) async fn events(&mut self) -> Vec<Value> {
        self.call("Runtime.evaluate", json!({"expression": "0"}))
            .await;
        std::mem::take(&mut self.events)
    }

    pub(crate) async fn eval(&mut self, expr: &str) -> Value {
        let r = self
            .call(
                "Runtime.evaluate",
                json!({"expression": expr, "returnByValue": true, "awaitPromise": true}),
            )
            .await;
        assert!(r.get("exceptionDetails").is_none(), "{expr}: {r}");
        r["result"]["value"].clone()
    }

    pub(crate) async fn wait_for(&mut self, what: &str, expr: &str) {
        let guarded = format!(
            "(() => {{ try {{ return ({expr}) === true; }} catch (e) {{ return false; }} }})()"
        );
        for _ in 0..300 {
            let v = self.eval(&guarded).await;
            if v.as_bool() == Some(true) {
                return;
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        panic!("the page never showed {what} ({expr})");
    }

    /// Answers the page's token dialog, which it opens once.
    pub(crate) async fn sign_in(&mut self, token: &str) {
        self.wait_for(
            "the token dialog",
            "document.querySelector('#login').open === true",
        )
        .await;
        self.eval(&format!(
            "document.querySelector('#token').value = '{token}'; document.querySelector('#login-form').requestSubmit(); true"
        ))
        .await;
    }

    pub(crate) async fn screenshot(&mut self, name: &str) -> PathBuf {
        let r = self
            .call("Page.captureScreenshot", json!({"format": "png"}))
            .await;
        let png = base64::engine::general_purpose::STANDARD
            .decode(r["data"].as_str().unwrap())
            .unwrap();
        let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("dashboard-screenshots");
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join(name);
        std::fs::write(&path, png).unwrap();
        eprintln!("screenshot: {}", path.display());
        path
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

async fn dashboard_shows_the_fleet_and_a_live_fault_and_acknowledges_it(db: Database) {
    let Some(exe) = chromium("the dashboard test") else {
        return;
    };
    let s = TestServer::start(config(&db)).await;
    let mut b = Browser::launch(&exe, &format!("{}/", s.url)).await;

    // The page asks for the operator token once.
    b.sign_in(ADMIN).await;
    b.wait_for(
        "the live alarm stream",
        "document.querySelector('#live').textContent === 'live'",
    )
    .await;

    let sim = paper_swarm_at_15x(&s, 60.0, false);

    b.wait_for(
        "five vehicles in the table",
        "document.querySelectorAll('#vehicles tbody tr').length === 5",
    )
    .await;
    b.wait_for(
        "five vehicles on the map",
        "+document.querySelector('#map').dataset.dots === 5",
    )
    .await;
    b.wait_for(
        "the alarm filters, from the server's description",
        "[...document.querySelectorAll('#f-kind option')].map(o => o.textContent).join() === \
         'any kind,actuator_fault,unisolated_fault,stale' && \
         document.querySelectorAll('#f-status option').length === 7",
    )
    .await;
    let sel = "#alarms li[data-vehicle='ugv2'][data-kind='actuator_fault'][data-actuator='2']";
    b.wait_for(
        "ugv2's fault alarm, live",
        &format!("!!document.querySelector(\"{sel}\")"),
    )
    .await;
    b.wait_for(
        "ugv5's fault alarm, live",
        "!!document.querySelector(\"#alarms li[data-vehicle='ugv5'][data-actuator='3']\")",
    )
    .await;
    // No other fault alarm is shown.
    let kinds = b
        .eval("[...document.querySelectorAll('#alarms li')].map(l => l.dataset.vehicle + ':' + l.dataset.actuator).sort().join(',')")
        .await;
    assert_eq!(kinds, "ugv2:2,ugv5:3");
    // Each names its fault's size as the updates come in: "actuator 2: −0.35 ± 0.03 N·m".
    b.wait_for(
        "ugv2's fault sized",
        &format!(
            "/actuator 2: [+\\u2212]\\d\\.\\d\\d ± \\d\\.\\d\\d N·m/.test(document.querySelector(\"{sel} .what\").textContent)"
        ),
    )
    .await;
    b.wait_for(
        "ugv2 shown in fault in the table",
        "document.querySelector(\"#vehicles tr[data-vehicle='ugv2'] td.state\").textContent === 'fault'",
    )
    .await;
    b.wait_for(
        "ugv2 drawn in the fault colour",
        "ugvFdiMap.drawn.dots.find(d => d.id === 'ugv2').state === 'fault'",
    )
    .await;
    // The tiles count each state, as the summary does.
    b.wait_for(
        "the tiles: five vehicles, two in fault",
        "document.querySelector(\"#tiles [data-state='']\").textContent.startsWith('5') && \
         document.querySelector(\"#tiles [data-state='fault'] .count\").textContent === '2'",
    )
    .await;
    // The map: a metric grid, a scale bar, each simulated vehicle's reference path, and
    // labels for the faulted vehicles only, covering no dot and no other label.
    b.wait_for(
        "the grid, the scale bar and five reference paths",
        "ugvFdiMap.drawn.gridLines >= 4 && ugvFdiMap.drawn.scaleMetres > 0 && \
         ugvFdiMap.drawn.referencePaths === 5",
    )
    .await;
    b.wait_for(
        "labels on the faulted vehicles only",
        "document.querySelector('#map').dataset.labels.split(',').sort().join() === 'ugv2,ugv5'",
    )
    .await;
    let overlaps = b
        .eval(
            "(() => { const { dots, labels } = ugvFdiMap.drawn; let n = 0; \
             const hit = (a, b) => a.x < b.x + b.w - 0.5 && b.x < a.x + a.w - 0.5 && a.y < b.y + b.h - 0.5 && b.y < a.y + a.h - 0.5; \
             for (const l of labels) { \
               for (const d of dots) if (hit(l, { x: d.x - d.r, y: d.y - d.r, w: 2 * d.r, h: 2 * d.r })) n++; \
               for (const o of labels) if (o !== l && hit(l, o)) n++; } \
             return n; })()",
        )
        .await;
    assert_eq!(overlaps, 0, "labels overlapping dots or labels");
    // Hover: a tooltip names the vehicle under the pointer.
    b.eval(
        "(() => { const d = ugvFdiMap.drawn.dots.find(d => d.id === 'ugv3'); const r = document.querySelector('#map').getBoundingClientRect(); \
         document.querySelector('#map').dispatchEvent(new PointerEvent('pointermove', { clientX: r.left + d.x, clientY: r.top + d.y, bubbles: true })); return true; })()",
    )
    .await;
    b.wait_for(
        "the tooltip of ugv3",
        "!document.querySelector('#map-tip').hidden && document.querySelector('#map-tip').textContent.startsWith('ugv3')",
    )
    .await;
    // Wheel zoom around the pointer, then Fit.
    let before = b.eval("ugvFdiMap.current.scale").await.as_f64().unwrap();
    b.eval(
        "(() => { const r = document.querySelector('#map').getBoundingClientRect(); \
         document.querySelector('#map').dispatchEvent(new WheelEvent('wheel', { deltaY: -400, clientX: r.left + r.width / 2, clientY: r.top + r.height / 2, bubbles: true, cancelable: true })); return true; })()",
    )
    .await;
    b.wait_for(
        "the map zoomed in",
        &format!("ugvFdiMap.current.scale > {before} * 1.5"),
    )
    .await;
    b.screenshot("1a-map-zoomed.png").await;
    b.eval("document.querySelector('#map-fit').click(); true")
        .await;
    b.wait_for(
        "the map fitted again",
        &format!("ugvFdiMap.view === null && ugvFdiMap.current.scale < {before} * 1.2"),
    )
    .await;
    // A tile filters the table and the map; "all" shows everything again.
    b.eval("document.querySelector(\"#tiles [data-state='fault']\").click(); true")
        .await;
    b.wait_for(
        "only the faulted vehicles in the table and on the map",
        "document.querySelectorAll('#vehicles tbody tr').length === 2 && \
         +document.querySelector('#map').dataset.dots === 2",
    )
    .await;
    b.screenshot("1b-fault-tile.png").await;
    b.eval("document.querySelector(\"#tiles [data-state='']\").click(); true")
        .await;
    b.wait_for(
        "every vehicle again",
        "document.querySelectorAll('#vehicles tbody tr').length === 5 && \
         +document.querySelector('#map').dataset.dots === 5",
    )
    .await;
    b.screenshot("1-fleet-and-alarms.png").await;

    // Vehicle view, opened from the keyboard (the row focused, Enter): residual chart and the
    // Table 2 lamps (actuator 2: γ2 low, the others high).
    b.eval("document.querySelector(\"#vehicles tr[data-vehicle='ugv2']\").focus(); true")
        .await;
    for kind in ["keyDown", "keyUp"] {
        b.call(
            "Input.dispatchKeyEvent",
            json!({"type": kind, "key": "Enter", "code": "Enter", "windowsVirtualKeyCode": 13}),
        )
        .await;
    }
    b.wait_for(
        "the focus kept on ugv2's row",
        "document.activeElement.dataset.vehicle === 'ugv2'",
    )
    .await;
    b.wait_for(
        "the lamps of ugv2",
        "[...document.querySelectorAll('#lamps .lamp')].map(l => l.dataset.on).join() === 'true,false,true,true'",
    )
    .await;
    b.wait_for(
        "ugv2's alarm history",
        "document.querySelectorAll('#vehicle-alarms li').length === 1",
    )
    .await;
    b.wait_for(
        "the friction history's sparkline (its first point, at the first samples)",
        "+document.querySelector('#friction-history').dataset.points >= 1",
    )
    .await;
    b.wait_for(
        "the chart prefilled from the server's recent residuals",
        "document.querySelector('#vehicle').dataset.prefilled !== undefined",
    )
    .await;
    b.screenshot("2-vehicle-ugv2.png").await;

    // The alarm's flight recorder: the residuals from 10 s before the raise, plotted (about
    // 200 points; the first may fall just outside the 10 s).
    b.eval(&format!(
        "document.querySelector(\"{sel} button.trace\").click(); true"
    ))
    .await;
    b.wait_for(
        "ugv2's alarm trace",
        "document.querySelector('#snapshot').open && +document.querySelector('#snapshot').dataset.points >= 75",
    )
    .await;
    let id = b
        .eval("document.querySelector('#snapshot').dataset.alarmId")
        .await;
    let detail = get_json(&s, &format!("/alarms/{}", id.as_str().unwrap())).await;
    assert_eq!(detail["vehicle"], "ugv2");
    let points = detail["trace"]["points"].as_array().unwrap().len();
    assert!(
        points >= 75,
        "{points} points: at least the 10 s before the raise at 10 Hz, less a few"
    );
    b.screenshot("2a-alarm-trace.png").await;
    b.eval("document.querySelector('#snapshot form').requestSubmit(); true")
        .await;
    b.wait_for(
        "the trace closed",
        "!document.querySelector('#snapshot').open",
    )
    .await;

    // Acknowledge with a comment: reflected in the list and in GET /alarms.
    b.eval(&format!(
        "const li = document.querySelector(\"{sel}\"); li.querySelector('input').value = 'wheel 2 inspected'; \
         li.querySelector('form').requestSubmit(); true"
    ))
    .await;
    b.wait_for(
        "the acknowledgement in the list",
        &format!("document.querySelector(\"{sel}\").dataset.status === 'ACTIVE_ACK'"),
    )
    .await;
    let meta = b
        .eval(&format!(
            "document.querySelector(\"{sel} .meta\").textContent"
        ))
        .await;
    assert!(
        meta.as_str().unwrap().contains("wheel 2 inspected"),
        "{meta}"
    );
    let a = get_json(&s, "/alarms?vehicle=ugv2").await;
    assert_eq!(a["items"][0]["status"], "ACTIVE_ACK");
    // The bootstrap token acknowledges as itself.
    assert_eq!(a["items"][0]["acked_by"], "bootstrap");
    assert_eq!(a["items"][0]["comment"], "wheel 2 inspected");
    b.screenshot("3-acknowledged.png").await;

    // Readable on a phone.
    b.call(
        "Emulation.setDeviceMetricsOverride",
        json!({"width": 390, "height": 844, "deviceScaleFactor": 2, "mobile": true}),
    )
    .await;
    b.screenshot("4-phone.png").await;

    let report = sim.await.unwrap().unwrap();
    assert!(report.agree(), "{}", report.table());

    // The server goes away: the page says so and keeps trying.
    s.stop().await;
    b.wait_for(
        "the unreachable notice",
        "!document.querySelector('#banner').hidden",
    )
    .await;
    b.wait_for(
        "the stream reconnecting",
        "document.querySelector('#live').textContent === 'reconnecting'",
    )
    .await;
    b.screenshot("5-server-unreachable.png").await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_dashboard_offers_each_role_what_it_may_do() {
    use ugv_fdi::server::store::{Backend, scratch::run_on};
    run_on(Backend::Sqlite, "dashboard_roles", dashboard_roles).await
}

async fn dashboard_roles(db: Database) {
    let Some(exe) = chromium("the dashboard roles test") else {
        return;
    };
    let s = TestServer::start(config(&db)).await;
    let device = register(&s, "ugv7", default_config()).await;
    post_samples(&s, "ugv7", &device, &faulted_run(9, 20.0)).await;
    let alarm = eventually_some("ugv7's alarm", || async {
        get_json(&s, "/alarms?vehicle=ugv7").await["items"][0]["id"].as_i64()
    })
    .await;
    let (_, vera) = make_token(&s, json!({"name": "vera", "role": "viewer"})).await;
    let (_, otto) = make_token(&s, json!({"name": "otto", "role": "operator"})).await;
    let li = format!("#alarms li[data-alarm-id='{alarm}']");

    // A viewer: the alarm, no button to act on it, and a forged acknowledgement refused.
    let mut b = Browser::launch(&exe, &format!("{}/", s.url)).await;
    b.sign_in(&vera).await;
    b.wait_for(
        "vera's name and role",
        "document.querySelector('#whoami').textContent === 'vera · viewer'",
    )
    .await;
    b.wait_for("the alarm", &format!("!!document.querySelector(\"{li}\")"))
        .await;
    let offered = b
        .eval(&format!(
            "(() => {{ const li = document.querySelector(\"{li}\"); \
             return [!!li.querySelector('form.ack'), !!li.querySelector('form.note'), \
             !document.querySelector('#silence-form').hidden]; }})()"
        ))
        .await;
    assert_eq!(
        offered,
        json!([false, false, false]),
        "a viewer is offered nothing to do"
    );
    b.wait_for(
        "ugv7's row",
        "!!document.querySelector(\"#vehicles tr[data-vehicle='ugv7']\")",
    )
    .await;
    b.eval("document.querySelector(\"#vehicles tr[data-vehicle='ugv7']\").click(); true")
        .await;
    b.wait_for("the vehicle", "!document.querySelector('#vehicle').hidden")
        .await;
    b.wait_for(
        "the vehicle's service state",
        "document.querySelector('#service-state').textContent === 'in service'",
    )
    .await;
    assert_eq!(
        b.eval("document.querySelector('#maintenance').hidden")
            .await,
        true
    );
    let forged = b
        .eval(&format!(
            "ugvFdiApi('/alarms/{alarm}/ack', {{ method: 'POST', body: '{{}}' }}).then(() => 'done', (e) => e.message)"
        ))
        .await;
    assert_eq!(
        forged,
        "ack_alarm needs the operator role; vera is a viewer"
    );
    b.wait_for(
        "the refusal shown",
        "document.querySelector('#banner').textContent.includes('needs the operator role')",
    )
    .await;
    b.screenshot("roles-1-viewer.png").await;
    drop(b);
    let a = get_json(&s, &format!("/alarms/{alarm}")).await;
    assert!(
        a["acked_at"].is_null(),
        "the forged acknowledgement changed nothing"
    );

    // An operator: acknowledges, notes, takes the alarm, silences the vehicle and puts it in
    // maintenance, all from the page.
    let mut b = Browser::launch(&exe, &format!("{}/", s.url)).await;
    b.sign_in(&otto).await;
    b.wait_for(
        "otto's name and role",
        "document.querySelector('#whoami').textContent === 'otto · operator'",
    )
    .await;
    b.wait_for(
        "the acknowledge button",
        &format!("!!document.querySelector(\"{li} form.ack\")"),
    )
    .await;
    b.eval(&format!(
        "(() => {{ const f = document.querySelector(\"{li} form.ack\"); f.comment.value = 'seen'; f.requestSubmit(); return true; }})()"
    ))
    .await;
    b.wait_for(
        "acknowledged",
        &format!("document.querySelector(\"{li}\").dataset.status.endsWith('_ACK')"),
    )
    .await;
    b.eval(&format!(
        "(() => {{ const f = document.querySelector(\"{li} form.note\"); f.text.value = 'bearing noise'; f.requestSubmit(); return true; }})()"
    ))
    .await;
    eventually("the note stored", || async {
        let d = get_json(&s, &format!("/alarms/{alarm}")).await;
        d["events"]
            .as_array()
            .unwrap()
            .iter()
            .any(|e| e["event"] == "noted")
    })
    .await;
    b.eval(&format!(
        "document.querySelector(\"{li} form.note .take\").click(); true"
    ))
    .await;
    b.wait_for(
        "otto on it",
        &format!("document.querySelector(\"{li} .meta\").textContent.includes('on it: otto')"),
    )
    .await;
    b.eval(
        "(() => { const f = document.querySelector('#silence-form'); f.vehicle.value = 'ugv7'; \
         f.comment.value = 'test bench'; f.requestSubmit(); return true; })()",
    )
    .await;
    b.wait_for(
        "the silence listed",
        "document.querySelectorAll('#silence-list li').length === 1 && \
         document.querySelector('#silence-list li .meta').textContent.includes('by otto')",
    )
    .await;
    b.wait_for(
        "the alarm shown silenced",
        &format!("document.querySelector(\"{li}\").classList.contains('silenced')"),
    )
    .await;
    b.wait_for(
        "ugv7's row",
        "!!document.querySelector(\"#vehicles tr[data-vehicle='ugv7']\")",
    )
    .await;
    b.eval("document.querySelector(\"#vehicles tr[data-vehicle='ugv7']\").click(); true")
        .await;
    b.wait_for(
        "the maintenance toggle",
        "!document.querySelector('#maintenance').hidden && \
         document.querySelector('#maintenance').textContent === 'Put in maintenance'",
    )
    .await;
    b.eval("document.querySelector('#maintenance').click(); true")
        .await;
    b.wait_for(
        "the vehicle greyed, in maintenance",
        "document.querySelector(\"#vehicles tr[data-vehicle='ugv7']\").classList.contains('maintenance') && \
         document.querySelector('#service-state').textContent === 'maintenance'",
    )
    .await;
    // The alarm's story, in its dialog.
    b.eval(&format!(
        "document.querySelector(\"{li} button.trace\").click(); true"
    ))
    .await;
    b.wait_for(
        "the story",
        "[...document.querySelectorAll('#snapshot-story li')].map(l => l.dataset.event).join() === 'raised,acked,noted,assigned'",
    )
    .await;
    let story = b
        .eval("[...document.querySelectorAll('#snapshot-story li')].map(l => l.textContent.split(' · ')[0]).join(' | ')")
        .await;
    assert_eq!(
        story,
        "raised | acked by otto: “seen” | noted by otto: “bearing noise” | assigned by otto to otto"
    );
    b.screenshot("roles-2-operator-story.png").await;
    b.eval("document.querySelector('#snapshot form').requestSubmit(); true")
        .await;
    b.screenshot("roles-3-operator.png").await;
    let v = get_json(&s, "/vehicles/ugv7").await;
    assert_eq!(v["service"], "maintenance");
    s.stop().await;
}
