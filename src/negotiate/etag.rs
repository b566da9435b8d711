//! Entity tags (RFC 9110 §8.8.3) and `If-None-Match` (§13.1.2).

use super::list::{ListLimits, Quoting, for_each_element};

/// An entity tag as it appears on the wire: `"opaque"` (strong) or `W/"opaque"` (weak).
///
/// ```
/// use tower_delta::negotiate::EntityTag;
///
/// let strong = EntityTag::parse(b"\"abc\"").unwrap();
/// let weak = EntityTag::parse(b"W/\"abc\"").unwrap();
/// assert!(weak.is_weak() && !strong.is_weak());
/// assert!(strong.weak_eq(&weak));
/// assert!(!strong.strong_eq(&weak));
/// assert!(EntityTag::parse(b"abc").is_none()); // unquoted: not an entity tag
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct EntityTag<'a> {
    weak: bool,
    opaque: &'a [u8],
}

impl<'a> EntityTag<'a> {
    /// Parses one entity tag; `None` unless the whole input is one (§8.8.3: `etagc` is
    /// `%x21 / %x23-7E / obs-text`).
    pub fn parse(input: &'a [u8]) -> Option<EntityTag<'a>> {
        let (weak, rest) = match input {
            [b'W', b'/', rest @ ..] => (true, rest),
            _ => (false, input),
        };
        match rest {
            [b'"', opaque @ .., b'"']
                if opaque.iter().all(|&c| c == 0x21 || (0x23..=0x7E).contains(&c) || c >= 0x80) =>
            {
                Some(EntityTag { weak, opaque })
            }
            _ => None,
        }
    }

    /// A strong tag with the given opaque bytes (which must be valid `etagc`).
    pub fn strong(opaque: &'a [u8]) -> EntityTag<'a> {
        EntityTag { weak: false, opaque }
    }

    /// Whether the tag is weak (`W/` prefix).
    pub fn is_weak(&self) -> bool {
        self.weak
    }

    /// The opaque part, without quotes.
    pub fn opaque(&self) -> &'a [u8] {
        self.opaque
    }

    /// Strong comparison (§8.8.3.2): both strong and the same opaque bytes.
    pub fn strong_eq(&self, other: &EntityTag<'_>) -> bool {
        !self.weak && !other.weak && self.opaque == other.opaque
    }

    /// Weak comparison (§8.8.3.2): the same opaque bytes, whatever the weakness.
    pub fn weak_eq(&self, other: &EntityTag<'_>) -> bool {
        self.opaque == other.opaque
    }
}

impl std::fmt::Display for EntityTag<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.weak {
            f.write_str("W/")?;
        }
        write!(f, "\"{}\"", String::from_utf8_lossy(self.opaque))
    }
}

/// A parsed `If-None-Match` field.
///
/// ```
/// use tower_delta::negotiate::{EntityTag, IfNoneMatch, ListLimits};
///
/// let any = IfNoneMatch::parse([&b"*"[..]], ListLimits::default());
/// assert!(any.matches(&EntityTag::strong(b"anything")));
///
/// let list = IfNoneMatch::parse([&b"W/\"1\", \"2\""[..], &b"\"3\""[..]], ListLimits::default());
/// assert!(list.matches(&EntityTag::strong(b"1"))); // weak comparison
/// let bases: Vec<_> = list.strong_tags().map(|t| t.opaque()).collect();
/// assert_eq!(bases, [&b"2"[..], &b"3"[..]]); // weak tags never name a delta base
/// ```
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct IfNoneMatch<'a> {
    any: bool,
    tags: Vec<EntityTag<'a>>,
    truncated: bool,
}

impl<'a> IfNoneMatch<'a> {
    /// Parses every field line of the header, in order. Invalid elements are ignored; `*` is
    /// honoured only as the whole field, and a field mixing it with tags (invalid, §13.1.2)
    /// counts as absent.
    pub fn parse(values: impl IntoIterator<Item = &'a [u8]>, limits: ListLimits) -> IfNoneMatch<'a> {
        let mut out = IfNoneMatch::default();
        let mut stars = 0;
        let mut elements = 0;
        out.truncated = for_each_element(values, limits, Quoting::Plain, |e| {
            elements += 1;
            if e == b"*" {
                stars += 1;
            } else if let Some(tag) = EntityTag::parse(e) {
                out.tags.push(tag);
            }
        });
        // Counted only up to the cut: `*, "x"` cut after the `*` must not read as `*`.
        out.any = stars == 1 && elements == 1 && !out.truncated;
        // `*` among tags is no valid field: as if absent (the normal full response).
        if stars > 0 && elements > 1 {
            out.tags.clear();
        }
        out
    }

    /// Whether no usable element was present (the field is then as good as absent).
    pub fn is_empty(&self) -> bool {
        !self.any && self.tags.is_empty()
    }

    /// Whether the field is `*`.
    pub fn is_any(&self) -> bool {
        self.any
    }

    /// The entity tags listed, in order.
    pub fn tags(&self) -> &[EntityTag<'a>] {
        &self.tags
    }

    /// The strong tags, in order: the candidates for a delta base.
    pub fn strong_tags(&self) -> impl Iterator<Item = &EntityTag<'a>> {
        self.tags.iter().filter(|t| !t.is_weak())
    }

