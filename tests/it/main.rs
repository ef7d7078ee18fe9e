//! Every integration test in one binary: each separate test binary links the whole crate,
//! which is minutes of CI on two cores.

mod access;
mod actors;
mod cli;
mod cluster;
mod common;
mod dashboard;
mod dashboard_scale;
mod design_vectors;
mod detection;
mod docs;
mod fleet;
mod foxglove;
mod friction;
mod health;
mod hostile;
mod low_rate;
mod migrate;
mod notify;
mod recorder;
mod refusals;
mod restart;
mod ros2_live;
mod rosbag;
mod scenarios;
mod server;
mod swarm;
mod watching;
