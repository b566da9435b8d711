//! `dcz`, Dictionary-Compressed Zstandard (RFC 9842 §5): a 40-byte header (a zstd skippable-frame
//! header carrying the dictionary hash) followed by zstd frames made with the dictionary loaded
//! as raw content.
//!
//! The encoder is push-style and I/O-free (as `zstd::stream::raw` is): feed it the body as it
//! arrives, send what it returns.

use std::fmt;
use std::ops::Deref;

use zstd::zstd_safe::zstd_sys::{ZSTD_EndDirective, ZSTD_FrameType_e};
use zstd::zstd_safe::{
    self, CCtx, CParameter, DCtx, DParameter, DictContentType, FrameHeaderStatus, InBuffer, OutBuffer,
};

use super::error::DictionaryError;
use super::hash::DictionaryHash;
use super::{ceil_log2, check_header};

/// The first 8 bytes of every `dcz` body: a zstd skippable frame (magic `0x184D2A5E`, little
/// endian) of 32 bytes, which is the hash. A plain zstd decoder skips it.
///
/// ```
/// assert_eq!(tower_delta::dictionary::DCZ_MAGIC, [0x5e, 0x2a, 0x4d, 0x18, 0x20, 0, 0, 0]);
/// ```
pub const DCZ_MAGIC: [u8; 8] = [0x5e, 0x2a, 0x4d, 0x18, 0x20, 0x00, 0x00, 0x00];

/// Length of the `dcz` header: the magic and the 32-byte hash.
///
/// ```
/// assert_eq!(tower_delta::dictionary::DCZ_HEADER_LEN, 40);
/// ```
pub const DCZ_HEADER_LEN: usize = DCZ_MAGIC.len() + DictionaryHash::LEN;

/// zstd level used unless told otherwise: zstd's own default, a good speed for compressing on
/// the fly.
///
/// ```
/// assert_eq!(tower_delta::dictionary::DEFAULT_DCZ_LEVEL, 3);
/// ```
pub const DEFAULT_DCZ_LEVEL: i32 = 3;

const MIB: u64 = 1 << 20;
/// zstd's smallest window (`ZSTD_WINDOWLOG_MIN`).
const MIN_WINDOW_LOG: u32 = 10;
/// zstd's window for levels 3 to 8 when the input size is unknown; used when the content length
/// is unknown, so an unknown length costs no more memory than plain zstd would.
const UNKNOWN_LENGTH_WINDOW_LOG: u32 = 21;
/// Output is produced and bounded in pieces of this size.
const CHUNK: usize = 128 * 1024;

/// The largest zstd window a `dcz` stream may use with a dictionary of this length (RFC 9842 §5):
/// 8 MB or 1.25 times the dictionary, whichever is larger, and never more than 128 MB. MB are
/// read as MiB, as zstd's window sizes are powers of two.
///
/// ```
/// use tower_delta::dictionary::dcz_window_limit;
///
/// assert_eq!(dcz_window_limit(1000), 8 << 20);
/// assert_eq!(dcz_window_limit(16 << 20), 20 << 20);
/// assert_eq!(dcz_window_limit(1 << 30), 128 << 20);
/// ```
#[must_use]
pub fn dcz_window_limit(dictionary_len: usize) -> u64 {
    let scaled = (dictionary_len as u64).saturating_mul(5) / 4;
    scaled.clamp(8 * MIB, 128 * MIB)
}

/// The `dcz` header for a dictionary: [`DCZ_MAGIC`] then the hash.
///
/// ```
/// use tower_delta::dictionary::{DictionaryHash, dcz_header};
///
/// let hash = DictionaryHash::of(b"dictionary");
/// let header = dcz_header(&hash);
/// assert_eq!(header[..8], [0x5e, 0x2a, 0x4d, 0x18, 0x20, 0, 0, 0]);
/// assert_eq!(&header[8..], hash.as_bytes());
/// ```
#[must_use]
pub fn dcz_header(hash: &DictionaryHash) -> [u8; DCZ_HEADER_LEN] {
    let mut header = [0u8; DCZ_HEADER_LEN];
    header[..DCZ_MAGIC.len()].copy_from_slice(&DCZ_MAGIC);
    header[DCZ_MAGIC.len()..].copy_from_slice(hash.as_bytes());
    header
}

