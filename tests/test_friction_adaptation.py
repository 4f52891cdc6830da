"""The level adaptation of the friction compensation (eps_rt.friction_adaptation), at its edges.

tests/test_friction.py has the guard's and the estimator's main behaviour; these are the
cases a hand mutation round (helper-65) found unheld: the documented defaults and upper bounds,
the guard's hysteresis edge, floor and reset, the estimator's exact sampling instant and
value, its upper clip, its sliding edge and its reset. Every expected number is worked out
from the formulas of README "Friction compensation" and the module docstrings.
"""

from __future__ import annotations

import math

import pytest

from eps_rt.errors import ArtifactError
from eps_rt.friction import lowpass_gain, make_compensator
from eps_rt.friction_adaptation import (
    ESTIMATOR_PARAMETERS,
    GUARD_PARAMETERS,
    SAMPLE_LIMIT,
    FrictionLevelEstimator,
    ReversalGuard,
)

DT_S = 1e-3

#: A coulomb_feedforward spec without any adaptation key (the defaults apply).
BARE = {"kind": "coulomb_feedforward", "coulomb_torque_nm": 0.05, "stribeck_torque_nm": 0.0,
        "stribeck_velocity_radps": 2.0, "velocity_scale_radps": 2.0,
        "velocity_deadband_radps": 0.0, "velocity_filter_hz": 0.0,
        "measured_velocity_gain": 1.0, "reference_rate_gain_rad_per_nm": 0.0,
        "reference_rate_filter_hz": 20.0, "error_rate_gain_rad_per_nm": 0.0,
        "error_rate_filter_hz": 20.0, "rotor_torque_nm": 0.0, "rotor_velocity_scale_radps": 2.0,
        "limit_nm": 0.2, "rate_limit_nm_per_s": 500.0}

#: The defaults as README "Friction compensation" lists them (its two tables).
README_DEFAULTS = {
    "adaptation_cut": 0.0, "adaptation_recovery_s": 10.0, "adaptation_floor": 0.0,
    "adaptation_velocity_radps": 2.0, "adaptation_reference_rate_nm_per_s": 0.05,
    "adaptation_credit_max": 2.0, "adaptation_window_s": 0.0, "adaptation_restore": 0.0,
    "estimator_gain": 0.0, "estimator_friction_nm": 1.0, "estimator_inertia_kgm2": 1.0,
    "estimator_torque_gain": 0.0, "estimator_stiffness_nm_per_rad": 0.0,
    "estimator_damping_nms_per_rad": 0.0, "estimator_angle_leak_hz": 0.01,
    "estimator_filter_hz": 20.0, "estimator_delay_samples": 2.0,
    "estimator_sliding_radps": 2.0, "estimator_settle_s": 0.03, "estimator_level_max": 1.0,
}


def test_an_absent_adaptation_key_takes_the_default_the_readme_documents() -> None:
    comp = make_compensator(BARE, DT_S)
    assert {key: comp.parameters[key] for key in README_DEFAULTS} == README_DEFAULTS
    assert set(README_DEFAULTS) == set(GUARD_PARAMETERS) | set(ESTIMATOR_PARAMETERS)
    assert not comp.guard.enabled and not comp.estimator.enabled


@pytest.mark.parametrize(("key", "value", "edge"), [
    ("adaptation_floor", 1.5, "1"),           # a level in [floor, 1]
    ("adaptation_restore", 1.5, "1"),         # a share of the way back to 1
    ("adaptation_credit_max", 17, "16"),
    ("estimator_gain", 1.5, "1"),             # a share of each sample
    ("estimator_level_max", 1.5, "1"),        # the level only lowers the output
    ("estimator_settle_s", 1.5, "1"),
    ("estimator_delay_samples", 9, "8"),
])
def test_an_adaptation_value_above_its_upper_bound_is_refused(key, value, edge) -> None:
    """A floor, restore, level_max or gain above 1 would let the level raise the output above
    the artifact's own compensation (or make the estimate overshoot); each is refused with one
    line naming the key, and the bound itself is accepted."""
    with pytest.raises(ArtifactError, match=rf"'{key}' must be <= {edge}, got {value}$"):
        make_compensator({**BARE, key: value}, DT_S)
    assert make_compensator({**BARE, key: float(edge)}, DT_S).parameters[key] == float(edge)


