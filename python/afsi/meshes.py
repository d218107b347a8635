"""Lagrangian solid meshes on scikit-fem, with named boundary parts and subdomains.

A :class:`SolidMesh` is a scikit-fem mesh with **linear geometry** (``MeshTri``, ``MeshTet``,
``MeshQuad`` or ``MeshHex``), the scalar Lagrange element of the displacement on it (P1/P2 on
simplices, Q1/Q2 on quadrilaterals and hexahedra), and two dictionaries of named index sets:

- ``boundaries``: name -> sorted facet indices of ``mesh`` (columns of ``mesh.facets``);
- ``subdomains``: name -> sorted element indices (columns of ``mesh.t``); ``"all"`` is always there.

The same sets are attached to the skfem mesh (``mesh.boundaries``, ``mesh.subdomains``), so
skfem's own ``basis.get_dofs("x-")`` and ``FacetBasis(mesh, e, facets="x-")`` work as well.

DoF layout (scikit-fem's, checked by the tests): in the vector space ``ElementVector(element)`` the
components are interleaved, vector DoF ``dim * k + c`` is component ``c`` at scalar DoF ``k``, and
:meth:`SolidMesh.nodes` lists the scalar DoF points ``k`` in that order (vertices first, then edge,
facet and interior points for P2/Q2). These points are the Lagrangian nodes of the
immersed-boundary coupling.

Constructors:

- :func:`rectangle`, :func:`box`: structured meshes of an axis-aligned box, split into
  triangles (2 per square) / tetrahedra (6 per cube, Kuhn split) for P1/P2, or quadrilaterals /
  hexahedra for Q1/Q2. Boundaries ``"x-"``, ``"x+"``, ``"y-"``, ``"y+"`` (, ``"z-"``, ``"z+"``).
- :func:`land_beam`: problem 1 of Land et al. (2015), the beam [0, 10] x [0, 1] x [0, 1] mm.
- :func:`valve_leaflets`: the two leaflets of the 2D idealized heart valve as one mesh.
- :func:`ventricle`: the truncated-ellipsoid left ventricle of Land et al. (2015), problems 2
  and 3, meshed with tetrahedra by gmsh (pip package ``gmsh``, imported on first use).
- :func:`read` / :func:`from_meshio`: any mesh meshio reads (gmsh ``.msh``, XDMF, VTU, ...).

Every constructor raises :class:`ValueError` on bad input (unknown element or boundary names,
degenerate or inverted cells, empty meshes), with a message that lists the valid choices.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import replace
from typing import Dict, Iterable, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
import numpy.typing as npt
import skfem

__all__ = [
    "ELEMENTS",
    "LAND_BEAM_PROBE",
    "SolidMesh",
    "VALVE_TIP_PROBE",
    "VENTRICLE_PROBES",
    "box",
    "from_meshio",
    "land_beam",
    "read",
    "rectangle",
    "truncated_ellipsoid_volume",
    "valve_leaflets",
    "valve_tip_probe",
    "ventricle",
    "ventricle_volume",
]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

ELEMENTS: Tuple[str, ...] = ("P1", "P2", "Q1", "Q2")
"""Element names: P1/P2 on triangles and tetrahedra, Q1/Q2 on quadrilaterals and hexahedra."""

LAND_BEAM_PROBE: Tuple[float, float, float] = (10.0, 0.5, 1.0)
"""The point of Land et al. (2015) problem 1 whose deformed z is reported (4.17 mm)."""

VALVE_TIP_PROBE: Tuple[float, float] = (2.0 - 0.0106, 0.91)
"""The tip of the top leaflet of the 2D valve (mid-thickness, lower edge), in cm."""

VENTRICLE_PROBES: Dict[str, Tuple[float, float, float]] = {
    "endocardial_apex": (0.0, 0.0, -17.0),
    "epicardial_apex": (0.0, 0.0, -20.0),
    "midwall_apex": (0.0, 0.0, -18.5),
}
"""Reference points of Land et al. (2015) problems 2 and 3 (mm). The two apices are mesh vertices
of :func:`ventricle`; the apex end of the mid-wall line (u = -pi, t = 1/2) lies inside the wall."""

# (cell kind, order) -> scalar skfem element; cell kind -> linear skfem mesh class
_ELEMENT_CLASSES = {
    ("tri", 1): skfem.ElementTriP1,
    ("tri", 2): skfem.ElementTriP2,
    ("tet", 1): skfem.ElementTetP1,
    ("tet", 2): skfem.ElementTetP2,
    ("quad", 1): skfem.ElementQuad1,
    ("quad", 2): skfem.ElementQuad2,
    ("hex", 1): skfem.ElementHex1,
    ("hex", 2): skfem.ElementHex2,
}
_MESH_CLASSES = {"tri": skfem.MeshTri1, "tet": skfem.MeshTet1, "quad": skfem.MeshQuad1, "hex": skfem.MeshHex1}
_LINEAR_GEOMETRY = {
    skfem.ElementTriP1: "tri",
    skfem.ElementTetP1: "tet",
    skfem.ElementQuad1: "quad",
    skfem.ElementHex1: "hex",
}
_FAMILY = {"tri": "P", "tet": "P", "quad": "Q", "hex": "Q"}
_CELL_WORDS = {"tri": "triangles", "tet": "tetrahedra", "quad": "quadrilaterals", "hex": "hexahedra"}


def _names(keys: Iterable[str]) -> str:
    return ", ".join(repr(k) for k in keys)


def _parse_element(element: Union[str, int], kind: Optional[str] = None) -> Tuple[str, int]:
    """``("P"|"Q", order)`` from an element name or an order; check it against a cell kind."""
    if isinstance(element, (int, np.integer)) and not isinstance(element, bool):
        if int(element) not in (1, 2):
            raise ValueError(f"element order must be 1 or 2, got {element}; or name one of {_names(ELEMENTS)}")
        if kind is None:
            raise ValueError(f"an element order alone needs a mesh; name one of {_names(ELEMENTS)}")
        return _FAMILY[kind], int(element)
    if not isinstance(element, str) or element.upper() not in ELEMENTS:
        raise ValueError(f"unknown element {element!r}: valid elements are {_names(ELEMENTS)} (or an order 1 or 2)")
    family, order = element.upper()[0], int(element[1])
    if kind is not None and _FAMILY[kind] != family:
        valid = [e for e in ELEMENTS if e[0] == _FAMILY[kind]]
        raise ValueError(
            f"element {element!r} does not fit a mesh of {_CELL_WORDS[kind]}: use one of {_names(valid)} "
            f"(or an order 1 or 2)"
        )
    return family, order


def _cell_kind(mesh: skfem.Mesh) -> str:
    kind = _LINEAR_GEOMETRY.get(mesh.elem)
    if kind is None or mesh.doflocs.shape[1] != mesh.p.shape[1]:
        raise ValueError(
            f"a SolidMesh needs a scikit-fem mesh with linear geometry (MeshTri, MeshTet, MeshQuad or MeshHex), "
            f"got {type(mesh).__name__}"
        )
    return kind


def _index_set(values, size: int, what: str, name: str) -> IntArray:
    arr = np.asarray(values)
    if arr.dtype == bool:
        if arr.shape != (size,):
            raise ValueError(f"{what} {name!r}: a boolean mask must have length {size}, got shape {arr.shape}")
        arr = np.flatnonzero(arr)
    arr = np.unique(np.asarray(arr, dtype=np.int64).ravel())
    if arr.size and (arr[0] < 0 or arr[-1] >= size):
        raise ValueError(f"{what} {name!r}: indices must lie in [0, {size}), got [{arr[0]}, {arr[-1]}]")
    return arr


def _cell_jacobians(mesh: skfem.Mesh, kind: str) -> FloatArray:
    """Signed Jacobian determinants, shape (elements, points): at the vertices of the reference cell
    for quads/hexes (sign changes there mean twisted or wrongly ordered cells), one per simplex."""
    if kind in ("tri", "tet"):
        p, t = mesh.p, mesh.t
        d = p[:, t[1:]] - p[:, t[0]][:, None, :]  # (dim, dim, nelems)
        return np.linalg.det(np.moveaxis(d, -1, 0).transpose(0, 2, 1))[:, None]
    ref = np.asarray(mesh.elem.refdom.p, dtype=np.float64)  # reference vertices, (dim, nverts)
    pts = 0.5 * ref + 0.25  # the corners of a cube shrunk toward the centre, inside every cell
    jac = mesh.mapping().detDF(pts)  # (nelems, npts)
    return np.asarray(jac)


def _check_cells(mesh: skfem.Mesh, kind: str) -> None:
    """Raise on empty meshes, non-finite points, and degenerate, twisted or wrongly ordered cells."""
    if mesh.t.shape[1] == 0:
        raise ValueError("the mesh has no cells")
    if not np.all(np.isfinite(mesh.p)):
        raise ValueError("the mesh has non-finite point coordinates")
    jac = _cell_jacobians(mesh, kind)
    size = np.abs(jac).max(axis=1)
    scale = float(np.median(size))
    bad = np.flatnonzero(size <= 1e-10 * scale) if scale > 0 else np.arange(jac.shape[0])
    if bad.size:
        measure = {"tri": "area", "quad": "area"}.get(kind, "volume")
        raise ValueError(f"degenerate input: {bad.size} of {jac.shape[0]} cell(s) of zero {measure} (zero measure), "
                         f"e.g. cell(s) {bad[:5].tolist()}, the first with corners {np.round(mesh.p[:, mesh.t[:, bad[0]]].T, 6).tolist()}")
    if kind in ("quad", "hex"):
        twisted = np.flatnonzero(~(np.all(jac > 0, axis=1) | np.all(jac < 0, axis=1)))
        if twisted.size:
            raise ValueError(
                f"degenerate input: {twisted.size} {_CELL_WORDS[kind]} with a Jacobian that changes sign "
                f"(twisted, or vertices not in scikit-fem's order), e.g. cells {twisted[:5].tolist()}"
            )


class SolidMesh:
    """A Lagrangian solid mesh: a linear-geometry scikit-fem mesh, the scalar displacement element,
    named boundary facets and named subdomains.

    Parameters
    ----------
    mesh
        ``MeshTri``, ``MeshTet``, ``MeshQuad`` or ``MeshHex`` (linear geometry).
    element
        ``"P1"``/``"P2"`` (simplices) or ``"Q1"``/``"Q2"`` (quads, hexes), or the order 1 or 2.
    boundaries
        name -> facet indices (or a boolean mask over the facets).
    subdomains
        name -> element indices (or a boolean mask); ``"all"`` is added (and must be all if given).
    """

    def __init__(
        self,
        mesh: skfem.Mesh,
        element: Union[str, int] = "P2",
        boundaries: Optional[Mapping[str, npt.ArrayLike]] = None,
        subdomains: Optional[Mapping[str, npt.ArrayLike]] = None,
        *,
        check: bool = True,
    ) -> None:
        if not isinstance(mesh, skfem.Mesh):
            raise ValueError(f"a SolidMesh needs a scikit-fem Mesh, got {type(mesh).__name__}")
        kind = _cell_kind(mesh)
        family, order = _parse_element(element, kind)
        if check:
            _check_cells(mesh, kind)
        nf, ne = mesh.facets.shape[1], mesh.t.shape[1]
        bnd = {str(k): _index_set(v, nf, "boundary", k) for k, v in (boundaries or {}).items()}
        sub = {str(k): _index_set(v, ne, "subdomain", k) for k, v in (subdomains or {}).items()}
        if "all" in sub and sub["all"].size != ne:
            raise ValueError(f"subdomain 'all' is reserved for all {ne} elements, got {sub['all'].size}")
        sub["all"] = np.arange(ne, dtype=np.int64)
        self._kind = kind
        self.order: int = order
        self.dim: int = int(mesh.dim())
        self.element: skfem.Element = _ELEMENT_CLASSES[(kind, order)]()
        self.boundaries: Dict[str, IntArray] = bnd
        self.subdomains: Dict[str, IntArray] = sub
        # the same sets in skfem's own slots, so get_dofs("name") and facets="name" work there too
        self.mesh: skfem.Mesh = replace(mesh, _boundaries=dict(bnd), _subdomains=dict(sub))

    # ----------------------------------------------------------------------------------- names
    @property
    def element_name(self) -> str:
        """``"P1"``, ``"P2"``, ``"Q1"`` or ``"Q2"``."""
        return f"{_FAMILY[self._kind]}{self.order}"

    @property
    def cell_type(self) -> str:
        """``"tri"``, ``"tet"``, ``"quad"`` or ``"hex"``."""
        return self._kind

    @property
    def nelements(self) -> int:
        return int(self.mesh.t.shape[1])

    @property
    def nvertices(self) -> int:
        return int(self.mesh.p.shape[1])

    def default_intorder(self, intorder: Optional[int] = None) -> int:
        """The quadrature order to use: ``intorder`` itself when given (a positive integer, else
        :class:`ValueError`), otherwise ``2 * order``.

        ``2 * order`` is the polynomial degree that the default quadrature integrates exactly (per
        axis on quads/hexes). It makes the mass matrix exact on affine cells and integrates the
        small-strain stiffness (degree ``2 (order - 1)``) with two degrees to spare, which is what the
        nonlinear terms of hyperelastic laws use (F is not constant on P2 cells). P1: 2, P2: 4."""
        return self._intorder(intorder)

    def facets(self, name: Union[str, Sequence[str]]) -> IntArray:
        """The facet indices of a named boundary (or the sorted union of several)."""
        names = [name] if isinstance(name, str) else list(name)
        if not names:
            raise ValueError(f"no boundary named; valid boundaries are {_names(self.boundaries)}")
        for n in names:
            if n not in self.boundaries:
                raise ValueError(f"unknown boundary {n!r}: valid boundaries are {_names(self.boundaries)}")
        return np.unique(np.concatenate([self.boundaries[n] for n in names]))

    def elements(self, name: str) -> IntArray:
        """The element indices of a named subdomain."""
        if name not in self.subdomains:
            raise ValueError(f"unknown subdomain {name!r}: valid subdomains are {_names(self.subdomains)}")
        return self.subdomains[name]

    # ---------------------------------------------------------------------------------- spaces
    def vector_element(self) -> skfem.ElementVector:
        """``ElementVector(element)``: the displacement element, ``dim`` interleaved components."""
        return skfem.ElementVector(self.element, self.dim)

    def basis(self, intorder: Optional[int] = None, subdomain: Optional[str] = None) -> skfem.CellBasis:
        """The vector displacement basis ``Basis(mesh, ElementVector(element), intorder=...)``.

        ``intorder`` defaults to :meth:`default_intorder` (``2 * order``). With ``subdomain`` the
        quadrature runs over that subdomain's elements only (the DoF numbering stays global).
        """
        kw = {} if subdomain is None else {"elements": self.elements(subdomain)}
        return skfem.Basis(self.mesh, self.vector_element(), intorder=self._intorder(intorder), **kw)

    def scalar_basis(self, intorder: Optional[int] = None) -> skfem.CellBasis:
        """The scalar basis ``Basis(mesh, element)`` (its DoFs are the nodes of :meth:`nodes`)."""
        return skfem.Basis(self.mesh, self.element, intorder=self._intorder(intorder))

    def facet_basis(
        self, name: Union[str, Sequence[str]], intorder: Optional[int] = None, vector: bool = True
    ) -> skfem.FacetBasis:
        """A ``FacetBasis`` on the named boundary (or union of boundaries): the vector displacement
        element by default (surface loads), the scalar one with ``vector=False``. Normals point out
        of the solid. ``intorder`` defaults to :meth:`default_intorder`."""
        elem = self.vector_element() if vector else self.element
        return skfem.FacetBasis(self.mesh, elem, facets=self.facets(name), intorder=self._intorder(intorder))

    def _intorder(self, intorder: Optional[int]) -> int:
        if intorder is None:
            return 2 * self.order
        if int(intorder) < 1:
            raise ValueError(f"intorder must be a positive integer, got {intorder}")
        return int(intorder)

    def _check_basis(self, basis: skfem.AbstractBasis) -> bool:
        """True for a vector basis of this mesh's element, False for the scalar one; else raise."""
        if basis.mesh.t.shape != self.mesh.t.shape or not np.array_equal(basis.mesh.t, self.mesh.t):
            raise ValueError("the basis is not on this SolidMesh's mesh")
        elem = basis.elem
        if isinstance(elem, skfem.ElementVector):
            if type(elem.elem) is not type(self.element) or elem.dim != self.dim:
                raise ValueError(
                    f"the basis element {type(elem).__name__}({type(elem.elem).__name__}) is not "
                    f"ElementVector({type(self.element).__name__}) of this SolidMesh"
                )
            return True
        if type(elem) is not type(self.element):
            raise ValueError(
                f"the basis element {type(elem).__name__} is neither {type(self.element).__name__} nor its ElementVector"
            )
        return False

    def boundary_dofs(
        self, basis: skfem.AbstractBasis, name: Union[str, Sequence[str]], component: Optional[int] = None
    ) -> IntArray:
        """The sorted DoFs of ``basis`` on a named boundary (or union): all vector components by
        default, only component ``component`` (0, 1, 2) if given. Works for scalar bases too."""
        vector = self._check_basis(basis)
        dofs = basis.get_dofs(self.facets(name))
        if component is None:
            return np.sort(np.asarray(dofs.all(), dtype=np.int64))
        if not vector:
            raise ValueError("component= needs a vector basis")
        if not 0 <= int(component) < self.dim:
            raise ValueError(f"component must be in [0, {self.dim}), got {component}")
        return np.sort(np.asarray(dofs.all([f"u^{int(component) + 1}"]), dtype=np.int64))

    def nodes(self, basis: Optional[skfem.AbstractBasis] = None) -> FloatArray:
        """The DoF points of the scalar space, shape (n, dim), in scalar DoF order.

        For a vector ``basis`` the vector DoF ``dim * k + c`` is component ``c`` at ``nodes[k]``.
        Without ``basis``, the points of this mesh's scalar element.
        """
        if basis is None:
            return np.ascontiguousarray(self.scalar_basis(intorder=1).doflocs.T)
        if self._check_basis(basis):
            return np.ascontiguousarray(basis.doflocs[:, :: self.dim].T)
        return np.ascontiguousarray(basis.doflocs.T)

    def with_element(self, element: Union[str, int]) -> "SolidMesh":
        """The same mesh, boundaries and subdomains with another element (``"P1"``/``"P2"`` on
        simplices, ``"Q1"``/``"Q2"`` on quads/hexes, or an order 1 or 2)."""
        return SolidMesh(self.mesh, element, self.boundaries, self.subdomains, check=False)

    # -------------------------------------------------------------------------------- measures
    def volume(self, subdomain: str = "all") -> float:
        """Area (2D) or volume (3D) of a subdomain."""
        elems = self.elements(subdomain)
        basis = skfem.Basis(self.mesh, _ELEMENT_CLASSES[(self._kind, 1)](), intorder=2, elements=elems)
        return float(basis.dx.sum())

    def boundary_measure(self, name: Union[str, Sequence[str]]) -> float:
        """Length (2D) or area (3D) of a named boundary (or union)."""
        fb = skfem.FacetBasis(self.mesh, _ELEMENT_CLASSES[(self._kind, 1)](), facets=self.facets(name), intorder=2)
        return float(fb.dx.sum())

    def facet_midpoints(self, name: Union[str, Sequence[str]]) -> FloatArray:
        """Vertex means of the facets of a named boundary, shape (n, dim)."""
        f = self.mesh.facets[:, self.facets(name)]
        return np.ascontiguousarray(self.mesh.p[:, f].mean(axis=1).T)

    # ------------------------------------------------------------------------------------ output
    def to_meshio(self):
        """A ``meshio.Mesh`` of the vertices and cells, with the groups as gmsh physical groups.

        Subdomains other than ``"all"`` get the tags 1, 2, ... (in sorted name order; cells in none
        get tag 0) and must be disjoint; each boundary is a block of facet cells (a facet in two
        boundaries appears twice) with the next tags. Tags are ``cell_data["gmsh:physical"]`` (and
        ``"gmsh:geometrical"``), names ``field_data[name] = [tag, dim]``: what gmsh files carry, so
        ``read`` of a written ``.msh`` gives back the same parts. XDMF and VTU keep the tags but not
        the names (read them back with ``names=``).
        """
        import meshio  # noqa: PLC0415

        top = {"tri": "triangle", "quad": "quad", "tet": "tetra", "hex": "hexahedron"}[self._kind]
        facet = {"tri": "line", "quad": "line", "tet": "triangle", "hex": "quad"}[self._kind]
        t = self.mesh.t
        if self._kind == "hex":
            t = t[np.argsort(_HEX_FROM_MESHIO)]
        named = sorted(k for k in self.subdomains if k != "all")
        cell_tag = np.zeros(self.nelements, dtype=np.int64)
        field: Dict[str, np.ndarray] = {}
        for i, name in enumerate(named, start=1):
            els = self.subdomains[name]
            if np.any(cell_tag[els]):
                raise ValueError(f"to_meshio needs disjoint subdomains; {name!r} overlaps an earlier one of {named}")
            cell_tag[els] = i
            field[name] = np.array([i, self.dim])
        cells = [meshio.CellBlock(top, np.ascontiguousarray(t.T))]
        tags = [cell_tag]
        for i, name in enumerate(sorted(self.boundaries), start=len(named) + 1):
            f = self.mesh.facets[:, self.boundaries[name]]
            if self._kind == "hex":  # skfem's quad facet vertices are not in cyclic order
                f = _cyclic_quads(self.mesh.p, f)
            cells.append(meshio.CellBlock(facet, np.ascontiguousarray(f.T)))
            tags.append(np.full(f.shape[1], i, dtype=np.int64))
            field[name] = np.array([i, self.dim - 1])
        return meshio.Mesh(
            np.ascontiguousarray(self.mesh.p.T),
            cells,
            cell_data={"gmsh:physical": tags, "gmsh:geometrical": [a.copy() for a in tags]},
            field_data=field,
        )

    def write(self, path: Union[str, os.PathLike], file_format: Optional[str] = None) -> None:
        """Write :meth:`to_meshio` with meshio (``.msh`` is written as gmsh 2.2, which keeps names)."""
        import meshio  # noqa: PLC0415

        m = self.to_meshio()
        if file_format is None and os.fspath(path).endswith(".msh"):
            file_format = "gmsh22"
        meshio.write(path, m, file_format=file_format, **({"binary": False} if file_format == "gmsh22" else {}))

    def __repr__(self) -> str:
        return (
            f"SolidMesh({self.element_name} on {self.nelements} {_CELL_WORDS[self._kind]}, {self.nvertices} vertices; "
            f"boundaries {sorted(self.boundaries)}; subdomains {sorted(self.subdomains)})"
        )


