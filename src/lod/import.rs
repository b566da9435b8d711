//! Reading a mesh from a file of any of the formats we take: X3D, OBJ (with tobj) and PLY (with
//! ply-rs), chosen by extension.
//!
//! ```no_run
//! use tower_delta::lod::import::{read_mesh_file, MeshFile};
//! use tower_delta::lod::x3d::Limits;
//!
//! let file: MeshFile = read_mesh_file("bunny.obj".as_ref(), &Limits::default())?;
//! println!("{} faces", file.mesh.face_count());
//! # Ok::<(), tower_delta::lod::LodError>(())
//! ```

use std::io::{BufReader, Read};
use std::path::Path;

use ply_rs_bw::parser::{Parser, Reader};
use ply_rs_bw::ply::{Property, PropertyAccess, PropertyAccessResult};

use super::number::NumberFormat;
use super::x3d::{Document, Limits};
use super::{LodError, Mesh};

/// A mesh read from a file, with what is needed to write it back faithfully.
#[derive(Clone, Debug)]
pub struct MeshFile {
    /// All geometry of the file as one mesh (an X3D document's geometry nodes, an OBJ file's
    /// objects, concatenated).
    pub mesh: Mesh,
    /// The X3D document, when the file was X3D, so LODs can be written back into it.
    pub document: Option<Document>,
    /// The number format that prints the file's coordinates exactly.
    pub format: NumberFormat,
}

/// The formats [`read_mesh_file`] takes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MeshFormat {
    /// X3D, XML encoding (`.x3d`).
    X3d,
    /// Wavefront OBJ (`.obj`).
    Obj,
    /// Stanford PLY, ASCII or binary (`.ply`).
    Ply,
}

impl MeshFormat {
    /// The format a file name's extension names, case-insensitively.
    ///
    /// ```
    /// use tower_delta::lod::import::MeshFormat;
    /// assert_eq!(MeshFormat::of("lod030.X3D".as_ref()), Some(MeshFormat::X3d));
    /// assert_eq!(MeshFormat::of("notes.txt".as_ref()), None);
    /// ```
    pub fn of(path: &Path) -> Option<MeshFormat> {
        let ext = path.extension()?.to_str()?.to_ascii_lowercase();
        match ext.as_str() {
            "x3d" => Some(MeshFormat::X3d),
            "obj" => Some(MeshFormat::Obj),
            "ply" => Some(MeshFormat::Ply),
            _ => None,
        }
    }
}

/// Reads a mesh file; errors name the file.
///
/// The file size is checked against `limits.max_bytes` before it is read.
pub fn read_mesh_file(path: &Path, limits: &Limits) -> Result<MeshFile, LodError> {
    read(path, limits).map_err(|e| e.in_file(path))
}

fn read(path: &Path, limits: &Limits) -> Result<MeshFile, LodError> {
    // A file that is not there is that, whatever its name says about its format.
    let size = std::fs::metadata(path)?.len();
    let format = MeshFormat::of(path)
        .ok_or_else(|| LodError::UnknownFormat(path.extension().and_then(|e| e.to_str()).unwrap_or("").to_owned()))?;
    limits.check_bytes("the file", size)?;
    let mut bytes = Vec::with_capacity(size as usize);
    // `take` guards against a file that grows between the check and the read.
    std::fs::File::open(path)?.take(limits.max_bytes + 1).read_to_end(&mut bytes)?;
    limits.check_bytes("the file", bytes.len() as u64)?;
    read_mesh_bytes(&bytes, format, limits)
}

/// Reads a mesh from bytes in the given format (what an upload handler has).
///
/// ```
/// use tower_delta::lod::import::{read_mesh_bytes, MeshFormat};
/// use tower_delta::lod::x3d::Limits;
///
/// let obj = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n";
/// let file = read_mesh_bytes(obj, MeshFormat::Obj, &Limits::default()).unwrap();
/// assert_eq!(file.mesh.face(0), &[0, 1, 2]);
/// ```
pub fn read_mesh_bytes(bytes: &[u8], format: MeshFormat, limits: &Limits) -> Result<MeshFile, LodError> {
    limits.check_bytes("the input", bytes.len() as u64)?;
    let file = match format {
        MeshFormat::X3d => {
            let text = std::str::from_utf8(bytes)
                .map_err(|e| LodError::Xml { position: e.valid_up_to() as u64, message: "not UTF-8".into() })?;
            let document = Document::parse(text, limits)?;
            let mesh = document.combined()?;
            MeshFile { mesh, format: document.number_format(), document: Some(document) }
        }
        MeshFormat::Obj => {
            let mesh = read_obj(&obj_geometry(bytes, limits)?)?;
            MeshFile { format: NumberFormat::for_values(mesh.positions()), mesh, document: None }
        }
        MeshFormat::Ply => {
            let mesh = read_ply(bytes, limits)?;
            MeshFile { format: NumberFormat::for_values(mesh.positions()), mesh, document: None }
        }
    };
    check_counts(&file.mesh, limits)?;
    file.mesh.validate()?;
    Ok(file)
}

