//! Round trips through our own encoder and decoder, and decoder behaviour on hand-built deltas.
//! Interoperability with other implementations lives in `tests/vcdiff_interop.rs`.

use super::code_table::CodeTable;
use super::*;

fn roundtrip(source: &[u8], target: &[u8]) -> Vec<u8> {
    for level in [1, 3, 6, 9] {
        for format in [
            Format::Rfc3284,
            Format::Xdelta3Checksum,
            Format::OpenVcdiff { interleaved: true, checksum: true },
            Format::OpenVcdiff { interleaved: false, checksum: false },
        ] {
            let delta = Encoder::new().level(level).format(format).window_size(4096).encode(source, target);
            assert_eq!(decode(source, &delta).as_deref(), Ok(target), "level {level} {format:?}");
        }
    }
    Encoder::new().encode(source, target)
}

fn lcg(seed: &mut u64) -> u64 {
    *seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    *seed >> 33
}

#[test]
fn edge_cases_round_trip() {
    roundtrip(b"", b"");
    roundtrip(b"abc", b"");
    roundtrip(b"", b"abc");
    roundtrip(b"same bytes", b"same bytes");
    roundtrip(b"", &[0u8; 10_000]);
    roundtrip(b"xyz", &b"ab".repeat(5000));
    let mut seed = 1;
    let random: Vec<u8> = (0..20_000).map(|_| lcg(&mut seed) as u8).collect();
    roundtrip(&random, &random[..]);
    roundtrip(b"", &random);
    let mut edited = random.clone();
    for i in (0..edited.len()).step_by(997) {
        edited[i] ^= 0x55;
    }
    roundtrip(&random, &edited);
}

/// Inputs above 256 KiB, where level 1 runs its own parse (`fast.rs`) rather than the row
/// indexes of the other levels: every shape of input the small-input tests cover.
#[test]
fn level_one_round_trips_large_inputs() {
    let mut seed = 3;
    let random: Vec<u8> = (0..400_000).map(|_| lcg(&mut seed) as u8).collect();
    let mut edited = random.clone();
    for i in (0..edited.len()).step_by(1009) {
        edited[i] ^= 0x55;
    }
    // Text with short repeats, runs and a block moved from the end to the front.
    let text: Vec<u8> =
        (0..60_000u32).flat_map(|i| format!("{} {} -1 ", i % 977, (i * 7) % 1013).into_bytes()).collect();
    let mut moved = text[text.len() - 50_000..].to_vec();
    moved.extend_from_slice(&[b'z'; 3000]);
    moved.extend_from_slice(&text[..text.len() - 50_000]);
    // The target repeats itself from its first byte, which is also the source's last: a copy
    // of the target's start must not grow backwards into the segment (RFC 3284 §3).
    let twice = [&random[..], &random[..]].concat();
    let last = [random[random.len() - 1]];
    let cases: [(&str, &[u8], &[u8]); 8] = [
        ("target repeats from its start", &last, &twice),
        ("empty source", b"", &random),
        ("identical", &random, &random),
        ("edited", &random, &edited),
        ("unrelated", &text, &random),
        ("moved block and a run", &text, &moved),
        ("tiny source", b"0 1 -1 ", &text),
        ("runs only", b"", &[0u8; 300_000]),
    ];
    for (name, source, target) in cases {
        for window in [4096, 1 << 20] {
            let delta = Encoder::new().level(1).window_size(window).encode(source, target);
            assert_eq!(decode(source, &delta).as_deref(), Ok(target), "{name}, windows of {window}");
        }
    }
    let small = |s: &[u8], t: &[u8]| Encoder::new().level(1).encode(s, t).len();
    assert!(small(&random, &random) < 64, "identical");
    assert!(small(&random, &edited) < edited.len() / 50, "one byte in 1009 changed");
    assert!(small(&text, &moved) < 200, "a moved block");
    assert!(small(b"", &[0u8; 300_000]) < 32, "a run");
}

