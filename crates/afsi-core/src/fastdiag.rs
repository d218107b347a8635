//! Fast diagonalization: exact solves of `(alpha M + beta K) x = b` on the lattice of a uniform
//! box grid, for the Q_k (k = 1, 2) mass matrix M and stiffness (Laplacian) matrix K.
//!
//! On a uniform tensor grid the Q_k matrices are Kronecker products and sums of 1D matrices,
//! `M = Mx (x) My (x) Mz` and `K = Kx (x) My (x) Mz + Mx (x) Ky (x) Mz + Mx (x) My (x) Kz`, as long
//! as every face is wholly Dirichlet (its nodes removed) or wholly Neumann (natural). With the 1D
//! generalized eigendecompositions `Ka Va = Ma Va La`, `Va^T Ma Va = I`, the operator is
//! `(Vx (x) Vy (x) Vz)^-T (alpha + beta (Lx (+) Ly (+) Lz)) (Vx (x) Vy (x) Vz)^-1`, so
//!
//! `x = (Vx (x) Vy (x) Vz) diag(1 / (alpha + beta (lx_i + ly_j + lz_k))) (Vx (x) Vy (x) Vz)^T b`:
//!
//! per solve, two dense contractions along each axis (faer matrix products), no iteration, exact
//! to round-off. Set-up is O(n^3) per axis on 1D matrices of n = k cells + 1 rows.
//!
//! One axis (the one with the most unknowns) is not diagonalized: after the contractions along the
//! others, each transverse eigenmode leaves a banded SPD system along it, `(alpha + beta
//! Lambda_m) M_b + beta K_b` of half bandwidth k, whose LDL^T factors are computed at set-up.
//! This partial diagonalization (as in Haidvogel and Zang 1979) is just as exact and saves the
//! two densest contractions: on the valve channel's 513 x 129 Q2 lattice, about 4x fewer flops.
//!
//! A singular operator (pure Neumann Poisson, `alpha = 0`) is handled as the pseudo-inverse in the
//! M-orthonormal eigenbasis: the null-space (constant) component of the solution is set to zero,
//! i.e. the solution has zero mean `1^T M x = 0`, and the corresponding component of `b` (its sum)
//! is ignored; [`FastDiag::is_singular`] says so.
//!
//! Lattice vectors are full lattice arrays (`grid.num_nodes()` entries in C order); entries on
//! Dirichlet faces are ignored in `b` and set to zero in `x` (homogeneous conditions: lift
//! inhomogeneous data on the finite-element side).

use crate::error::CoreError;
use crate::grid::Grid;
use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, MatMut, MatRef, Par, Side};
use rayon::prelude::*;

/// A boundary condition on one face of the box, for the whole face.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Boundary {
    /// Value prescribed: the face's lattice nodes are not unknowns.
    Dirichlet,
    /// Natural (zero flux): the face's nodes are unknowns.
    Neumann,
}

/// The 1D Q_k mass and stiffness matrices (dense, all `k * cells + 1` nodes in lattice order) of a
/// uniform mesh with `cells` cells of length `h`. Element matrices (exact integrals):
/// Q1 `M = h/6 [2 1; 1 2]`, `K = 1/h [1 -1; -1 1]`; Q2 on (left, middle, right)
/// `M = h/30 [4 2 -1; 2 16 2; -1 2 4]`, `K = 1/(3h) [7 -8 1; -8 16 -8; 1 -8 7]`.
///
/// An order other than 1 or 2, no cells, or a cell length that is not finite and positive is
/// [`CoreError::InvalidGrid`].
pub fn mass_stiffness_1d(cells: usize, order: usize, h: f64) -> Result<(Mat<f64>, Mat<f64>), CoreError> {
    if cells == 0 {
        return Err(CoreError::InvalidGrid("1D matrices: need at least one cell, got 0".into()));
    }
    if !(h.is_finite() && h > 0.0) {
        return Err(CoreError::InvalidGrid(format!("1D matrices: cell length must be finite and positive, got {h}")));
    }
    let Some(n) = order.checked_mul(cells).and_then(|i| i.checked_add(1)) else {
        return Err(CoreError::InvalidGrid(format!("1D matrices: too many cells ({cells})")));
    };
    let (me, ke): (Vec<f64>, Vec<f64>) = match order {
        1 => (vec![2.0, 1.0, 1.0, 2.0].into_iter().map(|v| v * h / 6.0).collect(), vec![1.0, -1.0, -1.0, 1.0].into_iter().map(|v| v / h).collect()),
        2 => (
            [4.0, 2.0, -1.0, 2.0, 16.0, 2.0, -1.0, 2.0, 4.0].iter().map(|v| v * h / 30.0).collect(),
            [7.0, -8.0, 1.0, -8.0, 16.0, -8.0, 1.0, -8.0, 7.0].iter().map(|v| v / (3.0 * h)).collect(),
        ),
        _ => return Err(CoreError::InvalidGrid(format!("1D matrices: velocity order must be 1 or 2, got {order}"))),
    };
    let p = order + 1;
    let mut m = Mat::<f64>::zeros(n, n);
    let mut k = Mat::<f64>::zeros(n, n);
    for e in 0..cells {
        for a in 0..p {
            for b in 0..p {
                let (i, j) = (e * order + a, e * order + b);
                m[(i, j)] += me[a * p + b];
                k[(i, j)] += ke[a * p + b];
            }
        }
    }
    Ok((m, k))
}

/// One axis: its unknown lattice indices and the generalized eigenpairs of its 1D matrices.
#[derive(Debug, Clone)]
pub(crate) struct AxisBasis {
    pub(crate) free: Vec<usize>,
    pub(crate) v: Mat<f64>,
    /// `v` again, column-major without padding (column stride `nf`): the contractions read it
    /// from here. faer pads a column to a multiple of 64 bytes (127 rows to 128: 1 KiB apart), and
    /// then where the block happens to lie relative to the work tensors decided between two
    /// speeds of the 3D solve, a factor of two apart from one process to the next.
    packed: Vec<f64>,
    pub(crate) lambda: Vec<f64>,
}

impl AxisBasis {
    pub(crate) fn packed(&self) -> MatRef<'_, f64> {
        MatRef::from_column_major_slice(&self.packed, self.v.nrows(), self.v.ncols())
    }
}

