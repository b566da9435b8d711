//! `tower-delta serve` as a process, spoken to with raw HTTP/1.1 over TCP: the MPD, the LODs,
//! and 226 deltas between LODs that an independent decoder (xdelta3) turns into exactly the
//! bytes a plain GET returns.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

mod common;
use common::dictionary_peers::{google_brotli_decode, google_brotli_decode_dcb, zstd_cli_decode_dcz};
use common::sdch_peer::xdelta3_sdch;
use common::{Scratch, Wire, xdelta3_apply};
use tower_delta::dictionary::sdch::SdchDictionary;

struct Server {
    child: Child,
    addr: String,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn models() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/models")
}

fn start(args: &[String]) -> Server {
    let mut child = Command::new(env!("CARGO_BIN_EXE_tower-delta"))
        .args(["serve", "--listen", "127.0.0.1:0"])
        .args(args)
        .env("RUST_LOG", "warn")
        // Preparation at brotli 11 would take a core for minutes in a debug build; the test of
        // it turns it on.
        .env("TOWER_DELTA_PREPARE", "off")
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap()).read_line(&mut line).unwrap();
    let addr = line.trim().strip_prefix("tower-delta serve: http://").and_then(|a| a.strip_suffix('/'));
    let addr = addr.unwrap_or_else(|| panic!("unexpected first line {line:?}")).to_owned();
    Server { child, addr }
}

fn get(server: &Server, path: &str, extra: &[&str]) -> Wire {
    get_from(server, "test", path, extra)
}

/// A GET with `Host: host`: `localhost` makes the request a secure context for RFC 9842, as
/// browsers see plain HTTP to loopback.
fn get_from(server: &Server, host: &str, path: &str, extra: &[&str]) -> Wire {
    request_from(server, "GET", host, path, extra)
}

/// Sends `method path` with `extra` headers and reads the whole response.
fn request(server: &Server, method: &str, path: &str, extra: &[&str]) -> Wire {
    request_from(server, method, "test", path, extra)
}

fn request_from(server: &Server, method: &str, host: &str, path: &str, extra: &[&str]) -> Wire {
    let mut stream = TcpStream::connect(&server.addr).unwrap();
    let mut request = format!("{method} {path} HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n");
    for h in extra {
        request.push_str(h);
        request.push_str("\r\n");
    }
    request.push_str("\r\n");
    stream.write_all(request.as_bytes()).unwrap();
    let mut bytes = Vec::new();
    stream.read_to_end(&mut bytes).unwrap();
    let wire = Wire::parse(&bytes);
    if let Some(length) = wire.header("content-length") {
        assert_eq!(wire.body.len(), length.parse::<usize>().unwrap(), "Content-Length matches the body");
    }
    wire
}

fn gunzip(data: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    flate2::read::GzDecoder::new(data).read_to_end(&mut out).unwrap();
    out
}

fn model_args() -> Vec<String> {
    vec![
        "--model".into(),
        format!("suzanne={}", models().join("suzanne/dlod").display()),
        "--model".into(),
        format!("bunny={}", models().join("bunny/dlod/lod100.obj").display()),
    ]
}

#[test]
fn the_mpd_lists_every_lod_and_its_base_urls_resolve() {
    let server = start(&model_args());
    let mpd = get(&server, "/models/suzanne/manifest.mpd", &[]);
    assert_eq!(mpd.status, 200);
    assert_eq!(mpd.header("content-type"), Some("application/dash+xml"));
    let parsed = dash_mpd_core::parse(std::str::from_utf8(&mpd.body).unwrap()).unwrap();
    let set = &parsed.periods[0].adaptations[0];
    assert_eq!(set.mimeType.as_deref(), Some("model/x3d+xml"));
    assert_eq!(set.representations.len(), 6);
    let mut previous_faces = 0;
    for r in &set.representations {
        let url = &r.BaseURL[0].base;
        let lod = get(&server, &format!("/models/suzanne/{url}"), &[]);
        assert_eq!(lod.status, 200, "{url}");
        assert_eq!(lod.header("content-type"), Some("model/x3d+xml"));
        let etag = lod.header("etag").unwrap();
        assert!(etag.starts_with('"') && !etag.starts_with("W/"), "strong ETag: {etag}");
        let text = String::from_utf8(lod.body).unwrap();
        let faces = text.matches(" -1").count();
        assert!(faces > previous_faces, "representations are in face order");
        previous_faces = faces;
    }
    // The highest LOD has quality ranking 1 (DASH: lower is better).
    assert_eq!(set.representations.last().unwrap().qualityRanking, Some(1));

    let index = get(&server, "/", &[]);
    assert_eq!(index.status, 200);
    let html = String::from_utf8(index.body).unwrap();
    assert!(html.contains("/models/suzanne/lod/lod030") && html.contains("/models/bunny/manifest.mpd"));
    let list = get(&server, "/models", &[]);
    let json: serde_json::Value = serde_json::from_slice(&list.body).unwrap();
    let kinds: Vec<&str> = json.as_array().unwrap().iter().map(|m| m["kind"].as_str().unwrap()).collect();
    assert_eq!(kinds, ["continuous", "discrete"]);
    assert_eq!(get(&server, "/models/nope/manifest.mpd", &[]).status, 404);
    assert_eq!(get(&server, "/models/suzanne/lod/lod999", &[]).status, 404);
}

