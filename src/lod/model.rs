//! A model as the server holds it: its levels of detail, ready to serve as X3D, and for a
//! continuous model the progressive mesh any further LOD is cut from.
//!
//! ```
//! use tower_delta::lod::model::{LoadOptions, Model};
//! use tower_delta::lod::generate;
//!
//! let mesh = generate::noisy_sphere(3, 7);
//! let model = Model::continuous("rock", "A rock", vec![mesh], None, &LoadOptions::default()).unwrap();
//! assert_eq!(model.lods().len(), 6);
//! let lod = model.at_ratio(0.37).unwrap();
//! assert!(lod.x3d.contains("IndexedFaceSet"));
//! ```

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use serde::Deserialize;

use super::import::{self, MeshFile, MeshFormat};
use super::mpd::{Manifest, Representation};
use super::number::NumberFormat;
use super::x3d::{self, Document, Limits};
use super::{LodError, Mesh, ProgressiveMesh, align};

/// The face ratios a continuous model is cut at unless told otherwise.
pub const DEFAULT_RATIOS: [f64; 6] = [0.3, 0.4, 0.6, 0.7, 0.9, 1.0];

/// How models are read and laid out.
///
/// ```
/// use tower_delta::lod::model::LoadOptions;
///
/// let options = LoadOptions::default();
/// assert!(options.align);
/// let custom = LoadOptions { ratios: vec![0.5, 1.0], align: false, ..LoadOptions::default() };
/// assert_eq!(custom.ratios.len(), 2);
/// ```
#[derive(Clone, Debug)]
pub struct LoadOptions {
    /// Caps on input files.
    pub limits: Limits,
    /// Align discrete LODs for small deltas (see [`align`]). Off, they are
    /// served as they were written.
    pub align: bool,
    /// The ratios of faces a continuous model's listed LODs are cut at.
    pub ratios: Vec<f64>,
    /// How many LODs cut on request (`?faces=`) a continuous model keeps, the most recently
    /// used ones.
    pub max_cached_cuts: usize,
    /// And how many bytes they may take in all (X3D text and meshes, estimated): a near-full
    /// cut of a large model is tens of megabytes.
    pub max_cached_cut_bytes: usize,
    /// Most bytes a continuous model's listed LODs may take together (X3D text and meshes,
    /// estimated as for cuts): they are held for the model's life, and thirty ratios near 1
    /// of a large mesh would be thirty near-full copies.
    pub max_listed_bytes: usize,
}

impl Default for LoadOptions {
    fn default() -> Self {
        LoadOptions {
            limits: Limits::default(),
            align: true,
            ratios: DEFAULT_RATIOS.to_vec(),
            max_cached_cuts: 32,
            max_cached_cut_bytes: 256 << 20,
            max_listed_bytes: 1 << 30,
        }
    }
}

/// Whether a model's LODs were made by hand or are cut from one progressive mesh.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ModelKind {
    /// Discrete LODs, one file each (DLOD).
    Discrete,
    /// Continuous LOD (CLOD): any ratio of faces on request.
    Continuous,
}

impl ModelKind {
    /// `"discrete"` or `"continuous"`.
    ///
    /// ```
    /// assert_eq!(tower_delta::lod::model::ModelKind::Discrete.as_str(), "discrete");
    /// ```
    pub fn as_str(self) -> &'static str {
        match self {
            ModelKind::Discrete => "discrete",
            ModelKind::Continuous => "continuous",
        }
    }
}

/// One level of detail, ready to serve.
#[derive(Clone, Debug)]
pub struct Lod {
    /// The representation id (`lod030`, ...), unique within the model.
    pub id: String,
    /// Faces (polygons) in this LOD.
    pub faces: usize,
    /// Vertices in this LOD.
    pub vertices: usize,
    /// The DASH bandwidth, bits per second.
    pub bandwidth: u64,
    /// The DASH quality ranking: 1 is the best (most faces).
    pub quality_ranking: u32,
    /// For a continuous LOD, the progressive mesh's geometric error estimate, in model units.
    pub error: Option<f64>,
    /// The X3D document.
    pub x3d: Arc<str>,
    /// The LOD's meshes (one per geometry node), as laid out.
    pub meshes: Vec<Mesh>,
    /// For a discrete LOD, the name of the file it was read from.
    pub file: Option<String>,
}

