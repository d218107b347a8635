//! The background grid and its lattice of interaction nodes.
//!
//! A box `[lower, upper]` split into `cells` uniform cells per axis carries Q_k velocity elements.
//! Their DoF points form a uniform lattice of `k * cells + 1` nodes per axis with spacing `h / k`;
//! these lattice nodes are the Eulerian interaction nodes of the coupling. Lattice arrays are flat
//! in C order over [`Grid::shape`] (the last axis varies fastest).

use crate::error::{fmt_point, CoreError};
use rayon::prelude::*;

/// Default tolerance of [`Grid::locate`], in lattice spacings.
pub const DEFAULT_LOCATE_TOL: f64 = 1e-6;

/// A uniform box grid in 2D or 3D and the lattice of its velocity DoF points.
#[derive(Debug, Clone, PartialEq)]
pub struct Grid {
    dim: usize,
    lower: [f64; 3],
    upper: [f64; 3],
    cells: [usize; 3],
    order: usize,
    shape: [usize; 3],
    spacing: [f64; 3],
    /// Lattice intervals per unit length, `order * cells / (upper - lower)`.
    inv_spacing: [f64; 3],
}

impl Grid {
    /// A grid on the box `[lower, upper]` with `cells` cells per axis and velocity order `order`
    /// (1 or 2). `lower`, `upper` and `cells` must all have length 2 or all length 3.
    pub fn new(lower: &[f64], upper: &[f64], cells: &[usize], order: usize) -> Result<Self, CoreError> {
        let dim = lower.len();
        if !(dim == 2 || dim == 3) || upper.len() != dim || cells.len() != dim {
            return Err(CoreError::InvalidGrid(format!(
                "grid: lower, upper and cells must all have length 2 or all length 3, got {}, {} and {}",
                lower.len(),
                upper.len(),
                cells.len()
            )));
        }
        if !(order == 1 || order == 2) {
            return Err(CoreError::InvalidGrid(format!("grid: velocity order must be 1 or 2, got {order}")));
        }
        let mut g = Grid { dim, lower: [0.0; 3], upper: [0.0; 3], cells: [1; 3], order, shape: [1; 3], spacing: [1.0; 3], inv_spacing: [1.0; 3] };
        for a in 0..dim {
            let (lo, hi, n) = (lower[a], upper[a], cells[a]);
            if !(lo.is_finite() && hi.is_finite() && hi > lo) {
                return Err(CoreError::InvalidGrid(format!("grid: axis {a} needs finite bounds with lower < upper, got [{lo}, {hi}]")));
            }
            if n == 0 {
                return Err(CoreError::InvalidGrid(format!("grid: axis {a} needs at least one cell, got 0")));
            }
            let Some(intervals) = n.checked_mul(order).filter(|i| i.checked_add(1).is_some()) else {
                return Err(CoreError::InvalidGrid(format!("grid: axis {a} has too many cells ({n})")));
            };
            g.lower[a] = lo;
            g.upper[a] = hi;
            g.cells[a] = n;
            g.shape[a] = intervals + 1;
            g.spacing[a] = (hi - lo) / intervals as f64;
            g.inv_spacing[a] = intervals as f64 / (hi - lo);
        }
        let nodes: Option<usize> = g.shape[..dim].iter().try_fold(1usize, |acc, &s| acc.checked_mul(s));
        if nodes.is_none() {
            return Err(CoreError::InvalidGrid("grid: too many lattice nodes".into()));
        }
        Ok(g)
    }

    /// Spatial dimension, 2 or 3.
    pub fn dim(&self) -> usize {
        self.dim
    }
    /// Lower corner of the box.
    pub fn lower(&self) -> &[f64] {
        &self.lower[..self.dim]
    }
    /// Upper corner of the box.
    pub fn upper(&self) -> &[f64] {
        &self.upper[..self.dim]
    }
    /// Cells per axis.
    pub fn cells(&self) -> &[usize] {
        &self.cells[..self.dim]
    }
    /// Velocity element order k.
    pub fn order(&self) -> usize {
        self.order
    }
    /// Lattice nodes per axis, `k * cells + 1`.
    pub fn shape(&self) -> &[usize] {
        &self.shape[..self.dim]
    }
    /// Lattice spacing per axis, `h / k`.
    pub fn spacing(&self) -> &[f64] {
        &self.spacing[..self.dim]
    }
    /// Number of lattice nodes, the product of [`Grid::shape`].
    pub fn num_nodes(&self) -> usize {
        self.shape().iter().product()
    }
    /// Volume (area in 2D) of one lattice cell, the product of [`Grid::spacing`].
    pub fn lattice_cell_volume(&self) -> f64 {
        self.spacing().iter().product()
    }

