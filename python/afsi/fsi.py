"""Fluid-structure interaction by the immersed-boundary finite-element method (nodal coupling).

One step of :class:`ImmersedSolid`, with the solid's nodes at ``X^n``:

* ``"euler"`` (forward Euler, as the AFSI code): nodal forces ``F(X^n)`` are spread to the
  fluid's lattice and enter the fluid step as a body force; the new fluid velocity is interpolated
  to the nodes and moves them, ``X^{n+1} = X^n + dt U(u^{n+1}, X^n)``;
* ``"midpoint"`` (explicit midpoint, as IBAMR): ``X^{n+1/2} = X^n + dt/2 U(u^n, X^n)``, forces at
  ``X^{n+1/2}``, and ``X^{n+1} = X^n + dt U((u^n + u^{n+1}) / 2, X^{n+1/2})``.

The solid carries no mass of its own (its density is the fluid's): its elastic forces act on the
fluid, and it moves with the fluid's velocity.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from afsi.coupling import IBInterpolation

__all__ = ["INTEGRATORS", "ImmersedSolid"]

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
        self.ib = IBInterpolation(fluid.spaces, kernel)
        self.X: FloatArray = solid.positions()

    def set_positions(self, X: FloatArray) -> None:
        """Moves the solid's nodes to ``X`` ``(n, dim)`` (e.g. a pre-stretched start)."""
        self.X = np.array(X, dtype=float)
        self.solid.u = (self.X - self.solid.X).ravel()

    def step(self) -> None:
        f, dt = self.fluid, self.fluid.dt
        where = f"at t = {f.t + dt:.6g}"
        if self.integrator == "euler":
            load = self.ib.solid_to_fluid(self.solid.force(self.X, where=where), self.X)
            f.step(body_force=load)
            self.X = self.X + dt * self.ib.fluid_to_solid(f.u)  # the sort of X^n is reused
        else:
            u0 = f.u
            Xh = self.X + 0.5 * dt * self.ib.fluid_to_solid(u0, self.X)
            load = self.ib.solid_to_fluid(self.solid.force(Xh, where=where), Xh)
            f.step(body_force=load)
            self.X = self.X + dt * self.ib.fluid_to_solid(0.5 * (u0 + f.u))
        self.solid.u = (self.X - self.solid.X).ravel()

    def position_at(self, reference_points: FloatArray) -> FloatArray:
        return self.solid.position_at(reference_points)