fn check_counts(mesh: &Mesh, limits: &Limits) -> Result<(), LodError> {
    if mesh.vertex_count() > limits.max_vertices {
        return Err(LodError::TooMany { what: "vertices", count: mesh.vertex_count(), limit: limits.max_vertices });
    }
    Ok(())
}

/// One mesh holding all of `meshes`, indices offset.
pub(crate) fn concatenate(meshes: &[Mesh]) -> Result<Mesh, LodError> {
    if let [one] = meshes {
        return Ok(one.clone());
    }
    concatenate_parts(meshes.iter().map(|m| (m.positions(), m)))
}

/// One mesh of the points and faces of each part (faces taken from the second, whose own
/// points are ignored), indices offset. A mesh indexes with `u32`: a total past that is refused
/// rather than wrapped into indices naming the wrong vertices.
pub(crate) fn concatenate_parts<'a>(
    parts: impl Iterator<Item = (&'a [[f64; 3]], &'a Mesh)> + Clone,
) -> Result<Mesh, LodError> {
    let too_many = |what, count| LodError::TooMany { what, count, limit: u32::MAX as usize };
    let (vertices, corners) = parts.clone().fold((0usize, 0usize), |(v, c), (positions, faces)| {
        (v.saturating_add(positions.len()), c.saturating_add(faces.faces().map(<[u32]>::len).sum()))
    });
    if vertices > u32::MAX as usize {
        return Err(too_many("vertices", vertices));
    }
    if corners > u32::MAX as usize {
        return Err(too_many("indices", corners));
    }
    let mut out = Mesh::new();
    let mut corners = Vec::new();
    for (positions, faces) in parts {
        let offset = u32::try_from(out.vertex_count()).map_err(|_| too_many("vertices", out.vertex_count()))?;
        for &p in positions {
            out.push_vertex(p);
        }
        for face in faces.faces() {
            corners.clear();
            for &i in face {
                corners.push(
                    i.checked_add(offset)
                        .ok_or_else(|| too_many("vertices", (i as usize).saturating_add(offset as usize)))?,
                );
            }
            out.push_face(&corners);
        }
    }
    Ok(out)
}

/// The OBJ text as tobj is given it: only what builds positions and faces.
///
/// Texture coordinates and normals are not used, and tobj computes `vt * 2 + 1` and
/// `vn * 3 + 2` unchecked from the indices a face names, which overflows (a panic where
/// overflow checks are on) for a crafted one: their lines, and the `/vt/vn` parts of face
/// corners, are left out. The vertex index of each corner is checked against the file's
/// vertices and written absolute, so tobj only ever sees indices of vertices that exist.
///
/// The limits are applied here, before tobj builds anything: vertices counted first, and
/// indices (corners plus one a face, as an X3D `coordIndex` counts them) as faces are read.
fn obj_geometry(bytes: &[u8], limits: &Limits) -> Result<String, LodError> {
    let text =
        std::str::from_utf8(bytes).map_err(|e| LodError::Obj(format!("not UTF-8 at byte {}", e.valid_up_to())))?;
    let vertices = text.lines().filter(|l| l.split_whitespace().next() == Some("v")).count();
    limits.add_vertices(&mut 0, vertices)?;
    let mut indices = 0usize;
    let mut out = String::with_capacity(text.len());
    // Vertices so far: a negative index counts back from the last of them.
    let mut seen = 0usize;
    for (n, line) in text.lines().enumerate() {
        let mut words = line.split_whitespace();
        match words.next() {
            Some("vt" | "vn") => continue,
            Some("v") => seen += 1,
            Some(key @ ("f" | "l")) => {
                limits.add_indices(&mut indices, words.clone().count() + 1)?;
                out.push_str(key);
                for corner in words {
                    let vertex = corner.split('/').next().unwrap_or(corner);
                    let index = obj_index(vertex, seen, vertices).ok_or_else(|| {
                        LodError::Obj(format!(
                            "line {}: face corner {:?} names no vertex (there are {vertices})",
                            n + 1,
                            corner.chars().take(40).collect::<String>()
                        ))
                    })?;
                    out.push(' ');
                    out.push_str(&index.to_string());
                }
                out.push('\n');
                continue;
            }
            _ => {}
        }
        out.push_str(line);
        out.push('\n');
    }
    Ok(out)
}

