"""The slab-split lattice (afsi.backends.lattice) on one process: the box spaces' operators to
the bit, the solves to round-off, the layout and the decomposition's arithmetic. On several MPI
ranks: tests/on_dolfinx/test_slab_lattice.py."""

from __future__ import annotations

import numpy as np
import pytest

from afsi.backends.lattice import SlabFluidSpaces, communication_bytes, extended_cells, split_cells
from afsi.backends.skfem import BoxFluidSpaces
from afsi.fluid import ProjectionFluid

BOXES = {2: ((0.0, -0.5), (1.5, 0.5), (6, 4)), 3: ((0.0, -0.5, 0.2), (1.5, 0.5, 1.0), (4, 3, 3))}


def rel(a, b):
    return float(np.abs(np.asarray(a) - np.asarray(b)).max() / np.abs(b).max())


@pytest.fixture(params=[2, 3], ids=lambda d: f"{d}d")
def pair(request):
    lo, hi, cells = BOXES[request.param]
    return SlabFluidSpaces(lo, hi, cells), BoxFluidSpaces(lo, hi, cells)


def test_one_slab_is_the_box(pair, rng):
    s, b = pair
    dim = s.dim
    assert (s.n_velocity, s.n_pressure) == (b.n_velocity, b.n_pressure) == (s.n_owned_velocity, s.n_owned_pressure)
    np.testing.assert_allclose(s.velocity_points, b.velocity_points, rtol=0, atol=1e-15)
    np.testing.assert_allclose(s.pressure_points, b.pressure_points, rtol=0, atol=1e-15)
    for face in s.faces:
        for space in ("velocity", "pressure"):
            assert np.array_equal(s.face_dofs(face, space), b.face_dofs(face, space))
    u, w = rng.standard_normal((2, dim, b.n_velocity))
    p = rng.standard_normal(b.n_pressure)
    # the whole box's 1D matrices and cell lengths: the same sums in the same order
    for name, got, want in (
        ("mass", s.mass(u), b.mass(u)),
        ("pressure mass", s.pressure_mass(p), b.pressure_mass(p)),
        ("stiffness", s.stiffness(u), b.stiffness(u)),
        ("divergence", s.divergence(u), b.divergence(u)),
        ("gradient", s.gradient(p), b.gradient(p)),
        ("convection", s.convection(w, u), b.convection(w, u)),
        ("skew convection", s.skew_convection(u, u), b.skew_convection(u, u)),
    ):
        assert got.shape == want.shape and np.array_equal(got, want), name
    lo, hi = np.asarray(s.lower), np.asarray(s.upper)
    pts = lo + (hi - lo) * rng.random((20, dim))
    pts[0], pts[1] = lo, hi
    assert rel(s.evaluate(u, pts), b.evaluate(u, pts)) < 1e-13
    with pytest.raises(ValueError, match="point 0 .* outside the fluid box"):
        s.evaluate(u, hi[None, :] + 0.1)
    assert np.array_equal(s.to_lattice(u), u) and np.array_equal(s.from_lattice(p, "pressure"), p)
    assert s.max_abs(u) == np.abs(u).max() and s.inner(u, w) == pytest.approx(float(np.sum(u * w)), rel=1e-14)


def test_solves_equal_the_box_spaces(pair, rng):
    s, b = pair
    faces = ["x-"] + [f for f in s.faces if f[0] != "x"]
    X = rng.standard_normal((s.dim, b.n_velocity))
    g = rng.standard_normal(X.shape)
    P = rng.standard_normal((1, b.n_pressure))
    for space, alpha, beta, fs, pin, rhs in (
        ("velocity", 1e3, 0.05, faces, False, X),
        ("velocity", 1.0, 0.0, faces, False, X),  # the correction's mass solve
        ("pressure", 0.0, 1.0, [], True, P),  # pure Neumann: zero mean
        ("pressure", 0.0, 1.0, ["x+"], False, P),
        ("pressure", 2.0, 0.5, ["y-"], False, P),
    ):
        gg = g if space == "velocity" else rng.standard_normal(P.shape)
        want = b.helmholtz(space, alpha, beta, fs, "fastdiag", lift=True, pin=pin).solve(rhs, gg)
        got = s.helmholtz(space, alpha, beta, fs, "auto", lift=True, pin=pin).solve(rhs, gg)
        assert rel(got, want) < 1e-13, (space, alpha, beta, fs)
    with pytest.raises(ValueError, match="unknown solver 'direct'"):
        s.helmholtz("velocity", 1.0, 1.0, faces, "direct", lift=False)
    bcs = {f: ("noslip",) for f in s.faces}
    with pytest.raises(ValueError, match="unknown solver 'cg'; valid: auto, fastdiag .PETSc's cg, amg and direct are the assembled fluid's"):
        ProjectionFluid(s, 1.0, 0.01, 0.01, bcs, solver="cg")


def test_a_channel_flow_steps_as_on_the_box_spaces():
    lo, hi, cells = BOXES[2]
    bcs = {
        "x-": ("velocity", lambda x, t: np.stack([np.sin(np.pi * (x[1] + 0.5)), 0 * x[1]])),
        "x+": ("traction",),
        "y-": ("noslip",),
        "y+": ("noslip",),
    }
    a = ProjectionFluid(SlabFluidSpaces(lo, hi, cells), 1.0, 0.01, 0.01, bcs, convection_form="skew", convection_scheme="ab3")
    b = ProjectionFluid(BoxFluidSpaces(lo, hi, cells), 1.0, 0.01, 0.01, bcs, convection_form="skew", convection_scheme="ab3")
    for _ in range(20):
        a.step()
        b.step()
    assert rel(a.u, b.u) < 1e-13 and rel(a.p, b.p) < 1e-12


def test_the_decomposition():
    assert split_cells(10, 3) == [0, 4, 7, 10]
    assert split_cells(64, 2) == [0, 32, 64]
    with pytest.raises(ValueError, match="3 MPI ranks need at least 6 cells along x"):
        split_cells(5, 3)
    cuts = split_cells(11, 3)  # [0, 4, 8, 11]
    assert [extended_cells(cuts, r) for r in range(3)] == [(0, 5), (2, 9), (6, 11)]  # even starts
    assert communication_bytes((16, 16, 16), 2, 1)["total"] == 0.0
    two = communication_bytes((16, 16, 16), 2, 2)
    assert len(two["per_rank"]) == 2 and two["total"] == max(two["per_rank"])
    # the transposes: 16 m N (P - 1) / P^2 bytes a rank per solve (momentum m = 3 on N = 31^3
    # unknowns, Poisson m = 1 on 17^3) and the correction's 8 dim (n_px + n_vx) n_vy n_vz (P - 1) / P^2
    assert two["transposes"] == pytest.approx(16 * (3 * 31**3 + 17**3) / 4 + 8 * 3 * (17 + 33) * 33 * 33 / 4, rel=0.05)
