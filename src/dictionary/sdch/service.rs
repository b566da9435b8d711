//! The service: answers dictionary requests itself, captures what other requests ask for,
//! then lets the response future decide.

use super::future::{RequestContext, ResponseFuture, dictionary_response, respond};
use super::layer::SdchLayer;
use crate::delta::{BoxError, DeltaBody, Predicate};
use crate::store::DeltaCache;
use bytes::Bytes;
use http::{Method, Request, Response};
use http_body::Body;
use std::task::{Context, Poll};
use tower_service::Service;

/// The service produced by [`SdchLayer`].
///
/// ```
/// use tower::ServiceBuilder;
/// use tower_delta::dictionary::sdch::SdchLayer;
///
/// let svc = ServiceBuilder::new()
///     .layer(SdchLayer::new())
///     .service_fn(|_req: http::Request<()>| async { Ok::<_, std::convert::Infallible>(http::Response::new(String::new())) });
/// let inner = svc.into_inner();
/// # let _ = inner;
/// ```
#[derive(Clone)]
pub struct Sdch<Inner, C, P> {
    pub(crate) inner: Inner,
    pub(crate) layer: SdchLayer<C, P>,
}

impl<Inner: std::fmt::Debug, C, P: std::fmt::Debug> std::fmt::Debug for Sdch<Inner, C, P> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Sdch").field("inner", &self.inner).field("layer", &self.layer).finish()
    }
}

impl<Inner, C, P> Sdch<Inner, C, P> {
    /// The wrapped service.
    pub fn get_ref(&self) -> &Inner {
        &self.inner
    }

    /// The wrapped service, mutably.
    pub fn get_mut(&mut self) -> &mut Inner {
        &mut self.inner
    }

    /// Unwraps the service.
    pub fn into_inner(self) -> Inner {
        self.inner
    }
}

impl<Inner, ReqBody, ResBody, C, P> Service<Request<ReqBody>> for Sdch<Inner, C, P>
where
    Inner: Service<Request<ReqBody>, Response = Response<ResBody>>,
    Inner::Future: Send + 'static,
    Inner::Error: Send + 'static,
    ResBody: Body<Data = Bytes> + Send + 'static,
    ResBody::Error: Into<BoxError>,
    C: DeltaCache,
    P: Predicate,
{
    type Response = Response<DeltaBody<ResBody>>;
    type Error = Inner::Error;
    type Future = ResponseFuture<ResBody, Inner::Error>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, req: Request<ReqBody>) -> Self::Future {
        let (mut parts, body) = req.into_parts();
        let ctx = RequestContext::capture(&parts, &self.layer.config);
        if let Some(served) = self.layer.config.served_at(parts.uri.path()) {
            let response = dictionary_response(&ctx, &parts, served, &self.layer.config);
            return ResponseFuture::new(async move { Ok(response) });
        }
        // HEAD must carry the headers GET would (the encoded Content-Length among them),
        // which needs the body: ask the inner service for GET and drop the body on the way
        // out. Only when there could be an encoded body: otherwise the inner service's own
        // HEAD answer (often cheaper, sometimes different) is the one.
        if ctx.head && super::future::could_encode(&ctx, &self.layer.config) {
            parts.method = Method::GET;
        }
        let inner = self.inner.call(Request::from_parts(parts, body));
        let layer = self.layer.clone();
        ResponseFuture::new(async move {
            let response = inner.await?;
            Ok(respond(ctx, layer, response).await)
        })
    }
}
