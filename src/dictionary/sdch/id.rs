//! Dictionary identifiers (SDCH rule 8) and the `Avail-Dictionary` request field (rule 3).

use crate::negotiate::{ListLimits, Quoting, for_each_element};
use base64::Engine;
use std::fmt;

/// A client or server id: 8 characters of URL-safe base64 (RFC 4648 §5, `-` and `_`, no
/// padding) encoding 48 bits of the SHA-256 of a dictionary file.
///
/// ```
/// use tower_delta::dictionary::sdch::SdchId;
///
/// let id = SdchId::parse(b"rrLo7br-").unwrap();
/// assert_eq!(id.as_str(), "rrLo7br-");
/// assert_eq!(id.to_string(), "rrLo7br-");
/// assert!(SdchId::parse(b"rrLo7br+").is_none()); // standard base64 is not an id
/// assert!(SdchId::parse(b"rrLo7br").is_none());
/// ```
#[derive(Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct SdchId([u8; 8]);

impl SdchId {
    /// Length of an id in characters.
    ///
    /// ```
    /// assert_eq!(tower_delta::dictionary::sdch::SdchId::LEN, 8);
    /// ```
    pub const LEN: usize = 8;

    /// Reads an id: exactly 8 URL-safe base64 characters, nothing around them.
    ///
    /// ```
    /// use tower_delta::dictionary::sdch::SdchId;
    ///
    /// assert!(SdchId::parse(b"8xlXpJlY").is_some());
    /// assert!(SdchId::parse(b" 8xlXpJlY").is_none());
    /// ```
    pub fn parse(text: &[u8]) -> Option<SdchId> {
        let bytes: [u8; 8] = text.try_into().ok()?;
        bytes.iter().all(|&c| c.is_ascii_alphanumeric() || c == b'-' || c == b'_').then_some(SdchId(bytes))
    }

    /// The id of 6 hash bytes.
    pub(crate) fn encode(bits: &[u8; 6]) -> SdchId {
        let mut out = [0u8; 8];
        // 6 bytes are exactly 8 base64 characters, so the buffer always fits.
        let written = base64::engine::general_purpose::URL_SAFE_NO_PAD.encode_slice(bits, &mut out);
        debug_assert_eq!(written, Ok(8));
        SdchId(out)
    }

    /// The id as text.
    ///
    /// ```
    /// use tower_delta::dictionary::sdch::SdchId;
    ///
    /// assert_eq!(SdchId::parse(b"8xlXpJlY").unwrap().as_str(), "8xlXpJlY");
    /// ```
    pub fn as_str(&self) -> &str {
        // Only ASCII ever gets in (`parse` checks, `encode` writes base64).
        std::str::from_utf8(&self.0).unwrap_or_default()
    }

    /// The id's 8 ASCII bytes, as they appear in `Avail-Dictionary` and at the start of an
    /// SDCH body.
    ///
    /// ```
    /// use tower_delta::dictionary::sdch::SdchId;
    ///
    /// assert_eq!(SdchId::parse(b"8xlXpJlY").unwrap().as_bytes(), b"8xlXpJlY");
    /// ```
    pub fn as_bytes(&self) -> &[u8; 8] {
        &self.0
    }
}

impl fmt::Display for SdchId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl fmt::Debug for SdchId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_tuple("SdchId").field(&self.as_str()).finish()
    }
}

/// A parsed `Avail-Dictionary` field: the client ids of the dictionaries the client holds
/// for this request, in the order listed, each once.
///
/// The field is a comma list over any number of field lines. Elements that are not exactly
/// 8 URL-safe base64 characters (after trimming whitespace) are ignored, as RFC 9110 §5.6.1
/// asks of list recipients; [`ListLimits`] caps how much is examined.
///
/// ```
/// use tower_delta::dictionary::sdch::{AvailDictionary, SdchId};
/// use tower_delta::negotiate::ListLimits;
///
/// let lines = [&b"rrLo7br-, garbage!, toolongtobeanid"[..], &b" 8xlXpJlY ,rrLo7br-"[..]];
/// let avail = AvailDictionary::parse(lines, ListLimits::default());
/// let ids: Vec<&str> = avail.ids().iter().map(SdchId::as_str).collect();
/// assert_eq!(ids, ["rrLo7br-", "8xlXpJlY"]);
/// assert!(avail.contains(&SdchId::parse(b"8xlXpJlY").unwrap()));
///
/// let capped = AvailDictionary::parse(lines, ListLimits::default().elements(1));
/// assert_eq!(capped.ids().len(), 1);
/// assert!(capped.truncated());
/// ```
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct AvailDictionary {
    ids: Vec<SdchId>,
    truncated: bool,
}

