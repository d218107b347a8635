"""Held and driven bodies held exactly: the force on their surface nodes (markers) solved each step
so that the fluid carries them to their targets (:class:`afsi.bodies.Constraint`,
:class:`afsi.integrators.ImplicitNodes`)."""

from __future__ import annotations

import numpy as np
import pytest
from afsi_testlib import cube_in_channel, whole_and_resumed

import afsi
from afsi.bodies import Constraint
from afsi.errors import SceneError
from afsi.integrators import ImplicitNodes

# A disc held in a uniform stream: the inflow and both walls move at the stream's speed, so the
# disc is the only obstacle.
UNIFORM = """
description = "a disc held in a uniform stream"
effects = ["fluid", "viscosity", "convection", "solid", "held"]
[fluid]
lower = [0.0, 0.0]
upper = [2.0, 1.0]
cells = [32, 16]
density = 1.0
viscosity = 0.01
boundary = {"x-" = {velocity = ["1", "0"]}, "x+" = "traction", "y-" = {velocity = ["1", "0"]}, "y+" = {velocity = ["1", "0"]}}
[solid]
mesh = {kind = "disc", center = [0.6, 0.5], radius = 0.15, refinements = 3, element = "P2"}
held = {method = "constraint", tolerance = 1e-3}
forces = {about = [0.6, 0.5]}
[coupling]
kernel = "ib3"
load = "adjoint"
[time]
dt = 0.01
end = 4.0
[output]
frames = 0
probe_every = 1
"""


def _scene(tmp_path, text: str) -> str:
    p = tmp_path / "scene.toml"
    p.write_text(text)
    return str(p)


def _deviations(sim) -> np.ndarray:
    f = sim.forces
    column = f.columns.index("solid_deviation")
    return np.array([row[column] for row in f.rows])


def test_a_held_disc_in_a_uniform_stream_stays_within_the_tolerance_for_the_whole_run(tmp_path):
    sim = afsi.Simulation.from_scene(_scene(tmp_path, UNIFORM))
    summary = sim.run()
    assert sim.step_count == 400  # 4 s: 13 times the time the stream takes to pass the disc
    h = min(sim.fluid.spaces.velocity_grid.spacing)
    dev = _deviations(sim)
    # every step leaves each marker at most tolerance * h from its place: the constraint's residual
    # bound, after every one of the 400 steps (no drift: a step's error is not carried on)
    assert dev.size == 400 and dev.max() <= 1e-3 * h * (1 + 1e-9)
    assert dev.max() < 1e-3 * 0.3  # the goal: below 1e-3 of the diameter
    # and not growing: the last 100 steps' largest no more than twice that of steps 100 to 200
    # (measured: 9.2e-7 in the start-up, then 2.9e-7, 2.4e-7, 2.7e-7)
    assert dev[300:].max() <= 2.0 * dev[100:200].max()
    # the pinned nodes (the disc's inside) are exactly where they were
    rows = sim.fsi.held
    assert np.array_equal(sim.fsi.X[rows.pinned], sim.solid.X[rows.pinned])
    # the stream pushes the disc downstream, and a held disc in a symmetric stream has ~no lift
    f = summary["forces"]["solid"]
    assert f["fx"]["last"] > 0 and abs(f["fy"]["last"]) < 0.05 * f["fx"]["last"]
    assert sim.fsi.implicit.iterations > 0 and sim.fsi.implicit.largest < sim.fsi.implicit.max_iterations


def test_the_penalty_hold_of_the_same_disc_drifts_further(tmp_path):
    # the same run held by the penalty the scenes used before (a spring): its surface nodes drift
    # far more than the constraint's tolerance, which is what the exact hold removes
    text = UNIFORM.replace('held = {method = "constraint", tolerance = 1e-3}', "held = {kappa = 1e4}").replace("end = 4.0", "end = 1.0")
    sim = afsi.Simulation.from_scene(_scene(tmp_path, text))
    sim.run()
    assert _deviations(sim).max() > 100 * 1e-3 * min(sim.fluid.spaces.velocity_grid.spacing)


