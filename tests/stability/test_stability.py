"""The stability suite: named hard cases of the explicitly coupled immersed-boundary scheme.

Every case runs a built-in scene with overrides and asserts (``History.check``, conftest.py):
no NaN or Inf (a :class:`afsi.errors.SimulationError` fails the test), the total energy
(fluid kinetic ``1/2 rho u . M u`` plus the solid's stored energy) below a stated bound, and the
solid's volume drift ``max |V(t)/V(0) - 1|`` below a stated bound. The energy history goes to
``$AFSI_STABILITY_OUT`` (``make stability``: stability-output/) or the test's tmp_path.

Energy bounds: in a closed box with no-slip walls and no driving, the continuous problem loses
energy to viscosity (the solid is massless: its elastic energy goes into the fluid's), so
``total(t) <= total(0)``; the cases allow 1% for the time discretization. A driven flow gets
the kinetic energy of the whole box moving at the fastest boundary speed, ``1/2 rho U^2 |Omega|``
(the flow is slower than its driving almost everywhere), plus, with tethered leaflets, a stated
multiple of the measured level. Measured margins are in each docstring (scikit-fem back end).

Short forms run in ``make test``; the ``long`` ones (deselected by default) in ``make stability``.
"""

from __future__ import annotations

import numpy as np
import pytest

import afsi
from afsi.errors import SimulationError, SolidError

CLOSED_SLACK = 1.01  # closed, undriven box: total(t) <= 1.01 total(0)

# The valve's inflow peak: 5 (sin + 1.1) y (1.61 - y) at y = 0.805 and sin = 1; box 8 x 1.61.
VALVE_U = 5 * 2.1 * 0.805**2
VALVE_BOX_KE = 0.5 * 1.0 * VALVE_U**2 * 8.0 * 1.61
CAVITY_BOX_KE = 0.5 * 1.0 * 1.0**2 * 1.0  # the lid speed 1 over the unit square, density 1


def closed_box_bound(h) -> float:
    return CLOSED_SLACK * h["total"][0]


# -- thin structures, walls ----------------------------------------------------------------------


def test_thin_leaflets_on_a_coarse_fluid_mesh(stability_run):
    """valve2d on 64 x 16 cells, dt 1e-4: the leaflets (0.0212 cm thick, meshes.valve_leaflets)
    are 1/6 of a fluid cell wide (0.125 cm) and 1/3 of the velocity-lattice spacing; they are
    tethered to the channel walls (a structure touching the walls). To t = 0.3 s (the inflow
    rising to its peak). Bounds: total energy <= 2 x the box's kinetic energy at the inflow peak
    (``VALVE_BOX_KE`` = 298; the jet through the open valve is faster than the inflow: measured
    max 171 by t = 0.3, 97% of it kinetic); leaflet area drift <= 1% (measured 0.06%
    over the first second)."""
    h = stability_run("valve2d", {"fluid.cells": [64, 16], "time.dt": 1e-4, "time.end": 0.3}, every=10)
    h.check(2 * VALVE_BOX_KE, 0.01, "2 x 1/2 rho U_peak^2 |Omega|")


def test_structure_touching_a_no_slip_wall(stability_run):
    """ellipse_relaxation with the disc (radius 0.2) centred at (0.5, 0.2) and started
    flattened against the bottom wall (stretch [1.25, 0.8] about (0.5, 0), so its lowest node
    is on y = 0, where the kernel's stencil is truncated): it relaxes to its circle, which
    touches the wall. To t = 0.5. Closed box: total <= 1.01 total(0) (measured: never above
    its start); area drift <= 1% (measured 0.02%)."""
    h = stability_run(
        "ellipse_relaxation", {"solid.mesh.center": [0.5, 0.2], "solid.initial": {"center": [0.5, 0.0], "stretch": [1.25, 0.8]}, "time.end": 0.5}
    )
    h.check(closed_box_bound(h), 0.01, "closed box")


# -- the integrators' step limits ---------------------------------------------------------------------


