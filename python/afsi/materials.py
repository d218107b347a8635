r"""Hyperelastic materials, each defined once by its strain-energy density Psi(F).

A material is a plain Python function ``psi(F, p, fib, m)`` that returns the strain energy per
unit reference volume for the deformation gradient ``F``; ``p`` is the dict of parameters,
``fib`` the dict of fibre/sheet directions (reference configuration) and ``m`` a small math
namespace. Everything else is derived automatically, never by hand:

* the first Piola-Kirchhoff stress ``P = dPsi/dF``, shape ``(..., d, d)``;
* the tangent ``A = dP/dF``, ``A[..., i, J, k, L] = dP_iJ / dF_kL``, shape ``(..., d, d, d, d)``
  (major symmetry ``A_iJkL = A_kLiJ`` holds by construction: both are d2Psi/dF_iJ dF_kL).

d = 2 (plane) and d = 3 are both supported; in 2D every constant that is the dimension in a
formula (``I1 - 3``, ``J^(-2/3)``) is read as ``d`` (``I1 - 2``, ``J^(-1)``).

The namespace ``m``
-------------------
``m`` offers these names, spelt and meant as in UFL: ``shape``, ``Identity(d)``, ``det``, ``tr``,
``inv``, ``transpose``, ``dot``, ``inner``, ``outer``, ``cross`` (3D), ``sym``, ``skew``, ``dev``,
``cofac``, ``as_vector``, ``as_matrix``, ``ln``, ``exp``, ``sqrt``, ``conditional``, ``gt``,
``lt``, ``ge``, ``le``, ``max_value``, ``min_value``. ``F[i, j]`` and ``f[i]`` index as in UFL.
Scalars combine with ``+ - * / **``; use ``dot`` (not ``*`` or ``@``) between tensors.

numpy back end (here): :data:`symbolic` is the namespace. ``psi`` is called once per material,
dimension and option set with symengine symbols for F, the fibre components and the parameters;
symengine differentiates the expression twice and compiles Psi, P and A (with common
subexpressions eliminated) to native code through LLVM (``symengine.Lambdify``; symengine's
``lambda`` back end is the fallback where a symengine build lacks LLVM). The compiled kernels
loop over all quadrature points; nothing runs per point in Python.

dolfinx/UFL back end (not implemented here): because the names of ``m`` are UFL's own, the UFL
module itself serves as the namespace::

    import ufl
    F = ufl.variable(ufl.Identity(d) + ufl.grad(u))
    fib = {"f": f0, "s": s0}                     # ufl vectors or Functions
    W = material.psi(F, material.params, fib, ufl)   # floats (or dolfinx Constants) in params
    P = ufl.diff(W, F)                           # and ufl.diff(P, F) or ufl.derivative for A

This is checked: with UFL 2022.2.0 (the UFL of Debian's dolfinx 0.5) every material below gives
the same Psi and P (and, in 2D, dF:A:dF) as the numpy side (``test_ufl_namespace_agrees`` in
tests/test_materials.py, skipped where UFL is not installed). Options such as ``penalty`` stay
Python strings and select a branch while ``psi`` runs; they never become symbols. Fibre vectors
are normalized to unit length on the numpy side; a UFL back end should pass unit vectors (or
normalize them, ``f / ufl.sqrt(ufl.dot(f, f))``).

Using the library
-----------------
>>> from afsi import materials
>>> mat = materials.make("neo_hookean", 3, **materials.lame(E=1.0e3, nu=0.45))
>>> P, A = mat.stress_and_tangent(F)                     # F: (..., 3, 3)       # doctest: +SKIP
>>> gu = materials.make("guccione", 3, C=2.0, bf=8.0, bt=2.0, bfs=4.0)
>>> P = gu.stress(F, fibres={"f": [1.0, 0.0, 0.0]})      # constant or (..., 3)  # doctest: +SKIP

Errors are ``ValueError`` with the name at fault: an unknown material (the valid ones are
listed), a missing, unknown or non-finite parameter (the expected ones are listed), missing
fibres, a bad shape, or ``det F <= 0`` (how many points and the first index).

Adding a material
-----------------
A new material is its energy and its parameter names, nothing more::

    from afsi import materials

    def psi_mooney_rivlin(F, p, fib, m):
        d = m.shape(F)[0]
        C = m.dot(m.transpose(F), F)
        J = m.det(F)
        I1, I2 = m.tr(C), (m.tr(C) ** 2 - m.inner(C, C)) / 2
        I1b, I2b = J ** (-2.0 / d) * I1, J ** (-4.0 / d) * I2  # at F = I: d, d (d - 1) / 2
        return (p["c1"] * (I1b - d) + p["c2"] * (I2b - d * (d - 1) / 2)
                + p["kappa"] / 2 * m.ln(J) ** 2)

    materials.define("mooney_rivlin", psi_mooney_rivlin, parameters=("c1", "c2", "kappa"))
    mat = materials.make("mooney_rivlin", 3, c1=1.0, c2=0.5, kappa=100.0)

or, equivalently, a subclass (``@materials.register`` adds it to :data:`MATERIALS`)::

    @materials.register
    class MooneyRivlin(materials.Material):
        name = "mooney_rivlin"
        parameters = ("c1", "c2", "kappa")
        psi = staticmethod(psi_mooney_rivlin)

A material that needs directions lists them in ``fibre_names`` (e.g. ``("f",)``) and reads them
as ``fib["f"]``. ``defaults`` gives defaults to parameters; ``options`` names string-valued
choices and their allowed values (the default is ``defaults[name]``). See
``examples/custom_material.py``.

The library
-----------
Below I1 = tr C, C = F^T F, J = det F, E = (C - I)/2, I1bar = J^(-2/d) I1, I4a = a.C a and
I8fs = f.C s (f, s the unit fibre and sheet directions)::

    ``neo_hookean`` (AFSI paper, Ma, Cai, Wang & Gao; compressible neo-Hookean)
        Psi = mu/2 (I1 - d) - mu ln J + lmbda/2 (ln J)^2;  P = mu (F - F^-T) + lmbda ln J F^-T.
        Parameters mu, lmbda, or E and nu (converted by :func:`lame`).
    ``neo_hookean_penalty``
        Psi = mu/2 (I1bar - d) + U(J), ``penalty`` (see :func:`volumetric`) one of
        "log": kappa/2 (ln J)^2 (default), "quadratic": kappa/2 (J - 1)^2,
        "simo_taylor": kappa/4 (J^2 - 1 - 2 ln J). Parameters mu, kappa.
    ``saint_venant_kirchhoff``
        Psi = lmbda/2 tr(E)^2 + mu tr(E^2). Parameters mu, lmbda (or E, nu).
    ``guccione`` (Guccione, McCulloch & Waldman 1991; as in Land et al. 2015, Proc. R. Soc. A
    471:20150641)
        Psi = C/2 (exp(Q) - 1) + U(J),
        Q = bf E11^2 + bt (E22^2 + E33^2 + E23^2 + E32^2) + bfs (E12^2 + E21^2 + E13^2 + E31^2),
        E_ab the Green strain in the orthonormal fibre frame (f, s, n). Because the frame is
        orthonormal, Q depends on f alone: with E11 = f.E f, |Ef|^2 = Ef.Ef and E:E,
        Q = bf E11^2 + bt (E:E - 2 |Ef|^2 + E11^2) + 2 bfs (|Ef|^2 - E11^2)
        (in 2D the same identity gives bf E11^2 + bt E22^2 + 2 bfs E12^2). Fibre "f" only; s and n
        may be passed and are ignored. U(J) as for neo_hookean_penalty with kappa (default 1000,
        i.e. kPa in Land et al.'s units; kappa = 0 switches it off) and ``penalty`` (default "log":
        kappa/2 (ln J)^2). Land et al.'s participants used incompressible or penalty formulations;
        this is the penalty one.
    ``holzapfel_ogden`` (Holzapfel & Ogden 2009, Phil. Trans. R. Soc. A 367:3445)
        Psi = a/(2b) (exp(b (I1bar - d)) - 1)
              + sum_{i=f,s} a_i/(2 b_i) (exp(b_i (I4i - 1)^2) - 1) [only where I4i > 1]
              + a_fs/(2 b_fs) (exp(b_fs I8fs^2) - 1) + U(J).
        Choice: the isotropic term uses the isochoric I1bar (so that F = I is stress-free with the
        volumetric penalty); the fibre and sheet terms use the full invariants I4f, I4s, I8fs, as
        is usual for nearly incompressible myocardium (an isochoric split of the anisotropic terms
        is known to give non-physical responses: Sansour 2008, Helfenstein et al. 2010). The switch
        "only where I4i > 1" is a sharp ``conditional``: the energy and P are continuous across
        I4i = 1 (the term and its slope vanish there from both sides); the tangent jumps there by
        4 a_i (F a x a) x (F a x a) (a = f or s), as in the original model.
        Fibres "f" and "s" (orthonormal, for F = I to be stress-free: I8fs = f.s there).
        Parameters a, b, a_f, b_f, a_s, b_s, a_fs, b_fs, kappa; ``penalty`` as above (default
        "log").
    ``valve_fibre`` (the AFSI paper's fibre-reinforced valve leaflet model)
        Psi = C0/2 (I1bar - d) + C1 (exp(I4fbar - 1) - I4fbar) + kappa_s/2 (1/2 (J^2 - 1) - ln J),
        I4fbar = J^(-2/d) f.C f. In 2D, d = 2 replaces the 3 of I1bar - 3 (and of J^(-2/3)). The
        fibre term acts in tension and compression (no switch) and has zero slope at I4fbar = 1,
        so F = I is stress-free. Fibre "f". Parameters C0, C1, kappa_s.

Cost (measured; choice of the automatic-differentiation dependency)
--------------------------------------------------------------------
``benches/materials_cost.py`` runs the ``psi_*`` functions below unchanged against three
engines and times P, and P with the tangent A, for 1e5 points, d = 3, F = I + 0.1 N(0, 1),
constant fibres, best of 5, on the project's 2-core development machine (x86_64, Python 3.11.7,
numpy 2.4.6, symengine 0.15.0, sympy 1.14.0, tensortrax 0.29.0; each engine's P and A were first
checked against symengine's to 1e-10)::

    .venv/bin/python benches/materials_cost.py --points 100000 --repeat 5

================  ================  ========  ==========  =========
engine            material          P [ms]    P+A [ms]    setup [s]
================  ================  ========  ==========  =========
symengine-llvm    neo_hookean          4.5        24.6       0.03
sympy-lambdify    neo_hookean         17.2       149.7       0.59
tensortrax        neo_hookean         48.4       327.1       0.00
symengine-llvm    guccione            10.4        38.2       0.11
sympy-lambdify    guccione            56.7       271.8       1.88
tensortrax        guccione           167.5      1195.2       0.00
symengine-llvm    holzapfel_ogden     14.7        53.4       0.12
sympy-lambdify    holzapfel_ogden     82.0       424.4       4.76
tensortrax        holzapfel_ogden    242.1       952.1       0.00
================  ================  ========  ==========  =========

(setup: the one-off tracing, differentiation and compilation of the P and the P+A kernels;
symengine's times include afsi's input checks and assembly. A second run while the machine was
shared with other jobs gave up to 2x these times, in the same order.) symengine + LLVM is 4 to 8
times faster than sympy + ``lambdify`` (numpy, cse) and 11 to 31 times faster than tensortrax
(hyper-dual numpy arrays, default chunking, serial), needs no compiler at run time (one pip
wheel, with LLVM inside), compiles in a tenth of a second, and keeps the energy a symbolic
expression: the same kind of definition that UFL's ``diff`` takes. Chosen: symengine.
At 1e5 points P+A is bound by writing the 65 MB tangent.

Sources: Land S. et al. (2015) Verification of cardiac mechanics software: benchmark problems
and solutions for testing active and passive material behaviour, Proc. R. Soc. A 471:20150641.
Holzapfel G.A., Ogden R.W. (2009) Constitutive modelling of passive myocardium, Phil. Trans. R.
Soc. A 367:3445-3475. Ma, Cai, Wang & Gao, the AFSI paper (neo-Hookean example and the valve
leaflet model). Guccione J.M., McCulloch A.D., Waldman L.K. (1991) Passive material properties
of intact ventricular myocardium determined from a cylindrical model, J. Biomech. Eng. 113:42-55.
Sansour C. (2008) Eur. J. Mech. A/Solids 27:28-39. Helfenstein J., Jabareen M., Mazza E.,
Govindjee S. (2010) Int. J. Solids Struct. 47:2056-2061.
"""

