"""DolfinxSolid (UFL/dolfinx assembly) against afsi.solid.Solid (scikit-fem): forces, volume,
node order, probes, inverted elements, MPI (2 ranks by mpirun) and quasi-static equilibrium."""

from __future__ import annotations

import json
import logging
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

# "dolfinx.fem", not "dolfinx": a directory named dolfinx on sys.path would import as a namespace package
pytest.importorskip("dolfinx.fem")
pytest.importorskip("mpi4py")
logging.getLogger().setLevel(logging.WARNING)  # ffcx's build_ext INFO lines

from mpi4py import MPI  # noqa: E402

from afsi import materials, meshes  # noqa: E402
from afsi.backends.dolfinx.solid import DolfinxSolid  # noqa: E402
from afsi.solid import InvertedElementError, Solid  # noqa: E402


def smooth_displacement(X: np.ndarray, rng: np.random.Generator, amplitude: float) -> np.ndarray:
    """A random smooth field: a few low Fourier modes with random wave vectors and phases,
    scaled to ``amplitude`` times the mesh size."""
    n, d = X.shape
    size = float(np.ptp(X, axis=0).max())
    out = np.zeros((n, d))
    for _ in range(3):
        k = rng.normal(size=d) * 2.0 / size
        a = rng.normal(size=d)
        out += a * np.sin(X @ k + rng.uniform(0, 2 * np.pi))[:, None]
    return amplitude * size * out / np.abs(out).max()


def relative(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a - b).max() / np.abs(b).max())


def pair(mesh, material, **kw):
    return Solid(mesh, material, **kw), DolfinxSolid(mesh, material, comm=MPI.COMM_SELF, **kw)


def valve():
    # the valve2d scene's mesh
    return meshes.valve_leaflets(cells_through=2, cells_along=40, element="P2")


def valve_fibres(mesh) -> np.ndarray:
    """Per-cell fibres at 45 degrees, mirrored in the upper leaflet (not unit: normalized inside)."""
    ang = np.where(np.isin(np.arange(mesh.nelements), mesh.subdomains["upper"]), -45.0, 45.0) * np.pi / 180
    return 3.0 * np.stack([np.cos(ang), np.sin(ang)], axis=1)


def disc_node_fibres():
    """Per-node fibres (not unit), a pressure given as a function of the load."""
    mesh = meshes.disc(center=(0.5, 0.5), radius=0.2, refinements=3, element="P2")
    x = mesh.nodes()
    fibres = {"f": np.c_[1.0 + 3.0 * x[:, 1], 0.5 + x[:, 0] ** 2]}
    material = materials.make("valve_fibre", 2, C0=2.0, C1=10.0, kappa_s=1.0)
    return mesh, material, {"fibres": fibres, "pressures": {"boundary": lambda load: 0.2 * load**2}}, 0.05


def disc_active(function: bool = False):
    """An active stress along per-node fibres (or a function of the position, evaluated at the
    quadrature points), its tension varying in space and with the load."""
    mesh = meshes.disc(center=(0.5, 0.5), radius=0.2, refinements=3, element="P2")
    x = mesh.nodes()
    fibres = {"f": (lambda X: np.c_[1.0 + 3.0 * X[1], 0.5 + X[0] ** 2]) if function else np.c_[1.0 + 3.0 * x[:, 1], 0.5 + x[:, 0] ** 2]}
    active = {"fibre": "f", "tension": lambda t, X: t * (1.0 + X[0] * X[1])}
    return mesh, materials.make("neo_hookean", 2, mu=1.0, lmbda=1.0), {"fibres": fibres, "active": active}, 0.05


def valve_by_subdomain():
    """A stiff neo-Hookean lower leaflet and a fibre-reinforced upper one (cell fibres)."""
    mesh = valve()
    both = materials.BySubdomain(
        [
            ("lower", mesh.subdomains["lower"], materials.make("neo_hookean", 2, E=5.6e7, nu=0.4)),
            ("upper", mesh.subdomains["upper"], materials.make("valve_fibre", 2, C0=2.0e5, C1=1.0e6, kappa_s=1.0e5)),
        ],
        mesh.nelements,
    )
    return mesh, both, {"fibres": {"f": valve_fibres(mesh)}, "tethers": {"lower_tether": 1.0e8, "upper_tether": 1.0e8}}, 0.02


