"""Cost of automatic P = dPsi/dF and A = dP/dF per evaluation, by engine.

The energies are afsi.materials' own ``psi_*`` functions, each run unchanged against three
namespaces with UFL's names:

* ``symengine-llvm``: afsi.materials as shipped (symengine traces psi, differentiates twice,
  cse + LLVM-compiled kernel), timed through the public Material API, input checks included;
* ``sympy-lambdify``: sympy traces and differentiates the same psi, ``lambdify(modules="numpy",
  cse=True)`` turns the expressions into numpy code;
* ``tensortrax``: hyper-dual numpy arrays with trailing point axes (tensortrax.gradient and
  tensortrax.hessian(full_output=True)), no compile step.

Each engine's P and A are checked against symengine's before timing. Run::

    .venv/bin/python benches/materials_cost.py --points 100000 --repeat 5

Columns: setup (one-off tracing/differentiation/compilation for P and for P+A, seconds);
P and P+A (best of --repeat, milliseconds for all points, d = 3).
"""

from __future__ import annotations

import argparse
import platform
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from afsi import materials

HO = dict(
    a=0.059, b=8.023, a_f=18.472, b_f=16.026, a_s=2.481, b_s=11.120, a_fs=0.216, b_fs=11.436, kappa=100.0
)  # Holzapfel & Ogden (2009), kPa; kappa chosen here
CASES: list[tuple[str, dict[str, float]]] = [
    ("neo_hookean", dict(mu=1.0, lmbda=10.0)),
    ("guccione", dict(C=2.0, bf=8.0, bt=2.0, bfs=4.0, kappa=1000.0)),  # Land et al. problem 1
    ("holzapfel_ogden", HO),
]


# ------------------------------------------------------------------------- sympy namespace


def sympy_namespace() -> Any:
    import sympy as sp

    class SympyMath(materials.SymbolicNamespace):
        """materials.SymbolicNamespace with sympy's primitives."""

        @staticmethod
        def shape(a: Any) -> tuple[int, ...]:
            if isinstance(a, sp.MatrixBase):
                return (a.rows,) if a.cols == 1 else (a.rows, a.cols)
            return ()

        @staticmethod
        def Identity(d: int) -> Any:  # noqa: N802
            return sp.eye(d)

        @staticmethod
        def dot(a: Any, b: Any) -> Any:
            ma, mb = isinstance(a, sp.MatrixBase), isinstance(b, sp.MatrixBase)
            if not (ma and mb):
                return a * b
            if a.cols == 1 and b.cols == 1:
                return (a.T * b)[0, 0]
            if a.cols == 1:
                return (a.T * b).T
            return a * b

        @staticmethod
        def inner(a: Any, b: Any) -> Any:
            if not isinstance(a, sp.MatrixBase):
                return a * b
            return sum(x * y for x, y in zip(list(a), list(b)))

        @staticmethod
        def cofac(a: Any) -> Any:
            return a.adjugate().T

        ln = staticmethod(sp.log)
        exp = staticmethod(sp.exp)
        sqrt = staticmethod(sp.sqrt)

        @staticmethod
        def gt(a: Any, b: Any) -> Any:
            return sp.sympify(a) > b

        @staticmethod
        def conditional(c: Any, t: Any, f: Any) -> Any:
            return sp.Piecewise((t, c), (f, True))

    return SympyMath()


def sympy_engine(cls: type[materials.Material], params: dict[str, Any], d: int):
    import sympy as sp

    m = sympy_namespace()
    Fs = [[sp.Symbol(f"F_{i}{j}") for j in range(d)] for i in range(d)]
    fib = {n: sp.Matrix(d, 1, sp.symbols(f"{n}_0:{d}")) for n in cls.fibre_names}
    W = cls.psi(sp.Matrix(Fs), params, fib, m)
    flat = [s for r in Fs for s in r]
    args = flat + [c for n in cls.fibre_names for c in fib[n]]

    def build(with_tangent: bool) -> Callable[..., Any]:
        P = [W.diff(s) for s in flat]
        exprs = list(P)
        if with_tangent:
            n = d * d
            up = {(a, b): P[a].diff(flat[b]) for a in range(n) for b in range(a, n)}
            exprs += [up[(a, b)] if a <= b else up[(b, a)] for a in range(n) for b in range(n)]
        f = sp.lambdify(args, exprs, modules="numpy", cse=True)

        def run(F: np.ndarray, fibres: dict[str, np.ndarray]):
            cols = [F[:, i, j] for i in range(d) for j in range(d)]
            cols += [fibres[k][i] for k in cls.fibre_names for i in range(d)]
            out = f(*cols)
            N = F.shape[0]
            res = np.empty((N, len(out)))
            for k, v in enumerate(out):
                res[:, k] = v
            P_ = res[:, : d * d].reshape(N, d, d)
            if not with_tangent:
                return P_
            return P_, res[:, d * d :].reshape(N, d, d, d, d)

        return run

    return build


# ------------------------------------------------------------------------- tensortrax namespace


