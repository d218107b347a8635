//! The convection load `((w . grad) u_c, v_i)` of Q_k fields on the uniform box lattice, matrix-free
//! by sum factorization; and its skew-symmetric form
//! `1/2 [((w . grad) u_c, v_i) - ((w . grad) v_i, u_c)]`, which does no work on `u` for any `w`.
//!
//! The velocity fields are lattice vectors (the Q_k DoF points of [`Grid`]); per element, the nodal
//! values are contracted one axis at a time with the 1D tables of the Lagrange basis (values and
//! derivatives at `k + 2` Gauss-Legendre points per axis, exact for the degree-`3k` integrand),
//! the integrand is formed at the Gauss points, and the result is contracted back onto the test
//! functions. Nothing of quadrature-grid size is stored: the work per element stays in cache.
//!
//! Parallel and race-free without atomics: element rows (all elements with the same index `e0`
//! along axis 0) write lattice planes `k e0 ..= k e0 + k`; even rows are disjoint from each other,
//! so they run in parallel, then the odd rows. The summation order is fixed, so results do not
//! depend on the number of threads.

use crate::error::CoreError;
use crate::grid::Grid;
use rayon::prelude::*;

/// Lagrange nodes on [0, 1] for order 1 and 2.
fn lagrange(order: usize, x: f64) -> ([f64; 3], [f64; 3]) {
    match order {
        1 => ([1.0 - x, x, 0.0], [-1.0, 1.0, 0.0]),
        2 => ([2.0 * (x - 0.5) * (x - 1.0), -4.0 * x * (x - 1.0), 2.0 * x * (x - 0.5)], [4.0 * x - 3.0, 4.0 - 8.0 * x, 4.0 * x - 1.0]),
        _ => unreachable!("order 1 or 2"),
    }
}

/// Gauss-Legendre points and weights on [0, 1], 3 or 4 points.
fn gauss(n: usize) -> (Vec<f64>, Vec<f64>) {
    let (x, w): (Vec<f64>, Vec<f64>) = match n {
        3 => (vec![-(0.6f64).sqrt(), 0.0, (0.6f64).sqrt()], vec![5.0 / 9.0, 8.0 / 9.0, 5.0 / 9.0]),
        4 => {
            let a = (3.0 / 7.0 - 2.0 / 7.0 * (6.0f64 / 5.0).sqrt()).sqrt();
            let b = (3.0 / 7.0 + 2.0 / 7.0 * (6.0f64 / 5.0).sqrt()).sqrt();
            let wa = (18.0 + 30.0f64.sqrt()) / 36.0;
            let wb = (18.0 - 30.0f64.sqrt()) / 36.0;
            (vec![-b, -a, a, b], vec![wb, wa, wa, wb])
        }
        _ => unreachable!("3 or 4 points"),
    };
    (x.iter().map(|v| 0.5 * (v + 1.0)).collect(), w.iter().map(|v| 0.5 * v).collect())
}

/// 1D tables of one axis: `b[q][j]`, `g[q][j]` (derivative in physical units) and `wt[q]` (weight
/// times element length), for `P = k + 1` nodes and `Q = k + 2` points.
struct Tables<const P: usize, const Q: usize> {
    b: [[[f64; P]; Q]; 3],
    g: [[[f64; P]; Q]; 3],
    wt: [[f64; Q]; 3],
}

impl<const P: usize, const Q: usize> Tables<P, Q> {
    fn new(order: usize, h: &[f64]) -> Self {
        let (xq, wq) = gauss(Q);
        let mut t = Tables { b: [[[0.0; P]; Q]; 3], g: [[[0.0; P]; Q]; 3], wt: [[0.0; Q]; 3] };
        for (a, &ha) in h.iter().enumerate() {
            for q in 0..Q {
                let (v, d) = lagrange(order, xq[q]);
                for j in 0..P {
                    t.b[a][q][j] = v[j];
                    t.g[a][q][j] = d[j] / ha;
                }
                t.wt[a][q] = wq[q] * ha;
            }
        }
        t
    }
}

/// `out[q0][q1] = sum A0[q0][j0] A1[q1][j1] x[j0][j1]` (2D, flat C order).
#[inline(always)]
fn to_points_2d<const P: usize, const Q: usize>(a0: &[[f64; P]; Q], a1: &[[f64; P]; Q], x: &[f64], out: &mut [f64]) {
    let mut t = [[0.0; Q]; P]; // t[j0][q1]
    for j0 in 0..P {
        for q1 in 0..Q {
            t[j0][q1] = (0..P).map(|j1| a1[q1][j1] * x[j0 * P + j1]).sum();
        }
    }
    for q0 in 0..Q {
        for q1 in 0..Q {
            out[q0 * Q + q1] = (0..P).map(|j0| a0[q0][j0] * t[j0][q1]).sum();
        }
    }
}

/// The transpose of [`to_points_2d`] with `A = B`: `out[j0][j1] = sum B0[q0][j0] B1[q1][j1] y[q0][q1]`.
#[inline(always)]
fn from_points_2d<const P: usize, const Q: usize>(a0: &[[f64; P]; Q], a1: &[[f64; P]; Q], y: &[f64], out: &mut [f64]) {
    let mut t = [[0.0; P]; Q]; // t[q0][j1]
    for q0 in 0..Q {
        for j1 in 0..P {
            t[q0][j1] = (0..Q).map(|q1| a1[q1][j1] * y[q0 * Q + q1]).sum();
        }
    }
    for j0 in 0..P {
        for j1 in 0..P {
            out[j0 * P + j1] = (0..Q).map(|q0| a0[q0][j0] * t[q0][j1]).sum();
        }
    }
}

