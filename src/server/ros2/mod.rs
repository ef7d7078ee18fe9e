//! Robots live over ROS 2 (`serve --zenoh`): each vehicle registered with `ros2` is
//! subscribed to on Zenoh, in both key layouts ([`crate::ros2::keys`]), on the node whose
//! actor runs it; its Odometry and JointState are paired into samples that go through
//! [`super::dispatch::Dispatch::submit`] as any other source's; its verdict goes back as a
//! `diagnostic_msgs/msg/DiagnosticArray`.
//!
//! - [`bridge`]: one task that keeps a [`binding`] for every bound vehicle whose actor is
//!   here, following the fleet (registrations, deletions, a cluster's hand-overs), and hands
//!   each the alarm events of its vehicle;
//! - [`binding`]: one task a vehicle: its subscribers, its pairing, its counts, its
//!   diagnostics;
//! - [`diagnostics`]: the verdict as a DiagnosticArray.

mod binding;
pub mod bridge;
mod diagnostics;

pub use bridge::Bridge;

use std::path::PathBuf;

/// How the server joins Zenoh.
#[derive(Debug, Clone, Default)]
pub struct ZenohConfig {
    /// Routers or peers to connect to, e.g. `tcp/127.0.0.1:7447`.
    pub connect: Vec<String>,
    /// Endpoints to listen on, for robots that connect to the server.
    pub listen: Vec<String>,
    /// A Zenoh configuration file (JSON5): TLS, user and password, namespaces, scouting. The
    /// endpoints above are added to its own.
    pub file: Option<PathBuf>,
}

/// Why the server could not join Zenoh.
#[derive(Debug, thiserror::Error)]
pub enum ZenohError {
    /// The configuration file or an endpoint is not valid.
    #[error("Zenoh configuration: {0}")]
    Config(String),
    /// The session did not open (an endpoint cannot be listened on, say).
    #[error("opening the Zenoh session: {0}")]
    Open(String),
}

/// Opens the session. Without a file, a peer that scouts no one: it meets exactly the
/// endpoints it is given (multicast scouting would join whatever robots share the LAN).
pub async fn open(c: &ZenohConfig) -> Result<zenoh::Session, ZenohError> {
    let config_error = |e: zenoh::Error| ZenohError::Config(e.to_string());
    let mut config = match &c.file {
        Some(path) => zenoh::Config::from_file(path)
            .map_err(|e| ZenohError::Config(format!("{}: {e}", path.display())))?,
        None => {
            let mut z = zenoh::Config::default();
            z.insert_json5("scouting/multicast/enabled", "false")
                .map_err(config_error)?;
            z
        }
    };
    for (key, endpoints) in [
        ("connect/endpoints", &c.connect),
        ("listen/endpoints", &c.listen),
    ] {
        if !endpoints.is_empty() {
            let list = serde_json::to_string(endpoints).unwrap_or_default();
            config.insert_json5(key, &list).map_err(config_error)?;
        }
    }
    zenoh::open(config)
        .await
        .map_err(|e| ZenohError::Open(e.to_string()))
}