/// A source beyond the segment limit: each window gets a segment around its part of the
/// source, on a grid, so that neighbouring windows share one (and its index, built once).
#[test]
fn windows_of_a_large_source_share_segments_on_a_grid() {
    use super::window::{ChecksumForm, Segment, WindowHeader};
    let mut seed = 5;
    let source: Vec<u8> = (0..300_000).map(|_| lcg(&mut seed) as u8).collect();
    let mut target = source.clone();
    for i in (0..target.len()).step_by(4099) {
        target[i] ^= 0x33;
    }
    for level in [1, 2] {
        let encoder = Encoder::new().level(level).max_segment_size(64 * 1024).window_size(4096);
        let delta = encoder.encode(&source, &target);
        assert_eq!(decode(&source, &delta).as_deref(), Ok(&target[..]), "level {level}");
        assert!(delta.len() < target.len() / 20, "level {level}: {} bytes", delta.len());
        let mut positions = Vec::new();
        let mut at = 5;
        while at < delta.len() {
            let header::Status::Complete(window, len) =
                WindowHeader::parse(&delta[at..], ChecksumForm::FourBytes, u64::MAX).unwrap()
            else {
                panic!("partial window");
            };
            let Segment::Source { pos, len: seg_len } = window.segment else { panic!("no segment") };
            assert_eq!(seg_len, 64 * 1024);
            // On the grid, or the source's last segment.
            assert!(pos % (16 * 1024) == 0 || pos == 300_000 - seg_len, "{pos}");
            positions.push(pos);
            at += len;
        }
        positions.dedup();
        // 74 windows; the segment moves in quarter-segment steps across the source.
        assert!(positions.len() <= 300_000 / (16 * 1024) + 1, "{positions:?}");
    }
}

#[test]
fn identical_input_gives_tiny_delta() {
    let mut seed = 7;
    let data: Vec<u8> = (0..100_000).map(|_| lcg(&mut seed) as u8).collect();
    let delta = roundtrip(&data, &data);
    assert!(delta.len() < 40, "{} bytes", delta.len());
}

#[test]
fn run_becomes_run_instruction() {
    let delta = roundtrip(b"", &[b'x'; 1000]);
    // header 5 + window header ~8 + one RUN (opcode, size varint, one byte)
    assert!(delta.len() < 20, "{} bytes", delta.len());
}

#[test]
fn empty_target_is_one_empty_window_as_xdelta3_writes_it() {
    assert_eq!(Encoder::new().encode(b"abc", b""), [0xD6, 0xC3, 0xC4, 0, 0, 0, 5, 0, 0, 0, 0, 0]);
    // A header alone is still a valid, empty delta for our decoder.
    assert_eq!(decode(b"abc", &[0xD6, 0xC3, 0xC4, 0, 0]), Ok(Vec::new()));
}

#[test]
fn streaming_matches_one_shot_for_every_split() {
    let source = b"The VCDIFF encoding format, window by window".repeat(30);
    let mut target = source.clone();
    target.splice(100..120, b"-- changed --".iter().copied());
    let delta = Encoder::new().window_size(1024).encode(&source, &target);
    for chunk in [1, 2, 7, 64, delta.len()] {
        let mut d = Decoder::new(&source[..]);
        let mut streamed = Vec::new();
        for piece in delta.chunks(chunk) {
            streamed.extend_from_slice(d.push(piece).unwrap());
        }
        assert_eq!(streamed, target);
        assert_eq!(d.finish().unwrap(), target);
    }
}

#[test]
fn custom_code_table_round_trips() {
    // The default table with its opcodes reversed: same instructions, different bytes.
    let default = CodeTable::default_table();
    let mut entries = default.entries;
    entries.reverse();
    let table = CodeTable { entries, near_size: 4, same_size: 3 };
    let source = b"custom code tables are rare but legal ".repeat(50);
    let mut target = source.clone();
    target.extend_from_slice(b"and decodable");
    let encoder = Encoder::new().code_table(table).expect("complete table");
    let delta = encoder.encode(&source, &target);
    assert_eq!(delta[4], 0x02, "VCD_CODETABLE set");
    assert_eq!(decode(&source, &delta).unwrap(), target);
    // Different cache sizes change the address modes both sides use.
    let small = CodeTable { entries: default.entries, near_size: 2, same_size: 1 };
    let string = small.to_string_form();
    let small = CodeTable::from_string_form(&string, 2, 1);
    assert!(small.is_none(), "modes 4..8 of the default table do not exist with 2 + 1 caches");
}