CASES_2D = {
    "valve_neo_hookean_tethers": lambda: (
        valve(),
        materials.make("neo_hookean", 2, E=5.6e5, nu=0.4),
        {"tethers": {"lower_tether": 1.0e8, "upper_tether": 1.0e8}},
        0.02,
    ),
    "valve_fibre_cell_fibres": lambda: (
        valve(),
        materials.make("valve_fibre", 2, C0=2.0e5, C1=1.0e6, kappa_s=1.0e5),
        {"fibres": {"f": valve_fibres(valve())}, "tethers": {"lower_tether": 1.0e8, "upper_tether": 1.0e8}},
        0.02,
    ),
    "valve_by_subdomain": lambda: valve_by_subdomain(),
    "disc_neo_hookean_pressure": lambda: (
        meshes.disc(center=(0.5, 0.5), radius=0.2, refinements=4, element="P2"),
        materials.make("neo_hookean", 2, mu=1.0, lmbda=1.0),
        {"pressures": {"boundary": 0.3}},
        0.05,
    ),
    "disc_node_fibres_callable_pressure": lambda: disc_node_fibres(),
    "disc_active_node_fibres": lambda: disc_active(),
    "disc_active_function_fibres": lambda: disc_active(function=True),
    "rectangle_volumetric_log": lambda: (
        meshes.rectangle((0.0, 0.0), (1.0, 0.2), (8, 2), "P2"),
        materials.make("neo_hookean_penalty", 2, mu=10.0, kappa=0.0),
        {"volumetric": {"kappa": 100.0}, "pressures": {"y+": 0.1}, "tethers": {"x-": 5.0}},
        0.05,
    ),
    "rectangle_volumetric_quadratic_q2": lambda: (
        meshes.rectangle((0.0, 0.0), (1.0, 0.2), (8, 2), "Q2"),
        materials.make("neo_hookean_penalty", 2, mu=10.0, kappa=0.0),
        {"volumetric": {"kappa": 100.0, "penalty": "quadratic"}, "pressures": {"y-": 0.1}},
        0.05,
    ),
}


@pytest.mark.parametrize("case", sorted(CASES_2D))
def test_force_agrees_2d(case, rng):
    """2D: basix and scikit-fem integrate with the same rules, so the forces agree to round-off."""
    mesh, material, kw, amplitude = CASES_2D[case]()
    s, d = pair(mesh, material, **kw)
    for load in (1.0, 0.37):
        chi = s.X + smooth_displacement(s.X, rng, amplitude)
        f = d.force(chi, load=load)
        assert f.shape == (s.n_nodes, 2)
        assert relative(f, s.force(chi, load=load)) < 1e-12
        u = (chi - s.X).ravel()
        assert relative(d.residual(u, load), s.residual(u, load)) < 1e-12


@pytest.mark.parametrize("case", sorted(CASES_2D))
def test_tangent_agrees_2d(case, rng):
    """The replicated tangent (for couplings that solve over the solid's nodes): the same
    matrix, in the same node-major order, as scikit-fem's, clamped rows included."""
    mesh, material, kw, amplitude = CASES_2D[case]()
    s, d = pair(mesh, material, **kw)
    u = smooth_displacement(s.X, rng, amplitude).ravel()
    Ks, Kd = s.tangent(u, 0.37), d.tangent(u, 0.37)
    assert Kd.shape == Ks.shape == (u.size, u.size)
    assert abs(Kd - Ks).max() < 1e-11 * abs(Ks).max()


@pytest.mark.parametrize("element", ["P1", "Q1", "Q2"])
def test_force_agrees_3d_same_rules(element, rng):
    """P1 tetrahedra (degree 2) and hexahedra (Gauss-Legendre products): the same rules."""
    mesh = meshes.box((0.0, 0.0, 0.0), (1.0, 0.5, 0.5), (3, 2, 2), element)
    s, d = pair(mesh, materials.make("neo_hookean", 3, E=10.0, nu=0.3), tethers={"x-": 5.0}, pressures={"z+": 0.3})
    chi = s.X + smooth_displacement(s.X, rng, 0.05)
    assert relative(d.force(chi), s.force(chi)) < 1e-12


