//! The layer: configuration shared by every service it wraps.

use super::service::DictionaryCompression;
use super::stats::DictionaryStats;
use super::{DictionaryCoding, SecureContext};
use crate::delta::{DefaultPredicate, Predicate};
use crate::dictionary::UseAsDictionary;
use crate::negotiate::ListLimits;
use crate::store::{DeltaCache, DictionaryStore, MemoryDeltaCache, MemoryDictionaryStore};
use std::sync::Arc;

/// Which responses become dictionaries: the `Use-As-Dictionary` value for a request, or `None`.
pub(crate) type Rule = Arc<dyn Fn(&http::request::Parts) -> Option<UseAsDictionary> + Send + Sync>;

#[derive(Clone)]
pub(crate) struct Config {
    pub(crate) max_body: u64,
    pub(crate) max_dictionary: u64,
    pub(crate) dictionary_max_age: u64,
    pub(crate) secure: SecureContext,
    pub(crate) preference: [DictionaryCoding; 2],
    pub(crate) dcz_level: i32,
    pub(crate) dcb_quality: u32,
    pub(crate) private: bool,
    pub(crate) limits: ListLimits,
    pub(crate) rule: Option<Rule>,
    /// Permits for concurrent encodings.
    pub(crate) encoders: Arc<tokio::sync::Semaphore>,
}

impl std::fmt::Debug for Config {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Config")
            .field("max_body", &self.max_body)
            .field("max_dictionary", &self.max_dictionary)
            .field("dictionary_max_age", &self.dictionary_max_age)
            .field("secure", &self.secure)
            .field("preference", &self.preference)
            .field("dcz_level", &self.dcz_level)
            .field("dcb_quality", &self.dcb_quality)
            .field("private", &self.private)
            .field("rule", &self.rule.is_some())
            .finish_non_exhaustive()
    }
}

/// Adds RFC 9842 Compression Dictionary Transport to a service.
///
/// Responses the [`use_as_dictionary`](DictionaryLayer::use_as_dictionary) rule selects (and
/// any carrying their own `Use-As-Dictionary`) are announced as dictionaries and kept in a
/// [`DictionaryStore`] under the SHA-256 of their bytes. A later request from a secure context
/// that names one of them in `Available-Dictionary` and lists `dcb` or `dcz` in
/// `Accept-Encoding` gets its response compressed against it, provided the §9.3.3 CORS gate
/// passes and the result is smaller than the identity body. Every variant of an eligible
/// response carries `Vary: accept-encoding, available-dictionary`.
///
/// ```
/// use tower_delta::dictionary::{DictionaryCoding, DictionaryLayer, SecureContext, UseAsDictionary};
/// use tower_delta::store::MemoryDictionaryStore;
///
/// let layer = DictionaryLayer::new()
///     .use_as_dictionary(|req: &http::request::Parts| {
///         req.uri.path().starts_with("/models/bunny/lod/").then(|| UseAsDictionary::new("/models/bunny/lod/*"))
///     })
///     .with_dictionary_store(MemoryDictionaryStore::new(128 << 20))
///     .secure_context(SecureContext::TlsOrLoopback)
///     .prefer(DictionaryCoding::Dcz)
///     .dcz_level(19);
/// # let _ = layer;
/// ```
///
/// Place it outside the [`DeltaLayer`](crate::delta::DeltaLayer) (RFC 3229 answers are not
/// 200 and pass through) and inside any general compression layer (which then sees
/// `Content-Encoding` set and leaves dictionary-compressed bodies alone).
#[derive(Clone)]
pub struct DictionaryLayer<D = MemoryDictionaryStore, C = MemoryDeltaCache, P = DefaultPredicate> {
    pub(crate) config: Arc<Config>,
    pub(crate) store: D,
    pub(crate) cache: C,
    pub(crate) predicate: P,
    pub(crate) stats: DictionaryStats,
}

impl<D, C, P: std::fmt::Debug> std::fmt::Debug for DictionaryLayer<D, C, P> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DictionaryLayer")
            .field("config", &self.config)
            .field("predicate", &self.predicate)
            .finish_non_exhaustive()
    }
}

impl Default for DictionaryLayer {
    fn default() -> Self {
        DictionaryLayer {
            config: Arc::new(Config {
                max_body: 8 << 20,
                max_dictionary: 8 << 20,
                dictionary_max_age: 3600,
                secure: SecureContext::Tls,
                preference: [DictionaryCoding::Dcz, DictionaryCoding::Dcb],
                dcz_level: crate::dictionary::DEFAULT_DCZ_LEVEL,
                dcb_quality: crate::dictionary::DEFAULT_DCB_QUALITY,
                private: true,
                limits: ListLimits::default(),
                rule: None,
                encoders: Arc::new(tokio::sync::Semaphore::new(
                    std::thread::available_parallelism().map_or(2, std::num::NonZeroUsize::get),
                )),
            }),
            store: MemoryDictionaryStore::default(),
            cache: MemoryDeltaCache::new(64 << 20),
            predicate: DefaultPredicate,
            stats: DictionaryStats::default(),
        }
    }
}

impl DictionaryLayer {
    /// A layer with the embedded stores and default settings: TLS-only, 8 MiB caps on bodies
    /// and dictionaries, `dcz` preferred at equal q-values, compressed responses `private`.
    pub fn new() -> Self {
        Self::default()
    }
}

