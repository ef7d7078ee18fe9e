//! Detection at the rates fleets stream (10-50 Hz) from vehicles that control at 100 Hz: the
//! acceptance matrix (0.3 and 1 m/s × six trajectories × friction ±10 % × no fault and a
//! 0.25 N·m fault on each actuator), with interval-mean and with point torques.
//! `cargo run --release --example rates`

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

fn main() {
    println!(
        "| rate Hz | torque | isolated ≤ 2 s | false alarms | mean delay s | max delay s | fault-free peak r/δ |"
    );
    println!("|---|---|---|---|---|---|---|");
    for rate in [10.0, 20.0, 50.0, 100.0] {
        for (torque, noisy) in [
            (TorqueMeaning::IntervalMean, false),
            (TorqueMeaning::Point, false),
            (TorqueMeaning::IntervalMean, true),
            (TorqueMeaning::Point, true),
        ] {
            let (mut isolated, mut faulted, mut false_alarms, mut runs) = (0, 0, 0, 0);
            let mut delays = vec![];
            let mut peak: f64 = 0.0;
            for speed in [0.3, 1.0] {
                for (k, tr) in trajectories(speed).into_iter().enumerate() {
                    for mismatch in [0.9, 1.1] {
                        for fault in [None, Some(1u8), Some(2), Some(3), Some(4)] {
                            let mut cfg = SimConfig::new(tr);
                            cfg.rate = rate;
                            cfg.control_rate = Some(100.0);
                            cfg.torque = Some(torque);
                            if noisy {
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
                            let out = evaluate::run_with(cfg, &mut det, |_, step, d| {
                                if let Some(s) = step
                                    && s.armed
                                    && fault.is_none()
                                {
                                    for (r, t) in s.residuals.iter().zip(d.thresholds()) {
                                        peak = peak.max(r / t);
                                    }
                                }
                            });
                            runs += 1;
                            faulted += usize::from(fault.is_some());
                            match out.verdict(fault.map(|j| (j, 30.0)), 2.0) {
                                Verdict::Isolated { delay } => {
                                    isolated += 1;
                                    delays.push(delay);
                                }
                                Verdict::FalseAlarm { .. } => false_alarms += 1,
                                Verdict::Quiet | Verdict::Missed => {}
                            }
                        }
                    }
                }
            }
            let mean = delays.iter().sum::<f64>() / delays.len().max(1) as f64;
            let max = delays.iter().cloned().fold(f64::NAN, f64::max);
            let name = match (torque, noisy) {
                (TorqueMeaning::IntervalMean, false) => "interval mean",
                (TorqueMeaning::Point, false) => "point",
                (TorqueMeaning::IntervalMean, true) => "interval mean, noisy control",
                (TorqueMeaning::Point, true) => "point, noisy control",
            };
            println!(
                "| {rate} | {name} | {isolated}/{faulted} | {false_alarms}/{runs} | {mean:.2} | {max:.2} | {peak:.2} |"
            );
        }
    }
}
