"""Spatial convergence of the fluid: Kovasznay flow (Re 40), fitted order of the velocity L2 error."""

from __future__ import annotations

import numpy as np
import skfem

from afsi.backends.skfem import BoxFluidSpaces
from afsi.fluid import ProjectionFluid

RE = 40.0
LAM = RE / 2 - np.sqrt(RE**2 / 4 + 4 * np.pi**2)


def kovasznay(x):
    e = np.exp(LAM * x[0])
    return np.array([1 - e * np.cos(2 * np.pi * x[1]), LAM / (2 * np.pi) * e * np.sin(2 * np.pi * x[1])])


@skfem.Functional
def l2_error_squared(w):
    e = kovasznay(w.x)
    return (w["u0"] - e[0]) ** 2 + (w["u1"] - e[1]) ** 2


def steady_error(n: int) -> float:
    """IPCS to steady state (its steady state is the Q2/Q1 Galerkin solution) on [-0.5, 1] x [-0.5, 1.5]."""
    s = BoxFluidSpaces((-0.5, -0.5), (1.0, 1.5), (3 * n // 2, 2 * n), 2)
    f = ProjectionFluid(s, 1.0, 1 / RE, 0.01, {face: ("velocity", lambda x, t: kovasznay(x)) for face in s.faces}, scheme="ipcs")
    f.set_velocity(kovasznay)
    for _ in range(3000):
        prev = [u.copy() for u in f.u]
        f.step()
        if max(np.abs(a - b).max() for a, b in zip(f.u, prev)) / f.dt < 1e-9:
            break
    else:
        raise AssertionError(f"no steady state on {n} cells")
    vb = s.vbasis
    return float(np.sqrt(l2_error_squared.assemble(vb, u0=vb.interpolate(s.to_basis_order(f.u[0])), u1=vb.interpolate(s.to_basis_order(f.u[1])))))


def test_kovasznay_velocity_converges_at_third_order():
    ns = [4, 8, 16]
    errors = [steady_error(n) for n in ns]
    order = -np.polyfit(np.log(ns), np.log(errors), 1)[0]
    assert order >= 2.8, (errors, order)
    assert errors[-1] < 1e-3
