//! The browser side of `serve`: the player's ES modules at `/player/…`, X3DOM (from npm, embedded
//! by `build.rs`) at `/player/x3dom/…`, and a viewer page per model at `/models/{id}/viewer`.
//!
//! These routes sit outside the delta and dictionary layers: they are small static files with
//! their own ETags (and a gzip copy where it pays), not levels of detail.

use std::collections::HashMap;
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::PathBuf;
use std::sync::Arc;

use axum::Router;
use axum::body::Body;
use axum::extract::{Path, Request, State};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use bytes::Bytes;

use super::authoring::{self, Library};
use super::serve::Catalog;
use http::{HeaderMap, HeaderValue, StatusCode, header};
use tower_delta::negotiate::{AcceptEncoding, IfNoneMatch, ListLimits};
use tower_delta::store::StrongTag;

/// The X3DOM build embedded by `build.rs`: its version, or `missing: <reason>`.
const X3DOM_STATUS: &str = env!("TOWER_DELTA_X3DOM");

const JS: &str = "text/javascript; charset=utf-8";
const CSS: &str = "text/css; charset=utf-8";

/// Our own front-end files, by their name under `/player/`.
const OWN: [(&str, &str, &[u8]); 6] = [
    ("player.js", JS, include_bytes!("../../web/player/player.js")),
    ("geometry.js", JS, include_bytes!("../../web/player/geometry.js")),
    ("vcdiff.js", JS, include_bytes!("../../web/player/vcdiff.js")),
    ("x3dom-adapter.js", JS, include_bytes!("../../web/player/x3dom-adapter.js")),
    ("viewer.js", JS, include_bytes!("../../web/player/viewer.js")),
    ("viewer.css", CSS, include_bytes!("../../web/player/viewer.css")),
];

/// X3DOM's files, by their name under `/player/x3dom/` (empty when the build had no npm).
const X3DOM: [(&str, &str, &[u8]); 2] = [
    ("x3dom.js", JS, include_bytes!(concat!(env!("OUT_DIR"), "/x3dom/x3dom.js"))),
    ("x3dom.css", CSS, include_bytes!(concat!(env!("OUT_DIR"), "/x3dom/x3dom.css"))),
];

/// Is X3DOM built in?
fn x3dom_available() -> bool {
    !X3DOM_STATUS.starts_with("missing") && X3DOM.iter().all(|(_, _, b)| !b.is_empty())
}

/// One file ready to serve: identity bytes, a gzip copy when smaller, a strong ETag.
struct Asset {
    content_type: &'static str,
    body: Bytes,
    gzip: Option<Bytes>,
    etag: HeaderValue,
}

impl Asset {
    fn new(content_type: &'static str, body: Bytes) -> Asset {
        let etag =
            HeaderValue::from_str(&StrongTag::of(&body).header_value()).unwrap_or(HeaderValue::from_static("\"\""));
        let gzip = (body.len() > 1024).then(|| gzip(&body)).flatten().filter(|g| g.len() < body.len());
        Asset { content_type, body, gzip, etag }
    }
}

fn gzip(body: &[u8]) -> Option<Bytes> {
    let mut encoder = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::new(9));
    encoder.write_all(body).ok()?;
    encoder.finish().ok().map(Bytes::from)
}

struct Web {
    assets: HashMap<String, Asset>,
    /// The models `serve` has, authored ones included as they are stored.
    catalog: Arc<Catalog>,
    /// `TOWER_DELTA_WEB_DIR`: read our own files from this `web/` directory on every request
    /// instead of the embedded copies, so the front end can be edited without a rebuild.
    dev_dir: Option<PathBuf>,
}

