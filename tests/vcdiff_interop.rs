//! VCDIFF interoperability with implementations we did not write: xdelta3 (the Debian
//! package), Google's open-vcdiff 0.8.4 (its `vcdiff` command line, built from source by
//! `tests/peers/open-vcdiff.sh`) and the npm `@ably/vcdiff-decoder` (run by Node from
//! `tests/peers`, installed by `npm ci --prefix tests/peers`). Every check compares bytes;
//! exit codes alone are never trusted.
//!
//! The `vcdiff-decoder` crate (1.0.0) is not used: its default code table orders the ADD+COPY
//! opcodes 163–234 by ADD size before COPY mode, against RFC 3284 §5.6, so it misdecodes
//! opcode 166 (ADD 2 + COPY 4, mode 0) from any conforming encoder, xdelta3's included.
//!
//! Inputs are the LOD files of `../shared/models` (whole X3D files and their `coordIndex` and
//! `point` texts, consecutive LODs) and generated edge cases.

use std::path::{Path, PathBuf};
use std::process::Command;

mod common;
use common::{Scratch, lcg_bytes};
use tower_delta::vcdiff::{DecodeError, DecoderConfig, Encoder, Format, decode, decode_with_config};

const LODS: [&str; 6] = ["lod030", "lod040", "lod060", "lod070", "lod090", "lod100"];

fn models() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/models")
}

fn attribute(doc: &[u8], name: &str) -> Vec<u8> {
    let key = format!(" {name}=\"");
    let text = std::str::from_utf8(doc).unwrap();
    let start = text.find(&key).unwrap() + key.len();
    let end = start + text[start..].find('"').unwrap();
    doc[start..end].to_vec()
}

/// (name, source, target) for consecutive LODs of both models, whole and by attribute.
fn lod_pairs() -> Vec<(String, Vec<u8>, Vec<u8>)> {
    let mut out = Vec::new();
    for model in ["bunny", "suzanne"] {
        let files: Vec<Vec<u8>> = LODS
            .iter()
            .map(|l| std::fs::read(models().join(model).join("dlod").join(format!("{l}.x3d"))).unwrap())
            .collect();
        for i in 0..LODS.len() - 1 {
            let name = format!("{model} {}→{}", LODS[i], LODS[i + 1]);
            out.push((format!("{name} x3d"), files[i].clone(), files[i + 1].clone()));
            for attr in ["coordIndex", "point"] {
                out.push((format!("{name} {attr}"), attribute(&files[i], attr), attribute(&files[i + 1], attr)));
            }
        }
    }
    out
}

/// Generated cases: empty source, empty target, identical, random, runs, periodic data.
fn edge_pairs() -> Vec<(String, Vec<u8>, Vec<u8>)> {
    let random = lcg_bytes(1, 300_000);
    let mut edited = random.clone();
    for i in (0..edited.len()).step_by(4099) {
        edited[i] = edited[i].wrapping_add(1);
    }
    edited.splice(1000..1000, b"inserted text".iter().copied());
    edited.drain(50_000..50_500);
    vec![
        ("empty source".into(), Vec::new(), b"hello, delta world".repeat(100)),
        ("empty target".into(), b"something".to_vec(), Vec::new()),
        ("both empty".into(), Vec::new(), Vec::new()),
        ("identical".into(), random.clone(), random.clone()),
        ("random vs random".into(), lcg_bytes(2, 100_000), lcg_bytes(3, 100_000)),
        ("edited random".into(), random.clone(), edited),
        ("runs".into(), vec![0u8; 1000], [vec![0u8; 70_000], vec![1u8; 5], vec![2u8; 33_333]].concat()),
        ("periodic".into(), Vec::new(), b"abc".repeat(40_000)),
        ("tiny".into(), b"a".to_vec(), b"b".to_vec()),
        // Above 256 KiB, where level 1 parses with its own one-probe finder (`fast.rs`).
        ("large runs".into(), vec![0u8; 1000], [vec![0u8; 200_000], vec![1u8; 5], vec![2u8; 100_000]].concat()),
        // Repeats itself from its first byte, which is also the source's last: a copy of the
        // target's start must not grow backwards into the segment.
        ("target repeats from its start".into(), vec![random[299_999]], [&random[..], &random[..]].concat()),
    ]
}

