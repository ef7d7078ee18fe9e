//! Where a ROS 2 topic is on Zenoh, in the two layouts robots use:
//! - rmw_zenoh (ROS 2's Zenoh middleware): `<domain>/<topic>/<dds type>/<RIHS01 hash>`, e.g.
//!   `0/robot7/odom/nav_msgs::msg::dds_::Odometry_/RIHS01_3cc9…`;
//! - zenoh-bridge-ros2dds (a DDS robot's bridge): `<topic>`, e.g. `robot7/odom`.
//!
//! Topic names are fully qualified ROS names (`/robot7/odom`); a key has no leading slash.

use super::messages::{MessageType, NO_TYPE_HASH};

/// A key layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Layout {
    /// rmw_zenoh's: the domain, the topic, the type and its hash.
    RmwZenoh,
    /// zenoh-bridge-ros2dds's: the topic alone.
    Bridge,
}

impl Layout {
    /// Both, in the order a subscriber declares them.
    pub const ALL: [Layout; 2] = [Layout::RmwZenoh, Layout::Bridge];

    /// As the command line and the status spell it.
    pub fn as_str(self) -> &'static str {
        match self {
            Layout::RmwZenoh => "rmw_zenoh",
            Layout::Bridge => "bridge",
        }
    }
}

impl std::str::FromStr for Layout {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Layout::ALL
            .into_iter()
            .find(|l| l.as_str() == s)
            .ok_or_else(|| format!("a layout is rmw_zenoh or bridge, got {s:?}"))
    }
}

/// The topic as a key path: `/robot7/odom` → `robot7/odom`.
fn path(topic: &str) -> &str {
    topic.trim_start_matches('/')
}

/// The key a publisher of `ty` on `topic` puts its messages on.
pub fn publication(layout: Layout, domain: u16, topic: &str, ty: &MessageType) -> String {
    match layout {
        Layout::RmwZenoh => format!("{domain}/{}/{}/{}", path(topic), ty.dds, ty.rihs01),
        Layout::Bridge => path(topic).to_string(),
    }
}

/// The key expression a subscriber to `topic` declares: under rmw_zenoh any type and hash,
/// so that a publisher of the wrong type is seen and said, not silently missed.
pub fn subscription(layout: Layout, domain: u16, topic: &str) -> String {
    match layout {
        Layout::RmwZenoh => format!("{domain}/{}/*/*", path(topic)),
        Layout::Bridge => path(topic).to_string(),
    }
}

/// What a key says of its topic.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Topic {
    /// How it is laid out.
    pub layout: Layout,
    /// The domain (rmw_zenoh's keys only).
    pub domain: Option<u16>,
    /// The fully qualified name, `/robot7/odom`.
    pub name: String,
    /// The ROS type, `nav_msgs/msg/Odometry` (rmw_zenoh's keys only).
    pub ty: Option<String>,
    /// The type hash (rmw_zenoh's keys only).
    pub hash: Option<String>,
}

/// Reads a key: rmw_zenoh's when it starts with a domain and ends with a DDS type and a hash,
/// else the bridge's (its whole key is the topic). `None` for Zenoh's own keys (`@…`).
pub fn parse(key: &str) -> Option<Topic> {
    if key.starts_with('@') || key.is_empty() {
        return None;
    }
    let chunks: Vec<&str> = key.split('/').collect();
    if let [domain, name @ .., ty, hash] = chunks.as_slice()
        && !name.is_empty()
        && let (Ok(domain), Some(ros)) = (domain.parse::<u16>(), ros_type(ty))
    {
        return Some(Topic {
            layout: Layout::RmwZenoh,
            domain: Some(domain),
            name: format!("/{}", name.join("/")),
            ty: Some(ros),
            hash: Some(hash.to_string()),
        });
    }
    Some(Topic {
        layout: Layout::Bridge,
        domain: None,
        name: format!("/{key}"),
        ty: None,
        hash: None,
    })
}

/// `nav_msgs::msg::dds_::Odometry_` → `nav_msgs/msg/Odometry`.
fn ros_type(dds: &str) -> Option<String> {
    let (package, rest) = dds.split_once("::msg::dds_::")?;
    let name = rest.strip_suffix('_')?;
    Some(format!("{package}/msg/{name}"))
}

