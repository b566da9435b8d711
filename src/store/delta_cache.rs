//! Computed deltas, so that a popular transition is computed once.

use super::{ResourceKey, StrongTag};
use bytes::Bytes;
use moka::future::Cache;
use std::future::Future;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

/// What a computed delta is keyed by: the resource, its base, its target, and the
/// manipulations applied in order (for example `vcdiff` or `vcdiff, gzip`). The resource is
/// part of the key because tags the layer trusts from an inner service need only be unique
/// within one resource.
///
/// ```
/// use tower_delta::store::{DeltaKey, ResourceKey, StrongTag};
///
/// let key = DeltaKey::new(ResourceKey::new("/m"), StrongTag::of(b"v1"), StrongTag::of(b"v2"), "vcdiff, gzip");
/// assert_eq!(key.manipulations(), "vcdiff, gzip");
/// ```
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct DeltaKey {
    resource: ResourceKey,
    base: StrongTag,
    target: StrongTag,
    manipulations: Arc<str>,
}

impl DeltaKey {
    /// A key.
    pub fn new(
        resource: ResourceKey,
        base: StrongTag,
        target: StrongTag,
        manipulations: impl Into<Arc<str>>,
    ) -> DeltaKey {
        DeltaKey { resource, base, target, manipulations: manipulations.into() }
    }

    /// The resource both instances belong to.
    pub fn resource(&self) -> &ResourceKey {
        &self.resource
    }

    /// The base instance's tag.
    pub fn base(&self) -> &StrongTag {
        &self.base
    }

    /// The target instance's tag.
    pub fn target(&self) -> &StrongTag {
        &self.target
    }

    /// The manipulations, as the `IM` header lists them.
    pub fn manipulations(&self) -> &str {
        &self.manipulations
    }
}

/// A cache of computed deltas. `None` records a transition for which no delta is worth
/// sending (for example one no smaller than the full body), so it is not recomputed either.
pub trait DeltaCache: Clone + Send + Sync + 'static {
    /// The cached result for `key` without computing anything: `None` when not cached,
    /// `Some(None)` for a remembered decline.
    fn get(&self, key: &DeltaKey) -> impl Future<Output = Option<Option<Bytes>>> + Send;

    /// The cached result for `key`, or the result of `compute`, stored for next time.
    /// Concurrent calls for the same key should run `compute` once and share its result: the
    /// in-memory cache does so; a cache shared by several processes should at least do so
    /// within each one (two replicas may then compute one delta twice, never a wrong one).
    fn get_or_compute<F>(&self, key: DeltaKey, compute: F) -> impl Future<Output = Option<Bytes>> + Send
    where
        F: Future<Output = Option<Bytes>> + Send;

    /// Stores `value` for `key`, replacing what was there: for results computed ahead of any
    /// request (and better than an on-the-fly one).
    fn insert(&self, key: DeltaKey, value: Option<Bytes>) -> impl Future<Output = ()> + Send;
}

/// An in-process [`DeltaCache`] bounded by bytes (moka; concurrent computations of one key are
/// coalesced).
///
/// ```
/// use bytes::Bytes;
/// use tower_delta::store::{DeltaCache, DeltaKey, MemoryDeltaCache, ResourceKey, StrongTag};
///
/// # futures_lite::future::block_on(async {
/// let cache = MemoryDeltaCache::new(16 << 20);
/// let key = DeltaKey::new(ResourceKey::new("/r"), StrongTag::of(b"a"), StrongTag::of(b"b"), "vcdiff");
/// let first = cache.get_or_compute(key.clone(), async { Some(Bytes::from_static(b"delta")) }).await;
/// let again = cache.get_or_compute(key, async { unreachable!("cached") }).await;
/// assert_eq!(first, again);
/// # });
/// ```
#[derive(Clone)]
pub struct MemoryDeltaCache {
    deltas: Cache<DeltaKey, Option<Bytes>>,
    evictions: Arc<AtomicU64>,
}

impl std::fmt::Debug for MemoryDeltaCache {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MemoryDeltaCache")
            .field("bytes", &self.deltas.weighted_size())
            .field("entries", &self.deltas.entry_count())
            .finish()
    }
}

impl MemoryDeltaCache {
    /// A cache holding at most `max_bytes` of deltas (plus a small overhead per entry).
    pub fn new(max_bytes: u64) -> Self {
        let evictions = Arc::new(AtomicU64::new(0));
        let counted = evictions.clone();
        let deltas = Cache::builder()
            .max_capacity(max_bytes)
            .weigher(|k: &DeltaKey, v: &Option<Bytes>| {
                // The key's strings count too: a remembered decline is mostly key.
                let len = v.as_ref().map_or(0, Bytes::len)
                    + k.resource.as_str().len()
                    + k.base.as_str().len()
                    + k.target.as_str().len()
                    + k.manipulations.len();
                u32::try_from(len).unwrap_or(u32::MAX).saturating_add(256)
            })
            .eviction_listener(move |_, _, cause| {
                if cause.was_evicted() {
                    counted.fetch_add(1, Ordering::Relaxed);
                }
            })
            .build();
        MemoryDeltaCache { deltas, evictions }
    }

