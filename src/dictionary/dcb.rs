//! `dcb`, Dictionary-Compressed Brotli (RFC 9842 §4): a 36-byte header (magic and dictionary
//! hash) followed by a Shared Brotli stream whose raw dictionary is the shared dictionary,
//! window at most 16 MB.
//!
//! rust-brotli's custom dictionary is a prefix of the window; Google's decoder attaches a raw
//! dictionary as a compound dictionary, addressed just beyond the window. Both resolve every
//! distance rust-brotli emits to the same byte, because rust-brotli turns off the static
//! dictionary when a custom one is set (the one case where the two addressings differ);
//! `tests/dictionary_interop.rs` checks this against Google's library in both directions.

use std::fmt;

use brotli::enc::StandardAlloc;
use brotli::enc::encode::{BrotliEncoderOperation, BrotliEncoderParameter, BrotliEncoderStateStruct};
use brotli::{BrotliDecompressStream, BrotliResult, BrotliState};

use super::error::DictionaryError;
use super::hash::DictionaryHash;
use super::{ceil_log2, check_header};

/// The first 4 bytes of every `dcb` body.
///
/// ```
/// assert_eq!(tower_delta::dictionary::DCB_MAGIC, [0xff, 0x44, 0x43, 0x42]);
/// ```
pub const DCB_MAGIC: [u8; 4] = [0xff, 0x44, 0x43, 0x42];

/// Length of the `dcb` header: the magic and the 32-byte hash.
///
/// ```
/// assert_eq!(tower_delta::dictionary::DCB_HEADER_LEN, 36);
/// ```
pub const DCB_HEADER_LEN: usize = DCB_MAGIC.len() + DictionaryHash::LEN;

/// Brotli quality used unless told otherwise: 5, the usual choice for compressing on the fly
/// (11 is for precompressed files; it is tens of times slower).
///
/// ```
/// assert_eq!(tower_delta::dictionary::DEFAULT_DCB_QUALITY, 5);
/// ```
pub const DEFAULT_DCB_QUALITY: u32 = 5;

/// The largest brotli window exponent RFC 9842 §4 allows: 2^24 − 16 bytes, the 16 MB that
/// clients advertising `dcb` must handle (and the largest window of standard brotli).
///
/// ```
/// assert_eq!(tower_delta::dictionary::MAX_DCB_WINDOW_LOG, 24);
/// ```
pub const MAX_DCB_WINDOW_LOG: u32 = 24;

/// Brotli's smallest window exponent.
const MIN_WINDOW_LOG: u32 = 10;
/// Brotli's own default window, used when the content length is unknown.
const UNKNOWN_LENGTH_WINDOW_LOG: u32 = 22;
/// Bytes of a brotli window that cannot be referenced (`BROTLI_WINDOW_GAP`).
const WINDOW_GAP: u64 = 16;
/// Qualities 0 and 1 take rust-brotli's fast path, which ignores a custom dictionary.
const QUALITIES: std::ops::RangeInclusive<u32> = 2..=11;
/// Output is produced and bounded in pieces of this size.
const CHUNK: usize = 64 * 1024;

/// The `dcb` header for a dictionary: [`DCB_MAGIC`] then the hash.
///
/// ```
/// use tower_delta::dictionary::{DictionaryHash, dcb_header};
///
/// let hash = DictionaryHash::of(b"dictionary");
/// let header = dcb_header(&hash);
/// assert_eq!(header[..4], [0xff, b'D', b'C', b'B']);
/// assert_eq!(&header[4..], hash.as_bytes());
/// ```
#[must_use]
pub fn dcb_header(hash: &DictionaryHash) -> [u8; DCB_HEADER_LEN] {
    let mut header = [0u8; DCB_HEADER_LEN];
    header[..DCB_MAGIC.len()].copy_from_slice(&DCB_MAGIC);
    header[DCB_MAGIC.len()..].copy_from_slice(hash.as_bytes());
    header
}

