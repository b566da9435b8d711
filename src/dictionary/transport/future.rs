//! The response side: eligibility, dictionary registration, and the choice between a
//! dictionary-compressed body and the identity one.

use super::DictionaryCoding;
use super::cors::FetchMetadata;
use super::layer::DictionaryLayer;
use super::plain::PlainCoding;
use super::stats::Counters;
use crate::delta::{BoxError, DeltaBody, Predicate};
use crate::dictionary::{DictionaryHash, UseAsDictionary, encode_dcb, encode_dcz, parse_available_dictionary};
use crate::headers::{
    VaryFields, add_vary, has_token, ineligible, known_length, make_private, set_append, set_length, weaken_etag,
};
use crate::negotiate::AcceptEncoding;
use crate::store::{ContentHash, DeltaCache, DeltaKey, DictionaryStore, ResourceKey, StrongTag};
use bytes::Bytes;
use http::header::{ACCEPT_ENCODING, ACCEPT_RANGES, CACHE_CONTROL, CONTENT_ENCODING, EXPIRES, HeaderName, HeaderValue};
use http::{HeaderMap, Method, Response, StatusCode};
use http_body::Body;
use http_body_util::{BodyExt, Limited};

static USE_AS_DICTIONARY: HeaderName = HeaderName::from_static("use-as-dictionary");
static AVAILABLE_DICTIONARY: HeaderName = HeaderName::from_static("available-dictionary");
/// RFC 9842 §6.2, on every variant of an eligible response.
const VARY_FIELDS: VaryFields =
    VaryFields(&["accept-encoding", "available-dictionary"], "accept-encoding, available-dictionary");

/// The layers share one future type: boxed, since the response side awaits the inner
/// future, the body, stores and possibly an encode.
pub use crate::delta::ResponseFuture;

/// What the request offered, captured before it is handed to the inner service.
pub(crate) struct RequestContext {
    pub(crate) head: bool,
    get: bool,
    path: String,
    /// The dictionary the client named and the codings it accepts for it, best first. Empty
    /// codings or no valid hash: nothing to compress with.
    offer: Option<(DictionaryHash, Vec<DictionaryCoding>)>,
    /// The codings without a dictionary the client rates best, in the preferred order; empty
    /// when it names none or the layer does not compress without a dictionary.
    plain: Vec<PlainCoding>,
    /// RFC 9842 §8: false when the request did not come from a secure context.
    secure: bool,
    fetch: FetchMetadata,
    use_as: Option<UseAsDictionary>,
    /// The request carried `Authorization` (RFC 9111 §3.5).
    authorized: bool,
    /// Its If-None-Match lines (references into the request, not copies), for a 304.
    if_none_match: Vec<HeaderValue>,
}

impl RequestContext {
    pub(crate) fn capture<D, C, P>(parts: &http::request::Parts, layer: &DictionaryLayer<D, C, P>) -> Self {
        Counters::add(&layer.stats.0.requests, 1);
        let config = &layer.config;
        let get = parts.method == Method::GET || parts.method == Method::HEAD;
        let accept = get.then(|| {
            AcceptEncoding::parse(parts.headers.get_all(ACCEPT_ENCODING).iter().map(|v| v.as_bytes()), config.limits)
        });
        let offer = accept.as_ref().and_then(|ae| offer(&parts.headers, ae, config.preference));
        let plain = match &accept {
            Some(ae) if config.plain => PlainCoding::accepted(ae),
            _ => Vec::new(),
        };
        RequestContext {
            head: parts.method == Method::HEAD,
            get,
            path: parts.uri.path().to_owned(),
            offer,
            plain,
            secure: config.secure.allows(parts),
            fetch: FetchMetadata::capture(&parts.headers),
            use_as: if get { config.rule.as_ref().and_then(|rule| rule(parts)) } else { None },
            authorized: parts.headers.contains_key(http::header::AUTHORIZATION),
            if_none_match: if get {
                parts.headers.get_all(http::header::IF_NONE_MATCH).iter().cloned().collect()
            } else {
                Vec::new()
            },
        }
    }
}

