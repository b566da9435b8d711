//! The player and the viewer in a real browser: Debian's headless Chromium, driven over the
//! DevTools protocol (`tests/browser/cdp.mjs`), against `tower-delta serve` as a process.
//!
//! The page's view is checked against the server's: after every step the SHA-256 of the
//! geometry the page's DOM holds (computed in the page) equals that of the LOD the server
//! serves (computed here from curl's bytes by a string scan, not by the page's XML parser),
//! X3DOM's own nodes hold as many indices and points, and the bytes the player reports having
//! moved equal both the Content-Length Chromium saw on the wire and the one the server logged.
//! Screenshots of the viewer at two LODs are written under `target/tmp/player-screenshots/`.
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
    log: Arc<Mutex<Vec<String>>>,
    /// The data directory (`--data`) unless the test gave its own; removed after the server.
    _data: Option<Scratch>,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn shared_models() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/models")
}

/// Starts `serve` with `models` (ID=PATH) and `extra` flags; its log is collected line by line.
fn start(models: &[(&str, PathBuf)], extra: &[&str]) -> Server {
    let mut command = Command::new(env!("CARGO_BIN_EXE_tower-delta"));
    command.args(["serve", "--listen", "127.0.0.1:0"]);
    // Preparation at brotli 11 would take a core for minutes in a debug build (tests/lod_serve.rs
    // checks it).
    command.env("TOWER_DELTA_PREPARE", "off");
    for (id, path) in models {
        command.arg("--model").arg(format!("{id}={}", path.display()));
    }
    // A data directory of its own, so that no test writes under the user's.
    let data = (!extra.contains(&"--data")).then(|| Scratch::new("player-data"));
    if let Some(dir) = &data {
        command.arg("--data").arg(&dir.0);
    }
    let mut child = command
        .args(extra)
        .env("RUST_LOG", "info")
        .env("NO_COLOR", "1")
        .env_remove("TOWER_DELTA_WEB_DIR")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let mut base = None;
    for line in lines.by_ref() {
        let line = line.unwrap();
        if let Some(url) = line.strip_prefix("tower-delta serve: ").filter(|u| u.starts_with("http://")) {
            base = Some(url.trim_end_matches('/').to_owned());
            break;
        }
    }
    // The log is on stderr; stdout is drained so that no later write meets a closed pipe.
    std::thread::spawn(move || lines.for_each(drop));
    let log = Arc::new(Mutex::new(Vec::new()));
    let sink = log.clone();
    let stderr = BufReader::new(child.stderr.take().unwrap()).lines();
    std::thread::spawn(move || {
        for line in stderr.map_while(Result::ok) {
            sink.lock().unwrap().push(line);
        }
    });
    Server { child, base: base.expect("the start-up line"), log, _data: data }
}

fn suzanne() -> Server {
    start(&[("suzanne", shared_models().join("suzanne/dlod"))], &[])
}

/// WebGL in headless Chromium without a GPU: SwiftShader, which Chromium now wants asked for.
fn flags(extra: &[&str]) -> Vec<String> {
    let mut flags = vec!["--enable-unsafe-swiftshader".to_owned(), "--window-size=1280,900".to_owned()];
    flags.extend(extra.iter().map(|s| s.to_string()));
    flags
}

fn run_chromium(page: &str, script: &str, flags: &[String]) -> serde_json::Value {
    assert!(
        Path::new(CHROMIUM).exists(),
        "headless Chromium is required for the player tests: apt-get install -y chromium (.ci/run does)"
    );
    let dir = Scratch::new("player");
    let file = dir.file("script.js", script.as_bytes());
    let driver = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/browser/cdp.mjs");
    let out = Command::new("node")
        .arg(driver)
        .arg(CHROMIUM)
        .arg(page)
        .arg(&file)
        .args(flags)
        .env("CDP_TIMEOUT_MS", "150000")
        .output()
        .unwrap();
    assert!(out.status.success(), "the DevTools driver failed:\n{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&out.stdout)))
}

fn get(base: &str, path: &str) -> Vec<u8> {
    let out = Command::new("curl").args(["-sS", "--fail"]).arg(format!("{base}{path}")).output().unwrap();
    assert!(out.status.success(), "{path}: {}", String::from_utf8_lossy(&out.stderr));
    out.stdout
}

fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes).iter().map(|b| format!("{b:02x}")).collect()
}

/// The value of the first `name="..."` at or after `from` in `text`, and where it ends.
fn attribute<'a>(text: &'a str, from: usize, name: &str) -> Option<(&'a str, usize)> {
    let needle = format!(" {name}=\"");
    let start = from + text[from..].find(&needle)? + needle.len();
    let end = start + text[start..].find('"')?;
    Some((&text[start..end], end))
}

/// A LOD's geometry as the page hashes it: per IndexedFaceSet, in document order, its
/// `coordIndex`, a newline, its Coordinate's `point`, a newline. Also the count of indices
/// and of points, for comparison with X3DOM's nodes.
#[derive(Debug)]
struct Geometry {
    sha256: String,
    per_node: Vec<(usize, usize)>,
}

fn geometry(x3d: &[u8]) -> Geometry {
    let text = std::str::from_utf8(x3d).unwrap();
    let mut hashed = String::new();
    let mut per_node = Vec::new();
    let mut at = 0;
    while let Some(found) = text[at..].find("<IndexedFaceSet") {
        let (index, end) = attribute(text, at + found, "coordIndex").expect("coordIndex");
        let (point, end) = attribute(text, end, "point").expect("point");
        hashed.push_str(&format!("{index}\n{point}\n"));
        per_node.push((index.split_whitespace().count(), point.split_whitespace().count() / 3));
        at = end;
    }
    assert!(!per_node.is_empty(), "no IndexedFaceSet in the LOD");
    Geometry { sha256: sha256_hex(hashed.as_bytes()), per_node }
}

/// The model's representations, lowest first, from the server's /models listing.
fn representations(base: &str, model: &str) -> Vec<String> {
    let list: serde_json::Value = serde_json::from_slice(&get(base, "/models")).unwrap();
    let entry = list.as_array().unwrap().iter().find(|m| m["id"] == model).unwrap();
    let mut reps: Vec<(u64, String)> = entry["representations"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| (r["bandwidth"].as_u64().unwrap(), r["id"].as_str().unwrap().to_owned()))
        .collect();
    reps.sort();
    reps.into_iter().map(|(_, id)| id).collect()
}

/// The wire headers of the last GET response for `path`, names lower-cased.
fn wire_response(report: &serde_json::Value, path: &str) -> serde_json::Map<String, serde_json::Value> {
    let response = report["responses"]
        .as_array()
        .unwrap()
        .iter()
        .rev()
        .find(|r| r["url"].as_str().unwrap().ends_with(path) && r["method"] == "GET" && r["headers"].is_object())
        .unwrap_or_else(|| panic!("no GET response for {path}"));
    let mut headers: serde_json::Map<_, _> =
        response["headers"].as_object().unwrap().iter().map(|(k, v)| (k.to_ascii_lowercase(), v.clone())).collect();
    headers.insert(":status".into(), response["status"].clone());
    headers
}

/// `bytes=` of the server's last log line for `GET path` answered with `status` and
/// `marker` (`content-encoding=dcz`, `im=vcdiff, gzip`, ...).
fn logged_bytes(server: &Server, path: &str, status: u16, marker: &str) -> Option<u64> {
    let needle = format!("GET {path} {status} bytes=");
    // The log line is written after the response and read by another thread: on a loaded
    // machine it can lag the page by a while, so wait for it (up to 5 s) rather than guess.
    for _ in 0..100 {
        {
            let log = server.log.lock().unwrap();
            if let Some(line) = log.iter().rev().find(|l| l.contains(&needle) && l.contains(marker)) {
                let rest = &line[line.find(&needle)? + needle.len()..];
                return rest.split_whitespace().next()?.parse().ok();
            }
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    None
}

fn screenshot_dir() -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("player-screenshots");
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The page script that walks a model from its lowest LOD to its highest, reporting each
/// step with the page's geometry hash; screenshots at the lowest and the highest LOD.
fn walk_script(low_png: &Path, high_png: &Path) -> String {
    format!(
        r#"(async () => {{
  const model = await window.viewer.ready;
  const out = {{ start: model.currentLOD && model.currentLOD.id, steps: [] }};
  out.startHash = await model.geometryHash();
  out.startRenderer = window.viewer.player.adapter.inspect(model.element);
  // X3DOM draws its download spinner for a second after an Inline arrives.
  await new Promise((r) => setTimeout(r, 1500));
  await cdpScreenshot({low});
  const progress = [];
  model.addEventListener("progress", (e) => progress.push(e.detail.phase));
  for (const r of model.representations.slice(1)) {{
    const report = await model.changeLOD(r.id);
    out.steps.push({{ ...report, hash: await model.geometryHash(), current: model.currentLOD.id }});
  }}
  out.phases = [...new Set(progress)];
  await new Promise((r) => setTimeout(r, 300));
  await cdpScreenshot({high});
  out.readout = document.getElementById("total-moved").textContent;
  return out;
}})()"#,
        low = serde_json::to_string(&low_png.display().to_string()).unwrap(),
        high = serde_json::to_string(&high_png.display().to_string()).unwrap(),
    )
}

/// Checks every step of a walk against the server; returns the steps.
fn check_walk(server: &Server, model: &str, report: &serde_json::Value) -> Vec<serde_json::Value> {
    let result = &report["result"];
    let reps = representations(&server.base, model);
    assert_eq!(result["start"].as_str(), Some(reps[0].as_str()), "the viewer starts at the lowest LOD: {result}");
    let lowest = geometry(&get(&server.base, &format!("/models/{model}/lod/{}", reps[0])));
    assert_eq!(result["startHash"].as_str(), Some(lowest.sha256.as_str()), "the page holds the lowest LOD");
    let steps = result["steps"].as_array().unwrap().clone();
    assert_eq!(steps.len(), reps.len() - 1, "{result}");
    for (step, rep) in steps.iter().zip(&reps[1..]) {
        let path = format!("/models/{model}/lod/{rep}");
        let served = get(&server.base, &path);
        let expected = geometry(&served);
        assert_eq!(step["to"].as_str(), Some(rep.as_str()));
        assert_eq!(step["current"].as_str(), Some(rep.as_str()), "currentLOD follows");
        assert_eq!(step["hash"].as_str(), Some(expected.sha256.as_str()), "the page's geometry is {rep}: {step}");
        assert_eq!(step["fullBytes"].as_u64(), Some(served.len() as u64), "{step}");
        // X3DOM's own nodes took it too, not just the DOM attributes.
        let renderer = step["renderer"].as_array().unwrap();
        assert_eq!(renderer.len(), expected.per_node.len());
        for (node, (indices, points)) in renderer.iter().zip(&expected.per_node) {
            assert_eq!(node["indices"].as_u64(), Some(*indices as u64), "{rep}: {node}");
            assert_eq!(node["points"].as_u64(), Some(*points as u64), "{rep}: {node}");
        }
        // The bytes the player says moved are what Chromium saw and what the server sent.
        let wire = wire_response(report, &path);
        let length: u64 = wire["content-length"].as_str().unwrap().parse().unwrap();
        assert_eq!(step["bytes"].as_u64(), Some(length), "{rep}: reported vs on the wire: {step}");
        let status = wire[":status"].as_u64().unwrap() as u16;
        assert_eq!(step["status"].as_u64(), Some(status as u64));
        let marker = match wire.get("content-encoding").and_then(|v| v.as_str()) {
            Some(coding) => format!("content-encoding={coding} "),
            None => format!("im={} ", wire.get("im").and_then(|v| v.as_str()).unwrap_or("-")),
        };
        let logged = logged_bytes(server, &path, status, &marker);
        assert_eq!(logged, Some(length), "{rep}: reported vs the server's log ({marker})");
    }
    steps
}

fn check_png(path: &Path) -> Vec<u8> {
    let png = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(png.starts_with(b"\x89PNG\r\n\x1a\n"), "{} is not a PNG", path.display());
    assert!(png.len() > 10_000, "{} is too small to show the viewer", path.display());
    png
}

