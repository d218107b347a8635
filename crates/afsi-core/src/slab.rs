//! Fast diagonalization on a lattice split into slabs along its first axis: one process's part of
//! the exact solve of `(alpha M + beta K) x = b` when each of several processes (MPI ranks) holds
//! a slab of lattice planes `x0 <= i_0 < x1` (all nodes of the other axes).
//!
//! The solve is [`crate::FastDiag`]'s with the first axis banded, cut into three local stages and
//! two transposes that the caller makes between them (an all-to-all exchange):
//!
//! 1. [`SlabFastDiag::forward`]: on this rank's slab, the unknowns gathered and the other axes
//!    diagonalized (contractions with `V_a^T`; for a pure mass operator, banded substitutions with
//!    the axes' 1D mass factors). Result: a tensor `(m, nx_local, n_1, n_2)` over this rank's free
//!    planes and every free node of the other axes.
//! 2. Transpose to `(m, n_x, n_1 local, n_2)`: every free plane, this rank's lines (a range of the
//!    second axis' modes, [`SlabFastDiag::new`]'s `modes`).
//! 3. [`SlabFastDiag::lines`]: the banded solve along the first axis for each of this rank's
//!    transverse modes (factors of those modes only, computed at set-up).
//! 4. Transpose back.
//! 5. [`SlabFastDiag::backward`]: the contractions with `V_a` and the scatter to the slab, zero on
//!    Dirichlet faces.
//!
//! Every line and every plane is computed exactly as by one process, so the split changes only what
//! each rank holds, not the arithmetic: the factors and eigenvectors are those of the whole lattice
//! (set-up is O(n^3) per axis on the 1D matrices, the same on every rank).

use crate::error::CoreError;
use crate::fastdiag::{banded_lines, contract, mass_factors, split_dims, unknown_indices, AxisBasis, Boundary, LineFactors, Lines, ModeFactors};
use crate::grid::Grid;
use rayon::prelude::*;

/// One rank's part of a fast-diagonalization solve on a lattice split into slabs along axis 0
/// (module notes).
#[derive(Debug)]
pub struct SlabFastDiag {
    grid: Grid,
    alpha: f64,
    beta: f64,
    axes: Vec<AxisBasis>,
    p: usize,
    planes: (usize, usize),
    /// Positions in `axes[0].free` of this slab's free planes.
    xfree: (usize, usize),
    /// Positions in `axes[1].free` of this rank's modes (lines of stage 3).
    modes: (usize, usize),
    /// A pure mass operator (`beta = 0`): each axis' free mass factors (axis 0 scaled by alpha).
    kron: Option<Vec<LineFactors>>,
    /// Per local mode `q`: `l[k - 1][i * post + q] = L[i, i - k]`, `dinv[i * post + q]`.
    l: Vec<Vec<f64>>,
    dinv: Vec<f64>,
    /// Local modes whose banded operator is singular: `(q, 1 / (alpha + beta (Lambda_q + lambda_i)))`,
    /// 0 for the null mode, solved in axis 0's eigenbasis.
    eig_lines: Vec<(usize, Vec<f64>)>,
    singular: bool,
    /// For each unknown of stage 1's tensor (per right-hand side), its index in the slab.
    unknowns: Vec<usize>,
    /// For each slab node, its unknown's index, or `usize::MAX` on a Dirichlet face.
    unknown_of: Vec<usize>,
    scratch: std::sync::Mutex<Vec<f64>>,
}