impl AxisBasis {
    pub(crate) fn new(cells: usize, order: usize, h: f64, bc: [Boundary; 2]) -> Result<AxisBasis, CoreError> {
        let (m, k) = mass_stiffness_1d(cells, order, h)?;
        let n = m.nrows();
        let lo = usize::from(bc[0] == Boundary::Dirichlet);
        let hi = n - usize::from(bc[1] == Boundary::Dirichlet);
        let free: Vec<usize> = (lo..hi).collect();
        let nf = free.len();
        if nf == 0 {
            return Err(CoreError::Solver("fast diagonalization: an axis has no unknowns".into()));
        }
        let mf = Mat::from_fn(nf, nf, |i, j| m[(free[i], free[j])]);
        let kf = Mat::from_fn(nf, nf, |i, j| k[(free[i], free[j])]);
        // M^{-1/2} from the eigendecomposition of M (symmetric positive definite).
        let em = mf.self_adjoint_eigen(Side::Lower).map_err(|e| CoreError::Solver(format!("fast diagonalization: mass eigensolver: {e:?}")))?;
        let (q, d) = (em.U(), em.S().column_vector());
        let mut qs = q.to_owned();
        for j in 0..nf {
            let s = 1.0 / d[j].sqrt();
            for i in 0..nf {
                qs[(i, j)] *= s;
            }
        }
        let mut mih = Mat::<f64>::zeros(nf, nf);
        matmul(mih.as_mut(), Accum::Replace, qs.as_ref(), q.transpose(), 1.0, Par::Seq);
        // C = M^{-1/2} K M^{-1/2} = W L W^T, V = M^{-1/2} W.
        let mut t = Mat::<f64>::zeros(nf, nf);
        matmul(t.as_mut(), Accum::Replace, mih.as_ref(), kf.as_ref(), 1.0, Par::Seq);
        let mut c = Mat::<f64>::zeros(nf, nf);
        matmul(c.as_mut(), Accum::Replace, t.as_ref(), mih.as_ref(), 1.0, Par::Seq);
        let cs = Mat::from_fn(nf, nf, |i, j| 0.5 * (c[(i, j)] + c[(j, i)]));
        let ec = cs.self_adjoint_eigen(Side::Lower).map_err(|e| CoreError::Solver(format!("fast diagonalization: eigensolver: {e:?}")))?;
        let mut v = Mat::<f64>::zeros(nf, nf);
        matmul(v.as_mut(), Accum::Replace, mih.as_ref(), ec.U(), 1.0, Par::Seq);
        let lambda = (0..nf).map(|i| ec.S().column_vector()[i]).collect();
        let packed = (0..nf).flat_map(|j| (0..nf).map(move |i| (i, j))).map(|(i, j)| v[(i, j)]).collect();
        Ok(AxisBasis { free, v, packed, lambda })
    }
}

/// The axis solved by banded elimination: per transverse eigenmode `m` (a multi-index over the
/// other axes), the LDL^T factors of `(alpha + beta Lambda_m) M_b + beta K_b` on the axis' unknowns.
#[derive(Debug, Clone)]
struct BandedAxis {
    axis: usize,
    /// Half bandwidth: the element order.
    p: usize,
    /// `l[k - 1][(pre * n + i) * post + q] = L[i, i - k]` of mode (pre, q); layout of the free tensor.
    l: Vec<Vec<f64>>,
    /// `1 / D[i]` of each mode, same layout; 0 on the lines of `eig_lines`.
    dinv: Vec<f64>,
    /// Modes whose banded operator is singular (pure Neumann Poisson): `(pre, q, 1 / (alpha + beta
    /// (Lambda_m + lambda_i)))` with 0 for the null mode, solved in the axis' eigenbasis instead.
    eig_lines: Vec<(usize, usize, Vec<f64>)>,
}

/// An exact solver for `(alpha M + beta K) x = b` on a uniform box grid.
///
/// All axes but one are diagonalized (their 1D generalized eigenbases); along the remaining axis
/// (the one with the most unknowns, where a dense eigenbasis would cost most), each transverse
/// eigenmode leaves a banded symmetric positive definite 1D system of half bandwidth k, factorized
/// once (LDL^T) at set-up. A solve is two dense contractions per diagonalized axis and one banded
/// forward/back substitution: for a 2D grid of n0 x n1 unknowns (n0 >= n1), about
/// `4 n0 n1^2 + 4 (2k + 1) n0 n1` flops instead of the `4 n0 n1 (n0 + n1)` of full diagonalization.
#[derive(Debug)]
pub struct FastDiag {
    grid: Grid,
    alpha: f64,
    beta: f64,
    axes: Vec<AxisBasis>,
    banded: BandedAxis,
    /// A pure mass operator (`beta = 0`) is a Kronecker product, `alpha Mx (x) My (x) Mz`, whose
    /// inverse is the product of the 1D inverses: then the LDL^T factors of each axis' free mass
    /// matrix (the first scaled by `alpha`), and a solve is one banded substitution per axis.
    kron: Option<Vec<LineFactors>>,
    /// Lattice index of each unknown, C order over the free nodes.
    unknowns: Vec<usize>,
    /// For each lattice node, its unknown's index, or `usize::MAX` on a Dirichlet face.
    unknown_of: Vec<usize>,
    singular: bool,
    /// Work tensors kept between solves (the gathered unknowns and a second tensor): fresh large
    /// allocations cost a page fault per page.
    scratch: std::sync::Mutex<[Vec<f64>; 2]>,
}

/// LDL^T factors of one banded SPD matrix of half bandwidth `p`: `l[k - 1][i] = L[i, i - k]`,
/// `dinv[i] = 1 / D[i]`.
#[derive(Debug, Clone)]
pub(crate) struct LineFactors {
    pub(crate) l: Vec<Vec<f64>>,
    pub(crate) dinv: Vec<f64>,
}