/// A model: an id, its LODs, and (for continuous models) what cuts new ones.
#[derive(Debug)]
pub struct Model {
    id: String,
    title: String,
    kind: ModelKind,
    lods: Vec<Arc<Lod>>,
    continuous: Option<Continuous>,
}

#[derive(Debug)]
struct Continuous {
    /// One per geometry node.
    nodes: Vec<Node>,
    /// The listed LODs' ids by their [`key`](Continuous::key).
    listed: Vec<(Vec<usize>, String)>,
    template: Template,
    format: NumberFormat,
    cuts: Mutex<Cuts>,
    max_cuts: usize,
    max_cut_bytes: usize,
}

/// A geometry node of a continuous model.
#[derive(Debug)]
enum Node {
    Progressive(ProgressiveMesh),
    /// A node without faces (an empty IndexedFaceSet beside real ones), which every LOD
    /// keeps as it was.
    Unchanged(Mesh),
}

impl Node {
    fn progressive(&self) -> Option<&ProgressiveMesh> {
        match self {
            Node::Progressive(p) => Some(p),
            Node::Unchanged(_) => None,
        }
    }
}

#[derive(Debug, Default)]
struct Cuts {
    /// By the vertex count each geometry node is cut at: what decides a cut's bytes.
    by_faces: HashMap<Vec<usize>, Arc<Lod>>,
    /// Their keys, least recently used first.
    order: Vec<Vec<usize>>,
    /// Estimated bytes of the cuts held.
    bytes: usize,
}

/// Memory a LOD holds, estimated: its text, 24 bytes per vertex and 16 per face.
fn weight(lod: &Lod) -> usize {
    lod.x3d.len() + lod.vertices * 24 + lod.faces * 16
}

#[derive(Debug)]
enum Template {
    Document(Box<Document>),
    Scene(String),
}

impl Template {
    fn write(&self, meshes: &[Mesh], format: NumberFormat) -> Result<String, LodError> {
        match self {
            Template::Document(doc) => doc.write_with(meshes, format),
            Template::Scene(name) => Ok(x3d::scene(&import::concatenate(meshes)?, name, format)),
        }
    }
}

/// `lods.toml`: optional per-LOD settings of a discrete model directory.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct LodsToml {
    title: Option<String>,
    #[serde(default)]
    lod: Vec<LodToml>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct LodToml {
    file: String,
    id: Option<String>,
    quality_ranking: Option<u32>,
    bandwidth: Option<u64>,
}

impl Model {
    /// Loads a model from `path`: a directory of discrete LOD files, or one mesh file (a
    /// continuous model cut at `options.ratios`).
    pub fn load(id: &str, path: &Path, options: &LoadOptions) -> Result<Model, LodError> {
        if path.is_dir() {
            Model::discrete_dir(id, path, options)
        } else {
            let file = import::read_mesh_file(path, &options.limits)?;
            let title = path.file_stem().and_then(|s| s.to_str()).unwrap_or(id).to_owned();
            let (meshes, template) = match file.document {
                Some(doc) => (doc.meshes()?, Some(doc)),
                None => (vec![file.mesh], None),
            };
            Model::build_continuous(id, &title, meshes, template, file.format, options).map_err(|e| e.in_file(path))
        }
    }

    /// A continuous model from meshes (one per geometry node of `document`, or one mesh that
    /// gets a new scene of its own when `document` is `None`).
    pub fn continuous(
        id: &str,
        title: &str,
        meshes: Vec<Mesh>,
        document: Option<Document>,
        options: &LoadOptions,
    ) -> Result<Model, LodError> {
        let format = match &document {
            Some(doc) => doc.number_format(),
            None => meshes.iter().fold(NumberFormat::Fixed(0), |f, m| f.union(NumberFormat::for_values(m.positions()))),
        };
        Model::build_continuous(id, title, meshes, document, format, options)
    }

