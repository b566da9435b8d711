//! One request's trip to the upstream and back.

use super::body::{ProxyBody, Upload};
use super::headers::{Origin, accepts_trailers, add_forwarded, append_via, strip_hop_by_hop, upgrade_protocol};
use super::stats::ProxyCounters;
use super::{ClientAddr, Shared, UpstreamError, UpstreamLatency};
use crate::delta::BoxError;
use bytes::Bytes;
use http::header::{
    CACHE_CONTROL, CONNECTION, CONTENT_TYPE, EXPECT, HOST, HeaderValue, PROXY_AUTHORIZATION, TE, UPGRADE,
};
use http::uri::{PathAndQuery, Uri};
use http::{Request, Response, StatusCode, Version};
use http_body::Body;
use http_body_util::BodyExt;
use hyper::upgrade::OnUpgrade;
use hyper_util::rt::TokioIo;
use std::time::Instant;

pub(crate) async fn forward<B>(shared: &Shared, request: Request<B>) -> Response<ProxyBody>
where
    B: Body<Data = Bytes> + Send + 'static,
    B::Error: Into<BoxError>,
{
    let counters = &shared.stats.0;
    let (mut parts, body) = request.into_parts();
    let client = parts.extensions.get::<ClientAddr>().map(|c| c.0);
    let received = parts.version;
    // The host the client asked for: the request target's authority when it has one
    // (`:authority` in HTTP/2, an absolute-form target in HTTP/1.1), which RFC 9112 §3.2.2
    // and RFC 9113 §8.3.1 put before `Host`; else `Host`.
    let host = parts
        .uri
        .authority()
        .map(|a| a.as_str().to_owned())
        .or_else(|| parts.headers.get(HOST).and_then(|v| v.to_str().ok()).map(str::to_owned));
    // A reverse proxy has no tunnels to open: CONNECT's authority-form target would otherwise
    // be read as the path "/" and sent on as `CONNECT upstream` with the client's `Host`,
    // which a tunnelling ingress upstream would act on (and a 2xx could not be relayed).
    if parts.method == http::Method::CONNECT {
        return local(StatusCode::NOT_IMPLEMENTED, "CONNECT is not forwarded by this reverse proxy\n", None);
    }
    let Some(uri) = upstream_uri(shared, parts.uri.path_and_query()) else {
        return local(StatusCode::BAD_REQUEST, "request target cannot be forwarded\n", None);
    };

    // RFC 9110 §7.8: `Upgrade` is hop-by-hop, so the proxy takes part in the switch itself: it
    // asks the upstream for the same protocol and, on `101`, joins the two connections. The
    // server puts `OnUpgrade` in the request only on connections that can switch (HTTP/1.1).
    let upgrade = upgrade_protocol(&parts.headers, received)
        .and_then(|protocol| Some((protocol, parts.extensions.remove::<OnUpgrade>()?)));
    // HTTP/2 clients always take trailers (RFC 9113 §8.1); HTTP/1.1 ones say so in `TE`.
    let trailers = received == Version::HTTP_2 || accepts_trailers(&parts.headers);
    strip_hop_by_hop(&mut parts.headers);
    // hyper's client sends no body with a GET or HEAD of unknown length unless the framing is
    // set: a chunked GET body (or an HTTP/2 one without Content-Length) would arrive empty.
    if matches!(parts.method, http::Method::GET | http::Method::HEAD)
        && !body.is_end_stream()
        && body.size_hint().exact().is_none()
        && !parts.headers.contains_key(http::header::CONTENT_LENGTH)
    {
        parts.headers.insert(http::header::TRANSFER_ENCODING, HeaderValue::from_static("chunked"));
    }
    // RFC 9113 §8.2.3: an HTTP/2 client may split Cookie into several fields, which must be
    // joined with "; " before they go on over HTTP/1.1 (where a server may join repeats with
    // ", ", which is not cookie syntax).
    if received == Version::HTTP_2 && parts.headers.get_all(http::header::COOKIE).iter().nth(1).is_some() {
        let joined: Vec<&[u8]> =
            parts.headers.get_all(http::header::COOKIE).iter().map(HeaderValue::as_bytes).collect();
        if let Ok(value) = HeaderValue::from_bytes(&joined.join(&b"; "[..])) {
            parts.headers.insert(http::header::COOKIE, value);
        }
    }
    // Credentials for a proxy (RFC 9110 §11.7.2) are this hop's: the sidecar asks for none, and
    // relaying them would hand a client's proxy password to the origin.
    parts.headers.remove(PROXY_AUTHORIZATION);
    if trailers {
        parts.headers.insert(TE, HeaderValue::from_static("trailers"));
    }
    // `Connection` names this hop's own hop-by-hop fields (RFC 9110 §7.6.1).
    let connection = match (&upgrade, trailers) {
        (Some(_), true) => Some("te, upgrade"),
        (Some(_), false) => Some("upgrade"),
        (None, true) => Some("te"),
        (None, false) => None,
    };
    if let Some(connection) = connection {
        parts.headers.insert(CONNECTION, HeaderValue::from_static(connection));
    }
    if let Some((protocol, _)) = &upgrade {
        parts.headers.insert(UPGRADE, protocol.clone());
    }
    // The server in front already answered `100-continue` when the body was first read; the
    // upstream connection is ours, with its own flow.
    parts.headers.remove(EXPECT);
    append_via(&mut parts.headers, received);
    add_forwarded(&mut parts.headers, &Origin { client, host: host.as_deref(), proto: "http" });
    let outgoing_host = if shared.rewrite_host { Some(shared.upstream_host.clone()) } else { host };
    match outgoing_host.and_then(|h| HeaderValue::from_str(&h).ok()) {
        Some(value) => {
            parts.headers.insert(HOST, value);
        }
        None => {
            parts.headers.remove(HOST);
        }
    }
    parts.uri = uri;
    // The upstream connection is HTTP/1.1 whatever the client spoke; the pooled client refuses
    // an HTTP/2 request on an HTTP/1 connection.
    parts.version = Version::HTTP_11;
    let (body, sent, reading) = Upload::new(body, shared.read_timeout);
    let request = Request::from_parts(parts, body.boxed_unsync());

    ProxyCounters::add(&counters.forwarded, 1);
    let started = Instant::now();
    // The timeout covers the response head, counted from when the request body has been sent
    // whole (an upload may take long; the upload's own silences are bounded by the read
    // timeout) and the connection (its own connect timeout). The response body may
    // legitimately take long (an SSE stream, a large file), and once the head is sent a 504 is
    // impossible.
    // Until the body is sent, an upstream that stops reading it (its receive buffer full, and
    // nobody draining it) counts as timed out once it has read nothing for the read timeout.
    let head_deadline = async {
        tokio::select! {
            _ = sent => tokio::time::sleep(shared.timeout).await,
            () = reading.unread_for(shared.read_timeout) => {}
        }
    };
    let result = tokio::select! {
        result = shared.client.request(request) => Ok(result),
        () = head_deadline => Err(()),
    };
    let latency = UpstreamLatency(started.elapsed());
    counters.observe_latency(latency.0);
    let mut response = match result {
        Err(_) => {
            ProxyCounters::add(&counters.timeout, 1);
            local(StatusCode::GATEWAY_TIMEOUT, "upstream timed out\n", Some(UpstreamError::Timeout))
        }
        // The connect (TCP, or the TLS handshake after it) took longer than the timeout: a
        // slow upstream, as the head deadline's, not an unreachable one.
        Ok(Err(error)) if error.is_connect() && timed_out(&error) => {
            tracing::debug!(%error, "proxy: upstream connect timed out");
            ProxyCounters::add(&counters.timeout, 1);
            local(StatusCode::GATEWAY_TIMEOUT, "upstream timed out\n", Some(UpstreamError::Timeout))
        }
        Ok(Err(error)) if error.is_connect() => {
            tracing::debug!(%error, "proxy: upstream connect failed");
            ProxyCounters::add(&counters.connect, 1);
            local(StatusCode::BAD_GATEWAY, "upstream unreachable\n", Some(UpstreamError::Connect))
        }
        Ok(Err(error)) if stalled_upload(&error) => {
            // The client's fault, not the upstream's.
            tracing::debug!(%error, "proxy: request body stalled");
            local(StatusCode::REQUEST_TIMEOUT, "request body stalled\n", None)
        }
        Ok(Err(error)) if caused_by::<super::body::UploadBroken>(&error) => {
            tracing::debug!(%error, "proxy: request body failed");
            local(StatusCode::BAD_REQUEST, "request body failed\n", None)
        }
        Ok(Err(error)) => {
            tracing::debug!(%error, "proxy: upstream request failed");
            ProxyCounters::add(&counters.other, 1);
            local(StatusCode::BAD_GATEWAY, "upstream failed\n", Some(UpstreamError::Other))
        }
        Ok(Ok(mut response)) => {
            let switched = match upgrade {
                Some((_, client)) if response.status() == StatusCode::SWITCHING_PROTOCOLS => {
                    let protocol = response.headers().get(UPGRADE).cloned();
                    tunnel(client, hyper::upgrade::on(&mut response), counters.clone());
                    protocol
                }
                _ => None,
            };
            let (mut parts, body) = response.into_parts();
            strip_hop_by_hop(&mut parts.headers);
            if let Some(protocol) = switched {
                parts.headers.insert(CONNECTION, HeaderValue::from_static("upgrade"));
                parts.headers.insert(UPGRADE, protocol);
            }
            let version = parts.version;
            append_via(&mut parts.headers, version);
            Response::from_parts(parts, ProxyBody::upstream(body, shared.read_timeout, shared.stats.0.clone()))
        }
    };
    response.extensions_mut().insert(latency);
    response
}