#[test]
fn the_viewer_walks_up_every_lod_with_dictionaries_and_the_page_holds_each_one() {
    let server = suzanne();
    let dir = screenshot_dir();
    let (low, high) = (dir.join("suzanne-lod030.png"), dir.join("suzanne-lod100.png"));
    let report =
        run_chromium(&format!("{}/models/suzanne/viewer", server.base), &walk_script(&low, &high), &flags(&[]));
    let steps = check_walk(&server, "suzanne", &report);
    for step in &steps {
        assert_eq!(step["transport"], "dictionary", "{step}");
        let coding = step["encoding"].as_str().unwrap();
        assert!(coding == "dcz" || coding == "dcb", "{step}");
        let wire = wire_response(&report, &format!("/models/suzanne/lod/{}", step["to"].as_str().unwrap()));
        assert_eq!(wire["content-encoding"].as_str(), Some(coding));
        assert!(step["bytes"].as_u64().unwrap() * 3 < step["fullBytes"].as_u64().unwrap(), "{step}");
    }
    let phases: Vec<&str> = report["result"]["phases"].as_array().unwrap().iter().filter_map(|p| p.as_str()).collect();
    for phase in ["locate", "request", "transfer", "decode", "apply"] {
        assert!(phases.contains(&phase), "progress events: {phases:?}");
    }
    assert!(report["result"]["readout"].as_str().unwrap().ends_with(" B"), "{}", report["result"]["readout"]);
    assert_ne!(check_png(&low), check_png(&high), "the two LODs look alike");
    println!("screenshots: {} and {}", low.display(), high.display());
}

#[test]
fn with_dictionaries_off_the_player_uses_rfc3229_deltas() {
    let server = start(&[("suzanne", shared_models().join("suzanne/dlod"))], &["--dictionaries", "off"]);
    let dir = screenshot_dir();
    let (low, high) = (dir.join("suzanne-delta-lod030.png"), dir.join("suzanne-delta-lod100.png"));
    let report =
        run_chromium(&format!("{}/models/suzanne/viewer", server.base), &walk_script(&low, &high), &flags(&[]));
    for step in check_walk(&server, "suzanne", &report) {
        assert_eq!(step["transport"], "delta", "{step}");
        assert_eq!(step["status"], 226, "{step}");
        assert_eq!(step["encoding"], "vcdiff, gzip", "{step}");
        let wire = wire_response(&report, &format!("/models/suzanne/lod/{}", step["to"].as_str().unwrap()));
        assert_eq!(wire["im"].as_str(), Some("vcdiff, gzip"));
    }
    // What the page sent for the second step: the delta request, naming the LOD it held.
    let sent = report["requests"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["url"].as_str().unwrap().ends_with("/lod/lod060"))
        .unwrap()["headers"]
        .as_object()
        .unwrap()
        .iter()
        .map(|(k, v)| (k.to_ascii_lowercase(), v.as_str().unwrap_or_default().to_owned()))
        .collect::<std::collections::HashMap<_, _>>();
    assert_eq!(sent["a-im"], "vcdiff, gzip");
    let lod040 = get(&server.base, "/models/suzanne/lod/lod040");
    assert_eq!(sent["if-none-match"], tower_delta::store::StrongTag::of(&lod040).header_value());
    check_png(&high);
}

#[test]
fn on_plain_http_to_a_host_name_the_player_falls_back_to_rfc3229() {
    // Not a secure context: browsers use no dictionaries there, and SubtleCrypto is missing
    // (the player's own SHA-256 checks the ETags instead).
    let server = suzanne();
    let port = server.base.rsplit(':').next().unwrap().to_owned();
    let page = format!("http://tower-delta.test:{port}/models/suzanne/viewer");
    let dir = screenshot_dir();
    let script = walk_script(&dir.join("suzanne-hostname-low.png"), &dir.join("suzanne-hostname-high.png"));
    let report = run_chromium(&page, &script, &flags(&["--host-resolver-rules=MAP tower-delta.test 127.0.0.1"]));
    for step in check_walk(&server, "suzanne", &report) {
        assert_eq!(step["transport"], "delta", "{step}");
        assert!(step["why"].as_str().unwrap().contains("not a secure context"), "{step}");
    }
}

/// Replaces `window.fetch` so that every 226 arrives broken by `how`: "truncate" cuts the gzip
/// stream short; "flip" changes one byte of the VCDIFF delta inside an intact gzip layer.
const CORRUPT: &str = r#"
const corrupt = (how) => {
  const real = window.__realFetch || (window.__realFetch = window.fetch);
  window.fetch = async (...args) => {
    const res = await real(...args);
    if (res.status !== 226) return res;
    let body = new Uint8Array(await res.arrayBuffer());
    if (how === "truncate") body = body.slice(0, body.length - 9);
    else {
      const plain = new Uint8Array(await new Response(new Blob([body]).stream().pipeThrough(new DecompressionStream("gzip"))).arrayBuffer());
      plain[plain.length - 2] ^= 0x5a;
      body = new Uint8Array(await new Response(new Blob([plain]).stream().pipeThrough(new CompressionStream("gzip"))).arrayBuffer());
    }
    return new Response(body, { status: 226, statusText: "IM Used", headers: res.headers });
  };
};
const heal = () => { if (window.__realFetch) window.fetch = window.__realFetch; };
"#;

#[test]
fn a_delta_that_fails_to_apply_is_reported_and_leaves_the_scene_intact() {
    let server = start(&[("suzanne", shared_models().join("suzanne/dlod"))], &["--dictionaries", "off"]);
    let script = format!(
        r#"(async () => {{
  {CORRUPT}
  const model = await window.viewer.ready;
  await model.changeLOD("lod040");
  const out = {{ attempts: [] }};
  // Deltas only: with the plain file allowed, a broken delta costs one plain request (below).
  const transports = model.transports;
  model.transports = ["delta"];
  for (const how of ["truncate", "flip"]) {{
    const before = await model.geometryHash();
    const renderer = JSON.stringify(window.viewer.player.adapter.inspect(model.element));
    corrupt(how);
    let observed = null, thrown = null, event = null;
    model.addEventListener("error", (e) => (event = e.detail.reason), {{ once: true }});
    try {{ await model.changeLOD("lod060", {{ error: (reason) => (observed = reason) }}); }} catch (e) {{ thrown = e.message; }}
    heal();
    out.attempts.push({{
      how, observed, thrown, event,
      current: model.currentLOD.id,
      intact: before === (await model.geometryHash()),
      rendererIntact: renderer === JSON.stringify(window.viewer.player.adapter.inspect(model.element)),
    }});
  }}
  // And the next step, with nothing broken, works.
  const after = await model.changeLOD("lod060");
  out.after = {{ transport: after.transport, hash: await model.geometryHash() }};
  // With the plain file allowed, a broken delta is reported in `why` and the plain file used.
  model.transports = transports;
  corrupt("flip");
  const fallback = await model.changeLOD("lod070");
  heal();
  out.fallback = {{ transport: fallback.transport, why: fallback.why, hash: await model.geometryHash() }};
  return out;
}})()"#
    );
    let report = run_chromium(&format!("{}/models/suzanne/viewer", server.base), &script, &flags(&[]));
    let result = &report["result"];
    for attempt in result["attempts"].as_array().unwrap() {
        let reason = attempt["observed"].as_str().unwrap_or_else(|| panic!("no error reported: {attempt}"));
        assert!(reason.starts_with("delta:") || reason.contains("ETag"), "{attempt}");
        assert_eq!(attempt["thrown"].as_str(), Some(reason), "the promise rejects with the reason");
        assert_eq!(attempt["event"].as_str(), Some(reason), "the error event carries it");
        assert_eq!(attempt["current"], "lod040", "{attempt}");
        assert_eq!(attempt["intact"], true, "the scene's geometry is untouched: {attempt}");
        assert_eq!(attempt["rendererIntact"], true, "X3DOM's nodes are untouched: {attempt}");
        println!("{}: {reason}", attempt["how"]);
    }
    let lod060 = geometry(&get(&server.base, "/models/suzanne/lod/lod060"));
    assert_eq!(result["after"]["transport"], "delta");
    assert_eq!(result["after"]["hash"].as_str(), Some(lod060.sha256.as_str()));
    let lod070 = geometry(&get(&server.base, "/models/suzanne/lod/lod070"));
    assert_eq!(result["fallback"]["transport"], "identity", "{result}");
    assert!(result["fallback"]["why"].as_str().unwrap().contains("the 226 could not be applied"), "{result}");
    assert_eq!(result["fallback"]["hash"].as_str(), Some(lod070.sha256.as_str()), "{result}");
}

#[test]
fn a_continuous_model_walks_its_listed_ratios_and_the_automatic_policy_refines_it() {
    let server = start(&[("monkey", shared_models().join("suzanne/subdiv1.obj"))], &["--ratios", "0.25,0.5,1.0"]);
    let script = r#"(async () => {
  const model = await window.viewer.ready;
  const start = model.currentLOD.id;
  const top = model.representations[model.representations.length - 1].id;
  const stop = model.auto({ interval: 100 });
  // A bound for a loaded machine, not a speed expectation: each step waits for the last.
  const deadline = performance.now() + 60000;
  while (model.currentLOD.id !== top && performance.now() < deadline) await new Promise((r) => setTimeout(r, 100));
  stop();
  const reached = model.currentLOD.id;
  const hash = await model.geometryHash();
  const steps = model.history.map((h) => [h.to, h.transport, h.error || null]);
  // Calls made together run one after the other, in call order; a number is a qualityRanking.
  const lowest = model.representations[0].id;
  const [down, best] = await Promise.all([model.changeLOD(lowest), model.changeLOD(1)]);
  const queued = [down.from, down.to, best.from, best.to, model.currentLOD.id];
  // A cut not listed in the MPD: the LODs' match pattern covers it, so the browser offers a
  // dictionary for it too.
  const cut = await model.changeLOD({ url: "/models/monkey/lod?faces=0.4" });
  const cutHash = await model.geometryHash();
  // From a cut, a step goes to the listed LOD next to it, and the automatic policy, which
  // refines along the listed ones, stops and says why.
  const upFromCut = await model.step(1);
  await model.changeLOD({ url: "/models/monkey/lod?faces=0.4" });
  const downFromCut = await model.step(-1);
  await model.changeLOD({ url: "/models/monkey/lod?faces=0.4" });
  const stopped = await new Promise((resolve) => {
    model.addEventListener("autostop", (e) => resolve(e.detail.reason), { once: true });
    model.auto({ interval: 100 });
  });
  return {
    start, top, reached, hash, steps, queued,
    cut: { transport: cut.transport, hash: cutHash },
    fromCut: [upFromCut.to, downFromCut.to, stopped],
  };
})()"#;
    let report = run_chromium(&format!("{}/models/monkey/viewer", server.base), script, &flags(&[]));
    let result = &report["result"];
    let reps = representations(&server.base, "monkey");
    assert_eq!(result["start"].as_str(), Some(reps[0].as_str()));
    assert_eq!(result["reached"].as_str(), Some(reps[reps.len() - 1].as_str()), "{result}");
    let top = geometry(&get(&server.base, &format!("/models/monkey/lod/{}", reps[reps.len() - 1])));
    assert_eq!(result["hash"].as_str(), Some(top.sha256.as_str()));
    for step in result["steps"].as_array().unwrap() {
        assert_eq!(step[1], "dictionary", "{step}");
    }
    let (low, high) = (reps[0].as_str(), reps[reps.len() - 1].as_str());
    assert_eq!(result["queued"], serde_json::json!([high, low, low, high, high]), "{result}");
    let cut = geometry(&get(&server.base, "/models/monkey/lod?faces=0.4"));
    assert_eq!(result["cut"]["hash"].as_str(), Some(cut.sha256.as_str()), "{result}");
    assert_eq!(result["cut"]["transport"], "dictionary", "{result}");
    let wire = wire_response(&report, "/models/monkey/lod?faces=0.4");
    assert!(matches!(wire["content-encoding"].as_str(), Some("dcb" | "dcz")), "{wire:?}");
    let from_cut = result["fromCut"].as_array().unwrap();
    assert_eq!(from_cut[0].as_str(), Some(reps[1].as_str()), "one step up from 0.4 is 0.5: {result}");
    assert_eq!(from_cut[1].as_str(), Some(reps[0].as_str()), "one step down is 0.25: {result}");
    assert!(from_cut[2].as_str().unwrap().contains("does not list"), "{result}");
}

