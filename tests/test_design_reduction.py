"""controllers.reduction.reduce with input scaling: the scale ranks the states, the result is
in the physical units again."""

from __future__ import annotations

import math

import control as ct
import numpy as np
import pytest

from controllers.reduction import reduce


def _gain(K, column: int, f_hz: float) -> complex:
    return complex(np.asarray(K(2j * math.pi * f_hz))[0, column])


def test_the_reduced_controller_takes_its_inputs_in_physical_units() -> None:
    """A slow pole at -0.1, a strong mode at -100 and a barely visible one at -2000, fed by
    torque (Nm) and rotor velocity (rad/s, scale 50). Order 2 drops the weak mode, so each
    input's response equals the original's to 1e-3 at 1 Hz, the velocity channel included
    (it came out 50 times too strong when the scale was not undone)."""
    A = np.diag([-0.1, -100.0, -2000.0])
    B = np.array([[1.0, 0.0, 0.02], [100.0, 50.0, 2.0], [1.0, 0.0, 0.02]])
    C = np.array([[1.0, 1.0, 1e-3]])
    D = np.array([[0.0, 0.3, 0.01]])
    K = ct.ss(A, B, C, D)
    Kr = reduce(K, 2, np.array([1.0, 1.0, 50.0]), slow_radps=1.0)
    assert Kr.nstates == 2
    for column in range(3):
        for f in (0.01, 1.0, 5.0):
            assert _gain(Kr, column, f) == pytest.approx(_gain(K, column, f), rel=1e-3), (
                column, f)
    assert np.asarray(Kr.D) == pytest.approx(D)
