//! HTTPS for `tower-delta serve`: rustls on the ring provider, ALPN `h2` and `http/1.1`.
//!
//! Browsers use RFC 9842 dictionaries only in a secure context, which for any name but
//! `localhost` means TLS. The certificate comes from PEM files or is generated at start-up
//! (`--tls-self-signed`); either way the server prints the SHA-256 of its SubjectPublicKeyInfo,
//! which Chromium's `--ignore-certificate-errors-spki-list` takes to trust it. Every request read
//! over TLS carries [`SecureTransport`], the marker the dictionary layer trusts.

use std::path::{Path, PathBuf};
use std::pin::pin;
use std::sync::Arc;
use std::time::Duration;

use axum::Router;
use base64::Engine as _;
use clap::Args;
use http::Request;
use hyper::body::Incoming;
use hyper_util::rt::{TokioExecutor, TokioIo};
use hyper_util::server::conn::auto;
use hyper_util::server::graceful::GracefulShutdown;
use rustls::ServerConfig;
use rustls_pki_types::pem::{self, PemObject};
use rustls_pki_types::{CertificateDer, PrivateKeyDer, PrivatePkcs8KeyDer};
use sha2::{Digest, Sha256};
use tokio::net::TcpListener;
use tokio_rustls::TlsAcceptor;
use tower_delta::dictionary::SecureTransport;
use tower_service::Service;

use super::signal::shutdown_signal;

/// The names a `--tls-self-signed` certificate is valid for: what a browser on the same machine
/// types.
const SELF_SIGNED_NAMES: [&str; 3] = ["localhost", "127.0.0.1", "::1"];

/// The TLS flags of `serve`; without any of them it speaks plain HTTP.
#[derive(Debug, Args)]
pub(crate) struct TlsArgs {
    /// Serve HTTPS with the certificate chain in this PEM file (leaf first). Needs --tls-key.
    #[arg(long, env = "TOWER_DELTA_TLS_CERT", value_name = "FILE", requires = "tls_key")]
    tls_cert: Option<PathBuf>,
    /// The private key of --tls-cert, a PEM file: PKCS#8, PKCS#1 (RSA) or SEC1 (EC).
    #[arg(long, env = "TOWER_DELTA_TLS_KEY", value_name = "FILE", requires = "tls_cert")]
    tls_key: Option<PathBuf>,
    /// Serve HTTPS with a certificate for localhost, 127.0.0.1 and ::1 generated at start-up
    /// and kept in memory only. Its SPKI hash is printed for Chromium's
    /// --ignore-certificate-errors-spki-list.
    #[arg(long, conflicts_with_all = ["tls_cert", "tls_key"])]
    tls_self_signed: bool,
    /// Seconds a client gets to complete the TLS handshake before its connection is closed, so
    /// idle connections cannot pile up.
    #[arg(long, value_name = "SECONDS", default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..))]
    tls_handshake_timeout: u64,
}

impl TlsArgs {
    /// The TLS set-up the flags ask for, or `None` for plain HTTP.
    pub(crate) fn load(&self) -> Result<Option<Tls>, TlsError> {
        let (config, spki_sha256) = match (&self.tls_cert, &self.tls_key) {
            (Some(cert), Some(key)) => from_pem_files(cert, key)?,
            _ if self.tls_self_signed => self_signed()?,
            // clap's `requires` rules out one of the two files alone.
            _ => return Ok(None),
        };
        let handshake_timeout = Duration::from_secs(self.tls_handshake_timeout);
        Ok(Some(Tls { config, spki_sha256, handshake_timeout }))
    }
}

