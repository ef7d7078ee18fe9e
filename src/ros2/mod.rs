//! ROS 2 without a ROS install: the messages ugv-fdi reads and writes ([`messages`], CDR),
//! Odometry and JointState paired into samples ([`pairing`]), bags in MCAP read as sample
//! logs ([`bag`]), and where rmw_zenoh and zenoh-bridge-ros2dds put a topic on Zenoh
//! ([`keys`]). The server's live subscriber and the tools share all four.

pub mod bag;
pub mod keys;
pub mod messages;
pub mod pairing;