from __future__ import annotations

import functools
import math
import threading
from collections.abc import Callable, Mapping, Sequence
from typing import Any, ClassVar

import numpy as np
import symengine as se
from symengine.lib import symengine_wrapper as _se_wrapper

__all__ = [
    "MATERIALS",
    "BySubdomain",
    "Guccione",
    "HolzapfelOgden",
    "Material",
    "NeoHookean",
    "NeoHookeanPenalty",
    "PENALTIES",
    "SaintVenantKirchhoff",
    "ValveFibre",
    "define",
    "lame",
    "make",
    "psi_guccione",
    "psi_holzapfel_ogden",
    "psi_neo_hookean",
    "psi_neo_hookean_penalty",
    "psi_saint_venant_kirchhoff",
    "psi_valve_fibre",
    "register",
    "symbolic",
    "volumetric",
    "volumetric_penalty",
]

PsiFunction = Callable[[Any, Mapping[str, Any], Mapping[str, Any], Any], Any]

# --------------------------------------------------------------------------------------------
# The namespace of the numpy back end: symengine, with UFL's names.
# --------------------------------------------------------------------------------------------


def _is_matrix(a: Any) -> bool:
    return isinstance(a, se.DenseMatrix)


def _is_vector(a: Any) -> bool:
    return _is_matrix(a) and a.cols == 1


