//! The response side: eligibility, ETag, instance storage, and the 304 / 226 / 200 / 406
//! decision of RFC 3229 §10.3 and §10.5.3.

use super::body::{BoxError, DeltaBody};
use super::layer::DeltaLayer;
use super::predicate::Predicate;
use super::stats::Counters;
use crate::headers::{
    VaryFields, add_vary, has_token, ineligible, known_length, set, set_append, set_length, varies_only_by_presentation,
};
use crate::negotiate::{AcceptIm, EntityTag, IfNoneMatch};
use crate::store::{DeltaCache, DeltaKey, InstanceFields, InstanceStore, ResourceKey, StrongTag};
use crate::vcdiff::Encoder;
use bytes::Bytes;
use http::header::{
    ACCEPT_RANGES, CACHE_CONTROL, CONTENT_LOCATION, CONTENT_RANGE, DATE, ETAG, EXPIRES, HeaderName, HeaderValue,
    IF_MATCH, IF_NONE_MATCH, IF_RANGE, IF_UNMODIFIED_SINCE, RANGE, SET_COOKIE, VARY,
};
use http::{HeaderMap, Method, Response, StatusCode};
use http_body::Body;
use http_body_util::{BodyExt, Limited};
use std::future::Future;
use std::pin::Pin;
use std::task::{Context, Poll};

static A_IM: HeaderName = HeaderName::from_static("a-im");
static IM: HeaderName = HeaderName::from_static("im");
static DELTA_BASE: HeaderName = HeaderName::from_static("delta-base");
static CONTENT_DIGEST: HeaderName = HeaderName::from_static("content-digest");
static CONTENT_MD5: HeaderName = HeaderName::from_static("content-md5");
const VARY_FIELDS: VaryFields = VaryFields(&["A-IM", "If-None-Match"], "A-IM, If-None-Match");

type Boxed<B, E> = Pin<Box<dyn Future<Output = Result<Response<DeltaBody<B>>, E>> + Send>>;

/// Future of the responses of the layers' services: [`Delta`](super::Delta), and the dictionary
/// layers' `DictionaryCompression` and `Sdch`.
///
/// Boxed: the response side awaits the inner future, then possibly the body, the store and a
/// delta computation; a hand-written state machine would buy little next to those.
pub struct ResponseFuture<B, E> {
    inner: Boxed<B, E>,
}

impl<B, E> ResponseFuture<B, E> {
    pub(crate) fn new(f: impl Future<Output = Result<Response<DeltaBody<B>>, E>> + Send + 'static) -> Self {
        ResponseFuture { inner: Box::pin(f) }
    }
}

impl<B, E> std::fmt::Debug for ResponseFuture<B, E> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ResponseFuture").finish_non_exhaustive()
    }
}

impl<B, E> Future for ResponseFuture<B, E> {
    type Output = Result<Response<DeltaBody<B>>, E>;

