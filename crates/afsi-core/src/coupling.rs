//! Spreading (Lagrangian points to lattice) and interpolation (lattice to points).
//!
//! With `delta_h(x) = prod_a phi(x_a / h_a) / h_a` on the lattice of spacing `h`:
//!
//! * interpolate: `U_A = sum_i u_i delta_h(x_i - X_A) |h| = sum_i u_i prod_a phi((x_i - X_A)_a / h_a)`,
//! * spread:      `f_i = sum_A F_A delta_h(x_i - X_A)`, a density (force per volume),
//!
//! where `|h| = prod_a h_a` is the lattice cell volume. They are exact adjoints:
//! `sum_i f_i u_i |h| = sum_A F_A U_A`, to round-off.
//!
//! # Boundary policy: truncation
//!
//! A stencil that crosses the box boundary keeps only its nodes on the lattice; the weights of
//! the missing nodes are dropped, in both directions alike (so adjointness holds everywhere).
//! This is the AFSI code's choice. Consequences, which the tests pin down: for a point closer than
//! `width / 2` lattice spacings to a wall the weights no longer sum to one, a constant field is
//! interpolated with a deficit there, and part of a spread force leaves the lattice (it would act
//! on wall nodes whose velocity the fluid solver prescribes anyway). Points in the closed box are
//! accepted; a point outside the box or with a non-finite coordinate is an error naming the point.
//!
//! # Parallelism and determinism
//!
//! A [`Plan`] sorts the points once (a stable counting sort by bin) and both directions reuse the
//! order. The bins are slabs of `T >= width` lattice planes along axis 0 (the slowest lattice
//! axis), subdivided into tiles across the other axes. Interpolation is a gather, parallel over
//! chunks of sorted points. Spreading is a scatter made race-free without atomics or locks: a
//! slab's stencils write into its own planes and the next `width - 1 <= T` planes only, so all
//! even slabs run in parallel on disjoint windows of the output, then all odd slabs. Every
//! lattice value is accumulated in the same order whatever the thread count (slab by slab, points
//! in sorted order), so results are bitwise identical for any number of threads. The bin sizes
//! are constants, independent of the thread count.

use crate::error::CoreError;
use crate::grid::Grid;
use crate::kernel::{floor_int, Kernel, KernelFn};
use rayon::prelude::*;

/// log2 of the lattice planes per slab along axis 0 for a kernel of width `w`: a power of two
/// at least `w` (and at least 4), so that binning is a shift, not a division.
fn slab_shift(w: usize) -> u32 {
    w.max(4).next_power_of_two().trailing_zeros()
}

/// log2 of the tile edge (lattice nodes) across the non-slab axes.
fn tile_shift(dim: usize) -> u32 {
    if dim == 2 {
        4
    } else {
        3
    }
}

/// Points per task in interpolation.
const INTERP_CHUNK: usize = 2048;

/// The grid's axes as fixed-size arrays, for the sort's inner loops.
#[derive(Clone, Copy)]
struct Axes<const D: usize> {
    lower: [f64; D],
    upper: [f64; D],
    inv_spacing: [f64; D],
    /// Index of the last lattice node per axis.
    last: [isize; D],
}

impl<const D: usize> Axes<D> {
    fn new(g: &Grid) -> Self {
        Axes {
            lower: std::array::from_fn(|a| g.lower()[a]),
            upper: std::array::from_fn(|a| g.upper()[a]),
            inv_spacing: std::array::from_fn(|a| g.inv_spacing()[a]),
            last: std::array::from_fn(|a| g.shape()[a] as isize - 1),
        }
    }
    /// Lattice coordinate along axis `a`, as [`Grid::lattice_coordinate`].
    #[inline(always)]
    fn coordinate(&self, a: usize, x: f64) -> f64 {
        (x - self.lower[a]) * self.inv_spacing[a]
    }
}

/// Lagrangian points sorted for repeated spreading and interpolation on one grid with one kernel.
#[derive(Debug, Clone)]
pub struct Plan {
    grid: Grid,
    kernel: Kernel,
    /// Number of points.
    m: usize,
    /// Lattice coordinates of the points in sorted order, `m * dim`.
    s: Vec<f64>,
    /// `perm[j]` is the caller's index of the `j`-th sorted point.
    perm: Vec<u32>,
    /// Sorted points of slab `q` are `slab_start[q]..slab_start[q + 1]`.
    slab_start: Vec<usize>,
    /// Scratch of the sort, kept for [`Plan::set_points`]: bin of each point.
    bins: Vec<u32>,
    /// Scratch of the sort: per-chunk bin counts, then slots.
    counts: Vec<usize>,
}

impl Plan {
    /// Validates and sorts the points (`m * dim` coordinates, row-major).
    pub fn new(grid: &Grid, kernel: Kernel, points: &[f64]) -> Result<Plan, CoreError> {
        let mut plan =
            Plan { grid: grid.clone(), kernel, m: 0, s: Vec::new(), perm: Vec::new(), slab_start: Vec::new(), bins: Vec::new(), counts: Vec::new() };
        plan.set_points(points)?;
        Ok(plan)
    }

