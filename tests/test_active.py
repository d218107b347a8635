"""The active stress along the fibres (S_a = T_a f0 (x) f0): a uniaxially active bar against its
exact answer, the tangent and the force against finite differences of the force and the energy,
its power in a closed box of fluid, the rotating fibre field of the ventricle, and the errors."""

from __future__ import annotations

import numpy as np
import pytest

from afsi import materials, meshes
from afsi.run.simulation import Simulation
from afsi.scene import SceneError, scene_toml
from afsi.solid import Solid


def bar(tension, lmbda=0.0, **kw):
    """A 4 x 1 x 1 bar clamped at x = 0, fibres along x, Saint Venant-Kirchhoff with mu = 1."""
    mesh = meshes.box((0.0, 0.0, 0.0), (4.0, 1.0, 1.0), (4, 1, 1), "P2")
    mat = materials.make("saint_venant_kirchhoff", 3, mu=1.0, lmbda=lmbda)
    return Solid(mesh, mat, fibres={"f": [1.0, 0.0, 0.0]}, clamped=["x-"], active={"fibre": "f", "tension": tension}, **kw)


@pytest.mark.parametrize("T", [0.3, -0.5])
def test_uniaxially_active_bar_takes_its_exact_stretch(T):
    """With lmbda = 0 the second Piola stress is 2 mu E: S_11 = 2 E_11 + T = 0 and E_22 = E_33 = 0,
    so F = diag(l, 1, 1) with l^2 = 1 - T (mu = 1), u = ((l - 1) x, 0, 0): zero on the clamped
    face and in the P2 space, so the discrete solution is exact. Contraction for T > 0."""
    s = bar(T)
    u = s.solve_static(load_steps=4).reshape(-1, 3)
    stretch = np.sqrt(1.0 - T)
    want = np.zeros_like(u)
    want[:, 0] = (stretch - 1.0) * s.X[:, 0]
    assert np.abs(u - want).max() < 1e-8
    assert (u[:, 0].min() < 0) == (T > 0)


def test_active_stress_is_the_second_piola_along_the_fibre():
    """Under a uniform deformation the nodal forces of the active term alone are the tractions
    P_a N of P_a = T (F f0) (x) f0 on the boundary: their sum over the x+ face is T F f0 |face|."""
    s = bar(0.7)
    passive = Solid(s.mesh, s.material, fibres={"f": [1.0, 0.0, 0.0]})
    F = np.array([[1.1, 0.2, 0.0], [0.05, 0.9, 0.1], [0.0, -0.1, 1.05]])
    u = ((F - np.eye(3)) @ s.X.T).T.ravel()
    active = (s.residual(u, 1.0) - passive.residual(u, 1.0)).reshape(-1, 3)
    face = np.isclose(s.X[:, 0], 4.0)
    # b = -int P : grad phi: the face's nodes carry -P_a N, N = +x, |face| = 1
    assert np.allclose(active[face].sum(axis=0), -0.7 * F @ [1.0, 0.0, 0.0], atol=1e-12)
    inside = (s.X > 1e-9).all(axis=1) & (s.X < [4.0 - 1e-9, 1.0 - 1e-9, 1.0 - 1e-9]).all(axis=1)
    assert np.abs(active[inside]).max() < 1e-12


def test_tangent_and_energy_are_consistent_with_the_force():
    """A tension varying in space and with the load, fibres varying per node, a random state:
    K = -db/du by central differences, and b = -dE/du (the active energy at that tension)."""
    rng = np.random.default_rng(4)
    mesh = meshes.box((0.0, 0.0, 0.0), (2.0, 1.0, 1.0), (2, 1, 1), "P2")
    mat = materials.make("neo_hookean", 3, mu=1.0, lmbda=1.0)
    n = mesh.nodes().shape[0]
    s = Solid(mesh, mat, fibres={"f": rng.normal(size=(n, 3))}, active={"fibre": "f", "tension": lambda t, X: t * (0.5 + X[0] * X[1])})
    u, v = 0.05 * rng.normal(size=3 * n), rng.normal(size=3 * n)
    eps = 1e-6
    fd = -(s.residual(u + eps * v, 0.7) - s.residual(u - eps * v, 0.7)) / (2 * eps)
    assert np.abs(s.tangent(u, 0.7) @ v - fd).max() < 1e-7 * np.abs(fd).max()
    dE = (s.energy(u + eps * v, 0.7) - s.energy(u - eps * v, 0.7)) / (2 * eps)
    assert abs(dE + s.residual(u, 0.7) @ v) < 1e-7 * abs(dE)
    # the tension enters: at load 0 the active term is gone
    plain = Solid(mesh, mat, fibres={"f": rng.normal(size=(n, 3))})
    assert np.abs(s.residual(u, 0.0) - plain.residual(u, 0.0)).max() < 1e-12