/// `out_c = ((w . grad) u_c, v)` for the lattice fields `w` (`dim` components) and `u` (`nc`
/// components), each component a full lattice vector, component-major; `out` like `u`.
pub fn convection(grid: &Grid, w: &[f64], u: &[f64], nc: usize, out: &mut [f64]) -> Result<(), CoreError> {
    convection_form(grid, None, w, u, nc, out, false)
}

/// `out_c = 1/2 [((w . grad) u_c, v) - ((w . grad) v, u_c)]`, the skew-symmetric convection load:
/// `sum_c u_c . out_c = 0` to round-off for any `w` (the second term's quadrature is the first's,
/// transposed). Arguments as [`convection`].
pub fn skew_convection(grid: &Grid, w: &[f64], u: &[f64], nc: usize, out: &mut [f64]) -> Result<(), CoreError> {
    convection_form(grid, None, w, u, nc, out, true)
}

/// [`convection`] (or, with `skew`, [`skew_convection`]) with the cell lengths `cell` (one per
/// axis) in place of the grid's `(upper - lower) / cells`: a part of a larger grid computes its
/// cells' terms as the whole grid does, to the bit, whatever its own extent rounds to.
pub fn convection_with_cells(grid: &Grid, cell: &[f64], w: &[f64], u: &[f64], nc: usize, out: &mut [f64], skew: bool) -> Result<(), CoreError> {
    if cell.len() != grid.dim() || !cell.iter().all(|h| h.is_finite() && *h > 0.0) {
        return Err(CoreError::Shape(format!("convection: need {} finite positive cell lengths, got {cell:?}", grid.dim())));
    }
    convection_form(grid, Some(cell), w, u, nc, out, skew)
}

fn convection_form(grid: &Grid, cell: Option<&[f64]>, w: &[f64], u: &[f64], nc: usize, out: &mut [f64], skew: bool) -> Result<(), CoreError> {
    let (d, n) = (grid.dim(), grid.num_nodes());
    if w.len() != d * n || u.len() != nc * n || out.len() != nc * n {
        return Err(CoreError::Shape(format!(
            "convection: w must have {d} x {n} values and u, out {nc} x {n}; got {}, {} and {}",
            w.len(),
            u.len(),
            out.len()
        )));
    }
    match grid.order() {
        1 => run::<2, 3>(grid, cell, w, u, nc, out, skew),
        2 => run::<3, 4>(grid, cell, w, u, nc, out, skew),
        k => return Err(CoreError::Shape(format!("convection: order {k} is not supported (1 or 2)"))),
    }
    Ok(())
}

// The element rows run compiled for AVX2 where the processor has it (detected at run time; in 3D
// for AVX-512 first), else as built: the same operations in the same order (no fused
// multiply-adds, which gained about 10% only), only on wider vectors, so the results are bitwise
// the same either way.

#[allow(clippy::too_many_arguments)]
fn row_2d<const P: usize, const Q: usize>(
    tab: &Tables<P, Q>,
    shape: &[usize],
    e0: usize,
    cells1: usize,
    w: &[f64],
    u: &[f64],
    nc: usize,
    n: usize,
    skew: bool,
    win: &mut [&mut [f64]],
) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        #[target_feature(enable = "avx2")]
        #[allow(clippy::too_many_arguments)]
        unsafe fn wide<const P: usize, const Q: usize>(
            tab: &Tables<P, Q>,
            shape: &[usize],
            e0: usize,
            cells1: usize,
            w: &[f64],
            u: &[f64],
            nc: usize,
            n: usize,
            skew: bool,
            win: &mut [&mut [f64]],
        ) {
            element_row_2d::<P, Q>(tab, shape, e0, cells1, w, u, nc, n, skew, win)
        }
        // SAFETY: the processor has AVX2 (checked just above).
        return unsafe { wide::<P, Q>(tab, shape, e0, cells1, w, u, nc, n, skew, win) };
    }
    element_row_2d::<P, Q>(tab, shape, e0, cells1, w, u, nc, n, skew, win)
}

#[allow(clippy::too_many_arguments)]
fn row_3d<const P: usize, const Q: usize>(
    tab: &Tables<P, Q>,
    shape: &[usize],
    e0: usize,
    cells: [usize; 2],
    w: &[f64],
    u: &[f64],
    nc: usize,
    n: usize,
    skew: bool,
    win: &mut [&mut [f64]],
) {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx512f") {
        #[target_feature(enable = "avx512f")]
        #[allow(clippy::too_many_arguments)]
        unsafe fn wider<const P: usize, const Q: usize>(
            tab: &Tables<P, Q>,
            shape: &[usize],
            e0: usize,
            cells: [usize; 2],
            w: &[f64],
            u: &[f64],
            nc: usize,
            n: usize,
            skew: bool,
            win: &mut [&mut [f64]],
        ) {
            element_row_3d::<P, Q, 8>(tab, shape, e0, cells, w, u, nc, n, skew, win)
        }
        // SAFETY: the processor has AVX-512F (checked just above).
        return unsafe { wider::<P, Q>(tab, shape, e0, cells, w, u, nc, n, skew, win) };
    }
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        #[target_feature(enable = "avx2")]
        #[allow(clippy::too_many_arguments)]
        unsafe fn wide<const P: usize, const Q: usize>(
            tab: &Tables<P, Q>,
            shape: &[usize],
            e0: usize,
            cells: [usize; 2],
            w: &[f64],
            u: &[f64],
            nc: usize,
            n: usize,
            skew: bool,
            win: &mut [&mut [f64]],
        ) {
            element_row_3d::<P, Q, 4>(tab, shape, e0, cells, w, u, nc, n, skew, win)
        }
        // SAFETY: the processor has AVX2 (checked just above).
        return unsafe { wide::<P, Q>(tab, shape, e0, cells, w, u, nc, n, skew, win) };
    }
    element_row_3d::<P, Q, 4>(tab, shape, e0, cells, w, u, nc, n, skew, win)
}

