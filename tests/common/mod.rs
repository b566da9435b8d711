//! What the wire tests share: an HTTP/1.1 response parsed from the bytes a socket returned, and
//! xdelta3 (which nobody here wrote) as the decoder of every delta.

#![allow(dead_code)]

/// A response as it came off the socket.
#[derive(Debug)]
pub struct Wire {
    pub status: u16,
    pub headers: Vec<(String, String)>,
    pub body: Vec<u8>,
}

impl Wire {
    /// Parses a whole response (the connection was read to its end); a chunked body is
    /// de-chunked.
    pub fn parse(bytes: &[u8]) -> Wire {
        let split = bytes.windows(4).position(|w| w == b"\r\n\r\n").expect("end of head");
        let head = std::str::from_utf8(&bytes[..split]).unwrap();
        let mut lines = head.split("\r\n");
        let status = lines.next().unwrap().split(' ').nth(1).unwrap().parse().unwrap();
        let headers: Vec<(String, String)> =
            lines.map(|l| l.split_once(':').unwrap()).map(|(n, v)| (n.to_owned(), v.trim().to_owned())).collect();
        let mut wire = Wire { status, headers, body: bytes[split + 4..].to_vec() };
        if wire.header("transfer-encoding").is_some_and(|v| v.contains("chunked")) {
            wire.body = dechunk(&wire.body);
        }
        wire
    }

    /// The first value of header `name`.
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers.iter().find(|(n, _)| n.eq_ignore_ascii_case(name)).map(|(_, v)| v.as_str())
    }

    /// Every value of header `name`, one per field line.
    pub fn all(&self, name: &str) -> Vec<&str> {
        self.headers.iter().filter(|(n, _)| n.eq_ignore_ascii_case(name)).map(|(_, v)| v.as_str()).collect()
    }
}

/// The payload of a chunked body.
pub fn dechunk(mut b: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    loop {
        let eol = b.windows(2).position(|w| w == b"\r\n").unwrap();
        let size = usize::from_str_radix(std::str::from_utf8(&b[..eol]).unwrap().trim(), 16).unwrap();
        b = &b[eol + 2..];
        if size == 0 {
            return out;
        }
        out.extend_from_slice(&b[..size]);
        b = &b[size + 2..];
    }
}

/// Runs `xdelta3 ARGS -s SOURCE INPUT OUTPUT` on bytes in a scratch directory; the output.
fn xdelta3(args: &[&str], source: &[u8], input: &[u8]) -> Vec<u8> {
    let dir = std::env::temp_dir().join(format!(
        "tower-delta-xdelta3-{}-{:?}",
        std::process::id(),
        std::thread::current().id()
    ));
    std::fs::create_dir_all(&dir).unwrap();
    let (s, i, o) = (dir.join("source"), dir.join("input"), dir.join("output"));
    std::fs::write(&s, source).unwrap();
    std::fs::write(&i, input).unwrap();
    let status = std::process::Command::new("xdelta3").args(args).args(["-f", "-s"]).arg(&s).arg(&i).arg(&o).status();
    assert!(status.is_ok_and(|s| s.success()), "xdelta3 {args:?} must be installed and succeed");
    let out = std::fs::read(&o).unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    out
}

/// Applies a VCDIFF delta to `base` with `xdelta3 -d`.
pub fn xdelta3_apply(base: &[u8], delta: &[u8]) -> Vec<u8> {
    xdelta3(&["-d"], base, delta)
}

/// Applies a VCDIFF delta to `base` with Google's open-vcdiff (`vcdiff decode`, built by
/// `tests/peers/open-vcdiff.sh`), which also reads its own interleaved and checksummed `S`
/// form: SDCH's, which Chromium decoded with this library.
pub fn open_vcdiff_apply(base: &[u8], delta: &[u8]) -> Vec<u8> {
    let exe = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/peers/open-vcdiff/bin/vcdiff");
    assert!(exe.exists(), "open-vcdiff is required: bash tests/peers/open-vcdiff.sh (.ci/run does)");
    let dir = Scratch::new("open-vcdiff");
    let (s, d, o) = (dir.file("source", base), dir.file("delta", delta), dir.0.join("output"));
    let run = std::process::Command::new(exe)
        .args(["decode", "-dictionary"])
        .arg(&s)
        .arg("-delta")
        .arg(&d)
        .arg("-target")
        .arg(&o)
        .output()
        .unwrap();
    assert!(run.status.success(), "open-vcdiff decode failed: {}", String::from_utf8_lossy(&run.stderr));
    std::fs::read(&o).unwrap()
}

/// The delta `xdelta3 -9` makes from `base` to `target`, in the strict RFC 3284 form we write
/// (`-S none -A -n`): the peer our deltas' sizes are held to.
pub fn xdelta3_encode(base: &[u8], target: &[u8]) -> Vec<u8> {
    xdelta3(&["-9", "-S", "none", "-A", "-n", "-e"], base, target)
}

/// LOD `n` of a made-up model: LOD n+1 repeats most of LOD n, as aligned LODs do.
pub fn lod(n: u32) -> Vec<u8> {
    let mut body = String::from("<X3D><Scene><Shape><IndexedFaceSet coordIndex=\"");
    for i in 0..1500 + n * 300 {
        body.push_str(&format!("{} {} {} -1 ", i, i + 1, (i * 7) % 3000));
    }
    body.push_str("\"><Coordinate point=\"");
    for i in 0..1000 + n * 200 {
        body.push_str(&format!("{:.4} {:.4} {:.4} ", (i as f64).sin(), (i as f64).cos(), i as f64 * 0.001));
    }
    body.push_str("\"/></IndexedFaceSet></Shape></Scene></X3D>");
    body.into_bytes()
}

/// A temporary directory, removed when dropped.
pub struct Scratch(pub std::path::PathBuf);

impl Scratch {
    pub fn new(tag: &str) -> Scratch {
        static NEXT: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
        let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let dir = std::env::temp_dir().join(format!("tower-delta-dict-{tag}-{}-{n}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        Scratch(dir)
    }
    pub fn file(&self, name: &str, bytes: &[u8]) -> std::path::PathBuf {
        let p = self.0.join(name);
        std::fs::write(&p, bytes).unwrap();
        p
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Deterministic pseudo-random bytes (the high bytes of a 64-bit LCG).
pub fn lcg_bytes(seed: u64, len: usize) -> Vec<u8> {
    let mut s = seed;
    (0..len)
        .map(|_| {
            s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            (s >> 56) as u8
        })
        .collect()
}
pub mod dictionary_peers;
pub mod sdch_peer;
