"""afsi plot and output.pictures: pictures of a run read from its own outputs."""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image

from afsi import pictures
from afsi.backends.skfem import BoxFluidSpaces
from afsi.cli import main
from afsi.errors import SceneError
from afsi.output import FluidWriter
from afsi.pictures import PictureError, RunFiles
from afsi.run import Run

DISC = {"fluid.cells": [16, 16], "solid.mesh.refinements": 2, "time.end": 0.01, "output.frames": 2, "output.probe_every": 1}


@pytest.fixture(scope="module")
def disc_run(tmp_path_factory):
    """ellipse_relaxation on a coarse lattice: a stretched disc in a closed box (2 frames)."""
    out = tmp_path_factory.mktemp("disc") / "run"
    Run.start("ellipse_relaxation", {**DISC, "probes": {"centre": {"point": [0.5, 0.5]}}}, out=str(out), stream=None).execute(progress=False)
    return str(out)


def _rendered(fig):
    fig.set_dpi(120)
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[:, :, :3].astype(int)


def _pixel(fig, ax, xy):
    """The picture's pixel (row, column) of the box coordinates ``xy``."""
    x, y = ax.transData.transform(np.atleast_2d(xy)).T
    h = fig.canvas.get_width_height()[1]
    return np.round(h - y).astype(int), np.round(x).astype(int)


def test_a_picture_of_a_2d_run_shows_the_field_and_the_solid_s_outline(disc_run):
    paths = pictures.pictures(disc_run)
    assert [p.rsplit("/", 1)[1] for p in paths] == ["speed_t0.01.png"]  # the last frame by default
    with Image.open(paths[0]) as im:
        assert im.size == (960, 960)  # 8 x 8 inches at 120 dpi (a square box)
    run = RunFiles(disc_run)
    fig, pic = pictures.field_figure(run, "speed", len(run.times) - 1)
    img = _rendered(fig)
    # the field varies over the box: many colours inside the axes
    r, c = _pixel(fig, pic.ax, [[0.05, 0.05], [0.95, 0.95]])
    inside = img[r[1] : r[0], c[0] : c[1]].reshape(-1, 3)
    assert len(np.unique(inside, axis=0)) > 50
    # the deformed outline is drawn in black where the solid's boundary is
    pts, _, cells = run.solid_at("solid", float(run.times[-1]))
    boundary = np.unique(pictures._edges(cells, outline=True))
    r, c = _pixel(fig, pic.ax, pts[boundary])
    dark = [(img[i - 1 : i + 2, j - 1 : j + 2].max(axis=2) < 60).any() for i, j in zip(r, c)]
    assert all(dark)
    # and not inside it (the outline only; the field shows through)
    r, c = _pixel(fig, pic.ax, [[0.5, 0.5]])
    assert img[r[0], c[0]].max() >= 60


def test_the_fields_and_their_units(disc_run, tmp_path):
    run = RunFiles(disc_run)
    assert run.units == {}  # ellipse_relaxation names no units
    for field in ("u", "v", "pressure", "vorticity"):
        (path,) = pictures.pictures(disc_run, field=field, frames=[-1], dest=str(tmp_path))
        assert path.endswith(f"{field}_t0.01.png")
    k = len(run.times) - 1
    data = run.fluid.read(k)
    vel = data["velocity"].reshape(*run.shape, 3)
    assert np.array_equal(run.field("u", k), vel[..., 0])
    assert np.allclose(run.field("speed", k), np.hypot(vel[..., 0], vel[..., 1]))
    run.units = {"length": "cm", "time": "s", "mass": "g"}
    assert pictures._unit(run, "speed") == "cm/s" and pictures._unit(run, "pressure") == "g/(cm s^2)"
    assert pictures._unit(run, "vorticity") == "1/s"
    run.units["pressure"] = "kPa"
    assert pictures._unit(run, "pressure") == "kPa"


def _box_run(tmp_path, frames=2, close=True):
    """A 3D fluid series of the analytic field u = (1 + t) (x + 2 y + 3 z), p = x y z."""
    spaces = BoxFluidSpaces((0.0, 0.0, 0.0), (1.0, 2.0, 1.0), (4, 4, 4), 2)
    X = spaces.velocity_grid.node_coordinates().T
    P = spaces.pressure_grid.node_coordinates().T
    w = FluidWriter(tmp_path / "fluid.xdmf", spaces, flush_interval=0.0)
    for k in range(frames):
        u = np.zeros((3, X.shape[1]))
        u[0] = (1.0 + k) * (X[0] + 2 * X[1] + 3 * X[2])
        w.write(float(k), u, P[0] * P[1] * P[2])
    if close:
        w.close()
    return w


