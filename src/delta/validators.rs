//! The inner service's own entity tags, for requests that name the layer's in `If-Match` or
//! `If-Range`.
//!
//! Unless told to trust the inner service's tags, the layer replaces them with its own (the
//! SHA-256 of the bytes). Clients then hold only those, and send them back in `If-Match`
//! (optimistic concurrency on PUT, WebDAV) and `If-Range` (resuming a download), which the
//! layer leaves to the inner service: it would never match them, so every such PUT would get
//! 412 and every resumed download start from zero. The layer remembers which tag of the inner
//! service each of its own replaced, and puts that one back on the way in; and on the way
//! out, a response it passes through untouched (the inner service's 206 to a resumed
//! download, its own 304 to a request that named no tag of its) gets the layer's tag back in place of the inner one, so that the
//! client can tell the pieces belong to the instance it holds (RFC 9110 §15.3.7, RFC 9111
//! §3.4).

use crate::negotiate::list::{Quoting, for_each_element};
use crate::negotiate::{EntityTag, ListLimits};
use crate::store::{ResourceKey, StrongTag};
use http::header::{ETAG, IF_MATCH, IF_RANGE};
use http::{HeaderMap, HeaderValue};
use std::time::Duration;

/// What the layer's tags replaced: (resource, layer's tag) → the inner service's `ETag`, and
/// the other way round.
#[derive(Clone)]
pub(crate) struct InnerTags {
    theirs: moka::sync::Cache<(ResourceKey, StrongTag), HeaderValue>,
    ours: moka::sync::Cache<(ResourceKey, HeaderValue), StrongTag>,
}

impl std::fmt::Debug for InnerTags {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("InnerTags").field("entries", &self.theirs.entry_count()).finish()
    }
}

impl InnerTags {
    /// Bounded by bytes of keys and values (4 MiB each way); an entry idle for a day goes.
    pub(crate) fn new() -> InnerTags {
        let weight = |resource: &ResourceKey, ours: &StrongTag, theirs: &HeaderValue| {
            u32::try_from(resource.as_str().len() + ours.as_str().len() + theirs.len() + 64).unwrap_or(u32::MAX)
        };
        let day = Duration::from_secs(86_400);
        InnerTags {
            theirs: moka::sync::Cache::builder()
                .max_capacity(4 << 20)
                .weigher(move |k: &(ResourceKey, StrongTag), v: &HeaderValue| weight(&k.0, &k.1, v))
                .time_to_idle(day)
                .build(),
            ours: moka::sync::Cache::builder()
                .max_capacity(4 << 20)
                .weigher(move |k: &(ResourceKey, HeaderValue), v: &StrongTag| weight(&k.0, v, &k.1))
                .time_to_idle(day)
                .build(),
        }
    }

    /// Remembers that `ours` replaced the inner service's `theirs`: only a strong tag, which
    /// is all `If-Match` and `If-Range` compare.
    pub(crate) fn remember(&self, resource: &ResourceKey, ours: &StrongTag, theirs: &HeaderValue) {
        // Compared by opaque part: this runs on every tagged response, so without allocating.
        let strong_and_other = EntityTag::parse(theirs.as_bytes().trim_ascii())
            .is_some_and(|t| !t.is_weak() && t.opaque() != ours.as_str().as_bytes());
        if !strong_and_other {
            return;
        }
        // Looked up first: most responses repeat what is remembered, and a lookup costs less
        // than an insert. The inner service may retag the same bytes (a file touched), so a
        // different tag replaces the remembered one.
        let key = (resource.clone(), ours.clone());
        let back = (resource.clone(), theirs.clone());
        if self.theirs.get(&key).as_ref() != Some(theirs) {
            self.theirs.insert(key, theirs.clone());
            self.ours.insert(back, ours.clone());
        } else if !self.ours.contains_key(&back) {
            // The way back is read only by pass-throughs, so it can go (idle, or evicted)
            // while this way stays: put back.
            self.ours.insert(back, ours.clone());
        }
    }

    /// Puts the layer's tag back in place of the inner service's `ETag` on a response the
    /// layer passes through, when that tag is one the layer replaced for this resource.
    pub(crate) fn retag(&self, headers: &mut HeaderMap, resource: &ResourceKey) {
        let Some(theirs) = headers.get(ETAG) else {
            return;
        };
        if let Some(value) = self.ours.get(&(resource.clone(), theirs.clone())).and_then(|ours| ours.to_field()) {
            headers.insert(ETAG, value);
        }
    }

