//! Continuous levels of detail: a progressive mesh whose LODs cost little to move between.
//!
//! [`ProgressiveMesh::build`] simplifies a mesh edge by edge in the order of the Garland–Heckbert
//! quadric error metric (*Surface Simplification Using Quadric Error Metrics*, 1997) and records
//! the sequence; [`ProgressiveMesh::extract`] then cuts a LOD at any fraction of the faces in one
//! pass over them.
//!
//! The collapses are *half-edge* collapses: a vertex merges into one of its neighbours, which
//! keeps its position. No position is ever computed, so every coordinate of every LOD is an
//! original one, bit for bit, and prints as the same text. The layout is chosen for small deltas
//! between LODs:
//!
//! - vertices are numbered in reverse collapse order, so the LOD with `n` vertices uses exactly the
//!   first `n` positions: a lower LOD's point list is a prefix of every higher LOD's;
//! - faces are numbered by the vertex count at which they appear, so a lower LOD's face list is a
//!   prefix of a higher LOD's except for the faces around the vertices split in between;
//! - every face keeps its winding and starts, in the first LOD that has it, at its smallest
//!   index; later LODs keep that rotation, so a vertex split rewrites only the corner it moves
//!   and an unchanged face is unchanged text.
//!
//! Open borders (holes, cut edges) are kept: a border vertex only ever slides along its border
//! into another border vertex, and constraint planes through the border edges price that move.
//!
//! ```
//! use tower_delta::lod::{Mesh, ProgressiveMesh};
//!
//! // A 9 × 9 grid of quads over a bowl.
//! let mut mesh = Mesh::new();
//! for j in 0..10 {
//!     for i in 0..10 {
//!         let (x, y) = (f64::from(i) - 4.5, f64::from(j) - 4.5);
//!         mesh.push_vertex([x, y, 0.05 * (x * x + y * y)]);
//!     }
//! }
//! for j in 0..9 {
//!     for i in 0..9 {
//!         let v = j * 10 + i;
//!         mesh.push_face(&[v, v + 1, v + 11, v + 10]);
//!     }
//! }
//! let progressive = ProgressiveMesh::build(&mesh)?;
//! let [low, high] = [0.3, 0.6].map(|ratio| progressive.extract(ratio));
//! assert!(low.mesh.face_count() <= 48 && high.mesh.face_count() <= 97);
//! // The lower LOD's points are a prefix of the higher LOD's.
//! assert_eq!(low.mesh.positions(), &high.mesh.positions()[..low.vertices]);
//! // Fewer vertices, more collapses behind it: the error estimate never shrinks.
//! assert!(low.error >= high.error);
//! # Ok::<(), tower_delta::lod::LodError>(())
//! ```

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use super::error::LodError;
use super::mesh::Mesh;
use super::morton::Morton;
use super::vector::{Point, cross, dot, length, scale, sub};

/// Weight of a border edge's constraint plane per squared edge length. Face planes weigh their
/// area, about half a squared edge, so pulling a border off its line costs two hundred times
/// what bending the surface by as much does: borders (holes, cuts) are where a LOD shows its
/// error most, against the background. On the bunny, weights from 30 to 1000 give the same
/// distances; 1 and 10 let the holes' outlines carry the largest error of the 30 % LOD.
const BORDER_WEIGHT: f64 = 100.0;
/// A collapse may turn no face's normal by more than about 78° (cosine 0.2). A plain sign test
/// rejects only outright flips and lets faces fold nearly edge-on, which shades as a crease.
const MIN_NORMAL_COSINE: f64 = 0.2;
/// A face whose corner angle has a sine below this is degenerate: a sliver with no area to speak
/// of, which renders as a crack.
const MIN_SINE: f64 = 1e-10;

/// A mesh simplified into a sequence of half-edge collapses, from which a level of detail at any
/// face count is cut in one pass (see the [module documentation](self)).
///
/// Vertices no face uses and faces with a repeated corner are dropped when building; polygons are
/// fanned into triangles.
///
/// ```
/// use tower_delta::lod::{Mesh, ProgressiveMesh};
///
/// // An octahedron: six vertices, eight faces.
/// let positions = vec![
///     [1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0],
///     [0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0],
/// ];
/// let triangles = vec![0, 2, 4, 2, 1, 4, 1, 3, 4, 3, 0, 4, 2, 0, 5, 1, 2, 5, 3, 1, 5, 0, 3, 5];
/// let progressive = ProgressiveMesh::build(&Mesh::from_triangles(positions, triangles))?;
/// assert_eq!((progressive.vertex_count(), progressive.face_count()), (6, 8));
/// // The simplest LOD of a closed surface is a tetrahedron.
/// assert_eq!(progressive.extract(0.0).mesh.face_count(), 4);
/// # Ok::<(), tower_delta::lod::LodError>(())
/// ```
#[derive(Clone, Debug, PartialEq)]
pub struct ProgressiveMesh {
    /// Original positions in reverse collapse order.
    positions: Vec<Point>,
    /// The vertex each vertex collapsed into (always a smaller index); a base vertex is its own.
    parents: Vec<u32>,
    /// The full mesh's triangles in full-LOD indices, in order of appearance.
    faces: Vec<[u32; 3]>,
    /// Vertices of the smallest LOD, the ones no collapse removed.
    base: usize,
    /// `face_counts[n - base]`: the faces of the LOD with `n` vertices, a prefix of `faces`.
    face_counts: Vec<u32>,
    /// `errors[n - base]`: the error estimate of the LOD with `n` vertices.
    errors: Vec<f64>,
    /// `appear[f]`: the vertex count from which face `f` exists.
    appear: Vec<u32>,
    /// `appearing[f]`: face `f`'s corners in the first LOD that has it (same corner order as
    /// `faces[f]`).
    appearing: Vec<[u32; 3]>,
    /// Vertex counts at which the layout is exactly a prefix (the listed LODs, and the full
    /// mesh); see [`ProgressiveMesh::banded`].
    bands: Vec<u32>,
    /// `labels[i]`: the index vertex `i` (in collapse order) prints as.
    labels: Vec<u32>,
    /// `inverse[labels[i]] == i`.
    inverse: Vec<u32>,
}

/// One level of detail cut from a [`ProgressiveMesh`].
///
/// ```
/// use tower_delta::lod::{Mesh, ProgressiveMesh};
///
/// let positions = vec![[0.0; 3], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]];
/// let square = Mesh::from_triangles(positions, vec![0, 1, 2, 0, 2, 3]);
/// let lod = ProgressiveMesh::build(&square)?.extract(1.0);
/// assert_eq!((lod.vertices, lod.mesh.face_count(), lod.error), (4, 2, 0.0));
/// # Ok::<(), tower_delta::lod::LodError>(())
/// ```
#[derive(Clone, Debug, PartialEq)]
pub struct ProgressiveLod {
    /// The LOD: the first [`vertices`](Self::vertices) positions of the full order and the
    /// triangles among them.
    pub mesh: Mesh,
    /// How many vertices the LOD has (the length of its position prefix).
    pub vertices: usize,
    /// Estimated geometric error, in the model's length units; 0 for the full mesh and never
    /// smaller for a lower LOD.
    ///
    /// Each collapse merges the removed vertex's quadric (the planes of the original faces it
    /// stood for, weighted by their areas) into the vertex that stays. The collapse's error is
    /// `sqrt(Q(p) / A)`: the area-weighted RMS distance from the staying vertex `p` to all the
    /// original face planes it now stands for. This is the largest such error over the collapses
    /// performed to reach the LOD. It is an estimate of typical deviation, not a bound: the
    /// Hausdorff distance ([`distance::hausdorff`](super::distance::hausdorff)) is larger, about
    /// twice as large on the Stanford bunny at every ratio from 30 % to 90 %.
    pub error: f64,
}

