"""Pictures of a run from its own outputs: the fluid field on the box with the deformed solid on
top, one PNG per chosen frame, or all frames as an animation with the probe curves beside them.

``afsi plot DIR`` (and a scene's ``output.pictures``, at the end of ``afsi run``) read the run's
files, never the run itself: the XDMF/HDF5 series of :mod:`afsi.output` (``fluid.xdmf``,
``solid.xdmf`` or ``solid_NAME.xdmf`` per body, and a resumed run's ``*_from_STEP.xdmf``),
``probes.csv`` and ``scene.toml``. A run that is still going can be drawn up to its last flushed
frame (the ``.xdmf`` index is rewritten every few seconds; HDF5's file lock is not taken).

* The field (``field``): ``speed`` (the velocity magnitude, the default), a component ``u``,
  ``v``, ``w``, ``pressure``, or ``vorticity`` (2D: ``dv/dx - du/dy``; 3D: its component normal to
  the slice), on the velocity lattice as written (the Q2 DoF points; the pressure interpolated
  to them), drawn cell by cell with equal aspect and a colour bar in the scene's units
  (``units = {length = "cm", time = "s", mass = "g"}``, or ``pressure = "kPa"`` for a named unit).
* The solid: each body's deformed outline (``mesh=True``: all its element edges) on top; in 3D the
  cut of the deformed solid by the slice (filled, with its outline), and a second picture of the
  solid's surface coloured by the displacement's magnitude.
* 3D: a plane through the box, ``slice="z=0.2"`` (any axis; the default: the middle plane normal to
  the box's shortest side), sampled linearly between the two lattice planes beside it (exact on a
  lattice plane).
* Frames: ``times`` (the nearest frame to each) or ``frames`` (indices, negative from the end);
  the default is the last frame.
* A cavity's volume and a fluid pressure among the probes (a beating ventricle): the
  pressure-volume loop too, ``pv_loop.png`` (:func:`afsi.output.plot_pv_loop`, one shade per
  cycle of the cavity probe's ``period``).
* ``animate=True``: every frame into ``FIELD.gif`` (Pillow) or ``FIELD.mp4`` (``fmt="mp4"``: ffmpeg
  from the ``imageio-ffmpeg`` package), with the probe curves of ``probes.csv`` beside the field,
  drawn up to each frame's time.

Rendered on matplotlib's Agg canvas without pyplot (headless; the caller's pyplot state is left
alone). Bad input (no outputs, an unknown field, a time outside the run, a slice outside the box)
raises :class:`PictureError` with one line.
"""

from __future__ import annotations

import difflib
import glob
import os
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from afsi.errors import SceneError

# Read the files of a run that is still writing them: HDF5 would refuse to open an .h5 that
# another process holds open for writing (its file lock), though the flushed steps are readable.
os.environ.setdefault("HDF5_USE_FILE_LOCKING", "FALSE")

__all__ = ["FIELDS", "PictureError", "RunFiles", "cut", "field_figure", "parse_slice", "pictures", "scene_pictures"]

FloatArray = npt.NDArray[np.float64]

FIELDS = {
    "speed": "velocity magnitude",
    "u": "velocity x",
    "v": "velocity y",
    "w": "velocity z",
    "pressure": "pressure",
    "vorticity": "vorticity",
}
"""The fields a picture can show, with their labels."""

PICTURE_KEYS = ("field", "times", "frames", "slice", "mesh", "animate", "format", "fps")
"""The keys of a scene's ``output.pictures`` table (the options of :func:`pictures`)."""


class PictureError(SceneError):
    """Bad input for a picture (one line)."""


# -- reading a run's files -------------------------------------------------------------------


@dataclass
class _Series:
    """One XDMF time series (its files in resume order): the reference points ``(n, d)``, the
    cells ``(type, (m, k))`` and, per frame, its time and where its data are (the ``.xdmf`` file
    and its step's element)."""

    points: FloatArray
    cells: tuple[str, np.ndarray]
    times: FloatArray
    where: list[tuple[str, Any]]

    def read(self, k: int) -> dict[str, np.ndarray]:
        """Frame ``k``'s point data (name -> array), read from the ``.h5`` beside the ``.xdmf``."""
        import h5py  # noqa: PLC0415

        path, grid = self.where[k]
        out = {}
        for attr in grid.iter("Attribute"):
            if attr.get("Center") != "Node":
                continue
            item = attr.find("DataItem")
            name, dataset = item.text.strip().split(":")
            with h5py.File(os.path.join(os.path.dirname(path), name), "r") as h5:
                out[attr.get("Name")] = np.asarray(h5[dataset])
        return out


