//! Load benchmark of `DeltaLayer` against bare hyper, with wrk as the load generator, all in
//! one run on loopback:
//!
//! 1. bare hyper serving the full instance, from one shared buffer and from a fresh copy per
//!    request (as a handler rendering a page makes);
//! 2. hyper + DeltaLayer answering plain GETs (200: buffer, tag, keep), both ways;
//! 3. hyper + DeltaLayer answering a delta request from its cache (226), both ways;
//!    (2 and 3 also with a fresh buffer carrying its own strong ETag, which the layer trusts);
//! 4. bare hyper serving a body as large as that 226 (the fair comparison for 3).
//!
//! Beside req/s, each row gives the CPU time the server process used per request, which does
//! not depend on how wrk and the servers shared the machine's cores.
//!
//! ```text
//! apt-get install -y wrk
//! cargo run --release --example layer_bench [SECONDS] [ROW]
//! ```
//!
//! With ROW, only the rows whose name contains it run (for profiling one path).

use bytes::Bytes;
use http::{Request, Response};
use http_body_util::Full;
use hyper::body::Incoming;
use hyper_util::rt::TokioIo;
use hyper_util::service::TowerToHyperService;
use std::convert::Infallible;
use std::io::{Read, Write};
use std::net::SocketAddr;
use std::process::Command;
use tokio::net::TcpListener;
use tower::ServiceBuilder;
use tower_delta::delta::DeltaLayer;

#[path = "support/instance.rs"]
mod support;
use support::instance;

async fn serve<S>(svc: S) -> SocketAddr
where
    S: tower::Service<Request<Incoming>, Response = Response<tower_delta::delta::DeltaBody<Full<Bytes>>>>
        + Clone
        + Send
        + 'static,
    S::Future: Send + 'static,
    S::Error: std::error::Error + Send + Sync + 'static,
{
    let listener = TcpListener::bind("127.0.0.1:0").await.expect("bind");
    let addr = listener.local_addr().expect("addr");
    tokio::spawn(async move {
        loop {
            let Ok((stream, _)) = listener.accept().await else { continue };
            let svc = TowerToHyperService::new(svc.clone());
            tokio::spawn(async move {
                let _ = hyper::server::conn::http1::Builder::new().serve_connection(TokioIo::new(stream), svc).await;
            });
        }
    });
    addr
}

/// Bare hyper serving `body` with `headers`; with `fresh`, a new copy of it per request, as the
/// layered services with `fresh` make, so that the copy is not counted as the layer's.
async fn serve_bare(body: Bytes, fresh: bool, headers: http::HeaderMap) -> SocketAddr {
    let listener = TcpListener::bind("127.0.0.1:0").await.expect("bind");
    let addr = listener.local_addr().expect("addr");
    tokio::spawn(async move {
        loop {
            let Ok((stream, _)) = listener.accept().await else { continue };
            let body = body.clone();
            let headers = headers.clone();
            let svc = hyper::service::service_fn(move |_req: Request<Incoming>| {
                let body = if fresh { Bytes::from(body.to_vec()) } else { body.clone() };
                let mut response = Response::new(Full::new(body));
                if !headers.is_empty() {
                    *response.headers_mut() = headers.clone();
                }
                async move { Ok::<_, Infallible>(response) }
            });
            tokio::spawn(async move {
                let _ = hyper::server::conn::http1::Builder::new().serve_connection(TokioIo::new(stream), svc).await;
            });
        }
    });
    addr
}

/// CPU seconds this process (every server in it) has used so far, user and system, from
/// /proc/self/stat (USER_HZ ticks, 100 per second on Linux); 0 elsewhere.
fn own_cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let rest = stat.rfind(')').map_or("", |i| &stat[i + 2..]);
    let field = |i: usize| rest.split_whitespace().nth(i).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    (field(11) + field(12)) / 100.0
}