#[test]
fn a_client_holding_one_lod_gets_the_next_as_a_226_it_can_apply() {
    let server = start(&model_args());
    let low = get(&server, "/models/suzanne/lod/lod030", &[]);
    let high = get(&server, "/models/suzanne/lod/lod070", &[]);
    let inm = format!("If-None-Match: {}", low.header("etag").unwrap());
    let delta = get(&server, "/models/suzanne/lod/lod070", &["A-IM: vcdiff, gzip", &inm]);
    assert_eq!(delta.status, 226);
    assert_eq!(delta.header("im"), Some("vcdiff, gzip"));
    assert_eq!(delta.header("etag"), high.header("etag"));
    assert_eq!(delta.header("delta-base"), low.header("etag"));
    assert!(delta.body.len() * 3 < high.body.len(), "{} vs {}", delta.body.len(), high.body.len());
    let rebuilt = xdelta3_apply(&low.body, &gunzip(&delta.body));
    assert_eq!(rebuilt, high.body);
    assert_eq!(tower_delta::vcdiff::decode(&low.body, &gunzip(&delta.body)).unwrap(), high.body);
    // Holding the LOD asked for: 304.
    let inm = format!("If-None-Match: {}", high.header("etag").unwrap());
    assert_eq!(get(&server, "/models/suzanne/lod/lod070", &["A-IM: vcdiff", &inm]).status, 304);
}