    fn poll(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Self::Output> {
        self.inner.as_mut().poll(cx)
    }
}

/// A response extension: the layer serves the response as usual (with its ETag, and as a
/// delta against a held base when asked) but does not keep it as a base for later deltas.
///
/// For responses that are many and short-lived beside a few that matter, which would otherwise
/// push those out of the store's per-resource list: `tower-delta serve` marks the LODs it cuts
/// at any ratio a client asks for, so that the listed ones stay bases.
///
/// ```
/// use http::Response;
/// use tower_delta::delta::NotABase;
///
/// let mut response = Response::new(());
/// response.extensions_mut().insert(NotABase);
/// assert!(response.extensions().get::<NotABase>().is_some());
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct NotABase;

/// What the request asked for, captured before it is handed to the inner service.
pub(crate) struct RequestContext {
    pub(crate) head: bool,
    get: bool,
    /// 226 only to HTTP/1.1 and later: an HTTP/1.0 cache ignores Cache-Control and would take
    /// an unknown 2xx for a 200, storing the delta as the body.
    delta_capable_version: bool,
    pub(crate) resource: ResourceKey,
    // HeaderValues: a server's parsed request holds them as slices of its read buffer, so
    // keeping them is a reference count, not a copy.
    a_im: Vec<HeaderValue>,
    if_none_match: Vec<HeaderValue>,
    /// If-Match or If-Unmodified-Since: RFC 9110 evaluates these before If-None-Match, so
    /// their presence means "answer as the inner service did".
    strict_conditions: bool,
    range: Option<HeaderValue>,
    if_range: Option<HeaderValue>,
    /// The request carried `Authorization` (RFC 9111 §3.5).
    authorized: bool,
    /// `range` follows `vcdiff` in A-IM (RFC 3229 §4.1/§5.7): Range and If-Range are about
    /// the delta, so the inner service must not see them.
    pub(crate) range_im: bool,
}

impl RequestContext {
    pub(crate) fn capture<S, C, P>(parts: &http::request::Parts, layer: &DeltaLayer<S, C, P>) -> Self {
        Counters::add(&layer.stats.0.requests, 1);
        let raw = |name: &HeaderName| -> Vec<HeaderValue> { parts.headers.get_all(name).iter().cloned().collect() };
        let a_im = raw(&A_IM);
        let range_im = parts.headers.contains_key(RANGE) && {
            let parsed = AcceptIm::parse(a_im.iter().map(HeaderValue::as_bytes), layer.config.limits);
            range_follows_vcdiff(&parsed)
        };
        RequestContext {
            head: parts.method == Method::HEAD,
            get: parts.method == Method::GET || parts.method == Method::HEAD,
            delta_capable_version: parts.version >= http::Version::HTTP_11,
            resource: (layer.config.scope)(parts),
            a_im,
            if_none_match: raw(&IF_NONE_MATCH),
            strict_conditions: parts.headers.contains_key(IF_MATCH) || parts.headers.contains_key(IF_UNMODIFIED_SINCE),
            range: parts.headers.get(RANGE).cloned(),
            if_range: parts.headers.get(IF_RANGE).cloned(),
            authorized: parts.headers.contains_key(http::header::AUTHORIZATION),
            range_im,
        }
    }
}

pub(crate) async fn respond<B, S, C, P>(
    ctx: RequestContext,
    layer: std::sync::Arc<DeltaLayer<S, C, P>>,
    response: Response<B>,
) -> Response<DeltaBody<B>>
where
    B: Body<Data = Bytes> + Send + 'static,
    B::Error: Into<BoxError>,
    S: InstanceStore,
    C: DeltaCache,
    P: Predicate,
{
    let stats = &layer.stats.0;
    let (mut parts, body) = response.into_parts();
    let len = known_length(&parts, &body);
    if let Some(reason) = ineligible(ctx.get, &parts, len, layer.config.max_body, &layer.predicate) {
        tracing::debug!(
            resource = ctx.resource.as_str(),
            status = parts.status.as_u16(),
            reason,
            "delta: pass through"
        );
        Counters::add(&stats.passthrough, 1);
        // A 304 answering a tag of the inner service's that the client named keeps it: the
        // client finds the copy it updates by that tag (RFC 9111 §4.3.4).
        // So does a 206 to an If-Range naming it: the client joins the parts by that tag
        // (RFC 9110 §15.3.7.3).
        let theirs = (!layer.config.trust_inner_etag)
            .then(|| parts.headers.get(ETAG).and_then(|v| EntityTag::parse(v.as_bytes().trim_ascii())))
            .flatten();
        let answers_their_tag = theirs.as_ref().is_some_and(|t| match parts.status {
            StatusCode::NOT_MODIFIED => {
                IfNoneMatch::parse(ctx.if_none_match.iter().map(HeaderValue::as_bytes), layer.config.limits).matches(t)
            }
            StatusCode::PARTIAL_CONTENT => ctx
                .if_range
                .as_ref()
                .and_then(|v| EntityTag::parse(crate::negotiate::trim(v.as_bytes())))
                .is_some_and(|asked| asked.strong_eq(t)),
            _ => false,
        });
        if theirs.is_some() && !answers_their_tag {
            layer.config.inner_tags.retag(&mut parts.headers, &ctx.resource);
        }
        return crate::delta::body::untouched(ctx.head, parts, body);
    }
    let collected = match Limited::new(body, layer.config.max_body as usize).collect().await {
        Ok(c) => c,
        // The inner body broke: the client must see the failure, and nothing is stored.
        Err(e) => {
            tracing::debug!(resource = ctx.resource.as_str(), error = %e, "delta: inner body failed");
            // Keep the announced length, so that even an HTTP/1.0 client sees the abort as a
            // short body rather than a complete one.
            if let Some(len) = len {
                set_length(&mut parts.headers, len as usize);
            }
            return Response::from_parts(parts, DeltaBody::failed(e));
        }
    };
    let trailers = collected.trailers().cloned();
    let body = collected.to_bytes();

    // Most requests see the same bytes as the last one: comparing with the newest held
    // instance costs a memcmp, where SHA-256 would cost ~50 times more on every request.
    let trusted = inner_strong_tag(&parts.headers, layer.config.trust_inner_etag);
    // One lookup: the newest instance, its tag and the fields it was kept with.
    let newest = layer.store.newest_with_fields(&ctx.resource).await;
    let unchanged = match &trusted {
        Some(_) => None,
        None => newest.as_ref().and_then(|(tag, held, _)| same_bytes(held, &body).then(|| (tag.clone(), held.clone()))),
    };
    // The same bytes as the held instance: send those, and let the inner service's copy go
    // now rather than when the client has read it (a slow client would otherwise hold two).
    let (unchanged, body) = match unchanged {
        Some((tag, held)) => (Some(tag), held),
        None => (None, body),
    };
    let mut already_held = unchanged.is_some();
    let tag = match (trusted, unchanged) {
        (Some(tag), _) => {
            // A trusted tag names these bytes. As for an untrusted one, the newest instance
            // is not stored again (a lookup costs less than an insert on every request); an
            // older one is, which makes it the newest.
            already_held = newest.as_ref().is_some_and(|(newest, _, _)| *newest == tag);
            tag
        }
        (None, Some(tag)) => tag,
        (None, None) => StrongTag::of_off_thread(body.clone()).await,
    };
    if !layer.config.trust_inner_etag {
        // Untrusted, every tag this layer sets or holds is the SHA-256 of its instance.
        parts.extensions.insert(crate::store::ContentHash(tag.clone()));
        if let Some(theirs) = parts.headers.get(ETAG) {
            layer.config.inner_tags.remember(&ctx.resource, &tag, theirs);
        }
    }
    if let Some(value) = tag.to_field() {
        parts.headers.insert(ETAG, value);
    }
    // `no-store` must stay unstorable: a 226 would say `no-store, im`, which IM-aware caches
    // read as storable (RFC 3229 §10.8.2), so such resources never get deltas or retain hints.
    // Most responses carry no Cache-Control: then none of the lookups below is made.
    let has_cc = parts.headers.contains_key(CACHE_CONTROL);
    let no_store = has_cc && has_token(&parts.headers, &CACHE_CONTROL, "no-store");
    // The store serves every client of the resource key, as a shared cache does: it keeps only
    // what one may (RFC 9111 §3), unless told the scope keeps users apart. A shared cache
    // would also keep variants apart by the fields Vary names (§4.1), which the store does
    // not: it keeps only instances that vary by how they are encoded or presented, not by who
    // asked (`Vary: Cookie`), or one user's page would become a base another could confirm by
    // offering a guessed tag. A response setting a cookie is as much one user's, unless the
    // origin says outright that shared caches may keep it.
    let cc = |directive: &str| has_cc && has_token(&parts.headers, &CACHE_CONTROL, directive);
    let shareable = !no_store
        && !cc("private")
        && (!ctx.authorized || cc("public") || cc("s-maxage") || cc("must-revalidate"))
        && (!parts.headers.contains_key(SET_COOKIE) || cc("public") || cc("s-maxage"))
        && varies_only_by_presentation(&parts.headers);
    let keep = shareable || layer.config.private_bases;
    let store_it = keep && parts.extensions.get::<NotABase>().is_none();
    // The hint promises an instance the layer keeps: none for what it does not store.
    if let Some(secs) = layer.config.retain
        && store_it
        && !no_store
    {
        append_cache_directive(&mut parts.headers, &format!("retain={secs}"));
    }
    add_vary(&mut parts.headers, &VARY_FIELDS);
    // The same bytes served with other fields are kept again, with the fields now sent: what a
    // client holding this instance from now on has.
    let refields =
        already_held && newest.as_ref().and_then(|(_, _, f)| f.as_ref()).is_some_and(|f| !f.matches(&parts.headers));
    if store_it && (!already_held || refields) {
        layer.store.insert_with_fields(&ctx.resource, &tag, body.clone(), InstanceFields::of(&parts.headers)).await;
    }

    let limits = layer.config.limits;
    let inm = IfNoneMatch::parse(ctx.if_none_match.iter().map(HeaderValue::as_bytes), limits);
    let a_im = AcceptIm::parse(ctx.a_im.iter().map(HeaderValue::as_bytes), limits);
    let current = EntityTag::strong(tag.as_str().as_bytes());

    // RFC 3229 §4.1/§5.7: `vcdiff, range` asks for a range of the delta (resuming one). Range
    // without that IM after vcdiff is about the instance, and the inner service's business.
    let range_im = range_follows_vcdiff(&a_im);
    // RFC 9110 §13.1.5: If-Range without Range is ignored.
    let has_range = ctx.range.is_some();
    let deferred = ctx.strict_conditions || (has_range && !range_im);
    // RFC 9110 §13.2.2: If-None-Match is evaluated before Range and If-Range, so a match is a
    // 304 with them too; only If-Match and If-Unmodified-Since come first.
    if !ctx.strict_conditions && inm.matches(&current) {
        tracing::debug!(resource = ctx.resource.as_str(), etag = %tag, "delta: 304, client holds the current instance");
        Counters::add(&stats.not_modified, 1);
        return not_modified(parts);
    }
    // What makes a delta possible at all, for a GET and for the HEAD that must get its status.
    let delta_possible = keep
        && !deferred
        && !no_store
        && ctx.delta_capable_version
        && a_im.accepts("vcdiff")
        // RFC 3229 §10.5.3 rule 2: a client rating identity above vcdiff prefers the instance.
        && a_im.quality("identity").is_none_or(|q| a_im.quality("vcdiff").is_some_and(|v| v >= q))
        && !inm.is_empty()
        // A list cut at the parsing caps may hide the current tag further on, which would
        // make this a 304 (RFC 3229 §10.5.2 item 3): no delta then.
        && !inm.truncated()
        && !digests_content(&parts.headers);
    let wants_delta = delta_possible && !ctx.head;
    // §5.7: If-Range naming the current instance means the client's partial delta is of it;
    // any other If-Range (an older tag, a date) asks for the whole delta.
    // And only with one strong tag offered: the range continues the delta against the base
    // it was cut from, and with several tags a base evicted since would make the layer pick
    // another, whose delta's bytes do not continue the first.
    let resume = ctx.range.as_ref().map(HeaderValue::as_bytes).filter(|_| {
        range_im
            && inm.strong_tags().count() == 1
            && ctx
                .if_range
                .as_ref()
                .map(HeaderValue::as_bytes)
                .is_none_or(|v| EntityTag::parse(crate::negotiate::trim(v)).is_some_and(|t| t.strong_eq(&current)))
    });
    let coding = stacked(&a_im);
    // RFC 3229 §10.5.3: a client that refuses identity gets a delta even when it is larger
    // than the instance; everyone else gets the instance then.
    let identity_refused = !ctx.a_im.is_empty() && !a_im.identity_acceptable();
    if wants_delta
        && let Some(response) =
            delta_response(&ctx, &layer, &inm, coding, resume, &tag, &body, identity_refused, &mut parts).await
    {
        return response;
    }
    // A HEAD gets the status its GET would: 406 unless a base is held, which would make the
    // GET a 226 (whose headers a HEAD cannot have without computing the delta, so it gets the
    // 200's).
    let head_could_delta = ctx.head
        && identity_refused
        && delta_possible
        && any_base_held(&ctx, &layer, &inm, &tag, im_field(coding), &parts.headers).await;
    if identity_refused && !head_could_delta {
        tracing::debug!(resource = ctx.resource.as_str(), "delta: 406, identity refused and no delta possible");
        Counters::add(&stats.not_acceptable, 1);
        let mut r = Response::new(DeltaBody::empty());
        *r.status_mut() = StatusCode::NOT_ACCEPTABLE;
        for value in parts.headers.get_all(VARY) {
            r.headers_mut().append(VARY, value.clone());
        }
        return r;
    }
    tracing::debug!(
        resource = ctx.resource.as_str(),
        etag = %tag,
        bytes = body.len(),
        asked_for_delta = wants_delta,
        "delta: 200, full instance"
    );
    Counters::add(&stats.full, 1);
    set_length(&mut parts.headers, body.len());
    let body = if ctx.head { DeltaBody::empty() } else { DeltaBody::full(body, trailers) };
    Response::from_parts(parts, body)
}

/// The first strong tag of `If-None-Match` whose instance the store holds for this
/// resource, the delta against it (cached), and the 226 carrying it — or `None` to decline.
#[allow(clippy::too_many_arguments)]
async fn delta_response<B, S, C, P>(
    ctx: &RequestContext,
    layer: &DeltaLayer<S, C, P>,
    inm: &IfNoneMatch<'_>,
    coding: Option<Coding>,
    resume: Option<&[u8]>,
    tag: &StrongTag,
    body: &Bytes,
    identity_refused: bool,
    parts: &mut http::response::Parts,
) -> Option<Response<DeltaBody<B>>>
where
    S: InstanceStore,
    C: DeltaCache,
{
    let stats = &layer.stats.0;
    let im = im_field(coding);
    // The first offered strong tag that is a base: one whose delta is cached (which answers
    // without the base itself, so a popular transition costs one lookup) or whose instance the
    // store holds.
    let mut found = None;
    // A remembered decline for one offered base does not stop the search: a later one may
    // give a small delta. It stands when none does.
    let mut declined = None;
    for candidate in inm.strong_tags() {
        let Some(base_tag) = StrongTag::from_entity_tag(candidate) else {
            continue;
        };
        let key = DeltaKey::new(ctx.resource.clone(), base_tag.clone(), tag.clone(), im_key(coding));
        match layer.cache.get(&key).await {
            Some(Some(delta)) => {
                found = Some((base_tag, Base::Cached(Some(delta))));
                break;
            }
            // A remembered decline stands, except for a client that refuses the instance:
            // it needs the base to get the larger delta.
            Some(None) if !identity_refused => {
                declined.get_or_insert(base_tag);
                continue;
            }
            _ => {}
        }
        if let Some(base) = layer.store.get(&ctx.resource, &base_tag).await {
            found = Some((base_tag, Base::Held(key, base)));
            break;
        }
    }
    let found = found.or_else(|| declined.map(|base_tag| (base_tag, Base::Cached(None))));
    // A client merges the 226's fields into the base's: a field the base had and this
    // response lacks would survive, so such a base gets no delta (RFC 3229 §10.4.1). Checked
    // when the delta is computed from a held base; a cached one was checked then.
    if let Some((base_tag, Base::Held(..))) = &found
        && layer.store.fields(&ctx.resource, base_tag).await.is_some_and(|f| !f.covered_by(&parts.headers))
    {
        tracing::debug!(resource = ctx.resource.as_str(), base = %base_tag, "delta: declined, the base has fields this response lacks");
        return None;
    }
    let (base_tag, delta) = match found {
        None => {
            tracing::debug!(resource = ctx.resource.as_str(), "delta: no offered strong tag is held");
            Counters::add(&stats.base_misses, 1);
            return None;
        }
        Some((base_tag, Base::Cached(delta))) => {
            Counters::add(&stats.base_hits, 1);
            Counters::add(&stats.delta_cache_hits, 1);
            (base_tag, delta)
        }
        Some((base_tag, Base::Held(key, base))) => {
            Counters::add(&stats.base_hits, 1);
            let level = layer.config.level;
            let target = body.clone();
            let computed = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
            let flag = computed.clone();
            let cache = layer.cache.clone();
            // Bounded concurrency: each encode holds a core for up to max_body of work. The
            // permit is taken here, before the work is detached, so that what waits for one is
            // a request (dropped with its connection), never a queue of detached tasks holding
            // bodies that a client can grow by connecting and leaving.
            // A request for a delta another request is computing waits for that one without
            // a permit: a burst for one popular transition must not hold every permit while
            // other transitions wait. (Two first requests may both take one; that is all.)
            let computing = layer.config.computing.clone();
            let in_progress = computing.lock().is_ok_and(|set| set.contains(&key));
            // A client refusing the instance may need its own computation (of a declined
            // delta), so it always takes one.
            let encoders = layer.config.encoders.clone();
            let permit =
                if in_progress && !identity_refused { None } else { encoders.clone().acquire_owned().await.ok() };
            let fill = async move {
                let held = permit.is_some();
                let _permit = permit;
                let target_len = target.len();
                // A delta no smaller than the instance is remembered as a decline; the client
                // that refuses the instance gets it all the same, uncached (nobody else would).
                let larger = std::sync::Mutex::new(None);
                let marked = key.clone();
                let kept = cache
                    .get_or_compute(key, async {
                        flag.store(true, std::sync::atomic::Ordering::Relaxed);
                        let _computing = crate::store::Computing::mark(computing, marked);
                        // The computation waited for has gone (evicted as it ended): this one
                        // computes, and takes its permit after all.
                        let _late = if held { None } else { encoders.acquire_owned().await.ok() };
                        let delta = compute_delta(base.clone(), target.clone(), level, coding).await?;
                        if delta.len() < target_len {
                            return Some(delta);
                        }
                        if let Ok(mut slot) = larger.lock() {
                            *slot = Some(delta);
                        }
                        None
                    })
                    .await;
                if kept.is_some() || !identity_refused {
                    return kept;
                }
                match larger.into_inner().ok().flatten() {
                    Some(delta) => Some(delta),
                    // Declined earlier or by a concurrent request: computed again.
                    None => compute_delta(base, target, level, coding).await,
                }
            };
            // Detached from this request: a client that disconnects must not abort the
            // computation, or the next request would start it again (and an attacker could
            // repeat that forever).
            // A request waiting for another's computation is not detached: it holds no permit
            // and computes nothing (unless what it waited for has gone), and a detached waiter
            // would hold its bodies after its client left, as many as clients come and go.
            let waiting = in_progress && !identity_refused;
            let delta = match tokio::runtime::Handle::try_current() {
                Ok(handle) if !waiting => handle.spawn(fill).await.ok().flatten(),
                _ => fill.await,
            };
            // Another request may have computed it in the meantime: then this was a cache hit.
            if computed.load(std::sync::atomic::Ordering::Relaxed) {
                Counters::add(&stats.deltas_computed, 1);
            } else {
                Counters::add(&stats.delta_cache_hits, 1);
            }
            (base_tag, delta)
        }
    };
    let Some(delta) = delta else {
        tracing::debug!(resource = ctx.resource.as_str(), base = %base_tag, "delta: declined, no smaller than the body");
        return None;
    };
    tracing::debug!(
        resource = ctx.resource.as_str(),
        base = %base_tag,
        etag = %tag,
        delta = delta.len(),
        bytes = body.len(),
        "delta: 226"
    );
    Counters::add(&stats.delta, 1);
    // Past this point the 226 is sent: the 200's headers are taken, not copied.
    let cache_control = delta_cache_control(&parts.headers);
    let mut headers = std::mem::take(&mut parts.headers);
    // A satisfiable single range of the delta turns this into `IM: vcdiff, range`; anything
    // else gets the whole delta.
    let (delta, im) = match resume.and_then(|r| byte_range(r, delta.len())) {
        Some((start, end)) => {
            set(&mut headers, CONTENT_RANGE, &format!("bytes {start}-{end}/{}", delta.len()));
            (delta.slice(start..=end), ranged_im_field(coding))
        }
        None => (delta, im),
    };
    // A range resumes a delta whose saving was counted when it was first sent.
    if !headers.contains_key(CONTENT_RANGE) {
        Counters::add(&stats.bytes_saved, body.len().saturating_sub(delta.len()) as u64);
    }
    set_length(&mut headers, delta.len());
    headers.insert(IM.clone(), HeaderValue::from_static(im));
    if let Some(value) = base_tag.to_field() {
        headers.insert(DELTA_BASE.clone(), value);
    }
    headers.remove(ACCEPT_RANGES);
    headers.insert(CACHE_CONTROL, cache_control);
    let mut r = Response::new(DeltaBody::full(delta, None));
    *r.status_mut() = StatusCode::IM_USED;
    *r.version_mut() = parts.version;
    *r.headers_mut() = headers;
    *r.extensions_mut() = std::mem::take(&mut parts.extensions);
    Some(r)
}

/// Whether the response carries a digest of its content (RFC 9530 Content-Digest, or
/// Content-MD5). A 226's content is the delta; a client merging the 226's headers into the
/// base's (RFC 3229 §10.5.2) would keep the base's digest, which no longer matches, so such
/// responses get no delta. Digests of the instance (Repr-Digest, RFC 3230 Digest) stay valid
/// on a 226 and are sent with it.
fn digests_content(headers: &HeaderMap) -> bool {
    headers.contains_key(&CONTENT_DIGEST) || headers.contains_key(&CONTENT_MD5)
}

/// Whether `range` comes after `vcdiff` in A-IM: a range of the delta is asked for.
fn range_follows_vcdiff(a_im: &AcceptIm<'_>) -> bool {
    a_im.position("range").zip(a_im.position("vcdiff")).is_some_and(|(r, v)| r > v)
}

/// [`im_field`] as a delta-cache key part: shared, so that a lookup allocates no string.
fn im_key(coding: Option<Coding>) -> std::sync::Arc<str> {
    static KEYS: std::sync::LazyLock<[std::sync::Arc<str>; 3]> = std::sync::LazyLock::new(|| {
        [None, Some(Coding::Gzip), Some(Coding::Deflate)].map(|c| std::sync::Arc::from(im_field(c)))
    });
    let i = match coding {
        None => 0,
        Some(Coding::Gzip) => 1,
        Some(Coding::Deflate) => 2,
    };
    KEYS[i].clone()
}

/// The IM a delta with `coding` is sent under, and cached by.
fn im_field(coding: Option<Coding>) -> &'static str {
    match coding {
        None => "vcdiff",
        Some(Coding::Gzip) => "vcdiff, gzip",
        Some(Coding::Deflate) => "vcdiff, deflate",
    }
}