fn xdelta3() -> &'static str {
    let ok = Command::new("xdelta3").arg("-V").output().is_ok_and(|o| o.status.success() || !o.stderr.is_empty());
    assert!(ok, "xdelta3 is required for the interop tests: apt-get install -y xdelta3 (.ci/run does)");
    "xdelta3"
}

/// Decodes with `xdelta3 -d -s SOURCE`; returns the decoded bytes.
fn xdelta3_decode(dir: &Scratch, source: &[u8], delta: &[u8]) -> Vec<u8> {
    let s = dir.file("source", source);
    let d = dir.file("delta", delta);
    let out = dir.0.join("decoded");
    let _ = std::fs::remove_file(&out);
    let status = Command::new(xdelta3()).args(["-d", "-f", "-s"]).arg(&s).arg(&d).arg(&out).output().unwrap();
    assert!(status.status.success(), "xdelta3 -d failed: {}", String::from_utf8_lossy(&status.stderr));
    std::fs::read(&out).unwrap_or_default()
}

fn xdelta3_encode(dir: &Scratch, source: &[u8], target: &[u8], flags: &[&str]) -> Vec<u8> {
    let s = dir.file("source", source);
    let t = dir.file("target", target);
    let out = dir.0.join("xdelta");
    let status =
        Command::new(xdelta3()).args(flags).args(["-e", "-f", "-s"]).arg(&s).arg(&t).arg(&out).output().unwrap();
    assert!(status.status.success(), "xdelta3 -e failed: {}", String::from_utf8_lossy(&status.stderr));
    std::fs::read(&out).unwrap()
}

fn open_vcdiff() -> PathBuf {
    let exe = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/peers/open-vcdiff/bin/vcdiff");
    assert!(
        exe.exists(),
        "open-vcdiff is required for the interop tests: bash tests/peers/open-vcdiff.sh (.ci/run does)"
    );
    exe
}

/// Decodes with `vcdiff decode -dictionary SOURCE` (open-vcdiff reads every form it writes:
/// RFC 3284, and its own interleaved and checksummed `S` form).
fn open_vcdiff_decode(dir: &Scratch, source: &[u8], delta: &[u8]) -> Result<Vec<u8>, String> {
    let s = dir.file("ov-source", source);
    let d = dir.file("ov-delta", delta);
    let out = dir.0.join("ov-decoded");
    let _ = std::fs::remove_file(&out);
    let run = Command::new(open_vcdiff())
        .args(["decode", "-dictionary"])
        .arg(&s)
        .arg("-delta")
        .arg(&d)
        .arg("-target")
        .arg(&out)
        .output()
        .map_err(|e| e.to_string())?;
    if !run.status.success() {
        return Err(String::from_utf8_lossy(&run.stderr).into_owned());
    }
    std::fs::read(&out).map_err(|e| e.to_string())
}

/// Encodes with `vcdiff encode -dictionary SOURCE` and `flags`. (Not for an empty target:
/// open-vcdiff 0.8.4 then never returns.)
fn open_vcdiff_encode(dir: &Scratch, source: &[u8], target: &[u8], flags: &[&str]) -> Vec<u8> {
    assert!(!target.is_empty());
    let s = dir.file("ov-source", source);
    let t = dir.file("ov-target", target);
    let out = dir.0.join("ov-delta-out");
    let run = Command::new(open_vcdiff())
        .args(["encode", "-dictionary"])
        .arg(&s)
        .arg("-target")
        .arg(&t)
        .arg("-delta")
        .arg(&out)
        .args(flags)
        .output()
        .unwrap();
    assert!(run.status.success(), "open-vcdiff encode failed: {}", String::from_utf8_lossy(&run.stderr));
    std::fs::read(&out).unwrap()
}

