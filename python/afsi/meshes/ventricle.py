"""The truncated-ellipsoid left ventricle of Land et al. (2015), problems 2 and 3, meshed with
tetrahedra by gmsh (pip package ``gmsh``, imported on first use), and its exact wall volume."""

from __future__ import annotations

import contextlib
import math

import numpy as np
import skfem

from .mesh import SolidMesh, _check_cells, _compact, _match_facets, _parse_element

__all__ = ["VENTRICLE_PROBES", "truncated_ellipsoid_volume", "ventricle", "ventricle_fibres", "ventricle_volume", "wall_coordinate"]

VENTRICLE_PROBES: dict[str, tuple[float, float, float]] = {
    "endocardial_apex": (0.0, 0.0, -17.0),
    "epicardial_apex": (0.0, 0.0, -20.0),
    "midwall_apex": (0.0, 0.0, -18.5),
}
"""Reference points of Land et al. (2015) problems 2 and 3 (mm). The two apices are mesh vertices
of :func:`ventricle`; the apex end of the mid-wall line (u = -pi, t = 1/2) lies inside the wall."""


def truncated_ellipsoid_volume(rs: float, rl: float, z_base: float) -> float:
    """Volume of the spheroid (x^2 + y^2) / rs^2 + z^2 / rl^2 <= 1 below the plane z = z_base:
    pi rs^2 integral_{-rl}^{z_base} (1 - z^2 / rl^2) dz."""
    zb = min(max(z_base, -rl), rl)
    return math.pi * rs**2 * ((zb + rl) - (zb**3 + rl**3) / (3.0 * rl**2))


def ventricle_volume(rs_endo: float = 7.0, rl_endo: float = 17.0, rs_epi: float = 10.0, rl_epi: float = 20.0, z_base: float = 5.0) -> float:
    """The exact wall volume of the truncated-ellipsoid ventricle (epicardial minus endocardial)."""
    return truncated_ellipsoid_volume(rs_epi, rl_epi, z_base) - truncated_ellipsoid_volume(rs_endo, rl_endo, z_base)


def wall_coordinate(
    X: np.ndarray, rs_endo: float = 7.0, rl_endo: float = 17.0, rs_epi: float = 10.0, rl_epi: float = 20.0, iterations: int = 60
) -> np.ndarray:
    """Land et al.'s transmural coordinate ``t`` ``(n,)`` of points ``X`` ``(n, 3)``: the ``t`` in
    [0, 1] (0 on the endocardium, 1 on the epicardium) of the spheroid (x^2 + y^2) / rs(t)^2 +
    z^2 / rl(t)^2 = 1 through the point, with rs(t), rl(t) linear between the two surfaces. By
    bisection (the left side falls as t grows); points just off the wall (a straight cell's
    nodes) are clipped to the nearer surface."""
    X = np.asarray(X, dtype=float)
    rho2, z2 = X[:, 0] ** 2 + X[:, 1] ** 2, X[:, 2] ** 2

    def g(t: np.ndarray) -> np.ndarray:
        return rho2 / (rs_endo + t * (rs_epi - rs_endo)) ** 2 + z2 / (rl_endo + t * (rl_epi - rl_endo)) ** 2 - 1.0

    lo, hi = np.zeros(len(X)), np.ones(len(X))
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        out = g(mid) > 0  # still outside the spheroid at mid: t is larger
        lo, hi = np.where(out, mid, lo), np.where(out, hi, mid)
    return 0.5 * (lo + hi)