impl SlabFastDiag {
    /// The part of the solver of `(alpha M + beta K) x = b` (`bcs` and coefficients as
    /// [`crate::FastDiag::new`]) for the slab of lattice planes `planes = (x0, x1)` along axis 0
    /// and the modes `modes = (y0, y1)` of axis 1's unknowns (`0 <= y0 <= y1 <=` its number of
    /// unknowns). The grid needs 2 or 3 axes.
    pub fn new(
        grid: &Grid,
        bcs: &[[Boundary; 2]],
        alpha: f64,
        beta: f64,
        planes: (usize, usize),
        modes: (usize, usize),
    ) -> Result<SlabFastDiag, CoreError> {
        let d = grid.dim();
        if d < 2 || bcs.len() != d {
            return Err(CoreError::Solver(format!(
                "slab fast diagonalization: need a 2D or 3D grid and (lower, upper) for each axis, got {d} axes and {} pairs",
                bcs.len()
            )));
        }
        if !(alpha.is_finite() && beta.is_finite() && alpha >= 0.0 && beta >= 0.0 && alpha + beta > 0.0) {
            return Err(CoreError::Solver(format!(
                "slab fast diagonalization: need finite alpha >= 0 and beta >= 0, not both zero; got alpha = {alpha}, beta = {beta}"
            )));
        }
        let shape = grid.shape().to_vec();
        if !(planes.0 < planes.1 && planes.1 <= shape[0]) {
            return Err(CoreError::Solver(format!(
                "slab fast diagonalization: planes {planes:?} are not a non-empty range of the {} planes",
                shape[0]
            )));
        }
        let h: Vec<f64> = (0..d).map(|a| (grid.upper()[a] - grid.lower()[a]) / grid.cells()[a] as f64).collect();
        let axes = (0..d).map(|a| AxisBasis::new(grid.cells()[a], grid.order(), h[a], bcs[a])).collect::<Result<Vec<_>, _>>()?;
        let nf: Vec<usize> = axes.iter().map(|ax| ax.free.len()).collect();
        if !(modes.0 <= modes.1 && modes.1 <= nf[1]) {
            return Err(CoreError::Solver(format!("slab fast diagonalization: modes {modes:?} are not a range of the {} unknowns of axis 1", nf[1])));
        }
        let free0 = &axes[0].free;
        let f0 = free0.iter().position(|&i| i >= planes.0).unwrap_or(free0.len());
        let f1 = free0.iter().position(|&i| i >= planes.1).unwrap_or(free0.len());
        let p = grid.order();
        let rest: usize = nf[2..].iter().product();
        let post = (modes.1 - modes.0) * rest;
        let n = nf[0];

        // The slab's unknowns (C order over (free plane, free nodes of the other axes)).
        let slab_shape: Vec<usize> = std::iter::once(planes.1 - planes.0).chain(shape[1..].iter().copied()).collect();
        let (unknowns, unknown_of) = unknown_indices(&axes, (f0, f1), planes.0, &slab_shape);
        if beta == 0.0 {
            let kron = mass_factors(grid, &axes, alpha, &h)?;
            return Ok(SlabFastDiag::assemble(
                grid,
                alpha,
                beta,
                axes,
                planes,
                (f0, f1),
                modes,
                (Some(kron), vec![], vec![], vec![], false),
                unknowns,
                unknown_of,
            ));
        }
        // Transverse eigenvalue sum of local mode q: axis 1's mode modes.0 + q / rest, then the rest.
        let lam_t = |q: usize| -> f64 {
            let mut acc = axes[1].lambda[modes.0 + q / rest];
            let mut rem = q % rest;
            for a in (2..d).rev() {
                acc += axes[a].lambda[rem % nf[a]];
                rem /= nf[a];
            }
            acc
        };
        let factors: Vec<ModeFactors> = {
            let lines = Lines::new(grid, &axes, 0, alpha, beta, &h)?;
            (0..post).into_par_iter().map(|q| lines.mode(lam_t(q))).collect()
        };
        let mut l = vec![vec![0.0; n * post]; p];
        let mut dinv = vec![0.0; n * post];
        let mut eig_lines = Vec::new();
        for (q, (lm, dm, eig)) in factors.into_iter().enumerate() {
            for i in 0..n {
                dinv[i * post + q] = dm[i];
                for k in 0..p {
                    l[k][i * post + q] = lm[k][i];
                }
            }
            if let Some(inv) = eig {
                eig_lines.push((q, inv));
            }
        }
        let singular = eig_lines.iter().any(|(_, inv)| inv.contains(&0.0));
        Ok(SlabFastDiag::assemble(grid, alpha, beta, axes, planes, (f0, f1), modes, (None, l, dinv, eig_lines, singular), unknowns, unknown_of))
    }

