//! RFC 3229 on the wire: a hyper server with `DeltaLayer` on a loopback port, requests written
//! as raw bytes, responses parsed from the socket. Every 226 body is decoded by xdelta3 and
//! compared with the body a plain GET returns.

use bytes::Bytes;
use http::{Request, Response, StatusCode};
use http_body_util::{BodyExt, Full};
use hyper::body::Incoming;
use hyper_util::rt::TokioIo;
use hyper_util::service::TowerToHyperService;
use std::collections::HashMap;
use std::convert::Infallible;
use std::sync::{Arc, Mutex};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tower::ServiceBuilder;
use tower_delta::delta::DeltaLayer;

mod common;
use common::{Wire, xdelta3_apply, xdelta3_encode};

type Content = Arc<Mutex<HashMap<String, Vec<u8>>>>;

struct Server {
    addr: std::net::SocketAddr,
    content: Content,
}

impl Server {
    fn set(&self, path: &str, body: &[u8]) {
        self.content.lock().unwrap().insert(path.to_owned(), body.to_vec());
    }

    /// Header lines (`name: value`, one per line) the origin adds to `path`'s responses.
    fn set_headers(&self, path: &str, lines: &str) {
        self.content.lock().unwrap().insert(format!("{path}#headers"), lines.as_bytes().to_vec());
    }
}

async fn origin(content: Content, req: Request<Incoming>) -> Result<Response<Full<Bytes>>, Infallible> {
    let path = req.uri().path().to_owned();
    let body = content.lock().unwrap().get(&path).cloned();
    let mut response = Response::new(Full::new(Bytes::from(body.clone().unwrap_or_default())));
    let extra = content.lock().unwrap().get(&format!("{path}#headers")).cloned().unwrap_or_default();
    for line in String::from_utf8(extra).unwrap().lines() {
        let (name, value) = line.split_once(": ").unwrap();
        response.headers_mut().append(http::HeaderName::from_bytes(name.as_bytes()).unwrap(), value.parse().unwrap());
    }
    match path.as_str() {
        "/gzipped" => {
            response.headers_mut().insert("content-encoding", "gzip".parse().unwrap());
        }
        "/no-transform" => {
            response.headers_mut().insert("cache-control", "max-age=5, no-transform".parse().unwrap());
        }
        "/events" => {
            response.headers_mut().insert("content-type", "text/event-stream".parse().unwrap());
        }
        "/fresh" => {
            response.headers_mut().insert("cache-control", "public, max-age=60".parse().unwrap());
        }
        "/no-store" => {
            response.headers_mut().insert("cache-control", "no-store".parse().unwrap());
        }
        // An origin that copied an upstream's framing header onto a buffered body.
        "/stale-framing" => {
            response.headers_mut().insert("transfer-encoding", "chunked".parse().unwrap());
        }
        // A static-file-like origin that only checks dates.
        "/dated" if req.headers().contains_key("if-modified-since") => {
            *response.status_mut() = StatusCode::NOT_MODIFIED;
            *response.body_mut() = Full::new(Bytes::new());
        }
        "/varied" => {
            response.headers_mut().insert("vary", "Accept-Encoding".parse().unwrap());
        }
        "/private" => {
            response.headers_mut().insert("cache-control", "private, max-age=60".parse().unwrap());
        }
        "/public-auth" => {
            response.headers_mut().insert("cache-control", "public, max-age=60".parse().unwrap());
        }
        // Pages per user, as a shared cache keeps them apart.
        "/cookie-varied" => {
            response.headers_mut().insert("vary", "Accept-Encoding, Cookie".parse().unwrap());
        }
        "/vary-star" => {
            response.headers_mut().insert("vary", "*".parse().unwrap());
        }
        "/sets-cookie" => {
            response.headers_mut().insert("set-cookie", "session=alice".parse().unwrap());
        }
        "/public-sets-cookie" => {
            response.headers_mut().insert("set-cookie", "region=eu".parse().unwrap());
            response.headers_mut().insert("cache-control", "public, max-age=60".parse().unwrap());
        }
        // Presentation only: shareable.
        "/hinted" => {
            response.headers_mut().insert("vary", "Accept-Language, Sec-CH-UA-Mobile".parse().unwrap());
        }
        "/content-digest" => {
            response.headers_mut().insert("content-digest", "sha-256=:AAAA:".parse().unwrap());
        }
        "/repr-digest" => {
            response.headers_mut().insert("repr-digest", "sha-256=:BBBB:".parse().unwrap());
        }
        _ => {}
    }
    // An origin that honours Range, as static file servers and proxied upstreams do.
    if path == "/ranged"
        && let (Some(range), Some(full)) = (req.headers().get("range"), body.as_ref())
        && let Some(from) =
            range.to_str().ok().and_then(|r| r.strip_prefix("bytes=")?.strip_suffix('-')?.parse::<usize>().ok())
        && from < full.len()
    {
        *response.status_mut() = StatusCode::PARTIAL_CONTENT;
        let range = format!("bytes {from}-{}/{}", full.len() - 1, full.len());
        response.headers_mut().insert("content-range", range.parse().unwrap());
        *response.body_mut() = Full::new(Bytes::from(full[from..].to_vec()));
    }
    // An origin with tags of its own that honours If-Match (on PUT) and If-Range.
    if path == "/versioned"
        && let Some(full) = body.as_ref()
    {
        let own = format!("\"v-{}\"", full.len());
        response.headers_mut().insert("etag", own.parse().unwrap());
        let header = |name: &str| req.headers().get(name).and_then(|v| v.to_str().ok()).map(str::to_owned);
        if req.method() == http::Method::PUT {
            let matched = header("if-match").is_some_and(|m| m.split(',').any(|t| t.trim() == own || t.trim() == "*"));
            *response.status_mut() = if matched { StatusCode::NO_CONTENT } else { StatusCode::PRECONDITION_FAILED };
            *response.body_mut() = Full::new(Bytes::new());
            return Ok(response);
        }
        if let Some(from) =
            header("range").and_then(|r| r.strip_prefix("bytes=")?.strip_suffix('-')?.parse::<usize>().ok())
            && header("if-range").is_none_or(|t| t == own)
            && from < full.len()
        {
            *response.status_mut() = StatusCode::PARTIAL_CONTENT;
            let range = format!("bytes {from}-{}/{}", full.len() - 1, full.len());
            response.headers_mut().insert("content-range", range.parse().unwrap());
            *response.body_mut() = Full::new(Bytes::from(full[from..].to_vec()));
        }
    }
    if body.is_none() {
        *response.status_mut() = StatusCode::NOT_FOUND;
    }
    if req.method() == http::Method::POST {
        *response.body_mut() = Full::new(Bytes::from_static(b"posted"));
    }
    Ok(response)
}

async fn start(layer: DeltaLayer) -> Server {
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let content: Content = Arc::default();
    let c = content.clone();
    let svc = ServiceBuilder::new().layer(layer).service(tower::service_fn(move |req| origin(c.clone(), req)));
    tokio::spawn(async move {
        loop {
            let Ok((stream, _)) = listener.accept().await else { continue };
            let svc = TowerToHyperService::new(svc.clone());
            tokio::spawn(async move {
                let _ = hyper::server::conn::http1::Builder::new().serve_connection(TokioIo::new(stream), svc).await;
            });
        }
    });
    Server { addr, content }
}

/// Sends `head` (request line and headers, without the final blank line) and reads the
/// response until the server closes the connection.
async fn raw(server: &Server, head: &str) -> Wire {
    raw_to(server, "test", head).await
}

/// [`raw`] with a `Host` of choice.
async fn raw_to(server: &Server, host: &str, head: &str) -> Wire {
    let mut stream = TcpStream::connect(server.addr).await.unwrap();
    let request = format!("{head}\r\nHost: {host}\r\nConnection: close\r\n\r\n");
    stream.write_all(request.as_bytes()).await.unwrap();
    let mut bytes = Vec::new();
    stream.read_to_end(&mut bytes).await.unwrap();
    Wire::parse(&bytes)
}

fn get(path: &str, extra: &[&str]) -> String {
    let mut s = format!("GET {path} HTTP/1.1");
    for h in extra {
        s.push_str("\r\n");
        s.push_str(h);
    }
    s
}

fn model(version: u32) -> Vec<u8> {
    let mut body = String::from("<X3D><Scene><Shape><IndexedFaceSet coordIndex=\"");
    for i in 0..2000 + version * 50 {
        body.push_str(&format!("{} {} {} -1 ", i, i + 1, (i * 7 + version) % 3000));
    }
    body.push_str("\"/></Shape></Scene></X3D>");
    body.into_bytes()
}

#[tokio::test]
async fn first_get_gets_a_strong_sha256_etag_and_vary() {
    let s = start(DeltaLayer::new()).await;
    s.set("/m", &model(1));
    let r = raw(&s, &get("/m", &[])).await;
    assert_eq!(r.status, 200);
    assert_eq!(r.body, model(1));
    let etag = r.header("etag").unwrap();
    assert!(etag.starts_with('"') && !etag.starts_with("W/") && etag.len() == 45, "{etag}");
    let vary = r.all("vary").join(", ");
    assert!(vary.contains("A-IM") && vary.contains("If-None-Match"), "{vary}");
    assert_eq!(r.header("content-length"), Some(model(1).len().to_string().as_str()));
}

#[tokio::test]
async fn delta_226_reconstructs_exactly_what_a_200_carries() {
    let s = start(DeltaLayer::new()).await;
    s.set("/m", &model(1));
    let v1 = raw(&s, &get("/m", &[])).await;
    let tag1 = v1.header("etag").unwrap().to_owned();
    s.set("/m", &model(2));
    let r = raw(&s, &get("/m", &["A-IM: vcdiff", &format!("If-None-Match: {tag1}")])).await;
    assert_eq!(r.status, 226, "{:?}", r.headers);
    assert_eq!(r.header("im"), Some("vcdiff"));
    assert_eq!(r.header("delta-base"), Some(tag1.as_str()));
    assert!(r.header("cache-control").unwrap().starts_with("no-store, im"));
    assert_eq!(r.header("content-length"), Some(r.body.len().to_string().as_str()));
    // Far smaller than the body, and no larger than what xdelta3 -9 makes of the same pair.
    let peer = xdelta3_encode(&model(1), &model(2)).len();
    assert!(r.body.len() * 3 < model(2).len(), "delta of {} bytes", r.body.len());
    assert!(r.body.len() <= peer, "delta of {} bytes, xdelta3 -9 {peer}", r.body.len());
    let plain = raw(&s, &get("/m", &[])).await;
    assert_eq!(xdelta3_apply(&v1.body, &r.body), plain.body);
    assert_eq!(r.header("etag"), plain.header("etag"), "226 carries the current instance's tag");
}

