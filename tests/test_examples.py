"""Every example in examples/ runs in its short form, so that none of them rots: each is run as a
user would (a subprocess, or the scene through afsi), and what it prints or draws is checked."""

from __future__ import annotations

import pathlib
import subprocess
import sys

import numpy as np

from afsi import core

ROOT = pathlib.Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"

# each example and the test that runs it (a new example needs its short form here)
SHORT_FORMS = {
    "coupling_demo.py": "test_the_coupling_demo_runs_and_its_kernels_are_adjoint",
    "custom_material.py": "test_materials.py::test_custom_material_example_runs",
    "ventricle_fibres.py": "test_the_ventricle_fibres_picture_is_drawn",
    "bodies_in_cavity.toml": "test_bodies.py::test_the_example_scene_of_bodies_runs",
}


def _run(*args: str) -> str:
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=120, check=True, cwd=ROOT).stdout


def test_every_example_has_a_short_form_in_the_tests():
    here = {p.name for p in EXAMPLES.iterdir() if p.suffix in (".py", ".toml")}
    assert here == set(SHORT_FORMS), f"examples without a short form in the tests: {sorted(here - set(SHORT_FORMS))}"
    tests = pathlib.Path(__file__).parent
    for name, test in SHORT_FORMS.items():
        file, _, function = test.rpartition("::")
        source = (tests / (file or pathlib.Path(__file__).name)).read_text()
        assert f"def {function}(" in source, f"{name}: {test} is not a test"


def test_the_coupling_demo_runs_and_its_kernels_are_adjoint():
    out = _run(str(EXAMPLES / "coupling_demo.py"), "--points", "3000")
    rows = {line.split()[0]: line.split() for line in out.splitlines() if line.split() and line.split()[0] in core.KERNELS}
    assert set(rows) == set(core.KERNELS), out
    for kernel, row in rows.items():
        interpolation, force, adjoint = (float(v) for v in row[-3:])
        assert adjoint < 1e-13, (kernel, adjoint)  # spread and interpolate are adjoint
        assert force < 1e-3 and interpolation < 1e-3, (kernel, row)


def test_the_ventricle_fibres_picture_is_drawn(tmp_path):
    target = tmp_path / "fibres.png"
    out = _run(str(EXAMPLES / "ventricle_fibres.py"), str(target))
    assert out.strip() == str(target)
    assert target.stat().st_size > 10_000
    import matplotlib.image

    image = matplotlib.image.imread(str(target))
    assert image.ndim == 3 and float(np.std(image[..., :3])) > 0.01  # not blank