fn run<const P: usize, const Q: usize>(grid: &Grid, cell: Option<&[f64]>, w: &[f64], u: &[f64], nc: usize, out: &mut [f64], skew: bool) {
    let d = grid.dim();
    let k = P - 1;
    let n = grid.num_nodes();
    let shape = grid.shape();
    let h: Vec<f64> = match cell {
        Some(c) => c.to_vec(),
        None => (0..d).map(|a| (grid.upper()[a] - grid.lower()[a]) / grid.cells()[a] as f64).collect(),
    };
    let tab = Tables::<P, Q>::new(k, &h);
    let plane: usize = shape[1..].iter().product();
    let cells = grid.cells();
    for colour in 0..2 {
        // Disjoint windows of planes k e0 ..= k e0 + k of every component, for e0 of this colour.
        let mut windows: Vec<(usize, Vec<&mut [f64]>)> = (colour..cells[0]).step_by(2).map(|e0| (e0, Vec::with_capacity(nc))).collect();
        for comp in out.chunks_mut(n) {
            let mut rest = comp;
            let mut offset = 0;
            for (e0, win) in windows.iter_mut() {
                let start = k * *e0 * plane;
                let (_, tail) = std::mem::take(&mut rest).split_at_mut(start - offset);
                let (mine, tail) = tail.split_at_mut((k + 1) * plane);
                win.push(mine);
                // The next window of this colour starts at least one plane after this one ends.
                let next_start = start + (k + 1) * plane;
                rest = tail;
                offset = next_start;
            }
        }
        windows.into_par_iter().for_each(|(e0, mut win)| {
            // Zero what this row writes first: an even row its whole window; an odd row the planes
            // inside it, which no even row shares, and the box's last plane when it ends there.
            let (lo, hi) = if colour == 0 { (0, k + 1) } else { (1, if e0 + 1 == cells[0] { k + 1 } else { k }) };
            for wc in win.iter_mut() {
                wc[lo * plane..hi * plane].fill(0.0);
            }
            if d == 2 {
                row_2d::<P, Q>(&tab, shape, e0, cells[1], w, u, nc, n, skew, &mut win);
            } else {
                row_3d::<P, Q>(&tab, shape, e0, [cells[1], cells[2]], w, u, nc, n, skew, &mut win);
            }
        });
    }
}

#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn element_row_2d<const P: usize, const Q: usize>(
    tab: &Tables<P, Q>,
    shape: &[usize],
    e0: usize,
    cells1: usize,
    w: &[f64],
    u: &[f64],
    nc: usize,
    n: usize,
    skew: bool,
    win: &mut [&mut [f64]],
) {
    let k = P - 1;
    let n1 = shape[1];
    let (b0, b1, g0, g1) = (&tab.b[0], &tab.b[1], &tab.g[0], &tab.g[1]);
    let mut wt = [0.0; 16];
    for q0 in 0..Q {
        for q1 in 0..Q {
            wt[q0 * Q + q1] = tab.wt[0][q0] * tab.wt[1][q1];
        }
    }
    let mut x = [0.0; 9];
    let (mut wq, mut du, mut adv, mut loc) = ([[0.0; 16]; 2], [0.0; 16], [0.0; 16], [0.0; 9]);
    let (mut uq, mut tr) = ([0.0; 16], [0.0; 9]);
    for e1 in 0..cells1 {
        let node = |j0: usize, j1: usize| (k * e0 + j0) * n1 + k * e1 + j1;
        let gather = |f: &[f64], x: &mut [f64; 9]| {
            for j0 in 0..P {
                for j1 in 0..P {
                    x[j0 * P + j1] = f[node(j0, j1)];
                }
            }
        };
        for (dd, wqd) in wq.iter_mut().enumerate() {
            gather(&w[dd * n..(dd + 1) * n], &mut x);
            to_points_2d::<P, Q>(b0, b1, &x, wqd);
        }
        for (c, win_c) in win.iter_mut().enumerate().take(nc) {
            gather(&u[c * n..(c + 1) * n], &mut x);
            to_points_2d::<P, Q>(g0, b1, &x, &mut du);
            for q in 0..Q * Q {
                adv[q] = wq[0][q] * du[q];
            }
            to_points_2d::<P, Q>(b0, g1, &x, &mut du);
            for q in 0..Q * Q {
                adv[q] = (adv[q] + wq[1][q] * du[q]) * wt[q];
            }
            from_points_2d::<P, Q>(b0, b1, &adv, &mut loc);
            if skew {
                // 1/2 [loc - sum_d (w_d u_c, d v / d x_d)]
                to_points_2d::<P, Q>(b0, b1, &x, &mut uq);
                for (dd, (ga, gb)) in [(g0, b1), (b0, g1)].into_iter().enumerate() {
                    for q in 0..Q * Q {
                        adv[q] = wq[dd][q] * uq[q] * wt[q];
                    }
                    from_points_2d::<P, Q>(ga, gb, &adv, &mut tr);
                    for (l, t) in loc.iter_mut().zip(&tr) {
                        *l -= t;
                    }
                }
                for l in loc.iter_mut() {
                    *l *= 0.5;
                }
            }
            for j0 in 0..P {
                for j1 in 0..P {
                    win_c[j0 * n1 + k * e1 + j1] += loc[j0 * P + j1];
                }
            }
        }
    }
}

