//! Whether a request arrived over a secure transport (RFC 9842 §8).

/// Request extension saying the connection the request came on is secure (TLS).
///
/// HTTP/1.1 servers rarely see a scheme in the request target, so a layer cannot tell TLS
/// from plain TCP on its own: the accept loop that terminates TLS inserts this marker into
/// every request it reads. [`SecureContext::Tls`] (the default) trusts nothing else.
///
/// ```
/// use tower_delta::dictionary::SecureTransport;
///
/// let mut request = http::Request::get("/models/bunny/lod/2").body(()).unwrap();
/// request.extensions_mut().insert(SecureTransport);
/// assert!(request.extensions().get::<SecureTransport>().is_some());
/// ```
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SecureTransport;

/// Which requests the dictionary layer treats as coming from a secure context, where RFC 9842
/// §8 allows dictionary transport.
///
/// ```
/// use tower_delta::dictionary::SecureContext;
///
/// assert_eq!(SecureContext::default(), SecureContext::Tls);
/// ```
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
#[non_exhaustive]
pub enum SecureContext {
    /// Only requests carrying the [`SecureTransport`] extension, or whose URI says `https`.
    #[default]
    Tls,
    /// As `Tls`, and also plain-HTTP requests whose `Host` is a loopback name (`localhost`,
    /// `*.localhost`, `127.0.0.0/8`, `[::1]`), which browsers treat as potentially
    /// trustworthy and do use dictionaries with.
    TlsOrLoopback,
    /// Every request: the server sits behind a TLS terminator that accepts nothing else.
    Always,
    /// No request: dictionaries are neither used nor, with no
    /// [`use_as_dictionary`](super::DictionaryLayer::use_as_dictionary) rule, announced. For a
    /// layer kept only for [`plain_compression`](super::DictionaryLayer::plain_compression).
    Never,
}

impl SecureContext {
    pub(crate) fn allows(self, parts: &http::request::Parts) -> bool {
        let tls = parts.extensions.get::<SecureTransport>().is_some()
            || parts.uri.scheme() == Some(&http::uri::Scheme::HTTPS);
        match self {
            SecureContext::Always => true,
            SecureContext::Never => false,
            SecureContext::Tls => tls,
            SecureContext::TlsOrLoopback => tls || host(parts).is_some_and(is_loopback),
        }
    }
}

/// The request's host without its port: the URI authority (HTTP/2) or the `Host` field.
fn host(parts: &http::request::Parts) -> Option<&str> {
    let authority = match parts.uri.authority() {
        Some(a) => a.as_str(),
        None => parts.headers.get(http::header::HOST)?.to_str().ok()?,
    };
    let authority = authority.rsplit_once('@').map_or(authority, |(_, h)| h);
    if let Some(rest) = authority.strip_prefix('[') {
        return rest.split_once(']').map(|(h, _)| h);
    }
    Some(authority.split_once(':').map_or(authority, |(h, _)| h))
}

fn is_loopback(host: &str) -> bool {
    let host = host.strip_suffix('.').unwrap_or(host);
    if host.eq_ignore_ascii_case("localhost") || host.to_ascii_lowercase().ends_with(".localhost") {
        return true;
    }
    host.parse::<std::net::IpAddr>().is_ok_and(|ip| ip.is_loopback())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parts(uri: &str, host: Option<&str>) -> http::request::Parts {
        let mut b = http::Request::get(uri);
        if let Some(h) = host {
            b = b.header("host", h);
        }
        b.body(()).unwrap().into_parts().0
    }

    #[test]
    fn tls_needs_the_marker_or_an_https_uri() {
        assert!(!SecureContext::Tls.allows(&parts("/", Some("localhost"))));
        assert!(SecureContext::Tls.allows(&parts("https://example.com/", None)));
        let mut p = parts("/", Some("example.com"));
        p.extensions.insert(SecureTransport);
        assert!(SecureContext::Tls.allows(&p));
    }

    #[test]
    fn loopback_names_and_addresses() {
        let ok =
            ["localhost", "LOCALHOST:8080", "a.localhost", "127.0.0.1:80", "127.9.9.9", "[::1]:8080", "localhost."];
        for h in ok {
            assert!(SecureContext::TlsOrLoopback.allows(&parts("/", Some(h))), "{h}");
        }
        let bad = ["example.com", "localhost.example.com", "10.0.0.1", "[::2]", "127.0.0.1.nip.io", "", "[::1"];
        for h in bad {
            assert!(!SecureContext::TlsOrLoopback.allows(&parts("/", Some(h))), "{h}");
        }
        assert!(!SecureContext::TlsOrLoopback.allows(&parts("/", None)));
        assert!(SecureContext::Always.allows(&parts("/", None)));
    }
}
