"""Guards of a run: the time-step limits estimated before it starts.

:func:`check_time_step` estimates the limits of the scene's integrator (each integrator names
the ones it has, :attr:`afsi.integrators.Integrator.limits`) and compares ``time.dt`` with them:

* elastic (the explicit integrators ``euler`` and ``midpoint``):
  ``dt_e = C_E (h / c) sqrt(max(w / t, 1))`` with ``h`` the smallest velocity-lattice spacing,
  ``c`` the fastest elastic wave speed of the solid at rest, ``c^2 = max_n lambda_max(Q(n)) / rho``
  (``Q_ik = A_iJkL n_J n_L`` the acoustic tensor of the material's tangent ``A`` at ``F = I``, with
  the volumetric penalty's ``kappa`` added, ``rho`` the fluid density: the solid carries none of
  its own), ``w = (2/3) width h`` the kernel's effective width and ``t = 2 V / S`` the solid's
  thickness (volume over half its surface; a leaflet's thickness). A solid thicker than the
  kernel is a spring-mass system on the lattice with frequency ``~ c / h``; a thinner one loads
  fewer lattice nodes per unit stiffness, so the limit goes as ``h^1.5`` on a thin leaflet. The
  constant ``C_E = 2.8`` is calibrated on the valve (forward Euler, ib4, P2 leaflets) at two
  resolutions: 256 x 64 cells stable at 4e-5 and unstable at 4.5e-5, 128 x 32 stable at 1.1e-4
  and unstable at 1.25e-4 (the estimates: 4.1e-5 and 1.16e-4); checked at a third
  (``tests/test_guards.py``), with the default (mass) load vector; the adjoint load
  (``coupling.load``) takes ``ADJOINT_LOAD = 0.7`` of it (measured: the valve on 64 x 16 cells
  stable at 2e-4 and unstable at 2.25e-4, against 2.75e-4 and 3e-4 with the mass load; the stiff
  disc stable at 6e-4 and unstable at 7e-4, against 9e-4 and 9.5e-4), and so does the mass-adjoint
  pair (``"mass_adjoint"``; the valve on 64 x 16 cells stable at 2.25e-4 to t = 1, unstable at
  2.5e-4 within 9 steps; the estimate 2.3e-4). The limit depends on the
  solid's mesh and shape as well, so it is an estimate: past it the run is warned; past
  ``REFUSE`` times it, refused. A body whose excess mass rides on the penalty inertia's springs
  (``coupling.inertia = "penalty"``, :class:`afsi.fsi.PenaltyInertia`) takes
  ``sqrt(1 - BETA^2 / C_P^2) = 0.87`` of it: the springs' stiffness shares the explicit budget.
* penalty (the explicit integrators, for a held or driven body, :mod:`afsi.bodies`):
  ``dt_p = C_P sqrt(rho / kappa)``, ``kappa`` the penalty's stiffness per unit area (volume): the
  body's nodes and the fluid they carry are a mass ``rho`` per unit area on a spring ``kappa``,
  whose forward Euler step has the limit ``~ 2 / omega``. ``C_P = 1.8`` is measured on
  cylinder_2d1 (forward Euler, ib4, adjoint load): kappa 1e6 on 110 x 20 cells stable at 1e-3 and
  unstable at 2e-3, on 220 x 41 stable at 1.5e-3; kappa 1e5 on 110 x 20 stable at 6e-3 and
  unstable at 8e-3 (``tests/test_bodies.py`` checks the two sides). The semi-implicit
  integrator takes the penalty's tangent implicitly and has no such limit.
* convective (every integrator: the convection is explicit): ``dt_c = CFL_MAX h / U`` with ``U``
  the largest prescribed boundary velocity over the run (sampled) or the initial velocity,
  ``CFL_MAX = 1``; with the AB3 convection (``fluid.convection_scheme = "ab3"``)
  ``dt_c = CFL_AB3 h / (d U)``, ``CFL_AB3 = 0.34`` (its interval on the imaginary axis, 0.72, over
  the 1D Q2 convection operator's largest eigenvalue, 2.12 U / h; docs/numerics.md, "The fluid"), ``d U``
  bounding ``|u| + |v| (+ |w|)``: on cylinder_2d2's 110 x 20 cells the estimate is 1.13e-3, and
  2e-3 diverges at t = 0.17 where 1e-3 runs. The only limits of ``semi_implicit``.

``time.stability_check``: ``"refuse"`` (default: warn past the estimate, refuse past ``REFUSE``
times it), ``"warn"`` (never refuse) or ``"off"``.

``time.dt = "auto"`` (:func:`auto_step`): the step is ``AUTO_SAFETY = 0.8`` times the smallest
of the integrator's estimated limits, rounded down to two significant digits, so that refining the
lattice or stiffening a body changes the step with it; ``--plan`` prints the step and why.
"""

