//! The authoring side of `serve`: an author uploads the discrete LOD files of a model with their
//! bandwidths at `/author`; the server checks and aligns them, stores the model in its data
//! directory (`--data DIR`), writes the MPD there, serves the model at once under the usual
//! `/models/{id}/…` URLs (through its own delta and dictionary layers), and shows the directions
//! page, `/models/{id}/directions`, with the snippet that adds the model to a scene.
//!
//! A model is stored as `DIR/models/{id}/` holding the uploaded files, `lods.toml` (title,
//! bandwidths) and `manifest.mpd`, so it is loaded again at the next start. An upload is built
//! in `DIR/.incoming-…` and renamed into place only once it loaded, so a failure leaves nothing.

use std::collections::BTreeMap;
use std::path::{Path as FsPath, PathBuf};
use std::sync::{Arc, RwLock};
use std::time::{SystemTime, UNIX_EPOCH};

use axum::Router;
use axum::body::{Body, Bytes};
use axum::extract::{DefaultBodyLimit, Path, State};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use http::{HeaderValue, StatusCode, header};
use tower_delta::delta::DeltaLayer;
use tower_delta::dictionary::{DictionaryLayer, SecureContext, UseAsDictionary};
use tower_delta::lod::model::{LoadOptions, Model};
use tower_delta::store::{MemoryDeltaCache, MemoryStore, ResourceKey, StrongTag};

/// Largest upload (all files of one model, base64 in JSON), in bytes.
const MAX_UPLOAD: usize = 64 << 20;
/// Most LOD files in one model.
const MAX_FILES: usize = 32;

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

/// A stored model, ready to serve.
pub(crate) struct Authored {
    model: Model,
    lods: Vec<(String, Bytes, HeaderValue)>,
    scene: Bytes,
    mpd: String,
}

impl Authored {
    fn new(model: Model) -> Authored {
        let lods = model
            .lods()
            .iter()
            .map(|l| {
                let body = Bytes::from(l.x3d.as_bytes().to_vec());
                let etag = HeaderValue::from_str(&StrongTag::of(&body).header_value())
                    .unwrap_or(HeaderValue::from_static("\"\""));
                (l.id.clone(), body, etag)
            })
            .collect();
        let mpd = model.manifest(|lod| format!("lod/{}", lod.id)).to_xml();
        let scene = Bytes::from(scene(&model));
        Authored { model, lods, scene, mpd }
    }

    /// The title and the lowest representation, as the viewer wants them.
    pub(crate) fn summary(&self) -> (String, String) {
        (self.model.title().to_owned(), self.lods.first().map(|l| l.0.clone()).unwrap_or_default())
    }
}

/// Told of every model the library loads or stores (the viewer pages list it).
pub(crate) type OnNew = Box<dyn Fn(&str, &Authored) + Send + Sync>;

/// The authored models and where they live.
pub(crate) struct Library {
    dir: PathBuf,
    models: RwLock<BTreeMap<String, Arc<Authored>>>,
    /// Ids `serve` already has from `--model` (or its generated models).
    taken: Vec<String>,
    /// What the viewer pages know: a new model is registered there too.
    on_new: OnNew,
}

impl Library {
    /// Opens (creating) `dir` and loads every model stored there; ids in `taken` are skipped.
    pub(crate) fn open(dir: PathBuf, taken: Vec<String>, on_new: OnNew) -> Result<Library, String> {
        let models_dir = dir.join("models");
        let mut models = BTreeMap::new();
        // Created by the first upload, not here: a server nobody authors on writes nothing.
        let entries = match std::fs::read_dir(&models_dir) {
            Ok(entries) => entries.collect::<Vec<_>>(),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Vec::new(),
            Err(e) => return Err(format!("--data {}: {e}", models_dir.display())),
        };
        for entry in entries {
            let Ok(entry) = entry else { continue };
            let id = entry.file_name().to_string_lossy().into_owned();
            let path = entry.path();
            if !(path.join("lods.toml").is_file() || path.join(CLOD).is_file()) || !valid_id(&id) {
                continue;
            }
            if taken.contains(&id) {
                tracing::warn!(model = %id, "stored model not served: --model already has that id");
                continue;
            }
            let loaded = match path.join(CLOD).is_file() {
                true => load_continuous(&id, &path),
                false => Model::discrete_dir(&id, &path, &LoadOptions::default()).map_err(|e| e.to_string()),
            };
            match loaded {
                Ok(model) => {
                    let authored = Authored::new(model);
                    on_new(&id, &authored);
                    models.insert(id, Arc::new(authored));
                }
                Err(e) => tracing::warn!(model = %id, "stored model not loaded: {e}"),
            }
        }
        tracing::info!(models = models.len(), dir = %dir.display(), "authored models loaded");
        Ok(Library { dir, models: RwLock::new(models), taken, on_new })
    }

