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
* optionally an active stress along a fibre ``f0``: the second Piola-Kirchhoff stress
  ``S_a = T_a f0 (x) f0`` (Land et al. 2015's active-stress approach), ``P_a = T_a (F f0) (x) f0``,
  the derivative of ``T_a / 2 (f0 . C f0 - 1)`` at the tension ``T_a`` of the moment (a given
  function of time and the reference position; the solid's energy holds that term at it);
* optionally a mean-dilatation volumetric penalty ``sum_e V_e U(Jbar_e)`` of the element-mean
  Jacobian, ``U`` one of :data:`afsi.materials.PENALTIES` (:func:`afsi.materials.volumetric`);
* the tangent ``K = -d b / d chi`` (material, tether and follower-load parts), for Newton's method.

:meth:`Solid.solve_static` finds quasi-static equilibrium ``b(chi) = 0`` with clamped (Dirichlet)
parts by Newton's method with load stepping and a backtracking line search. An inverted element
(``det F <= 0`` at a quadrature point) is an :class:`InvertedElementError` naming the element, the
quadrature point, ``J`` and the load step or time; non-convergence is a :class:`SolidError` saying
what was reached.

The model is written once, here: :class:`Solid` checks the arguments, evaluates the loads, runs
the load stepping and Newton's method and probes positions. The assembly on a back end's own
spaces is a :class:`afsi.backends.base.SolidAssembler`: scikit-fem's bases with the core's element
loop (:mod:`afsi.backends.skfem.solid`, the default) or dolfinx's UFL forms, PETSc and MPI
(:mod:`afsi.backends.dolfinx.solid`, ``DolfinxSolid``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from afsi import materials
from afsi.errors import InvertedElementError, SolidError

__all__ = ["OUTSIDE_TOLERANCE", "InvertedElementError", "Loads", "Solid", "SolidError", "positions_at", "probe_matrix", "ramp_loads"]

FloatArray = npt.NDArray[np.float64]
Pressure = float | Callable[[float], float]
#: an active tension: a number (scaled by the load factor, like a pressure) or a function of the
#: load factor / time and the reference positions ``(dim, n)`` giving ``(n,)``
Tension = float | Callable[[float, FloatArray], FloatArray]


class Loads(dict):
    """The loads at one load factor or time, as an assembler takes them: boundary part ->
    follower pressure, and :attr:`active` the active tension at the nodes ``(n_nodes,)`` (None
    for a solid without an active stress)."""

    active: FloatArray | None = None


def _nearest(X: FloatArray, pts: FloatArray):
    """Squared distance to, and index of, the nearest of the points ``X`` for each of ``pts``."""
    from scipy.spatial import cKDTree

    d, i = cKDTree(X).query(pts)
    return d**2, i


OUTSIDE_TOLERANCE = 0.25
"""How far outside the reference mesh :meth:`Solid.position_at` takes a point, in sizes (the
largest vertex distance) of the element nearest to it: a polygon's sagitta under a circle is
at most 0.21 of its element's size (a square inscribed in the circle), far less on any mesh
finer than that."""


def _nearest_in_element(corners: FloatArray, p: FloatArray) -> FloatArray:
    """The point of the convex hull of ``corners`` ``(m, d)`` nearest to ``p``: the convex
    combination of the corners that minimizes the distance (non-negative weights summing to one,
    by non-negative least squares with the sum as a heavily weighted row)."""
    from scipy.optimize import nnls

    scale = max(float(np.ptp(corners, axis=0).max()), 1e-300)
    w = 1e3
    A = np.vstack([(corners - p).T / scale, w * np.ones(corners.shape[0])])
    b = np.concatenate([np.zeros(corners.shape[1]), [w]])
    lam, _ = nnls(A, b)
    lam /= lam.sum()
    return lam @ corners


def probe_matrix(scalar, pts: FloatArray, tolerance: float = OUTSIDE_TOLERANCE):
    """The matrix ``(len(pts), nodes)`` of the scalar basis' values at the reference points
    ``pts`` ``(n, d)`` (scikit-fem's ``probes``). A point outside the mesh within ``tolerance``
    times the nearest element's size is taken at the nearest point of that element (the element
    with a vertex nearest to it whose hull comes closest); one farther out is a ValueError that
    names it."""
    import scipy.sparse as sp
    from scipy.spatial import cKDTree

    try:
        return scalar.probes(pts.T)
    except ValueError:
        pass
    mesh = scalar.mesh
    corners_of = mesh.p[:, mesh.t].transpose(2, 1, 0)  # (element, vertex, d)
    tree = cKDTree(mesh.p.T)
    elements_of: dict[int, list[int]] = {}  # vertex -> the elements around it
    for e, verts in enumerate(mesh.t.T):
        for a in verts:
            elements_of.setdefault(int(a), []).append(e)
    moved = pts.copy()
    for i, p in enumerate(pts):
        if _finds(scalar, p):
            continue
        _, near = tree.query(p, k=min(4, mesh.p.shape[1]))
        cands = sorted({e for v in np.atleast_1d(near) for e in elements_of[int(v)]})
        nearest = [_nearest_in_element(corners_of[e], p) for e in cands]
        k = int(np.argmin([np.linalg.norm(q - p) for q in nearest]))
        best, corners = nearest[k], corners_of[cands[k]]
        best_d = float(np.linalg.norm(best - p))
        size = max(float(np.linalg.norm(a - b)) for a in corners for b in corners)
        if best_d > tolerance * size:
            raise ValueError(
                f"position_at: the point ({', '.join(f'{v:g}' for v in p)}) is outside the solid's reference mesh "
                f"({best_d:.3g} from the nearest element, more than {tolerance:g} of its size {size:.3g})"
            )
        # a hair inside the element, so that the element search finds it
        moved[i] = best + 1e-6 * (corners.mean(axis=0) - best)
    return sp.csr_matrix(scalar.probes(moved.T))


def positions_at(scalar, X: FloatArray, u: FloatArray, reference_points: npt.ArrayLike) -> FloatArray:
    """Current positions ``(n, d)`` of material points given in reference coordinates, on a body
    whose nodes ``X`` ``(nodes, d)`` of the scalar basis ``scalar`` have moved by ``u``. Points
    that are nodes (probe points usually are) take the nodal value (scikit-fem's element search
    can miss points on the boundary by round-off); the others go through :func:`probe_matrix`."""
    d = X.shape[1]
    pts = np.asarray(reference_points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != d:
        raise ValueError(f"reference points must have shape (n, {d}), got {pts.shape}")
    u = u.reshape(-1, d)
    out = np.empty_like(pts)
    scale = 1e-9 * np.abs(X).max()
    d2, idx = _nearest(X, pts)
    on_node = d2 <= scale**2
    out[on_node] = pts[on_node] + u[idx[on_node]]
    if (~on_node).any():
        out[~on_node] = pts[~on_node] + probe_matrix(scalar, pts[~on_node]) @ u
    return out


def _finds(scalar, p: FloatArray) -> bool:
    try:
        scalar.probes(p.reshape(-1, 1))
    except ValueError:
        return False
    return True


def ramp_loads(
    newton: Callable[[FloatArray, float, str], tuple],
    u: FloatArray,
    load_steps: int,
    max_halvings: int,
    progress: Callable[[int, int, float], None] | None = None,
    easy: int = 6,
    stats: dict[str, int] | None = None,
    on_step: Callable[[FloatArray], None] | None = None,
) -> FloatArray:
    """The load stepping of a quasi-static solve (:meth:`Solid.solve_static`): loads ramp
    linearly over ``load_steps`` steps from the displacement ``u``; ``newton(start, load, where)``
    returns ``(u, iterations, |b|)`` or raises :class:`SolidError`. Returns the final displacement.

    The load increment adapts and is kept from one step to the next: a failing increment is
    halved (at most ``max_halvings`` times below the step ``1 / load_steps``, else a
    :class:`SolidError`), and one that Newton solves in at most ``easy`` iterations is doubled
    for the next solve, up to the step (``easy`` = 4 saved land_ventricle a few failed solves but
    left a cantilever under follower pressure stuck before its singular point, where 6 jumps past
    it). So a hard stretch of the load path is crossed in small
    increments without first failing at the full step again at each step, and the increments
    grow back where the path is easy. Before giving up on a step, its whole increment is tried
    once from the step's start, if it was not tried there (Newton can fail in every small
    increment near a point where the path's tangent is singular and converge past it from
    further away; a cantilever under follower pressure does). Each solve starts at the secant predictor (the linear
    extrapolation of the last two equilibria); when that start inverts an element
    (:class:`InvertedElementError`), at the last equilibrium. Every step ends on its load
    ``step / load_steps`` (where ``on_step(u)``, then ``progress(step, newton_iterations, |b|)``
    report). ``stats`` (optional) counts the Newton solves (``"solves"``) and the failed ones
    (``"failures"``)."""
    # (load, u) of the last two equilibria: the start of each Newton solve is their linear
    # extrapolation (a secant predictor), which saves most iterations of a smooth load path.
    history = [(0.0, u.copy())]
    counts = {"solves": 0, "failures": 0} if stats is None else stats
    counts.setdefault("solves", 0)
    counts.setdefault("failures", 0)
    res = 0.0
    full = 1.0 / load_steps
    smallest = full / 2**max_halvings
    inc, reached = full, 0.0
    for step in range(1, load_steps + 1):
        hi = step / load_steps
        where = f"at load step {step}/{load_steps} (load factor {hi:.3g})"
        total, jump, whole = 0, False, False
        step_start = (u, list(history), reached)
        while reached < hi - 1e-12:
            target = hi if reached + inc > hi - 1e-9 * full else reached + inc
            start = u
            if len(history) == 2:
                (l0, u0), (l1, u1) = history
                start = u1 + (target - l1) / (l1 - l0) * (u1 - u0)
            counts["solves"] += 1
            whole = whole or (reached == step_start[2] and target == hi)
            try:
                try:
                    u_new, its, res = newton(start, target, where)
                except InvertedElementError:
                    # the predictor left the admissible set (an element inverted): start at u.
                    # Another failure cuts the increment (whose predictor overshoots less).
                    if start is u:
                        raise
                    counts["solves"] += 1
                    u_new, its, res = newton(u, target, where)
            except SolidError as e:
                counts["failures"] += 1
                if jump:
                    raise SolidError(
                        f"{e}; still failing with the load increment halved {max_halvings} times, and over the whole step from its start"
                    ) from None
                inc *= 0.5
                if inc < smallest * (1 - 1e-9):
                    if whole:  # the whole step from its start failed already
                        raise SolidError(f"{e}; still failing with the load increment halved {max_halvings} times") from None
                    # Last, the whole step in one increment from its start (the predictor of the
                    # steps before): Newton can fail in every small increment near a point where
                    # the path's tangent is singular, and converge past it from further away.
                    jump, inc = True, full
                    u, history, reached = step_start
                continue
            jump = False
            if its <= easy and target - reached > inc * (1 - 1e-9):
                inc = min(2 * inc, full)
            u, reached, total = u_new, target, total + its
            history = [history[-1], (target, u.copy())]
        if on_step is not None:
            on_step(u)
        if progress is not None:
            progress(step, total, res)
    return u


class Solid:
    """A hyperelastic solid on ``mesh`` with ``material`` (an :class:`afsi.materials.Material`).

    ``fibres``: dict name -> direction, each a constant vector ``(dim,)``, a per-node field
    ``(n_nodes, dim)``, a per-cell field ``(n_cells, dim)`` or a function of the reference
    position, ``g(X (dim, n)) -> (n, dim)``; interpolated to (or, a function, evaluated at) the
    quadrature points and normalized (:attr:`fibres`). A field that turns fast through a thin
    wall (a helix rotating by 180 degrees across a ventricle's wall one or two elements thick)
    wants the function: per-node vectors of opposite sense interpolate to nearly nothing between
    the nodes. ``tethers``: dict boundary part -> beta. ``pressures``: dict
    boundary part -> pressure (a number, scaled by the load factor, or a function of the load
    factor / time). ``clamped``: boundary parts with zero displacement in quasi-static solves.
    ``volumetric``: ``{"kappa": k, "penalty": name}`` adds a volumetric penalty ``U(J)``
    (:func:`afsi.materials.volumetric`; ``name`` one of :data:`afsi.materials.PENALTIES`, default
    "log": ``k/2 (ln J)^2``) of the element-mean Jacobian (mean dilatation), for nearly
    incompressible solids; use it with a material whose own penalty is off. ``active``:
    ``{"fibre": name, "tension": T}`` adds the active stress ``S_a = T f0 (x) f0`` along the fibre
    field ``name`` (one of ``fibres``), ``T`` a :data:`Tension` (evaluated at the nodes and
    interpolated to the quadrature points like a per-node fibre).

    ``assembler``: the class of the :class:`afsi.backends.base.SolidAssembler` that assembles on
    a back end's spaces (default scikit-fem's); ``comm`` is handed to it (the dolfinx one
    distributes over it: :func:`afsi.backends.dolfinx.solid.DolfinxSolid`). Positions,
    displacements (:attr:`u`, flat node-major) and forces are replicated numpy arrays in the
    SolidMesh node order whatever the assembler.
    """

    def __init__(
        self,
        mesh,
        material,
        fibres: Mapping[str, npt.ArrayLike] | None = None,
        tethers: Mapping[str, float] | None = None,
        pressures: Mapping[str, Pressure] | None = None,
        clamped: Sequence[str] = (),
        intorder: int | None = None,
        volumetric: Mapping[str, object] | None = None,
        assembler: Callable[..., Any] | None = None,
        comm: Any = None,
        active: Mapping[str, Any] | None = None,
    ) -> None:
        self.mesh, self.material = mesh, material
        self.dim = d = mesh.dim
        if material.dim != d:
            raise ValueError(f"solid: the material is {material.dim}D but the mesh is {d}D")
        for kind, parts in (("tether", tethers or {}), ("pressure", pressures or {}), ("clamped", {p: 0 for p in clamped})):
            unknown = sorted(set(parts) - set(mesh.boundaries))
            if unknown:
                raise ValueError(
                    f"solid {kind}: unknown boundary part(s) {', '.join(unknown)}; the mesh has {', '.join(sorted(mesh.boundaries)) or 'none'}"
                )
        self.intorder: int = mesh.default_intorder(intorder)
        # scikit-fem's scalar basis is the geometry of every back end: the node order (X), the
        # fibres at its quadrature points and the probes of position_at.
        self.scalar = mesh.scalar_basis(self.intorder)
        self.n_nodes: int = int(self.scalar.N)
        self.X: FloatArray = np.ascontiguousarray(self.scalar.doflocs.T)
        raw_fibres = self._check_fibres(fibres or {})
        self.fibres: dict[str, FloatArray] = self._fibres_at_quadrature(raw_fibres)
        missing = [f for f in getattr(material, "fibre_names", ()) if f not in self.fibres]
        if missing:
            raise ValueError(f"solid: material {type(material).__name__} needs fibre direction(s) {', '.join(missing)}")
        self.tethers: dict[str, float] = self._check_tethers(tethers or {})
        self.pressures: dict[str, Pressure] = dict(pressures or {})
        self.clamped: tuple[str, ...] = tuple(clamped)
        self.volumetric = self._check_volumetric(volumetric)
        self.active: dict[str, Any] | None = self._check_active(active, raw_fibres)
        if assembler is None:  # the default back end's, from the registry
            from afsi.backends import base

            assembler = base.get(base.DEFAULT).assembler()
        make = assembler
        self.assembler = make(
            mesh,
            material,
            scalar=self.scalar,
            intorder=self.intorder,
            fibres=raw_fibres,
            fibres_q=self.fibres,
            tethers=self.tethers,
            pressures=tuple(self.pressures),
            clamped=self.clamped,
            volumetric=self.volumetric,
            comm=comm,
            penalty=None if self.volumetric is None else materials.volumetric_penalty(**self.volumetric),
            active=None if self.active is None else self.active["fibre"],
        )
        self.comm = self.assembler.comm
        self.u: FloatArray = np.zeros(self.n_nodes * d)  # displacement, node-major flat
        self.static_stats: dict[str, int] = {"solves": 0, "failures": 0}  # of the last solve_static

    # -- argument checks --------------------------------------------------------------------

    def _check_fibres(self, fibres: Mapping[str, Any]) -> dict[str, Any]:
        """Each direction as a float array of one of the accepted shapes, or a function (else
        ValueError)."""
        nel, d = self.scalar.nelems, self.dim
        out = {}
        for name, value in fibres.items():
            if callable(value):
                out[name] = value
                continue
            a = np.asarray(value, dtype=float)
            if a.shape not in ((d,), (self.n_nodes, d), (nel, d)):
                raise ValueError(
                    f"solid fibres {name!r}: expected shape ({d},), ({self.n_nodes}, {d}) per node or ({nel}, {d}) per cell, got {a.shape}"
                )
            out[name] = a
        return out

    def _fibres_at_quadrature(self, fibres: Mapping[str, Any]) -> dict[str, FloatArray]:
        """Unit directions ``(nel, nqp, dim)`` at the quadrature points of :attr:`scalar`."""
        nel, nqp = self.scalar.nelems, self.scalar.X.shape[1]
        out = {}
        for name, a in fibres.items():
            if callable(a):
                points = np.asarray(self.scalar.global_coordinates()).reshape(self.dim, -1)  # (d, nel * nqp)
                q = np.asarray(a(points), dtype=float)
                if q.shape != (points.shape[1], self.dim):
                    raise ValueError(f"solid fibres {name!r}: the function gave shape {q.shape} for {points.shape[1]} points, not (n, {self.dim})")
                q = q.reshape(nel, nqp, self.dim)
            elif a.shape == (self.dim,):
                q = np.broadcast_to(a, (nel, nqp, self.dim))
            elif a.shape == (self.n_nodes, self.dim):
                q = np.stack([np.asarray(self.scalar.interpolate(a[:, c])) for c in range(self.dim)], axis=-1)
            else:
                q = np.broadcast_to(a[:, None, :], (nel, nqp, self.dim))
            norm = np.linalg.norm(q, axis=-1, keepdims=True)
            if not np.all(np.isfinite(q)) or np.any(norm < 1e-12):
                raise ValueError(f"solid fibres {name!r}: directions must be finite and non-zero")
            out[name] = q / norm
        return out

    @staticmethod
    def _check_tethers(tethers: Mapping[str, float]) -> dict[str, float]:
        out = {}
        for part, beta in tethers.items():
            beta = float(beta)
            if not (np.isfinite(beta) and beta > 0):
                raise ValueError(f"solid tether {part}: beta must be a positive number, got {beta!r}")
            out[part] = beta
        return out

    @staticmethod
    def _check_volumetric(v: Mapping[str, object] | None) -> dict[str, Any] | None:
        if v is None:
            return None
        unknown = sorted(set(v) - {"kappa", "penalty"})
        if unknown:
            raise ValueError(f"solid volumetric: unknown key(s) {', '.join(unknown)}; valid: kappa, penalty")
        kappa, penalty = v.get("kappa"), v.get("penalty", "log")
        if isinstance(kappa, bool) or not isinstance(kappa, (int, float)) or not (np.isfinite(kappa) and kappa > 0):
            raise ValueError(f"solid volumetric: kappa must be a positive number, got {kappa!r}")
        if penalty not in materials.PENALTIES:
            raise ValueError(f"solid volumetric: unknown penalty {penalty!r}; valid: {', '.join(materials.PENALTIES)}")
        return {"kappa": float(kappa), "penalty": penalty}

    @staticmethod
    def _check_active(active: Mapping[str, Any] | None, fibres: Mapping[str, FloatArray]) -> dict[str, Any] | None:
        if active is None:
            return None
        unknown = sorted(set(active) - {"fibre", "tension"})
        if unknown:
            raise ValueError(f"solid active: unknown key(s) {', '.join(unknown)}; valid: fibre, tension")
        if "fibre" not in active or "tension" not in active:
            raise ValueError("solid active: give both fibre (the name of a fibre field) and tension")
        name = active["fibre"]
        if name not in fibres:
            have = ", ".join(sorted(fibres)) or "none"
            raise ValueError(f"solid active: unknown fibre {name!r}; the solid's fibres: {have}")
        T = active["tension"]
        if not callable(T):
            if isinstance(T, bool) or not isinstance(T, (int, float)) or not np.isfinite(T):
                raise ValueError(f"solid active: tension must be a finite number or a function of (t, X), got {T!r}")
            T = float(T)
        return {"fibre": str(name), "tension": T}

    # -- loads ------------------------------------------------------------------------------

    @staticmethod
    def _pressure_value(p: Pressure, load: float) -> float:
        return float(p(load)) if callable(p) else float(p) * load

    def pressure_values(self, load: float) -> Loads:
        """The pressure of each loaded part at the load factor (or time) ``load``, and the active
        tension at the nodes (:class:`Loads`)."""
        out = Loads({part: self._pressure_value(p, load) for part, p in self.pressures.items()})
        if self.active is not None:
            out.active = self.active_tension(load)
        return out

    def active_tension(self, load: float) -> FloatArray:
        """The active tension at the nodes ``(n_nodes,)`` at the load factor (or time) ``load``:
        a number times ``load``, or the function's values at the reference positions."""
        if self.active is None:
            raise ValueError("solid: no active stress")
        T = self.active["tension"]
        if not callable(T):
            return np.full(self.n_nodes, T * float(load))
        values = np.broadcast_to(np.asarray(T(float(load), self.X.T), dtype=float), (self.n_nodes,)).copy()
        if not np.all(np.isfinite(values)):
            raise SolidError(f"solid active: the tension is not finite at {int((~np.isfinite(values)).sum())} node(s) at {load:g}")
        return values

    # -- kinematics -------------------------------------------------------------------------

    @property
    def basis(self):
        """The vector displacement basis of the scikit-fem assembler."""
        return self.assembler.basis

    def positions(self, u: FloatArray | None = None) -> FloatArray:
        """Nodal positions ``chi = X + u`` ``(n, dim)``."""
        return self.X + (self.u if u is None else u).reshape(-1, self.dim)

    def deformation_gradient(self, u: FloatArray | None = None, where: str = "") -> FloatArray:
        """``F = I + grad u`` at the quadrature points, ``(nel, nqp, d, d)``; checks ``det F > 0``
        (scikit-fem assembler)."""
        return self.assembler.deformation_gradient(self.u if u is None else u, where)

    def position_at(self, reference_points: npt.ArrayLike) -> FloatArray:
        """Current positions ``(n, dim)`` of material points given in reference coordinates. A
        point a little outside the reference mesh (at most :data:`OUTSIDE_TOLERANCE` of the
        nearest element's size: a point of the true circle outside a disc's polygon) takes the
        displacement of the nearest point of the nearest element; farther out is a ValueError
        naming the point (:func:`probe_matrix`)."""
        return positions_at(self.scalar, self.X, self.u, reference_points)

    # -- forces -----------------------------------------------------------------------------

    def residual(self, u: FloatArray | None = None, load: float = 1.0, where: str = "") -> FloatArray:
        """The nodal force ``b`` (flat, node-major) at displacement ``u``, loads scaled by ``load``
        (numbers) or evaluated at it (functions)."""
        return self.assembler.force(self.u if u is None else u, self.pressure_values(load), where)

    def force(self, positions: FloatArray, load: float = 1.0, where: str = "") -> FloatArray:
        """The nodal forces ``(n, dim)`` at nodal positions ``(n, dim)``: for the coupling."""
        u = (np.asarray(positions, dtype=float) - self.X).ravel()
        return self.residual(u, load, where).reshape(-1, self.dim)

    def tangent(self, u: FloatArray | None = None, load: float = 1.0, where: str = ""):
        """``K = -d b / d u``: material, tether and follower-pressure parts (a scipy sparse
        matrix on the flat node-major DoFs; scikit-fem assembler)."""
        return self.assembler.tangent(self.u if u is None else u, self.pressure_values(load), where)

    # -- quasi-static equilibrium -----------------------------------------------------------

    def _newton(self, x: FloatArray, load: float, where: str, rtol: float, max_iter: int):
        """Newton's method at one load factor from ``x`` (the assembler's Newton vector); returns
        (x, iterations, |b|).

        Each step is backtracked (halved, down to 1/1024) while it would invert an element: the
        assembler's force checks ``det F > 0`` at every quadrature point before it evaluates a
        stress, so a rejected trial costs one deformation gradient. Converged when ``|b|`` falls
        below ``rtol`` times the load's scale (the larger of ``|b|`` at the start and at zero
        displacement), or when a full step stalls at round-off. Gives up early, with a
        :class:`SolidError`, when the iteration is going nowhere: when ``|b|`` exceeds a million
        times that scale, or when steps had to be backtracked to 1/4 or less twice in a row
        without halving ``|b|`` (the load stepping then cuts the increment rather than spend
        ``max_iter`` iterations here)."""
        A = self.assembler
        p = self.pressure_values(load)
        r0 = A.free_force(np.zeros_like(x), p, where)
        r = A.free_force(x, p, where)
        scale = max(A.norm(r), A.norm(r0), 1e-300)
        history = [A.norm(r)]
        short = 0
        for it in range(1, max_iter + 1):
            du = A.solve_tangent(x, p, where, r)
            if not A.all_finite(du):
                raise SolidError(f"solid: singular tangent {where} (Newton iteration {it}); are enough parts clamped or tethered?")
            alpha = 1.0
            while True:
                trial = A.step(x, du, alpha)
                try:
                    r_trial = A.free_force(trial, p, where)
                    if A.all_finite(r_trial):
                        break
                    if alpha < 1e-3:
                        raise SolidError(f"solid: the force is not finite {where} (Newton iteration {it})")
                except InvertedElementError:
                    if alpha < 1e-3:
                        raise
                alpha *= 0.5
            x, r = trial, r_trial
            norm = A.norm(r)
            history.append(norm)
            step = alpha * A.max_abs(du)
            if norm <= rtol * scale or (alpha == 1.0 and step <= 1e-10 * max(A.max_abs(x), 1e-300)):
                return x, it, norm
            short = short + 1 if alpha <= 0.25 else 0
            if (short >= 2 and norm > 0.5 * history[-3]) or norm > 1e6 * scale:
                why = (
                    "|b| grew a millionfold"
                    if norm > 1e6 * scale
                    else "steps cut to 1/4 or less twice to keep every element's det F > 0, |b| not halved"
                )
                raise SolidError(
                    f"solid: Newton gave up {where} after {it} iterations ({why}): |b| = {norm:.3e}, {history[0]:.3e} at the start, "
                    f"{scale:.3e} the scale (target {rtol * scale:.3e})"
                )
        raise SolidError(f"solid: Newton did not converge {where}: |b| = {A.norm(r):.3e} after {max_iter} iterations (target {rtol * scale:.3e})")

    def solve_static(
        self,
        load_steps: int = 10,
        rtol: float = 1e-9,
        max_iter: int = 12,
        max_halvings: int = 6,
        progress: Callable[[int, int, float], None] | None = None,
    ) -> FloatArray:
        """Equilibrium ``b(u) = 0`` with clamped parts fixed, loads ramped linearly over
        ``load_steps`` steps (with a secant predictor). Each increment is solved by Newton's
        method with the assembler's exact tangent (:meth:`_newton`, which gives up early when it
        is going nowhere); the increment adapts (:func:`ramp_loads`: halved after a failure, at
        most ``max_halvings`` times below the step before a :class:`SolidError`, doubled after
        an easy solve). Returns (and keeps, replicated) the displacement.
        ``progress(step, newton_iterations, |b|)`` after each load step; :attr:`static_stats`
        counts the Newton solves and failures of the last call."""
        A = self.assembler
        self.static_stats = {"solves": 0, "failures": 0}

        def keep(x: FloatArray) -> None:
            # Each step's equilibrium is the solid's state when progress reports (a run's frames
            # and checkpoints are written there).
            self.u = A.newton_finish(x)

        x = ramp_loads(
            lambda start, target, where: self._newton(start, target, where, rtol, max_iter),
            A.newton_start(self.u),
            load_steps,
            max_halvings,
            progress,
            stats=self.static_stats,
            on_step=keep,
        )
        self.u = A.newton_finish(x)
        return self.u

    # -- evaluation -------------------------------------------------------------------------

    def energy(self, u: FloatArray | None = None, load: float = 1.0) -> float:
        """The stored energy at displacement ``u``: ``int Psi(F) dX`` of the material, plus the
        mean-dilatation energy ``sum_e V_e U(Jbar_e)`` when :attr:`volumetric` is set, plus the
        tethers' ``beta/2 int |u|^2 dA``, plus with an active stress ``int T_a / 2 (f0 . C f0 - 1)
        dX`` at the tension of ``load`` (its potential at that tension: the active force is its
        negative gradient). Follower pressure loads have no potential in general and are left out
        (so is their work). Checks ``det F > 0`` like :meth:`deformation_gradient`."""
        active = None if self.active is None else self.active_tension(load)
        return self.assembler.energy(self.u if u is None else u, active)

    def volume(self, u: FloatArray | None = None) -> float:
        """The current volume (area in 2D), ``int J dX``; checks ``det F > 0``."""
        return self.assembler.volume(self.u if u is None else u)