# ------------------------------------------------------------------------------ structured meshes


def _check_box(lower, upper, cells, dim: int, what: str) -> Tuple[FloatArray, FloatArray, List[int]]:
    lo = np.asarray(lower, dtype=np.float64).ravel()
    hi = np.asarray(upper, dtype=np.float64).ravel()
    cs = np.asarray(cells).ravel()
    if lo.shape != (dim,) or hi.shape != (dim,) or cs.shape != (dim,):
        raise ValueError(f"{what} needs lower, upper and cells of length {dim}, got {lo.size}, {hi.size}, {cs.size}")
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi > lo)):
        raise ValueError(f"degenerate input: {what} needs finite lower < upper on every axis, got {lo} and {hi}")
    if not (np.issubdtype(cs.dtype, np.integer) or np.all(np.mod(cs, 1) == 0)) or np.any(cs < 1):
        raise ValueError(f"{what} needs a positive whole number of cells per axis, got {cs.tolist()}")
    return lo, hi, [int(c) for c in cs]


def _face_boundaries(mesh: skfem.Mesh, lo: FloatArray, hi: FloatArray) -> Dict[str, IntArray]:
    """The boundary facets on each face of the box [lo, hi], named "x-", "x+", ..."""
    mid = mesh.p[:, mesh.facets].mean(axis=1)
    bf = mesh.boundary_facets()
    tol = 1e-9 * float(np.max(hi - lo))
    out = {}
    for axis in range(len(lo)):
        letter = "xyz"[axis]
        out[letter + "-"] = bf[np.abs(mid[axis, bf] - lo[axis]) <= tol]
        out[letter + "+"] = bf[np.abs(mid[axis, bf] - hi[axis]) <= tol]
    return out


