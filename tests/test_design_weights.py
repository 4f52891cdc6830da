"""controllers.weights at the edges: defaults, the bounds that make a weight a filter at all,
and the zero gain a weight must not have."""

from __future__ import annotations

import math

import pytest

from controllers.weights import weight
from eps_rt.errors import DesignError


def gain(tf, f_hz: float) -> float:
    return float(abs(tf(2j * math.pi * f_hz)))


def test_a_pt2_without_zeta_is_damped_0_7() -> None:
    """The docstring's default zeta = 0.7: |W| at f0 is 1/(2 zeta) = 0.714 (0.5 would give 1)."""
    w = weight({"kind": "pt2", "f_hz": 40.0}, "t")
    assert gain(w, 40.0) == pytest.approx(1.0 / 1.4, rel=1e-9)
    assert gain(w, 1e-4) == pytest.approx(1.0, rel=1e-9)
    w = weight({"kind": "pt2", "f_hz": 40.0, "gain": 3.0}, "t")
    assert gain(w, 1e-4) == pytest.approx(3.0, rel=1e-9)


@pytest.mark.parametrize(("table", "pattern"), [
    # a == m: (s + wb/m)/(m s + wb) = 1/m, a constant that was meant to roll off
    ({"kind": "highpass", "m": 2.0, "a": 2.0, "f_hz": 10.0}, "a highpass needs a < m"),
    # a == 1/m: DC gain 1/a equals the high-frequency 1/m, no lowpass left
    ({"kind": "lowpass", "m": 4.0, "a": 0.25, "f_hz": 10.0}, "a lowpass needs a < 1/m"),
    ({"kind": "constant", "gain": 0.0}, "'gain' must be > 0"),
    ({"kind": "pt1", "gain": 1.0, "f_hz": 0}, "'f_hz' must be > 0"),
])
def test_a_weight_at_its_bound_is_refused(table, pattern) -> None:
    with pytest.raises(DesignError, match=pattern):
        weight(table, "t")


def test_just_inside_the_bounds_is_a_filter() -> None:
    w = weight({"kind": "highpass", "m": 2.0, "a": 1.9, "f_hz": 10.0}, "t")
    assert gain(w, 1e-5) == pytest.approx(0.5, rel=1e-4)
    assert gain(w, 1e8) == pytest.approx(1 / 1.9, rel=1e-4)
