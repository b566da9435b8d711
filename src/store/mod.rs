//! Where the delta layer keeps what it has served: earlier *instances* of resources (the
//! bases deltas are computed from) and the *deltas* computed between them.
//!
//! Everything a store holds is addressed by strong entity tag, and instances additionally by
//! the resource they belong to (RFC 3229 §10.3 only allows deltas between instances of the
//! same resource). The RFC 9842 layer keeps the dictionaries clients may hold in a
//! [`DictionaryStore`], keyed by the same tag of their bytes (the SHA-256 clients name them
//! by). The stores are traits so that replicas can later share them (for example through
//! Redis); [`MemoryStore`], [`MemoryDeltaCache`] and [`MemoryDictionaryStore`] are the
//! embedded defaults, bounded by bytes.
//!
//! ```
//! use bytes::Bytes;
//! use tower_delta::store::{InstanceStore, MemoryStore, ResourceKey, StrongTag};
//!
//! # futures_lite::future::block_on(async {
//! let store = MemoryStore::builder().max_bytes(1 << 20).build();
//! let resource = ResourceKey::new("/models/bunny/lod");
//! let body = Bytes::from_static(b"<X3D>...</X3D>");
//! let tag = StrongTag::of(&body);
//! store.insert(&resource, &tag, body.clone()).await;
//! assert_eq!(store.get(&resource, &tag).await, Some(body));
//! // Another resource cannot use it as a base.
//! assert_eq!(store.get(&ResourceKey::new("/other"), &tag).await, None);
//! # });
//! ```

mod delta_cache;
mod dictionary;
mod fields;
mod memory;
mod tag;

pub(crate) use delta_cache::{Computing, ComputingSet};
pub use delta_cache::{DeltaCache, DeltaKey, MemoryDeltaCache};
pub use dictionary::{DictionaryStore, MemoryDictionaryStore};
pub use fields::InstanceFields;
pub use memory::{MemoryStore, MemoryStoreBuilder};
pub(crate) use tag::ContentHash;
pub use tag::{ResourceKey, StrongTag};

use bytes::Bytes;
use std::future::Future;

/// Earlier instances of resources, by resource and strong entity tag.
///
/// Implementations must be cheap to clone (share state behind an `Arc`) and must never return
/// bytes other than those inserted under the same key: a wrong base would make a 226 that the
/// client reconstructs into something other than what a 200 would have carried.
pub trait InstanceStore: Clone + Send + Sync + 'static {
    /// The instance of `resource` whose strong tag is `tag`, if still held.
    fn get(&self, resource: &ResourceKey, tag: &StrongTag) -> impl Future<Output = Option<Bytes>> + Send;

    /// Keeps `body` as the instance of `resource` tagged `tag`. The store may drop it (or
    /// older instances) at any time to stay within its bounds.
    fn insert(&self, resource: &ResourceKey, tag: &StrongTag, body: Bytes) -> impl Future<Output = ()> + Send;

    /// Keeps `body` as [`insert`](Self::insert) does, with the header fields it was served
    /// with, which the delta layer consults before answering against it. The default drops
    /// the fields; the layer then answers as if it had none to consult (a store shared by
    /// replicas should keep them).
    fn insert_with_fields(
        &self,
        resource: &ResourceKey,
        tag: &StrongTag,
        body: Bytes,
        fields: InstanceFields,
    ) -> impl Future<Output = ()> + Send {
        let _ = fields;
        self.insert(resource, tag, body)
    }

    /// The fields the instance of `resource` tagged `tag` was kept with, if held and kept
    /// with fields.
    fn fields(&self, resource: &ResourceKey, tag: &StrongTag) -> impl Future<Output = Option<InstanceFields>> + Send {
        let _ = (resource, tag);
        std::future::ready(None)
    }

    /// [`newest`](Self::newest) with the fields it was kept with. The layer calls this on
    /// every response, so a store that can answer in one lookup should override it.
    fn newest_with_fields(
        &self,
        resource: &ResourceKey,
    ) -> impl Future<Output = Option<(StrongTag, Bytes, Option<InstanceFields>)>> + Send {
        async move {
            let (tag, body) = self.newest(resource).await?;
            let fields = self.fields(resource, &tag).await;
            Some((tag, body, fields))
        }
    }

    /// Forgets the instance of `resource` tagged `tag`, if held. A client calls this when a
    /// delta against it could not be used, so that it is not offered again.
    fn remove(&self, resource: &ResourceKey, tag: &StrongTag) -> impl Future<Output = ()> + Send;

    /// Tags of the instances held for `resource`, newest first (possibly including some
    /// already evicted: callers must treat a later `get` miss as normal). A client uses this
    /// to offer its bases in If-None-Match.
    fn recent_tags(&self, resource: &ResourceKey) -> impl Future<Output = Vec<StrongTag>> + Send;

    /// The newest instance held for `resource` and its tag. The layer compares each response
    /// with it, so that an unchanged instance is neither hashed nor stored again; a store
    /// that can answer in one lookup should override this.
    fn newest(&self, resource: &ResourceKey) -> impl Future<Output = Option<(StrongTag, Bytes)>> + Send {
        async move {
            let tag = self.recent_tags(resource).await.into_iter().next()?;
            let body = self.get(resource, &tag).await?;
            Some((tag, body))
        }
    }
}
