//! RFC 3229 delta encoding as a tower middleware.
//!
//! [`DeltaLayer`] wraps any service returning `http::Response<B>`. Eligible GET responses
//! (status 200, known length under the cap, no content-coding, no `Content-Range`, no
//! `no-transform`, and the [`Predicate`]) are buffered, given a strong `ETag` (SHA-256 of the
//! bytes) and kept in an [`InstanceStore`](crate::store::InstanceStore). When a later request
//! sends `A-IM: vcdiff` and `If-None-Match` naming a kept instance of the same resource, the
//! layer answers `226 IM Used` with a VCDIFF delta against it (`IM`, `Delta-Base`,
//! `Cache-Control: no-store, im`), computed once per transition and cached. A request whose
//! `If-None-Match` matches the current instance gets `304 Not Modified`. Everything else
//! streams through untouched.
//!
//! ```
//! use bytes::Bytes;
//! use http::{Request, Response};
//! use http_body_util::{BodyExt, Full};
//! use tower::{Service, ServiceBuilder, ServiceExt};
//! use tower_delta::delta::DeltaLayer;
//!
//! # tokio::runtime::Runtime::new().unwrap().block_on(async {
//! let version = std::sync::Arc::new(std::sync::Mutex::new(b"coordIndex=\"0 1 2 -1\"".repeat(20)));
//! let v = version.clone();
//! let mut svc = ServiceBuilder::new().layer(DeltaLayer::new()).service_fn(move |_req: Request<()>| {
//!     let body = v.lock().unwrap().clone();
//!     async move { Ok::<_, std::convert::Infallible>(Response::new(Full::new(Bytes::from(body)))) }
//! });
//!
//! let first = svc.ready().await?.call(Request::get("/model").body(())?).await?;
//! let etag = first.headers()["etag"].clone();
//!
//! version.lock().unwrap().extend_from_slice(b" 2 3 0 -1");
//! let req = Request::get("/model").header("a-im", "vcdiff").header("if-none-match", etag).body(())?;
//! let second = svc.ready().await?.call(req).await?;
//! assert_eq!(second.status().as_u16(), 226);
//! assert_eq!(second.headers()["im"], "vcdiff");
//! let delta = second.into_body().collect().await?.to_bytes();
//! let old = b"coordIndex=\"0 1 2 -1\"".repeat(20);
//! assert_eq!(tower_delta::vcdiff::decode(&old, &delta)?, version.lock().unwrap().as_slice());
//! # Ok::<(), Box<dyn std::error::Error + Send + Sync>>(())
//! # }).unwrap();
//! ```

pub(crate) mod body;
mod future;
mod layer;
mod predicate;
mod service;
mod stats;
mod validators;

pub use body::{BoxError, DeltaBody};
pub use future::{NotABase, ResponseFuture};
pub use layer::DeltaLayer;
pub use predicate::{DefaultPredicate, Predicate};
pub use service::Delta;
pub use stats::{DeltaStats, StatsSnapshot};
