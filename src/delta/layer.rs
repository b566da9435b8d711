//! The layer: configuration shared by every service it wraps.

use super::predicate::{DefaultPredicate, Predicate};
use super::service::Delta;
use super::stats::DeltaStats;
use crate::negotiate::ListLimits;
use crate::store::{DeltaCache, InstanceStore, MemoryDeltaCache, MemoryStore, ResourceKey};
use std::sync::Arc;

/// Maps a request to the resource whose instances may serve as its delta bases.
pub(crate) type Scope = Arc<dyn Fn(&http::request::Parts) -> ResourceKey + Send + Sync>;

#[derive(Clone)]
pub(crate) struct Config {
    pub(crate) max_body: u64,
    pub(crate) trust_inner_etag: bool,
    pub(crate) level: u8,
    pub(crate) limits: ListLimits,
    pub(crate) retain: Option<u64>,
    /// Keep (and delta against) responses a shared cache may not store.
    pub(crate) private_bases: bool,
    pub(crate) scope: Scope,
    /// Permits for concurrent delta computations.
    pub(crate) encoders: Arc<tokio::sync::Semaphore>,
    /// Deltas being computed now: a request for one of them waits for it without a permit.
    pub(crate) computing: crate::store::ComputingSet,
    /// The inner service's tags that the layer's replaced, for If-Match and If-Range.
    pub(crate) inner_tags: super::validators::InnerTags,
}

impl std::fmt::Debug for Config {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Config")
            .field("max_body", &self.max_body)
            .field("trust_inner_etag", &self.trust_inner_etag)
            .field("level", &self.level)
            .field("limits", &self.limits)
            .field("retain", &self.retain)
            .finish_non_exhaustive()
    }
}

/// The default scope: the request URI (RFC 3229 §10.3: bases are earlier instances of the
/// same Request-URI), its authority included, so that the virtual hosts of one server keep
/// their bases apart: the target's authority when it has one, else `Host` (RFC 9112 §3.2.2).
fn uri_scope(parts: &http::request::Parts) -> ResourceKey {
    let target = parts.uri.path_and_query().map_or("/", |pq| pq.as_str());
    // The host and port, never userinfo (which would put credentials in keys and logs),
    // lower-cased as hosts compare; a Host that is not UTF-8 keeps its bytes apart. Built in
    // one allocation: this runs on every request.
    let (host, port) = match parts.uri.authority() {
        Some(a) => (std::borrow::Cow::Borrowed(a.host()), a.port().map(|p| p.as_u16())),
        None => match parts.headers.get(http::header::HOST) {
            Some(v) => (String::from_utf8_lossy(v.as_bytes()), None),
            None => (std::borrow::Cow::Borrowed(""), None),
        },
    };
    if host.is_empty() {
        // In-process requests often name no host: the key is the target alone.
        return ResourceKey::new(target);
    }
    let mut key = String::with_capacity(host.len() + 7 + target.len());
    key.extend(host.chars().map(|c| c.to_ascii_lowercase()));
    if let Some(port) = port {
        use std::fmt::Write;
        let _ = write!(key, ":{port}");
    }
    // A space between them: a target has none, so `Host: a.example/x` with `/y` is not the
    // key of `a.example` with `/x/y`.
    key.push(' ');
    key.push_str(target);
    ResourceKey::new(key)
}