// Elements handled together in 3D (consecutive along the last axis, the functions' `L`): every
// operation below is one per lane, so the compiler's vector instructions work on `L` elements at
// once: eight with AVX-512 (one register), four otherwise (one AVX2 register). The lanes are
// independent, so the results do not depend on `L`. An element group's arrays take 693 L
// doubles: at L = 8 (44 KiB) they overflow a 32 KiB first-level cache.

/// Room for the lanes at the `Q^3 <= 64` points of an element group, one line more than needed:
/// arrays of exactly 4 KiB sit 4 KiB apart on the stack, and a load from one at the same 4 KiB
/// offset as a pending store to another waits for it (4K aliasing).
const NP: usize = 65;

/// The lanes `f(0), ..., f(L - 1)`.
#[inline(always)]
fn pointwise<const L: usize>(f: impl Fn(usize) -> f64) -> [f64; L] {
    let mut r = [0.0; L];
    for (l, v) in r.iter_mut().enumerate() {
        *v = f(l);
    }
    r
}

#[inline(always)]
fn fma<const L: usize>(acc: &mut [f64; L], c: f64, x: &[f64; L]) {
    for l in 0..L {
        acc[l] += c * x[l];
    }
}

/// The value and the three derivatives at the points of the element fields `x` (one per lane),
/// sharing the partial contractions: 1,416 multiply-adds for P = 3, Q = 4, instead of the 4 x 444
/// of four separate tensor contractions.
#[inline(always)]
fn values_and_gradient_3d<const P: usize, const Q: usize, const L: usize>(
    tab: &Tables<P, Q>,
    x: &[[f64; L]; 27],
    val: &mut [[f64; L]; NP],
    grad: &mut [[[f64; L]; NP]; 3],
) {
    let (b, g) = (&tab.b, &tab.g);
    let mut xb = [[[[0.0; L]; Q]; P]; P]; // [j0][j1][q2], along axis 2 with values
    let mut xg = [[[[0.0; L]; Q]; P]; P]; // ... with derivatives
    for j0 in 0..P {
        for j1 in 0..P {
            for q2 in 0..Q {
                let (mut sb, mut sg) = ([0.0; L], [0.0; L]);
                for j2 in 0..P {
                    let v = &x[(j0 * P + j1) * P + j2];
                    fma(&mut sb, b[2][q2][j2], v);
                    fma(&mut sg, g[2][q2][j2], v);
                }
                xb[j0][j1][q2] = sb;
                xg[j0][j1][q2] = sg;
            }
        }
    }
    let mut bb = [[[[0.0; L]; Q]; Q]; P]; // [j0][q1][q2]: (b1, b2)
    let mut gb = [[[[0.0; L]; Q]; Q]; P]; // (g1, b2)
    let mut bg = [[[[0.0; L]; Q]; Q]; P]; // (b1, g2)
    for j0 in 0..P {
        for q1 in 0..Q {
            for q2 in 0..Q {
                let (mut s0, mut s1, mut s2) = ([0.0; L], [0.0; L], [0.0; L]);
                for j1 in 0..P {
                    fma(&mut s0, b[1][q1][j1], &xb[j0][j1][q2]);
                    fma(&mut s1, g[1][q1][j1], &xb[j0][j1][q2]);
                    fma(&mut s2, b[1][q1][j1], &xg[j0][j1][q2]);
                }
                bb[j0][q1][q2] = s0;
                gb[j0][q1][q2] = s1;
                bg[j0][q1][q2] = s2;
            }
        }
    }
    for q0 in 0..Q {
        for q1 in 0..Q {
            for q2 in 0..Q {
                let q = (q0 * Q + q1) * Q + q2;
                let (mut v, mut dx, mut dy, mut dz) = ([0.0; L], [0.0; L], [0.0; L], [0.0; L]);
                for j0 in 0..P {
                    fma(&mut v, b[0][q0][j0], &bb[j0][q1][q2]);
                    fma(&mut dx, g[0][q0][j0], &bb[j0][q1][q2]);
                    fma(&mut dy, b[0][q0][j0], &gb[j0][q1][q2]);
                    fma(&mut dz, b[0][q0][j0], &bg[j0][q1][q2]);
                }
                val[q] = v;
                grad[0][q] = dx;
                grad[1][q] = dy;
                grad[2][q] = dz;
            }
        }
    }
}

