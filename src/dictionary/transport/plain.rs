//! Content codings without a dictionary (`br`, `zstd`, `gzip`), for the responses that get
//! no dictionary coding: a first load, a client that holds no dictionary, a request outside
//! a secure context. RFC 9842 §6 puts both kinds in one `Accept-Encoding`, so the layer that
//! chooses a dictionary coding is the one place that knows when none applies.

use crate::negotiate::AcceptEncoding;
use crate::store::{DeltaKey, ResourceKey, StrongTag};
use bytes::Bytes;
use std::io::Write as _;

/// A content coding without a dictionary, in the order the layer prefers among codings the
/// client rates equally (smallest output first).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub(crate) enum PlainCoding {
    Br,
    Zstd,
    Gzip,
}

/// Settings of one encoding: brotli quality, zstd level, gzip level.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Settings {
    pub(crate) brotli_quality: u32,
    pub(crate) zstd_level: i32,
    pub(crate) gzip_level: u32,
}

/// gzip level on the fly (zlib's own default) and when prepared.
pub(crate) const GZIP_LEVEL: u32 = 6;
pub(crate) const PREPARED_GZIP_LEVEL: u32 = 9;

/// RFC 9659: a `zstd` content coding must not need a window over 8 MiB, which is what
/// browsers allocate at most; levels 20–22 would otherwise ask for up to 128 MiB.
const MAX_ZSTD_WINDOW_LOG: u32 = 23;
/// The largest window of standard (not large-window) brotli, the only one browsers decode.
const MAX_BROTLI_WINDOW_LOG: u32 = 24;
const MIN_WINDOW_LOG: u32 = 10;

impl PlainCoding {
    pub(crate) const ALL: [PlainCoding; 3] = [PlainCoding::Br, PlainCoding::Zstd, PlainCoding::Gzip];

    /// The token, as `Accept-Encoding` and `Content-Encoding` spell it.
    pub(crate) fn as_str(self) -> &'static str {
        match self {
            PlainCoding::Br => "br",
            PlainCoding::Zstd => "zstd",
            PlainCoding::Gzip => "gzip",
        }
    }

    /// The q-value (thousandths) the client gives this coding by name; `x-gzip` counts as
    /// `gzip` (RFC 9110 §8.4.1.3). `*` is not consulted: a coding is used only when named.
    fn quality(self, accept: &AcceptEncoding) -> u16 {
        let named = accept.quality(self.as_str()).unwrap_or(0);
        match self {
            PlainCoding::Gzip => named.max(accept.quality("x-gzip").unwrap_or(0)),
            _ => named,
        }
    }

    /// The codings the client rates best (above zero), in the preferred order; empty when it
    /// names none.
    pub(crate) fn accepted(accept: &AcceptEncoding) -> Vec<PlainCoding> {
        let best = PlainCoding::ALL.iter().map(|c| c.quality(accept)).max().unwrap_or(0);
        if best == 0 {
            return Vec::new();
        }
        PlainCoding::ALL.into_iter().filter(|c| c.quality(accept) == best).collect()
    }

    /// The cache key of `body` in this coding. Keyed by the body's tag alone (under its own
    /// resource name, apart from the dictionary-compressed bodies), so equal bodies share it.
    pub(crate) fn cache_key(self, body: StrongTag) -> DeltaKey {
        DeltaKey::new(ResourceKey::new("content-coding"), body.clone(), body, self.as_str())
    }

    /// `data` in this coding, or `None` when that is no smaller (or failed).
    pub(crate) fn encode(self, data: &[u8], settings: Settings) -> Option<Bytes> {
        let out = match self {
            PlainCoding::Br => brotli(data, settings.brotli_quality),
            PlainCoding::Zstd => zstd(data, settings.zstd_level),
            PlainCoding::Gzip => gzip(data, settings.gzip_level),
        };
        match out {
            Ok(out) => (out.len() < data.len()).then(|| Bytes::from(out)),
            Err(e) => {
                tracing::warn!(coding = self.as_str(), error = %e, "compression failed");
                None
            }
        }
    }
}

/// The exponent of the smallest window holding `len` bytes, within `[MIN_WINDOW_LOG, max]`.
fn window_log(len: usize, max: u32) -> u32 {
    let needed = usize::BITS - len.saturating_sub(1).leading_zeros();
    needed.clamp(MIN_WINDOW_LOG, max)
}

fn brotli(data: &[u8], quality: u32) -> std::io::Result<Vec<u8>> {
    let params = ::brotli::enc::BrotliEncoderParams {
        quality: quality.clamp(0, 11) as i32,
        // Brotli's window loses 16 bytes to its ring buffer.
        lgwin: window_log(data.len().saturating_add(16), MAX_BROTLI_WINDOW_LOG) as i32,
        size_hint: data.len(),
        ..Default::default()
    };
    let mut out = Vec::with_capacity(data.len() / 4 + 64);
    ::brotli::BrotliCompress(&mut &data[..], &mut out, &params)?;
    Ok(out)
}

