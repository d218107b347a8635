#!/usr/bin/env python3
"""The ventricle's early transient by load vector and lattice: roughness, leakage, apex.

    .venv/bin/python benches/ventricle_transient.py [--cells 16 32 64] [--load adjoint mass mass_adjoint] [--end 0.02] [--dt 5e-5]
        [--set KEY=VALUE ...] [--split] [--grad-div GAMMA]

For each lattice (``fluid.cells = [n, n, n]``, ``solid.mesh.h`` 0.2 at 16^3 and 0.1 finer, so the
solid's P2 nodes are about as dense as the lattice's) and each load, ventricle3d (forward Euler,
dt 5e-5 unless ``--dt``) from rest to ``--end``, printing at four times:

* the velocity's lattice roughness (:meth:`afsi.fluid.ProjectionFluid.roughness`; white noise
  0.61, the odd-even checkerboard 1);
* the cavity's volume change (the endocardial surface's, by the divergence theorem with the field
  ``(x, y, 0) / 2``, whose flux through the base plane is zero, so the opening need not be closed)
  against the fluid that came in through the base opening (``-u_z`` integrated over the disc
  ``z = 0.5``, ``r < 0.669``, multilinear on the velocity lattice, every step): in a wall that
  lets no fluid through they are equal; the rest is fluid that passed through the wall (leakage);
* the endocardial apex's displacement and max |u|.

Loads (``coupling.load``): ``adjoint`` (the scene's), ``mass`` and ``mass_adjoint`` (the mass load
with its exact adjoint as the interpolation, :mod:`afsi.coupling`).

``--split`` adds, at the end, one more step's velocity change split into the tentative step's and
the projection's correction (each one's roughness), and the roughness after eight more pressure
corrections (the projection made nearly exact). ``--set`` takes scene overrides as ``afsi run``
does (a wider kernel, a taller box, a slower pressure ramp); ``--grad-div GAMMA`` adds an explicit
grad-div term ``-GAMMA (div u, div v)`` on the Q2 velocity (against the pointwise divergence that
the Q1 pressure does not see).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import afsi
from afsi import core
from afsi.coupling import LOADS
from afsi.errors import SimulationError, SolidError
from afsi.fluid import lattice_roughness
from afsi.scene import parse_overrides

Z_BASE, R_OPENING = 0.5, 0.669  # the scene's base plane and its endocardial radius there


class Cavity:
    """The endocardial surface's enclosed volume and the inflow through the base opening."""

    def __init__(self, sim) -> None:
        m = sim.solid.mesh.mesh
        self.nv, self.facets = m.p.shape[1], m.facets[:, m.boundaries["endocardium"]]
        n, c = self._normals(sim.fsi.X)
        outward = n[:, 0] * c[:, 0] + n[:, 1] * c[:, 1] >= 0  # away from the long axis
        cap = np.hypot(c[:, 0], c[:, 1]) < 0.05
        outward[cap] = n[cap, 2] < 0  # at the apex: down
        self.sign = np.where(outward, 1.0, -1.0)
        r = (np.arange(29) + 0.5) * R_OPENING / 29
        th = np.linspace(0.0, 2 * np.pi, 48, endpoint=False)
        R, T = np.meshgrid(r, th)
        self.points = np.stack([R.ravel() * np.cos(T.ravel()), R.ravel() * np.sin(T.ravel()), np.full(R.size, Z_BASE)], axis=1)
        self.areas = (R_OPENING / 29) * R.ravel() * (2 * np.pi / 48)
        # multilinear interpolation on the velocity lattice (the kernel "linear"), sorted once
        self.plan = core.Plan(sim.fluid.spaces.velocity_grid, "linear", self.points)
        self.v0, self.inflow = self.volume(sim.fsi.X), 0.0

    def _normals(self, X):
        a, b, c = (X[: self.nv][self.facets[k]] for k in range(3))
        return 0.5 * np.cross(b - a, c - a), (a + b + c) / 3

    def volume(self, X) -> float:
        n, c = self._normals(X)
        n = n * self.sign[:, None]
        return 0.5 * float((c[:, 0] * n[:, 0] + c[:, 1] * n[:, 1]).sum())

    def after_step(self, sim) -> None:
        uz = self.plan.interpolate(core.transpose(sim.fluid.u))[:, 2]
        self.inflow -= float((uz * self.areas).sum()) * sim.fluid.dt