/// The LDL^T factors of the symmetric banded matrix with lower entries `a(i, k) = A[i, i - k]`
/// (`k = 0 ..= p`), `n` rows.
pub(crate) fn ldl_banded(n: usize, p: usize, a: impl Fn(usize, usize) -> f64) -> LineFactors {
    let mut l = vec![vec![0.0; n]; p]; // l[k - 1][i] = L[i, i - k]
    let mut dg = vec![0.0; n];
    for i in 0..n {
        for k in (1..=p.min(i)).rev() {
            let j = i - k;
            let mut s = a(i, k);
            // l from i - p to j - 1, within the band of both rows.
            for ll in i.saturating_sub(p)..j {
                s -= l[i - ll - 1][i] * l[j - ll - 1][j] * dg[ll];
            }
            l[k - 1][i] = s / dg[j];
        }
        let mut s = a(i, 0);
        for ll in i.saturating_sub(p)..i {
            s -= l[i - ll - 1][i] * l[i - ll - 1][i] * dg[ll];
        }
        dg[i] = s;
    }
    LineFactors { l, dinv: dg.iter().map(|v| 1.0 / v).collect() }
}

/// Banded LDL^T substitutions along the middle extent `n` of a C-order tensor `(pre, n, post)`, one
/// system per line `(pre, q)`: `output = A^-1 input`. The factors of line `(pi, q0 .. q0 + w)` at row
/// `i` are `lk(k, pi, q0, i, w)` (sub-diagonal `k`) and `dk(pi, q0, i, w)`, `w` values each. Blocks
/// of up to 64 lines are solved in parallel, each in place in the output.
#[allow(clippy::too_many_arguments)]
pub(crate) fn banded_lines<'f>(
    input: &[f64],
    output: &mut [f64],
    (pre, n, post): (usize, usize, usize),
    p: usize,
    lk: impl Fn(usize, usize, usize, usize, usize) -> &'f [f64] + Sync,
    dk: impl Fn(usize, usize, usize, usize) -> &'f [f64] + Sync,
) {
    const BLOCK: usize = 64;
    if post == 1 {
        // Contiguous lines: solved in place in the output, many lines a task.
        output.par_chunks_mut(n * 64).zip(input.par_chunks(n * 64)).enumerate().for_each(|(t, (out, inp))| {
            for (j, (y, x)) in out.chunks_mut(n).zip(inp.chunks(n)).enumerate() {
                let pi = t * 64 + j;
                for i in 0..n {
                    let mut r = x[i];
                    for k in 1..=p.min(i) {
                        r -= lk(k, pi, 0, i, 1)[0] * y[i - k];
                    }
                    y[i] = r;
                }
                for i in (0..n).rev() {
                    let mut r = y[i] * dk(pi, 0, i, 1)[0];
                    for k in 1..=p.min(n - 1 - i) {
                        r -= lk(k, pi, 0, i + k, 1)[0] * y[i + k];
                    }
                    y[i] = r;
                }
            }
        });
        return;
    }
    let wmax = BLOCK.min(post);
    let nblk = post.div_ceil(wmax);
    // Each task solves the lines (pi, q0 .. q0 + w) straight in the output: its rows (pi, i, q0 ..
    // q0 + w), w values each, post apart. A block of n rows stays in the core's cache between the
    // forward and the backward sweep, so the data crosses memory once.
    struct Rows(*mut f64);
    // SAFETY: the pointer is only used for the disjoint row blocks of distinct tasks (below).
    unsafe impl Sync for Rows {}
    let rows = Rows(output.as_mut_ptr());
    let rows = &rows;
    assert!(output.len() >= pre * n * post && input.len() >= pre * n * post);
    (0..pre * nblk).into_par_iter().for_each(|task| {
        let (pi, q0) = (task / nblk, (task % nblk) * wmax);
        let w = wmax.min(post - q0);
        let at = |i: usize| (pi * n + i) * post + q0;
        // SAFETY: rows (pi, i, q0 .. q0 + w) lie inside `output` (asserted above) and belong to
        // this task alone: tasks differ in pi or in their block q0 .. q0 + w, and the blocks of
        // one pi do not overlap. Each row is borrowed mutably only while no other borrow of it
        // lives (the rows read beside it are other rows).
        let row = |i: usize| unsafe { std::slice::from_raw_parts_mut(rows.0.add(at(i)), w) };
        let seen = |i: usize| unsafe { std::slice::from_raw_parts(rows.0.add(at(i)) as *const f64, w) };
        for i in 0..n {
            let r = row(i);
            r.copy_from_slice(&input[at(i)..at(i) + w]);
            for k in 1..=p.min(i) {
                for ((rv, &lv), &pv) in r.iter_mut().zip(lk(k, pi, q0, i, w)).zip(seen(i - k)) {
                    *rv -= lv * pv;
                }
            }
        }
        for i in (0..n).rev() {
            let r = row(i);
            for (rv, &dv) in r.iter_mut().zip(dk(pi, q0, i, w)) {
                *rv *= dv;
            }
            for k in 1..=p.min(n - 1 - i) {
                for ((rv, &lv), &nv) in r.iter_mut().zip(lk(k, pi, q0, i + k, w)).zip(seen(i + k)) {
                    *rv -= lv * nv;
                }
            }
        }
    });
}

/// The unknowns of a box of lattice nodes (the whole lattice, or a slab of its planes along axis
/// 0 from plane `first`, `box_shape` its extents) whose axis-0 unknowns are `axes[0].free[f0..f1]`:
/// for each unknown in C order (axis-0 unknown, then the other axes' unknowns), its node's index
/// in the box, and for each node of the box its unknown's index (`usize::MAX` on a Dirichlet face).
pub(crate) fn unknown_indices(axes: &[AxisBasis], (f0, f1): (usize, usize), first: usize, box_shape: &[usize]) -> (Vec<usize>, Vec<usize>) {
    let d = axes.len();
    let counts: Vec<usize> = std::iter::once(f1 - f0).chain(axes[1..].iter().map(|a| a.free.len())).collect();
    let total: usize = counts.iter().product();
    let unknowns: Vec<usize> = (0..total)
        .into_par_iter()
        .map(|j| {
            let mut rem = j;
            let mut idx = [0usize; 3];
            for a in (0..d).rev() {
                let i = rem % counts[a];
                rem /= counts[a];
                idx[a] = if a == 0 { axes[0].free[f0 + i] - first } else { axes[a].free[i] };
            }
            idx[..d].iter().zip(box_shape).fold(0, |acc, (&i, &s)| acc * s + i)
        })
        .collect();
    let mut unknown_of = vec![usize::MAX; box_shape.iter().product()];
    for (j, &l) in unknowns.iter().enumerate() {
        unknown_of[l] = j;
    }
    (unknowns, unknown_of)
}