def test_ventricle_fibres_rotate_through_the_wall():
    """Land et al.'s frame: unit and orthogonal, the sheet along the wall's normal, the fibre
    longitudinal on both surfaces (+-90 degrees) and circumferential at mid-wall."""
    mesh = meshes.ventricle(h=3.0, element="P2")
    X = mesh.nodes()
    fr = meshes.ventricle_fibres(X)
    f, s, n = fr["f"], fr["s"], fr["n"]
    for a in (f, s, n):
        assert np.allclose(np.linalg.norm(a, axis=1), 1.0)
    assert np.abs(np.einsum("ij,ij->i", f, s)).max() < 1e-12
    t = meshes.wall_coordinate(X)
    surface = {name: np.unique(mesh.mesh.facets[:, mesh.boundaries[name]]) for name in ("endocardium", "epicardium")}  # vertices
    assert np.abs(t[surface["endocardium"]]).max() < 1e-6 and np.abs(t[surface["epicardium"]] - 1).max() < 1e-6
    circumferential = np.stack([-X[:, 1], X[:, 0], np.zeros(len(X))], axis=1)
    rho = np.linalg.norm(circumferential, axis=1)
    away = rho > 1.0  # off the long axis
    cosc = np.abs(np.einsum("ij,ij->i", f[away], circumferential[away]) / rho[away])
    assert cosc[t[away] < 0.02].max() < 0.07  # longitudinal at the endocardium
    assert cosc[t[away] > 0.98].max() < 0.07  # and the epicardium
    assert cosc[np.abs(t[away] - 0.5) < 0.02].min() > 0.99  # circumferential at mid-wall
    # the sheet is the outward normal of the spheroid through the point
    grad = np.stack([X[:, 0] / (7 + 3 * t) ** 2, X[:, 1] / (7 + 3 * t) ** 2, X[:, 2] / (17 + 3 * t) ** 2], axis=1)
    assert np.allclose(s, grad / np.linalg.norm(grad, axis=1, keepdims=True))


def closed_box_scene(T: float, ramp: float):
    """A neo-Hookean block with fibres along x and an active tension ramped to T over ``ramp``,
    in a closed box of fluid (2D)."""
    return {
        "effects": ["fluid", "viscosity", "convection", "solid", "elasticity", "fibres", "active"],
        "fluid": {
            "lower": [0.0, 0.0],
            "upper": [1.0, 1.0],
            "cells": [16, 16],
            "density": 1.0,
            "viscosity": 0.05,
            "convection_form": "skew",
            "boundary": {face: "noslip" for face in ("x-", "x+", "y-", "y+")},
        },
        "solid": {
            "mesh": {"kind": "rectangle", "lower": [0.3, 0.4], "upper": [0.7, 0.6], "cells": [8, 4], "element": "P2"},
            "material": {"name": "neo_hookean", "mu": 1.0, "lmbda": 5.0},
            "fibres": {"f": [1.0, 0.0]},
            "active": {"tension": f"{T} * minimum(t / {ramp}, 1)", "fibre": "f"},
        },
        "coupling": {"kernel": "ib4", "integrator": "euler", "load": "adjoint"},
        "time": {"dt": 2e-3, "end": 0.6},
    }


def simulation(tmp_path, scene, overrides=None) -> Simulation:
    path = tmp_path / "scene.toml"
    path.write_text(scene_toml(scene))
    return Simulation.from_scene(str(path), overrides or {})


def test_active_block_contracts_in_a_closed_box_and_its_energy_budget_holds(tmp_path):
    """The block shortens along its fibres under every integrator, alike; once the tension is
    constant the active term is conservative, so the fluid's kinetic energy plus the solid's
    stored energy (its active part included, at that tension) falls, by the viscous dissipation,
    at every step. (Without the active part that sum rises: the active term's work goes into the
    others.) Semi-implicit at 5x the step of the explicit two."""
    stretch = {}
    for integrator, dt in (("euler", 2e-3), ("midpoint", 2e-3), ("semi_implicit", 1e-2)):
        sim = simulation(tmp_path, closed_box_scene(0.5, 0.1), {"coupling.integrator": integrator, "time.dt": dt})
        solid = sim.fsi.solid
        x0 = np.ptp(sim.fsi.X[:, 0])
        totals = []
        while sim.fluid.t < 0.6 - 1e-12:
            sim.fsi.step()
            t = sim.fluid.t
            if t > 0.1 + 1e-9:
                totals.append(sim.fluid.kinetic_energy() + solid.energy((sim.fsi.X - solid.X).ravel(), load=t))
        stretch[integrator] = np.ptp(sim.fsi.X[:, 0]) / x0
        totals = np.asarray(totals)
        assert np.all(np.diff(totals) <= 1e-9 * abs(totals[0])), integrator
    assert stretch["euler"] < 0.95  # contracted along the fibres
    assert abs(stretch["midpoint"] - stretch["euler"]) < 1e-3 and abs(stretch["semi_implicit"] - stretch["euler"]) < 3e-3