    fn build_continuous(
        id: &str,
        title: &str,
        meshes: Vec<Mesh>,
        document: Option<Document>,
        format: NumberFormat,
        options: &LoadOptions,
    ) -> Result<Model, LodError> {
        // Listed LODs are named to the thousandth (`ratio_id`): ratios that share a name are
        // one LOD, and one too small to name is none.
        let mut ratios: Vec<f64> = options
            .ratios
            .iter()
            .filter(|r| r.is_finite() && **r > 0.0 && **r <= 1.0)
            .map(|r| (r * 1000.0).round() / 1000.0)
            .filter(|r| *r > 0.0)
            .collect();
        ratios.sort_by(f64::total_cmp);
        ratios.dedup();
        let nodes = meshes
            .iter()
            .map(|m| match m.face_count() {
                0 => Ok(Node::Unchanged(m.clone())),
                _ => ProgressiveMesh::build(m).map(|p| Node::Progressive(p.banded(&ratios))),
            })
            .collect::<Result<Vec<_>, _>>()?;
        if nodes.iter().all(|n| n.progressive().is_none()) {
            return Err(LodError::NoGeometry);
        }
        let template = match document {
            Some(doc) => Template::Document(Box::new(doc)),
            None => Template::Scene(id.to_owned()),
        };
        let continuous = Continuous {
            nodes,
            listed: Vec::new(),
            template,
            format,
            cuts: Mutex::new(Cuts::default()),
            max_cuts: options.max_cached_cuts,
            max_cut_bytes: options.max_cached_cut_bytes,
        };
        let mut continuous = continuous;
        let mut lods = Vec::with_capacity(ratios.len());
        let mut listed_bytes = 0usize;
        for &ratio in &ratios {
            // Ratios that cut the same vertices (a mesh that does not simplify that far, or
            // ratios a face apart) would list one LOD twice: the lower ratio names it.
            let key = continuous.key(ratio);
            if continuous.listed.iter().any(|(k, _)| *k == key) {
                continue;
            }
            let mut lod = continuous.cut(ratio)?;
            lod.id = ratio_id(ratio);
            listed_bytes = listed_bytes.saturating_add(weight(&lod));
            if listed_bytes > options.max_listed_bytes {
                return Err(LodError::TooLarge {
                    what: format!("the listed LODs ({} so far)", lods.len() + 1),
                    size: listed_bytes as u64,
                    limit: options.max_listed_bytes as u64,
                });
            }
            continuous.listed.push((key, lod.id.clone()));
            lods.push(lod);
        }
        let mut model = Model {
            id: id.to_owned(),
            title: title.to_owned(),
            kind: ModelKind::Continuous,
            lods: Vec::new(),
            continuous: Some(continuous),
        };
        model.lods = rank(lods);
        Ok(model)
    }

    /// A discrete model from a directory of LOD files (`.x3d`, `.obj`, `.ply`) and an optional
    /// `lods.toml`.
    pub fn discrete_dir(id: &str, dir: &Path, options: &LoadOptions) -> Result<Model, LodError> {
        let manifest = read_lods_toml(dir)?;
        let mut files: Vec<PathBuf> = match manifest.lod.is_empty() {
            false => manifest.lod.iter().map(|l| dir.join(&l.file)).collect(),
            true => {
                let mut files = Vec::new();
                for entry in std::fs::read_dir(dir).map_err(|e| LodError::from(e).in_file(dir))? {
                    let path = entry.map_err(|e| LodError::from(e).in_file(dir))?.path();
                    if path.is_file() && MeshFormat::of(&path).is_some() {
                        files.push(path);
                    }
                }
                files
            }
        };
        // One LOD per stem: a directory holding lod030.x3d and lod030.obj has one LOD, read from
        // the X3D (its document is kept); between two others, the first name in byte order,
        // whatever order the directory lists them in.
        files.sort_by(|a, b| {
            let key = |p: &PathBuf| (p.file_stem().map(|s| s.to_owned()), MeshFormat::of(p) != Some(MeshFormat::X3d));
            key(a).cmp(&key(b)).then_with(|| a.cmp(b))
        });
        files.dedup_by(|a, b| a.file_stem() == b.file_stem());
        let mut inputs = Vec::with_capacity(files.len());
        for path in &files {
            let file = import::read_mesh_file(path, &options.limits)?;
            let stem = path.file_stem().and_then(|s| s.to_str()).unwrap_or("lod").to_owned();
            let name = path.file_name().and_then(|s| s.to_str()).unwrap_or_default().to_owned();
            let settings = manifest.lod.iter().find(|l| l.file == name);
            inputs.push(Input {
                id: settings.and_then(|s| s.id.clone()).unwrap_or(stem),
                file_name: name.clone(),
                quality_ranking: settings.and_then(|s| s.quality_ranking),
                bandwidth: settings.and_then(|s| s.bandwidth),
                file,
            });
        }
        let title = manifest.title.clone().unwrap_or_else(|| id.to_owned());
        Model::discrete(id, &title, inputs, options)
    }