/// The hash of `Available-Dictionary` and the dictionary codings of `Accept-Encoding` that share
/// the highest q-value, in the configured preference. A hash without a coding, a coding without a hash, a field that is not one
/// 32-byte byte sequence: `None`, and the response goes out as the inner service made it.
/// `Dictionary-ID` is never consulted: the hash alone says which bytes the client holds.
fn offer(
    headers: &HeaderMap,
    ae: &AcceptEncoding,
    preference: [DictionaryCoding; 2],
) -> Option<(DictionaryHash, Vec<DictionaryCoding>)> {
    let mut values = headers.get_all(&AVAILABLE_DICTIONARY).iter();
    let (Some(value), None) = (values.next(), values.next()) else {
        // RFC 9842 §2.2: one field, one hash. Two lines would be a list, which is malformed.
        return None;
    };
    let hash = parse_available_dictionary(value.as_bytes()).ok()?;
    let mut codings: Vec<_> = preference.into_iter().filter(|c| ae.explicitly_accepts(c.as_str())).collect();
    // Higher q first; the sort is stable, so equal q-values keep the configured preference.
    codings.sort_by_key(|c| std::cmp::Reverse(ae.quality(c.as_str())));
    // Only the best rated: between them the server may pick the smaller body; a coding the
    // client rates lower is never sent when a better one is acceptable.
    let best = ae.quality(codings.first()?.as_str());
    codings.retain(|c| ae.quality(c.as_str()) == best);
    Some((hash, codings))
}

/// A 304 validating a variant this layer coded gets that variant's weak tag (see
/// [`crate::headers::revalidates_coded`]) and, when the request offered a dictionary, its
/// `private`.
fn revalidated_coded(ctx: &RequestContext, config: &super::layer::Config, headers: &mut HeaderMap) {
    if crate::headers::revalidates_coded(&ctx.if_none_match, config.limits, headers)
        && config.private
        && ctx.offer.is_some()
    {
        make_private(headers);
    }
}

pub(crate) async fn respond<B, D, C, P>(
    ctx: RequestContext,
    layer: DictionaryLayer<D, C, P>,
    response: Response<B>,
) -> Response<DeltaBody<B>>
where
    B: Body<Data = Bytes> + Send + 'static,
    B::Error: Into<BoxError>,
    D: DictionaryStore,
    C: DeltaCache,
    P: Predicate,
{
    let stats = &layer.stats.0;
    let config = &layer.config;
    let (mut parts, body) = response.into_parts();
    let len = known_length(&parts, &body);
    if let Some(reason) = ineligible(ctx.get, &parts, len, config.max_body, &layer.predicate) {
        tracing::debug!(path = ctx.path, status = parts.status.as_u16(), reason, "dictionary: pass through");
        Counters::add(&stats.passthrough, 1);
        // A 304 stands for the 200 it validates, and must carry the Vary that one would.
        if ctx.get && parts.status == StatusCode::NOT_MODIFIED {
            add_vary(&mut parts.headers, &VARY_FIELDS);
            revalidated_coded(&ctx, config, &mut parts.headers);
        }
        return crate::delta::body::untouched(ctx.head, parts, body);
    }
    // Nothing to keep and nothing to code with: the body streams on as it comes, varied like
    // every other variant, instead of being held whole (up to `max_body`) for nothing.
    let needs_body = ctx.use_as.is_some()
        || parts.headers.contains_key(&USE_AS_DICTIONARY)
        || (ctx.offer.is_some() && ctx.secure)
        || !ctx.plain.is_empty();
    if !needs_body {
        add_vary(&mut parts.headers, &VARY_FIELDS);
        return crate::delta::body::untouched(ctx.head, parts, body);
    }
    let collected = match Limited::new(body, config.max_body as usize).collect().await {
        Ok(c) => c,
        Err(e) => {
            // The inner body broke: the client must see the failure, and nothing is kept.
            tracing::debug!(path = ctx.path, error = %e, "dictionary: inner body failed");
            if let Some(len) = len {
                set_length(&mut parts.headers, len as usize);
            }
            return Response::from_parts(parts, DeltaBody::failed(e));
        }
    };
    let trailers = collected.trailers().cloned();
    let body = collected.to_bytes();
    add_vary(&mut parts.headers, &VARY_FIELDS);

    // The delta layer inside may have hashed these bytes already.
    let known = parts.extensions.get::<ContentHash>().map(|h| h.0.clone());
    let mut body_tag = register(&ctx, &layer, &mut parts.headers, &body, known.clone()).await.or(known);

    if let Some((hash, codings)) = &ctx.offer {
        if !ctx.secure {
            tracing::debug!(path = ctx.path, "dictionary: offered outside a secure context");
            Counters::add(&stats.refused, 1);
        } else if !ctx.fetch.allows(&parts.headers) {
            tracing::debug!(path = ctx.path, "dictionary: §9.3.3 refused (cross-origin, not readable)");
            Counters::add(&stats.refused, 1);
        } else {
            let dict_tag = tag_of(hash);
            match layer.store.get(&dict_tag).await {
                None => {
                    tracing::debug!(path = ctx.path, dictionary = %dict_tag, "dictionary: not held");
                    Counters::add(&stats.dictionary_misses, 1);
                }
                Some(dictionary) => {
                    let tag = match body_tag.take() {
                        Some(t) => t,
                        None => StrongTag::of_off_thread(body.clone()).await,
                    };
                    body_tag = Some(tag.clone());
                    let encoded = encoded(&layer, codings, *hash, dict_tag, dictionary, tag, body.clone()).await;
                    if let Some((coding, encoded)) = encoded {
                        return compressed(&ctx, &layer, parts, Coding::Dictionary(coding), encoded, body.len());
                    }
                    tracing::debug!(path = ctx.path, "dictionary: declined, not smaller");
                    Counters::add(&stats.declined, 1);
                }
            }
        }
    }
    if !ctx.plain.is_empty() {
        let body_tag = match body_tag {
            Some(t) => t,
            None => StrongTag::of_off_thread(body.clone()).await,
        };
        if let Some((coding, encoded)) = plain_encoded(&layer, &ctx.plain, body_tag, body.clone()).await {
            return compressed(&ctx, &layer, parts, Coding::Plain(coding), encoded, body.len());
        }
    }
    set_length(&mut parts.headers, body.len());
    let body = if ctx.head { DeltaBody::empty() } else { DeltaBody::full(body, trailers) };
    Response::from_parts(parts, body)
}

