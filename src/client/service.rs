//! The client service: offers bases, then reconstructs what comes back.

use super::error::DeltaClientError;
use super::layer::{Counters, DeltaClientLayer, Held};
use crate::delta::{BoxError, DeltaBody};
use crate::negotiate::EntityTag;
use crate::store::{InstanceStore, ResourceKey, StrongTag};
use crate::vcdiff::{DecoderConfig, decode_with_config};
use bytes::Bytes;
use http::header::{
    CACHE_CONTROL, CONTENT_ENCODING, CONTENT_LENGTH, CONTENT_RANGE, ETAG, HeaderName, HeaderValue, IF_MATCH,
    IF_MODIFIED_SINCE, IF_NONE_MATCH, IF_RANGE, IF_UNMODIFIED_SINCE, RANGE,
};
use http::{HeaderMap, Method, Request, Response, StatusCode};
use http_body::Body;
use http_body_util::{BodyExt, Limited};
use std::future::Future;
use std::pin::Pin;
use std::task::{Context, Poll};
use tower_service::Service;

static A_IM: HeaderName = HeaderName::from_static("a-im");
static IM: HeaderName = HeaderName::from_static("im");
static DELTA_BASE: HeaderName = HeaderName::from_static("delta-base");

/// The service produced by [`DeltaClientLayer`].
#[derive(Debug, Clone)]
pub struct DeltaClient<Inner, S> {
    pub(crate) inner: Inner,
    pub(crate) layer: DeltaClientLayer<S>,
}

impl<Inner, S> DeltaClient<Inner, S> {
    /// The wrapped service.
    pub fn get_ref(&self) -> &Inner {
        &self.inner
    }

    /// The wrapped service, mutably.
    pub fn get_mut(&mut self) -> &mut Inner {
        &mut self.inner
    }

    /// Unwraps the service.
    pub fn into_inner(self) -> Inner {
        self.inner
    }
}

type Boxed<B, E> = Pin<Box<dyn Future<Output = Result<Response<DeltaBody<B>>, DeltaClientError<E>>> + Send>>;

/// Future of [`DeltaClient`] responses.
pub struct ResponseFuture<B, E> {
    inner: Boxed<B, E>,
}

impl<B, E> std::fmt::Debug for ResponseFuture<B, E> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ResponseFuture").finish_non_exhaustive()
    }
}

impl<B, E> Future for ResponseFuture<B, E> {
    type Output = Result<Response<DeltaBody<B>>, DeltaClientError<E>>;

