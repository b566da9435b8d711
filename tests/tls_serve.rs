//! `tower-delta serve` over TLS, as a process on a loopback port: PEM files and
//! `--tls-self-signed`, HTTP/1.1 and h2 chosen by ALPN, spoken to by a rustls client and by curl
//! (OpenSSL, which nobody here wrote); bad certificate and key files; plain HTTP, idle and
//! half-finished handshakes; SIGTERM.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdout, Command, Output, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use base64::Engine as _;
use bytes::Bytes;
use http_body_util::{BodyExt, Empty};
use hyper_util::rt::{TokioExecutor, TokioIo};
use rustls::client::danger::{HandshakeSignatureValid, ServerCertVerified, ServerCertVerifier};
use rustls::pki_types::{CertificateDer, ServerName, UnixTime};
use rustls::{ClientConfig, DigitallySignedStruct, SignatureScheme};
use sha2::{Digest, Sha256};

mod common;
use common::Scratch;

struct Server {
    child: Child,
    addr: String,
    spki_sha256: String,
    // Kept open: the server's later log lines must not meet a closed pipe.
    _stdout: BufReader<ChildStdout>,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn suzanne() -> String {
    format!("suzanne={}", Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/models/suzanne/dlod").display())
}

fn bin() -> Command {
    let mut command = Command::new(env!("CARGO_BIN_EXE_tower-delta"));
    command
        .args(["serve", "--listen", "127.0.0.1:0", "--model", &suzanne()])
        .env("RUST_LOG", "warn")
        .env("TOWER_DELTA_PREPARE", "off");
    command
}

/// Starts the server and reads its two start-up lines: the https URL and the SPKI hash.
fn start(args: &[&str]) -> Server {
    let mut child = bin().args(args).stdout(Stdio::piped()).spawn().unwrap();
    let mut stdout = BufReader::new(child.stdout.take().unwrap());
    let mut line = String::new();
    stdout.read_line(&mut line).unwrap();
    let addr = line.trim().strip_prefix("tower-delta serve: https://").and_then(|a| a.strip_suffix('/'));
    let addr = addr.unwrap_or_else(|| panic!("unexpected first line {line:?}")).to_owned();
    line.clear();
    stdout.read_line(&mut line).unwrap();
    let spki_sha256 = line.trim().strip_prefix("tower-delta serve: spki-sha256 ");
    let spki_sha256 = spki_sha256.unwrap_or_else(|| panic!("unexpected second line {line:?}")).to_owned();
    Server { child, addr, spki_sha256, _stdout: stdout }
}

impl Server {
    fn port(&self) -> &str {
        self.addr.rsplit_once(':').unwrap().1
    }

    fn still_running(&mut self) -> bool {
        self.child.try_wait().unwrap().is_none()
    }
}

/// A certificate for `localhost` and `127.0.0.1` written as PEM files, and its SPKI hash as
/// rcgen serialised the public key.
struct Pem {
    cert: PathBuf,
    key: PathBuf,
    der: CertificateDer<'static>,
    spki_sha256: String,
}

fn make_pem(dir: &Scratch, tag: &str) -> Pem {
    let key = rcgen::KeyPair::generate().unwrap();
    let names = vec!["localhost".to_owned(), "127.0.0.1".to_owned()];
    let cert = rcgen::CertificateParams::new(names).unwrap().self_signed(&key).unwrap();
    let spki = rcgen::PublicKeyData::subject_public_key_info(&key);
    Pem {
        cert: dir.file(&format!("{tag}.crt"), cert.pem().as_bytes()),
        key: dir.file(&format!("{tag}.key"), key.serialize_pem().as_bytes()),
        der: cert.der().clone(),
        spki_sha256: b64(&Sha256::digest(spki)),
    }
}

fn b64(bytes: &[u8]) -> String {
    base64::engine::general_purpose::STANDARD.encode(bytes)
}

fn path_args<'a>(cert: &'a Path, key: &'a Path) -> [&'a str; 4] {
    ["--tls-cert", cert.to_str().unwrap(), "--tls-key", key.to_str().unwrap()]
}

#[allow(deprecated)] // rustls 0.23.48 deprecates ring for lacking post-quantum key exchange
fn provider() -> Arc<rustls::crypto::CryptoProvider> {
    Arc::new(rustls::crypto::ring::default_provider())
}

fn trusting(cert: &CertificateDer<'static>) -> ClientConfig {
    let mut roots = rustls::RootCertStore::empty();
    roots.add(cert.clone()).unwrap();
    ClientConfig::builder_with_provider(provider())
        .with_safe_default_protocol_versions()
        .unwrap()
        .with_root_certificates(roots)
        .with_no_client_auth()
}

/// Accepts exactly the certificates whose SubjectPublicKeyInfo hashes to `spki_sha256`, as
/// Chromium's `--ignore-certificate-errors-spki-list` does, and keeps the last one presented.
#[derive(Debug)]
struct PinnedSpki {
    spki_sha256: String,
    seen: Mutex<Option<CertificateDer<'static>>>,
    provider: Arc<rustls::crypto::CryptoProvider>,
}

impl ServerCertVerifier for PinnedSpki {
    fn verify_server_cert(
        &self,
        end_entity: &CertificateDer<'_>,
        _intermediates: &[CertificateDer<'_>],
        _server_name: &ServerName<'_>,
        _ocsp_response: &[u8],
        _now: UnixTime,
    ) -> Result<ServerCertVerified, rustls::Error> {
        *self.seen.lock().unwrap() = Some(end_entity.clone().into_owned());
        let parsed = webpki::EndEntityCert::try_from(end_entity)
            .map_err(|_| rustls::Error::InvalidCertificate(rustls::CertificateError::BadEncoding))?;
        if b64(&Sha256::digest(parsed.subject_public_key_info().as_ref())) == self.spki_sha256 {
            Ok(ServerCertVerified::assertion())
        } else {
            Err(rustls::Error::InvalidCertificate(rustls::CertificateError::ApplicationVerificationFailure))
        }
    }

    fn verify_tls12_signature(
        &self,
        message: &[u8],
        cert: &CertificateDer<'_>,
        dss: &DigitallySignedStruct,
    ) -> Result<HandshakeSignatureValid, rustls::Error> {
        rustls::crypto::verify_tls12_signature(message, cert, dss, &self.provider.signature_verification_algorithms)
    }

    fn verify_tls13_signature(
        &self,
        message: &[u8],
        cert: &CertificateDer<'_>,
        dss: &DigitallySignedStruct,
    ) -> Result<HandshakeSignatureValid, rustls::Error> {
        rustls::crypto::verify_tls13_signature(message, cert, dss, &self.provider.signature_verification_algorithms)
    }

    fn supported_verify_schemes(&self) -> Vec<SignatureScheme> {
        self.provider.signature_verification_algorithms.supported_schemes()
    }
}

fn pinned(spki_sha256: &str) -> (ClientConfig, Arc<PinnedSpki>) {
    let verifier =
        Arc::new(PinnedSpki { spki_sha256: spki_sha256.to_owned(), seen: Mutex::new(None), provider: provider() });
    let config = ClientConfig::builder_with_provider(provider())
        .with_safe_default_protocol_versions()
        .unwrap()
        .dangerous()
        .with_custom_certificate_verifier(verifier.clone())
        .with_no_client_auth();
    (config, verifier)
}

/// What one TLS connection got: the ALPN protocol and, per path, status, version and body.
#[derive(Debug)]
struct Fetched {
    alpn: Vec<u8>,
    responses: Vec<(u16, http::Version, Bytes)>,
}

/// Connects, offers `alpn`, and GETs each path on the one connection.
async fn fetch(
    addr: &str,
    mut config: ClientConfig,
    name: &str,
    alpn: &[&[u8]],
    paths: &[&str],
) -> Result<Fetched, std::io::Error> {
    config.alpn_protocols = alpn.iter().map(|p| p.to_vec()).collect();
    let tcp = tokio::net::TcpStream::connect(addr).await?;
    let server_name = ServerName::try_from(name.to_owned()).unwrap();
    let stream = tokio_rustls::TlsConnector::from(Arc::new(config)).connect(server_name, tcp).await?;
    let negotiated = stream.get_ref().1.alpn_protocol().unwrap_or_default().to_vec();
    let io = TokioIo::new(stream);
    let mut responses = Vec::new();
    if negotiated == b"h2" {
        let (mut sender, connection) = hyper::client::conn::http2::handshake(TokioExecutor::new(), io).await.unwrap();
        tokio::spawn(connection);
        for path in paths {
            let request = http::Request::get(format!("https://localhost{path}")).body(Empty::<Bytes>::new()).unwrap();
            let response = sender.send_request(request).await.unwrap();
            let (status, version) = (response.status().as_u16(), response.version());
            responses.push((status, version, response.into_body().collect().await.unwrap().to_bytes()));
        }
    } else {
        let (mut sender, connection) = hyper::client::conn::http1::handshake(io).await.unwrap();
        tokio::spawn(connection);
        for path in paths {
            let request = http::Request::get(*path).header("host", "localhost").body(Empty::<Bytes>::new()).unwrap();
            let response = sender.send_request(request).await.unwrap();
            let (status, version) = (response.status().as_u16(), response.version());
            responses.push((status, version, response.into_body().collect().await.unwrap().to_bytes()));
        }
    }
    Ok(Fetched { alpn: negotiated, responses })
}

const PATHS: [&str; 2] = ["/models", "/models/suzanne/lod/lod030"];

fn assert_models_and_a_lod(fetched: &Fetched, version: http::Version) {
    let [(s1, v1, models), (s2, v2, lod)] = fetched.responses.as_slice() else { panic!("{fetched:?}") };
    assert_eq!((*s1, *v1, *s2, *v2), (200, version, 200, version));
    let json: serde_json::Value = serde_json::from_slice(models).unwrap();
    assert_eq!(json[0]["id"], "suzanne");
    let lod = std::str::from_utf8(lod).unwrap();
    assert!(lod.contains("<X3D") && lod.contains("coordIndex"), "an X3D LOD: {}", &lod[..lod.len().min(200)]);
}

#[tokio::test]
async fn pem_files_serve_http1_and_h2_to_a_client_trusting_the_certificate() {
    let dir = Scratch::new("tls-pem");
    let pem = make_pem(&dir, "server");
    let server = start(&path_args(&pem.cert, &pem.key));
    // The hash the server printed is of the key rcgen put in the certificate.
    assert_eq!(server.spki_sha256, pem.spki_sha256);

    let h1 = fetch(&server.addr, trusting(&pem.der), "localhost", &[b"http/1.1"], &PATHS).await.unwrap();
    assert_eq!(h1.alpn, b"http/1.1");
    assert_models_and_a_lod(&h1, http::Version::HTTP_11);

    let h2 = fetch(&server.addr, trusting(&pem.der), "localhost", &[b"h2", b"http/1.1"], &PATHS).await.unwrap();
    assert_eq!(h2.alpn, b"h2");
    assert_models_and_a_lod(&h2, http::Version::HTTP_2);

    // The same certificate by its IP name.
    let by_ip = fetch(&server.addr, trusting(&pem.der), "127.0.0.1", &[b"h2"], &PATHS[..1]).await.unwrap();
    assert_eq!(by_ip.responses[0].0, 200);

    // A client that does not trust this certificate is refused it.
    let other = make_pem(&dir, "other");
    let refused = fetch(&server.addr, trusting(&other.der), "localhost", &[b"h2"], &PATHS[..1]).await;
    assert!(refused.is_err(), "{refused:?}");
}

#[tokio::test]
async fn a_self_signed_certificate_is_trusted_by_its_printed_spki_hash_and_nothing_else() {
    let mut server = start(&["--tls-self-signed"]);
    assert_eq!(base64::engine::general_purpose::STANDARD.decode(&server.spki_sha256).unwrap().len(), 32);

    let (config, verifier) = pinned(&server.spki_sha256);
    let h2 = fetch(&server.addr, config.clone(), "localhost", &[b"h2", b"http/1.1"], &PATHS).await.unwrap();
    assert_eq!(h2.alpn, b"h2");
    assert_models_and_a_lod(&h2, http::Version::HTTP_2);
    let h1 = fetch(&server.addr, config, "localhost", &[b"http/1.1"], &PATHS).await.unwrap();
    assert_models_and_a_lod(&h1, http::Version::HTTP_11);

    // Pinned to any other key, the handshake fails.
    let other = b64(&Sha256::digest(b"some other key"));
    let refused = fetch(&server.addr, pinned(&other).0, "localhost", &[b"h2"], &PATHS[..1]).await;
    let error = refused.unwrap_err();
    assert!(error.to_string().contains("invalid peer certificate"), "{error}");

    // The certificate names the three loopback hosts, and only them.
    let cert = verifier.seen.lock().unwrap().clone().unwrap();
    for name in ["localhost", "127.0.0.1", "::1"] {
        let fetched = fetch(&server.addr, trusting(&cert), name, &[b"h2"], &PATHS[..1]).await;
        assert_eq!(fetched.unwrap().responses[0].0, 200, "{name}");
    }
    let error = fetch(&server.addr, trusting(&cert), "example.com", &[b"h2"], &PATHS[..1]).await.unwrap_err();
    assert!(error.to_string().contains("not valid for name"), "{error}");
    assert!(server.still_running());

    // A new start makes a new key.
    assert_ne!(start(&["--tls-self-signed"]).spki_sha256, server.spki_sha256);
}

/// curl's exit code, the HTTP version it used and the body.
fn curl(args: &[&str]) -> (i32, String) {
    let output = Command::new("curl")
        .args(["--silent", "--show-error", "--max-time", "20", "--write-out", "\n%{http_version} %{http_code}"])
        .args(args)
        .output()
        .expect("curl must be installed (Debian: apt-get install curl)");
    (output.status.code().unwrap_or(-1), String::from_utf8_lossy(&output.stdout).into_owned())
}

#[test]
fn curl_with_openssl_agrees_on_the_certificate_the_alpn_and_the_spki_hash() {
    let dir = Scratch::new("tls-curl");
    let pem = make_pem(&dir, "server");
    let server = start(&path_args(&pem.cert, &pem.key));
    let url = format!("https://localhost:{}/models/suzanne/lod/lod030", server.port());
    let resolve = format!("localhost:{}:127.0.0.1", server.port());
    let cacert = pem.cert.to_str().unwrap();
    for (flag, version) in [("--http1.1", "1.1"), ("--http2", "2")] {
        let (code, out) = curl(&["--cacert", cacert, "--resolve", &resolve, flag, &url]);
        assert_eq!(code, 0, "{out}");
        assert!(
            out.contains("<X3D") && out.ends_with(&format!("\n{version} 200")),
            "{flag}: {}",
            &out[out.len() - 20..]
        );
    }
    let other = make_pem(&dir, "other");
    let (code, _) = curl(&["--cacert", other.cert.to_str().unwrap(), "--resolve", &resolve, &url]);
    assert_eq!(code, 60, "curl refuses a certificate its CA file does not vouch for");

    // curl's --pinnedpubkey takes the same base64 SHA-256 of the SubjectPublicKeyInfo as
    // Chromium's --ignore-certificate-errors-spki-list: OpenSSL computes it here, not us.
    let signed = start(&["--tls-self-signed"]);
    let url = format!("https://127.0.0.1:{}/models", signed.port());
    let pin = format!("sha256//{}", signed.spki_sha256);
    let (code, out) = curl(&["--insecure", "--pinnedpubkey", &pin, &url]);
    assert_eq!(code, 0, "{out}");
    assert!(out.contains("\"suzanne\"") && out.ends_with("\n2 200"), "{out}");
    let wrong = format!("sha256//{}", pem.spki_sha256);
    let (code, _) = curl(&["--insecure", "--pinnedpubkey", &wrong, &url]);
    assert_eq!(code, 90, "CURLE_SSL_PINNEDPUBKEYNOTMATCH");
}

#[test]
fn keys_in_pkcs1_and_sec1_as_openssl_writes_them_are_accepted() {
    let dir = Scratch::new("tls-openssl");
    let openssl = |args: &[&str]| {
        let status = Command::new("openssl").args(args).current_dir(&dir.0).stderr(Stdio::null()).status();
        assert!(status.expect("openssl must be installed").success(), "openssl {args:?}");
    };
    let san = "subjectAltName=DNS:localhost,IP:127.0.0.1";
    let rsa: &[&str] = &["-newkey", "rsa:2048"];
    let ec: &[&str] = &["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256"];
    // OpenSSL 3 writes PKCS#8; `rsa -traditional` turns it into PKCS#1 and `ec` into SEC1.
    for (newkey, convert, marker) in [
        (rsa, &["rsa", "-traditional"][..], "-----BEGIN RSA PRIVATE KEY-----"),
        (ec, &["ec"][..], "-----BEGIN EC PRIVATE KEY-----"),
    ] {
        let mut req = vec!["req", "-x509", "-nodes", "-days", "2", "-subj", "/CN=localhost", "-addext", san];
        req.extend(newkey);
        req.extend(["-keyout", "pkcs8.key", "-out", "server.crt"]);
        openssl(&req);
        openssl(&[convert, &["-in", "pkcs8.key", "-out", "traditional.key"]].concat());
        let key = dir.0.join("traditional.key");
        assert!(std::fs::read_to_string(&key).unwrap().starts_with(marker));
        let server = start(&path_args(&dir.0.join("server.crt"), &key));
        let url = format!("https://localhost:{}/models", server.port());
        let resolve = format!("localhost:{}:127.0.0.1", server.port());
        let (code, out) = curl(&["--cacert", dir.0.join("server.crt").to_str().unwrap(), "--resolve", &resolve, &url]);
        assert_eq!(code, 0, "{marker}: {out}");
        assert!(out.ends_with("\n2 200"), "{marker}: {out}");
    }
}

/// Runs a server that should refuse to start, killing it if it has not exited in 30 s.
fn run_to_exit(args: &[&str]) -> Output {
    let mut child = bin().args(args).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
    let deadline = Instant::now() + Duration::from_secs(30);
    while child.try_wait().unwrap().is_none() {
        if Instant::now() > deadline {
            let _ = child.kill();
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child.wait_with_output().unwrap()
}

fn assert_refused(args: &[&str], code: i32, wanted: &[&str]) {
    let output = run_to_exit(args);
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert_eq!(output.status.code(), Some(code), "{args:?}: {stderr}");
    for w in wanted {
        assert!(stderr.contains(w), "{args:?}: expected {w:?} in {stderr}");
    }
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(output.stdout.is_empty(), "no start-up line: {}", String::from_utf8_lossy(&output.stdout));
}

#[test]
fn bad_certificate_and_key_files_are_named_in_a_clear_error() {
    let dir = Scratch::new("tls-bad");
    let pem = make_pem(&dir, "server");
    let other = make_pem(&dir, "other");
    let missing = dir.0.join("missing.pem");
    let garbage = dir.file("garbage.pem", b"this is not a certificate\n");
    let bad_base64 = dir.file("bad64.pem", b"-----BEGIN CERTIFICATE-----\n%%%%\n-----END CERTIFICATE-----\n");
    let not_x509 = dir.file("notx509.pem", b"-----BEGIN CERTIFICATE-----\naGVsbG8=\n-----END CERTIFICATE-----\n");
    let s = |p: &Path| p.to_str().unwrap().to_owned();
    let (cert, key) = (s(&pem.cert), s(&pem.key));

    let flag = |f: &str, p: &Path| format!("{f} {}", p.display());
    assert_refused(&path_args(&missing, &pem.key), 1, &[&flag("--tls-cert", &missing), "No such file"]);
    assert_refused(&path_args(&pem.cert, &missing), 1, &[&flag("--tls-key", &missing), "No such file"]);
    assert_refused(&path_args(&garbage, &pem.key), 1, &[&flag("--tls-cert", &garbage), "no PEM CERTIFICATE"]);
    assert_refused(&path_args(&bad_base64, &pem.key), 1, &[&flag("--tls-cert", &bad_base64), "not valid PEM"]);
    assert_refused(&path_args(&not_x509, &pem.key), 1, &[&flag("--tls-cert", &not_x509), "not X.509"]);
    assert_refused(&path_args(&pem.cert, &garbage), 1, &[&flag("--tls-key", &garbage), "no PEM PRIVATE KEY"]);
    // A certificate given as the key, and a key that is not the certificate's.
    assert_refused(&path_args(&pem.cert, &pem.cert), 1, &[&flag("--tls-key", &pem.cert)]);
    assert_refused(
        &path_args(&pem.cert, &other.key),
        1,
        &[&flag("--tls-cert", &pem.cert), &flag("--tls-key", &other.key), "not the certificate's"],
    );

    // Flag combinations clap rules out (exit 2, usage error).
    assert_refused(&["--tls-cert", &cert], 2, &["--tls-key"]);
    assert_refused(&["--tls-key", &key], 2, &["--tls-cert"]);
    assert_refused(&["--tls-self-signed", "--tls-cert", &cert, "--tls-key", &key], 2, &["cannot be used with"]);
    assert_refused(&["--tls-self-signed", "--tls-handshake-timeout", "0"], 2, &["--tls-handshake-timeout"]);
}

#[test]
fn plain_http_idle_and_stalled_handshakes_do_not_hurt_the_server() {
    let mut server = start(&["--tls-self-signed", "--tls-handshake-timeout", "1"]);

    // Plain HTTP to the TLS port: a TLS alert (content type 21) or a closed connection, never
    // an HTTP response, and the server lives on.
    let mut plain = TcpStream::connect(&server.addr).unwrap();
    plain.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    plain.write_all(b"GET /models HTTP/1.1\r\nHost: localhost\r\n\r\n").unwrap();
    let mut reply = Vec::new();
    let _ = plain.read_to_end(&mut reply);
    assert!(reply.is_empty() || reply[0] == 21, "{reply:?}");

    // A connection that never says anything, and one that stops inside its ClientHello, are
    // closed once the handshake timeout passes.
    let idle = TcpStream::connect(&server.addr).unwrap();
    let mut stalled = TcpStream::connect(&server.addr).unwrap();
    stalled.write_all(&[0x16, 0x03, 0x01, 0x02, 0x00, 0x01]).unwrap();
    let started = Instant::now();
    for mut stream in [idle, stalled] {
        stream.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
        let mut buf = [0u8; 64];
        let read = stream.read(&mut buf);
        assert!(
            matches!(read, Ok(0)) || read.as_ref().is_err_and(|e| e.kind() == std::io::ErrorKind::ConnectionReset),
            "closed by the server, not timed out: {read:?}"
        );
    }
    let waited = started.elapsed();
    assert!(waited >= Duration::from_millis(800) && waited < Duration::from_secs(8), "{waited:?}");

    assert!(server.still_running());
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    let fetched = rt.block_on(fetch(&server.addr, pinned(&server.spki_sha256).0, "localhost", &[b"h2"], &PATHS));
    assert_models_and_a_lod(&fetched.unwrap(), http::Version::HTTP_2);
}

#[cfg(unix)]
#[tokio::test]
async fn sigterm_closes_idle_connections_and_exits_without_waiting_out_the_grace() {
    let mut server = start(&["--tls-self-signed", "--tls-handshake-timeout", "60", "--shutdown-grace", "60"]);
    // An idle h2 connection after a request, and a TCP connection still in its handshake.
    let mut config = pinned(&server.spki_sha256).0;
    config.alpn_protocols = vec![b"h2".to_vec()];
    let tcp = tokio::net::TcpStream::connect(&server.addr).await.unwrap();
    let tls = tokio_rustls::TlsConnector::from(Arc::new(config))
        .connect(ServerName::try_from("localhost").unwrap(), tcp)
        .await
        .unwrap();
    let (mut sender, connection) =
        hyper::client::conn::http2::handshake(TokioExecutor::new(), TokioIo::new(tls)).await.unwrap();
    let h2 = tokio::spawn(connection);
    let request = http::Request::get("https://localhost/models").body(Empty::<Bytes>::new()).unwrap();
    assert_eq!(sender.send_request(request).await.unwrap().status(), 200);
    let _handshaking = TcpStream::connect(&server.addr).unwrap();

    let started = Instant::now();
    let pid = server.child.id().to_string();
    assert!(Command::new("kill").args(["-TERM", &pid]).status().unwrap().success());
    let status = tokio::task::spawn_blocking(move || {
        let status = server.child.wait().unwrap();
        (server, status)
    });
    let (_server, status) = tokio::time::timeout(Duration::from_secs(20), status).await.unwrap().unwrap();
    assert!(status.success(), "{status:?}");
    assert!(started.elapsed() < Duration::from_secs(10), "{:?}", started.elapsed());
    // The server said goodbye on the h2 connection rather than dropping it.
    let ended = tokio::time::timeout(Duration::from_secs(5), h2).await.unwrap().unwrap();
    assert!(ended.is_ok(), "{ended:?}");
}
