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
