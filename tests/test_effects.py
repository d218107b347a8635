"""A scene simulates only the effects it calls for: what it does not ask for is never built or
evaluated. Each test makes the operator of a left-out effect fail loudly when touched and runs
the scene; the same scene with the effect listed does touch it (so each test can fail)."""

from __future__ import annotations

import pytest

import afsi
from afsi.backends.skfem import BoxFluidSpaces
from afsi.scene import SceneError

VALVE = {"fluid.cells": [32, 8], "time.dt": 1e-4, "time.end": 3e-4, "solid.mesh.cells_along": 8}
ALL_VALVE = ["fluid", "viscosity", "convection", "solid", "elasticity", "tethers"]


class Touched(Exception):
    pass


def _boom(*args, **kwargs):
    raise Touched


def test_convection_left_out_is_never_evaluated(monkeypatch):
    monkeypatch.setattr(BoxFluidSpaces, "convection", _boom)
    sim = afsi.Simulation.from_scene("lid_driven_cavity", {"fluid.cells": [8, 8], "time.end": 0.05, "effects": ["fluid", "viscosity"]})
    sim.run()
    assert "not built (effect not listed): convection" in sim.plan()[-1]
    with pytest.raises(Touched):
        afsi.Simulation.from_scene("lid_driven_cavity", {"fluid.cells": [8, 8], "time.end": 0.05}).run()


def test_viscosity_left_out_is_not_in_the_momentum_operator(monkeypatch):
    # The viscous term lives inside the implicit momentum solve (alpha M + mu K): record the mu
    # each velocity solver is built with.
    import afsi.backends.skfem as skfem_backend

    betas = []
    real = skfem_backend._Helmholtz.__init__

    def spy(self, spaces, space, alpha, beta, *a, **kw):
        if space == "velocity":
            betas.append(beta)
        real(self, spaces, space, alpha, beta, *a, **kw)

    monkeypatch.setattr(skfem_backend._Helmholtz, "__init__", spy)
    sim = afsi.Simulation.from_scene("lid_driven_cavity", {"fluid.cells": [8, 8], "time.end": 0.05, "effects": ["fluid", "convection"]})
    sim.run()
    assert sim.fluid.mu == 0.0 and betas and all(b == 0.0 for b in betas)
    assert "viscosity" in sim.plan()[-1]
    betas.clear()
    afsi.Simulation.from_scene("lid_driven_cavity", {"fluid.cells": [8, 8], "time.end": 0.05})
    assert 0.01 in betas


def test_solid_only_scene_builds_no_fluid(monkeypatch):
    monkeypatch.setattr(BoxFluidSpaces, "__init__", _boom)
    sim = afsi.Simulation.from_scene("land_beam", {"solid.mesh.cells": [4, 1, 1], "time.dt": 0.5})
    assert sim.fluid is None and sim.fsi is None
    sim.run()


def test_fluid_only_scene_builds_no_solid(monkeypatch):
    import afsi.solid

    monkeypatch.setattr(afsi.solid.Solid, "__init__", _boom)
    sim = afsi.Simulation.from_scene("valve2d", {**VALVE, "effects": ["fluid", "viscosity", "convection"]})
    assert sim.solid is None and sim.fsi is None
    sim.run()
    assert "solid.tethers" in sim.plan()[-1]
    with pytest.raises(Touched):
        afsi.Simulation.from_scene("valve2d", VALVE)


def test_tethers_and_pressure_left_out_are_not_built(monkeypatch):
    import afsi.solid

    calls = []
    real = afsi.solid.Solid.__init__

    def spy(self, *a, **kw):
        calls.append((kw.get("tethers"), kw.get("pressures")))
        real(self, *a, **kw)

    monkeypatch.setattr(afsi.solid.Solid, "__init__", spy)
    sim = afsi.Simulation.from_scene("valve2d", {**VALVE, "effects": [e for e in ALL_VALVE if e != "tethers"]})
    assert calls[-1] == (None, None) and sim.solid.assembler._tether is None
    sim = afsi.Simulation.from_scene("valve2d", VALVE)
    assert calls[-1][0] == {"lower_tether": 1e8, "upper_tether": 1e8} and sim.solid.assembler._tether is not None
    sim = afsi.Simulation.from_scene("land_beam", {"solid.mesh.cells": [4, 1, 1], "effects": ["solid", "elasticity", "fibres"]})
    assert sim.solid.assembler._pressure_parts == {}


def test_body_force_left_out_is_not_even_parsed():
    bad = {"fluid.cells": [8, 8], "time.end": 0.02, "fluid.body_force": ["0", "nonsense_name"]}
    afsi.Simulation.from_scene("lid_driven_cavity", bad).run()  # effect not listed: never compiled
    with pytest.raises(SceneError, match="fluid.body_force: cannot evaluate velocity expression 'nonsense_name'"):
        afsi.Simulation.from_scene("lid_driven_cavity", {**bad, "effects": ["fluid", "viscosity", "convection", "body_force"]})


def test_body_force_effect_drives_the_flow():
    # A uniform force density in a closed box is balanced by pressure (hydrostatics): with the
    # incremental scheme the velocity decays to ~0 and the pressure gradient equals the force.
    sim = afsi.Simulation.from_scene(
        "lid_driven_cavity",
        {
            "fluid.cells": [8, 8],
            "time.end": 0.5,
            "fluid.boundary.y+": "noslip",
            "fluid.scheme": "ipcs",
            "effects": ["fluid", "viscosity", "body_force"],
            "fluid.body_force": ["0", "-2.0"],
        },
    )
    sim.run()
    assert abs(sim.fluid.u).max() < 1e-4  # vs dt |f| / rho = 0.02 of one unbalanced step
    pts = sim.fluid.spaces.pressure_points
    import numpy as np

    slope = np.polyfit(pts[1], sim.fluid.p, 1)[0]
    assert slope == pytest.approx(-2.0, rel=1e-4)


def test_fibres_effect_is_required_by_a_fibre_material_and_only_then():
    with pytest.raises(SceneError, match="needs fibre direction\\(s\\) f: add the 'fibres' effect"):
        afsi.Simulation.from_scene("land_beam", {"solid.mesh.cells": [4, 1, 1], "effects": ["solid", "elasticity", "pressure"]})
    with pytest.raises(SceneError, match="'fibres' is listed but the material neo_hookean uses no fibre directions"):
        afsi.Simulation.from_scene("valve2d", {**VALVE, "effects": ALL_VALVE + ["fibres"], "solid.fibres": {"f": [1.0, 0.0]}})
    with pytest.raises(SceneError, match="'tethers' is listed but solid.tethers is missing"):
        afsi.Simulation.from_scene("valve2d", {**VALVE, "solid.tethers": {}})
