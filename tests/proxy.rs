//! `tower-delta proxy` as a process between raw HTTP/1.1 clients and an in-process hyper
//! upstream: header hygiene, streaming, upstream faults, the admin port, 226 deltas that an
//! independent decoder (xdelta3) turns into exactly what the upstream serves, and SIGTERM.

use std::convert::Infallible;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::pin::Pin;
use std::process::Command;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::task::{Context, Poll};
use std::time::{Duration, Instant};

mod common;
mod proxy_support;
use common::dictionary_peers::{google_brotli_decode, zstd_cli_decode_dcz};
use common::{Scratch, lod, xdelta3_apply};
use proxy_support::{ProxyProcess, proxy_with};

use bytes::Bytes;
use http::{Request, Response, StatusCode};
use http_body::{Body, Frame};
use http_body_util::BodyExt;
use http_body_util::combinators::BoxBody;
use hyper::body::Incoming;
use tokio::sync::{Notify, mpsc};

type BoxError = Box<dyn std::error::Error + Send + Sync>;
type UpBody = BoxBody<Bytes, BoxError>;

/// A body fed from a channel, so a route can send part of it, wait, and send more or fail.
struct ChanBody(mpsc::Receiver<Result<Frame<Bytes>, BoxError>>);

impl Body for ChanBody {
    type Data = Bytes;
    type Error = BoxError;

    fn poll_frame(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<Result<Frame<Bytes>, BoxError>>> {
        self.0.poll_recv(cx)
    }
}

struct State {
    version: AtomicU64,
    /// Lets a streaming route send its second part once the test saw the first one arrive.
    release: Notify,
}

fn feed(version: u64) -> Vec<u8> {
    let mut s = String::from("{\"items\":[\n");
    for i in 0..version * 40 {
        s.push_str(&format!("  {{\"id\":{i},\"title\":\"item number {i} of the growing feed\"}},\n"));
    }
    s.push_str("]}\n");
    s.into_bytes()
}

fn gzipped() -> Vec<u8> {
    let mut encoder = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    encoder.write_all(&b"already compressed by the origin. ".repeat(50)).unwrap();
    encoder.finish().unwrap()
}

fn full(body: impl Into<Bytes>) -> UpBody {
    http_body_util::Full::new(body.into()).map_err(|never| match never {}).boxed()
}

/// A body that sends `parts` in order; `None` between parts waits for `release`; a trailing
/// `Err` marks a body that breaks off.
fn streamed(state: Arc<State>, parts: Vec<Option<&'static str>>, fail: bool) -> UpBody {
    let (tx, rx) = mpsc::channel(4);
    tokio::spawn(async move {
        for part in parts {
            match part {
                Some(text) => {
                    let _ = tx.send(Ok(Frame::data(Bytes::from_static(text.as_bytes())))).await;
                }
                None => state.release.notified().await,
            }
        }
        if fail {
            // Give the bytes time to reach the socket before the abort.
            tokio::time::sleep(Duration::from_millis(100)).await;
            let _ = tx.send(Err("upstream gives up".into())).await;
        }
    });
    ChanBody(rx).boxed()
}

async fn route(request: Request<Incoming>, state: Arc<State>) -> Result<Response<UpBody>, Infallible> {
    let mut builder = Response::builder();
    let path = request.uri().path().to_owned();
    if let Some(n) = path.strip_prefix("/lod/").and_then(|n| n.parse().ok()) {
        return Ok(builder.header("content-type", "model/x3d+xml").body(full(lod(n))).unwrap());
    }
    if let Some(n) = path.strip_prefix("/own/").and_then(|n| n.parse().ok()) {
        // An upstream that announces its own dictionaries.
        builder = builder
            .header("use-as-dictionary", "match=\"/own/*\", id=\"upstream\"")
            .header("cache-control", "max-age=60");
        return Ok(builder.body(full(lod(n))).unwrap());
    }
    if path == "/trailers" {
        // Echoes the request's `x-req-sum` trailer as its own `x-checksum` trailer.
        let collected = request.into_body().collect().await.unwrap();
        let sum = collected.trailers().and_then(|t| t.get("x-req-sum")).cloned();
        let body = collected.to_bytes();
        let (tx, rx) = mpsc::channel(4);
        tokio::spawn(async move {
            let _ = tx.send(Ok(Frame::data(body))).await;
            let mut trailers = http::HeaderMap::new();
            trailers.insert("x-checksum", sum.unwrap_or(http::HeaderValue::from_static("none")));
            let _ = tx.send(Ok(Frame::trailers(trailers))).await;
        });
        return Ok(builder.header("trailer", "x-checksum").body(ChanBody(rx).boxed()).unwrap());
    }
    if path == "/upload" {
        let received = request.into_body().collect().await.map(|c| c.to_bytes().len()).unwrap_or(0);
        return Ok(builder.body(full(format!("received {received}\n"))).unwrap());
    }
    let body = match path.as_str() {
        "/feed" => full(feed(state.version.load(Ordering::SeqCst))),
        "/echo" => {
            let mut text = String::new();
            for (name, value) in request.headers() {
                text.push_str(&format!("{name}: {}\n", value.to_str().unwrap_or("?")));
            }
            builder = builder
                .header("connection", "x-hop-resp")
                .header("x-hop-resp", "secret")
                .header("keep-alive", "timeout=5")
                .header("proxy-connection", "keep-alive")
                .header("x-end-to-end", "kept");
            full(text)
        }
        "/chunked" => streamed(state, vec![Some("first chunk\n"), None, Some("second chunk\n")], false),
        "/sse" => {
            builder = builder.header("content-type", "text/event-stream").header("cache-control", "no-cache");
            streamed(state, vec![Some("data: one\n\n"), None, Some("data: two\n\n")], false)
        }
        "/no-transform" => {
            builder = builder.header("cache-control", "no-transform").header("etag", "\"up-1\"");
            full("an origin that forbids transformations. ".repeat(40))
        }
        "/gzip" => {
            builder = builder.header("content-encoding", "gzip").header("etag", "\"gz-1\"");
            full(gzipped())
        }
        "/slow" => {
            tokio::time::sleep(Duration::from_secs(3)).await;
            full("late\n")
        }
        "/reset" => {
            builder = builder.header("content-length", "1000");
            streamed(state, vec![Some(&*Box::leak("x".repeat(100).into_boxed_str()))], true)
        }
        "/reset-chunked" => streamed(state, vec![Some("the only chunk\n")], true),
        // Version 1 breaks off after 100 of its 1000 bytes; later versions are whole.
        "/flaky" => {
            builder = builder.header("content-length", "1000");
            if state.version.load(Ordering::SeqCst) == 1 {
                streamed(state, vec![Some(&*Box::leak("x".repeat(100).into_boxed_str()))], true)
            } else {
                full("x".repeat(1000))
            }
        }
        "/weak" => {
            builder = builder.header("etag", format!("W/\"v{}\"", state.version.load(Ordering::SeqCst)));
            full(feed(state.version.load(Ordering::SeqCst)))
        }
        "/500" => {
            builder = builder.status(StatusCode::INTERNAL_SERVER_ERROR);
            full("boom\n")
        }
        _ => {
            builder = builder.status(StatusCode::NOT_FOUND);
            full("")
        }
    };
    Ok(builder.body(body).unwrap())
}

struct Upstream {
    addr: SocketAddr,
    state: Arc<State>,
    _runtime: tokio::runtime::Runtime,
}

fn upstream() -> Upstream {
    let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    let state = Arc::new(State { version: AtomicU64::new(1), release: Notify::new() });
    let listener = runtime.block_on(tokio::net::TcpListener::bind("127.0.0.1:0")).unwrap();
    let addr = listener.local_addr().unwrap();
    let shared = state.clone();
    runtime.spawn(async move {
        loop {
            let Ok((stream, _)) = listener.accept().await else { continue };
            let state = shared.clone();
            tokio::spawn(async move {
                let service = hyper::service::service_fn(move |r| route(r, state.clone()));
                let _ = hyper::server::conn::http1::Builder::new()
                    .serve_connection(hyper_util::rt::TokioIo::new(stream), service)
                    .await;
            });
        }
    });
    Upstream { addr, state, _runtime: runtime }
}

fn proxy(upstream: &str, extra: &[&str]) -> ProxyProcess {
    proxy_support::proxy(upstream, extra)
}

struct Wire {
    status: u16,
    headers: Vec<(String, String)>,
    /// The body as it crossed the wire (still chunked, if it was).
    raw: Vec<u8>,
}

impl Wire {
    fn header(&self, name: &str) -> Option<&str> {
        self.headers.iter().find(|(n, _)| n.eq_ignore_ascii_case(name)).map(|(_, v)| v.as_str())
    }