def _structured(lower, upper, cells, element: str, dim: int, what: str) -> Tuple[skfem.Mesh, str, int, FloatArray, FloatArray]:
    lo, hi, cs = _check_box(lower, upper, cells, dim, what)
    family, order = _parse_element(element)
    kind = {("P", 2): "tri", ("P", 3): "tet", ("Q", 2): "quad", ("Q", 3): "hex"}[(family, dim)]
    axes = [np.linspace(a, b, n + 1) for a, b, n in zip(lo, hi, cs)]
    mesh = _MESH_CLASSES[kind].init_tensor(*axes)
    return mesh, kind, order, lo, hi


def rectangle(
    lower: Sequence[float], upper: Sequence[float], cells: Sequence[int], element: str = "P2"
) -> SolidMesh:
    """The structured mesh of a rectangle with ``cells = (nx, ny)``: 2 nx ny triangles (each
    square cut along the same diagonal) for P1/P2, nx ny quadrilaterals for Q1/Q2.
    Boundaries ``"x-"``, ``"x+"``, ``"y-"``, ``"y+"``."""
    mesh, kind, order, lo, hi = _structured(lower, upper, cells, element, 2, "rectangle")
    return SolidMesh(mesh, order, _face_boundaries(mesh, lo, hi))


def box(lower: Sequence[float], upper: Sequence[float], cells: Sequence[int], element: str = "P2") -> SolidMesh:
    """The structured mesh of a box with ``cells = (nx, ny, nz)``: 6 nx ny nz tetrahedra (Kuhn split
    of each cube, conforming) for P1/P2, nx ny nz hexahedra for Q1/Q2.
    Boundaries ``"x-"``, ``"x+"``, ``"y-"``, ``"y+"``, ``"z-"``, ``"z+"``."""
    mesh, kind, order, lo, hi = _structured(lower, upper, cells, element, 3, "box")
    return SolidMesh(mesh, order, _face_boundaries(mesh, lo, hi))


