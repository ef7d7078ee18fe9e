//! The cases a fleet meets that the envelope study does not: a wheel already faulted when the
//! watch begins, slow straight lines faulted anywhere, and a second fault while the first is
//! active; each with friction told within ±10 % and with `auto`.
//! `cargo run --release --example onset [start|slow|second|all|magnitude|confidence]`

use ugv_fdi::alarm::AlarmKind;
use ugv_fdi::detector::{AlarmEvent, Detector, DetectorConfig, FrictionMode, Transition};
use ugv_fdi::dynamics::{ActuatorFault, VehicleParams};
use ugv_fdi::sim::evaluate::{self, Verdict};
use ugv_fdi::sim::trajectory::{Heading, Path, Trajectory};
use ugv_fdi::sim::{Rng, SimConfig};

/// One simulated run: the plant, its faults, and how friction is told.
struct Case {
    sim: SimConfig,
    /// (actuator, onset, magnitude)
    faults: Vec<(u8, f64, f64)>,
    speed: f64,
}

fn path(kind: u64, speed: f64, rng: &mut Rng) -> Path {
    match kind % 3 {
        0 => Path::Line {
            speed,
            direction: rng.uniform() * std::f64::consts::TAU,
        },
        1 => Path::Circle {
            radius: 1.5 + rng.uniform(),
            speed,
        },
        _ => Path::FigureEight {
            size: 2.0 + rng.uniform(),
            speed,
        },
    }
}

fn case(
    rng: &mut Rng,
    p: Path,
    speed: f64,
    beta: f64,
    duration: f64,
    faults: &[(u8, f64, f64)],
) -> Case {
    let heading = if rng.next_u64().is_multiple_of(2) {
        Heading::AlongPath
    } else {
        Heading::Fixed(rng.uniform() - 0.5)
    };
    let mut sim = SimConfig::new(Trajectory::new(p, heading));
    sim.plant.friction = beta;
    sim.duration = duration;
    sim.seed = rng.next_u64();
    for &(j, onset, m) in faults {
        sim.faults.push(ActuatorFault::bias(j, onset, m));
    }
    Case {
        sim,
        faults: faults.to_vec(),
        speed,
    }
}

fn sign(rng: &mut Rng) -> f64 {
    if rng.next_u64().is_multiple_of(2) {
        1.0
    } else {
        -1.0
    }
}

/// A bias of 0.25-0.6 N·m, either sign, on a wheel drawn at random, from the onset `onset`
/// draws (after the wheel, before the size).
fn bias(rng: &mut Rng, onset: impl FnOnce(&mut Rng) -> f64) -> Vec<(u8, f64, f64)> {
    let j = 1 + (rng.next_u64() % 4) as u8;
    let t = onset(rng);
    vec![(j, t, sign(rng) * (0.25 + 0.35 * rng.uniform()))]
}

/// A fault of 0.25-0.6 N·m present from 0.5 s, on lines, circles and figure-eights, β 0.6-1.9,
/// and fault-free runs beside them.
fn start_suite() -> Vec<Case> {
    let mut rng = Rng::new(45);
    (0..24)
        .map(|k| {
            let speed = 0.3 + 1.2 * rng.uniform();
            let beta = 0.6 + 1.3 * rng.uniform();
            let p = path(k, speed, &mut rng);
            let faults = if k % 4 == 3 {
                vec![]
            } else {
                bias(&mut rng, |_| 0.5)
            };
            case(&mut rng, p, speed, beta, 20.0, &faults)
        })
        .collect()
}

/// Slow straight lines (0.2-0.5 m/s), faulted anywhere from 5 to 28 s.
fn slow_suite() -> Vec<Case> {
    let mut rng = Rng::new(46);
    (0..20)
        .map(|k| {
            let speed = 0.2 + 0.3 * rng.uniform();
            let beta = 0.5 + 1.5 * rng.uniform();
            let p = Path::Line {
                speed,
                direction: rng.uniform() * std::f64::consts::TAU,
            };
            let faults = if k % 5 == 4 {
                vec![]
            } else {
                bias(&mut rng, |r| 5.0 + 23.0 * r.uniform())
            };
            case(&mut rng, p, speed, beta, 40.0, &faults)
        })
        .collect()
}

