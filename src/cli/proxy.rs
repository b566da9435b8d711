//! `tower-delta proxy`: the reverse-proxy sidecar, RFC 3229 deltas and RFC 9842 dictionary
//! compression in front of any origin.
//!
//! Public listener (HTTP/1.1 and h2c) → per-request log and metrics → [`DictionaryLayer`]
//! (unless `--dictionaries off`) → [`DeltaLayer`] → [`Proxy`] → upstream. The dictionary layer
//! sits outside the delta layer, as in `serve`: 226 answers are not 200 and pass through it,
//! and it compresses the 200s the delta layer has already tagged. A separate admin listener
//! serves `/healthz`, `/readyz` and `/metrics`, so probes and scrapes never mix with client
//! traffic.

use std::convert::Infallible;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::pin::pin;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use bytes::Bytes;
use clap::Args;
use http::header::{CONTENT_TYPE, HeaderValue};
use http::{Request, Response, StatusCode};
use http_body_util::{BodyExt, Full};
use hyper::body::Incoming;
use hyper_util::rt::{TokioExecutor, TokioIo};
use hyper_util::server::conn::auto;
use hyper_util::server::graceful::GracefulShutdown;
use tokio::net::TcpListener;
use tower_delta::delta::{BoxError, DeltaLayer};
use tower_delta::dictionary::{DictionaryLayer, UseAsDictionary};
use tower_delta::proxy::{ClientAddr, Proxy, UpstreamError, UpstreamLatency};
use tower_delta::store::{MemoryDeltaCache, MemoryDictionaryStore, MemoryStore};
use tower_layer::Layer;
use tower_service::Service;

use super::Dictionaries;
use super::signal::shutdown_signal;

mod config;
mod metrics;
use config::Settings;
use metrics::{DictionaryObserved, Observed, Traffic};