#[tokio::test]
async fn a_base_with_a_field_the_current_response_lacks_gets_no_delta() {
    // A client merges the 226's fields into the base's (RFC 3229 §10.4.1): a field only the
    // base had would survive, so the rebuilt response would not be the 200.
    let s = start(DeltaLayer::new()).await;
    s.set("/m", &model(1));
    s.set_headers("/m", "content-type: text/csv\ncontent-disposition: attachment; filename=a.csv");
    let v1 = raw(&s, &get("/m", &[])).await;
    let t1 = v1.header("etag").unwrap().to_owned();
    s.set("/m", &model(2));
    s.set_headers("/m", "content-type: text/csv");
    let ask = ["A-IM: vcdiff", &format!("If-None-Match: {t1}")];
    let r = raw(&s, &get("/m", &ask)).await;
    assert_eq!((r.status, r.body.as_slice()), (200, model(2).as_slice()));
    assert!(r.header("content-disposition").is_none());
    // A HEAD gets the status its GET gets: with identity refused, both a 406.
    let refuse = ["A-IM: vcdiff, identity;q=0", &format!("If-None-Match: {t1}")];
    assert_eq!(raw(&s, &get("/m", &refuse)).await.status, 406);
    let head = raw(&s, &format!("HEAD /m HTTP/1.1\r\n{}\r\n{}", refuse[0], refuse[1])).await;
    assert_eq!(head.status, 406);
    // Fields the current response carries too are replaced by the merge: a delta then.
    s.set_headers("/m", "content-type: text/plain\ncontent-disposition: inline");
    let r = raw(&s, &get("/m", &ask)).await;
    assert_eq!(r.status, 226);
    assert_eq!((r.header("content-type"), r.header("content-disposition")), (Some("text/plain"), Some("inline")));
    assert_eq!(xdelta3_apply(&v1.body, &r.body), model(2));
    // The same bytes served later with another field: what is kept follows what was sent.
    s.set("/n", &model(1));
    s.set_headers("/n", "content-type: text/csv");
    let t1 = raw(&s, &get("/n", &[])).await.header("etag").unwrap().to_owned();
    s.set_headers("/n", "content-type: text/csv\ncontent-disposition: attachment");
    assert_eq!(raw(&s, &get("/n", &[])).await.header("etag"), Some(t1.as_str()));
    s.set("/n", &model(2));
    s.set_headers("/n", "content-type: text/csv");
    let r = raw(&s, &get("/n", &["A-IM: vcdiff", &format!("If-None-Match: {t1}")])).await;
    assert_eq!(r.status, 200, "the base is now held with the Content-Disposition it was last sent with");
    // Fields an origin sends to some clients and not others (CORS, timing) do not count.
    s.set("/c", &model(1));
    s.set_headers("/c", "access-control-allow-origin: https://a.example\nserver-timing: db;dur=53");
    let t1 = raw(&s, &get("/c", &[])).await.header("etag").unwrap().to_owned();
    s.set("/c", &model(2));
    s.set_headers("/c", "");
    let r = raw(&s, &get("/c", &["A-IM: vcdiff", &format!("If-None-Match: {t1}")])).await;
    assert_eq!(r.status, 226);
}

#[tokio::test]
async fn stacked_gzip_and_deflate_apply_in_a_im_order() {
    use std::io::Read;
    let s = start(DeltaLayer::new()).await;
    s.set("/m", &model(1));
    let v1 = raw(&s, &get("/m", &[])).await;
    let tag = v1.header("etag").unwrap().to_owned();
    s.set("/m", &model(2));
    let inm = format!("If-None-Match: {tag}");
    let plain = raw(&s, &get("/m", &["A-IM: vcdiff", &inm])).await;
    let gz = raw(&s, &get("/m", &["A-IM: vcdiff, gzip", &inm])).await;
    assert_eq!(gz.status, 226);
    assert_eq!(gz.header("im"), Some("vcdiff, gzip"));
    assert!(gz.header("content-encoding").is_none(), "an IM is not a content-coding");
    assert!(gz.body.len() < plain.body.len(), "gzip shrinks the delta: {} vs {}", gz.body.len(), plain.body.len());
    let mut delta = Vec::new();
    flate2::read::GzDecoder::new(&gz.body[..]).read_to_end(&mut delta).unwrap();
    assert_eq!(xdelta3_apply(&v1.body, &delta), model(2));
    let df = raw(&s, &get("/m", &["A-IM: vcdiff, deflate;q=0.5", &inm])).await;
    assert_eq!(df.header("im"), Some("vcdiff, deflate"));
    let mut delta = Vec::new();
    flate2::read::ZlibDecoder::new(&df.body[..]).read_to_end(&mut delta).unwrap();
    assert_eq!(xdelta3_apply(&v1.body, &delta), model(2));
    // gzip before vcdiff is never applied: the delta comes plain.
    let reversed = raw(&s, &get("/m", &["A-IM: gzip, vcdiff", &inm])).await;
    assert_eq!(reversed.header("im"), Some("vcdiff"));
    assert_eq!(reversed.body, plain.body);
    let refused = raw(&s, &get("/m", &["A-IM: vcdiff, gzip;q=0", &inm])).await;
    assert_eq!(refused.header("im"), Some("vcdiff"));
}

#[tokio::test]
async fn current_tag_gives_304_even_when_a_delta_is_asked_for() {
    let s = start(DeltaLayer::new()).await;
    s.set("/m", &model(1));
    let tag = raw(&s, &get("/m", &[])).await.header("etag").unwrap().to_owned();
    let r = raw(&s, &get("/m", &["A-IM: vcdiff", &format!("If-None-Match: \"other\", {tag}")])).await;
    assert_eq!(r.status, 304);
    assert_eq!(r.header("etag"), Some(tag.as_str()));
    assert!(r.all("vary").join(",").contains("A-IM"));
    assert!(r.body.is_empty());
    // Weak comparison: W/ of the current tag also matches.
    let weak = raw(&s, &get("/m", &[&format!("If-None-Match: W/{tag}")])).await;
    assert_eq!(weak.status, 304);
    // RFC 9110 §15.4.5: the 304 carries the 200's Cache-Control (the retain hint included),
    // Content-Location, Expires and Vary, and none of the other fields.
    let s = start(DeltaLayer::new().retain(600)).await;
    s.set("/fresh", &model(1));
    s.set_headers("/fresh", "content-location: /fresh.x3d\nexpires: Thu, 01 Jan 2037 00:00:00 GMT\nx-other: 1");
    let full = raw(&s, &get("/fresh", &[])).await;
    let tag = full.header("etag").unwrap().to_owned();
    let r = raw(&s, &get("/fresh", &[&format!("If-None-Match: {tag}")])).await;
    assert_eq!(r.status, 304);
    for name in ["cache-control", "content-location", "expires", "etag"] {
        assert_eq!(r.all(name), full.all(name), "{name}");
    }
    assert!(r.all("cache-control").join(", ").contains("retain=600"));
    assert_eq!(r.all("vary").join(", "), full.all("vary").join(", "));
    assert!(r.header("x-other").is_none() && r.header("content-length").is_none_or(|l| l == "0"));
}

#[tokio::test]
async fn weak_unknown_or_refused_bases_get_the_full_200() {
    let s = start(DeltaLayer::new()).await;
    s.set("/m", &model(1));
    let tag1 = raw(&s, &get("/m", &[])).await.header("etag").unwrap().to_owned();
    s.set("/m", &model(2));
    for headers in [
        vec!["A-IM: vcdiff".to_owned(), format!("If-None-Match: W/{tag1}")],
        vec!["A-IM: vcdiff".to_owned(), "If-None-Match: \"never-served\"".to_owned()],
        vec!["A-IM: vcdiff;q=0".to_owned(), format!("If-None-Match: {tag1}")],
        vec!["A-IM: gzip".to_owned(), format!("If-None-Match: {tag1}")],
        // RFC 3229 §10.5.3 rule 2: identity rated above vcdiff is preferred.
        vec!["A-IM: vcdiff;q=0.1, identity;q=1".to_owned(), format!("If-None-Match: {tag1}")],
        vec![format!("If-None-Match: {tag1}")],
        vec!["A-IM: vcdiff".to_owned()],
    ] {
        let refs: Vec<&str> = headers.iter().map(String::as_str).collect();
        let r = raw(&s, &get("/m", &refs)).await;
        assert_eq!(r.status, 200, "{headers:?}");
        assert_eq!(r.body, model(2), "{headers:?}");
        assert!(r.header("im").is_none());
    }
}

#[tokio::test]
async fn identity_refused_and_no_delta_possible_is_406() {
    let s = start(DeltaLayer::new()).await;
    s.set("/m", &model(1));
    let r = raw(&s, &get("/m", &["A-IM: vcdiff, identity;q=0", "If-None-Match: \"unknown\""])).await;
    assert_eq!(r.status, 406);
    // With a usable base the same request is a 226.
    let tag = raw(&s, &get("/m", &[])).await.header("etag").unwrap().to_owned();
    s.set("/m", &model(3));
    let r = raw(&s, &get("/m", &["A-IM: vcdiff, identity;q=0", &format!("If-None-Match: {tag}")])).await;
    assert_eq!(r.status, 226);
}

#[tokio::test]
async fn the_first_held_strong_tag_is_the_base_and_is_named() {
    let s = start(DeltaLayer::new()).await;
    s.set("/m", &model(1));
    let v1 = raw(&s, &get("/m", &[])).await;
    s.set("/m", &model(2));
    let v2 = raw(&s, &get("/m", &[])).await;
    s.set("/m", &model(3));
    let (t1, t2) = (v1.header("etag").unwrap(), v2.header("etag").unwrap());
    let inm = format!("If-None-Match: \"gone\", W/{t1}, {t2}, {t1}");
    let r = raw(&s, &get("/m", &["A-IM: vcdiff", &inm])).await;
    assert_eq!(r.status, 226);
    assert_eq!(r.header("delta-base"), Some(t2));
    assert_eq!(xdelta3_apply(&v2.body, &r.body), model(3));
}

