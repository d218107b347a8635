#!/usr/bin/env python3
"""Cost per call of the Lagrangian force operator (what the coupling calls every step) and of its
tangent (what Newton's method calls), on the solid meshes of the paper's benchmarks: the core's
element loop (afsi.core.SolidAssembly, what the scikit-fem assembler uses) side by side with the
batched numpy contraction it replaced (written out below, the same formulas).

* valve leaflets: 2D, P2 triangles (2 across the thickness, 40 along), neo-Hookean E = 5.6e7, nu = 0.4,
  tethers on the wall edges;
* Land ventricle (scene land_ventricle's mesh): 3D, P2 tetrahedra (gmsh, h = 1.5 mm, 6,001 tets),
  Guccione C = 10 kPa with the mean-dilatation penalty kappa = 1000, 10 kPa follower pressure on
  the endocardium;
* ventricle3d at the paper's resolution: the same ventricle in cm (h = 0.1, 17,958 P2 tets),
  Guccione C = 1e5, penalty kappa = 1e6 "log", endocardial pressure 1e5, base tethers 1e7.

Each figure is the best of ``--repeats`` calls at a random small deformation. The second table
splits the core's force into its parts: F (core), the material's stress P (symengine's compiled
kernel, with its input packing), the penalty U'(Jbar), the core's contraction, the follower
pressure (core; the numpy contraction it replaced, with the tethers' matrix product, beside it);
the third splits the tangent into the material's A and the core's contraction. The last times the
material kernel on the whole batch and on two halves in two Python threads (whether it releases
the GIL). Threads: RAYON_NUM_THREADS.
Usage: ``python benches/solid_force.py [--repeats N] [--skip-paper] [--no-tangent-paper]``.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import os
import time

import numpy as np
import scipy.sparse as sp

from afsi import materials, meshes
from afsi.solid import Solid

FRAME = {"f": [1.0, 0.0, 0.0], "s": [0.0, 1.0, 0.0], "n": [0.0, 0.0, 1.0]}


def best(f, repeats):
    f()
    t = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        f()
        t = min(t, time.perf_counter() - t0)
    return t


class NumpyVolume:
    """The volume terms as batched numpy contractions (the assembler's code before the core took
    them over): F, P : grad phi, A contracted twice, Nagtegaal's mean dilatation, scatters with a
    cached pattern. Surface terms and tethers are the assembler's (unchanged)."""

    def __init__(self, s: Solid) -> None:
        self.s, self.asm, self.d = s, s.assembler, s.dim
        self.dphi = np.stack([np.asarray(phi[0].grad) for phi in s.scalar.basis])
        self.dx = np.asarray(s.scalar.dx)
        self.nodes = np.asarray(s.scalar.element_dofs)
        self.V = self.dx.sum(axis=1)
        self.penalty = None if s.volumetric is None else materials.volumetric_penalty(**s.volumetric)
        self.pattern = None
        self.surfaces = {}

    def F(self, u):
        F = np.einsum("aei,ajeq->eqij", u.reshape(-1, self.d)[self.nodes], self.dphi) + np.eye(self.d)
        if not np.all(np.linalg.det(F) > 0):
            raise RuntimeError("inverted")
        return F

    def mean_dilatation(self, F, tangent):
        J = np.linalg.det(F)
        c = np.einsum("eqij,ajeq->aeqi", np.swapaxes(np.linalg.inv(F), -1, -2), self.dphi)
        Jdx = J * self.dx
        g = np.einsum("eq,aeqi->aei", Jdx, c)
        _, dU, d2U = self.penalty(Jdx.sum(axis=1) / self.V)
        if not tangent:
            return -dU[None, :, None] * g
        H = np.einsum("eq,aeqi,beqk->aibke", Jdx, c, c) - np.einsum("eq,aeqk,beqi->aibke", Jdx, c, c)
        return (d2U / self.V)[None, None, None, None, :] * np.einsum("aei,bek->aibke", g, g) + dU * H

    def scatter(self, nodes, local):
        return np.bincount((self.d * nodes[:, :, None] + np.arange(self.d)).ravel(), local.ravel(), minlength=self.s.basis.N)

    def surface_force(self, u, pressures):
        b = np.zeros(self.s.basis.N)
        if self.asm._tether is not None:
            b -= self.asm._tether @ u
        for part, p in pressures.items():
            if part not in self.surfaces:
                fb = self.s.mesh.facet_basis(part, self.s.intorder, vector=False)
                self.surfaces[part] = (
                    np.stack([np.asarray(v[0]) for v in fb.basis]),
                    np.stack([np.asarray(v[0].grad) for v in fb.basis]),
                    np.asarray(fb.dx),
                    np.asarray(fb.normals),
                    np.asarray(fb.element_dofs),
                )
            phi, dphi, dx, N, nodes = self.surfaces[part]
            F = np.einsum("afi,ajfq->fqij", u.reshape(-1, self.d)[nodes], dphi) + np.eye(self.d)
            J = np.linalg.det(F)
            nt = np.einsum("fqij,jfq->fqi", np.swapaxes(np.linalg.inv(F), -1, -2), N)
            b -= self.scatter(nodes, np.einsum("fq,fqi,afq,fq->afi", J, nt, phi, dx) * p)
        return b

    def force(self, u, pressures):
        F = self.F(u)
        P = self.s.material.stress(F, fibres=self.s.fibres or None)
        local = -np.einsum("eqij,ajeq,eq->aei", P, self.dphi, self.dx)
        if self.penalty is not None:
            local += self.mean_dilatation(F, False)
        return self.scatter(self.nodes, local) + self.surface_force(u, pressures)

    def volume_tangent(self, u):
        F = self.F(u)
        A = self.s.material.tangent(F, fibres=self.s.fibres or None)
        T = np.einsum("ajeq,eqijkl,eq->eqaikl", self.dphi, A, self.dx, optimize=True)
        local = np.einsum("eqaikl,bleq->aibke", T, self.dphi, optimize=True)
        if self.penalty is not None:
            local += self.mean_dilatation(F, True)
        d, n = self.d, self.s.basis.N
        if self.pattern is None:
            v = (d * self.nodes[:, None, :] + np.arange(d)[None, :, None]).reshape(-1, self.nodes.shape[1])
            m = v.shape[0]
            rows = np.broadcast_to(v[:, None, :], (m, m, v.shape[1])).ravel()
            cols = np.broadcast_to(v[None, :, :], (m, m, v.shape[1])).ravel()
            uniq, slot = np.unique(rows.astype(np.int64) * n + cols, return_inverse=True)
            self.pattern = (slot, np.searchsorted(uniq // n, np.arange(n + 1)), (uniq % n).astype(np.int32), len(uniq))
        slot, indptr, indices, nnz = self.pattern
        return sp.csr_matrix((np.bincount(slot, local.ravel(), minlength=nnz), indices, indptr), shape=(n, n))


def cases(skip_paper: bool):
    yield (
        "valve leaflets 2D P2",
        lambda: Solid(meshes.valve_leaflets(), materials.make("neo_hookean", 2, E=5.6e7, nu=0.4), tethers={"lower_tether": 1e8, "upper_tether": 1e8}),
        1.0,
    )
    yield (
        "land_ventricle 3D P2 (h = 1.5 mm)",
        lambda: Solid(
            meshes.ventricle(h=1.5),
            materials.make("guccione", 3, C=10.0, bf=1.0, bt=1.0, bfs=1.0, kappa=0.0),
            fibres=FRAME,
            pressures={"endocardium": 10.0},
            volumetric={"kappa": 1000.0, "penalty": "log"},
            clamped=["base"],
        ),
        1.0,
    )
    if not skip_paper:
        yield (
            "ventricle3d paper 3D P2 (h = 0.1 cm)",
            lambda: Solid(
                meshes.ventricle(h=0.1, rs_endo=0.7, rl_endo=1.7, rs_epi=1.0, rl_epi=2.0, z_base=0.5),
                materials.make("guccione", 3, C=1.0e5, bf=1.0, bt=1.0, bfs=1.0, kappa=0.0),
                fibres=FRAME,
                pressures={"endocardium": 1.0e5},
                tethers={"base": 1.0e7},
                volumetric={"kappa": 1.0e6, "penalty": "log"},
            ),
            0.1,
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--skip-paper", action="store_true", help="leave out the paper-scale ventricle (17,958 tets)")
    ap.add_argument("--no-tangent-paper", action="store_true", help="no tangent on the paper-scale ventricle (memory)")
    args = ap.parse_args()
    print(f"RAYON_NUM_THREADS={os.environ.get('RAYON_NUM_THREADS', 'unset')}", flush=True)
    main_rows, split_rows, kernel_rows, tangent_rows = [], [], [], []
    for name, make, scale in cases(args.skip_paper):
        s = make()
        ref = NumpyVolume(s)
        asm = s.assembler
        u = scale * 1e-4 * np.random.default_rng(0).standard_normal(s.basis.N)
        pressures = s.pressure_values(1.0)
        b_core, b_np = asm.force(u, pressures), ref.force(u, pressures)
        err = np.abs(b_core - b_np).max() / np.abs(b_np).max()
        t_np = best(lambda: ref.force(u, pressures), args.repeats)
        t_core = best(lambda: asm.force(u, pressures), args.repeats)
        tangent = not (args.no_tangent_paper and "paper" in name)
        rt = max(args.repeats // 3, 1)
        t_tan_np = best(lambda: ref.volume_tangent(u), rt) if tangent else np.nan
        t_tan_core = np.nan
        if tangent:  # the volume terms alone, like the numpy column
            bare = Solid(s.mesh, s.material, fibres=FRAME if s.dim == 3 else None, volumetric=s.volumetric)
            t_tan_core = best(lambda: bare.assembler.tangent(u, {}), rt)
            del bare
        main_rows.append(
            f"| {name} | {s.mesh.mesh.nelements} | {s.n_nodes} | {1e3 * t_np:.2f} | {1e3 * t_core:.2f} | {t_np / t_core:.1f} | "
            f"{1e3 * t_tan_np:.1f} | {1e3 * t_tan_core:.1f} | {t_tan_np / t_tan_core:.1f} | {err:.1e} |"
        )
        print(main_rows[-1], flush=True)
        # The core's force, part by part.
        F, jbar, _ = asm._core.kinematics(u)
        fibres = asm.fibres or None  # what the assembler hands the material (constant directions as such)
        P = s.material.stress(F, fibres=fibres)
        dU = asm._penalty(jbar)[1] if asm._penalty else None
        t_F = best(lambda: asm._core.kinematics(u), args.repeats)
        t_P = best(lambda: s.material.stress(F, fibres=fibres), args.repeats)
        t_U = best(lambda: asm._penalty(jbar), args.repeats) if dU is not None else 0.0
        t_b = best(lambda: asm._core.force(P, F, dU) if dU is not None else asm._core.force(P), args.repeats)
        t_s = best(lambda: ref.surface_force(u, pressures), args.repeats)
        t_s_core = best(
            lambda: [sf["core"].pressure_force(u, sf["phi"], sf["N"], pressures[k]) for k, sf in asm._pressure_parts.items()], args.repeats
        )
        split_rows.append(
            f"| {name} | {1e3 * t_core:.2f} | {1e3 * t_F:.2f} | {1e3 * t_P:.2f} | {1e3 * t_U:.2f} | {1e3 * t_b:.2f} | {1e3 * t_s_core:.2f} | {1e3 * t_s:.2f} |"
        )
        print(split_rows[-1], flush=True)
        # The material kernel: input packing vs the compiled kernel; one batch vs two halves in threads.
        mat = s.material
        X, _ = mat._inputs(F, fibres)
        kern = materials._kernel(type(mat), mat.dim, mat._options_key(), "stress")
        t_in = best(lambda: mat._inputs(F, fibres), args.repeats)
        t_k = best(lambda: kern(X), args.repeats)
        halves = np.array_split(X, 2)
        with concurrent.futures.ThreadPoolExecutor(2) as pool:
            t_k2 = best(lambda: list(pool.map(kern, halves)), args.repeats)
        if tangent:
            A = mat.tangent(F, fibres=fibres)
            d2U = asm._penalty(jbar)[2] if asm._penalty else None
            t_A = best(lambda: mat.tangent(F, fibres=fibres), rt)
            t_K = best(lambda: asm._core.tangent(A, F, dU, d2U) if dU is not None else asm._core.tangent(A), rt)
            tangent_rows.append(f"| {name} | {1e3 * t_tan_core:.1f} | {1e3 * t_A:.1f} | {1e3 * t_K:.1f} | {asm._core.nnz} |")
            print(tangent_rows[-1], flush=True)
            del A
        kernel_rows.append(f"| {name} | {X.shape[0]} | {1e3 * t_in:.1f} | {1e3 * t_k:.1f} | {1e3 * t_k2:.1f} |")
        print(kernel_rows[-1], flush=True)
    print()
    print("| mesh | elements | nodes | force numpy ms | force core ms | x | tangent numpy ms | tangent core ms | x | force rel. diff |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    print("\n".join(main_rows))
    print("\n(tangent: the volume terms, material and penalty, without the follower-pressure and tether parts)\n")
    print(
        "| mesh | core force ms | F (core) ms | P (material) ms | U'(Jbar) ms | contraction (core) ms | pressure (core) ms | tethers + pressure numpy ms |"
    )
    print("|---|---|---|---|---|---|---|---|")
    print("\n".join(split_rows))
    print()
    print("| mesh | core tangent ms | A (material) ms | core contraction (with penalty) ms | nnz |")
    print("|---|---|---|---|---|")
    print("\n".join(tangent_rows))
    print()
    print("| mesh | points | material input packing ms | compiled kernel, one batch ms | two halves in two threads ms |")
    print("|---|---|---|---|---|")
    print("\n".join(kernel_rows))


if __name__ == "__main__":
    main()
