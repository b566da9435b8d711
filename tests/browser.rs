//! A real browser as the RFC 9842 client: Debian's headless Chromium, driven over the DevTools
//! protocol (`tests/browser/cdp.mjs`, on a pipe), against `tower-delta serve` as a process.
//!
//! A page on the server's origin fetches one LOD, then the next. The test checks from the
//! server's side (its request log) that the second response went out dictionary-compressed,
//! from the browser's side (the headers Chromium put on the wire) that it offered the first
//! LOD's hash, and from the page that the bytes `fetch` returned hash to the identity LOD.
//! `.ci/run` installs `chromium`; without it these tests fail with a hint, never skip.

use sha2::{Digest, Sha256};
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};

mod common;
use common::Scratch;

const CHROMIUM: &str = "/usr/bin/chromium";

struct Server {
    child: Child,
    base: String,
    spki: Option<String>,
    log: Arc<Mutex<Vec<String>>>,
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

/// Starts `serve` with the suzanne LODs; its log (info, on stderr) is collected line by line.
fn start(extra: &[&str]) -> Server {
    let mut child = Command::new(env!("CARGO_BIN_EXE_tower-delta"))
        .args(["serve", "--listen", "127.0.0.1:0", "--model"])
        .arg(format!("suzanne={}", models().join("suzanne/dlod").display()))
        .args(extra)
        .env("RUST_LOG", "info")
        .env("NO_COLOR", "1")
        // These tests check what Chromium does with on-the-fly `dcz`; tests/lod_serve.rs
        // checks prepared pairs.
        .env("TOWER_DELTA_PREPARE", "off")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let (mut base, mut spki) = (None, None);
    for line in lines.by_ref() {
        let line = line.unwrap();
        if let Some(url) = line.strip_prefix("tower-delta serve: ").filter(|u| u.starts_with("http")) {
            base = Some(url.trim_end_matches('/').to_owned());
            if url.starts_with("http://") {
                break;
            }
        } else if let Some(hash) = line.strip_prefix("tower-delta serve: spki-sha256 ") {
            spki = Some(hash.trim().to_owned());
            break;
        }
    }
    // Keep reading stdout, so that a later write there never meets a closed pipe.
    std::thread::spawn(move || lines.for_each(drop));
    let log = Arc::new(Mutex::new(Vec::new()));
    let sink = log.clone();
    let stderr = BufReader::new(child.stderr.take().unwrap()).lines();
    std::thread::spawn(move || {
        for line in stderr.map_while(Result::ok) {
            sink.lock().unwrap().push(line);
        }
    });
    Server { child, base: base.expect("the start-up line"), spki, log }
}

/// The page script: fetch `from`, then poll `to` (every 100 ms: a dictionary becomes usable a
/// few milliseconds after its body is read) until it arrives dictionary-compressed or 30 tries
/// have passed. Returns what `fetch` saw and the SHA-256 of the bytes it got.
fn script(from: &str, to: &str) -> String {
    format!(
        r#"(async () => {{
  const hex = (b) => [...new Uint8Array(b)].map((x) => x.toString(16).padStart(2, "0")).join("");
  const first = await fetch("{from}");
  await first.arrayBuffer();
  let last;
  for (let tries = 1; tries <= 30; tries++) {{
    await new Promise((r) => setTimeout(r, 100));
    const res = await fetch("{to}", {{ cache: "no-store" }});
    const body = await res.arrayBuffer();
    const timing = performance.getEntriesByType("resource").filter((e) => e.name.endsWith("{to}")).pop();
    last = {{
      status: res.status,
      encoding: res.headers.get("content-encoding"),
      sha256: hex(await crypto.subtle.digest("SHA-256", body)),
      length: body.byteLength,
      transferred: timing ? timing.encodedBodySize : null,
      tries,
    }};
    if (last.encoding === "dcz" || last.encoding === "dcb") break;
  }}
  return last;
}})()"#
    )
}

fn run_chromium(page: &str, script: &str, flags: &[String]) -> serde_json::Value {
    assert!(
        Path::new(CHROMIUM).exists(),
        "headless Chromium is required for the browser tests: apt-get install -y chromium (.ci/run does)"
    );
    let dir = Scratch::new("browser");
    let file = dir.file("script.js", script.as_bytes());
    let driver = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/browser/cdp.mjs");
    let out = Command::new("node").arg(driver).arg(CHROMIUM).arg(page).arg(&file).args(flags).output().unwrap();
    assert!(out.status.success(), "the DevTools driver failed:\n{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&out.stdout)))
}

fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}