#[tokio::test]
async fn a_cached_delta_answers_after_its_base_left_the_store() {
    // Two instances per resource: a third one evicts v1, but the delta v1 → v2 computed while
    // v1 was held stays cached, and it alone reconstructs v2 exactly.
    use tower_delta::store::{InstanceStore, ResourceKey, StrongTag};
    let store = tower_delta::store::MemoryStore::builder().max_instances_per_resource(2).build();
    let s = start(DeltaLayer::new().with_store(store.clone())).await;
    s.set("/m", &model(1));
    let v1 = raw(&s, &get("/m", &[])).await;
    let t1 = v1.header("etag").unwrap().to_owned();
    s.set("/m", &model(2));
    let headers = ["A-IM: vcdiff".to_owned(), format!("If-None-Match: {t1}")];
    let headers: Vec<&str> = headers.iter().map(String::as_str).collect();
    let first = raw(&s, &get("/m", &headers)).await;
    assert_eq!(first.status, 226);
    // The default scope: the request's host and target.
    let resource = ResourceKey::new("test /m");
    store.insert(&resource, &StrongTag::of(b"other"), Bytes::from_static(b"other")).await;
    store.run_pending_tasks().await;
    let base = StrongTag::from_opaque(t1.trim_matches('"')).unwrap();
    assert!(store.get(&resource, &base).await.is_none(), "v1 was evicted");
    let again = raw(&s, &get("/m", &headers)).await;
    assert_eq!(again.status, 226);
    assert_eq!(again.header("delta-base"), Some(t1.as_str()));
    assert_eq!(again.body, first.body);
    assert_eq!(xdelta3_apply(&v1.body, &again.body), model(2));
}

#[tokio::test]
async fn other_preconditions_leave_the_answer_to_the_inner_service() {
    // RFC 9110 §13.2.2 evaluates If-Match and If-Unmodified-Since before If-None-Match, and
    // Range/If-Range after it; rather than second-guess them the layer sends what the inner
    // service sent (here a 200) when If-None-Match does not match, never a 226 of its own.
    let s = start(DeltaLayer::new()).await;
    s.set("/m", &model(1));
    let tag = raw(&s, &get("/m", &[])).await.header("etag").unwrap().to_owned();
    s.set("/m", &model(2));
    for extra in ["If-Match: \"whatever\"", "If-Unmodified-Since: Sat, 01 Jan 2000 00:00:00 GMT", "Range: bytes=0-10"] {
        let r = raw(&s, &get("/m", &["A-IM: vcdiff", &format!("If-None-Match: {tag}"), extra])).await;
        assert_eq!(r.status, 200, "{extra}");
        assert_eq!(r.body, model(2), "{extra}");
    }
    s.set("/m", &model(1));
    let r = raw(&s, &get("/m", &[&format!("If-None-Match: {tag}"), "If-Match: *"])).await;
    assert_eq!(r.status, 200, "no 304 from the layer when If-Match is present");
    // If-None-Match comes before Range and If-Range: a match is a 304 with them too.
    for extra in ["Range: bytes=0-10", "If-Range: \"other\""] {
        let r = raw(&s, &get("/m", &[&format!("If-None-Match: {tag}"), "Range: bytes=0-10", extra])).await;
        assert_eq!(r.status, 304, "{extra}");
    }
}

#[tokio::test]
async fn the_retain_hint_goes_only_with_instances_the_layer_keeps() {
    let s = start(DeltaLayer::new().retain(60)).await;
    for (path, extra, kept) in [("/m", "", true), ("/private", "", false), ("/m", "Authorization: Bearer a", false)] {
        s.set(path, &model(1));
        let extra: Vec<&str> = if extra.is_empty() { Vec::new() } else { vec![extra] };
        let r = raw(&s, &get(path, &extra)).await;
        assert_eq!(r.all("cache-control").join(",").contains("retain=60"), kept, "{path} {extra:?}");
    }
}

#[tokio::test]
async fn no_store_resources_never_get_deltas_or_retain() {
    let s = start(DeltaLayer::new().retain(60)).await;
    s.set("/no-store", &model(1));
    let v1 = raw(&s, &get("/no-store", &[])).await;
    assert!(!v1.all("cache-control").join(",").contains("retain"));
    let tag = v1.header("etag").unwrap().to_owned();
    s.set("/no-store", &model(2));
    let r = raw(&s, &get("/no-store", &["A-IM: vcdiff", &format!("If-None-Match: {tag}")])).await;
    assert_eq!(r.status, 200, "a 226 would say `no-store, im`, which IM-aware caches may store");
}

#[tokio::test]
async fn http_1_0_clients_never_get_a_226() {
    let s = start(DeltaLayer::new()).await;
    s.set("/m", &model(1));
    let tag = raw(&s, &get("/m", &[])).await.header("etag").unwrap().to_owned();
    s.set("/m", &model(2));
    let r = raw(&s, &format!("GET /m HTTP/1.0\r\nA-IM: vcdiff\r\nIf-None-Match: {tag}")).await;
    assert_eq!(r.status, 200);
    assert_eq!(r.body, model(2));
}

#[tokio::test]
async fn framing_headers_of_the_inner_response_do_not_break_the_rebuilt_body() {
    let s = start(DeltaLayer::new()).await;
    s.set("/stale-framing", &model(1));
    let r = raw(&s, &get("/stale-framing", &[])).await;
    assert_eq!(r.status, 200);
    assert_eq!(r.body, model(1));
    assert!(r.header("transfer-encoding").is_none());
}

#[tokio::test]
async fn if_modified_since_does_not_override_our_tags() {
    let s = start(DeltaLayer::new()).await;
    s.set("/dated", &model(1));
    let tag = raw(&s, &get("/dated", &[])).await.header("etag").unwrap().to_owned();
    s.set("/dated", &model(2));
    let ims = "If-Modified-Since: Sat, 01 Jan 2000 00:00:00 GMT";
    let r = raw(&s, &get("/dated", &["A-IM: vcdiff", &format!("If-None-Match: {tag}"), ims])).await;
    assert_eq!(r.status, 226, "the content changed, whatever the dates say");
    // Without If-None-Match the date check is the origin's to make.
    assert_eq!(raw(&s, &get("/dated", &[ims])).await.status, 304);
}

#[tokio::test]
async fn the_406_keeps_every_vary_line_and_head_gets_the_status_of_get() {
    let s = start(DeltaLayer::new()).await;
    s.set("/varied", &model(1));
    let refuse = ["A-IM: vcdiff, identity;q=0", "If-None-Match: \"unknown\""];
    let r = raw(&s, &get("/varied", &refuse)).await;
    assert_eq!(r.status, 406);
    let vary = r.all("vary").join(", ");
    assert!(vary.contains("Accept-Encoding") && vary.contains("A-IM"), "{vary}");
    // A HEAD gets the status its GET gets (RFC 9110 §9.3.2)...
    let h = raw(&s, &format!("HEAD /varied HTTP/1.1\r\n{}\r\n{}", refuse[0], refuse[1])).await;
    assert_eq!(h.status, 406);
    // ...and with a held base, where the GET is a 226, the 200's headers, with no delta
    // computed for it.
    let tag = raw(&s, &get("/varied", &[])).await.header("etag").unwrap().to_owned();
    s.set("/varied", &model(2));
    let h = raw(&s, &format!("HEAD /varied HTTP/1.1\r\n{}\r\nIf-None-Match: {tag}", refuse[0])).await;
    assert_eq!(h.status, 200);
    assert!(h.body.is_empty());
    assert_eq!(raw(&s, &get("/varied", &[refuse[0], &format!("If-None-Match: {tag}")])).await.status, 226);
    // Where the GET can get no delta in spite of the held base (a digest of the content, or
    // an If-None-Match cut at the caps), both get the 406.
    s.set("/content-digest", &model(1));
    let tag = raw(&s, &get("/content-digest", &[])).await.header("etag").unwrap().to_owned();
    s.set("/content-digest", &model(2));
    let inm = format!("If-None-Match: {tag}");
    assert_eq!(raw(&s, &get("/content-digest", &[refuse[0], &inm])).await.status, 406);
    let h = raw(&s, &format!("HEAD /content-digest HTTP/1.1\r\n{}\r\n{inm}", refuse[0])).await;
    assert_eq!(h.status, 406, "HEAD as GET");
    let tag = raw(&s, &get("/varied", &[])).await.header("etag").unwrap().to_owned();
    s.set("/varied", &model(3));
    let long = format!("If-None-Match: {tag}{}", ", \"x\"".repeat(200));
    assert_eq!(raw(&s, &get("/varied", &[refuse[0], &long])).await.status, 406);
    let h = raw(&s, &format!("HEAD /varied HTTP/1.1\r\n{}\r\n{long}", refuse[0])).await;
    assert_eq!(h.status, 406, "HEAD as GET, If-None-Match over the caps");
}

/// Bytes that no delta can shrink: each version is unrelated to the last.
fn incompressible(seed: u64, len: usize) -> Vec<u8> {
    let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    (0..len)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 24) as u8
        })
        .collect()
}

#[tokio::test]
async fn a_client_refusing_identity_gets_a_delta_larger_than_the_instance_and_others_the_instance() {
    let s = start(DeltaLayer::new()).await;
    let v1 = incompressible(1, 3000);
    s.set("/m", &v1);
    let tag = raw(&s, &get("/m", &[])).await.header("etag").unwrap().to_owned();
    let v2 = incompressible(2, 3000);
    s.set("/m", &v2);
    let inm = format!("If-None-Match: {tag}");
    // Identity acceptable: the larger delta is declined, and the decline remembered.
    for _ in 0..2 {
        let r = raw(&s, &get("/m", &["A-IM: vcdiff", &inm])).await;
        assert_eq!(r.status, 200);
        assert_eq!(r.body, v2);
    }
    // Refused: RFC 3229 §10.5.3 leaves the delta as the only acceptable answer, whatever its
    // size, and xdelta3 rebuilds the instance from it.
    let r = raw(&s, &get("/m", &["A-IM: vcdiff, identity;q=0", &inm])).await;
    assert_eq!(r.status, 226);
    assert!(r.body.len() > v2.len(), "{} bytes", r.body.len());
    assert_eq!(xdelta3_apply(&v1, &r.body), v2);
    // The larger delta was not cached for everyone else.
    let r = raw(&s, &get("/m", &["A-IM: vcdiff", &inm])).await;
    assert_eq!(r.status, 200);
    assert_eq!(r.body, v2);
}

#[tokio::test]
async fn vcdiff_range_resumes_an_interrupted_delta() {
    let s = start(DeltaLayer::new()).await;
    s.set("/m", &model(1));
    let v1 = raw(&s, &get("/m", &[])).await;
    let t1 = v1.header("etag").unwrap().to_owned();
    s.set("/m", &model(2));
    let inm = format!("If-None-Match: {t1}");
    let whole = raw(&s, &get("/m", &["A-IM: vcdiff", &inm])).await;
    assert_eq!(whole.status, 226);
    let t2 = whole.header("etag").unwrap().to_owned();
    let n = whole.body.len();
    // The client got the first 100 bytes, then the connection broke: it asks for the rest.
    let rest =
        raw(&s, &get("/m", &["A-IM: vcdiff, range", &inm, "Range: bytes=100-", &format!("If-Range: {t2}")])).await;
    assert_eq!(rest.status, 226);
    assert_eq!(rest.header("im"), Some("vcdiff, range"));
    assert_eq!(rest.header("content-range"), Some(format!("bytes 100-{}/{n}", n - 1).as_str()));
    assert_eq!(rest.body, whole.body[100..]);
    let mut resumed = whole.body[..100].to_vec();
    resumed.extend_from_slice(&rest.body);
    assert_eq!(xdelta3_apply(&v1.body, &resumed), model(2));
    // A suffix range, without If-Range.
    let tail = raw(&s, &get("/m", &["A-IM: vcdiff, range", &inm, "Range: bytes=-10"])).await;
    assert_eq!(tail.body, whole.body[n - 10..]);
    // A gzipped delta resumes as a range of the same gzip stream, and says so.
    let whole = raw(&s, &get("/m", &["A-IM: vcdiff, gzip", &inm])).await;
    assert_eq!(whole.header("im"), Some("vcdiff, gzip"));
    let n = whole.body.len();
    let rest = raw(&s, &get("/m", &["A-IM: vcdiff, gzip, range", &inm, "Range: bytes=20-"])).await;
    assert_eq!(rest.header("im"), Some("vcdiff, gzip, range"));
    assert_eq!(rest.header("content-range"), Some(format!("bytes 20-{}/{n}", n - 1).as_str()));
    assert_eq!(rest.body, whole.body[20..]);
}

