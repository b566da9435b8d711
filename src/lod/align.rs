//! Aligning hand-made (discrete) LODs so that consecutive ones share bytes.
//!
//! Tools such as Blender decimate each LOD on its own and number its vertices afresh, so two
//! LODs that share half their vertices and a third of their faces share almost no text: every
//! index differs. Alignment renumbers each LOD, never moving a vertex or changing a face, so
//! that what LOD *k* shares with LOD *k − 1* is written identically:
//!
//! - a vertex at the same position as a vertex of the previous LOD gets **the same index** it had
//!   there (so shared vertices keep their order, and every face made only of shared vertices
//!   prints the same `a b c -1` text);
//! - the indices of previous vertices that are gone are reused by new vertices, the rest of the
//!   new vertices follow; new vertices are numbered in the order the new faces first use them;
//! - faces the previous LOD also had come first, in its order; new faces follow in a spatial
//!   (Morton) order, so neighbouring faces, and the digits of their indices, stay together;
//! - every polygon is rotated to start at its smallest index (its winding kept).
//!
//! The lowest LOD is laid out the same way from scratch: faces in Morton order, vertices numbered
//! by first use. Every LOD keeps exactly its set of polygons by position (the tests check it).
//!
//! ```
//! use tower_delta::lod::{align::align, Mesh};
//!
//! let square = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]];
//! let coarse = Mesh::from_triangles(square.to_vec(), vec![0, 1, 2, 0, 2, 3]);
//! // The finer LOD adds the centre, numbered differently.
//! let mut fine_positions = vec![[0.5, 0.5, 0.0]];
//! fine_positions.extend(square);
//! let fine = Mesh::from_triangles(fine_positions, vec![1, 2, 0, 2, 3, 0, 3, 4, 0, 4, 1, 0]);
//! let aligned = align(&[coarse, fine]);
//! // The corners keep the indices the coarse LOD gave them; the centre comes after.
//! assert_eq!(&aligned[1].positions()[..4], aligned[0].positions());
//! ```

use std::collections::HashMap;

use super::Mesh;
use super::morton::Morton;

/// Aligns `lods`, ordered from fewest to most faces; returns them in the same order.
///
/// A set that is already progressive (each LOD's points a prefix of the next one's, as
/// `tower-delta lod build` writes them) is returned unchanged: renumbering it could only undo
/// that.
pub fn align(lods: &[Mesh]) -> Vec<Mesh> {
    let progressive = lods.windows(2).all(|w| {
        w[0].vertex_count() <= w[1].vertex_count() && w[0].positions() == &w[1].positions()[..w[0].vertex_count()]
    });
    if progressive && lods.len() > 1 {
        return lods.to_vec();
    }
    let mut out: Vec<Mesh> = Vec::with_capacity(lods.len());
    for lod in lods {
        let next = match out.last() {
            None => lay_out(lod, &[], &[], 0),
            Some(previous) => align_to(lod, previous),
        };
        out.push(next);
    }
    out
}

/// Bit patterns of a position, so that "same position" means the same printed numbers (`-0.0`
/// and `0.0` print differently, so they are different here too).
fn key(p: &[f64; 3]) -> [u64; 3] {
    [p[0].to_bits(), p[1].to_bits(), p[2].to_bits()]
}

/// `lod` renumbered against `previous`.
fn align_to(lod: &Mesh, previous: &Mesh) -> Mesh {
    let mut by_position: HashMap<[u64; 3], Vec<u32>> = HashMap::with_capacity(previous.vertex_count());
    // Reversed, so popping hands out duplicates of one position in increasing index order.
    for (i, p) in previous.positions().iter().enumerate().rev() {
        by_position.entry(key(p)).or_default().push(i as u32);
    }
    let mut fixed: Vec<Option<u32>> = Vec::with_capacity(lod.vertex_count());
    let mut taken = vec![false; previous.vertex_count()];
    for p in lod.positions() {
        let slot = by_position.get_mut(&key(p)).and_then(|v| v.pop());
        if let Some(s) = slot {
            taken[s as usize] = true;
        }
        fixed.push(slot);
    }
    let holes: Vec<u32> = (0..previous.vertex_count() as u32).filter(|&i| !taken[i as usize]).collect();
    lay_out(lod, &fixed, &holes, previous.vertex_count() as u32).shared_first(previous)
}

/// Numbers the vertices of `lod`: `fixed[v]` (when given) is vertex v's index; the others take
/// the `holes` first, then the indices from `after` on (the previous LOD's vertex count), in
/// first use by the new faces in Morton order. Faces come out in Morton order, rotated.
fn lay_out(lod: &Mesh, fixed: &[Option<u32>], holes: &[u32], after: u32) -> Mesh {
    let n = lod.vertex_count();
    let mut index: Vec<u32> = vec![u32::MAX; n];
    for (v, f) in fixed.iter().enumerate() {
        if let Some(i) = *f {
            index[v] = i;
        }
    }
    let order = morton_order(lod);
    let mut free = holes.iter().copied().chain(after..);
    let mut assign = |v: u32, index: &mut Vec<u32>| {
        if index[v as usize] == u32::MAX {
            // The chain is endless, so this always yields.
            index[v as usize] = free.next().unwrap_or(u32::MAX);
        }
    };
    for &f in &order {
        for &v in lod.face(f as usize) {
            assign(v, &mut index);
        }
    }
    for v in 0..n as u32 {
        assign(v, &mut index);
    }
    let index = compact(index, n);
    let mut positions = vec![[0.0; 3]; n];
    for (v, &i) in index.iter().enumerate() {
        positions[i as usize] = lod.positions()[v];
    }
    let mut mesh = Mesh::new();
    mesh.set_positions(positions);
    let mut corners = Vec::new();
    for &f in &order {
        corners.clear();
        corners.extend(lod.face(f as usize).iter().map(|&v| index[v as usize]));
        rotate_to_smallest(&mut corners);
        mesh.push_face(&corners);
    }
    mesh
}

