"""Bad input gets one clear error line and exit code 2 from the ``afsi`` command.

Every case runs the command (``afsi.cli.main``; a subprocess where it matters that nothing else
reaches stderr) on a tiny scene, with ``--plan`` where nothing needs to run, and checks that stderr
is exactly one line ``afsi: error: ...`` naming the key, file or element.
"""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from afsi import scene
from afsi.cli import main

CAVITY = ["lid_driven_cavity", "--plan", "--set", "fluid.cells=[4,4]"]
DISC = ["ellipse_relaxation", "--plan", "--set", "fluid.cells=[4,4]", "--set", "solid.mesh.refinements=1"]
BEAM = ["land_beam", "--plan", "--set", "solid.mesh.cells=[2,1,1]"]
VALVE = ["valve2d", "--plan", "--set", "fluid.cells=[16,4]"]


def error_line(capsys, args) -> str:
    """The one stderr line of a refused ``afsi`` command (exit code 2, nothing on stdout)."""
    rc = main(list(args))
    captured = capsys.readouterr()
    assert rc == 2, captured
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("afsi: error: "), captured.err
    assert captured.out == ""
    return lines[0]


def sets(*pairs: str) -> list:
    return [a for p in pairs for a in ("--set", p)]


# ------------------------------------------------------------------------------ scene files


def test_malformed_toml_names_the_file_line_and_what_is_wrong(tmp_path, capsys):
    path = tmp_path / "broken.toml"
    path.write_text('effects = ["fluid"]\n[fluid]\ncells = = 4\n')
    line = error_line(capsys, ["run", str(path), "--plan"])
    assert "broken.toml" in line and "line 3" in line and "Invalid value" in line


def test_unreadable_scene_file(tmp_path, capsys):
    (tmp_path / "a_folder.toml").mkdir()
    line = error_line(capsys, ["run", str(tmp_path / "a_folder.toml"), "--plan"])
    assert "cannot read scene file" in line and "a_folder.toml" in line


def test_misspelled_key_in_a_file_names_its_line_and_the_nearest_key(tmp_path, capsys):
    path = tmp_path / "cavity.toml"
    path.write_text("[fluid]\nlower = [0.0, 0.0]\nupper = [1.0, 1.0]\ncells = [4, 4]\nviscosty = 0.1\n")
    line = error_line(capsys, ["run", str(path), "--plan"])
    assert line == (f"afsi: error: {path}, line 5: unknown scene key 'fluid.viscosty'; did you mean 'fluid.viscosity'?")


def test_misspelled_scene_name_and_section(capsys):
    assert "did you mean 'lid_driven_cavity'" in error_line(capsys, ["run", "lid_driven_cavty", "--plan"])
    assert "unknown scene key 'tim.dt'; did you mean 'time.dt'?" in error_line(capsys, ["run", *CAVITY, *sets("tim.dt=0.1")])


# ------------------------------------------------------------------------- types and units