class SymbolicNamespace:
    """UFL-named tensor algebra on symengine expressions (vectors are d x 1 matrices).

    An instance, :data:`symbolic`, is the ``m`` that :class:`Material` passes to ``psi`` to
    trace it; the traced energy is differentiated and compiled (see the module docstring).
    """

    @staticmethod
    def shape(a: Any) -> tuple[int, ...]:
        """Shape as in UFL: () for a scalar, (d,) for a vector, (d, d) for a tensor."""
        if _is_vector(a):
            return (a.rows,)
        if _is_matrix(a):
            return (a.rows, a.cols)
        return ()

    @staticmethod
    def Identity(d: int) -> Any:  # noqa: N802 (UFL's name)
        return se.eye(d)

    @staticmethod
    def as_vector(items: Sequence[Any]) -> Any:
        return se.Matrix(len(items), 1, list(items))

    @staticmethod
    def as_matrix(rows: Sequence[Sequence[Any]]) -> Any:
        return se.Matrix([list(r) for r in rows])

    @staticmethod
    def transpose(a: Any) -> Any:
        return a.T

    @staticmethod
    def tr(a: Any) -> Any:
        return a.trace()

    @staticmethod
    def det(a: Any) -> Any:
        """Determinant by cofactor expansion (d = 1, 2, 3)."""
        n = a.rows
        if n == 1:
            return a[0, 0]
        if n == 2:
            return a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]
        if n == 3:
            return (
                a[0, 0] * (a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1])
                - a[0, 1] * (a[1, 0] * a[2, 2] - a[1, 2] * a[2, 0])
                + a[0, 2] * (a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0])
            )
        return a.det()

    @classmethod
    def cofac(cls, a: Any) -> Any:
        """Cofactor matrix, det(A) A^-T."""
        n = a.rows
        if n == 2:
            return se.Matrix([[a[1, 1], -a[1, 0]], [-a[0, 1], a[0, 0]]])
        if n == 3:
            c = [[None] * 3 for _ in range(3)]
            for i in range(3):
                for j in range(3):
                    i1, i2 = (i + 1) % 3, (i + 2) % 3
                    j1, j2 = (j + 1) % 3, (j + 2) % 3
                    c[i][j] = a[i1, j1] * a[i2, j2] - a[i1, j2] * a[i2, j1]
            return se.Matrix(c)
        return cls.det(a) * a.inv().T

    @classmethod
    def inv(cls, a: Any) -> Any:
        return cls.cofac(a).T / cls.det(a)

    @staticmethod
    def dot(a: Any, b: Any) -> Any:
        """UFL's dot: contraction of the last index of a with the first of b."""
        if not _is_matrix(a) or not _is_matrix(b):
            return a * b
        if _is_vector(a) and _is_vector(b):
            return (a.T * b)[0, 0]
        if _is_vector(a):
            return (a.T * b).T
        return a * b

    @staticmethod
    def inner(a: Any, b: Any) -> Any:
        """Full contraction: a.b for vectors, A:B for tensors, a*b for scalars."""
        if not _is_matrix(a):
            return a * b
        return sum(x * y for x, y in zip(list(a), list(b)))

    @staticmethod
    def outer(a: Any, b: Any) -> Any:
        return a * b.T

    @staticmethod
    def cross(a: Any, b: Any) -> Any:
        return se.Matrix(
            3,
            1,
            [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]],
        )

    @staticmethod
    def sym(a: Any) -> Any:
        return (a + a.T) / 2

    @staticmethod
    def skew(a: Any) -> Any:
        return (a - a.T) / 2

    @staticmethod
    def dev(a: Any) -> Any:
        return a - a.trace() / a.rows * se.eye(a.rows)

    ln = staticmethod(se.log)
    exp = staticmethod(se.exp)
    sqrt = staticmethod(se.sqrt)

    @staticmethod
    def gt(a: Any, b: Any) -> Any:
        return se.sympify(a) > b

    @staticmethod
    def lt(a: Any, b: Any) -> Any:
        return se.sympify(a) < b

    @staticmethod
    def ge(a: Any, b: Any) -> Any:
        return se.sympify(a) >= b

    @staticmethod
    def le(a: Any, b: Any) -> Any:
        return se.sympify(a) <= b

    @staticmethod
    def conditional(condition: Any, true_value: Any, false_value: Any) -> Any:
        return se.Piecewise((true_value, condition), (false_value, True))

    @classmethod
    def max_value(cls, a: Any, b: Any) -> Any:
        return cls.conditional(cls.gt(a, b), a, b)

    @classmethod
    def min_value(cls, a: Any, b: Any) -> Any:
        return cls.conditional(cls.lt(a, b), a, b)


#: The math namespace of the numpy back end (pass ``ufl`` itself for a UFL back end).
symbolic = SymbolicNamespace()


# --------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------


def lame(E: float, nu: float) -> dict[str, float]:
    """Lame parameters from Young's modulus E and Poisson's ratio nu (-1 < nu < 1/2).

    mu = E / (2 (1 + nu)), lmbda = E nu / ((1 + nu)(1 - 2 nu)); in 2D these are the plane-strain
    values. Returns ``{"mu": ..., "lmbda": ...}`` for ``make(name, dim, **lame(E, nu))``;
    materials with parameters mu and lmbda also take ``E=..., nu=...`` directly.
    """
    E, nu = float(E), float(nu)
    if not math.isfinite(E) or not math.isfinite(nu):
        raise ValueError(f"lame: E and nu must be finite, got E={E!r}, nu={nu!r}")
    if not -1.0 < nu < 0.5:
        raise ValueError(f"lame: Poisson's ratio nu must lie in (-1, 0.5), got {nu!r}")
    return {"mu": E / (2.0 * (1.0 + nu)), "lmbda": E * nu / ((1.0 + nu) * (1.0 - 2.0 * nu))}