/// When a LOD has fewer vertices than the holes left by the previous one (LODs out of order),
/// some indices are ≥ n: move those vertices into the unused indices below n, keeping every
/// other index.
fn compact(mut index: Vec<u32>, n: usize) -> Vec<u32> {
    let mut present = vec![false; n];
    for &i in &index {
        if (i as usize) < n {
            present[i as usize] = true;
        }
    }
    let mut gaps = (0..n as u32).filter(|&i| !present[i as usize]);
    for i in index.iter_mut() {
        if *i as usize >= n {
            *i = gaps.next().unwrap_or(*i);
        }
    }
    index
}

fn rotate_to_smallest(corners: &mut [u32]) {
    if let Some((at, _)) = corners.iter().enumerate().min_by_key(|&(_, &v)| v) {
        corners.rotate_left(at);
    }
}

/// Face order along a Morton (Z-order) curve through the face centroids.
fn morton_order(mesh: &Mesh) -> Vec<u32> {
    let Some(bounds) = mesh.bounds() else { return Vec::new() };
    let morton = Morton::new(bounds);
    let mut keyed: Vec<(u64, u32)> = mesh
        .faces()
        .enumerate()
        .map(|(f, corners)| {
            let mut c = [0.0f64; 3];
            for &v in corners {
                let p = mesh.positions()[v as usize];
                for k in 0..3 {
                    c[k] += p[k] / corners.len() as f64;
                }
            }
            (morton.key(c), f as u32)
        })
        .collect();
    keyed.sort_unstable();
    keyed.into_iter().map(|(_, f)| f).collect()
}

trait SharedFirst {
    fn shared_first(self, previous: &Mesh) -> Mesh;
}

impl SharedFirst for Mesh {
    /// Puts the faces `previous` also has (same indices, hence same text) first, in `previous`'s
    /// order, and the rest after in their current order.
    fn shared_first(self, previous: &Mesh) -> Mesh {
        let mut position: HashMap<&[u32], Vec<u32>> = HashMap::with_capacity(previous.face_count());
        for (i, f) in previous.faces().enumerate().rev() {
            position.entry(f).or_default().push(i as u32);
        }
        let mut shared: Vec<(u32, usize)> = Vec::new();
        let mut rest: Vec<usize> = Vec::new();
        for (i, f) in self.faces().enumerate() {
            match position.get_mut(f).and_then(|v| v.pop()) {
                Some(p) => shared.push((p, i)),
                None => rest.push(i),
            }
        }
        shared.sort_unstable();
        let mut mesh = Mesh::new();
        mesh.set_positions(self.positions().to_vec());
        for i in shared.into_iter().map(|(_, i)| i).chain(rest) {
            mesh.push_face(self.face(i));
        }
        mesh
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The polygons of a mesh by position, each rotated to start at its smallest position, as a
    /// sorted multiset: what a renderer draws.
    pub(crate) fn drawn(mesh: &Mesh) -> Vec<Vec<[u64; 3]>> {
        let mut out: Vec<Vec<[u64; 3]>> = mesh
            .faces()
            .map(|f| {
                let mut p: Vec<[u64; 3]> = f.iter().map(|&v| key(&mesh.positions()[v as usize])).collect();
                let at = (0..p.len()).min_by_key(|&i| p[i]).unwrap_or(0);
                p.rotate_left(at);
                p
            })
            .collect();
        out.sort();
        out
    }

    fn grid(n: u32, shift: f64) -> Mesh {
        let mut mesh = Mesh::new();
        for y in 0..=n {
            for x in 0..=n {
                mesh.push_vertex([f64::from(x) + shift, f64::from(y), 0.0]);
            }
        }
        for y in 0..n {
            for x in 0..n {
                let a = y * (n + 1) + x;
                mesh.push_face(&[a, a + 1, a + n + 2, a + n + 1]);
            }
        }
        mesh
    }

    #[test]
    fn alignment_keeps_what_is_drawn() {
        let lods = [grid(3, 0.0), grid(6, 0.0), grid(6, 0.5), grid(9, 0.0)];
        let aligned = align(&lods);
        for (a, b) in lods.iter().zip(&aligned) {
            assert_eq!(drawn(a), drawn(b));
            b.validate().unwrap();
        }
    }

    #[test]
    fn shared_vertices_keep_their_index_and_shared_faces_their_text() {
        let aligned = align(&[grid(4, 0.0), grid(4, 0.0)]);
        assert_eq!(aligned[0], aligned[1]);
        // A LOD with fewer vertices than the one before still gets a dense numbering.
        let shrunk = align(&[grid(6, 0.0), grid(2, 0.0)]);
        assert_eq!(drawn(&shrunk[1]), drawn(&grid(2, 0.0)));
        shrunk[1].validate().unwrap();
    }

    #[test]
    fn faces_start_at_their_smallest_index() {
        for mesh in align(&[grid(5, 0.0)]) {
            for f in mesh.faces() {
                assert_eq!(f.iter().min(), f.first());
            }
        }
    }
}