/// How a [`DczEncoder`] compresses.
///
/// Default: level [`DEFAULT_DCZ_LEVEL`], content length unknown.
///
/// ```
/// use tower_delta::dictionary::{DczEncoder, DczOptions, DictionaryHash, decode_dcz};
///
/// let dictionary = b"a dictionary, shared by client and server";
/// let hash = DictionaryHash::of(dictionary);
/// let mut encoder = DczEncoder::new(dictionary, &hash, DczOptions::default())?;
/// let mut body = encoder.push(b"a body much like the dictionary")?;
/// body.extend(encoder.finish()?);
/// assert_eq!(decode_dcz(dictionary, &body, 1 << 20)?, b"a body much like the dictionary");
/// # Ok::<_, tower_delta::dictionary::DictionaryError>(())
/// ```
///
/// Customised: a higher level, and the exact content length, which lets zstd size its window and
/// buffers to the content and record the length in the frame.
///
/// ```
/// use tower_delta::dictionary::{DczEncoder, DczOptions, DictionaryHash, decode_dcz};
///
/// let dictionary = b"a dictionary, shared by client and server";
/// let hash = DictionaryHash::of(dictionary);
/// let options = DczOptions::new().level(19).content_length(12);
/// let mut encoder = DczEncoder::new(dictionary, &hash, options)?;
/// let mut body = encoder.push(b"a dictionary")?;
/// body.extend(encoder.finish()?);
/// assert_eq!(decode_dcz(dictionary, &body, 1 << 20)?, b"a dictionary");
/// # Ok::<_, tower_delta::dictionary::DictionaryError>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DczOptions {
    level: i32,
    content_length: Option<u64>,
}

impl Default for DczOptions {
    fn default() -> Self {
        Self::new()
    }
}

impl DczOptions {
    /// The defaults: level [`DEFAULT_DCZ_LEVEL`], content length unknown.
    ///
    /// ```
    /// use tower_delta::dictionary::DczOptions;
    ///
    /// assert_eq!(DczOptions::new(), DczOptions::default());
    /// ```
    #[must_use]
    pub const fn new() -> Self {
        Self { level: DEFAULT_DCZ_LEVEL, content_length: None }
    }

    /// Sets the zstd compression level (zstd's range: negative fast levels up to 22).
    ///
    /// ```
    /// use tower_delta::dictionary::DczOptions;
    ///
    /// assert_ne!(DczOptions::new().level(1), DczOptions::new());
    /// ```
    #[must_use]
    pub const fn level(mut self, level: i32) -> Self {
        self.level = level;
        self
    }

    /// Declares the exact number of bytes that will be pushed (a response's `Content-Length`).
    /// A different count makes [`DczEncoder::push`] or [`DczEncoder::finish`] fail with
    /// [`DictionaryError::ContentLengthMismatch`].
    ///
    /// ```
    /// use tower_delta::dictionary::DczOptions;
    ///
    /// assert_ne!(DczOptions::new().content_length(10), DczOptions::new());
    /// ```
    #[must_use]
    pub const fn content_length(mut self, content_length: u64) -> Self {
        self.content_length = Some(content_length);
        self
    }
}

/// A streaming `dcz` encoder: push the body in pieces, send what each call returns, then send
/// what [`finish`](Self::finish) returns. The first bytes returned are the 40-byte header.
///
/// The frame is made with the dictionary as a zstd *prefix*, which zstd reads as raw content
/// whatever its first bytes are (a dictionary that happens to start with zstd's dictionary magic
/// `37 A4 30 EC` stays raw, as RFC 9842 §5 requires); with the content checksum, so a client
/// holding different bytes under the same hash fails loudly; and with a window within
/// [`dcz_window_limit`].
///
/// ```
/// use tower_delta::dictionary::{DczEncoder, DczOptions, DictionaryHash, decode_dcz};
/// use std::sync::Arc;
///
/// // A dictionary shared between requests, as a server keeps it.
/// let dictionary: Arc<[u8]> = Arc::from(&b"<X3D><Scene><Shape>old</Shape></Scene></X3D>"[..]);
/// let hash = DictionaryHash::of(&dictionary);
/// let mut encoder = DczEncoder::with_shared_dictionary(dictionary.clone(), &hash, DczOptions::new())?;
/// let mut body = Vec::new();
/// for chunk in [&b"<X3D><Scene>"[..], b"<Shape>new</Shape>", b"</Scene></X3D>"] {
///     body.extend(encoder.push(chunk)?);
/// }
/// body.extend(encoder.finish()?);
/// assert_eq!(decode_dcz(&dictionary, &body, 1 << 20)?, b"<X3D><Scene><Shape>new</Shape></Scene></X3D>");
/// # Ok::<_, tower_delta::dictionary::DictionaryError>(())
/// ```
pub struct DczEncoder<'d> {
    cctx: CCtx<'d>,
    header: Option<[u8; DCZ_HEADER_LEN]>,
    declared: Option<u64>,
    pushed: u64,
}

