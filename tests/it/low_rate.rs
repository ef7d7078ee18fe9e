//! Detection at the rates fleets stream (issue: 10-50 Hz telemetry from robots that control
//! at 100 Hz). The acceptance matrix of the defaults, streamed at 10, 20 and 50 Hz from a
//! 100 Hz controller: every 0.25 N·m fault isolated within 2 s and every fault-free run quiet,
//! with interval-mean torques (also when the controller reacts to noisy sensors) and with
//! point torques.

use ugv_fdi::detector::{Detector, DetectorConfig, FrictionMode};
use ugv_fdi::dynamics::{ActuatorFault, TorqueMeaning, VehicleParams};
use ugv_fdi::sim::SimConfig;
use ugv_fdi::sim::evaluate::{self, Verdict};
use ugv_fdi::sim::trajectory::{Heading, Path, Trajectory};

fn trajectories(speed: f64) -> Vec<Trajectory> {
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

fn matrix(rate: f64, torque: TorqueMeaning, noisy_control: bool) {
    let mut worst: f64 = 0.0;
    for speed in [0.3, 1.0] {
        for (k, tr) in trajectories(speed).into_iter().enumerate() {
            for mismatch in [0.9, 1.1] {
                for fault in [None, Some(1u8), Some(2), Some(3), Some(4)] {
                    let mut cfg = SimConfig::new(tr);
                    cfg.stream_at(rate);
                    cfg.torque = Some(torque);
                    if noisy_control {
                        cfg.control_noise = [0.005, 0.005, 0.002, 0.02, 0.02, 0.01];
                    }
                    cfg.duration = 36.0;
                    cfg.seed = 1000 + k as u64 * 10 + fault.unwrap_or(0) as u64;
                    if let Some(j) = fault {
                        cfg.faults.push(ActuatorFault::bias(j, 30.0, 0.25));
                    }
                    let config = DetectorConfig {
                        torque,
                        ..DetectorConfig::default()
                    };
                    let mut det = Detector::with_friction(
                        VehicleParams::default(),
                        config,
                        FrictionMode::Fixed(1.2 * mismatch),
                    )
                    .unwrap();
                    let out = evaluate::run(cfg, &mut det);
                    let at = format!("{rate} Hz {torque:?} {tr:?} β̄/β={mismatch} {fault:?}");
                    match out.verdict(fault.map(|j| (j, 30.0)), 2.0) {
                        Verdict::Quiet => assert!(fault.is_none(), "{at}"),
                        Verdict::Isolated { delay } => worst = worst.max(delay),
                        v => panic!("{at}: {v:?}"),
                    }
                }
            }
        }
    }
    assert!(worst < 2.0);
}

#[test]
fn ten_hz_with_interval_means() {
    matrix(10.0, TorqueMeaning::IntervalMean, false);
    matrix(10.0, TorqueMeaning::IntervalMean, true);
}

#[test]
fn ten_hz_with_point_torques() {
    matrix(10.0, TorqueMeaning::Point, false);
    matrix(10.0, TorqueMeaning::Point, true);
}

#[test]
fn twenty_hz() {
    matrix(20.0, TorqueMeaning::IntervalMean, false);
    matrix(20.0, TorqueMeaning::Point, false);
}

#[test]
fn fifty_hz() {
    matrix(50.0, TorqueMeaning::IntervalMean, false);
    matrix(50.0, TorqueMeaning::Point, false);
}