    fn poll(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Self::Output> {
        self.inner.as_mut().poll(cx)
    }
}

impl<Inner, ReqBody, ResBody, S> Service<Request<ReqBody>> for DeltaClient<Inner, S>
where
    Inner: Service<Request<ReqBody>, Response = Response<ResBody>> + Clone + Send + 'static,
    Inner::Future: Send + 'static,
    Inner::Error: Send + 'static,
    ReqBody: Body + Default + Send + 'static,
    ResBody: Body<Data = Bytes> + Send + 'static,
    ResBody::Error: Into<BoxError>,
    S: InstanceStore,
{
    type Response = Response<DeltaBody<ResBody>>;
    type Error = DeltaClientError<Inner::Error>;
    type Future = ResponseFuture<ResBody, Inner::Error>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx).map_err(DeltaClientError::Inner)
    }

    fn call(&mut self, mut req: Request<ReqBody>) -> Self::Future {
        // The future must call the service that was polled ready (tower's contract), after
        // asynchronous store lookups: take it, leave a clone behind.
        let clone = self.inner.clone();
        let mut inner = std::mem::replace(&mut self.inner, clone);
        let layer = self.layer.clone();
        ResponseFuture {
            inner: Box::pin(async move {
                // An origin-form URI (an in-process service, a sender per connection) names
                // no host: the Host field does, and two hosts' `/` must not share instances.
                let resource = match (req.uri().authority(), req.headers().get(http::header::HOST)) {
                    (None, Some(host)) => {
                        ResourceKey::new(format!("//{}{}", String::from_utf8_lossy(host.as_bytes()), req.uri()))
                    }
                    _ => ResourceKey::new(req.uri().to_string()),
                };
                let get = req.method() == Method::GET;
                // The caller's own A-IM or conditions are its business: adding If-None-Match
                // would make the server ignore an If-Modified-Since (RFC 9110 §13.1.3), and a
                // range or precondition asks for something a held instance does not answer.
                let caller_asked = req.headers().contains_key(&A_IM);
                let offer = get
                    && !caller_asked
                    && ![IF_NONE_MATCH, IF_MODIFIED_SINCE, IF_MATCH, IF_UNMODIFIED_SINCE, IF_RANGE, RANGE]
                        .iter()
                        .any(|h| req.headers().contains_key(h));
                let mut bases: Vec<(StrongTag, Bytes)> = Vec::new();
                if offer {
                    for tag in layer.store.recent_tags(&resource).await.into_iter().take(layer.max_offered) {
                        if let Some(body) = layer.store.get(&resource, &tag).await {
                            bases.push((tag, body));
                        }
                    }
                }
                // What to send again, without offers, should the answer to them be unusable.
                let mut plain = None;
                if !bases.is_empty() {
                    let tags: Vec<String> = bases.iter().map(|(t, _)| t.header_value()).collect();
                    if let Ok(v) = HeaderValue::from_bytes(tags.join(", ").as_bytes()) {
                        plain = Resend::of(&req);
                        req.headers_mut().insert(IF_NONE_MATCH, v);
                        req.headers_mut().insert(A_IM.clone(), HeaderValue::from_static("vcdiff, gzip, deflate"));
                        Counters::add(&layer.stats.0.offered, 1);
                    } else {
                        bases.clear();
                    }
                }
                let response = inner.call(req).await.map_err(DeltaClientError::Inner)?;
                match handle(response, &layer, &resource, &bases, get, caller_asked).await {
                    Err(e) if !bases.is_empty() && e.is_unusable_answer() => {
                        // The server would answer these offers the same way again: forget
                        // them, so that later requests do not fail too (a plain GET works).
                        if !matches!(e, DeltaClientError::UnexpectedNotModified) {
                            for (tag, _) in &bases {
                                layer.store.remove(&resource, tag).await;
                                layer.heads.invalidate(&(resource.clone(), tag.clone())).await;
                            }
                        }
                        let Some(plain) = plain else { return Err(e) };
                        Counters::add(&layer.stats.0.resent, 1);
                        tracing::debug!(error = %e, uri = %plain.uri, "answer to offered bases unusable; sent again without them");
                        std::future::poll_fn(|cx| inner.poll_ready(cx)).await.map_err(DeltaClientError::Inner)?;
                        let response = inner.call(plain.request()).await.map_err(DeltaClientError::Inner)?;
                        handle(response, &layer, &resource, &[], get, false).await
                    }
                    done => done,
                }
            }),
        }
    }
}

/// A GET without a body, kept to be sent again as it came from the caller.
struct Resend {
    uri: http::Uri,
    version: http::Version,
    headers: HeaderMap,
    extensions: http::Extensions,
}

impl Resend {
    /// Only a request whose body is known to be empty can be rebuilt without it.
    fn of<B: Body>(req: &Request<B>) -> Option<Resend> {
        (req.body().size_hint().exact() == Some(0)).then(|| Resend {
            uri: req.uri().clone(),
            version: req.version(),
            headers: req.headers().clone(),
            extensions: req.extensions().clone(),
        })
    }

    fn request<B: Default>(self) -> Request<B> {
        let mut req = Request::new(B::default());
        *req.method_mut() = Method::GET;
        *req.uri_mut() = self.uri;
        *req.version_mut() = self.version;
        *req.headers_mut() = self.headers;
        *req.extensions_mut() = self.extensions;
        req
    }
}