/// The pure mass operator's factors (`beta = 0`): the LDL^T factors of each axis' free 1D mass
/// matrix, the first axis' scaled by `alpha`.
pub(crate) fn mass_factors(grid: &Grid, axes: &[AxisBasis], alpha: f64, h: &[f64]) -> Result<Vec<LineFactors>, CoreError> {
    let p = grid.order();
    (0..grid.dim())
        .map(|a| {
            let (m1, _) = mass_stiffness_1d(grid.cells()[a], p, h[a])?;
            let fr = &axes[a].free;
            let s = if a == 0 { alpha } else { 1.0 };
            Ok(ldl_banded(fr.len(), p, |i, k| if i >= k { s * m1[(fr[i], fr[i - k])] } else { 0.0 }))
        })
        .collect()
}

/// The banded solve along axis `b`, mode by mode: its free 1D mass and stiffness matrices as bands
/// (`band[k][i] = A[i, i - k]`), and the singularity threshold of the operator's eigenvalues.
pub(crate) struct Lines<'a> {
    mband: Vec<Vec<f64>>,
    kband: Vec<Vec<f64>>,
    lambda: &'a [f64],
    alpha: f64,
    beta: f64,
    tiny: f64,
    p: usize,
}

/// One mode's line: the LDL^T factors (sub-diagonals, inverse diagonal), or, for a singular
/// operator's mode, the inverse eigenvalues along the line (0 for the null one).
pub(crate) type ModeFactors = (Vec<Vec<f64>>, Vec<f64>, Option<Vec<f64>>);

impl<'a> Lines<'a> {
    pub(crate) fn new(grid: &Grid, axes: &'a [AxisBasis], b: usize, alpha: f64, beta: f64, h: &[f64]) -> Result<Lines<'a>, CoreError> {
        let p = grid.order();
        let (m1, k1) = mass_stiffness_1d(grid.cells()[b], p, h[b])?;
        let free = &axes[b].free;
        let n = free.len();
        let band = |a: &Mat<f64>| -> Vec<Vec<f64>> {
            (0..=p).map(|k| (0..n).map(|i| if i >= k { a[(free[i], free[i - k])] } else { 0.0 }).collect()).collect()
        };
        // Scale of the operator's eigenvalues, for the singularity test.
        let lmax: f64 = axes.iter().map(|ax| ax.lambda.iter().fold(0.0f64, |m, v| m.max(v.abs()))).sum();
        Ok(Lines { mband: band(&m1), kband: band(&k1), lambda: &axes[b].lambda, alpha, beta, tiny: 1e-10 * (alpha + beta * lmax), p })
    }

    /// The line of the mode whose transverse eigenvalues sum to `lt`.
    pub(crate) fn mode(&self, lt: f64) -> ModeFactors {
        let (alpha, beta, tiny, n, p) = (self.alpha, self.beta, self.tiny, self.lambda.len(), self.p);
        if self.lambda.iter().any(|&lb| (alpha + beta * (lt + lb)).abs() <= tiny) {
            let inv = self.lambda.iter().map(|&lb| {
                let s = alpha + beta * (lt + lb);
                if s.abs() <= tiny {
                    0.0
                } else {
                    1.0 / s
                }
            });
            return (vec![vec![0.0; n]; p], vec![0.0; n], Some(inv.collect()));
        }
        let c = alpha + beta * lt;
        let f = ldl_banded(n, p, |i, k| c * self.mband[k][i] + beta * self.kband[k][i]);
        (f.l, f.dinv, None)
    }
}

/// Extents of a C-order tensor before, at and after `axis`.
pub(crate) fn split_dims(dims: &[usize], axis: usize) -> (usize, usize, usize) {
    (dims[..axis].iter().product(), dims[axis], dims[axis + 1..].iter().product())
}

impl FastDiag {
    /// Sets up the solver for the grid's lattice with `bcs[a] = [lower face, upper face]` of each
    /// axis `a`, and coefficients `alpha` (mass) and `beta` (stiffness), both >= 0, not both 0.
    pub fn new(grid: &Grid, bcs: &[[Boundary; 2]], alpha: f64, beta: f64) -> Result<FastDiag, CoreError> {
        let d = grid.dim();
        if bcs.len() != d {
            return Err(CoreError::Solver(format!("fast diagonalization: bcs must give (lower, upper) for each of the {d} axes, got {}", bcs.len())));
        }
        if !(alpha.is_finite() && beta.is_finite() && alpha >= 0.0 && beta >= 0.0 && alpha + beta > 0.0) {
            return Err(CoreError::Solver(format!(
                "fast diagonalization: need finite alpha >= 0 and beta >= 0, not both zero; got alpha = {alpha}, beta = {beta}"
            )));
        }
        let h: Vec<f64> = (0..d).map(|a| (grid.upper()[a] - grid.lower()[a]) / grid.cells()[a] as f64).collect();
        let axes = (0..d).map(|a| AxisBasis::new(grid.cells()[a], grid.order(), h[a], bcs[a])).collect::<Result<Vec<_>, _>>()?;
        let nf: Vec<usize> = axes.iter().map(|ax| ax.free.len()).collect();
        // The banded axis: most unknowns, the first such (an outer axis vectorizes best).
        let b = (0..d).fold(0, |best, a| if nf[a] > nf[best] { a } else { best });
        let (pre, n, post) = split_dims(&nf, b);
        let p = grid.order();
        // Transverse eigenvalue sum of mode (pre, q).
        let lam_t = |pi: usize, q: usize| -> f64 {
            let mut acc = 0.0;
            let mut rem = q;
            for a in (b + 1..d).rev() {
                acc += axes[a].lambda[rem % nf[a]];
                rem /= nf[a];
            }
            let mut rem = pi;
            for a in (0..b).rev() {
                acc += axes[a].lambda[rem % nf[a]];
                rem /= nf[a];
            }
            acc
        };
        let total = pre * n * post;
        let (unknowns, unknown_of) = unknown_indices(&axes, (0, nf[0]), 0, grid.shape());
        let scratch = Default::default();
        if beta == 0.0 {
            let kron = mass_factors(grid, &axes, alpha, &h)?;
            let banded = BandedAxis { axis: b, p, l: vec![], dinv: vec![], eig_lines: vec![] };
            return Ok(FastDiag { grid: grid.clone(), alpha, beta, axes, banded, kron: Some(kron), unknowns, unknown_of, singular: false, scratch });
        }
        let modes: Vec<(usize, usize)> = (0..pre).flat_map(|pi| (0..post).map(move |q| (pi, q))).collect();
        // Per mode: the factors, or the eigen-line for a singular mode.
        let lines = Lines::new(grid, &axes, b, alpha, beta, &h)?;
        let factors: Vec<ModeFactors> = modes.par_iter().map(|&(pi, q)| lines.mode(lam_t(pi, q))).collect();
        let mut l = vec![vec![0.0; total]; p];
        let mut dinv = vec![0.0; total];
        let mut eig_lines = Vec::new();
        for (&(pi, q), (lm, dm, eig)) in modes.iter().zip(factors) {
            for i in 0..n {
                let at = (pi * n + i) * post + q;
                dinv[at] = dm[i];
                for k in 0..p {
                    l[k][at] = lm[k][i];
                }
            }
            if let Some(inv) = eig {
                eig_lines.push((pi, q, inv));
            }
        }
        let singular = eig_lines.iter().any(|(_, _, inv)| inv.contains(&0.0));
        let banded = BandedAxis { axis: b, p, l, dinv, eig_lines };
        Ok(FastDiag { grid: grid.clone(), alpha, beta, axes, banded, kron: None, unknowns, unknown_of, singular, scratch })
    }