    fn all(&self, name: &str) -> Vec<&str> {
        self.headers.iter().filter(|(n, _)| n.eq_ignore_ascii_case(name)).map(|(_, v)| v.as_str()).collect()
    }

    fn chunked(&self) -> bool {
        self.header("transfer-encoding").is_some_and(|v| v.contains("chunked"))
    }

    /// The complete body: dechunked, and checked against Content-Length.
    fn body(&self) -> Vec<u8> {
        if self.chunked() {
            return dechunk(&self.raw).expect("a complete chunked body");
        }
        if let Some(length) = self.header("content-length") {
            assert_eq!(self.raw.len(), length.parse::<usize>().unwrap(), "Content-Length matches the body");
        }
        self.raw.clone()
    }
}

fn send(addr: &str, request: &str) -> Wire {
    parse(&exchange(addr, request))
}

/// Everything the server sends in answer to `request` until it closes or resets the connection.
fn exchange(addr: &str, request: &str) -> Vec<u8> {
    let mut stream = TcpStream::connect(addr).unwrap();
    stream.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    stream.write_all(request.as_bytes()).unwrap();
    let mut bytes = Vec::new();
    let mut buf = [0u8; 8192];
    loop {
        match stream.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => bytes.extend_from_slice(&buf[..n]),
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock || e.kind() == std::io::ErrorKind::TimedOut => {
                panic!("no end of response within 10s; got {:?}", String::from_utf8_lossy(&bytes))
            }
            // A reset is an end too: the tests that provoke one look at what arrived before it.
            Err(_) => break,
        }
    }
    bytes
}

fn parse(bytes: &[u8]) -> Wire {
    let split = bytes.windows(4).position(|w| w == b"\r\n\r\n").expect("end of head");
    let head = std::str::from_utf8(&bytes[..split]).unwrap();
    let mut lines = head.split("\r\n");
    let status = lines.next().unwrap().split(' ').nth(1).unwrap().parse().unwrap();
    let headers = lines.map(|l| l.split_once(':').unwrap()).map(|(n, v)| (n.to_owned(), v.trim().to_owned())).collect();
    Wire { status, headers, raw: bytes[split + 4..].to_vec() }
}

fn get(addr: &str, path: &str, extra: &[&str]) -> Wire {
    let mut request = format!("GET {path} HTTP/1.1\r\nHost: test\r\nConnection: close\r\n");
    for h in extra {
        request.push_str(h);
        request.push_str("\r\n");
    }
    request.push_str("\r\n");
    send(addr, &request)
}

/// The chunks' payload, or `None` when the body ends before its last chunk.
fn dechunk(mut b: &[u8]) -> Option<Vec<u8>> {
    let mut out = Vec::new();
    loop {
        let eol = b.windows(2).position(|w| w == b"\r\n")?;
        let size = usize::from_str_radix(std::str::from_utf8(&b[..eol]).ok()?.trim(), 16).ok()?;
        b = &b[eol + 2..];
        if size == 0 {
            return Some(out);
        }
        out.extend_from_slice(b.get(..size)?);
        b = b.get(size + 2..)?;
    }
}

fn url(up: &Upstream) -> String {
    format!("http://{}", up.addr)
}

/// A port nothing listens on: bound, then released.
fn closed_port() -> String {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap();
    drop(listener);
    format!("http://{addr}")
}

#[test]
fn hop_by_hop_fields_stay_on_their_hop_and_forwarding_fields_arrive() {
    let up = upstream();
    let p = proxy(&url(&up), &[]);
    let r = get(
        &p.addr,
        "/echo",
        &[
            "Connection: x-hop-req, keep-alive",
            "X-Hop-Req: secret",
            "Keep-Alive: 300",
            "Proxy-Connection: keep-alive",
            // Not `trailers`: that one the proxy asks the upstream for on its own hop.
            "TE: deflate",
            "Trailer: x-checksum",
            "Upgrade: websocket",
            "Proxy-Authorization: Basic dXNlcjpwYXNz",
            "X-Forwarded-For: 203.0.113.9",
            "X-End-To-End: kept",
        ],
    );
    assert_eq!(r.status, 200);
    let seen = String::from_utf8(r.body()).unwrap();
    let seen: Vec<(&str, &str)> = seen.lines().filter_map(|l| l.split_once(": ")).collect();
    let value = |name: &str| seen.iter().find(|(n, _)| *n == name).map(|(_, v)| *v);
    for hop in
        ["x-hop-req", "keep-alive", "proxy-connection", "te", "upgrade", "transfer-encoding", "proxy-authorization"]
    {
        assert_eq!(value(hop), None, "{hop} must not reach the upstream: {seen:?}");
    }
    // hyper's client sends its own `connection` only to close; ours must not be forwarded.
    assert!(value("connection").is_none_or(|v| !v.contains("x-hop-req")), "{seen:?}");
    assert_eq!(value("x-end-to-end"), Some("kept"));
    assert_eq!(value("trailer"), Some("x-checksum"), "end to end since RFC 9110");
    assert_eq!(value("host"), Some("test"), "Host is kept by default");
    assert_eq!(value("via"), Some("1.1 tower-delta"));
    assert_eq!(value("x-forwarded-for"), Some("203.0.113.9, 127.0.0.1"));
    assert_eq!(value("x-forwarded-proto"), Some("http"));
    assert_eq!(value("x-forwarded-host"), Some("test"));
    assert_eq!(value("forwarded"), Some("for=127.0.0.1;host=test;proto=http"));

    // And on the way back.
    assert_eq!(r.header("x-hop-resp"), None);
    assert_eq!(r.header("keep-alive"), None);
    assert_eq!(r.header("proxy-connection"), None);
    assert!(r.all("connection").iter().all(|v| !v.contains("x-hop-resp")));
    assert_eq!(r.header("x-end-to-end"), Some("kept"));
    assert_eq!(r.header("via"), Some("1.1 tower-delta"));
}

#[test]
fn rewrite_host_sends_the_upstreams_authority() {
    let up = upstream();
    let p = proxy(&url(&up), &["--rewrite-host"]);
    let r = get(&p.addr, "/echo", &[]);
    let seen = String::from_utf8(r.body()).unwrap();
    assert!(seen.contains(&format!("host: {}\n", up.addr)), "{seen}");
    assert!(seen.contains("x-forwarded-host: test\n"), "the original host is still reported: {seen}");
}

