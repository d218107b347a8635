"""The solid's assembly on scikit-fem's spaces (a :class:`afsi.backends.base.SolidAssembler`
for :class:`afsi.solid.Solid`, the default).

Everything runs on the full, replicated arrays: the displacement is flat node-major over the
vector DoFs of :meth:`afsi.meshes.SolidMesh.basis`. The volume terms (the deformation gradient,
the forces and tangents from the material's ``P`` and ``A`` at the quadrature points, the
mean-dilatation penalty) are the core's element loop (:class:`afsi.core.SolidAssembly`, on the
scalar basis' gradients at the quadrature points; the tangent's pattern computed once); the
materials' stresses are evaluated here, in one batch. The surface terms (follower pressures) are
the same loop over the loaded faces, summed into the volume tangent's pattern. Newton's linear
systems on the free DoFs are solved by the core's symmetric factorization
(:class:`afsi.core.SymmetricFactor`), unsymmetric ones by SuperLU.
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

from afsi import core
from afsi.errors import InvertedElementError, SolidError, SolverError

__all__ = ["SkfemSolidAssembler"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


def _interpolation_matrix(scalar: skfem.CellBasis) -> sp.csr_matrix:
    """Nodal values -> values at the quadrature points ``(element * point, node)`` of
    ``scalar`` (its ``interpolate``, as one sparse product)."""
    phi = np.stack([np.asarray(b[0]) for b in scalar.basis], axis=-1)  # (element, point, local dof)
    nel, nq, nloc = phi.shape
    cols = np.repeat(np.asarray(scalar.element_dofs).T[:, None, :], nq, axis=1)  # (element, point, local dof)
    rows = np.repeat(np.arange(nel * nq), nloc)
    return sp.csr_matrix((phi.ravel(), (rows, cols.ravel())), shape=(nel * nq, scalar.N))


@skfem.BilinearForm
def _vector_mass(u, v, w):
    return dot(u, v)


def _element_loop(scalar: skfem.CellBasis, dphi: FloatArray, dx: FloatArray) -> core.SolidAssembly:
    """The core's element loop for the gradients ``dphi`` ``(local dof, d, element, point)``. On
    affine elements (the simplices: each element's inverse Jacobian the same at all its points)
    from the reference gradients and those maps, which the loop forms as it goes (a fraction of the
    memory traffic of reading stored gradients at every point), when they give ``dphi`` to round-off."""
    elements = np.asarray(scalar.element_dofs).T
    grads = dphi.transpose(2, 3, 0, 1)  # (element, point, local dof, d)
    try:
        reference = np.stack([np.asarray(scalar.elem.lbasis(scalar.X, a)[1]) for a in range(grads.shape[2])])  # (a, k, q)
        maps = np.asarray(scalar.mapping.invDF(scalar.X))[:, :, :, 0].transpose(2, 0, 1)  # (element, k, j)
    except (AttributeError, NotImplementedError, TypeError, ValueError):
        reference = None
    if reference is not None:
        reference = np.ascontiguousarray(reference.transpose(2, 0, 1))  # (q, a, k)
        formed = np.einsum("qak,ekj->eqaj", reference, maps)
        if np.abs(formed - grads).max() <= 1e-12 * max(np.abs(grads).max(), 1e-300):
            return core.SolidAssembly.affine(elements, reference, maps, dx, scalar.N)
    return core.SolidAssembly(elements, grads, dx, scalar.N)


def _no_penalty(J: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    raise ValueError("solid assembly: no volumetric penalty was given")


class SkfemSolidAssembler:
    """The force, tangent, energy and volume of a solid on scikit-fem's bases (the arguments are
    those :class:`afsi.solid.Solid` has checked; ``fibres`` raw, ``fibres_q`` at the quadrature
    points of ``scalar``, ``pressures`` the loaded parts' names). Serial: ``comm`` is None and
    the Newton vector is the full displacement. ``penalty``: ``J -> (U, U', U'')`` of the
    volumetric penalty (:func:`afsi.materials.volumetric_penalty`), with ``volumetric``.
    ``active``: the name of the fibre of the active stress (its tension comes with every call,
    :class:`afsi.solid.Loads`), or None."""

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
        active: str | None = None,
    ) -> None:
        self.dim = d = mesh.dim
        self.material = material
        # Constant directions go to the material as such (one vector each, not one per point:
        # the compiled kernel's inputs are then packed by broadcasting).
        constant = all(np.shape(v) == (d,) for v in fibres.values())
        self.fibres = {k: np.asarray(v, dtype=float) for k, v in fibres.items()} if constant else dict(fibres_q)
        self._packed = None  # the material's inputs at the quadrature points (_inputs)
        self._packed_batch: tuple[int, ...] | None = None
        self.basis = mesh.basis(intorder)
        self.scalar = scalar
        if not np.allclose(self.basis.doflocs[:, ::d], scalar.doflocs):
            raise SolidError("solid: the vector DoFs are not node-major (scikit-fem's ElementVector numbering changed?)")
        # The volume terms: the core's element loop on the element nodes, the gradients of the
        # scalar basis at the quadrature points (element, point, local dof, d) and the weights.
        dphi = np.stack([np.asarray(phi[0].grad) for phi in scalar.basis])  # (local dof, d, element, point)
        self._dx = np.asarray(scalar.dx)
        self._core = _element_loop(scalar, dphi, self._dx)
        # Tethers are linear: one matrix, assembled once.
        self._tether = None
        for part, beta in tethers.items():
            T = beta * _vector_mass.assemble(mesh.facet_basis(part, intorder))
            self._tether = T if self._tether is None else self._tether + T
        self._pressure_parts = {part: self._surface(mesh.facet_basis(part, intorder, vector=False)) for part in pressures}
        # The tether's and the pressures' matrices are summed into the volume tangent's data: the
        # positions of their entries in its pattern (the faces' nodes are their elements' nodes).
        self._tether_slots: npt.NDArray[np.int64] = np.zeros(0, np.int64)
        self._tether_data: FloatArray = np.zeros(0)
        if self._tether is not None:
            T = sp.csr_matrix(self._tether)
            T.sum_duplicates()
            self._tether_slots, self._tether_data = self._slots(T), T.data
        self._clamped = np.unique(np.concatenate([mesh.boundary_dofs(self.basis, p) for p in clamped])) if clamped else np.zeros(0, np.int64)
        self._free = np.setdiff1d(np.arange(self.basis.N), self._clamped)
        self.volumetric = volumetric
        if volumetric is not None and penalty is None:
            raise ValueError("solid assembly: a volumetric penalty needs its J -> (U, U', U'') (penalty=)")
        # J -> (U, U', U'') of the volumetric penalty (used only with volumetric)
        self._penalty: Callable[[FloatArray], tuple[FloatArray, FloatArray, FloatArray]] = penalty or _no_penalty
        self.linear_stats = {"solves": 0, "factor_failed": 0, "superlu": 0, "general": 0}  # Newton's linear solves (_linear_solve)
        self._block: dict[str, Any] | None = None  # the free DoFs' block of the tangent (_free_block)
        # the active stress's unit fibre at the quadrature points (element, point, i)
        self._active_f = None if active is None else np.ascontiguousarray(fibres_q[active])
        self._nodes_to_points = None if active is None else _interpolation_matrix(scalar)  # the tension's

    # -- helpers ----------------------------------------------------------------------------

    def _surface(self, fb: skfem.FacetBasis) -> dict[str, Any]:
        """A surface load's element loop in the core (the faces as elements, with their elements'
        nodes and basis gradients at the faces' quadrature points), the basis values ``(f, q, a)``
        and reference normals ``(f, q, i)`` there, and the slots of its tangent's entries."""
        dphi = np.stack([np.asarray(b[0].grad) for b in fb.basis])  # (a, J, f, q)
        loop = core.SolidAssembly(np.asarray(fb.element_dofs).T, dphi.transpose(2, 3, 0, 1), np.asarray(fb.dx), self.basis.N // self.dim)
        n = self.basis.N
        pattern = sp.csr_matrix((np.ones(loop.nnz), loop.indices, loop.indptr), shape=(n, n))
        return {
            "core": loop,
            "phi": np.ascontiguousarray(np.stack([np.asarray(b[0]) for b in fb.basis]).transpose(1, 2, 0)),
            "N": np.ascontiguousarray(np.asarray(fb.normals).transpose(1, 2, 0)),
            "slots": self._slots(pattern),
        }

    def _slots(self, m: sp.csr_matrix) -> IntArray:
        """The positions of the entries of ``m`` (CSR, no duplicates) in the volume tangent's data."""
        indptr, indices = self._core.indptr, self._core.indices
        rows = np.repeat(np.arange(m.shape[0]), np.diff(m.indptr))
        # Within each row the volume pattern's columns are sorted: search row by row, all at once.
        n = np.int64(m.shape[1])
        keys = np.repeat(np.arange(m.shape[0], dtype=np.int64), np.diff(indptr)) * n + indices
        want = rows.astype(np.int64) * n + m.indices
        pos = np.searchsorted(keys, want)
        if not (np.all(pos < len(keys)) and np.array_equal(keys[np.minimum(pos, len(keys) - 1)], want)):
            raise SolidError("solid: a surface matrix has entries outside the volume tangent's pattern")
        return pos

    # -- kinematics -------------------------------------------------------------------------

    def _kinematics(self, u: FloatArray, where: str = "") -> tuple[FloatArray, FloatArray]:
        """``F = I + grad u`` at the quadrature points ``(nel, nqp, d, d)`` and the element-mean
        Jacobians ``Jbar_e = int_e det F dX / V_e``; checks ``det F > 0``."""
        F, jbar, inverted = self._core.kinematics(u)
        if inverted is not None:
            e, q, J, count = inverted
            raise InvertedElementError(
                f"solid: inverted element {e} (J = {J:.3g} at quadrature point {q}; {count} element(s) in all){' ' + where if where else ''}"
            )
        return F, jbar

    def deformation_gradient(self, u: FloatArray, where: str = "") -> FloatArray:
        """``F = I + grad u`` at the quadrature points, ``(nel, nqp, d, d)``; checks ``det F > 0``."""
        return self._kinematics(u, where)[0]

    def _active_terms(self, tension: FloatArray | None) -> tuple[FloatArray, FloatArray] | None:
        """The active tension and fibre at the quadrature points, ``(e, q)`` and ``(e, q, i)``,
        or None (no active stress, or no tension given)."""
        if self._active_f is None or tension is None:
            return None
        nel, nq = self._active_f.shape[:2]
        return (self._nodes_to_points @ np.asarray(tension, dtype=float)).reshape(nel, nq), self._active_f

    # -- forces -----------------------------------------------------------------------------

    def _inputs(self, F: FloatArray):
        """The material's kernel input with the fibres at the quadrature points packed once
        (:meth:`afsi.materials.Material.packed`): each evaluation then only writes ``F``."""
        if self._packed is None or self._packed_batch != F.shape[:-2]:
            self._packed = self.material.packed(F.shape[:-2], self.fibres or None)
            self._packed_batch = F.shape[:-2]
        return self._packed

    def force(self, u: FloatArray, pressures: Mapping[str, float], where: str = "") -> FloatArray:
        """The nodal force ``b`` (flat, node-major) at displacement ``u``: the material's stress
        and, with the volumetric penalty, its extra stress ``U'(Jbar_e) cof F`` (mean dilatation:
        the energy ``sum_e V_e U(Jbar_e)``)."""
        F, jbar = self._kinematics(u, where)
        P = self.material.stress(F, fibres=self._inputs(F))  # (e, q, i, J)
        active = self._active_terms(getattr(pressures, "active", None))
        if active is not None:  # P_a = T (F f0) (x) f0
            T, f = active
            TFf = T[..., None] * np.einsum("eqiJ,eqJ->eqi", F, f)
            P = P + TFf[..., :, None] * f[..., None, :]
        if self.volumetric is not None:
            b = self._core.force(P, F, self._penalty(jbar)[1])
        else:
            b = self._core.force(P)
        if self._tether is not None:
            b -= self._tether @ u
        for part, sf in self._pressure_parts.items():
            b += sf["core"].pressure_force(u, sf["phi"], sf["N"], pressures[part])
        return b

    def tangent(self, u: FloatArray, pressures: Mapping[str, float], where: str = "") -> sp.csr_matrix:
        """``K = -d b / d u``: material, volumetric, tether and follower-pressure parts."""
        F, jbar = self._kinematics(u, where)
        A = self.material.tangent(F, fibres=self._inputs(F))  # (e, q, i, J, k, L)
        active = self._active_terms(getattr(pressures, "active", None))
        if active is not None:  # dP_a[i, J] / dF[k, L] = T delta_ik f0_J f0_L
            T, f = active
            Tff = T[..., None, None] * f[..., :, None] * f[..., None, :]
            if not A.flags.writeable:
                A = A.copy()
            for i in range(self.dim):
                A[:, :, i, :, i, :] += Tff
        if self.volumetric is not None:
            _, dU, d2U = self._penalty(jbar)
            data = self._core.tangent(A, F, dU, d2U)
        else:
            data = self._core.tangent(A)
        if self._tether is not None:
            data[self._tether_slots] += self._tether_data
        for part, sf in self._pressure_parts.items():
            data[sf["slots"]] += sf["core"].pressure_tangent(u, sf["phi"], sf["N"], pressures[part])
        n = self.basis.N
        return sp.csr_matrix((data, self._core.indices, self._core.indptr), shape=(n, n))  # the pattern's arrays, not copied

    def energy(self, u: FloatArray, active: FloatArray | None = None) -> float:
        """``int Psi(F) dX`` + ``sum_e V_e U(Jbar_e)`` (with the volumetric penalty) + ``1/2 u . (T u)``
        + ``int T_a / 2 (|F f0|^2 - 1) dX`` (with an active stress, ``active`` its tension at the nodes)."""
        F, jbar = self._kinematics(u)
        W = self.material.energy(F, fibres=self._inputs(F))  # (e, q)
        terms = self._active_terms(active)
        if terms is not None:
            T, f = terms
            Ff = np.einsum("eqiJ,eqJ->eqi", F, f)
            W = W + 0.5 * T * (np.einsum("eqi,eqi->eq", Ff, Ff) - 1.0)
        e = float((W * self._dx).sum())
        if self.volumetric is not None:
            e += float((self._core.volumes * self._penalty(jbar)[0]).sum())
        if self._tether is not None:
            e += 0.5 * float(u @ (self._tether @ u))
        return e

    def volume(self, u: FloatArray) -> float:
        """``int J dX``."""
        return float((self._core.volumes * self._kinematics(u)[1]).sum())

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
        return self._linear_solve(self.tangent(x, pressures, where), r)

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

    def _free_block(self) -> dict[str, Any]:
        """The free DoFs' block of the tangent's pattern, computed once: the positions of its
        entries in the full pattern's data (``take``), its CSR arrays, the position of each
        entry's transpose (``mirror``), and the core's symmetric factorization on it."""
        if self._block is None:
            n, free = self.basis.N, self._free
            full = sp.csr_matrix((np.arange(1.0, self._core.nnz + 1.0), self._core.indices, self._core.indptr), shape=(n, n))
            sub = full[free][:, free].tocsr()
            sub.sort_indices()
            take = sub.data.astype(np.int64) - 1
            flipped = sp.csr_matrix((np.arange(1.0, sub.nnz + 1.0), sub.indices, sub.indptr), shape=sub.shape).T.tocsr()
            flipped.sort_indices()
            if not (np.array_equal(flipped.indptr, sub.indptr) and np.array_equal(flipped.indices, sub.indices)):
                raise SolidError("solid: the tangent's pattern is not symmetric")
            self._block = {
                "take": take,
                "indptr": sub.indptr,
                "indices": sub.indices,
                "mirror": flipped.data.astype(np.int64) - 1,
                "factor": core.SymmetricFactor(sub.indptr, sub.indices, free.size),
            }
        return self._block

    def _linear_solve(self, K: sp.csr_matrix, r: FloatArray) -> FloatArray:
        """``K_ff^-1 r`` on the free DoFs, ``K`` the full tangent (:attr:`linear_stats` counts the
        solves and the fall-backs).

        A symmetric ``K_ff`` (to 1e-12 of its largest entry: every tangent here but that of a
        follower load on an open surface) is factorized by the core's :class:`afsi.core.
        SymmetricFactor`: supernodal Bunch-Kaufman ``L B L^T`` on the pattern analysed once,
        stable where ``K_ff`` is indefinite (away from equilibrium; CHOLMOD stops there). The
        residual is checked, with up to three steps of iterative refinement; SciPy's SuperLU
        solves the rest (an unsymmetric ``K_ff``, symmetric mode first, then the general
        ordering with partial pivoting).

        Measured side by side (``benches/land_linear.py``): on land_ventricle's default mesh
        (30,852 free DoFs, the undeformed tangent at full load: 46 negative eigenvalues) the
        ``L B L^T`` factorization takes about 0.5 s (fill 17.6 million) against 5.7 s for
        SuperLU's symmetric mode (fill 28.3 million) on one core. A factorization kept across
        Newton iterations as GMRES's preconditioner did not pay: on the Land beam GMRES missed
        1e-10 within 30 iterations at every reuse (the nearly incompressible tangent changes
        too much between iterations)."""
        self.linear_stats["solves"] += 1
        blk = self._free_block()
        d = K.data[blk["take"]]
        scale = float(np.abs(d).max()) if d.size else 0.0
        rn = float(np.linalg.norm(r))
        Kff = sp.csr_matrix((d, blk["indices"], blk["indptr"]), shape=(r.size, r.size))
        if float(np.abs(d - d[blk["mirror"]]).max(initial=0.0)) <= 1e-12 * scale:
            try:
                fac = blk["factor"]
                fac.factorize(d)
                x = fac.solve(r)
                for _ in range(3):
                    res = r - Kff @ x
                    if np.all(np.isfinite(x)) and np.linalg.norm(res) <= 1e-10 * rn:
                        return x
                    x = x + fac.solve(res)
                if np.all(np.isfinite(x)) and np.linalg.norm(r - Kff @ x) <= 1e-8 * rn:
                    return x
            except SolverError:  # an exactly zero pivot: let SuperLU say what it finds
                pass
            self.linear_stats["factor_failed"] += 1
        Kc = Kff.tocsc()
        self.linear_stats["superlu"] += 1
        try:
            x = spla.splu(Kc, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options=dict(SymmetricMode=True)).solve(r)
            if np.all(np.isfinite(x)) and np.linalg.norm(Kc @ x - r) <= 1e-8 * rn:
                return x
        except RuntimeError:  # a zero pivot
            pass
        self.linear_stats["general"] += 1
        return spla.spsolve(Kc, r)