async fn handle<B, S, E>(
    response: Response<B>,
    layer: &DeltaClientLayer<S>,
    resource: &ResourceKey,
    bases: &[(StrongTag, Bytes)],
    get: bool,
    caller_asked: bool,
) -> Result<Response<DeltaBody<B>>, DeltaClientError<E>>
where
    B: Body<Data = Bytes> + Send + 'static,
    B::Error: Into<BoxError>,
    S: InstanceStore,
{
    let stats = &layer.stats.0;
    let (mut parts, body) = response.into_parts();
    let etag = parts
        .headers
        .get(ETAG)
        .and_then(|v| EntityTag::parse(v.as_bytes()))
        .and_then(|t| StrongTag::from_entity_tag(&t));
    match parts.status.as_u16() {
        226 if !bases.is_empty() => {
            let im: String = parts
                .headers
                .get_all(&IM)
                .iter()
                .filter_map(|v| v.to_str().ok())
                .flat_map(|v| v.split(','))
                .map(|t| t.trim().to_ascii_lowercase())
                // RFC 9110 §5.6.1: empty list elements do not count.
                .filter(|t| !t.is_empty())
                .collect::<Vec<_>>()
                .join(",");
            // What `A-IM: vcdiff, gzip, deflate` accepts (RFC 3229 §10.5.3): a delta, a delta
            // compressed, or (a server holding none of the offered bases) the instance compressed.
            let (delta, coding) = match im.as_str() {
                "vcdiff" => (true, None),
                "vcdiff,gzip" => (true, Some(false)),
                "vcdiff,deflate" => (true, Some(true)),
                "gzip" => (false, Some(false)),
                "deflate" => (false, Some(true)),
                _ => return Err(DeltaClientError::UnexpectedDelta),
            };
            // §10.4.1: a 226 carries the ETag of the instance it stands for.
            if !parts.headers.contains_key(ETAG) {
                return Err(DeltaClientError::UnexpectedDelta);
            }
            let base = if delta {
                let named = match parts.headers.get(&DELTA_BASE) {
                    // Present but not an entity tag: not something to guess past.
                    // A weak tag does not name exact bytes (RFC 9110 §8.8.1): no base to apply to.
                    Some(v) => Some(
                        EntityTag::parse(v.as_bytes())
                            .filter(|t| !t.is_weak())
                            .map(|t| t.opaque().to_vec())
                            .ok_or(DeltaClientError::UnexpectedDelta)?,
                    ),
                    None => None,
                };
                let base = match named {
                    Some(opaque) => bases.iter().find(|(t, _)| t.as_str().as_bytes() == opaque.as_slice()),
                    None if bases.len() == 1 => bases.first(),
                    None => None,
                };
                Some(base.ok_or(DeltaClientError::UnexpectedDelta)?)
            } else {
                None
            };
            let received = collect(body, layer.max_body).await?;
            let received_len = received.len();
            Counters::add(&stats.bytes_received, received_len as u64);
            let max = layer.max_body;
            let base_bytes = base.map(|(_, b)| b.clone());
            // A small delta can rebuild a large instance: the base's size counts too.
            let heavy = coding.is_some() || received_len + base_bytes.as_ref().map_or(0, Bytes::len) > INLINE_WORK;
            // Inflating and decoding megabytes would hold up the other requests of this
            // worker thread: small ones run here, large ones on the blocking pool.
            let rebuild = move || -> Result<Bytes, Option<crate::vcdiff::DecodeError>> {
                let payload = match coding {
                    None => received,
                    Some(zlib) => Bytes::from(decompress(&received, zlib, max).ok_or(None)?),
                };
                Ok(match base_bytes {
                    Some(base) => {
                        let config = DecoderConfig::default().max_output_size(max).max_window_size(max);
                        Bytes::from(decode_with_config(&base, &payload, &config).map_err(Some)?)
                    }
                    None => payload,
                })
            };
            // `None`: the compression layer failed; `Some`: the delta.
            let out = off_thread(rebuild, heavy)
                .await
                .map_err(|e| e.map_or(DeltaClientError::Decompress, DeltaClientError::Decode))?;
            // The headers the base arrived with; for a compressed instance (no base applied),
            // those of the newest offer, which tell how this server tags.
            let base_held = match base.or(bases.first()) {
                Some((base_tag, _)) => layer.heads.get(&(resource.clone(), base_tag.clone())).await,
                None => None,
            };
            let hashed = match &etag {
                Some(tag) => StrongTag::of_off_thread(out.clone()).await == *tag,
                None => false,
            };
            // Checked when the base's own tag was its SHA-256 (the server tags by content);
            // without that record, when the tag has SHA-256's form.
            let checkable = etag
                .as_ref()
                .is_some_and(|tag| looks_like_sha256_tag(tag) && base_held.as_ref().is_none_or(|held| held.hashed));
            if checkable && !hashed {
                return Err(DeltaClientError::Integrity);
            }
            Counters::add(&stats.reconstructed, 1);
            Counters::add(&stats.bytes_delivered, out.len() as u64);
            parts.status = StatusCode::OK;
            parts.headers.remove(&IM);
            parts.headers.remove(&DELTA_BASE);
            parts.headers.remove(CONTENT_RANGE);
            restore_cache_control(&mut parts.headers);
            // What the 226 does not say, the base's 200 did (a terse server sends only the
            // delta's own headers).
            if let Some(base_held) = base.and(base_held.as_ref()) {
                parts.headers = updated(&base_held.headers, std::mem::take(&mut parts.headers));
            }
            // The framing of the message the body arrived in, not of the rebuilt one: a 226
            // sent chunked would otherwise keep `Transfer-Encoding` beside `Content-Length`.
            crate::headers::strip_hop_by_hop(&mut parts.headers);
            parts.headers.insert(CONTENT_LENGTH, HeaderValue::from(out.len()));
            // `no-store` without `im` (which restore_cache_control took away with it) still
            // forbids keeping the result (RFC 9111 §5.2.2.5).
            let storable = !crate::headers::has_token(&parts.headers, &CACHE_CONTROL, "no-store");
            if let Some(tag) = etag.as_ref().filter(|_| storable) {
                layer.store.insert(resource, tag, out.clone()).await;
                let held = Held { headers: kept(&parts.headers), hashed };
                layer.heads.insert((resource.clone(), tag.clone()), std::sync::Arc::new(held)).await;
            }
            Ok(Response::from_parts(parts, DeltaBody::full(out, None)))
        }
        304 if !bases.is_empty() => {
            // If-None-Match compares weakly (RFC 9110 §13.1.2), so a server may answer with
            // our tag made weak (as nginx does when it compresses): the opaque part decides.
            let named =
                parts.headers.get(ETAG).and_then(|v| EntityTag::parse(v.as_bytes())).map(|t| t.opaque().to_vec());
            let held = match &named {
                Some(opaque) => bases.iter().find(|(t, _)| t.as_str().as_bytes() == opaque.as_slice()),
                None if bases.len() == 1 => bases.first(),
                None => None,
            };
            // The caller sent no condition: a 304 naming none of our offers leaves it
            // without the body it asked for, which no response it could use would do.
            let Some((held_tag, body)) = held else { return Err(DeltaClientError::UnexpectedNotModified) };
            Counters::add(&stats.not_modified, 1);
            Counters::add(&stats.bytes_delivered, body.len() as u64);
            parts.status = StatusCode::OK;
            // A 304 carries the validator and freshness, not Content-Type and the rest: those
            // come from the 200 the instance arrived with, updated by the 304's.
            let key = (resource.clone(), held_tag.clone());
            let held = layer.heads.get(&key).await;
            if let Some(held) = &held {
                parts.headers = updated(&held.headers, std::mem::take(&mut parts.headers));
            }
            // The framing of the message the body arrived in, not of the rebuilt one: a 226
            // sent chunked would otherwise keep `Transfer-Encoding` beside `Content-Length`.
            crate::headers::strip_hop_by_hop(&mut parts.headers);
            parts.headers.insert(CONTENT_LENGTH, HeaderValue::from(body.len()));
            // The stored response is updated by the 304 (RFC 9111 §4.3.4), and the instance
            // the server just confirmed starts a new lifetime in the store.
            if !crate::headers::has_token(&parts.headers, &CACHE_CONTROL, "no-store") {
                layer.store.insert(resource, held_tag, body.clone()).await;
                let hashed = held.is_some_and(|h| h.hashed);
                layer.heads.insert(key, std::sync::Arc::new(Held { headers: kept(&parts.headers), hashed })).await;
            }
            Ok(Response::from_parts(parts, DeltaBody::full(body.clone(), None)))
        }
        // A 226 this layer did not ask for (no bases offered) and the caller did not either:
        // its body is a delta or a compressed instance, and handing it on as a response would
        // make the caller take it for the content (RFC 3229 §10.4.1: 226 only answers A-IM).
        226 if !caller_asked => Err(DeltaClientError::UnexpectedDelta),
        // Only a GET's 200 is the instance: a HEAD's has no body, a PUT's or POST's describes
        // something else; and content-coded bytes are not the instance either. `no-store`
        // forbids keeping it (RFC 9111 §5.2.2.5).
        200 if get
            && etag.is_some()
            && !crate::headers::has_token(&parts.headers, &CACHE_CONTROL, "no-store")
            && !parts.headers.contains_key(CONTENT_ENCODING)
            && body.size_hint().exact().is_some_and(|n| n <= layer.max_body) =>
        {
            let full = collect(body, layer.max_body).await?;
            Counters::add(&stats.full, 1);
            Counters::add(&stats.bytes_received, full.len() as u64);
            Counters::add(&stats.bytes_delivered, full.len() as u64);
            if let Some(tag) = &etag {
                layer.store.insert(resource, tag, full.clone()).await;
                let hashed = StrongTag::of_off_thread(full.clone()).await == *tag;
                let held = Held { headers: kept(&parts.headers), hashed };
                layer.heads.insert((resource.clone(), tag.clone()), std::sync::Arc::new(held)).await;
            }
            Ok(Response::from_parts(parts, DeltaBody::full(full, None)))
        }
        _ => Ok(Response::from_parts(parts, DeltaBody::passthrough(body))),
    }
}

