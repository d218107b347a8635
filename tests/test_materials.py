"""afsi.materials: P and A derived from Psi, checked against finite differences, closed forms,
independent numpy evaluations of each energy, objectivity, and the error messages."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from afsi import materials

ROOT = Path(__file__).resolve().parents[1]

HO = dict(
    a=0.059, b=8.023, a_f=18.472, b_f=16.026, a_s=2.481, b_s=11.120, a_fs=0.216, b_fs=11.436, kappa=20.0
)  # Holzapfel & Ogden (2009) fit (kPa); kappa ours
CASES = {
    "neo_hookean": dict(mu=1.3, lmbda=2.1),
    "neo_hookean_penalty": dict(mu=1.1, kappa=7.0, penalty="simo_taylor"),
    "saint_venant_kirchhoff": dict(mu=1.2, lmbda=0.8),
    "guccione": dict(C=2.0, bf=8.0, bt=2.0, bfs=4.0, kappa=50.0),
    "holzapfel_ogden": HO,
    "valve_fibre": dict(C0=1.5, C1=0.7, kappa_s=12.0),
}
PARAMS = [(name, d) for name in CASES for d in (2, 3)]


# ------------------------------------------------------------------------------ helpers


def random_rotation(rng: np.random.Generator, d: int) -> np.ndarray:
    Q, R = np.linalg.qr(rng.standard_normal((d, d)))
    Q = Q * np.sign(np.diag(R))
    if np.linalg.det(Q) < 0:
        Q[:, 0] = -Q[:, 0]
    return Q


def random_F(rng: np.random.Generator, d: int, n: int, scale: float = 0.2) -> np.ndarray:
    F = np.eye(d) + scale * rng.standard_normal((n, d, d))
    while True:
        bad = np.linalg.det(F) < 0.3
        if not bad.any():
            return F
        F[bad] = np.eye(d) + scale * rng.standard_normal((int(bad.sum()), d, d))


def frame(rng: np.random.Generator, d: int) -> dict[str, np.ndarray]:
    """A random orthonormal fibre frame f, s (, n)."""
    R = random_rotation(rng, d)
    return dict(zip("fsn", R.T))


def fd_stress(mat: materials.Material, F: np.ndarray, fib, h: float = 1e-6) -> np.ndarray:
    """Central differences of Psi w.r.t. each F_kL, at each of the points F (n, d, d)."""
    n, d = F.shape[0], mat.dim
    E = np.eye(d * d).reshape(d * d, d, d)
    Fp = F[:, None] + h * E[None]
    Fm = F[:, None] - h * E[None]
    W = (mat.energy(Fp, fib) - mat.energy(Fm, fib)) / (2 * h)
    return W.reshape(n, d, d)


def fd_tangent(mat: materials.Material, F: np.ndarray, fib, h: float = 1e-6) -> np.ndarray:
    n, d = F.shape[0], mat.dim
    E = np.eye(d * d).reshape(d * d, d, d)
    Pp = mat.stress(F[:, None] + h * E[None], fib)
    Pm = mat.stress(F[:, None] - h * E[None], fib)
    dP = (Pp - Pm) / (2 * h)  # (n, kL, i, J)
    return np.moveaxis(dP.reshape(n, d, d, d, d), (1, 2), (3, 4))


def rel_err(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-300))


def reference_energy(name: str, d: int, p: dict, F: np.ndarray, fib: dict) -> np.ndarray:
    """Each Psi written out directly in numpy, independently of afsi.materials."""
    C = np.einsum("...ki,...kj->...ij", F, F)
    J = np.linalg.det(F)
    I1 = np.trace(C, axis1=-2, axis2=-1)
    E = (C - np.eye(d)) / 2

    def U(kappa, kind="log"):
        return {
            "log": kappa / 2 * np.log(J) ** 2,
            "quadratic": kappa / 2 * (J - 1) ** 2,
            "simo_taylor": kappa / 4 * (J**2 - 1 - 2 * np.log(J)),
        }[kind]

    if name == "neo_hookean":
        return p["mu"] / 2 * (I1 - d) - p["mu"] * np.log(J) + p["lmbda"] / 2 * np.log(J) ** 2
    if name == "neo_hookean_penalty":
        return p["mu"] / 2 * (J ** (-2 / d) * I1 - d) + U(p["kappa"], p.get("penalty", "log"))
    if name == "saint_venant_kirchhoff":
        trE = np.trace(E, axis1=-2, axis2=-1)
        return p["lmbda"] / 2 * trE**2 + p["mu"] * np.einsum("...ij,...ij->...", E, E)
    if name == "guccione":
        R = np.stack([fib[k] for k in "fsn"[:d]], axis=-1)  # columns f, s, n
        Ep = np.einsum("ai,...ab,bj->...ij", R, E, R)  # Green strain in the fibre frame
        Q = p["bf"] * Ep[..., 0, 0] ** 2
        Q = Q + p["bt"] * sum(Ep[..., a, b] ** 2 for a in range(1, d) for b in range(1, d))
        Q = Q + p["bfs"] * sum(Ep[..., 0, b] ** 2 + Ep[..., b, 0] ** 2 for b in range(1, d))
        return p["C"] / 2 * (np.exp(Q) - 1) + U(p.get("kappa", 1e3))
    if name == "holzapfel_ogden":
        f, s = fib["f"], fib["s"]
        I4f = np.einsum("i,...ij,j->...", f, C, f)
        I4s = np.einsum("i,...ij,j->...", s, C, s)
        I8 = np.einsum("i,...ij,j->...", f, C, s)
        W = p["a"] / (2 * p["b"]) * (np.exp(p["b"] * (J ** (-2 / d) * I1 - d)) - 1)
        for a, b, I4 in ((p["a_f"], p["b_f"], I4f), (p["a_s"], p["b_s"], I4s)):
            W = W + np.where(I4 > 1, a / (2 * b) * (np.exp(b * (I4 - 1) ** 2) - 1), 0.0)
        W = W + p["a_fs"] / (2 * p["b_fs"]) * (np.exp(p["b_fs"] * I8**2) - 1)
        return W + U(p["kappa"])
    if name == "valve_fibre":
        f = fib["f"]
        I4b = J ** (-2 / d) * np.einsum("i,...ij,j->...", f, C, f)
        return p["C0"] / 2 * (J ** (-2 / d) * I1 - d) + p["C1"] * (np.exp(I4b - 1) - I4b) + p["kappa_s"] / 2 * ((J**2 - 1) / 2 - np.log(J))
    raise AssertionError(name)


# ------------------------------------------------------------------------------ derivatives


@pytest.mark.parametrize("name,d", PARAMS)
def test_energy_matches_direct_formula(name, d, rng):
    mat = materials.make(name, d, **CASES[name])
    fib = frame(rng, d)
    F = random_F(rng, d, 20)
    want = reference_energy(name, d, CASES[name], F, fib)
    assert rel_err(mat.energy(F, fib), want) < 1e-12


@pytest.mark.parametrize("name,d", PARAMS)
def test_stress_is_derivative_of_energy(name, d, rng):
    mat = materials.make(name, d, **CASES[name])
    fib = frame(rng, d)
    F = random_F(rng, d, 4)
    assert rel_err(mat.stress(F, fib), fd_stress(mat, F, fib)) < 1e-6


@pytest.mark.parametrize("name,d", PARAMS)
def test_tangent_is_derivative_of_stress(name, d, rng):
    mat = materials.make(name, d, **CASES[name])
    fib = frame(rng, d)
    F = random_F(rng, d, 4)
    P, A = mat.stress_and_tangent(F, fib)
    assert A.shape == (4, d, d, d, d) and P.shape == (4, d, d)
    assert rel_err(A, fd_tangent(mat, F, fib)) < 1e-6
    np.testing.assert_allclose(P, mat.stress(F, fib), rtol=1e-13, atol=0)
    np.testing.assert_allclose(mat.tangent(F, fib), A, rtol=0, atol=0)
    # major symmetry A_iJkL = A_kLiJ
    np.testing.assert_allclose(A, np.transpose(A, (0, 3, 4, 1, 2)), rtol=1e-13, atol=0)


@pytest.mark.parametrize("name,d", PARAMS)
def test_frame_indifference(name, d, rng):
    mat = materials.make(name, d, **CASES[name])
    fib = frame(rng, d)
    F = random_F(rng, d, 5)
    Q = np.stack([random_rotation(rng, d) for _ in range(5)])
    QF = Q @ F
    np.testing.assert_allclose(mat.energy(QF, fib), mat.energy(F, fib), rtol=1e-11)
    P = mat.stress(F, fib)
    assert rel_err(mat.stress(QF, fib), Q @ P) < 1e-11


@pytest.mark.parametrize("name,d", PARAMS)
def test_stress_free_reference(name, d, rng):
    mat = materials.make(name, d, **CASES[name])
    fib = frame(rng, d)
    P = mat.stress(np.eye(d), fib)
    assert P.shape == (d, d)
    assert np.abs(P).max() < 1e-12
    assert abs(float(mat.energy(np.eye(d), fib))) < 1e-12


# ------------------------------------------------------------------------------ closed forms


@pytest.mark.parametrize("d", [2, 3])
def test_neo_hookean_closed_form(d, rng):
    mu, lmbda = 1.7, 3.2
    mat = materials.make("neo_hookean", d, mu=mu, lmbda=lmbda)
    F = random_F(rng, d, 10, scale=0.3)
    FinvT = np.linalg.inv(F).transpose(0, 2, 1)
    lnJ = np.log(np.linalg.det(F))
    want = mu * (F - FinvT) + lmbda * lnJ[:, None, None] * FinvT
    assert rel_err(mat.stress(F), want) < 1e-12


def test_guccione_simple_stretch_closed_form():
    C, bf, bt, bfs, kappa = 2.0, 8.0, 2.0, 4.0, 1000.0
    mat = materials.make("guccione", 3, C=C, bf=bf, bt=bt, bfs=bfs)  # kappa: default 1000
    assert mat.params["kappa"] == kappa
    for lam in (0.9, 1.1, 1.25):
        F = np.diag([lam, 1 / math.sqrt(lam), 1 / math.sqrt(lam)])  # isochoric, J = 1
        E11, E22 = (lam**2 - 1) / 2, (1 / lam - 1) / 2
        want = C / 2 * (math.exp(bf * E11**2 + bt * 2 * E22**2) - 1)
        assert float(mat.energy(F, {"f": [1.0, 0.0, 0.0]})) == pytest.approx(want, rel=1e-13)
    # with J != 1 the penalty adds kappa/2 (ln J)^2
    F = np.diag([1.1, 1.0, 1.0])
    want = C / 2 * (math.exp(bf * ((1.21 - 1) / 2) ** 2) - 1) + kappa / 2 * math.log(1.1) ** 2
    assert float(mat.energy(F, {"f": [1.0, 0.0, 0.0]})) == pytest.approx(want, rel=1e-13)
    # fibres across the stretch: E11 is the transverse strain now
    want_t = C / 2 * (math.exp(bt * ((1.21 - 1) / 2) ** 2) - 1) + kappa / 2 * math.log(1.1) ** 2
    assert float(mat.energy(F, {"f": [0.0, 1.0, 0.0]})) == pytest.approx(want_t, rel=1e-13)


@pytest.mark.parametrize("penalty", materials.PENALTIES)
@pytest.mark.parametrize("d", [2, 3])
def test_penalties_under_pure_dilation(penalty, d):
    mat = materials.make("neo_hookean_penalty", d, mu=2.0, kappa=5.0, penalty=penalty)
    for J in (0.8, 1.3):
        U = {
            "log": 5.0 / 2 * math.log(J) ** 2,
            "quadratic": 5.0 / 2 * (J - 1) ** 2,
            "simo_taylor": 5.0 / 4 * (J**2 - 1 - 2 * math.log(J)),
        }[penalty]
        F = J ** (1 / d) * np.eye(d)  # I1bar = d: only U(J) remains
        assert float(mat.energy(F)) == pytest.approx(U, rel=1e-12)


def test_holzapfel_ogden_fibres_inactive_in_compression():
    ho = materials.make("holzapfel_ogden", 3, **HO)
    fib = {"f": [1.0, 0.0, 0.0], "s": [0.0, 1.0, 0.0]}
    F = np.diag([0.9, 0.95, 1.0])  # I4f, I4s < 1 and I8fs = 0: only the isotropic part is left
    a, b = HO["a"], HO["b"]
    J = 0.9 * 0.95
    I1b = J ** (-2 / 3) * (0.81 + 0.9025 + 1.0)
    want = a / (2 * b) * (math.exp(b * (I1b - 3)) - 1) + HO["kappa"] / 2 * math.log(J) ** 2
    assert float(ho.energy(F, fib)) == pytest.approx(want, rel=1e-13)
    # fibre in tension (I4f = 1.21): its term a_f/(2 b_f) (exp(b_f (I4f - 1)^2) - 1) is on
    F = np.diag([1.1, 0.95, 1.0])
    J = 1.1 * 0.95
    I1b = J ** (-2 / 3) * (1.21 + 0.9025 + 1.0)
    want = (
        a / (2 * b) * (math.exp(b * (I1b - 3)) - 1)
        + HO["a_f"] / (2 * HO["b_f"]) * (math.exp(HO["b_f"] * 0.21**2) - 1)
        + HO["kappa"] / 2 * math.log(J) ** 2
    )
    assert float(ho.energy(F, fib)) == pytest.approx(want, rel=1e-13)


# ------------------------------------------------------------------------------ shapes


def test_batches_broadcast_and_fields(rng):
    d = 3
    mat = materials.make("holzapfel_ogden", d, **HO)
    fib = frame(rng, d)
    F = random_F(rng, d, 6).reshape(2, 3, d, d)
    P = mat.stress(F, fib)
    assert P.shape == (2, 3, d, d)
    assert mat.energy(F, fib).shape == (2, 3)
    assert mat.tangent(F, fib).shape == (2, 3, d, d, d, d)
    # per-point fields (not normalized: they are normalized) give the same as constants
    field = {k: np.broadcast_to(3.0 * v, (2, 3, d)) for k, v in fib.items()}
    np.testing.assert_allclose(mat.stress(F, field), P, rtol=1e-13)
    per_cell = {k: np.broadcast_to(v, (2, 1, d)) for k, v in fib.items()}
    np.testing.assert_allclose(mat.stress(F, per_cell), P, rtol=1e-13)
    # points with different fibres differ, and each matches its own constant evaluation
    g = frame(rng, d)
    mixed = {k: np.stack([fib[k], g[k]])[:, None, :] for k in ("f", "s")}
    Pm = mat.stress(F, mixed)
    np.testing.assert_allclose(Pm[0], P[0], rtol=1e-13)
    np.testing.assert_allclose(Pm[1], mat.stress(F[1], g), rtol=1e-13)


@pytest.mark.parametrize("name,d", PARAMS)
def test_many_points_run_in_parallel_with_the_same_values(name, d, rng):
    # From _PARALLEL_POINTS points on the compiled kernel runs in the core's threads through its C
    # entry point: the values are those of symengine's own loop, bit for bit; a packed batch too.
    mat = materials.make(name, d, **CASES[name])
    fib = frame(rng, d)
    n = materials._PARALLEL_POINTS + 37
    F = random_F(rng, d, n)
    X, _ = mat._inputs(F, fib)
    for what in ("energy", "stress", "stress_and_tangent"):
        kernel = materials._kernel(type(mat), d, mat._options_key(), what)
        got, want = kernel(X), list(kernel._lam(X))
        assert len(got) == len(want) and all(g.shape == w.shape and np.array_equal(g, w) for g, w in zip(got, want)), what
    packed = mat.packed((n,), fib)
    np.testing.assert_array_equal(mat.stress(F, packed), mat.stress(F, fib))
    P, A = mat.stress_and_tangent(F[:5], fib)  # a few points: symengine's loop
    np.testing.assert_array_equal(P, mat.stress_and_tangent(F, fib)[0][:5])


def test_packed_inputs_follow_parameter_changes_and_refuse_other_batches(rng):
    d = 3
    mat = materials.make("guccione", d, **CASES["guccione"])
    fib = frame(rng, d)
    F = random_F(rng, d, 6)
    packed = mat.packed((6,), fib)
    np.testing.assert_array_equal(mat.stress(F, packed), mat.stress(F, fib))
    mat.params["C"] *= 2.0
    np.testing.assert_array_equal(mat.stress(F, packed), mat.stress(F, fib))
    with pytest.raises(ValueError, match="inputs packed for points"):
        mat.stress(F[:3], packed)
    with pytest.raises(ValueError, match="another material"):
        materials.make("guccione", d, **CASES["guccione"]).stress(F, packed)


def test_E_nu_and_lame():
    lm = materials.lame(E=10.0, nu=0.3)
    assert lm["mu"] == pytest.approx(10.0 / 2.6)
    assert lm["lmbda"] == pytest.approx(10.0 * 0.3 / (1.3 * 0.4))
    a = materials.make("neo_hookean", 2, E=10.0, nu=0.3)
    b = materials.make("neo_hookean", 2, **lm)
    assert a.params == b.params
    assert materials.make("saint_venant_kirchhoff", 3, E=1.0, nu=0.25).params["mu"] == 0.4
    with pytest.raises(ValueError, match="nu"):
        materials.lame(1.0, 0.5)
    with pytest.raises(ValueError, match="nu"):
        materials.make("neo_hookean", 2, E=1.0)


# ------------------------------------------------------------------------------ errors


def test_unknown_material_lists_valid_names():
    with pytest.raises(ValueError, match="unknown material 'rubber'") as exc:
        materials.make("rubber", 3)
    for name in CASES:
        assert name in str(exc.value)


def test_parameter_errors_name_the_parameter():
    with pytest.raises(ValueError, match=r"missing parameter 'lmbda'.*expected: mu, lmbda"):
        materials.make("neo_hookean", 3, mu=1.0)
    with pytest.raises(ValueError, match=r"unknown parameter 'lambda'.*expected: mu, lmbda"):
        materials.make("neo_hookean", 3, mu=1.0, lmbda=1.0, **{"lambda": 2.0})
    for bad in (float("nan"), float("inf"), "soft", None):
        with pytest.raises(ValueError, match="parameter 'b_f'"):
            materials.make("holzapfel_ogden", 3, **{**HO, "b_f": bad})
    with pytest.raises(ValueError, match=r"'penalty'.*log, quadratic, simo_taylor"):
        materials.make("neo_hookean_penalty", 3, mu=1.0, kappa=1.0, penalty="cubic")
    with pytest.raises(ValueError, match="dim"):
        materials.make("neo_hookean", 1, mu=1.0, lmbda=1.0)


def test_nonpositive_jacobian_raises_with_count_and_index(rng):
    mat = materials.make("neo_hookean", 3, mu=1.0, lmbda=1.0)
    F = random_F(rng, 3, 6).reshape(2, 3, 3, 3)
    F[1, 1] = np.diag([-1.0, 1.0, 1.0])
    F[1, 2] = np.diag([0.0, 1.0, 1.0])
    for method in (mat.energy, mat.stress, mat.tangent, mat.stress_and_tangent):
        msg = r"det F <= 0.* 2 of 6 points, first at index \(1, 1\)"
        with pytest.raises(ValueError, match=msg):
            method(F)


def test_fibre_and_shape_errors(rng):
    gu = materials.make("guccione", 3, C=2.0, bf=8.0, bt=2.0, bfs=4.0)
    F = random_F(rng, 3, 2)
    with pytest.raises(ValueError, match="needs fibres f"):
        gu.stress(F)
    ho = materials.make("holzapfel_ogden", 2, **HO)
    with pytest.raises(ValueError, match="missing fibre 's'"):
        ho.stress(random_F(rng, 2, 2), {"f": [1.0, 0.0]})
    with pytest.raises(ValueError, match="fibre 'f'.*zero"):
        gu.stress(F, {"f": [0.0, 0.0, 0.0]})
    with pytest.raises(ValueError, match="does not broadcast"):
        gu.stress(F, {"f": np.ones((5, 3))})
    with pytest.raises(ValueError, match="does not broadcast"):
        gu.stress(F[0], {"f": np.ones((2, 3))})
    with pytest.raises(ValueError, match="does not broadcast"):
        gu.stress(F, {"f": [1.0, 0.0]})
    with pytest.raises(ValueError, match=r"shape \(\.\.\., 3, 3\)"):
        gu.stress(np.eye(2), {"f": [1.0, 0.0, 0.0]})
    # isotropic materials accept and ignore fibres
    nh = materials.make("neo_hookean", 3, mu=1.0, lmbda=1.0)
    np.testing.assert_array_equal(nh.stress(F, {"f": [1.0, 0, 0]}), nh.stress(F))


# ------------------------------------------------------------------------------ extension


def _psi_mooney_rivlin(F, p, fib, m):
    d = m.shape(F)[0]
    C = m.dot(m.transpose(F), F)
    J = m.det(F)
    I1, I2 = m.tr(C), (m.tr(C) ** 2 - m.inner(C, C)) / 2
    return p["c1"] * (J ** (-2.0 / d) * I1 - d) + p["c2"] * (J ** (-4.0 / d) * I2 - d * (d - 1) / 2) + p["kappa"] / 2 * m.ln(J) ** 2


def test_define_a_material(rng):
    name = "test_mooney_rivlin"
    try:
        cls = materials.define(name, _psi_mooney_rivlin, parameters=("c1", "c2", "kappa"))
        assert materials.MATERIALS[name] is cls
        with pytest.raises(ValueError, match="already exists"):
            materials.define(name, _psi_mooney_rivlin, parameters=("c1",))
        for d in (2, 3):
            mat = materials.make(name, d, c1=1.0, c2=0.5, kappa=10.0)
            F = random_F(rng, d, 3)
            assert rel_err(mat.stress(F), fd_stress(mat, F, None)) < 1e-6
            assert rel_err(mat.tangent(F), fd_tangent(mat, F, None)) < 1e-6
            assert np.abs(mat.stress(np.eye(d))).max() < 1e-12
        with pytest.raises(ValueError, match="missing parameter 'kappa'"):
            materials.make(name, 3, c1=1.0, c2=0.5)
    finally:
        materials.MATERIALS.pop(name, None)


def test_subclass_with_fibres_and_bad_psi(rng):
    class Fibre(materials.Material):
        name = "test_fibre_only"
        parameters = ("k",)
        fibre_names = ("f",)
        psi = staticmethod(lambda F, p, fib, m: p["k"] / 2 * (m.dot(m.dot(F, fib["f"]), m.dot(F, fib["f"])) - 1) ** 2)

    mat = Fibre(3, k=2.0)
    F = np.diag([1.2, 1.0, 1.0])
    # Psi = k/2 (lam^2 - 1)^2, P_11 = 2 k (lam^2 - 1) lam
    assert mat.stress(F, {"f": [1.0, 0, 0]})[0, 0] == pytest.approx(2 * 2.0 * 0.44 * 1.2)

    class Broken(materials.Material):
        name = "test_broken"
        parameters = ("k",)
        psi = staticmethod(lambda F, p, fib, m: p["mu"] * m.tr(F))

    with pytest.raises(ValueError, match="'mu'"):
        Broken(2, k=1.0).stress(np.eye(2))


def test_custom_material_example_runs():
    out = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "custom_material.py")],
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    ).stdout
    assert "P =" in out


@pytest.mark.parametrize("name,d", PARAMS)
def test_ufl_namespace_agrees(name, d, rng):
    """The same psi run with m = ufl (UFL's diff) gives the same Psi and P, and in 2D the same
    dF:A:dF (UFL's tree-walking evaluation of second derivatives is slow in 3D). Needs UFL."""
    ufl = pytest.importorskip("ufl")
    from ufl.algorithms import expand_derivatives
    from ufl.algorithms.apply_algebra_lowering import apply_algebra_lowering

    def value(e):
        return expand_derivatives(apply_algebra_lowering(e))(())

    mat = materials.make(name, d, **CASES[name])
    Fn = random_F(rng, d, 1, scale=0.15)[0]
    fibn = frame(rng, d)
    F = ufl.variable(ufl.as_matrix(Fn.tolist()))
    W = mat.psi(F, mat.params, {k: ufl.as_vector(v.tolist()) for k, v in fibn.items()}, ufl)
    P = ufl.diff(W, F)
    Pn, An = mat.stress_and_tangent(Fn, fibn)
    assert value(W) == pytest.approx(float(mat.energy(Fn, fibn)), rel=1e-12, abs=1e-14)
    Pe = expand_derivatives(apply_algebra_lowering(P))
    Pu = np.array([[Pe[a, b](()) for b in range(d)] for a in range(d)])
    assert rel_err(Pu, Pn) < 1e-12
    if d == 2:
        dFn = rng.standard_normal((d, d))
        dF = ufl.as_matrix(dFn.tolist())
        d2W = value(ufl.inner(ufl.diff(ufl.inner(P, dF), F), dF))
        assert d2W == pytest.approx(np.einsum("ij,ijkl,kl->", dFn, An, dFn), rel=1e-12)


def test_parameter_ranges_are_checked_for_built_in_and_defined_materials():
    with pytest.raises(ValueError, match="neo_hookean: parameter 'mu' must be > 0, got -1.0"):
        materials.make("neo_hookean", 2, mu=-1.0, lmbda=1.0)
    assert materials.make("neo_hookean", 2, mu=1.0, lmbda=-0.3).params["lmbda"] == -0.3  # any finite lmbda
    with pytest.raises(ValueError, match="holzapfel_ogden: parameter 'b_f' must be >= 0"):
        materials.make("holzapfel_ogden", 3, a=1.0, b=1.0, a_f=1.0, b_f=-1.0, a_s=1.0, b_s=1.0, a_fs=1.0, b_fs=1.0, kappa=1.0)

    def psi(F, p, fib, m):
        return p["c"] * (m.tr(F.T * F) - 3)

    try:
        cls = materials.define("ranged_test_material", psi, ("c",), ranges={"c": ">0"}, replace=True)
        with pytest.raises(ValueError, match="ranged_test_material: parameter 'c' must be > 0, got 0.0"):
            cls(3, c=0.0)
        with pytest.raises(ValueError, match="ranges must map parameters to '>0' or '>=0'"):
            materials.define("ranged_test_material", psi, ("c",), ranges={"c": "<1"}, replace=True)
    finally:
        materials.MATERIALS.pop("ranged_test_material", None)
