//! `replay`: sample logs streamed to a server as vehicles, or (`--zenoh`) a bag's Odometry
//! and JointState played onto Zenoh as a robot under rmw_zenoh (or behind
//! zenoh-bridge-ros2dds) publishes them.

use super::connect::{PaceArgs, admin_token, connection};
use super::input::{BagArgs, Input};
use super::ros2::ZenohArgs;
use super::{CliError, DetectorArgs};
use crate::client::drive::{self, Feed, Pace};
use crate::ros2::bag::{self, Role};
use crate::ros2::keys::{self, Layout};
use crate::ros2::messages::{self, JOINT_STATE, ODOMETRY};
use crate::wire::{MAX_DOMAIN, Ros2Binding};
use clap::Args;
use std::path::PathBuf;
use std::time::{Duration, Instant, SystemTime};

#[derive(Args, Debug)]
pub struct ReplayArgs {
    /// Base URL of the server, e.g. http://127.0.0.1:8080 (or give --zenoh).
    #[arg(long, required_unless_present_any = ["zenoh_connect", "zenoh_listen", "zenoh_config"])]
    pub server: Option<String>,
    /// Play the bag onto Zenoh instead, as a robot publishes its topics there.
    #[command(flatten)]
    pub zenoh: ZenohArgs,
    /// With --zenoh: the robot's namespace; the bag's topics are published under it
    /// (`/odom` as `/robot7/odom`).
    #[arg(long, default_value = "/")]
    pub namespace: String,
    /// With --zenoh: the ROS domain (`ROS_DOMAIN_ID`), the first chunk of rmw_zenoh's keys.
    #[arg(long, default_value_t = 0)]
    pub domain: u16,
    /// With --zenoh: the key layout, rmw_zenoh (ROS 2's Zenoh middleware) or bridge
    /// (zenoh-bridge-ros2dds).
    #[arg(long, default_value = "rmw_zenoh")]
    pub layout: Layout,
    /// With --zenoh: keep the bag's stamps, instead of stamping each message as if recorded
    /// now (the bag's spacing kept).
    #[arg(long)]
    pub keep_stamps: bool,
    /// Sample logs (CSV, NDJSON or ROS 2 bags in MCAP, as `detect` reads); each streams as its
    /// own vehicle.
    #[arg(long, required = true)]
    pub input: Vec<PathBuf>,
    /// Vehicle id (one input only); by default each file's name without its extension.
    #[arg(long)]
    pub vehicle: Option<String>,
    /// The detector to register for each vehicle, as `detect` takes it.
    #[command(flatten)]
    pub detector: DetectorArgs,
    #[command(flatten)]
    pub bag: BagArgs,
    #[command(flatten)]
    pub pace: PaceArgs,
    /// Send binary frames instead of JSON.
    #[arg(long)]
    pub binary: bool,
}

pub fn replay(a: &ReplayArgs) -> Result<(), CliError> {
    if a.zenoh.config()?.is_some() {
        return super::runtime()?.block_on(onto_zenoh(a));
    }
    let server = a.server.clone().unwrap_or_default();
    if a.vehicle.is_some() && a.input.len() != 1 {
        return Err(CliError::Usage(
            "--vehicle names one vehicle: give one --input".into(),
        ));
    }
    let mut feeds = Vec::new();
    for path in &a.input {
        let mut reader = Input::open(path, &a.bag)?;
        let samples = reader
            .by_ref()
            .collect::<Result<Vec<_>, _>>()
            .map_err(|source| CliError::Log {
                path: path.display().to_string(),
                source,
            })?;
        // Each vehicle is registered with what its own log's torques are.
        let config = a
            .detector
            .vehicle_config(reader.torque().unwrap_or_default())?;
        let name = match &a.vehicle {
            Some(v) => v.clone(),
            None => path
                .file_stem()
                .and_then(|s| s.to_str())
                .ok_or_else(|| CliError::Usage(format!("{}: give --vehicle", path.display())))?
                .to_string(),
        };
        feeds.push(Feed {
            name,
            config,
            samples,
        });
    }
    let conn = connection(vec![server], admin_token(), a.pace.pace()?, a.binary);
    let names: Vec<String> = feeds.iter().map(|f| f.name.clone()).collect();
    let streamed = super::runtime()?.block_on(drive::stream(conn, feeds))?;
    println!();
    for name in names {
        let mine: Vec<String> = streamed
            .raised
            .iter()
            .filter(|r| r.vehicle == name)
            .map(|r| match r.raised_t {
                Some(t) => format!("{} @ {t}", r.kind),
                None => format!("{} @ null", r.kind),
            })
            .collect();
        let list = if mine.is_empty() {
            "-".to_string()
        } else {
            mine.join(", ")
        };
        println!("{name}: {list}");
    }
    println!(
        "{} samples in {:.1} s",
        streamed.samples,
        streamed.wall.as_secs_f64()
    );
    Ok(())
}

