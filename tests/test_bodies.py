"""Bodies in flow: held and driven penalties, rigid bodies, several bodies in one scene, the
forces on them, and the cylinder benchmarks' scenes."""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.sparse as sp
from afsi_testlib import cube_in_channel

import afsi
from afsi import materials, meshes
from afsi.bodies import Bodies, Member, Penalty, RigidBody, hydrodynamic_force, part_shares
from afsi.errors import SceneError, SimulationError
from afsi.run import Run, guards
from afsi.run.forces import frequency, strouhal
from afsi.solid import Solid

# -- the penalty -------------------------------------------------------------------------------


def test_the_penalty_weights_are_positive_and_add_up_to_the_area():
    m = meshes.disc([0.0, 0.0], 1.0, refinements=3, element="P2")
    p = Penalty(m, 10.0)
    assert np.all(p.weights > 0)  # the vertices too (the consistent P2 mass has zero row sums there)
    assert p.weights.sum() == pytest.approx(m.volume(), rel=1e-12)
    assert p.measure == pytest.approx(m.volume(), rel=1e-12)


def test_the_penalty_force_pulls_each_node_to_its_target_and_its_tangent_is_exact():
    m = meshes.disc([0.0, 0.0], 1.0, refinements=1, element="P2")
    rng = np.random.default_rng(1)
    p = Penalty(m, 7.0, motion=lambda X, t: np.stack([X[0] + t, X[1] - 2 * t]))
    chi = p.X + 0.01 * rng.normal(size=p.X.shape)
    t = 0.3
    Y = p.target(t)
    assert np.allclose(Y, p.X + [0.3, -0.6])
    F = p.force(chi, t)
    assert np.allclose(F, -7.0 * p.weights[:, None] * (chi - Y))
    # the total is -kappa times the integral of the displacement from the target (uniform here)
    assert p.force(Y + [0.1, 0.2], t).sum(axis=0) == pytest.approx(-7.0 * p.measure * np.array([0.1, 0.2]), rel=1e-12)
    d = 1e-6 * rng.normal(size=chi.shape)
    dF = (p.force(chi + d, t) - p.force(chi, t)).ravel()
    assert np.allclose(-p.tangent() @ d.ravel(), dF, rtol=1e-8, atol=1e-14)
    assert p.deviation(Y, t) == 0.0
    assert p.deviation(Y + [3e-3, 4e-3], t) == pytest.approx(5e-3, rel=1e-12)


def test_a_penalty_on_subdomains_holds_only_their_nodes():
    m = meshes.valve_leaflets(cells_through=2, cells_along=8, element="P2")
    part = "lower"  # one of the two leaflets
    p = Penalty(m, 1.0, elements=m.subdomains[part])
    whole = Penalty(m, 1.0)
    assert 0 < p.nodes.size < whole.nodes.size
    assert p.measure == pytest.approx(m.volume(part), rel=1e-12)
    F = p.force(p.X + 1.0, 0.0)
    others = np.setdiff1d(np.arange(p.X.shape[0]), p.nodes)
    assert np.all(F[others] == 0.0) and np.all(F[p.nodes] < 0.0)


def test_a_penalty_needs_a_positive_stiffness():
    m = meshes.disc([0.0, 0.0], 1.0, refinements=0)
    for kappa in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="kappa must be a positive number"):
            Penalty(m, kappa)


# -- rigid bodies and several bodies -----------------------------------------------------------


def test_a_rigid_body_builds_no_material_and_measures_its_area():
    m = meshes.disc([0.5, 0.5], 0.2, refinements=3, element="P2")
    b = RigidBody(m)
    assert b.material is None
    assert np.all(b.force(b.X) == 0.0) and b.tangent().nnz == 0
    assert b.volume() == pytest.approx(m.volume(), rel=1e-12)
    b.u = ((b.X - 0.5) * [0.5, 0.0]).ravel()  # stretched by 1.5 along x
    assert b.volume() == pytest.approx(1.5 * m.volume(), rel=1e-12)