#[test]
fn every_lod_is_a_dictionary_for_the_next_one_over_rfc_9842() {
    let server = start(&model_args());
    let dir = Scratch::new("serve-dictionaries");
    let low = get_from(&server, "localhost", "/models/suzanne/lod/lod030", &[]);
    // `lod{/*}?`: the listed LODs and the cuts (`lod?faces=R`); a browser's URL Pattern engine
    // agreeing is checked in tests/player.rs.
    assert_eq!(low.header("use-as-dictionary"), Some(r#"match="/models/suzanne/lod{/*}?""#));
    assert!(low.all("vary").join(",").to_ascii_lowercase().contains("available-dictionary"));
    let high = get_from(&server, "localhost", "/models/suzanne/lod/lod070", &[]);
    let offer =
        format!("Available-Dictionary: {}", tower_delta::dictionary::DictionaryHash::of(&low.body).to_header_value());
    let dcz = get_from(&server, "localhost", "/models/suzanne/lod/lod070", &[&offer, "Accept-Encoding: br, dcb, dcz"]);
    assert_eq!(dcz.status, 200);
    assert_eq!(dcz.header("content-encoding"), Some("dcz"));
    assert!(dcz.body.len() * 3 < high.body.len(), "{} vs {}", dcz.body.len(), high.body.len());
    assert_eq!(zstd_cli_decode_dcz(&dir, &low.body, &dcz.body).unwrap(), high.body);
    let dcb = get_from(&server, "localhost", "/models/suzanne/lod/lod070", &[&offer, "Accept-Encoding: dcb"]);
    assert_eq!(dcb.header("content-encoding"), Some("dcb"));
    assert_eq!(google_brotli_decode_dcb(&dir, &low.body, &dcb.body).unwrap(), high.body);
    // A LOD cut from the continuous model is compressed against a listed one too.
    let listed = get_from(&server, "localhost", "/models/bunny/lod/lod030", &[]);
    let offer = format!(
        "Available-Dictionary: {}",
        tower_delta::dictionary::DictionaryHash::of(&listed.body).to_header_value()
    );
    let cut = get_from(&server, "localhost", "/models/bunny/lod?faces=0.35", &[]);
    assert_eq!(cut.header("use-as-dictionary"), Some(r#"match="/models/bunny/lod{/*}?""#));
    let cut_dcz = get_from(&server, "localhost", "/models/bunny/lod?faces=0.35", &[&offer, "Accept-Encoding: dcz"]);
    assert_eq!(cut_dcz.header("content-encoding"), Some("dcz"));
    assert_eq!(zstd_cli_decode_dcz(&dir, &listed.body, &cut_dcz.body).unwrap(), cut.body);
    // Not a secure context (plain HTTP to a non-loopback name): identity.
    let plain = get(&server, "/models/suzanne/lod/lod070", &[&offer, "Accept-Encoding: dcz"]);
    assert_eq!(plain.header("content-encoding"), None);
    assert_eq!(plain.body, high.body);
}

#[test]
fn prepared_pairs_are_sent_as_the_smaller_of_brotli_11_and_zstd_19() {
    use tower_delta::dictionary::{DictionaryHash, encode_dcb, encode_dcz};
    let mut child = Command::new(env!("CARGO_BIN_EXE_tower-delta"))
        .args(["serve", "--listen", "127.0.0.1:0", "--prepare", "all", "--model"])
        .arg(format!("suzanne={}", models().join("suzanne/dlod").display()))
        .env("RUST_LOG", "info")
        .env("NO_COLOR", "1")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap()).read_line(&mut line).unwrap();
    let addr = line.trim().strip_prefix("tower-delta serve: http://").and_then(|a| a.strip_suffix('/')).unwrap();
    let log = BufReader::new(child.stderr.take().unwrap());
    let server = Server { addr: addr.to_owned(), child };
    // Every pair of suzanne's six LODs is queued at start-up; the log says when all are done.
    // The log is drained to its end, so that the server never writes to a closed pipe.
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in log.lines().map_while(Result::ok) {
            if line.contains("compressions prepared") {
                let _ = tx.send(line);
            }
        }
    });
    let line = rx.recv_timeout(std::time::Duration::from_secs(120)).expect("preparation logged");
    assert!(line.contains("pairs=15") && line.contains("first_loads=6"), "{line}");

    let dir = Scratch::new("serve-prepared");
    // A first load, as a browser without the dictionary asks: brotli at quality 11, prepared,
    // which Google's brotli decodes; smaller than its own quality 5 (what on the fly sends).
    let identity = get(&server, "/models/suzanne/lod/lod030", &[]).body;
    let first = get(&server, "/models/suzanne/lod/lod030", &["Accept-Encoding: gzip, deflate, br, zstd"]);
    assert_eq!(first.header("content-encoding"), Some("br"));
    assert!(first.header("etag").is_some_and(|t| t.starts_with("W/\"")), "{:?}", first.headers);
    assert_eq!(google_brotli_decode(&dir, &first.body).unwrap(), identity);
    let q5 = Command::new("python3")
        .args(["-c", "import brotli, sys; print(len(brotli.compress(open(sys.argv[1], 'rb').read(), quality=5)))"])
        .arg(dir.file("first-load", &identity))
        .output()
        .unwrap();
    let q5: usize = String::from_utf8_lossy(&q5.stdout).trim().parse().expect("python brotli");
    assert!(first.body.len() < q5, "{} vs {q5}", first.body.len());
    let gz = get(&server, "/models/suzanne/lod/lod030", &["Accept-Encoding: gzip"]);
    assert_eq!(gz.header("content-encoding"), Some("gzip"));
    assert_eq!(gunzip(&gz.body), identity);
    // Two steps apart: `all` prepares more than the adjacent pairs.
    let low = get_from(&server, "localhost", "/models/suzanne/lod/lod040", &[]).body;
    let high = get_from(&server, "localhost", "/models/suzanne/lod/lod070", &[]).body;
    let hash = DictionaryHash::of(&low);
    let offer = format!("Available-Dictionary: {}", hash.to_header_value());
    let dcb = encode_dcb(&low, &hash, &high, 11).unwrap();
    let dcz = encode_dcz(&low, &hash, &high, 19).unwrap();
    // On the fly (brotli 5, zstd 9) these would be larger: what makes preparing worth it.
    assert!(dcb.len() < encode_dcb(&low, &hash, &high, 5).unwrap().len());
    assert!(dcz.len() < encode_dcz(&low, &hash, &high, 9).unwrap().len());

    let both = get_from(&server, "localhost", "/models/suzanne/lod/lod070", &[&offer, "Accept-Encoding: br, dcb, dcz"]);
    let (coding, expected) = if dcb.len() < dcz.len() { ("dcb", &dcb) } else { ("dcz", &dcz) };
    assert_eq!(both.header("content-encoding"), Some(coding));
    assert_eq!(&both.body, expected);
    let only_dcz = get_from(&server, "localhost", "/models/suzanne/lod/lod070", &[&offer, "Accept-Encoding: dcz"]);
    assert_eq!(only_dcz.header("content-encoding"), Some("dcz"));
    assert_eq!(only_dcz.body, dcz);
    assert_eq!(zstd_cli_decode_dcz(&dir, &low, &only_dcz.body).unwrap(), high);
    let only_dcb = get_from(&server, "localhost", "/models/suzanne/lod/lod070", &[&offer, "Accept-Encoding: dcb"]);
    assert_eq!(only_dcb.header("content-encoding"), Some("dcb"));
    assert_eq!(only_dcb.body, dcb);
    assert_eq!(google_brotli_decode_dcb(&dir, &low, &only_dcb.body).unwrap(), high);
    // An explicit preference still wins over size.
    let rated = get_from(
        &server,
        "localhost",
        "/models/suzanne/lod/lod070",
        &[&offer, &format!("Accept-Encoding: {coding};q=0.5, {}", if coding == "dcb" { "dcz" } else { "dcb" })],
    );
    assert_ne!(rated.header("content-encoding"), Some(coding));
}

#[test]
fn with_an_sdch_domain_each_model_has_its_own_dictionary_and_a_trained_one() {
    let mut args = model_args();
    args.extend(["--sdch-domain".into(), "models.example".into(), "--sdch-bytes".into(), "200000".into()]);
    let server = start(&args);
    let host = "models.example";
    let asks = "Accept-Encoding: sdch, gzip";
    // A client that accepts sdch but has no dictionary is told where the model's is.
    let first = get_from(&server, host, "/models/suzanne/lod/lod070", &[asks]);
    assert_eq!(first.header("get-dictionary"), Some("/models/suzanne/dictionary.sdch"));
    // Meanwhile it gets the gzip it also accepts (`--compress on`).
    assert_eq!(first.header("content-encoding"), Some("gzip"));
    let identity = get_from(&server, host, "/models/suzanne/lod/lod070", &[]).body;
    assert_eq!(gunzip(&first.body), identity);
    let file = get_from(&server, host, "/models/suzanne/dictionary.sdch", &[]);
    assert_eq!(file.header("content-type"), Some("application/x-sdch-dictionary"));
    let own = SdchDictionary::parse(file.body.clone()).unwrap();
    assert_eq!((own.domain(), own.path()), ("models.example", Some("/models/suzanne")));
    assert_eq!(own.payload(), get(&server, "/models/suzanne/lod/lod030", &[]).body, "the lowest LOD");
    let trained = SdchDictionary::parse(get_from(&server, host, "/models/dictionary.sdch", &[]).body).unwrap();
    assert!(trained.file().len() <= 200_000);
    // Either dictionary encodes every LOD of the model; xdelta3 decodes what was sent.
    for dict in [&own, &trained] {
        let avail = format!("Avail-Dictionary: {}", dict.client_id());
        let w = get_from(&server, host, "/models/suzanne/lod/lod070", &[asks, &avail]);
        assert_eq!(w.header("content-encoding"), Some("sdch, gzip"));
        assert_eq!(xdelta3_sdch(dict, &gunzip(&w.body)), identity);
    }
    // Out of the dictionary's scope (another model): declined, and said so.
    let avail = format!("Avail-Dictionary: {}", own.client_id());
    let w = get_from(&server, host, "/models/bunny/lod/lod030", &[asks, &avail]);
    assert_eq!(w.header("content-encoding"), Some("gzip"), "not sdch");
    assert_eq!(w.header("x-sdch-encode"), Some("0"));
}

#[test]
fn continuous_models_cut_any_ratio_and_delta_it_against_a_listed_lod() {
    let server = start(&model_args());
    let low = get(&server, "/models/bunny/lod/lod030", &[]);
    assert_eq!(low.status, 200);
    let cut = get(&server, "/models/bunny/lod?faces=0.37", &[]);
    assert_eq!(cut.status, 200);
    let inm = format!("If-None-Match: {}", low.header("etag").unwrap());
    let delta = get(&server, "/models/bunny/lod?faces=0.37", &["A-IM: vcdiff", &inm]);
    assert_eq!(delta.status, 226);
    assert_eq!(xdelta3_apply(&low.body, &delta.body), cut.body);
    // The cut's ETag is remembered, not recomputed, and is the SHA-256 of what is served.
    let again = get(&server, "/models/bunny/lod?faces=0.37", &[]);
    let tag = tower_delta::store::StrongTag::of(&cut.body).header_value();
    assert_eq!(cut.header("etag"), Some(tag.as_str()));
    assert_eq!(again.header("etag"), Some(tag.as_str()));
    assert_eq!(delta.header("etag"), Some(tag.as_str()));
    // The lower LOD's points are a prefix of the higher one's, so the delta is mostly new data.
    assert!(delta.body.len() < cut.body.len() / 2);
    for bad in ["abc", "0", "-0", "NaN", "1e309", "1.0000000000000002", "100.5", "0.5&faces=0.6", ""] {
        assert_eq!(get(&server, &format!("/models/bunny/lod?faces={bad}"), &[]).status, 400, "{bad}");
    }
    assert_eq!(get(&server, "/models/suzanne/lod?faces=0.5", &[]).status, 404);
    // More cuts than the store keeps instances of one resource (64): the listed LODs stay
    // bases, since cuts are not kept as bases.
    for i in 0..70 {
        assert_eq!(get(&server, &format!("/models/bunny/lod?faces={}", 0.2 + f64::from(i) * 0.001), &[]).status, 200);
    }
    let listed = get(&server, "/models/bunny/lod/lod040", &["A-IM: vcdiff", &inm]);
    assert_eq!(listed.status, 226, "the listed lod030 is still a base");
    let scene = get(&server, "/models/bunny/scene.x3d", &[]);
    let scene = String::from_utf8(scene.body).unwrap();
    assert!(scene.contains(r#"<Inline DEF="bunny" url='"lod/lod030"'"#), "{scene}");
}

/// `serve` storing authored models in `data`, with Suzanne as its one model (so that it does
/// not generate its defaults).
fn start_authoring(data: &Scratch) -> Server {
    start(&[
        "--data".into(),
        data.0.display().to_string(),
        "--model".into(),
        format!("suzanne={}", models().join("suzanne/dlod").display()),
    ])
}

#[cfg(unix)]
fn post(server: &Server, path: &str, body: &[u8]) -> Wire {
    post_with(server, path, &["Content-Type: application/json"], body)
}

fn post_with(server: &Server, path: &str, headers: &[&str], body: &[u8]) -> Wire {
    let mut stream = TcpStream::connect(&server.addr).unwrap();
    let extra: String = headers.iter().map(|h| format!("{h}\r\n")).collect();
    let head = format!(
        "POST {path} HTTP/1.1\r\nHost: test\r\nConnection: close\r\n{extra}Content-Length: {}\r\n\r\n",
        body.len()
    );
    stream.write_all(head.as_bytes()).unwrap();
    stream.write_all(body).unwrap();
    let mut bytes = Vec::new();
    stream.read_to_end(&mut bytes).unwrap();
    Wire::parse(&bytes)
}

/// A stored model that does not load at start-up is still its author's files: a continuous
/// upload under its id is refused instead of replacing them.
#[test]
fn a_stored_model_that_failed_to_load_is_not_replaced_by_an_upload() {
    use base64::Engine;
    let data = Scratch::new("serve-broken-stored");
    let broken = data.0.join("models/broken");
    std::fs::create_dir_all(&broken).unwrap();
    std::fs::write(broken.join("lods.toml"), "title = \"Broken\"\n\n[[lod]]\nfile = \"gone.x3d\"\n").unwrap();
    std::fs::write(broken.join("notes.txt"), b"the author's").unwrap();
    let server = start_authoring(&data);
    let mesh = std::fs::read(models().join("suzanne/dlod/lod030.x3d")).unwrap();
    let upload = serde_json::json!({ "id": "broken", "name": "m.x3d", "ratios": [0.5, 1],
        "data": base64::engine::general_purpose::STANDARD.encode(mesh) });
    let r = post(&server, "/author/continuous", upload.to_string().as_bytes());
    assert_eq!(r.status, 409, "{}", String::from_utf8_lossy(&r.body));
    assert_eq!(std::fs::read(broken.join("notes.txt")).unwrap(), b"the author's");
    assert!(broken.join("lods.toml").exists());
}

/// Uploads are held in memory whole while they wait to be built, so only two are read at a
/// time: a third waits unread until one of them is answered.
#[test]
fn a_third_upload_waits_unread_while_two_are_in_progress() {
    let data = Scratch::new("serve-admitted-uploads");
    let server = start_authoring(&data);
    // Two uploads that have sent their head and a little of their body.
    let held: Vec<TcpStream> = (0..2)
        .map(|_| {
            let mut s = TcpStream::connect(&server.addr).unwrap();
            let head = "POST /author/models HTTP/1.1\r\nHost: test\r\nContent-Type: application/json\r\nContent-Length: 1000000\r\n\r\n{\"id\": \"m";
            s.write_all(head.as_bytes()).unwrap();
            s
        })
        .collect();
    // Both have been admitted before the third arrives.
    std::thread::sleep(std::time::Duration::from_millis(300));
    let mut third = TcpStream::connect(&server.addr).unwrap();
    let body = "{}";
    let request = format!(
        "POST /author/models HTTP/1.1\r\nHost: test\r\nConnection: close\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    );
    third.write_all(request.as_bytes()).unwrap();
    third.set_read_timeout(Some(std::time::Duration::from_millis(700))).unwrap();
    let mut byte = [0u8; 1];
    let early = third.read(&mut byte);
    assert!(
        matches!(&early, Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut)),
        "the third upload was answered while two were in progress: {early:?}"
    );
    // One held upload goes away; its turn passes to the third, which is read and refused.
    drop(held.into_iter().next());
    third.set_read_timeout(None).unwrap();
    let mut bytes = Vec::new();
    third.read_to_end(&mut bytes).unwrap();
    let r = Wire::parse(&bytes);
    assert_eq!(r.status, 400, "{}", String::from_utf8_lossy(&r.body));
}

/// Names become LOD ids, URL segments and MPD BaseURLs, titles go into HTML, X3D and TOML:
/// what would break one of them is refused, and ratio lists are bounded.
#[test]
fn uploads_that_would_break_urls_documents_or_bounds_are_refused() {
    use base64::Engine;
    let data = Scratch::new("serve-refused-uploads");
    let server = start(&["--data".into(), data.0.display().to_string()]);
    let mesh = base64::engine::general_purpose::STANDARD
        .encode(std::fs::read(models().join("suzanne/dlod/lod030.x3d")).unwrap());
    let discrete = |name: &str, title: &str| {
        serde_json::json!({ "id": "m", "title": title, "lods": [{ "name": name, "data": mesh }] }).to_string()
    };
    for (body, says) in [
        (discrete("my lod.x3d", "t"), "file names may hold"),
        (discrete("a#b.x3d", "t"), "file names may hold"),
        (discrete("a\"b.x3d", "t"), "file names may hold"),
        (discrete("a.x3d", "bell\u{7}"), "control characters"),
        (discrete("a.x3d", &"x".repeat(201)), "at most 200"),
    ] {
        let r = post(&server, "/author/models", body.as_bytes());
        assert_eq!(r.status, 400, "{body:.80}");
        assert!(String::from_utf8_lossy(&r.body).contains(says), "{}", String::from_utf8_lossy(&r.body));
    }
    let two = serde_json::json!({ "id": "m", "lods": [{ "name": "a.x3d", "data": mesh }, { "name": "a.obj", "data": mesh }] });
    let r = post(&server, "/author/models", two.to_string().as_bytes());
    assert_eq!(r.status, 400);
    assert!(String::from_utf8_lossy(&r.body).contains("would be one LOD"), "{}", String::from_utf8_lossy(&r.body));
    let many: Vec<f64> = (1..=1000).map(|i| f64::from(i) / 1000.0).collect();
    let clod = serde_json::json!({ "id": "c", "name": "m.x3d", "data": mesh, "ratios": many });
    let r = post(&server, "/author/continuous", clod.to_string().as_bytes());
    assert_eq!(r.status, 400);
    assert!(String::from_utf8_lossy(&r.body).contains("at most 32"), "{}", String::from_utf8_lossy(&r.body));
    assert!(!data.0.join("models").exists(), "nothing stored");
}

/// The viewer pages load an uploaded X3D document into their own DOM through X3DOM, which
/// runs `on…` attributes and builds XHTML elements: a document that could run script on the
/// server's origin is refused, and nothing is stored. Blender's own files are taken.
#[test]
fn uploaded_x3d_that_could_run_script_in_the_viewer_is_refused() {
    use base64::Engine;
    let data = Scratch::new("serve-active-x3d");
    let server = start_authoring(&data);
    let clean = std::fs::read_to_string(models().join("suzanne/dlod/lod030.x3d")).unwrap();
    let upload = |document: &str| {
        let data = base64::engine::general_purpose::STANDARD.encode(document);
        serde_json::json!({ "id": "m", "lods": [{ "name": "a.x3d", "data": data }] }).to_string()
    };
    let inject = |at: &str, what: &str| clean.replacen(at, &format!("{at}{what}"), 1);
    for (document, says) in [
        (inject("<Scene>", r#"<Shape onclick="alert(1)"/>"#), "event handler"),
        (inject("<Scene>", r#"<img xmlns="http://www.w3.org/1999/xhtml" src="x"/>"#), "namespace declaration"),
        (inject("<Scene>", r#"<html:b xmlns:html="http://www.w3.org/1999/xhtml"/>"#), "namespace prefix"),
        (inject("<Scene>", r#"<Script DEF="s"><![CDATA[ecmascript: function initialize() {}]]></Script>"#), "Script"),
        (inject("<Scene>", r#"<Anchor url='"javascript:alert(1)"'/>"#), "javascript:"),
        (inject("<Scene>", r#"<Anchor url='"&#106;avascript:alert(1)"'/>"#), "javascript:"),
        (clean.replacen(".dtd\">", ".dtd\" [<!ENTITY js \"javascript:\">]>", 1), "internal subset"),
        // A default XHTML namespace on the root makes every element HTML: an iframe's srcdoc
        // would run with the server's origin.
        (clean.replacen("<X3D ", r#"<X3D xmlns="http://www.w3.org/1999/xhtml" "#, 1), "namespace declaration"),
        (inject("<Scene>", r#"<iframe srcdoc="&lt;script&gt;alert(1)&lt;/script&gt;"/>"#), "srcdoc"),
    ] {
        let r = post(&server, "/author/models", upload(&document).as_bytes());
        let body = String::from_utf8_lossy(&r.body).into_owned();
        assert_eq!(r.status, 400, "{says}: {body}");
        assert!(body.contains(says), "{says}: {body}");
    }
    assert!(!data.0.join("models").exists(), "nothing stored");
    let r = post(&server, "/author/models", upload(&clean).as_bytes());
    assert_eq!(r.status, 201, "{}", String::from_utf8_lossy(&r.body));
}

/// Coordinates near the top of f64's range are finite, but their extent is not: the scene's
/// Viewpoint must still be a number.
#[test]
fn a_model_at_the_edge_of_f64_gets_a_finite_viewpoint() {
    use base64::Engine;
    let data = Scratch::new("serve-huge-coordinates");
    let server = start_authoring(&data);
    let obj = "v -1e308 -1e308 -1e308\nv 1e308 -1e308 1e308\nv 1e308 1e308 -1e308\nf 1 2 3\n";
    let data = base64::engine::general_purpose::STANDARD.encode(obj);
    let upload = serde_json::json!({ "id": "huge", "lods": [{ "name": "a.obj", "data": data }] }).to_string();
    let r = post(&server, "/author/models", upload.as_bytes());
    assert_eq!(r.status, 201, "{}", String::from_utf8_lossy(&r.body));
    let scene = String::from_utf8(get(&server, "/models/huge/scene.x3d", &[]).body).unwrap();
    let viewpoint = scene.lines().find(|l| l.contains("<Viewpoint")).expect("a Viewpoint");
    assert!(!viewpoint.to_ascii_lowercase().contains("inf") && !viewpoint.contains("NaN"), "{viewpoint}");
}

/// A model added at /author joins serve's catalog: `/models` lists it, and its LODs go through
/// the same delta and dictionary layers as the others, so serve's flags apply to it.
#[test]
fn an_authored_model_is_listed_and_served_under_serve_s_own_flags() {
    use base64::Engine;
    let lods: Vec<serde_json::Value> = ["lod030.x3d", "lod070.x3d"]
        .iter()
        .map(|name| {
            let bytes = std::fs::read(models().join("suzanne/dlod").join(name)).unwrap();
            serde_json::json!({ "name": name, "data": base64::engine::general_purpose::STANDARD.encode(bytes) })
        })
        .collect();
    let upload = serde_json::json!({ "id": "monkey", "lods": lods }).to_string();
    let suzanne = format!("suzanne={}", models().join("suzanne/dlod").display());
    for (flags, layered) in [(&[][..], true), (&["--max-body", "1000", "--dictionaries", "off"][..], false)] {
        let data = Scratch::new("serve-authored");
        let mut args: Vec<String> =
            vec!["--model".into(), suzanne.clone(), "--data".into(), data.0.display().to_string()];
        args.extend(flags.iter().map(|f| f.to_string()));
        let server = start(&args);
        // What a page of another site can send without a CORS preflight, and a browser's
        // request from another origin, are refused before anything is stored.
        let json = "Content-Type: application/json";
        let refused = [
            (vec!["Content-Type: text/plain"], 415),
            (vec![], 415),
            (vec![json, "Origin: http://evil.example"], 403),
            (vec![json, "Origin: null"], 403),
        ];
        for (headers, status) in refused {
            let r = post_with(&server, "/author/models", &headers, upload.as_bytes());
            assert_eq!(r.status, status, "{headers:?}");
        }
        assert!(!data.0.join("models/monkey").exists());
        assert_eq!(post_with(&server, "/author/models", &[json, "Origin: http://test"], upload.as_bytes()).status, 201);
        let list: serde_json::Value = serde_json::from_slice(&get(&server, "/models", &[]).body).unwrap();
        let monkey = list.as_array().unwrap().iter().find(|m| m["id"] == "monkey").expect("the authored model listed");
        assert_eq!(monkey["kind"], "discrete");
        let reps: Vec<&str> =
            monkey["representations"].as_array().unwrap().iter().map(|r| r["url"].as_str().unwrap()).collect();
        assert_eq!(reps.len(), 2, "{monkey}");
        assert!(list.as_array().unwrap().iter().any(|m| m["id"] == "suzanne"));
        let low = get_from(&server, "localhost", reps[0], &[]);
        let high = get_from(&server, "localhost", reps[1], &[]);
        let inm = format!("If-None-Match: {}", low.header("etag").unwrap());
        let answer = get_from(&server, "localhost", reps[1], &["A-IM: vcdiff", &inm]);
        if layered {
            assert_eq!(low.header("use-as-dictionary"), Some(r#"match="/models/monkey/lod{/*}?""#));
            assert_eq!(answer.status, 226);
            assert_eq!(xdelta3_apply(&low.body, &answer.body), high.body);
        } else {
            // --dictionaries off and a --max-body below the LODs' size: neither layer acts.
            assert_eq!(low.header("use-as-dictionary"), None);
            assert_eq!(answer.status, 200);
            assert_eq!(answer.body, high.body);
        }
    }
}

#[test]
fn sigterm_shuts_down_cleanly() {
    let mut server = start(&model_args());
    assert_eq!(get(&server, "/models", &[]).status, 200);
    let pid = server.child.id().to_string();
    assert!(Command::new("kill").args(["-TERM", &pid]).status().unwrap().success());
    let status = server.child.wait().unwrap();
    assert!(status.success(), "{status:?}");
}

fn scratch(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("tower-delta-lodcli-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_tower-delta"))
}

#[test]
fn lod_build_writes_a_directory_that_lod_mpd_and_serve_read_back() {
    let dir = scratch("build");
    let out = dir.join("suzanne");
    let status = bin()
        .args(["lod", "build"])
        .arg(models().join("suzanne/subdiv1.obj"))
        .arg("--out")
        .arg(&out)
        .args(["--ratios", "0.25,0.5,1"])
        .stdout(Stdio::null())
        .status()
        .unwrap();
    assert!(status.success());
    let mpd = std::fs::read_to_string(out.join("manifest.mpd")).unwrap();
    let parsed = dash_mpd_core::parse(&mpd).unwrap();
    let urls: Vec<&str> =
        parsed.periods[0].adaptations[0].representations.iter().map(|r| r.BaseURL[0].base.as_str()).collect();
    assert_eq!(urls, ["lod025.x3d", "lod050.x3d", "lod100.x3d"]);
    for url in &urls {
        assert!(out.join(url).is_file());
    }
    // The points of each LOD are a prefix of the next one's.
    let points = |name: &str| {
        let text = std::fs::read_to_string(out.join(name)).unwrap();
        let start = text.find("point=\"").unwrap() + 7;
        text[start..start + text[start..].find('"').unwrap()].trim_end().to_owned()
    };
    assert!(points("lod050.x3d").starts_with(&points("lod025.x3d")));
    // A second build into the same, now non-empty, directory is refused and changes nothing.
    let again =
        bin().args(["lod", "build"]).arg(models().join("suzanne/subdiv1.obj")).arg("--out").arg(&out).output().unwrap();
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("not empty"));
    // A bad input leaves no directory behind.
    let bad = dir.join("bad.obj");
    std::fs::write(&bad, "v 0 0 0\nf 1 2 3\n").unwrap();
    let failed = bin().args(["lod", "build"]).arg(&bad).arg("--out").arg(dir.join("never")).output().unwrap();
    assert!(!failed.status.success());
    assert!(!dir.join("never").exists() && !dir.join("never.partial").exists());

    let printed = bin().args(["lod", "mpd"]).arg(&out).args(["--out", "-", "--base-url", "files/"]).output().unwrap();
    assert!(printed.status.success());
    let parsed = dash_mpd_core::parse(std::str::from_utf8(&printed.stdout).unwrap()).unwrap();
    assert_eq!(parsed.periods[0].adaptations[0].representations[0].BaseURL[0].base, "files/lod025.x3d");
    // The directory, lods.toml included, is a discrete model for serve.
    let server = start(&["--model".into(), format!("built={}", out.display())]);
    let lod = get(&server, "/models/built/lod/lod050", &[]);
    assert_eq!(lod.status, 200);
    assert_eq!(lod.body, std::fs::read(out.join("lod050.x3d")).unwrap(), "aligning a CLOD-built set changes nothing");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bench_lod_reports_every_step_as_json() {
    let output = bin().args(["bench", "lod", "--json", "--no-error"]).arg(models().join("suzanne")).output().unwrap();
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let json: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    let variants = json[0]["variants"].as_array().unwrap();
    let names: Vec<&str> = variants.iter().map(|v| v["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["DLOD as made", "DLOD aligned", "CLOD (progressive mesh)"]);
    for v in variants {
        let steps = v["steps"].as_array().unwrap();
        // First load, five consecutive steps, lowest to highest.
        assert_eq!(steps.len(), 7);
        assert!(steps[0]["from"].is_null());
        for s in &steps[1..] {
            assert!(s["vcdiff_gzip"].as_u64().unwrap() < s["full"].as_u64().unwrap());
        }
        assert!(v["progressive_overhead"].as_f64().unwrap() > 1.0);
    }
    // Aligned beats as made, and the progressive mesh beats both.
    let chain = |i: usize| variants[i]["chain_percent"].as_f64().unwrap();
    assert!(chain(1) < chain(0) && chain(2) < chain(1), "{} {} {}", chain(0), chain(1), chain(2));
}

#[test]
fn bench_dictionaries_compares_every_scheme_and_checks_each_body() {
    let fast = ["--level", "3", "--zstd-level", "3", "--brotli-quality", "5", "--sdch-bytes", "60000", "--json"];
    let output = bin().args(["bench", "dictionaries"]).args(fast).arg(models().join("suzanne")).output().unwrap();
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let json: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap();
    assert!(json["sdch_trained_dictionary"].as_u64().unwrap() > 0);
    let variants = json["models"][0][1].as_array().unwrap();
    let names: Vec<&str> = variants.iter().map(|v| v["name"].as_str().unwrap()).collect();
    assert_eq!(names, ["suzanne: DLOD aligned", "suzanne: CLOD"]);
    for v in variants {
        let steps = v["steps"].as_array().unwrap();
        assert_eq!(steps.len(), 6);
        // The model dictionary is the lowest LOD: sending that LOD costs almost nothing.
        assert!(steps[0]["sdch_model"].as_u64().unwrap() < 100, "{}", steps[0]);
        for s in &steps[1..] {
            let full = s["full"].as_u64().unwrap();
            for column in ["vcdiff_gzip", "dcz", "dcb", "sdch_model", "sdch_trained", "brotli", "zstd"] {
                assert!(s[column].as_u64().unwrap() < full, "{column}: {s}");
            }
        }
        let scheme = |name: &str| {
            let s = v["schemes"].as_array().unwrap().iter().find(|s| s["name"] == name).unwrap();
            (s["chain_percent"].as_f64().unwrap(), s["progressive_overhead"].as_f64().unwrap())
        };
        // Against the previous LOD beats re-sending each LOD whole.
        assert!(scheme("dcb").0 < scheme("brotli of each LOD").0);
        assert!(scheme("dcz").0 < scheme("zstd of each LOD").0);
        assert!(scheme("vcdiff, gzip").1 > 1.0);
    }
}

#[test]
fn with_no_model_the_server_serves_its_generated_models() {
    let server = start(&[]);
    let list = get(&server, "/models", &[]);
    let json: serde_json::Value = serde_json::from_slice(&list.body).unwrap();
    let ids: Vec<&str> = json.as_array().unwrap().iter().map(|m| m["id"].as_str().unwrap()).collect();
    assert_eq!(ids, ["asteroid", "torus-knot"]);
    for model in json.as_array().unwrap() {
        assert_eq!(model["kind"], "continuous");
        assert!(model["faces"].as_u64().unwrap() > 200_000, "a few hundred thousand faces");
        assert_eq!(model["representations"].as_array().unwrap().len(), 6);
    }
    let low = get(&server, "/models/torus-knot/lod/lod030", &[]);
    let text = String::from_utf8(low.body.clone()).unwrap();
    // Generated coordinates are printed like Blender's, six decimals.
    let first = text.split("point=\"").nth(1).unwrap().split(' ').next().unwrap();
    assert_eq!(first.split('.').nth(1).map(str::len), Some(6), "{first}");
    let inm = format!("If-None-Match: {}", low.header("etag").unwrap());
    let delta = get(&server, "/models/torus-knot/lod/lod040", &["A-IM: vcdiff", &inm]);
    assert_eq!(delta.status, 226);
    let plain = get(&server, "/models/torus-knot/lod/lod040", &[]);
    assert_eq!(xdelta3_apply(&low.body, &delta.body), plain.body);
}

#[test]
fn a_half_sent_request_head_is_cut_off_after_the_header_timeout() {
    let mut args = model_args();
    args.extend(["--header-timeout".into(), "1".into()]);
    let server = start(&args);
    let mut slow = TcpStream::connect(&server.addr).unwrap();
    slow.set_read_timeout(Some(std::time::Duration::from_secs(20))).unwrap();
    slow.write_all(b"GET /models HTTP/1.1\r\nHost: test\r\n").unwrap();
    let started = std::time::Instant::now();
    let mut bytes = Vec::new();
    // The server closes the connection (with or without a 408 first); a read that timed out
    // instead would be an error here.
    slow.read_to_end(&mut bytes).expect("closed by the server, not left open");
    assert!(bytes.is_empty() || bytes.starts_with(b"HTTP/1.1 408"), "{:?}", String::from_utf8_lossy(&bytes));
    assert!(started.elapsed() < std::time::Duration::from_secs(15));
    // Whole requests are still served.
    assert_eq!(get(&server, "/models", &[]).status, 200);
}

#[test]
fn a_player_on_another_origin_can_read_mpds_lods_and_226s() {
    let server = start(&model_args());
    let origin = "Origin: https://viewer.example";
    // The preflight A-IM and If-None-Match need.
    let pre = request(
        &server,
        "OPTIONS",
        "/models/suzanne/lod/lod040",
        &[origin, "Access-Control-Request-Method: GET", "Access-Control-Request-Headers: a-im, if-none-match"],
    );
    assert_eq!(pre.status, 204);
    assert_eq!(pre.header("access-control-allow-origin"), Some("*"));
    let allowed = pre.header("access-control-allow-headers").unwrap();
    assert!(allowed.contains("a-im") && allowed.contains("if-none-match"), "{allowed}");
    // The MPD, the listing and the LODs are readable, and so are the headers a delta needs.
    for path in ["/models/suzanne/manifest.mpd", "/models", "/models/suzanne/lod/lod030"] {
        assert_eq!(get(&server, path, &[origin]).header("access-control-allow-origin"), Some("*"), "{path}");
    }
    let low = get(&server, "/models/suzanne/lod/lod030", &[origin]);
    let inm = format!("If-None-Match: {}", low.header("etag").unwrap());
    let delta = get(&server, "/models/suzanne/lod/lod040", &[origin, "A-IM: vcdiff", &inm]);
    assert_eq!(delta.status, 226);
    assert_eq!(delta.header("access-control-allow-origin"), Some("*"));
    let exposed = delta.header("access-control-expose-headers").unwrap();
    for name in ["etag", "im", "delta-base", "content-encoding"] {
        assert!(exposed.split(", ").any(|e| e == name), "{name} in {exposed}");
    }
    assert_eq!(delta.header("timing-allow-origin"), Some("*"), "the player reads transfer sizes");
    let revalidated = get(&server, "/models/suzanne/lod/lod030", &[origin, &inm]);
    assert_eq!((revalidated.status, revalidated.header("access-control-allow-origin")), (304, Some("*")));
    // Uploads are not opened: their answers carry no CORS headers.
    let upload = request(&server, "POST", "/author/models", &[origin, "Content-Length: 0"]);
    assert!(upload.header("access-control-allow-origin").is_none(), "{}", upload.status);
}

#[test]
fn lod_max_age_sets_how_long_a_lod_stays_fresh() {
    let default = start(&model_args());
    assert_eq!(get(&default, "/models/suzanne/lod/lod030", &[]).header("cache-control"), Some("public, max-age=60"));
    let mut args = model_args();
    args.extend(["--lod-max-age".into(), "86400".into()]);
    let server = start(&args);
    for path in ["/models/suzanne/lod/lod030", "/models/bunny/lod?faces=0.5", "/models/bunny/scene.x3d"] {
        assert_eq!(get(&server, path, &[]).header("cache-control"), Some("public, max-age=86400"), "{path}");
    }
}

#[test]
fn past_max_connections_a_new_connection_waits_until_one_closes() {
    let mut args = model_args();
    args.extend(["--max-connections".into(), "1".into()]);
    let server = start(&args);
    let request = b"GET /models HTTP/1.1\r\nHost: test\r\n\r\n";
    // The one connection allowed, kept open after its response.
    let mut first = TcpStream::connect(&server.addr).unwrap();
    first.write_all(request).unwrap();
    let mut head = [0u8; 12];
    first.read_exact(&mut head).unwrap();
    assert_eq!(&head, b"HTTP/1.1 200");
    // A second one is taken into the kernel's backlog, but not served...
    let mut second = TcpStream::connect(&server.addr).unwrap();
    second.write_all(request).unwrap();
    second.set_read_timeout(Some(std::time::Duration::from_millis(1500))).unwrap();
    let mut byte = [0u8; 1];
    let waited = second.read(&mut byte);
    assert!(waited.is_err(), "served past the limit: {waited:?}");
    // ...until the first closes.
    drop(first);
    second.set_read_timeout(Some(std::time::Duration::from_secs(30))).unwrap();
    second.read_exact(&mut head).unwrap();
    assert_eq!(&head, b"HTTP/1.1 200");
}