def install_grad_div(sim, gamma: float) -> None:
    """Adds ``-gamma (div u^n, div v)`` to every step's load (explicit grad-div, on the Q2 velocity
    itself: sum-factorized from the 1D mass, stiffness and derivative matrices of each axis)."""
    import skfem

    spaces, d = sim.fluid.spaces, sim.fluid.spaces.dim
    deriv = []  # per axis, (phi_j, phi_i'): test j, trial i, in lattice order
    for lo, hi, n in zip(spaces.lower, spaces.upper, spaces.cells):
        basis = skfem.Basis(skfem.MeshLine(np.linspace(lo, hi, n + 1)), skfem.ElementLineP2(), intorder=4)
        order = np.argsort(np.rint((basis.doflocs[0] - lo) / ((hi - lo) / n / 2)).astype(int))
        deriv.append(skfem.BilinearForm(lambda u, v, w: u.grad[0] * v).assemble(basis).tocsr()[order][:, order])
    ax = spaces.axes
    ops = {}
    for b in range(d):  # test component
        for a in range(d):  # trial component
            ops[b, a] = core.KronOperator(
                [
                    (ax[c].Kv if c == a else ax[c].Mv) if a == b else (deriv[c] if c == a else deriv[c].T.tocsr() if c == b else ax[c].Mv)
                    for c in range(d)
                ]
            )
    spread = sim.fsi.ib.solid_to_fluid

    def solid_to_fluid(F, X=None):
        u = sim.fluid.u
        return spread(F, X) - gamma * np.stack([sum(ops[b, a].apply(u[a]) for a in range(d)) for b in range(d)])

    sim.fsi.ib.solid_to_fluid = solid_to_fluid


def decompose(sim) -> None:
    """One more step's velocity change split into the tentative step's and the projection's, and
    the roughness after eight more projections (the divergence driven down by each)."""
    f, s = sim.fluid, sim.fluid.spaces
    rho, dt, grid = f.rho, f.dt, s.velocity_grid
    F = sim.fsi.solid.force(sim.fsi.X, load=sim.fsi.load_of_time(f.t))
    rhs = s.mass(f.u) * (rho / dt) + sim.fsi.ib.solid_to_fluid(F, sim.fsi.X)
    for w, N in f._explicit_convection():
        rhs -= rho * w * N
    ustar = f._momentum.solve(rhs, f.boundary_velocity(f.t + dt))
    correction = -(dt / rho) * f._mass.solve_gradient(f._poisson.solve(-(rho / dt) * s.divergence(ustar)))
    r = {k: lattice_roughness(v, grid) for k, v in (("tentative", ustar - f.u), ("correction", correction), ("sum", ustar + correction - f.u))}
    u, div0 = f.u.copy(), float(np.linalg.norm(s.divergence(f.u)))
    for _ in range(8):
        u = u - (dt / rho) * f._mass.solve_gradient(f._poisson.solve(-(rho / dt) * s.divergence(u)))
    print(
        f"    one more step's velocity change: roughness of the tentative part {r['tentative']:.3f}, of the projection's correction "
        f"{r['correction']:.3f}, of their sum {r['sum']:.3f}; after eight more projections (|div u| {div0:.3g} -> "
        f"{float(np.linalg.norm(s.divergence(u))):.3g}) the roughness is {lattice_roughness(u, grid):.3f} (before: {f.roughness():.3f})"
    )


def run(load: str, cells: int, end: float, dt: float, overrides: dict, split: bool, grad_div: float) -> None:
    h = 0.2 if cells <= 16 else 0.1
    over = {"fluid.cells": [cells] * 3, "solid.mesh.h": h, "time.dt": dt, "time.end": end, "time.stability_check": "off"}
    sim = afsi.Simulation.from_scene("ventricle3d", {**over, "coupling.load": load, **overrides})
    if grad_div:
        install_grad_div(sim, grad_div)
    cavity = Cavity(sim)
    steps, t0 = sim.total_steps, time.perf_counter()
    for k in range(steps):
        try:
            sim.fsi.step()
        except (SimulationError, SolidError) as e:
            print(f"  {load:8s} {cells}^3: stopped at t = {sim.fluid.t:.4f}: {e}")
            return
        cavity.after_step(sim)
        if (k + 1) % max(steps // 4, 1) == 0:
            dv = cavity.volume(sim.fsi.X) - cavity.v0
            leak = 1.0 - cavity.inflow / dv if dv else 0.0
            print(
                f"  {load:8s} {cells}^3 h {h:g} t {sim.fluid.t:.4f}: roughness {sim.fluid.roughness():.3f}, cavity dV {dv:.4f} cm^3, "
                f"in through the base {cavity.inflow:.4f} ({100 * leak:.0f}% through the wall), apex dz {sim.probe_values()[2]:.5f} cm, "
                f"max |u| {np.abs(sim.fluid.u).max():.3g} ({time.perf_counter() - t0:.0f} s)",
                flush=True,
            )
    if split:
        decompose(sim)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=int, nargs="+", default=[16, 32])
    ap.add_argument("--load", nargs="+", choices=list(LOADS), default=list(LOADS))
    ap.add_argument("--end", type=float, default=0.02)
    ap.add_argument("--dt", type=float, default=5e-5)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="a scene override, as afsi run's (after the bench's own)")
    ap.add_argument("--split", action="store_true", help="at the end, split one more step's velocity change (decompose)")
    ap.add_argument("--grad-div", type=float, default=0.0, metavar="GAMMA", help="explicit grad-div of this weight in the momentum (0: none)")
    args = ap.parse_args()
    overrides = parse_overrides(args.set)
    for cells in args.cells:
        for load in args.load:
            run(load, cells, args.end, args.dt, overrides, args.split, args.grad_div)


if __name__ == "__main__":
    main()
