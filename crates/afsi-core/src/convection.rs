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
        2 => (
            [2.0 * (x - 0.5) * (x - 1.0), -4.0 * x * (x - 1.0), 2.0 * x * (x - 0.5)],
            [4.0 * x - 3.0, 4.0 - 8.0 * x, 4.0 * x - 1.0],
        ),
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

/// 3D version of [`to_points_2d`].
#[inline(always)]
fn to_points_3d<const P: usize, const Q: usize>(a: [&[[f64; P]; Q]; 3], x: &[f64], out: &mut [f64]) {
    let mut t2 = [[[0.0; Q]; P]; P]; // [j0][j1][q2]
    for j0 in 0..P {
        for j1 in 0..P {
            for q2 in 0..Q {
                t2[j0][j1][q2] = (0..P).map(|j2| a[2][q2][j2] * x[(j0 * P + j1) * P + j2]).sum();
            }
        }
    }
    let mut t1 = [[[0.0; Q]; Q]; P]; // [j0][q1][q2]
    for j0 in 0..P {
        for q1 in 0..Q {
            for q2 in 0..Q {
                t1[j0][q1][q2] = (0..P).map(|j1| a[1][q1][j1] * t2[j0][j1][q2]).sum();
            }
        }
    }
    for q0 in 0..Q {
        for q1 in 0..Q {
            for q2 in 0..Q {
                out[(q0 * Q + q1) * Q + q2] = (0..P).map(|j0| a[0][q0][j0] * t1[j0][q1][q2]).sum();
            }
        }
    }
}

/// 3D version of [`from_points_2d`].
#[inline(always)]
fn from_points_3d<const P: usize, const Q: usize>(a: [&[[f64; P]; Q]; 3], y: &[f64], out: &mut [f64]) {
    let mut t2 = [[[0.0; P]; Q]; Q]; // [q0][q1][j2]
    for q0 in 0..Q {
        for q1 in 0..Q {
            for j2 in 0..P {
                t2[q0][q1][j2] = (0..Q).map(|q2| a[2][q2][j2] * y[(q0 * Q + q1) * Q + q2]).sum();
            }
        }
    }
    let mut t1 = [[[0.0; P]; P]; Q]; // [q0][j1][j2]
    for q0 in 0..Q {
        for j1 in 0..P {
            for j2 in 0..P {
                t1[q0][j1][j2] = (0..Q).map(|q1| a[1][q1][j1] * t2[q0][q1][j2]).sum();
            }
        }
    }
    for j0 in 0..P {
        for j1 in 0..P {
            for j2 in 0..P {
                out[(j0 * P + j1) * P + j2] = (0..Q).map(|q0| a[0][q0][j0] * t1[q0][j1][j2]).sum();
            }
        }
    }
}

/// `out_c = ((w . grad) u_c, v)` for the lattice fields `w` (`dim` components) and `u` (`nc`
/// components), each component a full lattice vector, component-major; `out` like `u`.
pub fn convection(grid: &Grid, w: &[f64], u: &[f64], nc: usize, out: &mut [f64]) -> Result<(), CoreError> {
    convection_form(grid, w, u, nc, out, false)
}

/// `out_c = 1/2 [((w . grad) u_c, v) - ((w . grad) v, u_c)]`, the skew-symmetric convection load:
/// `sum_c u_c . out_c = 0` to round-off for any `w` (the second term's quadrature is the first's,
/// transposed). Arguments as [`convection`].
pub fn skew_convection(grid: &Grid, w: &[f64], u: &[f64], nc: usize, out: &mut [f64]) -> Result<(), CoreError> {
    convection_form(grid, w, u, nc, out, true)
}

fn convection_form(grid: &Grid, w: &[f64], u: &[f64], nc: usize, out: &mut [f64], skew: bool) -> Result<(), CoreError> {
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
        1 => run::<2, 3>(grid, w, u, nc, out, skew),
        2 => run::<3, 4>(grid, w, u, nc, out, skew),
        k => return Err(CoreError::Shape(format!("convection: order {k} is not supported (1 or 2)"))),
    }
    Ok(())
}

