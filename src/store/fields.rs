//! The header fields an instance was served with, kept beside its bytes.

use http::HeaderMap;
use http::header::{
    ACCEPT_RANGES, AGE, CACHE_CONTROL, CONNECTION, CONTENT_DISPOSITION, CONTENT_ENCODING, CONTENT_LANGUAGE,
    CONTENT_LENGTH, CONTENT_TYPE, DATE, HeaderName, HeaderValue, PROXY_AUTHENTICATE, PROXY_AUTHORIZATION, TE, TRAILER,
    TRANSFER_ENCODING, UPGRADE,
};
use std::sync::Arc;

/// The header fields an instance was served with, as the delta layer keeps them beside its
/// bytes.
///
/// A client rebuilds a 226 by merging its fields into those of the base it held (RFC 3229
/// §10.4.1, RFC 9111 §3.2): a field the base had and the current response lacks would
/// survive the merge, so the layer sends a delta only against a base whose fields the
/// current response all carries ([`covered_by`](Self::covered_by)). And since the layer's
/// tags hash the bytes alone, a change to the metadata describing them (say a corrected
/// Content-Type) is caught by [`same_metadata`](Self::same_metadata), which turns what
/// would be a 304 into a 200. Fields about the message rather than the instance (framing,
/// Date, Age, Cache-Control, which a 226 replaces) are not kept.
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
/// assert!(kept.same_metadata(&v1) && !kept.same_metadata(&v2));
/// # Ok::<(), http::header::InvalidHeaderValue>(())
/// ```
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct InstanceFields(Arc<[(HeaderName, HeaderValue)]>);

/// Fields that describe the content itself: the same bytes under another of these are
/// another representation.
const METADATA: [HeaderName; 4] = [CONTENT_TYPE, CONTENT_LANGUAGE, CONTENT_ENCODING, CONTENT_DISPOSITION];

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

    /// Whether `headers` describe the content as these do: the same Content-Type,
    /// Content-Language, Content-Encoding and Content-Disposition.
    pub fn same_metadata(&self, headers: &HeaderMap) -> bool {
        METADATA.iter().all(|name| {
            let kept = self.0.iter().filter(|(n, _)| n == name).map(|(_, v)| v);
            kept.eq(headers.get_all(name).iter())
        })
    }

    /// Bytes these take, for stores bounded by bytes.
    pub(crate) fn weight(&self) -> usize {
        self.0.iter().map(|(name, value)| name.as_str().len() + value.len() + 32).sum()
    }
}

/// Fields about the message, or that a 226 replaces: not the instance's.
fn about_the_message(name: &HeaderName) -> bool {
    [
        CONTENT_LENGTH,
        TRANSFER_ENCODING,
        CONNECTION,
        TE,
        TRAILER,
        UPGRADE,
        PROXY_AUTHENTICATE,
        PROXY_AUTHORIZATION,
        DATE,
        AGE,
        CACHE_CONTROL,
        ACCEPT_RANGES,
    ]
    .contains(name)
        || name == "keep-alive"
}
