//! The server-side readability gate of RFC 9842 §9.3.3.

use http::HeaderMap;

/// Request fields the gate reads, captured before the request goes to the inner service.
#[derive(Debug, Clone, Default)]
pub(crate) struct FetchMetadata {
    site: Option<Vec<u8>>,
    mode: Option<Vec<u8>>,
    origin: Option<Vec<u8>>,
}

impl FetchMetadata {
    pub(crate) fn capture(headers: &HeaderMap) -> Self {
        let get = |name: &str| headers.get(name).map(|v| v.as_bytes().to_vec());
        FetchMetadata { site: get("sec-fetch-site"), mode: get("sec-fetch-mode"), origin: get("origin") }
    }

    /// §9.3.3: whether a response with these headers may be dictionary-compressed. A
    /// cross-origin `cors` fetch needs the response to allow the request's origin, since a
    /// compressed size would otherwise leak what the page cannot read.
    pub(crate) fn allows(&self, response: &HeaderMap) -> bool {
        let site = self.site.as_deref().map(trim);
        if site.is_none_or(|s| s.eq_ignore_ascii_case(b"same-origin")) {
            return true;
        }
        let Some(mode) = self.mode.as_deref().map(trim) else {
            return true;
        };
        if mode.eq_ignore_ascii_case(b"navigate") || mode.eq_ignore_ascii_case(b"same-origin") {
            return true;
        }
        if !mode.eq_ignore_ascii_case(b"cors") {
            return false;
        }
        let (Some(origin), Some(acao)) = (self.origin.as_deref(), response.get("access-control-allow-origin")) else {
            return false;
        };
        let acao = trim(acao.as_bytes());
        acao == b"*" || acao == trim(origin)
    }
}

fn trim(v: &[u8]) -> &[u8] {
    crate::negotiate::trim(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn meta(pairs: &[(&str, &str)]) -> FetchMetadata {
        let mut h = HeaderMap::new();
        for (k, v) in pairs {
            h.append(http::HeaderName::from_bytes(k.as_bytes()).unwrap(), v.parse().unwrap());
        }
        FetchMetadata::capture(&h)
    }

    fn acao(v: Option<&str>) -> HeaderMap {
        let mut h = HeaderMap::new();
        if let Some(v) = v {
            h.insert("access-control-allow-origin", v.parse().unwrap());
        }
        h
    }

    #[test]
    fn the_algorithm_step_by_step() {
        // No Sec-Fetch-Site: not a browser that sends fetch metadata.
        assert!(meta(&[]).allows(&acao(None)));
        assert!(meta(&[("sec-fetch-site", "same-origin"), ("sec-fetch-mode", "no-cors")]).allows(&acao(None)));
        assert!(meta(&[("sec-fetch-site", "cross-site")]).allows(&acao(None)));
        assert!(meta(&[("sec-fetch-site", "cross-site"), ("sec-fetch-mode", "navigate")]).allows(&acao(None)));
        assert!(meta(&[("sec-fetch-site", "same-site"), ("sec-fetch-mode", "same-origin")]).allows(&acao(None)));
        // no-cors from another site: the page cannot read it, so its size must not depend on it.
        assert!(!meta(&[("sec-fetch-site", "cross-site"), ("sec-fetch-mode", "no-cors")]).allows(&acao(Some("*"))));
        let cors = [("sec-fetch-site", "cross-site"), ("sec-fetch-mode", "cors"), ("origin", "https://a.example")];
        assert!(!meta(&cors).allows(&acao(None)));
        assert!(meta(&cors).allows(&acao(Some("*"))));
        assert!(meta(&cors).allows(&acao(Some("https://a.example"))));
        assert!(!meta(&cors).allows(&acao(Some("https://b.example"))));
        assert!(!meta(&cors[..2]).allows(&acao(Some("*"))), "cors without Origin");
        assert!(!meta(&[("sec-fetch-site", "none"), ("sec-fetch-mode", "websocket")]).allows(&acao(None)));
    }
}