/// Cuts made on request are no delta bases on the server (it keeps the listed LODs as its
/// bases), so from a cut the player offers the last listed LOD it holds as well: a step from
/// one cut to another is a delta against that one.
#[test]
fn from_a_cut_the_next_cut_comes_as_a_delta_against_the_listed_lod_held() {
    let server = start(
        &[("monkey", shared_models().join("suzanne/subdiv1.obj"))],
        &["--ratios", "0.25,0.5,1.0", "--dictionaries", "off"],
    );
    let script = r#"(async () => {
  const model = await window.viewer.ready;
  const first = await model.changeLOD({ url: "/models/monkey/lod?faces=0.4" });
  const second = await model.changeLOD({ url: "/models/monkey/lod?faces=0.45" });
  const hash = await model.geometryHash();
  // A slider's positions given faster than steps run: only the last one is fetched.
  const before = model.history.length;
  const followed = await Promise.all([0.3, 0.35, 0.5].map((r) => model.follow({ url: `/models/monkey/lod?faces=${r}` })));
  // The MPD parser: prefixed elements, spaces around keys, a Representation without a file.
  const { parseMpd } = await import("/player/player.js");
  const prefixed = `<?xml version="1.0"?>
<d:MPD xmlns:d="urn:mpeg:dash:schema:mpd:2011"><d:Period><d:AdaptationSet>
  <d:Representation id="a" bandwidth="10"><d:BaseURL>lod/a</d:BaseURL>
    <d:SupplementalProperty schemeIdUri="urn:tower-delta:lod:2026" value=" faces=12, vertices = 8"/></d:Representation>
  <d:Representation id="nofile" bandwidth="20"/>
</d:AdaptationSet></d:Period></d:MPD>`;
  const parsed = parseMpd(prefixed, "http://example.test/models/x/manifest.mpd");
  return {
    first: first.transport, second: second.transport, why: second.why, hash,
    followed: followed.map((r) => (r ? r.to : null)), steps: model.history.length - before,
    parsed: parsed.map((r) => [r.id, r.url, r.faces, r.vertices]),
  };
})()"#;
    let report = run_chromium(&format!("{}/models/monkey/viewer", server.base), script, &flags(&[]));
    let result = &report["result"];
    assert_eq!(result["first"], "delta", "{result}");
    assert_eq!(result["second"], "delta", "{result}");
    assert!(result["why"].as_str().unwrap().contains("against the listed LOD"), "{result}");
    let cut = geometry(&get(&server.base, "/models/monkey/lod?faces=0.45"));
    assert_eq!(result["hash"].as_str(), Some(cut.sha256.as_str()), "{result}");
    let followed = result["followed"].as_array().unwrap();
    assert_eq!((&followed[0], &followed[1]), (&serde_json::Value::Null, &serde_json::Value::Null), "{result}");
    assert!(followed[2].as_str().unwrap().ends_with("faces=0.5"), "{result}");
    assert_eq!(result["steps"], 1, "{result}");
    assert_eq!(
        result["parsed"],
        serde_json::json!([["a", "http://example.test/models/x/lod/a", 12, 8]]),
        "prefixed MPD elements are read, keys trimmed, a Representation without a file left out"
    );
}

/// The LOD the page was loaded with cannot be fetched again (a model replaced, a network
/// error): the step gets the plain file instead of failing, and says why.
#[test]
fn without_its_delta_base_the_player_falls_back_to_the_plain_file() {
    let server = start(&[("suzanne", shared_models().join("suzanne/dlod"))], &["--dictionaries", "off"]);
    let script = r#"(async () => {
  const model = await window.viewer.ready;
  const held = model.currentLOD.url;
  const real = window.fetch;
  window.fetch = async (url, init) => {
    if (String(url) === held) throw new TypeError("Failed to fetch");
    return real(url, init);
  };
  const report = await model.changeLOD("lod060");
  window.fetch = real;
  return { transport: report.transport, why: report.why, hash: await model.geometryHash(), current: model.currentLOD.id };
})()"#;
    let report = run_chromium(&format!("{}/models/suzanne/viewer", server.base), script, &flags(&[]));
    let result = &report["result"];
    assert_eq!(result["current"], "lod060", "{result}");
    assert_eq!(result["transport"], "identity", "{result}");
    assert!(result["why"].as_str().unwrap().contains("no delta base"), "{result}");
    let lod060 = geometry(&get(&server.base, "/models/suzanne/lod/lod060"));
    assert_eq!(result["hash"].as_str(), Some(lod060.sha256.as_str()));
}

/// Status, header block (as sent) and body of a curl request with `headers`.
fn curl(base: &str, path: &str, headers: &[&str]) -> (u16, String, Vec<u8>) {
    let dir = Scratch::new("player-curl");
    let head = dir.file("head", b"");
    let mut command = Command::new("curl");
    command.args(["-sS", "-D"]).arg(&head);
    for h in headers {
        command.args(["-H", h]);
    }
    let out = command.arg(format!("{base}{path}")).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let head = std::fs::read_to_string(&head).unwrap();
    let status = head.split_whitespace().nth(1).unwrap().parse().unwrap();
    (status, head, out.stdout)
}

#[test]
fn the_player_routes_serve_modules_x3dom_and_viewers() {
    let server = suzanne();
    let (status, head, body) = curl(&server.base, "/player/player.js", &[]);
    assert_eq!(status, 200);
    assert!(head.to_ascii_lowercase().contains("content-type: text/javascript"), "{head}");
    assert!(String::from_utf8_lossy(&body).contains("export class Player"));
    let etag = head.lines().find_map(|l| l.strip_prefix("etag: ")).expect("an ETag").trim().to_owned();
    let (status, _, body) = curl(&server.base, "/player/player.js", &[&format!("If-None-Match: {etag}")]);
    assert_eq!((status, body.len()), (304, 0));
    // X3DOM, from npm at build time: gzip-coded for a client that accepts it.
    let (status, head, gz) = curl(&server.base, "/player/x3dom/x3dom.js", &["Accept-Encoding: gzip"]);
    assert_eq!(status, 200, "X3DOM is built in (build.rs runs npm ci)");
    assert!(head.to_ascii_lowercase().contains("content-encoding: gzip"), "{head}");
    let mut js = String::new();
    std::io::Read::read_to_string(&mut flate2::read::GzDecoder::new(&gz[..]), &mut js).unwrap();
    assert!(js.contains("X3DOM 1.8.3"), "the locked version");
    // The gzip copy is another representation: the weak form of the identity copy's tag, which
    // still revalidates it.
    let gz_tag = head.lines().find_map(|l| l.strip_prefix("etag: ")).expect("an ETag").trim().to_owned();
    let (_, plain_head, _) = curl(&server.base, "/player/x3dom/x3dom.js", &[]);
    let plain_tag = plain_head.lines().find_map(|l| l.strip_prefix("etag: ")).expect("an ETag").trim().to_owned();
    assert_eq!(gz_tag, format!("W/{plain_tag}"));
    let revalidated =
        curl(&server.base, "/player/x3dom/x3dom.js", &["Accept-Encoding: gzip", &format!("If-None-Match: {gz_tag}")]);
    assert_eq!(revalidated.0, 304);
    let (status, _, body) = curl(&server.base, "/models/suzanne/viewer", &[]);
    assert_eq!(status, 200);
    let page = String::from_utf8(body).unwrap();
    assert!(page.contains("/player/x3dom/x3dom.js") && page.contains("/player/viewer.js"));
    assert!(page.contains("url=\"/models/suzanne/lod/lod030\""), "the embedding snippet names the lowest LOD");
    assert!(!page.contains("X3DOM is missing"));
    assert_eq!(curl(&server.base, "/models/nothing/viewer", &[]).0, 404);
    assert_eq!(curl(&server.base, "/player/nothing.js", &[]).0, 404);
    let (status, _, body) = curl(&server.base, "/player/", &[]);
    assert_eq!(status, 200);
    assert!(String::from_utf8_lossy(&body).contains("/models/suzanne/viewer"));
}