/// The 1-based absolute index an OBJ vertex reference names, if that vertex exists: positive
/// counts from the file's first vertex, negative back from the last one read so far.
fn obj_index(text: &str, seen: usize, vertices: usize) -> Option<usize> {
    let value: i64 = text.parse().ok()?;
    if value > 0 {
        usize::try_from(value).ok().filter(|&i| i <= vertices)
    } else {
        let back = usize::try_from(value.unsigned_abs()).ok().filter(|&b| b > 0)?;
        seen.checked_sub(back).map(|i| i + 1)
    }
}

fn read_obj(text: &str) -> Result<Mesh, LodError> {
    let mut reader = BufReader::new(text.as_bytes());
    let options = tobj::LoadOptions { triangulate: false, single_index: false, ..Default::default() };
    // Materials do not change geometry; an OBJ's mtllib is not ours to open.
    let (models, _materials) = tobj::load_obj_buf(&mut reader, &options, |_| Err(tobj::LoadError::OpenFileFailed))
        .map_err(|e| LodError::Obj(e.to_string()))?;
    let mut meshes = Vec::with_capacity(models.len());
    for model in models {
        let m = model.mesh;
        if m.positions.len() % 3 != 0 {
            return Err(LodError::Obj("a vertex with fewer than 3 coordinates".into()));
        }
        let positions: Vec<[f64; 3]> = m.positions.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
        let mut mesh = if m.face_arities.is_empty() {
            Mesh::from_triangles(positions, m.indices)
        } else {
            let mut mesh = Mesh::new();
            mesh.set_positions(positions);
            let mut at = 0usize;
            for &arity in &m.face_arities {
                let end = at + arity as usize;
                let face = m.indices.get(at..end).ok_or_else(|| LodError::Obj("face list ends early".into()))?;
                if face.len() >= 3 {
                    mesh.push_face(face);
                }
                at = end;
            }
            mesh
        };
        if mesh.face_count() > 0 {
            mesh.validate()?;
            meshes.push(std::mem::take(&mut mesh));
        }
    }
    if meshes.is_empty() {
        return Err(LodError::NoGeometry);
    }
    concatenate(&meshes)
}

/// A PLY vertex as read: its position, nothing else.
struct PlyVertex([Option<f64>; 3]);

impl PropertyAccess for PlyVertex {
    fn new() -> Self {
        PlyVertex([None; 3])
    }

    fn set_property(&mut self, name: &str, property: Property) -> PropertyAccessResult {
        let axis = match name {
            "x" => 0,
            "y" => 1,
            "z" => 2,
            _ => return PropertyAccessResult::Ignored,
        };
        self.0[axis] = scalar(&property);
        PropertyAccessResult::Set
    }
}

/// A PLY face as read: its corner list, if it has one of non-negative integers.
enum PlyFace {
    NoList,
    NotIndices,
    Corners(Vec<u32>),
}

impl PropertyAccess for PlyFace {
    fn new() -> Self {
        PlyFace::NoList
    }

    fn set_property(&mut self, name: &str, property: Property) -> PropertyAccessResult {
        if name != "vertex_indices" && name != "vertex_index" {
            return PropertyAccessResult::Ignored;
        }
        let mut corners = Vec::new();
        *self = if list_into(&property, &mut corners) { PlyFace::Corners(corners) } else { PlyFace::NotIndices };
        PropertyAccessResult::Set
    }
}

/// Any other element (edges, materials, ...): read past, kept as nothing.
struct Skipped;

impl PropertyAccess for Skipped {
    fn new() -> Self {
        Skipped
    }
}