    fn discrete(id: &str, title: &str, mut inputs: Vec<Input>, options: &LoadOptions) -> Result<Model, LodError> {
        if inputs.is_empty() {
            return Err(LodError::NoGeometry);
        }
        inputs.sort_by_key(|i| i.file.mesh.face_count());
        let format = inputs.iter().fold(NumberFormat::Fixed(0), |f, i| f.union(i.file.format));
        // In place in their own documents when every LOD is X3D with the same geometry nodes;
        // otherwise each LOD becomes one mesh in a new scene.
        let nodes = inputs[0].file.document.as_ref().map(Document::geometry_count);
        let in_place =
            nodes.is_some() && inputs.iter().all(|i| i.file.document.as_ref().map(Document::geometry_count) == nodes);
        let per_lod: Vec<Vec<Mesh>> = if in_place {
            inputs
                .iter()
                .map(|i| i.file.document.as_ref().map_or(Ok(Vec::new()), Document::meshes))
                .collect::<Result<_, _>>()?
        } else {
            inputs.iter().map(|i| vec![i.file.mesh.clone()]).collect()
        };
        let node_count = per_lod[0].len();
        let mut laid_out: Vec<Vec<Mesh>> = vec![Vec::with_capacity(node_count); per_lod.len()];
        for node in 0..node_count {
            let sequence: Vec<Mesh> = per_lod.iter().map(|m| m[node].clone()).collect();
            let sequence = if options.align { align::align(&sequence) } else { sequence };
            for (lod, mesh) in sequence.into_iter().enumerate() {
                laid_out[lod].push(mesh);
            }
        }
        let mut lods = Vec::with_capacity(inputs.len());
        for (input, meshes) in inputs.iter().zip(laid_out) {
            let text = match (&input.file.document, in_place) {
                (Some(doc), true) => doc.write_with(&meshes, format)?,
                _ => x3d::scene(&import::concatenate(&meshes)?, id, format),
            };
            lods.push(Lod {
                id: input.id.clone(),
                faces: meshes.iter().map(Mesh::face_count).sum(),
                vertices: meshes.iter().map(Mesh::vertex_count).sum(),
                bandwidth: input.bandwidth.unwrap_or(text.len() as u64 * 8),
                quality_ranking: input.quality_ranking.unwrap_or(0),
                error: None,
                x3d: Arc::from(text),
                meshes,
                file: Some(input.file_name.clone()),
            });
        }
        // An id is a URL path segment (`lod/{id}`) and a DASH Representation id (`xs:string`
        // without whitespace): a file named `lod 30.x3d` or a `lods.toml` id `a/b` would give
        // broken links and an invalid MPD.
        if let Some(lod) = lods.iter().find(|l| !valid_id(&l.id)) {
            let file = lod.file.as_deref().unwrap_or("lods.toml");
            return Err(LodError::Manifest(format!(
                "LOD id {:?} (from {file}) must be 1 to 64 letters, digits, '-', '_' or '.', not starting with '.'",
                lod.id
            )));
        }
        let mut ids: Vec<&str> = lods.iter().map(|l| l.id.as_str()).collect();
        ids.sort_unstable();
        if ids.windows(2).any(|w| w[0] == w[1]) {
            return Err(LodError::Manifest(format!("two LODs have the same id in {id}")));
        }
        Ok(Model {
            id: id.to_owned(),
            title: title.to_owned(),
            kind: ModelKind::Discrete,
            lods: rank(lods),
            continuous: None,
        })
    }