/// The page's VCDIFF decoder and SHA-256 (web/player/), run by Node outside any browser:
/// deltas from our encoder in both dialects the player may meet (plain and xdelta3's
/// checksum), small windows (source and target segments), every LOD step of the shared models
/// both ways; each decoded byte for byte. Truncated and flipped deltas must fail, never decode
/// to something else. The JS SHA-256 (used where SubtleCrypto is missing) matches sha2.
#[test]
fn the_page_vcdiff_decoder_and_sha256_agree_with_the_crate() {
    use tower_delta::vcdiff::{Encoder, Format};
    let dir = Scratch::new("player-vcdiff");
    let mut cases = Vec::new();
    let mut add = |name: String, source: &[u8], target: &[u8], encoder: &Encoder| {
        let delta = encoder.encode(source, target);
        let s = dir.file(&format!("{name}.source"), source);
        let d = dir.file(&format!("{name}.delta"), &delta);
        let t = dir.file(&format!("{name}.target"), target);
        cases.push(serde_json::json!([name, s, d, t]));
    };
    for model in ["suzanne", "bunny"] {
        let lods: Vec<Vec<u8>> = ["lod030", "lod060", "lod100"]
            .iter()
            .map(|l| std::fs::read(shared_models().join(format!("{model}/dlod/{l}.x3d"))).unwrap())
            .collect();
        for (i, pair) in lods.windows(2).enumerate() {
            add(format!("{model}-{i}-up"), &pair[0], &pair[1], &Encoder::new().level(3));
            add(format!("{model}-{i}-down"), &pair[1], &pair[0], &Encoder::new().format(Format::Xdelta3Checksum));
        }
        add(format!("{model}-windows"), &lods[0], &lods[2], &Encoder::new().window_size(1 << 14));
    }
    let runs: Vec<u8> = (0..200_000u32).map(|i| (i / 1000) as u8).collect();
    add("runs-from-nothing".into(), b"", &runs, &Encoder::new());
    add("empty".into(), b"abc", b"", &Encoder::new());
    let list = dir.file("cases.json", serde_json::to_string(&cases).unwrap().as_bytes());
    let web = Path::new(env!("CARGO_MANIFEST_DIR")).join("web/player");
    let script = format!(
        r#"
import {{ readFileSync }} from "node:fs";
import {{ decodeVcdiff, VcdiffError }} from "{vcdiff}";
import {{ sha256Fallback, hex }} from "{geometry}";
import {{ inflate }} from "{player}";
import {{ gzipSync }} from "node:zlib";
const out = {{ decoded: [], failures: [], hashes: [], capped: [] }};
for (const [name, s, d, t] of JSON.parse(readFileSync("{list}", "utf8"))) {{
  const source = new Uint8Array(readFileSync(s)), delta = new Uint8Array(readFileSync(d)), target = readFileSync(t);
  const got = decodeVcdiff(source, delta);
  out.decoded.push([name, Buffer.from(got).equals(target)]);
  // A cap below the target's size refuses it before the window is allocated.
  if (target.length > 1000) {{
    try {{ decodeVcdiff(source, delta, 1000); out.capped.push([name, "decoded"]); }}
    catch (e) {{ out.capped.push([name, e instanceof VcdiffError && /larger than/.test(e.message) ? "refused" : String(e)]); }}
  }}
  for (const cut of [1, 7, Math.floor(delta.length / 2)]) {{
    if (cut >= delta.length) continue;
    try {{ const x = decodeVcdiff(source, delta.subarray(0, delta.length - cut)); out.failures.push([name, "truncated", Buffer.from(x).equals(target) ? "same" : "different"]); }}
    catch (e) {{ out.failures.push([name, "truncated", e instanceof VcdiffError ? "VcdiffError" : String(e)]); }}
  }}
  const flipped = delta.slice(); flipped[Math.floor(flipped.length * 0.6)] ^= 0xff;
  try {{ const x = decodeVcdiff(source, flipped); out.failures.push([name, "flipped", Buffer.from(x).equals(target) ? "same" : "different"]); }}
  catch (e) {{ out.failures.push([name, "flipped", e instanceof VcdiffError ? "VcdiffError" : String(e)]); }}
}}
// Windows copying from earlier output (VCD_TARGET), built by hand: our encoder writes none.
const hello = [...new TextEncoder().encode("hello world")];
const targetWindows = new Uint8Array([0xd6, 0xc3, 0xc4, 0, 0,
  0x00, 17, 11, 0, 11, 1, 0, ...hello, 12,
  0x02, 11, 0, 7, 11, 0, 0, 1, 1, 27, 0,
  0x02, 5, 6, 7, 5, 0, 0, 1, 1, 21, 0]);
out.targetWindows = new TextDecoder().decode(decodeVcdiff(new Uint8Array(0), targetWindows));
const outside = targetWindows.slice(); outside[26] = 20;
try {{ decodeVcdiff(new Uint8Array(0), outside); out.outside = "decoded"; }} catch (e) {{ out.outside = e.message; }}
const interleaved = new Uint8Array([0xd6, 0xc3, 0xc4, 0x53, 0]);
try {{ decodeVcdiff(new Uint8Array(0), interleaved); out.interleaved = "decoded"; }} catch (e) {{ out.interleaved = e.message; }}
// A 226's gzip layer: a megabyte of zeros from a kilobyte, refused past the bound.
const bomb = new Uint8Array(gzipSync(new Uint8Array(1 << 20)));
out.inflated = (await inflate(bomb, "gzip", 2 << 20)).length;
try {{ await inflate(bomb, "gzip", 100000); out.bomb = "inflated"; }} catch (e) {{ out.bomb = e.message; }}
for (const n of [0, 1, 55, 56, 63, 64, 65, 1000, 1 << 20]) {{
  const bytes = new Uint8Array(n).map((_, i) => (i * 31 + 7) & 0xff);
  out.hashes.push([n, hex(sha256Fallback(bytes))]);
}}
console.log(JSON.stringify(out));
"#,
        vcdiff = web.join("vcdiff.js").display(),
        geometry = web.join("geometry.js").display(),
        player = web.join("player.js").display(),
        list = list.display(),
    );
    let file = dir.file("check.mjs", script.as_bytes());
    let out = Command::new("node").arg(&file).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let result: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for case in result["decoded"].as_array().unwrap() {
        assert_eq!(case[1], true, "decoded wrongly: {case}");
    }
    assert_eq!(result["targetWindows"], "hello worldhello worldworld");
    assert_eq!(result["inflated"], 1 << 20);
    assert!(result["bomb"].as_str().unwrap().contains("inflates past 100000"), "{}", result["bomb"]);
    assert!(result["outside"].as_str().unwrap().contains("target segment outside"), "{}", result["outside"]);
    assert!(result["interleaved"].as_str().unwrap().contains("not supported"), "{}", result["interleaved"]);
    let capped = result["capped"].as_array().unwrap();
    assert!(capped.iter().any(|c| c[0] == "runs-from-nothing"), "{capped:?}");
    for case in capped {
        assert_eq!(case[1], "refused", "an output cap was not kept: {case}");
    }
    for failure in result["failures"].as_array().unwrap() {
        // A flipped byte inside the data section can decode to other bytes of the right
        // length: the player's ETag check catches those (tested in the browser above). A cut
        // at a window boundary is a valid delta with fewer windows (here: of an empty target).
        let ok = failure[2] == "VcdiffError"
            || failure[2] == "same"
            || (failure[1] == "flipped" && failure[2] == "different");
        assert!(ok, "a broken delta was not refused: {failure}");
    }
    for hash in result["hashes"].as_array().unwrap() {
        let n = hash[0].as_u64().unwrap() as usize;
        let bytes: Vec<u8> = (0..n).map(|i| ((i * 31 + 7) & 0xff) as u8).collect();
        assert_eq!(hash[1].as_str(), Some(sha256_hex(&bytes).as_str()), "SHA-256 of {n} bytes");
    }
}

/// Two more ways a page holds a model: an Inline without `nameSpaceName` (X3DOM keeps its
/// content out of the page's DOM, so the adapter goes through X3DOM's nodes and `updateField`),
/// and geometry written in the page itself, registered by its Shape's DEF with `current` given.
#[test]
fn the_player_swaps_geometry_x3dom_keeps_outside_the_dom_and_in_a_shape_of_the_page() {
    let server = suzanne();
    let lod030 = String::from_utf8(get(&server.base, "/models/suzanne/lod/lod030")).unwrap();
    let ifs_start = lod030.find("<IndexedFaceSet").unwrap();
    let ifs_end = lod030.find("</IndexedFaceSet>").unwrap() + "</IndexedFaceSet>".len();
    let shape = serde_json::to_string(&format!(
        "<Shape DEF=\"written\"><Appearance><Material></Material></Appearance>{}</Shape>",
        &lod030[ifs_start..ifs_end]
    ))
    .unwrap();
    let script = format!(
        r#"(async () => {{
  const viewer = window.viewer;
  await viewer.ready;
  const scene = document.getElementById("scene");
  const plain = document.createElement("inline");
  plain.setAttribute("DEF", "detached");
  plain.setAttribute("url", "/models/suzanne/lod/lod030");
  scene.appendChild(plain);
  // The page's own geometry: parsed as X3D, brought in as HTML elements, as the viewer does.
  const xml = new DOMParser().parseFromString({shape}, "application/xml").documentElement;
  const copy = (n) => {{ const e = document.createElement(n.localName.toLowerCase()); for (const a of n.attributes) e.setAttribute(a.name, a.value); for (const c of n.children) e.appendChild(copy(c)); return e; }};
  scene.appendChild(copy(xml));
  const mpd = "/models/suzanne/manifest.mpd";
  const detached = await viewer.player.register({{ inline: "detached", mpd }});
  const written = await viewer.player.register({{ shape: "written", mpd, current: "lod030" }});
  const out = {{}};
  for (const [name, model] of [["detached", detached], ["written", written]]) {{
    const start = model.currentLOD.id;
    const report = await model.changeLOD("lod100");
    const root = await model.adapter.ready(model.element);
    out[name] = {{ start, transport: report.transport, hash: await model.geometryHash(), renderer: report.renderer,
                   inDom: model.adapter.geometry(root).every((e) => document.contains(e)) }};
  }}
  return out;
}})()"#
    );
    let report = run_chromium(&format!("{}/models/suzanne/viewer", server.base), &script, &flags(&[]));
    let lod100 = geometry(&get(&server.base, "/models/suzanne/lod/lod100"));
    let (indices, points) = lod100.per_node[0];
    for (name, in_dom) in [("detached", false), ("written", true)] {
        let got = &report["result"][name];
        assert_eq!(got["start"], "lod030", "{name}: {got}");
        assert_eq!(got["hash"].as_str(), Some(lod100.sha256.as_str()), "{name}: {got}");
        assert_eq!(got["inDom"], in_dom, "{name}: {got}");
        assert_eq!(got["renderer"][0]["indices"].as_u64(), Some(indices as u64), "{name}: {got}");
        assert_eq!(got["renderer"][0]["points"].as_u64(), Some(points as u64), "{name}: {got}");
        assert_eq!(got["transport"], "dictionary", "{name}: {got}");
    }
}

/// X_ITE's files (npm, pinned in tests/peers), served over loopback HTTP: a page may load a
/// classic script from another origin, so the test page itself stays on serve's origin.
fn serve_x_ite() -> String {
    use std::io::Write;
    let dist = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/peers/node_modules/x_ite/dist");
    assert!(dist.join("x_ite.min.js").is_file(), "X_ITE is required: npm ci --prefix tests/peers (.ci/run does)");
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap();
    std::thread::spawn(move || {
        for stream in listener.incoming() {
            let Ok(mut stream) = stream else { continue };
            let dist = dist.clone();
            std::thread::spawn(move || {
                let mut reader = BufReader::new(stream.try_clone().unwrap());
                let mut line = String::new();
                let _ = reader.read_line(&mut line);
                loop {
                    let mut header = String::new();
                    if reader.read_line(&mut header).map_or(true, |n| n == 0) || header == "\r\n" {
                        break;
                    }
                }
                let path = line.split_whitespace().nth(1).unwrap_or("/").split('?').next().unwrap_or("/");
                let relative = path.trim_start_matches('/');
                let safe = !relative.split('/').any(|c| c == ".." || c.is_empty());
                let body = safe.then(|| std::fs::read(dist.join(relative)).ok()).flatten();
                let kind = if relative.ends_with("js") { "text/javascript" } else { "application/octet-stream" };
                let (status, body) = match body {
                    Some(body) => ("200 OK", body),
                    None => ("404 Not Found", b"not found".to_vec()),
                };
                let head = format!(
                    "HTTP/1.1 {status}\r\nContent-Type: {kind}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
                    body.len()
                );
                let _ = stream.write_all(head.as_bytes());
                let _ = stream.write_all(&body);
            });
        }
    });
    format!("http://{addr}")
}

/// The player with its renderer-neutral DOM adapter (no X3DOM anywhere on the page) driving
/// X_ITE, an X3D browser nobody here wrote whose DOM integration turns attribute changes into
/// scene-graph updates: after changeLOD, X_ITE's own nodes (read through its SAI) hold the new
/// LOD's indices and points, and the page's DOM hashes to the server's LOD.
#[test]
fn the_dom_adapter_drives_x_ite_an_x3d_browser_other_than_x3dom() {
    let x_ite = serve_x_ite();
    let server = suzanne();
    let lod030 = String::from_utf8(get(&server.base, "/models/suzanne/lod/lod030")).unwrap();
    let ifs_start = lod030.find("<IndexedFaceSet").unwrap();
    let ifs_end = lod030.find("</IndexedFaceSet>").unwrap() + "</IndexedFaceSet>".len();
    let scene = serde_json::to_string(&format!(
        "<x3d-canvas id=\"canvas\" style=\"width:640px;height:480px\"><X3D profile=\"Interchange\" version=\"4.0\"><Scene>\
         <Viewpoint position=\"0 0 4\"></Viewpoint><Shape DEF=\"written\"><Appearance><Material></Material></Appearance>{}</Shape>\
         </Scene></X3D></x3d-canvas>",
        &lod030[ifs_start..ifs_end]
    ))
    .unwrap();
    let script = format!(
        r#"(async () => {{
  document.body.innerHTML = {scene};
  await new Promise((loaded, failed) => {{
    const s = document.createElement("script");
    s.src = "{x_ite}/x_ite.min.js";
    s.onload = loaded;
    s.onerror = () => failed(new Error("x_ite.min.js did not load"));
    document.head.appendChild(s);
  }});
  if (window.x3dom) throw new Error("X3DOM is on the page");
  const browser = X3D.getBrowser(document.getElementById("canvas"));
  const node = () => {{ try {{ return browser.currentScene.getNamedNode("written"); }} catch {{ return null; }} }};
  const counts = () => {{ const g = node().geometry; return {{ indices: g.coordIndex.length, points: g.coord.point.length }}; }};
  const wait = async (until, what) => {{
    const deadline = performance.now() + 30000;
    while (!until()) {{
      if (performance.now() > deadline) throw new Error(`X_ITE: ${{what}}`);
      await new Promise((r) => setTimeout(r, 50));
    }}
  }};
  await wait(() => node() && node().geometry, "the scene never held the Shape");
  const before = counts();
  // The page's copy of lod030 came from the server, as a page's geometry does: fetched, the
  // browser keeps it as a dictionary for the model's other LODs.
  await (await fetch("/models/suzanne/lod/lod030")).text();
  const {{ Player }} = await import("/player/player.js");
  const player = new Player();
  const model = await player.register({{ shape: "written", mpd: "/models/suzanne/manifest.mpd", current: "lod030" }});
  const report = await model.changeLOD("lod100");
  // X_ITE's mutation observer applies the change to its nodes asynchronously.
  await wait(() => counts().indices !== before.indices, "its nodes never took the new coordIndex");
  await new Promise((r) => setTimeout(r, 200));
  return {{ adapter: model.adapter.name, transport: report.transport, hash: await model.geometryHash(),
           before, after: counts(), version: browser.getVersion() }};
}})()"#
    );
    let report = run_chromium(&format!("{}/player/", server.base), &script, &flags(&[]));
    let result = &report["result"];
    let (low, high) = (geometry(lod030.as_bytes()), geometry(&get(&server.base, "/models/suzanne/lod/lod100")));
    assert_eq!(result["adapter"], "dom", "{result}");
    assert_eq!(result["version"], "15.0.1", "{result}");
    assert_eq!(result["before"]["indices"].as_u64(), Some(low.per_node[0].0 as u64), "{result}");
    assert_eq!(result["before"]["points"].as_u64(), Some(low.per_node[0].1 as u64), "{result}");
    assert_eq!(result["after"]["indices"].as_u64(), Some(high.per_node[0].0 as u64), "{result}");
    assert_eq!(result["after"]["points"].as_u64(), Some(high.per_node[0].1 as u64), "{result}");
    assert_eq!(result["hash"].as_str(), Some(high.sha256.as_str()), "{result}");
    assert_eq!(result["transport"], "dictionary", "{result}");
}