/// Why the TLS configuration could not be set up.
#[derive(Debug, thiserror::Error)]
pub(crate) enum TlsError {
    /// A certificate or key file is unreadable or does not hold what it should.
    #[error("{flag} {}: {reason}", path.display())]
    File { flag: &'static str, path: PathBuf, reason: String },
    /// rustls refused the certificate and key together: they do not match, or the key type is
    /// not supported.
    #[error("--tls-cert {} with --tls-key {}: {reason}", cert.display(), key.display())]
    Pair { cert: PathBuf, key: PathBuf, reason: String },
    /// Generating or installing the self-signed certificate failed.
    #[error("--tls-self-signed: {0}")]
    SelfSigned(String),
}

/// A server configuration and what the start-up lines tell about it.
#[derive(Debug)]
pub(crate) struct Tls {
    config: Arc<ServerConfig>,
    spki_sha256: String,
    handshake_timeout: Duration,
}

impl Tls {
    /// Base64 of the SHA-256 of the leaf certificate's SubjectPublicKeyInfo: the form Chromium's
    /// `--ignore-certificate-errors-spki-list` and curl's `--pinnedpubkey sha256//` take.
    pub(crate) fn spki_sha256(&self) -> &str {
        &self.spki_sha256
    }
}

/// A server configuration and its leaf's SPKI hash.
type Loaded = (Arc<ServerConfig>, String);

fn from_pem_files(cert_path: &Path, key_path: &Path) -> Result<Loaded, TlsError> {
    let file_error = |flag, path: &Path, reason: String| TlsError::File { flag, path: path.to_owned(), reason };
    let read = |flag, path: &Path| std::fs::read(path).map_err(|e| file_error(flag, path, e.to_string()));

    let cert_pem = read("--tls-cert", cert_path)?;
    let chain = CertificateDer::pem_slice_iter(&cert_pem)
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| file_error("--tls-cert", cert_path, pem_reason(e, "CERTIFICATE")))?;
    if chain.is_empty() {
        return Err(file_error("--tls-cert", cert_path, "no PEM CERTIFICATE section found".into()));
    }
    let spki_sha256 = spki_sha256(&chain[0])
        .map_err(|e| file_error("--tls-cert", cert_path, format!("the first certificate is not X.509: {e}")))?;

    let key_pem = read("--tls-key", key_path)?;
    let key = PrivateKeyDer::from_pem_slice(&key_pem).map_err(|e| {
        file_error("--tls-key", key_path, pem_reason(e, "PRIVATE KEY, RSA PRIVATE KEY or EC PRIVATE KEY"))
    })?;

    let config = server_config(chain, key).map_err(|error| TlsError::Pair {
        cert: cert_path.to_owned(),
        key: key_path.to_owned(),
        reason: match error {
            rustls::Error::InconsistentKeys(rustls::InconsistentKeys::KeyMismatch) => {
                "the key is not the certificate's: their public keys differ".to_owned()
            }
            other => other.to_string(),
        },
    })?;
    Ok((config, spki_sha256))
}

fn self_signed() -> Result<Loaded, TlsError> {
    let failed = |e: &dyn std::fmt::Display| TlsError::SelfSigned(e.to_string());
    let mut params =
        rcgen::CertificateParams::new(SELF_SIGNED_NAMES.map(String::from).to_vec()).map_err(|e| failed(&e))?;
    params.distinguished_name.push(rcgen::DnType::CommonName, "tower-delta serve (self-signed)");
    let key_pair = rcgen::KeyPair::generate().map_err(|e| failed(&e))?;
    let cert = params.self_signed(&key_pair).map_err(|e| failed(&e))?;
    let cert = cert.der().clone();
    let spki_sha256 = spki_sha256(&cert).map_err(|e| failed(&e))?;
    let key = PrivateKeyDer::Pkcs8(PrivatePkcs8KeyDer::from(key_pair.serialize_der()));
    let config = server_config(vec![cert], key).map_err(|e| failed(&e))?;
    Ok((config, spki_sha256))
}

/// What a PEM error means to someone who passed the wrong file.
fn pem_reason(error: pem::Error, wanted: &str) -> String {
    match error {
        pem::Error::NoItemsFound => format!("no PEM {wanted} section found"),
        other => format!("not valid PEM: {other}"),
    }
}

fn spki_sha256(cert: &CertificateDer<'_>) -> Result<String, webpki::Error> {
    let parsed = webpki::EndEntityCert::try_from(cert)?;
    let digest = Sha256::digest(parsed.subject_public_key_info().as_ref());
    Ok(base64::engine::general_purpose::STANDARD.encode(digest))
}