impl<'d> DczEncoder<'d> {
    /// An encoder that borrows the dictionary for its lifetime.
    ///
    /// `hash` must be [`DictionaryHash::of`] the dictionary (computed once and kept, since
    /// hashing a large dictionary per response would cost more than compressing); a wrong hash
    /// gives a body every client rejects.
    ///
    /// ```
    /// use tower_delta::dictionary::{DczEncoder, DczOptions, DictionaryError, DictionaryHash};
    ///
    /// let hash = DictionaryHash::of(b"d");
    /// let refused = DczEncoder::new(b"d", &hash, DczOptions::new().level(1000));
    /// assert_eq!(refused.err(), Some(DictionaryError::InvalidLevel(1000)));
    /// ```
    pub fn new(dictionary: &'d [u8], hash: &DictionaryHash, options: DczOptions) -> Result<Self, DictionaryError> {
        let mut cctx = configured_cctx(dictionary.len(), options)?;
        cctx.ref_prefix(dictionary).map_err(zstd_error)?;
        Ok(Self::with_context(cctx, hash, options))
    }
}

impl DczEncoder<'static> {
    /// An encoder that keeps a handle to a shared dictionary (`Arc<[u8]>`, `Arc<Vec<u8>>`,
    /// `bytes::Bytes`, ...) instead of borrowing it, so it can live in a response body.
    ///
    /// ```
    /// use tower_delta::dictionary::{DczEncoder, DczOptions, DictionaryHash};
    /// use std::sync::Arc;
    ///
    /// let dictionary: Arc<Vec<u8>> = Arc::new(b"dictionary".to_vec());
    /// let hash = DictionaryHash::of(&dictionary);
    /// let encoder = DczEncoder::with_shared_dictionary(dictionary, &hash, DczOptions::new())?;
    /// let body = encoder.finish()?;
    /// assert_eq!(&body[8..40], hash.as_bytes());
    /// # Ok::<_, tower_delta::dictionary::DictionaryError>(())
    /// ```
    pub fn with_shared_dictionary<D>(
        dictionary: D,
        hash: &DictionaryHash,
        options: DczOptions,
    ) -> Result<Self, DictionaryError>
    where
        D: Deref + Send + Sync + 'static,
        D::Target: AsRef<[u8]>,
    {
        let mut cctx = configured_cctx((*dictionary).as_ref().len(), options)?;
        cctx.set_prefix(dictionary).map_err(zstd_error)?;
        Ok(Self::with_context(cctx, hash, options))
    }
}

