"""controllers.hinf's pieces by hand: the lower LFT with a feedthrough D22, the failure's
wording when the reasons are mixed, and gamma_factor's bound; controllers.reduction's
crossover on a loop that crosses 1 twice."""

from __future__ import annotations

import math

import control as ct
import numpy as np
import pytest

from controllers.hinf import _no_gamma_error, lower_lft, synthesize
from controllers.reduction import crossover_hz
from eps_rt.errors import DesignError


def test_lower_lft_with_a_feedthrough_from_u_to_y() -> None:
    """One state, w, u, z, y scalars, K = k static, D22 = d22 != 0:
    u = k (c2 x + d21 w + d22 u) = k (c2 x + d21 w) / (1 - k d22), so
    Acl = a + b2 k c2 / (1 - k d22), Bcl = b1 + b2 k d21 / (1 - k d22),
    Ccl = c1 + d12 k c2 / (1 - k d22), Dcl = d11 + d12 k d21 / (1 - k d22)."""
    a, b1, b2, c1, c2 = -1.0, 0.5, 2.0, 3.0, 1.5
    d11, d12, d21, d22, k = 0.1, 0.7, 0.4, 0.3, -2.0
    P = ct.ss([[a]], [[b1, b2]], [[c1], [c2]], [[d11, d12], [d21, d22]])
    K = ct.ss([], [], [], [[k]])
    r = k / (1.0 - k * d22)
    Acl, Bcl, Ccl, Dcl = lower_lft(P, K, 1, 1)
    assert Acl[0, 0] == pytest.approx(a + b2 * r * c2, rel=1e-12)
    assert Bcl[0, 0] == pytest.approx(b1 + b2 * r * d21, rel=1e-12)
    assert Ccl[0, 0] == pytest.approx(c1 + d12 * r * c2, rel=1e-12)
    assert Dcl[0, 0] == pytest.approx(d11 + d12 * r * d21, rel=1e-12)


def test_lower_lft_with_a_dynamic_controller() -> None:
    """K = 1/(s + 2) + dk: xk' = -2 xk + y, u = xk + dk y, y = c2 x + d22 u, so with
    r = 1/(1 - dk d22): u = r (xk + dk c2 x), y = c2 (1 + d22 r dk) x + d22 r xk and
    [x; xk]' = [[a + b2 r dk c2, b2 r], [c2 (1 + d22 r dk), -2 + d22 r]] [x; xk]."""
    a, b2, c2, d22, dk = -1.0, 2.0, 1.5, 0.3, 0.8
    P = ct.ss([[a]], [[0.0, b2]], [[1.0], [c2]], [[0.0, 0.0], [0.0, d22]])
    K = ct.ss([[-2.0]], [[1.0]], [[1.0]], [[dk]])
    r = 1.0 / (1.0 - dk * d22)
    want = np.array([[a + b2 * r * dk * c2, b2 * r], [c2 * (1 + d22 * r * dk), -2.0 + d22 * r]])
    assert lower_lft(P, K, 1, 1)[0] == pytest.approx(want, rel=1e-12)


def test_a_failure_is_structural_only_when_every_gamma_failed_for_a_rank_condition() -> None:
    mixed = [(1, "SB10FD: rank of D12"), (None, "the central controller does not stabilise "
                                                 "the closed loop")]
    text = str(_no_gamma_error("k", 1e6, mixed))
    assert "infeasible weights" in text and "does not stabilise" in text
    text = str(_no_gamma_error("k", 1e6, [(1, "SB10FD: rank of D12"), (4, "SB10FD: rank 2")]))
    assert "failed at every gamma" in text and "rank 2" in text
    assert "infeasible weights" in str(_no_gamma_error("k", 1e6, []))


def test_gamma_factor_below_one_is_refused() -> None:
    P = ct.ss([[-1.0]], [[1.0, 1.0]], [[1.0], [1.0]], [[0.0, 1.0], [1.0, 0.0]])
    with pytest.raises(DesignError, match=r"gamma_factor must be >= 1, got 0\.5"):
        synthesize(P, 1, 1, gamma_factor=0.5)


def test_the_crossover_is_the_highest_frequency_where_the_loop_gain_falls_through_1() -> None:
    """10/(s + 1) falls through 1 at sqrt(99) rad/s (1.58 Hz). A resonance of gain 3 at
    100 Hz (damping 0.1) lifts it above 1 again: 0.6 x / |1 - x^2 + 0.2 j x| = 1 at
    x^2 - sqrt(0.32) x - 1 = 0, x = 1.322, so the crossover is 132 Hz, not 1.58 Hz (the
    first-order part adds 0.012 there)."""
    s = ct.tf("s")
    w0 = 2 * math.pi * 100.0
    plain = ct.ss(10 / (s + 1))
    assert crossover_hz(plain) == pytest.approx(math.sqrt(99) / (2 * math.pi), rel=0.02)
    peak = ct.ss(10 / (s + 1) + 3 * (0.2 * w0 * s) / (s**2 + 0.2 * w0 * s + w0**2))
    fc = crossover_hz(peak)
    assert fc == pytest.approx(100.0 * (math.sqrt(0.32) + math.sqrt(4.32)) / 2, rel=0.01)
    assert crossover_hz(ct.ss(ct.tf([0.5], [1.0]))) == 0.5           # never above 1: f_min
