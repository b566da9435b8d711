//! The response body of the proxy: the upstream's, streamed and counted, or a short one the
//! proxy wrote itself (502, 504).

use super::UpstreamError;
use super::stats::ProxyCounters;
use bytes::Bytes;
use http_body::{Body, Frame, SizeHint};
use hyper::body::Incoming;
use pin_project_lite::pin_project;
use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::task::{Context, Poll};
use std::time::Duration;

pin_project! {
    /// Body of [`Proxy`](super::Proxy) responses.
    ///
    /// An upstream body that breaks off (a reset, a close before the declared length or the
    /// last chunk) yields [`UpstreamError::Reset`]: the server then aborts the client
    /// connection, so a truncated body is never presented as complete.
    pub struct ProxyBody {
        #[pin]
        kind: Kind,
    }
}

pin_project! {
    #[project = KindProj]
    enum Kind {
        Upstream {
            #[pin] body: Incoming,
            // Reset at every frame: fires when the upstream sends nothing for `limit`.
            #[pin] idle: tokio::time::Sleep,
            limit: Duration,
            counters: Arc<ProxyCounters>,
        },
        Local { data: Option<Bytes> },
    }
}

impl std::fmt::Debug for ProxyBody {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let kind = match &self.kind {
            Kind::Upstream { .. } => "upstream",
            Kind::Local { .. } => "local",
        };
        f.debug_struct("ProxyBody").field("kind", &kind).finish()
    }
}

impl ProxyBody {
    pub(crate) fn upstream(body: Incoming, limit: Duration, counters: Arc<ProxyCounters>) -> Self {
        let idle = tokio::time::sleep(limit);
        ProxyBody { kind: Kind::Upstream { body, idle, limit, counters } }
    }

    pub(crate) fn local(data: &'static str) -> Self {
        ProxyBody { kind: Kind::Local { data: Some(Bytes::from_static(data.as_bytes())) } }
    }
}

impl Body for ProxyBody {
    type Data = Bytes;
    type Error = UpstreamError;

    fn poll_frame(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<Result<Frame<Bytes>, UpstreamError>>> {
        match self.project().kind.project() {
            KindProj::Upstream { body, mut idle, limit, counters } => match body.poll_frame(cx) {
                Poll::Ready(Some(Ok(frame))) => {
                    if let Some(data) = frame.data_ref() {
                        ProxyCounters::add(&counters.bytes_from_upstream, data.len() as u64);
                    }
                    idle.as_mut().reset(deadline(*limit));
                    Poll::Ready(Some(Ok(frame)))
                }
                Poll::Pending => match idle.poll(cx) {
                    Poll::Ready(()) => {
                        tracing::debug!(limit_ms = limit.as_millis() as u64, "proxy: upstream body stalled; cut off");
                        ProxyCounters::add(&counters.reset, 1);
                        Poll::Ready(Some(Err(UpstreamError::Stalled)))
                    }
                    Poll::Pending => Poll::Pending,
                },
                Poll::Ready(Some(Err(error))) => {
                    tracing::debug!(%error, "proxy: upstream body broke off");
                    ProxyCounters::add(&counters.reset, 1);
                    Poll::Ready(Some(Err(UpstreamError::Reset)))
                }
                other => other.map_err(|_| UpstreamError::Reset),
            },
            KindProj::Local { data } => Poll::Ready(data.take().map(|d| Ok(Frame::data(d)))),
        }
    }

    fn is_end_stream(&self) -> bool {
        match &self.kind {
            Kind::Upstream { body, .. } => body.is_end_stream(),
            Kind::Local { data } => data.is_none(),
        }
    }

    fn size_hint(&self) -> SizeHint {
        match &self.kind {
            Kind::Upstream { body, .. } => body.size_hint(),
            Kind::Local { data } => SizeHint::with_exact(data.as_ref().map_or(0, |d| d.len() as u64)),
        }
    }
}

pin_project! {
    /// The request body on its way upstream: says when it has been sent whole (the response
    /// head's timeout starts then, so a long upload is not a slow upstream), and cuts off a
    /// client that sends nothing for longer than the read timeout.
    pub(crate) struct Upload<B> {
        #[pin]
        body: B,
        #[pin]
        idle: tokio::time::Sleep,
        limit: Duration,
        // The silence is counted from the first poll: until the upstream connection is up,
        // nobody reads the body, and that wait is the connection's, not the client's.
        polled: bool,
        // When the upstream connection last asked for more of the body: an upstream that
        // stops reading an upload is as stuck as one that sends no head.
        reading: Arc<ReadClock>,
        sent: Option<tokio::sync::oneshot::Sender<()>>,
    }
}

/// What a body's `poll_frame` returns.
type Polled<D> = Poll<Option<Result<Frame<D>, crate::delta::BoxError>>>;

/// When a request body was last polled, in milliseconds since the request began, and whether
/// the poll is waiting for the client (whose silences the body's own timer answers, with 408).
#[derive(Debug)]
pub(crate) struct ReadClock {
    began: tokio::time::Instant,
    last: AtomicU64,
    waiting_for_client: AtomicBool,
}

impl ReadClock {
    fn touch(&self, waiting_for_client: bool) {
        let now = u64::try_from(self.began.elapsed().as_millis()).unwrap_or(u64::MAX);
        self.last.store(now, Ordering::Relaxed);
        self.waiting_for_client.store(waiting_for_client, Ordering::Relaxed);
    }

