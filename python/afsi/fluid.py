"""Incompressible Navier-Stokes on the background box mesh by projection (Chorin or IPCS).

Written once against a back end's box spaces (Q2 velocity, Q1 pressure): scikit-fem's
:class:`afsi.backends.skfem.BoxFluidSpaces` (the default), the lattice split in slabs over MPI
ranks :class:`afsi.backends.lattice.SlabFluidSpaces` (the dolfinx back end's default fluid) or
dolfinx's :class:`afsi.backends.dolfinx.DolfinxFluidSpaces` (UFL assembly, PETSc solvers). The spaces
give the operators (``mass``, ``divergence``, ``gradient``, ``convection``), the linear solvers
(``helmholtz``), the DoF points and faces, point evaluation and global reductions; this module
holds the scheme. One time step of density ``rho``, viscosity ``mu``, time step ``dt``:

* ``chorin`` (the AFSI paper's default): tentative velocity
  ``rho/dt (u* - u^n) + rho (u^n . grad) u^n - mu lap u* = f`` (viscosity implicit, convection
  explicit), pressure ``-lap p = -rho/dt div u*``, correction ``u^{n+1} = u* - dt/rho grad p``;
* ``ipcs`` (incremental pressure correction): the tentative step carries ``- grad p^n``, the
  Poisson problem is for the increment ``p^{n+1} - p^n``, the correction uses the increment.

The explicit convection term (``convection_scheme``):

* ``euler`` (the default): ``(u^n . grad) u^n``. With the implicit viscosity it is stable only
  while ``dt U^2 / (2 nu) < 1`` (von Neumann on the model problem: forward Euler's amplification
  on the imaginary axis against the viscosity's damping), which a flow of low viscosity and high
  speed (a lattice Reynolds number ``U h / nu`` of hundreds or more) breaks;
* ``ab3``: the third-order Adams-Bashforth extrapolation ``(23 N^n - 16 N^{n-1} + 5 N^{n-2}) / 12``
  of ``N^k = (u^k . grad) u^k`` (the first two steps of a run: forward Euler, then the second-order
  ``(3 N^n - N^{n-1}) / 2``), stable on the imaginary axis up to ``|dt lambda| < 0.72``, a CFL
  condition without the viscosity in it. One convection evaluation a step, as ``euler``; the two
  previous velocities are part of the state (:meth:`ProjectionFluid.history`).

and its form (``convection_form``): ``convective`` (the default), ``((u . grad) u, v)``, or ``skew``,
``1/2 [((u . grad) u, v) - ((u . grad) v, u)]``, which neither makes nor takes kinetic energy
whatever the discrete divergence of ``u`` (the projected velocity is divergence-free only
approximately; the convective form then feeds the flow where ``div u < 0``). The two agree for a
divergence-free ``u`` that vanishes on the walls.

Boundary conditions per face (every face needs one): ``("noslip",)``, ``("velocity", g)`` with
``g(x, t)`` returning the velocity at points ``x`` of shape ``(dim, n)`` as ``(dim, n)``, or
``("traction",)``: traction free (do nothing) with the pressure fixed to 0 there. Without a
traction face the pressure is fixed up to a constant (zero mean).

Effects a scene switches off are not assembled or evaluated: ``viscosity=False`` drops the
stiffness term, ``convection=False`` (Stokes) never evaluates the convection operator, and a body
force is only added when one is given.

Every linear system is ``alpha M + beta K`` with each face wholly Dirichlet or wholly natural.
Solver strategies (``solver=``) are the back end's: on scikit-fem ``"fastdiag"`` (exact fast
diagonalization in the Rust core, the ``"auto"`` choice), ``"direct"``, ``"amg"``; on the slab-split
lattice ``"fastdiag"`` (split over the ranks with the lattice); on dolfinx's assembled fluid
PETSc's ``"cg"``, ``"amg"``, ``"direct"`` (see each spaces' ``SOLVERS``).

Vectors are in the back end's order (lattice order for :class:`BoxFluidSpaces`; each rank's slab
of lattice planes, owned then the shared one, for :class:`SlabFluidSpaces`; dolfinx's local DoF
order, owned then ghost, for :class:`DolfinxFluidSpaces`); a velocity field is
an array ``(dim, n)``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from afsi import core

__all__ = ["ProjectionFluid", "SCHEMES", "CONVECTION_SCHEMES", "CONVECTION_FORMS", "BC_KINDS", "lattice_roughness"]

FloatArray = npt.NDArray[np.float64]
VelocityFn = Callable[[FloatArray, float], FloatArray]

SCHEMES = ("chorin", "ipcs")
CONVECTION_SCHEMES = ("euler", "ab3")
CONVECTION_FORMS = ("convective", "skew")
#: Adams-Bashforth weights of N^n, N^{n-1}, ... by how many previous steps there are
_AB = {0: (1.0,), 1: (1.5, -0.5), 2: (23.0 / 12.0, -16.0 / 12.0, 5.0 / 12.0)}
BC_KINDS = ("noslip", "velocity", "traction")


class ProjectionFluid:
    """A projection-method fluid on a back end's box spaces (:class:`afsi.backends.skfem.BoxFluidSpaces`
    or :class:`afsi.backends.lattice.SlabFluidSpaces` or :class:`afsi.backends.dolfinx.DolfinxFluidSpaces`).

    State: ``u`` (velocity field ``(dim, n_velocity)``, rows the components, in the back end's
    order: ``spaces.velocity_points`` are the DoF coordinates), ``p`` (pressure ``(n_pressure,)``,
    at ``spaces.pressure_points``), ``t`` (time).
    """

    def __init__(
        self,
        spaces,
        rho: float,
        mu: float,
        dt: float,
        bcs: dict[str, tuple],
        scheme: str = "chorin",
        convection: bool = True,
        viscosity: bool = True,
        solver: str = "auto",
        convection_scheme: str = "euler",
        convection_form: str = "convective",
    ) -> None:
        for name, v in (("density", rho), ("time step", dt)):
            if not (np.isfinite(v) and v > 0):
                raise ValueError(f"fluid: {name} must be a positive finite number, got {v!r}")
        if not (np.isfinite(mu) and mu >= 0):
            raise ValueError(f"fluid: viscosity must be a finite number >= 0, got {mu!r}")
        if scheme not in SCHEMES:
            raise ValueError(f"fluid: unknown scheme {scheme!r}; valid: {', '.join(SCHEMES)}")
        if convection_scheme not in CONVECTION_SCHEMES:
            raise ValueError(f"fluid: unknown convection scheme {convection_scheme!r}; valid: {', '.join(CONVECTION_SCHEMES)}")
        if convection_form not in CONVECTION_FORMS:
            raise ValueError(f"fluid: unknown convection form {convection_form!r}; valid: {', '.join(CONVECTION_FORMS)}")
        if solver not in spaces.SOLVERS:
            hint = getattr(spaces, "OTHER_SOLVERS", "")  # where the other strategies are
            raise ValueError(f"fluid: unknown solver {solver!r}; valid: {', '.join(spaces.SOLVERS)}{' (' + hint + ')' if hint else ''}")
        self.spaces = s = spaces
        self.rho, self.mu, self.dt = float(rho), float(mu) if viscosity else 0.0, float(dt)
        self.scheme, self.convection, self.convection_scheme = scheme, bool(convection), convection_scheme
        self.convection_form = convection_form
        self.solver = spaces.AUTO_SOLVER if solver == "auto" else solver
        self.bcs = self._check_bcs(bcs)

        vel_faces = [f for f, bc in self.bcs.items() if bc[0] in ("noslip", "velocity")]
        trac_faces = [f for f, bc in self.bcs.items() if bc[0] == "traction"]
        self.pressure_pinned = not trac_faces  # pressure defined up to a constant: zero mean
        inflow = any(bc[0] == "velocity" for bc in self.bcs.values())
        self._vel_faces, self._inflow = vel_faces, inflow
        self._momentum = s.helmholtz("velocity", self.rho / self.dt, self.mu, vel_faces, self.solver, lift=inflow)
        self._mass = s.helmholtz("velocity", 1.0, 0.0, vel_faces, self.solver, lift=False)
        self._mass_gradient = hasattr(self._mass, "solve_gradient")  # M^-1 G in one operator
        self._poisson = s.helmholtz("pressure", 0.0, 1.0, trac_faces, self.solver, lift=False, pin=self.pressure_pinned)
        X = s.velocity_points  # (the driven faces' points: there are some only with inflow)
        self._velocity_dofs = {f: (s.face_dofs(f), X[:, s.face_dofs(f)]) for f, bc in self.bcs.items() if bc[0] == "velocity"}
        self._noslip_dofs = [s.face_dofs(f) for f, bc in self.bcs.items() if bc[0] == "noslip"]

        self.u: FloatArray = np.zeros((s.dim, s.n_velocity))
        self.p: FloatArray = np.zeros(s.n_pressure)
        self.t = 0.0
        self._previous: list[FloatArray] = []  # ab3: u^{n-1}, u^{n-2} (newest first)
        self._convected: list[FloatArray] = []  # ab3: N^{n-1}, N^{n-2} of those

    def _check_bcs(self, bcs: dict[str, tuple]) -> dict[str, tuple]:
        faces = self.spaces.faces
        unknown = sorted(set(bcs) - set(faces))
        if unknown:
            raise ValueError(f"fluid boundary conditions: unknown face(s) {', '.join(unknown)}; faces are {', '.join(faces)}")
        missing = [f for f in faces if f not in bcs]
        if missing:
            raise ValueError(
                f"fluid boundary conditions: no condition for face(s) {', '.join(missing)}; "
                f"give each of {', '.join(faces)} one of {', '.join(BC_KINDS)}"
            )
        out = {}
        for f in faces:
            bc = tuple(bcs[f]) if isinstance(bcs[f], (tuple, list)) else (bcs[f],)
            if not bc or bc[0] not in BC_KINDS:
                raise ValueError(f"fluid boundary condition on {f}: unknown kind {bc[0] if bc else bc!r}; valid: {', '.join(BC_KINDS)}")
            if bc[0] == "velocity" and (len(bc) != 2 or not callable(bc[1])):
                raise ValueError(f"fluid boundary condition on {f}: 'velocity' needs a function g(x, t)")
            if bc[0] != "velocity" and len(bc) != 1:
                raise ValueError(f"fluid boundary condition on {f}: {bc[0]!r} takes no value")
            out[f] = bc
        return out

    @property
    def driven(self) -> bool:
        """Whether a face has a prescribed (possibly time-dependent) velocity."""
        return bool(self._velocity_dofs)

    def boundary_velocity(self, t: float) -> FloatArray:
        """The Dirichlet data at time t as a velocity field (zero off the Dirichlet DoFs)."""
        s = self.spaces
        g = np.zeros((s.dim, s.n_velocity))
        if self._velocity_dofs:
            for f, (dofs, X) in self._velocity_dofs.items():
                g[:, dofs] = np.asarray(self.bcs[f][1](X, t), dtype=float).reshape(s.dim, len(dofs))
            for dofs in self._noslip_dofs:  # no-slip wins at shared edges and corners
                g[:, dofs] = 0.0
        return g

    def set_time_step(self, dt: float) -> None:
        """Makes the step ``dt`` (the momentum operator ``rho/dt M + mu L`` is rebuilt: the only
        one that depends on it)."""
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"fluid: time step must be a positive finite number, got {dt!r}")
        if float(dt) != self.dt:
            self.dt = float(dt)
            self._momentum = self.spaces.helmholtz("velocity", self.rho / self.dt, self.mu, self._vel_faces, self.solver, lift=self._inflow)

    def set_velocity(self, u: Callable[[FloatArray], FloatArray]) -> None:
        """Sets the velocity to the nodal interpolant of ``u(x)`` (x of shape (dim, n))."""
        s = self.spaces
        self.u = np.array(np.broadcast_to(np.asarray(u(s.velocity_points), dtype=float), (s.dim, s.n_velocity)))

    def step(self, body_force: FloatArray | None = None) -> None:
        """Advances one time step. ``body_force``: load vectors ``(f_c, v)``, ``(dim, n_velocity)``."""
        s, rho, dt = self.spaces, self.rho, self.dt
        t1 = self.t + dt
        g = self.boundary_velocity(t1)
        # (in place where the arrays are this step's own: each is lattice-sized, tens of MB in 3D;
        # rho/dt M u - rho sum_i w_i N_i + f in one pass where the core can, else in NumPy)
        rhs = s.mass(self.u)
        terms = self._explicit_convection() if self.convection else []
        if not core.combine(rhs, rho / dt, rho, terms, body_force):
            rhs *= rho / dt
            if terms:
                conv = terms[0][0] * terms[0][1]
                for w, term in terms[1:]:
                    conv += w * term
                conv *= rho
                rhs -= conv
            if body_force is not None:
                rhs += body_force
        if self.scheme == "ipcs":
            rhs -= s.gradient(self.p)
        ustar = self._momentum.solve(rhs, g)
        phi = self._poisson.solve(-(rho / dt) * s.divergence(ustar))
        # u* = g and the correction is 0 on the Dirichlet DoFs (both solvers set them).
        correction = self._mass.solve_gradient(phi) if self._mass_gradient else self._mass.solve(s.gradient(phi))
        if not core.combine(correction, -dt / rho, 0.0, (), ustar):
            correction *= -dt / rho
            correction += ustar
        self.u = correction
        self.p = self.p + phi if self.scheme == "ipcs" else phi
        self.t = t1

    def response(self, body_force: FloatArray) -> tuple[FloatArray, FloatArray]:
        """What a further body-force load vector ``body_force`` ``(dim, n_velocity)`` in the step
        just made would have changed: the velocity ``du`` and the pressure ``dp``. The step is
        affine in its body force (the convection and the boundary data are explicit), so this is
        its linear part: the momentum solve of the load with zero Dirichlet data, its projection
        (both schemes: Chorin's pressure and the incremental one change by the same ``phi``).
        Adding ``du`` and ``dp`` to :attr:`u` and :attr:`p` (:meth:`add_response`) makes the step
        the one with the further force. One momentum, one Poisson and one mass solve."""
        s, rho, dt = self.spaces, self.rho, self.dt
        ustar = self._momentum.solve(body_force, np.zeros_like(body_force))
        phi = self._poisson.solve(-(rho / dt) * s.divergence(ustar))
        grad = self._mass.solve_gradient(phi) if self._mass_gradient else self._mass.solve(s.gradient(phi))
        ustar -= (dt / rho) * grad
        return ustar, phi

    def add_response(self, du: FloatArray, dp: FloatArray) -> None:
        """Adds a :meth:`response` to the step just made."""
        self.u = self.u + du
        self.p = self.p + dp

    def _explicit_convection(self) -> list[tuple[float, FloatArray]]:
        """The convection part of this step's right-hand side (its load vector) by
        :attr:`convection_scheme`, as weighted terms ``sum_i w_i N_i``; for ``ab3`` keeps this
        step's velocity and term for the next two."""
        N = self._convection_term(self.u)
        if self.convection_scheme == "euler":
            return [(1.0, N)]
        terms = [N, *self._convected]
        self._previous = [self.u, *self._previous][:2]
        self._convected = terms[:2]
        return list(zip(_AB[len(terms) - 1], terms))

    def history(self) -> list[FloatArray]:
        """The previous velocities the ``ab3`` convection extrapolates from (``u^{n-1}``, then
        ``u^{n-2}``; fewer at a run's start, none for ``euler``): part of the state to resume from."""
        return list(self._previous)

    def set_history(self, previous: list[FloatArray]) -> None:
        """Restores :meth:`history` (the convection terms are evaluated again from it)."""
        if self.convection_scheme == "euler" or not self.convection:
            return
        self._previous = [np.asarray(u, dtype=float) for u in previous][:2]
        self._convected = [self._convection_term(u) for u in self._previous]

    def _convection_term(self, u: FloatArray) -> FloatArray:
        s = self.spaces
        return s.skew_convection(u, u) if self.convection_form == "skew" else s.convection(u, u)

    def kinetic_energy(self) -> float:
        """``1/2 rho sum_c u_c . (M u_c)`` (``M`` the velocity mass matrix), over all ranks."""
        return 0.5 * self.rho * self.spaces.inner(self.u, self.spaces.mass(self.u))

    def divergence(self) -> float:
        """``max_i |(div u, q_i)|`` over the pressure test functions: the discrete divergence."""
        return self.spaces.max_abs(self.spaces.divergence(self.u))

    def roughness(self) -> float:
        """The velocity's lattice roughness, ``sqrt(sum |D2 u|^2 / (d sum |u|^2)) / 4`` with ``D2``
        the second differences along each axis of the velocity lattice (every component, the
        whole box): 0 for a linear field, ``(2 sin(pi / n))^2 / 4`` for a wave of ``n`` lattice spacings
        along every axis (0.095 for ten, 0.024 for twenty), 0.61 for white noise and 1 for the
        odd-even checkerboard (0 for a fluid at rest)."""
        return lattice_roughness(self.spaces.to_lattice(self.u), self.spaces.velocity_grid)

    def velocity_at(self, points: FloatArray) -> FloatArray:
        """The velocity at points ``(n, dim)``: ``(n, dim)``."""
        return self.spaces.evaluate(self.u, np.asarray(points, dtype=float))

    def pressure_at(self, points: FloatArray) -> FloatArray:
        """The pressure at points ``(n, dim)`` of the box: ``(n,)``. The pressure is continuous
        and multilinear on each cell of its lattice (Q1), so this interpolation is exact; the
        same on every back end and rank (the lattice vector is gathered)."""
        from scipy.interpolate import RegularGridInterpolator

        g = self.spaces.pressure_grid
        shape = tuple(int(n) for n in g.shape)
        axes = [np.linspace(lo, hi, n) for lo, hi, n in zip(g.lower, g.upper, shape)]
        values = np.asarray(self.spaces.to_lattice(self.p, "pressure"), dtype=float).reshape(shape)
        pts = np.asarray(points, dtype=float)
        try:
            return RegularGridInterpolator(axes, values, method="linear", bounds_error=True)(pts)
        except ValueError:
            raise ValueError(f"a point of {pts.tolist()} is outside the fluid box") from None


def lattice_roughness(u: FloatArray, grid) -> float:
    """:meth:`ProjectionFluid.roughness` of velocity rows ``u`` ``(dim, num_nodes)`` in lattice
    (C) order on ``grid`` (an :class:`afsi.core.Grid`)."""
    shape = tuple(int(n) for n in grid.shape)
    u = np.asarray(u, dtype=float).reshape((-1,) + shape)
    total = float(np.square(u).sum())
    if total == 0.0:
        return 0.0
    rough = sum(float(np.square(np.diff(u, 2, axis=a + 1)).sum()) for a in range(len(shape)))
    return float(np.sqrt(rough / (len(shape) * total)) / 4.0)
