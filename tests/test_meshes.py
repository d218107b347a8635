"""Tests of afsi.meshes: the Lagrangian solid meshes (geometry, named parts, spaces, I/O, errors)."""

import math

import numpy as np
import pytest
import skfem

from afsi import meshes

gmsh = pytest.importorskip("gmsh", reason="afsi.meshes.ventricle and the .msh tests need gmsh (pip install gmsh)")
meshio = pytest.importorskip("meshio", reason="afsi.meshes.read needs meshio (pip install meshio)")


def _facet_coords(solid, name):
    """The vertex coordinates of the facets of a boundary, shape (dim, vertices per facet, n)."""
    return solid.mesh.p[:, solid.mesh.facets[:, solid.facets(name)]]


def _facet_keys(solid, name):
    """A boundary as a set of facets, each facet the sorted tuple of its rounded vertex coordinates."""
    x = _facet_coords(solid, name)
    return {tuple(sorted(tuple(np.round(x[:, j, k], 9)) for j in range(x.shape[1]))) for k in range(x.shape[2])}


def _cell_keys(solid, name):
    x = solid.mesh.p[:, solid.mesh.t[:, solid.elements(name)]].mean(axis=1)
    return {tuple(np.round(c, 9)) for c in x.T}


# ---------------------------------------------------------------------------- structured meshes


@pytest.mark.parametrize("element", meshes.ELEMENTS)
def test_rectangle_area_boundaries_and_nodes(element):
    s = meshes.rectangle((-1.0, 0.5), (2.0, 2.5), (6, 4), element)
    assert s.dim == 2 and s.order == int(element[1]) and s.element_name == element
    assert s.cell_type == ("tri" if element[0] == "P" else "quad")
    assert s.nelements == (48 if element[0] == "P" else 24)
    assert s.volume() == pytest.approx(6.0, rel=1e-13)
    expected = {"x-": (0, -1.0, 2.0), "x+": (0, 2.0, 2.0), "y-": (1, 0.5, 3.0), "y+": (1, 2.5, 3.0)}
    assert set(s.boundaries) == set(expected)
    for name, (axis, value, length) in expected.items():
        assert np.allclose(_facet_coords(s, name)[axis], value)
        assert s.boundary_measure(name) == pytest.approx(length, rel=1e-13)
    # the four sides cover the boundary exactly once
    allb = np.concatenate([s.boundaries[k] for k in expected])
    assert np.array_equal(np.sort(allb), np.sort(s.mesh.boundary_facets()))
    # P2/Q2 nodes form the lattice of spacing h / 2 (13 x 9 points), P1/Q1 nodes the vertices
    n = 13 * 9 if s.order == 2 else 7 * 5
    x = s.nodes()
    assert x.shape == (n, 2) and len({tuple(np.round(p, 12)) for p in x}) == n


@pytest.mark.parametrize("element", meshes.ELEMENTS)
def test_box_volume_boundaries_and_p2_lattice(element):
    s = meshes.box((0.0, 0.0, 0.0), (2.0, 1.0, 3.0), (2, 3, 4), element)
    assert s.dim == 3 and s.nelements == (6 if element[0] == "P" else 1) * 24
    assert s.volume() == pytest.approx(6.0, rel=1e-13)
    areas = {"x-": 3.0, "x+": 3.0, "y-": 6.0, "y+": 6.0, "z-": 2.0, "z+": 2.0}
    assert set(s.boundaries) == set(areas)
    for name, area in areas.items():
        axis, value = "xyz".index(name[0]), (0.0 if name[1] == "-" else (2.0, 1.0, 3.0)["xyz".index(name[0])])
        assert np.allclose(_facet_coords(s, name)[axis], value)
        assert s.boundary_measure(name) == pytest.approx(area, rel=1e-13)
    x = s.nodes()
    if s.order == 2:  # Kuhn tets: edge midpoints fill the half-spacing lattice, like Q2
        assert x.shape == (5 * 7 * 9, 3)
        lattice = np.round(x / [0.5, 1 / 6, 0.375], 9)
        assert np.allclose(lattice, np.round(lattice)) and len({tuple(p) for p in lattice}) == 315
    else:
        assert x.shape == (3 * 4 * 5, 3)