def test_bodies_concatenate_their_nodes_and_split_forces_displacements_and_tangents():
    disc = meshes.disc([0.3, 0.5], 0.1, refinements=2, element="P2")
    post = meshes.disc([0.7, 0.5], 0.1, refinements=1, element="P2")
    soft = Solid(disc, materials.make("neo_hookean", 2, mu=1.0, lmbda=1.0))
    rigid = RigidBody(post)
    pen = Penalty(post, 50.0)
    bodies = Bodies([Member("soft", soft), Member("post", rigid, pen)])
    assert bodies.n_nodes == soft.n_nodes + rigid.n_nodes
    rng = np.random.default_rng(0)
    u = 1e-3 * rng.normal(size=bodies.n_nodes * 2)
    bodies.u = u
    assert np.array_equal(soft.u, u[: soft.n_nodes * 2]) and np.array_equal(rigid.u, u[soft.n_nodes * 2 :])
    X = bodies.positions()
    F = bodies.force(X, load=0.0)
    assert np.allclose(F[bodies.slice("soft")], soft.force(X[bodies.slice("soft")]))
    assert np.allclose(F[bodies.slice("post")], pen.force(X[bodies.slice("post")], 0.0))
    K = bodies.tangent(u)
    assert K.shape == (2 * bodies.n_nodes,) * 2
    n = 2 * soft.n_nodes
    assert sp.linalg.norm(K[:n, n:]) == 0.0 and sp.linalg.norm(K[n:, :n]) == 0.0
    assert sp.linalg.norm(K[n:, n:] - pen.tangent()) == 0.0
    assert bodies.deviations(X, 0.0) == {"post": pytest.approx(pen.deviation(X[bodies.slice("post")], 0.0))}
    with pytest.raises(ValueError, match="name the body"):
        bodies.position_at([[0.3, 0.5]])
    assert np.allclose(bodies.position_at([[0.3, 0.5]], body="soft"), soft.position_at([[0.3, 0.5]]))


def test_the_hydrodynamic_force_and_moment_are_minus_what_the_body_spreads():
    X = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]])
    F = np.array([[0.0, 2.0], [-1.0, 0.0], [0.0, -2.0]])
    force, moment = hydrodynamic_force(F, X, about=[0.0, 0.0])
    assert np.allclose(force, [1.0, 0.0])
    # r x F about the origin: 1*2 - 0 + (0*0 - 1*(-1)) + (-1*(-2) - 0) = 5; the fluid's is -5
    assert np.allclose(moment, [-5.0])
    X3, F3 = np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]])
    f3, m3 = hydrodynamic_force(F3, X3, about=[0.0, 0.0, 0.0])
    assert np.allclose(f3, [0.0, -1.0, 0.0]) and np.allclose(m3, [0.0, 0.0, -1.0])
    assert hydrodynamic_force(F, X)[1] is None


def test_part_shares_split_each_node_and_add_up_to_one_over_parts_that_cover_the_mesh():
    m = meshes.valve_leaflets(cells_through=2, cells_along=8, element="P2")
    lower, upper = (part_shares(m, m.subdomains[p]) for p in ("lower", "upper"))
    assert np.allclose(lower + upper, 1.0, rtol=0, atol=1e-14)
    assert np.all((lower >= 0) & (lower <= 1)) and 0 < np.count_nonzero(lower) < lower.size
    # a node inside one part has all of its share there
    inner = np.unique(np.asarray(m.scalar_basis().element_dofs)[:, m.subdomains["lower"]])
    assert np.all(lower[inner] > 0)
    assert np.all(lower[np.setdiff1d(np.arange(lower.size), inner)] == 0.0)


