//! A fixed count of frames through the server's ingest path without sockets (`api::frame`, as
//! `benches/ingest.rs` runs it), for instruction counts: `ingest_profile FRAMES [json|binary]`.
//! The difference of two counts, `valgrind --tool=callgrind` at 2N and at N frames, divided by
//! N, is the server's instructions a frame (decode, actor hop, detector, ack encode).
use ugv_fdi::api::{Frame, encode_ack, frame};

#[path = "ingest_setup.rs"]
mod setup;

fn main() {
    let count: usize = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(1000);
    let binary = std::env::args().nth(2).as_deref() != Some("json");
    let rt = setup::runtime();
    let _runtime = rt.enter();
    let frames = setup::frames(binary);
    rt.block_on(async {
        let mut bench = setup::Bench::open("ingest-profile").await;
        let mut v = bench.vehicle();
        let mut accepted = 0;
        for (i, k) in (0..frames.len()).cycle().take(count).enumerate() {
            if k == 0 && i > 0 {
                v = bench.vehicle();
            }
            let f = if binary {
                Frame::Binary(&frames[k])
            } else {
                Frame::Text(&frames[k])
            };
            let ack = encode_ack(frame(&v, f).await.unwrap());
            accepted += ack.len();
        }
        println!("{count} frames, {accepted} bytes of acks");
        // A handle keeps its actor's mailbox open, and shutdown waits for every actor to end.
        drop(v);
        bench.close().await;
    });
}