@pytest.mark.parametrize(
    "base, pair, expected",
    [
        (CAVITY, 'time.dt="1e-4 s"', ["time.dt must be a finite number > 0", "'1e-4 s'", "plain numbers in the scene's unit system"]),
        (CAVITY, 'fluid.viscosity="0.01 Pa s"', ["fluid.viscosity must be", "plain numbers"]),
        (CAVITY, "time.dt=true", ["time.dt must be a finite number > 0", "true (a boolean, not a number)"]),
        (CAVITY, 'fluid.density="heavy"', ["fluid.density must be a finite number > 0", "'heavy'"]),
        (CAVITY, "fluid.order=3", ["fluid.order must be the velocity order 1 or 2", "got 3"]),
        (CAVITY, "fluid.cells=[4.5,4]", ["fluid.cells must be 2 or 3 positive integers", "[4.5, 4]"]),
        (CAVITY, "fluid.scheme=7", ["fluid.scheme must be the name of a projection scheme", "got 7"]),
        (CAVITY, "fluid.solver=[1]", ["fluid.solver must be the name of a linear solver"]),
        (CAVITY, 'fluid.kernels="fast"', ['fluid.kernels must be "lattice" or "assembled"', "'fast'"]),
        (CAVITY, 'fluid.kernels="assembled"', ["the skfem back end has the lattice kernels only"]),
        (CAVITY, "description=3", ["description must be a string, got 3"]),
        (CAVITY, 'effects="fluid"', ["effects must be a list of names"]),
        (CAVITY, "output.frames=1.5", ["output.frames must be a whole number >= 0, got 1.5"]),
        (CAVITY, "output.checkpoint_every=-1", ["output.checkpoint_every must be a whole number >= 0"]),
        (CAVITY, "fluid.boundary=3", ["'fluid.boundary' must be a table, got 3"]),
        (CAVITY, 'probes.p.velocity="middle"', ["probes.p.velocity: give 2 coordinates, got 'middle'"]),
        (DISC, "coupling.kernel=4", ["coupling.kernel must be the name of a delta kernel", "got 4"]),
        (DISC, 'coupling.kernel="ib5"', ["coupling: unknown kernel 'ib5'; valid:"]),
        (DISC, "solid.intorder=0", ["solid.intorder must be a positive integer"]),
        (DISC, "solid.material.mu=true", ["solid.material: parameter 'mu' (solid.material.mu) must be a finite number", "a boolean"]),
        (DISC, 'solid.material.mu="1 Pa"', ["solid.material: parameter 'mu'", "plain numbers in the scene's unit system"]),
        (DISC, "solid.material.muu=1", ["unknown parameter 'muu'", "mu, lmbda"]),
        (BEAM, 'solid.pressure.z-="4 kPa"', ["solid.pressure.z- must be a finite number or an expression in t", "plain numbers"]),
        (BEAM, 'solid.clamped="x-"', ["solid.clamped must be a list of boundary part names"]),
    ],
)
def test_wrong_types_and_units_name_the_key_and_what_is_expected(capsys, base, pair, expected):
    line = error_line(capsys, ["run", *base, *sets(pair)])
    for text in expected:
        assert text in line, line


def test_every_scene_value_key_has_a_kind():
    def values(schema, prefix=""):
        for k, v in schema.items():
            if isinstance(v, dict):
                yield from values(v, f"{prefix}{k}.")
            elif v is None:
                yield f"{prefix}{k}"

    assert sorted(values(scene.SCHEMA)) == sorted(scene.VALUE_KINDS)


# ------------------------------------------------------------------------------ non-finite


@pytest.mark.parametrize(
    "base, pair, key",
    [
        (CAVITY, "time.dt=nan", "time.dt"),
        (CAVITY, "time.end=inf", "time.end"),
        (CAVITY, "fluid.density=nan", "fluid.density"),
        (CAVITY, "fluid.viscosity=inf", "fluid.viscosity"),
        (CAVITY, "fluid.upper=[1.0,inf]", "fluid.upper"),
        (DISC, "solid.material.mu=nan", "solid.material.mu"),
        (DISC, "solid.material.lmbda=-inf", "solid.material.lmbda"),
        (DISC, "solid.mesh.radius=nan", "solid.mesh.radius"),
        (DISC, "solid.initial.stretch=[1.0,nan]", "solid.initial.stretch"),
        (VALVE, "solid.tethers.lower_tether=nan", "solid.tethers.lower_tether"),
        (VALVE, "probes.tip.point=[nan,0.9]", "probes.tip.point"),
        (BEAM, "solid.pressure.z-=inf", "solid.pressure.z-"),
        (BEAM, "solid.volumetric.kappa=nan", "solid.volumetric.kappa"),
        (BEAM, "solid.fibres.f=[1.0,0.0,nan]", "solid.fibres.f"),
    ],
)
def test_non_finite_values_name_the_key(capsys, base, pair, key):
    line = error_line(capsys, ["run", *base, *sets(pair)])
    assert key in line and ("nan" in line or "inf" in line), line


# ------------------------------------------------------------------------------ dimensions

BOX3D = sets(
    "fluid.cells=[4,4,4]",
    "fluid.lower=[0,0,0]",
    "fluid.upper=[1,1,1]",
    'fluid.boundary={"x-"="noslip","x+"="noslip","y-"="noslip","y+"="noslip","z-"="noslip","z+"="noslip"}',
)


