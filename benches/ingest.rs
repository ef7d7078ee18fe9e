//! One frame of ten samples through the server's ingest path, without sockets: decoded (JSON or
//! 72-byte records), handed to the vehicle's actor and its detector, and the ack encoded, as
//! the vehicle stream does for each frame (`api::frame`, `api::encode_ack`). A regression of the whole path shows
//! here without a load run. `cargo bench --bench ingest`

use criterion::{Criterion, criterion_group, criterion_main};
use std::time::{Duration, Instant};
use ugv_fdi::api::{Frame, encode_ack, frame};

#[path = "support/ingest_setup.rs"]
mod setup;

fn bench(c: &mut Criterion) {
    let rt = setup::runtime();
    // Actors are spawned on this runtime.
    let _runtime = rt.enter();
    let mut bench = rt.block_on(setup::Bench::open("bench-ingest"));
    let mut g = c.benchmark_group("ingest");
    for (name, binary) in [("frame/json", false), ("frame/binary", true)] {
        let frames = setup::frames(binary);
        let mut v = bench.vehicle();
        let mut k = 0;
        g.bench_function(name, |b| {
            b.iter_custom(|iters| {
                let mut spent = Duration::ZERO;
                for _ in 0..iters {
                    if k == frames.len() {
                        v = bench.vehicle();
                        k = 0;
                    }
                    let f = if binary {
                        Frame::Binary(&frames[k])
                    } else {
                        Frame::Text(&frames[k])
                    };
                    let start = Instant::now();
                    let ack = encode_ack(rt.block_on(frame(&v, f)).unwrap());
                    spent += start.elapsed();
                    std::hint::black_box(ack);
                    k += 1;
                }
                spent
            })
        });
    }
    g.finish();
    rt.block_on(bench.close());
}

criterion_group!(benches, bench);
criterion_main!(benches);