@pytest.mark.parametrize("integrator", ["euler", "midpoint", "semi_implicit"])
def test_every_integrator_holds_the_disc_to_the_tolerance(tmp_path, integrator):
    text = UNIFORM.replace("end = 4.0", "end = 0.5").replace('load = "adjoint"', f'load = "adjoint"\nintegrator = "{integrator}"')
    sim = afsi.Simulation.from_scene(_scene(tmp_path, text))
    summary = sim.run()
    h = min(sim.fluid.spaces.velocity_grid.spacing)
    assert _deviations(sim).max() <= 1e-3 * h * (1 + 1e-9)
    assert summary["forces"]["solid"]["fx"]["last"] > 0


def test_a_ramped_stream_s_forces_are_guessed_ahead_for_fewer_fluid_responses_and_the_same_hold(tmp_path, monkeypatch):
    # the inflow speeds up linearly: each step's first guess, the forces extrapolated in time,
    # leaves less to correct than the last step's forces (measured 202 fluid responses in 100
    # steps against 431), and the hold and the force are the same to the tolerance (1.6e-4);
    # preconditioned by the local mobility (with the exact one every step takes one response)
    text = UNIFORM.replace("end = 4.0", "end = 1.0").replace('velocity = ["1", "0"]', 'velocity = ["t", "0"]')
    monkeypatch.setattr(ImplicitNodes, "exact_unknowns", 0)
    runs = {}
    for ahead in (True, False):
        monkeypatch.setattr(ImplicitNodes, "extrapolate", ahead)
        sim = afsi.Simulation.from_scene(_scene(tmp_path, text))
        sim.run()
        assert _deviations(sim).max() <= 1e-3 * min(sim.fluid.spaces.velocity_grid.spacing) * (1 + 1e-9)
        fx = np.array([row[sim.forces.columns.index("solid_fx")] for row in sim.forces.rows])
        runs[ahead] = (sim.fsi.implicit.iterations, fx)
    assert runs[True][0] < 0.7 * runs[False][0]
    assert np.abs(runs[True][1] - runs[False][1]).max() <= 1e-3 * np.abs(runs[False][1]).max()


DRIVEN = """
description = "a disc driven to and fro in a closed box of fluid at rest"
effects = ["fluid", "viscosity", "convection", "solid", "driven"]
[fluid]
lower = [0.0, 0.0]
upper = [1.0, 1.0]
cells = [16, 16]
density = 1.0
viscosity = 0.01
boundary = {"x-" = "noslip", "x+" = "noslip", "y-" = "noslip", "y+" = "noslip"}
[solid]
mesh = {kind = "disc", center = [0.5, 0.5], radius = 0.12, refinements = 3, element = "P2"}
driven = {method = "constraint", position = ["x + 0.1 * sin(2 * pi * t)", "y + 0.05 * (1 - cos(2 * pi * t))"]}
forces = {about = [0.5, 0.5]}
[coupling]
kernel = "ib3"
load = "adjoint"
[time]
dt = 0.005
end = 1.0
[output]
frames = 0
probe_every = 1
"""


def test_a_driven_disc_follows_its_path_to_the_tolerance(tmp_path):
    sim = afsi.Simulation.from_scene(_scene(tmp_path, DRIVEN))
    sim.run()
    h = min(sim.fluid.spaces.velocity_grid.spacing)
    assert sim.step_count == 200
    assert _deviations(sim).max() <= 1e-3 * h * (1 + 1e-9)
    # after one period the disc is back where it started, each node to the tolerance
    assert np.abs(sim.fsi.X - sim.solid.X).max() <= 1e-3 * h * (1 + 1e-9)
    # at a quarter period it was 0.1 along x and 0.05 up: the record of its centre's force
    # changes sign with the motion (the fluid resists it)
    fx = np.array([row[sim.forces.columns.index("solid_fx")] for row in sim.forces.rows])
    assert fx[:40].mean() < 0 < fx[60:90].mean()


def test_a_driven_disc_is_where_its_motion_says_at_a_quarter_period(tmp_path):
    sim = afsi.Simulation.from_scene(_scene(tmp_path, DRIVEN.replace("end = 1.0", "end = 0.25")))
    sim.run()
    moved = sim.fsi.X.mean(axis=0) - sim.solid.X.mean(axis=0)
    assert moved == pytest.approx([0.1, 0.05], abs=1e-3 * min(sim.fluid.spaces.velocity_grid.spacing))


