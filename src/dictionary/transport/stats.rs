//! Counters of the layer's decisions, for logs and metrics.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

#[derive(Debug, Default)]
pub(crate) struct Counters {
    pub(crate) requests: AtomicU64,
    pub(crate) passthrough: AtomicU64,
    pub(crate) registered: AtomicU64,
    pub(crate) dcz: AtomicU64,
    pub(crate) dcb: AtomicU64,
    pub(crate) plain: AtomicU64,
    pub(crate) dictionary_misses: AtomicU64,
    pub(crate) refused: AtomicU64,
    pub(crate) declined: AtomicU64,
    pub(crate) encodings_computed: AtomicU64,
    pub(crate) prepared: AtomicU64,
    pub(crate) bytes_saved: AtomicU64,
}

impl Counters {
    pub(crate) fn add(counter: &AtomicU64, n: u64) {
        counter.fetch_add(n, Ordering::Relaxed);
    }
}

/// A handle on the dictionary layer's counters, shared by every clone of the layer.
///
/// ```
/// use tower_delta::dictionary::DictionaryLayer;
///
/// let stats = DictionaryLayer::new().stats();
/// assert_eq!(stats.snapshot().dcz, 0);
/// ```
#[derive(Debug, Clone, Default)]
pub struct DictionaryStats(pub(crate) Arc<Counters>);

/// The dictionary layer's counters at one moment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[non_exhaustive]
pub struct DictionarySnapshot {
    /// Requests seen.
    pub requests: u64,
    /// Responses passed through untouched (not eligible).
    pub passthrough: u64,
    /// Responses kept as dictionaries.
    pub registered: u64,
    /// Responses sent `dcz`.
    pub dcz: u64,
    /// Responses sent `dcb`.
    pub dcb: u64,
    /// Responses compressed without a dictionary (`br`, `zstd` or `gzip`), with
    /// [`plain_compression`](super::DictionaryLayer::plain_compression) on.
    pub plain: u64,
    /// Requests naming a dictionary the store does not hold.
    pub dictionary_misses: u64,
    /// Requests offering a dictionary that the secure-context or CORS rules refused.
    pub refused: u64,
    /// Compressions not sent because they were no smaller than the body.
    pub declined: u64,
    /// Compressions computed (the rest came from the cache).
    pub encodings_computed: u64,
    /// Pairs compressed ahead of requests by [`DictionaryLayer::prepare`](super::DictionaryLayer::prepare).
    pub prepared: u64,
    /// Body bytes not sent thanks to dictionary compression.
    pub bytes_saved: u64,
}

impl DictionaryStats {
    /// The current values.
    pub fn snapshot(&self) -> DictionarySnapshot {
        let c = &self.0;
        let get = |a: &AtomicU64| a.load(Ordering::Relaxed);
        DictionarySnapshot {
            requests: get(&c.requests),
            passthrough: get(&c.passthrough),
            registered: get(&c.registered),
            dcz: get(&c.dcz),
            dcb: get(&c.dcb),
            plain: get(&c.plain),
            dictionary_misses: get(&c.dictionary_misses),
            refused: get(&c.refused),
            declined: get(&c.declined),
            encodings_computed: get(&c.encodings_computed),
            prepared: get(&c.prepared),
            bytes_saved: get(&c.bytes_saved),
        }
    }
}