/// How a [`DcbEncoder`] compresses.
///
/// Default: quality [`DEFAULT_DCB_QUALITY`], content length unknown.
///
/// ```
/// use tower_delta::dictionary::{DcbEncoder, DcbOptions, DictionaryHash, decode_dcb};
///
/// let dictionary = b"a dictionary, shared by client and server";
/// let hash = DictionaryHash::of(dictionary);
/// let mut encoder = DcbEncoder::new(dictionary, &hash, DcbOptions::default())?;
/// let mut body = encoder.push(b"a body much like the dictionary")?;
/// body.extend(encoder.finish()?);
/// assert_eq!(decode_dcb(dictionary, &body, 1 << 20)?, b"a body much like the dictionary");
/// # Ok::<_, tower_delta::dictionary::DictionaryError>(())
/// ```
///
/// Customised: the best quality (for precompressing), and the exact content length, which lets
/// the encoder size its window to dictionary and content.
///
/// ```
/// use tower_delta::dictionary::{DcbEncoder, DcbOptions, DictionaryHash, decode_dcb};
///
/// let dictionary = b"a dictionary, shared by client and server";
/// let hash = DictionaryHash::of(dictionary);
/// let options = DcbOptions::new().quality(11).content_length(12);
/// let mut encoder = DcbEncoder::new(dictionary, &hash, options)?;
/// let mut body = encoder.push(b"a dictionary")?;
/// body.extend(encoder.finish()?);
/// assert_eq!(decode_dcb(dictionary, &body, 1 << 20)?, b"a dictionary");
/// # Ok::<_, tower_delta::dictionary::DictionaryError>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DcbOptions {
    quality: u32,
    content_length: Option<u64>,
}

impl Default for DcbOptions {
    fn default() -> Self {
        Self::new()
    }
}

impl DcbOptions {
    /// The defaults: quality [`DEFAULT_DCB_QUALITY`], content length unknown.
    ///
    /// ```
    /// use tower_delta::dictionary::DcbOptions;
    ///
    /// assert_eq!(DcbOptions::new(), DcbOptions::default());
    /// ```
    #[must_use]
    pub const fn new() -> Self {
        Self { quality: DEFAULT_DCB_QUALITY, content_length: None }
    }

    /// Sets the brotli quality, 2 to 11. Qualities 0 and 1 are refused: rust-brotli compresses
    /// them without the dictionary, which would defeat the coding.
    ///
    /// ```
    /// use tower_delta::dictionary::{DcbEncoder, DcbOptions, DictionaryError, DictionaryHash};
    ///
    /// let hash = DictionaryHash::of(b"d");
    /// let refused = DcbEncoder::new(b"d", &hash, DcbOptions::new().quality(1));
    /// assert_eq!(refused.err(), Some(DictionaryError::InvalidLevel(1)));
    /// ```
    #[must_use]
    pub const fn quality(mut self, quality: u32) -> Self {
        self.quality = quality;
        self
    }

    /// Declares the exact number of bytes that will be pushed (a response's `Content-Length`).
    /// A different count makes [`DcbEncoder::push`] or [`DcbEncoder::finish`] fail with
    /// [`DictionaryError::ContentLengthMismatch`].
    ///
    /// ```
    /// use tower_delta::dictionary::DcbOptions;
    ///
    /// assert_ne!(DcbOptions::new().content_length(10), DcbOptions::new());
    /// ```
    #[must_use]
    pub const fn content_length(mut self, content_length: u64) -> Self {
        self.content_length = Some(content_length);
        self
    }
}