/// Bytes (received plus base) above which a rebuild runs on the blocking pool (compressed
/// ones always: they may inflate to `max_body`).
const INLINE_WORK: usize = 64 * 1024;

/// `work` on tokio's blocking pool when `heavy` and there is a runtime; here otherwise.
async fn off_thread<T: Send + 'static>(work: impl FnOnce() -> T + Send + 'static, heavy: bool) -> T {
    if heavy && let Ok(handle) = tokio::runtime::Handle::try_current() {
        // The closure is moved into the pool and cannot be rerun here if the pool refuses
        // it (a runtime shutting down): that is then the only way this returns a panic.
        match handle.spawn_blocking(work).await {
            Ok(done) => return done,
            Err(e) => std::panic::resume_unwind(e.into_panic()),
        }
    }
    work()
}

async fn collect<B, E>(body: B, max: u64) -> Result<Bytes, DeltaClientError<E>>
where
    B: Body<Data = Bytes>,
    B::Error: Into<BoxError>,
{
    let limit = usize::try_from(max).unwrap_or(usize::MAX);
    Limited::new(body, limit).collect().await.map(|c| c.to_bytes()).map_err(DeltaClientError::Body)
}

/// The gzip (all members: RFC 1952 §2.2 lets a file be several) or zlib stream `data`, at
/// most `max` bytes of it, and nothing after it: bytes past the end would be content lost.
fn decompress(data: &[u8], zlib: bool, max: u64) -> Option<Vec<u8>> {
    use std::io::Read;
    let mut out = Vec::new();
    // One byte past the cap tells an over-long stream from one exactly at it.
    let complete = if zlib {
        let mut reader = flate2::read::ZlibDecoder::new(data);
        let read = (&mut reader).take(max.saturating_add(1)).read_to_end(&mut out);
        read.is_ok() && reader.total_in() == data.len() as u64
    } else {
        flate2::read::MultiGzDecoder::new(data).take(max.saturating_add(1)).read_to_end(&mut out).is_ok()
    };
    (complete && out.len() as u64 <= max).then_some(out)
}

