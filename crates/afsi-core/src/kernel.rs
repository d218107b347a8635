//! Regularized delta kernels: 1D functions phi(r) of the distance r in lattice spacings, used in
//! 2D and 3D as tensor products `delta_h(x) = prod_a phi(x_a / h_a) / h_a`.
//!
//! | name       | width | formula (r = distance in lattice spacings)                                            | source |
//! |------------|-------|-----------------------------------------------------------------------------------------|--------|
//! | `linear`   | 2     | 1 - \|r\|                                                                                | hat function |
//! | `ib3`      | 3     | (1 + sqrt(1 - 3r²))/3 for \|r\| <= 1/2; (5 - 3\|r\| - sqrt(1 - 3(1 - \|r\|)²))/6 for 1/2 <= \|r\| <= 3/2 | Roma, Peskin & Berger, J. Comput. Phys. 153 (1999) 509 |
//! | `ib4`      | 4     | (3 - 2\|r\| + sqrt(1 + 4\|r\| - 4r²))/8 for \|r\| <= 1; (5 - 2\|r\| - sqrt(-7 + 12\|r\| - 4r²))/8 for 1 <= \|r\| <= 2 | Peskin, Acta Numerica 11 (2002) 479, eq. 6.27 |
//! | `ib6`      | 6     | Bao, Kaiser & Peskin's six-point kernel with K = 59/60 (1 - sqrt(1 - 3220/3481)) = 59/60 - sqrt(29)/20 (see [`Ib6`]) | Bao, Kaiser & Peskin, J. Comput. Phys. 316 (2016) 139; IBAMR's IB_6 |
//! | `bspline3` | 3     | 3/4 - r² for \|r\| <= 1/2; (3/2 - \|r\|)²/2 for 1/2 <= \|r\| <= 3/2                     | quadratic B-spline (order 3) |
//! | `bspline4` | 4     | 2/3 - r² + \|r\|³/2 for \|r\| <= 1; (2 - \|r\|)³/6 for 1 <= \|r\| <= 2                  | cubic B-spline (order 4) |
//!
//! Every kernel is even, vanishes for |r| >= width/2, and satisfies the partition of unity
//! `sum_j phi(r - j) = 1` and the zero first moment `sum_j (r - j) phi(r - j) = 0` for every r.
//! IB_4 and IB_6 also keep `sum_j phi(r - j)^2` constant (3/8 for IB_4).
//!
//! For speed the kernels are evaluated per point and axis as a whole stencil: given the lattice
//! coordinate `s` of a point along one axis, [`KernelFn::weights`] returns the first node `i0` of
//! its stencil and the `W` weights `phi(s - i0 - j)`, j = 0..W, sharing one square root.

use crate::error::CoreError;

/// The kernels known to the core.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Kernel {
    /// Piecewise linear hat, width 2.
    Linear,
    /// Roma-Peskin-Berger three-point kernel.
    Ib3,
    /// Peskin's four-point kernel (the default).
    Ib4,
    /// Bao-Kaiser-Peskin six-point kernel with three continuous derivatives.
    Ib6,
    /// Quadratic B-spline, width 3.
    BSpline3,
    /// Cubic B-spline, width 4.
    BSpline4,
}

/// Every kernel, in the order of [`Kernel::NAMES`].
pub const ALL_KERNELS: [Kernel; 6] = [Kernel::Linear, Kernel::Ib3, Kernel::Ib4, Kernel::Ib6, Kernel::BSpline3, Kernel::BSpline4];

impl Kernel {
    /// The kernel names accepted by [`Kernel::from_name`].
    pub const NAMES: [&'static str; 6] = ["linear", "ib3", "ib4", "ib6", "bspline3", "bspline4"];

    /// The kernel of the given name (one of [`Kernel::NAMES`]).
    pub fn from_name(name: &str) -> Result<Kernel, CoreError> {
        match Self::NAMES.iter().position(|&n| n == name) {
            Some(i) => Ok(ALL_KERNELS[i]),
            None => Err(CoreError::UnknownKernel(format!("unknown kernel {name:?}; valid kernels: {}", Self::NAMES.join(", ")))),
        }
    }

    /// The kernel's name.
    pub fn name(self) -> &'static str {
        Self::NAMES[ALL_KERNELS.iter().position(|&k| k == self).unwrap()]
    }

    /// Support width in lattice spacings (number of nodes in the stencil per axis).
    pub fn width(self) -> usize {
        match self {
            Kernel::Linear => 2,
            Kernel::Ib3 | Kernel::BSpline3 => 3,
            Kernel::Ib4 | Kernel::BSpline4 => 4,
            Kernel::Ib6 => 6,
        }
    }