def test_the_frequency_of_a_sampled_sine_and_its_strouhal_number():
    t = np.linspace(0.0, 10.0, 4001)
    y = 0.3 + np.sin(2 * np.pi * 3.1 * t + 0.4)
    assert frequency(t, y) == pytest.approx(3.1, rel=1e-3)
    assert strouhal(t, y, length=0.1, speed=1.0) == pytest.approx(0.31, rel=1e-3)
    assert frequency(t, np.exp(-t)) is None  # no oscillation: no frequency


# -- scenes ------------------------------------------------------------------------------------

TWO_BODIES = """
description = "an elastic disc and a held post in the lid-driven cavity"
effects = ["fluid", "viscosity", "convection", "solid", "elasticity", "held"]
[fluid]
lower = [0.0, 0.0]
upper = [1.0, 1.0]
cells = [16, 16]
density = 1.0
viscosity = 0.01
boundary = {"x-" = "noslip", "x+" = "noslip", "y-" = "noslip", "y+" = {velocity = ["1", "0"]}}
[solids.soft]
mesh = {kind = "disc", center = [0.3, 0.6], radius = 0.1, refinements = 2, element = "P2"}
material = {name = "neo_hookean", mu = 0.1, lmbda = 0.0}
[solids.post]
mesh = {kind = "disc", center = [0.7, 0.4], radius = 0.08, refinements = 2, element = "P2"}
held = {kappa = 1e4}
forces = {about = [0.7, 0.4]}
[probes]
soft_centre = {point = [0.3, 0.6], body = "soft"}
[coupling]
load = "adjoint"
[time]
dt = 0.005
end = 0.1
[output]
frames = 2
"""