/// A coding the layer sends: with the client's dictionary, or without one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Coding {
    Dictionary(DictionaryCoding),
    Plain(PlainCoding),
}

impl Coding {
    fn as_str(self) -> &'static str {
        match self {
            Coding::Dictionary(c) => c.as_str(),
            Coding::Plain(c) => c.as_str(),
        }
    }
}

/// RFC 9842 §2.2.2: a `match` pattern is resolved against the dictionary's URL and must stay
/// on its origin; a client ignores one that names another scheme or host. A path (relative or
/// absolute) always does; an absolute URL or `//host` is not taken for one here, since the
/// layer cannot tell which origin the client sees.
fn same_origin_pattern(pattern: &str) -> bool {
    !pattern.starts_with("//") && !pattern.split('/').next().is_some_and(|first| first.contains(':'))
}

/// Announces and keeps the response as a dictionary when the rule or the inner service says
/// it is one; returns its tag when it computed it.
async fn register<D: DictionaryStore, C, P>(
    ctx: &RequestContext,
    layer: &DictionaryLayer<D, C, P>,
    headers: &mut HeaderMap,
    body: &Bytes,
    known: Option<StrongTag>,
) -> Option<StrongTag> {
    // One store serves every client: keep only what a shared cache may (RFC 9842 §9.2), and
    // as the delta layer keeps its bases: not what varies by who asked, nor what sets a cookie.
    let cc = |directive: &str| has_token(headers, &CACHE_CONTROL, directive);
    let shareable = !crate::headers::has_bare_token(headers, &CACHE_CONTROL, "private")
        && (!ctx.authorized || cc("public") || cc("s-maxage") || cc("must-revalidate"))
        && (!headers.contains_key(http::header::SET_COOKIE) || cc("public") || cc("s-maxage"))
        && crate::headers::varies_only_by_presentation(headers);
    if !shareable && !layer.config.private_dictionaries {
        return None;
    }
    // Everything that keeps the bytes from being a dictionary is checked before a header is
    // added: announcing one the store does not keep would have the browser advertise it (and
    // prefer it, by its longer match) where nothing can be compressed with it.
    let ours = match headers.get(&USE_AS_DICTIONARY) {
        Some(_) => None,
        None => {
            let value = ctx.use_as.as_ref()?.to_header_value();
            match value.ok().and_then(|v| HeaderValue::from_str(&v).ok()) {
                Some(v) => Some(v),
                None => {
                    tracing::warn!(path = ctx.path, "dictionary: the rule's Use-As-Dictionary is invalid; not sent");
                    return None;
                }
            }
        }
    };
    // A value the client would ignore makes no dictionary: do not keep bytes nobody can name.
    let value = ours.as_ref().or_else(|| headers.get(&USE_AS_DICTIONARY))?;
    let valid = UseAsDictionary::parse(value.as_bytes()).is_ok_and(|u| {
        *u.dictionary_type() == crate::dictionary::DictionaryType::Raw && same_origin_pattern(u.pattern())
    });
    // `max-age=0` is a dictionary no client registers (it is never fresh).
    let stale = crate::headers::max_age_is_zero(headers);
    if !valid
        || stale
        || has_token(headers, &CACHE_CONTROL, "no-store")
        || body.len() as u64 > layer.config.max_dictionary
    {
        return None;
    }
    if let Some(v) = ours {
        headers.insert(USE_AS_DICTIONARY.clone(), v);
    }
    // §2.2.1: only a fresh dictionary is used, so it needs explicit freshness.
    let fresh = has_token(headers, &CACHE_CONTROL, "max-age")
        || has_token(headers, &CACHE_CONTROL, "s-maxage")
        || headers.contains_key(EXPIRES);
    if !fresh {
        set_append(headers, CACHE_CONTROL, &format!("max-age={}", layer.config.dictionary_max_age));
    }
    // Held already under the response's own tag (the delta layer's, or a trusted service's):
    // the store keeps bytes under their SHA-256, so these bytes under that tag mean the tag is
    // theirs, and a multi-megabyte LOD is not hashed again on every request.
    let etag = headers
        .get(http::header::ETAG)
        .and_then(|v| crate::negotiate::EntityTag::parse(v.as_bytes()))
        .and_then(|t| StrongTag::from_entity_tag(&t));
    if let Some(tag) = etag
        && let Some(held) = layer.store.get(&tag).await
        && ((held.as_ptr() == body.as_ptr() && held.len() == body.len()) || held == *body)
    {
        Counters::add(&layer.stats.0.registered, 1);
        return Some(tag);
    }
    let tag = match known {
        Some(tag) => tag,
        None => StrongTag::of_off_thread(body.clone()).await,
    };
    layer.store.insert(tag.clone(), body.clone()).await;
    Counters::add(&layer.stats.0.registered, 1);
    Some(tag)
}

