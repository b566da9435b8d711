//! `tower-delta proxy` in front of a real upstream: Debian's nginx serving static files that
//! the test rewrites between requests (a JSON feed that grows, the X3D LODs of suzanne).
//! Clients speak raw HTTP/1.1 to the proxy; every 226 is decoded by xdelta3 and every `dcz`
//! body by the zstd CLI, and compared with what nginx serves directly.
//!
//! What nginx's own validators do to the layer, pinned here: nginx's strong `ETag`
//! (`"mtime-size"` in hex) is replaced by the layer's SHA-256 tag, because the proxy does not
//! trust upstream tags (a file rewritten within one second at the same size keeps nginx's tag).
//! A client that offers nginx's tag gets nginx's own answer: 304 while it is current, a full
//! 200 (no base: the store knows only its own tags) once it is not. `Last-Modified` passes
//! through; `If-Modified-Since` is dropped from requests that carry `If-None-Match` (RFC 9110
//! §13.1.3), so a date that nginx finds fresh cannot turn a changed body into a 304. nginx's
//! gzip skips requests carrying `Via` unless `gzip_proxied` says otherwise, so behind the proxy
//! it sends identity bodies by default; with `gzip_proxied any` it sends `Content-Encoding:
//! gzip` and a weak tag, which pass through untouched (no deltas).
//!
//! An `https://` upstream is nginx terminating TLS with a certificate made here: verified for
//! the URL's host against `--upstream-ca`, refused (502) when the name or the CA is wrong.

mod common;
mod proxy_support;

use common::dictionary_peers::zstd_cli_decode_dcz;
use common::{Scratch, xdelta3_apply};
use proxy_support::{Nginx, free_port, get, metric, nginx, proxy, proxy_env};
use std::path::{Path, PathBuf};

fn feed(version: usize) -> Vec<u8> {
    let mut s = String::from("{\"items\": [\n");
    for i in 0..version * 25 {
        s.push_str(&format!("  {{\"id\": {i}, \"title\": \"entry {i} of the feed\", \"seen\": {}}},\n", i % 7));
    }
    s.push_str("  {\"end\": true}\n]}\n");
    s.into_bytes()
}

fn suzanne(lod: &str) -> Vec<u8> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/models/suzanne/dlod").join(format!("{lod}.x3d"));
    std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

const LODS: [&str; 6] = ["lod030", "lod040", "lod060", "lod070", "lod090", "lod100"];

struct Site {
    _dir: Scratch,
    www: PathBuf,
    nginx: Nginx,
}

fn site(extra_server: &str) -> Site {
    let dir = Scratch::new("nginx");
    let www = dir.0.join("www");
    std::fs::create_dir_all(www.join("gz")).unwrap();
    std::fs::create_dir_all(www.join("lods")).unwrap();
    let nginx = nginx(&dir.0, &www, extra_server);
    Site { _dir: dir, www, nginx }
}

fn direct(site: &Site, path: &str) -> common::Wire {
    let r = get(&site.nginx.addr, "test", path, &[]);
    assert_eq!(r.status, 200, "{path} from nginx: {}", site.nginx.error_log());
    r
}