    /// Whether the operator has a null space (pure Neumann Poisson); see the module notes.
    pub fn is_singular(&self) -> bool {
        self.singular
    }
    /// The mass coefficient.
    pub fn alpha(&self) -> f64 {
        self.alpha
    }
    /// The stiffness coefficient.
    pub fn beta(&self) -> f64 {
        self.beta
    }
    /// The axis solved by banded elimination (the others are diagonalized).
    pub fn banded_axis(&self) -> usize {
        self.banded.axis
    }
    /// The floating-point operations of one [`FastDiag::solve_many`] with `m` right-hand sides:
    /// `2 n_a` per unknown and right-hand side for each of the two contractions along each
    /// diagonalized axis `a`, and `4 k + 1` per unknown for a banded substitution (one along the
    /// banded axis; one along every axis for a pure mass operator). Gathers and copies are not
    /// counted: this is the work a dense matrix product would be measured by.
    pub fn solve_flops(&self, m: usize) -> f64 {
        let total = (m * self.unknowns.len()) as f64;
        let substitution = (4 * self.banded.p + 1) as f64 * total;
        if self.kron.is_some() {
            return self.grid.dim() as f64 * substitution;
        }
        let contractions: f64 = (0..self.grid.dim()).filter(|&a| a != self.banded.axis).map(|a| 4.0 * self.axes[a].free.len() as f64 * total).sum();
        contractions + substitution
    }

    /// Whether the lattice node with flat index `i` is an unknown (not on a Dirichlet face).
    pub fn is_free(&self, flat: usize) -> bool {
        let shape = self.grid.shape();
        let mut rem = flat;
        for a in (0..self.grid.dim()).rev() {
            let i = rem % shape[a];
            rem /= shape[a];
            let f = &self.axes[a].free;
            if i < f[0] || i > f[f.len() - 1] {
                return false;
            }
        }
        true
    }

    /// Solves `(alpha M + beta K) x = b`; `b` and `x` are full lattice arrays.
    pub fn solve(&self, b: &[f64], x: &mut [f64]) -> Result<(), CoreError> {
        self.solve_many(b, x, 1)
    }

    /// Solves for `m` right-hand sides at once (`b`, `x`: `m` lattice arrays one after the other):
    /// the contractions then work on `m` times larger blocks, which uses the cores better.
    pub fn solve_many(&self, b: &[f64], x: &mut [f64], m: usize) -> Result<(), CoreError> {
        let n = self.grid.num_nodes();
        if b.len() != m * n || x.len() != m * n {
            return Err(CoreError::Shape(format!(
                "fast diagonalization: b and x must have {m} x {n} lattice values, got {} and {}",
                b.len(),
                x.len()
            )));
        }
        let d = self.grid.dim();
        let nf: Vec<usize> = std::iter::once(m).chain(self.axes.iter().map(|ax| ax.free.len())).collect();
        let nu = self.unknowns.len();
        let bax = self.banded.axis;
        let mut scratch = self.scratch.lock().unwrap_or_else(|e| e.into_inner());
        let [t, u] = &mut *scratch;
        // Gather the unknowns (free nodes) into a dense tensor (rhs, free nodes...).
        t.resize(m * nu, 0.0);
        u.resize(m * nu, 0.0);
        t.par_chunks_mut(4096).enumerate().for_each(|(c, tc)| {
            for (jj, v) in tc.iter_mut().enumerate() {
                let j = c * 4096 + jj;
                *v = b[(j / nu) * n + self.unknowns[j % nu]];
            }
        });
        if let Some(kron) = &self.kron {
            // One banded substitution per axis with that axis' 1D factors.
            for (a, f) in kron.iter().enumerate() {
                let ext = split_dims(&nf, a + 1);
                let wmax = 64.min(ext.2);
                // The factors broadcast over a block of lines: row i's value repeated wmax times.
                let wide = |v: &[f64]| v.iter().flat_map(|&x| std::iter::repeat(x).take(wmax)).collect::<Vec<f64>>();
                let (lw, dw): (Vec<Vec<f64>>, Vec<f64>) = (f.l.iter().map(|v| wide(v)).collect(), wide(&f.dinv));
                banded_lines(t, u, ext, self.banded.p, |k, _, _, i, w| &lw[k - 1][i * wmax..i * wmax + w], |_, _, i, w| &dw[i * wmax..i * wmax + w]);
                std::mem::swap(t, u);
            }
        } else {
            // Forward: V^T along every diagonalized axis; banded solves; backward: V along them.
            for a in (0..d).filter(|&a| a != bax) {
                contract(t, u, &nf, a + 1, self.axes[a].packed().transpose());
                std::mem::swap(t, u);
            }
            self.banded_solve(t, u, &nf[1..], m);
            std::mem::swap(t, u);
            for a in (0..d).filter(|&a| a != bax) {
                contract(t, u, &nf, a + 1, self.axes[a].packed());
                std::mem::swap(t, u);
            }
        }
        // Scatter back, zero on the Dirichlet faces.
        x.par_chunks_mut(n).zip(t.par_chunks(nu)).for_each(|(xr, tr)| {
            xr.par_chunks_mut(4096).zip(self.unknown_of.par_chunks(4096)).for_each(|(xc, jc)| {
                for (xv, &j) in xc.iter_mut().zip(jc) {
                    *xv = if j == usize::MAX { 0.0 } else { tr[j] };
                }
            });
        });
        Ok(())
    }

