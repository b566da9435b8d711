//! The response body of the delta layer: the inner body untouched, or bytes the layer built.

use bytes::Bytes;
use http::HeaderMap;
use http_body::{Body, Frame, SizeHint};
use pin_project_lite::pin_project;
use std::pin::Pin;
use std::task::{Context, Poll};

/// Errors a [`DeltaBody`] yields: the inner body's, boxed.
pub type BoxError = Box<dyn std::error::Error + Send + Sync>;

pin_project! {
    /// Body of responses from the layers ([`Delta`](super::Delta), and the dictionary layers'
    /// `DictionaryCompression` and `Sdch`): either the inner service's body, streamed through
    /// unchanged, or a complete body the layer built (a buffered 200, a 226 delta, a
    /// dictionary-compressed body, a dictionary file, or an empty 304 / HEAD / 406).
    pub struct DeltaBody<B> {
        #[pin]
        kind: Kind<B>,
    }
}

pin_project! {
    #[project = KindProj]
    enum Kind<B> {
        Passthrough { #[pin] body: B },
        Full { data: Option<Bytes>, trailers: Option<HeaderMap> },
        Failed { error: Option<BoxError> },
    }
}

impl<B> std::fmt::Debug for DeltaBody<B> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let kind = match &self.kind {
            Kind::Passthrough { .. } => "passthrough",
            Kind::Full { .. } => "full",
            Kind::Failed { .. } => "failed",
        };
        f.debug_struct("DeltaBody").field("kind", &kind).finish()
    }
}

impl<B> DeltaBody<B> {
    pub(crate) fn passthrough(body: B) -> Self {
        DeltaBody { kind: Kind::Passthrough { body } }
    }

    pub(crate) fn full(data: Bytes, trailers: Option<HeaderMap>) -> Self {
        DeltaBody { kind: Kind::Full { data: (!data.is_empty()).then_some(data), trailers } }
    }

    pub(crate) fn empty() -> Self {
        DeltaBody { kind: Kind::Full { data: None, trailers: None } }
    }

    /// A body that fails at once: the inner body broke while the layer buffered it, and the
    /// client must see an aborted response, never a truncated one presented as complete.
    pub(crate) fn failed(error: BoxError) -> Self {
        DeltaBody { kind: Kind::Failed { error: Some(error) } }
    }
}

/// The inner response, untouched: its body streams through, or for a HEAD (asked of the inner
/// service as GET) is dropped while its length stays announced.
pub(crate) fn untouched<B: Body>(
    head: bool,
    mut parts: http::response::Parts,
    body: B,
) -> http::Response<DeltaBody<B>> {
    if head {
        if let Some(exact) = body.size_hint().exact()
            && !parts.headers.contains_key(http::header::CONTENT_LENGTH)
        {
            crate::headers::set_length(&mut parts.headers, exact as usize);
        }
        return http::Response::from_parts(parts, DeltaBody::empty());
    }
    http::Response::from_parts(parts, DeltaBody::passthrough(body))
}

impl<B> Body for DeltaBody<B>
where
    B: Body<Data = Bytes>,
    B::Error: Into<BoxError>,
{
    type Data = Bytes;
    type Error = BoxError;

    fn poll_frame(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<Result<Frame<Bytes>, BoxError>>> {
        match self.project().kind.project() {
            KindProj::Passthrough { body } => body.poll_frame(cx).map_err(Into::into),
            KindProj::Full { data, trailers } => {
                if let Some(d) = data.take() {
                    return Poll::Ready(Some(Ok(Frame::data(d))));
                }
                Poll::Ready(trailers.take().map(|t| Ok(Frame::trailers(t))))
            }
            KindProj::Failed { error } => Poll::Ready(error.take().map(Err)),
        }
    }

    fn is_end_stream(&self) -> bool {
        match &self.kind {
            Kind::Passthrough { body } => body.is_end_stream(),
            Kind::Full { data, trailers } => data.is_none() && trailers.is_none(),
            Kind::Failed { error } => error.is_none(),
        }
    }

    fn size_hint(&self) -> SizeHint {
        match &self.kind {
            Kind::Passthrough { body } => body.size_hint(),
            Kind::Full { data, .. } => SizeHint::with_exact(data.as_ref().map_or(0, |d| d.len() as u64)),
            Kind::Failed { .. } => SizeHint::default(),
        }
    }
}