def _scene(tmp_path, text=TWO_BODIES, name="scene.toml"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def test_a_scene_of_two_bodies_runs_and_reports_the_held_bodys_force(tmp_path):
    path = _scene(tmp_path)
    run = Run.start(path, out=str(tmp_path / "out"), stream=None)
    sim = run.sim
    assert isinstance(sim.solid, Bodies)
    assert isinstance(sim.solid.by_name["post"].body, RigidBody)  # no material: nothing elastic built
    assert isinstance(sim.solid.by_name["soft"].body, Solid)
    plan = "\n".join(run.plan())
    assert "no material (rigid: no elasticity built)" in plan and "body post held: held in place" in plan
    assert "estimated penalty limit" in plan
    summary = run.execute(progress=False)
    out = tmp_path / "out"
    for f in ("solid_soft.xdmf", "solid_post.xdmf", "probes.csv", "probes.png"):
        assert (out / f).exists(), f
    header = (out / "probes.csv").read_text().splitlines()[0].split(",")
    assert header == ["time", "soft_centre_dx", "soft_centre_dy", "post_fx", "post_fy", "post_moment", "post_deviation", "post_rms_deviation"]
    forces = summary["forces"]["post"]
    assert set(forces) == {"fx", "fy", "moment", "deviation", "rms_deviation"}
    assert forces["fx"]["min"] <= forces["fx"]["last"] <= forces["fx"]["max"]
    assert 0 < forces["deviation"]["max"] < 1e-3
    # the force is minus what the post spread in the last step
    F, X = sim.fsi.spread
    rows = sim.solid.slice("post")
    assert forces["fx"]["last"] == pytest.approx(-F[rows, 0].sum(), rel=1e-12)
    written = json.loads((out / "summary.json").read_text())["summary"]["forces"]
    assert written["post"]["fx"]["last"] == pytest.approx(forces["fx"]["last"])
    assert set(summary["bodies"]) == {"soft", "post"}


def test_the_forces_on_a_body_s_parts_add_up_to_its_force_and_mirror_each_other(tmp_path):
    # a disc in the middle of a channel that is symmetric about its centre line: the upper half
    # is lifted as much as the lower half is pushed down, and both halves take half the drag
    halves = {"upper": "y > 0.205", "lower": "y < 0.205"}
    over = {
        "fluid.cells": [44, 8],
        "solid.mesh.refinements": 2,
        "solid.mesh.center": [0.2, 0.205],
        "solid.mesh.subdomains": halves,
        "solid.forces.about": [0.2, 0.205],
        "solid.forces.parts": ["upper", "lower"],
        "time.end": 0.4,
        # the surface's markers mirror each other; the inside's (markers = "volume", the scene's),
        # thinned greedily in node order, do not, and the halves' drag then differs by 1.5e-6
        "solid.held.markers": "surface",
    }
    sim = afsi.Simulation.from_scene("cylinder_2d1", over)
    assert "solid_upper_fx" in sim.probe_columns and "solid_lower_lift_coefficient" in sim.probe_columns
    f = sim.run()["forces"]["solid"]
    up, low = f["parts"]["upper"], f["parts"]["lower"]
    for k in ("fx", "fy", "moment", "drag_coefficient"):
        assert up[k]["last"] + low[k]["last"] == pytest.approx(f[k]["last"], rel=1e-10, abs=1e-14)
    assert up["fy"]["last"] > 0 > low["fy"]["last"]
    assert up["fy"]["last"] == pytest.approx(-low["fy"]["last"], rel=1e-6)
    assert up["fx"]["last"] == pytest.approx(low["fx"]["last"], rel=1e-6)
    assert abs(f["fy"]["last"]) < 1e-6 * f["fx"]["last"]
    with pytest.raises(SceneError, match=r"solid\.forces\.parts: unknown subdomain 'middle'"):
        afsi.Simulation.from_scene("cylinder_2d1", {**over, "solid.forces.parts": ["middle"]})
    with pytest.raises(SceneError, match=r"solid\.forces\.parts must be a list"):
        afsi.Simulation.from_scene("cylinder_2d1", {**over, "solid.forces.parts": "upper"})


def test_a_resumed_run_s_force_summary_covers_the_whole_run(tmp_path):
    from afsi.cli import main

    base = ["--set", "fluid.cells=[44,8]", "--set", "solid.mesh.refinements=2", "--set", "output.checkpoint_every=25"]
    assert main(["run", "cylinder_2d1", *base, "--set", "time.end=0.2", "--out", str(tmp_path / "a")]) == 0
    assert main(["run", "--resume", str(tmp_path / "a"), "--set", "time.end=0.4"]) == 0
    assert main(["run", "cylinder_2d1", *base, "--set", "time.end=0.4", "--out", str(tmp_path / "b")]) == 0
    a, b = (json.loads((tmp_path / d / "summary.json").read_text())["summary"]["forces"]["solid"] for d in ("a", "b"))
    # the impulsive start's drag (the run's largest) is in the resumed run's maximum too
    assert a["drag_coefficient"] == b["drag_coefficient"]
    assert a["fx"]["max"] > 2 * a["fx"]["last"]
    ck = np.load(tmp_path / "a" / "checkpoint.npz")
    assert ck["forces_rows"].shape == (100, 7) and ck["forces_times"][-1] == pytest.approx(0.4)


def test_a_mesh_s_subdomains_by_conditions_on_the_element_centroids():
    sim = afsi.Simulation.from_scene("cylinder_2d1", {"solid.mesh.subdomains": {"front": "x < 0.2", "back": "x >= 0.2"}})
    m = sim.solid.by_name["solid"].body.mesh
    centroids = m.mesh.p[:, m.mesh.t].mean(axis=1)
    assert np.array_equal(m.subdomains["front"], np.flatnonzero(centroids[0] < 0.2))
    assert m.subdomains["front"].size + m.subdomains["back"].size == m.nelements
    for regions, message in (
        ({"a": "x"}, r"solid\.mesh\.subdomains\.a: 'x' is not a condition"),
        ({"a": "q < 1"}, r"solid\.mesh\.subdomains\.a: cannot evaluate condition 'q < 1'"),
        ({"a": "x < 0"}, r"solid\.mesh\.subdomains\.a: no element's centroid meets 'x < 0'"),
        ({"all": "x < 1"}, r"solid\.mesh\.subdomains\.all: the disc mesh already has a subdomain 'all'"),
        ("x < 1", r"solid\.mesh\.subdomains must be a table"),
    ):
        with pytest.raises(SceneError, match=message):
            afsi.Simulation.from_scene("cylinder_2d1", {"solid.mesh.subdomains": regions})


def test_the_example_scene_of_bodies_runs(tmp_path):
    from pathlib import Path

    example = Path(__file__).resolve().parents[1] / "examples" / "bodies_in_cavity.toml"
    sim = afsi.Simulation.from_scene(str(example), {"time.end": 0.02})
    summary = sim.run()
    assert set(summary["forces"]) == {"post", "paddle"}
    assert np.isfinite(summary["forces"]["post"]["drag_coefficient"]["last"])
    assert isinstance(sim.solid.by_name["post"].body, RigidBody)


def test_a_driven_body_follows_its_prescribed_motion(tmp_path):
    text = TWO_BODIES.replace('"held"]', '"driven"]').replace("held = {kappa = 1e4}", 'driven = {kappa = 1e5, position = ["x + 0.5 * t", "y"]}')
    sim = afsi.Simulation.from_scene(_scene(tmp_path, text))
    sim.run()
    post = sim.solid.slice("post")
    # translated by 0.5 t: the centre of the post's nodes is 0.05 along x at t = 0.1, off by less
    # than the nodes' RMS deviation from their targets (the surface nodes slip along the surface)
    moved = sim.fsi.X[post].mean(axis=0) - sim.solid.X[post].mean(axis=0)
    forces = sim.summary()["forces"]["post"]
    assert forces["rms_deviation"]["last"] <= forces["deviation"]["last"] < 0.01
    assert np.linalg.norm(moved - [0.05, 0.0]) <= forces["rms_deviation"]["last"] < 0.1 * 0.05
    # the fluid resists the motion: its force on the post points against it
    assert sim.summary()["forces"]["post"]["fx"]["last"] < 0


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (("held = {kappa = 1e4}", "held = {kappa = 0}"), r"solids\.post\.held\.kappa must be a positive number"),
        (("held = {kappa = 1e4}", "driven = {kappa = 1e4}"), "a body without a material must be held or driven"),
        (("center = [0.7, 0.4], radius = 0.08", "center = [0.35, 0.6], radius = 0.08"), "the bodies soft and post overlap"),
        (
            ("center = [0.7, 0.4], radius = 0.08", "center = [1.5, 0.4], radius = 0.08"),
            r"solids\.post\.mesh: the solid's node .* is outside the fluid box",
        ),
        (('body = "soft"', 'body = "sfot"'), r"probes\.soft_centre\.body: unknown body 'sfot'; the bodies are soft, post"),
        (('soft_centre = {point = [0.3, 0.6], body = "soft"}', "soft_centre = {point = [0.3, 0.6]}"), r"name the body the point is on"),
        (
            ("forces = {about = [0.7, 0.4]}", "forces = {coefficients = {density = 1.0, speed = 1.0, length = 0.0}}"),
            r"coefficients\.length must be a positive number",
        ),
        (
            ("forces = {about = [0.7, 0.4]}", "forces = {published = {drag_coefficient = [1.0, 2.0]}}"),
            r"the coefficients need solids\.post\.forces\.coefficients",
        ),
        (("held = {kappa = 1e4}", 'held = {kappa = 1e4, subdomains = ["core"]}'), r"unknown subdomain\(s\) core"),
        (("[solids.post]", "[solids.post]\nmeshh = {}"), r"unknown scene key solids\.post\.'meshh'; did you mean solids\.post\.'mesh'"),
    ],
)
def test_bad_bodies_get_one_clear_error(tmp_path, change, message):
    text = TWO_BODIES.replace(*change)
    assert text != TWO_BODIES
    with pytest.raises(SceneError, match=message):
        afsi.Simulation.from_scene(_scene(tmp_path, text))