def test_force_agrees_3d_p2_tets(rng):
    """P2 tetrahedra, degree 4: basix (Xiao-Gimbutas, 14 points) and scikit-fem use different
    rules; both integrate degree 4 exactly, so the forces agree to round-off at zero
    displacement and to the quadrature error otherwise. Measured (relative max difference,
    smooth random displacement of the given fraction of the mesh size): land_beam with Guccione,
    tether and pressure 3e-13 (0.1%), 2e-11 (1%), 4e-10 (3%), 2e-8 (10%); the 3 x 2 x 2 box with
    neo-Hookean 3e-12, 3e-9, 7e-8, 2e-6."""
    mesh = meshes.land_beam()
    mat = materials.make("guccione", 3, C=2.0, bf=8.0, bt=2.0, bfs=4.0)
    s, d = pair(mesh, mat, fibres={"f": [1.0, 0.0, 0.0]}, tethers={"x-": 10.0}, pressures={"z-": 0.004})
    assert relative(d.force(s.X), s.force(s.X)) < 1e-12  # the pressure alone: polynomial
    chi = s.X + smooth_displacement(s.X, rng, 0.05)
    err = relative(d.force(chi), s.force(chi))
    print(f"land_beam P2 tets, 5% displacement: relative force difference {err:.2e}")
    assert 1e-14 < err < 1e-6


def test_kinematics_and_probes_agree(rng):
    mesh = valve()
    s, d = pair(mesh, materials.make("neo_hookean", 2, E=5.6e5, nu=0.4), tethers={"lower_tether": 1.0e8})
    assert d.n_nodes == s.n_nodes and d.dim == s.dim == 2
    np.testing.assert_array_equal(d.X, s.X)
    np.testing.assert_array_equal(d.X, mesh.nodes())
    u = smooth_displacement(s.X, rng, 0.02).ravel()
    np.testing.assert_allclose(d.positions(u), s.positions(u), rtol=0, atol=0)
    assert d.volume(u) == pytest.approx(s.volume(u), rel=1e-13)
    assert d.volume() == pytest.approx(mesh.volume(), rel=1e-13)
    s.u, d.u = u.copy(), u.copy()
    np.testing.assert_array_equal(d.positions(), s.positions())
    pts = np.array([meshes.valve_tip_probe(), [1.985, 0.3], [2.0 - 0.0212, 0.0]])
    np.testing.assert_allclose(d.position_at(pts), s.position_at(pts), rtol=0, atol=1e-14)
    for name, f in s.fibres.items():
        np.testing.assert_array_equal(d.fibres[name], f)


def test_inverted_element_raises():
    mesh = meshes.rectangle((0.0, 0.0), (1.0, 0.5), (4, 2), "P2")
    s, d = pair(mesh, materials.make("neo_hookean", 2, E=10.0, nu=0.3))
    chi = s.X.copy()
    chi[:, 0] *= -1.0
    with pytest.raises(InvertedElementError, match=r"inverted element 0 .*16 element\(s\) in all\) at t = 0\.5"):
        d.force(chi, where="at t = 0.5")
    with pytest.raises(InvertedElementError):
        d.volume((chi - s.X).ravel())
    v = mesh.mesh.t[:, 5]
    chi = s.X.copy()
    chi[v[0]] = s.X[v[1]] + s.X[v[2]] - s.X[v[0]]  # a vertex of element 5 across its opposite edge
    with pytest.raises(InvertedElementError) as err_d:
        d.force(chi)
    with pytest.raises(InvertedElementError) as err_s:
        s.force(chi)
    # the same first element and count as Solid's message
    assert str(err_d.value).split(" (J")[0] == str(err_s.value).split(" (J")[0]
    assert str(err_d.value).split("; ")[1] == str(err_s.value).split("; ")[1]


def test_errors():
    mesh = meshes.rectangle((0.0, 0.0), (1.0, 0.5), (4, 2), "P2")
    mat = materials.make("neo_hookean", 2, E=10.0, nu=0.3)
    with pytest.raises(ValueError, match="unknown boundary part"):
        DolfinxSolid(mesh, mat, tethers={"nowhere": 1.0})
    with pytest.raises(ValueError, match="unknown boundary part"):
        DolfinxSolid(mesh, mat, clamped=["x*"])
    with pytest.raises(ValueError, match="needs fibre"):
        DolfinxSolid(mesh, materials.make("valve_fibre", 2, C0=1.0, C1=1.0, kappa_s=1.0))
    with pytest.raises(ValueError, match="volumetric"):
        DolfinxSolid(mesh, mat, volumetric={"kappa": -1.0})