#[tokio::test]
async fn vcdiff_range_is_cut_from_the_delta_even_when_the_inner_service_honours_range() {
    let s = start(DeltaLayer::new()).await;
    s.set("/ranged", &model(1));
    let v1 = raw(&s, &get("/ranged", &[])).await;
    let t1 = v1.header("etag").unwrap().to_owned();
    // The origin itself answers Range: a plain ranged GET is its 206.
    assert_eq!(raw(&s, &get("/ranged", &["Range: bytes=100-"])).await.status, 206);
    s.set("/ranged", &model(2));
    let inm = format!("If-None-Match: {t1}");
    let whole = raw(&s, &get("/ranged", &["A-IM: vcdiff", &inm])).await;
    assert_eq!(whole.status, 226);
    let t2 = whole.header("etag").unwrap().to_owned();
    let rest =
        raw(&s, &get("/ranged", &["A-IM: vcdiff, range", &inm, "Range: bytes=100-", &format!("If-Range: {t2}")])).await;
    assert_eq!(rest.status, 226);
    assert_eq!(rest.header("im"), Some("vcdiff, range"));
    assert_eq!(rest.body, whole.body[100..]);
}

#[tokio::test]
async fn if_range_without_range_is_ignored() {
    let s = start(DeltaLayer::new()).await;
    s.set("/m", &model(1));
    let t1 = raw(&s, &get("/m", &[])).await.header("etag").unwrap().to_owned();
    s.set("/m", &model(2));
    let r = raw(&s, &get("/m", &["A-IM: vcdiff", &format!("If-None-Match: {t1}"), &format!("If-Range: {t1}")])).await;
    assert_eq!(r.status, 226);
    assert_eq!(xdelta3_apply(&model(1), &r.body), model(2));
}

#[tokio::test]
async fn content_digests_decline_the_delta_and_instance_digests_travel_with_it() {
    let s = start(DeltaLayer::new()).await;
    for (path, deltas) in [("/content-digest", false), ("/repr-digest", true)] {
        s.set(path, &model(1));
        let t1 = raw(&s, &get(path, &[])).await.header("etag").unwrap().to_owned();
        s.set(path, &model(2));
        let r = raw(&s, &get(path, &["A-IM: vcdiff", &format!("If-None-Match: {t1}")])).await;
        assert_eq!(r.status == 226, deltas, "{path}: {}", r.status);
        if deltas {
            // What a client merging the 226's headers into the base's ends up with.
            assert_eq!(r.header("repr-digest"), Some("sha-256=:BBBB:"));
        } else {
            assert_eq!(r.body, model(2));
            assert_eq!(r.header("content-digest"), Some("sha-256=:AAAA:"));
        }
    }
}

#[tokio::test]
async fn an_if_none_match_cut_at_the_caps_gets_no_delta() {
    let limits = tower_delta::negotiate::ListLimits::default().elements(4);
    let s = start(DeltaLayer::new().list_limits(limits)).await;
    s.set("/m", &model(1));
    let t1 = raw(&s, &get("/m", &[])).await.header("etag").unwrap().to_owned();
    s.set("/m", &model(2));
    let t2 = raw(&s, &get("/m", &[])).await.header("etag").unwrap().to_owned();
    // The held base first, the current tag sixth: beyond the four elements read.
    let inm = format!("If-None-Match: {t1}, \"a\", \"b\", \"c\", \"d\", {t2}");
    let r = raw(&s, &get("/m", &["A-IM: vcdiff", &inm])).await;
    assert_ne!(r.status, 226, "the client may hold the current instance");
    // Within the caps, the same base gives a delta.
    let r = raw(&s, &get("/m", &["A-IM: vcdiff", &format!("If-None-Match: {t1}")])).await;
    assert_eq!(r.status, 226);
}

#[tokio::test]
async fn vcdiff_range_falls_back_to_the_whole_delta() {
    let s = start(DeltaLayer::new()).await;
    s.set("/m", &model(1));
    let t1 = raw(&s, &get("/m", &[])).await.header("etag").unwrap().to_owned();
    s.set("/m", &model(2));
    let inm = format!("If-None-Match: {t1}");
    let whole = raw(&s, &get("/m", &["A-IM: vcdiff", &inm])).await.body;
    // If-Range names an older instance: the partial delta the client has is of something else.
    for extra in [
        vec![String::from("Range: bytes=100-"), format!("If-Range: {t1}")],
        vec![String::from("Range: bytes=100-"), String::from("If-Range: Sat, 01 Jan 2000 00:00:00 GMT")],
        vec![String::from("Range: bytes=0-1, 5-9")],
        vec![format!("Range: bytes={}-", whole.len() + 5)],
    ] {
        let mut headers = vec![String::from("A-IM: vcdiff, range"), inm.clone()];
        headers.extend(extra.clone());
        let refs: Vec<&str> = headers.iter().map(String::as_str).collect();
        let r = raw(&s, &get("/m", &refs)).await;
        assert_eq!(r.status, 226, "{extra:?}");
        assert_eq!(r.header("im"), Some("vcdiff"), "{extra:?}");
        assert!(r.header("content-range").is_none());
        assert_eq!(r.body, whole, "{extra:?}");
    }
    // With two bases offered the layer might pick another than the cut delta's: whole delta.
    let two = format!("If-None-Match: {t1}, \"unheld\"");
    let t2 = raw(&s, &get("/m", &[])).await.header("etag").unwrap().to_owned();
    let r = raw(&s, &get("/m", &["A-IM: vcdiff, range", &two, "Range: bytes=100-", &format!("If-Range: {t2}")])).await;
    assert_eq!(r.status, 226);
    assert!(r.header("content-range").is_none());
    assert_eq!(r.body, whole);
    // `range` listed before `vcdiff` ranges the instance: that is the inner service's business.
    let r = raw(&s, &get("/m", &["A-IM: range, vcdiff", &inm, "Range: bytes=0-9"])).await;
    assert_eq!(r.status, 200);
    assert!(r.header("im").is_none());
}

#[tokio::test]
async fn bases_are_scoped_to_the_request_uri() {
    let s = start(DeltaLayer::new()).await;
    s.set("/a", &model(1));
    s.set("/b", &model(2));
    let ta = raw(&s, &get("/a", &[])).await.header("etag").unwrap().to_owned();
    let r = raw(&s, &get("/b", &["A-IM: vcdiff", &format!("If-None-Match: {ta}")])).await;
    assert_eq!(r.status, 200);
    // The Request-URI includes the host: one server's virtual hosts keep their bases apart.
    let on_one = raw_to(&s, "one.example", &get("/a", &[])).await.header("etag").unwrap().to_owned();
    s.set("/a", &model(3));
    let delta = ["A-IM: vcdiff", &format!("If-None-Match: {on_one}")];
    assert_eq!(raw_to(&s, "two.example", &get("/a", &delta)).await.status, 200, "another host's instance");
    assert_eq!(raw_to(&s, "one.example", &get("/a", &delta)).await.status, 226, "the same host's");
}

#[tokio::test]
async fn head_gets_the_headers_of_get_and_no_body() {
    let s = start(DeltaLayer::new()).await;
    s.set("/m", &model(1));
    let g = raw(&s, &get("/m", &[])).await;
    let h = raw(&s, "HEAD /m HTTP/1.1").await;
    assert_eq!(h.status, 200);
    assert_eq!(h.header("etag"), g.header("etag"));
    assert_eq!(h.header("content-length"), g.header("content-length"));
    assert!(h.body.is_empty());
    // HEAD never computes a delta.
    s.set("/m", &model(2));
    let tag = g.header("etag").unwrap();
    let h = raw(&s, &format!("HEAD /m HTTP/1.1\r\nA-IM: vcdiff\r\nIf-None-Match: {tag}")).await;
    assert_eq!(h.status, 200);
    assert!(h.header("im").is_none());
}

#[tokio::test]
async fn other_methods_and_ineligible_responses_pass_through() {
    let s = start(DeltaLayer::new()).await;
    for path in ["/gzipped", "/no-transform", "/events", "/m"] {
        s.set(path, &model(1));
    }
    let post = raw(&s, "POST /m HTTP/1.1\r\nContent-Length: 0").await;
    assert_eq!(post.body, b"posted");
    assert!(post.header("etag").is_none());
    for path in ["/gzipped", "/no-transform", "/events"] {
        let r = raw(&s, &get(path, &[])).await;
        assert_eq!(r.status, 200);
        assert!(r.header("etag").is_none(), "{path}: {:?}", r.headers);
        assert_eq!(r.body, model(1));
    }
    let missing = raw(&s, &get("/nothing", &[])).await;
    assert_eq!(missing.status, 404);
    assert!(missing.header("etag").is_none());
}

#[tokio::test]
async fn malformed_headers_get_the_normal_response() {
    let s = start(DeltaLayer::new()).await;
    s.set("/m", &model(1));
    let tag = raw(&s, &get("/m", &[])).await.header("etag").unwrap().to_owned();
    s.set("/m", &model(2));
    let long = format!("If-None-Match: {}", "\"x\", ".repeat(2000));
    for headers in [
        vec!["A-IM: ;;;,,,==".to_owned(), format!("If-None-Match: {tag}")],
        vec!["A-IM: vcdiff".to_owned(), "If-None-Match: \"unterminated".to_owned()],
        vec!["A-IM: vcdiff;q=7".to_owned(), format!("If-None-Match: {tag}")],
        vec!["A-IM: vcdiff".to_owned(), long],
    ] {
        let refs: Vec<&str> = headers.iter().map(String::as_str).collect();
        let r = raw(&s, &get("/m", &refs)).await;
        assert_eq!(r.status, 200, "{:?}", &headers[0]);
        assert_eq!(r.body, model(2));
    }
}