    /// Replaces the points (`m * dim` coordinates) and sorts them, reusing the plan's buffers
    /// (a time loop whose points move calls this once per step). On error the plan keeps its
    /// previous points.
    pub fn set_points(&mut self, points: &[f64]) -> Result<(), CoreError> {
        if self.grid.dim() == 2 {
            self.sort_points::<2>(points)
        } else {
            self.sort_points::<3>(points)
        }
    }

    fn sort_points<const D: usize>(&mut self, points: &[f64]) -> Result<(), CoreError> {
        let grid = &self.grid;
        if points.len() % D != 0 {
            return grid.check_points(points).map(|_| ()); // the error for a ragged array
        }
        let m = points.len() / D;
        if m >= u32::MAX as usize {
            return Err(CoreError::Shape(format!("too many points ({m}); at most {}", u32::MAX - 1)));
        }
        let w = self.kernel.width();
        let (pshift, tshift) = (slab_shift(w), tile_shift(D));
        let (planes, tile) = (1usize << pshift, 1usize << tshift);
        let shape = grid.shape();
        let nslab = shape[0].div_ceil(planes);
        let mut ntile = [1usize; 2];
        for a in 1..D {
            ntile[a - 1] = shape[a].div_ceil(tile);
        }
        let tiles_per_slab: usize = ntile.iter().product();
        let nbins = nslab * tiles_per_slab;
        let half = w as f64 / 2.0;
        let axes = Axes::<D>::new(grid);

        // Stable counting sort, parallel over a fixed number of chunks of the input (fixed by m
        // alone, so the sort is the same for any thread count). One pass per chunk checks the
        // points, bins them (slab of the stencil's first plane, then tile of its start) and
        // counts the bins; then offsets bin-major, chunk-major; then each chunk scatters into
        // its own slots.
        let chunk = (1usize << 17).max(m.div_ceil(16));
        let nchunk = m.div_ceil(chunk).max(1);
        self.bins.resize(m, 0);
        self.counts.clear();
        self.counts.resize(nchunk * nbins, 0);
        let all_inside = self
            .counts
            .par_chunks_mut(nbins)
            .zip(self.bins.par_chunks_mut(chunk))
            .zip(points.par_chunks(chunk * D))
            .map(|((count, bins), pts)| {
                let (lo, hi, last) = (axes.lower, axes.upper, axes.last);
                let mut inside = true;
                for (bin, p) in bins.iter_mut().zip(pts.chunks_exact(D)) {
                    let mut key = 0usize;
                    for a in 0..D {
                        inside &= p[a] >= lo[a] && p[a] <= hi[a];
                        let s = axes.coordinate(a, p[a]);
                        let start = (floor_int(s - half) + 1).clamp(0, last[a]) as usize;
                        key = if a == 0 { start >> pshift } else { key * ntile[a - 1] + (start >> tshift) };
                    }
                    *bin = key as u32;
                    count[key] += 1;
                }
                inside
            })
            .reduce(|| true, |a, b| a & b);
        if !all_inside {
            // Leaves the plan's sort unchanged: `bins` and `counts` are scratch only.
            return grid.check_points(points).map(|_| ());
        }
        self.slab_start.clear();
        let mut running = 0usize;
        for b in 0..nbins {
            if b % tiles_per_slab == 0 {
                self.slab_start.push(running);
            }
            for c in 0..nchunk {
                let n = self.counts[c * nbins + b];
                self.counts[c * nbins + b] = running;
                running += n;
            }
        }
        self.slab_start.push(running);
        debug_assert_eq!(running, m);
        // Scatter each chunk's points into its slots: the input index into `perm` and the
        // lattice coordinates into `s` (reading the points in input order and writing to one
        // stream per bin, instead of gathering them at random afterwards).
        self.perm.resize(m, 0);
        self.s.resize(m * D, 0.0);
        let perm = SyncPtr(self.perm.as_mut_ptr());
        let sorted = SyncPtr(self.s.as_mut_ptr());
        self.counts.par_chunks_mut(nbins).zip(self.bins.par_chunks(chunk)).enumerate().for_each(|(c, (next, bins))| {
            let first = c * chunk;
            for (i, &b) in bins.iter().enumerate() {
                let slot = &mut next[b as usize];
                let j = *slot;
                *slot += 1;
                let p = &points[(first + i) * D..(first + i + 1) * D];
                // SAFETY: the slots of (chunk c, bin b) are next[b]..next[b] + count, disjoint
                // from every other (chunk, bin) by the prefix sum above, and all < m, the
                // length of `perm` (and m * d that of `s`).
                unsafe {
                    *perm.get().add(j) = (first + i) as u32;
                    for (a, &x) in p.iter().enumerate() {
                        *sorted.get().add(j * D + a) = axes.coordinate(a, x);
                    }
                }
            }
        });
        self.m = m;
        Ok(())
    }

    /// The grid the points were sorted for.
    pub fn grid(&self) -> &Grid {
        &self.grid
    }
    /// The kernel.
    pub fn kernel(&self) -> Kernel {
        self.kernel
    }
    /// Number of points.
    pub fn num_points(&self) -> usize {
        self.m
    }
    /// The sort: `order()[j]` is the input index of the `j`-th point in the plan's order.
    pub fn order(&self) -> &[u32] {
        &self.perm
    }

