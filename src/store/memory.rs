//! The embedded instance store: moka, weighted by bytes.

use super::{InstanceFields, InstanceStore, ResourceKey, StrongTag};
use bytes::Bytes;
use moka::future::Cache;
use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, Weak};
use std::time::{Duration, Instant};

/// Bytes charged per entry on top of its body and key, for bookkeeping.
const ENTRY_OVERHEAD: u32 = 128;
/// Budget per tracked resource in the per-resource tag lists: a typical key plus overhead...
const RECENT_BYTES_PER_RESOURCE: u64 = 256;
/// ...plus this per tag a list can hold (a 43-character tag in its `Arc`, and its slot): a
/// list is weighed full, as it soon is.
const TAG_BYTES: u64 = 80;

/// A resource's tag list.
#[derive(Default)]
struct Recent {
    /// Oldest first.
    tags: VecDeque<StrongTag>,
    /// The body of the last tag in `tags` while `instances` holds it, its fields, and when it
    /// was stored. The eviction listener clears it, so it never keeps memory the byte bound
    /// gave back (for longer than moka takes to run the listener).
    newest: Option<(Bytes, Option<InstanceFields>, Instant)>,
}

/// An instance as `instances` holds it: with the list that names it, for the eviction
/// listener to clear its `newest` (weak: the list may be evicted first).
#[derive(Clone)]
struct Held {
    body: Bytes,
    /// `None` when inserted without fields.
    fields: Option<InstanceFields>,
    list: Weak<Mutex<Recent>>,
}

/// An in-process [`InstanceStore`] bounded by total bytes, instances per resource and age.
///
/// ```
/// use std::time::Duration;
/// use tower_delta::store::MemoryStore;
///
/// let default = MemoryStore::new(); // 64 MiB, 8 instances per resource, 1 hour
/// let custom = MemoryStore::builder()
///     .max_bytes(256 << 20)
///     .max_instances_per_resource(4)
///     .time_to_live(Duration::from_secs(600))
///     .build();
/// # let _ = (default, custom);
/// ```
#[derive(Clone)]
pub struct MemoryStore {
    instances: Cache<(ResourceKey, StrongTag), Held>,
    /// Tags held per resource, oldest first, to enforce the per-resource bound; and the newest
    /// instance, so that the check every response makes is one lookup.
    recent: Cache<ResourceKey, Arc<Mutex<Recent>>>,
    time_to_live: Option<Duration>,
    per_resource: usize,
    evictions: Arc<AtomicU64>,
}

impl std::fmt::Debug for MemoryStore {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MemoryStore")
            .field("bytes", &self.instances.weighted_size())
            .field("instances", &self.instances.entry_count())
            .field("per_resource", &self.per_resource)
            .finish()
    }
}

impl Default for MemoryStore {
    fn default() -> Self {
        MemoryStore::builder().build()
    }
}

impl MemoryStore {
    /// A store with the default bounds.
    pub fn new() -> Self {
        Self::default()
    }

    /// A builder for custom bounds.
    pub fn builder() -> MemoryStoreBuilder {
        MemoryStoreBuilder::default()
    }

    /// Bytes currently held (bodies plus a fixed overhead per entry), as of the last
    /// maintenance pass.
    pub fn weighted_size(&self) -> u64 {
        self.instances.weighted_size()
    }

    /// Instances dropped to stay within the bounds (bytes, age, instances per resource) or
    /// removed, since the store was built. Replacing an instance by itself is not counted.
    ///
    /// ```
    /// assert_eq!(tower_delta::store::MemoryStore::new().evictions(), 0);
    /// ```
    pub fn evictions(&self) -> u64 {
        self.evictions.load(Ordering::Relaxed)
    }

    /// Inserts an instance, evicting the resource's oldest past the per-resource bound.
    async fn put(&self, resource: &ResourceKey, tag: &StrongTag, body: Bytes, fields: Option<InstanceFields>) {
        let list = self.recent.get_with(resource.clone(), async { Arc::default() }).await;
        let evicted: Vec<StrongTag> = {
            // A poisoned lock only means another insert panicked mid-update; the list is still
            // a valid (if slightly stale) record of tags.
            let mut recent = list.lock().unwrap_or_else(|e| e.into_inner());
            recent.tags.retain(|t| t != tag);
            recent.tags.push_back(tag.clone());
            recent.newest = Some((body.clone(), fields.clone(), Instant::now()));
            let excess = recent.tags.len().saturating_sub(self.per_resource);
            recent.tags.drain(..excess).collect()
        };
        for old in evicted {
            self.instances.invalidate(&(resource.clone(), old)).await;
        }
        self.instances
            .insert((resource.clone(), tag.clone()), Held { body, fields, list: Arc::downgrade(&list) })
            .await;
    }

