//! A detector that always watches (issue: auto mode that arms without excitation, thresholds
//! that follow the motion, recovery from poisoned input).

use ugv_fdi::alarm::AlarmKind;
use ugv_fdi::detector::{
    AlarmEvent, Detector, DetectorConfig, FrictionMode, FrictionSource, Restart, SampleError,
};
use ugv_fdi::dynamics::{ActuatorFault, Sample, VehicleParams};
use ugv_fdi::sim::evaluate::{self, Verdict};
use ugv_fdi::sim::trajectory::{Heading, Path, Trajectory};
use ugv_fdi::sim::{SimConfig, Simulator};

fn auto() -> Detector {
    Detector::with_friction(
        VehicleParams::default(),
        DetectorConfig::default(),
        FrictionMode::Auto,
    )
    .unwrap()
}

fn creeping(speed: f64, beta: f64, duration: f64, seed: u64) -> SimConfig {
    let mut cfg = SimConfig::new(Trajectory::new(
        Path::Line {
            speed,
            direction: 0.5,
        },
        Heading::Fixed(0.3),
    ));
    cfg.plant.friction = beta;
    cfg.duration = duration;
    cfg.seed = seed;
    cfg
}

/// A warehouse robot creeping along an aisle: straight, fixed heading, 0.05-0.15 m/s. `auto`
/// cannot estimate friction from that; it arms on its prior by `max_warmup` (30 s), isolates
/// a 0.3 N·m fault on any wheel within 2 s, and raises nothing in ten fault-free minutes.
#[test]
fn auto_watches_slow_straight_motion_on_its_prior() {
    let mut seed = 0;
    for speed in [0.05, 0.1, 0.15] {
        for beta in [0.5, 1.0, 2.0] {
            for j in 1..=4u8 {
                seed += 1;
                let mut cfg = creeping(speed, beta, 36.0, seed);
                cfg.faults.push(ActuatorFault::bias(j, 33.0, 0.3));
                let mut det = auto();
                let out = evaluate::run(cfg, &mut det);
                let at = format!("{speed} m/s, β = {beta}, actuator {j}");
                assert!(
                    out.armed_at.is_some_and(|t| t <= 30.0 + 1e-9),
                    "{at}: armed {:?}",
                    out.armed_at
                );
                let v = out.verdict(Some((j, 33.0)), 2.0);
                assert!(matches!(v, Verdict::Isolated { .. }), "{at}: {v:?}");
            }
            seed += 1;
            let mut det = auto();
            let out = evaluate::run(creeping(speed, beta, 600.0, seed), &mut det);
            let status = det.friction_status();
            assert_eq!(
                out.verdict(None, 0.0),
                Verdict::Quiet,
                "{speed} m/s, β = {beta}: {status:?}"
            );
            // It says which friction it watches with, and a negative or unsupported estimate
            // is never used.
            assert!(
                matches!(
                    status.source,
                    FrictionSource::Prior | FrictionSource::Estimated
                ),
                "{status:?}"
            );
            if status.source == FrictionSource::Prior {
                assert_eq!(status.nominal, VehicleParams::default().friction);
                assert_eq!(status.uncertainty, 0.5);
            }
            assert!(status.estimate.is_none_or(|b| b >= 0.0), "{status:?}");
        }
    }
}

/// `auto` moves from its prior to its estimate once it converges, without a restart or an
/// alarm: creeping at a fixed heading for 40 s, then turning as it creeps.
#[test]
fn auto_moves_from_the_prior_to_the_estimate_without_an_event() {
    let mut through_prior = 0;
    for beta in [0.5, 0.7, 2.0] {
        let mut cfg = SimConfig::new(Trajectory::new(
            Path::Line {
                speed: 0.1,
                direction: 0.5,
            },
            Heading::SpinUp {
                from: 0.3,
                start: 40.0,
                ramp: 3.0,
                rate: 0.6,
            },
        ));
        cfg.plant.friction = beta;
        cfg.duration = 100.0;
        cfg.seed = 9;
        let mut det = auto();
        let mut sources = vec![];
        let mut armed_on_prior = false;
        for rec in Simulator::new(cfg) {
            let step = det.push(&rec.sample).unwrap();
            armed_on_prior |= step.armed() && det.friction_status().source == Prior;
            assert!(!step.has_events(), "β = {beta}: {step:?}");
            assert!(
                rec.sample.t == 0.0 || step.restart().is_none(),
                "{:?}",
                step.restart()
            );
            let s = det.friction_status().source;
            if sources.last() != Some(&s) {
                sources.push(s);
            }
        }
        use FrictionSource::*;
        // A high friction can show even in creeping motion: then the estimate comes first.
        assert!(sources == [Prior, Estimated], "β = {beta}: {sources:?}");
        through_prior += usize::from(armed_on_prior);
        let s = det.friction_status();
        assert!((s.nominal - beta).abs() < 0.05 * beta, "β = {beta}: {s:?}");
    }
    assert!(
        through_prior >= 2,
        "{through_prior} runs went through the prior"
    );
}