def tensortrax_namespace() -> Any:
    import tensortrax as tr
    import tensortrax.math as tm

    def rank(a: Any) -> int:
        if isinstance(a, tr.Tensor):
            return len(a.shape)
        if isinstance(a, np.ndarray):
            return a.ndim - 1  # constant arrays carry one trailing (broadcast) axis
        return 0

    letters = "ijkl"

    class TrMath:
        @staticmethod
        def shape(a: Any) -> tuple[int, ...]:
            return tuple(a.shape) if isinstance(a, tr.Tensor) else tuple(a.shape[:-1])

        @staticmethod
        def Identity(d: int) -> Any:  # noqa: N802
            return np.eye(d)[..., None]

        @staticmethod
        def det(a: Any) -> Any:
            return tm.linalg.det(a)

        @staticmethod
        def tr(a: Any) -> Any:
            return tm.trace(a)

        @staticmethod
        def transpose(a: Any) -> Any:
            return tm.transpose(a)

        @staticmethod
        def dot(a: Any, b: Any) -> Any:
            ra, rb = rank(a), rank(b)
            if ra == 0 or rb == 0:
                return a * b
            sa = letters[:ra]
            sb = sa[-1] + letters[ra : ra + rb - 1]
            out = sa[:-1] + sb[1:]
            return tm.einsum(f"{sa}...,{sb}...->{out}...", a, b)

        @staticmethod
        def inner(a: Any, b: Any) -> Any:
            r = rank(a)
            if r == 0:
                return a * b
            s = letters[:r]
            return tm.einsum(f"{s}...,{s}...->...", a, b)

        ln = staticmethod(tm.log)
        exp = staticmethod(tm.exp)
        sqrt = staticmethod(tm.sqrt)

        @staticmethod
        def gt(a: Any, b: Any) -> Any:
            return a > b

        @staticmethod
        def conditional(c: Any, t: Any, f: Any) -> Any:
            return tm.if_else(c, t, f)

    return TrMath()


def tensortrax_engine(cls: type[materials.Material], params: dict[str, Any], d: int):
    import tensortrax as tr

    m = tensortrax_namespace()

    def build(with_tangent: bool) -> Callable[..., Any]:
        def run(F: np.ndarray, fibres: dict[str, np.ndarray]):
            fib = {k: np.asarray(fibres[k], dtype=float).reshape(d, 1) for k in cls.fibre_names}

            def fun(Ft: Any) -> Any:
                return cls.psi(Ft, params, fib, m)

            Ft = np.moveaxis(F, 0, -1)  # (d, d, N): tensortrax wants trailing point axes
            if not with_tangent:
                return np.moveaxis(tr.gradient(fun, wrt=0, ntrax=1)(Ft), -1, 0)
            A, P, _ = tr.hessian(fun, wrt=0, ntrax=1, full_output=True)(Ft)
            return np.moveaxis(P, -1, 0), np.moveaxis(A, -1, 0)

        return run

    return build


# ------------------------------------------------------------------------- the symengine engine


def symengine_engine(cls: type[materials.Material], params: dict[str, Any], d: int):
    mat = cls(d, **params)
    materials._KERNELS.clear()  # measure the compilation, not the cache

    def build(with_tangent: bool) -> Callable[..., Any]:
        # compile now, so that setup is measured here and not in the first timed call
        F0 = np.eye(d)[None]
        f0 = {k: np.eye(d)[0] for k in cls.fibre_names}
        if with_tangent:
            mat.stress_and_tangent(F0, f0)
            return lambda F, fib: mat.stress_and_tangent(F, fib)
        mat.stress(F0, f0)
        return lambda F, fib: mat.stress(F, fib)

    return build


ENGINES = {
    "symengine-llvm": symengine_engine,
    "sympy-lambdify": sympy_engine,
    "tensortrax": tensortrax_engine,
}


def best(fn: Callable[[], Any], repeat: int) -> tuple[float, Any]:
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return min(times), out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--engines", default=",".join(ENGINES))
    ap.add_argument("--materials", default=",".join(c[0] for c in CASES))
    args = ap.parse_args()

    d, N = 3, args.points
    rng = np.random.default_rng(12345)
    F = np.eye(d) + 0.1 * rng.standard_normal((N, d, d))
    F[np.linalg.det(F) <= 0] = np.eye(d)
    fibres = {"f": np.array([1.0, 0.0, 0.0]), "s": np.array([0.0, 1.0, 0.0])}
    import symengine
    import sympy
    import tensortrax

    print(
        f"# {N} points, d = {d}, best of {args.repeat}; python {platform.python_version()}, "
        f"numpy {np.__version__}, symengine {symengine.__version__}, sympy {sympy.__version__}, "
        f"tensortrax {tensortrax.__version__}; {platform.machine()}"
    )
    print(f"{'engine':<16} {'material':<16} {'P [ms]':>9} {'P+A [ms]':>9} {'setup [s]':>9}")
    wanted = args.materials.split(",")
    for name, raw in CASES:
        if name not in wanted:
            continue
        cls = materials.MATERIALS[name]
        ref = cls(d, **raw)
        P_ref, A_ref = ref.stress_and_tangent(F[:1000], fibres)
        params = dict(ref.params)  # floats and the options' strings, as psi sees them
        for engine in args.engines.split(","):
            t0 = time.perf_counter()
            build = ENGINES[engine](cls, params, d)
            run_P = build(False)
            run_PA = build(True)
            setup = time.perf_counter() - t0
            P_chk = run_P(F[:1000], fibres)
            P2, A2 = run_PA(F[:1000], fibres)
            for got, want in ((P_chk, P_ref), (P2, P_ref), (A2, A_ref)):
                err = np.abs(got - want).max() / np.abs(want).max()
                if not err < 1e-10:
                    raise SystemExit(f"{engine} {name}: disagrees with symengine ({err:.2e})")
            tP, _ = best(lambda: run_P(F, fibres), args.repeat)
            tPA, _ = best(lambda: run_PA(F, fibres), args.repeat)
            print(f"{engine:<16} {name:<16} {1e3 * tP:9.1f} {1e3 * tPA:9.1f} {setup:9.2f}", flush=True)


if __name__ == "__main__":
    main()