def _series_files(out: str, stem: str) -> list[str]:
    """``stem.xdmf`` and a resumed run's ``stem_from_STEP.xdmf``, in the order they were written."""
    files = [os.path.join(out, f"{stem}.xdmf")] if os.path.exists(os.path.join(out, f"{stem}.xdmf")) else []
    resumed = []
    for p in glob.glob(os.path.join(glob.escape(out), f"{glob.escape(stem)}_from_*.xdmf")):
        m = re.fullmatch(re.escape(stem) + r"_from_(\d+)\.xdmf", os.path.basename(p))
        if m:
            resumed.append((int(m.group(1)), p))
    return files + [p for _, p in sorted(resumed)]


def _time_of(grid: Any) -> float:
    """The time of one step (an XDMF ``Grid`` element)."""
    t = grid.find("Time")
    value = None if t is None else t.get("Value")
    if value is None:
        raise ValueError("a step without a time")
    return float(value)


def _read_series(files: Sequence[str]) -> _Series | None:
    """The frames of ``files`` (a later file's frames replace an earlier one's from its first
    time on, as a resumed run goes on from its checkpoint)."""
    import xml.etree.ElementTree as ET  # noqa: PLC0415

    import meshio.xdmf  # noqa: PLC0415

    points = cells = None
    times: list[float] = []
    where: list[tuple[str, Any]] = []
    for path in files:
        try:
            if points is None:
                with meshio.xdmf.TimeSeriesReader(path) as r:
                    p, c = r.read_points_cells()
                points, cells = np.asarray(p, dtype=float), (c[0].type, np.asarray(c[0].data))
            collection = next(g for g in ET.parse(path).getroot().iter("Grid") if g.get("CollectionType") == "Temporal")
            steps = [g for g in collection if g.tag == "Grid"]
            ts = [_time_of(g) for g in steps]
        except Exception as e:  # noqa: BLE001 - a file being written, or not an XDMF series
            raise PictureError(f"cannot read {path}: {e}") from None
        if ts:
            keep = [i for i, t in enumerate(times) if t < ts[0]]
            times, where = [times[i] for i in keep], [where[i] for i in keep]
            times += ts
            where += [(path, g) for g in steps]
    if points is None or cells is None or not times:
        return None
    return _Series(points, cells, np.asarray(times), where)