    /// phi(r), r in lattice spacings. Evaluated through the same stencil code as spreading and
    /// interpolation, so that the two can never disagree.
    pub fn phi(self, r: f64) -> f64 {
        if r.is_nan() {
            return f64::NAN;
        }
        if r.abs() >= self.width() as f64 / 2.0 {
            return 0.0;
        }
        // The stencil of a point at lattice coordinate s = r contains node 0 as its entry -i0.
        with_kernel!(self, |K, W| {
            let (i0, w) = <K as KernelFn<W>>::weights(r);
            let j = -i0;
            if (0..W as isize).contains(&j) {
                w[j as usize]
            } else {
                0.0
            }
        })
    }
}

/// A kernel as a stencil of fixed width `W`.
pub trait KernelFn<const W: usize> {
    /// For a point at lattice coordinate `s` along one axis: the first stencil node
    /// `i0 = floor(s - W/2) + 1` and the weights `phi(s - (i0 + j))` for j = 0..W.
    fn weights(s: f64) -> (isize, [f64; W]);
}

/// `floor(x)` as an integer, for |x| < 2^52. `f64::floor` is a libm call on baseline x86-64
/// (no SSE4.1 `roundsd`); truncation and one comparison are a few instructions.
#[inline(always)]
pub(crate) fn floor_int(x: f64) -> isize {
    let t = x as isize; // truncates toward zero
    t - ((t as f64) > x) as isize
}

/// Splits `s` for an even-width stencil: `(floor(s), s - floor(s))`, the fraction in [0, 1).
#[inline(always)]
fn split_even(s: f64) -> (isize, f64) {
    let f = floor_int(s);
    (f, s - f as f64)
}

/// Splits `s` for an odd-width stencil: `(round(s), s - round(s))`, the fraction in [-1/2, 1/2).
#[inline(always)]
fn split_odd(s: f64) -> (isize, f64) {
    let c = floor_int(s + 0.5);
    (c, s - c as f64)
}

/// Piecewise linear hat.
pub struct Linear;
impl KernelFn<2> for Linear {
    #[inline(always)]
    fn weights(s: f64) -> (isize, [f64; 2]) {
        let (i, r) = split_even(s);
        (i, [1.0 - r, r])
    }
}

/// Roma-Peskin-Berger IB_3.
pub struct Ib3;
impl KernelFn<3> for Ib3 {
    #[inline(always)]
    fn weights(s: f64) -> (isize, [f64; 3]) {
        let (c, r) = split_odd(s);
        // Distances r + 1, r, r - 1; 1 - 3 r^2 >= 1/4 for |r| <= 1/2.
        let q = (1.0 - 3.0 * r * r).sqrt();
        (c - 1, [(2.0 - 3.0 * r - q) / 6.0, (1.0 + q) / 3.0, (2.0 + 3.0 * r - q) / 6.0])
    }
}

/// Peskin's IB_4.
pub struct Ib4;
impl KernelFn<4> for Ib4 {
    #[inline(always)]
    fn weights(s: f64) -> (isize, [f64; 4]) {
        let (f, r) = split_even(s);
        // Distances r + 1, r, r - 1, r - 2 all lead to the same root sqrt(1 + 4r - 4r^2).
        let q = (1.0 + 4.0 * r * (1.0 - r)).sqrt();
        let t = 2.0 * r;
        (f - 1, [(3.0 - t - q) * 0.125, (3.0 - t + q) * 0.125, (1.0 + t + q) * 0.125, (1.0 + t - q) * 0.125])
    }
}

/// Bao, Kaiser & Peskin (2016) six-point kernel with `K = 59/60 - sqrt(29)/20`, the smallest K for
/// which the kernel is non-negative and three times continuously differentiable (IBAMR's IB_6).
///
/// With r in [0, 1) the fraction of the point's lattice coordinate, the weight of the farthest node
/// on the right, phi(r - 3), is the root
/// `p_{-3} = (-beta + sqrt(beta^2 - 4 alpha gamma)) / (2 alpha)` of the quadratic from the kernel's
/// sum-of-squares condition, with `alpha = 28`,
/// `beta = 9/4 - 3/2 (K + r^2) + (22/3 - 7K) r - 7/3 r^3`,
/// `gamma = 1/4 ((161/36 - 59/6 K + 5 K^2) r^2/2 + (-109/24 + 5K) r^4/3 + 5/18 r^6)`;
/// the other five weights follow linearly from the moment conditions (the paper's eq. for
/// p_{-2}, p_{-1}, p_0, p_1, p_2).
pub struct Ib6;

/// IB_6's parameter K = 59/60 (1 - sqrt(1 - 3220/3481)).
/// Written as 59/60 - sqrt(29)/20 with sqrt(29)/20 as a literal (no `sqrt` in const context); a test
/// checks it against the formula.
pub const IB6_K: f64 = 59.0 / 60.0 - 0.269_258_240_356_725_2;