#[test]
fn a_changed_resource_comes_back_as_a_226_that_xdelta3_decodes_to_what_the_upstream_serves_now() {
    let up = upstream();
    let p = proxy(&url(&up), &[]);
    let v1 = get(&p.addr, "/feed", &[]);
    assert_eq!(v1.status, 200);
    assert_eq!(v1.body(), feed(1));
    let etag = v1.header("etag").expect("the layer tags eligible responses").to_owned();

    up.state.version.store(2, Ordering::SeqCst);
    let inm = format!("If-None-Match: {etag}");
    let r = get(&p.addr, "/feed", &["A-IM: vcdiff", &inm]);
    assert_eq!(r.status, 226, "headers {:?}", r.headers);
    assert_eq!(r.header("im"), Some("vcdiff"));
    assert_eq!(r.header("delta-base"), Some(etag.as_str()));
    let direct = get(&up.addr.to_string(), "/feed", &[]);
    let delta = r.body();
    assert!(delta.len() < direct.body().len() / 4, "a small change gives a small delta");
    assert_eq!(xdelta3_apply(&v1.body(), &delta), direct.body());

    // Unchanged since: 304 from the layer.
    let current = r.header("etag").unwrap().to_owned();
    let r = get(&p.addr, "/feed", &["A-IM: vcdiff", &format!("If-None-Match: {current}")]);
    assert_eq!(r.status, 304);

    let metrics = get(&p.admin, "/metrics", &[]);
    let text = String::from_utf8(metrics.body()).unwrap();
    for line in [
        "tower_delta_responses_total{outcome=\"delta\"} 1",
        "tower_delta_responses_total{outcome=\"not_modified\"} 1",
        "tower_delta_responses_total{outcome=\"full\"} 1",
        "tower_delta_requests_total{class=\"2xx\"} 2",
        "tower_delta_requests_total{class=\"3xx\"} 1",
        "tower_delta_upstream_requests_total 3",
    ] {
        assert!(text.lines().any(|l| l == line), "{line} in\n{text}");
    }
    let value = |name: &str| -> u64 {
        text.lines().find_map(|l| l.strip_prefix(name)?.strip_prefix(' ')?.parse().ok()).unwrap()
    };
    assert_eq!(value("tower_delta_upstream_bytes_total"), (feed(1).len() + 2 * feed(2).len()) as u64);
    assert_eq!(value("tower_delta_client_bytes_total"), (feed(1).len() + delta.len()) as u64);
    assert!(value("tower_delta_store_bytes") > 0);
    // moka weighs the delta cache lazily: the gauge is there, its value may lag.
    assert!(text.contains("\ntower_delta_delta_cache_bytes "), "{text}");
    assert!(value("tower_delta_bytes_saved_total") > 0);
    assert_eq!(value("tower_delta_delta_bases_total{result=\"hit\"}"), 1);
    assert_eq!(value("tower_delta_deltas_total{source=\"computed\"}"), 1);
    // One upstream latency per forwarded request, in a histogram with fixed buckets.
    assert_eq!(value("tower_delta_upstream_latency_seconds_count"), 3);
    assert_eq!(value("tower_delta_upstream_latency_seconds_bucket{le=\"+Inf\"}"), 3);
    assert_eq!(value("tower_delta_upstream_latency_seconds_bucket{le=\"10\"}"), 3, "a loopback upstream is fast");
    assert!(text.contains("# TYPE tower_delta_upstream_latency_seconds histogram\n"), "{text}");
    assert!(text.contains("\ntower_delta_upstream_latency_seconds_sum "), "{text}");
    assert_eq!(value("tower_delta_store_max_bytes"), 256 << 20);
}

#[test]
fn the_store_stays_within_its_bound_and_counts_evictions() {
    let up = upstream();
    up.state.version.store(3, Ordering::SeqCst);
    let p = proxy(&url(&up), &["--store-bytes", "30000"]);
    for i in 0..20 {
        assert_eq!(get(&p.addr, &format!("/feed?copy={i}"), &[]).body(), feed(3));
    }
    let text = String::from_utf8(get(&p.admin, "/metrics", &[]).body()).unwrap();
    assert!(metric(&text, "tower_delta_store_bytes") <= 30000, "{text}");
    assert_eq!(metric(&text, "tower_delta_store_max_bytes"), 30000);
    assert!(metric(&text, "tower_delta_store_evictions_total") >= 15, "{text}");
    assert!(text.contains("\ntower_delta_delta_cache_evictions_total 0\n"), "{text}");
}

#[test]
fn no_transform_and_gzip_responses_pass_through_untouched() {
    let up = upstream();
    let p = proxy(&url(&up), &[]);
    for (path, etag) in [("/no-transform", "\"up-1\""), ("/gzip", "\"gz-1\"")] {
        let direct = get(&up.addr.to_string(), path, &["Accept-Encoding: gzip"]);
        let inm = format!("If-None-Match: {etag}");
        for extra in [vec![], vec!["A-IM: vcdiff, gzip", inm.as_str()]] {
            let mut headers = vec!["Accept-Encoding: gzip"];
            headers.extend(extra);
            let r = get(&p.addr, path, &headers);
            assert_eq!(r.status, 200, "{path}");
            assert_eq!(r.header("etag"), Some(etag), "{path}: the upstream's tag, not one of ours");
            assert_eq!(r.header("im"), None);
            assert_eq!(r.header("content-encoding"), direct.header("content-encoding"));
            assert_eq!(r.header("cache-control"), direct.header("cache-control"));
            assert_eq!(r.body(), direct.body(), "{path}: byte for byte");
        }
    }
    assert_eq!(get(&up.addr.to_string(), "/gzip", &[]).body(), gzipped());
}

/// Reads from `stream` until `needle` has arrived, failing if it takes over 5 s.
fn read_until(stream: &mut TcpStream, seen: &mut Vec<u8>, needle: &[u8]) {
    stream.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    let mut buf = [0u8; 4096];
    while !seen.windows(needle.len()).any(|w| w == needle) {
        match stream.read(&mut buf) {
            Ok(0) => panic!("closed before {:?}", String::from_utf8_lossy(needle)),
            Ok(n) => seen.extend_from_slice(&buf[..n]),
            Err(e) => panic!("{:?} did not arrive before the upstream finished: {e}", String::from_utf8_lossy(needle)),
        }
    }
}

#[test]
fn chunked_and_sse_responses_stream_before_the_upstream_finishes() {
    let up = upstream();
    let p = proxy(&url(&up), &[]);
    for (path, first, whole) in [
        ("/chunked", "first chunk\n", "first chunk\nsecond chunk\n"),
        ("/sse", "data: one\n\n", "data: one\n\ndata: two\n\n"),
    ] {
        let mut stream = TcpStream::connect(&p.addr).unwrap();
        write!(stream, "GET {path} HTTP/1.1\r\nHost: test\r\nConnection: close\r\n\r\n").unwrap();
        let mut seen = Vec::new();
        // The upstream holds its second part back until we have the first: a proxy that
        // buffered would never deliver it.
        read_until(&mut stream, &mut seen, first.as_bytes());
        up.state.release.notify_one();
        stream.read_to_end(&mut seen).unwrap();
        let r = parse(&seen);
        assert_eq!(r.status, 200);
        assert!(r.chunked(), "{path}: no length known, so chunked to the client");
        assert_eq!(r.body(), whole.as_bytes());
        if path == "/sse" {
            assert_eq!(r.header("content-type"), Some("text/event-stream"));
        }
    }
}

