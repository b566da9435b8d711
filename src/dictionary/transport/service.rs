//! The service: captures what the request offers, then lets the response future decide.

use super::future::{RequestContext, ResponseFuture, respond};
use super::layer::DictionaryLayer;
use crate::delta::{BoxError, DeltaBody, Predicate};
use crate::store::{DeltaCache, DictionaryStore};
use bytes::Bytes;
use http::{Method, Request, Response};
use http_body::Body;
use std::task::{Context, Poll};
use tower_service::Service;

/// The service produced by [`DictionaryLayer`].
#[derive(Clone)]
pub struct DictionaryCompression<Inner, D, C, P> {
    pub(crate) inner: Inner,
    pub(crate) layer: DictionaryLayer<D, C, P>,
}

impl<Inner: std::fmt::Debug, D, C, P: std::fmt::Debug> std::fmt::Debug for DictionaryCompression<Inner, D, C, P> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DictionaryCompression").field("inner", &self.inner).field("layer", &self.layer).finish()
    }
}

impl<Inner, D, C, P> DictionaryCompression<Inner, D, C, P> {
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

impl<Inner, ReqBody, ResBody, D, C, P> Service<Request<ReqBody>> for DictionaryCompression<Inner, D, C, P>
where
    Inner: Service<Request<ReqBody>, Response = Response<ResBody>>,
    Inner::Future: Send + 'static,
    Inner::Error: Send + 'static,
    ResBody: Body<Data = Bytes> + Send + 'static,
    ResBody::Error: Into<BoxError>,
    D: DictionaryStore,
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
        let ctx = RequestContext::capture(&parts, &self.layer);
        // HEAD gets the headers GET would, Content-Encoding and length included, which
        // needs the body.
        if ctx.head {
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
