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
//! - the index of a previous vertex that is gone goes to a new vertex near where it was (gone
//!   and new vertices are matched along the Morton order of their positions), so the new point
//!   replaces a nearby one in the point list and the new faces there use indices like their
//!   neighbours' (on the bunny this saves 7 % of the `dcb` chain against handing the gone
//!   indices out in the order new faces first use them, at the price of 4 % more brotli for the
//!   highest LOD alone, whose indices then follow its lower LODs' history rather than its own
//!   faces); new vertices left over follow, in Morton order;
//! - faces the previous LOD also had keep its order; new faces are merged in among them along a
//!   spatial (Morton) order that every LOD of the set shares, so a new face lands where the
//!   faces it replaces were: a delta then sees one replaced stretch per region instead of a
//!   deletion there and an insertion at the end, and neighbouring faces, with the digits of
//!   their indices, stay together (on the bunny's Blender LODs this saves 1.6 % of the `dcb`
//!   chain against putting the new faces last, and 1.7 % of brotli of the highest LOD);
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
/// that. So is a set with a mesh that [`Mesh::validate`] refuses (other than an empty one).
pub fn align(lods: &[Mesh]) -> Vec<Mesh> {
    // An index out of range or a non-finite coordinate has no place to go: such a set is
    // left as it is (the readers refuse these meshes before they get here).
    if lods.iter().any(|m| !m.is_empty() && m.validate().is_err()) {
        return lods.to_vec();
    }
    let progressive = lods.windows(2).all(|w| {
        w[0].vertex_count() <= w[1].vertex_count() && w[0].positions() == &w[1].positions()[..w[0].vertex_count()]
    });
    if progressive && lods.len() > 1 {
        return lods.to_vec();
    }
    // One frame for the whole set: with a frame per LOD the same face could key differently in
    // two LODs, and the merge would scatter the faces they share.
    let Some(frame) = lods.iter().filter_map(Mesh::bounds).reduce(|(lo, hi), (l, h)| {
        (std::array::from_fn(|k| lo[k].min(l[k])), std::array::from_fn(|k| hi[k].max(h[k])))
    }) else {
        return lods.to_vec();
    };
    let morton = Morton::new(frame);
    let mut out: Vec<Mesh> = Vec::with_capacity(lods.len());
    for lod in lods {
        let next = match out.last() {
            None => lay_out(lod, &[], &[], 0, &morton),
            Some(previous) => align_to(lod, previous, &morton),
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
fn align_to(lod: &Mesh, previous: &Mesh, morton: &Morton) -> Mesh {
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
    let fresh: Vec<u32> = (0..lod.vertex_count() as u32).filter(|&v| fixed[v as usize].is_none()).collect();
    let gone: Vec<[f64; 3]> = holes.iter().map(|&h| previous.positions()[h as usize]).collect();
    let new: Vec<[f64; 3]> = fresh.iter().map(|&v| lod.positions()[v as usize]).collect();
    let (matched, rest) = match_along(&gone, &new, morton);
    for (hole, new) in holes.iter().zip(matched) {
        if let Some(k) = new {
            fixed[fresh[k] as usize] = Some(*hole);
        }
    }
    for (k, i) in rest.into_iter().zip(previous.vertex_count() as u32..) {
        fixed[fresh[k] as usize] = Some(i);
    }
    lay_out(lod, &fixed, &[], previous.vertex_count() as u32, morton).shared_in_order(previous, morton)
}

/// Pairs each of the `gone` positions with one of the `new` ones near it in Morton order, each
/// new one used at most once: `matched[g]` is the new position gone position `g` is paired with
/// (`None` only when there are fewer new ones than gone ones), and the unpaired new ones are
/// returned in Morton order. A monotone matching: both lists are walked in Morton order, each
/// gone position taking the first unused new one at or after its key, while leaving enough for
/// the gone positions after it.
fn match_along(gone: &[[f64; 3]], new: &[[f64; 3]], morton: &Morton) -> (Vec<Option<usize>>, Vec<usize>) {
    let sorted = |points: &[[f64; 3]]| {
        let mut keyed: Vec<(u64, usize)> = points.iter().enumerate().map(|(i, &p)| (morton.key(p), i)).collect();
        keyed.sort_unstable();
        keyed
    };
    let (gone_keys, new_keys) = (sorted(gone), sorted(new));
    let mut matched = vec![None; gone.len()];
    let mut used = vec![false; new.len()];
    if new.len() < gone.len() {
        // Every new vertex fills a gone one's index; the indices left are compacted later.
        for (&(_, g), &(_, k)) in gone_keys.iter().zip(&new_keys) {
            matched[g] = Some(k);
            used[k] = true;
        }
    } else {
        let mut next = 0;
        for (left, &(key, g)) in (0..gone.len()).rev().zip(&gone_keys) {
            let at = next + new_keys[next..].partition_point(|&(k, _)| k < key);
            let at = at.min(new.len() - 1 - left);
            matched[g] = Some(new_keys[at].1);
            used[new_keys[at].1] = true;
            next = at + 1;
        }
    }
    let rest = new_keys.into_iter().map(|(_, k)| k).filter(|&k| !used[k]).collect();
    (matched, rest)
}

/// Numbers the vertices of `lod`: `fixed[v]` (when given) is vertex v's index; the others take
/// the `holes` first, then the indices from `after` on (the previous LOD's vertex count), in
/// first use by the faces in Morton order. Faces come out in Morton order, rotated.
fn lay_out(lod: &Mesh, fixed: &[Option<u32>], holes: &[u32], after: u32, morton: &Morton) -> Mesh {
    let n = lod.vertex_count();
    let mut index: Vec<u32> = vec![u32::MAX; n];
    for (v, f) in fixed.iter().enumerate() {
        if let Some(i) = *f {
            index[v] = i;
        }
    }
    let order = morton_order(lod, morton);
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
fn morton_order(mesh: &Mesh, morton: &Morton) -> Vec<u32> {
    let mut keyed: Vec<(u64, u32)> = (0..mesh.face_count()).map(|f| (face_key(mesh, f, morton), f as u32)).collect();
    keyed.sort_unstable();
    keyed.into_iter().map(|(_, f)| f).collect()
}

/// The Morton key of face `f`'s centroid.
fn face_key(mesh: &Mesh, f: usize, morton: &Morton) -> u64 {
    let corners = mesh.face(f);
    let mut c = [0.0f64; 3];
    for &v in corners {
        let p = mesh.positions()[v as usize];
        for k in 0..3 {
            c[k] += p[k] / corners.len() as f64;
        }
    }
    morton.key(c)
}

trait SharedInOrder {
    fn shared_in_order(self, previous: &Mesh, morton: &Morton) -> Mesh;
}

impl SharedInOrder for Mesh {
    /// Keeps the faces `previous` also has (same indices, hence same text) in `previous`'s order
    /// and merges the rest, in their current (Morton) order, in among them: each goes before the
    /// first shared face with a larger key. When `previous` is in Morton order itself (as every
    /// aligned LOD is), so is the result.
    fn shared_in_order(self, previous: &Mesh, morton: &Morton) -> Mesh {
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
        let mut rest = rest.into_iter().map(|i| (face_key(&self, i, morton), i)).peekable();
        for i in shared.into_iter().map(|(_, i)| i) {
            let key = face_key(&self, i, morton);
            while let Some((_, r)) = rest.next_if(|&(k, _)| k < key) {
                mesh.push_face(self.face(r));
            }
            mesh.push_face(self.face(i));
        }
        for (_, r) in rest {
            mesh.push_face(self.face(r));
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

    fn keys(mesh: &Mesh, morton: &Morton) -> Vec<u64> {
        (0..mesh.face_count()).map(|f| face_key(mesh, f, morton)).collect()
    }

    #[test]
    fn new_faces_merge_in_where_they_lie_and_shared_faces_keep_their_order() {
        // Each grid's vertices are all in the next one, so no index is handed out again and no
        // new face can print like an old one elsewhere: the whole LOD is in Morton order.
        let nested = align(&[grid(3, 0.0), grid(6, 0.0), grid(9, 0.0)]);
        // The union of the grids' bounds: the frame `align` keys every LOD in.
        let morton = Morton::new(([0.0; 3], [9.0, 9.0, 0.0]));
        for mesh in &nested {
            let k = keys(mesh, &morton);
            assert!(k.windows(2).all(|w| w[0] <= w[1]), "faces out of Morton order");
        }
        let aligned = align(&[grid(3, 0.0), grid(6, 0.0), grid(6, 0.5), grid(9, 0.0), grid(9, 0.0)]);
        for pair in aligned.windows(2) {
            let position: HashMap<&[u32], usize> = pair[0].faces().enumerate().map(|(i, f)| (f, i)).collect();
            let kept: Vec<usize> = pair[1].faces().filter_map(|f| position.get(f).copied()).collect();
            assert!(kept.windows(2).all(|w| w[0] < w[1]), "shared faces reordered");
        }
        // A LOD identical to the previous one shares everything and comes out byte for byte.
        assert_eq!(aligned[3], aligned[4]);
    }

    #[test]
    fn gone_indices_go_to_new_vertices_near_them() {
        let morton = Morton::new(([0.0; 3], [10.0, 0.0, 0.0]));
        let x = |x: f64| [x, 0.0, 0.0];
        let (matched, rest) = match_along(&[x(0.0), x(10.0)], &[x(9.0), x(1.0), x(5.0)], &morton);
        assert_eq!((matched, rest), (vec![Some(1), Some(0)], vec![2]));
        // The last gone position must leave the next one a new position, even if it lies after.
        let (matched, rest) = match_along(&[x(8.0), x(9.0)], &[x(1.0), x(2.0), x(8.5)], &morton);
        assert_eq!((matched, rest), (vec![Some(1), Some(2)], vec![0]));
        let (matched, rest) = match_along(&[x(2.0), x(3.0), x(4.0)], &[x(9.0)], &morton);
        assert_eq!((matched, rest), (vec![Some(0), None, None], vec![]));

        // A grid moved by half a cell shares no vertex with the one before, so every index is
        // handed out again. Most should go to a point near the one they printed before (not all:
        // neighbours along a Morton curve are not always neighbours in space); handed out at
        // random, about one in seven would.
        let aligned = align(&[grid(6, 0.0), grid(6, 0.5)]);
        let (before, after) = (aligned[0].positions(), aligned[1].positions());
        let near = before.iter().zip(after).filter(|(a, b)| (a[0] - b[0]).hypot(a[1] - b[1]) <= 1.5).count();
        assert!(near * 5 >= before.len() * 3, "{near} of {} indices stay near", before.len());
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