    fn check_lengths(&self, what: &str, lattice_len: usize, points_len: usize, k: usize) -> Result<(), CoreError> {
        let n = self.grid.num_nodes();
        if k == 0 {
            return Err(CoreError::Shape(format!("{what}: values need at least one component")));
        }
        if lattice_len != n * k {
            return Err(CoreError::Shape(format!(
                "{what}: lattice values must have {n} nodes x {k} components = {} entries (grid shape {:?}), got {lattice_len}",
                n * k,
                self.grid.shape()
            )));
        }
        if points_len != self.m * k {
            return Err(CoreError::Shape(format!(
                "{what}: point values must have {} points x {k} components = {} entries, got {points_len}",
                self.m,
                self.m * k
            )));
        }
        Ok(())
    }

    /// Interpolates the lattice field `u` (`num_nodes * k`, node-major) to the points:
    /// `out` (`m * k`) is overwritten.
    pub fn interpolate_into(&self, u: &[f64], k: usize, out: &mut [f64]) -> Result<(), CoreError> {
        self.check_lengths("interpolate", u.len(), out.len(), k)?;
        if k <= 3 {
            dispatch!(self.grid.dim(), self.kernel, k, |D, W, K, NC| interp_impl::<D, W, K, NC>(self, u, out));
            return Ok(());
        }
        // Wider values: groups of up to three components through de-interleaved copies.
        out.fill(0.0);
        for c0 in (0..k).step_by(3) {
            let nc = 3.min(k - c0);
            let sub_u = extract_columns(u, k, c0, nc);
            let mut sub_out = vec![0.0; self.m * nc];
            dispatch!(self.grid.dim(), self.kernel, nc, |D, W, K, NC| interp_impl::<D, W, K, NC>(self, &sub_u, &mut sub_out));
            add_columns(&sub_out, nc, out, k, c0);
        }
        Ok(())
    }

    /// Spreads the point values `f` (`m * k`) and adds the density to `out` (`num_nodes * k`).
    pub fn spread_add(&self, f: &[f64], k: usize, out: &mut [f64]) -> Result<(), CoreError> {
        self.check_lengths("spread", out.len(), f.len(), k)?;
        if k <= 3 {
            dispatch!(self.grid.dim(), self.kernel, k, |D, W, K, NC| spread_impl::<D, W, K, NC>(self, f, out));
            return Ok(());
        }
        for c0 in (0..k).step_by(3) {
            let nc = 3.min(k - c0);
            let sub_f = extract_columns(f, k, c0, nc);
            let mut sub_out = vec![0.0; self.grid.num_nodes() * nc];
            dispatch!(self.grid.dim(), self.kernel, nc, |D, W, K, NC| spread_impl::<D, W, K, NC>(self, &sub_f, &mut sub_out));
            add_columns(&sub_out, nc, out, k, c0);
        }
        Ok(())
    }

    /// Number of lattice nodes in one point's stencil: `width^dim`.
    pub fn stencil_size(&self) -> usize {
        self.kernel.width().pow(self.grid.dim() as u32)
    }

    /// The interpolation weights as a sparse matrix, one row per point in the caller's order:
    /// row `A` holds [`Plan::stencil_size`] pairs `(node, weight)` with
    /// `U_A = sum_j weight_Aj u_{node_Aj}`, and spreading is its transpose divided by the
    /// lattice cell volume. A stencil node off the lattice (truncation at a wall) has weight 0
    /// and node 0. Returns `(nodes, weights)`, each `m * stencil_size` long, row-major.
    ///
    /// What this is for: products of the coupling with itself, such as the kernel overlap
    /// `G_AB = sum_i phi_iA phi_iB` (the lattice's local mobility between two points), built
    /// with a sparse-matrix library from these rows.
    pub fn stencils(&self) -> (Vec<u64>, Vec<f64>) {
        let size = self.stencil_size();
        let mut nodes = vec![0u64; self.m * size];
        let mut weights = vec![0.0; self.m * size];
        if self.grid.dim() == 2 {
            with_kernel!(self.kernel, |K, W| stencils_impl::<2, W, K>(self, &mut nodes, &mut weights));
        } else {
            with_kernel!(self.kernel, |K, W| stencils_impl::<3, W, K>(self, &mut nodes, &mut weights));
        }
        (nodes, weights)
    }

    /// Interpolates `u` (`num_nodes * k`) to the points, `m * k` values.
    pub fn interpolate(&self, u: &[f64], k: usize) -> Result<Vec<f64>, CoreError> {
        let mut out = vec![0.0; self.m * k];
        self.interpolate_into(u, k, &mut out)?;
        Ok(out)
    }

    /// Spreads `f` (`m * k`) to a new lattice density, `num_nodes * k` values.
    pub fn spread(&self, f: &[f64], k: usize) -> Result<Vec<f64>, CoreError> {
        let mut out = vec![0.0; self.grid.num_nodes() * k];
        self.spread_add(f, k, &mut out)?;
        Ok(out)
    }
}