impl DczEncoder<'_> {
    fn with_context<'a>(cctx: CCtx<'a>, hash: &DictionaryHash, options: DczOptions) -> DczEncoder<'a> {
        DczEncoder { cctx, header: Some(dcz_header(hash)), declared: options.content_length, pushed: 0 }
    }

    /// Compresses a piece of the body; returns the bytes to send now (the header the first time,
    /// then whatever zstd has completed, often nothing until a block fills).
    ///
    /// ```
    /// use tower_delta::dictionary::{DczEncoder, DczOptions, DictionaryHash};
    ///
    /// let hash = DictionaryHash::of(b"d");
    /// let mut encoder = DczEncoder::new(b"d", &hash, DczOptions::new())?;
    /// assert_eq!(encoder.push(b"some")?.len(), 40);
    /// assert!(encoder.push(b" more")?.is_empty());
    /// # Ok::<_, tower_delta::dictionary::DictionaryError>(())
    /// ```
    pub fn push(&mut self, input: &[u8]) -> Result<Vec<u8>, DictionaryError> {
        let actual = self.pushed.saturating_add(input.len() as u64);
        if let Some(declared) = self.declared.filter(|&d| actual > d) {
            return Err(DictionaryError::ContentLengthMismatch { declared, actual });
        }
        let mut out = self.start();
        let mut input = InBuffer::around(input);
        while input.pos() < input.src.len() {
            self.step(&mut out, &mut input, ZSTD_EndDirective::ZSTD_e_continue)?;
        }
        self.pushed = actual;
        Ok(out)
    }

    /// Makes zstd emit everything pushed so far, at a small cost in ratio: for responses whose
    /// parts must reach the client without waiting for the rest (event streams, slow producers).
    ///
    /// ```
    /// use tower_delta::dictionary::{DczEncoder, DczOptions, DictionaryHash};
    ///
    /// let hash = DictionaryHash::of(b"d");
    /// let mut encoder = DczEncoder::new(b"d", &hash, DczOptions::new())?;
    /// encoder.push(b"some")?;
    /// assert!(!encoder.flush()?.is_empty());
    /// # Ok::<_, tower_delta::dictionary::DictionaryError>(())
    /// ```
    pub fn flush(&mut self) -> Result<Vec<u8>, DictionaryError> {
        self.drain(ZSTD_EndDirective::ZSTD_e_flush)
    }

    /// Ends the frame (with its checksum); returns the last bytes to send.
    ///
    /// ```
    /// use tower_delta::dictionary::{DczEncoder, DczOptions, DictionaryError, DictionaryHash};
    ///
    /// let hash = DictionaryHash::of(b"d");
    /// let mut encoder = DczEncoder::new(b"d", &hash, DczOptions::new().content_length(5))?;
    /// encoder.push(b"four")?;
    /// assert_eq!(encoder.finish(), Err(DictionaryError::ContentLengthMismatch { declared: 5, actual: 4 }));
    /// # Ok::<_, DictionaryError>(())
    /// ```
    pub fn finish(mut self) -> Result<Vec<u8>, DictionaryError> {
        if let Some(declared) = self.declared.filter(|&d| d != self.pushed) {
            return Err(DictionaryError::ContentLengthMismatch { declared, actual: self.pushed });
        }
        self.drain(ZSTD_EndDirective::ZSTD_e_end)
    }

    /// The header, the first time anything is returned.
    fn start(&mut self) -> Vec<u8> {
        self.header.take().map(Vec::from).unwrap_or_default()
    }

    /// Runs a flush or end until zstd has nothing left to write.
    fn drain(&mut self, directive: ZSTD_EndDirective) -> Result<Vec<u8>, DictionaryError> {
        let mut out = self.start();
        let mut input = InBuffer::around(&[]);
        while self.step(&mut out, &mut input, directive)? != 0 {}
        Ok(out)
    }

    /// One call to zstd with room for a chunk of output; returns zstd's "bytes left to flush".
    fn step(
        &mut self,
        out: &mut Vec<u8>,
        input: &mut InBuffer<'_>,
        directive: ZSTD_EndDirective,
    ) -> Result<usize, DictionaryError> {
        out.reserve(CHUNK);
        let pos = out.len();
        let mut output = OutBuffer::around_pos(out, pos);
        self.cctx.compress_stream2(&mut output, input, directive).map_err(zstd_error)
    }
}

impl fmt::Debug for DczEncoder<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("DczEncoder")
            .field("header_sent", &self.header.is_none())
            .field("declared", &self.declared)
            .field("pushed", &self.pushed)
            .finish_non_exhaustive()
    }
}

/// A compression context with the level, window, checksum and content length of `options` set;
/// the dictionary is referenced by the caller.
fn configured_cctx<'a>(dictionary_len: usize, options: DczOptions) -> Result<CCtx<'a>, DictionaryError> {
    if !zstd::compression_level_range().contains(&options.level) {
        return Err(DictionaryError::InvalidLevel(options.level));
    }
    let mut cctx = CCtx::try_create().ok_or(DictionaryError::Zstd("cannot allocate a compression context"))?;
    let window_log = window_log(dictionary_len, options.content_length);
    for parameter in [
        CParameter::CompressionLevel(options.level),
        CParameter::WindowLog(window_log),
        CParameter::ChecksumFlag(true),
        CParameter::ContentSizeFlag(true),
    ] {
        cctx.set_parameter(parameter).map_err(zstd_error)?;
    }
    cctx.set_pledged_src_size(options.content_length).map_err(zstd_error)?;
    Ok(cctx)
}

/// The window for a frame: large enough to reach from the end of the content back to the start
/// of the dictionary (the prefix sits just before the content), so every dictionary byte stays
/// usable; no larger, since zstd's streaming buffers grow with the window; and within the limit
/// of RFC 9842 §5.
fn window_log(dictionary_len: usize, content_length: Option<u64>) -> u32 {
    let limit = dcz_window_limit(dictionary_len);
    // The largest power of two within the limit (the limit is at least 8 MiB, so 23 or more).
    let max_log = limit.ilog2();
    let wanted = match content_length {
        Some(len) => ceil_log2((dictionary_len as u64).saturating_add(len)),
        None => ceil_log2((dictionary_len as u64).saturating_mul(2)).max(UNKNOWN_LENGTH_WINDOW_LOG),
    };
    wanted.clamp(MIN_WINDOW_LOG, max_log)
}