    fn get(&self, id: &str) -> Option<Arc<Authored>> {
        self.models.read().ok()?.get(id).cloned()
    }

    /// Whether `path` is a LOD, the MPD or the scene of an authored model (its viewer and
    /// directions pages are the player's, as for every model).
    pub(crate) fn serves(&self, path: &str) -> bool {
        let Some((id, tail)) = path.strip_prefix("/models/").and_then(|r| r.split_once('/')) else { return false };
        let ours = tail == "lod" || tail.starts_with("lod/") || tail == "manifest.mpd" || tail == "scene.x3d";
        ours && self.models.read().is_ok_and(|m| m.contains_key(id))
    }
}

fn valid_id(id: &str) -> bool {
    !id.is_empty()
        && id.len() <= 64
        && !id.starts_with('.')
        && id.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_' || b == b'.')
}

/// The routes that serve authored models: LODs, MPD and scene, behind their own delta and
/// dictionary layers (the same policy as `serve`'s: the model is the delta scope, every LOD a
/// dictionary for the others).
pub(crate) fn models_router(library: Arc<Library>, secure: Option<SecureContext>) -> Router {
    let scope = |parts: &http::request::Parts| {
        let path = parts.uri.path();
        let id = path.strip_prefix("/models/").and_then(|r| r.split_once('/')).map_or("", |(id, _)| id);
        ResourceKey::new(format!("/models/{id}/lod"))
    };
    let delta = DeltaLayer::new()
        .with_store(
            MemoryStore::builder().max_bytes(256 << 20).max_instances_per_resource(64).no_time_to_live().build(),
        )
        .with_delta_cache(MemoryDeltaCache::new(64 << 20))
        .trust_inner_etag(true)
        .max_body(MAX_UPLOAD as u64)
        .scope(scope);
    let router = Router::new()
        .route("/models/{id}/lod/{representation}", get(lod))
        .route("/models/{id}/lod", get(cut))
        .route("/models/{id}/manifest.mpd", get(manifest))
        .route("/models/{id}/scene.x3d", get(scene_file))
        .with_state(library)
        .layer(delta);
    match secure {
        Some(secure) => router.layer(
            DictionaryLayer::new()
                .secure_context(secure)
                .max_body(MAX_UPLOAD as u64)
                .max_dictionary(MAX_UPLOAD as u64)
                .use_as_dictionary(|parts: &http::request::Parts| {
                    let path = parts.uri.path();
                    let rest = path.strip_prefix("/models/")?;
                    let (id, tail) = rest.split_once('/')?;
                    (tail == "lod" || tail.starts_with("lod/"))
                        .then(|| UseAsDictionary::new(format!("/models/{id}/lod/*")))
                }),
        ),
        None => router,
    }
}

/// `/author` and the upload endpoint.
pub(crate) fn author_router(library: Arc<Library>) -> Router {
    Router::new()
        .route("/author", get(author_page))
        .route("/author/models", post(upload).layer(DefaultBodyLimit::max(MAX_UPLOAD)))
        .route("/author/continuous", post(upload_continuous).layer(DefaultBodyLimit::max(MAX_UPLOAD)))
        .with_state(library)
}

fn x3d(body: Bytes, etag: Option<HeaderValue>) -> Response {
    let mut response = Response::new(Body::from(body));
    let headers = response.headers_mut();
    headers.insert(header::CONTENT_TYPE, HeaderValue::from_static("model/x3d+xml"));
    headers.insert(header::CACHE_CONTROL, HeaderValue::from_static("public, max-age=60"));
    if let Some(etag) = etag {
        headers.insert(header::ETAG, etag);
    }
    response
}

fn not_found() -> Response {
    (StatusCode::NOT_FOUND, "not found\n").into_response()
}

async fn lod(State(library): State<Arc<Library>>, Path((id, rep)): Path<(String, String)>) -> Response {
    let Some(model) = library.get(&id) else { return not_found() };
    match model.lods.iter().find(|l| l.0 == rep) {
        Some((_, body, etag)) => x3d(body.clone(), Some(etag.clone())),
        None => not_found(),
    }
}

async fn manifest(State(library): State<Arc<Library>>, Path(id): Path<String>) -> Response {
    let Some(model) = library.get(&id) else { return not_found() };
    ([(header::CONTENT_TYPE, "application/dash+xml"), (header::CACHE_CONTROL, "no-cache")], model.mpd.clone())
        .into_response()
}

