//! afsi-core: the coupling core of afsi, in pure Rust.
//!
//! * [`Grid`]: the background box grid and the lattice of its velocity DoF points;
//! * [`DofMap`]: from a finite-element back end's DoF coordinates to lattice slots;
//! * [`Kernel`]: regularized delta kernels (linear, IB_3, IB_4, IB_6, B-splines);
//! * [`Plan`], [`spread`], [`interpolate`]: force spreading and velocity interpolation, exact
//!   adjoints of each other, rayon-parallel and deterministic for any thread count;
//! * [`FastDiag`]: exact structured-grid solves of `(alpha M + beta K) x = b` by fast diagonalization;
//! * [`Kron`]: Kronecker products of banded 1D operators on lattice tensors (the fluid's matrix-free
//!   mass, divergence and quadrature operators);
//! * [`convection`], [`skew_convection`]: the matrix-free, sum-factorized convection load of Q_k
//!   lattice fields, in convective and skew-symmetric form;
//! * [`SolidAssembly`]: the Lagrangian solid's element loop (deformation gradient, nodal forces,
//!   the tangent into a fixed CSR pattern, the mean-dilatation penalty), deterministic in parallel;
//! * [`combine`]: the fluid step's array arithmetic in one parallel pass;
//! * [`SymmetricFactor`]: sparse symmetric indefinite direct solves on a fixed pattern (faer's
//!   supernodal Bunch-Kaufman `L B L^T`), for the solid's Newton systems.
//!
//! The core knows nothing of Python or of finite-element libraries: back ends hand it flat arrays.

#![warn(missing_docs)]

/// Runs `$body` with `$K` the kernel type and `$W` its width for a runtime [`Kernel`].
macro_rules! with_kernel {
    ($kernel:expr, |$K:ident, $W:ident| $body:expr) => {{
        use $crate::kernel::*;
        match $kernel {
            Kernel::Linear => {
                type $K = Linear;
                const $W: usize = 2;
                $body
            }
            Kernel::Ib3 => {
                type $K = Ib3;
                const $W: usize = 3;
                $body
            }
            Kernel::Ib4 => {
                type $K = Ib4;
                const $W: usize = 4;
                $body
            }
            Kernel::Ib6 => {
                type $K = Ib6;
                const $W: usize = 6;
                $body
            }
            Kernel::BSpline3 => {
                type $K = BSpline3;
                const $W: usize = 3;
                $body
            }
            Kernel::BSpline4 => {
                type $K = BSpline4;
                const $W: usize = 4;
                $body
            }
        }
    }};
}

/// Runs `$body` monomorphized for dimension `$D` (2, 3), kernel `$K` of width `$W`, and `$NC`
/// components (1, 2, 3).
macro_rules! dispatch {
    ($dim:expr, $kernel:expr, $nc:expr, |$D:ident, $W:ident, $K:ident, $NC:ident| $body:expr) => {
        match ($dim, $nc) {
            (2, 1) => dispatch!(@k 2, 1, $kernel, $D, $W, $K, $NC, $body),
            (2, 2) => dispatch!(@k 2, 2, $kernel, $D, $W, $K, $NC, $body),
            (2, 3) => dispatch!(@k 2, 3, $kernel, $D, $W, $K, $NC, $body),
            (3, 1) => dispatch!(@k 3, 1, $kernel, $D, $W, $K, $NC, $body),
            (3, 2) => dispatch!(@k 3, 2, $kernel, $D, $W, $K, $NC, $body),
            (3, 3) => dispatch!(@k 3, 3, $kernel, $D, $W, $K, $NC, $body),
            (d, n) => unreachable!("dimension {d} with {n} components"),
        }
    };
    (@k $d:literal, $n:literal, $kernel:expr, $D:ident, $W:ident, $K:ident, $NC:ident, $body:expr) => {{
        const $D: usize = $d;
        const $NC: usize = $n;
        with_kernel!($kernel, |$K, $W| $body)
    }};
}

mod convection;
mod coupling;
mod dofmap;
mod error;
pub mod fastdiag;
mod grid;
pub mod kernel;
pub mod solid;
pub mod sparse;
pub mod tensor;

pub use convection::{convection, skew_convection};
pub use coupling::Plan;
pub use dofmap::DofMap;
pub use error::CoreError;
pub use fastdiag::{Boundary, FastDiag};
pub use grid::{Grid, DEFAULT_LOCATE_TOL};
pub use kernel::{Kernel, ALL_KERNELS};
pub use solid::{Dilatation, Inverted, SolidAssembly};
pub use sparse::SymmetricFactor;
pub use tensor::{Banded, Kron};