class RunFiles:
    """The outputs of the run in ``out`` (read only): the fluid series, each body's solid series,
    the probes and the scene."""

    def __init__(self, out: str) -> None:
        if not os.path.isdir(out):
            raise PictureError(f"{out}: no such folder (give the --out folder of an afsi run)")
        self.out = out
        self.scene: dict[str, Any] = {}
        scene_file = os.path.join(out, "scene.toml")
        if os.path.exists(scene_file):
            with open(scene_file, "rb") as fh:
                self.scene = tomllib.load(fh)
        self.fluid = _read_series(_series_files(out, "fluid"))
        self.solids: dict[str, _Series] = {}
        stems = {os.path.basename(p)[: -len(".xdmf")] for p in glob.glob(os.path.join(glob.escape(out), "solid*.xdmf"))}
        for stem in sorted(s for s in stems if "_from_" not in s):
            s = _read_series(_series_files(out, stem))
            if s is not None:
                self.solids["solid" if stem == "solid" else stem[len("solid_") :]] = s
        if self.fluid is None and not self.solids:
            raise PictureError(
                f"{out}: no outputs to draw (no fluid.xdmf or solid*.xdmf with a frame; is it the --out of an afsi run with output.frames > 0?)"
            )
        base = self.fluid if self.fluid is not None else next(iter(self.solids.values()))
        self.times: FloatArray = base.times
        self.dim = int(base.points.shape[1])
        self.units = dict(self.scene.get("units") or {})
        self.probes_csv = os.path.join(out, "probes.csv")
        if self.fluid is not None:
            self._lattice()

    @property
    def _fluid(self) -> _Series:
        """The fluid series (a field picture's: the callers have checked there is one)."""
        if self.fluid is None:
            raise PictureError(f"{self.out}: no fluid series (a solid-only run)")
        return self.fluid

    def _lattice(self) -> None:
        """The velocity lattice's axes (C order, x slowest) from the fluid series' points."""
        p = self._fluid.points
        self.axes = [np.unique(p[:, a]) for a in range(self.dim)]
        self.shape = tuple(len(a) for a in self.axes)
        lattice = int(np.prod(self.shape)) == p.shape[0]
        if not lattice or not np.allclose(p.reshape(*self.shape, self.dim)[(slice(None),) + (0,) * (self.dim - 1)][:, 0], self.axes[0]):
            raise PictureError(f"{self.out}: the fluid series' points are not a lattice in C order (not written by afsi?)")

    # -- frames --------------------------------------------------------------------------

    def frame_indices(self, times: Sequence[float] | None = None, frames: Sequence[int] | None = None) -> list[int]:
        """The frames nearest to ``times``, or the frames of index ``frames``; default the last."""
        n = len(self.times)
        if times is not None and frames is not None:
            raise PictureError("give times or frames, not both")
        if frames is not None:
            out = []
            for k in frames:
                if not isinstance(k, (int, np.integer)) or isinstance(k, bool) or not -n <= k < n:
                    raise PictureError(f"frame {k!r} is not one of the run's {n} frames (0 to {n - 1}, or negative from the end)")
                out.append(int(k) % n)
            return out
        if times is None:
            return [n - 1]
        t = self.times
        gap = float(np.diff(t).max()) if n > 1 else 0.0
        out = []
        for v in times:
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (t[0] - 0.5 * gap <= v <= t[-1] + 0.5 * gap):
                raise PictureError(f"time {v!r} is outside the run's frames (t = {t[0]:.6g} to {t[-1]:.6g}, {n} frames)")
            out.append(int(np.argmin(np.abs(t - v))))
        return out

    def solid_at(self, name: str, t: float) -> tuple[FloatArray, FloatArray, tuple[str, np.ndarray]] | None:
        """Body ``name``'s deformed vertices ``(n, d)``, displacement ``(n, 3)`` and cells at the
        frame nearest to ``t`` (None when its series has no frame within half a frame of it)."""
        s = self.solids[name]
        k = int(np.argmin(np.abs(s.times - t)))
        gap = float(np.diff(self.times).min()) if len(self.times) > 1 else np.inf
        if abs(s.times[k] - t) > 0.5 * gap + 1e-12 * max(1.0, abs(t)):
            return None
        d = np.asarray(s.read(k)["displacement"], dtype=float)
        return s.points + d[:, : self.dim], d, s.cells

    def field(self, name: str, k: int, plane: tuple[int, float] | None = None) -> FloatArray:
        """Field ``name`` at fluid frame ``k`` on the lattice (2D) or on the plane ``(axis, value)``
        (3D), as an array over the in-plane lattice axes."""
        if self.dim == 3 and plane is None:
            raise PictureError(f"{self.out}: a 3D field is drawn on a plane: give one (axis, value)")
        data = self._fluid.read(k)
        vel = np.asarray(data["velocity"], dtype=float).reshape(*self.shape, 3)
        d = self.dim
        if name == "speed":
            f = np.sqrt((vel[..., :d] ** 2).sum(axis=-1))
        elif name in ("u", "v", "w"):
            f = vel[..., "uvw".index(name)]
        elif name == "pressure":
            f = np.asarray(data["pressure"], dtype=float).reshape(self.shape)
        else:  # vorticity: its out-of-plane component (2D), the one normal to the slice (3D)
            a, b = (0, 1) if d == 2 or plane is None else [i for i in range(3) if i != plane[0]]
            f = np.gradient(vel[..., b], self.axes[a], axis=a) - np.gradient(vel[..., a], self.axes[b], axis=b)
        if d == 2 or plane is None:
            return f
        axis, value = plane
        return _on_plane(f, self.axes[axis], axis, value)


def _on_plane(f: FloatArray, coords: FloatArray, axis: int, value: float) -> FloatArray:
    """``f`` on the plane ``x_axis = value``, linear between the two lattice planes beside it."""
    i = int(np.clip(np.searchsorted(coords, value) - 1, 0, len(coords) - 2))
    w = (value - coords[i]) / (coords[i + 1] - coords[i])
    w = float(np.clip(w, 0.0, 1.0))
    return (1.0 - w) * np.take(f, i, axis=axis) + w * np.take(f, i + 1, axis=axis)


# -- options -----------------------------------------------------------------------------------


def _field_name(field: str | None, dim: int) -> str:
    field = field or "speed"
    if field not in FIELDS or (field == "w" and dim == 2):
        valid = [f for f in FIELDS if not (f == "w" and dim == 2)]
        near = difflib.get_close_matches(str(field), valid, n=1)
        hint = f"; did you mean {near[0]!r}?" if near else ""
        raise PictureError(f"unknown field {field!r}{hint} Fields: {', '.join(valid)}")
    return field


def parse_slice(text: str | None, run: RunFiles) -> tuple[int, float] | None:
    """``"z=0.2"`` as ``(axis, value)``; None in 2D. The default: the middle plane normal to the
    box's shortest side."""
    if run.dim == 2:
        if text:
            raise PictureError(f"--slice {text}: a slice is for 3D runs; this run is 2D")
        return None
    lo = [float(a[0]) for a in run.axes]
    hi = [float(a[-1]) for a in run.axes]
    if not text:
        axis = int(np.argmin(np.subtract(hi, lo)))
        return axis, 0.5 * (lo[axis] + hi[axis])
    m = re.fullmatch(r"\s*([xyz])\s*=\s*(\S+)\s*", str(text))
    try:
        value = float(m.group(2)) if m else None
    except ValueError:
        value = None
    if m is None or value is None or not np.isfinite(value):
        raise PictureError(f"--slice {text!r}: give an axis and a value, e.g. z=0.2")
    axis = "xyz".index(m.group(1))
    tol = 1e-9 * (hi[axis] - lo[axis])
    if not lo[axis] - tol <= value <= hi[axis] + tol:
        raise PictureError(f"--slice {text}: outside the box ({m.group(1)} from {lo[axis]:g} to {hi[axis]:g})")
    return axis, value


