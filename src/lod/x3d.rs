//! X3D in and out: the geometry of a document is read into [`Mesh`]es and written back in
//! place, leaving every other byte of the document as it was.
//!
//! Reading records, for each `IndexedFaceSet` / `IndexedTriangleSet` and its `Coordinate`, where
//! in the source text the `coordIndex` (or `index`) and `point` values sit. Writing splices new
//! values into exactly those places, so a scene's transforms, materials, comments, indentation and
//! quoting survive and the file stays the human-readable X3D it was.
//!
//! ```
//! use tower_delta::lod::x3d::{Document, Limits};
//!
//! let text = r#"<X3D><Scene><Shape><IndexedFaceSet coordIndex="0 1 2 -1">
//!   <Coordinate point="0 0 0 1 0 0 0 1 0"/></IndexedFaceSet></Shape></Scene></X3D>"#;
//! let doc = Document::parse(text, &Limits::default()).unwrap();
//! let mesh = doc.mesh(0).unwrap();
//! assert_eq!(mesh.face(0), &[0, 1, 2]);
//! // Written back unchanged, the document is the same text.
//! assert_eq!(doc.write(&[mesh]).unwrap(), text);
//! ```

use std::collections::HashMap;
use std::ops::Range;

use quick_xml::events::{BytesStart, Event};

use super::number::{self, NumberFormat};
use super::{LodError, Mesh};

/// Caps on what a document may hold, checked while reading.
///
/// ```
/// use tower_delta::lod::x3d::Limits;
///
/// let limits = Limits::default();
/// assert_eq!(limits.max_bytes, 256 << 20);
/// let small = Limits { max_bytes: 1 << 20, ..Limits::default() };
/// assert!(small.max_bytes < limits.max_bytes);
/// ```
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Limits {
    /// The largest input file or document, in bytes.
    pub max_bytes: u64,
    /// The largest vertex count of one document or file, summed over its geometry nodes; a
    /// `Coordinate` shared by `USE` counts once for every node using it, since each node's
    /// mesh holds its own copy of the points.
    pub max_vertices: usize,
    /// The largest index count (corners plus separators) of one document or file, summed over
    /// its geometry nodes.
    pub max_indices: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Limits { max_bytes: 256 << 20, max_vertices: 8 << 20, max_indices: 64 << 20 }
    }
}

impl Limits {
    /// Adds `n` to a running vertex total, refusing a total over the limit.
    pub(crate) fn add_vertices(&self, total: &mut usize, n: usize) -> Result<(), LodError> {
        *total = add_within(*total, n, "vertices", self.max_vertices)?;
        Ok(())
    }

    /// Adds `n` to a running index total, refusing a total over the limit.
    pub(crate) fn add_indices(&self, total: &mut usize, n: usize) -> Result<(), LodError> {
        *total = add_within(*total, n, "indices", self.max_indices)?;
        Ok(())
    }

    pub(crate) fn check_bytes(&self, what: impl Into<String>, size: u64) -> Result<(), LodError> {
        if size > self.max_bytes {
            return Err(LodError::TooLarge { what: what.into(), size, limit: self.max_bytes });
        }
        Ok(())
    }
}

fn add_within(total: usize, n: usize, what: &'static str, limit: usize) -> Result<usize, LodError> {
    match total.checked_add(n) {
        Some(count) if count <= limit => Ok(count),
        count => Err(LodError::TooMany { what, count: count.unwrap_or(usize::MAX), limit }),
    }
}

/// Which X3D node carries the faces.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GeometryKind {
    /// `IndexedFaceSet`: polygons in `coordIndex`, each ended by `-1`.
    FaceSet,
    /// `IndexedTriangleSet`: triangles in `index`, three indices each.
    TriangleSet,
}

#[derive(Clone, Debug)]
struct Geometry {
    kind: GeometryKind,
    index: Attribute,
    coordinate: usize,
    mesh_faces: Mesh,
    /// A child node or attribute bound to the vertices (`Color`, `normalIndex`, ...): the
    /// geometry can only be written back unchanged.
    per_vertex: Option<&'static str>,
}

/// Children of a geometry node whose values follow its vertices (X3D 4 §11, §13, §18).
const PER_VERTEX_NODES: [&str; 9] = [
    "Color",
    "ColorRGBA",
    "Normal",
    "TextureCoordinate",
    "TextureCoordinate3D",
    "TextureCoordinate4D",
    "MultiTextureCoordinate",
    "FogCoordinate",
    "FloatVertexAttribute",
];
/// Index lists of an IndexedFaceSet that address those values.
const PER_VERTEX_INDICES: [&str; 3] = ["colorIndex", "normalIndex", "texCoordIndex"];

#[derive(Clone, Debug)]
struct Coordinate {
    point: Attribute,
    positions: Vec<[f64; 3]>,
    /// The first vertex with a NaN or infinite coordinate, found once when the points are read
    /// rather than again by every geometry that uses them.
    non_finite: Option<usize>,
    /// The number format its points are written in.
    format: NumberFormat,
    users: usize,
}

/// Where an attribute value sits in the source, or where one would be inserted.
#[derive(Clone, Debug)]
struct Attribute {
    value: Option<Range<usize>>,
    /// Just after the element name, for an attribute the element lacks.
    insert_at: usize,
    trailing_space: bool,
}

/// A parsed X3D document: its text and the geometry found in it.
#[derive(Clone, Debug)]
pub struct Document {
    source: String,
    geometries: Vec<Geometry>,
    coordinates: Vec<Coordinate>,
    format: NumberFormat,
}

