//! SDCH, Google's Shared Dictionary Compression over HTTP (2008; Chromium until 2017): the
//! primitives, and with feature `layer` a tower middleware that serves dictionaries and
//! encodes responses with them.
//!
//! - [`SdchDictionary`]: reads and (through [`SdchDictionary::builder`]) writes a dictionary
//!   file, gives its [`client_id`](SdchDictionary::client_id) and
//!   [`server_id`](SdchDictionary::server_id), and decides its scope
//!   ([`can_set`](SdchDictionary::can_set), [`can_use`](SdchDictionary::can_use),
//!   [`domain_match`], [`path_match`]).
//! - [`AvailDictionary`]: the `Avail-Dictionary` request field.
//! - [`SdchEncoder`], [`encode_sdch`], [`decode_sdch`], [`split_sdch_body`]: the encoded body,
//!   server id + NUL + VCDIFF against the dictionary payload.
//! - [`SdchLayer`] (feature `layer`): the middleware, with [`Sdch`] and [`ResponseFuture`]
//!   (its bodies are [`DeltaBody`](crate::delta::DeltaBody), as the other layers').
//!
//! Rule numbers in the docs are those of `spec-checklists.md` §1.3; `rfc-notes/sdch.md` says
//! how each is met and where it is tested.
//!
//! A round trip as server and client see it:
//!
//! ```
//! use tower_delta::dictionary::sdch::{AvailDictionary, SdchDictionary, decode_sdch, encode_sdch};
//! use tower_delta::negotiate::ListLimits;
//!
//! // The server publishes a dictionary for the models under /m.
//! let dict = SdchDictionary::builder("example.com")
//!     .path("/m")
//!     .max_age(86400)
//!     .payload(&b"<X3D><Scene><Shape><IndexedFaceSet coordIndex=\""[..])
//!     .build()?;
//!
//! // A client that stored it names it by client id on a request in its scope.
//! assert_eq!(dict.can_use("example.com", 80, "/m/bunny"), Ok(()));
//! let header = dict.client_id().to_string();
//!
//! // The server finds the dictionary by that id and encodes against its payload.
//! let avail = AvailDictionary::parse([header.as_bytes()], ListLimits::default());
//! assert!(avail.contains(&dict.client_id()));
//! let page = b"<X3D><Scene><Shape><IndexedFaceSet coordIndex=\"0 1 2 -1\"/></Shape></Scene></X3D>";
//! let body = encode_sdch(&dict, page);
//!
//! // The client finds the dictionary by the server id the body starts with.
//! assert_eq!(decode_sdch([&dict], &body, 1 << 20)?, page);
//! # Ok::<_, Box<dyn std::error::Error>>(())
//! ```
//!
//! And through the layer, which serves the dictionary, points clients to it, and encodes:
//!
//! ```
//! use bytes::Bytes;
//! use http::{Request, Response};
//! use http_body_util::{BodyExt, Full};
//! use tower::{Service, ServiceBuilder, ServiceExt};
//! use tower_delta::dictionary::sdch::{SdchDictionary, SdchLayer, decode_sdch};
//!
//! # tokio::runtime::Runtime::new().unwrap().block_on(async {
//! let dict = SdchDictionary::builder("example.com").path("/m").payload(&b"<html><head><title>Bunny"[..]).build()?;
//! let page = b"<html><head><title>Bunny</title></head><body>LOD 1</body></html>".repeat(4);
//! let p = page.clone();
//! let mut svc = ServiceBuilder::new().layer(SdchLayer::new().dictionary("/m/dict", dict)).service_fn(move |_req: Request<()>| {
//!     let page = p.clone();
//!     async move { Ok::<_, std::convert::Infallible>(Response::new(Full::new(Bytes::from(page)))) }
//! });
//! let get = |path: &str| Request::get(path).header("host", "example.com").header("accept-encoding", "sdch, gzip");
//!
//! // Without a dictionary, the response says where to get one.
//! let first = svc.ready().await?.call(get("/m/bunny").body(())?).await?;
//! assert_eq!(first.headers()["get-dictionary"], "/m/dict");
//! let file = svc.ready().await?.call(get("/m/dict").body(())?).await?.into_body().collect().await?.to_bytes();
//! let held = SdchDictionary::parse(file.to_vec())?;
//!
//! // With it, the response is encoded against it.
//! let req = get("/m/bunny").header("avail-dictionary", held.client_id().as_str()).body(())?;
//! let second = svc.ready().await?.call(req).await?;
//! assert_eq!(second.headers()["content-encoding"], "sdch");
//! assert_eq!(second.headers()["vary"], "Accept-Encoding, Avail-Dictionary");
//! let body = second.into_body().collect().await?.to_bytes();
//! assert_eq!(decode_sdch([&held], &body, 1 << 20)?, page);
//! # Ok::<(), Box<dyn std::error::Error + Send + Sync>>(())
//! # }).unwrap();
//! ```

