//! Kronecker products of banded 1D operators, applied to C-order lattice tensors.
//!
//! On a uniform box grid every finite-element operator of the fluid that the fast path needs is a
//! sum of Kronecker products of 1D matrices: the Q_k mass `Mx (x) My (x) Mz`, the divergence blocks
//! `Dx (x) Ny (x) Nz` (Q1 test, Q2 trial), the maps from nodal values to values or derivatives at
//! tensor Gauss points, and so on. Each 1D factor is banded (a row couples to the nodes of one or
//! two elements). [`Kron::apply`] applies `A_0 (x) A_1 (x) ... ` one axis at a time, so a product
//! costs `O(width)` per entry and axis instead of the `O(width^dim)` of the assembled sparse matrix,
//! and it is rayon-parallel over output rows.
//!
//! A factor whose rows are full (the 1D inverse mass times a 1D gradient, which the projection's
//! velocity correction is a product of) is applied by dense matrix products instead.
//!
//! The 1D matrices come from the back end (assembled by the finite-element library on a 1D mesh);
//! this module only knows their entries.

use crate::error::CoreError;
use faer::MatRef;
use rayon::prelude::*;

/// Columns from which a factor with full rows is applied by dense matrix products (faer's) rather
/// than row by row: a product of the inverse mass with the gradient along an axis, say.
const DENSE: usize = 16;

/// A 1D operator whose row `i` has its nonzeros in columns `first[i] .. first[i] + width`.
#[derive(Debug, Clone, PartialEq)]
pub struct Banded {
    rows: usize,
    cols: usize,
    width: usize,
    first: Vec<usize>,
    /// `vals[i * width + w]` is the entry at column `first[i] + w`.
    vals: Vec<f64>,
}

impl Banded {
    /// From compressed sparse rows (`indptr` of `rows + 1` offsets, column `indices`, `data`).
    /// The band of a row is the range of its columns; explicit zeros are allowed.
    pub fn from_csr(rows: usize, cols: usize, indptr: &[usize], indices: &[usize], data: &[f64]) -> Result<Banded, CoreError> {
        if indptr.len() != rows + 1
            || indices.len() != data.len()
            || indptr.last().copied() != Some(indices.len())
            || indptr.windows(2).any(|w| w[0] > w[1])
        {
            return Err(CoreError::Shape(format!(
                "banded operator: inconsistent CSR arrays for {rows} rows ({} offsets, {} indices, {} values)",
                indptr.len(),
                indices.len(),
                data.len()
            )));
        }
        if let Some(&c) = indices.iter().find(|&&c| c >= cols) {
            return Err(CoreError::Shape(format!("banded operator: column {c} out of range for {cols} columns")));
        }
        let range = |i: usize| {
            let cs = &indices[indptr[i]..indptr[i + 1]];
            (cs.iter().copied().min().unwrap_or(0), cs.iter().copied().max().map_or(0, |m| m + 1))
        };
        let width = (0..rows).map(range).map(|(lo, hi)| hi.saturating_sub(lo)).max().unwrap_or(0);
        let mut first = Vec::with_capacity(rows);
        let mut vals = vec![0.0; rows * width];
        for i in 0..rows {
            // Keep the band inside the columns: shift it left at the last columns.
            let f = range(i).0.min(cols.saturating_sub(width));
            first.push(f);
            for k in indptr[i]..indptr[i + 1] {
                vals[i * width + indices[k] - f] += data[k];
            }
        }
        Ok(Banded { rows, cols, width, first, vals })
    }

    /// Whether the rows are full and applied by matrix products (see [`Banded::apply_axis`]).
    fn is_dense(&self) -> bool {
        self.width == self.cols && self.cols >= DENSE
    }

    /// Number of rows (the output extent).
    pub fn rows(&self) -> usize {
        self.rows
    }
    /// Number of columns (the input extent).
    pub fn cols(&self) -> usize {
        self.cols
    }