/// The IM of a range of a delta with `coding` (RFC 3229 §4.1: `range` last, applying to
/// what the IMs before it made).
fn ranged_im_field(coding: Option<Coding>) -> &'static str {
    match coding {
        None => "vcdiff, range",
        Some(Coding::Gzip) => "vcdiff, gzip, range",
        Some(Coding::Deflate) => "vcdiff, deflate, range",
    }
}

/// Whether an offered strong tag names a base this layer could answer a delta against: one
/// the store holds, or one whose delta to `tag` is cached (as the GET would find it).
async fn any_base_held<S, C, P>(
    ctx: &RequestContext,
    layer: &DeltaLayer<S, C, P>,
    inm: &IfNoneMatch<'_>,
    tag: &StrongTag,
    im: &'static str,
    headers: &HeaderMap,
) -> bool
where
    S: InstanceStore,
    C: DeltaCache,
{
    for candidate in inm.strong_tags() {
        let Some(base_tag) = StrongTag::from_entity_tag(candidate) else {
            continue;
        };
        let key = DeltaKey::new(ctx.resource.clone(), base_tag.clone(), tag.clone(), im);
        let usable = matches!(layer.cache.get(&key).await, Some(Some(_)))
            || layer.store.get(&ctx.resource, &base_tag).await.is_some();
        // As the GET decides: a base with fields this response lacks gives no delta.
        if usable && layer.store.fields(&ctx.resource, &base_tag).await.is_none_or(|f| f.covered_by(headers)) {
            return true;
        }
    }
    false
}

