//! A forwarding reverse proxy as a tower service, for putting the [`DeltaLayer`] in front of
//! an origin that is not written in Rust.
//!
//! [`Proxy`] sends every request to one upstream base URL over hyper-util's pooled HTTP/1.1
//! client, streaming the request body, and streams the upstream's response back. On the way it
//! does what RFC 9110 asks of a proxy: hop-by-hop fields (§7.6.1: `Connection`, `Keep-Alive`,
//! `Proxy-Connection`, `TE`, `Trailer`, `Transfer-Encoding`, `Upgrade` and every field named in
//! `Connection`) are dropped in both directions, and `Via: 1.1 tower-delta` (§7.6.3) is
//! appended in both. Requests also get `Forwarded` (RFC 7239) and `X-Forwarded-For`, `-Proto`
//! and `-Host`. `Host` is kept as the client sent it unless [`ProxyBuilder::rewrite_host`]
//! asks for the upstream's.
//!
//! Upstream faults are HTTP responses, never service errors: no connection → `502`, no response
//! head within the timeout of the request body's end → `504`, any other failure before the
//! head → `502`, a client upload silent past the read timeout → `408`. A body that breaks off
//! later, or stays silent past the read timeout, makes the [`ProxyBody`] fail, so the server
//! aborts the client connection instead of presenting a truncated body as complete. The
//! upstream's own statuses (5xx included) pass through.
//!
//! Wrapped in the [`DeltaLayer`], eligible responses are buffered and may become `226` deltas;
//! everything else (chunked, SSE, already-encoded, `no-transform`, large) streams through.
//!
//! ```
//! use http::{Request, StatusCode};
//! use tower::{ServiceBuilder, ServiceExt};
//! use tower_delta::delta::DeltaLayer;
//! use tower_delta::proxy::Proxy;
//!
//! # tokio::runtime::Runtime::new().unwrap().block_on(async {
//! // Nothing listens on port 9 of the loopback: the proxy answers 502 itself.
//! let proxy = Proxy::new("http://127.0.0.1:9")?;
//! let stats = proxy.stats();
//! let service = ServiceBuilder::new().layer(DeltaLayer::new()).service(proxy);
//! let request = Request::get("/feed.json").body(http_body_util::Empty::<bytes::Bytes>::new())?;
//! let response = service.oneshot(request).await?;
//! assert_eq!(response.status(), StatusCode::BAD_GATEWAY);
//! assert_eq!(stats.snapshot().connect_errors, 1);
//! # Ok::<(), Box<dyn std::error::Error + Send + Sync>>(())
//! # }).unwrap();
//! ```
//!
//! Trailers pass both ways (hyper sends the fields `Trailer` names, on chunked messages). A
//! request asking to switch protocols (`Connection: upgrade`, `Upgrade: websocket`, HTTP/1.1)
//! is forwarded with its `Upgrade`; when the upstream answers `101`, the proxy joins the two
//! connections and copies bytes both ways (the server must serve connections with
//! upgrades, as hyper-util's `serve_connection_with_upgrades` does).
//!
//! An `https://` upstream is reached over TLS (rustls, through hyper-rustls; TLS 1.2 and 1.3,
//! ALPN `http/1.1`), its certificate verified against the system's CA certificates or the ones
//! given to [`ProxyBuilder::trust`], for the host the URL names. The scheme is fixed by the URL:
//! an `https://` upstream is never reached in plain text.
//!
//! [`DeltaLayer`]: crate::delta::DeltaLayer

mod body;
mod forward;
mod headers;
mod stats;

pub use body::ProxyBody;
pub use stats::{LATENCY_BUCKETS, LatencySnapshot, ProxySnapshot, ProxyStats};

use crate::delta::BoxError;
use bytes::Bytes;
use http::uri::{Scheme, Uri};
use http::{Request, Response};
use http_body::Body;
use http_body_util::combinators::UnsyncBoxBody;
use hyper_rustls::{HttpsConnector, HttpsConnectorBuilder};
use hyper_util::client::legacy::Client;
use hyper_util::client::legacy::connect::HttpConnector;
use hyper_util::rt::{TokioExecutor, TokioTimer};
use rustls_pki_types::CertificateDer;
use std::convert::Infallible;
use std::future::Future;
use std::net::SocketAddr;
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::Duration;

