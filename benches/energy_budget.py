"""The energy budget of a coupled run with pressure loads: ``KE + Psi - W`` over the steps.

``KE`` is the fluid's kinetic energy, ``Psi`` the solid's stored energy and ``W`` the work of the
solid's follower pressures on the nodes' moves, ``sum_n F_p(X^n) . (X^{n+1} - X^n)``. In a closed
box only viscosity lowers the budget; a coupling that makes energy raises it. Runs a built-in
scene with ``--set`` overrides to ``time.end`` (or to the step that fails) and prints the budget
every ``--every`` steps, as the table of docs/coupling.md::

    .venv/bin/python benches/energy_budget.py --set fluid.viscosity=0.04 --set time.end=0.025
    .venv/bin/python benches/energy_budget.py --set fluid.viscosity=0.04 --set coupling.load='"adjoint"' --set time.end=0.06
"""

from __future__ import annotations

import argparse
import sys

from afsi.errors import SimulationError, SolidError
from afsi.run import Simulation
from afsi.scene import parse_overrides


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", default="ventricle3d")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--every", type=int, default=20, help="print every this many steps")
    args = ap.parse_args(argv)
    sim = Simulation.from_scene(args.scene, parse_overrides(args.set))
    fsi, fluid, solid = sim.fsi, sim.fluid, sim.solid
    if fsi is None:
        print(f"{args.scene}: not a coupled scene", file=sys.stderr)
        return 2
    work = 0.0
    print("| t | KE | Psi | W | KE + Psi - W | max abs u |\n|---|---|---|---|---|---|")
    for step in range(1, sim.total_steps + 1):
        X, factor = fsi.X.copy(), fsi.load_of_time(fluid.t)
        try:
            pressure_force = solid.force(X, load=factor) - solid.force(X, load=0.0)
            fsi.step()
        except (SimulationError, SolidError) as e:
            print(f"stopped at t = {fluid.t + fluid.dt:.6g}: {e}")
            return 1
        work += float((pressure_force * (fsi.X - X)).sum())
        if step % args.every == 0 or step == sim.total_steps:
            ke, psi = fluid.kinetic_energy(), solid.energy()
            umax = fluid.spaces.max_abs(fluid.u)
            print(f"| {fluid.t:.4f} | {ke:.4g} | {psi:.4g} | {work:.4g} | {ke + psi - work:.4g} | {umax:.3g} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