/// How an offered base is usable.
enum Base {
    /// Its delta to the current instance is cached (`None`: a remembered decline).
    Cached(Option<Bytes>),
    /// The store holds it; the delta is computed under this key.
    Held(DeltaKey, Bytes),
}

/// One `bytes=` range (RFC 9110 §14.1.2) of a representation of `len` bytes, as inclusive
/// bounds; `None` for several ranges, other units, or an unsatisfiable range.
fn byte_range(value: &[u8], len: usize) -> Option<(usize, usize)> {
    let value = std::str::from_utf8(crate::negotiate::trim(value)).ok()?;
    let (unit, spec) = value.split_once('=')?;
    if !unit.trim().eq_ignore_ascii_case("bytes") || spec.contains(',') || len == 0 {
        return None;
    }
    let (first, last) = spec.trim().split_once('-')?;
    let (first, last) = (first.trim(), last.trim());
    if first.is_empty() {
        let suffix: usize = last.parse().ok().filter(|&n| n > 0)?;
        return Some((len - suffix.min(len), len - 1));
    }
    let start: usize = first.parse().ok()?;
    let end = if last.is_empty() { len - 1 } else { last.parse::<usize>().ok()?.min(len - 1) };
    (start <= end && start < len).then_some((start, end))
}

/// A compression applied to the delta after VCDIFF (RFC 3229 §10.5.3: IMs apply in A-IM
/// order, so only when listed after `vcdiff`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Coding {
    Gzip,
    /// HTTP's "deflate" is the zlib format (RFC 9110 §8.4.1.2).
    Deflate,
}