#[test]
fn a_growing_feed_behind_nginx_comes_as_226s_that_xdelta3_turns_into_what_nginx_serves() {
    let site = site("");
    let p = proxy(&format!("http://{}", site.nginx.addr), &[]);
    std::fs::write(site.www.join("feed.json"), feed(1)).unwrap();
    let first = get(&p.addr, "test", "/feed.json", &[]);
    let nginx_first = direct(&site, "/feed.json");
    assert_eq!(first.status, 200);
    assert_eq!(first.body, nginx_first.body);
    let nginx_tag = nginx_first.header("etag").unwrap().to_owned();
    let ours = first.header("etag").unwrap().to_owned();
    assert!(!nginx_tag.starts_with("W/") && nginx_tag.contains('-'), "nginx's strong \"mtime-size\": {nginx_tag}");
    assert_ne!(ours, nginx_tag, "the layer tags the bytes itself");
    assert_eq!(ours, tower_delta::store::StrongTag::of(&first.body).header_value());
    assert_eq!(first.header("last-modified"), nginx_first.header("last-modified"));
    assert_eq!(first.header("content-type"), Some("application/json"));

    let (mut held, mut tag) = (first.body.clone(), ours);
    let mut last_modified = first.header("last-modified").unwrap().to_owned();
    for version in 2..=8 {
        std::fs::write(site.www.join("feed.json"), feed(version)).unwrap();
        // A browser-like revalidation: the tag it holds and the date it saw.
        let r = get(
            &p.addr,
            "test",
            "/feed.json",
            &["A-IM: vcdiff".into(), format!("If-None-Match: {tag}"), format!("If-Modified-Since: {last_modified}")],
        );
        let now = direct(&site, "/feed.json");
        assert_eq!(r.status, 226, "version {version}: {:?}", r.headers);
        assert_eq!(r.header("im"), Some("vcdiff"));
        assert_eq!(r.header("delta-base"), Some(tag.as_str()));
        assert!(r.body.len() * 5 < now.body.len(), "version {version}: {} of {}", r.body.len(), now.body.len());
        let rebuilt = xdelta3_apply(&held, &r.body);
        assert_eq!(rebuilt, now.body, "version {version}");
        tag = r.header("etag").unwrap().to_owned();
        assert_eq!(tag, tower_delta::store::StrongTag::of(&rebuilt).header_value());
        held = rebuilt;
        last_modified = now.header("last-modified").unwrap().to_owned();
    }
    // Unchanged: 304 from the layer.
    let r = get(&p.addr, "test", "/feed.json", &["A-IM: vcdiff".into(), format!("If-None-Match: {tag}")]);
    assert_eq!(r.status, 304);
    assert_eq!(r.header("etag"), Some(tag.as_str()));

    // nginx's own tag: nginx answers it. Current → nginx's 304 passes through with nginx's tag.
    let nginx_now = direct(&site, "/feed.json").header("etag").unwrap().to_owned();
    let r = get(&p.addr, "test", "/feed.json", &["A-IM: vcdiff".into(), format!("If-None-Match: {nginx_now}")]);
    assert_eq!(r.status, 304);
    assert_eq!(r.header("etag"), Some(nginx_now.as_str()));
    // Stale → nginx sends 200, and the layer holds no base under nginx's tag: the full body.
    let r = get(&p.addr, "test", "/feed.json", &["A-IM: vcdiff".into(), format!("If-None-Match: {nginx_tag}")]);
    assert_eq!(r.status, 200);
    assert_eq!(r.body, feed(8));
    assert_eq!(r.header("etag"), Some(tag.as_str()));

    assert_eq!(metric(&p.admin, "tower_delta_responses_total{outcome=\"delta\"}"), 7);
    assert_eq!(metric(&p.admin, "tower_delta_upstream_errors_total{kind=\"other\"}"), 0);
}

#[test]
fn suzannes_lods_rewritten_in_place_come_as_226s_and_as_dcz_across_urls() {
    let site = site("");
    let p = proxy(&format!("http://{}", site.nginx.addr), &["--use-as-dictionary", "/lods/*"]);
    // One URL whose file is replaced by the next LOD: RFC 3229 deltas.
    std::fs::write(site.www.join("model.x3d"), suzanne(LODS[0])).unwrap();
    let first = get(&p.addr, "test", "/model.x3d", &[]);
    assert_eq!(first.body, suzanne(LODS[0]));
    assert_eq!(first.header("content-type"), Some("model/x3d+xml"));
    let (mut held, mut tag) = (first.body.clone(), first.header("etag").unwrap().to_owned());
    for lod in &LODS[1..] {
        std::fs::write(site.www.join("model.x3d"), suzanne(lod)).unwrap();
        let r = get(&p.addr, "test", "/model.x3d", &["A-IM: vcdiff".into(), format!("If-None-Match: {tag}")]);
        let now = direct(&site, "/model.x3d");
        assert_eq!(r.status, 226, "{lod}: {:?}", r.headers);
        assert!(r.body.len() < now.body.len(), "{lod}");
        held = xdelta3_apply(&held, &r.body);
        assert_eq!(held, now.body, "{lod}");
        tag = r.header("etag").unwrap().to_owned();
    }

    // One URL per LOD: each is an RFC 9842 dictionary for the next (Host: localhost, the
    // proxy's default secure context on plain HTTP).
    for lod in LODS {
        std::fs::write(site.www.join("lods").join(format!("{lod}.x3d")), suzanne(lod)).unwrap();
    }
    let scratch = Scratch::new("nginx-dcz");
    let mut previous = get(&p.addr, "localhost", &format!("/lods/{}.x3d", LODS[0]), &[]);
    assert_eq!(previous.header("use-as-dictionary"), Some("match=\"/lods/*\""));
    for lod in &LODS[1..] {
        let path = format!("/lods/{lod}.x3d");
        let offer = [
            format!(
                "Available-Dictionary: {}",
                tower_delta::dictionary::DictionaryHash::of(&previous.body).to_header_value()
            ),
            "Accept-Encoding: gzip, br, zstd, dcb, dcz".to_owned(),
        ];
        let r = get(&p.addr, "localhost", &path, &offer);
        let now = direct(&site, &path);
        assert_eq!(r.header("content-encoding"), Some("dcz"), "{lod}: {:?}", r.headers);
        assert!(r.body.len() < now.body.len() / 2, "{lod}: {} of {}", r.body.len(), now.body.len());
        let decoded = zstd_cli_decode_dcz(&scratch, &previous.body, &r.body).unwrap();
        assert_eq!(decoded, now.body, "{lod}");
        previous = common::Wire { body: decoded, ..r };
    }
    assert_eq!(metric(&p.admin, "tower_delta_dictionary_responses_total{outcome=\"dcz\"}"), 5);
}