    #[allow(clippy::too_many_arguments, clippy::type_complexity)]
    fn assemble(
        grid: &Grid,
        alpha: f64,
        beta: f64,
        axes: Vec<AxisBasis>,
        planes: (usize, usize),
        xfree: (usize, usize),
        modes: (usize, usize),
        (kron, l, dinv, eig_lines, singular): (Option<Vec<LineFactors>>, Vec<Vec<f64>>, Vec<f64>, Vec<(usize, Vec<f64>)>, bool),
        unknowns: Vec<usize>,
        unknown_of: Vec<usize>,
    ) -> SlabFastDiag {
        SlabFastDiag {
            grid: grid.clone(),
            alpha,
            beta,
            p: grid.order(),
            axes,
            planes,
            xfree,
            modes,
            kron,
            l,
            dinv,
            eig_lines,
            singular,
            unknowns,
            unknown_of,
            scratch: Default::default(),
        }
    }

    /// The mass coefficient.
    pub fn alpha(&self) -> f64 {
        self.alpha
    }
    /// The stiffness coefficient.
    pub fn beta(&self) -> f64 {
        self.beta
    }

    /// Whether the operator has a null space (pure Neumann Poisson): the solution has zero mean.
    /// Only the rank holding the constant mode sees it; the solve is the same on every rank.
    pub fn is_singular(&self) -> bool {
        self.singular
    }
    /// The lattice planes `(x0, x1)` of this rank's slab.
    pub fn planes(&self) -> (usize, usize) {
        self.planes
    }
    /// Positions `(f0, f1)` of this slab's free planes among axis 0's unknowns.
    pub fn free_planes(&self) -> (usize, usize) {
        self.xfree
    }
    /// The number of unknowns along each axis.
    pub fn unknowns_per_axis(&self) -> Vec<usize> {
        self.axes.iter().map(|a| a.free.len()).collect()
    }
    /// The number of lattice values of the slab (per right-hand side).
    pub fn slab_len(&self) -> usize {
        self.unknown_of.len()
    }
    /// The length of stage 1's (and 5's) tensor per right-hand side.
    pub fn forward_len(&self) -> usize {
        self.unknowns.len()
    }
    /// The length of stage 3's tensor per right-hand side.
    pub fn lines_len(&self) -> usize {
        let nf = self.unknowns_per_axis();
        nf[0] * (self.modes.1 - self.modes.0) * nf[2..].iter().product::<usize>()
    }

    fn dims(&self, m: usize) -> Vec<usize> {
        let nf = self.unknowns_per_axis();
        std::iter::once(m).chain(std::iter::once(self.xfree.1 - self.xfree.0)).chain(nf[1..].iter().copied()).collect()
    }

    fn check(&self, what: &str, len: usize, m: usize, per: usize) -> Result<(), CoreError> {
        if len != m * per {
            return Err(CoreError::Shape(format!("slab fast diagonalization: {what} must have {m} x {per} values, got {len}")));
        }
        Ok(())
    }

    /// Banded substitutions along `axis` of a tensor with extents `dims`, by the pure mass
    /// operator's factors of `axes[axis - 1]` (the same for every line).
    fn kron_lines(&self, input: &[f64], output: &mut [f64], dims: &[usize], axis: usize) {
        let f = &self.kron.as_ref().expect("a pure mass operator")[axis - 1];
        let ext = split_dims(dims, axis);
        let wmax = 64.min(ext.2);
        let wide = |v: &[f64]| v.iter().flat_map(|&x| std::iter::repeat(x).take(wmax)).collect::<Vec<f64>>();
        let (lw, dw): (Vec<Vec<f64>>, Vec<f64>) = (f.l.iter().map(|v| wide(v)).collect(), wide(&f.dinv));
        banded_lines(input, output, ext, self.p, |k, _, _, i, w| &lw[k - 1][i * wmax..i * wmax + w], |_, _, i, w| &dw[i * wmax..i * wmax + w]);
    }

