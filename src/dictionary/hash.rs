//! The dictionary hash (RFC 9842 §2.2): SHA-256 of the dictionary bytes, carried in
//! `Available-Dictionary` and in the header of every `dcb`/`dcz` body.

use std::fmt;

use sfv::{Item, ItemSerializer, Parser};
use sha2::{Digest, Sha256};

use super::error::AvailableDictionaryError;

/// The SHA-256 of a dictionary's bytes: the name by which client and server agree on it.
///
/// The hash is of the dictionary's *decoded* contents (RFC 9842 §2.2): if the dictionary response
/// travelled with a content coding, hash what the client stored, not the bytes on the wire.
///
/// ```
/// use tower_delta::dictionary::DictionaryHash;
///
/// // The test vector of the web-platform-tests for RFC 9842.
/// let hash = DictionaryHash::of(b"This is a test dictionary.\n");
/// assert_eq!(hash.to_string(), "53969bcf5e960e0edbf0a4bdde6b0b3e9381e156de7f5b91ce8391624270f416");
/// assert_eq!(hash.to_header_value(), ":U5abz16WDg7b8KS93msLPpOB4Vbef1uRzoORYkJw9BY=:");
/// ```
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct DictionaryHash([u8; 32]);

impl DictionaryHash {
    /// Length of the hash in bytes.
    ///
    /// ```
    /// assert_eq!(tower_delta::dictionary::DictionaryHash::LEN, 32);
    /// ```
    pub const LEN: usize = 32;

    /// Hashes a dictionary.
    ///
    /// ```
    /// use tower_delta::dictionary::DictionaryHash;
    ///
    /// assert_ne!(DictionaryHash::of(b"a"), DictionaryHash::of(b"b"));
    /// ```
    #[must_use]
    pub fn of(dictionary: &[u8]) -> Self {
        Self(Sha256::digest(dictionary).into())
    }

    /// Wraps a hash computed elsewhere (read from a store, or from a `dcb`/`dcz` header).
    ///
    /// ```
    /// use tower_delta::dictionary::DictionaryHash;
    ///
    /// let hash = DictionaryHash::of(b"dictionary");
    /// assert_eq!(DictionaryHash::from_bytes(*hash.as_bytes()), hash);
    /// ```
    #[must_use]
    pub const fn from_bytes(bytes: [u8; 32]) -> Self {
        Self(bytes)
    }

    /// The 32 bytes of the hash.
    ///
    /// ```
    /// use tower_delta::dictionary::DictionaryHash;
    ///
    /// assert_eq!(DictionaryHash::of(b"").as_bytes()[..4], [0xe3, 0xb0, 0xc4, 0x42]);
    /// ```
    #[must_use]
    pub const fn as_bytes(&self) -> &[u8; 32] {
        &self.0
    }

    /// The hash as a Structured Field byte sequence, `:base64:`, the form `Available-Dictionary`
    /// carries. Always a valid header value.
    ///
    /// ```
    /// use tower_delta::dictionary::{DictionaryHash, parse_available_dictionary};
    ///
    /// let hash = DictionaryHash::of(b"dictionary");
    /// let value = hash.to_header_value();
    /// assert!(value.starts_with(':') && value.ends_with("=:"));
    /// assert_eq!(parse_available_dictionary(value.as_bytes()), Ok(hash));
    /// ```
    #[must_use]
    pub fn to_header_value(&self) -> String {
        ItemSerializer::new().bare_item(&self.0[..]).finish()
    }
}

impl From<[u8; 32]> for DictionaryHash {
    fn from(bytes: [u8; 32]) -> Self {
        Self(bytes)
    }
}

/// Lowercase hex, the usual way to print a SHA-256.
impl fmt::Display for DictionaryHash {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        self.0.iter().try_for_each(|b| write!(f, "{b:02x}"))
    }
}

impl fmt::Debug for DictionaryHash {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "DictionaryHash({self})")
    }
}