impl AvailDictionary {
    /// Parses every field line of the header, in order.
    pub fn parse<'a>(values: impl IntoIterator<Item = &'a [u8]>, limits: ListLimits) -> AvailDictionary {
        let mut out = AvailDictionary::default();
        // Ids never contain quotes: an element with one is garbage either way.
        out.truncated = for_each_element(values, limits, Quoting::Plain, |e| {
            if let Some(id) = SdchId::parse(e)
                && !out.ids.contains(&id)
            {
                out.ids.push(id);
            }
        });
        out
    }

    /// The valid ids, in the order first listed.
    pub fn ids(&self) -> &[SdchId] {
        &self.ids
    }

    /// Whether `id` is listed.
    pub fn contains(&self, id: &SdchId) -> bool {
        self.ids.contains(id)
    }

    /// Whether no valid id is listed.
    pub fn is_empty(&self) -> bool {
        self.ids.is_empty()
    }

    /// Whether the limits cut the list short.
    pub fn truncated(&self) -> bool {
        self.truncated
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ids(lines: &[&str], limits: ListLimits) -> (Vec<String>, bool) {
        let a = AvailDictionary::parse(lines.iter().map(|l| l.as_bytes()), limits);
        (a.ids().iter().map(|i| i.to_string()).collect(), a.truncated())
    }

    #[test]
    fn ids_are_exactly_eight_url_safe_base64_characters() {
        assert!(SdchId::parse(b"AZaz09-_").is_some());
        for bad in [&b"AZaz09+/"[..], b"AZaz09-", b"AZaz09-__", b"AZaz 9-_", b"AZaz09=_", b"\xffZaz09-_", b""] {
            assert!(SdchId::parse(bad).is_none(), "{bad:?}");
        }
    }

    #[test]
    fn encoding_six_bytes_gives_eight_characters() {
        assert_eq!(SdchId::encode(&[0xae, 0xb2, 0xe8, 0xed, 0xba, 0xfe]).as_str(), "rrLo7br-");
        assert_eq!(SdchId::encode(&[0xff; 6]).as_str(), "________");
        assert_eq!(format!("{:?}", SdchId::encode(&[0; 6])), "SdchId(\"AAAAAAAA\")");
    }

    #[test]
    fn avail_dictionary_spans_field_lines_and_ignores_garbage() {
        let (got, cut) =
            ids(&[" , rrLo7br- ,, \"8xlXpJlY\"", "8xlXpJlY;q=1, 8xlXpJlY\t", "rrLo7br-"], ListLimits::default());
        assert_eq!(got, ["rrLo7br-", "8xlXpJlY"]);
        assert!(!cut);
    }

    #[test]
    fn avail_dictionary_element_cap_counts_garbage_too() {
        let (got, cut) = ids(&["junk, junk, rrLo7br-"], ListLimits::default().elements(2));
        assert!(got.is_empty());
        assert!(cut);
    }

    #[test]
    fn avail_dictionary_byte_cap_keeps_whole_elements_only() {
        // 8 + 2 + 8 = 18 bytes fit; the cap falls inside the third id.
        let (got, cut) = ids(&["rrLo7br-, 8xlXpJlY, AAAAAAAA"], ListLimits::default().bytes(22));
        assert_eq!(got, ["rrLo7br-", "8xlXpJlY"]);
        assert!(cut);
        let (got, cut) = ids(&["rrLo7br-", "8xlXpJlY"], ListLimits::default().bytes(12));
        assert_eq!(got, ["rrLo7br-"]);
        assert!(cut);
        let (got, cut) = ids(&["rrLo7br-"], ListLimits::default().bytes(8));
        assert_eq!(got, ["rrLo7br-"]);
        assert!(!cut);
    }

    #[test]
    fn hostile_avail_dictionary_values_are_bounded() {
        let long = "rrLo7br-,".repeat(100_000);
        let (got, cut) = ids(&[&long], ListLimits::default());
        assert_eq!(got, ["rrLo7br-"]);
        assert!(cut);
        let bytes: Vec<u8> = (0..=255).collect();
        let a = AvailDictionary::parse([&bytes[..]], ListLimits::default());
        assert!(a.is_empty());
    }
}
