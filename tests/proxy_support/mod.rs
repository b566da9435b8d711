//! What the proxy tests against real processes share: `tower-delta proxy` and Debian's nginx
//! started on loopback ports, and raw HTTP/1.1 requests written to a socket.

#![allow(dead_code)]

use crate::common::Wire;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// `tower-delta proxy` as a child process, killed when dropped.
pub struct ProxyProcess {
    pub child: Child,
    pub addr: String,
    pub admin: String,
}

impl Drop for ProxyProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Starts `tower-delta proxy --upstream UPSTREAM` on free loopback ports with `extra` flags,
/// and returns once it listens.
pub fn proxy(upstream: &str, extra: &[&str]) -> ProxyProcess {
    proxy_env(upstream, extra, &[])
}

/// [`proxy`] with more environment variables.
pub fn proxy_env(upstream: &str, extra: &[&str], envs: &[(&str, &str)]) -> ProxyProcess {
    let mut args = vec!["--upstream", upstream, "--listen", "127.0.0.1:0", "--admin", "127.0.0.1:0"];
    args.extend(extra);
    proxy_with(&args, envs)
}

/// `tower-delta proxy ARGS` (all of them: for tests of the flags themselves) with the
/// environment variables `envs`, once it listens.
pub fn proxy_with(args: &[&str], envs: &[(&str, &str)]) -> ProxyProcess {
    let mut child = Command::new(env!("CARGO_BIN_EXE_tower-delta"))
        .arg("proxy")
        .args(args)
        .env("RUST_LOG", "warn")
        .envs(envs.iter().copied())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap()).read_line(&mut line).unwrap();
    let rest = line.trim().strip_prefix("tower-delta proxy: http://").unwrap_or_else(|| panic!("first line {line:?}"));
    let (addr, admin) = rest.split_once("/ admin http://").unwrap_or_else(|| panic!("first line {line:?}"));
    ProxyProcess { child, addr: addr.to_owned(), admin: admin.trim_end_matches('/').to_owned() }
}

/// Debian's nginx serving `root` on a loopback port, as a foreground process whose pid file,
/// logs and temporary directories all live in `dir`. Stopped when dropped.
pub struct Nginx {
    child: Child,
    pub addr: String,
    dir: PathBuf,
}

impl Drop for Nginx {
    /// SIGTERM, nginx's fast shutdown: the master stops its workers, which a SIGKILL of the
    /// master would leave running, orphaned, with the listening socket.
    fn drop(&mut self) {
        stop_nginx(&mut self.child);
    }
}