/// Parses an `Available-Dictionary` field value (RFC 9842 §2.2): one Structured Field Item that
/// is a byte sequence of exactly 32 bytes. Parameters on the Item are allowed and ignored, as
/// RFC 8941 asks of parameters a field does not define.
///
/// Pass the field's only line (`HeaderValue::as_bytes`). §2.2 allows one hash only; several
/// field lines combined with `, ` are a List, not an Item, and fail with
/// [`AvailableDictionaryError::Syntax`].
///
/// Base64 is read leniently where RFC 8941 §4.2.7 says parsers SHOULD be (missing `=` padding,
/// non-zero pad bits) and strictly elsewhere (characters outside the standard alphabet, URL-safe
/// `-`/`_` included, are errors). Every error means the same thing to a server: no usable
/// dictionary, answer without one.
///
/// ```
/// use tower_delta::dictionary::{AvailableDictionaryError, DictionaryHash, parse_available_dictionary};
///
/// let hash = DictionaryHash::of(b"This is a test dictionary.\n");
/// let parsed = parse_available_dictionary(b":U5abz16WDg7b8KS93msLPpOB4Vbef1uRzoORYkJw9BY=:");
/// assert_eq!(parsed, Ok(hash));
/// // Without padding, as some clients send it.
/// assert_eq!(parse_available_dictionary(b":U5abz16WDg7b8KS93msLPpOB4Vbef1uRzoORYkJw9BY:"), Ok(hash));
/// assert_eq!(parse_available_dictionary(b"\"U5abz16W\""), Err(AvailableDictionaryError::NotByteSequence));
/// assert_eq!(parse_available_dictionary(b":AAAA:"), Err(AvailableDictionaryError::WrongLength(3)));
/// ```
pub fn parse_available_dictionary(value: &[u8]) -> Result<DictionaryHash, AvailableDictionaryError> {
    let item: Item = Parser::new(value).parse_item().map_err(|_| AvailableDictionaryError::Syntax)?;
    let bytes = item.bare_item.as_byte_sequence().ok_or(AvailableDictionaryError::NotByteSequence)?;
    let hash: [u8; 32] = bytes.try_into().map_err(|_| AvailableDictionaryError::WrongLength(bytes.len()))?;
    Ok(DictionaryHash(hash))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The web-platform-tests vector (`compression-dictionary-util.sub.js`).
    const WPT_DICTIONARY: &[u8] = b"This is a test dictionary.\n";
    const WPT_HEADER: &str = ":U5abz16WDg7b8KS93msLPpOB4Vbef1uRzoORYkJw9BY=:";
    const WPT_BASE64: &str = "U5abz16WDg7b8KS93msLPpOB4Vbef1uRzoORYkJw9BY";

    fn wpt() -> DictionaryHash {
        DictionaryHash::of(WPT_DICTIONARY)
    }

    fn parse(value: &str) -> Result<DictionaryHash, AvailableDictionaryError> {
        parse_available_dictionary(value.as_bytes())
    }

    #[test]
    fn hash_is_sha256_of_the_bytes() {
        assert_eq!(wpt().to_string(), "53969bcf5e960e0edbf0a4bdde6b0b3e9381e156de7f5b91ce8391624270f416");
        assert_eq!(
            DictionaryHash::of(b"").to_string(),
            "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855"
        );
        assert_eq!(format!("{:?}", DictionaryHash::of(b"")), format!("DictionaryHash({})", DictionaryHash::of(b"")));
    }

    #[test]
    fn header_value_is_a_padded_byte_sequence() {
        assert_eq!(wpt().to_header_value(), WPT_HEADER);
        let value = DictionaryHash::from_bytes([0xff; 32]).to_header_value();
        assert_eq!(value.len(), 2 + 44);
        assert_eq!(parse(&value), Ok(DictionaryHash::from_bytes([0xff; 32])));
    }

    #[test]
    fn valid_values_parse() {
        assert_eq!(parse(WPT_HEADER), Ok(wpt()));
        let zero = DictionaryHash::from_bytes([0; 32]);
        assert_eq!(parse(&zero.to_header_value()), Ok(zero));
    }

    #[test]
    fn parameters_are_allowed_and_ignored() {
        assert_eq!(parse(&format!("{WPT_HEADER};a=1")), Ok(wpt()));
        assert_eq!(parse(&format!("{WPT_HEADER};a=1;b=\"x\";c")), Ok(wpt()));
        assert_eq!(parse(&format!("{WPT_HEADER};=1")), Err(AvailableDictionaryError::Syntax));
    }

    #[test]
    fn surrounding_spaces_are_allowed_other_whitespace_is_not() {
        assert_eq!(parse(&format!("  {WPT_HEADER}  ")), Ok(wpt()));
        // RFC 8941 §4.2 discards leading and trailing SP only.
        assert_eq!(parse(&format!("\t{WPT_HEADER}")), Err(AvailableDictionaryError::Syntax));
        assert_eq!(
            parse(&format!(":{} {}=:", &WPT_BASE64[..20], &WPT_BASE64[20..])),
            Err(AvailableDictionaryError::Syntax)
        );
        assert_eq!(parse(&format!("{WPT_HEADER} x")), Err(AvailableDictionaryError::Syntax));
    }

    #[test]
    fn padding_is_lenient_where_rfc_8941_says_so() {
        // §4.2.7: parsers SHOULD NOT fail when `=` padding is missing...
        assert_eq!(parse(&format!(":{WPT_BASE64}:")), Ok(wpt()));
        // ... or when the pad bits are not zero ('Y' ends in 00, 'Z' in 01: same 32 bytes).
        assert!(WPT_BASE64.ends_with('Y'));
        let nonzero = format!(":{}Z=:", &WPT_BASE64[..WPT_BASE64.len() - 1]);
        assert_eq!(parse(&nonzero), Ok(wpt()));
        // Padding that is neither absent nor canonical is malformed base64.
        assert_eq!(parse(&format!(":{WPT_BASE64}==:")), Err(AvailableDictionaryError::Syntax));
        assert_eq!(parse(&format!(":{WPT_BASE64}===:")), Err(AvailableDictionaryError::Syntax));
        assert_eq!(
            parse(&format!(":{}={}:", &WPT_BASE64[..20], &WPT_BASE64[20..])),
            Err(AvailableDictionaryError::Syntax)
        );
    }

    #[test]
    fn non_base64_characters_are_rejected() {
        // 0xfb bytes encode as `+/v7`: both characters the URL-safe alphabet replaces.
        let standard = DictionaryHash::from_bytes([0xfb; 32]).to_header_value();
        assert_eq!(parse(&standard), Ok(DictionaryHash::from_bytes([0xfb; 32])));
        let url_safe = standard.replace('/', "_").replace('+', "-");
        assert_ne!(url_safe, standard);
        assert_eq!(parse(&url_safe), Err(AvailableDictionaryError::Syntax));
        assert_eq!(parse(":U5abz16WDg7b8KS93msLPpOB4Vbef1uRzoORYkJw9B*=:"), Err(AvailableDictionaryError::Syntax));
        assert_eq!(parse(&format!(":{WPT_BASE64}")), Err(AvailableDictionaryError::Syntax), "unterminated");
    }

    #[test]
    fn lengths_other_than_32_bytes_are_rejected() {
        let b31 = ItemSerializer::new().bare_item(&[7u8; 31][..]).finish();
        let b33 = ItemSerializer::new().bare_item(&[7u8; 33][..]).finish();
        let b64 = ItemSerializer::new().bare_item(&[7u8; 64][..]).finish();
        assert_eq!(parse(&b31), Err(AvailableDictionaryError::WrongLength(31)));
        assert_eq!(parse(&b33), Err(AvailableDictionaryError::WrongLength(33)));
        assert_eq!(parse(&b64), Err(AvailableDictionaryError::WrongLength(64)));
        assert_eq!(parse("::"), Err(AvailableDictionaryError::WrongLength(0)));
    }

    #[test]
    fn other_item_types_are_not_byte_sequences() {
        // A bare base64 text is a token; dates and display strings are RFC 9651 items.
        for value in [WPT_BASE64, "\"U5abz16W\"", "sha-256", "42", "1.5", "?1", "@1700000000", "%\"x\""] {
            assert_eq!(parse(value), Err(AvailableDictionaryError::NotByteSequence), "{value}");
        }
        // The quoted form of the whole header is a String, not a byte sequence.
        assert_eq!(parse(&format!("\"{WPT_HEADER}\"")), Err(AvailableDictionaryError::NotByteSequence));
    }

    #[test]
    fn lists_and_inner_lists_are_not_items() {
        // Two hashes (one field line each, combined): §2.2 allows one only.
        assert_eq!(parse(&format!("{WPT_HEADER}, {WPT_HEADER}")), Err(AvailableDictionaryError::Syntax));
        assert_eq!(parse(&format!("({WPT_HEADER})")), Err(AvailableDictionaryError::Syntax));
        assert_eq!(parse(&format!("{WPT_HEADER},")), Err(AvailableDictionaryError::Syntax));
    }

    #[test]
    fn garbage_is_a_syntax_error() {
        let padded_token = format!("{WPT_BASE64}=");
        for value in ["", " ", ":", "::::", "=", "\u{0}", "\"unterminated", "sha-256=:abc:", "é", &padded_token] {
            assert_eq!(parse(value), Err(AvailableDictionaryError::Syntax), "{value:?}");
        }
        assert_eq!(parse_available_dictionary(&[0xff, 0xfe]), Err(AvailableDictionaryError::Syntax));
    }
}