def ventricle_fibres(
    X: np.ndarray,
    endo: float = 90.0,
    epi: float = -90.0,
    rs_endo: float = 7.0,
    rl_endo: float = 17.0,
    rs_epi: float = 10.0,
    rl_epi: float = 20.0,
) -> dict[str, np.ndarray]:
    """The fibre frame of Land et al. (2015) problem 3 at points ``X`` ``(n, 3)`` of the wall:
    ``f``, ``s``, ``n`` unit vectors ``(n, 3)``.

    From the wall's parametrization x = rs(t) sin u cos v, y = rs(t) sin u sin v, z = rl(t) cos u
    (:func:`wall_coordinate` gives t): ``e_v`` the circumferential direction dx/dv, ``e_u`` the
    longitudinal one dx/du (apex to base, on the surface of constant t) and ``s`` the outward
    normal of that surface (transmural). The fibre makes the helix angle ``alpha`` with the
    circumferential direction, ``f = cos(alpha) e_v + sin(alpha) e_u``, with alpha linear in t from
    ``endo`` (t = 0) to ``epi`` (t = 1) degrees; ``n = f x s``. On the long axis (the apex), where
    v is undefined, v = 0 is taken."""
    X = np.asarray(X, dtype=float)
    t = wall_coordinate(X, rs_endo, rl_endo, rs_epi, rl_epi)
    rs, rl = rs_endo + t * (rs_epi - rs_endo), rl_endo + t * (rl_epi - rl_endo)
    x, y, z = X.T
    rho = np.hypot(x, y)
    axis = rho < 1e-9 * max(rs_epi, rl_epi)
    cv, sv = np.where(axis, 1.0, x / np.where(axis, 1.0, rho)), np.where(axis, 0.0, y / np.where(axis, 1.0, rho))
    e_v = np.stack([-sv, cv, np.zeros_like(x)], axis=1)
    # u in [-pi, 0) on the wall below the equator and above it up to the base: sin u = -rho / rs
    # (rho clipped to the spheroid through the point), cos u = z / rl
    su, cu = -np.minimum(rho / rs, 1.0), np.clip(z / rl, -1.0, 1.0)
    # dx/du = (rs cos u cos v', rs cos u sin v', -rl sin u) with (cos v', sin v') = -(cv, sv) (sin u < 0)
    e_u = np.stack([-rs * cu * cv, -rs * cu * sv, -rl * su], axis=1)
    e_u /= np.linalg.norm(e_u, axis=1, keepdims=True)
    s = np.stack([x / rs**2, y / rs**2, z / rl**2], axis=1)
    s /= np.linalg.norm(s, axis=1, keepdims=True)
    alpha = np.deg2rad(endo + t * (epi - endo))[:, None]
    f = np.cos(alpha) * e_v + np.sin(alpha) * e_u
    return {"f": f, "s": s, "n": np.cross(f, s)}


def _import_gmsh():
    try:
        import gmsh  # noqa: PLC0415
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("afsi.meshes.ventricle meshes with gmsh: pip install gmsh") from exc
    return gmsh


_MODEL = "afsi_ventricle"  # the temporary gmsh model
_PARTS = ("endocardium", "epicardium", "base")


def ventricle(
    h: float = 2.0,
    element: str = "P2",
    *,
    layers: int | None = None,
    rs_endo: float = 7.0,
    rl_endo: float = 17.0,
    rs_epi: float = 10.0,
    rl_epi: float = 20.0,
    z_base: float = 5.0,
) -> SolidMesh:
    """Land et al. (2015) truncated-ellipsoid left ventricle (mm), tetrahedra by gmsh.

    The wall between the spheroids (x^2 + y^2) / rs^2 + z^2 / rl^2 = 1 with (rs, rl) = (7, 17)
    (endocardium) and (10, 20) (epicardium), cut by the base plane z = 5; apex on the -z axis. This
    is the region of Land et al.'s parametrization x = rs sin u cos v, y = rs sin u sin v,
    z = rl cos u with u in [-pi, -arccos(5 / rl)], built here with OpenCASCADE (two dilated
    spheres, cut, intersected with a half space) and meshed with gmsh's Delaunay mesher with
    maximum size ``h`` (mm). Vertices lie on the curved surfaces; the cells are straight, so the
    mesh volume converges to :func:`ventricle_volume` like h^2. Both apices are mesh vertices.

    Sizes measured with gmsh 4.15.2 (tetrahedra / vertices / P2 nodes, relative volume error):
    h = 4: 638 / 225 / 1310, 1.0e-2; h = 3: 1047 / 363 / 2133, 9.4e-3; h = 2 (default):
    2262 / 776 / 4587, 2.8e-3, about 0.25 s; h = 1.5: 6001 / 1685 / 10726, 1.9e-3; h = 1:
    17924 / 4398 / 29704, 6.9e-4, about 0.7 s (the AFSI paper's LV mesh has 17,879 tetrahedra).

    ``layers``: instead of gmsh's tetrahedra of the solid (None or 0), ``layers`` layers of tetrahedra
    through the wall (prisms along Land et al.'s parametrization, each cut into three: gmsh
    triangulates only the mid-wall surface at size ``h``). gmsh's Delaunay tetrahedra of
    ``h >= 2.5`` span the 3 mm wall in one (1,343 of 1,434 at h = 2.5). With
    ``layers = 2`` (measured, gmsh 4.15.2; tetrahedra, relative volume error): h = 2.5: 2646,
    1.8e-2; h = 1.5: 7326, 6.5e-3; h = 1.25: 10776, 4.4e-3. Both apices, and the mid-wall
    apex for an even number of layers, are vertices.

    Boundaries ``"endocardium"``, ``"epicardium"``, ``"base"``. gmsh runs in memory, single
    threaded, with terminal output off and no files written; a gmsh session the caller already
    opened is kept (a temporary model is added and removed, changed options are restored).
    """
    if not (math.isfinite(h) and h > 0):
        raise ValueError(f"ventricle needs a mesh size h > 0 (mm), got {h}")
    family, order = _parse_element(element, "tet")
    if not (0 < rs_endo < rs_epi and 0 < rl_endo < rl_epi and -rl_endo < z_base < rl_endo):
        raise ValueError("degenerate input: ventricle needs 0 < rs_endo < rs_epi, 0 < rl_endo < rl_epi and -rl_endo < z_base < rl_endo")
    if layers is not None and (isinstance(layers, bool) or not isinstance(layers, int) or layers < 0):
        raise ValueError(f"ventricle layers must be a positive integer (or 0 or None for gmsh's tetrahedra), got {layers!r}")
    gmsh = _import_gmsh()
    if layers:
        return _layered(gmsh, h, layers, order, rs_endo, rl_endo, rs_epi, rl_epi, z_base)
    with _gmsh_model(gmsh, _MODEL, _mesh_options(h)):
        wall = _wall_geometry(gmsh.model.occ, rs_endo, rl_endo, rs_epi, rl_epi, z_base)
        gmsh.model.mesh.generate(3)
        points, tets, surfaces = _mesh_arrays(gmsh, wall)
    groups = _classify_surfaces(points, surfaces, rs_endo, rl_endo, rs_epi, rl_epi, z_base)
    return _solid_mesh(points, tets, groups, order)


