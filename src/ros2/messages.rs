//! The ROS 2 messages ugv-fdi reads and writes, in CDR (the `cdr` crate), with no ROS install:
//! `nav_msgs/msg/Odometry` and `sensor_msgs/msg/JointState` in, from a bag or from Zenoh;
//! `diagnostic_msgs/msg/DiagnosticArray` out.
//!
//! CDR is positional: the structs below follow the message definitions field for field, and
//! their field names are for the reader only.

use serde::de::{Deserializer, SeqAccess, Visitor};
use serde::{Deserialize, Serialize};
use std::fmt;

/// A message type by its three names.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MessageType {
    /// As ROS 2 spells it: `nav_msgs/msg/Odometry`.
    pub name: &'static str,
    /// As DDS and rmw_zenoh's keys spell it: `nav_msgs::msg::dds_::Odometry_`.
    pub dds: &'static str,
    /// The type's hash (REP 2011's RIHS01, the same in Jazzy, Kilted and Rolling), the last
    /// chunk of rmw_zenoh's keys: a subscription matches only a publisher of the same hash.
    pub rihs01: &'static str,
}

/// `nav_msgs/msg/Odometry`.
pub const ODOMETRY: MessageType = MessageType {
    name: "nav_msgs/msg/Odometry",
    dds: "nav_msgs::msg::dds_::Odometry_",
    rihs01: "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0",
};

/// `sensor_msgs/msg/JointState`.
pub const JOINT_STATE: MessageType = MessageType {
    name: "sensor_msgs/msg/JointState",
    dds: "sensor_msgs::msg::dds_::JointState_",
    rihs01: "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e",
};

/// `diagnostic_msgs/msg/DiagnosticArray`.
pub const DIAGNOSTIC_ARRAY: MessageType = MessageType {
    name: "diagnostic_msgs/msg/DiagnosticArray",
    dds: "diagnostic_msgs::msg::dds_::DiagnosticArray_",
    rihs01: "RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e",
};

/// What Humble's rmw_zenoh puts where the hash goes: its type support has none.
pub const NO_TYPE_HASH: &str = "TypeHashNotSupported";

/// Why a message was not read.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    /// The bytes are not a CDR message of the type.
    #[error("does not decode as {expected}: {reason}")]
    Cdr {
        /// The type it should be.
        expected: &'static str,
        /// The decoder's reason.
        reason: String,
    },
    /// A joint name that a JointState does not list.
    #[error(
        "joint {joint:?} (actuator {actuator}) is not in the JointState at stamp {stamp}; it names {available}"
    )]
    MissingJoint {
        /// The name asked for.
        joint: String,
        /// 1-4.
        actuator: usize,
        /// The message's stamp, s.
        stamp: f64,
        /// The names it has.
        available: String,
    },
    /// A JointState whose `effort` does not cover its names.
    #[error("the JointState at stamp {stamp} has {names} names but {efforts} efforts")]
    EffortLength {
        /// The message's stamp, s.
        stamp: f64,
        /// `name`'s length.
        names: usize,
        /// `effort`'s length.
        efforts: usize,
    },
}

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
pub struct Time {
    /// Seconds since the robot's epoch.
    pub sec: i32,
    /// Nanoseconds within the second.
    pub nanosec: u32,
}

impl Time {
    /// Nanoseconds since the robot's epoch: exact, where seconds in an f64 would keep only
    /// about 0.2 µs of a stamp near 1.7e9 s.
    pub fn nanos(&self) -> i64 {
        self.sec as i64 * 1_000_000_000 + self.nanosec as i64
    }

    /// The stamp of `nanos` since the epoch (which must be representable: |s| < 2³¹).
    pub fn of_nanos(nanos: i64) -> Self {
        Self {
            sec: nanos.div_euclid(1_000_000_000) as i32,
            nanosec: nanos.rem_euclid(1_000_000_000) as u32,
        }
    }
}

/// A CDR string read as the sequence of bytes it is on the wire (a u32 length, then the
/// bytes and a NUL): the `cdr` crate's own string reader allocates the length a payload
/// claims before it reads a byte, so that 16 hostile bytes cost it half a gigabyte and
/// seconds. A sequence is read element by element, bounded by the bytes there are.
fn text<'de, D: Deserializer<'de>>(d: D) -> Result<String, D::Error> {
    let mut bytes = Vec::<u8>::deserialize(d)?;
    if bytes.last() == Some(&0) {
        bytes.pop();
    }
    String::from_utf8(bytes).map_err(serde::de::Error::custom)
}