def test_a_driven_body_needs_its_motion(tmp_path):
    text = TWO_BODIES.replace('"held"]', '"driven"]').replace("held = {kappa = 1e4}", "driven = {kappa = 1e4}")
    with pytest.raises(SceneError, match=r"solids\.post\.driven: a driven body needs its motion: solids\.post\.driven\.position"):
        afsi.Simulation.from_scene(_scene(tmp_path, text))


def test_solid_and_solids_together_are_refused(tmp_path):
    text = TWO_BODIES + '\n[solid]\nmesh = {kind = "disc"}\nmaterial = {name = "neo_hookean", mu = 1.0, lmbda = 1.0}\n'
    with pytest.raises(SceneError, match="not both"):
        afsi.Simulation.from_scene(_scene(tmp_path, text))


def test_a_body_without_a_material_whose_hold_the_effects_leave_out_is_an_error(tmp_path):
    # without the 'held' effect a body with no material has nothing to hold it: an error, not a silent free body
    text = TWO_BODIES.replace(', "held"]', "]")
    with pytest.raises(SceneError, match="a body without a material must be held or driven"):
        afsi.Simulation.from_scene(_scene(tmp_path, text))


# -- the penalty's step limit ------------------------------------------------------------------


def _cylinder(dt, kappa=1e5):
    return afsi.Simulation.from_scene(
        "cylinder_2d1",
        {
            "fluid.cells": [110, 20],
            "solid.mesh.refinements": 3,
            "solid.held": {"kappa": kappa},
            "time.dt": dt,
            "time.end": 0.24,
            "time.stability_check": "off",
        },
    )


