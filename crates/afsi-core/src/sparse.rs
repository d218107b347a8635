//! Sparse symmetric (possibly indefinite) direct solves: faer's supernodal `L B L^T`
//! factorization (Bunch–Kaufman pivoting inside each supernode) after an AMD ordering.
//!
//! Made for Newton's method on a fixed sparsity pattern: the ordering and the symbolic
//! factorization are computed once from the pattern ([`SymmetricFactor::new`]); each
//! [`SymmetricFactor::factorize`] refills the numbers only. The matrices of a hyperelastic solid
//! away from equilibrium are symmetric but indefinite, where a Cholesky factorization stops; the
//! intranode pivoting keeps the factorization stable there without the fill of a general LU.
//!
//! One triangle only is read (each compressed column's entries up to its diagonal: the upper
//! triangle of a CSC matrix, the lower of a CSR one): the caller states that the matrix is
//! symmetric (and checks the residual where it may not be).

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::lblt::factor::LbltParams;
use faer::sparse::linalg::cholesky::{
    factorize_symbolic_cholesky, CholeskySymbolicParams, IntranodeLbltRef, SymbolicCholesky, SymbolicCholeskyRaw, SymmetricOrdering,
};
use faer::sparse::linalg::SupernodalThreshold;
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::{Conj, MatMut, Par, Side, Spec};

use crate::CoreError;

/// A symmetric sparse matrix's factorization on a fixed pattern (see the module docs).
#[derive(Debug)]
pub struct SymmetricFactor {
    n: usize,
    /// Upper triangle in CSC: column pointers and row indices (sorted within a column).
    col_ptr: Vec<usize>,
    row_idx: Vec<usize>,
    /// For each upper-triangle entry, its position in the caller's full pattern.
    take: Vec<usize>,
    /// Length of the caller's full pattern (checked on every refill).
    full_nnz: usize,
    values: Vec<f64>,
    symbolic: SymbolicCholesky<usize>,
    l_values: Vec<f64>,
    subdiag: Vec<f64>,
    perm_fwd: Vec<usize>,
    perm_inv: Vec<usize>,
    factored: bool,
    negative: usize,
}

fn pattern_error(msg: String) -> CoreError {
    CoreError::Shape(msg)
}

impl SymmetricFactor {
    /// Analyses the pattern of an `n x n` matrix given in compressed form (`indptr`, `indices`:
    /// CSR or CSC, the same for a symmetric pattern). Entries after the diagonal of a compressed column are ignored.
    /// The factorization runs on the calling thread: faer's parallel supernodal kernels gained
    /// nothing on the solid's Newton matrices (30,852 unknowns: 0.57 s on two threads, 0.54 s on one).
    pub fn new(n: usize, indptr: &[usize], indices: &[usize]) -> Result<Self, CoreError> {
        if indptr.len() != n + 1 || indptr[0] != 0 || indptr[n] != indices.len() || indptr.windows(2).any(|w| w[0] > w[1]) {
            return Err(pattern_error(format!(
                "sparse pattern: indptr must have n + 1 = {} nondecreasing entries from 0 to len(indices) = {}",
                n + 1,
                indices.len()
            )));
        }
        // Compressed column j (or row j: the pattern is symmetric) holds entries (i, j); keep i <= j.
        let mut col_ptr = Vec::with_capacity(n + 1);
        let mut row_idx = Vec::new();
        let mut take = Vec::new();
        col_ptr.push(0);
        let mut has_diag = vec![false; n];
        for j in 0..n {
            let mut entries: Vec<(usize, usize)> = Vec::new();
            for (p, &i) in indices.iter().enumerate().take(indptr[j + 1]).skip(indptr[j]) {
                if i >= n {
                    return Err(pattern_error(format!("sparse pattern: index {i} in column {j} is not below n = {n}")));
                }
                if i <= j {
                    entries.push((i, p));
                }
            }
            entries.sort_unstable();
            if entries.windows(2).any(|w| w[0].0 == w[1].0) {
                return Err(pattern_error(format!("sparse pattern: column {j} repeats a row index")));
            }
            if entries.last().map(|e| e.0) == Some(j) {
                has_diag[j] = true;
            }
            for (i, p) in entries {
                row_idx.push(i);
                take.push(p);
            }
            col_ptr.push(row_idx.len());
        }
        if let Some(j) = has_diag.iter().position(|d| !d) {
            return Err(pattern_error(format!("sparse pattern: no diagonal entry in row {j}")));
        }
        let sym = SymbolicSparseColMatRef::new_checked(n, n, &col_ptr, None, &row_idx);
        let params = CholeskySymbolicParams { supernodal_flop_ratio_threshold: SupernodalThreshold::FORCE_SUPERNODAL, ..Default::default() };
        let symbolic = factorize_symbolic_cholesky(sym, Side::Upper, SymmetricOrdering::Amd, params)
            .map_err(|e| CoreError::Solver(format!("sparse symbolic factorization failed: {e:?}")))?;
        let len_val = symbolic.len_val();
        let nnz = row_idx.len();
        Ok(Self {
            n,
            col_ptr,
            row_idx,
            take,
            full_nnz: indices.len(),
            values: vec![0.0; nnz],
            symbolic,
            l_values: vec![0.0; len_val],
            subdiag: vec![0.0; n],
            perm_fwd: vec![0; n],
            perm_inv: vec![0; n],
            factored: false,
            negative: 0,
        })
    }

