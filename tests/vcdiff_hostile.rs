//! Hostile input: thousands of mutated and truncated deltas, and the classic allocation bombs.
//! The decoder must answer each with a result (never a panic), within the configured limits.
//! The fuzz target in `fuzz/` explores the same property with coverage guidance.

use tower_delta::vcdiff::{DecodeError, Decoder, DecoderConfig, Encoder, Format, decode_with_config};

struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

fn seeds() -> Vec<(Vec<u8>, Vec<u8>)> {
    let source = b"<Coordinate point=\"0.1 0.2 0.3 0.4 0.5 0.6\"/> coordIndex=\"0 1 2 -1 3 4 5 -1\" ".repeat(40);
    let mut target = source.clone();
    target.splice(300..340, b"-0.000000 1.000000 2.500000 ".iter().copied());
    target.extend_from_slice(&[7u8; 300]);
    let mut out = Vec::new();
    for format in [
        Format::Rfc3284,
        Format::Xdelta3Checksum,
        Format::OpenVcdiff { interleaved: true, checksum: true },
        Format::OpenVcdiff { interleaved: false, checksum: false },
    ] {
        out.push((source.clone(), Encoder::new().format(format).window_size(1024).encode(&source, &target)));
    }
    out.push((Vec::new(), Encoder::new().encode(b"", &target)));
    out
}

/// Decodes with tight limits; checks the limits hold for whatever comes out.
fn check(source: &[u8], delta: &[u8], config: &DecoderConfig) {
    if let Ok(out) = decode_with_config(source, delta, config) {
        assert!(out.len() as u64 <= config.output_limit());
    }
    // The streaming path must agree with the one-shot path on every input.
    let mut decoder = Decoder::with_config(source, config.clone());
    let mut streamed = Vec::new();
    let mut failed = false;
    for piece in delta.chunks(97) {
        match decoder.push(piece) {
            Ok(out) => streamed.extend_from_slice(out),
            Err(_) => {
                failed = true;
                break;
            }
        }
    }
    let whole = decode_with_config(source, delta, config);
    if failed {
        assert!(whole.is_err());
    } else {
        match decoder.finish() {
            Ok(out) => {
                assert_eq!(whole.as_ref(), Ok(&out));
                assert_eq!(streamed, out);
            }
            Err(_) => assert!(whole.is_err()),
        }
    }
}

#[test]
fn thousands_of_mutated_deltas_never_panic() {
    let config = DecoderConfig::default().max_window_size(1 << 16).max_output_size(1 << 18);
    let mut rng = Rng(0x9E37_79B9_7F4A_7C15);
    let mut decoded_ok = 0;
    for (source, delta) in seeds() {
        for _ in 0..1500 {
            let mut d = delta.clone();
            match rng.below(4) {
                0 => {
                    for _ in 0..1 + rng.below(4) {
                        let i = rng.below(d.len());
                        d[i] ^= 1 << rng.below(8);
                    }
                }
                1 => {
                    let i = rng.below(d.len());
                    d[i] = rng.next() as u8;
                }
                2 => {
                    let i = rng.below(d.len());
                    let n = 1 + rng.below(8);
                    let bytes: Vec<u8> = (0..n).map(|_| rng.next() as u8).collect();
                    d.splice(i..i, bytes);
                }
                _ => {
                    let i = rng.below(d.len());
                    let n = rng.below(8).min(d.len() - i);
                    d.drain(i..i + n);
                }
            }
            check(&source, &d, &config);
            if decode_with_config(&source, &d, &config).is_ok() {
                decoded_ok += 1;
            }
        }
    }
    // Some mutations (inside literal data) still decode: the test really reaches the interpreter.
    assert!(decoded_ok > 0);
}

/// VCDIFF has no end marker: a delta cut exactly between windows is a valid, shorter delta
/// (HTTP framing must catch that). Every other cut is an error, and no cut yields bytes that
/// are not a prefix of the real output.
#[test]
fn truncation_is_an_error_except_between_windows() {
    let config = DecoderConfig::default();
    for (source, delta) in seeds() {
        let full = decode_with_config(&source, &delta, &config).unwrap();
        let mut boundaries = 0;
        for len in 0..delta.len() {
            if let Ok(out) = decode_with_config(&source, &delta[..len], &config) {
                assert!(full.starts_with(&out) && out.len() < full.len(), "cut at {len} gave other bytes");
                boundaries += 1;
            }
        }
        let windows = full.len().div_ceil(1024).max(1);
        assert!(boundaries <= windows, "{boundaries} valid cuts for {windows} windows");
    }
}

#[test]
fn random_bytes_after_a_valid_header_never_panic() {
    let config = DecoderConfig::default().max_window_size(1 << 16).max_output_size(1 << 18);
    let mut rng = Rng(42);
    for _ in 0..5000 {
        let mut d = vec![0xD6, 0xC3, 0xC4, if rng.below(2) == 0 { 0 } else { b'S' }, (rng.below(8)) as u8];
        let n = rng.below(64);
        d.extend((0..n).map(|_| rng.next() as u8));
        check(b"some source bytes to copy from", &d, &config);
    }
}

#[test]
fn allocation_bombs_are_refused_before_allocating() {
    // One window declaring a target of 4 GiB, VCD_SOURCE over an empty source, and a window
    // declaring a delta of 2^62 bytes: none may allocate.
    let huge_target = [0xD6, 0xC3, 0xC4, 0, 0, 0, 0x09, 0x90, 0x80, 0x80, 0x80, 0x00, 0, 0, 0, 0];
    assert_eq!(
        decode_with_config(b"", &huge_target, &DecoderConfig::default()),
        Err(DecodeError::WindowTooLarge { size: 4 << 30, limit: 64 << 20 })
    );
    // delta length 2^56, target length 5: refused on these bytes, nothing is buffered.
    let huge_delta = [0xD6, 0xC3, 0xC4, 0, 0, 0, 0x81, 0x80, 0x80, 0x80, 0x80, 0x80, 0x80, 0x80, 0x00, 0x05];
    assert!(matches!(
        decode_with_config(b"", &huge_delta, &DecoderConfig::default()),
        Err(DecodeError::DeltaTooLarge { size: 0x0100_0000_0000_0000, .. })
    ));
    let bad_segment = [0xD6, 0xC3, 0xC4, 0, 0, 0x01, 0x05, 0x00, 0x05, 0x00, 0, 0, 0, 0];
    assert_eq!(
        decode_with_config(b"abc", &bad_segment, &DecoderConfig::default()),
        Err(DecodeError::SegmentOutOfRange)
    );
    // A stream of continuation bytes is an overflow, not a wait for more input.
    let mut endless = vec![0xD6, 0xC3, 0xC4, 0, 0, 0];
    endless.extend_from_slice(&[0xFF; 16]);
    let mut decoder = Decoder::new(&b""[..]);
    assert_eq!(decoder.push(&endless), Err(DecodeError::IntegerOverflow));
}
