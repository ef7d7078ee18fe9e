//! A fixed workload for profilers (callgrind, perf): 200,000 samples of a figure-eight through
//! one detector. `cargo build --release --example push_profile`
use std::hint::black_box;
use ugv_fdi::detector::{Detector, DetectorConfig};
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
    cfg.duration = 2000.0;
    cfg.jitter = jitter;
    let samples: Vec<_> = Simulator::new(cfg).map(|r| r.sample).collect();
    let mut det = Detector::new(VehicleParams::default(), DetectorConfig::default()).unwrap();
    let mut raised = 0;
    let passes: usize = std::env::args()
        .nth(2)
        .and_then(|a| a.parse().ok())
        .unwrap_or(1);
    let span = samples.last().map_or(0.0, |s| s.t) + 0.01;
    for pass in 0..passes {
        for s in &samples {
            let mut s = *s;
            s.t += pass as f64 * span;
            if let Ok(step) = det.push(black_box(&s)) {
                raised += step.events.iter().count();
            }
        }
    }
    println!("{} samples, {raised} events", samples.len());
}