def test_a_3d_slice_through_a_known_field_shows_it(tmp_path):
    _box_run(tmp_path)
    run = RunFiles(str(tmp_path))
    assert run.shape == (9, 9, 9)
    plane = pictures.parse_slice("z=0.3", run)
    assert plane == (2, 0.3)
    x, y = np.meshgrid(run.axes[0], run.axes[1], indexing="ij")
    # linear between the lattice planes beside z = 0.3: exact for this linear field
    assert np.allclose(run.field("u", 1, plane), 2.0 * (x + 2 * y + 0.9), rtol=0, atol=1e-12)
    assert np.allclose(run.field("pressure", 1, plane), x * y * 0.3, rtol=0, atol=1e-12)
    # the vorticity normal to the plane: -du/dy = -4
    assert np.allclose(run.field("vorticity", 1, plane), -4.0, atol=1e-12)
    fig, pic = pictures.field_figure(run, "u", 1, plane)
    img = _rendered(fig)
    cmap, norm = pic.image.get_cmap(), pic.image.norm
    for xy in ([0.1, 0.2], [0.5, 1.0], [0.9, 1.8], [0.3, 1.5]):
        i, j = (a[0] for a in _pixel(fig, pic.ax, [xy]))
        # the colour of the nearest lattice point's value (each value fills its point's cell)
        xi, yi = (np.abs(run.axes[0] - xy[0]).argmin(), np.abs(run.axes[1] - xy[1]).argmin())
        want = np.array(cmap(norm(2.0 * (run.axes[0][xi] + 2 * run.axes[1][yi] + 0.9)))[:3]) * 255
        assert np.abs(img[i, j] - want).max() <= 3, (xy, img[i, j], want)
    (path,) = pictures.pictures(str(tmp_path), field="u", slice="z=0.3")
    assert path.endswith("u_z0.3_t1.png")
    # the default plane: the middle one normal to the box's shortest side (x and z tie: x)
    assert pictures.parse_slice(None, run) == (0, 0.5)


def test_a_3d_run_s_solid_is_cut_by_the_slice_and_its_surface_drawn(tmp_path):
    out = tmp_path / "v"
    over = {"fluid.cells": [8, 8, 8], "solid.mesh.h": 0.6, "time.end": 2e-4, "output.frames": 1}
    Run.start("ventricle3d", over, out=str(out), stream=None).execute(progress=False)
    paths = pictures.pictures(str(out), slice="x=0")
    assert [p.rsplit("/", 1)[1] for p in paths] == ["speed_x0_t0.0002.png", "solid_surface_t0.0002.png"]
    run = RunFiles(str(out))
    pts, _, cells = run.solid_at("solid", float(run.times[-1]))
    polys, outline = pictures.cut(pts, cells, 0, 0.0)
    assert polys and outline.shape[1:] == (2, 2)

    # the cut's area is the wall's section by the plane x = 0: between the outer ellipse (semi-axes
    # 1.0 across, 2.0 along) and the inner one (0.7, 1.7), below the base z = 0.5
    def below(a, b, zb):
        s = zb / b
        return a * b * (np.pi / 2 + np.arcsin(s) + s * np.sqrt(1 - s * s))

    area = sum(0.5 * abs(np.dot(p[:, 0], np.roll(p[:, 1], 1)) - np.dot(p[:, 1], np.roll(p[:, 0], 1))) for p in polys)
    assert area == pytest.approx(below(1.0, 2.0, 0.5) - below(0.7, 1.7, 0.5), rel=0.05)
    # its outline closes: every end point is shared by two segments
    ends = np.round(outline.reshape(-1, 2), 9)
    _, counts = np.unique(ends, axis=0, return_counts=True)
    assert np.all(counts == 2)
    with Image.open(paths[1]) as im:
        a = np.asarray(im.convert("RGB")).astype(int)
        assert a.std() > 10  # not blank


def test_all_frames_as_an_animation_with_the_probe_curves(disc_run, tmp_path):
    (gif,) = pictures.pictures(disc_run, animate=True, dest=str(tmp_path))
    assert gif.endswith("speed.gif")
    run = RunFiles(disc_run)
    with Image.open(gif) as im:
        assert im.n_frames == len(run.times) == 3
        frames = []
        for k in range(im.n_frames):
            im.seek(k)
            frames.append(np.asarray(im.convert("RGB")).astype(int))
        # with the probe curves beside the field: wider than the field's 8 inches at 100 dpi
        assert im.size[0] > 800
    assert np.abs(frames[0] - frames[-1]).max() > 0  # the frames differ
    pytest.importorskip("imageio_ffmpeg")
    (mp4,) = pictures.pictures(disc_run, animate=True, fmt="mp4", dest=str(tmp_path))
    assert mp4.endswith("speed.mp4")
    with open(mp4, "rb") as fh:
        assert fh.read(12)[4:8] == b"ftyp"  # an MP4 container


def test_a_run_still_writing_its_files_is_drawn_up_to_its_last_flush(tmp_path):
    w = _box_run(tmp_path, frames=1, close=False)  # the .h5 still open for writing
    assert len(RunFiles(str(tmp_path)).times) == 1
    spaces_u = np.zeros((3, w.n_velocity))
    w.write(5.0, spaces_u, np.zeros(w.n_pressure))
    run = RunFiles(str(tmp_path))
    assert list(run.times) == [0.0, 5.0]
    assert pictures.pictures(str(tmp_path), field="speed", slice="y=1")
    w.close()