#[test]
fn nginx_gzip_skips_proxied_requests_unless_told_and_then_passes_through_with_its_weak_etag() {
    let site = site(
        "location /gz/ { gzip on; gzip_types application/json; gzip_min_length 1; }\n\
         location /gzany/ { gzip on; gzip_types application/json; gzip_min_length 1; gzip_proxied any; }",
    );
    std::fs::create_dir_all(site.www.join("gzany")).unwrap();
    let p = proxy(&format!("http://{}", site.nginx.addr), &[]);
    let gz = ["Accept-Encoding: gzip".to_owned()];

    // `gzip_proxied off` (nginx's default) leaves requests carrying `Via` uncompressed: the
    // client gets identity bodies and deltas, though it accepts gzip.
    std::fs::write(site.www.join("gz/feed.json"), feed(3)).unwrap();
    assert_eq!(get(&site.nginx.addr, "test", "/gz/feed.json", &gz).header("content-encoding"), Some("gzip"));
    let plain = get(&p.addr, "test", "/gz/feed.json", &gz);
    assert_eq!(plain.header("content-encoding"), None);
    assert_eq!(plain.body, feed(3));
    std::fs::write(site.www.join("gz/feed.json"), feed(4)).unwrap();
    let mut ask = gz.to_vec();
    ask.extend(["A-IM: vcdiff, gzip".into(), format!("If-None-Match: {}", plain.header("etag").unwrap())]);
    let r = get(&p.addr, "test", "/gz/feed.json", &ask);
    assert_eq!(r.status, 226);
    assert_eq!(r.header("im"), Some("vcdiff, gzip"));
    let mut delta = Vec::new();
    std::io::Read::read_to_end(&mut flate2::read::GzDecoder::new(&r.body[..]), &mut delta).unwrap();
    assert_eq!(xdelta3_apply(&plain.body, &delta), feed(4));

    // `gzip_proxied any`: gzip and a weak tag, passed through untouched, deltas or not.
    std::fs::write(site.www.join("gzany/feed.json"), feed(3)).unwrap();
    let r = get(&p.addr, "test", "/gzany/feed.json", &gz);
    let nginx_gz = get(&site.nginx.addr, "test", "/gzany/feed.json", &gz);
    assert_eq!(nginx_gz.header("content-encoding"), Some("gzip"));
    let weak = nginx_gz.header("etag").unwrap();
    assert!(weak.starts_with("W/"), "nginx weakens its tag when it gzips: {weak}");
    assert_eq!(r.header("content-encoding"), Some("gzip"));
    assert_eq!(r.header("etag"), Some(weak), "already encoded: not ours to tag");
    assert_eq!(r.body, nginx_gz.body);
    std::fs::write(site.www.join("gzany/feed.json"), feed(4)).unwrap();
    let mut ask = gz.to_vec();
    ask.extend(["A-IM: vcdiff, gzip".into(), format!("If-None-Match: {weak}")]);
    let r = get(&p.addr, "test", "/gzany/feed.json", &ask);
    assert_eq!(r.status, 200);
    assert_eq!(r.header("content-encoding"), Some("gzip"));
    assert_eq!(metric(&p.admin, "tower_delta_responses_total{outcome=\"passthrough\"}"), 2);
}

/// A certificate for `names` and its key, as PEM files in `dir`.
fn certificate(dir: &Scratch, tag: &str, names: &[&str]) -> (PathBuf, PathBuf) {
    let made = rcgen::generate_simple_self_signed(names.iter().map(|n| n.to_string()).collect::<Vec<_>>()).unwrap();
    let cert = dir.file(&format!("{tag}.pem"), made.cert.pem().as_bytes());
    let key = dir.file(&format!("{tag}.key"), made.signing_key.serialize_pem().as_bytes());
    (cert, key)
}

