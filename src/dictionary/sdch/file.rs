//! The SDCH dictionary file (SDCH rules 6–8, 15): a header block of `Name: value` lines, an
//! empty line, then the payload the VCDIFF deltas are taken against.

use super::error::SdchDictionaryError;
use super::id::SdchId;
use sha2::{Digest, Sha256};
use std::sync::Arc;

/// Chromium's size limit for one dictionary on desktop (rule 15; 500,000 on Android and iOS).
///
/// ```
/// assert_eq!(tower_delta::dictionary::sdch::DEFAULT_MAX_DICTIONARY_SIZE, 1_000_000);
/// ```
pub const DEFAULT_MAX_DICTIONARY_SIZE: usize = 1_000_000;

/// How long Chromium kept a dictionary without `Max-Age`: 30 days, in seconds.
///
/// ```
/// assert_eq!(tower_delta::dictionary::sdch::DEFAULT_MAX_AGE, 30 * 24 * 3600);
/// ```
pub const DEFAULT_MAX_AGE: u64 = 30 * 24 * 3600;

/// Caps applied when a dictionary file is read (or written by the builder).
///
/// ```
/// use tower_delta::dictionary::sdch::SdchLimits;
///
/// let default = SdchLimits::default();
/// assert_eq!((default.max_size(), default.max_header_lines()), (1_000_000, 64));
///
/// // Android and iOS Chromium took at most 500,000 bytes.
/// let mobile = SdchLimits::default().size(500_000).header_lines(16);
/// assert_eq!(mobile.max_size(), 500_000);
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SdchLimits {
    max_size: usize,
    max_header_lines: usize,
}

impl Default for SdchLimits {
    fn default() -> Self {
        SdchLimits { max_size: DEFAULT_MAX_DICTIONARY_SIZE, max_header_lines: 64 }
    }
}

impl SdchLimits {
    /// Largest whole file accepted, headers included, in bytes (default 1,000,000).
    pub fn size(mut self, bytes: usize) -> Self {
        self.max_size = bytes;
        self
    }

    /// Most lines accepted in the header block (default 64).
    pub fn header_lines(mut self, lines: usize) -> Self {
        self.max_header_lines = lines;
        self
    }

    /// The size cap.
    pub fn max_size(&self) -> usize {
        self.max_size
    }

    /// The header line cap.
    pub fn max_header_lines(&self) -> usize {
        self.max_header_lines
    }
}

/// An SDCH dictionary: the file as served, its attributes, and its two ids.
///
/// Cheap to clone (the file is shared). The ids are computed once, when the file is read:
/// SHA-256 over the *whole* file (headers, empty line and payload); the client id is the
/// URL-safe base64 of bytes 0–5, the server id of bytes 6–11 (rule 8). Deltas are taken
/// against the [`payload`](Self::payload) only (rule 6).
///
/// ```
/// use tower_delta::dictionary::sdch::SdchDictionary;
///
/// // The test vector of spec-checklists §1.3.
/// let file = b"Domain: example.com\nPath: /m\nFormat-Version: 1.0\nMax-Age: 86400\n\nThis is a test dictionary.\n";
/// let dict = SdchDictionary::parse(&file[..])?;
/// assert_eq!(dict.file().len(), 92);
/// assert_eq!(dict.client_id().as_str(), "rrLo7br-");
/// assert_eq!(dict.server_id().as_str(), "8xlXpJlY");
/// assert_eq!(dict.payload(), b"This is a test dictionary.\n");
/// assert_eq!((dict.domain(), dict.path(), dict.max_age()), ("example.com", Some("/m"), Some(86400)));
///
/// // The builder writes the same file.
/// let built = SdchDictionary::builder("example.com")
///     .path("/m")
///     .max_age(86400)
///     .payload(&b"This is a test dictionary.\n"[..])
///     .build()?;
/// assert_eq!(built.file(), &file[..]);
/// # Ok::<_, tower_delta::dictionary::sdch::SdchDictionaryError>(())
/// ```
#[derive(Clone, PartialEq, Eq)]
pub struct SdchDictionary {
    inner: Arc<Inner>,
}

