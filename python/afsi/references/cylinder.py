"""Steady flow past Schafer and Turek's cylinder, body fitted: the reference an immersed cylinder's
drag is measured against at any Reynolds number of the steady branch.

Schafer and Turek (1996) publish the steady drag at Re 20 alone (2D-1: 5.57 to 5.59) and, at
Re 100, the periodic flow's extremes (2D-2). Between them, and for the symmetric steady flow at
Re 100 (unstable, but the flow an immersed boundary has before it sheds), this module computes
the answer: the channel 2.2 x 0.41 with the cylinder of diameter 0.1 at (0.2, 0.2) cut out,
triangulated by gmsh (edges ``near`` long on the cylinder, growing to ``far`` 0.3 away),
Taylor-Hood P2/P1 by scikit-fem, the steady Navier-Stokes equations solved by Newton's method
from Stokes flow, continued in the inflow speed (steps of at most 0.3 in the parabola's peak)
up to the one asked. The parabolic inflow of mean speed ``U``, no slip on the walls and the
cylinder, do nothing (``nu du/dn - p n = 0``) at the outflow: the benchmark's conditions, the
kinematic viscosity 1e-3, ``Re = U D / nu``. The force on the cylinder is the residual of the
momentum equations against the test functions that are 1 on the cylinder's DoFs (the
variationally consistent force, exact for the discrete solution), its coefficients
``2 F / (rho U^2 D)``.

At Re 20 it gives 5.5787 (``near`` 0.002, ``far`` 0.02: 12 seconds), against the published
5.57 to 5.59 (John 2004's reference 5.5795); the drag at Re 50 and 100 changes in the fourth
digit between ``near`` 0.002 and 0.001 (``python -m afsi.references.cylinder --re 20 50 100``)."""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np
import scipy.sparse as sp
import skfem
from skfem.helpers import ddot, div, dot, grad

__all__ = ["DIAMETER", "VISCOSITY", "channel_mesh", "steady"]

LENGTH, HEIGHT = 2.2, 0.41
CENTRE = (0.2, 0.2)
DIAMETER = 0.1
VISCOSITY = 1e-3
_MODEL = "afsi_cylinder_channel"


def channel_mesh(near: float = 0.002, far: float = 0.02) -> skfem.MeshTri:
    """The channel without the cylinder, triangles ``near`` long at the cylinder growing
    linearly to ``far`` at 0.3 from it; boundaries ``cylinder``, ``inflow``, ``outflow``,
    ``walls``."""
    from afsi.meshes.ventricle import _import_gmsh

    if not (0 < near <= far):
        raise ValueError(f"channel_mesh: need 0 < near <= far, got {near!r}, {far!r}")
    gmsh = _import_gmsh()
    started = gmsh.isInitialized()
    if not started:
        gmsh.initialize()
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add(_MODEL)
        occ = gmsh.model.occ
        box = occ.addRectangle(0.0, 0.0, 0.0, LENGTH, HEIGHT)
        disc = occ.addDisk(CENTRE[0], CENTRE[1], 0.0, DIAMETER / 2, DIAMETER / 2)
        occ.cut([(2, box)], [(2, disc)])
        occ.synchronize()
        circle = [c for _, c in gmsh.model.getEntities(1) if np.allclose(occ.getCenterOfMass(1, c)[:2], CENTRE, atol=1e-6)]
        fields = gmsh.model.mesh.field
        distance = fields.add("Distance")
        fields.setNumbers(distance, "CurvesList", circle)
        fields.setNumber(distance, "Sampling", 400)
        size = fields.add("Threshold")
        fields.setNumber(size, "InField", distance)
        for key, value in (("SizeMin", near), ("SizeMax", far), ("DistMin", 0.0), ("DistMax", 0.3)):
            fields.setNumber(size, key, value)
        fields.setAsBackgroundMesh(size)
        for key in ("Mesh.MeshSizeExtendFromBoundary", "Mesh.MeshSizeFromPoints", "Mesh.MeshSizeFromCurvature"):
            gmsh.option.setNumber(key, 0)
        gmsh.model.mesh.generate(2)
        tags, coords, _ = gmsh.model.mesh.getNodes()
        _, nodes = gmsh.model.mesh.getElementsByType(2)
    finally:
        gmsh.model.remove()
        if not started:
            gmsh.finalize()
    index = np.zeros(int(tags.max()) + 1, dtype=np.int64)
    index[tags.astype(np.int64)] = np.arange(tags.size)
    points = coords.reshape(-1, 3)[:, :2].T
    used = np.unique(index[nodes.astype(np.int64)])
    renumber = np.full(tags.size, -1, dtype=np.int64)
    renumber[used] = np.arange(used.size)
    triangles = renumber[index[nodes.astype(np.int64)]].reshape(-1, 3).T
    mesh = skfem.MeshTri(np.ascontiguousarray(points[:, used]), np.ascontiguousarray(triangles))
    r = DIAMETER / 2
    return mesh.with_boundaries(
        {
            "cylinder": lambda x: np.hypot(x[0] - CENTRE[0], x[1] - CENTRE[1]) < 1.01 * r,
            "inflow": lambda x: x[0] < 1e-9,
            "outflow": lambda x: x[0] > LENGTH - 1e-9,
            "walls": lambda x: (x[1] < 1e-9) | (x[1] > HEIGHT - 1e-9),
        }
    )