/// Flags and environment variables. Every setting is optional here: what is not given comes
/// from the `--config` file, then from the defaults the help text names (see [`Settings`]).
#[derive(Debug, Args)]
pub(crate) struct ProxyArgs {
    /// A TOML file with any of the settings below, keys spelt as the flags without `--`
    /// (`upstream = "http://127.0.0.1:8000"`, `use-as-dictionary = ["/feed/*"]`). Flags and
    /// environment variables override it; an unknown key is an error.
    #[arg(long, env = "TOWER_DELTA_CONFIG", value_name = "FILE")]
    config: Option<PathBuf>,
    /// The origin to forward to, as an http:// or https:// URL with an optional base path.
    /// An https upstream's certificate is verified for the URL's host against the system's CA
    /// certificates, or --upstream-ca. Required, here or in the config file.
    #[arg(long, env = "TOWER_DELTA_UPSTREAM", value_name = "URL")]
    upstream: Option<String>,
    /// PEM file of the CA certificates an https upstream is verified against, instead of the
    /// system's: an origin's private CA, or its self-signed certificate [default: the
    /// system's, e.g. Debian's ca-certificates].
    #[arg(long, env = "TOWER_DELTA_UPSTREAM_CA", value_name = "FILE")]
    upstream_ca: Option<PathBuf>,
    /// Address of the public listener (HTTP/1.1 and h2c) [default: 127.0.0.1:8081].
    #[arg(long, env = "TOWER_DELTA_LISTEN", value_name = "ADDR")]
    listen: Option<SocketAddr>,
    /// Address of the admin listener: /healthz, /readyz, /metrics [default: 127.0.0.1:9091].
    #[arg(long, env = "TOWER_DELTA_ADMIN", value_name = "ADDR")]
    admin: Option<SocketAddr>,
    /// Largest upstream response the layers buffer, delta and compress, in bytes; bigger or
    /// unknown-length ones stream through as they come [default: 8388608, 8 MiB].
    #[arg(long, env = "TOWER_DELTA_MAX_BODY", value_name = "BYTES")]
    max_body: Option<u64>,
    /// Bytes of earlier response instances kept as delta bases [default: 268435456, 256 MiB].
    #[arg(long, env = "TOWER_DELTA_STORE_BYTES", value_name = "BYTES")]
    store_bytes: Option<u64>,
    /// Bytes of computed deltas kept for reuse; the same again for dcz/dcb bodies [default:
    /// 67108864, 64 MiB].
    #[arg(long, env = "TOWER_DELTA_DELTA_CACHE_BYTES", value_name = "BYTES")]
    delta_cache_bytes: Option<u64>,
    /// How long the upstream may take to accept a connection (TCP and TLS), and to send a response head
    /// once the request body has been sent whole, e.g. 30s, 1500ms, 2m; then the client gets
    /// 504. Bodies: --upstream-read-timeout [default: 30s].
    #[arg(long, env = "TOWER_DELTA_UPSTREAM_TIMEOUT", value_name = "DUR", value_parser = parse_duration)]
    upstream_timeout: Option<Duration>,
    /// How long an upstream response body may send nothing before it is cut off (the client
    /// sees the response end early), e.g. 60s, 5m; nginx's proxy_read_timeout. A client's
    /// upload that sends nothing for as long gets 408, and one the upstream stops reading for
    /// as long 504 [default: 60s].
    #[arg(long, env = "TOWER_DELTA_UPSTREAM_READ_TIMEOUT", value_name = "DUR", value_parser = parse_duration)]
    upstream_read_timeout: Option<Duration>,
    /// Send the upstream's host:port as Host instead of the client's [default: false].
    #[arg(long, env = "TOWER_DELTA_REWRITE_HOST", num_args = 0..=1, default_missing_value = "true",
          value_parser = clap::builder::BoolishValueParser::new())]
    rewrite_host: Option<bool>,
    /// Seconds in-flight requests get to finish after SIGTERM or ctrl-c; a second signal exits
    /// at once [default: 10].
    #[arg(long, env = "TOWER_DELTA_SHUTDOWN_GRACE", value_name = "SECONDS")]
    shutdown_grace: Option<u64>,
    /// Client connections served at once; beyond it new ones wait in the listen backlog until
    /// one closes [default: 4096]. The admin port is not counted.
    #[arg(long, env = "TOWER_DELTA_MAX_CONNECTIONS", value_name = "N",
          value_parser = clap::value_parser!(u64).range(1..=1_000_000))]
    max_connections: Option<u64>,
    /// Worker threads serving requests [default: one per CPU core]. A sidecar sharing a small
    /// host with its origin may do better with fewer: on two cores, one worker used about a
    /// third less CPU per request than two (README, proxy figures).
    #[arg(long, env = "TOWER_DELTA_THREADS", value_name = "N", value_parser = clap::value_parser!(u16).range(1..))]
    threads: Option<u16>,
    /// Where RFC 9842 dictionary compression may be used [default: loopback]. The proxy
    /// listens on plain HTTP, so `loopback` compresses only for clients that reach it as
    /// localhost, *.localhost, 127.0.0.0/8 or [::1], which browsers treat as a secure context;
    /// `always` is for a proxy behind a TLS terminator that accepts nothing else; `tls` never
    /// applies here (the proxy does not terminate TLS) and equals `off` in effect.
    #[arg(long, env = "TOWER_DELTA_DICTIONARIES", value_enum)]
    dictionaries: Option<Dictionaries>,
    /// Responses whose request path matches PATTERN are announced as RFC 9842 dictionaries
    /// with `Use-As-Dictionary: match="PATTERN"`. Only a literal path prefix ending in `*` is
    /// supported (`/feed/*`, `/static/app-*`); the longest matching pattern wins. Repeatable,
    /// one pattern each (a comma is part of the pattern). Without the flag, from
    /// [env: TOWER_DELTA_USE_AS_DICTIONARY], a comma-separated list. An upstream's own
    /// Use-As-Dictionary is honoured either way.
    // Not clap's `env`: its `value_delimiter` would split the flag's values too.
    #[arg(long = "use-as-dictionary", value_name = "PATTERN", value_parser = parse_flag_pattern)]
    use_as_dictionary: Vec<DictionaryPattern>,
    /// Bytes of responses kept as RFC 9842 dictionaries [default: 134217728, 128 MiB].
    #[arg(long, env = "TOWER_DELTA_DICTIONARY_BYTES", value_name = "BYTES")]
    dictionary_bytes: Option<u64>,
    /// Freshness given to a --use-as-dictionary response whose upstream sent none (no max-age,
    /// s-maxage or Expires): RFC 9842 lets a browser use only a fresh dictionary, and the
    /// `Cache-Control: max-age=SECONDS` added also lets browsers and caches serve that response
    /// without asking for as long, so keep it as short as the resource's changes need
    /// [default: 3600].
    #[arg(long, env = "TOWER_DELTA_DICTIONARY_MAX_AGE", value_name = "SECONDS")]
    dictionary_max_age: Option<u64>,
    /// Compress upstream responses that get no delta and no dictionary coding with br, zstd or
    /// gzip, whichever the client accepts, cached by their SHA-256 [default: false]. `true` or
    /// `false` (also `on` or `off`, as `serve` spells them). For an upstream that does not
    /// compress: one that does gets no deltas either, since the layer leaves content-coded
    /// responses alone, so turning its compression off and this on gives both.
    #[arg(long, env = "TOWER_DELTA_COMPRESS", num_args = 0..=1, default_missing_value = "true",
          value_parser = clap::builder::BoolishValueParser::new())]
    compress: Option<bool>,
}

