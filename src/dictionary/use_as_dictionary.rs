//! The `Use-As-Dictionary` response field (RFC 9842 §2.1) and the `Dictionary-ID` request field
//! (§2.3), built and parsed as Structured Fields (RFC 8941) with the `sfv` crate, so quoting and
//! escaping are never hand-rolled.

use sfv::{
    BareItem, DictSerializer, Dictionary, Item, ItemSerializer, KeyRef, ListEntry, Parser, StringRef, TokenRef, key_ref,
};

use super::error::UseAsDictionaryError;

const MATCH: &KeyRef = key_ref("match");
const MATCH_DEST: &KeyRef = key_ref("match-dest");
const ID: &KeyRef = key_ref("id");
const TYPE: &KeyRef = key_ref("type");

/// Longest `id` / `Dictionary-ID`, in characters (§2.1.3, §2.3).
pub const MAX_ID_LEN: usize = 1024;

/// The format of a dictionary (`type`, §2.1.4).
///
/// ```
/// use tower_delta::dictionary::DictionaryType;
///
/// assert_eq!(DictionaryType::default(), DictionaryType::Raw);
/// assert_eq!(DictionaryType::Other("zstd-dict".into()).as_token(), "zstd-dict");
/// ```
#[derive(Debug, Clone, PartialEq, Eq, Default)]
#[non_exhaustive]
pub enum DictionaryType {
    /// `raw`: the bytes of the response, used as they are. The only type RFC 9842 defines.
    #[default]
    Raw,
    /// Any other token. A client MUST NOT use a dictionary of a type it does not know (§2.1.4),
    /// so a parser keeps it to let the caller refuse it.
    Other(String),
}

impl DictionaryType {
    /// The token as it appears in the field.
    ///
    /// ```
    /// assert_eq!(tower_delta::dictionary::DictionaryType::Raw.as_token(), "raw");
    /// ```
    #[must_use]
    pub fn as_token(&self) -> &str {
        match self {
            Self::Raw => "raw",
            Self::Other(token) => token,
        }
    }
}

/// A `Use-As-Dictionary` value: tells the client to keep this response as a dictionary for the
/// URLs `match` covers.
///
/// A builder for servers and a parsed value for clients. Only `match` is required; members
/// left at their defaults (`match-dest` empty, `id` empty, `type` raw) are not serialised, since
/// §2.1 gives those defaults to absent members.
///
/// Default, only the pattern:
///
/// ```
/// use tower_delta::dictionary::UseAsDictionary;
///
/// let value = UseAsDictionary::new("/models/bunny/lod/*").to_header_value()?;
/// assert_eq!(value, r#"match="/models/bunny/lod/*""#);
/// # Ok::<_, tower_delta::dictionary::UseAsDictionaryError>(())
/// ```
///
/// Customised, every member:
///
/// ```
/// use tower_delta::dictionary::{DictionaryType, UseAsDictionary};
///
/// let value = UseAsDictionary::new("/app/*.js")
///     .with_match_dest(["script", "worker"])
///     .with_id("app \"v2\"")
///     .with_type(DictionaryType::Raw)
///     .to_header_value()?;
/// assert_eq!(value, r#"match="/app/*.js", match-dest=("script" "worker"), id="app \"v2\"""#);
///
/// let parsed = UseAsDictionary::parse(value.as_bytes())?;
/// assert_eq!(parsed.pattern(), "/app/*.js");
/// assert_eq!(parsed.match_dest(), ["script", "worker"]);
/// assert_eq!(parsed.id(), "app \"v2\"");
/// # Ok::<_, tower_delta::dictionary::UseAsDictionaryError>(())
/// ```
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UseAsDictionary {
    pattern: String,
    match_dest: Vec<String>,
    id: String,
    dictionary_type: DictionaryType,
}

