"""DistributedIBInterpolation: serially it is IBInterpolation; on 2 MPI ranks (this file run by
``mpirun`` as a script, see the bottom) the coupling, the operators and the solves of the dolfinx
back end's two fluids (the slab-split lattice and the UFL-assembled one) equal the 1-rank and the
serial scikit-fem results."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from afsi.backends.skfem import BoxFluidSpaces
from afsi.coupling import DistributedIBInterpolation, IBInterpolation

BOXES = {
    2: ((0.0, -0.5), (1.5, 0.5), (12, 8)),
    3: ((0.0, -0.5, 0.2), (1.5, 0.5, 1.0), (8, 4, 4)),
}
KERNELS = ("ib4", "ib6")
NPOINTS = 60
ENV = dict(
    os.environ,
    OMPI_ALLOW_RUN_AS_ROOT="1",
    OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
    OMP_NUM_THREADS="1",
    RAYON_NUM_THREADS="1",
    OMPI_MCA_rmaps_base_oversubscribe="1",
)


def rel(a, b):
    return float(np.abs(np.asarray(a) - np.asarray(b)).max() / np.abs(b).max())


def points(dim, seed=7):
    """Random points in the box, some on and just outside (within the wall tolerance) the walls."""
    lo, hi, cells = BOXES[dim]
    lo, hi = np.asarray(lo), np.asarray(hi)
    h = (hi - lo) / (2 * np.asarray(cells))
    rng = np.random.default_rng(seed)
    X = lo + (hi - lo) * rng.random((NPOINTS, dim))
    X[0] = lo
    X[1] = hi
    X[2:6, 0] = lo[0] + np.array([0.0, 0.3, 1.2, -0.05]) * h[0]
    X[6:9, 1] = hi[1] - np.array([0.0, 0.7, -0.08]) * h[1]
    X[9:12, 0] = 0.5 * (lo[0] + hi[0])  # on the middle plane (a likely partition boundary)
    return X


def forces(dim, seed=8):
    return np.random.default_rng(seed).standard_normal((NPOINTS, dim))


def velocity(x):
    """A smooth velocity field at points ``x`` ``(dim, n)``."""
    dim = x.shape[0]
    u = [np.sin(2 * x[0] + 1) * np.cos(3 * x[1]), np.exp(0.5 * x[0]) * x[1] ** 2 + 0.3]
    if dim == 3:
        u = [c * (1 + x[2]) for c in u] + [np.cos(x[0] + x[1] * x[2])]
    return np.stack(u)


def pressure(x):
    return np.cos(2 * x[0]) * np.sin(x[1] + 0.4) + x[0] * x[-1]


# -- serial: the whole box on one process ---------------------------------------------------------


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("kernel", KERNELS)
def test_serial_equals_ib_interpolation(dim, kernel, rng):
    lo, hi, cells = BOXES[dim]
    s = BoxFluidSpaces(lo, hi, cells)
    X, F = points(dim), forces(dim)
    ref = IBInterpolation(s, kernel)
    perm = rng.permutation(s.n_velocity)  # any local DoF order
    inv = np.argsort(perm)
    ib = DistributedIBInterpolation(
        s.velocity_grid, kernel, s.velocity_points.T[perm], np.ones(s.n_velocity, bool), comm=None, mass=lambda r: s.mass(r[:, inv])[:, perm]
    )
    assert ib.kernel == kernel and ib.subgrid.shape == s.velocity_grid.shape
    u = velocity(s.velocity_points)
    U = ib.fluid_to_solid(u[:, perm], X)
    assert ib.num_local_points == NPOINTS
    assert rel(U, ref.fluid_to_solid(u, X)) < 1e-13
    assert rel(ib.force_density(F), ref.force_density(F)[:, perm]) < 1e-13
    assert rel(ib.solid_to_fluid(F), ref.solid_to_fluid(F)[:, perm]) < 1e-13
    ib.evaluate_current_points(X[:10])  # fewer points, same object
    assert rel(ib.fluid_to_solid(u[:, perm]), ref.fluid_to_solid(u, X[:10])) < 1e-13


@pytest.mark.parametrize("dim", [2, 3])
def test_a_part_of_the_box_spreads_exactly_into_its_dofs(dim):
    """Two "ranks" in one process: one owns the DoFs with x < 0.6, the other those with x >= 0.6 and
    has the ones with 0.5 <= x < 0.6 as ghosts. Each gets the exact density at its DoFs (ghosts
    too), and their interpolations sum to the whole one."""
    lo, hi, _ = BOXES[dim]
    cells = (12, 4) if dim == 2 else (8, 3, 3)
    s = BoxFluidSpaces(lo, hi, cells)
    X, F = points(dim), forces(dim)
    ref = IBInterpolation(s, "ib4")
    x = s.velocity_points
    u = velocity(x)
    left = np.flatnonzero(x[0] < 0.6)
    right = np.flatnonzero(x[0] >= 0.5)  # the nodes with 0.5 <= x < 0.6 are ghosts on the right
    owned_right = x[0, right] >= 0.6
    a = DistributedIBInterpolation(s.velocity_grid, "ib4", x.T[left], np.ones(left.size, bool))
    b = DistributedIBInterpolation(s.velocity_grid, "ib4", x.T[right], owned_right)
    assert a.subgrid.num_nodes < s.velocity_grid.num_nodes and b.subgrid.num_nodes < s.velocity_grid.num_nodes
    f = ref.force_density(F, X)
    assert rel(a.force_density(F, X), f[:, left]) < 1e-13
    assert rel(b.force_density(F, X), f[:, right]) < 1e-13
    assert a.num_local_points < NPOINTS and b.num_local_points < NPOINTS
    U = a.fluid_to_solid(u[:, left]) + b.fluid_to_solid(u[:, right])
    assert rel(U, ref.fluid_to_solid(u)) < 1e-13


def test_errors():
    s = BoxFluidSpaces((0.0, 0.0), (1.0, 1.0), (4, 4))
    grid = s.velocity_grid
    with pytest.raises(ValueError, match="unknown kernel 'ib5'"):
        DistributedIBInterpolation(grid, "ib5", s.velocity_points.T, np.ones(s.n_velocity, bool))
    ib = DistributedIBInterpolation(grid, "ib4", s.velocity_points.T, np.ones(s.n_velocity, bool))
    with pytest.raises(ValueError, match="no points yet"):
        ib.fluid_to_solid(np.zeros((2, s.n_velocity)))
    with pytest.raises(ValueError, match=r"Lagrangian point 1 at \(1.2, 0.5\) is outside the box"):
        ib.set_points([[0.5, 0.5], [1.2, 0.5]])
    with pytest.raises(ValueError, match="needs the velocity mass"):
        ib.solid_to_fluid(np.zeros((1, 2)), [[0.5, 0.5]])
    empty = DistributedIBInterpolation(grid, "ib4", np.zeros((0, 2)), np.zeros(0, bool))  # a rank without DoFs
    assert empty.fluid_to_solid(np.zeros((2, 0)), [[0.5, 0.5]]).shape == (1, 2)
    assert empty.force_density(np.ones((1, 2))).shape == (2, 0)


# -- MPI: this file as a script under mpirun -------------------------------------------------------


def _mpirun(n, out):
    mpirun = shutil.which("mpirun")
    assert mpirun is not None, "mpirun is missing: install mpi-default-bin (make develop-dolfinx does), the MPI test cannot run"
    proc = subprocess.run([mpirun, "-n", str(n), sys.executable, __file__, str(out)], env=ENV, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"mpirun -n {n} failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}"
    assert f"ranks={n}" in proc.stdout, proc.stdout[-2000:]
    return dict(np.load(out))


@pytest.fixture(scope="module")
def mpi_results(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("mpi")
    return {n: _mpirun(n, tmp / f"n{n}.npz") for n in (1, 2)}


@pytest.mark.parametrize("dim", [2, 3])
def test_two_ranks_equal_one_rank_and_scikit_fem(mpi_results, dim):
    one, two = mpi_results[1], mpi_results[2]
    lo, hi, cells = BOXES[dim]
    s = BoxFluidSpaces(lo, hi, cells)
    X, F = points(dim), forces(dim)
    u = velocity(s.velocity_points)
    # the work is split: each rank's sub-lattice and point set are a part of the whole
    sub, npts = two[f"{dim}d_subnodes"], two[f"{dim}d_npoints"]
    assert sub.shape == (2,) and np.all(sub < s.velocity_grid.num_nodes), sub
    assert np.all(npts < NPOINTS) and np.all(npts > 0), npts
    for kernel in KERNELS:
        ref = IBInterpolation(s, kernel)
        key = f"{dim}d_{kernel}"
        U = ref.fluid_to_solid(u, X)
        for res in (one, two):
            assert rel(res[key + "_U"], U) < 1e-12
            assert rel(res[key + "_load"], ref.solid_to_fluid(F, X)) < 1e-12
            assert rel(res[key + "_density"], ref.force_density(F, X)) < 1e-12
        assert rel(two[key + "_U"], one[key + "_U"]) < 1e-12
    p = pressure(s.pressure_points)
    refs = {
        "mass": s.mass(u),
        "stiffness": s.stiffness(u),
        "divergence": s.divergence(u),
        "gradient": s.gradient(p),
        "convection": s.convection(u, u),
        "convection_assembled": s.convection(u, u),
        "skew_convection": s.skew_convection(u, u),
        "skew_convection_assembled": s.skew_convection(u, u),
        "evaluate": s.probes(np.clip(X, lo, hi)) @ u.T,
    }
    for name, want in refs.items():
        for res in (one, two):
            assert rel(res[f"{dim}d_{name}"], want) < 1e-12, name
    for name in ("momentum", "momentum_cg", "momentum_direct", "poisson", "poisson_cg", "poisson_direct"):
        r = rel(two[f"{dim}d_{name}"], one[f"{dim}d_{name}"])
        print(f"{dim}D {name}: 2 ranks vs 1 rank {r:.1e}")
        assert r < 1e-11, name
    faces = ["x-"] + [f for f in s.faces if f[0] != "x"]
    b, g = s.mass(u), _inflow(s, u)
    H = s.helmholtz if hasattr(s, "helmholtz") else None
    if H is not None:
        want = H("velocity", 100.0, 0.1, faces, "fastdiag", lift=True).solve(b, g)
        for name in ("momentum", "momentum_cg", "momentum_direct"):
            assert rel(two[f"{dim}d_{name}"], want) < 1e-11, name
        q = s.divergence(u)
        want = H("pressure", 0.0, 1.0, [], "fastdiag", lift=False, pin=True).solve(q)
        for name in ("poisson", "poisson_cg", "poisson_direct"):
            assert rel(two[f"{dim}d_{name}"], want) < 1e-11, name


def _inflow(spaces, u):
    """``u`` on the x- face, 0 elsewhere and on the no-slip edges (lattice or local: by faces)."""
    g = np.zeros_like(u)
    g[:, spaces.face_dofs("x-")] = u[:, spaces.face_dofs("x-")]
    for f in spaces.faces:
        if f[0] != "x":
            g[:, spaces.face_dofs(f)] = 0.0
    return g


def _worker(out: str) -> None:
    from mpi4py import MPI

    from afsi.backends.dolfinx import DolfinxFluidSpaces
    from afsi.backends.lattice import SlabFluidSpaces

    comm = MPI.COMM_WORLD
    res = {}
    for dim, (lo, hi, cells) in BOXES.items():
        d = SlabFluidSpaces(lo, hi, cells, comm=comm)  # the default: the lattice in slabs
        X, F = points(dim), forces(dim)
        u = velocity(d.velocity_points)
        p = pressure(d.pressure_points)
        for kernel in KERNELS:
            ib = d.coupling(kernel)
            key = f"{dim}d_{kernel}"
            res[key + "_U"] = ib.fluid_to_solid(u, X)
            res[key + "_load"] = d.to_lattice(ib.solid_to_fluid(F))
            res[key + "_density"] = d.to_lattice(ib.force_density(F))
            res[f"{dim}d_subnodes"] = np.array(comm.allgather(ib.subgrid.num_nodes))
            res[f"{dim}d_npoints"] = np.array(comm.allgather(ib.num_local_points))
        res[f"{dim}d_mass"] = d.to_lattice(d.mass(u))
        res[f"{dim}d_stiffness"] = d.to_lattice(d.stiffness(u))
        res[f"{dim}d_divergence"] = d.to_lattice(d.divergence(u), "pressure")
        res[f"{dim}d_gradient"] = d.to_lattice(d.gradient(p))
        res[f"{dim}d_convection"] = d.to_lattice(d.convection(u, u))
        res[f"{dim}d_skew_convection"] = d.to_lattice(d.skew_convection(u, u))
        da = DolfinxFluidSpaces(lo, hi, cells, comm=comm)  # UFL forms, Krylov solves
        ua = velocity(da.velocity_points)
        res[f"{dim}d_convection_assembled"] = da.to_lattice(da.convection(ua, ua))
        res[f"{dim}d_skew_convection_assembled"] = da.to_lattice(da.skew_convection(ua, ua))
        res[f"{dim}d_evaluate"] = d.evaluate(u, np.clip(X, lo, hi))
        faces = ["x-"] + [f for f in d.faces if f[0] != "x"]
        g = _inflow(d, u)
        res[f"{dim}d_momentum"] = d.to_lattice(d.helmholtz("velocity", 100.0, 0.1, faces, "auto", lift=True).solve(d.mass(u), g))
        ga = _inflow(da, ua)
        for strategy in ("direct", "cg"):
            res[f"{dim}d_momentum_{strategy}"] = da.to_lattice(
                da.helmholtz("velocity", 100.0, 0.1, faces, strategy, lift=True).solve(da.mass(ua), ga)
            )
        res[f"{dim}d_poisson"] = d.to_lattice(d.helmholtz("pressure", 0.0, 1.0, [], "auto", lift=False, pin=True).solve(d.divergence(u)), "pressure")
        qa = da.divergence(ua)
        for strategy in ("cg", "direct"):
            pinned = da.helmholtz("pressure", 0.0, 1.0, [], strategy, lift=False, pin=True)
            res[f"{dim}d_poisson_{strategy}"] = da.to_lattice(pinned.solve(qa), "pressure")
    if comm.rank == 0:
        np.savez(out, **res)
        print(f"ranks={comm.size} ok", flush=True)


if __name__ == "__main__":
    _worker(sys.argv[1])