/// tower-delta servers tag instances with SHA-256 in base64url (43 characters); only such
/// tags can be checked against the reconstruction.
fn looks_like_sha256_tag(tag: &StrongTag) -> bool {
    let s = tag.as_str();
    s.len() == 43 && s.bytes().all(|c| c.is_ascii_alphanumeric() || c == b'-' || c == b'_')
}

/// The headers of a 200 worth keeping for later 304s: all but the message's framing and
/// connection handling.
fn kept(headers: &HeaderMap) -> HeaderMap {
    let mut out = headers.clone();
    crate::headers::strip_hop_by_hop(&mut out);
    // Set-Cookie belongs to the response that carried it: replayed into later rebuilt 200s it
    // would hand one user's session to whoever asks next through a shared client. Date and
    // Age describe that message, not the next; the length is set for each body.
    for name in ["content-length", "trailer", "set-cookie", "date", "age"] {
        out.remove(name);
    }
    out
}

/// `stored` updated by `fresh` (RFC 9111 §4.3.4): each field the newer response has replaces
/// the stored one of that name; the others are kept.
fn updated(stored: &HeaderMap, fresh: HeaderMap) -> HeaderMap {
    let mut out = stored.clone();
    for name in fresh.keys() {
        out.remove(name);
    }
    for (name, value) in &fresh {
        out.append(name, value.clone());
    }
    out
}

/// RFC 3229 §10.8.2: a cache that understands IMs ignores `no-store` when `im` is present;
/// the reconstructed 200 keeps the other directives.
fn restore_cache_control(headers: &mut HeaderMap) {
    let directives: Vec<String> = headers
        .get_all(CACHE_CONTROL)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(','))
        .map(|d| d.trim().to_owned())
        .filter(|d| !d.is_empty())
        .collect();
    if !directives.iter().any(|d| d.eq_ignore_ascii_case("im")) {
        return;
    }
    let kept: Vec<&str> = directives
        .iter()
        .map(String::as_str)
        .filter(|d| !d.eq_ignore_ascii_case("im") && !d.eq_ignore_ascii_case("no-store"))
        .collect();
    headers.remove(CACHE_CONTROL);
    if !kept.is_empty()
        && let Ok(v) = HeaderValue::from_str(&kept.join(", "))
    {
        headers.insert(CACHE_CONTROL, v);
    }
}