    /// Stage 1: `t` (`m x forward_len`) from the slab values `b` (`m x slab_len`; Dirichlet
    /// entries ignored).
    pub fn forward(&self, b: &[f64], t: &mut [f64], m: usize) -> Result<(), CoreError> {
        self.check("b", b.len(), m, self.slab_len())?;
        self.check("t", t.len(), m, self.forward_len())?;
        let (ns, nu) = (self.slab_len(), self.forward_len());
        let mut scratch = self.scratch.lock().unwrap_or_else(|e| e.into_inner());
        scratch.resize(m * nu, 0.0);
        // Gathered into the buffer from which an even number of passes ends in `t` (no copies).
        let passes = self.grid.dim() - 1;
        {
            let first: &mut [f64] = if passes % 2 == 0 { t } else { &mut scratch };
            first.par_chunks_mut(4096).enumerate().for_each(|(c, tc)| {
                for (jj, v) in tc.iter_mut().enumerate() {
                    let j = c * 4096 + jj;
                    *v = b[(j / nu) * ns + self.unknowns[j % nu]];
                }
            });
        }
        let dims = self.dims(m);
        for (i, a) in (1..self.grid.dim()).enumerate() {
            let (src, dst): (&[f64], &mut [f64]) = if (passes - i) % 2 == 1 { (&scratch, &mut *t) } else { (&*t, &mut scratch) };
            if self.kron.is_some() {
                self.kron_lines(src, dst, &dims, a + 1);
            } else {
                contract(src, dst, &dims, a + 1, self.axes[a].packed().transpose());
            }
        }
        Ok(())
    }

    /// Stage 3: the banded solves along axis 0 of this rank's lines, `output = A^-1 input`
    /// (`m x lines_len` each).
    pub fn lines(&self, input: &[f64], output: &mut [f64], m: usize) -> Result<(), CoreError> {
        self.check("input", input.len(), m, self.lines_len())?;
        self.check("output", output.len(), m, self.lines_len())?;
        let n = self.axes[0].free.len();
        let post = self.lines_len() / n;
        if post == 0 {
            return Ok(());
        }
        if self.kron.is_some() {
            self.kron_lines(input, output, &[m, n, post], 1);
            return Ok(());
        }
        let (l, dinv) = (&self.l, &self.dinv);
        banded_lines(
            input,
            output,
            (m, n, post),
            self.p,
            |k, _, q0, i, w| &l[k - 1][i * post + q0..i * post + q0 + w],
            |_, q0, i, w| &dinv[i * post + q0..i * post + q0 + w],
        );
        let v = &self.axes[0].v;
        for r in 0..m {
            for (q, inv) in &self.eig_lines {
                let at = |i: usize| (r * n + i) * post + q;
                let coef: Vec<f64> = (0..n).map(|j| inv[j] * (0..n).map(|i| v[(i, j)] * input[at(i)]).sum::<f64>()).collect();
                for i in 0..n {
                    output[at(i)] = (0..n).map(|j| v[(i, j)] * coef[j]).sum();
                }
            }
        }
        Ok(())
    }

