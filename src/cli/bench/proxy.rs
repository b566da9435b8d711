//! `tower-delta bench proxy`: `tower-delta proxy` in front of nginx against nginx direct, in one
//! run on one machine.
//!
//! Starts Debian's nginx (foreground, loopback, everything in a temporary directory, one
//! worker), the proxy (a child process of this binary, request log off) in front of it, and
//! for reference a second nginx that reverse-proxies to the first (`proxy_pass`), then:
//!
//! - throughput: keep-alive connections for a fixed time per scenario and server, requests/s
//!   and p50/p99 latency for (a) a response not eligible for deltas (an image, streamed
//!   through), (b) an eligible one answered as a cached 226, (c) an eligible 200 to a client
//!   that offers no base;
//! - bytes: clients polling a JSON feed that grows by one entry per version, through the proxy
//!   with `A-IM: vcdiff` (and `vcdiff, gzip`) and direct with `If-None-Match` (identity and
//!   gzip), every delta decoded and checked.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use clap::Args;
use tokio::io::{AsyncBufReadExt, AsyncReadExt, AsyncWriteExt, BufReader};
use tokio::net::TcpStream;

#[derive(Debug, Args)]
pub(crate) struct ProxyArgs {
    /// The nginx binary (Debian installs it as /usr/sbin/nginx).
    #[arg(long, default_value = "nginx")]
    nginx: String,
    /// Seconds each throughput scenario runs against each server.
    #[arg(long, default_value_t = 5)]
    seconds: u64,
    /// Concurrent keep-alive connections of the throughput scenarios.
    #[arg(long, default_value_t = 16)]
    connections: usize,
    /// Clients polling the changing feed.
    #[arg(long, default_value_t = 20)]
    feed_clients: usize,
    /// Versions of the changing feed each client fetches.
    #[arg(long, default_value_t = 30)]
    feed_versions: usize,
    /// Worker threads of the proxy under test (its `--threads`) [default: the proxy's own,
    /// one per core].
    #[arg(long, value_name = "N")]
    proxy_threads: Option<u16>,
    /// Print JSON instead of Markdown tables.
    #[arg(long)]
    json: bool,
}

/// A child process stopped when dropped: SIGTERM first, so nginx's master stops its workers.
struct Process(Child);

