//! The connection layer under the router: HTTP/1.1 (WebSocket upgrades included) on hyper,
//! with the limits a hostile client must not get around.
//!
//! - At most `max` open TCP connections, WebSockets included (the permit travels with the
//!   socket into the upgrade). A connection over the limit is closed at once and counted, so
//!   that the process never runs out of descriptors: the default leaves headroom below the
//!   descriptor limit, whose soft value is first raised to the hard one.
//! - A request's headers must arrive within `header_timeout` of the connection opening or of
//!   the previous response: hyper starts that timer whenever it waits for a request head, so it
//!   is the keep-alive idle timeout as well.

use super::metrics::Metrics;
use axum::Router;
use hyper_util::rt::{TokioIo, TokioTimer};
use hyper_util::service::TowerToHyperService;
use std::cell::RefCell;
use std::io;
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll, ready};
use std::time::Duration;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{OwnedSemaphorePermit, Semaphore};
use tokio_util::sync::CancellationToken;
use tokio_util::task::TaskTracker;

/// Descriptors kept free for everything that is not a client connection: the database pool,
/// files, the listener, the runtime.
const DESCRIPTOR_HEADROOM: u64 = 256;
/// The most a connection buffers while reading: bounds a request's headers (hyper's default
/// is about 400 KB).
const MAX_BUFFER_BYTES: usize = 64 * 1024;

/// Limits of the connection layer.
#[derive(Debug, Clone, Copy)]
pub struct ConnectionLimits {
    /// Open connections at most; `None`: the descriptor limit less a headroom.
    pub max: Option<usize>,
    /// Time allowed for a request's headers, counted from the connection's start or the
    /// previous response (the idle keep-alive timeout too).
    pub header_timeout: Duration,
}

impl Default for ConnectionLimits {
    fn default() -> Self {
        Self {
            max: None,
            header_timeout: Duration::from_secs(10),
        }
    }
}

impl ConnectionLimits {
    /// The connection limit this process can honour: the one asked for, or the descriptor
    /// limit (its soft value raised to the hard one) less a headroom.
    pub fn resolved_max(&self) -> usize {
        if let Some(max) = self.max {
            return max.max(1);
        }
        let soft = rlimit::increase_nofile_limit(u64::MAX)
            .or_else(|_| rlimit::getrlimit(rlimit::Resource::NOFILE).map(|(soft, _)| soft))
            .unwrap_or(1024);
        let usable = soft
            .saturating_sub(DESCRIPTOR_HEADROOM)
            .max(soft / 2)
            .max(16);
        usize::try_from(usable).unwrap_or(usize::MAX)
    }
}

/// Reads that ask for less than this are served from one read of the socket into the
/// worker thread's scratch buffer (see [`Counted`]); larger ones read the socket directly.
const COALESCE_BELOW: usize = 4 * 1024;
/// The most one coalescing read takes from the socket.
const SCRATCH_BYTES: usize = 8 * 1024;

thread_local! {
    static SCRATCH: RefCell<Box<[u8]>> = RefCell::new(vec![0; SCRATCH_BYTES].into_boxed_slice());
}

/// A client connection holding its place under the limit for as long as the socket lives,
/// through a WebSocket upgrade too.
///
/// It also serves small reads from one larger read of the socket. tungstenite reads a frame
/// in pieces of its read buffer's size and keeps a buffer of what it had read when it parsed
/// the header plus the frame's whole length, so a small read buffer is what keeps a streaming
/// vehicle's buffer near one frame (`api::socket::READ_BUFFER`). Read from the
/// socket, those pieces would each be a system call; here a frame takes one, and what the
/// socket gave beyond the piece asked for waits in `spill`, allocated to its length and freed
/// once taken: between frames it holds nothing.
struct Counted {
    stream: TcpStream,
    spill: Vec<u8>,
    /// How much of `spill` has been taken.
    taken: usize,
    _permit: OwnedSemaphorePermit,
    metrics: Arc<Metrics>,
}

impl Counted {
    /// A connection holding `permit`, counted in `metrics` (its drop uncounts it).
    fn new(stream: TcpStream, permit: OwnedSemaphorePermit, metrics: Arc<Metrics>) -> Self {
        Self {
            stream,
            spill: Vec::new(),
            taken: 0,
            _permit: permit,
            metrics,
        }
    }

    /// Serves `buf` from the spill; false when it is empty.
    fn take_spill(&mut self, buf: &mut ReadBuf<'_>) -> bool {
        let rest = &self.spill[self.taken..];
        if rest.is_empty() {
            return false;
        }
        let n = rest.len().min(buf.remaining());
        buf.put_slice(&rest[..n]);
        self.taken += n;
        if self.taken == self.spill.len() {
            self.spill = Vec::new();
            self.taken = 0;
        }
        true
    }
}

impl Drop for Counted {
    fn drop(&mut self) {
        self.metrics.connections_open.dec();
    }
}

impl AsyncRead for Counted {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let this = &mut *self;
        if this.take_spill(buf) {
            return Poll::Ready(Ok(()));
        }
        if buf.remaining() >= COALESCE_BELOW {
            return Pin::new(&mut this.stream).poll_read(cx, buf);
        }
        SCRATCH.with_borrow_mut(|scratch| {
            let mut read = ReadBuf::new(scratch);
            ready!(Pin::new(&mut this.stream).poll_read(cx, &mut read))?;
            let got = read.filled();
            let n = got.len().min(buf.remaining());
            buf.put_slice(&got[..n]);
            if n < got.len() {
                this.spill = got[n..].to_vec();
            }
            Poll::Ready(Ok(()))
        })
    }
}