impl Document {
    /// Parses an X3D (XML encoding) document.
    ///
    /// Geometry nodes that `USE` another are instances of it, not geometry of their own, and are
    /// skipped; a `Coordinate USE=` is resolved to its `DEF`. Faces of fewer than three corners
    /// draw nothing and are dropped.
    ///
    /// ```
    /// use tower_delta::lod::x3d::{Document, Limits};
    /// assert!(Document::parse("<X3D><Scene/></X3D>", &Limits::default()).is_err());
    /// ```
    pub fn parse(source: &str, limits: &Limits) -> Result<Document, LodError> {
        limits.check_bytes("the document", source.len() as u64)?;
        let mut reader = quick_xml::Reader::from_str(source);
        // The document is served back as written, so it must be well-formed XML, not merely
        // something quick-xml reads past: end tags matching (quick-xml's check, not left to its
        // default), nothing left open at the end, one root, and the attributes and references
        // of every element valid, not only of those we look at.
        reader.config_mut().check_end_names = true;
        let mut elements: Vec<Range<usize>> = Vec::new();
        let mut had_root = false;
        let base = source.as_ptr() as usize;
        let mut geometries: Vec<Option<Geometry>> = Vec::new();
        let mut coordinates: Vec<Coordinate> = Vec::new();
        let mut defs: HashMap<String, usize> = HashMap::new();
        let mut format: Option<NumberFormat> = None;
        // The geometry element we are inside (its depth), waiting for its Coordinate.
        let mut open: Option<(usize, Pending)> = None;
        // The geometry element we are inside (its depth and the slot of `geometries` it fills),
        // and what bound to its vertices each slot's element carries.
        let mut inside: Option<(usize, usize)> = None;
        let mut per_vertex: HashMap<usize, &'static str> = HashMap::new();
        // Running totals over the whole document, so that many geometry nodes, each within the
        // limits, cannot add up to more than the limits allow (see `Limits::max_vertices`).
        let (mut vertices, mut indices) = (0usize, 0usize);
        loop {
            let position = reader.buffer_position();
            let event = reader.read_event().map_err(|e| LodError::Xml {
                position: reader.error_position().max(position),
                message: e.to_string(),
            })?;
            let ill_formed = |message: String| LodError::Xml { position, message };
            let (element, empty) = match &event {
                Event::Start(e) => (e, false),
                Event::Empty(e) => (e, true),
                Event::End(e) => {
                    let name = e.name();
                    match elements.pop() {
                        Some(open) if source[open.clone()] == *name.as_ref() => {}
                        Some(open) => {
                            return Err(ill_formed(format!("</{}> closes <{}>", name.as_ref(), &source[open])));
                        }
                        None => {
                            return Err(ill_formed(format!("</{}> closes no element", name.as_ref())));
                        }
                    }
                    let depth = elements.len();
                    if inside.is_some_and(|(d, _)| d == depth) {
                        inside = None;
                    }
                    if open.as_ref().is_some_and(|(d, _)| *d == depth)
                        && let Some((_, pending)) = open.take()
                    {
                        geometries.push(pending.finish(None)?);
                    }
                    continue;
                }
                Event::Eof => {
                    if let Some(open) = elements.last() {
                        return Err(LodError::Xml {
                            position: source.len() as u64,
                            message: format!("the document ends with <{}> still open", &source[open.clone()]),
                        });
                    }
                    break;
                }
                Event::Text(text) => {
                    if elements.is_empty() && !text.bytes().all(|b| matches!(b, b' ' | b'\t' | b'\r' | b'\n')) {
                        return Err(ill_formed("text outside the root element".into()));
                    }
                    continue;
                }
                Event::CData(_) if elements.is_empty() => {
                    return Err(ill_formed("CDATA outside the root element".into()));
                }
                Event::GeneralRef(reference) => {
                    if elements.is_empty() {
                        return Err(ill_formed("a reference outside the root element".into()));
                    }
                    check_reference(reference).map_err(ill_formed)?;
                    continue;
                }
                _ => continue,
            };
            if elements.is_empty() {
                if had_root {
                    return Err(ill_formed(format!("a second root element <{}>", element.name().as_ref())));
                }
                had_root = true;
            }
            check_attributes(element, base)?;
            let depth = elements.len();
            let name = element.local_name();
            match name.as_ref() {
                "IndexedFaceSet" | "IndexedTriangleSet" if attribute(element, "USE", base)?.is_none() => {
                    let kind = if name.as_ref() == "IndexedFaceSet" {
                        GeometryKind::FaceSet
                    } else {
                        GeometryKind::TriangleSet
                    };
                    let key = if kind == GeometryKind::FaceSet { "coordIndex" } else { "index" };
                    let index = attribute(element, key, base)?;
                    let at = Attribute {
                        value: index.as_ref().map(|a| a.range.clone()),
                        insert_at: insert_point(element, base),
                        trailing_space: index.as_ref().is_some_and(|a| a.text.ends_with(' ')),
                    };
                    let values = match &index {
                        Some(a) => parse_indices(&a.text, kind, limits, indices)?,
                        None => Vec::new(),
                    };
                    limits.add_indices(&mut indices, values.len())?;
                    // Faces are fanned from their first corner, which draws a concave polygon
                    // wrongly: with `convex="false"` only triangles can be taken as they are.
                    let concave = kind == GeometryKind::FaceSet
                        && attribute(element, "convex", base)?.is_some_and(|a| a.text.trim() == "false");
                    let pending = Pending { kind, index: at, values, concave };
                    if empty {
                        // A geometry without a Coordinate child draws nothing.
                        continue;
                    }
                    for key in PER_VERTEX_INDICES {
                        if attribute(element, key, base)?.is_some_and(|a| !a.text.trim().is_empty()) {
                            per_vertex.insert(geometries.len(), key);
                        }
                    }
                    inside = Some((depth, geometries.len()));
                    open = Some((depth, pending));
                }
                "Coordinate" | "CoordinateDouble" if open.is_some() => {
                    let coordinate = if let Some(used) = attribute(element, "USE", base)? {
                        let id =
                            *defs.get(used.text.as_ref()).ok_or_else(|| LodError::UnknownUse(used.text.to_string()))?;
                        // Checked before the points are copied into this geometry's mesh.
                        limits.add_vertices(&mut vertices, coordinates[id].positions.len())?;
                        coordinates[id].users += 1;
                        id
                    } else {
                        coordinates.push(read_coordinate(element, base, limits, &mut vertices)?);
                        let id = coordinates.len() - 1;
                        if let Some(def) = attribute(element, "DEF", base)? {
                            defs.insert(def.text.to_string(), id);
                        }
                        id
                    };
                    let detected = coordinates[coordinate].format;
                    format = Some(format.map_or(detected, |f| f.union(detected)));
                    // Only the first Coordinate child belongs to the geometry node.
                    if let Some((_, pending)) = open.take() {
                        geometries.push(pending.finish(Some((coordinate, &coordinates[coordinate])))?);
                    }
                }
                "Coordinate" | "CoordinateDouble" => {
                    // A Coordinate of a geometry node we do not track (a line or point set):
                    // a tracked one sharing it, by a USE before or after this one, cannot be
                    // re-laid out alone, so its user counts. One it defines is kept for a
                    // later USE to find.
                    if let Some(used) = attribute(element, "USE", base)? {
                        if let Some(&id) = defs.get(used.text.as_ref()) {
                            coordinates[id].users += 1;
                        }
                    } else if let Some(def) = attribute(element, "DEF", base)? {
                        coordinates.push(read_coordinate(element, base, limits, &mut vertices)?);
                        defs.insert(def.text.to_string(), coordinates.len() - 1);
                    }
                }
                other => {
                    if let Some((_, slot)) = inside
                        && let Some(&node) = PER_VERTEX_NODES.iter().find(|&&n| n == other)
                    {
                        per_vertex.entry(slot).or_insert(node);
                    }
                }
            }
            if !empty {
                let name = element.name();
                let start = (name.as_ref().as_ptr() as usize).wrapping_sub(base);
                elements.push(start..start + name.as_ref().len());
            }
        }
        let geometries: Vec<Geometry> = geometries
            .into_iter()
            .enumerate()
            .filter_map(|(slot, g)| g.map(|g| Geometry { per_vertex: per_vertex.get(&slot).copied(), ..g }))
            .collect();
        if geometries.iter().all(|g| g.mesh_faces.is_empty()) {
            return Err(LodError::NoGeometry);
        }
        Ok(Document { source: source.to_owned(), geometries, coordinates, format: format.unwrap_or_default() })
    }