fn server_config(
    chain: Vec<CertificateDer<'static>>,
    key: PrivateKeyDer<'static>,
) -> Result<Arc<ServerConfig>, rustls::Error> {
    // The provider is named rather than taken from the process default, which would depend on
    // which rustls features other crates in the build switch on. rustls 0.23.48 deprecates ring
    // for lacking post-quantum key exchange; aws-lc-rs has it but builds C with cmake, and the
    // classical groups (X25519, P-256, P-384) are what this loopback-and-LAN server needs.
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    let mut config = ServerConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()?
        .with_no_client_auth()
        .with_single_cert(chain, key)?;
    config.alpn_protocols = vec![b"h2".to_vec(), b"http/1.1".to_vec()];
    Ok(Arc::new(config))
}

/// Serves `app` over TLS on `listener` until SIGTERM or ctrl-c, then lets in-flight requests
/// finish for up to `grace`.
pub(crate) async fn serve(listener: TcpListener, tls: Tls, app: Router, limits: Limits) {
    serve_until(listener, Some(tls), app, limits, shutdown_signal()).await;
}

/// The time limits of a connection.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Limits {
    /// What in-flight requests get after the shutdown signal.
    pub(crate) grace: Duration,
    /// What a client gets to send a request's head (line and headers).
    pub(crate) header: Duration,
    /// Connections served at once; the next is accepted when one closes.
    pub(crate) connections: usize,
}

/// As [`serve`], over plain TCP. Not `axum::serve`: that sets hyper no timer, and without one
/// hyper drops its limit on reading a request head.
pub(crate) async fn serve_plain(listener: TcpListener, app: Router, limits: Limits) {
    serve_until(listener, None, app, limits, shutdown_signal()).await;
}

/// [`serve`] (or [`serve_plain`] without `tls`) until `signal` resolves.
async fn serve_until(
    listener: TcpListener,
    tls: Option<Tls>,
    app: Router,
    limits: Limits,
    signal: impl Future<Output = ()>,
) {
    let Limits { grace, header, connections } = limits;
    let open = Arc::new(tokio::sync::Semaphore::new(connections));
    let tls = tls.map(|tls| (TlsAcceptor::from(tls.config), tls.handshake_timeout));
    let mut server = auto::Builder::new(TokioExecutor::new());
    // Without a timer hyper drops its 30 s limit on reading a request head, and a client that
    // sends half a request line would hold its connection for ever.
    server.http1().timer(hyper_util::rt::TokioTimer::new()).header_read_timeout(header);
    // An HTTP/2 connection whose peer went away answers no ping: closed after 50 s.
    server
        .http2()
        .timer(hyper_util::rt::TokioTimer::new())
        .keep_alive_interval(Duration::from_secs(30))
        .keep_alive_timeout(Duration::from_secs(20));
    let graceful = GracefulShutdown::new();
    // Handshakes still under way when shutdown starts are dropped at once rather than waited
    // for: they have no request in flight yet.
    let (stopping, stop) = tokio::sync::watch::channel(false);
    let mut signal = pin!(signal);
    loop {
        // At the connection limit nothing more is accepted: new clients wait in the kernel's
        // backlog, and no task or buffer is made for them.
        let permit = tokio::select! {
            permit = open.clone().acquire_owned() => match permit {
                Ok(permit) => permit,
                Err(_) => break,
            },
            () = signal.as_mut() => break,
        };
        tokio::select! {
            accepted = listener.accept() => {
                let (stream, peer) = match accepted {
                    Ok(accepted) => accepted,
                    Err(error) => {
                        // Running out of file descriptors is transient; retrying at once would spin.
                        tracing::warn!(%error, "accept failed; retrying in 100ms");
                        tokio::time::sleep(Duration::from_millis(100)).await;
                        continue;
                    }
                };
                let _ = stream.set_nodelay(true);
                let tls = tls.clone();
                let server = server.clone();
                let app = app.clone();
                // Taken before the handshake: a handshake that completes just as shutdown starts
                // still gets its connection closed gracefully.
                let watcher = graceful.watcher();
                let mut stop = stop.clone();
                tokio::spawn(async move {
                    let _permit = permit;
                    let Some((acceptor, handshake_timeout)) = tls else {
                        let connection = server.serve_connection(TokioIo::new(stream), service(app, false));
                        if let Err(error) = watcher.watch(connection).await {
                            tracing::debug!(%peer, %error, "connection ended with an error");
                        }
                        return;
                    };
                    let handshake = tokio::time::timeout(handshake_timeout, acceptor.accept(stream));
                    let stream = tokio::select! {
                        result = handshake => match result {
                            Ok(Ok(stream)) => stream,
                            Ok(Err(error)) => {
                                tracing::debug!(%peer, %error, "TLS handshake failed");
                                return;
                            }
                            Err(_) => {
                                tracing::debug!(%peer, "TLS handshake timed out");
                                return;
                            }
                        },
                        _ = stop.wait_for(|stopping| *stopping) => return,
                    };
                    let connection = server.serve_connection(TokioIo::new(stream), service(app, true));
                    if let Err(error) = watcher.watch(connection).await {
                        tracing::debug!(%peer, %error, "connection ended with an error");
                    }
                });
            }
            () = signal.as_mut() => break,
        }
    }
    // Stop accepting first, then drain.
    drop(listener);
    let _ = stopping.send(true);
    tracing::info!("shutting down: draining in-flight requests (a second signal stops at once)");
    tokio::select! {
        () = graceful.shutdown() => {}
        () = tokio::time::sleep(grace) => {
            tracing::warn!("in-flight requests still running after {}s; exiting", grace.as_secs());
        }
        // An operator who pressed ctrl-c twice does not want to wait out a long grace period.
        () = shutdown_signal() => {
            tracing::warn!("second shutdown signal: exiting without waiting for in-flight requests");
        }
    }
}

