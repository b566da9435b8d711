//! The response side: eligibility, the choice of dictionary, the encoding, and the headers
//! SDCH asks for (rules 2, 4, 13, 14, 16, 20).

use super::codec::SdchEncoder;
use super::id::AvailDictionary;
use super::layer::{Config, SdchLayer, Served};
use crate::delta::{BoxError, DeltaBody, Predicate};
use crate::headers::{VaryFields, add_vary, ineligible, known_length, make_private, set_length, weaken_etag};
use crate::negotiate::{AcceptEncoding, EntityTag, IfNoneMatch};
use crate::store::{ContentHash, DeltaCache, DeltaKey, ResourceKey, StrongTag};
use bytes::Bytes;
use http::header::{
    ACCEPT_ENCODING, ACCEPT_RANGES, ALLOW, CACHE_CONTROL, CONTENT_ENCODING, CONTENT_LENGTH, CONTENT_TYPE, ETAG, HOST,
    HeaderName, HeaderValue, IF_NONE_MATCH,
};
use http::{Method, Response, StatusCode};
use http_body::Body;
use http_body_util::{BodyExt, Limited};
use std::sync::Arc;

static AVAIL_DICTIONARY: HeaderName = HeaderName::from_static("avail-dictionary");
static GET_DICTIONARY: HeaderName = HeaderName::from_static("get-dictionary");
/// Rule 13, on every variant of an eligible resource.
const VARY_FIELDS: VaryFields =
    VaryFields(&["Accept-Encoding", "Avail-Dictionary"], "Accept-Encoding, Avail-Dictionary");
static X_SDCH_ENCODE: HeaderName = HeaderName::from_static("x-sdch-encode");
const DICTIONARY_TYPE: &str = "application/x-sdch-dictionary";

/// The layers share one future type: boxed, since the response side awaits the inner
/// future, the body, stores and possibly an encode.
pub use crate::delta::ResponseFuture;

/// What the request asked for, captured before it is handed to the inner service.
pub(crate) struct RequestContext {
    pub(crate) head: bool,
    /// GET or HEAD.
    get: bool,
    /// HTTP/1.1 or later: an HTTP/1.0 cache honours neither Vary nor `private`, and would
    /// hand the SDCH body to anyone (rule 20).
    http11: bool,
    accepts_sdch: bool,
    accepts_gzip: bool,
    /// The request had `Avail-Dictionary`, whatever its value (rule 14).
    avail_present: bool,
    avail: AvailDictionary,
    /// Host (as sent) and port of the request.
    authority: Option<(String, u16)>,
    path: String,
    /// Its If-None-Match lines (references into the request, not copies), for a 304.
    if_none_match: Vec<HeaderValue>,
}

impl RequestContext {
    pub(crate) fn capture(parts: &http::request::Parts, config: &Config) -> Self {
        let ae =
            AcceptEncoding::parse(parts.headers.get_all(ACCEPT_ENCODING).iter().map(|v| v.as_bytes()), config.limits);
        let avail = parts.headers.get_all(&AVAIL_DICTIONARY);
        RequestContext {
            head: parts.method == Method::HEAD,
            get: parts.method == Method::GET || parts.method == Method::HEAD,
            http11: parts.version >= http::Version::HTTP_11,
            // Rule 1 and pitfall 7: a token with q > 0; `*` never enables a dictionary coding.
            accepts_sdch: ae.explicitly_accepts("sdch"),
            accepts_gzip: ae.accepts("gzip"),
            avail_present: avail.iter().next().is_some(),
            avail: AvailDictionary::parse(avail.iter().map(|v| v.as_bytes()), config.limits),
            authority: authority(parts, config.default_port),
            path: parts.uri.path().to_owned(),
            if_none_match: parts.headers.get_all(http::header::IF_NONE_MATCH).iter().cloned().collect(),
        }
    }

