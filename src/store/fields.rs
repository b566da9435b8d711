//! The header fields an instance was served with, kept beside its bytes.

use http::HeaderMap;
use http::header::{
    ACCEPT_RANGES, AGE, CACHE_CONTROL, CONTENT_LENGTH, DATE, HeaderName, HeaderValue, PROXY_AUTHENTICATE,
    PROXY_AUTHORIZATION, SET_COOKIE, TRAILER,
};
use std::sync::Arc;

/// The header fields an instance was served with, as the delta layer keeps them beside its
/// bytes.
///
/// A client rebuilds a 226 by merging its fields into those of the base it held (RFC 3229
/// §10.4.1, RFC 9111 §3.2): a field the base had and the current response lacks would
/// survive the merge, so the layer sends a delta only against a base whose fields the
/// current response all carries ([`covered_by`](Self::covered_by)). Fields about the message
/// rather than the instance (framing, Date, Age, Cache-Control, which a 226 replaces) are not
/// kept, nor those an origin sends to some requests and not others (Set-Cookie, CORS,
/// Server-Timing, trace context).
///
/// ```
/// use http::HeaderMap;
/// use tower_delta::store::InstanceFields;
///
/// let mut v1 = HeaderMap::new();
/// v1.insert("content-type", "text/csv".parse()?);
/// v1.insert("content-disposition", "attachment; filename=a.csv".parse()?);
/// v1.insert("content-length", "120".parse()?);
/// let kept = InstanceFields::of(&v1);
/// assert_eq!(kept.names().count(), 2, "the length is the message's");
///
/// let mut v2 = HeaderMap::new();
/// v2.insert("content-type", "text/csv".parse()?);
/// assert!(!kept.covered_by(&v2), "a 226 would leave the old Content-Disposition in place");
/// assert!(kept.matches(&v1) && !kept.matches(&v2));
/// # Ok::<(), http::header::InvalidHeaderValue>(())
/// ```
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct InstanceFields(Arc<[(HeaderName, HeaderValue)]>);

impl InstanceFields {
    /// The fields of `headers` that belong to the instance.
    pub fn of(headers: &HeaderMap) -> InstanceFields {
        let fields: Vec<(HeaderName, HeaderValue)> = headers
            .iter()
            .filter(|(name, _)| !about_the_message(name))
            .map(|(name, value)| (name.clone(), value.clone()))
            .collect();
        InstanceFields(fields.into())
    }

    /// Names of the kept fields (a name listed once per line it had).
    pub fn names(&self) -> impl Iterator<Item = &HeaderName> {
        self.0.iter().map(|(name, _)| name)
    }

    /// Whether every kept field is present in `headers`: then a client merging a response
    /// with `headers` into these fields has none left over.
    pub fn covered_by(&self, headers: &HeaderMap) -> bool {
        self.names().all(|name| headers.contains_key(name))
    }

    /// Whether `headers` carry exactly these fields (in the order [`of`](Self::of) reads
    /// them), without building a new set.
    pub fn matches(&self, headers: &HeaderMap) -> bool {
        let now = headers.iter().filter(|(name, _)| !about_the_message(name));
        self.0.iter().map(|(n, v)| (n, v)).eq(now)
    }

    /// Bytes these take, for stores bounded by bytes.
    pub(crate) fn weight(&self) -> usize {
        self.0.iter().map(|(name, value)| name.as_str().len() + value.len() + 32).sum()
    }
}

/// Fields about the message, or that a 226 replaces, or that an origin sends to some
/// requests and not others (cookies, CORS, timing and trace context): not the instance's.
/// Kept, the last would make a base fetched by one kind of client unusable for the others.
fn about_the_message(name: &HeaderName) -> bool {
    crate::headers::hop_by_hop().contains(&name)
        || [CONTENT_LENGTH, TRAILER, PROXY_AUTHENTICATE, PROXY_AUTHORIZATION, DATE, AGE, CACHE_CONTROL, ACCEPT_RANGES]
            .contains(name)
        || name == SET_COOKIE
        || ["server-timing", "timing-allow-origin", "traceparent", "tracestate"].contains(&name.as_str())
        || name.as_str().starts_with("access-control-")
}
