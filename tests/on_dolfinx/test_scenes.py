"""Every built-in scene runs on the dolfinx back end and starts as on scikit-fem: a few steps of
each (coarsened where the scene is long), then the fluid velocity and the solid positions of the
two back ends are compared: to round-off (1e-10 relative) in 2D. On tetrahedra the two back ends'
quadrature rules differ (degree 4: basix 14 points, scikit-fem 11), and the difference of the
results is their quadrature error; the 3D scenes here therefore run with degree-8 rules on both
sides and are held to 1e-6. Measured on the coarse land_ventricle below (displacements, relative):
2.5e-5 at degree 4, 2.7e-6 at 6, 3.6e-8 at 8 - it falls with the rules' degree, as a quadrature
error does, and would not if the discretizations differed."""

from __future__ import annotations

import numpy as np
import pytest

from afsi import Simulation
from afsi.scene import BUILTIN

SHORT = {
    "lid_driven_cavity": {"fluid.cells": [8, 8], "time.end": 3 * 0.01},
    "taylor_green": {"fluid.cells": [8, 8], "time.end": 0.03},
    "ellipse_relaxation": {"fluid.cells": [16, 16], "solid.mesh.refinements": 2, "time.end": 3e-3},
    "disc_in_cavity": {"fluid.cells": [16, 16], "solid.mesh.refinements": 2, "time.end": 3 * 0.005},
    "valve2d": {"fluid.cells": [64, 16], "time.dt": 1e-4, "time.end": 3e-4},
    "valve2d_fibres": {"fluid.cells": [64, 16], "time.dt": 1e-4, "time.end": 3e-4},
    "ventricle3d": {"fluid.cells": [8, 8, 8], "solid.mesh.h": 0.6, "time.end": 3e-4, "solid.intorder": 8},
    "ventricle3d_beating": {"fluid.cells": [8, 8, 8], "solid.mesh.h": 0.6, "time.end": 3e-4, "solid.intorder": 8},
    "land_beam": {"solid.mesh.cells": [10, 1, 1], "time.dt": 0.5, "solid.intorder": 8},
    "cylinder_2d1": {"fluid.cells": [55, 10], "solid.mesh.refinements": 2, "time.end": 3 * 0.004},
    "cylinder_2d2": {"fluid.cells": [55, 10], "solid.mesh.refinements": 2, "time.end": 3 * 0.002},
    "turek_hron_fsi1": {
        "fluid.cells": [125, 20],
        "solids.cylinder.mesh.refinements": 3,
        "solids.flag.mesh.lower": [0.22899, 0.19],
        "solids.flag.mesh.cells": [18, 1],
        "time.end": 3 * 7e-5,
    },
    "turek_hron_fsi2": {"time.end": 3 * 1.5e-4},
    # coarse: a tenth of the pressure (at 10 kPa the coarse ventricle inverts an element)
    "land_ventricle": {"solid.mesh.h": 4.0, "time.dt": 0.5, "solid.pressure.endocardium": 1.0, "solid.intorder": 8},
    # coarse: a tenth of the loads, the rotating fibres and the active stress as in the scene
    "land_ventricle_active": {
        "solid.mesh.h": 4.0,
        "time.dt": 0.5,
        "solid.pressure.endocardium": 1.5,
        "solid.active.tension": 6.0,
        "solid.intorder": 8,
    },
}
# Tetrahedra (module notes). The helix fibres of land_ventricle_active and ventricle3d_beating are
# evaluated at each rule's own points, and on the long axis the field has no limit (the
# circumferential direction is undefined there): the elements at the apex integrate a field that
# is not smooth, and the two rules differ by more. Measured (relative): land_ventricle_active's
# displacements 8.6e-2 at degree 4, 1.2e-2 at 8, falling with the degree; ventricle3d_beating's
# velocity 1.2e-2 and displacements 1.4e-2 at degree 8. With matching rules (2D) the active
# stress on a function fibre agrees to 1e-12 (test_dolfinx_solid.py).
# turek_hron_fsi1's flag root lies inside the held cylinder: its markers there are near-redundant
# constraints (the fluid inside the cylinder's surface is held already), and the hold's solve then
# carries round-off further: the back ends agree to 3.7e-8 of the velocity (the same iterations,
# with the guess's extrapolation on or off), against 1e-10 with the root outside the cylinder.
TOL = {
    "ventricle3d": 1e-6,
    "land_beam": 1e-6,
    "land_ventricle": 1e-6,
    "land_ventricle_active": 3e-2,
    "ventricle3d_beating": 3e-2,
    "turek_hron_fsi1": 1e-6,
}


