//! The SDCH-encoded body (SDCH rules 5, 17, 18): the 8-character server id, a NUL byte, then
//! VCDIFF of the content against the dictionary payload.

use super::error::SdchDecodeError;
use super::file::SdchDictionary;
use super::id::SdchId;
use crate::vcdiff::{DecoderConfig, Encoder, Format, decode_with_config};

/// Length of the body header: server id and NUL.
///
/// ```
/// assert_eq!(tower_delta::dictionary::sdch::SDCH_HEADER_LEN, 9);
/// ```
pub const SDCH_HEADER_LEN: usize = SdchId::LEN + 1;

/// Encodes response bodies with an SDCH dictionary.
///
/// The VCDIFF is open-vcdiff's `S` dialect with its per-window checksum (Adler-32 seeded
/// with 0, a varint), sections not interleaved: Chromium's decoder (open-vcdiff) verifies the
/// checksum, which is SDCH's only end-to-end integrity check (rule 18). With
/// `checksum(false)` the VCDIFF is strict RFC 3284 instead, which open-vcdiff reads as well.
/// Every window takes its source segment from the dictionary payload (VCD_SOURCE) or none;
/// none takes it from earlier output (VCD_TARGET), which Chromium refuses (rule 17).
///
/// ```
/// use tower_delta::dictionary::sdch::{SdchDictionary, SdchEncoder, decode_sdch};
///
/// let dict = SdchDictionary::builder("example.com").payload(&b"<html><head><title>Models</title>"[..]).build()?;
/// let page = b"<html><head><title>Models</title></head><body>bunny</body></html>";
///
/// let body = SdchEncoder::new().encode(&dict, page);
/// assert_eq!(&body[..8], dict.server_id().as_bytes());
/// assert_eq!((body[8], body[9 + 3]), (0, b'S')); // NUL, then VCDIFF version 'S'
/// assert_eq!(decode_sdch([&dict], &body, 1 << 20)?, page);
///
/// let plain = SdchEncoder::new().level(9).checksum(false).encode(&dict, page);
/// assert_eq!(plain[9 + 3], 0); // RFC 3284
/// assert_eq!(decode_sdch([&dict], &plain, 1 << 20)?, page);
/// # Ok::<_, Box<dyn std::error::Error>>(())
/// ```
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SdchEncoder {
    level: u8,
    checksum: bool,
}

impl Default for SdchEncoder {
    fn default() -> Self {
        SdchEncoder { level: 6, checksum: true }
    }
}

impl SdchEncoder {
    /// An encoder at VCDIFF level 6, with the open-vcdiff checksum.
    pub fn new() -> Self {
        Self::default()
    }

    /// VCDIFF encoder level, 1 (fast) to 9 (small); values outside are clamped.
    pub fn level(mut self, level: u8) -> Self {
        self.level = level.clamp(1, 9);
        self
    }

    /// Whether to write open-vcdiff's checksummed `S` dialect (default true) or strict RFC
    /// 3284 without a checksum.
    pub fn checksum(mut self, checksum: bool) -> Self {
        self.checksum = checksum;
        self
    }

    /// The VCDIFF dialect this encoder writes.
    ///
    /// ```
    /// use tower_delta::dictionary::sdch::SdchEncoder;
    /// use tower_delta::vcdiff::Format;
    ///
    /// assert_eq!(SdchEncoder::new().format(), Format::OpenVcdiff { interleaved: false, checksum: true });
    /// assert_eq!(SdchEncoder::new().checksum(false).format(), Format::Rfc3284);
    /// ```
    pub fn format(&self) -> Format {
        // Not interleaved: open-vcdiff reads both (it takes a window whose data and address
        // sections are empty as interleaved), and the plain layout is RFC 3284's plus the
        // checksum, which keeps the output checkable by RFC 3284 decoders such as xdelta3
        // once the checksum is taken out (see tests/sdch_wire.rs).
        if self.checksum { Format::OpenVcdiff { interleaved: false, checksum: true } } else { Format::Rfc3284 }
    }

    /// The SDCH body of `content`: server id, NUL, VCDIFF against the payload.
    pub fn encode(&self, dictionary: &SdchDictionary, content: &[u8]) -> Vec<u8> {
        let mut out = Vec::with_capacity(SDCH_HEADER_LEN + content.len() / 4 + 64);
        out.extend_from_slice(dictionary.server_id().as_bytes());
        out.push(0);
        // Our encoder only ever writes VCD_SOURCE or self-contained windows.
        Encoder::new().level(self.level).format(self.format()).encode_into(dictionary.payload(), content, &mut out);
        out
    }
}

/// Encodes `content` with the default [`SdchEncoder`].
///
/// ```
/// use tower_delta::dictionary::sdch::{SdchDictionary, decode_sdch, encode_sdch};
///
/// let dict = SdchDictionary::builder("example.com").payload(&b"shared words"[..]).build()?;
/// let body = encode_sdch(&dict, b"shared words, shared words");
/// assert_eq!(decode_sdch([&dict], &body, 1 << 20)?, b"shared words, shared words");
/// # Ok::<_, Box<dyn std::error::Error>>(())
/// ```
pub fn encode_sdch(dictionary: &SdchDictionary, content: &[u8]) -> Vec<u8> {
    SdchEncoder::new().encode(dictionary, content)
}