impl AsyncWrite for Counted {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.stream).poll_write(cx, buf)
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.stream).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.stream).poll_shutdown(cx)
    }

    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.stream).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.stream.is_write_vectored()
    }
}

/// Accepts connections until `cancel`, serving each on its own tracked task; then asks every
/// open HTTP connection to finish its request in flight and close.
/// `max` is [`ConnectionLimits::resolved_max`], resolved once when the server opened.
pub async fn accept_loop(
    listener: TcpListener,
    app: Router,
    max: usize,
    header_timeout: Duration,
    metrics: Arc<Metrics>,
    tasks: TaskTracker,
    cancel: CancellationToken,
) -> io::Result<()> {
    let permits = Arc::new(Semaphore::new(max));
    tracing::info!("at most {max} connections; headers within {header_timeout:?}");
    loop {
        let accepted = tokio::select! {
            a = listener.accept() => a,
            _ = cancel.cancelled() => return Ok(()),
        };
        let stream = match accepted {
            Ok((stream, _)) => stream,
            Err(e) if is_transient(&e) => {
                // Out of descriptors or memory despite the limit (another part of the process
                // holds them): wait instead of spinning, and keep listening.
                tracing::warn!("accept failed: {e}");
                metrics.connections_refused.inc();
                tokio::time::sleep(Duration::from_millis(50)).await;
                continue;
            }
            Err(e) => {
                tracing::debug!("accept: {e}");
                continue;
            }
        };
        let Ok(permit) = permits.clone().try_acquire_owned() else {
            // Closed at once: the client sees a reset, the process keeps its descriptors.
            metrics.connections_refused.inc();
            drop(stream);
            continue;
        };
        let _ = stream.set_nodelay(true);
        metrics.connections_open.inc();
        let io = TokioIo::new(Counted::new(stream, permit, metrics.clone()));
        let service = TowerToHyperService::new(app.clone());
        let metrics = metrics.clone();
        let cancel = cancel.clone();
        tasks.spawn(async move {
            let mut http = hyper::server::conn::http1::Builder::new();
            http.timer(TokioTimer::new())
                .header_read_timeout(header_timeout)
                .max_buf_size(MAX_BUFFER_BYTES);
            let conn = http.serve_connection(io, service).with_upgrades();
            tokio::pin!(conn);
            let served = tokio::select! {
                r = conn.as_mut() => r,
                _ = cancel.cancelled() => {
                    conn.as_mut().graceful_shutdown();
                    conn.await
                }
            };
            if let Err(e) = served {
                if e.is_timeout() {
                    metrics.connections_timed_out.inc();
                }
                tracing::debug!("connection: {e}");
            }
        });
    }
}

/// Accept errors that say the process is short of a resource, not that the peer misbehaved.
fn is_transient(e: &io::Error) -> bool {
    matches!(
        e.raw_os_error(),
        Some(code) if code == 23 || code == 24 || code == 12 || code == 105
    ) // ENFILE, EMFILE, ENOMEM, ENOBUFS
}

#[cfg(test)]
mod tests {
    use super::*;
    use tokio::io::{AsyncReadExt, AsyncWriteExt};

    /// A connected pair: the server's side counted, and the peer's plain socket.
    async fn pair() -> (Counted, TcpStream) {
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let peer = TcpStream::connect(listener.local_addr().unwrap())
            .await
            .unwrap();
        let (stream, _) = listener.accept().await.unwrap();
        let permit = Arc::new(Semaphore::new(1)).try_acquire_owned().unwrap();
        (Counted::new(stream, permit, Arc::default()), peer)
    }

    #[tokio::test]
    async fn small_reads_take_the_socket_in_order_and_keep_nothing_after() {
        let (mut counted, mut peer) = pair().await;
        let sent: Vec<u8> = (0..5000u32).map(|i| (i * 7 % 251) as u8).collect();
        peer.write_all(&sent).await.unwrap();
        peer.shutdown().await.unwrap();
        let mut got = Vec::new();
        let mut piece = [0u8; 128];
        loop {
            let n = counted.read(&mut piece).await.unwrap();
            if n == 0 {
                break;
            }
            got.extend_from_slice(&piece[..n]);
        }
        assert_eq!(got, sent);
        // Everything taken: the spill is freed, not kept empty.
        assert_eq!(counted.spill.capacity(), 0);
        assert_eq!(counted.taken, 0);
    }

    #[tokio::test]
    async fn a_large_read_after_a_small_one_gets_the_spill_first() {
        let (mut counted, mut peer) = pair().await;
        peer.write_all(b"0123456789abcdef").await.unwrap();
        // Let the bytes arrive, so that the first read sees them all.
        tokio::time::sleep(Duration::from_millis(20)).await;
        let mut small = [0u8; 4];
        assert_eq!(counted.read(&mut small).await.unwrap(), 4);
        assert_eq!(&small, b"0123");
        assert_eq!(counted.spill.len(), 12);
        let mut large = vec![0u8; 2 * COALESCE_BELOW];
        let n = counted.read(&mut large).await.unwrap();
        assert_eq!(&large[..n], b"456789abcdef");
        assert_eq!(counted.spill.capacity(), 0);
    }
}
