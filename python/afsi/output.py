"""Run outputs: fluid and solid time series for ParaView, probe histories as CSV, and their plots.

- :class:`FluidWriter`: the Eulerian fluid on the background box, an XDMF3 time series
  ``name.xdmf`` with its heavy data in ``name.h5`` beside it. The mesh is the velocity lattice
  (the Q_k DoF points) with the quadrilaterals (2D) / hexahedra (3D) between neighbouring lattice
  points as cells; point data ``"velocity"`` (3 components, z = 0 in 2D, so glyphs and stream
  tracers work) and ``"pressure"`` (the Q1 pressure interpolated to the lattice points, exact).
- :class:`SolidWriter`: the Lagrangian solid, the same kind of series on the solid's vertices and
  linear cells, in the reference configuration: point data ``"displacement"`` (3 components) and
  any extra nodal fields, cell data ``"part"`` (the subdomain tag of each cell, as
  :meth:`afsi.meshes.SolidMesh.to_meshio` numbers them; 0 for cells in no named subdomain).
  P2/Q2 fields are written at the vertices only (their edge and interior nodes are dropped).
- :class:`ProbeCSV`: point histories, a CSV file ``time,<columns...>`` with one row per sample,
  which a resumed run continues (``append=True`` and :meth:`ProbeCSV.truncate_after`).
- :func:`plot_probes`: a PNG of a probe CSV, one subplot per column, with reference curves.

Opening a series in ParaView: File > Open the ``.xdmf`` file (keep the ``.h5`` beside it), pick
the XDMF3 reader for time series, "Xdmf3 Reader T" (the older "XDMF Reader" reads it as well),
Apply; the time steps appear in the animation toolbar. To see the solid deformed, apply the filter
*Warp By Vector* with the vector ``displacement`` (scale 1). Open the fluid and the solid files
together to see the structure in the flow. The ``.xdmf`` index appears with the first step and is
rewritten every ``flush_interval`` seconds (and on :meth:`~FluidWriter.close`), so a running or
crashed run can be opened up to its last flush.
"""

from __future__ import annotations

import csv
import math
import os
import pathlib
import time as _time
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from typing import Any, Union

import numpy as np
import numpy.typing as npt

__all__ = ["FluidWriter", "ProbeCSV", "SolidWriter", "cardiac_cycle", "plot_probes", "plot_pv_loop", "pv_columns", "read_probes"]

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
PathLike = Union[str, "os.PathLike[str]"]


# ------------------------------------------------------------------------------------- XDMF


_XINCLUDE = "http://www.w3.org/2001/XInclude"