impl ProgressiveMesh {
    /// Builds the collapse sequence of `mesh`, after fanning its polygons into triangles.
    ///
    /// # Errors
    /// Whatever [`Mesh::validate`] reports, [`LodError::NoGeometry`] when every face has a repeated
    /// corner, and [`LodError::TooMany`] for more triangles than 32-bit indices can lay out.
    ///
    /// ```
    /// use tower_delta::lod::{LodError, Mesh, ProgressiveMesh};
    ///
    /// let square = Mesh::from_triangles(
    ///     vec![[0.0; 3], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]],
    ///     vec![0, 1, 2, 0, 2, 3],
    /// );
    /// assert_eq!(ProgressiveMesh::build(&square)?.face_count(), 2);
    /// assert!(matches!(ProgressiveMesh::build(&Mesh::new()), Err(LodError::NoGeometry)));
    /// # Ok::<(), LodError>(())
    /// ```
    pub fn build(mesh: &Mesh) -> Result<ProgressiveMesh, LodError> {
        mesh.validate()?;
        let limit = u32::MAX as usize / 3;
        let triangles: Vec<[u32; 3]> = mesh.triangles().filter(|&[a, b, c]| a != b && b != c && c != a).collect();
        if triangles.is_empty() {
            return Err(LodError::NoGeometry);
        }
        if triangles.len() > limit {
            return Err(LodError::TooMany { what: "triangles", count: triangles.len(), limit });
        }
        let mut simplifier = Simplifier::new(mesh.positions(), triangles);
        // Measured: about 185 units per triangle on the bunny, Suzanne and a UV sphere with
        // poles of valence 512; a 20,000-corner polygon (one vertex of valence 19,999 once
        // fanned) took minutes. Ten times the normal cost is refused as an error.
        let budget = (triangles_len(&simplifier) as u64).saturating_mul(WORK_PER_TRIANGLE).saturating_add(WORK_BASE);
        if !simplifier.run(budget) {
            return Err(LodError::TooIrregular { triangles: triangles_len(&simplifier) });
        }
        Ok(simplifier.layout(mesh.positions()))
    }

    /// Number of triangles of the full mesh (the LOD at ratio 1).
    ///
    /// ```
    /// use tower_delta::lod::{Mesh, ProgressiveMesh};
    ///
    /// let mut quad = Mesh::new();
    /// for p in [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]] {
    ///     quad.push_vertex(p);
    /// }
    /// quad.push_face(&[0, 1, 2, 3]);
    /// assert_eq!(ProgressiveMesh::build(&quad)?.face_count(), 2);
    /// # Ok::<(), tower_delta::lod::LodError>(())
    /// ```
    pub fn face_count(&self) -> usize {
        self.faces.len()
    }

    /// Number of vertices of the full mesh (the vertices faces use).
    ///
    /// ```
    /// use tower_delta::lod::{Mesh, ProgressiveMesh};
    ///
    /// // The fourth vertex is used by no face, so it is not part of the progressive mesh.
    /// let positions = vec![[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [5.0, 5.0, 5.0]];
    /// let mesh = Mesh::from_triangles(positions, vec![0, 1, 2]);
    /// assert_eq!(ProgressiveMesh::build(&mesh)?.vertex_count(), 3);
    /// # Ok::<(), tower_delta::lod::LodError>(())
    /// ```
    pub fn vertex_count(&self) -> usize {
        self.positions.len()
    }

    /// The LOD with the most vertices whose face count is at most `ratio` of
    /// [`face_count`](Self::face_count) (rounded down), or the smallest LOD when even that has
    /// more faces. `ratio` is clamped to `[0, 1]`; NaN counts as 1.
    ///
    /// Takes one pass over the vertices and one over the LOD's faces.
    ///
    /// ```
    /// use tower_delta::lod::{Mesh, ProgressiveMesh};
    ///
    /// let mut mesh = Mesh::new();
    /// for j in 0..8 {
    ///     for i in 0..8 {
    ///         mesh.push_vertex([f64::from(i), f64::from(j), f64::from(i * j % 3)]);
    ///     }
    /// }
    /// for j in 0..7 {
    ///     for i in 0..7 {
    ///         let v = j * 8 + i;
    ///         mesh.push_face(&[v, v + 1, v + 9, v + 8]);
    ///     }
    /// }
    /// let progressive = ProgressiveMesh::build(&mesh)?;
    /// let lod = progressive.extract(0.25);
    /// assert!(lod.mesh.face_count() <= 98 / 4 && lod.mesh.face_count() >= 98 / 4 - 2);
    /// assert_eq!(progressive.extract(2.0).mesh.face_count(), 98);
    /// # Ok::<(), tower_delta::lod::LodError>(())
    /// ```
    pub fn extract(&self, ratio: f64) -> ProgressiveLod {
        self.with_vertices(self.vertices_at(ratio))
    }

    /// How many vertices [`extract`](Self::extract) gives at `ratio`: what decides its
    /// bytes, so two ratios with the same count cut the same LOD (a collapse removes two
    /// faces at a time, so neighbouring face targets often do).
    ///
    /// ```
    /// use tower_delta::lod::{Mesh, ProgressiveMesh};
    ///
    /// let mut mesh = Mesh::new();
    /// for j in 0..6 {
    ///     for i in 0..6 {
    ///         mesh.push_vertex([f64::from(i), f64::from(j), f64::from((i * j) % 3)]);
    ///     }
    /// }
    /// for j in 0..5 {
    ///     for i in 0..5 {
    ///         let v = j * 6 + i;
    ///         mesh.push_face(&[v, v + 1, v + 7, v + 6]);
    ///     }
    /// }
    /// let progressive = ProgressiveMesh::build(&mesh)?;
    /// assert_eq!(progressive.vertices_at(1.0), 36);
    /// assert_eq!(progressive.extract(0.5).vertices, progressive.vertices_at(0.5));
    /// # Ok::<(), tower_delta::lod::LodError>(())
    /// ```
    pub fn vertices_at(&self, ratio: f64) -> usize {
        let ratio = if ratio.is_nan() { 1.0 } else { ratio.clamp(0.0, 1.0) };
        // The slack absorbs products like 0.7 × 100 = 70.00000000000001 or 0.29 × 100 =
        // 28.999999999999996, which would otherwise round to a face more or less than meant.
        let target = ratio * self.faces.len() as f64 + 1e-6;
        self.vertices_for_faces(target.floor() as usize)
    }

    fn vertices_for_faces(&self, faces: usize) -> usize {
        let fitting = self.face_counts.partition_point(|&count| count as usize <= faces);
        (self.base + fitting.saturating_sub(1)).clamp(self.base, self.positions.len())
    }

    /// The LOD with the most vertices that has at most `faces` faces, or the smallest LOD when
    /// even that has more.
    ///
    /// ```
    /// use tower_delta::lod::{Mesh, ProgressiveMesh};
    ///
    /// let mut mesh = Mesh::new();
    /// for j in 0..6 {
    ///     for i in 0..6 {
    ///         mesh.push_vertex([f64::from(i), f64::from(j), f64::from((i + j) % 2)]);
    ///     }
    /// }
    /// for j in 0..5 {
    ///     for i in 0..5 {
    ///         let v = j * 6 + i;
    ///         mesh.push_face(&[v, v + 1, v + 7, v + 6]);
    ///     }
    /// }
    /// let progressive = ProgressiveMesh::build(&mesh)?;
    /// let lod = progressive.extract_faces(30);
    /// assert!(lod.mesh.face_count() <= 30 && lod.mesh.face_count() >= 28);
    /// # Ok::<(), tower_delta::lod::LodError>(())
    /// ```
    pub fn extract_faces(&self, faces: usize) -> ProgressiveLod {
        self.with_vertices(self.vertices_for_faces(faces))
    }

    /// The LODs at each of `ratios`, as [`extract`](Self::extract) cuts them.
    ///
    /// ```
    /// use tower_delta::lod::{Mesh, ProgressiveMesh};
    ///
    /// let mut mesh = Mesh::new();
    /// for j in 0..6 {
    ///     for i in 0..6 {
    ///         mesh.push_vertex([f64::from(i), f64::from(j), f64::from(i % 2 + j % 3)]);
    ///     }
    /// }
    /// for j in 0..5 {
    ///     for i in 0..5 {
    ///         let v = j * 6 + i;
    ///         mesh.push_face(&[v, v + 1, v + 7, v + 6]);
    ///     }
    /// }
    /// let lods = ProgressiveMesh::build(&mesh)?.lods(&[0.3, 0.6, 1.0]);
    /// assert!(lods.windows(2).all(|w| w[0].vertices <= w[1].vertices));
    /// assert_eq!(lods[2].mesh.face_count(), 50);
    /// # Ok::<(), tower_delta::lod::LodError>(())
    /// ```
    pub fn lods(&self, ratios: &[f64]) -> Vec<ProgressiveLod> {
        ratios.iter().map(|&ratio| self.extract(ratio)).collect()
    }

