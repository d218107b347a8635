"""Solid meshes from files: :func:`read` (any mesh file meshio reads) and :func:`from_meshio`
(a ``meshio.Mesh``), with the file's tagged groups and cell sets as named parts."""

from __future__ import annotations

import os
import re
from collections.abc import Mapping, Sequence

import numpy as np

from .mesh import (
    _CELL_WORDS,
    _HEX_FROM_MESHIO,
    _MESH_CLASSES,
    FloatArray,
    SolidMesh,
    _check_cells,
    _compact,
    _match_facets,
    _names,
    _parse_element,
)

__all__ = ["from_meshio", "read"]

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
    "line": 2,
    "line3": 2,
    "triangle": 3,
    "triangle6": 3,
    "triangle7": 3,
    "quad": 4,
    "quad8": 4,
    "quad9": 4,
}
_FACET_OF = {"tri": (2,), "quad": (2,), "tet": (3,), "hex": (4,)}
_OTHER_CELLS = {"wedge": 3, "wedge15": 3, "pyramid": 3, "pyramid13": 3, "polygon": 2, "line": 1, "line3": 1, "vertex": 0}
_TAG_KEYS = ("gmsh:physical", "medit:ref", "cell_tags", "tags", "markers", "subdomains", "material")


def _tag_key(cell_data: Mapping[str, list], blocks: Sequence[int], tags: str | None) -> str | None:
    if tags is None:
        return None
    candidates = [
        k for k, v in cell_data.items() if k != "gmsh:geometrical" and all(np.issubdtype(np.asarray(v[i]).dtype, np.integer) for i in blocks)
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
    element: str | int = "P2",
    *,
    tags: str | None = "auto",
    names: Mapping[int, str] | None = None,
) -> SolidMesh:
    """A :class:`SolidMesh` from a ``meshio.Mesh`` (see :func:`read`)."""
    blocks = list(m.cells)
    types = [b.type for b in blocks]
    dims = [(_MESHIO_CELLS[t][1] if t in _MESHIO_CELLS else _OTHER_CELLS.get(t, 0)) for t in types]
    top, kind, top_blocks = _top_cells(types, dims)
    family, order = _parse_element(element, kind)
    cells, offsets = _cell_array(blocks, types, top_blocks, kind)
    facet_blocks = [i for i, (t, d) in enumerate(zip(types, dims, strict=True)) if d == top - 1 and _MESHIO_FACETS.get(t) in _FACET_OF[kind]]
    points = _flat_points(m.points, top)
    # named sets: (cell block, local index arrays) per name, for subdomains and for boundaries
    rename = dict(names or {})
    key = _tag_key(m.cell_data, top_blocks, tags)
    sub_parts, bnd_parts = _tagged_parts(m, key, rename, blocks, types, top, top_blocks, offsets, facet_blocks)
    _add_cell_sets(m, sub_parts, bnd_parts, blocks, types, top_blocks, offsets, facet_blocks)
    return _solid_mesh(points, cells, kind, order, sub_parts, bnd_parts)


def _top_cells(types: Sequence[str], dims: Sequence[int]) -> tuple[int, str, list[int]]:
    """The cells of the highest dimension: that dimension, their kind and their blocks; a
    ValueError where there are none, or they are unsupported or of mixed kinds."""
    if not types or max(dims) < 2:
        raise ValueError(f"no cells to build a solid from (found {sorted(set(types)) or 'none'}); supported cells are {_names(_MESHIO_CELLS)}")
    top = max(dims)
    top_blocks = [i for i, (t, d) in enumerate(zip(types, dims, strict=True)) if d == top and t in _MESHIO_CELLS]
    # in 3D, triangles/quads are facets; in 2D, triangles/quads are the cells
    unsupported = sorted({t for t, d in zip(types, dims, strict=True) if d == top and t not in _MESHIO_CELLS})
    if unsupported:
        raise ValueError(f"unsupported {top}D cells {unsupported}: supported cells are {_names(_MESHIO_CELLS)}")
    kinds = sorted({_MESHIO_CELLS[types[i]][0] for i in top_blocks})
    if len(kinds) > 1:
        raise ValueError(f"mixed {top}D cells ({', '.join(_CELL_WORDS[k] for k in kinds)}): scikit-fem needs one cell type")
    return top, kinds[0], top_blocks