@pytest.mark.parametrize(
    "args, expected",
    [
        ([*CAVITY, *sets("fluid.lower=[0,0,0]")], "fluid.lower must be 2 finite numbers (as many as fluid.cells)"),
        ([*CAVITY, *sets("fluid.cells=[4,4,4]")], "fluid.lower must be 3 finite numbers (as many as fluid.cells)"),
        ([*CAVITY, *sets("fluid.cells=[4]")], "fluid.cells must be 2 or 3 positive integers"),
        ([*CAVITY, *sets("fluid.upper=[1.0,0.0]")], "fluid.upper must exceed fluid.lower on every axis"),
        ([*DISC, *BOX3D], "a 2D solid (disc mesh) cannot be immersed in the 3D fluid box"),
        (
            [*DISC, *sets('solid.mesh={kind="box",lower=[0.4,0.4,0.4],upper=[0.6,0.6,0.6],cells=[1,1,1]}')],
            "a 3D solid (box mesh) cannot be immersed in the 2D fluid box",
        ),
        ([*DISC, *sets("solid.mesh.center=[0.5,0.5,0.5]")], "disc: center must be 2 finite numbers"),
        ([*CAVITY, *sets("probes.p.velocity=[0.5,0.5,0.5]")], "probes.p.velocity: give 2 coordinates"),
        ([*DISC, *sets("probes.p.point=[0.5]")], "probes.p.point: give 2 coordinates"),
        ([*DISC, *sets("solid.initial.stretch=[1.0,1.0,1.0]")], "solid.initial: center and stretch need 2 numbers"),
        ([*BEAM, *sets("solid.fibres.f=[1.0,0.0]")], "solid fibres 'f': expected shape (3,)"),
    ],
)
def test_mismatched_dimensions(capsys, args, expected):
    line = error_line(capsys, ["run", *args])
    assert expected in line, line


# ---------------------------------------------------------------------------------- meshes


@pytest.fixture
def mesh_files(tmp_path):
    import meshio

    p = np.array([[0.4, 0.4, 0.0], [0.6, 0.4, 0.0], [0.6, 0.6, 0.0], [0.4, 0.6, 0.0], [0.5, 0.5, 0.0]])
    meshio.write(tmp_path / "good.vtu", meshio.Mesh(p, [("triangle", np.array([[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]]))]))
    meshio.write(tmp_path / "points_only.vtu", meshio.Mesh(p, [("vertex", np.arange(5)[:, None])]))
    meshio.write(tmp_path / "flat.vtu", meshio.Mesh(p, [("triangle", np.array([[0, 1, 4], [1, 2, 4], [0, 4, 2], [3, 0, 4]]))]))
    (tmp_path / "garbage.msh").write_text("this is not a mesh\n")
    (tmp_path / "half.msh").write_text("$MeshFormat\n4.1 0 8\n$EndMeshFormat\n$Nodes\n1 2 1 2\n")
    (tmp_path / "points.xyz").write_text("0 0 0\n")
    (tmp_path / "folder.vtu").mkdir()
    return tmp_path


def file_mesh(path) -> list:
    return [*DISC, *sets(f'solid.mesh={{kind="file",path="{path}",element="P1"}}')]


@pytest.mark.parametrize(
    "name, expected",
    [
        ("nowhere.msh", "no mesh file"),
        ("points.xyz", "unknown mesh format, extension .xyz"),
        ("garbage.msh", "not a readable ansys or gmsh file"),
        ("half.msh", "corrupt or not a mesh"),
        ("folder.vtu", "is a folder, not a file"),
        ("points_only.vtu", "no cells to build a solid from (found ['vertex'])"),
        ("flat.vtu", "degenerate input: 1 of 4 cell(s) of zero area"),
    ],
)
def test_bad_mesh_files_name_the_file(capsys, mesh_files, name, expected):
    path = mesh_files / name
    line = error_line(capsys, ["run", *file_mesh(path)])
    assert line.startswith("afsi: error: solid.mesh: ") and repr(str(path)) in line and expected in line, line
    if name == "flat.vtu":
        assert "e.g. cell(s) [2]" in line  # which element


def test_a_good_mesh_file_is_read(capsys, mesh_files):
    assert main(["run", *file_mesh(mesh_files / "good.vtu")]) == 0
    assert "file mesh, P1, 5 nodes, 4 elements" in capsys.readouterr().out


