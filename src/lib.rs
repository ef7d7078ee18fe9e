//! ugv-fdi: actuator fault detection and isolation for four-mecanum-wheel UGVs, after
//! "Actuator Fault Detection for Unmanned Ground Vehicles Considering Friction Coefficients"
//! (Sensors 2021, 21(22), 7674), with the corrections of the method notes.
//!
//! The math ([`dynamics`], [`detector`], [`friction`], [`zoh`]) depends only on nalgebra and
//! serde: no async and no I/O, so it runs on a robot as well as in the server.

pub mod alarms;
pub mod api;
pub mod cli;
pub mod client;
pub mod clock;
pub mod control;
pub mod detector;
pub mod dynamics;
pub mod evaluate;
pub mod fleet;
pub mod friction;
pub mod load;
pub mod metrics;
pub mod plot;
pub mod samplelog;
pub mod scenario;
pub mod server;
pub mod sim;
pub mod simulate;
pub mod store;
pub mod swarm;
pub mod trajectory;
pub mod zoh;
