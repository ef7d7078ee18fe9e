//! ROS 2 bags in MCAP (rosbag2's default storage since Iron) as sample logs: the pose and yaw
//! rate from `nav_msgs/msg/Odometry`, the commanded wheel torques from the `effort` of
//! `sensor_msgs/msg/JointState`, mapped to actuators 1-4 by joint name (drivers publish the
//! joints in their own order). No ROS install: the `mcap` crate reads the container, the `cdr`
//! crate the messages.
//!
//! CDR is positional: the structs below follow the message definitions field for field, and
//! their field names are for the reader only.
//!
//! Each Odometry is paired with the JointState of the same stamp, or else the newest one
//! before it within half a sample period (the median interval between Odometry stamps). An
//! Odometry without one is left out and counted ([`Bag::unpaired`]): a sample without its
//! torques cannot be judged. Log time is t = stamp − the first paired stamp.

use crate::dynamics::Sample;
use serde::Deserialize;
use serde::de::{Deserializer, SeqAccess, Visitor};
use std::fmt;

/// The topics and joints a bag is read with.
#[derive(Debug, Clone, PartialEq)]
pub struct Topics {
    /// The `nav_msgs/msg/Odometry` topic.
    pub odom: String,
    /// The `sensor_msgs/msg/JointState` topic.
    pub joint: String,
    /// The joint names of actuators 1-4, in the paper's numbering.
    pub joints: [String; 4],
}

/// The joints of actuators 1-4 when none are given: front left, front right, rear left, rear
/// right, as the paper numbers the wheels.
pub const DEFAULT_JOINTS: [&str; 4] = [
    "front_left_wheel_joint",
    "front_right_wheel_joint",
    "rear_left_wheel_joint",
    "rear_right_wheel_joint",
];

impl Default for Topics {
    fn default() -> Self {
        Self {
            odom: "/odom".into(),
            joint: "/joint_states".into(),
            joints: DEFAULT_JOINTS.map(String::from),
        }
    }
}

/// The samples of a bag.
#[derive(Debug, Clone, PartialEq)]
pub struct Bag {
    /// One per paired Odometry, in stamp order.
    pub samples: Vec<Sample>,
    /// Odometry messages left out: no JointState of the same stamp or within half a period
    /// before it.
    pub unpaired: usize,
    /// The stamp of t = 0, s since the robot's epoch.
    pub first_stamp: f64,
}

/// Why a bag cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum BagError {
    /// Not an MCAP file, or a damaged one.
    #[error("not a readable MCAP file: {0}")]
    Mcap(#[from] mcap::McapError),
    /// A topic the bag does not have.
    #[error("the bag has no topic {topic:?} ({what}); its topics: {available}")]
    MissingTopic {
        /// The topic asked for.
        topic: String,
        /// What it was to carry.
        what: &'static str,
        /// The bag's topics.
        available: String,
    },
    /// A topic of another message type or encoding.
    #[error("topic {topic:?} carries {found}; expected {expected} in CDR")]
    WrongType {
        /// The topic.
        topic: String,
        /// Its schema and message encoding.
        found: String,
        /// What it must be.
        expected: &'static str,
    },
    /// A message that does not decode as its type.
    #[error("message {index} on {topic:?} does not decode as {expected}: {reason}")]
    Decode {
        /// The topic.
        topic: String,
        /// 0-based, among that topic's messages.
        index: usize,
        /// Its type.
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
    /// No Odometry has a JointState to pair with.
    #[error(
        "no Odometry on {odom:?} has a JointState on {joint:?} of the same stamp or within half a sample period before it"
    )]
    NothingPaired {
        /// The Odometry topic.
        odom: String,
        /// The JointState topic.
        joint: String,
    },
}

const ODOMETRY: &str = "nav_msgs/msg/Odometry";
const JOINT_STATE: &str = "sensor_msgs/msg/JointState";

#[derive(Deserialize)]
struct Time {
    sec: i32,
    nanosec: u32,
}

impl Time {
    /// Nanoseconds since the robot's epoch: exact, where seconds in an f64 would keep only
    /// about 0.2 µs of a stamp near 1.7e9 s.
    fn nanos(&self) -> i64 {
        self.sec as i64 * 1_000_000_000 + self.nanosec as i64
    }
}