/// A streaming `dcb` encoder: push the body in pieces, send what each call returns, then send
/// what [`finish`](Self::finish) returns. The first bytes returned are the 36-byte header.
///
/// The encoder copies the dictionary into its window when it is made, so it borrows nothing and
/// can live in a response body.
///
/// ```
/// use tower_delta::dictionary::{DcbEncoder, DcbOptions, DictionaryHash, decode_dcb};
///
/// let dictionary = b"<X3D><Scene><Shape>old</Shape></Scene></X3D>";
/// let hash = DictionaryHash::of(dictionary);
/// let mut encoder = DcbEncoder::new(dictionary, &hash, DcbOptions::new())?;
/// let mut body = Vec::new();
/// for chunk in [&b"<X3D><Scene>"[..], b"<Shape>new</Shape>", b"</Scene></X3D>"] {
///     body.extend(encoder.push(chunk)?);
/// }
/// body.extend(encoder.finish()?);
/// assert_eq!(decode_dcb(dictionary, &body, 1 << 20)?, b"<X3D><Scene><Shape>new</Shape></Scene></X3D>");
/// # Ok::<_, tower_delta::dictionary::DictionaryError>(())
/// ```
pub struct DcbEncoder {
    state: BrotliEncoderStateStruct<StandardAlloc>,
    buffer: Box<[u8]>,
    header: Option<[u8; DCB_HEADER_LEN]>,
    declared: Option<u64>,
    pushed: u64,
}

impl DcbEncoder {
    /// An encoder for `dictionary`, whose hash is `hash`.
    ///
    /// `hash` must be [`DictionaryHash::of`] the dictionary (computed once and kept); a wrong
    /// hash gives a body every client rejects.
    ///
    /// ```
    /// use tower_delta::dictionary::{DcbEncoder, DcbOptions, DictionaryHash};
    ///
    /// let hash = DictionaryHash::of(b"dictionary");
    /// let body = DcbEncoder::new(b"dictionary", &hash, DcbOptions::new())?.finish()?;
    /// assert_eq!(&body[4..36], hash.as_bytes());
    /// # Ok::<_, tower_delta::dictionary::DictionaryError>(())
    /// ```
    pub fn new(dictionary: &[u8], hash: &DictionaryHash, options: DcbOptions) -> Result<Self, DictionaryError> {
        if !QUALITIES.contains(&options.quality) {
            return Err(DictionaryError::InvalidLevel(i32::try_from(options.quality).unwrap_or(i32::MAX)));
        }
        let mut state = BrotliEncoderStateStruct::new(StandardAlloc::default());
        let size_hint = options.content_length.map_or(0, |len| u32::try_from(len).unwrap_or(u32::MAX));
        for (parameter, value) in [
            (BrotliEncoderParameter::BROTLI_PARAM_QUALITY, options.quality),
            (BrotliEncoderParameter::BROTLI_PARAM_LGWIN, window_log(dictionary.len(), options.content_length)),
            (BrotliEncoderParameter::BROTLI_PARAM_LARGE_WINDOW, 0),
            (BrotliEncoderParameter::BROTLI_PARAM_SIZE_HINT, size_hint),
        ] {
            if !state.set_parameter(parameter, value) {
                return Err(DictionaryError::BrotliEncoder);
            }
        }
        // A dictionary longer than the window is cut to its last window's worth by rust-brotli;
        // the bytes before can never be referenced anyway.
        state.set_custom_dictionary(dictionary.len(), dictionary);
        if state.allocation_failed() {
            return Err(DictionaryError::BrotliEncoder);
        }
        Ok(Self {
            state,
            buffer: vec![0u8; CHUNK].into_boxed_slice(),
            header: Some(dcb_header(hash)),
            declared: options.content_length,
            pushed: 0,
        })
    }

    /// Compresses a piece of the body; returns the bytes to send now (the header the first time,
    /// then whatever brotli has completed, often nothing until a block fills).
    ///
    /// ```
    /// use tower_delta::dictionary::{DcbEncoder, DcbOptions, DictionaryHash};
    ///
    /// let hash = DictionaryHash::of(b"d");
    /// let mut encoder = DcbEncoder::new(b"d", &hash, DcbOptions::new())?;
    /// assert_eq!(encoder.push(b"some")?.len(), 36);
    /// # Ok::<_, tower_delta::dictionary::DictionaryError>(())
    /// ```
    pub fn push(&mut self, input: &[u8]) -> Result<Vec<u8>, DictionaryError> {
        let actual = self.pushed.saturating_add(input.len() as u64);
        if let Some(declared) = self.declared.filter(|&d| actual > d) {
            return Err(DictionaryError::ContentLengthMismatch { declared, actual });
        }
        let out = self.run(BrotliEncoderOperation::BROTLI_OPERATION_PROCESS, input)?;
        self.pushed = actual;
        Ok(out)
    }

