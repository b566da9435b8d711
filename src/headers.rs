//! Response-header edits the layers share: list tokens, `Vary`, `Cache-Control`, lengths.

use http::header::{
    CACHE_CONTROL, CONNECTION, CONTENT_ENCODING, CONTENT_LENGTH, CONTENT_RANGE, HeaderName, HeaderValue, TE,
    TRANSFER_ENCODING, UPGRADE, VARY,
};
use http::{HeaderMap, StatusCode};
use http_body::Body;

static KEEP_ALIVE: HeaderName = HeaderName::from_static("keep-alive");
static PROXY_CONNECTION: HeaderName = HeaderName::from_static("proxy-connection");

/// Removes the fields that describe one connection rather than the message (RFC 9110 §7.6.1):
/// every field named in `Connection`, then `Connection` itself and the fields the RFC lists.
///
/// `Proxy-Connection` is not standard but old clients send it, and forwarding it would let them
/// steer the upstream connection's persistence. `Trailer` is kept: RFC 2616 called it
/// hop-by-hop, RFC 9110 (§6.6.2) does not, and hyper sends only the trailer fields it names.
pub(crate) fn strip_hop_by_hop(headers: &mut HeaderMap) {
    // Names first, removal after: removing while iterating `get_all` is not possible, and the
    // names may include `Connection` itself.
    let named: Vec<HeaderName> = headers
        .get_all(CONNECTION)
        .iter()
        .flat_map(|v| v.as_bytes().split(|&b| b == b','))
        .filter_map(|token| HeaderName::from_bytes(crate::negotiate::trim(token)).ok())
        .collect();
    for name in named {
        headers.remove(name);
    }
    for name in hop_by_hop() {
        headers.remove(name);
    }
}

/// The fields RFC 9110 §7.6.1 lists as connection-specific (and `Proxy-Connection`), besides
/// those a `Connection` field names.
pub(crate) fn hop_by_hop() -> [&'static HeaderName; 6] {
    [&CONNECTION, &KEEP_ALIVE, &PROXY_CONNECTION, &TE, &TRANSFER_ENCODING, &UPGRADE]
}

/// Replaces `name` with `value`; a value that is not a valid field value leaves it alone.
pub(crate) fn set(headers: &mut HeaderMap, name: HeaderName, value: &str) {
    if let Ok(v) = HeaderValue::from_str(value) {
        headers.insert(name, v);
    }
}

pub(crate) fn set_append(headers: &mut HeaderMap, name: HeaderName, value: &str) {
    if let Ok(v) = HeaderValue::from_str(value) {
        headers.append(name, v);
    }
}

/// Why a layer may not buffer and transform this response (it then streams untouched), or
/// `None` when it may: the rules the delta and dictionary layers share. `get` says the request
/// was GET or HEAD.
pub(crate) fn ineligible<P: crate::delta::Predicate>(
    get: bool,
    parts: &http::response::Parts,
    len: Option<u64>,
    max: u64,
    predicate: &P,
) -> Option<&'static str> {
    let identity = parts
        .headers
        .get_all(CONTENT_ENCODING)
        .iter()
        .all(|v| v.as_bytes().trim_ascii().eq_ignore_ascii_case(b"identity"));
    if !get {
        Some("method is not GET or HEAD")
    } else if parts.status != StatusCode::OK {
        Some("status is not 200")
    } else if !identity {
        Some("already content-coded")
    } else if parts.headers.contains_key(CONTENT_RANGE) {
        Some("partial content")
    } else if has_token(&parts.headers, &CACHE_CONTROL, "no-transform") {
        Some("no-transform")
    } else if len.is_none_or(|l| l > max) {
        Some("length unknown or over the cap")
    } else if !predicate.should_delta(parts) {
        Some("excluded by the predicate")
    } else {
        None
    }
}

/// The elements of every field line of `name`, split on commas outside quoted strings.
fn elements<'h>(headers: &'h HeaderMap, name: &HeaderName) -> impl Iterator<Item = &'h [u8]> {
    headers.get_all(name).into_iter().flat_map(|v| split_list(v.as_bytes())).filter(|e| !e.is_empty())
}

fn split_list(value: &[u8]) -> impl Iterator<Item = &[u8]> {
    let mut in_quotes = false;
    let mut escaped = false;
    value
        .split(move |&b| {
            if escaped {
                escaped = false;
            } else if in_quotes && b == b'\\' {
                escaped = true;
            } else if b == b'"' {
                in_quotes = !in_quotes;
            } else if b == b',' && !in_quotes {
                return true;
            }
            false
        })
        .map(<[u8]>::trim_ascii)
}

/// The directive or token name of a list element: up to `=` or `;`.
fn element_name(element: &[u8]) -> &[u8] {
    let end = element.iter().position(|&b| b == b'=' || b == b';').unwrap_or(element.len());
    element[..end].trim_ascii()
}

pub(crate) fn has_token(headers: &HeaderMap, name: &HeaderName, token: &str) -> bool {
    elements(headers, name).any(|e| element_name(e).eq_ignore_ascii_case(token.as_bytes()))
}