/// `out = a out - b (c_0 x_0 + c_1 x_1 + ...) + plus`, element by element: the fluid step's
/// right-hand side and correction in one parallel pass over the arrays (the same operations in
/// the same order as the separate array statements, so the same bits). The sum runs left to
/// right; without terms the `b` part is left out, without `plus` that one.
pub fn combine(out: &mut [f64], a: f64, b: f64, terms: &[(f64, &[f64])], plus: Option<&[f64]>) -> Result<(), CoreError> {
    use rayon::prelude::*;
    let n = out.len();
    if let Some(bad) = terms.iter().map(|t| t.1.len()).chain(plus.map(|p| p.len())).find(|&m| m != n) {
        return Err(CoreError::Shape(format!("combine: arrays of {bad} and {n} values")));
    }
    const CHUNK: usize = 1 << 14;
    out.par_chunks_mut(CHUNK).enumerate().for_each(|(c, o)| {
        let r = c * CHUNK..c * CHUNK + o.len();
        let xs: Vec<(f64, &[f64])> = terms.iter().map(|&(w, x)| (w, &x[r.clone()])).collect();
        let p = plus.map(|p| &p[r.clone()]);
        for (i, v) in o.iter_mut().enumerate() {
            let mut y = *v * a;
            if let Some(((w0, x0), rest)) = xs.split_first() {
                let mut s = w0 * x0[i];
                for (w, x) in rest {
                    s += w * x[i];
                }
                y -= s * b;
            }
            if let Some(p) = p {
                y += p[i];
            }
            *v = y;
        }
    });
    Ok(())
}

/// `out = scale x^T` for the row-major `rows x cols` array `x` (`out` row-major `cols x rows`), in
/// parallel: between the fluid's component-major velocity fields (`dim x n`) and the coupling's
/// node-major lattice values (`n x dim`), scaled on the way where a load needs it.
pub fn transpose(x: &[f64], rows: usize, cols: usize, scale: f64, out: &mut [f64]) -> Result<(), CoreError> {
    use rayon::prelude::*;
    if x.len() != rows * cols || out.len() != rows * cols {
        return Err(CoreError::Shape(format!("transpose: {rows} x {cols} needs {} values, got {} and {}", rows * cols, x.len(), out.len())));
    }
    const CHUNK: usize = 1 << 14;
    out.par_chunks_mut(CHUNK).enumerate().for_each(|(c, o)| {
        // Output entry f = j * rows + i is x[i][j]; walk (j, i) from the chunk's first entry.
        let f0 = c * CHUNK;
        let (mut j, mut i) = (f0 / rows, f0 % rows);
        for v in o.iter_mut() {
            *v = scale * x[i * cols + j];
            i += 1;
            if i == rows {
                (i, j) = (0, j + 1);
            }
        }
    });
    Ok(())
}

/// `max |x_i|` in one parallel pass (0 for no values); NaN when any value is NaN, so that a finite
/// result also says that every value is finite: the run's guards ask both of each step's velocity.
pub fn max_abs(x: &[f64]) -> f64 {
    use rayon::prelude::*;
    // A NaN propagates: `f64::max` would drop it, so it is tested for.
    let fold = |m: f64, v: f64| if m.is_nan() || v.is_nan() { f64::NAN } else { m.max(v.abs()) };
    x.par_chunks(1 << 14).map(|c| c.iter().fold(0.0, |m, &v| fold(m, v))).reduce(|| 0.0, fold)
}

/// Interpolates the lattice field `u` (`num_nodes * k`, node-major) to the points
/// (`m * dim` coordinates): `m * k` values. Sorts the points; use a [`Plan`] to reuse the sort.
pub fn interpolate(grid: &Grid, kernel: Kernel, u: &[f64], k: usize, points: &[f64]) -> Result<Vec<f64>, CoreError> {
    Plan::new(grid, kernel, points)?.interpolate(u, k)
}

/// Spreads the point values `f` (`m * k`) at the points (`m * dim` coordinates) to a lattice
/// density, `num_nodes * k` values. Sorts the points; use a [`Plan`] to reuse the sort.
pub fn spread(grid: &Grid, kernel: Kernel, f: &[f64], k: usize, points: &[f64]) -> Result<Vec<f64>, CoreError> {
    Plan::new(grid, kernel, points)?.spread(f, k)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn transpose_both_ways_scaled() {
        for (rows, cols) in [(3, 40_000), (40_001, 3), (1, 5), (7, 1), (0, 4)] {
            let x: Vec<f64> = (0..rows * cols).map(|v| v as f64).collect();
            let mut t = vec![f64::NAN; rows * cols];
            transpose(&x, rows, cols, 0.5, &mut t).unwrap();
            for i in 0..rows {
                for j in 0..cols {
                    assert_eq!(t[j * rows + i], 0.5 * x[i * cols + j]);
                }
            }
        }
        assert!(transpose(&[1.0; 6], 2, 3, 1.0, &mut [0.0; 5]).is_err());
    }

    #[test]
    fn max_abs_of_values_and_of_a_nan() {
        let mut x: Vec<f64> = (0..100_000).map(|i| ((i * 37) % 1001) as f64 - 500.0).collect();
        x[77_777] = -812.5;
        assert_eq!(max_abs(&x), 812.5);
        assert_eq!(max_abs(&[]), 0.0);
        x[99_999] = f64::NAN;
        assert!(max_abs(&x).is_nan());
        x[99_999] = f64::NEG_INFINITY;
        assert_eq!(max_abs(&x), f64::INFINITY);
    }
}