#[test]
fn a_refused_upstream_is_502_quickly_and_not_ready() {
    let p = proxy(&closed_port(), &[]);
    let started = Instant::now();
    let r = get(&p.addr, "/anything", &[]);
    assert_eq!(r.status, 502);
    assert!(started.elapsed() < Duration::from_secs(2), "took {:?}", started.elapsed());
    assert_eq!(get(&p.admin, "/healthz", &[]).status, 200, "alive even so");
    assert_eq!(get(&p.admin, "/readyz", &[]).status, 503);
    let text = String::from_utf8(get(&p.admin, "/metrics", &[]).body()).unwrap();
    assert!(text.contains("tower_delta_upstream_errors_total{kind=\"connect\"} 1\n"), "{text}");
    assert!(text.contains("tower_delta_requests_total{class=\"5xx\"} 1\n"), "{text}");
}

#[test]
fn a_slow_upstream_is_504_after_the_timeout() {
    let up = upstream();
    let p = proxy(&url(&up), &["--upstream-timeout", "1s"]);
    let started = Instant::now();
    let r = get(&p.addr, "/slow", &[]);
    assert_eq!(r.status, 504);
    let took = started.elapsed();
    assert!(took >= Duration::from_millis(900) && took < Duration::from_millis(2500), "took {took:?}");
    let text = String::from_utf8(get(&p.admin, "/metrics", &[]).body()).unwrap();
    assert!(text.contains("tower_delta_upstream_errors_total{kind=\"timeout\"} 1\n"), "{text}");
}

#[test]
fn an_upstream_reset_mid_body_aborts_the_client_connection() {
    let up = upstream();
    let p = proxy(&url(&up), &[]);
    // Content-Length 1000, 100 bytes, then the upstream aborts. The delta layer buffers such a
    // response (it is eligible), so the break shows before any byte went out: hyper then closes
    // the connection without a response. Should the head have gone out, the body must be short.
    let bytes = exchange(&p.addr, "GET /reset HTTP/1.1\r\nHost: test\r\nConnection: close\r\n\r\n");
    if bytes.windows(4).any(|w| w == b"\r\n\r\n") {
        let r = parse(&bytes);
        assert_eq!(r.header("content-length"), Some("1000"));
        assert!(r.raw.len() < 1000, "the body must end short of its declared length");
    } else {
        assert!(!bytes.starts_with(b"HTTP/1.1 2"), "no success without a complete head: {bytes:?}");
    }
    // Chunked: streamed through, and the last chunk never comes.
    let r = get(&p.addr, "/reset-chunked", &[]);
    assert_eq!(r.status, 200);
    assert!(r.chunked());
    assert!(String::from_utf8_lossy(&r.raw).contains("the only chunk"), "what did arrive was streamed");
    assert_eq!(dechunk(&r.raw), None, "no last chunk: the client can tell the body is incomplete");
    let text = String::from_utf8(get(&p.admin, "/metrics", &[]).body()).unwrap();
    assert!(text.contains("tower_delta_upstream_errors_total{kind=\"reset\"} 2\n"), "{text}");
}

#[test]
fn an_upstream_body_that_stalls_is_cut_off_after_the_read_timeout() {
    let up = upstream();
    let p = proxy(&url(&up), &["--upstream-read-timeout", "1s"]);
    // /chunked sends its first chunk, then waits for a release that never comes.
    let started = std::time::Instant::now();
    let r = get(&p.addr, "/chunked", &[]);
    assert!(started.elapsed() < Duration::from_secs(20), "cut off, not left hanging");
    assert_eq!(r.status, 200);
    assert!(String::from_utf8_lossy(&r.raw).contains("first chunk"), "what did arrive was streamed");
    assert_eq!(dechunk(&r.raw), None, "no last chunk: the client can tell the body is incomplete");
    let text = String::from_utf8(get(&p.admin, "/metrics", &[]).body()).unwrap();
    assert!(text.contains("tower_delta_upstream_errors_total{kind=\"reset\"} 1\n"), "{text}");
}

#[test]
fn a_long_upload_is_not_a_slow_upstream_and_a_stalled_one_is_cut_off() {
    let up = upstream();
    let p = proxy(&url(&up), &["--upstream-timeout", "1s", "--upstream-read-timeout", "1s"]);
    let upload = |chunks: usize, then_stall: bool| {
        let mut stream = std::net::TcpStream::connect(&p.addr).unwrap();
        stream.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
        let head = "POST /upload HTTP/1.1\r\nHost: test\r\nConnection: close\r\nTransfer-Encoding: chunked\r\n\r\n";
        stream.write_all(head.as_bytes()).unwrap();
        for _ in 0..chunks {
            stream.write_all(b"400\r\n").unwrap();
            stream.write_all(&[b'u'; 0x400]).unwrap();
            stream.write_all(b"\r\n").unwrap();
            // Each gap under the read timeout, all of them together over the head timeout.
            std::thread::sleep(Duration::from_millis(600));
        }
        if !then_stall {
            stream.write_all(b"0\r\n\r\n").unwrap();
        }
        let mut bytes = Vec::new();
        let _ = stream.read_to_end(&mut bytes);
        parse(&bytes)
    };
    let r = upload(4, false);
    assert_eq!(r.status, 200, "2.4 s of upload against a 1 s head timeout: {:?}", String::from_utf8_lossy(&r.raw));
    assert_eq!(r.body(), b"received 4096\n");
    let r = upload(1, true);
    assert_eq!(r.status, 408, "{:?}", r.headers);
}

#[test]
fn a_chunked_get_body_reaches_the_upstream_and_a_broken_upload_is_the_clients_400() {
    let up = upstream();
    let p = proxy(&url(&up), &[]);
    let r = send(
        &p.addr,
        "GET /upload HTTP/1.1\r\nHost: test\r\nConnection: close\r\nTransfer-Encoding: chunked\r\n\r\n5\r\nhello\r\n0\r\n\r\n",
    );
    assert_eq!((r.status, r.body()), (200, b"received 5\n".to_vec()));
    // Chunked framing that breaks off: the client's fault, not an upstream failure.
    let r = send(
        &p.addr,
        "POST /upload HTTP/1.1\r\nHost: test\r\nConnection: close\r\nTransfer-Encoding: chunked\r\n\r\n5\r\nhelloXX",
    );
    assert_eq!(r.status, 400, "{:?}", String::from_utf8_lossy(&r.raw));
    let text = String::from_utf8(get(&p.admin, "/metrics", &[]).body()).unwrap();
    assert!(!text.contains("tower_delta_upstream_errors_total{kind=\"other\"} 1"), "{text}");
}

#[test]
fn an_upstream_that_stops_reading_an_upload_is_504_after_the_read_timeout() {
    // Accepts, reads the request head, then never reads again: the upload fills the socket
    // buffers and stops.
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let upstream = format!("http://{}", listener.local_addr().unwrap());
    std::thread::spawn(move || {
        let mut held = Vec::new();
        for mut stream in listener.incoming().flatten() {
            let mut head = [0u8; 1024];
            let _ = stream.read(&mut head);
            held.push(stream);
        }
    });
    let p = proxy(&upstream, &["--upstream-timeout", "1s", "--upstream-read-timeout", "1s"]);
    let mut client = TcpStream::connect(&p.addr).unwrap();
    client.set_read_timeout(Some(Duration::from_secs(15))).unwrap();
    let size = 64 << 20;
    let head = format!("POST /upload HTTP/1.1\r\nHost: test\r\nContent-Length: {size}\r\nConnection: close\r\n\r\n");
    client.write_all(head.as_bytes()).unwrap();
    let mut writer = client.try_clone().unwrap();
    // The body, from another thread: it blocks once every buffer on the way is full.
    std::thread::spawn(move || {
        let chunk = vec![b'u'; 1 << 16];
        for _ in 0..size / chunk.len() {
            if writer.write_all(&chunk).is_err() {
                return;
            }
        }
    });
    let mut bytes = Vec::new();
    let mut buf = [0u8; 4096];
    while !bytes.windows(4).any(|w| w == b"\r\n\r\n") {
        match client.read(&mut buf) {
            Ok(0) | Err(_) => break,
            Ok(n) => bytes.extend_from_slice(&buf[..n]),
        }
    }
    assert!(bytes.starts_with(b"HTTP/1.1 504"), "{:?}", String::from_utf8_lossy(&bytes));
}