/// Whether Cache-Control says `max-age=0` (or `"0"`): a response never fresh.
#[cfg(feature = "dictionary")]
pub(crate) fn max_age_is_zero(headers: &HeaderMap) -> bool {
    elements(headers, &CACHE_CONTROL).any(|e| {
        element_name(e).eq_ignore_ascii_case(b"max-age")
            && e.splitn(2, |&b| b == b'=').nth(1).is_some_and(|v| {
                let v = v.trim_ascii();
                let v = v.strip_prefix(b"\"").and_then(|v| v.strip_suffix(b"\"")).unwrap_or(v);
                !v.is_empty() && v.iter().all(|&b| b == b'0')
            })
    })
}

/// Whether `token` is listed without an argument: `private`, not `private="set-cookie"`, which
/// (RFC 9111 §5.2.2.7) still lets a shared cache store the response without those fields.
#[cfg(feature = "dictionary")]
pub(crate) fn has_bare_token(headers: &HeaderMap, name: &HeaderName, token: &str) -> bool {
    elements(headers, name).any(|e| !e.contains(&b'=') && element_name(e).eq_ignore_ascii_case(token.as_bytes()))
}

pub(crate) fn known_length<B: Body>(parts: &http::response::Parts, body: &B) -> Option<u64> {
    body.size_hint().exact().or_else(|| {
        let v = parts.headers.get(CONTENT_LENGTH)?.to_str().ok()?;
        v.trim().parse().ok()
    })
}

/// Sets Content-Length for a body the layer built; a Transfer-Encoding left from the inner
/// response would contradict it (hyper refuses to send such a head).
pub(crate) fn set_length(headers: &mut HeaderMap, len: usize) {
    headers.remove(TRANSFER_ENCODING);
    headers.insert(CONTENT_LENGTH, HeaderValue::from(len));
}

/// RFC 9110 §15.4.5: a 304 carries the `ETag` of the response it validates. The inner service
/// tags the identity bytes with a strong `"x"`; a client whose If-None-Match offers only the
/// weak `W/"x"` holds a variant a coding layer weakened, so the 304 gets `W/"x"` too, or a
/// cache would not match it with what it stored. True when it did.
#[cfg(feature = "dictionary")]
pub(crate) fn revalidates_coded(
    if_none_match: &[HeaderValue],
    limits: crate::negotiate::ListLimits,
    headers: &mut HeaderMap,
) -> bool {
    use crate::negotiate::{EntityTag, IfNoneMatch};
    let Some(current) = headers
        .get(http::header::ETAG)
        .and_then(|v| EntityTag::parse(v.as_bytes().trim_ascii()))
        .filter(|t| !t.is_weak())
    else {
        return false;
    };
    let inm = IfNoneMatch::parse(if_none_match.iter().map(HeaderValue::as_bytes), limits);
    let offered_weak = inm.tags().iter().any(|t| t.is_weak() && t.weak_eq(&current));
    let offered_strong = inm.tags().iter().any(|t| t.strong_eq(&current));
    if !offered_weak || offered_strong {
        return false;
    }
    weaken_etag(headers);
    true
}

/// Rule 13 and 20: an SDCH body only suits clients holding the dictionary, so shared caches
/// must not store it: `private` is added and `public` dropped; the other directives stay.
#[cfg(feature = "dictionary")]
pub(crate) fn make_private(headers: &mut HeaderMap) {
    let mut directives: Vec<&[u8]> = Vec::new();
    let mut private = false;
    for e in elements(headers, &CACHE_CONTROL) {
        let name = element_name(e);
        if name.eq_ignore_ascii_case(b"public") {
            continue;
        }
        // `private="field"` is not `private`: a shared cache may still store the response.
        private |= name.eq_ignore_ascii_case(b"private") && !e.contains(&b'=');
        directives.push(e);
    }
    let mut value = directives.join(&b", "[..]);
    if !private {
        if !value.is_empty() {
            value.extend_from_slice(b", ");
        }
        value.extend_from_slice(b"private");
    }
    // Rebuilt from bytes of valid header values and ASCII, so always valid; `private` alone
    // otherwise.
    let value = HeaderValue::from_bytes(&value).unwrap_or(HeaderValue::from_static("private"));
    headers.insert(CACHE_CONTROL, value);
}

/// A strong ETag becomes weak (the encoded body is not byte-identical to the identity one);
/// a weak one stays; a malformed one is removed rather than left to name two representations.
#[cfg(feature = "dictionary")]
pub(crate) fn weaken_etag(headers: &mut HeaderMap) {
    use crate::negotiate::EntityTag;
    use http::header::ETAG;
    let Some(value) = headers.get(ETAG) else { return };
    let weakened = match EntityTag::parse(value.as_bytes().trim_ascii()) {
        Some(tag) if tag.is_weak() => return,
        Some(tag) => HeaderValue::from_bytes(&[&b"W/\""[..], tag.opaque(), b"\""].concat()).ok(),
        None => None,
    };
    match weakened {
        Some(v) => {
            headers.insert(ETAG, v);
        }
        None => {
            headers.remove(ETAG);
        }
    }
}