@pytest.mark.parametrize("volumetric", [None, {"kappa": 100.0}])
def test_solve_static_agrees(volumetric):
    """A cantilever clamped at x = 0 under a follower pressure on its top: the same equilibrium
    (and the same Newton iteration counts: the tangents are both exact)."""
    mesh = meshes.rectangle((0.0, 0.0), (1.0, 0.2), (8, 2), "P2")
    if volumetric is None:
        mat, kw = materials.make("neo_hookean", 2, E=100.0, nu=0.3), {"pressures": {"y+": 2.0}}
    else:
        mat, kw = materials.make("neo_hookean_penalty", 2, mu=10.0, kappa=0.0), {"pressures": {"y+": 0.1}, "volumetric": volumetric}
    s, d = pair(mesh, mat, clamped=["x-"], **kw)
    its_s, its_d = [], []
    u_s = s.solve_static(load_steps=3, progress=lambda step, its, res: its_s.append(its))
    u_d = d.solve_static(load_steps=3, progress=lambda step, its, res: its_d.append(its))
    assert np.abs(u_s).max() > 0.3  # a large deflection
    assert relative(u_d, u_s) < 1e-8
    np.testing.assert_array_equal(d.u, u_d)
    assert its_d == its_s
    clamped = np.abs(d.X[:, 0]) < 1e-12
    assert np.all(u_d.reshape(-1, 2)[clamped] == 0.0)
    f = d.force(d.positions())
    assert np.abs(f[~clamped]).max() < 1e-8 * np.abs(f[clamped]).max()  # only reactions are left


MPI_SCRIPT = textwrap.dedent(
    """
    import json, logging, sys
    import numpy as np
    logging.disable(logging.INFO)
    from mpi4py import MPI
    from afsi import materials, meshes
    from afsi.backends.dolfinx.solid import DolfinxSolid
    from afsi.solid import InvertedElementError, Solid

    comm = MPI.COMM_WORLD
    out = sys.argv[1]
    results = {}
    X = meshes.valve_leaflets().nodes()

    def field(X, a):
        return a * np.stack([np.sin(3 * X[:, 0] + 5 * X[:, 1] + k) for k in range(X.shape[1])], axis=1)

    def report(name, value):  # one file per rank: the ranks' stdout lines can interleave
        results[name] = float(value)
        with open(f"{out}/results_{comm.rank}.json", "w") as f:
            json.dump(results, f)

    # 2D: against scikit-fem's Solid (replicated on every rank)
    mesh = meshes.valve_leaflets()
    mat = materials.make("valve_fibre", 2, C0=2.0e5, C1=1.0e6, kappa_s=1.0e5)
    ang = np.where(np.isin(np.arange(mesh.nelements), mesh.subdomains["upper"]), -0.8, 0.8)
    kw = dict(fibres={"f": np.c_[np.cos(ang), np.sin(ang)]}, tethers={"lower_tether": 1.0e8, "upper_tether": 1.0e8},
              pressures={"lower_x-": 50.0}, volumetric={"kappa": 1.0e5})
    s, d = Solid(mesh, mat, **kw), DolfinxSolid(mesh, mat, **kw)
    report("owned", d.assembler._n_owned)
    chi = s.X + field(s.X, 0.002)
    fs, fd = s.force(chi, load=0.5), d.force(chi, load=0.5)
    report("force2d", float(np.abs(fd - fs).max() / np.abs(fs).max()))
    report("volume2d", abs(d.volume((chi - s.X).ravel()) - s.volume((chi - s.X).ravel())))
    Ks, Kd = s.tangent((chi - s.X).ravel(), load=0.5), d.tangent((chi - s.X).ravel(), load=0.5)
    report("tangent2d", abs(Kd - Ks).max() / abs(Ks).max())
    try:
        d.force(s.X * [-1.0, 1.0])
        report("inverted", 0)
    except InvertedElementError:
        report("inverted", 1)

    # 3D P2 tets: the forces for the test's 1-rank dolfinx run
    mesh = meshes.box((0.0, 0.0, 0.0), (1.0, 0.5, 0.5), (3, 2, 2), "P2")
    d = DolfinxSolid(mesh, materials.make("neo_hookean", 3, E=10.0, nu=0.3), tethers={"x-": 5.0}, pressures={"z+": 0.3})
    f = d.force(d.X + field(d.X, 0.03))
    if comm.rank == 0:
        np.save(f"{out}/f3d.npy", f)

    # equilibrium
    mesh = meshes.rectangle((0.0, 0.0), (1.0, 0.2), (8, 2), "P2")
    mat = materials.make("neo_hookean_penalty", 2, mu=10.0, kappa=0.0)
    kw = dict(clamped=["x-"], pressures={"y+": 0.1}, volumetric={"kappa": 100.0})
    u_s = Solid(mesh, mat, **kw).solve_static(load_steps=3)
    u_d = DolfinxSolid(mesh, mat, **kw).solve_static(load_steps=3)
    report("static", float(np.abs(u_d - u_s).max() / np.abs(u_s).max()))
    """
)


