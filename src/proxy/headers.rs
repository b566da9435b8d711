//! Header surgery of a forwarding proxy: hop-by-hop fields, `Via`, `Forwarded` and
//! `X-Forwarded-*`.

use http::header::{CONNECTION, HeaderName, HeaderValue, TE, UPGRADE, VIA};
use http::{HeaderMap, Version};
use std::net::SocketAddr;

static FORWARDED: HeaderName = HeaderName::from_static("forwarded");
static X_FORWARDED_FOR: HeaderName = HeaderName::from_static("x-forwarded-for");
static X_FORWARDED_PROTO: HeaderName = HeaderName::from_static("x-forwarded-proto");
static X_FORWARDED_HOST: HeaderName = HeaderName::from_static("x-forwarded-host");

/// The pseudonym this proxy gives itself in `Via` (RFC 9110 §7.6.3 allows a pseudonym instead
/// of a host name, and a host name would reveal the deployment's internals).
const PSEUDONYM: &str = "tower-delta";

pub(crate) use crate::headers::strip_hop_by_hop;

/// The protocol an HTTP/1.1 request asks to switch to (RFC 9110 §7.8): its `Upgrade` value
/// when `Connection` lists the `upgrade` token. HTTP/1.0 cannot switch, and HTTP/2 has no
/// `Upgrade` (RFC 9113 §8.2.2).
pub(crate) fn upgrade_protocol(headers: &HeaderMap, version: Version) -> Option<HeaderValue> {
    if version != Version::HTTP_11 {
        return None;
    }
    let listed = headers
        .get_all(CONNECTION)
        .iter()
        .flat_map(|v| v.as_bytes().split(|&b| b == b','))
        .any(|token| crate::negotiate::trim(token).eq_ignore_ascii_case(b"upgrade"));
    // `h2c` would switch this hop to HTTP/2 (RFC 7540 §3.2, removed by RFC 9113): the client
    // and the proxy speak what they speak, and the request goes on as an ordinary one.
    let protocol = headers.get(UPGRADE).filter(|v| listed && !v.as_bytes().eq_ignore_ascii_case(b"h2c"))?;
    Some(protocol.clone())
}

/// Whether `TE` lists `trailers` (RFC 9110 §10.1.4): the client will take trailer fields, so
/// the proxy may ask the upstream for them too (some servers, hyper's among them, send
/// trailers only to requests that say so).
pub(crate) fn accepts_trailers(headers: &HeaderMap) -> bool {
    headers
        .get_all(TE)
        .iter()
        .flat_map(|v| v.as_bytes().split(|&b| b == b','))
        .filter_map(|member| member.split(|&b| b == b';').next())
        .any(|token| crate::negotiate::trim(token).eq_ignore_ascii_case(b"trailers"))
}

/// Appends this hop to `Via` (RFC 9110 §7.6.3), naming the protocol version the message was
/// received with.
pub(crate) fn append_via(headers: &mut HeaderMap, received: Version) {
    let version = match received {
        Version::HTTP_09 => "0.9",
        Version::HTTP_10 => "1.0",
        Version::HTTP_2 => "2",
        Version::HTTP_3 => "3",
        _ => "1.1",
    };
    if let Ok(value) = HeaderValue::from_str(&format!("{version} {PSEUDONYM}")) {
        headers.append(VIA, value);
    }
}

/// What the upstream should learn about the original request.
pub(crate) struct Origin<'a> {
    /// The client's address, when the server recorded it.
    pub(crate) client: Option<SocketAddr>,
    /// The host the client asked for (its `Host` or `:authority`).
    pub(crate) host: Option<&'a str>,
    /// The scheme the client spoke to us.
    pub(crate) proto: &'static str,
}

/// Adds `Forwarded` (RFC 7239) and the de-facto `X-Forwarded-For`, `-Proto` and `-Host`.
///
/// `Forwarded` and `X-Forwarded-For` are lists, one element per hop, so this hop is appended
/// to what earlier proxies wrote. `X-Forwarded-Proto` and `-Host` are single values describing
/// the request as the client made it: they are overwritten, since a client could otherwise
/// claim any scheme or host (trusting an edge proxy in front of this one is a configuration
/// this slice does not offer yet).
pub(crate) fn add_forwarded(headers: &mut HeaderMap, origin: &Origin<'_>) {
    let mut element = String::new();
    match origin.client {
        // RFC 7239 §6: an IPv6 address is bracketed, and then the value must be quoted.
        Some(SocketAddr::V6(a)) => element.push_str(&format!("for=\"[{}]\"", a.ip())),
        Some(SocketAddr::V4(a)) => element.push_str(&format!("for={}", a.ip())),
        None => element.push_str("for=unknown"),
    }
    if let Some(host) = origin.host.filter(|h| is_token(h)) {
        element.push_str(&format!(";host={host}"));
    } else if let Some(host) = origin.host {
        element.push_str(&format!(";host=\"{}\"", host.replace('\\', "\\\\").replace('"', "\\\"")));
    }
    element.push_str(&format!(";proto={}", origin.proto));
    if let Ok(value) = HeaderValue::from_str(&element) {
        headers.append(FORWARDED.clone(), value);
    }
    if let Some(client) = origin.client {
        let ip = client.ip().to_string();
        // Every earlier line, in order: two lines are one list (RFC 9110 §5.3), and dropping
        // one would lose hops.
        let mut hops: Vec<&str> = headers
            .get_all(&X_FORWARDED_FOR)
            .iter()
            .filter_map(|v| v.to_str().ok())
            .map(str::trim)
            .filter(|v| !v.is_empty())
            .collect();
        hops.push(&ip);
        let joined = hops.join(", ");
        if let Ok(value) = HeaderValue::from_str(&joined) {
            headers.insert(X_FORWARDED_FOR.clone(), value);
        }
    }
    headers.insert(X_FORWARDED_PROTO.clone(), HeaderValue::from_static(origin.proto));
    match origin.host.and_then(|h| HeaderValue::from_str(h).ok()) {
        Some(value) => {
            headers.insert(X_FORWARDED_HOST.clone(), value);
        }
        None => {
            headers.remove(&X_FORWARDED_HOST);
        }
    }
}

