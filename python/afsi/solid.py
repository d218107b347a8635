"""The Lagrangian hyperelastic solid: nodal forces, their tangent, and quasi-static equilibrium.

On a :class:`afsi.meshes.SolidMesh` with the vector Lagrange space of its element (P1/P2, Q1/Q2),
positions and forces are nodal arrays ``(n, dim)`` over the scalar DoF points (the nodes the
immersed-boundary coupling uses). For the displacement ``u = chi - X``:

* internal force ``b_A = -int_Omega0 P(F) : grad phi_A dX`` with ``F = I + grad u`` and ``P`` the
  material's first Piola-Kirchhoff stress (derived from its strain energy, :mod:`afsi.materials`);
* penalty tethers of marked boundary parts to their reference positions,
  ``b_A = -beta int_Gamma0 (chi - X) phi_A dA``;
* follower pressure loads on marked surfaces, ``b_A = -int_Gamma0 p J F^-T N phi_A dA`` (the
  pressure pushes against the outward normal of the deformed surface: on a cavity's wall, outwards
  from the cavity);
* the tangent ``K = -d b / d chi`` (material, tether and follower-load parts), for Newton's method.

:meth:`Solid.solve_static` finds quasi-static equilibrium ``b(chi) = 0`` with clamped (Dirichlet)
parts by Newton's method with load stepping and a backtracking line search. An inverted element
(``det F <= 0`` at a quadrature point) is an :class:`InvertedElementError` naming the element, the
quadrature point, ``J`` and the load step or time; non-convergence is a :class:`SolidError` saying
what was reached.
"""

from __future__ import annotations

from typing import Callable, Dict, Mapping, Optional, Sequence, Union

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp
import scipy.sparse.linalg as spla
import skfem
from skfem.helpers import dot

from afsi.errors import InvertedElementError, SolidError

__all__ = ["InvertedElementError", "Solid", "SolidError"]

FloatArray = npt.NDArray[np.float64]
Pressure = Union[float, Callable[[float], float]]




@skfem.BilinearForm
def _vector_mass(u, v, w):
    return dot(u, v)


def _nearest(X: FloatArray, pts: FloatArray):
    """Squared distance to, and index of, the nearest of the points ``X`` for each of ``pts``."""
    from scipy.spatial import cKDTree

    d, i = cKDTree(X).query(pts)
    return d**2, i


def ramp_loads(newton: Callable[[FloatArray, float, str], tuple], u: FloatArray, load_steps: int, max_halvings: int,
               progress: Optional[Callable[[int, int, float], None]] = None) -> FloatArray:
    """The load stepping of a quasi-static solve (both back ends' ``solve_static``): loads ramp
    linearly over ``load_steps`` steps from the displacement ``u``; ``newton(start, load, where)``
    returns ``(u, iterations, |b|)`` or raises :class:`SolidError`. A failing step is retried in
    halves, up to ``max_halvings`` times. Returns the final displacement."""
    # (load, u) of the last two equilibria: the start of each Newton solve is their linear
    # extrapolation (a secant predictor), which saves most iterations of a smooth load path.
    history = [(0.0, u.copy())]
    res = 0.0
    for step in range(1, load_steps + 1):
        lo, hi = (step - 1) / load_steps, step / load_steps
        where = f"at load step {step}/{load_steps} (load factor {hi:.3g})"
        total, halvings, reached = 0, 0, lo
        while reached < hi - 1e-12:
            target = hi if reached + (hi - lo) / 2**halvings > hi - 1e-12 else reached + (hi - lo) / 2**halvings
            start = u
            if len(history) == 2:
                (l0, u0), (l1, u1) = history
                start = u1 + (target - l1) / (l1 - l0) * (u1 - u0)
            try:
                try:
                    u_new, its, res = newton(start, target, where)
                except SolidError:
                    if start is u:
                        raise
                    u_new, its, res = newton(u, target, where)
            except SolidError as e:
                halvings += 1
                if halvings > max_halvings:
                    raise SolidError(f"{e}; still failing with the load increment halved {max_halvings} times") from None
                continue
            u, reached, total = u_new, target, total + its
            history = [history[-1], (target, u.copy())]
        if progress is not None:
            progress(step, total, res)
    return u


