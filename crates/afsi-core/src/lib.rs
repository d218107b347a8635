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
pub mod slab;
pub mod solid;
pub mod sparse;
pub mod tensor;

pub use convection::{convection, convection_with_cells, skew_convection};
pub use coupling::Plan;
pub use dofmap::DofMap;
pub use error::CoreError;
pub use fastdiag::{Boundary, FastDiag};
pub use grid::{Grid, DEFAULT_LOCATE_TOL};
pub use kernel::{Kernel, ALL_KERNELS};
pub use slab::SlabFastDiag;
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

/// Clears the upper halves of this thread's vector registers (`vzeroupper`) where the processor
/// has AVX. Code with wide vectors that returns without doing so (faer's matrix kernels, on the
/// rayon threads) leaves them dirty, and then every legacy-SSE instruction on that thread waits
/// on them: the materials' LLVM kernels ran 4x slower on the threads after a fast-diagonalization
/// solve. Called after faer's work and before foreign kernels.
pub fn clean_upper_state() {
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx")]
        unsafe fn zeroupper() {
            std::arch::x86_64::_mm256_zeroupper();
        }
        if std::arch::is_x86_feature_detected!("avx") {
            // SAFETY: the processor has AVX (checked above).
            unsafe { zeroupper() };
        }
    }
}

/// A compiled pointwise function, `f(out, in, user)`: reads one point's inputs from `in`, writes
/// its outputs to `out` (a symengine LLVM kernel through its C trampoline, as the materials
/// compile their stress and tangent).
pub type PointFn = unsafe extern "C" fn(*mut f64, *const f64, *mut std::ffi::c_void);

/// `f` at every point: `inputs` row-major `n x nin`; a point's outputs, `sizes[0] + sizes[1] +
/// ...` values in a row, go to `outs[k]` (row-major `n x sizes[k]`) in turn. The points run in
/// parallel (each is independent: the results are those of one call per point in order).
///
/// # Safety
/// `f` must read at most `nin` values through `in` and write at most `sum(sizes)` through `out`,
/// touch nothing else but what `user` points to, and be safe to call from several threads at once.
pub unsafe fn pointwise(f: PointFn, user: usize, inputs: &[f64], nin: usize, outs: &mut [&mut [f64]], sizes: &[usize]) -> Result<(), CoreError> {
    use rayon::prelude::*;
    let n = inputs.len().checked_div(nin).unwrap_or(0);
    if nin == 0 || inputs.len() % nin != 0 || outs.len() != sizes.len() || outs.iter().zip(sizes).any(|(o, &k)| o.len() != n * k) {
        return Err(CoreError::Shape(format!("pointwise: {} inputs of {nin} a point and outputs of {sizes:?} a point do not agree", inputs.len())));
    }
    let nout: usize = sizes.iter().sum();
    const CHUNK: usize = 256;
    // Per chunk of points, its rows of every output.
    let mut parts: Vec<Vec<&mut [f64]>> = (0..n.div_ceil(CHUNK)).map(|_| Vec::with_capacity(outs.len())).collect();
    for (o, &k) in outs.iter_mut().zip(sizes) {
        if k == 0 {
            parts.iter_mut().for_each(|part| part.push(&mut []));
            continue;
        }
        for (part, rows) in parts.iter_mut().zip(o.chunks_mut(k * CHUNK)) {
            part.push(rows);
        }
    }
    parts.into_par_iter().enumerate().for_each(|(c, mut part)| {
        clean_upper_state();
        let mut row = vec![0.0; nout];
        let points = CHUNK.min(n - c * CHUNK);
        for p in 0..points {
            let at = (c * CHUNK + p) * nin;
            // SAFETY: the caller's contract; `row` holds one point's nout outputs, `inputs[at..]`
            // its nin inputs.
            unsafe { f(row.as_mut_ptr(), inputs[at..at + nin].as_ptr(), user as *mut std::ffi::c_void) };
            let mut r = 0;
            for (rows, &k) in part.iter_mut().zip(sizes) {
                rows[p * k..(p + 1) * k].copy_from_slice(&row[r..r + k]);
                r += k;
            }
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
    // Eight running maxima and a NaN flag per chunk, branch-free so that the loop vectorizes
    // (`f64::max` drops a NaN, so it is flagged apart).
    let chunk = |c: &[f64]| {
        let (mut m, mut nan) = ([0.0f64; 8], [false; 8]);
        let mut lanes = c.chunks_exact(8);
        for v in &mut lanes {
            for l in 0..8 {
                m[l] = m[l].max(v[l].abs());
                nan[l] |= v[l].is_nan();
            }
        }
        let mut r = m.iter().fold(0.0f64, |a, &b| a.max(b));
        for &v in lanes.remainder() {
            r = r.max(v.abs());
        }
        if nan.iter().any(|&b| b) || lanes.remainder().iter().any(|v| v.is_nan()) {
            f64::NAN
        } else {
            r
        }
    };
    let join = |a: f64, b: f64| if a.is_nan() || b.is_nan() { f64::NAN } else { a.max(b) };
    x.par_chunks(1 << 14).map(chunk).reduce(|| 0.0, join)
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

    unsafe extern "C" fn sum_and_product(out: *mut f64, inp: *const f64, user: *mut std::ffi::c_void) {
        let (a, b) = (*inp, *inp.add(1));
        *out = a + b + *(user as *const f64);
        *out.add(1) = a * b;
    }

    #[test]
    fn pointwise_calls_the_function_at_every_point() {
        let n = 10_000;
        let x: Vec<f64> = (0..2 * n).map(|v| v as f64).collect();
        let (mut y0, mut y1) = (vec![f64::NAN; n], vec![f64::NAN; n]);
        let offset = 0.5f64;
        unsafe { pointwise(sum_and_product, &offset as *const f64 as usize, &x, 2, &mut [&mut y0, &mut y1], &[1, 1]) }.unwrap();
        for p in 0..n {
            assert_eq!((y0[p], y1[p]), (x[2 * p] + x[2 * p + 1] + 0.5, x[2 * p] * x[2 * p + 1]));
        }
        let mut both = vec![f64::NAN; 2 * n];
        unsafe { pointwise(sum_and_product, &offset as *const f64 as usize, &x, 2, &mut [&mut both], &[2]) }.unwrap();
        assert!((0..n).all(|p| both[2 * p] == y0[p] && both[2 * p + 1] == y1[p]));
        assert!(unsafe { pointwise(sum_and_product, 0, &x, 3, &mut [&mut both], &[2]) }.is_err());
        assert!(unsafe { pointwise(sum_and_product, 0, &x, 2, &mut [&mut both], &[1]) }.is_err());
    }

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
