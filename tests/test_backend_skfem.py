"""The scikit-fem fluid spaces: lattice order, the Kronecker operators against scikit-fem's own
2D/3D assembly, face DoFs, Dirichlet columns and the convection term."""

from __future__ import annotations

import numpy as np
import pytest
import skfem
from skfem.helpers import dot, grad

from afsi.backends.skfem import BoxFluidSpaces, laplace_form, mass_form

CASES = [((0.0, 0.0), (2.0, 1.0), (6, 4), 2), ((0.0, 0.0, 0.0), (1.0, 0.5, 1.0), (3, 2, 3), 2), ((-1.0, 0.0), (1.0, 1.0), (5, 3), 1)]


def lattice(s, A, test="velocity", trial="velocity"):
    """A matrix assembled by scikit-fem on its bases, rows and columns permuted to lattice order."""
    return A.tocsr()[s._perm(test)][:, s._perm(trial)].toarray()


@pytest.mark.parametrize("lower, upper, cells, order", CASES)
def test_kronecker_operators_equal_scikit_fem_assembly(lower, upper, cells, order):
    s = BoxFluidSpaces(lower, upper, cells, order)
    vb, pb = s.vbasis, s.pbasis
    assert s.n_velocity == vb.N and s.n_pressure == pb.N
    np.testing.assert_allclose(s.to_basis_order(s.velocity_points), vb.doflocs, atol=1e-14)
    np.testing.assert_allclose(s.to_basis_order(s.pressure_points, "pressure"), pb.doflocs, atol=1e-14)
    Mv, Kv = lattice(s, mass_form.assemble(vb)), lattice(s, laplace_form.assemble(vb))
    Mp, Kp = lattice(s, mass_form.assemble(pb), "pressure", "pressure"), lattice(s, laplace_form.assemble(pb), "pressure", "pressure")
    rng = np.random.default_rng(0)
    u = rng.standard_normal((s.dim, s.n_velocity))
    p = rng.standard_normal(s.n_pressure)
    tol = dict(rtol=0, atol=1e-12)
    np.testing.assert_allclose(s.mass(u), u @ Mv.T, **tol)
    np.testing.assert_allclose(s.stiffness(u), u @ Kv.T, **tol)
    np.testing.assert_allclose(s.pressure_mass(p), Mp @ p, **tol)
    np.testing.assert_allclose(s.assembled(2.0, 0.5).toarray(), 2 * Mv + 0.5 * Kv, **tol)
    np.testing.assert_allclose(s.assembled(0.0, 1.0, "pressure").toarray(), Kp, **tol)
    B = [lattice(s, skfem.BilinearForm(lambda u, q, w, c=c: grad(u)[c] * q).assemble(vb, pb), "pressure", "velocity") for c in range(s.dim)]
    np.testing.assert_allclose(s.divergence(u), sum(B[c] @ u[c] for c in range(s.dim)), **tol)
    np.testing.assert_allclose(s.gradient(p), np.stack([-B[c].T @ p for c in range(s.dim)]), **tol)
    for c in range(s.dim):
        np.testing.assert_allclose(s.divergence_matrices[c].toarray(), B[c], **tol)
    # The matrices integrate: volume, constants in the kernel, div (x0, 2 x1, [3 x2]).
    assert abs(Mv.sum() - np.prod(np.subtract(upper, lower))) < 1e-12
    assert np.abs(s.stiffness(np.ones(s.n_velocity))).max() < 1e-10
    X = s.velocity_points
    lin = np.stack([(c + 1) * X[c] for c in range(s.dim)])
    np.testing.assert_allclose(s.divergence(lin), sum(range(1, s.dim + 1)) * s.pressure_mass(np.ones(s.n_pressure)), atol=1e-12)


@pytest.mark.parametrize(
    "lower, upper, cells, order, faces",
    [
        ((0.0, 0.0), (2.0, 1.0), (20, 6), 2, ["x-", "y-", "y+"]),
        ((0.0, 0.0, 0.0), (1.0, 0.5, 1.2), (16, 3, 15), 2, ["x-", "x+", "y-", "y+", "z-"]),
        ((-1.0, 0.0), (1.0, 1.0), (17, 16), 1, ["x-", "x+", "y-", "y+"]),
    ],
)
def test_the_inverse_mass_times_the_gradient_in_one_operator(lower, upper, cells, order, faces):
    # The projection's velocity correction M^-1 G p by fast diagonalization as one Kronecker product
    # per component (dense 1D factors, applied by matrix products from 16 pressure nodes an axis) is
    # the mass solve of the gradient, zero on the Dirichlet faces; with the sparse solver it is that.
    s = BoxFluidSpaces(lower, upper, cells, order)
    p = np.random.default_rng(1).standard_normal(s.n_pressure)
    for strategy in ("fastdiag", "direct"):
        m = s.helmholtz("velocity", 2.5, 0.0, faces, strategy, lift=False)
        want = m.solve(s.gradient(p))
        got = m.solve_gradient(p)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-10 * np.abs(want).max())
        D = np.unique(np.concatenate([s.face_dofs(f) for f in faces]))
        assert np.all(got[:, D] == 0.0)
    # A Helmholtz operator (beta > 0) is solved as before
    h = s.helmholtz("velocity", 2.5, 0.1, faces, "fastdiag", lift=False)
    np.testing.assert_array_equal(h.solve_gradient(p), h.solve(s.gradient(p)))