#[test]
fn an_upstream_500_passes_through() {
    let up = upstream();
    let p = proxy(&url(&up), &[]);
    let r = get(&p.addr, "/500", &[]);
    assert_eq!(r.status, 500);
    assert_eq!(r.body(), b"boom\n");
    assert_eq!(r.header("via"), Some("1.1 tower-delta"));
}

/// A reverse proxy opens no tunnels: CONNECT is answered here, never sent upstream.
#[test]
fn connect_is_refused_and_never_reaches_the_upstream() {
    let up = upstream();
    let p = proxy(&url(&up), &[]);
    let r = send(&p.addr, "CONNECT 10.0.0.5:22 HTTP/1.1\r\nHost: 10.0.0.5:22\r\nConnection: close\r\n\r\n");
    assert_eq!(r.status, 501);
    // The proxy's own answer (a forwarded CONNECT would bring the upstream's).
    assert!(String::from_utf8_lossy(&r.body()).contains("not forwarded by this reverse proxy"));
    assert_eq!(get(&p.addr, "/500", &[]).status, 500, "the proxy still forwards");
}

/// Under a base path, a target with a `..` segment would reach outside it once the upstream
/// resolves it: it is refused, however it is spelt; other targets go on under the base.
#[test]
fn dot_segments_cannot_climb_out_of_the_upstream_base_path() {
    let up = upstream();
    let p = proxy(&format!("{}/app", url(&up)), &[]);
    for target in ["/../admin", "/%2e%2e/admin", "/a/./b"] {
        let r = send(&p.addr, &format!("GET {target} HTTP/1.1\r\nHost: test\r\nConnection: close\r\n\r\n"));
        assert_eq!(r.status, 400, "{target}");
    }
    assert_ne!(get(&p.addr, "/fine", &[]).status, 400);
}

#[test]
fn the_admin_port_answers_health_and_readiness() {
    let up = upstream();
    let p = proxy(&url(&up), &[]);
    let r = get(&p.admin, "/healthz", &[]);
    assert_eq!((r.status, r.body()), (200, b"ok\n".to_vec()));
    assert_eq!(get(&p.admin, "/readyz", &[]).status, 200);
    let m = get(&p.admin, "/metrics", &[]);
    assert!(m.header("content-type").is_some_and(|v| v.starts_with("text/plain; version=0.0.4")));
    let text = String::from_utf8(m.body()).unwrap();
    assert!(text.contains("# TYPE tower_delta_requests_total counter\n"), "{text}");
    assert_eq!(get(&p.admin, "/feed", &[]).status, 404, "the admin port does not proxy");
}