def _guard(**values) -> ReversalGuard:
    """A guard at its defaults with cut 0.5, recovery negligible (1e6 s), a 0.1 s window."""
    v = {key: entry[0] for key, entry in GUARD_PARAMETERS.items()}
    v.update({"adaptation_cut": 0.5, "adaptation_recovery_s": 1e6,
              "adaptation_window_s": 0.1, **values})
    return ReversalGuard(v, DT_S)


def test_a_reference_rate_at_its_hysteresis_stands() -> None:
    """|rate| = h_r is no reference move (a move is |rate| > h_r), so it stands: a velocity
    reversal then is cut in its own sample, not 100 samples (the window) later."""
    guard = _guard()
    h_r = GUARD_PARAMETERS["adaptation_reference_rate_nm_per_s"][0]
    guard.update(3.0, h_r)                     # sets the velocity direction
    guard.update(-3.0, h_r)                    # reverses with the reference at its edge
    assert (guard.cuts, guard.debt) == (1, 0)
    assert guard.level == pytest.approx(0.5, rel=1e-5)


def test_the_first_reference_direction_banks_no_credit() -> None:
    """The first move of the reference only sets its direction (a reversal needs a previous
    direction), so the velocity reversal after it, with the reference standing, is cut."""
    guard = _guard()
    guard.update(0.0, 1.0)                     # the reference starts to move: no reversal
    assert guard.credit == 0
    guard.update(3.0, 0.0)
    guard.update(-3.0, 0.0)
    assert guard.cuts == 1


def test_a_cut_after_the_window_respects_the_floor() -> None:
    """Two unexplained reversals while the reference keeps rising are cut together when the
    window ends: 1 x 0.5 x 0.5 = 0.25, held at the floor 0.4."""
    guard = _guard(adaptation_floor=0.4)
    for w in [3.0] * 10 + [-3.0] * 10 + [3.0] * 100:
        guard.update(w, 1.0)
    assert guard.cuts == 2
    assert 0.4 <= guard.level < 0.4 + 1e-6     # recovery of 1e6 s: a few 1e-7 at most


def test_reset_forgets_credit_debt_and_the_directions() -> None:
    """After reset the guard is the artifact's: no credit (the next standing reversal is cut),
    no debt, no direction (the first excursion of either signal is no reversal)."""
    guard = _guard(adaptation_credit_max=2)
    for rate in (1.0, -1.0, 1.0):              # two reversals of the reference: 2 credits
        guard.update(0.0, rate)
    assert guard.credit == 2
    guard.reset()
    assert (guard.level, guard.credit, guard.debt, guard.cuts) == (1.0, 0, 0, 0)
    guard.update(3.0, 0.0)                     # the first velocity direction
    guard.update(-3.0, 0.0)                    # reversal, the reference standing, no credit
    assert guard.cuts == 1 and guard.level == pytest.approx(0.5, rel=1e-5)
    guard.update(3.0, 1.0)                     # reversal, the reference moving: a debt
    assert guard.debt == 1
    guard.reset()                              # velocity last +, reference last +
    assert (guard.level, guard.credit, guard.debt, guard.cuts) == (1.0, 0, 0, 0)
    guard.update(-3.0, 0.0)                    # first velocity direction after reset
    assert guard.cuts == 0 and guard.debt == 0
    guard.update(0.0, -1.0)                    # first reference direction after reset
    assert guard.credit == 0
    for _ in range(200):                       # no debt left whose window could expire
        guard.update(-3.0, -1.0)
    assert guard.cuts == 0 and guard.level == pytest.approx(1.0, abs=1e-6)


def _estimator(**values) -> FrictionLevelEstimator:
    """Residual = k_T T (k_T = 1, J negligible, no c, b), 20 Hz filter, T_nom 0.1 Nm."""
    v = {key: entry[0] for key, entry in ESTIMATOR_PARAMETERS.items()}
    v.update({"estimator_gain": 0.5, "estimator_friction_nm": 0.1,
              "estimator_inertia_kgm2": 1e-9, "estimator_torque_gain": 1.0,
              "estimator_delay_samples": 1, **values})
    return FrictionLevelEstimator(v, DT_S)