/// The cache key of `body` compressed with `coding` against `dictionary`.
pub(super) fn cache_key(coding: DictionaryCoding, dictionary: StrongTag, body: StrongTag) -> DeltaKey {
    // Both tags are SHA-256 of bytes, so one namespace serves every resource.
    DeltaKey::new(ResourceKey::new("rfc9842"), dictionary, body, coding.as_str())
}

/// `body` compressed against `dictionary`, or `None` when that is no smaller (or failed).
pub(super) fn encode(
    coding: DictionaryCoding,
    dictionary: &[u8],
    hash: &DictionaryHash,
    body: &[u8],
    level: i32,
    quality: u32,
) -> Option<Bytes> {
    let out = match coding {
        DictionaryCoding::Dcz => encode_dcz(dictionary, hash, body, level),
        DictionaryCoding::Dcb => encode_dcb(dictionary, hash, body, quality),
    };
    match out {
        Ok(out) => (out.len() < body.len()).then(|| Bytes::from(out)),
        Err(e) => {
            tracing::warn!(error = %e, "dictionary: compression failed");
            None
        }
    }
}

/// The coding to send and its body: the smallest cached one among the codings the client
/// rates best (a prepared pair may hold a `dcb` body smaller than the preferred `dcz`), else
/// the first of them, computed now and cached. `None`: no smaller than the body.
async fn encoded<D, C: DeltaCache, P>(
    layer: &DictionaryLayer<D, C, P>,
    codings: &[DictionaryCoding],
    hash: DictionaryHash,
    dict_tag: StrongTag,
    dictionary: Bytes,
    body_tag: StrongTag,
    body: Bytes,
) -> Option<(DictionaryCoding, Bytes)> {
    let keys = codings.iter().map(|&c| (c, cache_key(c, dict_tag.clone(), body_tag.clone()))).collect();
    let (level, quality) = (layer.config.dcz_level, layer.config.dcb_quality);
    cached_or_computed(layer, keys, move |first| encode(first, &dictionary, &hash, &body, level, quality)).await
}

