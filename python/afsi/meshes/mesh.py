"""The :class:`SolidMesh`: a Lagrangian solid mesh on scikit-fem, with named boundary parts and
subdomains, and the private helpers the constructors of :mod:`afsi.meshes` share.

What a :class:`SolidMesh` holds (linear geometry, the displacement element, named boundary parts
and subdomains) and its DoF layout are described in :mod:`afsi.meshes`.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import replace

import numpy as np
import numpy.typing as npt
import skfem

__all__ = ["ELEMENTS", "SolidMesh"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]

ELEMENTS: tuple[str, ...] = ("P1", "P2", "Q1", "Q2")
"""Element names: P1/P2 on triangles and tetrahedra, Q1/Q2 on quadrilaterals and hexahedra."""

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
# meshio (VTK / gmsh) hexahedron vertex order -> scikit-fem's (as skfem.io.meshio does)
_HEX_FROM_MESHIO = [0, 4, 3, 1, 7, 5, 2, 6]


def _names(keys: Iterable[str]) -> str:
    return ", ".join(repr(k) for k in keys)


def _parse_element(element: str | int, kind: str | None = None) -> tuple[str, int]:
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
        raise ValueError(f"element {element!r} does not fit a mesh of {_CELL_WORDS[kind]}: use one of {_names(valid)} (or an order 1 or 2)")
    return family, order


def _cell_kind(mesh: skfem.Mesh) -> str:
    kind = _LINEAR_GEOMETRY.get(mesh.elem)
    if kind is None or mesh.doflocs.shape[1] != mesh.p.shape[1]:
        raise ValueError(
            f"a SolidMesh needs a scikit-fem mesh with linear geometry (MeshTri, MeshTet, MeshQuad or MeshHex), got {type(mesh).__name__}"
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
        raise ValueError(
            f"degenerate input: {bad.size} of {jac.shape[0]} cell(s) of zero {measure} (zero measure), "
            f"e.g. cell(s) {bad[:5].tolist()}, the first with corners {np.round(mesh.p[:, mesh.t[:, bad[0]]].T, 6).tolist()}"
        )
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
        element: str | int = "P2",
        boundaries: Mapping[str, npt.ArrayLike] | None = None,
        subdomains: Mapping[str, npt.ArrayLike] | None = None,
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
        self.boundaries: dict[str, IntArray] = bnd
        self.subdomains: dict[str, IntArray] = sub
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

    def default_intorder(self, intorder: int | None = None) -> int:
        """The quadrature order to use: ``intorder`` itself when given (a positive integer, else
        :class:`ValueError`), otherwise ``2 * order``.

        ``2 * order`` is the polynomial degree that the default quadrature integrates exactly (per
        axis on quads/hexes). It makes the mass matrix exact on affine cells and integrates the
        small-strain stiffness (degree ``2 (order - 1)``) with two degrees to spare, which is what the
        nonlinear terms of hyperelastic laws use (F is not constant on P2 cells). P1: 2, P2: 4."""
        return self._intorder(intorder)

    def facets(self, name: str | Sequence[str]) -> IntArray:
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

    def basis(self, intorder: int | None = None, subdomain: str | None = None) -> skfem.CellBasis:
        """The vector displacement basis ``Basis(mesh, ElementVector(element), intorder=...)``.

        ``intorder`` defaults to :meth:`default_intorder` (``2 * order``). With ``subdomain`` the
        quadrature runs over that subdomain's elements only (the DoF numbering stays global).
        """
        kw = {} if subdomain is None else {"elements": self.elements(subdomain)}
        return skfem.Basis(self.mesh, self.vector_element(), intorder=self._intorder(intorder), **kw)

    def scalar_basis(self, intorder: int | None = None) -> skfem.CellBasis:
        """The scalar basis ``Basis(mesh, element)`` (its DoFs are the nodes of :meth:`nodes`)."""
        return skfem.Basis(self.mesh, self.element, intorder=self._intorder(intorder))

    def facet_basis(self, name: str | Sequence[str], intorder: int | None = None, vector: bool = True) -> skfem.FacetBasis:
        """A ``FacetBasis`` on the named boundary (or union of boundaries): the vector displacement
        element by default (surface loads), the scalar one with ``vector=False``. Normals point out
        of the solid. ``intorder`` defaults to :meth:`default_intorder`."""
        elem = self.vector_element() if vector else self.element
        return skfem.FacetBasis(self.mesh, elem, facets=self.facets(name), intorder=self._intorder(intorder))

    def _intorder(self, intorder: int | None) -> int:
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
            raise ValueError(f"the basis element {type(elem).__name__} is neither {type(self.element).__name__} nor its ElementVector")
        return False

    def boundary_dofs(self, basis: skfem.AbstractBasis, name: str | Sequence[str], component: int | None = None) -> IntArray:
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

    def nodes(self, basis: skfem.AbstractBasis | None = None) -> FloatArray:
        """The DoF points of the scalar space, shape (n, dim), in scalar DoF order.

        For a vector ``basis`` the vector DoF ``dim * k + c`` is component ``c`` at ``nodes[k]``.
        Without ``basis``, the points of this mesh's scalar element.
        """
        if basis is None:
            return np.ascontiguousarray(self.scalar_basis(intorder=1).doflocs.T)
        if self._check_basis(basis):
            return np.ascontiguousarray(basis.doflocs[:, :: self.dim].T)
        return np.ascontiguousarray(basis.doflocs.T)

    def with_element(self, element: str | int) -> SolidMesh:
        """The same mesh, boundaries and subdomains with another element (``"P1"``/``"P2"`` on
        simplices, ``"Q1"``/``"Q2"`` on quads/hexes, or an order 1 or 2)."""
        return SolidMesh(self.mesh, element, self.boundaries, self.subdomains, check=False)

    # -------------------------------------------------------------------------------- measures
    def volume(self, subdomain: str = "all") -> float:
        """Area (2D) or volume (3D) of a subdomain."""
        elems = self.elements(subdomain)
        basis = skfem.Basis(self.mesh, _ELEMENT_CLASSES[(self._kind, 1)](), intorder=2, elements=elems)
        return float(basis.dx.sum())

    def boundary_measure(self, name: str | Sequence[str]) -> float:
        """Length (2D) or area (3D) of a named boundary (or union)."""
        fb = skfem.FacetBasis(self.mesh, _ELEMENT_CLASSES[(self._kind, 1)](), facets=self.facets(name), intorder=2)
        return float(fb.dx.sum())

    def facet_midpoints(self, name: str | Sequence[str]) -> FloatArray:
        """Vertex means of the facets of a named boundary, shape (n, dim)."""
        f = self.mesh.facets[:, self.facets(name)]
        return np.ascontiguousarray(self.mesh.p[:, f].mean(axis=1).T)

    def surface_triangles(self, name: str | Sequence[str]) -> IntArray:
        """The named boundary of a tetrahedral mesh as flat triangles over the nodes of
        :meth:`nodes`, ``(n, 3)``, each oriented with the solid's outward normal: a facet's three
        vertices for P1, its four sub-triangles through the edge nodes for P2 (so that the deformed
        positions of every node of the facet enter, as for a volume under the surface)."""
        if self._kind != "tet":
            raise ValueError(f"surface_triangles: a tetrahedral mesh is needed, this one is {self._kind}")
        m = self.mesh
        facets = self.facets(name)
        tri = m.facets[:, facets].T.copy()  # (n, 3) vertices
        # orient: the element's fourth vertex lies inside, against the normal
        elem = m.f2t[0, facets]
        pts = m.p.T
        inner = np.array([np.setdiff1d(m.t[:, e], f)[0] for e, f in zip(elem, tri)])
        a, b, c = pts[tri[:, 0]], pts[tri[:, 1]], pts[tri[:, 2]]
        flip = np.einsum("ij,ij->i", np.cross(b - a, c - a), a - pts[inner]) < 0
        tri[flip] = tri[flip][:, [0, 2, 1]]
        if self.order == 1:
            return tri
        # P2: the edge node of edge k is node nvertices + k (scikit-fem's numbering; checked)
        edge_of = {tuple(sorted(e)): k for k, e in enumerate(m.edges.T.tolist())}
        nv = self.nvertices

        def mid(i: int, j: int) -> IntArray:
            return np.array([nv + edge_of[(min(x, y), max(x, y))] for x, y in zip(tri[:, i], tri[:, j])])

        ab, bc, ca = mid(0, 1), mid(1, 2), mid(2, 0)
        nodes = self.nodes()
        if not np.allclose(nodes[ab], 0.5 * (nodes[tri[:, 0]] + nodes[tri[:, 1]])):
            raise ValueError("surface_triangles: the P2 edge nodes are not numbered as expected")
        A, B, C = tri[:, 0], tri[:, 1], tri[:, 2]
        return np.concatenate([np.c_[A, ab, ca], np.c_[ab, B, bc], np.c_[ca, bc, C], np.c_[ab, bc, ca]])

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
        field: dict[str, np.ndarray] = {}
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

    def write(self, path: str | os.PathLike, file_format: str | None = None) -> None:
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


# ------------------------------------------------------- helpers of the file and gmsh constructors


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
    found = lookup[inv[a.shape[0] :]]
    if np.any(found < 0):
        missing = int(np.sum(found < 0))
        raise ValueError(f"boundary {name!r}: {missing} facet cell(s) are not facets of the mesh")
    return np.unique(found)