def _unit(run: RunFiles, field: str) -> str:
    u = run.units
    length, time_, mass = u.get("length"), u.get("time"), u.get("mass")
    if field == "pressure":
        if u.get("pressure"):
            return str(u["pressure"])
        return f"{mass}/({length} {time_}^2)" if length and time_ and mass else ""
    if field == "vorticity":
        return f"1/{time_}" if time_ else ""
    return f"{length}/{time_}" if length and time_ else ""


def _label(name: str, unit: str) -> str:
    return f"{name} [{unit}]" if unit else name


# -- drawing -----------------------------------------------------------------------------------


def _edges(cells: tuple[str, np.ndarray], outline: bool) -> np.ndarray:
    """The edges ``(m, 2)`` of 2D cells (triangles, quads; higher-order ones by their corners):
    all of them, or (``outline``) those of one cell only, the boundary."""
    kind, c = cells
    nv = 4 if kind.startswith("quad") else 3
    c = np.asarray(c)[:, :nv]
    e = np.concatenate([c[:, [i, (i + 1) % nv]] for i in range(nv)])
    uniq, count = np.unique(np.sort(e, axis=1), axis=0, return_counts=True)
    return uniq[count == 1] if outline else uniq


_HEX_TETS = np.array([[0, 1, 2, 6], [0, 2, 3, 6], [0, 3, 7, 6], [0, 7, 4, 6], [0, 4, 5, 6], [0, 5, 1, 6]])


def _tets(cells: tuple[str, np.ndarray]) -> np.ndarray:
    kind, c = cells
    c = np.asarray(c)
    if kind.startswith("tetra"):
        return c[:, :4]
    if kind.startswith("hexahedron"):
        return c[:, :8][:, _HEX_TETS].reshape(-1, 4)
    raise PictureError(f"a 3D solid of {kind} cells cannot be cut (tetrahedra and hexahedra can)")


def cut(points: FloatArray, cells: tuple[str, np.ndarray], axis: int, value: float) -> tuple[list[FloatArray], FloatArray]:
    """The cut of a 3D mesh (deformed ``points``) by the plane ``x_axis = value``: its polygons (in
    the plane's two coordinates) and its outline's segments ``(m, 2, 2)`` (the cut edges of faces
    that only one tetrahedron has)."""
    tets = _tets(cells)
    s = points[:, axis] - value
    st = s[tets]
    crossing = (st.min(axis=1) < 0) & (st.max(axis=1) > 0)
    inplane = [a for a in range(3) if a != axis]
    polys: list[FloatArray] = []
    segments: dict[tuple, list] = {}
    pairs = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)]
    faces = [(0, 1, 2), (0, 1, 3), (0, 2, 3), (1, 2, 3)]
    for tet in tets[crossing]:
        crossed = []  # (the mesh edge, the cut point on it)
        for i, j in pairs:
            a, b = int(tet[i]), int(tet[j])
            if (s[a] < 0) != (s[b] < 0):
                w = s[a] / (s[a] - s[b])
                crossed.append(((min(a, b), max(a, b)), (points[a] + w * (points[b] - points[a]))[inplane]))
        P = np.asarray([p for _, p in crossed])
        c = P.mean(axis=0)
        polys.append(P[np.argsort(np.arctan2(P[:, 1] - c[1], P[:, 0] - c[0]))])
        for f in faces:
            vs = {int(tet[v]) for v in f}
            on = [(e, p) for e, p in crossed if set(e) <= vs]
            if len(on) == 2:  # the face is cut: a segment of the cut's boundary if no other tet has the face
                segments.setdefault((on[0][0], on[1][0]) if on[0][0] < on[1][0] else (on[1][0], on[0][0]), []).append(np.array([on[0][1], on[1][1]]))
    outline = [v[0] for v in segments.values() if len(v) == 1]
    return polys, np.asarray(outline).reshape(-1, 2, 2)


def _surface(points: FloatArray, cells: tuple[str, np.ndarray]) -> np.ndarray:
    """The boundary faces (triangles ``(m, 3)``) of a 3D mesh: the tetrahedra's faces that one
    of them has (hexahedra split into tetrahedra first)."""
    tets = _tets(cells)
    faces = np.concatenate([tets[:, [0, 1, 2]], tets[:, [0, 1, 3]], tets[:, [0, 2, 3]], tets[:, [1, 2, 3]]])
    key = np.sort(faces, axis=1)
    _, first, count = np.unique(key, axis=0, return_index=True, return_counts=True)
    return faces[first[count == 1]]


