//! A vehicle's ROS 2 topics: the `"ros2"` field of its registration, which binds it to the
//! Odometry and JointState a robot publishes over Zenoh (`serve --zenoh`). Checked when it is
//! read, so that a registration with a name no ROS 2 graph could hold is refused with the
//! reason, not subscribed to in vain.

use serde::{Deserialize, Serialize};

/// The joints of actuators 1-4 when none are given: front left, front right, rear left, rear
/// right, as the paper numbers the wheels (and as the MCAP reader takes them).
pub const DEFAULT_JOINTS: [&str; 4] = [
    "front_left_wheel_joint",
    "front_right_wheel_joint",
    "rear_left_wheel_joint",
    "rear_right_wheel_joint",
];

/// The highest `ROS_DOMAIN_ID` (REP 2000: 0 to 232, the ports DDS derives from it).
pub const MAX_DOMAIN: u16 = 232;

/// Where a vehicle's topics are (the description's patterns say what [`Ros2Binding::check`]
/// enforces: tokens of letters, digits and `_`, none starting with a digit, none holding
/// `__`): `{"namespace": "/robot7", "domain": 0, "odom_topic":
/// "odom", "joint_topic": "joint_states", "joints": [...]}`. Topic names are relative to the
/// namespace unless they start with `/`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "server", derive(utoipa::ToSchema))]
// `deny_unknown_fields` for the description (`Unchecked` enforces it).
#[serde(try_from = "Unchecked", deny_unknown_fields)]
pub struct Ros2Binding {
    /// The robot's namespace, e.g. `/robot7`; `/` for none.
    #[cfg_attr(
        feature = "server",
        schema(
            required = false,
            default = "/",
            example = "/robot7",
            pattern = r"^(/|(/(([A-Za-z]|_[A-Za-z0-9])([A-Za-z0-9]|_[A-Za-z0-9])*_?|_))+)$",
            max_length = 256
        )
    )]
    pub namespace: String,
    /// The ROS domain (`ROS_DOMAIN_ID`, 0 to 232): the first chunk of rmw_zenoh's keys.
    #[cfg_attr(
        feature = "server",
        schema(required = false, default = 0, maximum = 232)
    )]
    pub domain: u16,
    /// The `nav_msgs/msg/Odometry` topic.
    #[cfg_attr(
        feature = "server",
        schema(
            required = false,
            default = "odom",
            pattern = r"^/?(([A-Za-z]|_[A-Za-z0-9])([A-Za-z0-9]|_[A-Za-z0-9])*_?|_)(/(([A-Za-z]|_[A-Za-z0-9])([A-Za-z0-9]|_[A-Za-z0-9])*_?|_))*$",
            max_length = 256
        )
    )]
    pub odom_topic: String,
    /// The `sensor_msgs/msg/JointState` topic, whose `effort` is the wheels' torques.
    #[cfg_attr(
        feature = "server",
        schema(
            required = false,
            default = "joint_states",
            pattern = r"^/?(([A-Za-z]|_[A-Za-z0-9])([A-Za-z0-9]|_[A-Za-z0-9])*_?|_)(/(([A-Za-z]|_[A-Za-z0-9])([A-Za-z0-9]|_[A-Za-z0-9])*_?|_))*$",
            max_length = 256
        )
    )]
    pub joint_topic: String,
    /// The joint names of actuators 1-4, in the paper's numbering (front left, front right,
    /// rear left, rear right); the driver may publish them in any order.
    #[cfg_attr(feature = "server", schema(schema_with = joints_schema, required = false))]
    pub joints: [String; 4],
}

impl Default for Ros2Binding {
    fn default() -> Self {
        Self {
            namespace: "/".into(),
            domain: 0,
            odom_topic: "odom".into(),
            joint_topic: "joint_states".into(),
            joints: DEFAULT_JOINTS.map(String::from),
        }
    }
}

/// `joints` in the OpenAPI description: four different names.
#[cfg(feature = "server")]
fn joints_schema() -> utoipa::openapi::schema::Array {
    use utoipa::openapi::schema::{ArrayBuilder, ObjectBuilder, Type};
    let name = ObjectBuilder::new()
        .schema_type(Type::String)
        .min_length(Some(1))
        .max_length(Some(256));
    ArrayBuilder::new()
        .items(name)
        .min_items(Some(4))
        .max_items(Some(4))
        .unique_items(true)
        .default(Some(serde_json::json!(DEFAULT_JOINTS)))
        .description(Some(
            "The joint names of actuators 1-4, in the paper's numbering (front left, front \
             right, rear left, rear right); the driver may publish them in any order.",
        ))
        .build()
}

