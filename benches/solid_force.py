#!/usr/bin/env python3
"""Cost per call of the Lagrangian force operator (what the coupling calls every step) and of its
tangent (what Newton's method calls), on the solid meshes of the paper's benchmarks.

* valve leaflets: 2D, P2 triangles (2 across the thickness, 40 along), neo-Hookean E = 5.6e7, nu = 0.4,
  tethers on the wall edges;
* Land ventricle: 3D, P2 tetrahedra (gmsh, h = 2 mm), Guccione with the mean-dilatation penalty,
  10 kPa follower pressure on the endocardium.

Each figure is the best of ``--repeats`` calls at a random small deformation.
Usage: ``python benches/solid_force.py``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from afsi import materials, meshes
from afsi.solid import Solid


def best(f, repeats):
    f()
    t = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        f()
        t = min(t, time.perf_counter() - t0)
    return t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=10)
    args = ap.parse_args()
    cases = [
        (
            "valve leaflets 2D P2",
            Solid(meshes.valve_leaflets(), materials.make("neo_hookean", 2, E=5.6e7, nu=0.4), tethers={"lower_tether": 1e8, "upper_tether": 1e8}),
        ),
        (
            "Land ventricle 3D P2 (h = 2)",
            Solid(
                meshes.ventricle(h=2.0),
                materials.make("guccione", 3, C=10.0, bf=1.0, bt=1.0, bfs=1.0, kappa=0.0),
                fibres={"f": [1.0, 0.0, 0.0]},
                pressures={"endocardium": 10.0},
                volumetric={"kappa": 1000.0},
            ),
        ),
    ]
    print("| mesh | elements | nodes | force ms | tangent ms | material P only ms |")
    print("|---|---|---|---|---|---|")
    for name, s in cases:
        x = s.positions() + 1e-4 * np.random.default_rng(0).standard_normal((s.n_nodes, s.dim))
        u = (x - s.X).ravel()
        F = s.deformation_gradient(u)
        t_force = best(lambda: s.force(x), args.repeats)
        t_tan = best(lambda: s.tangent(u), max(args.repeats // 3, 1))
        t_mat = best(lambda: s.material.stress(F, fibres=s.fibres or None), args.repeats)
        print(f"| {name} | {s.mesh.mesh.nelements} | {s.n_nodes} | {1e3 * t_force:.2f} | {1e3 * t_tan:.1f} | {1e3 * t_mat:.2f} |", flush=True)


if __name__ == "__main__":
    main()
