"""The named manoeuvres: names, durations and signal shapes as DESIGN.md defines them."""

import math

import numpy as np
import pytest

from eps_rt.errors import ConfigError
from eps_rt.manoeuvres import MANOEUVRES, TABLE2_MANOEUVRES, get_manoeuvre

NAMES = ("step_1nm", "sine_0.2hz", "sine_1hz", "sine_3hz", "frequency_response",
         "steer_step_20deg", "rack_force_500n", "sine_steering_0.5hz_80kph")


def test_the_fixed_names_exist_and_nothing_else() -> None:
    assert tuple(MANOEUVRES) == NAMES
    assert set(TABLE2_MANOEUVRES) <= set(NAMES)


def test_unknown_name_is_a_config_error_listing_the_known_ones() -> None:
    with pytest.raises(ConfigError, match="step_1nm"):
        get_manoeuvre("step_2nm")


def test_step_is_zero_then_one_newton_metre() -> None:
    m = get_manoeuvre("step_1nm")
    t = m.time_grid(1e-3)
    r = m.reference_nm(t)
    assert r[t < 0.1].max() == 0.0
    assert r[t >= 0.1].min() == 1.0
    assert np.all(m.driver_angle_rad(t) == 0.0) and np.all(m.rack_force_n(t) == 0.0)


@pytest.mark.parametrize(("name", "f_hz"), [("sine_0.2hz", 0.2), ("sine_1hz", 1.0),
                                             ("sine_3hz", 3.0)])
def test_sines_are_one_nm_at_their_frequency_and_last_beyond_one_period(name, f_hz) -> None:
    m = get_manoeuvre(name)
    assert m.duration_s >= 2.0 / f_hz
    t = m.time_grid(1e-4)
    r = m.reference_nm(t)
    assert r.max() == pytest.approx(1.0, abs=1e-6)
    assert r[0] == 0.0
    # one period later the signal repeats
    assert np.allclose(m.reference_nm(t + 1.0 / f_hz), r, atol=1e-9)
    # and it is the 1 Nm sine at f itself, from t = 0 (the checks above also hold at 2 f, 3 f)
    np.testing.assert_allclose(r, np.sin(2 * math.pi * f_hz * t), atol=1e-12)


def test_stepped_sine_reaches_40hz_is_continuous_and_short() -> None:
    m = get_manoeuvre("frequency_response")
    seg = m.segments()
    assert seg[0][1] == 0.0
    assert max(s[0] for s in seg) >= 40.0
    assert any(s[0] == 16.0 for s in seg) and any(s[0] == 20.0 for s in seg)
    assert m.duration_s == pytest.approx(seg[-1][3]) and m.duration_s < 20.0
    for f, t0, tm, t1 in seg:
        # whole periods, at least 3 measured, at least 2 to settle
        assert (t1 - t0) * f == pytest.approx(round((t1 - t0) * f))
        assert (t1 - tm) * f == pytest.approx(3.0) and (tm - t0) * f >= 2.0 - 1e-9
    t = m.time_grid(1e-4)
    r = m.reference_nm(t)
    assert np.max(np.abs(np.diff(r))) < 2 * math.pi * 40.0 * 1e-4 * 1.01
    # each segment is the 1 Nm sine at its own frequency from phase 0 (the bound above also
    # holds for a segment played at a lower or a double frequency below 20 Hz)
    for f, t0, _, t1 in seg:
        inside = (t >= t0) & (t < t1)
        np.testing.assert_allclose(r[inside], np.sin(2 * math.pi * f * (t[inside] - t0)),
                                   atol=1e-12, err_msg=f"{f} Hz")


def test_driver_step_rises_to_20_degrees_in_10_ms() -> None:
    m = get_manoeuvre("steer_step_20deg")
    assert m.driver_angle_rad(0.0999) == 0.0
    assert m.driver_angle_rad(0.105) == pytest.approx(math.radians(10.0))
    # a raised cosine, not a ramp (both are at half height half-way): (1 - cos(pi/4)) / 2
    assert m.driver_angle_rad(0.1025) == pytest.approx(
        math.radians(20.0) * (1 - math.cos(math.pi / 4)) / 2, rel=1e-9)
    assert m.driver_angle_rad(0.2) == pytest.approx(math.radians(20.0))
    assert m.reference_nm(0.5) == 0.0