def test_the_markers_are_the_surface_nodes_thinned_to_the_spacing_and_the_rest_are_pinned():
    sim = afsi.Simulation.from_scene("cylinder_2d1", {"fluid.cells": [110, 20], "solid.mesh.refinements": 4, "solid.held": {"method": "constraint"}})
    rows = sim.fsi.held
    X = sim.solid.X
    h = min(sim.fluid.spaces.velocity_grid.spacing)
    on_circle = np.abs(np.linalg.norm(X[rows.rows] - [0.2, 0.2], axis=1) - 0.05) < 1e-12
    assert on_circle.all()
    gaps = np.linalg.norm(X[rows.rows][:, None] - X[rows.rows][None], axis=2) + np.eye(rows.rows.size)
    assert gaps.min() >= 0.9 * h  # no two markers nearer than the spacing
    assert gaps.min(axis=1).max() < 1.2 * h  # and none farther from the next (walked along the circle)
    assert np.intersect1d(rows.rows, rows.pinned).size == 0
    assert rows.rows.size + rows.pinned.size == X.shape[0]


def test_volume_markers_are_the_surface_ones_then_the_inside_thinned_to_the_spacing():
    held = {"method": "constraint", "markers": "volume"}
    sim = afsi.Simulation.from_scene("cylinder_2d1", {"fluid.cells": [110, 20], "solid.mesh.refinements": 4, "solid.held": held})
    rows = sim.fsi.held
    X = sim.solid.X
    h = min(sim.fluid.spaces.velocity_grid.spacing)
    r = np.linalg.norm(X[rows.rows] - [0.2, 0.2], axis=1)
    ring = np.abs(r - 0.05) < 1e-12
    on_surface = {"fluid.cells": [110, 20], "solid.mesh.refinements": 4, "solid.held": {"method": "constraint"}}
    surface = afsi.Simulation.from_scene("cylinder_2d1", on_surface)
    assert np.array_equal(rows.rows[: ring.sum()], surface.fsi.held.rows)  # the surface's markers first, the same ones
    assert ring[: ring.sum()].all() and (r[ring.sum() :] < 0.05 - 0.9 * h + 1e-12).all()
    gaps = np.linalg.norm(X[rows.rows][:, None] - X[rows.rows][None], axis=2) + np.eye(rows.rows.size)
    assert gaps.min() >= 0.9 * h
    # every node of the disc has a marker within 1.3 spacings: the inside is covered
    assert np.linalg.norm(X[:, None] - X[rows.rows][None], axis=2).min(axis=1).max() < 1.3 * h
    assert rows.rows.size + rows.pinned.size == X.shape[0] and np.intersect1d(rows.rows, rows.pinned).size == 0
    with pytest.raises(SceneError, match=r"solid\.held\.markers must be one of 'surface', 'volume'"):
        afsi.Simulation.from_scene("cylinder_2d1", {"solid.held.markers": "ring"})


def test_a_retracted_surface_moves_the_markers_inward_by_that_fraction_of_the_spacing():
    held = {"method": "constraint", "retract": 0.4, "markers": "volume"}
    sim = afsi.Simulation.from_scene("cylinder_2d1", {"fluid.cells": [110, 20], "solid.held": held})
    rows = sim.fsi.held
    h = min(sim.fluid.spaces.velocity_grid.spacing)
    r = np.linalg.norm(sim.fsi.X[rows.rows] - [0.2, 0.2], axis=1)
    outer = r > 0.05 - 0.9 * h  # the surface's markers (the inside's lie a marker spacing further in)
    assert r[outer] == pytest.approx(0.05 - 0.4 * h, rel=1e-12)
    unmoved = afsi.Simulation.from_scene("cylinder_2d1", {"fluid.cells": [110, 20], "solid.held": {**held, "retract": 0.0}})
    inner = rows.rows[~outer]
    assert inner.size > 0 and np.array_equal(sim.fsi.X[inner], unmoved.fsi.X[inner])  # the inside's markers stay where they were
    with pytest.raises(SceneError, match=r"retract must be a number >= 0"):
        afsi.Simulation.from_scene("cylinder_2d1", {"solid.held.retract": -1})


