"""Tests of afsi.output: the fluid and solid XDMF time series, the probe CSV and its plot."""

import xml.etree.ElementTree as ET

import numpy as np
import pytest
import skfem

from afsi import meshes, output
from afsi.backends.skfem import BoxFluidSpaces

meshio = pytest.importorskip("meshio", reason="afsi.output needs meshio (pip install meshio)")
pytest.importorskip("h5py", reason="afsi.output needs h5py (pip install h5py)")


def _read_series(path):
    """(points, cell blocks, [(t, point_data, cell_data), ...]) of an XDMF time series."""
    with meshio.xdmf.TimeSeriesReader(str(path)) as r:
        points, cells = r.read_points_cells()
        steps = [r.read_data(k) for k in range(r.num_steps)]
    return points, cells, steps


def _signed_measures(points, cell_type, cells):
    """The signed corner Jacobians (cells, corners) of quads / hexahedra in meshio vertex order:
    all positive iff every cell is positively oriented; for parallelograms (parallelepipeds) each
    one equals the cell's area (volume)."""
    x = points[cells]  # (cells, vertices, dim)
    if cell_type == "quad":
        nxt, prv = [1, 2, 3, 0], [3, 0, 1, 2]
        a, b = x[:, nxt] - x, x[:, prv] - x
        return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    assert cell_type == "hexahedron"
    # at each corner, its three edges in the order that is right-handed for meshio's hexahedron
    edges = {0: (1, 3, 4), 1: (2, 0, 5), 2: (3, 1, 6), 3: (0, 2, 7), 4: (7, 5, 0), 5: (4, 6, 1), 6: (5, 7, 2), 7: (6, 4, 3)}
    out = np.empty(x.shape[:2])
    for c, (i, j, k) in edges.items():
        out[:, c] = np.linalg.det(np.stack([x[:, i] - x[:, c], x[:, j] - x[:, c], x[:, k] - x[:, c]], axis=1))
    return out


# -------------------------------------------------------------------------------------- fluid


@pytest.mark.parametrize(
    "lower, upper, cells, order",
    [
        ((0.0, -1.0), (1.0, 2.0), (2, 3), 2),
        ((0.0, 0.0), (2.0, 1.0), (3, 2), 1),
        ((0.0, -1.0, 0.5), (1.5, 1.0, 1.5), (3, 2, 2), 2),
    ],
)
def test_fluid_series_round_trip(tmp_path, monkeypatch, rng, lower, upper, cells, order):
    spaces = BoxFluidSpaces(lower, upper, cells, order=order)
    dim, vg = spaces.dim, spaces.velocity_grid
    cwd = tmp_path / "elsewhere"
    cwd.mkdir()
    monkeypatch.chdir(cwd)  # nothing may land in the working directory (meshio puts its .h5 there)
    out = tmp_path / "out"
    out.mkdir()
    u0 = rng.standard_normal((dim, spaces.n_velocity))
    u1 = rng.standard_normal((dim, spaces.n_velocity))
    coef = np.array([0.7, -1.3, 2.1][:dim])

    def p_of(x, s):  # a Q1 field: affine plus the multilinear term x*y(*z)
        return s + x @ coef + np.prod(x, axis=1)

    xp = spaces.pressure_grid.node_coordinates()
    with output.FluidWriter(out / "fluid.xdmf", spaces) as w:
        w.write(0.0, u0, p_of(xp, 1.0))
        w.write(0.25, u1, p_of(xp, -2.0))
    assert sorted(p.name for p in out.iterdir()) == ["fluid.h5", "fluid.xdmf"]
    assert list(cwd.iterdir()) == []

    points, blocks, steps = _read_series(out / "fluid.xdmf")
    xv = vg.node_coordinates()
    np.testing.assert_array_equal(points, xv)
    assert [t for t, _, _ in steps] == [0.0, 0.25]
    for (_t, pd, _), u, s in zip(steps, (u0, u1), (1.0, -2.0)):
        assert pd["velocity"].shape == (spaces.n_velocity, 3)
        np.testing.assert_array_equal(pd["velocity"][:, :dim], u.T)
        np.testing.assert_array_equal(pd["velocity"][:, dim:], 0.0)
        np.testing.assert_allclose(pd["pressure"], p_of(xv, s), rtol=0, atol=1e-12)

    assert len(blocks) == 1
    block = blocks[0]
    assert block.type == ("quad" if dim == 2 else "hexahedron")
    assert block.data.shape == (int(np.prod(np.array(vg.shape) - 1)), 2**dim)
    jac = _signed_measures(points, block.type, block.data)
    cell_measure = float(np.prod(vg.spacing))
    np.testing.assert_allclose(jac, cell_measure, rtol=1e-12)  # positive, and one lattice cell each
    # every lattice point is a vertex, and each cell spans one lattice step per axis
    assert np.array_equal(np.unique(block.data), np.arange(spaces.n_velocity))
    extent = points[block.data].max(axis=1) - points[block.data].min(axis=1)
    np.testing.assert_allclose(extent, np.broadcast_to(vg.spacing, extent.shape), rtol=1e-12)


