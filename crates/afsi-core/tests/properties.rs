//! Property-based tests of the coupling core over random grids, kernels, points and values.

use afsi_core::{Grid, Kernel, Plan, ALL_KERNELS};
use proptest::prelude::*;

#[derive(Debug, Clone)]
struct Case {
    grid: Grid,
    kernel: Kernel,
    /// Fractions in [0, 1] of the box per coordinate (exact walls included).
    frac: Vec<f64>,
    values: Vec<f64>,
    field: Vec<f64>,
    nc: usize,
}

fn fraction() -> impl Strategy<Value = f64> {
    prop_oneof![1 => Just(0.0), 1 => Just(1.0), 8 => 0.0..=1.0f64]
}

fn case() -> impl Strategy<Value = Case> {
    (2usize..=3, 1usize..=2, 0usize..6, 1usize..=4, 1usize..40)
        .prop_flat_map(|(dim, order, ki, nc, m)| {
            (
                prop::collection::vec((-5.0..5.0f64, 0.1..4.0f64, 2usize..10), dim),
                Just(order),
                Just(ALL_KERNELS[ki]),
                Just(nc),
                prop::collection::vec(fraction(), m * dim),
                prop::collection::vec(-1.0..1.0f64, m * nc),
                Just(dim),
            )
        })
        .prop_flat_map(|(axes, order, kernel, nc, frac, values, _dim)| {
            let lower: Vec<f64> = axes.iter().map(|a| a.0).collect();
            let upper: Vec<f64> = axes.iter().map(|a| a.0 + a.1).collect();
            let cells: Vec<usize> = axes.iter().map(|a| a.2).collect();
            let grid = Grid::new(&lower, &upper, &cells, order).unwrap();
            let n = grid.num_nodes();
            (Just(grid), Just(kernel), Just(frac), Just(values), prop::collection::vec(-1.0..1.0f64, n * nc), Just(nc))
        })
        .prop_map(|(grid, kernel, frac, values, field, nc)| Case { grid, kernel, frac, values, field, nc })
}

fn points(c: &Case) -> Vec<f64> {
    let d = c.grid.dim();
    c.frac
        .iter()
        .enumerate()
        .map(|(i, &t)| {
            let a = i % d;
            let (lo, hi) = (c.grid.lower()[a], c.grid.upper()[a]);
            if t == 1.0 {
                hi
            } else {
                (lo + t * (hi - lo)).min(hi)
            }
        })
        .collect()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    #[test]
    fn spread_is_the_adjoint_of_interpolate(c in case()) {
        let x = points(&c);
        let plan = Plan::new(&c.grid, c.kernel, &x).unwrap();
        let f = plan.spread(&c.values, c.nc).unwrap();
        let u = plan.interpolate(&c.field, c.nc).unwrap();
        let lhs: f64 = f.iter().zip(&c.field).map(|(a, b)| a * b).sum::<f64>() * c.grid.lattice_cell_volume();
        let rhs: f64 = u.iter().zip(&c.values).map(|(a, b)| a * b).sum();
        let scale = c.values.iter().map(|v| v.abs()).sum::<f64>().max(1e-300);
        prop_assert!((lhs - rhs).abs() <= 1e-12 * scale, "{} vs {}", lhs, rhs);
    }

    #[test]
    fn stencil_rows_are_the_interpolation_weights(c in case()) {
        let x = points(&c);
        let plan = Plan::new(&c.grid, c.kernel, &x).unwrap();
        let (nodes, weights) = plan.stencils();
        let size = plan.stencil_size();
        prop_assert_eq!(nodes.len(), plan.num_points() * size);
        let u = plan.interpolate(&c.field, c.nc).unwrap();
        for (a, (n, w)) in nodes.chunks(size).zip(weights.chunks(size)).enumerate() {
            for k in 0..c.nc {
                let by_rows: f64 = n.iter().zip(w).map(|(&i, &wi)| wi * c.field[i as usize * c.nc + k]).sum();
                prop_assert!((by_rows - u[a * c.nc + k]).abs() <= 1e-13, "{} vs {}", by_rows, u[a * c.nc + k]);
            }
            // a node appears at most once with a nonzero weight
            let mut seen: Vec<u64> = n.iter().zip(w).filter(|(_, &wi)| wi != 0.0).map(|(&i, _)| i).collect();
            let len = seen.len();
            seen.sort_unstable();
            seen.dedup();
            prop_assert_eq!(seen.len(), len);
        }
    }

    #[test]
    fn interior_points_see_a_partition_of_unity(c in case()) {
        let d = c.grid.dim();
        let half = c.kernel.width() as f64 / 2.0;
        let x = points(&c);
        let plan = Plan::new(&c.grid, c.kernel, &x).unwrap();
        let ones = plan.interpolate(&vec![1.0; c.grid.num_nodes()], 1).unwrap();
        for (p, v) in x.chunks(d).zip(&ones) {
            let interior = (0..d).all(|a| {
                let s = c.grid.lattice_coordinate(a, p[a]);
                s >= half - 1.0 + 1e-9 && s <= (c.grid.shape()[a] - 1) as f64 - (half - 1.0) - 1e-9
            });
            // Weights are never negative and never sum above one; inside they sum to one.
            prop_assert!(*v <= 1.0 + 1e-13 && *v >= 0.0);
            if interior {
                prop_assert!((v - 1.0).abs() < 1e-13, "sum of weights {} at {:?}", v, p);
            }
        }
    }

    #[test]
    fn thread_count_does_not_change_a_bit(c in case()) {
        let x = points(&c);
        let run = |t: usize| {
            rayon::ThreadPoolBuilder::new().num_threads(t).build().unwrap().install(|| {
                let plan = Plan::new(&c.grid, c.kernel, &x).unwrap();
                (plan.spread(&c.values, c.nc).unwrap(), plan.interpolate(&c.field, c.nc).unwrap())
            })
        };
        let (s1, i1) = run(1);
        let (s2, i2) = run(2);
        prop_assert!(s1.iter().zip(&s2).all(|(a, b)| a.to_bits() == b.to_bits()));
        prop_assert!(i1.iter().zip(&i2).all(|(a, b)| a.to_bits() == b.to_bits()));
    }

    #[test]
    fn points_outside_are_errors_naming_the_point(c in case(), which in 0usize..40, axis in 0usize..3, above in any::<bool>()) {
        let d = c.grid.dim();
        let mut x = points(&c);
        let m = x.len() / d;
        let (i, a) = (which % m, axis % d);
        let eps = 1e-9 * (c.grid.upper()[a] - c.grid.lower()[a]);
        x[i * d + a] = if above { c.grid.upper()[a] + eps } else { c.grid.lower()[a] - eps };
        let e = Plan::new(&c.grid, c.kernel, &x).unwrap_err().to_string();
        let first_bad = x.chunks(d).position(|p| !c.grid.contains(p)).unwrap();
        prop_assert_eq!(first_bad, i);
        let needle = format!("point {i} at");
        prop_assert!(e.contains(&needle) && e.contains("outside the box"), "{}", e);
    }
}