/// A sequence of CDR strings, each read as [`text`] reads one.
fn texts<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<String>, D::Error> {
    struct Text(String);
    impl<'de> Deserialize<'de> for Text {
        fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
            text(d).map(Text)
        }
    }
    Ok(Vec::<Text>::deserialize(d)?
        .into_iter()
        .map(|t| t.0)
        .collect())
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Header {
    /// When.
    pub stamp: Time,
    /// The frame.
    #[serde(deserialize_with = "text")]
    pub frame_id: String,
}

#[derive(Deserialize)]
struct Xyz {
    _x: f64,
    _y: f64,
    z: f64,
}

#[derive(Deserialize)]
struct Point {
    x: f64,
    y: f64,
    _z: f64,
}

#[derive(Deserialize)]
pub(super) struct Quaternion {
    pub(super) x: f64,
    pub(super) y: f64,
    pub(super) z: f64,
    pub(super) w: f64,
}

#[derive(Deserialize)]
struct Pose {
    position: Point,
    orientation: Quaternion,
}

/// A 6×6 covariance, row-major: read past (36 doubles; serde's arrays stop at 32).
struct Covariance;

impl<'de> Deserialize<'de> for Covariance {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Skip;
        impl<'de> Visitor<'de> for Skip {
            type Value = Covariance;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("36 doubles")
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Covariance, A::Error> {
                for i in 0..36 {
                    seq.next_element::<f64>()?
                        .ok_or_else(|| serde::de::Error::invalid_length(i, &self))?;
                }
                Ok(Covariance)
            }
        }
        d.deserialize_tuple(36, Skip)
    }
}

#[derive(Deserialize)]
struct PoseWithCovariance {
    pose: Pose,
    _covariance: Covariance,
}

#[derive(Deserialize)]
struct Twist {
    _linear: Xyz,
    angular: Xyz,
}

#[derive(Deserialize)]
struct TwistWithCovariance {
    twist: Twist,
    _covariance: Covariance,
}

/// `nav_msgs/msg/Odometry`, field for field.
#[derive(Deserialize)]
struct Odometry {
    header: Header,
    #[serde(deserialize_with = "text")]
    _child_frame_id: String,
    pose: PoseWithCovariance,
    twist: TwistWithCovariance,
}

/// `sensor_msgs/msg/JointState`, field for field.
#[derive(Deserialize)]
pub(super) struct JointState {
    pub(super) header: Header,
    #[serde(deserialize_with = "texts")]
    pub(super) name: Vec<String>,
    pub(super) _position: Vec<f64>,
    pub(super) _velocity: Vec<f64>,
    pub(super) effort: Vec<f64>,
}

/// Yaw of a unit quaternion, in (−π, π].
pub(super) fn yaw(q: &Quaternion) -> f64 {
    (2.0 * (q.w * q.z + q.x * q.y)).atan2(1.0 - 2.0 * (q.y * q.y + q.z * q.z))
}

/// One Odometry as `[x, y, θ, θ̇]` at its stamp (ns).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Planar {
    /// The header's stamp, ns.
    pub stamp: i64,
    /// `[x, y, θ, θ̇]`.
    pub y: [f64; 4],
}

/// One JointState's torques for actuators 1-4 at its stamp (ns).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Torques {
    /// The header's stamp, ns.
    pub stamp: i64,
    /// The efforts of actuators 1-4.
    pub tau: [f64; 4],
}

fn cdr_error(expected: &'static str) -> impl Fn(cdr::Error) -> DecodeError {
    move |e| DecodeError::Cdr {
        expected,
        reason: e.to_string(),
    }
}

/// An Odometry's pose and yaw rate.
pub fn decode_odometry(bytes: &[u8]) -> Result<Planar, DecodeError> {
    let m: Odometry = cdr::deserialize(bytes).map_err(cdr_error(ODOMETRY.name))?;
    let p = &m.pose.pose;
    Ok(Planar {
        stamp: m.header.stamp.nanos(),
        y: [
            p.position.x,
            p.position.y,
            yaw(&p.orientation),
            m.twist.twist.angular.z,
        ],
    })
}

/// A JointState's efforts for actuators 1-4, by joint name.
pub fn decode_joint_state(bytes: &[u8], joints: &[String; 4]) -> Result<Torques, DecodeError> {
    let m: JointState = cdr::deserialize(bytes).map_err(cdr_error(JOINT_STATE.name))?;
    by_name(&m, joints)
}

/// The efforts of actuators 1-4, by joint name.
pub(super) fn by_name(m: &JointState, joints: &[String; 4]) -> Result<Torques, DecodeError> {
    let stamp = m.header.stamp.nanos();
    if m.effort.len() < m.name.len() {
        return Err(DecodeError::EffortLength {
            stamp: seconds(stamp),
            names: m.name.len(),
            efforts: m.effort.len(),
        });
    }
    let mut tau = [0.0; 4];
    for (k, joint) in joints.iter().enumerate() {
        let i =
            m.name
                .iter()
                .position(|n| n == joint)
                .ok_or_else(|| DecodeError::MissingJoint {
                    joint: joint.clone(),
                    actuator: k + 1,
                    stamp: seconds(stamp),
                    available: m.name.join(", "),
                })?;
        tau[k] = m.effort[i];
    }
    Ok(Torques { stamp, tau })
}