/// A `--use-as-dictionary` pattern: a URL Pattern (RFC 9842 §2.1.1) restricted to a literal
/// path prefix followed by `*`, so that the proxy's own match and the browser's agree without
/// a URL Pattern engine.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(super) struct DictionaryPattern {
    /// The whole pattern, as sent in `match`.
    pattern: String,
}

impl DictionaryPattern {
    /// The literal part, before the final `*`.
    fn prefix(&self) -> &str {
        &self.pattern[..self.pattern.len() - 1]
    }
}

/// Characters with a meaning in URL Pattern pathnames, and `#` (a fragment is no path).
const PATTERN_SYNTAX: &[char] = &['*', ':', '(', ')', '{', '}', '?', '+', '\\', '#'];

pub(super) fn parse_pattern(text: &str) -> Result<DictionaryPattern, String> {
    let refuse = |why: &str| Err(format!("{text:?}: {why}; only a literal path prefix ending in * is supported"));
    if !text.starts_with('/') {
        return refuse("a pattern must be a path starting with /");
    }
    let Some(prefix) = text.strip_suffix('*') else {
        return refuse("the pattern does not end in *");
    };
    if let Some(c) = prefix.chars().find(|c| PATTERN_SYNTAX.contains(c)) {
        return refuse(&format!("{c:?} is URL Pattern syntax"));
    }
    // A URL path is visible ASCII (anything else travels percent-encoded), and `"` would have
    // to be escaped inside the structured-field string.
    if let Some(c) = prefix.chars().find(|c| !c.is_ascii_graphic() || *c == '"') {
        return refuse(&format!("{c:?} cannot appear in a URL path (percent-encode it)"));
    }
    Ok(DictionaryPattern { pattern: text.to_owned() })
}

/// A `--use-as-dictionary` value: one pattern. The flag once split its values on commas, so a
/// refused value with a comma in it says how to give several.
fn parse_flag_pattern(text: &str) -> Result<DictionaryPattern, String> {
    parse_pattern(text).map_err(|e| match text.contains(',') {
        true => {
            format!("{e} (give --use-as-dictionary once per pattern: only {USE_AS_DICTIONARY_ENV} is comma-separated)")
        }
        false => e,
    })
}

/// The environment variable of `--use-as-dictionary`, a comma-separated list.
pub(super) const USE_AS_DICTIONARY_ENV: &str = "TOWER_DELTA_USE_AS_DICTIONARY";

