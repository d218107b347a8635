"""Time integrators of the immersed coupling: one small class each, chosen by name.

An integrator advances an :class:`afsi.fsi.ImmersedSolid` by one step of the fluid's ``dt``: it
calls the solid's force, the coupling's spreading and interpolation and the fluid step in its
own order, moves the nodes (``fsi.X``) and books each phase's time (``fsi.timers``). Adding an
integrator is one class with a ``name``, a ``description`` and a :meth:`Integrator.step`, and one
:func:`register` line.

* ``"euler"`` (forward Euler, as the AFSI code): nodal forces ``F(X^n)`` are spread to the fluid's
  lattice and enter the fluid step as a body force; the new fluid velocity is interpolated to the
  nodes and moves them, ``X^{n+1} = X^n + dt U(u^{n+1}, X^n)``;
* ``"midpoint"`` (explicit midpoint, as IBAMR): ``X^{n+1/2} = X^n + dt/2 U(u^n, X^n)``, forces at
  ``X^{n+1/2}``, and ``X^{n+1} = X^n + dt U((u^n + u^{n+1}) / 2, X^{n+1/2})``.
"""

from __future__ import annotations

import time

import numpy as np
import numpy.typing as npt

__all__ = ["INTEGRATORS", "ExplicitMidpoint", "ForwardEuler", "Integrator", "make", "register"]

FloatArray = npt.NDArray[np.float64]


class Integrator:
    """The interface: :meth:`step` advances ``fsi`` by one step."""

    name = ""
    description = ""

    def step(self, fsi, external: FloatArray | None, where: str) -> None:
        """One coupled step of ``fsi`` (an :class:`afsi.fsi.ImmersedSolid`); ``external``: a further
        fluid load vector ``(dim, n)`` (body forces); ``where``: the time, for error messages."""
        raise NotImplementedError

    @staticmethod
    def _fluid_step(fsi, load: FloatArray, external: FloatArray | None) -> None:
        fsi.fluid.step(body_force=load if external is None else load + external)


class ForwardEuler(Integrator):
    name = "euler"
    description = "forward Euler"

    def step(self, fsi, external: FloatArray | None, where: str) -> None:
        f, ib, tm, clock = fsi.fluid, fsi.ib, fsi.timers, time.perf_counter
        t0 = clock()
        F = fsi.solid.force(fsi.X, load=fsi.load_of_time(f.t), where=where)
        t1 = clock()
        load = ib.solid_to_fluid(F, fsi.X)
        t2 = clock()
        self._fluid_step(fsi, load, external)
        t3 = clock()
        fsi.X = fsi.X + f.dt * ib.fluid_to_solid(f.u)  # the sort of X^n is reused
        t4 = clock()
        tm["force"] += t1 - t0
        tm["spreading"] += t2 - t1
        tm["fluid solve"] += t3 - t2
        tm["interpolation"] += t4 - t3


class ExplicitMidpoint(Integrator):
    name = "midpoint"
    description = "explicit midpoint"

    def step(self, fsi, external: FloatArray | None, where: str) -> None:
        f, ib, tm, clock = fsi.fluid, fsi.ib, fsi.timers, time.perf_counter
        dt, u0 = f.dt, f.u
        t0 = clock()
        Xh = fsi.X + 0.5 * dt * ib.fluid_to_solid(u0, fsi.X)
        t1 = clock()
        F = fsi.solid.force(Xh, load=fsi.load_of_time(f.t + 0.5 * dt), where=where)
        t2 = clock()
        load = ib.solid_to_fluid(F, Xh)
        t3 = clock()
        self._fluid_step(fsi, load, external)
        t4 = clock()
        fsi.X = fsi.X + dt * ib.fluid_to_solid(0.5 * (u0 + f.u))
        t5 = clock()
        tm["force"] += t2 - t1
        tm["spreading"] += t3 - t2
        tm["fluid solve"] += t4 - t3
        tm["interpolation"] += (t1 - t0) + (t5 - t4)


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