def test_land_beam():
    s = meshes.land_beam()
    assert s.element_name == "P2" and s.nelements == 240 and s.nodes().shape == (525, 3)
    assert s.volume() == pytest.approx(10.0, rel=1e-13)
    assert set(s.boundaries) == {"x-", "x+", "y-", "y+", "z-", "z+"}
    assert np.allclose(_facet_coords(s, "x-")[0], 0.0) and s.boundary_measure("x-") == pytest.approx(1.0)
    assert np.allclose(_facet_coords(s, "z-")[2], 0.0) and s.boundary_measure("z-") == pytest.approx(10.0)
    # the reported point is a vertex (so a node for every element)
    assert np.min(np.linalg.norm(s.mesh.p.T - meshes.LAND_BEAM_PROBE, axis=1)) < 1e-12
    coarse = meshes.land_beam((10, 1, 1), "Q2")
    assert coarse.nelements == 10 and np.min(np.linalg.norm(coarse.nodes() - meshes.LAND_BEAM_PROBE, axis=1)) < 1e-12


# ---------------------------------------------------------------------------------- 2D valve


@pytest.mark.parametrize("element", ["P2", "Q1"])
def test_valve_leaflets_geometry(element):
    s = meshes.valve_leaflets(element=element)
    assert set(s.subdomains) == {"all", "lower", "upper"}
    lower, upper = s.subdomains["lower"], s.subdomains["upper"]
    assert np.intersect1d(lower, upper).size == 0
    assert np.array_equal(np.union1d(lower, upper), np.arange(s.nelements))
    assert s.volume("lower") == pytest.approx(0.0212 * 0.7, rel=1e-12)
    assert s.volume("upper") == pytest.approx(0.0212 * 0.7, rel=1e-12)
    for _name, els in (("lower", lower), ("upper", upper)):
        x = s.mesh.p[:, np.unique(s.mesh.t[:, els])]
        assert x[0].min() == pytest.approx(1.9788, abs=1e-12) and x[0].max() == pytest.approx(2.0, abs=1e-12)
        assert x[0].max() - x[0].min() == pytest.approx(0.0212, abs=1e-12)  # thickness
    ylo = s.mesh.p[1, np.unique(s.mesh.t[:, lower])]
    yup = s.mesh.p[1, np.unique(s.mesh.t[:, upper])]
    assert (ylo.min(), ylo.max()) == pytest.approx((0.0, 0.7), abs=1e-12)
    assert (yup.min(), yup.max()) == pytest.approx((0.91, 1.61), abs=1e-12)
    assert yup.min() - ylo.max() == pytest.approx(0.21, abs=1e-12)  # the gap between the tips
    # the two leaflets share no vertex
    assert np.intersect1d(np.unique(s.mesh.t[:, lower]), np.unique(s.mesh.t[:, upper])).size == 0
    where = {"lower_tether": 0.0, "lower_tip": 0.7, "upper_tip": 0.91, "upper_tether": 1.61}
    for name, y in where.items():
        x = _facet_coords(s, name)
        assert np.allclose(x[1], y) and s.boundary_measure(name) == pytest.approx(0.0212, rel=1e-12)
        els = s.mesh.f2t[0, s.facets(name)]
        assert np.all(np.isin(els, lower if name.startswith("lower") else upper))
    for name in ("lower_x-", "lower_x+", "upper_x-", "upper_x+"):
        assert s.boundary_measure(name) == pytest.approx(0.7, rel=1e-12)
        assert np.allclose(_facet_coords(s, name)[0], 1.9788 if name.endswith("-") else 2.0)
    # the probe is a vertex (two cells through the thickness)
    assert meshes.valve_tip_probe() == pytest.approx(meshes.VALVE_TIP_PROBE, abs=1e-15)
    assert np.min(np.linalg.norm(s.mesh.p.T - meshes.VALVE_TIP_PROBE, axis=1)) < 1e-12


def test_valve_leaflets_counts():
    s = meshes.valve_leaflets(cells_through=2, cells_along=40)
    assert s.nelements == 2 * 2 * 2 * 40
    assert s.nodes().shape == (2 * 5 * 81, 2)  # two P2 lattices of 5 x 81 points
    assert meshes.valve_leaflets(cells_along=10, element="Q2").nodes().shape == (2 * 5 * 21, 2)


# ------------------------------------------------------------------------------ left ventricle