#[test]
fn custom_code_table_with_embedded_magic_is_read() {
    let default = CodeTable::default_table();
    let mut entries = default.entries;
    entries.swap(20, 21);
    let table = CodeTable { entries, near_size: 4, same_size: 3 };
    // Build the header by hand with a complete embedded VCDIFF file (open-vcdiff's reading).
    let embedded = Encoder::new().encode(&default.to_string_form(), &table.to_string_form());
    let mut delta = Vec::new();
    header::FileHeader::write_with_code_table(&mut delta, &table, &embedded);
    let body = Encoder::new().code_table(table).unwrap().encode(b"abcdefgh", b"abcdefghabcdefgh");
    // Replace the body's own header (which embeds bare windows) with the hand-built one.
    let own_header_len = {
        let Status::Complete(_, n) = header::FileHeader::parse(&body, false).unwrap() else { panic!() };
        n
    };
    delta.extend_from_slice(&body[own_header_len..]);
    assert_eq!(decode(b"abcdefgh", &delta).unwrap(), b"abcdefghabcdefgh");
}

use header::Status;

#[test]
fn limits_are_checked_before_allocating() {
    // A window declaring 4 GiB of output: rejected by the window limit.
    let mut delta = vec![0xD6, 0xC3, 0xC4, 0, 0, 0];
    let mut body = Vec::new();
    varint::write(&mut body, 4 << 30); // target window length
    body.extend_from_slice(&[0, 0, 0, 0]);
    varint::write(&mut delta, body.len() as u64);
    delta.extend_from_slice(&body);
    assert!(matches!(decode(b"", &delta), Err(DecodeError::WindowTooLarge { size, .. }) if size == 4 << 30));
    let small_total = DecoderConfig::default().max_output_size(100);
    let ok = Encoder::new().window_size(1024).encode(b"", &[1u8; 50]);
    assert!(decode_with_config(b"", &ok, &small_total).is_ok());
    let too_big = Encoder::new().window_size(1024).encode(b"", &[1u8; 3000]);
    assert!(matches!(decode_with_config(b"", &too_big, &small_total), Err(DecodeError::OutputTooLarge { .. })));
}

#[test]
fn target_segments_can_be_refused() {
    // Window 1: ADD "abcd". Window 2: VCD_TARGET segment 0..4, COPY 4 from 0.
    let mut delta = vec![0xD6, 0xC3, 0xC4, 0, 0];
    let w1 = window::WindowParts {
        segment: window::Segment::None,
        target_len: 4,
        checksum: None,
        data: b"abcd",
        inst: &[5],
        addr: &[],
    };
    w1.write(&mut delta);
    let w2 = window::WindowParts {
        segment: window::Segment::Target { pos: 0, len: 4 },
        target_len: 4,
        checksum: None,
        data: &[],
        inst: &[20],
        addr: &[0],
    };
    w2.write(&mut delta);
    assert_eq!(decode(b"", &delta).unwrap(), b"abcdabcd");
    let refuse = DecoderConfig::default().allow_target_segments(false);
    assert_eq!(decode_with_config(b"", &delta, &refuse), Err(DecodeError::TargetSegmentRefused));
}

#[test]
fn secondary_compression_is_a_typed_error() {
    assert_eq!(decode(b"", &[0xD6, 0xC3, 0xC4, 0, 0x01, 2]), Err(DecodeError::SecondaryCompression(2)));
    assert_eq!(decode(b"", &[0xD6, 0xC3, 0xC4, 0, 0x08]), Err(DecodeError::UnknownHeaderIndicator(8)));
    assert_eq!(decode(b"", &[0xD6, 0xC3, 0xC5]), Err(DecodeError::BadMagic));
    assert_eq!(decode(b"", &[0xD6, 0xC3, 0xC4, 1, 0]), Err(DecodeError::UnsupportedVersion(1)));
    assert_eq!(decode(b"", &[0xD6, 0xC3]), Err(DecodeError::Truncated));
}

