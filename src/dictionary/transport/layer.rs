//! The layer: configuration shared by every service it wraps.

use super::plain::{GZIP_LEVEL, PREPARED_GZIP_LEVEL, PlainCoding, Settings};
use super::service::DictionaryCompression;
use super::stats::DictionaryStats;
use super::{DictionaryCoding, SecureContext};
use crate::delta::{DefaultPredicate, Predicate};
use crate::dictionary::{DictionaryHash, UseAsDictionary};
use crate::negotiate::ListLimits;
use crate::store::{DeltaCache, DictionaryStore, MemoryDeltaCache, MemoryDictionaryStore, StrongTag};
use bytes::Bytes;
use std::sync::Arc;

/// zstd level of [`DictionaryLayer::prepare`] by default: zstd's strongest before its
/// `--ultra` levels, whose windows a browser may refuse.
pub const PREPARED_DCZ_LEVEL: i32 = 19;

/// Brotli quality of [`DictionaryLayer::prepare`] by default: the best brotli has.
pub const PREPARED_DCB_QUALITY: u32 = 11;

/// Bytes of prepared bodies the default in-memory prepared cache keeps (256 MiB).
pub const DEFAULT_PREPARED_CACHE_BYTES: u64 = 256 << 20;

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
    /// Settings of [`DictionaryLayer::prepare`], which runs ahead of requests.
    pub(crate) prepared_dcz_level: i32,
    pub(crate) prepared_dcb_quality: u32,
    pub(crate) private: bool,
    /// Keep responses only one user may see (`private`, or answers to `Authorization`) as
    /// dictionaries too.
    pub(crate) private_dictionaries: bool,
    /// Compress with `br`, `zstd` or `gzip` when no dictionary coding applies.
    pub(crate) plain: bool,
    pub(crate) limits: ListLimits,
    pub(crate) rule: Option<Rule>,
    /// Permits for concurrent encodings.
    pub(crate) encoders: Arc<tokio::sync::Semaphore>,
    /// Encodings being computed now (their cache keys).
    pub(crate) computing: crate::store::ComputingSet,
}

impl Config {
    /// The settings of codings without a dictionary computed while a client waits: the same
    /// effort as the dictionary codings'.
    pub(crate) fn on_the_fly(&self) -> Settings {
        Settings { brotli_quality: self.dcb_quality, zstd_level: self.dcz_level, gzip_level: GZIP_LEVEL }
    }

