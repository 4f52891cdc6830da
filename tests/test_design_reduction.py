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


# ---- helper-71's mutation round ----------------------------------------------------------


def _poles(K) -> list[float]:
    return sorted(np.linalg.eigvals(np.asarray(K.A)).real)


def test_a_weakly_coupled_slow_pole_is_kept_exactly_and_the_strong_mode_chosen() -> None:
    """Poles -0.1 (slow, barely coupled), -5 (weak), -100 (strong), -2000 (weak): order 2
    keeps the slow pole where it is (a truncation of everything would drop or move it) and
    the strong mode -100 (a split at 10 x slow_radps would keep -5 whole instead)."""
    A = np.diag([-0.1, -5.0, -100.0, -2000.0])
    B = np.array([[1e-4, 0.0, 0.0], [1e-3, 0.0, 0.0], [100.0, 10.0, 1.0], [1.0, 0.0, 0.0]])
    C = np.array([[1e-4, 1e-3, 1.0, 1e-3]])
    K = ct.ss(A, B, C, np.zeros((1, 3)))
    Kr = reduce(K, 2, np.ones(3), slow_radps=1.0)
    assert Kr.nstates == 2
    slow, fast = _poles(Kr)[::-1]
    assert slow == pytest.approx(-0.1, rel=1e-9)
    assert fast == pytest.approx(-100.0, rel=1e-2)
    assert _gain(Kr, 0, 10.0) == pytest.approx(_gain(K, 0, 10.0), rel=1e-2)


def test_the_order_may_equal_the_slow_part_but_not_go_below_it() -> None:
    from eps_rt.errors import DesignError

    A = np.diag([0.5, -0.1, -100.0, -2000.0])      # one unstable, one slow, two fast
    B = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [100.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    C = np.array([[1.0, 1.0, 1.0, 1e-3]])
    K = ct.ss(A, B, C, np.zeros((1, 3)))
    Kr = reduce(K, 2, np.ones(3), slow_radps=1.0)
    assert _poles(Kr) == pytest.approx([-0.1, 0.5], rel=1e-9)
    with pytest.raises(DesignError, match="order 1 is below the 2 slow/unstable poles"):
        reduce(K, 1, np.ones(3), slow_radps=1.0)
    assert reduce(K, 4, np.ones(3), slow_radps=1.0) is K


def test_crossover_of_an_integrator_loop_is_its_gain_frequency() -> None:
    """L = w_c / s falls through 1 at w_c: 20 Hz; the answer is the grid's last point with
    |L| >= 1 (at or below 20 Hz, within one step of the 800-point grid), and a loop below 1
    over the whole range gives the range's bottom."""
    from controllers.reduction import crossover_hz

    wc = 2 * math.pi * 20.0
    f = crossover_hz(ct.tf([wc], [1.0, 0.0]))
    step = (400.0 / 0.5) ** (1 / 799)
    assert f <= 20.0 < f * step
    assert crossover_hz(ct.tf([0.1], [1.0, 0.0])) == 0.5


def test_tustin_prewarped_at_f0_is_exact_at_f0_and_nyquist_is_refused() -> None:
    from controllers.reduction import discretise
    from eps_rt.errors import DesignError

    dt, f0 = 1e-3, 100.0
    K = ct.ss([[-300.0]], [[300.0, 0.0, 0.0]], [[1.0]], [[0.0, 0.0, 0.0]])
    Kd = discretise(K, dt, f0)
    z = np.exp(2j * math.pi * f0 * dt)
    assert complex(np.asarray(Kd(z))[0, 0]) == pytest.approx(_gain(K, 0, f0), rel=1e-9)
    with pytest.raises(DesignError, match=r"prewarp frequency 500\.0 Hz must lie in"):
        discretise(K, dt, 500.0)


def test_an_order_above_the_minimal_one_gives_the_minimal_realisation() -> None:
    """Two of four modes (-300, -500) are not fed by any input: the controller's minimal order
    is 2. Asked for 3, AB09MD returns nr = 2 (a warning says so); the result is those two
    states and the same transfer (a result cut to 3 would carry a state AB09MD never set)."""
    import warnings

    A = np.diag([-0.1, -100.0, -300.0, -500.0])
    B = np.array([[1.0, 0.0, 0.0], [100.0, 1.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    K = ct.ss(A, B, np.ones((1, 4)), np.zeros((1, 3)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        Kr = reduce(K, 3, np.ones(3), slow_radps=1.0)
    assert _poles(Kr) == pytest.approx([-100.0, -0.1], rel=1e-9)
    for column in (0, 1):
        for f in (0.01, 3.0, 50.0):
            assert _gain(Kr, column, f) == pytest.approx(_gain(K, column, f), rel=1e-9)


def test_a_pole_exactly_at_minus_slow_radps_goes_with_the_truncated_part() -> None:
    """Poles -1, -0.1, -100 with slow_radps 1: AB09MD keeps whole only the poles strictly
    right of -1 (order 2 gives -0.1 and one state for -1 and -100, near -50.5, the -1 pole
    is not kept). Before, reduce counted -1 as kept (real part >= -slow_radps) and refused
    order 1 as 'below the 2 slow/unstable poles', a count of poles it would not have kept.
    Order 1 is now the slow pole alone; a pole just right of the boundary is kept."""
    from eps_rt.errors import DesignError

    B = np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [100.0, 0.0, 0.0]])
    K = ct.ss(np.diag([-1.0, -0.1, -100.0]), B, np.ones((1, 3)), np.zeros((1, 3)))
    assert _poles(reduce(K, 1, np.ones(3), slow_radps=1.0)) == pytest.approx([-0.1],
                                                                          rel=1e-9)
    K = ct.ss(np.diag([-0.999, -0.1, -100.0]), B, np.ones((1, 3)), np.zeros((1, 3)))
    with pytest.raises(DesignError, match="order 1 is below the 2 slow/unstable poles"):
        reduce(K, 1, np.ones(3), slow_radps=1.0)
    assert _poles(reduce(K, 2, np.ones(3), slow_radps=1.0)) == pytest.approx([-0.999, -0.1],
                                                                          rel=1e-9)
