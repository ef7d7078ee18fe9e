//! ROS 2 bags in MCAP (rosbag2's default storage since Iron) as sample logs: the pose and yaw
//! rate from `nav_msgs/msg/Odometry`, the commanded wheel torques from the `effort` of
//! `sensor_msgs/msg/JointState`, mapped to actuators 1-4 by joint name (drivers publish the
//! joints in their own order). No ROS install: the `mcap` crate reads the container,
//! [`super::messages`] the messages.
//!
//! Each Odometry is paired as a live robot's are ([`super::pairing`]), with the window half
//! the bag's median interval between Odometry stamps. An Odometry without a JointState is left
//! out and counted ([`Bag::unpaired`]): a sample without its torques cannot be judged. Log
//! time is t = stamp − the first paired stamp.

use super::messages::{
    DecodeError, JOINT_STATE, ODOMETRY, Planar, Torques, decode_joint_state, decode_odometry,
    seconds,
};
use super::pairing::{Decided, Offered, Pairing, Window};
use crate::dynamics::Sample;
pub use crate::wire::DEFAULT_JOINTS;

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
    /// A message that does not decode as its type, or lacks a joint.
    #[error("message {index} on {topic:?}: {source}")]
    Message {
        /// The topic.
        topic: String,
        /// 0-based, among that topic's messages.
        index: usize,
        /// What is wrong with it.
        source: DecodeError,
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

/// What a message of the bag is to the detector.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// On the Odometry topic.
    Odometry,
    /// On the JointState topic.
    JointState,
}

/// A message of the two topics, as stored (CDR, with its encapsulation header).
#[derive(Debug, Clone)]
pub struct RawMessage {
    /// Its topic's role.
    pub role: Role,
    /// Its bytes.
    pub data: Vec<u8>,
}

/// The messages of the Odometry and JointState topics, in the file's order, their types
/// checked: what `read` decodes, and what `replay --zenoh` publishes as they are.
pub fn messages(bytes: &[u8], topics: &Topics) -> Result<Vec<RawMessage>, BagError> {
    let mut out = Vec::new();
    let mut seen: Vec<String> = Vec::new();
    let (mut odom_checked, mut joint_checked) = (false, false);
    for message in mcap::MessageStream::new(bytes)? {
        let message = message?;
        let channel = &message.channel;
        if !seen.contains(&channel.topic) {
            seen.push(channel.topic.clone());
        }
        let roles = [
            (
                Role::Odometry,
                &topics.odom,
                ODOMETRY.name,
                &mut odom_checked,
            ),
            (
                Role::JointState,
                &topics.joint,
                JOINT_STATE.name,
                &mut joint_checked,
            ),
        ];
        let mut role = None;
        for (r, topic, expected, checked) in roles {
            if channel.topic != *topic {
                continue;
            }
            role = Some(r);
            if *checked {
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
        let Some(role) = role else { continue };
        out.push(RawMessage {
            role,
            data: message.data.into_owned(),
        });
    }
    for (topic, what, found) in [
        (&topics.odom, ODOMETRY.name, odom_checked),
        (&topics.joint, JOINT_STATE.name, joint_checked),
    ] {
        if !found {
            return Err(BagError::MissingTopic {
                topic: topic.clone(),
                what,
                available: seen.join(", "),
            });
        }
    }
    Ok(out)
}

/// Reads a bag held in memory.
pub fn read(bytes: &[u8], topics: &Topics) -> Result<Bag, BagError> {
    let mut poses = Vec::new();
    let mut torques = Vec::new();
    for m in messages(bytes, topics)? {
        let (topic, index) = match m.role {
            Role::Odometry => (&topics.odom, poses.len()),
            Role::JointState => (&topics.joint, torques.len()),
        };
        let message_error = |source| BagError::Message {
            topic: topic.clone(),
            index,
            source,
        };
        match m.role {
            Role::Odometry => poses.push(decode_odometry(&m.data).map_err(message_error)?),
            Role::JointState => {
                torques.push(decode_joint_state(&m.data, &topics.joints).map_err(message_error)?)
            }
        }
    }
    pair(poses, torques).ok_or_else(|| BagError::NothingPaired {
        odom: topics.odom.clone(),
        joint: topics.joint.clone(),
    })
}

/// Each pose with the torques of its stamp, or the newest before it within half the median
/// interval (the live pairing's, fed in stamp order); `None` when no pose pairs.
fn pair(mut poses: Vec<Planar>, mut torques: Vec<Torques>) -> Option<Bag> {
    poses.sort_by_key(|p| p.stamp);
    torques.sort_by_key(|t| t.stamp);
    let mut intervals: Vec<i64> = poses
        .windows(2)
        .map(|w| w[1].stamp - w[0].stamp)
        .filter(|d| *d > 0)
        .collect();
    intervals.sort_unstable();
    let half_period = intervals.get(intervals.len() / 2).map_or(0, |d| d / 2);
    let mut pairing = Pairing::new(Window::Fixed(half_period));
    let mut decided = Vec::with_capacity(poses.len());
    let mut dropped = 0;
    let mut next = torques.into_iter().peekable();
    for p in poses {
        // Every JointState up to this stamp first, as a robot that publishes both at once.
        while let Some(t) = next.next_if(|t| t.stamp <= p.stamp) {
            pairing.offer_torques(t);
        }
        if pairing.offer_pose(p) != Offered::Held {
            dropped += 1;
        }
        if let Some(t) = next.next() {
            pairing.offer_torques(t);
        }
        pairing.decide(&mut decided);
    }
    pairing.flush(&mut decided);
    let mut samples = Vec::with_capacity(decided.len());
    let mut unpaired = dropped;
    let mut first_stamp = None;
    for d in decided {
        match d {
            Decided::Paired { stamp, y, tau } => {
                let t0 = *first_stamp.get_or_insert(stamp);
                samples.push(Sample {
                    t: seconds(stamp - t0),
                    y,
                    tau,
                });
            }
            Decided::Unpaired { .. } => unpaired += 1,
        }
    }
    Some(Bag {
        samples,
        unpaired,
        first_stamp: seconds(first_stamp?),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: i64 = 1_000_000;

    fn pose(ms: i64) -> Planar {
        Planar {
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
    fn nothing_pairs_when_the_torques_come_later() {
        let poses = vec![pose(1000), pose(1010)];
        assert!(pair(poses, vec![torques(2000, 0.0)]).is_none());
    }
}
