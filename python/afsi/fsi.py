"""Fluid-structure interaction by the immersed-boundary finite-element method (nodal coupling).

:class:`ImmersedSolid` holds a solid immersed in a fluid: the nodes' positions ``X``, the
coupling between the fluid's velocity lattice and the nodes, and an integrator from
:mod:`afsi.integrators` (``"euler"``, as the AFSI code; ``"midpoint"``, as IBAMR;
``"semi_implicit"``, the elastic force implicit) that makes each step. The solid's elastic
forces act on the fluid, and it moves with the fluid's velocity; by default it carries no mass of
its own (its density is the fluid's). Two kinds of nodal force are solved after each fluid step
with the fluid's response (:class:`afsi.integrators.ImplicitNodes`): the force on nodes held or
driven by an :class:`afsi.bodies.Constraint`, until the fluid carries them to their targets, and
the inertia and weight of a body denser or lighter than the fluid
(:meth:`ImmersedSolid.set_excess_mass`). A body denser than the fluid may instead carry its
excess mass on copies of its nodes tied to them by stiff springs (:class:`PenaltyInertia`),
stepped explicitly with no fluid response solved.

The coupling is the fluid back end's (``spaces.coupling(kernel)``): on scikit-fem the whole
lattice (:class:`afsi.coupling.IBInterpolation`); on dolfinx each MPI rank's own part of it
(:class:`afsi.coupling.DistributedIBInterpolation`). The Lagrangian arrays (positions, forces,
velocities at the nodes) are the same on every rank.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import numpy.typing as npt

from afsi import integrators
from afsi.errors import OutsideBoxError, PointOutsideError

__all__ = ["ImmersedSolid", "NodeRows", "PenaltyInertia", "PointOutsideError"]

FloatArray = npt.NDArray[np.float64]


class NodeRows:
    """A coupling (``ib``) of some of the solid's ``n`` nodes, ``rows``, that takes and gives arrays
    over all of them: the other nodes' forces are not spread (they are zero: the caller's) and
    their velocity is given as zero. ``X`` as the coupling's: None reuses the last points."""

    def __init__(self, ib, rows: npt.NDArray[np.int64], n: int) -> None:
        self.ib, self.rows, self.n = ib, rows, n

    def solid_to_fluid(self, F: FloatArray, X: FloatArray | None = None) -> FloatArray:
        return self.ib.solid_to_fluid(F[self.rows], None if X is None else X[self.rows])

    def fluid_to_solid(self, u: FloatArray, X: FloatArray | None = None) -> FloatArray:
        part = self.ib.fluid_to_solid(u, None if X is None else X[self.rows])
        U = np.zeros((self.n, part.shape[1]))
        U[self.rows] = part
        return U


class PenaltyInertia:
    """The excess mass of bodies denser than the fluid on copies of their nodes, tied to the nodes
    by stiff springs (the penalty immersed boundary method for a body with mass: Kim and Peskin
    2007). The nodes ``X`` move with the fluid and spread the solid's force, as a neutrally buoyant
    body's, and the springs' pull ``K (Y - X)``; the copies ``Y`` carry the excess masses ``m =
    (rho_s - rho_f) w`` (``w`` a node's lumped share of its body's area or volume) and nothing
    else: ``m dV/dt = K (X - Y) + m g``, ``dY/dt = V``, stepped after each fluid step with the
    pull of ``X^n`` and ``Y^n`` that the fluid got, reversed (symplectic Euler). No fluid response
    is solved for the inertia: a step costs a neutrally buoyant body's.

    The springs are as stiff as the explicit step allows, ``K = min(m, BETA^2 rho_f w) / dt^2``:
    the copies oscillate on them at ``omega dt = min(1, BETA / sqrt(rho_s / rho_f - 1))`` (stable
    below 2), and the springs' stiffness per unit area is at most ``BETA^2 rho_f / dt^2``, a
    quarter of the explicit limit ``(C_P / dt)^2 rho_f`` of a stiffness on the nodes
    (:func:`afsi.run.guards.penalty_limit`, ``C_P = 1.8``): the rest is the elastic force's
    (:func:`afsi.run.guards.estimated_limits` takes ``sqrt(1 - BETA^2 / C_P^2)`` of its limit).
    Under an acceleration ``a`` the copies lag the nodes by ``a / omega^2``. Measured: a disc
    released in a box sinks as under the implicit inertia to 5e-5 and 1.3e-4 of its acceleration
    at densities 2 and 10 (4x that with springs a quarter as stiff: the error is the springs'
    compliance; tests/test_inertia.py). No constant to choose; a body lighter than the fluid
    cannot be treated so (its copies' mass would be negative)."""

    #: the springs' stiffness per unit area over ``rho_f / dt^2``, as a square root
    BETA = 0.9

    def __init__(self, X: FloatArray, masses: FloatArray, fluid_masses: FloatArray, gravity: FloatArray | None, dt: float) -> None:
        self.nodes = np.flatnonzero(masses)
        self.masses = np.asarray(masses, dtype=float)[self.nodes]
        if np.any(self.masses < 0):
            raise ValueError(
                "fsi: the penalty inertia carries the excess mass of bodies denser than the fluid only; a lighter body needs the implicit one"
            )
        self.stiffness = np.minimum(self.masses, self.BETA**2 * np.asarray(fluid_masses, dtype=float)[self.nodes]) / dt**2
        self.gravity = np.zeros(X.shape[1]) if gravity is None else np.asarray(gravity, dtype=float)
        #: the copies' positions and velocities ``(k, d)``: part of the state to resume from
        #: (a step replaces them)
        self.Y: FloatArray = np.array(X[self.nodes], dtype=float)
        self.V: FloatArray = np.zeros_like(self.Y)
        self._spread_from: FloatArray | None = None

    def spread(self, X: FloatArray, F: FloatArray) -> FloatArray:
        """``F`` (the solid's force at the nodes' positions ``X``, ``(n, d)``) with the springs'
        pull added on the copies' nodes (in place)."""
        self._spread_from = X
        F[self.nodes] += self.stiffness[:, None] * (self.Y - X[self.nodes])
        return F

    def advance(self, X: FloatArray, dt: float) -> None:
        """The copies' step, after the fluid step that spread :meth:`spread`'s forces from ``X``."""
        if self._spread_from is not X:
            raise RuntimeError("fsi: the penalty inertia's step needs the positions the springs pulled from")
        self.V = self.V + dt * (self.stiffness[:, None] * (X[self.nodes] - self.Y) / self.masses[:, None] + self.gravity)
        self.Y = self.Y + dt * self.V
        self._spread_from = None