    fn scope(&self) -> Option<(&str, u16, &str)> {
        self.authority.as_ref().map(|(host, port)| (host.as_str(), *port, self.path.as_str()))
    }
}

/// The request's host and port: from the URI's authority (HTTP/2, absolute-form requests,
/// which RFC 9112 §3.2.2 says take precedence over Host), else from `Host`.
fn authority(parts: &http::request::Parts, default_port: u16) -> Option<(String, u16)> {
    let from_host;
    let authority = match parts.uri.authority() {
        Some(a) => a,
        None => {
            from_host = parts.headers.get(HOST)?.to_str().ok()?.parse::<http::uri::Authority>().ok()?;
            &from_host
        }
    };
    let port = authority.port_u16().unwrap_or(match parts.uri.scheme_str() {
        Some(s) if s.eq_ignore_ascii_case("https") => 443,
        Some(s) if s.eq_ignore_ascii_case("http") => 80,
        _ => default_port,
    });
    Some((authority.host().to_owned(), port))
}

/// The answer to a request for a dictionary's path, which the inner service never sees.
pub(crate) fn dictionary_response<B>(
    ctx: &RequestContext,
    parts: &http::request::Parts,
    served: &Served,
    config: &Config,
) -> Response<DeltaBody<B>> {
    let mut r = Response::new(DeltaBody::empty());
    if !ctx.get {
        *r.status_mut() = StatusCode::METHOD_NOT_ALLOWED;
        r.headers_mut().insert(ALLOW, HeaderValue::from_static("GET, HEAD"));
        mark_not_encoded(ctx, &mut r);
        return r;
    }
    let max_age = served.dictionary.max_age().unwrap_or(config.default_max_age);
    let headers = r.headers_mut();
    if let Ok(v) = HeaderValue::from_str(&format!("max-age={max_age}")) {
        headers.insert(CACHE_CONTROL, v);
    }
    headers.insert(ETAG, served.etag.clone());
    let inm = IfNoneMatch::parse(parts.headers.get_all(IF_NONE_MATCH).iter().map(|v| v.as_bytes()), config.limits);
    // RFC 9110 §13.1.2: If-None-Match compares weakly.
    if EntityTag::parse(served.etag.as_bytes()).is_some_and(|tag| inm.matches(&tag)) {
        *r.status_mut() = StatusCode::NOT_MODIFIED;
        return r;
    }
    mark_not_encoded(ctx, &mut r);
    let headers = r.headers_mut();
    headers.insert(CONTENT_TYPE, HeaderValue::from_static(DICTIONARY_TYPE));
    headers.insert(CONTENT_LENGTH, HeaderValue::from(served.file.len()));
    if !ctx.head {
        *r.body_mut() = DeltaBody::full(served.file.clone(), None);
    }
    r
}

/// Rule 14 for the dictionary endpoint's own answers (never a 304: see [`not_encoded`]).
fn mark_not_encoded<B>(ctx: &RequestContext, r: &mut Response<DeltaBody<B>>) {
    if ctx.avail_present {
        r.headers_mut().insert(X_SDCH_ENCODE.clone(), HeaderValue::from_static("0"));
    }
}

/// Whether this request could get an SDCH body: HTTP/1.1 or later, `sdch` accepted, and a
/// dictionary advertised whose scope covers it. Only then does a HEAD need the body.
pub(crate) fn could_encode(ctx: &RequestContext, config: &Config) -> bool {
    ctx.http11 && ctx.accepts_sdch && advertised(ctx, config).is_some()
}

/// The first dictionary the request advertises whose scope covers it (rules 4 and 11).
fn advertised<'c>(ctx: &RequestContext, config: &'c Config) -> Option<&'c Served> {
    let (host, port, path) = ctx.scope()?;
    ctx.avail.ids().iter().find_map(|id| {
        config
            .dictionaries
            .iter()
            .find(|s| s.dictionary.client_id() == *id && s.dictionary.can_use(host, port, path).is_ok())
    })
}

