"""afsi accuracy: sweep parsing, the grid, a tiny sweep end to end through the CLI, failed runs as
rows, the output folder guard, and the Taylor-Green error falling under refinement at a fitted rate."""

from __future__ import annotations

import csv
import json
import os
from types import SimpleNamespace

import numpy as np
import pytest

from afsi import accuracy
from afsi.cli import main
from afsi.run import Simulation
from afsi.scene import SceneError


def test_sweep_values_parse_like_set_values_split_at_top_level_commas():
    assert accuracy.parse_sweep("fluid.cells=[32,32],[64,64]") == ("fluid.cells", [[32, 32], [64, 64]])
    assert accuracy.parse_sweep("time.dt=1e-3, 5e-4") == ("time.dt", [1e-3, 5e-4])
    assert accuracy.parse_sweep('coupling.kernel=ib4,"bspline3",ib6') == ("coupling.kernel", ["ib4", "bspline3", "ib6"])
    assert accuracy.parse_sweep('fluid.initial=["1, 2", "0"],["0","1"]') == ("fluid.initial", [["1, 2", "0"], ["0", "1"]])
    assert accuracy.parse_sweep("a.b={x = [1, 2]},{x = [3]}") == ("a.b", [{"x": [1, 2]}, {"x": [3]}])
    for bad in ("fluid.cells", "=1,2", "fluid.cells=[1,2", "time.dt=1,,2", "time.dt="):
        with pytest.raises(SceneError):
            accuracy.parse_sweep(bad)
    with pytest.raises(SceneError, match="twice"):
        accuracy.parse_sweeps(["time.dt=1", "time.dt=2"])


def test_grid_is_the_product_with_the_last_key_fastest():
    g = accuracy.grid({"a": [1, 2], "b": ["x", "y", "z"]})
    assert len(g) == 6
    assert g[0] == {"a": 1, "b": "x"} and g[1] == {"a": 1, "b": "y"} and g[-1] == {"a": 2, "b": "z"}


def test_keys_that_go_together_take_their_values_at_once():
    g = accuracy.grid({"a": [1, 2], "b": ["x", "y"], "c": [5, 6]}, together=["a", "c"])
    assert g == [{"a": 1, "b": "x", "c": 5}, {"a": 1, "b": "y", "c": 5}, {"a": 2, "b": "x", "c": 6}, {"a": 2, "b": "y", "c": 6}]
    with pytest.raises(SceneError, match="as many values"):
        accuracy.grid({"a": [1, 2], "c": [5]}, together=["a", "c"])
    with pytest.raises(SceneError, match="does not sweep"):
        accuracy.grid({"a": [1, 2]}, together=["a", "d"])


def test_the_plot_s_series_follow_the_keys_that_go_with_the_lattice():
    # a lattice sweep with its mesh refinement, and one extra refinement on one lattice
    grids = [
        {
            "fluid.cells": [[4, 4], [8, 8]],
            "solid.mesh.refinements": [1, 2],
            "coupling.kernel": ["ib3"],
            "together": ["fluid.cells", "solid.mesh.refinements"],
        },
        {"fluid.cells": [[8, 8]], "solid.mesh.refinements": [3], "coupling.kernel": ["ib3"]},
    ]
    keys = ["fluid.cells", "solid.mesh.refinements", "coupling.kernel"]
    points = [p for g in grids for p in accuracy.grid({k: g[k] for k in keys}, g.get("together", ()))]
    result = {"sweeps": {"fluid.cells": [[4, 4], [8, 8]], "solid.mesh.refinements": [1, 2, 3], "coupling.kernel": ["ib3"]}, "grids": grids}
    result["runs"] = [{"settings": p} for p in points]
    lines = accuracy.series(result)
    assert {k: [r["settings"]["fluid.cells"] for r in v] for k, v in lines.items()} == {
        "kernel=ib3": [[4, 4], [8, 8]],
        "refinements=3, kernel=ib3": [[8, 8]],
    }
    # without the grids (an older result) each refinement is a series of its own
    del result["grids"]
    assert len(accuracy.series(result)) == 3