/// Runs wrk; returns (requests/s, MiB/s transferred (wrk's units are binary), server CPU µs
/// per request).
fn wrk(addr: SocketAddr, seconds: u32, headers: &[String]) -> (f64, f64, f64) {
    let cpu_before = own_cpu_seconds();
    let mut cmd = Command::new("wrk");
    cmd.args(["-t1", "-c16", &format!("-d{seconds}s")]);
    for h in headers {
        cmd.args(["-H", h]);
    }
    let out = cmd.arg(format!("http://{addr}/model")).output().expect("wrk is installed (apt-get install -y wrk)");
    let cpu = own_cpu_seconds() - cpu_before;
    let text = String::from_utf8_lossy(&out.stdout);
    // A row whose requests failed or were refused must not become a figure.
    for failure in ["Non-2xx or 3xx responses", "Socket errors"] {
        assert!(!text.contains(failure), "wrk against {addr} reported failures:\n{text}");
    }
    // "  123456 requests in 5.00s, 1.23GB read"
    let requests: f64 = text
        .lines()
        .find(|l| l.contains(" requests in "))
        .and_then(|l| l.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or(0.0);
    let field = |key: &str| -> f64 {
        let line =
            text.lines().find(|l| l.trim_start().starts_with(key)).unwrap_or_else(|| panic!("wrk output: {text}"));
        let value = line.split_whitespace().last().unwrap_or("0");
        let (num, unit) = value.split_at(value.find(|c: char| c.is_ascii_alphabetic()).unwrap_or(value.len()));
        let n: f64 = num.parse().unwrap_or(0.0);
        match unit {
            "KB" => n / 1024.0,
            "MB" => n,
            "GB" => n * 1024.0,
            _ => n,
        }
    };
    (field("Requests/sec:"), field("Transfer/sec:"), cpu * 1e6 / requests.max(1.0))
}

#[tokio::main]
async fn main() {
    let seconds: u32 = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(5);
    let (v1, v2) = (instance(1), instance(2));
    let tag1 = tower_delta::store::StrongTag::of(&v1);

    // `fresh`: the inner service builds a new buffer per request (as a handler rendering a
    // page does) instead of handing out one shared `Bytes` (as an in-memory file cache does).
    // `trust`: the inner service sends a strong ETag of its own and the layer trusts it (as
    // `serve` does), so it neither compares nor hashes the body.
    let etag = |body: &Bytes| http::HeaderValue::from_str(&tower_delta::store::StrongTag::of(body).header_value());
    let respond = move |body: Bytes, tag: Option<http::HeaderValue>| {
        let mut response = Response::new(Full::new(body));
        if let Some(tag) = tag {
            response.headers_mut().insert(http::header::ETAG, tag);
        }
        response
    };
    let layered = |body: Bytes, fresh: bool, trust: bool| {
        let tag = trust.then(|| etag(&body).expect("tag"));
        ServiceBuilder::new().layer(DeltaLayer::new().trust_inner_etag(trust)).service(tower::service_fn(
            move |_req: Request<Incoming>| {
                let body = if fresh { Bytes::from(body.to_vec()) } else { body.clone() };
                let tag = tag.clone();
                async move { Ok::<_, Infallible>(respond(body, tag)) }
            },
        ))
    };
    // The delta servers first serve v1 (so they hold it as a base), then v2.
    let flip = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let delta_server = |fresh: bool, trust: bool| {
        let f = flip.clone();
        let (a, b) = (v1.clone(), v2.clone());
        let (tag_a, tag_b) = (etag(&a).expect("tag"), etag(&b).expect("tag"));
        ServiceBuilder::new().layer(DeltaLayer::new().trust_inner_etag(trust)).service(tower::service_fn(
            move |_req: Request<Incoming>| {
                let second = f.load(std::sync::atomic::Ordering::Relaxed);
                let (body, tag) = if second { (b.clone(), tag_b.clone()) } else { (a.clone(), tag_a.clone()) };
                let body = if fresh { Bytes::from(body.to_vec()) } else { body };
                async move { Ok::<_, Infallible>(respond(body, trust.then_some(tag))) }
            },
        ))
    };

    let bare = serve_bare(v2.clone(), false, http::HeaderMap::new()).await;
    let bare_fresh = serve_bare(v2.clone(), true, http::HeaderMap::new()).await;
    let full = serve(layered(v2.clone(), false, false)).await;
    let full_fresh = serve(layered(v2.clone(), true, false)).await;
    let full_trusted = serve(layered(v2.clone(), true, true)).await;
    let delta = serve(delta_server(false, false)).await;
    let delta_fresh = serve(delta_server(true, false)).await;
    let delta_trusted = serve(delta_server(true, true)).await;
    // One request by hand: returns (status, body length, header fields but Date and framing).
    let probe = |addr: SocketAddr, headers: &[String]| {
        tokio::task::spawn_blocking({
            let headers = headers.to_vec();
            move || {
                let mut s = std::net::TcpStream::connect(addr).expect("connect");
                // The Host wrk sends: the layer's default scope keys instances by host as well.
                let mut req = format!("GET /model HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n");
                for h in &headers {
                    req.push_str(h);
                    req.push_str("\r\n");
                }
                req.push_str("\r\n");
                s.write_all(req.as_bytes()).expect("write");
                let mut out = Vec::new();
                s.read_to_end(&mut out).expect("read");
                let split = out.windows(4).position(|w| w == b"\r\n\r\n").expect("head");
                let status: u16 = String::from_utf8_lossy(&out[9..12]).parse().unwrap_or(0);
                let mut fields = http::HeaderMap::new();
                for line in String::from_utf8_lossy(&out[..split]).lines().skip(1) {
                    let Some((name, value)) = line.split_once(':') else { continue };
                    let name = name.trim().to_ascii_lowercase();
                    if ["date", "content-length", "connection"].contains(&name.as_str()) {
                        continue;
                    }
                    let name = http::HeaderName::from_bytes(name.as_bytes()).expect("name");
                    fields.append(name, http::HeaderValue::from_str(value.trim()).expect("value"));
                }
                (status, out.len() - split - 4, fields)
            }
        })
    };
    probe(delta, &[]).await.expect("probe");
    probe(delta_fresh, &[]).await.expect("probe");
    probe(delta_trusted, &[]).await.expect("probe");
    flip.store(true, std::sync::atomic::Ordering::Relaxed);
    let h = vec![String::from("A-IM: vcdiff"), format!("If-None-Match: {}", tag1.header_value())];
    let (status, delta_len, delta_fields) = probe(delta, &h).await.expect("probe");
    assert_eq!(status, 226, "the delta server must answer 226");
    assert_eq!(probe(delta_fresh, &h).await.expect("probe").0, 226);
    assert_eq!(probe(delta_trusted, &h).await.expect("probe").0, 226);
    let same_size = serve_bare(v2.slice(..delta_len), false, http::HeaderMap::new()).await;
    // The 226's own fields (ETag, IM, Delta-Base, Cache-Control, Vary) cost hyper and the
    // kernel something whoever sends them: this row shows how much of the gap that is.
    let same_fields = serve_bare(v2.slice(..delta_len), false, delta_fields).await;

    let rows = [
        ("bare hyper, full body, shared buffer", bare, Vec::new()),
        ("DeltaLayer, 200, shared buffer", full, Vec::new()),
        ("bare hyper, full body, fresh buffer per request", bare_fresh, Vec::new()),
        ("DeltaLayer, 200, fresh buffer per request", full_fresh, Vec::new()),
        ("DeltaLayer trusting the inner ETag, 200, fresh buffer", full_trusted, Vec::new()),
        ("DeltaLayer, cached 226, shared buffer", delta, h.clone()),
        ("DeltaLayer, cached 226, fresh buffer per request", delta_fresh, h.clone()),
        ("DeltaLayer trusting the inner ETag, cached 226, fresh buffer", delta_trusted, h),
        ("bare hyper, body the size of the 226", same_size, Vec::new()),
        ("bare hyper, body and header fields of the 226", same_fields, Vec::new()),
    ];
    println!(
        "Instance {} bytes, delta {} bytes; wrk -t1 -c16 -d{seconds}s on loopback, 2 cores shared with the servers.",
        v2.len(),
        delta_len
    );
    println!();
    // Server CPU per request does not depend on how wrk and the servers shared the cores,
    // which decides req/s on a small machine; its ratio is the req/s ratio of a server that has
    // cores of its own.
    println!("| server | req/s | MiB/s | ratio | server CPU µs/request | bare CPU ÷ this CPU |");
    println!("|---|---|---|---|---|---|");
    let only = std::env::args().nth(2);
    let results: Vec<(f64, f64, f64)> = rows
        .iter()
        .map(|(name, addr, headers)| match &only {
            Some(only) if !name.contains(only.as_str()) => (f64::NAN, f64::NAN, f64::NAN),
            _ => wrk(*addr, seconds, headers),
        })
        .collect();
    // The cached-226 rows must have been answered with 226s all along, not full 200s: bytes per
    // request far below the instance's.
    for i in 5..=7 {
        let (rps, mibps, _) = results[i];
        let per_request = mibps * 1024.0 * 1024.0 / rps;
        assert!(
            rps.is_nan() || per_request < v2.len() as f64 / 10.0,
            "{}: {per_request:.0} bytes per request",
            rows[i].0
        );
    }
    for (i, ((name, _, _), (rps, mbps, cpu))) in rows.iter().zip(&results).enumerate() {
        let against = |bare: usize, what: &str| {
            (format!("{:.2} × bare, {what}", rps / results[bare].0), format!("{:.2}", results[bare].2 / cpu))
        };
        let (ratio, cpu_ratio) = match i {
            1 => against(0, "shared buffer"),
            3 | 4 => against(2, "fresh buffer"),
            5..=7 => against(8, "same-size body"),
            _ => (String::new(), String::new()),
        };
        println!("| {name} | {rps:.0} | {mbps:.1} | {ratio} | {cpu:.1} | {cpu_ratio} |");
    }
    println!();
    let fields = &results[9];
    println!(
        "The cached 226 rows against bare hyper sending the 226's body and header fields: {}.",
        (5..=7)
            .map(|i| format!("{:.2} × req/s, {:.2} × CPU", results[i].0 / fields.0, fields.2 / results[i].2))
            .collect::<Vec<_>>()
            .join("; ")
    );
    println!(
        "Bytes to the client per request: full {} vs 226 {} ({:.1} %).",
        v2.len(),
        delta_len,
        100.0 * delta_len as f64 / v2.len() as f64
    );
}
