//! The authoring side of `serve`: an author uploads the discrete LOD files of a model with their
//! bandwidths at `/author` (or one mesh and the ratios to cut it at); the server checks and
//! aligns them, stores the model in its data directory (`--data DIR`), writes the MPD there,
//! and adds it to serve's catalog, so it is served at once under the usual `/models/{id}/…`
//! URLs, through the same layers and flags as every other model. The directions page,
//! `/models/{id}/directions`, shows the snippet that adds the model to a scene.
//!
//! A model is stored as `DIR/models/{id}/` holding the uploaded files, `lods.toml` (title,
//! bandwidths) or `clod.json` (title, mesh file, ratios) and `manifest.mpd`, so it is loaded
//! again at the next start. An upload is built in `DIR/.incoming-…` and renamed into place only
//! once it loaded, so a failure leaves nothing.

use std::path::{Path as FsPath, PathBuf};
use std::sync::Arc;
use std::time::{SystemTime, UNIX_EPOCH};
use tower_delta::lod::model::valid_id;

use axum::Router;
use axum::body::Bytes;
use axum::extract::{DefaultBodyLimit, State};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use http::{StatusCode, header};
use tower_delta::lod::model::{LoadOptions, Model};

use super::serve::Catalog;

/// Largest upload (all files of one model, base64 in JSON), in bytes.
const MAX_UPLOAD: usize = 64 << 20;
/// Most LOD files in one model.
const MAX_FILES: usize = 32;
/// Most models the authors may store: each is held in memory (its listed LODs, up to
/// `LoadOptions::max_listed_bytes`, and its cuts) for as long as the server runs.
const MAX_AUTHORED: usize = 64;

/// The data directory: `--data`, else `$XDG_DATA_HOME/tower-delta`, else
/// `~/.local/share/tower-delta`, else `./tower-delta-data`.
pub(crate) fn data_dir(given: Option<PathBuf>) -> PathBuf {
    given
        .or_else(|| {
            std::env::var_os("XDG_DATA_HOME").filter(|v| !v.is_empty()).map(|d| PathBuf::from(d).join("tower-delta"))
        })
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".local/share/tower-delta")))
        .unwrap_or_else(|| PathBuf::from("tower-delta-data"))
}

/// The authored models: where they are stored, and the catalog that serves them.
pub(crate) struct Library {
    dir: PathBuf,
    catalog: Arc<Catalog>,
    /// Ids `serve` had before the library opened (`--model`, or its generated models): an
    /// author may not replace those.
    taken: Vec<String>,
    /// `serve`'s caps on mesh files and its alignment flag, for uploads as for `--model`.
    options: LoadOptions,
    /// One upload is built at a time: building aligns meshes or simplifies one (seconds of a
    /// core each), and two uploads of one id must not swap directories under each other.
    building: tokio::sync::Mutex<()>,
    /// Uploads in progress, from their first body byte to their answer. An upload is held in
    /// memory whole (up to [`MAX_UPLOAD`], and about as much again once parsed) while it waits
    /// for `building`: without this bound, every open connection could hold one.
    admitted: tokio::sync::Semaphore,
}

/// Uploads read or built at once: one building and one read, parsed and waiting its turn.
const UPLOADS_AT_ONCE: usize = 2;

impl Library {
    /// Loads every model stored under `dir` into `catalog`, skipping ids it has already.
    pub(crate) async fn open(dir: PathBuf, catalog: Arc<Catalog>, options: LoadOptions) -> Result<Library, String> {
        let taken = catalog.ids();
        let models_dir = dir.join("models");
        let skip = taken.clone();
        let load = options.clone();
        // Reading and aligning meshes, or building a progressive one, is blocking work.
        let loaded = tokio::task::spawn_blocking(move || load_stored(&models_dir, &skip, &load))
            .await
            .map_err(|e| e.to_string())??;
        let count = loaded.len();
        for model in loaded {
            catalog.add(model).await;
        }
        tracing::info!(models = count, dir = %dir.display(), "authored models loaded");
        Ok(Library {
            dir,
            catalog,
            taken,
            options,
            building: tokio::sync::Mutex::new(()),
            admitted: tokio::sync::Semaphore::new(UPLOADS_AT_ONCE),
        })
    }

