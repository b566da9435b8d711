//! `Accept-Encoding` (RFC 9110 §12.5.3) as the dictionary codings read it.

use super::im::{InstanceManipulation, parse_element};
use super::list::{ListLimits, Quoting, for_each_element};

/// A parsed `Accept-Encoding` field: the listed codings in order, q-values kept.
///
/// Dictionary codings (`dcb`, `dcz`, `sdch`) need a dictionary the client holds, so only an
/// explicit listing enables them: [`AcceptEncoding::explicitly_accepts`] ignores `*`, where
/// [`AcceptEncoding::accepts`] follows RFC 9110's wildcard rule for ordinary codings such as
/// `gzip`. Matching is by token, never by substring, so `dcz;q=0` and `xdcz` enable nothing.
///
/// ```
/// use tower_delta::negotiate::{AcceptEncoding, ListLimits};
///
/// let ae = AcceptEncoding::parse([&b"gzip, br, zstd, dcb, dcz"[..]], ListLimits::default());
/// assert!(ae.explicitly_accepts("dcz"));
///
/// let star = AcceptEncoding::parse([&b"*, dcb;q=0"[..]], ListLimits::default());
/// assert!(!star.explicitly_accepts("dcz")); // `*` does not enable a dictionary coding
/// assert!(!star.explicitly_accepts("dcb")); // and q=0 is a refusal
/// assert!(star.accepts("gzip")); // but it does accept gzip
/// ```
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct AcceptEncoding<'a> {
    items: Vec<InstanceManipulation<'a>>,
    truncated: bool,
}

impl<'a> AcceptEncoding<'a> {
    /// Parses every field line of the header, in order; elements that are not
    /// `token *( OWS ";" OWS param )` with a valid q-value are ignored.
    pub fn parse(values: impl IntoIterator<Item = &'a [u8]>, limits: ListLimits) -> AcceptEncoding<'a> {
        let mut out = AcceptEncoding::default();
        out.truncated = for_each_element(values, limits, Quoting::Escapes, |e| {
            if let Some(item) = parse_element(e) {
                out.items.push(item);
            }
        });
        out
    }

    /// Everything listed, in order, refusals (q=0) included. An [`InstanceManipulation`] is
    /// the same `token;q=` shape, so it serves as the element type here too.
    pub fn items(&self) -> &[InstanceManipulation<'a>] {
        &self.items
    }

    /// The quality of `coding` as first listed by name (`*` not consulted).
    pub fn quality(&self, coding: &str) -> Option<u16> {
        self.items.iter().find(|m| m.is(coding)).map(|m| m.quality())
    }

    /// Listed by name with a non-zero q-value. The test for `dcb`, `dcz` and `sdch`.
    pub fn explicitly_accepts(&self, coding: &str) -> bool {
        self.quality(coding).is_some_and(|q| q > 0)
    }

    /// RFC 9110 §12.5.3: listed with q > 0, or not listed and `*` has q > 0.
    pub fn accepts(&self, coding: &str) -> bool {
        match self.quality(coding) {
            Some(q) => q > 0,
            None => self.quality("*").is_some_and(|q| q > 0),
        }
    }

    /// Whether the limits cut the list short.
    pub fn truncated(&self) -> bool {
        self.truncated
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ae<'a>(values: &[&'a str]) -> AcceptEncoding<'a> {
        AcceptEncoding::parse(values.iter().map(|v| v.as_bytes()), ListLimits::default())
    }

    #[test]
    fn tokens_not_substrings() {
        let a = ae(&["xdcz, dcz-old, dcbx;q=1, \"dcz\""]);
        assert!(!a.explicitly_accepts("dcz"));
        assert!(!a.explicitly_accepts("dcb"));
    }

    #[test]
    fn several_lines_case_and_q_values() {
        let a = ae(&["gzip;q=0.5", "DCZ;Q=0.001", "dcb;q=0.000, sdch ; q=1"]);
        assert!(a.explicitly_accepts("dcz"));
        assert!(!a.explicitly_accepts("dcb"));
        assert!(a.explicitly_accepts("sdch"));
        assert_eq!(a.quality("gzip"), Some(500));
    }

    #[test]
    fn the_first_listing_wins_and_bad_q_values_drop_the_element() {
        let a = ae(&["dcz;q=0, dcz", "dcb;q=2, dcb;q=abc"]);
        assert!(!a.explicitly_accepts("dcz"));
        assert_eq!(a.quality("dcb"), None);
    }

    #[test]
    fn wildcard_accepts_ordinary_codings_only() {
        let a = ae(&["*;q=0.1, gzip;q=0"]);
        assert!(!a.accepts("gzip"));
        assert!(a.accepts("br"));
        assert!(!a.explicitly_accepts("br"));
        assert!(!ae(&["*;q=0"]).accepts("br"));
        assert!(!ae(&[""]).accepts("br"));
    }

    #[test]
    fn empty_elements_and_garbage_are_ignored() {
        let a = ae(&[",, ,dcz,;;,=,\u{7f}"]);
        assert!(a.explicitly_accepts("dcz"));
        assert_eq!(a.items().len(), 1);
    }
}