    /// The same progressive mesh laid out for the LODs at `ratios` (as [`extract`](Self::extract)
    /// cuts them): between two consecutive listed LODs, the vertices the finer one adds and the
    /// faces it adds are each put in a spatial (Morton) order instead of collapse order.
    ///
    /// Collapse order scatters consecutive vertices all over the model, so the indices of
    /// consecutive faces jump about and their text compresses poorly; in spatial order,
    /// neighbouring faces use neighbouring indices. The listed LODs keep every property of the
    /// plain layout (each one's points a prefix of the next one's, faces changed only around
    /// vertex splits); a LOD cut between two listed ones has the same geometry as before, its
    /// vertices beyond the lower listed LOD numbered in that band's order.
    ///
    /// ```
    /// use tower_delta::lod::{Mesh, ProgressiveMesh};
    ///
    /// let mut mesh = Mesh::new();
    /// for j in 0..8 {
    ///     for i in 0..8 {
    ///         mesh.push_vertex([f64::from(i), f64::from(j), f64::from((i * j) % 3)]);
    ///     }
    /// }
    /// for j in 0..7 {
    ///     for i in 0..7 {
    ///         let v = j * 8 + i;
    ///         mesh.push_face(&[v, v + 1, v + 9, v + 8]);
    ///     }
    /// }
    /// let banded = ProgressiveMesh::build(&mesh)?.banded(&[0.5, 1.0]);
    /// let (half, full) = (banded.extract(0.5), banded.extract(1.0));
    /// assert_eq!(half.mesh.positions(), &full.mesh.positions()[..half.vertices]);
    /// # Ok::<(), tower_delta::lod::LodError>(())
    /// ```
    pub fn banded(mut self, ratios: &[f64]) -> ProgressiveMesh {
        let total = self.positions.len() as u32;
        let mut bands: Vec<u32> = ratios.iter().map(|&r| self.vertices_for(r) as u32).collect();
        bands.push(total);
        bands.sort_unstable();
        bands.dedup();
        let Some(morton) = bounds(&self.positions).map(Morton::new) else { return self };
        let mut start = 0u32;
        for &end in &bands {
            let mut band: Vec<u32> = (start..end).collect();
            band.sort_by_key(|&i| (morton.key(self.positions[i as usize]), i));
            for (k, &i) in band.iter().enumerate() {
                self.labels[i as usize] = start + k as u32;
            }
            start = end;
        }
        for (i, &label) in self.labels.iter().enumerate() {
            self.inverse[label as usize] = i as u32;
        }
        let mut first = 0usize;
        for &end in &bands {
            let last = self.face_counts[end as usize - self.base] as usize;
            let mut band: Vec<(u64, [u32; 3], u32, [u32; 3])> = (first..last)
                .map(|f| {
                    let t = self.faces[f];
                    let c = [0, 1, 2].map(|k| t.iter().map(|&v| self.positions[v as usize][k]).sum::<f64>() / 3.0);
                    (morton.key(c), t, self.appear[f], self.appearing[f])
                })
                .collect();
            band.sort_unstable();
            for (k, (_, t, appear, appearing)) in band.into_iter().enumerate() {
                self.faces[first + k] = t;
                self.appear[first + k] = appear;
                self.appearing[first + k] = appearing;
            }
            first = last;
        }
        self.bands = bands;
        self.rotate_faces();
        self
    }

    /// Rotates each face so it starts at its smallest printed index in the first LOD that has
    /// it; the rotation then stays, so later splits change single corners in place.
    fn rotate_faces(&mut self) {
        for (face, appearing) in self.faces.iter_mut().zip(self.appearing.iter_mut()) {
            let printed = appearing.map(|v| self.labels[v as usize]);
            let at = (0..3).min_by_key(|&k| printed[k]).unwrap_or(0);
            face.rotate_left(at);
            appearing.rotate_left(at);
        }
    }

    /// The vertex count [`extract`](Self::extract) picks for `ratio`.
    fn vertices_for(&self, ratio: f64) -> usize {
        let ratio = if ratio.is_nan() { 1.0 } else { ratio.clamp(0.0, 1.0) };
        let faces = (ratio * self.faces.len() as f64 + 1e-6).floor() as usize;
        let fitting = self.face_counts.partition_point(|&count| count as usize <= faces);
        self.base + fitting.saturating_sub(1)
    }

    /// The LOD with `vertices` vertices (clamped to the sequence): each face present has its
    /// corners moved to their first ancestor below `vertices`, then printed by label.
    fn with_vertices(&self, vertices: usize) -> ProgressiveLod {
        let n = vertices.clamp(self.base, self.positions.len());
        // Parents have smaller indices, so one ascending pass resolves every chain.
        let mut ancestor: Vec<u32> = Vec::with_capacity(self.positions.len());
        for (i, &parent) in self.parents.iter().enumerate() {
            let resolved = if i < n { i as u32 } else { ancestor[parent as usize] };
            ancestor.push(resolved);
        }
        // Bands wholly below `n` print their labels; the band `n` cuts into numbers its present
        // vertices densely, in the band's order.
        let at = self.bands.partition_point(|&b| (b as usize) < n);
        let band_end = self.bands.get(at).map_or(self.positions.len(), |&b| b as usize);
        let band_start = if band_end == n { n } else { at.checked_sub(1).map_or(0, |k| self.bands[k] as usize) };
        let mut printed: Vec<u32> = self.labels[..n].to_vec();
        let mut next = band_start as u32;
        for &i in &self.inverse[band_start..band_end] {
            if (i as usize) < n {
                printed[i as usize] = next;
                next += 1;
            }
        }
        let mut positions = vec![[0.0; 3]; n];
        for (i, &p) in printed.iter().enumerate() {
            positions[p as usize] = self.positions[i];
        }
        let candidates = self.face_counts[band_end - self.base] as usize;
        let face_count = self.face_counts[n - self.base] as usize;
        let mut indices = Vec::with_capacity(3 * face_count);
        for (face, &appear) in self.faces[..candidates].iter().zip(&self.appear) {
            if appear as usize <= n {
                indices.extend(face.map(|v| printed[ancestor[v as usize] as usize]));
            }
        }
        ProgressiveLod {
            mesh: Mesh::from_triangles(positions, indices),
            vertices: n,
            error: self.errors[n - self.base],
        }
    }
}

fn bounds(positions: &[Point]) -> Option<(Point, Point)> {
    let first = *positions.first()?;
    Some(positions.iter().fold((first, first), |(mut lo, mut hi), p| {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
        (lo, hi)
    }))
}

/// The face rotated, winding kept, so its smallest index comes first: the same face then prints
/// the same in every LOD.
fn smallest_first([a, b, c]: [u32; 3]) -> [u32; 3] {
    if a <= b && a <= c {
        [a, b, c]
    } else if b <= c {
        [b, c, a]
    } else {
        [c, a, b]
    }
}

/// How a vertex may move.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    /// Surrounded by faces: may merge into any neighbour.
    Interior,
    /// On an open border: may only slide along a border edge into a border vertex, so holes
    /// keep their outline and are never closed or pinched.
    Border,
    /// On an edge shared by more than two faces: stays. The link condition that keeps collapses
    /// from gluing or tearing the surface assumes at most two faces per edge.
    Locked,
}

/// A symmetric 4 × 4 quadric `Q(p) = pᵀAp + 2bᵀp + c`, with the summed weight of its planes.
#[derive(Clone, Copy, Debug, Default)]
struct Quadric {
    /// `A` as `xx, xy, xz, yy, yz, zz`.
    a: [f64; 6],
    b: [f64; 3],
    c: f64,
    weight: f64,
}

impl Quadric {
    /// The weighted squared distance to the plane `n·p + d = 0`, `n` a unit normal.
    fn plane(n: Point, d: f64, weight: f64) -> Self {
        let [x, y, z] = n;
        let w = weight;
        Quadric {
            a: [w * x * x, w * x * y, w * x * z, w * y * y, w * y * z, w * z * z],
            b: [w * d * x, w * d * y, w * d * z],
            c: w * d * d,
            weight,
        }
    }

    fn add(&mut self, other: &Quadric) {
        for (s, o) in self.a.iter_mut().zip(other.a) {
            *s += o;
        }
        for (s, o) in self.b.iter_mut().zip(other.b) {
            *s += o;
        }
        self.c += other.c;
        self.weight += other.weight;
    }