/// The browser-side routes in front of `app` (which keeps everything else, layers and fallback
/// included): the player's files, a viewer and a directions page for every model of `catalog`,
/// and the authoring pages, which add models to `library`.
pub(crate) fn router(catalog: Arc<Catalog>, library: Arc<Library>, app: Router) -> Result<Router, String> {
    let mut assets = HashMap::new();
    for (name, content_type, bytes) in OWN {
        assets.insert(format!("player/{name}"), Asset::new(content_type, Bytes::from_static(bytes)));
    }
    if x3dom_available() {
        for (name, content_type, bytes) in X3DOM {
            assets.insert(format!("player/x3dom/{name}"), Asset::new(content_type, Bytes::from_static(bytes)));
        }
    } else {
        tracing::warn!("X3DOM is not built in ({X3DOM_STATUS}): the viewer pages will say so");
    }
    let dev_dir = std::env::var_os("TOWER_DELTA_WEB_DIR").map(PathBuf::from);
    if let Some(dir) = &dev_dir {
        tracing::info!("serving /player/ files from {}", dir.display());
    }
    let web = Arc::new(Web { assets, catalog, dev_dir });
    Ok(Router::new()
        .route("/player", get(|| async { axum::response::Redirect::permanent("/player/") }))
        .route("/player/", get(index))
        .route("/player/{*file}", get(asset))
        .route("/models/{id}/viewer", get(viewer))
        .route("/models/{id}/directions", get(directions))
        .with_state(web)
        .merge(authoring::author_router(library))
        .fallback_service(app))
}

async fn asset(State(web): State<Arc<Web>>, Path(file): Path<String>, request: Request) -> Response {
    let key = format!("player/{file}");
    if let (Some(dir), Some((_, content_type, _))) =
        (&web.dev_dir, OWN.iter().find(|(name, _, _)| *name == file.as_str()))
    {
        let path = dir.join(&key);
        let read = tokio::task::spawn_blocking(move || std::fs::read(path)).await;
        return match read.unwrap_or_else(|e| Err(std::io::Error::other(e))) {
            Ok(bytes) => send(&Asset::new(content_type, Bytes::from(bytes)), request.headers()),
            Err(e) => text(StatusCode::NOT_FOUND, format!("{}: {e}\n", dir.join(&key).display())),
        };
    }
    match web.assets.get(&key) {
        Some(asset) => send(asset, request.headers()),
        None if file.starts_with("x3dom/") => text(
            StatusCode::NOT_FOUND,
            format!("X3DOM is not built into this server ({X3DOM_STATUS}).\n{HOW_TO_GET_X3DOM}\n"),
        ),
        None => text(StatusCode::NOT_FOUND, format!("/player/{file} not found\n")),
    }
}

const HOW_TO_GET_X3DOM: &str = "X3DOM comes from npm (pinned in web/package-lock.json) when tower-delta is built: install \
     Node.js and npm (Debian: apt-get install nodejs npm), touch web/package-lock.json and \
     rebuild (cargo build), or point \
     TOWER_DELTA_X3DOM_DIR at a directory holding x3dom.js and x3dom.css before building.";

/// The asset, as a 304 when If-None-Match names it, gzip-coded when the client accepts it.
/// The gzip copy is another representation, so it carries the weak form of the tag (as nginx
/// does): equivalent for a 304, never mistaken for the identity bytes by a range or a delta.
fn send(asset: &Asset, request: &HeaderMap) -> Response {
    let etag = asset.etag.as_bytes();
    let tag = tower_delta::negotiate::EntityTag::parse(etag);
    let matches =
        IfNoneMatch::parse(request.get_all(header::IF_NONE_MATCH).iter().map(|v| v.as_bytes()), ListLimits::default());
    let accept = AcceptEncoding::parse(
        request.get_all(header::ACCEPT_ENCODING).iter().map(|v| v.as_bytes()),
        ListLimits::default(),
    );
    let gzip = asset.gzip.as_ref().filter(|_| accept.accepts("gzip"));
    let mut response = if !matches.is_empty() && tag.is_some_and(|t| matches.matches(&t)) {
        let mut r = Response::new(Body::empty());
        *r.status_mut() = StatusCode::NOT_MODIFIED;
        r
    } else {
        match gzip {
            Some(gz) => {
                let mut r = Response::new(Body::from(gz.clone()));
                r.headers_mut().insert(header::CONTENT_ENCODING, HeaderValue::from_static("gzip"));
                r
            }
            None => Response::new(Body::from(asset.body.clone())),
        }
    };
    let headers = response.headers_mut();
    headers.insert(header::CONTENT_TYPE, HeaderValue::from_static(asset.content_type));
    // Revalidated on every use: the files change with the binary, and a 304 costs little.
    headers.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
    let weak = gzip.and_then(|_| HeaderValue::from_bytes(&[b"W/", etag].concat()).ok());
    headers.insert(header::ETAG, weak.unwrap_or_else(|| asset.etag.clone()));
    if asset.gzip.is_some() {
        headers.insert(header::VARY, HeaderValue::from_static("accept-encoding"));
    }
    response
}