/// `app` as a hyper service; over TLS, every request is marked [`SecureTransport`].
fn service(
    app: Router,
    secure: bool,
) -> impl hyper::service::Service<
    Request<Incoming>,
    Response = axum::response::Response,
    Error = std::convert::Infallible,
    Future = impl Future<Output = Result<axum::response::Response, std::convert::Infallible>> + Send,
> + Clone {
    hyper::service::service_fn(move |mut request: Request<Incoming>| {
        if secure {
            request.extensions_mut().insert(SecureTransport);
        }
        let mut app = app.clone();
        async move {
            std::future::poll_fn(|cx| Service::<Request<Incoming>>::poll_ready(&mut app, cx)).await?;
            app.call(request).await
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::routing::get;
    use http_body_util::{BodyExt, Empty};
    use std::net::SocketAddr;

    /// A GET of `/` over TLS offering one ALPN protocol: the protocol the server picked, the
    /// HTTP version the response came in, and its body.
    async fn get_over_tls(
        addr: SocketAddr,
        trusted: CertificateDer<'static>,
        alpn: &[u8],
    ) -> (Vec<u8>, http::Version, String) {
        let mut roots = rustls::RootCertStore::empty();
        roots.add(trusted).unwrap();
        #[allow(deprecated)]
        let provider = Arc::new(rustls::crypto::ring::default_provider());
        let mut config = rustls::ClientConfig::builder_with_provider(provider)
            .with_safe_default_protocol_versions()
            .unwrap()
            .with_root_certificates(roots)
            .with_no_client_auth();
        config.alpn_protocols = vec![alpn.to_vec()];
        let tcp = tokio::net::TcpStream::connect(addr).await.unwrap();
        let name = rustls_pki_types::ServerName::try_from("localhost").unwrap();
        let stream = tokio_rustls::TlsConnector::from(Arc::new(config)).connect(name, tcp).await.unwrap();
        let negotiated = stream.get_ref().1.alpn_protocol().unwrap_or_default().to_vec();
        let io = TokioIo::new(stream);
        let request = || Request::get("https://localhost/").body(Empty::<bytes::Bytes>::new()).unwrap();
        let response = if negotiated == b"h2" {
            let (mut sender, connection) =
                hyper::client::conn::http2::handshake(TokioExecutor::new(), io).await.unwrap();
            tokio::spawn(connection);
            sender.send_request(request()).await.unwrap()
        } else {
            let (mut sender, connection) = hyper::client::conn::http1::handshake(io).await.unwrap();
            tokio::spawn(connection);
            let mut request = request();
            request.headers_mut().insert(http::header::HOST, http::HeaderValue::from_static("localhost"));
            *request.uri_mut() = "/".parse().unwrap();
            sender.send_request(request).await.unwrap()
        };
        let version = response.version();
        let body = response.into_body().collect().await.unwrap().to_bytes();
        (negotiated, version, String::from_utf8(body.to_vec()).unwrap())
    }

    #[tokio::test]
    async fn every_request_read_over_tls_carries_secure_transport_over_http1_and_h2() {
        let key = rcgen::KeyPair::generate().unwrap();
        let cert = rcgen::CertificateParams::new(vec!["localhost".to_owned()]).unwrap().self_signed(&key).unwrap();
        let key_der = PrivateKeyDer::Pkcs8(PrivatePkcs8KeyDer::from(key.serialize_der()));
        let config = server_config(vec![cert.der().clone()], key_der).unwrap();
        let tls = Tls { config, spki_sha256: String::new(), handshake_timeout: Duration::from_secs(5) };
        let app = Router::new().route(
            "/",
            get(|request: axum::extract::Request| async move {
                if request.extensions().get::<SecureTransport>().is_some() { "secure" } else { "plain" }
            }),
        );
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let server = tokio::spawn(serve_until(
            listener,
            Some(tls),
            app,
            Limits { grace: Duration::from_secs(5), header: Duration::from_secs(30), connections: 64 },
            async move {
                let _ = stopped.await;
            },
        ));

        let (alpn, version, body) = get_over_tls(addr, cert.der().clone(), b"http/1.1").await;
        assert_eq!((alpn.as_slice(), version, body.as_str()), (&b"http/1.1"[..], http::Version::HTTP_11, "secure"));
        let (alpn, version, body) = get_over_tls(addr, cert.der().clone(), b"h2").await;
        assert_eq!((alpn.as_slice(), version, body.as_str()), (&b"h2"[..], http::Version::HTTP_2, "secure"));

        stop.send(()).unwrap();
        tokio::time::timeout(Duration::from_secs(5), server).await.unwrap().unwrap();
    }

    #[test]
    fn a_self_signed_config_offers_h2_and_http11_with_a_fresh_key_each_start() {
        let (config, spki_sha256) = self_signed().unwrap();
        let hash = base64::engine::general_purpose::STANDARD.decode(&spki_sha256).unwrap();
        assert_eq!(hash.len(), 32);
        assert_eq!(config.alpn_protocols, [b"h2".to_vec(), b"http/1.1".to_vec()]);
        // Each start makes a new key.
        assert_ne!(self_signed().unwrap().1, spki_sha256);
    }

    #[test]
    fn the_spki_hash_is_of_the_certificates_public_key() {
        let key = rcgen::KeyPair::generate().unwrap();
        let cert = rcgen::CertificateParams::new(vec!["localhost".to_owned()]).unwrap().self_signed(&key).unwrap();
        let expected = base64::engine::general_purpose::STANDARD
            .encode(Sha256::digest(rcgen::PublicKeyData::subject_public_key_info(&key)));
        assert_eq!(spki_sha256(cert.der()).unwrap(), expected);
    }

    #[test]
    fn pem_errors_say_what_was_wanted() {
        assert_eq!(pem_reason(pem::Error::NoItemsFound, "CERTIFICATE"), "no PEM CERTIFICATE section found");
        assert!(pem_reason(pem::Error::Base64Decode("bad".into()), "CERTIFICATE").starts_with("not valid PEM"));
    }
}
