//! RFC 9842 `dcz` and `dcb` interoperability with implementations we did not write. Every check
//! compares bytes; exit codes alone are never trusted.
//!
//! - `dcz`: the Debian `zstd` CLI (1.5.4) decodes our payloads with `-D` and with `--patch-from`,
//!   under an 8 MiB memory limit, RFC 9842's window floor; it reads our whole body too, since the
//!   `dcz` header is a zstd skippable frame. The CLI loads a decompression dictionary as "auto"
//!   even with `--patch-from`, so it cannot read a raw dictionary that starts with zstd's
//!   dictionary magic (it fails on its own output for one): python-zstandard (PyPI, the C
//!   extension over its own bundled libzstd) loads it as raw content and is the second decoder,
//!   for every case. In reverse, our decoder reads what the CLI makes.
//! - `dcb`: Google's brotli C library, which has raw shared dictionaries since 1.1
//!   (`BrotliDecoderAttachDictionary`, `BrotliEncoderPrepareDictionary`). Debian 12's brotli CLI
//!   and libbrotli are 1.0.9, too old (no `-D`, no dictionary API), and the PyPI `brotli`
//!   module exposes no dictionary either; but its wheel bundles the 1.2 C library with those
//!   symbols exported, so a short Python script calls them through `ctypes`. Both directions
//!   are checked.
//!
//! `.ci/run` installs the oracles: `apt-get install zstd`, `python3 -m pip install brotli==1.2.1
//! zstandard==0.25.0`.
//!
//! Inputs are consecutive LODs of `../shared/models` (bunny `lod030.x3d` as the dictionary of
//! `lod040.x3d`, and the suzanne steps) and generated edge cases.

use std::path::{Path, PathBuf};
use std::process::Command;

mod common;
use common::dictionary_peers::{GOOGLE_BROTLI, google_brotli, python_zstandard_decode, zstd, zstd_decode};
use common::{Scratch, lcg_bytes};

use tower_delta::dictionary::{
    DCB_HEADER_LEN, DCZ_HEADER_LEN, DcbEncoder, DcbOptions, DczEncoder, DczOptions, DictionaryHash, dcb_header,
    dcz_header, decode_dcb, decode_dcz, encode_dcb, encode_dcz,
};

fn models() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/models")
}

fn lod(model: &str, lod: &str) -> Vec<u8> {
    std::fs::read(models().join(model).join("dlod").join(format!("{lod}.x3d"))).unwrap()
}

/// A dictionary that starts with zstd's dictionary magic (`37 A4 30 EC`) but is raw content.
fn magic_dictionary() -> Vec<u8> {
    [&[0x37, 0xa4, 0x30, 0xec][..], &lod("suzanne", "lod030")].concat()
}

struct Case {
    name: String,
    dictionary: Vec<u8>,
    data: Vec<u8>,
    /// Whether the dictionary starts with zstd's dictionary magic (so `zstd -D` would misread it).
    zstd_magic: bool,
}

fn case(name: &str, dictionary: Vec<u8>, data: Vec<u8>) -> Case {
    Case { name: name.to_owned(), dictionary, data, zstd_magic: false }
}

/// The LOD steps and edge cases every codec is checked on.
fn cases() -> Vec<Case> {
    let steps = ["lod030", "lod040", "lod060", "lod070", "lod090", "lod100"];
    let mut out = vec![case("bunny lod030→lod040", lod("bunny", "lod030"), lod("bunny", "lod040"))];
    for pair in steps.windows(2) {
        out.push(case(&format!("suzanne {}→{}", pair[0], pair[1]), lod("suzanne", pair[0]), lod("suzanne", pair[1])));
    }
    let suzanne = lod("suzanne", "lod040");
    let mut magic = case("zstd-magic dictionary", magic_dictionary(), suzanne.clone());
    magic.zstd_magic = true;
    out.push(magic);
    out.push(case("identical", suzanne.clone(), suzanne.clone()));
    out.push(case("empty data", suzanne.clone(), Vec::new()));
    out.push(case("empty dictionary", Vec::new(), suzanne.clone()));
    out.push(case("random data", suzanne, lcg_bytes(1, 50_000)));
    out
}

