//! Geometric error between two meshes: a sampled, symmetric Hausdorff distance.
//!
//! [`hausdorff`] samples both surfaces (every vertex, every edge midpoint, every face centroid
//! and, on triangles over twice as long as the finer mesh's mean edge, a barycentric grid) and
//! measures each sample's exact distance to the other surface. A uniform grid over the triangles'
//! bounding boxes keeps each query to the few triangles near the sample, so a 70,000-triangle
//! model against a 20,000-triangle LOD takes a fraction of a second.
//!
//! Sampling makes the result a lower bound of the true Hausdorff distance. The samples are spaced
//! at about one edge of the finer mesh, and the distance to a surface changes by at most the
//! distance between samples, so the gap is a fraction of an edge: enough to rank LODs and to
//! report their error relative to the model's size.
//!
//! ```
//! use tower_delta::lod::Mesh;
//! use tower_delta::lod::distance::hausdorff;
//!
//! let square = |z: f64| {
//!     let corners = vec![[0.0, 0.0, z], [1.0, 0.0, z], [1.0, 1.0, z], [0.0, 1.0, z]];
//!     Mesh::from_triangles(corners, vec![0, 1, 2, 0, 2, 3])
//! };
//! let distance = hausdorff(&square(0.0), &square(0.25));
//! assert!((distance.max - 0.25).abs() < 1e-9);
//! assert!((distance.relative_max() - 0.25 / 2f64.sqrt()).abs() < 1e-9);
//! ```

use super::mesh::Mesh;
use super::vector::{Point, add, cross, dot, length, scale, sub};

/// Edge subdivisions of the sample grid on one triangle, at most: a triangle far larger than the
/// other mesh's edges would otherwise take samples quadratic in its size.
const MAX_SUBDIVISIONS: usize = 16;
/// Grid cells per indexed triangle, at most. Empty cells cost four bytes each; this bounds the
/// grid of a thin or sparse mesh whose bounding box is mostly empty.
const CELLS_PER_TRIANGLE: f64 = 64.0;
/// Grid cells in all, at most (32 MiB of cell offsets).
const MAX_CELLS: f64 = (1u64 << 22) as f64;
/// Triangle references in the grid, at most: a few huge triangles over a fine grid would
/// otherwise be listed in millions of cells.
const MAX_REFERENCES: f64 = (1u64 << 25) as f64;

/// How far apart two surfaces are, in the length units of the models.
///
/// ```
/// use tower_delta::lod::distance::SurfaceDistance;
///
/// let distance = SurfaceDistance { max: 0.002, mean: 0.0003, diagonal: 0.2 };
/// assert!((distance.relative_max() - 0.01).abs() < 1e-12);
/// ```
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfaceDistance {
    /// The symmetric Hausdorff distance: the largest distance from a sample of either surface to
    /// the other surface. Infinite when exactly one of the meshes has no triangles.
    pub max: f64,
    /// The mean distance over the samples of both surfaces.
    pub mean: f64,
    /// The bounding-box diagonal of the first mesh, the scale to report the error against.
    pub diagonal: f64,
}

impl SurfaceDistance {
    /// [`max`](Self::max) as a fraction of [`diagonal`](Self::diagonal): `0.01` is one percent of
    /// the model's size. A model with no extent yields 0 when the surfaces coincide and infinity
    /// otherwise.
    ///
    /// ```
    /// use tower_delta::lod::distance::SurfaceDistance;
    ///
    /// assert_eq!(SurfaceDistance { max: 1.0, mean: 0.5, diagonal: 4.0 }.relative_max(), 0.25);
    /// assert_eq!(SurfaceDistance { max: 0.0, mean: 0.0, diagonal: 0.0 }.relative_max(), 0.0);
    /// ```
    pub fn relative_max(&self) -> f64 {
        if self.diagonal > 0.0 {
            self.max / self.diagonal
        } else if self.max == 0.0 {
            0.0
        } else {
            f64::INFINITY
        }
    }
}