#: Volumetric penalties U(J) selectable by the ``penalty`` option.
PENALTIES: tuple[str, ...] = ("log", "quadratic", "simo_taylor")


def volumetric(J: Any, kappa: Any, penalty: str, m: Any) -> Any:
    """Dilatational energy U(J) with bulk modulus kappa (U(1) = U'(1) = 0, U''(1) = kappa).

    "log": kappa/2 (ln J)^2; "quadratic": kappa/2 (J - 1)^2;
    "simo_taylor": kappa/4 (J^2 - 1 - 2 ln J).
    """
    if penalty == "log":
        return kappa / 2 * m.ln(J) ** 2
    if penalty == "quadratic":
        return kappa / 2 * (J - 1) ** 2
    if penalty == "simo_taylor":
        return kappa / 4 * (J**2 - 1 - 2 * m.ln(J))
    raise ValueError(f"unknown penalty {penalty!r} (expected one of: {', '.join(PENALTIES)})")


@functools.cache
def volumetric_penalty(kappa: float, penalty: str) -> Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """``J -> (U(J), U'(J), U''(J))`` on numpy arrays, for the penalty ``U`` of :func:`volumetric`
    (differentiated by symengine, never by hand; compiled like the materials' kernels)."""
    J = se.Symbol("J")
    U = volumetric(J, kappa, penalty, symbolic)
    dU = se.diff(U, J)
    kernel = _lambdify([J], [[U, dU, se.diff(dU, J)]])

    def evaluate(Jv: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        a = np.asarray(Jv, dtype=float)
        out = np.asarray(kernel(a.reshape(-1, 1)), dtype=float).reshape(a.size, 3)
        return out[:, 0].reshape(a.shape), out[:, 1].reshape(a.shape), out[:, 2].reshape(a.shape)

    return evaluate


# --------------------------------------------------------------------------------------------
# The energies: each written once, for any namespace m with UFL's names.
# --------------------------------------------------------------------------------------------


def psi_neo_hookean(F: Any, p: Mapping[str, Any], fib: Mapping[str, Any], m: Any) -> Any:
    """AFSI paper: mu/2 (I1 - d) - mu ln J + lmbda/2 (ln J)^2."""
    d = m.shape(F)[0]
    J = m.det(F)
    return p["mu"] / 2 * (m.inner(F, F) - d) - p["mu"] * m.ln(J) + p["lmbda"] / 2 * m.ln(J) ** 2


def psi_neo_hookean_penalty(F: Any, p: Mapping[str, Any], fib: Mapping[str, Any], m: Any) -> Any:
    """mu/2 (J^(-2/d) I1 - d) + U(J; kappa, penalty)."""
    d = m.shape(F)[0]
    J = m.det(F)
    I1bar = J ** (-2.0 / d) * m.inner(F, F)
    return p["mu"] / 2 * (I1bar - d) + volumetric(J, p["kappa"], p["penalty"], m)


def psi_saint_venant_kirchhoff(F: Any, p: Mapping[str, Any], fib: Mapping[str, Any], m: Any) -> Any:
    """lmbda/2 tr(E)^2 + mu tr(E^2), E = (F^T F - I)/2."""
    d = m.shape(F)[0]
    E = (m.dot(m.transpose(F), F) - m.Identity(d)) / 2
    return p["lmbda"] / 2 * m.tr(E) ** 2 + p["mu"] * m.inner(E, E)


def psi_guccione(F: Any, p: Mapping[str, Any], fib: Mapping[str, Any], m: Any) -> Any:
    """C/2 (exp(Q) - 1) + U(J), Q from the Green strain in the fibre frame (Land et al. 2015)."""
    d = m.shape(F)[0]
    f = fib["f"]
    E = (m.dot(m.transpose(F), F) - m.Identity(d)) / 2
    Ef = m.dot(E, f)
    E11 = m.dot(f, Ef)
    Ef2 = m.dot(Ef, Ef)  # E11^2 + E21^2 + E31^2
    EE = m.inner(E, E)  # sum of all E_ab^2 (frame independent)
    Q = p["bf"] * E11**2 + p["bt"] * (EE - 2 * Ef2 + E11**2) + 2 * p["bfs"] * (Ef2 - E11**2)
    return p["C"] / 2 * (m.exp(Q) - 1) + volumetric(m.det(F), p["kappa"], p["penalty"], m)


def psi_holzapfel_ogden(F: Any, p: Mapping[str, Any], fib: Mapping[str, Any], m: Any) -> Any:
    """Holzapfel & Ogden (2009), isochoric I1bar, full I4f, I4s, I8fs, penalty U(J)."""
    d = m.shape(F)[0]
    f, s = fib["f"], fib["s"]
    J = m.det(F)
    C = m.dot(m.transpose(F), F)
    I1bar = J ** (-2.0 / d) * m.tr(C)
    I4f = m.dot(f, m.dot(C, f))
    I4s = m.dot(s, m.dot(C, s))
    I8fs = m.dot(f, m.dot(C, s))

    def fibre(a: Any, b: Any, I4: Any) -> Any:
        return m.conditional(m.gt(I4, 1), a / (2 * b) * (m.exp(b * (I4 - 1) ** 2) - 1), 0)

    return (
        p["a"] / (2 * p["b"]) * (m.exp(p["b"] * (I1bar - d)) - 1)
        + fibre(p["a_f"], p["b_f"], I4f)
        + fibre(p["a_s"], p["b_s"], I4s)
        + p["a_fs"] / (2 * p["b_fs"]) * (m.exp(p["b_fs"] * I8fs**2) - 1)
        + volumetric(J, p["kappa"], p["penalty"], m)
    )


def psi_valve_fibre(F: Any, p: Mapping[str, Any], fib: Mapping[str, Any], m: Any) -> Any:
    """AFSI valve leaflet: C0/2 (I1bar - d) + C1 (exp(I4fbar - 1) - I4fbar) + kappa_s/2 (...)."""
    d = m.shape(F)[0]
    f = fib["f"]
    J = m.det(F)
    Jm = J ** (-2.0 / d)
    I1bar = Jm * m.inner(F, F)
    Ff = m.dot(F, f)
    I4fbar = Jm * m.dot(Ff, Ff)
    return p["C0"] / 2 * (I1bar - d) + p["C1"] * (m.exp(I4fbar - 1) - I4fbar) + p["kappa_s"] / 2 * ((J**2 - 1) / 2 - m.ln(J))


# --------------------------------------------------------------------------------------------
# Compilation: trace psi once per (psi, d, fibres, parameters, options), differentiate, compile.
# --------------------------------------------------------------------------------------------

_BACKEND = "llvm" if getattr(_se_wrapper, "have_llvm", False) else "lambda"
_KERNELS: dict[tuple[Any, ...], dict[str, Any]] = {}
_LOCK = threading.Lock()


def _lambdify(args: list[Any], exprs: list[Any]) -> Any:
    if _BACKEND == "llvm":
        return se.Lambdify(args, *exprs, backend="llvm", cse=True, opt_level=2)
    return se.Lambdify(args, *exprs, backend="lambda", cse=True)


#: From this many points on, an LLVM kernel runs in the core's parallel loop (:class:`_Pointwise`).
_PARALLEL_POINTS = 2048


class _Pointwise:
    """A material's compiled kernel (several outputs) at a batch of points: with the LLVM backend
    from :data:`_PARALLEL_POINTS` points on in the core's parallel loop over the points, through
    the kernel's C entry point (symengine's own batch loop holds the GIL and runs on one thread);
    the same function at each point, so the same values. Returns one array per output,
    ``(n,) + shape``, as the symengine call does."""

    def __init__(self, args: list[Any], exprs: list[Any]) -> None:
        import ctypes

        self._lam = _lambdify(args, exprs)
        self._shapes = [np.array(e, dtype=object).shape for e in exprs]
        self._sizes = [math.prod(shape) for shape in self._shapes]
        self._entry: tuple[Any, ...] | None = None
        entry = getattr(self._lam, "as_ctypes", None) if _BACKEND == "llvm" else None
        if entry is not None:
            fn, data = entry()  # kept: the addresses below live as long as they do
            self._entry = (fn, data, ctypes.cast(fn, ctypes.c_void_p).value, data.value or 0)

    def __call__(self, X: np.ndarray) -> list[np.ndarray]:
        if self._entry is None or X.shape[0] < _PARALLEL_POINTS:
            return list(self._lam(X))
        from afsi import core

        outs = core.pointwise(self._entry[2], self._entry[3], X, self._sizes)
        return [o.reshape((X.shape[0], *shape)) for o, shape in zip(outs, self._shapes)]


class _Traced:
    """Symbols and symbolic derivatives of one material for one dimension."""

    def __init__(
        self,
        name: str,
        psi: PsiFunction,
        dim: int,
        fibre_names: tuple[str, ...],
        numeric: tuple[str, ...],
        options: tuple[tuple[str, str], ...],
    ) -> None:
        d = dim
        self.F = [[se.Symbol(f"F_{i}{j}") for j in range(d)] for i in range(d)]
        Fm = se.Matrix(self.F)
        fib = {n: se.Matrix(d, 1, [se.Symbol(f"{n}_{i}") for i in range(d)]) for n in fibre_names}
        par: dict[str, Any] = {n: se.Symbol(f"p_{n}") for n in numeric}
        par.update(dict(options))
        try:
            W = psi(Fm, par, fib, symbolic)
        except KeyError as exc:
            raise ValueError(
                f"{name}: psi used {exc.args[0]!r}, which is neither a parameter "
                f"({', '.join(numeric) or 'none'}), an option nor a fibre "
                f"({', '.join(fibre_names) or 'none'})"
            ) from exc
        if _is_matrix(W):
            raise ValueError(f"{name}: psi must return a scalar, got a {W.rows}x{W.cols} matrix")
        self.W = se.sympify(W)
        self.J = se.sympify(symbolic.det(Fm))
        self.args = [s for row in self.F for s in row] + [c for n in fibre_names for c in list(fib[n])] + [par[n] for n in numeric]
        self.dim = d
        self._P: list[list[Any]] | None = None

    def P(self) -> list[list[Any]]:
        if self._P is None:
            d = self.dim
            self._P = [[self.W.diff(self.F[i][j]) for j in range(d)] for i in range(d)]
        return self._P

    def A(self) -> list[Any]:
        """d2Psi/dF_a dF_b for a <= b, mirrored (same expression objects) to the full table."""
        d = self.dim
        P = self.P()
        flat_F = [s for row in self.F for s in row]
        flat_P = [e for row in P for e in row]
        n = d * d
        upper = {(a, b): flat_P[a].diff(flat_F[b]) for a in range(n) for b in range(a, n)}
        full = [upper[(a, b)] if a <= b else upper[(b, a)] for a in range(n) for b in range(n)]
        r = range(d)
        return [[[[full[(i * d + J) * n + k * d + L] for L in r] for k in r] for J in r] for i in r]


def _kernel(cls: type[Material], dim: int, options: tuple[tuple[str, str], ...], what: str) -> Any:
    key = (cls.psi, dim, tuple(cls.fibre_names), tuple(cls.parameters), options)
    with _LOCK:
        entry = _KERNELS.setdefault(key, {})
        if what not in entry:
            traced = entry.get("traced")
            if traced is None:
                traced = _Traced(cls.name, cls.psi, dim, tuple(cls.fibre_names), tuple(cls.parameters), options)
                entry["traced"] = traced
            # det F comes first: the caller checks it after the (vectorized) evaluation
            if what == "energy":
                exprs = [[traced.J], [traced.W]]
            elif what == "stress":
                exprs = [[traced.J], traced.P()]
            else:  # "stress_and_tangent"
                exprs = [[traced.J], traced.P(), traced.A()]
            entry[what] = _Pointwise(traced.args, exprs)
        return entry[what]


# --------------------------------------------------------------------------------------------
# Materials
# --------------------------------------------------------------------------------------------


class Material:
    """A hyperelastic material: a strain energy ``psi`` and its parameters.

    Subclasses set the class attributes ``name``, ``parameters`` (numeric parameter names),
    ``psi`` (``staticmethod(psi(F, p, fib, m))``) and, where needed, ``fibre_names``,
    ``defaults`` (parameter or option -> default) and ``options`` (option -> allowed strings).

    Instances hold ``dim`` (2 or 3) and ``params`` (all parameters as floats, options as
    strings); P and A come from compiled symbolic derivatives of ``psi`` (module docstring).
    """

    name: ClassVar[str] = ""
    parameters: ClassVar[tuple[str, ...]] = ()
    defaults: ClassVar[Mapping[str, Any]] = {}
    options: ClassVar[Mapping[str, tuple[str, ...]]] = {}
    fibre_names: ClassVar[tuple[str, ...]] = ()
    dims: ClassVar[tuple[int, ...]] = (2, 3)
    #: each parameter's valid range: ``">0"`` (a modulus, a stiffness) or ``">=0"`` (an exponent, a
    #: penalty that may be off); parameters not named here may take any finite value
    ranges: ClassVar[Mapping[str, str]] = {}
    psi: ClassVar[Callable[..., Any]]  # a PsiFunction, held as a staticmethod

    def __init__(self, dim: int, **params: Any) -> None:
        label = self.name or type(self).__name__
        if dim not in self.dims:
            raise ValueError(f"{label}: dim must be one of {', '.join(map(str, self.dims))}, got {dim!r}")
        if not hasattr(type(self), "psi"):
            raise TypeError(f"{label}: a Material subclass must define psi")
        self.dim: int = int(dim)
        params = dict(params)
        if {"mu", "lmbda"} <= set(self.parameters) and ({"E", "nu"} & set(params)):
            if {"mu", "lmbda"} & set(params):
                raise ValueError(f"{label}: give either (mu, lmbda) or (E, nu), not both")
            missing = sorted({"E", "nu"} - set(params))
            if missing:
                raise ValueError(f"{label}: missing parameter {missing[0]!r} (E and nu go together)")
            params.update(lame(params.pop("E"), params.pop("nu")))
        expected = tuple(self.parameters) + tuple(self.options)
        unknown = [k for k in params if k not in expected]
        if unknown:
            raise ValueError(f"{label}: unknown parameter {unknown[0]!r} (expected: {', '.join(expected)})")
        values: dict[str, Any] = {}
        for key in self.parameters:
            if key in params:
                raw = params[key]
            elif key in self.defaults:
                raw = self.defaults[key]
            else:
                raise ValueError(f"{label}: missing parameter {key!r} (expected: {', '.join(expected)})")
            try:
                value = float(raw)
            except (TypeError, ValueError):
                raise ValueError(f"{label}: parameter {key!r} must be a finite number, got {raw!r}") from None
            if not math.isfinite(value):
                raise ValueError(f"{label}: parameter {key!r} must be finite, got {value!r}")
            bound = self.ranges.get(key)
            if (bound == ">0" and not value > 0) or (bound == ">=0" and not value >= 0):
                raise ValueError(f"{label}: parameter {key!r} must be {bound[:-1]} 0, got {value!r}")
            values[key] = value
        for key, allowed in self.options.items():
            choice = params.get(key, self.defaults.get(key, allowed[0]))
            if choice not in allowed:
                raise ValueError(f"{label}: option {key!r} must be one of {', '.join(allowed)}, got {choice!r}")
            values[key] = choice
        self.params: dict[str, Any] = values

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.params.items())
        return f"{type(self).__name__}(dim={self.dim}, {args})"

    # ---------------------------------------------------------------- input handling

    def _options_key(self) -> tuple[tuple[str, str], ...]:
        return tuple((k, self.params[k]) for k in self.options)

    def packed(self, batch: tuple[int, ...], fibres: Mapping[str, Any] | None = None) -> PackedInputs:
        """The kernel's input for evaluations at the same ``batch`` of points with these
        ``fibres``, packed once (checked, normalized): pass it as ``fibres`` to :meth:`stress`,
        :meth:`stress_and_tangent` or :meth:`energy`, and each call only writes ``F`` into it."""
        X, batch = self._inputs(np.broadcast_to(np.eye(self.dim), tuple(batch) + (self.dim, self.dim)), fibres)
        return PackedInputs(self, batch, X, self._parameter_values())

    def _parameter_values(self) -> tuple[float, ...]:
        return tuple(float(self.params[k]) for k in self.parameters)

    def _inputs(self, F: Any, fibres: Mapping[str, Any] | PackedInputs | None) -> tuple[np.ndarray, tuple[int, ...]]:
        """Validate F and fibres; return the kernel input (N, nargs) and the batch shape."""
        label = self.name or type(self).__name__
        d = self.dim
        F = np.asarray(F, dtype=float)
        if F.ndim < 2 or F.shape[-2:] != (d, d):
            raise ValueError(f"{label}: F must have shape (..., {d}, {d}), got {F.shape}")
        batch = F.shape[:-2]
        if isinstance(fibres, PackedInputs):
            return fibres.fill(self, F, batch), batch
        n = int(np.prod(batch, dtype=np.int64))
        nf = len(self.fibre_names)
        X = np.empty((n, d * d + nf * d + len(self.parameters)))
        X[:, : d * d] = F.reshape(n, d * d)
        tail: list[np.ndarray] = []  # constant columns, written in one pass
        if nf:
            if fibres is None:
                raise ValueError(
                    f"{label}: needs fibres {', '.join(self.fibre_names)} (pass fibres={{{', '.join(repr(k) + ': ...' for k in self.fibre_names)}}})"
                )
            missing = [k for k in self.fibre_names if k not in fibres]
            if missing:
                raise ValueError(f"{label}: missing fibre {missing[0]!r} (needs: {', '.join(self.fibre_names)})")
            vectors = [np.asarray(fibres[k], dtype=float) for k in self.fibre_names]
            constant = all(v.shape == (d,) for v in vectors)
            for a, (key, v) in enumerate(zip(self.fibre_names, vectors)):
                try:
                    np.broadcast_to(v, batch + (d,))
                except ValueError:
                    raise ValueError(f"{label}: fibre {key!r} of shape {v.shape} does not broadcast to {batch + (d,)}") from None
                norm = np.sqrt(np.einsum("...i,...i->...", v, v))
                if not (np.all(norm > 0) and np.all(np.isfinite(norm))):
                    raise ValueError(f"{label}: fibre {key!r} has zero or non-finite vectors")
                unit = v / norm[..., None]
                if constant:
                    tail.append(unit)
                else:
                    cols = slice(d * d + a * d, d * d + (a + 1) * d)
                    X[:, cols] = np.broadcast_to(unit, batch + (d,)).reshape(n, d)
        tail.append(np.array([self.params[k] for k in self.parameters], dtype=float))
        start = d * d + (0 if tail[:-1] else nf * d)
        X[:, start:] = np.concatenate(tail)
        return X, batch

    def _check_J(self, J: np.ndarray, batch: tuple[int, ...]) -> None:
        bad = ~(J.reshape(-1) > 0)
        if bad.any():
            label = self.name or type(self).__name__
            first = np.unravel_index(int(np.flatnonzero(bad)[0]), batch) if batch else ()
            raise ValueError(
                f"{label}: det F <= 0 (or not finite) at {int(bad.sum())} of {bad.size} points, first at index {tuple(int(i) for i in first)}"
            )

    # ---------------------------------------------------------------- evaluation

    def energy(self, F: Any, fibres: Mapping[str, Any] | PackedInputs | None = None) -> np.ndarray:
        """Strain energy per reference volume, shape ``F.shape[:-2]``."""
        X, batch = self._inputs(F, fibres)
        J, W = _kernel(type(self), self.dim, self._options_key(), "energy")(X)
        self._check_J(J, batch)
        return W.reshape(batch)

    def stress(self, F: Any, fibres: Mapping[str, Any] | PackedInputs | None = None) -> np.ndarray:
        """First Piola-Kirchhoff stress P = dPsi/dF, shape ``(..., d, d)``."""
        X, batch = self._inputs(F, fibres)
        J, P = _kernel(type(self), self.dim, self._options_key(), "stress")(X)
        self._check_J(J, batch)
        return P.reshape(batch + (self.dim, self.dim))

    def stress_and_tangent(self, F: Any, fibres: Mapping[str, Any] | PackedInputs | None = None) -> tuple[np.ndarray, np.ndarray]:
        """P (..., d, d) and A = dP/dF (..., d, d, d, d) from one compiled pass."""
        X, batch = self._inputs(F, fibres)
        J, P, A = _kernel(type(self), self.dim, self._options_key(), "stress_and_tangent")(X)
        self._check_J(J, batch)
        d = self.dim
        return P.reshape(batch + (d, d)), A.reshape(batch + (d, d, d, d))

    def tangent(self, F: Any, fibres: Mapping[str, Any] | PackedInputs | None = None) -> np.ndarray:
        """A[..., i, J, k, L] = dP_iJ / dF_kL, shape ``(..., d, d, d, d)``."""
        return self.stress_and_tangent(F, fibres)[1]