    /// `output = A . input` along `axis` of the C-order tensor `input` with extents `dims`
    /// (`dims[axis] == cols`); `output` has `dims[axis]` replaced by `rows`.
    fn apply_axis(&self, input: &[f64], dims: &[usize], axis: usize, output: &mut [f64]) {
        if self.is_dense() {
            // A full matrix (every row's band the whole row, so every `first` is 0): its rows are
            // a row-major dense matrix, applied as matrix products.
            let a = MatRef::from_row_major_slice(&self.vals, self.rows, self.cols);
            crate::fastdiag::contract(input, output, dims, axis, a);
            return;
        }
        let pre: usize = dims[..axis].iter().product();
        let post: usize = dims[axis + 1..].iter().product();
        let (n, m) = (self.cols, self.rows);
        debug_assert_eq!(input.len(), pre * n * post);
        debug_assert_eq!(output.len(), pre * m * post);
        // Tasks of about 8k output values: runs of whole output rows (pi, i), flat r = pi * m + i.
        let rows_per_task = (8192 / post.max(1)).max(1);
        output.par_chunks_mut(rows_per_task * post).enumerate().for_each(|(t, out)| self.task(input, post, t * rows_per_task, out));
    }

    /// One task's output rows from flat row `r0` on, compiled for the widest vectors the
    /// processor has (detected at run time; without fused multiply-adds, so the same operations
    /// in the same order and the same bits whichever runs).
    fn task(&self, input: &[f64], post: usize, r0: usize, out: &mut [f64]) {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                #[target_feature(enable = "avx512f")]
                unsafe fn wider(b: &Banded, input: &[f64], post: usize, r0: usize, out: &mut [f64]) {
                    b.rows_from(input, post, r0, out)
                }
                // SAFETY: the processor has AVX-512F (checked just above).
                return unsafe { wider(self, input, post, r0, out) };
            }
            if std::arch::is_x86_feature_detected!("avx2") {
                #[target_feature(enable = "avx2")]
                unsafe fn wide(b: &Banded, input: &[f64], post: usize, r0: usize, out: &mut [f64]) {
                    b.rows_from(input, post, r0, out)
                }
                // SAFETY: the processor has AVX2 (checked just above).
                return unsafe { wide(self, input, post, r0, out) };
            }
        }
        self.rows_from(input, post, r0, out)
    }

    #[inline(always)]
    fn rows_from(&self, input: &[f64], post: usize, r0: usize, out: &mut [f64]) {
        let (n, m, w) = (self.cols, self.rows, self.width);
        let (mut pi, mut i) = (r0 / m, r0 % m);
        if post == 1 {
            for o in out.iter_mut() {
                let at = pi * n + self.first[i];
                *o = self.vals[i * w..(i + 1) * w].iter().zip(&input[at..at + w]).map(|(a, x)| a * x).sum();
                i += 1;
                if i == m {
                    (pi, i) = (pi + 1, 0);
                }
            }
            return;
        }
        for row in out.chunks_mut(post) {
            let at = pi * n + self.first[i];
            row.fill(0.0);
            for (k, &a) in self.vals[i * w..(i + 1) * w].iter().enumerate() {
                if a != 0.0 {
                    let x = &input[(at + k) * post..(at + k + 1) * post];
                    for (o, &xv) in row.iter_mut().zip(x) {
                        *o += a * xv;
                    }
                }
            }
            i += 1;
            if i == m {
                (pi, i) = (pi + 1, 0);
            }
        }
    }
}

/// The Kronecker product `A_0 (x) A_1 (x) ...` of banded 1D operators, one per axis, acting on C-order
/// tensors with extents `A_a.cols()` (input) and `A_a.rows()` (output).
#[derive(Debug)]
pub struct Kron {
    factors: Vec<Banded>,
    scratch: std::sync::Mutex<(Vec<f64>, Vec<f64>)>,
}

impl Kron {
    /// The product of the factors, axis 0 first.
    pub fn new(factors: Vec<Banded>) -> Result<Kron, CoreError> {
        if factors.is_empty() {
            return Err(CoreError::Shape("Kronecker operator: needs at least one factor".into()));
        }
        Ok(Kron { factors, scratch: Default::default() })
    }
    /// Length of an input vector.
    pub fn input_len(&self) -> usize {
        self.factors.iter().map(Banded::cols).product()
    }
    /// Length of an output vector.
    pub fn output_len(&self) -> usize {
        self.factors.iter().map(Banded::rows).product()
    }