/// Columns `c0..c0 + nc` of a row-major array with `k` columns, as a new row-major array.
fn extract_columns(src: &[f64], k: usize, c0: usize, nc: usize) -> Vec<f64> {
    let mut out = vec![0.0; src.len() / k * nc];
    out.par_chunks_mut(nc).zip(src.par_chunks(k)).for_each(|(d, s)| d.copy_from_slice(&s[c0..c0 + nc]));
    out
}

/// Adds a row-major array with `nc` columns into columns `c0..c0 + nc` of one with `k` columns.
fn add_columns(src: &[f64], nc: usize, dst: &mut [f64], k: usize, c0: usize) {
    dst.par_chunks_mut(k).zip(src.par_chunks(nc)).for_each(|(d, s)| {
        for c in 0..nc {
            d[c0 + c] += s[c];
        }
    });
}

/// The stencil of a point at lattice coordinates `s`: first node and weights per axis.
#[inline(always)]
fn stencil<const D: usize, const W: usize, K: KernelFn<W>>(s: &[f64]) -> ([isize; D], [[f64; W]; D]) {
    let mut i0 = [0isize; D];
    let mut w = [[0.0; W]; D];
    for a in 0..D {
        let (i, wa) = K::weights(s[a]);
        i0[a] = i;
        w[a] = wa;
    }
    (i0, w)
}

/// Whether the whole stencil starting at `i0` lies on the lattice.
#[inline(always)]
fn is_interior<const D: usize>(shape: &[usize], i0: &[isize; D], w: usize) -> bool {
    (0..D).all(|a| i0[a] >= 0 && i0[a] as usize + w <= shape[a])
}

/// For a stencil wholly on the lattice: calls `row(first_node, outer_weight)` for each of its
/// rows along the last (contiguous) lattice axis.
#[inline(always)]
fn for_rows<const D: usize, const W: usize>(shape: &[usize], i0: &[isize; D], w: &[[f64; W]; D], mut row: impl FnMut(usize, f64)) {
    let (x0, y0, zl) = (i0[0] as usize, i0[1] as usize, i0[D - 1] as usize);
    if D == 2 {
        for (a, &wa) in w[0].iter().enumerate() {
            row((x0 + a) * shape[1] + y0, wa);
        }
    } else {
        let (ny, nz) = (shape[1], shape[D - 1]);
        for a in 0..W {
            for b in 0..W {
                row(((x0 + a) * ny + y0 + b) * nz + zl, w[0][a] * w[1][b]);
            }
        }
    }
}

/// For a stencil that crosses the lattice's edge: calls `row(first_node, outer_weight,
/// last_axis_weights)` for each run of its nodes on the lattice along the last lattice axis.
#[inline(always)]
fn visit_rows<const D: usize, const W: usize>(shape: &[usize], i0: &[isize; D], w: &[[f64; W]; D], mut row: impl FnMut(usize, f64, &[f64])) {
    let last = D - 1;
    // Truncated stencil: keep the nodes on the lattice.
    let mut lo = [0usize; D];
    let mut hi = [W; D];
    for a in 0..D {
        lo[a] = (-i0[a]).max(0) as usize;
        hi[a] = (shape[a] as isize - i0[a]).clamp(0, W as isize) as usize;
        if lo[a] >= hi[a] {
            return;
        }
    }
    let node = |a: usize, j: usize| (i0[a] + j as isize) as usize;
    let wl = &w[last][lo[last]..hi[last]];
    if D == 2 {
        for (a, &wa) in w[0].iter().enumerate().take(hi[0]).skip(lo[0]) {
            row(node(0, a) * shape[1] + node(last, lo[last]), wa, wl);
        }
    } else {
        for a in lo[0]..hi[0] {
            for b in lo[1]..hi[1] {
                row((node(0, a) * shape[1] + node(1, b)) * shape[last] + node(last, lo[last]), w[0][a] * w[1][b], wl);
            }
        }
    }
}

/// A raw pointer that may cross threads; see the SAFETY notes where it is written through.
struct SyncPtr<T>(*mut T);
impl<T> Clone for SyncPtr<T> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<T> Copy for SyncPtr<T> {}
// SAFETY: a SyncPtr only ever points into a buffer that the caller borrows mutably for the
// whole parallel region (so it outlives every task and nothing else touches it), and it is
// written through only at the two sites marked SAFETY below, where the tasks write disjoint
// elements; moving or sharing the pointer between threads is then sound for any `T: Send`.
unsafe impl<T: Send> Send for SyncPtr<T> {}
// SAFETY: as for Send: shared references to a SyncPtr only copy the pointer out (`get`).
unsafe impl<T: Send> Sync for SyncPtr<T> {}
impl<T> SyncPtr<T> {
    #[inline(always)]
    fn get(self) -> *mut T {
        self.0
    }
}

