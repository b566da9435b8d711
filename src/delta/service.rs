//! The service: captures what the request asks for, then lets the response future decide.

use super::body::{BoxError, DeltaBody};
use super::future::{RequestContext, ResponseFuture, respond};
use super::layer::DeltaLayer;
use super::predicate::Predicate;
use crate::store::{DeltaCache, InstanceStore};
use bytes::Bytes;
use http::{Method, Request, Response};
use http_body::Body;
use std::sync::Arc;
use std::task::{Context, Poll};
use tower_service::Service;

/// The service produced by [`DeltaLayer`].
pub struct Delta<Inner, S, C, P> {
    pub(crate) inner: Inner,
    /// Shared: each request's future holds it, and one reference count is cheaper than
    /// cloning the store and cache handles (several each) per request.
    pub(crate) layer: Arc<DeltaLayer<S, C, P>>,
}

impl<Inner: Clone, S, C, P> Clone for Delta<Inner, S, C, P> {
    fn clone(&self) -> Self {
        Delta { inner: self.inner.clone(), layer: self.layer.clone() }
    }
}

impl<Inner: std::fmt::Debug, S, C, P: std::fmt::Debug> std::fmt::Debug for Delta<Inner, S, C, P> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Delta").field("inner", &self.inner).field("layer", &self.layer).finish()
    }
}

impl<Inner, S, C, P> Delta<Inner, S, C, P> {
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

impl<Inner, ReqBody, ResBody, S, C, P> Service<Request<ReqBody>> for Delta<Inner, S, C, P>
where
    Inner: Service<Request<ReqBody>, Response = Response<ResBody>>,
    Inner::Future: Send + 'static,
    Inner::Error: Send + 'static,
    ResBody: Body<Data = Bytes> + Send + 'static,
    ResBody::Error: Into<BoxError>,
    S: InstanceStore,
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
        // HEAD must carry the headers GET would (our ETag among them), which needs the body:
        // ask the inner service for GET and drop the body on the way out.
        if ctx.head {
            parts.method = Method::GET;
        }
        // RFC 9110 §13.1.3: with If-None-Match present, If-Modified-Since is ignored. Removing
        // it keeps an inner service that only checks dates (as static file servers do) from
        // answering 304 for content our tags say has changed.
        if parts.headers.contains_key(http::header::IF_NONE_MATCH) {
            parts.headers.remove(http::header::IF_MODIFIED_SINCE);
        }
        // Tags of ours in If-Match or If-Range mean nothing to the inner service, which sent
        // its own: those go back in.
        let config = &self.layer.config;
        if !config.trust_inner_etag
            && (parts.headers.contains_key(http::header::IF_MATCH)
                || parts.headers.contains_key(http::header::IF_RANGE))
        {
            config.inner_tags.restore(&mut parts.headers, &ctx.resource, config.limits);
        }
        // A range of the delta (`A-IM: vcdiff, range`) is this layer's to cut; passed on, it
        // would make an inner service that honours Range answer 206 with part of the instance.
        if ctx.range_im {
            parts.headers.remove(http::header::RANGE);
            parts.headers.remove(http::header::IF_RANGE);
        }
        let inner = self.inner.call(Request::from_parts(parts, body));
        let layer = self.layer.clone();
        ResponseFuture::new(async move {
            let response = inner.await?;
            Ok(respond(ctx, layer, response).await)
        })
    }
}