impl KernelFn<6> for Ib6 {
    #[inline(always)]
    fn weights(s: f64) -> (isize, [f64; 6]) {
        let (f, r) = split_even(s);
        let k = IB6_K;
        let r2 = r * r;
        let r3 = r2 * r;
        let alpha = 28.0;
        let beta = 9.0 / 4.0 - 1.5 * (k + r2) + (22.0 / 3.0 - 7.0 * k) * r - 7.0 / 3.0 * r3;
        let gamma =
            0.25 * ((161.0 / 36.0 - 59.0 / 6.0 * k + 5.0 * k * k) * 0.5 * r2 + (-109.0 / 24.0 + 5.0 * k) / 3.0 * r2 * r2 + 5.0 / 18.0 * r3 * r3);
        let disc = (beta * beta - 4.0 * alpha * gamma).max(0.0);
        let pm3 = (-beta + disc.sqrt()) / (2.0 * alpha);
        let kr = k + r2;
        let pm2 = -3.0 * pm3 - 1.0 / 16.0 + kr / 8.0 + (3.0 * k - 1.0) / 12.0 * r + r3 / 12.0;
        let pm1 = 2.0 * pm3 + 0.25 + (4.0 - 3.0 * k) / 6.0 * r - r3 / 6.0;
        let p0 = 2.0 * pm3 + 0.625 - 0.25 * kr;
        let pp1 = -3.0 * pm3 + 0.25 - (4.0 - 3.0 * k) / 6.0 * r + r3 / 6.0;
        let pp2 = pm3 - 1.0 / 16.0 + kr / 8.0 - (3.0 * k - 1.0) / 12.0 * r - r3 / 12.0;
        // Nodes floor(s) - 2 .. floor(s) + 3 sit at distances r + 2, ..., r - 3.
        (f - 2, [pp2, pp1, p0, pm1, pm2, pm3])
    }
}

/// Quadratic B-spline.
pub struct BSpline3;
impl KernelFn<3> for BSpline3 {
    #[inline(always)]
    fn weights(s: f64) -> (isize, [f64; 3]) {
        let (c, r) = split_odd(s);
        let a = 0.5 - r;
        let b = 0.5 + r;
        (c - 1, [0.5 * a * a, 0.75 - r * r, 0.5 * b * b])
    }
}