def _layered(gmsh, h: float, layers: int, order: int, rs_endo: float, rl_endo: float, rs_epi: float, rl_epi: float, z_base: float) -> SolidMesh:
    """The wall as ``layers`` layers of prisms, each cut into three tetrahedra, along Land et
    al.'s parametrization: gmsh triangulates the mid-wall spheroid (t = 1/2) below the base at
    size ``h``; a node at (u, v) there gives the points x = rs(t) sin u' cos v,
    y = rs(t) sin u' sin v, z = rl(t) cos u' at t = k / layers, with rs(t), rl(t) linear from the
    endocardium (t = 0) to the epicardium (t = 1) and u' the node's angle from the apex scaled so
    that the base (u = -arccos(z_base / rl(t))) stays on the plane z = z_base."""

    def radii(t):
        return rs_endo + t * (rs_epi - rs_endo), rl_endo + t * (rl_epi - rl_endo)

    rs_mid, rl_mid = radii(0.5)
    with _gmsh_model(gmsh, _MODEL, _mesh_options(h)):
        occ = gmsh.model.occ
        cap = occ.addSphere(0.0, 0.0, 0.0, 1.0)
        occ.dilate([(3, cap)], 0.0, 0.0, 0.0, rs_mid, rs_mid, rl_mid)
        margin = 1.0 + 0.1 * rl_mid
        half = occ.addBox(
            -rs_mid - margin, -rs_mid - margin, -rl_mid - margin, 2 * (rs_mid + margin), 2 * (rs_mid + margin), z_base + rl_mid + margin
        )
        cap, _ = occ.intersect([(3, cap)], [(3, half)])
        occ.synchronize()
        gmsh.model.mesh.generate(2)
        tags, xyz, _ = gmsh.model.mesh.getNodes()
        xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
        index = np.full(int(tags.max()) + 1, -1, dtype=np.int64)
        index[np.asarray(tags, dtype=np.int64)] = np.arange(tags.size)
        pieces = []
        for _dim, tag in gmsh.model.getBoundary(cap, oriented=False, combined=True):
            _, nodes = gmsh.model.mesh.getElementsByType(2, tag)
            t = index[np.asarray(nodes, dtype=np.int64)].reshape(-1, 3)
            if not np.allclose(xyz[np.unique(t), 2], z_base, atol=1e-6 * rl_mid):  # not the base disc
                pieces.append(t)
    used, inverse = np.unique(np.vstack(pieces), return_inverse=True)
    tris = inverse.reshape(-1, 3)
    q = xyz[used]
    rho = np.hypot(q[:, 0], q[:, 1])
    w = np.arctan2(rho / rs_mid, -q[:, 2] / rl_mid)  # angle from the apex, u + pi
    direction = np.divide(q[:, :2], rho[:, None], out=np.zeros((q.shape[0], 2)), where=rho[:, None] > 1e-12 * rl_mid)
    w_base_mid = math.pi - math.acos(z_base / rl_mid)
    m = q.shape[0]
    shells = []
    for k in range(layers + 1):
        rs, rl = radii(k / layers)
        wk = w * (math.pi - math.acos(z_base / rl)) / w_base_mid
        pk = np.column_stack([rs * np.sin(wk)[:, None] * direction, -rl * np.cos(wk)])
        pk[np.isclose(w, w_base_mid, rtol=0, atol=1e-9), 2] = z_base  # the base ring exactly on the plane
        shells.append(pk)
    points = np.vstack(shells)
    # Each prism (a, b, c) -> (a', b', c') with a < b < c is cut into (a, b, c, c'), (a, b, b', c'),
    # (a, a', b', c'): every quadrilateral side is cut along the diagonal from its lower-numbered
    # bottom corner, the same in both prisms that share it, so the tetrahedra are conforming.
    s = np.sort(tris, axis=1)
    a, b, c = s[:, 0], s[:, 1], s[:, 2]
    prisms = []
    for k in range(layers):
        lo, hi = k * m, (k + 1) * m
        prisms += [np.column_stack(v) for v in ((a + lo, b + lo, c + lo, c + hi), (a + lo, b + lo, b + hi, c + hi), (a + lo, a + hi, b + hi, c + hi))]
    tets = np.vstack(prisms)
    e = points[tets[:, 1:]] - points[tets[:, :1]]
    flip = np.linalg.det(e) < 0
    tets[flip, 0], tets[flip, 1] = tets[flip, 1], tets[flip, 0].copy()
    mesh = skfem.MeshTet1(np.ascontiguousarray(points.T), np.ascontiguousarray(tets.T))
    _check_cells(mesh, "tet")
    facets = mesh.boundary_facets()
    layer = mesh.facets[:, facets] // m  # (3, facets): the layer of each corner
    bnd = {
        "endocardium": facets[np.all(layer == 0, axis=0)],
        "epicardium": facets[np.all(layer == layers, axis=0)],
        "base": facets[~(np.all(layer == 0, axis=0) | np.all(layer == layers, axis=0))],
    }
    return SolidMesh(mesh, order, bnd, check=False)


