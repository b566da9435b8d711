//! The layer's own cost per request, without sockets: calls the service in process, in a
//! loop, and prints nanoseconds per request beside a bare `service_fn` answering the same.
//! For profiling the layer with callgrind or perf, where wrk and the kernel would drown it.
//!
//! ```text
//! cargo run --release --example layer_overhead [ITERATIONS] [ROW]
//! ```
//!
//! With ROW, only the rows whose name contains it run; with `THREADS=N` in the environment,
//! N threads call one shared service at once.

use bytes::Bytes;
use http::{Request, Response};
use http_body_util::{BodyExt, Full};
use std::convert::Infallible;
use std::time::Instant;
use tower::{Service, ServiceBuilder, ServiceExt};
use tower_delta::delta::DeltaLayer;

#[path = "support/instance.rs"]
mod support;
use support::instance;
use tower_delta::store::StrongTag;

fn request(headers: &[(&'static str, String)]) -> Request<Full<Bytes>> {
    let mut b = Request::get("/model").header("host", "bench").header("user-agent", "wrk");
    for (k, v) in headers {
        b = b.header(*k, v.as_str());
    }
    b.body(Full::new(Bytes::new())).expect("request")
}

async fn run<S, B>(name: &str, svc: S, headers: &[(&'static str, String)], n: u32, status: u16)
where
    S: Service<Request<Full<Bytes>>, Response = Response<B>> + Clone + Send + 'static,
    S::Error: std::fmt::Debug,
    S::Future: Send,
    B: http_body::Body + Send,
    B::Error: std::fmt::Debug,
{
    let threads: usize = std::env::var("THREADS").ok().and_then(|s| s.parse().ok()).unwrap_or(1);
    if threads > 1 {
        // Each thread its own single-threaded runtime, all calling clones of one service: what
        // the layer's shared state costs when cores contend for it.
        let headers = headers.to_vec();
        let start = Instant::now();
        let handles: Vec<_> = (0..threads)
            .map(|_| {
                let svc = svc.clone();
                let headers = headers.clone();
                std::thread::spawn(move || {
                    let rt = tokio::runtime::Builder::new_current_thread().build().expect("runtime");
                    rt.block_on(async move {
                        let mut svc = svc;
                        for _ in 0..n {
                            let r = svc.ready().await.expect("ready").call(request(&headers)).await.expect("call");
                            assert_eq!(r.status().as_u16(), status);
                            std::hint::black_box(r.into_body().collect().await.expect("body").to_bytes());
                        }
                    })
                })
            })
            .collect();
        for h in handles {
            h.join().expect("thread");
        }
        let ns = start.elapsed().as_nanos() as f64 / f64::from(n);
        // Each thread made `n` requests in this time: nanoseconds of wall clock per request of
        // one thread.
        println!("| {name} ({threads} threads, each) | {status} | | {ns:.0} |");
        return;
    }
    let mut svc = svc;
    let once = async |svc: &mut S| {
        let r = svc.ready().await.expect("ready").call(request(headers)).await.expect("call");
        let s = r.status().as_u16();
        let body = r.into_body().collect().await.expect("body").to_bytes();
        (s, body.len())
    };
    let (s, len) = once(&mut svc).await;
    assert_eq!(s, status, "{name}");
    let start = Instant::now();
    for _ in 0..n {
        std::hint::black_box(once(&mut svc).await);
    }
    let ns = start.elapsed().as_nanos() as f64 / f64::from(n);
    println!("| {name} | {status} | {len} | {ns:.0} |");
}

#[tokio::main(flavor = "current_thread")]
async fn main() {
    let n: u32 = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(200_000);
    let only = std::env::args().nth(2).unwrap_or_default();
    let (v1, v2) = (instance(1), instance(2));
    let tag1 = StrongTag::of(&v1);
    let small = v2.slice(..972);
    println!("| service | status | body bytes | ns/request |");
    println!("|---|---|---|---|");
    if "bare service_fn, 972-byte body".contains(only.as_str()) {
        let bare = tower::service_fn(move |_r: Request<Full<Bytes>>| {
            let b = small.clone();
            async move { Ok::<_, Infallible>(Response::new(Full::new(b))) }
        });
        run("bare service_fn, 972-byte body", bare, &[], n, 200).await;
    }
    let flip = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let f = flip.clone();
    let layered =
        ServiceBuilder::new().layer(DeltaLayer::new()).service(tower::service_fn(move |_r: Request<Full<Bytes>>| {
            let body = if f.load(std::sync::atomic::Ordering::Relaxed) { v2.clone() } else { v1.clone() };
            async move { Ok::<_, Infallible>(Response::new(Full::new(body))) }
        }));
    let mut warm = layered.clone();
    let _ = warm.ready().await.expect("ready").call(request(&[])).await;
    flip.store(true, std::sync::atomic::Ordering::Relaxed);
    let h = vec![("a-im", String::from("vcdiff")), ("if-none-match", tag1.header_value())];
    if "DeltaLayer, 200, shared buffer".contains(only.as_str()) {
        run("DeltaLayer, 200, shared buffer", layered.clone(), &[], n, 200).await;
    }
    if "DeltaLayer, cached 226, shared buffer".contains(only.as_str()) {
        run("DeltaLayer, cached 226, shared buffer", layered, &h, n, 226).await;
    }
}