    /// Lattice intervals per unit length per axis, `1 / spacing` as used by
    /// [`Grid::lattice_coordinate`].
    pub(crate) fn inv_spacing(&self) -> &[f64] {
        &self.inv_spacing[..self.dim]
    }

    /// Lattice coordinate of `x` along `axis`: 0 at `lower`, `k * cells` at `upper`.
    #[inline(always)]
    pub fn lattice_coordinate(&self, axis: usize, x: f64) -> f64 {
        (x - self.lower[axis]) * self.inv_spacing[axis]
    }

    /// Flat C-order index of the lattice node with per-axis indices `idx`.
    pub fn flat_index(&self, idx: &[usize]) -> usize {
        idx.iter().zip(self.shape()).fold(0, |acc, (&i, &n)| acc * n + i)
    }

    /// Coordinates of all lattice nodes, `(num_nodes, dim)` row-major, in C order over the shape.
    pub fn node_coordinates(&self) -> Vec<f64> {
        let d = self.dim;
        let mut out = vec![0.0; self.num_nodes() * d];
        out.par_chunks_mut(d).enumerate().for_each(|(flat, p)| {
            let mut rem = flat;
            for a in (0..d).rev() {
                let i = rem % self.shape[a];
                rem /= self.shape[a];
                p[a] = if i + 1 == self.shape[a] { self.upper[a] } else { self.lower[a] + i as f64 * self.spacing[a] };
            }
        });
        out
    }

    /// Whether the point lies in the closed box (false for non-finite coordinates).
    #[inline(always)]
    pub fn contains(&self, p: &[f64]) -> bool {
        p.iter().enumerate().all(|(a, &x)| x >= self.lower[a] && x <= self.upper[a])
    }

    /// Human-readable box, `[0, 1] x [0, 2]`.
    pub fn describe_box(&self) -> String {
        (0..self.dim).map(|a| format!("[{}, {}]", self.lower[a], self.upper[a])).collect::<Vec<_>>().join(" x ")
    }

    /// Flat lattice index of each coordinate in `coords` (`n * dim` values, row-major).
    ///
    /// `tol` is in lattice spacings: a coordinate within `tol` of a lattice node maps to it; one
    /// farther from every node, or outside the box by more than `tol`, is an error that names the
    /// DoF (its row in `coords`) and its coordinates.
    pub fn locate(&self, coords: &[f64], tol: f64) -> Result<Vec<usize>, CoreError> {
        let d = self.dim;
        if coords.len() % d != 0 {
            return Err(CoreError::Shape(format!("locate: coordinates must have {d} values per DoF, got {} values", coords.len())));
        }
        if !(tol.is_finite() && (0.0..0.5).contains(&tol)) {
            return Err(CoreError::Shape(format!("locate: tolerance must be in [0, 0.5) lattice spacings, got {tol}")));
        }
        let mut out = Vec::with_capacity(coords.len() / d);
        for (dof, p) in coords.chunks_exact(d).enumerate() {
            let mut flat = 0usize;
            for a in 0..d {
                let s = self.lattice_coordinate(a, p[a]);
                let last = (self.shape[a] - 1) as f64;
                if !(s >= -tol && s <= last + tol) {
                    return Err(CoreError::NotOnLattice(format!("DoF {dof} at {} is outside the box {}", fmt_point(p), self.describe_box())));
                }
                let j = s.round();
                if (s - j).abs() > tol {
                    return Err(CoreError::NotOnLattice(format!(
                        "DoF {dof} at {} is not a lattice point: {} lattice spacings from the nearest node along axis {a} \
                         (lattice spacing {}, tolerance {tol} spacings)",
                        fmt_point(p),
                        (s - j).abs(),
                        self.spacing[a]
                    )));
                }
                flat = flat * self.shape[a] + (j.clamp(0.0, last) as usize);
            }
            out.push(flat);
        }
        Ok(out)
    }