    /// `Q(p)`, clamped at 0: rounding can take a true 0 slightly negative.
    fn eval(&self, [x, y, z]: Point) -> f64 {
        let [xx, xy, xz, yy, yz, zz] = self.a;
        let quadratic = x * (xx * x + 2.0 * (xy * y + xz * z)) + y * (yy * y + 2.0 * yz * z) + zz * z * z;
        let value = quadratic + 2.0 * (self.b[0] * x + self.b[1] * y + self.b[2] * z) + self.c;
        if value > 0.0 { value } else { 0.0 }
    }
}

/// A proposed collapse of `v` into `u`, valid while `v`'s stamp is unchanged.
#[derive(Clone, Copy, Debug)]
struct Candidate {
    cost: f64,
    v: u32,
    u: u32,
    stamp: u32,
}

impl Ord for Candidate {
    /// Reversed, so the max-heap pops the cheapest collapse; vertex numbers break ties so the
    /// sequence does not depend on the heap's internal order.
    fn cmp(&self, other: &Self) -> Ordering {
        other.cost.total_cmp(&self.cost).then_with(|| other.v.cmp(&self.v)).then_with(|| other.u.cmp(&self.u))
    }
}

impl PartialOrd for Candidate {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

impl PartialEq for Candidate {
    fn eq(&self, other: &Self) -> bool {
        self.cmp(other) == Ordering::Equal
    }
}

impl Eq for Candidate {}

/// The simplification state: the current triangles over the original vertex numbers.
struct Simplifier {
    /// Positions relative to the bounding-box centre: quadrics of a model far from the origin
    /// would otherwise lose their small errors to cancellation between large terms.
    positions: Vec<Point>,
    original: Vec<[u32; 3]>,
    /// Current corners; a dead face keeps the corners it had when it died.
    triangles: Vec<[u32; 3]>,
    alive: Vec<bool>,
    /// The live faces around each vertex.
    faces_of: Vec<Vec<u32>>,
    kind: Vec<Kind>,
    /// Face and border planes: what collapses are ordered by.
    cost: Vec<Quadric>,
    /// Face planes alone: what the reported error measures.
    error: Vec<Quadric>,
    removed: Vec<bool>,
    stamp: Vec<u32>,
    /// The cost (as bits) and target of each vertex's live heap entry.
    queued: Vec<Option<(u64, u32)>>,
    /// Buffers for [`Simplifier::cheapest`], kept to spare an allocation per proposal.
    scratch: (Vec<u32>, Vec<u32>, Vec<(f64, u32)>),
    parent: Vec<u32>,
    /// Per face, the collapse (index into `order`) that killed it.
    killed_by: Vec<u32>,
    /// Removed vertices in collapse order.
    order: Vec<u32>,
    /// Per collapse, its error.
    collapse_errors: Vec<f64>,
    /// Face-list entries scanned so far: the cost of the run, which a vertex of very high
    /// valence (one polygon of 10^5 corners, fanned) would make quadratic.
    work: std::cell::Cell<u64>,
    /// Past this much work, searches give up (see [`Simplifier::run`]).
    budget: u64,
}

/// Work allowed per triangle (see [`ProgressiveMesh::build`])...
const WORK_PER_TRIANGLE: u64 = 2_000;
/// ...and on top, so that small meshes are never refused.
const WORK_BASE: u64 = 10_000_000;

fn triangles_len(simplifier: &Simplifier) -> usize {
    simplifier.triangles.len()
}

impl Simplifier {
    #[inline]
    fn spend(&self, units: usize) {
        self.work.set(self.work.get().saturating_add(units as u64));
    }

    fn new(positions: &[Point], triangles: Vec<[u32; 3]>) -> Self {
        let center = bounding_center(positions);
        let positions: Vec<Point> = positions.iter().map(|&p| sub(p, center)).collect();
        let n = positions.len();
        let mut faces_of = vec![Vec::new(); n];
        let mut cost = vec![Quadric::default(); n];
        let mut normals = Vec::with_capacity(triangles.len());
        for (f, t) in triangles.iter().enumerate() {
            let [a, b, c] = t.map(|v| positions[v as usize]);
            let normal = cross(sub(b, a), sub(c, a));
            normals.push(normal);
            let len = length(normal);
            let quadric = if len > 0.0 {
                Quadric::plane(scale(normal, 1.0 / len), -dot(normal, a) / len, len / 2.0)
            } else {
                Quadric::default()
            };
            for &v in t {
                faces_of[v as usize].push(f as u32);
                cost[v as usize].add(&quadric);
            }
        }
        let error = cost.clone();
        let mut kind = vec![Kind::Interior; n];
        let mut edges: Vec<(u32, u32, u32)> = Vec::with_capacity(3 * triangles.len());
        for (f, t) in triangles.iter().enumerate() {
            for k in 0..3 {
                let (a, b) = (t[k], t[(k + 1) % 3]);
                edges.push((a.min(b), a.max(b), f as u32));
            }
        }
        edges.sort_unstable();
        for run in edges.chunk_by(|x, y| (x.0, x.1) == (y.0, y.1)) {
            let (a, b, f) = run[0];
            if run.len() > 2 {
                kind[a as usize] = Kind::Locked;
                kind[b as usize] = Kind::Locked;
            } else if run.len() == 1 {
                for v in [a, b] {
                    if kind[v as usize] == Kind::Interior {
                        kind[v as usize] = Kind::Border;
                    }
                }
                // The plane through the border edge, perpendicular to its face: it prices moving
                // the border within the surface, which the face planes see as free.
                let (pa, pb) = (positions[a as usize], positions[b as usize]);
                let edge = sub(pb, pa);
                let across = cross(edge, normals[f as usize]);
                let len = length(across);
                if len > 0.0 {
                    let n = scale(across, 1.0 / len);
                    let quadric = Quadric::plane(n, -dot(n, pa), BORDER_WEIGHT * dot(edge, edge));
                    cost[a as usize].add(&quadric);
                    cost[b as usize].add(&quadric);
                }
            }
        }
        let faces = triangles.len();
        Simplifier {
            positions,
            original: triangles.clone(),
            triangles,
            alive: vec![true; faces],
            faces_of,
            kind,
            cost,
            error,
            removed: vec![false; n],
            stamp: vec![0; n],
            queued: vec![None; n],
            scratch: Default::default(),
            parent: (0..n as u32).collect(),
            killed_by: vec![u32::MAX; faces],
            order: Vec::new(),
            collapse_errors: Vec::new(),
            work: std::cell::Cell::new(0),
            budget: u64::MAX,
        }
    }

    /// Collapses the cheapest valid edge until none is left; false if that took more than
    /// `budget` units of work, when the result is not to be used.
    fn run(&mut self, budget: u64) -> bool {
        self.budget = budget;
        let mut heap = BinaryHeap::new();
        for v in 0..self.positions.len() {
            self.propose(v, &mut heap);
            if self.work.get() > budget {
                return false;
            }
        }
        let (mut around_v, mut around_u) = (Vec::new(), Vec::new());
        while let Some(candidate) = heap.pop() {
            if self.work.get() > budget {
                return false;
            }
            let (v, u) = (candidate.v as usize, candidate.u as usize);
            if self.removed[v] || self.stamp[v] != candidate.stamp {
                continue;
            }
            self.queued[v] = None;
            // Collapses around `u` since this was proposed may have made it invalid (the stamp
            // only tracks changes to `v`'s own best choice), so check again.
            self.neighbours(v, &mut around_v);
            if !self.can_collapse(v, u, &around_v, &mut around_u) {
                self.propose(v, &mut heap);
                continue;
            }
            self.collapse(v, u);
            self.neighbours(u, &mut around_u);
            self.propose(u, &mut heap);
            for &w in &around_u {
                self.propose(w as usize, &mut heap);
            }
        }
        true
    }

    /// Replaces `v`'s proposal with its cheapest valid collapse, if it has one.
    fn propose(&mut self, v: usize, heap: &mut BinaryHeap<Candidate>) {
        let best = if self.removed[v] || self.kind[v] == Kind::Locked { None } else { self.cheapest(v) };
        let key = best.map(|(cost, u)| (cost.to_bits(), u));
        // Most neighbours of a collapse keep their proposal; pushing it again would only grow
        // the heap with entries to skip.
        if key == self.queued[v] {
            return;
        }
        self.stamp[v] = self.stamp[v].wrapping_add(1);
        self.queued[v] = key;
        if let Some((cost, u)) = best {
            heap.push(Candidate { cost, v: v as u32, u, stamp: self.stamp[v] });
        }
    }

