//! Detection-core behaviour on simulated runs: decoupling, Table 2, sampling, false alarms,
//! friction estimation, determinism, and the detection matrix of the defaults.

use ugv_fdi::alarm::AlarmKind;
use ugv_fdi::detector::{Detector, DetectorConfig, FrictionMode, Transition};
use ugv_fdi::dynamics::{ActuatorFault, NoiseModel, VehicleParams};
use ugv_fdi::sim::SimConfig;
use ugv_fdi::sim::evaluate::{self, Verdict};
use ugv_fdi::sim::trajectory::{Heading, Path, Trajectory};

fn trajectories(speed: f64) -> Vec<Trajectory> {
    let paths = [
        Path::Circle { radius: 2.0, speed },
        Path::Line {
            speed,
            direction: 0.5,
        },
        Path::FigureEight { size: 2.0, speed },
    ];
    let mut out = vec![];
    for p in paths {
        for h in [Heading::Fixed(0.3), Heading::AlongPath] {
            out.push(Trajectory::new(p, h));
        }
    }
    out
}

fn quiet() -> NoiseModel {
    NoiseModel {
        x: 0.0,
        y: 0.0,
        theta: 0.0,
        theta_dot: 0.0,
    }
}

fn detector(beta_bar: f64) -> Detector {
    let p = VehicleParams {
        friction: beta_bar,
        ..Default::default()
    };
    Detector::new(p, DetectorConfig::default()).unwrap()
}

/// With a fault on actuator j, observer j's estimation error goes to zero and the others' do
/// not (eq. 16: ė_j = N e_j + P_j B_j* w_j*).
#[test]
fn decoupling_for_every_actuator_on_three_trajectories() {
    for tr in [
        Trajectory::new(
            Path::Circle {
                radius: 2.0,
                speed: 1.0,
            },
            Heading::AlongPath,
        ),
        Trajectory::new(
            Path::Line {
                speed: 0.8,
                direction: -0.4,
            },
            Heading::Fixed(0.2),
        ),
        Trajectory::new(
            Path::FigureEight {
                size: 2.0,
                speed: 1.0,
            },
            Heading::AlongPath,
        ),
    ] {
        for j in 1..=4u8 {
            let mut cfg = SimConfig::new(tr);
            cfg.noise = quiet();
            cfg.duration = 25.0;
            cfg.faults.push(ActuatorFault::bias(j, 10.0, 0.3));
            let mut det = detector(1.2);
            let mut worst_own: f64 = 0.0;
            let mut least_other = f64::INFINITY;
            evaluate::run_with(cfg, &mut det, |rec, _, d| {
                if rec.sample.t < 15.0 {
                    return;
                }
                for k in 0..4 {
                    let x = d.estimate(k).unwrap();
                    let mut e = rec.truth - x;
                    e[2] = ugv_fdi::dynamics::unwrap_angle(rec.truth[2], x[2]) - x[2];
                    let n = e.norm();
                    if k + 1 == j as usize {
                        worst_own = worst_own.max(n);
                    } else {
                        least_other = least_other.min(n);
                    }
                }
            });
            assert!(
                worst_own < 2e-3,
                "{tr:?} fault {j}: own observer error {worst_own}"
            );
            assert!(
                least_other > 0.05,
                "{tr:?} fault {j}: other observer error {least_other}"
            );
        }
    }
}

/// Paper Table 2 from simulation: a fault on j leaves γ_j low and raises the other three.
#[test]
fn table_2_reproduced_for_every_actuator() {
    let tr = Trajectory::new(
        Path::Circle {
            radius: 2.0,
            speed: 1.0,
        },
        Heading::AlongPath,
    );
    for j in 1..=4u8 {
        let mut cfg = SimConfig::new(tr);
        cfg.duration = 40.0;
        cfg.seed = 40 + j as u64;
        cfg.faults.push(ActuatorFault::bias(j, 20.0, 0.5));
        let mut det = detector(1.2);
        let (mut total, mut matching) = (0, 0);
        evaluate::run_with(cfg, &mut det, |rec, step, _| {
            if let Some(s) = step
                && rec.sample.t > 23.0
            {
                total += 1;
                let want: [bool; 4] = std::array::from_fn(|k| k + 1 != j as usize);
                matching += usize::from(s.signature() == want);
            }
        });
        assert!(
            matching as f64 >= 0.999 * total as f64,
            "fault {j}: {matching}/{total}"
        );
    }
}

