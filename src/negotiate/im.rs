//! `A-IM` (RFC 3229 §10.5.3): instance-manipulations the client accepts, with q-values.

use super::list::{ListLimits, Quoting, for_each_element, trim_ows};

/// One acceptable instance-manipulation, as listed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct InstanceManipulation<'a> {
    name: &'a str,
    /// Quality in thousandths (RFC 9110 §12.4.2), 0..=1000.
    q: u16,
}

impl<'a> InstanceManipulation<'a> {
    /// The token as sent (compare with [`InstanceManipulation::is`], case-insensitively).
    pub fn name(&self) -> &'a str {
        self.name
    }

    /// Quality in thousandths: 1000 for `q=1` or no q-value, 0 for a refusal.
    pub fn quality(&self) -> u16 {
        self.q
    }

    /// Whether this is `token` (tokens are case-insensitive).
    pub fn is(&self, token: &str) -> bool {
        self.name.eq_ignore_ascii_case(token)
    }
}

/// A parsed `A-IM` field: the listed manipulations in order, q-values kept.
///
/// ```
/// use tower_delta::negotiate::{AcceptIm, ListLimits};
///
/// let aim = AcceptIm::parse([&b"vcdiff;q=0.9, GZIP"[..], &b"feed"[..]], ListLimits::default());
/// let names: Vec<_> = aim.acceptable().map(|m| m.name()).collect();
/// assert_eq!(names, ["vcdiff", "GZIP", "feed"]); // unknown tokens stay listed; callers ignore them
/// assert_eq!(aim.quality("gzip"), Some(1000));
/// assert!(aim.identity_acceptable());
///
/// let refused = AcceptIm::parse([&b"vcdiff;q=0, identity;q=0"[..]], ListLimits::default());
/// assert!(!refused.accepts("vcdiff"));
/// assert!(!refused.identity_acceptable());
/// ```
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct AcceptIm<'a> {
    items: Vec<InstanceManipulation<'a>>,
    truncated: bool,
}

impl<'a> AcceptIm<'a> {
    /// Parses every field line of the header, in order. Elements that are not
    /// `token *( OWS ";" OWS param )` with a valid q-value are ignored.
    pub fn parse(values: impl IntoIterator<Item = &'a [u8]>, limits: ListLimits) -> AcceptIm<'a> {
        let mut out = AcceptIm::default();
        out.truncated = for_each_element(values, limits, Quoting::Escapes, |e| {
            // A token listed twice counts as first listed, so that every accessor agrees
            // (`gzip;q=0, vcdiff, gzip` refuses gzip).
            if let Some(item) = parse_element(e)
                && !out.items.iter().any(|m| m.name.eq_ignore_ascii_case(item.name))
            {
                out.items.push(item);
            }
        });
        out
    }

    /// Whether the field listed nothing usable.
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }

    /// Everything listed, in order, refusals (q=0) included.
    pub fn items(&self) -> &[InstanceManipulation<'a>] {
        &self.items
    }

    /// The acceptable manipulations (q > 0), in the order listed: the order in which
    /// several must be applied (§10.5.3).
    pub fn acceptable(&self) -> impl Iterator<Item = &InstanceManipulation<'a>> {
        self.items.iter().filter(|m| m.q > 0)
    }

    /// The quality of `token` as first listed, if listed at all.
    pub fn quality(&self, token: &str) -> Option<u16> {
        self.items.iter().find(|m| m.is(token)).map(|m| m.q)
    }

    /// Rule 1 of §10.5.3: listed with a non-zero q-value.
    pub fn accepts(&self, token: &str) -> bool {
        self.quality(token).is_some_and(|q| q > 0)
    }

    /// Rule 3 of §10.5.3: identity is acceptable unless listed as `identity;q=0`. (RFC 3229
    /// defines no `*` wildcard for A-IM, unlike Accept-Encoding, so `*;q=0` refuses nothing.)
    pub fn identity_acceptable(&self) -> bool {
        self.quality("identity") != Some(0)
    }

    /// Position of `token` among the acceptable manipulations.
    pub fn position(&self, token: &str) -> Option<usize> {
        self.acceptable().position(|m| m.is(token))
    }

    /// Whether the limits cut the list short.
    pub fn truncated(&self) -> bool {
        self.truncated
    }
}

fn is_tchar(c: u8) -> bool {
    c.is_ascii_alphanumeric() || b"!#$%&'*+-.^_`|~".contains(&c)
}

pub(super) fn parse_element(e: &[u8]) -> Option<InstanceManipulation<'_>> {
    let name_len = e.iter().take_while(|&&c| is_tchar(c)).count();
    if name_len == 0 {
        return None;
    }
    let name = std::str::from_utf8(&e[..name_len]).ok()?;
    let mut rest = trim_ows(&e[name_len..]);
    let mut q = 1000;
    let mut seen_q = false;
    while let [b';', after @ ..] = rest {
        let after = trim_ows(after);
        let key_len = after.iter().take_while(|&&c| is_tchar(c)).count();
        if key_len == 0 {
            return None;
        }
        let key = &after[..key_len];
        if key.eq_ignore_ascii_case(b"q") {
            // RFC 9110 §12.4.2: `weight = OWS ";" OWS "q=" qvalue`: no space around `=`, no
            // quotes, and one weight per element (a second one makes the element invalid).
            let [b'=', v @ ..] = &after[key_len..] else { return None };
            let n = v.iter().take_while(|&&c| is_tchar(c)).count();
            if seen_q {
                return None;
            }
            seen_q = true;
            q = parse_qvalue(&v[..n])?;
            rest = trim_ows(&v[n..]);
            continue;
        }
        let mut tail = trim_ows(&after[key_len..]);
        if let [b'=', v @ ..] = tail {
            let v = trim_ows(v);
            let (_, consumed) = parse_value(v)?;
            tail = trim_ows(&v[consumed..]);
        }
        rest = tail;
    }
    rest.is_empty().then_some(InstanceManipulation { name, q })
}