def test_every_builtin_scene_is_covered():
    assert sorted(SHORT) == sorted(BUILTIN)


def _state(scene, backend):
    sim = Simulation.from_scene(scene, {**SHORT[scene], "backend": backend})
    sim.run()
    out = {}
    if sim.fluid is not None:
        out["u"] = sim.fluid.spaces.to_lattice(sim.fluid.u)
    if sim.solid is not None:
        out["chi"] = sim.solid.positions()
        out["X"] = sim.solid.X
    return sim, out


@pytest.mark.parametrize("scene", sorted(SHORT))
def test_scene_runs_on_dolfinx_as_on_skfem(scene):
    sim_s, a = _state(scene, "skfem")
    sim_d, b = _state(scene, "dolfinx")
    assert sim_d.step_count == sim_s.step_count > 0
    assert "dolfinx" in " ".join(sim_d.plan()) or sim_d.fluid is None
    tol = TOL.get(scene, 1e-10)
    for key in a:
        floor = 0.0
        if key == "chi":  # compare the displacements: positions are O(1) whatever happens
            ref, got = a["chi"] - a["X"], b["chi"] - b["X"]
            # a held body's are its hold's residual, at the positions' round-off once its exact
            # mobility is formed (cylinder_2d2's here, formed at its third step: 1e-15): they
            # agree to 1e-13 at least
            floor = 1e-13
        else:
            ref, got = a[key], b[key]
        scale = np.abs(ref).max()
        assert scale > 0, key
        assert np.abs(got - ref).max() <= max(tol * scale, floor), (key, np.abs(got - ref).max() / scale)


def test_materials_by_subdomain_run_on_dolfinx_as_on_skfem():
    # a stiff lower and a soft upper leaflet (each part's UFL stress over its tagged cells)
    mixed = {
        "lower": {"name": "neo_hookean", "E": 5.6e7, "nu": 0.4},
        "upper": {"name": "neo_hookean", "E": 5.6e5, "nu": 0.4},
    }
    over = {**SHORT["valve2d"], "time.dt": 1e-5, "time.end": 3e-5, "solid.material": mixed}
    got = {}
    for backend in ("skfem", "dolfinx"):
        sim = Simulation.from_scene("valve2d", {**over, "backend": backend})
        sim.run()
        got[backend] = sim.solid.positions() - sim.solid.X
    scale = np.abs(got["skfem"]).max()
    assert scale > 0
    assert np.abs(got["dolfinx"] - got["skfem"]).max() <= 1e-10 * scale


def test_time_step_auto_is_the_same_on_both_back_ends():
    """``time.dt = "auto"`` comes from the same estimates on dolfinx as on scikit-fem, and the
    fluid steps at it (its momentum operator rebuilt there)."""
    over = {"fluid.cells": [64, 16], "time.dt": "auto", "time.end": 2e-3}
    sims = {b: Simulation.from_scene("valve2d", {**over, "backend": b}) for b in ("skfem", "dolfinx")}
    assert sims["dolfinx"].fluid.dt == sims["skfem"].fluid.dt == pytest.approx(2.6e-4)
    u = {}
    for b, sim in sims.items():
        sim.run()
        u[b] = sim.fluid.spaces.to_lattice(sim.fluid.u)
    assert np.abs(u["dolfinx"] - u["skfem"]).max() <= 1e-10 * np.abs(u["skfem"]).max()


def test_the_mass_adjoint_pair_is_the_same_on_both_back_ends():
    over = {"fluid.cells": [64, 16], "time.dt": 1e-4, "time.end": 3e-4, "coupling.load": "mass_adjoint"}
    out = {}
    for b in ("skfem", "dolfinx"):
        sim = Simulation.from_scene("valve2d", {**over, "backend": b})
        sim.run()
        out[b] = (sim.fluid.spaces.to_lattice(sim.fluid.u), np.array(sim.fsi.X))
    (u0, X0), (u1, X1) = out["skfem"], out["dolfinx"]
    assert np.abs(u1 - u0).max() <= 1e-10 * np.abs(u0).max() and np.abs(X1 - X0).max() <= 1e-12