    /// Checks that every Lagrangian point (`m * dim` values) is finite and inside the closed box;
    /// the error names the first offending point by index and coordinates.
    pub fn check_points(&self, points: &[f64]) -> Result<usize, CoreError> {
        let d = self.dim;
        if points.len() % d != 0 {
            return Err(CoreError::Shape(format!("points must have {d} coordinates each (the grid is {d}D), got {} values", points.len())));
        }
        // Chunks of points checked sequentially (a per-point parallel search costs more than
        // the check); the first bad point of the first bad chunk is the first bad point.
        const CHUNK: usize = 4096;
        let first_bad = points
            .par_chunks(CHUNK * d)
            .enumerate()
            .filter_map(|(c, chunk)| chunk.chunks_exact(d).position(|p| !self.contains(p)).map(|i| c * CHUNK + i))
            .min();
        match first_bad {
            None => Ok(points.len() / d),
            Some(i) => {
                let p = &points[i * d..(i + 1) * d];
                let what = if p.iter().all(|x| x.is_finite()) { "is outside the box" } else { "is not finite; the box is" };
                let count = points[i * d..].par_chunks(CHUNK * d).map(|c| c.chunks_exact(d).filter(|p| !self.contains(p)).count()).sum();
                Err(CoreError::PointOutsideBox {
                    message: format!("Lagrangian point {i} at {} {what} {}", fmt_point(p), self.describe_box()),
                    index: i,
                    count,
                })
            }
        }
    }