def _spheroid_cap_area(rs, rl, z_base):
    """Area of x^2 + y^2 = rs^2 sin^2 u, z = rl cos u for u from the apex (pi) to the base."""
    from scipy.integrate import quad

    u0 = math.acos(z_base / rl)
    val, _ = quad(lambda u: 2 * math.pi * rs * math.sin(u) * math.hypot(rs * math.cos(u), rl * math.sin(u)), u0, math.pi)
    return val


def test_ventricle_volume_and_surfaces():
    exact = meshes.ventricle_volume()
    # the closed form against a direct integral of the cross sections
    from scipy.integrate import quad

    def section(z):
        out = math.pi * 100 * (1 - z * z / 400)
        return out - (math.pi * 49 * (1 - z * z / 289) if z > -17 else 0.0)

    assert exact == pytest.approx(quad(section, -20, 5, points=[-17])[0], rel=1e-10)
    errors = {}
    for h in (3.0, 1.5):
        s = meshes.ventricle(h, "P1")
        assert s.element_name == "P1" and s.cell_type == "tet"
        assert set(s.boundaries) == {"endocardium", "epicardium", "base"}
        err = abs(s.volume() - exact) / exact
        assert err < 0.1 * (h / 7.0) ** 2, (h, err)  # straight cells on curved walls: O(h^2)
        errors[h] = err
        # facets on the right surfaces
        x = _facet_coords(s, "base")
        assert np.allclose(x[2], 5.0, atol=1e-9)
        for name, (rs, rl) in (("endocardium", (7.0, 17.0)), ("epicardium", (10.0, 20.0))):
            x = _facet_coords(s, name)
            level = (x[0] ** 2 + x[1] ** 2) / rs**2 + x[2] ** 2 / rl**2
            assert np.allclose(level, 1.0, atol=1e-6)
            assert x[2].max() <= 5.0 + 1e-9
            assert s.boundary_measure(name) == pytest.approx(_spheroid_cap_area(rs, rl, 5.0), rel=0.2 * (h / 7.0) ** 2)
        base = math.pi * (100 * (1 - 25 / 400) - 49 * (1 - 25 / 289))
        assert s.boundary_measure("base") == pytest.approx(base, rel=0.05 * (h / 7.0) ** 2)
        allb = np.concatenate([s.boundaries[k] for k in s.boundaries])
        assert np.array_equal(np.sort(allb), np.sort(s.mesh.boundary_facets()))
        # the apices are vertices; all vertices lie in the wall
        for name in ("endocardial_apex", "epicardial_apex"):
            assert np.min(np.linalg.norm(s.mesh.p.T - meshes.VENTRICLE_PROBES[name], axis=1)) < 1e-9
        p = s.mesh.p
        r2 = p[0] ** 2 + p[1] ** 2
        assert np.all(r2 / 100 + p[2] ** 2 / 400 <= 1 + 1e-6) and np.all(r2 / 49 + p[2] ** 2 / 289 >= 1 - 1e-6)
        assert np.all(p[2] <= 5 + 1e-9)
    assert errors[1.5] < errors[3.0]
    # outward normals: they integrate to zero over the closed surface, to (0, 0, |base|) on the base
    s = meshes.ventricle(3.0, "P1")
    normal = skfem.Functional(lambda w: w.n[2])
    total = sum(normal.assemble(s.facet_basis(k, vector=False)) for k in s.boundaries)
    assert abs(total) < 1e-9 * s.boundary_measure("base")
    assert normal.assemble(s.facet_basis("base", vector=False)) == pytest.approx(s.boundary_measure("base"), rel=1e-12)
    assert normal.assemble(s.facet_basis("endocardium", vector=False)) > 0  # the cavity side points toward +z mostly


def test_ventricle_default_size_and_p2_nodes():
    s = meshes.ventricle()
    assert s.element_name == "P2"
    assert 500 < s.nelements < 5000  # coarse: quick solid-only Newton solves
    # P2 nodes: vertices and edge midpoints
    assert s.nodes().shape == (s.nvertices + s.mesh.edges.shape[1], 3)
    assert s.with_element("P1").nodes().shape == (s.nvertices, 3)