/// The rows of [`Plan::stencils`], in the caller's order.
fn stencils_impl<const D: usize, const W: usize, K: KernelFn<W>>(plan: &Plan, nodes: &mut [u64], weights: &mut [f64]) {
    let shape = plan.grid.shape();
    let size = W.pow(D as u32);
    // In sorted order first (parallel over points), then each row to its caller's place.
    let mut sn = vec![0u64; plan.m * size];
    let mut sw = vec![0.0; plan.m * size];
    sn.par_chunks_mut(size).zip(sw.par_chunks_mut(size)).zip(plan.s.par_chunks(D)).for_each(|((n, w), sj)| {
        let (i0, wt) = stencil::<D, W, K>(sj);
        for slot in 0..size {
            let (mut node, mut weight, mut on, mut rest) = (0usize, 1.0, true, slot);
            for a in (0..D).rev() {
                let j = rest % W;
                rest /= W;
                let ia = i0[a] + j as isize;
                on &= ia >= 0 && (ia as usize) < shape[a];
                weight *= wt[a][j];
            }
            rest = slot;
            let mut stride = 1usize;
            for a in (0..D).rev() {
                node += (i0[a] + (rest % W) as isize).max(0) as usize * stride;
                rest /= W;
                stride *= shape[a];
            }
            if on {
                n[slot] = node as u64;
                w[slot] = weight;
            }
        }
    });
    for (j, &i) in plan.perm.iter().enumerate() {
        let (src, dst) = (j * size..(j + 1) * size, i as usize * size..(i as usize + 1) * size);
        nodes[dst.clone()].copy_from_slice(&sn[src.clone()]);
        weights[dst].copy_from_slice(&sw[src]);
    }
}

fn interp_impl<const D: usize, const W: usize, K: KernelFn<W>, const NC: usize>(plan: &Plan, u: &[f64], out: &mut [f64]) {
    let shape = plan.grid.shape();
    assert_eq!(out.len(), plan.m * NC);
    let dst = SyncPtr(out.as_mut_ptr());
    plan.s.par_chunks(INTERP_CHUNK * D).zip(plan.perm.par_chunks(INTERP_CHUNK)).for_each(|(s, perm)| {
        // Results in sorted order first, then one tight scatter loop: independent stores overlap
        // their cache misses, which the stencil loop's scattered stores would not.
        let mut vals = [[0.0; NC]; INTERP_CHUNK];
        for (sj, acc) in s.chunks_exact(D).zip(vals.iter_mut()) {
            let (i0, w) = stencil::<D, W, K>(sj);
            if is_interior(shape, &i0, W) {
                for_rows::<D, W>(shape, &i0, &w, |start, wr| {
                    let seg = &u[start * NC..(start + W) * NC];
                    let mut racc = [0.0; NC];
                    for b in 0..W {
                        for c in 0..NC {
                            racc[c] += w[D - 1][b] * seg[b * NC + c];
                        }
                    }
                    for c in 0..NC {
                        acc[c] += wr * racc[c];
                    }
                });
                continue;
            }
            visit_rows::<D, W>(shape, &i0, &w, |start, wr, wl| {
                let seg = &u[start * NC..(start + wl.len()) * NC];
                let mut racc = [0.0; NC];
                for (b, &wb) in wl.iter().enumerate() {
                    for c in 0..NC {
                        racc[c] += wb * seg[b * NC + c];
                    }
                }
                for c in 0..NC {
                    acc[c] += wr * racc[c];
                }
            });
        }
        for (&i, acc) in perm.iter().zip(&vals) {
            let i = i as usize;
            assert!(i < plan.m);
            for (c, &v) in acc.iter().enumerate() {
                // SAFETY: `perm` is a permutation of 0..m (built by the counting sort), so each
                // output row i < m (asserted above) is written by exactly one task, and `out`
                // has m * NC entries (asserted at entry), so i * NC + c < m * NC is in bounds.
                unsafe { *dst.get().add(i * NC + c) = v };
            }
        }
    });
}