/// The dictionary to suggest in `Get-Dictionary`: one covering the request that a client
/// fetching it from this host would store (rule 10), the most specific `Path` first. Only
/// one, since Chromium fetches only the first URL (rule 16).
fn suggestion<'c>(ctx: &RequestContext, config: &'c Config) -> Option<&'c HeaderValue> {
    let (host, port, path) = ctx.scope()?;
    config
        .dictionaries
        .iter()
        .filter(|s| s.dictionary.can_set(host, port).is_ok() && s.dictionary.can_use(host, port, path).is_ok())
        .filter_map(|s| Some((s.dictionary.path().map_or(0, str::len), s.advert.as_ref()?)))
        // max_by_key keeps the last of equals: reverse so that the first added wins ties.
        .rev()
        .max_by_key(|(specificity, _)| *specificity)
        .map(|(_, advert)| advert)
}

pub(crate) async fn respond<B, C, P>(
    ctx: RequestContext,
    layer: SdchLayer<C, P>,
    response: Response<B>,
) -> Response<DeltaBody<B>>
where
    B: Body<Data = Bytes> + Send + 'static,
    B::Error: Into<BoxError>,
    C: DeltaCache,
    P: Predicate,
{
    let config = &layer.config;
    let (mut parts, body) = response.into_parts();
    let len = known_length(&parts, &body);
    if let Some(reason) = ineligible(ctx.get, &parts, len, config.max_body, &layer.predicate) {
        tracing::debug!(path = ctx.path, status = parts.status.as_u16(), reason, "sdch: pass through");
        // A 304 stands for the 200 it validates, and must carry the Vary that one would:
        // the one an eligible resource's 200 gets (rule 13). What the 304 shows of the
        // resource (its Content-Type, `no-transform`) can tell that it is not one; a 304
        // showing nothing gets it, which costs a cache at most a lookup.
        if ctx.get && parts.status == http::StatusCode::NOT_MODIFIED {
            // The SDCH body it validates had a weak tag and `private`: so does the 304.
            let coded = crate::headers::revalidates_coded(&ctx.if_none_match, config.limits, &mut parts.headers);
            if coded {
                make_private(&mut parts.headers);
            }
            // The predicate judges the 200 this 304 stands for, so it is shown one.
            parts.status = http::StatusCode::OK;
            let predicate_excludes = !layer.predicate.should_delta(&parts);
            parts.status = http::StatusCode::NOT_MODIFIED;
            let excluded = predicate_excludes
                || crate::headers::has_token(&parts.headers, &http::header::CACHE_CONTROL, "no-transform");
            if coded || !excluded {
                add_vary(&mut parts.headers, &VARY_FIELDS);
            }
        }
        not_encoded(&ctx, &mut parts);
        return crate::delta::body::untouched(ctx.head, parts, body);
    }
    // Rule 13: every variant of an eligible resource, encoded or not, varies with both.
    add_vary(&mut parts.headers, &VARY_FIELDS);
    let usable = ctx.http11.then(|| advertised(&ctx, config)).flatten();
    let Some(served) = usable.filter(|_| ctx.accepts_sdch) else {
        if usable.is_none()
            && ctx.accepts_sdch
            && ctx.http11
            && let Some(advert) = suggestion(&ctx, config)
        {
            parts.headers.insert(GET_DICTIONARY.clone(), advert.clone());
        }
        tracing::debug!(path = ctx.path, avail = ctx.avail_present, "sdch: identity, no usable dictionary");
        not_encoded(&ctx, &mut parts);
        return crate::delta::body::untouched(ctx.head, parts, body);
    };
    let collected = match Limited::new(body, config.max_body as usize).collect().await {
        Ok(c) => c,
        // The inner body broke: the client must see the failure.
        Err(e) => {
            tracing::debug!(path = ctx.path, error = %e, "sdch: inner body failed");
            // Keep the announced length, so that even an HTTP/1.0 client sees the abort as a
            // short body rather than a complete one.
            if let Some(len) = len {
                set_length(&mut parts.headers, len as usize);
            }
            return Response::from_parts(parts, DeltaBody::failed(e));
        }
    };
    let mut trailers = collected.trailers().cloned();
    let identity = collected.to_bytes();
    let gzip = config.gzip && ctx.accepts_gzip;
    // The delta layer inside may have hashed these bytes already.
    let known = parts.extensions.get::<ContentHash>().map(|h| h.0.clone());
    let Some((encoded, coding)) =
        cached_encode(&layer.cache, served, identity.clone(), known, gzip, config.clone()).await
    else {
        tracing::debug!(path = ctx.path, bytes = identity.len(), "sdch: declined, no smaller than the body");
        not_encoded(&ctx, &mut parts);
        set_length(&mut parts.headers, identity.len());
        let body = if ctx.head { DeltaBody::empty() } else { DeltaBody::full(identity, trailers) };
        return Response::from_parts(parts, body);
    };
    tracing::debug!(
        path = ctx.path,
        dictionary = %served.dictionary.client_id(),
        coding,
        bytes = identity.len(),
        encoded = encoded.len(),
        "sdch: encoded"
    );
    let headers = &mut parts.headers;
    headers.insert(CONTENT_ENCODING, HeaderValue::from_static(coding));
    set_length(headers, encoded.len());
    // Ranges of the encoded body are not served, and digests describe other bytes.
    headers.remove(ACCEPT_RANGES);
    for name in DIGESTS {
        headers.remove(name);
        if let Some(t) = trailers.as_mut() {
            t.remove(name);
        }
    }
    make_private(headers);
    weaken_etag(headers);
    let body = if ctx.head { DeltaBody::empty() } else { DeltaBody::full(encoded, trailers) };
    Response::from_parts(parts, body)
}