impl Drop for Process {
    fn drop(&mut self) {
        let _ = Command::new("kill").args(["-TERM", &self.0.id().to_string()]).status();
        for _ in 0..500 {
            if self.0.try_wait().ok().flatten().is_some() {
                return;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// CPU seconds (user and system, all threads) used so far by process `pid` and its children
/// (nginx's workers are its master's), from `/proc`; `None` off Linux.
fn cpu_seconds(pid: u32) -> Option<f64> {
    // utime and stime, fields 14 and 15 of /proc/PID/stat, in USER_HZ ticks: 100 per second
    // on every Linux ABI.
    fn own(stat: &str) -> Option<(u32, f64)> {
        let rest = &stat[stat.rfind(')')? + 2..];
        let fields: Vec<&str> = rest.split_whitespace().collect();
        let ppid = fields.get(1)?.parse().ok()?;
        let ticks: u64 = fields.get(11)?.parse::<u64>().ok()? + fields.get(12)?.parse::<u64>().ok()?;
        Some((ppid, ticks as f64 / 100.0))
    }
    let mut total = own(&std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?)?.1;
    for entry in std::fs::read_dir("/proc").ok()?.flatten() {
        let Ok(stat) = std::fs::read_to_string(entry.path().join("stat")) else { continue };
        if let Some((ppid, seconds)) = own(&stat)
            && ppid == pid
        {
            total += seconds;
        }
    }
    Some(total)
}

/// A temporary directory, removed when dropped.
struct TempDir(PathBuf);

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// The feed at version `v`: 300 entries, then one more per version.
fn feed(v: usize) -> Vec<u8> {
    let mut s = String::from("{\"items\": [\n");
    for i in 0..300 + v {
        s.push_str(&format!(
            "  {{\"id\": {i}, \"title\": \"entry {i} of the changing feed\", \"url\": \"https://example.com/items/{i}\"}},\n"
        ));
    }
    s.push_str("  {\"end\": true}\n]}\n");
    s.into_bytes()
}

/// Bytes that do not compress, standing in for an image.
fn noise(len: usize) -> Vec<u8> {
    let mut state = 0x2545_f491_4f6c_dd1du64;
    (0..len)
        .map(|_| {
            state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (state >> 56) as u8
        })
        .collect()
}

/// nginx with one worker in `dir`: serving `dir/www`, or with `proxy_to`, a reverse proxy
/// (`proxy_pass` over pooled HTTP/1.1 connections) to that address: the cost of a proxy hop
/// done by nginx itself, for reference.
fn start_nginx(binary: &str, dir: &Path, proxy_to: Option<&str>) -> Result<(Process, String), String> {
    std::fs::create_dir_all(dir).map_err(|e| e.to_string())?;
    let port =
        std::net::TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr()).map_err(|e| e.to_string())?.port();
    let d = dir.display();
    let server = match proxy_to {
        None => format!("server {{\n    listen 127.0.0.1:{port};\n    root {d}/www;\n  }}\n"),
        Some(origin) => format!(
            "upstream origin {{ server {origin}; keepalive 64; }}\n\
             server {{\n    listen 127.0.0.1:{port};\n    location / {{ proxy_pass http://origin; \
             proxy_http_version 1.1; proxy_set_header Connection \"\"; }}\n  }}\n"
        ),
    };
    let conf = format!(
        "worker_processes 1;\npid {d}/nginx.pid;\nerror_log {d}/error.log warn;\nevents {{ worker_connections 1024; }}\n\
         http {{\n  access_log off;\n  client_body_temp_path {d}/client_body;\n  proxy_temp_path {d}/proxy;\n\
         fastcgi_temp_path {d}/fastcgi;\n  uwsgi_temp_path {d}/uwsgi;\n  scgi_temp_path {d}/scgi;\n\
         types {{ application/json json; image/png png; }}\n  keepalive_requests 10000000;\n\
         gzip on;\n  gzip_types application/json;\n  {server}}}\n"
    );
    let path = dir.join("nginx.conf");
    std::fs::write(&path, conf).map_err(|e| e.to_string())?;
    let child = Command::new(binary)
        .arg("-p")
        .arg(dir)
        .arg("-e")
        .arg(dir.join("error.log"))
        .arg("-c")
        .arg(&path)
        .args(["-g", "daemon off;"])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .map_err(|e| format!("{binary}: {e} (apt-get install -y nginx; or --nginx /usr/sbin/nginx)"))?;
    let mut process = Process(child);
    let addr = format!("127.0.0.1:{port}");
    let started = Instant::now();
    while std::net::TcpStream::connect(&addr).is_err() {
        if process.0.try_wait().ok().flatten().is_some() || started.elapsed() > Duration::from_secs(5) {
            let log = std::fs::read_to_string(dir.join("error.log")).unwrap_or_default();
            return Err(format!("nginx did not start: {log}"));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    Ok((process, addr))
}

fn start_proxy(upstream: &str, threads: Option<u16>) -> Result<(Process, String), String> {
    let exe = std::env::current_exe().map_err(|e| e.to_string())?;
    let threads = threads.map(|n| n.to_string());
    let mut child = Command::new(exe)
        .args(["proxy", "--upstream", &format!("http://{upstream}"), "--listen", "127.0.0.1:0"])
        .args(["--admin", "127.0.0.1:0"])
        .args(threads.iter().flat_map(|n| ["--threads", n.as_str()]))
        // The per-request log line goes to a terminal otherwise, and would be what is measured.
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .spawn()
        .map_err(|e| e.to_string())?;
    let mut line = String::new();
    let stdout = child.stdout.take().ok_or("no stdout")?;
    let process = Process(child);
    std::io::BufRead::read_line(&mut std::io::BufReader::new(stdout), &mut line).map_err(|e| e.to_string())?;
    let addr = line
        .trim()
        .strip_prefix("tower-delta proxy: http://")
        .and_then(|rest| rest.split_once('/'))
        .map(|(addr, _)| addr.to_owned())
        .ok_or_else(|| format!("unexpected first line {line:?}"))?;
    Ok((process, addr))
}

/// One response: status, header fields, body, and how many bytes it took on the wire.
struct Answer {
    status: u16,
    headers: Vec<(String, String)>,
    body: Vec<u8>,
    wire: usize,
}

impl Answer {
    fn header(&self, name: &str) -> Option<&str> {
        self.headers.iter().find(|(n, _)| n.eq_ignore_ascii_case(name)).map(|(_, v)| v.as_str())
    }
}

/// A keep-alive HTTP/1.1 connection. Responses are framed by Content-Length or chunked (without
/// trailers), or have no body (304): what nginx and the proxy send for these resources.
struct Connection {
    stream: BufReader<TcpStream>,
}

impl Connection {
    async fn open(addr: &str) -> std::io::Result<Connection> {
        let stream = TcpStream::connect(addr).await?;
        stream.set_nodelay(true)?;
        Ok(Connection { stream: BufReader::new(stream) })
    }

    async fn send(&mut self, request: &[u8]) -> std::io::Result<Answer> {
        let bad = |what: String| std::io::Error::new(std::io::ErrorKind::InvalidData, what);
        self.stream.get_mut().write_all(request).await?;
        let mut line = String::new();
        let mut wire = 0;
        wire += read_line(&mut self.stream, &mut line).await?;
        let status = line.split(' ').nth(1).and_then(|s| s.parse().ok()).ok_or_else(|| bad(line.clone()))?;
        let mut headers = Vec::new();
        loop {
            wire += read_line(&mut self.stream, &mut line).await?;
            let text = line.trim_end();
            if text.is_empty() {
                break;
            }
            let (name, value) = text.split_once(':').ok_or_else(|| bad(text.to_owned()))?;
            headers.push((name.to_owned(), value.trim().to_owned()));
        }
        let mut answer = Answer { status, headers, body: Vec::new(), wire };
        let chunked = answer.header("transfer-encoding").is_some_and(|v| v.contains("chunked"));
        if chunked {
            // nginx gzips on the fly, so it cannot know the length.
            loop {
                answer.wire += read_line(&mut self.stream, &mut line).await?;
                let size = usize::from_str_radix(line.trim_end().split(';').next().unwrap_or(""), 16)
                    .map_err(|_| bad(format!("chunk size {line:?}")))?;
                if size == 0 {
                    answer.wire += read_line(&mut self.stream, &mut line).await?;
                    break;
                }
                let start = answer.body.len();
                answer.body.resize(start + size, 0);
                self.stream.read_exact(&mut answer.body[start..]).await?;
                answer.wire += size + read_line(&mut self.stream, &mut line).await?;
            }
        } else if status != 304 {
            let length: usize = answer
                .header("content-length")
                .and_then(|v| v.parse().ok())
                .ok_or_else(|| bad(format!("status {status} without Content-Length")))?;
            answer.body.resize(length, 0);
            self.stream.read_exact(&mut answer.body).await?;
            answer.wire += length;
        }
        Ok(answer)
    }
}

/// One line into `line`, replacing what it held; its length with the line end.
async fn read_line(stream: &mut BufReader<TcpStream>, line: &mut String) -> std::io::Result<usize> {
    line.clear();
    match stream.read_line(line).await? {
        0 => Err(std::io::ErrorKind::UnexpectedEof.into()),
        n => Ok(n),
    }
}

fn request(path: &str, extra: &[String]) -> Vec<u8> {
    let mut r = format!("GET {path} HTTP/1.1\r\nHost: bench\r\n");
    for h in extra {
        r.push_str(h);
        r.push_str("\r\n");
    }
    r.push_str("\r\n");
    r.into_bytes()
}

#[derive(Debug, Clone, serde::Serialize)]
struct Throughput {
    scenario: &'static str,
    server: &'static str,
    requests: usize,
    requests_per_second: f64,
    p50_us: u64,
    p99_us: u64,
    /// CPU time the answering server (the hop, for the two proxies) used per request:
    /// independent of how the two cores were shared, unlike req/s.
    server_cpu_us: Option<f64>,
}

/// `connections` connections sending `request` back to back for `seconds`, every answer
/// checked to have `status`.
async fn load(
    addr: &str,
    request: &[u8],
    status: u16,
    connections: usize,
    seconds: u64,
) -> Result<(usize, f64, Vec<u64>), String> {
    // Warm-up: connections opened, caches filled, before the clock starts.
    let mut warm = Connection::open(addr).await.map_err(|e| e.to_string())?;
    for _ in 0..50 {
        warm.send(request).await.map_err(|e| e.to_string())?;
    }
    let started = Instant::now();
    let deadline = started + Duration::from_secs(seconds);
    let tasks: Vec<_> = (0..connections)
        .map(|_| {
            let (addr, request) = (addr.to_owned(), request.to_vec());
            tokio::spawn(async move {
                let mut conn = Connection::open(&addr).await.map_err(|e| e.to_string())?;
                let mut latencies = Vec::new();
                while Instant::now() < deadline {
                    let sent = Instant::now();
                    let answer = conn.send(&request).await.map_err(|e| e.to_string())?;
                    if answer.status != status {
                        return Err(format!("status {} instead of {status}", answer.status));
                    }
                    latencies.push(sent.elapsed().as_micros() as u64);
                }
                Ok::<_, String>(latencies)
            })
        })
        .collect();
    let mut latencies = Vec::new();
    for task in tasks {
        latencies.extend(task.await.map_err(|e| e.to_string())??);
    }
    let elapsed = started.elapsed().as_secs_f64();
    latencies.sort_unstable();
    Ok((latencies.len(), elapsed, latencies))
}

fn percentile(sorted: &[u64], p: f64) -> u64 {
    if sorted.is_empty() {
        return 0;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

#[derive(Debug, Clone, serde::Serialize)]
struct FeedBytes {
    client: &'static str,
    body_bytes: u64,
    wire_bytes: u64,
}

/// What a feed client holds: the tag and bytes of its last answer.
type Held = Option<(String, Vec<u8>)>;

/// Every client fetches every version once, holding what it got; the proxy clients' deltas
/// are decoded and checked against the version written.
async fn changing_feed(
    www: &Path,
    nginx: &str,
    proxy: &str,
    clients: usize,
    versions: usize,
) -> Result<Vec<FeedBytes>, String> {
    let kinds: [(&'static str, bool, &[&str]); 4] = [
        ("nginx direct, identity (If-None-Match)", false, &[]),
        ("nginx direct, gzip (If-None-Match)", false, &["Accept-Encoding: gzip"]),
        ("proxy, A-IM: vcdiff", true, &["A-IM: vcdiff"]),
        ("proxy, A-IM: vcdiff, gzip", true, &["A-IM: vcdiff, gzip"]),
    ];
    let mut totals: Vec<FeedBytes> =
        kinds.iter().map(|(name, ..)| FeedBytes { client: name, body_bytes: 0, wire_bytes: 0 }).collect();
    let mut conns = Vec::new();
    for (_, via_proxy, _) in &kinds {
        let mut per_kind = Vec::new();
        for _ in 0..clients {
            per_kind.push(Connection::open(if *via_proxy { proxy } else { nginx }).await.map_err(|e| e.to_string())?);
        }
        conns.push(per_kind);
    }
    // Per kind and client: the tag and bytes held.
    let mut held: Vec<Vec<Held>> = vec![vec![None; clients]; kinds.len()];
    for v in 1..=versions {
        let current = feed(v);
        std::fs::write(www.join("feed.json"), &current).map_err(|e| e.to_string())?;
        for (k, (name, via_proxy, extra)) in kinds.iter().enumerate() {
            for c in 0..clients {
                let mut headers: Vec<String> = Vec::new();
                if let Some((tag, _)) = &held[k][c] {
                    headers.push(format!("If-None-Match: {tag}"));
                    headers.extend(extra.iter().map(|h| (*h).to_owned()));
                } else if !via_proxy {
                    headers.extend(extra.iter().map(|h| (*h).to_owned()));
                }
                let answer = conns[k][c].send(&request("/feed.json", &headers)).await.map_err(|e| e.to_string())?;
                totals[k].body_bytes += answer.body.len() as u64;
                totals[k].wire_bytes += answer.wire as u64;
                let tag = answer.header("etag").ok_or_else(|| format!("{name}: no ETag"))?.to_owned();
                let gzipped = answer.header("content-encoding") == Some("gzip");
                let im = answer.header("im").map(str::to_owned);
                let body = match (answer.status, im) {
                    (200, _) => answer.body,
                    (226, Some(im)) => {
                        let (_, base) = held[k][c].as_ref().ok_or("226 without a base")?;
                        let delta = if im.contains("gzip") { gunzip(&answer.body)? } else { answer.body };
                        tower_delta::vcdiff::decode(base, &delta).map_err(|e| format!("{name}: {e}"))?
                    }
                    (status, _) => return Err(format!("{name}: version {v}: status {status}")),
                };
                // nginx's gzip body is not the feed; the others must be exactly it.
                if !(gzipped || body == current) {
                    return Err(format!("{name}: version {v}: wrong bytes"));
                }
                held[k][c] = Some((tag, body));
            }
        }
    }
    Ok(totals)
}

fn gunzip(data: &[u8]) -> Result<Vec<u8>, String> {
    let mut out = Vec::new();
    std::io::Read::read_to_end(&mut flate2::read::GzDecoder::new(data), &mut out).map_err(|e| e.to_string())?;
    Ok(out)
}

#[derive(Debug, serde::Serialize)]
struct Report {
    connections: usize,
    proxy_threads: Option<u16>,
    seconds: u64,
    throughput: Vec<Throughput>,
    feed_clients: usize,
    feed_versions: usize,
    feed: Vec<FeedBytes>,
}

pub(crate) fn bench_proxy(args: &ProxyArgs) -> Result<(), String> {
    let dir = TempDir(std::env::temp_dir().join(format!("tower-delta-bench-proxy-{}", std::process::id())));
    let www = dir.0.join("www");
    std::fs::create_dir_all(&www).map_err(|e| e.to_string())?;
    std::fs::write(www.join("image.png"), noise(32 << 10)).map_err(|e| e.to_string())?;
    std::fs::write(www.join("feed.json"), feed(0)).map_err(|e| e.to_string())?;
    let (_nginx, nginx) = start_nginx(&args.nginx, &dir.0, None)?;
    let (_reference, nginx_proxy) = start_nginx(&args.nginx, &dir.0.join("reference"), Some(&nginx))?;
    let (_proxy, proxy) = start_proxy(&nginx, args.proxy_threads)?;
    let (nginx_pid, reference_pid, proxy_pid) = (_nginx.0.id(), _reference.0.id(), _proxy.0.id());
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().map_err(|e| e.to_string())?;
    let report = runtime.block_on(async {
        // The cached 226: the feed at version 1 against the client's version 0.
        let mut conn = Connection::open(&proxy).await.map_err(|e| e.to_string())?;
        let v0 = conn.send(&request("/feed.json", &[])).await.map_err(|e| e.to_string())?;
        let v0_tag = v0.header("etag").ok_or("no ETag from the proxy")?.to_owned();
        std::fs::write(www.join("feed.json"), feed(1)).map_err(|e| e.to_string())?;
        let delta_request = request("/feed.json", &["A-IM: vcdiff".into(), format!("If-None-Match: {v0_tag}")]);
        // Per scenario: what the proxy's client sends and gets, then what the others' clients
        // send (all 200s).
        let scenarios: [(&'static str, Vec<u8>, u16, Vec<u8>); 3] = [
            ("not eligible (32 KiB image/png)", request("/image.png", &[]), 200, request("/image.png", &[])),
            ("cached 226 (feed, 33 kB; the others send it whole)", delta_request, 226, request("/feed.json", &[])),
            ("eligible 200, no base offered (feed)", request("/feed.json", &[]), 200, request("/feed.json", &[])),
        ];
        let mut throughput = Vec::new();
        for (scenario, proxy_request, status, plain) in &scenarios {
            for (server, addr, req, expect, pid) in [
                ("nginx direct", &nginx, plain, 200, nginx_pid),
                ("nginx proxy_pass → nginx", &nginx_proxy, plain, 200, reference_pid),
                ("tower-delta proxy → nginx", &proxy, proxy_request, *status, proxy_pid),
            ] {
                let cpu_before = cpu_seconds(pid);
                let (requests, elapsed, latencies) = load(addr, req, expect, args.connections, args.seconds).await?;
                let cpu = cpu_before.zip(cpu_seconds(pid)).map(|(a, b)| b - a);
                throughput.push(Throughput {
                    scenario,
                    server,
                    requests,
                    requests_per_second: requests as f64 / elapsed,
                    p50_us: percentile(&latencies, 0.50),
                    p99_us: percentile(&latencies, 0.99),
                    // The warm-up's 50 requests are in the CPU time too.
                    server_cpu_us: cpu.map(|c| c * 1e6 / (requests + 50) as f64),
                });
            }
        }
        let feed = changing_feed(&www, &nginx, &proxy, args.feed_clients, args.feed_versions).await?;
        Ok::<_, String>(Report {
            connections: args.connections,
            proxy_threads: args.proxy_threads,
            seconds: args.seconds,
            throughput,
            feed_clients: args.feed_clients,
            feed_versions: args.feed_versions,
            feed,
        })
    })?;
    if args.json {
        outln!("{}", serde_json::to_string_pretty(&report).map_err(|e| e.to_string())?);
    } else {
        print_markdown(&report);
    }
    Ok(())
}

fn print_markdown(report: &Report) {
    outln!(
        "Throughput: {} keep-alive connections, {} s per scenario and server, loopback; proxy worker threads: {}.\n",
        report.connections,
        report.seconds,
        report.proxy_threads.map_or("one per core".to_owned(), |n| n.to_string())
    );
    outln!(
        "| scenario | server | req/s | p50 µs | p99 µs | ÷ nginx direct | server CPU µs/request | CPU ÷ nginx proxy_pass |"
    );
    outln!("|---|---|---|---|---|---|---|---|");
    for group in report.throughput.chunks(3) {
        let direct = group[0].requests_per_second;
        let reference = group.get(1).and_then(|t| t.server_cpu_us);
        for (i, t) in group.iter().enumerate() {
            let ratio = if i == 0 { String::new() } else { format!("{:.2}", t.requests_per_second / direct) };
            let cpu = t.server_cpu_us.map_or("-".to_owned(), |c| format!("{c:.1}"));
            let cpu_ratio = match (i, t.server_cpu_us, reference) {
                (2, Some(ours), Some(theirs)) if theirs > 0.0 => format!("{:.2}", ours / theirs),
                _ => String::new(),
            };
            outln!(
                "| {} | {} | {:.0} | {} | {} | {ratio} | {cpu} | {cpu_ratio} |",
                t.scenario,
                t.server,
                t.requests_per_second,
                t.p50_us,
                t.p99_us
            );
        }
    }
    outln!(
        "\nChanging feed: {} clients fetch each of {} versions (one entry appended per version).\n",
        report.feed_clients,
        report.feed_versions
    );
    outln!("| client | body bytes | wire bytes | body ÷ nginx identity |");
    outln!("|---|---|---|---|");
    let base = report.feed.first().map_or(1, |f| f.body_bytes.max(1)) as f64;
    for f in &report.feed {
        outln!("| {} | {} | {} | {:.1} % |", f.client, f.body_bytes, f.wire_bytes, 100.0 * f.body_bytes as f64 / base);
    }
}