    /// Number of geometry nodes (with faces or without).
    ///
    /// ```
    /// # use tower_delta::lod::x3d::{Document, Limits};
    /// # let doc = Document::parse(r#"<X3D><IndexedFaceSet coordIndex="0 1 2"><Coordinate point="0 0 0 1 0 0 0 1 0"/></IndexedFaceSet></X3D>"#, &Limits::default()).unwrap();
    /// assert_eq!(doc.geometry_count(), 1);
    /// ```
    pub fn geometry_count(&self) -> usize {
        self.geometries.len()
    }

    /// The kind of geometry node `i`.
    ///
    /// ```
    /// # use tower_delta::lod::x3d::{Document, GeometryKind, Limits};
    /// # let doc = Document::parse(r#"<X3D><IndexedTriangleSet index="0 1 2"><Coordinate point="0 0 0 1 0 0 0 1 0"/></IndexedTriangleSet></X3D>"#, &Limits::default()).unwrap();
    /// assert_eq!(doc.kind(0), Some(GeometryKind::TriangleSet));
    /// ```
    pub fn kind(&self, i: usize) -> Option<GeometryKind> {
        self.geometries.get(i).map(|g| g.kind)
    }

    /// The mesh of geometry node `i`: its Coordinate's points and its faces.
    ///
    /// ```
    /// # use tower_delta::lod::x3d::{Document, Limits};
    /// # let doc = Document::parse(r#"<X3D><IndexedFaceSet coordIndex="0 1 2 3 -1"><Coordinate point="0 0 0 1 0 0 1 1 0 0 1 0"/></IndexedFaceSet></X3D>"#, &Limits::default()).unwrap();
    /// assert_eq!(doc.mesh(0).unwrap().face(0), &[0, 1, 2, 3]);
    /// ```
    pub fn mesh(&self, i: usize) -> Result<Mesh, LodError> {
        let geometry = self.geometries.get(i).ok_or(LodError::NoGeometry)?;
        let mut mesh = geometry.mesh_faces.clone();
        mesh.set_positions(self.coordinates[geometry.coordinate].positions.clone());
        Ok(mesh)
    }

    /// All geometry of the document as one mesh, indices offset: what [`Document::meshes`]
    /// concatenated gives, built without copying every geometry's points twice.
    pub(crate) fn combined(&self) -> Result<Mesh, LodError> {
        let parts =
            self.geometries.iter().map(|g| (self.coordinates[g.coordinate].positions.as_slice(), &g.mesh_faces));
        super::import::concatenate_parts(parts)
    }

    /// All geometry of the document as meshes, in document order.
    ///
    /// ```
    /// # use tower_delta::lod::x3d::{Document, Limits};
    /// # let doc = Document::parse(r#"<X3D><IndexedFaceSet coordIndex="0 1 2"><Coordinate point="0 0 0 1 0 0 0 1 0"/></IndexedFaceSet></X3D>"#, &Limits::default()).unwrap();
    /// assert_eq!(doc.meshes().unwrap().len(), 1);
    /// ```
    pub fn meshes(&self) -> Result<Vec<Mesh>, LodError> {
        (0..self.geometries.len()).map(|i| self.mesh(i)).collect()
    }

    /// The number format the document's points use (see [`NumberFormat::detect`]).
    ///
    /// ```
    /// # use tower_delta::lod::{number::NumberFormat, x3d::{Document, Limits}};
    /// # let doc = Document::parse(r#"<X3D><IndexedFaceSet coordIndex="0 1 2"><Coordinate point="0.00 0 0 1 0 0 0 1 0"/></IndexedFaceSet></X3D>"#, &Limits::default()).unwrap();
    /// assert_eq!(doc.number_format(), NumberFormat::Fixed(2));
    /// ```
    pub fn number_format(&self) -> NumberFormat {
        self.format
    }

    /// The document's text as read.
    ///
    /// ```
    /// # use tower_delta::lod::x3d::{Document, Limits};
    /// let text = r#"<X3D><IndexedFaceSet coordIndex="0 1 2"><Coordinate point="0 0 0 1 0 0 0 1 0"/></IndexedFaceSet></X3D>"#;
    /// assert_eq!(Document::parse(text, &Limits::default()).unwrap().source(), text);
    /// ```
    pub fn source(&self) -> &str {
        &self.source
    }

    /// The document with geometry node `i` replaced by `meshes[i]`, numbers in the document's
    /// own format.
    ///
    /// ```
    /// # use tower_delta::lod::x3d::{Document, Limits};
    /// # use tower_delta::lod::Mesh;
    /// let doc = Document::parse(r#"<X3D><IndexedFaceSet coordIndex="0 1 2 -1"><Coordinate point="0 0 0 1 0 0 0 1 0"/></IndexedFaceSet></X3D>"#, &Limits::default()).unwrap();
    /// let flipped = Mesh::from_triangles(doc.mesh(0).unwrap().positions().to_vec(), vec![0, 2, 1]);
    /// assert!(doc.write(&[flipped]).unwrap().contains(r#"coordIndex="0 2 1 -1""#));
    /// ```
    pub fn write(&self, meshes: &[Mesh]) -> Result<String, LodError> {
        self.write_with(meshes, self.format)
    }