def _figure(width: float, height: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: PLC0415
    from matplotlib.figure import Figure  # noqa: PLC0415

    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


_CMAPS = {"speed": "viridis", "pressure": "coolwarm", "vorticity": "RdBu_r", "u": "RdBu_r", "v": "RdBu_r", "w": "RdBu_r"}


def _limits(field: str, values: Sequence[FloatArray]) -> tuple[float, float]:
    """Colour limits over ``values``: the range; symmetric about 0 for the signed fields (for the
    vorticity its 99.5th percentile of magnitude: the solid's force makes it spike there)."""
    allv = np.concatenate([np.ravel(v) for v in values])
    allv = allv[np.isfinite(allv)]
    if allv.size == 0:
        return 0.0, 1.0
    if field == "vorticity":
        m = float(np.percentile(np.abs(allv), 99.5)) or 1.0
        return -m, m
    if field in ("u", "v", "w"):
        m = float(np.abs(allv).max()) or 1.0
        return -m, m
    lo, hi = float(allv.min()), float(allv.max())
    return (lo, hi) if hi > lo else (lo - 0.5, lo + 0.5)


class _FieldPicture:
    """One field picture (axes, image, colour bar, the bodies on top), redrawn frame by frame."""

    def __init__(self, ax, run: RunFiles, field: str, plane, limits, mesh: bool) -> None:
        from matplotlib.collections import LineCollection, PolyCollection  # noqa: PLC0415

        self.ax, self.run, self.field, self.plane, self.mesh = ax, run, field, plane, mesh
        axes = run.axes if plane is None else [run.axes[a] for a in range(3) if a != plane[0]]
        self.h, self.v = ("xyz"[a] for a in ((0, 1) if plane is None else [a for a in range(3) if a != plane[0]]))
        x, y = axes
        # the lattice is uniform: each value fills the cell of its point (half a spacing around it)
        hx, hy = 0.5 * (x[1] - x[0]), 0.5 * (y[1] - y[0])
        self.image = ax.imshow(
            np.zeros((len(y), len(x))),
            origin="lower",
            extent=(x[0] - hx, x[-1] + hx, y[0] - hy, y[-1] + hy),
            cmap=_CMAPS[field],
            vmin=limits[0],
            vmax=limits[1],
            interpolation="nearest",
            aspect="equal",
        )
        ax.set_xlim(x[0], x[-1])
        ax.set_ylim(y[0], y[-1])
        length = run.units.get("length")
        ax.set_xlabel(_label(self.h, length or ""))
        ax.set_ylabel(_label(self.v, length or ""))
        # beside the axes and as tall as they are (a wide channel's axes are much lower than the figure)
        cb = ax.figure.colorbar(self.image, cax=ax.inset_axes((1.03, 0.0, 0.025, 1.0)))
        cb.set_label(_label(FIELDS[field] if field != "vorticity" or plane is None else f"vorticity {'xyz'[plane[0]]}", _unit(run, field)))
        self.lines = {name: ax.add_collection(LineCollection([], colors="k", linewidths=1.2)) for name in run.solids}
        grey = (0.85, 0.85, 0.85, 0.85)
        self.cuts = {n: ax.add_collection(PolyCollection([], facecolors=grey, edgecolors=grey, linewidths=0.3)) for n in run.solids} if plane else {}
        self.title = ax.set_title("")

    def draw(self, k: int) -> None:
        run, t = self.run, float(self.run.times[k])
        self.image.set_data(run.field(self.field, k, self.plane).T)
        for name in run.solids:
            got = run.solid_at(name, t)
            if got is None:
                self.lines[name].set_segments([])
                continue
            pts, _, cells = got
            if self.plane is None:
                e = _edges(cells, outline=not self.mesh)
                self.lines[name].set_segments(pts[e])
            else:
                polys, outline = cut(pts, cells, *self.plane)
                self.cuts[name].set_verts(polys)
                self.lines[name].set_segments(list(outline))
        where = "" if self.plane is None else f", {'xyz'[self.plane[0]]} = {self.plane[1]:.4g}"
        tu = run.units.get("time")
        self.title.set_text(f"{_title(run)}{FIELDS[self.field]}{where}, t = {t:.4g}{' ' + tu if tu else ''}")


def _title(run: RunFiles) -> str:
    name = os.path.basename(os.path.normpath(run.out))
    return f"{name}: " if name else ""


def _field_size(run: RunFiles, plane) -> tuple[float, float]:
    axes = run.axes if plane is None else [run.axes[a] for a in range(3) if a != plane[0]]
    lx, ly = float(axes[0][-1] - axes[0][0]), float(axes[1][-1] - axes[1][0])
    width = 8.0
    return width, float(np.clip(width * ly / lx * 0.85 + 1.2, 2.5, 9.0))


def _surface_picture(run: RunFiles, k: int, path: str) -> str | None:
    """The 3D solid's surface coloured by the displacement's magnitude at frame ``k``."""
    from matplotlib import colormaps  # noqa: PLC0415
    from matplotlib.cm import ScalarMappable  # noqa: PLC0415
    from matplotlib.colors import Normalize  # noqa: PLC0415
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection  # noqa: PLC0415

    t = float(run.times[k])
    found = [(n, run.solid_at(n, t)) for n in run.solids]
    bodies = [(n, g) for n, g in found if g is not None]
    if not bodies:
        return None
    fig = _figure(8.0, 7.0)
    ax = fig.add_subplot(projection="3d")
    mags = [np.linalg.norm(d, axis=1) for _, (_, d, _) in bodies]
    norm = Normalize(0.0, max(float(m.max()) for m in mags) or 1.0)
    cmap = colormaps["viridis"]
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for (_, (pts, _, cells)), mag in zip(bodies, mags):
        faces = _surface(pts, cells)
        coll = Poly3DCollection(pts[faces], facecolors=cmap(norm(mag[faces].mean(axis=1))), edgecolors="none")
        ax.add_collection3d(coll)
        lo, hi = np.minimum(lo, pts.min(axis=0)), np.maximum(hi, pts.max(axis=0))
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_zlim(lo[2], hi[2])
    ax.set_box_aspect(np.maximum(hi - lo, 1e-12 * float((hi - lo).max())))
    length = run.units.get("length") or ""
    for setter, a in ((ax.set_xlabel, "x"), (ax.set_ylabel, "y"), (ax.set_zlabel, "z")):
        setter(_label(a, length))
    sm = ScalarMappable(norm=norm, cmap=cmap)
    fig.colorbar(sm, ax=ax, shrink=0.7).set_label(_label("displacement", length))
    tu = run.units.get("time")
    ax.set_title(f"{_title(run)}solid surface, t = {t:.4g}{' ' + tu if tu else ''}")
    fig.savefig(path, dpi=120, format="png")
    return path


def _solid_only_picture(run: RunFiles, k: int, path: str, mesh: bool) -> str:
    """A 2D run without a fluid series: the bodies' deformed meshes coloured by displacement."""
    from matplotlib.collections import LineCollection, PolyCollection  # noqa: PLC0415
    from matplotlib.colors import Normalize  # noqa: PLC0415

    t = float(run.times[k])
    fig = _figure(8.0, 6.0)
    ax = fig.subplots()
    bodies = [(n, run.solid_at(n, t)) for n in run.solids]
    vmax = max(float(np.linalg.norm(g[1], axis=1).max()) for _, g in bodies if g is not None) or 1.0
    for _, got in bodies:
        if got is None:
            continue
        pts, d, (kind, c) = got
        nv = 4 if kind.startswith("quad") else 3
        mag = np.linalg.norm(d, axis=1)[np.asarray(c)[:, :nv]].mean(axis=1)
        pc = PolyCollection(pts[np.asarray(c)[:, :nv]], array=mag, cmap="viridis", norm=Normalize(0.0, vmax), edgecolors="none")
        ax.add_collection(pc)
        ax.add_collection(LineCollection(pts[_edges((kind, c), outline=not mesh)], colors="k", linewidths=0.8))
    ax.autoscale_view()
    ax.set_aspect("equal")
    length = run.units.get("length") or ""
    fig.colorbar(pc, ax=ax).set_label(_label("displacement", length))
    tu = run.units.get("time")
    ax.set_title(f"{_title(run)}solid, t = {t:.4g}{' ' + tu if tu else ''}")
    fig.savefig(path, dpi=120, format="png")
    return path


def _stamp(t: float) -> str:
    return f"t{t:.6g}".replace("+", "")


def pictures(
    out: str,
    field: str | None = None,
    times: Sequence[float] | None = None,
    frames: Sequence[int] | None = None,
    slice: str | None = None,  # noqa: A002 - the option's name
    mesh: bool = False,
    animate: bool = False,
    fmt: str = "gif",
    fps: int = 8,
    dest: str | None = None,
) -> list[str]:
    """The pictures of the run in ``out`` (module notes); written to ``dest`` (default ``out``),
    named ``FIELD_tTIME.png`` (``FIELD_AXISVALUE_tTIME.png`` for a slice, and
    ``solid_surface_tTIME.png`` in 3D), or ``FIELD.gif`` / ``FIELD.mp4``. Returns their paths."""
    run = RunFiles(out)
    dest = out if dest is None else dest
    os.makedirs(dest, exist_ok=True)
    if fmt not in ("gif", "mp4"):
        raise PictureError(f"unknown animation format {fmt!r}: gif or mp4")
    if isinstance(fps, bool) or not isinstance(fps, int) or fps < 1:
        raise PictureError(f"fps must be a whole number >= 1, got {fps!r}")
    if run.fluid is None:
        if field is not None or slice is not None:
            raise PictureError(f"{out}: no fluid series (a solid-only run): no field or slice to draw")
        if animate:
            raise PictureError(f"{out}: no fluid series (a solid-only run): nothing to animate")
        ks = run.frame_indices(times, frames)
        drawn = []
        for k in ks:
            t = float(run.times[k])
            p = os.path.join(dest, f"solid_{_stamp(t)}.png")
            drawn.append(_surface_picture(run, k, p) if run.dim == 3 else _solid_only_picture(run, k, p, mesh))
        return [p for p in drawn if p is not None]
    field = _field_name(field, run.dim)
    plane = parse_slice(slice, run)
    where = "" if plane is None else f"_{'xyz'[plane[0]]}{plane[1]:g}"
    if animate:
        return [_animation(run, field, plane, mesh, os.path.join(dest, f"{field}{where}.{fmt}"), fmt, fps)]
    ks = run.frame_indices(times, frames)
    loop = _pv_loop(run, dest)  # once the request is checked
    paths = [loop] if loop else []
    for k in ks:
        fig, _ = field_figure(run, field, k, plane, mesh)
        t = float(run.times[k])
        path = os.path.join(dest, f"{field}{where}_{_stamp(t)}.png")
        fig.savefig(path, dpi=120, format="png")
        paths.append(path)
        if run.dim == 3 and run.solids:
            s = _surface_picture(run, k, os.path.join(dest, f"solid_surface_{_stamp(t)}.png"))
            if s:
                paths.append(s)
    return paths


def _pv_loop(run: RunFiles, dest: str) -> str | None:
    """``pv_loop.png`` in ``dest`` when the run's probes have a cavity volume and a pressure."""
    from afsi.output import plot_pv_loop  # noqa: PLC0415

    if not os.path.exists(run.probes_csv):
        return None
    period = next((p.get("period") for p in (run.scene.get("probes") or {}).values() if isinstance(p, dict) and "cavity" in p), None)
    try:
        return plot_pv_loop(run.probes_csv, os.path.join(dest, "pv_loop.png"), period, _title(run).rstrip(": ") or None)
    except ValueError:
        return None


def field_figure(run: RunFiles, field: str, k: int, plane: tuple[int, float] | None = None, mesh: bool = False):
    """The figure of ``field`` at frame ``k`` of ``run`` (on ``plane`` in 3D) with the bodies on
    top, and its :class:`_FieldPicture` (its axes map the box's coordinates to the picture's)."""
    fig = _figure(*_field_size(run, plane))
    pic = _FieldPicture(fig.subplots(), run, field, plane, _limits(field, [run.field(field, k, plane)]), mesh)
    pic.draw(k)
    return fig, pic


def _probe_columns(run: RunFiles) -> tuple[list[str], FloatArray] | None:
    """The probe curves to draw beside an animation: the point probes' displacements, else the
    force coefficients (at most four columns), from ``probes.csv``."""
    from afsi.output import read_probes  # noqa: PLC0415

    if not os.path.exists(run.probes_csv):
        return None
    try:
        columns, data = read_probes(run.probes_csv)
    except ValueError:
        return None
    if data.shape[0] < 2 or not columns:
        return None
    points = [c for c in columns if re.search(r"_d[xyz]$", c)]
    coefficients = [c for c in columns if c.endswith("_coefficient")]
    chosen = (points or coefficients or columns)[:4]
    return chosen, data[:, [0] + [1 + columns.index(c) for c in chosen]]


def _animation(run: RunFiles, field: str, plane, mesh: bool, path: str, fmt: str, fps: int) -> str:
    from matplotlib.animation import FFMpegWriter, PillowWriter  # noqa: PLC0415

    if fmt == "mp4":
        try:
            import imageio_ffmpeg  # noqa: PLC0415
        except ImportError:
            raise PictureError("an MP4 needs ffmpeg: pip install imageio-ffmpeg (or use the GIF)") from None
        import matplotlib  # noqa: PLC0415

        matplotlib.rcParams["animation.ffmpeg_path"] = imageio_ffmpeg.get_ffmpeg_exe()
        writer: Any = FFMpegWriter(fps=fps)
    else:
        writer = PillowWriter(fps=fps)
    n = len(run.times)
    limits = _limits(field, [run.field(field, k, plane) for k in range(n)])
    probes = _probe_columns(run)
    w, h = _field_size(run, plane)
    if probes is None:
        fig = _figure(w, h)
        field_ax, probe_axes = fig.subplots(), []
    else:
        cols, data = probes
        fig = _figure(w + 4.5, max(h, 1.6 * len(cols) + 1.0))
        grid = fig.add_gridspec(len(cols), 2, width_ratios=[w, 4.5])
        field_ax = fig.add_subplot(grid[:, 0])
        probe_axes = [fig.add_subplot(grid[i, 1]) for i in range(len(cols))]
        live = []
        for i, (ax, c) in enumerate(zip(probe_axes, cols)):
            y = data[:, i + 1]
            ax.plot(data[:, 0], y, color="0.8", lw=1.0)
            (line,) = ax.plot([], [], color="k", lw=1.5)
            (dot,) = ax.plot([], [], "o", color="C3", ms=4)
            ax.set_ylabel(c, fontsize="small")
            ax.grid(True, alpha=0.3)
            live.append((line, dot, y))
        probe_axes[-1].set_xlabel(_label("time", run.units.get("time") or ""))
    pic = _FieldPicture(field_ax, run, field, plane, limits, mesh)
    with writer.saving(fig, path, dpi=100):
        for k in range(n):
            pic.draw(k)
            if probe_axes:
                t = float(run.times[k])
                upto = data[:, 0] <= t + 1e-12 * max(1.0, abs(t))
                for line, dot, y in live:
                    line.set_data(data[upto, 0], y[upto])
                    dot.set_data(data[upto, 0][-1:], y[upto][-1:])
            writer.grab_frame()
    return path


def scene_pictures(scene: Mapping[str, Any], warnings: list[str] | None = None) -> dict[str, Any] | None:
    """The options of :func:`pictures` from ``scene``'s ``output.pictures`` (``true`` for the
    defaults, or a table of :data:`PICTURE_KEYS`), checked before the run; None without them. A
    time past ``time.end`` (a scene's picture time in a run shortened by ``--set time.end``) is
    drawn at the last frame, with a line in ``warnings``."""
    spec = (scene.get("output") or {}).get("pictures")
    key = "output.pictures"
    if spec is None or spec is False:
        return None
    if spec is True:
        return {}
    if not isinstance(spec, Mapping):
        raise PictureError(f"{key} must be true or a table ({', '.join(PICTURE_KEYS)}), got {spec!r}")
    extra = sorted(set(spec) - set(PICTURE_KEYS))
    if extra:
        raise PictureError(f"{key}: unknown key(s) {', '.join(extra)} ({', '.join(PICTURE_KEYS)})")
    opts = dict(spec)
    fluid = scene.get("fluid")
    dim = len(fluid["lower"]) if fluid else None
    if "field" in opts and dim is not None:
        try:
            _field_name(opts["field"], dim)
        except PictureError as e:
            raise PictureError(f"{key}.field: {e}") from None
    end = float(scene.get("time", {}).get("end", 0.0))
    if "times" in opts and not isinstance(opts["times"], list):
        raise PictureError(f"{key}.times must be a list of times, got {opts['times']!r}")
    for t in opts.get("times") or []:
        if isinstance(t, bool) or not isinstance(t, (int, float)) or t < 0.0:
            raise PictureError(f"{key}.times: {t!r} is not a time of the run (0 to time.end = {end:g})")
    if past := [t for t in opts.get("times") or [] if t > end]:
        if warnings is not None:
            warnings.append(f"{key}.times: {', '.join(f'{t:g}' for t in past)} past time.end = {end:g}: the last frame is drawn instead")
        opts["times"] = list(dict.fromkeys(min(t, end) for t in opts["times"]))
    if "frames" in opts and not (isinstance(opts["frames"], list) and all(isinstance(k, int) and not isinstance(k, bool) for k in opts["frames"])):
        raise PictureError(f"{key}.frames must be a list of frame indices, got {opts['frames']!r}")
    for flag in ("mesh", "animate"):
        if flag in opts and not isinstance(opts[flag], bool):
            raise PictureError(f"{key}.{flag} must be true or false, got {opts[flag]!r}")
    if "slice" in opts:
        if dim != 3 or not fluid:
            raise PictureError(f"{key}.slice: a slice is for 3D scenes")
        m = re.fullmatch(r"\s*([xyz])\s*=\s*(\S+)\s*", str(opts["slice"]))
        lo, hi = fluid["lower"], fluid["upper"]
        try:
            if m is None:
                raise ValueError("no axis = value")
            a, v = "xyz".index(m.group(1)), float(m.group(2))
        except ValueError:
            raise PictureError(f'{key}.slice: give an axis and a value, e.g. "z=0.2", got {opts["slice"]!r}') from None
        if not lo[a] <= v <= hi[a]:
            raise PictureError(f"{key}.slice {opts['slice']}: outside the box ({m.group(1)} from {lo[a]:g} to {hi[a]:g})")
    if "format" in opts:
        opts["fmt"] = opts.pop("format")
        if opts["fmt"] not in ("gif", "mp4"):
            raise PictureError(f'{key}.format must be "gif" or "mp4", got {opts["fmt"]!r}')
    if "fps" in opts and (isinstance(opts["fps"], bool) or not isinstance(opts["fps"], int) or opts["fps"] < 1):
        raise PictureError(f"{key}.fps must be a whole number >= 1, got {opts['fps']!r}")
    return opts