def test_fluid_pressure_interpolation_is_exact_for_q1(tmp_path, rng):
    spaces = BoxFluidSpaces((0.0, 0.0), (1.0, 1.0), (3, 2))
    w = output.FluidWriter(tmp_path / "f.xdmf", spaces)
    w.close()
    p = rng.standard_normal(spaces.n_pressure)
    basis = skfem.Basis(skfem.MeshQuad.init_tensor(np.linspace(0, 1, 4), np.linspace(0, 1, 3)), skfem.ElementQuad1())
    # the same Q1 field in scikit-fem's numbering, evaluated at the velocity lattice points
    idx = spaces.pressure_grid.locate(basis.doflocs.T)
    xv = spaces.velocity_grid.node_coordinates()
    expected = basis.interpolator(p[idx])(xv.T)
    np.testing.assert_allclose(w.pressure_at_velocity_points(p), expected, rtol=0, atol=1e-12)


def test_fluid_index_is_flushed_while_running_and_bad_input_raises(tmp_path):
    spaces = BoxFluidSpaces((0.0, 0.0), (1.0, 1.0), (2, 2))
    u = np.zeros((2, spaces.n_velocity))
    p = np.zeros(spaces.n_pressure)
    w = output.FluidWriter(tmp_path / "f.xdmf", spaces, flush_interval=0.0)
    try:
        assert not (tmp_path / "f.xdmf").exists()  # no index before the first step
        w.write(0.0, u, p)
        w.write(0.1, u, p)
        grids = ET.parse(tmp_path / "f.xdmf").getroot().find("Domain/Grid")
        assert grids.get("CollectionType") == "Temporal" and len(grids) == 2
        with pytest.raises(ValueError, match="decrease"):
            w.write(0.05, u, p)
        with pytest.raises(ValueError, match="velocity"):
            w.write(0.2, u.T, p)
        with pytest.raises(ValueError, match="pressure"):
            w.write(0.2, u, p[:-1])
    finally:
        w.close()
    w.close()  # idempotent
    assert w.closed
    with pytest.raises(ValueError, match="closed"):
        w.write(0.3, u, p)
    with pytest.raises(ValueError, match=".xdmf"):
        output.FluidWriter(tmp_path / "f.h5", spaces)
    assert len(_read_series(tmp_path / "f.xdmf")[2]) == 2


# -------------------------------------------------------------------------------------- solid


def _field(x):
    """A smooth vector field of the points (n, dim), not a polynomial of degree <= 2."""
    return np.stack([np.sin(1.0 + x.sum(axis=1) * (c + 1)) for c in range(x.shape[1])], axis=1)