class PackedInputs:
    """A material's compiled-kernel input for repeated evaluations at the same points
    (:meth:`Material.packed`): the fibre and parameter columns are written once, and each
    evaluation writes only ``F`` (a solid's force every step). One buffer: not for concurrent calls."""

    __slots__ = ("X", "batch", "material", "params")

    def __init__(self, material: Material, batch: tuple[int, ...], X: np.ndarray, params: tuple[float, ...]) -> None:
        self.material, self.batch, self.X, self.params = material, batch, X, params

    def fill(self, material: Material, F: np.ndarray, batch: tuple[int, ...]) -> np.ndarray:
        label = material.name or type(material).__name__
        if material is not self.material:
            raise ValueError(f"{label}: these packed inputs are another material's")
        if batch != self.batch:
            raise ValueError(f"{label}: inputs packed for points {self.batch}, F has {batch}")
        d, X = material.dim, self.X
        params = material._parameter_values()
        if params != self.params:  # the parameters changed since packing
            X[:, X.shape[1] - len(params) :] = params
            self.params = params
        X[:, : d * d] = F.reshape(-1, d * d)
        return X


#: name -> Material subclass, for :func:`make`.
MATERIALS: dict[str, type[Material]] = {}


def register(cls: type[Material], *, replace: bool = False) -> type[Material]:
    """Add a Material subclass to :data:`MATERIALS` under ``cls.name`` (usable as decorator)."""
    if not (isinstance(cls, type) and issubclass(cls, Material)):
        raise TypeError("register expects a Material subclass")
    if not cls.name:
        raise ValueError(f"{cls.__name__}: set the class attribute name before registering")
    if not callable(getattr(cls, "psi", None)):
        raise ValueError(f"{cls.name}: psi must be a function psi(F, p, fib, m)")
    for key in cls.options:
        if key in cls.parameters:
            raise ValueError(f"{cls.name}: {key!r} is both a parameter and an option")
    old = MATERIALS.get(cls.name)
    if old is not None and old is not cls and not replace:
        raise ValueError(f"material {cls.name!r} already exists (pass replace=True to replace it)")
    MATERIALS[cls.name] = cls
    return cls