#[derive(Deserialize)]
struct Header {
    stamp: Time,
    _frame_id: String,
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
struct Quaternion {
    x: f64,
    y: f64,
    z: f64,
    w: f64,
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
    _child_frame_id: String,
    pose: PoseWithCovariance,
    twist: TwistWithCovariance,
}

/// `sensor_msgs/msg/JointState`, field for field.
#[derive(Deserialize)]
struct JointState {
    header: Header,
    name: Vec<String>,
    _position: Vec<f64>,
    _velocity: Vec<f64>,
    effort: Vec<f64>,
}

/// Yaw of a unit quaternion, in (−π, π].
fn yaw(q: &Quaternion) -> f64 {
    (2.0 * (q.w * q.z + q.x * q.y)).atan2(1.0 - 2.0 * (q.y * q.y + q.z * q.z))
}

/// One Odometry as `[x, y, θ, θ̇]` at its stamp (ns).
struct Pose2 {
    stamp: i64,
    y: [f64; 4],
}

/// One JointState's torques for actuators 1-4 at its stamp (ns).
#[derive(Debug)]
struct Torques {
    stamp: i64,
    tau: [f64; 4],
}

/// Reads a bag held in memory.
pub fn read(bytes: &[u8], topics: &Topics) -> Result<Bag, BagError> {
    let mut poses = Vec::new();
    let mut torques = Vec::new();
    let mut seen: Vec<String> = Vec::new();
    let (mut odom_checked, mut joint_checked) = (false, false);
    for message in mcap::MessageStream::new(bytes)? {
        let message = message?;
        let channel = &message.channel;
        if !seen.contains(&channel.topic) {
            seen.push(channel.topic.clone());
        }
        let (is_odom, is_joint) = (channel.topic == topics.odom, channel.topic == topics.joint);
        for (role, expected, checked) in [
            (is_odom, ODOMETRY, &mut odom_checked),
            (is_joint, JOINT_STATE, &mut joint_checked),
        ] {
            if !role || *checked {
                continue;
            }
            let schema = channel.schema.as_ref().map(|s| s.name.as_str());
            if schema != Some(expected) || channel.message_encoding != "cdr" {
                return Err(BagError::WrongType {
                    topic: channel.topic.clone(),
                    found: format!(
                        "{} in {}",
                        schema.unwrap_or("no schema"),
                        channel.message_encoding
                    ),
                    expected,
                });
            }
            *checked = true;
        }
        let decode_error = |index: usize, expected, e: cdr::Error| BagError::Decode {
            topic: channel.topic.clone(),
            index,
            expected,
            reason: e.to_string(),
        };
        if is_odom {
            let m: Odometry = cdr::deserialize(&message.data)
                .map_err(|e| decode_error(poses.len(), ODOMETRY, e))?;
            let p = &m.pose.pose;
            poses.push(Pose2 {
                stamp: m.header.stamp.nanos(),
                y: [
                    p.position.x,
                    p.position.y,
                    yaw(&p.orientation),
                    m.twist.twist.angular.z,
                ],
            });
        }
        if is_joint {
            let m: JointState = cdr::deserialize(&message.data)
                .map_err(|e| decode_error(torques.len(), JOINT_STATE, e))?;
            torques.push(by_name(&m, &topics.joints)?);
        }
    }
    for (topic, what, found) in [
        (&topics.odom, "nav_msgs/msg/Odometry", !poses.is_empty()),
        (
            &topics.joint,
            "sensor_msgs/msg/JointState",
            !torques.is_empty(),
        ),
    ] {
        if !found {
            return Err(BagError::MissingTopic {
                topic: topic.clone(),
                what,
                available: seen.join(", "),
            });
        }
    }
    pair(poses, torques).ok_or_else(|| BagError::NothingPaired {
        odom: topics.odom.clone(),
        joint: topics.joint.clone(),
    })
}

/// The efforts of actuators 1-4, by joint name.
fn by_name(m: &JointState, joints: &[String; 4]) -> Result<Torques, BagError> {
    let stamp = m.header.stamp.nanos();
    if m.effort.len() < m.name.len() {
        return Err(BagError::EffortLength {
            stamp: seconds(stamp),
            names: m.name.len(),
            efforts: m.effort.len(),
        });
    }
    let mut tau = [0.0; 4];
    for (k, joint) in joints.iter().enumerate() {
        let i = m
            .name
            .iter()
            .position(|n| n == joint)
            .ok_or_else(|| BagError::MissingJoint {
                joint: joint.clone(),
                actuator: k + 1,
                stamp: seconds(stamp),
                available: m.name.join(", "),
            })?;
        tau[k] = m.effort[i];
    }
    Ok(Torques { stamp, tau })
}

/// Each pose with the torques of its stamp, or the newest before it within half the median
/// interval; `None` when no pose pairs.
fn pair(mut poses: Vec<Pose2>, mut torques: Vec<Torques>) -> Option<Bag> {
    poses.sort_by_key(|p| p.stamp);
    torques.sort_by_key(|t| t.stamp);
    let mut intervals: Vec<i64> = poses
        .windows(2)
        .map(|w| w[1].stamp - w[0].stamp)
        .filter(|d| *d > 0)
        .collect();
    intervals.sort_unstable();
    let half_period = intervals.get(intervals.len() / 2).map_or(0, |d| d / 2);
    let mut samples = Vec::with_capacity(poses.len());
    let mut unpaired = 0;
    let mut first_stamp = None;
    for p in &poses {
        // The newest torques at or before this stamp.
        let newest = torques.partition_point(|t| t.stamp <= p.stamp);
        match newest.checked_sub(1).map(|i| &torques[i]) {
            Some(t) if p.stamp - t.stamp <= half_period => {
                let t0 = *first_stamp.get_or_insert(p.stamp);
                samples.push(Sample {
                    t: seconds(p.stamp - t0),
                    y: p.y,
                    tau: t.tau,
                });
            }
            _ => unpaired += 1,
        }
    }
    Some(Bag {
        samples,
        unpaired,
        first_stamp: seconds(first_stamp?),
    })
}

fn seconds(nanos: i64) -> f64 {
    // Division, not a product with 1e-9: exactly the nearest double to the decimal stamp.
    nanos as f64 / 1e9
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

    const MS: i64 = 1_000_000;

    fn pose(ms: i64) -> Pose2 {
        Pose2 {
            stamp: ms * MS,
            y: [ms as f64, 0.0, 0.0, 0.0],
        }
    }

    fn torques(ms: i64, v: f64) -> Torques {
        Torques {
            stamp: ms * MS,
            tau: [v; 4],
        }
    }

    #[test]
    fn poses_pair_with_the_same_stamp_or_the_newest_before_within_half_a_period() {
        // A 10 ms period from a stamp of 1765000000 s.
        let base = 1_765_000_000_000;
        let poses = (0..5).map(|k| pose(base + k * 10)).collect();
        let ts = vec![
            torques(base, 1.0),
            // 4 ms before the pose at +10 ms: within half a period.
            torques(base + 6, 2.0),
            // The pose at +20 ms has none within 5 ms (the newest is 14 ms old).
            torques(base + 30, 3.0),
            torques(base + 40, 4.0),
        ];
        let bag = pair(poses, ts).unwrap();
        let got: Vec<(f64, f64)> = bag.samples.iter().map(|s| (s.t, s.tau[0])).collect();
        let want = [(0.0, 1.0), (0.01, 2.0), (0.03, 3.0), (0.04, 4.0)];
        assert_eq!(got.len(), want.len(), "{got:?}");
        // Exact to the nanosecond, although the stamps are near 1.7e9 s.
        assert_eq!(got, want);
        assert_eq!(bag.unpaired, 1);
        assert_eq!(bag.first_stamp, 1_765_000_000.0);
    }

    #[test]
    fn efforts_are_taken_by_joint_name_in_any_order() {
        let m = JointState {
            header: Header {
                stamp: Time {
                    sec: 1_765_000_000,
                    nanosec: 10_000_000,
                },
                _frame_id: String::new(),
            },
            // A driver's order: rear_right, front_left, rear_left, front_right.
            name: [3, 0, 2, 1].map(|k| DEFAULT_JOINTS[k].to_string()).to_vec(),
            _position: vec![],
            _velocity: vec![],
            effort: vec![4.0, 1.0, 3.0, 2.0],
        };
        let t = by_name(&m, &Topics::default().joints).unwrap();
        assert_eq!(t.tau, [1.0, 2.0, 3.0, 4.0]);
        assert_eq!(t.stamp, 1_765_000_000_010_000_000);
        let mut joints = Topics::default().joints;
        joints[2] = "rear_middle".into();
        let e = by_name(&m, &joints).unwrap_err().to_string();
        assert!(e.contains("\"rear_middle\" (actuator 3)"), "{e}");
    }

    #[test]
    fn nothing_pairs_when_the_torques_come_later() {
        let poses = vec![pose(1000), pose(1010)];
        assert!(pair(poses, vec![torques(2000, 0.0)]).is_none());
    }
}
