//! What can go wrong reading, laying out or writing a model.

use std::path::PathBuf;

/// An error of the LOD pipeline. Errors about a file are wrapped in [`LodError::File`], which
/// names it.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum LodError {
    /// The named file could not be used; the source says why.
    #[error("{path}: {source}")]
    File {
        /// The file.
        path: PathBuf,
        /// What was wrong with it.
        #[source]
        source: Box<LodError>,
    },
    /// Reading or writing failed.
    #[error("{0}")]
    Io(#[from] std::io::Error),
    /// The input is larger than the configured cap.
    #[error("{what} is {size} bytes, over the limit of {limit}")]
    TooLarge {
        /// What was too large (a file, an attribute).
        what: String,
        /// Its size.
        size: u64,
        /// The configured cap.
        limit: u64,
    },
    /// Simplifying the mesh into a progressive one would cost far more than its size
    /// warrants: a vertex shared by thousands of faces (one polygon of many corners, fanned
    /// into triangles) makes each step around it scan them all.
    #[error(
        "the mesh is too irregular to simplify ({triangles} triangles): split polygons of thousands of corners into smaller faces"
    )]
    TooIrregular {
        /// Triangles of the mesh.
        triangles: usize,
    },
    /// The mesh has more vertices or faces than the configured cap.
    #[error("{what}: {count} is over the limit of {limit}")]
    TooMany {
        /// Vertices, faces or corners.
        what: &'static str,
        /// How many there are.
        count: usize,
        /// The configured cap.
        limit: usize,
    },
    /// The X3D document is not well-formed XML.
    #[error("not well-formed XML at byte {position}: {message}")]
    Xml {
        /// Byte offset of the error.
        position: u64,
        /// The parser's message.
        message: String,
    },
    /// A numeric list attribute holds something that is not a number.
    #[error("attribute {attribute}: {value:?} is not a number")]
    BadNumber {
        /// The attribute (`point`, `coordIndex`, ...).
        attribute: &'static str,
        /// The offending text (shortened).
        value: String,
    },
    /// A `point` list whose length is not a multiple of three.
    #[error("attribute point has {0} numbers, not a multiple of 3")]
    RaggedPoints(usize),
    /// A `USE` names no earlier `DEF`.
    #[error("USE={0:?} names no earlier DEF")]
    UnknownUse(String),
    /// Two geometry nodes share one `Coordinate` (by `USE`), so one cannot be re-laid out
    /// without changing the other.
    #[error("geometry {0} shares its Coordinate with another geometry; it cannot be re-laid out on its own")]
    SharedCoordinate(usize),
    /// A geometry node carries data bound to its vertices (colours, normals, texture
    /// coordinates, or their own index lists), which a LOD would leave pointing at the wrong
    /// vertices once it renumbers or removes them.
    #[error(
        "geometry {geometry} has {what} bound to its vertices, which its LODs renumber and remove: remove it from the file, or serve the file's own LODs as they are"
    )]
    PerVertexData {
        /// Which geometry node, in document order.
        geometry: usize,
        /// What it carries: a node or attribute name.
        what: &'static str,
    },
    /// The document or mesh file holds no faces.
    #[error("no geometry: no IndexedFaceSet or IndexedTriangleSet with faces")]
    NoGeometry,
    /// A coordinate is NaN or infinite.
    #[error("vertex {vertex} has a coordinate that is NaN or infinite")]
    NonFiniteCoordinate {
        /// The vertex.
        vertex: usize,
    },
    /// A face with fewer than three corners.
    #[error("face {face} has {corners} corners; a face needs at least 3")]
    DegenerateFace {
        /// The face.
        face: usize,
        /// Its corner count.
        corners: usize,
    },
    /// An `IndexedFaceSet` marked `convex="false"` has a polygon of more than three corners:
    /// polygons are drawn fanned from their first corner, which is wrong for a concave one.
    #[error(
        "face {face} has {corners} corners in an IndexedFaceSet with convex=\"false\": concave polygons are not triangulated here; split them into triangles"
    )]
    ConcavePolygon {
        /// The face, counted among the geometry's faces of three or more corners.
        face: usize,
        /// Its corner count.
        corners: usize,
    },
    /// A face refers to a vertex that does not exist.
    #[error("face {face} uses vertex {index}, but there are only {vertices} vertices")]
    IndexOutOfRange {
        /// The face.
        face: usize,
        /// The index it uses.
        index: u32,
        /// How many vertices there are.
        vertices: usize,
    },
    /// An OBJ file tobj could not read.
    #[error("OBJ: {0}")]
    Obj(String),
    /// A PLY file ply-rs could not read, or one without the vertex/face elements.
    #[error("PLY: {0}")]
    Ply(String),
    /// A file extension the importer does not know.
    #[error("unknown mesh format {0:?} (expected .x3d, .obj or .ply)")]
    UnknownFormat(String),
    /// `lods.toml` is not valid.
    #[error("lods.toml: {0}")]
    Manifest(String),
    /// An MPD that is not one of ours, or not valid.
    #[error("MPD: {0}")]
    Mpd(String),
    /// Two LODs of a model are geometry-incompatible (different number of geometry nodes).
    #[error("LOD {lod} has {found} geometry nodes, the first LOD has {expected}")]
    GeometryMismatch {
        /// The LOD's file name.
        lod: String,
        /// Geometry nodes in this LOD.
        found: usize,
        /// Geometry nodes in the first LOD.
        expected: usize,
    },
}

impl LodError {
    /// Wraps the error with the file it is about.
    pub(crate) fn in_file(self, path: impl Into<PathBuf>) -> LodError {
        match self {
            LodError::File { .. } => self,
            other => LodError::File { path: path.into(), source: Box::new(other) },
        }
    }
}