@pytest.mark.skipif(shutil.which("mpirun") is None, reason="no mpirun")
def test_mpi_two_ranks(tmp_path: Path):
    script = tmp_path / "mpi_solid.py"
    script.write_text(MPI_SCRIPT)
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1", OMPI_MCA_rmaps_base_oversubscribe="1")
    proc = subprocess.run(["mpirun", "-n", "2", sys.executable, str(script), str(tmp_path)], capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    for rank in (0, 1):
        results = json.loads((tmp_path / f"results_{rank}.json").read_text())
        assert results["owned"] > 0, "both ranks own nodes"
        assert results["force2d"] < 1e-12
        assert results["volume2d"] < 1e-12
        assert results["tangent2d"] < 1e-12  # gathered from both ranks' rows
        assert results["inverted"] == 1  # raised on every rank
        assert results["static"] < 1e-8
    # 3D P2 tets: 2 ranks against 1 rank of the same dolfinx assembly
    mesh = meshes.box((0.0, 0.0, 0.0), (1.0, 0.5, 0.5), (3, 2, 2), "P2")
    d = DolfinxSolid(mesh, materials.make("neo_hookean", 3, E=10.0, nu=0.3), tethers={"x-": 5.0}, pressures={"z+": 0.3}, comm=MPI.COMM_SELF)
    X = d.X
    f1 = d.force(X + 0.03 * np.stack([np.sin(3 * X[:, 0] + 5 * X[:, 1] + k) for k in range(3)], axis=1))
    assert relative(np.load(tmp_path / "f3d.npy"), f1) < 1e-12


def test_materials_by_subdomain_evaluate_each_part_with_its_own_material(rng):
    """Each part's stress on its cells: the stiff leaflet's force is the stiff material's alone."""
    mesh, both, kw, amplitude = valve_by_subdomain()
    _, mixed = pair(mesh, both, **kw)
    _, stiff = pair(mesh, both.parts[0][2], **kw)
    chi = mixed.X + smooth_displacement(mixed.X, rng, amplitude)
    lower = np.unique(np.asarray(mixed.scalar.element_dofs)[:, mesh.subdomains["lower"]])
    upper = np.unique(np.asarray(mixed.scalar.element_dofs)[:, mesh.subdomains["upper"]])
    only_lower = np.setdiff1d(lower, upper)
    f, fs = mixed.force(chi), stiff.force(chi)
    assert relative(f[only_lower], fs[only_lower]) < 1e-12
    assert relative(f[upper], fs[upper]) > 1e-3  # the upper leaflet's material differs


def test_active_energy_agrees(rng):
    """The stored energy with the active term at the load's tension, on both back ends."""
    mesh, material, kw, amplitude = disc_active()
    s, d = pair(mesh, material, **kw)
    u = smooth_displacement(s.X, rng, amplitude).ravel()
    for load in (0.0, 0.6):
        assert abs(d.energy(u, load) - s.energy(u, load)) < 1e-12 * abs(s.energy(u, load))
    assert abs(s.energy(u, 0.6) - s.energy(u, 0.0)) > 1e-3 * abs(s.energy(u, 0.0))


@pytest.mark.parametrize("element", ["P1", "Q1"])
def test_active_stress_on_a_function_fibre_agrees_3d_same_rules(element, rng):
    """3D, rules alike (P1 tetrahedra, hexahedra): a fibre field given as a function, evaluated at
    each back end's quadrature points, and the active stress along it agree to round-off."""
    mesh = meshes.box((0.0, 0.0, 0.0), (1.0, 0.5, 0.5), (3, 2, 2), element)
    fibres = {"f": lambda X: np.c_[1.0 + X[1], 0.3 + X[0] * X[2], 0.2 - X[1]]}
    active = {"fibre": "f", "tension": lambda t, X: t * (1.0 + X[0])}
    s, d = pair(mesh, materials.make("neo_hookean", 3, E=10.0, nu=0.3), fibres=fibres, active=active, tethers={"x-": 5.0})
    chi = s.X + smooth_displacement(s.X, rng, 0.05)
    assert relative(d.force(chi, load=0.8), s.force(chi, load=0.8)) < 1e-12
    u = (chi - s.X).ravel()
    assert abs(d.tangent(u, 0.8) - s.tangent(u, 0.8)).max() < 1e-11 * abs(s.tangent(u, 0.8)).max()