impl UseAsDictionary {
    /// A value with the `match` URL pattern (§2.1.1) and every other member at its default.
    ///
    /// ```
    /// use tower_delta::dictionary::{DictionaryType, UseAsDictionary};
    ///
    /// let value = UseAsDictionary::new("/d/*");
    /// assert!(value.match_dest().is_empty());
    /// assert_eq!(value.id(), "");
    /// assert_eq!(value.dictionary_type(), &DictionaryType::Raw);
    /// ```
    #[must_use]
    pub fn new(pattern: impl Into<String>) -> Self {
        Self {
            pattern: pattern.into(),
            match_dest: Vec::new(),
            id: String::new(),
            dictionary_type: DictionaryType::Raw,
        }
    }

    /// Restricts the dictionary to requests of these Fetch destinations (`match-dest`, §2.1.2).
    /// An empty list, the default, matches every destination.
    ///
    /// ```
    /// use tower_delta::dictionary::UseAsDictionary;
    ///
    /// let value = UseAsDictionary::new("/d/*").with_match_dest(["document"]);
    /// assert_eq!(value.match_dest(), ["document"]);
    /// ```
    #[must_use]
    pub fn with_match_dest<S: Into<String>>(mut self, destinations: impl IntoIterator<Item = S>) -> Self {
        self.match_dest = destinations.into_iter().map(Into::into).collect();
        self
    }

    /// Sets the `id` the client echoes in `Dictionary-ID` (§2.1.3); at most 1024 characters.
    /// Opaque to the client, and never a substitute for the hash (§2.1.3: servers MUST NOT rely
    /// on it).
    ///
    /// ```
    /// use tower_delta::dictionary::UseAsDictionary;
    ///
    /// assert_eq!(UseAsDictionary::new("/d/*").with_id("lod-v1").id(), "lod-v1");
    /// ```
    #[must_use]
    pub fn with_id(mut self, id: impl Into<String>) -> Self {
        self.id = id.into();
        self
    }

    /// Sets the dictionary `type` (§2.1.4); the default is [`DictionaryType::Raw`].
    ///
    /// ```
    /// use tower_delta::dictionary::{DictionaryType, UseAsDictionary};
    ///
    /// let value = UseAsDictionary::new("/d/*").with_type(DictionaryType::Other("future".into()));
    /// assert_eq!(value.to_header_value()?, r#"match="/d/*", type=future"#);
    /// # Ok::<_, tower_delta::dictionary::UseAsDictionaryError>(())
    /// ```
    #[must_use]
    pub fn with_type(mut self, dictionary_type: DictionaryType) -> Self {
        self.dictionary_type = dictionary_type;
        self
    }

    /// The `match` URL pattern.
    ///
    /// ```
    /// assert_eq!(tower_delta::dictionary::UseAsDictionary::new("/d/*").pattern(), "/d/*");
    /// ```
    #[must_use]
    pub fn pattern(&self) -> &str {
        &self.pattern
    }

    /// The `match-dest` destinations; empty means all.
    ///
    /// ```
    /// assert!(tower_delta::dictionary::UseAsDictionary::new("/d/*").match_dest().is_empty());
    /// ```
    #[must_use]
    pub fn match_dest(&self) -> &[String] {
        &self.match_dest
    }

    /// The `id`; empty when none was given.
    ///
    /// ```
    /// assert_eq!(tower_delta::dictionary::UseAsDictionary::new("/d/*").with_id("x").id(), "x");
    /// ```
    #[must_use]
    pub fn id(&self) -> &str {
        &self.id
    }

    /// The dictionary `type`.
    ///
    /// ```
    /// use tower_delta::dictionary::{DictionaryType, UseAsDictionary};
    ///
    /// assert_eq!(UseAsDictionary::new("/d/*").dictionary_type(), &DictionaryType::Raw);
    /// ```
    #[must_use]
    pub fn dictionary_type(&self) -> &DictionaryType {
        &self.dictionary_type
    }