    /// The model id (the `{id}` of `/models/{id}/...`).
    pub fn id(&self) -> &str {
        &self.id
    }

    /// A human-readable title.
    pub fn title(&self) -> &str {
        &self.title
    }

    /// Discrete or continuous.
    pub fn kind(&self) -> ModelKind {
        self.kind
    }

    /// The listed LODs, fewest faces first.
    pub fn lods(&self) -> &[Arc<Lod>] {
        &self.lods
    }

    /// The listed LOD with representation id `id`.
    pub fn lod(&self, id: &str) -> Option<&Arc<Lod>> {
        self.lods.iter().find(|l| l.id == id)
    }

    /// The face count of the full mesh (the highest LOD).
    pub fn full_faces(&self) -> usize {
        match &self.continuous {
            Some(c) => c.nodes.iter().filter_map(Node::progressive).map(ProgressiveMesh::face_count).sum(),
            None => self.lods.last().map_or(0, |l| l.faces),
        }
    }

    /// A continuous model's LOD at `ratio` of its faces (0 < ratio ≤ 1), cut on first request
    /// and kept among the most recent cuts. `None` for discrete models.
    pub fn at_ratio(&self, ratio: f64) -> Option<Arc<Lod>> {
        if let Some(lod) = self.cached_at_ratio(ratio) {
            return Some(lod);
        }
        let continuous = self.continuous.as_ref()?;
        let ratio = clamp_ratio(ratio);
        let faces = continuous.key(ratio);
        let mut lod = continuous.cut(ratio).ok()?;
        lod.id = ratio_id(ratio);
        lod.quality_ranking = 0;
        let lod = Arc::new(lod);
        if let Ok(mut cuts) = continuous.cuts.lock() {
            let added = weight(&lod);
            if let Some(old) = cuts.by_faces.insert(faces.clone(), lod.clone()) {
                cuts.bytes -= weight(&old);
                cuts.order.retain(|f| *f != faces);
            }
            cuts.order.push(faces);
            cuts.bytes += added;
            // The newest cut stays whatever it weighs: it is the one being served.
            while cuts.order.len() > 1
                && (cuts.order.len() > continuous.max_cuts || cuts.bytes > continuous.max_cut_bytes)
            {
                let oldest = cuts.order.remove(0);
                if let Some(old) = cuts.by_faces.remove(&oldest) {
                    cuts.bytes -= weight(&old);
                }
            }
        }
        Some(lod)
    }

    /// [`at_ratio`](Self::at_ratio) without cutting: a listed LOD or a cut held already (which
    /// becomes the most recently used), else `None`.
    pub fn cached_at_ratio(&self, ratio: f64) -> Option<Arc<Lod>> {
        let continuous = self.continuous.as_ref()?;
        let faces = continuous.key(clamp_ratio(ratio));
        // Node by node: equal totals over several nodes can be different cuts.
        if let Some((_, id)) = continuous.listed.iter().find(|(k, _)| *k == faces) {
            return self.lod(id).cloned();
        }
        let mut cuts = continuous.cuts.lock().ok()?;
        let lod = cuts.by_faces.get(&faces).cloned()?;
        cuts.order.retain(|f| *f != faces);
        cuts.order.push(faces);
        Some(lod)
    }

    /// The MPEG-DASH manifest of the listed LODs, with `base_url(lod)` as each one's BaseURL.
    pub fn manifest(&self, base_url: impl Fn(&Lod) -> String) -> Manifest {
        let mut manifest = Manifest::new(self.id.clone()).title(self.title.clone());
        for lod in &self.lods {
            manifest.push(Representation {
                id: lod.id.clone(),
                base_url: base_url(lod),
                bandwidth: lod.bandwidth,
                quality_ranking: lod.quality_ranking,
                faces: lod.faces as u64,
                vertices: lod.vertices as u64,
                bytes: lod.x3d.len() as u64,
            });
        }
        manifest
    }
}