/// The compression to stack on the delta: of the acceptable `gzip` and `deflate` listed
/// after `vcdiff`, the one with the higher q-value (the first listed on a tie). One listed
/// before `vcdiff` would mean compressing the instance and then diffing, which the client
/// could only apply after re-compressing its base (§10.5.3's independence rule), so it is not
/// used.
///
/// With `range` after `vcdiff`, only codings between the two count: the range is of what
/// they made (a client resuming a `vcdiff, gzip` delta asks `vcdiff, gzip, range`).
fn stacked(a_im: &AcceptIm<'_>) -> Option<Coding> {
    let vcdiff = a_im.position("vcdiff")?;
    let mut best: Option<(u16, Coding)> = None;
    let before_range = a_im.position("range").filter(|&r| r > vcdiff).map_or(usize::MAX, |r| r - vcdiff - 1);
    for m in a_im.acceptable().skip(vcdiff + 1).take(before_range) {
        let coding = if m.is("gzip") {
            Coding::Gzip
        } else if m.is("deflate") {
            Coding::Deflate
        } else {
            continue;
        };
        if best.is_none_or(|(q, _)| m.quality() > q) {
            best = Some((m.quality(), coding));
        }
    }
    best.map(|(_, coding)| coding)
}

/// VCDIFF of `target` against `base`, compressed if asked, or `None` when the result would
/// not be smaller than `target` (RFC 3229 §11). Runs on tokio's blocking pool when there is
/// one.
/// The delta from `base` to `target`, compressed by `coding`; `None` only when that failed.
async fn compute_delta(base: Bytes, target: Bytes, level: u8, coding: Option<Coding>) -> Option<Bytes> {
    let work = move || {
        let delta = Encoder::new().level(level).encode(&base, &target);
        let out = match coding {
            None => delta,
            Some(coding) => compress(&delta, coding)?,
        };
        Some(Bytes::from(out))
    };
    match tokio::runtime::Handle::try_current() {
        // A panic is a bug of ours: said loudly, and remembered as a decline like any other
        // failure, so that the same pair does not panic on every request.
        Ok(handle) => handle.spawn_blocking(work).await.unwrap_or_else(|e| {
            tracing::error!(error = %e, "delta: encoder task failed; the pair is declined");
            None
        }),
        Err(_) => work(),
    }
}