/// Fields that describe the identity body's bytes, as headers or trailers.
const DIGESTS: [&str; 4] = ["content-md5", "digest", "content-digest", "repr-digest"];

/// Rule 14: a request that advertised dictionaries gets `X-Sdch-Encode: 0` on a response the
/// layer did not encode. Not on a 304, whose headers update a stored response that may well
/// be encoded.
fn not_encoded(ctx: &RequestContext, parts: &mut http::response::Parts) {
    if ctx.avail_present && parts.status != StatusCode::NOT_MODIFIED {
        parts.headers.insert(X_SDCH_ENCODE.clone(), HeaderValue::from_static("0"));
    }
}

/// [`encode`] through the cache: keyed by the dictionary (its client and server ids, which
/// are its SHA-256), the SHA-256 of the content (`known` when a layer inside computed it),
/// and whether gzip may follow.
async fn cached_encode<C: DeltaCache>(
    cache: &C,
    served: &Served,
    identity: Bytes,
    known: Option<StrongTag>,
    gzip: bool,
    config: Arc<Config>,
) -> Option<(Bytes, &'static str)> {
    let dictionary = format!("{}{}", served.dictionary.client_id(), served.dictionary.server_id());
    let dictionary = StrongTag::from_opaque(&dictionary)?;
    let content = match known {
        Some(tag) => tag,
        None => StrongTag::of_off_thread(identity.clone()).await,
    };
    // The coding is decided by the encode (gzip only when smaller), so it travels in the
    // cached bytes' first byte: 0 for `sdch`, 1 for `sdch, gzip`.
    let key = DeltaKey::new(
        ResourceKey::new("sdch"),
        dictionary,
        content,
        if gzip { "sdch, gzip if smaller" } else { "sdch" },
    );
    let dict = served.dictionary.clone();
    let stored = cache
        .get_or_compute(key, async move {
            let (body, coding) = encode(dict, identity, gzip, config).await?;
            let mut tagged = Vec::with_capacity(body.len() + 1);
            tagged.push(u8::from(coding == "sdch, gzip"));
            tagged.extend_from_slice(&body);
            Some(Bytes::from(tagged))
        })
        .await?;
    let coding = match stored.first()? {
        1 => "sdch, gzip",
        _ => "sdch",
    };
    Some((stored.slice(1..), coding))
}

