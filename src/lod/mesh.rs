//! The in-memory polygon mesh every LOD stage works on.

use super::error::LodError;

/// A polygon mesh: vertex positions and faces that index them.
///
/// Faces are stored flat (`indices`, with `starts[i]..starts[i + 1]` the corners of face `i`) so a
/// mesh of a few hundred thousand faces is three allocations, not one per face. Positions are
/// `f64` because X3D and OBJ files carry decimal text: an `f64` holds any `%.6f` value exactly
/// enough to print it back unchanged, which an `f32` does not for larger magnitudes.
///
/// ```
/// use tower_delta::lod::Mesh;
///
/// let mut mesh = Mesh::new();
/// let a = mesh.push_vertex([0.0, 0.0, 0.0]);
/// let b = mesh.push_vertex([1.0, 0.0, 0.0]);
/// let c = mesh.push_vertex([0.0, 1.0, 0.0]);
/// mesh.push_face(&[a, b, c]);
/// assert_eq!(mesh.face_count(), 1);
/// assert_eq!(mesh.face(0), &[0, 1, 2]);
/// mesh.validate().unwrap();
/// ```
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Mesh {
    positions: Vec<[f64; 3]>,
    indices: Vec<u32>,
    starts: Vec<u32>,
}

impl Mesh {
    /// An empty mesh.
    ///
    /// ```
    /// assert!(tower_delta::lod::Mesh::new().is_empty());
    /// ```
    pub fn new() -> Self {
        Self { positions: Vec::new(), indices: Vec::new(), starts: vec![0] }
    }

    /// A mesh from positions and flat triangle indices (three per face).
    ///
    /// ```
    /// use tower_delta::lod::Mesh;
    /// let mesh = Mesh::from_triangles(vec![[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], vec![0, 1, 2]);
    /// assert_eq!(mesh.triangle_count(), 1);
    /// ```
    pub fn from_triangles(positions: Vec<[f64; 3]>, triangles: Vec<u32>) -> Self {
        let faces = triangles.len() / 3;
        let mut indices = triangles;
        indices.truncate(faces * 3);
        let starts = (0..=faces as u32).map(|f| f * 3).collect();
        Self { positions, indices, starts }
    }

    /// Whether the mesh has no faces.
    ///
    /// ```
    /// assert!(tower_delta::lod::Mesh::new().is_empty());
    /// ```
    pub fn is_empty(&self) -> bool {
        self.face_count() == 0
    }

    /// Adds a vertex and returns its index.
    ///
    /// ```
    /// let mut mesh = tower_delta::lod::Mesh::new();
    /// assert_eq!(mesh.push_vertex([1.0, 2.0, 3.0]), 0);
    /// ```
    pub fn push_vertex(&mut self, position: [f64; 3]) -> u32 {
        self.positions.push(position);
        (self.positions.len() - 1) as u32
    }

    /// Adds a face (a polygon of three or more corners, in counter-clockwise order).
    ///
    /// ```
    /// let mut mesh = tower_delta::lod::Mesh::new();
    /// mesh.push_face(&[0, 1, 2, 3]);
    /// assert_eq!(mesh.face(0).len(), 4);
    /// ```
    pub fn push_face(&mut self, corners: &[u32]) {
        self.indices.extend_from_slice(corners);
        self.starts.push(self.indices.len() as u32);
    }

    /// Replaces the positions, keeping the faces.
    pub(crate) fn set_positions(&mut self, positions: Vec<[f64; 3]>) {
        self.positions = positions;
    }

    /// The vertex positions.
    ///
    /// ```
    /// let mut mesh = tower_delta::lod::Mesh::new();
    /// mesh.push_vertex([1.0, 2.0, 3.0]);
    /// assert_eq!(mesh.positions(), &[[1.0, 2.0, 3.0]]);
    /// ```
    pub fn positions(&self) -> &[[f64; 3]] {
        &self.positions
    }

    /// Number of vertices.
    ///
    /// ```
    /// assert_eq!(tower_delta::lod::Mesh::new().vertex_count(), 0);
    /// ```
    pub fn vertex_count(&self) -> usize {
        self.positions.len()
    }

    /// Number of faces (polygons).
    ///
    /// ```
    /// assert_eq!(tower_delta::lod::Mesh::new().face_count(), 0);
    /// ```
    pub fn face_count(&self) -> usize {
        self.starts.len().saturating_sub(1)
    }