/// The identity bytes of a LOD, straight from the server with curl (no dictionary offered).
fn identity(base: &str, path: &str) -> Vec<u8> {
    let out = Command::new("curl").args(["-sS", "--fail", "-k"]).arg(format!("{base}{path}")).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    out.stdout
}

/// Request headers Chromium sent for `path`, lower-cased names, from the last such request.
fn sent_headers(report: &serde_json::Value, path: &str) -> serde_json::Map<String, serde_json::Value> {
    let request =
        report["requests"].as_array().unwrap().iter().rev().find(|r| r["url"].as_str().unwrap().ends_with(path));
    let headers = request.unwrap_or_else(|| panic!("no request for {path}: {report}"))["headers"].as_object().cloned();
    headers.unwrap_or_default().into_iter().map(|(k, v)| (k.to_ascii_lowercase(), v)).collect()
}

fn logged(server: &Server, path: &str, coding: &str) -> bool {
    // Over h2 the logged URI is absolute (https://host:port/path).
    let needle = format!("{path} 200 ");
    let coding = format!("content-encoding={coding} ");
    // The log is read by another thread and can lag on a loaded machine: wait up to 5 s.
    for _ in 0..100 {
        if server.log.lock().unwrap().iter().any(|l| l.contains(&needle) && l.contains(&coding)) {
            return true;
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    false
}

const FROM: &str = "/models/suzanne/lod/lod030";
const TO: &str = "/models/suzanne/lod/lod070";

#[test]
fn chromium_gets_the_next_lod_dictionary_compressed_and_decodes_it() {
    let server = start(&[]);
    let report = run_chromium(&format!("{}/models", server.base), &script(FROM, TO), &[]);
    let result = &report["result"];
    let encoding = result["encoding"].as_str().unwrap_or_else(|| panic!("never dictionary-compressed: {report}"));
    assert!(encoding == "dcz" || encoding == "dcb", "{result}");
    let lod070 = identity(&server.base, TO);
    let lod030 = identity(&server.base, FROM);
    assert_eq!(result["sha256"].as_str().unwrap(), sha256_hex(&lod070), "the page got the identity LOD");
    assert_eq!(result["length"].as_u64().unwrap(), lod070.len() as u64);
    assert!(result["transferred"].as_u64().is_some_and(|t| t * 3 < lod070.len() as u64), "{result}");
    // What Chromium offered, as it went on the wire.
    let sent = sent_headers(&report, TO);
    let expected = tower_delta::dictionary::DictionaryHash::of(&lod030).to_header_value();
    assert_eq!(sent["available-dictionary"].as_str(), Some(expected.as_str()), "{sent:?}");
    assert!(sent["accept-encoding"].as_str().unwrap().contains("dcz"));
    // And what the server says it sent.
    assert!(logged(&server, TO, encoding), "{:?}", server.log.lock().unwrap());
}

#[test]
fn with_dictionary_transport_disabled_chromium_gets_plain_brotli() {
    // The negative control: the same page, with the browser feature off. It gets what every
    // browser gets without a dictionary (`--compress on`): brotli of the LOD alone.
    let server = start(&[]);
    let flags = ["--disable-features=CompressionDictionaryTransport".to_owned()];
    let report = run_chromium(&format!("{}/models", server.base), &script(FROM, TO), &flags);
    let result = &report["result"];
    assert_eq!(result["encoding"].as_str(), Some("br"), "{result}");
    assert_eq!(result["tries"].as_u64(), Some(30));
    assert_eq!(result["sha256"].as_str().unwrap(), sha256_hex(&identity(&server.base, TO)));
    assert!(sent_headers(&report, TO).get("available-dictionary").is_none());
    assert!(!logged(&server, TO, "dcz") && !logged(&server, TO, "dcb"));
}

#[test]
fn over_https_with_a_self_signed_certificate_chromium_uses_the_dictionary() {
    // The secure context RFC 9842 asks for, for real: TLS-only dictionary transport, and a
    // certificate Chromium accepts by its public key hash.
    let server = start(&["--tls-self-signed", "--dictionaries", "tls"]);
    assert!(server.base.starts_with("https://"));
    let spki = server.spki.clone().expect("the spki-sha256 line");
    let flags = [format!("--ignore-certificate-errors-spki-list={spki}")];
    let report = run_chromium(&format!("{}/models", server.base), &script(FROM, TO), &flags);
    let result = &report["result"];
    let encoding = result["encoding"].as_str().unwrap_or_else(|| panic!("never dictionary-compressed: {report}"));
    assert_eq!(result["sha256"].as_str().unwrap(), sha256_hex(&identity(&server.base, TO)));
    assert!(logged(&server, TO, encoding), "{:?}", server.log.lock().unwrap());
}