    /// [`Document::write`] with numbers printed in `format` (a model uses one format for all its
    /// LODs, so that their texts agree).
    ///
    /// ```
    /// # use tower_delta::lod::{number::NumberFormat, x3d::{Document, Limits}};
    /// let doc = Document::parse(r#"<X3D><IndexedFaceSet coordIndex="0 1 2 -1"><Coordinate point="0 0 0 1 0 0 0 1 0"/></IndexedFaceSet></X3D>"#, &Limits::default()).unwrap();
    /// let text = doc.write_with(&doc.meshes().unwrap(), NumberFormat::Fixed(1)).unwrap();
    /// assert!(text.contains(r#"point="0.0 0.0 0.0 1.0"#));
    /// ```
    pub fn write_with(&self, meshes: &[Mesh], format: NumberFormat) -> Result<String, LodError> {
        if meshes.len() != self.geometries.len() {
            return Err(LodError::GeometryMismatch {
                lod: "replacement".into(),
                found: meshes.len(),
                expected: self.geometries.len(),
            });
        }
        // (where, replaced range or insertion, new text)
        let mut edits: Vec<(usize, usize, String)> = Vec::with_capacity(meshes.len() * 2);
        for (i, (geometry, mesh)) in self.geometries.iter().zip(meshes).enumerate() {
            let coordinate = &self.coordinates[geometry.coordinate];
            if let Some(what) = geometry.per_vertex {
                if mesh.positions() == coordinate.positions.as_slice() && same_faces(mesh, &geometry.mesh_faces) {
                    continue;
                }
                return Err(LodError::PerVertexData { geometry: i, what });
            }
            if coordinate.users > 1 {
                let unchanged =
                    mesh.positions() == coordinate.positions.as_slice() && same_faces(mesh, &geometry.mesh_faces);
                if unchanged {
                    continue;
                }
                return Err(LodError::SharedCoordinate(i));
            }
            // A geometry may have no faces (an empty node beside real ones, or a part a low LOD
            // drops): its empty lists are written, and only a mesh with faces is checked.
            if mesh.face_count() > 0 {
                mesh.validate()?;
            }
            let mut index = String::new();
            write_indices(&mut index, mesh, geometry.kind, geometry.index.trailing_space);
            edits.push(edit(
                &geometry.index,
                index,
                if geometry.kind == GeometryKind::FaceSet { "coordIndex" } else { "index" },
            ));
            let mut point = String::new();
            write_points(&mut point, mesh.positions(), format, coordinate.point.trailing_space);
            edits.push(edit(&coordinate.point, point, "point"));
        }
        edits.sort_by_key(|e| (e.0, e.1));
        let mut out = String::with_capacity(self.source.len() + edits.iter().map(|e| e.2.len()).sum::<usize>());
        let mut at = 0;
        for (start, end, text) in edits {
            out.push_str(&self.source[at..start]);
            out.push_str(&text);
            at = end;
        }
        out.push_str(&self.source[at..]);
        Ok(out)
    }
}

fn same_faces(a: &Mesh, b: &Mesh) -> bool {
    a.face_count() == b.face_count() && a.faces().zip(b.faces()).all(|(x, y)| x == y)
}

fn edit(at: &Attribute, text: String, name: &str) -> (usize, usize, String) {
    match &at.value {
        Some(range) => (range.start, range.end, text),
        None => (at.insert_at, at.insert_at, format!(" {name}=\"{text}\"")),
    }
}

/// Writes a face list: `coordIndex` style (`a b c -1 `) or `index` style (`a b c `).
pub(crate) fn write_indices(out: &mut String, mesh: &Mesh, kind: GeometryKind, trailing_space: bool) {
    out.reserve(mesh.face_count() * 24);
    let mut first = true;
    let mut put = |out: &mut String, value: i64| {
        if !first {
            out.push(' ');
        }
        first = false;
        number::write_int(out, value);
    };
    match kind {
        GeometryKind::FaceSet => {
            for face in mesh.faces() {
                for &corner in face {
                    put(out, i64::from(corner));
                }
                put(out, -1);
            }
        }
        GeometryKind::TriangleSet => {
            for triangle in mesh.triangles() {
                for corner in triangle {
                    put(out, i64::from(corner));
                }
            }
        }
    }
    if trailing_space && !first {
        out.push(' ');
    }
}

/// Writes a `point` list.
pub(crate) fn write_points(out: &mut String, positions: &[[f64; 3]], format: NumberFormat, trailing_space: bool) {
    out.reserve(positions.len() * 30);
    for (i, p) in positions.iter().enumerate() {
        for (k, &c) in p.iter().enumerate() {
            if i + k > 0 {
                out.push(' ');
            }
            format.write(out, c);
        }
    }
    if trailing_space && !positions.is_empty() {
        out.push(' ');
    }
}

struct Pending {
    kind: GeometryKind,
    index: Attribute,
    values: Vec<i64>,
    /// `convex="false"`: polygons of more than three corners are refused, not fanned.
    concave: bool,
}

impl Pending {
    /// Builds the geometry once its Coordinate is known; `None` (no Coordinate child) gives no
    /// geometry, since such a node draws nothing.
    fn finish(self, coordinate: Option<(usize, &Coordinate)>) -> Result<Option<Geometry>, LodError> {
        let Some((id, coordinate)) = coordinate else { return Ok(None) };
        let positions = &coordinate.positions;
        let mut faces = Mesh::new();
        let mut corners: Vec<u32> = Vec::new();
        let concave = self.concave;
        let mut push = |corners: &mut Vec<u32>| -> Result<(), LodError> {
            if concave && corners.len() > 3 {
                return Err(LodError::ConcavePolygon { face: faces.face_count(), corners: corners.len() });
            }
            if corners.len() >= 3 {
                faces.push_face(corners);
            }
            corners.clear();
            Ok(())
        };
        for &value in &self.values {
            if value == -1 && self.kind == GeometryKind::FaceSet {
                push(&mut corners)?;
                continue;
            }
            if value < 0 {
                let attribute = if self.kind == GeometryKind::FaceSet { "coordIndex" } else { "index" };
                return Err(bad_number(attribute, &value.to_string()));
            }
            let index = u32::try_from(value).unwrap_or(u32::MAX);
            if index as usize >= positions.len() {
                return Err(LodError::IndexOutOfRange { face: faces.face_count(), index, vertices: positions.len() });
            }
            corners.push(index);
            if self.kind == GeometryKind::TriangleSet && corners.len() == 3 {
                push(&mut corners)?;
            }
        }
        if self.kind == GeometryKind::FaceSet {
            push(&mut corners)?;
        }
        if let Some(vertex) = coordinate.non_finite {
            return Err(LodError::NonFiniteCoordinate { vertex });
        }
        Ok(Some(Geometry { kind: self.kind, index: self.index, coordinate: id, mesh_faces: faces, per_vertex: None }))
    }
}