/// Compresses `data` as a complete `dcz` body (header and one zstd frame).
///
/// `hash` must be [`DictionaryHash::of`] the dictionary; `level` is a zstd level
/// ([`DEFAULT_DCZ_LEVEL`] is a good default).
///
/// ```
/// use tower_delta::dictionary::{DictionaryHash, decode_dcz, encode_dcz};
///
/// let lod1 = b"<IndexedFaceSet coordIndex='0 1 2 -1'/>".repeat(20);
/// let lod2 = b"<IndexedFaceSet coordIndex='0 1 2 -1 2 1 3 -1'/>".repeat(20);
/// let hash = DictionaryHash::of(&lod1);
/// let body = encode_dcz(&lod1, &hash, &lod2, 3)?;
/// assert!(body.len() < lod2.len() / 4);
/// assert_eq!(decode_dcz(&lod1, &body, lod2.len())?, lod2);
/// # Ok::<_, tower_delta::dictionary::DictionaryError>(())
/// ```
pub fn encode_dcz(
    dictionary: &[u8],
    hash: &DictionaryHash,
    data: &[u8],
    level: i32,
) -> Result<Vec<u8>, DictionaryError> {
    let options = DczOptions::new().level(level).content_length(data.len() as u64);
    let mut encoder = DczEncoder::new(dictionary, hash, options)?;
    let mut body = encoder.push(data)?;
    body.extend(encoder.finish()?);
    Ok(body)
}

/// Decodes a `dcz` body: checks the magic and that the header's hash is the dictionary's, then
/// decompresses every zstd frame with the dictionary as raw content, refusing windows beyond
/// [`dcz_window_limit`] and output beyond `max_output` bytes.
///
/// ```
/// use tower_delta::dictionary::{DictionaryError, DictionaryHash, decode_dcz, encode_dcz};
///
/// let hash = DictionaryHash::of(b"old");
/// let body = encode_dcz(b"old", &hash, b"new", 3)?;
/// assert_eq!(decode_dcz(b"other", &body, 100), Err(DictionaryError::HashMismatch));
/// assert_eq!(decode_dcz(b"old", &body, 2), Err(DictionaryError::OutputTooLarge { limit: 2 }));
/// # Ok::<_, DictionaryError>(())
/// ```
pub fn decode_dcz(dictionary: &[u8], data: &[u8], max_output: usize) -> Result<Vec<u8>, DictionaryError> {
    let frames = check_header(data, &DCZ_MAGIC, dictionary)?;
    if frames.is_empty() {
        return Err(DictionaryError::Truncated);
    }
    let limit = dcz_window_limit(dictionary.len());
    let mut dctx = DCtx::try_create().ok_or(DictionaryError::Zstd("cannot allocate a decompression context"))?;
    // zstd's own cap is a power of two; the exact RFC limit is checked per frame below.
    dctx.set_parameter(DParameter::WindowLogMax(ceil_log2(limit))).map_err(zstd_error)?;
    // Raw content, never "auto": a dictionary starting with zstd's dictionary magic is still raw.
    // Referenced (not a one-frame prefix) so that it applies to every frame of the body.
    dctx.ref_dictionary(dictionary, DictContentType::RawContent).map_err(zstd_error)?;

    let mut out = Vec::new();
    let mut chunk = vec![0u8; CHUNK];
    let mut input = InBuffer::around(frames);
    while input.pos() < frames.len() {
        check_frame_window(&frames[input.pos()..], limit)?;
        loop {
            let room = (max_output - out.len()).saturating_add(1).min(CHUNK);
            let mut output = OutBuffer::around(&mut chunk[..room]);
            let before = input.pos();
            let remaining = dctx.decompress_stream(&mut output, &mut input).map_err(zstd_error)?;
            let written = output.pos();
            if out.len() + written > max_output {
                return Err(DictionaryError::OutputTooLarge { limit: max_output });
            }
            reserve_within(&mut out, written, max_output);
            out.extend_from_slice(&chunk[..written]);
            if remaining == 0 {
                break;
            }
            // zstd fills the output while it can; an unfilled output with all input read (or no
            // progress at all) means the frame continues past the end of the body.
            let starved = written < room && input.pos() == frames.len();
            if starved || (written == 0 && input.pos() == before) {
                return Err(DictionaryError::Truncated);
            }
        }
    }
    Ok(out)
}

/// Refuses a frame whose declared window exceeds `limit` (skippable frames have none).
fn check_frame_window(frame: &[u8], limit: u64) -> Result<(), DictionaryError> {
    match zstd_safe::get_frame_header(frame).map_err(zstd_error)? {
        FrameHeaderStatus::Incomplete { .. } => Err(DictionaryError::Truncated),
        FrameHeaderStatus::Complete(header) => {
            let window = header.windowSize;
            if header.frameType == ZSTD_FrameType_e::ZSTD_frame && window > limit {
                Err(DictionaryError::WindowTooLarge { window, limit })
            } else {
                Ok(())
            }
        }
    }
}

