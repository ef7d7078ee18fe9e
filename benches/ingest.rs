//! One frame of ten samples through the server's ingest path, without sockets: decoded (JSON or
//! 72-byte records), handed to the vehicle's actor and its detector, and the ack encoded, as
//! the vehicle stream does for each frame (`api::frame`). A regression of the whole path shows
//! here without a load run. `cargo bench --bench ingest`

use criterion::{Criterion, criterion_group, criterion_main};
use std::sync::Arc;
use std::time::{Duration, Instant};
use ugv_fdi::api::{Frame, frame};
use ugv_fdi::server::fleet::VehicleHandle;
use ugv_fdi::server::store::Database;
use ugv_fdi::server::{Server, ServerConfig};
use ugv_fdi::sim::trajectory::Trajectory;
use ugv_fdi::sim::{SimConfig, Simulator};
use ugv_fdi::wire::{VehicleConfig, encode_binary};

/// Samples a frame, as the load generator sends them.
const BATCH: usize = 10;

fn frames(binary: bool) -> Vec<Vec<u8>> {
    let mut cfg = SimConfig::new(Trajectory::turning_circle(2.0, 1.0));
    cfg.duration = 3000.0;
    let samples: Vec<_> = Simulator::new(cfg).map(|r| r.sample).collect();
    samples
        .chunks(BATCH)
        .map(|c| {
            if binary {
                encode_binary(c)
            } else {
                serde_json::to_vec(c).unwrap()
            }
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    // Actors are spawned on this runtime.
    let _runtime = rt.enter();
    let dir = std::env::temp_dir().join(format!("ugv-fdi-bench-ingest-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = ServerConfig {
        db: Database::Sqlite(dir.join("bench.db")),
        ..ServerConfig::default()
    };
    let server = rt.block_on(Server::open(&cfg)).unwrap();
    let state = server.state();
    let mut vehicles = 0;
    // A fresh vehicle each time the log's frames run out, so that time keeps increasing.
    let mut fresh = || -> Arc<VehicleHandle> {
        vehicles += 1;
        let config = VehicleConfig::default();
        let detector = config.detector().map_err(Into::into);
        state.fleet.spawn(
            &format!("bench{vehicles}"),
            config,
            detector,
            format!("{vehicles:064}"),
            "2026-12-14T00:00:00Z".into(),
        )
    };
    let mut g = c.benchmark_group("ingest");
    for (name, binary) in [("frame/json", false), ("frame/binary", true)] {
        let frames = frames(binary);
        let mut v = fresh();
        let mut k = 0;
        g.bench_function(name, |b| {
            b.iter_custom(|iters| {
                let mut spent = Duration::ZERO;
                for _ in 0..iters {
                    if k == frames.len() {
                        v = fresh();
                        k = 0;
                    }
                    let f = if binary {
                        Frame::Binary(&frames[k])
                    } else {
                        Frame::Text(&frames[k])
                    };
                    let start = Instant::now();
                    let ack = rt.block_on(frame(&v, f)).unwrap();
                    spent += start.elapsed();
                    std::hint::black_box(ack);
                    k += 1;
                }
                spent
            })
        });
    }
    g.finish();
    drop(state);
    rt.block_on(server.shutdown());
    let _ = std::fs::remove_dir_all(&dir);
}

criterion_group!(benches, bench);
criterion_main!(benches);