/// Splits an SDCH body into its server id and its VCDIFF data, checking the header as
/// Chromium did: 8 URL-safe base64 characters, then NUL.
///
/// ```
/// use tower_delta::dictionary::sdch::{SdchDecodeError, split_sdch_body};
///
/// let (id, vcdiff) = split_sdch_body(b"8xlXpJlY\0\xd6\xc3\xc4S")?;
/// assert_eq!((id.as_str(), vcdiff), ("8xlXpJlY", &b"\xd6\xc3\xc4S"[..]));
/// assert_eq!(split_sdch_body(b"8xlXpJlY\n\xd6\xc3\xc4S"), Err(SdchDecodeError::MissingNul));
/// # Ok::<_, SdchDecodeError>(())
/// ```
pub fn split_sdch_body(body: &[u8]) -> Result<(SdchId, &[u8]), SdchDecodeError> {
    let (header, vcdiff) = body.split_at_checked(SDCH_HEADER_LEN).ok_or(SdchDecodeError::TooShort)?;
    let id = SdchId::parse(&header[..SdchId::LEN]).ok_or(SdchDecodeError::InvalidServerId)?;
    if header[SdchId::LEN] != 0 {
        return Err(SdchDecodeError::MissingNul);
    }
    Ok((id, vcdiff))
}

