//! Detection at the rates fleets stream (10-50 Hz) from vehicles that control at 100 Hz: the
//! acceptance matrix (0.3 and 1 m/s × six trajectories × friction ±10 % × no fault and a
//! 0.25 N·m fault on each actuator), with interval-mean and with point torques.
//! `cargo run --release --example rates`

use ugv_fdi::dynamics::TorqueMeaning;
use ugv_fdi::sim::acceptance::{self, FAULT_AT};
use ugv_fdi::sim::evaluate::{self, Verdict};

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
            for mut case in acceptance::cases(rate, torque, noisy) {
                let fault = case.fault;
                let out = evaluate::run_with(case.sim, &mut case.detector, |_, step, d| {
                    if let Some(s) = step
                        && s.armed()
                        && fault.is_none()
                    {
                        for (r, t) in s.residuals.iter().zip(d.thresholds()) {
                            peak = peak.max(r / t);
                        }
                    }
                });
                runs += 1;
                faulted += usize::from(fault.is_some());
                match out.verdict(fault.map(|j| (j, FAULT_AT)), 2.0) {
                    Verdict::Isolated { delay } => {
                        isolated += 1;
                        delays.push(delay);
                    }
                    Verdict::FalseAlarm { .. } => false_alarms += 1,
                    Verdict::Quiet | Verdict::Missed => {}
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