#[tokio::test]
async fn a_delta_no_smaller_than_the_body_is_declined() {
    let s = start(DeltaLayer::new()).await;
    s.set("/r", b"abc");
    let tag = raw(&s, &get("/r", &[])).await.header("etag").unwrap().to_owned();
    s.set("/r", b"xyz");
    let r = raw(&s, &get("/r", &["A-IM: vcdiff", &format!("If-None-Match: {tag}")])).await;
    assert_eq!(r.status, 200);
    assert_eq!(r.body, b"xyz");
    // A remembered decline for one offered base does not hide a later one that gives a delta.
    s.set("/r", &incompressible(7, 5000));
    let unrelated = raw(&s, &get("/r", &[])).await.header("etag").unwrap().to_owned();
    let mut next = incompressible(8, 5000);
    s.set("/r", &next);
    let related = raw(&s, &get("/r", &[])).await.header("etag").unwrap().to_owned();
    next[2500..2510].copy_from_slice(b"0123456789");
    s.set("/r", &next);
    let r = raw(&s, &get("/r", &["A-IM: vcdiff", &format!("If-None-Match: {unrelated}")])).await;
    assert_eq!(r.status, 200, "declined, and the decline remembered");
    let r = raw(&s, &get("/r", &["A-IM: vcdiff", &format!("If-None-Match: {unrelated}, {related}")])).await;
    assert_eq!((r.status, r.header("delta-base")), (226, Some(related.as_str())));
}

#[tokio::test]
async fn freshness_directives_follow_no_store_im_and_http_1_0_works() {
    let layer = DeltaLayer::new().retain(600);
    let stats = layer.stats();
    let s = start(layer).await;
    s.set("/fresh", &model(1));
    let v1 = raw(&s, "GET /fresh HTTP/1.0").await;
    assert_eq!(v1.status, 200);
    assert_eq!(v1.body, model(1));
    assert!(v1.all("cache-control").join(", ").contains("retain=600"));
    let tag = v1.header("etag").unwrap();
    s.set("/fresh", &model(2));
    let r = raw(&s, &get("/fresh", &["A-IM: vcdiff", &format!("If-None-Match: {tag}")])).await;
    assert_eq!(r.status, 226);
    let cc = r.header("cache-control").unwrap();
    assert!(cc.starts_with("no-store, im, max-age=60"), "{cc}");
    assert!(!cc.contains("public"), "{cc}");
    // The same transition again comes from the delta cache.
    let again = raw(&s, &get("/fresh", &["A-IM: vcdiff", &format!("If-None-Match: {tag}")])).await;
    assert_eq!(again.body, r.body);
    let snap = stats.snapshot();
    assert_eq!((snap.delta, snap.deltas_computed, snap.delta_cache_hits), (2, 1, 1));
    assert!(snap.bytes_saved > 0);
}

#[tokio::test]
async fn the_client_reconstruction_always_equals_a_plain_get() {
    // A resource walks through versions; a client holding a random subset of earlier tags asks
    // for deltas. Whatever it gets (200, 226 or 304), applying it gives what a GET returns.
    let s = start(DeltaLayer::new()).await;
    let mut held: Vec<(String, Vec<u8>)> = Vec::new();
    let mut statuses = std::collections::BTreeSet::new();
    let mut seed = 7u64;
    for version in 0..12u32 {
        s.set("/m", &model(version % 5));
        seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        // A different random subset each round: bit i of the seed says whether tag i is offered.
        let mut offered: Vec<&(String, Vec<u8>)> =
            held.iter().enumerate().filter(|(i, _)| (seed >> (20 + i)) & 1 == 1).map(|(_, h)| h).collect();
        offered.reverse();
        let inm = offered.iter().map(|(t, _)| t.as_str()).collect::<Vec<_>>().join(", ");
        let extra = [String::from("A-IM: vcdiff"), format!("If-None-Match: {inm}")];
        let refs: Vec<&str> = if inm.is_empty() { vec![] } else { extra.iter().map(String::as_str).collect() };
        let r = raw(&s, &get("/m", &refs)).await;
        statuses.insert(r.status);
        let body = match r.status {
            200 => r.body.clone(),
            226 => {
                let base = r.header("delta-base").unwrap();
                let (_, base_body) = held.iter().find(|(t, _)| t == base).expect("base offered");
                xdelta3_apply(base_body, &r.body)
            }
            304 => held.iter().find(|(t, _)| Some(t.as_str()) == r.header("etag")).unwrap().1.clone(),
            other => panic!("status {other}"),
        };
        assert_eq!(body, model(version % 5), "version {version}, status {}", r.status);
        held.push((r.header("etag").unwrap().to_owned(), body));
    }
    assert_eq!(statuses.into_iter().collect::<Vec<_>>(), [200, 226, 304], "every path was exercised");
}

#[tokio::test]
async fn in_process_tower_use_with_collect() {
    use tower::{Service, ServiceExt};
    let mut svc = ServiceBuilder::new().layer(DeltaLayer::new()).service_fn(|_req: Request<()>| async {
        Ok::<_, Infallible>(Response::new(Full::new(Bytes::from_static(b"static body"))))
    });
    let r = svc.ready().await.unwrap().call(Request::get("/").body(()).unwrap()).await.unwrap();
    assert_eq!(r.into_body().collect().await.unwrap().to_bytes(), "static body");
}

#[tokio::test]
async fn only_what_a_shared_cache_may_store_becomes_a_base() {
    // Another user's version must not be confirmable by offering its tag.
    for (layer, path, auth, deltas) in [
        (DeltaLayer::new(), "/private", "", false),
        (DeltaLayer::new(), "/m", "Authorization: Bearer alice", false),
        (DeltaLayer::new(), "/public-auth", "Authorization: Bearer alice", true),
        (DeltaLayer::new(), "/m", "", true),
        (DeltaLayer::new().private_bases(true), "/private", "", true),
        (DeltaLayer::new(), "/cookie-varied", "Cookie: user=alice", false),
        (DeltaLayer::new(), "/vary-star", "", false),
        (DeltaLayer::new(), "/sets-cookie", "", false),
        (DeltaLayer::new(), "/public-sets-cookie", "", true),
        (DeltaLayer::new(), "/hinted", "Accept-Language: fr", true),
        (DeltaLayer::new().private_bases(true), "/cookie-varied", "Cookie: user=alice", true),
    ] {
        let s = start(layer).await;
        let extra: Vec<&str> = if auth.is_empty() { Vec::new() } else { vec![auth] };
        s.set(path, &model(1));
        let v1 = raw(&s, &get(path, &extra)).await;
        let t1 = v1.header("etag").unwrap().to_owned();
        s.set(path, &model(2));
        let inm = format!("If-None-Match: {t1}");
        let mut headers = vec!["A-IM: vcdiff", inm.as_str()];
        headers.extend(&extra);
        let r = raw(&s, &get(path, &headers)).await;
        assert_eq!(r.status == 226, deltas, "{path} {auth:?}: {}", r.status);
        let body = if deltas { xdelta3_apply(&model(1), &r.body) } else { r.body.clone() };
        assert_eq!(body, model(2), "{path} {auth:?}");
        // The current instance still revalidates.
        let now = format!("If-None-Match: {}", r.header("etag").unwrap());
        let mut headers = vec![now.as_str()];
        headers.extend(&extra);
        assert_eq!(raw(&s, &get(path, &headers)).await.status, 304, "{path}");
    }
}

#[tokio::test]
async fn if_match_and_if_range_naming_the_layers_tags_reach_the_origin_as_its_own() {
    let s = start(DeltaLayer::new()).await;
    s.set("/versioned", &model(1));
    let first = raw(&s, &get("/versioned", &[])).await;
    let ours = first.header("etag").unwrap().to_owned();
    assert_ne!(ours, format!("\"v-{}\"", model(1).len()), "the layer's own tag replaced the origin's");
    // Optimistic concurrency: the client's If-Match names the tag it was given.
    let put = |tag: &str| format!("PUT /versioned HTTP/1.1\r\nIf-Match: {tag}\r\nContent-Length: 0");
    assert_eq!(raw(&s, &put(&ours)).await.status, 204);
    assert_eq!(raw(&s, &put(&format!("\"nope\", {ours}"))).await.status, 204, "in a list too");
    assert_eq!(raw(&s, &put("\"nope\"")).await.status, 412);
    // Resuming a download: the origin's 206, passed through.
    let r = raw(&s, &get("/versioned", &["Range: bytes=100-", &format!("If-Range: {ours}")])).await;
    assert_eq!(r.status, 206);
    assert_eq!(r.body, &model(1)[100..]);
    // RFC 9110 §15.3.7: the 206 carries the tag the 200 carried, so the client can join them.
    assert_eq!(r.header("etag"), Some(ours.as_str()));
    // A client resuming with the origin's own tag joins by that one: it stays.
    let theirs = format!("\"v-{}\"", model(1).len());
    let r = raw(&s, &get("/versioned", &["Range: bytes=100-", &format!("If-Range: {theirs}")])).await;
    assert_eq!((r.status, r.header("etag")), (206, Some(theirs.as_str())));
    // Once the content changed, the old tag is the old instance's: the whole new one.
    s.set("/versioned", &model(2));
    assert_eq!(raw(&s, &put(&ours)).await.status, 412);
    let r = raw(&s, &get("/versioned", &["Range: bytes=100-", &format!("If-Range: {ours}")])).await;
    assert_eq!((r.status, r.body.as_slice()), (200, model(2).as_slice()));
}

#[tokio::test]
async fn an_unchanged_instance_is_sent_from_the_held_bytes_so_the_fresh_copy_goes_at_once() {
    use tower::{Service, ServiceExt};
    use tower_delta::store::{InstanceStore, MemoryStore, ResourceKey};
    let store = MemoryStore::new();
    let layer = DeltaLayer::new().with_store(store.clone());
    // A fresh buffer per request, as a handler rendering a page makes.
    let mut svc = ServiceBuilder::new().layer(layer).service_fn(|_req: Request<()>| async move {
        Ok::<_, Infallible>(Response::new(Full::new(Bytes::from(model(1)))))
    });
    let mut bodies = Vec::new();
    for _ in 0..2 {
        let r = svc.ready().await.unwrap().call(Request::get("/m").body(()).unwrap()).await.unwrap();
        bodies.push(r.into_body().collect().await.unwrap().to_bytes());
    }
    let (first, second) = (&bodies[0], &bodies[1]);
    assert_eq!(second, &model(1));
    let (_, held) = store.newest(&ResourceKey::new("/m")).await.unwrap();
    assert_eq!(held.as_ptr(), first.as_ptr(), "the first response's bytes are the held instance");
    assert_eq!(second.as_ptr(), held.as_ptr(), "the second is sent from them, not from its own copy");
}