    /// Refuses a new model once [`MAX_AUTHORED`] are stored (replacing one is not new).
    fn room_for_another(&self) -> Result<(), Refusal> {
        let stored = std::fs::read_dir(self.dir.join("models"))
            .map(|entries| entries.filter_map(Result::ok).filter(|e| e.path().is_dir()).count())
            .unwrap_or(0);
        if stored >= MAX_AUTHORED {
            return Err(Refusal(
                StatusCode::INSUFFICIENT_STORAGE,
                format!("{stored} models are stored, the most this server keeps"),
            ));
        }
        Ok(())
    }

    /// Serves `model` from now on, as every other model is.
    async fn publish(&self, model: Model) {
        self.catalog.add(model).await;
    }
}

/// The models stored in `models_dir` (none if it does not exist yet: it is created by the first
/// upload, so a server nobody authors on writes nothing). Ids in `skip` are left out.
fn load_stored(models_dir: &FsPath, skip: &[String], options: &LoadOptions) -> Result<Vec<Model>, String> {
    let entries = match std::fs::read_dir(models_dir) {
        Ok(entries) => entries.collect::<Vec<_>>(),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Vec::new(),
        Err(e) => return Err(format!("--data {}: {e}", models_dir.display())),
    };
    let mut models = Vec::new();
    for entry in entries {
        let Ok(entry) = entry else { continue };
        let id = entry.file_name().to_string_lossy().into_owned();
        let path = entry.path();
        if !(path.join("lods.toml").is_file() || path.join(CLOD).is_file()) || !valid_id(&id) {
            continue;
        }
        if skip.contains(&id) {
            tracing::warn!(model = %id, "stored model not served: --model already has that id");
            continue;
        }
        let loaded = match path.join(CLOD).is_file() {
            true => load_continuous(&id, &path, options),
            false => Model::discrete_dir(&id, &path, options).map_err(|e| e.to_string()),
        };
        match loaded {
            Ok(model) => models.push(model),
            Err(e) => tracing::warn!(model = %id, "stored model not loaded: {e}"),
        }
    }
    Ok(models)
}

/// `/author` and the upload endpoint.
pub(crate) fn author_router(library: Arc<Library>) -> Router {
    // The origin check and the admission run before the body is read: a refused upload is not
    // buffered, and one beyond [`UPLOADS_AT_ONCE`] waits unread (its bytes stay in the kernel's
    // socket buffers, then on the author's side).
    let admit = || axum::middleware::from_fn_with_state(library.clone(), admit_upload);
    Router::new()
        .route("/author", get(author_page))
        .route("/author/models", post(upload).layer(DefaultBodyLimit::max(MAX_UPLOAD)).layer(admit()))
        .route("/author/continuous", post(upload_continuous).layer(DefaultBodyLimit::max(MAX_UPLOAD)).layer(admit()))
        .with_state(library)
}

/// An upload refused: the status and a message for the author.
struct Refusal(StatusCode, String);

impl IntoResponse for Refusal {
    fn into_response(self) -> Response {
        (self.0, [(header::CONTENT_TYPE, "application/json")], serde_json::json!({ "error": self.1 }).to_string())
            .into_response()
    }
}

fn bad(message: impl Into<String>) -> Refusal {
    Refusal(StatusCode::BAD_REQUEST, message.into())
}

/// One uploaded LOD file.
struct Upload {
    name: String,
    bandwidth: Option<u64>,
    bytes: Vec<u8>,
}