from __future__ import annotations

import numpy as np

from afsi import core
from afsi.errors import SceneError

__all__ = [
    "ADJOINT_LOAD",
    "AUTO_SAFETY",
    "CHECKS",
    "C_ELASTIC",
    "C_PENALTY",
    "CFL_AB3",
    "CFL_MAX",
    "REFUSE",
    "auto_step",
    "check_time_step",
    "loaded_elastic_limits",
    "loaded_wave_speed",
    "elastic_limit",
    "elastic_wave_speed",
    "estimated_limits",
    "penalty_limit",
    "thickness",
]

C_ELASTIC = 2.8
C_PENALTY = 1.8
ADJOINT_LOAD = 0.7
CFL_MAX = 1.0
CFL_AB3 = 0.34
REFUSE = 2.0
AUTO_SAFETY = 0.8
CHECKS = ("refuse", "warn", "off")


def elastic_wave_speed(solid, rho: float) -> float:
    """The fastest elastic wave speed of ``solid`` at rest in a medium of density ``rho`` (of its
    stiffest material, for materials by subdomain)."""
    d = solid.dim
    fib = {k: np.asarray(v)[(0,) * (np.ndim(v) - 1)] for k, v in (solid.fibres or {}).items()}
    kappa = solid.volumetric["kappa"] if solid.volumetric else 0.0
    mats = [m for _, _, m in solid.material.parts] if hasattr(solid.material, "parts") else [solid.material]
    return max(_wave_speed(m, {k: fib[k] for k in m.fibre_names} or None, kappa, d, rho) for m in mats)


def _wave_speed(material, fib, kappa: float, d: int, rho: float) -> float:
    A = np.asarray(material.tangent(np.eye(d)[None], fibres=fib))[0]  # (i, J, k, L)
    fib = fib or {}
    # directions: the axes, the diagonals and the fibres
    dirs = [np.eye(d)[i] for i in range(d)] + [np.ones(d) / np.sqrt(d)]
    dirs += [np.asarray(v, dtype=float) / np.linalg.norm(v) for v in fib.values()]
    rng = np.random.default_rng(0)
    dirs += list(rng.normal(size=(16, d)))
    best = 0.0
    for n in dirs:
        n = n / np.linalg.norm(n)
        Q = np.einsum("iJkL,J,L->ik", A, n, n) + kappa * np.outer(n, n)
        best = max(best, float(np.linalg.eigvalsh(0.5 * (Q + Q.T)).max()))
    return float(np.sqrt(max(best, 0.0) / rho))


def thickness(solid) -> float:
    """``2 V / S``: the solid's volume (area in 2D) over half its boundary's measure, from its
    reference mesh's vertices (a thin plate's thickness; a disc's radius)."""
    m = solid.mesh.mesh
    p = m.p.T
    f = m.facets[:, m.boundary_facets()]
    if m.dim() == 2:
        S = float(np.linalg.norm(p[f[1]] - p[f[0]], axis=1).sum())
    else:
        a, b, c = p[f[0]], p[f[1]], p[f[2]]
        S = 0.5 * float(np.linalg.norm(np.cross(b - a, c - a), axis=1).sum())
        if f.shape[0] == 4:  # quadrilateral faces: the other half
            S += 0.5 * float(np.linalg.norm(np.cross(c - a, p[f[3]] - a), axis=1).sum())
    return 2.0 * solid.volume(np.zeros(solid.n_nodes * solid.dim)) / S