    /// `output = A_m^-1 input` along the banded axis, for every transverse mode m.
    fn banded_solve(&self, input: &[f64], output: &mut [f64], nf: &[usize], batch: usize) {
        let bd = &self.banded;
        let (pre, n, post) = split_dims(nf, bd.axis);
        // Lines (batch, pre): the factors are per mode (pre, q), the same for every right-hand side.
        let at = |pi: usize, q0: usize, i: usize| ((pi % pre) * n + i) * post + q0;
        banded_lines(
            input,
            output,
            (batch * pre, n, post),
            bd.p,
            |k, pi, q0, i, w| &bd.l[k - 1][at(pi, q0, i)..at(pi, q0, i) + w],
            |pi, q0, i, w| &bd.dinv[at(pi, q0, i)..at(pi, q0, i) + w],
        );
        // Singular modes: the pseudo-inverse in the axis' eigenbasis.
        let v = &self.axes[bd.axis].v;
        for r in 0..batch {
            for (pi, q, inv) in &bd.eig_lines {
                let at = |i: usize| ((r * pre + pi) * n + i) * post + q;
                let coef: Vec<f64> = (0..n).map(|j| inv[j] * (0..n).map(|i| v[(i, j)] * input[at(i)]).sum::<f64>()).collect();
                for i in 0..n {
                    output[at(i)] = (0..n).map(|j| v[(i, j)] * coef[j]).sum();
                }
            }
        }
    }
}

/// `output = A . input` along `axis` of a C-order tensor with extents `dims` (`dims[axis]` columns
/// of `A`); `output` has `A`'s rows in their place.
pub(crate) fn contract(input: &[f64], output: &mut [f64], dims: &[usize], axis: usize, a: MatRef<'_, f64>) {
    let pre: usize = dims[..axis].iter().product();
    let (m, n) = (a.nrows(), dims[axis]);
    let post: usize = dims[axis + 1..].iter().product();
    if post == 1 {
        // (pre x n) . A^T in one product.
        let src = MatRef::from_row_major_slice(input, pre, n);
        let dst = MatMut::from_row_major_slice_mut(output, pre, m);
        matmul(dst, Accum::Replace, src, a.transpose(), 1.0, Par::rayon(0));
    } else if pre == 1 {
        let src = MatRef::from_row_major_slice(input, n, post);
        let dst = MatMut::from_row_major_slice_mut(output, m, post);
        matmul(dst, Accum::Replace, a, src, 1.0, Par::rayon(0));
    } else {
        output.par_chunks_mut(m * post).zip(input.par_chunks(n * post)).for_each(|(o, i)| {
            let src = MatRef::from_row_major_slice(i, n, post);
            let dst = MatMut::from_row_major_slice_mut(o, m, post);
            matmul(dst, Accum::Replace, a, src, 1.0, Par::Seq);
        });
    }
    after_wide_kernels();
}

/// After faer's products: clears the vector registers' upper halves on every thread of the pool
/// and on this one ([`crate::clean_upper_state`]); without it, the legacy-SSE code that runs on
/// those threads next (this crate's loops, built for the baseline processor) runs several times
/// slower.
pub(crate) fn after_wide_kernels() {
    rayon::broadcast(|_| crate::clean_upper_state());
    crate::clean_upper_state();
}

#[cfg(test)]
mod tests {
    use super::*;
    use faer::linalg::solvers::Solve;
    use Boundary::{Dirichlet as D, Neumann as N};

    /// Dense Kronecker product.
    fn kron(a: &Mat<f64>, b: &Mat<f64>) -> Mat<f64> {
        let (ra, ca, rb, cb) = (a.nrows(), a.ncols(), b.nrows(), b.ncols());
        Mat::from_fn(ra * rb, ca * cb, |i, j| a[(i / rb, j / cb)] * b[(i % rb, j % cb)])
    }

    /// The assembled operator alpha M + beta K on the free nodes, from the 1D matrices.
    fn dense_operator(grid: &Grid, bcs: &[[Boundary; 2]], alpha: f64, beta: f64) -> (Mat<f64>, Vec<usize>) {
        let d = grid.dim();
        let mut ms = Vec::new();
        let mut ks = Vec::new();
        let mut frees = Vec::new();
        for (a, bc) in bcs.iter().enumerate().take(d) {
            let h = (grid.upper()[a] - grid.lower()[a]) / grid.cells()[a] as f64;
            let (m, k) = mass_stiffness_1d(grid.cells()[a], grid.order(), h).unwrap();
            let n = m.nrows();
            let free: Vec<usize> = ((bc[0] == D) as usize..n - (bc[1] == D) as usize).collect();
            ms.push(Mat::from_fn(free.len(), free.len(), |i, j| m[(free[i], free[j])]));
            ks.push(Mat::from_fn(free.len(), free.len(), |i, j| k[(free[i], free[j])]));
            frees.push(free);
        }
        let prod = |mats: Vec<&Mat<f64>>| mats.iter().skip(1).fold(mats[0].clone(), |acc, m| kron(&acc, m));
        let mut op = prod(ms.iter().collect()) * alpha;
        for a in 0..d {
            let mats: Vec<&Mat<f64>> = (0..d).map(|b| if a == b { &ks[b] } else { &ms[b] }).collect();
            op += prod(mats) * beta;
        }
        // Lattice index of each free unknown, C order.
        let shape = grid.shape();
        let nf: Vec<usize> = frees.iter().map(|f| f.len()).collect();
        let total: usize = nf.iter().product();
        let idx = (0..total)
            .map(|j| {
                let mut rem = j;
                let mut id = vec![0; d];
                for a in (0..d).rev() {
                    id[a] = frees[a][rem % nf[a]];
                    rem /= nf[a];
                }
                id.iter().zip(shape).fold(0, |acc, (&i, &s)| acc * s + i)
            })
            .collect();
        (op, idx)
    }

