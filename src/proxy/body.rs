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
                    idle.as_mut().reset(tokio::time::Instant::now() + *limit);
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