/// A `Coordinate` defining its points; `vertices` is the document's running total.
fn read_coordinate(
    element: &BytesStart<'_>,
    base: usize,
    limits: &Limits,
    vertices: &mut usize,
) -> Result<Coordinate, LodError> {
    let point = attribute(element, "point", base)?;
    let (positions, format) = match &point {
        Some(a) => parse_points(&a.text, limits, *vertices)?,
        None => (Vec::new(), NumberFormat::Fixed(0)),
    };
    limits.add_vertices(vertices, positions.len())?;
    let non_finite = positions.iter().position(|p| p.iter().any(|c| !c.is_finite()));
    Ok(Coordinate {
        point: Attribute {
            value: point.as_ref().map(|a| a.range.clone()),
            insert_at: insert_point(element, base),
            trailing_space: point.as_ref().is_some_and(|a| a.text.ends_with(' ')),
        },
        positions,
        non_finite,
        format,
        users: 1,
    })
}

struct Found<'a> {
    range: Range<usize>,
    text: std::borrow::Cow<'a, str>,
}

/// Refuses an element whose attributes are not well-formed: syntax, a name given twice, a
/// reference to an entity XML does not predefine (the document declares none we would expand).
fn check_attributes(element: &BytesStart<'_>, base: usize) -> Result<(), LodError> {
    for attr in element.attributes() {
        let attr = attr.map_err(|e| LodError::Xml {
            position: (element.name().as_ref().as_ptr() as usize).wrapping_sub(base) as u64,
            message: e.to_string(),
        })?;
        let raw: &[u8] = attr.value.as_bytes();
        // Only a value holding a reference needs reading; the large number lists hold none.
        if raw.contains(&b'&') {
            attr.normalized_value(quick_xml::XmlVersion::Implicit1_0).map_err(|e| LodError::Xml {
                position: (raw.as_ptr() as usize).wrapping_sub(base) as u64,
                message: e.to_string(),
            })?;
        }
    }
    Ok(())
}

/// A character reference must name a character; an entity reference, one XML predefines.
fn check_reference(reference: &quick_xml::events::BytesRef<'_>) -> Result<(), String> {
    let name: &str = reference.as_ref();
    if reference.is_char_ref() {
        return match reference.resolve_char_ref() {
            Ok(Some(_)) => Ok(()),
            _ => Err(format!("&{name}; is not a valid character reference")),
        };
    }
    match name {
        "lt" | "gt" | "amp" | "apos" | "quot" => Ok(()),
        _ => Err(format!("unknown entity &{name};")),
    }
}

/// The value of attribute `key` and where its raw text sits in the source. The name is matched
/// whole: `foo:USE` is another attribute than X3D's `USE`.
fn attribute<'a>(element: &'a BytesStart<'_>, key: &str, base: usize) -> Result<Option<Found<'a>>, LodError> {
    // `check_attributes` has looked for duplicates already, once for the element.
    for attr in element.attributes().with_checks(false) {
        let attr = attr.map_err(|e| LodError::Xml { position: 0, message: e.to_string() })?;
        if attr.key.as_ref() != key {
            continue;
        }
        let raw: &[u8] = attr.value.as_bytes();
        let start = (raw.as_ptr() as usize).wrapping_sub(base);
        let range = start..start + raw.len();
        let text = attr
            .normalized_value(quick_xml::XmlVersion::Implicit1_0)
            .map_err(|e| LodError::Xml { position: start as u64, message: e.to_string() })?;
        let text = std::borrow::Cow::Owned(text.into_owned());
        return Ok(Some(Found { range, text }));
    }
    Ok(None)
}

/// Just after the element's name, where a missing attribute can be added.
fn insert_point(element: &BytesStart<'_>, base: usize) -> usize {
    let name = element.name();
    (name.as_ref().as_ptr() as usize).wrapping_sub(base) + name.as_ref().len()
}

/// The indices of `text`; `used` indices of the document came before, so the list stops as soon
/// as the document's total passes the limit.
fn parse_indices(text: &str, kind: GeometryKind, limits: &Limits, used: usize) -> Result<Vec<i64>, LodError> {
    let attribute = if kind == GeometryKind::FaceSet { "coordIndex" } else { "index" };
    let room = limits.max_indices.saturating_sub(used);
    // A guess from the text's length (about five bytes an index), but never past what the
    // limits let the list hold: padding a short list with spaces must not reserve gigabytes.
    let mut values = Vec::with_capacity((text.len() / 5).min(room));
    for token in number::tokens(text) {
        if values.len() >= room {
            return Err(LodError::TooMany {
                what: "indices",
                count: used.saturating_add(values.len() + 1),
                limit: limits.max_indices,
            });
        }
        let value: i64 = token.parse().map_err(|_| bad_number(attribute, token))?;
        values.push(value);
    }
    Ok(values)
}

/// The points of `text`; `used` vertices of the document came before (see [`parse_indices`]).
fn parse_points(text: &str, limits: &Limits, used: usize) -> Result<(Vec<[f64; 3]>, NumberFormat), LodError> {
    let room = limits.max_vertices.saturating_sub(used);
    // As for indices (about nine bytes a number, 27 a point), within the limits; points are
    // gathered whole, so the list is the only allocation.
    let mut points = Vec::with_capacity((text.len() / 27).min(room));
    let mut point = [0.0; 3];
    let mut numbers = 0usize;
    let mut format = NumberFormat::Fixed(0);
    for token in number::tokens(text) {
        if numbers / 3 >= room {
            return Err(LodError::TooMany {
                what: "vertices",
                count: used.saturating_add(numbers / 3 + 1),
                limit: limits.max_vertices,
            });
        }
        point[numbers % 3] = token.parse().map_err(|_| bad_number("point", token))?;
        format = format.union(NumberFormat::detect([token]));
        numbers += 1;
        if numbers.is_multiple_of(3) {
            points.push(point);
        }
    }
    if !numbers.is_multiple_of(3) {
        return Err(LodError::RaggedPoints(numbers));
    }
    Ok((points, format))
}

fn bad_number(attribute: &'static str, token: &str) -> LodError {
    LodError::BadNumber { attribute, value: token.chars().take(40).collect() }
}

/// The text of a face list as `coordIndex` (`FaceSet`) or `index` (`TriangleSet`) carries it.
///
/// ```
/// use tower_delta::lod::{x3d::{index_text, GeometryKind}, Mesh};
/// let mesh = Mesh::from_triangles(vec![[0.0; 3]; 3], vec![0, 1, 2]);
/// assert_eq!(index_text(&mesh, GeometryKind::FaceSet), "0 1 2 -1");
/// ```
pub fn index_text(mesh: &Mesh, kind: GeometryKind) -> String {
    let mut out = String::new();
    write_indices(&mut out, mesh, kind, false);
    out
}