    /// Serialises the value for the `Use-As-Dictionary` field, checking what §2.1 requires of
    /// each member: strings of printable ASCII, no regular-expression group in `match`, an `id`
    /// of at most 1024 characters, a `type` that is a token.
    ///
    /// ```
    /// use tower_delta::dictionary::{UseAsDictionary, UseAsDictionaryError};
    ///
    /// assert_eq!(UseAsDictionary::new("/d/:id(\\d+)").to_header_value(), Err(UseAsDictionaryError::RegexpGroup));
    /// assert_eq!(UseAsDictionary::new("/dé/*").to_header_value(), Err(UseAsDictionaryError::InvalidString));
    /// ```
    pub fn to_header_value(&self) -> Result<String, UseAsDictionaryError> {
        if has_regexp_group(&self.pattern) {
            return Err(UseAsDictionaryError::RegexpGroup);
        }
        check_id_len(&self.id)?;
        let mut ser = DictSerializer::new();
        let _ = ser.bare_item(MATCH, sf_string(&self.pattern)?);
        if !self.match_dest.is_empty() {
            // Checked before the inner list is opened: its serialiser writes as it goes.
            let destinations = self.match_dest.iter().map(|d| sf_string(d)).collect::<Result<Vec<_>, _>>()?;
            let mut list = ser.inner_list(MATCH_DEST);
            for destination in destinations {
                let _ = list.bare_item(destination);
            }
            let _ = list.finish();
        }
        if !self.id.is_empty() {
            let _ = ser.bare_item(ID, sf_string(&self.id)?);
        }
        if self.dictionary_type != DictionaryType::Raw {
            let token =
                TokenRef::from_str(self.dictionary_type.as_token()).map_err(|_| UseAsDictionaryError::InvalidToken)?;
            let _ = ser.bare_item(TYPE, token);
        }
        ser.finish().ok_or(UseAsDictionaryError::MissingMatch)
    }

    /// Parses a `Use-As-Dictionary` field value (one line, or all lines joined with `, `).
    ///
    /// Unknown members and all parameters are ignored, as RFC 8941 asks; a missing `match`, a
    /// member of the wrong type, a `match` with a regular-expression group (§2.1.1: such a
    /// dictionary MUST NOT be used) or an `id` over 1024 characters make the value invalid. A
    /// `type` other than `raw` parses as [`DictionaryType::Other`]: refusing it is the caller's
    /// decision (§2.1.4).
    ///
    /// ```
    /// use tower_delta::dictionary::{UseAsDictionary, UseAsDictionaryError};
    ///
    /// let value = UseAsDictionary::parse(br#"match="/m/*", match-dest=("document"), id="v1", type=raw"#)?;
    /// assert_eq!(value, UseAsDictionary::new("/m/*").with_match_dest(["document"]).with_id("v1"));
    /// assert_eq!(UseAsDictionary::parse(b"id=\"v1\""), Err(UseAsDictionaryError::MissingMatch));
    /// # Ok::<_, UseAsDictionaryError>(())
    /// ```
    pub fn parse(value: &[u8]) -> Result<Self, UseAsDictionaryError> {
        let dict: Dictionary = Parser::new(value).parse_dictionary().map_err(|_| UseAsDictionaryError::Syntax)?;
        let pattern = match dict.get(MATCH) {
            None => return Err(UseAsDictionaryError::MissingMatch),
            Some(entry) => item_string(entry).ok_or(UseAsDictionaryError::WrongType("match"))?,
        };
        if has_regexp_group(&pattern) {
            return Err(UseAsDictionaryError::RegexpGroup);
        }
        let match_dest = match dict.get(MATCH_DEST) {
            None => Vec::new(),
            Some(ListEntry::InnerList(list)) => list
                .items
                .iter()
                .map(|item| bare_string(&item.bare_item))
                .collect::<Option<_>>()
                .ok_or(UseAsDictionaryError::WrongType("match-dest"))?,
            Some(ListEntry::Item(_)) => return Err(UseAsDictionaryError::WrongType("match-dest")),
        };
        let id = match dict.get(ID) {
            None => String::new(),
            Some(entry) => item_string(entry).ok_or(UseAsDictionaryError::WrongType("id"))?,
        };
        check_id_len(&id)?;
        let dictionary_type = match dict.get(TYPE) {
            None => DictionaryType::Raw,
            Some(ListEntry::Item(Item { bare_item: BareItem::Token(token), .. })) => match token.as_str() {
                "raw" => DictionaryType::Raw,
                other => DictionaryType::Other(other.to_owned()),
            },
            Some(_) => return Err(UseAsDictionaryError::WrongType("type")),
        };
        Ok(Self { pattern, match_dest, id, dictionary_type })
    }
}