@pytest.mark.parametrize(
    "make",
    [
        lambda: meshes.rectangle((0.0, 0.0), (2.0, 1.0), (3, 2), "P2"),
        lambda: meshes.rectangle((0.0, 0.0), (2.0, 1.0), (3, 2), "Q1"),
        lambda: meshes.box((0.0, 0.0, 0.0), (2.0, 1.0, 1.0), (2, 1, 1), "Q2"),
        lambda: meshes.box((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), (1, 1, 1), "P2"),
    ],
    ids=["P2-tri", "Q1-quad", "Q2-hex", "P2-tet"],
)
def test_solid_series_vertex_values(tmp_path, make):
    solid = make()
    nodes = solid.nodes()  # scalar DoF points, in the basis's order
    dim = solid.dim
    assert nodes.shape[0] > solid.nvertices or solid.order == 1
    with output.SolidWriter(tmp_path / "solid.xdmf", solid) as w:
        for t, s in ((0.0, 0.0), (0.5, 1.0)):
            d = s * _field(nodes)
            w.write(t, d, J=1.0 + s * nodes[:, 0], sigma=s * _field(nodes)[:, ::-1])
    points, blocks, steps = _read_series(tmp_path / "solid.xdmf")
    np.testing.assert_array_equal(points, solid.mesh.p.T)
    expected_type = {"tri": "triangle", "quad": "quad", "tet": "tetra", "hex": "hexahedron"}[solid.cell_type]
    assert [b.type for b in blocks] == [expected_type]
    assert blocks[0].data.shape == (solid.nelements, solid.mesh.t.shape[0])
    assert [t for t, _, _ in steps] == [0.0, 0.5]
    for (_t, pd, cd), s in zip(steps, (0.0, 1.0)):
        disp = pd["displacement"]
        assert disp.shape == (solid.nvertices, 3)
        np.testing.assert_allclose(disp[:, :dim], s * _field(points[:, :dim]), rtol=0, atol=1e-14)
        np.testing.assert_array_equal(disp[:, dim:], 0.0)
        np.testing.assert_allclose(pd["J"], 1.0 + s * points[:, 0], rtol=0, atol=1e-14)
        assert pd["sigma"].shape == (solid.nvertices, 3)
        np.testing.assert_allclose(pd["sigma"][:, :dim], s * _field(points[:, :dim])[:, ::-1], rtol=0, atol=1e-14)
        np.testing.assert_array_equal(cd["part"][0], 0)  # no named subdomains
    if solid.cell_type == "hex":  # meshio's vertex order (to_meshio reorders scikit-fem's)
        np.testing.assert_allclose(_signed_measures(points, "hexahedron", blocks[0].data), 1.0, rtol=1e-12)


def test_solid_series_parts_and_bad_input(tmp_path):
    solid = meshes.valve_leaflets(cells_through=2, cells_along=4, element="P2")
    n = solid.nodes().shape[0]
    with output.SolidWriter(tmp_path / "valve.xdmf", solid) as w:
        w.write(0.0, np.zeros((n, 2)))
        w.write(1e-3, np.ones(2 * n))  # the interleaved vector-DoF form
        with pytest.raises(ValueError, match="displacement"):
            w.write(2e-3, np.zeros((n, 3)))
        with pytest.raises(ValueError, match="J"):
            w.write(2e-3, np.zeros((n, 2)), J=np.zeros(n + 1))
    points, blocks, steps = _read_series(tmp_path / "valve.xdmf")
    centroid_y = points[blocks[0].data, 1].mean(axis=1)
    part = steps[0][2]["part"][0]
    np.testing.assert_array_equal(part, np.where(centroid_y < 0.8, 1, 2))  # sorted names: lower 1, upper 2
    np.testing.assert_array_equal(steps[1][1]["displacement"][:, :2], 1.0)

    # overlapping subdomains have no tag per cell: no "part", the rest as before
    base = meshes.rectangle((0.0, 0.0), (1.0, 1.0), (2, 1), "P1")
    overlapping = meshes.SolidMesh(base.mesh, "P1", subdomains={"a": [0, 1], "b": [1, 2]})
    with output.SolidWriter(tmp_path / "overlap.xdmf", overlapping) as w:
        w.write(0.0, np.ones((overlapping.nvertices, 2)))
    _, blocks, steps = _read_series(tmp_path / "overlap.xdmf")
    assert blocks[0].data.shape == (4, 3) and steps[0][2] == {}
    np.testing.assert_array_equal(steps[0][1]["displacement"][:, :2], 1.0)


# ---------------------------------------------------------------------------------------- CSV