def elastic_limit(solid, spacing: float, kernel: str, rho: float, c: float | None = None) -> tuple[float, str]:
    """The explicit integrators' elastic limit ``C_E (h / c) sqrt(max(w / t, 1))`` and why
    (``c``: the wave speed, by default :func:`elastic_wave_speed` at rest)."""
    c = elastic_wave_speed(solid, rho) if c is None else c
    if c <= 0:
        return float("inf"), "no elastic waves"
    w = 2.0 / 3.0 * core.kernel_width(kernel) * spacing
    t = thickness(solid)
    limit = C_ELASTIC * spacing / c * np.sqrt(max(w / t, 1.0))
    return float(limit), f"elastic wave speed {c:.4g}, lattice spacing {spacing:.4g}, solid thickness {t:.3g}, kernel width {w:.3g}"


def loaded_wave_speed(solid, u, rho: float, width: float) -> float:
    """The fastest elastic wave speed of ``solid`` at displacement ``u``, as the lattice sees it:
    at each quadrature point the largest eigenvalue of the spatial acoustic tensor
    ``Q_ik = A_iJkL F_jJ F_lL n_j n_l / J`` (over the directions of :func:`elastic_wave_speed`,
    the fibres where the deformation has taken them),
    with the volumetric penalty's ``kappa`` added, averaged over each element, then over the
    elements whose (reference) centroids lie within ``width`` (the kernel's effective width) of
    each element's, and the largest such average. A material that stiffens under load (the
    exponential laws of the myocardium) has a smaller elastic limit loaded than at rest, and one
    stiff quadrature point does not set it: the kernel spreads a node's force over its width."""
    from scipy.spatial import cKDTree

    d = solid.dim
    F = np.asarray(solid.deformation_gradient(np.asarray(u, dtype=float).ravel()))  # (nel, nqp, d, d)
    A = np.asarray(solid.material.tangent(F, fibres=solid.fibres or None))
    J = np.linalg.det(F)
    dirs = [np.eye(d)[i] for i in range(d)] + [np.ones(d) / np.sqrt(d)] + list(np.random.default_rng(0).normal(size=(16, d)))
    dirs = [np.broadcast_to(n / np.linalg.norm(n), F.shape[:2] + (d,)) for n in dirs]
    for f0 in (solid.fibres or {}).values():  # the fibres where they are now, F f0
        n = np.einsum("eqiJ,eqJ->eqi", F, np.broadcast_to(f0, F.shape[:2] + (d,)))
        dirs.append(n / np.linalg.norm(n, axis=-1, keepdims=True))
    best = np.zeros(F.shape[:2])
    for n in dirs:
        Fn = np.einsum("eqjJ,eqj->eqJ", F, n)  # F^T n
        Q = np.einsum("eqiJkL,eqJ,eqL->eqik", A, Fn, Fn) / J[..., None, None]
        best = np.maximum(best, np.linalg.eigvalsh(0.5 * (Q + np.swapaxes(Q, -1, -2)))[..., -1])
    kappa = solid.volumetric["kappa"] if solid.volumetric else 0.0
    c2 = np.maximum(best, 0.0).mean(axis=1) + kappa  # per element
    m = solid.mesh.mesh
    centroids = m.p[:, m.t].mean(axis=1).T
    near = cKDTree(centroids).query_ball_point(centroids, width)
    return float(np.sqrt(max(c2[i].mean() for i in near) / rho))