def _constant_load(t: float) -> float:
    return 1.0


class ImmersedSolid:
    """A :class:`afsi.solid.Solid` immersed in a :class:`afsi.fluid.ProjectionFluid`.

    ``load_of_time(t)``: the solid's load factor at time ``t`` (1 by default; ``t`` itself for
    loads given as functions of time). ``load``: the kind of load vector the nodal forces give the
    fluid (:data:`afsi.coupling.LOADS`: ``"mass"``, as the AFSI code; ``"adjoint"``, the transpose
    of interpolation, which keeps the power balance exact; ``"mass_adjoint"``, the mass load with
    the interpolation made its exact adjoint)."""

    def __init__(
        self,
        fluid,
        solid,
        kernel: str = "ib4",
        integrator: str = "euler",
        load_of_time: Callable[[float], float] = _constant_load,
        load: str = "mass",
    ) -> None:
        self.stepper = integrators.make(integrator)
        if fluid.spaces.dim != solid.dim:
            raise ValueError(f"fsi: the fluid is {fluid.spaces.dim}D but the solid is {solid.dim}D")
        self.fluid, self.solid, self.integrator = fluid, solid, integrator
        self.ib = fluid.spaces.coupling(kernel, load)  # the back end's: serial, or distributed over its ranks
        self.X: FloatArray = solid.positions()
        self.load_of_time = load_of_time
        self.timers = {"fluid solve": 0.0, "force": 0.0, "spreading": 0.0, "interpolation": 0.0}
        #: the nodal forces ``(n, d)`` the last step spread into the fluid and the positions it
        #: spread them from (None before the first step)
        self.spread: tuple[FloatArray, FloatArray] | None = None
        #: the nodes a :class:`afsi.bodies.Constraint` holds or drives (an
        #: :class:`afsi.bodies.HeldRows`; None: there are none)
        h = float(min(self.ib.grid.spacing))
        rows = solid.held_rows(integrators.ImplicitNodes.marker_spacing * h, h) if hasattr(solid, "held_rows") else None
        self.held = rows if rows else None
        if self.held is not None:
            self.X = solid.positions()  # (a retraction moves the reference)
            self.held.pin(self.X, fluid.t)
        #: the nodes' velocity over the last step ``(n, d)`` and the excess inertia they spread
        #: (:meth:`set_excess_mass`)
        self.velocity: FloatArray = np.zeros_like(self.X)
        self.inertia: FloatArray = np.zeros_like(self.X)
        #: the coupling the explicit integrators spread and interpolate through: of the nodes that
        #: are not pinned (:class:`NodeRows`; a held part's inside spreads nothing and is set on
        #: its targets after each step: 7408 of cylinder_2d2's 8321 nodes on 440 x 82 cells), or
        #: :attr:`ib` where none is
        self.coupled = self.ib
        if self.held is not None and self.held.pinned.size:
            moving = np.setdiff1d(np.arange(self.X.shape[0]), self.held.pinned)
            self.coupled = NodeRows(fluid.spaces.coupling(kernel, load), moving, self.X.shape[0])
        #: the forces solved with the fluid's response after each step (None: none)
        self.implicit: integrators.ImplicitNodes | None = integrators.ImplicitNodes(self.held) if self.held is not None else None
        #: the excess mass carried on sprung copies of the nodes (None: solved implicitly, or none)
        self.penalty: PenaltyInertia | None = None

    def set_excess_mass(
        self, masses: FloatArray, gravity: FloatArray | None = None, method: str = "implicit", fluid_masses: FloatArray | None = None
    ) -> None:
        """Gives the nodes the excess masses ``masses`` ``(n,)`` (``(rho_s - rho_f) w_A``: a body
        denser or lighter than the fluid; 0 for a neutrally buoyant one, and on held nodes) and
        the gravity ``gravity`` ``(d,)`` acting on them. ``method``: ``"implicit"``, their inertia
        and weight spread with their forces, solved after each step
        (:class:`afsi.integrators.ImplicitNodes`), or ``"penalty"``, carried on sprung copies of
        the nodes (:class:`PenaltyInertia`; bodies denser than the fluid, forward Euler;
        ``fluid_masses`` ``(n,)``: ``rho_f w_A``)."""
        masses = np.asarray(masses, dtype=float)
        if masses.shape != (self.X.shape[0],):
            raise ValueError(f"fsi: excess masses must have shape ({self.X.shape[0]},), got {masses.shape}")
        if self.held is not None:
            masses = masses.copy()
            masses[self.held.rows] = masses[self.held.pinned] = 0.0  # their motion is prescribed
        g = None if gravity is None else np.asarray(gravity, dtype=float)
        if method == "penalty":
            if self.integrator != "euler":
                raise ValueError(f'fsi: the penalty inertia is stepped with forward Euler (coupling.integrator = "euler"), not {self.integrator}')
            if fluid_masses is None or np.shape(fluid_masses) != masses.shape:
                raise ValueError(f"fsi: the penalty inertia needs the nodes' fluid masses, shape ({self.X.shape[0]},)")
            self.penalty = PenaltyInertia(self.X, masses, fluid_masses, g, self.fluid.dt) if np.any(masses) else None
            return
        if method != "implicit":
            raise ValueError(f'fsi: the excess mass is carried "implicit" or "penalty", got {method!r}')
        self.implicit = integrators.ImplicitNodes(self.held, masses, g) if self.held is not None or np.any(masses) else None
        if self.implicit is not None and self.implicit.massive.size:
            self.inertia[self.implicit.massive] = self.implicit.masses[:, None] * (0.0 if g is None else g)  # at rest: the weight

    def force(self, X: FloatArray, load: float, where: str = "") -> FloatArray:
        """The nodal forces an explicit step spreads from ``X``: the solid's, and the excess
        inertia of the last step (the implicit solve after the fluid step corrects it), or the
        penalty inertia's springs' pull."""
        F = self.solid.force(X, load=load, where=where)
        if self.penalty is not None:
            F = self.penalty.spread(X, F)
        elif self.implicit is not None and self.implicit.massive.size:
            F = F + self.inertia
        return self.unpinned(F)

    def unpinned(self, F: FloatArray) -> FloatArray:
        """``F`` with the pinned nodes' forces taken off (in place): a held part's inside, set on its
        targets, spreads nothing; an elastic body's force there is the reaction of what holds it,
        which the support takes, not the fluid."""
        if self.held is not None and self.held.pinned.size:
            F[self.held.pinned] = 0.0
        return F

    def set_positions(self, X: FloatArray) -> None:
        """Moves the solid's nodes to ``X`` ``(n, dim)`` (e.g. a pre-stretched start)."""
        self.X = np.array(X, dtype=float)
        self.solid.u = (self.X - self.solid.X).ravel()

    def step(self, external: FloatArray | None = None) -> None:
        """One coupled step; ``external``: a further fluid load vector ``(dim, n)`` (body forces).

        The time of each phase accumulates in :attr:`timers` (seconds): ``"force"`` (the solid's
        nodal forces), ``"spreading"`` (forces to the fluid's load), ``"fluid solve"``,
        ``"interpolation"`` (the fluid's velocity at the nodes, and the move)."""
        where = f"at t = {self.fluid.t + self.fluid.dt:.6g}"
        X0 = self.X
        try:
            self.stepper.step(self, external, where)
        except OutsideBoxError as e:  # a node left the fluid box
            raise PointOutsideError(f"solid: {str(e).replace('Lagrangian point', 'node', 1)} {where}") from None
        if self.held is not None:
            self.held.pin(self.X, self.fluid.t)
        if self.penalty is not None:
            self.penalty.advance(X0, self.fluid.dt)
        if self.penalty is not None or (self.implicit is not None and self.implicit.massive.size):
            self.velocity = (self.X - X0) / self.fluid.dt
        self.solid.u = (self.X - self.solid.X).ravel()

    def position_at(self, reference_points: FloatArray) -> FloatArray:
        return self.solid.position_at(reference_points)