#[test]
fn zstd_cli_decodes_our_dcz_payloads() {
    let dir = Scratch::new("zstd-d");
    for case in cases() {
        let hash = DictionaryHash::of(&case.dictionary);
        for level in [1, 3, 19] {
            let body = encode_dcz(&case.dictionary, &hash, &case.data, level).unwrap();
            assert_eq!(body[..DCZ_HEADER_LEN], dcz_header(&hash), "{}", case.name);
            let payload = &body[DCZ_HEADER_LEN..];
            let what = format!("{} level {level}", case.name);
            if !case.zstd_magic {
                let decoded =
                    zstd_decode(&dir, &case.dictionary, payload, false).unwrap_or_else(|e| panic!("{what} -D: {e}"));
                assert_eq!(decoded, case.data, "{what} -D");
            }
            if !case.zstd_magic {
                let decoded = zstd_decode(&dir, &case.dictionary, payload, true)
                    .unwrap_or_else(|e| panic!("{what} --patch-from: {e}"));
                assert_eq!(decoded, case.data, "{what} --patch-from");
            }
            let decoded =
                python_zstandard_decode(&dir, &case.dictionary, payload).unwrap_or_else(|e| panic!("{what} raw: {e}"));
            assert_eq!(decoded, case.data, "{what} python-zstandard");
        }
    }
}

#[test]
fn zstd_cli_reads_a_whole_dcz_body_as_a_skippable_frame_and_a_frame() {
    let dir = Scratch::new("zstd-body");
    let (dictionary, data) = (lod("bunny", "lod030"), lod("bunny", "lod040"));
    let body = encode_dcz(&dictionary, &DictionaryHash::of(&dictionary), &data, 3).unwrap();
    assert_eq!(zstd_decode(&dir, &dictionary, &body, false).unwrap(), data);
}

#[test]
fn zstd_cli_decodes_streamed_dcz() {
    let dir = Scratch::new("zstd-stream");
    for case in cases() {
        let hash = DictionaryHash::of(&case.dictionary);
        let declared = DczOptions::new().content_length(case.data.len() as u64);
        for options in [DczOptions::new(), declared, DczOptions::new().level(12)] {
            let mut encoder = DczEncoder::new(&case.dictionary, &hash, options).unwrap();
            let mut body = Vec::new();
            for (i, piece) in case.data.chunks(10_007).enumerate() {
                body.extend(encoder.push(piece).unwrap());
                if i == 3 {
                    body.extend(encoder.flush().unwrap());
                }
            }
            body.extend(encoder.finish().unwrap());
            let what = format!("{} {options:?}", case.name);
            let payload = &body[DCZ_HEADER_LEN..];
            let decoded = if case.zstd_magic {
                python_zstandard_decode(&dir, &case.dictionary, payload)
            } else {
                zstd_decode(&dir, &case.dictionary, payload, true)
            };
            assert_eq!(decoded.unwrap_or_else(|e| panic!("{what}: {e}")), case.data, "{what}");
            assert_eq!(decode_dcz(&case.dictionary, &body, case.data.len()).unwrap(), case.data, "{what}");
        }
    }
}

#[test]
fn zstd_cli_needs_the_dictionary_for_our_payloads() {
    // Negative control: the payload really refers into the dictionary.
    let dir = Scratch::new("zstd-control");
    let (dictionary, data) = (lod("bunny", "lod030"), lod("bunny", "lod040"));
    let body = encode_dcz(&dictionary, &DictionaryHash::of(&dictionary), &data, 3).unwrap();
    let input = dir.file("payload.zst", &body[DCZ_HEADER_LEN..]);
    assert!(zstd(&["-d"], &[&input]).is_err());
    let other = lod("bunny", "lod060");
    assert!(zstd_decode(&dir, &other, &body[DCZ_HEADER_LEN..], true).is_err(), "the checksum catches a wrong prefix");
}

