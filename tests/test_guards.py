"""The guards of a run: the time-step estimate before it, and what stops it during it."""

from __future__ import annotations

import re

import numpy as np
import pytest

import afsi
from afsi.cli import main
from afsi.errors import SceneError, SimulationError
from afsi.run import guards


def test_elastic_wave_speed_is_the_p_wave_speed_of_neo_hookean():
    # At rest the neo-Hookean tangent is the linear-elastic one: c_p^2 = (lambda + 2 mu) / rho.
    sim = afsi.Simulation.from_scene("valve2d", {"fluid.cells": [64, 16], "time.dt": 1e-4})
    mu, lmbda = sim.solid.material.params["mu"], sim.solid.material.params["lmbda"]
    assert guards.elastic_wave_speed(sim.solid, 1.0) == pytest.approx(np.sqrt(lmbda + 2 * mu), rel=1e-12)
    assert guards.elastic_wave_speed(sim.solid, 4.0) == pytest.approx(np.sqrt(lmbda + 2 * mu) / 2, rel=1e-12)


def _limits(cells, integrator="euler", dt=1e-4, load="mass"):
    sim = afsi.Simulation.from_scene("valve2d", {"fluid.cells": list(cells), "time.dt": dt, "coupling.integrator": integrator, "coupling.load": load})
    return dict((kind, limit) for kind, limit, _ in guards.estimated_limits(sim))


def test_the_estimate_separates_the_measured_stable_and_unstable_valve_steps():
    # Calibration (forward Euler, measured to t = 1 or beyond): 256 x 64 cells stable at 4e-5,
    # unstable at 4.5e-5; 128 x 32 stable at 1.1e-4, unstable at 1.25e-4.
    def check(dt, cells=(256, 64)):
        return guards.check_time_step(afsi.Simulation.from_scene("valve2d", {"fluid.cells": list(cells), "time.dt": dt}))

    assert check(4e-5) == ([], None)
    warnings, refusal = check(4.5e-5)
    assert refusal is None and len(warnings) == 1 and "suggested time.dt <= 4.1e-05" in warnings[0]
    assert check(1e-4)[1] is not None
    assert 1.1e-4 <= _limits((128, 32))["elastic"] < 1.25e-4


def test_the_elastic_estimate_follows_the_thin_leaflet_law_at_a_third_resolution():
    """h^1.5 on the thin leaflets: refining by 2 divides the limit by about 2.8. Checked at 64 x 16
    cells, not used in the calibration: measured (forward Euler to t = 1) stable at 2.75e-4,
    unstable at 3e-4 (an element inverts at t = 0.39, at peak inflow); the estimate is 3.3e-4,
    10% above the first unstable step."""
    e = {cells: _limits(cells)["elastic"] for cells in ((64, 16), (128, 32), (256, 64))}
    assert e[(64, 16)] / e[(128, 32)] == pytest.approx(2**1.5, rel=0.03)
    assert e[(128, 32)] / e[(256, 64)] == pytest.approx(2**1.5, rel=0.03)
    assert 2.75e-4 <= e[(64, 16)] <= 1.15 * 3e-4


def test_the_adjoint_load_lowers_the_elastic_estimate():
    """The adjoint load's velocity change goes through ``M^-1``: measured on 64 x 16 cells (forward
    Euler to t = 1) stable at 2e-4, unstable at 2.25e-4 (an element inverts at t = 0.13); the
    estimate 0.7 x 3.3e-4 = 2.3e-4 is 3% above the first unstable step, as the mass load's is 10%
    above its own."""
    mass, adjoint = _limits((64, 16)), _limits((64, 16), load="adjoint")
    assert adjoint["elastic"] == pytest.approx(guards.ADJOINT_LOAD * mass["elastic"], rel=1e-12)
    assert adjoint["convective"] == mass["convective"]
    assert 2e-4 <= adjoint["elastic"] <= 1.15 * 2.25e-4
    # the mass-adjoint pair: measured (forward Euler) stable at 2.25e-4 to t = 1, unstable at
    # 2.5e-4 (an element inverts within 9 steps)
    pair = _limits((64, 16), load="mass_adjoint")
    assert pair["elastic"] == adjoint["elastic"] and 2.25e-4 <= pair["elastic"] < 2.5e-4