def land_beam(cells: Sequence[int] = (10, 2, 2), element: str = "P2") -> SolidMesh:
    """Land et al. (2015) problem 1: the beam [0, 10] x [0, 1] x [0, 1] (mm), structured.

    Boundaries: ``"x-"`` (the clamped face x = 0), ``"z-"`` (the pressure face z = 0) and the
    other four faces ``"x+"``, ``"y-"``, ``"y+"``, ``"z+"``. The default ``(10, 2, 2)`` cells
    (240 tetrahedra, 525 P2 nodes) make :data:`LAND_BEAM_PROBE` (10, 0.5, 1) a mesh vertex for
    every element; with an odd cell count across y it is a P2/Q2 edge node but no P1/Q1 node.
    """
    return box((0.0, 0.0, 0.0), (10.0, 1.0, 1.0), cells, element)


# ---------------------------------------------------------------------------------- 2D valve


def valve_tip_probe(
    thickness: float = 0.0212, length: float = 0.7, x_right: float = 2.0, channel_height: float = 1.61
) -> Tuple[float, float]:
    """The probe point of the top-leaflet tip: (x_right - thickness / 2, channel_height - length)."""
    return (x_right - 0.5 * thickness, channel_height - length)


def valve_leaflets(
    thickness: float = 0.0212,
    length: float = 0.7,
    x_right: float = 2.0,
    channel_height: float = 1.61,
    cells_through: int = 2,
    cells_along: int = 40,
    element: str = "P2",
) -> SolidMesh:
    """The two leaflets of the 2D idealized heart valve (units cm) as one mesh.

    Lower leaflet [x_right - thickness, x_right] x [0, length], upper leaflet the same x range
    times [channel_height - length, channel_height]; each a structured ``cells_through`` x
    ``cells_along`` grid (triangles for P1/P2, quads for Q1/Q2). The defaults (2 x 40 cells, P2)
    give about two elements across the thickness as in the AFSI paper and cells 0.0106 x 0.0175,
    P2 node spacing 0.0053 x 0.00875, finer than half the Q2 velocity lattice spacing of the
    paper's 256 x 64 fluid mesh (0.0156 x 0.0126).

    Subdomains ``"lower"``, ``"upper"`` (and ``"all"``). Boundaries ``"lower_tether"`` (the wall
    edge y = 0 of the lower leaflet), ``"upper_tether"`` (y = channel_height), ``"lower_tip"``
    (y = length), ``"upper_tip"`` (y = channel_height - length), and the long sides
    ``"lower_x-"``, ``"lower_x+"``, ``"upper_x-"``, ``"upper_x+"`` (upstream / downstream faces).
    With an even ``cells_through`` the probe point :func:`valve_tip_probe` is a mesh vertex.
    """
    for key, val in (("thickness", thickness), ("length", length), ("channel_height", channel_height)):
        if not (math.isfinite(val) and val > 0):
            raise ValueError(f"degenerate input: valve_leaflets needs {key} > 0, got {val}")
    if not 2 * length < channel_height:
        raise ValueError(
            f"degenerate input: the leaflets overlap (2 * length = {2 * length} >= channel_height = {channel_height})"
        )
    xl = x_right - thickness
    lower = _structured((xl, 0.0), (x_right, length), (cells_through, cells_along), element, 2, "valve_leaflets")[0]
    upper = _structured(
        (xl, channel_height - length), (x_right, channel_height), (cells_through, cells_along), element, 2, "valve_leaflets"
    )[0]
    family, order = _parse_element(element)
    p = np.hstack([lower.p, upper.p])
    t = np.hstack([lower.t, upper.t + lower.p.shape[1]])
    mesh = type(lower)(p, t)
    ne = lower.t.shape[1]
    in_lower = np.zeros(mesh.t.shape[1], dtype=bool)
    in_lower[:ne] = True
    bf = mesh.boundary_facets()
    mid = mesh.p[:, mesh.facets[:, bf]].mean(axis=1)
    side = in_lower[mesh.f2t[0, bf]]
    tol = 1e-9 * channel_height
    ys = {"lower_tether": 0.0, "lower_tip": length, "upper_tip": channel_height - length, "upper_tether": channel_height}
    bnd = {}
    for name, y in ys.items():
        mine = side if name.startswith("lower") else ~side
        bnd[name] = bf[mine & (np.abs(mid[1] - y) <= tol)]
    for leaf, mine in (("lower", side), ("upper", ~side)):
        bnd[leaf + "_x-"] = bf[mine & (np.abs(mid[0] - xl) <= tol)]
        bnd[leaf + "_x+"] = bf[mine & (np.abs(mid[0] - x_right) <= tol)]
    sub = {"lower": np.arange(ne), "upper": np.arange(ne, mesh.t.shape[1])}
    return SolidMesh(mesh, order, bnd, sub)


