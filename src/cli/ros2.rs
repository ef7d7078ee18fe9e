//! How the commands join Zenoh (`serve --zenoh`, `replay --zenoh`, `ros2 topics`), and
//! `ros2 topics`: what ROS 2 topics Zenoh carries, their types and rates, and which vehicles
//! they bind to. The first thing to run when "nothing arrives".

use super::CliError;
use crate::ros2::keys::{self, Layout};
use crate::ros2::messages::{JOINT_STATE, ODOMETRY};
use crate::server::ros2::{self as live, ZenohConfig};
use crate::wire::Ros2Binding;
use clap::{Args, Subcommand};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Where to meet the robots.
#[derive(Args, Debug, Clone, Default)]
pub struct ZenohArgs {
    /// Connect to this Zenoh router or peer, e.g. tcp/127.0.0.1:7447 (tcp/ or tls/).
    /// Repeatable.
    #[arg(long = "zenoh", value_name = "ENDPOINT")]
    pub zenoh_connect: Vec<String>,
    /// Listen on this Zenoh endpoint, e.g. tcp/0.0.0.0:7447, for robots that connect here.
    /// Repeatable.
    #[arg(long = "zenoh-listen", value_name = "ENDPOINT")]
    pub zenoh_listen: Vec<String>,
    /// A Zenoh configuration file (JSON5), for TLS, user and password, scouting and the
    /// like; the endpoints given here are added to its own.
    #[arg(long = "zenoh-config", value_name = "FILE")]
    pub zenoh_config: Option<PathBuf>,
}

impl ZenohArgs {
    /// The session to open; `None` when no option asks for one.
    pub fn config(&self) -> Result<Option<ZenohConfig>, CliError> {
        if self.zenoh_connect.is_empty()
            && self.zenoh_listen.is_empty()
            && self.zenoh_config.is_none()
        {
            return Ok(None);
        }
        for (flag, e) in self
            .zenoh_connect
            .iter()
            .map(|e| ("--zenoh", e))
            .chain(self.zenoh_listen.iter().map(|e| ("--zenoh-listen", e)))
        {
            let ok = ["tcp/", "tls/"]
                .iter()
                .any(|p| e.strip_prefix(p).is_some_and(|a| a.contains(':')));
            if !ok {
                return Err(CliError::Usage(format!(
                    "{flag} takes tcp/HOST:PORT or tls/HOST:PORT (the transports this build has), not {e:?}"
                )));
            }
        }
        Ok(Some(ZenohConfig {
            connect: self.zenoh_connect.clone(),
            listen: self.zenoh_listen.clone(),
            file: self.zenoh_config.clone(),
        }))
    }

    /// The session, for a tool (it must be given somewhere to go).
    pub async fn open(&self) -> Result<zenoh::Session, CliError> {
        let config = self.config()?.ok_or_else(|| {
            CliError::Usage("give --zenoh ENDPOINT (or --zenoh-config FILE)".into())
        })?;
        live::open(&config)
            .await
            .map_err(|e| CliError::Usage(e.to_string()))
    }
}

#[derive(Args, Debug)]
pub struct Ros2Args {
    #[command(subcommand)]
    pub command: Ros2Command,
}

#[derive(Subcommand, Debug)]
pub enum Ros2Command {
    /// List the ROS 2 topics seen on Zenoh (either key layout), with their types, rates and
    /// the vehicles they bind to.
    Topics(TopicsArgs),
}

#[derive(Args, Debug)]
pub struct TopicsArgs {
    #[command(flatten)]
    pub zenoh: ZenohArgs,
    /// Seconds to listen.
    #[arg(long, default_value_t = 3.0)]
    pub seconds: f64,
    /// A server whose vehicles' `ros2` bindings to match the topics against, e.g.
    /// http://127.0.0.1:8080 (its operator token from UGV_FDI_ADMIN_TOKEN).
    #[arg(long)]
    pub server: Option<String>,
}

/// What was seen on one key.
#[derive(Debug, Default)]
struct Seen {
    messages: u64,
    bytes: u64,
    first: Option<Instant>,
    last: Option<Instant>,
}

pub fn ros2(a: &Ros2Args) -> Result<(), CliError> {
    match &a.command {
        Ros2Command::Topics(t) => topics(t),
    }
}