#[test]
fn discretisation_stable_at_half_a_second() {
    let tr = Trajectory::new(
        Path::Circle {
            radius: 3.0,
            speed: 0.5,
        },
        Heading::Fixed(0.0),
    );
    let mut cfg = SimConfig::new(tr);
    cfg.rate = 2.0;
    cfg.duration = 600.0;
    cfg.noise = quiet();
    // A 2 Hz tracking loop with the paper's gains is itself unstable; drive the vehicle with
    // the feed-forward torques alone, so that only the detector is under test.
    cfg.gains = ugv_fdi::sim::control::Gains {
        kp: [0.0; 3],
        ki: [0.0; 3],
        kd: [0.0; 3],
    };
    cfg.controller_friction = Some(0.0);
    let mut det = detector(1.2);
    let mut worst: f64 = 0.0;
    evaluate::run_with(cfg, &mut det, |rec, step, _| {
        if rec.sample.t > 60.0 {
            worst = worst.max(step.unwrap().residuals.iter().cloned().fold(0.0, f64::max));
        }
    });
    assert!(
        worst.is_finite() && worst < 0.05,
        "residual {worst} at Δt = 0.5 s"
    );
}

#[test]
fn irregular_sampling_jitter_and_drops() {
    for (k, tr) in trajectories(1.0).into_iter().enumerate() {
        for fault in [None, Some(2u8)] {
            let mut cfg = SimConfig::new(tr);
            cfg.jitter = 0.2;
            cfg.drop = 0.02;
            cfg.duration = 60.0;
            cfg.seed = 100 + k as u64;
            if let Some(j) = fault {
                cfg.faults.push(ActuatorFault::bias(j, 40.0, 0.25));
            }
            let out = evaluate::run(cfg, &mut detector(1.2));
            let v = out.verdict(fault.map(|j| (j, 40.0)), 2.0);
            match fault {
                None => assert_eq!(v, Verdict::Quiet, "{tr:?}"),
                Some(_) => assert!(matches!(v, Verdict::Isolated { .. }), "{tr:?}: {v:?}"),
            }
        }
    }
}

#[test]
fn ten_minutes_fault_free_with_noise_raise_nothing() {
    for (k, tr) in trajectories(1.0).into_iter().enumerate() {
        let mut cfg = SimConfig::new(tr);
        cfg.duration = 600.0;
        cfg.seed = 7 + k as u64;
        // Friction known within 10 %.
        let out = evaluate::run(cfg, &mut detector(1.2 * if k % 2 == 0 { 1.1 } else { 0.9 }));
        assert!(
            out.armed_at.is_some_and(|t| t < 10.0),
            "{tr:?}: armed {:?}",
            out.armed_at
        );
        assert_eq!(out.verdict(None, 0.0), Verdict::Quiet, "{tr:?}");
    }
}

#[test]
fn friction_estimates_within_five_percent_while_turning() {
    let tr = Trajectory::new(
        Path::Circle {
            radius: 2.0,
            speed: 1.0,
        },
        Heading::AlongPath,
    );
    for beta in [0.5, 1.0, 1.5] {
        let mut cfg = SimConfig::new(tr);
        cfg.plant.friction = beta;
        cfg.duration = 60.0;
        let mut det = detector(1.2);
        let out = evaluate::run(cfg, &mut det);
        let b = out.friction_estimate.unwrap();
        assert!((b - beta).abs() < 0.05 * beta, "β = {beta}: β̂ = {b}");
    }
}

#[test]
fn same_seed_same_result() {
    let run = |seed| {
        let mut cfg = SimConfig::new(trajectories(1.0)[3]);
        cfg.duration = 30.0;
        cfg.seed = seed;
        cfg.jitter = 0.1;
        cfg.faults.push(ActuatorFault::bias(3, 20.0, 0.25));
        let out = evaluate::run(cfg, &mut detector(1.1));
        out.events
            .iter()
            .map(|e| (e.t, e.kind, e.residuals))
            .collect::<Vec<_>>()
    };
    let a = run(5);
    assert!(!a.is_empty());
    assert_eq!(a, run(5));
    assert_ne!(a, run(6));
}

