//! Counters of the layer's decisions, for logs and metrics.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

#[derive(Debug, Default)]
pub(crate) struct Counters {
    pub(crate) requests: AtomicU64,
    pub(crate) passthrough: AtomicU64,
    pub(crate) full: AtomicU64,
    pub(crate) delta: AtomicU64,
    pub(crate) not_modified: AtomicU64,
    pub(crate) not_acceptable: AtomicU64,
    pub(crate) bytes_saved: AtomicU64,
    pub(crate) base_hits: AtomicU64,
    pub(crate) base_misses: AtomicU64,
    pub(crate) deltas_computed: AtomicU64,
    pub(crate) delta_cache_hits: AtomicU64,
}

impl Counters {
    pub(crate) fn add(counter: &AtomicU64, n: u64) {
        counter.fetch_add(n, Ordering::Relaxed);
    }
}

/// A handle on the layer's counters, shared by every clone of the layer and its services.
///
/// ```
/// use tower_delta::delta::DeltaLayer;
///
/// let layer = DeltaLayer::new();
/// let stats = layer.stats();
/// assert_eq!(stats.snapshot().requests, 0);
/// ```
#[derive(Debug, Clone, Default)]
pub struct DeltaStats(pub(crate) Arc<Counters>);

/// The counters at one moment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[non_exhaustive]
pub struct StatsSnapshot {
    /// Requests seen.
    pub requests: u64,
    /// Responses passed through untouched (not eligible).
    pub passthrough: u64,
    /// Eligible responses sent whole (200, or HEAD).
    pub full: u64,
    /// 226 responses.
    pub delta: u64,
    /// 304 responses produced by the layer.
    pub not_modified: u64,
    /// 406 responses produced by the layer.
    pub not_acceptable: u64,
    /// Body bytes not sent thanks to 226 responses (a resumed range of a delta counts
    /// nothing more: its saving was counted when the delta was first sent).
    pub bytes_saved: u64,
    /// Delta requests with a usable offered base: held in the instance store, or with its
    /// delta (or decline) to the current instance cached.
    pub base_hits: u64,
    /// Delta requests none of whose strong tags was in the store.
    pub base_misses: u64,
    /// Deltas computed.
    pub deltas_computed: u64,
    /// Deltas (or declines) served from the delta cache.
    pub delta_cache_hits: u64,
}

impl DeltaStats {
    /// The current values.
    pub fn snapshot(&self) -> StatsSnapshot {
        let c = &self.0;
        let get = |a: &AtomicU64| a.load(Ordering::Relaxed);
        StatsSnapshot {
            requests: get(&c.requests),
            passthrough: get(&c.passthrough),
            full: get(&c.full),
            delta: get(&c.delta),
            not_modified: get(&c.not_modified),
            not_acceptable: get(&c.not_acceptable),
            bytes_saved: get(&c.bytes_saved),
            base_hits: get(&c.base_hits),
            base_misses: get(&c.base_misses),
            deltas_computed: get(&c.deltas_computed),
            delta_cache_hits: get(&c.delta_cache_hits),
        }
    }
}