    /// Order of the matrix.
    pub fn n(&self) -> usize {
        self.n
    }

    /// Stored entries of the factor `L` (the fill).
    pub fn factor_nnz(&self) -> usize {
        self.l_values.len()
    }

    /// Factorizes the matrix whose values `data` follow the pattern given to [`Self::new`].
    /// Fails on non-finite values or a singular matrix (a zero or non-finite pivot).
    pub fn factorize(&mut self, data: &[f64]) -> Result<(), CoreError> {
        if data.len() != self.full_nnz {
            return Err(pattern_error(format!("sparse factorization: {} values for a pattern of {}", data.len(), self.full_nnz)));
        }
        self.factored = false;
        for (v, &p) in self.values.iter_mut().zip(&self.take) {
            *v = data[p];
        }
        if let Some(k) = self.values.iter().position(|v| !v.is_finite()) {
            return Err(CoreError::Solver(format!("sparse factorization: entry {} of the matrix is not finite", self.take[k])));
        }
        let a = SparseColMatRef::new(SymbolicSparseColMatRef::new_checked(self.n, self.n, &self.col_ptr, None, &self.row_idx), &self.values);
        let params: Spec<LbltParams, f64> = Default::default();
        let req = self.symbolic.factorize_numeric_intranode_lblt_scratch::<f64>(Par::Seq, params);
        let mut buf = MemBuffer::new(req);
        let stack = MemStack::new(&mut buf);
        self.symbolic.factorize_numeric_intranode_lblt(
            &mut self.l_values,
            &mut self.subdiag,
            &mut self.perm_fwd,
            &mut self.perm_inv,
            a,
            Side::Upper,
            Par::Seq,
            stack,
            params,
        );
        crate::clean_upper_state(); // faer's kernels ran on this thread (see there)
        if self.l_values.iter().chain(&self.subdiag).any(|v| !v.is_finite()) {
            return Err(CoreError::Solver("sparse factorization: the matrix is singular (the factor is not finite)".into()));
        }
        self.negative = self.inertia()?;
        self.factored = true;
        Ok(())
    }

