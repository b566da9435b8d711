//! Dictionaries clients may hold (RFC 9842), by the SHA-256 of their bytes.

use super::StrongTag;
use bytes::Bytes;
use moka::future::Cache;
use std::future::Future;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

/// Dictionaries a client may name in `Available-Dictionary`, keyed by [`StrongTag::of`] their
/// bytes: the SHA-256 the client sends, so the key alone proves which bytes are meant and
/// replicas sharing a store can never disagree about a key.
///
/// Implementations must be cheap to clone and must only ever return the bytes inserted under
/// a key (a wrong dictionary would make a body the client cannot decode; RFC 9842 clients
/// reject it, but the response is lost).
pub trait DictionaryStore: Clone + Send + Sync + 'static {
    /// The dictionary whose SHA-256 is `hash`, if held.
    fn get(&self, hash: &StrongTag) -> impl Future<Output = Option<Bytes>> + Send;

    /// Keeps `dictionary` under `hash`, which the caller computed as [`StrongTag::of`] it. The
    /// store may drop it at any time to stay within its bounds.
    fn insert(&self, hash: StrongTag, dictionary: Bytes) -> impl Future<Output = ()> + Send;
}

/// An in-process [`DictionaryStore`] bounded by bytes and by time since last use (moka).
///
/// ```
/// use bytes::Bytes;
/// use tower_delta::store::{DictionaryStore, MemoryDictionaryStore, StrongTag};
///
/// # futures_lite::future::block_on(async {
/// let store = MemoryDictionaryStore::new(32 << 20);
/// let lod = Bytes::from_static(b"<X3D>...</X3D>");
/// store.insert(StrongTag::of(&lod), lod.clone()).await;
/// assert_eq!(store.get(&StrongTag::of(&lod)).await, Some(lod));
/// # });
/// ```
#[derive(Clone)]
pub struct MemoryDictionaryStore {
    dictionaries: Cache<StrongTag, Bytes>,
    evictions: Arc<AtomicU64>,
}

impl std::fmt::Debug for MemoryDictionaryStore {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MemoryDictionaryStore")
            .field("bytes", &self.dictionaries.weighted_size())
            .field("entries", &self.dictionaries.entry_count())
            .finish()
    }
}

impl Default for MemoryDictionaryStore {
    /// 64 MiB, entries dropped after a day unused.
    fn default() -> Self {
        MemoryDictionaryStore::new(64 << 20)
    }
}

impl MemoryDictionaryStore {
    /// A store holding at most `max_bytes` of dictionaries; an entry unused for a day goes.
    pub fn new(max_bytes: u64) -> Self {
        MemoryDictionaryStore::with_idle_time(max_bytes, Duration::from_secs(24 * 3600))
    }

    /// A store holding at most `max_bytes`, dropping entries unused for `idle`.
    ///
    /// ```
    /// use std::time::Duration;
    /// use tower_delta::store::MemoryDictionaryStore;
    ///
    /// let store = MemoryDictionaryStore::with_idle_time(8 << 20, Duration::from_secs(600));
    /// # let _ = store;
    /// ```
    pub fn with_idle_time(max_bytes: u64, idle: Duration) -> Self {
        let evictions = Arc::new(AtomicU64::new(0));
        let counted = evictions.clone();
        let dictionaries = Cache::builder()
            .max_capacity(max_bytes)
            .time_to_idle(idle)
            .weigher(|_: &StrongTag, v: &Bytes| u32::try_from(v.len()).unwrap_or(u32::MAX).saturating_add(128))
            .eviction_listener(move |_, _, cause| {
                if cause.was_evicted() {
                    counted.fetch_add(1, Ordering::Relaxed);
                }
            })
            .build();
        MemoryDictionaryStore { dictionaries, evictions }
    }

    /// Dictionaries dropped for space or idleness since the store was built.
    ///
    /// ```
    /// assert_eq!(tower_delta::store::MemoryDictionaryStore::new(1 << 20).evictions(), 0);
    /// ```
    pub fn evictions(&self) -> u64 {
        self.evictions.load(Ordering::Relaxed)
    }

    /// Runs pending evictions now (moka otherwise does this lazily), so that
    /// [`weighted_size`](Self::weighted_size) is current.
    pub async fn run_pending_tasks(&self) {
        self.dictionaries.run_pending_tasks().await;
    }

    /// Bytes currently held, as of the last maintenance pass.
    pub fn weighted_size(&self) -> u64 {
        self.dictionaries.weighted_size()
    }
}

impl DictionaryStore for MemoryDictionaryStore {
    async fn get(&self, hash: &StrongTag) -> Option<Bytes> {
        self.dictionaries.get(hash).await
    }

    async fn insert(&self, hash: StrongTag, dictionary: Bytes) {
        // Re-inserting a held dictionary would only reset its weight bookkeeping.
        if !self.dictionaries.contains_key(&hash) {
            self.dictionaries.insert(hash, dictionary).await;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use futures_lite::future::block_on;

    #[test]
    fn bounded_by_bytes() {
        block_on(async {
            let store = MemoryDictionaryStore::new(10_000);
            for i in 0..100u8 {
                let d = Bytes::from(vec![i; 1000]);
                store.insert(StrongTag::of(&d), d).await;
            }
            store.dictionaries.run_pending_tasks().await;
            assert!(store.weighted_size() <= 10_000, "{}", store.weighted_size());
            assert!(store.dictionaries.entry_count() < 100);
            assert!(store.evictions() > 0);
        });
    }
}
