"""The solid's assembly on scikit-fem's spaces: batched numpy contractions (a
:class:`afsi.backends.base.SolidAssembler` for :class:`afsi.solid.Solid`, the default).

Everything runs on the full, replicated arrays: the displacement is flat node-major over the
vector DoFs of :meth:`afsi.meshes.SolidMesh.basis`; forces and tangents are contractions of the
scalar basis' gradients at the quadrature points, summed into nodal vectors and sparse matrices
(sparsity patterns computed once per node set). Newton's linear systems on the free DoFs are
solved by SuperLU.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp
import scipy.sparse.linalg as spla
import skfem
from skfem.helpers import dot

from afsi.errors import InvertedElementError, SolidError

__all__ = ["SkfemSolidAssembler"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


@skfem.BilinearForm
def _vector_mass(u, v, w):
    return dot(u, v)


class SkfemSolidAssembler:
    """The force, tangent, energy and volume of a solid on scikit-fem's bases (the arguments are
    those :class:`afsi.solid.Solid` has checked; ``fibres`` raw, ``fibres_q`` at the quadrature
    points of ``scalar``, ``pressures`` the loaded parts' names). Serial: ``comm`` is None and
    the Newton vector is the full displacement. ``penalty``: ``J -> (U, U', U'')`` of the
    volumetric penalty (:func:`afsi.materials.volumetric_penalty`), with ``volumetric``."""

    comm = None

    def __init__(
        self,
        mesh,
        material,
        *,
        scalar: skfem.CellBasis,
        intorder: int,
        fibres: Mapping[str, FloatArray],
        fibres_q: Mapping[str, FloatArray],
        tethers: Mapping[str, float],
        pressures: Sequence[str],
        clamped: Sequence[str],
        volumetric: Mapping[str, Any] | None,
        comm: Any = None,
        penalty: Callable[[FloatArray], tuple[FloatArray, FloatArray, FloatArray]] | None = None,
    ) -> None:
        self.dim = d = mesh.dim
        self.material = material
        self.fibres = dict(fibres_q)
        self.basis = mesh.basis(intorder)
        self.scalar = scalar
        if not np.allclose(self.basis.doflocs[:, ::d], scalar.doflocs):
            raise SolidError("solid: the vector DoFs are not node-major (scikit-fem's ElementVector numbering changed?)")
        # Gradients of the scalar basis at the quadrature points, (local dof, d, element, point),
        # the weights, and the element nodes: forces and tangents are batched contractions of these.
        self._dphi = np.stack([np.asarray(phi[0].grad) for phi in scalar.basis])
        self._dx = np.asarray(scalar.dx)
        self._enodes = np.asarray(scalar.element_dofs)  # (local dof, element)
        # Tethers are linear: one matrix, assembled once.
        self._tether = None
        for part, beta in tethers.items():
            T = beta * _vector_mass.assemble(mesh.facet_basis(part, intorder))
            self._tether = T if self._tether is None else self._tether + T
        self._pressure_parts = {part: self._surface(mesh.facet_basis(part, intorder, vector=False)) for part in pressures}
        self._clamped = np.unique(np.concatenate([mesh.boundary_dofs(self.basis, p) for p in clamped])) if clamped else np.zeros(0, np.int64)
        self._free = np.setdiff1d(np.arange(self.basis.N), self._clamped)
        self.volumetric = volumetric
        self._penalty = penalty  # J -> (U, U', U'') of the volumetric penalty
        self._volume = self._dx.sum(axis=1)  # element volumes
        self._patterns: dict[str, tuple] = {}
        self.linear_stats = {"solves": 0, "general": 0}  # Newton's linear solves (_linear_solve)

    # -- helpers ----------------------------------------------------------------------------

    def _mean_dilatation(self, F: FloatArray, tangent: bool):
        """The volumetric energy ``sum_e V_e U(Jbar_e)`` of the element-mean Jacobian
        ``Jbar_e = int_e J dX / V_e`` (Nagtegaal's mean dilatation: one volume constraint per
        element, which keeps nearly incompressible P2/Q2 solids from locking). Returns the local
        forces ``-U'(Jbar) dJbar`` ``(a, e, i)`` and, with ``tangent``, the local tangents."""
        J = np.linalg.det(F)
        iT = np.swapaxes(np.linalg.inv(F), -1, -2)
        c = np.einsum("eqij,ajeq->aeqi", iT, self._dphi)  # F^-T grad phi_a
        Jdx = J * self._dx
        g = np.einsum("eq,aeqi->aei", Jdx, c)  # V_e dJbar / du_(a,i)
        _, dU, d2U = self._penalty(Jdx.sum(axis=1) / self._volume)
        force = -dU[None, :, None] * g
        if not tangent:
            return force, None
        H = np.einsum("eq,aeqi,beqk->aibke", Jdx, c, c) - np.einsum("eq,aeqk,beqi->aibke", Jdx, c, c)
        local = (d2U / self._volume)[None, None, None, None, :] * np.einsum("aei,bek->aibke", g, g) + dU * H
        return force, local

    def _surface(self, fb: skfem.FacetBasis) -> dict[str, FloatArray]:
        """What a surface load needs of a scalar facet basis, batched like the volume terms."""
        return {
            "phi": np.stack([np.asarray(b[0]) for b in fb.basis]),
            "dphi": np.stack([np.asarray(b[0].grad) for b in fb.basis]),
            "dx": np.asarray(fb.dx),
            "N": np.asarray(fb.normals),
            "nodes": np.asarray(fb.element_dofs),
        }

    def _surface_kinematics(self, sf: dict[str, FloatArray], u: FloatArray):
        """``F^-T`` ``(f, q, i, J)``, ``J`` and ``F^-T N`` on a surface."""
        un = u.reshape(-1, self.dim)[sf["nodes"]]
        F = np.einsum("afi,ajfq->fqij", un, sf["dphi"]) + np.eye(self.dim)
        J = np.linalg.det(F)
        iT = np.swapaxes(np.linalg.inv(F), -1, -2)
        return iT, J, np.einsum("fqij,jfq->fqi", iT, sf["N"])

    def _scatter(self, nodes: IntArray, local: FloatArray) -> FloatArray:
        """Sums local vectors ``(a, e, i)`` on element nodes ``(a, e)`` into a flat nodal vector."""
        return np.bincount((self.dim * nodes[:, :, None] + np.arange(self.dim)).ravel(), local.ravel(), minlength=self.basis.N)

    def _scatter_matrix(self, key: str, nodes: IntArray, local: FloatArray) -> sp.csr_matrix:
        """Sums local matrices ``(a, i, b, k, e)`` into a sparse matrix on the vector DoFs. The
        sparsity pattern and the slot of every local entry are computed once per node set, named
        by ``key`` ("volume", or "pressure " and the part)."""
        if key not in self._patterns:
            d, n = self.dim, self.basis.N
            v = (d * nodes[:, None, :] + np.arange(d)[None, :, None]).reshape(-1, nodes.shape[1])
            m = v.shape[0]
            rows = np.broadcast_to(v[:, None, :], (m, m, v.shape[1])).ravel()
            cols = np.broadcast_to(v[None, :, :], (m, m, v.shape[1])).ravel()
            uniq, slot = np.unique(rows.astype(np.int64) * n + cols, return_inverse=True)
            indptr = np.searchsorted(uniq // n, np.arange(n + 1))
            self._patterns[key] = (slot, indptr, (uniq % n).astype(np.int32), len(uniq))
        slot, indptr, indices, nnz = self._patterns[key]
        data = np.bincount(slot, local.ravel(), minlength=nnz)
        return sp.csr_matrix((data, indices, indptr), shape=(self.basis.N,) * 2)

    # -- kinematics -------------------------------------------------------------------------

    def deformation_gradient(self, u: FloatArray, where: str = "") -> FloatArray:
        """``F = I + grad u`` at the quadrature points, ``(nel, nqp, d, d)``; checks ``det F > 0``."""
        un = u.reshape(-1, self.dim)[self._enodes]  # (a, e, i)
        F = np.einsum("aei,ajeq->eqij", un, self._dphi) + np.eye(self.dim)
        J = np.linalg.det(F)
        bad = ~(J > 0)
        if bad.any():
            e, q = np.argwhere(bad)[0]
            raise InvertedElementError(
                f"solid: inverted element {int(e)} (J = {J[e, q]:.3g} at quadrature point {int(q)}; "
                f"{int(bad.any(axis=1).sum())} element(s) in all){' ' + where if where else ''}"
            )
        return F

    # -- forces -----------------------------------------------------------------------------

    def force(self, u: FloatArray, pressures: Mapping[str, float], where: str = "") -> FloatArray:
        """The nodal force ``b`` (flat, node-major) at displacement ``u``."""
        F = self.deformation_gradient(u, where)
        P = self.material.stress(F, fibres=self.fibres or None)  # (e, q, i, J)
        local = -np.einsum("eqij,ajeq,eq->aei", P, self._dphi, self._dx)
        if self.volumetric is not None:
            local += self._mean_dilatation(F, tangent=False)[0]
        b = self._scatter(self._enodes, local)
        if self._tether is not None:
            b -= self._tether @ u
        for part, sf in self._pressure_parts.items():
            _, J, nt = self._surface_kinematics(sf, u)
            b -= self._scatter(sf["nodes"], np.einsum("fq,fqi,afq,fq->afi", J, nt, sf["phi"], sf["dx"]) * pressures[part])
        return b

    def tangent(self, u: FloatArray, pressures: Mapping[str, float], where: str = "") -> sp.csr_matrix:
        """``K = -d b / d u``: material, tether and follower-pressure parts."""
        F = self.deformation_gradient(u, where)
        A = self.material.tangent(F, fibres=self.fibres or None)  # (e, q, i, J, k, L)
        T = np.einsum("ajeq,eqijkl,eq->eqaikl", self._dphi, A, self._dx, optimize=True)
        local = np.einsum("eqaikl,bleq->aibke", T, self._dphi, optimize=True)
        if self.volumetric is not None:
            local += self._mean_dilatation(F, tangent=True)[1]
        K = self._scatter_matrix("volume", self._enodes, local)
        if self._tether is not None:
            K = K + self._tether
        for part, sf in self._pressure_parts.items():
            # d(J F^-T N)_i / d(grad u)_kL = J (F^-T_kL (F^-T N)_i - (F^-T N)_k F^-T_iL); with
            # c[b, k] = (F^-T grad phi_b)_k: K[a i, b k] = p int phi_a J (c_bk n_i - n_k c_bi).
            iT, J, nt = self._surface_kinematics(sf, u)
            c = np.einsum("fqkl,blfq->bfqk", iT, sf["dphi"])
            w = pressures[part] * J * sf["dx"]
            local = np.einsum("afq,fq,bfqk,fqi->aibkf", sf["phi"], w, c, nt) - np.einsum("afq,fq,fqk,bfqi->aibkf", sf["phi"], w, nt, c)
            K = K + self._scatter_matrix(f"pressure {part}", sf["nodes"], local)
        return K.tocsr()

    def energy(self, u: FloatArray) -> float:
        """``int Psi(F) dX`` + ``sum_e V_e U(Jbar_e)`` (with the volumetric penalty) + ``1/2 u . (T u)``."""
        F = self.deformation_gradient(u)
        W = self.material.energy(F, fibres=self.fibres or None)  # (e, q)
        e = float((W * self._dx).sum())
        if self.volumetric is not None:
            U = self._penalty((np.linalg.det(F) * self._dx).sum(axis=1) / self._volume)[0]
            e += float((self._volume * U).sum())
        if self._tether is not None:
            e += 0.5 * float(u @ (self._tether @ u))
        return e

    def volume(self, u: FloatArray) -> float:
        """``int J dX``."""
        return float((np.linalg.det(self.deformation_gradient(u)) * self._dx).sum())

    # -- Newton: the full displacement is the Newton vector, forces and steps on the free DoFs ---

    def newton_start(self, u: FloatArray) -> FloatArray:
        x = u.copy()
        x[self._clamped] = 0.0
        return x

    def newton_finish(self, x: FloatArray) -> FloatArray:
        return x

    def free_force(self, x: FloatArray, pressures: Mapping[str, float], where: str) -> FloatArray:
        return self.force(x, pressures, where)[self._free]

    def solve_tangent(self, x: FloatArray, pressures: Mapping[str, float], where: str, r: FloatArray) -> FloatArray:
        free = self._free
        return self._linear_solve(self.tangent(x, pressures, where)[free][:, free].tocsc(), r)

    def step(self, x: FloatArray, du: FloatArray, alpha: float) -> FloatArray:
        trial = x.copy()
        trial[self._free] += alpha * du
        return trial

    @staticmethod
    def norm(a: FloatArray) -> float:
        return float(np.linalg.norm(a))

    @staticmethod
    def max_abs(a: FloatArray) -> float:
        return float(np.abs(a).max()) if a.size else 0.0

    @staticmethod
    def all_finite(a: FloatArray) -> bool:
        return bool(np.all(np.isfinite(a)))

    def _linear_solve(self, K: sp.csc_matrix, r: FloatArray) -> FloatArray:
        """``K^-1 r`` by SuperLU (:attr:`linear_stats` counts the solves). The tangent is
        structurally symmetric and, near equilibrium, close to symmetric positive definite
        (only follower loads make it unsymmetric), so the symmetric mode (minimum-degree ordering
        of K + K^T, diagonal pivots) is tried first: 1.5x to 70x faster than the general ordering
        on the Land beam. If it breaks down, the general one is used.

        Measured against the alternatives (``benches/land_linear.py`` times them side by side):
        on land_ventricle (h = 1.5, 30,852 free DoFs) the Newton matrices are symmetric on the
        free DoFs (the follower load on a cavity closed by the clamped base is conservative) but
        indefinite away from equilibrium (the undeformed one at full load, and the iterates of
        a hard increment), where CHOLMOD (cholespy) stops, "not positive definite"; where it did
        factorize, it was no faster than this SuperLU (45 s, against 32 s and 47 s for SuperLU
        on the next two iterations, on a loaded two-core machine). A factorization kept across Newton iterations as GMRES's preconditioner did
        not pay: on the Land beam GMRES missed 1e-10 within 30 iterations at every reuse (the
        nearly incompressible tangent changes too much between iterations)."""
        self.linear_stats["solves"] += 1
        try:
            x = spla.splu(K, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options=dict(SymmetricMode=True)).solve(r)
            if np.all(np.isfinite(x)) and np.linalg.norm(K @ x - r) <= 1e-8 * np.linalg.norm(r):
                return x
        except RuntimeError:  # a zero pivot
            pass
        self.linear_stats["general"] += 1
        return spla.spsolve(K, r)