#[derive(PartialEq, Eq)]
struct Inner {
    file: Vec<u8>,
    payload_start: usize,
    domain: String,
    path: Option<String>,
    max_age: Option<u64>,
    ports: Vec<u16>,
    client_id: SdchId,
    server_id: SdchId,
}

impl std::fmt::Debug for SdchDictionary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let i = &self.inner;
        f.debug_struct("SdchDictionary")
            .field("domain", &i.domain)
            .field("path", &i.path)
            .field("max_age", &i.max_age)
            .field("ports", &i.ports)
            .field("client_id", &i.client_id)
            .field("server_id", &i.server_id)
            .field("payload_len", &self.payload().len())
            .finish()
    }
}

impl SdchDictionary {
    /// Reads a dictionary file with the default [`SdchLimits`].
    ///
    /// Attribute names are case-insensitive and whitespace after the colon is skipped; lines
    /// end in LF; the first empty line ends the header block. `Domain` is required, `Path`,
    /// `Format-Version` (only `1.0`) and `Max-Age` (seconds) are optional and appear at most
    /// once, `Port` may appear on several lines (one port each, as Chromium reads it; a
    /// comma list is refused). Other attributes are ignored.
    ///
    /// Stricter than Chromium where Chromium would store a dictionary no request can ever
    /// use (a value with a trailing space or a CR, a relative `Path`) or silently stop
    /// reading headers (a line without a colon): such files are refused, so a server finds
    /// out when it loads them.
    ///
    /// ```
    /// use tower_delta::dictionary::sdch::SdchDictionary;
    ///
    /// let dict = SdchDictionary::parse(&b"DOMAIN:\t.example.com\nport: 8080\nPort: 8443\nX-Other: ignored\n\npayload"[..])?;
    /// assert_eq!(dict.domain(), ".example.com");
    /// assert_eq!(dict.ports(), [8080, 8443]);
    /// assert_eq!(dict.path(), None);
    /// # Ok::<_, tower_delta::dictionary::sdch::SdchDictionaryError>(())
    /// ```
    pub fn parse(file: impl Into<Vec<u8>>) -> Result<SdchDictionary, SdchDictionaryError> {
        Self::parse_with_limits(file, SdchLimits::default())
    }

    /// Reads a dictionary file under explicit limits.
    ///
    /// ```
    /// use tower_delta::dictionary::sdch::{SdchDictionary, SdchDictionaryError, SdchLimits};
    ///
    /// let file = [&b"Domain: example.com\n\n"[..], &[b'x'; 600_000]].concat();
    /// assert!(SdchDictionary::parse(file.clone()).is_ok());
    /// let mobile = SdchLimits::default().size(500_000);
    /// assert!(matches!(SdchDictionary::parse_with_limits(file, mobile), Err(SdchDictionaryError::TooLarge { .. })));
    /// ```
    pub fn parse_with_limits(
        file: impl Into<Vec<u8>>,
        limits: SdchLimits,
    ) -> Result<SdchDictionary, SdchDictionaryError> {
        let file = file.into();
        if file.len() > limits.max_size {
            return Err(SdchDictionaryError::TooLarge { size: file.len(), limit: limits.max_size });
        }
        // The header block ends at the first empty line: at once if the file starts with
        // LF, else at the first LF LF (Chromium: `find("\n\n")`).
        let (header, payload_start) = if file.first() == Some(&b'\n') {
            (&file[..0], 1)
        } else {
            let end = file.windows(2).position(|w| w == b"\n\n").ok_or(SdchDictionaryError::NoHeaderEnd)?;
            (&file[..end], end + 2)
        };
        let attributes = read_header(header, limits.max_header_lines)?;
        let domain = attributes.domain.ok_or(SdchDictionaryError::MissingDomain)?;
        check_domain(&domain)?;
        if attributes.path.as_ref().is_some_and(|p| !p.starts_with('/')) {
            return Err(SdchDictionaryError::InvalidPath);
        }
        let digest: [u8; 32] = Sha256::digest(&file).into();
        let (mut client, mut server) = ([0u8; 6], [0u8; 6]);
        client.copy_from_slice(&digest[..6]);
        server.copy_from_slice(&digest[6..12]);
        Ok(SdchDictionary {
            inner: Arc::new(Inner {
                payload_start,
                domain,
                path: attributes.path,
                max_age: attributes.max_age,
                ports: attributes.ports,
                client_id: SdchId::encode(&client),
                server_id: SdchId::encode(&server),
                file,
            }),
        })
    }