/// What a registration says before it is checked: a missing field takes its default, a
/// null is refused (the description says a string or a number).
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Unchecked {
    #[serde(default = "Unchecked::namespace")]
    namespace: String,
    /// A number, as JSON Schema's integers are: `161.0` is 161.
    #[serde(default)]
    domain: f64,
    #[serde(default = "Unchecked::odom")]
    odom_topic: String,
    #[serde(default = "Unchecked::joint")]
    joint_topic: String,
    #[serde(default = "Unchecked::joints")]
    joints: [String; 4],
}

impl Unchecked {
    fn namespace() -> String {
        Ros2Binding::default().namespace
    }
    fn odom() -> String {
        Ros2Binding::default().odom_topic
    }
    fn joint() -> String {
        Ros2Binding::default().joint_topic
    }
    fn joints() -> [String; 4] {
        Ros2Binding::default().joints
    }
}

/// Why a binding is refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InvalidBinding {
    /// A name that is not a ROS 2 name.
    #[error("ros2.{field} {value:?} is not a ROS 2 name: {why}")]
    Name {
        /// Which field.
        field: &'static str,
        /// What it was.
        value: String,
        /// The rule it breaks.
        why: &'static str,
    },
    /// A domain out of range.
    #[error("ros2.domain {0} is not an integer from 0 to 232")]
    Domain(f64),
    /// A joint named twice, or not at all.
    #[error("ros2.joints must be four different, non-empty names; got {0:?}")]
    Joints([String; 4]),
}

impl TryFrom<Unchecked> for Ros2Binding {
    type Error = InvalidBinding;
    fn try_from(u: Unchecked) -> Result<Self, InvalidBinding> {
        let d = u.domain;
        if d.fract() != 0.0 || !(0.0..=f64::from(MAX_DOMAIN)).contains(&d) {
            return Err(InvalidBinding::Domain(d));
        }
        let b = Ros2Binding {
            namespace: u.namespace,
            domain: d as u16,
            odom_topic: u.odom_topic,
            joint_topic: u.joint_topic,
            joints: u.joints,
        };
        b.check()?;
        Ok(b)
    }
}

impl Ros2Binding {
    /// Checks every field against the ROS 2 naming rules (and so against Zenoh's key rules:
    /// no `*`, `$`, `?`, `#` or empty chunk can get through).
    pub fn check(&self) -> Result<(), InvalidBinding> {
        let ns = &self.namespace;
        if ns != "/" {
            if !ns.starts_with('/') {
                return Err(name_error("namespace", ns, "a namespace starts with '/'"));
            }
            tokens("namespace", ns, &ns[1..])?;
        }
        for (field, topic) in [
            ("odom_topic", &self.odom_topic),
            ("joint_topic", &self.joint_topic),
        ] {
            tokens(field, topic, topic.strip_prefix('/').unwrap_or(topic))?;
        }
        if self.domain > MAX_DOMAIN {
            return Err(InvalidBinding::Domain(f64::from(self.domain)));
        }
        let j = &self.joints;
        let distinct = (0..4).all(|a| (a + 1..4).all(|b| j[a] != j[b]));
        if !distinct || j.iter().any(|n| n.is_empty() || n.len() > 256) {
            return Err(InvalidBinding::Joints(j.clone()));
        }
        Ok(())
    }

    /// A topic's fully qualified name: `/robot7/odom` for `odom`, itself when absolute.
    pub fn resolve(&self, topic: &str) -> String {
        match (topic.starts_with('/'), self.namespace.as_str()) {
            (true, _) => topic.to_string(),
            (false, "/") => format!("/{topic}"),
            (false, ns) => format!("{ns}/{topic}"),
        }
    }

    /// The Odometry topic's fully qualified name.
    pub fn odom(&self) -> String {
        self.resolve(&self.odom_topic)
    }

    /// The JointState topic's fully qualified name.
    pub fn joint(&self) -> String {
        self.resolve(&self.joint_topic)
    }

