//! The layer: the dictionaries and settings shared by every service it wraps.

use super::file::{DEFAULT_MAX_AGE, SdchDictionary};
use super::service::Sdch;
use crate::delta::{DefaultPredicate, Predicate};
use crate::negotiate::ListLimits;
use crate::store::{DeltaCache, MemoryDeltaCache};
use bytes::Bytes;
use http::HeaderValue;
use std::sync::Arc;

/// A dictionary and the URL path the layer serves it at.
#[derive(Debug, Clone)]
pub(crate) struct Served {
    pub(crate) url_path: String,
    pub(crate) dictionary: SdchDictionary,
    /// The file once more, as `Bytes`, so that every response shares one buffer.
    pub(crate) file: Bytes,
    pub(crate) etag: HeaderValue,
    /// The path as a `Get-Dictionary` value; `None` if it is no valid header value, and then
    /// never advertised.
    pub(crate) advert: Option<HeaderValue>,
}

#[derive(Debug, Clone)]
pub(crate) struct Config {
    pub(crate) dictionaries: Vec<Served>,
    pub(crate) max_body: u64,
    pub(crate) level: u8,
    pub(crate) gzip: bool,
    pub(crate) checksum: bool,
    pub(crate) limits: ListLimits,
    pub(crate) default_max_age: u64,
    pub(crate) default_port: u16,
    /// Permits for concurrent encodes.
    pub(crate) encoders: Arc<tokio::sync::Semaphore>,
}

impl Config {
    pub(crate) fn served_at(&self, path: &str) -> Option<&Served> {
        self.dictionaries.iter().find(|s| s.url_path == path)
    }
}

/// Adds SDCH to a service: serves the configured dictionaries, and encodes eligible
/// responses with one the client advertises in `Avail-Dictionary`.
///
/// - `GET`/`HEAD` on a dictionary's path answers with the file (`Content-Type:
///   application/x-sdch-dictionary`, `Cache-Control: max-age=` its `Max-Age` or
///   [`default_max_age`](Self::default_max_age), a strong `ETag`, 304 on a matching
///   `If-None-Match`); other methods get 405. The inner service never sees these requests.
/// - Eligible responses (GET or HEAD, 200, no content-coding, no `Content-Range`, no
///   `Cache-Control: no-transform`, known length up to [`max_body`](Self::max_body), and the
///   [`Predicate`]) always get `Vary: Accept-Encoding, Avail-Dictionary`. When the request
///   lists `sdch` in `Accept-Encoding` with q > 0 (`*` does not count) and `Avail-Dictionary`
///   names a dictionary whose scope covers the request's host, port and path, the body is
///   encoded: `Content-Encoding: sdch` (or `sdch, gzip` when the client accepts gzip and it
///   helps), `Cache-Control` gains `private`, and the `ETag` turns weak (`W/"…"`): the
///   encoded body is another representation of the same content, and a strong tag would
///   claim byte equality with the identity one. An encoding no smaller than the identity
///   body is declined.
/// - A request with `Avail-Dictionary` whose response is not encoded, for whatever reason,
///   gets `X-Sdch-Encode: 0`, so Chromium does not take the identity body for a corrupted
///   one. A request accepting `sdch` that advertises no usable dictionary, to a resource a
///   configured dictionary covers, gets `Get-Dictionary` with that dictionary's path.
/// - Everything else streams through untouched. Only the response about to be encoded is
///   buffered.
///
/// The port of a request is the one in its authority, else 443 for `https` and 80 for
/// `http` URIs, else [`default_port`](Self::default_port). SDCH is only used with HTTP/1.1
/// and later: an HTTP/1.0 cache honours neither `Vary` nor `private`.
///
/// ```
/// use tower_delta::dictionary::sdch::{SdchDictionary, SdchLayer};
///
/// let dict = SdchDictionary::builder("example.com").path("/m").payload(&b"<html><head>"[..]).build()?;
///
/// // Defaults: 8 MiB body cap, VCDIFF level 3 with the open-vcdiff checksum, gzip chaining,
/// // dictionaries cached for 30 days unless their Max-Age says otherwise.
/// let layer = SdchLayer::new().dictionary("/dictionaries/m.sdch", dict.clone());
///
/// let tuned = SdchLayer::new()
///     .dictionary("/dictionaries/m.sdch", dict)
///     .max_body(1 << 20)
///     .level(6)
///     .no_gzip()
///     .default_max_age(3600)
///     .default_port(443)
///     .max_concurrent_encodes(2)
///     .predicate(|parts: &http::response::Parts| {
///         parts.headers.get(http::header::CONTENT_TYPE).is_some_and(|v| v.as_bytes().starts_with(b"text/html"))
///     });
/// # let _ = (layer, tuned);
/// # Ok::<_, tower_delta::dictionary::sdch::SdchDictionaryError>(())
/// ```
#[derive(Clone)]
pub struct SdchLayer<C = MemoryDeltaCache, P = DefaultPredicate> {
    pub(crate) config: Arc<Config>,
    pub(crate) cache: C,
    pub(crate) predicate: P,
}

impl<C, P: std::fmt::Debug> std::fmt::Debug for SdchLayer<C, P> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SdchLayer").field("config", &self.config).field("predicate", &self.predicate).finish()
    }
}