class _XdmfSeries:
    """An XDMF3 temporal collection written with ``meshio.xdmf.TimeSeriesWriter``'s data items.

    Two things differ from that writer's own ``write_points_cells`` / ``write_data``: the ``.h5``
    lies beside the ``.xdmf`` (meshio puts it in the working directory, where the ``.xdmf`` does not
    find it), and the mesh (Geometry, Topology; its data written once, at construction) sits in the
    collection's first step, which the later steps include by XPointer. That is the layout of
    FEniCS's XDMF files: ParaView shows one data set, not the time series plus a bare ``mesh``
    block, and ``meshio.xdmf.TimeSeriesReader`` reads it. The index is rewritten (atomically) every
    ``flush_interval`` seconds and on :meth:`close`; it exists from the first step on.
    """

    _collection_name = "TimeSeries"

    def __init__(self, path: PathLike, points: FloatArray, cells: list, flush_interval: float) -> None:
        import h5py  # noqa: PLC0415
        import meshio.xdmf  # noqa: PLC0415

        path = pathlib.Path(path)
        if path.suffix != ".xdmf":
            raise ValueError(f"an XDMF time series needs a path ending in .xdmf, got {os.fspath(path)!r}")
        if not path.parent.is_dir():
            raise ValueError(f"no directory {os.fspath(path.parent)!r} for {path.name!r}")
        if math.isnan(flush_interval) or flush_interval < 0:
            raise ValueError(f"flush_interval must be a number of seconds >= 0, got {flush_interval!r}")
        self.path = path
        self.h5_path = path.with_suffix(".h5")
        self.flush_interval = float(flush_interval)
        w = meshio.xdmf.TimeSeriesWriter(path, data_format="HDF")
        # what TimeSeriesWriter.__enter__ does, with the .h5 next to the .xdmf; the data items
        # name it by its base name, which the readers resolve against the .xdmf's directory
        w.h5_filename = os.fspath(self.h5_path)
        w.h5_file = h5py.File(self.h5_path, "w")
        w.collection.set("Name", self._collection_name)
        self._writer = w
        self._closed = False
        self._last_time = -math.inf
        self._last_flush = -math.inf
        self.steps = 0
        try:
            mesh = ET.Element("Grid")  # a holder: its Geometry and Topology go into the first step
            w.points(mesh, np.ascontiguousarray(points, dtype=np.float64))
            w.cells(cells, mesh)
            self._mesh_items = list(mesh)
            w.h5_file.flush()
        except BaseException:
            w.h5_file.close()
            raise

    def _write_step(self, t: float, point_data: dict[str, np.ndarray], cell_data: dict[str, list] | None = None) -> None:
        if self._closed:
            raise ValueError(f"{os.fspath(self.path)!r} is closed")
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f"time must be finite, got {t}")
        if t < self._last_time:
            raise ValueError(f"times must not decrease: {t} after {self._last_time}")
        w = self._writer
        grid = ET.SubElement(w.collection, "Grid", Name=f"step_{self.steps}", GridType="Uniform")
        if self.steps == 0:
            grid.extend(self._mesh_items)
        else:
            ptr = f'xpointer(//Grid[@Name="{self._collection_name}"]/Grid[1]/*[self::Topology or self::Geometry])'
            ET.SubElement(grid, f"{{{_XINCLUDE}}}include", xpointer=ptr)
        ET.SubElement(grid, "Time", Value=repr(t))
        w.point_data(point_data, grid)
        if cell_data:
            w.cell_data(cell_data, grid)
        self._last_time = t
        self.steps += 1
        if _time.monotonic() - self._last_flush >= self.flush_interval:
            self.flush()

    def flush(self) -> None:
        """Flush the ``.h5`` data and rewrite the ``.xdmf`` index (atomically; none before the first step)."""
        if self._closed:
            return
        self._writer.h5_file.flush()
        if self.steps:
            ET.register_namespace("xi", _XINCLUDE)
            tmp = self.path.with_name(self.path.name + ".tmp")
            ET.ElementTree(self._writer.xdmf_file).write(tmp, xml_declaration=True, encoding="utf-8")
            os.replace(tmp, self.path)
        self._last_flush = _time.monotonic()

    def close(self) -> None:
        """Write the index and close the files (idempotent)."""
        if self._closed:
            return
        try:
            self.flush()
        finally:
            self._closed = True
            self._writer.h5_file.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _pad3(v: FloatArray) -> FloatArray:
    """``(n, 1..3)`` rows as ``(n, 3)``, zero-padded."""
    out = np.zeros((v.shape[0], 3))
    out[:, : v.shape[1]] = v
    return out


def _lattice_cells(shape: Sequence[int]) -> tuple[str, IntArray]:
    """The quads (2D) / hexahedra (3D) between neighbouring points of a C-order lattice, vertices
    in meshio's order (counter-clockwise bottom face, then the top face): positive orientation."""
    idx = np.arange(int(np.prod(shape)), dtype=np.int64).reshape(shape)
    if len(shape) == 2:
        c = [idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]]
        return "quad", np.stack([a.ravel() for a in c], axis=1)
    lo, hi = slice(None, -1), slice(1, None)
    corners = [(lo, lo), (hi, lo), (hi, hi), (lo, hi)]  # (x, y) around the face, counter-clockwise
    c = [idx[x, y, z] for z in (lo, hi) for x, y in corners]
    return "hexahedron", np.stack([a.ravel() for a in c], axis=1)