/// Adds RFC 3229 delta encoding to a service: eligible GET responses get a strong ETag and
/// are remembered; a later request carrying `A-IM: vcdiff` and the tag of a remembered
/// instance gets `226 IM Used` with a VCDIFF delta instead of the whole body.
///
/// ```
/// use tower_delta::delta::DeltaLayer;
/// use tower_delta::store::{MemoryDeltaCache, MemoryStore};
///
/// // Defaults: 64 MiB of instances, 8 MiB body cap, deltas at encoder level 3.
/// let layer = DeltaLayer::new();
///
/// let tuned = DeltaLayer::new()
///     .with_store(MemoryStore::builder().max_bytes(512 << 20).build())
///     .with_delta_cache(MemoryDeltaCache::new(128 << 20))
///     .max_body(32 << 20)
///     .level(6)
///     .retain(3600);
/// # let _ = (layer, tuned);
/// ```
#[derive(Clone)]
pub struct DeltaLayer<S = MemoryStore, C = MemoryDeltaCache, P = DefaultPredicate> {
    pub(crate) config: Arc<Config>,
    pub(crate) store: S,
    pub(crate) cache: C,
    pub(crate) predicate: P,
    pub(crate) stats: DeltaStats,
}

impl<S, C, P: std::fmt::Debug> std::fmt::Debug for DeltaLayer<S, C, P> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DeltaLayer")
            .field("config", &self.config)
            .field("predicate", &self.predicate)
            .finish_non_exhaustive()
    }
}

impl Default for DeltaLayer {
    fn default() -> Self {
        DeltaLayer {
            config: Arc::new(Config {
                max_body: 8 << 20,
                trust_inner_etag: false,
                level: 3,
                limits: ListLimits::default(),
                retain: None,
                private_bases: false,
                scope: Arc::new(uri_scope),
                encoders: Arc::new(tokio::sync::Semaphore::new(
                    std::thread::available_parallelism().map_or(2, std::num::NonZeroUsize::get),
                )),
                computing: Arc::default(),
                inner_tags: super::validators::InnerTags::new(),
            }),
            store: MemoryStore::new(),
            cache: MemoryDeltaCache::new(64 << 20),
            predicate: DefaultPredicate,
            stats: DeltaStats::default(),
        }
    }
}

impl DeltaLayer {
    /// A layer with the embedded stores and default settings.
    pub fn new() -> Self {
        Self::default()
    }
}

impl<S, C, P> DeltaLayer<S, C, P> {
    fn config_mut(&mut self) -> &mut Config {
        // Builders normally run before the layer is cloned into services; a clone made
        // earlier keeps its own settings.
        Arc::make_mut(&mut self.config)
    }

    /// Keep instances in `store` instead of the default in-memory store.
    pub fn with_store<S2: InstanceStore>(self, store: S2) -> DeltaLayer<S2, C, P> {
        DeltaLayer { config: self.config, store, cache: self.cache, predicate: self.predicate, stats: self.stats }
    }

    /// Keep computed deltas in `cache` instead of the default in-memory one (64 MiB).
    pub fn with_delta_cache<C2: DeltaCache>(self, cache: C2) -> DeltaLayer<S, C2, P> {
        DeltaLayer { config: self.config, store: self.store, cache, predicate: self.predicate, stats: self.stats }
    }

    /// Replace the content policy (default [`DefaultPredicate`]).
    pub fn predicate<P2: Predicate>(self, predicate: P2) -> DeltaLayer<S, C, P2> {
        DeltaLayer { config: self.config, store: self.store, cache: self.cache, predicate, stats: self.stats }
    }

    /// Largest body the layer buffers, keeps and diffs, in bytes (default 8 MiB). Larger or
    /// unknown-length responses stream through untouched. This also bounds the CPU a delta
    /// costs.
    pub fn max_body(mut self, bytes: u64) -> Self {
        self.config_mut().max_body = bytes;
        self
    }

    /// Use a strong `ETag` set by the inner service instead of computing SHA-256 of the body
    /// (default false). Only for services whose strong tags change with every byte and are
    /// unique across all URIs of a scope (instances are stored by resource key and tag).
    ///
    /// Untrusted, the inner service's tags are replaced by the layer's; the layer remembers
    /// which tag each of its own replaced and puts it back into `If-Match` and `If-Range`, so
    /// that the inner service's preconditions keep working.
    pub fn trust_inner_etag(mut self, trust: bool) -> Self {
        self.config_mut().trust_inner_etag = trust;
        self
    }