/// Serialises an id for the `Dictionary-ID` request field (§2.3), which a client sends with
/// `Available-Dictionary` when the dictionary had an `id`.
///
/// ```
/// use tower_delta::dictionary::dictionary_id_header_value;
///
/// assert_eq!(dictionary_id_header_value("lod \"1\"")?, r#""lod \"1\"""#);
/// # Ok::<_, tower_delta::dictionary::UseAsDictionaryError>(())
/// ```
pub fn dictionary_id_header_value(id: &str) -> Result<String, UseAsDictionaryError> {
    check_id_len(id)?;
    Ok(ItemSerializer::new().bare_item(sf_string(id)?).finish())
}

/// Parses a `Dictionary-ID` field value (§2.3): an SF String of at most 1024 characters.
/// Parameters are ignored.
///
/// The id only says which dictionary the client *thinks* it holds: a server MUST check
/// `Available-Dictionary`'s hash before using any dictionary (§2.1.3).
///
/// ```
/// use tower_delta::dictionary::{UseAsDictionaryError, parse_dictionary_id};
///
/// assert_eq!(parse_dictionary_id(br#""lod-v1""#)?, "lod-v1");
/// assert_eq!(parse_dictionary_id(b"lod-v1"), Err(UseAsDictionaryError::WrongType("Dictionary-ID")));
/// # Ok::<_, UseAsDictionaryError>(())
/// ```
pub fn parse_dictionary_id(value: &[u8]) -> Result<String, UseAsDictionaryError> {
    let item: Item = Parser::new(value).parse_item().map_err(|_| UseAsDictionaryError::Syntax)?;
    let id = bare_string(&item.bare_item).ok_or(UseAsDictionaryError::WrongType("Dictionary-ID"))?;
    check_id_len(&id)?;
    Ok(id)
}

/// Whether a URL Pattern has a regular-expression group: an unescaped `(` (the URL Pattern
/// tokenizer's regexp token, alone or after a `:name`). Wildcards (`*`), named groups without a
/// regexp (`:name`) and non-capturing `{...}` groups are allowed by §2.1.1.
fn has_regexp_group(pattern: &str) -> bool {
    let mut escaped = false;
    for c in pattern.chars() {
        match c {
            _ if escaped => escaped = false,
            '\\' => escaped = true,
            '(' => return true,
            _ => {}
        }
    }
    false
}

fn check_id_len(id: &str) -> Result<(), UseAsDictionaryError> {
    // SF Strings are ASCII, so bytes are characters; counting chars keeps the message right for
    // a non-ASCII id, which fails later as an invalid string anyway.
    let len = id.chars().count();
    if len > MAX_ID_LEN { Err(UseAsDictionaryError::IdTooLong(len)) } else { Ok(()) }
}

fn sf_string(s: &str) -> Result<&StringRef, UseAsDictionaryError> {
    StringRef::from_str(s).map_err(|_| UseAsDictionaryError::InvalidString)
}

fn item_string(entry: &ListEntry) -> Option<String> {
    match entry {
        ListEntry::Item(item) => bare_string(&item.bare_item),
        ListEntry::InnerList(_) => None,
    }
}

