"""Requirement figures on hand-made signals whose answers are known in closed form."""

import math

import numpy as np
import pytest

from eps_rt.evaluation import (
    GOALS,
    TABLE2,
    EvaluationError,
    all_passed,
    amplitude_ratios,
    band_edge_hz,
    disturbance_figures,
    evaluate,
    format_table,
    sine_max_deviation,
    step_figures,
)
from eps_rt.manoeuvres import get_manoeuvre

DT = 1e-4


def first_order_step(tau_s: float, t_step_s: float = 0.1, duration_s: float = 0.6):
    t = np.arange(0.0, duration_s, DT)
    ref = (t >= t_step_s).astype(float)
    y = np.where(t >= t_step_s, 1.0 - np.exp(-(t - t_step_s) / tau_s), 0.0)
    return t, ref, y


def test_first_order_step_rise_is_tau_ln10_and_settling_tau_ln20() -> None:
    tau = 0.02
    fig = step_figures(*first_order_step(tau), t_step_s=0.1)
    assert fig["rise_time_s"] == pytest.approx(tau * math.log(10), abs=2e-6)
    assert fig["settling_time_s"] == pytest.approx(tau * math.log(20), abs=2e-6)
    assert fig["overshoot_nm"] == 0.0


def test_second_order_overshoot_matches_the_damping_formula() -> None:
    zeta, wn = 0.3, 2 * math.pi * 10
    t = np.arange(0.0, 0.6, DT)
    s = np.clip(t - 0.1, 0.0, None)
    wd = wn * math.sqrt(1 - zeta**2)
    y = 1 - np.exp(-zeta * wn * s) * (np.cos(wd * s) + zeta / math.sqrt(1 - zeta**2)
                                      * np.sin(wd * s))
    fig = step_figures(t, (t >= 0.1).astype(float), y, 0.1)
    expected = math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))
    assert fig["overshoot_nm"] == pytest.approx(expected, rel=1e-3)
    # settling: the last time the envelope-bounded error leaves 0.05 lies below the envelope's
    assert fig["settling_time_s"] <= -math.log(0.05 * math.sqrt(1 - zeta**2)) / (zeta * wn)


def test_negative_step_gives_the_same_figures_as_the_positive_one() -> None:
    t, ref, y = first_order_step(0.01)
    pos = step_figures(t, ref, y, 0.1)
    neg = step_figures(t, -ref, -y, 0.1)
    assert neg == pytest.approx(pos)


def test_a_step_that_never_settles_has_infinite_settling_time_and_fails() -> None:
    t, ref, _ = first_order_step(0.01)
    y = 0.9 * ref  # stays 0.1 Nm below the reference
    figs = evaluate("step_1nm", t, ref, y)
    by = {f.name: f for f in figs}
    assert math.isinf(by["settling_time_s"].value) and by["settling_time_s"].passed is False
    assert not all_passed(figs)
    assert "never" in format_table(figs)


def test_sine_deviation_of_a_pure_delay_is_2_sin_of_half_the_phase() -> None:
    f, d = 3.0, 0.005
    t = np.arange(0.0, 2.0, DT)
    ref = np.sin(2 * math.pi * f * t)
    y = np.sin(2 * math.pi * f * np.clip(t - d, 0.0, None))
    dev = sine_max_deviation(t, ref, y, f)
    assert dev == pytest.approx(2 * math.sin(math.pi * f * d), rel=1e-4)


def test_sine_deviation_ignores_the_first_period() -> None:
    t = np.arange(0.0, 3.0, DT)
    ref = np.sin(2 * math.pi * t)
    y = ref.copy()
    y[t < 0.99] += 0.7  # a start-up transient inside the first period
    assert sine_max_deviation(t, ref, y, 1.0) == 0.0


def lowpass_response(freqs, tau_s):
    """Steady-state response of 1/(1 + s tau) to 1 Nm sines, stitched segment by segment."""
    t = np.arange(0.0, 1.0, DT)
    segs, rs, ys, t0 = [], [], [], 0.0
    for f in freqs:
        n = 5
        tt = np.arange(0.0, n / f, DT)
        w = 2 * math.pi * f
        g = 1 / math.sqrt(1 + (w * tau_s) ** 2)
        ph = -math.atan(w * tau_s)
        rs.append(np.sin(w * tt))
        ys.append(g * np.sin(w * tt + ph))
        segs.append((f, t0 + 2 / f, t0 + n / f))
        t0 += len(tt) * DT
    t = np.arange(sum(len(r) for r in rs)) * DT
    return t, np.concatenate(rs), np.concatenate(ys), segs