/// Why an upstream URL cannot be proxied to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum ProxyError {
    /// The text is not a URI.
    #[error("the upstream is not a valid URI")]
    InvalidUri,
    /// The scheme is neither `http` nor `https`.
    #[error("the upstream must be an http:// or https:// URL")]
    UnsupportedScheme,
    /// The URI has no host.
    #[error("the upstream URL has no host")]
    MissingHost,
    /// The URI has a query, which has no meaning for a base URL.
    #[error("the upstream URL must not have a query")]
    HasQuery,
    /// The URI has user information (`user:password@`): it would be sent as part of `Host`
    /// and the readiness probe could not connect to it. Upstream credentials belong in a
    /// header the origin checks, not in the URL.
    #[error("the upstream URL must not have user information (user:password@)")]
    HasUserInfo,
    /// An `https://` upstream with no CA certificate to verify it against: none given to
    /// [`ProxyBuilder::trust`], and none found on the system.
    #[error(
        "no CA certificates to verify the https upstream against: install the system's (Debian: ca-certificates) or name the upstream's CA"
    )]
    NoCaCertificates,
    /// None of the certificates given to [`ProxyBuilder::trust`] is a usable CA certificate.
    #[error("none of the given CA certificates could be used")]
    BadCaCertificates,
    /// rustls refused its own configuration (no usable protocol version).
    #[error("the TLS client could not be configured")]
    Tls,
}

/// What went wrong with the upstream. Put in the extensions of the 502 and 504 responses the
/// proxy writes, and yielded by a [`ProxyBody`] that broke off.
///
/// ```
/// use tower_delta::proxy::UpstreamError;
///
/// assert_eq!(UpstreamError::Timeout.to_string(), "the upstream did not answer in time");
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum UpstreamError {
    /// No connection to the upstream could be made.
    #[error("could not connect to the upstream")]
    Connect,
    /// The upstream's response head did not arrive within the timeout.
    #[error("the upstream did not answer in time")]
    Timeout,
    /// The upstream's body broke off before its declared end.
    #[error("the upstream body broke off before its end")]
    Reset,
    /// The upstream's body sent nothing for longer than the read timeout.
    #[error("the upstream body stalled")]
    Stalled,
    /// The upstream failed otherwise before its response head (closed, malformed).
    #[error("the upstream failed before its response head")]
    Other,
}

impl UpstreamError {
    /// A short name for logs and metric labels.
    ///
    /// ```
    /// assert_eq!(tower_delta::proxy::UpstreamError::Connect.as_str(), "connect");
    /// ```
    pub fn as_str(self) -> &'static str {
        match self {
            UpstreamError::Connect => "connect",
            UpstreamError::Timeout => "timeout",
            UpstreamError::Reset => "reset",
            UpstreamError::Stalled => "stalled",
            UpstreamError::Other => "other",
        }
    }
}

/// The client's address, put in a request's extensions by the server so the proxy can report
/// it in `Forwarded` and `X-Forwarded-For`. Without it the proxy says `for=unknown`.
///
/// ```
/// use tower_delta::proxy::ClientAddr;
///
/// let mut request = http::Request::new(());
/// request.extensions_mut().insert(ClientAddr("192.0.2.7:50000".parse().unwrap()));
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ClientAddr(pub SocketAddr);

/// How long the upstream took to send its response head (or to fail), in the extensions of
/// every [`Proxy`] response.
///
/// ```
/// use std::time::Duration;
/// use tower_delta::proxy::UpstreamLatency;
///
/// let latency = UpstreamLatency(Duration::from_millis(12));
/// assert_eq!(latency.0.as_millis(), 12);
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UpstreamLatency(pub Duration);

type OutgoingBody = UnsyncBoxBody<Bytes, BoxError>;