    /// Stage 5: the slab values `x` (`m x slab_len`, zero on Dirichlet faces) from `t`
    /// (`m x forward_len`; used as scratch).
    pub fn backward(&self, t: &mut [f64], x: &mut [f64], m: usize) -> Result<(), CoreError> {
        self.check("t", t.len(), m, self.forward_len())?;
        self.check("x", x.len(), m, self.slab_len())?;
        let (ns, nu) = (self.slab_len(), self.forward_len());
        let mut scratch = self.scratch.lock().unwrap_or_else(|e| e.into_inner());
        let mut in_t = true; // where the result is
        if self.kron.is_none() {
            let dims = self.dims(m);
            scratch.resize(m * nu, 0.0);
            for a in 1..self.grid.dim() {
                let (src, dst): (&[f64], &mut [f64]) = if in_t { (&*t, &mut scratch) } else { (&scratch, &mut *t) };
                contract(src, dst, &dims, a + 1, self.axes[a].packed());
                in_t = !in_t;
            }
        }
        let result: &[f64] = if in_t { t } else { &scratch };
        x.par_chunks_mut(ns).zip(result.par_chunks(nu)).for_each(|(xr, tr)| {
            xr.par_chunks_mut(4096).zip(self.unknown_of.par_chunks(4096)).for_each(|(xc, jc)| {
                for (xv, &j) in xc.iter_mut().zip(jc) {
                    *xv = if j == usize::MAX { 0.0 } else { tr[j] };
                }
            });
        });
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::FastDiag;
    use Boundary::{Dirichlet as D, Neumann as N};

    /// The slab solves of `ranks` ranks, each rank's stages in turn and the transposes done here,
    /// against the one-process solve.
    fn check(grid: &Grid, bcs: &[[Boundary; 2]], alpha: f64, beta: f64, cuts: &[usize], m: usize) {
        let full = FastDiag::new(grid, bcs, alpha, beta).unwrap();
        let n = grid.num_nodes();
        let b: Vec<f64> = (0..m * n).map(|i| ((i * 7919) % 101) as f64 / 50.0 - 1.0).collect();
        let mut x = vec![0.0; m * n];
        full.solve_many(&b, &mut x, m).unwrap();
        let shape = grid.shape().to_vec();
        let plane: usize = shape[1..].iter().product();
        let ranks = cuts.len() - 1;
        let probe = SlabFastDiag::new(grid, bcs, alpha, beta, (0, shape[0]), (0, 1)).unwrap();
        let nf = probe.unknowns_per_axis();
        let rest: usize = nf[2..].iter().product();
        let modes: Vec<(usize, usize)> = (0..ranks).map(|r| (nf[1] * r / ranks, nf[1] * (r + 1) / ranks)).collect();
        let parts: Vec<SlabFastDiag> =
            (0..ranks).map(|r| SlabFastDiag::new(grid, bcs, alpha, beta, (cuts[r], cuts[r + 1]), modes[r]).unwrap()).collect();
        // stage 1 on each rank, then the transpose to the global (m, nx, n1, rest) tensor
        let mut global = vec![0.0; m * nf[0] * nf[1] * rest];
        for part in &parts {
            let (x0, x1) = part.planes();
            let mut slab = vec![0.0; m * part.slab_len()];
            for r in 0..m {
                slab[r * part.slab_len()..(r + 1) * part.slab_len()].copy_from_slice(&b[r * n + x0 * plane..r * n + x1 * plane]);
            }
            let mut t = vec![0.0; m * part.forward_len()];
            part.forward(&slab, &mut t, m).unwrap();
            let (f0, f1) = part.free_planes();
            let per = nf[1] * rest;
            for r in 0..m {
                for i in f0..f1 {
                    let src = (r * (f1 - f0) + i - f0) * per;
                    let dst = (r * nf[0] + i) * per;
                    global[dst..dst + per].copy_from_slice(&t[src..src + per]);
                }
            }
        }
        let mut solved = global.clone();
        for (part, &(y0, y1)) in parts.iter().zip(&modes) {
            let w = (y1 - y0) * rest;
            let mut mine = vec![0.0; m * nf[0] * w];
            for r in 0..m {
                for i in 0..nf[0] {
                    let src = ((r * nf[0] + i) * nf[1] + y0) * rest;
                    mine[(r * nf[0] + i) * w..(r * nf[0] + i + 1) * w].copy_from_slice(&global[src..src + w]);
                }
            }
            let mut out = vec![0.0; mine.len()];
            part.lines(&mine, &mut out, m).unwrap();
            for r in 0..m {
                for i in 0..nf[0] {
                    let dst = ((r * nf[0] + i) * nf[1] + y0) * rest;
                    solved[dst..dst + w].copy_from_slice(&out[(r * nf[0] + i) * w..(r * nf[0] + i + 1) * w]);
                }
            }
        }
        let scale = x.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        for part in &parts {
            let (x0, x1) = part.planes();
            let (f0, f1) = part.free_planes();
            let per = nf[1] * rest;
            let mut t = vec![0.0; m * part.forward_len()];
            for r in 0..m {
                for i in f0..f1 {
                    let dst = (r * (f1 - f0) + i - f0) * per;
                    let src = (r * nf[0] + i) * per;
                    t[dst..dst + per].copy_from_slice(&solved[src..src + per]);
                }
            }
            let mut slab = vec![0.0; m * part.slab_len()];
            part.backward(&mut t, &mut slab, m).unwrap();
            for r in 0..m {
                for (j, v) in slab[r * part.slab_len()..(r + 1) * part.slab_len()].iter().enumerate() {
                    let want = x[r * n + x0 * plane + j];
                    assert!((v - want).abs() <= 1e-12 * scale, "rank slab {x0}..{x1}, row {r}, node {j}: {v} != {want}");
                }
            }
        }
    }

    #[test]
    fn slabs_solve_as_one_process() {
        let g2 = Grid::new(&[0.0, 0.0], &[2.0, 1.0], &[6, 4], 2).unwrap();
        check(&g2, &[[D, D], [D, N]], 3.0, 0.7, &[0, 4, 9, 13], 2);
        check(&g2, &[[N, N], [N, N]], 0.0, 1.0, &[0, 6, 13], 1); // singular: zero mean
        check(&g2, &[[D, D], [D, D]], 2.0, 0.0, &[0, 2, 13], 2); // pure mass
        let g3 = Grid::new(&[0.0, 0.0, 0.0], &[1.0, 1.5, 1.0], &[4, 3, 3], 2).unwrap();
        check(&g3, &[[D, D], [N, D], [D, D]], 5.0, 0.3, &[0, 4, 9], 3);
        check(&g3, &[[N, N], [N, N], [N, N]], 0.0, 1.0, &[0, 2, 4, 6, 9], 1);
        check(&g3, &[[D, D], [D, D], [D, D]], 1.0, 0.0, &[0, 5, 9], 3);
        let q1 = Grid::new(&[0.0, 0.0, 0.0], &[1.0, 1.0, 1.0], &[5, 4, 3], 1).unwrap();
        check(&q1, &[[N, D], [N, N], [N, N]], 0.0, 1.0, &[0, 3, 6], 1);
    }

    #[test]
    fn bad_slabs_are_errors() {
        let g = Grid::new(&[0.0, 0.0], &[1.0, 1.0], &[4, 4], 1).unwrap();
        assert!(SlabFastDiag::new(&g, &[[D, D], [D, D]], 1.0, 1.0, (3, 3), (0, 1)).is_err());
        assert!(SlabFastDiag::new(&g, &[[D, D], [D, D]], 1.0, 1.0, (0, 6), (0, 1)).is_err());
        assert!(SlabFastDiag::new(&g, &[[D, D], [D, D]], 1.0, 1.0, (0, 5), (2, 9)).is_err());
        let s = SlabFastDiag::new(&g, &[[D, D], [D, D]], 1.0, 1.0, (0, 5), (0, 3)).unwrap();
        let mut t = vec![0.0; 3];
        assert!(s.forward(&[0.0; 4], &mut t, 1).is_err());
    }
}