def _advect(G: Any, a: Any) -> Any:
    """``(a . grad) w`` from ``G = grad w`` (``G[i, j] = d w_i / d x_j``)."""
    return np.einsum("ij...,j...->i...", G, a)


@skfem.BilinearForm
def _viscous(u, v, w):
    return w["nu"] * ddot(grad(u), grad(v))


@skfem.BilinearForm
def _divergence(u, q, w):
    return -div(u) * q


@skfem.BilinearForm
def _linearized(du, v, w):
    W = w["w"]
    return dot(_advect(grad(du), W) + _advect(grad(W), du), v)


@skfem.LinearForm
def _convection(v, w):
    W = w["w"]
    return dot(_advect(grad(W), W), v)


def steady(reynolds: float, near: float = 0.002, far: float = 0.02, tol: float = 1e-10, max_newton: int = 25) -> dict[str, Any]:
    """The steady flow at ``reynolds`` (``U D / nu``, the mean inflow speed ``U``) on
    :func:`channel_mesh` ``(near, far)``: a dict with ``drag_coefficient``,
    ``lift_coefficient``, ``reynolds``, ``triangles``, ``unknowns`` and ``newton`` (the
    iterations of each continuation step). Newton stops when the update's 2-norm is ``tol`` of
    the velocity's; one that does not in ``max_newton`` iterations raises RuntimeError."""
    if not reynolds > 0:
        raise ValueError(f"steady: reynolds must be > 0, got {reynolds!r}")
    mesh = channel_mesh(near, far)
    ub = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementTriP2()), intorder=4)
    pb = skfem.Basis(mesh, skfem.ElementTriP1(), intorder=4)
    A = _viscous.assemble(ub, nu=VISCOSITY)
    B = _divergence.assemble(ub, pb)
    walls = np.unique(np.concatenate([ub.get_dofs(b).all() for b in ("cylinder", "inflow", "walls")]))
    rows = ub.get_dofs("inflow").all("u^1")
    y = ub.doflocs[1, rows]
    mean = reynolds * VISCOSITY / DIAMETER
    peak = 1.5 * mean
    u, p = np.zeros(ub.N), np.zeros(pb.N)
    steps = [s for s in np.arange(0.3, peak, 0.3) if s < peak - 1e-12] + [peak]
    iterations = []
    for top in steps:
        boundary = np.zeros(ub.N)
        boundary[rows] = 4.0 * top * y * (HEIGHT - y) / HEIGHT**2
        u[walls] = boundary[walls]
        converged, k = False, 0
        while not converged and k < max_newton:
            k += 1
            W = ub.interpolate(u)
            K = sp.bmat([[A + _linearized.assemble(ub, w=W), B.T], [B, None]], "csr")
            rhs = np.concatenate([_convection.assemble(ub, w=W), np.zeros(pb.N)])
            x = skfem.solve(*skfem.condense(K, rhs, x=np.concatenate([boundary, np.zeros(pb.N)]), D=walls))
            change = np.linalg.norm(x[: ub.N] - u)
            u, p = x[: ub.N], x[ub.N :]
            converged = change <= tol * np.linalg.norm(u)
        if not converged:
            raise RuntimeError(f"steady: Newton did not converge at inflow peak {top:g} in {max_newton} iterations (Re {reynolds:g})")
        iterations.append(k)
    residual = A @ u + _convection.assemble(ub, w=ub.interpolate(u)) + B.T @ p
    cylinder = ub.get_dofs("cylinder")
    force = [-float(residual[cylinder.all(c)].sum()) for c in ("u^1", "u^2")]
    scale = 2.0 / (mean**2 * DIAMETER)
    return {
        "reynolds": float(reynolds),
        "drag_coefficient": scale * force[0],
        "lift_coefficient": scale * force[1],
        "triangles": int(mesh.t.shape[1]),
        "unknowns": int(ub.N + pb.N),
        "newton": iterations,
    }


def main(argv: list[str] | None = None) -> None:
    """``python -m afsi.references.cylinder [--re 20 50 100] [--near 0.002] [--far 0.02]``:
    prints the steady drag and lift coefficients at each Reynolds number."""
    ap = argparse.ArgumentParser(prog="python -m afsi.references.cylinder", description=__doc__.split("\n\n")[0])
    ap.add_argument("--re", type=float, nargs="+", default=[20.0, 50.0, 100.0], help="Reynolds numbers U D / nu")
    ap.add_argument("--near", type=float, default=0.002, help="the triangles' edge at the cylinder")
    ap.add_argument("--far", type=float, default=0.02, help="their edge 0.3 from it and beyond")
    args = ap.parse_args(argv)
    print("Re,drag_coefficient,lift_coefficient,triangles,unknowns")
    for re in args.re:
        r = steady(re, args.near, args.far)
        print(f"{re:g},{r['drag_coefficient']:.6f},{r['lift_coefficient']:.6f},{r['triangles']},{r['unknowns']}", flush=True)


if __name__ == "__main__":
    main()