/// The acceptance matrix for the defaults: 100 Hz, σ = (5 mm, 5 mm, 2 mrad, 5 mrad/s),
/// friction known within ±10 %, circle, line and figure-eight with fixed or turning heading at
/// up to 1 m/s, a 0.25 N·m fault on any one actuator isolated within 2 s, fault-free quiet.
#[test]
fn defaults_isolate_a_quarter_newton_metre_within_two_seconds() {
    let mut worst: f64 = 0.0;
    for speed in [0.3, 1.0] {
        for (k, tr) in trajectories(speed).into_iter().enumerate() {
            for mismatch in [0.9, 1.1] {
                for fault in [None, Some(1u8), Some(2), Some(3), Some(4)] {
                    let mut cfg = SimConfig::new(tr);
                    cfg.duration = 36.0;
                    cfg.seed = 1000 + k as u64 * 10 + fault.unwrap_or(0) as u64;
                    if let Some(j) = fault {
                        cfg.faults.push(ActuatorFault::bias(j, 30.0, 0.25));
                    }
                    let out = evaluate::run(cfg, &mut detector(1.2 * mismatch));
                    match out.verdict(fault.map(|j| (j, 30.0)), 2.0) {
                        Verdict::Quiet => assert!(fault.is_none()),
                        Verdict::Isolated { delay } => worst = worst.max(delay),
                        v => panic!("{tr:?} β̄/β={mismatch} fault {fault:?}: {v:?}"),
                    }
                }
            }
        }
    }
    assert!(worst < 2.0);
}

/// `friction = auto` with the true friction anywhere in [0.5, 2.0].
#[test]
fn auto_friction_arms_and_isolates() {
    for (k, beta) in [0.5, 1.0, 2.0].into_iter().enumerate() {
        for tr in [
            trajectories(1.0)[0],
            trajectories(1.0)[3],
            trajectories(1.0)[5],
        ] {
            for fault in [None, Some(k as u8 + 1)] {
                let mut cfg = SimConfig::new(tr);
                cfg.plant.friction = beta;
                cfg.duration = 50.0;
                cfg.seed = 77 + k as u64;
                if let Some(j) = fault {
                    cfg.faults.push(ActuatorFault::bias(j, 40.0, 0.25));
                }
                let mut det = Detector::with_friction(
                    VehicleParams::default(),
                    DetectorConfig::default(),
                    FrictionMode::Auto,
                )
                .unwrap();
                let out = evaluate::run(cfg, &mut det);
                assert!(
                    out.armed_at.is_some_and(|t| t < 30.0),
                    "β={beta} {tr:?}: {:?}",
                    out.armed_at
                );
                assert!(
                    (out.friction_nominal - beta).abs() < 0.03 * beta,
                    "β={beta}: β̄={}",
                    out.friction_nominal
                );
                let v = out.verdict(fault.map(|j| (j, 40.0)), 2.0);
                assert!(
                    matches!(v, Verdict::Quiet | Verdict::Isolated { .. })
                        && (fault.is_some() == matches!(v, Verdict::Isolated { .. })),
                    "β={beta} {tr:?} {fault:?}: {v:?}"
                );
            }
        }
    }
}

/// A fault that goes away clears the alarm after the clear hold.
#[test]
fn intermittent_fault_raises_then_clears() {
    let tr = trajectories(1.0)[0];
    let mut cfg = SimConfig::new(tr);
    cfg.duration = 40.0;
    cfg.faults.push(ActuatorFault::bias(4, 15.0, 0.4));
    cfg.faults.push(ActuatorFault::bias(4, 25.0, -0.4));
    let out = evaluate::run(cfg, &mut detector(1.2));
    let ev: Vec<_> = out.events.iter().map(|e| (e.transition, e.kind)).collect();
    assert_eq!(
        ev,
        vec![
            (Transition::Raised, AlarmKind::Actuator(4)),
            (Transition::Cleared, AlarmKind::Actuator(4)),
        ]
    );
    let cleared = out.events[1].t;
    assert!(cleared > 25.0 && cleared < 30.0, "{cleared}");
}