def perturbation_history(integrator: str, dt: float, cells, steps: int, eps: float = 1e-9) -> np.ndarray:
    """valve2d with the fluid at rest (no inflow) and the leaflets in their rest shape plus a
    smooth perturbation of size ``eps`` (cm): ``max_A |X_A - X_A^rest|`` after each of ``steps``
    steps (``inf`` from the step that inverts an element or leaves the box)."""
    sim = afsi.Simulation.from_scene(
        "valve2d",
        {
            "fluid.cells": list(cells),
            "fluid.boundary.x-": {"velocity": ["0", "0"]},
            "time.dt": dt,
            "coupling.integrator": integrator,
            "time.stability_check": "off",
        },
    )
    fsi = sim.fsi
    rest = fsi.solid.X
    fsi.set_positions(rest + eps * np.stack([np.sin(rest @ [3.0, 5.0]), np.cos(rest @ [5.0, 3.0])], axis=1))
    size = [float(np.abs(fsi.X - rest).max())]
    for _ in range(steps):
        try:
            fsi.step()
        except (SimulationError, SolidError):  # an element inverts, a node leaves the box
            size.append(np.inf)
            break
        size.append(float(np.abs(fsi.X - rest).max()))
    return np.array(size)


# The explicit integrators' measured limit on 64 x 16 cells (forward Euler, the valve to t = 1):
# stable at 2.75e-4, unstable at 3e-4; on 256 x 64: stable at 4e-5, unstable at 4.5e-5.
LIMIT_64 = 2.75e-4
LIMIT_256 = 4e-5


def _check_growth_and_bound(cells, limit, steps):
    dt = 2.5 * limit
    for integrator in ("euler", "midpoint"):
        a = perturbation_history(integrator, dt, cells, 8)
        grown = a[1:] / a[0]
        print(f"{integrator} at {dt:g}: perturbation / start after each step {np.array2string(grown, precision=3)}")
        assert np.isinf(grown[-1]) or grown[-1] > 1e3, f"{integrator}: the perturbation did not grow at 2.5x the explicit limit: {grown}"
        assert np.median(a[1:5] / a[:4]) > 2, f"{integrator}: not a growth per step: {grown}"
    a = perturbation_history("semi_implicit", dt, cells, steps)
    print(f"semi_implicit at {dt:g}: largest {a.max() / a[0]:.3g} x the start, last {a[-1] / a[0]:.3g} x")
    # bounded, and decaying after its peak
    assert np.isfinite(a).all() and a.max() <= 1.5 * a[0] and a[-1] <= 0.95 * a.max(), f"semi_implicit: {a / a[0]}"


def test_a_perturbation_grows_under_the_explicit_integrators_and_not_the_semi_implicit():
    """Leaflets at rest with a 1e-9 cm perturbation, 64 x 16 cells, at 2.5x the explicit limit
    (6.9e-4): under forward Euler and explicit midpoint it grows by 5 to 14x per step (measured
    after 8 steps: 1.1e8 and 5.1e7 times its start); under ``semi_implicit`` it stays at most
    1.5x its start over 40 steps and ends below 0.95 of its peak (measured: never above the
    start, 0.76 of it after 40 steps)."""
    _check_growth_and_bound((64, 16), LIMIT_64, 40)


@pytest.mark.long
def test_a_perturbation_grows_under_the_explicit_integrators_and_not_the_semi_implicit_at_256():
    """The same at the valve's own resolution, 256 x 64 cells, dt 1e-4 (2.5x 4e-5), 100 steps
    (measured: semi_implicit's perturbation peaks at 1.36x its start and is 1.24x after 100 steps)."""
    _check_growth_and_bound((256, 64), LIMIT_256, 100)