fn compress(data: &[u8], coding: Coding) -> Option<Vec<u8>> {
    use std::io::Write;
    let level = flate2::Compression::default();
    match coding {
        Coding::Gzip => {
            let mut e = flate2::write::GzEncoder::new(Vec::new(), level);
            e.write_all(data).ok()?;
            e.finish().ok()
        }
        Coding::Deflate => {
            let mut e = flate2::write::ZlibEncoder::new(Vec::new(), level);
            e.write_all(data).ok()?;
            e.finish().ok()
        }
    }
}

/// RFC 3229 §10.8.2: `no-store, im` keeps caches that do not understand 226 from storing it;
/// the resource's own freshness directives follow, except those that would invite shared
/// caches (`public`) or repeat ours.
fn delta_cache_control(headers: &HeaderMap) -> HeaderValue {
    if !headers.contains_key(CACHE_CONTROL) {
        return HeaderValue::from_static("no-store, im");
    }
    let mut out = String::from("no-store, im");
    for value in headers.get_all(CACHE_CONTROL).iter().filter_map(|v| v.to_str().ok()) {
        for directive in value.split(',').map(str::trim).filter(|d| !d.is_empty()) {
            let name = directive.split('=').next().unwrap_or("").trim().to_ascii_lowercase();
            if !matches!(name.as_str(), "no-store" | "im" | "public" | "no-transform") {
                out.push_str(", ");
                out.push_str(directive);
            }
        }
    }
    // The directives came from valid field values and are joined by ", ": still valid.
    HeaderValue::from_str(&out).unwrap_or(HeaderValue::from_static("no-store, im"))
}