/// An upload request for `/author/models`: (file name, bandwidth, bytes) per LOD.
fn upload_json(id: &str, lods: &[(&str, Option<u64>, &[u8])]) -> String {
    use base64::Engine;
    let lods: Vec<_> = lods
        .iter()
        .map(|(name, bandwidth, bytes)| {
            serde_json::json!({ "name": name, "bandwidth": bandwidth,
                "data": base64::engine::general_purpose::STANDARD.encode(bytes) })
        })
        .collect();
    serde_json::json!({ "id": id, "title": "Authored", "lods": lods }).to_string()
}

fn post_upload(base: &str, body: &str) -> (u16, serde_json::Value) {
    let dir = Scratch::new("player-upload");
    let file = dir.file("body.json", body.as_bytes());
    let out = Command::new("curl")
        .args(["-sS", "-w", "\n%{http_code}", "-H", "Content-Type: application/json", "--data-binary"])
        .arg(format!("@{}", file.display()))
        .arg(format!("{base}/author/models"))
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    let (body, status) = text.rsplit_once('\n').unwrap();
    (status.parse().unwrap(), serde_json::from_str(body).unwrap_or(serde_json::Value::String(body.to_owned())))
}

fn dlod(model: &str, lod: &str) -> Vec<u8> {
    std::fs::read(shared_models().join(format!("{model}/dlod/{lod}"))).unwrap()
}