/// Decodes an SDCH body with whichever of `dictionaries` its server id names, producing at
/// most `max_output` bytes.
///
/// Decoding is as strict as Chromium's: VCD_TARGET windows are refused, checksums are
/// verified, and the output limit (which also caps each window) is enforced before anything
/// is allocated.
///
/// ```
/// use tower_delta::dictionary::sdch::{SdchDecodeError, SdchDictionary, decode_sdch, encode_sdch};
///
/// let a = SdchDictionary::builder("example.com").payload(&b"alpha"[..]).build()?;
/// let b = SdchDictionary::builder("example.org").payload(&b"beta"[..]).build()?;
/// let body = encode_sdch(&b, b"beta beta beta");
/// assert_eq!(decode_sdch([&a, &b], &body, 1 << 20)?, b"beta beta beta");
///
/// assert_eq!(decode_sdch([&a], &body, 1 << 20), Err(SdchDecodeError::UnknownDictionary(b.server_id())));
/// assert!(matches!(decode_sdch([&b], &body, 4), Err(SdchDecodeError::Vcdiff(_))));
/// assert!(matches!(decode_sdch([&b], &body[..body.len() - 1], 1 << 20), Err(SdchDecodeError::Vcdiff(_))));
/// # Ok::<_, Box<dyn std::error::Error>>(())
/// ```
pub fn decode_sdch<'a>(
    dictionaries: impl IntoIterator<Item = &'a SdchDictionary>,
    body: &[u8],
    max_output: u64,
) -> Result<Vec<u8>, SdchDecodeError> {
    let (id, vcdiff) = split_sdch_body(body)?;
    let dictionary =
        dictionaries.into_iter().find(|d| d.server_id() == id).ok_or(SdchDecodeError::UnknownDictionary(id))?;
    let config =
        DecoderConfig::default().max_output_size(max_output).max_window_size(max_output).allow_target_segments(false);
    Ok(decode_with_config(dictionary.payload(), vcdiff, &config)?)
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use crate::vcdiff::DecodeError;

    /// Reads a varint at `*pos` (RFC 3284 §2).
    fn varint(data: &[u8], pos: &mut usize) -> u64 {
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

    /// The Win_Indicator of every window of a VCDIFF file without header extras.
    pub(in crate::dictionary::sdch) fn window_indicators(vcdiff: &[u8]) -> Vec<u8> {
        assert_eq!(&vcdiff[..3], b"\xd6\xc3\xc4");
        assert_eq!(vcdiff[4], 0, "no secondary compressor, code table or application header");
        let mut pos = 5;
        let mut out = Vec::new();
        while pos < vcdiff.len() {
            let indicator = vcdiff[pos];
            pos += 1;
            if indicator & 0x03 != 0 {
                varint(vcdiff, &mut pos);
                varint(vcdiff, &mut pos);
            }
            let len = varint(vcdiff, &mut pos);
            pos += len as usize;
            out.push(indicator);
        }
        assert_eq!(pos, vcdiff.len());
        out
    }

    fn dictionary() -> SdchDictionary {
        let payload: Vec<u8> = (0..40_000u32).flat_map(|i| format!("<vertex id=\"{i}\"/>").into_bytes()).collect();
        SdchDictionary::builder("example.com").payload(payload).build().unwrap()
    }

    #[test]
    fn no_window_takes_its_source_from_the_target() {
        let dict = dictionary();
        // Repetitive content spanning two 8 MiB windows: an encoder allowed VCD_TARGET would
        // use it for the second window.
        let mut content = dict.payload().repeat(12);
        content.extend_from_slice(b"tail");
        assert!(content.len() > 8 << 20);
        for encoder in [SdchEncoder::new().level(1), SdchEncoder::new().level(1).checksum(false)] {
            let body = encoder.encode(&dict, &content);
            let indicators = window_indicators(&body[SDCH_HEADER_LEN..]);
            assert_eq!(indicators.len(), 2);
            for indicator in indicators {
                assert_eq!(indicator & 0x02, 0, "VCD_TARGET set");
                assert_eq!(indicator & 0x01, 0x01, "VCD_SOURCE: the payload is the source");
                assert_eq!(indicator & 0x04 != 0, encoder.format() != Format::Rfc3284, "checksum bit");
            }
            assert_eq!(decode_sdch([&dict], &body, 64 << 20).unwrap(), content);
        }
    }

    #[test]
    fn the_checksum_catches_a_changed_byte() {
        let dict = dictionary();
        let content = [dict.payload(), b"new literal text that is not in the dictionary"].concat();
        let mut body = encode_sdch(&dict, &content);
        // A byte of the ADD data: the instructions stay valid, the output changes.
        let at = body.windows(11).position(|w| w == b"new literal").unwrap() + 4;
        body[at] ^= 0x20;
        assert!(matches!(
            decode_sdch([&dict], &body, 1 << 20),
            Err(SdchDecodeError::Vcdiff(DecodeError::ChecksumMismatch { .. }))
        ));
    }

    #[test]
    fn the_delta_is_against_the_payload_not_the_file() {
        let dict = dictionary();
        let body = encode_sdch(&dict, dict.payload());
        assert!(body.len() < 64, "{} bytes", body.len());
        let header_only = crate::vcdiff::decode(dict.file(), &body[SDCH_HEADER_LEN..]);
        assert_ne!(header_only.ok().as_deref(), Some(dict.payload()));
    }

    #[test]
    fn header_errors_are_typed() {
        use SdchDecodeError as E;
        let dict = dictionary();
        let body = encode_sdch(&dict, b"content");
        assert_eq!(split_sdch_body(&body[..8]), Err(E::TooShort));
        assert_eq!(split_sdch_body(b"8xlXpJl\0\0"), Err(E::InvalidServerId));
        assert_eq!(split_sdch_body(b"8xlXpJl+\0"), Err(E::InvalidServerId));
        assert_eq!(split_sdch_body(b"8xlXpJlYx"), Err(E::MissingNul));
        assert_eq!(split_sdch_body(b"8xlXpJlY\0"), Ok((SdchId::parse(b"8xlXpJlY").unwrap(), &[][..])));
        assert_eq!(decode_sdch([], &body, 1 << 20), Err(E::UnknownDictionary(dict.server_id())));
        assert_eq!(decode_sdch([&dict], &body[..9], 1 << 20), Err(E::Vcdiff(DecodeError::Truncated)));
        for cut in 9..body.len() {
            let decoded = decode_sdch([&dict], &body[..cut], 1 << 20);
            // A VCDIFF header without windows is a complete, empty delta: VCDIFF cannot tell
            // a cut at a window boundary from the end, so only Content-Length can.
            if cut == SDCH_HEADER_LEN + 5 {
                assert_eq!(decoded, Ok(Vec::new()));
            } else {
                assert!(decoded.is_err(), "cut at {cut}");
            }
        }
    }

    #[test]
    fn a_vcd_target_window_is_refused() {
        // A self-contained first window writing "abcd", then a window whose source segment
        // is that output (VCD_TARGET, length 4, position 0) copying it.
        let dict = SdchDictionary::builder("example.com").build().unwrap();
        let mut body = dict.server_id().as_bytes().to_vec();
        body.push(0);
        body.extend_from_slice(&[0xd6, 0xc3, 0xc4, 0x00, 0x00]);
        body.extend_from_slice(&[0x00, 0x0a, 0x04, 0x00, 0x04, 0x01, 0x00, b'a', b'b', b'c', b'd', 0x05]);
        body.extend_from_slice(&[0x02, 0x04, 0x00, 0x07, 0x04, 0x00, 0x00, 0x01, 0x01, 0x14, 0x00]);
        let vcdiff = &body[SDCH_HEADER_LEN..];
        assert_eq!(crate::vcdiff::decode(&[], vcdiff).unwrap(), b"abcdabcd");
        assert_eq!(
            decode_sdch([&dict], &body, 1 << 20),
            Err(SdchDecodeError::Vcdiff(DecodeError::TargetSegmentRefused))
        );
    }

    #[test]
    fn an_empty_body_encodes_and_decodes() {
        let dict = dictionary();
        let body = encode_sdch(&dict, b"");
        assert_eq!(decode_sdch([&dict], &body, 0).unwrap(), b"");
    }
}