TINY = ["--set", "time.end=0.04", "--set", "time.dt=0.02"]


def test_tiny_sweep_through_the_cli_writes_csv_json_png(tmp_path, capsys):
    out = tmp_path / "acc"
    rc = main(["accuracy", "taylor_green", "--sweep", "fluid.cells=[4,4],[8,8]", "--sweep", "fluid.scheme=chorin,ipcs", *TINY, "--out", str(out)])
    assert rc == 0
    assert "runs 4/4" in capsys.readouterr().err
    data = json.loads((out / "accuracy.json").read_text())
    assert data["reference"] == "exact" and data["measure"] == "velocity_exact"
    assert [r["settings"] for r in data["runs"]] == accuracy.grid({"fluid.cells": [[4, 4], [8, 8]], "fluid.scheme": ["chorin", "ipcs"]})
    for r in data["runs"]:
        assert r["status"] == "ok" and r["steps"] == 2 and r["error"] > 0
        assert r["wall_time_s"] > 0 and r["setup_time_s"] > 0
    rows = list(csv.DictReader((out / "accuracy.csv").open()))
    assert len(rows) == 4 and rows[0]["fluid.cells"] == "[4, 4]" and rows[1]["fluid.scheme"] == "ipcs"
    assert (out / "accuracy.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the folder is not empty now: refused without --force, accepted with it
    assert main(["accuracy", "taylor_green", "--sweep", "fluid.cells=[4,4]", *TINY, "--out", str(out)]) == 2
    assert "exists and is not empty" in capsys.readouterr().err
    assert main(["accuracy", "taylor_green", "--sweep", "fluid.cells=[4,4]", *TINY, "--out", str(out), "--force"]) == 0
    assert len(json.loads((out / "accuracy.json").read_text())["runs"]) == 1


def test_a_failed_run_is_a_row_not_a_crash(tmp_path):
    # An unknown solver fails at set-up (SceneError): the sweep records it and goes on.
    res = accuracy.run_sweep(
        "taylor_green",
        {"fluid.solver": ["auto", "no-such-solver"]},
        str(tmp_path / "f"),
        overrides={"time.end": 0.02, "time.dt": 0.02, "fluid.cells": [4, 4]},
        stream=None,
    )
    ok, bad = res["runs"]
    assert ok["status"] == "ok" and ok["error"] > 0
    assert bad["status"].startswith("failed: ") and bad["error"] is None
    rows = list(csv.DictReader((tmp_path / "f" / "accuracy.csv").open()))
    assert rows[1]["status"].startswith("failed: ")


def test_unknown_keys_and_missing_accuracy_table_fail_before_any_run(tmp_path):
    with pytest.raises(SceneError, match="unknown scene key"):
        accuracy.run_sweep("taylor_green", {"fluid.cels": [[4, 4]]}, stream=None)
    with pytest.raises(SceneError, match="declares no accuracy table"):
        accuracy.run_sweep("lid_driven_cavity", {"fluid.cells": [[4, 4]]}, stream=None)


def test_finest_reference_reports_the_last_run_with_no_error(tmp_path):
    res = accuracy.run_sweep(
        "taylor_green",
        {"fluid.cells": [[4, 4], [8, 8], [16, 16]]},
        None,
        stream=None,
        overrides={"time.end": 0.04, "time.dt": 0.02, "accuracy.reference": "finest"},
    )
    errors = [r["error"] for r in res["runs"]]
    assert errors[-1] is None and res["runs"][-1]["status"] == "ok (reference)"
    assert errors[0] > errors[1] > 0


def tg_error(cells: int, dt: float, scheme: str) -> float:
    sim = Simulation.from_scene("taylor_green", {"fluid.cells": [cells, cells], "time.dt": dt, "time.end": 0.1, "fluid.scheme": scheme})
    sim.run()
    return accuracy.MEASURES["velocity_exact"](sim, {}, sim.scene["accuracy"])["error"]


def test_taylor_green_error_falls_under_refinement_at_a_fitted_rate():
    # Space: IPCS with a small step (its splitting error is far below the spatial one here); Q2
    # velocity: at least third order in h at the velocity DoF points.
    ns = [4, 8, 16]
    es = [tg_error(n, 0.001, "ipcs") for n in ns]
    order_h = -np.polyfit(np.log(ns), np.log(es), 1)[0]
    assert order_h >= 2.8, (es, order_h)
    # Time: Chorin on a fine enough mesh is first order in dt.
    dts = [0.02, 0.01, 0.005]
    et = [tg_error(16, dt, "chorin") for dt in dts]
    order_t = np.polyfit(np.log(dts), np.log(et), 1)[0]
    assert order_t >= 0.8, (et, order_t)


def test_builtin_studies_name_scenes_with_an_accuracy_table():
    from afsi.scene import resolve

    for name, st in accuracy.STUDIES.items():
        sc = resolve(st["scene"], st.get("overrides"))
        assert sc["accuracy"]["measure"] in accuracy.MEASURES, name
        assert sc["accuracy"]["reference"] in accuracy.REFERENCE_KINDS, name
        if sc["accuracy"]["measure"] in ("probe_curves", "oscillation_published"):  # measured on the recorded probes
            assert sc["accuracy"].get("probe_every", 0) > 0 and sc.get("probes"), name
        for g in st["sweeps"] if isinstance(st["sweeps"], list) else [st["sweeps"]]:
            keys = {k: v for k, v in g.items() if k != accuracy.TOGETHER}
            for point in accuracy.grid(keys, g.get(accuracy.TOGETHER, ())):
                resolve(st["scene"], dict(st.get("overrides", {})) | point)


def test_markdown_is_generated_from_the_json(tmp_path, monkeypatch):
    monkeypatch.setattr(accuracy, "_rayon_threads", lambda: 3)
    folder = tmp_path / "docs" / "accuracy"
    accuracy.run_sweep(
        "taylor_green",
        {"fluid.cells": [[4, 4], [8, 8]], "time.dt": [0.02, 0.01]},
        str(folder / "taylor_green"),
        overrides={"time.end": 0.04},
        study="taylor_green",
        stream=None,
    )
    md = accuracy.write_markdown(str(folder), str(tmp_path / "docs" / "accuracy.md"))
    text = open(md).read()
    assert "## taylor_green" in text and "accuracy/taylor_green/accuracy.png" in text
    assert "observed order" in text and "Not run" in text  # the other studies have no JSON here
    assert "each on 3 threads." in text


def test_the_thread_count_recorded_is_rayons(monkeypatch):
    for env, want in (("2", 2), ("0", os.cpu_count()), ("", os.cpu_count()), ("x", os.cpu_count())):
        monkeypatch.setenv("RAYON_NUM_THREADS", env)
        assert accuracy._rayon_threads() == want


def test_a_list_of_sweeps_runs_the_union_of_their_grids():
    res = accuracy.run_sweep(
        "taylor_green",
        [{"fluid.cells": [[4, 4], [8, 8]], "fluid.scheme": ["chorin"]}, {"fluid.cells": [[4, 4]], "fluid.scheme": ["ipcs"]}],
        None,
        overrides={"time.end": 0.02, "time.dt": 0.02},
        stream=None,
    )
    assert [r["settings"] for r in res["runs"]] == [
        {"fluid.cells": [4, 4], "fluid.scheme": "chorin"},
        {"fluid.cells": [8, 8], "fluid.scheme": "chorin"},
        {"fluid.cells": [4, 4], "fluid.scheme": "ipcs"},
    ]
    assert res["sweeps"] == {"fluid.cells": [[4, 4], [8, 8]], "fluid.scheme": ["chorin", "ipcs"]}
    # a lattice with its step: two runs, and the grid says which keys went together
    res = accuracy.run_sweep(
        "taylor_green",
        [{"fluid.cells": [[4, 4], [8, 8]], "time.dt": [0.02, 0.01], "together": ["fluid.cells", "time.dt"]}],
        None,
        overrides={"time.end": 0.02},
        stream=None,
    )
    runs = [(r["settings"], r["steps"]) for r in res["runs"]]
    assert runs == [({"fluid.cells": [4, 4], "time.dt": 0.02}, 1), ({"fluid.cells": [8, 8], "time.dt": 0.01}, 2)]
    assert res["grids"][0]["together"] == ["fluid.cells", "time.dt"]
    assert list(accuracy.series(res)) == ["cells"]


def test_forces_published_measures_the_chosen_published_values():
    sim = Simulation.from_scene("cylinder_2d1", {"fluid.cells": [55, 10], "solid.mesh.refinements": 2, "time.end": 0.2})
    sim.run()
    pub = sim.forces.summary()["solid"]["published"]
    drag_only = accuracy.MEASURES["forces_published"](sim, {}, {"values": ["drag_coefficient"]})
    assert drag_only["error"] == pytest.approx(pub["drag_coefficient"]["relative_error"], rel=1e-12)
    assert drag_only["values"]["solid_lift_coefficient_error"] == pytest.approx(pub["lift_coefficient"]["relative_error"], rel=1e-12)
    every = accuracy.MEASURES["forces_published"](sim, {}, {})
    assert every["error"] == pytest.approx(max(p["relative_error"] for p in pub.values()), rel=1e-12)


def test_oscillation_published_measures_a_swing_s_mean_amplitude_and_frequency():
    # a probe swinging 0.02 +- 0.05 at 2 Hz and another at 0.5 +- 0.1, 3.8 Hz, sampled as a run
    # records them, measured over a window that leaves out a transient
    t = np.linspace(0.0, 6.0, 3001)
    a = np.where(t < 1.0, 0.0, 0.02 + 0.05 * np.sin(2 * np.pi * 2.0 * t))
    b = 0.5 + 0.1 * np.sin(2 * np.pi * 3.8 * t)
    history = {"columns": ["a", "b"], "probes": np.column_stack([t, a, b]).tolist()}
    swings = {"a": {"mean": 0.0, "amplitude": 0.055, "frequency": 2.0}, "b": {"amplitude": 0.1, "frequency": 4.0}}
    spec = {"window": [2.0, 6.0], "oscillations": swings}
    sim = SimpleNamespace(time=6.0)
    out = accuracy.MEASURES["oscillation_published"](sim, history, spec)
    v = out["values"]
    assert v["a_mean"] == pytest.approx(0.02, abs=1e-4) and v["a_amplitude"] == pytest.approx(0.05, rel=1e-3)
    assert v["a_frequency"] == pytest.approx(2.0, rel=1e-3) and v["b_frequency"] == pytest.approx(3.8, rel=1e-3)
    # the errors: a's amplitude 9% (0.05 against 0.055) and b's frequency 5% (3.8 against 4); a's
    # mean, 0.02 against 0, enters none
    assert v["a_amplitude_error"] == pytest.approx(0.005 / 0.055, rel=1e-2)
    assert out["error"] == pytest.approx(max(v["a_amplitude_error"], v["b_frequency_error"]), rel=1e-12)
    assert "a_mean_error" not in v
    with pytest.raises(SceneError, match="not a probe column"):
        accuracy.MEASURES["oscillation_published"](sim, history, {"oscillations": {"c": {"amplitude": 1.0, "frequency": 1.0}}})
    with pytest.raises(SceneError, match="give its amplitude and frequency"):
        accuracy.MEASURES["oscillation_published"](sim, history, {"oscillations": {"a": {"mean": 1.0}}})