def _mesh_options(h: float) -> dict[str, float]:
    """gmsh's options for :func:`ventricle`: silent, single threaded, linear tetrahedra of size
    at most ``h`` by the Delaunay mesher, optimized."""
    return {
        "General.Terminal": 0,
        "General.Verbosity": 0,
        "General.NumThreads": 1,
        "Mesh.MeshSizeMax": float(h),
        "Mesh.MeshSizeMin": 0.0,
        "Mesh.MeshSizeFromCurvature": 0,
        "Mesh.MeshSizeFromPoints": 1,
        "Mesh.MeshSizeExtendFromBoundary": 1,
        "Mesh.ElementOrder": 1,
        "Mesh.Algorithm3D": 1,
        "Mesh.Optimize": 1,
    }


@contextlib.contextmanager
def _gmsh_model(gmsh, name: str, options: dict[str, float]):
    """A temporary gmsh model ``name`` with ``options`` set: gmsh is initialized (and finalized
    afterwards) unless the caller already opened a session, whose options and current model are
    then restored."""
    opened = not gmsh.isInitialized()
    if opened:
        try:
            gmsh.initialize(readConfigFiles=False, interruptible=False)
        except TypeError:  # older gmsh without the interruptible flag
            gmsh.initialize(readConfigFiles=False)
    saved = {}
    previous_model = None
    try:
        for key, val in options.items():
            saved[key] = gmsh.option.getNumber(key)
            gmsh.option.setNumber(key, val)
        if not opened:
            try:
                previous_model = gmsh.model.getCurrent()
            except Exception:  # noqa: BLE001 - no current model
                previous_model = None
        gmsh.model.add(name)
        yield
    finally:
        try:
            if gmsh.model.getCurrent() == name:
                gmsh.model.remove()
        except Exception:  # noqa: BLE001 - keep the original error
            pass
        if opened:
            gmsh.finalize()
        else:
            for key, val in saved.items():
                gmsh.option.setNumber(key, val)
            if previous_model:
                try:
                    gmsh.model.setCurrent(previous_model)
                except Exception:  # noqa: BLE001
                    pass