    /// Where the vehicle's verdict goes: `<namespace>/diagnostics`.
    pub fn diagnostics(&self) -> String {
        self.resolve("diagnostics")
    }
}

fn name_error(field: &'static str, value: &str, why: &'static str) -> InvalidBinding {
    InvalidBinding::Name {
        field,
        value: value.to_string(),
        why,
    }
}

/// `path` (a name without its leading '/') as tokens of letters, digits and underscores, none
/// empty or starting with a digit, and no `__` (REP 144, ROS 2's topic and service names).
fn tokens(field: &'static str, whole: &str, path: &str) -> Result<(), InvalidBinding> {
    if whole.len() > 256 {
        return Err(name_error(field, whole, "at most 256 characters"));
    }
    for t in path.split('/') {
        if t.is_empty() {
            return Err(name_error(
                field,
                whole,
                "an empty token (or a trailing '/')",
            ));
        }
        if !t.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_') {
            return Err(name_error(
                field,
                whole,
                "only letters, digits, '_' and '/'",
            ));
        }
        if t.as_bytes()[0].is_ascii_digit() {
            return Err(name_error(field, whole, "a token starts with a digit"));
        }
        if t.contains("__") {
            return Err(name_error(field, whole, "'__' is reserved"));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(json: &str) -> Result<Ros2Binding, String> {
        serde_json::from_str(json).map_err(|e| e.to_string())
    }

    #[test]
    fn missing_fields_take_the_mcap_readers_defaults() {
        let b = parse(r#"{"namespace": "/robot7"}"#).unwrap();
        assert_eq!(b.odom(), "/robot7/odom");
        assert_eq!(b.joint(), "/robot7/joint_states");
        assert_eq!(b.diagnostics(), "/robot7/diagnostics");
        assert_eq!(b.joints, DEFAULT_JOINTS.map(String::from));
        let root = parse("{}").unwrap();
        assert_eq!((root.odom(), root.domain), ("/odom".to_string(), 0));
        // An absolute topic ignores the namespace, as in ROS.
        let abs = parse(r#"{"namespace": "/a/b", "odom_topic": "/x/odom"}"#).unwrap();
        assert_eq!(abs.odom(), "/x/odom");
        assert_eq!(abs.joint(), "/a/b/joint_states");
    }

    #[test]
    fn names_a_ros_graph_cannot_hold_are_refused_with_the_rule() {
        for (json, says) in [
            (r#"{"namespace": "robot7"}"#, "starts with '/'"),
            (r#"{"namespace": "/robot7/"}"#, "empty token"),
            (r#"{"namespace": "/robot*"}"#, "only letters"),
            (r#"{"namespace": "/7robot"}"#, "starts with a digit"),
            (r#"{"odom_topic": "a__b"}"#, "reserved"),
            (r#"{"joint_topic": "a//b"}"#, "empty token"),
            (r#"{"joint_topic": "$x"}"#, "only letters"),
            (r#"{"domain": 233}"#, "not an integer from 0 to 232"),
            (r#"{"domain": 1.5}"#, "not an integer from 0 to 232"),
            (r#"{"domain": -1}"#, "not an integer from 0 to 232"),
            (r#"{"joints": ["a", "b", "a", "c"]}"#, "four different"),
            (r#"{"joints": ["a", "b", "", "c"]}"#, "four different"),
            (r#"{"joints": ["a", "b", "c"]}"#, "array of length 4"),
            (r#"{"topic": "odom"}"#, "unknown field"),
            (r#"{"odom_topic": null}"#, "invalid type: null"),
        ] {
            let e = parse(json).unwrap_err();
            assert!(e.contains(says), "{json}: {e}");
        }
    }

    #[test]
    fn a_binding_reads_back_as_it_was_written() {
        let b = parse(
            r#"{"namespace": "/site/robot7", "domain": 42, "odom_topic": "odometry/filtered",
                "joint_topic": "joint_states", "joints": ["fl", "fr", "rl", "rr"]}"#,
        )
        .unwrap();
        let text = serde_json::to_string(&b).unwrap();
        assert_eq!(parse(&text).unwrap(), b);
        // JSON Schema's integers: 42.0 is 42.
        let d = parse(r#"{"namespace": "/site/robot7", "domain": 42.0}"#).unwrap();
        assert_eq!(d.domain, 42);
        assert_eq!(b.odom(), "/site/robot7/odometry/filtered");
    }
}