/// RFC 9110 §5.6.2 `token`: a `Forwarded` value that is one needs no quotes.
fn is_token(s: &str) -> bool {
    !s.is_empty() && s.bytes().all(|b| b.is_ascii_alphanumeric() || b"!#$%&'*+-.^_`|~".contains(&b))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map(pairs: &[(&'static str, &'static str)]) -> HeaderMap {
        let mut h = HeaderMap::new();
        for (n, v) in pairs {
            h.append(HeaderName::from_static(n), HeaderValue::from_static(v));
        }
        h
    }

    #[test]
    fn strip_removes_listed_fields_and_those_named_in_connection() {
        let mut h = map(&[
            ("connection", "keep-alive, X-Custom"),
            ("connection", " other ,"),
            ("x-custom", "1"),
            ("other", "2"),
            ("keep-alive", "timeout=5"),
            ("proxy-connection", "keep-alive"),
            ("te", "trailers"),
            ("trailer", "x-checksum"),
            ("transfer-encoding", "chunked"),
            ("upgrade", "websocket"),
            ("content-type", "text/plain"),
            ("content-length", "4"),
        ]);
        strip_hop_by_hop(&mut h);
        let mut left: Vec<&str> = h.keys().map(HeaderName::as_str).collect();
        left.sort_unstable();
        assert_eq!(left, ["content-length", "content-type", "trailer"]);
    }

    #[test]
    fn te_trailers_is_a_token_of_the_list() {
        assert!(accepts_trailers(&map(&[("te", "gzip;q=0.5, Trailers")])));
        assert!(!accepts_trailers(&map(&[("te", "gzip, x-trailers")])));
        assert!(!accepts_trailers(&HeaderMap::new()));
    }

    #[test]
    fn an_upgrade_needs_the_connection_token_and_http_1_1() {
        let asks = map(&[("connection", "keep-alive, Upgrade"), ("upgrade", "websocket")]);
        assert_eq!(upgrade_protocol(&asks, Version::HTTP_11).unwrap(), "websocket");
        assert_eq!(upgrade_protocol(&asks, Version::HTTP_10), None);
        assert_eq!(upgrade_protocol(&asks, Version::HTTP_2), None);
        assert_eq!(upgrade_protocol(&map(&[("upgrade", "websocket")]), Version::HTTP_11), None);
        assert_eq!(upgrade_protocol(&map(&[("connection", "upgraded"), ("upgrade", "h2c")]), Version::HTTP_11), None);
        assert_eq!(upgrade_protocol(&map(&[("connection", "upgrade")]), Version::HTTP_11), None);
        assert_eq!(upgrade_protocol(&map(&[("connection", "Upgrade"), ("upgrade", "H2C")]), Version::HTTP_11), None);
    }

    #[test]
    fn strip_ignores_connection_tokens_that_are_not_field_names() {
        let mut h = map(&[("connection", "not a name, \"quoted\""), ("host", "example")]);
        strip_hop_by_hop(&mut h);
        assert_eq!(h.len(), 1);
        assert!(h.contains_key("host"));
    }

    #[test]
    fn via_is_appended_with_the_received_version() {
        let mut h = map(&[("via", "1.0 edge")]);
        append_via(&mut h, Version::HTTP_2);
        let all: Vec<_> = h.get_all(VIA).iter().collect();
        assert_eq!(all, ["1.0 edge", "2 tower-delta"]);
    }

    #[test]
    fn forwarded_appends_a_hop_and_quotes_ipv6() {
        let mut h = map(&[("x-forwarded-for", "203.0.113.9"), ("x-forwarded-proto", "https")]);
        let client = "[2001:db8::1]:4711".parse().ok();
        add_forwarded(&mut h, &Origin { client, host: Some("example.com:8080"), proto: "http" });
        assert_eq!(h["forwarded"], "for=\"[2001:db8::1]\";host=\"example.com:8080\";proto=http");
        assert_eq!(h["x-forwarded-for"], "203.0.113.9, 2001:db8::1");
        assert_eq!(h["x-forwarded-proto"], "http");
        assert_eq!(h["x-forwarded-host"], "example.com:8080");
    }

    #[test]
    fn every_x_forwarded_for_line_is_kept_in_order() {
        let mut h = map(&[("x-forwarded-for", "198.51.100.1, 198.51.100.2"), ("x-forwarded-for", "203.0.113.9")]);
        add_forwarded(&mut h, &Origin { client: "192.0.2.7:50000".parse().ok(), host: None, proto: "http" });
        let all: Vec<_> = h.get_all("x-forwarded-for").iter().collect();
        assert_eq!(all, ["198.51.100.1, 198.51.100.2, 203.0.113.9, 192.0.2.7"]);
    }

    #[test]
    fn forwarded_without_client_address_says_unknown() {
        let mut h = HeaderMap::new();
        add_forwarded(&mut h, &Origin { client: None, host: Some("example.com"), proto: "http" });
        assert_eq!(h["forwarded"], "for=unknown;host=example.com;proto=http");
        assert!(!h.contains_key("x-forwarded-for"));
    }
}
