"""Lid-driven cavity at Re 100 and 1000 against the centreline velocities of Ghia, Ghia & Shin (1982)."""

from __future__ import annotations

import numpy as np
import pytest

from afsi.backends.skfem import BoxFluidSpaces
from afsi.fluid import ProjectionFluid
from afsi.references import ghia1982 as ghia


def lid(x, t):
    return np.array([np.ones(x.shape[1]), np.zeros(x.shape[1])])


def centreline_errors(re, cells, dt, steps, scheme):
    """Runs the cavity to ``steps * dt``; returns max |u - Ghia| on x = 0.5, max |v - Ghia| on
    y = 0.5 and the rate of change max |du/dt| of the last step."""
    s = BoxFluidSpaces((0.0, 0.0), (1.0, 1.0), (cells, cells), 2)
    bcs = {"x-": ("noslip",), "x+": ("noslip",), "y-": ("noslip",), "y+": ("velocity", lid)}
    f = ProjectionFluid(s, rho=1.0, mu=1.0 / re, dt=dt, bcs=bcs, scheme=scheme)
    for _ in range(steps):
        prev = f.u[0].copy()
        f.step()
    rate = np.abs(f.u[0] - prev).max() / f.dt
    u = f.velocity_at(np.column_stack([np.full_like(ghia.Y, 0.5), ghia.Y]))[:, 0]
    v = f.velocity_at(np.column_stack([ghia.X, np.full_like(ghia.X, 0.5)]))[:, 1]
    return np.abs(u - ghia.U[re]).max(), np.abs(v - ghia.V[re]).max(), rate


@pytest.mark.parametrize("scheme", ["chorin", "ipcs"])
def test_re100_centrelines_match_ghia(scheme):
    du, dv, rate = centreline_errors(100, 32, 0.01, 1500, scheme)  # to t = 15
    assert rate < 1e-3  # at steady state
    # 1% of the lid velocity: the spread between well-resolved published solutions at Re 100.
    assert du < 0.01 and dv < 0.01, (du, dv)


def test_re1000_centrelines_match_ghia():
    # 48 x 48 Q2/Q1 cells, Chorin, dt 0.005 to t = 40 (8000 steps, about 15 s here).
    du, dv, rate = centreline_errors(1000, 48, 0.005, 8000, "chorin")
    assert rate < 1e-3
    # 2% of the lid velocity: at Re 1000 the published solutions spread by about that much
    # (Ghia's 129^2 grid is itself under-resolved near the corner vortices). Measured: 0.0053, 0.0147.
    assert du < 0.02 and dv < 0.02, (du, dv)