def test_a_resumed_run_s_series_are_read_as_one(tmp_path):
    out = tmp_path / "r"
    base = ["--set", "fluid.cells=[16,16]", "--set", "solid.mesh.refinements=2", "--set", "output.frames=2"]
    assert main(["run", "ellipse_relaxation", *base, "--set", "time.end=0.004", "--out", str(out)]) == 0
    assert main(["run", "--resume", str(out), "--set", "time.end=0.008"]) == 0
    run = RunFiles(str(out))
    # frames every 2 steps of the first run, every 4 of the resumed one (2 frames over its 8)
    assert np.allclose(run.times, [0.0, 0.002, 0.004, 0.008])
    assert [w[0].rsplit("/", 1)[1] for w in run.fluid.where] == ["fluid.xdmf"] * 3 + ["fluid_from_4.xdmf"]
    assert set(run.solids) == {"solid"} and len(run.solids["solid"].times) == 4


def test_output_pictures_are_drawn_at_the_end_of_a_run(tmp_path):
    out = tmp_path / "p"
    run = Run.start("ellipse_relaxation", {**DISC, "output.pictures": {"times": [0.005], "field": "vorticity"}}, out=str(out), stream=None)
    run.execute(progress=False)
    assert [p.rsplit("/", 1)[1] for p in run.picture_files] == ["vorticity_t0.005.png"]
    assert (out / "vorticity_t0.005.png").exists()


def test_a_picture_time_past_a_shortened_run_s_end_draws_the_last_frame(tmp_path):
    out, said = tmp_path / "p", io.StringIO()
    run = Run.start("ellipse_relaxation", {**DISC, "output.pictures": {"times": [0.005, 2.3]}}, out=str(out), stream=said)
    assert said.getvalue() == "afsi: warning: output.pictures.times: 2.3 past time.end = 0.01: the last frame is drawn instead\n"
    run.execute(progress=False)
    assert [p.rsplit("/", 1)[1] for p in run.picture_files] == ["speed_t0.005.png", "speed_t0.01.png"]


def test_the_valve_scene_draws_its_open_valve(tmp_path):
    # what make demo leaves beside probes.png (on a coarser lattice, to t = 0.4 here)
    over = {"fluid.cells": [32, 8], "time.dt": 2e-4, "time.end": 0.4, "output.frames": 4, "output.pictures": {"times": [0.3]}}
    run = Run.start("valve2d", over, out=str(tmp_path / "v"), stream=None)
    run.execute(progress=False)
    assert (tmp_path / "v" / "speed_t0.3.png").exists()
    assert RunFiles(str(tmp_path / "v")).units == {"length": "cm", "time": "s", "mass": "g"}


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--field", "speeed"], "unknown field 'speeed'; did you mean 'speed'?"),
        (["--field", "w"], "unknown field 'w'"),  # a 2D run has no w
        (["--time", "5"], "time 5.0 is outside the run's frames (t = 0 to 0.01, 3 frames)"),
        (["--frame", "7"], "frame 7 is not one of the run's 3 frames"),
        (["--slice", "z=0.2"], "a slice is for 3D runs; this run is 2D"),
    ],
)
def test_bad_plot_input_is_one_error_line(disc_run, capsys, args, message):
    assert main(["plot", disc_run, *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("afsi: error:") and message in err[0], err


def test_a_folder_without_outputs_and_a_slice_outside_the_box_are_errors(tmp_path, capsys):
    assert main(["plot", str(tmp_path)]) == 2
    assert "no outputs to draw" in capsys.readouterr().err
    assert main(["plot", str(tmp_path / "missing")]) == 2
    assert "no such folder" in capsys.readouterr().err
    _box_run(tmp_path)
    for text, message in (("z=1.5", "outside the box (z from 0 to 1)"), ("q=1", "give an axis and a value"), ("z=", "give an axis and a value")):
        with pytest.raises(PictureError, match=message.replace("(", r"\(").replace(")", r"\)")):
            pictures.pictures(str(tmp_path), slice=text)


def test_bad_output_pictures_are_refused_before_the_run(tmp_path):
    for spec, message in (
        ({"colour": 1}, r"output\.pictures: unknown key\(s\) colour"),
        ({"times": [-1.0]}, r"output\.pictures\.times: -1\.0 is not a time of the run"),
        ({"times": 0.01}, r"output\.pictures\.times must be a list"),
        ({"field": "vort"}, r"output\.pictures\.field: unknown field 'vort'"),
        ({"slice": "z=0.1"}, r"output\.pictures\.slice: a slice is for 3D scenes"),
        ({"format": "avi"}, r"output\.pictures\.format must be"),
        ("yes", r"output\.pictures must be true, false or a table"),
    ):
        with pytest.raises(SceneError, match=message):
            Run.start("ellipse_relaxation", {**DISC, "output.pictures": spec}, out=str(tmp_path / "x"), stream=None)
        assert not (tmp_path / "x").exists()