/// From rest to 3 m/s, friction known within ±10 %: the threshold rises with the motion and
/// stays above every residual, so nothing is raised; at rest it is the noise term alone.
#[test]
fn accelerating_from_rest_to_3_m_s_raises_nothing() {
    for (k, accel) in [0.5, 1.5, 3.0].into_iter().enumerate() {
        for off in [0.9, 1.1] {
            let mut cfg = SimConfig::new(Trajectory::new(
                Path::Accelerate {
                    start: 8.0,
                    accel,
                    top_speed: 3.0,
                    direction: 0.4,
                },
                Heading::Fixed(0.2),
            ));
            cfg.plant.friction = 1.0;
            cfg.duration = 40.0;
            cfg.seed = 50 + k as u64;
            let mut config = DetectorConfig::default();
            config.threshold_model.max_speed = 3.0;
            config.threshold_model.max_yaw_rate = 1.5;
            let mut det =
                Detector::with_friction(VehicleParams::default(), config, FrictionMode::Fixed(off))
                    .unwrap();
            let (mut at_rest, mut at_speed, mut closest) = (0.0, 0.0, 0.0f64);
            let out = evaluate::run_with(cfg, &mut det, |rec, step, d| {
                let Some(step) = step else { return };
                let t = rec.sample.t;
                if step.armed() {
                    let worst = step.residuals.iter().cloned().fold(0.0, f64::max);
                    closest = closest.max(worst / d.thresholds()[0]);
                }
                if (7.0..7.01).contains(&t) {
                    at_rest = d.thresholds()[0];
                }
                if t > 39.9 {
                    at_speed = d.thresholds()[0];
                }
            });
            let at = format!("{accel} m/s², β̄ = {off}");
            assert!(
                out.armed_at.is_some_and(|t| t < 8.0),
                "{at}: armed {:?}",
                out.armed_at
            );
            assert_eq!(out.verdict(None, 0.0), Verdict::Quiet, "{at}");
            assert!(closest < 1.0, "{at}: a residual reached {closest} of δ");
            assert!(
                at_speed > 2.0 * at_rest,
                "{at}: δ {at_rest} at rest, {at_speed} at 3 m/s"
            );
        }
    }
}

/// Runs a fault on actuator 2 at 35 s of a turning circle through a detector, with `edit`
/// applied to the samples first; returns the alarms and how many samples were refused.
fn faulted_run_through(
    det: &mut Detector,
    edit: impl Fn(usize, Sample) -> Sample,
) -> (Vec<AlarmEvent>, Vec<SampleError>) {
    let mut cfg = SimConfig::new(Trajectory::turning_circle(2.0, 1.0));
    cfg.duration = 40.0;
    cfg.seed = 4;
    cfg.faults.push(ActuatorFault::bias(2, 35.0, 0.3));
    let (mut events, mut refused) = (vec![], vec![]);
    for (i, rec) in Simulator::new(cfg).enumerate() {
        let sample = edit(i, rec.sample);
        match det.push(&sample) {
            Ok(step) => events.extend(step.events(sample.t).iter()),
            Err(e) => refused.push(e),
        }
    }
    (events, refused)
}

fn isolated(events: &[AlarmEvent], onset: f64) -> bool {
    let raised: Vec<(AlarmKind, f64)> = events.iter().map(|e| (e.kind, e.t)).collect();
    matches!(
        Verdict::judge(&raised, Some((2, onset)), 2.0),
        Verdict::Isolated { .. }
    )
}

fn fixed() -> Detector {
    Detector::new(VehicleParams::default(), DetectorConfig::default()).unwrap()
}

/// One sample with x = 1e200 at 5 s is refused with its reason and touches nothing; the
/// fault at 35 s is isolated as if it had never come. So with x between 1e50 and 1e155.
#[test]
fn one_glitched_sample_does_not_blind_the_detector() {
    for x in [1e200, 1e155, 1e50] {
        let mut det = fixed();
        let (events, refused) = faulted_run_through(&mut det, |i, mut s| {
            if i == 500 {
                s.y[0] = x;
            }
            s
        });
        assert_eq!(refused.len(), 1, "{x}");
        assert!(
            matches!(refused[0], SampleError::Implausible(_)),
            "{:?}",
            refused[0]
        );
        assert!(isolated(&events, 35.0), "x = {x}: {events:?}");
    }
}

/// A sample stamped t = 1e308 is a clock reset: the next real sample is one too, and the
/// detector is watching again within seconds.
#[test]
fn a_sample_from_the_far_future_is_a_clock_reset() {
    let mut det = fixed();
    let (events, refused) = faulted_run_through(&mut det, |i, mut s| {
        if i == 500 {
            s.t = 1e308;
        }
        s
    });
    assert!(refused.is_empty(), "{refused:?}");
    assert!(isolated(&events, 35.0), "{events:?}");
}

/// The glitch, and a robot whose clock restarts from zero at 20 s: the bank restarts, re-arms
/// and isolates the fault at 35 s (15 s on the new clock).
#[test]
fn a_glitch_and_a_clock_reset_in_the_middle() {
    let mut det = fixed();
    let mut restarts = vec![];
    let mut cfg = SimConfig::new(Trajectory::turning_circle(2.0, 1.0));
    cfg.duration = 40.0;
    cfg.seed = 5;
    cfg.faults.push(ActuatorFault::bias(2, 35.0, 0.3));
    let mut events = vec![];
    for (i, rec) in Simulator::new(cfg).enumerate() {
        let mut s = rec.sample;
        if i == 500 {
            s.y[0] = 1e200;
        }
        if s.t >= 20.0 {
            s.t -= 20.0;
        }
        if let Ok(step) = det.push(&s) {
            events.extend(step.events(s.t).iter());
            restarts.extend(step.restart().map(|r| (s.t, r)));
        }
    }
    assert_eq!(
        restarts,
        [(0.0, Restart::Start), (0.0, Restart::ClockReset)],
        "{restarts:?}"
    );
    assert!(isolated(&events, 15.0), "{events:?}");
}