#[tokio::test]
async fn trusted_inner_tags_keep_the_store_s_recency() {
    // The inner service tags its versions itself ("v1".."v3") and the layer trusts them. The
    // store keeps two instances per resource: serving v1 again after v2 makes it the newest,
    // so v3 then evicts v2, not v1.
    use tower::{Service, ServiceExt};
    use tower_delta::store::{InstanceStore, MemoryStore, ResourceKey, StrongTag};
    let store = MemoryStore::builder().max_instances_per_resource(2).build();
    let layer = DeltaLayer::new().with_store(store.clone()).trust_inner_etag(true);
    let mut svc = ServiceBuilder::new().layer(layer).service_fn(|req: Request<()>| async move {
        let v: u32 = req.headers()["x-version"].to_str().unwrap().parse().unwrap();
        let mut r = Response::new(Full::new(Bytes::from(model(v))));
        r.headers_mut().insert("etag", format!("\"v{v}\"").parse().unwrap());
        Ok::<_, Infallible>(r)
    });
    let mut fetch = async |v: u32, headers: &[(&str, &str)]| {
        let mut req = Request::get("/m").header("x-version", v.to_string());
        for (k, val) in headers {
            req = req.header(*k, *val);
        }
        let r = svc.ready().await.unwrap().call(req.body(()).unwrap()).await.unwrap();
        let status = r.status();
        (status, r.into_body().collect().await.unwrap().to_bytes())
    };
    for v in [1, 2, 1, 3] {
        assert_eq!(fetch(v, &[]).await.0, StatusCode::OK);
    }
    store.run_pending_tasks().await;
    let held = |v: u32| {
        let store = store.clone();
        async move { store.get(&ResourceKey::new("/m"), &StrongTag::from_opaque(&format!("v{v}")).unwrap()).await }
    };
    assert!(held(2).await.is_none(), "v2 was the oldest");
    assert_eq!(held(1).await.as_deref(), Some(&model(1)[..]));
    assert_eq!(held(3).await.as_deref(), Some(&model(3)[..]));
    let (status, delta) = fetch(3, &[("a-im", "vcdiff"), ("if-none-match", "\"v1\"")]).await;
    assert_eq!(status.as_u16(), 226);
    assert_eq!(xdelta3_apply(&model(1), &delta), model(3));
}

mod client {
    //! The client layer in front of hyper-util's pooled client, against the server above.

    use super::*;
    use hyper_util::client::legacy::Client;
    use hyper_util::rt::TokioExecutor;
    use tower::{Service, ServiceExt};
    use tower_delta::client::{DeltaClientError, DeltaClientLayer};

    fn http_client() -> Client<hyper_util::client::legacy::connect::HttpConnector, Full<Bytes>> {
        Client::builder(TokioExecutor::new()).build_http()
    }

    async fn fetch<S>(client: &mut S, url: &str) -> (u16, Vec<u8>)
    where
        S: Service<Request<Full<Bytes>>, Response = Response<tower_delta::delta::DeltaBody<Incoming>>>,
        S::Error: std::fmt::Debug,
    {
        let req = Request::get(url).body(Full::new(Bytes::new())).unwrap();
        let r = client.ready().await.unwrap().call(req).await.unwrap();
        let status = r.status().as_u16();
        (status, r.into_body().collect().await.unwrap().to_bytes().to_vec())
    }

    #[tokio::test]
    async fn reconstructs_226_and_answers_its_own_304() {
        let server_layer = DeltaLayer::new();
        let server_stats = server_layer.stats();
        let s = start(server_layer).await;
        let layer = DeltaClientLayer::new();
        let stats = layer.stats();
        let mut client = ServiceBuilder::new().layer(layer).service(http_client());
        let url = format!("http://{}/m", s.addr);
        s.set("/m", &model(1));
        assert_eq!(fetch(&mut client, &url).await, (200, model(1)));
        s.set("/m", &model(2));
        assert_eq!(fetch(&mut client, &url).await, (200, model(2)));
        assert_eq!(fetch(&mut client, &url).await, (200, model(2)));
        let c = stats.snapshot();
        assert_eq!((c.full, c.reconstructed, c.not_modified), (1, 1, 1));
        assert!(c.bytes_received < c.bytes_delivered / 2, "{c:?}");
        let srv = server_stats.snapshot();
        assert_eq!((srv.delta, srv.not_modified), (1, 1));
    }

    #[tokio::test]
    async fn reconstruction_equals_a_plain_get_over_a_version_walk() {
        let s = start(DeltaLayer::new()).await;
        let mut client = ServiceBuilder::new().layer(DeltaClientLayer::new().max_offered(2)).service(http_client());
        let url = format!("http://{}/m", s.addr);
        for version in [1u32, 2, 3, 1, 4, 4, 2, 5, 0, 3] {
            s.set("/m", &model(version));
            let (status, body) = fetch(&mut client, &url).await;
            assert_eq!(status, 200);
            assert_eq!(body, model(version), "version {version}");
        }
    }

    /// A server that sends `base` tagged `base_tag` and answers every offer with a 226 of
    /// `base` → `target` tagged `target_tag`; what a client holding `base` then gets.
    async fn second_fetch_from(
        base: Bytes,
        base_tag: tower_delta::store::StrongTag,
        target: &[u8],
        target_tag: tower_delta::store::StrongTag,
    ) -> (Result<Bytes, DeltaClientError<Infallible>>, u64) {
        let delta = Bytes::from(tower_delta::vcdiff::Encoder::new().encode(&base, target));
        let b = base.clone();
        let inner = tower::service_fn(move |req: Request<Full<Bytes>>| {
            let (b, delta, first, second) = (b.clone(), delta.clone(), base_tag.clone(), target_tag.clone());
            async move {
                let mut r = Response::new(Full::new(b));
                r.headers_mut().insert("etag", first.header_value().parse().unwrap());
                if req.headers().contains_key("if-none-match") {
                    *r.status_mut() = StatusCode::from_u16(226).unwrap();
                    *r.body_mut() = Full::new(delta);
                    r.headers_mut().insert("im", "vcdiff".parse().unwrap());
                    r.headers_mut().insert("delta-base", first.header_value().parse().unwrap());
                    r.headers_mut().insert("etag", second.header_value().parse().unwrap());
                }
                Ok::<_, Infallible>(r)
            }
        });
        let layer = DeltaClientLayer::new();
        let stats = layer.stats();
        let mut client = ServiceBuilder::new().layer(layer).service(inner);
        let req = || Request::get("http://x/m").body(Full::new(Bytes::new())).unwrap();
        let first = client.ready().await.unwrap().call(req()).await.unwrap();
        assert_eq!(first.into_body().collect().await.unwrap().to_bytes(), base);
        let second = match client.ready().await.unwrap().call(req()).await {
            Ok(r) => Ok(r.into_body().collect().await.unwrap().to_bytes()),
            Err(e) => Err(e),
        };
        (second, stats.snapshot().resent)
    }

    #[tokio::test]
    async fn a_delta_that_does_not_hash_to_its_etag_is_refused_and_the_get_sent_again_plain() {
        // A broken server: answers every offer with a 226 whose ETag is not the result's, and
        // a plain GET with the instance it has (here still the base).
        let base = Bytes::from(model(1));
        let good = tower_delta::store::StrongTag::of(&base);
        let wrong = tower_delta::store::StrongTag::of(b"something else");
        let (second, resent) = second_fetch_from(base.clone(), good, &model(2), wrong).await;
        assert_eq!(second.expect("the plain GET's answer"), base, "not the mismatched reconstruction");
        assert_eq!(resent, 1);
    }

    #[tokio::test]
    async fn only_a_get_s_200_is_kept_as_an_instance() {
        // HEAD gets an empty body under the real tag; kept, it would answer the next 304 with
        // nothing. Then a GET, a HEAD, and a GET again: the last must still carry the body.
        let s = start(DeltaLayer::new()).await;
        let layer = DeltaClientLayer::new();
        let stats = layer.stats();
        let mut client = ServiceBuilder::new().layer(layer).service(http_client());
        let url = format!("http://{}/m", s.addr);
        s.set("/m", &model(1));
        assert_eq!(fetch(&mut client, &url).await, (200, model(1)));
        let head = Request::head(&url).body(Full::new(Bytes::new())).unwrap();
        let r = client.ready().await.unwrap().call(head).await.unwrap();
        assert_eq!(r.status(), 200);
        assert!(r.into_body().collect().await.unwrap().to_bytes().is_empty());
        assert_eq!(fetch(&mut client, &url).await, (200, model(1)), "answered from the held instance");
        s.set("/m", &model(2));
        assert_eq!(fetch(&mut client, &url).await, (200, model(2)), "a delta against the held instance");
        let c = stats.snapshot();
        assert_eq!((c.full, c.not_modified, c.reconstructed), (1, 1, 1), "{c:?}");
    }

    #[tokio::test]
    async fn rebuilt_responses_keep_the_headers_the_instance_arrived_with() {
        // A terse server: its 304 and 226 carry only the validator and the delta's fields.
        let v1 = Bytes::from(model(1));
        let v2 = model(2);
        let (t1, t2) = (tower_delta::store::StrongTag::of(&v1), tower_delta::store::StrongTag::of(&v2));
        let delta = Bytes::from(tower_delta::vcdiff::Encoder::new().encode(&v1, &v2));
        let calls = Arc::new(std::sync::atomic::AtomicU32::new(0));
        let (b, c, want) = (v1.clone(), calls.clone(), t2.clone());
        let inner = tower::service_fn(move |_req: Request<Full<Bytes>>| {
            let n = c.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
            let (b, delta, t1, t2) = (b.clone(), delta.clone(), t1.clone(), t2.clone());
            async move {
                let mut r = Response::new(Full::new(Bytes::new()));
                match n {
                    0 => {
                        *r.body_mut() = Full::new(b);
                        let h = r.headers_mut();
                        h.insert("etag", t1.header_value().parse().unwrap());
                        h.insert("content-type", "model/x3d+xml".parse().unwrap());
                        h.insert("content-language", "en".parse().unwrap());
                        h.insert("cache-control", "max-age=10".parse().unwrap());
                    }
                    1 => {
                        *r.status_mut() = StatusCode::NOT_MODIFIED;
                        let h = r.headers_mut();
                        h.insert("etag", t1.header_value().parse().unwrap());
                        h.insert("cache-control", "max-age=20".parse().unwrap());
                    }
                    _ => {
                        *r.status_mut() = StatusCode::from_u16(226).unwrap();
                        let h = r.headers_mut();
                        h.insert("etag", t2.header_value().parse().unwrap());
                        h.insert("im", "vcdiff".parse().unwrap());
                        h.insert("delta-base", t1.header_value().parse().unwrap());
                        *r.body_mut() = Full::new(delta);
                    }
                }
                Ok::<_, Infallible>(r)
            }
        });
        let mut client = ServiceBuilder::new().layer(DeltaClientLayer::new()).service(inner);
        let req = || Request::get("http://x/m").body(Full::new(Bytes::new())).unwrap();
        let first = client.ready().await.unwrap().call(req()).await.unwrap();
        assert_eq!(first.headers()["content-type"], "model/x3d+xml");
        let second = client.ready().await.unwrap().call(req()).await.unwrap();
        assert_eq!(second.status(), 200);
        assert_eq!(second.headers()["content-type"], "model/x3d+xml", "from the 200 it stands for");
        assert_eq!(second.headers()["content-language"], "en");
        assert_eq!(second.headers()["cache-control"], "max-age=20", "updated by the 304");
        assert_eq!(second.into_body().collect().await.unwrap().to_bytes(), v1);
        let third = client.ready().await.unwrap().call(req()).await.unwrap();
        assert_eq!(third.status(), 200);
        assert_eq!(third.headers()["content-type"], "model/x3d+xml", "from the base's 200");
        assert_eq!(third.headers()["etag"], want.header_value().as_str());
        assert!(third.headers().get("im").is_none() && third.headers().get("delta-base").is_none());
        assert_eq!(third.into_body().collect().await.unwrap().to_bytes(), v2);
    }