def _wall_geometry(occ, rs_endo: float, rl_endo: float, rs_epi: float, rl_epi: float, z_base: float):
    """The wall in OpenCASCADE (``gmsh.model.occ``, synchronized): the epicardial spheroid minus
    the endocardial one, intersected with the half space below ``z = z_base``; its dimtags."""
    outer = occ.addSphere(0.0, 0.0, 0.0, 1.0)
    occ.dilate([(3, outer)], 0.0, 0.0, 0.0, rs_epi, rs_epi, rl_epi)
    inner = occ.addSphere(0.0, 0.0, 0.0, 1.0)
    occ.dilate([(3, inner)], 0.0, 0.0, 0.0, rs_endo, rs_endo, rl_endo)
    margin = 1.0 + 0.1 * rl_epi
    half = occ.addBox(-rs_epi - margin, -rs_epi - margin, -rl_epi - margin, 2 * (rs_epi + margin), 2 * (rs_epi + margin), z_base + rl_epi + margin)
    wall, _ = occ.cut([(3, outer)], [(3, inner)])
    wall, _ = occ.intersect(wall, [(3, half)])
    occ.synchronize()
    return wall


def _mesh_arrays(gmsh, wall) -> tuple[np.ndarray, np.ndarray, dict[int, np.ndarray]]:
    """The meshed model's points ``(n, 3)``, tetrahedra ``(m, 4)`` and, per boundary surface
    entity of ``wall``, its triangles ``(k, 3)`` (0-based point indices)."""
    tags, xyz, _ = gmsh.model.mesh.getNodes()
    points = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    index = np.full(int(tags.max()) + 1, -1, dtype=np.int64)
    index[np.asarray(tags, dtype=np.int64)] = np.arange(tags.size)
    _, tet_nodes = gmsh.model.mesh.getElementsByType(4)  # 4-node tetrahedra
    tets = index[np.asarray(tet_nodes, dtype=np.int64)].reshape(-1, 4)
    surfaces = {}
    for _dim, tag in gmsh.model.getBoundary(wall, oriented=False, combined=True):
        _, tri_nodes = gmsh.model.mesh.getElementsByType(2, tag)  # 3-node triangles
        surfaces[tag] = index[np.asarray(tri_nodes, dtype=np.int64)].reshape(-1, 3)
    return points, tets, surfaces


def _classify_surfaces(
    points: np.ndarray, surfaces: dict[int, np.ndarray], rs_endo: float, rl_endo: float, rs_epi: float, rl_epi: float, z_base: float
) -> dict[str, list[np.ndarray]]:
    """The surface entities' triangles grouped as endocardium, epicardium and base, by where
    their vertices lie (on the base plane, else nearer to which spheroid)."""
    groups: dict[str, list[np.ndarray]] = {name: [] for name in _PARTS}
    for tris in surfaces.values():
        q = points[np.unique(tris)]
        if np.allclose(q[:, 2], z_base, atol=1e-6 * rl_epi):
            groups["base"].append(tris)
            continue
        r2 = q[:, 0] ** 2 + q[:, 1] ** 2
        endo = np.median(np.abs(r2 / rs_endo**2 + q[:, 2] ** 2 / rl_endo**2 - 1.0))
        epi = np.median(np.abs(r2 / rs_epi**2 + q[:, 2] ** 2 / rl_epi**2 - 1.0))
        groups["endocardium" if endo < epi else "epicardium"].append(tris)
    return groups


def _solid_mesh(points: np.ndarray, tets: np.ndarray, groups: dict[str, list[np.ndarray]], order: int) -> SolidMesh:
    """The :class:`SolidMesh` of the tetrahedra (unused points dropped) with the grouped
    triangles as its boundaries, each of which must be non-empty."""
    points, tets, facet_sets = _compact(points, tets, {k: np.vstack(v) for k, v in groups.items() if v})
    mesh = skfem.MeshTet1(np.ascontiguousarray(points.T), np.ascontiguousarray(tets.T))
    _check_cells(mesh, "tet")
    bnd = {name: _match_facets(mesh, f, name) for name, f in facet_sets.items()}
    for name in _PARTS:
        if name not in bnd or bnd[name].size == 0:
            raise RuntimeError(f"gmsh returned no {name} surface triangles")  # pragma: no cover
    return SolidMesh(mesh, order, bnd, check=False)