/// An uploaded X3D document is served as it came, outside its geometry, and the viewer pages
/// load it into their own DOM through X3DOM, which runs `on…` attributes as script and builds
/// elements of other namespaces (an XHTML `<img onerror=…>`) as HTML: anything that could run
/// script on this server's origin for whoever opens the model is refused. Checked: `Script`
/// nodes, `on…` attributes (not X3D's own `on` field), namespace declarations other than X3D's
/// and XML Schema's on the root (a default XHTML namespace there would make every element
/// HTML), prefixed names, `srcdoc`, `javascript:`-style URLs (after entity decoding), and DOCTYPEs with an
/// internal subset (entities could spell any of these).
fn refuse_active_x3d(name: &str, bytes: &[u8]) -> Result<(), Refusal> {
    const X3D_NAMESPACE: &str = "http://www.web3d.org/specifications/x3d-namespace";
    const XML_SCHEMA_INSTANCE: &str = "http://www.w3.org/2001/XMLSchema-instance";
    use quick_xml::events::Event;
    if !name.to_ascii_lowercase().ends_with(".x3d") {
        return Ok(());
    }
    let refuse = |what: String| bad(format!("{name}: {what}; X3D uploads may not carry script or markup that runs it"));
    // Not UTF-8 or not XML is the loader's to report, in its own words.
    let Ok(text) = std::str::from_utf8(bytes) else { return Ok(()) };
    let mut reader = quick_xml::Reader::from_str(text);
    let mut root_seen = false;
    loop {
        let element = match reader.read_event() {
            Err(_) | Ok(Event::Eof) => return Ok(()),
            Ok(Event::DocType(doctype)) => {
                if doctype.as_ref().contains('[') {
                    return Err(refuse("a DOCTYPE with an internal subset".into()));
                }
                continue;
            }
            Ok(Event::Start(e) | Event::Empty(e)) => e,
            Ok(_) => continue,
        };
        let element_name = element.name().as_ref().to_owned();
        if element_name.contains(':') {
            return Err(refuse(format!("element <{element_name}> has a namespace prefix")));
        }
        if element_name.eq_ignore_ascii_case("script") {
            return Err(refuse("a Script node".into()));
        }
        let is_root = !root_seen;
        root_seen = true;
        for attr in element.attributes().with_checks(false) {
            let Ok(attr) = attr else { return Err(refuse(format!("a malformed attribute in <{element_name}>"))) };
            let key = attr.key.as_ref().to_ascii_lowercase();
            if key.len() > 2 && key.starts_with("on") {
                return Err(refuse(format!("an event handler attribute {key:?} in <{element_name}>")));
            }
            let Ok(value) = attr.normalized_value(quick_xml::XmlVersion::Implicit1_0) else {
                return Err(refuse(format!("an attribute of <{element_name}> with an unknown entity")));
            };
            // The root may name X3D's own namespace and XML Schema's (Blender writes
            // `xmlns:xsd`); any other would put the elements it covers in XHTML's, SVG's or
            // MathML's, where `<iframe srcdoc>` or `<a href>` are live.
            if key == "xmlns" || key.starts_with("xmlns:") {
                let allowed = match key.as_str() {
                    "xmlns" => value.trim() == X3D_NAMESPACE,
                    _ => value.trim() == XML_SCHEMA_INSTANCE,
                };
                if !is_root || !allowed {
                    return Err(refuse(format!("a namespace declaration {key}={value:?} in <{element_name}>")));
                }
            }
            if key == "srcdoc" {
                return Err(refuse(format!("a srcdoc attribute in <{element_name}>")));
            }
            let squeezed: String = value
                .chars()
                .filter(|c| !c.is_whitespace() && !c.is_control())
                .collect::<String>()
                .to_ascii_lowercase();
            for scheme in ["javascript:", "vbscript:", "ecmascript:", "data:text/html", "data:image/svg"] {
                if squeezed.contains(scheme) {
                    return Err(refuse(format!("a {scheme} URL in <{element_name}>")));
                }
            }
        }
    }
}

/// `201 Created` with where the stored model's pages are, or the refusal.
fn created(stored: Result<String, Refusal>) -> Response {
    match stored {
        Ok(id) => (
            StatusCode::CREATED,
            [(header::CONTENT_TYPE, "application/json")],
            serde_json::json!({
                "id": id,
                "manifest": format!("/models/{id}/manifest.mpd"),
                "directions": format!("/models/{id}/directions"),
                "viewer": format!("/models/{id}/viewer"),
            })
            .to_string(),
        )
            .into_response(),
        Err(refusal) => refusal.into_response(),
    }
}

/// The upload's JSON and its model id, checked.
fn request_and_id(body: &[u8]) -> Result<(serde_json::Value, String), Refusal> {
    let request: serde_json::Value = serde_json::from_slice(body).map_err(|e| bad(format!("not JSON: {e}")))?;
    let id = request["id"].as_str().unwrap_or_default().to_owned();
    if !valid_id(&id) {
        return Err(bad("the model id must be 1 to 64 letters, digits, '-', '_' or '.', not starting with '.'"));
    }
    Ok((request, id))
}

/// A title goes into HTML, X3D, the MPD and `lods.toml`: control characters (which XML forbids
/// and TOML must escape) are refused, and so is a title longer than 200 characters.
fn check_title(title: &str) -> Result<(), Refusal> {
    if title.chars().any(char::is_control) || title.chars().count() > 200 {
        return Err(bad("the title must be at most 200 characters, none of them control characters"));
    }
    Ok(())
}