/// The patterns of [`USE_AS_DICTIONARY_ENV`]: comma-separated, blanks around them and empty
/// items ignored.
pub(super) fn parse_pattern_list(text: &str) -> Result<Vec<DictionaryPattern>, String> {
    text.split(',').map(str::trim).filter(|p| !p.is_empty()).map(parse_pattern).collect()
}

/// The `Use-As-Dictionary` of the longest pattern matching `path` (RFC 9842 §2.2.3 has clients
/// prefer the longest `match` too).
fn dictionary_for(patterns: &[DictionaryPattern], path: &str) -> Option<UseAsDictionary> {
    patterns
        .iter()
        .filter(|p| path.starts_with(p.prefix()))
        .max_by_key(|p| p.prefix().len())
        .map(|p| UseAsDictionary::new(p.pattern.clone()))
}

/// `30s`, `1500ms`, `2m`, `1h`, or a bare number of seconds.
pub(super) fn parse_duration(text: &str) -> Result<Duration, String> {
    let text = text.trim();
    let split = text.find(|c: char| !c.is_ascii_digit()).unwrap_or(text.len());
    let (number, unit) = text.split_at(split);
    let n: u64 = number.parse().map_err(|_| format!("{text:?}: expected a number with an optional unit"))?;
    let duration = match unit.trim() {
        "ms" => Duration::from_millis(n),
        "" | "s" => Duration::from_secs(n),
        "m" => Duration::from_secs(n.saturating_mul(60)),
        "h" => Duration::from_secs(n.saturating_mul(3600)),
        other => return Err(format!("{text:?}: unknown unit {other:?} (use ms, s, m or h)")),
    };
    if duration.is_zero() {
        return Err("the timeout must be positive".into());
    }
    // Far beyond any useful timeout, and keeps deadline arithmetic away from the clock's end.
    const LONGEST: Duration = Duration::from_secs(7 * 86_400);
    if duration > LONGEST {
        return Err(format!("{text:?}: at most a week (604800 s)"));
    }
    Ok(duration)
}

pub(crate) fn run(args: ProxyArgs) -> Result<(), String> {
    let args = config::resolve(args)?;
    super::init_logging();
    let mut runtime = tokio::runtime::Builder::new_multi_thread();
    if let Some(threads) = args.threads {
        runtime.worker_threads(usize::from(threads));
    }
    let runtime = runtime.enable_all().build().map_err(|e| e.to_string())?;
    let result = runtime.block_on(serve(args));
    // Dropping a runtime waits for every blocking task (a delta being computed): the grace
    // period is over, so they get a second more, not as long as they take.
    runtime.shutdown_timeout(std::time::Duration::from_secs(1));
    result
}

/// The certificates of a `--upstream-ca` PEM file; one that holds none is an error.
fn read_ca_file(path: &std::path::Path) -> Result<Vec<rustls_pki_types::CertificateDer<'static>>, String> {
    use rustls_pki_types::pem::PemObject;
    let what = |e: &dyn std::fmt::Display| format!("--upstream-ca {}: {e}", path.display());
    let pem = std::fs::read(path).map_err(|e| what(&e))?;
    let certificates =
        rustls_pki_types::CertificateDer::pem_slice_iter(&pem).collect::<Result<Vec<_>, _>>().map_err(|e| what(&e))?;
    if certificates.is_empty() {
        return Err(what(&"no CERTIFICATE in the file"));
    }
    Ok(certificates)
}