#[test]
fn auto_loading_misreads_a_raw_dictionary_with_the_zstd_magic() {
    // Why dcz must load the dictionary as raw content (checklist §1.4 rule 29): the CLI's
    // "auto" loading takes these bytes for a formatted zstd dictionary and fails, while raw
    // loading decodes our payload.
    let dir = Scratch::new("zstd-magic");
    let (dictionary, data) = (magic_dictionary(), lod("suzanne", "lod040"));
    let body = encode_dcz(&dictionary, &DictionaryHash::of(&dictionary), &data, 3).unwrap();
    let payload = &body[DCZ_HEADER_LEN..];
    assert!(zstd_decode(&dir, &dictionary, payload, false).is_err());
    assert_eq!(python_zstandard_decode(&dir, &dictionary, payload).unwrap(), data);
}

#[test]
fn our_decoder_reads_zstd_cli_output() {
    let dir = Scratch::new("zstd-c");
    for case in cases() {
        let hash = DictionaryHash::of(&case.dictionary);
        let dict = dir.file("dictionary", &case.dictionary);
        let data = dir.file("data", &case.data);
        let patch_from = format!("--patch-from={}", dict.display());
        let d = dict.to_str().unwrap();
        // zstd 1.5.4 aborts (an assertion in FIO_highbit64) on an empty input with --patch-from.
        let mut flag_sets = Vec::new();
        if !case.data.is_empty() {
            flag_sets.extend([vec!["-3", patch_from.as_str()], vec!["-19", patch_from.as_str()]]);
        }
        if !case.zstd_magic && !case.dictionary.is_empty() {
            flag_sets.extend([vec!["-3", "-D", d], vec!["-19", "-D", d]]);
        }
        for flags in flag_sets {
            let payload = zstd(&flags, &[&data]).unwrap_or_else(|e| panic!("{} {flags:?}: {e}", case.name));
            let body = [&dcz_header(&hash)[..], &payload].concat();
            let decoded = decode_dcz(&case.dictionary, &body, case.data.len())
                .unwrap_or_else(|e| panic!("{} {flags:?}: {e}", case.name));
            assert_eq!(decoded, case.data, "{} {flags:?}", case.name);
        }
    }
}

#[test]
fn google_brotli_is_a_version_with_raw_dictionaries() {
    let dir = Scratch::new("brotli-version");
    let out = dir.0.join("out");
    let run = Command::new("python3")
        .arg("-c")
        .arg(GOOGLE_BROTLI)
        .args(["decode", "/dev/null", "/dev/null"])
        .arg(&out)
        .output()
        .unwrap_or_else(|e| panic!("python3 is required for the dcb interop tests: {e}"));
    let stderr = String::from_utf8_lossy(&run.stderr);
    let version = stderr.lines().find_map(|l| l.strip_prefix("google brotli ")).unwrap_or_else(|| panic!("{stderr}"));
    let parts: Vec<u32> = version.split('.').map(|p| p.parse().unwrap()).collect();
    assert!(parts[..2] >= [1, 1][..], "BrotliDecoderAttachDictionary needs brotli 1.1, found {version}");
}

#[test]
fn google_brotli_decodes_our_dcb_payloads() {
    let dir = Scratch::new("brotli-d");
    for case in cases() {
        let hash = DictionaryHash::of(&case.dictionary);
        let qualities: &[u32] = if case.data.len() > 500_000 { &[2, 5, 9] } else { &[2, 5, 9, 11] };
        for &quality in qualities {
            let body = encode_dcb(&case.dictionary, &hash, &case.data, quality).unwrap();
            assert_eq!(body[..DCB_HEADER_LEN], dcb_header(&hash), "{}", case.name);
            let decoded = google_brotli(&dir, &["decode"], &case.dictionary, &body[DCB_HEADER_LEN..])
                .unwrap_or_else(|e| panic!("{} quality {quality}: {e}", case.name));
            assert_eq!(decoded, case.data, "{} quality {quality}", case.name);
        }
    }
}