/// Cubic B-spline.
pub struct BSpline4;
impl KernelFn<4> for BSpline4 {
    #[inline(always)]
    fn weights(s: f64) -> (isize, [f64; 4]) {
        let (f, r) = split_even(s);
        let u = 1.0 - r;
        let r2 = r * r;
        let u2 = u * u;
        (f - 1, [u2 * u / 6.0, 2.0 / 3.0 - r2 + 0.5 * r2 * r, 2.0 / 3.0 - u2 + 0.5 * u2 * u, r2 * r / 6.0])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Independent piecewise formulas of the 1D kernels (not via the stencil code).
    fn reference(k: Kernel, r: f64) -> f64 {
        let a = r.abs();
        match k {
            Kernel::Linear => (1.0 - a).max(0.0),
            Kernel::Ib3 if a <= 0.5 => (1.0 + (1.0 - 3.0 * a * a).sqrt()) / 3.0,
            Kernel::Ib3 if a <= 1.5 => (5.0 - 3.0 * a - (1.0 - 3.0 * (1.0 - a) * (1.0 - a)).sqrt()) / 6.0,
            Kernel::Ib4 if a <= 1.0 => (3.0 - 2.0 * a + (1.0 + 4.0 * a - 4.0 * a * a).sqrt()) / 8.0,
            Kernel::Ib4 if a <= 2.0 => (5.0 - 2.0 * a - (-7.0 + 12.0 * a - 4.0 * a * a).max(0.0).sqrt()) / 8.0,
            Kernel::BSpline3 if a <= 0.5 => 0.75 - a * a,
            Kernel::BSpline3 if a <= 1.5 => 0.5 * (1.5 - a) * (1.5 - a),
            Kernel::BSpline4 if a <= 1.0 => 2.0 / 3.0 - a * a + 0.5 * a * a * a,
            Kernel::BSpline4 if a <= 2.0 => (2.0 - a).powi(3) / 6.0,
            _ => 0.0,
        }
    }

    fn samples() -> impl Iterator<Item = f64> {
        (0..=2000).map(|i| i as f64 / 2000.0)
    }

    /// sum_j (r - j)^p phi(r - j) over all integers j.
    fn moment(k: Kernel, r: f64, p: i32) -> f64 {
        (-8..=8).map(|j| (r - j as f64).powi(p) * k.phi(r - j as f64)).sum()
    }

    #[test]
    fn floor_int_is_floor() {
        for x in [-3.0, -2.5, -1e-300, -0.0, 0.0, 1e-300, 0.5, 0.999_999_999_999_999_9, 1.0, 2.0 - 1e-15, 7.25, -7.25, 1e12 + 0.5] {
            assert_eq!(floor_int(x), x.floor() as isize, "{x}");
        }
    }

    #[test]
    fn ib6_k_matches_its_formula() {
        let k = 59.0 / 60.0 * (1.0 - (1.0 - 3220.0_f64 / 3481.0).sqrt());
        assert!((IB6_K - k).abs() < 1e-15, "{IB6_K} vs {k}");
    }

    #[test]
    fn phi_matches_closed_forms() {
        for k in [Kernel::Linear, Kernel::Ib3, Kernel::Ib4, Kernel::BSpline3, Kernel::BSpline4] {
            for i in -4000..=4000 {
                let r = i as f64 / 1000.0;
                let (got, want) = (k.phi(r), reference(k, r));
                assert!((got - want).abs() < 1e-14, "{k:?} phi({r}) = {got}, want {want}");
            }
        }
    }

    #[test]
    fn kernels_are_even_nonnegative_and_compact() {
        for k in ALL_KERNELS {
            let half = k.width() as f64 / 2.0;
            for r in samples().map(|t| t * (half + 1.0)) {
                let v = k.phi(r);
                assert!((v - k.phi(-r)).abs() < 1e-15, "{k:?} not even at {r}");
                assert!(v >= 0.0, "{k:?} negative at {r}: {v}");
                if r >= half {
                    assert_eq!(v, 0.0, "{k:?} nonzero at {r}");
                }
            }
            // Continuous at the edge of the support.
            assert!(k.phi(half - 1e-9) < 1e-6, "{k:?} jumps at the support edge");
        }
    }

    #[test]
    fn partition_of_unity_and_zero_first_moment() {
        for k in ALL_KERNELS {
            for r in samples() {
                assert!((moment(k, r, 0) - 1.0).abs() < 1e-14, "{k:?} sum at {r}");
                assert!(moment(k, r, 1).abs() < 1e-14, "{k:?} first moment at {r}");
                let (_, w) = with_kernel!(k, |K, W| {
                    let (i0, w) = <K as KernelFn<W>>::weights(r + 7.0);
                    (i0, w.iter().sum::<f64>())
                });
                assert!((w - 1.0).abs() < 1e-14, "{k:?} stencil sum at {r}");
            }
        }
    }

    #[test]
    fn ib4_sum_of_squares_is_three_eighths() {
        for r in samples() {
            let s: f64 = (-3..=3).map(|j| Kernel::Ib4.phi(r - j as f64).powi(2)).sum();
            assert!((s - 0.375).abs() < 1e-14, "at {r}: {s}");
        }
    }

    #[test]
    fn ib6_moment_conditions() {
        let k = Kernel::Ib6;
        let sq0: f64 = (-4..=4).map(|j| k.phi(0.3 - j as f64).powi(2)).sum();
        for r in samples() {
            assert!((moment(k, r, 2) - IB6_K).abs() < 1e-13, "second moment at {r}");
            assert!(moment(k, r, 3).abs() < 1e-13, "third moment at {r}");
            let sq: f64 = (-4..=4).map(|j| k.phi(r - j as f64).powi(2)).sum();
            assert!((sq - sq0).abs() < 1e-13, "sum of squares at {r}: {sq} vs {sq0}");
        }
        // Three continuous derivatives: the third difference quotient stays bounded across the
        // piece boundaries at integer r (a jump in phi''' would not make it blow up, a jump in
        // phi'' would).
        let h = 1e-3;
        for b in [0.0, 1.0, 2.0] {
            let d3 = (k.phi(b + 1.5 * h) - 3.0 * k.phi(b + 0.5 * h) + 3.0 * k.phi(b - 0.5 * h) - k.phi(b - 1.5 * h)) / h.powi(3);
            assert!(d3.abs() < 10.0, "third difference at {b}: {d3}");
        }
    }

    #[test]
    fn names_round_trip_and_unknown_names_list_the_valid_ones() {
        for (k, n) in ALL_KERNELS.iter().zip(Kernel::NAMES) {
            assert_eq!(Kernel::from_name(n).unwrap(), *k);
            assert_eq!(k.name(), n);
        }
        let e = Kernel::from_name("ib5").unwrap_err().to_string();
        assert!(e.contains("\"ib5\"") && e.contains("linear, ib3, ib4, ib6, bspline3, bspline4"), "{e}");
    }
}
