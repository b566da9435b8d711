//! Where a dictionary may be stored and used (SDCH rules 10–12), as Chromium's
//! `SdchDictionary::CanSet`, `CanUse`, `DomainMatch` and `PathMatch` decide it.

use super::error::SdchScopeError;
use super::file::SdchDictionary;

/// Whether `host` domain-matches `domain`, as Chromium's `GURL::DomainIs` decides: the host
/// ends with the domain, case-insensitively, and either they are equal, the domain starts
/// with a dot, or the host has a dot just before it. A trailing dot on the host is ignored.
///
/// ```
/// use tower_delta::dictionary::sdch::domain_match;
///
/// assert!(domain_match("example.com", "example.com"));
/// assert!(domain_match("www.Example.COM", "example.com"));
/// assert!(domain_match("www.example.com", ".example.com"));
/// assert!(!domain_match("example.com", ".example.com"));
/// assert!(!domain_match("notexample.com", "example.com"));
/// ```
pub fn domain_match(host: &str, domain: &str) -> bool {
    let (host, domain) = (host.as_bytes(), domain.as_bytes());
    let host = match host {
        [rest @ .., b'.'] if !domain.ends_with(b".") => rest,
        _ => host,
    };
    if host.is_empty() || domain.is_empty() || host.len() < domain.len() {
        return false;
    }
    let (prefix, tail) = host.split_at(host.len() - domain.len());
    tail.eq_ignore_ascii_case(domain) && (prefix.is_empty() || domain[0] == b'.' || prefix.ends_with(b"."))
}

/// Whether `path` path-matches `restriction`, cookie style (rule 12): they are equal, or the
/// restriction is a prefix of the path and either ends with `/` or is followed in the path by
/// `/`. Case-sensitive. An empty restriction matches every path.
///
/// ```
/// use tower_delta::dictionary::sdch::path_match;
///
/// assert!(path_match("/m", "/m"));
/// assert!(path_match("/m/page", "/m"));
/// assert!(path_match("/m/page", "/m/"));
/// assert!(!path_match("/mobile", "/m"));
/// assert!(!path_match("/M/page", "/m"));
/// ```
pub fn path_match(path: &str, restriction: &str) -> bool {
    if path == restriction || restriction.is_empty() {
        return true;
    }
    path.strip_prefix(restriction).is_some_and(|rest| restriction.ends_with('/') || rest.starts_with('/'))
}

impl SdchDictionary {
    /// Whether a client would store this dictionary, fetched from `host` on `port` (rule 10;
    /// the Domain checks needing no URL, required Domain and no top-level domain, were made
    /// when the file was read).
    ///
    /// The host must domain-match `Domain` without a dotted prefix: Chromium refuses a host
    /// `H` + `Domain` where `H` contains a dot. So a dictionary with `Domain: example.com`
    /// can only be fetched from `example.com` itself, while `Domain: .example.com` may come
    /// from `www.example.com` (but not `a.b.example.com`).
    ///
    /// ```
    /// use tower_delta::dictionary::sdch::{SdchDictionary, SdchScopeError};
    ///
    /// let exact = SdchDictionary::builder("example.com").build()?;
    /// assert_eq!(exact.can_set("example.com", 80), Ok(()));
    /// assert_eq!(exact.can_set("www.example.com", 80), Err(SdchScopeError::DottedPrefix));
    ///
    /// let dotted = SdchDictionary::builder(".example.com").port(8080).build()?;
    /// assert_eq!(dotted.can_set("www.example.com", 8080), Ok(()));
    /// assert_eq!(dotted.can_set("a.b.example.com", 8080), Err(SdchScopeError::DottedPrefix));
    /// assert_eq!(dotted.can_set("www.example.com", 80), Err(SdchScopeError::PortMismatch));
    /// # Ok::<_, tower_delta::dictionary::sdch::SdchDictionaryError>(())
    /// ```
    pub fn can_set(&self, host: &str, port: u16) -> Result<(), SdchScopeError> {
        let domain = self.domain();
        if !domain_match(host, domain) {
            return Err(SdchScopeError::DomainMismatch);
        }
        let host = host.strip_suffix('.').unwrap_or(host).as_bytes();
        // domain_match guarantees the host ends with the domain (in any case).
        let prefix = &host[..host.len().saturating_sub(domain.len())];
        if prefix.contains(&b'.') {
            return Err(SdchScopeError::DottedPrefix);
        }
        self.check_port(port)
    }