/// RFC 9110 §15.4.5: a 304 carries the fields a 200 would have among Cache-Control,
/// Content-Location, Date, ETag, Expires and Vary.
fn not_modified<B>(parts: http::response::Parts) -> Response<DeltaBody<B>> {
    let mut r = Response::new(DeltaBody::empty());
    *r.status_mut() = StatusCode::NOT_MODIFIED;
    *r.version_mut() = parts.version;
    for name in [CACHE_CONTROL, CONTENT_LOCATION, DATE, ETAG, EXPIRES, VARY] {
        for value in parts.headers.get_all(&name) {
            r.headers_mut().append(name.clone(), value.clone());
        }
    }
    *r.extensions_mut() = parts.extensions;
    r
}

/// A strong ETag from the inner service, when trusted.
fn inner_strong_tag(headers: &HeaderMap, trust: bool) -> Option<StrongTag> {
    if !trust {
        return None;
    }
    StrongTag::from_entity_tag(&EntityTag::parse(headers.get(ETAG)?.as_bytes())?)
}

/// Whether `held` are the bytes of `body`.
fn same_bytes(held: &Bytes, body: &Bytes) -> bool {
    // Services that serve a shared buffer hand back the very bytes we hold: no need to compare.
    let same_buffer = held.as_ptr() == body.as_ptr() && held.len() == body.len();
    same_buffer || held == body
}

