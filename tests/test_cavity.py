"""Lid-driven cavity at Re 100 and 1000 against the centreline velocities of Ghia, Ghia & Shin (1982)."""

from __future__ import annotations

import numpy as np
import pytest

from afsi.backends.skfem import BoxFluidSpaces
from afsi.fluid import ProjectionFluid
from afsi.references import ghia1982 as ghia


def lid(x, t):
    return np.array([np.ones(x.shape[1]), np.zeros(x.shape[1])])


@pytest.mark.parametrize("scheme", ["chorin", "ipcs"])
def test_re100_centrelines_match_ghia(scheme):
    s = BoxFluidSpaces((0.0, 0.0), (1.0, 1.0), (32, 32), 2)
    bcs = {"x-": ("noslip",), "x+": ("noslip",), "y-": ("noslip",), "y+": ("velocity", lid)}
    f = ProjectionFluid(s, rho=1.0, mu=0.01, dt=0.01, bcs=bcs, scheme=scheme)
    for _ in range(1500):  # to t = 15, steady within 1e-4
        prev = f.u[0].copy()
        f.step()
    assert np.abs(f.u[0] - prev).max() / f.dt < 1e-3  # at steady state
    u = f.velocity_at(np.column_stack([np.full_like(ghia.Y, 0.5), ghia.Y]))[:, 0]
    v = f.velocity_at(np.column_stack([ghia.X, np.full_like(ghia.X, 0.5)]))[:, 1]
    # 1% of the lid velocity: the spread between well-resolved published solutions at Re 100.
    assert np.abs(u - ghia.U[100]).max() < 0.01
    assert np.abs(v - ghia.V[100]).max() < 0.01


def test_re1000_centrelines_match_ghia():
    # 48 x 48 Q2/Q1 cells, Chorin, dt 0.005 to t = 40 (8000 steps, about 15 s here).
    s = BoxFluidSpaces((0.0, 0.0), (1.0, 1.0), (48, 48), 2)
    bcs = {"x-": ("noslip",), "x+": ("noslip",), "y-": ("noslip",), "y+": ("velocity", lid)}
    f = ProjectionFluid(s, rho=1.0, mu=1e-3, dt=0.005, bcs=bcs, scheme="chorin")
    for _ in range(8000):
        f.step()
    prev = f.u[0].copy()
    f.step()
    assert np.abs(f.u[0] - prev).max() / f.dt < 1e-3  # at steady state
    u = f.velocity_at(np.column_stack([np.full_like(ghia.Y, 0.5), ghia.Y]))[:, 0]
    v = f.velocity_at(np.column_stack([ghia.X, np.full_like(ghia.X, 0.5)]))[:, 1]
    # 2% of the lid velocity: at Re 1000 the published solutions spread by about that much
    # (Ghia's 129^2 grid is itself under-resolved near the corner vortices).
    assert np.abs(u - ghia.U[1000]).max() < 0.02
    assert np.abs(v - ghia.V[1000]).max() < 0.02
