//! Detection at the rates fleets stream (issue: 10-50 Hz telemetry from robots that control
//! at 100 Hz). The acceptance matrix of the defaults, streamed at 10, 20 and 50 Hz from a
//! 100 Hz controller: every 0.25 N·m fault isolated within 2 s and every fault-free run quiet,
//! with interval-mean torques (also when the controller reacts to noisy sensors) and with
//! point torques.

use ugv_fdi::dynamics::TorqueMeaning;
use ugv_fdi::sim::acceptance::{self, FAULT_AT};
use ugv_fdi::sim::evaluate::{self, Verdict};

fn matrix(rate: f64, torque: TorqueMeaning, noisy_control: bool) {
    let mut worst: f64 = 0.0;
    for mut case in acceptance::cases(rate, torque, noisy_control) {
        let out = evaluate::run(case.sim, &mut case.detector);
        let at = &case.label;
        match out.verdict(case.fault.map(|j| (j, FAULT_AT)), 2.0) {
            Verdict::Quiet => assert!(case.fault.is_none(), "{at}"),
            Verdict::Isolated { delay } => worst = worst.max(delay),
            v => panic!("{at}: {v:?}"),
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