/// The values alone at the points (a convecting field other than the convected one).
#[inline(always)]
fn values_3d<const P: usize, const Q: usize, const L: usize>(tab: &Tables<P, Q>, x: &[[f64; L]; 27], val: &mut [[f64; L]; NP]) {
    let b = &tab.b;
    let mut t2 = [[[[0.0; L]; Q]; P]; P];
    for j0 in 0..P {
        for j1 in 0..P {
            for q2 in 0..Q {
                for j2 in 0..P {
                    fma(&mut t2[j0][j1][q2], b[2][q2][j2], &x[(j0 * P + j1) * P + j2]);
                }
            }
        }
    }
    let mut t1 = [[[[0.0; L]; Q]; Q]; P];
    for j0 in 0..P {
        for q1 in 0..Q {
            for q2 in 0..Q {
                for j1 in 0..P {
                    fma(&mut t1[j0][q1][q2], b[1][q1][j1], &t2[j0][j1][q2]);
                }
            }
        }
    }
    for q0 in 0..Q {
        for q1 in 0..Q {
            for q2 in 0..Q {
                let mut v = [0.0; L];
                for j0 in 0..P {
                    fma(&mut v, b[0][q0][j0], &t1[j0][q1][q2]);
                }
                val[(q0 * Q + q1) * Q + q2] = v;
            }
        }
    }
}

/// The transpose of [`values_3d`]: `out_j = sum_q y_q phi_j` over the points.
#[inline(always)]
fn against_values_3d<const P: usize, const Q: usize, const L: usize>(tab: &Tables<P, Q>, y: &[[f64; L]; NP], out: &mut [[f64; L]; 27]) {
    let b = &tab.b;
    let mut s = [[[[0.0; L]; Q]; Q]; P]; // [j0][q1][q2]: still to go against (b1, b2)
    for j0 in 0..P {
        for q1 in 0..Q {
            for q2 in 0..Q {
                for q0 in 0..Q {
                    fma(&mut s[j0][q1][q2], b[0][q0][j0], &y[(q0 * Q + q1) * Q + q2]);
                }
            }
        }
    }
    let mut sb = [[[[0.0; L]; Q]; P]; P]; // [j0][j1][q2]: against b2
    for j0 in 0..P {
        for j1 in 0..P {
            for q2 in 0..Q {
                for q1 in 0..Q {
                    fma(&mut sb[j0][j1][q2], b[1][q1][j1], &s[j0][q1][q2]);
                }
            }
        }
    }
    for j0 in 0..P {
        for j1 in 0..P {
            for j2 in 0..P {
                let mut o = [0.0; L];
                for q2 in 0..Q {
                    fma(&mut o, b[2][q2][j2], &sb[j0][j1][q2]);
                }
                out[(j0 * P + j1) * P + j2] = o;
            }
        }
    }
}

/// The three derivatives alone at the points: [`values_and_gradient_3d`] without the values (the
/// same operations for the derivatives, so the same bits).
#[inline(always)]
fn gradient_3d<const P: usize, const Q: usize, const L: usize>(tab: &Tables<P, Q>, x: &[[f64; L]; 27], grad: &mut [[[f64; L]; NP]; 3]) {
    let (b, g) = (&tab.b, &tab.g);
    let mut xb = [[[[0.0; L]; Q]; P]; P];
    let mut xg = [[[[0.0; L]; Q]; P]; P];
    for j0 in 0..P {
        for j1 in 0..P {
            for q2 in 0..Q {
                let (mut sb, mut sg) = ([0.0; L], [0.0; L]);
                for j2 in 0..P {
                    let v = &x[(j0 * P + j1) * P + j2];
                    fma(&mut sb, b[2][q2][j2], v);
                    fma(&mut sg, g[2][q2][j2], v);
                }
                xb[j0][j1][q2] = sb;
                xg[j0][j1][q2] = sg;
            }
        }
    }
    let mut bb = [[[[0.0; L]; Q]; Q]; P];
    let mut gb = [[[[0.0; L]; Q]; Q]; P];
    let mut bg = [[[[0.0; L]; Q]; Q]; P];
    for j0 in 0..P {
        for q1 in 0..Q {
            for q2 in 0..Q {
                let (mut s0, mut s1, mut s2) = ([0.0; L], [0.0; L], [0.0; L]);
                for j1 in 0..P {
                    fma(&mut s0, b[1][q1][j1], &xb[j0][j1][q2]);
                    fma(&mut s1, g[1][q1][j1], &xb[j0][j1][q2]);
                    fma(&mut s2, b[1][q1][j1], &xg[j0][j1][q2]);
                }
                bb[j0][q1][q2] = s0;
                gb[j0][q1][q2] = s1;
                bg[j0][q1][q2] = s2;
            }
        }
    }
    for q0 in 0..Q {
        for q1 in 0..Q {
            for q2 in 0..Q {
                let q = (q0 * Q + q1) * Q + q2;
                let (mut dx, mut dy, mut dz) = ([0.0; L], [0.0; L], [0.0; L]);
                for j0 in 0..P {
                    fma(&mut dx, g[0][q0][j0], &bb[j0][q1][q2]);
                    fma(&mut dy, b[0][q0][j0], &gb[j0][q1][q2]);
                    fma(&mut dz, b[0][q0][j0], &bg[j0][q1][q2]);
                }
                grad[0][q] = dx;
                grad[1][q] = dy;
                grad[2][q] = dz;
            }
        }
    }
}