    /// Puts the inner service's tags back in place of the layer's in `If-Match` and `If-Range`.
    /// Tags it does not know (another server's, or forgotten) are left as they are.
    pub(crate) fn restore(&self, headers: &mut HeaderMap, resource: &ResourceKey, limits: ListLimits) {
        let theirs = |element: &[u8]| -> Option<HeaderValue> {
            let tag = StrongTag::from_entity_tag(&EntityTag::parse(element)?)?;
            self.theirs.get(&(resource.clone(), tag))
        };
        if headers.contains_key(IF_MATCH) {
            let mut elements: Vec<Vec<u8>> = Vec::new();
            let mut changed = false;
            let values: Vec<&[u8]> = headers.get_all(IF_MATCH).iter().map(HeaderValue::as_bytes).collect();
            let truncated = for_each_element(values, limits, Quoting::Plain, |e| match theirs(e) {
                Some(v) => {
                    changed = true;
                    elements.push(v.as_bytes().to_vec());
                }
                None => elements.push(e.to_vec()),
            });
            // A list cut at the caps would lose its tail: sent on as it came, then.
            if changed
                && !truncated
                && let Ok(value) = HeaderValue::from_bytes(&elements.join(&b", "[..]))
            {
                headers.insert(IF_MATCH, value);
            }
        }
        if let Some(value) = headers.get(IF_RANGE).and_then(|v| theirs(v.as_bytes().trim_ascii())) {
            headers.insert(IF_RANGE, value);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_layers_tags_become_the_inner_services_again_and_nothing_else_changes() {
        let tags = InnerTags::new();
        let r = ResourceKey::new("/doc");
        let ours = StrongTag::of(b"v1 bytes");
        tags.remember(&r, &ours, &HeaderValue::from_static("\"5f-1a\""));
        tags.remember(&r, &StrongTag::of(b"weak"), &HeaderValue::from_static("W/\"w\""));
        let mut h = HeaderMap::new();
        h.insert(IF_MATCH, HeaderValue::from_str(&format!("\"other\", {}", ours.header_value())).unwrap());
        h.insert(IF_RANGE, HeaderValue::from_str(&ours.header_value()).unwrap());
        tags.restore(&mut h, &r, ListLimits::default());
        assert_eq!(h[IF_MATCH], "\"other\", \"5f-1a\"");
        assert_eq!(h[IF_RANGE], "\"5f-1a\"");
        // Another resource's tag, a weak one, a date and `*` stay as they are.
        let mut h = HeaderMap::new();
        h.insert(IF_MATCH, HeaderValue::from_static("*"));
        h.insert(IF_RANGE, HeaderValue::from_static("Sat, 01 Jan 2000 00:00:00 GMT"));
        tags.restore(&mut h, &r, ListLimits::default());
        assert_eq!(
            (&h[IF_MATCH], &h[IF_RANGE]),
            (&HeaderValue::from_static("*"), &HeaderValue::from_static("Sat, 01 Jan 2000 00:00:00 GMT"))
        );
        let mut h = HeaderMap::new();
        h.insert(IF_RANGE, HeaderValue::from_str(&ours.header_value()).unwrap());
        tags.restore(&mut h, &ResourceKey::new("/other"), ListLimits::default());
        assert_eq!(h[IF_RANGE], ours.header_value().as_str());
        let weak = StrongTag::of(b"weak").header_value();
        let mut h = HeaderMap::new();
        h.insert(IF_MATCH, HeaderValue::from_str(&weak).unwrap());
        tags.restore(&mut h, &r, ListLimits::default());
        assert_eq!(h[IF_MATCH], weak.as_str(), "a weak inner tag is never put back");
    }

    #[test]
    fn passed_through_responses_get_the_layers_tag_back() {
        let tags = InnerTags::new();
        let r = ResourceKey::new("/doc");
        let ours = StrongTag::of(b"v1 bytes");
        tags.remember(&r, &ours, &HeaderValue::from_static("\"5f-1a\""));
        let mut h = HeaderMap::new();
        h.insert(ETAG, HeaderValue::from_static("\"5f-1a\""));
        tags.retag(&mut h, &ResourceKey::new("/other"));
        assert_eq!(h[ETAG], "\"5f-1a\"", "another resource's");
        tags.retag(&mut h, &r);
        assert_eq!(h[ETAG], ours.header_value().as_str());
        let mut h = HeaderMap::new();
        h.insert(ETAG, HeaderValue::from_static("\"unknown\""));
        tags.retag(&mut h, &r);
        assert_eq!(h[ETAG], "\"unknown\"");
        // The way back, gone while the way in stays, is put back by the next response.
        tags.ours.invalidate_all();
        tags.remember(&r, &ours, &HeaderValue::from_static("\"5f-1a\""));
        let mut h = HeaderMap::new();
        h.insert(ETAG, HeaderValue::from_static("\"5f-1a\""));
        tags.retag(&mut h, &r);
        assert_eq!(h[ETAG], ours.header_value().as_str());
    }
}
