//! Where the scenarios spend their time: one simulated sample (controller, RK4 substeps,
//! noise), and one `mismatch-sweep` case (a 10 s run through eleven detectors at once).
//! `cargo bench --bench simulation`

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use std::time::Instant;
use ugv_fdi::detector::{Detector, DetectorConfig, FrictionMode};
use ugv_fdi::dynamics::{ActuatorFault, VehicleParams};
use ugv_fdi::sim::evaluate;
use ugv_fdi::sim::trajectory::Trajectory;
use ugv_fdi::sim::{SimConfig, Simulator};

fn run(duration: f64) -> SimConfig {
    let mut cfg = SimConfig::new(Trajectory::turning_circle(2.0, 1.0));
    cfg.duration = duration;
    cfg.faults.push(ActuatorFault::bias(2, duration / 2.0, 0.2));
    cfg
}

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("simulation");
    g.bench_function("sample", |b| {
        b.iter_custom(|iters| {
            let mut sim = Simulator::new(run(iters as f64 / 100.0 + 1.0));
            let start = Instant::now();
            for _ in 0..iters {
                black_box(sim.next());
            }
            start.elapsed()
        })
    });
    g.sample_size(20);
    g.bench_function("sweep-case-10s-11-detectors", |b| {
        b.iter(|| {
            let mut dets: Vec<Detector> = [0.0, 0.25, 0.5, 0.75, 0.9, 1.0, 1.1, 1.25, 1.5, 2.0]
                .iter()
                .map(|r| FrictionMode::Fixed(r * 1.2))
                .chain([FrictionMode::Auto])
                .map(|m| {
                    Detector::with_friction(VehicleParams::default(), DetectorConfig::default(), m)
                        .unwrap()
                })
                .collect();
            black_box(evaluate::run_many(run(10.0), &mut dets, |_| {}))
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
