//! A fixed workload for profilers (callgrind, perf): a figure-eight through one detector, as
//! the detector benchmark runs it. `push_profile [JITTER] [PASSES] [fixed|auto]`:
//! `valgrind --tool=callgrind --toggle-collect='*Detector*push*' target/release/examples/push_profile`
use std::hint::black_box;
use ugv_fdi::detector::{Detector, DetectorConfig, FrictionMode};
use ugv_fdi::dynamics::VehicleParams;
use ugv_fdi::sim::trajectory::{Heading, Path, Trajectory};
use ugv_fdi::sim::{SimConfig, Simulator};

fn main() {
    let jitter: f64 = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(0.0);
    let mut cfg = SimConfig::new(Trajectory::new(
        Path::FigureEight {
            size: 2.0,
            speed: 1.0,
        },
        Heading::AlongPath,
    ));
    cfg.duration = 600.0;
    cfg.jitter = jitter;
    let samples: Vec<_> = Simulator::new(cfg).map(|r| r.sample).collect();
    let mode = match std::env::args().nth(3).as_deref() {
        Some("auto") => FrictionMode::Auto,
        _ => FrictionMode::Fixed(1.2),
    };
    let mut det =
        Detector::with_friction(VehicleParams::default(), DetectorConfig::default(), mode).unwrap();
    let mut raised = 0;
    let passes: usize = std::env::args()
        .nth(2)
        .and_then(|a| a.parse().ok())
        .unwrap_or(1);
    let t0 = std::time::Instant::now();
    let span = samples.last().map_or(0.0, |s| s.t) + 0.01;
    for pass in 0..passes {
        for s in &samples {
            let mut s = *s;
            s.t += pass as f64 * span;
            if let Ok(step) = det.push(black_box(&s)) {
                raised += step.events(s.t).iter().count();
            }
        }
    }
    println!(
        "{} samples, {raised} events, {:.1} ns",
        samples.len(),
        t0.elapsed().as_nanos() as f64 / (passes * samples.len()) as f64
    );
}