/// A fault at 8-12 s, and a second on another wheel 10-15 s later, both to the end.
fn second_suite() -> Vec<Case> {
    let mut rng = Rng::new(47);
    (0..12)
        .map(|k| {
            let speed = 0.5 + rng.uniform();
            let beta = 0.6 + 1.3 * rng.uniform();
            let p = path(k, speed, &mut rng);
            let first = 1 + (rng.next_u64() % 4) as u8;
            let second = 1 + ((first as u64 + rng.next_u64() % 3) % 4) as u8;
            let t1 = 8.0 + 4.0 * rng.uniform();
            let t2 = t1 + 10.0 + 5.0 * rng.uniform();
            let faults = [
                (first, t1, sign(&mut rng) * (0.3 + 0.3 * rng.uniform())),
                (second, t2, sign(&mut rng) * (0.3 + 0.3 * rng.uniform())),
            ];
            case(&mut rng, p, speed, beta, t2 + 12.0, &faults)
        })
        .collect()
}

fn detector(c: &Case, mode: &str, k: usize) -> Detector {
    let mut config = DetectorConfig::default();
    config.threshold_model.max_speed = c.speed.max(1.0);
    config.threshold_model.max_yaw_rate = c.speed.max(1.0) / 2.0;
    let beta = c.sim.plant.friction;
    let friction = if mode == "auto" {
        FrictionMode::Auto
    } else {
        FrictionMode::Told(beta * if k.is_multiple_of(2) { 1.1 } else { 0.9 })
    };
    Detector::with_friction(VehicleParams::default(), config, friction).unwrap()
}

/// The p-th percentile of `v` (sorted in place).
fn percentile(v: &mut [f64], p: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p).round() as usize]
}

fn single(name: &str, cases: &[Case], within: f64) {
    for mode in ["±10%", "auto"] {
        let (mut isolated, mut faulted, mut false_alarms) = (0, 0, 0);
        let mut delays = vec![];
        let mut misses = vec![];
        for (k, c) in cases.iter().enumerate() {
            let mut det = detector(c, mode, k);
            let out = evaluate::run(c.sim.clone(), &mut det);
            let fault = c.faults.first().map(|f| (f.0, f.1));
            faulted += usize::from(fault.is_some());
            match out.verdict(fault, within) {
                Verdict::Isolated { delay } => {
                    isolated += 1;
                    delays.push(delay);
                }
                Verdict::FalseAlarm { kind, t } => {
                    false_alarms += 1;
                    misses.push(format!("#{k} false {kind:?} at {t:.1}"));
                }
                Verdict::Missed => misses.push(format!(
                    "#{k} missed {:?} (first raise {:?})",
                    c.faults[0],
                    out.raised()
                        .next()
                        .map(|e| (e.kind, (e.t * 10.0).round() / 10.0))
                )),
                Verdict::Quiet => {}
            }
        }
        let p95 = percentile(&mut delays, 0.95);
        println!(
            "| {name} | {mode} | {isolated}/{faulted} | {false_alarms}/{} | {p95:.2} |",
            cases.len()
        );
        for m in misses {
            eprintln!("  {name} {mode}: {m}");
        }
    }
}