    /// Makes brotli emit everything pushed so far, at a small cost in ratio: for responses whose
    /// parts must reach the client without waiting for the rest.
    ///
    /// ```
    /// use tower_delta::dictionary::{DcbEncoder, DcbOptions, DictionaryHash};
    ///
    /// let hash = DictionaryHash::of(b"d");
    /// let mut encoder = DcbEncoder::new(b"d", &hash, DcbOptions::new())?;
    /// encoder.push(b"some")?;
    /// assert!(!encoder.flush()?.is_empty());
    /// # Ok::<_, tower_delta::dictionary::DictionaryError>(())
    /// ```
    pub fn flush(&mut self) -> Result<Vec<u8>, DictionaryError> {
        self.run(BrotliEncoderOperation::BROTLI_OPERATION_FLUSH, &[])
    }

    /// Ends the brotli stream; returns the last bytes to send.
    ///
    /// ```
    /// use tower_delta::dictionary::{DcbEncoder, DcbOptions, DictionaryError, DictionaryHash};
    ///
    /// let hash = DictionaryHash::of(b"d");
    /// let mut encoder = DcbEncoder::new(b"d", &hash, DcbOptions::new().content_length(5))?;
    /// encoder.push(b"four")?;
    /// assert_eq!(encoder.finish(), Err(DictionaryError::ContentLengthMismatch { declared: 5, actual: 4 }));
    /// # Ok::<_, DictionaryError>(())
    /// ```
    pub fn finish(mut self) -> Result<Vec<u8>, DictionaryError> {
        if let Some(declared) = self.declared.filter(|&d| d != self.pushed) {
            return Err(DictionaryError::ContentLengthMismatch { declared, actual: self.pushed });
        }
        self.run(BrotliEncoderOperation::BROTLI_OPERATION_FINISH, &[])
    }

    /// Feeds `input` with `op` until brotli has taken it all and has nothing more to give (for
    /// FINISH: until the stream is complete).
    fn run(&mut self, op: BrotliEncoderOperation, input: &[u8]) -> Result<Vec<u8>, DictionaryError> {
        let mut out = self.header.take().map(Vec::from).unwrap_or_default();
        let (mut available_in, mut in_offset) = (input.len(), 0);
        loop {
            let (mut available_out, mut out_offset) = (self.buffer.len(), 0);
            let taken_before = in_offset;
            let ok = self.state.compress_stream(
                op,
                &mut available_in,
                input,
                &mut in_offset,
                &mut available_out,
                &mut self.buffer,
                &mut out_offset,
                &mut None,
                &mut |_, _, _, _| (),
            );
            if !ok || self.state.allocation_failed() {
                return Err(DictionaryError::BrotliEncoder);
            }
            out.extend_from_slice(&self.buffer[..out_offset]);
            let done = match op {
                BrotliEncoderOperation::BROTLI_OPERATION_FINISH => self.state.is_finished(),
                _ => available_in == 0 && !self.state.has_more_output(),
            };
            if done {
                return Ok(out);
            }
            if out_offset == 0 && in_offset == taken_before {
                // No progress and not done: a state brotli would loop in forever.
                return Err(DictionaryError::BrotliEncoder);
            }
        }
    }
}

impl fmt::Debug for DcbEncoder {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("DcbEncoder")
            .field("header_sent", &self.header.is_none())
            .field("declared", &self.declared)
            .field("pushed", &self.pushed)
            .finish_non_exhaustive()
    }
}