/// Joins the client's and the upstream's connections once both have switched protocols, and
/// copies bytes both ways until either side closes. The tunnel outlives the request, so it is
/// counted open ([`ProxyStats::tunnels_closed`](super::ProxyStats::tunnels_closed)) for a
/// graceful shutdown to wait for.
fn tunnel(client: OnUpgrade, upstream: OnUpgrade, counters: std::sync::Arc<ProxyCounters>) {
    tokio::spawn(async move {
        // The upstream's side is ready as soon as its 101 arrived; the client's once the server
        // has written ours.
        let (upstream, client) = (upstream.await, client.await);
        match (client, upstream) {
            (Ok(client), Ok(upstream)) => {
                let _open = counters.open_tunnel();
                let (mut client, mut upstream) = (TokioIo::new(client), TokioIo::new(upstream));
                match tokio::io::copy_bidirectional(&mut client, &mut upstream).await {
                    Ok((up, down)) => tracing::debug!(up, down, "proxy: upgraded connection closed"),
                    Err(error) => tracing::debug!(%error, "proxy: upgraded connection failed"),
                }
            }
            (client, upstream) => {
                tracing::debug!(
                    client = client.is_ok(),
                    upstream = upstream.is_ok(),
                    "proxy: upgrade did not complete"
                );
            }
        }
    });
}