fn bare_string(item: &BareItem) -> Option<String> {
    item.as_string().map(|s| s.as_str().to_owned())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_regexp_group_is_an_unescaped_parenthesis() {
        assert!(has_regexp_group("/d/(\\d+)"));
        assert!(has_regexp_group("/d/:id(\\d+)"));
        assert!(has_regexp_group("{/a(b)}"));
        assert!(!has_regexp_group("/d/*"));
        assert!(!has_regexp_group("/d/:id/*.js"));
        assert!(!has_regexp_group("/d{/old}?/*"));
        assert!(!has_regexp_group("/d/\\(literal\\)"));
        assert!(has_regexp_group("/d/\\\\(x)"), "an escaped backslash does not escape the parenthesis");
    }

    #[test]
    fn serialisation_quotes_and_escapes_with_sfv() {
        let value = UseAsDictionary::new(r#"/a"b\c/*"#).with_id("x").to_header_value();
        assert_eq!(value.as_deref(), Ok(r#"match="/a\"b\\c/*", id="x""#));
        let round = UseAsDictionary::parse(value.unwrap_or_default().as_bytes());
        assert_eq!(round.as_ref().map(UseAsDictionary::pattern), Ok(r#"/a"b\c/*"#));
    }

    #[test]
    fn defaults_are_not_serialised_and_parse_back_as_defaults() {
        let built = UseAsDictionary::new("/m/*");
        assert_eq!(built.to_header_value().as_deref(), Ok(r#"match="/m/*""#));
        let parsed = UseAsDictionary::parse(br#"match="/m/*", match-dest=(), id="", type=raw"#);
        assert_eq!(parsed, Ok(built));
    }

    #[test]
    fn empty_match_dest_in_the_builder_is_left_out() {
        let empty: [&str; 0] = [];
        assert_eq!(
            UseAsDictionary::new("/m/*").with_match_dest(empty).to_header_value().as_deref(),
            Ok(r#"match="/m/*""#)
        );
    }

    #[test]
    fn invalid_members_are_rejected_when_building() {
        let long = "x".repeat(MAX_ID_LEN + 1);
        assert_eq!(
            UseAsDictionary::new("/m/*").with_id(long).to_header_value(),
            Err(UseAsDictionaryError::IdTooLong(1025))
        );
        assert!(UseAsDictionary::new("/m/*").with_id("x".repeat(MAX_ID_LEN)).to_header_value().is_ok());
        assert_eq!(
            UseAsDictionary::new("/m/*").with_match_dest(["scr\u{0}ipt"]).to_header_value(),
            Err(UseAsDictionaryError::InvalidString)
        );
        assert_eq!(
            UseAsDictionary::new("/m/*").with_id("tab\there").to_header_value(),
            Err(UseAsDictionaryError::InvalidString)
        );
        assert_eq!(
            UseAsDictionary::new("/m/*").with_type(DictionaryType::Other("no spaces".into())).to_header_value(),
            Err(UseAsDictionaryError::InvalidToken)
        );
    }

    #[test]
    fn parse_requires_a_string_match() {
        assert_eq!(UseAsDictionary::parse(b""), Err(UseAsDictionaryError::MissingMatch));
        assert_eq!(UseAsDictionary::parse(b"id=\"x\""), Err(UseAsDictionaryError::MissingMatch));
        assert_eq!(UseAsDictionary::parse(b"match=m"), Err(UseAsDictionaryError::WrongType("match")));
        assert_eq!(UseAsDictionary::parse(b"match"), Err(UseAsDictionaryError::WrongType("match")));
        assert_eq!(UseAsDictionary::parse(br#"match=("/a")"#), Err(UseAsDictionaryError::WrongType("match")));
        assert_eq!(UseAsDictionary::parse(br#"match="/(a|b)/*""#), Err(UseAsDictionaryError::RegexpGroup));
    }

    #[test]
    fn parse_checks_member_types() {
        assert_eq!(
            UseAsDictionary::parse(br#"match="/a", match-dest="document""#),
            Err(UseAsDictionaryError::WrongType("match-dest"))
        );
        assert_eq!(
            UseAsDictionary::parse(br#"match="/a", match-dest=(document)"#),
            Err(UseAsDictionaryError::WrongType("match-dest"))
        );
        assert_eq!(UseAsDictionary::parse(br#"match="/a", id=v1"#), Err(UseAsDictionaryError::WrongType("id")));
        assert_eq!(UseAsDictionary::parse(br#"match="/a", type="raw""#), Err(UseAsDictionaryError::WrongType("type")));
        let long = format!(r#"match="/a", id="{}""#, "x".repeat(MAX_ID_LEN + 1));
        assert_eq!(UseAsDictionary::parse(long.as_bytes()), Err(UseAsDictionaryError::IdTooLong(1025)));
    }

    #[test]
    fn parse_ignores_unknown_members_and_parameters() {
        let parsed = UseAsDictionary::parse(br#"match="/a";p=1, future=?1, match-dest=("script";q);r, id="i";s"#);
        assert_eq!(parsed, Ok(UseAsDictionary::new("/a").with_match_dest(["script"]).with_id("i")));
    }

    #[test]
    fn parse_keeps_unknown_types_for_the_caller_to_refuse() {
        let parsed = UseAsDictionary::parse(br#"match="/a", type=zstd-dict"#);
        assert_eq!(parsed.map(|v| v.dictionary_type().clone()), Ok(DictionaryType::Other("zstd-dict".into())));
    }

    #[test]
    fn parse_rejects_bad_syntax() {
        assert_eq!(UseAsDictionary::parse(br#"match="/a"#), Err(UseAsDictionaryError::Syntax));
        assert_eq!(UseAsDictionary::parse("match=\"/é\"".as_bytes()), Err(UseAsDictionaryError::Syntax));
        assert_eq!(UseAsDictionary::parse(br#"match="/a",,id="x""#), Err(UseAsDictionaryError::Syntax));
        assert_eq!(UseAsDictionary::parse(br#"Match="/a""#), Err(UseAsDictionaryError::Syntax));
    }

    #[test]
    fn later_duplicate_members_win() {
        // RFC 8941 §4.2.2: a repeated dictionary key overwrites the earlier value.
        let parsed = UseAsDictionary::parse(br#"match="/old", match="/new""#);
        assert_eq!(parsed.as_ref().map(UseAsDictionary::pattern), Ok("/new"));
    }

    #[test]
    fn dictionary_id_round_trips_and_is_bounded() {
        let value = dictionary_id_header_value("a \\ \"b\"");
        assert_eq!(value.as_deref(), Ok(r#""a \\ \"b\"""#));
        assert_eq!(parse_dictionary_id(value.unwrap_or_default().as_bytes()).as_deref(), Ok("a \\ \"b\""));
        assert_eq!(parse_dictionary_id(br#""x";p=1"#).as_deref(), Ok("x"));
        let long = format!("\"{}\"", "x".repeat(MAX_ID_LEN + 1));
        assert_eq!(parse_dictionary_id(long.as_bytes()), Err(UseAsDictionaryError::IdTooLong(1025)));
        let max = format!("\"{}\"", "x".repeat(MAX_ID_LEN));
        assert_eq!(parse_dictionary_id(max.as_bytes()).map(|s| s.len()), Ok(MAX_ID_LEN));
        assert_eq!(parse_dictionary_id("\"é\"".as_bytes()), Err(UseAsDictionaryError::Syntax));
        assert_eq!(parse_dictionary_id(br#""a", "b""#), Err(UseAsDictionaryError::Syntax));
        assert_eq!(dictionary_id_header_value("é"), Err(UseAsDictionaryError::InvalidString));
    }
}
