//! RFC 9842 on the wire: a hyper server with `DictionaryLayer` on a loopback port, requests
//! written as raw bytes, responses parsed from the socket. Every `dcz` body is decoded by the
//! zstd CLI and every `dcb` body by Google's brotli library, and compared byte for byte with
//! the identity body a plain GET returns.

use bytes::Bytes;
use http::{Request, Response, StatusCode};
use http_body_util::Full;
use hyper::body::Incoming;
use hyper_util::rt::TokioIo;
use hyper_util::service::TowerToHyperService;
use std::convert::Infallible;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tower::ServiceBuilder;
use tower_delta::delta::DeltaLayer;
use tower_delta::dictionary::{
    DictionaryCoding, DictionaryHash, DictionaryLayer, SecureContext, SecureTransport, UseAsDictionary,
};

mod common;
use common::dictionary_peers::{
    google_brotli_decode, google_brotli_decode_dcb, gzip_cli_decode, zstd_cli_decode, zstd_cli_decode_dcz,
};
use common::{Scratch, Wire, lcg_bytes, lod};

async fn origin(req: Request<Incoming>) -> Result<Response<Full<Bytes>>, Infallible> {
    let path = req.uri().path().to_owned();
    let body = match path.as_str() {
        p if p.starts_with("/lod/") => p[5..].parse().ok().map(lod),
        "/big" => Some(lod(40)),
        "/noise" => Some(lcg_bytes(7, 20_000)),
        "/own-dictionary" | "/public" | "/partial" | "/no-transform" | "/gzipped" | "/stale" => Some(lod(1)),
        "/lying-etag" => Some(lod(3)),
        "/no-store" => Some([&lod(1)[..], b"<!-- not for keeping -->"].concat()),
        "/private" => Some([&lod(1)[..], b"<!-- mine -->"].concat()),
        "/sets-cookie" => Some([&lod(1)[..], b"<!-- alice's -->"].concat()),
        "/cookie-varied" => Some([&lod(1)[..], b"<!-- bob's -->"].concat()),
        "/qualified-private" => Some(lod(2)),
        _ => None,
    };
    let mut response = Response::new(Full::new(Bytes::from(body.clone().unwrap_or_default())));
    let h = response.headers_mut();
    h.insert("content-type", "model/x3d+xml".parse().unwrap());
    h.insert("accept-ranges", "bytes".parse().unwrap());
    match path.as_str() {
        "/own-dictionary" => {
            h.insert("use-as-dictionary", r#"match="/own/*", id="upstream""#.parse().unwrap());
            h.insert("cache-control", "max-age=60".parse().unwrap());
        }
        "/public" => {
            h.insert("cache-control", "public, max-age=60".parse().unwrap());
        }
        "/partial" => {
            *response.status_mut() = StatusCode::PARTIAL_CONTENT;
            response.headers_mut().insert("content-range", "bytes 0-9/100".parse().unwrap());
        }
        "/no-transform" => {
            h.insert("cache-control", "no-transform".parse().unwrap());
        }
        "/gzipped" => {
            h.insert("content-encoding", "gzip".parse().unwrap());
        }
        "/no-store" => {
            h.insert("cache-control", "no-store".parse().unwrap());
        }
        "/stale" => {
            h.insert("cache-control", "max-age=0".parse().unwrap());
        }
        "/private" => {
            h.insert("cache-control", "private, max-age=60".parse().unwrap());
        }
        "/qualified-private" => {
            h.insert("cache-control", r#"max-age=600, private="set-cookie""#.parse().unwrap());
        }
        "/sets-cookie" => {
            h.insert("set-cookie", "session=alice".parse().unwrap());
        }
        "/cookie-varied" => {
            h.insert("vary", "Accept-Encoding, Cookie".parse().unwrap());
        }
        "/cors" => {}
        // A tag naming other bytes (lod 1's SHA-256) than the body's.
        "/lying-etag" => {
            h.insert("etag", tower_delta::store::StrongTag::of(&lod(1)).header_value().parse().unwrap());
        }
        _ => {}
    }
    if req.headers().get("origin").is_some_and(|o| o == "https://friend.example") {
        response.headers_mut().insert("access-control-allow-origin", "https://friend.example".parse().unwrap());
    }
    if body.is_none() {
        *response.status_mut() = StatusCode::NOT_FOUND;
    }
    if req.method() == http::Method::POST {
        *response.body_mut() = Full::new(Bytes::from_static(b"posted"));
    }
    Ok(response)
}

/// The layer every test starts from: LODs (and /big, /noise) are dictionaries for `/lod/*`,
/// and loopback requests count as secure, as browsers treat them.
fn layer() -> DictionaryLayer {
    DictionaryLayer::new().secure_context(SecureContext::TlsOrLoopback).use_as_dictionary(
        |req: &http::request::Parts| {
            let p = req.uri.path();
            (p.starts_with("/lod/") || p == "/big" || p == "/noise").then(|| UseAsDictionary::new("/lod/*"))
        },
    )
}

/// Serves `svc` on a loopback port; `tls` marks every request as a TLS accept loop would.
async fn serve<S, B>(svc: S, tls: bool) -> std::net::SocketAddr
where
    S: tower::Service<Request<Incoming>, Response = Response<B>> + Clone + Send + 'static,
    B: http_body::Body<Data = Bytes> + Send + 'static,
    B::Error: Into<Box<dyn std::error::Error + Send + Sync>>,
    S::Future: Send + 'static,
    S::Error: std::error::Error + Send + Sync + 'static,
{
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    tokio::spawn(async move {
        loop {
            let Ok((stream, _)) = listener.accept().await else { continue };
            let svc = svc.clone();
            let svc = tower::ServiceExt::map_request(svc, move |mut req: Request<Incoming>| {
                if tls {
                    req.extensions_mut().insert(SecureTransport);
                }
                req
            });
            let svc = TowerToHyperService::new(svc);
            tokio::spawn(async move {
                let _ = hyper::server::conn::http1::Builder::new().serve_connection(TokioIo::new(stream), svc).await;
            });
        }
    });
    addr
}

async fn start(layer: DictionaryLayer) -> std::net::SocketAddr {
    serve(ServiceBuilder::new().layer(layer).service(tower::service_fn(origin)), false).await
}

/// Sends `head` (request line and headers, no Host, no final blank line) with `Host: host`
/// and reads the response until the server closes the connection.
async fn raw_to(addr: std::net::SocketAddr, host: &str, head: &str) -> Wire {
    let mut stream = TcpStream::connect(addr).await.unwrap();
    let request = format!("{head}\r\nHost: {host}\r\nConnection: close\r\n\r\n");
    stream.write_all(request.as_bytes()).await.unwrap();
    let mut bytes = Vec::new();
    stream.read_to_end(&mut bytes).await.unwrap();
    Wire::parse(&bytes)
}

async fn raw(addr: std::net::SocketAddr, head: &str) -> Wire {
    raw_to(addr, "localhost", head).await
}

fn get(path: &str, extra: &[&str]) -> String {
    let mut s = format!("GET {path} HTTP/1.1");
    for h in extra {
        s.push_str("\r\n");
        s.push_str(h);
    }
    s
}

fn available(body: &[u8]) -> String {
    format!("Available-Dictionary: {}", DictionaryHash::of(body).to_header_value())
}

const BROWSER: &str = "Accept-Encoding: gzip, deflate, br, zstd, dcb, dcz";

fn vary_has_both(w: &Wire) -> bool {
    let vary: Vec<String> = w.all("vary").iter().map(|v| v.to_ascii_lowercase()).collect();
    let listed = |t: &str| vary.iter().flat_map(|v| v.split(',')).any(|x| x.trim() == t);
    listed("accept-encoding") && listed("available-dictionary")
}

/// The response is the identity body of `path`, varied on both request fields.
async fn assert_identity(addr: std::net::SocketAddr, w: &Wire, path: &str) {
    let plain = raw(addr, &get(path, &[])).await;
    assert_eq!(w.status, 200);
    assert_eq!(w.header("content-encoding"), None, "{:?}", w.headers);
    assert_eq!(w.body, plain.body);
    assert!(vary_has_both(w), "{:?}", w.headers);
}

/// Fetches LOD 1 (so the layer holds it), then asks for `path` offering LOD 1 with `extra`.
async fn next_lod(addr: std::net::SocketAddr, path: &str, extra: &[&str]) -> Wire {
    let first = raw(addr, &get("/lod/1", &[])).await;
    assert_eq!(first.status, 200);
    let offer = available(&first.body);
    let mut headers = vec![offer.as_str()];
    headers.extend_from_slice(extra);
    raw(addr, &get(path, &headers)).await
}

#[tokio::test]
async fn a_dictionary_response_announces_itself_with_freshness_and_vary() {
    let addr = start(layer()).await;
    let w = raw(addr, &get("/lod/1", &[])).await;
    assert_eq!(w.status, 200);
    assert_eq!(w.header("use-as-dictionary"), Some(r#"match="/lod/*""#));
    assert_eq!(w.header("cache-control"), Some("max-age=3600"));
    assert!(vary_has_both(&w));
    assert_eq!(w.body, lod(1));
    assert_eq!(w.header("content-length"), Some(lod(1).len().to_string().as_str()));
}

#[tokio::test]
async fn the_next_lod_arrives_dcz_and_the_zstd_cli_decodes_it() {
    let addr = start(layer()).await;
    let w = next_lod(addr, "/lod/2", &[BROWSER]).await;
    assert_eq!(w.status, 200);
    assert_eq!(w.header("content-encoding"), Some("dcz"));
    assert!(vary_has_both(&w));
    assert_eq!(w.header("content-length"), Some(w.body.len().to_string().as_str()));
    assert_eq!(w.header("accept-ranges"), None, "ranges of the identity bytes do not apply");
    assert!(w.all("cache-control").join(", ").contains("private"));
    // It is a dictionary in its turn, for the LOD after it.
    assert_eq!(w.header("use-as-dictionary"), Some(r#"match="/lod/*""#));
    assert!(w.body.len() * 5 < lod(2).len(), "{} of {}", w.body.len(), lod(2).len());
    let dir = Scratch::new("dict-wire-dcz");
    assert_eq!(zstd_cli_decode_dcz(&dir, &lod(1), &w.body).unwrap(), lod(2));
}

#[tokio::test]
async fn dcb_by_preference_or_q_value_and_googles_brotli_decodes_it() {
    let dir = Scratch::new("dict-wire-dcb");
    let addr = start(layer().prefer(DictionaryCoding::Dcb)).await;
    let w = next_lod(addr, "/lod/3", &[BROWSER]).await;
    assert_eq!(w.header("content-encoding"), Some("dcb"));
    assert_eq!(google_brotli_decode_dcb(&dir, &lod(1), &w.body).unwrap(), lod(3));

    let addr = start(layer()).await;
    let w = next_lod(addr, "/lod/3", &["Accept-Encoding: dcz;q=0.5, dcb;q=0.9"]).await;
    assert_eq!(w.header("content-encoding"), Some("dcb"));
    assert_eq!(google_brotli_decode_dcb(&dir, &lod(1), &w.body).unwrap(), lod(3));
    let w = next_lod(addr, "/lod/3", &["Accept-Encoding: dcb;q=0.5, dcz;q=0.9"]).await;
    assert_eq!(w.header("content-encoding"), Some("dcz"));
    assert_eq!(zstd_cli_decode_dcz(&dir, &lod(1), &w.body).unwrap(), lod(3));
}

#[tokio::test]
async fn a_resource_matching_itself_compresses_against_itself() {
    let addr = start(layer()).await;
    let w = next_lod(addr, "/lod/1", &[BROWSER]).await;
    assert_eq!(w.header("content-encoding"), Some("dcz"));
    assert!(w.body.len() < 100, "{}", w.body.len());
    let dir = Scratch::new("dict-wire-self");
    assert_eq!(zstd_cli_decode_dcz(&dir, &lod(1), &w.body).unwrap(), lod(1));
}

#[tokio::test]
async fn unusable_available_dictionary_values_get_the_identity_body() {
    let addr = start(layer()).await;
    raw(addr, &get("/lod/1", &[])).await;
    let good = DictionaryHash::of(&lod(1)).to_header_value();
    let b64 = &good[1..good.len() - 1];
    assert!(b64.contains(['+', '/']), "the URL-safe case below needs a hash that differs in that alphabet");
    let cases = [
        // Unknown hash: a dictionary this server never served.
        format!("Available-Dictionary: {}", DictionaryHash::of(b"other").to_header_value()),
        // Wrong length (31 bytes).
        "Available-Dictionary: :AAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAA==:".to_owned(),
        // Not a byte sequence: a string, a token, bare base64.
        format!("Available-Dictionary: \"{b64}\""),
        "Available-Dictionary: abc".to_owned(),
        format!("Available-Dictionary: {b64}"),
        // URL-safe alphabet is not RFC 8941 base64.
        format!("Available-Dictionary: :{}:", b64.replace('+', "-").replace('/', "_")),
        // A list of two hashes is not one byte sequence.
        format!("Available-Dictionary: {good}, {good}"),
        "Available-Dictionary: :::".to_owned(),
    ];
    for case in &cases {
        let w = raw(addr, &get("/lod/2", &[case, BROWSER])).await;
        assert_identity(addr, &w, "/lod/2").await;
    }
    // Two field lines are a list too.
    let line = format!("Available-Dictionary: {good}");
    let w = raw(addr, &get("/lod/2", &[&line, &line, BROWSER])).await;
    assert_identity(addr, &w, "/lod/2").await;
}

#[tokio::test]
async fn refusals_wildcards_and_half_offers_enable_nothing() {
    let addr = start(layer()).await;
    for ae in [
        "Accept-Encoding: dcz;q=0, dcb;q=0",
        "Accept-Encoding: *",
        "Accept-Encoding: gzip, br, zstd",
        "Accept-Encoding: xdcz, dcz-1, dcbx",
    ] {
        let w = next_lod(addr, "/lod/2", &[ae]).await;
        assert_identity(addr, &w, "/lod/2").await;
    }
    // A hash without a coding.
    let w = next_lod(addr, "/lod/2", &[]).await;
    assert_identity(addr, &w, "/lod/2").await;
    // A coding without a hash.
    let w = raw(addr, &get("/lod/2", &[BROWSER])).await;
    assert_identity(addr, &w, "/lod/2").await;
    // One refused, the other taken.
    let w = next_lod(addr, "/lod/2", &["Accept-Encoding: dcz;q=0, dcb"]).await;
    assert_eq!(w.header("content-encoding"), Some("dcb"));
}

#[tokio::test]
async fn dictionary_id_is_never_trusted_without_the_hash() {
    let addr = start(layer()).await;
    // A lying id next to the right hash: the hash decides, and the body decodes.
    let w = next_lod(addr, "/lod/2", &[BROWSER, "Dictionary-ID: \"lod-9\""]).await;
    assert_eq!(w.header("content-encoding"), Some("dcz"));
    let dir = Scratch::new("dict-wire-id");
    assert_eq!(zstd_cli_decode_dcz(&dir, &lod(1), &w.body).unwrap(), lod(2));
    // An id alone names nothing.
    let w = raw(addr, &get("/lod/2", &[BROWSER, "Dictionary-ID: \"lod-1\""])).await;
    assert_identity(addr, &w, "/lod/2").await;
}

#[tokio::test]
async fn cross_site_fetches_need_a_readable_response() {
    let addr = start(layer()).await;
    let site = "Sec-Fetch-Site: cross-site";
    // Not readable by the page: no-cors, or cors without a matching Allow-Origin.
    for extra in [
        vec![site, "Sec-Fetch-Mode: no-cors"],
        vec![site, "Sec-Fetch-Mode: cors", "Origin: https://stranger.example"],
        vec![site, "Sec-Fetch-Mode: cors"],
    ] {
        let mut headers = vec![BROWSER];
        headers.extend(extra);
        let w = next_lod(addr, "/lod/2", &headers).await;
        assert_identity(addr, &w, "/lod/2").await;
    }
    // The origin allows the page to read it: compressed.
    let w = next_lod(addr, "/lod/2", &[BROWSER, site, "Sec-Fetch-Mode: cors", "Origin: https://friend.example"]).await;
    assert_eq!(w.header("content-encoding"), Some("dcz"));
    // Same-origin and navigations pass without CORS.
    for extra in [["Sec-Fetch-Site: same-origin", "Sec-Fetch-Mode: cors"], [site, "Sec-Fetch-Mode: navigate"]] {
        let mut headers = vec![BROWSER];
        headers.extend(extra);
        let w = next_lod(addr, "/lod/2", &headers).await;
        assert_eq!(w.header("content-encoding"), Some("dcz"), "{extra:?}");
    }
}

#[tokio::test]
async fn only_secure_contexts_get_dictionary_compression() {
    // Loopback names count as secure under TlsOrLoopback; other hosts over plain TCP do not.
    let addr = start(layer()).await;
    let first = raw_to(addr, "tower-delta.example", &get("/lod/1", &[])).await;
    let offer = available(&first.body);
    let w = raw_to(addr, "tower-delta.example", &get("/lod/2", &[&offer, BROWSER])).await;
    assert_eq!(w.header("content-encoding"), None);
    assert!(vary_has_both(&w));
    for host in ["127.0.0.1", "localhost:8080", "[::1]:1"] {
        let w = raw_to(addr, host, &get("/lod/2", &[&offer, BROWSER])).await;
        assert_eq!(w.header("content-encoding"), Some("dcz"), "{host}");
    }
    // The default, TLS only: plain TCP to localhost is refused...
    let plain =
        DictionaryLayer::new().use_as_dictionary(|_: &http::request::Parts| Some(UseAsDictionary::new("/lod/*")));
    let addr = start(plain.clone()).await;
    let w = next_lod(addr, "/lod/2", &[BROWSER]).await;
    assert_eq!(w.header("content-encoding"), None);
    // ...and requests marked by a TLS accept loop are served.
    let tls = serve(ServiceBuilder::new().layer(plain).service(tower::service_fn(origin)), true).await;
    let w = next_lod(tls, "/lod/2", &[BROWSER]).await;
    assert_eq!(w.header("content-encoding"), Some("dcz"));
}

#[tokio::test]
async fn head_gets_the_headers_get_would_and_no_body() {
    let addr = start(layer()).await;
    let first = raw(addr, &get("/lod/1", &[])).await;
    let offer = available(&first.body);
    let got = raw(addr, &get("/lod/2", &[&offer, BROWSER])).await;
    let head = raw(addr, &format!("HEAD /lod/2 HTTP/1.1\r\n{offer}\r\n{BROWSER}")).await;
    assert_eq!(head.status, 200);
    assert!(head.body.is_empty());
    for name in ["content-encoding", "content-length", "vary", "etag", "use-as-dictionary", "cache-control"] {
        assert_eq!(head.header(name), got.header(name), "{name}");
    }
}

#[tokio::test]
async fn ineligible_responses_pass_through_untouched() {
    let addr = start(layer().use_as_dictionary(|_: &http::request::Parts| Some(UseAsDictionary::new("/*")))).await;
    let dict = raw(addr, &get("/lod/1", &[])).await;
    let offer = available(&dict.body);
    for path in ["/partial", "/no-transform", "/gzipped", "/missing"] {
        let w = raw(addr, &get(path, &[&offer, BROWSER])).await;
        assert_ne!(w.header("content-encoding"), Some("dcz"), "{path}");
        assert_eq!(w.header("use-as-dictionary"), None, "{path}");
        assert!(!vary_has_both(&w), "{path}: not eligible, so not varied");
    }
    let post = raw(addr, &format!("POST /lod/2 HTTP/1.1\r\n{offer}\r\n{BROWSER}\r\nContent-Length: 0")).await;
    assert_eq!(post.body, b"posted");
    assert_eq!(post.header("content-encoding"), None);
    // no-store: still compressed on request (it is the client's dictionary that counts), but
    // never kept as one, since a client would not store it either.
    let w = raw(addr, &get("/no-store", &[])).await;
    assert_eq!(w.header("cache-control"), Some("no-store"));
    let w = raw(addr, &get("/lod/2", &[&available(&w.body), BROWSER])).await;
    assert_eq!(w.header("content-encoding"), None);
}

#[tokio::test]
async fn a_response_announcing_its_own_dictionary_is_kept() {
    // What a proxy sees: the upstream sends Use-As-Dictionary itself.
    let addr = start(DictionaryLayer::new().secure_context(SecureContext::TlsOrLoopback)).await;
    let own = raw(addr, &get("/own-dictionary", &[])).await;
    assert_eq!(own.header("use-as-dictionary"), Some(r#"match="/own/*", id="upstream""#));
    assert_eq!(own.header("cache-control"), Some("max-age=60"), "its own freshness is kept");
    let w = raw(addr, &get("/lod/2", &[&available(&own.body), BROWSER])).await;
    assert_eq!(w.header("content-encoding"), Some("dcz"));
    let dir = Scratch::new("dict-wire-own");
    assert_eq!(zstd_cli_decode_dcz(&dir, &own.body, &w.body).unwrap(), lod(2));
}

/// The dictionary store serves every client: a response only one user may see is not kept
/// (nor announced), so nobody can confirm a guess at it by offering its hash; unless the
/// layer is told such responses are the same for everyone.
#[tokio::test]
async fn responses_for_one_user_are_not_kept_as_dictionaries() {
    let everything = || layer().use_as_dictionary(|_: &http::request::Parts| Some(UseAsDictionary::new("/*")));
    let addr = start(everything()).await;
    let mine = raw(addr, &get("/private", &[])).await;
    assert_eq!(mine.status, 200);
    assert_eq!(mine.header("use-as-dictionary"), None, "{:?}", mine.headers);
    let w = raw(addr, &get("/lod/2", &[&available(&mine.body), BROWSER])).await;
    assert_identity(addr, &w, "/lod/2").await;
    // Nor what sets a cookie, or varies by one.
    for path in ["/sets-cookie", "/cookie-varied"] {
        let theirs = raw(addr, &get(path, &["Cookie: user=alice"])).await;
        assert_eq!(theirs.status, 200);
        assert_eq!(theirs.header("use-as-dictionary"), None, "{path}: {:?}", theirs.headers);
        let w = raw(addr, &get("/lod/2", &[&available(&theirs.body), BROWSER])).await;
        assert_identity(addr, &w, "/lod/2").await;
    }
    // An answer to Authorization, unless the response says a shared cache may keep it.
    let authorized = raw(addr, &get("/lod/3", &["Authorization: Bearer secret"])).await;
    assert_eq!(authorized.header("use-as-dictionary"), None);
    let w = raw(addr, &get("/lod/2", &[&available(&authorized.body), BROWSER])).await;
    assert_identity(addr, &w, "/lod/2").await;
    let public = raw(addr, &get("/public", &["Authorization: Bearer secret"])).await;
    assert_eq!(public.header("use-as-dictionary"), Some(r#"match="/*""#));
    let w = raw(addr, &get("/lod/2", &[&available(&public.body), BROWSER])).await;
    assert_eq!(w.header("content-encoding"), Some("dcz"));

    // `private="set-cookie"` leaves the body storable by shared caches: a coded response
    // still gets a plain `private`.
    let w = raw(addr, &get("/qualified-private", &[&available(&public.body), BROWSER])).await;
    assert_eq!(w.header("content-encoding"), Some("dcz"));
    let cc = w.all("cache-control").join(", ");
    assert!(cc.split(',').any(|d| d.trim() == "private"), "{cc}");

    let addr = start(everything().private_dictionaries(true)).await;
    let mine = raw(addr, &get("/private", &[])).await;
    assert!(mine.header("use-as-dictionary").is_some());
    let w = raw(addr, &get("/lod/2", &[&available(&mine.body), BROWSER])).await;
    assert_eq!(w.header("content-encoding"), Some("dcz"));
    let dir = Scratch::new("dict-wire-private");
    assert_eq!(zstd_cli_decode_dcz(&dir, &mine.body, &w.body).unwrap(), lod(2));
}

/// A response the layer has nothing to do with (no rule for it, no offer, no plain coding)
/// streams on as it comes: a body that has sent its first bytes and then waits reaches the
/// client's socket, instead of being held until it ends.
#[tokio::test]
async fn a_response_with_nothing_to_do_streams_instead_of_being_held() {
    use http_body_util::StreamBody;
    let svc = ServiceBuilder::new().layer(layer()).service(tower::service_fn(|_req: Request<Incoming>| async {
        let first = futures_lite::stream::once(Ok::<_, Infallible>(hyper::body::Frame::data(Bytes::from_static(
            b"first bytes",
        ))));
        let body = StreamBody::new(futures_lite::StreamExt::chain(first, futures_lite::stream::pending()));
        let mut response = Response::new(body);
        response.headers_mut().insert("content-length", "100000".parse().unwrap());
        Ok::<_, Infallible>(response)
    }));
    let addr = serve(svc, false).await;
    let mut stream = TcpStream::connect(addr).await.unwrap();
    stream.write_all(b"GET /stream HTTP/1.1\r\nHost: localhost\r\n\r\n").await.unwrap();
    let mut seen = Vec::new();
    let got_first = tokio::time::timeout(std::time::Duration::from_secs(10), async {
        let mut buf = [0u8; 4096];
        while !seen.windows(11).any(|w| w == b"first bytes") {
            let n = stream.read(&mut buf).await.unwrap();
            assert!(n > 0, "closed early");
            seen.extend_from_slice(&buf[..n]);
        }
    })
    .await;
    assert!(got_first.is_ok(), "the first bytes never arrived: {}", String::from_utf8_lossy(&seen));
    let head = String::from_utf8_lossy(&seen).to_ascii_lowercase();
    assert!(head.contains("vary: accept-encoding, available-dictionary"), "{head}");
}

#[tokio::test]
async fn dictionaries_the_layer_does_not_keep_are_not_announced() {
    // Announced but not kept, a dictionary would be advertised by the browser (and preferred
    // for its longer match) where the server can compress nothing with it.
    let addr = start(layer().max_dictionary(lod(40).len() as u64 - 1)).await;
    let big = raw(addr, &get("/big", &[])).await;
    assert_eq!(big.header("use-as-dictionary"), None, "over the cap");
    assert_eq!(big.header("cache-control"), None, "its caching left as the origin sent it");
    let w = raw(addr, &get("/lod/2", &[&available(&big.body), BROWSER])).await;
    assert_identity(addr, &w, "/lod/2").await;

    let addr = start(layer().use_as_dictionary(|_: &http::request::Parts| Some(UseAsDictionary::new("/*")))).await;
    let w = raw(addr, &get("/no-store", &[])).await;
    assert_eq!((w.header("use-as-dictionary"), w.header("cache-control")), (None, Some("no-store")));
    // Never fresh, so never registered by a client.
    let w = raw(addr, &get("/stale", &[])).await;
    assert_eq!((w.header("use-as-dictionary"), w.header("cache-control")), (None, Some("max-age=0")));
    // A match on another origin is one no client uses (RFC 9842 §2.2.2).
    for pattern in ["https://cdn.example/*", "//cdn.example/*"] {
        let addr =
            start(layer().use_as_dictionary(move |_: &http::request::Parts| Some(UseAsDictionary::new(pattern)))).await;
        let w = raw(addr, &get("/lod/1", &[])).await;
        assert_eq!(w.header("use-as-dictionary"), None, "{pattern}");
        let w = raw(addr, &get("/lod/2", &[&available(&lod(1)), BROWSER])).await;
        assert_identity(addr, &w, "/lod/2").await;
    }
}

#[tokio::test]
async fn a_zstd_level_out_of_range_is_clamped_rather_than_declining_everything() {
    let addr = start(layer().dcz_level(100)).await;
    raw(addr, &get("/lod/1", &[])).await;
    let w = raw(addr, &get("/lod/2", &[&available(&lod(1)), BROWSER])).await;
    assert_eq!(w.header("content-encoding"), Some("dcz"), "{:?}", w.headers);
}

#[tokio::test]
async fn a_compression_no_smaller_than_the_body_is_declined() {
    let addr = start(layer()).await;
    let first = raw(addr, &get("/lod/1", &[])).await;
    let w = raw(addr, &get("/noise", &[&available(&first.body), BROWSER])).await;
    assert_identity(addr, &w, "/noise").await;
}

#[tokio::test]
async fn compressed_responses_are_private_and_tags_weak() {
    let addr = start(layer().use_as_dictionary(|_: &http::request::Parts| Some(UseAsDictionary::new("/*")))).await;
    let first = raw(addr, &get("/lod/1", &[])).await;
    let w = raw(addr, &get("/public", &[&available(&first.body), BROWSER])).await;
    assert_eq!(w.header("content-encoding"), Some("dcz"));
    let cc = w.all("cache-control").join(", ");
    assert!(cc.contains("max-age=60") && cc.contains("private") && !cc.contains("public"), "{cc}");

    // Stacked on the delta layer, which tags instances: the dcz variant's tag is the weak form
    // of the identity's, and revalidating with it gets a 304 that varies like the 200.
    let svc = ServiceBuilder::new().layer(layer()).layer(DeltaLayer::new()).service(tower::service_fn(origin));
    let addr = serve(svc, false).await;
    let plain = raw(addr, &get("/lod/2", &[])).await;
    let strong = plain.header("etag").unwrap().to_owned();
    let w = next_lod(addr, "/lod/2", &[BROWSER]).await;
    assert_eq!(w.header("content-encoding"), Some("dcz"));
    assert_eq!(w.header("etag"), Some(format!("W/{strong}").as_str()));
    let inm = format!("If-None-Match: W/{strong}");
    let w = next_lod(addr, "/lod/2", &[BROWSER, &inm]).await;
    assert_eq!(w.status, 304);
    assert!(vary_has_both(&w), "{:?}", w.headers);
    // RFC 9110 §15.4.5: the 304 carries the tag and the privacy of the dcz it validates...
    assert_eq!(w.header("etag"), Some(format!("W/{strong}").as_str()));
    assert!(w.all("cache-control").join(",").split(',').any(|d| d.trim() == "private"), "{:?}", w.headers);
    // ...and a 304 validating the identity variant keeps its strong tag.
    let w = raw(addr, &get("/lod/2", &[&format!("If-None-Match: {strong}")])).await;
    assert_eq!(w.status, 304);
    assert_eq!(w.header("etag"), Some(strong.as_str()));
    // And RFC 3229 answers pass through the dictionary layer untouched.
    let first = raw(addr, &get("/lod/1", &[])).await;
    let w = raw(addr, &get("/lod/1", &["A-IM: vcdiff", &format!("If-None-Match: {}", first.header("etag").unwrap())]))
        .await;
    assert_eq!(w.status, 304);
}

#[tokio::test]
async fn without_a_dictionary_plain_codings_by_q_value_decoded_by_their_own_tools() {
    let addr = start(layer().plain_compression(true)).await;
    let identity = raw(addr, &get("/lod/2", &[])).await;
    assert_eq!(identity.header("content-encoding"), None, "no Accept-Encoding: identity");
    let dir = Scratch::new("dict-wire-plain");
    type Decoder = fn(&Scratch, &[u8]) -> Result<Vec<u8>, String>;
    let cases: [(&str, &str, Decoder); 5] = [
        (BROWSER, "br", google_brotli_decode),
        ("Accept-Encoding: gzip, zstd", "zstd", zstd_cli_decode),
        ("Accept-Encoding: gzip;q=1, br;q=0.5", "gzip", gzip_cli_decode),
        ("Accept-Encoding: x-gzip", "gzip", gzip_cli_decode),
        ("Accept-Encoding: zstd;q=0.9, br;q=0.8", "zstd", zstd_cli_decode),
    ];
    for (accept, coding, decode) in cases {
        let w = raw(addr, &get("/lod/2", &[accept])).await;
        assert_eq!(w.status, 200);
        assert_eq!(w.header("content-encoding"), Some(coding), "{accept}");
        assert_eq!(w.header("content-length"), Some(w.body.len().to_string().as_str()));
        assert!(w.body.len() < identity.body.len() / 2, "{accept}: {} bytes", w.body.len());
        assert_eq!(decode(&dir, &w.body).unwrap(), identity.body, "{accept}");
        assert!(vary_has_both(&w), "{:?}", w.headers);
        assert_eq!(w.header("accept-ranges"), None, "ranges would name identity bytes");
        assert!(!w.all("cache-control").join(",").contains("private"), "plain codings stay shareable");
    }
    for accept in ["Accept-Encoding: *", "Accept-Encoding: br;q=0, gzip;q=0", "Accept-Encoding: deflate, identity"] {
        let w = raw(addr, &get("/lod/2", &[accept])).await;
        assert_eq!(w.header("content-encoding"), None, "{accept}");
        assert_eq!(w.body, identity.body);
    }
    // A dictionary the client holds wins over a plain coding; one it does not hold leaves it.
    let w = next_lod(addr, "/lod/2", &[BROWSER]).await;
    assert_eq!(w.header("content-encoding"), Some("dcz"));
    let unknown = available(b"not a dictionary anybody served");
    let w = raw(addr, &get("/lod/2", &[&unknown, BROWSER])).await;
    assert_eq!(w.header("content-encoding"), Some("br"));
    // HEAD: the headers GET gets.
    let got = raw(addr, &get("/lod/3", &[BROWSER])).await;
    let head = raw(addr, &format!("HEAD /lod/3 HTTP/1.1\r\n{BROWSER}")).await;
    assert!(head.body.is_empty());
    for name in ["content-encoding", "content-length", "vary", "use-as-dictionary"] {
        assert_eq!(head.header(name), got.header(name), "{name}");
    }
    // What is not eligible, or would not shrink, goes out as it was.
    for path in ["/noise", "/gzipped", "/no-transform", "/partial"] {
        let w = raw(addr, &get(path, &[BROWSER])).await;
        assert_ne!(w.header("content-encoding"), Some("br"), "{path}");
    }
    // Off by default.
    let addr = start(layer()).await;
    assert_eq!(raw(addr, &get("/lod/2", &[BROWSER])).await.header("content-encoding"), None);
}

#[tokio::test]
async fn plain_codings_keep_deltas_and_revalidation_working_over_the_delta_layer() {
    let svc = ServiceBuilder::new()
        .layer(layer().plain_compression(true))
        // Every LOD a base for every other, as `serve` scopes them.
        .layer(DeltaLayer::new().scope(|_: &http::request::Parts| tower_delta::store::ResourceKey::new("lods")))
        .service(tower::service_fn(origin));
    let addr = serve(svc, false).await;
    let plain = raw(addr, &get("/lod/1", &[])).await;
    let strong = plain.header("etag").unwrap().to_owned();
    let w = raw(addr, &get("/lod/1", &[BROWSER])).await;
    assert_eq!(w.header("content-encoding"), Some("br"));
    assert_eq!(w.header("etag"), Some(format!("W/{strong}").as_str()), "a coding of the instance: weak");
    let w = raw(addr, &get("/lod/1", &[BROWSER, &format!("If-None-Match: W/{strong}")])).await;
    assert_eq!(w.status, 304);
    assert!(vary_has_both(&w), "{:?}", w.headers);
    // A delta is never content-coded on top: the client asked for what it can apply.
    let w = raw(addr, &get("/lod/2", &[BROWSER, "A-IM: vcdiff", &format!("If-None-Match: {strong}")])).await;
    assert_eq!(w.status, 226);
    assert_eq!(w.header("content-encoding"), None);
    let target = raw(addr, &get("/lod/2", &[])).await;
    assert_eq!(common::xdelta3_apply(&plain.body, &w.body), target.body);
}

#[tokio::test]
async fn a_dictionary_is_kept_under_the_hash_of_its_bytes_whatever_its_etag_says() {
    let addr = start(layer().use_as_dictionary(|_: &http::request::Parts| Some(UseAsDictionary::new("/*")))).await;
    let one = raw(addr, &get("/lod/1", &[])).await;
    let liar = raw(addr, &get("/lying-etag", &[])).await;
    assert_eq!(liar.body, lod(3));
    // Its bytes are a dictionary under their own hash, and lod 1 keeps its own.
    let dir = Scratch::new("dict-wire-liar");
    for (dictionary, name) in [(&liar.body, "lod 3"), (&one.body, "lod 1")] {
        let w = raw(addr, &get("/lod/2", &[&available(dictionary), BROWSER])).await;
        assert_eq!(w.header("content-encoding"), Some("dcz"), "{name}");
        assert_eq!(zstd_cli_decode_dcz(&dir, dictionary, &w.body).unwrap(), lod(2), "{name}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_crowd_asking_for_one_new_encoding_leaves_permits_for_the_others() {
    // Two permits. A computes a slow dcb (quality 11 over megabytes); B asks for the same pair
    // and waits for A's result; C, a small pair, must get the second permit instead of
    // queueing behind A.
    let addr = start(layer().max_concurrent_encodings(2).dcb_quality(11)).await;
    raw(addr, &get("/lod/300", &[])).await;
    raw(addr, &get("/lod/1", &[])).await;
    let big = get("/lod/301", &[&available(&lod(300)), "Accept-Encoding: dcb"]);
    let a = tokio::spawn({
        let big = big.clone();
        async move { raw(addr, &big).await }
    });
    tokio::time::sleep(std::time::Duration::from_millis(200)).await;
    let b = tokio::spawn(async move { raw(addr, &big).await });
    tokio::time::sleep(std::time::Duration::from_millis(200)).await;
    let c = raw(addr, &get("/lod/2", &[&available(&lod(1)), "Accept-Encoding: dcb"])).await;
    assert_eq!(c.header("content-encoding"), Some("dcb"));
    assert!(!a.is_finished(), "C waited for A's encoding to end (or A's was not slow)");
    for w in [a.await.unwrap(), b.await.unwrap()] {
        assert_eq!(w.header("content-encoding"), Some("dcb"), "{:?}", w.headers);
    }
}