fn spread_impl<const D: usize, const W: usize, K: KernelFn<W>, const NC: usize>(plan: &Plan, f: &[f64], out: &mut [f64]) {
    let shape = plan.grid.shape();
    let plane: usize = shape[1..].iter().product(); // lattice nodes per plane of axis 0
    let t = 1usize << slab_shift(W);
    debug_assert!(W - 1 <= t);
    let scale = 1.0 / plan.grid.lattice_cell_volume();
    let nslab = plan.slab_start.len() - 1;
    // Spreads the points of slab q into `win`, the output from plane q * t on.
    let run_slab = |q: usize, win: &mut [f64]| {
        let off = q * t * plane;
        let (j0, j1) = (plan.slab_start[q], plan.slab_start[q + 1]);
        // Gather the slab's values in sorted order first: a tight loop of independent loads
        // overlaps their cache misses, which the stencil loop would not.
        let fs: Vec<[f64; NC]> = plan.perm[j0..j1]
            .iter()
            .map(|&i| {
                let i = i as usize;
                std::array::from_fn(|c| f[i * NC + c] * scale)
            })
            .collect();
        for (j, fv) in (j0..j1).zip(&fs) {
            let (i0, w) = stencil::<D, W, K>(&plan.s[j * D..(j + 1) * D]);
            if is_interior(shape, &i0, W) {
                // Fixed-length rows: the compiler unrolls them and drops the bounds checks.
                for_rows::<D, W>(shape, &i0, &w, |start, wr| {
                    let seg = &mut win[(start - off) * NC..(start - off + W) * NC];
                    for b in 0..W {
                        let ww = wr * w[D - 1][b];
                        for c in 0..NC {
                            seg[b * NC + c] += ww * fv[c];
                        }
                    }
                });
                continue;
            }
            visit_rows::<D, W>(shape, &i0, &w, |start, wr, wl| {
                let seg = &mut win[(start - off) * NC..(start - off + wl.len()) * NC];
                for (b, &wb) in wl.iter().enumerate() {
                    let ww = wr * wb;
                    for c in 0..NC {
                        seg[b * NC + c] += ww * fv[c];
                    }
                }
            });
        }
    };
    // Slab q writes planes q*t .. q*t + t + W - 1 <= (q + 2) t: windows of 2t planes starting at
    // even (then odd) slabs are disjoint, and so are their writes.
    let window = 2 * t * plane * NC;
    out.par_chunks_mut(window).enumerate().for_each(|(c, win)| {
        if 2 * c < nslab {
            run_slab(2 * c, win)
        }
    });
    let head = (t * plane * NC).min(out.len());
    out[head..].par_chunks_mut(window).enumerate().for_each(|(c, win)| {
        if 2 * c + 1 < nslab {
            run_slab(2 * c + 1, win)
        }
    });
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::kernel::ALL_KERNELS;

    /// A small deterministic generator (xorshift), so tests need no extra crate.
    pub(crate) struct Rng(u64);
    impl Rng {
        pub(crate) fn new(seed: u64) -> Rng {
            Rng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
        }
        pub(crate) fn uniform(&mut self) -> f64 {
            self.0 ^= self.0 << 13;
            self.0 ^= self.0 >> 7;
            self.0 ^= self.0 << 17;
            (self.0 >> 11) as f64 / (1u64 << 53) as f64
        }
        pub(crate) fn range(&mut self, lo: f64, hi: f64) -> f64 {
            lo + (hi - lo) * self.uniform()
        }
    }

    /// Points in the box, at least `margin` lattice spacings from every wall.
    pub(crate) fn points(g: &Grid, m: usize, margin: f64, rng: &mut Rng) -> Vec<f64> {
        (0..m * g.dim())
            .map(|i| {
                let a = i % g.dim();
                let (lo, hi, h) = (g.lower()[a], g.upper()[a], g.spacing()[a]);
                rng.range(lo + margin * h, hi - margin * h)
            })
            .collect()
    }

    /// Brute force: the weight prod_a phi(s_a(node) - s_a(point)) of every lattice node.
    pub(crate) fn weights_brute(g: &Grid, k: Kernel, p: &[f64]) -> Vec<f64> {
        let x = g.node_coordinates();
        let d = g.dim();
        x.chunks(d).map(|node| (0..d).map(|a| k.phi(g.lattice_coordinate(a, p[a]) - g.lattice_coordinate(a, node[a]))).product()).collect()
    }

    fn grids() -> Vec<Grid> {
        vec![
            Grid::new(&[0.0, 0.0], &[1.0, 1.0], &[8, 8], 2).unwrap(),
            Grid::new(&[-1.0, 0.5], &[3.0, 2.11], &[13, 7], 1).unwrap(),
            Grid::new(&[0.0, 0.0, 0.0], &[1.0, 1.0, 1.0], &[5, 5, 5], 2).unwrap(),
            Grid::new(&[0.0, -0.5, 1.0], &[2.0, 0.5, 1.5], &[7, 3, 4], 1).unwrap(),
        ]
    }

    #[test]
    fn matches_brute_force_everywhere_including_walls() {
        let mut rng = Rng::new(1);
        for g in grids() {
            let d = g.dim();
            // Random points anywhere, plus points on the walls and corners.
            let mut x = points(&g, 40, 0.0, &mut rng);
            x.extend_from_slice(g.lower());
            x.extend_from_slice(g.upper());
            let mut p = g.lower().to_vec();
            p[d - 1] = g.upper()[d - 1];
            x.extend_from_slice(&p);
            let m = x.len() / d;
            let f: Vec<f64> = (0..m * 2).map(|_| rng.range(-1.0, 1.0)).collect();
            let u: Vec<f64> = (0..g.num_nodes() * 2).map(|_| rng.range(-1.0, 1.0)).collect();
            for k in ALL_KERNELS {
                let plan = Plan::new(&g, k, &x).unwrap();
                let spread = plan.spread(&f, 2).unwrap();
                let interp = plan.interpolate(&u, 2).unwrap();
                let mut want_s = vec![0.0; g.num_nodes() * 2];
                for (pi, p) in x.chunks(d).enumerate() {
                    let w = weights_brute(&g, k, p);
                    let mut want_i = [0.0; 2];
                    for (node, &wn) in w.iter().enumerate() {
                        for c in 0..2 {
                            want_s[node * 2 + c] += wn * f[pi * 2 + c] / g.lattice_cell_volume();
                            want_i[c] += wn * u[node * 2 + c];
                        }
                    }
                    for c in 0..2 {
                        assert!((interp[pi * 2 + c] - want_i[c]).abs() < 1e-13, "{k:?} interp point {pi}");
                    }
                }
                let scale = 1.0 / g.lattice_cell_volume();
                for (a, b) in spread.iter().zip(&want_s) {
                    assert!((a - b).abs() < 1e-13 * scale, "{k:?} spread {a} vs {b}");
                }
            }
        }
    }

    #[test]
    fn constants_and_linear_fields_are_interpolated_exactly_away_from_walls() {
        let mut rng = Rng::new(2);
        for g in grids() {
            let d = g.dim();
            let coords = g.node_coordinates();
            let linear: Vec<f64> = coords.chunks(d).map(|p| 0.7 + p.iter().enumerate().map(|(a, x)| (a as f64 + 1.3) * x).sum::<f64>()).collect();
            for k in ALL_KERNELS {
                let margin = k.width() as f64 / 2.0;
                if g.shape().iter().any(|&n| (n - 1) as f64 <= 2.0 * margin) {
                    continue; // no interior for this kernel on this lattice
                }
                let x = points(&g, 200, margin, &mut rng);
                let plan = Plan::new(&g, k, &x).unwrap();
                let one = plan.interpolate(&vec![1.0; g.num_nodes()], 1).unwrap();
                assert!(one.iter().all(|v| (v - 1.0).abs() < 1e-13), "{k:?} partition of unity");
                let lin = plan.interpolate(&linear, 1).unwrap();
                for (p, v) in x.chunks(d).zip(&lin) {
                    let want = 0.7 + p.iter().enumerate().map(|(a, x)| (a as f64 + 1.3) * x).sum::<f64>();
                    assert!((v - want).abs() < 1e-12 * want.abs().max(1.0), "{k:?} linear field: {v} vs {want}");
                }
                // Spreading conserves the total for interior points.
                let f: Vec<f64> = (0..plan.num_points()).map(|_| rng.range(-1.0, 1.0)).collect();
                let total: f64 = plan.spread(&f, 1).unwrap().iter().sum::<f64>() * g.lattice_cell_volume();
                assert!((total - f.iter().sum::<f64>()).abs() < 1e-12 * f.len() as f64, "{k:?} spread total");
            }
        }
    }

    #[test]
    fn truncation_at_walls_drops_the_missing_weights() {
        // A point on the wall x = 0: along x, only the nodes i >= 0 of its stencil remain.
        let g = Grid::new(&[0.0, 0.0], &[1.0, 1.0], &[8, 8], 2).unwrap();
        for k in ALL_KERNELS {
            let x = [0.0, 0.5];
            let got = Plan::new(&g, k, &x).unwrap().interpolate(&vec![1.0; g.num_nodes()], 1).unwrap()[0];
            let kept: f64 = (0..k.width() as i32).map(|j| k.phi(j as f64)).sum();
            assert!((got - kept).abs() < 1e-14, "{k:?}: {got} vs {kept}");
            if k != Kernel::Linear {
                assert!(got < 1.0 - 1e-3, "{k:?} should lose weight at the wall");
            }
        }
    }

    #[test]
    fn spread_and_interpolate_are_adjoint() {
        let mut rng = Rng::new(3);
        for g in grids() {
            for k in ALL_KERNELS {
                let x = points(&g, 300, 0.0, &mut rng);
                let plan = Plan::new(&g, k, &x).unwrap();
                for nc in [1usize, 2, 3, 5] {
                    let f: Vec<f64> = (0..plan.num_points() * nc).map(|_| rng.range(-1.0, 1.0)).collect();
                    let u: Vec<f64> = (0..g.num_nodes() * nc).map(|_| rng.range(-1.0, 1.0)).collect();
                    let lhs: f64 = plan.spread(&f, nc).unwrap().iter().zip(&u).map(|(a, b)| a * b).sum::<f64>() * g.lattice_cell_volume();
                    let rhs: f64 = plan.interpolate(&u, nc).unwrap().iter().zip(&f).map(|(a, b)| a * b).sum();
                    assert!((lhs - rhs).abs() <= 1e-12 * lhs.abs().max(rhs.abs()), "{k:?} nc={nc}: {lhs} vs {rhs}");
                }
            }
        }
    }

    #[test]
    fn wide_values_equal_their_components_one_by_one() {
        let mut rng = Rng::new(4);
        let g = &grids()[2];
        let x = points(g, 100, 0.0, &mut rng);
        let plan = Plan::new(g, Kernel::Ib4, &x).unwrap();
        let nc = 5;
        let f: Vec<f64> = (0..plan.num_points() * nc).map(|_| rng.range(-1.0, 1.0)).collect();
        let u: Vec<f64> = (0..g.num_nodes() * nc).map(|_| rng.range(-1.0, 1.0)).collect();
        let (s, i) = (plan.spread(&f, nc).unwrap(), plan.interpolate(&u, nc).unwrap());
        for c in 0..nc {
            let fc: Vec<f64> = f.iter().skip(c).step_by(nc).copied().collect();
            let uc: Vec<f64> = u.iter().skip(c).step_by(nc).copied().collect();
            let (sc, ic) = (plan.spread(&fc, 1).unwrap(), plan.interpolate(&uc, 1).unwrap());
            assert!(s.iter().skip(c).step_by(nc).zip(&sc).all(|(a, b)| a == b), "spread component {c}");
            assert!(i.iter().skip(c).step_by(nc).zip(&ic).all(|(a, b)| a == b), "interpolate component {c}");
        }
    }

    #[test]
    fn bitwise_identical_for_any_thread_count() {
        let mut rng = Rng::new(5);
        let g2 = Grid::new(&[0.0, 0.0], &[1.0, 1.0], &[64, 64], 2).unwrap();
        let g3 = Grid::new(&[0.0, 0.0, 0.0], &[1.0, 1.0, 1.0], &[16, 16, 16], 2).unwrap();
        for g in [g2, g3] {
            // Spread-out points, and a cluster in a few slabs (many points per lattice node).
            let mut x = points(&g, 20_000, 0.0, &mut rng);
            x.extend((0..5_000 * g.dim()).map(|_| rng.range(0.45, 0.5)));
            let m = x.len() / g.dim();
            let f: Vec<f64> = (0..m * 3).map(|_| rng.range(-1.0, 1.0)).collect();
            let u: Vec<f64> = (0..g.num_nodes() * 3).map(|_| rng.range(-1.0, 1.0)).collect();
            let run = |threads: usize| {
                let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
                pool.install(|| {
                    let plan = Plan::new(&g, Kernel::Ib4, &x).unwrap();
                    (plan.spread(&f, 3).unwrap(), plan.interpolate(&u, 3).unwrap())
                })
            };
            let (s1, i1) = run(1);
            for t in [2, 3, 4] {
                let (s, i) = run(t);
                assert!(s.iter().zip(&s1).all(|(a, b)| a.to_bits() == b.to_bits()), "spread differs with {t} threads");
                assert!(i.iter().zip(&i1).all(|(a, b)| a.to_bits() == b.to_bits()), "interpolate differs with {t} threads");
            }
        }
    }

    #[test]
    fn multi_chunk_sort_is_stable_and_reusable() {
        // Enough points for several sort chunks (1 << 17 points each).
        let g = Grid::new(&[0.0, 0.0], &[1.0, 1.0], &[32, 32], 2).unwrap();
        let mut rng = Rng::new(7);
        let x = points(&g, 400_000, 0.0, &mut rng);
        let sorted = |threads: usize| {
            rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap().install(|| Plan::new(&g, Kernel::Ib4, &x).unwrap())
        };
        let (p1, p2) = (sorted(1), sorted(2));
        assert_eq!(p1.order(), p2.order());
        // Stable: within a bin, input order is kept; bins are non-decreasing along the order.
        let ord = p1.order();
        for j in 1..ord.len() {
            let (a, b) = (ord[j - 1] as usize, ord[j] as usize);
            assert!(p1.bins[a] < p1.bins[b] || (p1.bins[a] == p1.bins[b] && a < b), "not a stable sort at {j}");
        }
        // set_points on a used plan equals a fresh plan, and a failed set_points keeps the points.
        let y = points(&g, 1000, 0.0, &mut rng);
        let mut reused = p1.clone();
        reused.set_points(&y).unwrap();
        let fresh = Plan::new(&g, Kernel::Ib4, &y).unwrap();
        let f: Vec<f64> = (0..2000).map(|_| rng.range(-1.0, 1.0)).collect();
        assert_eq!(reused.spread(&f, 2).unwrap(), fresh.spread(&f, 2).unwrap());
        assert_eq!(reused.order(), fresh.order());
        assert!(reused.set_points(&[2.0, 2.0]).is_err());
        assert_eq!(reused.num_points(), 1000);
        assert_eq!(reused.spread(&f, 2).unwrap(), fresh.spread(&f, 2).unwrap());
    }

    #[test]
    fn the_sort_is_a_permutation_and_errors_name_the_point() {
        let g = Grid::new(&[0.0, 0.0], &[1.0, 1.0], &[8, 8], 2).unwrap();
        let mut rng = Rng::new(6);
        let x = points(&g, 1000, 0.0, &mut rng);
        let plan = Plan::new(&g, Kernel::Ib6, &x).unwrap();
        let mut seen = vec![false; 1000];
        plan.order().iter().for_each(|&i| seen[i as usize] = true);
        assert!(seen.iter().all(|&s| s));
        let m = Plan::new(&g, Kernel::Ib4, &[0.5, 0.5, 1.5, -0.25]).unwrap_err().to_string();
        assert!(m.contains("point 1") && m.contains("(1.5, -0.25)") && m.contains("outside the box [0, 1] x [0, 1]"), "{m}");
        let m = plan.spread(&[1.0; 7], 1).unwrap_err().to_string();
        assert!(m.contains("1000 points x 1 components"), "{m}");
        let m = plan.interpolate(&[1.0; 7], 1).unwrap_err().to_string();
        assert!(m.contains("289 nodes x 1 components"), "{m}");
        let empty = Plan::new(&g, Kernel::Ib4, &[]).unwrap();
        assert_eq!(empty.spread(&[], 2).unwrap(), vec![0.0; 289 * 2]);
        assert!(empty.interpolate(&vec![0.0; 289 * 2], 2).unwrap().is_empty());
    }
}