async fn scene_file(State(library): State<Arc<Library>>, Path(id): Path<String>) -> Response {
    let Some(model) = library.get(&id) else { return not_found() };
    x3d(model.scene.clone(), None)
}

/// A scene that Inlines the lowest LOD with a viewpoint framing it (as `serve`'s stub does).
fn scene(model: &Model) -> String {
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for mesh in model.lods().first().map(|l| l.meshes.as_slice()).unwrap_or_default() {
        for p in mesh.positions() {
            for axis in 0..3 {
                lo[axis] = lo[axis].min(p[axis]);
                hi[axis] = hi[axis].max(p[axis]);
            }
        }
    }
    let (centre, radius) = if lo[0].is_finite() {
        let c = [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0, (lo[2] + hi[2]) / 2.0];
        let r = ((hi[0] - lo[0]).powi(2) + (hi[1] - lo[1]).powi(2) + (hi[2] - lo[2]).powi(2)).sqrt() / 2.0;
        (c, r.max(1e-6))
    } else {
        ([0.0; 3], 1.0)
    };
    let lowest = model.lods().first().map(|l| escape(&l.id)).unwrap_or_default();
    format!(
        r#"<?xml version="1.0" encoding="UTF-8"?>
<X3D profile="Immersive" version="3.3">
	<Scene>
		<NavigationInfo type='"EXAMINE" "ANY"' />
		<Viewpoint description="{title}" position="{x:.6} {y:.6} {z:.6}" centerOfRotation="{x:.6} {y:.6} {cz:.6}" />
		<Inline DEF="{id}" url='"lod/{lowest}"' />
	</Scene>
</X3D>
"#,
        title = escape(model.title()),
        id = escape(model.id()),
        x = centre[0],
        y = centre[1],
        z = centre[2] + radius * 2.5,
        cz = centre[2],
    )
}

