//! The low-rate acceptance matrix: 0.3 and 1 m/s × six trajectories × friction ±10 % × no
//! fault and a 0.25 N·m fault on each actuator at 30 s, streamed at a given rate from a
//! controller at about 100 Hz. The tests assert on it and the `rates` study tabulates it.

use crate::detector::{Detector, DetectorConfig, FrictionMode};
use crate::dynamics::{ActuatorFault, TorqueMeaning, VehicleParams};
use crate::sim::SimConfig;
use crate::sim::trajectory::{Heading, Path, Trajectory};

/// When each case's fault begins, s.
pub const FAULT_AT: f64 = 30.0;

/// One run of the matrix: the simulation, a detector for it, and the fault it carries.
#[derive(Debug)]
pub struct Case {
    /// Names the case in a failure message.
    pub label: String,
    /// The simulated vehicle.
    pub sim: SimConfig,
    /// The detector with the defaults, friction off by the case's mismatch.
    pub detector: Detector,
    /// The faulted actuator, if any (from [`FAULT_AT`]).
    pub fault: Option<u8>,
}

/// Circle, line and figure-eight, each with a fixed and an along-path heading.
pub fn trajectories(speed: f64) -> Vec<Trajectory> {
    let mut out = vec![];
    for p in [
        Path::Circle { radius: 2.0, speed },
        Path::Line {
            speed,
            direction: 0.5,
        },
        Path::FigureEight { size: 2.0, speed },
    ] {
        for h in [Heading::Fixed(0.3), Heading::AlongPath] {
            out.push(Trajectory::new(p, h));
        }
    }
    out
}

/// Every case at `rate` Hz with `torque` samples; `noisy_control` makes the controller react
/// to noisy sensors.
pub fn cases(rate: f64, torque: TorqueMeaning, noisy_control: bool) -> Vec<Case> {
    let mut out = vec![];
    for speed in [0.3, 1.0] {
        for (k, tr) in trajectories(speed).into_iter().enumerate() {
            for mismatch in [0.9, 1.1] {
                for fault in [None, Some(1u8), Some(2), Some(3), Some(4)] {
                    let mut sim = SimConfig::new(tr);
                    sim.stream_at(rate);
                    sim.torque = Some(torque);
                    if noisy_control {
                        sim.control_noise = [0.005, 0.005, 0.002, 0.02, 0.02, 0.01];
                    }
                    sim.duration = 36.0;
                    sim.seed = 1000 + k as u64 * 10 + u64::from(fault.unwrap_or(0));
                    if let Some(j) = fault {
                        sim.faults.push(ActuatorFault::bias(j, FAULT_AT, 0.25));
                    }
                    let config = DetectorConfig {
                        torque,
                        ..DetectorConfig::default()
                    };
                    let detector = Detector::with_friction(
                        VehicleParams::default(),
                        config,
                        FrictionMode::Fixed(1.2 * mismatch),
                    )
                    .expect("the defaults build a detector");
                    out.push(Case {
                        label: format!("{rate} Hz {torque:?} {tr:?} β̄/β={mismatch} {fault:?}"),
                        sim,
                        detector,
                        fault,
                    });
                }
            }
        }
    }
    out
}