fn zstd(data: &[u8], level: i32) -> std::io::Result<Vec<u8>> {
    use ::zstd::zstd_safe::CParameter;
    let mut compressor = ::zstd::bulk::Compressor::new(level)?;
    compressor.set_parameter(CParameter::WindowLog(window_log(data.len(), MAX_ZSTD_WINDOW_LOG)))?;
    compressor.set_parameter(CParameter::ChecksumFlag(true))?;
    compressor.compress(data)
}

fn gzip(data: &[u8], level: u32) -> std::io::Result<Vec<u8>> {
    let mut encoder =
        flate2::write::GzEncoder::new(Vec::with_capacity(data.len() / 3 + 64), flate2::Compression::new(level.min(9)));
    encoder.write_all(data)?;
    encoder.finish()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::negotiate::ListLimits;
    use std::io::Read as _;

    fn accepted(field: &str) -> Vec<PlainCoding> {
        PlainCoding::accepted(&AcceptEncoding::parse([field.as_bytes()], ListLimits::default()))
    }

    #[test]
    fn the_best_rated_named_codings_in_preferred_order() {
        use PlainCoding::{Br, Gzip, Zstd};
        assert_eq!(accepted("gzip, deflate, br, zstd"), vec![Br, Zstd, Gzip]);
        assert_eq!(accepted("gzip;q=1, br;q=0.5"), vec![Gzip]);
        assert_eq!(accepted("x-gzip"), vec![Gzip]);
        assert_eq!(accepted("BR;q=0.8, zstd;q=0.8, gzip;q=0.2"), vec![Br, Zstd]);
        assert_eq!(accepted("br;q=0, gzip;q=0"), Vec::<PlainCoding>::new());
        assert_eq!(accepted("*"), Vec::<PlainCoding>::new(), "only named codings are used");
        assert_eq!(accepted("identity, deflate"), Vec::<PlainCoding>::new());
    }

    fn text() -> Vec<u8> {
        (0..20_000).flat_map(|i| format!("{} {} {} -1 ", i, i * 7 % 5003, i * 13 % 4999).into_bytes()).collect()
    }

    #[test]
    fn each_coding_round_trips_through_a_decoder_of_its_own_crate() {
        let data = text();
        let settings = Settings { brotli_quality: 5, zstd_level: 9, gzip_level: GZIP_LEVEL };
        let br = PlainCoding::Br.encode(&data, settings).expect("smaller");
        let mut out = Vec::new();
        ::brotli::BrotliDecompress(&mut &br[..], &mut out).unwrap();
        assert_eq!(out, data);
        let zs = PlainCoding::Zstd.encode(&data, settings).expect("smaller");
        assert_eq!(::zstd::decode_all(&zs[..]).unwrap(), data);
        let gz = PlainCoding::Gzip.encode(&data, settings).expect("smaller");
        let mut out = Vec::new();
        flate2::read::GzDecoder::new(&gz[..]).read_to_end(&mut out).unwrap();
        assert_eq!(out, data);
    }

    #[test]
    fn incompressible_bodies_are_declined() {
        let settings = Settings { brotli_quality: 5, zstd_level: 9, gzip_level: GZIP_LEVEL };
        let noise: Vec<u8> = (0u32..64).map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8).collect();
        for coding in PlainCoding::ALL {
            assert_eq!(coding.encode(&noise, settings), None, "{coding:?}");
        }
    }

    #[test]
    fn zstd_windows_stay_within_rfc_9659() {
        assert_eq!(window_log(0, MAX_ZSTD_WINDOW_LOG), MIN_WINDOW_LOG);
        assert_eq!(window_log(1024, MAX_ZSTD_WINDOW_LOG), 10);
        assert_eq!(window_log(1025, MAX_ZSTD_WINDOW_LOG), 11);
        assert_eq!(window_log(12 << 20, MAX_ZSTD_WINDOW_LOG), 23);
        // Level 22 on 12 MiB would ask for a 128 MiB window without the cap.
        let data: Vec<u8> = (0..(9 << 20)).map(|i: u32| (i % 251) as u8).collect();
        let frame =
            PlainCoding::Zstd.encode(&data, Settings { brotli_quality: 0, zstd_level: 22, gzip_level: 0 }).unwrap();
        let mut decoder = ::zstd::bulk::Decompressor::new().unwrap();
        decoder.window_log_max(23).unwrap();
        assert_eq!(decoder.decompress(&frame, data.len()).unwrap(), data);
    }
}