pub(crate) struct Shared {
    client: Client<TimedConnect<HttpsConnector<HttpConnector>>, OutgoingBody>,
    /// `http` or `https`, as the URL spelt it.
    scheme: Scheme,
    /// `host[:port]` of the upstream, as the URL spelt it.
    upstream_host: String,
    /// The URL's path without its trailing slash: prefixed to every request path.
    base_path: String,
    timeout: Duration,
    read_timeout: Duration,
    rewrite_host: bool,
    stats: ProxyStats,
}

/// A tower service forwarding every request to one upstream; see the [module docs](self).
///
/// Cheap to clone: clones share the connection pool and the counters.
///
/// ```
/// use tower_delta::proxy::Proxy;
///
/// let proxy = Proxy::new("http://127.0.0.1:8080/app/")?;
/// # let _ = proxy;
/// # Ok::<(), tower_delta::proxy::ProxyError>(())
/// ```
#[derive(Clone)]
pub struct Proxy {
    shared: Arc<Shared>,
}

impl std::fmt::Debug for Proxy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Proxy")
            .field("upstream", &self.shared.upstream_host)
            .field("base_path", &self.shared.base_path)
            .field("timeout", &self.shared.timeout)
            .field("read_timeout", &self.shared.read_timeout)
            .field("rewrite_host", &self.shared.rewrite_host)
            .finish_non_exhaustive()
    }
}

impl Proxy {
    /// A proxy to `upstream` (an `http://` or `https://` URL, optionally with a base path)
    /// with the default settings: 30 s timeout, `Host` kept, the system's CA certificates.
    ///
    /// ```
    /// use tower_delta::proxy::{Proxy, ProxyError};
    ///
    /// assert!(Proxy::new("http://origin.internal:8080").is_ok());
    /// assert_eq!(Proxy::new("ftp://origin.internal").unwrap_err(), ProxyError::UnsupportedScheme);
    /// ```
    pub fn new(upstream: &str) -> Result<Proxy, ProxyError> {
        Proxy::builder(upstream)?.build()
    }

    /// A builder for a proxy to `upstream`, to change the defaults.
    ///
    /// ```
    /// use std::time::Duration;
    /// use tower_delta::proxy::Proxy;
    ///
    /// let proxy = Proxy::builder("http://127.0.0.1:3000")?
    ///     .timeout(Duration::from_secs(5))
    ///     .rewrite_host(true)
    ///     .build()?;
    /// # let _ = proxy;
    /// # Ok::<(), tower_delta::proxy::ProxyError>(())
    /// ```
    pub fn builder(upstream: &str) -> Result<ProxyBuilder, ProxyError> {
        let uri: Uri = upstream.parse().map_err(|_| ProxyError::InvalidUri)?;
        let scheme = match uri.scheme() {
            Some(s) if *s == Scheme::HTTP || *s == Scheme::HTTPS => s.clone(),
            _ => return Err(ProxyError::UnsupportedScheme),
        };
        let authority = uri.authority().filter(|a| !a.host().is_empty()).ok_or(ProxyError::MissingHost)?;
        if uri.query().is_some() {
            return Err(ProxyError::HasQuery);
        }
        if authority.as_str().contains('@') {
            return Err(ProxyError::HasUserInfo);
        }
        Ok(ProxyBuilder {
            scheme,
            trusted: None,
            upstream_host: authority.as_str().to_owned(),
            base_path: uri.path().trim_end_matches('/').to_owned(),
            timeout: Duration::from_secs(30),
            read_timeout: Duration::from_secs(60),
            rewrite_host: false,
        })
    }

    /// Counters of the proxy's upstream traffic.
    ///
    /// ```
    /// let proxy = tower_delta::proxy::Proxy::new("http://127.0.0.1:8080")?;
    /// assert_eq!(proxy.stats().snapshot().forwarded, 0);
    /// # Ok::<(), tower_delta::proxy::ProxyError>(())
    /// ```
    pub fn stats(&self) -> ProxyStats {
        self.shared.stats.clone()
    }