/// A ratio as a cut takes it: within [0, 1], NaN as the whole model.
fn clamp_ratio(ratio: f64) -> f64 {
    if ratio.is_nan() { 1.0 } else { ratio.clamp(0.0, 1.0) }
}

impl Continuous {
    /// The vertex count each node is cut at for `ratio`, as [`ProgressiveMesh::extract`]
    /// computes it: two ratios with the same counts give the same cut, byte for byte.
    fn key(&self, ratio: f64) -> Vec<usize> {
        self.nodes.iter().map(|n| n.progressive().map_or(0, |n| n.vertices_at(ratio))).collect()
    }

    fn cut(&self, ratio: f64) -> Result<Lod, LodError> {
        let cuts: Vec<Option<_>> = self.nodes.iter().map(|n| n.progressive().map(|n| n.extract(ratio))).collect();
        let error = cuts.iter().flatten().map(|c| c.error).fold(0.0, f64::max);
        let meshes: Vec<Mesh> = cuts
            .into_iter()
            .zip(&self.nodes)
            .map(|(cut, node)| match (cut, node) {
                (Some(cut), _) => cut.mesh,
                (None, Node::Unchanged(mesh)) => mesh.clone(),
                (None, Node::Progressive(_)) => Mesh::new(),
            })
            .collect();
        let text = self.template.write(&meshes, self.format)?;
        Ok(Lod {
            id: String::new(),
            faces: meshes.iter().map(Mesh::face_count).sum(),
            vertices: meshes.iter().map(Mesh::vertex_count).sum(),
            bandwidth: text.len() as u64 * 8,
            quality_ranking: 0,
            error: Some(error),
            x3d: Arc::from(text),
            meshes,
            file: None,
        })
    }
}

struct Input {
    id: String,
    file_name: String,
    quality_ranking: Option<u32>,
    bandwidth: Option<u64>,
    file: MeshFile,
}

/// `lod030` for 0.3: the names Blender-made hierarchies use, so DLOD and CLOD ids agree.
fn ratio_id(ratio: f64) -> String {
    let permille = (ratio * 1000.0).round() as u32;
    if permille.is_multiple_of(10) {
        format!("lod{:03}", permille / 10)
    } else {
        format!("lod{:03}.{}", permille / 10, permille % 10)
    }
}

/// Sorts by faces and fills in missing quality rankings: DASH ranks 1 as the best, so the LOD
/// with the most faces is 1.
fn rank(mut lods: Vec<Lod>) -> Vec<Arc<Lod>> {
    lods.sort_by_key(|l| l.faces);
    let n = lods.len() as u32;
    for (i, lod) in lods.iter_mut().enumerate() {
        if lod.quality_ranking == 0 {
            lod.quality_ranking = n - i as u32;
        }
    }
    lods.into_iter().map(Arc::new).collect()
}

fn read_lods_toml(dir: &Path) -> Result<LodsToml, LodError> {
    let path = dir.join("lods.toml");
    match std::fs::read_to_string(&path) {
        Ok(text) => toml::from_str(&text).map_err(|e| LodError::Manifest(e.to_string()).in_file(&path)),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(LodsToml::default()),
        Err(e) => Err(LodError::from(e).in_file(&path)),
    }
}

/// Whether `id` can name a model or a LOD: one URL path segment (`/models/{id}`,
/// `lod/{id}`) and an MPD id, so 1 to 64 letters, digits, `-`, `_` or `.`, not starting with
/// `.` (which would allow `.` and `..`, folded away by browsers).
///
/// ```
/// use tower_delta::lod::model::valid_id;
///
/// assert!(valid_id("lod030") && valid_id("bunny_v2.1"));
/// assert!(!valid_id("..") && !valid_id("a/b") && !valid_id("lod 30") && !valid_id(""));
/// ```
pub fn valid_id(id: &str) -> bool {
    !id.is_empty()
        && id.len() <= 64
        && !id.starts_with('.')
        && id.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_' || b == b'.')
}