fn text(status: StatusCode, body: String) -> Response {
    (status, [(header::CONTENT_TYPE, "text/plain; charset=utf-8")], body).into_response()
}

fn html(body: String) -> Response {
    ([(header::CONTENT_TYPE, "text/html; charset=utf-8"), (header::CACHE_CONTROL, "no-cache")], body).into_response()
}

fn escape(text: &str) -> String {
    text.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;").replace('\'', "&#39;")
}

/// The X3D/HTML an author adds to a page to play model `id` from this server.
fn snippet(id: &str, lowest: &str) -> String {
    let id = escape(id);
    let lowest = escape(lowest);
    format!(
        r#"&lt;link rel="stylesheet" href="/player/x3dom/x3dom.css"&gt;
&lt;script src="/player/x3dom/x3dom.js"&gt;&lt;/script&gt;
&lt;x3d width="640px" height="480px"&gt;&lt;scene&gt;
  &lt;inline DEF="{id}" nameSpaceName="{id}" mapDEFToID="true" url="/models/{id}/lod/{lowest}"&gt;&lt;/inline&gt;
&lt;/scene&gt;&lt;/x3d&gt;
&lt;script type="module"&gt;
  import {{ Player }} from "/player/player.js";
  import {{ x3domAdapter }} from "/player/x3dom-adapter.js";
  const player = new Player({{ adapter: x3domAdapter }});
  const model = await player.register({{ inline: "{id}", mpd: "/models/{id}/manifest.mpd" }});
  model.changeLOD(1, {{ done: (r) =&gt; console.log(r.transport, r.bytes), error: (why) =&gt; console.warn(why) }});
&lt;/script&gt;"#
    )
}

async fn viewer(State(web): State<Arc<Web>>, Path(id): Path<String>) -> Response {
    let Some((title, lowest)) = web.catalog.summary(&id) else {
        return text(StatusCode::NOT_FOUND, "model not found\n".to_owned());
    };
    let (head, missing) = if x3dom_available() {
        (
            "<link rel=\"stylesheet\" href=\"/player/x3dom/x3dom.css\">\n<script src=\"/player/x3dom/x3dom.js\"></script>"
                .to_owned(),
            String::new(),
        )
    } else {
        (
            String::new(),
            format!(
                "<p class=\"missing\" id=\"x3dom-missing\"><strong>X3DOM is missing</strong> from this build of tower-delta \
                 ({}), so this page cannot draw or step the model; the LODs, MPDs and player modules \
                 are served as usual. {}</p>\n",
                escape(X3DOM_STATUS),
                escape(HOW_TO_GET_X3DOM)
            ),
        )
    };
    let id_html = escape(&id);
    let title = escape(&title);
    let snippet = snippet(&id, &lowest);
    html(format!(
        r#"<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{title} · tower-delta viewer</title>
<link rel="stylesheet" href="/player/viewer.css">
{head}
</head>
<body data-model="{id_html}">
<header><h1>{title}</h1><a href="/">all models</a> <a href="/models/{id_html}/manifest.mpd">MPD</a> <a href="/player/">player</a></header>
{missing}<main>
<x3d id="canvas" width="640px" height="480px" showStat="false" showLog="false"><scene id="scene"></scene></x3d>
<aside>
<div id="controls"><button type="button" id="down">◀ lower</button><span id="lods"></span><button type="button" id="up">higher ▶</button>
<label><input type="checkbox" id="auto"> auto</label></div>
<table>
<tr><th>shown</th><td id="current">–</td></tr>
<tr><th>step</th><td><progress id="progress" max="1" value="0"></progress> <span id="phase">loading</span></td></tr>
<tr><th>last transport</th><td id="step-transport">–</td></tr>
<tr><th>last step moved</th><td id="step-bytes">–</td></tr>
<tr><th>its full file</th><td id="step-full">–</td></tr>
<tr><th>moved / full</th><td id="step-ratio">–</td></tr>
<tr><th>all steps moved</th><td id="total-moved">–</td></tr>
<tr><th>their full files</th><td id="total-full">–</td></tr>
<tr><th>moved / full</th><td id="total-ratio">–</td></tr>
</table>
<ol id="log"></ol>
</aside>
</main>
<h2>Add this model to a page</h2>
<pre>{snippet}</pre>
<script type="module" src="/player/viewer.js"></script>
</body></html>
"#
    ))
}