/// The symmetric Hausdorff distance between the surfaces of `a` and `b`, approximated by sampling
/// both (see the [module documentation](self)).
///
/// Polygons are fanned into triangles. Faces with an index out of range or a non-finite corner
/// are ignored rather than reported: this is a measurement, and [`Mesh::validate`] is the place to
/// reject such a mesh. Two meshes without triangles are at distance 0; one without triangles is
/// infinitely far from one with.
///
/// ```
/// use tower_delta::lod::Mesh;
/// use tower_delta::lod::distance::hausdorff;
///
/// let triangle = Mesh::from_triangles(vec![[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], vec![0, 1, 2]);
/// let distance = hausdorff(&triangle, &triangle);
/// assert!(distance.max < 1e-12);
/// assert_eq!(distance.diagonal, 2f64.sqrt());
/// ```
pub fn hausdorff(a: &Mesh, b: &Mesh) -> SurfaceDistance {
    let diagonal = a.bounds().map_or(0.0, |(lo, hi)| length(sub(hi, lo)));
    let surface_a = Surface::new(a);
    let surface_b = Surface::new(b);
    match (surface_a.triangles.is_empty(), surface_b.triangles.is_empty()) {
        (true, true) => return SurfaceDistance { max: 0.0, mean: 0.0, diagonal },
        (true, false) | (false, true) => {
            return SurfaceDistance { max: f64::INFINITY, mean: f64::INFINITY, diagonal };
        }
        (false, false) => {}
    }
    // Both directions sample at the finer mesh's spacing: the coarse mesh's large triangles are
    // where it strays from the fine one, and the fine mesh's vertices already sample it densely.
    let spacing = surface_a.mean_edge().min(surface_b.mean_edge());
    let a_to_b = Grid::new(&surface_b).one_sided(surface_a.samples(spacing));
    let b_to_a = Grid::new(&surface_a).one_sided(surface_b.samples(spacing));
    let count = a_to_b.count + b_to_a.count;
    let mean = if count == 0 { 0.0 } else { (a_to_b.sum + b_to_a.sum) / count as f64 };
    SurfaceDistance { max: a_to_b.max.max(b_to_a.max), mean, diagonal }
}

/// The usable triangles of a mesh.
struct Surface<'a> {
    positions: &'a [Point],
    triangles: Vec<[u32; 3]>,
}

impl<'a> Surface<'a> {
    fn new(mesh: &'a Mesh) -> Self {
        let positions = mesh.positions();
        let usable = |i: u32| positions.get(i as usize).is_some_and(|p| p.iter().all(|c| c.is_finite()));
        let triangles = mesh.triangles().filter(|t| t.iter().all(|&i| usable(i))).collect();
        Self { positions, triangles }
    }

    fn corners(&self, t: [u32; 3]) -> [Point; 3] {
        t.map(|i| self.positions[i as usize])
    }

    fn mean_edge(&self) -> f64 {
        let total: f64 = self
            .triangles
            .iter()
            .map(|&t| {
                let [a, b, c] = self.corners(t);
                length(sub(b, a)) + length(sub(c, b)) + length(sub(a, c))
            })
            .sum();
        total / (3 * self.triangles.len()).max(1) as f64
    }