SEMI_IMPLICIT_CASES = {
    # name: (scene, overrides, energy bound (a function of the history), volume drift bound, what)
    "thin_leaflets_9x_the_explicit_limit": (
        "valve2d",
        {"fluid.cells": [128, 32], "time.dt": 1e-3, "time.end": 0.3},
        lambda h: 2 * VALVE_BOX_KE,
        0.01,
        "2 x 1/2 rho U_peak^2 |Omega|",
    ),
    "structure_touching_a_wall": (
        "ellipse_relaxation",
        {"solid.mesh.center": [0.5, 0.2], "solid.initial": {"center": [0.5, 0.0], "stretch": [1.25, 0.8]}, "time.dt": 5e-3, "time.end": 0.5},
        closed_box_bound,
        0.01,
        "closed box",
    ),
    "stiff_solid_10x_the_explicit_limit": (
        "ellipse_relaxation",
        {"solid.material.mu": 1000.0, "solid.material.lmbda": 1000.0, "time.dt": 9e-3, "time.end": 0.2},
        closed_box_bound,
        0.03,
        "closed box",
    ),
    "nearly_incompressible_nu_0.499": (
        "ellipse_relaxation",
        {
            "solid.material": {"name": "neo_hookean", "E": 2 * 1.499, "nu": 0.499},
            "solid.initial.stretch": [1.6, 0.625],
            "time.dt": 5e-3,
            "time.end": 0.5,
        },
        closed_box_bound,
        0.005,
        "closed box",
    ),
    "large_deformation_four_to_one": (
        "ellipse_relaxation",
        {"solid.initial.stretch": [2.0, 0.5], "time.end": 1.0},
        closed_box_bound,
        0.01,
        "closed box",
    ),
    "convection_dominated_disc_in_cavity": (
        "disc_in_cavity",
        {"fluid.viscosity": 1e-3, "time.end": 3.0},
        lambda h: CAVITY_BOX_KE,
        0.01,
        "1/2 rho U_lid^2 |Omega|",
    ),
}


# A stiff or nearly incompressible disc sends the Lagrangian solve to its direct fallback, with the
# dense product of a bulky solid's overlap and tangent: seconds a step (make stability).
SEMI_IMPLICIT_LONG = ("stiff_solid_10x_the_explicit_limit", "nearly_incompressible_nu_0.499")


@pytest.mark.parametrize("case", [pytest.param(c, marks=pytest.mark.long) if c in SEMI_IMPLICIT_LONG else c for c in SEMI_IMPLICIT_CASES])
def test_semi_implicit_on_the_hard_cases(stability_run, case):
    """The hard cases of this suite under ``semi_implicit``, with the same energy and volume
    bounds; the thin leaflets (128 x 32 cells) at 9x and the stiff solid at 10x the explicit
    integrators' measured limits, the discs at 5x the explicit cases' steps, the cavity at its own."""
    scene, overrides, bound, drift, what = SEMI_IMPLICIT_CASES[case]
    h = stability_run(scene, {**overrides, "coupling.integrator": "semi_implicit", "time.stability_check": "warn"}, every=5)
    h.check(bound(h), drift, what)


# -- stiffness, incompressibility, large deformation ---------------------------------------------


def test_stiff_solid_near_the_explicit_limit(stability_run):
    """ellipse_relaxation with mu = lmbda = 1000 (1000x the scene's) at dt 9e-4. Measured limit
    (32 x 32 cells, P2 disc of 4 refinements): 9e-4 relaxes cleanly; at 9.5e-4 the energy at
    t = 0.2 is 50x that of 9e-4 and growing; at 1e-3 elements invert within 0.05 (afsi.run.guards
    estimates 8.0e-4). To t = 0.2. Closed box: total <= 1.01 total(0) (measured: never above
    its start); area drift <= 3% (measured 1.2%: the fast relaxation leaks through the smeared
    interface)."""
    h = stability_run("ellipse_relaxation", {"solid.material.mu": 1000.0, "solid.material.lmbda": 1000.0, "time.dt": 9e-4, "time.end": 0.2})
    h.check(closed_box_bound(h), 0.03, "closed box")