def test_amplitude_ratio_and_phase_of_a_first_order_lag() -> None:
    tau = 0.01
    freqs = [1.0, 4.0, 10.0, 20.0]
    t, r, y, segs = lowpass_response(freqs, tau)
    _, ratio, phase = amplitude_ratios(t, r, y, segs)
    w = 2 * math.pi * np.array(freqs)
    assert np.allclose(ratio, 1 / np.sqrt(1 + (w * tau) ** 2), rtol=2e-3)
    assert np.allclose(phase, -np.degrees(np.arctan(w * tau)), atol=0.3)


def test_band_edge_interpolates_in_log_frequency() -> None:
    f = np.array([10.0, 20.0, 40.0])
    ratio = np.array([1.0, 0.9, 0.7])  # deviation 0.1 at 20 Hz, 0.3 at 40 Hz: edge halfway
    edge, reached = band_edge_hz(f, ratio)
    assert reached and edge == pytest.approx(math.sqrt(20.0 * 40.0))
    edge, reached = band_edge_hz(f, np.array([1.1, 1.15, 0.95]))
    assert not reached and edge == 40.0
    # a resonance peak above 1.2 counts as leaving the band too
    edge, reached = band_edge_hz(f, np.array([1.0, 1.3, 1.0]))
    assert reached and edge < 20.0


def test_disturbance_peak_and_recovery_of_an_exponential_decay() -> None:
    tau = 0.05
    t = np.arange(0.0, 1.0, DT)
    y = np.where(t >= 0.1, 0.5 * np.exp(-(t - 0.1) / tau), 0.0)
    fig = disturbance_figures(t, np.zeros_like(t), y, 0.1)
    assert fig["peak_deviation_nm"] == pytest.approx(0.5)
    assert fig["recovery_time_s"] == pytest.approx(tau * math.log(10), abs=2e-6)


def test_evaluate_runs_the_manoeuvre_grid_and_applies_table2_and_goals() -> None:
    m = get_manoeuvre("step_1nm")
    t = m.time_grid(DT)
    ref = m.reference_nm(t)
    tau = 0.02  # rise 46 ms, settle 60 ms: meets Table 2, misses the goals
    y = np.where(t >= 0.1, 1 - np.exp(-(t - 0.1) / tau), 0.0)
    table2 = evaluate("step_1nm", t, ref, y)
    assert [f.name for f in table2] == ["overshoot_nm", "rise_time_s", "settling_time_s"]
    assert all(f.passed for f in table2)
    goals = evaluate("step_1nm", t, ref, y, GOALS)
    assert [f.passed for f in goals] == [True, False, False]
    assert {q.figure for q in TABLE2} >= {"rise_time_s", "bandwidth_hz"}


def test_evaluate_frequency_response_on_the_manoeuvre_signal() -> None:
    m = get_manoeuvre("frequency_response")
    t = m.time_grid(2e-4)
    r = m.reference_nm(t)
    # an ideal tracker: ratio 1 everywhere, the edge lies beyond the highest frequency
    figs = {f.name: f for f in evaluate("frequency_response", t, r, r)}
    assert figs["bandwidth_hz"].value == 40.0 and figs["bandwidth_hz"].passed
    assert figs["bandwidth_hz"].note
    assert figs["amplitude_ratio_min"].value == pytest.approx(1.0)
    # a 0.7 gain fails from the first frequency
    figs = {f.name: f for f in evaluate("frequency_response", t, r, 0.7 * r)}
    assert figs["bandwidth_hz"].value == 0.0 and figs["bandwidth_hz"].passed is False


def test_disturbance_manoeuvres_report_without_targets() -> None:
    m = get_manoeuvre("rack_force_500n")
    t = m.time_grid(1e-3)
    y = np.where(t >= 0.1, 0.3 * np.exp(-(t - 0.1) / 0.02), 0.0)
    figs = evaluate("rack_force_500n", t, m.reference_nm(t), y)
    assert [f.passed for f in figs] == [None, None]
    assert figs[0].value == pytest.approx(0.3)