/// Decodes with the npm `@ably/vcdiff-decoder`./// Decodes with the npm `@ably/vcdiff-decoder`.
fn ably_decode(dir: &Scratch, source: &[u8], delta: &[u8]) -> Result<Vec<u8>, String> {
    let peers = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/peers");
    assert!(
        peers.join("node_modules/@ably/vcdiff-decoder").exists(),
        "the npm peer decoder is required: npm ci --prefix tests/peers (.ci/run does)"
    );
    let s = dir.file("ably-source", source);
    let d = dir.file("ably-delta", delta);
    let out = dir.0.join("ably-out");
    let run = Command::new("node").arg(peers.join("decode.js")).arg(&s).arg(&d).arg(&out).output();
    let run = run.map_err(|e| format!("node: {e}"))?;
    if !run.status.success() {
        return Err(String::from_utf8_lossy(&run.stderr).into_owned());
    }
    std::fs::read(&out).map_err(|e| e.to_string())
}

#[test]
fn our_deltas_decode_with_xdelta3_and_the_npm_decoder() {
    let dir = Scratch::new("ours-to-peers");
    for (name, source, target) in lod_pairs().into_iter().chain(edge_pairs()) {
        for level in [1, 6] {
            let delta = Encoder::new().level(level).encode(&source, &target);
            assert_eq!(&delta[..5], &[0xD6, 0xC3, 0xC4, 0, 0], "{name}: strict RFC 3284 header");
            assert!(
                xdelta3_decode(&dir, &source, &delta) == target,
                "{name} level {level}: xdelta3 decodes other bytes"
            );
            let decoded = ably_decode(&dir, &source, &delta).unwrap_or_else(|e| panic!("{name} level {level}: {e}"));
            assert!(decoded == target, "{name} level {level}: @ably/vcdiff-decoder decodes other bytes");
        }
    }
}

#[test]
fn our_checksummed_deltas_are_verified_by_xdelta3() {
    let dir = Scratch::new("checksum");
    let (_, source, target) = lod_pairs().swap_remove(0);
    let delta = Encoder::new().format(Format::Xdelta3Checksum).encode(&source, &target);
    assert_eq!(xdelta3_decode(&dir, &source, &delta), target);
    // Corrupt one literal byte inside the last window's data: xdelta3 must refuse it (its
    // checksum check is what catches this), and so must we.
    let mut bad = delta.clone();
    let n = bad.len();
    bad[n - n / 3] ^= 0x01;
    let s = dir.file("source", &source);
    let d = dir.file("bad", &bad);
    let out = dir.0.join("bad-out");
    let status = Command::new(xdelta3()).args(["-d", "-f", "-s"]).arg(&s).arg(&d).arg(&out).output().unwrap();
    let xdelta_ok = status.status.success() && std::fs::read(&out).is_ok_and(|o| o == target);
    assert!(!xdelta_ok, "xdelta3 accepted a corrupted checksummed delta");
    assert!(decode(&source, &bad).is_err());
}

#[test]
fn we_decode_xdelta3_in_all_its_dialects() {
    let dir = Scratch::new("peers-to-ours");
    let dialects: [&[&str]; 4] = [
        &["-9", "-S", "none", "-A", "-n"], // plain RFC 3284
        &["-9", "-S", "none", "-A"],       // with its Adler-32 window checksum
        &["-S", "none"],                   // with its application header, default level
        &["-1", "-S", "none", "-n"],       // fast level, application header, no checksum
    ];
    for (name, source, target) in lod_pairs().into_iter().chain(edge_pairs()) {
        if target.is_empty() {
            continue;
        }
        for flags in dialects {
            let delta = xdelta3_encode(&dir, &source, &target, flags);
            let decoded = decode(&source, &delta).unwrap_or_else(|e| panic!("{name} {flags:?}: {e}"));
            assert!(decoded == target, "{name} {flags:?}: decoded other bytes");
        }
    }
}