def loaded_elastic_limits(sim) -> list[tuple[float, str]]:
    """The explicit integrators' elastic limit of each body at its present state,
    :func:`elastic_limit` with the wave speed :func:`loaded_wave_speed`, and why (an inverted
    element's message names it; the estimate before the run is at rest)."""
    if sim.fsi is None or "elastic" not in sim.fsi.stepper.limits:
        return []
    f, ib = sim.fluid, sim.fsi.ib
    h = min(f.spaces.velocity_grid.spacing)
    w = 2.0 / 3.0 * core.kernel_width(ib.kernel) * h
    out = []
    X = np.asarray(sim.fsi.X)
    for name, body in _elastic_bodies(sim.solid):
        x = X if name is None else X[sim.solid.slice(name)]
        c = loaded_wave_speed(body, x - body.X, f.rho, w)
        limit = elastic_limit(body, h, ib.kernel, f.rho, c)[0] * _load_factor(ib.load)
        text = f"wave speed {c:.4g}, {c / elastic_wave_speed(body, f.rho):.2g}x its value at rest, averaged over the kernel's width {w:.3g}"
        out.append((float(limit), text if name is None else f"body {name}: {text}"))
    return out


def _load_factor(load: str | None) -> float:
    """What the load vector does to the elastic limit: ``ADJOINT_LOAD`` for the adjoint load and
    the mass-adjoint pair, 1 for the mass load."""
    return ADJOINT_LOAD if load in ("adjoint", "mass_adjoint") else 1.0


def penalty_limit(kappa: float, rho: float) -> float:
    """The explicit integrators' limit ``C_P sqrt(rho / kappa)`` of a body held or driven by a
    penalty of stiffness ``kappa`` per unit area (volume) in a fluid of density ``rho``."""
    return float(C_PENALTY * np.sqrt(rho / kappa))


def _elastic_bodies(solid) -> list:
    """``(name, body)`` of each body with a material (name None for a plain solid)."""
    from afsi.bodies import Bodies

    if isinstance(solid, Bodies):
        return [(m.name, m.body) for m in solid.members if m.body.material is not None]
    return [(None, solid)]


def _penalties(solid) -> list:
    from afsi.bodies import Bodies, Penalty

    return [(m.name, m.hold.kappa) for m in solid.members if isinstance(m.hold, Penalty)] if isinstance(solid, Bodies) else []


def _springs_factor() -> float:
    """What the penalty inertia's springs (:class:`afsi.fsi.PenaltyInertia`, a stiffness of at
    most ``BETA^2 rho_f / dt^2`` per unit area on the nodes) leave of the elastic limit: the two
    stiffnesses share the explicit budget ``(C_P / dt)^2 rho_f``."""
    from afsi.fsi import PenaltyInertia

    return float(np.sqrt(1.0 - PenaltyInertia.BETA**2 / C_PENALTY**2))


def _has_copies(sim, name: str | None) -> bool:
    """Whether body ``name`` (None: the one solid) has nodes on the penalty inertia's springs."""
    p = sim.fsi.penalty
    if p is None:
        return False
    if name is None:
        return bool(p.nodes.size)
    rows = sim.solid.slice(name)
    return bool(((p.nodes >= rows.start) & (p.nodes < rows.stop)).any())


def _max_boundary_speed(fluid, end: float) -> float:
    u0 = fluid.spaces.max_abs(fluid.u)
    if not fluid.driven:
        return u0
    ts = np.linspace(0.0, end, 65)
    return max([u0] + [fluid.spaces.max_abs(fluid.boundary_velocity(float(t))) for t in ts])