def test_tables_name_the_target_and_the_verdict() -> None:
    t, ref, y = first_order_step(0.02)
    figs = evaluate("step_1nm", t, ref, y, GOALS)
    md = format_table(figs)
    assert md.splitlines()[0].startswith("| manoeuvre")
    assert "| rise_time_s | 0.046 | s | <= 0.033 | FAIL |" in md
    plain = format_table(figs, style="plain")
    assert "FAIL" in plain and "|" not in plain
    with pytest.raises(EvaluationError):
        format_table(figs, style="html")


def test_bad_arrays_are_refused_with_a_clear_message() -> None:
    t = np.arange(0.0, 1.0, 0.01)
    with pytest.raises(EvaluationError, match="shape"):
        evaluate("step_1nm", t, t[:-1], t)
    with pytest.raises(EvaluationError, match="NaN"):
        evaluate("step_1nm", t, t, np.full_like(t, np.nan))
    with pytest.raises(EvaluationError, match="increasing"):
        evaluate("step_1nm", t[::-1], t, t)


# --------------------------------------------------------------------------------------
# Edge cases (review of issue 5)
# --------------------------------------------------------------------------------------

def test_a_step_that_never_reaches_90_percent_misses_rise_and_settling() -> None:
    t, ref, _ = first_order_step(0.01)
    figs = {f.name: f for f in evaluate("step_1nm", t, ref, 0.85 * ref)}
    assert math.isinf(figs["rise_time_s"].value) and figs["rise_time_s"].passed is False
    assert math.isinf(figs["settling_time_s"].value)
    assert figs["overshoot_nm"].value == 0.0


def test_settling_counts_from_the_last_exit_of_the_band() -> None:
    """Inside the band from 46 ms after the step (tau ln 20 with tau = 15.4 ms), then a
    0.1 Nm excursion from 0.30 to 0.35 s: settled only after the excursion, at 0.35 s minus
    the half sample the interpolation gives the ramp back into the band."""
    t, ref, y = first_order_step(0.0154)
    y = y.copy()
    y[(t >= 0.30) & (t < 0.35)] += 0.1
    fig = step_figures(t, ref, y, 0.1)
    # last sample outside: 0.3499 s (error 0.1); next 0.35 s (error ~0): band 0.05 halfway
    assert fig["settling_time_s"] == pytest.approx(0.34995 - 0.1, abs=1e-6)
    assert fig["overshoot_nm"] == pytest.approx(0.1, abs=1e-3)


def test_band_edge_when_the_ratio_crosses_1_between_two_frequencies() -> None:
    """From 1.19 at 2 Hz to 0.7 at 4 Hz the ratio leaves the band through 0.8, which the
    line between the two points (log frequency) reaches at (1.19 - 0.8) / (1.19 - 0.7) of
    the way, 3.47 Hz; the deviation |ratio - 1| is not linear across 1 and put it at 2.13."""
    f = np.array([1.0, 2.0, 4.0])
    edge, reached = band_edge_hz(f, np.array([1.0, 1.19, 0.7]))
    frac = (1.19 - 0.8) / (1.19 - 0.7)
    assert reached and edge == pytest.approx(2.0 * 2.0**frac)
    # leaving through the top: 0.85 at 2 Hz to 1.4 at 4 Hz crosses 1.2 at 0.35 / 0.55
    edge, _ = band_edge_hz(f, np.array([1.0, 0.85, 1.4]))
    assert edge == pytest.approx(2.0 * 2.0 ** (0.35 / 0.55))


def test_sine_steering_shorter_than_its_first_period_is_an_evaluation_error() -> None:
    m = get_manoeuvre("sine_steering_0.5hz_80kph")
    t = np.arange(0.0, 1.5, 1e-3)      # the first period lasts 2 s
    with pytest.raises(EvaluationError, match=r"first 0\.5 Hz period"):
        evaluate(m.name, t, m.reference_nm(t), m.reference_nm(t))


def test_a_nan_names_the_series_and_where() -> None:
    t = np.arange(0.0, 0.6, 1e-3)
    y = (t >= 0.1).astype(float)
    y[250] = np.nan
    with pytest.raises(EvaluationError, match=r"torque_nm .*NaN.* t = 0\.25"):
        evaluate("step_1nm", t, (t >= 0.1).astype(float), y)


