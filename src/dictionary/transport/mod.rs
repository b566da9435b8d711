//! RFC 9842 negotiation as a tower middleware: [`DictionaryLayer`].
//!
//! ```
//! use bytes::Bytes;
//! use http::{Request, Response};
//! use http_body_util::{BodyExt, Full};
//! use tower::{Service, ServiceBuilder, ServiceExt};
//! use tower_delta::dictionary::{DictionaryHash, DictionaryLayer, SecureTransport, UseAsDictionary, decode_dcz};
//!
//! # tokio::runtime::Runtime::new().unwrap().block_on(async {
//! let lod = |n: usize| b"<Coordinate point='0 0 0 1 0 0 0 1 0'/>".repeat(n);
//! let layer = DictionaryLayer::new().use_as_dictionary(|_req: &http::request::Parts| {
//!     Some(UseAsDictionary::new("/lod/*"))
//! });
//! let mut svc = ServiceBuilder::new().layer(layer).service_fn(move |req: Request<()>| {
//!     let n = if req.uri().path() == "/lod/1" { 40 } else { 50 };
//!     async move { Ok::<_, std::convert::Infallible>(Response::new(Full::new(Bytes::from(lod(n))))) }
//! });
//!
//! // The first LOD is announced as a dictionary for /lod/*.
//! let first = svc.ready().await?.call(Request::get("/lod/1").body(())?).await?;
//! assert_eq!(first.headers()["use-as-dictionary"], r#"match="/lod/*""#);
//!
//! // Over TLS, the browser names it when fetching the next LOD, and gets dcz.
//! let mut next = Request::get("/lod/2")
//!     .header("accept-encoding", "gzip, br, zstd, dcb, dcz")
//!     .header("available-dictionary", DictionaryHash::of(&lod(40)).to_header_value())
//!     .body(())?;
//! next.extensions_mut().insert(SecureTransport);
//! let second = svc.ready().await?.call(next).await?;
//! assert_eq!(second.headers()["content-encoding"], "dcz");
//! assert_eq!(second.headers()["vary"], "accept-encoding, available-dictionary");
//! let body = second.into_body().collect().await?.to_bytes();
//! assert_eq!(decode_dcz(&lod(40), &body, 1 << 20)?, lod(50));
//! # Ok::<(), Box<dyn std::error::Error + Send + Sync>>(())
//! # }).unwrap();
//! ```

mod cors;
mod future;
mod layer;
mod plain;
mod secure;
mod service;
mod stats;

pub use future::ResponseFuture;
pub use layer::{
    DEFAULT_PREPARED_CACHE_BYTES, DictionaryLayer, PREPARED_DCB_QUALITY, PREPARED_DCZ_LEVEL, PreparedSizes,
};
pub use secure::{SecureContext, SecureTransport};
pub use service::DictionaryCompression;
pub use stats::{DictionarySnapshot, DictionaryStats};

/// The two content codings of RFC 9842.
///
/// ```
/// use tower_delta::dictionary::DictionaryCoding;
///
/// assert_eq!(DictionaryCoding::Dcz.as_str(), "dcz");
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum DictionaryCoding {
    /// zstd with the dictionary as raw content (§5).
    Dcz,
    /// Brotli with the dictionary as a custom dictionary (§4).
    Dcb,
}

impl DictionaryCoding {
    /// The token, as `Accept-Encoding` and `Content-Encoding` spell it.
    pub fn as_str(self) -> &'static str {
        match self {
            DictionaryCoding::Dcz => "dcz",
            DictionaryCoding::Dcb => "dcb",
        }
    }

    pub(crate) fn other(self) -> Self {
        match self {
            DictionaryCoding::Dcz => DictionaryCoding::Dcb,
            DictionaryCoding::Dcb => DictionaryCoding::Dcz,
        }
    }
}