fn zstd_error(code: zstd_safe::ErrorCode) -> DictionaryError {
    DictionaryError::Zstd(zstd_safe::get_error_name(code))
}

/// Makes room for `more` bytes as `Vec` does (doubling), but never past `max`: decoding up to
/// the limit must not hold twice the limit. (Callers check `out.len() + more <= max` first.)
pub(crate) fn reserve_within(out: &mut Vec<u8>, more: usize, max: usize) {
    let needed = out.len() + more;
    if out.capacity() < needed {
        let grown = out.capacity().saturating_mul(2).min(max).max(needed);
        out.reserve_exact(grown - out.len());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// From the web-platform-tests for RFC 9842 (`fetch/compression-dictionary/resources/
    /// compressed-data.py`), made with the zstd CLI: a body from an implementation we did not
    /// write.
    const WPT_DICTIONARY: &[u8] = b"This is a test dictionary.\n";
    const WPT_DATA: &[u8] = b"This is compressed test data using a test dictionary";
    const WPT_DCZ: &[u8] = b"\x5e\x2a\x4d\x18\x20\x00\x00\x00\x53\x96\x9b\xcf\x5e\x96\x0e\x0e\xdb\xf0\xa4\xbd\xde\x6b\x0b\x3e\x93\x81\xe1\x56\xde\x7f\x5b\x91\xce\x83\x91\x62\x42\x70\xf4\x16\x28\xb5\x2f\xfd\x24\x34\xf5\x00\x00\x98\x63\x6f\x6d\x70\x72\x65\x73\x73\x65\x64\x61\x74\x61\x20\x75\x73\x69\x6e\x67\x03\x00\x59\xf9\x73\x54\x46\x27\x26\x10\x9e\x99\xf2\xbc";

    fn lcg(seed: u64, len: usize) -> Vec<u8> {
        let mut s = seed;
        (0..len)
            .map(|_| {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                (s >> 56) as u8
            })
            .collect()
    }

    fn frame_header(body: &[u8]) -> zstd_safe::FrameHeader {
        match zstd_safe::get_frame_header(&body[DCZ_HEADER_LEN..]) {
            Ok(FrameHeaderStatus::Complete(header)) => header,
            other => panic!("no frame header: {other:?}"),
        }
    }

    #[test]
    fn header_layout_is_byte_exact() {
        let hash = DictionaryHash::of(WPT_DICTIONARY);
        let header = dcz_header(&hash);
        assert_eq!(header.len(), 40);
        assert_eq!(header[..], WPT_DCZ[..40]);
        let body = encode_dcz(WPT_DICTIONARY, &hash, WPT_DATA, DEFAULT_DCZ_LEVEL).unwrap();
        assert_eq!(body[..40], header[..]);
        assert_eq!(body[40..44], [0x28, 0xb5, 0x2f, 0xfd], "a zstd frame follows the header");
    }

    #[test]
    fn decodes_the_wpt_vector_made_by_the_zstd_cli() {
        assert_eq!(decode_dcz(WPT_DICTIONARY, WPT_DCZ, 1000).unwrap(), WPT_DATA);
    }

    #[test]
    fn frames_carry_a_checksum_no_dictionary_id_and_the_content_size() {
        let hash = DictionaryHash::of(WPT_DICTIONARY);
        let header = frame_header(&encode_dcz(WPT_DICTIONARY, &hash, WPT_DATA, DEFAULT_DCZ_LEVEL).unwrap());
        assert_eq!(header.checksumFlag, 1);
        assert_eq!(header.dictID, 0, "raw content has no dictionary id");
        assert_eq!(header.frameContentSize, WPT_DATA.len() as u64);
    }

    #[test]
    fn a_dictionary_starting_with_the_zstd_dictionary_magic_is_still_raw() {
        // Loaded as "auto", these bytes would be parsed as a formatted zstd dictionary and fail.
        let mut dictionary = vec![0x37, 0xa4, 0x30, 0xec];
        dictionary.extend(lcg(7, 5000));
        let data = [&dictionary[100..3000], b"tail"].concat();
        let hash = DictionaryHash::of(&dictionary);
        let body = encode_dcz(&dictionary, &hash, &data, DEFAULT_DCZ_LEVEL).unwrap();
        assert!(body.len() < 200, "the dictionary was used: {} bytes", body.len());
        assert_eq!(decode_dcz(&dictionary, &body, data.len()).unwrap(), data);
    }

    #[test]
    fn windows_stay_within_the_rfc_limit() {
        assert_eq!(window_log(500, Some(500)), MIN_WINDOW_LOG);
        assert_eq!(window_log(1000, Some(1000)), 11);
        assert_eq!(window_log(300_000, Some(400_000)), 20);
        assert_eq!(window_log(100, None), UNKNOWN_LENGTH_WINDOW_LOG);
        assert_eq!(window_log(3 << 20, None), 23);
        // Content far larger than 8 MiB with a small dictionary: the 8 MiB limit holds.
        assert_eq!(window_log(1000, Some(1 << 30)), 23);
        // A 16 MiB dictionary allows 20 MiB: the largest power of two within it is 16 MiB.
        assert_eq!(window_log(16 << 20, Some(1 << 30)), 24);
        assert_eq!(window_log(usize::MAX, None), 27);

        let dictionary = lcg(1, 64 * 1024);
        let hash = DictionaryHash::of(&dictionary);
        let body = encode_dcz(&dictionary, &hash, &lcg(2, 3 << 20), 1).unwrap();
        assert!(frame_header(&body).windowSize <= dcz_window_limit(dictionary.len()));

        // Streamed, length unknown: the declared window is the one chosen above.
        let mut encoder = DczEncoder::new(&dictionary, &hash, DczOptions::new()).unwrap();
        let mut body = encoder.push(&lcg(3, 100_000)).unwrap();
        body.extend(encoder.finish().unwrap());
        assert_eq!(frame_header(&body).windowSize, 1 << UNKNOWN_LENGTH_WINDOW_LOG);
    }

    /// A zstd frame built by hand: no content size, the given Window_Descriptor byte, and one
    /// raw block holding `hello`.
    fn frame_with_window_descriptor(descriptor: u8) -> Vec<u8> {
        let mut frame = vec![0x28, 0xb5, 0x2f, 0xfd, 0x00, descriptor];
        // Block header: last block, raw, size 5 ((5 << 3) | 1, little endian).
        frame.extend([0x29, 0x00, 0x00]);
        frame.extend(b"hello");
        frame
    }

    #[test]
    fn decoder_refuses_a_window_beyond_the_limit() {
        let dictionary = b"small";
        let header = dcz_header(&DictionaryHash::of(dictionary));
        // Exponent 13 (2^23 = 8 MiB), mantissa 0: exactly the limit.
        let at_limit = [&header[..], &frame_with_window_descriptor(13 << 3)].concat();
        assert_eq!(decode_dcz(dictionary, &at_limit, 100).unwrap(), b"hello");
        // Mantissa 1: 8 MiB + 1 MiB, past the limit though within zstd's power-of-two cap.
        let past = [&header[..], &frame_with_window_descriptor((13 << 3) | 1)].concat();
        assert_eq!(
            decode_dcz(dictionary, &past, 100),
            Err(DictionaryError::WindowTooLarge { window: 9 << 20, limit: 8 << 20 })
        );
        // A 16 MiB dictionary raises the limit to 20 MiB.
        let big = vec![0u8; 16 << 20];
        let header = dcz_header(&DictionaryHash::of(&big));
        let allowed = [&header[..], &frame_with_window_descriptor((14 << 3) | 2)].concat();
        assert_eq!(decode_dcz(&big, &allowed, 100).unwrap(), b"hello");
        let refused = [&header[..], &frame_with_window_descriptor((14 << 3) | 3)].concat();
        assert_eq!(
            decode_dcz(&big, &refused, 100),
            Err(DictionaryError::WindowTooLarge { window: 22 << 20, limit: 20 << 20 })
        );
    }

    #[test]
    fn header_errors_are_typed() {
        let hash = DictionaryHash::of(WPT_DICTIONARY);
        assert_eq!(decode_dcz(WPT_DICTIONARY, &WPT_DCZ[..39], 100), Err(DictionaryError::TooShort { expected: 40 }));
        let mut bad = WPT_DCZ.to_vec();
        bad[4] = 0x21;
        assert_eq!(decode_dcz(WPT_DICTIONARY, &bad, 100), Err(DictionaryError::BadMagic));
        assert_eq!(decode_dcz(b"another dictionary", WPT_DCZ, 100), Err(DictionaryError::HashMismatch));
        assert_eq!(decode_dcz(WPT_DICTIONARY, &dcz_header(&hash), 100), Err(DictionaryError::Truncated));
    }

    #[test]
    fn truncation_and_corruption_are_errors() {
        let dictionary = lcg(5, 20_000);
        let data = [&dictionary[..15_000], &lcg(6, 5_000)[..]].concat();
        let hash = DictionaryHash::of(&dictionary);
        let body = encode_dcz(&dictionary, &hash, &data, DEFAULT_DCZ_LEVEL).unwrap();
        for cut in [41, 45, body.len() / 2, body.len() - 1] {
            assert!(decode_dcz(&dictionary, &body[..cut], 1 << 20).is_err(), "cut at {cut}");
        }
        // The same hash on different bytes (a stale dictionary): the checksum catches it.
        let mut stale = dictionary.clone();
        stale[10_000] ^= 1;
        let mut forged = body.clone();
        forged[8..40].copy_from_slice(DictionaryHash::of(&stale).as_bytes());
        assert!(matches!(decode_dcz(&stale, &forged, 1 << 20), Err(DictionaryError::Zstd(_))));
        let mut garbage = dcz_header(&hash).to_vec();
        garbage.extend(b"not zstd at all");
        assert!(matches!(decode_dcz(&dictionary, &garbage, 1 << 20), Err(DictionaryError::Zstd(_))));
    }

    #[test]
    fn output_is_bounded_exactly() {
        let hash = DictionaryHash::of(b"d");
        let data = vec![b'x'; 1_000_000];
        let body = encode_dcz(b"d", &hash, &data, 1).unwrap();
        assert!(body.len() < 1000);
        let out = decode_dcz(b"d", &body, data.len()).unwrap();
        assert_eq!(out.len(), data.len());
        assert!(out.capacity() <= data.len(), "holds {} bytes for a limit of {}", out.capacity(), data.len());
        assert_eq!(decode_dcz(b"d", &body, data.len() - 1), Err(DictionaryError::OutputTooLarge { limit: 999_999 }));
        assert_eq!(decode_dcz(b"d", &body, 0), Err(DictionaryError::OutputTooLarge { limit: 0 }));
    }

    #[test]
    fn several_frames_all_use_the_dictionary() {
        let dictionary = lcg(8, 10_000);
        let hash = DictionaryHash::of(&dictionary);
        let first = encode_dcz(&dictionary, &hash, &dictionary[..5000], 3).unwrap();
        let second = encode_dcz(&dictionary, &hash, &dictionary[5000..], 3).unwrap();
        let body = [&first[..], &second[40..]].concat();
        assert_eq!(decode_dcz(&dictionary, &body, 20_000).unwrap(), dictionary);
    }

    #[test]
    fn streaming_equals_one_shot_decoding_and_checks_the_declared_length() {
        let dictionary = lcg(9, 50_000);
        let data = [&dictionary[1000..40_000], &lcg(10, 300_000)[..], &dictionary[..9000]].concat();
        let hash = DictionaryHash::of(&dictionary);
        for options in [DczOptions::new(), DczOptions::new().level(9).content_length(data.len() as u64)] {
            let mut encoder = DczEncoder::new(&dictionary, &hash, options).unwrap();
            let mut body = Vec::new();
            for piece in data.chunks(7777) {
                body.extend(encoder.push(piece).unwrap());
            }
            body.extend(encoder.flush().unwrap());
            body.extend(encoder.finish().unwrap());
            assert_eq!(decode_dcz(&dictionary, &body, data.len()).unwrap(), data, "{options:?}");
        }
        let mut encoder = DczEncoder::new(&dictionary, &hash, DczOptions::new().content_length(3)).unwrap();
        assert_eq!(encoder.push(b"four"), Err(DictionaryError::ContentLengthMismatch { declared: 3, actual: 4 }));
    }

    #[test]
    fn empty_content_and_empty_dictionary_work() {
        let hash = DictionaryHash::of(b"");
        let body = encode_dcz(b"", &hash, b"data without a dictionary", 3).unwrap();
        assert_eq!(decode_dcz(b"", &body, 100).unwrap(), b"data without a dictionary");
        let hash = DictionaryHash::of(b"dictionary");
        let body = encode_dcz(b"dictionary", &hash, b"", 3).unwrap();
        assert_eq!(decode_dcz(b"dictionary", &body, 0).unwrap(), b"");
    }

    #[test]
    fn levels_outside_zstds_range_are_refused() {
        let hash = DictionaryHash::of(b"d");
        assert_eq!(encode_dcz(b"d", &hash, b"x", 23), Err(DictionaryError::InvalidLevel(23)));
        assert!(encode_dcz(b"d", &hash, b"x", -5).is_ok());
        assert!(encode_dcz(b"d", &hash, b"x", 22).is_ok());
    }

    #[test]
    fn the_shared_encoder_is_send() {
        fn send<T: Send>(_: &T) {}
        let encoder = DczEncoder::with_shared_dictionary(
            std::sync::Arc::new(vec![1u8; 10]),
            &DictionaryHash::of(&[1; 10]),
            DczOptions::new(),
        );
        send(&encoder.unwrap());
    }
}