/// An uploaded file's name without any directory part, and its extension (lower-case), if it
/// names a mesh format the server reads.
fn mesh_name(given: &str) -> Result<(String, String), Refusal> {
    let name = given.rsplit(['/', '\\']).next().unwrap_or_default().to_owned();
    let ext = name.rsplit_once('.').map(|(_, e)| e.to_ascii_lowercase()).unwrap_or_default();
    if !["x3d", "obj", "ply"].contains(&ext.as_str()) || name.starts_with('.') || name.len() > 128 {
        return Err(bad(format!("{name:?}: expected an .x3d, .obj or .ply file")));
    }
    // The name becomes a LOD id, a URL path segment and a BaseURL in the MPD: letters, digits
    // and `._-` need no escaping in any of them.
    if !name.bytes().all(|b| b.is_ascii_alphanumeric() || b"._-".contains(&b)) {
        return Err(bad(format!("{name:?}: file names may hold letters, digits, '.', '_' and '-' only")));
    }
    Ok((name, ext))
}

/// The bytes of an uploaded file's base64 `data`.
fn base64_data(name: &str, data: &str) -> Result<Vec<u8>, Refusal> {
    use base64::Engine;
    base64::engine::general_purpose::STANDARD.decode(data).map_err(|e| bad(format!("{name}: data is not base64: {e}")))
}

/// Refuses what a page of another site could send. A cross-origin `fetch` or form may POST
/// `text/plain` or form data without asking (no CORS preflight), and the server answers no
/// preflight, so requiring `application/json` keeps other sites' pages out; a browser's
/// `Origin`, when it names another host than the request's, is refused as well. (Tools such
/// as curl send no `Origin`.)
fn same_site_json(uri: &http::Uri, headers: &http::HeaderMap) -> Result<(), Refusal> {
    let json = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.split(';').next())
        .is_some_and(|media| media.trim().eq_ignore_ascii_case("application/json"));
    if !json {
        return Err(Refusal(
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "send the upload as Content-Type: application/json".into(),
        ));
    }
    if let Some(origin) = headers.get(header::ORIGIN) {
        // HTTP/2 names the host in the URI's authority, HTTP/1.1 in Host.
        let host = uri
            .authority()
            .map(|a| a.as_str())
            .or_else(|| headers.get(header::HOST).and_then(|h| h.to_str().ok()))
            .unwrap_or_default();
        let from = origin.to_str().ok().and_then(|o| o.split_once("://")).map(|(_, authority)| authority);
        if !from.is_some_and(|authority| !host.is_empty() && authority.eq_ignore_ascii_case(host)) {
            return Err(Refusal(StatusCode::FORBIDDEN, "uploads are taken from this server's own pages only".into()));
        }
    }
    Ok(())
}

/// In front of both upload routes: [`same_site_json`], then a turn among the
/// [`UPLOADS_AT_ONCE`] uploads held in memory, kept until the upload is answered.
async fn admit_upload(
    State(library): State<Arc<Library>>,
    request: axum::extract::Request,
    next: axum::middleware::Next,
) -> Response {
    if let Err(refusal) = same_site_json(request.uri(), request.headers()) {
        return refusal.into_response();
    }
    // The semaphore is never closed, so acquiring only waits.
    let Ok(_turn) = library.admitted.acquire().await else {
        return Refusal(StatusCode::SERVICE_UNAVAILABLE, "the server is shutting down".into()).into_response();
    };
    next.run(request).await
}

/// `POST /author/models` with `{"id", "title"?, "lods": [{"name", "bandwidth"?, "data": base64}]}`.
async fn upload(State(library): State<Arc<Library>>, body: Bytes) -> Response {
    created(store(&library, &body).await)
}