def test_layered_ventricle_has_the_layers_through_the_wall():
    # layers of prisms cut into tetrahedra along Land et al.'s parametrization: every tetrahedron
    # spans one layer, so the wall is `layers` tetrahedra thick whatever h (gmsh's Delaunay
    # tetrahedra of h >= 2.5 span the 3 mm wall in one).
    exact = meshes.ventricle_volume()
    errors = {}
    for h, layers in ((3.0, 2), (1.5, 2), (1.5, 3)):
        s = meshes.ventricle(h, "P1", layers=layers)
        assert set(s.boundaries) == {"endocardium", "epicardium", "base"}
        p = s.mesh.p
        t = s.mesh.t
        ring = s.mesh.facets[:, s.boundaries["endocardium"]]
        m = p.shape[1] // (layers + 1)  # points per layer
        assert p.shape[1] == m * (layers + 1) and s.nelements % (3 * layers) == 0
        layer = t // m
        assert np.all(layer.max(axis=0) - layer.min(axis=0) == 1)  # each tetrahedron spans one layer
        assert np.all(np.bincount(layer.min(axis=0)) == s.nelements // layers)
        assert np.all(ring < m)
        err = abs(s.volume() - exact) / exact
        assert err < 0.4 * (h / 7.0) ** 2, (h, err)
        errors[(h, layers)] = err
        x = _facet_coords(s, "base")
        assert np.allclose(x[2], 5.0, atol=1e-9)
        for name, (rs, rl) in (("endocardium", (7.0, 17.0)), ("epicardium", (10.0, 20.0))):
            x = _facet_coords(s, name)
            assert np.allclose((x[0] ** 2 + x[1] ** 2) / rs**2 + x[2] ** 2 / rl**2, 1.0, atol=1e-6)
        allb = np.concatenate([s.boundaries[k] for k in s.boundaries])
        assert np.array_equal(np.sort(allb), np.sort(s.mesh.boundary_facets()))
        for name in ("endocardial_apex", "epicardial_apex"):
            assert np.min(np.linalg.norm(p.T - meshes.VENTRICLE_PROBES[name], axis=1)) < 1e-9
        normal = skfem.Functional(lambda w: w.n[2])
        total = sum(normal.assemble(s.facet_basis(k, vector=False)) for k in s.boundaries)
        assert abs(total) < 1e-9 * s.boundary_measure("base")
    assert errors[(1.5, 2)] < errors[(3.0, 2)]
    with pytest.raises(ValueError, match="layers must be a positive integer"):
        meshes.ventricle(3.0, layers=-1)
    assert meshes.ventricle(3.0, layers=0).nelements == meshes.ventricle(3.0).nelements  # 0: gmsh's own tetrahedra


def test_ventricle_keeps_an_open_gmsh_session():
    gmsh.initialize(readConfigFiles=False, interruptible=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("mine")
        gmsh.option.setNumber("Mesh.MeshSizeMax", 123.0)
        meshes.ventricle(4.0, "P1")
        assert gmsh.isInitialized() and gmsh.model.getCurrent() == "mine"
        assert gmsh.option.getNumber("Mesh.MeshSizeMax") == 123.0
    finally:
        gmsh.finalize()


# --------------------------------------------------------------------------- spaces and DoFs


def test_basis_defaults_and_vector_layout():
    s = meshes.rectangle((0, 0), (1, 1), (2, 2), "P2")
    b = s.basis()
    assert isinstance(b.elem, skfem.ElementVector) and b.N == 2 * 25
    assert s.default_intorder() == 4 and s.with_element("P1").default_intorder() == 2
    assert s.default_intorder(3) == 3
    with pytest.raises(ValueError, match="intorder"):
        s.default_intorder(0)
    # the mass is exact with the default rule: the integral of x^2 y^2 (degree 4) over the square
    sb = s.scalar_basis()
    x = sb.doflocs
    u = sb.interpolate(x[0] ** 2)  # x^2 is in P2
    assert skfem.Functional(lambda w: w["u"] ** 2).assemble(sb, u=u) == pytest.approx(1 / 5, rel=1e-13)
    # interleaved components: vector DoF dim k + c sits at nodes[k]
    nodes = s.nodes(b)
    assert np.allclose(b.doflocs[:, 0::2].T, nodes) and np.allclose(b.doflocs[:, 1::2].T, nodes)
    assert np.allclose(s.nodes(sb), nodes) and np.allclose(s.nodes(), nodes)


def test_boundary_dofs_and_facet_basis():
    s = meshes.box((0, 0, 0), (1, 2, 3), (2, 2, 3), "P2")
    b = s.basis()
    dofs = s.boundary_dofs(b, "x-")
    nodes = s.nodes(b)
    # 5 x 7 P2 nodes on the face, 3 components each
    assert dofs.size == 3 * 5 * 7 and np.all(np.diff(dofs) > 0)
    assert np.allclose(nodes[dofs // 3, 0], 0.0)
    for c in range(3):
        dc = s.boundary_dofs(b, "x-", component=c)
        assert dc.size == 35 and np.all(dc % 3 == c)
    assert s.boundary_dofs(b, ["x-", "x+"]).size == 2 * dofs.size
    assert s.boundary_dofs(s.scalar_basis(), "z+").size == 5 * 5
    # skfem's own names work on the attached mesh
    assert np.array_equal(np.sort(b.get_dofs("x-").all()), dofs)
    # a facet basis on a boundary: area and outward normals
    fb = s.facet_basis("y+")
    assert float(fb.dx.sum()) == pytest.approx(3.0, rel=1e-13)
    assert np.allclose(fb.normals[1], 1.0) and np.allclose(fb.normals[0], 0.0)
    fb = s.facet_basis("z-", vector=False)
    assert isinstance(fb.elem, skfem.ElementTetP2) and np.allclose(fb.normals[2], -1.0)


def test_with_element_keeps_the_parts():
    s = meshes.valve_leaflets(cells_along=8)
    p1 = s.with_element("P1")
    assert p1.mesh is not None and p1.element_name == "P1" and p1.nelements == s.nelements
    assert p1.boundaries.keys() == s.boundaries.keys() and p1.subdomains.keys() == s.subdomains.keys()
    assert p1.nodes().shape == (s.nvertices, 2)
    assert s.with_element(1).element_name == "P1" and p1.with_element(2).element_name == "P2"


# ------------------------------------------------------------------------------------- meshio


def _gmsh_two_squares(path, order=1, version=4.1):
    """[0, 2] x [0, 1] and [2, 3] x [0, 1] meshed by gmsh with named and unnamed physical groups."""
    gmsh.initialize(readConfigFiles=False, interruptible=False)
    try:
        gmsh.option.setNumber("General.Terminal", 0)
        gmsh.model.add("two")
        occ = gmsh.model.occ
        a = occ.addRectangle(0, 0, 0, 2, 1)
        b = occ.addRectangle(2, 0, 0, 1, 1)
        occ.fragment([(2, a)], [(2, b)])
        occ.synchronize()
        left = right = None
        for _, tag in gmsh.model.getEntities(2):
            cx = gmsh.model.occ.getCenterOfMass(2, tag)[0]
            if cx < 2:
                left = tag
            else:
                right = tag
        wall = interface = None
        for _, tag in gmsh.model.getEntities(1):
            x0, y0, _, x1, y1, _ = gmsh.model.getBoundingBox(1, tag)
            if abs(x0) < 1e-6 and abs(x1) < 1e-6:
                wall = tag
            elif abs(x0 - 2) < 1e-6 and abs(x1 - 2) < 1e-6:
                interface = tag
        gmsh.model.addPhysicalGroup(2, [left], name="left")
        gmsh.model.addPhysicalGroup(2, [right], tag=7)
        gmsh.model.addPhysicalGroup(1, [wall], name="wall")
        gmsh.model.addPhysicalGroup(1, [interface], name="interface")
        gmsh.option.setNumber("Mesh.MeshSizeMax", 0.25)
        gmsh.model.mesh.generate(2)
        if order == 2:
            gmsh.model.mesh.setOrder(2)
        gmsh.option.setNumber("Mesh.MshFileVersion", version)
        gmsh.write(str(path))
    finally:
        gmsh.finalize()


@pytest.mark.parametrize("order,version", [(1, 4.1), (1, 2.2), (2, 4.1)])
def test_read_gmsh_physical_groups(tmp_path, order, version):
    path = tmp_path / "two.msh"
    _gmsh_two_squares(path, order, version)
    s = meshes.read(path)
    assert s.element_name == "P2" and s.cell_type == "tri" and s.dim == 2
    assert set(s.subdomains) == {"all", "left", "tag_7"}
    assert set(s.boundaries) == {"wall", "interface"}
    assert s.volume() == pytest.approx(3.0, rel=1e-12)
    assert s.volume("left") == pytest.approx(2.0, rel=1e-12) and s.volume("tag_7") == pytest.approx(1.0, rel=1e-12)
    assert np.intersect1d(s.subdomains["left"], s.subdomains["tag_7"]).size == 0
    assert np.allclose(_facet_coords(s, "wall")[0], 0.0) and s.boundary_measure("wall") == pytest.approx(1.0)
    assert np.allclose(_facet_coords(s, "interface")[0], 2.0)
    # an interior interface: each facet has cells on both sides
    assert np.all(s.mesh.f2t[1, s.facets("interface")] >= 0)
    if order == 2:  # reduced to the vertices: no orphan mid-edge points
        assert s.nvertices == np.unique(s.mesh.t).size
    renamed = meshes.read(path, element="P1", names={7: "right"})
    assert set(renamed.subdomains) == {"all", "left", "right"} and renamed.element_name == "P1"


@pytest.mark.parametrize("element", ["P2", "Q1"])
def test_write_read_round_trip_3d(tmp_path, element):
    s = meshes.box((0, 0, 0), (1, 1, 2), (2, 2, 4), element)
    # two disjoint named subdomains
    mid = s.mesh.p[:, s.mesh.t].mean(axis=1)
    s = meshes.SolidMesh(s.mesh, s.element_name, s.boundaries, {"bottom": mid[2] < 1, "top": mid[2] > 1})
    for suffix in (".msh", ".xdmf", ".vtu"):
        path = tmp_path / f"box{suffix}"
        s.write(path)
        names = None
        if suffix != ".msh":  # XDMF and VTU keep the tags, not the names
            names = {i: n for n, (i, _) in s.to_meshio().field_data.items()}
        r = meshes.read(path, s.element_name, names=names)
        assert r.element_name == s.element_name and r.nelements == s.nelements
        assert set(r.boundaries) == set(s.boundaries) and set(r.subdomains) == set(s.subdomains)
        for name in s.boundaries:
            assert _facet_keys(r, name) == _facet_keys(s, name), (suffix, name)
        for name in s.subdomains:
            assert _cell_keys(r, name) == _cell_keys(s, name), (suffix, name)
        assert r.volume("top") == pytest.approx(1.0, rel=1e-12)


def test_cells_in_no_group_stay_out_of_the_subdomains(tmp_path):
    s = meshes.rectangle((0, 0), (2, 1), (4, 2), "P1")
    mid = s.mesh.p[:, s.mesh.t].mean(axis=1)
    s = meshes.SolidMesh(s.mesh, "P1", {"x-": s.boundaries["x-"]}, {"right": mid[0] > 1})
    s.write(tmp_path / "part.msh")
    r = meshes.read(tmp_path / "part.msh", "P1")
    assert set(r.subdomains) == {"all", "right"} and set(r.boundaries) == {"x-"}  # gmsh's tag 0 is no group
    assert r.volume("right") == pytest.approx(1.0, rel=1e-12)
    with pytest.raises(ValueError, match="disjoint subdomains"):
        meshes.SolidMesh(s.mesh, "P1", subdomains={"a": mid[0] > 0.5, "b": mid[0] > 1}).to_meshio()


def test_read_hexahedra_in_meshio_order(tmp_path):
    """skfem's own meshio export orders hex vertices as VTK does; reading it back is not twisted."""
    m = skfem.MeshHex.init_tensor(np.linspace(0, 1, 3), np.linspace(0, 2, 3), np.linspace(0, 1, 2))
    path = tmp_path / "hex.vtu"
    from skfem.io.meshio import to_meshio

    meshio.write(path, to_meshio(m))
    r = meshes.read(path, "Q2")
    assert r.cell_type == "hex" and r.volume() == pytest.approx(2.0, rel=1e-12)
    assert r.subdomains.keys() == {"all"} and r.boundaries == {}


def test_from_meshio_flattens_z_and_refuses_bad_input():
    pts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], dtype=float)
    tri = np.array([[0, 1, 2], [1, 3, 2]])
    s = meshes.from_meshio(meshio.Mesh(pts, [("triangle", tri)]), "P1")
    assert s.dim == 2 and s.volume() == pytest.approx(1.0)
    tilted = pts.copy()
    tilted[3, 2] = 0.5
    with pytest.raises(ValueError, match="curved or tilted"):
        meshes.from_meshio(meshio.Mesh(tilted, [("triangle", tri)]))
    with pytest.raises(ValueError, match="degenerate input"):
        meshes.from_meshio(meshio.Mesh(pts, [("triangle", np.array([[0, 1, 2], [0, 1, 1]]))]))
    with pytest.raises(ValueError, match="no cells"):
        meshes.from_meshio(meshio.Mesh(pts, [("line", np.array([[0, 1]]))]))
    with pytest.raises(ValueError, match="mixed 2D cells"):
        meshes.from_meshio(meshio.Mesh(pts, [("triangle", tri[:1]), ("quad", np.array([[0, 1, 3, 2]]))]))
    with pytest.raises(ValueError, match="'Q1', 'Q2'"):
        meshes.from_meshio(meshio.Mesh(pts, [("quad", np.array([[0, 1, 3, 2]]))]), "P2")
    # a quad with its vertices out of order is twisted
    with pytest.raises(ValueError, match="changes sign"):
        meshes.from_meshio(meshio.Mesh(pts, [("quad", np.array([[0, 1, 2, 3]]))]), "Q1")
    # a facet group that is not made of mesh facets
    bad = meshio.Mesh(pts, [("triangle", tri), ("line", np.array([[0, 3]]))], cell_data={"tags": [np.array([1, 1]), np.array([2])]})
    with pytest.raises(ValueError, match="not facets of the mesh"):
        meshes.from_meshio(bad)
    good = meshio.Mesh(pts, [("triangle", tri), ("line", np.array([[0, 1]]))], cell_data={"tags": [np.array([1, 3]), np.array([2])]})
    g = meshes.from_meshio(good)
    assert set(g.subdomains) == {"all", "tag_1", "tag_3"} and set(g.boundaries) == {"tag_2"}


# -------------------------------------------------------------------------------------- errors


def test_error_messages():
    s = meshes.rectangle((0, 0), (1, 1), (2, 2))
    with pytest.raises(ValueError, match=r"unknown element 'P3': valid elements are 'P1', 'P2', 'Q1', 'Q2'"):
        meshes.rectangle((0, 0), (1, 1), (2, 2), "P3")
    with pytest.raises(ValueError, match=r"unknown boundary 'left': valid boundaries are 'x-', 'x\+', 'y-', 'y\+'"):
        s.facet_basis("left")
    with pytest.raises(ValueError, match="valid boundaries are"):
        s.boundary_dofs(s.basis(), "top")
    with pytest.raises(ValueError, match=r"unknown subdomain 'lower': valid subdomains are 'all'"):
        s.basis(subdomain="lower")
    with pytest.raises(ValueError, match="does not fit a mesh of triangles: use one of 'P1', 'P2'"):
        s.with_element("Q2")
    with pytest.raises(ValueError, match="degenerate input"):
        meshes.rectangle((0, 0), (1, 0), (2, 2))
    with pytest.raises(ValueError, match="positive whole number of cells"):
        meshes.box((0, 0, 0), (1, 1, 1), (2, 0, 2))
    with pytest.raises(ValueError, match="length 3"):
        meshes.box((0, 0), (1, 1), (2, 2))
    with pytest.raises(ValueError, match="leaflets overlap"):
        meshes.valve_leaflets(length=0.9)
    with pytest.raises(ValueError, match="tetrahedra: use one of 'P1', 'P2'"):
        meshes.ventricle(element="Q2")
    with pytest.raises(ValueError, match="h > 0"):
        meshes.ventricle(h=0.0)
    with pytest.raises(ValueError, match="linear geometry"):
        meshes.SolidMesh(skfem.MeshTri2.init_circle(1))
    with pytest.raises(ValueError, match="degenerate input"):
        meshes.SolidMesh(skfem.MeshTri(np.array([[0.0, 1.0, 2.0], [0.0, 0.0, 0.0]]), np.array([[0], [1], [2]])))
    with pytest.raises(ValueError, match=r"indices must lie in \[0, 8\)"):
        meshes.SolidMesh(s.mesh, "P1", subdomains={"bad": [0, 8]})
    with pytest.raises(ValueError, match="is not ElementVector"):
        s.boundary_dofs(s.with_element("P1").basis(), "x-")
    with pytest.raises(ValueError, match="no mesh file"):
        meshes.read("/nonexistent/mesh.msh")