async fn serve(args: Settings) -> Result<(), String> {
    let mut builder = Proxy::builder(&args.upstream)
        .map_err(|e| format!("--upstream {}: {e}", args.upstream))?
        .timeout(args.upstream_timeout)
        .read_timeout(args.upstream_read_timeout)
        .rewrite_host(args.rewrite_host);
    if let Some(path) = &args.upstream_ca {
        builder = builder.trust(read_ca_file(path)?);
    }
    let proxy = builder.build().map_err(|e| format!("--upstream {}: {e}", args.upstream))?;
    let store = MemoryStore::builder().max_bytes(args.store_bytes).build();
    let cache = MemoryDeltaCache::new(args.delta_cache_bytes);
    let layer = DeltaLayer::new()
        .with_store(store.clone())
        .with_delta_cache(cache.clone())
        .max_body(args.max_body)
        // The upstream's tags are not known to change with every byte, nor to be unique across
        // the scope: the layer hashes the bodies itself.
        .trust_inner_etag(false);
    // Bases are scoped by host as well as path and query (the layer's default): one upstream
    // may serve several virtual hosts, whose same-named resources are different resources.
    let delta_stats = layer.stats();
    let proxy_stats = proxy.stats();
    let upstream = proxy.upstream_address();
    let probe_timeout = args.upstream_timeout.min(Duration::from_secs(2));
    let forward = layer.layer(proxy);
    let (dictionary_layer, dictionary) = match (args.dictionaries.secure_context(), args.compress) {
        (None, false) => (None, None),
        (secure, compress) => {
            let store = MemoryDictionaryStore::new(args.dictionary_bytes);
            let encoded = MemoryDeltaCache::new(args.delta_cache_bytes);
            let mut layer = DictionaryLayer::new()
                .with_dictionary_store(store.clone())
                .with_encoded_cache(encoded.clone())
                // Without dictionaries the layer is there for plain compression only.
                .secure_context(secure.unwrap_or(tower_delta::dictionary::SecureContext::Never))
                .plain_compression(compress)
                .max_body(args.max_body)
                .max_dictionary(args.max_body)
                .dictionary_max_age(args.dictionary_max_age);
            if secure.is_some() && !args.use_as_dictionary.is_empty() {
                let patterns = args.use_as_dictionary.clone();
                layer = layer
                    .use_as_dictionary(move |parts: &http::request::Parts| dictionary_for(&patterns, parts.uri.path()));
            }
            let observed = DictionaryObserved { stats: layer.stats(), store, encoded };
            (Some(layer), Some(observed))
        }
    };
    let observed = Arc::new(Observed {
        traffic: Traffic::default(),
        delta: delta_stats,
        proxy: proxy_stats,
        store,
        store_max_bytes: args.store_bytes,
        cache,
        dictionary,
    });
    let upstream = Upstream { authority: upstream, probe_timeout };
    // One accept loop per stack, so that neither pays for the other's type at run time.
    match dictionary_layer {
        None => listen(forward, &args, observed, upstream).await,
        Some(layer) => listen(layer.layer(forward), &args, observed, upstream).await,
    }
}

/// What `/readyz` probes.
#[derive(Clone)]
struct Upstream {
    authority: String,
    probe_timeout: Duration,
}