#[test]
fn an_https_upstream_is_verified_for_its_name_and_its_changes_still_come_as_226s() {
    let keys = Scratch::new("nginx-tls");
    let (cert, key) = certificate(&keys, "localhost", &["localhost"]);
    let port = free_port();
    let site = site(&format!(
        "listen 127.0.0.1:{port} ssl; ssl_certificate {}; ssl_certificate_key {};",
        cert.display(),
        key.display()
    ));
    let ca = cert.display().to_string();
    let p = proxy(&format!("https://localhost:{port}"), &["--upstream-ca", &ca]);
    std::fs::write(site.www.join("feed.json"), feed(1)).unwrap();
    let first = get(&p.addr, "test", "/feed.json", &[]);
    assert_eq!(first.status, 200, "{}", site.nginx.error_log());
    assert_eq!(first.body, feed(1));
    let tag = first.header("etag").unwrap().to_owned();
    std::fs::write(site.www.join("feed.json"), feed(2)).unwrap();
    let r = get(&p.addr, "test", "/feed.json", &["A-IM: vcdiff".into(), format!("If-None-Match: {tag}")]);
    assert_eq!(r.status, 226);
    assert_eq!(xdelta3_apply(&first.body, &r.body), feed(2));
    let ready = get(&p.admin, "test", "/readyz", &[]);
    assert_eq!(ready.status, 200, "the probe reaches localhost:{port}");

    // The right certificate under a name it does not carry: refused, 502.
    let wrong_name = proxy(&format!("https://127.0.0.1:{port}"), &["--upstream-ca", &ca]);
    assert_eq!(get(&wrong_name.addr, "test", "/feed.json", &[]).status, 502);
    assert_eq!(metric(&wrong_name.admin, "tower_delta_upstream_errors_total{kind=\"connect\"}"), 1);
    // Without --upstream-ca, the system's CAs (here: one unrelated CA) do not know it: 502.
    let (other, _) = certificate(&keys, "other", &["other.example"]);
    let other = other.display().to_string();
    let untrusted = proxy_env(&format!("https://localhost:{port}"), &[], &[("SSL_CERT_FILE", &other)]);
    assert_eq!(get(&untrusted.addr, "test", "/feed.json", &[]).status, 502);
    // Plain HTTP to the TLS port: nginx's 400 for a plain request on an ssl port, passed through.
    let plain = proxy(&format!("http://localhost:{port}"), &[]);
    assert_eq!(get(&plain.addr, "test", "/feed.json", &[]).status, 400);
}

#[test]
fn an_https_upstream_that_accepts_but_never_finishes_the_handshake_is_504_after_the_timeout() {
    let keys = Scratch::new("tls-hang");
    let (cert, _) = certificate(&keys, "localhost", &["localhost"]);
    // Accepts (the kernel would, for a stuck process, too) and never answers the ClientHello.
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    std::thread::spawn(move || {
        let mut held = Vec::new();
        for stream in listener.incoming().flatten() {
            held.push(stream);
        }
    });
    let ca = cert.display().to_string();
    let p = proxy(&format!("https://localhost:{port}"), &["--upstream-ca", &ca, "--upstream-timeout", "1s"]);
    // A GET's empty body counts as sent at once, so its head deadline ran before too; an
    // upload's starts only once the body is sent, which needs the connection.
    let started = std::time::Instant::now();
    let post = "POST /feed.json HTTP/1.1\r\nHost: test\r\nContent-Length: 5\r\nConnection: close\r\n\r\nhello";
    let r = common::Wire::parse(&proxy_support::exchange(&p.addr, post));
    let took = started.elapsed();
    assert_eq!(r.status, 504);
    assert!(took < std::time::Duration::from_secs(5), "took {took:?}");
    assert_eq!(metric(&p.admin, "tower_delta_upstream_errors_total{kind=\"timeout\"}"), 1);
}

#[test]
fn an_upstream_ca_file_without_a_certificate_is_refused_at_start_up() {
    let dir = Scratch::new("upstream-ca");
    let empty = dir.file("empty.pem", b"not a certificate\n");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_tower-delta"))
        .args(["proxy", "--upstream", "https://localhost:9", "--upstream-ca"])
        .arg(&empty)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("--upstream-ca") && stderr.contains("no CERTIFICATE"), "{stderr}");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_tower-delta"))
        .args(["proxy", "--upstream", "ftp://localhost:9"])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&out.stderr).contains("http:// or https://"));
}
