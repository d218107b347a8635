"""The solid's element loop in the core (afsi.core.SolidAssembly, used by the scikit-fem assembler
for the volume terms and the follower pressures) against a plain numpy contraction of the same
formulas, in 2D and 3D, P1 and P2, with and without the mean-dilatation penalty and follower
pressures; determinism across thread counts; errors."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from afsi import core, materials, meshes
from afsi.errors import ShapeError
from afsi.solid import Solid

FRAME = {"f": [1.0, 0.0, 0.0], "s": [0.0, 1.0, 0.0], "n": [0.0, 0.0, 1.0]}


def numpy_reference(s: Solid, u: np.ndarray, pressures: dict[str, float]) -> tuple[np.ndarray, sp.csr_matrix]:
    """Force and tangent by batched numpy contractions over the elements of ``s.scalar``."""
    d, N = s.dim, s.basis.N
    dphi = np.stack([np.asarray(phi[0].grad) for phi in s.scalar.basis])  # (a, J, e, q)
    dx = np.asarray(s.scalar.dx)
    nodes = np.asarray(s.scalar.element_dofs)  # (a, e)
    F = np.einsum("aei,ajeq->eqij", u.reshape(-1, d)[nodes], dphi) + np.eye(d)
    P, A = s.material.stress_and_tangent(F, fibres=s.fibres or None)
    local_b = -np.einsum("eqij,ajeq,eq->aei", P, dphi, dx)
    local_K = np.einsum("ajeq,eqijkl,bleq,eq->aibke", dphi, A, dphi, dx)
    if s.volumetric is not None:
        # Nagtegaal's mean dilatation: sum_e V_e U(Jbar_e), Jbar_e = int_e J dX / V_e.
        J = np.linalg.det(F)
        c = np.einsum("eqij,ajeq->aeqi", np.swapaxes(np.linalg.inv(F), -1, -2), dphi)  # F^-T grad phi_a
        Jdx = J * dx
        g = np.einsum("eq,aeqi->aei", Jdx, c)
        V = dx.sum(axis=1)
        _, dU, d2U = materials.volumetric_penalty(**s.volumetric)(Jdx.sum(axis=1) / V)
        local_b -= dU[None, :, None] * g
        H = np.einsum("eq,aeqi,beqk->aibke", Jdx, c, c) - np.einsum("eq,aeqk,beqi->aibke", Jdx, c, c)
        local_K += (d2U / V) * np.einsum("aei,bek->aibke", g, g) + dU * H
    dofs = d * nodes[:, :, None] + np.arange(d)  # (a, e, i)
    b = np.bincount(dofs.ravel(), local_b.ravel(), minlength=N)
    rows = np.broadcast_to(dofs.transpose(0, 2, 1)[:, :, None, None, :], local_K.shape)
    cols = np.broadcast_to(dofs.transpose(0, 2, 1)[None, None, :, :, :], local_K.shape)
    K = sp.coo_matrix((local_K.ravel(), (rows.ravel(), cols.ravel())), shape=(N, N)).tocsr()
    for part, p in pressures.items():
        fb = s.mesh.facet_basis(part, s.intorder, vector=False)
        phi = np.stack([np.asarray(v[0]) for v in fb.basis])
        fdphi = np.stack([np.asarray(v[0].grad) for v in fb.basis])
        fnodes = np.asarray(fb.element_dofs)
        Ff = np.einsum("afi,ajfq->fqij", u.reshape(-1, d)[fnodes], fdphi) + np.eye(d)
        Jf = np.linalg.det(Ff)
        iT = np.swapaxes(np.linalg.inv(Ff), -1, -2)
        nt = np.einsum("fqij,jfq->fqi", iT, np.asarray(fb.normals))
        w = p * Jf * np.asarray(fb.dx)
        fdofs = d * fnodes[:, :, None] + np.arange(d)
        b -= np.bincount(fdofs.ravel(), np.einsum("fq,fqi,afq->afi", w, nt, phi).ravel(), minlength=N)
        cf = np.einsum("fqkl,blfq->bfqk", iT, fdphi)
        loc = np.einsum("afq,fq,bfqk,fqi->aibkf", phi, w, cf, nt) - np.einsum("afq,fq,fqk,bfqi->aibkf", phi, w, nt, cf)
        r = np.broadcast_to(fdofs.transpose(0, 2, 1)[:, :, None, None, :], loc.shape)
        q = np.broadcast_to(fdofs.transpose(0, 2, 1)[None, None, :, :, :], loc.shape)
        K = K + sp.coo_matrix((loc.ravel(), (r.ravel(), q.ravel())), shape=(N, N)).tocsr()
    return b, K


CASES = {
    "2D P1": (
        lambda: meshes.rectangle((0, 0), (1, 0.5), (3, 2), element="P1"),
        lambda: materials.make("neo_hookean", 2, mu=1.0, lmbda=4.0),
        {},
        "y+",
    ),
    "2D P2": (
        lambda: meshes.rectangle((0, 0), (1, 0.5), (3, 2), element="P2"),
        lambda: materials.make("neo_hookean", 2, mu=1.0, lmbda=4.0),
        {},
        "y+",
    ),
    "3D P1": (
        lambda: meshes.box((0, 0, 0), (2, 1, 1), (2, 1, 1), element="P1"),
        lambda: materials.make("guccione", 3, C=2.0, bf=8.0, bt=2.0, bfs=4.0, kappa=0.0),
        FRAME,
        "z-",
    ),
    "3D P2": (
        lambda: meshes.box((0, 0, 0), (2, 1, 1), (2, 1, 1), element="P2"),
        lambda: materials.make("guccione", 3, C=2.0, bf=8.0, bt=2.0, bfs=4.0, kappa=0.0),
        FRAME,
        "z-",
    ),
}


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("volumetric", [None, {"kappa": 50.0, "penalty": "log"}, {"kappa": 30.0, "penalty": "simo_taylor"}])
@pytest.mark.parametrize("loaded", [False, True])
def test_force_and_tangent_equal_the_numpy_contraction(case, volumetric, loaded):
    make_mesh, make_material, fibres, face = CASES[case]
    pressures = {face: 0.7} if loaded else {}
    s = Solid(make_mesh(), make_material(), fibres=fibres, pressures=pressures, volumetric=volumetric)
    u = 0.01 * np.random.default_rng(7).standard_normal(s.basis.N)
    b_want, K_want = numpy_reference(s, u, pressures)
    b = s.assembler.force(u, pressures)
    assert np.abs(b - b_want).max() <= 1e-12 * np.abs(b_want).max()
    K = s.assembler.tangent(u, pressures)
    assert isinstance(K, sp.csr_matrix) and K.shape == K_want.shape
    assert abs(K - K_want).max() <= 1e-12 * abs(K_want).max()
    # The kinematics, the energy's penalty and the volume use the same F and Jbar.
    F_want = np.einsum(
        "aei,ajeq->eqij", u.reshape(-1, s.dim)[np.asarray(s.scalar.element_dofs)], np.stack([np.asarray(p[0].grad) for p in s.scalar.basis])
    )
    np.testing.assert_allclose(s.deformation_gradient(u), F_want + np.eye(s.dim), rtol=0, atol=1e-14)
    vol = (np.linalg.det(F_want + np.eye(s.dim)) * np.asarray(s.scalar.dx)).sum()
    assert abs(s.volume(u) - vol) <= 1e-13 * vol


def test_tangents_do_not_share_their_values():
    # The pattern is computed once; each call returns a matrix of its own.
    s = Solid(CASES["2D P2"][0](), CASES["2D P2"][1]())
    u = 0.01 * np.random.default_rng(1).standard_normal(s.basis.N)
    K0 = s.tangent(np.zeros(s.basis.N))
    K0_copy = K0.copy()
    K1 = s.tangent(u)
    assert abs(K0 - K0_copy).max() == 0.0 and abs(K1 - K0).max() > 0.0
    # They share the pattern's index arrays, which no in-place operation may change.
    with pytest.raises(ValueError, match="read-only"):
        K1.eliminate_zeros()
    assert np.shares_memory(K1.indices, s.assembler._core.indices) and (K1 @ np.ones(s.basis.N)).shape == (s.basis.N,)


def test_results_are_bitwise_identical_for_any_thread_count():
    s = Solid(
        meshes.box((0, 0, 0), (1, 1, 1), (3, 3, 3), element="P2"),
        materials.make("guccione", 3, C=2.0, bf=8.0, bt=2.0, bfs=4.0, kappa=0.0),
        fibres=FRAME,
        volumetric={"kappa": 50.0, "penalty": "log"},
    )
    asm: core.SolidAssembly = s.assembler._core
    u = 0.01 * np.random.default_rng(2).standard_normal(s.basis.N)
    runs = []
    for threads in (1, 2, 3):
        F, jbar, inverted = asm.kinematics(u, threads=threads)
        assert inverted is None
        P, A = s.material.stress_and_tangent(F, fibres=s.fibres)
        dU = np.cos(jbar)  # any per-element values
        runs.append((F, jbar, asm.force(P, F, dU, threads=threads), asm.tangent(A, F, dU, np.sin(jbar), threads=threads)))
    for other in runs[1:]:
        for a, b in zip(runs[0], other):
            assert a.tobytes() == b.tobytes()


def test_core_solid_assembly_checks_its_input():
    el = np.array([[0, 1, 2]])
    g = np.zeros((1, 1, 3, 2))
    dx = np.ones((1, 1))
    with pytest.raises(ShapeError, match="node 7"):
        core.SolidAssembly(np.array([[0, 1, 7]]), g, dx, 3)
    with pytest.raises(ShapeError, match="do not agree"):
        core.SolidAssembly(el, np.zeros((1, 1, 4, 2)), dx, 3)
    with pytest.raises(ShapeError, match="dimension must be 2 or 3"):
        core.SolidAssembly(el, np.zeros((1, 1, 3, 4)), dx, 3)
    with pytest.raises(ShapeError, match="negative"):
        core.SolidAssembly(np.array([[0, -1, 2]]), g, dx, 3)
    asm = core.SolidAssembly(el, g, dx, 3)
    assert (asm.dim, asm.num_nodes, asm.nnz) == (2, 3, 36)
    with pytest.raises(ShapeError, match="u"):
        asm.kinematics(np.zeros(5))
    with pytest.raises(ShapeError, match="P"):
        asm.force(np.zeros((1, 1, 3, 3)))
    with pytest.raises(ShapeError, match="U'"):
        asm.force(np.zeros((1, 1, 2, 2)), np.zeros((1, 1, 2, 2)), np.zeros(2))
    with pytest.raises(ValueError, match="both"):
        asm.force(np.zeros((1, 1, 2, 2)), np.zeros((1, 1, 2, 2)))
    with pytest.raises(ValueError, match="both"):
        asm.tangent(np.zeros((1, 1, 2, 2, 2, 2)), np.zeros((1, 1, 2, 2)), np.zeros(1))
    with pytest.raises(ShapeError, match="phi"):
        asm.pressure_force(np.zeros(6), np.zeros((1, 1, 2)), np.zeros((1, 1, 2)), 1.0)
    with pytest.raises(ShapeError, match="normals"):
        asm.pressure_tangent(np.zeros(6), np.zeros((1, 1, 3)), np.zeros((1, 1, 3)), 1.0)
    F, jbar, inverted = asm.kinematics(np.zeros(6))
    assert F.shape == (1, 1, 2, 2) and jbar.tolist() == [1.0] and inverted is None  # zero gradients: F = I