/// The public and admin listeners, until a shutdown signal and the drain after it.
async fn listen<S, B>(service: S, args: &Settings, observed: Arc<Observed>, upstream: Upstream) -> Result<(), String>
where
    S: Service<Request<Incoming>, Response = Response<B>, Error = Infallible> + Clone + Send + 'static,
    S::Future: Send + 'static,
    B: http_body::Body<Data = Bytes> + Send + 'static,
    B::Error: Into<BoxError>,
{
    let public = TcpListener::bind(args.listen).await.map_err(|e| format!("{}: {e}", args.listen))?;
    let admin = TcpListener::bind(args.admin).await.map_err(|e| format!("{}: {e}", args.admin))?;
    let public_addr = public.local_addr().map_err(|e| e.to_string())?;
    let admin_addr = admin.local_addr().map_err(|e| e.to_string())?;
    tracing::info!("proxying http://{public_addr}/ to {}; admin on http://{admin_addr}/", args.upstream);
    println!("tower-delta proxy: http://{public_addr}/ admin http://{admin_addr}/");

    let mut server = auto::Builder::new(TokioExecutor::new());
    // Without a timer hyper drops its 30 s limit on reading a request head, and a client that
    // sends half a request line would hold its connection for ever.
    server.http1().timer(hyper_util::rt::TokioTimer::new());
    // An HTTP/2 connection whose peer went away answers no ping: closed after 50 s.
    server
        .http2()
        .timer(hyper_util::rt::TokioTimer::new())
        .keep_alive_interval(std::time::Duration::from_secs(30))
        .keep_alive_timeout(std::time::Duration::from_secs(20))
        // hyper's default is 200 streams per connection, each of which may hold a buffered
        // body of up to --max-body: 32 keeps one connection's share closer to an HTTP/1.1
        // client's with a few connections (browsers open about as many h2 streams at once).
        .max_concurrent_streams(32);
    let graceful = GracefulShutdown::new();
    let mut signal = pin!(shutdown_signal());
    let open = Arc::new(tokio::sync::Semaphore::new(args.max_connections));
    // The permit for the next client connection, taken before accepting it: at the limit the
    // public port accepts nothing (clients wait in the backlog) while the admin port still does.
    let mut permit = None;
    loop {
        tokio::select! {
            taken = open.clone().acquire_owned(), if permit.is_none() => {
                permit = taken.ok();
            }
            accepted = public.accept(), if permit.is_some() => {
                let Some((stream, peer)) = accepted_or_pause(accepted).await else { continue };
                let held = permit.take();
                let service = service.clone();
                let observed = observed.clone();
                let handler = hyper::service::service_fn(move |mut request: Request<Incoming>| {
                    request.extensions_mut().insert(ClientAddr(peer));
                    handle(service.clone(), observed.clone(), request)
                });
                // With upgrades: a WebSocket handshake the upstream accepts becomes a tunnel.
                let connection = server.serve_connection_with_upgrades(TokioIo::new(stream), handler).into_owned();
                let connection = graceful.watch(connection);
                tokio::spawn(async move {
                    let _held = held;
                    if let Err(error) = connection.await {
                        tracing::debug!(%peer, %error, "connection ended with an error");
                    }
                });
            }
            accepted = admin.accept() => {
                let Some((stream, _)) = accepted_or_pause(accepted).await else { continue };
                let observed = observed.clone();
                let upstream = upstream.clone();
                let handler = hyper::service::service_fn(move |request: Request<Incoming>| {
                    admin_response(request, observed.clone(), upstream.clone())
                });
                let connection = graceful.watch(server.serve_connection(TokioIo::new(stream), handler).into_owned());
                tokio::spawn(async move {
                    let _ = connection.await;
                });
            }
            () = signal.as_mut() => break,
        }
    }
    // Stop accepting first: a load balancer then sees refused connections and moves on while
    // the in-flight requests drain.
    drop(public);
    drop(admin);
    let grace = Duration::from_secs(args.shutdown_grace);
    tracing::info!(
        "shutting down: draining in-flight requests for up to {}s (a second signal stops at once)",
        grace.as_secs()
    );
    // Tunnels (WebSocket and other upgrades) left their HTTP connections behind, so the
    // connection tracking does not see them: they get the same grace to finish on their own.
    let drained = async { tokio::join!(graceful.shutdown(), observed.proxy.tunnels_closed()) };
    tokio::select! {
        _ = drained => tracing::info!("all connections and tunnels closed"),
        () = tokio::time::sleep(grace) => {
            let open = observed.proxy.snapshot().open_tunnels;
            tracing::warn!(open_tunnels = open, "requests or tunnels still open after {}s; exiting", grace.as_secs());
        }
        // As `serve`: an operator who signals twice does not want to wait out the grace period.
        () = shutdown_signal() => {
            tracing::warn!("second shutdown signal: exiting without waiting for in-flight requests");
        }
    }
    Ok(())
}