    /// A client that fetched `body` once from a server whose every conditional request gets
    /// a 304 carrying `etag_of_304`; what its second fetch returns.
    async fn after_a_304_naming(etag_of_304: String) -> Result<(u16, Bytes), DeltaClientError<Infallible>> {
        let body = Bytes::from(model(1));
        let tag = tower_delta::store::StrongTag::of(&body);
        let b = body.clone();
        let inner = tower::service_fn(move |req: Request<Full<Bytes>>| {
            let (b, tag, etag_of_304) = (b.clone(), tag.clone(), etag_of_304.clone());
            async move {
                let mut r = Response::new(Full::new(b));
                r.headers_mut().insert("etag", tag.header_value().parse().unwrap());
                if req.headers().contains_key("if-none-match") {
                    *r.status_mut() = StatusCode::NOT_MODIFIED;
                    *r.body_mut() = Full::new(Bytes::new());
                    r.headers_mut().insert("etag", etag_of_304.parse().unwrap());
                }
                Ok::<_, Infallible>(r)
            }
        });
        let mut client = ServiceBuilder::new().layer(DeltaClientLayer::new()).service(inner);
        let req = || Request::get("http://x/m").body(Full::new(Bytes::new())).unwrap();
        let first = client.ready().await.unwrap().call(req()).await.unwrap();
        assert_eq!(first.into_body().collect().await.unwrap().to_bytes(), body);
        let second = client.ready().await.unwrap().call(req()).await?;
        Ok((second.status().as_u16(), second.into_body().collect().await.unwrap().to_bytes()))
    }

    #[tokio::test]
    async fn a_304_with_the_offered_tag_made_weak_is_answered_and_one_naming_nothing_offered_is_resent() {
        // If-None-Match compares weakly: nginx, compressing, answers with W/ before our tag.
        let tag = tower_delta::store::StrongTag::of(&model(1)).header_value();
        assert_eq!(after_a_304_naming(format!("W/{tag}")).await.expect("answered"), (200, Bytes::from(model(1))));
        // A 304 for a tag never offered answers a condition the caller did not make: it must
        // not reach the caller as if it were the response to its plain GET, which is sent
        // again without the offers (the scripted server then answers 200).
        let other = after_a_304_naming("\"something-else\"".to_owned()).await;
        assert_eq!(other.expect("the plain GET's answer"), (200, Bytes::from(model(1))));
    }

    #[tokio::test]
    async fn tags_of_another_256_bit_hash_are_not_mistaken_for_sha_256() {
        // A server tagging by a hash of its own (here SHA-256 of a prefix and the bytes): its
        // tags have SHA-256's base64url form, but a reconstruction cannot match them.
        let other = |b: &[u8]| tower_delta::store::StrongTag::of(&[&b"salt"[..], b].concat());
        let (v1, v2) = (Bytes::from(model(1)), model(2));
        let (t1, t2) = (other(&v1), other(&v2));
        let (second, resent) = second_fetch_from(v1, t1, &v2, t2).await;
        assert_eq!(second.expect("not an integrity error"), v2);
        assert_eq!(resent, 0, "reconstructed, not sent again");
    }

    #[tokio::test]
    async fn a_compressed_instance_from_a_server_tagging_by_another_hash_is_not_checked_as_sha_256() {
        // With `IM: gzip` no base is applied; how the server tags is known from the offer's
        // 200, whose salted tag did not match its bytes.
        let other = |b: &[u8]| tower_delta::store::StrongTag::of(&[&b"salt"[..], b].concat()).header_value();
        let (inner, _) = scripted(version_2_gzipped_alone(other));
        let layer = DeltaClientLayer::new();
        let stats = layer.stats();
        let mut client = ServiceBuilder::new().layer(layer).service(inner);
        get_via(&mut client, &[]).await.unwrap();
        let (status, _, body) = get_via(&mut client, &[]).await.expect("rebuilt");
        assert_eq!((status, body), (200, Bytes::from(model(2))));
        let s = stats.snapshot();
        assert_eq!((s.reconstructed, s.resent), (1, 0), "{s:?}");
    }

