//! Criterion benches of spreading and interpolation (ib4, 2 components), 2D and 3D, sweeping the
//! number of points at a fixed lattice and the lattice size at a fixed number of points.
//! Run: `cargo bench -p afsi-core --bench coupling` (or `make bench-rust`).

use afsi_core::{Grid, Kernel, Plan};
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use std::hint::black_box;

fn uniform_points(g: &Grid, m: usize, seed: u64) -> Vec<f64> {
    let mut x = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    (0..m * g.dim())
        .map(|i| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let t = (x >> 11) as f64 / (1u64 << 53) as f64;
            let a = i % g.dim();
            let (lo, hi, h) = (g.lower()[a], g.upper()[a], g.spacing()[a]);
            lo + 2.0 * h + t * (hi - lo - 4.0 * h)
        })
        .collect()
}

fn bench_case(c: &mut Criterion, group: &str, g: &Grid, m: usize, label: String) {
    let x = uniform_points(g, m, 7);
    let plan = Plan::new(g, Kernel::Ib4, &x).unwrap();
    let f = vec![0.5; m * 2];
    let u = vec![0.25; g.num_nodes() * 2];
    let mut lattice = vec![0.0; g.num_nodes() * 2];
    let mut at_points = vec![0.0; m * 2];
    let mut grp = c.benchmark_group(group);
    grp.sample_size(10).throughput(Throughput::Elements(m as u64));
    grp.bench_function(BenchmarkId::new("spread", &label), |b| b.iter(|| plan.spread_add(black_box(&f), 2, &mut lattice).unwrap()));
    grp.bench_function(BenchmarkId::new("interpolate", &label), |b| b.iter(|| plan.interpolate_into(black_box(&u), 2, &mut at_points).unwrap()));
    let mut resort = plan.clone();
    grp.bench_function(BenchmarkId::new("set_points", &label), |b| b.iter(|| resort.set_points(black_box(&x)).unwrap()));
    grp.finish();
}

fn points_sweep(c: &mut Criterion) {
    let g2 = Grid::new(&[0.0, 0.0], &[1.0, 1.0], &[256, 256], 2).unwrap();
    let g3 = Grid::new(&[0.0, 0.0, 0.0], &[1.0, 1.0, 1.0], &[64, 64, 64], 2).unwrap();
    for m in [10_000usize, 100_000, 1_000_000] {
        bench_case(c, "2d_points_513x513", &g2, m, format!("{m}"));
        bench_case(c, "3d_points_129^3", &g3, m, format!("{m}"));
    }
}

fn grid_sweep(c: &mut Criterion) {
    let m = 100_000;
    for cells in [64usize, 256, 1024] {
        let g = Grid::new(&[0.0, 0.0], &[1.0, 1.0], &[cells, cells], 2).unwrap();
        bench_case(c, "2d_grid_100k_points", &g, m, format!("{}^2", 2 * cells + 1));
    }
    for cells in [16usize, 32, 64, 96] {
        let g = Grid::new(&[0.0, 0.0, 0.0], &[1.0, 1.0, 1.0], &[cells, cells, cells], 2).unwrap();
        bench_case(c, "3d_grid_100k_points", &g, m, format!("{}^3", 2 * cells + 1));
    }
}

criterion_group!(benches, points_sweep, grid_sweep);
criterion_main!(benches);