def test_the_semi_implicit_integrator_has_the_convective_limit_only():
    explicit, implicit = _limits((256, 64)), _limits((256, 64), "semi_implicit")
    assert set(explicit) == {"elastic", "convective"} and set(implicit) == {"convective"}
    assert implicit["convective"] == explicit["convective"]
    w, refusal = guards.check_time_step(afsi.Simulation.from_scene("valve2d", {"time.dt": 2.5e-4, "coupling.integrator": "semi_implicit"}))
    assert (w, refusal) == ([], None)


def test_a_refused_time_step_is_one_line_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "v"
    assert main(["run", "valve2d", "--set", "time.dt=1e-4", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("afsi: error: time.dt = 0.0001 is 2.4x the estimated elastic stability limit")
    assert "suggested time.dt <= 4.1e-05" in err[0] and 'time.stability_check = "warn"' in err[0]
    assert not out.exists()


def test_the_plan_shows_the_estimated_limits(capsys):
    assert main(["run", "valve2d", "--plan"]) == 0
    assert "time step: estimated elastic limit 4.1e-05" in capsys.readouterr().out
    assert main(["run", "valve2d", "--plan", "--set", 'coupling.integrator="semi_implicit"']) == 0
    out = capsys.readouterr().out
    assert "time step: estimated convective limit 0.00185" in out and "elastic limit" not in out


def test_convective_limit_from_the_boundary_data():
    sim = afsi.Simulation.from_scene("lid_driven_cavity", {"fluid.cells": [16, 16], "time.dt": 0.1})
    warnings, refusal = guards.check_time_step(sim)
    # lid speed 1, lattice spacing 1/32: the limit is 0.03125, 0.1 is 3.2x it
    assert refusal is not None and "estimated convective stability limit 0.0312" in refusal
    sim = afsi.Simulation.from_scene("lid_driven_cavity", {"fluid.cells": [16, 16], "time.dt": 0.1, "time.stability_check": "off"})
    assert guards.check_time_step(sim) == ([], None)


CHANNEL = {
    # a disc carried by a uniform inflow towards the open outlet x+
    "fluid.cells": [16, 16],
    "fluid.boundary": {"x-": {"velocity": ["1.0", "0.0"]}, "x+": "traction", "y-": {"velocity": ["1.0", "0.0"]}, "y+": {"velocity": ["1.0", "0.0"]}},
    "solid.mesh.refinements": 2,
    "solid.initial": {"center": [0.5, 0.5], "stretch": [1.0, 1.0]},
    "time.dt": 0.01,
    "time.end": 1.0,
}


def test_a_node_leaving_the_box_stops_the_run_with_its_last_good_state(tmp_path, capsys):
    out = tmp_path / "c"
    args = ["run", "ellipse_relaxation", "--out", str(out)]
    for k, v in CHANNEL.items():
        args += ["--set", f"{k}={_toml(v)}"]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    last = err[-1]
    assert last.startswith("afsi: error: solid: node ") and "is outside the box [0, 1] x [0, 1] at t = " in last
    assert "(step " in last and "The last good state (step" in last
    ck = np.load(out / "checkpoint.npz")
    assert (ck["X"] >= 0).all() and (ck["X"] <= 1).all()  # the saved state is inside the box
    assert np.isfinite(ck["u"]).all()


def _toml(v):
    from afsi.scene import toml_value as _toml_value

    return _toml_value(v)


def test_the_ab3_convective_estimate_separates_the_measured_cylinder_steps():
    # cylinder_2d2 on 110 x 20 cells (AB3 convection, kappa 1e5): 1e-3 runs, 2e-3 diverges at
    # t = 0.17; the estimate 0.34 h / (2 U) with h = 0.01 and the inflow's peak U = 1.5
    def sim(dt):
        over = {"fluid.cells": [110, 20], "solid.mesh.refinements": 3, "solid.held": {"kappa": 1e5}, "time.dt": dt, "time.end": 0.2}
        return afsi.Simulation.from_scene("cylinder_2d2", {**over, "time.stability_check": "warn"})

    limits = {k: v for k, v, _ in guards.estimated_limits(sim(1e-3))}
    assert limits["convective"] == pytest.approx(guards.CFL_AB3 * 0.01 / (2 * 1.5), rel=1e-12)
    assert 1e-3 < limits["convective"] < 2e-3
    sim(1e-3).run()
    with pytest.raises(SimulationError, match="outside the box"):
        sim(2e-3).run()


def test_the_elastic_estimate_is_below_the_measured_limit_of_a_bulky_stiff_disc():
    """The estimate is calibrated on the thin valve leaflets; the bulky stiff disc checks it:
    ellipse_relaxation with mu = lmbda = 1000 (forward Euler, 32 x 32 cells) relaxes at 9e-4 and
    not at 9.5e-4 (tests/stability); the estimate must not be above that and not far below."""
    sim = afsi.Simulation.from_scene("ellipse_relaxation", {"solid.material.mu": 1000.0, "solid.material.lmbda": 1000.0})
    e = {k: v for k, v, _ in guards.estimated_limits(sim)}["elastic"]
    assert 0.75 * 9e-4 <= e <= 9e-4


def test_the_loaded_wave_speed_is_the_spatial_acoustic_tensors():
    """At rest it is the estimate's own wave speed; under a uniform deformation ``x = F0 X`` it is
    the largest ``sqrt(lambda_max(Q(n)) / rho)`` with ``Q_ik = dP_iJ/dF_kL F_jJ F_lL n_j n_l / J``,
    here by central differences of the material's stress over 720 directions."""
    sim = afsi.Simulation.from_scene("valve2d", {"fluid.cells": [64, 16], "time.dt": 1e-4})
    solid, rho = sim.solid, 1.0
    X = solid.X
    assert guards.loaded_wave_speed(solid, np.zeros(X.size), rho, 0.05) == pytest.approx(guards.elastic_wave_speed(solid, rho), rel=1e-9)
    F0 = np.array([[1.3, 0.2], [0.0, 0.85]])
    c = guards.loaded_wave_speed(solid, (X @ F0.T - X).ravel(), rho, 0.05)
    mat, eps = solid.material, 1e-6
    A = np.empty((2, 2, 2, 2))
    for k in range(2):
        for L in range(2):
            dF = np.zeros((2, 2))
            dF[k, L] = eps
            A[:, :, k, L] = (np.asarray(mat.stress((F0 + dF)[None]))[0] - np.asarray(mat.stress((F0 - dF)[None]))[0]) / (2 * eps)
    J = np.linalg.det(F0)
    want = 0.0
    for a in np.linspace(0.0, np.pi, 720, endpoint=False):
        n = np.array([np.cos(a), np.sin(a)])
        Q = np.einsum("iJkL,J,L->ik", A, F0.T @ n, F0.T @ n) / J
        want = max(want, float(np.linalg.eigvalsh(0.5 * (Q + Q.T)).max()))
    assert c == pytest.approx(np.sqrt(want / rho), rel=0.02)
    assert abs(c / guards.elastic_wave_speed(solid, rho) - 1) > 0.02  # (it is not the one at rest)


def test_an_inverted_element_names_the_elastic_limit_at_the_last_good_state():
    """ventricle3d on 16^3 cells at 3e-4, above its at-rest estimate (2.6e-4; measured: 1e-4 runs
    to the end, 1.5e-4 inverts an element at t = 0.087 with the wall loaded, 3e-4 within 12
    steps): the message gives the estimate at the state it stopped at."""
    sim = afsi.Simulation.from_scene("ventricle3d", {"time.dt": 3e-4, "time.end": 0.015, "time.stability_check": "off"})
    with pytest.raises(SimulationError, match="inverted element") as err:
        sim.run()
    m = re.search(r"the estimated elastic limit at the last good state is ([0-9.e+-]+) \(wave speed", str(err.value))
    assert m and float(m.group(1)) < 3e-4


def _auto(scene, over):
    return afsi.Simulation.from_scene(scene, {**over, "time.dt": "auto"})


def test_time_step_auto_follows_the_valve_lattice():
    """``time.dt = "auto"``: 0.8 x the estimate, below the measured stable steps of forward Euler
    (64 x 16: 2.75e-4; 128 x 32: 1.1e-4); on 64 x 16 it runs past the peak inflow, where 3e-4
    inverts an element at t = 0.39."""
    steps = {}
    for cells, stable in (((64, 16), 2.75e-4), ((128, 32), 1.1e-4)):
        sim = _auto("valve2d", {"fluid.cells": list(cells), "time.end": 0.5})
        e = {k: v for k, v, _ in guards.estimated_limits(sim)}["elastic"]
        assert sim.fluid.dt == pytest.approx(guards.AUTO_SAFETY * e, rel=0.05) and sim.fluid.dt <= stable
        assert sim.scene["time"]["dt"] == sim.fluid.dt and sim.auto_step.startswith('time.dt = "auto"')
        steps[cells] = sim
    assert steps[(64, 16)].fluid.dt / steps[(128, 32)].fluid.dt == pytest.approx(2**1.5, rel=0.1)
    summary = steps[(64, 16)].run()
    assert summary["time"] == pytest.approx(0.5, abs=steps[(64, 16)].fluid.dt) and np.isfinite(summary["max_velocity"])


def test_time_step_auto_follows_the_cylinder_lattice():
    """cylinder_2d2 refined to 440 x 82 cells at the scene's dt 5e-4 (1.8x the convective
    estimate) lets a node leave the box before t = 0.3; with ``"auto"`` (2.2e-4, 0.8 x the
    convective estimate) it runs there. On 110 x 20 the convective estimate is four times larger
    and the held body's penalty (kappa 1e7, forward Euler) sets the step."""
    penalty = {"solid.held": {"kappa": 1e7}}
    fine = {"fluid.cells": [440, 82], "time.end": 0.3, **penalty}
    with pytest.raises(SimulationError, match="outside the box"):
        afsi.Simulation.from_scene("cylinder_2d2", {**fine, "time.stability_check": "warn"}).run()
    sim = _auto("cylinder_2d2", fine)
    coarse = _auto("cylinder_2d2", {"fluid.cells": [110, 20], "time.end": 0.3, **penalty})
    assert sim.fluid.dt == pytest.approx(2.2e-4) and "convective" in sim.auto_step
    limits = {k: v for k, v, _ in guards.estimated_limits(coarse)}
    assert limits["penalty"] < limits["convective"] and "penalty" in coarse.auto_step
    assert coarse.fluid.dt == pytest.approx(guards.AUTO_SAFETY * limits["penalty"], rel=0.02)
    assert sim.run()["time"] == pytest.approx(0.3, abs=sim.fluid.dt)


def test_time_step_auto_says_where_no_limit_applies():
    with pytest.raises(SceneError, match="no estimated time-step limit applies"):
        _auto("ventricle3d", {"coupling.integrator": "semi_implicit"})
    with pytest.raises(SceneError, match="this scene has no fluid"):
        _auto("land_beam", {})


def test_the_plan_shows_both_integrators_limits_and_the_auto_step(capsys):
    assert main(["run", "valve2d", "--plan", "--set", "time.dt=auto"]) == 0
    out = capsys.readouterr().out
    assert "time step under coupling.integrator = 'semi_implicit': estimated limits convective 0.00185" in out
    assert 'time.dt = "auto": 3.2e-05, 0.8 x the estimated elastic limit 4.1e-05' in out
    assert "93750 steps of dt 3.2e-05" in out