#[test]
fn google_brotli_decodes_the_bunny_at_quality_11() {
    let dir = Scratch::new("brotli-q11");
    let (dictionary, data) = (lod("bunny", "lod030"), lod("bunny", "lod040"));
    let body = encode_dcb(&dictionary, &DictionaryHash::of(&dictionary), &data, 11).unwrap();
    assert_eq!(google_brotli(&dir, &["decode"], &dictionary, &body[DCB_HEADER_LEN..]).unwrap(), data);
}

#[test]
fn google_brotli_agrees_on_a_dictionary_longer_than_the_window() {
    // rust-brotli keeps the last 2^24 - 16 bytes of a longer dictionary as its window prefix;
    // Google's decoder attaches all of it. Distances into the tail must mean the same bytes.
    let dir = Scratch::new("brotli-long");
    let dictionary = [lcg_bytes(2, 17 << 20), lod("suzanne", "lod030")].concat();
    let hash = DictionaryHash::of(&dictionary);
    for data in [lod("suzanne", "lod040"), dictionary[..50_000].to_vec()] {
        let body = encode_dcb(&dictionary, &hash, &data, 5).unwrap();
        assert_eq!(google_brotli(&dir, &["decode"], &dictionary, &body[DCB_HEADER_LEN..]).unwrap(), data);
    }
}

#[test]
fn google_brotli_decodes_streamed_dcb() {
    let dir = Scratch::new("brotli-stream");
    for case in cases() {
        let hash = DictionaryHash::of(&case.dictionary);
        let declared = DcbOptions::new().content_length(case.data.len() as u64);
        for options in [DcbOptions::new(), declared, DcbOptions::new().quality(7)] {
            let mut encoder = DcbEncoder::new(&case.dictionary, &hash, options).unwrap();
            let mut body = Vec::new();
            for (i, piece) in case.data.chunks(10_007).enumerate() {
                body.extend(encoder.push(piece).unwrap());
                if i == 3 {
                    body.extend(encoder.flush().unwrap());
                }
            }
            body.extend(encoder.finish().unwrap());
            let what = format!("{} {options:?}", case.name);
            let decoded = google_brotli(&dir, &["decode"], &case.dictionary, &body[DCB_HEADER_LEN..])
                .unwrap_or_else(|e| panic!("{what}: {e}"));
            assert_eq!(decoded, case.data, "{what}");
            assert_eq!(decode_dcb(&case.dictionary, &body, case.data.len()).unwrap(), case.data, "{what}");
        }
    }
}

#[test]
fn google_brotli_needs_the_dictionary_for_our_payloads() {
    // Negative control: without the dictionary, or with another one, Google's decoder fails or
    // produces other bytes.
    let dir = Scratch::new("brotli-control");
    let (dictionary, data) = (lod("bunny", "lod030"), lod("bunny", "lod040"));
    let body = encode_dcb(&dictionary, &DictionaryHash::of(&dictionary), &data, 5).unwrap();
    for other in [Vec::new(), lod("bunny", "lod060")] {
        let decoded = google_brotli(&dir, &["decode"], &other, &body[DCB_HEADER_LEN..]);
        assert!(decoded.is_err() || decoded.as_ref().is_ok_and(|d| *d != data));
    }
}

#[test]
fn our_decoder_reads_google_brotli_output() {
    let dir = Scratch::new("brotli-c");
    for case in cases() {
        let hash = DictionaryHash::of(&case.dictionary);
        for (quality, lgwin) in [("2", "18"), ("5", "22"), ("9", "24"), ("11", "24")] {
            if quality == "11" && case.data.len() > 500_000 {
                continue;
            }
            let what = format!("{} quality {quality} lgwin {lgwin}", case.name);
            let payload = google_brotli(&dir, &["encode", quality, lgwin], &case.dictionary, &case.data)
                .unwrap_or_else(|e| panic!("{what}: {e}"));
            let body = [&dcb_header(&hash)[..], &payload].concat();
            let decoded =
                decode_dcb(&case.dictionary, &body, case.data.len()).unwrap_or_else(|e| panic!("{what}: {e}"));
            assert_eq!(decoded, case.data, "{what}");
        }
    }
}