def test_rack_force_step_is_500_n() -> None:
    m = get_manoeuvre("rack_force_500n")
    assert m.rack_force_n(np.array([0.05, 0.1, 0.9])).tolist() == [0.0, 500.0, 500.0]


def test_sine_steering_starts_at_rest_and_follows_the_vehicle_model() -> None:
    m = get_manoeuvre("sine_steering_0.5hz_80kph")
    t = m.time_grid(1e-3)
    assert m.reference_nm(0.0) == pytest.approx(0.0, abs=1e-12)
    assert m.rack_force_n(0.0) == pytest.approx(0.0, abs=1e-9)
    # steady state: a_y = v^2/(L + K v^2) * delta/i, lagged by a first-order 0.1 s lag
    v = 80 / 3.6
    a0 = v**2 / (2.8 + 0.0025 * v**2) * math.radians(30.0) / 16.0
    wt = 2 * math.pi * 0.5 * 0.1
    late = t > 2.0
    ay = m.lateral_acceleration_mps2(t)
    assert np.max(np.abs(ay[late])) == pytest.approx(a0 / math.sqrt(1 + wt**2), rel=1e-3)
    assert np.allclose(m.reference_nm(t), 0.2 * ay)
    # the rack force opposes steering (self-aligning): negative while a_y is positive
    assert np.all(m.rack_force_n(t)[ay > 0.1] < 0.0)
    # its size: m l_r/L n/r = 1500 kg x 0.5 x 0.04 m / 0.13 m per m/s^2 (about 880 N peak)
    assert np.allclose(m.rack_force_n(t), -1500.0 * 0.5 * 0.04 / 0.13 * ay)
    assert np.max(np.abs(m.driver_angle_rad(t))) == pytest.approx(math.radians(30.0), rel=1e-4)


def test_sine_steering_lateral_acceleration_solves_its_lag_from_rest() -> None:
    """The closed form against the lag it solves, x' = (a0 sin(w t) - x) / tau, x(0) = 0,
    integrated numerically: equal over the whole transient, not only at t = 0 and in the
    steady state (where a wrong decay rate of the start-up term would still pass)."""
    from scipy.integrate import solve_ivp

    m = get_manoeuvre("sine_steering_0.5hz_80kph")
    v = 80 / 3.6
    a0 = v**2 / (2.8 + 0.0025 * v**2) * math.radians(30.0) / 16.0
    w, tau = 2 * math.pi * 0.5, 0.1
    t = np.linspace(0.0, 1.0, 201)
    sol = solve_ivp(lambda s, x: (a0 * math.sin(w * s) - x) / tau, (0.0, 1.0), [0.0],
                    t_eval=t, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(m.lateral_acceleration_mps2(t), sol.y[0], atol=1e-8)


def test_the_step_lasts_0_6_s_and_its_grid_includes_the_end() -> None:
    """step_1nm: the step at 0.1 s and 0.5 s after it, so a settling time near its 0.2 s
    bound is measured well inside the record; the grid is 0..duration inclusive (601
    samples at 1 ms, the last at 0.6 s), the last sample being the one that says whether
    the torque is still in the band at the end."""
    m = get_manoeuvre("step_1nm")
    assert m.duration_s == 0.6
    t = m.time_grid(1e-3)
    assert t.size == 601 and t[0] == 0.0 and t[-1] == pytest.approx(0.6, abs=1e-12)
    # the sample count is the nearest whole number of periods: 0.6 / 1e-4 is 5999.999...
    # in floating point, and the grid still has 6001 samples, the last at 0.6 s
    fine = m.time_grid(1e-4)
    assert fine.size == 6001 and fine[-1] == pytest.approx(0.6, abs=1e-12)