    /// VCDIFF encoder level for deltas, 1–9 (default 3; deltas are cached, so a popular
    /// transition pays this once).
    pub fn level(mut self, level: u8) -> Self {
        self.config_mut().level = level.clamp(1, 9);
        self
    }

    /// How many deltas may be computed at once (default: the number of CPUs). Each holds a
    /// core of tokio's blocking pool for up to `max_body` bytes of work; requests beyond wait.
    pub fn max_concurrent_deltas(mut self, n: usize) -> Self {
        self.config_mut().encoders = Arc::new(tokio::sync::Semaphore::new(n.max(1)));
        self
    }

    /// Caps on how much of `If-None-Match` and `A-IM` is examined.
    pub fn list_limits(mut self, limits: ListLimits) -> Self {
        self.config_mut().limits = limits;
        self
    }

    /// Keep as bases, and answer with deltas, responses a shared cache may not store (default
    /// false): `Cache-Control: private` or `no-store`, and answers to requests with
    /// `Authorization` that do not say `public`, `s-maxage` or `must-revalidate` (RFC 9111
    /// §3, §3.5). The store is shared by every client of a resource key, so by default it keeps
    /// only what a shared cache could: otherwise anyone could test guesses at what another user
    /// was served by offering their tags in `If-None-Match` and reading `Delta-Base`. Turn it
    /// on only with a [`scope`](Self::scope) that keys each user's resources apart.
    ///
    /// ```
    /// use tower_delta::delta::DeltaLayer;
    /// use tower_delta::store::ResourceKey;
    ///
    /// // Per-user pages: the user (here from a header a gateway set) is part of the key.
    /// let layer = DeltaLayer::new().private_bases(true).scope(|parts: &http::request::Parts| {
    ///     let user = parts.headers.get("x-user").and_then(|v| v.to_str().ok()).unwrap_or("");
    ///     ResourceKey::new(format!("{user}:{}", parts.uri.path()))
    /// });
    /// # let _ = layer;
    /// ```
    pub fn private_bases(mut self, keep: bool) -> Self {
        self.config_mut().private_bases = keep;
        self
    }

    /// Add `Cache-Control: retain=SECONDS` (RFC 3229 §10.8.1) to eligible responses: a hint
    /// that the server keeps the instance that long for future deltas.
    pub fn retain(mut self, seconds: u64) -> Self {
        self.config_mut().retain = Some(seconds);
        self
    }

    /// Map requests to resource keys so that several URIs share a pool of bases (an
    /// extension of RFC 3229, which scopes bases to one Request-URI; see
    /// `rfc-notes/rfc3229-delta-encoding.md`).
    ///
    /// ```
    /// use tower_delta::delta::DeltaLayer;
    /// use tower_delta::store::ResourceKey;
    ///
    /// // Every LOD of a model is a base for every other: /models/bunny/lod/030 → /models/bunny.
    /// let layer = DeltaLayer::new().scope(|parts: &http::request::Parts| {
    ///     let path = parts.uri.path();
    ///     ResourceKey::new(path.split("/lod/").next().unwrap_or(path).to_owned())
    /// });
    /// # let _ = layer;
    /// ```
    pub fn scope<F>(mut self, scope: F) -> Self
    where
        F: Fn(&http::request::Parts) -> ResourceKey + Send + Sync + 'static,
    {
        self.config_mut().scope = Arc::new(scope);
        self
    }

    /// Counters of the layer's decisions.
    pub fn stats(&self) -> DeltaStats {
        self.stats.clone()
    }
}

impl<Inner, S: Clone, C: Clone, P: Clone> tower_layer::Layer<Inner> for DeltaLayer<S, C, P> {
    type Service = Delta<Inner, S, C, P>;

    fn layer(&self, inner: Inner) -> Self::Service {
        Delta { inner, layer: Arc::new(self.clone()) }
    }
}