def test_the_penalty_estimate_separates_the_measured_stable_and_unstable_steps():
    # kappa 1e5 on 110 x 20 cells: stable at 6e-3, unstable at 8e-3; the estimate between them
    limits = {k: v for k, v, _ in guards.estimated_limits(_cylinder(6e-3))}
    assert 5e-3 < limits["penalty"] < 6.5e-3
    assert limits["penalty"] == pytest.approx(guards.C_PENALTY * np.sqrt(1.0 / 1e5))
    _cylinder(6e-3).run()  # runs
    with pytest.raises(SimulationError):
        _cylinder(8e-3).run()


def test_the_semi_implicit_coupling_has_no_penalty_limit():
    sim = afsi.Simulation.from_scene("cylinder_2d1", {"fluid.cells": [55, 10], "solid.mesh.refinements": 2, "coupling.integrator": "semi_implicit"})
    assert "penalty" not in {k for k, _, _ in guards.estimated_limits(sim)}


# -- the cylinder scenes -----------------------------------------------------------------------


def test_the_cylinder_scene_reports_its_coefficients_against_the_published_intervals(tmp_path):
    over = {"fluid.cells": [55, 10], "solid.mesh.refinements": 2, "time.end": 0.4}
    summary = Run.start("cylinder_2d1", over, out=str(tmp_path / "c"), stream=None).execute(progress=False)
    f = summary["forces"]["solid"]
    # C_D = 2 F_x / (rho U^2 D) with U = 0.2, D = 0.1
    assert f["drag_coefficient"]["last"] == pytest.approx(2 * f["fx"]["last"] / (0.2**2 * 0.1), rel=1e-12)
    assert f["drag_coefficient"]["last"] > 0
    pub = f["published"]["drag_coefficient"]
    assert pub["interval"] == [5.57, 5.59]
    assert pub["inside"] == (5.57 <= pub["measured"] <= 5.59)
    assert pub["relative_error"] == pytest.approx(abs(pub["measured"] - 5.58) / 5.58)
    header = (tmp_path / "c" / "probes.csv").read_text().splitlines()[0]
    assert "solid_drag_coefficient" in header and "solid_lift_coefficient" in header