/// The discrete authoring flow in the browser: the /author form takes three X3D files and their
/// bandwidths; the MPD lists them with those bandwidths; the directions page's snippet, pasted
/// into a page (an iframe's srcdoc), shows the model and refines it to the best LOD; the model
/// is served again after a restart from the data directory.
#[test]
fn an_author_uploads_discrete_lods_and_the_directions_snippet_plays_the_model() {
    let data = Scratch::new("player-authoring");
    let data_arg = data.0.display().to_string();
    let server = start(&[("suzanne", shared_models().join("suzanne/dlod"))], &["--data", &data_arg]);
    let files: Vec<(String, String)> = ["lod030.x3d", "lod060.x3d", "lod100.x3d"]
        .iter()
        .map(|f| (f.to_string(), String::from_utf8(dlod("suzanne", f)).unwrap()))
        .collect();
    let script = format!(
        r##"(async () => {{
  const files = {files};
  const input = document.getElementById("files");
  const transfer = new DataTransfer();
  for (const [name, text] of files) transfer.items.add(new File([text], name, {{ type: "model/x3d+xml" }}));
  input.files = transfer.files;
  input.dispatchEvent(new Event("change"));
  document.getElementById("id").value = "monkey";
  document.getElementById("title").value = "An authored monkey";
  const bandwidths = {{ "lod030.x3d": 100000, "lod060.x3d": 200000, "lod100.x3d": 300000 }};
  for (const b of document.querySelectorAll("#lods input")) b.value = String(bandwidths[b.dataset.file]);
  const answer = await window.author.submit();
  const shown = document.getElementById("done") ? document.getElementById("done").textContent : null;
  if (!answer.ok) return {{ answer, error: document.getElementById("error") && document.getElementById("error").textContent }};
  // The directions page's snippet, pasted into a page of its own.
  const page = new DOMParser().parseFromString(await (await fetch(answer.directions)).text(), "text/html");
  const snippet = page.getElementById("snippet").textContent;
  const frame = document.createElement("iframe");
  frame.style.width = "700px"; frame.style.height = "520px";
  // What the page showed before the player changed it: the first old value of each geometry
  // attribute, caught by an observer that runs before the snippet (the change can be over
  // before any polling would see the lowest LOD). No attributeFilter: the Inline's elements
  // come from an XML document and keep their names' case.
  const observe = "window.before = {{}}; new MutationObserver((ms) => {{ for (const m of ms) {{ " +
    "const k = m.attributeName.toLowerCase(); if ((k === 'coordindex' || k === 'point') && !(k in window.before)) " +
    "window.before[k] = m.oldValue; }} }}).observe(document, {{ subtree: true, attributes: true, attributeOldValue: true }});";
  frame.srcdoc = "<!DOCTYPE html><html><head><script>" + observe + "</script></head><body>" + snippet + "</body></html>";
  document.body.appendChild(frame);
  const g = await import("/player/geometry.js");
  const hash = async () => {{
    const inline = frame.contentDocument && frame.contentDocument.querySelector("inline");
    const nodes = inline ? g.geometryElements(inline) : [];
    return nodes.length ? g.geometryHash(nodes) : null;
  }};
  const shownFirst = async () => {{
    const before = frame.contentWindow && frame.contentWindow.before;
    if (!before || before.coordindex == null || before.point == null) return null;
    return g.hex(await g.sha256(new TextEncoder().encode(g.geometryText([{{ index: before.coordindex, point: before.point }}]))));
  }};
  let first = null, last = null, same = 0;
  const deadline = performance.now() + 30000;
  while (performance.now() < deadline) {{
    await new Promise((r) => setTimeout(r, 200));
    const h = await hash();
    first = await shownFirst();
    same = h && h === last ? same + 1 : 0;
    last = h;
    if (first && h !== first && same >= 3) break;
  }}
  return {{ answer, shown, first, last, snippet }};
}})()"##,
        files = serde_json::to_string(&files).unwrap()
    );
    let report = run_chromium(&format!("{}/author", server.base), &script, &flags(&[]));
    let result = &report["result"];
    assert_eq!(result["answer"]["ok"], true, "{result}");
    assert!(result["shown"].as_str().unwrap().contains("monkey"), "{result}");
    assert!(result["snippet"].as_str().unwrap().contains(r#"url="/models/monkey/lod/lod030""#), "{result}");
    // The MPD lists every upload with the bandwidth the author gave.
    let mpd = String::from_utf8(get(&server.base, "/models/monkey/manifest.mpd")).unwrap();
    for (id, bandwidth) in [("lod030", 100000), ("lod060", 200000), ("lod100", 300000)] {
        assert!(mpd.contains(&format!(r#"<Representation id="{id}" bandwidth="{bandwidth}""#)), "{mpd}");
    }
    // The pasted snippet showed the lowest LOD, then played the model up to the best one.
    let lowest = geometry(&get(&server.base, "/models/monkey/lod/lod030"));
    let best = geometry(&get(&server.base, "/models/monkey/lod/lod100"));
    assert_eq!(result["first"].as_str(), Some(lowest.sha256.as_str()), "{result}");
    assert_eq!(result["last"].as_str(), Some(best.sha256.as_str()), "{result}");
    // Through the authored model's own dictionary layer.
    let step = logged_bytes(&server, "/models/monkey/lod/lod100", 200, "content-encoding=dc");
    assert!(step.is_some_and(|b| (b as usize) * 3 < get(&server.base, "/models/monkey/lod/lod100").len()), "{step:?}");
    // Stored: the files, lods.toml and the MPD, nothing half-written beside them.
    let stored = data.0.join("models/monkey");
    for file in ["lod030.x3d", "lod060.x3d", "lod100.x3d", "lods.toml", "manifest.mpd"] {
        assert!(stored.join(file).is_file(), "{file} stored");
    }
    assert_eq!(std::fs::read_to_string(stored.join("manifest.mpd")).unwrap(), mpd);
    drop(server);
    let again = start(&[], &["--data", &data_arg]);
    assert_eq!(String::from_utf8(get(&again.base, "/models/monkey/manifest.mpd")).unwrap(), mpd);
    assert_eq!(geometry(&get(&again.base, "/models/monkey/lod/lod100")).sha256, best.sha256);
}

/// Uploads the server refuses, each with a message that says why, leaving nothing behind.
#[test]
fn bad_uploads_are_refused_with_a_reason_and_leave_nothing_in_the_data_directory() {
    let data = Scratch::new("player-refusals");
    let data_arg = data.0.display().to_string();
    let server = start(&[("suzanne", shared_models().join("suzanne/dlod"))], &["--data", &data_arg]);
    let (low, high) = (dlod("suzanne", "lod030.x3d"), dlod("suzanne", "lod100.obj"));
    let no_geometry = br#"<?xml version="1.0"?><X3D><Scene><Transform/></Scene></X3D>"#;
    let cases: Vec<(&str, String, u16, &str)> = vec![
        ("bad XML", upload_json("a", &[("a.x3d", None, b"<X3D><Scene><Shape></X3D>")]), 400, "XML"),
        ("no geometry", upload_json("b", &[("b.x3d", None, no_geometry)]), 400, "no geometry"),
        ("bad OBJ", upload_json("c", &[("c.obj", None, b"f 1 2 3\n")]), 400, "vertex"),
        ("not a mesh", upload_json("d", &[("d.png", None, b"\x89PNG")]), 400, ".x3d, .obj or .ply"),
        ("twice", upload_json("e", &[("e.x3d", None, &low), ("e.x3d", None, &low)]), 400, "twice"),
        (
            "same bandwidth",
            upload_json("f", &[("f1.x3d", Some(5), &low), ("f2.obj", Some(5), &high)]),
            400,
            "bandwidth",
        ),
        ("no files", upload_json("g", &[]), 400, "no LOD files"),
        ("bad id", upload_json("../h", &[("h.x3d", None, &low)]), 400, "model id"),
        ("taken id", upload_json("suzanne", &[("s.x3d", None, &low)]), 409, "exists"),
    ];
    for (what, body, status, says) in &cases {
        let (got, answer) = post_upload(&server.base, body);
        assert_eq!(got, *status, "{what}: {answer}");
        let message = answer["error"].as_str().unwrap_or_else(|| panic!("{what}: {answer}"));
        assert!(message.contains(says), "{what}: {message:?} should say {says:?}");
    }
    // Too large: refused before it is read whole.
    let big = vec![b' '; 70 << 20];
    let (got, _) = post_upload(&server.base, &upload_json("big", &[("big.x3d", None, &big)]));
    assert_eq!(got, 413, "an upload over 64 MiB");
    // A good one (an X3D and an OBJ: each LOD becomes a scene of its own), then its id again.
    let good = upload_json("mixed", &[("low.x3d", Some(1000), &low), ("high.obj", Some(2000), &high)]);
    assert_eq!(post_upload(&server.base, &good).0, 201);
    let (got, answer) = post_upload(&server.base, &good);
    assert_eq!(got, 409, "{answer}");
    let left: Vec<String> =
        std::fs::read_dir(&data.0).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    assert_eq!(left, ["models"], "only the models directory");
    let models: Vec<String> = std::fs::read_dir(data.0.join("models"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(models, ["mixed"]);
    let mpd = String::from_utf8(get(&server.base, "/models/mixed/manifest.mpd")).unwrap();
    assert!(mpd.contains(r#"bandwidth="1000""#) && mpd.contains(r#"bandwidth="2000""#), "{mpd}");
    assert_eq!(curl(&server.base, "/models/mixed/viewer", &[]).0, 200);
}

fn post_json(base: &str, path: &str, body: &serde_json::Value) -> (u16, serde_json::Value) {
    let dir = Scratch::new("player-post");
    let file = dir.file("body.json", body.to_string().as_bytes());
    let out = Command::new("curl")
        .args(["-sS", "-w", "\n%{http_code}", "-H", "Content-Type: application/json", "--data-binary"])
        .arg(format!("@{}", file.display()))
        .arg(format!("{base}{path}"))
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    let (body, status) = text.rsplit_once('\n').unwrap();
    (status.parse().unwrap(), serde_json::from_str(body).unwrap_or(serde_json::Value::String(body.to_owned())))
}

/// The continuous authoring flow in the browser: a continuous model of the server is previewed
/// in X3DOM at the slider's ratio (the page's geometry equals the server's cut at each ratio),
/// "Add range" keeps ratios and refuses one twice, "Send ranges" creates a model whose MPD lists
/// them. Then by hand: an uploaded mesh becomes a model, its ranges are replaced, and bad
/// ranges are refused with a reason.
#[test]
fn an_author_previews_ranges_of_a_continuous_model_with_the_slider_and_sends_them() {
    let data = Scratch::new("player-clod");
    let data_arg = data.0.display().to_string();
    let server = start(&[("monkey", shared_models().join("suzanne/subdiv1.obj"))], &["--data", &data_arg]);
    let script = r#"(async () => {
  const author = window.author;
  await author.sources;
  const select = document.getElementById("source");
  const offered = [...select.options].map((o) => o.value);
  select.value = "monkey";
  await author.preview("monkey");
  const slider = document.getElementById("ratio");
  const steps = [];
  for (const r of [0.3, 0.6, 0.6, 1]) {
    slider.value = String(r);
    const report = await author.showRatio();
    const added = author.addRange();
    steps.push({ r, added, transport: report && report.transport, hash: await author.clod.model.geometryHash(),
                 status: document.getElementById("clod-status").textContent });
  }
  document.getElementById("clod-id").value = "monkey-ranges";
  document.getElementById("clod-title").value = "Monkey in three ranges";
  const answer = await author.sendRanges();
  return { offered, steps, answer, ranges: document.getElementById("ranges").textContent };
})()"#;
    let report = run_chromium(&format!("{}/author", server.base), script, &flags(&[]));
    let result = &report["result"];
    assert!(result["offered"].as_array().unwrap().iter().any(|o| o == "monkey"), "{result}");
    for step in result["steps"].as_array().unwrap() {
        let r = step["r"].as_f64().unwrap();
        let cut = geometry(&get(&server.base, &format!("/models/monkey/lod?faces={r}")));
        assert_eq!(step["hash"].as_str(), Some(cut.sha256.as_str()), "the preview at {r}: {step}");
    }
    let added: Vec<bool> = result["steps"].as_array().unwrap().iter().map(|s| s["added"].as_bool().unwrap()).collect();
    assert_eq!(added, [true, true, false, true], "{result}");
    assert!(result["steps"][2]["status"].as_str().unwrap().contains("there already"), "{result}");
    assert_eq!(result["ranges"], "0.30, 0.60, 1.00");
    assert_eq!(result["answer"]["ok"], true, "{result}");
    let mpd = String::from_utf8(get(&server.base, "/models/monkey-ranges/manifest.mpd")).unwrap();
    assert_eq!(mpd.matches("<Representation ").count(), 3, "{mpd}");
    assert!(mpd.contains("Monkey in three ranges"), "{mpd}");
    let full = geometry(&get(&server.base, "/models/monkey/lod?faces=1"));
    // The new model's best LOD is the whole mesh again (re-laid out by its own progressive
    // mesh, so as many indices and points, not the same bytes).
    assert_eq!(geometry(&get(&server.base, "/models/monkey-ranges/lod/lod100")).per_node, full.per_node);
    assert_eq!(curl(&server.base, "/models/monkey-ranges/directions", &[]).0, 200);

    // An uploaded mesh, its ranges replaced later, and ranges the server refuses.
    use base64::Engine;
    let obj = std::fs::read(shared_models().join("suzanne/subdiv1.obj")).unwrap();
    let data64 = base64::engine::general_purpose::STANDARD.encode(&obj);
    let mesh = |ratios: serde_json::Value| serde_json::json!({ "id": "mesh", "name": "m.obj", "data": data64, "ratios": ratios });
    for (ratios, says) in [
        (serde_json::json!([0.5, 0.5]), "same to the thousandth"),
        // Both would be `lod030`: one LOD name, two LODs.
        (serde_json::json!([0.3, 0.3004]), "same to the thousandth"),
        (serde_json::json!([]), "no ranges"),
        (serde_json::json!([1.5]), "not a ratio"),
        (serde_json::json!([0.0001]), "not a ratio"),
        // Each range is a LOD kept and prepared: the count is bounded.
        (serde_json::json!((1..=33).map(|i| f64::from(i) / 33.0).collect::<Vec<_>>()), "at most 32"),
    ] {
        let (status, answer) = post_json(&server.base, "/author/continuous", &mesh(ratios));
        assert_eq!(status, 400, "{answer}");
        assert!(answer["error"].as_str().unwrap().contains(says), "{answer}");
    }
    assert_eq!(post_json(&server.base, "/author/continuous", &mesh(serde_json::json!([1]))).0, 201);
    let one = String::from_utf8(get(&server.base, "/models/mesh/manifest.mpd")).unwrap();
    assert_eq!(one.matches("<Representation ").count(), 1);
    let update = serde_json::json!({ "id": "mesh", "ratios": [0.25, 0.5, 1] });
    assert_eq!(post_json(&server.base, "/author/continuous", &update).0, 201);
    let three = String::from_utf8(get(&server.base, "/models/mesh/manifest.mpd")).unwrap();
    assert_eq!(three.matches("<Representation ").count(), 3, "{three}");
    let left: Vec<String> =
        std::fs::read_dir(&data.0).unwrap().map(|e| e.unwrap().file_name().to_string_lossy().into_owned()).collect();
    assert_eq!(left, ["models"], "nothing half-written beside the models");
}

/// A request as the side server read it: method, path and headers (names lower-cased).
struct Asked {
    method: String,
    path: String,
    headers: Vec<(String, String)>,
}

impl Asked {
    fn header(&self, name: &str) -> Option<&str> {
        self.headers.iter().find(|(n, _)| n == name).map(|(_, v)| v.as_str())
    }
}

/// What a side server's answer starts with: the status line and the CORS and timing fields
/// that let a page of serve's origin read the answer, its headers and its sizes.
fn side_head(status: &str, fields: &[(&str, String)]) -> String {
    let mut head = format!(
        "HTTP/1.1 {status}\r\nAccess-Control-Allow-Origin: *\r\nTiming-Allow-Origin: *\r\n\
         Access-Control-Expose-Headers: ETag, IM, Delta-Base, Content-Encoding\r\nConnection: close\r\n"
    );
    for (name, value) in fields {
        head.push_str(&format!("{name}: {value}\r\n"));
    }
    head + "\r\n"
}

/// A loopback HTTP/1.1 server, one request per connection, for answers `serve` never gives:
/// `answer` writes the whole response itself (see side_head), so it can stall, lie or inflate.
/// CORS preflights are answered here, for the A-IM and If-None-Match of delta requests.
fn side_server(answer: impl Fn(&Asked, &mut std::net::TcpStream) + Send + Sync + 'static) -> String {
    use std::io::Write;
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = listener.local_addr().unwrap();
    let answer = Arc::new(answer);
    std::thread::spawn(move || {
        for stream in listener.incoming() {
            let Ok(mut stream) = stream else { continue };
            let answer = answer.clone();
            std::thread::spawn(move || {
                let mut reader = BufReader::new(stream.try_clone().unwrap());
                let mut line = String::new();
                let _ = reader.read_line(&mut line);
                let mut headers = Vec::new();
                loop {
                    let mut header = String::new();
                    if reader.read_line(&mut header).map_or(true, |n| n == 0) || header == "\r\n" {
                        break;
                    }
                    if let Some((name, value)) = header.split_once(':') {
                        headers.push((name.trim().to_ascii_lowercase(), value.trim().to_owned()));
                    }
                }
                let mut words = line.split_whitespace();
                let method = words.next().unwrap_or_default().to_owned();
                let path = words.next().unwrap_or("/").to_owned();
                let asked = Asked { method, path, headers };
                if asked.method == "OPTIONS" {
                    let allow = [
                        ("Access-Control-Allow-Methods", "GET, HEAD".to_owned()),
                        ("Access-Control-Allow-Headers", "A-IM, If-None-Match".to_owned()),
                        ("Content-Length", "0".to_owned()),
                    ];
                    let _ = stream.write_all(side_head("204 No Content", &allow).as_bytes());
                    return;
                }
                answer(&asked, &mut stream);
            });
        }
    });
    format!("http://{addr}")
}

/// `len` zero bytes, gzipped: about a thousandth of that on the wire.
fn gzip_bomb(len: usize) -> Vec<u8> {
    use std::io::Write;
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::best());
    let zeros = vec![0u8; 1 << 20];
    for _ in 0..len / zeros.len() {
        gz.write_all(&zeros).unwrap();
    }
    gz.finish().unwrap()
}

/// Bodies that the browser inflates (Content-Encoding: gzip) to twice the player's cap before
/// the script sees a byte: a 200, and a 226 to a delta request. The player stops reading at
/// its bound and says so; the page goes on stepping.
#[test]
fn a_gzip_bomb_is_refused_at_the_players_bound_as_a_200_and_as_a_226() {
    use std::io::Write;
    let bomb = Arc::new(gzip_bomb(128 << 20));
    let side = side_server(move |asked, stream| {
        if asked.path != "/bomb" {
            let _ = stream.write_all(side_head("404 Not Found", &[("Content-Length", "0".to_owned())]).as_bytes());
            return;
        }
        let delta = asked.header("a-im").is_some();
        let status = if delta { "226 IM Used" } else { "200 OK" };
        let mut fields = vec![("Content-Encoding", "gzip".to_owned()), ("Content-Length", bomb.len().to_string())];
        if delta {
            fields.push(("IM", "vcdiff, gzip".to_owned()));
        }
        let _ = stream.write_all(side_head(status, &fields).as_bytes());
        let _ = stream.write_all(&bomb);
    });
    let server = suzanne();
    let script = format!(
        r#"(async () => {{
  const model = await window.viewer.ready;
  const {{ MAX_BYTES }} = await import("/player/player.js");
  const attempt = async (transports) => {{
    model.transports = transports;
    const t0 = performance.now();
    try {{ await model.changeLOD({{ url: "{side}/bomb" }}); return {{ transports, outcome: "applied" }}; }}
    catch (e) {{ return {{ transports, outcome: e.message, ms: Math.round(performance.now() - t0) }}; }}
  }};
  const out = {{ maxBytes: MAX_BYTES, attempts: [] }};
  for (const t of [["identity"], ["delta"], ["delta", "identity"]]) out.attempts.push(await attempt(t));
  model.transports = ["dictionary", "delta", "identity"];
  const after = await model.changeLOD("lod060");
  out.after = {{ transport: after.transport, current: model.currentLOD.id, hash: await model.geometryHash() }};
  return out;
}})()"#,
        side = side
    );
    let report = run_chromium(&format!("{}/models/suzanne/viewer", server.base), &script, &flags(&[]));
    let result = &report["result"];
    // README's figure; the bomb is twice that.
    let max: u64 = 64 << 20;
    for attempt in result["attempts"].as_array().unwrap() {
        let outcome = attempt["outcome"].as_str().unwrap();
        println!("{}: {outcome} ({} ms)", attempt["transports"], attempt["ms"]);
        assert!(outcome.contains(&format!("larger than {max} bytes")), "{attempt}");
    }
    assert_eq!(result["maxBytes"].as_u64(), Some(max), "{result}");
    let lod060 = geometry(&get(&server.base, "/models/suzanne/lod/lod060"));
    assert_eq!(result["after"]["current"], "lod060", "{result}");
    assert_eq!(result["after"]["hash"].as_str(), Some(lod060.sha256.as_str()), "{result}");
}

/// A response whose body stalls after its first kilobyte: the step fails once the player's
/// deadline passes (here 2 s), with a reason that says so, and the step queued behind it runs.
#[test]
fn a_stalled_response_fails_its_step_at_the_deadline_and_the_next_step_runs() {
    use std::io::Write;
    let side = side_server(|_, stream| {
        let head = side_head("200 OK", &[("Content-Length", "100000".to_owned())]);
        let _ = stream.write_all(head.as_bytes());
        let _ = stream.write_all(&[b' '; 1000]);
        let _ = stream.flush();
        // Holds the connection open, sending nothing more, well past the test.
        std::thread::sleep(std::time::Duration::from_secs(120));
    });
    let server = suzanne();
    let script = format!(
        r#"(async () => {{
  await window.viewer.ready;
  const {{ Player }} = await import("/player/player.js");
  const {{ x3domAdapter }} = await import("/player/x3dom-adapter.js");
  const player = new Player({{ adapter: x3domAdapter, timeout: 2000 }});
  const model = await player.register({{ inline: "suzanne", mpd: "/models/suzanne/manifest.mpd" }});
  // Without a deadline both would wait for ever: the test gives up on them at 20 s.
  const hung = new Promise((r) => setTimeout(() => r("hung"), 20000));
  const t0 = performance.now();
  const stalled = model.changeLOD({{ url: "{side}/stall" }}).then(() => "applied", (e) => e.message);
  const next = model.changeLOD("lod060").then((r) => r.to, (e) => `failed: ${{e.message}}`);
  const first = await Promise.race([stalled, hung]);
  const ms = Math.round(performance.now() - t0);
  return {{ first, ms, next: await Promise.race([next, hung]), current: model.currentLOD.id, hash: await model.geometryHash() }};
}})()"#
    );
    let report = run_chromium(&format!("{}/models/suzanne/viewer", server.base), &script, &flags(&[]));
    let result = &report["result"];
    assert!(result["first"].as_str().unwrap().contains("no complete answer within 2000 ms"), "{result}");
    let ms = result["ms"].as_u64().unwrap();
    assert!((2000..15000).contains(&ms), "the stalled step failed after {ms} ms: {result}");
    assert_eq!(result["next"], "lod060", "{result}");
    let lod060 = geometry(&get(&server.base, "/models/suzanne/lod/lod060"));
    assert_eq!(result["hash"].as_str(), Some(lod060.sha256.as_str()), "{result}");
    println!("stalled step failed after {ms} ms");
}