/// As [`encoded`], without a dictionary.
async fn plain_encoded<D, C: DeltaCache, P>(
    layer: &DictionaryLayer<D, C, P>,
    codings: &[PlainCoding],
    body_tag: StrongTag,
    body: Bytes,
) -> Option<(PlainCoding, Bytes)> {
    let keys = codings.iter().map(|&c| (c, c.cache_key(body_tag.clone()))).collect();
    let settings = layer.config.on_the_fly();
    cached_or_computed(layer, keys, move |first: PlainCoding| first.encode(&body, settings)).await
}

/// The smallest body cached under `keys`, else (unless the first coding was found no smaller
/// before) the first coding's body, computed by `compute` on the blocking pool, at most
/// `max_concurrent_encodings` at a time, and cached.
async fn cached_or_computed<K, D, C, P>(
    layer: &DictionaryLayer<D, C, P>,
    keys: Vec<(K, DeltaKey)>,
    compute: impl FnOnce(K) -> Option<Bytes> + Send + 'static,
) -> Option<(K, Bytes)>
where
    K: Copy + PartialEq + Send + 'static,
    C: DeltaCache,
{
    let (first, first_key) = keys.first().cloned()?;
    let mut best: Option<(K, Bytes)> = None;
    let mut declined = false;
    for (coding, key) in keys {
        let cached = match layer.prepared.get(&key).await {
            Some(Some(prepared)) => Some(Some(prepared)),
            _ => layer.cache.get(&key).await,
        };
        match cached {
            Some(Some(cached)) if best.as_ref().is_none_or(|(_, b)| cached.len() < b.len()) => {
                best = Some((coding, cached));
            }
            Some(None) if coding == first => declined = true,
            _ => {}
        }
    }
    if best.is_some() || declined {
        return best;
    }
    // The permit before the work is detached, as in the delta layer: a request waits for it,
    // not a detached task holding a body. A request for an encoding another is computing
    // waits for that one without a permit: a crowd asking for one new body must not take
    // every permit from the other bodies' encodings.
    let encoders = layer.config.encoders.clone();
    let computing = layer.config.computing.clone();
    let in_progress = computing.lock().is_ok_and(|set| set.contains(&first_key));
    let permit = if in_progress { None } else { encoders.clone().acquire_owned().await.ok() };
    let cache = layer.cache.clone();
    let computed = layer.stats.clone();
    let marked = first_key.clone();
    let fill = async move {
        let held = permit.is_some();
        let _permit = permit;
        cache
            .get_or_compute(first_key, async move {
                let _computing = crate::store::Computing::mark(computing, marked);
                // The computation waited for has gone (evicted as it ended): this one
                // computes, and takes its permit after all.
                let _late = if held { None } else { encoders.acquire_owned().await.ok() };
                Counters::add(&computed.0.encodings_computed, 1);
                let work = move || compute(first);
                match tokio::runtime::Handle::try_current() {
                    Ok(handle) => handle.spawn_blocking(work).await.ok().flatten(),
                    Err(_) => work(),
                }
            })
            .await
    };
    // Detached, as in the delta layer: a client that goes away must not abort the work, or
    // the next request would start it again.
    let encoded = match tokio::runtime::Handle::try_current() {
        Ok(handle) => handle.spawn(fill).await.ok().flatten(),
        Err(_) => fill.await,
    };
    encoded.map(|e| (first, e))
}