def test_the_cylinder_scenes_resolve_with_the_published_intervals():
    a = afsi.scene.resolve("cylinder_2d1")
    b = afsi.scene.resolve("cylinder_2d2")
    assert a["solid"]["forces"]["published"] == {"drag_coefficient": [5.57, 5.59], "lift_coefficient": [0.0104, 0.011]}
    assert b["solid"]["forces"]["published"] == {
        "max_drag_coefficient": [3.22, 3.24],
        "max_lift_coefficient": [0.99, 1.01],
        "strouhal": [0.295, 0.305],
    }
    assert b["solid"]["forces"]["coefficients"]["speed"] == 1.0 and a["solid"]["forces"]["coefficients"]["speed"] == 0.2


# -- several materials in one mesh -------------------------------------------------------------


def test_materials_by_subdomain_evaluate_each_part_with_its_own_material():
    m = meshes.valve_leaflets(cells_through=2, cells_along=8, element="P2")
    stiff = materials.make("neo_hookean", 2, mu=50.0, lmbda=100.0)
    soft = materials.make("neo_hookean", 2, mu=1.0, lmbda=2.0)
    both = materials.BySubdomain([("lower", m.subdomains["lower"], stiff), ("upper", m.subdomains["upper"], soft)], m.nelements)
    mixed, a, b = Solid(m, both), Solid(m, stiff), Solid(m, soft)
    rng = np.random.default_rng(3)
    u = 1e-5 * rng.normal(size=mixed.n_nodes * 2)  # the leaflets are thin
    # the leaflets share no node: each leaflet's nodal force is its own material's
    lower = np.unique(np.asarray(mixed.scalar.element_dofs)[:, m.subdomains["lower"]])
    upper = np.unique(np.asarray(mixed.scalar.element_dofs)[:, m.subdomains["upper"]])
    assert np.intersect1d(lower, upper).size == 0
    F, Fa, Fb = (s.residual(u).reshape(-1, 2) for s in (mixed, a, b))
    assert np.allclose(F[lower], Fa[lower], rtol=1e-12, atol=0) and np.allclose(F[upper], Fb[upper], rtol=1e-12, atol=0)
    K, Ka, Kb = (s.tangent(u).toarray() for s in (mixed, a, b))
    dl, du = (lower[:, None] * 2 + np.arange(2)).ravel(), (upper[:, None] * 2 + np.arange(2)).ravel()
    assert np.allclose(K[np.ix_(dl, dl)], Ka[np.ix_(dl, dl)], rtol=1e-12, atol=1e-9)
    assert np.allclose(K[np.ix_(du, du)], Kb[np.ix_(du, du)], rtol=1e-12, atol=1e-9)
    # the energy adds up over the parts: with the upper leaflet at rest it is the lower's alone
    u_lower = u.reshape(-1, 2).copy()
    u_lower[upper] = 0.0
    assert mixed.energy(u_lower.ravel()) == pytest.approx(a.energy(u_lower.ravel()), rel=1e-12)
    assert mixed.energy(u_lower.ravel()) > 0


def test_materials_by_subdomain_must_cover_the_mesh_once():
    m = meshes.valve_leaflets(cells_through=2, cells_along=8, element="P2")
    mat = materials.make("neo_hookean", 2, mu=1.0, lmbda=1.0)
    with pytest.raises(ValueError, match="are in no part"):
        materials.BySubdomain([("lower", m.subdomains["lower"], mat)], m.nelements)
    with pytest.raises(ValueError, match="in more than one part"):
        materials.BySubdomain([("all", m.subdomains["all"], mat), ("lower", m.subdomains["lower"], mat)], m.nelements)


SUBDOMAIN_VALVE = {
    "fluid.cells": [64, 16],
    "time.dt": 1e-5,
    "time.end": 3e-5,
    "solid.material": {"lower": {"name": "neo_hookean", "E": 5.6e7, "nu": 0.4}, "upper": {"name": "neo_hookean", "E": 5.6e5, "nu": 0.4}},
}


