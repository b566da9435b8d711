//! SDCH on the wire: a hyper server with `SdchLayer` on a loopback port, requests written as
//! raw bytes, responses parsed from the socket.
//!
//! Every SDCH body is decoded by Google's open-vcdiff as sent and by xdelta3, neither of which
//! anybody here wrote, and compared byte for byte with the body a plain GET returns. xdelta3
//! reads RFC 3284 only and refuses open-vcdiff's
//! `S` version byte ("VCDIFF input version > 0 is not supported"), so a checksummed body is
//! first rewritten into RFC 3284 by `common::sdch_peer`, which moves no
//! instruction and no data byte: it clears the version byte and each window's checksum bit,
//! drops the checksum varint and shortens the window's length field. Each checksum taken
//! out is then checked against an Adler-32 (seeded with 0, as open-vcdiff calls zlib)
//! computed here over the window's share of xdelta3's output.

use bytes::Bytes;
use http::{Request, Response, StatusCode};
use http_body_util::Full;
use hyper::body::Incoming;
use hyper_util::rt::TokioIo;
use hyper_util::service::TowerToHyperService;
use std::convert::Infallible;
use std::io::Read;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tower::ServiceBuilder;
use tower_delta::dictionary::sdch::{SdchDictionary, SdchLayer};

mod common;
use common::sdch_peer::xdelta3_sdch;
use common::{Wire, lcg_bytes, xdelta3_apply};

const VARY: &str = "Accept-Encoding, Avail-Dictionary";

fn payload(tag: &str) -> Vec<u8> {
    let mut s =
        format!("<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>{tag} models</title></head><body>\n");
    for i in 0..60 {
        s.push_str(&format!("<li class=\"model\"><a href=\"/m/model/{i}\">Model number {i}</a></li>\n"));
    }
    s.into_bytes()
}

/// A page sharing most of its text with dictionary A, plus 2000 random lowercase letters:
/// nothing to copy there, but gzip still shrinks them, so `sdch, gzip` beats `sdch`.
fn page() -> Vec<u8> {
    let mut body = payload("A");
    body.splice(200..200, b"<p>Today's featured model: the Stanford bunny.</p>".iter().copied());
    body.extend(lcg_bytes(9, 2000).into_iter().map(|b| b'a' + b % 26));
    body.extend_from_slice(b"\n</body></html>\n");
    body
}

/// Domain example.com, Path /m: used on example.com and its subdomains under /m.
fn dict_a() -> SdchDictionary {
    SdchDictionary::builder("example.com").path("/m").max_age(86400).payload(payload("A")).build().unwrap()
}

/// Domain .example.org, Port 8080, no Path, no Max-Age.
fn dict_b() -> SdchDictionary {
    SdchDictionary::builder(".example.org").port(8080).payload(payload("B")).build().unwrap()
}

/// Domain example.com, Path /m/deep: more specific than A.
fn dict_c() -> SdchDictionary {
    SdchDictionary::builder("example.com").path("/m/deep").payload(payload("C")).build().unwrap()
}

fn layer() -> SdchLayer {
    SdchLayer::new().dictionary("/dict/a", dict_a()).dictionary("/dict/b", dict_b()).dictionary("dict/c", dict_c())
}

async fn origin(req: Request<Incoming>) -> Result<Response<Full<Bytes>>, Infallible> {
    let mut response = Response::new(Full::new(Bytes::from(page())));
    let headers = response.headers_mut();
    match req.uri().path() {
        "/m/page" | "/m/deep/page" | "/other/page" | "/mobile" => {
            headers.insert("etag", "\"p1\"".parse().unwrap());
        }
        "/m/tiny" => *response.body_mut() = Full::new(Bytes::from_static(b"tiny")),
        "/m/no-transform" => {
            headers.insert("cache-control", "max-age=5, no-transform".parse().unwrap());
        }
        "/m/cached" => {
            headers.insert("cache-control", "public, max-age=60".parse().unwrap());
            headers.insert("etag", "\"v1\"".parse().unwrap());
        }
        "/m/gzipped" => {
            use std::io::Write;
            let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
            e.write_all(&page()).unwrap();
            headers.insert("content-encoding", "gzip".parse().unwrap());
            *response.body_mut() = Full::new(Bytes::from(e.finish().unwrap()));
        }
        // An origin that honours one byte range.
        "/m/range" if req.headers().contains_key("range") => {
            let total = page().len();
            headers.insert("content-range", format!("bytes 0-9/{total}").parse().unwrap());
            *response.status_mut() = StatusCode::PARTIAL_CONTENT;
            *response.body_mut() = Full::new(Bytes::from(page()[..10].to_vec()));
        }
        "/m/range" => {}
        _ => {
            *response.status_mut() = StatusCode::NOT_FOUND;
            *response.body_mut() = Full::new(Bytes::from_static(b"not found"));
        }
    }
    Ok(response)
}