def _cell_array(blocks: Sequence, types: Sequence[str], top_blocks: Sequence[int], kind: str) -> tuple[np.ndarray, np.ndarray]:
    """The vertex indices of the cells of ``top_blocks`` stacked (higher-order nodes dropped,
    hexes in scikit-fem's vertex order), and each block's first row in that stack."""
    nv = _MESHIO_CELLS[types[top_blocks[0]]][2]
    cells = np.vstack([np.asarray(blocks[i].data, dtype=np.int64)[:, :nv] for i in top_blocks])
    if kind == "hex":
        cells = cells[:, _HEX_FROM_MESHIO]
    offsets = np.cumsum([0] + [len(blocks[i].data) for i in top_blocks])
    return cells, offsets


def _flat_points(raw, top: int) -> FloatArray:
    """The points in ``top`` coordinates: extra coordinates must be constant (a flat mesh) and
    are dropped."""
    points = np.asarray(raw, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] < top:
        raise ValueError(f"degenerate input: points of shape {points.shape} for {top}D cells")
    if points.shape[1] > top:
        extra = points[:, top:]
        scale = max(float(np.ptp(points[:, :top])), 1.0)
        if np.any(np.abs(extra - extra[:1]) > 1e-12 * scale):
            raise ValueError(f"{top}D cells on a curved or tilted surface in {points.shape[1]}D: only flat meshes are supported")
        points = points[:, :top]
    return points


def _tagged_parts(
    m,
    key: str | None,
    rename: Mapping[int, str],
    blocks: Sequence,
    types: Sequence[str],
    top: int,
    top_blocks: Sequence[int],
    offsets: np.ndarray,
    facet_blocks: Sequence[int],
) -> tuple[dict[str, list[np.ndarray]], dict[str, list[np.ndarray]]]:
    """The groups of the integer cell data ``key`` (none without one): per name, the cell index
    arrays of the subdomains and the facet vertex rows of the boundaries."""
    sub_parts: dict[str, list[np.ndarray]] = {}
    bnd_parts: dict[str, list[np.ndarray]] = {}  # facet vertex rows
    if key is None:
        return sub_parts, bnd_parts
    field = getattr(m, "field_data", {}) or {}
    gmsh_tags = key == "gmsh:physical"

    def label(tag: int, dim: int) -> str:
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
    return sub_parts, bnd_parts


def _add_cell_sets(
    m,
    sub_parts: dict[str, list[np.ndarray]],
    bnd_parts: dict[str, list[np.ndarray]],
    blocks: Sequence,
    types: Sequence[str],
    top_blocks: Sequence[int],
    offsets: np.ndarray,
    facet_blocks: Sequence[int],
) -> None:
    """Add meshio's named cell sets (gmsh 4 files carry their physical groups as these too) to
    the subdomains and boundaries; one that is also a tagged group must be the same set."""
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


def _solid_mesh(
    points: FloatArray,
    cells: np.ndarray,
    kind: str,
    order: int,
    sub_parts: Mapping[str, list[np.ndarray]],
    bnd_parts: Mapping[str, list[np.ndarray]],
) -> SolidMesh:
    """The checked :class:`SolidMesh` of the cells (unused points dropped) with the named parts
    (the subdomain ``"all"``, if given, must be all cells and is dropped)."""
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
    path: str | os.PathLike,
    element: str | int = "P2",
    *,
    tags: str | None = "auto",
    names: Mapping[int, str] | None = None,
    file_format: str | None = None,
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


def _meshio_read(meshio, name: str, file_format: str | None):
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