/// An accepted connection, or `None` after a pause when accepting failed: errors such as
/// running out of file descriptors are transient, and retrying at once would spin.
async fn accepted_or_pause(
    accepted: std::io::Result<(tokio::net::TcpStream, SocketAddr)>,
) -> Option<(tokio::net::TcpStream, SocketAddr)> {
    match accepted {
        Ok((stream, peer)) => {
            let _ = stream.set_nodelay(true);
            Some((stream, peer))
        }
        Err(error) => {
            tracing::warn!(%error, "accept failed; retrying in 100ms");
            tokio::time::sleep(Duration::from_millis(100)).await;
            None
        }
    }
}

type ClientBody = http_body_util::combinators::UnsyncBoxBody<Bytes, BoxError>;

async fn handle<S, B>(
    mut service: S,
    observed: Arc<Observed>,
    request: Request<Incoming>,
) -> Result<Response<ClientBody>, Infallible>
where
    S: Service<Request<Incoming>, Response = Response<B>, Error = Infallible>,
    B: http_body::Body<Data = Bytes> + Send + 'static,
    B::Error: Into<BoxError>,
{
    let started = Instant::now();
    let method = request.method().clone();
    let path = request.uri().path().to_owned();
    std::future::poll_fn(|cx| service.poll_ready(cx)).await?;
    let response = service.call(request).await?;
    let status = response.status();
    let class = usize::from(status.as_u16() / 100).clamp(1, 5) - 1;
    observed.traffic.by_class[class].fetch_add(1, Ordering::Relaxed);
    let headers = response.headers();
    let im = headers.get("im").and_then(|v| v.to_str().ok()).unwrap_or("-");
    let coding = headers.get(http::header::CONTENT_ENCODING).and_then(|v| v.to_str().ok()).unwrap_or("-");
    let upstream_ms = response.extensions().get::<UpstreamLatency>().map(|l| l.0.as_millis());
    let error = response.extensions().get::<UpstreamError>().map_or("-", |e| e.as_str());
    tracing::info!(
        "{method} {path} {} im={im} content-encoding={coding} upstream={} error={error} total={}ms",
        status.as_u16(),
        upstream_ms.map_or_else(|| "-".to_owned(), |ms| format!("{ms}ms")),
        started.elapsed().as_millis()
    );
    let counted = observed.clone();
    // Counted as frames leave for the socket; a client that disconnects early is charged for
    // what hyper took, which is as close as a body adapter can see.
    let body = response.map(|body| {
        body.map_err(Into::into)
            .map_frame(move |frame| {
                if let Some(data) = frame.data_ref() {
                    counted.traffic.bytes_to_clients.fetch_add(data.len() as u64, Ordering::Relaxed);
                }
                frame
            })
            .boxed_unsync()
    });
    Ok(body)
}

async fn admin_response(
    request: Request<Incoming>,
    observed: Arc<Observed>,
    upstream: Upstream,
) -> Result<Response<Full<Bytes>>, Infallible> {
    let (status, content_type, body) = match request.uri().path() {
        "/healthz" => (StatusCode::OK, "text/plain; charset=utf-8", "ok\n".to_owned()),
        "/readyz" => {
            let connect = tokio::time::timeout(
                upstream.probe_timeout,
                tokio::net::TcpStream::connect(upstream.authority.as_str()),
            )
            .await;
            match connect {
                Ok(Ok(_)) => (StatusCode::OK, "text/plain; charset=utf-8", "ready\n".to_owned()),
                _ => {
                    (StatusCode::SERVICE_UNAVAILABLE, "text/plain; charset=utf-8", "upstream unreachable\n".to_owned())
                }
            }
        }
        "/metrics" => (StatusCode::OK, "text/plain; version=0.0.4; charset=utf-8", metrics::render(&observed).await),
        _ => (StatusCode::NOT_FOUND, "text/plain; charset=utf-8", "not found\n".to_owned()),
    };
    let mut response = Response::new(Full::new(Bytes::from(body)));
    *response.status_mut() = status;
    response.headers_mut().insert(CONTENT_TYPE, HeaderValue::from_static(content_type));
    Ok(response)
}