@pytest.mark.parametrize(
    ("held", "message"),
    [
        ({"method": "spring"}, r"solid\.held\.method: unknown method 'spring'; valid: constraint, penalty"),
        ({"method": "constraint", "kappa": 1e5}, r"unknown key\(s\) kappa for method 'constraint'.*kappa is the other method's"),
        ({"method": "penalty", "kappa": 1e5, "tolerance": 1e-3}, r"unknown key\(s\) tolerance for method 'penalty'"),
        ({"method": "constraint", "tolerance": 0}, r"solid\.held\.tolerance must be a positive number"),
    ],
)
def test_bad_holds_get_one_clear_error(tmp_path, held, message):
    text = UNIFORM.replace('held = {method = "constraint", tolerance = 1e-3}', "held = " + _toml(held))
    with pytest.raises(SceneError, match=message):
        afsi.Simulation.from_scene(_scene(tmp_path, text))


def _toml(d: dict) -> str:
    return "{" + ", ".join(f"{k} = {v!r}".replace("'", '"') for k, v in d.items()) + "}"


@pytest.mark.parametrize("half", ["0.05", "0.1", "0.15"])
def test_a_resumed_run_with_a_held_body_equals_the_uninterrupted_one(tmp_path, half):
    # the markers' exact mobility is formed at the start of step 11 (measured: the first ten
    # spent 67 fluid responses, its columns are 64): resumed before, at and after it
    text = UNIFORM.replace("end = 4.0", "end = 0.2")
    whole, resumed = whole_and_resumed(tmp_path, text, "0.2", half)
    assert whole.fsi.implicit.uses_exact() and resumed.fsi.implicit.uses_exact()
    assert np.array_equal(resumed.fluid.u, whole.fluid.u)
    assert np.array_equal(resumed.fsi.X, whole.fsi.X)


def test_a_held_body_s_exact_mobility_is_formed_once_and_a_step_then_takes_one_response_or_none(tmp_path, monkeypatch):
    # the held markers' mobility is the same at every step: once the steps have spent as many
    # fluid responses as it has columns, it is formed and preconditions the solve (measured on
    # this disc: at step 11, 6.7 responses a step before it and 0.59 after)
    text = UNIFORM.replace("end = 4.0", "end = 2.0")
    runs = {}
    for exact in (True, False):
        if not exact:
            monkeypatch.setattr(ImplicitNodes, "exact_unknowns", 0)
        sim = afsi.Simulation.from_scene(_scene(tmp_path, text))
        imp = sim.fsi.implicit
        record: list = []
        summary = sim.run(progress=lambda s, imp=imp, record=record: record.append((imp.iterations, imp.formed)))
        assert _deviations(sim).max() <= 1e-3 * min(sim.fluid.spaces.velocity_grid.spacing) * (1 + 1e-9)
        fx = np.array([row[sim.forces.columns.index("solid_fx")] for row in sim.forces.rows])
        runs[exact] = (sim, np.diff([0] + [r[0] for r in record]), np.array([r[1] for r in record]), fx, summary)
    sim, responses, formed, fx, summary = runs[True]
    imp = sim.fsi.implicit
    columns = imp.rows.size * sim.fluid.spaces.dim
    assert formed[-1] == columns and imp.uses_exact()  # formed once
    first = int(np.argmax(formed > 0))  # the step that formed it
    assert responses[:first].sum() >= columns > responses[: first - 1].sum()  # when it had paid for itself
    assert responses[first:].max() <= 1 and responses[first:].mean() < 0.8
    expected = {"steps": 200, "fluid_responses": int(responses.sum()), "largest": int(responses.max()), "forming_exact_mobility": columns}
    assert summary["implicit_forces"] == expected
    # the local mobility alone makes more responses a step over the same steps, and the forces
    # agree with it to the solve's tolerance
    _, local, never, local_fx, _ = runs[False]
    assert never[-1] == 0 and local[first:].mean() > 1.5 * responses[first:].mean()
    assert np.abs(fx - local_fx).max() <= 1e-3 * np.abs(local_fx).max()
    # and it is the mobility: it takes the velocity that forces on the markers make back to them
    points = sim.fsi.held.target(sim.fluid.t)
    ib = imp._coupling(sim.fsi)
    solve = imp._exact_solve(sim.fsi, ib, points, sim.fsi.X[imp.rows], 1.0)
    z = np.random.default_rng(1).standard_normal(points.shape)
    du, _ = sim.fluid.response(ib.solid_to_fluid(z, points))
    # (to single precision: the preconditioner is kept so; measured 8.1e-7)
    assert np.abs(solve(ib.fluid_to_solid(du, points)) - z).max() <= 1e-5 * np.abs(z).max()