    /// Whether the limits cut the list short.
    pub fn truncated(&self) -> bool {
        self.truncated
    }

    /// The §13.1.2 evaluation for a current representation with tag `current`: true (the
    /// condition is false, answer 304 to GET/HEAD) when the field is `*` or lists a tag
    /// that weakly matches.
    pub fn matches(&self, current: &EntityTag<'_>) -> bool {
        self.any || self.tags.iter().any(|t| t.weak_eq(current))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn inm<'a>(values: &[&'a str]) -> IfNoneMatch<'a> {
        IfNoneMatch::parse(values.iter().map(|v| v.as_bytes()), ListLimits::default())
    }

    #[test]
    fn a_star_counts_only_as_the_whole_field() {
        assert!(inm(&["*"]).is_any());
        // Mixed with tags the field is invalid: nothing matches, nothing is a base.
        let mixed = inm(&["*, \"v1\""]);
        assert!(mixed.is_empty() && !mixed.matches(&EntityTag::strong(b"v1")));
        assert!(inm(&["\"v1\"", "*"]).is_empty());
        // Cut after the `*`, the field was not `*` alone.
        let long = format!("*, \"{}\"", "x".repeat(9000));
        let cut = IfNoneMatch::parse([long.as_bytes()], ListLimits::default());
        assert!(cut.truncated() && !cut.is_any());
        let one = IfNoneMatch::parse([&b"*, \"a\""[..]], ListLimits::default().elements(1));
        assert!(!one.is_any());
    }

    #[test]
    fn comma_inside_quotes_is_part_of_the_tag() {
        let i = inm(&["\"a,b\", \"c\""]);
        assert_eq!(i.tags().iter().map(|t| t.opaque()).collect::<Vec<_>>(), [&b"a,b"[..], &b"c"[..]]);
    }

    #[test]
    fn several_field_lines_combine_in_order() {
        let i = inm(&["\"1\"", "W/\"2\", \"3\""]);
        assert_eq!(i.tags().len(), 3);
        assert!(i.tags()[1].is_weak());
    }

    #[test]
    fn weak_tags_match_for_304_but_are_never_bases() {
        let i = inm(&["W/\"v1\""]);
        assert!(i.matches(&EntityTag::strong(b"v1")));
        assert_eq!(i.strong_tags().count(), 0);
    }

    #[test]
    fn invalid_elements_are_ignored() {
        let i = inm(&["unquoted, \"ok\", \"bad\"quote\", W/ \"space\", \"sp ace\""]);
        assert_eq!(i.tags().iter().map(|t| t.opaque()).collect::<Vec<_>>(), [&b"ok"[..]]);
    }

    #[test]
    fn star_only_alone() {
        assert!(inm(&["*"]).is_any());
        assert!(inm(&[" * "]).is_any());
        let mixed = inm(&["*, \"a\""]);
        assert!(!mixed.is_any());
        assert_eq!(mixed.tags().len(), 0);
        assert!(!inm(&["*", "*"]).is_any());
    }

    #[test]
    fn empty_or_garbage_field_is_empty() {
        assert!(inm(&[""]).is_empty());
        assert!(inm(&[" , ,"]).is_empty());
        assert!(inm(&["\u{1}\u{2}"]).is_empty());
    }

    #[test]
    fn hostile_lists_are_capped() {
        let long = "\"x\", ".repeat(10_000);
        let i = IfNoneMatch::parse([long.as_bytes()], ListLimits::default());
        assert!(i.truncated());
        assert!(i.tags().len() <= 64);
    }

    #[test]
    fn backslash_is_an_ordinary_tag_character() {
        // RFC 9110 §8.8.3: entity tags have no escapes, so `"a\"` is a complete tag.
        let i = inm(&["\"a\\\", \"b\""]);
        assert_eq!(i.tags().iter().map(|t| t.opaque()).collect::<Vec<_>>(), [&b"a\\"[..], &b"b"[..]]);
    }

    #[test]
    fn obs_text_is_allowed_in_tags() {
        let t = EntityTag::parse("\"caf\u{e9}\"".as_bytes()).unwrap();
        assert_eq!(t.opaque(), "caf\u{e9}".as_bytes());
    }
}