def test_bad_active_input_is_one_error_line(tmp_path):
    base = closed_box_scene(0.5, 0.1)
    with pytest.raises(SceneError, match=r"solid.active.fibre: unknown fibre 'g'"):
        simulation(tmp_path, base, {"solid.active.fibre": "g"})
    with pytest.raises(SceneError, match="an active stress acts along a fibre"):
        simulation(tmp_path, base, {"effects": ["fluid", "viscosity", "convection", "solid", "elasticity", "active"]})
    with pytest.raises(SceneError, match=r"'active' is listed but solid.active is missing"):
        simulation(tmp_path, base, {"solid.active": {}})
    with pytest.raises(SceneError, match="unknown key"):
        simulation(tmp_path, base, {"solid.active.tensoin": 1.0})
    with pytest.raises(SceneError, match="cannot evaluate"):
        simulation(tmp_path, base, {"solid.active.tension": "q * t"})
    with pytest.raises(SceneError, match="needs mesh.kind = 'ventricle'"):
        simulation(tmp_path, base, {"solid.fibres.f": {"rule": "helix"}})
    cube, mat = meshes.box((0, 0, 0), (1, 1, 1), (1, 1, 1)), materials.make("neo_hookean", 3, mu=1.0, lmbda=1.0)
    with pytest.raises(ValueError, match="unknown fibre 'h'"):
        Solid(cube, mat, fibres={"f": [1.0, 0, 0]}, active={"fibre": "h", "tension": 1.0})
    with pytest.raises(ValueError, match="tension must be a finite number"):
        Solid(cube, mat, fibres={"f": [1.0, 0, 0]}, active={"fibre": "f", "tension": float("nan")})


def test_the_active_ventricle_shortens():
    """land_ventricle_active on a coarse mesh: the active tension alone lifts the apices (the
    ventricle shortens); the pressure alone lowers them."""
    coarse = {"solid.mesh.h": 4.0, "solid.mesh.layers": 2, "time.dt": 0.5}
    apex = np.array([[0.0, 0.0, -17.0], [0.0, 0.0, -20.0]])
    moved = {}
    for name, loads in {"active": {"solid.pressure.endocardium": 0.0}, "pressure": {"solid.active.tension": 0.0}}.items():
        sim = Simulation.from_scene("land_ventricle_active", {**coarse, "solid.active.tension": 6.0, **loads})
        sim.run()
        moved[name] = sim.solid.position_at(apex)[:, 2] - apex[:, 2]
    assert np.all(moved["active"] > 0.1) and np.all(moved["pressure"] < -0.1)


@pytest.mark.parametrize("element", ["P1", "P2"])
def test_cavity_volume_converges_to_the_truncated_ellipsoid(element):
    """The cavity probe's volume of the undeformed ventricle against the exact volume inside the
    endocardium below the base plane; its error falls with the mesh size. A rigid motion leaves
    it alone."""
    from afsi.run.build import Cavity

    exact = meshes.truncated_ellipsoid_volume(7.0, 17.0, 5.0)
    errors = []
    for h in (3.0, 1.5):
        mesh = meshes.ventricle(h=h, element=element)
        cavity = Cavity(mesh, "endocardium", "base", None)
        X = mesh.nodes()
        errors.append(abs(cavity.volume(X) - exact) / exact)
        R = np.array([[np.cos(0.3), -np.sin(0.3), 0.0], [np.sin(0.3), np.cos(0.3), 0.0], [0.0, 0.0, 1.0]])
        assert abs(cavity.volume(X @ R.T + [1.0, -2.0, 0.5]) - cavity.volume(X)) < 1e-9 * exact
    assert errors[1] < 0.6 * errors[0] and errors[1] < 0.02
    # its centroid: on the axis, at the truncated spheroid's z = int z A(z) dz / V
    z = np.linspace(-17.0, 5.0, 20001)
    area = np.pi * 49.0 * (1.0 - z**2 / 17.0**2)
    centre = cavity.centroid(X)
    assert np.abs(centre[:2]).max() < 0.05 and abs(centre[2] - np.trapezoid(z * area, z) / np.trapezoid(area, z)) < 0.05


def test_pressure_probe_is_exact_for_a_multilinear_pressure(tmp_path):
    sim = simulation(tmp_path, closed_box_scene(0.5, 0.1))
    g = sim.fluid.spaces.pressure_grid
    x = np.asarray(g.node_coordinates())
    sim.fluid.p = sim.fluid.spaces.from_lattice(1.0 + 2.0 * x[:, 0] - 3.0 * x[:, 1] + 0.5 * x[:, 0] * x[:, 1], "pressure")
    pts = np.array([[0.13, 0.71], [0.5, 0.5], [0.99, 0.01]])
    want = 1.0 + 2.0 * pts[:, 0] - 3.0 * pts[:, 1] + 0.5 * pts[:, 0] * pts[:, 1]
    assert np.allclose(sim.fluid.pressure_at(pts), want, atol=1e-12)
    with pytest.raises(ValueError, match="outside the fluid box"):
        sim.fluid.pressure_at([[1.5, 0.5]])