    /// A script: version 1 first, then every answer version 2 gzipped alone (`IM: gzip`);
    /// each tagged by `tag`.
    fn version_2_gzipped_alone(
        tag: impl Fn(&[u8]) -> String,
    ) -> impl Fn(usize) -> Response<Full<Bytes>> + Send + Sync + 'static {
        use std::io::Write;
        let (v1, v2) = (model(1), model(2));
        let (t1, t2) = (tag(&v1), tag(&v2));
        let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
        gz.write_all(&v2).unwrap();
        let gz = gz.finish().unwrap();
        move |n| match n {
            0 => tagged(&v1, 200, &[("etag", t1.clone())]),
            _ => tagged(&gz, 226, &[("im", "gzip".into()), ("etag", t2.clone())]),
        }
    }

    /// Headers of every request a scripted server saw, in order.
    type Seen = Arc<Mutex<Vec<http::HeaderMap>>>;

    /// A scripted server: answer `n` (counting from 0) is `script(n)`; every request's
    /// headers are recorded.
    fn scripted(
        script: impl Fn(usize) -> Response<Full<Bytes>> + Send + Sync + 'static,
    ) -> (
        impl Service<Request<Full<Bytes>>, Response = Response<Full<Bytes>>, Error = Infallible, Future: Send>
        + Clone
        + Send
        + 'static,
        Seen,
    ) {
        let seen = Arc::new(Mutex::new(Vec::new()));
        let (log, script) = (seen.clone(), Arc::new(script));
        let svc = tower::service_fn(move |req: Request<Full<Bytes>>| {
            let n = {
                let mut log = log.lock().unwrap();
                log.push(req.headers().clone());
                log.len() - 1
            };
            let r = script(n);
            async move { Ok::<_, Infallible>(r) }
        });
        (svc, seen)
    }

    fn tagged(body: &[u8], status: u16, headers: &[(&str, String)]) -> Response<Full<Bytes>> {
        let mut r = Response::new(Full::new(Bytes::copy_from_slice(body)));
        *r.status_mut() = StatusCode::from_u16(status).unwrap();
        for (k, v) in headers {
            r.headers_mut().append(http::HeaderName::from_bytes(k.as_bytes()).unwrap(), v.parse().unwrap());
        }
        r
    }

    async fn get_via<S>(
        client: &mut S,
        headers: &[(&str, &str)],
    ) -> Result<(u16, http::HeaderMap, Bytes), DeltaClientError<Infallible>>
    where
        S: Service<
                Request<Full<Bytes>>,
                Response = Response<tower_delta::delta::DeltaBody<Full<Bytes>>>,
                Error = DeltaClientError<Infallible>,
            >,
    {
        let mut req = Request::get("http://x/m").body(Full::new(Bytes::new())).unwrap();
        for (k, v) in headers {
            req.headers_mut().insert(http::HeaderName::from_bytes(k.as_bytes()).unwrap(), v.parse().unwrap());
        }
        let r = client.ready().await.unwrap().call(req).await?;
        let (status, headers) = (r.status().as_u16(), r.headers().clone());
        Ok((status, headers, r.into_body().collect().await.unwrap().to_bytes()))
    }

    #[tokio::test]
    async fn a_226_nobody_asked_for_is_an_error_and_one_the_caller_asked_for_is_its_own() {
        let delta = tower_delta::vcdiff::Encoder::new().encode(b"", &model(1));
        let tag = tower_delta::store::StrongTag::of(&model(1)).header_value();
        let (inner, _) = scripted(move |_| tagged(&delta, 226, &[("im", "vcdiff".into()), ("etag", tag.clone())]));
        let mut client = ServiceBuilder::new().layer(DeltaClientLayer::new()).service(inner);
        let r = get_via(&mut client, &[]).await;
        assert!(matches!(r, Err(DeltaClientError::UnexpectedDelta)), "{:?}", r.map(|r| r.0));
        let (status, _, _) = get_via(&mut client, &[("a-im", "vcdiff")]).await.expect("the caller's own 226");
        assert_eq!(status, 226);
    }

    #[tokio::test]
    async fn a_226_of_the_instance_compressed_alone_is_rebuilt() {
        // `A-IM: vcdiff, gzip, deflate` also accepts `IM: gzip`: the instance itself, gzipped
        // (a server holding none of the offered bases may send that).
        let (inner, _) = scripted(version_2_gzipped_alone(|v| tower_delta::store::StrongTag::of(v).header_value()));
        let mut client = ServiceBuilder::new().layer(DeltaClientLayer::new()).service(inner);
        get_via(&mut client, &[]).await.unwrap();
        let (status, headers, body) = get_via(&mut client, &[]).await.expect("rebuilt");
        assert_eq!((status, body), (200, Bytes::from(model(2))));
        assert!(headers.get("im").is_none());
    }

    /// Two versions of the model, their SHA-256 tags as header values, and the delta 1 → 2.
    struct Versions {
        v1: Vec<u8>,
        v2: Vec<u8>,
        t1: String,
        t2: String,
        delta: Vec<u8>,
    }

    /// A `226` with `IM: vcdiff` of `delta` against `base`, tagged `tag`, with `extra` fields.
    fn delta_226(delta: &[u8], base: &str, tag: &str, extra: &[(&str, String)]) -> Response<Full<Bytes>> {
        let mut fields = vec![("im", "vcdiff".to_owned()), ("delta-base", base.to_owned()), ("etag", tag.to_owned())];
        fields.extend(extra.iter().cloned());
        tagged(delta, 226, &fields)
    }

    fn versions() -> Versions {
        let (v1, v2) = (model(1), model(2));
        let tag = |v: &[u8]| tower_delta::store::StrongTag::of(v).header_value();
        let delta = tower_delta::vcdiff::Encoder::new().encode(&v1, &v2);
        Versions { t1: tag(&v1), t2: tag(&v2), v1, v2, delta }
    }

    #[tokio::test]
    async fn unusable_226s_are_refused_their_bases_forgotten_and_the_get_sent_again_plain() {
        let Versions { v1, v2, t1, t2, delta } = versions();
        let im = || ("im", "vcdiff".to_owned());
        for extra in [
            // Delta-Base present but not an entity tag.
            vec![im(), ("delta-base", "garbage".to_owned()), ("etag", t2.clone())],
            // A weak Delta-Base names no exact bytes to apply the delta to.
            vec![im(), ("delta-base", format!("W/{t1}")), ("etag", t2.clone())],
            // No ETag: RFC 3229 §10.4.1 requires one on a 226.
            vec![im(), ("delta-base", t1.clone())],
        ] {
            let (v1, v2, t1, tag2, delta) = (v1.clone(), v2.clone(), t1.clone(), t2.clone(), delta.clone());
            let (inner, seen) = scripted(move |n| match n {
                0 => tagged(&v1, 200, &[("etag", t1.clone())]),
                1 => tagged(&delta, 226, &extra),
                _ => tagged(&v2, 200, &[("etag", tag2.clone())]),
            });
            let layer = DeltaClientLayer::new();
            let stats = layer.stats();
            let mut client = ServiceBuilder::new().layer(layer).service(inner);
            get_via(&mut client, &[]).await.unwrap();
            let (status, _, body) = get_via(&mut client, &[]).await.expect("answered by the plain GET");
            assert_eq!((status, body), (200, Bytes::from(model(2))));
            assert_eq!(stats.snapshot().resent, 1);
            get_via(&mut client, &[]).await.unwrap();
            let seen = seen.lock().unwrap();
            assert!(seen[2].get("if-none-match").is_none() && seen[2].get("a-im").is_none(), "{:?}", seen[2]);
            // The base that drew the bad answer is not offered again; the new instance is.
            assert_eq!(seen[3]["if-none-match"], t2.as_str(), "{:?}", seen[3]);
        }
        // A 226 nobody offered anything for is still an error: there is nothing to resend.
    }

    #[tokio::test]
    async fn a_tag_with_obs_text_is_offered_back() {
        // RFC 9110 §8.8.3 allows bytes above 0x7f in an entity tag; `HeaderValue::from_str`
        // does not, and refusing the joined list would offer nothing for the resource.
        let tag = "\"caf\u{e9}\"".as_bytes().to_vec();
        let t = tag.clone();
        let (inner, seen) = scripted(move |_| {
            let mut r = tagged(b"body", 200, &[]);
            r.headers_mut().insert("etag", http::HeaderValue::from_bytes(&t).unwrap());
            r
        });
        let mut client = ServiceBuilder::new().layer(DeltaClientLayer::new()).service(inner);
        get_via(&mut client, &[]).await.unwrap();
        get_via(&mut client, &[]).await.unwrap();
        assert_eq!(seen.lock().unwrap()[1]["if-none-match"].as_bytes(), &tag[..]);
    }

    #[tokio::test]
    async fn origin_form_requests_to_two_hosts_do_not_share_instances() {
        let (inner, seen) = scripted(|n| tagged(format!("host {n}").as_bytes(), 200, &[("etag", format!("\"t{n}\""))]));
        let mut client = ServiceBuilder::new().layer(DeltaClientLayer::new()).service(inner);
        let get = |host: &str| Request::get("/").header("host", host).body(Full::new(Bytes::new())).unwrap();
        for host in ["a.example", "b.example", "a.example"] {
            client.ready().await.unwrap().call(get(host)).await.unwrap();
        }
        let seen = seen.lock().unwrap();
        assert!(seen[1].get("if-none-match").is_none(), "a.example's instance offered to b.example: {:?}", seen[1]);
        assert_eq!(seen[2]["if-none-match"], "\"t0\"");
    }

    #[tokio::test]
    async fn a_226_sent_chunked_is_rebuilt_without_its_framing() {
        // hyper's client keeps Transfer-Encoding in the header map; with the Content-Length
        // of the rebuilt body beside it, a server forwarding the 200 would refuse to send it.
        let Versions { v1, t1, t2, delta, .. } = versions();
        let (inner, _) = scripted(move |n| match n {
            0 => tagged(&v1, 200, &[("etag", t1.clone()), ("content-type", "model/x3d+xml".into())]),
            _ => delta_226(
                &delta,
                &t1,
                &t2,
                &[
                    ("transfer-encoding", "chunked".into()),
                    ("connection", "keep-alive, x-hop".into()),
                    ("x-hop", "1".into()),
                    ("keep-alive", "timeout=5".into()),
                ],
            ),
        });
        let mut client = ServiceBuilder::new().layer(DeltaClientLayer::new()).service(inner);
        get_via(&mut client, &[]).await.unwrap();
        let (status, headers, body) = get_via(&mut client, &[]).await.expect("rebuilt");
        assert_eq!((status, &body[..]), (200, &model(2)[..]));
        for gone in ["transfer-encoding", "connection", "x-hop", "keep-alive"] {
            assert!(headers.get(gone).is_none(), "{gone}: {headers:?}");
        }
        assert_eq!(headers["content-length"], model(2).len().to_string().as_str());
        assert_eq!(headers["content-type"], "model/x3d+xml");
    }

    #[tokio::test]
    async fn gzip_of_several_members_is_rebuilt_whole_and_bytes_after_the_stream_are_refused() {
        // RFC 1952 lets a gzip file be several members; a decoder that stops after the first
        // would deliver (and store) a truncated instance under a tag it cannot check.
        use std::io::Write;
        let gz = |part: &[u8]| {
            let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
            e.write_all(part).unwrap();
            e.finish().unwrap()
        };
        let (v1, v2) = (model(1), model(2));
        let half = v2.len() / 2;
        let two_members = [gz(&v2[..half]), gz(&v2[half..])].concat();
        let trailing = [gz(&v2), b"garbage".to_vec()].concat();
        for (body, rebuilt) in [(two_members, true), (trailing, false)] {
            let v1 = v1.clone();
            let v2 = v2.clone();
            // Tags that are not SHA-256: only the decompression can tell right from wrong.
            let (inner, _) = scripted(move |n| match n {
                0 => tagged(&v1, 200, &[("etag", "\"v1\"".into())]),
                1 => tagged(&body, 226, &[("im", "gzip".into()), ("etag", "\"v2\"".into())]),
                _ => tagged(&v2, 200, &[("etag", "\"v2\"".into())]),
            });
            let layer = DeltaClientLayer::new();
            let stats = layer.stats();
            let mut client = ServiceBuilder::new().layer(layer).service(inner);
            get_via(&mut client, &[]).await.unwrap();
            let (status, _, got) = get_via(&mut client, &[]).await.unwrap();
            assert_eq!((status, &got[..]), (200, &model(2)[..]));
            let s = stats.snapshot();
            assert_eq!((s.reconstructed, s.resent), if rebuilt { (1, 0) } else { (0, 1) }, "{s:?}");
        }
    }

    #[tokio::test]
    async fn a_226_marked_no_store_without_im_is_not_kept_and_a_304_updates_what_is() {
        let Versions { v1, t1, t2, delta, .. } = versions();
        let (base, tag1) = (v1.clone(), t1.clone());
        let (inner, seen) = scripted(move |n| match n {
            0 => tagged(&base, 200, &[("etag", tag1.clone()), ("cache-control", "max-age=10".into())]),
            1 => delta_226(&delta, &tag1, &t2, &[("cache-control", "no-store".into())]),
            2 => tagged(b"", 304, &[("etag", tag1.clone()), ("cache-control", "max-age=20".into())]),
            _ => tagged(b"", 304, &[("etag", tag1.clone())]),
        });
        let mut client = ServiceBuilder::new().layer(DeltaClientLayer::new()).service(inner);
        get_via(&mut client, &[]).await.unwrap();
        let (_, _, second) = get_via(&mut client, &[]).await.unwrap();
        assert_eq!(second, Bytes::from(model(2)));
        get_via(&mut client, &[]).await.unwrap();
        assert_eq!(seen.lock().unwrap()[2]["if-none-match"], t1.as_str(), "the no-store result was kept");
        // The 304 of the third request said max-age=20: the stored headers took it, so the
        // fourth's bare 304 is rebuilt with it rather than with the first 200's max-age=10.
        let (status, headers, body) = get_via(&mut client, &[]).await.unwrap();
        assert_eq!((status, body), (200, Bytes::from(model(1))));
        assert_eq!(headers["cache-control"], "max-age=20");
    }

    #[tokio::test]
    async fn cookies_are_not_replayed_no_store_is_not_kept_and_the_caller_s_conditions_stand() {
        let v1 = model(1);
        let t1 = tower_delta::store::StrongTag::of(&v1).header_value();
        let (body, tag) = (v1.clone(), t1.clone());
        let (inner, seen) = scripted(move |n| match n {
            0 => tagged(&body, 200, &[("etag", tag.clone()), ("set-cookie", "session=alice".into())]),
            _ => tagged(b"", 304, &[("etag", tag.clone())]),
        });
        let mut client = ServiceBuilder::new().layer(DeltaClientLayer::new()).service(inner);
        let (_, first, _) = get_via(&mut client, &[]).await.unwrap();
        assert_eq!(first["set-cookie"], "session=alice", "the response that set it carries it");
        let (status, rebuilt, body) = get_via(&mut client, &[]).await.unwrap();
        assert_eq!((status, body), (200, Bytes::from(model(1))));
        assert!(rebuilt.get("set-cookie").is_none(), "{rebuilt:?}");
        // The caller's own If-Modified-Since: no If-None-Match of ours beside it.
        get_via(&mut client, &[("if-modified-since", "Sat, 01 Jan 2000 00:00:00 GMT")]).await.unwrap();
        let last = seen.lock().unwrap().last().cloned().unwrap();
        assert!(last.get("if-none-match").is_none() && last.get("a-im").is_none(), "{last:?}");

        let (body, tag) = (v1.clone(), t1.clone());
        let (inner, seen) =
            scripted(move |_| tagged(&body, 200, &[("etag", tag.clone()), ("cache-control", "no-store".into())]));
        let mut client = ServiceBuilder::new().layer(DeltaClientLayer::new()).service(inner);
        get_via(&mut client, &[]).await.unwrap();
        get_via(&mut client, &[]).await.unwrap();
        let second = seen.lock().unwrap()[1].clone();
        assert!(second.get("if-none-match").is_none(), "a no-store instance was kept: {second:?}");
    }
}