/// The window exponent: large enough for the window (2^lgwin − 16 bytes) to reach from the end
/// of the content back to the start of the dictionary, so every dictionary byte stays usable; no
/// larger, since rust-brotli's ring buffer grows with it; and at most [`MAX_DCB_WINDOW_LOG`].
fn window_log(dictionary_len: usize, content_length: Option<u64>) -> u32 {
    let dictionary_len = dictionary_len as u64;
    let wanted = match content_length {
        Some(len) => ceil_log2(dictionary_len.saturating_add(len).saturating_add(WINDOW_GAP)),
        None => ceil_log2(dictionary_len.saturating_mul(2).saturating_add(WINDOW_GAP)).max(UNKNOWN_LENGTH_WINDOW_LOG),
    };
    wanted.clamp(MIN_WINDOW_LOG, MAX_DCB_WINDOW_LOG)
}

/// Compresses `data` as a complete `dcb` body (header and brotli stream).
///
/// `hash` must be [`DictionaryHash::of`] the dictionary; `quality` is 2 to 11
/// ([`DEFAULT_DCB_QUALITY`] is a good default for on-the-fly work).
///
/// ```
/// use tower_delta::dictionary::{DictionaryHash, decode_dcb, encode_dcb};
///
/// let lod1 = b"<IndexedFaceSet coordIndex='0 1 2 -1'/>".repeat(20);
/// let lod2 = b"<IndexedFaceSet coordIndex='0 1 2 -1 2 1 3 -1'/>".repeat(20);
/// let hash = DictionaryHash::of(&lod1);
/// let body = encode_dcb(&lod1, &hash, &lod2, 5)?;
/// assert!(body.len() < lod2.len() / 4);
/// assert_eq!(decode_dcb(&lod1, &body, lod2.len())?, lod2);
/// # Ok::<_, tower_delta::dictionary::DictionaryError>(())
/// ```
pub fn encode_dcb(
    dictionary: &[u8],
    hash: &DictionaryHash,
    data: &[u8],
    quality: u32,
) -> Result<Vec<u8>, DictionaryError> {
    let options = DcbOptions::new().quality(quality).content_length(data.len() as u64);
    let mut encoder = DcbEncoder::new(dictionary, hash, options)?;
    let mut body = encoder.push(data)?;
    body.extend(encoder.finish()?);
    Ok(body)
}

/// Decodes a `dcb` body: checks the magic and that the header's hash is the dictionary's, then
/// decompresses the brotli stream with the dictionary attached as a raw shared dictionary,
/// refusing large-window brotli (RFC 9842 §4 caps the window at 16 MB), bytes after the end of
/// the stream, and output beyond `max_output` bytes.
///
/// ```
/// use tower_delta::dictionary::{DictionaryError, DictionaryHash, decode_dcb, encode_dcb};
///
/// let hash = DictionaryHash::of(b"old");
/// let body = encode_dcb(b"old", &hash, b"new", 5)?;
/// assert_eq!(decode_dcb(b"other", &body, 100), Err(DictionaryError::HashMismatch));
/// assert_eq!(decode_dcb(b"old", &body, 2), Err(DictionaryError::OutputTooLarge { limit: 2 }));
/// # Ok::<_, DictionaryError>(())
/// ```
pub fn decode_dcb(dictionary: &[u8], data: &[u8], max_output: usize) -> Result<Vec<u8>, DictionaryError> {
    let stream = check_header(data, &DCB_MAGIC, dictionary)?;
    let mut state = BrotliState::new_with_custom_dictionary(
        StandardAlloc::default(),
        StandardAlloc::default(),
        StandardAlloc::default(),
        dictionary.to_vec().into(),
    );
    // brotli-decompressor accepts large-window streams by default; dcb does not allow them.
    state.large_window = false;
    let mut out = Vec::new();
    let mut chunk = vec![0u8; CHUNK];
    let (mut available_in, mut in_offset, mut total_out) = (stream.len(), 0, 0);
    loop {
        let room = (max_output - out.len()).saturating_add(1).min(CHUNK);
        let (mut available_out, mut out_offset) = (room, 0);
        let result = BrotliDecompressStream(
            &mut available_in,
            &mut in_offset,
            stream,
            &mut available_out,
            &mut out_offset,
            &mut chunk[..room],
            &mut total_out,
            &mut state,
        );
        if out.len() + out_offset > max_output {
            return Err(DictionaryError::OutputTooLarge { limit: max_output });
        }
        crate::dictionary::dcz::reserve_within(&mut out, out_offset, max_output);
        out.extend_from_slice(&chunk[..out_offset]);
        match result {
            BrotliResult::ResultSuccess if available_in == 0 => return Ok(out),
            BrotliResult::ResultSuccess => return Err(DictionaryError::TrailingData),
            BrotliResult::NeedsMoreOutput => {}
            BrotliResult::NeedsMoreInput => return Err(DictionaryError::Truncated),
            BrotliResult::ResultFailure if is_large_window(stream) => return Err(DictionaryError::LargeWindow),
            BrotliResult::ResultFailure => return Err(DictionaryError::CorruptBrotli),
        }
    }
}