    /// `y = (A_0 (x) A_1 (x) ...) x`.
    pub fn apply(&self, x: &[f64], y: &mut [f64]) -> Result<(), CoreError> {
        if x.len() != self.input_len() || y.len() != self.output_len() {
            return Err(CoreError::Shape(format!(
                "Kronecker operator: input and output must have {} and {} values, got {} and {}",
                self.input_len(),
                self.output_len(),
                x.len(),
                y.len()
            )));
        }
        if y.is_empty() {
            return Ok(());
        }
        if x.is_empty() {
            y.fill(0.0); // a product with an empty input: every output sum is empty
            return Ok(());
        }
        if self.factors.len() >= 2 && self.factors.iter().all(|f| !f.is_dense()) {
            self.apply_by_planes(x, y);
            return Ok(());
        }
        let mut dims: Vec<usize> = self.factors.iter().map(Banded::cols).collect();
        let d = dims.len();
        // Two scratch tensors, kept between calls: fresh large allocations cost a page fault per
        // page, which on this kind of virtual machine is slower than the product itself.
        let mut scratch = self.scratch.lock().unwrap_or_else(|e| e.into_inner());
        let (s0, s1) = &mut *scratch;
        let mut src_is_x = true;
        for (a, f) in self.factors.iter().enumerate() {
            let mut out_dims = dims.clone();
            out_dims[a] = f.rows();
            let len: usize = out_dims.iter().product();
            if a + 1 == d {
                f.apply_axis(if src_is_x { x } else { s0 }, &dims, a, y);
            } else {
                s1.resize(len, 0.0);
                f.apply_axis(if src_is_x { x } else { s0 }, &dims, a, &mut s1[..len]);
                std::mem::swap(s0, s1);
                s0.truncate(len);
                src_is_x = false;
            }
            dims = out_dims;
        }
        Ok(())
    }
}

