//! A bounded load test of `tower-delta proxy` on the loopback: many concurrent clients walk
//! versions of a set of resources through the proxy, on keep-alive connections, for a fixed
//! number of requests. Every response must be a 200, 226 or 304 whose bytes are exactly the
//! upstream's current instance (every 226 decoded by oxidelta, a VCDIFF decoder we did not
//! write, and checked against its SHA-256 ETag), and the instance store must stay within its
//! configured bound throughout.

mod common;
mod proxy_support;

use bytes::Bytes;
use http::{Request, Response};
use http_body_util::Full;
use hyper::body::Incoming;
use proxy_support::{KeepAlive, metric, proxy};
use std::collections::HashMap;
use std::convert::Infallible;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};
use tower_delta::store::StrongTag;

const RESOURCES: usize = 12;
const CLIENTS: usize = 32;
const REQUESTS_PER_CLIENT: usize = 100;
/// The upstream moves a resource to its next version every this many requests for it.
const REQUESTS_PER_VERSION: u64 = 16;
const STORE_BYTES: u64 = 300_000;

/// Version `v` of resource `k`: mostly the same lines as version `v - 1`, one line changed and
/// one appended, about 7 kB.
fn content(k: usize, v: u64) -> Vec<u8> {
    let mut s = format!("resource {k} version {v}\n");
    let changed = (v as usize * 37) % 120;
    for i in 0..120 + v as usize {
        if i == changed {
            s.push_str(&format!("{k:02}-{i:04} changed in version {v}\n"));
        } else {
            s.push_str(&format!("{k:02}-{i:04} a line of the resource that stays as it was\n"));
        }
    }
    s.into_bytes()
}

/// Which instance a body is: the `(k, v)` of its first line, if that version's content is
/// exactly these bytes.
fn identify(body: &[u8]) -> Option<(usize, u64)> {
    let first = std::str::from_utf8(body.split(|&b| b == b'\n').next()?).ok()?;
    let mut words = first.split(' ');
    let (Some("resource"), Some(k), Some("version"), Some(v)) =
        (words.next(), words.next(), words.next(), words.next())
    else {
        return None;
    };
    let (k, v) = (k.parse().ok()?, v.parse().ok()?);
    (content(k, v) == body).then_some((k, v))
}

fn upstream() -> (String, tokio::runtime::Runtime) {
    let runtime = tokio::runtime::Builder::new_multi_thread().worker_threads(1).enable_all().build().unwrap();
    let listener = runtime.block_on(tokio::net::TcpListener::bind("127.0.0.1:0")).unwrap();
    let addr = format!("http://{}", listener.local_addr().unwrap());
    let counts: Arc<Vec<AtomicU64>> = Arc::new((0..RESOURCES).map(|_| AtomicU64::new(0)).collect());
    runtime.spawn(async move {
        loop {
            let Ok((stream, _)) = listener.accept().await else { continue };
            let counts = counts.clone();
            tokio::spawn(async move {
                let service = hyper::service::service_fn(move |request: Request<Incoming>| {
                    let counts = counts.clone();
                    async move {
                        let k: Option<usize> = request.uri().path().strip_prefix("/r/").and_then(|k| k.parse().ok());
                        let response = match k.filter(|&k| k < RESOURCES) {
                            Some(k) => {
                                let v = counts[k].fetch_add(1, Ordering::Relaxed) / REQUESTS_PER_VERSION;
                                Response::builder()
                                    .header("content-type", "text/plain")
                                    .body(Full::new(Bytes::from(content(k, v))))
                            }
                            None => Response::builder().status(404).body(Full::new(Bytes::new())),
                        };
                        Ok::<_, Infallible>(response.unwrap())
                    }
                });
                let _ = hyper::server::conn::http1::Builder::new()
                    .serve_connection(hyper_util::rt::TokioIo::new(stream), service)
                    .await;
            });
        }
    });
    (addr, runtime)
}

#[derive(Debug, Default)]
struct Tally {
    full: u64,
    delta: u64,
    not_modified: u64,
}