def test_band_edge_refuses_a_ratio_it_cannot_judge_and_is_zero_when_it_starts_outside() -> None:
    f = np.array([1.0, 2.0, 4.0])
    # a NaN at 2 Hz is no measurement: it must not count as inside the band (which would
    # report "within 1 +- 0.2 up to 4 Hz")
    with pytest.raises(EvaluationError, match=r"ratio at 2 Hz is not finite"):
        band_edge_hz(f, np.array([1.0, np.nan, 1.0]))
    with pytest.raises(EvaluationError, match="band edge needs"):
        band_edge_hz(np.array([]), np.array([]))
    with pytest.raises(EvaluationError, match="increasing"):
        band_edge_hz(np.array([2.0, 1.0]), np.array([1.0, 1.0]))
    assert band_edge_hz(f, np.array([0.7, 1.0, 1.0])) == (0.0, True)


def test_the_last_stepped_sine_segment_counts_at_a_loop_rate_whose_grid_ends_before_it() -> None:
    # at 500 Hz the manoeuvre's grid ends at 19.744 s, the 40 Hz segment at 19.74420 s: its
    # window holds every sample it can have, so it is measured (the band reaches 40 Hz, not
    # 35 Hz, for a torque that follows the reference exactly)
    m = get_manoeuvre("frequency_response")
    t = m.time_grid(2e-3)
    assert t[-1] < m.segments()[-1][3]
    r = m.reference_nm(t)
    figs = {f.name: f for f in evaluate(m.name, t, r, r)}
    assert figs["bandwidth_hz"].value == 40.0
    assert figs["bandwidth_hz"].note  # not reached: ">= 40 Hz"
    # a record that really stops inside the last segment still leaves it out
    keep = t < m.segments()[-1][3] - 0.05
    figs = {f.name: f for f in evaluate(m.name, t[keep], r[keep], r[keep])}
    assert figs["bandwidth_hz"].value == 35.0


def test_the_stepped_sine_finds_a_resonance_between_2_and_4_hz() -> None:
    # The hand wheel on the driver's arm resonates at 3.56 Hz, so a loop's amplitude ratio can
    # peak there. A second-order response (3.5 Hz, damping 0.45: peak 1.24 at 2.7 Hz, 1.18 at
    # 2 Hz, 0.93 at 4 Hz) leaves 1 +- 0.2 first near 2.2 Hz; a grid of 1, 2, 4, 6 Hz never
    # sees the peak and would put the edge between 4 and 6 Hz, where the ratio falls below 0.8.
    from scipy.optimize import brentq
    from scipy.signal import lsim

    wn, zeta = 2 * math.pi * 3.5, 0.45

    def ratio(f_hz: float) -> float:
        s = 2j * math.pi * f_hz
        return abs(wn**2 / (s**2 + 2 * zeta * wn * s + wn**2))

    true_edge_hz = brentq(lambda f: ratio(f) - 1.2, 1.0, 2.7)
    m = get_manoeuvre("frequency_response")
    t = m.time_grid(1e-3)
    r = m.reference_nm(t)
    _, y, _ = lsim(([wn**2], [1.0, 2 * zeta * wn, wn**2]), r, t)
    figs = {f.name: f.value for f in evaluate(m.name, t, r, y)}
    assert figs["amplitude_ratio_max"] > 1.2
    assert figs["bandwidth_hz"] == pytest.approx(true_edge_hz, abs=0.1)


def test_a_step_between_two_nonzero_levels_is_measured_from_where_it_starts() -> None:
    """A 0.5 -> 1.5 Nm step of a first-order lag that starts settled at 0.5 Nm: the same
    figures as the 0 -> 1 Nm step (rise tau ln 10 from the starting torque, settling
    tau ln 20); measured from 0 Nm, or against 90 % of the final 1.5 Nm, they differ."""
    tau = 0.02
    t, ref, y = first_order_step(tau)
    fig = step_figures(t, 0.5 + ref, 0.5 + y, 0.1)
    assert fig["rise_time_s"] == pytest.approx(tau * math.log(10), abs=2e-6)
    assert fig["settling_time_s"] == pytest.approx(tau * math.log(20), abs=2e-6)
    assert fig["overshoot_nm"] == 0.0