impl Kron {
    /// [`Kron::apply`] one output plane of axis 0 at a time: the plane from the input planes its
    /// row of `A_0` touches, then the other factors within it while it is in cache, so that the
    /// data crosses memory about once instead of once per axis. The operations and their order
    /// are those of the axis-by-axis passes (the same bits); the planes run in parallel.
    fn apply_by_planes(&self, x: &[f64], y: &mut [f64]) {
        let (a0, rest) = self.factors.split_first().expect("two factors or more");
        let plane_in: usize = rest.iter().map(Banded::cols).product();
        let plane_out: usize = rest.iter().map(Banded::rows).product();
        y.par_chunks_mut(plane_out).enumerate().for_each_init(
            || (Vec::new(), Vec::new()),
            |(t, u), (i0, yp)| {
                t.resize(plane_in, 0.0);
                a0.task(x, plane_in, i0, &mut t[..plane_in]);
                let mut dims: Vec<usize> = rest.iter().map(Banded::cols).collect();
                for (a, f) in rest.iter().enumerate() {
                    let post: usize = dims[a + 1..].iter().product();
                    dims[a] = f.rows();
                    if a + 1 == rest.len() {
                        f.task(t, post, 0, yp);
                    } else {
                        let len: usize = dims.iter().product();
                        u.resize(len, 0.0);
                        f.task(t, post, 0, &mut u[..len]);
                        std::mem::swap(t, u);
                        t.truncate(len);
                    }
                }
            },
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A dense matrix as CSR with all entries stored (zeros included where `keep_zeros`).
    fn csr(a: &[Vec<f64>], keep_zeros: bool) -> (usize, usize, Vec<usize>, Vec<usize>, Vec<f64>) {
        let (r, c) = (a.len(), a[0].len());
        let mut indptr = vec![0];
        let (mut idx, mut val) = (vec![], vec![]);
        for row in a {
            for (j, &v) in row.iter().enumerate() {
                if v != 0.0 || keep_zeros {
                    idx.push(j);
                    val.push(v);
                }
            }
            indptr.push(idx.len());
        }
        (r, c, indptr, idx, val)
    }

    fn banded(a: &[Vec<f64>]) -> Banded {
        let (r, c, p, i, v) = csr(a, false);
        Banded::from_csr(r, c, &p, &i, &v).unwrap()
    }

    fn pseudo(r: usize, c: usize, seed: usize, band: usize) -> Vec<Vec<f64>> {
        (0..r)
            .map(|i| {
                (0..c)
                    .map(
                        |j| {
                            if (j as isize - (i * c / r) as isize).unsigned_abs() <= band {
                                ((i * 31 + j * 17 + seed) % 13) as f64 - 6.0
                            } else {
                                0.0
                            }
                        },
                    )
                    .collect()
            })
            .collect()
    }

    /// The operator of `mats` applied against the dense Kronecker product's sums.
    fn check_against_dense(mats: &[Vec<Vec<f64>>]) {
        let dims: Vec<(usize, usize)> = mats.iter().map(|m| (m.len(), m[0].len())).collect();
        let op = Kron::new(mats.iter().map(|m| banded(m)).collect()).unwrap();
        let nin = op.input_len();
        let x: Vec<f64> = (0..nin).map(|i| ((i * 7) % 11) as f64 - 5.0).collect();
        let mut y = vec![f64::NAN; op.output_len()];
        op.apply(&x, &mut y).unwrap();
        // Dense: y[I] = sum_J prod_a A_a[I_a, J_a] x[J].
        let rows: Vec<usize> = dims.iter().map(|d| d.0).collect();
        let cols: Vec<usize> = dims.iter().map(|d| d.1).collect();
        let unflat = |mut f: usize, ext: &[usize]| {
            let mut idx = vec![0; ext.len()];
            for a in (0..ext.len()).rev() {
                idx[a] = f % ext[a];
                f /= ext[a];
            }
            idx
        };
        for (oi, &yv) in y.iter().enumerate() {
            let io = unflat(oi, &rows);
            let want: f64 = (0..nin)
                .map(|ji| {
                    let jo = unflat(ji, &cols);
                    (0..dims.len()).map(|a| mats[a][io[a]][jo[a]]).product::<f64>() * x[ji]
                })
                .sum();
            assert!((yv - want).abs() < 1e-12 * (1.0 + want.abs()), "{dims:?} at {oi}: {yv} vs {want}");
        }
    }

    #[test]
    fn matches_the_dense_kronecker_product() {
        for dims in [vec![(5, 7), (4, 3)], vec![(3, 3), (6, 4), (2, 5)], vec![(9, 9)]] {
            let mats: Vec<Vec<Vec<f64>>> = dims.iter().enumerate().map(|(s, &(r, c))| pseudo(r, c, s, 1)).collect();
            check_against_dense(&mats);
        }
    }

    #[test]
    fn full_factors_applied_as_matrix_products_match_too() {
        // Full rows of DENSE or more columns go through faer's products, on every axis position
        // (first, middle, last), growing and shrinking, one with a row of zeros (a Dirichlet row).
        for dims in [vec![(20, 17), (3, 18), (18, 16)], vec![(4, 3), (16, 24), (2, 2)], vec![(33, 17)]] {
            let mut mats: Vec<Vec<Vec<f64>>> = dims.iter().enumerate().map(|(s, &(r, c))| pseudo(r, c, s, usize::MAX / 2)).collect();
            mats[0][1].iter_mut().for_each(|v| *v = 0.0);
            // every entry nonzero but that row (the pattern's zeros are 6 - 6 at some entries)
            for m in mats.iter_mut() {
                for (i, row) in m.iter_mut().enumerate() {
                    for v in row.iter_mut() {
                        if *v == 0.0 && i != 1 {
                            *v = 0.5;
                        }
                    }
                }
            }
            check_against_dense(&mats);
        }
    }

    #[test]
    fn bands_at_the_last_columns_and_explicit_zeros() {
        // Row widths differ (2 and 3); the last row's band would run past the last column.
        let a = vec![vec![1.0, 2.0, 0.0, 0.0], vec![0.0, 3.0, 4.0, 5.0], vec![0.0, 0.0, 0.0, 6.0]];
        let b = banded(&a);
        assert_eq!(b.width, 3);
        assert!(b.first.iter().all(|&f| f + b.width <= 4));
        let (r, c, p, i, v) = csr(&a, true);
        assert_eq!(Banded::from_csr(r, c, &p, &i, &v).unwrap().vals.iter().sum::<f64>(), 21.0);
        let op = Kron::new(vec![b]).unwrap();
        let mut y = vec![0.0; 3];
        op.apply(&[1.0, 1.0, 1.0, 1.0], &mut y).unwrap();
        assert_eq!(y, vec![3.0, 12.0, 6.0]);
    }

    #[test]
    fn bad_input_is_an_error() {
        assert!(Banded::from_csr(2, 2, &[0, 1], &[0], &[1.0]).is_err());
        assert!(Banded::from_csr(1, 2, &[0, 1], &[2], &[1.0]).unwrap_err().to_string().contains("column 2"));
        assert!(Banded::from_csr(1, 2, &[0, 2], &[0], &[1.0]).is_err());
        assert!(Kron::new(vec![]).is_err());
        let op = Kron::new(vec![banded(&[vec![1.0, 0.0], vec![0.0, 1.0]])]).unwrap();
        assert!(op.apply(&[1.0], &mut [0.0; 2]).unwrap_err().to_string().contains("2 and 2"));
    }
}