    /// Runs pending evictions now (moka otherwise does this lazily).
    pub async fn run_pending_tasks(&self) {
        self.instances.run_pending_tasks().await;
        self.recent.run_pending_tasks().await;
    }
}

impl InstanceStore for MemoryStore {
    async fn get(&self, resource: &ResourceKey, tag: &StrongTag) -> Option<Bytes> {
        self.instances.get(&(resource.clone(), tag.clone())).await.map(|held| held.body)
    }

    async fn insert(&self, resource: &ResourceKey, tag: &StrongTag, body: Bytes) {
        self.put(resource, tag, body, None).await;
    }

    async fn fields(&self, resource: &ResourceKey, tag: &StrongTag) -> Option<InstanceFields> {
        self.instances.get(&(resource.clone(), tag.clone())).await.and_then(|held| held.fields)
    }

    async fn insert_with_fields(&self, resource: &ResourceKey, tag: &StrongTag, body: Bytes, fields: InstanceFields) {
        self.put(resource, tag, body, Some(fields)).await;
    }

    async fn remove(&self, resource: &ResourceKey, tag: &StrongTag) {
        if let Some(list) = self.recent.get(resource).await {
            let mut recent = list.lock().unwrap_or_else(|e| e.into_inner());
            if recent.tags.back() == Some(tag) {
                recent.newest = None;
            }
            recent.tags.retain(|t| t != tag);
        }
        self.instances.invalidate(&(resource.clone(), tag.clone())).await;
    }

    async fn recent_tags(&self, resource: &ResourceKey) -> Vec<StrongTag> {
        match self.recent.get(resource).await {
            Some(list) => list.lock().unwrap_or_else(|e| e.into_inner()).tags.iter().rev().cloned().collect(),
            None => Vec::new(),
        }
    }

    async fn newest(&self, resource: &ResourceKey) -> Option<(StrongTag, Bytes)> {
        self.newest_with_fields(resource).await.map(|(tag, body, _)| (tag, body))
    }

    async fn newest_with_fields(&self, resource: &ResourceKey) -> Option<(StrongTag, Bytes, Option<InstanceFields>)> {
        // One lookup, not two: this runs on every response.
        let list = self.recent.get(resource).await?;
        let recent = list.lock().unwrap_or_else(|e| e.into_inner());
        let (body, fields, stored) = recent.newest.as_ref()?;
        // Expired in `instances` already, though its listener may not have run yet.
        if self.time_to_live.is_some_and(|ttl| stored.elapsed() >= ttl) {
            return None;
        }
        Some((recent.tags.back()?.clone(), body.clone(), fields.clone()))
    }
}

/// Builder of [`MemoryStore`].
#[derive(Debug, Clone)]
pub struct MemoryStoreBuilder {
    max_bytes: u64,
    per_resource: usize,
    max_resources: u64,
    time_to_live: Option<Duration>,
}

impl Default for MemoryStoreBuilder {
    fn default() -> Self {
        MemoryStoreBuilder {
            max_bytes: 64 << 20,
            per_resource: 8,
            max_resources: 100_000,
            time_to_live: Some(Duration::from_secs(3600)),
        }
    }
}

impl MemoryStoreBuilder {
    /// Total bytes of instances held, their keys included (default 64 MiB). The per-resource
    /// tag lists are bounded apart, by [`MemoryStoreBuilder::max_resources`]: the store's
    /// whole ceiling is the sum (about 150 MiB at the defaults).
    pub fn max_bytes(mut self, bytes: u64) -> Self {
        self.max_bytes = bytes;
        self
    }

    /// Instances kept per resource, newest first (default 8, at least 1).
    pub fn max_instances_per_resource(mut self, n: usize) -> Self {
        self.per_resource = n.max(1);
        self
    }

    /// Resources whose instance lists are tracked (default 100,000; counted as 256 bytes
    /// each plus 80 per instance a list may hold, so long keys leave room for fewer). This
    /// bounds the lists' memory apart from [`MemoryStoreBuilder::max_bytes`]: at the defaults
    /// 100,000 × (256 + 8 × 80) bytes, about 85 MiB.
    pub fn max_resources(mut self, n: u64) -> Self {
        self.max_resources = n;
        self
    }

    /// How long an instance is kept after it was stored (default one hour).
    pub fn time_to_live(mut self, ttl: Duration) -> Self {
        self.time_to_live = Some(ttl);
        self
    }

    /// Keep instances until evicted by size.
    pub fn no_time_to_live(mut self) -> Self {
        self.time_to_live = None;
        self
    }