#[test]
fn copy_address_must_be_before_here() {
    // COPY 4 in VCD_SELF mode from address 0 at here = 0: the address is not yet decoded.
    let mut delta = vec![0xD6, 0xC3, 0xC4, 0, 0];
    window::WindowParts {
        segment: window::Segment::None,
        target_len: 4,
        checksum: None,
        data: &[],
        inst: &[20],
        addr: &[0],
    }
    .write(&mut delta);
    assert_eq!(decode(b"", &delta), Err(DecodeError::InvalidAddress));
}

#[test]
fn overlapping_copy_repeats_a_pattern() {
    // ADD "ab", then COPY 10 from address 0 (VCD_SELF): "ababababababab".
    let mut delta = vec![0xD6, 0xC3, 0xC4, 0, 0];
    window::WindowParts {
        segment: window::Segment::None,
        target_len: 12,
        checksum: None,
        data: b"ab",
        inst: &[3, 19, 10],
        addr: &[0],
    }
    .write(&mut delta);
    assert_eq!(decode(b"", &delta).unwrap(), b"abababababab");
}

#[test]
fn integers_of_every_length_are_read() {
    // ADD 4 "abcd", then COPY 8 from address 0 (VCD_SELF), with the sizes and the address
    // padded with leading zero groups to 1–5 bytes: the decoder's fast path reads up to four,
    // the general reader the rest and the last bytes of a section.
    fn padded(value: u8, len: usize) -> Vec<u8> {
        let mut bytes = vec![0x80; len - 1];
        bytes.push(value);
        bytes
    }
    for len in 1..=5 {
        let inst = [vec![1], padded(4, len), vec![19], padded(8, len)].concat();
        let mut delta = vec![0xD6, 0xC3, 0xC4, 0, 0];
        window::WindowParts {
            segment: window::Segment::None,
            target_len: 12,
            checksum: None,
            data: b"abcd",
            inst: &inst,
            addr: &padded(0, len),
        }
        .write(&mut delta);
        assert_eq!(decode(b"", &delta).as_deref(), Ok(&b"abcdabcdabcd"[..]), "{len}-byte integers");
    }
}

/// Findings of a review for hostile input, each pinned by a test.
mod review {
    use super::*;

    fn table_delta(near: u8, same: u8) -> Vec<u8> {
        // A header whose code table is the default table's string copied whole (one COPY of
        // 1536 bytes from the default string), with the given cache sizes.
        let mut windows = Vec::new();
        window::WindowParts {
            segment: window::Segment::Source { pos: 0, len: 1536 },
            target_len: 1536,
            checksum: None,
            data: &[],
            inst: &[19, 0x8C, 0x00],
            addr: &[0],
        }
        .write(&mut windows);
        let mut out = vec![0xD6, 0xC3, 0xC4, 0, 0x02];
        varint::write(&mut out, 2 + windows.len() as u64);
        out.push(near);
        out.push(same);
        out.extend_from_slice(&windows);
        out
    }

    #[test]
    fn cache_sizes_beyond_a_byte_of_modes_are_refused() {
        let mut delta = table_delta(254, 3);
        delta.extend_from_slice(&[0x00, 0x09, 0x05, 0x00, 0x01, 0x02, 0x01, 0x61, 0x02, 0x14, 0x00]);
        assert_eq!(decode(b"", &delta), Err(DecodeError::InvalidCodeTable));
        // The same table with sizes that fit is accepted and decodes.
        let mut ok = table_delta(4, 3);
        window::WindowParts {
            segment: window::Segment::None,
            target_len: 1,
            checksum: None,
            data: b"a",
            inst: &[2],
            addr: &[],
        }
        .write(&mut ok);
        assert_eq!(decode(b"", &ok), Ok(b"a".to_vec()));
    }