/// Whether the first alarm stays active to the end and the second actuator is raised within
/// 2 s of its onset.
fn second(cases: &[Case]) {
    for mode in ["±10%", "auto"] {
        let (mut kept, mut named) = (0, 0);
        let mut delays = vec![];
        for (k, c) in cases.iter().enumerate() {
            let mut det = detector(c, mode, k);
            let out = evaluate::run(c.sim.clone(), &mut det);
            let (a, t1, _) = c.faults[0];
            let (b, t2, _) = c.faults[1];
            let ev: &[AlarmEvent] = &out.events;
            let raised_a = ev.iter().find(|e| {
                e.transition == Transition::Raised && e.kind == AlarmKind::Actuator(a) && e.t >= t1
            });
            let cleared_a = ev
                .iter()
                .any(|e| e.transition == Transition::Cleared && e.kind == AlarmKind::Actuator(a));
            if raised_a.is_some_and(|e| e.t - t1 <= 2.0) && !cleared_a {
                kept += 1;
            }
            if let Some(e) = ev.iter().find(|e| {
                e.transition == Transition::Raised && e.kind == AlarmKind::Actuator(b) && e.t >= t2
            }) && e.t - t2 <= 2.0
            {
                named += 1;
                delays.push(e.t - t2);
            }
            let story: Vec<String> = ev
                .iter()
                .map(|e| format!("{:?} {:?} {:.1}", e.transition, e.kind, e.t))
                .collect();
            eprintln!(
                "  second {mode} #{k} {a}@{t1:.1} {b}@{t2:.1}: {}",
                story.join(", ")
            );
        }
        let p95 = percentile(&mut delays, 0.95);
        println!(
            "| second | {mode} | first kept {kept}/{n} | second isolated {named}/{n} | {p95:.2} |",
            n = cases.len()
        );
    }
}

/// The fault's size 10 s after its onset against the torque injected, at 100 and 20 Hz, with
/// friction told within ±10 %: a row a run, then the share within max(20 %, 0.05 N·m).
fn magnitude() {
    let mut rng = Rng::new(48);
    println!(
        "| rate Hz | path | β | actuator | truth N·m | estimate N·m | std N·m | error | error/std |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for rate in [100.0, 20.0] {
        let (mut within, mut runs) = (0, 0);
        for k in 0..16u64 {
            let speed = 0.5 + rng.uniform();
            let beta = 0.6 + 1.3 * rng.uniform();
            let p = path(k, speed, &mut rng);
            let j = 1 + (k % 4) as u8;
            let m = sign(&mut rng) * (0.15 + 0.45 * rng.uniform());
            let mut c = case(&mut rng, p, speed, beta, 20.0, &[(j, 10.0, m)]);
            c.sim.stream_at(rate);
            let mut det = detector(&c, "±10%", k as usize);
            evaluate::run(c.sim.clone(), &mut det);
            runs += 1;
            let name = ["line", "circle", "figure-eight"][(k % 3) as usize];
            match det
                .alarm_size(j)
                .filter(|_| det.active_alarm() == Some(AlarmKind::Actuator(j)))
            {
                Some(e) => {
                    let err = e.torque - m;
                    within += usize::from(err.abs() <= (0.2 * m.abs()).max(0.05));
                    println!(
                        "| {rate} | {name} | {beta:.2} | {j} | {m:+.3} | {:+.3} | {:.3} | {err:+.3} | {:+.1} |",
                        e.torque,
                        e.std,
                        err / e.std
                    );
                }
                None => {
                    println!("| {rate} | {name} | {beta:.2} | {j} | {m:+.3} | not raised | | |")
                }
            }
        }
        println!("\n{rate} Hz: {within}/{runs} within max(20 %, 0.05 N·m)\n");
    }
}

/// Plants unlike the model (mass and inertia off by up to 15 %, β 0.5-2.5), with faults of
/// 0.1-0.4 N·m at 10-20 s: where isolations go wrong, if anywhere.
fn robust_suite() -> Vec<Case> {
    let mut rng = Rng::new(49);
    (0..40)
        .map(|k| {
            let speed = 0.5 + 1.5 * rng.uniform();
            let beta = 0.5 + 2.0 * rng.uniform();
            let p = path(k, speed, &mut rng);
            let j = 1 + (rng.next_u64() % 4) as u8;
            let onset = 10.0 + 10.0 * rng.uniform();
            let m = sign(&mut rng) * (0.1 + 0.3 * rng.uniform());
            let mut c = case(&mut rng, p, speed, beta, onset + 10.0, &[(j, onset, m)]);
            c.sim.plant.mass *= 1.0 + 0.3 * (rng.uniform() - 0.5);
            c.sim.plant.inertia *= 1.0 + 0.3 * (rng.uniform() - 0.5);
            c
        })
        .collect()
}

