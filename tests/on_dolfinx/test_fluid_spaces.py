"""The dolfinx back end's two fluids, the slab-split lattice (SlabFluidSpaces, "lattice") and the
UFL-assembled one (DolfinxFluidSpaces, "assembled"), against scikit-fem's BoxFluidSpaces: the same
discrete operators and solves, compared after reordering the DoFs by their coordinates (scikit-fem
is in lattice order). On one rank here; on two in test_distributed_coupling.py."""

from __future__ import annotations

import numpy as np
import pytest

from afsi.backends import base, lattice
from afsi.backends.dolfinx import KERNELS, SOLVERS, DolfinxFluidSpaces
from afsi.backends.skfem import BoxFluidSpaces

BOXES = {
    2: ((0.0, -0.5), (1.5, 0.5), (6, 4)),
    3: ((0.0, -0.5, 0.2), (1.5, 0.5, 1.0), (3, 2, 2)),
}
TOL = 1e-12  # operators: round-off
SOLVE_TOL = 1e-11  # Krylov solves converged to rtol 1e-13


def rel(a, b):
    return float(np.abs(np.asarray(a) - np.asarray(b)).max() / np.abs(b).max())


def skfem_helmholtz(s, *args, **kw):
    """scikit-fem's solver, wherever it lives (BoxFluidSpaces.helmholtz, or afsi.fluid's _Helmholtz)."""
    if hasattr(s, "helmholtz"):
        return s.helmholtz(*args, **kw)
    from afsi.fluid import _Helmholtz

    return _Helmholtz(s, *args, **kw)


class Pair:
    def __init__(self, dim, kernels):
        lo, hi, cells = BOXES[dim]
        self.dim = dim
        self.d = base.get("dolfinx").fluid_spaces(lo, hi, cells, 2, _world(), kernels=kernels)
        self.s = BoxFluidSpaces(lo, hi, cells)
        self.pv = self.d.velocity_grid.locate(self.d.velocity_points.T)  # lattice index of each dolfinx DoF
        self.pp = self.d.pressure_grid.locate(self.d.pressure_points.T)


def _world():
    from mpi4py import MPI

    return MPI.COMM_WORLD


_PAIRS: dict[tuple[int, str], Pair] = {}


def _pair(dim, kernels):
    if (dim, kernels) not in _PAIRS:
        _PAIRS[(dim, kernels)] = Pair(dim, kernels)
    return _PAIRS[(dim, kernels)]


@pytest.fixture(params=[(dim, k) for k in KERNELS for dim in (2, 3)], ids=lambda p: f"{p[0]}d-{p[1]}")
def pair(request):
    return _pair(*request.param)


# each fluid's own solver strategies
STRATEGIES = [("lattice", s) for s in lattice.SOLVERS] + [("assembled", s) for s in SOLVERS]


def test_the_two_fluids():
    assert isinstance(_pair(2, "lattice").d, lattice.SlabFluidSpaces) and _pair(2, "lattice").d.kernels == "lattice"
    assert isinstance(_pair(2, "assembled").d, DolfinxFluidSpaces) and _pair(2, "assembled").d.kernels == "assembled"


def test_layout(pair):
    d, s = pair.d, pair.s
    assert d.dim == pair.dim and d.order == 2 and d.faces == s.faces
    # one rank: every lattice node once, owned
    assert d.n_velocity == d.n_owned_velocity == s.n_velocity
    assert d.n_pressure == d.n_owned_pressure == s.n_pressure
    assert np.array_equal(np.sort(pair.pv), np.arange(s.n_velocity))
    assert np.array_equal(np.sort(pair.pp), np.arange(s.n_pressure))
    np.testing.assert_allclose(d.velocity_points, s.velocity_points[:, pair.pv], atol=1e-14)
    np.testing.assert_allclose(d.pressure_points, s.pressure_points[:, pair.pp], atol=1e-14)
    for face in d.faces:
        for space, perm in (("velocity", pair.pv), ("pressure", pair.pp)):
            dofs = d.face_dofs(face, space)
            assert dofs.dtype == np.int64 and np.all(np.diff(dofs) > 0)
            assert np.array_equal(np.sort(perm[dofs]), s.face_dofs(face, space))
    with pytest.raises(ValueError, match="unknown face 'w-'"):
        d.face_dofs("w-")


def test_both_back_ends_are_the_fluid_spaces_protocol(pair):
    from afsi.backends.base import FluidSpaces

    assert isinstance(pair.d, FluidSpaces) and isinstance(pair.s, FluidSpaces)