/// The transpose of [`values_and_gradient_3d`] for the skew form's test side:
/// `out_j = sum_q [y_q phi_j + sum_d h_q w_dq d phi_j / d x_d]` over the points, sharing the
/// partial contractions. The products `h w_d` are formed as they are used rather than stored,
/// so that an element's work stays within the first-level cache.
#[inline(always)]
fn against_skew_3d<const P: usize, const Q: usize, const L: usize>(
    tab: &Tables<P, Q>,
    y: &[[f64; L]; NP],
    h: &[[f64; L]; NP],
    w: &[[[f64; L]; NP]; 3],
    out: &mut [[f64; L]; 27],
) {
    let (b, g) = (&tab.b, &tab.g);
    let mut s = [[[[0.0; L]; Q]; Q]; P];
    let mut t = [[[[0.0; L]; Q]; Q]; P];
    let mut r = [[[[0.0; L]; Q]; Q]; P];
    for q1 in 0..Q {
        for q2 in 0..Q {
            // Every j0's sums over q0 at once, in registers; each in the order of the plain form.
            let (mut sa, mut ta, mut ra) = ([[0.0; L]; P], [[0.0; L]; P], [[0.0; L]; P]);
            for q0 in 0..Q {
                let q = (q0 * Q + q1) * Q + q2;
                let z = [pointwise(|l| h[q][l] * w[0][q][l]), pointwise(|l| h[q][l] * w[1][q][l]), pointwise(|l| h[q][l] * w[2][q][l])];
                for j0 in 0..P {
                    fma(&mut sa[j0], b[0][q0][j0], &y[q]);
                    fma(&mut sa[j0], g[0][q0][j0], &z[0]);
                    fma(&mut ta[j0], b[0][q0][j0], &z[1]);
                    fma(&mut ra[j0], b[0][q0][j0], &z[2]);
                }
            }
            for j0 in 0..P {
                s[j0][q1][q2] = sa[j0];
                t[j0][q1][q2] = ta[j0];
                r[j0][q1][q2] = ra[j0];
            }
        }
    }
    let mut sb = [[[[0.0; L]; Q]; P]; P];
    let mut rg = [[[[0.0; L]; Q]; P]; P];
    for j0 in 0..P {
        for j1 in 0..P {
            for q2 in 0..Q {
                for q1 in 0..Q {
                    fma(&mut sb[j0][j1][q2], b[1][q1][j1], &s[j0][q1][q2]);
                    fma(&mut sb[j0][j1][q2], g[1][q1][j1], &t[j0][q1][q2]);
                    fma(&mut rg[j0][j1][q2], b[1][q1][j1], &r[j0][q1][q2]);
                }
            }
        }
    }
    for j0 in 0..P {
        for j1 in 0..P {
            for j2 in 0..P {
                let mut o = [0.0; L];
                for q2 in 0..Q {
                    fma(&mut o, b[2][q2][j2], &sb[j0][j1][q2]);
                    fma(&mut o, g[2][q2][j2], &rg[j0][j1][q2]);
                }
                out[(j0 * P + j1) * P + j2] = o;
            }
        }
    }
}