/// One client: a keep-alive connection, the instances it holds, and a walk over the
/// resources. Returns what it got, or the first wrong answer.
fn client(addr: &str, id: usize) -> Result<Tally, String> {
    let mut conn = KeepAlive::connect(addr);
    let mut held: HashMap<usize, (String, Vec<u8>)> = HashMap::new();
    let mut tally = Tally::default();
    for i in 0..REQUESTS_PER_CLIENT {
        let k = (id * 5 + i) % RESOURCES;
        let path = format!("/r/{k}");
        let mut extra = Vec::new();
        if let Some((etag, _)) = held.get(&k) {
            extra = vec!["A-IM: vcdiff".to_owned(), format!("If-None-Match: {etag}")];
        }
        let r = conn.get("load", &path, &extra).map_err(|e| format!("client {id} request {i} {path}: {e}"))?;
        let etag = r.header("etag").map(str::to_owned).ok_or_else(|| format!("{path}: no ETag: {:?}", r.headers))?;
        let body = match r.status {
            200 => {
                tally.full += 1;
                r.body
            }
            226 => {
                tally.delta += 1;
                let (base_tag, base) = held.get(&k).ok_or_else(|| format!("{path}: 226 without a base offered"))?;
                if r.header("delta-base") != Some(base_tag.as_str()) {
                    return Err(format!("{path}: Delta-Base {:?} is not {base_tag}", r.header("delta-base")));
                }
                oxidelta::engine::decode(base, &r.body).map_err(|e| format!("{path}: oxidelta: {e:?}"))?
            }
            304 => {
                tally.not_modified += 1;
                let (tag, body) = held.get(&k).ok_or_else(|| format!("{path}: 304 without a tag offered"))?;
                if *tag != etag {
                    return Err(format!("{path}: 304 names {etag}, the client holds {tag}"));
                }
                body.clone()
            }
            other => return Err(format!("{path}: status {other}: {:?}", r.headers)),
        };
        match identify(&body) {
            Some((got, _)) if got == k => {}
            _ => return Err(format!("client {id} request {i} {path}: the bytes are no instance of resource {k}")),
        }
        if StrongTag::of(&body).header_value() != etag {
            return Err(format!("{path}: ETag {etag} is not the SHA-256 of the body"));
        }
        held.insert(k, (etag, body));
    }
    Ok(tally)
}

#[test]
fn many_clients_walking_versions_get_exact_bytes_and_the_store_stays_bounded() {
    let started = Instant::now();
    let (upstream, _runtime) = upstream();
    let store = STORE_BYTES.to_string();
    let p = proxy(&upstream, &["--store-bytes", &store, "--delta-cache-bytes", "1000000"]);

    // Watches the store's size while the clients run.
    let done = Arc::new(AtomicBool::new(false));
    let watcher = {
        let (admin, done) = (p.admin.clone(), done.clone());
        std::thread::spawn(move || {
            let mut largest = 0;
            while !done.load(Ordering::Relaxed) {
                largest = largest.max(metric(&admin, "tower_delta_store_bytes"));
                std::thread::sleep(Duration::from_millis(50));
            }
            largest
        })
    };
    let clients: Vec<_> = (0..CLIENTS)
        .map(|id| {
            let addr = p.addr.clone();
            std::thread::spawn(move || client(&addr, id))
        })
        .collect();
    let mut total = Tally::default();
    let mut errors = Vec::new();
    for c in clients {
        match c.join().unwrap() {
            Ok(t) => {
                total.full += t.full;
                total.delta += t.delta;
                total.not_modified += t.not_modified;
            }
            Err(e) => errors.push(e),
        }
    }
    done.store(true, Ordering::Relaxed);
    let largest = watcher.join().unwrap();
    assert!(errors.is_empty(), "{} clients failed, first: {}", errors.len(), errors[0]);
    let requests = (CLIENTS * REQUESTS_PER_CLIENT) as u64;
    assert_eq!(total.full + total.delta + total.not_modified, requests);
    assert!(total.delta > requests / 4, "most revisits should be deltas: {total:?}");

    let store_now = metric(&p.admin, "tower_delta_store_bytes");
    assert!(largest <= STORE_BYTES && store_now <= STORE_BYTES, "store {largest} / {store_now} over {STORE_BYTES}");
    assert!(metric(&p.admin, "tower_delta_store_evictions_total") > 0, "the bound was reached");
    assert_eq!(metric(&p.admin, "tower_delta_responses_total{outcome=\"delta\"}"), total.delta);
    assert_eq!(metric(&p.admin, "tower_delta_upstream_requests_total"), requests);
    for kind in ["connect", "timeout", "reset", "other"] {
        assert_eq!(metric(&p.admin, &format!("tower_delta_upstream_errors_total{{kind=\"{kind}\"}}")), 0, "{kind}");
    }
    eprintln!("{requests} requests in {:?}: {total:?}, largest store {largest} bytes", started.elapsed());
    assert!(started.elapsed() < Duration::from_secs(30), "took {:?}", started.elapsed());
}