/// Whether a message on `key` (under rmw_zenoh) is of type `ty`: its DDS name, and its hash
/// or Humble's none. The bridge's keys carry no type, and are taken as they come.
pub fn is_of_type(key: &str, ty: &MessageType) -> Result<(), String> {
    let mut from_end = key.rsplit('/');
    let (hash, dds) = (from_end.next(), from_end.next());
    match (dds, hash) {
        (Some(d), Some(h)) if d == ty.dds && (h == ty.rihs01 || h == NO_TYPE_HASH) => Ok(()),
        (Some(d), Some(h)) if d == ty.dds => Err(format!(
            "{} of another definition (hash {h}; this server reads {})",
            ty.name, ty.rihs01
        )),
        _ => Err(format!(
            "{} where {} was expected",
            dds.and_then(ros_type)
                .unwrap_or_else(|| "an unknown type".into()),
            ty.name
        )),
    }
}

/// What rmw_zenoh sends beside each message, in zenoh-ext's serialisation: the
/// publisher's sequence number and the source time (ns since the Unix epoch, both i64
/// little-endian), then the publisher's 16-byte gid.
pub fn attachment(sequence: i64, gid: &[u8; 16]) -> Vec<u8> {
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i64);
    let mut a = Vec::with_capacity(32);
    a.extend_from_slice(&sequence.to_le_bytes());
    a.extend_from_slice(&now.to_le_bytes());
    a.extend_from_slice(gid);
    a
}

#[cfg(test)]
mod tests {
    use super::super::messages::{DIAGNOSTIC_ARRAY, ODOMETRY};
    use super::*;

    #[test]
    fn keys_of_both_layouts_as_robots_put_them() {
        let k = publication(Layout::RmwZenoh, 0, "/robot7/odom", &ODOMETRY);
        assert_eq!(
            k,
            "0/robot7/odom/nav_msgs::msg::dds_::Odometry_/RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0"
        );
        assert_eq!(
            publication(Layout::Bridge, 0, "/robot7/odom", &ODOMETRY),
            "robot7/odom"
        );
        assert_eq!(
            subscription(Layout::RmwZenoh, 3, "/a/b/odom"),
            "3/a/b/odom/*/*"
        );
        let d = publication(Layout::RmwZenoh, 0, "/diagnostics", &DIAGNOSTIC_ARRAY);
        assert!(
            d.starts_with("0/diagnostics/diagnostic_msgs::msg::dds_::DiagnosticArray_/RIHS01_5a8a")
        );
    }

    #[test]
    fn a_key_reads_back_as_its_topic_type_and_hash() {
        let k = publication(Layout::RmwZenoh, 12, "/site/robot7/odom", &ODOMETRY);
        let t = parse(&k).unwrap();
        assert_eq!(t.layout, Layout::RmwZenoh);
        assert_eq!((t.domain, t.name.as_str()), (Some(12), "/site/robot7/odom"));
        assert_eq!(t.ty.as_deref(), Some("nav_msgs/msg/Odometry"));
        assert_eq!(t.hash.as_deref(), Some(ODOMETRY.rihs01));
        let b = parse("robot7/joint_states").unwrap();
        assert_eq!(
            (b.layout, b.name.as_str()),
            (Layout::Bridge, "/robot7/joint_states")
        );
        // A bridge topic whose first chunk is a number is still a bridge topic.
        assert_eq!(parse("7/odom").unwrap().layout, Layout::Bridge);
        assert_eq!(parse("@ros2_lv/0/x"), None);
    }

    #[test]
    fn a_message_of_another_type_or_definition_is_told_apart() {
        let k = publication(Layout::RmwZenoh, 0, "/odom", &ODOMETRY);
        assert_eq!(is_of_type(&k, &ODOMETRY), Ok(()));
        let humble = format!("0/odom/{}/{NO_TYPE_HASH}", ODOMETRY.dds);
        assert_eq!(is_of_type(&humble, &ODOMETRY), Ok(()));
        let e = is_of_type(&format!("0/odom/{}/RIHS01_00", ODOMETRY.dds), &ODOMETRY).unwrap_err();
        assert!(e.contains("another definition"), "{e}");
        let e = is_of_type("0/odom/std_msgs::msg::dds_::String_/RIHS01_1", &ODOMETRY).unwrap_err();
        assert!(
            e.starts_with("std_msgs/msg/String where nav_msgs/msg/Odometry"),
            "{e}"
        );
    }
}