    /// The block diagonal `B`'s negative eigenvalues (Sylvester's inertia: the matrix's), or an
    /// error at an exactly zero pivot.
    fn inertia(&self) -> Result<usize, CoreError> {
        let mut d = vec![0.0; self.n];
        match self.symbolic.raw() {
            SymbolicCholeskyRaw::Supernodal(sym) => {
                for s in 0..sym.n_supernodes() {
                    let (start, end) = (sym.supernode_begin()[s], sym.supernode_end()[s]);
                    let ncols = end - start;
                    let nrows = ncols + sym.supernode(s).pattern().len();
                    let base = sym.col_ptr_for_val()[s];
                    for c in 0..ncols {
                        d[start + c] = self.l_values[base + c * nrows + c];
                    }
                }
            }
            // faer keeps tiny matrices simplicial (no pivoting): each column's diagonal first.
            SymbolicCholeskyRaw::Simplicial(sym) => {
                for (j, dj) in d.iter_mut().enumerate() {
                    *dj = self.l_values[sym.col_ptr()[j]];
                }
            }
        }
        let (mut k, mut negative) = (0, 0);
        while k < self.n {
            let e = if k + 1 < self.n { self.subdiag[k] } else { 0.0 };
            if e != 0.0 {
                let det = d[k] * d[k + 1] - e * e;
                if det == 0.0 {
                    return Err(CoreError::Solver(format!("sparse factorization: the matrix is singular (a zero 2x2 pivot at {k})")));
                }
                negative += if det < 0.0 {
                    1
                } else if d[k] < 0.0 {
                    2
                } else {
                    0
                };
                k += 2;
            } else {
                if d[k] == 0.0 {
                    return Err(CoreError::Solver(format!("sparse factorization: the matrix is singular (a zero pivot at {k})")));
                }
                negative += usize::from(d[k] < 0.0);
                k += 1;
            }
        }
        Ok(negative)
    }

    /// Negative eigenvalues of the last factorized matrix (0: positive definite).
    pub fn negative_eigenvalues(&self) -> usize {
        self.negative
    }