def define(
    name: str,
    psi: PsiFunction,
    parameters: Sequence[str],
    fibre_names: Sequence[str] = (),
    *,
    defaults: Mapping[str, Any] | None = None,
    options: Mapping[str, Sequence[str]] | None = None,
    ranges: Mapping[str, str] | None = None,
    replace: bool = False,
) -> type[Material]:
    """Define and register a material from its energy ``psi(F, p, fib, m)``; returns the class.
    ``ranges``: parameter -> ``">0"`` or ``">=0"`` (:attr:`Material.ranges`)."""
    if not name.isidentifier():
        raise ValueError(f"material name must be an identifier, got {name!r}")
    bad = {k: v for k, v in (ranges or {}).items() if v not in (">0", ">=0") or k not in parameters}
    if bad:
        raise ValueError(f"{name}: ranges must map parameters to '>0' or '>=0', got {bad!r}")
    cls_name = "".join(part.capitalize() for part in name.split("_")) or "Custom"
    attrs = {
        "name": name,
        "parameters": tuple(parameters),
        "fibre_names": tuple(fibre_names),
        "defaults": dict(defaults or {}),
        "options": {k: tuple(v) for k, v in (options or {}).items()},
        "ranges": dict(ranges or {}),
        "psi": staticmethod(psi),
        "__doc__": psi.__doc__ or f"Material {name!r} defined by {psi.__name__}.",
    }
    return register(type(cls_name, (Material,), attrs), replace=replace)