#[cfg(test)]
mod tests {
    use super::{ProxyArgs, dictionary_for, parse_duration, parse_pattern, parse_pattern_list};
    use clap::Parser;
    use std::time::Duration;

    #[derive(Debug, Parser)]
    struct Proxy {
        #[command(flatten)]
        args: ProxyArgs,
    }

    fn parse(args: &[&str]) -> Result<ProxyArgs, clap::Error> {
        Proxy::try_parse_from(std::iter::once("proxy").chain(args.iter().copied())).map(|p| p.args)
    }

    #[test]
    fn compress_takes_true_false_and_on_off() {
        for (args, expected) in [
            (&["--compress"][..], true),
            (&["--compress", "true"], true),
            (&["--compress=on"], true),
            (&["--compress", "false"], false),
            (&["--compress=off"], false),
        ] {
            assert_eq!(parse(args).ok().and_then(|a| a.compress), Some(expected), "{args:?}");
        }
    }

    #[test]
    fn a_use_as_dictionary_flag_is_one_pattern_and_the_environment_a_list() {
        let args =
            parse(&["--use-as-dictionary", "/a,b/*", "--use-as-dictionary", "/c/*"]).map(|a| a.use_as_dictionary);
        let patterns: Vec<String> = args.unwrap_or_default().into_iter().map(|p| p.pattern).collect();
        assert_eq!(patterns, ["/a,b/*", "/c/*"]);
        // What the flag took before: now one pattern with a `*` inside, refused with the way out.
        let error = parse(&["--use-as-dictionary", "/a/*,/b/*"]).map(|_| ()).unwrap_err().to_string();
        assert!(error.contains("once per pattern"), "{error}");
        let listed: Vec<String> =
            parse_pattern_list(" /a/*, /b/* ,").unwrap_or_default().into_iter().map(|p| p.pattern).collect();
        assert_eq!(listed, ["/a/*", "/b/*"]);
        assert!(parse_pattern_list("/a/*,/b").is_err());
    }

    #[test]
    fn patterns_are_literal_prefixes_ending_in_a_star() {
        assert!(parse_pattern("/feed/*").is_ok());
        assert!(parse_pattern("/static/app-*").is_ok());
        assert!(parse_pattern("/*").is_ok());
        for bad in
            ["/feed", "feed/*", "/a/*/b*", "/:id*", "/a{b}*", "/a?*", "/a+*", "/a\\*", "/a#*", "/a\"*", "/é*", ""]
        {
            assert!(parse_pattern(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn the_longest_matching_pattern_wins() {
        let patterns: Vec<_> = ["/lod/*", "/lod/bunny/*", "/x*"].iter().map(|p| parse_pattern(p).unwrap()).collect();
        let matched = |path| dictionary_for(&patterns, path).map(|u| u.to_header_value().unwrap());
        assert_eq!(matched("/lod/bunny/3").as_deref(), Some(r#"match="/lod/bunny/*""#));
        assert_eq!(matched("/lod/2").as_deref(), Some(r#"match="/lod/*""#));
        assert_eq!(matched("/xyz").as_deref(), Some(r#"match="/x*""#));
        assert_eq!(matched("/lo"), None);
    }

    #[test]
    fn durations_take_a_unit_or_mean_seconds() {
        assert_eq!(parse_duration("30s"), Ok(Duration::from_secs(30)));
        assert_eq!(parse_duration("1500ms"), Ok(Duration::from_millis(1500)));
        assert_eq!(parse_duration("2m"), Ok(Duration::from_secs(120)));
        assert_eq!(parse_duration("7"), Ok(Duration::from_secs(7)));
        assert!(parse_duration("0s").is_err());
        assert_eq!(parse_duration("168h"), Ok(Duration::from_secs(604_800)));
        for too_long in ["169h", "9999999999999999999", "99999999999999999h"] {
            assert!(parse_duration(too_long).is_err(), "{too_long}");
        }
        assert!(parse_duration("5 fortnights").is_err());
        assert!(parse_duration("s").is_err());
    }
}