def test_cardiac_cycle_takes_the_last_full_period():
    from afsi.output import cardiac_cycle

    t = np.linspace(0.0, 2.5, 2501)
    v = 2.0 - (0.5 + 0.1 * np.floor(t / 0.8)) * np.sin(np.pi * np.mod(t, 0.8) / 0.8) ** 2  # deeper each beat
    c = cardiac_cycle(t, v, 0.8)
    assert c["cycles"] == 3 and c["window"][0] == pytest.approx(1.6) and c["window"][1] == pytest.approx(2.4)
    assert c["end_diastolic_volume"] == pytest.approx(2.0) and c["stroke_volume"] == pytest.approx(0.7, rel=1e-4)
    assert c["ejection_fraction"] == pytest.approx(0.35, rel=1e-4)
    assert cardiac_cycle(t[:500], v[:500], 0.8)["cycles"] == 0  # shorter than a period: the whole record


def test_the_beating_ventricle_ejects_short_form(tmp_path):
    """ventricle3d_beating's first 0.02 s: the twitch empties the cavity (fluid leaves through the
    base), its pressure rises, and the run's summary, probes and pictures carry the cycle."""
    import json

    from afsi.cli import main

    out = tmp_path / "beat"
    assert main(["run", "ventricle3d_beating", "--set", "time.end=0.02", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())["summary"]
    c = summary["cardiac"]
    assert 0 < c["stroke_volume"] < c["end_diastolic_volume"] and 0 < c["ejection_fraction"] < 1
    assert summary["probes"]["cavity_volume"] == pytest.approx(c["end_systolic_volume"])
    assert summary["probes"]["cavity_pressure_p"] > 0
    assert summary["probes"]["endocardial_apex_dz"] > 0  # the ventricle shortens
    assert (out / "pv_loop.png").stat().st_size > 0
    header = (out / "probes.csv").read_text().splitlines()[0]
    assert "cavity_volume" in header and "cavity_pressure_p" in header
    from afsi.pictures import pictures  # afsi plot draws the loop too

    drawn = pictures(str(out), dest=str(tmp_path / "plot"))
    assert str(tmp_path / "plot" / "pv_loop.png") in drawn and (tmp_path / "plot" / "pv_loop.png").stat().st_size > 0


def test_a_numeric_pressure_stays_constant_beside_a_tension_in_time(tmp_path):
    """In FSI a number is a constant load whatever the body's other loads are: beside an active
    tension that is a function of time, a numeric pressure is not scaled by t."""
    scene = closed_box_scene(0.5, 0.1)
    scene["effects"].append("pressure")
    scene["solid"]["pressure"] = {"x+": 0.25}
    sim = simulation(tmp_path, scene)
    loads = sim.fsi.solid.pressure_values(sim.fsi.load_of_time(0.05))
    assert loads["x+"] == 0.25
    assert np.allclose(loads.active, 0.5 * 0.05 / 0.1)


def test_bad_cavity_and_pressure_probes_are_one_error_line():
    coarse = {"fluid.cells": [8, 8, 8], "solid.mesh.h": 0.6}
    with pytest.raises(SceneError, match=r"probes.cavity.cavity: give a boundary part of the solid \(base, endocardium, epicardium\)"):
        Simulation.from_scene("ventricle3d_beating", {**coarse, "probes.cavity.cavity": "endocardum"})
    with pytest.raises(SceneError, match=r"probes.cavity.period: a cycle's length"):
        Simulation.from_scene("ventricle3d_beating", {**coarse, "probes.cavity.period": -0.8})
    with pytest.raises(SceneError, match="share 0 vertices"):
        Simulation.from_scene("ventricle3d_beating", {**coarse, "probes.cavity.closed_by": "epicardium"})
    with pytest.raises(SceneError, match="outside the fluid box"):
        Simulation.from_scene("ventricle3d_beating", {**coarse, "probes.cavity_pressure.pressure": [0.0, 0.0, 9.0]})
    with pytest.raises(SceneError, match=r"probes.cavity_pressure.pressure: 'apex' is not a cavity probe"):
        Simulation.from_scene("ventricle3d_beating", {**coarse, "probes.cavity_pressure.pressure": "apex"})
    with pytest.raises(SceneError, match=r"probes.cavity: expected"):
        Simulation.from_scene("ventricle3d_beating", {**coarse, "probes.cavity.volume": 1.0})