    /// As [`Config::on_the_fly`], for [`DictionaryLayer::prepare_plain`].
    fn prepared(&self) -> Settings {
        Settings {
            brotli_quality: self.prepared_dcb_quality,
            zstd_level: self.prepared_dcz_level,
            gzip_level: PREPARED_GZIP_LEVEL,
        }
    }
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
            .field("prepared_dcz_level", &self.prepared_dcz_level)
            .field("prepared_dcb_quality", &self.prepared_dcb_quality)
            .field("private", &self.private)
            .field("plain", &self.plain)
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
    /// What [`DictionaryLayer::prepare`] and [`DictionaryLayer::prepare_plain`] computed,
    /// apart from what requests computed, so that on-the-fly traffic never evicts work done
    /// at the operator's request (minutes of CPU for a large model).
    pub(crate) prepared: C,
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
                prepared_dcz_level: PREPARED_DCZ_LEVEL,
                prepared_dcb_quality: PREPARED_DCB_QUALITY,
                private: true,
                private_dictionaries: false,
                plain: false,
                limits: ListLimits::default(),
                rule: None,
                encoders: Arc::new(tokio::sync::Semaphore::new(
                    std::thread::available_parallelism().map_or(2, std::num::NonZeroUsize::get),
                )),
                computing: Arc::default(),
            }),
            store: MemoryDictionaryStore::default(),
            cache: MemoryDeltaCache::new(64 << 20),
            prepared: MemoryDeltaCache::new(DEFAULT_PREPARED_CACHE_BYTES),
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
        DictionaryLayer {
            config: self.config,
            store,
            cache: self.cache,
            prepared: self.prepared,
            predicate: self.predicate,
            stats: self.stats,
        }
    }

    /// Keep compressed bodies in `cache` instead of the default in-memory one (64 MiB), keyed
    /// by the dictionary's hash, the content's hash and the coding. Prepared bodies go there
    /// too, unless [`with_prepared_cache`](Self::with_prepared_cache) gives them their own.
    ///
    /// ```
    /// use tower_delta::dictionary::DictionaryLayer;
    /// use tower_delta::store::MemoryDeltaCache;
    ///
    /// let layer = DictionaryLayer::new()
    ///     .with_encoded_cache(MemoryDeltaCache::new(128 << 20))
    ///     .with_prepared_cache(MemoryDeltaCache::new(512 << 20));
    /// # let _ = layer;
    /// ```
    pub fn with_encoded_cache<C2: DeltaCache>(self, cache: C2) -> DictionaryLayer<D, C2, P> {
        DictionaryLayer {
            config: self.config,
            store: self.store,
            prepared: cache.clone(),
            cache,
            predicate: self.predicate,
            stats: self.stats,
        }
    }

    /// Keep what [`prepare`](Self::prepare) and [`prepare_plain`](Self::prepare_plain)
    /// compute in `cache`, apart from the bodies computed for requests (by default an
    /// in-memory cache of [`DEFAULT_PREPARED_CACHE_BYTES`]), so that on-the-fly traffic
    /// never evicts them. Requests look here first.
    pub fn with_prepared_cache(mut self, cache: C) -> Self {
        self.prepared = cache;
        self
    }

    /// Replace the content policy (default [`DefaultPredicate`]: no event streams, gRPC or
    /// already-compressed media).
    pub fn predicate<P2: Predicate>(self, predicate: P2) -> DictionaryLayer<D, C, P2> {
        DictionaryLayer {
            config: self.config,
            store: self.store,
            cache: self.cache,
            prepared: self.prepared,
            predicate,
            stats: self.stats,
        }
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

    /// zstd level for `dcz`, −7 to 22 (default [`DEFAULT_DCZ_LEVEL`](crate::dictionary::DEFAULT_DCZ_LEVEL)).
    /// Results are cached, so a popular pair pays this once.
    pub fn dcz_level(mut self, level: i32) -> Self {
        // zstd refuses levels outside its range, which would decline every response.
        self.config_mut().dcz_level = level.clamp(-7, 22);
        self
    }

    /// Brotli quality for `dcb`, 2–11 (default
    /// [`DEFAULT_DCB_QUALITY`](crate::dictionary::DEFAULT_DCB_QUALITY)).
    pub fn dcb_quality(mut self, quality: u32) -> Self {
        self.config_mut().dcb_quality = quality.clamp(2, 11);
        self
    }

    /// zstd level of the `dcz` bodies [`prepare`](Self::prepare) computes, −7 to 22 (default
    /// [`PREPARED_DCZ_LEVEL`]).
    pub fn prepared_dcz_level(mut self, level: i32) -> Self {
        self.config_mut().prepared_dcz_level = level.clamp(-7, 22);
        self
    }

    /// Brotli quality of the `dcb` bodies [`prepare`](Self::prepare) computes, 2–11 (default
    /// [`PREPARED_DCB_QUALITY`]).
    pub fn prepared_dcb_quality(mut self, quality: u32) -> Self {
        self.config_mut().prepared_dcb_quality = quality.clamp(2, 11);
        self
    }

    /// Whether dictionary-compressed responses get `Cache-Control: private` (default true).
    /// `Vary: accept-encoding, available-dictionary` is correct for shared caches, but a CDN
    /// that ignores it would replay a `dcz` body to clients that cannot decode it.
    pub fn private(mut self, private: bool) -> Self {
        self.config_mut().private = private;
        self
    }

    /// Whether responses that only one user may see are kept as dictionaries too (default
    /// false). The dictionary store is one for all clients, keyed by SHA-256: keeping a
    /// `Cache-Control: private` response, or an answer to a request with `Authorization`
    /// (unless `public`, `s-maxage` or `must-revalidate` allows a shared cache to store it,
    /// RFC 9111 §3.5), would let any client confirm a guess at another user's response by
    /// offering its hash and seeing a `dcz` come back (RFC 9842 §9.2). Such responses are sent
    /// as they are, without `Use-As-Dictionary` from [`use_as_dictionary`](Self::use_as_dictionary).
    /// Turn this on only where every such response is the same for everyone who can ask.
    ///
    /// ```
    /// use tower_delta::dictionary::DictionaryLayer;
    ///
    /// let layer = DictionaryLayer::new().private_dictionaries(true);
    /// # let _ = layer;
    /// ```
    pub fn private_dictionaries(mut self, keep: bool) -> Self {
        self.config_mut().private_dictionaries = keep;
        self
    }

    /// Whether responses that get no dictionary coding are compressed without one (default
    /// false): with `br`, `zstd` or `gzip`, whichever the client names in `Accept-Encoding`
    /// with the highest q-value (`*` does not count; `x-gzip` is `gzip`). Between codings it
    /// rates equally (browsers send no q-values) the smallest cached body is sent, else `br`,
    /// then `zstd`, then `gzip` is computed, at [`dcb_quality`](Self::dcb_quality),
    /// [`dcz_level`](Self::dcz_level) and gzip level 6, and cached by the body's SHA-256.
    /// [`prepare_plain`](Self::prepare_plain) computes them ahead at the prepared settings.
    ///
    /// That is the first load of a resource, a client that holds no dictionary, and any
    /// request outside the secure context: the ones a server would otherwise send
    /// uncompressed, or leave to another compression layer, which would then also compress
    /// what this one declined and cache nothing. The response gets what a dictionary-coded
    /// one gets (a weak `ETag`, no `Accept-Ranges`, `Vary`), but not `Cache-Control: private`.
    /// Responses already content-coded, and non-200 ones (a `226 IM Used` among them) pass
    /// through as before.
    ///
    /// ```
    /// use http::{Request, Response};
    /// use http_body_util::{BodyExt, Full};
    /// use tower::{ServiceBuilder, ServiceExt};
    /// use tower_delta::dictionary::DictionaryLayer;
    ///
    /// # tokio::runtime::Runtime::new().unwrap().block_on(async {
    /// let page = "<Coordinate point='0 0 0 1 0 0 0 1 0'/>".repeat(100);
    /// let svc = ServiceBuilder::new().layer(DictionaryLayer::new().plain_compression(true)).service_fn(
    ///     move |_req: Request<()>| {
    ///         let page = page.clone();
    ///         async move { Ok::<_, std::convert::Infallible>(Response::new(Full::from(page))) }
    ///     },
    /// );
    /// let req = Request::get("/scene.x3d").header("accept-encoding", "gzip, br").body(()).unwrap();
    /// let res = svc.oneshot(req).await.unwrap();
    /// assert_eq!(res.headers()["content-encoding"], "br");
    /// assert!(res.into_body().collect().await.unwrap().to_bytes().len() < 100);
    /// # });
    /// ```
    pub fn plain_compression(mut self, on: bool) -> Self {
        self.config_mut().plain = on;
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

impl<D: DictionaryStore, C: DeltaCache, P> DictionaryLayer<D, C, P> {
    /// Compresses `content` against `dictionary` with both codings, at the prepared settings
    /// ([`prepared_dcb_quality`](Self::prepared_dcb_quality),
    /// [`prepared_dcz_level`](Self::prepared_dcz_level)), ahead of any request, and keeps the
    /// results in the encoded cache; the dictionary goes into the dictionary store.
    ///
    /// The settings a response is compressed with on the fly must be quick, since a client
    /// waits for them; a server that knows which transitions its clients make (the LODs of a
    /// model, the versions of a file) spends the time once, at start-up, for bodies up to a
    /// third smaller. A prepared body replaces an on-the-fly one of the same pair (when
    /// smaller), and with equal q-values the client gets the smaller of the codings it
    /// accepts that are cached. Runs on blocking threads, within
    /// [`max_concurrent_encodings`](Self::max_concurrent_encodings); returns the bodies' sizes
    /// (`None`: no smaller than `content`).
    ///
    /// ```
    /// use bytes::Bytes;
    /// use tower_delta::dictionary::DictionaryLayer;
    ///
    /// # tokio::runtime::Runtime::new().unwrap().block_on(async {
    /// let layer = DictionaryLayer::new().prepared_dcb_quality(11);
    /// let v1 = Bytes::from("<Coordinate point='0 0 0 1 0 0 0 1 0'/>".repeat(40));
    /// let v2 = Bytes::from("<Coordinate point='0 0 0 1 0 0 0 1 0'/>".repeat(50));
    /// let sizes = layer.prepare(v1, v2).await;
    /// assert!(sizes.dcb.is_some_and(|n| n < 100));
    /// # });
    /// ```
    pub async fn prepare(&self, dictionary: Bytes, content: Bytes) -> PreparedSizes {
        // The permit goes with the blocking job, which outlives this future if it is dropped.
        let permit = self.config.encoders.clone().acquire_owned().await.ok();
        let (level, quality) = (self.config.prepared_dcz_level, self.config.prepared_dcb_quality);
        let work = move || {
            let _permit = permit;
            let hash = DictionaryHash::of(&dictionary);
            let dict_tag = super::future::tag_of(&hash);
            let body_tag = StrongTag::of(&content);
            let dcz = super::future::encode(DictionaryCoding::Dcz, &dictionary, &hash, &content, level, quality);
            let dcb = super::future::encode(DictionaryCoding::Dcb, &dictionary, &hash, &content, level, quality);
            (dictionary, dict_tag, body_tag, dcz, dcb)
        };
        let (dictionary, dict_tag, body_tag, dcz, dcb) = match tokio::runtime::Handle::try_current() {
            Ok(handle) => match handle.spawn_blocking(work).await {
                Ok(done) => done,
                Err(_) => return PreparedSizes::default(),
            },
            Err(_) => work(),
        };
        if self.store.get(&dict_tag).await.is_none() {
            self.store.insert(dict_tag.clone(), dictionary).await;
        }
        let sizes = PreparedSizes {
            dcz: dcz.as_ref().map(Bytes::len),
            dcb: dcb.as_ref().map(Bytes::len),
            ..PreparedSizes::default()
        };
        for (coding, body) in [(DictionaryCoding::Dcz, dcz), (DictionaryCoding::Dcb, dcb)] {
            self.keep_smaller(super::future::cache_key(coding, dict_tag.clone(), body_tag.clone()), body).await;
        }
        super::stats::Counters::add(&self.stats.0.prepared, 1);
        sizes
    }

    /// Compresses `content` without a dictionary, with `br`, `zstd` and `gzip` at the
    /// prepared settings (brotli [`prepared_dcb_quality`](Self::prepared_dcb_quality), zstd
    /// [`prepared_dcz_level`](Self::prepared_dcz_level), gzip 9), for
    /// [`plain_compression`](Self::plain_compression): what a client's first load of a
    /// popular resource gets. Like [`prepare`](Self::prepare), a prepared body replaces an
    /// on-the-fly one when smaller, and runs on blocking threads within
    /// [`max_concurrent_encodings`](Self::max_concurrent_encodings).
    ///
    /// ```
    /// use bytes::Bytes;
    /// use tower_delta::dictionary::DictionaryLayer;
    ///
    /// # tokio::runtime::Runtime::new().unwrap().block_on(async {
    /// let layer = DictionaryLayer::new().plain_compression(true);
    /// let sizes = layer.prepare_plain(Bytes::from("<Shape/>".repeat(1000))).await;
    /// assert!(sizes.br.is_some_and(|n| n < 100) && sizes.gzip.is_some());
    /// # });
    /// ```
    pub async fn prepare_plain(&self, content: Bytes) -> PreparedSizes {
        let permit = self.config.encoders.clone().acquire_owned().await.ok();
        let settings = self.config.prepared();
        let work = move || {
            let _permit = permit;
            let tag = StrongTag::of(&content);
            let bodies = PlainCoding::ALL.map(|c| (c, c.encode(&content, settings)));
            (tag, bodies)
        };
        let (tag, bodies) = match tokio::runtime::Handle::try_current() {
            Ok(handle) => match handle.spawn_blocking(work).await {
                Ok(done) => done,
                Err(_) => return PreparedSizes::default(),
            },
            Err(_) => work(),
        };
        let size = |i: usize| bodies[i].1.as_ref().map(Bytes::len);
        let sizes = PreparedSizes { br: size(0), zstd: size(1), gzip: size(2), ..PreparedSizes::default() };
        for (coding, body) in bodies {
            self.keep_smaller(coding.cache_key(tag.clone()), body).await;
        }
        super::stats::Counters::add(&self.stats.0.prepared, 1);
        sizes
    }

    /// Caches `body` under `key` unless a smaller body is cached there already. `None` (no
    /// smaller than the content) is kept only where nothing is.
    async fn keep_smaller(&self, key: crate::store::DeltaKey, body: Option<Bytes>) {
        let cached = match self.prepared.get(&key).await {
            Some(Some(prepared)) => Some(Some(prepared)),
            _ => self.cache.get(&key).await,
        };
        let better = match (cached, &body) {
            (Some(Some(cached)), Some(new)) => new.len() < cached.len(),
            (Some(Some(_)), None) => false,
            _ => true,
        };
        if better {
            self.prepared.insert(key, body).await;
        }
    }
}

/// What [`DictionaryLayer::prepare`] or [`DictionaryLayer::prepare_plain`] computed: each
/// coding's body size, `None` where it was no smaller than the content (the response then goes
/// out uncompressed, as on the fly) or the preparation did not compute it.
///
/// ```
/// let sizes = tower_delta::dictionary::PreparedSizes::default();
/// assert_eq!(sizes.dcz, None);
/// ```
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
#[non_exhaustive]
pub struct PreparedSizes {
    /// Bytes of the `dcz` body.
    pub dcz: Option<usize>,
    /// Bytes of the `dcb` body.
    pub dcb: Option<usize>,
    /// Bytes of the `br` body (no dictionary).
    pub br: Option<usize>,
    /// Bytes of the `zstd` body (no dictionary).
    pub zstd: Option<usize>,
    /// Bytes of the `gzip` body.
    pub gzip: Option<usize>,
}

impl<Inner, D: Clone, C: Clone, P: Clone> tower_layer::Layer<Inner> for DictionaryLayer<D, C, P> {
    type Service = DictionaryCompression<Inner, D, C, P>;

    fn layer(&self, inner: Inner) -> Self::Service {
        DictionaryCompression { inner, layer: self.clone() }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dictionary::{SecureTransport, encode_dcb};
    use http::{Request, Response};
    use http_body_util::{BodyExt, Full};
    use tower::{Service, ServiceBuilder, ServiceExt};

    fn text(n: usize) -> Bytes {
        (0..n).map(|i| format!("{} {} {}\n", i * 7 % 1000, i * 13 % 997, i % 89)).collect::<String>().into()
    }

    #[test]
    fn a_prepared_body_replaces_the_on_the_fly_one() {
        tokio::runtime::Runtime::new().unwrap().block_on(async {
            let (v1, v2) = (text(3000), text(3500));
            let layer = DictionaryLayer::new()
                .use_as_dictionary(|_: &http::request::Parts| Some(UseAsDictionary::new("/*")))
                .dcb_quality(2)
                .prepared_dcb_quality(11);
            let body = v2.clone();
            let mut svc = ServiceBuilder::new().layer(layer.clone()).service_fn(move |_req: Request<()>| {
                let body = body.clone();
                async move { Ok::<_, std::convert::Infallible>(Response::new(Full::new(body))) }
            });
            let hash = DictionaryHash::of(&v1);
            layer.store.insert(StrongTag::of(&v1), v1.clone()).await;
            let mut fetch = async || {
                let mut req = Request::get("/v")
                    .header("accept-encoding", "dcb")
                    .header("available-dictionary", hash.to_header_value())
                    .body(())
                    .unwrap();
                req.extensions_mut().insert(SecureTransport);
                let res = svc.ready().await.unwrap().call(req).await.unwrap();
                assert_eq!(res.headers()["content-encoding"], "dcb");
                res.into_body().collect().await.unwrap().to_bytes()
            };
            let on_the_fly = fetch().await;
            assert_eq!(on_the_fly, encode_dcb(&v1, &hash, &v2, 2).unwrap());
            let sizes = layer.prepare(v1.clone(), v2.clone()).await;
            let prepared = encode_dcb(&v1, &hash, &v2, 11).unwrap();
            assert!(prepared.len() < on_the_fly.len(), "{} vs {}", prepared.len(), on_the_fly.len());
            assert_eq!(sizes.dcb, Some(prepared.len()));
            assert_eq!(fetch().await, prepared);
            assert_eq!(layer.stats().snapshot().prepared, 1);
        });
    }

    #[test]
    fn on_the_fly_traffic_never_evicts_a_prepared_body() {
        tokio::runtime::Runtime::new().unwrap().block_on(async {
            // An encoded cache that holds a few bodies, and requests for many other pages.
            let layer = DictionaryLayer::new()
                .plain_compression(true)
                .dcb_quality(2)
                .with_encoded_cache(MemoryDeltaCache::new(64 << 10))
                .with_prepared_cache(MemoryDeltaCache::new(8 << 20));
            let page = |i: usize| Bytes::from(format!("page {i}\n{}", String::from_utf8_lossy(&text(2000 + i))));
            let popular = page(0);
            let mut svc = ServiceBuilder::new().layer(layer.clone()).service_fn(move |req: Request<()>| {
                let i: usize = req.uri().path().trim_start_matches('/').parse().unwrap_or(0);
                async move { Ok::<_, std::convert::Infallible>(Response::new(Full::new(page(i)))) }
            });
            let mut fetch = async |i: usize| {
                let req = Request::get(format!("/{i}")).header("accept-encoding", "br").body(()).unwrap();
                let res = svc.ready().await.unwrap().call(req).await.unwrap();
                assert_eq!(res.headers()["content-encoding"], "br");
                res.into_body().collect().await.unwrap().to_bytes()
            };
            let prepared = layer.prepare_plain(popular.clone()).await.br.unwrap();
            for i in 1..200 {
                fetch(i).await;
            }
            layer.cache.run_pending_tasks().await;
            layer.prepared.run_pending_tasks().await;
            let computed = layer.stats().snapshot().encodings_computed;
            assert_eq!(fetch(0).await.len(), prepared, "still the prepared body");
            assert_eq!(layer.stats().snapshot().encodings_computed, computed, "not computed again");
        });
    }

    #[test]
    fn a_prepared_first_load_replaces_the_on_the_fly_one_and_the_smallest_cached_wins() {
        tokio::runtime::Runtime::new().unwrap().block_on(async {
            // Numbers from a pseudo-random walk: periodic text such as `text`'s is one where
            // brotli's quality 11 does worse than 9 (Google's brotli agrees).
            let mut x = 12345u64;
            let v: Bytes = (0..20_000)
                .map(|_| {
                    x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                    format!("{} {} -1 ", (x >> 40) % 5000, (x >> 20) % 5000)
                })
                .collect::<String>()
                .into();
            let layer = DictionaryLayer::new().plain_compression(true).dcb_quality(2).dcz_level(1);
            let body = v.clone();
            let mut svc = ServiceBuilder::new().layer(layer.clone()).service_fn(move |_req: Request<()>| {
                let body = body.clone();
                async move { Ok::<_, std::convert::Infallible>(Response::new(Full::new(body))) }
            });
            let mut fetch = async |accept: &str| {
                let req = Request::get("/v").header("accept-encoding", accept).body(()).unwrap();
                let res = svc.ready().await.unwrap().call(req).await.unwrap();
                let coding = res.headers()["content-encoding"].to_str().unwrap().to_owned();
                (coding, res.into_body().collect().await.unwrap().to_bytes())
            };
            let decode_br = |b: &[u8]| {
                let mut out = Vec::new();
                brotli::BrotliDecompress(&mut &b[..], &mut out).unwrap();
                out
            };
            let (coding, on_the_fly) = fetch("gzip, br").await;
            assert_eq!(coding, "br", "br first among equals when nothing is cached");
            assert_eq!(decode_br(&on_the_fly), v);
            let sizes = layer.prepare_plain(v.clone()).await;
            let (br, zstd) = (sizes.br.unwrap(), sizes.zstd.unwrap());
            assert!(br < on_the_fly.len(), "quality 11 beats quality 2: {br} vs {}", on_the_fly.len());
            let (coding, prepared) = fetch("gzip, br").await;
            assert_eq!((coding.as_str(), prepared.len()), ("br", br));
            assert_eq!(decode_br(&prepared), v);
            // Among codings rated alike, the smallest prepared body; a better-rated one wins.
            let (coding, got) = fetch("zstd, gzip").await;
            assert_eq!((coding.as_str(), got.len()), ("zstd", zstd.min(sizes.gzip.unwrap())));
            let (coding, got) = fetch("gzip, br;q=0.5").await;
            assert_eq!((coding.as_str(), got.len()), ("gzip", sizes.gzip.unwrap()));
            assert_eq!(layer.stats().snapshot().plain, 4);
        });
    }
}