fn stop_nginx(child: &mut Child) {
    let _ = Command::new("kill").args(["-TERM", &child.id().to_string()]).status();
    let started = Instant::now();
    while started.elapsed() < Duration::from_secs(5) {
        if child.try_wait().ok().flatten().is_some() {
            return;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let _ = child.kill();
    let _ = child.wait();
}

impl Nginx {
    /// The error log, for failure messages.
    pub fn error_log(&self) -> String {
        std::fs::read_to_string(self.dir.join("error.log")).unwrap_or_default()
    }
}

fn nginx_binary() -> &'static str {
    for candidate in ["nginx", "/usr/sbin/nginx"] {
        if Command::new(candidate).arg("-v").output().is_ok_and(|o| o.status.success()) {
            return candidate;
        }
    }
    panic!("nginx is required for this test: apt-get install -y nginx (.ci/run does)");
}

/// A loopback port nothing listens on right now (bound, then released).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// Starts nginx with `root` as its document root, everything else in `dir`. `extra_http`
/// goes inside the `http` block, `extra_server` inside the `server` block.
pub fn nginx(dir: &Path, root: &Path, extra_server: &str) -> Nginx {
    let nginx = nginx_binary();
    for attempt in 0..5 {
        let port = free_port();
        let d = dir.display();
        let conf = format!(
            "worker_processes 1;\n\
             pid {d}/nginx.pid;\n\
             error_log {d}/error.log warn;\n\
             events {{ worker_connections 1024; }}\n\
             http {{\n\
                 access_log off;\n\
                 client_body_temp_path {d}/client_body;\n\
                 proxy_temp_path {d}/proxy;\n\
                 fastcgi_temp_path {d}/fastcgi;\n\
                 uwsgi_temp_path {d}/uwsgi;\n\
                 scgi_temp_path {d}/scgi;\n\
                 types {{ application/json json; model/x3d+xml x3d; image/png png; text/plain txt; }}\n\
                 default_type application/octet-stream;\n\
                 keepalive_requests 1000000;\n\
                 server {{\n\
                     listen 127.0.0.1:{port};\n\
                     root {root};\n\
                     {extra_server}\n\
                 }}\n\
             }}\n",
            root = root.display()
        );
        let path = dir.join("nginx.conf");
        std::fs::write(&path, conf).unwrap();
        let mut child = Command::new(nginx)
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
            .unwrap();
        let addr = format!("127.0.0.1:{port}");
        let started = Instant::now();
        while started.elapsed() < Duration::from_secs(5) {
            if let Some(status) = child.try_wait().unwrap() {
                // Most likely the port was taken between choosing and binding it: try another.
                let log = std::fs::read_to_string(dir.join("error.log")).unwrap_or_default();
                assert!(attempt < 4 && log.contains("in use"), "nginx exited with {status}: {log}");
                break;
            }
            if TcpStream::connect(&addr).is_ok() {
                return Nginx { child, addr, dir: dir.to_owned() };
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        stop_nginx(&mut child);
    }
    panic!("nginx did not start");
}

/// Everything the server sends in answer to `request` until it closes the connection.
pub fn exchange(addr: &str, request: &str) -> Vec<u8> {
    let mut stream = TcpStream::connect(addr).unwrap();
    stream.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    stream.write_all(request.as_bytes()).unwrap();
    let mut bytes = Vec::new();
    stream.read_to_end(&mut bytes).unwrap();
    bytes
}

/// `GET path` with `Host: host`, the `extra` header lines and `Connection: close`.
pub fn get(addr: &str, host: &str, path: &str, extra: &[String]) -> Wire {
    let mut request = format!("GET {path} HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n");
    for h in extra {
        request.push_str(h);
        request.push_str("\r\n");
    }
    request.push_str("\r\n");
    let wire = Wire::parse(&exchange(addr, &request));
    if let Some(length) = wire.header("content-length") {
        assert_eq!(wire.body.len(), length.parse::<usize>().unwrap(), "Content-Length matches the body");
    }
    wire
}

/// A value of the Prometheus text at `admin`'s `/metrics`.
pub fn metric(admin: &str, name: &str) -> u64 {
    let text = String::from_utf8(get(admin, "admin", "/metrics", &[]).body).unwrap();
    text.lines()
        .find_map(|l| l.strip_prefix(name)?.strip_prefix(' ')?.parse().ok())
        .unwrap_or_else(|| panic!("{name} in\n{text}"))
}

/// A persistent HTTP/1.1 connection: requests one after another, each response read by its
/// framing (Content-Length, chunked, or none for 304), so many requests share one socket.
pub struct KeepAlive {
    reader: BufReader<TcpStream>,
}

impl KeepAlive {
    pub fn connect(addr: &str) -> KeepAlive {
        let stream = TcpStream::connect(addr).unwrap();
        stream.set_nodelay(true).unwrap();
        stream.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
        KeepAlive { reader: BufReader::new(stream) }
    }

    /// `GET path` with `Host: host` and the `extra` header lines; the body comes de-chunked.
    pub fn get(&mut self, host: &str, path: &str, extra: &[String]) -> std::io::Result<Wire> {
        let mut request = format!("GET {path} HTTP/1.1\r\nHost: {host}\r\n");
        for h in extra {
            request.push_str(h);
            request.push_str("\r\n");
        }
        request.push_str("\r\n");
        self.reader.get_mut().write_all(request.as_bytes())?;
        self.read_response()
    }

    fn line(&mut self) -> std::io::Result<String> {
        let mut line = String::new();
        if self.reader.read_line(&mut line)? == 0 {
            return Err(std::io::ErrorKind::UnexpectedEof.into());
        }
        Ok(line.trim_end_matches(['\r', '\n']).to_owned())
    }

    fn read_response(&mut self) -> std::io::Result<Wire> {
        let bad = |what: &str| std::io::Error::new(std::io::ErrorKind::InvalidData, what.to_owned());
        let status_line = self.line()?;
        let status: u16 =
            status_line.split(' ').nth(1).and_then(|s| s.parse().ok()).ok_or_else(|| bad(&status_line))?;
        let mut headers = Vec::new();
        loop {
            let line = self.line()?;
            if line.is_empty() {
                break;
            }
            let (name, value) = line.split_once(':').ok_or_else(|| bad(&line))?;
            headers.push((name.to_owned(), value.trim().to_owned()));
        }
        let mut wire = Wire { status, headers, body: Vec::new() };
        if status == 304 || status == 204 || status < 200 {
            return Ok(wire);
        }
        if wire.header("transfer-encoding").is_some_and(|v| v.contains("chunked")) {
            loop {
                let size = usize::from_str_radix(self.line()?.split(';').next().unwrap_or("").trim(), 16)
                    .map_err(|_| bad("chunk size"))?;
                if size == 0 {
                    while !self.line()?.is_empty() {}
                    return Ok(wire);
                }
                let start = wire.body.len();
                wire.body.resize(start + size, 0);
                self.reader.read_exact(&mut wire.body[start..])?;
                self.line()?;
            }
        }
        let length: usize =
            wire.header("content-length").ok_or_else(|| bad("no length"))?.parse().map_err(|_| bad("length"))?;
        wire.body.resize(length, 0);
        self.reader.read_exact(&mut wire.body)?;
        Ok(wire)
    }
}