fn run<const P: usize, const Q: usize>(grid: &Grid, w: &[f64], u: &[f64], nc: usize, out: &mut [f64], skew: bool) {
    let d = grid.dim();
    let k = P - 1;
    let n = grid.num_nodes();
    let shape = grid.shape();
    let h: Vec<f64> = (0..d).map(|a| (grid.upper()[a] - grid.lower()[a]) / grid.cells()[a] as f64).collect();
    let tab = Tables::<P, Q>::new(k, &h);
    let plane: usize = shape[1..].iter().product();
    let cells = grid.cells();
    out.fill(0.0);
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
            if d == 2 {
                element_row_2d::<P, Q>(&tab, shape, e0, cells[1], w, u, nc, n, skew, &mut win);
            } else {
                element_row_3d::<P, Q>(&tab, shape, e0, [cells[1], cells[2]], w, u, nc, n, skew, &mut win);
            }
        });
    }
}

#[allow(clippy::too_many_arguments)]
fn element_row_2d<const P: usize, const Q: usize>(tab: &Tables<P, Q>, shape: &[usize], e0: usize, cells1: usize, w: &[f64], u: &[f64], nc: usize, n: usize, skew: bool, win: &mut [&mut [f64]]) {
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

#[allow(clippy::too_many_arguments)]
fn element_row_3d<const P: usize, const Q: usize>(tab: &Tables<P, Q>, shape: &[usize], e0: usize, cells: [usize; 2], w: &[f64], u: &[f64], nc: usize, n: usize, skew: bool, win: &mut [&mut [f64]]) {
    let k = P - 1;
    let (n1, n2) = (shape[1], shape[2]);
    let b = [&tab.b[0], &tab.b[1], &tab.b[2]];
    let mut wt = [0.0; 64];
    for q0 in 0..Q {
        for q1 in 0..Q {
            for q2 in 0..Q {
                wt[(q0 * Q + q1) * Q + q2] = tab.wt[0][q0] * tab.wt[1][q1] * tab.wt[2][q2];
            }
        }
    }
    let mut x = [0.0; 27];
    let (mut wq, mut du, mut adv, mut loc) = ([[0.0; 64]; 3], [0.0; 64], [0.0; 64], [0.0; 27]);
    let (mut uq, mut tr) = ([0.0; 64], [0.0; 27]);
    let nq = Q * Q * Q;
    for e1 in 0..cells[0] {
        for e2 in 0..cells[1] {
            let node = |j0: usize, j1: usize, j2: usize| ((k * e0 + j0) * n1 + k * e1 + j1) * n2 + k * e2 + j2;
            let gather = |f: &[f64], x: &mut [f64; 27]| {
                for j0 in 0..P {
                    for j1 in 0..P {
                        for j2 in 0..P {
                            x[(j0 * P + j1) * P + j2] = f[node(j0, j1, j2)];
                        }
                    }
                }
            };
            for (dd, wqd) in wq.iter_mut().enumerate() {
                gather(&w[dd * n..(dd + 1) * n], &mut x);
                to_points_3d::<P, Q>(b, &x, wqd);
            }
            for (c, win_c) in win.iter_mut().enumerate().take(nc) {
                gather(&u[c * n..(c + 1) * n], &mut x);
                adv[..nq].fill(0.0);
                for (dd, wqd) in wq.iter().enumerate() {
                    let mut a = b;
                    a[dd] = &tab.g[dd];
                    to_points_3d::<P, Q>(a, &x, &mut du);
                    for q in 0..nq {
                        adv[q] += wqd[q] * du[q];
                    }
                }
                for q in 0..nq {
                    adv[q] *= wt[q];
                }
                from_points_3d::<P, Q>(b, &adv, &mut loc);
                if skew {
                    // 1/2 [loc - sum_d (w_d u_c, d v / d x_d)]
                    to_points_3d::<P, Q>(b, &x, &mut uq);
                    for (dd, wqd) in wq.iter().enumerate() {
                        let mut a = b;
                        a[dd] = &tab.g[dd];
                        for q in 0..nq {
                            adv[q] = wqd[q] * uq[q] * wt[q];
                        }
                        from_points_3d::<P, Q>(a, &adv, &mut tr);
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
                        for j2 in 0..P {
                            win_c[(j0 * n1 + k * e1 + j1) * n2 + k * e2 + j2] += loc[(j0 * P + j1) * P + j2];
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
        ] {
            let (d, n) = (grid.dim(), grid.num_nodes());
            for (nc, skew) in [(1, false), (d, false), (1, true), (d, true)] {
                let w = field(d * n, 3);
                let u = field(nc * n, 11);
                let mut got = vec![0.0; nc * n];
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
    fn the_skew_form_does_no_work_on_u() {
        for grid in [Grid::new(&[0.0, 0.0], &[1.0, 1.0], &[5, 4], 2).unwrap(), Grid::new(&[0.0, 0.0, 0.0], &[1.0, 1.0, 2.0], &[3, 2, 4], 2).unwrap()] {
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