    /// Vertices, edge midpoints, centroids and, on triangles over twice as long as `spacing`, a
    /// barycentric grid of about that spacing.
    fn samples(&self, spacing: f64) -> Vec<Point> {
        let mut used = vec![false; self.positions.len()];
        let mut edges = Vec::with_capacity(3 * self.triangles.len());
        let mut samples = Vec::with_capacity(6 * self.triangles.len());
        for &t in &self.triangles {
            let [a, b, c] = self.corners(t);
            for k in 0..3 {
                used[t[k] as usize] = true;
                let (i, j) = (t[k], t[(k + 1) % 3]);
                edges.push((i.min(j), i.max(j)));
            }
            samples.push(scale(add(add(a, b), c), 1.0 / 3.0));
            let longest = length(sub(b, a)).max(length(sub(c, b))).max(length(sub(a, c)));
            let steps = if spacing > 0.0 { ((longest / spacing).ceil() as usize).min(MAX_SUBDIVISIONS) } else { 1 };
            // Two steps would only repeat the edge midpoints.
            if steps > 2 {
                let (ab, ac) = (sub(b, a), sub(c, a));
                for i in 0..=steps {
                    for j in 0..=steps - i {
                        let corner = (i == 0 && j == 0) || i == steps || j == steps;
                        if !corner {
                            let (s, r) = (i as f64 / steps as f64, j as f64 / steps as f64);
                            samples.push(add(a, add(scale(ab, s), scale(ac, r))));
                        }
                    }
                }
            }
        }
        samples.extend(self.positions.iter().zip(&used).filter(|&(_, &u)| u).map(|(&p, _)| p));
        edges.sort_unstable();
        edges.dedup();
        let positions = self.positions;
        samples.extend(edges.iter().map(|&(i, j)| scale(add(positions[i as usize], positions[j as usize]), 0.5)));
        samples
    }
}

/// The largest, summed and counted distances of a set of samples to a surface.
struct OneSided {
    max: f64,
    sum: f64,
    count: usize,
}

/// A uniform grid of cells, each listing the triangles whose bounding box meets it.
struct Grid {
    triangles: Vec<[Point; 3]>,
    boxes: Vec<[Point; 2]>,
    origin: Point,
    /// The upper corner of the triangles' bounding box (`origin` is the lower).
    top: Point,
    cell: f64,
    dims: [usize; 3],
    /// Cell `c` lists `items[starts[c]..starts[c + 1]]`.
    starts: Vec<usize>,
    items: Vec<u32>,
}