    #[test]
    fn nested_code_tables_do_not_recurse() {
        // Each level's code-table delta is itself a file with a code table.
        let mut level = vec![0x04, 0x03];
        for _ in 0..2000 {
            let mut next = vec![0x04, 0x03, 0xD6, 0xC3, 0xC4, 0, 0x02];
            varint::write(&mut next, level.len() as u64);
            next.extend_from_slice(&level);
            if next.len() > 60_000 {
                break;
            }
            level = next;
        }
        let mut delta = vec![0xD6, 0xC3, 0xC4, 0, 0x02];
        varint::write(&mut delta, level.len() as u64);
        delta.extend_from_slice(&level);
        assert_eq!(decode(b"", &delta), Err(DecodeError::InvalidCodeTable));
    }

    /// A window of `len` bytes of `byte`: one RUN.
    fn run_window(byte: u8, len: u64, out: &mut Vec<u8>) {
        let mut inst = vec![0x00];
        varint::write(&mut inst, len);
        window::WindowParts {
            segment: window::Segment::None,
            target_len: len,
            checksum: None,
            data: &[byte],
            inst: &inst,
            addr: &[],
        }
        .write(out);
    }

    #[test]
    fn many_small_windows_grow_the_output_by_doubling_yet_within_the_limit() {
        // 3000 windows of 1 KiB: the buffer doubles (reserving each window exactly would move
        // the whole output every time), but never past the configured total.
        let mut delta = vec![0xD6, 0xC3, 0xC4, 0, 0];
        for i in 0..3000u32 {
            run_window(b'a' + (i % 26) as u8, 1024, &mut delta);
        }
        let limit = 3000 * 1024;
        let out = decode_with_config(b"", &delta, &DecoderConfig::default().max_output_size(limit)).unwrap();
        assert_eq!(out.len() as u64, limit);
        assert!(out.capacity() as u64 <= limit, "capacity {} over the limit", out.capacity());
        assert!(out.chunks(1024).enumerate().all(|(i, w)| w.iter().all(|&b| b == b'a' + (i % 26) as u8)));
        let tight = DecoderConfig::default().max_output_size(limit - 1);
        assert_eq!(decode_with_config(b"", &delta, &tight), Err(DecodeError::OutputTooLarge { limit: limit - 1 }));
    }

    #[test]
    fn a_window_past_the_output_limit_is_refused_on_its_header() {
        let mut d = Decoder::with_config(&b""[..], DecoderConfig::default().max_output_size(100));
        let mut first = vec![0xD6, 0xC3, 0xC4, 0, 0];
        run_window(b'x', 60, &mut first);
        assert_eq!(d.push(&first).unwrap(), &[b'x'; 60][..]);
        // The next window's first bytes (indicator, delta length, target length 60): 120 in
        // all is past the limit, known before its body is sent or buffered.
        let mut second = Vec::new();
        run_window(b'y', 60, &mut second);
        assert_eq!(d.push(&second[..3]), Err(DecodeError::OutputTooLarge { limit: 100 }));
        // And the decoder stays failed, keeping nothing of what follows.
        assert_eq!(d.push(&second[3..]), Err(DecodeError::OutputTooLarge { limit: 100 }));
    }

    #[test]
    fn many_empty_windows_cost_little() {
        let mut delta = vec![0xD6, 0xC3, 0xC4, 0, 0];
        for _ in 0..200_000 {
            delta.extend_from_slice(&[0x00, 0x05, 0x00, 0x00, 0x00, 0x00, 0x00]);
        }
        assert_eq!(decode(b"", &delta), Ok(Vec::new()));
    }

    #[test]
    fn declared_target_is_checked_before_the_window_arrives() {
        // A window claiming 1 TiB: refused on its first bytes, not after buffering its body.
        let mut d = Decoder::new(&b""[..]);
        d.push(&[0xD6, 0xC3, 0xC4, 0, 0]).unwrap();
        let mut head = vec![0x00];
        varint::write(&mut head, 1 << 30);
        varint::write(&mut head, 1 << 40);
        assert!(matches!(d.push(&head), Err(DecodeError::WindowTooLarge { .. })));
    }