def test_the_settling_band_scales_with_the_step_height() -> None:
    """band_fraction is a fraction of the step height (its docstring): a 2 Nm step of a
    first-order lag settles into +-0.1 Nm after tau ln 20, as the 1 Nm step into +-0.05 Nm."""
    tau = 0.02
    t, ref, y = first_order_step(tau)
    fig = step_figures(t, 2.0 * ref, 2.0 * y, 0.1)
    assert fig["settling_time_s"] == pytest.approx(tau * math.log(20), abs=2e-6)
    assert fig["rise_time_s"] == pytest.approx(tau * math.log(10), abs=2e-6)


def test_sine_deviation_skips_the_first_period_after_a_late_start() -> None:
    """With t_start_s = 1 s (a manoeuvre later in a log) the first period is 1..2 s: a
    transient there is ignored, one after it is not."""
    t = np.arange(0.0, 4.0, DT)
    ref = np.where(t >= 1.0, np.sin(2 * math.pi * (t - 1.0)), 0.0)
    y = ref.copy()
    y[(t >= 1.2) & (t < 1.3)] += 0.7                     # inside 1..2 s: ignored
    assert sine_max_deviation(t, ref, y, 1.0, t_start_s=1.0) == 0.0
    y[(t >= 2.5) & (t < 2.6)] += 0.3                     # after it: counted
    assert sine_max_deviation(t, ref, y, 1.0, t_start_s=1.0) == pytest.approx(0.3)


def test_a_torque_at_90_percent_at_the_step_instant_has_zero_rise_time() -> None:
    """The torque follows the ideal step exactly: it reaches 90 % at the step's own sample,
    so the rise time is 0 (not the next sample's 0.1 ms) and it settles at once."""
    t, ref, _ = first_order_step(0.01)
    fig = step_figures(t, ref, ref.copy(), 0.1)
    assert fig["rise_time_s"] == 0.0
    assert fig["settling_time_s"] == 0.0 and fig["overshoot_nm"] == 0.0


def test_rise_counts_from_the_torque_before_the_step_not_the_reference() -> None:
    """A torque settled 0.1 Nm below the reference's 0 Nm before a 1 Nm step, then a
    first-order lag to 1 Nm (y = 1 - 1.1 exp(-s / tau)): it has covered 90 % of the step from
    where it started (0.9 Nm) at tau ln(1.1 / 0.2), not when it reaches 0.9 Nm (tau ln 11);
    it settles into 1 +- 0.05 Nm at tau ln 22."""
    tau = 0.02
    t, ref, _ = first_order_step(tau)
    y = np.where(t >= 0.1, 1.0 - 1.1 * np.exp(-(t - 0.1) / tau), -0.1)
    fig = step_figures(t, ref, y, 0.1)
    assert fig["rise_time_s"] == pytest.approx(tau * math.log(1.1 / 0.2), abs=2e-6)
    assert fig["settling_time_s"] == pytest.approx(tau * math.log(22.0), abs=2e-6)


def test_disturbance_and_steering_deviations_count_both_signs() -> None:
    """Peak and maximum deviations are of |torque - reference|: a torque pushed below the
    reference (a rack force's usual sign) counts as much as above it. The RMS is of the error
    itself, so a constant 0.1 Nm offset is 0.1 Nm (its standard deviation would be 0)."""
    tau = 0.05
    t = np.arange(0.0, 1.0, DT)
    y = np.where(t >= 0.1, -0.5 * np.exp(-(t - 0.1) / tau), 0.0)
    fig = disturbance_figures(t, np.zeros_like(t), y, 0.1)
    assert fig["peak_deviation_nm"] == pytest.approx(0.5)
    assert fig["recovery_time_s"] == pytest.approx(tau * math.log(10), abs=2e-6)
    m = get_manoeuvre("sine_steering_0.5hz_80kph")
    t = m.time_grid(1e-3)
    r = m.reference_nm(t)
    for offset in (0.1, -0.1):                                   # too high, too low
        figs = {f.name: f.value for f in evaluate(m.name, t, r, r + offset)}
        assert figs["max_deviation_nm"] == pytest.approx(0.1), offset
        assert figs["rms_deviation_nm"] == pytest.approx(0.1), offset