fn compressed<B>(
    ctx: &RequestContext,
    layer: &DictionaryLayer<impl Sized, impl Sized, impl Sized>,
    mut parts: http::response::Parts,
    coding: Coding,
    encoded: Bytes,
    identity_len: usize,
) -> Response<DeltaBody<B>> {
    let stats = &layer.stats.0;
    tracing::debug!(
        path = ctx.path,
        coding = coding.as_str(),
        bytes = identity_len,
        sent = encoded.len(),
        "dictionary: compressed"
    );
    Counters::add(
        match coding {
            Coding::Dictionary(DictionaryCoding::Dcz) => &stats.dcz,
            Coding::Dictionary(DictionaryCoding::Dcb) => &stats.dcb,
            Coding::Plain(_) => &stats.plain,
        },
        1,
    );
    Counters::add(&stats.bytes_saved, identity_len.saturating_sub(encoded.len()) as u64);
    let headers = &mut parts.headers;
    headers.remove(CONTENT_ENCODING);
    headers.insert(CONTENT_ENCODING, HeaderValue::from_static(coding.as_str()));
    set_length(headers, encoded.len());
    // Ranges and digests describe the identity bytes, not these.
    headers.remove(ACCEPT_RANGES);
    for name in ["content-digest", "repr-digest", "content-md5", "digest"] {
        headers.remove(name);
    }
    weaken_etag(headers);
    // Only dictionary codings: a shared cache keying on `Accept-Encoding` alone would hand a
    // body that needs a dictionary to a client without it. Plain codings are what every
    // cache knows how to vary on.
    if layer.config.private && matches!(coding, Coding::Dictionary(_)) {
        make_private(headers);
    }
    let body = if ctx.head { DeltaBody::empty() } else { DeltaBody::full(encoded, None) };
    Response::from_parts(parts, body)
}

pub(super) fn tag_of(hash: &DictionaryHash) -> StrongTag {
    use base64::Engine;
    let opaque = base64::engine::general_purpose::URL_SAFE_NO_PAD.encode(hash.as_bytes());
    // Base64url is always valid etagc.
    StrongTag::from_opaque(&opaque).unwrap_or_else(|| StrongTag::of(hash.as_bytes()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_dictionary_hash_and_the_store_tag_agree() {
        let d = b"This is a test dictionary.\n";
        assert_eq!(tag_of(&DictionaryHash::of(d)), StrongTag::of(d));
    }

    fn headers(pairs: &[(&str, &str)]) -> HeaderMap {
        let mut h = HeaderMap::new();
        for (k, v) in pairs {
            h.append(HeaderName::from_bytes(k.as_bytes()).unwrap(), v.parse().unwrap());
        }
        h
    }

    #[test]
    fn offers_need_one_valid_hash_and_an_explicit_coding() {
        let hash = DictionaryHash::of(b"d").to_header_value();
        let pref = [DictionaryCoding::Dcz, DictionaryCoding::Dcb];
        let limits = crate::negotiate::ListLimits::default();
        let got = |pairs: &[(&str, &str)]| {
            let h = headers(pairs);
            let ae = AcceptEncoding::parse(h.get_all(ACCEPT_ENCODING).iter().map(|v| v.as_bytes()), limits);
            offer(&h, &ae, pref).map(|(_, c)| c)
        };
        use DictionaryCoding::{Dcb, Dcz};
        assert_eq!(got(&[("available-dictionary", &hash), ("accept-encoding", "br, dcb, dcz")]), Some(vec![Dcz, Dcb]));
        assert_eq!(got(&[("available-dictionary", &hash), ("accept-encoding", "dcb, dcz;q=0.5")]), Some(vec![Dcb]));
        assert_eq!(got(&[("available-dictionary", &hash), ("accept-encoding", "dcz;q=0, dcb")]), Some(vec![Dcb]));
        assert_eq!(got(&[("available-dictionary", &hash), ("accept-encoding", "*")]), None);
        assert_eq!(got(&[("available-dictionary", &hash), ("accept-encoding", "gzip")]), None);
        assert_eq!(got(&[("accept-encoding", "dcb, dcz")]), None);
        assert_eq!(got(&[("available-dictionary", ":AAAA:"), ("accept-encoding", "dcz")]), None);
        assert_eq!(
            got(&[("available-dictionary", &hash), ("available-dictionary", &hash), ("accept-encoding", "dcz")]),
            None
        );
    }
}
