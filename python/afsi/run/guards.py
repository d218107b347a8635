"""Guards of a run: the explicit time-step limits estimated before it starts.

:func:`check_time_step` estimates two limits of the explicitly coupled scheme and compares the
scene's ``time.dt`` with them:

* elastic: ``dt_e = C_E h / c`` with ``h`` the smallest velocity-lattice spacing and ``c`` the
  fastest elastic wave speed of the solid at rest, ``c^2 = max_n lambda_max(Q(n)) / rho``
  (``Q_ik = A_iJkL n_J n_L`` the acoustic tensor of the material's tangent ``A`` at ``F = I``, with
  the volumetric penalty's ``kappa`` added, ``rho`` the fluid density: the solid carries none of
  its own). The solid's forces act on the fluid lattice, whose mass per node is ``rho h^d``: the
  scheme is a spring-mass system with frequency ``~ c / h``. ``C_E = 3.5`` is calibrated on the
  valve (c = 1095 cm/s; 256 x 64 cells, h = 0.0126 cm, ``h / c = 1.15e-5`` s): stable at 4e-5
  (3.5 h/c), unstable at 5e-5 (4.4 h/c) and 1e-4 (8.7 h/c), while 128 x 32 cells run at 1e-4
  (4.4 h/c). The limit depends on the solid's mesh and shape as well, so it is an estimate: past
  it the run is warned; past ``REFUSE`` times it, refused.
* convective: ``dt_c = CFL_MAX h / U`` with ``U`` the largest prescribed boundary velocity over
  the run (sampled) or the initial velocity, ``CFL_MAX = 1`` (explicit convection).

``time.stability_check``: ``"refuse"`` (default: warn past the estimate, refuse past ``REFUSE``
times it), ``"warn"`` (never refuse) or ``"off"``.
"""

from __future__ import annotations

import numpy as np

from afsi.errors import SceneError

__all__ = ["CHECKS", "C_ELASTIC", "CFL_MAX", "REFUSE", "check_time_step", "elastic_wave_speed", "estimated_limits"]

C_ELASTIC = 3.5
CFL_MAX = 1.0
REFUSE = 2.0
CHECKS = ("refuse", "warn", "off")


def elastic_wave_speed(solid, rho: float) -> float:
    """The fastest elastic wave speed of ``solid`` at rest in a medium of density ``rho``."""
    d = solid.dim
    fib = {k: np.asarray(v)[(0,) * (np.ndim(v) - 1)] for k, v in (solid.fibres or {}).items()}
    A = np.asarray(solid.material.tangent(np.eye(d)[None], fibres=fib or None))[0]  # (i, J, k, L)
    kappa = solid.volumetric["kappa"] if solid.volumetric else 0.0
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


def _max_boundary_speed(fluid, end: float) -> float:
    u0 = fluid.spaces.max_abs(fluid.u)
    if not fluid.driven:
        return u0
    ts = np.linspace(0.0, end, 65)
    return max([u0] + [fluid.spaces.max_abs(fluid.boundary_velocity(float(t))) for t in ts])


def estimated_limits(sim) -> list[tuple[str, float, str]]:
    """``(kind, limit, why)`` of each explicit time-step limit that applies to ``sim``."""
    f = sim.fluid
    if f is None:
        return []
    h = min(f.spaces.velocity_grid.spacing)
    limits = []
    if sim.solid is not None:
        c = elastic_wave_speed(sim.solid, f.rho)
        if c > 0:
            limits.append(("elastic", C_ELASTIC * h / c, f"elastic wave speed {c:.4g}, lattice spacing {h:.4g}"))
    U = _max_boundary_speed(f, sim.scene["time"]["end"])
    if U > 0 and f.convection:
        limits.append(("convective", CFL_MAX * h / U, f"velocity up to {U:.4g}, lattice spacing {h:.4g}"))
    return limits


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
    e = np.floor(np.log10(x)) - 1
    return float(np.floor(x / 10**e) * 10**e)