#[cfg(feature = "layer")]
mod codec;
mod error;
mod file;
#[cfg(feature = "layer")]
mod future;
mod id;
#[cfg(feature = "layer")]
mod layer;
mod scope;
#[cfg(feature = "layer")]
mod service;

#[cfg(feature = "layer")]
pub use codec::{SDCH_HEADER_LEN, SdchEncoder, decode_sdch, encode_sdch, split_sdch_body};
pub use error::{SdchDecodeError, SdchDictionaryError, SdchScopeError};
pub use file::{DEFAULT_MAX_AGE, DEFAULT_MAX_DICTIONARY_SIZE, SdchDictionary, SdchDictionaryBuilder, SdchLimits};
pub use id::{AvailDictionary, SdchId};
pub use scope::{domain_match, path_match};
#[cfg(feature = "layer")]
pub use {future::ResponseFuture, layer::SdchLayer, service::Sdch};

#[cfg(all(test, feature = "layer"))]
mod tests {
    use super::*;
    use bytes::Bytes;
    use http::{Request, Response, StatusCode};
    use http_body_util::{BodyExt, Full, StreamBody};
    use tower::{Service, ServiceBuilder, ServiceExt};

    fn dictionary() -> SdchDictionary {
        SdchDictionary::builder("example.com")
            .path("/m")
            .payload(&b"<html><head><title>A page about bunnies and their level of detail"[..])
            .build()
            .unwrap()
    }

    fn page() -> Bytes {
        Bytes::from(
            b"<html><head><title>A page about bunnies and their level of detail</title></head></html>".repeat(3),
        )
    }

    fn request(dict: &SdchDictionary) -> http::request::Builder {
        Request::get("/m/page")
            .header("host", "example.com")
            .header("accept-encoding", "sdch")
            .header("avail-dictionary", dict.client_id().as_str())
    }

    #[tokio::test]
    async fn inner_errors_pass_through_unchanged() {
        let mut svc = ServiceBuilder::new()
            .layer(SdchLayer::new().dictionary("/d", dictionary()))
            .service_fn(|_req: Request<()>| async { Err::<Response<Full<Bytes>>, _>("inner failed") });
        let err = svc.ready().await.unwrap().call(request(&dictionary()).body(()).unwrap()).await.unwrap_err();
        assert_eq!(err, "inner failed");
    }

    #[tokio::test]
    async fn a_body_that_breaks_while_buffered_fails_the_response() {
        let mut svc = ServiceBuilder::new().layer(SdchLayer::new().dictionary("/d", dictionary())).service_fn(
            |_req: Request<()>| async {
                let frames: Vec<Result<http_body::Frame<Bytes>, std::io::Error>> =
                    vec![Ok(http_body::Frame::data(page())), Err(std::io::Error::other("cut"))];
                let mut r = Response::new(StreamBody::new(futures_lite::stream::iter(frames)));
                r.headers_mut().insert("content-length", (page().len() * 2).into());
                Ok::<_, std::convert::Infallible>(r)
            },
        );
        let response = svc.ready().await.unwrap().call(request(&dictionary()).body(()).unwrap()).await.unwrap();
        assert_eq!(response.status(), StatusCode::OK);
        assert!(!response.headers().contains_key("content-encoding"));
        assert!(response.into_body().collect().await.is_err());
    }

    #[tokio::test]
    async fn head_is_asked_of_the_inner_service_as_get() {
        let mut svc = ServiceBuilder::new().layer(SdchLayer::new().dictionary("/d", dictionary())).service_fn(
            |req: Request<()>| async move {
                assert_eq!(req.method(), http::Method::GET);
                Ok::<_, std::convert::Infallible>(Response::new(Full::new(page())))
            },
        );
        let dict = dictionary();
        let get = svc.ready().await.unwrap().call(request(&dict).body(()).unwrap()).await.unwrap();
        let head = svc.ready().await.unwrap().call(request(&dict).method("HEAD").body(()).unwrap()).await.unwrap();
        assert_eq!(get.headers(), head.headers());
        assert_eq!(get.headers()["content-encoding"], "sdch");
        assert!(head.into_body().collect().await.unwrap().to_bytes().is_empty());
        let body = get.into_body().collect().await.unwrap().to_bytes();
        assert_eq!(decode_sdch([&dict], &body, 1 << 20).unwrap(), page());
    }