    /// Starts a dictionary file for `domain`.
    ///
    /// ```
    /// use tower_delta::dictionary::sdch::SdchDictionary;
    ///
    /// let dict = SdchDictionary::builder("example.com")
    ///     .path("/m")
    ///     .max_age(86400)
    ///     .port(8080)
    ///     .port(8443)
    ///     .payload(&b"<html><head><title>"[..])
    ///     .build()?;
    /// assert!(dict.file().starts_with(b"Domain: example.com\nPath: /m\nFormat-Version: 1.0\nMax-Age: 86400\nPort: 8080\nPort: 8443\n\n"));
    /// assert_eq!(dict.payload(), b"<html><head><title>");
    /// # Ok::<_, tower_delta::dictionary::sdch::SdchDictionaryError>(())
    /// ```
    pub fn builder(domain: impl Into<String>) -> SdchDictionaryBuilder {
        SdchDictionaryBuilder {
            domain: domain.into(),
            path: None,
            max_age: None,
            ports: Vec::new(),
            payload: Vec::new(),
            limits: SdchLimits::default(),
        }
    }

    /// The whole file, as served to clients and as hashed for the ids.
    pub fn file(&self) -> &[u8] {
        &self.inner.file
    }

    /// The payload: the bytes after the empty line, the VCDIFF source of every SDCH body.
    pub fn payload(&self) -> &[u8] {
        &self.inner.file[self.inner.payload_start..]
    }

    /// The `Domain` attribute, as written.
    pub fn domain(&self) -> &str {
        &self.inner.domain
    }

    /// The `Path` attribute; `None` scopes the dictionary to every path of the domain.
    pub fn path(&self) -> Option<&str> {
        self.inner.path.as_deref()
    }

    /// The `Max-Age` attribute in seconds; clients assume [`DEFAULT_MAX_AGE`] without it.
    pub fn max_age(&self) -> Option<u64> {
        self.inner.max_age
    }

    /// The `Port` attributes, in order, each once; empty means any port.
    pub fn ports(&self) -> &[u16] {
        &self.inner.ports
    }

    /// The client id, which clients list in `Avail-Dictionary`.
    pub fn client_id(&self) -> SdchId {
        self.inner.client_id
    }

    /// The server id, which starts every body encoded with this dictionary.
    pub fn server_id(&self) -> SdchId {
        self.inner.server_id
    }
}

/// Writes an SDCH dictionary file; made by [`SdchDictionary::builder`].
///
/// The file holds `Domain`, `Path` (if set), `Format-Version: 1.0`, `Max-Age` (if set) and
/// one `Port` line per port, in that order, then an empty line and the payload. `build`
/// reads the file back with the same rules as [`SdchDictionary::parse`], so a builder
/// never makes a file a parser would refuse.
///
/// ```
/// use tower_delta::dictionary::sdch::{SdchDictionary, SdchDictionaryError, SdchLimits};
///
/// // A Domain that is a top-level domain is refused, as clients would refuse it.
/// assert_eq!(SdchDictionary::builder("com").build().unwrap_err(), SdchDictionaryError::TopLevelDomain);
/// // Header injection is impossible: values with control characters are refused.
/// let err = SdchDictionary::builder("example.com").path("/m\n\nPath: /").build().unwrap_err();
/// assert_eq!(err, SdchDictionaryError::InvalidValue { line: 2 });
///
/// let big = SdchDictionary::builder("example.com")
///     .payload(vec![b'x'; 2_000_000])
///     .limits(SdchLimits::default().size(4_000_000))
///     .build()?;
/// assert_eq!(big.payload().len(), 2_000_000);
/// # Ok::<_, SdchDictionaryError>(())
/// ```
#[derive(Debug, Clone)]
pub struct SdchDictionaryBuilder {
    domain: String,
    path: Option<String>,
    max_age: Option<u64>,
    ports: Vec<u16>,
    payload: Vec<u8>,
    limits: SdchLimits,
}

