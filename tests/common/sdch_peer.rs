//! Two independent decoders for SDCH bodies. Google's open-vcdiff, whose `S` form with its
//! checksum our SDCH bodies are, decodes them as sent. xdelta3 reads RFC 3284 only, so for it
//! the checksums are taken out (the instructions and data stay as they are), xdelta3 decodes
//! the rest, and each checksum is recomputed independently over its output and compared.

use super::xdelta3_apply;
use tower_delta::dictionary::sdch::SdchDictionary;

pub fn read_varint(data: &[u8], pos: &mut usize) -> u64 {
    let mut v = 0u64;
    loop {
        let b = data[*pos];
        *pos += 1;
        v = (v << 7) | u64::from(b & 0x7f);
        if b & 0x80 == 0 {
            return v;
        }
    }
}

pub fn write_varint(out: &mut Vec<u8>, mut v: u64) {
    let mut groups = vec![(v & 0x7f) as u8];
    v >>= 7;
    while v > 0 {
        groups.push((v & 0x7f) as u8 | 0x80);
        v >>= 7;
    }
    out.extend(groups.iter().rev());
}

/// One window as the rewrite saw it.
pub struct Window {
    target_len: usize,
    checksum: Option<u32>,
}

/// The RFC 3284 form of a VCDIFF file, and its windows. Fails the test on a VCD_TARGET window
/// (rule 17), on header extras, and on windows that are interleaved (which only the `S`
/// version allows, and which xdelta3 would misread).
pub fn strip_open_vcdiff_checksums(vcdiff: &[u8]) -> (Vec<u8>, Vec<Window>) {
    assert_eq!(&vcdiff[..3], b"\xd6\xc3\xc4", "VCDIFF magic");
    let open_vcdiff = match vcdiff[3] {
        0 => false,
        b'S' => true,
        v => panic!("version byte {v:#x}"),
    };
    assert_eq!(vcdiff[4], 0, "no secondary compressor, code table or application header");
    let mut out = vec![0xd6, 0xc3, 0xc4, 0, 0];
    let mut windows = Vec::new();
    let mut pos = 5;
    while pos < vcdiff.len() {
        let indicator = vcdiff[pos];
        pos += 1;
        assert_eq!(indicator & 0x02, 0, "a VCD_TARGET window");
        assert_eq!(indicator & !0x07, 0, "unknown window indicator bits");
        let segment_start = pos;
        if indicator & 0x01 != 0 {
            read_varint(vcdiff, &mut pos);
            read_varint(vcdiff, &mut pos);
        }
        let segment = &vcdiff[segment_start..pos];
        let delta_len = read_varint(vcdiff, &mut pos) as usize;
        let delta = &vcdiff[pos..pos + delta_len];
        pos += delta_len;

        let mut p = 0;
        let target_len = read_varint(delta, &mut p) as usize;
        p += 1; // Delta_Indicator
        let data_len = read_varint(delta, &mut p);
        let inst_len = read_varint(delta, &mut p);
        let addr_len = read_varint(delta, &mut p);
        assert!(data_len + addr_len > 0 || inst_len == 0, "interleaved sections");
        let lengths_end = p;
        let checksum = (open_vcdiff && indicator & 0x04 != 0).then(|| read_varint(delta, &mut p) as u32);
        let sections = &delta[p..];
        assert_eq!(sections.len() as u64, data_len + inst_len + addr_len, "section lengths");

        let mut rewritten = delta[..lengths_end].to_vec();
        rewritten.extend_from_slice(sections);
        out.push(if open_vcdiff { indicator & !0x04 } else { indicator });
        out.extend_from_slice(segment);
        write_varint(&mut out, rewritten.len() as u64);
        out.extend_from_slice(&rewritten);
        windows.push(Window { target_len, checksum });
    }
    (out, windows)
}

/// zlib's `adler32(0, data)`: Adler-32 with both sums starting at 0.
pub fn adler32_seeded_zero(data: &[u8]) -> u32 {
    let (mut a, mut b) = (0u32, 0u32);
    for &byte in data {
        a = (a + u32::from(byte)) % 65521;
        b = (b + a) % 65521;
    }
    (b << 16) | a
}

/// Decodes an SDCH body made with `dict` by xdelta3 (see the module comment), checking the
/// 9-byte header and every open-vcdiff checksum on the way, and by open-vcdiff, which must
/// agree.
pub fn xdelta3_sdch(dict: &SdchDictionary, body: &[u8]) -> Vec<u8> {
    assert_eq!(&body[..8], dict.server_id().as_bytes(), "the body names the dictionary by server id");
    assert_eq!(body[8], 0, "NUL after the server id");
    let vcdiff = &body[9..];
    // open-vcdiff, the library SDCH was specified around, reads the body as sent.
    let by_open_vcdiff = super::open_vcdiff_apply(dict.payload(), vcdiff);
    let (plain, windows) = strip_open_vcdiff_checksums(vcdiff);
    if vcdiff[3] == 0 {
        assert_eq!(plain, vcdiff, "an RFC 3284 body is decoded as sent");
    }
    let out = xdelta3_apply(dict.payload(), &plain);
    let mut at = 0;
    for w in &windows {
        if vcdiff[3] == b'S' {
            let expected = w.checksum.expect("every window of an 'S' body has a checksum");
            assert_eq!(adler32_seeded_zero(&out[at..at + w.target_len]), expected, "open-vcdiff checksum");
        }
        at += w.target_len;
    }
    assert_eq!(at, out.len());
    assert!(by_open_vcdiff == out, "open-vcdiff and xdelta3 decode the SDCH body alike");
    out
}