    /// The store.
    pub fn build(self) -> MemoryStore {
        let mut instances =
            Cache::builder().max_capacity(self.max_bytes).weigher(|k: &(ResourceKey, StrongTag), v: &Held| {
                // Keys count too: resource keys come from request URIs, which clients choose,
                // and trusted inner tags can be long.
                let fields = v.fields.as_ref().map_or(0, InstanceFields::weight);
                let len = v.body.len() + fields + k.0.as_str().len() + k.1.as_str().len();
                u32::try_from(len).unwrap_or(u32::MAX).saturating_add(ENTRY_OVERHEAD)
            });
        // Bounded by bytes of keys, not by count, for the same reason.
        let list_bytes = (self.per_resource as u64).saturating_mul(TAG_BYTES);
        let list_weight = u32::try_from(list_bytes).unwrap_or(u32::MAX).saturating_add(ENTRY_OVERHEAD);
        let mut recent = Cache::builder()
            .max_capacity(self.max_resources.saturating_mul(RECENT_BYTES_PER_RESOURCE.saturating_add(list_bytes)))
            .weigher(move |k: &ResourceKey, _v: &Arc<Mutex<Recent>>| {
                u32::try_from(k.as_str().len()).unwrap_or(u32::MAX).saturating_add(list_weight)
            });
        if let Some(ttl) = self.time_to_live {
            instances = instances.time_to_live(ttl);
            recent = recent.time_to_idle(ttl);
        }
        let evictions = Arc::new(AtomicU64::new(0));
        let counted = evictions.clone();
        // `Explicit` is the per-resource bound invalidating the oldest instance: an eviction too.
        let instances = instances.eviction_listener(move |key: Arc<(ResourceKey, StrongTag)>, held: Held, cause| {
            if cause == moka::notification::RemovalCause::Replaced {
                return;
            }
            counted.fetch_add(1, Ordering::Relaxed);
            // The list's newest body goes with the instance, unless the tag was stored again
            // since (its body is then a newer one of the same bytes).
            if let Some(list) = held.list.upgrade() {
                let mut recent = list.lock().unwrap_or_else(|e| e.into_inner());
                let same = recent.newest.as_ref().is_some_and(|(body, _, _)| body.as_ptr() == held.body.as_ptr());
                if same && recent.tags.back() == Some(&key.1) {
                    recent.newest = None;
                }
            }
        });
        MemoryStore {
            instances: instances.build(),
            recent: recent.build(),
            time_to_live: self.time_to_live,
            per_resource: self.per_resource,
            evictions,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use futures_lite::future::block_on;

    fn body(n: usize, fill: u8) -> Bytes {
        Bytes::from(vec![fill; n])
    }

    #[test]
    fn per_resource_bound_drops_the_oldest() {
        block_on(async {
            let store = MemoryStore::builder().max_instances_per_resource(2).build();
            let r = ResourceKey::new("/r");
            let tags: Vec<_> = (0..3u8).map(|i| StrongTag::of(&[i])).collect();
            for (i, t) in tags.iter().enumerate() {
                store.insert(&r, t, body(10, i as u8)).await;
            }
            assert_eq!(store.get(&r, &tags[0]).await, None);
            store.run_pending_tasks().await;
            assert_eq!(store.evictions(), 1);
            assert_eq!(store.recent_tags(&r).await, [tags[2].clone(), tags[1].clone()]);
            assert_eq!(store.get(&r, &tags[1]).await, Some(body(10, 1)));
            assert_eq!(store.get(&r, &tags[2]).await, Some(body(10, 2)));
        });
    }

    /// A store that only has the required methods, for the trait's own `newest`.
    #[derive(Clone)]
    struct Plain(MemoryStore);

    impl InstanceStore for Plain {
        async fn get(&self, resource: &ResourceKey, tag: &StrongTag) -> Option<Bytes> {
            self.0.get(resource, tag).await
        }
        async fn insert(&self, resource: &ResourceKey, tag: &StrongTag, body: Bytes) {
            self.0.insert(resource, tag, body).await;
        }
        async fn remove(&self, resource: &ResourceKey, tag: &StrongTag) {
            self.0.remove(resource, tag).await;
        }
        async fn recent_tags(&self, resource: &ResourceKey) -> Vec<StrongTag> {
            self.0.recent_tags(resource).await
        }
    }

    #[test]
    fn newest_is_the_last_inserted_and_agrees_with_the_trait_default() {
        block_on(async {
            let store = MemoryStore::builder().max_instances_per_resource(2).build();
            let plain = Plain(store.clone());
            let r = ResourceKey::new("/r");
            assert_eq!(store.newest(&r).await, None);
            assert_eq!(plain.newest(&r).await, None);
            let (a, b) = (StrongTag::of(b"a"), StrongTag::of(b"b"));
            store.insert(&r, &a, body(1, b'a')).await;
            store.insert(&r, &b, body(1, b'b')).await;
            assert_eq!(store.newest(&r).await, Some((b.clone(), body(1, b'b'))));
            store.insert(&r, &a, body(1, b'a')).await;
            assert_eq!(store.newest(&r).await, Some((a.clone(), body(1, b'a'))));
            assert_eq!(plain.newest(&r).await, store.newest(&r).await);
            assert_eq!(store.newest(&ResourceKey::new("/other")).await, None);
        });
    }

    #[test]
    fn a_removed_instance_is_neither_listed_nor_newest() {
        block_on(async {
            let store = MemoryStore::new();
            let r = ResourceKey::new("/r");
            let (a, b) = (StrongTag::of(b"a"), StrongTag::of(b"b"));
            store.insert(&r, &a, body(10, 1)).await;
            store.insert(&r, &b, body(10, 2)).await;
            store.remove(&r, &b).await;
            assert_eq!(store.get(&r, &b).await, None);
            assert_eq!(store.recent_tags(&r).await, vec![a.clone()]);
            // The older instance is not promoted to newest: the layer would take it for the
            // current one.
            assert_eq!(store.newest(&r).await, None);
            store.remove(&r, &a).await;
            assert!(store.recent_tags(&r).await.is_empty());
            assert_eq!(store.get(&r, &a).await, None);
        });
    }

    #[test]
    fn reinserting_a_tag_refreshes_it() {
        block_on(async {
            let store = MemoryStore::builder().max_instances_per_resource(2).build();
            let r = ResourceKey::new("/r");
            let (a, b, c) = (StrongTag::of(b"a"), StrongTag::of(b"b"), StrongTag::of(b"c"));
            store.insert(&r, &a, body(1, b'a')).await;
            store.insert(&r, &b, body(1, b'b')).await;
            store.insert(&r, &a, body(1, b'a')).await;
            store.insert(&r, &c, body(1, b'c')).await;
            assert!(store.get(&r, &a).await.is_some());
            assert!(store.get(&r, &b).await.is_none());
        });
    }

    #[test]
    fn the_newest_body_goes_with_an_instance_the_byte_bound_refused() {
        block_on(async {
            let store = MemoryStore::builder().max_bytes(10_000).build();
            let r = ResourceKey::new("/r");
            let large = body(20_000, 1);
            let tag = StrongTag::of(&large);
            store.insert(&r, &tag, large.clone()).await;
            store.run_pending_tasks().await;
            assert_eq!(store.get(&r, &tag).await.map(|b| b.len()), None);
            assert_eq!(store.newest(&r).await.map(|(t, b)| (t, b.len())), None);
            assert!(large.is_unique(), "nothing in the store keeps the refused body");
        });
    }

    #[test]
    fn the_newest_body_expires_with_its_instance() {
        block_on(async {
            let store = MemoryStore::builder().time_to_live(Duration::from_millis(50)).build();
            let r = ResourceKey::new("/r");
            let a = body(1000, b'a');
            let tag = StrongTag::of(&a);
            store.insert(&r, &tag, a.clone()).await;
            assert_eq!(store.newest(&r).await.map(|(t, b)| (t, b.len())), Some((tag.clone(), 1000)));
            std::thread::sleep(Duration::from_millis(60));
            assert_eq!(store.get(&r, &tag).await.map(|b| b.len()), None);
            assert_eq!(store.newest(&r).await.map(|(t, b)| (t, b.len())), None, "before the listener ran, too");
            store.run_pending_tasks().await;
            assert!(a.is_unique(), "nothing in the store keeps the expired body");
        });
    }

    #[test]
    fn total_bytes_stay_bounded() {
        block_on(async {
            let store = MemoryStore::builder().max_bytes(100_000).max_instances_per_resource(1000).build();
            let r = ResourceKey::new("/r");
            for i in 0..200u32 {
                store.insert(&r, &StrongTag::of(&i.to_le_bytes()), body(10_000, 0)).await;
            }
            store.run_pending_tasks().await;
            assert!(store.weighted_size() <= 100_000, "{}", store.weighted_size());
            assert!(store.evictions() >= 190, "{}", store.evictions());
        });
    }

    #[test]
    fn resources_do_not_share_instances() {
        block_on(async {
            let store = MemoryStore::new();
            let t = StrongTag::of(b"x");
            store.insert(&ResourceKey::new("/a"), &t, body(1, b'x')).await;
            assert!(store.get(&ResourceKey::new("/b"), &t).await.is_none());
        });
    }
}
