//! Cost of one sample through the whole bank: four observers, residuals, decision logic and
//! the friction estimator. `cargo bench --bench detector`

use criterion::{Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use std::time::Instant;
use ugv_fdi::detector::{Detector, DetectorConfig, FrictionMode};
use ugv_fdi::dynamics::Sample;
use ugv_fdi::dynamics::VehicleParams;
use ugv_fdi::sim::trajectory::{Heading, Path, Trajectory};
use ugv_fdi::sim::{SimConfig, Simulator};

fn stream(jitter: f64) -> Vec<Sample> {
    let tr = Trajectory::new(
        Path::FigureEight {
            size: 2.0,
            speed: 1.0,
        },
        Heading::AlongPath,
    );
    let mut cfg = SimConfig::new(tr);
    cfg.duration = 600.0;
    cfg.jitter = jitter;
    Simulator::new(cfg).map(|r| r.sample).collect()
}

/// Times `iters` pushes, replaying the stream with its clock shifted on each pass and by
/// `origin` (a clock that counts from the Unix epoch, as many robots' do).
fn push_all(
    det: &mut Detector,
    samples: &[Sample],
    origin: f64,
    iters: u64,
) -> std::time::Duration {
    let span = samples.last().unwrap().t + 0.01;
    let start = Instant::now();
    for i in 0..iters {
        let k = (i % samples.len() as u64) as usize;
        let pass = (i / samples.len() as u64) as f64;
        let mut s = samples[k];
        s.t += origin + pass * span;
        let _ = black_box(det.push(black_box(&s)));
    }
    start.elapsed()
}

fn bench(c: &mut Criterion) {
    let regular = stream(0.0);
    let jittered = stream(0.2);
    let mut g = c.benchmark_group("detector");
    // 2026-01-01, s since the Unix epoch.
    let unix = 1_767_225_600.0;
    for (name, samples, mode, origin) in [
        (
            "push/fixed-friction",
            &regular,
            FrictionMode::Fixed(1.2),
            0.0,
        ),
        ("push/auto-friction", &regular, FrictionMode::Auto, 0.0),
        (
            "push/fixed-friction-jittered",
            &jittered,
            FrictionMode::Fixed(1.2),
            0.0,
        ),
        (
            "push/fixed-friction-unix-time",
            &regular,
            FrictionMode::Fixed(1.2),
            unix,
        ),
    ] {
        g.bench_function(name, |b| {
            b.iter_custom(|iters| {
                let mut det = Detector::with_friction(
                    VehicleParams::default(),
                    DetectorConfig::default(),
                    mode,
                )
                .unwrap();
                push_all(&mut det, samples, origin, iters)
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