def test_probe_csv_write_append_truncate(tmp_path):
    path = tmp_path / "probes.csv"
    with output.ProbeCSV(path, ["tip_x", "tip_y"], flush_interval=0.0) as pc:
        for k in range(5):
            pc.write(0.1 * k, [k, -k])
        assert output.read_probes(path)[1].shape == (5, 3)  # flushed while open
    assert path.read_text().splitlines()[0] == "time,tip_x,tip_y"
    cols, rows = output.read_probes(path)
    assert cols == ["tip_x", "tip_y"]
    np.testing.assert_array_equal(rows[:, 0], 0.1 * np.arange(5))
    np.testing.assert_array_equal(rows[:, 1:], np.stack([np.arange(5), -np.arange(5)], axis=1))

    # a resumed run: continue from the checkpoint at t = 0.2, rows after it dropped
    with path.open("a") as f:
        f.write("0.5,5.0")  # a line cut off by a crash
    with output.ProbeCSV(path, ["tip_x", "tip_y"], append=True) as pc:
        assert pc.last_time == pytest.approx(0.4)
        assert pc.truncate_after(0.2) == 3
        assert pc.last_time == pytest.approx(0.2)
        pc.write(0.3, {"tip_y": -30.0, "tip_x": 30.0})
        with pytest.raises(ValueError, match="missing"):
            pc.write(0.4, {"tip_x": 1.0})
        with pytest.raises(ValueError, match="expected 2"):
            pc.write(0.4, [1.0, 2.0, 3.0])
    rows = output.read_probes(path)[1]
    np.testing.assert_allclose(rows, [[0.0, 0, 0], [0.1, 1, -1], [0.2, 2, -2], [0.3, 30, -30]])
    assert len(path.read_text().splitlines()) == 5  # header + 4 rows: the cut-off line is gone

    with output.ProbeCSV(path, ["tip_x", "tip_y"], append=True) as pc:
        pc.truncate_after(0.2, keep_equal=False)
    np.testing.assert_allclose(output.read_probes(path)[1][:, 0], [0.0, 0.1])

    with pytest.raises(ValueError, match="header"):
        output.ProbeCSV(path, ["tip_x"], append=True)
    with output.ProbeCSV(path, ["a"]) as pc:  # without append: a new file
        pc.write(1.0, [2.0])
    assert path.read_text() == "time,a\n1.0,2.0\n"
    with output.ProbeCSV(tmp_path / "new.csv", ["a"], append=True) as pc:  # append, no file yet
        pc.write(0.0, [1.0])
    assert (tmp_path / "new.csv").read_text() == "time,a\n0.0,1.0\n"
    with pytest.raises(ValueError, match="columns"):
        output.ProbeCSV(tmp_path / "bad.csv", ["time"])


def test_plot_probes_writes_png(tmp_path):
    pytest.importorskip("matplotlib")
    path = tmp_path / "probes.csv"
    t = np.linspace(0.0, 1.0, 21)
    with output.ProbeCSV(path, ["tip_x", "tip_y"]) as pc:
        for tk in t:
            pc.write(tk, [np.sin(tk), np.cos(tk)])
    ref = [("Kamensky 2015", np.stack([t, np.sin(t) + 0.01], axis=1)), ("other", np.stack([t, np.sin(t)], axis=1))]
    png = output.plot_probes(path, tmp_path / "probes.png", references={"tip_x": ref}, title="valve tip")
    assert png == str(tmp_path / "probes.png")
    data = (tmp_path / "probes.png").read_bytes()
    assert data.startswith(b"\x89PNG\r\n\x1a\n") and len(data) > 1000
    with pytest.raises(ValueError, match="unknown columns"):
        output.plot_probes(path, tmp_path / "x.png", references={"nope": ref})
    assert not (tmp_path / "x.png").exists()
    with output.ProbeCSV(tmp_path / "empty.csv", ["a"]):  # a run stopped before its first sample
        pass
    assert output.plot_probes(tmp_path / "empty.csv", tmp_path / "empty.png") == str(tmp_path / "empty.png")
    assert (tmp_path / "empty.png").read_bytes().startswith(b"\x89PNG")