def estimated_limits(sim, integrator: str | None = None) -> list[tuple[str, float, str]]:
    """``(kind, limit, why)`` of each time-step limit that applies to ``sim`` under its integrator,
    or under the one named ``integrator`` (``--plan`` shows the explicit and the semi-implicit
    ones side by side)."""
    from afsi.integrators import INTEGRATORS

    f = sim.fluid
    if f is None:
        return []
    h = min(f.spaces.velocity_grid.spacing)
    limits = []
    kinds = INTEGRATORS[integrator].limits if integrator is not None else sim.fsi.stepper.limits if sim.fsi is not None else ()
    if sim.fsi is not None and "elastic" in kinds:
        for name, body in _elastic_bodies(sim.solid):
            limit, why = elastic_limit(body, h, sim.fsi.ib.kernel, f.rho)
            if _load_factor(sim.fsi.ib.load) != 1.0:
                limit, why = _load_factor(sim.fsi.ib.load) * limit, f"{why}, {sim.fsi.ib.load.replace('_', '-')} load"
            if _has_copies(sim, name):  # the springs take a share of the explicit limit
                limit, why = _springs_factor() * limit, f"{why}, the penalty inertia's springs"
            if np.isfinite(limit):
                limits.append(("elastic", limit, why if name is None else f"body {name}: {why}"))
        for name, kappa in _penalties(sim.solid):
            limits.append(
                ("penalty", penalty_limit(kappa, f.rho), f"body {name} held or driven by a penalty of kappa {kappa:g}, fluid density {f.rho:g}")
            )
    U = _max_boundary_speed(f, sim.scene["time"]["end"])
    if U > 0 and f.convection:
        if f.convection_scheme == "ab3":  # |u| + |v| (+ |w|) up to d U
            d = f.spaces.dim
            why = f"third-order Adams-Bashforth: dt (|u| + |v|{' + |w|' if d == 3 else ''}) / h < {CFL_AB3:g}, velocity up to {U:.4g} a component"
            limits.append(("convective", CFL_AB3 * h / (d * U), f"{why}, lattice spacing {h:.4g}"))
        else:
            limits.append(("convective", CFL_MAX * h / U, f"velocity up to {U:.4g}, lattice spacing {h:.4g}"))
    return limits


def auto_step(sim) -> tuple[float, str]:
    """``time.dt = "auto"``: ``AUTO_SAFETY`` times the smallest of :func:`estimated_limits`
    (rounded down to two significant digits), and why; a :class:`SceneError` where no limit
    applies (a closed box with no prescribed velocity under ``semi_implicit``: its flow's speed
    is not known before the run)."""
    limits = estimated_limits(sim)
    if not limits:
        raise SceneError(
            'time.dt = "auto": no estimated time-step limit applies to this scene (its integrator has only the convective '
            "limit, and no prescribed or initial velocity bounds the flow); set time.dt"
        )
    kind, limit, _ = min(limits, key=lambda k: k[1])
    dt = min(_round_down(AUTO_SAFETY * limit), float(sim.scene["time"]["end"]) or np.inf)
    return dt, f'time.dt = "auto": {dt:g}, {AUTO_SAFETY:g} x the estimated {kind} limit {limit:.3g}'


def check_time_step(sim) -> tuple[list[str], str | None]:
    """``(warnings, refusal)`` for the run of ``sim`` (a :class:`afsi.run.Simulation`):
    lines to print, and the message of a refusal (None: the run may go on)."""
    mode = sim.scene["time"].get("stability_check", "refuse")
    if mode not in CHECKS:
        raise SceneError(f"time.stability_check: expected one of {', '.join(CHECKS)}, got {mode!r}")
    if mode == "off" or sim.fluid is None:
        return [], None
    dt = sim.fluid.dt
    warnings, refusal = [], None
    for kind, limit, why in estimated_limits(sim):
        if dt <= limit:
            continue
        text = (
            f"time.dt = {dt:g} is {dt / limit:.2g}x the estimated {kind} stability limit {limit:.3g} ({why}); "
            f"suggested time.dt <= {_round_down(limit):g}"
        )
        if mode == "refuse" and dt > REFUSE * limit and refusal is None:
            refusal = text + f'. Refused (more than {REFUSE:g}x the estimate): set time.dt, or time.stability_check = "warn" to run anyway'
        else:
            warnings.append(f"warning: {text}")
    return warnings, refusal


def _round_down(x: float) -> float:
    """``x`` rounded down to two significant digits."""
    e = int(np.floor(np.log10(x))) - 1
    return float(f"{int(np.floor(x / 10.0**e))}e{e}")  # a clean decimal (no 2.6000000000000003e-4)