/// Seconds of a stamp in nanoseconds.
pub fn seconds(nanos: i64) -> f64 {
    // Division, not a product with 1e-9: exactly the nearest double to the decimal stamp.
    nanos as f64 / 1e9
}

/// The header stamp (ns) of a serialised message that starts with a `std_msgs/Header`;
/// `None` when the bytes are too short or not CDR.
pub fn stamp_of(message: &[u8]) -> Option<i64> {
    let little = match message.get(..2)? {
        [0, 1] => true,
        [0, 0] => false,
        _ => return None,
    };
    let field = |at: usize| -> Option<[u8; 4]> { message.get(at..at + 4)?.try_into().ok() };
    let (sec, nanosec) = (field(4)?, field(8)?);
    let t = if little {
        Time {
            sec: i32::from_le_bytes(sec),
            nanosec: u32::from_le_bytes(nanosec),
        }
    } else {
        Time {
            sec: i32::from_be_bytes(sec),
            nanosec: u32::from_be_bytes(nanosec),
        }
    };
    Some(t.nanos())
}

/// Rewrites the header stamp of a serialised message that starts with a `std_msgs/Header`
/// (Odometry and JointState do): what a replay does to publish a bag as if recorded now.
/// False when the bytes are too short or not CDR.
pub fn restamp(message: &mut [u8], stamp_ns: i64) -> bool {
    let Some(kind) = message.get(..4) else {
        return false;
    };
    let little = match kind {
        [0, 1, _, _] => true,
        [0, 0, _, _] => false,
        _ => return false,
    };
    let Some(body) = message.get_mut(4..12) else {
        return false;
    };
    let t = Time::of_nanos(stamp_ns);
    let (sec, nanosec) = if little {
        (t.sec.to_le_bytes(), t.nanosec.to_le_bytes())
    } else {
        (t.sec.to_be_bytes(), t.nanosec.to_be_bytes())
    };
    body[..4].copy_from_slice(&sec);
    body[4..].copy_from_slice(&nanosec);
    true
}

/// `diagnostic_msgs/msg/DiagnosticStatus`'s levels (a `byte`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Level {
    /// Working.
    Ok = 0,
    /// Degraded.
    Warn = 1,
    /// Failed.
    Error = 2,
    /// Nothing known.
    Stale = 3,
}

/// `diagnostic_msgs/msg/KeyValue`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KeyValue {
    /// What.
    #[serde(deserialize_with = "text")]
    pub key: String,
    /// Its value, as text.
    #[serde(deserialize_with = "text")]
    pub value: String,
}

/// `diagnostic_msgs/msg/DiagnosticStatus`, field for field.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DiagnosticStatus {
    /// [`Level`] as a byte.
    pub level: u8,
    /// What it is about.
    #[serde(deserialize_with = "text")]
    pub name: String,
    /// The verdict, for a person.
    #[serde(deserialize_with = "text")]
    pub message: String,
    /// The hardware it is about.
    #[serde(deserialize_with = "text")]
    pub hardware_id: String,
    /// The numbers behind it.
    pub values: Vec<KeyValue>,
}

/// `diagnostic_msgs/msg/DiagnosticArray`, field for field.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct DiagnosticArray {
    /// When it was made.
    pub header: Header,
    /// One per component.
    pub status: Vec<DiagnosticStatus>,
}

impl DiagnosticArray {
    /// As CDR, little-endian, with its encapsulation header: what a ROS 2 subscription takes.
    pub fn encode(&self) -> Vec<u8> {
        // Serialising strings, vectors and numbers into a Vec cannot fail.
        cdr::serialize::<_, _, cdr::CdrLe>(self, cdr::Infinite).unwrap_or_default()
    }