    fn lattice_rhs(n: usize) -> Vec<f64> {
        (0..n).map(|i| ((i * 7919) % 101) as f64 / 50.0 - 1.0).collect()
    }

    #[test]
    fn one_d_matrices_integrate_exactly() {
        for order in [1, 2] {
            let (m, k) = mass_stiffness_1d(5, order, 0.3).unwrap();
            let n = m.nrows();
            let total: f64 = (0..n).flat_map(|i| (0..n).map(move |j| (i, j))).map(|(i, j)| m[(i, j)]).sum();
            assert!((total - 1.5).abs() < 1e-14, "integral of 1: {total}");
            for i in 0..n {
                let row: f64 = (0..n).map(|j| k[(i, j)]).sum();
                assert!(row.abs() < 1e-12, "K 1 != 0");
            }
            // x^T K x = int (x')^2 = length for x the coordinate.
            let x: Vec<f64> = (0..n).map(|i| 0.3 * 5.0 * i as f64 / (n - 1) as f64).collect();
            let e: f64 = (0..n).flat_map(|i| (0..n).map(move |j| (i, j))).map(|(i, j)| x[i] * k[(i, j)] * x[j]).sum();
            assert!((e - 1.5).abs() < 1e-12);
        }
    }

    #[test]
    fn agrees_with_the_dense_kronecker_solve() {
        let cases: Vec<(Grid, Vec<[Boundary; 2]>, f64, f64)> = vec![
            (Grid::new(&[0.0, 0.0], &[2.0, 1.0], &[4, 3], 2).unwrap(), vec![[D, D], [D, D]], 0.0, 1.0),
            (Grid::new(&[0.0, 0.0], &[2.0, 1.0], &[4, 3], 2).unwrap(), vec![[D, N], [N, D]], 3.0, 0.01),
            (Grid::new(&[0.0, -1.0], &[1.0, 1.0], &[5, 4], 1).unwrap(), vec![[N, N], [N, N]], 1.0, 0.5),
            (Grid::new(&[0.0, 0.0], &[1.0, 1.0], &[3, 3], 2).unwrap(), vec![[N, N], [D, N]], 1.0, 0.0),
            // Pure mass operators: the Kronecker path.
            (Grid::new(&[0.0, 0.0, 0.0], &[1.0, 0.5, 2.0], &[3, 2, 4], 2).unwrap(), vec![[D, D], [N, D], [N, N]], 2.5, 0.0),
            (Grid::new(&[0.0, 0.0], &[2.0, 1.0], &[4, 3], 1).unwrap(), vec![[D, N], [D, D]], 0.3, 0.0),
            (Grid::new(&[0.0, 0.0, 0.0], &[1.0, 0.5, 2.0], &[3, 2, 2], 2).unwrap(), vec![[D, D], [N, D], [N, N]], 0.7, 1.3),
            (Grid::new(&[0.0, 0.0, 0.0], &[1.0, 1.0, 1.0], &[3, 4, 2], 1).unwrap(), vec![[D, D], [D, D], [D, D]], 0.0, 1.0),
            // The banded axis last (no vectorization along it) and in the middle.
            (Grid::new(&[0.0, 0.0], &[1.0, 3.0], &[2, 5], 2).unwrap(), vec![[N, D], [D, N]], 2.0, 0.3),
            (Grid::new(&[0.0, 0.0, 0.0], &[1.0, 1.0, 2.0], &[2, 2, 5], 2).unwrap(), vec![[D, N], [N, N], [N, D]], 0.0, 1.0),
            (Grid::new(&[0.0, 0.0, 0.0], &[1.0, 2.0, 1.0], &[2, 5, 3], 1).unwrap(), vec![[N, N], [N, N], [N, D]], 0.5, 1.0),
        ];
        let mut banded_axes = std::collections::HashSet::new();
        for (g, bcs, alpha, beta) in cases {
            let fd = FastDiag::new(&g, &bcs, alpha, beta).unwrap();
            assert!(!fd.is_singular());
            banded_axes.insert(fd.banded_axis());
            let b = lattice_rhs(g.num_nodes());
            let mut x = vec![0.0; g.num_nodes()];
            fd.solve(&b, &mut x).unwrap();
            let (op, idx) = dense_operator(&g, &bcs, alpha, beta);
            let rhs = Mat::from_fn(idx.len(), 1, |i, _| b[idx[i]]);
            let want = op.partial_piv_lu().solve(&rhs);
            let norm = (0..idx.len()).map(|i| want[(i, 0)].abs()).fold(0.0, f64::max);
            for (i, &l) in idx.iter().enumerate() {
                assert!((x[l] - want[(i, 0)]).abs() <= 1e-10 * norm, "{bcs:?}: {} vs {}", x[l], want[(i, 0)]);
            }
            let free: std::collections::HashSet<usize> = idx.iter().copied().collect();
            for (l, v) in x.iter().enumerate() {
                assert_eq!(fd.is_free(l), free.contains(&l));
                if !free.contains(&l) {
                    assert_eq!(*v, 0.0, "Dirichlet node {l} not zero");
                }
            }
        }
        assert_eq!(banded_axes.len(), 3, "every axis position is exercised as the banded axis");
    }