async fn store(library: &Arc<Library>, body: &[u8]) -> Result<String, Refusal> {
    let (request, id) = request_and_id(body)?;
    let _building = library.building.lock().await;
    if library.catalog.contains(&id) {
        return Err(Refusal(StatusCode::CONFLICT, format!("a model {id:?} exists already")));
    }
    library.room_for_another()?;
    let title = request["title"].as_str().filter(|t| !t.trim().is_empty()).unwrap_or(&id).trim().to_owned();
    check_title(&title)?;
    let lods = request["lods"].as_array().ok_or_else(|| bad("no LOD files"))?;
    if lods.is_empty() {
        return Err(bad("no LOD files"));
    }
    if lods.len() > MAX_FILES {
        return Err(bad(format!("{} files: at most {MAX_FILES}", lods.len())));
    }
    let mut uploads = Vec::with_capacity(lods.len());
    for lod in lods {
        let (name, _) = mesh_name(lod["name"].as_str().unwrap_or_default())?;
        if uploads.iter().any(|u: &Upload| u.name == name) {
            return Err(bad(format!("{name:?} is given twice")));
        }
        // The stem is the LOD's id: `a.obj` and `a.x3d` would be one LOD, the other dropped.
        let stem = |n: &str| n.rsplit_once('.').map_or(n, |(s, _)| s).to_owned();
        if let Some(other) = uploads.iter().find(|u| stem(&u.name) == stem(&name)) {
            return Err(bad(format!("{:?} and {name:?} would be one LOD: give them different names", other.name)));
        }
        let bandwidth = match &lod["bandwidth"] {
            serde_json::Value::Null => None,
            v => Some(
                v.as_u64()
                    .filter(|b| *b > 0)
                    .ok_or_else(|| bad(format!("{name}: bandwidth must be a positive integer (bits per second)")))?,
            ),
        };
        let data = lod["data"].as_str().ok_or_else(|| bad(format!("{name}: no data")))?;
        let bytes = base64_data(&name, data)?;
        refuse_active_x3d(&name, &bytes)?;
        if bytes.is_empty() {
            return Err(bad(format!("{name} is empty")));
        }
        uploads.push(Upload { name, bandwidth, bytes });
    }
    let mut bandwidths: Vec<u64> = uploads.iter().filter_map(|u| u.bandwidth).collect();
    bandwidths.sort_unstable();
    if bandwidths.windows(2).any(|w| w[0] == w[1]) {
        return Err(bad("two LODs have the same bandwidth"));
    }
    let dir = library.dir.clone();
    let options = library.options.clone();
    let model = tokio::task::spawn_blocking(move || build(&dir, &id, &title, &uploads, &options))
        .await
        .map_err(|e| Refusal(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()))??;
    let id = model.id().to_owned();
    library.publish(model).await;
    tracing::info!(model = %id, "authored model stored");
    Ok(id)
}

/// Writes the upload to a fresh directory, loads it as a model (which checks and aligns it),
/// writes the MPD, and renames the directory into place; on any failure it is removed.
fn build(dir: &FsPath, id: &str, title: &str, uploads: &[Upload], options: &LoadOptions) -> Result<Model, Refusal> {
    let nonce = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos());
    let incoming = dir.join(format!(".incoming-{id}-{nonce}"));
    let result = build_in(&incoming, id, title, uploads, options).and_then(|model| {
        let models = dir.join("models");
        std::fs::create_dir_all(&models).map_err(|e| Refusal(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()))?;
        let target = models.join(id);
        if target.exists() {
            return Err(Refusal(StatusCode::CONFLICT, format!("a model {id:?} exists already")));
        }
        std::fs::rename(&incoming, &target).map_err(|e| Refusal(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()))?;
        Ok(model)
    });
    discard_on_failure(result, &incoming)
}

/// Removes the half-built `incoming` directory when building failed.
fn discard_on_failure(result: Result<Model, Refusal>, incoming: &FsPath) -> Result<Model, Refusal> {
    if result.is_err() {
        let _ = std::fs::remove_dir_all(incoming);
    }
    result
}

fn build_in(dir: &FsPath, id: &str, title: &str, uploads: &[Upload], options: &LoadOptions) -> Result<Model, Refusal> {
    let internal = |e: std::io::Error| Refusal(StatusCode::INTERNAL_SERVER_ERROR, e.to_string());
    std::fs::create_dir_all(dir).map_err(internal)?;
    let mut toml = format!("title = {}\n", toml_string(title));
    for upload in uploads {
        std::fs::write(dir.join(&upload.name), &upload.bytes).map_err(internal)?;
        toml.push_str(&format!("\n[[lod]]\nfile = {}\n", toml_string(&upload.name)));
        if let Some(b) = upload.bandwidth {
            toml.push_str(&format!("bandwidth = {b}\n"));
        }
    }
    std::fs::write(dir.join("lods.toml"), toml).map_err(internal)?;
    // The author knows the files by name, not where the server keeps them.
    let model = Model::discrete_dir(id, dir, options)
        .map_err(|e| bad(e.to_string().replace(&format!("{}{}", dir.display(), std::path::MAIN_SEPARATOR), "")))?;
    let mpd = model.manifest(|lod| format!("lod/{}", lod.id)).to_xml();
    std::fs::write(dir.join("manifest.mpd"), mpd).map_err(internal)?;
    Ok(model)
}

