//! Response-header edits the layers share: list tokens, `Vary`, `Cache-Control`, lengths.

use http::HeaderMap;
use http::header::{CONTENT_LENGTH, HeaderName, HeaderValue, TRANSFER_ENCODING, VARY};
use http_body::Body;

/// Whether a comma-separated field lists `token` (case-insensitive; `token=value` counts).
pub(crate) fn has_token(headers: &HeaderMap, name: &HeaderName, token: &str) -> bool {
    headers.get_all(name).iter().flat_map(|v| v.as_bytes().split(|&b| b == b',')).any(|t| {
        crate::negotiate::trim(t).split(|&b| b == b'=').next().is_some_and(|t| t.eq_ignore_ascii_case(token.as_bytes()))
    })
}

/// The body's length, from its size hint or `Content-Length`.
pub(crate) fn known_length<B: Body>(parts: &http::response::Parts, body: &B) -> Option<u64> {
    body.size_hint().exact().or_else(|| {
        let v = parts.headers.get(CONTENT_LENGTH)?.to_str().ok()?;
        v.trim().parse().ok()
    })
}

pub(crate) fn set_length(headers: &mut HeaderMap, len: usize) {
    headers.remove(TRANSFER_ENCODING);
    headers.insert(CONTENT_LENGTH, HeaderValue::from(len));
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

/// Adds the request fields in `names` to `Vary`, unless already listed or `Vary: *`.
pub(crate) fn add_vary(headers: &mut HeaderMap, names: &[&str]) {
    let listed = |token: &str| has_token(headers, &VARY, token) || has_token(headers, &VARY, "*");
    let missing: Vec<&str> = names.iter().copied().filter(|t| !listed(t)).collect();
    if !missing.is_empty() {
        set_append(headers, VARY, &missing.join(", "));
    }
}