/// The text of a `point` list.
///
/// ```
/// use tower_delta::lod::{number::NumberFormat, x3d::point_text};
/// assert_eq!(point_text(&[[0.5, 1.0, -2.0]], NumberFormat::Fixed(1)), "0.5 1.0 -2.0");
/// ```
pub fn point_text(positions: &[[f64; 3]], format: NumberFormat) -> String {
    let mut out = String::new();
    write_points(&mut out, positions, format, false);
    out
}

/// A new X3D scene holding `mesh` as one `IndexedFaceSet`, laid out like Blender's exporter
/// writes (one attribute per line, tabs), for meshes that came from OBJ, PLY or our own
/// generators and so have no document of their own.
///
/// ```
/// use tower_delta::lod::{number::NumberFormat, x3d::{scene, Document, Limits}, Mesh};
///
/// let mesh = Mesh::from_triangles(vec![[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], vec![0, 1, 2]);
/// let text = scene(&mesh, "tri", NumberFormat::Fixed(1));
/// let back = Document::parse(&text, &Limits::default()).unwrap();
/// assert_eq!(back.mesh(0).unwrap(), mesh);
/// ```
///
/// `name` (a model id, which may start with a digit or hold any character) appears only in DEF
/// names, made valid `xs:ID`s by [`def_name`].
pub fn scene(mesh: &Mesh, name: &str, format: NumberFormat) -> String {
    let name = def_name(name);
    let mut index = String::new();
    write_indices(&mut index, mesh, GeometryKind::FaceSet, true);
    let mut point = String::new();
    write_points(&mut point, mesh.positions(), format, true);
    format!(
        r#"<?xml version="1.0" encoding="UTF-8"?>
<!DOCTYPE X3D PUBLIC "ISO//Web3D//DTD X3D 3.0//EN" "http://www.web3d.org/specifications/x3d-3.0.dtd">
<X3D version="3.0" profile="Immersive" xmlns:xsd="http://www.w3.org/2001/XMLSchema-instance" xsd:noNamespaceSchemaLocation="http://www.web3d.org/specifications/x3d-3.0.xsd">
	<head>
		<meta name="generator" content="tower-delta {version}" />
	</head>
	<Scene>
		<Transform DEF="model_{name}_TRANSFORM">
			<Shape>
				<Appearance>
					<Material diffuseColor="0.8 0.8 0.8" />
				</Appearance>
				<IndexedFaceSet solid="false"
				                creaseAngle="4.0000"
				                coordIndex="{index}"
				                >
					<Coordinate DEF="coords_{name}"
					            point="{point}"
					            />
				</IndexedFaceSet>
			</Shape>
		</Transform>
	</Scene>
</X3D>
"#,
        version = env!("CARGO_PKG_VERSION"),
    )
}

/// `name` as the tail of an X3D DEF name: a DEF is an `xs:ID`, an XML NCName, which may not
/// start with a digit, `-` or `.` and holds only name characters, so [`scene`] always puts a
/// prefix before it and every character but ASCII letters, digits, `-`, `.` and `_` becomes `_`
/// (non-ASCII too: the NCName ranges are intricate, and the name is a label, not the id).
///
/// ```
/// use tower_delta::lod::x3d::def_name;
///
/// assert_eq!(def_name("3d-cube"), "3d-cube");
/// assert_eq!(def_name("a b:c\"\u{e9}"), "a_b_c__");
/// ```
pub fn def_name(name: &str) -> String {
    name.chars().map(|c| if c.is_ascii_alphanumeric() || matches!(c, '-' | '.' | '_') { c } else { '_' }).collect()
}