fn toml_string(text: &str) -> String {
    serde_json::Value::String(text.to_owned()).to_string()
}

async fn author_page() -> Response {
    (
        [(header::CONTENT_TYPE, "text/html; charset=utf-8"), (header::CACHE_CONTROL, "no-cache")],
        include_str!("../../web/player/author.html"),
    )
        .into_response()
}

/// A continuous model's file: its title, mesh file and ratios.
const CLOD: &str = "clod.json";

fn load_continuous(id: &str, dir: &FsPath, options: &LoadOptions) -> Result<Model, String> {
    let text = std::fs::read_to_string(dir.join(CLOD)).map_err(|e| format!("{CLOD}: {e}"))?;
    let spec: serde_json::Value = serde_json::from_str(&text).map_err(|e| format!("{CLOD}: {e}"))?;
    let file = spec["file"].as_str().ok_or(format!("{CLOD}: no file"))?;
    let title = spec["title"].as_str().unwrap_or(id);
    let ratios: Vec<f64> =
        spec["ratios"].as_array().map(|r| r.iter().filter_map(|v| v.as_f64()).collect()).unwrap_or_default();
    continuous_model(id, title, &dir.join(file), &ratios, options).map_err(|e| e.to_string())
}

fn continuous_model(
    id: &str,
    title: &str,
    path: &FsPath,
    ratios: &[f64],
    options: &LoadOptions,
) -> Result<Model, tower_delta::lod::LodError> {
    let file = tower_delta::lod::import::read_mesh_file(path, &options.limits)?;
    let (meshes, document) = match file.document {
        Some(document) => (document.meshes()?, Some(document)),
        None => (vec![file.mesh], None),
    };
    Model::continuous(id, title, meshes, document, &LoadOptions { ratios: ratios.to_vec(), ..options.clone() })
}

/// `POST /author/continuous` with `{"id", "title"?, "name", "data": base64, "ratios": [R...]}`:
/// a continuous model cut at the ratios. An `id` that is an authored continuous model already
/// gets the new ratios (and, if given, the new mesh).
async fn upload_continuous(State(library): State<Arc<Library>>, body: Bytes) -> Response {
    created(store_continuous(&library, &body).await)
}

/// Checks the author's ratios: each in [0.001, 1], at most [`super::MAX_RATIOS`], at least
/// one, none twice to the thousandth (the precision LODs are named with: 0.3 is `lod030`,
/// 0.3005 would be too). Sorted. Each ratio is a LOD kept, announced and prepared, so the
/// count is bounded.
fn check_ratios(value: &serde_json::Value) -> Result<Vec<f64>, Refusal> {
    let list = value.as_array().ok_or_else(|| bad("no ranges: add at least one ratio"))?;
    if list.len() > super::MAX_RATIOS {
        return Err(bad(format!("{} ranges: at most {}", list.len(), super::MAX_RATIOS)));
    }
    let mut ratios = Vec::with_capacity(list.len());
    for v in list {
        let r = v.as_f64().filter(|r| super::valid_ratio(*r));
        ratios.push(r.ok_or_else(|| bad(format!("{v} is not a ratio of faces in [0.001, 1]")))?);
    }
    if ratios.is_empty() {
        return Err(bad("no ranges: add at least one ratio"));
    }
    ratios.sort_by(f64::total_cmp);
    let permille = |r: f64| (r * 1000.0).round() as u32;
    if let Some(w) = ratios.windows(2).find(|w| permille(w[0]) == permille(w[1])) {
        return Err(bad(format!("the ranges {} and {} are the same to the thousandth", w[0], w[1])));
    }
    Ok(ratios)
}