    /// `host[:port]` of the upstream, for a readiness probe.
    ///
    /// ```
    /// let proxy = tower_delta::proxy::Proxy::new("http://127.0.0.1:8080/app")?;
    /// assert_eq!(proxy.upstream_authority(), "127.0.0.1:8080");
    /// # Ok::<(), tower_delta::proxy::ProxyError>(())
    /// ```
    pub fn upstream_authority(&self) -> &str {
        &self.shared.upstream_host
    }

    /// `host:port` of the upstream, with the scheme's default port when the URL names none:
    /// what a readiness probe connects to.
    ///
    /// ```
    /// let proxy = tower_delta::proxy::Proxy::new("http://origin.internal/app")?;
    /// assert_eq!(proxy.upstream_address(), "origin.internal:80");
    /// # Ok::<(), tower_delta::proxy::ProxyError>(())
    /// ```
    pub fn upstream_address(&self) -> String {
        let authority = &self.shared.upstream_host;
        // The port is after the last ':' outside an IPv6 literal's brackets.
        let has_port = authority.rsplit_once(':').is_some_and(|(_, port)| !port.contains(']'));
        match has_port {
            true => authority.clone(),
            false if self.shared.scheme == Scheme::HTTPS => format!("{authority}:443"),
            false => format!("{authority}:80"),
        }
    }
}

/// Builder of [`Proxy`], from [`Proxy::builder`].
///
/// ```
/// use std::time::Duration;
///
/// let builder = tower_delta::proxy::Proxy::builder("http://127.0.0.1:3000")?;
/// let proxy = builder.timeout(Duration::from_millis(1500)).build();
/// # let _ = proxy;
/// # Ok::<(), tower_delta::proxy::ProxyError>(())
/// ```
#[derive(Debug, Clone)]
pub struct ProxyBuilder {
    scheme: Scheme,
    /// CA certificates for an https upstream, instead of the system's.
    trusted: Option<Vec<CertificateDer<'static>>>,
    upstream_host: String,
    base_path: String,
    timeout: Duration,
    read_timeout: Duration,
    rewrite_host: bool,
}

impl ProxyBuilder {
    /// How long the upstream may take to accept the connection (TCP, then TLS), and to send its response head
    /// once the request body has been sent (default 30 s); then the client gets `504`. Bodies
    /// have [`read_timeout`](Self::read_timeout).
    ///
    /// ```
    /// use std::time::Duration;
    ///
    /// let proxy = tower_delta::proxy::Proxy::builder("http://127.0.0.1:3000")?.timeout(Duration::from_secs(2)).build()?;
    /// # let _ = proxy;
    /// # Ok::<(), tower_delta::proxy::ProxyError>(())
    /// ```
    pub fn timeout(mut self, timeout: Duration) -> Self {
        self.timeout = timeout;
        self
    }

    /// How long the upstream's response body may send nothing (default 60 s, nginx's
    /// `proxy_read_timeout`); then it is cut off, as a body that broke off is, and the client
    /// sees the response end early. A stream that idles longer between events (a quiet SSE
    /// feed without keep-alive comments) needs a longer one. The client's request body gets
    /// the same limit: one that stalls is answered `408`.
    /// [`timeout`](Self::timeout) counts from the end of the request body, so a long upload
    /// is not taken for a slow upstream.
    ///
    /// ```
    /// use std::time::Duration;
    ///
    /// let proxy =
    ///     tower_delta::proxy::Proxy::builder("http://127.0.0.1:3000")?.read_timeout(Duration::from_secs(300)).build()?;
    /// # let _ = proxy;
    /// # Ok::<(), tower_delta::proxy::ProxyError>(())
    /// ```
    pub fn read_timeout(mut self, timeout: Duration) -> Self {
        self.read_timeout = timeout;
        self
    }