    #[test]
    fn pure_neumann_poisson_is_solved_up_to_the_constant() {
        // The banded axis last (2D) and first (3D, where its singular line is in the middle).
        for g in [Grid::new(&[0.0, 0.0], &[1.0, 2.0], &[4, 5], 2).unwrap(), Grid::new(&[0.0; 3], &[2.0, 1.0, 1.0], &[4, 2, 3], 1).unwrap()] {
            let bcs = vec![[N, N]; g.dim()];
            let fd = FastDiag::new(&g, &bcs, 0.0, 1.0).unwrap();
            assert!(fd.is_singular());
            let mut b = lattice_rhs(g.num_nodes());
            let mean = b.iter().sum::<f64>() / b.len() as f64;
            b.iter_mut().for_each(|v| *v -= mean); // compatible: orthogonal to constants
            let mut x = vec![0.0; g.num_nodes()];
            fd.solve(&b, &mut x).unwrap();
            let (k, _) = dense_operator(&g, &bcs, 0.0, 1.0);
            let (m, _) = dense_operator(&g, &bcs, 1.0, 0.0);
            let n = x.len();
            let bnorm = b.iter().fold(0.0f64, |a, v| a.max(v.abs()));
            for i in 0..n {
                let r: f64 = (0..n).map(|j| k[(i, j)] * x[j]).sum::<f64>() - b[i];
                assert!(r.abs() < 1e-10 * bnorm, "residual {r}");
            }
            let mean_m: f64 = (0..n).map(|i| (0..n).map(|j| m[(i, j)] * x[j]).sum::<f64>()).sum();
            assert!(mean_m.abs() < 1e-10, "solution mean {mean_m}");
        }
    }

    #[test]
    fn batched_solves_equal_single_solves() {
        for (g, bcs, alpha, beta) in [
            (Grid::new(&[0.0, 0.0], &[2.0, 1.0], &[6, 3], 2).unwrap(), vec![[D, N], [D, D]], 1.0, 1.0),
            (Grid::new(&[0.0; 3], &[1.0, 2.0, 1.0], &[2, 4, 3], 1).unwrap(), vec![[N, N]; 3], 0.0, 1.0),
            (Grid::new(&[0.0; 3], &[1.0, 2.0, 1.0], &[2, 4, 3], 2).unwrap(), vec![[D, D], [N, D], [N, N]], 3.0, 0.0),
        ] {
            let fd = FastDiag::new(&g, &bcs, alpha, beta).unwrap();
            let n = g.num_nodes();
            let b: Vec<f64> = (0..3 * n).map(|i| ((i * 31) % 17) as f64 - 8.0).collect();
            let mut x = vec![0.0; 3 * n];
            fd.solve_many(&b, &mut x, 3).unwrap();
            for r in 0..3 {
                let mut xr = vec![0.0; n];
                fd.solve(&b[r * n..(r + 1) * n], &mut xr).unwrap();
                let scale = xr.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                assert!(xr.iter().zip(&x[r * n..]).all(|(a, b)| (a - b).abs() <= 1e-13 * scale), "rhs {r}");
            }
            assert!(fd.solve_many(&b, &mut x, 2).is_err());
        }
    }

    #[test]
    fn poisson_converges_to_the_exact_solution() {
        // -Laplace u = 2 pi^2 sin(pi x) sin(pi y), u = 0 on the boundary; load b = M f_h.
        let err = |cells: usize| {
            let g = Grid::new(&[0.0, 0.0], &[1.0, 1.0], &[cells, cells], 2).unwrap();
            let bcs = [[D, D], [D, D]];
            let x = g.node_coordinates();
            let pi = std::f64::consts::PI;
            let exact: Vec<f64> = x.chunks(2).map(|p| (pi * p[0]).sin() * (pi * p[1]).sin()).collect();
            let f: Vec<f64> = exact.iter().map(|u| 2.0 * pi * pi * u).collect();
            // b = M f: apply the mass matrix through the solver's own inverse (alpha = 1, beta = 0)
            // would be circular, so use the dense 1D matrices.
            let (m1, _) = mass_stiffness_1d(cells, 2, 1.0 / cells as f64).unwrap();
            let n = m1.nrows();
            let mut b = vec![0.0; n * n];
            for i in 0..n {
                for j in 0..n {
                    let mut s = 0.0;
                    for k in 0..n {
                        for l in 0..n {
                            s += m1[(i, k)] * m1[(j, l)] * f[k * n + l];
                        }
                    }
                    b[i * n + j] = s;
                }
            }
            let mut u = vec![0.0; n * n];
            FastDiag::new(&g, &bcs, 0.0, 1.0).unwrap().solve(&b, &mut u).unwrap();
            u.iter().zip(&exact).fold(0.0f64, |a, (x, y)| a.max((x - y).abs()))
        };
        let (e4, e8) = (err(4), err(8));
        assert!(e8 < 2e-4, "error {e8}");
        assert!(e4 / e8 > 6.0, "convergence ratio {}", e4 / e8);
    }

    #[test]
    fn bad_set_ups_are_errors() {
        let g = Grid::new(&[0.0, 0.0], &[1.0, 1.0], &[2, 2], 1).unwrap();
        assert!(FastDiag::new(&g, &[[D, D]], 1.0, 1.0).unwrap_err().to_string().contains("2 axes"));
        assert!(FastDiag::new(&g, &[[D, D], [D, D]], 0.0, 0.0).unwrap_err().to_string().contains("not both zero"));
        assert!(FastDiag::new(&g, &[[D, D], [D, D]], -1.0, 1.0).is_err());
        let g1 = Grid::new(&[0.0, 0.0], &[1.0, 1.0], &[1, 2], 1).unwrap();
        assert!(FastDiag::new(&g1, &[[D, D], [D, D]], 1.0, 1.0).unwrap_err().to_string().contains("no unknowns"));
        let fd = FastDiag::new(&g, &[[D, D], [D, D]], 1.0, 1.0).unwrap();
        assert!(fd.solve(&[0.0; 3], &mut [0.0; 9]).is_err());
    }

    #[test]
    fn bad_1d_matrices_are_errors_not_panics() {
        for (cells, order, h, what) in [
            (4, 0, 0.25, "order must be 1 or 2, got 0"),
            (4, 3, 0.25, "order must be 1 or 2, got 3"),
            (0, 1, 0.25, "at least one cell"),
            (4, 2, 0.0, "finite and positive"),
            (4, 2, f64::NAN, "finite and positive"),
            (usize::MAX, 2, 1.0, "too many cells"),
        ] {
            let e = mass_stiffness_1d(cells, order, h).unwrap_err();
            assert!(matches!(e, CoreError::InvalidGrid(_)), "{e:?}");
            assert!(e.to_string().contains(what), "{e}");
        }
    }
}
