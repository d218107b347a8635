"""The immersed-boundary coupling adapter: fluid lattice <-> solid nodes."""

from __future__ import annotations

import numpy as np
import pytest

from afsi import materials, meshes
from afsi.backends.skfem import BoxFluidSpaces
from afsi.coupling import IBInterpolation
from afsi.solid import Solid


@pytest.mark.parametrize("dim", [2, 3])
def test_interpolation_and_spreading_are_adjoint_and_exact_on_linear_fields(dim):
    s = BoxFluidSpaces((0.0,) * dim, (1.0,) * dim, (8,) * dim, 2)
    ib = IBInterpolation(s, "ib4")
    rng = np.random.default_rng(dim)
    X = 0.2 + 0.6 * rng.random((50, dim))  # away from the walls: full stencils
    x = s.velocity_points
    u = np.stack([1.0 + 2 * x[0] - x[1], 0.5 * x[dim - 1] + 3 * x[0]] + ([x[1]] if dim == 3 else []))
    U = ib.fluid_to_solid(u, X)
    want = np.column_stack([1.0 + 2 * X[:, 0] - X[:, 1], 0.5 * X[:, dim - 1] + 3 * X[:, 0]] + ([X[:, 1]] if dim == 3 else []))
    np.testing.assert_allclose(U, want, atol=1e-12)
    F = rng.standard_normal((50, dim))
    f = ib.force_density(F)  # reuses the sort of X
    cell = np.prod(s.velocity_grid.spacing)
    v = rng.standard_normal(u.shape)
    assert abs((f * v).sum() * cell - (F * ib.fluid_to_solid(v)).sum()) < 1e-12 * np.abs(F).sum()
    # Total force is kept (partition of unity away from the walls).
    np.testing.assert_allclose(f.sum(axis=1) * cell, F.sum(axis=0), rtol=1e-12)
    # Both kinds of load vector keep the total force.
    for load in ("adjoint", "mass"):
        np.testing.assert_allclose(IBInterpolation(s, "ib4", load).solid_to_fluid(F, X).sum(axis=1), F.sum(axis=0), rtol=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
def test_the_adjoint_load_keeps_the_power_balance_and_the_mass_load_does_not(dim):
    """``b . v = sum_A F_A . V_A`` for the adjoint load ``b = |cell| f``, to round-off, at the
    walls too; the consistent-mass load ``M f`` (the default) misses it by percents (Q2's unequal
    node masses)."""
    s = BoxFluidSpaces((0.0,) * dim, (1.0,) * dim, (6,) * dim, 2)
    rng = np.random.default_rng(11 + dim)
    X = np.vstack([rng.random((30, dim)), np.zeros((1, dim))])
    F = rng.standard_normal(X.shape)
    v = rng.standard_normal((dim, s.n_velocity))
    adjoint, mass = IBInterpolation(s, "ib4", "adjoint"), IBInterpolation(s, "ib4")
    assert mass.load == "mass"
    power = (F * adjoint.fluid_to_solid(v, X)).sum()
    assert abs((adjoint.solid_to_fluid(F, X) * v).sum() - power) < 1e-12 * np.abs(F).sum() * np.abs(v).max()
    assert abs((mass.solid_to_fluid(F, X) * v).sum() - power) > 1e-2 * abs(power)
    with pytest.raises(ValueError, match="unknown load 'lumped'; valid: adjoint, mass"):
        IBInterpolation(s, "ib4", "lumped")


@pytest.mark.parametrize("dim", [2, 3])
def test_the_mass_adjoint_pair_keeps_the_power_balance_reproduces_constants_and_acts_locally(dim):
    """``coupling.load = "mass_adjoint"``: ``b . v = sum_A F_A . V_A`` to round-off and a constant
    field interpolated exactly, at the walls and in the corner too (where the stencils are cut);
    one unprojected step's velocity change of a point force, ``M^-1 b``, is zero outside the
    kernel's reach, where the adjoint load's spreads over the lattice (the inverse mass's tail);
    the distributed coupling (serial) gives the same."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    from afsi.coupling import DistributedIBInterpolation

    s = BoxFluidSpaces((0.0,) * dim, (1.0,) * dim, (6,) * dim, 2)
    rng = np.random.default_rng(5 + dim)
    X = np.vstack([rng.random((30, dim)), np.zeros((1, dim)), np.r_[0.02, np.ones(dim - 1)][None]])
    F = rng.standard_normal(X.shape)
    v = rng.standard_normal((dim, s.n_velocity))
    pair = IBInterpolation(s, "ib4", "mass_adjoint")
    b, V = pair.solid_to_fluid(F, X), pair.fluid_to_solid(v, X)
    assert abs((b * v).sum() - (F * V).sum()) < 1e-12 * np.abs(F).sum() * np.abs(v).max()
    np.testing.assert_allclose(pair.fluid_to_solid(np.ones((dim, s.n_velocity)), X), 1.0, rtol=0, atol=1e-13)
    grid = s.velocity_grid
    dist = DistributedIBInterpolation(grid, "ib4", grid.node_coordinates(), np.ones(s.n_velocity, bool), mass=s.mass, load="mass_adjoint")
    np.testing.assert_allclose(dist.solid_to_fluid(F, X), b, rtol=0, atol=1e-13 * np.abs(b).max())
    np.testing.assert_allclose(dist.fluid_to_solid(v, X), V, rtol=0, atol=1e-13 * np.abs(V).max())
    M = s.axes[0].Mv
    for a in s.axes[1:]:
        M = sp.kron(M, a.Mv)
    M = sp.csc_matrix(M)
    h = s.velocity_grid.spacing[0]
    point, force = np.full((1, dim), 0.5 + 0.3 * h), np.eye(dim)[:1]
    far = np.abs(s.velocity_points - point.T).max(axis=0) > 2.01 * h  # beyond ib4's reach
    for load, local in (("mass_adjoint", True), ("adjoint", False)):
        change = spla.spsolve(M, IBInterpolation(s, "ib4", load).solid_to_fluid(force, point)[0])
        outside = np.abs(change[far]).max() / np.abs(change).max()
        assert outside < 1e-12 if local else outside > 1e-3


@pytest.mark.parametrize("dim", [2, 3])
def test_the_overlap_is_interpolation_after_spreading(dim):
    """``S* S F = G F / |cell|`` for the kernel overlap ``G``, at the walls too (truncated
    stencils; points on the walls and in the corner); ``G`` symmetric, positive semi-definite,
    and in 2D with ib4 its diagonal is (3/8)^2 away from the walls (the kernel's sum of squares)."""
    s = BoxFluidSpaces((0.0,) * dim, (1.0,) * dim, (6,) * dim, 2)
    ib = IBInterpolation(s, "ib4")
    rng = np.random.default_rng(7 + dim)
    X = np.vstack([rng.random((40, dim)), np.zeros((1, dim)), np.r_[0.5, np.ones(dim - 1)][None]])
    G = ib.overlap(X)
    assert G.shape == (len(X), len(X)) and abs(G - G.T).max() < 1e-15
    F = rng.standard_normal((len(X), dim))
    cell = s.velocity_grid.lattice_cell_volume
    np.testing.assert_allclose(ib.fluid_to_solid(ib.force_density(F)), G @ F / cell, rtol=1e-12, atol=1e-12)
    assert np.linalg.eigvalsh(G.toarray()).min() > -1e-12
    h = s.velocity_grid.spacing[0]
    inside = np.all((X > 2 * h) & (X < 1 - 2 * h), axis=1)
    np.testing.assert_allclose(G.diagonal()[inside], (3 / 8) ** dim, rtol=1e-12)
    assert G.diagonal()[~inside].min() < (3 / 8) ** dim  # truncated at the walls


@pytest.mark.parametrize("dim", [2, 3])
def test_the_response_is_one_inviscid_step_of_the_load(dim):
    """``R F`` is the interpolated velocity change (times ``rho / dt``) of the load of ``F``: for
    the mass load exactly ``W M^-1 (M f) = G F / |cell|``; for the adjoint load with the mass
    matrix lumped by rows (the node masses ``w``, whose sum is the box's volume)."""
    from afsi.coupling import DistributedIBInterpolation, node_masses

    s = BoxFluidSpaces((0.0,) * dim, (1.0, 2.0, 1.5)[:dim], (4, 6, 3)[:dim], 2)
    w = node_masses(s.velocity_grid)
    np.testing.assert_allclose(w, s.mass(np.ones(s.n_velocity)), rtol=1e-13)
    assert abs(w.sum() - np.prod((1.0, 2.0, 1.5)[:dim])) < 1e-12
    rng = np.random.default_rng(3 + dim)
    X = rng.random((25, dim)) * np.array((1.0, 2.0, 1.5)[:dim])
    F = rng.standard_normal(X.shape)
    cell = s.velocity_grid.lattice_cell_volume
    mass, adjoint = IBInterpolation(s, "ib4", "mass"), IBInterpolation(s, "ib4", "adjoint")
    np.testing.assert_allclose(mass.response(X) @ F, mass.overlap(X) @ F / cell, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(adjoint.response(X) @ F, adjoint.fluid_to_solid(adjoint.solid_to_fluid(F, X) / w), rtol=1e-12, atol=1e-12)
    owned = np.ones(s.velocity_grid.num_nodes, bool)
    for load in ("mass", "adjoint"):
        dist = DistributedIBInterpolation(s.velocity_grid, "ib4", s.velocity_grid.node_coordinates(), owned, load=load)
        ref = IBInterpolation(s, "ib4", load).response(X)
        assert abs(dist.response(X) - ref).max() < 1e-13 * abs(ref).max()


@pytest.mark.parametrize("dim", [2, 3])
def test_the_matrix_free_response_is_the_formed_one(dim):
    """:class:`afsi.coupling.Response` applies ``R`` as two sparse products over the touched
    lattice nodes: it equals the formed :func:`afsi.coupling.response` on vectors and on several
    columns at once, for each load, on the serial and the distributed coupling, points at the
    walls included; its diagonal is ``R``'s."""
    from afsi.coupling import DistributedIBInterpolation

    s = BoxFluidSpaces((0.0,) * dim, (1.0, 2.0, 1.5)[:dim], (4, 6, 3)[:dim], 2)
    rng = np.random.default_rng(11 + dim)
    X = np.vstack([rng.random((30, dim)) * np.array((1.0, 2.0, 1.5)[:dim]), np.zeros((1, dim))])
    F = rng.standard_normal(X.shape)
    owned = np.ones(s.velocity_grid.num_nodes, bool)
    for load in ("mass", "adjoint", "mass_adjoint"):
        ib = IBInterpolation(s, "ib4", load)
        R, op = ib.response(X), ib.response_operator(X)
        assert op.shape == R.shape
        scale = abs(R).max()
        np.testing.assert_allclose(op.apply(F), R @ F, rtol=0, atol=1e-13 * scale)
        np.testing.assert_allclose(op.apply(F[:, 0]), R @ F[:, 0], rtol=0, atol=1e-13 * scale)
        np.testing.assert_allclose(op.diagonal(), R.diagonal(), rtol=1e-13)
        dist = DistributedIBInterpolation(s.velocity_grid, "ib4", s.velocity_grid.node_coordinates(), owned, load=load)
        np.testing.assert_allclose(dist.response_operator(X).apply(F), R @ F, rtol=0, atol=1e-13 * scale)


def test_solid_forces_reach_the_fluid():
    fluid = BoxFluidSpaces((0.0, 0.0), (1.0, 1.0), (16, 16), 2)
    disc = meshes.rectangle((0.3, 0.4), (0.7, 0.6), (8, 4))
    solid = Solid(disc, materials.make("neo_hookean", 2, mu=1.0, lmbda=5.0))
    ib = IBInterpolation(fluid)
    X = solid.positions()
    stretched = X.copy()
    stretched[:, 0] = 0.5 + 1.1 * (X[:, 0] - 0.5)
    F = solid.force(stretched)
    load = ib.solid_to_fluid(F, stretched)
    # An elastic body's internal forces have zero resultant; so does their load on the fluid,
    # and the stretched body pulls its ends inwards (left end to +x).
    assert np.abs(load.sum(axis=1)).max() < 1e-10 * np.abs(load).max()
    left = fluid.velocity_points[0] < 0.5
    assert load[0, left].sum() > 0.1 * np.abs(load[0]).sum() / 2
    U = ib.fluid_to_solid(np.zeros((2, fluid.n_velocity)))
    assert U.shape == X.shape and not U.any()


def test_errors():
    s = BoxFluidSpaces((0.0, 0.0), (1.0, 1.0), (4, 4), 2)
    with pytest.raises(ValueError, match="unknown kernel 'ib5'; valid: .*ib4"):
        IBInterpolation(s, "ib5")
    with pytest.raises(ValueError, match="no points yet"):
        IBInterpolation(s).fluid_to_solid(np.zeros((2, s.n_velocity)))
    with pytest.raises(ValueError, match="outside"):
        IBInterpolation(s).set_points(np.array([[0.5, 1.5]]))


def test_nodes_just_outside_the_wall_are_taken_on_it():
    s = BoxFluidSpaces((0.0, 0.0), (1.0, 1.0), (4, 4), 2)
    ib = IBInterpolation(s)
    h = s.velocity_grid.spacing[1]
    u = np.stack([s.velocity_points[1], 0 * s.velocity_points[1]])
    U = ib.fluid_to_solid(u, np.array([[0.5, -0.05 * h], [0.5, 1.0 + 0.05 * h]]))
    np.testing.assert_array_equal(U, ib.fluid_to_solid(u, np.array([[0.5, 0.0], [0.5, 1.0]])))
    with pytest.raises(ValueError, match="outside"):
        ib.set_points(np.array([[0.5, -0.2 * h]]))


def test_a_node_outside_is_the_cores_outside_box_error_naming_the_first():
    # One wall policy (afsi.core.clip_to_box) for both couplings: the core's class and message.
    from afsi.coupling import DistributedIBInterpolation
    from afsi.errors import CoreError, OutsideBoxError

    s = BoxFluidSpaces((0.0, 0.0), (1.0, 1.0), (4, 4), 2)
    X = np.array([[0.5, 0.5], [0.5, 1.5], [2.0, 0.5]])
    dist = DistributedIBInterpolation(s.velocity_grid, "ib4", s.velocity_grid.node_coordinates(), np.ones(s.velocity_grid.num_nodes, bool))
    for ib in (IBInterpolation(s), dist):
        with pytest.raises(OutsideBoxError) as e:
            ib.set_points(X)
        assert isinstance(e.value, CoreError) and (e.value.index, e.value.count) == (1, 2)
        assert str(e.value) == "Lagrangian point 1 at (0.5, 1.5) is outside the box [0, 1] x [0, 1]"


def test_ibmesh_maps_a_back_ends_own_dof_order():
    # scikit-fem's own Q2 DoF order (not the lattice's), interleaved components: the paper's API.
    from afsi.coupling import IBMesh

    spaces = BoxFluidSpaces((0.0, 0.0), (2.0, 1.0), (8, 4), 2)
    xy = spaces.vbasis.doflocs.T  # (n, 2) in scikit-fem order
    mesh = IBMesh((0.0, 0.0), (2.0, 1.0), (8, 4), 2)
    mesh.build_map(np.repeat(xy, 2, axis=0))
    ib = IBInterpolation(mesh, "ib4")
    lattice = IBInterpolation(spaces, "ib4")
    X = np.random.default_rng(3).uniform([0.3, 0.2], [1.7, 0.8], (40, 2))
    u = np.stack([1 + 2 * xy[:, 0] - xy[:, 1], 3 * xy[:, 1]], axis=1)  # linear: interpolated exactly
    U = ib.fluid_to_solid(u.ravel(), X)
    np.testing.assert_allclose(U, np.stack([1 + 2 * X[:, 0] - X[:, 1], 3 * X[:, 1]], axis=1), atol=1e-12)
    F = np.random.default_rng(4).normal(size=(40, 2))
    f_native = ib.solid_to_fluid(F, X).reshape(-1, 2)  # back-end order
    f_lattice = lattice.force_density(F, X)  # (2, n) lattice order
    np.testing.assert_allclose(f_native, spaces.to_basis_order(f_lattice).T, atol=1e-12)
    with pytest.raises(ValueError, match="takes no load"):
        IBInterpolation(mesh, "ib4", "adjoint")
    with pytest.raises(ValueError, match="do not cover every velocity lattice point"):
        IBMesh((0.0, 0.0), (2.0, 1.0), (8, 4), 2).build_map(np.repeat(xy[:-1], 2, axis=0))