# ------------------------------------------------------------------------------ left ventricle


def truncated_ellipsoid_volume(rs: float, rl: float, z_base: float) -> float:
    """Volume of the spheroid (x^2 + y^2) / rs^2 + z^2 / rl^2 <= 1 below the plane z = z_base:
    pi rs^2 integral_{-rl}^{z_base} (1 - z^2 / rl^2) dz."""
    zb = min(max(z_base, -rl), rl)
    return math.pi * rs**2 * ((zb + rl) - (zb**3 + rl**3) / (3.0 * rl**2))


def ventricle_volume(
    rs_endo: float = 7.0, rl_endo: float = 17.0, rs_epi: float = 10.0, rl_epi: float = 20.0, z_base: float = 5.0
) -> float:
    """The exact wall volume of the truncated-ellipsoid ventricle (epicardial minus endocardial)."""
    return truncated_ellipsoid_volume(rs_epi, rl_epi, z_base) - truncated_ellipsoid_volume(rs_endo, rl_endo, z_base)


def _import_gmsh():
    try:
        import gmsh  # noqa: PLC0415
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("afsi.meshes.ventricle meshes with gmsh: pip install gmsh") from exc
    return gmsh


def ventricle(
    h: float = 2.0,
    element: str = "P2",
    *,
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

    Boundaries ``"endocardium"``, ``"epicardium"``, ``"base"``. gmsh runs in memory, single
    threaded, with terminal output off and no files written; a gmsh session the caller already
    opened is kept (a temporary model is added and removed, changed options are restored).
    """
    if not (math.isfinite(h) and h > 0):
        raise ValueError(f"ventricle needs a mesh size h > 0 (mm), got {h}")
    family, order = _parse_element(element, "tet")
    if not (0 < rs_endo < rs_epi and 0 < rl_endo < rl_epi and -rl_endo < z_base < rl_endo):
        raise ValueError(
            "degenerate input: ventricle needs 0 < rs_endo < rs_epi, 0 < rl_endo < rl_epi and -rl_endo < z_base < rl_endo"
        )
    gmsh = _import_gmsh()
    opened = not gmsh.isInitialized()
    if opened:
        try:
            gmsh.initialize(readConfigFiles=False, interruptible=False)
        except TypeError:  # older gmsh without the interruptible flag
            gmsh.initialize(readConfigFiles=False)
    options = {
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
        gmsh.model.add("afsi_ventricle")
        occ = gmsh.model.occ
        outer = occ.addSphere(0.0, 0.0, 0.0, 1.0)
        occ.dilate([(3, outer)], 0.0, 0.0, 0.0, rs_epi, rs_epi, rl_epi)
        inner = occ.addSphere(0.0, 0.0, 0.0, 1.0)
        occ.dilate([(3, inner)], 0.0, 0.0, 0.0, rs_endo, rs_endo, rl_endo)
        margin = 1.0 + 0.1 * rl_epi
        half = occ.addBox(-rs_epi - margin, -rs_epi - margin, -rl_epi - margin,
                          2 * (rs_epi + margin), 2 * (rs_epi + margin), z_base + rl_epi + margin)
        wall, _ = occ.cut([(3, outer)], [(3, inner)])
        wall, _ = occ.intersect(wall, [(3, half)])
        occ.synchronize()
        gmsh.model.mesh.generate(3)

        tags, xyz, _ = gmsh.model.mesh.getNodes()
        points = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
        index = np.full(int(tags.max()) + 1, -1, dtype=np.int64)
        index[np.asarray(tags, dtype=np.int64)] = np.arange(tags.size)
        _, tet_nodes = gmsh.model.mesh.getElementsByType(4)  # 4-node tetrahedra
        tets = index[np.asarray(tet_nodes, dtype=np.int64)].reshape(-1, 4)
        surfaces = {}
        for dim, tag in gmsh.model.getBoundary(wall, oriented=False, combined=True):
            _, tri_nodes = gmsh.model.mesh.getElementsByType(2, tag)  # 3-node triangles
            surfaces[tag] = index[np.asarray(tri_nodes, dtype=np.int64)].reshape(-1, 3)
    finally:
        try:
            if gmsh.model.getCurrent() == "afsi_ventricle":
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

    # classify the surface entities by where their vertices lie
    groups: Dict[str, List[np.ndarray]] = {"endocardium": [], "epicardium": [], "base": []}
    for tris in surfaces.values():
        q = points[np.unique(tris)]
        if np.allclose(q[:, 2], z_base, atol=1e-6 * rl_epi):
            groups["base"].append(tris)
            continue
        r2 = q[:, 0] ** 2 + q[:, 1] ** 2
        endo = np.median(np.abs(r2 / rs_endo**2 + q[:, 2] ** 2 / rl_endo**2 - 1.0))
        epi = np.median(np.abs(r2 / rs_epi**2 + q[:, 2] ** 2 / rl_epi**2 - 1.0))
        groups["endocardium" if endo < epi else "epicardium"].append(tris)
    points, tets, facet_sets = _compact(points, tets, {k: np.vstack(v) for k, v in groups.items() if v})
    mesh = skfem.MeshTet1(np.ascontiguousarray(points.T), np.ascontiguousarray(tets.T))
    _check_cells(mesh, "tet")
    bnd = {name: _match_facets(mesh, f, name) for name, f in facet_sets.items()}
    for name in ("endocardium", "epicardium", "base"):
        if name not in bnd or bnd[name].size == 0:
            raise RuntimeError(f"gmsh returned no {name} surface triangles")  # pragma: no cover
    return SolidMesh(mesh, order, bnd, check=False)


# ------------------------------------------------------------------------------------ meshio

# meshio cell type -> (cell kind, topological dimension, number of vertices)
_MESHIO_CELLS = {
    "triangle": ("tri", 2, 3),
    "triangle6": ("tri", 2, 3),
    "triangle7": ("tri", 2, 3),
    "quad": ("quad", 2, 4),
    "quad8": ("quad", 2, 4),
    "quad9": ("quad", 2, 4),
    "tetra": ("tet", 3, 4),
    "tetra10": ("tet", 3, 4),
    "hexahedron": ("hex", 3, 8),
    "hexahedron20": ("hex", 3, 8),
    "hexahedron27": ("hex", 3, 8),
}
_MESHIO_FACETS = {
    "line": 2, "line3": 2,
    "triangle": 3, "triangle6": 3, "triangle7": 3,
    "quad": 4, "quad8": 4, "quad9": 4,
}
_FACET_OF = {"tri": (2,), "quad": (2,), "tet": (3,), "hex": (4,)}
_OTHER_CELLS = {"wedge": 3, "wedge15": 3, "pyramid": 3, "pyramid13": 3, "polygon": 2, "line": 1, "line3": 1, "vertex": 0}
# meshio (VTK / gmsh) hexahedron vertex order -> scikit-fem's (as skfem.io.meshio does)
_HEX_FROM_MESHIO = [0, 4, 3, 1, 7, 5, 2, 6]
_TAG_KEYS = ("gmsh:physical", "medit:ref", "cell_tags", "tags", "markers", "subdomains", "material")


def _cyclic_quads(p: FloatArray, f: np.ndarray) -> np.ndarray:
    """Reorder the 4 vertices of each quad facet (columns of ``f``) cyclically around its centre."""
    if f.shape[1] == 0:
        return f
    x = p[:, f]  # (3, 4, n)
    c = x.mean(axis=1, keepdims=True)
    e1 = x[:, 0] - c[:, 0]
    nrm = np.cross((x[:, 1] - x[:, 0]).T, (x[:, 2] - x[:, 0]).T).T
    if np.any(np.linalg.norm(nrm, axis=0) == 0):
        nrm = np.cross((x[:, 1] - x[:, 0]).T, (x[:, 3] - x[:, 0]).T).T
    e2 = np.cross(nrm.T, e1.T).T
    d = x - c
    ang = np.arctan2(np.einsum("ijk,ik->jk", d, e2), np.einsum("ijk,ik->jk", d, e1))  # (4, n)
    order = np.argsort(ang, axis=0)
    return np.take_along_axis(f, order, axis=0)


def _compact(points: FloatArray, cells: np.ndarray, facet_sets: Mapping[str, np.ndarray]):
    """Drop points no cell uses (e.g. the mid-edge nodes of quadratic input) and renumber."""
    used = np.unique(cells)
    new = np.full(points.shape[0], -1, dtype=np.int64)
    new[used] = np.arange(used.size)
    return points[used], new[cells], {k: new[v] for k, v in facet_sets.items()}


def _match_facets(mesh: skfem.Mesh, facet_vertices: np.ndarray, name: str) -> IntArray:
    """Indices of the mesh facets with the given vertex sets (rows); ValueError if one is not a facet."""
    fv = np.asarray(facet_vertices, dtype=np.int64)
    if fv.size == 0:
        return np.zeros(0, dtype=np.int64)
    if np.any(fv < 0):
        raise ValueError(f"boundary {name!r}: facet cells use points that no cell of the mesh uses")
    a = np.sort(mesh.facets.T.astype(np.int64), axis=1)
    b = np.sort(fv, axis=1)
    _, inv = np.unique(np.vstack([a, b]), axis=0, return_inverse=True)
    inv = inv.ravel()
    lookup = np.full(inv.max() + 1, -1, dtype=np.int64)
    lookup[inv[: a.shape[0]]] = np.arange(a.shape[0])
    found = lookup[inv[a.shape[0]:]]
    if np.any(found < 0):
        missing = int(np.sum(found < 0))
        raise ValueError(f"boundary {name!r}: {missing} facet cell(s) are not facets of the mesh")
    return np.unique(found)


def _tag_key(cell_data: Mapping[str, list], blocks: Sequence[int], tags: Optional[str]) -> Optional[str]:
    if tags is None:
        return None
    candidates = [
        k for k, v in cell_data.items()
        if k != "gmsh:geometrical" and all(np.issubdtype(np.asarray(v[i]).dtype, np.integer) for i in blocks)
    ]
    if tags != "auto":
        if tags not in cell_data:
            raise ValueError(f"no cell data {tags!r}: valid keys are {_names(cell_data)}")
        return tags
    for key in _TAG_KEYS:
        if key in candidates:
            return key
    if len(candidates) == 1:
        return candidates[0]
    if candidates:
        raise ValueError(f"several integer cell data {_names(candidates)}: choose one with tags=")
    return None


def from_meshio(
    m,
    element: Union[str, int] = "P2",
    *,
    tags: Optional[str] = "auto",
    names: Optional[Mapping[int, str]] = None,
) -> SolidMesh:
    """A :class:`SolidMesh` from a ``meshio.Mesh`` (see :func:`read`)."""
    blocks = list(m.cells)
    types = [b.type for b in blocks]
    dims = [(_MESHIO_CELLS[t][1] if t in _MESHIO_CELLS else _OTHER_CELLS.get(t, 0)) for t in types]
    if not blocks or max(dims) < 2:
        raise ValueError(
            f"no cells to build a solid from (found {sorted(set(types)) or 'none'}); "
            f"supported cells are {_names(_MESHIO_CELLS)}"
        )
    top = max(dims)
    top_blocks = [i for i, (t, d) in enumerate(zip(types, dims)) if d == top and t in _MESHIO_CELLS]
    # in 3D, triangles/quads are facets; in 2D, triangles/quads are the cells
    unsupported = sorted({t for t, d in zip(types, dims) if d == top and t not in _MESHIO_CELLS})
    if unsupported:
        raise ValueError(f"unsupported {top}D cells {unsupported}: supported cells are {_names(_MESHIO_CELLS)}")
    kinds = sorted({_MESHIO_CELLS[types[i]][0] for i in top_blocks})
    if len(kinds) > 1:
        raise ValueError(f"mixed {top}D cells ({', '.join(_CELL_WORDS[k] for k in kinds)}): scikit-fem needs one cell type")
    kind = kinds[0]
    family, order = _parse_element(element, kind)
    nv = _MESHIO_CELLS[types[top_blocks[0]]][2]
    cells = np.vstack([np.asarray(blocks[i].data, dtype=np.int64)[:, :nv] for i in top_blocks])
    if kind == "hex":
        cells = cells[:, _HEX_FROM_MESHIO]
    offsets = np.cumsum([0] + [len(blocks[i].data) for i in top_blocks])
    facet_blocks = [
        i for i, (t, d) in enumerate(zip(types, dims))
        if d == top - 1 and _MESHIO_FACETS.get(t) in _FACET_OF[kind]
    ]

    points = np.asarray(m.points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] < top:
        raise ValueError(f"degenerate input: points of shape {points.shape} for {top}D cells")
    if points.shape[1] > top:
        extra = points[:, top:]
        scale = max(float(np.ptp(points[:, :top])), 1.0)
        if np.any(np.abs(extra - extra[:1]) > 1e-12 * scale):
            raise ValueError(f"{top}D cells on a curved or tilted surface in {points.shape[1]}D: only flat meshes are supported")
        points = points[:, :top]

    # named sets: (cell block, local index arrays) per name, for subdomains and for boundaries
    sub_parts: Dict[str, List[np.ndarray]] = {}
    bnd_parts: Dict[str, List[np.ndarray]] = {}  # facet vertex rows
    rename = dict(names or {})
    key = _tag_key(m.cell_data, top_blocks, tags)
    if key is not None:
        field = getattr(m, "field_data", {}) or {}
        gmsh_tags = key == "gmsh:physical"

        def label(tag: int, dim: int) -> Optional[str]:
            if tag in rename:
                return rename[tag]
            if gmsh_tags:
                for nm, val in field.items():
                    val = np.asarray(val).ravel()
                    if val.size >= 2 and int(val[0]) == tag and int(val[1]) == dim:
                        return str(nm)
            return f"tag_{tag}"

        data = m.cell_data[key]
        for j, i in enumerate(top_blocks):
            vals = np.asarray(data[i]).ravel()
            for tag in np.unique(vals):
                if gmsh_tags and tag <= 0:
                    continue  # gmsh: 0 means no physical group
                sub_parts.setdefault(label(int(tag), top), []).append(offsets[j] + np.flatnonzero(vals == tag))
        for i in facet_blocks:
            if i >= len(data):
                continue
            vals = np.asarray(data[i]).ravel()
            nvf = _MESHIO_FACETS[types[i]]
            fdata = np.asarray(blocks[i].data, dtype=np.int64)[:, :nvf]
            for tag in np.unique(vals):
                if gmsh_tags and tag <= 0:
                    continue
                bnd_parts.setdefault(label(int(tag), top - 1), []).append(fdata[vals == tag])
    # cell sets (meshio's named sets; gmsh 4 files carry their physical groups as these too)
    for name, per_block in (getattr(m, "cell_sets", {}) or {}).items():
        if name.startswith("gmsh:"):
            continue
        name = str(name)
        subs, bnds = [], []
        for j, i in enumerate(top_blocks):
            if i < len(per_block) and per_block[i] is not None and len(per_block[i]):
                subs.append(offsets[j] + np.asarray(per_block[i], dtype=np.int64))
        for i in facet_blocks:
            if i < len(per_block) and per_block[i] is not None and len(per_block[i]):
                nvf = _MESHIO_FACETS[types[i]]
                bnds.append(np.asarray(blocks[i].data, dtype=np.int64)[np.asarray(per_block[i], dtype=np.int64), :nvf])
        for parts, new in ((sub_parts, subs), (bnd_parts, bnds)):
            if not new:
                continue
            if name in parts:
                if not np.array_equal(_as_set(parts[name]), _as_set(new)):
                    raise ValueError(f"the cell set {name!r} disagrees with the tagged group of the same name")
                continue
            parts[name] = new

    nall = cells.shape[0]
    if cells.size == 0:
        raise ValueError("the mesh has no cells")
    if cells.min() < 0 or cells.max() >= points.shape[0]:
        raise ValueError("degenerate input: cells refer to points that do not exist")
    facet_rows = {k: np.vstack(v) for k, v in bnd_parts.items()}
    points, cells, facet_rows = _compact_checked(points, cells, facet_rows)
    mesh = _MESH_CLASSES[kind](np.ascontiguousarray(points.T), np.ascontiguousarray(cells.T))
    _check_cells(mesh, kind)
    subdomains = {k: np.concatenate(v) for k, v in sub_parts.items()}
    if "all" in subdomains and np.unique(subdomains["all"]).size != nall:
        raise ValueError("the group 'all' is reserved for all cells, but the file's group 'all' is not all of them")
    subdomains.pop("all", None)
    boundaries = {k: _match_facets(mesh, v, k) for k, v in facet_rows.items()}
    return SolidMesh(mesh, order, boundaries, subdomains, check=False)


def _as_set(parts: Sequence[np.ndarray]) -> np.ndarray:
    """Index arrays (cells) or vertex rows (facets) as a canonical sorted set, for comparisons."""
    if parts[0].ndim == 2:
        return np.unique(np.sort(np.vstack(parts), axis=1), axis=0)
    return np.unique(np.concatenate(parts))


def _compact_checked(points: FloatArray, cells: np.ndarray, facet_rows: Mapping[str, np.ndarray]):
    """:func:`_compact` that also maps facet rows referring to points outside the point array to -1."""
    n = points.shape[0]
    safe = {}
    for k, v in facet_rows.items():
        if v.size and (v.min() < 0 or v.max() >= n):
            raise ValueError(f"boundary {k!r}: facet cells refer to points that do not exist")
        safe[k] = v
    return _compact(points, cells, safe)


def read(
    path: Union[str, os.PathLike],
    element: Union[str, int] = "P2",
    *,
    tags: Optional[str] = "auto",
    names: Optional[Mapping[int, str]] = None,
    file_format: Optional[str] = None,
) -> SolidMesh:
    """A :class:`SolidMesh` from any mesh file meshio reads (gmsh ``.msh`` 2.2/4.1, XDMF, VTU, ...).

    - The cells of the highest dimension become the mesh: triangles or quadrilaterals in 2D,
      tetrahedra or hexahedra in 3D (one type; mixed types, wedges and pyramids are refused).
      Quadratic input cells (triangle6, quad8/9, tetra10, hexahedron20/27) are reduced to their
      vertices and the higher-order nodes dropped: the geometry becomes straight-sided, and P2/Q2
      DoFs are placed at the straight edges' midpoints. 2D cells given with a constant z are
      flattened; 2D cells on a curved or tilted surface are refused.
    - Groups: the integer cell data ``tags`` (``"auto"``: gmsh's ``gmsh:physical`` if present,
      else ``medit:ref``, ``cell_tags``, ``tags``, ``markers``, ``subdomains``, ``material``, else
      the only integer cell-data array; ``None``: ignore cell data). Tags on cells of the highest
      dimension become ``subdomains``, tags on facet cells (one dimension lower) ``boundaries``.
      A group is named by its gmsh physical name (``field_data``) where present, by ``names[tag]``
      if given, else ``"tag_<n>"``; gmsh's tag 0 (no physical group) is skipped. meshio cell sets
      (e.g. gmsh 4 physical groups) are added under their names.
    - Facet cells must be facets of the mesh (interior facets are allowed: an interface).
    ``element`` names the element (it must fit the cells: P1/P2 for simplices, Q1/Q2 for
    quads/hexes) or gives its order (1 or 2) on whatever cells the file has.
    """
    try:
        import meshio  # noqa: PLC0415
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("afsi.meshes.read needs meshio: pip install meshio") from exc
    name = os.fspath(path)
    if not os.path.exists(path):
        raise ValueError(f"no mesh file {name!r}")
    if os.path.isdir(path):
        raise ValueError(f"mesh file {name!r} is a folder, not a file")
    m = _meshio_read(meshio, name, file_format)
    try:
        return from_meshio(m, element, tags=tags, names=names)
    except ValueError as e:
        raise ValueError(f"mesh file {name!r}: {e}") from None


def _meshio_read(meshio, name: str, file_format: Optional[str]):
    """``meshio.read`` with its failures as one ``ValueError`` naming the file: meshio prints the
    reasons (to stdout and stderr) and exits when no reader can read a file; that is caught here."""
    import contextlib  # noqa: PLC0415
    import io  # noqa: PLC0415

    printed = io.StringIO()
    try:
        with contextlib.redirect_stdout(printed), contextlib.redirect_stderr(printed):
            return meshio.read(name, file_format=file_format)
    except meshio.ReadError as e:
        reason = str(e)
        if reason.startswith("Could not deduce file format"):
            ext = os.path.splitext(name)[1] or "(none)"
            reason = f"unknown mesh format, extension {ext} (meshio reads e.g. .msh, .vtu, .vtk, .xdmf, .med, .inp; or give file_format)"
    except OSError as e:
        reason = e.strerror or str(e)
    except (Exception, SystemExit) as e:  # noqa: BLE001 - a corrupt file fails anywhere in a reader
        text = " ".join(printed.getvalue().split())  # (rich wraps meshio's lines)
        tried = re.search(r"Error: Couldn't read file .+? as (?:either of )?(.+)$", text)
        detail = text[: tried.start()].strip() if tried else ""
        if isinstance(e, SystemExit) and tried:
            reason = f"not a readable {tried.group(1).replace(', ', ' or ')} file" + (f" ({detail})" if detail else "")
        else:
            reason = f"corrupt or not a mesh ({type(e).__name__}: {e})"
    raise ValueError(f"cannot read mesh file {name!r}: {reason}")


def disc(center: Sequence[float] = (0.0, 0.0), radius: float = 1.0, refinements: int = 4, element: str = "P2") -> SolidMesh:
    """A disc of triangles (scikit-fem's ``MeshTri.init_circle``: 4**refinements * 4 triangles,
    boundary vertices on the circle), boundary ``"boundary"``."""
    if not (np.isfinite(radius) and radius > 0):
        raise ValueError(f"disc: radius must be a positive number, got {radius!r}")
    if int(refinements) != refinements or not 0 <= refinements <= 7:
        raise ValueError(f"disc: refinements must be an integer from 0 to 7, got {refinements!r}")
    c = np.asarray(center, dtype=float)
    if c.shape != (2,) or not np.all(np.isfinite(c)):
        raise ValueError(f"disc: center must be 2 finite numbers (a disc is 2D), got {center!r}")
    c = c.reshape(2, 1)
    m = skfem.MeshTri.init_circle(int(refinements))
    m = skfem.MeshTri(c + radius * m.p, m.t)
    return SolidMesh(m, element, {"boundary": m.boundary_facets()})