def test_operators_equal_scikit_fem(pair, rng):
    d, s, pv, pp, dim = pair.d, pair.s, pair.pv, pair.pp, pair.dim
    u = rng.standard_normal((dim, s.n_velocity))
    w = rng.standard_normal((dim, s.n_velocity))
    p = rng.standard_normal(s.n_pressure)
    checks = {
        "mass": (d.mass(u[0, pv]), s.mass(u[0])[pv]),
        "mass rows": (d.mass(u[:, pv]), s.mass(u)[:, pv]),
        "pressure_mass": (d.pressure_mass(p[pp]), s.pressure_mass(p)[pp]),
        "stiffness": (d.stiffness(u[:, pv]), s.stiffness(u)[:, pv]),
        "divergence": (d.divergence(u[:, pv]), s.divergence(u)[pp]),
        "gradient": (d.gradient(p[pp]), s.gradient(p)[:, pv]),
        "convection": (d.convection(w[:, pv], u[:, pv]), s.convection(w, u)[:, pv]),
        "skew convection": (d.skew_convection(w[:, pv], u[:, pv]), s.skew_convection(w, u)[:, pv]),
    }
    for name, (a, b) in checks.items():
        assert a.shape == b.shape, name
        r = rel(a, b)
        print(f"{dim}D {name}: relative difference {r:.1e}")
        assert r < TOL, name


def test_convection_quadrature_is_exact(pair):
    """``z . convection(w, u)`` = ``int (w . grad u_0) z`` for Q2 fields ``w = (f, 0, ..)``,
    ``u_0 = z = f``, ``f = prod_a x_a^2``: the integrand ``2 x^5 prod_{a>0} x_a^6`` has degree 6 per
    axis, and the integral is known in closed form (a 3-point Gauss rule would miss it)."""
    d = pair.d
    x = d.velocity_points
    f = np.prod(x**2, axis=0)
    w = np.zeros((d.dim, d.n_velocity))
    w[0] = f
    load = d.convection(w, w)[0]
    lo, hi = np.asarray(d.lower), np.asarray(d.upper)
    exact = 2 * (hi[0] ** 6 - lo[0] ** 6) / 6 * np.prod((hi[1:] ** 7 - lo[1:] ** 7) / 7)
    assert abs(f @ load - exact) < 1e-13 * abs(exact)


def _velocity_solve_data(pair, rng):
    s, dim = pair.s, pair.dim
    b = rng.standard_normal((dim, s.n_velocity))
    g = np.zeros((dim, s.n_velocity))
    X = s.velocity_points
    inflow = s.face_dofs("x-")
    g[0, inflow] = 1.0 + X[1, inflow] ** 2  # a nonzero lifted velocity on the inflow face
    g[1, inflow] = 0.3 * X[0, inflow] + 0.2
    for f in ("y-", "y+"):  # no-slip wins on the edges
        g[:, s.face_dofs(f)] = 0.0
    faces = ["x-"] + [f for f in s.faces if f[0] != "x"]
    return b, g, faces