def _refine_1d(n_coarse: int, order: int) -> FloatArray:
    """The ``(order (n - 1) + 1, n)`` linear interpolation matrix from every ``order``-th point of a
    1D lattice to all of its points."""
    n_fine = order * (n_coarse - 1) + 1
    m = np.zeros((n_fine, n_coarse))
    i = np.arange(n_fine)
    j = np.minimum(i // order, n_coarse - 2) if n_coarse > 1 else np.zeros_like(i)
    f = (i - order * j) / order
    m[i, j] = 1.0 - f
    if n_coarse > 1:
        m[i, j + 1] += f
    return m


class FluidWriter(_XdmfSeries):
    """The fluid's XDMF/HDF5 time series on the velocity lattice (module notes).

    Parameters
    ----------
    path
        The ``.xdmf`` file; the data go to the ``.h5`` of the same name beside it.
    spaces
        The :class:`afsi.backends.skfem.BoxFluidSpaces` whose lattice-order vectors are written.
    flush_interval
        Seconds between rewrites of the ``.xdmf`` index (0: after every step).
    """

    def __init__(self, path: PathLike, spaces, flush_interval: float = 10.0) -> None:
        vg, pg = spaces.velocity_grid, spaces.pressure_grid
        self.dim = int(spaces.dim)
        self.order = int(spaces.order)
        self.n_velocity = int(vg.num_nodes)
        self.n_pressure = int(pg.num_nodes)
        vshape, pshape = tuple(vg.shape), tuple(pg.shape)
        if any(nv != self.order * (n - 1) + 1 for nv, n in zip(vshape, pshape)):
            raise ValueError(f"the velocity lattice {vshape} is not the order-{self.order} refinement of the pressure lattice {pshape}")
        self._pshape = pshape
        self._refine = [_refine_1d(n, self.order) for n in pshape]
        kind, cells = _lattice_cells(vshape)
        super().__init__(path, vg.node_coordinates(), [(kind, cells)], flush_interval)

    def pressure_at_velocity_points(self, p: npt.ArrayLike) -> FloatArray:
        """The Q1 pressure ``(n_pressure,)`` interpolated (multilinearly, exact) to the velocity
        lattice points: ``(n_velocity,)``."""
        p = np.asarray(p, dtype=np.float64)
        if p.shape != (self.n_pressure,):
            raise ValueError(f"pressure: expected shape ({self.n_pressure},), got {p.shape}")
        a = p.reshape(self._pshape)
        for axis, m in enumerate(self._refine):
            a = np.moveaxis(np.tensordot(m, a, axes=([1], [axis])), 0, axis)
        return a.ravel()

    def write(self, t: float, u: npt.ArrayLike, p: npt.ArrayLike) -> None:
        """Write one time step: velocity ``u`` ``(dim, n_velocity)`` and pressure ``p`` ``(n_pressure,)``,
        both in lattice order."""
        u = np.asarray(u, dtype=np.float64)
        if u.shape != (self.dim, self.n_velocity):
            raise ValueError(f"velocity: expected shape ({self.dim}, {self.n_velocity}), got {u.shape}")
        data = {"velocity": _pad3(u.T), "pressure": self.pressure_at_velocity_points(p)}
        self._write_step(t, data)


class SolidWriter(_XdmfSeries):
    """The solid's XDMF/HDF5 time series on its vertices and linear cells (module notes).

    Parameters
    ----------
    path
        The ``.xdmf`` file; the data go to the ``.h5`` of the same name beside it.
    solid_mesh
        The :class:`afsi.meshes.SolidMesh`; nodal fields are over the DoFs of its scalar basis
        ``Basis(mesh, element)``, in that order (vertices first).
    flush_interval
        Seconds between rewrites of the ``.xdmf`` index (0: after every step).
    """

    def __init__(self, path: PathLike, solid_mesh, flush_interval: float = 10.0) -> None:
        import skfem  # noqa: PLC0415

        mesh = solid_mesh.mesh
        self.dim = int(solid_mesh.dim)
        self.n_vertices = int(mesh.p.shape[1])
        basis = skfem.Basis(mesh, solid_mesh.element, intorder=1)
        self.n_nodes = int(basis.N)
        vdofs = np.asarray(basis.nodal_dofs[0], dtype=np.int64)
        tol = 1e-12 * max(1.0, float(np.abs(mesh.p).max()))
        if vdofs.shape != (self.n_vertices,) or not np.allclose(basis.doflocs[:, vdofs], mesh.p, rtol=0.0, atol=tol):
            raise ValueError("the scalar basis's vertex DoFs do not sit at the mesh vertices")  # pragma: no cover
        self._vertex_dofs = vdofs
        try:
            m, tagged = solid_mesh.to_meshio(), True
        except ValueError:  # overlapping subdomains: no single tag per cell, so no "part"
            m, tagged = type(solid_mesh)(mesh, solid_mesh.order, check=False).to_meshio(), False
        block = m.cells[0]  # the cells (to_meshio orders hexahedra's vertices for meshio)
        self._part = [np.asarray(m.cell_data["gmsh:physical"][0], dtype=np.int64)] if tagged else None
        super().__init__(path, mesh.p.T, [(block.type, np.asarray(block.data, dtype=np.int64))], flush_interval)

    def vertex_values(self, field: npt.ArrayLike, name: str = "field") -> FloatArray:
        """A nodal field ``(n_nodes,)`` or ``(n_nodes, k)`` (or already at the vertices,
        ``(n_vertices, ...)``) at the vertices."""
        a = np.asarray(field, dtype=np.float64)
        if a.ndim not in (1, 2) or a.shape[0] not in (self.n_nodes, self.n_vertices):
            raise ValueError(
                f"{name}: expected shape ({self.n_nodes},) or ({self.n_nodes}, k) over the nodes (or {self.n_vertices} vertex rows), got {a.shape}"
            )
        return a[self._vertex_dofs] if a.shape[0] == self.n_nodes else a

    def write(self, t: float, displacement: npt.ArrayLike, **fields: npt.ArrayLike) -> None:
        """Write one time step: ``displacement`` ``(n_nodes, dim)`` (or its interleaved vector-DoF
        form ``(dim n_nodes,)``) and extra nodal fields ``name=(n_nodes,)`` or ``(n_nodes, k)``;
        fields with ``k = dim`` are written as 3-vectors (zero z in 2D)."""
        d = np.asarray(displacement, dtype=np.float64)
        if d.ndim == 1 and d.size in (self.dim * self.n_nodes, self.dim * self.n_vertices):
            d = d.reshape(-1, self.dim)
        if d.ndim != 2 or d.shape[1] != self.dim:
            raise ValueError(f"displacement: expected shape ({self.n_nodes}, {self.dim}), got {d.shape}")
        data = {"displacement": _pad3(self.vertex_values(d, "displacement"))}
        for name, value in fields.items():
            if name in data:
                raise ValueError(f"field name {name!r} is taken")
            v = self.vertex_values(value, name)
            data[name] = _pad3(v) if v.ndim == 2 and v.shape[1] == 2 == self.dim else v
        cell_data = None if self._part is None else {"part": self._part}
        self._write_step(t, data, cell_data)


# -------------------------------------------------------------------------------------- CSV


def _parse_row(line: str, ncols: int) -> list[float] | None:
    """The floats of a complete data line, or None (short, long, unparsable or unterminated)."""
    if not line.endswith("\n"):
        return None
    parts = line.strip().split(",")
    if len(parts) != ncols:
        return None
    try:
        return [float(x) for x in parts]
    except ValueError:
        return None


class ProbeCSV:
    """A probe history: a CSV file with the header ``time,<columns...>`` and a row per :meth:`write`.

    Parameters
    ----------
    path
        The CSV file.
    columns
        The probe column names (not ``"time"``; no commas).
    append
        Continue an existing file (a resumed run): its header must name the same columns; an
        incomplete last line (a run killed mid-write) is dropped. Without an existing file it
        starts a new one. Call :meth:`truncate_after` with the resume time to drop the rows the
        interrupted run wrote after its checkpoint.
    flush_interval
        Seconds between flushes to disk (0: after every row); :meth:`close` always flushes.
    """

    def __init__(self, path: PathLike, columns: Sequence[str], append: bool = False, flush_interval: float = 5.0) -> None:
        self.path = pathlib.Path(path)
        self.columns: tuple[str, ...] = tuple(str(c) for c in columns)
        bad = [c for c in self.columns if not c or c == "time" or any(ch in c for ch in ',\n\r"')]
        if bad or len(set(self.columns)) != len(self.columns):
            raise ValueError(f"probe columns must be distinct, non-empty, not 'time', without commas or quotes; got {list(self.columns)}")
        if flush_interval < 0 or math.isnan(flush_interval):
            raise ValueError(f"flush_interval must be a number of seconds >= 0, got {flush_interval!r}")
        self.flush_interval = float(flush_interval)
        self.header = ",".join(("time",) + self.columns)
        if append and self.path.exists() and self.path.stat().st_size > 0:
            lines = self.path.read_text().splitlines(keepends=True)
            if lines[0].rstrip("\r\n") != self.header:
                raise ValueError(f"cannot append to {os.fspath(self.path)!r}: its header {lines[0].rstrip()!r} is not {self.header!r}")
            if not lines[-1].endswith("\n"):
                self._rewrite([ln for ln in lines[1:-1]])
        else:
            self._rewrite([])
        self._file = open(self.path, "a", newline="")
        self._last_flush = _time.monotonic()
        self._last_time = self._read_last_time()

    @property
    def last_time(self) -> float:
        """The time of the last row in the file (``-inf`` if none): where a resumed run stands."""
        return self._last_time

    def _rewrite(self, data_lines: Sequence[str]) -> None:
        tmp = self.path.with_name(self.path.name + ".tmp")
        with open(tmp, "w", newline="") as f:
            f.write(self.header + "\n")
            f.writelines(data_lines)
        os.replace(tmp, self.path)

    def _read_last_time(self) -> float:
        rows = read_probes(self.path)[1]
        return float(rows[-1, 0]) if rows.shape[0] else -math.inf

    def write(self, t: float, values: Sequence[float] | Mapping[str, float] | npt.ArrayLike) -> None:
        """Append the row ``t, values...``: a sequence in column order or a mapping column -> value."""
        if self._file is None:
            raise ValueError(f"{os.fspath(self.path)!r} is closed")
        if isinstance(values, Mapping):
            missing = [c for c in self.columns if c not in values]
            extra = [k for k in values if k not in self.columns]
            if missing or extra:
                raise ValueError(f"probe values: missing columns {missing}, unknown columns {extra}")
            vals = [values[c] for c in self.columns]
        else:
            vals = list(np.asarray(values, dtype=np.float64).ravel())
            if len(vals) != len(self.columns):
                raise ValueError(f"probe values: expected {len(self.columns)} values ({', '.join(self.columns)}), got {len(vals)}")
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f"time must be finite, got {t}")
        self._file.write(",".join(repr(float(v)) for v in [t] + vals) + "\n")
        self._last_time = t
        if _time.monotonic() - self._last_flush >= self.flush_interval:
            self.flush()

    def flush(self) -> None:
        if self._file is not None:
            self._file.flush()
            self._last_flush = _time.monotonic()

    def truncate_after(self, t: float, *, keep_equal: bool = True) -> int:
        """Rewrite the file keeping only the rows with time <= ``t`` (< ``t`` with
        ``keep_equal=False``; times within 1e-9 relative of ``t`` count as equal) and unreadable
        rows dropped; later writes append after them. Returns the number of rows kept."""
        t = float(t)
        if self._file is None:
            raise ValueError(f"{os.fspath(self.path)!r} is closed")
        self._file.close()
        self._file = None  # type: ignore[assignment]  # (closed: no file)
        try:
            tol = 1e-9 * max(1.0, abs(t))
            kept = []
            lines = self.path.read_text().splitlines(keepends=True)
            for line in lines[1:]:
                row = _parse_row(line, len(self.columns) + 1)
                if row is not None and (row[0] <= t + tol if keep_equal else row[0] < t - tol):
                    kept.append(line)
            self._rewrite(kept)
        finally:
            self._file = open(self.path, "a", newline="")
            self._last_flush = _time.monotonic()
        self._last_time = self._read_last_time()
        return len(kept)

    def close(self) -> None:
        """Flush and close (idempotent)."""
        if self._file is not None:
            self._file.close()
            self._file = None  # type: ignore[assignment]  # (closed: no file)

    @property
    def closed(self) -> bool:
        return self._file is None

    def __enter__(self) -> ProbeCSV:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_probes(path: PathLike) -> tuple[list[str], FloatArray]:
    """The probe columns (without ``"time"``) and the rows ``(n, 1 + columns)`` (time first) of a
    probe CSV; incomplete or unreadable rows are skipped."""
    with open(path, newline="") as f:
        lines = f.readlines()
    if not lines:
        raise ValueError(f"{os.fspath(path)!r} is empty: not a probe CSV")
    header = next(csv.reader([lines[0]]))
    if not header or header[0].strip() != "time":
        raise ValueError(f"{os.fspath(path)!r}: the first column must be 'time', got header {lines[0].rstrip()!r}")
    rows = [r for r in (_parse_row(ln, len(header)) for ln in lines[1:]) if r is not None]
    data = np.array(rows, dtype=np.float64).reshape(len(rows), len(header))
    return [h.strip() for h in header[1:]], data