/// The confidence's calibration: every actuator alarm of the start, slow, second and robust
/// suites (friction told ±10 % and `auto`), right when it names a wheel faulted by then, by
/// confidence decile: among alarms at confidence c, at least a fraction c must be right.
fn confidence() {
    let mut alarms: Vec<(f64, bool)> = vec![];
    let suites = [start_suite(), slow_suite(), second_suite(), robust_suite()];
    for cases in &suites {
        for mode in ["±10%", "auto"] {
            for (k, c) in cases.iter().enumerate() {
                let mut det = detector(c, mode, k);
                let out = evaluate::run(c.sim.clone(), &mut det);
                for e in out.raised() {
                    let (AlarmKind::Actuator(j), Some(conf)) = (e.kind, e.confidence()) else {
                        continue;
                    };
                    let right = c.faults.iter().any(|f| f.0 == j && f.1 <= e.t);
                    alarms.push((conf, right));
                }
            }
        }
    }
    println!("| confidence | alarms | right | share right |");
    println!("|---|---|---|---|");
    for d in 0..10 {
        let lo = d as f64 / 10.0;
        let hi = if d == 9 { 1.0 + 1e-9 } else { lo + 0.1 };
        let bin: Vec<_> = alarms.iter().filter(|a| a.0 >= lo && a.0 < hi).collect();
        let right = bin.iter().filter(|a| a.1).count();
        let share = right as f64 / bin.len().max(1) as f64;
        println!(
            "| {lo:.1}-{:.1} | {} | {right} | {share:.3} |",
            lo + 0.1,
            bin.len()
        );
    }
    let wrong: Vec<_> = alarms.iter().filter(|a| !a.1).collect();
    println!(
        "\n{} actuator alarms, {} wrong: {wrong:?}",
        alarms.len(),
        wrong.len()
    );
}

fn main() {
    if std::env::args().nth(1).as_deref() == Some("magnitude") {
        return magnitude();
    }
    if std::env::args().nth(1).as_deref() == Some("confidence") {
        return confidence();
    }
    let which = std::env::args().nth(1).unwrap_or_else(|| "all".into());
    println!("| suite | friction | isolated | false alarms | p95 delay s |");
    println!("|---|---|---|---|---|");
    if which == "start" || which == "all" {
        // A fault from 0.5 s isolated by 3 s into the run.
        single("start", &start_suite(), 2.5);
    }
    if which == "slow" || which == "all" {
        single("slow", &slow_suite(), 2.0);
    }
    if which == "trace" {
        trace(std::env::args().nth(2).unwrap().parse().unwrap());
        return;
    }
    if which == "second" || which == "all" {
        second(&second_suite());
    }
}

/// `onset trace K`: the residuals and thresholds of start case K, told, every 0.1 s.
#[allow(dead_code)]
fn trace(k: usize) {
    let cases = start_suite();
    let c = &cases[k];
    let mut det = detector(c, "±10%", k);
    let mut n = 0;
    evaluate::run_with(c.sim.clone(), &mut det, |rec, step, _| {
        n += 1;
        if let Some(s) = step
            && n % 10 == 0
            && rec.sample.t < 5.0
        {
            println!(
                "{:.2} armed {} r {:?} d {:.4}",
                rec.sample.t,
                s.armed(),
                s.residuals.map(|r| (r * 1e4).round() / 1e4),
                s.thresholds[0]
            );
        }
    });
}