@pytest.mark.parametrize("dim", (2, 3))
@pytest.mark.parametrize("kernels, strategy", STRATEGIES)
def test_helmholtz_equals_scikit_fem(dim, kernels, strategy, rng):
    pair = _pair(dim, kernels)
    d, s, pv, pp = pair.d, pair.s, pair.pv, pair.pp
    b, g, faces = _velocity_solve_data(pair, rng)
    alpha, beta = 1.0 / 1e-3, 0.05
    ref = skfem_helmholtz(s, "velocity", alpha, beta, faces, "fastdiag", lift=True).solve(b, g)
    got = d.helmholtz("velocity", alpha, beta, faces, strategy, lift=True).solve(b[:, pv], g[:, pv])
    r = rel(got, ref[:, pv])
    print(f"{pair.dim}D {strategy} lifted momentum: {r:.1e}")
    assert r < SOLVE_TOL
    assert np.abs(got[:, d.face_dofs("x-")] - g[:, pv][:, d.face_dofs("x-")]).max() == 0.0
    # without lifting: solved with zero Dirichlet data, then x = g there (the projection's mass solve)
    ref = skfem_helmholtz(s, "velocity", 1.0, 0.0, faces, "fastdiag", lift=False).solve(b, g)
    got = d.helmholtz("velocity", 1.0, 0.0, faces, strategy, lift=False).solve(b[:, pv], g[:, pv])
    assert rel(got, ref[:, pv]) < SOLVE_TOL
    one = d.helmholtz("velocity", alpha, beta, faces, strategy, lift=True).solve(b[0, pv])
    assert rel(one, skfem_helmholtz(s, "velocity", alpha, beta, faces, "fastdiag", lift=True).solve(b[0])[pv]) < SOLVE_TOL

    p = rng.standard_normal(s.n_pressure)
    ref = skfem_helmholtz(s, "pressure", 0.0, 1.0, ["x+"], "fastdiag", lift=False).solve(p)
    got = d.helmholtz("pressure", 0.0, 1.0, ["x+"], strategy, lift=False).solve(p[pp])
    r = rel(got, ref[pp])
    print(f"{pair.dim}D {strategy} pressure with a traction face: {r:.1e}")
    assert r < SOLVE_TOL

    # pure Neumann, pinned: zero mean; an inconsistent b is handled as fast diagonalization does
    hd = d.helmholtz("pressure", 0.0, 1.0, [], strategy, lift=False, pin=True)
    ref = skfem_helmholtz(s, "pressure", 0.0, 1.0, [], "fastdiag", lift=False, pin=True).solve(p)
    got = hd.solve(p[pp])
    r = rel(got, ref[pp])
    print(f"{pair.dim}D {strategy} pinned pressure: {r:.1e}")
    assert r < SOLVE_TOL
    assert abs(got @ d.pressure_mass(np.ones(d.n_pressure))) < 1e-12 * np.abs(got).max()
    pc = p - p.mean()  # consistent: scikit-fem's pinned sparse solve agrees too
    assert rel(hd.solve(pc[pp]), skfem_helmholtz(s, "pressure", 0.0, 1.0, [], "direct", lift=False, pin=True).solve(pc)[pp]) < SOLVE_TOL


def test_solver_and_kernel_names(pair):
    d = pair.d
    valid = "auto, fastdiag" if d.kernels == "lattice" else "auto, cg, amg, direct"
    with pytest.raises(ValueError, match=f"unknown solver 'lu'.*{valid}"):
        d.helmholtz("velocity", 1.0, 1.0, list(d.faces), "lu", lift=False)
    assert DolfinxFluidSpaces.SOLVERS == SOLVERS and DolfinxFluidSpaces.AUTO_SOLVER in SOLVERS
    assert lattice.SlabFluidSpaces.SOLVERS == lattice.SOLVERS and lattice.SlabFluidSpaces.AUTO_SOLVER == "fastdiag"
    if d.kernels == "assembled":  # "auto": PETSc's Krylov solvers, per system
        assert d.helmholtz("velocity", 1.0, 1e-3, list(d.faces), "auto", lift=False).strategy == "cg"
    with pytest.raises(ValueError, match="unknown kernels 'ufl'; valid: lattice, assembled"):
        base.get("dolfinx").fluid_spaces(*BOXES[2], 2, _world(), kernels="ufl")


def test_evaluate_at_points(pair, rng):
    d, s, pv, dim = pair.d, pair.s, pair.pv, pair.dim
    u = rng.standard_normal((dim, s.n_velocity))
    lo, hi = np.asarray(d.lower), np.asarray(d.upper)
    pts = lo + (hi - lo) * rng.random((30, dim))
    pts[0] = lo  # a corner, a wall, and a mesh vertex inside
    pts[1, 0] = hi[0]
    pts[2] = d.velocity_points[:, np.flatnonzero(pv == s.n_velocity // 2)[0]]
    got = d.evaluate(u[:, pv], pts)
    ref = s.probes(pts) @ u.T
    assert got.shape == (30, dim)
    assert rel(got, ref) < TOL
    with pytest.raises(ValueError, match="point 0 .* outside the fluid box"):
        d.evaluate(u[:, pv], hi[None, :] + 0.1)


def test_lattice_round_trip_and_reductions(pair, rng):
    d, s, pv, pp, dim = pair.d, pair.s, pair.pv, pair.pp, pair.dim
    u = rng.standard_normal((dim, s.n_velocity))
    p = rng.standard_normal(s.n_pressure)
    assert np.array_equal(d.to_lattice(u[:, pv]), u)
    assert np.array_equal(d.to_lattice(p[pp], "pressure"), p)
    assert np.array_equal(d.from_lattice(u), u[:, pv])
    assert np.array_equal(d.to_lattice(d.from_lattice(p, "pressure"), "pressure"), p)
    assert d.max_abs(u[:, pv]) == np.abs(u).max() and d.max_abs(p[pp]) == np.abs(p).max()
    assert d.all_finite(u) and not d.all_finite(np.where(u > 1.0, np.nan, u))