#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn element_row_3d<const P: usize, const Q: usize, const L: usize>(
    tab: &Tables<P, Q>,
    shape: &[usize],
    e0: usize,
    cells: [usize; 2],
    w: &[f64],
    u: &[f64],
    nc: usize,
    n: usize,
    skew: bool,
    win: &mut [&mut [f64]],
) {
    let k = P - 1;
    let (n1, n2) = (shape[1], shape[2]);
    let nq = Q * Q * Q;
    let mut wt = [0.0; 64];
    for q0 in 0..Q {
        for q1 in 0..Q {
            for q2 in 0..Q {
                wt[(q0 * Q + q1) * Q + q2] = tab.wt[0][q0] * tab.wt[1][q1] * tab.wt[2][q2];
            }
        }
    }
    // The fluid convecting itself (N(u, u)): w's values at the points are u's, computed once.
    let itself = nc == 3 && std::ptr::eq(w.as_ptr(), u.as_ptr());
    let mut x = [[[0.0; L]; 27]; 3];
    let mut wq = [[[0.0; L]; NP]; 3];
    let mut val = [[0.0; L]; NP];
    let mut grad = [[[0.0; L]; NP]; 3];
    let (mut adv, mut h, mut loc) = ([[0.0; L]; NP], [[0.0; L]; NP], [[0.0; L]; 27]);
    for e1 in 0..cells[0] {
        // L elements along the last axis at a time; past the row's end the last element is
        // repeated in the unused lanes, which are not scattered.
        for e2s in (0..cells[1]).step_by(L) {
            let lanes = L.min(cells[1] - e2s);
            let node = |j0: usize, j1: usize, j2: usize, l: usize| ((k * e0 + j0) * n1 + k * e1 + j1) * n2 + k * (e2s + l.min(lanes - 1)) + j2;
            let gather = |f: &[f64], x: &mut [[f64; L]; 27]| {
                for j0 in 0..P {
                    for j1 in 0..P {
                        for j2 in 0..P {
                            for (l, xv) in x[(j0 * P + j1) * P + j2].iter_mut().enumerate() {
                                *xv = f[node(j0, j1, j2, l)];
                            }
                        }
                    }
                }
            };
            // The convecting field's values first; then per component its gradient (and, unless
            // it is the convecting field, its values), one component's arrays at a time: the
            // working set stays within the first-level cache.
            let wsrc = if itself { u } else { w };
            for (dd, wqd) in wq.iter_mut().enumerate() {
                gather(&wsrc[dd * n..(dd + 1) * n], &mut x[dd]);
                values_3d::<P, Q, L>(tab, &x[dd], wqd);
            }
            for (c, win_c) in win.iter_mut().enumerate().take(nc) {
                if itself {
                    gradient_3d::<P, Q, L>(tab, &x[c], &mut grad);
                } else {
                    gather(&u[c * n..(c + 1) * n], &mut x[0]);
                    values_and_gradient_3d::<P, Q, L>(tab, &x[0], &mut val, &mut grad);
                }
                let vc = if itself { &wq[c] } else { &val };
                // One point at a time, its lanes together (written so that the vectorizer works
                // across the lanes, not across the points with gathers).
                for q in 0..nq {
                    let a = pointwise(|l| (wq[0][q][l] * grad[0][q][l] + wq[1][q][l] * grad[1][q][l] + wq[2][q][l] * grad[2][q][l]) * wt[q]);
                    if skew {
                        // 1/2 [(w . grad u_c, v) - sum_d (w_d u_c, d v / d x_d)]
                        adv[q] = pointwise(|l| a[l] * 0.5);
                        h[q] = pointwise(|l| -0.5 * vc[q][l] * wt[q]);
                    } else {
                        adv[q] = a;
                    }
                }
                if skew {
                    against_skew_3d::<P, Q, L>(tab, &adv, &h, &wq, &mut loc);
                } else {
                    against_values_3d::<P, Q, L>(tab, &adv, &mut loc);
                }
                for l in 0..lanes {
                    for j0 in 0..P {
                        for j1 in 0..P {
                            for j2 in 0..P {
                                win_c[(j0 * n1 + k * e1 + j1) * n2 + k * (e2s + l) + j2] += loc[(j0 * P + j1) * P + j2][l];
                            }
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Brute-force reference: tensor Gauss quadrature with 5 points per axis, basis by direct formula.
    fn reference(grid: &Grid, w: &[f64], u: &[f64], nc: usize, skew: bool) -> Vec<f64> {
        let d = grid.dim();
        let k = grid.order();
        let n = grid.num_nodes();
        let shape = grid.shape().to_vec();
        let h: Vec<f64> = (0..d).map(|a| (grid.upper()[a] - grid.lower()[a]) / grid.cells()[a] as f64).collect();
        // 5-point Gauss on [0, 1].
        let g5 = [-0.906_179_845_938_664, -0.538_469_310_105_683, 0.0, 0.538_469_310_105_683, 0.906_179_845_938_664];
        let w5 = [0.236_926_885_056_189, 0.478_628_670_499_366, 0.568_888_888_888_889, 0.478_628_670_499_366, 0.236_926_885_056_189];
        let mut out = vec![0.0; nc * n];
        let cells = grid.cells().to_vec();
        let nel: usize = cells.iter().product();
        let p = k + 1;
        for e in 0..nel {
            let mut ei = vec![0; d];
            let mut r = e;
            for a in (0..d).rev() {
                ei[a] = r % cells[a];
                r /= cells[a];
            }
            let nq = 5usize.pow(d as u32);
            for qi in 0..nq {
                let mut qa = vec![0; d];
                let mut r = qi;
                for a in (0..d).rev() {
                    qa[a] = r % 5;
                    r /= 5;
                }
                let xi: Vec<f64> = qa.iter().map(|&q| 0.5 * (g5[q] + 1.0)).collect();
                let wt: f64 = (0..d).map(|a| 0.5 * w5[qa[a]] * h[a]).product();
                let nl = p.pow(d as u32);
                // Basis values and gradients of each local node.
                let mut vals = vec![0.0; nl];
                let mut grads = vec![vec![0.0; d]; nl];
                let mut nodes = vec![0; nl];
                for l in 0..nl {
                    let mut ja = vec![0; d];
                    let mut r = l;
                    for a in (0..d).rev() {
                        ja[a] = r % p;
                        r /= p;
                    }
                    let lv: Vec<([f64; 3], [f64; 3])> = (0..d).map(|a| lagrange(k, xi[a])).collect();
                    vals[l] = (0..d).map(|a| lv[a].0[ja[a]]).product();
                    for (g, grad) in grads[l].iter_mut().enumerate().take(d) {
                        *grad = (0..d).map(|a| if a == g { lv[a].1[ja[a]] / h[a] } else { lv[a].0[ja[a]] }).product();
                    }
                    nodes[l] = (0..d).fold(0, |acc, a| acc * shape[a] + k * ei[a] + ja[a]);
                }
                let wv: Vec<f64> = (0..d).map(|c| (0..nl).map(|l| vals[l] * w[c * n + nodes[l]]).sum()).collect();
                for c in 0..nc {
                    let adv: f64 = (0..d).map(|g| wv[g] * (0..nl).map(|l| grads[l][g] * u[c * n + nodes[l]]).sum::<f64>()).sum();
                    let uv: f64 = (0..nl).map(|l| vals[l] * u[c * n + nodes[l]]).sum();
                    for l in 0..nl {
                        let wdv: f64 = (0..d).map(|g| wv[g] * grads[l][g]).sum();
                        out[c * n + nodes[l]] += if skew { 0.5 * wt * (adv * vals[l] - uv * wdv) } else { wt * adv * vals[l] };
                    }
                }
            }
        }
        out
    }

    fn field(n: usize, seed: usize) -> Vec<f64> {
        (0..n).map(|i| (((i + seed) * 7919) % 97) as f64 / 48.0 - 1.0).collect()
    }

    #[test]
    fn matches_brute_force_quadrature() {
        for grid in [
            Grid::new(&[0.0, -1.0], &[2.0, 0.5], &[3, 4], 2).unwrap(),
            Grid::new(&[0.0, 0.0], &[1.0, 1.0], &[4, 3], 1).unwrap(),
            Grid::new(&[0.0, 0.0, 0.0], &[1.0, 2.0, 0.5], &[3, 2, 2], 2).unwrap(),
            Grid::new(&[0.0, 0.0, 0.0], &[1.0, 1.0, 1.0], &[2, 3, 2], 1).unwrap(),
            // a full group of elements along the last axis and a part one
            Grid::new(&[0.0, 0.0, 0.0], &[1.0, 1.0, 2.0], &[2, 2, 5], 2).unwrap(),
        ] {
            let (d, n) = (grid.dim(), grid.num_nodes());
            for (nc, skew) in [(1, false), (d, false), (1, true), (d, true)] {
                let w = field(d * n, 3);
                let u = field(nc * n, 11);
                let mut got = vec![f64::NAN; nc * n]; // what the output held before is overwritten
                if skew {
                    skew_convection(&grid, &w, &u, nc, &mut got).unwrap();
                } else {
                    convection(&grid, &w, &u, nc, &mut got).unwrap();
                }
                let want = reference(&grid, &w, &u, nc, skew);
                let scale = want.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                for (g, r) in got.iter().zip(&want) {
                    assert!((g - r).abs() < 1e-12 * scale, "{:?} nc {nc} skew {skew}: {g} vs {r}", grid.cells());
                }
            }
        }
    }

    #[test]
    fn a_field_convecting_itself_matches_brute_force_quadrature() {
        // w and u the same slice: the values at the points are computed once (3D).
        for grid in [
            Grid::new(&[0.0, 0.0, 0.0], &[1.0, 2.0, 0.5], &[3, 2, 2], 2).unwrap(),
            Grid::new(&[0.0, 0.0, 0.0], &[1.0, 1.0, 1.0], &[2, 3, 2], 1).unwrap(),
        ] {
            let n = grid.num_nodes();
            let u = field(3 * n, 7);
            for skew in [false, true] {
                let mut got = vec![f64::NAN; 3 * n];
                let form = if skew { skew_convection } else { convection };
                form(&grid, &u, &u, 3, &mut got).unwrap();
                let want = reference(&grid, &u, &u, 3, skew);
                let scale = want.iter().fold(0.0f64, |m, v| m.max(v.abs()));
                assert!(got.iter().zip(&want).all(|(g, r)| (g - r).abs() < 1e-12 * scale), "skew {skew}");
            }
        }
    }

    #[test]
    fn the_skew_form_does_no_work_on_u() {
        for grid in [Grid::new(&[0.0, 0.0], &[1.0, 1.0], &[5, 4], 2).unwrap(), Grid::new(&[0.0, 0.0, 0.0], &[1.0, 1.0, 2.0], &[3, 2, 4], 2).unwrap()]
        {
            let (d, n) = (grid.dim(), grid.num_nodes());
            let (w, u) = (field(d * n, 5), field(d * n, 8));
            let (mut skew, mut conv) = (vec![0.0; d * n], vec![0.0; d * n]);
            skew_convection(&grid, &w, &u, d, &mut skew).unwrap();
            convection(&grid, &w, &u, d, &mut conv).unwrap();
            let power = |f: &[f64]| f.iter().zip(&u).map(|(a, b)| a * b).sum::<f64>();
            let scale: f64 = conv.iter().zip(&u).map(|(a, b)| (a * b).abs()).sum();
            // the convective form's own power is not zero for this w (not divergence free) ...
            assert!(power(&conv).abs() > 1e-3 * scale);
            // ... the skew form's is, to round-off
            assert!(power(&skew).abs() < 1e-13 * scale, "{} vs {scale}", power(&skew));
        }
    }

    #[test]
    fn thread_count_does_not_change_the_bits() {
        let grid = Grid::new(&[0.0, 0.0], &[1.0, 1.0], &[9, 5], 2).unwrap();
        let n = grid.num_nodes();
        let (w, u) = (field(2 * n, 1), field(2 * n, 2));
        for form in [convection, skew_convection] {
            let run = |t: usize| {
                let pool = rayon::ThreadPoolBuilder::new().num_threads(t).build().unwrap();
                let mut out = vec![0.0; 2 * n];
                pool.install(|| form(&grid, &w, &u, 2, &mut out)).unwrap();
                out
            };
            let one = run(1);
            for t in [2, 3] {
                assert!(one.iter().zip(run(t)).all(|(a, b)| a.to_bits() == b.to_bits()));
            }
        }
    }

    #[test]
    fn shape_errors() {
        let grid = Grid::new(&[0.0, 0.0], &[1.0, 1.0], &[2, 2], 2).unwrap();
        let n = grid.num_nodes();
        assert!(convection(&grid, &vec![0.0; n], &vec![0.0; n], 1, &mut vec![0.0; n]).unwrap_err().to_string().contains("2 x 25"));
    }
}