async fn index(State(web): State<Arc<Web>>) -> Response {
    let mut list = String::new();
    for id in web.catalog.ids() {
        let Some((title, _)) = web.catalog.summary(&id) else { continue };
        let id = escape(&id);
        let _ = writeln!(list, "<li><a href=\"/models/{id}/viewer\">{}</a></li>", escape(&title));
    }
    let x3dom = if x3dom_available() {
        format!(
            "X3DOM {} is built in, at <code>/player/x3dom/x3dom.js</code> and <code>x3dom.css</code>.",
            escape(X3DOM_STATUS)
        )
    } else {
        format!(
            "<strong>X3DOM is missing</strong> from this build ({}). {}",
            escape(X3DOM_STATUS),
            escape(HOW_TO_GET_X3DOM)
        )
    };
    html(format!(
        r#"<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>tower-delta player</title>
<link rel="stylesheet" href="/player/viewer.css"></head><body>
<h1>tower-delta player</h1>
<p>An ES module that swaps the level of detail of models in an X3D scene: <code>/player/player.js</code>
(with <code>geometry.js</code> and <code>vcdiff.js</code>), plus <code>/player/x3dom-adapter.js</code>, the X3DOM-specific part.
{x3dom}</p>
<p>Each step uses the best transport the page has: RFC 9842 shared dictionaries done by the browser (dcz/dcb),
else an RFC 3229 delta (<code>A-IM: vcdiff, gzip</code>, decoded in the page), else the plain file; and reports which,
with the bytes it moved.</p>
<h2>Viewers</h2><ul>{list}</ul>
<h2>Use</h2>
<pre>{snippet}</pre>
<p><code>model.changeLOD(idOrQualityRanking, {{ done, error, progress }})</code> returns a promise of the report
(<code>transport</code>, <code>encoding</code>, <code>bytes</code> moved, <code>fullBytes</code>, …);
<code>model.currentLOD</code>, <code>model.representations</code>, <code>model.step(±1)</code>, events
<code>progress</code>, <code>lodchange</code>, <code>error</code>; <code>model.auto({{ interval, max }})</code> refines
while the model is on screen and the last step was fast (<code>fastMs</code>).</p>
</body></html>
"#,
        snippet = snippet("ID", "LOWEST")
    ))
}

/// The directions page of a model: the snippet that adds it to a page, and where its parts are.
async fn directions(State(web): State<Arc<Web>>, Path(id): Path<String>) -> Response {
    let Some((title, lowest)) = web.catalog.summary(&id) else {
        return text(StatusCode::NOT_FOUND, "model not found\n".to_owned());
    };
    let id_html = escape(&id);
    html(format!(
        r#"<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{title} · directions</title>
<link rel="stylesheet" href="/player/viewer.css"></head><body>
<header><h1>{title}: add it to a scene</h1><a href="/">all models</a> <a href="/author">add a model</a></header>
<p>The model's MPD is <a href="/models/{id_html}/manifest.mpd">/models/{id_html}/manifest.mpd</a>; see it play in
<a href="/models/{id_html}/viewer">its viewer</a>. To add it to a page of yours, served from this server, paste:</p>
<pre id="snippet">{snippet}</pre>
<p>The Inline shows the lowest LOD at once; the player then refines it (here to the best, <code>changeLOD(1)</code>)
with the fewest bytes the browser allows. Without <code>nameSpaceName</code> it works too: X3DOM then keeps the
Inline's content out of the page's DOM, and the player reaches it through X3DOM.</p>
</body></html>
"#,
        title = escape(&title),
        snippet = snippet(&id, &lowest),
    ))
}