# ------------------------------------------------------------------------------------- plots


def plot_probes(
    csv_path: PathLike,
    png_path: PathLike,
    references: Mapping[str, Sequence[tuple[str, npt.ArrayLike]]] | None = None,
    title: str | None = None,
) -> str:
    """A PNG of a probe CSV: one subplot per column against time, stacked, sharing the time axis.

    ``references`` maps a column to ``(label, (n, 2) rows (t, value))`` curves drawn dashed on
    that column's subplot, with a legend (a column the CSV lacks raises ``ValueError``). Rendered
    on matplotlib's Agg canvas without pyplot: no display needed, and the caller's pyplot backend
    and figures are left alone. Returns the PNG path (a ``str``).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: PLC0415
    from matplotlib.figure import Figure  # noqa: PLC0415

    columns, data = read_probes(csv_path)
    references = dict(references or {})
    unknown = [k for k in references if k not in columns]
    if unknown:
        raise ValueError(f"references for unknown columns {unknown}; the CSV has {columns}")
    if not columns:
        raise ValueError(f"{os.fspath(csv_path)!r} has no probe columns")
    fig = Figure(figsize=(8.0, 1.0 + 2.2 * len(columns)), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(columns), 1, sharex=True, squeeze=False)[:, 0]
    for k, (ax, name) in enumerate(zip(axes, columns)):
        ax.plot(data[:, 0], data[:, k + 1], "-", color="k", lw=1.5, label="afsi")
        for label, curve in references.get(name, []):
            c = np.asarray(curve, dtype=np.float64)
            if c.ndim != 2 or c.shape[1] != 2:
                raise ValueError(f"reference {label!r} for {name!r}: expected (n, 2) rows (t, value), got shape {c.shape}")
            ax.plot(c[:, 0], c[:, 1], "--", lw=1.2, label=str(label))
        if references.get(name):
            ax.legend(fontsize="small")
        ax.set_ylabel(name)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("time")
    if title:
        fig.suptitle(title)
    png_path = os.fspath(png_path)
    fig.savefig(png_path, dpi=120, format="png")
    return png_path


# ------------------------------------------------------------------------------- cardiac cycle


def pv_columns(columns: Sequence[str]) -> tuple[str, str | None] | None:
    """The probe columns of a pressure-volume loop: the first cavity volume (``NAME_volume``)
    and the first fluid pressure (``NAME_p``, or None); None without a volume."""
    volumes = [c for c in columns if c.endswith("_volume")]
    pressures = [c for c in columns if c.endswith("_p")]
    if not volumes:
        return None
    return volumes[0], (pressures[0] if pressures else None)


def cardiac_cycle(t: npt.ArrayLike, volume: npt.ArrayLike, period: float | None = None) -> dict[str, Any]:
    """End-diastolic and end-systolic volumes (the largest and the smallest), stroke volume
    (their difference) and ejection fraction (stroke over end-diastolic volume) of a cavity's
    volume over time: over the last full ``period`` of the record (or the whole record, and
    ``cycles`` 0, when it is shorter or no period is given)."""
    t, v = np.asarray(t, dtype=float), np.asarray(volume, dtype=float)
    cycles = 0 if period is None or len(t) == 0 else int(np.floor((t[-1] - t[0]) / period + 1e-9))
    if cycles >= 1 and period is not None:
        end = t[0] + cycles * period
        keep = (t >= end - period - 1e-12) & (t <= end + 1e-12)
        t, v = t[keep], v[keep]
    edv, esv = float(v.max()), float(v.min())
    return {
        "end_diastolic_volume": edv,
        "end_systolic_volume": esv,
        "stroke_volume": edv - esv,
        "ejection_fraction": (edv - esv) / edv if edv > 0 else float("nan"),
        "cycles": cycles,
        "window": [float(t[0]), float(t[-1])] if len(t) else [],
    }


def plot_pv_loop(csv_path: PathLike, png_path: PathLike, period: float | None = None, title: str | None = None) -> str | None:
    """``pv_loop.png`` of a probe CSV with a cavity volume and a fluid pressure
    (:func:`pv_columns`): pressure against volume, each cycle of ``period`` in its own shade
    (the last darkest), its start marked. None (nothing drawn) without those columns."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: PLC0415
    from matplotlib.figure import Figure  # noqa: PLC0415

    columns, data = read_probes(csv_path)
    cols = pv_columns(columns)
    if cols is None or cols[1] is None or data.shape[0] < 2:
        return None
    t, v, p = data[:, 0], data[:, 1 + columns.index(cols[0])], data[:, 1 + columns.index(cols[1])]
    fig = Figure(figsize=(5.5, 4.5), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    # a sample at the end of a cycle closes it (the last sample of a run of whole cycles too)
    cycle = np.zeros(len(t), dtype=int) if not period else np.maximum(np.floor((t - t[0]) / period - 1e-9), 0).astype(int)
    n = int(cycle.max()) + 1
    for k in range(n):
        sel = cycle == k
        ax.plot(v[sel], p[sel], "-", lw=1.4, color=str(0.75 - 0.75 * (k + 1) / n), label=f"cycle {k + 1}" if n > 1 else None)
    ax.plot(v[0], p[0], "o", color="tab:red", label="start")
    ax.set_xlabel(cols[0])
    ax.set_ylabel(cols[1])
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small")
    if title:
        ax.set_title(title, fontsize="small")
    png_path = os.fspath(png_path)
    fig.savefig(png_path, dpi=120, format="png")
    return png_path