    /// Solves `A X = B` in place for `B` of `nrhs` columns stored column after column.
    pub fn solve_in_place(&self, rhs: &mut [f64], nrhs: usize) -> Result<(), CoreError> {
        if !self.factored {
            return Err(CoreError::Solver("sparse solve: no factorization (factorize failed or was not called)".into()));
        }
        if rhs.len() != self.n * nrhs {
            return Err(pattern_error(format!("sparse solve: {} values for {} right-hand sides of {}", rhs.len(), nrhs, self.n)));
        }
        let perm = unsafe { faer::perm::PermRef::new_unchecked(&self.perm_fwd, &self.perm_inv, self.n) };
        let lblt = IntranodeLbltRef::new(&self.symbolic, &self.l_values, &self.subdiag, perm);
        let req = self.symbolic.solve_in_place_scratch::<f64>(nrhs, Par::Seq);
        let mut buf = MemBuffer::new(req);
        let stack = MemStack::new(&mut buf);
        let b = MatMut::from_column_major_slice_mut(rhs, self.n, nrhs);
        lblt.solve_in_place_with_conj(Conj::No, b, Par::Seq, stack);
        crate::clean_upper_state(); // faer's kernels ran on this thread (see there)
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Dense symmetric indefinite test matrix on a banded + random pattern, as full CSR.
    fn matrix(n: usize, seed: u64) -> (Vec<usize>, Vec<usize>, Vec<f64>, Vec<f64>) {
        let mut s = seed;
        let mut rnd = move || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s % 10_000) as f64 / 5_000.0 - 1.0
        };
        let mut dense = vec![0.0; n * n];
        for i in 0..n {
            for j in i..n.min(i + 4) {
                let v = if i == j { 4.0 * rnd() } else { rnd() };
                dense[i * n + j] = v;
                dense[j * n + i] = v;
            }
            let j = (i * 7 + 3) % n;
            if j != i {
                let v = rnd();
                dense[i * n + j] += v;
                dense[j * n + i] += v;
            }
        }
        let (mut indptr, mut indices, mut data) = (vec![0], vec![], vec![]);
        for i in 0..n {
            for j in 0..n {
                if dense[i * n + j] != 0.0 || i == j {
                    indices.push(j);
                    data.push(dense[i * n + j]);
                }
            }
            indptr.push(indices.len());
        }
        (indptr, indices, data, dense)
    }

    #[test]
    fn solves_symmetric_indefinite_systems() {
        for n in [5, 60, 300] {
            let (indptr, indices, data, dense) = matrix(n, 12345 + n as u64);
            let mut f = SymmetricFactor::new(n, &indptr, &indices).unwrap();
            f.factorize(&data).unwrap();
            let x: Vec<f64> = (0..2 * n).map(|k| (k as f64 * 0.37).sin()).collect();
            let mut b = vec![0.0; 2 * n];
            for c in 0..2 {
                for i in 0..n {
                    b[c * n + i] = (0..n).map(|j| dense[i * n + j] * x[c * n + j]).sum();
                }
            }
            f.solve_in_place(&mut b, 2).unwrap();
            let err = b.iter().zip(&x).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
            assert!(err < 1e-8, "n = {n}: max error {err}");
            // The matrix is indefinite: a Cholesky factorization would stop.
            assert!((0..n).any(|i| dense[i * n + i] < 0.0));
            assert!(f.negative_eigenvalues() > 0 && f.negative_eigenvalues() < n);
        }
    }

    #[test]
    fn refactorizes_new_values_on_the_same_pattern() {
        let n = 80;
        let (indptr, indices, data, _) = matrix(n, 7);
        let mut f = SymmetricFactor::new(n, &indptr, &indices).unwrap();
        f.factorize(&data).unwrap();
        let scaled: Vec<f64> = data.iter().map(|v| 2.0 * v).collect();
        let mut b: Vec<f64> = (0..n).map(|i| i as f64).collect();
        let b0 = b.clone();
        f.solve_in_place(&mut b, 1).unwrap();
        let mut c = b0.clone();
        f.factorize(&scaled).unwrap();
        f.solve_in_place(&mut c, 1).unwrap();
        for (x, y) in b.iter().zip(&c) {
            assert!((x - 2.0 * y).abs() < 1e-9 * (1.0 + x.abs()));
        }
    }

    #[test]
    fn counts_negative_eigenvalues() {
        // diag(3, -1, 2, -5) coupled by a 2x2 block [[0, 1], [1, 0]] (eigenvalues +1, -1).
        let indptr = [0, 1, 2, 3, 4, 6, 8];
        let indices = [0, 1, 2, 3, 4, 5, 4, 5];
        let data = [3.0, -1.0, 2.0, -5.0, 0.0, 1.0, 1.0, 0.0];
        let mut f = SymmetricFactor::new(6, &indptr, &indices).unwrap();
        f.factorize(&data).unwrap();
        assert_eq!(f.negative_eigenvalues(), 3);
        let mut b = [3.0, -1.0, 2.0, -5.0, 2.0, 7.0];
        f.solve_in_place(&mut b, 1).unwrap();
        for (x, y) in b.iter().zip([1.0, 1.0, 1.0, 1.0, 7.0, 2.0]) {
            assert!((x - y).abs() < 1e-14);
        }
    }

    #[test]
    fn reports_bad_input() {
        let (indptr, indices, data, _) = matrix(10, 3);
        assert!(SymmetricFactor::new(11, &indptr, &indices).is_err());
        let mut f = SymmetricFactor::new(10, &indptr, &indices).unwrap();
        assert!(f.solve_in_place(&mut [0.0; 10], 1).is_err());
        assert!(f.factorize(&data[1..]).is_err());
        let mut bad = data.clone();
        bad[0] = f64::NAN; // row 0's first entry: the diagonal (entries below it are not read)
        assert!(f.factorize(&bad).unwrap_err().to_string().contains("not finite"));
        let zeros = vec![0.0; data.len()];
        assert!(f.factorize(&zeros).is_err());
        // A pattern without a diagonal entry in row 1.
        assert!(SymmetricFactor::new(2, &[0, 1, 1], &[0]).unwrap_err().to_string().contains("row 1"));
    }
}