/// A slowed fetch for page scripts: LOD requests wait `SLOW_MS` before they go.
const SLOW: &str = r#"
const slow = (ms) => {
  const real = window.__realFetch || (window.__realFetch = window.fetch);
  window.fetch = async (url, init) => {
    if (/\/lod(\/|\?)/.test(String(url))) await new Promise((r) => setTimeout(r, ms));
    return real(url, init);
  };
};
"#;

/// Where a step goes is decided when it runs: two step(1) calls made together climb two LODs,
/// and the automatic policy started while a step to the top is on its way does not step the
/// model back down from the top (its "next one up" would be computed from the LOD shown before).
#[test]
fn steps_and_the_automatic_policy_decide_their_target_when_they_run() {
    let server = suzanne();
    let script = format!(
        r#"(async () => {{
  {SLOW}
  const model = await window.viewer.ready;
  const ids = model.representations.map((r) => r.id);
  const [a, b] = await Promise.all([model.step(1), model.step(1)]);
  const climbed = [a.to, b.to, model.currentLOD.id];
  await model.changeLOD(ids[0]);
  slow(300);
  const top = ids[ids.length - 1];
  const asked = model.changeLOD(top);
  const stopped = new Promise((resolve) => model.addEventListener("autostop", (e) => resolve(e.detail.reason), {{ once: true }}));
  model.auto({{ interval: 50, fastMs: 10000 }});
  await asked;
  const reason = await Promise.race([stopped, new Promise((r) => setTimeout(() => r("still running"), 20000))]);
  model.stopAuto();
  await new Promise((r) => setTimeout(r, 500));
  const after = model.history.slice(model.history.findIndex((h) => h.to === top));
  return {{ ids, climbed, reason, current: model.currentLOD.id, after: after.map((h) => h.to || h.error) }};
}})()"#
    );
    let report = run_chromium(&format!("{}/models/suzanne/viewer", server.base), &script, &flags(&[]));
    let result = &report["result"];
    let ids: Vec<&str> = result["ids"].as_array().unwrap().iter().map(|v| v.as_str().unwrap()).collect();
    assert_eq!(result["climbed"], serde_json::json!([ids[1], ids[2], ids[2]]), "{result}");
    let top = ids[ids.len() - 1];
    assert_eq!(result["current"], top, "{result}");
    assert_eq!(result["after"], serde_json::json!([top]), "nothing after the step to the top: {result}");
    assert_eq!(result["reason"], "reached the top", "{result}");
}

/// From a cut, step(±1) places the cut among the listed LODs by face count; an MPD without
/// tower-delta's SupplementalProperty has none, and the step is refused rather than sent to
/// the top. Once the player has shown every listed LOD it knows their counts, and steps work.
#[test]
fn a_step_from_a_cut_needs_the_listed_face_counts() {
    let server = start(&[("monkey", shared_models().join("suzanne/subdiv1.obj"))], &["--ratios", "0.25,0.5,1.0"]);
    let script = r#"(async () => {
  await window.viewer.ready;
  const { Player, parseMpd } = await import("/player/player.js");
  const { x3domAdapter } = await import("/player/x3dom-adapter.js");
  const mpd = await (await fetch("/models/monkey/manifest.mpd")).text();
  const bare = mpd.replace(/<SupplementalProperty[^>]*\/>/g, "");
  const parsed = parseMpd(bare, new URL("/models/monkey/manifest.mpd", location.href).href);
  const real = window.fetch;
  window.fetch = async (url, init) =>
    String(url).endsWith("/manifest.mpd") ? new Response(bare, { status: 200 }) : real(url, init);
  const model = await new Player({ adapter: x3domAdapter }).register({ inline: "monkey", mpd: "/models/monkey/manifest.mpd" });
  window.fetch = real;
  const ids = model.representations.map((r) => r.id);
  await model.changeLOD({ url: "/models/monkey/lod?faces=0.4" });
  let refused = null;
  try { await model.step(1); } catch (e) { refused = e.message; }
  const stayed = model.currentLOD.url;
  // Shown once each, the listed LODs have face counts: from the cut again, one step up is the
  // listed LOD above it.
  for (const id of ids) await model.changeLOD(id);
  await model.changeLOD({ url: "/models/monkey/lod?faces=0.4" });
  const up = await model.step(1);
  return { ids, faces: parsed.map((r) => r.faces), supplemental: (mpd.match(/SupplementalProperty/g) || []).length,
           refused, stayed, up: up.to };
})()"#;
    let report = run_chromium(&format!("{}/models/monkey/viewer", server.base), script, &flags(&[]));
    let result = &report["result"];
    assert!(result["supplemental"].as_u64().unwrap() > 0, "serve's MPD has the property to strip: {result}");
    assert!(result["faces"].as_array().unwrap().iter().all(|f| f.is_null()), "{result}");
    assert!(result["refused"].as_str().unwrap_or_default().contains("no face counts"), "{result}");
    assert!(result["stayed"].as_str().unwrap().ends_with("faces=0.4"), "{result}");
    assert_eq!(result["up"], result["ids"][1], "one step up from 0.4 is 0.5: {result}");
}

/// A failed dictionary probe (a 503 from something in between) and one step whose probe finds
/// the dictionary announced but not offered are no reason to give dictionaries up: the steps
/// after them use the browser's dictionaries again.
#[test]
fn a_failed_or_early_dictionary_probe_does_not_turn_dictionaries_off() {
    let server = suzanne();
    let script = r#"(async () => {
  const model = await window.viewer.ready;
  const real = window.fetch;
  let heads = 0;
  window.fetch = async (url, init) => {
    if (!init || init.method !== "HEAD") return real(url, init);
    heads++;
    // The first HEAD: a 503. The next two (the second step's probe and its second look): what
    // a browser that did not offer the dictionary would see, a coding of none.
    if (heads === 1) return new Response(null, { status: 503 });
    if (heads <= 3) {
      const res = await real(url, init);
      const headers = new Headers(res.headers);
      headers.delete("content-encoding");
      return new Response(null, { status: res.status, headers });
    }
    return real(url, init);
  };
  const steps = [];
  for (const id of ["lod040", "lod060", "lod070"]) {
    const r = await model.changeLOD(id);
    steps.push({ to: r.to, transport: r.transport, why: r.why });
  }
  window.fetch = real;
  return { steps, heads };
})()"#;
    let report = run_chromium(&format!("{}/models/suzanne/viewer", server.base), script, &flags(&[]));
    let result = &report["result"];
    let steps = result["steps"].as_array().unwrap();
    assert!(steps[0]["why"].as_str().unwrap().contains("answered 503"), "{result}");
    assert_eq!(steps[0]["transport"], "delta", "{result}");
    assert!(steps[1]["why"].as_str().unwrap().contains("offered no dictionary"), "{result}");
    assert_eq!(steps[2]["transport"], "dictionary", "{result}");
}