#[test]
fn xdelta3_checksum_mismatch_is_detected() {
    let dir = Scratch::new("peer-checksum");
    let source = b"checksums catch what lengths cannot ".repeat(200);
    let mut target = source.clone();
    target.extend_from_slice(b"new tail of the file");
    let delta = xdelta3_encode(&dir, &source, &target, &["-9", "-S", "none", "-A"]);
    assert_eq!(decode(&source, &delta).unwrap(), target);
    // The same delta against a source that differs in one copied byte decodes to other bytes;
    // only the checksum can notice.
    let mut other = source.clone();
    other[10] ^= 0x20;
    assert!(matches!(decode(&other, &delta), Err(DecodeError::ChecksumMismatch { .. })));
}

#[test]
fn xdelta3_secondary_compression_is_a_typed_error() {
    let dir = Scratch::new("secondary");
    let source = lcg_bytes(9, 50_000);
    let mut target = source.clone();
    target.extend_from_slice(&lcg_bytes(10, 20_000));
    for compressor in ["djw", "fgk"] {
        let delta = xdelta3_encode(&dir, &source, &target, &["-S", compressor]);
        match decode(&source, &delta) {
            Err(DecodeError::SecondaryCompression(_)) => {}
            // xdelta3 skips secondary compression where it would not help; then the delta is
            // plain and must decode.
            Ok(out) => assert_eq!(out, target, "{compressor}"),
            Err(e) => panic!("{compressor}: unexpected {e}"),
        }
    }
}

#[test]
fn inputs_beyond_64_mib_are_split_into_windows() {
    let dir = Scratch::new("large");
    let source = lcg_bytes(11, 70 << 20);
    let mut target = source.clone();
    for i in (0..target.len()).step_by(1 << 20) {
        target[i] ^= 0xFF;
    }
    target.extend_from_slice(&lcg_bytes(12, 1 << 20));
    let delta = Encoder::new().level(1).encode(&source, &target);
    assert!(delta.len() < 2 << 20, "delta of {} bytes", delta.len());
    // Default limits: 64 MiB of output at most.
    assert!(matches!(decode(&source, &delta), Err(DecodeError::OutputTooLarge { .. })));
    let roomy = DecoderConfig::default().max_output_size(128 << 20);
    assert!(decode_with_config(&source, &delta, &roomy).unwrap() == target);
    assert!(xdelta3_decode(&dir, &source, &delta) == target, "xdelta3 decodes the multi-window delta");
}

/// An open-vcdiff 'S' delta written byte by byte from the format description (spec-checklists
/// §1.2.1 items 24–26), not by our encoder: interleaved sections and the varint checksum.
#[test]
fn open_vcdiff_interleaved_checksummed_delta_from_the_spec() {
    let source = b"0123456789abcdef";
    let target = b"89abcdefXY0123";
    // Instructions in stream order, each followed by its own size/data/address:
    //   COPY 8 from source address 8  (opcode 19+? : default-table COPY size 8 mode 0 = 24)
    //   ADD 2 "XY"                     (opcode 3 = ADD size 2)
    //   COPY 4 from source address 0   (opcode 20 = COPY size 4 mode 0)
    let inst: Vec<u8> = vec![24, 8, 3, b'X', b'Y', 20, 0];
    // Adler-32 as zlib's adler32(0, target): a and b both start at 0.
    let (mut a, mut b) = (0u32, 0u32);
    for &byte in target {
        a = (a + u32::from(byte)) % 65521;
        b = (b + a) % 65521;
    }
    let checksum = (b << 16) | a;
    let mut checksum_varint = Vec::new();
    let mut groups = vec![(checksum & 0x7F) as u8];
    let mut rest = checksum >> 7;
    while rest > 0 {
        groups.push((rest & 0x7F) as u8 | 0x80);
        rest >>= 7;
    }
    groups.reverse();
    checksum_varint.extend_from_slice(&groups);
    let mut body = vec![target.len() as u8, 0, 0, inst.len() as u8, 0];
    body.extend_from_slice(&checksum_varint);
    body.extend_from_slice(&inst);
    let mut delta = vec![0xD6, 0xC3, 0xC4, b'S', 0x00, 0x01 | 0x04, source.len() as u8, 0, body.len() as u8];
    delta.extend_from_slice(&body);
    assert_eq!(decode(source, &delta).unwrap(), target);
    // The same window claiming version 0 is not interleaved: the sections are then empty.
    let mut plain = delta.clone();
    plain[3] = 0;
    assert!(decode(source, &plain).is_err());
    // A wrong checksum is caught.
    let mut wrong = delta.clone();
    let pos = 9 + 5;
    wrong[pos + checksum_varint.len() - 1] ^= 0x01;
    assert!(matches!(decode(source, &wrong), Err(DecodeError::ChecksumMismatch { .. })));
}