class Solid:
    """A hyperelastic solid on ``mesh`` with ``material`` (an :class:`afsi.materials.Material`).

    ``fibres``: dict name -> direction, each a constant vector ``(dim,)``, a per-node field
    ``(n_nodes, dim)`` or a per-cell field ``(n_cells, dim)``; interpolated to the quadrature points
    and normalized. ``tethers``: dict boundary part -> beta. ``pressures``: dict boundary part ->
    pressure (a number, or a function of the load factor / time). ``clamped``: boundary parts with
    zero displacement in quasi-static solves. ``volumetric``: ``{"kappa": k, "penalty": "log" |
    "quadratic"}`` adds a volumetric penalty ``U(J) = k/2 (ln J)^2`` (or ``k/2 (J - 1)^2``) of the
    element-mean Jacobian (mean dilatation), for nearly incompressible solids; use it with a
    material whose own penalty is off.
    """

    def __init__(
        self,
        mesh,
        material,
        fibres: Optional[Mapping[str, npt.ArrayLike]] = None,
        tethers: Optional[Mapping[str, float]] = None,
        pressures: Optional[Mapping[str, Pressure]] = None,
        clamped: Sequence[str] = (),
        intorder: Optional[int] = None,
        volumetric: Optional[Mapping[str, object]] = None,
    ) -> None:
        self.mesh, self.material = mesh, material
        self.dim = d = mesh.dim
        if material.dim != d:
            raise ValueError(f"solid: the material is {material.dim}D but the mesh is {d}D")
        self.basis = mesh.basis(intorder)
        self.scalar = skfem.Basis(mesh.mesh, mesh.element, quadrature=self.basis.quadrature)
        self.n_nodes = self.scalar.N
        # Gradients of the scalar basis at the quadrature points, (local dof, d, element, point),
        # the weights, and the element nodes: forces and tangents are batched contractions of these.
        self._dphi = np.stack([np.asarray(phi[0].grad) for phi in self.scalar.basis])
        self._dx = np.asarray(self.scalar.dx)
        self._enodes = np.asarray(self.scalar.element_dofs)  # (local dof, element)
        self.X: FloatArray = np.ascontiguousarray(self.scalar.doflocs.T)
        assert np.allclose(self.basis.doflocs[:, ::d], self.scalar.doflocs), "vector DoFs are node-major"
        for kind, parts in (("tether", tethers or {}), ("pressure", pressures or {}), ("clamped", {p: 0 for p in clamped})):
            unknown = sorted(set(parts) - set(mesh.boundaries))
            if unknown:
                raise ValueError(f"solid {kind}: unknown boundary part(s) {', '.join(unknown)}; the mesh has {', '.join(sorted(mesh.boundaries)) or 'none'}")
        self.fibres = self._fibres_at_quadrature(fibres or {})
        missing = [f for f in getattr(material, "fibre_names", ()) if f not in self.fibres]
        if missing:
            raise ValueError(f"solid: material {type(material).__name__} needs fibre direction(s) {', '.join(missing)}")
        # Tethers are linear: one matrix, assembled once.
        self._tether = None
        for part, beta in (tethers or {}).items():
            beta = float(beta)
            if not (np.isfinite(beta) and beta > 0):
                raise ValueError(f"solid tether {part}: beta must be a positive number, got {beta!r}")
            T = beta * _vector_mass.assemble(mesh.facet_basis(part, intorder))
            self._tether = T if self._tether is None else self._tether + T
        self._pressure_parts = {part: (self._surface(mesh.facet_basis(part, intorder, vector=False)), p) for part, p in (pressures or {}).items()}
        self._clamped = np.unique(np.concatenate([mesh.boundary_dofs(self.basis, p) for p in clamped])) if clamped else np.zeros(0, np.int64)
        self.u: FloatArray = np.zeros(self.basis.N)  # displacement, node-major flat
        self.volumetric = self._check_volumetric(volumetric)
        self._volume = np.asarray(self._dx).sum(axis=1)  # element volumes
        self._patterns: Dict[int, tuple] = {}

    # -- set-up helpers ---------------------------------------------------------------------

    def _fibres_at_quadrature(self, fibres: Mapping[str, npt.ArrayLike]) -> Dict[str, FloatArray]:
        nel, nqp = self.scalar.nelems, self.scalar.X.shape[1]
        out = {}
        for name, value in fibres.items():
            a = np.asarray(value, dtype=float)
            if a.shape == (self.dim,):
                q = np.broadcast_to(a, (nel, nqp, self.dim))
            elif a.shape == (self.n_nodes, self.dim):
                q = np.stack([np.asarray(self.scalar.interpolate(a[:, c])) for c in range(self.dim)], axis=-1)
            elif a.shape == (nel, self.dim):
                q = np.broadcast_to(a[:, None, :], (nel, nqp, self.dim))
            else:
                raise ValueError(f"solid fibres {name!r}: expected shape ({self.dim},), ({self.n_nodes}, {self.dim}) per node "
                                 f"or ({nel}, {self.dim}) per cell, got {a.shape}")
            norm = np.linalg.norm(q, axis=-1, keepdims=True)
            if not np.all(np.isfinite(q)) or np.any(norm < 1e-12):
                raise ValueError(f"solid fibres {name!r}: directions must be finite and non-zero")
            out[name] = q / norm
        return out

    @staticmethod
    def _check_volumetric(v: Optional[Mapping[str, object]]):
        if v is None:
            return None
        unknown = sorted(set(v) - {"kappa", "penalty"})
        if unknown:
            raise ValueError(f"solid volumetric: unknown key(s) {', '.join(unknown)}; valid: kappa, penalty")
        kappa, penalty = v.get("kappa"), v.get("penalty", "log")
        if isinstance(kappa, bool) or not isinstance(kappa, (int, float)) or not (np.isfinite(kappa) and kappa > 0):
            raise ValueError(f"solid volumetric: kappa must be a positive number, got {kappa!r}")
        if penalty not in ("log", "quadratic"):
            raise ValueError(f"solid volumetric: unknown penalty {penalty!r}; valid: log, quadratic")
        return {"kappa": float(kappa), "penalty": penalty}

    def _mean_dilatation(self, F: FloatArray, tangent: bool):
        """The volumetric energy ``sum_e V_e U(Jbar_e)`` of the element-mean Jacobian
        ``Jbar_e = int_e J dX / V_e`` (Nagtegaal's mean dilatation: one volume constraint per
        element, which keeps nearly incompressible P2/Q2 solids from locking). Returns the local
        forces ``-U'(Jbar) dJbar`` ``(a, e, i)`` and, with ``tangent``, the local tangents."""
        kappa, pen = self.volumetric["kappa"], self.volumetric["penalty"]
        J = np.linalg.det(F)
        iT = np.swapaxes(np.linalg.inv(F), -1, -2)
        c = np.einsum("eqij,ajeq->aeqi", iT, self._dphi)  # F^-T grad phi_a
        Jdx = J * self._dx
        g = np.einsum("eq,aeqi->aei", Jdx, c)  # V_e dJbar / du_(a,i)
        Jbar = Jdx.sum(axis=1) / self._volume
        if pen == "log":
            dU, d2U = kappa * np.log(Jbar) / Jbar, kappa * (1 - np.log(Jbar)) / Jbar**2
        else:
            dU, d2U = kappa * (Jbar - 1), np.full_like(Jbar, kappa)
        force = -dU[None, :, None] * g
        if not tangent:
            return force, None
        H = np.einsum("eq,aeqi,beqk->aibke", Jdx, c, c) - np.einsum("eq,aeqk,beqi->aibke", Jdx, c, c)
        local = (d2U / self._volume)[None, None, None, None, :] * np.einsum("aei,bek->aibke", g, g) + dU * H
        return force, local

    def _surface(self, fb: skfem.FacetBasis) -> Dict[str, FloatArray]:
        """What a surface load needs of a scalar facet basis, batched like the volume terms."""
        return {"phi": np.stack([np.asarray(b[0]) for b in fb.basis]), "dphi": np.stack([np.asarray(b[0].grad) for b in fb.basis]),
                "dx": np.asarray(fb.dx), "N": np.asarray(fb.normals), "nodes": np.asarray(fb.element_dofs)}

    def _surface_kinematics(self, sf: Dict[str, FloatArray], u: FloatArray):
        """``F^-T`` ``(f, q, i, J)``, ``J`` and ``F^-T N`` on a surface."""
        un = u.reshape(-1, self.dim)[sf["nodes"]]
        F = np.einsum("afi,ajfq->fqij", un, sf["dphi"]) + np.eye(self.dim)
        J = np.linalg.det(F)
        iT = np.swapaxes(np.linalg.inv(F), -1, -2)
        return iT, J, np.einsum("fqij,jfq->fqi", iT, sf["N"])

    def _scatter(self, nodes: npt.NDArray[np.int64], local: FloatArray) -> FloatArray:
        """Sums local vectors ``(a, e, i)`` on element nodes ``(a, e)`` into a flat nodal vector."""
        return np.bincount((self.dim * nodes[:, :, None] + np.arange(self.dim)).ravel(), local.ravel(), minlength=self.basis.N)

    def _scatter_matrix(self, nodes: npt.NDArray[np.int64], local: FloatArray) -> sp.csr_matrix:
        """Sums local matrices ``(a, i, b, k, e)`` into a sparse matrix on the vector DoFs. The
        sparsity pattern and the slot of every local entry are computed once per node set."""
        key = id(nodes)
        if key not in self._patterns:
            d, n = self.dim, self.basis.N
            v = (d * nodes[:, None, :] + np.arange(d)[None, :, None]).reshape(-1, nodes.shape[1])
            m = v.shape[0]
            rows = np.broadcast_to(v[:, None, :], (m, m, v.shape[1])).ravel()
            cols = np.broadcast_to(v[None, :, :], (m, m, v.shape[1])).ravel()
            uniq, slot = np.unique(rows.astype(np.int64) * n + cols, return_inverse=True)
            indptr = np.searchsorted(uniq // n, np.arange(n + 1))
            self._patterns[key] = (nodes, slot, indptr, (uniq % n).astype(np.int32), len(uniq))
        _, slot, indptr, indices, nnz = self._patterns[key]
        data = np.bincount(slot, local.ravel(), minlength=nnz)
        return sp.csr_matrix((data, indices, indptr), shape=(self.basis.N,) * 2)

    # -- kinematics -------------------------------------------------------------------------

    def positions(self, u: Optional[FloatArray] = None) -> FloatArray:
        """Nodal positions ``chi = X + u`` ``(n, dim)``."""
        return self.X + (self.u if u is None else u).reshape(-1, self.dim)

    def deformation_gradient(self, u: Optional[FloatArray] = None, where: str = "") -> FloatArray:
        """``F = I + grad u`` at the quadrature points, ``(nel, nqp, d, d)``; checks ``det F > 0``."""
        un = (self.u if u is None else u).reshape(-1, self.dim)[self._enodes]  # (a, e, i)
        F = np.einsum("aei,ajeq->eqij", un, self._dphi) + np.eye(self.dim)
        J = np.linalg.det(F)
        bad = ~(J > 0)
        if bad.any():
            e, q = np.argwhere(bad)[0]
            raise InvertedElementError(f"solid: inverted element {int(e)} (J = {J[e, q]:.3g} at quadrature point {int(q)}; "
                                       f"{int(bad.any(axis=1).sum())} element(s) in all){' ' + where if where else ''}")
        return F

    # -- forces -----------------------------------------------------------------------------

    def _pressure_value(self, p: Pressure, load: float) -> float:
        return float(p(load)) if callable(p) else float(p) * load

    def residual(self, u: Optional[FloatArray] = None, load: float = 1.0, where: str = "") -> FloatArray:
        """The nodal force ``b`` (flat, node-major) at displacement ``u``, loads scaled by ``load``
        (numbers) or evaluated at it (functions)."""
        u = self.u if u is None else u
        F = self.deformation_gradient(u, where)
        P = self.material.stress(F, fibres=self.fibres or None)  # (e, q, i, J)
        local = -np.einsum("eqij,ajeq,eq->aei", P, self._dphi, self._dx)
        if self.volumetric is not None:
            local += self._mean_dilatation(F, tangent=False)[0]
        b = self._scatter(self._enodes, local)
        if self._tether is not None:
            b -= self._tether @ u
        for sf, p in self._pressure_parts.values():
            _, J, nt = self._surface_kinematics(sf, u)
            b -= self._scatter(sf["nodes"], np.einsum("fq,fqi,afq,fq->afi", J, nt, sf["phi"], sf["dx"]) * self._pressure_value(p, load))
        return b

    def force(self, positions: FloatArray, load: float = 1.0, where: str = "") -> FloatArray:
        """The nodal forces ``(n, dim)`` at nodal positions ``(n, dim)``: for the coupling."""
        u = (np.asarray(positions, dtype=float) - self.X).ravel()
        return self.residual(u, load, where).reshape(-1, self.dim)

    def tangent(self, u: Optional[FloatArray] = None, load: float = 1.0, where: str = "") -> sp.csr_matrix:
        """``K = -d b / d u``: material, tether and follower-pressure parts."""
        u = self.u if u is None else u
        F = self.deformation_gradient(u, where)
        A = self.material.tangent(F, fibres=self.fibres or None)  # (e, q, i, J, k, L)
        T = np.einsum("ajeq,eqijkl,eq->eqaikl", self._dphi, A, self._dx, optimize=True)
        local = np.einsum("eqaikl,bleq->aibke", T, self._dphi, optimize=True)
        if self.volumetric is not None:
            local += self._mean_dilatation(F, tangent=True)[1]
        K = self._scatter_matrix(self._enodes, local)
        if self._tether is not None:
            K = K + self._tether
        for sf, p in self._pressure_parts.values():
            # d(J F^-T N)_i / d(grad u)_kL = J (F^-T_kL (F^-T N)_i - (F^-T N)_k F^-T_iL); with
            # c[b, k] = (F^-T grad phi_b)_k: K[a i, b k] = p int phi_a J (c_bk n_i - n_k c_bi).
            iT, J, nt = self._surface_kinematics(sf, u)
            c = np.einsum("fqkl,blfq->bfqk", iT, sf["dphi"])
            w = self._pressure_value(p, load) * J * sf["dx"]
            local = (np.einsum("afq,fq,bfqk,fqi->aibkf", sf["phi"], w, c, nt) - np.einsum("afq,fq,fqk,bfqi->aibkf", sf["phi"], w, nt, c))
            K = K + self._scatter_matrix(sf["nodes"], local)
        return K.tocsr()

    # -- quasi-static equilibrium -----------------------------------------------------------

    def _newton(self, u: FloatArray, free: npt.NDArray[np.int64], load: float, where: str, rtol: float, max_iter: int):
        """Newton's method at one load factor from ``u``; returns (u, iterations, |b|). Full steps,
        halved while a step would invert an element; converged when ``|b|`` falls below ``rtol``
        times the load's scale or the update stalls at round-off."""
        r = self.residual(u, load, where)[free]
        scale = max(np.linalg.norm(r), np.linalg.norm(self.residual(np.zeros_like(u), load, where)[free]), 1e-300)
        for it in range(1, max_iter + 1):
            K = self.tangent(u, load, where)[free][:, free].tocsc()
            du = self._linear_solve(K, r)
            if not np.all(np.isfinite(du)):
                raise SolidError(f"solid: singular tangent {where} (Newton iteration {it}); are enough parts clamped or tethered?")
            alpha = 1.0
            while True:
                trial = u.copy()
                trial[free] += alpha * du
                try:
                    r_trial = self.residual(trial, load, where)[free]
                    if np.all(np.isfinite(r_trial)):
                        break
                except InvertedElementError:
                    if alpha < 1e-3:
                        raise
                alpha *= 0.5
            u, r = trial, r_trial
            step = alpha * np.abs(du).max()
            if np.linalg.norm(r) <= rtol * scale or (alpha == 1.0 and step <= 1e-10 * max(np.abs(u).max(), 1e-300)):
                return u, it, float(np.linalg.norm(r))
        raise SolidError(f"solid: Newton did not converge {where}: |b| = {np.linalg.norm(r):.3e} after {max_iter} "
                         f"iterations (target {rtol * scale:.3e})")

    @staticmethod
    def _linear_solve(K: sp.csc_matrix, r: FloatArray) -> FloatArray:
        """``K^-1 r`` by SuperLU. The tangent is structurally symmetric and, near equilibrium, close
        to symmetric positive definite (only follower loads make it unsymmetric), so the symmetric
        mode (minimum-degree ordering of K + K^T, diagonal pivots) is tried first: 1.5x to 70x faster
        than the general ordering on the Land beam. If it breaks down, the general one is used."""
        try:
            x = spla.splu(K, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options=dict(SymmetricMode=True)).solve(r)
            if np.all(np.isfinite(x)) and np.linalg.norm(K @ x - r) <= 1e-8 * np.linalg.norm(r):
                return x
        except RuntimeError:  # a zero pivot
            pass
        return spla.spsolve(K, r)

    def solve_static(self, load_steps: int = 10, rtol: float = 1e-9, max_iter: int = 12, max_halvings: int = 6,
                     progress: Optional[Callable[[int, int, float], None]] = None) -> FloatArray:
        """Equilibrium ``b(u) = 0`` with clamped parts fixed, loads ramped linearly over
        ``load_steps`` steps. Each step is solved by Newton's method with the automatic tangent;
        a step that fails (an element would invert, Newton does not converge) is retried in halves,
        up to ``max_halvings`` times, before a :class:`SolidError`. Returns (and keeps) the
        displacement. ``progress(step, newton_iterations, |b|)`` after each load step."""
        free = np.setdiff1d(np.arange(self.basis.N), self._clamped)
        u = self.u.copy()
        u[self._clamped] = 0.0
        u = ramp_loads(lambda start, target, where: self._newton(start, free, target, where, rtol, max_iter),
                       u, load_steps, max_halvings, progress)
        self.u = u
        return u

    # -- evaluation -------------------------------------------------------------------------

    def energy(self, u: Optional[FloatArray] = None, load: float = 1.0) -> float:
        """The stored energy at displacement ``u``: ``int Psi(F) dX`` of the material, plus the
        mean-dilatation energy ``sum_e V_e U(Jbar_e)`` when :attr:`volumetric` is set, plus the
        tethers' ``1/2 u . (T u)``. Follower pressure loads have no potential in general and are
        left out (so is their work): ``load`` is accepted for symmetry with :meth:`residual` and
        does not enter. Checks ``det F > 0`` like :meth:`deformation_gradient`."""
        u = self.u if u is None else u
        F = self.deformation_gradient(u)
        W = self.material.energy(F, fibres=self.fibres or None)  # (e, q)
        e = float((W * self._dx).sum())
        if self.volumetric is not None:
            kappa = self.volumetric["kappa"]
            Jbar = (np.linalg.det(F) * self._dx).sum(axis=1) / self._volume
            U = 0.5 * kappa * (np.log(Jbar) ** 2 if self.volumetric["penalty"] == "log" else (Jbar - 1) ** 2)
            e += float((self._volume * U).sum())
        if self._tether is not None:
            e += 0.5 * float(u @ (self._tether @ u))
        return e

    def volume(self, u: Optional[FloatArray] = None) -> float:
        """The current volume (area in 2D), ``int J dX``."""
        return float((np.linalg.det(self.deformation_gradient(u)) * self._dx).sum())

    def position_at(self, reference_points: npt.ArrayLike) -> FloatArray:
        """Current positions ``(n, dim)`` of material points given in reference coordinates."""
        pts = np.asarray(reference_points, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != self.dim:
            raise ValueError(f"reference points must have shape (n, {self.dim}), got {pts.shape}")
        u = self.u.reshape(-1, self.dim)
        out = np.empty_like(pts)
        # Points that are nodes (probe points usually are) take the nodal value: skfem's element
        # search can miss points on the boundary by round-off.
        scale = 1e-9 * np.abs(self.X).max()
        d2, idx = _nearest(self.X, pts)
        on_node = d2 <= scale**2
        out[on_node] = pts[on_node] + u[idx[on_node]]
        if (~on_node).any():
            try:
                P = self.scalar.probes(pts[~on_node].T)
            except ValueError:
                raise ValueError(f"position_at: some of the points are outside the solid's reference mesh: {pts[~on_node].tolist()}") from None
            out[~on_node] = pts[~on_node] + P @ u
        return out