async fn store_continuous(library: &Arc<Library>, body: &[u8]) -> Result<String, Refusal> {
    let (request, id) = request_and_id(body)?;
    if library.taken.contains(&id) {
        return Err(Refusal(StatusCode::CONFLICT, format!("a model {id:?} exists already")));
    }
    let _building = library.building.lock().await;
    // What is on disk decides, not only the catalog: a stored model that failed to load at
    // start-up is still the author's files, and only a continuous model's are replaced.
    let dir = library.dir.join("models").join(&id);
    let updating = dir.join(CLOD).is_file();
    if (library.catalog.contains(&id) || dir.exists()) && !updating {
        return Err(Refusal(StatusCode::CONFLICT, format!("a model {id:?} exists already and is not continuous")));
    }
    if !updating {
        library.room_for_another()?;
    }
    let ratios = check_ratios(&request["ratios"])?;
    let title = request["title"].as_str().filter(|t| !t.trim().is_empty()).map(|t| t.trim().to_owned());
    if let Some(title) = &title {
        check_title(title)?;
    }
    let mesh = match request["data"].as_str() {
        Some(data) => {
            let (name, ext) = mesh_name(request["name"].as_str().unwrap_or_default())?;
            let bytes = base64_data(&name, data)?;
            refuse_active_x3d(&name, &bytes)?;
            Some((format!("mesh.{ext}"), bytes))
        }
        None if updating => None,
        None => return Err(bad("no mesh: upload one, or pick a model of the server")),
    };
    let dir = library.dir.clone();
    let count = ratios.len();
    let options = library.options.clone();
    let model = tokio::task::spawn_blocking(move || build_continuous(&dir, &id, title, mesh, &ratios, &options))
        .await
        .map_err(|e| Refusal(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()))??;
    let id = model.id().to_owned();
    library.publish(model).await;
    tracing::info!(model = %id, ratios = count, "authored continuous model stored");
    Ok(id)
}

/// Builds the continuous model in a fresh directory (copying the stored mesh when only the
/// ratios change), then swaps it into place.
fn build_continuous(
    dir: &FsPath,
    id: &str,
    title: Option<String>,
    mesh: Option<(String, Vec<u8>)>,
    ratios: &[f64],
    options: &LoadOptions,
) -> Result<Model, Refusal> {
    let internal = |e: std::io::Error| Refusal(StatusCode::INTERNAL_SERVER_ERROR, e.to_string());
    let nonce = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos());
    let incoming = dir.join(format!(".incoming-{id}-{nonce}"));
    let target = dir.join("models").join(id);
    let result = (|| {
        std::fs::create_dir_all(&incoming).map_err(internal)?;
        let old: Option<serde_json::Value> =
            std::fs::read_to_string(target.join(CLOD)).ok().and_then(|t| serde_json::from_str(&t).ok());
        let (file, bytes) = match mesh {
            Some(mesh) => mesh,
            None => {
                let file = old.as_ref().and_then(|o| o["file"].as_str()).unwrap_or_default().to_owned();
                let bytes = std::fs::read(target.join(&file)).map_err(internal)?;
                (file, bytes)
            }
        };
        let title = title
            .or_else(|| old.as_ref().and_then(|o| o["title"].as_str().map(str::to_owned)))
            .unwrap_or(id.to_owned());
        std::fs::write(incoming.join(&file), &bytes).map_err(internal)?;
        let model = continuous_model(id, &title, &incoming.join(&file), ratios, options).map_err(|e| {
            bad(e.to_string().replace(&format!("{}{}", incoming.display(), std::path::MAIN_SEPARATOR), ""))
        })?;
        let spec = serde_json::json!({ "title": title, "file": file, "ratios": ratios });
        std::fs::write(incoming.join(CLOD), spec.to_string()).map_err(internal)?;
        let mpd = model.manifest(|lod| format!("lod/{}", lod.id)).to_xml();
        std::fs::write(incoming.join("manifest.mpd"), mpd).map_err(internal)?;
        std::fs::create_dir_all(dir.join("models")).map_err(internal)?;
        if target.exists() {
            // Replacing the ratios of a model: the old directory goes aside first, so the name
            // never points at a half-written one.
            let aside = dir.join(format!(".replaced-{id}-{nonce}"));
            std::fs::rename(&target, &aside).map_err(internal)?;
            if let Err(e) = std::fs::rename(&incoming, &target) {
                let _ = std::fs::rename(&aside, &target);
                return Err(internal(e));
            }
            let _ = std::fs::remove_dir_all(&aside);
        } else {
            std::fs::rename(&incoming, &target).map_err(internal)?;
        }
        Ok(model)
    })();
    discard_on_failure(result, &incoming)
}
