//! The keys stores use: strong entity tags and resource keys.

use sha2::{Digest, Sha256};
use std::sync::Arc;

/// The opaque part of a strong entity tag (without quotes).
///
/// [`StrongTag::of`] derives it from the bytes of an instance: SHA-256, base64url without
/// padding (43 characters), so equal bytes always get the same tag on every replica and a
/// client can check a reconstruction against it.
///
/// ```
/// use tower_delta::store::StrongTag;
///
/// let tag = StrongTag::of(b"hello");
/// assert_eq!(tag.as_str(), "LPJNul-wow4m6DsqxbninhsWHlwfp0JecwQzYpOLmCQ");
/// assert_eq!(tag.header_value(), "\"LPJNul-wow4m6DsqxbninhsWHlwfp0JecwQzYpOLmCQ\"");
/// assert!(StrongTag::from_opaque("has space").is_none());
/// ```
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct StrongTag(Arc<str>);

impl StrongTag {
    /// The tag of an instance's bytes.
    pub fn of(body: &[u8]) -> StrongTag {
        use base64::Engine;
        let digest = Sha256::digest(body);
        StrongTag(base64::engine::general_purpose::URL_SAFE_NO_PAD.encode(digest).into())
    }

    /// [`StrongTag::of`], on tokio's blocking pool when the body is large and a runtime is
    /// there: SHA-256 of megabytes would stall the other requests of an async worker.
    pub(crate) async fn of_off_thread(body: bytes::Bytes) -> StrongTag {
        const INLINE: usize = 64 * 1024;
        if body.len() > INLINE
            && let Ok(handle) = tokio::runtime::Handle::try_current()
        {
            let b = body.clone();
            if let Ok(tag) = handle.spawn_blocking(move || StrongTag::of(&b)).await {
                return tag;
            }
        }
        StrongTag::of(&body)
    }

    /// A tag given by its opaque part, which must be valid `etagc` (RFC 9110 §8.8.3) and
    /// UTF-8; `None` otherwise.
    pub fn from_opaque(opaque: &str) -> Option<StrongTag> {
        let valid = opaque.bytes().all(|c| c == 0x21 || (0x23..=0x7E).contains(&c) || c >= 0x80);
        valid.then(|| StrongTag(opaque.into()))
    }

    /// The tag of a parsed entity tag, if it is strong (weak tags never name exact bytes).
    ///
    /// ```
    /// use tower_delta::negotiate::EntityTag;
    /// use tower_delta::store::StrongTag;
    ///
    /// let strong = EntityTag::parse(b"\"v1\"").unwrap();
    /// assert_eq!(StrongTag::from_entity_tag(&strong).unwrap().as_str(), "v1");
    /// assert!(StrongTag::from_entity_tag(&EntityTag::parse(b"W/\"v1\"").unwrap()).is_none());
    /// ```
    pub fn from_entity_tag(tag: &crate::negotiate::EntityTag<'_>) -> Option<StrongTag> {
        if tag.is_weak() {
            return None;
        }
        StrongTag::from_opaque(std::str::from_utf8(tag.opaque()).ok()?)
    }

    /// The opaque part.
    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// The tag as an `ETag` or `Delta-Base` field value: the opaque part in double quotes.
    pub fn header_value(&self) -> String {
        format!("\"{}\"", self.0)
    }

    /// The `ETag` field value, built with one allocation (it is set on every response).
    pub(crate) fn to_field(&self) -> Option<http::HeaderValue> {
        let mut quoted = String::with_capacity(self.0.len() + 2);
        quoted.push('"');
        quoted.push_str(&self.0);
        quoted.push('"');
        http::HeaderValue::from_maybe_shared(bytes::Bytes::from(quoted)).ok()
    }
}

impl std::fmt::Display for StrongTag {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "\"{}\"", self.0)
    }
}

/// Response extension the delta layer sets when the `ETag` it sent is the SHA-256 of the body
/// (it computed the tag, rather than trusting the inner service's): layers outside it key by
/// it instead of hashing the same bytes again.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct ContentHash(pub(crate) StrongTag);

/// The resource an instance belongs to. By default the request URI's path and query; a scope
/// policy may map several URIs to one key so that they share a pool of bases.
///
/// ```
/// use tower_delta::store::ResourceKey;
///
/// assert_eq!(ResourceKey::new("/feed?page=1").as_str(), "/feed?page=1");
/// ```
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ResourceKey(Arc<str>);

impl ResourceKey {
    /// A key from any string.
    pub fn new(key: impl Into<Arc<str>>) -> ResourceKey {
        ResourceKey(key.into())
    }

    /// The key as a string.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}