    #[test]
    fn header_delivered_byte_by_byte_is_parsed() {
        let mut delta = table_delta(4, 3);
        window::WindowParts {
            segment: window::Segment::None,
            target_len: 2,
            checksum: None,
            data: b"ok",
            inst: &[3],
            addr: &[],
        }
        .write(&mut delta);
        let mut d = Decoder::new(&b""[..]);
        for b in &delta {
            d.push(std::slice::from_ref(b)).unwrap();
        }
        assert_eq!(d.finish().unwrap(), b"ok");
    }
}

/// Window-level rules of RFC 3284 §4.3 and §5.1, on hand-built windows.
mod window_rules {
    use super::*;
    use window::{Segment, WindowParts};

    fn file(windows: &[WindowParts<'_>]) -> Vec<u8> {
        let mut out = vec![0xD6, 0xC3, 0xC4, 0, 0];
        for w in windows {
            w.write(&mut out);
        }
        out
    }

    #[test]
    fn caches_are_reset_every_window() {
        let source = b"0123456789";
        let seg = Segment::Source { pos: 0, len: 10 };
        // Window 1: COPY 4 from address 5 (VCD_SELF): same[5] = 5.
        let w1 = WindowParts { segment: seg, target_len: 4, checksum: None, data: &[], inst: &[20], addr: &[5] };
        // Window 2: COPY 4 in the first same mode (6), byte 5: address same[5], which a fresh
        // window holds as 0.
        let w2 =
            WindowParts { segment: seg, target_len: 4, checksum: None, data: &[], inst: &[20 + 6 * 16], addr: &[5] };
        assert_eq!(decode(source, &file(&[w1, w2])).unwrap(), b"56780123");
        // Within one window the same cache does carry the address.
        let w = WindowParts {
            segment: seg,
            target_len: 8,
            checksum: None,
            data: &[],
            inst: &[20, 20 + 6 * 16],
            addr: &[5, 5],
        };
        assert_eq!(decode(source, &file(&[w])).unwrap(), b"56785678");
    }

    #[test]
    fn section_lengths_must_add_up_to_the_delta_length() {
        let w =
            WindowParts { segment: Segment::None, target_len: 2, checksum: None, data: b"ab", inst: &[3], addr: &[] };
        let mut delta = file(&[w]);
        assert_eq!(decode(b"", &delta).unwrap(), b"ab");
        // Byte 6 is the delta length; claiming one byte more makes the window end inside
        // nothing (truncated), one byte less makes the lengths disagree.
        delta[6] -= 1;
        assert_eq!(decode(b"", &delta), Err(DecodeError::LengthMismatch));
        delta[6] += 2;
        assert_eq!(decode(b"", &delta), Err(DecodeError::Truncated));
    }

    #[test]
    fn declared_target_length_is_verified() {
        let short =
            WindowParts { segment: Segment::None, target_len: 3, checksum: None, data: b"ab", inst: &[3], addr: &[] };
        assert_eq!(decode(b"", &file(&[short])), Err(DecodeError::TargetLengthMismatch));
        let long =
            WindowParts { segment: Segment::None, target_len: 1, checksum: None, data: b"ab", inst: &[3], addr: &[] };
        assert_eq!(decode(b"", &file(&[long])), Err(DecodeError::TargetLengthMismatch));
        let unread =
            WindowParts { segment: Segment::None, target_len: 1, checksum: None, data: b"ab", inst: &[2], addr: &[] };
        assert_eq!(decode(b"", &file(&[unread])), Err(DecodeError::TargetLengthMismatch));
    }

    #[test]
    fn compressed_sections_are_refused() {
        let w =
            WindowParts { segment: Segment::None, target_len: 2, checksum: None, data: b"ab", inst: &[3], addr: &[] };
        let mut delta = file(&[w]);
        delta[8] = 0x01; // Delta_Indicator: VCD_DATACOMP
        assert_eq!(decode(b"", &delta), Err(DecodeError::CompressedSections(1)));
    }

    #[test]
    fn window_indicator_with_both_segments_is_refused() {
        assert_eq!(
            decode(b"abc", &[0xD6, 0xC3, 0xC4, 0, 0, 0x03, 1, 0, 5, 0, 0, 0, 0, 0]),
            Err(DecodeError::InvalidWindowIndicator(3))
        );
        assert_eq!(decode(b"abc", &[0xD6, 0xC3, 0xC4, 0, 0, 0x08]), Err(DecodeError::InvalidWindowIndicator(8)));
    }

    #[test]
    fn copy_may_run_from_the_segment_into_the_target_as_open_vcdiff_allows() {
        // Segment "ab"; target: COPY 6 from address 0 = "ab" then the target's own "abab".
        let w = WindowParts {
            segment: Segment::Source { pos: 0, len: 2 },
            target_len: 6,
            checksum: None,
            data: &[],
            inst: &[19, 6],
            addr: &[0],
        };
        assert_eq!(decode(b"ab", &file(&[w])).unwrap(), b"ababab");
    }
}

/// The loop specialised to the default code table (`default_loop`) must do exactly what the
/// general interpreter does, on real deltas and on every corruption of them: the same bytes
/// or the same error.
#[test]
fn specialised_loop_agrees_with_the_general_interpreter() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/models/bunny/dlod");
    let read = |name: &str| std::fs::read(dir.join(name)).expect("the shared LOD corpus");
    let (old, new) = (read("lod090.x3d"), read("lod100.x3d"));
    // Cut to 200 KB so that thousands of mutated decodes stay quick; windows of 16 KiB so that
    // many windows start, end and reset their caches.
    let (old, new) = (&old[..200_000], &new[..200_000]);
    let mut seeds: Vec<(&[u8], Vec<u8>)> = Vec::new();
    for level in [1, 2, 6] {
        seeds.push((old, Encoder::new().level(level).encode(old, new)));
        seeds.push((old, Encoder::new().level(level).window_size(16 << 10).encode(old, new)));
        seeds.push((old, Encoder::new().level(level).format(Format::Xdelta3Checksum).encode(old, new)));
    }
    // Runs, long literals and self-overlapping copies.
    let mut odd = vec![7u8; 5000];
    odd.extend((0..3000u32).map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8));
    odd.extend(b"abcabcabcabcabcabcabcabcabcabcabcabcabcabcabc".repeat(50));
    seeds.push((b"", Encoder::new().encode(b"", &odd)));
    seeds.push((&odd[..4000], Encoder::new().encode(&odd[..4000], &odd)));
    let general = DecoderConfig::default().general_only();
    let specialised = DecoderConfig::default();
    let mut seed = 0x5eed;
    let mut decoded_after_mutation = 0;
    for (source, delta) in &seeds {
        let reference = decode_with_config(source, delta, &general);
        assert!(reference.is_ok(), "seed deltas decode");
        assert_eq!(decode_with_config(source, delta, &specialised), reference);
        for _ in 0..300 {
            let mut bad = delta.clone();
            match lcg(&mut seed) % 4 {
                0 => bad.truncate(lcg(&mut seed) as usize % bad.len()),
                1 => {
                    for _ in 0..1 + lcg(&mut seed) % 4 {
                        let at = lcg(&mut seed) as usize % bad.len();
                        bad[at] ^= 1 << (lcg(&mut seed) % 8);
                    }
                }
                2 => {
                    let at = lcg(&mut seed) as usize % bad.len();
                    bad[at] = lcg(&mut seed) as u8;
                }
                _ => {
                    let at = lcg(&mut seed) as usize % bad.len();
                    bad.insert(at, lcg(&mut seed) as u8);
                }
            }
            let want = decode_with_config(source, &bad, &general);
            decoded_after_mutation += usize::from(want.is_ok());
            assert_eq!(decode_with_config(source, &bad, &specialised), want);
        }
    }
    // Flips inside literal data still decode: the comparison reached whole windows.
    assert!(decoded_after_mutation > 50, "{decoded_after_mutation}");
}