impl SdchDictionaryBuilder {
    /// Scopes the dictionary to requests whose path path-matches `path` (rule 12).
    pub fn path(mut self, path: impl Into<String>) -> Self {
        self.path = Some(path.into());
        self
    }

    /// How long clients may keep the dictionary, in seconds.
    pub fn max_age(mut self, seconds: u64) -> Self {
        self.max_age = Some(seconds);
        self
    }

    /// Adds a port the dictionary may be fetched from and used on (repeatable).
    pub fn port(mut self, port: u16) -> Self {
        self.ports.push(port);
        self
    }

    /// The payload: the text that responses will be encoded against.
    pub fn payload(mut self, payload: impl Into<Vec<u8>>) -> Self {
        self.payload = payload.into();
        self
    }

    /// Limits the file is checked against (default [`SdchLimits::default`]).
    pub fn limits(mut self, limits: SdchLimits) -> Self {
        self.limits = limits;
        self
    }

    /// Writes the file and reads it back.
    pub fn build(self) -> Result<SdchDictionary, SdchDictionaryError> {
        // Host names compare case-insensitively, but Chromium matches the Domain as written
        // against the lower-cased host.
        let mut lines = vec![format!("Domain: {}", self.domain.to_ascii_lowercase())];
        if let Some(path) = &self.path {
            lines.push(format!("Path: {path}"));
        }
        lines.push("Format-Version: 1.0".to_owned());
        if let Some(max_age) = self.max_age {
            lines.push(format!("Max-Age: {max_age}"));
        }
        lines.extend(self.ports.iter().map(|p| format!("Port: {p}")));
        let mut file = Vec::with_capacity(lines.iter().map(|l| l.len() + 1).sum::<usize>() + 1 + self.payload.len());
        for (i, line) in lines.iter().enumerate() {
            // A value with a line break would end its line (or the whole header block)
            // early, and the parser could not tell.
            let value = line.split_once(": ").map_or("", |(_, v)| v);
            if !valid_value(value.as_bytes()) {
                return Err(SdchDictionaryError::InvalidValue { line: i + 1 });
            }
            file.extend_from_slice(line.as_bytes());
            file.push(b'\n');
        }
        file.push(b'\n');
        file.extend_from_slice(&self.payload);
        SdchDictionary::parse_with_limits(file, self.limits)
    }
}

#[derive(Default)]
struct Attributes {
    domain: Option<String>,
    path: Option<String>,
    max_age: Option<u64>,
    ports: Vec<u16>,
}

fn read_header(header: &[u8], max_lines: usize) -> Result<Attributes, SdchDictionaryError> {
    let mut out = Attributes::default();
    let mut format_version = false;
    if header.is_empty() {
        return Ok(out);
    }
    for (i, line) in header.split(|&b| b == b'\n').enumerate() {
        let n = i + 1;
        if n > max_lines {
            return Err(SdchDictionaryError::TooManyHeaderLines { limit: max_lines });
        }
        let colon = line.iter().position(|&b| b == b':').ok_or(SdchDictionaryError::MalformedHeaderLine { line: n })?;
        let (name, value) = (&line[..colon], &line[colon + 1..]);
        if name.is_empty() || !name.iter().all(|&c| is_tchar(c)) {
            return Err(SdchDictionaryError::MalformedHeaderLine { line: n });
        }
        let value = trim_start(value);
        if !valid_value(value) {
            return Err(SdchDictionaryError::InvalidValue { line: n });
        }
        // `valid_value` admits ASCII only.
        let text = std::str::from_utf8(value).map_err(|_| SdchDictionaryError::InvalidValue { line: n })?;
        let name = name.to_ascii_lowercase();
        match name.as_slice() {
            b"domain" => once(&mut out.domain, "Domain", text.to_owned())?,
            b"path" => once(&mut out.path, "Path", text.to_owned())?,
            b"max-age" => {
                let seconds = digits(text).ok_or(SdchDictionaryError::InvalidMaxAge)?;
                once(&mut out.max_age, "Max-Age", seconds)?;
            }
            b"format-version" => {
                if format_version {
                    return Err(SdchDictionaryError::DuplicateAttribute("Format-Version"));
                }
                format_version = true;
                if text != "1.0" {
                    return Err(SdchDictionaryError::UnsupportedFormatVersion);
                }
            }
            b"port" => {
                let port = digits(text).and_then(|p| u16::try_from(p).ok()).ok_or(SdchDictionaryError::InvalidPort)?;
                if !out.ports.contains(&port) {
                    out.ports.push(port);
                }
            }
            _ => {}
        }
    }
    Ok(out)
}