async fn start(layer: SdchLayer) -> std::net::SocketAddr {
    listen(ServiceBuilder::new().layer(layer).service(tower::service_fn(origin))).await
}

/// `svc` behind hyper on a loopback port.
async fn listen<S, B>(svc: S) -> std::net::SocketAddr
where
    S: tower::Service<Request<Incoming>, Response = Response<B>, Error = Infallible> + Clone + Send + 'static,
    S::Future: Send + 'static,
    B: http_body::Body<Data = Bytes> + Send + 'static,
    B::Error: Into<Box<dyn std::error::Error + Send + Sync>>,
{
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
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

/// Sends `head` (request line and headers, without the final blank line) and reads the
/// response until the server closes the connection.
async fn raw(addr: std::net::SocketAddr, head: &str) -> Wire {
    raw_bytes(addr, head.as_bytes()).await
}

async fn raw_bytes(addr: std::net::SocketAddr, head: &[u8]) -> Wire {
    let mut stream = TcpStream::connect(addr).await.unwrap();
    stream.write_all(head).await.unwrap();
    stream.write_all(b"\r\nConnection: close\r\n\r\n").await.unwrap();
    let mut bytes = Vec::new();
    stream.read_to_end(&mut bytes).await.unwrap();
    Wire::parse(&bytes)
}

/// `METHOD path HTTP/1.1` with a Host and the given header lines.
fn req(method: &str, path: &str, host: &str, extra: &[&str]) -> String {
    let mut s = format!("{method} {path} HTTP/1.1\r\nHost: {host}");
    for h in extra {
        s.push_str("\r\n");
        s.push_str(h);
    }
    s
}

fn avail(dict: &SdchDictionary) -> String {
    format!("Avail-Dictionary: {}", dict.client_id())
}

fn vary(w: &Wire) -> String {
    w.all("vary").join(", ")
}

fn gunzip(data: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    flate2::read::GzDecoder::new(data).read_to_end(&mut out).unwrap();
    out
}

/// The identity body, from a plain GET.
async fn identity(addr: std::net::SocketAddr, path: &str) -> Vec<u8> {
    let w = raw(addr, &req("GET", path, "example.com", &[])).await;
    assert_eq!(w.status, 200);
    assert_eq!(w.header("content-encoding"), None);
    w.body
}

#[tokio::test]
async fn an_advertised_dictionary_in_scope_encodes_and_xdelta3_decodes_the_body() {
    let addr = start(layer()).await;
    let plain = identity(addr, "/m/page").await;
    assert_eq!(plain, page());
    let w = raw(addr, &req("GET", "/m/page", "example.com", &["Accept-Encoding: sdch", &avail(&dict_a())])).await;
    assert_eq!(w.status, 200);
    assert_eq!(w.header("content-encoding"), Some("sdch"));
    assert_eq!(w.header("content-length"), Some(w.body.len().to_string().as_str()));
    assert!(w.body.len() < plain.len() / 2, "{} of {} bytes", w.body.len(), plain.len());
    assert_eq!(vary(&w), VARY);
    assert_eq!(w.header("cache-control"), Some("private"));
    assert_eq!(w.header("etag"), Some("W/\"p1\""));
    assert_eq!(w.header("x-sdch-encode"), None);
    assert_eq!(w.header("get-dictionary"), None);
    assert_eq!(w.body[9 + 3], b'S', "open-vcdiff's checksummed dialect");
    assert_eq!(xdelta3_sdch(&dict_a(), &w.body), plain);
}

#[tokio::test]
async fn gzip_is_applied_after_sdch_when_accepted() {
    let addr = start(layer()).await;
    let plain = identity(addr, "/m/page").await;
    for ae in ["Accept-Encoding: gzip, sdch", "Accept-Encoding: sdch, *;q=0.5"] {
        let w = raw(addr, &req("GET", "/m/page", "example.com", &[ae, &avail(&dict_a())])).await;
        assert_eq!(w.header("content-encoding"), Some("sdch, gzip"), "{ae}");
        assert_eq!(w.header("content-length"), Some(w.body.len().to_string().as_str()));
        let sdch = gunzip(&w.body);
        assert!(w.body.len() < sdch.len());
        assert_eq!(xdelta3_sdch(&dict_a(), &sdch), plain);
    }
    let w =
        raw(addr, &req("GET", "/m/page", "example.com", &["Accept-Encoding: sdch, gzip;q=0", &avail(&dict_a())])).await;
    assert_eq!(w.header("content-encoding"), Some("sdch"));
    assert_eq!(xdelta3_sdch(&dict_a(), &w.body), plain);
}

#[tokio::test]
async fn sdch_with_q_0_is_a_refusal() {
    let addr = start(layer()).await;
    let plain = identity(addr, "/m/page").await;
    let w =
        raw(addr, &req("GET", "/m/page", "example.com", &["Accept-Encoding: gzip, SDCH;q=0", &avail(&dict_a())])).await;
    assert_eq!(w.header("content-encoding"), None);
    assert_eq!(w.header("x-sdch-encode"), Some("0"));
    assert_eq!(w.header("get-dictionary"), None);
    assert_eq!(vary(&w), VARY);
    assert_eq!(w.body, plain);
}

#[tokio::test]
async fn a_wildcard_does_not_enable_sdch() {
    let addr = start(layer()).await;
    let plain = identity(addr, "/m/page").await;
    let w = raw(addr, &req("GET", "/m/page", "example.com", &["Accept-Encoding: *", &avail(&dict_a())])).await;
    assert_eq!(w.header("content-encoding"), None);
    assert_eq!(w.header("x-sdch-encode"), Some("0"));
    assert_eq!(w.body, plain);
    let w = raw(addr, &req("GET", "/m/page", "example.com", &["Accept-Encoding: *"])).await;
    assert_eq!(w.header("get-dictionary"), None);
    assert_eq!(w.header("x-sdch-encode"), None);
    // Nor does a substring.
    let w = raw(addr, &req("GET", "/m/page", "example.com", &["Accept-Encoding: xsdch, sdch-old", &avail(&dict_a())]))
        .await;
    assert_eq!(w.header("content-encoding"), None);
}

#[tokio::test]
async fn an_unknown_id_gets_identity_x_sdch_encode_and_get_dictionary() {
    let addr = start(layer()).await;
    let plain = identity(addr, "/m/page").await;
    let w = raw(addr, &req("GET", "/m/page", "example.com", &["Accept-Encoding: sdch", "Avail-Dictionary: AAAAAAAA"]))
        .await;
    assert_eq!(w.status, 200);
    assert_eq!(w.header("content-encoding"), None);
    assert_eq!(w.header("x-sdch-encode"), Some("0"));
    assert_eq!(w.all("get-dictionary"), ["/dict/a"]);
    assert_eq!(w.header("etag"), Some("\"p1\""), "the identity representation keeps its strong tag");
    assert_eq!(w.body, plain);
}

#[tokio::test]
async fn several_ids_over_several_lines_with_garbage_pick_the_usable_one() {
    let addr = start(layer()).await;
    let plain = identity(addr, "/m/page").await;
    let a = dict_a().client_id().to_string();
    let b = dict_b().client_id().to_string();
    let lines = [
        "Accept-Encoding: sdch".to_owned(),
        format!("Avail-Dictionary: nonsense, !!!!!!!!, waytoolongforanid, {b}"),
        format!("Avail-Dictionary: AAAAAAAA ,, \"{a}\",  {a} "),
    ];
    let lines: Vec<&str> = lines.iter().map(String::as_str).collect();
    let w = raw(addr, &req("GET", "/m/page", "example.com", &lines)).await;
    // B is listed first but its Domain does not cover example.com: A is used.
    assert_eq!(w.header("content-encoding"), Some("sdch"));
    assert_eq!(xdelta3_sdch(&dict_a(), &w.body), plain);
}

#[tokio::test]
async fn requests_outside_a_dictionarys_scope_are_not_encoded_with_it() {
    let addr = start(layer()).await;
    let plain = identity(addr, "/m/page").await;
    let sdch = "Accept-Encoding: sdch";
    let cases = [
        ("/other/page", "example.com", dict_a(), "path outside Path"),
        ("/mobile", "example.com", dict_a(), "Path is a prefix but not at a / boundary"),
        ("/m/page", "example.net", dict_a(), "another domain"),
        ("/m/page", "notexample.com", dict_a(), "a suffix without a dot boundary"),
        ("/m/page", "www.example.org:9090", dict_b(), "port not listed"),
        ("/m/page", "www.example.org", dict_b(), "default port 80 not listed"),
        ("/m/page", "example.org:8080", dict_b(), ".example.org does not match example.org itself"),
    ];
    for (path, host, dict, why) in cases {
        let w = raw(addr, &req("GET", path, host, &[sdch, &avail(&dict)])).await;
        assert_eq!(w.header("content-encoding"), None, "{why}");
        assert_eq!(w.header("x-sdch-encode"), Some("0"), "{why}");
        assert_eq!(w.header("get-dictionary"), None, "{why}: no dictionary covers it");
        assert_eq!(w.body, plain, "{why}");
    }
    // In scope: a subdomain for A (use needs only a domain match), the listed port for B.
    for (host, dict) in [("www.example.com", dict_a()), ("WWW.Example.ORG:8080", dict_b())] {
        let w = raw(addr, &req("GET", "/m/page", host, &[sdch, &avail(&dict)])).await;
        assert_eq!(w.header("content-encoding"), Some("sdch"), "{host}");
        assert_eq!(xdelta3_sdch(&dict, &w.body), plain, "{host}");
    }
}

#[tokio::test]
async fn get_dictionary_names_one_dictionary_the_client_would_store() {
    let addr = start(layer()).await;
    let sdch = ["Accept-Encoding: sdch, gzip"];
    let cases = [
        ("/m/page", "example.com", Some("/dict/a")),
        ("/m/deep/page", "example.com", Some("/dict/c")),
        ("/m/page", "www.example.org:8080", Some("/dict/b")),
        // A covers www.example.com, but a client would not store A fetched from there
        // (Domain example.com, host www. + example.com: a dot in the prefix).
        ("/m/page", "www.example.com", None),
        ("/other/page", "example.com", None),
    ];
    for (path, host, expected) in cases {
        let w = raw(addr, &req("GET", path, host, &sdch)).await;
        let expected: Vec<&str> = expected.into_iter().collect();
        assert_eq!(w.all("get-dictionary"), expected, "{host}{path}");
        assert_eq!(w.header("x-sdch-encode"), None, "no Avail-Dictionary, nothing to explain");
        assert_eq!(w.header("content-encoding"), None);
    }
    let w = raw(addr, &req("GET", "/m/page", "example.com", &["Accept-Encoding: gzip"])).await;
    assert_eq!(w.header("get-dictionary"), None, "only clients accepting sdch are pointed to dictionaries");
    let w = raw(addr, &req("GET", "/m/tiny", "example.com", &["Accept-Encoding: sdch", &avail(&dict_a())])).await;
    assert_eq!(w.header("get-dictionary"), None, "the client advertised a usable dictionary already");
}

#[tokio::test]
async fn head_gets_the_headers_get_would() {
    let addr = start(layer()).await;
    let cases: [&[&str]; 3] =
        [&["Accept-Encoding: sdch", &avail(&dict_a())], &["Accept-Encoding: sdch", "Avail-Dictionary: AAAAAAAA"], &[]];
    for extra in cases {
        let get = raw(addr, &req("GET", "/m/page", "example.com", extra)).await;
        let head = raw(addr, &req("HEAD", "/m/page", "example.com", extra)).await;
        assert_eq!(head.status, get.status);
        assert!(head.body.is_empty());
        let mut get_headers = get.headers.clone();
        let mut head_headers = head.headers.clone();
        for headers in [&mut get_headers, &mut head_headers] {
            headers.retain(|(n, _)| !n.eq_ignore_ascii_case("date"));
            headers.sort();
        }
        assert_eq!(head_headers, get_headers, "{extra:?}");
    }
}

#[tokio::test]
async fn a_head_that_cannot_be_encoded_reaches_the_inner_service_as_head() {
    // The inner service's own HEAD answer stands unless the layer needs the body to give
    // HEAD the encoded Content-Length.
    let origin = tower::service_fn(|req: Request<Incoming>| async move {
        let mut r = Response::new(Full::new(Bytes::from(if req.method() == "HEAD" { Vec::new() } else { page() })));
        r.headers_mut().insert("x-method", req.method().as_str().parse().unwrap());
        Ok::<_, Infallible>(r)
    });
    let addr = listen(ServiceBuilder::new().layer(layer()).service(origin)).await;
    let sdch = "Accept-Encoding: sdch";
    let cases: [(&[&str], &str); 4] = [
        (&[], "HEAD"),
        (&[sdch], "HEAD"),
        (&[sdch, "Avail-Dictionary: AAAAAAAA"], "HEAD"),
        (&[sdch, &avail(&dict_a())], "GET"),
    ];
    for (extra, seen) in cases {
        let w = raw(addr, &req("HEAD", "/m/page", "example.com", extra)).await;
        assert_eq!(w.header("x-method"), Some(seen), "{extra:?}");
        assert!(w.body.is_empty());
    }
}

#[tokio::test]
async fn a_304_gets_vary_unless_it_shows_its_resource_is_not_one_the_layer_encodes() {
    let origin = tower::service_fn(|req: Request<Incoming>| async move {
        let mut r = Response::new(Full::new(Bytes::new()));
        *r.status_mut() = StatusCode::NOT_MODIFIED;
        r.headers_mut().insert("etag", "\"v1\"".parse().unwrap());
        match req.uri().path() {
            "/img.png" => drop(r.headers_mut().insert("content-type", "image/png".parse().unwrap())),
            "/fixed" => drop(r.headers_mut().insert("cache-control", "max-age=5, no-transform".parse().unwrap())),
            _ => {}
        }
        Ok::<_, Infallible>(r)
    });
    let addr = listen(ServiceBuilder::new().layer(layer()).service(origin)).await;
    let inm = "If-None-Match: \"v1\"";
    for (path, varies) in [("/m/page", true), ("/img.png", false), ("/fixed", false)] {
        let w = raw(addr, &req("GET", path, "example.com", &[inm])).await;
        assert_eq!(w.status, 304);
        assert_eq!(!vary(&w).is_empty(), varies, "{path}: {:?}", w.headers);
    }
}

#[tokio::test]
async fn ranges_no_transform_and_coded_responses_pass_through() {
    let addr = start(layer()).await;
    let sdch = "Accept-Encoding: sdch, gzip";
    let w = raw(addr, &req("GET", "/m/range", "example.com", &[sdch, &avail(&dict_a()), "Range: bytes=0-9"])).await;
    assert_eq!(w.status, 206);
    assert_eq!(w.header("content-range"), Some(format!("bytes 0-9/{}", page().len()).as_str()));
    assert_eq!(w.body, page()[..10]);
    assert_eq!(w.header("content-encoding"), None);
    assert_eq!(w.header("x-sdch-encode"), Some("0"));
    assert_eq!(w.header("vary"), None, "not an eligible response");

    let w = raw(addr, &req("GET", "/m/no-transform", "example.com", &[sdch, &avail(&dict_a())])).await;
    assert_eq!(w.header("content-encoding"), None);
    assert_eq!(w.header("cache-control"), Some("max-age=5, no-transform"));
    assert_eq!(w.header("x-sdch-encode"), Some("0"));
    assert_eq!(w.body, page());

    let w = raw(addr, &req("GET", "/m/gzipped", "example.com", &[sdch, &avail(&dict_a())])).await;
    assert_eq!(w.header("content-encoding"), Some("gzip"));
    assert_eq!(gunzip(&w.body), page());
    assert_eq!(w.header("x-sdch-encode"), Some("0"));

    let w = raw(addr, &req("POST", "/m/page", "example.com", &[sdch, &avail(&dict_a()), "Content-Length: 0"])).await;
    assert_eq!(w.header("content-encoding"), None);
    assert_eq!(w.header("x-sdch-encode"), Some("0"));
}

#[tokio::test]
async fn the_layer_serves_its_dictionaries() {
    let addr = start(layer()).await;
    let w = raw(addr, &req("GET", "/dict/a", "example.com", &[])).await;
    assert_eq!(w.status, 200);
    assert_eq!(w.body, dict_a().file());
    assert_eq!(w.header("content-type"), Some("application/x-sdch-dictionary"));
    assert_eq!(w.header("cache-control"), Some("max-age=86400"));
    assert_eq!(w.header("content-length"), Some(dict_a().file().len().to_string().as_str()));
    let etag = w.header("etag").unwrap().to_owned();
    assert!(etag.starts_with('"') && etag.ends_with('"') && etag.len() == 18, "a strong tag: {etag}");
    // A client that stores what it fetched advertises the same id.
    assert_eq!(SdchDictionary::parse(w.body.clone()).unwrap().client_id(), dict_a().client_id());

    let w = raw(addr, &req("GET", "/dict/b", "www.example.org:8080", &[])).await;
    assert_eq!(w.body, dict_b().file());
    assert_eq!(w.header("cache-control"), Some("max-age=2592000"), "no Max-Age: Chromium's 30 days");
    assert_ne!(w.header("etag"), Some(etag.as_str()));
    let w = raw(addr, &req("GET", "/dict/c", "example.com", &[])).await;
    assert_eq!(w.body, dict_c().file(), "a path configured without its leading slash");

    let head = raw(addr, &req("HEAD", "/dict/a", "example.com", &[])).await;
    assert_eq!(head.status, 200);
    assert!(head.body.is_empty());
    assert_eq!(head.header("content-length"), Some(dict_a().file().len().to_string().as_str()));
    assert_eq!(head.header("etag"), Some(etag.as_str()));

    let inm = format!("If-None-Match: W/{etag}");
    let w = raw(addr, &req("GET", "/dict/a", "example.com", &[&inm])).await;
    assert_eq!(w.status, 304);
    assert_eq!(w.header("etag"), Some(etag.as_str()));
    assert!(w.body.is_empty());
    // Rule 14 never on a 304: its headers would update the stored file's.
    let w = raw(addr, &req("GET", "/dict/a", "example.com", &[&inm, "Accept-Encoding: sdch", &avail(&dict_a())])).await;
    assert_eq!((w.status, w.header("x-sdch-encode")), (304, None));

    let w = raw(addr, &req("POST", "/dict/a", "example.com", &["Content-Length: 0"])).await;
    assert_eq!(w.status, 405);
    assert_eq!(w.header("allow"), Some("GET, HEAD"));
    assert_eq!(w.header("x-sdch-encode"), None, "no Avail-Dictionary, nothing to answer");
    let w = raw(addr, &req("POST", "/dict/a", "example.com", &["Content-Length: 0", &avail(&dict_a())])).await;
    assert_eq!((w.status, w.header("x-sdch-encode")), (405, Some("0")), "rule 14 covers other methods");

    // The file itself is never SDCH-encoded, and says so to a client that advertised one.
    let w = raw(addr, &req("GET", "/dict/a", "example.com", &["Accept-Encoding: sdch", &avail(&dict_a())])).await;
    assert_eq!(w.header("content-encoding"), None);
    assert_eq!(w.header("x-sdch-encode"), Some("0"));
    assert_eq!(w.body, dict_a().file());
}

#[tokio::test]
async fn every_variant_of_an_eligible_resource_varies_on_both_fields() {
    let addr = start(layer()).await;
    let a = avail(&dict_a());
    let variants: [(&str, &[&str]); 6] = [
        ("/m/page", &[]),
        ("/m/page", &["Accept-Encoding: gzip"]),
        ("/m/page", &["Accept-Encoding: sdch"]),
        ("/m/page", &["Accept-Encoding: sdch", &a]),
        ("/m/page", &["Accept-Encoding: sdch;q=0", &a]),
        ("/m/tiny", &["Accept-Encoding: sdch", &a]),
    ];
    for (path, extra) in variants {
        let w = raw(addr, &req("GET", path, "example.com", extra)).await;
        assert_eq!(w.status, 200);
        assert_eq!(vary(&w), VARY, "{path} {extra:?}");
    }
    for path in ["/m/gzipped", "/m/missing"] {
        let w = raw(addr, &req("GET", path, "example.com", &["Accept-Encoding: sdch", &a])).await;
        assert_eq!(w.header("vary"), None, "{path}: not eligible, nothing to vary on");
    }
}

#[tokio::test]
async fn an_encoding_no_smaller_than_the_body_is_declined() {
    let addr = start(layer()).await;
    let w = raw(addr, &req("GET", "/m/tiny", "example.com", &["Accept-Encoding: sdch, gzip", &avail(&dict_a())])).await;
    assert_eq!(w.body, b"tiny");
    assert_eq!(w.header("content-encoding"), None);
    assert_eq!(w.header("content-length"), Some("4"));
    assert_eq!(w.header("x-sdch-encode"), Some("0"));
}

#[tokio::test]
async fn encoded_responses_are_private_with_a_weak_tag_and_keep_their_freshness() {
    let addr = start(layer()).await;
    let plain = raw(addr, &req("GET", "/m/cached", "example.com", &[])).await;
    assert_eq!(plain.header("cache-control"), Some("public, max-age=60"));
    assert_eq!(plain.header("etag"), Some("\"v1\""));
    let w = raw(addr, &req("GET", "/m/cached", "example.com", &["Accept-Encoding: sdch", &avail(&dict_a())])).await;
    assert_eq!(w.header("content-encoding"), Some("sdch"));
    assert_eq!(w.header("cache-control"), Some("max-age=60, private"));
    assert_eq!(w.header("etag"), Some("W/\"v1\""));
    assert_eq!(xdelta3_sdch(&dict_a(), &w.body), plain.body);
}

#[tokio::test]
async fn without_the_checksum_bodies_are_rfc_3284_for_xdelta3_as_sent() {
    let addr = start(layer().checksum(false)).await;
    let plain = identity(addr, "/m/page").await;
    let w = raw(addr, &req("GET", "/m/page", "example.com", &["Accept-Encoding: sdch", &avail(&dict_a())])).await;
    assert_eq!(w.header("content-encoding"), Some("sdch"));
    assert_eq!(w.body[9 + 3], 0, "RFC 3284 version byte");
    // Strip the 9-byte prefix and hand the rest to xdelta3 untouched.
    assert_eq!(xdelta3_apply(dict_a().payload(), &w.body[9..]), plain);
}

#[tokio::test]
async fn http_1_0_requests_are_never_encoded() {
    let addr = start(layer()).await;
    let head = format!("GET /m/page HTTP/1.0\r\nHost: example.com\r\nAccept-Encoding: sdch\r\n{}", avail(&dict_a()));
    let w = raw(addr, &head).await;
    assert_eq!(w.status, 200);
    assert_eq!(w.header("content-encoding"), None);
    assert_eq!(w.header("x-sdch-encode"), Some("0"));
    assert_eq!(w.body, page());
}

#[tokio::test]
async fn hostile_headers_get_ordinary_answers() {
    let addr = start(layer()).await;
    let ids = format!("Avail-Dictionary: {}", "AAAAAAAA, ".repeat(2000));
    let heads: Vec<Vec<u8>> = vec![
        b"GET /m/page HTTP/1.1\r\nHost: example.com\r\nAccept-Encoding: sdch\r\nAvail-Dictionary: \xff\xfe\xfd\xfc\xfb\xfa\xf9\xf8".to_vec(),
        format!("GET /m/page HTTP/1.1\r\nHost: example.com\r\nAccept-Encoding: sdch\r\n{ids}").into_bytes(),
        b"GET /m/page HTTP/1.1\r\nHost: exa mple.com:notaport\r\nAccept-Encoding: sdch;q=abc, sdch".to_vec(),
        b"GET /m/page HTTP/1.1\r\nHost: [::1\r\nAccept-Encoding: ,,,;;;".to_vec(),
        b"GET /m/page HTTP/1.1\r\nAccept-Encoding: sdch\r\nAvail-Dictionary: ,".to_vec(),
    ];
    for head in heads {
        let w = raw_bytes(addr, &head).await;
        assert_eq!(w.status, 200, "{}", String::from_utf8_lossy(&head));
        assert_eq!(w.header("content-encoding"), None);
        assert_eq!(w.body, page());
    }
}

#[tokio::test]
async fn over_a_delta_layer_each_version_of_a_changing_page_is_encoded_from_its_own_bytes() {
    // The delta layer inside hashes each body and hands the hash out; the SDCH layer keys its
    // encoded cache on it instead of hashing again. A key left over from the last version
    // would serve that version's encoding.
    let version = std::sync::Arc::new(std::sync::atomic::AtomicU32::new(1));
    let v = version.clone();
    let body_of = |n: u32| {
        let mut b = page();
        b.extend_from_slice(format!("<p>version {n}</p>\n").as_bytes());
        b
    };
    let addr = listen(ServiceBuilder::new().layer(layer()).layer(tower_delta::delta::DeltaLayer::new()).service(
        tower::service_fn(move |_req: Request<Incoming>| {
            let body = body_of(v.load(std::sync::atomic::Ordering::SeqCst));
            async move { Ok::<_, Infallible>(Response::new(Full::new(Bytes::from(body)))) }
        }),
    ))
    .await;
    for n in [1, 2, 1, 3] {
        version.store(n, std::sync::atomic::Ordering::SeqCst);
        for _ in 0..2 {
            let w =
                raw(addr, &req("GET", "/m/page", "example.com", &["Accept-Encoding: sdch", &avail(&dict_a())])).await;
            assert_eq!(w.header("content-encoding"), Some("sdch"));
            assert_eq!(xdelta3_sdch(&dict_a(), &w.body), body_of(n), "version {n}");
        }
    }
    // Revalidating the SDCH variant with its weak tag: the 304 carries that tag and the
    // `private` of the response it stands for (RFC 9110 §15.4.5), not the identity's.
    let w = raw(addr, &req("GET", "/m/page", "example.com", &["Accept-Encoding: sdch", &avail(&dict_a())])).await;
    let weak = w.header("etag").unwrap().to_owned();
    assert!(weak.starts_with("W/"), "{weak}");
    let inm = format!("If-None-Match: {weak}");
    let w = raw(addr, &req("GET", "/m/page", "example.com", &["Accept-Encoding: sdch", &avail(&dict_a()), &inm])).await;
    assert_eq!(w.status, 304);
    assert_eq!(w.header("etag"), Some(weak.as_str()));
    assert!(w.all("cache-control").join(",").split(',').any(|d| d.trim() == "private"), "{:?}", w.headers);
}

#[tokio::test]
async fn digests_of_the_identity_body_leave_with_it_as_trailers_too() {
    // Over HTTP/2 or chunked HTTP/1.1 trailers reach the client; a Content-Digest of the
    // identity bytes beside an SDCH body would fail its check.
    use http_body_util::{BodyExt, StreamBody};
    use tower::ServiceExt;
    let origin = tower::service_fn(|_req: Request<Full<Bytes>>| async move {
        let mut trailers = http::HeaderMap::new();
        trailers.insert("content-digest", "sha-256=:AAAA:".parse().unwrap());
        trailers.insert("x-kept", "1".parse().unwrap());
        let frames: Vec<Result<_, Infallible>> =
            vec![Ok(http_body::Frame::data(Bytes::from(page()))), Ok(http_body::Frame::trailers(trailers))];
        let mut r = Response::new(StreamBody::new(futures_lite::stream::iter(frames)));
        r.headers_mut().insert("content-length", page().len().to_string().parse().unwrap());
        Ok::<_, Infallible>(r)
    });
    let svc = ServiceBuilder::new().layer(layer()).service(origin);
    let request = Request::get("http://example.com/m/page")
        .header("accept-encoding", "sdch")
        .header("avail-dictionary", dict_a().client_id().to_string())
        .body(Full::new(Bytes::new()))
        .unwrap();
    let response = svc.oneshot(request).await.unwrap();
    assert_eq!(response.headers()["content-encoding"], "sdch");
    let collected = response.into_body().collect().await.unwrap();
    let trailers = collected.trailers().cloned().expect("trailers kept");
    assert!(trailers.get("content-digest").is_none(), "{trailers:?}");
    assert_eq!(trailers["x-kept"], "1");
}