    /// Whether this dictionary may be used for a request to `host`, `port` and `path` (rule
    /// 11): the host domain-matches `Domain`, the port is listed (if `Port` is given) and the
    /// path path-matches `Path` (if given). `path` is the URL path without the query.
    ///
    /// The rest of rule 11 is the client's: the scheme (http or https, and the same as the
    /// dictionary's own URL) and expiry (`Max-Age` counts from when the client fetched it).
    ///
    /// ```
    /// use tower_delta::dictionary::sdch::{SdchDictionary, SdchScopeError};
    ///
    /// let dict = SdchDictionary::builder("example.com").path("/m").port(8080).build()?;
    /// assert_eq!(dict.can_use("www.example.com", 8080, "/m/page"), Ok(()));
    /// assert_eq!(dict.can_use("www.example.com", 8081, "/m/page"), Err(SdchScopeError::PortMismatch));
    /// assert_eq!(dict.can_use("www.example.com", 8080, "/mobile"), Err(SdchScopeError::PathMismatch));
    /// assert_eq!(dict.can_use("example.org", 8080, "/m"), Err(SdchScopeError::DomainMismatch));
    /// # Ok::<_, tower_delta::dictionary::sdch::SdchDictionaryError>(())
    /// ```
    pub fn can_use(&self, host: &str, port: u16, path: &str) -> Result<(), SdchScopeError> {
        if !domain_match(host, self.domain()) {
            return Err(SdchScopeError::DomainMismatch);
        }
        self.check_port(port)?;
        match self.path() {
            Some(restriction) if !path_match(path, restriction) => Err(SdchScopeError::PathMismatch),
            _ => Ok(()),
        }
    }

    fn check_port(&self, port: u16) -> Result<(), SdchScopeError> {
        if self.ports().is_empty() || self.ports().contains(&port) { Ok(()) } else { Err(SdchScopeError::PortMismatch) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dict(domain: &str) -> SdchDictionary {
        SdchDictionary::builder(domain).payload(&b"payload"[..]).build().unwrap()
    }

    // The cases of Chromium's sdch_manager_unittest.cc, by name.
    #[test]
    fn can_set_exact_match_dictionary() {
        assert_eq!(dict("x.y.z.google.com").can_set("x.y.z.google.com", 80), Ok(()));
    }

    #[test]
    fn fail_to_set_domain_mismatch_dictionary() {
        assert_eq!(dict("x.y.z.google.com").can_set("y.z.google.com", 80), Err(SdchScopeError::DomainMismatch));
    }

    #[test]
    fn fail_to_set_dot_host_prefix_domain_dictionary() {
        let d = dict("x.y.z.google.com");
        assert_eq!(d.can_set("w.x.y.z.google.com", 80), Err(SdchScopeError::DottedPrefix));
        assert_eq!(d.can_set("w.x.y.z.google.com.", 80), Err(SdchScopeError::DottedPrefix));
    }

    #[test]
    fn fail_to_set_repeat_prefix_with_dot_dictionary() {
        assert_eq!(
            dict("www.google.com").can_set("www.google.com.www.google.com", 80),
            Err(SdchScopeError::DottedPrefix)
        );
    }

    #[test]
    fn can_set_leading_dot_domain_dictionary() {
        assert_eq!(dict(".google.com").can_set("www.google.com", 80), Ok(()));
        assert_eq!(dict(".google.com").can_set("WWW.Google.Com", 80), Ok(()));
    }

    #[test]
    fn domain_match_needs_a_label_boundary() {
        assert!(!domain_match("wwwgoogle.com", "google.com"));
        assert!(!domain_match("oogle.com", "google.com"));
        assert!(domain_match("google.com.", "google.com"));
        assert!(!domain_match("", "google.com"));
        assert!(!domain_match("google.com", ""));
        // Never panics on multibyte hosts, whatever the split point.
        assert!(!domain_match("ä.google.com", "\u{e4}.google.co"));
        assert!(!domain_match("éé", "é"));
    }

    #[test]
    fn ports_restrict_setting_and_use() {
        let d = SdchDictionary::builder("example.com").port(80).port(8080).build().unwrap();
        assert_eq!(d.can_set("example.com", 8080), Ok(()));
        assert_eq!(d.can_set("example.com", 443), Err(SdchScopeError::PortMismatch));
        assert_eq!(d.can_use("example.com", 80, "/"), Ok(()));
        assert_eq!(d.can_use("example.com", 8443, "/"), Err(SdchScopeError::PortMismatch));
        assert_eq!(dict("example.com").can_use("example.com", 1, "/"), Ok(()));
    }

    #[test]
    fn path_match_is_cookie_style() {
        assert!(path_match("/search", "/search"));
        assert!(path_match("/search/", "/search"));
        assert!(path_match("/search/q", "/search"));
        assert!(path_match("/search/q", "/search/"));
        assert!(!path_match("/searching", "/search"));
        assert!(!path_match("/sear", "/search"));
        assert!(!path_match("/", "/search"));
        assert!(path_match("/anything", "/"));
        assert!(path_match("/anything", ""));
    }

    #[test]
    fn can_use_checks_path_only_when_given() {
        let d = SdchDictionary::builder("example.com").path("/m/").build().unwrap();
        assert_eq!(d.can_use("example.com", 80, "/m/x"), Ok(()));
        assert_eq!(d.can_use("example.com", 80, "/m"), Err(SdchScopeError::PathMismatch));
        assert_eq!(dict("example.com").can_use("a.b.example.com", 80, "/any/path"), Ok(()));
    }
}