def test_a_figure_on_its_bound_meets_it_and_nan_meets_nothing() -> None:
    from eps_rt.evaluation import Requirement

    at_most = Requirement("step_1nm", "overshoot_nm", 0.1)
    at_least = Requirement("frequency_response", "bandwidth_hz", 16.0, at_most=False)
    assert at_most.met_by(0.1) and not at_most.met_by(0.1000001)
    assert at_least.met_by(16.0) and not at_least.met_by(15.9999)
    assert not at_most.met_by(math.nan) and not at_least.met_by(math.nan)
    assert (at_most.text, at_least.text) == ("<= 0.100", ">= 16.0")


def test_a_band_beyond_the_highest_frequency_is_printed_as_at_least() -> None:
    m = get_manoeuvre("frequency_response")
    t = m.time_grid(2e-4)
    r = m.reference_nm(t)
    md = format_table(evaluate(m.name, t, r, r))
    assert "| frequency_response | bandwidth_hz | >= 40.0 | Hz | >= 16.0 | pass |" in md


def test_a_stepped_sine_record_one_sample_short_leaves_the_last_segment_out() -> None:
    """At 500 Hz the 40 Hz window ends at 19.7442 s and its last sample is 19.744 s: a record
    that stops one sample earlier (19.742 s) lacks it, so the segment is not measured."""
    m = get_manoeuvre("frequency_response")
    t = m.time_grid(2e-3)[:-1]
    assert t[-1] == pytest.approx(19.742)
    r = m.reference_nm(t)
    figs = {f.name: f for f in evaluate(m.name, t, r, r)}
    assert figs["bandwidth_hz"].value == 35.0


def test_an_amplitude_window_of_fewer_than_8_samples_is_refused() -> None:
    t = np.arange(0.0, 1.0, 0.01)
    r = np.sin(2 * math.pi * 10.0 * t)
    with pytest.raises(EvaluationError, match=r"fewer than 8 samples in the 10.0 Hz window"):
        amplitude_ratios(t, r, r, [(10.0, 0.5, 0.57)])                 # 7 samples
    _, ratio, _ = amplitude_ratios(t, r, r, [(10.0, 0.5, 0.58)])       # 8 samples
    assert ratio[0] == pytest.approx(1.0)


def test_table2_holds_the_papers_targets() -> None:
    """DESIGN.md, Requirements (the paper's Table 2): overshoot <= 0.1 Nm, rise <= 0.1 s,
    settling <= 0.2 s, each of the three sines <= 0.2 Nm, band >= 16 Hz. A wrong bound (or a
    sine left out) would pass a bench that misses, so every entry is checked, not a subset."""
    got = {(q.manoeuvre, q.figure): (q.bound, q.at_most) for q in TABLE2}
    assert got == {
        ("step_1nm", "overshoot_nm"): (0.1, True),
        ("step_1nm", "rise_time_s"): (0.1, True),
        ("step_1nm", "settling_time_s"): (0.2, True),
        ("sine_0.2hz", "sine_max_deviation_nm"): (0.2, True),
        ("sine_1hz", "sine_max_deviation_nm"): (0.2, True),
        ("sine_3hz", "sine_max_deviation_nm"): (0.2, True),
        ("frequency_response", "bandwidth_hz"): (16.0, False),
    }
    # and the verdict follows them: a first-order step with tau = 0.045 s rises in
    # tau ln 10 = 0.1036 s (> 0.1 s: FAIL) and settles in tau ln 20 = 0.135 s (pass)
    t, ref, y = first_order_step(0.045)
    assert [f.passed for f in evaluate("step_1nm", t, ref, y)] == [True, False, True]


def test_rise_counts_from_the_last_torque_before_the_step_not_the_first() -> None:
    """A torque that sat at 0.2 Nm (a disturbance) and was back at 0 Nm before the step,
    then a first-order lag to 1 Nm: it starts the step from 0 Nm, so it has covered 90 % at
    tau ln 10. Measured from the record's first sample (0.2 Nm) it would need 1.1 Nm."""
    tau = 0.02
    t, ref, _ = first_order_step(tau)
    y = np.where(t >= 0.1, 1.0 - np.exp(-(t - 0.1) / tau), np.where(t < 0.05, 0.2, 0.0))
    fig = step_figures(t, ref, y, 0.1)
    assert fig["rise_time_s"] == pytest.approx(tau * math.log(10), abs=2e-6)