fn escape(text: &str) -> String {
    text.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;").replace('\'', "&#39;")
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

/// `POST /author/models` with `{"id", "title"?, "lods": [{"name", "bandwidth"?, "data": base64}]}`.
async fn upload(State(library): State<Arc<Library>>, body: Bytes) -> Response {
    match store(&library, &body).await {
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

async fn store(library: &Arc<Library>, body: &[u8]) -> Result<String, Refusal> {
    use base64::Engine;
    let request: serde_json::Value = serde_json::from_slice(body).map_err(|e| bad(format!("not JSON: {e}")))?;
    let id = request["id"].as_str().unwrap_or_default().to_owned();
    if !valid_id(&id) {
        return Err(bad("the model id must be 1 to 64 letters, digits, '-', '_' or '.', not starting with '.'"));
    }
    if library.taken.contains(&id) || library.get(&id).is_some() {
        return Err(Refusal(StatusCode::CONFLICT, format!("a model {id:?} exists already")));
    }
    let title = request["title"].as_str().filter(|t| !t.trim().is_empty()).unwrap_or(&id).trim().to_owned();
    let lods = request["lods"].as_array().ok_or_else(|| bad("no LOD files"))?;
    if lods.is_empty() {
        return Err(bad("no LOD files"));
    }
    if lods.len() > MAX_FILES {
        return Err(bad(format!("{} files: at most {MAX_FILES}", lods.len())));
    }
    let mut uploads = Vec::with_capacity(lods.len());
    for lod in lods {
        let name = lod["name"].as_str().unwrap_or_default();
        let name = name.rsplit(['/', '\\']).next().unwrap_or_default().to_owned();
        let ext = name.rsplit_once('.').map(|(_, e)| e.to_ascii_lowercase()).unwrap_or_default();
        if !["x3d", "obj", "ply"].contains(&ext.as_str()) || name.starts_with('.') || name.len() > 128 {
            return Err(bad(format!("{name:?}: expected an .x3d, .obj or .ply file")));
        }
        if uploads.iter().any(|u: &Upload| u.name == name) {
            return Err(bad(format!("{name:?} is given twice")));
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
        let bytes = base64::engine::general_purpose::STANDARD
            .decode(data)
            .map_err(|e| bad(format!("{name}: data is not base64: {e}")))?;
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
    let library = library.clone();
    tokio::task::spawn_blocking(move || build(&library, &id, &title, &uploads).map(|()| id))
        .await
        .map_err(|e| Refusal(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()))?
}

/// Writes the upload to a fresh directory, loads it as a model (which checks and aligns it),
/// writes the MPD, and renames the directory into place; on any failure it is removed.
fn build(library: &Library, id: &str, title: &str, uploads: &[Upload]) -> Result<(), Refusal> {
    let nonce = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos());
    let incoming = library.dir.join(format!(".incoming-{id}-{nonce}"));
    let result = build_in(&incoming, id, title, uploads).and_then(|model| {
        let models = library.dir.join("models");
        std::fs::create_dir_all(&models).map_err(|e| Refusal(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()))?;
        let target = models.join(id);
        if target.exists() {
            return Err(Refusal(StatusCode::CONFLICT, format!("a model {id:?} exists already")));
        }
        std::fs::rename(&incoming, &target).map_err(|e| Refusal(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()))?;
        Ok(model)
    });
    match result {
        Ok(model) => {
            let authored = Authored::new(model);
            (library.on_new)(id, &authored);
            if let Ok(mut models) = library.models.write() {
                models.insert(id.to_owned(), Arc::new(authored));
            }
            tracing::info!(model = %id, "authored model stored");
            Ok(())
        }
        Err(refusal) => {
            let _ = std::fs::remove_dir_all(&incoming);
            Err(refusal)
        }
    }
}

fn build_in(dir: &FsPath, id: &str, title: &str, uploads: &[Upload]) -> Result<Model, Refusal> {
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
    let model = Model::discrete_dir(id, dir, &LoadOptions::default())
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

fn load_continuous(id: &str, dir: &FsPath) -> Result<Model, String> {
    let text = std::fs::read_to_string(dir.join(CLOD)).map_err(|e| format!("{CLOD}: {e}"))?;
    let spec: serde_json::Value = serde_json::from_str(&text).map_err(|e| format!("{CLOD}: {e}"))?;
    let file = spec["file"].as_str().ok_or(format!("{CLOD}: no file"))?;
    let title = spec["title"].as_str().unwrap_or(id);
    let ratios: Vec<f64> =
        spec["ratios"].as_array().map(|r| r.iter().filter_map(|v| v.as_f64()).collect()).unwrap_or_default();
    continuous_model(id, title, &dir.join(file), &ratios).map_err(|e| e.to_string())
}

fn continuous_model(id: &str, title: &str, path: &FsPath, ratios: &[f64]) -> Result<Model, tower_delta::lod::LodError> {
    let file = tower_delta::lod::import::read_mesh_file(path, &Default::default())?;
    let (meshes, document) = match file.document {
        Some(document) => (document.meshes()?, Some(document)),
        None => (vec![file.mesh], None),
    };
    Model::continuous(id, title, meshes, document, &LoadOptions { ratios: ratios.to_vec(), ..LoadOptions::default() })
}

async fn cut(State(library): State<Arc<Library>>, Path(id): Path<String>, request: axum::extract::Request) -> Response {
    let Some(model) = library.get(&id) else { return not_found() };
    let faces = request.uri().query().and_then(|q| q.split('&').find_map(|kv| kv.strip_prefix("faces=")));
    let Some(ratio) = faces.and_then(|v| v.parse::<f64>().ok()).filter(|v| v.is_finite() && *v > 0.0 && *v <= 1.0)
    else {
        return (StatusCode::BAD_REQUEST, "expected ?faces=R with 0 < R <= 1\n").into_response();
    };
    let cut = tokio::task::spawn_blocking(move || model.model.at_ratio(ratio)).await.ok().flatten();
    match cut {
        Some(lod) => {
            let body = Bytes::from(lod.x3d.as_bytes().to_vec());
            let etag = HeaderValue::from_str(&StrongTag::of(&body).header_value()).ok();
            x3d(body, etag)
        }
        None => (StatusCode::NOT_FOUND, format!("{id} is a discrete model: pick a representation from its MPD\n"))
            .into_response(),
    }
}

/// `POST /author/continuous` with `{"id", "title"?, "name", "data": base64, "ratios": [R...]}`:
/// a continuous model cut at the ratios. An `id` that is an authored continuous model already
/// gets the new ratios (and, if given, the new mesh).
async fn upload_continuous(State(library): State<Arc<Library>>, body: Bytes) -> Response {
    match store_continuous(&library, &body).await {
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

/// Checks the author's ratios: each in (0, 1], none twice, at least one. Sorted.
fn check_ratios(value: &serde_json::Value) -> Result<Vec<f64>, Refusal> {
    let list = value.as_array().ok_or_else(|| bad("no ranges: add at least one ratio"))?;
    let mut ratios = Vec::with_capacity(list.len());
    for v in list {
        let r = v.as_f64().filter(|r| r.is_finite() && *r > 0.0 && *r <= 1.0);
        ratios.push(r.ok_or_else(|| bad(format!("{v} is not a ratio of faces in (0, 1]")))?);
    }
    if ratios.is_empty() {
        return Err(bad("no ranges: add at least one ratio"));
    }
    ratios.sort_by(f64::total_cmp);
    if let Some(w) = ratios.windows(2).find(|w| (w[1] - w[0]).abs() < 1e-6) {
        return Err(bad(format!("the range {} is given twice", w[0])));
    }
    Ok(ratios)
}

async fn store_continuous(library: &Arc<Library>, body: &[u8]) -> Result<String, Refusal> {
    use base64::Engine;
    let request: serde_json::Value = serde_json::from_slice(body).map_err(|e| bad(format!("not JSON: {e}")))?;
    let id = request["id"].as_str().unwrap_or_default().to_owned();
    if !valid_id(&id) {
        return Err(bad("the model id must be 1 to 64 letters, digits, '-', '_' or '.', not starting with '.'"));
    }
    if library.taken.contains(&id) {
        return Err(Refusal(StatusCode::CONFLICT, format!("a model {id:?} exists already")));
    }
    let existing = library.get(&id);
    let dir = library.dir.join("models").join(&id);
    let updating = existing.is_some() && dir.join(CLOD).is_file();
    if existing.is_some() && !updating {
        return Err(Refusal(StatusCode::CONFLICT, format!("a model {id:?} exists already and is discrete")));
    }
    let ratios = check_ratios(&request["ratios"])?;
    let title = request["title"].as_str().filter(|t| !t.trim().is_empty()).map(|t| t.trim().to_owned());
    let mesh = match request["data"].as_str() {
        Some(data) => {
            let name = request["name"].as_str().unwrap_or_default();
            let name = name.rsplit(['/', '\\']).next().unwrap_or_default().to_owned();
            let ext = name.rsplit_once('.').map(|(_, e)| e.to_ascii_lowercase()).unwrap_or_default();
            if !["x3d", "obj", "ply"].contains(&ext.as_str()) {
                return Err(bad(format!("{name:?}: expected an .x3d, .obj or .ply file")));
            }
            let bytes = base64::engine::general_purpose::STANDARD
                .decode(data)
                .map_err(|e| bad(format!("{name}: data is not base64: {e}")))?;
            Some((format!("mesh.{ext}"), bytes))
        }
        None if updating => None,
        None => return Err(bad("no mesh: upload one, or pick a model of the server")),
    };
    let library = library.clone();
    tokio::task::spawn_blocking(move || build_continuous(&library, &id, title, mesh, &ratios).map(|()| id))
        .await
        .map_err(|e| Refusal(StatusCode::INTERNAL_SERVER_ERROR, e.to_string()))?
}

/// Builds the continuous model in a fresh directory (copying the stored mesh when only the
/// ratios change), then swaps it into place.
fn build_continuous(
    library: &Library,
    id: &str,
    title: Option<String>,
    mesh: Option<(String, Vec<u8>)>,
    ratios: &[f64],
) -> Result<(), Refusal> {
    let internal = |e: std::io::Error| Refusal(StatusCode::INTERNAL_SERVER_ERROR, e.to_string());
    let nonce = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos());
    let incoming = library.dir.join(format!(".incoming-{id}-{nonce}"));
    let target = library.dir.join("models").join(id);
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
        let model = continuous_model(id, &title, &incoming.join(&file), ratios).map_err(|e| {
            bad(e.to_string().replace(&format!("{}{}", incoming.display(), std::path::MAIN_SEPARATOR), ""))
        })?;
        let spec = serde_json::json!({ "title": title, "file": file, "ratios": ratios });
        std::fs::write(incoming.join(CLOD), spec.to_string()).map_err(internal)?;
        let mpd = model.manifest(|lod| format!("lod/{}", lod.id)).to_xml();
        std::fs::write(incoming.join("manifest.mpd"), mpd).map_err(internal)?;
        std::fs::create_dir_all(library.dir.join("models")).map_err(internal)?;
        if target.exists() {
            // Replacing the ratios of a model: the old directory goes aside first, so the name
            // never points at a half-written one.
            let aside = library.dir.join(format!(".replaced-{id}-{nonce}"));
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
    match result {
        Ok(model) => {
            let authored = Authored::new(model);
            (library.on_new)(id, &authored);
            if let Ok(mut models) = library.models.write() {
                models.insert(id.to_owned(), Arc::new(authored));
            }
            tracing::info!(model = %id, ratios = ratios.len(), "authored continuous model stored");
            Ok(())
        }
        Err(refusal) => {
            let _ = std::fs::remove_dir_all(&incoming);
            Err(refusal)
        }
    }
}