    /// The one wall policy for Lagrangian points (`m * dim` values, changed in place): a
    /// coordinate at most `tolerance` lattice spacings outside the box is moved onto the wall;
    /// then every point must be inside the closed box, else the error of
    /// [`Grid::check_points`] names the first one outside (and counts them). `tolerance = 0`
    /// only checks. On error `points` may have been partly clipped.
    pub fn clip_to_box(&self, points: &mut [f64], tolerance: f64) -> Result<usize, CoreError> {
        let d = self.dim;
        if !(tolerance.is_finite() && tolerance >= 0.0) {
            return Err(CoreError::Shape(format!("clip to box: tolerance must be finite and >= 0 lattice spacings, got {tolerance}")));
        }
        if points.len() % d == 0 && tolerance > 0.0 {
            points.par_chunks_mut(d).for_each(|p| {
                for (a, x) in p.iter_mut().enumerate() {
                    let (lo, hi, tol) = (self.lower[a], self.upper[a], tolerance * self.spacing[a]);
                    if *x >= lo - tol && *x <= hi + tol {
                        *x = x.clamp(lo, hi);
                    }
                }
            });
        }
        self.check_points(points)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lattice_shape_and_spacing() {
        let g = Grid::new(&[0.0, 0.0], &[1.0, 1.0], &[16, 16], 2).unwrap();
        assert_eq!(g.shape(), &[33, 33]);
        assert_eq!(g.spacing(), &[1.0 / 32.0, 1.0 / 32.0]);
        let g = Grid::new(&[0.0, -1.0, 2.0], &[8.0, 0.61, 3.0], &[256, 64, 3], 1).unwrap();
        assert_eq!(g.shape(), &[257, 65, 4]);
        assert_eq!(g.num_nodes(), 257 * 65 * 4);
        assert!((g.spacing()[1] - 1.61 / 64.0).abs() < 1e-16);
    }

    #[test]
    fn invalid_grids_are_errors_that_say_why() {
        let e = |r: Result<Grid, CoreError>| r.unwrap_err().to_string();
        assert!(e(Grid::new(&[0.0], &[1.0], &[4], 2)).contains("length 2 or all length 3"));
        assert!(e(Grid::new(&[0.0, 0.0], &[1.0, 1.0, 1.0], &[4, 4], 2)).contains("length 2 or all length 3"));
        assert!(e(Grid::new(&[0.0, 0.0], &[1.0, 1.0], &[4, 4], 3)).contains("order must be 1 or 2"));
        assert!(e(Grid::new(&[0.0, 0.0], &[1.0, 0.0], &[4, 4], 2)).contains("axis 1"));
        assert!(e(Grid::new(&[0.0, 0.0], &[1.0, f64::NAN], &[4, 4], 2)).contains("finite"));
        assert!(e(Grid::new(&[0.0, 0.0], &[1.0, 1.0], &[4, 0], 2)).contains("at least one cell"));
        assert!(e(Grid::new(&[0.0, 0.0], &[1.0, 1.0], &[1 << 63, 2], 2)).contains("axis 0 has too many cells"));
        assert!(e(Grid::new(&[0.0, 0.0], &[1.0, 1.0], &[usize::MAX, 2], 1)).contains("too many cells"));
        assert!(e(Grid::new(&[0.0, 0.0], &[1.0, 1.0], &[1 << 40, 1 << 40], 1)).contains("too many lattice nodes"));
    }

    #[test]
    fn locate_inverts_node_coordinates() {
        for (dim, order) in [(2, 1), (2, 2), (3, 1), (3, 2)] {
            let lower = vec![-0.3; dim];
            let upper: Vec<f64> = (0..dim).map(|a| 0.7 + a as f64).collect();
            let cells: Vec<usize> = (0..dim).map(|a| 3 + a).collect();
            let g = Grid::new(&lower, &upper, &cells, order).unwrap();
            let mut x = g.node_coordinates();
            for (i, v) in x.iter_mut().enumerate() {
                *v += if i % 2 == 0 { 1e-12 } else { -1e-12 };
            }
            let idx = g.locate(&x, DEFAULT_LOCATE_TOL).unwrap();
            assert_eq!(idx, (0..g.num_nodes()).collect::<Vec<_>>());
        }
    }

    #[test]
    fn locate_names_the_dof_off_the_lattice_or_outside() {
        let g = Grid::new(&[0.0, 0.0], &[1.0, 1.0], &[4, 4], 2).unwrap();
        let e = g.locate(&[0.0, 0.0, 0.5, 0.3], DEFAULT_LOCATE_TOL).unwrap_err();
        assert!(matches!(e, CoreError::NotOnLattice(_)));
        let m = e.to_string();
        assert!(m.contains("DoF 1") && m.contains("(0.5, 0.3)") && m.contains("not a lattice point") && m.contains("axis 1"), "{m}");
        let m = g.locate(&[0.5, 1.25], DEFAULT_LOCATE_TOL).unwrap_err().to_string();
        assert!(m.contains("DoF 0") && m.contains("(0.5, 1.25)") && m.contains("outside the box [0, 1] x [0, 1]"), "{m}");
        let m = g.locate(&[0.5, 0.5, 0.5], DEFAULT_LOCATE_TOL).unwrap_err().to_string();
        assert!(m.contains("2 values per DoF"), "{m}");
    }

    #[test]
    fn check_points_names_the_first_bad_point() {
        let g = Grid::new(&[0.0, 0.0, 0.0], &[1.0, 1.0, 1.0], &[4, 4, 4], 2).unwrap();
        assert_eq!(g.check_points(&[0.0, 0.0, 0.0, 1.0, 1.0, 1.0]).unwrap(), 2);
        let m = g.check_points(&[0.5, 0.5, 0.5, 0.2, 1.0000001, 0.3, 2.0, 2.0, 2.0]).unwrap_err().to_string();
        assert!(m.contains("point 1") && m.contains("(0.2, 1.0000001, 0.3)") && m.contains("outside the box"), "{m}");
        let m = g.check_points(&[0.5, f64::NAN, 0.5]).unwrap_err().to_string();
        assert!(m.contains("point 0") && m.contains("not finite"), "{m}");
        let e = g.check_points(&[0.5, 0.5, 0.5, 0.2, 1.5, 0.3, 0.5, 0.5, 0.5, 2.0, 2.0, 2.0]).unwrap_err();
        assert!(matches!(e, CoreError::PointOutsideBox { index: 1, count: 2, .. }), "{e:?}");
    }

    #[test]
    fn clip_to_box_takes_near_wall_points_onto_the_wall_and_names_the_first_far_one() {
        let g = Grid::new(&[0.0, 0.0], &[1.0, 2.0], &[4, 4], 2).unwrap(); // spacings 1/8 and 1/4
        let mut x = vec![0.5, -0.02, 1.01, 2.02, 0.3, 0.4];
        assert_eq!(g.clip_to_box(&mut x, 0.1).unwrap(), 3);
        assert_eq!(x, vec![0.5, 0.0, 1.0, 2.0, 0.3, 0.4]);
        let mut x = vec![0.5, 0.5, 0.5, -0.03, f64::NAN, 0.5, 1.2, 0.5];
        let e = g.clip_to_box(&mut x, 0.1).unwrap_err();
        assert!(matches!(e, CoreError::PointOutsideBox { index: 1, count: 3, .. }), "{e:?}");
        assert!(e.to_string().starts_with("Lagrangian point 1 at (0.5, -0.03) is outside the box [0, 1] x [0, 2]"), "{e}");
        // Tolerance 0 only checks; a bad tolerance is an error.
        let mut x = vec![1.0, 2.0, 1.0 + 1e-15, 0.0];
        assert!(matches!(g.clip_to_box(&mut x, 0.0), Err(CoreError::PointOutsideBox { index: 1, count: 1, .. })));
        assert!(matches!(g.clip_to_box(&mut [0.5, 0.5], -1.0), Err(CoreError::Shape(_))));
        assert!(matches!(g.clip_to_box(&mut [0.5, 0.5], f64::NAN), Err(CoreError::Shape(_))));
    }
}
