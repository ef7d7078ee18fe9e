//! Isolation rate and false alarms beyond the acceptance envelope: speeds up to 3 m/s, friction
//! in [0.3, 3.0], faults down to 0.1 N·m, with β̄ known within ±10 % and with `auto`.
//! After the table, the calibration of the alarms' confidence: every actuator alarm raised,
//! by its isolation margin, with the share that named the faulted wheel after its onset.
//! `cargo run --release --example study`

use ugv_fdi::alarm::AlarmKind;
use ugv_fdi::detector::decision::margin;
use ugv_fdi::detector::{Detector, DetectorConfig, FrictionMode};
use ugv_fdi::dynamics::{ActuatorFault, VehicleParams};
use ugv_fdi::sim::SimConfig;
use ugv_fdi::sim::evaluate::{self, Verdict};
use ugv_fdi::sim::trajectory::{Heading, Path, Trajectory};

fn main() {
    println!("| speed m/s | β | fault N·m | mode | isolated ≤ 2 s | false alarms | mean delay s |");
    println!("|---|---|---|---|---|---|---|");
    let mut seed = 0u64;
    // (margin, right, confidence) of every actuator alarm raised.
    let mut alarms: Vec<(f64, bool, f64)> = vec![];
    for speed in [1.0, 2.0, 3.0] {
        for beta in [0.3, 1.0, 3.0] {
            for magnitude in [0.1, 0.25] {
                for mode in ["±10%", "auto"] {
                    let (mut isolated, mut faulted, mut false_alarms, mut runs) = (0, 0, 0, 0);
                    let mut delay_sum = 0.0;
                    for path in [
                        Path::Circle { radius: 2.0, speed },
                        Path::Line {
                            speed,
                            direction: 0.5,
                        },
                        Path::FigureEight { size: 2.0, speed },
                    ] {
                        for heading in [Heading::Fixed(0.3), Heading::AlongPath] {
                            for fault in [None, Some(1u8), Some(2), Some(3), Some(4)] {
                                seed += 1;
                                let mut cfg = SimConfig::new(Trajectory::new(path, heading));
                                cfg.plant.friction = beta;
                                cfg.duration = 45.0;
                                cfg.seed = seed;
                                if let Some(j) = fault {
                                    cfg.faults.push(ActuatorFault::bias(j, 35.0, magnitude));
                                }
                                let mut config = DetectorConfig::default();
                                config.threshold_model.max_speed = speed;
                                config.threshold_model.max_yaw_rate = speed / 2.0;
                                let (params, friction) = if mode == "auto" {
                                    (VehicleParams::default(), FrictionMode::Auto)
                                } else {
                                    let off = if seed.is_multiple_of(2) { 1.1 } else { 0.9 };
                                    (VehicleParams::default(), FrictionMode::Told(beta * off))
                                };
                                let mut det =
                                    Detector::with_friction(params, config, friction).unwrap();
                                let out = evaluate::run(cfg, &mut det);
                                for e in out.raised() {
                                    if let (AlarmKind::Actuator(j), Some(m), Some(c)) = (
                                        e.kind,
                                        margin(e.kind, &e.residuals, &e.thresholds),
                                        e.confidence(),
                                    ) {
                                        alarms.push((m, fault == Some(j) && e.t >= 35.0, c));
                                    }
                                }
                                runs += 1;
                                faulted += usize::from(fault.is_some());
                                match out.verdict(fault.map(|j| (j, 35.0)), 2.0) {
                                    Verdict::Isolated { delay } => {
                                        isolated += 1;
                                        delay_sum += delay;
                                    }
                                    Verdict::FalseAlarm { kind, t } => {
                                        false_alarms += 1;
                                        eprintln!(
                                            "{speed} {beta} {magnitude} {mode} {seed}: false {kind:?} at {t:.1}, fault {fault:?}"
                                        );
                                    }
                                    Verdict::Quiet | Verdict::Missed => {}
                                }
                            }
                        }
                    }
                    let mean = if isolated > 0 {
                        delay_sum / isolated as f64
                    } else {
                        f64::NAN
                    };
                    println!(
                        "| {speed} | {beta} | {magnitude} | {mode} | {isolated}/{faulted} | {false_alarms}/{runs} | {mean:.2} |"
                    );
                }
            }
        }
    }
    calibration(&mut alarms);
}

/// The reliability table: alarms by margin decile (count, share right), the share right
/// among alarms of at least that margin, and by confidence decile (count, share right).
fn calibration(alarms: &mut [(f64, bool, f64)]) {
    println!("\n| margin ≥ | alarms | right | right at ≥ | confidence ≥ | alarms | right |");
    println!("|---|---|---|---|---|---|---|");
    let share =
        |v: &[&(f64, bool, f64)]| v.iter().filter(|a| a.1).count() as f64 / v.len().max(1) as f64;
    for d in 0..10 {
        let lo = d as f64 / 10.0;
        let hi = lo + 0.1 + if d == 9 { 1e-9 } else { 0.0 };
        let bin: Vec<_> = alarms.iter().filter(|a| a.0 >= lo && a.0 < hi).collect();
        let above: Vec<_> = alarms.iter().filter(|a| a.0 >= lo).collect();
        let cbin: Vec<_> = alarms.iter().filter(|a| a.2 >= lo && a.2 < hi).collect();
        println!(
            "| {lo:.1} | {} | {:.3} | {:.3} | {lo:.1} | {} | {:.3} |",
            bin.len(),
            share(&bin),
            share(&above),
            cbin.len(),
            share(&cbin)
        );
    }
    let wrong = alarms.iter().filter(|a| !a.1).count();
    println!("\n{} actuator alarms, {wrong} wrong", alarms.len());
}
