//! ugv-fdi: actuator fault detection and isolation for four-mecanum-wheel UGVs, after
//! "Actuator Fault Detection for Unmanned Ground Vehicles Considering Friction Coefficients"
//! (Sensors 2021, 21(22), 7674), with the corrections of the method notes.
//!
//! The layers, from the bottom:
//! - the math, with no I/O and no async, built with nalgebra and serde alone
//!   (`default-features = false`): [`dynamics`], [`detector`], [`sim`], [`samplelog`], [`trig`],
//!   [`exponential`], and the vocabulary the server and its clients share, [`alarm`] and [`wire`];
//! - `server` (feature `server`): the store, the alarm log, one actor per vehicle, and `api`,
//!   the HTTP and WebSocket interface;
//! - `ros2` (feature `ros2`): ROS 2 messages in CDR, their pairing into samples, bags in MCAP
//!   as sample logs, and their keys on Zenoh;
//! - `client` (feature `client`): the API from the outside, the fleet driver and the load
//!   generator;
//! - `scenario` and `cli` (feature `tools`): the paper's figures and the command line.

pub mod alarm;
pub mod detector;
pub mod dynamics;
pub mod exponential;
pub mod parameters;
pub mod samplelog;
pub mod sim;
pub mod trig;
pub mod wire;

#[cfg(feature = "server")]
pub mod api;
#[cfg(feature = "server")]
pub mod server;

#[cfg(feature = "ros2")]
pub mod ros2;

#[cfg(feature = "client")]
pub mod client;

#[cfg(feature = "tools")]
pub mod cli;
#[cfg(feature = "tools")]
pub mod scenario;