/// Whether a brotli stream starts with the large-window marker (RFC 7932 WBITS escape `0x11`,
/// then 6 bits of window size: the first 7 bits are `0010001`).
fn is_large_window(stream: &[u8]) -> bool {
    stream.first().is_some_and(|b| b & 0x7f == 0x11)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// From the web-platform-tests for RFC 9842 (`fetch/compression-dictionary/resources/
    /// compressed-data.py`), made with Google's brotli CLI: a body from an implementation we did
    /// not write.
    const WPT_DICTIONARY: &[u8] = b"This is a test dictionary.\n";
    const WPT_DATA: &[u8] = b"This is compressed test data using a test dictionary";
    const WPT_DCB: &[u8] = b"\xff\x44\x43\x42\x53\x96\x9b\xcf\x5e\x96\x0e\x0e\xdb\xf0\xa4\xbd\xde\x6b\x0b\x3e\x93\x81\xe1\x56\xde\x7f\x5b\x91\xce\x83\x91\x62\x42\x70\xf4\x16\xa1\x98\x01\x80\x62\xa4\x4c\x1d\xdf\x12\x84\x8c\xae\xc2\xca\x60\x22\x07\x6e\x81\x05\x14\xc9\xb7\xc3\x44\x8e\xbc\x16\xe0\x15\x0e\xec\xc1\xee\x34\x33\x3e\x0d";

    fn lcg(seed: u64, len: usize) -> Vec<u8> {
        let mut s = seed;
        (0..len)
            .map(|_| {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                (s >> 56) as u8
            })
            .collect()
    }

    #[test]
    fn header_layout_is_byte_exact() {
        let hash = DictionaryHash::of(WPT_DICTIONARY);
        let header = dcb_header(&hash);
        assert_eq!(header.len(), 36);
        assert_eq!(header[..], WPT_DCB[..36]);
        let body = encode_dcb(WPT_DICTIONARY, &hash, WPT_DATA, DEFAULT_DCB_QUALITY).unwrap();
        assert_eq!(body[..36], header[..]);
    }

    #[test]
    fn decodes_the_wpt_vector_made_by_googles_brotli() {
        assert_eq!(decode_dcb(WPT_DICTIONARY, WPT_DCB, 1000).unwrap(), WPT_DATA);
    }

    #[test]
    fn every_quality_round_trips_and_uses_the_dictionary() {
        let dictionary = lcg(1, 30_000);
        let data = [&dictionary[2000..20_000], b"an insertion", &dictionary[21_000..]].concat();
        let hash = DictionaryHash::of(&dictionary);
        for quality in QUALITIES {
            let body = encode_dcb(&dictionary, &hash, &data, quality).unwrap();
            assert!(body.len() < 200, "quality {quality}: {} bytes", body.len());
            assert_eq!(decode_dcb(&dictionary, &body, data.len()).unwrap(), data, "quality {quality}");
        }
        for quality in [0, 1, 12] {
            assert_eq!(
                encode_dcb(&dictionary, &hash, &data, quality),
                Err(DictionaryError::InvalidLevel(quality as i32))
            );
        }
    }

    #[test]
    fn windows_cover_dictionary_and_content_up_to_16_mb() {
        assert_eq!(window_log(100, Some(100)), MIN_WINDOW_LOG);
        assert_eq!(window_log(300_000, Some(400_000)), 20);
        assert_eq!(window_log((1 << 20) - 16, Some(0)), 20);
        assert_eq!(window_log((1 << 20) - 16, Some(1)), 21, "the 16-byte gap counts");
        assert_eq!(window_log(100, None), UNKNOWN_LENGTH_WINDOW_LOG);
        assert_eq!(window_log(3 << 20, None), 23);
        assert_eq!(window_log(100 << 20, Some(1 << 30)), MAX_DCB_WINDOW_LOG);
        // The stream's WBITS: window_log 10..=24 is coded in the first byte(s); decode it back.
        let hash = DictionaryHash::of(b"d");
        for content in [10usize, 100_000, 5_000_000] {
            let body = encode_dcb(b"d", &hash, &vec![b'a'; content], 5).unwrap();
            assert_eq!(wbits(&body[36..]), window_log(1, Some(content as u64)), "{content} bytes");
        }
    }

    /// Decodes WBITS from the start of a brotli stream (RFC 7932 §9.1).
    fn wbits(stream: &[u8]) -> u32 {
        let bits = u32::from(stream[0]) | (u32::from(stream[1]) << 8);
        if bits & 1 == 0 {
            return 16;
        }
        let n = (bits >> 1) & 7;
        if n != 0 {
            return 17 + n;
        }
        match (bits >> 4) & 7 {
            0 => 17,
            m => 8 + m,
        }
    }

    #[test]
    fn header_errors_are_typed() {
        let hash = DictionaryHash::of(WPT_DICTIONARY);
        assert_eq!(decode_dcb(WPT_DICTIONARY, &WPT_DCB[..35], 100), Err(DictionaryError::TooShort { expected: 36 }));
        let mut bad = WPT_DCB.to_vec();
        bad[0] = 0xfe;
        assert_eq!(decode_dcb(WPT_DICTIONARY, &bad, 100), Err(DictionaryError::BadMagic));
        assert_eq!(decode_dcb(b"another dictionary", WPT_DCB, 100), Err(DictionaryError::HashMismatch));
        assert_eq!(decode_dcb(WPT_DICTIONARY, &dcb_header(&hash), 100), Err(DictionaryError::Truncated));
    }

    #[test]
    fn truncation_trailing_bytes_and_corruption_are_errors() {
        let dictionary = lcg(2, 20_000);
        let data = [&dictionary[..15_000], &lcg(3, 5_000)[..]].concat();
        let hash = DictionaryHash::of(&dictionary);
        let body = encode_dcb(&dictionary, &hash, &data, DEFAULT_DCB_QUALITY).unwrap();
        for cut in [37, body.len() / 2, body.len() - 1] {
            assert_eq!(decode_dcb(&dictionary, &body[..cut], 1 << 20), Err(DictionaryError::Truncated), "cut at {cut}");
        }
        let trailing = [&body[..], b"x"].concat();
        assert_eq!(decode_dcb(&dictionary, &trailing, 1 << 20), Err(DictionaryError::TrailingData));
        let mut garbage = dcb_header(&hash).to_vec();
        garbage.extend([0xff; 20]);
        assert!(decode_dcb(&dictionary, &garbage, 1 << 20).is_err());
    }

    #[test]
    fn large_window_brotli_is_refused() {
        // The large-window WBITS escape (7 bits `0x11`, then a 0 bit), 6 bits of window size (30),
        // then an empty last metablock (ISLAST, ISLASTEMPTY).
        let stream = [0x11, 30 | 0b1100_0000];
        let dictionary = b"d";
        let body = [&dcb_header(&DictionaryHash::of(dictionary))[..], &stream].concat();
        assert_eq!(decode_dcb(dictionary, &body, 100), Err(DictionaryError::LargeWindow));
    }

    #[test]
    fn output_is_bounded_exactly() {
        let hash = DictionaryHash::of(b"d");
        let data = vec![b'x'; 1_000_000];
        let body = encode_dcb(b"d", &hash, &data, 5).unwrap();
        assert!(body.len() < 1000);
        let out = decode_dcb(b"d", &body, data.len()).unwrap();
        assert_eq!(out.len(), data.len());
        assert!(out.capacity() <= data.len(), "holds {} bytes for a limit of {}", out.capacity(), data.len());
        assert_eq!(decode_dcb(b"d", &body, data.len() - 1), Err(DictionaryError::OutputTooLarge { limit: 999_999 }));
    }

    #[test]
    fn streaming_equals_one_shot_decoding_and_checks_the_declared_length() {
        let dictionary = lcg(4, 50_000);
        let data = [&dictionary[1000..40_000], &lcg(5, 300_000)[..], &dictionary[..9000]].concat();
        let hash = DictionaryHash::of(&dictionary);
        for options in [DcbOptions::new(), DcbOptions::new().quality(9).content_length(data.len() as u64)] {
            let mut encoder = DcbEncoder::new(&dictionary, &hash, options).unwrap();
            let mut body = Vec::new();
            for piece in data.chunks(7777) {
                body.extend(encoder.push(piece).unwrap());
            }
            body.extend(encoder.flush().unwrap());
            body.extend(encoder.finish().unwrap());
            assert_eq!(decode_dcb(&dictionary, &body, data.len()).unwrap(), data, "{options:?}");
        }
        let mut encoder = DcbEncoder::new(&dictionary, &hash, DcbOptions::new().content_length(3)).unwrap();
        assert_eq!(encoder.push(b"four"), Err(DictionaryError::ContentLengthMismatch { declared: 3, actual: 4 }));
    }

    #[test]
    fn a_dictionary_longer_than_the_window_keeps_its_tail_usable() {
        // 17 MiB: more than the 16 MiB window, so only the last 2^24 - 16 bytes can be referenced.
        let dictionary = lcg(6, 17 << 20);
        let hash = DictionaryHash::of(&dictionary);
        let tail = &dictionary[dictionary.len() - 100_000..];
        let body = encode_dcb(&dictionary, &hash, tail, 5).unwrap();
        assert!(body.len() < 1000, "{} bytes", body.len());
        assert_eq!(decode_dcb(&dictionary, &body, tail.len()).unwrap(), tail);
        // The head is out of reach: random bytes stay incompressible, and still decode.
        let head = &dictionary[..100_000];
        let body = encode_dcb(&dictionary, &hash, head, 5).unwrap();
        assert!(body.len() > 99_000, "{} bytes", body.len());
        assert_eq!(decode_dcb(&dictionary, &body, head.len()).unwrap(), head);
    }

    #[test]
    fn empty_content_and_empty_dictionary_work() {
        let hash = DictionaryHash::of(b"");
        let body = encode_dcb(b"", &hash, b"data without a dictionary", 5).unwrap();
        assert_eq!(decode_dcb(b"", &body, 100).unwrap(), b"data without a dictionary");
        let hash = DictionaryHash::of(b"dictionary");
        let body = encode_dcb(b"dictionary", &hash, b"", 5).unwrap();
        assert_eq!(decode_dcb(b"dictionary", &body, 0).unwrap(), b"");
    }

    #[test]
    fn the_encoder_is_send() {
        fn send<T: Send>(_: &T) {}
        send(&DcbEncoder::new(b"d", &DictionaryHash::of(b"d"), DcbOptions::new()).unwrap());
    }
}
