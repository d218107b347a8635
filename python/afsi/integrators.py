"""Time integrators of the immersed coupling: one small class each, chosen by name.

An integrator advances an :class:`afsi.fsi.ImmersedSolid` by one step of the fluid's ``dt``: it
calls the solid's force, the coupling's spreading and interpolation and the fluid step in its
own order, moves the nodes (``fsi.X``), keeps the nodal forces it spread and where
(``fsi.spread``: the forces on the bodies, :mod:`afsi.bodies`) and books each phase's time
(``fsi.timers``). Adding an
integrator is one class with a ``name``, a ``description`` and a :meth:`Integrator.step`, and one
:func:`register` line.

* ``"euler"`` (forward Euler, as the AFSI code): nodal forces ``F(X^n)`` are spread to the fluid's
  lattice and enter the fluid step as a body force; the new fluid velocity is interpolated to the
  nodes and moves them, ``X^{n+1} = X^n + dt U(u^{n+1}, X^n)``;
* ``"midpoint"`` (explicit midpoint, as IBAMR): ``X^{n+1/2} = X^n + dt/2 U(u^n, X^n)``, forces at
  ``X^{n+1/2}``, and ``X^{n+1} = X^n + dt U((u^n + u^{n+1}) / 2, X^{n+1/2})``;
* ``"semi_implicit"``: the elastic force taken at the new positions through the solid's exact
  tangent, with spreading and interpolation frozen at ``X^n`` (see :class:`SemiImplicit`). The
  explicit two are stable below an elastic step limit that falls like ``h^1.5`` on thin
  structures; this one's remaining limit is the fluid's convective one.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import numpy.typing as npt
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.sparse.csgraph import reverse_cuthill_mckee

from afsi import core
from afsi.coupling import response
from afsi.errors import SimulationError
from afsi.solvers import rtol_keyword

__all__ = ["INTEGRATORS", "ExplicitMidpoint", "ForwardEuler", "ImplicitNodes", "Integrator", "SemiImplicit", "make", "register"]

FloatArray = npt.NDArray[np.float64]


class Integrator:
    """The interface: :meth:`step` advances ``fsi`` by one step."""

    name = ""
    description = ""
    #: the time-step limits the integrator has (see :mod:`afsi.run.guards`): an explicit
    #: coupling has an elastic one; the convection is explicit in every fluid step
    limits: tuple[str, ...] = ("elastic", "convective")

    def step(self, fsi, external: FloatArray | None, where: str) -> None:
        """One coupled step of ``fsi`` (an :class:`afsi.fsi.ImmersedSolid`); ``external``: a further
        fluid load vector ``(dim, n)`` (body forces); ``where``: the time, for error messages."""
        raise NotImplementedError

    @staticmethod
    def _fluid_step(fsi, load: FloatArray, external: FloatArray | None) -> None:
        fsi.fluid.step(body_force=load if external is None else load + external)

    @staticmethod
    def _implicit_forces(
        fsi, positions: FloatArray, weight: float = 1.0, offset: FloatArray | None = None, where: str = "", tangent: tuple | None = None
    ) -> float:
        """The implicit nodal forces (:class:`ImplicitNodes`: the held nodes' constraint, the
        bodies' excess inertia), after the fluid step: the nodes move by ``dt (weight
        S*(u^{n+1}) + offset)`` with ``S*`` the interpolation at ``positions`` (where the step
        spread its forces); ``tangent``: the massive nodes' elastic tangent and linearization
        (:meth:`ImplicitNodes.enforce`). Books its time as ``"implicit forces"`` and returns it
        (the caller's phase leaves it out)."""
        if fsi.implicit is None:
            return 0.0
        t0 = time.perf_counter()
        fsi.implicit.enforce(fsi, positions, weight, offset, where, tangent)
        spent = time.perf_counter() - t0
        fsi.timers["implicit forces"] = fsi.timers.get("implicit forces", 0.0) + spent
        return spent


class ForwardEuler(Integrator):
    name = "euler"
    description = "forward Euler"

    def step(self, fsi, external: FloatArray | None, where: str) -> None:
        f, ib, tm, clock = fsi.fluid, fsi.coupled, fsi.timers, time.perf_counter
        t0 = clock()
        F = fsi.force(fsi.X, load=fsi.load_of_time(f.t), where=where)
        t1 = clock()
        load = ib.solid_to_fluid(F, fsi.X)
        fsi.spread = (F, fsi.X)
        t2 = clock()
        self._fluid_step(fsi, load, external)
        solved = self._implicit_forces(fsi, fsi.X, where=where)
        t3 = clock()
        fsi.X = fsi.X + f.dt * ib.fluid_to_solid(f.u)  # the sort of X^n is reused (pinned nodes: set after)
        t4 = clock()
        tm["force"] += t1 - t0
        tm["spreading"] += t2 - t1
        tm["fluid solve"] += t3 - t2 - solved
        tm["interpolation"] += t4 - t3


class ExplicitMidpoint(Integrator):
    name = "midpoint"
    description = "explicit midpoint"

    def step(self, fsi, external: FloatArray | None, where: str) -> None:
        f, ib, tm, clock = fsi.fluid, fsi.coupled, fsi.timers, time.perf_counter
        dt, u0 = f.dt, f.u
        t0 = clock()
        # (every node: the pinned ones' half-step positions are where the solid's force is taken)
        Xh = fsi.X + 0.5 * dt * fsi.ib.fluid_to_solid(u0, fsi.X)
        t1 = clock()
        F = fsi.force(Xh, load=fsi.load_of_time(f.t + 0.5 * dt), where=where)
        t2 = clock()
        load = ib.solid_to_fluid(F, Xh)
        fsi.spread = (F, Xh)
        t3 = clock()
        self._fluid_step(fsi, load, external)
        solved = self._implicit_forces(fsi, Xh, 0.5, 0.5 * ib.fluid_to_solid(u0), where) if fsi.implicit is not None else 0.0
        t4 = clock()
        fsi.X = fsi.X + dt * ib.fluid_to_solid(0.5 * (u0 + f.u))
        t5 = clock()
        tm["force"] += t2 - t1
        tm["spreading"] += t3 - t2
        tm["fluid solve"] += t4 - t3 - solved
        tm["interpolation"] += (t1 - t0) + (t5 - t4)


class SemiImplicit(Integrator):
    """The elastic force implicit, one fluid solve per step.

    With ``S`` the spreading and ``S*`` the interpolation, both frozen at ``X^n`` (exact
    adjoints), ``F0 = F(X^n)`` and ``K = -dF/dX`` the solid's exact tangent there (material,
    volumetric penalty, tethers and follower pressures), the step wants the force at the new
    positions, ``F(X^{n+1}) ~ F0 - K dX`` with ``dX = X^{n+1} - X^n = dt S* u^{n+1}``. The fluid's
    response to a force at the nodes over one step is replaced by the lattice's local mobility
    ``M0 = c dt / rho R`` (``R`` the response of an unprojected, inviscid lattice,
    :class:`afsi.coupling.Response`: ``G / |cell|`` with ``G`` the kernel overlap for the mass
    load, ``W diag(1 / w) W^T`` with the lattice's node masses ``w`` for the adjoint one;
    ``c = mobility_scale``), which gives the predicted displacement from a system over the
    solid's nodes only:

        (I + dt M0 K) dX = dt S* u^n + dt M0 F0.

    Then one fluid step (the scene's projection scheme) with the body force spread from the
    linearized implicit force ``F0 - K dX``, and ``X^{n+1} = X^n + dt S* u^{n+1}``.

    ``M0`` over-estimates the true response (viscosity and the projection reduce it), which is
    the stable side (a heuristic, not a proof: the predicted motion is then too large, and the
    force the fluid sees too small, rather than overshooting). Under-estimating it (``c = 0.5``)
    inverts an element of the valve's leaflets at t = 0.0028 (256 x 64 cells, dt 1e-4). The
    remaining limit is the fluid's own (explicit convection, CFL): on the valve at 256 x 64 the
    full 3 s run at 1.5e-3 and fails at 2e-3 (docs/coupling.md).

    Per step: one force, one tangent, the Lagrangian solve over the solid's ``dim * n`` unknowns
    (:meth:`_solve`: matrix-free GMRES, a few sparse products an iteration), one fluid solve (as
    forward Euler), two interpolations and one spread.

    A body denser or lighter than the fluid (excess masses ``m``, :class:`ImplicitNodes`) adds its
    inertia and weight ``m (g - (dX / dt - V^n) / dt)`` to the force at the new positions: in the
    prediction ``K`` becomes ``K + m / dt^2`` and ``F0`` gains ``m (g + V^n / dt)``. The local
    mobility has no added mass, so the predicted motion is too large for a heavy body; after the
    fluid step :class:`ImplicitNodes` corrects the force its nodes spread to the motion made
    (``dX = dt S* u^{n+1}``), the inertia's and the linearized elastic force's ``-K (dX - dX_pred)``
    both, each iteration one fluid response: the step is then the implicit one it stands for (a
    disc twice as dense as the fluid starts to sink as under forward Euler at 2.5e-4 at four and
    eight times that step, where forward Euler inverts an element at four, tests/test_inertia.py).
    """

    name = "semi_implicit"
    description = "semi-implicit (implicit elastic force, local-mobility Lagrangian solve)"
    limits = ("convective",)
    mobility_scale = 1.0

    #: GMRES's relative tolerance (of the right-hand side's norm), its restart length and its
    #: most iterations in one step before the step fails
    rtol = 1e-8
    restart = 100
    max_iterations = 2000
    #: in 2D, GMRES iterations after which the solve goes over to the formed product for the run
    formed_after = 60

    def __init__(self) -> None:
        self.iterations = 0  # GMRES iterations, over the run
        self.solves = 0  # Lagrangian solves, over the run
        self._last: FloatArray | None = None  # the last step's dX: the next one's first guess
        #: whether the solve went over to the formed product (2D only, see :meth:`_solve`; None:
        #: not decided yet)
        self.direct: bool | None = None
        self._order: tuple | None = None  # (tangent's pattern, node order, DoF order) of the direct solve

    def _solve(
        self, R, K: sp.csr_matrix, c: float, b: FloatArray, d: int, where: str = "", formed=None, free: FloatArray | None = None
    ) -> FloatArray:
        """``x`` with ``(I + c (R (x) I_d) K) x = b``, ``R`` applied matrix-free
        (:class:`afsi.coupling.Response`: two sparse products) and ``K`` as a sparse product: the
        product ``R K`` is never formed (in 3D each node's stencil overlaps those of hundreds of
        others, so the formed product is nearly dense).

        Restarted GMRES without a preconditioner, from the last step's solution. The preconditioners
        tried (the sparse LU of ``I + c D K`` with ``D`` the diagonal or the row sums of ``R``, a
        Woodbury correction on top of the row sums, node-block Jacobi) all need more iterations
        than none on the valve's leaflets, the stiff disc and the coarse ventricle, and their
        factorization is dearer than the whole solve at the ventricle's paper scale
        (docs/coupling.md). A solve that does not reach ``rtol`` in ``max_iterations`` is a
        :class:`afsi.errors.SimulationError`.

        In 2D the formed product stays affordable for thin structures (a leaflet's nodes in the
        reverse Cuthill-McKee order of its mesh make it nearly banded), and there GMRES needs
        hundreds of iterations (the valve's leaflets at dt 1e-3: 326): where ``formed`` (the
        formed ``R``, on request) is given and a solve first takes more than ``formed_after``
        iterations, the product is formed and factorized (SuperLU), and the run goes on that way
        if ten passes over the factor cost less than ``formed_after`` matrix-free iterations (in
        nonzeros touched): the thin leaflets do, a bulky disc's product
        fills in and goes on by GMRES. The choice depends on the matrices only, so every rank and
        every rerun makes the same one.

        ``free``: 1 on the unknowns that move with the fluid, 0 on those of exactly held nodes
        (flat node-major; None: all free), whose rows are ``x = b`` (their displacement is
        prescribed)."""
        n = b.size
        self.solves += 1
        if float(np.linalg.norm(b)) == 0.0:
            return np.zeros(n)
        if self.direct and formed is not None:
            return self._direct(formed(), K, c, b, d, free)[0]
        trial = formed is not None and self.direct is None
        x, count, residual = self._gmres(R, K, c, b, d, self._last, self.formed_after if trial else self.max_iterations, free)
        if trial and not residual <= 10.0 * self.rtol:
            x, factor_nnz = self._direct(formed(), K, c, b, d, free)  # this step's solution either way
            # the formed way's cost, a few passes over its factor, against GMRES's lower bound
            self.direct = 10 * factor_nnz < self.formed_after * (K.nnz + 2 * d * R.nnz)
            return x
        if not residual <= 10.0 * self.rtol:
            raise SimulationError(
                f"fsi: the semi-implicit Lagrangian solve did not converge {where}: relative residual {residual:.2e} "
                f"after {count} GMRES iterations (rtol {self.rtol:g}); the step is far past the explicit elastic limit: a smaller time.dt"
            )
        self._last = x
        return x

    def _gmres(
        self, R, K: sp.csr_matrix, c: float, b: FloatArray, d: int, x0: FloatArray | None, cap: int, free: FloatArray | None = None
    ) -> tuple[FloatArray, int, float]:
        """Restarted GMRES on the operator from ``x0``, at most ``cap`` iterations: the solution,
        the iterations and the relative residual."""
        n = b.size

        def apply(x: FloatArray) -> FloatArray:
            y = c * R.apply((K @ x).reshape(-1, d)).ravel()
            if free is not None:
                y *= free
            return x + y

        count = [0]

        def counted(_residual) -> None:
            count[0] += 1

        restart = min(self.restart, n, cap)
        x, _ = spla.gmres(
            spla.LinearOperator((n, n), matvec=apply, dtype=float),
            b,
            x0=x0 if x0 is not None and x0.shape == b.shape else None,
            restart=restart,
            maxiter=max(1, -(-cap // restart)),
            atol=0.0,
            callback=counted,
            callback_type="pr_norm",
            **{_GMRES_RTOL: self.rtol},
        )
        self.iterations += count[0]
        return x, count[0], float(np.linalg.norm(b - apply(x))) / float(np.linalg.norm(b))

    def _direct(self, R: sp.csr_matrix, K: sp.csr_matrix, c: float, b: FloatArray, d: int, free: FloatArray | None = None) -> tuple[FloatArray, int]:
        """``x`` with ``(I + c (R (x) I_d) K) x = b`` by the sparse LU of the formed product, with
        the nodes in the reverse Cuthill-McKee order of the solid's mesh (once), and the factor's
        nonzeros."""
        key = (K.shape, K.nnz)
        if self._order is None or self._order[0] != key:
            nodes = reverse_cuthill_mckee(sp.csr_matrix(K[0::d, 0::d]), symmetric_mode=True)
            self._order = (key, nodes, (nodes[:, None] * d + np.arange(d)).ravel())
        nodes, p = self._order[1], self._order[2]
        A = (_vector_operator(R[nodes][:, nodes], d) @ K[p][:, p]).tocsr()  # in that order
        A *= c
        if free is not None:
            A = (sp.diags(free[p]) @ A).tocsr()
        A.setdiag(A.diagonal() + 1.0)
        lu = spla.splu(A.tocsc(), permc_spec="NATURAL")
        x = np.empty(b.size)
        x[p] = lu.solve(b[p])
        self._last = x
        return x, int(lu.L.nnz + lu.U.nnz)

    def step(self, fsi, external: FloatArray | None, where: str) -> None:
        f, ib, solid, tm, clock = fsi.fluid, fsi.ib, fsi.solid, fsi.timers, time.perf_counter
        dt, X0 = f.dt, fsi.X
        m, d = X0.shape
        t0 = clock()
        load = fsi.load_of_time(f.t + dt)
        F0 = solid.force(X0, load=load, where=where)
        K = solid.tangent((X0 - solid.X).ravel(), load=load, where=where)
        t1 = clock()
        U0 = ib.fluid_to_solid(f.u, X0)  # sorts the nodes at X^n: S and S* frozen there
        t2 = clock()
        R = ib.response_operator()
        c = self.mobility_scale * dt / f.rho  # M0 = c R
        formed = R.matrix if d == 2 else None  # in 3D the formed product is nearly dense
        imp = fsi.implicit
        massive = imp is not None and imp.massive.size > 0
        Kx = K
        if massive:  # the excess inertia m (g - (dX / dt - V^n) / dt) enters the prediction implicitly
            mass = np.zeros(m)
            mass[imp.massive] = imp.masses
            g = np.zeros(d) if imp.gravity is None else imp.gravity
            Kx = (K + sp.diags(np.repeat(mass, d) / dt**2)).tocsr()
            b = dt * U0.ravel() + dt * c * R.apply(F0 + mass[:, None] * (g + fsi.velocity / dt)).ravel()
        else:
            b = dt * U0.ravel() + dt * c * R.apply(F0).ravel()
        free = None
        if fsi.held is not None:  # the exactly held nodes' displacement is their target's
            rows = fsi.held
            H, pinned = rows.rows, rows.pinned
            free = np.ones((m, d))
            free[H] = free[pinned] = 0.0
            free = free.ravel()
            target = X0.copy()
            target[H] = rows.target(f.t + dt)
            rows.pin(target, f.t + dt)
            b = b.reshape(m, d)
            b[H], b[pinned] = target[H] - X0[H], target[pinned] - X0[pinned]
            b = b.ravel()
        dX = self._solve(R, Kx, dt * c, b, d, where, formed, free)
        if not np.all(np.isfinite(dX)):
            raise SimulationError(f"fsi: the semi-implicit system over the solid's nodes is singular {where}")
        F = F0 - (K @ dX).reshape(m, d)
        tangent = None
        if massive:  # the predicted inertia spread; corrected to the motion made after the fluid step
            E = imp.massive
            Dx = dX.reshape(m, d)
            fsi.inertia[E] = imp.masses[:, None] * (g - (Dx[E] / dt - fsi.velocity[E]) / dt)
            F += fsi.inertia
            dofs = (E[:, None] * d + np.arange(d)).ravel()
            tangent = (K[dofs][:, dofs].tocsr(), Dx[E])
        F = fsi.unpinned(F)
        t3 = clock()
        load_vector = ib.solid_to_fluid(F)
        fsi.spread = (F, X0)
        t4 = clock()
        self._fluid_step(fsi, load_vector, external)
        solved = self._implicit_forces(fsi, X0, where=where, tangent=tangent)
        t5 = clock()
        fsi.X = X0 + dt * ib.fluid_to_solid(f.u)
        t6 = clock()
        tm["force"] += t1 - t0
        tm["implicit solve"] = tm.get("implicit solve", 0.0) + t3 - t2
        tm["spreading"] += t4 - t3
        tm["fluid solve"] += t5 - t4 - solved
        tm["interpolation"] += (t2 - t1) + (t6 - t5)


class ImplicitNodes:
    """The nodal forces solved with the fluid's response after each fluid step: the exact hold of
    the markers an :class:`afsi.bodies.Constraint` holds or drives, and the excess inertia of
    bodies denser (or lighter) than the fluid.

    After an integrator's fluid step, the nodes move by ``dt U`` with ``U = weight S* u^{n+1} +
    offset`` (``S*`` the interpolation at ``positions``). The step is affine in a further force
    ``f`` on the nodes: spread, it changes the velocity by the fluid's response ``L``
    (:meth:`afsi.fluid.ProjectionFluid.response`: the momentum solve and the projection of its
    load), and ``U`` by ``weight S* L S f``. Two kinds of rows:

    * a *marker* ``A`` (held or driven) should land on its target: ``U_A = (Y_A(t^{n+1}) - X_A^n) / dt``;
    * a node of excess mass ``m_A = (rho_s - rho_f) w_A`` (``w_A`` its lumped area or volume)
      spreads its inertia and weight ``G_A = m_A (g - (U_A - V_A^n) / dt)`` (``V^n`` the node's
      velocity over the last step, ``g`` the gravity): implicit, so any density ratio is stable.

    Both in velocity units, ``(D / C + weight S* L S) f = r``, with ``D`` 0 on markers and 1 on
    mass rows and ``C`` 1 and ``m / dt``, solved by restarted GMRES over these nodes, each
    iteration one fluid response, right-preconditioned by the same with the lattice's local
    mobility ``dt / rho R`` (:class:`afsi.coupling.Response` between the nodes; its sparse LU,
    with ``R``'s diagonal times ``regularization`` added on the markers' rows), until the
    residual's 2-norm is at most ``tolerance h / dt`` (``h`` the smallest lattice spacing: no
    marker ends a step farther than ``tolerance`` spacings from its target) and, where that is
    less, ``rtol`` of the markers' force in the local mobility's measure (``rho / (dt R_AA)``
    times the velocity: a small step's force would otherwise be loose), the mass rows scaled so
    that theirs is at most ``inertia_rtol`` of the inertia and weight they spread. The fluid's
    responses of the Krylov vectors are kept, so the converged correction costs no further
    solve; the step's velocity, pressure, spread forces, the multipliers and the inertia take it.
    The next step spreads them as its first guess, extrapolated linearly in time where that
    would have guessed this step's better (:meth:`_guess`: a ramped inflow's hold takes half the
    fluid responses; a step that changes little needs one or two). A step that does not converge
    in ``max_iterations`` is a :class:`afsi.errors.SimulationError`.

    Under :class:`SemiImplicit` the mass rows also take the change of the linearized elastic
    force with the motion, ``-K (dt U - dX_pred)`` (the ``tangent`` of :meth:`enforce`): ``(dt / m)
    f + (I + T) dU = r`` with ``T = dt^2 / m K``, solved as ``(I + T)^-1 (dt / m) f + dU = (I +
    T)^-1 r`` (one sparse solve with the solid's ``I + T`` an iteration), preconditioned as above
    with ``(I + T)`` on the mass rows' local mobility: the preconditioned operator is then the
    fluid's response over the local mobility's again.

    The spreading and interpolation of the iterations go through a coupling of these nodes alone
    (:meth:`_coupling`). Held bodies do not move: their preconditioner is made once (at the
    targets); with driven or massive bodies again once they moved ``refresh`` lattice spacings.
    Held markers alone (no mass rows) have a mobility ``weight S* L S`` that does not change from
    step to step: once the iterations at the same targets have spent as many fluid responses as
    forming it exactly costs (one a column: at most :attr:`exact_unknowns` of them), it is formed
    and preconditions instead (:meth:`_exact_solve`), and a step then takes one response or none.
    On MPI ranks every number here is replicated (the interpolation is reduced over the ranks),
    so each rank makes the same iterations."""

    restart = 20
    max_iterations = 200
    regularization = 1e-2
    #: the markers' least distance apart, in lattice spacings (:class:`afsi.bodies.HeldRows`)
    marker_spacing = 0.9
    #: lattice spacings a step (velocity times dt) where no constraint asks for less
    tolerance = 1e-3
    #: the mass rows' residual against the inertia and weight they spread
    inertia_rtol = 1e-4
    #: the markers' force's relative error
    rtol = 1e-4
    #: lattice spacings the nodes may move before the preconditioner is made again
    refresh = 0.25
    #: whether a step's first guess may be the forces extrapolated in time (:meth:`_guess`)
    extrapolate = True
    #: the most unknowns (markers times the dimension) whose exact mobility is formed (its
    #: matrix and LU: 200 MB at 4096)
    exact_unknowns = 4096

    def __init__(self, held, masses: FloatArray | None = None, gravity: FloatArray | None = None) -> None:
        self.held = held  # :class:`afsi.bodies.HeldRows` or None
        H = held.rows if held else np.zeros(0, int)
        self.massive = np.zeros(0, int) if masses is None else np.flatnonzero(masses)
        self.masses = np.zeros(0) if masses is None else np.asarray(masses, dtype=float)[self.massive]
        self.gravity = gravity
        self.rows = np.concatenate([H, self.massive]).astype(int)
        self._k = H.size
        self.tol = min(held.tolerance, self.tolerance) if held else self.tolerance
        self.iterations = 0  # fluid responses, over the run
        self.steps = 0
        self.largest = 0  # the most iterations one step took
        self._lu: tuple[FloatArray, Any] | None = None  # (the points it was made at, the LU)
        self._mobility = 0.0
        self._ib: Any = None  # the coupling of these nodes alone (:meth:`_coupling`)
        self._exact: tuple[FloatArray, Any] | None = None  # (the targets it was formed at, its LU)
        #: the targets (and weight and step) the steps' responses were spent at, and how many
        #: (:meth:`_exact_solve`); part of the state to resume from
        self.spent: tuple[FloatArray | None, int] = (None, 0)
        self.formed = 0  # fluid responses spent forming exact mobilities, over the run
        #: whether the next step forms the markers' exact mobility at once: the state resumed
        #: from had it (:meth:`uses_exact`)
        self.resume_exact = False
        #: the change over the last step of the forces these rows ended it with, and how far the
        #: guess they spread in the next one is ahead of them (:meth:`_guess`), ``(rows, d)``
        #: each (None: no step yet); part of the state to resume from
        self.trend: FloatArray | None = None
        self.ahead: FloatArray | None = None

    def _preconditioner(self, ib, points: FloatArray, weight: float, dt: float, rho: float, T: sp.csr_matrix | None = None):
        """The preconditioner's solve, made again where the nodes moved more than ``refresh``
        lattice spacings since it was made (or the step changed): it is an approximation either
        way, and its factorization costs more than the solve where bodies move. With the mass
        rows' elastic tangent ``T`` (in their units) it couples the components: made each step,
        over the vector unknowns, the mass rows' ``(I + T)^-1 (dt / m) f + M f`` (``M`` the local
        mobility) solved as ``(dt / m) f + (I + T) M f`` with ``(I + T)`` times their right-hand side."""
        key = np.concatenate([points.ravel(), [weight, dt]])
        h = float(min(ib.grid.spacing))
        made = None if self._lu is None else self._lu[0]
        stale = (
            made is None
            or made.shape != key.shape
            or not np.array_equal(made[-2:], key[-2:])
            or float(np.abs(made[:-2] - key[:-2]).max(initial=0.0)) > self.refresh * h
        )
        if stale or self._lu is None or T is not None:
            R = self._local_mobility(ib, points)
            k = self._k
            scale = weight * dt / rho
            diagonal = np.concatenate([self.regularization * R.diagonal()[:k] * scale, dt / self.masses])
            if T is None:
                self._lu = (key, spla.splu((scale * R + sp.diags(diagonal)).tocsc()))
            else:
                d = points.shape[1]
                M = _vector_operator(scale * R, d)
                lower = sp.vstack([sp.csr_matrix((k * d, M.shape[1])), T @ M[k * d :]])
                lu_vec = spla.splu((M + sp.diags(np.repeat(diagonal, d)) + lower).tocsc())
                self._lu = None  # (made again next step: the tangent changes)

                def solve(z: FloatArray) -> FloatArray:
                    y = z.ravel().copy()
                    y[k * d :] += T @ y[k * d :]
                    return lu_vec.solve(y).reshape(z.shape)

                return solve
        lu = self._lu[1]
        return lambda z: lu.solve(z)

    def _local_mobility(self, ib, points: FloatArray) -> sp.csr_matrix:
        """The lattice's local mobility ``R`` between the nodes at ``points``
        (:func:`afsi.coupling.response`); keeps the markers' mean ``R_AA``, the measure of the
        force that :attr:`rtol` is of."""
        R = response(core.Plan(ib.grid, ib.kernel, np.ascontiguousarray(points)), ib.load or "mass", ib._masses())
        self._mobility = float(R.diagonal()[: self._k].mean()) if self._k else 0.0
        return R

    def _exact_solve(self, fsi, ib, points: FloatArray, current: FloatArray, weight: float):
        """The solve of the markers' exact mobility ``weight S* L S`` at their targets
        ``points`` (a dense LU), where it is formed: the targets, ``weight`` and ``dt`` the same
        as at the last step (a held body's; a driven one's targets move each step), at most
        :attr:`exact_unknowns` columns, and the iterations at these targets have spent as many
        fluid responses as forming it costs, one a column (the ski rental's rule: whatever the
        run's length, at most twice what the better of the two choices would have spent). The
        preconditioned operator is then the identity up to how far the nodes are from their
        targets: one iteration meets the tolerance. ``current``: where the nodes are (the
        iterations' coupling is left there). None where not formed. A run resumed from a state
        that had it (:attr:`resume_exact`) forms it again at its first step, as it was."""
        f = fsi.fluid
        n, d = points.size, points.shape[1]
        key = np.concatenate([points.ravel(), [weight, f.dt]])
        if self._exact is not None and np.array_equal(self._exact[0], key):
            return _single_precision_solve(self._exact[1])
        made, spent = self.spent
        resumed, self.resume_exact = self.resume_exact, False
        if not resumed:
            if made is None or not np.array_equal(made, key):
                self._exact, self.spent = None, (key, 0)
                return None
            if n > self.exact_unknowns or spent < n:
                return None
        self.spent = (key, spent)
        self._local_mobility(ib, points)
        M = np.empty((n, n))
        z = np.zeros(n)
        for j in range(n):
            z[j] = 1.0
            du, _ = f.response(ib.solid_to_fluid(z.reshape(-1, d), points))
            M[:, j] = weight * ib.fluid_to_solid(du, points).ravel()
            z[j] = 0.0
        ib.set_points(current)
        self.formed += n
        # in single precision: as a preconditioner it needs no more (its solve's relative error,
        # about the condition number, 5.0e2 on cylinder_2d2's 913 markers at 440 x 82 cells,
        # times 6e-8, is what one iteration leaves of the residual), and its solve, which reads
        # the whole LU, took 0.37 ms there against 1.73 in double (13 MB: it stays in the cache)
        self._exact = (key, sla.lu_factor(M.astype(np.float32), overwrite_a=True))
        return _single_precision_solve(self._exact[1])

    def uses_exact(self) -> bool:
        """Whether the steps are preconditioned by the markers' exact mobility (part of the state
        to resume from: the resumed run forms it again, so that it makes the same steps)."""
        return self._exact is not None

    def _coupling(self, fsi):
        """A coupling of the fluid with these nodes alone (the step's spreading and interpolation
        of the other nodes would carry zeros through every iteration), the step's kernel and load."""
        if self._ib is None:
            self._ib = fsi.fluid.spaces.coupling(fsi.ib.kernel, fsi.ib.load)
        return self._ib

    def enforce(
        self,
        fsi,
        positions: FloatArray,
        weight: float,
        offset: FloatArray | None,
        where: str,
        tangent: tuple[sp.csr_matrix, FloatArray] | None = None,
    ) -> None:
        """Solves this step's implicit forces (see the class) and adds them to the fluid's step,
        the multipliers, the inertia and the spread forces. ``tangent``: ``(K, dX)``, the elastic
        tangent ``K = -dF/dX`` of the massive nodes among themselves (node-major, ``(dim e, dim
        e)`` over the mass rows) and the displacement ``dX`` ``(e, dim)`` their spread elastic
        force was linearized at (:class:`SemiImplicit`): their rows then take the elastic force's
        change with the motion too, ``-K (dt U - dX)``."""
        f, P, k = fsi.fluid, self.rows, self._k
        dt, d = f.dt, positions.shape[1]
        ib = self._coupling(fsi)
        U = weight * ib.fluid_to_solid(f.u, positions[P])
        if offset is not None:
            U += offset[P]
        # the elastic tangent of the mass rows in their units (velocity): dt^2 / m K
        T = None if tangent is None or P.size == k else (sp.diags(np.repeat(dt * dt / self.masses, d)) @ tangent[0]).tocsr()
        r = np.empty((P.size, d))
        points = positions[P].copy()
        if k:  # (the fluid step is made: f.t is t^{n+1})
            Y = self.held.target(f.t)
            r[:k] = (Y - fsi.X[P[:k]]) / dt - U[:k]
            points[:k] = Y
        if P.size > k:  # the inertia wanted, less what was spread, over m / dt
            m = self.masses[:, None]
            g = 0.0 if self.gravity is None else self.gravity
            wanted = m * (g - (U[k:] - fsi.velocity[P[k:]]) / dt)
            r[k:] = (wanted - fsi.inertia[P[k:]]) * dt / m
            if T is not None and tangent is not None:  # the elastic force at the motion made, less the one spread
                r[k:] -= (T @ (dt * U[k:] - tangent[1]).ravel() / dt).reshape(-1, d)
        # with the tangent the mass rows read (dt / m) f + (I + T) dU = r; solved as
        # (I + T)^-1 (dt / m) f + dU = (I + T)^-1 r, whose preconditioned operator is the fluid's
        # response over the local mobility's, as without it (the other form is that similarly
        # transformed by the ill-conditioned I + T, which GMRES takes several times longer on)
        stiff = None if T is None else spla.splu((sp.identity(T.shape[0], format="csc") + T).tocsc())
        if stiff is not None:
            r[k:] = stiff.solve(r[k:].ravel()).reshape(-1, d)
        exact = self._exact_solve(fsi, ib, points, positions[P], weight) if T is None and P.size == k else None
        solve = exact or self._preconditioner(ib, points, weight, dt, f.rho, T)
        placed = self.tol * float(min(ib.grid.spacing)) / dt
        atol = placed
        if k:  # and the markers' force to rtol: its error is about rho / (dt R_AA) times the velocity's
            force = float(np.linalg.norm(self.held.multiplier()))
            atol = max(min(placed, self.rtol * weight * dt / f.rho * self._mobility * force), 1e-9 * placed)
        # the mass rows in the markers' units: their residual (the inertia's error, in velocity a
        # step) is to be at most inertia_rtol of the inertia and weight they spread
        scale = np.ones((P.size, 1))
        if P.size > k:
            asked = self.inertia_rtol * float(np.linalg.norm(wanted * dt / m))
            scale[k:] = atol / max(asked, 1e-6 * atol)
        r *= scale
        r_flat: FloatArray = r.ravel()
        inverse = np.concatenate([np.zeros(k), dt / self.masses])[:, None]  # D / C
        total, moved = np.zeros((P.size, d)), np.zeros((P.size, d))  # the forces, and the velocity they add
        du_total, dp_total = np.zeros_like(f.u), np.zeros_like(f.p)
        count = 0
        beta = float(np.linalg.norm(r_flat))
        while beta > atol:
            if count >= self.max_iterations:
                raise SimulationError(
                    f"fsi: the implicit nodal forces (held nodes' constraint, bodies' inertia) did not converge {where}: velocity residual "
                    f"{beta:.3e} after {count} fluid responses (tolerance {atol:.3e}: {self.tol:g} lattice spacings a step); a smaller time.dt"
                )
            basis, forces, dus, dps, ws, vs = [r_flat / beta], [], [], [], [], []
            Hm = np.zeros((self.restart + 1, self.restart))
            y: FloatArray = np.zeros(0)
            for j in range(self.restart):
                z = solve(basis[j].reshape(-1, d))
                du, dp = f.response(ib.solid_to_fluid(z))
                dU = weight * ib.fluid_to_solid(du)
                w = inverse * z
                if stiff is not None:
                    w[k:] = stiff.solve(w[k:].ravel()).reshape(-1, d)
                w = (scale * (w + dU)).ravel()
                count += 1
                forces.append(z)
                dus.append(du)
                dps.append(dp)
                ws.append(w)
                vs.append(dU)
                v = w.copy()
                for i in range(j + 1):  # modified Gram-Schmidt
                    Hm[i, j] = float(basis[i] @ v)
                    v -= Hm[i, j] * basis[i]
                Hm[j + 1, j] = float(np.linalg.norm(v))
                e1 = np.zeros(j + 2)
                e1[0] = beta
                y = np.asarray(np.linalg.lstsq(Hm[: j + 2, : j + 1], e1, rcond=None)[0], dtype=float)
                small = float(np.linalg.norm(e1 - Hm[: j + 2, : j + 1] @ y))
                if small <= atol or Hm[j + 1, j] <= 1e-14 * beta or count >= self.max_iterations:
                    break
                basis.append(v / Hm[j + 1, j])
            for i, yi in enumerate(y):
                total += yi * forces[i]
                moved += yi * vs[i]
                du_total += yi * dus[i]
                dp_total += yi * dps[i]
                r_flat = r_flat - yi * ws[i]
            beta = float(np.linalg.norm(r_flat))
        self.iterations += count
        if self.spent[0] is not None:
            self.spent = (self.spent[0], self.spent[1] + count)
        self.steps += 1
        self.largest = max(self.largest, count)
        if count:
            f.add_response(du_total, dp_total)
            if fsi.spread is not None:
                spread = fsi.spread[0].copy()
                spread[P] += total
                fsi.spread = (spread, fsi.spread[1])
        # a step left within the tolerance without a response: the exact mobility still gives the
        # markers' forces that would have met their targets exactly, by a solve over the markers
        # alone; the guess extrapolates those and not the forces spread, whose error the next
        # steps' forces undo (extrapolated, it made their residuals several times larger:
        # cylinder_2d2 on 440 x 82 cells took 0.75 fluid responses a step so, 0.49 this way)
        exact_rest = np.zeros_like(total)
        if exact is not None and count == 0 and beta > 0:
            exact_rest = exact(r_flat.reshape(-1, d))
        ahead = self._guess(total + exact_rest, T is None) + exact_rest
        if k:
            self.held.add_multiplier(total[:k] + ahead[:k])
        if T is None:
            fsi.inertia[P[k:]] += total[k:] + ahead[k:]
        elif P.size > k:  # the inertia of the motion made (the next step predicts its own)
            fsi.inertia[P[k:]] = m * (g - (U[k:] + moved[k:] - fsi.velocity[P[k:]]) / dt)

    def _guess(self, total: FloatArray, masses: bool = True) -> FloatArray:
        """The next step's first guess, ahead of the forces this step ends with (their change over
        this step ``change``, from the guess it spread and its correction ``total``): by ``change``
        again (a linear extrapolation in time) where that would have guessed this step's forces
        better than the last step's forces did, else by nothing; the markers' rows and the mass
        rows each decided on their own. (A smooth load, as a ramped inflow's hold, is guessed far
        better by the extrapolation: half the fluid responses; forces that change by about the
        solve's tolerance a step, as the held cylinder's at cylinder_2d2's start, are not: the
        extrapolation doubles the initial residual there.)

        ``masses`` False: the step predicts the mass rows' forces itself (:class:`SemiImplicit`);
        they are not guessed ahead (carrying the correction its prediction needed over to the
        next step, measured on the Turek and Hron flag, took 30% fewer fluid responses at dt
        1.5e-4 and 12% more at 1.2e-3: the prediction's error changes sign from step to step)."""
        change = total + self.ahead if self.ahead is not None else total.copy()
        ahead = np.zeros_like(change)
        if self.extrapolate and self.trend is not None and self.trend.shape == change.shape:
            for rows in (slice(0, self._k), slice(self._k, None) if masses else slice(0, 0)):
                if np.linalg.norm(change[rows] - self.trend[rows]) < np.linalg.norm(change[rows]):
                    ahead[rows] = change[rows]
        self.trend, self.ahead = change, ahead
        return ahead


def _single_precision_solve(lu):
    """The solve of a single-precision LU (:func:`scipy.linalg.lu_factor`'s) for double arrays of
    any shape, flattened (the result in double, in their shape)."""
    return lambda z: sla.lu_solve(lu, z.ravel().astype(np.float32)).astype(float).reshape(z.shape)


def _vector_operator(G: sp.csr_matrix, d: int) -> sp.csr_matrix:
    """``G (x) I_d`` on node-major vectors: row ``A d + i`` holds ``G``'s row ``A`` at the columns
    ``B d + i``. Built from ``G``'s CSR arrays directly (scipy's ``kron`` goes through COO and
    sorts)."""
    G = G.tocsr()
    G.sort_indices()
    m = G.shape[0]
    lengths = np.repeat(np.diff(G.indptr), d)  # of the new rows
    first = np.repeat(G.indptr[:-1], d)
    indptr = np.concatenate([[0], np.cumsum(lengths)])
    within = np.arange(indptr[-1]) - np.repeat(indptr[:-1], lengths)
    source = np.repeat(first, lengths) + within
    component = np.repeat(np.tile(np.arange(d), m), lengths)
    return sp.csr_matrix((G.data[source], G.indices[source] * d + component, indptr), shape=(m * d, m * d))


_GMRES_RTOL = rtol_keyword(spla.gmres)

INTEGRATORS: dict[str, type[Integrator]] = {}


def register(cls: type[Integrator]) -> type[Integrator]:
    """Adds an integrator class to :data:`INTEGRATORS` under its ``name``."""
    INTEGRATORS[cls.name] = cls
    return cls


def make(name: str) -> Integrator:
    """The integrator called ``name``; a ``ValueError`` naming the valid ones otherwise."""
    if name not in INTEGRATORS:
        raise ValueError(f"fsi: unknown integrator {name!r}; valid: {', '.join(INTEGRATORS)}")
    return INTEGRATORS[name]()


register(ForwardEuler)
register(ExplicitMidpoint)
register(SemiImplicit)