/// RFC 3229 answers the player cannot apply as deltas: `IM: gzip` alone (the whole LOD,
/// gzipped: a valid answer to `A-IM: vcdiff, gzip`) is gunzipped and used; a 226 without
/// Delta-Base when two bases were offered, and a delta refused because the MPD's size of the
/// LOD is out of date, cost one plain request, and `why` says what happened.
#[test]
fn a_226_the_player_cannot_apply_as_a_delta_falls_back_to_the_plain_file() {
    let server = start(
        &[("monkey", shared_models().join("suzanne/subdiv1.obj")), ("bunny", shared_models().join("bunny/dlod"))],
        &["--ratios", "0.25,0.5,1.0", "--dictionaries", "off"],
    );
    let script = r#"(async () => {
  await window.viewer.ready;
  const { Player } = await import("/player/player.js");
  const { x3domAdapter } = await import("/player/x3dom-adapter.js");
  const real = window.fetch;
  const answer = async (res, body, edit) => {
    const headers = new Headers(res.headers);
    headers.delete("content-length");
    edit(headers);
    return new Response(body, { status: res.status, statusText: res.statusText, headers });
  };
  const gzip = async (bytes) =>
    new Uint8Array(await new Response(new Blob([bytes]).stream().pipeThrough(new CompressionStream("gzip"))).arrayBuffer());
  const out = {};
  const model = window.viewer.model;

  // 1. IM: gzip, the whole LOD.
  window.fetch = async (url, init) => {
    const res = await real(url, init);
    if (res.status !== 226) return res;
    const plain = await real(url, { cache: "no-store" });
    const whole = await gzip(new Uint8Array(await plain.arrayBuffer()));
    return answer(res, whole, (h) => { h.set("IM", "gzip"); h.delete("Delta-Base"); h.set("ETag", plain.headers.get("ETag")); });
  };
  let r = await model.changeLOD({ url: "/models/monkey/lod?faces=0.4" });
  out.gzip = { transport: r.transport, encoding: r.encoding, why: r.why, hash: await model.geometryHash() };

  // 2. From that cut (two bases offered: it and the listed LOD held), a 226 without Delta-Base.
  window.fetch = async (url, init) => {
    const res = await real(url, init);
    if (res.status !== 226) return res;
    return answer(res, await res.arrayBuffer(), (h) => h.delete("Delta-Base"));
  };
  const sent = [];
  const seen = window.fetch;
  window.fetch = (url, init) => { sent.push((init && init.headers && init.headers["If-None-Match"]) || null); return seen(url, init); };
  r = await model.changeLOD({ url: "/models/monkey/lod?faces=0.45" });
  out.noBase = { transport: r.transport, why: r.why, hash: await model.geometryHash(), offered: sent.filter(Boolean) };
  window.fetch = real;

  // 3. An MPD whose sizes are out of date (a model replaced since it was read): every LOD
  // "1 byte", so the delta is refused at the bound they give, and the plain file is fetched.
  window.fetch = async (url, init) => {
    const res = await real(url, init);
    if (!String(url).endsWith("/manifest.mpd")) return res;
    return answer(res, (await res.text()).replace(/bytes=\d+/g, "bytes=1"), () => {});
  };
  const bunnyInline = document.createElement("inline");
  bunnyInline.setAttribute("DEF", "stale");
  bunnyInline.setAttribute("url", "/models/bunny/lod/lod030");
  document.getElementById("scene").appendChild(bunnyInline);
  const stale = await new Player({ adapter: x3domAdapter }).register({ inline: "stale", mpd: "/models/bunny/manifest.mpd" });
  window.fetch = real;
  r = await stale.changeLOD("lod040");
  out.stale = { bytes: stale.representations.map((x) => x.bytes), transport: r.transport, why: r.why, hash: await stale.geometryHash() };
  return out;
})()"#;
    let report = run_chromium(&format!("{}/models/monkey/viewer", server.base), script, &flags(&[]));
    let result = &report["result"];
    let cut = |r: &str| geometry(&get(&server.base, &format!("/models/monkey/lod?faces={r}"))).sha256;
    assert_eq!(result["gzip"]["transport"], "delta", "{result}");
    assert_eq!(result["gzip"]["encoding"], "gzip", "{result}");
    assert!(result["gzip"]["why"].as_str().unwrap().contains("whole (IM: gzip)"), "{result}");
    assert_eq!(result["gzip"]["hash"].as_str(), Some(cut("0.4").as_str()), "{result}");

    assert_eq!(result["noBase"]["offered"][0].as_str().unwrap().matches('"').count(), 4, "two bases: {result}");
    assert_eq!(result["noBase"]["transport"], "identity", "{result}");
    assert!(result["noBase"]["why"].as_str().unwrap().contains("no Delta-Base"), "{result}");
    assert_eq!(result["noBase"]["hash"].as_str(), Some(cut("0.45").as_str()), "{result}");

    assert!(result["stale"]["bytes"].as_array().unwrap().iter().all(|b| b == 1), "{result}");
    assert_eq!(result["stale"]["transport"], "identity", "{result}");
    assert!(result["stale"]["why"].as_str().unwrap().contains("larger than"), "{result}");
    let lod040 = geometry(&get(&server.base, "/models/bunny/lod/lod040"));
    assert_eq!(result["stale"]["hash"].as_str(), Some(lod040.sha256.as_str()), "{result}");
}

/// A 304 to a delta request stands for the offered LOD it names by its strong ETag. One with
/// no ETag, or naming a LOD not offered, names nothing the page holds: the player gets the
/// plain file (it used to take the held LOD's bytes, checked against the held LOD's own tag).
#[test]
fn a_304_that_names_no_offered_lod_gets_the_plain_file() {
    let server = start(&[("suzanne", shared_models().join("suzanne/dlod"))], &["--dictionaries", "off"]);
    let script = r#"(async () => {
  const model = await window.viewer.ready;
  const real = window.fetch;
  const out = [];
  for (const [to, etag] of [["lod040", null], ["lod060", '"AAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAAA"']]) {
    window.fetch = async (url, init) => {
      const res = await real(url, init);
      if (res.status !== 226) return res;
      await res.arrayBuffer();
      return new Response(null, { status: 304, headers: etag ? { ETag: etag } : {} });
    };
    const r = await model.changeLOD(to);
    window.fetch = real;
    out.push({ to, transport: r.transport, why: r.why, hash: await model.geometryHash() });
  }
  return out;
})()"#;
    let report = run_chromium(&format!("{}/models/suzanne/viewer", server.base), script, &flags(&[]));
    let steps = report["result"].as_array().unwrap();
    for (step, says) in steps.iter().zip(["names no strong ETag", "which the page did not offer"]) {
        let to = step["to"].as_str().unwrap();
        let served = geometry(&get(&server.base, &format!("/models/suzanne/lod/{to}")));
        assert_eq!(step["hash"].as_str(), Some(served.sha256.as_str()), "the page shows {to}: {step}");
        assert_eq!(step["transport"], "identity", "{step}");
        assert!(step["why"].as_str().unwrap().contains(says), "{step}");
    }
}

/// The page's Resource Timing buffer full (here: sized 1, full before the first step): the
/// player still reports the bytes each step moved, from its own PerformanceObserver.
#[test]
fn a_full_resource_timing_buffer_still_gives_the_bytes_moved() {
    let server = start(&[("suzanne", shared_models().join("suzanne/dlod"))], &["--dictionaries", "off"]);
    let script = r#"(async () => {
  const model = await window.viewer.ready;
  // Entries already there stay; none is added past the size.
  performance.setResourceTimingBufferSize(1);
  await fetch("/models");
  const buffered = performance.getEntriesByType("resource").length;
  const steps = [];
  for (const id of ["lod040", "lod060"]) {
    const r = await model.changeLOD(id);
    steps.push({ to: r.to, status: r.status, bytes: r.bytes, transferSize: r.transferSize });
  }
  return { buffered, after: performance.getEntriesByType("resource").length, steps };
})()"#;
    let report = run_chromium(&format!("{}/models/suzanne/viewer", server.base), script, &flags(&[]));
    let result = &report["result"];
    assert_eq!(result["after"], result["buffered"], "the page's buffer took no entry of the steps: {result}");
    for step in result["steps"].as_array().unwrap() {
        let path = format!("/models/suzanne/lod/{}", step["to"].as_str().unwrap());
        let wire = wire_response(&report, &path);
        let length: u64 = wire["content-length"].as_str().unwrap().parse().unwrap();
        assert_eq!(step["status"], 226, "{step}");
        assert_eq!(step["bytes"].as_u64(), Some(length), "reported vs on the wire: {step}");
        assert!(step["transferSize"].as_u64().unwrap() > length, "{step}");
    }
}

/// A held LOD that came with a weak ETag of another server's form (a proxy's, say) is never
/// offered as a delta base: its bytes are only "equivalent" to what the tag names. The step
/// gets the plain file and says why. (`serve`'s own weak tags, on its br copies, are SHA-256
/// tags the player checks the bytes against: with_dictionaries_off_the_player_uses_rfc3229_deltas
/// starts from one.)
#[test]
fn a_weak_etag_is_never_offered_as_a_delta_base() {
    let server = start(&[("suzanne", shared_models().join("suzanne/dlod"))], &["--dictionaries", "off"]);
    let script = r#"(async () => {
  const model = await window.viewer.ready;
  const held = model.currentLOD.url;
  const real = window.fetch;
  const sent = [];
  window.fetch = async (url, init) => {
    sent.push({ url: String(url), inm: (init && init.headers && init.headers["If-None-Match"]) || null });
    const res = await real(url, init);
    if (String(url) !== held || (init && init.method === "HEAD")) return res;
    const headers = new Headers(res.headers);
    headers.set("ETag", 'W/"lod030-v1"');
    return new Response(await res.arrayBuffer(), { status: res.status, headers });
  };
  const r = await model.changeLOD("lod040");
  window.fetch = real;
  return { transport: r.transport, why: r.why, sent, hash: await model.geometryHash() };
})()"#;
    let report = run_chromium(&format!("{}/models/suzanne/viewer", server.base), script, &flags(&[]));
    let result = &report["result"];
    assert_eq!(result["transport"], "identity", "{result}");
    assert!(result["why"].as_str().unwrap().contains("no strong ETag"), "{result}");
    assert!(result["sent"].as_array().unwrap().iter().all(|s| s["inm"].is_null()), "no base offered: {result}");
    let lod040 = geometry(&get(&server.base, "/models/suzanne/lod/lod040"));
    assert_eq!(result["hash"].as_str(), Some(lod040.sha256.as_str()), "{result}");
}

/// An MPD reached through a redirect: its BaseURLs are relative to where it came from in the
/// end (DASH resolves them against the MPD's final URL), not to the URL the page asked for.
#[test]
fn base_urls_resolve_against_the_mpd_url_after_redirects() {
    use std::io::Write;
    let server = suzanne();
    let target = format!("{}/models/suzanne/manifest.mpd", server.base);
    let side = side_server(move |asked, stream| {
        let (status, fields) = if asked.path == "/moved.mpd" {
            ("302 Found", vec![("Location", target.clone()), ("Content-Length", "0".to_owned())])
        } else {
            ("404 Not Found", vec![("Content-Length", "0".to_owned())])
        };
        let _ = stream.write_all(side_head(status, &fields).as_bytes());
    });
    let script = format!(
        r#"(async () => {{
  await window.viewer.ready;
  const {{ Player }} = await import("/player/player.js");
  const model = await new Player().register({{ inline: "suzanne", mpd: "{side}/moved.mpd" }});
  return {{ urls: model.representations.map((r) => r.url), current: model.currentLOD && model.currentLOD.id }};
}})()"#
    );
    let report = run_chromium(&format!("{}/models/suzanne/viewer", server.base), &script, &flags(&[]));
    let result = &report["result"];
    let urls = result["urls"].as_array().unwrap();
    assert!(!urls.is_empty(), "{result}");
    for url in urls {
        assert!(url.as_str().unwrap().starts_with(&format!("{}/models/suzanne/lod/", server.base)), "{result}");
    }
    assert_eq!(result["current"], "lod030", "the Inline's LOD is found among them: {result}");
}

/// /author's continuous preview when the author moves faster than the network: two sources
/// picked in quick succession leave one preview in the scene (the later one), and after the
/// slider goes 0.4, 0.6, 0.4 with the first step still on its way, only the last call's
/// answer is shown (the first, for the same ratio, came before the last call ran).
#[test]
fn the_author_preview_shows_only_the_latest_source_and_ratio() {
    let model = shared_models().join("suzanne/subdiv1.obj");
    let server = start(&[("monkey", model.clone()), ("other", model)], &[]);
    let script = r##"(async () => {
  const author = window.author;
  await author.sources;
  await Promise.all([author.preview("monkey"), author.preview("other")]);
  const inlines = [...document.querySelectorAll("#preview-scene inline")].map((i) => i.getAttribute("DEF"));
  const source = author.clod.source;
  const real = window.fetch;
  let started;
  const begun = new Promise((r) => (started = r));
  window.fetch = async (url, init) => {
    if (/\/lod\?faces=0\.4/.test(String(url))) {
      started();
      await new Promise((r) => setTimeout(r, 500));
    }
    return real(url, init);
  };
  const shown = [];
  const status = document.getElementById("preview-status");
  new MutationObserver((ms) => { for (const m of ms) for (const n of m.addedNodes) shown.push(n.textContent); })
    .observe(status, { childList: true });
  const slider = document.getElementById("ratio");
  slider.value = "0.4";
  const first = author.showRatio();
  await begun;
  slider.value = "0.6";
  const second = author.showRatio();
  slider.value = "0.4";
  const third = author.showRatio();
  const answers = (await Promise.all([first, second, third])).map((r) => (r ? r.transport : null));
  await new Promise((r) => setTimeout(r, 100));
  window.fetch = real;
  return { inlines, source, answers, shown: shown.filter((t) => t !== "loading…"), final: status.textContent };
})()"##;
    let report = run_chromium(&format!("{}/author", server.base), script, &flags(&[]));
    let result = &report["result"];
    assert_eq!(result["inlines"], serde_json::json!(["preview-other"]), "{result}");
    assert_eq!(result["source"], "other", "{result}");
    let answers = result["answers"].as_array().unwrap();
    assert!(answers[0].is_string() && answers[1].is_null(), "{result}");
    assert_eq!(result["shown"], serde_json::json!(["none, 0 bytes"]), "only the last call's answer: {result}");
    assert_eq!(result["final"], "none, 0 bytes", "{result}");
}