/// Whether `error` (or what caused it) is an I/O time-out.
fn timed_out(error: &(dyn std::error::Error + 'static)) -> bool {
    let mut cause = Some(error);
    while let Some(e) = cause {
        if e.downcast_ref::<std::io::Error>().is_some_and(|io| io.kind() == std::io::ErrorKind::TimedOut) {
            return true;
        }
        cause = e.source();
    }
    false
}

/// Whether `error` (or what caused it) is the request body's [`UploadStalled`].
fn stalled_upload(error: &(dyn std::error::Error + 'static)) -> bool {
    caused_by::<super::body::UploadStalled>(error)
}

/// Whether `error`, or what caused it, is an `E`.
fn caused_by<E: std::error::Error + 'static>(error: &(dyn std::error::Error + 'static)) -> bool {
    let mut cause = Some(error);
    while let Some(e) = cause {
        if e.is::<E>() {
            return true;
        }
        cause = e.source();
    }
    false
}

/// The upstream's scheme and authority, its base path, then the request's path and query.
fn upstream_uri(shared: &Shared, target: Option<&PathAndQuery>) -> Option<Uri> {
    let target = target.map_or("/", PathAndQuery::as_str);
    // An absolute-form or authority-form target was reduced to its path by the URI parser; an
    // asterisk-form one (`OPTIONS *`) has no path to join.
    if !target.starts_with('/') {
        return None;
    }
    // Under a base path, a `..` segment would reach outside it once the upstream resolves it
    // (`/app` + `/../admin`): such targets are refused rather than forwarded.
    if !shared.base_path.is_empty() && has_dot_segment(target) {
        return None;
    }
    let path = format!("{}{target}", shared.base_path);
    Uri::builder()
        .scheme(shared.scheme.clone())
        .authority(shared.upstream_host.as_str())
        .path_and_query(path)
        .build()
        .ok()
}

/// Whether the path of `target` has a `.` or `..` segment as any upstream might read it:
/// percent-encoded (`%2e`), between encoded or backslash separators (`%2f`, `%5c`, `\`, which
/// servers that decode before resolving treat as `/`), or with path parameters (`..;x`, which
/// Java servlet containers resolve as `..`).
fn has_dot_segment(target: &str) -> bool {
    let path = target.split(['?', '#']).next().unwrap_or("");
    let decoded = path.to_ascii_lowercase().replace("%2e", ".").replace("%2f", "/").replace("%5c", "/");
    decoded.split(['/', '\\']).any(|segment| {
        let name = segment.split(';').next().unwrap_or("");
        name == "." || name == ".."
    })
}

/// A response the proxy writes itself, never cached downstream.
fn local(status: StatusCode, text: &'static str, error: Option<UpstreamError>) -> Response<ProxyBody> {
    let mut response = Response::new(ProxyBody::local(text));
    *response.status_mut() = status;
    let headers = response.headers_mut();
    headers.insert(CONTENT_TYPE, HeaderValue::from_static("text/plain; charset=utf-8"));
    headers.insert(CACHE_CONTROL, HeaderValue::from_static("no-store"));
    if let Some(error) = error {
        response.extensions_mut().insert(error);
    }
    response
}

#[cfg(test)]
mod dot_segment_tests {
    use super::has_dot_segment;

    #[test]
    fn dot_segments_are_found_however_they_are_spelt() {
        for escaping in [
            "/../admin",
            "/a/./b",
            "/a/..",
            "/%2e%2e/x",
            "/%2E./x",
            "/a\\..\\b",
            "/x/..?q",
            "/..;/admin",
            "/..;jsessionid=1/admin",
            "/.;/x",
            "/..%2fadmin",
            "/..%2Fadmin",
            "/..%5cadmin",
            "/a%2f..%2fb",
        ] {
            assert!(has_dot_segment(escaping), "{escaping}");
        }
        for fine in ["/", "/a/b", "/a..b/c", "/.well-known/x", "/a/b?x=/../", "/v1.2/.../x", "/a;v=1/b", "/..x;/y"] {
            assert!(!has_dot_segment(fine), "{fine}");
        }
    }
}