    /// Number of triangles the faces make when fanned.
    ///
    /// ```
    /// let mut mesh = tower_delta::lod::Mesh::new();
    /// mesh.push_face(&[0, 1, 2, 3]);
    /// assert_eq!(mesh.triangle_count(), 2);
    /// ```
    pub fn triangle_count(&self) -> usize {
        self.faces().map(|f| f.len().saturating_sub(2)).sum()
    }

    /// The corners of face `i`.
    ///
    /// # Panics
    /// If `i >= self.face_count()`.
    ///
    /// ```
    /// let mut mesh = tower_delta::lod::Mesh::new();
    /// mesh.push_face(&[2, 1, 0]);
    /// assert_eq!(mesh.face(0), &[2, 1, 0]);
    /// ```
    pub fn face(&self, i: usize) -> &[u32] {
        &self.indices[self.starts[i] as usize..self.starts[i + 1] as usize]
    }

    /// The faces in order.
    ///
    /// ```
    /// let mut mesh = tower_delta::lod::Mesh::new();
    /// mesh.push_face(&[0, 1, 2]);
    /// mesh.push_face(&[2, 1, 3]);
    /// assert_eq!(mesh.faces().count(), 2);
    /// ```
    pub fn faces(&self) -> impl DoubleEndedIterator<Item = &[u32]> + ExactSizeIterator + '_ {
        self.starts.windows(2).map(|w| &self.indices[w[0] as usize..w[1] as usize])
    }

    /// The faces fanned into triangles, as index triples.
    ///
    /// ```
    /// let mut mesh = tower_delta::lod::Mesh::new();
    /// mesh.push_face(&[0, 1, 2, 3]);
    /// assert_eq!(mesh.triangles().collect::<Vec<_>>(), vec![[0, 1, 2], [0, 2, 3]]);
    /// ```
    pub fn triangles(&self) -> impl Iterator<Item = [u32; 3]> + '_ {
        self.faces().flat_map(|f| (2..f.len()).map(move |k| [f[0], f[k - 1], f[k]]))
    }

    /// Whether every face is a triangle.
    ///
    /// ```
    /// let mut mesh = tower_delta::lod::Mesh::new();
    /// mesh.push_face(&[0, 1, 2]);
    /// assert!(mesh.is_triangulated());
    /// ```
    pub fn is_triangulated(&self) -> bool {
        self.indices.len() == 3 * self.face_count()
    }

    /// The mesh with every polygon fanned into triangles.
    ///
    /// ```
    /// let mut mesh = tower_delta::lod::Mesh::new();
    /// mesh.push_face(&[0, 1, 2, 3]);
    /// assert_eq!(mesh.triangulated().face_count(), 2);
    /// ```
    pub fn triangulated(&self) -> Mesh {
        if self.is_triangulated() {
            return self.clone();
        }
        let triangles = self.triangles().flatten().collect();
        Mesh::from_triangles(self.positions.clone(), triangles)
    }

    /// Checks that the mesh is usable: at least one face, every face has three or more corners,
    /// every index is in range, every coordinate is finite.
    ///
    /// ```
    /// let mut mesh = tower_delta::lod::Mesh::new();
    /// mesh.push_vertex([0.0; 3]);
    /// mesh.push_face(&[0, 0, 7]);
    /// assert!(mesh.validate().is_err());
    /// ```
    pub fn validate(&self) -> Result<(), LodError> {
        if self.is_empty() {
            return Err(LodError::NoGeometry);
        }
        if let Some(i) = self.positions.iter().position(|p| p.iter().any(|c| !c.is_finite())) {
            return Err(LodError::NonFiniteCoordinate { vertex: i });
        }
        for (face, corners) in self.faces().enumerate() {
            if corners.len() < 3 {
                return Err(LodError::DegenerateFace { face, corners: corners.len() });
            }
            if let Some(&index) = corners.iter().find(|&&i| i as usize >= self.positions.len()) {
                return Err(LodError::IndexOutOfRange { face, index, vertices: self.positions.len() });
            }
        }
        Ok(())
    }

    /// The axis-aligned bounding box `(min, max)` of the positions, or `None` for no vertices.
    ///
    /// ```
    /// let mut mesh = tower_delta::lod::Mesh::new();
    /// mesh.push_vertex([0.0, -1.0, 2.0]);
    /// mesh.push_vertex([1.0, 1.0, 0.0]);
    /// assert_eq!(mesh.bounds(), Some(([0.0, -1.0, 0.0], [1.0, 1.0, 2.0])));
    /// ```
    pub fn bounds(&self) -> Option<([f64; 3], [f64; 3])> {
        let first = *self.positions.first()?;
        Some(self.positions.iter().fold((first, first), |(mut lo, mut hi), p| {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
            (lo, hi)
        }))
    }
}