fn topics(a: &TopicsArgs) -> Result<(), CliError> {
    if !(a.seconds.is_finite() && (0.1..=3600.0).contains(&a.seconds)) {
        return Err(CliError::Usage(format!(
            "--seconds must be 0.1 to 3600, got {}",
            a.seconds
        )));
    }
    super::runtime()?.block_on(async {
        let bindings = match &a.server {
            Some(url) => bindings(url).await?,
            None => Vec::new(),
        };
        let session = a.zenoh.open().await?;
        let seen: Arc<Mutex<BTreeMap<String, Seen>>> = Arc::default();
        let into = seen.clone();
        let subscriber = session
            .declare_subscriber("**")
            .callback(move |sample| {
                let now = Instant::now();
                let mut map = into.lock().unwrap_or_else(|e| e.into_inner());
                let s = map
                    .entry(sample.key_expr().as_str().to_string())
                    .or_default();
                s.messages += 1;
                s.bytes += sample.payload().len() as u64;
                s.first.get_or_insert(now);
                s.last = Some(now);
            })
            .await
            .map_err(|e| CliError::Usage(format!("subscribing on Zenoh: {e}")))?;
        tokio::time::sleep(Duration::from_secs_f64(a.seconds)).await;
        drop(subscriber);
        let _ = session.close().await;
        let seen = std::mem::take(&mut *seen.lock().unwrap_or_else(|e| e.into_inner()));
        print_table(&seen, &bindings, a.seconds);
        Ok(())
    })
}

fn print_table(seen: &BTreeMap<String, Seen>, bindings: &[(String, Ros2Binding)], window: f64) {
    if seen.is_empty() {
        println!(
            "no messages on Zenoh in {window} s: is the robot's router or bridge among the endpoints?"
        );
        return;
    }
    println!(
        "{:<40} {:<38} {:<9} {:>8} {:>9}  BOUND TO",
        "TOPIC", "TYPE", "LAYOUT", "HZ", "MESSAGES"
    );
    for (key, s) in seen {
        let Some(t) = keys::parse(key) else { continue };
        // Over the messages' own span, once there are two of them; else over the window.
        let span = match (s.first, s.last) {
            (Some(a), Some(b)) if s.messages > 1 => b.duration_since(a).as_secs_f64(),
            _ => 0.0,
        };
        let hz = if span > 0.0 {
            (s.messages - 1) as f64 / span
        } else {
            s.messages as f64 / window
        };
        let ty = t.ty.clone().unwrap_or_else(|| "?".into());
        println!(
            "{:<40} {:<38} {:<9} {:>8.1} {:>9}  {}",
            t.name,
            ty,
            t.layout.as_str(),
            hz,
            s.messages,
            bound_to(&t, bindings)
        );
    }
}

/// Which vehicles a topic feeds (or is the diagnostics of), and as what.
fn bound_to(t: &keys::Topic, bindings: &[(String, Ros2Binding)]) -> String {
    let mut out = Vec::new();
    for (id, b) in bindings {
        if t.layout == Layout::RmwZenoh && t.domain != Some(b.domain) {
            continue;
        }
        let role = if t.name == b.odom() {
            Some(ODOMETRY.name)
        } else if t.name == b.joint() {
            Some(JOINT_STATE.name)
        } else if t.name == b.diagnostics() {
            Some("diagnostics")
        } else {
            None
        };
        if let Some(role) = role {
            let wrong =
                t.ty.as_deref()
                    .is_some_and(|ty| ty != role && role != "diagnostics");
            let note = if wrong { " (wrong type!)" } else { "" };
            out.push(format!("{id} ({role}){note}"));
        }
    }
    if out.is_empty() {
        "-".into()
    } else {
        out.join(", ")
    }
}

/// Every vehicle of the server that has a `ros2` binding.
async fn bindings(server: &str) -> Result<Vec<(String, Ros2Binding)>, CliError> {
    let http = reqwest::Client::new();
    let mut out = Vec::new();
    let mut cursor: Option<String> = None;
    loop {
        let mut url = format!("{}/api/v1/vehicles?limit=500", server.trim_end_matches('/'));
        if let Some(c) = &cursor {
            url.push_str("&cursor=");
            url.extend(form_urlencoded::byte_serialize(c.as_bytes()));
        }
        let mut req = http.get(url);
        if let Some(t) = super::connect::admin_token() {
            req = req.bearer_auth(t);
        }
        let failed = |e: String| CliError::Usage(format!("{server}: listing vehicles: {e}"));
        let page: serde_json::Value = req
            .send()
            .await
            .and_then(|r| r.error_for_status())
            .map_err(|e| failed(e.to_string()))?
            .json()
            .await
            .map_err(|e| failed(e.to_string()))?;
        for v in page["items"].as_array().into_iter().flatten() {
            let binding = v["config"].get("ros2").filter(|b| !b.is_null());
            if let (Some(id), Some(b)) = (v["id"].as_str(), binding)
                && let Ok(b) = serde_json::from_value::<Ros2Binding>(b.clone())
            {
                out.push((id.to_string(), b));
            }
        }
        match page["next_cursor"].as_str() {
            Some(c) => cursor = Some(c.to_string()),
            None => return Ok(out),
        }
    }
}