fn append_cache_directive(headers: &mut HeaderMap, directive: &str) {
    set_append(headers, CACHE_CONTROL, directive);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::negotiate::ListLimits;

    fn stacked_for(field: &str) -> Option<Coding> {
        stacked(&AcceptIm::parse([field.as_bytes()], ListLimits::default()))
    }

    #[test]
    fn outer_layers_learn_the_hash_only_when_the_layer_computed_it() {
        use tower::{ServiceBuilder, ServiceExt};
        tokio::runtime::Runtime::new().unwrap().block_on(async {
            let body = Bytes::from_static(b"<X3D><Scene/></X3D>");
            for trust in [false, true] {
                let b = body.clone();
                let svc = ServiceBuilder::new()
                    .layer(crate::delta::DeltaLayer::new().trust_inner_etag(trust))
                    .service_fn(move |_req: http::Request<()>| {
                        let mut r = Response::new(http_body_util::Full::new(b.clone()));
                        r.headers_mut().insert(ETAG, HeaderValue::from_static("\"v1\""));
                        async move { Ok::<_, std::convert::Infallible>(r) }
                    });
                let res = svc.oneshot(http::Request::get("/m").body(()).unwrap()).await.unwrap();
                let hash = res.extensions().get::<crate::store::ContentHash>().map(|h| h.0.clone());
                assert_eq!(hash, (!trust).then(|| StrongTag::of(&body)), "trust {trust}");
            }
        });
    }

    #[test]
    fn the_stacked_compression_is_the_best_rated_after_vcdiff() {
        assert_eq!(stacked_for("vcdiff, gzip"), Some(Coding::Gzip));
        assert_eq!(stacked_for("vcdiff, gzip, deflate"), Some(Coding::Gzip), "first on a tie");
        assert_eq!(stacked_for("vcdiff, gzip;q=0.1, deflate;q=0.9"), Some(Coding::Deflate));
        assert_eq!(stacked_for("vcdiff, gzip;q=0, deflate;q=0.2"), Some(Coding::Deflate));
        assert_eq!(stacked_for("gzip, vcdiff"), None, "never compress-then-diff");
        assert_eq!(stacked_for("vcdiff"), None);
        assert_eq!(stacked_for("gzip"), None);
        assert_eq!(stacked_for("vcdiff, gzip, range"), Some(Coding::Gzip), "a range of the gzipped delta");
        assert_eq!(stacked_for("vcdiff, range, gzip"), None, "a range of the delta itself");
    }
}