def test_the_sample_is_taken_settle_s_after_the_reversal_with_the_last_sliding_residual() -> None:
    """Sliding at +5 rad/s for 100 samples with a residual of +0.1 Nm, 10 samples stopped
    (residual 0), then -5 rad/s with -0.1 Nm. With q = 1 - a (a the 20 Hz gain): the last
    sliding residual F_before = 0.1 (1 - q^100) (sample 99, not the decayed one of the stop);
    the reversal is seen at sample 110 and sampled settle_s = 30 samples later, at sample 140,
    after 31 updates towards -0.1: F_after = -0.1 + (F_before q^10 + 0.1) q^31. The sample is
    (F_before - F_after) (+1) / (2 x 0.1) and the estimate 1 + 0.5 (sample - 1)."""
    est = _estimator()
    samples = []
    for torque, w in [(0.1, 5.0)] * 100 + [(0.0, 0.0)] * 10 + [(-0.1, -5.0)] * 60:
        est.update(torque, w)
        samples.append(est.samples)
    assert samples.index(1) == 140 and est.samples == 1
    q = 1.0 - lowpass_gain(20.0, DT_S)
    before = 0.1 * (1.0 - q ** 100)
    after = -0.1 + (before * q ** 10 + 0.1) * q ** 31
    sample = (before - after) / 0.2
    # J = 1e-9 kgm2 adds J dw / dt = 5e-6 Nm residual pulses at the speed changes: < 1e-6
    assert est.estimate == pytest.approx(1.0 + 0.5 * (sample - 1.0), rel=1e-6)


def test_a_positive_glitch_is_clipped_to_the_sample_limit_too() -> None:
    """A 100 Nm residual while sliding forward, 0 after the reversal: the sample (F_before -
    F_after) / (2 T_nom) is about +500, clipped to +SAMPLE_LIMIT; with gain 1 the estimate is
    10 and the level level_max (1), not 500."""
    est = _estimator(estimator_gain=1.0)
    for torque, w in [(100.0, 5.0)] * 100 + [(0.0, -5.0)] * 100:
        est.update(torque, w)
    assert est.samples == 1
    assert est.estimate == SAMPLE_LIMIT and est.level == 1.0


def test_a_rotor_at_the_sliding_speed_does_not_slide() -> None:
    """Sliding means faster than sliding_radps (2 rad/s): -2 rad/s exactly after +5 is no
    reversal, so no sample; -2.5 is one."""
    est = _estimator()
    for w in [5.0] * 100 + [-2.0] * 100:
        est.update(0.0, w)
    assert est.samples == 0
    for _ in range(100):
        est.update(0.0, -2.5)
    assert est.samples == 1


def test_a_rotor_at_rest_gives_no_sample() -> None:
    """Standing still from the start is no reversal: no sample, the estimate stays 1."""
    est = _estimator()
    for _ in range(200):
        est.update(0.05, 0.0)
    assert (est.samples, est.estimate) == (0, 1.0)


def test_reset_forgets_the_estimate_a_pending_reversal_and_the_direction() -> None:
    """After reset the estimator is the artifact's: estimate 1, no direction (a first sliding
    is no reversal), no pending reversal, angle, speed and command history at 0."""
    est = _estimator(estimator_stiffness_nm_per_rad=1.0)
    for torque, w in [(0.1, 5.0)] * 100 + [(-0.1, -5.0)] * 100 + [(0.1, 5.0)] * 10:
        est.update(torque, w)
        est.record_command(0.3)
    assert est.samples == 1 and est.estimate != 1.0      # and a reversal pending (sample 200)
    est.reset()
    assert (est.estimate, est.samples, est.friction_nm) == (1.0, 0, 0.0)
    for _ in range(40):
        est.update(0.0, 0.0)                   # at rest: the pending reversal was forgotten
    for _ in range(40):
        est.update(0.0, -5.0)                  # the first sliding after reset: no reversal
    assert est.samples == 0 and est.estimate == 1.0
    for _ in range(40):
        est.update(0.0, 5.0)                   # the first reversal after reset
    assert est.samples == 1
    est.reset()
    est.update(0.0, 2.5)                       # first sample: theta = leak 2.5 dt, w' = 2.5 / dt
    wdt = 2 * math.pi * 0.01 * DT_S
    theta = 2.5 * DT_S / (1.0 + wdt)
    residual = 0.0 - 1.0 * theta - 1e-9 * 2.5 / DT_S   # u = 0 (history empty), T = 0
    assert est.friction_nm == pytest.approx(lowpass_gain(20.0, DT_S) * residual, rel=1e-12)