/// Field names a layer adds to `Vary`, and the same names joined by ", " (the common case,
/// a response without `Vary`, then costs no allocation).
pub(crate) struct VaryFields(pub(crate) &'static [&'static str], pub(crate) &'static str);

/// Adds `fields` to `Vary`, each once (case-insensitively), unless `Vary` is `*`.
pub(crate) fn add_vary(headers: &mut HeaderMap, fields: &VaryFields) {
    let VaryFields(names, joined) = *fields;
    debug_assert_eq!(joined, names.join(", "));
    // The common case, on every response: no Vary to merge with.
    if !headers.contains_key(VARY) {
        headers.insert(VARY, HeaderValue::from_static(joined));
        return;
    }
    if has_token(headers, &VARY, "*") {
        return;
    }
    let missing: Vec<&str> = names.iter().copied().filter(|t| !has_token(headers, &VARY, t)).collect();
    if !missing.is_empty()
        && let Ok(v) = HeaderValue::from_str(&missing.join(", "))
    {
        headers.append(VARY, v);
    }
}

/// Request fields a response may vary by and still serve every client of its resource: they
/// choose an encoding or a presentation, not a user.
const PRESENTATION_FIELDS: [&str; 10] = [
    "accept",
    "accept-encoding",
    "accept-language",
    "a-im",
    "if-none-match",
    "available-dictionary",
    "dictionary-id",
    "avail-dictionary",
    "origin",
    "user-agent",
];

/// Whether every field Vary names is one of [`PRESENTATION_FIELDS`] or a client hint
/// (`Sec-CH-…`); `Vary: *` and anything else (Cookie, a custom user header) is not.
pub(crate) fn varies_only_by_presentation(headers: &HeaderMap) -> bool {
    headers.get_all(VARY).iter().all(|value| {
        value.to_str().is_ok_and(|v| {
            v.split(',').map(str::trim).filter(|f| !f.is_empty()).all(|field| {
                PRESENTATION_FIELDS.iter().any(|known| field.eq_ignore_ascii_case(known))
                    || field.get(..7).is_some_and(|p| p.eq_ignore_ascii_case("sec-ch-"))
            })
        })
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn headers(pairs: &[(&'static str, &'static str)]) -> HeaderMap {
        let mut h = HeaderMap::new();
        for (n, v) in pairs {
            h.append(*n, HeaderValue::from_static(v));
        }
        h
    }

    const SDCH_VARY: VaryFields =
        VaryFields(&["Accept-Encoding", "Avail-Dictionary"], "Accept-Encoding, Avail-Dictionary");

    #[test]
    #[cfg(feature = "dictionary")]
    fn private_is_added_public_dropped_the_rest_kept() {
        let mut h = headers(&[("cache-control", "public, max-age=60"), ("cache-control", "no-cache=\"a, public\"")]);
        make_private(&mut h);
        assert_eq!(h[CACHE_CONTROL], "max-age=60, no-cache=\"a, public\", private");
        let mut h = headers(&[("cache-control", "Private, max-age=5")]);
        make_private(&mut h);
        assert_eq!(h[CACHE_CONTROL], "Private, max-age=5");
        let mut h = HeaderMap::new();
        make_private(&mut h);
        assert_eq!(h[CACHE_CONTROL], "private");
    }

    #[test]
    #[cfg(feature = "dictionary")]
    fn etags_turn_weak_once() {
        use http::header::ETAG;
        let mut h = headers(&[("etag", "\"v1\"")]);
        weaken_etag(&mut h);
        assert_eq!(h[ETAG], "W/\"v1\"");
        weaken_etag(&mut h);
        assert_eq!(h[ETAG], "W/\"v1\"");
        let mut h = headers(&[("etag", "unquoted")]);
        weaken_etag(&mut h);
        assert!(!h.contains_key(ETAG));
    }

    #[test]
    fn vary_is_appended_once_case_insensitively() {
        let mut h = headers(&[("vary", "accept-encoding")]);
        add_vary(&mut h, &SDCH_VARY);
        add_vary(&mut h, &SDCH_VARY);
        let all: Vec<_> = h.get_all(VARY).iter().map(|v| v.to_str().unwrap().to_owned()).collect();
        assert_eq!(all, ["accept-encoding", "Avail-Dictionary"]);
        let mut h = headers(&[("vary", "*")]);
        add_vary(&mut h, &SDCH_VARY);
        assert_eq!(h.get_all(VARY).iter().count(), 1);
    }

    #[test]
    fn no_transform_is_a_token_not_a_substring() {
        assert!(has_token(&headers(&[("cache-control", "max-age=5, No-Transform")]), &CACHE_CONTROL, "no-transform"));
        assert!(!has_token(
            &headers(&[("cache-control", "x-no-transform, a=\"no-transform\"")]),
            &CACHE_CONTROL,
            "no-transform"
        ));
    }
}