fn once<T>(slot: &mut Option<T>, name: &'static str, value: T) -> Result<(), SdchDictionaryError> {
    if slot.is_some() {
        return Err(SdchDictionaryError::DuplicateAttribute(name));
    }
    *slot = Some(value);
    Ok(())
}

/// A non-negative decimal integer, no sign, no spaces.
fn digits(text: &str) -> Option<u64> {
    if text.is_empty() || !text.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    text.parse().ok()
}

fn trim_start(mut s: &[u8]) -> &[u8] {
    while let [b' ' | b'\t', rest @ ..] = s {
        s = rest;
    }
    s
}

/// Visible ASCII with inner spaces or tabs: not empty, no trailing whitespace.
fn valid_value(value: &[u8]) -> bool {
    let visible = |c: u8| (0x21..=0x7e).contains(&c);
    value.first().is_some_and(|&c| visible(c))
        && value.last().is_some_and(|&c| visible(c))
        && value.iter().all(|&c| visible(c) || c == b' ' || c == b'\t')
}

fn is_tchar(c: u8) -> bool {
    c.is_ascii_alphanumeric() || b"!#$%&'*+-.^_`|~".contains(&c)
}

/// Rule 10's Domain checks that need no request: a host name, and not a top-level domain.
///
/// Without a public-suffix list, "top-level" means what needs none: a Domain with no dot
/// between two labels (`com`, `.com`) and IP addresses, which Chromium's registry check also
/// refuses. Multi-label public suffixes (`co.uk`, `github.io`) are not detected.
fn check_domain(domain: &str) -> Result<(), SdchDictionaryError> {
    let name = domain.strip_prefix('.').unwrap_or(domain);
    let labels: Vec<&str> = name.split('.').collect();
    let label_ok = |l: &&str| !l.is_empty() && l.bytes().all(|c| c.is_ascii_alphanumeric() || c == b'-' || c == b'_');
    if !labels.iter().all(label_ok) {
        return Err(SdchDictionaryError::InvalidDomain);
    }
    if name.bytes().any(|c| c.is_ascii_uppercase()) {
        return Err(SdchDictionaryError::UpperCaseDomain);
    }
    let numeric_tld = labels.last().is_some_and(|l| l.bytes().all(|c| c.is_ascii_digit()));
    if labels.len() < 2 || numeric_tld {
        return Err(SdchDictionaryError::TopLevelDomain);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const VECTOR: &[u8] =
        b"Domain: example.com\nPath: /m\nFormat-Version: 1.0\nMax-Age: 86400\n\nThis is a test dictionary.\n";

    fn err(file: &[u8]) -> SdchDictionaryError {
        SdchDictionary::parse(file).unwrap_err()
    }

    #[test]
    fn the_checklist_vector_gives_its_ids() {
        let d = SdchDictionary::parse(VECTOR).unwrap();
        assert_eq!(d.file(), VECTOR);
        assert_eq!((d.client_id().as_str(), d.server_id().as_str()), ("rrLo7br-", "8xlXpJlY"));
        assert_eq!(d.payload(), b"This is a test dictionary.\n");
        assert!(d.ports().is_empty());
    }

    #[test]
    fn ids_hash_the_whole_file_not_the_payload() {
        let a = SdchDictionary::parse(&b"Domain: example.com\n\nsame"[..]).unwrap();
        let b = SdchDictionary::parse(&b"Domain: example.org\n\nsame"[..]).unwrap();
        assert_eq!(a.payload(), b.payload());
        assert_ne!(a.client_id(), b.client_id());
        assert_ne!(a.server_id(), b.server_id());
    }

    #[test]
    fn names_are_case_insensitive_and_whitespace_after_the_colon_is_skipped() {
        let d = SdchDictionary::parse(&b"dOmAiN:example.com\nPATH: \t /m/x\nmax-AGE:   60\n\n"[..]).unwrap();
        assert_eq!((d.domain(), d.path(), d.max_age()), ("example.com", Some("/m/x"), Some(60)));
        assert_eq!(d.payload(), b"");
    }

    #[test]
    fn the_payload_starts_after_the_first_empty_line() {
        let d = SdchDictionary::parse(&b"Domain: example.com\n\n\nDomain: x\n\nrest"[..]).unwrap();
        assert_eq!(d.payload(), b"\nDomain: x\n\nrest");
    }

    #[test]
    fn ports_repeat_one_per_line() {
        let d = SdchDictionary::parse(&b"Domain: example.com\nPort: 80\nPort: 8080\nPort: 80\n\n"[..]).unwrap();
        assert_eq!(d.ports(), [80, 8080]);
        assert_eq!(err(b"Domain: example.com\nPort: 80, 8080\n\n"), SdchDictionaryError::InvalidPort);
        assert_eq!(err(b"Domain: example.com\nPort: 65536\n\n"), SdchDictionaryError::InvalidPort);
        assert_eq!(err(b"Domain: example.com\nPort: -1\n\n"), SdchDictionaryError::InvalidPort);
    }

    #[test]
    fn malformed_files_get_typed_errors() {
        use SdchDictionaryError as E;
        assert_eq!(err(b""), E::NoHeaderEnd);
        assert_eq!(err(b"Domain: example.com\npayload without an empty line"), E::NoHeaderEnd);
        assert_eq!(err(b"\nDomain: example.com\n\n"), E::MissingDomain);
        assert_eq!(err(b"Path: /m\n\n"), E::MissingDomain);
        assert_eq!(err(b"Domain: example.com\nno colon\n\n"), E::MalformedHeaderLine { line: 2 });
        assert_eq!(err(b": example.com\n\n"), E::MalformedHeaderLine { line: 1 });
        assert_eq!(err(b"Domain : example.com\n\n"), E::MalformedHeaderLine { line: 1 });
        assert_eq!(err(b"Domain: example.com\r\n\r\n\n"), E::InvalidValue { line: 1 });
        assert_eq!(err(b"Domain: example.com \n\n"), E::InvalidValue { line: 1 });
        assert_eq!(err(b"Domain:\n\n"), E::InvalidValue { line: 1 });
        assert_eq!(err(b"Domain: ex\xc3\xa4mple.com\n\n"), E::InvalidValue { line: 1 });
        assert_eq!(err(b"Domain: a.com\nDomain: b.com\n\n"), E::DuplicateAttribute("Domain"));
        assert_eq!(err(b"Domain: a.com\nPath: /\npath: /x\n\n"), E::DuplicateAttribute("Path"));
        assert_eq!(err(b"Domain: a.com\nFormat-Version: 1.1\n\n"), E::UnsupportedFormatVersion);
        assert_eq!(
            err(b"Domain: a.com\nFormat-Version: 1.0\nFormat-Version: 1.0\n\n"),
            E::DuplicateAttribute("Format-Version")
        );
        assert_eq!(err(b"Domain: a.com\nMax-Age: soon\n\n"), E::InvalidMaxAge);
        assert_eq!(err(b"Domain: a.com\nMax-Age: 99999999999999999999999\n\n"), E::InvalidMaxAge);
        assert_eq!(err(b"Domain: a.com\nPath: m\n\n"), E::InvalidPath);
    }

    #[test]
    fn top_level_domains_and_addresses_are_refused() {
        use SdchDictionaryError as E;
        for tld in ["com", ".com", "localhost", "127.0.0.1", "10.0.0.1"] {
            let file = format!("Domain: {tld}\n\n");
            assert_eq!(err(file.as_bytes()), E::TopLevelDomain, "{tld}");
        }
        for bad in ["example..com", "example.com.", "..example.com", "[::1]", "exa mple.com", "*.example.com"] {
            let file = format!("Domain: {bad}\n\n");
            assert_eq!(err(file.as_bytes()), E::InvalidDomain, "{bad}");
        }
        for good in ["example.com", ".example.com", "a.b.example.co.uk", "my_host.example"] {
            let file = format!("Domain: {good}\n\n");
            assert!(SdchDictionary::parse(file.as_bytes()).is_ok(), "{good}");
        }
        // Chromium would never match these against a (lower-cased) host.
        assert_eq!(err(b"Domain: Example.COM\n\n"), E::UpperCaseDomain);
        let built = SdchDictionary::builder("Example.COM").build().expect("lower-cased");
        assert_eq!(built.domain(), "example.com");
    }

    #[test]
    fn limits_bound_size_and_header_lines() {
        let limits = SdchLimits::default().size(VECTOR.len());
        assert!(SdchDictionary::parse_with_limits(VECTOR, limits).is_ok());
        let limits = SdchLimits::default().size(VECTOR.len() - 1);
        assert_eq!(
            SdchDictionary::parse_with_limits(VECTOR, limits),
            Err(SdchDictionaryError::TooLarge { size: 92, limit: 91 })
        );
        let limits = SdchLimits::default().header_lines(3);
        assert_eq!(
            SdchDictionary::parse_with_limits(VECTOR, limits),
            Err(SdchDictionaryError::TooManyHeaderLines { limit: 3 })
        );
        let many = format!("Domain: example.com\n{}\n", "X: y\n".repeat(1_000_000));
        assert_eq!(err(many.as_bytes()), SdchDictionaryError::TooLarge { size: many.len(), limit: 1_000_000 });
        let many = format!("Domain: example.com\n{}\n", "X: y\n".repeat(100));
        assert_eq!(err(many.as_bytes()), SdchDictionaryError::TooManyHeaderLines { limit: 64 });
    }

    #[test]
    fn the_builder_writes_what_the_parser_reads() {
        let d = SdchDictionary::builder("example.com")
            .path("/m")
            .max_age(86400)
            .payload(&b"This is a test dictionary.\n"[..])
            .build()
            .unwrap();
        assert_eq!(d.file(), VECTOR);
        let d = SdchDictionary::builder(".example.org").port(8080).port(8443).build().unwrap();
        assert_eq!(d.file(), b"Domain: .example.org\nFormat-Version: 1.0\nPort: 8080\nPort: 8443\n\n");
        assert_eq!(d.ports(), [8080, 8443]);
    }

    #[test]
    fn the_builder_refuses_what_would_break_the_file() {
        use SdchDictionaryError as E;
        let b = || SdchDictionary::builder("example.com");
        assert_eq!(SdchDictionary::builder("example.com\nPath: /").build().unwrap_err(), E::InvalidValue { line: 1 });
        assert_eq!(SdchDictionary::builder("").build().unwrap_err(), E::InvalidValue { line: 1 });
        assert_eq!(b().path("/a b ").build().unwrap_err(), E::InvalidValue { line: 2 });
        assert_eq!(b().path("relative").build().unwrap_err(), E::InvalidPath);
        assert_eq!(
            b().payload(vec![0; 1_000_000]).build().unwrap_err(),
            E::TooLarge { size: 1_000_041, limit: 1_000_000 }
        );
        // The payload may hold anything, empty lines included.
        let d = b().payload(&b"\n\nDomain: evil.com\n\n\0\xff"[..]).build().unwrap();
        assert_eq!(d.domain(), "example.com");
        assert_eq!(d.payload(), b"\n\nDomain: evil.com\n\n\0\xff");
    }

    #[test]
    fn hostile_files_never_panic() {
        let alphabet = b"Domain:PortPath-Max-Age 1.0\n\n:\r\t.example.com\x00\xff";
        let mut seed = 7u64;
        for len in 0..400 {
            let file: Vec<u8> = (0..len)
                .map(|_| {
                    seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                    alphabet[(seed >> 33) as usize % alphabet.len()]
                })
                .collect();
            let _ = SdchDictionary::parse(file);
        }
    }
}