#[test]
fn sigterm_drains_in_flight_requests_then_exits_zero() {
    let up = upstream();
    let mut p = proxy(&url(&up), &[]);
    let addr = p.addr.clone();
    let in_flight = std::thread::spawn(move || get(&addr, "/slow", &[]));
    std::thread::sleep(Duration::from_millis(500));
    let pid = p.child.id().to_string();
    assert!(Command::new("kill").args(["-TERM", &pid]).status().unwrap().success());
    let r = in_flight.join().unwrap();
    assert_eq!((r.status, r.body()), (200, b"late\n".to_vec()), "the in-flight request finished");
    let started = Instant::now();
    let status = loop {
        if let Some(status) = p.child.try_wait().unwrap() {
            break status;
        }
        assert!(started.elapsed() < Duration::from_secs(5), "still running after SIGTERM");
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(status.success(), "{status:?}");
    assert!(TcpStream::connect(&p.addr).is_err(), "no longer accepting");
}

#[test]
fn a_weak_upstream_etag_is_replaced_by_a_strong_one_that_deltas_work_from() {
    let up = upstream();
    let p = proxy(&url(&up), &[]);
    let v1 = get(&p.addr, "/weak", &[]);
    let etag = v1.header("etag").unwrap().to_owned();
    assert!(!etag.starts_with("W/"), "a weak tag cannot name a delta base: {etag}");
    assert_eq!(etag, tower_delta::store::StrongTag::of(&v1.body()).header_value());
    up.state.version.store(2, Ordering::SeqCst);
    let r = get(&p.addr, "/weak", &["A-IM: vcdiff", &format!("If-None-Match: {etag}")]);
    assert_eq!(r.status, 226);
    assert_eq!(xdelta3_apply(&v1.body(), &r.body()), feed(2));
    // The upstream's own weak tag is no base either.
    let r = get(&p.addr, "/weak", &["A-IM: vcdiff", "If-None-Match: W/\"v1\""]);
    assert_eq!(r.status, 200);
}

#[test]
fn a_body_cut_off_by_the_upstream_is_never_kept_as_a_delta_base() {
    let up = upstream();
    let p = proxy(&url(&up), &[]);
    let cut = exchange(&p.addr, "GET /flaky HTTP/1.1\r\nHost: test\r\nConnection: close\r\n\r\n");
    assert!(!String::from_utf8_lossy(&cut).contains(&"x".repeat(1000)), "the client never got a whole body");
    up.state.version.store(2, Ordering::SeqCst);
    // Had the 100 bytes that arrived been stored, this client's tag for them would be a base
    // and the whole body a tiny 226 against it.
    let partial = tower_delta::store::StrongTag::of("x".repeat(100).as_bytes()).header_value();
    let r = get(&p.addr, "/flaky", &["A-IM: vcdiff", &format!("If-None-Match: {partial}")]);
    assert_eq!(r.status, 200, "headers {:?}", r.headers);
    assert_eq!(r.body(), "x".repeat(1000).into_bytes());
    // The whole instance is a base from now on.
    let whole = r.header("etag").unwrap().to_owned();
    let r = get(&p.addr, "/flaky", &["A-IM: vcdiff", &format!("If-None-Match: {whole}")]);
    assert_eq!(r.status, 304);
}

fn dictionary_headers(dictionary: &[u8]) -> [String; 2] {
    [
        format!("Available-Dictionary: {}", tower_delta::dictionary::DictionaryHash::of(dictionary).to_header_value()),
        "Accept-Encoding: gzip, br, zstd, dcb, dcz".to_owned(),
    ]
}

fn get_from(addr: &str, host: &str, path: &str, extra: &[String]) -> Wire {
    let mut request = format!("GET {path} HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n");
    for h in extra {
        request.push_str(h);
        request.push_str("\r\n");
    }
    request.push_str("\r\n");
    send(addr, &request)
}

fn metric(text: &str, name: &str) -> u64 {
    text.lines()
        .find_map(|l| l.strip_prefix(name)?.strip_prefix(' ')?.parse().ok())
        .unwrap_or_else(|| panic!("{name} in\n{text}"))
}

#[test]
fn a_use_as_dictionary_pattern_makes_dictionaries_and_the_next_lod_comes_dcz_compressed_for_the_zstd_cli() {
    let up = upstream();
    let p = proxy(
        &url(&up),
        &["--use-as-dictionary", "/lod/*", "--use-as-dictionary", "/lod/special/*", "--dictionary-max-age", "120"],
    );
    let first = get_from(&p.addr, "localhost", "/lod/1", &[]);
    assert_eq!(first.status, 200);
    assert_eq!(first.body(), lod(1));
    assert_eq!(first.header("use-as-dictionary"), Some("match=\"/lod/*\""));
    assert!(first.all("cache-control").iter().any(|v| v.contains("max-age=120")), "a dictionary needs freshness");
    assert!(first.all("vary").iter().any(|v| v.contains("available-dictionary")), "{:?}", first.headers);
    // Not matching any pattern: no announcement.
    assert_eq!(get_from(&p.addr, "localhost", "/feed", &[]).header("use-as-dictionary"), None);

    let dir = Scratch::new("proxy-dcz");
    let r = get_from(&p.addr, "localhost:8081", "/lod/2", &dictionary_headers(&lod(1)));
    assert_eq!(r.status, 200, "{:?}", r.headers);
    assert_eq!(r.header("content-encoding"), Some("dcz"));
    assert!(r.all("cache-control").iter().any(|v| v.contains("private")), "{:?}", r.headers);
    let direct = get(&up.addr.to_string(), "/lod/2", &[]).body();
    let encoded = r.body();
    assert!(encoded.len() < direct.len() / 4, "{} of {}", encoded.len(), direct.len());
    assert_eq!(zstd_cli_decode_dcz(&dir, &lod(1), &encoded).unwrap(), direct);

    // The same request from a host that is not loopback, over plain HTTP: identity.
    let r = get_from(&p.addr, "example.com", "/lod/2", &dictionary_headers(&lod(1)));
    assert_eq!(r.header("content-encoding"), None);
    assert_eq!(r.body(), direct);
    // A dictionary the proxy never served: identity, counted as a miss.
    let r = get_from(&p.addr, "localhost", "/lod/3", &dictionary_headers(b"never served"));
    assert_eq!(r.header("content-encoding"), None);

    let text = String::from_utf8(get(&p.admin, "/metrics", &[]).body()).unwrap();
    assert_eq!(metric(&text, "tower_delta_dictionary_responses_total{outcome=\"dcz\"}"), 1);
    assert_eq!(metric(&text, "tower_delta_dictionary_lookups_total{result=\"hit\"}"), 1);
    assert_eq!(metric(&text, "tower_delta_dictionary_lookups_total{result=\"miss\"}"), 1);
    assert_eq!(metric(&text, "tower_delta_dictionary_lookups_total{result=\"refused\"}"), 1);
    assert!(metric(&text, "tower_delta_dictionaries_registered_total") >= 3);
    assert_eq!(metric(&text, "tower_delta_dictionary_bytes_saved_total"), (direct.len() - encoded.len()) as u64);
}

#[test]
fn an_upstreams_own_use_as_dictionary_is_honoured_and_deltas_still_pass_through() {
    let up = upstream();
    let p = proxy(&url(&up), &["--dictionaries", "always"]);
    let first = get_from(&p.addr, "example.com", "/own/1", &[]);
    assert_eq!(first.header("use-as-dictionary"), Some("match=\"/own/*\", id=\"upstream\""));
    let dir = Scratch::new("proxy-own");
    let r = get_from(&p.addr, "example.com", "/own/2", &dictionary_headers(&first.body()));
    assert_eq!(r.header("content-encoding"), Some("dcz"), "`always` trusts a TLS terminator in front");
    assert_eq!(zstd_cli_decode_dcz(&dir, &lod(1), &r.body()).unwrap(), lod(2));

    // A 226 is not a 200: the dictionary layer leaves it alone, even when a dictionary is
    // offered too.
    let v1 = get_from(&p.addr, "example.com", "/feed", &[]);
    up.state.version.store(2, Ordering::SeqCst);
    let mut extra = dictionary_headers(&lod(1)).to_vec();
    extra.extend(["A-IM: vcdiff".to_owned(), format!("If-None-Match: {}", v1.header("etag").unwrap())]);
    let r = get_from(&p.addr, "example.com", "/feed", &extra);
    assert_eq!(r.status, 226);
    assert_eq!(r.header("content-encoding"), None);
    assert_eq!(xdelta3_apply(&v1.body(), &r.body()), feed(2));
}

#[test]
fn dictionaries_off_leaves_the_layer_out() {
    let up = upstream();
    let p = proxy(&url(&up), &["--dictionaries", "off", "--use-as-dictionary", "/lod/*"]);
    let first = get_from(&p.addr, "localhost", "/lod/1", &[]);
    assert_eq!(first.header("use-as-dictionary"), None);
    let r = get_from(&p.addr, "localhost", "/lod/2", &dictionary_headers(&lod(1)));
    assert_eq!(r.header("content-encoding"), None);
    assert_eq!(r.body(), lod(2));
    let text = String::from_utf8(get(&p.admin, "/metrics", &[]).body()).unwrap();
    assert!(!text.contains("tower_delta_dictionary_"), "{text}");
}

#[test]
fn a_pattern_that_is_not_a_literal_prefix_is_refused_by_name() {
    for (pattern, why) in [
        ("/lod/:id", "does not end in *"),
        ("/lod/:id/*", "\':\' is URL Pattern syntax"),
        ("/lod/(\\d+)*", "\'(\' is URL Pattern syntax"),
        ("lod/*", "starting with /"),
        ("/a b/*", "cannot appear in a URL path"),
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_tower-delta"))
            .args(["proxy", "--upstream", "http://127.0.0.1:9", "--listen", "127.0.0.1:0", "--admin", "127.0.0.1:0"])
            .args(["--use-as-dictionary", pattern])
            .output()
            .unwrap();
        assert!(!out.status.success(), "{pattern} accepted");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(
            stderr.contains(why) && stderr.contains("only a literal path prefix ending in *"),
            "{pattern}: {stderr}"
        );
    }
}

#[test]
fn trailers_pass_both_ways() {
    let up = upstream();
    let p = proxy(&url(&up), &[]);
    let bytes = exchange(
        &p.addr,
        "POST /trailers HTTP/1.1\r\nHost: test\r\nConnection: close\r\nTransfer-Encoding: chunked\r\n\
         Trailer: x-req-sum\r\nTE: trailers\r\n\r\n5\r\nhello\r\n0\r\nx-req-sum: abc123\r\n\r\n",
    );
    let r = parse(&bytes);
    assert_eq!(r.status, 200);
    assert!(r.chunked());
    assert_eq!(r.header("trailer"), Some("x-checksum"));
    assert_eq!(r.body(), b"hello");
    let text = String::from_utf8_lossy(&r.raw);
    assert!(
        text.ends_with("0\r\nx-checksum: abc123\r\n\r\n"),
        "the request's trailer came back as the upstream's: {text:?}"
    );
}

/// A raw-TCP upstream that switches to an echo protocol on any request and echoes bytes until
/// the client closes; it reports the request head it saw.
fn echo_upstream() -> (String, mpsc::UnboundedReceiver<String>) {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = format!("http://{}", listener.local_addr().unwrap());
    let (tx, rx) = mpsc::unbounded_channel();
    std::thread::spawn(move || {
        for stream in listener.incoming() {
            let Ok(mut stream) = stream else { continue };
            let tx = tx.clone();
            std::thread::spawn(move || {
                let mut head = Vec::new();
                let mut byte = [0u8; 1];
                while !head.ends_with(b"\r\n\r\n") {
                    if stream.read(&mut byte).unwrap_or(0) == 0 {
                        return;
                    }
                    head.push(byte[0]);
                }
                let _ = tx.send(String::from_utf8_lossy(&head).into_owned());
                let _ = stream
                    .write_all(b"HTTP/1.1 101 Switching Protocols\r\nConnection: Upgrade\r\nUpgrade: echo\r\n\r\n");
                let mut buf = [0u8; 1024];
                loop {
                    match stream.read(&mut buf) {
                        Ok(0) | Err(_) => return,
                        Ok(n) => {
                            if stream.write_all(&buf[..n]).is_err() {
                                return;
                            }
                        }
                    }
                }
            });
        }
    });
    (addr, rx)
}

#[test]
fn an_upgrade_the_upstream_accepts_becomes_a_tunnel() {
    let (upstream, mut heads) = echo_upstream();
    let p = proxy(&upstream, &[]);
    let mut stream = TcpStream::connect(&p.addr).unwrap();
    stream
        .write_all(b"GET /ws HTTP/1.1\r\nHost: test\r\nConnection: keep-alive, Upgrade\r\nUpgrade: echo\r\n\r\n")
        .unwrap();
    let mut seen = Vec::new();
    read_until(&mut stream, &mut seen, b"\r\n\r\n");
    let r = parse(&seen);
    assert_eq!(r.status, 101, "{:?}", r.headers);
    assert_eq!(r.header("upgrade"), Some("echo"));
    assert!(r.header("connection").is_some_and(|v| v.eq_ignore_ascii_case("upgrade")));
    let head = heads.blocking_recv().unwrap().to_ascii_lowercase();
    assert!(head.contains("\r\nupgrade: echo\r\n") && head.contains("\r\nconnection: upgrade\r\n"), "{head}");
    assert!(!head.contains("keep-alive"), "the client's other connection options stay on its hop: {head}");
    for message in [&b"ping"[..], b"a longer message, twice", &[0u8, 255, 13, 10]] {
        stream.write_all(message).unwrap();
        let mut echoed = vec![0u8; message.len()];
        stream.read_exact(&mut echoed).unwrap();
        assert_eq!(echoed, message);
    }
    drop(stream);
    let text = String::from_utf8(get(&p.admin, "/metrics", &[]).body()).unwrap();
    assert_eq!(metric(&text, "tower_delta_upgrades_total"), 1);
}

/// A tunnel through the proxy to the echo upstream, switched and checked.
fn open_tunnel(p: &ProxyProcess) -> TcpStream {
    let mut stream = TcpStream::connect(&p.addr).unwrap();
    stream.write_all(b"GET /ws HTTP/1.1\r\nHost: test\r\nConnection: Upgrade\r\nUpgrade: echo\r\n\r\n").unwrap();
    let mut seen = Vec::new();
    read_until(&mut stream, &mut seen, b"\r\n\r\n");
    assert_eq!(parse(&seen).status, 101);
    echo(&mut stream, b"open");
    stream
}

fn echo(stream: &mut TcpStream, message: &[u8]) {
    stream.write_all(message).unwrap();
    let mut echoed = vec![0u8; message.len()];
    stream.read_exact(&mut echoed).unwrap();
    assert_eq!(echoed, message);
}

fn exited_within(p: &mut ProxyProcess, limit: Duration) -> Option<std::process::ExitStatus> {
    let started = Instant::now();
    while started.elapsed() < limit {
        if let Some(status) = p.child.try_wait().unwrap() {
            return Some(status);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    None
}

/// SIGTERM with a tunnel open: the proxy stops accepting but keeps the tunnel working for the
/// grace period, exits as soon as the tunnel closes; a tunnel still open at the deadline is cut.
#[test]
fn a_graceful_shutdown_waits_for_open_tunnels_up_to_the_grace() {
    let (upstream, _heads) = echo_upstream();
    let mut p = proxy(&upstream, &["--shutdown-grace", "30"]);
    let mut tunnel = open_tunnel(&p);
    let text = String::from_utf8(get(&p.admin, "/metrics", &[]).body()).unwrap();
    assert_eq!(metric(&text, "tower_delta_upgrades_open"), 1);
    let pid = p.child.id().to_string();
    assert!(Command::new("kill").args(["-TERM", &pid]).status().unwrap().success());
    assert_eq!(exited_within(&mut p, Duration::from_millis(700)), None, "the tunnel is still open");
    echo(&mut tunnel, b"still there after SIGTERM");
    assert!(TcpStream::connect(&p.addr).is_err(), "no longer accepting");
    drop(tunnel);
    let status = exited_within(&mut p, Duration::from_secs(10)).expect("exits once the tunnel closed");
    assert!(status.success(), "{status:?}");

    let mut p = proxy(&upstream, &["--shutdown-grace", "1"]);
    let mut tunnel = open_tunnel(&p);
    let pid = p.child.id().to_string();
    assert!(Command::new("kill").args(["-TERM", &pid]).status().unwrap().success());
    let status = exited_within(&mut p, Duration::from_secs(10)).expect("exits at the deadline");
    assert!(status.success(), "{status:?}");
    tunnel.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    let mut buf = [0u8; 8];
    let cut = tunnel.write_all(b"x").is_err() || matches!(tunnel.read(&mut buf), Ok(0) | Err(_));
    assert!(cut, "the tunnel ends with the process");

    // A second signal during the drain: exits at once, whatever the grace.
    let mut p = proxy(&upstream, &["--shutdown-grace", "60"]);
    let _tunnel = open_tunnel(&p);
    let pid = p.child.id().to_string();
    assert!(Command::new("kill").args(["-TERM", &pid]).status().unwrap().success());
    assert_eq!(exited_within(&mut p, Duration::from_millis(500)), None, "draining");
    assert!(Command::new("kill").args(["-TERM", &pid]).status().unwrap().success());
    let status = exited_within(&mut p, Duration::from_secs(5)).expect("the second signal stops it");
    assert!(status.success(), "{status:?}");
}

#[test]
fn an_upgrade_the_upstream_ignores_is_an_ordinary_response() {
    let up = upstream();
    let p = proxy(&url(&up), &[]);
    let r = get(&p.addr, "/echo", &["Connection: Upgrade", "Upgrade: websocket"]);
    assert_eq!(r.status, 200);
    let seen = String::from_utf8(r.body()).unwrap();
    assert!(seen.contains("upgrade: websocket\n"), "the upgrade was asked for: {seen}");
    assert_eq!(r.header("upgrade"), None);
}

#[test]
fn a_config_file_sets_every_flag_and_flags_and_environment_override_it() {
    let up = upstream();
    let dir = Scratch::new("proxy-config");
    let config = dir.file(
        "proxy.toml",
        format!(
            "upstream = \"{}\"\nlisten = \"127.0.0.1:0\"\nadmin = \"127.0.0.1:0\"\nstore-bytes = 100000\n\
             delta-cache-bytes = 200000\nmax-body = 1000000\nupstream-timeout = \"5s\"\nrewrite-host = true\n\
             shutdown-grace = 2\nmax-connections = 100\ndictionaries = \"loopback\"\nuse-as-dictionary = [\"/lod/*\"]\n\
             dictionary-bytes = 300000\n",
            url(&up)
        )
        .as_bytes(),
    );
    let config = config.to_str().unwrap();
    let p = proxy_with(&["--config", config], &[]);
    let echo = String::from_utf8(get(&p.addr, "/echo", &[]).body()).unwrap();
    assert!(echo.contains(&format!("host: {}\n", up.addr)), "rewrite-host from the file: {echo}");
    let first = get_from(&p.addr, "localhost", "/lod/1", &[]);
    assert_eq!(first.header("use-as-dictionary"), Some("match=\"/lod/*\""));
    let text = String::from_utf8(get(&p.admin, "/metrics", &[]).body()).unwrap();
    assert_eq!(metric(&text, "tower_delta_store_max_bytes"), 100000);
    drop(p);

    // A flag beats the file, and so does the environment.
    let p = proxy_with(&["--config", config, "--store-bytes", "5000", "--rewrite-host=false"], &[]);
    let text = String::from_utf8(get(&p.admin, "/metrics", &[]).body()).unwrap();
    assert_eq!(metric(&text, "tower_delta_store_max_bytes"), 5000);
    assert!(String::from_utf8(get(&p.addr, "/echo", &[]).body()).unwrap().contains("host: test\n"));
    drop(p);
    let p =
        proxy_with(&["--config", config], &[("TOWER_DELTA_STORE_BYTES", "7000"), ("TOWER_DELTA_DICTIONARIES", "off")]);
    let text = String::from_utf8(get(&p.admin, "/metrics", &[]).body()).unwrap();
    assert_eq!(metric(&text, "tower_delta_store_max_bytes"), 7000);
    assert!(!text.contains("tower_delta_dictionary_"), "dictionaries off from the environment");
}

#[test]
fn with_compress_uncompressed_upstream_responses_go_out_brotli_and_still_get_deltas() {
    let up = upstream();
    let p = proxy(&url(&up), &["--compress", "--dictionaries", "off"]);
    let direct = get(&up.addr.to_string(), "/feed", &[]).body();
    let r = get(&p.addr, "/feed", &["Accept-Encoding: gzip, br"]);
    assert_eq!(r.header("content-encoding"), Some("br"));
    let dir = Scratch::new("proxy-compress");
    assert_eq!(google_brotli_decode(&dir, &r.body()).unwrap(), direct);
    let tag = r.header("etag").unwrap().trim_start_matches("W/").to_owned();
    // The identity tag still names a delta base; the delta itself is never content-coded.
    up.state.version.store(2, Ordering::SeqCst);
    let d = get(&p.addr, "/feed", &["Accept-Encoding: gzip, br", "A-IM: vcdiff", &format!("If-None-Match: {tag}")]);
    assert_eq!(d.status, 226, "{:?}", d.headers);
    assert_eq!(d.header("content-encoding"), None);
    assert_eq!(xdelta3_apply(&direct, &d.body()), get(&up.addr.to_string(), "/feed", &[]).body());
    // Counted as plain compression, not as sent uncompressed.
    let text = String::from_utf8(get(&p.admin, "/metrics", &[]).body()).unwrap();
    assert_eq!(metric(&text, "tower_delta_dictionary_responses_total{outcome=\"plain\"}"), 1, "{text}");
    assert_eq!(metric(&text, "tower_delta_dictionary_responses_total{outcome=\"identity\"}"), 0, "{text}");
    // Off by default.
    let p = proxy(&url(&up), &[]);
    assert_eq!(get(&p.addr, "/feed", &["Accept-Encoding: gzip, br"]).header("content-encoding"), None);
}

#[test]
fn a_config_file_with_an_unknown_key_or_a_bad_value_is_refused_by_name() {
    let dir = Scratch::new("proxy-config-bad");
    for (text, names) in [
        ("upstream = \"http://127.0.0.1:9\"\nstore-byte = 1\n", vec!["unknown field `store-byte`"]),
        ("upstream = \"http://127.0.0.1:9\"\nuse-as-dictionary = [\"/a/:id\"]\n", vec!["use-as-dictionary", "/a/:id"]),
        ("upstream = \"http://127.0.0.1:9\"\nupstream-timeout = \"5 fortnights\"\n", vec!["upstream-timeout"]),
        (
            "upstream = \"http://127.0.0.1:9\"\nupstream-read-timeout = \"200h\"\n",
            vec!["upstream-read-timeout", "week"],
        ),
        ("upstream = \"http://127.0.0.1:9\"\nmax-connections = 3000000000000000000\n", vec!["max-connections"]),
        ("upstream = \"http://user:pw@127.0.0.1:9\"\n", vec!["user information"]),
        ("upstream = \"http://127.0.0.1:9\"\ndictionaries = \"sometimes\"\n", vec!["dictionaries", "sometimes"]),
        ("listen = \"127.0.0.1:0\"\n", vec!["no upstream"]),
    ] {
        let path = dir.file("bad.toml", text.as_bytes());
        let out = Command::new(env!("CARGO_BIN_EXE_tower-delta"))
            .args(["proxy", "--config", path.to_str().unwrap()])
            .env_remove("TOWER_DELTA_UPSTREAM")
            .output()
            .unwrap();
        assert!(!out.status.success(), "{text} accepted");
        let stderr = String::from_utf8_lossy(&out.stderr);
        for name in names {
            assert!(stderr.contains(name), "{text}: {stderr}");
        }
    }
}

#[test]
fn help_names_every_environment_variable() {
    let out = Command::new(env!("CARGO_BIN_EXE_tower-delta")).args(["proxy", "--help"]).output().unwrap();
    let help = String::from_utf8_lossy(&out.stdout);
    for var in [
        "TOWER_DELTA_CONFIG",
        "TOWER_DELTA_UPSTREAM",
        "TOWER_DELTA_LISTEN",
        "TOWER_DELTA_ADMIN",
        "TOWER_DELTA_MAX_BODY",
        "TOWER_DELTA_STORE_BYTES",
        "TOWER_DELTA_DELTA_CACHE_BYTES",
        "TOWER_DELTA_UPSTREAM_TIMEOUT",
        "TOWER_DELTA_REWRITE_HOST",
        "TOWER_DELTA_SHUTDOWN_GRACE",
        "TOWER_DELTA_DICTIONARIES",
        "TOWER_DELTA_USE_AS_DICTIONARY",
        "TOWER_DELTA_DICTIONARY_BYTES",
    ] {
        assert!(help.contains(&format!("[env: {var}")), "{var} in\n{help}");
    }
}

#[test]
fn past_max_connections_a_client_waits_while_the_admin_port_still_answers() {
    use std::io::{Read, Write};
    let up = upstream();
    let p = proxy(&url(&up), &["--max-connections", "1"]);
    let request = b"GET /echo HTTP/1.1\r\nHost: test\r\n\r\n";
    let mut head = [0u8; 12];
    let mut first = std::net::TcpStream::connect(&p.addr).unwrap();
    first.write_all(request).unwrap();
    first.read_exact(&mut head).unwrap();
    assert_eq!(&head, b"HTTP/1.1 200");
    let mut second = std::net::TcpStream::connect(&p.addr).unwrap();
    second.write_all(request).unwrap();
    second.set_read_timeout(Some(std::time::Duration::from_millis(1500))).unwrap();
    let waited = second.read(&mut [0u8; 1]);
    assert!(waited.is_err(), "served past the limit: {waited:?}");
    assert_eq!(get(&p.admin, "/metrics", &[]).status, 200, "the admin port is not counted");
    drop(first);
    second.set_read_timeout(Some(std::time::Duration::from_secs(30))).unwrap();
    second.read_exact(&mut head).unwrap();
    assert_eq!(&head, b"HTTP/1.1 200");
}