    /// Reads one back (the tests' and `ros2 topics`' side).
    pub fn decode(bytes: &[u8]) -> Result<Self, DecodeError> {
        cdr::deserialize(bytes).map_err(cdr_error(DIAGNOSTIC_ARRAY.name))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yaw_of_a_quaternion_wraps_at_pi() {
        for theta in [0.0, 0.5, -1.0, 3.0, -3.0, std::f64::consts::PI] {
            let q = Quaternion {
                x: 0.0,
                y: 0.0,
                z: (theta / 2.0_f64).sin(),
                w: (theta / 2.0_f64).cos(),
            };
            assert!((yaw(&q) - theta).abs() < 1e-12, "{theta}: {}", yaw(&q));
        }
        // 3π/2 reads as -π/2.
        let t = 1.5 * std::f64::consts::PI;
        let q = Quaternion {
            x: 0.0,
            y: 0.0,
            z: (t / 2.0).sin(),
            w: (t / 2.0).cos(),
        };
        assert!((yaw(&q) + std::f64::consts::FRAC_PI_2).abs() < 1e-12);
    }

    fn joint_state(stamp: Time, names: Vec<String>, effort: Vec<f64>) -> JointState {
        JointState {
            header: Header {
                stamp,
                frame_id: String::new(),
            },
            name: names,
            _position: vec![],
            _velocity: vec![],
            effort,
        }
    }

    #[test]
    fn efforts_are_taken_by_joint_name_in_any_order() {
        let stamp = Time {
            sec: 1_765_000_000,
            nanosec: 10_000_000,
        };
        // A driver's order: rear_right, front_left, rear_left, front_right.
        let names = [3, 0, 2, 1].map(|k| crate::wire::DEFAULT_JOINTS[k].to_string());
        let m = joint_state(stamp, names.to_vec(), vec![4.0, 1.0, 3.0, 2.0]);
        let joints = crate::wire::DEFAULT_JOINTS.map(String::from);
        let t = by_name(&m, &joints).unwrap();
        assert_eq!(t.tau, [1.0, 2.0, 3.0, 4.0]);
        assert_eq!(t.stamp, 1_765_000_000_010_000_000);
        let mut other = joints.clone();
        other[2] = "rear_middle".into();
        let e = by_name(&m, &other).unwrap_err().to_string();
        assert!(e.contains("\"rear_middle\" (actuator 3)"), "{e}");
        let short = joint_state(stamp, names.to_vec(), vec![1.0]);
        assert!(matches!(
            by_name(&short, &joints),
            Err(DecodeError::EffortLength {
                names: 4,
                efforts: 1,
                ..
            })
        ));
    }

    #[test]
    fn a_restamped_message_decodes_with_the_new_stamp_and_nothing_else_changed() {
        // The fixture's first JointState, as the reference MCAP writer stored it.
        let bag = std::fs::read(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/tests/data/circle-fault-wheel2.mcap"
        ))
        .unwrap();
        let joints = crate::wire::DEFAULT_JOINTS.map(String::from);
        let mut message = mcap::MessageStream::new(&bag)
            .unwrap()
            .map(|m| m.unwrap())
            .find(|m| m.channel.topic == "/joint_states")
            .unwrap()
            .data
            .into_owned();
        let before = decode_joint_state(&message, &joints).unwrap();
        let now = 1_798_000_000_123_456_789;
        assert_eq!(stamp_of(&message), Some(before.stamp));
        assert!(restamp(&mut message, now));
        assert_eq!(stamp_of(&message), Some(now));
        let after = decode_joint_state(&message, &joints).unwrap();
        assert_eq!((after.stamp, after.tau), (now, before.tau));
        assert!(!restamp(&mut [0, 1, 0], now));
        assert!(!restamp(&mut [9, 9, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0], now));
    }

    #[test]
    fn a_diagnostic_array_reads_back_and_starts_with_the_cdr_le_header() {
        let a = DiagnosticArray {
            header: Header {
                stamp: Time::of_nanos(-1),
                frame_id: String::new(),
            },
            status: vec![DiagnosticStatus {
                level: Level::Error as u8,
                name: "ugv_fdi: fl".into(),
                message: "actuator fault".into(),
                hardware_id: "ugv-7".into(),
                values: vec![KeyValue {
                    key: "residual".into(),
                    value: "0.5".into(),
                }],
            }],
        };
        let bytes = a.encode();
        assert_eq!(&bytes[..4], &[0, 1, 0, 0]);
        let back = DiagnosticArray::decode(&bytes).unwrap();
        assert_eq!(back.status, a.status);
        assert_eq!(
            (back.header.stamp.sec, back.header.stamp.nanosec),
            (-1, 999_999_999)
        );
        assert!(DiagnosticArray::decode(&bytes[..9]).is_err());
    }

    #[test]
    fn a_claimed_length_costs_no_more_than_the_bytes_there_are() {
        // "not " read as a string's length is 544 million: the cdr crate's own string reader
        // would allocate and zero it all before failing.
        let e = decode_odometry(b"\x00\x01\x00\x00not an odometry").unwrap_err();
        assert!(matches!(e, DecodeError::Cdr { .. }), "{e}");
        let mut names = vec![0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0];
        names.extend_from_slice(&u32::MAX.to_le_bytes());
        names.extend_from_slice(&u32::MAX.to_le_bytes());
        let joints = crate::wire::DEFAULT_JOINTS.map(String::from);
        assert!(decode_joint_state(&names, &joints).is_err());
        assert!(decode_joint_state(b"\xff\xff", &joints).is_err());
    }
}