def test_the_explicit_steps_couple_the_nodes_that_are_not_pinned_alone():
    # a held part's inside is set on its targets after each step and spreads no force: the
    # explicit integrators' coupling leaves it out, and gives what the whole coupling gives
    from afsi.fsi import NodeRows

    sim = afsi.Simulation.from_scene("cylinder_2d2", {"fluid.cells": [55, 10], "solid.mesh.refinements": 2})
    fsi, pinned = sim.fsi, sim.fsi.held.pinned
    coupled = fsi.coupled
    assert isinstance(coupled, NodeRows) and pinned.size > 0
    assert np.intersect1d(coupled.rows, pinned).size == 0 and coupled.rows.size + pinned.size == fsi.X.shape[0]
    rng = np.random.default_rng(3)
    F = rng.standard_normal(fsi.X.shape)
    F[pinned] = 0.0
    whole = fsi.ib.solid_to_fluid(F, fsi.X)
    assert np.abs(coupled.solid_to_fluid(F, fsi.X) - whole).max() <= 1e-13 * np.abs(whole).max()
    u = rng.standard_normal(sim.fluid.u.shape)
    U, every = coupled.fluid_to_solid(u, fsi.X), fsi.ib.fluid_to_solid(u, fsi.X)
    assert np.array_equal(U[coupled.rows], every[coupled.rows]) and not U[pinned].any()


def test_a_driven_body_s_mobility_is_not_formed(tmp_path):
    # its markers' targets move each step, and with them the mobility
    sim = afsi.Simulation.from_scene(_scene(tmp_path, DRIVEN.replace("end = 1.0", "end = 0.5")))
    sim.run()
    assert sim.fsi.implicit.formed == 0 and not sim.fsi.implicit.uses_exact()


def test_the_constraint_needs_a_positive_tolerance():
    from afsi import meshes

    m = meshes.disc(radius=0.1, refinements=1)
    with pytest.raises(ValueError, match="tolerance must be a positive number"):
        Constraint(m, tolerance=0.0)


# -- Turek and Hron's flag behind a held cylinder ---------------------------------------------

COARSE = {"fluid.cells": [125, 20], "solids.cylinder.mesh.refinements": 3, "solids.flag.mesh.cells": [35, 2], "time.end": 0.01, "output.frames": 0}


@pytest.mark.parametrize("name", ["turek_hron_fsi1", "turek_hron_fsi2"])
def test_the_turek_hron_scenes_hold_the_cylinder_and_the_flag_s_root_and_report_the_force_on_both(name):
    sim = afsi.Simulation.from_scene(name, {**COARSE, "solids.flag.mesh.subdomains": {"root": "x < 0.259"}})
    summary = sim.run()
    assert sim.step_count == round(0.01 / sim.fluid.dt)
    f = summary["forces"]
    F, X = sim.fsi.spread
    both = np.r_[np.arange(sim.solid.n_nodes)[sim.solid.slice("cylinder")], np.arange(sim.solid.n_nodes)[sim.solid.slice("flag")]]
    assert f["cylinder"]["fx"]["last"] == pytest.approx(-F[both, 0].sum(), rel=1e-12)  # with the flag
    flag = sim.solid.slice("flag")
    assert f["flag"]["fx"]["last"] == pytest.approx(-F[flag, 0].sum(), rel=1e-12)
    h = min(sim.fluid.spaces.velocity_grid.spacing)
    assert f["cylinder"]["deviation"]["max"] <= 1e-3 * h * (1 + 1e-9)
    assert f["flag"]["deviation"]["max"] <= 1e-3 * h * (1 + 1e-9)  # the root's markers
    rows = sim.fsi.held
    root = np.intersect1d(rows.pinned, np.arange(sim.solid.n_nodes)[flag])
    assert root.size and np.array_equal(sim.fsi.X[root], sim.solid.X[root])  # pinned where it was
    assert np.all(F[rows.pinned] == 0.0)  # the support takes the root's reaction, not the fluid
    if name == "turek_hron_fsi2":  # the flag's free nodes carry its excess inertia (on the springs' copies), the held ones none
        free = np.setdiff1d(np.arange(sim.solid.n_nodes)[flag], np.r_[rows.rows, rows.pinned])
        assert np.array_equal(sim.fsi.penalty.nodes, free) and not sim.fsi.implicit.massive.size
        implicit = afsi.Simulation.from_scene(name, {**COARSE, "solids.flag.mesh.subdomains": {"root": "x < 0.259"}, "coupling.inertia": "implicit"})
        assert np.array_equal(implicit.fsi.implicit.massive, free)