    /// Entries dropped to stay within the byte bound since the cache was built.
    ///
    /// ```
    /// assert_eq!(tower_delta::store::MemoryDeltaCache::new(1 << 20).evictions(), 0);
    /// ```
    pub fn evictions(&self) -> u64 {
        self.evictions.load(Ordering::Relaxed)
    }

    /// Runs pending evictions now (moka otherwise does this lazily), so that
    /// [`weighted_size`](Self::weighted_size) is current.
    pub async fn run_pending_tasks(&self) {
        self.deltas.run_pending_tasks().await;
    }

    /// Bytes currently held, as of the last maintenance pass.
    pub fn weighted_size(&self) -> u64 {
        self.deltas.weighted_size()
    }
}

impl DeltaCache for MemoryDeltaCache {
    async fn get(&self, key: &DeltaKey) -> Option<Option<Bytes>> {
        self.deltas.get(key).await
    }

    async fn get_or_compute<F>(&self, key: DeltaKey, compute: F) -> Option<Bytes>
    where
        F: Future<Output = Option<Bytes>> + Send,
    {
        self.deltas.get_with(key, compute).await
    }

    async fn insert(&self, key: DeltaKey, value: Option<Bytes>) {
        self.deltas.insert(key, value).await;
    }
}

/// The keys being computed now: a request for one of them waits for that computation
/// without taking an encoder permit of its own.
pub(crate) type ComputingSet = std::sync::Arc<std::sync::Mutex<std::collections::HashSet<DeltaKey>>>;

/// Marks a delta (or any computed body kept in a [`DeltaCache`]) as being computed for as
/// long as it lives: unmarked when the computation ends, however it ends.
pub(crate) struct Computing {
    set: ComputingSet,
    key: DeltaKey,
}

impl Computing {
    pub(crate) fn mark(set: ComputingSet, key: DeltaKey) -> Computing {
        if let Ok(mut s) = set.lock() {
            s.insert(key.clone());
        }
        Computing { set, key }
    }
}

impl Drop for Computing {
    fn drop(&mut self) {
        if let Ok(mut s) = self.set.lock() {
            s.remove(&self.key);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use futures_lite::future::block_on;
    use std::sync::atomic::{AtomicUsize, Ordering};

    #[test]
    fn declined_transitions_are_remembered() {
        block_on(async {
            let cache = MemoryDeltaCache::new(1 << 20);
            let key = DeltaKey::new(ResourceKey::new("/r"), StrongTag::of(b"a"), StrongTag::of(b"b"), "vcdiff");
            let runs = AtomicUsize::new(0);
            for _ in 0..3 {
                let got = cache
                    .get_or_compute(key.clone(), async {
                        runs.fetch_add(1, Ordering::SeqCst);
                        None
                    })
                    .await;
                assert_eq!(got, None);
            }
            assert_eq!(runs.load(Ordering::SeqCst), 1);
        });
    }

    #[test]
    fn keys_differ_by_manipulations() {
        block_on(async {
            let cache = MemoryDeltaCache::new(1 << 20);
            let (a, b) = (StrongTag::of(b"a"), StrongTag::of(b"b"));
            let plain = cache
                .get_or_compute(DeltaKey::new(ResourceKey::new("/r"), a.clone(), b.clone(), "vcdiff"), async {
                    Some(Bytes::from_static(b"1"))
                })
                .await;
            let gz = cache
                .get_or_compute(DeltaKey::new(ResourceKey::new("/r"), a, b, "vcdiff, gzip"), async {
                    Some(Bytes::from_static(b"2"))
                })
                .await;
            assert_ne!(plain, gz);
        });
    }

    #[test]
    fn insert_replaces_a_computed_result() {
        block_on(async {
            let cache = MemoryDeltaCache::new(1 << 20);
            let key = DeltaKey::new(ResourceKey::new("/r"), StrongTag::of(b"a"), StrongTag::of(b"b"), "dcb");
            cache.get_or_compute(key.clone(), async { Some(Bytes::from_static(b"on the fly")) }).await;
            cache.insert(key.clone(), Some(Bytes::from_static(b"better"))).await;
            assert_eq!(cache.get(&key).await, Some(Some(Bytes::from_static(b"better"))));
            let again = cache.get_or_compute(key, async { unreachable!("cached") }).await;
            assert_eq!(again.as_deref(), Some(&b"better"[..]));
        });
    }

    #[test]
    fn concurrent_requests_compute_once() {
        let cache = MemoryDeltaCache::new(1 << 20);
        let key = DeltaKey::new(ResourceKey::new("/r"), StrongTag::of(b"a"), StrongTag::of(b"b"), "vcdiff");
        let runs = Arc::new(AtomicUsize::new(0));
        let threads: Vec<_> = (0..8)
            .map(|_| {
                let (cache, key, runs) = (cache.clone(), key.clone(), runs.clone());
                std::thread::spawn(move || {
                    block_on(cache.get_or_compute(key, async move {
                        runs.fetch_add(1, Ordering::SeqCst);
                        std::thread::sleep(std::time::Duration::from_millis(50));
                        Some(Bytes::from_static(b"delta"))
                    }))
                })
            })
            .collect();
        for t in threads {
            assert_eq!(t.join().unwrap(), Some(Bytes::from_static(b"delta")));
        }
        assert_eq!(runs.load(Ordering::SeqCst), 1);
    }
}