def test_a_scene_gives_one_material_per_subdomain_and_the_guard_takes_the_stiffest():
    sim = afsi.Simulation.from_scene("valve2d", SUBDOMAIN_VALVE)
    assert isinstance(sim.solid.material, materials.BySubdomain)
    assert "material by subdomain: lower: neo_hookean" in "\n".join(sim.plan())
    stiff = afsi.Simulation.from_scene("valve2d", {**SUBDOMAIN_VALVE, "solid.material": SUBDOMAIN_VALVE["solid.material"]["lower"]})
    assert guards.elastic_wave_speed(sim.solid, 1.0) == pytest.approx(guards.elastic_wave_speed(stiff.solid, 1.0), rel=1e-12)
    sim.run()
    assert np.isfinite(sim.fsi.X).all()


def test_materials_by_subdomain_name_unknown_subdomains():
    bad = {
        **SUBDOMAIN_VALVE,
        "solid.material": {"lower": {"name": "neo_hookean", "mu": 1.0, "lmbda": 1.0}, "middle": {"name": "neo_hookean", "mu": 1.0, "lmbda": 1.0}},
    }
    with pytest.raises(SceneError, match=r"solid\.material\.middle: unknown subdomain 'middle'"):
        afsi.Simulation.from_scene("valve2d", bad)
    with pytest.raises(SceneError, match=r"solid\.material\.upper\.name is missing"):
        afsi.Simulation.from_scene(
            "valve2d", {**SUBDOMAIN_VALVE, "solid.material": {"lower": {"name": "neo_hookean", "mu": 1.0, "lmbda": 1.0}, "upper": {"mu": 1.0}}}
        )


def test_a_held_table_without_its_effect_is_not_built_and_the_plan_says_so(tmp_path):
    sim = afsi.Simulation.from_scene("valve2d", {"fluid.cells": [64, 16], "time.dt": 1e-4, "solid.held": {"kappa": 1e5}})
    assert isinstance(sim.solid, Solid)  # one plain solid: no penalty, no bodies
    assert any(line.startswith("not built (effect not listed): solid.held") for line in sim.plan())
    text = TWO_BODIES.replace("[solids.soft]", '[solids.soft]\ndriven = {kappa = 1e4, position = ["x", "y"]}')
    sim = afsi.Simulation.from_scene(_scene(tmp_path, text))
    assert sim.solid.by_name["soft"].hold is None
    assert any("solids.soft.driven" in line for line in sim.plan() if line.startswith("not built"))


def test_a_held_cube_in_a_3d_channel_reports_its_force_and_moment(tmp_path):
    text = cube_in_channel(
        "a held cube in a 3D channel",
        """
held = {kappa = 1e3}
forces = {about = [0.55, 0.5, 0.5], coefficients = {density = 1.0, speed = 1.0, length = 0.3}}
[coupling]
load = "adjoint"
[time]
dt = 0.02
end = 0.2
""",
    )
    sim = afsi.Simulation.from_scene(_scene(tmp_path, text))
    summary = sim.run()
    f = summary["forces"]["solid"]
    assert {"fx", "fy", "fz", "mx", "my", "mz", "drag_coefficient", "lift_coefficient"} <= set(f)
    assert f["fx"]["last"] > 0  # the stream pushes the cube downstream
    # C_D = 2 F_x / (rho U^2 L^2) in 3D
    assert f["drag_coefficient"]["last"] == pytest.approx(2 * f["fx"]["last"] / 0.3**2, rel=1e-12)
    F, X = sim.fsi.spread
    expected = -np.cross(X - [0.55, 0.5, 0.5], F).sum(axis=0)
    assert [f["mx"]["last"], f["my"]["last"], f["mz"]["last"]] == pytest.approx(expected, rel=1e-10, abs=1e-14)
