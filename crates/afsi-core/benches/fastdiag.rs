//! Criterion benches of the fast-diagonalization solver: set-up and one solve of
//! `(alpha M + beta K) x = b` on the valve channel's Q2 lattice (2D) and on 3D boxes, and its
//! floating-point rate against the machine's dense matrix-multiply rate.
//!
//! The `rate` group reports throughput in floating-point operations per second ("elem/s"):
//! the momentum solve of the paper-scale 3D fluid (64^3 Q2 cells, no-slip box, three velocity
//! components at once; [`FastDiag::solve_flops`] counts its work), the pure mass solve of the
//! projection (banded substitutions only), and faer's matrix product on the shapes the solver's
//! contractions use (the last-axis contraction: (3 x 127 x 127) x 127 times 127 x 127; one
//! middle-axis slab: 127 x 127 times 127 x 127) and on square 1024 matrices (the roof).
//! Run: `cargo bench -p afsi-core --bench fastdiag`.

use afsi_core::{Boundary, FastDiag, Grid};
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};
use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, Par};
use std::hint::black_box;

fn solve(c: &mut Criterion) {
    use Boundary::{Dirichlet as D, Neumann as N};
    let cases = [
        ("valve_256x64_q2", Grid::new(&[0.0, 0.0], &[8.0, 1.61], &[256, 64], 2).unwrap(), vec![[D, N], [D, D]]),
        ("box_32^3_q2", Grid::new(&[0.0; 3], &[1.0; 3], &[32, 32, 32], 2).unwrap(), vec![[D, D]; 3]),
        ("box_64^3_q1", Grid::new(&[0.0; 3], &[1.0; 3], &[64, 64, 64], 1).unwrap(), vec![[D, D]; 3]),
    ];
    let mut grp = c.benchmark_group("fastdiag");
    grp.sample_size(10);
    for (name, g, bcs) in cases {
        grp.bench_function(BenchmarkId::new("setup", name), |b| b.iter(|| FastDiag::new(&g, &bcs, 100.0 / 1e-4, 10.0).unwrap()));
        let fd = FastDiag::new(&g, &bcs, 100.0 / 1e-4, 10.0).unwrap();
        let rhs: Vec<f64> = (0..g.num_nodes()).map(|i| (i % 17) as f64).collect();
        let mut x = vec![0.0; g.num_nodes()];
        grp.bench_function(BenchmarkId::new("solve", name), |b| b.iter(|| fd.solve(black_box(&rhs), &mut x).unwrap()));
    }
    grp.finish();
}

fn rate(c: &mut Criterion) {
    let g = Grid::new(&[-2.0, -2.0, -3.6], &[2.0, 2.0, 0.8], &[64, 64, 64], 2).unwrap();
    let bcs = vec![[Boundary::Dirichlet; 2]; 3];
    let n = g.num_nodes();
    let rhs: Vec<f64> = (0..3 * n).map(|i| (i % 17) as f64).collect();
    let mut x = vec![0.0; 3 * n];
    let mut grp = c.benchmark_group("rate");
    grp.sample_size(10);
    // rho / dt M + mu K of ventricle3d (rho 1, mu 0.04, dt 5e-5), and the mass alone.
    for (name, alpha, beta) in [("momentum_64^3_q2_x3", 1.0 / 5e-5, 0.04), ("mass_64^3_q2_x3", 1.0, 0.0)] {
        let fd = FastDiag::new(&g, &bcs, alpha, beta).unwrap();
        grp.throughput(Throughput::Elements(fd.solve_flops(3) as u64));
        grp.bench_function(name, |b| b.iter(|| fd.solve_many(black_box(&rhs), &mut x, 3).unwrap()));
    }
    let fill = |r: usize, c: usize| Mat::<f64>::from_fn(r, c, |i, j| ((i * 7 + j * 13) % 11) as f64 - 5.0);
    for (name, m, k) in [("matmul_48387x127x127", 3 * 127 * 127, 127), ("matmul_127x127x127", 127, 127), ("matmul_1024^3", 1024, 1024)] {
        let (a, b) = (fill(m, k), fill(k, k));
        let mut out = Mat::<f64>::zeros(m, k);
        grp.throughput(Throughput::Elements((2 * m * k * k) as u64));
        grp.bench_function(name, |bch| bch.iter(|| matmul(out.as_mut(), Accum::Replace, black_box(a.as_ref()), b.as_ref(), 1.0, Par::rayon(0))));
    }
    grp.finish();
}

criterion_group!(benches, solve, rate);
criterion_main!(benches);
