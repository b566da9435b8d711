//! The client layer: configuration and counters.

use super::service::DeltaClient;
use crate::store::{InstanceStore, MemoryStore};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

#[derive(Debug, Default)]
pub(crate) struct Counters {
    pub(crate) offered: AtomicU64,
    pub(crate) reconstructed: AtomicU64,
    pub(crate) not_modified: AtomicU64,
    pub(crate) full: AtomicU64,
    pub(crate) bytes_received: AtomicU64,
    pub(crate) bytes_delivered: AtomicU64,
    pub(crate) resent: AtomicU64,
}

impl Counters {
    pub(crate) fn add(c: &AtomicU64, n: u64) {
        c.fetch_add(n, Ordering::Relaxed);
    }
}

/// Counters of a [`DeltaClientLayer`].
#[derive(Debug, Clone, Default)]
pub struct ClientStats(pub(crate) Arc<Counters>);

/// The counters at one moment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[non_exhaustive]
pub struct ClientStatsSnapshot {
    /// Requests that offered held instances as bases.
    pub offered: u64,
    /// 226 responses turned into 200s.
    pub reconstructed: u64,
    /// 304 responses (to our own offers) answered from the store.
    pub not_modified: u64,
    /// Full 200 responses kept.
    pub full: u64,
    /// Body bytes received from the server.
    pub bytes_received: u64,
    /// Body bytes delivered to the caller.
    pub bytes_delivered: u64,
    /// Requests sent a second time without offers, because the answer to them could not be
    /// used (a delta that did not decode or match its ETag, a 304 naming none of them, ...);
    /// the offered instances are then forgotten.
    pub resent: u64,
}

impl ClientStats {
    /// The current values.
    pub fn snapshot(&self) -> ClientStatsSnapshot {
        let c = &self.0;
        let get = |a: &AtomicU64| a.load(Ordering::Relaxed);
        ClientStatsSnapshot {
            offered: get(&c.offered),
            reconstructed: get(&c.reconstructed),
            not_modified: get(&c.not_modified),
            full: get(&c.full),
            bytes_received: get(&c.bytes_received),
            bytes_delivered: get(&c.bytes_delivered),
            resent: get(&c.resent),
        }
    }
}

/// Makes an HTTP client delta-aware: GET requests offer up to `max_offered` held instances of
/// the same URL (`A-IM: vcdiff, gzip, deflate` and `If-None-Match`), and responses are turned
/// back into plain 200s. Requests that already carry `A-IM`, a condition of their own or `Range`
/// are left alone.
///
/// ```
/// use tower_delta::client::DeltaClientLayer;
/// use tower_delta::store::MemoryStore;
///
/// let default = DeltaClientLayer::new(); // 64 MiB of instances, bodies up to 8 MiB, 4 offered
/// let custom = DeltaClientLayer::new()
///     .with_store(MemoryStore::builder().max_bytes(16 << 20).build())
///     .max_body(1 << 20)
///     .max_offered(2);
/// # let _ = (default, custom);
/// ```
#[derive(Debug, Clone)]
pub struct DeltaClientLayer<S = MemoryStore> {
    pub(crate) store: S,
    pub(crate) max_body: u64,
    pub(crate) max_offered: usize,
    pub(crate) stats: ClientStats,
    /// The representation headers each held instance arrived with (by resource and tag): a
    /// 304 carries only a few, and the 200 made from it needs the rest (RFC 9111 §4.3.4).
    pub(crate) heads: Heads,
}

/// What is kept per instance besides its bytes, bounded by count; an instance whose entry was
/// evicted is still answered, with the headers the 304 or 226 carried.
pub(crate) type Heads = moka::future::Cache<(crate::store::ResourceKey, crate::store::StrongTag), std::sync::Arc<Held>>;

/// An instance's headers, and whether its tag is the SHA-256 of its bytes.
#[derive(Debug)]
pub(crate) struct Held {
    pub(crate) headers: http::HeaderMap,
    /// The server tags instances by content (as tower-delta does), so a reconstruction can be
    /// checked against the tag it comes with. Other 256-bit hashes in base64url (BLAKE3,
    /// SHA3-256) look the same and cannot be checked.
    pub(crate) hashed: bool,
}

/// Bytes of instance headers kept (names, values and a per-field overhead): a server can send
/// hundreds of kilobytes of headers with every new tag.
const MAX_HEAD_BYTES: u64 = 8 << 20;

/// The store of instance headers, weighed by their bytes.
fn heads() -> Heads {
    moka::future::Cache::builder()
        .max_capacity(MAX_HEAD_BYTES)
        .weigher(|k: &(crate::store::ResourceKey, crate::store::StrongTag), held: &std::sync::Arc<Held>| {
            let fields: usize = held.headers.iter().map(|(n, v)| n.as_str().len() + v.len() + 32).sum();
            u32::try_from(fields + k.0.as_str().len() + k.1.as_str().len() + 64).unwrap_or(u32::MAX)
        })
        .build()
}

impl Default for DeltaClientLayer {
    fn default() -> Self {
        DeltaClientLayer {
            store: MemoryStore::new(),
            max_body: 8 << 20,
            max_offered: 4,
            stats: ClientStats::default(),
            heads: heads(),
        }
    }
}

impl DeltaClientLayer {
    /// A client layer with an in-memory store and default limits.
    pub fn new() -> Self {
        Self::default()
    }
}

impl<S> DeltaClientLayer<S> {
    /// Keep instances in `store`.
    pub fn with_store<S2: InstanceStore>(self, store: S2) -> DeltaClientLayer<S2> {
        DeltaClientLayer {
            store,
            max_body: self.max_body,
            max_offered: self.max_offered,
            stats: self.stats,
            heads: self.heads,
        }
    }

    /// Largest body kept, and largest reconstruction accepted (default 8 MiB).
    pub fn max_body(mut self, bytes: u64) -> Self {
        self.max_body = bytes;
        self
    }

    /// How many held instances a request offers as bases, newest first (default 4).
    pub fn max_offered(mut self, n: usize) -> Self {
        self.max_offered = n;
        self
    }

    /// Counters of what the client did.
    pub fn stats(&self) -> ClientStats {
        self.stats.clone()
    }
}

impl<Inner, S: Clone> tower_layer::Layer<Inner> for DeltaClientLayer<S> {
    type Service = DeltaClient<Inner, S>;

    fn layer(&self, inner: Inner) -> Self::Service {
        DeltaClient { inner, layer: self.clone() }
    }
}