@pytest.mark.long
def test_stiff_valve_at_the_scene_time_step(stability_run):
    """valve2d as shipped, 256 x 64 cells at dt 4e-5: the limit in docs/numerics.md (a perturbation grows
    2.8x per step at 5e-5; bounded at 4e-5). To t = 0.1 (2500 steps). Bounds as the coarse
    valve: total <= 2 ``VALVE_BOX_KE``, leaflet area drift <= 1%."""
    h = stability_run("valve2d", {"time.end": 0.1}, every=10)
    h.check(2 * VALVE_BOX_KE, 0.01, "2 x 1/2 rho U_peak^2 |Omega|")


@pytest.mark.parametrize("nu", [0.49, 0.499])
def test_nearly_incompressible_solid(stability_run, nu):
    """ellipse_relaxation with neo_hookean E = 2 (1 + nu), nu = 0.49 and 0.499 (mu 1 as the
    scene, lmbda 49 and 499) started at the area-preserving stretch [1.6, 0.625] (2.56:1).
    The solid and the fluid are incompressible: the area may drift only by the interpolated
    velocity's divergence; bound 0.5% (measured 0.08% and 0.03%). To t = 0.5. Closed box:
    total <= 1.01 total(0)."""
    h = stability_run(
        "ellipse_relaxation",
        {"solid.material": {"name": "neo_hookean", "E": 2 * (1 + nu), "nu": nu}, "solid.initial.stretch": [1.6, 0.625], "time.end": 0.5},
    )
    h.check(closed_box_bound(h), 0.005, "closed box")


def test_large_deformation_four_to_one(stability_run):
    """ellipse_relaxation started as the 4:1 ellipse (stretch [2, 0.5], 0.4 x 0.1, area kept),
    relaxing to its circle by t = 1. Closed box: total <= 1.01 total(0) (measured: never above
    its start, 0.025 of it at t = 1); area drift <= 1% (measured 0.47%)."""
    h = stability_run("ellipse_relaxation", {"solid.initial.stretch": [2.0, 0.5], "time.end": 1.0})
    h.check(closed_box_bound(h), 0.01, "closed box")


# -- flow ------------------------------------------------------------------------------------------


def ventricle_energy_budget(load: str, end: float) -> np.ndarray:
    """ventricle3d at the fluid viscosity 0.04 (the AFSI paper's) on 12^3 cells with the coupling's
    ``load``, forward Euler (coupling and convection, in the convective form) at dt 1e-4 to
    ``end``: the budget ``KE + Psi - W`` after every step, ``W`` the work of the endocardial
    pressure on the nodes' moves (``F_p(X^n) . (X^{n+1} - X^n)``)."""
    sim = afsi.Simulation.from_scene(
        "ventricle3d",
        {
            "fluid.viscosity": 0.04,
            "fluid.cells": [12, 12, 12],
            "fluid.convection_scheme": "euler",
            "fluid.convection_form": "convective",
            "solid.mesh.h": 0.3,
            "coupling.load": load,
            "time.dt": 1e-4,
            "time.end": end,
        },
    )
    fsi, fluid, solid = sim.fsi, sim.fluid, sim.solid
    work, budget = 0.0, []
    for _ in range(sim.total_steps):
        X, factor = fsi.X.copy(), fsi.load_of_time(fluid.t)
        pressure_force = solid.force(X, load=factor) - solid.force(X, load=0.0)
        fsi.step()
        work += float((pressure_force * (fsi.X - X)).sum())
        budget.append(fluid.kinetic_energy() + solid.energy() - work)
    return np.array(budget)


def test_the_pressurized_ventricle_keeps_its_energy_budget():
    """The solid is loaded and nearly at rest in a fluid of low viscosity: with the adjoint load
    (the transpose of interpolation; the scene's) the power the fluid takes is what the solid
    gives, and the budget ``KE + Psi - W`` falls at every step (viscosity; measured: to -371 by
    t = 0.02); with the consistent-mass load (the default, as the AFSI code) the coupling makes energy: the
    budget falls to -188, then rises to +698 by t = 0.02 (on 16^3 cells an element then inverts
    at t = 0.023)."""
    adjoint = ventricle_energy_budget("adjoint", 0.02)
    assert np.all(np.isfinite(adjoint)) and adjoint.max() <= 1e-9 * np.abs(adjoint).max()
    assert np.all(np.diff(adjoint) <= 1e-9 * np.abs(adjoint).max())
    mass = ventricle_energy_budget("mass", 0.02)
    assert mass.max() > 0.1 * np.abs(adjoint).max()