def test_a_torque_that_reaches_90_percent_and_holds_there_has_risen() -> None:
    """Rise is to the first instant the torque *reaches* 90 % (DESIGN.md): a torque ramping
    to exactly 0.9 Nm at 0.15 s and holding there until 0.3 s rose in 0.05 s, not when it
    first exceeds 0.9 Nm (0.3 s)."""
    t = np.arange(0, 3001) * DT
    ref = (t >= 0.1).astype(float)
    ramp = np.clip((t - 0.1) / 0.05, 0.0, 1.0) * 0.9
    y = np.where(t < 0.15 - DT / 2, ramp, np.where(t < 0.3, 0.9, 1.0))
    fig = step_figures(t, ref, y, 0.1)
    assert fig["rise_time_s"] == pytest.approx(0.05, abs=1e-9)


def test_an_error_on_the_band_edge_is_within_it() -> None:
    """'Stays within +-band' includes the edge: a torque that stops at exactly 0.75 Nm of a
    1 Nm step is settled in a 25 % band (exact in binary) from when it gets there, tau ln 4
    (to the next sample), not 'never'."""
    tau = 0.02
    t, ref, _ = first_order_step(tau)
    y = np.minimum(np.where(t >= 0.1, 1.0 - np.exp(-(t - 0.1) / tau), 0.0), 0.75)
    fig = step_figures(t, ref, y, 0.1, band_fraction=0.25)
    assert fig["settling_time_s"] == pytest.approx(tau * math.log(4), abs=DT)


def test_sine_steering_rms_is_of_the_error_after_the_first_period() -> None:
    """An error of 0.2 sin(2 pi 0.5 t) on the sine steering: after the first period (2 s) to
    the end (4 s) a whole period remains, max 0.2 Nm and RMS 0.2 / sqrt(2) (the mean of |e|
    would be 0.4 / pi = 0.127)."""
    m = get_manoeuvre("sine_steering_0.5hz_80kph")
    t = m.time_grid(1e-3)
    r = m.reference_nm(t)
    e = 0.2 * np.sin(2 * math.pi * 0.5 * t)
    figs = {f.name: f.value for f in evaluate(m.name, t, r, r - e)}
    assert figs["max_deviation_nm"] == pytest.approx(0.2, abs=1e-9)
    assert figs["rms_deviation_nm"] == pytest.approx(0.2 / math.sqrt(2), rel=1e-3)


def test_all_passed_ignores_figures_without_a_target_but_not_a_miss() -> None:
    """Disturbance figures have no target (passed None): they pass nothing and fail nothing;
    a step with tau = 0.045 s misses the 0.1 s rise time (tau ln 10 = 0.104 s)."""
    m = get_manoeuvre("rack_force_500n")
    t = m.time_grid(1e-3)
    y = np.where(t >= 0.1, 0.3 * np.exp(-(t - 0.1) / 0.02), 0.0)
    disturbance = evaluate(m.name, t, m.reference_nm(t), y)
    assert all_passed(disturbance)
    good = evaluate("step_1nm", *first_order_step(0.02))
    assert all_passed(disturbance + good)
    assert not all_passed(disturbance + evaluate("step_1nm", *first_order_step(0.045)))


@pytest.mark.parametrize(("name", "f_hz"), [("sine_0.2hz", 0.2), ("sine_3hz", 3.0)])
def test_each_sine_skips_its_own_first_period(name: str, f_hz: float) -> None:
    """The first period is 1/f of the manoeuvre's own frequency: 5 s at 0.2 Hz, 0.333 s at
    3 Hz. A 0.5 Nm start-up error that ends just before the first period is over is not
    counted; a 0.15 Nm error just after it is; 0.03 Nm elsewhere."""
    m = get_manoeuvre(name)
    t = m.time_grid(1e-3)
    r = m.reference_nm(t)
    period = 1.0 / f_hz
    e = np.where(t < 0.9 * period, 0.5,
                 np.where((t >= 1.1 * period) & (t < 1.2 * period), 0.15, 0.03))
    (fig,) = evaluate(name, t, r, r + e)
    assert fig.value == pytest.approx(0.15)
    assert fig.passed