    /// A delta cache that counts the computations it runs.
    #[derive(Clone)]
    struct Counting(crate::store::MemoryDeltaCache, std::sync::Arc<std::sync::atomic::AtomicUsize>);

    impl crate::store::DeltaCache for Counting {
        async fn get(&self, key: &crate::store::DeltaKey) -> Option<Option<Bytes>> {
            self.0.get(key).await
        }

        async fn get_or_compute<F>(&self, key: crate::store::DeltaKey, compute: F) -> Option<Bytes>
        where
            F: std::future::Future<Output = Option<Bytes>> + Send,
        {
            let runs = self.1.clone();
            self.0
                .get_or_compute(key, async move {
                    runs.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    compute.await
                })
                .await
        }

        async fn insert(&self, key: crate::store::DeltaKey, value: Option<Bytes>) {
            self.0.insert(key, value).await;
        }
    }

    #[tokio::test]
    async fn a_response_is_encoded_once_per_dictionary_and_content() {
        let cache = Counting(crate::store::MemoryDeltaCache::new(1 << 20), Default::default());
        let layer = SdchLayer::new().dictionary("/d", dictionary()).with_encoded_cache(cache.clone());
        let version = std::sync::Arc::new(std::sync::Mutex::new(page()));
        let v = version.clone();
        let mut svc = ServiceBuilder::new().layer(layer).service_fn(move |_req: Request<()>| {
            let body = v.lock().unwrap().clone();
            async move { Ok::<_, std::convert::Infallible>(Response::new(Full::new(body))) }
        });
        let dict = dictionary();
        let mut bodies = Vec::new();
        for _ in 0..3 {
            let r = svc.ready().await.unwrap().call(request(&dict).body(()).unwrap()).await.unwrap();
            assert_eq!(r.headers()["content-encoding"], "sdch");
            bodies.push(r.into_body().collect().await.unwrap().to_bytes());
        }
        assert_eq!(cache.1.load(std::sync::atomic::Ordering::Relaxed), 1);
        assert!(bodies.iter().all(|b| decode_sdch([&dict], b, 1 << 20).unwrap() == page()));
        // New content is a new key.
        *version.lock().unwrap() = Bytes::from([&page()[..], b"<!-- v2 -->"].concat());
        let r = svc.ready().await.unwrap().call(request(&dict).body(()).unwrap()).await.unwrap();
        let body = r.into_body().collect().await.unwrap().to_bytes();
        assert_eq!(decode_sdch([&dict], &body, 1 << 20).unwrap(), version.lock().unwrap().clone());
        assert_eq!(cache.1.load(std::sync::atomic::Ordering::Relaxed), 2);
    }

    #[tokio::test]
    async fn hostile_headers_never_panic() {
        let mut svc = ServiceBuilder::new()
            .layer(SdchLayer::new().dictionary("/d", dictionary()).dictionary("/e", dictionary()))
            .service_fn(|_req: Request<()>| async {
                Ok::<_, std::convert::Infallible>(Response::new(Full::new(page())))
            });
        let long = "rrLo7br-,".repeat(10_000);
        let values: Vec<&[u8]> =
            vec![b"", b",", b"\xff\xfe", b";;;", long.as_bytes(), b"sdch;q=", b"sdch;q=2", b"*;q=0.5", b"[::1]:99999"];
        for a in &values {
            for b in &values {
                let req = Request::get("/m/x")
                    .header("host", http::HeaderValue::from_bytes(a).unwrap())
                    .header("accept-encoding", http::HeaderValue::from_bytes(b).unwrap())
                    .header("avail-dictionary", http::HeaderValue::from_bytes(a).unwrap())
                    .header("avail-dictionary", http::HeaderValue::from_bytes(b).unwrap())
                    .header("if-none-match", http::HeaderValue::from_bytes(b).unwrap())
                    .body(())
                    .unwrap();
                let r = svc.ready().await.unwrap().call(req).await.unwrap();
                assert_eq!(r.status(), StatusCode::OK);
            }
        }
    }
}