impl Grid {
    fn new(surface: &Surface<'_>) -> Self {
        let triangles: Vec<[Point; 3]> = surface.triangles.iter().map(|&t| surface.corners(t)).collect();
        let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        for p in triangles.iter().flatten() {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        let extent = sub(hi, lo);
        let boxes: Vec<[Point; 2]> = triangles.iter().map(bounding_box).collect();
        let max_cells = (CELLS_PER_TRIANGLE * triangles.len() as f64).clamp(1.0, MAX_CELLS);
        // A one-cell grid lists each triangle once, which the estimate below counts as up to
        // eight: allowing that many keeps the coarsening loop finite on any mesh.
        let max_references = MAX_REFERENCES.max(8.0 * triangles.len() as f64);
        // Cells one and a half edges wide hold a handful of triangles each, so most queries
        // finish in the sample's own cell (on the bunny, 1 to 2 edges time the same, 0.7 and 3
        // are slower); the caps coarsen the grid for sparse or very uneven meshes.
        let mut cell = 1.5 * surface.mean_edge();
        let mut dims = [1usize; 3];
        if extent.iter().all(|e| e.is_finite()) && cell.is_finite() && cell > 0.0 {
            loop {
                let d = extent.map(|e| (e / cell).ceil().max(1.0));
                let references: f64 = boxes
                    .iter()
                    .map(|b| (0..3).map(|k| ((b[1][k] - b[0][k]) / cell).ceil() + 1.0).product::<f64>())
                    .sum();
                if d[0] * d[1] * d[2] <= max_cells && references <= max_references {
                    dims = d.map(|x| x as usize);
                    break;
                }
                cell *= 1.5;
            }
        } else {
            // No usable scale: one cell, so every query is a plain scan.
            cell = f64::INFINITY;
        }
        let mut grid =
            Grid { triangles, boxes, origin: lo, top: hi, cell, dims, starts: Vec::new(), items: Vec::new() };
        // Triangles numbered in cell order sit together in memory, as do the samples queried in
        // cell order: input meshes list their faces in no spatial order, and chasing them
        // through memory costs more than the distance tests.
        let mut order: Vec<usize> = (0..grid.triangles.len()).collect();
        order.sort_by_cached_key(|&t| grid.index(grid.cell_of(grid.boxes[t][0])));
        grid.triangles = order.iter().map(|&t| grid.triangles[t]).collect();
        grid.boxes = order.iter().map(|&t| grid.boxes[t]).collect();
        let ranges: Vec<[[usize; 3]; 2]> =
            grid.boxes.iter().map(|b| [grid.cell_of(b[0]), grid.cell_of(b[1])]).collect();
        let mut counts = vec![0usize; dims[0] * dims[1] * dims[2] + 1];
        for r in &ranges {
            grid.for_each_cell(r, |c| counts[c + 1] += 1);
        }
        for c in 1..counts.len() {
            counts[c] += counts[c - 1];
        }
        let mut next = counts.clone();
        let mut items = vec![0u32; counts.last().copied().unwrap_or(0)];
        for (t, r) in ranges.iter().enumerate() {
            grid.for_each_cell(r, |c| {
                items[next[c]] = t as u32;
                next[c] += 1;
            });
        }
        grid.starts = counts;
        grid.items = items;
        grid
    }

    /// The cell holding `p`, clamped into the grid.
    fn cell_of(&self, p: Point) -> [usize; 3] {
        std::array::from_fn(|k| {
            let x = ((p[k] - self.origin[k]) / self.cell).floor();
            // NaN (a point at infinity over an infinite cell) lands in cell 0 like any other.
            if x >= 0.0 { (x as usize).min(self.dims[k] - 1) } else { 0 }
        })
    }

    fn index(&self, c: [usize; 3]) -> usize {
        (c[2] * self.dims[1] + c[1]) * self.dims[0] + c[0]
    }

    fn for_each_cell(&self, range: &[[usize; 3]; 2], mut f: impl FnMut(usize)) {
        for z in range[0][2]..=range[1][2] {
            for y in range[0][1]..=range[1][1] {
                for x in range[0][0]..=range[1][0] {
                    f(self.index([x, y, z]));
                }
            }
        }
    }

    /// The cells of `range` at Chebyshev distance exactly `r` from `center`: the shell around
    /// the cells searched before.
    fn for_each_cell_of_shell(
        &self,
        center: [usize; 3],
        r: usize,
        range: &[[usize; 3]; 2],
        mut f: impl FnMut(usize, [usize; 3]),
    ) {
        for z in range[0][2]..=range[1][2] {
            let dz = z.abs_diff(center[2]);
            for y in range[0][1]..=range[1][1] {
                let dyz = dz.max(y.abs_diff(center[1]));
                if dyz == r {
                    for x in range[0][0]..=range[1][0] {
                        f(self.index([x, y, z]), [x, y, z]);
                    }
                } else {
                    // A row through the inside of the shell meets it in its two end cells.
                    for x in center[0].checked_sub(r).into_iter().chain([center[0] + r]) {
                        if (range[0][0]..=range[1][0]).contains(&x) {
                            f(self.index([x, y, z]), [x, y, z]);
                        }
                    }
                }
            }
        }
    }

    fn one_sided(&self, mut samples: Vec<Point>) -> OneSided {
        samples.sort_by_cached_key(|&p| self.index(self.cell_of(p)));
        let mut seen = vec![0u32; self.triangles.len()];
        let mut result = OneSided { max: 0.0, sum: 0.0, count: 0 };
        let mut query = 0u32;
        for &p in &samples {
            // Query numbers start at 1, so a fresh `seen` marks nothing.
            query = query.wrapping_add(1);
            if query == 0 {
                seen.fill(0);
                query = 1;
            }
            let d = self.nearest_squared(p, &mut seen, query).sqrt();
            result.max = result.max.max(d);
            result.sum += d;
            result.count += 1;
        }
        result
    }

    /// The squared distance from `p` to the nearest triangle: cells are searched in growing
    /// shells around `p`'s cell until the nearest triangle found is closer than anything outside
    /// the searched block can be.
    fn nearest_squared(&self, p: Point, seen: &mut [u32], query: u32) -> f64 {
        let center = self.cell_of(p);
        let mut best = f64::INFINITY;
        for r in 0usize.. {
            let lo: [usize; 3] = std::array::from_fn(|k| center[k].saturating_sub(r));
            let hi: [usize; 3] = std::array::from_fn(|k| (center[k] + r).min(self.dims[k] - 1));
            self.for_each_cell_of_shell(center, r, &[lo, hi], |c, xyz| {
                // Cells of the shell farther than the best so far cannot hold a nearer triangle.
                let cell_box =
                    [0, 1].map(|e| std::array::from_fn(|k| self.origin[k] + (xyz[k] + e) as f64 * self.cell));
                if r > 0 && squared_distance_to_box(p, &cell_box) >= best {
                    return;
                }
                let offsets = self.starts[c]..self.starts[c + 1];
                for &t in &self.items[offsets] {
                    let t = t as usize;
                    // A triangle whose box is no nearer than the best so far cannot be nearer.
                    if seen[t] != query && squared_distance_to_box(p, &self.boxes[t]) < best {
                        best = best.min(squared_distance_to_triangle(p, &self.triangles[t]));
                    }
                    seen[t] = query;
                }
            });
            // The triangles not searched yet lie beyond one of the block's faces, inside the
            // triangles' bounding box: none is nearer than the nearest of those six slabs. A side
            // at the grid's edge has nothing beyond it.
            let grid_box = [self.origin, self.top];
            let mut bound = f64::INFINITY;
            for k in 0..3 {
                if lo[k] > 0 {
                    let mut slab = grid_box;
                    slab[1][k] = self.origin[k] + lo[k] as f64 * self.cell;
                    bound = bound.min(squared_distance_to_box(p, &slab));
                }
                if hi[k] + 1 < self.dims[k] {
                    let mut slab = grid_box;
                    slab[0][k] = self.origin[k] + (hi[k] + 1) as f64 * self.cell;
                    bound = bound.min(squared_distance_to_box(p, &slab));
                }
            }
            if bound == f64::INFINITY || best <= bound {
                break;
            }
        }
        best
    }
}

/// The squared distance from `p` to the triangle `t`, by the Voronoi regions of its vertices,
/// edges and face (Ericson, *Real-Time Collision Detection*, 5.1.5).
fn squared_distance_to_triangle(p: Point, t: &[Point; 3]) -> f64 {
    let q = closest_point_on_triangle(p, t);
    let d = sub(p, q);
    dot(d, d)
}

fn closest_point_on_triangle(p: Point, [a, b, c]: &[Point; 3]) -> Point {
    let (a, b, c) = (*a, *b, *c);
    let ab = sub(b, a);
    let ac = sub(c, a);
    let normal = cross(ab, ac);
    if dot(normal, normal) == 0.0 {
        // Collinear or coincident corners: the region formulas below divide by zero, and the
        // triangle is its three edges anyway.
        return [(a, b), (b, c), (c, a)]
            .into_iter()
            .map(|(s, e)| closest_point_on_segment(p, s, e))
            .min_by(|x, y| dot(sub(p, *x), sub(p, *x)).total_cmp(&dot(sub(p, *y), sub(p, *y))))
            .unwrap_or(a);
    }
    let ap = sub(p, a);
    let d1 = dot(ab, ap);
    let d2 = dot(ac, ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return a;
    }
    let bp = sub(p, b);
    let d3 = dot(ab, bp);
    let d4 = dot(ac, bp);
    if d3 >= 0.0 && d4 <= d3 {
        return b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return add(a, scale(ab, d1 / (d1 - d3)));
    }
    let cp = sub(p, c);
    let d5 = dot(ab, cp);
    let d6 = dot(ac, cp);
    if d6 >= 0.0 && d5 <= d6 {
        return c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return add(a, scale(ac, d2 / (d2 - d6)));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && d4 - d3 >= 0.0 && d5 - d6 >= 0.0 {
        return add(b, scale(sub(c, b), (d4 - d3) / ((d4 - d3) + (d5 - d6))));
    }
    let denominator = va + vb + vc;
    add(a, add(scale(ab, vb / denominator), scale(ac, vc / denominator)))
}

fn closest_point_on_segment(p: Point, s: Point, e: Point) -> Point {
    let d = sub(e, s);
    let len2 = dot(d, d);
    if len2 == 0.0 {
        return s;
    }
    add(s, scale(d, (dot(sub(p, s), d) / len2).clamp(0.0, 1.0)))
}

fn squared_distance_to_box(p: Point, [lo, hi]: &[Point; 2]) -> f64 {
    let gap: Point = std::array::from_fn(|k| (lo[k] - p[k]).max(p[k] - hi[k]).max(0.0));
    dot(gap, gap)
}

fn bounding_box(t: &[Point; 3]) -> [Point; 2] {
    let lo = std::array::from_fn(|k| t[0][k].min(t[1][k]).min(t[2][k]));
    let hi = std::array::from_fn(|k| t[0][k].max(t[1][k]).max(t[2][k]));
    [lo, hi]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(z: f64) -> Mesh {
        let corners = vec![[0.0, 0.0, z], [1.0, 0.0, z], [1.0, 1.0, z], [0.0, 1.0, z]];
        Mesh::from_triangles(corners, vec![0, 1, 2, 0, 2, 3])
    }

    /// A wavy `n` × `n` height field over the unit square.
    fn wavy_grid(n: u32, amplitude: f64) -> Mesh {
        let mut mesh = Mesh::new();
        for j in 0..n {
            for i in 0..n {
                let (x, y) = (f64::from(i) / f64::from(n - 1), f64::from(j) / f64::from(n - 1));
                mesh.push_vertex([x, y, amplitude * (7.0 * x).sin() * (5.0 * y).cos()]);
            }
        }
        for j in 0..n - 1 {
            for i in 0..n - 1 {
                let v = j * n + i;
                mesh.push_face(&[v, v + 1, v + n + 1, v + n]);
            }
        }
        mesh
    }

    fn close(a: Point, b: Point) -> bool {
        length(sub(a, b)) < 1e-12
    }

    #[test]
    fn identical_meshes_are_at_distance_zero() {
        let mesh = wavy_grid(20, 0.1);
        let distance = hausdorff(&mesh, &mesh);
        assert!(distance.max < 1e-12, "{distance:?}");
        assert!(distance.mean < 1e-12, "{distance:?}");
        assert!(distance.relative_max() < 1e-12);
    }

    #[test]
    fn square_shifted_along_its_normal_is_at_the_shift() {
        let distance = hausdorff(&square(0.0), &square(0.1));
        assert!((distance.max - 0.1).abs() < 1e-9, "{distance:?}");
        assert!((distance.mean - 0.1).abs() < 1e-9, "{distance:?}");
        assert_eq!(distance.diagonal, 2f64.sqrt());
    }

    #[test]
    fn symmetric_in_its_arguments() {
        let fine = wavy_grid(30, 0.1);
        let coarse = wavy_grid(6, 0.1);
        let ab = hausdorff(&fine, &coarse);
        let ba = hausdorff(&coarse, &fine);
        assert!(ab.max > 0.0);
        assert!((ab.max - ba.max).abs() < 1e-12, "{ab:?} {ba:?}");
    }

    #[test]
    fn closest_point_in_each_region() {
        let t = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        // Vertex regions.
        assert!(close(closest_point_on_triangle([-1.0, -1.0, 0.5], &t), t[0]));
        assert!(close(closest_point_on_triangle([2.0, -0.5, 0.0], &t), t[1]));
        assert!(close(closest_point_on_triangle([-0.5, 3.0, -1.0], &t), t[2]));
        // Edge regions.
        assert!(close(closest_point_on_triangle([0.25, -1.0, 2.0], &t), [0.25, 0.0, 0.0]));
        assert!(close(closest_point_on_triangle([1.0, 1.0, 0.0], &t), [0.5, 0.5, 0.0]));
        assert!(close(closest_point_on_triangle([-2.0, 0.75, 1.0], &t), [0.0, 0.75, 0.0]));
        // Face region, on either side.
        assert!(close(closest_point_on_triangle([0.25, 0.25, 3.0], &t), [0.25, 0.25, 0.0]));
        assert_eq!(squared_distance_to_triangle([0.2, 0.3, -2.0], &t), 4.0);
        assert!((squared_distance_to_triangle([0.25, -1.0, 2.0], &t) - 5.0).abs() < 1e-12);
        assert!((squared_distance_to_triangle([-1.0, -1.0, 0.0], &t) - 2.0).abs() < 1e-12);
    }

    #[test]
    fn degenerate_triangle_is_its_edges() {
        let line = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]];
        assert!(close(closest_point_on_triangle([1.5, 1.0, 0.0], &line), [1.5, 0.0, 0.0]));
        let point = [[1.0, 1.0, 1.0]; 3];
        assert_eq!(squared_distance_to_triangle([1.0, 1.0, 3.0], &point), 4.0);
    }