    /// The cheapest valid collapse of `v`: its cost and target.
    fn cheapest(&mut self, v: usize) -> Option<(f64, u32)> {
        let (mut around_v, mut around_u, mut options) = std::mem::take(&mut self.scratch);
        self.neighbours(v, &mut around_v);
        // Only `v` moves, so the cost is `v`'s quadric at `u`: what the collapse adds to the
        // total error. `u`'s own quadric at `u` is unchanged by it.
        options.clear();
        options.extend(around_v.iter().map(|&u| (self.cost[v].eval(self.positions[u as usize]), u)));
        self.spend(options.len());
        options.sort_unstable_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)));
        // One vertex's candidates alone can cost a quadratic search: it stops at the budget.
        let best = options
            .iter()
            .copied()
            .take_while(|_| self.work.get() <= self.budget)
            .find(|&(_, u)| self.can_collapse(v, u as usize, &around_v, &mut around_u));
        self.scratch = (around_v, around_u, options);
        best
    }

    /// The vertices sharing a live face with `v`, sorted.
    fn neighbours(&self, v: usize, out: &mut Vec<u32>) {
        self.spend(self.faces_of[v].len());
        out.clear();
        for &f in &self.faces_of[v] {
            out.extend(self.triangles[f as usize].iter().filter(|&&w| w as usize != v));
        }
        out.sort_unstable();
        out.dedup();
    }

    /// Whether merging `v` into its neighbour `u` keeps the mesh a valid surface of the same
    /// topology and borders, with no face flipped, degenerate or duplicated. `around_v` holds
    /// `v`'s neighbours; `around_u` is scratch space.
    fn can_collapse(&self, v: usize, u: usize, around_v: &[u32], around_u: &mut Vec<u32>) -> bool {
        let u32_u = u as u32;
        let faces_v = &self.faces_of[v];
        self.spend(faces_v.len() + self.faces_of[u].len());
        let mut shared = 0;
        let mut opposite = [0; 2];
        for &f in faces_v {
            let t = self.triangles[f as usize];
            if t.contains(&u32_u) {
                if shared == 2 {
                    return false;
                }
                match t.into_iter().find(|&w| w as usize != v && w != u32_u) {
                    Some(w) => opposite[shared] = w,
                    None => return false,
                }
                shared += 1;
            }
        }
        let opposite = &opposite[..shared];
        match self.kind[v] {
            Kind::Locked => return false,
            Kind::Border if self.kind[u] == Kind::Interior || shared != 1 => return false,
            Kind::Border | Kind::Interior => {}
        }
        if shared == 0 || (shared == 2 && opposite[0] == opposite[1]) {
            return false;
        }
        // Every vertex must keep a face: a vertex left without one would be a stray point in the
        // LOD's point list.
        if opposite.iter().any(|&w| self.faces_of[w as usize].len() <= 1) {
            return false;
        }
        if self.faces_of[u].len() + faces_v.len() <= 2 * shared {
            return false;
        }
        // The link condition: `u` and `v` may have no common neighbours but the far corners of
        // the faces they share, or the collapse would glue two sheets of the surface together.
        self.neighbours(u, around_u);
        if common_count(around_v, around_u) != shared {
            return false;
        }
        let pu = self.positions[u];
        let pv = self.positions[v];
        for &f in faces_v {
            let t = self.triangles[f as usize];
            if t.contains(&u32_u) {
                continue;
            }
            let [_, a, b] = rotate_to(t, v as u32);
            let (pa, pb) = (self.positions[a as usize], self.positions[b as usize]);
            let before = cross(sub(pa, pv), sub(pb, pv));
            let (ea, eb) = (sub(pa, pu), sub(pb, pu));
            let after = cross(ea, eb);
            let after2 = dot(after, after);
            if after2 <= MIN_SINE * MIN_SINE * dot(ea, ea) * dot(eb, eb) {
                return false;
            }
            let before2 = dot(before, before);
            if before2 > 0.0 && dot(before, after) <= MIN_NORMAL_COSINE * (before2 * after2).sqrt() {
                return false;
            }
            let duplicate = self.faces_of[u].iter().any(|&g| {
                let s = self.triangles[g as usize];
                s.contains(&a) && s.contains(&b)
            });
            if duplicate {
                return false;
            }
        }
        true
    }

    /// Merges `v` into `u`: faces with both die, the others take `u` in `v`'s place.
    fn collapse(&mut self, v: usize, u: usize) {
        let index = self.order.len() as u32;
        // The faces that die are taken out of their other corners' lists.
        let dying: usize = self.faces_of[v]
            .iter()
            .map(|&f| self.triangles[f as usize])
            .filter(|t| t.contains(&(u as u32)))
            .map(|t| t.iter().map(|&w| self.faces_of[w as usize].len()).sum::<usize>())
            .sum();
        self.spend(self.faces_of[v].len() + dying);
        for f in std::mem::take(&mut self.faces_of[v]) {
            let t = &mut self.triangles[f as usize];
            if t.contains(&(u as u32)) {
                self.alive[f as usize] = false;
                self.killed_by[f as usize] = index;
                for w in *t {
                    if w as usize != v {
                        self.faces_of[w as usize].retain(|&g| g != f);
                    }
                }
            } else {
                for w in t.iter_mut() {
                    if *w as usize == v {
                        *w = u as u32;
                    }
                }
                self.faces_of[u].push(f);
            }
        }
        let (cost_v, error_v) = (self.cost[v], self.error[v]);
        self.cost[u].add(&cost_v);
        self.error[u].add(&error_v);
        let merged = &self.error[u];
        let error = if merged.weight > 0.0 { (merged.eval(self.positions[u]) / merged.weight).sqrt() } else { 0.0 };
        self.collapse_errors.push(error);
        self.parent[v] = u as u32;
        self.removed[v] = true;
        self.order.push(v as u32);
    }

    /// Numbers the vertices in reverse collapse order and the faces by appearance.
    fn layout(self, original_positions: &[Point]) -> ProgressiveMesh {
        let n = self.positions.len();
        // Vertices never removed form the smallest LOD; they keep their input order.
        let survivors: Vec<usize> = (0..n).filter(|&v| !self.removed[v] && !self.faces_of[v].is_empty()).collect();
        let base = survivors.len();
        let total = base + self.order.len();
        let mut new_index = vec![u32::MAX; n];
        for (i, &v) in survivors.iter().enumerate() {
            new_index[v] = i as u32;
        }
        for (i, &v) in self.order.iter().rev().enumerate() {
            new_index[v as usize] = (base + i) as u32;
        }
        let mut positions = vec![[0.0; 3]; total];
        let mut parents = vec![0; total];
        for v in (0..n).filter(|&v| new_index[v] != u32::MAX) {
            let i = new_index[v] as usize;
            positions[i] = original_positions[v];
            parents[i] = new_index[self.parent[v] as usize];
        }
        let renumber = |t: [u32; 3]| t.map(|v| new_index[v as usize]);
        // A face killed by the collapse of `v` exists exactly in the LODs that have `v`; its
        // corners at death are its corners in the first of them, which order faces that appear
        // together (the one or two around the same split) and the base faces coherently.
        let mut keyed: Vec<(u32, [u32; 3], u32)> = (0..self.triangles.len())
            .map(|f| {
                let appears = if self.alive[f] {
                    base as u32
                } else {
                    new_index[self.order[self.killed_by[f] as usize] as usize] + 1
                };
                (appears, smallest_first(renumber(self.triangles[f])), f as u32)
            })
            .collect();
        keyed.sort_unstable();
        let faces = keyed.iter().map(|&(_, _, f)| renumber(self.original[f as usize])).collect();
        let appear = keyed.iter().map(|&(appears, _, _)| appears).collect();
        let appearing = keyed.iter().map(|&(_, _, f)| renumber(self.triangles[f as usize])).collect();
        let mut face_counts = vec![0u32; total - base + 1];
        for &(appears, _, _) in &keyed {
            face_counts[appears as usize - base] += 1;
        }
        for i in 1..face_counts.len() {
            face_counts[i] += face_counts[i - 1];
        }
        // The LOD with `n` vertices has undergone the first `total - n` collapses.
        let mut worst = Vec::with_capacity(self.collapse_errors.len() + 1);
        worst.push(0.0);
        for &e in &self.collapse_errors {
            let previous = worst.last().copied().unwrap_or(0.0);
            worst.push(e.max(previous));
        }
        let errors = (base..=total).map(|n| worst[total - n]).collect();
        let identity: Vec<u32> = (0..total as u32).collect();
        let mut mesh = ProgressiveMesh {
            positions,
            parents,
            faces,
            base,
            face_counts,
            errors,
            appear,
            appearing,
            bands: vec![total as u32],
            labels: identity.clone(),
            inverse: identity,
        };
        mesh.rotate_faces();
        mesh
    }
}