impl Default for SdchLayer {
    fn default() -> Self {
        SdchLayer {
            config: Arc::new(Config {
                dictionaries: Vec::new(),
                max_body: 8 << 20,
                level: 3,
                gzip: true,
                checksum: true,
                limits: ListLimits::default(),
                default_max_age: DEFAULT_MAX_AGE,
                default_port: 80,
                encoders: Arc::new(tokio::sync::Semaphore::new(
                    std::thread::available_parallelism().map_or(2, std::num::NonZeroUsize::get),
                )),
            }),
            cache: MemoryDeltaCache::new(64 << 20),
            predicate: DefaultPredicate,
        }
    }
}

impl SdchLayer {
    /// A layer with no dictionaries and the default settings.
    pub fn new() -> Self {
        Self::default()
    }
}

impl<C, P> SdchLayer<C, P> {
    fn config_mut(&mut self) -> &mut Config {
        // Builders normally run before the layer is cloned into services; a clone made
        // earlier keeps its own settings.
        Arc::make_mut(&mut self.config)
    }

    /// Serves `dictionary` at `path` (an absolute URL path; a missing leading `/` is added)
    /// and encodes with it. A dictionary already at `path` is replaced. Of the dictionaries
    /// covering a request, `Get-Dictionary` names the one with the longest `Path` (on ties,
    /// the first added).
    pub fn dictionary(mut self, path: impl Into<String>, dictionary: SdchDictionary) -> Self {
        let mut url_path = path.into();
        if !url_path.starts_with('/') {
            url_path.insert(0, '/');
        }
        let etag = format!("\"{}{}\"", dictionary.client_id(), dictionary.server_id());
        let served = Served {
            advert: HeaderValue::from_str(&url_path).ok(),
            file: Bytes::copy_from_slice(dictionary.file()),
            // Ids are URL-safe base64, always valid in a quoted entity-tag.
            etag: HeaderValue::from_str(&etag).unwrap_or(HeaderValue::from_static("\"\"")),
            url_path,
            dictionary,
        };
        let dictionaries = &mut self.config_mut().dictionaries;
        match dictionaries.iter_mut().find(|s| s.url_path == served.url_path) {
            Some(slot) => *slot = served,
            None => dictionaries.push(served),
        }
        self
    }

    /// Largest body the layer buffers and encodes, in bytes (default 8 MiB). Larger or
    /// unknown-length responses stream through untouched. This also bounds the CPU an
    /// encode costs.
    pub fn max_body(mut self, bytes: u64) -> Self {
        self.config_mut().max_body = bytes;
        self
    }

    /// VCDIFF encoder level, 1–9 (default 3: every encoded response is encoded anew).
    pub fn level(mut self, level: u8) -> Self {
        self.config_mut().level = level.clamp(1, 9);
        self
    }

    /// Never chain gzip after SDCH (by default `sdch, gzip` is sent when the client accepts
    /// gzip and the result is smaller).
    pub fn no_gzip(mut self) -> Self {
        self.config_mut().gzip = false;
        self
    }

    /// Whether SDCH bodies carry open-vcdiff's checksum (default true; see
    /// [`SdchEncoder`](super::SdchEncoder)). Without it they are strict RFC 3284.
    pub fn checksum(mut self, checksum: bool) -> Self {
        self.config_mut().checksum = checksum;
        self
    }

    /// Caps on how much of `Accept-Encoding`, `Avail-Dictionary` and `If-None-Match` is
    /// examined.
    pub fn list_limits(mut self, limits: ListLimits) -> Self {
        self.config_mut().limits = limits;
        self
    }

    /// `max-age` of dictionary responses whose file has no `Max-Age` (default 30 days,
    /// Chromium's own default).
    pub fn default_max_age(mut self, seconds: u64) -> Self {
        self.config_mut().default_max_age = seconds;
        self
    }

    /// The port assumed when neither the request's authority nor its scheme tells (default
    /// 80; set 443 behind a TLS terminator). Only dictionaries with `Port` attributes care.
    pub fn default_port(mut self, port: u16) -> Self {
        self.config_mut().default_port = port;
        self
    }

    /// How many responses may be encoded at once (default: the number of CPUs). Each holds a
    /// core of tokio's blocking pool for up to `max_body` bytes of work; requests beyond wait.
    pub fn max_concurrent_encodes(mut self, n: usize) -> Self {
        self.config_mut().encoders = Arc::new(tokio::sync::Semaphore::new(n.max(1)));
        self
    }

    /// Replace the content policy (default [`DefaultPredicate`]: no event streams, gRPC, or
    /// media that is already compressed).
    pub fn predicate<P2: Predicate>(self, predicate: P2) -> SdchLayer<C, P2> {
        SdchLayer { config: self.config, cache: self.cache, predicate }
    }

    /// Keep encoded bodies in `cache` instead of the default in-memory one (64 MiB), keyed by
    /// the dictionary, the SHA-256 of the content and the coding, so a popular response is
    /// encoded once per dictionary.
    pub fn with_encoded_cache<C2: DeltaCache>(self, cache: C2) -> SdchLayer<C2, P> {
        SdchLayer { config: self.config, cache, predicate: self.predicate }
    }
}

impl<Inner, C: Clone, P: Clone> tower_layer::Layer<Inner> for SdchLayer<C, P> {
    type Service = Sdch<Inner, C, P>;

    fn layer(&self, inner: Inner) -> Self::Service {
        Sdch { inner, layer: self.clone() }
    }
}