class BySubdomain:
    """Several materials on one mesh, each on the elements of its part (a stiff cylinder and a
    soft flag attached to it): ``parts`` is ``[(name, elements, material), ...]`` whose element
    sets cover the ``nelements`` elements once each. It evaluates like a :class:`Material` on
    arrays of ``(nelements, points, ...)``: each part's material on its elements' rows."""

    def __init__(self, parts: Sequence[tuple[str, Any, Material]], nelements: int) -> None:
        if not parts:
            raise ValueError("materials by subdomain: no part given")
        dims = {m.dim for _, _, m in parts}
        if len(dims) != 1:
            raise ValueError(f"materials by subdomain: the materials' dimensions differ ({sorted(dims)})")
        self.dim: int = dims.pop()
        count = np.zeros(nelements, dtype=np.int64)
        self.parts: list[tuple[str, np.ndarray, Material]] = []
        for name, elements, m in parts:
            el = np.asarray(elements, dtype=np.int64)
            np.add.at(count, el, 1)
            self.parts.append((name, el, m))
        if (count == 0).any():
            missing = int((count == 0).sum())
            raise ValueError(f"materials by subdomain: {missing} of {nelements} elements are in no part (the parts must cover the mesh)")
        if (count > 1).any():
            raise ValueError(f"materials by subdomain: {int((count > 1).sum())} elements are in more than one part (the parts must not overlap)")
        self.nelements = int(nelements)
        self.fibre_names: tuple[str, ...] = tuple(dict.fromkeys(k for _, _, m in self.parts for k in m.fibre_names))
        self.name = "by subdomain (" + ", ".join(f"{n}: {m.name}" for n, _, m in self.parts) + ")"

    def __repr__(self) -> str:
        return f"BySubdomain({', '.join(f'{n}={m!r}' for n, _, m in self.parts)})"

    def _rows(self, F: np.ndarray) -> None:
        if F.ndim < 3 or F.shape[0] != self.nelements:
            raise ValueError(f"materials by subdomain: F must have shape ({self.nelements}, points, d, d), one row per element; got {F.shape}")

    @staticmethod
    def _fibres_of(m: Material, fibres: Mapping[str, Any] | None, el: np.ndarray) -> dict[str, Any] | None:
        if not m.fibre_names:
            return None
        out = {}
        given: Mapping[str, Any] = fibres or {}
        for k in m.fibre_names:
            if k not in given:
                raise ValueError(f"{m.name}: missing fibre {k!r} (needs: {', '.join(m.fibre_names)})")
            v = np.asarray(given[k], dtype=np.float64)
            out[k] = v if v.ndim == 1 else v[el]  # a constant direction, or one per element row
        return out

    def packed(self, batch: tuple[int, ...], fibres: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """Each part's packed inputs (:meth:`Material.packed`) for ``batch = (nelements, points)``."""
        return {name: m.packed((len(el),) + tuple(batch[1:]), self._fibres_of(m, fibres, el)) for name, el, m in self.parts}

    def _each(self, what: str, F: Any, fibres: Mapping[str, Any] | None, tail: tuple[int, ...]) -> np.ndarray:
        F = np.asarray(F, dtype=float)
        self._rows(F)
        out = np.empty(F.shape[:-2] + tail)
        for name, el, m in self.parts:
            given = fibres.get(name) if isinstance(fibres, dict) and isinstance(fibres.get(name), PackedInputs) else self._fibres_of(m, fibres, el)
            out[el] = getattr(m, what)(F[el], fibres=given)
        return out

    def energy(self, F: Any, fibres: Mapping[str, Any] | None = None) -> np.ndarray:
        return self._each("energy", F, fibres, ())

    def stress(self, F: Any, fibres: Mapping[str, Any] | None = None) -> np.ndarray:
        return self._each("stress", F, fibres, (self.dim, self.dim))

    def tangent(self, F: Any, fibres: Mapping[str, Any] | None = None) -> np.ndarray:
        return self._each("tangent", F, fibres, (self.dim,) * 4)

    def stress_and_tangent(self, F: Any, fibres: Mapping[str, Any] | None = None) -> tuple[np.ndarray, np.ndarray]:
        return self.stress(F, fibres), self.tangent(F, fibres)


def make(name: str, dim: int, **params: Any) -> Material:
    """Construct the material ``name`` in dimension ``dim`` with ``params``."""
    try:
        cls = MATERIALS[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown material {name!r} (valid: {', '.join(sorted(MATERIALS))})") from None
    return cls(dim, **params)


# --------------------------------------------------------------------------------------------
# The library
# --------------------------------------------------------------------------------------------

_PENALTY_OPTION = {"penalty": PENALTIES}


@register
class NeoHookean(Material):
    __doc__ = "Compressible neo-Hookean (AFSI paper): " + (psi_neo_hookean.__doc__ or "")
    name = "neo_hookean"
    parameters = ("mu", "lmbda")
    ranges = {"mu": ">0"}
    psi = staticmethod(psi_neo_hookean)


@register
class NeoHookeanPenalty(Material):
    __doc__ = "Isochoric neo-Hookean with a selectable penalty: " + (psi_neo_hookean_penalty.__doc__ or "")
    name = "neo_hookean_penalty"
    parameters = ("mu", "kappa")
    ranges = {"mu": ">0", "kappa": ">=0"}
    options = _PENALTY_OPTION
    defaults = {"penalty": "log"}
    psi = staticmethod(psi_neo_hookean_penalty)


@register
class SaintVenantKirchhoff(Material):
    __doc__ = "Saint Venant-Kirchhoff: " + (psi_saint_venant_kirchhoff.__doc__ or "")
    name = "saint_venant_kirchhoff"
    parameters = ("mu", "lmbda")
    ranges = {"mu": ">0"}
    psi = staticmethod(psi_saint_venant_kirchhoff)


@register
class Guccione(Material):
    __doc__ = "Guccione transversely isotropic law: " + (psi_guccione.__doc__ or "")
    name = "guccione"
    parameters = ("C", "bf", "bt", "bfs", "kappa")
    ranges = {"C": ">0", "bf": ">=0", "bt": ">=0", "bfs": ">=0", "kappa": ">=0"}
    options = _PENALTY_OPTION
    defaults = {"kappa": 1.0e3, "penalty": "log"}
    fibre_names = ("f",)
    psi = staticmethod(psi_guccione)


@register
class HolzapfelOgden(Material):
    __doc__ = "Holzapfel-Ogden orthotropic myocardium: " + (psi_holzapfel_ogden.__doc__ or "")
    name = "holzapfel_ogden"
    parameters = ("a", "b", "a_f", "b_f", "a_s", "b_s", "a_fs", "b_fs", "kappa")
    ranges = {"a": ">0", **{k: ">=0" for k in ("b", "a_f", "b_f", "a_s", "b_s", "a_fs", "b_fs", "kappa")}}
    options = _PENALTY_OPTION
    defaults = {"penalty": "log"}
    fibre_names = ("f", "s")
    psi = staticmethod(psi_holzapfel_ogden)


@register
class ValveFibre(Material):
    __doc__ = "Fibre-reinforced valve leaflet (AFSI paper): " + (psi_valve_fibre.__doc__ or "")
    name = "valve_fibre"
    parameters = ("C0", "C1", "kappa_s")
    ranges = {"C0": ">0", "C1": ">=0", "kappa_s": ">=0"}
    fibre_names = ("f",)
    psi = staticmethod(psi_valve_fibre)