/// Reads a PLY file into typed vertices and faces. The header is checked before any payload
/// is read: ply-rs reads an element with no properties without consuming input, so a header
/// claiming 2^64 of them would loop (and allocate) forever on a 90-byte file, and element
/// counts beyond what the file or the limits can hold are refused the same way.
fn read_ply(bytes: &[u8], limits: &Limits) -> Result<Mesh, LodError> {
    fn ply_error(e: impl std::fmt::Display) -> LodError {
        LodError::Ply(e.to_string())
    }
    let mut reader = Reader::new(BufReader::new(bytes));
    let header = Parser::<Skipped>::new().read_header(&mut reader).map_err(ply_error)?;
    for element in header.elements.values() {
        let (name, count) = (&element.name, element.count);
        if count > 0 && element.properties.is_empty() {
            return Err(LodError::Ply(format!("element {name:?} has {count} entries but no properties")));
        }
        // Every entry takes at least a byte (a value, or a separator) of the file.
        if count > bytes.len() {
            return Err(LodError::Ply(format!(
                "element {name:?} claims {count} entries, more than the file's {} bytes can hold",
                bytes.len()
            )));
        }
        if name == "vertex" && count > limits.max_vertices {
            return Err(LodError::TooMany { what: "vertices", count, limit: limits.max_vertices });
        }
        if name == "face" && count > limits.max_indices {
            return Err(LodError::TooMany { what: "faces", count, limit: limits.max_indices });
        }
    }
    let (mut vertices, mut faces) = (None, None);
    for element in header.elements.values() {
        match element.name.as_str() {
            "vertex" => {
                vertices = Some(
                    Parser::<PlyVertex>::new()
                        .read_payload_for_element(&mut reader, element, &header)
                        .map_err(ply_error)?,
                )
            }
            "face" => {
                faces = Some(
                    Parser::<PlyFace>::new()
                        .read_payload_for_element(&mut reader, element, &header)
                        .map_err(ply_error)?,
                )
            }
            _ => {
                Parser::<Skipped>::new().read_payload_for_element(&mut reader, element, &header).map_err(ply_error)?;
            }
        }
    }
    let vertices = vertices.ok_or_else(|| LodError::Ply("no vertex element".into()))?;
    let mut mesh = Mesh::new();
    for (i, PlyVertex(position)) in vertices.into_iter().enumerate() {
        let axis = |k: usize, key: &str| -> Result<f64, LodError> {
            position[k].ok_or_else(|| LodError::Ply(format!("vertex {i} has no numeric {key}")))
        };
        mesh.push_vertex([axis(0, "x")?, axis(1, "y")?, axis(2, "z")?]);
    }
    let faces = faces.ok_or_else(|| LodError::Ply("no face element".into()))?;
    for (i, face) in faces.into_iter().enumerate() {
        match face {
            PlyFace::NoList => return Err(LodError::Ply(format!("face {i} has no vertex_indices"))),
            PlyFace::NotIndices => {
                return Err(LodError::Ply(format!("face {i}: vertex_indices is not a list of non-negative integers")));
            }
            PlyFace::Corners(corners) if corners.len() >= 3 => mesh.push_face(&corners),
            PlyFace::Corners(_) => {}
        }
    }
    Ok(mesh)
}

fn scalar(p: &Property) -> Option<f64> {
    Some(match *p {
        Property::Char(v) => f64::from(v),
        Property::UChar(v) => f64::from(v),
        Property::Short(v) => f64::from(v),
        Property::UShort(v) => f64::from(v),
        Property::Int(v) => f64::from(v),
        Property::UInt(v) => f64::from(v),
        // The shortest decimal that reads back as this f32 is what the author wrote (or as
        // close as the file allows), so print that rather than the f32's long binary expansion.
        Property::Float(v) => format!("{v}").parse().ok()?,
        Property::Double(v) => v,
        _ => return None,
    })
}

fn list_into(p: &Property, out: &mut Vec<u32>) -> bool {
    fn push<T: Copy + TryInto<u32>>(values: &[T], out: &mut Vec<u32>) -> bool {
        for &v in values {
            match v.try_into() {
                Ok(v) => out.push(v),
                Err(_) => return false,
            }
        }
        true
    }
    match p {
        Property::ListChar(v) => push(v, out),
        Property::ListUChar(v) => push(v, out),
        Property::ListShort(v) => push(v, out),
        Property::ListUShort(v) => push(v, out),
        Property::ListInt(v) => push(v, out),
        Property::ListUInt(v) => push(v, out),
        _ => false,
    }
}