    /// Send the upstream's `host[:port]` as `Host` instead of the client's (default false).
    /// For upstreams that serve one virtual host under a name clients do not use.
    ///
    /// ```
    /// let proxy = tower_delta::proxy::Proxy::builder("http://127.0.0.1:3000")?.rewrite_host(true).build()?;
    /// # let _ = proxy;
    /// # Ok::<(), tower_delta::proxy::ProxyError>(())
    /// ```
    pub fn rewrite_host(mut self, rewrite: bool) -> Self {
        self.rewrite_host = rewrite;
        self
    }

    /// Verify an `https://` upstream against these CA certificates (DER) instead of the
    /// system's: for an origin with a private CA, or a self-signed certificate (which is its
    /// own CA). Without it the system's CA certificates are used (Debian: `ca-certificates`).
    ///
    /// ```
    /// use rustls_pki_types::CertificateDer;
    ///
    /// let ca = rcgen::generate_simple_self_signed(vec!["origin.internal".to_owned()])?.cert;
    /// let proxy = tower_delta::proxy::Proxy::builder("https://origin.internal:8443")?
    ///     .trust([CertificateDer::from(ca.der().to_vec())])
    ///     .build()?;
    /// # let _ = proxy;
    /// # Ok::<(), Box<dyn std::error::Error>>(())
    /// ```
    pub fn trust(mut self, certificates: impl IntoIterator<Item = CertificateDer<'static>>) -> Self {
        self.trusted = Some(certificates.into_iter().collect());
        self
    }

    /// The proxy. Needs no runtime; its requests need tokio's. Fails only for an `https://`
    /// upstream without a CA certificate to verify it against.
    ///
    /// ```
    /// let proxy = tower_delta::proxy::Proxy::builder("http://127.0.0.1:3000")?.build()?;
    /// # let _ = proxy;
    /// # Ok::<(), tower_delta::proxy::ProxyError>(())
    /// ```
    pub fn build(self) -> Result<Proxy, ProxyError> {
        let https = self.scheme == Scheme::HTTPS;
        let mut http = HttpConnector::new();
        http.set_nodelay(true);
        http.set_connect_timeout(Some(self.timeout));
        // The TLS connector below takes https URIs; the plain connector must let them pass.
        http.enforce_http(false);
        let roots = match (https, self.trusted) {
            (false, _) => rustls::RootCertStore::empty(),
            (true, Some(certificates)) => {
                let mut roots = rustls::RootCertStore::empty();
                let (added, _) = roots.add_parsable_certificates(certificates);
                if added == 0 {
                    return Err(ProxyError::BadCaCertificates);
                }
                roots
            }
            (true, None) => system_roots()?,
        };
        // Named, not the process default (which other crates' rustls features would decide).
        // rustls 0.23.48 deprecates ring for lacking post-quantum key exchange; aws-lc-rs has
        // it but needs cmake and a C toolchain to build, as `serve`'s TLS notes too.
        #[allow(deprecated)]
        let provider = Arc::new(rustls::crypto::ring::default_provider());
        let tls = rustls::ClientConfig::builder_with_provider(provider)
            .with_safe_default_protocol_versions()
            .map_err(|_| ProxyError::Tls)?
            .with_root_certificates(roots)
            .with_no_client_auth();
        let connector = HttpsConnectorBuilder::new().with_tls_config(tls);
        // An https upstream only ever over TLS; the client never sees another scheme anyway,
        // since every upstream URI is built from the configured one.
        let connector = match https {
            true => connector.https_only(),
            false => connector.https_or_http(),
        };
        let connector = TimedConnect { inner: connector.enable_http1().wrap_connector(http), limit: self.timeout };
        let client = Client::builder(TokioExecutor::new())
            .pool_timer(TokioTimer::new())
            .pool_idle_timeout(Duration::from_secs(60))
            .build(connector);
        Ok(Proxy {
            shared: Arc::new(Shared {
                client,
                scheme: self.scheme,
                upstream_host: self.upstream_host,
                base_path: self.base_path,
                timeout: self.timeout,
                read_timeout: self.read_timeout,
                rewrite_host: self.rewrite_host,
                stats: ProxyStats::default(),
            }),
        })
    }
}