/// A token or a quoted string; returns the value (quotes stripped, escapes left in place)
/// and the bytes consumed.
fn parse_value(v: &[u8]) -> Option<(&[u8], usize)> {
    if let [b'"', inner @ ..] = v {
        let mut escaped = false;
        for (i, &c) in inner.iter().enumerate() {
            if escaped {
                escaped = false;
            } else if c == b'\\' {
                escaped = true;
            } else if c == b'"' {
                return Some((&inner[..i], i + 2));
            }
        }
        None
    } else {
        let n = v.iter().take_while(|&&c| is_tchar(c)).count();
        (n > 0).then_some((&v[..n], n))
    }
}

/// RFC 9110 §12.4.2: `( "0" [ "." 0*3DIGIT ] ) / ( "1" [ "." 0*3("0") ] )`.
fn parse_qvalue(v: &[u8]) -> Option<u16> {
    let (int, frac) = match v {
        [d] => (*d, &[][..]),
        [d, b'.', frac @ ..] if frac.len() <= 3 => (*d, frac),
        _ => return None,
    };
    if !frac.iter().all(u8::is_ascii_digit) {
        return None;
    }
    let mut thousandths = 0u16;
    for i in 0..3 {
        thousandths = thousandths * 10 + frac.get(i).map_or(0, |d| u16::from(d - b'0'));
    }
    match int {
        b'0' => Some(thousandths),
        b'1' if thousandths == 0 => Some(1000),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn aim<'a>(values: &[&'a str]) -> AcceptIm<'a> {
        AcceptIm::parse(values.iter().map(|v| v.as_bytes()), ListLimits::default())
    }

    #[test]
    fn q_values_parse_to_thousandths() {
        let a = aim(&["a;q=0.5, b;q=1.000, c;q=0, d;Q=0.001, e"]);
        let q: Vec<_> = a.items().iter().map(|m| (m.name(), m.quality())).collect();
        assert_eq!(q, [("a", 500), ("b", 1000), ("c", 0), ("d", 1), ("e", 1000)]);
    }

    #[test]
    fn a_weight_is_q_equals_a_bare_value_once() {
        // Spaces around `=`, a quoted value or a second weight make the element invalid.
        let a = aim(&["a; q = 0, b;q=\"0\", c;q=0;q=1, d ; q=0.5, e;x = \"y\";q=0"]);
        let q: Vec<_> = a.items().iter().map(|m| (m.name(), m.quality())).collect();
        assert_eq!(q, [("d", 500), ("e", 0)]);
        // So `identity; q = 0` refuses nothing.
        assert!(aim(&["vcdiff, identity; q = 0"]).identity_acceptable());
    }

    #[test]
    fn a_token_listed_twice_counts_as_first_listed() {
        let a = aim(&["gzip;q=0, vcdiff, GZIP"]);
        assert!(!a.accepts("gzip"));
        assert_eq!(a.acceptable().map(|m| m.name()).collect::<Vec<_>>(), ["vcdiff"]);
        let r = aim(&["vcdiff;q=0, vcdiff, range"]);
        assert!(!r.accepts("vcdiff") && r.position("vcdiff").is_none());
    }

    #[test]
    fn invalid_q_values_drop_the_element() {
        let a = aim(&["a;q=2, b;q=1.5, c;q=0.1234, d;q=, e;q=abc, ok"]);
        assert_eq!(a.items().iter().map(|m| m.name()).collect::<Vec<_>>(), ["ok"]);
    }

    #[test]
    fn tokens_are_case_insensitive() {
        let a = aim(&["VCDiff"]);
        assert!(a.accepts("vcdiff"));
        assert_eq!(a.position("VCDIFF"), Some(0));
    }

    #[test]
    fn several_lines_and_whitespace() {
        let a = aim(&[" vcdiff ; q=0.8 ", "gzip\t"]);
        assert_eq!(a.acceptable().map(|m| m.name()).collect::<Vec<_>>(), ["vcdiff", "gzip"]);
        assert_eq!(a.quality("vcdiff"), Some(800));
    }

    #[test]
    fn refusal_is_not_a_substring_match() {
        // "vcdiff" inside "vcdiff;q=0" must not count as acceptance.
        let a = aim(&["vcdiff;q=0"]);
        assert!(!a.accepts("vcdiff"));
        assert!(a.identity_acceptable());
    }

    #[test]
    fn identity_is_refused_only_explicitly() {
        assert!(!aim(&["vcdiff, identity;q=0"]).identity_acceptable());
        assert!(aim(&["vcdiff, *;q=0"]).identity_acceptable());
        assert!(aim(&["vcdiff, identity;q=0.1"]).identity_acceptable());
    }

    #[test]
    fn other_params_and_quoted_values_are_skipped() {
        let a = aim(&["feed;since=\"a;b,c\";q=0.5, vcdiff;x=y"]);
        assert_eq!(
            a.items().iter().map(|m| (m.name(), m.quality())).collect::<Vec<_>>(),
            [("feed", 500), ("vcdiff", 1000)]
        );
    }

    #[test]
    fn garbage_is_ignored() {
        let a = aim(&["\"quoted\", ;q=1, vcdiff junk, =x, gzip"]);
        assert_eq!(a.items().iter().map(|m| m.name()).collect::<Vec<_>>(), ["gzip"]);
    }
}
