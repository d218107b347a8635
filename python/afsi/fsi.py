"""Fluid-structure interaction by the immersed-boundary finite-element method (nodal coupling).

One step of :class:`ImmersedSolid`, with the solid's nodes at ``X^n``:

* ``"euler"`` (forward Euler, as the AFSI code): nodal forces ``F(X^n)`` are spread to the
  fluid's lattice and enter the fluid step as a body force; the new fluid velocity is interpolated
  to the nodes and moves them, ``X^{n+1} = X^n + dt U(u^{n+1}, X^n)``;
* ``"midpoint"`` (explicit midpoint, as IBAMR): ``X^{n+1/2} = X^n + dt/2 U(u^n, X^n)``, forces at
  ``X^{n+1/2}``, and ``X^{n+1} = X^n + dt U((u^n + u^{n+1}) / 2, X^{n+1/2})``.

The solid carries no mass of its own (its density is the fluid's): its elastic forces act on the
fluid, and it moves with the fluid's velocity.

The coupling is the fluid back end's (``spaces.coupling(kernel)``): on scikit-fem the whole
lattice (:class:`afsi.coupling.IBInterpolation`); on dolfinx each MPI rank's own part of it
(:class:`afsi.coupling.DistributedIBInterpolation`). The Lagrangian arrays (positions, forces,
velocities at the nodes) are the same on every rank.
"""

from __future__ import annotations

import time
from typing import Optional

import numpy as np
import numpy.typing as npt

from afsi.errors import OutsideBoxError, PointOutsideError

__all__ = ["INTEGRATORS", "ImmersedSolid", "PointOutsideError"]

FloatArray = npt.NDArray[np.float64]
INTEGRATORS = ("euler", "midpoint")




class ImmersedSolid:
    """A :class:`afsi.solid.Solid` immersed in a :class:`afsi.fluid.ProjectionFluid`."""

    def __init__(self, fluid, solid, kernel: str = "ib4", integrator: str = "euler") -> None:
        if integrator not in INTEGRATORS:
            raise ValueError(f"fsi: unknown integrator {integrator!r}; valid: {', '.join(INTEGRATORS)}")
        if fluid.spaces.dim != solid.dim:
            raise ValueError(f"fsi: the fluid is {fluid.spaces.dim}D but the solid is {solid.dim}D")
        self.fluid, self.solid, self.integrator = fluid, solid, integrator
        self.ib = fluid.spaces.coupling(kernel)  # the back end's: serial, or distributed over its ranks
        self.X: FloatArray = solid.positions()
        self.load_of_time = lambda t: 1.0  # the solid's load factor at time t (time-dependent loads: t)
        self.timers = {"fluid solve": 0.0, "force": 0.0, "spreading": 0.0, "interpolation": 0.0}

    def set_positions(self, X: FloatArray) -> None:
        """Moves the solid's nodes to ``X`` ``(n, dim)`` (e.g. a pre-stretched start)."""
        self.X = np.array(X, dtype=float)
        self.solid.u = (self.X - self.solid.X).ravel()

    def step(self, external: Optional[FloatArray] = None) -> None:
        """One coupled step; ``external``: a further fluid load vector ``(dim, n)`` (body forces).

        The time of each phase accumulates in :attr:`timers` (seconds): ``"force"`` (the solid's
        nodal forces), ``"spreading"`` (forces to the fluid's load), ``"fluid solve"``,
        ``"interpolation"`` (the fluid's velocity at the nodes, and the move)."""
        where = f"at t = {self.fluid.t + self.fluid.dt:.6g}"
        try:
            self._step(external, where)
        except OutsideBoxError as e:  # a node left the fluid box
            raise PointOutsideError(f"solid: {str(e).replace('Lagrangian point', 'node', 1)} {where}") from None

    def _step(self, external: Optional[FloatArray], where: str) -> None:
        f, dt, tm = self.fluid, self.fluid.dt, self.timers
        clock = time.perf_counter
        if self.integrator == "euler":
            t0 = clock()
            F = self.solid.force(self.X, load=self.load_of_time(f.t), where=where)
            t1 = clock()
            load = self.ib.solid_to_fluid(F, self.X)
            t2 = clock()
            f.step(body_force=load if external is None else load + external)
            t3 = clock()
            self.X = self.X + dt * self.ib.fluid_to_solid(f.u)  # the sort of X^n is reused
            t4 = clock()
            interp = t4 - t3
        else:
            u0 = f.u
            t0 = clock()
            Xh = self.X + 0.5 * dt * self.ib.fluid_to_solid(u0, self.X)
            ta = clock()
            F = self.solid.force(Xh, load=self.load_of_time(f.t + 0.5 * dt), where=where)
            t1 = clock()
            load = self.ib.solid_to_fluid(F, Xh)
            t2 = clock()
            f.step(body_force=load if external is None else load + external)
            t3 = clock()
            self.X = self.X + dt * self.ib.fluid_to_solid(0.5 * (u0 + f.u))
            t4 = clock()
            interp = (ta - t0) + (t4 - t3)
            t0 = ta
        tm["force"] += t1 - t0
        tm["spreading"] += t2 - t1
        tm["fluid solve"] += t3 - t2
        tm["interpolation"] += interp
        self.solid.u = (self.X - self.solid.X).ravel()

    def position_at(self, reference_points: FloatArray) -> FloatArray:
        return self.solid.position_at(reference_points)