def test_a_held_root_may_lie_inside_the_held_cylinder_but_a_free_part_may_not():
    # turek_hron_fsi1's flag starts one column inside the cylinder, that column held with it
    sim = afsi.Simulation.from_scene("turek_hron_fsi1", {"time.end": 0.01, "output.frames": 0})
    flag = sim.solid.by_name["flag"].body
    assert flag.X[:, 0].min() < 0.2 + np.sqrt(0.05**2 - 0.01**2)  # inside the cylinder's surface
    with pytest.raises(SceneError, match="the bodies cylinder and flag overlap"):  # a free element inside
        afsi.Simulation.from_scene("turek_hron_fsi1", {"solids.flag.mesh.subdomains.root": "x < 0.244"})
    with pytest.raises(SceneError, match="the bodies cylinder and flag overlap"):  # held by a penalty: it may slip
        afsi.Simulation.from_scene("turek_hron_fsi1", {"solids.flag.held": {"kappa": 1e8, "subdomains": ["root"]}})


def test_a_force_with_other_bodies_names_them(tmp_path):
    for bad, message in (
        (["tail"], r"solids\.cylinder\.forces\.with: tail is not another body of the scene \(flag\)"),
        (["cylinder"], r"cylinder is not another body"),
        ("flag", r"must be a list of other bodies' names"),
    ):
        with pytest.raises(SceneError, match=message):
            afsi.Simulation.from_scene("turek_hron_fsi1", {**COARSE, "solids.cylinder.forces.with": bad})


def test_a_cube_held_exactly_in_a_3d_channel_stays_and_reports_its_drag(tmp_path):
    text = cube_in_channel(
        "a cube held exactly in a 3D channel",
        """
held = {method = "constraint"}
forces = {about = [0.55, 0.5, 0.5]}
[coupling]
kernel = "ib3"
load = "adjoint"
[time]
dt = 0.02
end = 0.4
[output]
frames = 0
probe_every = 1
""",
    )
    sim = afsi.Simulation.from_scene(_scene(tmp_path, text))
    summary = sim.run()
    h = min(sim.fluid.spaces.velocity_grid.spacing)
    assert sim.fsi.held.rows.size > 0 and _deviations(sim).max() <= 1e-3 * h * (1 + 1e-9)
    f = summary["forces"]["solid"]
    assert f["fx"]["last"] > 0 and abs(f["fy"]["last"]) < 0.1 * f["fx"]["last"]


def test_volume_markers_hold_the_fluid_inside_and_bring_the_drag_at_re_50_to_the_body_fitted_one():
    # cylinder_2d2's channel at Re 50 (mean inflow 0.5), steady; 220 x 41 cells, to t = 2
    from afsi.references import cylinder

    reference = cylinder.steady(50.0, near=0.004, far=0.03)["drag_coefficient"]  # 3.692 (3.694 on finer meshes)
    flow = {
        "fluid.boundary.x-": {"velocity": ["4 * 0.75 * y * (0.41 - y) / 0.41**2", "0"]},
        "solid.forces.coefficients": {"density": 1.0, "speed": 0.5, "length": 0.1},
        "fluid.scheme": "ipcs",  # no splitting error in the steady state
        "time.dt": 1e-3,
        "time.end": 2.0,
    }
    drag, inside = {}, {}
    for markers in ("surface", "volume"):
        sim = afsi.Simulation.from_scene("cylinder_2d2", {**flow, "solid.held.markers": markers})
        summary = sim.run()
        drag[markers] = summary["forces"]["solid"]["drag_coefficient"]["last"]
        x = sim.fluid.spaces.velocity_points
        core = np.hypot(x[0] - 0.2, x[1] - 0.2) < 0.03
        inside[markers] = float(np.hypot(*sim.fluid.u[:, core]).max()) / 0.5
    assert inside["surface"] > 0.25 and inside["volume"] < 0.15  # the fluid inside a ring of markers moves (measured 0.39 and 0.097)
    assert drag["surface"] > 1.025 * reference  # measured 3.813 against 3.692: +3.3%
    assert drag["volume"] == pytest.approx(reference, rel=0.01)  # 3.677: -0.40%