/// A connector whose whole connection set-up (TCP, then TLS) has the proxy's timeout: the
/// TCP connector's own covers only the connect, and an upstream that accepts but never
/// finishes its handshake would otherwise hold the request forever.
#[derive(Clone)]
pub(crate) struct TimedConnect<C> {
    inner: C,
    limit: Duration,
}

impl<C> tower_service::Service<Uri> for TimedConnect<C>
where
    C: tower_service::Service<Uri>,
    C::Future: Send + 'static,
    C::Error: Into<Box<dyn std::error::Error + Send + Sync>>,
{
    type Response = C::Response;
    type Error = Box<dyn std::error::Error + Send + Sync>;
    type Future = std::pin::Pin<Box<dyn std::future::Future<Output = Result<C::Response, Self::Error>> + Send>>;

    fn poll_ready(&mut self, cx: &mut std::task::Context<'_>) -> std::task::Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx).map_err(Into::into)
    }

    fn call(&mut self, uri: Uri) -> Self::Future {
        let connecting = self.inner.call(uri);
        let limit = self.limit;
        Box::pin(async move {
            match tokio::time::timeout(limit, connecting).await {
                Ok(result) => result.map_err(Into::into),
                Err(_) => {
                    Err(std::io::Error::new(std::io::ErrorKind::TimedOut, "upstream connection set-up timed out")
                        .into())
                }
            }
        })
    }
}

/// The system's CA certificates (rustls-native-certs: on Linux the `SSL_CERT_FILE` /
/// `SSL_CERT_DIR` files or the distribution's bundle).
fn system_roots() -> Result<rustls::RootCertStore, ProxyError> {
    let found = rustls_native_certs::load_native_certs();
    let mut roots = rustls::RootCertStore::empty();
    roots.add_parsable_certificates(found.certs);
    match roots.is_empty() {
        true => Err(ProxyError::NoCaCertificates),
        false => Ok(roots),
    }
}

/// Future of [`Proxy`] responses.
///
/// Boxed: it awaits the pooled client, whose future type is not nameable.
pub struct ResponseFuture {
    inner: Pin<Box<dyn Future<Output = Result<Response<ProxyBody>, Infallible>> + Send>>,
}

impl std::fmt::Debug for ResponseFuture {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ResponseFuture").finish_non_exhaustive()
    }
}

impl Future for ResponseFuture {
    type Output = Result<Response<ProxyBody>, Infallible>;

    fn poll(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Self::Output> {
        self.inner.as_mut().poll(cx)
    }
}

impl<B> tower_service::Service<Request<B>> for Proxy
where
    B: Body<Data = Bytes> + Send + 'static,
    B::Error: Into<BoxError>,
{
    type Response = Response<ProxyBody>;
    type Error = Infallible;
    type Future = ResponseFuture;

    /// Always ready: the pool opens connections on demand, and a full upstream shows as a
    /// timeout (504), not as back-pressure on the server.
    fn poll_ready(&mut self, _cx: &mut Context<'_>) -> Poll<Result<(), Infallible>> {
        Poll::Ready(Ok(()))
    }

    fn call(&mut self, request: Request<B>) -> ResponseFuture {
        let shared = self.shared.clone();
        ResponseFuture { inner: Box::pin(async move { Ok(forward::forward(&shared, request).await) }) }
    }
}

#[cfg(test)]
mod tests {
    use super::{Proxy, ProxyError};

    #[test]
    fn upstream_urls_that_cannot_be_a_base_are_refused() {
        let refused = |url: &str| Proxy::builder(url).err();
        assert_eq!(refused("ftp://origin/"), Some(ProxyError::UnsupportedScheme));
        assert_eq!(refused("http://origin/?a=1"), Some(ProxyError::HasQuery));
        assert_eq!(refused("http://user:secret@origin:8000/"), Some(ProxyError::HasUserInfo));
        assert_eq!(refused("http://user@origin/"), Some(ProxyError::HasUserInfo));
        assert_eq!(refused("http://origin:8000/app"), None);
    }
}