impl<D, C, P> DictionaryLayer<D, C, P> {
    fn config_mut(&mut self) -> &mut Config {
        Arc::make_mut(&mut self.config)
    }

    /// Keep dictionaries in `store` instead of the default in-memory one (64 MiB). Seeding the
    /// store makes dictionaries usable before the layer has served them (after a restart, or
    /// on another replica).
    pub fn with_dictionary_store<D2: DictionaryStore>(self, store: D2) -> DictionaryLayer<D2, C, P> {
        DictionaryLayer { config: self.config, store, cache: self.cache, predicate: self.predicate, stats: self.stats }
    }

    /// Keep compressed bodies in `cache` instead of the default in-memory one (64 MiB), keyed
    /// by the dictionary's hash, the content's hash and the coding.
    pub fn with_encoded_cache<C2: DeltaCache>(self, cache: C2) -> DictionaryLayer<D, C2, P> {
        DictionaryLayer { config: self.config, store: self.store, cache, predicate: self.predicate, stats: self.stats }
    }

    /// Replace the content policy (default [`DefaultPredicate`]: no event streams, gRPC or
    /// already-compressed media).
    pub fn predicate<P2: Predicate>(self, predicate: P2) -> DictionaryLayer<D, C, P2> {
        DictionaryLayer { config: self.config, store: self.store, cache: self.cache, predicate, stats: self.stats }
    }

    /// Which responses are dictionaries for later requests: the rule returns the
    /// `Use-As-Dictionary` value to send (its `match` must be a path on this origin). A
    /// response that already carries `Use-As-Dictionary` keeps its own.
    pub fn use_as_dictionary<F>(mut self, rule: F) -> Self
    where
        F: Fn(&http::request::Parts) -> Option<UseAsDictionary> + Send + Sync + 'static,
    {
        self.config_mut().rule = Some(Arc::new(rule));
        self
    }

    /// Where dictionary transport may be used (RFC 9842 §8; default [`SecureContext::Tls`]).
    pub fn secure_context(mut self, secure: SecureContext) -> Self {
        self.config_mut().secure = secure;
        self
    }

    /// Largest body the layer buffers and compresses (default 8 MiB); larger or unknown-length
    /// responses stream through untouched.
    pub fn max_body(mut self, bytes: u64) -> Self {
        self.config_mut().max_body = bytes;
        self
    }

    /// Largest response kept as a dictionary (default 8 MiB; browsers accept up to 100 MiB).
    /// A larger one is still announced, since the client may use it elsewhere, but this
    /// server will not compress against it.
    pub fn max_dictionary(mut self, bytes: u64) -> Self {
        self.config_mut().max_dictionary = bytes;
        self
    }

    /// `max-age` added to dictionary responses that carry no freshness of their own (default
    /// 3600 s): RFC 9842 §2.2.1 only lets a client use a fresh dictionary.
    pub fn dictionary_max_age(mut self, seconds: u64) -> Self {
        self.config_mut().dictionary_max_age = seconds;
        self
    }

    /// The coding used when the client accepts both with equal q-values (default `dcz`).
    pub fn prefer(mut self, coding: DictionaryCoding) -> Self {
        self.config_mut().preference = [coding, coding.other()];
        self
    }

    /// zstd level for `dcz` (default [`DEFAULT_DCZ_LEVEL`](crate::dictionary::DEFAULT_DCZ_LEVEL)).
    /// Results are cached, so a popular pair pays this once.
    pub fn dcz_level(mut self, level: i32) -> Self {
        self.config_mut().dcz_level = level;
        self
    }

    /// Brotli quality for `dcb`, 2–11 (default
    /// [`DEFAULT_DCB_QUALITY`](crate::dictionary::DEFAULT_DCB_QUALITY)).
    pub fn dcb_quality(mut self, quality: u32) -> Self {
        self.config_mut().dcb_quality = quality.clamp(2, 11);
        self
    }

    /// Whether dictionary-compressed responses get `Cache-Control: private` (default true).
    /// `Vary: accept-encoding, available-dictionary` is correct for shared caches, but a CDN
    /// that ignores it would replay a `dcz` body to clients that cannot decode it.
    pub fn private(mut self, private: bool) -> Self {
        self.config_mut().private = private;
        self
    }

    /// How many bodies may be compressed at once (default: the number of CPUs).
    pub fn max_concurrent_encodings(mut self, n: usize) -> Self {
        self.config_mut().encoders = Arc::new(tokio::sync::Semaphore::new(n.max(1)));
        self
    }

    /// Caps on how much of `Accept-Encoding` is examined.
    pub fn list_limits(mut self, limits: ListLimits) -> Self {
        self.config_mut().limits = limits;
        self
    }

    /// The store dictionaries are kept in.
    pub fn dictionary_store(&self) -> &D {
        &self.store
    }

    /// Counters of the layer's decisions.
    pub fn stats(&self) -> DictionaryStats {
        self.stats.clone()
    }
}

impl<Inner, D: Clone, C: Clone, P: Clone> tower_layer::Layer<Inner> for DictionaryLayer<D, C, P> {
    type Service = DictionaryCompression<Inner, D, C, P>;

    fn layer(&self, inner: Inner) -> Self::Service {
        DictionaryCompression { inner, layer: self.clone() }
    }
}
