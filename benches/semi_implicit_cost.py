#!/usr/bin/env python3
"""The cost of a semi-implicit step against a forward-Euler one, side by side in one run.

    .venv/bin/python benches/semi_implicit_cost.py [--steps 100] [--case NAME ...] [--paper] [--set KEY=VALUE ...]

Each case is one scene run twice from rest in this process, for the same number of steps:
forward Euler at its explicit step and ``semi_implicit`` at one or two larger steps. Per step:
the wall time of the stepping, its phases (``force`` holds the semi-implicit step's tangent
assembly too, ``implicit solve`` the Lagrangian solve), the GMRES iterations and whether the
solve went over to the formed product (2D only). ``--lagged`` measures instead whether an
earlier step's LU would do as GMRES's preconditioner on the valve (the iterations it leaves).
``--paper`` adds ventricle3d at the AFSI paper's
resolution (64^3 cells, solid.mesh.h 0.1; forward Euler at 5e-5, ``semi_implicit`` at 2e-4 and
5e-4; 1.3 to 2.3 s a semi-implicit step here, so use few steps). ``--set`` overrides scene keys in
every case (e.g. ``coupling.load=mass_adjoint``).

Note the window: the first steps of a run from rest (the load ramp's start) are not the loaded
wall; a window of 100 steps at two step sizes ends at two different times.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from afsi.run.simulation import Simulation
from afsi.scene import parse_overrides

CASES = {
    "ventricle3d": ({}, [("euler", 5e-5), ("semi_implicit", 2e-4), ("semi_implicit", 5e-4)]),
    "valve2d": ({"fluid.cells": [256, 64]}, [("euler", 4e-5), ("semi_implicit", 5e-4), ("semi_implicit", 1e-3)]),
    "stiff_disc": (
        {"solid.material.mu": 1000.0, "solid.material.lmbda": 1000.0},
        [("euler", 5e-4), ("semi_implicit", 6e-3)],
    ),
}
SCENES = {"stiff_disc": "ellipse_relaxation"}
PAPER = ({"fluid.cells": [64, 64, 64], "solid.mesh.h": 0.1}, [("euler", 5e-5), ("semi_implicit", 2e-4), ("semi_implicit", 5e-4)])


def measure(scene: str, overrides: dict, integrator: str, dt: float, steps: int) -> str:
    sim = Simulation.from_scene(scene, {**overrides, "coupling.integrator": integrator, "time.dt": dt})
    t0 = time.perf_counter()
    for _ in range(steps):
        sim.fsi.step()
    wall = time.perf_counter() - t0
    stepper = sim.fsi.stepper
    phases = ", ".join(f"{k} {1e3 * v / steps:.1f}" for k, v in sim.fsi.timers.items() if v > 0)
    line = f"  {integrator:13s} dt {dt:<7g} {1e3 * wall / steps:8.1f} ms a step (to t = {sim.fluid.t:.4g}, max |u| {np.abs(sim.fluid.u).max():.3g}): {phases}"
    if getattr(stepper, "solves", 0):
        line += f"; GMRES {stepper.iterations / stepper.solves:.1f} iterations a step"
        if stepper.direct:
            line += ", then the formed product"
    return line


def lagged_preconditioner(steps: int) -> str:
    """The valve at 256 x 64 and dt 1e-3 under ``semi_implicit`` (the formed product): at each
    step after the first, GMRES's iterations (to 1e-8) on the step's own formed system with the
    previous step's LU as a right preconditioner."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    from afsi.integrators import _vector_operator
    from afsi.solvers import rtol_keyword

    rtol = rtol_keyword(spla.gmres)

    sim = Simulation.from_scene("valve2d", {"fluid.cells": [256, 64], "coupling.integrator": "semi_implicit", "time.dt": 1e-3})
    stepper, direct = sim.fsi.stepper, sim.fsi.stepper._direct
    previous: list = []
    counts: list[int] = []

    def probe(R, K, c, b, d):
        A = (sp.identity(b.size, format="csr") + c * (_vector_operator(R, d) @ K)).tocsc()
        if previous:
            lu, count = previous[0], [0]
            op = spla.LinearOperator(A.shape, matvec=lambda y: A @ lu.solve(y), dtype=float)
            spla.gmres(
                op,
                b,
                atol=0.0,
                restart=200,
                maxiter=1,
                callback=lambda _r: count.__setitem__(0, count[0] + 1),
                callback_type="pr_norm",
                **{rtol: 1e-8},
            )
            counts.append(count[0])
        previous[:] = [spla.splu(A)]
        return direct(R, K, c, b, d)

    stepper._direct = probe
    for _ in range(steps):
        sim.fsi.step()
    return f"  the previous step's LU as GMRES's preconditioner: {min(counts)} to {max(counts)} iterations a step (median {int(np.median(counts))}, {len(counts)} steps; 200 is the cap)"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--case", action="append", choices=sorted(CASES), help="default: all")
    ap.add_argument("--paper", action="store_true", help="also ventricle3d at the paper's resolution")
    ap.add_argument("--lagged", action="store_true", help="only the valve's solve preconditioned by the previous step's LU")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a scene override for every case (value as TOML)")
    args = ap.parse_args()
    extra = parse_overrides(args.set)
    if args.lagged:
        print(lagged_preconditioner(min(args.steps, 30)), flush=True)
        return
    cases = {name: CASES[name] for name in args.case or CASES}
    if args.paper:
        cases["ventricle3d (paper scale)"] = PAPER
    for name, (overrides, runs) in cases.items():
        print(f"{name} {overrides or ''}", flush=True)
        scene = SCENES.get(name, name.split()[0])
        for integrator, dt in runs:
            print(measure(scene, {**overrides, **extra}, integrator, dt, args.steps), flush=True)


if __name__ == "__main__":
    main()