#[test]
fn our_open_vcdiff_format_round_trips_through_every_split() {
    let pairs = lod_pairs();
    let (_, source, target) = &pairs[pairs.len() - 3];
    let delta = Encoder::new().format(Format::OpenVcdiff { interleaved: true, checksum: true }).encode(source, target);
    assert_eq!(delta[3], b'S');
    let mut decoder = tower_delta::vcdiff::Decoder::new(&source[..]);
    let mut streamed = Vec::new();
    for piece in delta.chunks(777) {
        streamed.extend_from_slice(decoder.push(piece).unwrap());
    }
    assert_eq!(&decoder.finish().unwrap(), target);
    assert_eq!(&streamed, target);
}

#[test]
fn open_vcdiff_decodes_every_delta_we_encode_in_each_of_our_formats() {
    let dir = Scratch::new("ours-to-open-vcdiff");
    let formats = [
        Format::Rfc3284,
        Format::OpenVcdiff { interleaved: true, checksum: true },
        Format::OpenVcdiff { interleaved: true, checksum: false },
        Format::OpenVcdiff { interleaved: false, checksum: true },
    ];
    for (name, source, target) in lod_pairs().into_iter().chain(edge_pairs()) {
        for format in formats {
            let delta = Encoder::new().format(format).encode(&source, &target);
            let decoded =
                open_vcdiff_decode(&dir, &source, &delta).unwrap_or_else(|e| panic!("{name} {format:?}: {e}"));
            assert!(decoded == target, "{name} {format:?}: open-vcdiff decodes other bytes");
        }
    }
}

#[test]
fn we_decode_open_vcdiff_in_all_its_forms() {
    let dir = Scratch::new("open-vcdiff-to-ours");
    let forms: [&[&str]; 5] =
        [&[], &["-interleaved"], &["-checksum"], &["-interleaved", "-checksum"], &["-target_matches=false"]];
    for (name, source, target) in lod_pairs().into_iter().chain(edge_pairs()).filter(|(_, _, t)| !t.is_empty()) {
        for flags in forms {
            let delta = open_vcdiff_encode(&dir, &source, &target, flags);
            let interleaved = flags.contains(&"-interleaved") || flags.contains(&"-checksum");
            assert_eq!(delta[3], if interleaved { b'S' } else { 0 }, "{name} {flags:?}: version byte");
            let decoded = decode(&source, &delta).unwrap_or_else(|e| panic!("{name} {flags:?}: {e}"));
            assert!(decoded == target, "{name} {flags:?}: we decode other bytes");
        }
    }
}

#[test]
fn an_open_vcdiff_checksum_that_does_not_match_is_an_error() {
    let dir = Scratch::new("open-vcdiff-checksum");
    let pairs = lod_pairs();
    let (_, source, target) = &pairs[0];
    let delta = open_vcdiff_encode(&dir, source, target, &["-checksum"]);
    // The same delta against a source with every 997th byte changed, so that the copies give
    // other bytes: open-vcdiff's own decoder and ours both refuse the result.
    let mut other = source.clone();
    for i in (0..other.len()).step_by(997) {
        other[i] ^= 0x20;
    }
    let ours = decode(&other, &delta);
    assert!(matches!(ours, Err(DecodeError::ChecksumMismatch { .. })), "{ours:?}");
    assert!(open_vcdiff_decode(&dir, &other, &delta).is_err(), "open-vcdiff also checks it");
}
