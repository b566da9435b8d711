//! Compression Dictionary Transport (RFC 9842): the I/O-free primitives a server or client
//! needs, with no HTTP crate involved.
//!
//! - [`DictionaryHash`]: SHA-256 of a dictionary, and [`parse_available_dictionary`] for the
//!   `Available-Dictionary` request field (§2.2).
//! - [`UseAsDictionary`]: builds and parses the `Use-As-Dictionary` response field (§2.1);
//!   [`parse_dictionary_id`] and [`dictionary_id_header_value`] for `Dictionary-ID` (§2.3).
//! - `dcz` (§5): [`encode_dcz`], [`decode_dcz`], and the streaming [`DczEncoder`].
//! - `dcb` (§4): [`encode_dcb`], [`decode_dcb`], and the streaming [`DcbEncoder`].
//! - [`sdch`]: Google's older SDCH, its dictionary files and bodies, and its layer.
//!
//! Negotiation (which coding, whether the request may use a dictionary at all: secure context,
//! §9.3.3 CORS gate, `Vary`) belongs to the layer built on these.
//!
//! A round trip as server and client see it:
//!
//! ```
//! use tower_delta::dictionary::{
//!     DictionaryHash, UseAsDictionary, decode_dcz, encode_dcz, parse_available_dictionary,
//! };
//!
//! // The server marks a response as a dictionary for later requests.
//! let lod1 = b"<X3D><Coordinate point='0 0 0 1 0 0 0 1 0'/></X3D>".to_vec();
//! let use_as = UseAsDictionary::new("/models/bunny/lod/*").with_id("bunny-lod1").to_header_value()?;
//! assert_eq!(use_as, r#"match="/models/bunny/lod/*", id="bunny-lod1""#);
//!
//! // The client stores it and names it by hash on the next matching request.
//! let available = DictionaryHash::of(&lod1).to_header_value();
//!
//! // The server finds the dictionary by that hash and compresses against it.
//! let hash = parse_available_dictionary(available.as_bytes())?;
//! assert_eq!(hash, DictionaryHash::of(&lod1));
//! let lod2 = b"<X3D><Coordinate point='0 0 0 1 0 0 0 1 0 1 1 0'/></X3D>".to_vec();
//! let body = encode_dcz(&lod1, &hash, &lod2, 3)?;
//!
//! // The client checks the embedded hash and decodes.
//! assert_eq!(decode_dcz(&lod1, &body, 1 << 20)?, lod2);
//! # Ok::<_, Box<dyn std::error::Error>>(())
//! ```

mod dcb;
mod dcz;
mod error;
mod hash;
pub mod sdch;
mod train;
#[cfg(feature = "layer")]
mod transport;
mod use_as_dictionary;

pub use dcb::{
    DCB_HEADER_LEN, DCB_MAGIC, DEFAULT_DCB_QUALITY, DcbEncoder, DcbOptions, MAX_DCB_WINDOW_LOG, dcb_header, decode_dcb,
    encode_dcb,
};
pub use dcz::{
    DCZ_HEADER_LEN, DCZ_MAGIC, DEFAULT_DCZ_LEVEL, DczEncoder, DczOptions, dcz_header, dcz_window_limit, decode_dcz,
    encode_dcz,
};
pub use error::{AvailableDictionaryError, DictionaryError, UseAsDictionaryError};
pub use hash::{DictionaryHash, parse_available_dictionary};
pub use train::train_dictionary;
#[cfg(feature = "layer")]
pub use transport::{
    DEFAULT_PREPARED_CACHE_BYTES, DictionaryCoding, DictionaryCompression, DictionaryLayer, DictionarySnapshot,
    DictionaryStats, PREPARED_DCB_QUALITY, PREPARED_DCZ_LEVEL, PreparedSizes, ResponseFuture, SecureContext,
    SecureTransport,
};
pub use use_as_dictionary::{
    DictionaryType, MAX_ID_LEN, UseAsDictionary, dictionary_id_header_value, parse_dictionary_id,
};

/// Checks a `dcb`/`dcz` header (length, magic, hash of `dictionary`) and returns what follows it.
fn check_header<'a>(data: &'a [u8], magic: &[u8], dictionary: &[u8]) -> Result<&'a [u8], DictionaryError> {
    let header_len = magic.len() + DictionaryHash::LEN;
    let (header, rest) = data.split_at_checked(header_len).ok_or(DictionaryError::TooShort { expected: header_len })?;
    let (found_magic, found_hash) = header.split_at(magic.len());
    if found_magic != magic {
        return Err(DictionaryError::BadMagic);
    }
    // Never trust the embedded hash: it must be the hash of the bytes we hold (§9.3).
    if found_hash != DictionaryHash::of(dictionary).as_bytes() {
        return Err(DictionaryError::HashMismatch);
    }
    Ok(rest)
}

/// The smallest `n` with `2^n >= x` (0 for `x <= 1`).
fn ceil_log2(x: u64) -> u32 {
    if x <= 1 { 0 } else { u64::BITS - (x - 1).leading_zeros() }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ceil_log2_rounds_up() {
        assert_eq!([0, 1, 2, 3, 4, 5, 1024, 1025].map(ceil_log2), [0, 0, 1, 2, 2, 3, 10, 11]);
        assert_eq!(ceil_log2(u64::MAX), 64);
    }

    #[test]
    fn the_header_is_checked_in_order_length_magic_hash() {
        let dcz = dcz_header(&DictionaryHash::of(b"d"));
        assert_eq!(check_header(&dcz, &DCZ_MAGIC, b"d"), Ok(&[][..]));
        assert_eq!(check_header(&dcz[..39], &DCZ_MAGIC, b"d"), Err(DictionaryError::TooShort { expected: 40 }));
        assert_eq!(check_header(&dcz, &DCB_MAGIC, b"d"), Err(DictionaryError::BadMagic));
        assert_eq!(check_header(&dcz, &DCZ_MAGIC, b"e"), Err(DictionaryError::HashMismatch));
        let dcb = [&dcb_header(&DictionaryHash::of(b"d"))[..], b"rest"].concat();
        assert_eq!(check_header(&dcb, &DCB_MAGIC, b"d"), Ok(&b"rest"[..]));
    }
}