def test_degenerate_generated_meshes(capsys):
    line = error_line(capsys, ["run", *DISC, *sets('solid.mesh={kind="rectangle",lower=[0.4,0.4],upper=[0.4,0.6],cells=[1,1]}')])
    assert "solid.mesh: degenerate input: rectangle needs finite lower < upper" in line
    line = error_line(capsys, ["run", *BEAM, *sets("solid.mesh.cells=[0,1,1]")])
    assert "solid.mesh: box needs a positive whole number of cells per axis, got [0, 1, 1]" in line
    assert "disc: radius must be a positive number, got 0" in error_line(capsys, ["run", *DISC, *sets("solid.mesh.radius=0")])


def test_a_solid_outside_the_fluid_box_names_its_first_node_and_the_box(capsys):
    line = error_line(capsys, ["run", *DISC, *sets("solid.mesh.center=[1.5,0.5]", "solid.initial={center=[1.5,0.5],stretch=[1,1]}")])
    assert "solid.mesh (placed by solid.initial): the solid's node 0 at (1.5, 0.5) is outside the fluid box [0, 1] x [0, 1]" in line
    assert "(41 of 41 nodes are)" in line
    line = error_line(capsys, ["run", *DISC, *sets("solid.mesh.center=[0.85,0.5]", "solid.initial.center=[0.85,0.5]")])
    assert "is outside the fluid box" in line and "of 41 nodes are" in line


# ------------------------------------------------------------------------- outputs, resume


def test_a_run_never_overwrites_an_earlier_result(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "summary.json").write_text("the earlier result")
    args = ["run", "lid_driven_cavity", *sets("fluid.cells=[4,4]", "time.end=0.02"), "--out", str(out)]
    line = error_line(capsys, args)
    assert f"output folder {out} exists and is not empty; use --force" in line
    assert os.listdir(out) == ["summary.json"] and (out / "summary.json").read_text() == "the earlier result"
    (tmp_path / "a_file").write_text("keep")
    line = error_line(capsys, [*args[:-1], str(tmp_path / "a_file")])
    assert "is a file, not a folder" in line and (tmp_path / "a_file").read_text() == "keep"
    assert main(args + ["--force"]) == 0
    assert (out / "summary.json").read_text() != "the earlier result"


def test_resume_from_a_corrupt_checkpoint(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "lid_driven_cavity", *sets("fluid.cells=[4,4]", "time.end=0.02"), "--out", str(out)]) == 0
    capsys.readouterr()
    (out / "checkpoint.npz").write_bytes(b"not a zip file")
    line = error_line(capsys, ["run", "--resume", str(out)])
    assert f"--resume {out}: cannot read {out / 'checkpoint.npz'}" in line


# ------------------------------------------------------------- no traceback reaches stderr


@pytest.mark.parametrize("case", ["corrupt mesh", "malformed toml"])
def test_the_command_prints_one_line_and_no_traceback(tmp_path, case):
    if case == "corrupt mesh":
        (tmp_path / "garbage.msh").write_text("this is not a mesh\n")
        args = file_mesh(tmp_path / "garbage.msh")
    else:
        (tmp_path / "broken.toml").write_text("[time]\ndt = 1e-4 s\n")
        args = [str(tmp_path / "broken.toml"), "--plan"]
    proc = subprocess.run([sys.executable, "-m", "afsi.cli", "run", *args], capture_output=True, text=True)
    assert proc.returncode == 2 and proc.stdout == ""
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("afsi: error: ") and "Traceback" not in proc.stderr, proc.stderr
    assert ("garbage.msh" if case == "corrupt mesh" else "broken.toml") in lines[0]


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (DISC + sets("solid.material.mu=-1"), "solid.material: neo_hookean: parameter 'mu' must be > 0, got -1.0"),
        (DISC + sets("solid.material.mu=0"), "parameter 'mu' must be > 0, got 0.0"),
        (BEAM + sets("solid.material.bf=-2"), "solid.material: guccione: parameter 'bf' must be >= 0, got -2.0"),
    ],
)
def test_material_parameters_out_of_their_range(capsys, args, expected):
    assert expected in error_line(capsys, ["run", *args])


def test_a_misspelt_body_name_is_named_with_the_nearest_body(capsys):
    bodies = os.path.join(os.path.dirname(__file__), os.pardir, "examples", "bodies_in_cavity.toml")
    line = error_line(capsys, ["run", bodies, "--plan", *sets("solids.padle.held.kappa=1")])
    assert "solids.padle.held.kappa: unknown body 'padle' (did you mean 'paddle'?); the scene's bodies: post, paddle" in line