    /// Resolves once the upstream has not asked for more of the body for `limit`.
    pub(crate) async fn unread_for(&self, limit: Duration) {
        loop {
            let last = Duration::from_millis(self.last.load(Ordering::Relaxed));
            let idle = self.began.elapsed().saturating_sub(last);
            if idle >= limit && !self.waiting_for_client.load(Ordering::Relaxed) {
                return;
            }
            tokio::time::sleep(limit.saturating_sub(idle).max(Duration::from_millis(50))).await;
        }
    }
}

/// The client's request body stalled past the read timeout.
#[derive(Debug, thiserror::Error)]
#[error("the client's request body stalled")]
pub(crate) struct UploadStalled;

/// The client's request body broke off (an aborted upload, bad chunked framing): the client's
/// fault, not the upstream's.
#[derive(Debug, thiserror::Error)]
#[error("the client's request body failed: {0}")]
pub(crate) struct UploadBroken(#[source] pub(crate) crate::delta::BoxError);

impl<B: Body> Upload<B> {
    /// `body`, what resolves once it has been sent (or dropped unsent), and when it was last
    /// read.
    pub(crate) fn new(body: B, limit: Duration) -> (Self, tokio::sync::oneshot::Receiver<()>, Arc<ReadClock>) {
        let (tx, rx) = tokio::sync::oneshot::channel();
        // An empty body may never be polled: it counts as sent from the start.
        let sent = if body.is_end_stream() {
            let _ = tx.send(());
            None
        } else {
            Some(tx)
        };
        let reading = Arc::new(ReadClock {
            began: tokio::time::Instant::now(),
            last: AtomicU64::new(0),
            waiting_for_client: AtomicBool::new(false),
        });
        (
            Upload { body, idle: tokio::time::sleep(limit), limit, polled: false, reading: reading.clone(), sent },
            rx,
            reading,
        )
    }
}

impl<B> Body for Upload<B>
where
    B: Body,
    B::Error: Into<crate::delta::BoxError>,
{
    type Data = B::Data;
    type Error = crate::delta::BoxError;

    fn poll_frame(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<Result<Frame<B::Data>, Self::Error>>> {
        let mut this = self.project();
        if !*this.polled {
            *this.polled = true;
            this.idle.as_mut().reset(deadline(*this.limit));
        }
        let result: Polled<B::Data> = match this.body.as_mut().poll_frame(cx) {
            Poll::Ready(Some(Ok(frame))) => {
                this.idle.as_mut().reset(deadline(*this.limit));
                if this.body.is_end_stream()
                    && let Some(tx) = this.sent.take()
                {
                    let _ = tx.send(());
                }
                Poll::Ready(Some(Ok(frame)))
            }
            Poll::Ready(None) => {
                if let Some(tx) = this.sent.take() {
                    let _ = tx.send(());
                }
                Poll::Ready(None)
            }
            Poll::Ready(Some(Err(e))) => Poll::Ready(Some(Err(Box::new(UploadBroken(e.into())) as Self::Error))),
            Poll::Pending => match this.idle.poll(cx) {
                Poll::Ready(()) => Poll::Ready(Some(Err(Box::new(UploadStalled) as Self::Error))),
                Poll::Pending => {
                    this.reading.touch(true);
                    return Poll::Pending;
                }
            },
        };
        this.reading.touch(false);
        result
    }

    fn is_end_stream(&self) -> bool {
        self.body.is_end_stream()
    }

    fn size_hint(&self) -> SizeHint {
        self.body.size_hint()
    }
}

/// `limit` from now; a limit too large for the clock (a library caller's `Duration::MAX`)
/// is a deadline a century away rather than an overflow.
fn deadline(limit: std::time::Duration) -> tokio::time::Instant {
    let now = tokio::time::Instant::now();
    now.checked_add(limit).unwrap_or_else(|| now + std::time::Duration::from_secs(100 * 365 * 86_400))
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_limit_past_the_clocks_end_is_a_distant_deadline() {
        let soon = super::deadline(std::time::Duration::from_secs(1));
        let never = super::deadline(std::time::Duration::MAX);
        assert!(never > soon + std::time::Duration::from_secs(365 * 86_400));
    }
}