/// The face rotated so `first` leads, winding kept.
fn rotate_to(t: [u32; 3], first: u32) -> [u32; 3] {
    if t[1] == first {
        [t[1], t[2], t[0]]
    } else if t[2] == first {
        [t[2], t[0], t[1]]
    } else {
        t
    }
}

/// How many values two sorted, deduplicated lists share.
fn common_count(a: &[u32], b: &[u32]) -> usize {
    let (mut i, mut j, mut count) = (0, 0, 0);
    while i < a.len() && j < b.len() {
        match a[i].cmp(&b[j]) {
            Ordering::Less => i += 1,
            Ordering::Greater => j += 1,
            Ordering::Equal => {
                count += 1;
                i += 1;
                j += 1;
            }
        }
    }
    count
}

fn bounding_center(positions: &[Point]) -> Point {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in positions {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let center = std::array::from_fn(|k| 0.5 * lo[k] + 0.5 * hi[k]);
    if center.iter().all(|c: &f64| c.is_finite()) { center } else { [0.0; 3] }
}

#[cfg(test)]
mod tests {
    use std::collections::{HashMap, HashSet};
    use std::sync::OnceLock;
    use std::time::Instant;

    use super::*;
    use crate::lod::distance::hausdorff;

    const BUNNY: &str = "/work/shared/models/bunny/dlod/lod100.obj";

    /// The `v` and `f` lines of an OBJ file (1-based, `a/b/c` corners reduced to the vertex).
    fn parse_obj(text: &str) -> Mesh {
        let mut mesh = Mesh::new();
        for line in text.lines() {
            let mut words = line.split_whitespace();
            match words.next() {
                Some("v") => {
                    let xyz: Vec<f64> = words.take(3).map(|w| w.parse().unwrap()).collect();
                    mesh.push_vertex([xyz[0], xyz[1], xyz[2]]);
                }
                Some("f") => {
                    let corners: Vec<u32> =
                        words.map(|w| w.split('/').next().unwrap().parse::<u32>().unwrap() - 1).collect();
                    mesh.push_face(&corners);
                }
                _ => {}
            }
        }
        mesh
    }

    /// The full bunny and its progressive mesh, built once for all tests, or `None` (with a
    /// message) when the model is not on this machine.
    fn bunny() -> Option<&'static (Mesh, ProgressiveMesh)> {
        static BUNNY_MESHES: OnceLock<Option<(Mesh, ProgressiveMesh)>> = OnceLock::new();
        let loaded = BUNNY_MESHES.get_or_init(|| {
            let text = std::fs::read_to_string(BUNNY).ok()?;
            let mesh = parse_obj(&text);
            let progressive = ProgressiveMesh::build(&mesh).unwrap();
            Some((mesh, progressive))
        });
        if loaded.is_none() {
            eprintln!("skipped: {BUNNY} is missing");
        }
        loaded.as_ref()
    }

    fn icosphere(levels: u32) -> Mesh {
        crate::lod::generate::icosphere(levels)
    }

    /// A wavy `n` × `n` height field over the unit square, made of quads, with a square hole in
    /// the middle: two border loops.
    fn holed_grid(n: u32) -> Mesh {
        let mut mesh = Mesh::new();
        for j in 0..n {
            for i in 0..n {
                let (x, y) = (f64::from(i) / f64::from(n - 1), f64::from(j) / f64::from(n - 1));
                mesh.push_vertex([x, y, 0.1 * (6.0 * x).sin() * (4.0 * y).cos()]);
            }
        }
        let hole = n * 2 / 5..n * 3 / 5;
        for j in 0..n - 1 {
            for i in 0..n - 1 {
                if !(hole.contains(&i) && hole.contains(&j)) {
                    let v = j * n + i;
                    mesh.push_face(&[v, v + 1, v + n + 1, v + n]);
                }
            }
        }
        mesh
    }

    fn bits(p: Point) -> [u64; 3] {
        p.map(f64::to_bits)
    }

    fn normal(mesh: &Mesh, face: &[u32]) -> Point {
        let [a, b, c] = [0, 1, 2].map(|k| mesh.positions()[face[k] as usize]);
        cross(sub(b, a), sub(c, a))
    }

    /// Undirected edges used by exactly one face.
    fn border_edges(mesh: &Mesh) -> Vec<(u32, u32)> {
        let mut count: HashMap<(u32, u32), usize> = HashMap::new();
        for [a, b, c] in mesh.triangles() {
            for (x, y) in [(a, b), (b, c), (c, a)] {
                *count.entry((x.min(y), x.max(y))).or_default() += 1;
            }
        }
        let mut edges: Vec<_> = count.into_iter().filter(|&(_, c)| c == 1).map(|(e, _)| e).collect();
        edges.sort_unstable();
        edges
    }

    /// Connected components of the border edges: the open border loops.
    fn border_loops(mesh: &Mesh) -> usize {
        let edges = border_edges(mesh);
        let mut root: HashMap<u32, u32> = HashMap::new();
        fn find(root: &mut HashMap<u32, u32>, v: u32) -> u32 {
            let parent = *root.entry(v).or_insert(v);
            if parent == v {
                return v;
            }
            let top = find(root, parent);
            root.insert(v, top);
            top
        }
        for &(a, b) in &edges {
            let (ra, rb) = (find(&mut root, a), find(&mut root, b));
            root.insert(ra, rb);
        }
        let vertices: Vec<u32> = root.keys().copied().collect();
        vertices.into_iter().map(|v| find(&mut root, v)).collect::<HashSet<_>>().len()
    }

    /// The invariants every LOD must hold against the input mesh it came from.
    fn check_lod(progressive: &ProgressiveMesh, lod: &ProgressiveLod, input: &Mesh) {
        let full = progressive.with_vertices(progressive.vertex_count());
        let original: HashSet<[u64; 3]> = input.positions().iter().map(|&p| bits(p)).collect();
        assert_eq!(lod.mesh.vertex_count(), lod.vertices);
        lod.mesh.validate().unwrap();
        for (p, q) in lod.mesh.positions().iter().zip(full.mesh.positions()) {
            assert_eq!(bits(*p), bits(*q), "the LOD's points must be a prefix of the full list");
            assert!(original.contains(&bits(*p)), "{p:?} is not an input position");
        }
        let mut used = vec![false; lod.vertices];
        let mut seen = HashSet::new();
        for face in lod.mesh.faces() {
            let [a, b, c] = [face[0], face[1], face[2]];
            assert!(a != b && b != c && c != a, "degenerate face {face:?}");
            assert!(face.iter().all(|&v| (v as usize) < lod.vertices));
            let mut sorted = [a, b, c];
            sorted.sort_unstable();
            assert!(seen.insert(sorted), "duplicate face {face:?}");
            for &v in face {
                used[v as usize] = true;
            }
        }
        assert!(used.iter().all(|&u| u), "every point of the LOD belongs to a face");
    }

    /// How many of `low`'s faces `high` holds unchanged at the same position, as a fraction.
    fn unchanged_prefix(low: &Mesh, high: &Mesh) -> f64 {
        let same = low.faces().zip(high.faces()).filter(|(a, b)| a == b).count();
        same as f64 / low.face_count() as f64
    }

    /// The fraction of the LOD's faces whose normal points the same way (positive dot product)
    /// as the full-mesh face at the same position: faces are one list, so face `i` of a LOD is
    /// what remains of face `i` of the full mesh.
    fn same_side_fraction(lod: &Mesh, full: &Mesh) -> f64 {
        let agree = lod.faces().zip(full.faces()).filter(|(a, b)| dot(normal(lod, a), normal(full, b)) > 0.0).count();
        agree as f64 / lod.face_count() as f64
    }

    fn check_sequence(progressive: &ProgressiveMesh, input: &Mesh) {
        let ratios: Vec<f64> = (1..=20).map(|k| f64::from(k) / 20.0).collect();
        let lods = progressive.lods(&ratios);
        let smallest = progressive.with_vertices(0);
        for (lod, &ratio) in lods.iter().zip(&ratios) {
            check_lod(progressive, lod, input);
            let target = (ratio * progressive.face_count() as f64 + 1e-6).floor() as usize;
            let faces = lod.mesh.face_count();
            if lod.vertices > smallest.vertices {
                assert!(
                    faces <= target && faces + 2 >= target,
                    "ratio {ratio}: {faces} faces for a target of {target}"
                );
            } else {
                assert_eq!(faces, smallest.mesh.face_count());
            }
        }
        for pair in lods.windows(2) {
            let (low, high) = (&pair[0], &pair[1]);
            assert!(low.vertices <= high.vertices && low.mesh.face_count() <= high.mesh.face_count());
            assert!(low.error >= high.error);
            assert_eq!(low.mesh.positions(), &high.mesh.positions()[..low.vertices]);
            for (a, b) in low.mesh.faces().zip(high.mesh.faces()) {
                if a == b {
                    assert_eq!(normal(&low.mesh, a), normal(&high.mesh, b));
                }
            }
        }
        let full = lods.last().unwrap();
        assert_eq!(full.mesh.face_count(), progressive.face_count());
        assert_eq!(full.vertices, progressive.vertex_count());
        assert_eq!(full.error, 0.0);
    }

    /// The full LOD holds the input's faces, winding kept, once each.
    fn check_full_is_input(progressive: &ProgressiveMesh, input: &Mesh) {
        let index: HashMap<[u64; 3], u32> =
            input.positions().iter().enumerate().map(|(i, &p)| (bits(p), i as u32)).collect();
        assert_eq!(index.len(), input.vertex_count(), "the test needs distinct input positions");
        let expected: HashSet<[u32; 3]> = input.triangles().map(smallest_first).collect();
        let full = progressive.extract(1.0).mesh;
        let to_input = |v: u32| index[&bits(full.positions()[v as usize])];
        let actual: HashSet<[u32; 3]> =
            full.faces().map(|f| smallest_first([to_input(f[0]), to_input(f[1]), to_input(f[2])])).collect();
        assert_eq!(actual.len(), full.face_count());
        assert_eq!(actual, expected);
    }

    #[test]
    fn sphere_lods_hold_the_invariants() {
        let sphere = icosphere(4);
        let progressive = ProgressiveMesh::build(&sphere).unwrap();
        assert_eq!((progressive.vertex_count(), progressive.face_count()), (2562, 5120));
        check_sequence(&progressive, &sphere);
        check_full_is_input(&progressive, &sphere);
        // A closed sphere simplifies to a tetrahedron, every face of every LOD facing outwards.
        assert_eq!(progressive.with_vertices(0).mesh.face_count(), 4);
        for vertices in [4, 10, 50, 300, 1000, 2562] {
            let lod = progressive.with_vertices(vertices).mesh;
            for face in lod.faces() {
                let centroid = face.iter().fold([0.0; 3], |s, &v| {
                    let p = lod.positions()[v as usize];
                    [s[0] + p[0], s[1] + p[1], s[2] + p[2]]
                });
                assert!(dot(normal(&lod, face), centroid) > 0.0, "{vertices} vertices: {face:?} faces inwards");
            }
            assert!(border_edges(&lod).is_empty(), "{vertices} vertices: the sphere must stay closed");
        }
    }

    #[test]
    fn grid_keeps_its_borders() {
        let grid = holed_grid(30);
        assert_eq!(border_loops(&grid), 2);
        let progressive = ProgressiveMesh::build(&grid).unwrap();
        check_sequence(&progressive, &grid);
        check_full_is_input(&progressive, &grid);
        let on_border: HashSet<[u64; 3]> = border_edges(&grid)
            .into_iter()
            .flat_map(|(a, b)| [a, b])
            .map(|v| bits(grid.positions()[v as usize]))
            .collect();
        for ratio in [0.1, 0.3, 0.6] {
            let lod = progressive.extract(ratio).mesh;
            assert_eq!(border_loops(&lod), 2, "ratio {ratio}");
            for (a, b) in border_edges(&lod) {
                for v in [a, b] {
                    assert!(
                        on_border.contains(&bits(lod.positions()[v as usize])),
                        "ratio {ratio}: border moved inwards"
                    );
                }
            }
            let full = progressive.extract(1.0).mesh;
            assert!(same_side_fraction(&lod, &full) > 0.95, "ratio {ratio}");
        }
    }

    #[test]
    fn polygons_strays_and_degenerate_faces() {
        let mut mesh = Mesh::new();
        for p in [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0], [9.0, 9.0, 9.0]] {
            mesh.push_vertex(p);
        }
        mesh.push_face(&[0, 1, 2, 3]);
        mesh.push_face(&[0, 0, 1]);
        let progressive = ProgressiveMesh::build(&mesh).unwrap();
        // The quad is two triangles; the stray vertex and the face with a repeated corner go.
        assert_eq!((progressive.vertex_count(), progressive.face_count()), (4, 2));
        let smallest = progressive.extract(0.0);
        assert_eq!((smallest.vertices, smallest.mesh.face_count()), (3, 1));
        // A flat square loses a corner at no cost.
        assert_eq!(smallest.error, 0.0);
        assert!(matches!(ProgressiveMesh::build(&Mesh::new()), Err(LodError::NoGeometry)));
        let mut broken = Mesh::new();
        broken.push_vertex([0.0; 3]);
        broken.push_face(&[0, 0, 0]);
        assert!(matches!(ProgressiveMesh::build(&broken), Err(LodError::NoGeometry)));
        broken.push_face(&[0, 1, 2]);
        assert!(matches!(ProgressiveMesh::build(&broken), Err(LodError::IndexOutOfRange { face: 1, .. })));
    }

    #[test]
    fn tangled_input_does_not_break_the_invariants() {
        // Random triangles over few vertices: non-manifold edges, both windings, duplicate
        // faces, vertices on no face. Whatever the simplifier makes of them, every LOD must still
        // be a valid prefix-laid-out mesh.
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut next = move |bound: u64| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state % bound
        };
        for round in 0..200 {
            let mut mesh = Mesh::new();
            let vertices = 4 + next(40) as u32;
            for _ in 0..vertices {
                mesh.push_vertex([0, 1, 2].map(|_| next(1000) as f64 / 100.0));
            }
            for _ in 0..1 + next(120) {
                mesh.push_face(&[0, 1, 2].map(|_| next(u64::from(vertices)) as u32));
            }
            let Ok(progressive) = ProgressiveMesh::build(&mesh) else { continue };
            let full = progressive.extract(1.0);
            for ratio in [0.0, 0.2, 0.5, 0.8, 1.0] {
                let lod = progressive.extract(ratio);
                lod.mesh.validate().unwrap();
                assert_eq!(lod.mesh.positions(), &full.mesh.positions()[..lod.vertices], "round {round}");
                let mut used = vec![false; lod.vertices];
                for face in lod.mesh.faces() {
                    face.iter().for_each(|&v| used[v as usize] = true);
                }
                assert!(used.iter().all(|&u| u), "round {round}, ratio {ratio}: a point without a face");
            }
        }
    }

    #[test]
    fn ratio_extremes_clamp() {
        let progressive = ProgressiveMesh::build(&holed_grid(12)).unwrap();
        let smallest = progressive.with_vertices(0);
        assert_eq!(progressive.extract(-1.0), smallest);
        assert_eq!(progressive.extract(0.0), smallest);
        assert_eq!(progressive.extract_faces(0), smallest);
        let full = progressive.with_vertices(usize::MAX);
        assert_eq!(progressive.extract(f64::NAN), full);
        assert_eq!(progressive.extract(7.0), full);
        assert_eq!(progressive.extract_faces(usize::MAX), full);
    }

    #[test]
    fn builds_are_deterministic() {
        let grid = holed_grid(25);
        let first = ProgressiveMesh::build(&grid).unwrap();
        let second = ProgressiveMesh::build(&grid).unwrap();
        assert_eq!(first, second);
        assert_eq!(first.lods(&[0.2, 0.5, 0.8]), second.lods(&[0.2, 0.5, 0.8]));
    }

    #[test]
    fn error_estimate_grows_as_faces_go() {
        let sphere = icosphere(3);
        let progressive = ProgressiveMesh::build(&sphere).unwrap();
        let lods = progressive.lods(&[0.05, 0.2, 0.5, 1.0]);
        assert!(lods[0].error > lods[1].error && lods[1].error > lods[2].error && lods[3].error == 0.0);
        // A collapse on a unit sphere moves the surface by a fraction of the radius.
        assert!(lods[0].error < 0.5);
        for lod in &lods[..3] {
            let distance = hausdorff(&lod.mesh, &sphere).max;
            assert!(lod.error <= distance, "{} vs {distance}", lod.error);
        }
    }

    #[test]
    fn bunny_lods_hold_the_invariants() {
        let Some((bunny, progressive)) = bunny() else { return };
        assert_eq!(progressive.face_count(), 69_451);
        check_sequence(progressive, bunny);
        check_full_is_input(progressive, bunny);
        assert_eq!(&ProgressiveMesh::build(bunny).unwrap(), progressive, "a second build differs");
    }

    /// The triangles of a LOD by position, sorted: what it draws, whatever the numbering.
    fn drawn(mesh: &Mesh) -> Vec<[[u64; 3]; 3]> {
        let mut out: Vec<[[u64; 3]; 3]> = mesh
            .triangles()
            .map(|t| {
                let mut p = t.map(|v| bits(mesh.positions()[v as usize]));
                let at = (0..3).min_by_key(|&i| p[i]).unwrap_or(0);
                p.rotate_left(at);
                p
            })
            .collect();
        out.sort();
        out
    }

    #[test]
    fn banded_layout_keeps_geometry_and_listed_prefixes() {
        let Some((_, plain)) = bunny() else { return };
        let ratios = [0.3, 0.4, 0.6, 0.7, 0.9, 1.0];
        let banded = plain.clone().banded(&ratios);
        // Listed and in-between cuts draw exactly what the plain layout draws.
        for ratio in [0.05, 0.3, 0.37, 0.4, 0.65, 0.7, 0.95, 1.0] {
            let (a, b) = (plain.extract(ratio), banded.extract(ratio));
            assert_eq!(a.vertices, b.vertices);
            b.mesh.validate().unwrap();
            assert_eq!(drawn(&a.mesh), drawn(&b.mesh), "ratio {ratio}");
        }
        let lods = banded.lods(&ratios);
        for pair in lods.windows(2) {
            assert_eq!(pair[0].mesh.positions(), &pair[1].mesh.positions()[..pair[0].vertices]);
            // A face keeps its rotation, so a split rewrites only the corners it moves: most faces
            // that changed in place changed in one corner (measured on the bunny: 72 % to 83 % per
            // step; the others sit where two splits meet).
            let (mut changed, mut one_corner) = (0, 0);
            for (a, b) in pair[0].mesh.faces().zip(pair[1].mesh.faces()) {
                let differing = a.iter().zip(b).filter(|(x, y)| x != y).count();
                changed += usize::from(differing > 0);
                one_corner += usize::from(differing == 1);
            }
            eprintln!("{} faces changed in place, {one_corner} in one corner", changed);
            assert!(one_corner * 3 >= changed * 2, "{one_corner} of {changed}");
        }
        // In spatial order, consecutive faces use nearby indices: the median jump between the
        // smallest corners of consecutive faces shrinks a lot.
        let jump = |m: &Mesh| {
            let firsts: Vec<i64> = m.faces().map(|f| f.iter().copied().map(i64::from).min().unwrap_or(0)).collect();
            let mut jumps: Vec<i64> = firsts.windows(2).map(|w| (w[1] - w[0]).abs()).collect();
            jumps.sort_unstable();
            jumps[jumps.len() / 2]
        };
        let (plain_jump, banded_jump) = (jump(&plain.extract(1.0).mesh), jump(&lods[5].mesh));
        eprintln!("median jump between consecutive faces: plain {plain_jump}, banded {banded_jump}");
        assert!(banded_jump * 4 < plain_jump, "{banded_jump} vs {plain_jump}");
    }

    #[test]
    fn bunny_faces_are_mostly_a_prefix() {
        let Some((_, progressive)) = bunny() else { return };
        let lods = progressive.lods(&[0.3, 0.4, 0.6, 0.7, 0.9, 1.0]);
        for pair in lods.windows(2) {
            let fraction = unchanged_prefix(&pair[0].mesh, &pair[1].mesh);
            eprintln!(
                "bunny: {} -> {} faces: {:.1} % unchanged in place",
                pair[0].mesh.face_count(),
                pair[1].mesh.face_count(),
                100.0 * fraction
            );
        }
        // Measured: 59.9 %. Each vertex split rewrites the faces that move from the old vertex to
        // the new one, and 30 % -> 40 % splits a third more vertices, so most faces near a split
        // change; what stays is the faces between the splits.
        let fraction = unchanged_prefix(&lods[0].mesh, &lods[1].mesh);
        assert!(fraction > 0.57, "30 % -> 40 %: {fraction}");
    }

    #[test]
    fn bunny_keeps_its_borders_and_shape() {
        let Some((bunny, progressive)) = bunny() else { return };
        let loops = border_loops(bunny);
        assert!(loops > 0, "the bunny has holes");
        let full = progressive.extract(1.0).mesh;
        for ratio in [0.3, 0.4, 0.6, 0.7, 0.9] {
            let lod = progressive.extract(ratio);
            let distance = hausdorff(&lod.mesh, bunny);
            eprintln!(
                "bunny {:.0} %: {} faces, {} vertices, {} border loops, Hausdorff {:.3e} ({:.4} % of diagonal), \
                 mean {:.3e}, estimate {:.3e}, same-side normals {:.2} %",
                100.0 * ratio,
                lod.mesh.face_count(),
                lod.vertices,
                border_loops(&lod.mesh),
                distance.max,
                100.0 * distance.relative_max(),
                distance.mean,
                lod.error,
                100.0 * same_side_fraction(&lod.mesh, &full)
            );
            assert_eq!(border_loops(&lod.mesh), loops, "ratio {ratio}");
            // Measured: 0.092 % of the diagonal at 30 %, less above.
            assert!(distance.relative_max() < 0.0012, "ratio {ratio}: {distance:?}");
            assert!(lod.error < distance.max, "ratio {ratio}: the estimate is no bound");
        }
    }

    /// Build and extraction times for the bunny, and the distances of the hand-made LODs beside
    /// it for comparison: `cargo test --release --lib --features lod bunny_timings -- --ignored
    /// --nocapture`.
    #[test]
    #[ignore = "a measurement, not a check"]
    fn bunny_timings() {
        let Ok(text) = std::fs::read_to_string(BUNNY) else {
            eprintln!("skipped: {BUNNY} is missing");
            return;
        };
        let bunny = parse_obj(&text);
        let start = Instant::now();
        let progressive = ProgressiveMesh::build(&bunny).unwrap();
        eprintln!("build: {:?}", start.elapsed());
        for ratio in [0.3, 0.4, 0.6, 0.7, 0.9, 1.0] {
            let start = Instant::now();
            let lod = progressive.extract(ratio);
            let extracted = start.elapsed();
            let start = Instant::now();
            let distance = hausdorff(&lod.mesh, &bunny);
            eprintln!(
                "extract {ratio}: {extracted:?} ({} faces); hausdorff {:?}: {:.4} %",
                lod.mesh.face_count(),
                start.elapsed(),
                100.0 * distance.relative_max()
            );
        }
        for name in ["lod030", "lod040", "lod060", "lod070", "lod090"] {
            let path = BUNNY.replace("lod100", name);
            if let Ok(text) = std::fs::read_to_string(&path) {
                let lod = parse_obj(&text);
                let distance = hausdorff(&lod, &bunny);
                eprintln!(
                    "hand-made {name}: {} faces, {} border loops, Hausdorff {:.4} % of the diagonal, mean {:.3e}",
                    lod.triangle_count(),
                    border_loops(&lod),
                    100.0 * distance.relative_max(),
                    distance.mean
                );
            }
        }
    }
}