/// Publishes each bag's Odometry and JointState on Zenoh, paced by their stamps.
async fn onto_zenoh(a: &ReplayArgs) -> Result<(), CliError> {
    let [path] = a.input.as_slice() else {
        return Err(CliError::Usage(
            "--zenoh plays one bag: give one --input".into(),
        ));
    };
    let robot = Ros2Binding {
        namespace: a.namespace.clone(),
        domain: a.domain,
        ..Ros2Binding::default()
    };
    if a.domain > MAX_DOMAIN {
        return Err(CliError::Usage(format!(
            "--domain is 0 to {MAX_DOMAIN}, got {}",
            a.domain
        )));
    }
    robot.check().map_err(|e| CliError::Usage(e.to_string()))?;
    let bytes = std::fs::read(path).map_err(|source| CliError::Read {
        path: path.clone(),
        source,
    })?;
    let topics = a.bag.topics()?;
    let bag_error = |source| CliError::Bag {
        path: path.display().to_string(),
        source,
    };
    let mut raw = bag::messages(&bytes, &topics).map_err(bag_error)?;
    raw.retain(|m| messages::stamp_of(&m.data).is_some());
    raw.sort_by_key(|m| messages::stamp_of(&m.data));
    let Some(first) = raw.first().and_then(|m| messages::stamp_of(&m.data)) else {
        return Err(CliError::Usage(format!(
            "{}: no messages to play",
            path.display()
        )));
    };
    let session = a.zenoh.open().await?;
    let key_of = |topic: &str, ty| {
        let name = robot.resolve(topic.trim_start_matches('/'));
        keys::publication(a.layout, a.domain, &name, ty)
    };
    let odom = session
        .declare_publisher(key_of(&topics.odom, &ODOMETRY))
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .await;
    let joint = session
        .declare_publisher(key_of(&topics.joint, &JOINT_STATE))
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .await;
    let (odom, joint) = match (odom, joint) {
        (Ok(o), Ok(j)) => (o, j),
        (Err(e), _) | (_, Err(e)) => return Err(CliError::Usage(format!("Zenoh: {e}"))),
    };
    println!(
        "publishing {} messages to {} and {}",
        raw.len(),
        odom.key_expr(),
        joint.key_expr()
    );
    let pace = a.pace.pace()?;
    let now_ns = SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i64);
    let start = Instant::now();
    let mut gid = [0u8; 16];
    let _ = getrandom::fill(&mut gid);
    for (seq, mut m) in raw.into_iter().enumerate() {
        let stamp = messages::stamp_of(&m.data).unwrap_or(first);
        if let Pace::Speed(x) = pace {
            let due = start + Duration::from_secs_f64((stamp - first) as f64 / 1e9 / x);
            tokio::time::sleep_until(due.into()).await;
        }
        if !a.keep_stamps {
            messages::restamp(&mut m.data, now_ns + (stamp - first));
        }
        let publisher = match m.role {
            Role::Odometry => &odom,
            Role::JointState => &joint,
        };
        let mut put = publisher.put(m.data);
        if a.layout == Layout::RmwZenoh {
            put = put.attachment(keys::attachment(seq as i64 + 1, &gid));
        }
        put.await
            .map_err(|e| CliError::Usage(format!("publishing on Zenoh: {e}")))?;
    }
    println!("{} s", start.elapsed().as_secs_f64());
    let _ = session.close().await;
    Ok(())
}