def test_dirichlet_columns_are_the_matrix_columns():
    s = BoxFluidSpaces((0.0, 0.0, 0.0), (1.0, 2.0, 1.0), (2, 3, 2), 2)
    faces = ["x-", "y+", "z-"]
    D, A_D = s.assembled_columns(3.0, 0.7, faces)
    want = np.unique(np.concatenate([s.face_dofs(f) for f in faces]))
    np.testing.assert_array_equal(D, want)
    np.testing.assert_allclose(A_D.toarray(), s.assembled(3.0, 0.7)[:, D].toarray(), rtol=0, atol=1e-12)


def test_face_dofs():
    s = BoxFluidSpaces((0.0, 0.0), (8.0, 1.61), (16, 4), 2)
    X = s.velocity_points
    for face, (axis, value, count) in {"x-": (0, 0.0, 9), "x+": (0, 8.0, 9), "y-": (1, 0.0, 33), "y+": (1, 1.61, 33)}.items():
        d = s.face_dofs(face)
        assert len(d) == count and np.allclose(X[axis, d], value)
    assert len(s.face_dofs("x+", "pressure")) == 5
    assert np.allclose(s.pressure_points[0, s.face_dofs("x+", "pressure")], 8.0)
    with pytest.raises(ValueError, match="valid faces: x-, x\\+, y-, y\\+"):
        s.face_dofs("z-")


@pytest.mark.parametrize("lower, upper, cells, order", CASES[:2])
def test_convection_matches_direct_assembly(lower, upper, cells, order):
    s = BoxFluidSpaces(lower, upper, cells, order)
    X = s.velocity_points
    # Smooth (non-polynomial) fields, interpolated at the DoFs.
    w = np.stack([np.sin(X[0] + 0.3 * c) * np.cos(X[1] - c) for c in range(s.dim)])
    u = np.stack([np.cos(2 * X[0]) * X[1] ** 2 + c for c in range(s.dim)])
    got = s.convection(w, u)
    vb = s.vbasis

    @skfem.LinearForm
    def adv(v, p):
        return dot(p["w"], grad(p["u"])) * v

    wf = skfem.DiscreteField(value=np.array([np.asarray(vb.interpolate(s.to_basis_order(wc))) for wc in w]))
    for c in range(s.dim):
        want = s.from_basis_order(adv.assemble(vb, w=wf, u=vb.interpolate(s.to_basis_order(u[c]))))
        np.testing.assert_allclose(got[c], want, rtol=0, atol=1e-12 * np.abs(want).max())


@pytest.mark.parametrize("lower, upper, cells, order", CASES)
def test_skew_convection_makes_no_energy_and_is_the_convection_where_they_agree(lower, upper, cells, order):
    """``u . N(w, u) = 0`` to round-off for any fields; for a constant ``w`` (divergence-free) and
    a ``u`` that vanishes on the walls (no boundary term) it is the convective form."""
    s = BoxFluidSpaces(lower, upper, cells, order)
    rng = np.random.default_rng(5)
    w, u = rng.standard_normal((2, s.dim, s.n_velocity))
    skew = s.skew_convection(w, u)
    assert abs((u * skew).sum()) < 1e-12 * np.abs(u).sum() * np.abs(skew).max()
    assert abs((u * s.convection(w, u)).sum()) > 1e-3 * np.abs(u).sum() * np.abs(skew).max()
    walls = np.unique(np.concatenate([s.face_dofs(f) for f in s.faces]))
    u[:, walls] = 0.0
    w = np.ones_like(w) * np.arange(1.0, s.dim + 1.0)[:, None]
    np.testing.assert_allclose(s.skew_convection(w, u), s.convection(w, u), rtol=0, atol=1e-12 * np.abs(s.convection(w, u)).max())


def test_point_evaluation_in_lattice_order():
    s = BoxFluidSpaces((0.0, 0.0), (2.0, 1.0), (4, 3), 2)
    X = s.velocity_points
    u = X[0] ** 2 - X[0] * X[1] + 3 * X[1] ** 2  # in the Q2 space: evaluated exactly
    pts = np.array([[0.3, 0.7], [1.9, 0.05], [1.0, 0.5]])
    np.testing.assert_allclose(s.probes(pts) @ u, pts[:, 0] ** 2 - pts[:, 0] * pts[:, 1] + 3 * pts[:, 1] ** 2, atol=1e-13)


def test_bad_boxes_are_value_errors():
    with pytest.raises(ValueError, match="length 2 or 3"):
        BoxFluidSpaces((0.0,), (1.0,), (4,))
    with pytest.raises(ValueError, match="order must be 1 or 2"):
        BoxFluidSpaces((0.0, 0.0), (1.0, 1.0), (4, 4), 3)