/// SDCH of `identity`, then gzip when asked for and smaller, or `None` when the result would
/// not be smaller than `identity`. Runs on tokio's blocking pool when there is one.
async fn encode(
    dictionary: super::SdchDictionary,
    identity: Bytes,
    gzip: bool,
    config: Arc<Config>,
) -> Option<(Bytes, &'static str)> {
    let encoder = SdchEncoder::new().level(config.level).checksum(config.checksum);
    let work = move || {
        let sdch = encoder.encode(&dictionary, &identity);
        let (out, coding) = match gzip.then(|| gzip_bytes(&sdch)).flatten() {
            Some(gz) if gz.len() < sdch.len() => (gz, "sdch, gzip"),
            _ => (sdch, "sdch"),
        };
        (out.len() < identity.len()).then(|| (Bytes::from(out), coding))
    };
    // Bounded concurrency: each encode holds a core for up to max_body of work. The permit
    // goes with the work, not with this future: a client that hangs up does not stop the
    // blocking job, and must not free its slot for another while it runs.
    let permit = config.encoders.clone().acquire_owned().await.ok();
    let work = move || {
        let _permit = permit;
        work()
    };
    match tokio::runtime::Handle::try_current() {
        Ok(handle) => handle.spawn_blocking(work).await.ok().flatten(),
        Err(_) => work(),
    }
}

fn gzip_bytes(data: &[u8]) -> Option<Vec<u8>> {
    use std::io::Write;
    let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    e.write_all(data).ok()?;
    e.finish().ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn authority_prefers_the_uri_and_defaults_the_port_by_scheme() {
        let parts = |uri: &str, host: Option<&'static str>| {
            let mut b = http::Request::get(uri);
            if let Some(h) = host {
                b = b.header(HOST, h);
            }
            b.body(()).unwrap().into_parts().0
        };
        assert_eq!(authority(&parts("/", Some("Example.com:8080")), 80), Some(("Example.com".into(), 8080)));
        assert_eq!(authority(&parts("/", Some("example.com")), 443), Some(("example.com".into(), 443)));
        assert_eq!(
            authority(&parts("https://example.org/x", Some("example.com")), 80),
            Some(("example.org".into(), 443))
        );
        assert_eq!(authority(&parts("http://example.org/x", None), 443), Some(("example.org".into(), 80)));
        assert_eq!(authority(&parts("/", Some("[::1]:81")), 80), Some(("[::1]".into(), 81)));
        assert_eq!(authority(&parts("/", Some("bad host")), 80), None);
        assert_eq!(authority(&parts("/", None), 80), None);
    }

    #[tokio::test]
    async fn an_encode_keeps_its_permit_after_its_caller_hangs_up() {
        // A client that hangs up drops this future, not the blocking job it started: the
        // slot must stay taken until that job ends, or hanging up would lift the bound.
        let config = crate::dictionary::sdch::SdchLayer::new().max_concurrent_encodes(1).config.clone();
        let dict = super::super::SdchDictionary::builder("example.com").payload(vec![b'a'; 1000]).build().unwrap();
        let mut x = 1u64;
        let identity: Vec<u8> = (0..8 << 20)
            .map(|_| {
                x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                (x >> 56) as u8
            })
            .collect();
        let mut job = Box::pin(encode(dict, Bytes::from(identity), false, config.clone()));
        assert!(futures_lite::future::poll_once(&mut job).await.is_none(), "the encode is running");
        drop(job);
        assert_eq!(config.encoders.available_permits(), 0, "released while the work still runs");
        let freed = tokio::time::timeout(std::time::Duration::from_secs(60), config.encoders.acquire()).await;
        assert!(freed.is_ok(), "the permit comes back when the work ends");
    }
}