@pytest.mark.parametrize("name", ["rack_force_500n", "steer_step_20deg"])
def test_disturbance_recovery_counts_from_the_onset_at_0_1_s(name: str) -> None:
    """Both disturbances start at 0.1 s: a 0.3 Nm deviation decaying with tau = 20 ms
    recovers into 0.05 Nm at tau ln 6 = 35.8 ms after the onset (not 135.8 ms from t = 0);
    a 0.4 Nm offset before the onset is not the disturbance's peak."""
    tau = 0.02
    m = get_manoeuvre(name)
    t = m.time_grid(1e-3)
    y = np.where(t >= 0.1, 0.3 * np.exp(-(t - 0.1) / tau), 0.4)
    figs = {f.name: f.value for f in evaluate(name, t, m.reference_nm(t), y)}
    assert figs["peak_deviation_nm"] == pytest.approx(0.3)
    assert figs["recovery_time_s"] == pytest.approx(tau * math.log(6), abs=2e-5)


def test_a_repeated_instant_and_a_flat_reference_are_refused() -> None:
    """Two samples at one instant (a time base that stalled) are not 'strictly increasing';
    a reference that never steps has no step to rise to: without the check a flat record
    would rise in 0 s and settle at once, a pass for a run whose step never came."""
    t = np.arange(0.0, 0.6, 1e-3)
    ref = (t >= 0.1).astype(float)
    stalled = t.copy()
    stalled[300] = stalled[299]
    with pytest.raises(EvaluationError, match="strictly increasing"):
        step_figures(stalled, ref, ref, 0.1)
    with pytest.raises(EvaluationError, match="does not step"):
        step_figures(t, np.zeros_like(t), np.zeros_like(t), 0.1)


def test_the_amplitude_ratio_extremes_are_over_all_frequencies() -> None:
    """A torque of amplitude 1 / (1 + 0.004 f) at each stepped-sine frequency f (in phase):
    every ratio is inside 1 +- 0.2 (band beyond 40 Hz), the largest 1/1.004 at 1 Hz, the
    smallest 1/1.16 at 40 Hz, the last frequency (not the first)."""
    m = get_manoeuvre("frequency_response")
    t = m.time_grid(2e-4)
    r = m.reference_nm(t)
    y = np.zeros_like(t)
    for f, t0, _, t1 in m.segments():
        inside = (t >= t0) & (t < t1)
        y[inside] = r[inside] / (1.0 + 0.004 * f)
    figs = {f.name: f.value for f in evaluate(m.name, t, r, y)}
    assert figs["amplitude_ratio_max"] == pytest.approx(1 / 1.004, rel=1e-6)
    assert figs["amplitude_ratio_min"] == pytest.approx(1 / 1.16, rel=1e-6)
    assert figs["bandwidth_hz"] == 40.0


def test_times_count_from_the_step_instant_not_the_first_sample_after_it() -> None:
    """A 1 kHz record whose samples lie 0.4 ms after each millisecond (a HIL log's torque
    frames arrive after the reference's deadline): the step at 0.1 s is first seen at
    0.1004 s, yet a 20 ms lag's rise is tau ln 10, its settling tau ln 20 and a disturbance's
    recovery tau ln 10, all from 0.1 s (up to the linear interpolation between samples, a
    few us). A 1.5 Nm spike before the step is not its overshoot (0: the lag never passes
    1 Nm)."""
    tau = 0.02
    t = np.arange(600) * 1e-3 + 4e-4
    ref = (t >= 0.1).astype(float)
    y = np.where(t >= 0.1, 1.0 - np.exp(-(t - 0.1) / tau), 0.0)
    y[50] = 1.5
    fig = step_figures(t, ref, y, 0.1)
    assert fig["rise_time_s"] == pytest.approx(tau * math.log(10), abs=2e-5)
    assert fig["settling_time_s"] == pytest.approx(tau * math.log(20), abs=2e-5)
    assert fig["overshoot_nm"] == 0.0
    d = np.where(t >= 0.1, 0.5 * np.exp(-(t - 0.1) / tau), 0.0)
    fig = disturbance_figures(t, np.zeros_like(t), d, 0.1)
    assert fig["recovery_time_s"] == pytest.approx(tau * math.log(10), abs=2e-5)


def test_a_nan_figure_prints_as_nan_and_an_infinite_one_as_never() -> None:
    from eps_rt.evaluation import format_value

    assert format_value("rise_time_s", math.nan) == "nan"
    assert format_value("settling_time_s", math.inf) == "never"
