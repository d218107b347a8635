"""The body-fitted steady reference of Schafer and Turek's channel (afsi.references.cylinder)."""

from __future__ import annotations

import pytest

from afsi.references import cylinder


def test_the_steady_drag_at_re_20_is_the_published_one():
    r = cylinder.steady(20.0, near=0.004, far=0.03)
    # Schafer and Turek (1996): 5.57 to 5.59 and 0.0104 to 0.0110 (John 2004: 5.5795, 0.010619)
    assert r["drag_coefficient"] == pytest.approx(5.5795, rel=1e-3)
    assert r["lift_coefficient"] == pytest.approx(0.010619, rel=2e-2)
    assert r["newton"] == [r["newton"][0]] and r["newton"][0] <= 8  # one continuation step, quadratic convergence


def test_the_drag_falls_with_the_reynolds_number_along_the_continuation():
    low, high = (cylinder.steady(re, near=0.006, far=0.04) for re in (20.0, 50.0))
    assert len(high["newton"]) == 3  # peak inflow 0.3, 0.6, 0.75
    assert high["drag_coefficient"] < 0.7 * low["drag_coefficient"]


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="reynolds must be > 0"):
        cylinder.steady(0.0)
    with pytest.raises(ValueError, match="0 < near <= far"):
        cylinder.channel_mesh(0.02, 0.01)