    #[test]
    fn grid_search_matches_brute_force() {
        let target = wavy_grid(25, 0.2);
        let surface = Surface::new(&target);
        let grid = Grid::new(&surface);
        assert!(grid.dims.iter().product::<usize>() > 1, "the test must exercise more than one cell");
        let probe = wavy_grid(17, -0.3);
        let samples = Surface::new(&probe).samples(0.01);
        let mut seen = vec![0u32; grid.triangles.len()];
        // Points well off the grid's box exercise the clamped shells.
        let far = [[-3.0, 0.5, 0.0], [0.5, 0.5, 4.0], [2.0, -2.0, -1.0]];
        for (query, &p) in samples.iter().chain(&far).enumerate() {
            let brute = grid.triangles.iter().map(|t| squared_distance_to_triangle(p, t)).fold(f64::INFINITY, f64::min);
            assert_eq!(grid.nearest_squared(p, &mut seen, query as u32 + 1), brute, "sample {p:?}");
        }
    }

    #[test]
    fn large_triangles_are_sampled_inside() {
        // One large triangle over a fine grid of the same plane with a square hole under the
        // triangle's interior: its vertices, edge midpoints and centroid all lie on the grid, only
        // the interior samples see the hole.
        let coarse = Mesh::from_triangles(vec![[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], vec![0, 1, 2]);
        let n = 41;
        let mut fine = Mesh::new();
        for j in 0..n {
            for i in 0..n {
                fine.push_vertex([f64::from(i) / 40.0, f64::from(j) / 40.0, 0.0]);
            }
        }
        for j in 0..n - 1 {
            for i in 0..n - 1 {
                let in_hole = (4..12).contains(&i) && (4..12).contains(&j);
                if i + j + 2 < n && !in_hole {
                    let v = j * n + i;
                    fine.push_face(&[v, v + 1, v + n + 1, v + n]);
                }
            }
        }
        let distance = hausdorff(&coarse, &fine);
        assert!(distance.max > 0.08, "{distance:?}");
        assert!(hausdorff(&fine, &coarse).max > 0.08);
    }

    #[test]
    fn distant_copy_is_at_its_offset() {
        // Samples far outside the other mesh's grid must still end their search early.
        let near = wavy_grid(60, 0.0);
        let positions = near.positions().iter().map(|p| [p[0] + 0.5, p[1], p[2] + 40.0]).collect();
        let far = Mesh::from_triangles(positions, near.triangles().flatten().collect());
        let start = std::time::Instant::now();
        let distance = hausdorff(&near, &far);
        assert!((distance.max - (40.0f64 * 40.0 + 0.25).sqrt()).abs() < 1e-9, "{distance:?}");
        assert!(start.elapsed() < std::time::Duration::from_secs(2), "{:?}", start.elapsed());
    }

    #[test]
    fn empty_and_invalid_input() {
        let empty = Mesh::new();
        assert_eq!(hausdorff(&empty, &empty).max, 0.0);
        assert_eq!(hausdorff(&square(0.0), &empty).max, f64::INFINITY);
        assert_eq!(hausdorff(&empty, &square(0.0)).relative_max(), f64::INFINITY);
        let mut broken = square(0.0);
        broken.push_face(&[0, 1, 99]);
        assert!(hausdorff(&broken, &square(0.0)).max < 1e-12);
    }
}