def test_convection_dominated_disc_in_cavity(stability_run):
    """disc_in_cavity at Re 1000 (viscosity 1e-3, 32 x 32 cells, dt 0.005: cell Peclet number
    about 16 with the lid's speed), to t = 3. Driven: total <= 1/2 rho U_lid^2 |Omega| = 0.5
    (measured 0.03 of it); area drift <= 1% (measured 0.05%)."""
    h = stability_run("disc_in_cavity", {"fluid.viscosity": 1e-3, "time.end": 3.0}, every=5)
    h.check(CAVITY_BOX_KE, 0.01, "1/2 rho U_lid^2 |Omega|")


# -- long runs ---------------------------------------------------------------------------------------

DISC_PERIOD = 7.0  # one revolution of the disc about the cavity's vortex at Re 100 (measured: 2.8 turns by t = 20)


def _long_disc(stability_run, periods: int, drift: float):
    h = stability_run("disc_in_cavity", {"solid.material.lmbda": 1.0, "time.end": periods * DISC_PERIOD}, every=10)
    out = h.check(CAVITY_BOX_KE, drift, "1/2 rho U_lid^2 |Omega|")
    # no growth from period to period: the last period's peak within 1.5x the second's
    t, e = h["t"], h["total"]
    second = e[(t >= DISC_PERIOD) & (t <= 2 * DISC_PERIOD)].max()
    last = e[t >= (periods - 1) * DISC_PERIOD].max()
    assert last <= 1.5 * second, f"the energy grows from period to period: peak {last:.4g} in the last, {second:.4g} in the second ({h.path})"
    return out


def test_long_run_disc_in_cavity_short_form(stability_run):
    """disc_in_cavity (Re 100) with lmbda = 1 (10 mu; the scene's lmbda = 0 drifts faster) for
    2 revolution periods (DISC_PERIOD = 7 s, measured). Driven: total <= 1/2 rho U_lid^2 |Omega|
    (measured 0.08 of it), and no growth (``_long_disc``). Area drift <= 8% (measured 5.0%): once
    per revolution the disc is squeezed against the moving lid, where the kernel's stencil is
    truncated, and gains about 2.5% of area each pass (a known leak of the wall treatment;
    tighten the bound when it is fixed)."""
    _long_disc(stability_run, 2, 0.08)


@pytest.mark.long
def test_long_run_disc_in_cavity_ten_periods(stability_run):
    """The long form: 10 revolution periods (70 s, 14000 steps, about 70 s here). Measured: the
    per-period energy peak 0.0398, 0.0370, ..., 0.0368 (no growth); the area drift 16.2%, its
    growth per period falling from 2.8% to 0.9% (the lid squeeze, see the short form); bound 25%."""
    _long_disc(stability_run, 10, 0.25)


@pytest.mark.long
def test_long_run_valve_ten_inflow_periods(stability_run):
    """valve2d on 64 x 16 cells, dt 1e-4, 10 inflow periods (10 s, 100000 steps). Bounds:
    total <= 2 ``VALVE_BOX_KE`` (measured 0.57 of it in the first period); leaflet area drift
    <= 2% (0.06% in the first period); no growth: the last period's peak within 1.5x the
    second's. About 9 minutes here."""
    h = stability_run("valve2d", {"fluid.cells": [64, 16], "time.dt": 1e-4, "time.end": 10.0}, every=20)
    h.check(2 * VALVE_BOX_KE, 0.02, "2 x 1/2 rho U_peak^2 |Omega|")
    t, e = h["t"], h["total"]
    assert e[t >= 9.0].max() <= 1.5 * e[(t >= 1.0) & (t <= 2.0)].max(), f"the energy grows from period to period ({h.path})"