/// Escapes text for a double-quoted XML attribute (as the MPD writer does); characters XML 1.0
/// forbids become U+FFFD, so the document stays well-formed whatever the text holds.
///
/// ```
/// use tower_delta::lod::x3d::escape_attribute;
///
/// assert_eq!(escape_attribute("a \"b\" & <c>\u{1}"), "a &quot;b&quot; &amp; &lt;c&gt;\u{fffd}");
/// ```
pub fn escape_attribute(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    super::mpd::push_escaped(&mut out, text, true);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIMITS: Limits = Limits { max_bytes: 1 << 20, max_vertices: 1 << 16, max_indices: 1 << 20 };

    #[test]
    fn def_use_and_several_shapes() {
        let text = r#"<X3D><Scene>
  <Transform><Shape><IndexedFaceSet DEF="a" coordIndex="0 1 2 -1 0, 2, 3, -1">
    <Coordinate DEF="c" point="0 0 0, 1 0 0, 1 1 0, 0 1 0"/></IndexedFaceSet></Shape></Transform>
  <Shape><IndexedFaceSet USE="a"/></Shape>
  <Group><Shape><IndexedTriangleSet index="0 1 2"><Coordinate point="5 5 5 6 5 5 5 6 5"/></IndexedTriangleSet></Shape></Group>
</Scene></X3D>"#;
        let doc = Document::parse(text, &LIMITS).unwrap();
        assert_eq!(doc.geometry_count(), 2);
        assert_eq!(doc.mesh(0).unwrap().face_count(), 2);
        assert_eq!(doc.kind(1), Some(GeometryKind::TriangleSet));
        assert_eq!(doc.mesh(1).unwrap().positions()[0], [5.0, 5.0, 5.0]);
        let meshes = doc.meshes().unwrap();
        let again = doc.write_with(&meshes, NumberFormat::Fixed(0)).unwrap();
        let back = Document::parse(&again, &LIMITS).unwrap();
        assert_eq!(back.meshes().unwrap(), meshes);
        // Outside the geometry attributes, nothing changed.
        assert!(again.contains(r#"<Shape><IndexedFaceSet USE="a"/></Shape>"#));
    }

    #[test]
    fn coordinate_use_is_resolved_and_guards_relayout() {
        let text = r#"<X3D><Shape><IndexedFaceSet coordIndex="0 1 2"><Coordinate DEF="c" point="0 0 0 1 0 0 0 1 0"/></IndexedFaceSet></Shape>
<Shape><IndexedFaceSet coordIndex="2 1 0"><Coordinate USE="c"/></IndexedFaceSet></Shape></X3D>"#;
        let doc = Document::parse(text, &LIMITS).unwrap();
        assert_eq!(doc.mesh(1).unwrap().positions(), doc.mesh(0).unwrap().positions());
        let meshes = doc.meshes().unwrap();
        assert!(doc.write(&meshes).is_ok());
        let mut changed = meshes.clone();
        changed[1] = Mesh::from_triangles(meshes[1].positions().to_vec(), vec![0, 2, 1]);
        assert!(matches!(doc.write(&changed), Err(LodError::SharedCoordinate(1))));
        let bad = r#"<X3D><IndexedFaceSet coordIndex="0 1 2"><Coordinate USE="nope"/></IndexedFaceSet></X3D>"#;
        assert!(matches!(Document::parse(bad, &LIMITS), Err(LodError::UnknownUse(_))));
    }

    type Expectation = fn(&LodError) -> bool;

    #[test]
    fn bad_input_is_a_clear_error() {
        let cases: &[(&str, Expectation)] = &[
            ("<X3D><Scene>", |e| matches!(e, LodError::Xml { .. })),
            ("<X3D></Scene></X3D>", |e| matches!(e, LodError::Xml { .. })),
            ("<X3D><Scene/></X3D>", |e| matches!(e, LodError::NoGeometry)),
            (
                r#"<X3D><IndexedFaceSet coordIndex="0 1 9"><Coordinate point="0 0 0 1 0 0 0 1 0"/></IndexedFaceSet></X3D>"#,
                |e| matches!(e, LodError::IndexOutOfRange { index: 9, .. }),
            ),
            (
                r#"<X3D><IndexedFaceSet coordIndex="0 1 2"><Coordinate point="0 0 0 1 0 0 0 1 NaN"/></IndexedFaceSet></X3D>"#,
                |e| matches!(e, LodError::NonFiniteCoordinate { vertex: 2 }),
            ),
            (
                r#"<X3D><IndexedFaceSet coordIndex="0 1 x"><Coordinate point="0 0 0 1 0 0 0 1 0"/></IndexedFaceSet></X3D>"#,
                |e| matches!(e, LodError::BadNumber { attribute: "coordIndex", .. }),
            ),
            (
                r#"<X3D><IndexedFaceSet coordIndex="0 1 2"><Coordinate point="0 0 0 1 0 0 0 1"/></IndexedFaceSet></X3D>"#,
                |e| matches!(e, LodError::RaggedPoints(8)),
            ),
            (
                r#"<X3D><IndexedFaceSet coordIndex="0 1 2 -5"><Coordinate point="0 0 0 1 0 0 0 1 0"/></IndexedFaceSet></X3D>"#,
                |e| matches!(e, LodError::BadNumber { attribute: "coordIndex", .. }) && e.to_string().contains("-5"),
            ),
        ];
        for (text, expected) in cases {
            let error = Document::parse(text, &LIMITS).unwrap_err();
            assert!(expected(&error), "{text}: {error}");
        }
        let tiny = Limits { max_bytes: 10, ..LIMITS };
        assert!(matches!(Document::parse("<X3D><Scene/></X3D>", &tiny), Err(LodError::TooLarge { .. })));
        let few = Limits { max_vertices: 2, ..LIMITS };
        let text =
            r#"<X3D><IndexedFaceSet coordIndex="0 1 2"><Coordinate point="0 0 0 1 0 0 0 1 0"/></IndexedFaceSet></X3D>"#;
        assert!(matches!(Document::parse(text, &few), Err(LodError::TooMany { what: "vertices", .. })));
    }

    /// One shared point list used by many geometry nodes is copied into each node's mesh: the
    /// copies count against the limits, so the document is refused while it is read instead
    /// of after the copies are made.
    #[test]
    fn a_coordinate_shared_by_many_geometries_counts_once_per_geometry_against_the_limits() {
        let shared = |uses: usize| {
            let mut text = String::from(
                r#"<X3D><Scene><Shape><IndexedFaceSet coordIndex="0 1 2 -1"><Coordinate DEF="c" point="0 0 0 1 0 0 0 1 0 1 1 0"/></IndexedFaceSet></Shape>"#,
            );
            for _ in 0..uses {
                text.push_str(
                    r#"<Shape><IndexedFaceSet coordIndex="0 1 2 -1"><Coordinate USE="c"/></IndexedFaceSet></Shape>"#,
                );
            }
            text + "</Scene></X3D>"
        };
        let limits = Limits { max_vertices: 10, ..LIMITS };
        // Two users hold 8 vertices between them; a third makes 12.
        assert_eq!(Document::parse(&shared(1), &limits).unwrap().geometry_count(), 2);
        match Document::parse(&shared(2), &limits) {
            Err(LodError::TooMany { what: "vertices", count: 12, limit: 10 }) => {}
            other => panic!("{other:?}"),
        }
        // Indices add up over the document in the same way: 4 per face set here.
        let limits = Limits { max_indices: 10, ..LIMITS };
        assert!(Document::parse(&shared(1), &limits).is_ok());
        assert!(matches!(Document::parse(&shared(2), &limits), Err(LodError::TooMany { what: "indices", .. })));
    }

    /// A document that is not well-formed XML would be served back as it is: refused instead,
    /// however much of it quick-xml alone reads past.
    #[test]
    fn documents_that_are_not_well_formed_are_refused() {
        let triangle = r#"<Shape><IndexedFaceSet coordIndex="0 1 2"><Coordinate point="0 0 0 1 0 0 0 1 0"/></IndexedFaceSet></Shape>"#;
        let whole = format!("<X3D><Scene>{triangle}</Scene></X3D>");
        assert!(Document::parse(&whole, &LIMITS).is_ok());
        let cases = [
            // Cut off after the Coordinate: every element still open.
            r#"<X3D><Scene><Shape><IndexedFaceSet coordIndex="0 1 2"><Coordinate point="0 0 0 1 0 0 0 1 0"/>"#
                .to_owned(),
            format!("<X3D><Scene>{triangle}</Scene>"),
            format!("<X3D><Scene>{triangle}</Group></X3D>"),
            format!("<X3D><Scene>{triangle}</Scene></X3D><X3D/>"),
            format!("<X3D><Scene>{triangle}</Scene></X3D>text"),
            format!(r#"<X3D><Scene><Transform DEF="a" DEF="b">{triangle}</Transform></Scene></X3D>"#),
            format!(r#"<X3D><Scene><Transform DEF=a>{triangle}</Transform></Scene></X3D>"#),
            format!(r#"<X3D><Scene><WorldInfo title="&nope;"/>{triangle}</Scene></X3D>"#),
            format!(r#"<X3D><Scene><WorldInfo title="&#0;"/>{triangle}</Scene></X3D>"#),
            format!(r#"<X3D><Scene><Text>&nope;</Text>{triangle}</Scene></X3D>"#),
        ];
        for text in &cases {
            match Document::parse(text, &LIMITS) {
                Err(LodError::Xml { .. }) => {}
                other => panic!("{text}: {other:?}"),
            }
        }
        // Predefined and character references are fine.
        let fine = format!(r#"<X3D><Scene><WorldInfo title="a &amp; b &#233;"/>&lt;{triangle}</Scene></X3D>"#);
        assert!(Document::parse(&fine, &LIMITS).is_ok());
    }

    /// Only X3D's own `USE` (and `DEF`) make a node an instance: an attribute of another
    /// namespace that happens to have the local name is not one.
    #[test]
    fn prefixed_attributes_are_not_x3d_attributes() {
        let text = r#"<X3D xmlns:foo="urn:foo"><Scene><Shape><IndexedFaceSet foo:USE="x" coordIndex="0 1 2"><Coordinate foo:USE="y" point="0 0 0 1 0 0 0 1 0"/></IndexedFaceSet></Shape></Scene></X3D>"#;
        let doc = Document::parse(text, &LIMITS).unwrap();
        assert_eq!(doc.geometry_count(), 1);
        assert_eq!(doc.mesh(0).unwrap().face(0), &[0, 1, 2]);
    }

    /// DEF names are `xs:ID`s (NCNames): a model id that starts with a digit or holds other
    /// characters still gives a scene whose DEFs are valid.
    #[test]
    fn scene_def_names_are_ncnames_whatever_the_model_id() {
        let ncname = |n: &str| {
            let mut chars = n.chars();
            chars.next().is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
                && chars.all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '.' | '_'))
        };
        let mesh = Mesh::from_triangles(vec![[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], vec![0, 1, 2]);
        for id in ["3d-cube", "-x", ".x", "a b", "caf\u{e9}", "x&y", ""] {
            let text = scene(&mesh, id, NumberFormat::Fixed(1));
            let defs: Vec<&str> = text.split("DEF=\"").skip(1).map(|t| &t[..t.find('"').unwrap()]).collect();
            assert_eq!(defs.len(), 2, "{text}");
            assert!(defs.iter().all(|d| ncname(d)), "{id:?}: {defs:?}");
            assert_eq!(Document::parse(&text, &LIMITS).unwrap().mesh(0).unwrap(), mesh);
        }
        assert!(
            scene(&mesh, "3d-cube", NumberFormat::Fixed(1)).contains(r#"<Transform DEF="model_3d-cube_TRANSFORM">"#)
        );
    }

    /// Fanning a concave polygon from its first corner draws triangles outside it: with
    /// `convex="false"` a face of more than three corners is refused rather than drawn wrongly,
    /// while triangles, and any polygon of a convex face set, are read as before.
    #[test]
    fn concave_polygons_are_refused_not_fanned() {
        let face_set = |convex: &str, index: &str| {
            format!(
                r#"<X3D><Scene><Shape><IndexedFaceSet{convex} coordIndex="{index}"><Coordinate point="0 0 0 2 0 0 1 1 0 1 2 0"/></IndexedFaceSet></Shape></Scene></X3D>"#
            )
        };
        match Document::parse(&face_set(r#" convex="false""#, "0 1 2 -1 0 1 2 3 -1"), &LIMITS) {
            Err(LodError::ConcavePolygon { face: 1, corners: 4 }) => {}
            other => panic!("{other:?}"),
        }
        let doc = Document::parse(&face_set(r#" convex="false""#, "0 1 2 -1 0 2 3 -1"), &LIMITS).unwrap();
        assert_eq!(doc.mesh(0).unwrap().face_count(), 2);
        for convex in ["", r#" convex="true""#] {
            let doc = Document::parse(&face_set(convex, "0 1 2 3 -1"), &LIMITS).unwrap();
            assert_eq!(doc.mesh(0).unwrap().face(0), &[0, 1, 2, 3]);
        }
    }

    /// The lists are reserved from their text's length, a guess; a short list padded with
    /// whitespace must not reserve more than the limits allow the list to hold.
    #[test]
    fn reservations_stay_within_the_limits() {
        let padded = format!("0 1 2{}", " ".repeat(100_000));
        let limits = Limits { max_vertices: 4, max_indices: 8, ..LIMITS };
        let indices = parse_indices(&padded, GeometryKind::FaceSet, &limits, 0).unwrap();
        assert_eq!(indices, [0, 1, 2]);
        assert!(indices.capacity() <= 8, "{}", indices.capacity());
        let indices = parse_indices(&padded, GeometryKind::FaceSet, &limits, 5).unwrap();
        assert!(indices.capacity() <= 3, "{}", indices.capacity());
        let (points, _) = parse_points(&padded, &limits, 0).unwrap();
        assert_eq!(points, [[0.0, 1.0, 2.0]]);
        assert!(points.capacity() <= 4, "{}", points.capacity());
        let (points, _) = parse_points(&padded, &limits, 3).unwrap();
        assert!(points.capacity() <= 1, "{}", points.capacity());
    }

    #[test]
    fn missing_attributes_are_inserted() {
        let empty = r#"<X3D><IndexedFaceSet><Coordinate/></IndexedFaceSet></X3D>"#;
        // No faces anywhere: nothing to serve.
        assert!(matches!(Document::parse(empty, &LIMITS), Err(LodError::NoGeometry)));
        // Beside a geometry with faces, an empty one can be given a mesh: its attributes are added.
        let text = r#"<X3D><IndexedFaceSet coordIndex="0 1 2"><Coordinate point="0 0 0 1 0 0 0 1 0"/></IndexedFaceSet>
<IndexedFaceSet solid="false"><Coordinate DEF="c2"/></IndexedFaceSet></X3D>"#;
        let doc = Document::parse(text, &LIMITS).unwrap();
        assert_eq!(doc.geometry_count(), 2);
        assert!(doc.mesh(1).unwrap().is_empty());
        let triangle = Mesh::from_triangles(vec![[5.0; 3], [6.0, 5.0, 5.0], [5.0, 6.0, 5.0]], vec![0, 1, 2]);
        let written = doc.write(&[doc.mesh(0).unwrap(), triangle.clone()]).unwrap();
        assert!(written.contains(r#"<IndexedFaceSet coordIndex="0 1 2 -1" solid="false">"#), "{written}");
        assert!(written.contains(r#"<Coordinate point="5 5 5 6 5 5 5 6 5" DEF="c2"/>"#), "{written}");
        assert_eq!(Document::parse(&written, &LIMITS).unwrap().mesh(1).unwrap(), triangle);
    }
}
