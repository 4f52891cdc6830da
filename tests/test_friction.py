"""Friction compensators (eps_rt.friction) and their design from the parameter set."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bench_sim.params import load_params
from controllers.friction_design import (
    coulomb_torque_at_rotor_nm,
    design_friction_compensation,
    load_settings,
    reference_rate_gain_rad_per_nm,
)
from eps_rt.artifact import parse_artifact
from eps_rt.errors import ArtifactError, DesignError
from eps_rt.friction import CoulombFeedforward, DisturbanceObserver, make_compensator, smooth_sign

DT_S = 1e-3

COULOMB = {"kind": "coulomb_feedforward", "coulomb_torque_nm": 0.05,
           "stribeck_torque_nm": 0.02, "stribeck_velocity_radps": 2.0,
           "rotor_torque_nm": 0.01, "rotor_velocity_scale_radps": 2.0,
           "velocity_scale_radps": 30.0, "velocity_deadband_radps": 1.0,
           "measured_velocity_gain": 1.0, "error_rate_gain_rad_per_nm": 0.13,
           "error_rate_filter_hz": 50.0,
           "velocity_filter_hz": 0.0, "reference_rate_gain_rad_per_nm": -1.24,
           "reference_rate_filter_hz": 20.0, "limit_nm": 0.2, "rate_limit_nm_per_s": 500.0}
OBSERVER = {"kind": "disturbance_observer", "inertia_kgm2": 2.4e-4, "torque_gain": 0.051,
            "stiffness_nm_per_rad": 0.013, "damping_nms_per_rad": 9.5e-4,
            "angle_leak_hz": 0.2, "filter_hz": 30.0, "delay_samples": 2, "limit_nm": 0.2,
            "rate_limit_nm_per_s": 500.0}

GUARDED = {**COULOMB, "adaptation_cut": 0.7, "adaptation_recovery_s": 30.0,
           "adaptation_floor": 0.1, "adaptation_velocity_radps": 1.0,
           "adaptation_reference_rate_nm_per_s": 0.05, "adaptation_credit_max": 2,
           "adaptation_window_s": 0.1}
ESTIMATED = {**GUARDED, "estimator_gain": 0.5, "estimator_friction_nm": 0.1,
             "estimator_inertia_kgm2": 2.4e-4, "estimator_torque_gain": 0.051,
             "estimator_stiffness_nm_per_rad": 0.013, "estimator_damping_nms_per_rad": 9.5e-4,
             "estimator_delay_samples": 2, "estimator_settle_s": 0.05}
#: Coulomb torque on the velocity estimate only: f = T_c level sgn_s(w / w_s) for a constant
#: reference, so the guard's level can be read from the output.
PLAIN = {**COULOMB, "stribeck_torque_nm": 0.0, "rotor_torque_nm": 0.0,
         "velocity_deadband_radps": 0.0, "error_rate_gain_rad_per_nm": 0.0,
         "reference_rate_gain_rad_per_nm": 0.0, "velocity_scale_radps": 2.0,
         "adaptation_cut": 0.7, "adaptation_recovery_s": 30.0, "adaptation_window_s": 0.1}

anything = st.one_of(st.floats(allow_nan=True, allow_infinity=True),
                     st.floats(-1e6, 1e6), st.sampled_from([0.0, -0.0, 1e308, -1e308]))


@settings(max_examples=60, deadline=None)
@given(st.sampled_from([COULOMB, GUARDED, ESTIMATED, OBSERVER]),
       st.lists(st.tuples(anything, anything, anything, anything), min_size=1, max_size=40))
def test_output_within_own_limits_for_any_input(spec, inputs):
    comp = make_compensator(spec, DT_S)
    limit, step = spec["limit_nm"], spec["rate_limit_nm_per_s"] * DT_S
    previous = 0.0
    for r, t, w, u in inputs:
        f = comp.step(r, t, w, u)
        if math.isnan(f):  # a non-finite input: the executor's safe hold, state untouched
            continue
        assert -limit <= f <= limit
        assert abs(f - previous) <= step * (1 + 1e-12)
        previous = f
        if spec is not COULOMB and spec is not OBSERVER:  # the levels stay in their bounds
            assert spec["adaptation_floor"] <= comp.guard.level <= 1.0
            assert 0.0 <= comp.estimator.level <= 1.0
    # whatever came before, ordinary inputs give an ordinary output again (no state poisoned)
    for _ in range(3):
        f = comp.step(0.5, 0.4, 3.0, 0.1)
    assert math.isfinite(f)


def test_coulomb_direction_and_amplitude():
    comp = make_compensator(COULOMB, DT_S)
    # steady rotor motion far above the smooth-sign width, constant reference
    for _ in range(100):
        f = comp.step(0.0, 0.0, 300.0, 0.0)
    expected = ((0.05 + 0.02 / (1 + (300 / 2.0) ** 2)) * smooth_sign((300 - 1.0) / 30.0)
                + 0.01 * smooth_sign(300 / 2.0))
    assert f == pytest.approx(expected, rel=1e-12)
    comp.reset()
    for _ in range(100):
        f = comp.step(0.0, 0.0, -300.0, 0.0)
    assert f == pytest.approx(-expected, rel=1e-12)


def test_reference_and_error_rate_predict_direction_while_stuck():
    """Rotor at rest, reference rising, torque not following: both terms push towards -x."""
    comp = make_compensator(COULOMB, DT_S)
    for k in range(200):
        f = comp.step(0.01 * k, 0.0, 0.0, 0.0)  # 10 Nm/s
    # w_hat -> -1.24 * 10 (reference rate) + 0.13 * (0 - 10) (error rate) rad/s once the
    # 20 Hz and 50 Hz filters have settled
    assert comp.velocity_estimate_radps == pytest.approx(-13.7, rel=1e-6)
    amplitude = 0.05 + 0.02 / (1 + (13.7 / 2.0) ** 2)
    assert f == pytest.approx(amplitude * smooth_sign((-13.7 + 1.0) / 30.0), rel=1e-6)  # w = 0


def test_smooth_sign():
    assert smooth_sign(0.0) == 0.0
    assert smooth_sign(3.0) == pytest.approx(3 / math.sqrt(10))
    assert smooth_sign(1e300) == 1.0 and smooth_sign(-1e300) == -1.0
    xs = np.linspace(-50, 50, 1001)
    ys = [smooth_sign(x) for x in xs]
    assert all(b >= a for a, b in itertools.pairwise(ys))


def test_replay_is_bit_exact():
    rng = np.random.default_rng(3)
    data = rng.normal(size=(500, 4))
    data[:, 2] *= 5.0  # rotor velocity of +-5 rad/s: the guard reverses and cuts
    for spec in (COULOMB, GUARDED, ESTIMATED, OBSERVER):
        a, b = make_compensator(spec, DT_S), make_compensator(spec, DT_S)
        out_a = [a.step(*row) for row in data.tolist()]
        b.step(1.0, 2.0, 3.0, 4.0)
        b.reset()
        out_b = [b.step(*row) for row in data.tolist()]
        assert out_a == out_b


def test_observer_estimates_a_constant_rotor_torque():
    """The model's own motion with an unknown constant torque d: the estimate converges to -d."""
    spec = dict(OBSERVER, stiffness_nm_per_rad=0.0, damping_nms_per_rad=0.0, delay_samples=0,
                limit_nm=0.5)
    comp = DisturbanceObserver(spec, DT_S)
    j, d, w, f = spec["inertia_kgm2"], 0.03, 0.0, 0.0
    for _ in range(400):
        f = comp.step(0.0, 0.0, w, 0.0)
        w += DT_S * (f + d) / j  # J w' = u + d, u = the compensation (u_lti = 0)
    assert f == pytest.approx(-d, rel=1e-3)


@pytest.mark.parametrize(("change", "message"), [
    ({"limit_nm": 0.0}, "'limit_nm' must be > 0"),
    ({"velocity_scale_radps": -1.0}, "'velocity_scale_radps' must be > 0"),
    ({"coulomb_torque_nm": math.nan}, "'coulomb_torque_nm' must be a finite number"),
    ({"coulomb_torque_nm": "0.1"}, "'coulomb_torque_nm' must be a finite number"),
    ({"coulomb_torque_nm": True}, "'coulomb_torque_nm' must be a finite number"),
    ({"coulomb_torque_nm": 0.3}, "exceeds limit_nm"),
    ({"rotor_torque_nm": 0.15}, "exceeds limit_nm"),
    ({"reference_rate_filter_hz": 600.0}, "below Nyquist"),
    ({"gain": 1.0}, "unknown key 'gain'"),
])
def test_coulomb_spec_errors(change, message):
    with pytest.raises(ArtifactError, match=message) as info:
        make_compensator({**COULOMB, **change}, DT_S)
    assert "\n" not in str(info.value)


def test_missing_key_and_unknown_kind():
    spec = dict(COULOMB)
    del spec["rate_limit_nm_per_s"]
    with pytest.raises(ArtifactError, match="missing 'rate_limit_nm_per_s'"):
        make_compensator(spec, DT_S)
    with pytest.raises(ArtifactError, match="unsupported friction_compensation kind 'lugre'"):
        make_compensator({"kind": "lugre"}, DT_S)
    with pytest.raises(ArtifactError, match="'delay_samples' must be an integer"):
        make_compensator({**OBSERVER, "delay_samples": 1.5}, DT_S)


def test_artifact_with_bad_compensation_is_refused():
    doc = ('{"format": "eps-rt-controller/1", "name": "k", "dt": 0.001,'
           ' "inputs": ["torque_ref_nm", "torque_nm", "rotor_velocity_radps"],'
           ' "outputs": ["motor_torque_nm"], "A": [], "B": [], "C": [[]],'
           ' "D": [[0.0, 0.0, 0.0]], "design": {},'
           ' "friction_compensation": {"kind": "coulomb_feedforward", "limit_nm": 1.0}}')
    with pytest.raises(ArtifactError, match="missing 'coulomb_torque_nm'"):
        parse_artifact(doc.encode())


def test_design_takes_physics_from_the_parameter_set():
    p = load_params()
    # hand calculation from eps_default.toml: 0.02 + 0.01/2.75 + 200/(897.60*2.75)
    assert coulomb_torque_at_rotor_nm(p) == pytest.approx(0.02 + 0.01 / 2.75
                                                          + 200 / (897.60 * 2.75), rel=1e-9)
    # -897.60*2.75*(1/20 + 1/76)/125.66
    assert reference_rate_gain_rad_per_nm(p) == pytest.approx(-1.2406, rel=1e-4)
    doc = ('{"format": "eps-rt-controller/1", "name": "k", "dt": 0.001,'
           ' "inputs": ["torque_ref_nm", "torque_nm", "rotor_velocity_radps"],'
           ' "outputs": ["motor_torque_nm"], "A": [], "B": [], "C": [[]],'
           ' "D": [[0.0, 0.0, 0.0]], "design": {}}')
    artifact = parse_artifact(doc.encode())
    settings_doc = load_settings()
    spec = design_friction_compensation(p, artifact, settings_doc)
    table = settings_doc["coulomb_feedforward"]
    # the filtered path carries the listed elements; rack alone: 200 / (897.60 * 2.75) Nm
    assert coulomb_torque_at_rotor_nm(p, ("rack",)) == pytest.approx(200 / (897.60 * 2.75))
    assert spec["coulomb_torque_nm"] == pytest.approx(
        table["coulomb_fraction"] * coulomb_torque_at_rotor_nm(p, tuple(table["elements"])))
    assert spec["rotor_torque_nm"] == pytest.approx(
        table["rotor_fraction"] * (0.02 + 0.01 / 2.75))
    assert spec["error_rate_gain_rad_per_nm"] == pytest.approx(
        table["error_rate_weight"] * 897.60 * 2.75 / (76.0 * 125.66))
    assert isinstance(make_compensator(spec, 1e-3), CoulombFeedforward)
    with pytest.raises(DesignError, match="unknown element 'column'"):
        coulomb_torque_at_rotor_nm(p, ("column",))


def test_rotor_path_follows_the_raw_velocity():
    """The rotor part uses the unfiltered velocity: it flips in the sample the rotor does."""
    spec = dict(COULOMB, coulomb_torque_nm=0.0, stribeck_torque_nm=0.0, rotor_torque_nm=0.02,
                rotor_velocity_scale_radps=0.01, velocity_filter_hz=10.0)
    comp = make_compensator(spec, DT_S)
    for _ in range(50):
        f = comp.step(0.0, 0.0, 5.0, 0.0)
    assert f == pytest.approx(0.02 * smooth_sign(500.0))
    assert comp.step(0.0, 0.0, -5.0, 0.0) == pytest.approx(-0.02 * smooth_sign(500.0))


def test_default_and_compensated_artifacts_load():
    """DEFAULT names a loadable artifact; the compensated one is its base plus the spec."""
    from eps_rt.artifact import load_artifact
    from eps_rt.resources import artifacts_dir

    folder = artifacts_dir()
    default = (folder / "DEFAULT").read_text().strip()
    assert default in ("hinf_modified", "hinf_modified_fc")
    load_artifact(default)
    comp = load_artifact("hinf_modified_fc")
    spec = comp.friction_compensation
    assert spec["kind"] == "coulomb_feedforward"
    assert isinstance(make_compensator(spec, comp.dt_s), CoulombFeedforward)
    assert comp.design["friction_compensation_of"]["artifact"] == "hinf_modified"


def test_choose_default_refuses_a_stale_compensated_artifact(tmp_path):
    from controllers.friction_design import choose_default
    from eps_rt.artifact import write_artifact

    def lti(name, gain, **extra):
        write_artifact(tmp_path / f"{name}.json", name=name, dt_s=1e-3, A=[], B=[], C=[[]],
                       D=[[-gain, gain, 0.0]], design={"method": "test"}, **extra)

    lti("hinf_modified", 0.01)
    lti("hinf_modified_fc", 0.01, friction_compensation=COULOMB)  # no provenance: stale
    with pytest.raises(DesignError, match="built from another hinf_modified"):
        choose_default(tmp_path)
    assert not (tmp_path / "DEFAULT").exists()



def _rule_rows(candidate_misses):
    """Sweep rows of a base that misses 3 Hz and the band everywhere, and of a candidate."""
    base = {"misses": ["sine_3hz:sine_max_deviation_nm", "frequency_response:bandwidth_hz"],
            "discontinuity_nm": 0.067}
    rows = {}
    for model in ("nonlinear", "detailed"):
        for lv in (0.5, 1.0, 1.5):
            rows[("base", model, lv)] = base
            rows[("cand", model, lv)] = {"misses": candidate_misses.get((model, lv), [
                "sine_3hz:sine_max_deviation_nm"]), "discontinuity_nm": 0.033}
    return rows


@pytest.mark.parametrize(("change", "failed"), [
    ({}, set()),
    ({("nonlinear", 1.0): ["sine_3hz:sine_max_deviation_nm",
                           "frequency_response:bandwidth_hz"]}, {"gains"}),
    ({("nonlinear", 1.0): ["step_1nm:overshoot_nm"]}, {"keeps"}),
    ({("nonlinear", 0.5): ["a", "b", "c"]}, {"robust"}),
    ({("detailed", 1.5): ["sine_1hz:sine_max_deviation_nm"]}, {"detailed"}),
])
def test_default_rule_names_each_failed_check(change, failed):
    """The rule of choose_default: better only when every check holds; each check by name."""
    from controllers.friction_design import default_rule

    checks = default_rule(_rule_rows(change), "base", "cand")
    assert {name for name, ok in checks.items() if not ok} == failed
    rows = _rule_rows({})
    rows[("cand", "nonlinear", 1.0)] = {**rows[("cand", "nonlinear", 1.0)],
                                        "discontinuity_nm": 0.068}
    assert not default_rule(rows, "base", "cand")["bump"]

def test_reference_prefilter_leaves_the_feedback_and_its_poles_alone():
    """The prefilter of build_compensated acts on torque_ref_nm only: the folded controller's
    response to (torque, rotor velocity) is the base's, its steady state to a constant
    reference is the base's (unit DC gain), and its new poles are the prefilter's."""
    import control as ct

    from controllers.friction_design import fold_reference_prefilter
    from eps_rt.artifact import load_artifact

    base = load_artifact("hinf_modified")
    table = {"kind": "pt2", "f_hz": 40.0, "zeta": 0.8}
    A, B, C, D = fold_reference_prefilter(base.A, base.B, base.C, base.D, table, base.dt_s, "t")
    n = base.order
    folded = ct.ss(A, B, C, D, base.dt_s)
    plain = ct.ss(base.A, base.B, base.C, base.D, base.dt_s)
    for f_hz in (0.5, 5.0, 50.0):
        z = np.exp(2j * math.pi * f_hz * base.dt_s)
        # feedback columns identical at every frequency
        assert np.allclose(folded(z)[0, 1:], plain(z)[0, 1:], rtol=1e-9)
    # the reference column at 40 Hz is the base's times a second order at its corner:
    # |Q| = 1 / (2 zeta) = 0.625 (Tustin prewarping aside, within 2 %)
    z40 = np.exp(2j * math.pi * 40.0 * base.dt_s)
    assert abs(folded(z40)[0, 0] / plain(z40)[0, 0]) == pytest.approx(0.625, rel=0.02)
    # near DC the reference path is the base's
    z0 = np.exp(2j * math.pi * 0.01 * base.dt_s)
    assert folded(z0)[0, 0] / plain(z0)[0, 0] == pytest.approx(1.0, abs=1e-3)
    new = np.linalg.eigvals(A[n:, n:])
    assert new.size == 2 and np.all(np.abs(new) < 1.0)
    with pytest.raises(DesignError, match="unit DC gain"):
        fold_reference_prefilter(base.A, base.B, base.C, base.D,
                                 {"kind": "pt2", "f_hz": 40.0, "gain": 2.0}, base.dt_s, "t")


def _run(comp, refs, velocities):
    return [comp.step(r, 0.0, w, 0.0) for r, w in zip(refs, velocities, strict=True)]


def test_guard_cuts_a_reversal_while_the_reference_stands():
    """Reference constant, rotor +5 then -5 rad/s: one unexplained reversal, level 1 -> 0.3."""
    comp = make_compensator(PLAIN, DT_S)
    out = _run(comp, [0.2] * 100, [5.0] * 50 + [-5.0] * 50)
    full = 0.05 * smooth_sign(5.0 / 2.0)
    assert out[49] == pytest.approx(full, rel=1e-12)  # level 1 before the reversal
    assert comp.guard.cuts == 1
    # cut to 0.3 in the reversal's sample, then 49 samples of recovery towards 1 with a
    # backward-Euler first order of tau = 30 s: 1 - level shrinks by 1 / (1 + dt / tau) each
    recovered = 1.0 - 0.7 * (1.0 / (1.0 + DT_S / 30.0)) ** 49
    assert comp.guard.level == pytest.approx(recovered, rel=1e-9)
    assert out[-1] == pytest.approx(-recovered * full, rel=1e-9)
    comp.reset()
    assert comp.guard.level == 1.0 and comp.guard.cuts == 0


def test_guard_accepts_reversals_the_reference_explains():
    """A 1 Hz reference sine, the rotor reversing 75 deg after each reference peak."""
    t = np.arange(3000) * DT_S
    refs = np.sin(2 * np.pi * t)
    velocities = -5.0 * np.cos(2 * np.pi * t - np.radians(75.0))
    comp = make_compensator(PLAIN, DT_S)
    _run(comp, refs.tolist(), velocities.tolist())
    assert comp.guard.cuts == 0 and comp.guard.level == 1.0


@pytest.mark.parametrize(("window_s", "cuts"), [(0.1, 0), (0.0, 1)])
def test_guard_window_for_a_rotor_that_turns_before_the_reference(window_s, cuts):
    """Sine steering: the rotor reverses 60 ms before the reference. The first reversal waits
    for the reference within the window (later ones find the reference's credit)."""
    t = np.arange(4000) * DT_S
    refs = np.sin(np.pi * t)  # 0.5 Hz
    velocities = -20.0 * np.cos(np.pi * (t + 0.06))
    comp = make_compensator({**PLAIN, "adaptation_window_s": window_s}, DT_S)
    _run(comp, refs.tolist(), velocities.tolist())
    assert comp.guard.cuts == cuts


def test_guard_recovers_and_respects_its_floor():
    comp = make_compensator({**PLAIN, "adaptation_floor": 0.2}, DT_S)
    hunting = [5.0, 5.0, -5.0, -5.0] * 10  # 20 reversals, the reference standing
    _run(comp, [0.0] * 40, hunting)
    assert comp.guard.cuts == 19 and comp.guard.level == pytest.approx(0.2, rel=1e-3)
    _run(comp, [0.0] * 30000, [0.0] * 30000)  # 30 s at rest: one time constant
    assert comp.guard.level == pytest.approx(1.0 - 0.8 * math.exp(-1.0), rel=2e-3)


@pytest.mark.parametrize("restore", [0.0, 0.05, 0.5])
def test_guard_reversals_the_reference_explains_restore_the_level(restore):
    """One unexplained reversal while the reference stands cuts the level to 0.3; then a 1 Hz
    reference sine with the rotor reversing 75 deg after each reference peak: in 3 s the
    reference reverses 6 times (0.25, 0.75, ... 2.75 s) and the rotor 5 times (0.524, ...
    2.524 s, each spending the credit the reference banked), and each of those 5 restores the
    share ``restore`` of the way back to 1 (the 30 s recovery made negligible here)."""
    comp = make_compensator({**PLAIN, "adaptation_restore": restore,
                             "adaptation_recovery_s": 1e9}, DT_S)
    _run(comp, [0.2] * 100, [5.0] * 50 + [-5.0] * 50)
    assert comp.guard.cuts == 1 and comp.guard.level == pytest.approx(0.3, rel=1e-6)
    t = np.arange(3000) * DT_S
    _run(comp, np.sin(2 * np.pi * t).tolist(),
         (-5.0 * np.cos(2 * np.pi * t - np.radians(75.0))).tolist())
    assert comp.guard.cuts == 1
    assert comp.guard.level == pytest.approx(1.0 - 0.7 * (1.0 - restore) ** 5, rel=1e-6)


def test_guard_off_by_default_and_spec_errors():
    assert not make_compensator(COULOMB, DT_S).guard.enabled
    for change, message in [({"adaptation_cut": 1.5}, "'adaptation_cut' must be <= 1"),
                            ({"adaptation_recovery_s": 0.0}, "'adaptation_recovery_s' must be > 0"),
                            ({"adaptation_credit_max": 1.5}, "must be an integer"),
                            ({"adaptation_window_s": math.inf}, "must be a finite number"),
                            ({"adaptation_gain": 1.0}, "unknown key 'adaptation_gain'")]:
        with pytest.raises(ArtifactError, match=message):
            make_compensator({**PLAIN, **change}, DT_S)


def test_compensated_artifact_carries_the_guard_settings():
    from eps_rt.artifact import load_artifact

    spec = load_artifact("hinf_modified_fc").friction_compensation
    table = load_settings()["coulomb_feedforward"]
    for key in ("adaptation_cut", "adaptation_recovery_s", "adaptation_window_s",
                "adaptation_restore"):
        assert spec[key] == table[key]
    comp = make_compensator(spec, 1e-3)
    assert comp.guard.enabled and comp.estimator.enabled == (table["estimator_gain"] > 0)


@pytest.mark.parametrize("rho", [0.0, 0.5, 1.5])
def test_estimator_measures_the_friction_level_and_ignores_a_constant_load(rho):
    """A rigid rotor (J w' = u(k-1) - F - load) with Coulomb friction rho T_nom (a tanh of
    0.05 rad/s width) reversing at 2 Hz, under a constant load of 0.8 T_nom that the model
    lacks (the command carries its balance): the torque step at each reversal is 2 rho T_nom,
    so the estimate converges to rho; the level is it clamped to [0, 1]."""
    from eps_rt.friction_adaptation import ESTIMATOR_PARAMETERS, FrictionLevelEstimator

    values = {key: entry[0] for key, entry in ESTIMATOR_PARAMETERS.items()}
    values.update(estimator_gain=0.5, estimator_friction_nm=0.1, estimator_inertia_kgm2=2.4e-4,
                  estimator_delay_samples=1, estimator_settle_s=0.05)
    est = FrictionLevelEstimator(values, DT_S)
    j, load, w = 2.4e-4, 0.08, 0.0
    for k in range(5000):
        est.update(0.0, w)
        u = load + 0.3 * math.cos(4 * math.pi * k * DT_S)
        est.record_command(u)
        w += DT_S * (u - rho * 0.1 * math.tanh(w / 0.05) - load) / j
    assert est.samples >= 15
    assert est.estimate == pytest.approx(rho, abs=0.02)
    assert est.level == max(0.0, min(est.estimate, 1.0))


def test_estimator_off_by_default_and_design_takes_its_physics_from_the_parameter_set():
    from controllers.friction_design import rigid_screw_model_at_rotor

    assert not make_compensator(COULOMB, DT_S).estimator.enabled
    p = load_params()
    doc = load_settings()
    doc["coulomb_feedforward"]["estimator_gain"] = 0.5
    artifact = parse_artifact(b'{"format": "eps-rt-controller/1", "name": "k", "dt": 0.001,'
                              b' "inputs": ["torque_ref_nm", "torque_nm",'
                              b' "rotor_velocity_radps"], "outputs": ["motor_torque_nm"],'
                              b' "A": [], "B": [], "C": [[]], "D": [[0.0, 0.0, 0.0]],'
                              b' "design": {}}')
    spec = design_friction_compensation(p, artifact, doc)
    model = rigid_screw_model_at_rotor(p)
    assert spec["estimator_friction_nm"] == pytest.approx(coulomb_torque_at_rotor_nm(p))
    assert spec["estimator_inertia_kgm2"] == pytest.approx(model["inertia_kgm2"])
    assert spec["estimator_torque_gain"] == pytest.approx(125.66 / (897.60 * 2.75), rel=1e-4)
    assert make_compensator(spec, 1e-3).estimator.enabled
    with pytest.raises(ArtifactError, match="'estimator_delay_samples' must be >= 1"):
        make_compensator({**ESTIMATED, "estimator_delay_samples": 0}, DT_S)


def test_lowpass_gain_is_the_backward_euler_pole() -> None:
    """a = w dt / (1 + w dt): at w dt = 1 (f = 1 / (2 pi dt)) a half, at 0 Hz no filter; a
    constant input after n steps leaves (1 - a)^n of the step, the backward-Euler pole
    1 / (1 + w dt)."""
    from eps_rt.friction import lowpass_gain

    assert lowpass_gain(1.0 / (2 * math.pi * DT_S), DT_S) == pytest.approx(0.5, rel=1e-15)
    assert lowpass_gain(0.0, DT_S) == 1.0
    wdt = 2 * math.pi * 20.0 * DT_S
    a, y = lowpass_gain(20.0, DT_S), 0.0
    for _ in range(10):
        y += a * (1.0 - y)
    assert 1.0 - y == pytest.approx((1.0 / (1.0 + wdt)) ** 10, rel=1e-12)


def test_observer_two_steps_by_hand_with_stiffness_damping_and_leak() -> None:
    """The class docstring's estimate, two samples worked by hand (delay 0: the command of
    the previous sample acts): d_hat = Q[J w' - u + c theta + b w_mid - k_T T], theta the
    leaky trapezoid integral of w. The other observer test has c = b = 0 and no angle, so
    these three terms are held here only."""
    spec = dict(OBSERVER, delay_samples=0, limit_nm=0.5, rate_limit_nm_per_s=1e4)
    comp = DisturbanceObserver(spec, DT_S)
    j, k_t, c, b = 2.4e-4, 0.051, 0.013, 9.5e-4
    leak = 1.0 / (1.0 + 2 * math.pi * 0.2 * DT_S)             # 1 - a of the 0.2 Hz leak
    wq = 2 * math.pi * 30.0 * DT_S
    a = wq / (1.0 + wq)                                       # Q at 30 Hz
    # sample 1: w = 2 rad/s (no previous sample: w' = 0, w_mid = 2), T = 1 Nm, no command yet
    theta1 = 2.0 * DT_S
    d1 = a * (0.0 - 0.0 - k_t * 1.0 + c * theta1 + b * 2.0)
    f1 = comp.step(0.0, 1.0, 2.0, 0.1)                        # u_lti = 0.1 Nm
    assert f1 == pytest.approx(-d1, rel=1e-12)
    # sample 2: w = 3 rad/s: w' = 1000 rad/s^2, w_mid = 2.5; the command was 0.1 + f1
    theta2 = leak * theta1 + 2.5 * DT_S
    raw2 = j * 1.0 / DT_S - (0.1 + f1) - k_t * 1.0 + c * theta2 + b * 2.5
    d2 = d1 + a * (raw2 - d1)
    assert comp.step(0.0, 1.0, 3.0, 0.0) == pytest.approx(-d2, rel=1e-12)


@pytest.mark.parametrize(("spec", "change", "message"), [
    (COULOMB, {"limit_nm": 10.5}, r"'limit_nm' = 10.5 Nm beyond the \+-10 Nm"),
    (OBSERVER, {"delay_samples": 9}, r"'delay_samples' must be an integer 0-8, got 9$"),  # not 9.0
    (COULOMB, {"reference_rate_filter_hz": 500.0}, r"= 500 Hz must be below Nyquist, 500 Hz"),
    (OBSERVER, {"filter_hz": 500.0}, r"'filter_hz' = 500 Hz must be below Nyquist"),
])
def test_spec_bounds_at_their_edges(spec, change, message) -> None:
    """Each bound refused just beyond (or at) its edge; the edge itself accepted: 10 Nm,
    8 samples of delay, a filter just below 500 Hz."""
    with pytest.raises(ArtifactError, match=message):
        make_compensator({**spec, **change}, DT_S)
    edge = {"limit_nm": 10.0, "delay_samples": 8, "reference_rate_filter_hz": 499.9,
            "filter_hz": 499.9}
    key = next(iter(change))
    assert make_compensator({**spec, key: edge[key]}, DT_S).parameters[key] == edge[key]


def _guard(**values):
    """A ReversalGuard at its defaults, cut 0.5, no recovery to speak of, 0.1 s window."""
    from eps_rt.friction_adaptation import GUARD_PARAMETERS, ReversalGuard

    v = {key: entry[0] for key, entry in GUARD_PARAMETERS.items()}
    v.update({"adaptation_cut": 0.5, "adaptation_recovery_s": 1e6,
              "adaptation_window_s": 0.1, **values})
    return ReversalGuard(v, DT_S)


def test_guard_banks_at_most_credit_max_reference_reversals() -> None:
    """credit_max = 2: four reference reversals bank 2 credits, not 4, so of three velocity
    reversals against a standing reference afterwards two are explained and the third cut."""
    guard = _guard(adaptation_credit_max=2)
    for rate in (1.0, -1.0, 1.0, -1.0, 1.0):              # the first sets the direction
        guard.update(0.0, rate)
    assert guard.credit == 2
    for w in (3.0, -3.0, 3.0, -3.0):
        guard.update(w, 0.0)
    assert (guard.credit, guard.cuts) == (0, 1)
    assert guard.level == pytest.approx(0.5, rel=1e-5)


def test_guard_window_runs_from_the_first_unexplained_reversal() -> None:
    """A velocity reversal while the reference moves waits at most window_s (100 samples) for
    a reference reversal; a second one inside that window does not restart it: both are cut
    100 samples after the first (sample 110), not 100 after the second (160)."""
    guard = _guard()
    cuts = []
    for w in [3.0] * 10 + [-3.0] * 50 + [3.0] * 100:     # reversals at samples 10 and 60
        guard.update(w, 1.0)                              # the reference rises throughout
        cuts.append(guard.cuts)
    assert cuts[109] == 0 and cuts[110] == 2
    assert guard.level == pytest.approx(0.25, rel=1e-5)


def _estimator(**values):
    from eps_rt.friction_adaptation import ESTIMATOR_PARAMETERS, FrictionLevelEstimator

    v = {key: entry[0] for key, entry in ESTIMATOR_PARAMETERS.items()}
    v.update({"estimator_gain": 1.0, "estimator_friction_nm": 0.1,
              "estimator_inertia_kgm2": 1e-9, "estimator_torque_gain": 1.0,
              "estimator_delay_samples": 1, **values})
    return FrictionLevelEstimator(v, DT_S)


def test_estimator_clips_a_glitch_to_the_sample_limit() -> None:
    """A residual step of 100 Nm at a reversal (a torque spike, not friction): the sample,
    (F_before - F_after) / (2 T_nom) = about -490, is clipped to -SAMPLE_LIMIT, so with gain 1
    the estimate is -10 (level 0), not -490."""
    from eps_rt.friction_adaptation import SAMPLE_LIMIT

    est = _estimator()
    for _ in range(100):
        est.update(0.0, 5.0)                   # sliding one way, no residual
    for _ in range(100):
        est.update(100.0, -5.0)                # the other way, a 100 Nm residual
    assert est.samples == 1
    assert est.estimate == -SAMPLE_LIMIT and est.level == 0.0


def test_estimator_takes_no_sample_when_the_rotor_stops_before_it_settled() -> None:
    """Reversed, but back below the sliding speed after 10 ms (settle_s is 30 ms): no
    sample, the estimate stays 1; the same reversal sliding on gives one."""
    est = _estimator(estimator_gain=0.5)
    for w, n in ((5.0, 100), (-5.0, 10), (0.0, 100)):
        for _ in range(n):
            est.update(0.0, w)
    assert (est.samples, est.estimate) == (0, 1.0)
    for _ in range(100):
        est.update(0.0, 5.0)                   # reversed again from the -5 rad/s side
    assert est.samples == 1


def test_estimator_takes_a_non_finite_command_as_0() -> None:
    """record_command(NaN) (the executor's safe hold): the command that reaches the rotor one
    sample later counts as 0 Nm, so the residual is the torque term alone, filtered once:
    k_T T a with a the 20 Hz low-pass gain; a NaN there would leave the residual unset."""
    from eps_rt.friction import lowpass_gain

    est = _estimator()
    est.record_command(math.nan)
    est.update(1.0, 0.0)
    assert est.friction_nm == pytest.approx(lowpass_gain(20.0, DT_S), rel=1e-12)


def test_velocity_and_reference_rate_filters_are_first_order_lowpasses() -> None:
    """w_hat = g_w LP(w) + k_ref LP(dr/dt) + k_e LP(d(T - r)/dt), each LP the backward-Euler
    a = w dt / (1 + w dt): a 10 rad/s rotor step through a 10 Hz filter reads a 10, then
    a 10 + a (10 - a 10); a 0.01 Nm reference step (10 Nm/s for one sample) through the 20 Hz
    filter reads k_ref a_r 10, then k_ref (1 - a_r) a_r 10 (the rate is 0 again); a 0.01 Nm
    torque step the same through the error rate's 50 Hz filter, k_e a_e 10."""
    from eps_rt.friction import lowpass_gain

    spec = {**PLAIN, "velocity_filter_hz": 10.0, "adaptation_cut": 0.0}
    comp = make_compensator(spec, DT_S)
    a = lowpass_gain(10.0, DT_S)
    comp.step(0.0, 0.0, 10.0, 0.0)
    assert comp.velocity_estimate_radps == pytest.approx(a * 10.0, rel=1e-12)
    comp.step(0.0, 0.0, 10.0, 0.0)
    assert comp.velocity_estimate_radps == pytest.approx(a * 10 + a * (10 - a * 10), rel=1e-12)
    spec = {**PLAIN, "measured_velocity_gain": 0.0, "reference_rate_gain_rad_per_nm": -1.24,
            "adaptation_cut": 0.0}
    comp = make_compensator(spec, DT_S)
    a_r = lowpass_gain(20.0, DT_S)
    comp.step(0.0, 0.0, 0.0, 0.0)                     # the first sample: no rate yet
    comp.step(0.01, 0.0, 0.0, 0.0)
    assert comp.velocity_estimate_radps == pytest.approx(-1.24 * a_r * 10.0, rel=1e-9)
    comp.step(0.01, 0.0, 0.0, 0.0)
    assert comp.velocity_estimate_radps == pytest.approx(-1.24 * (1 - a_r) * a_r * 10.0,
                                                         rel=1e-9)
    # and the torque error's rate through its 50 Hz filter: T steps by 0.01 Nm, r stands
    spec = {**PLAIN, "measured_velocity_gain": 0.0, "error_rate_gain_rad_per_nm": 0.13,
            "adaptation_cut": 0.0}
    comp = make_compensator(spec, DT_S)
    a_e = lowpass_gain(50.0, DT_S)
    comp.step(0.0, 0.0, 0.0, 0.0)
    comp.step(0.0, 0.01, 0.0, 0.0)
    assert comp.velocity_estimate_radps == pytest.approx(0.13 * a_e * 10.0, rel=1e-9)


def test_the_estimator_sees_the_command_with_the_compensation_in_it() -> None:
    """The estimator's model takes u = u_lti + f (its class docstring): with one sample of
    delay, the second residual is (0.1 Nm + f1) - J w' (w steady, no other terms), so its
    filtered residual is F1 + a (0.1 + f1 - F1), F1 the first sample's a (-J 300 / dt)."""
    spec = {**COULOMB, "estimator_gain": 0.5, "estimator_friction_nm": 0.1,
            "estimator_inertia_kgm2": 2.4e-4, "estimator_delay_samples": 1}
    comp = make_compensator(spec, DT_S)
    a = 2 * math.pi * 20.0 * DT_S / (1 + 2 * math.pi * 20.0 * DT_S)   # estimator_filter_hz
    f1 = comp.step(0.0, 0.0, 300.0, 0.1)
    first = a * (-2.4e-4 * 300.0 / DT_S)
    assert comp.estimator.friction_nm == pytest.approx(first, rel=1e-12)
    assert f1 != 0.0
    comp.step(0.0, 0.0, 300.0, 0.1)
    assert comp.estimator.friction_nm == pytest.approx(first + a * (0.1 + f1 - first),
                                                       rel=1e-12)


# --- cases a hand mutation round (helper-65) found unheld; expected values by hand ----------

#: COULOMB with a rate bound that binds: 10 Nm/s is 0.01 Nm per 1 ms sample (500 Nm/s, the
#: specs' value, is 0.5 Nm per sample, more than the whole +-0.2 Nm range).
SLOW = {**COULOMB, "rate_limit_nm_per_s": 10.0}


def _coulomb_f(w: float) -> float:
    """COULOMB's f for a steady rotor at w (no rates, w_hat = w), README's formula."""
    dz = w - 1.0 if w > 1.0 else w + 1.0 if w < -1.0 else 0.0
    return ((0.05 + 0.02 / (1.0 + (w / 2.0) ** 2)) * (dz / 30.0) / math.sqrt(1.0 + (dz / 30.0) ** 2)
            + 0.01 * (w / 2.0) / math.sqrt(1.0 + (w / 2.0) ** 2))


def test_the_output_moves_by_at_most_the_rate_bound_per_sample() -> None:
    """Rotor at +300 rad/s: f rises 0.01 Nm per sample from 0 to its value (0.0598 Nm) in 6
    samples; at -300 it falls 0.01 per sample to the negative value (12 samples); after reset
    it starts from 0 again."""
    target = _coulomb_f(300.0)
    assert 0.05 < target < 0.06
    comp = make_compensator(SLOW, DT_S)
    up = [comp.step(0.0, 0.0, 300.0, 0.0) for _ in range(8)]
    assert up == pytest.approx([0.01, 0.02, 0.03, 0.04, 0.05, target, target, target],
                               rel=1e-12)
    down = [comp.step(0.0, 0.0, -300.0, 0.0) for _ in range(13)]
    assert down == pytest.approx([target - 0.01 * k for k in range(1, 12)] + [-target] * 2,
                                 rel=1e-9)
    comp.reset()
    assert comp.step(0.0, 0.0, 300.0, 0.0) == pytest.approx(0.01, rel=1e-12)


def test_the_bounds_apply_after_the_level() -> None:
    """The guard's cut (level 1 -> 0.3) is taken before the rate bound: f steps down by 0.01
    Nm per sample from T_c sgn_s(2.5) towards -0.3 of it, never by more."""
    comp = make_compensator({**PLAIN, "rate_limit_nm_per_s": 10.0}, DT_S)
    out = _run(comp, [0.2] * 70, [5.0] * 50 + [-5.0] * 20)
    full = 0.05 * smooth_sign(5.0 / 2.0)
    assert out[49] == pytest.approx(full, rel=1e-12) and comp.guard.cuts == 1
    # the target -0.3 full (-0.0139 Nm, the level recovering by ~1e-6) is reached at sample 56
    assert out[50:56] == pytest.approx([full - 0.01 * k for k in range(1, 7)], rel=1e-9)
    # level 0.3 at sample 50, then 6 samples of the 30 s backward-Euler recovery
    level = 1.0 - 0.7 * (1.0 / (1.0 + DT_S / 30.0)) ** 6
    assert out[56] == pytest.approx(-level * full, rel=1e-9)
    assert all(abs(b - a) <= 0.01 * (1 + 1e-12) for a, b in itertools.pairwise(out))


def test_the_estimator_records_the_bounded_compensation() -> None:
    """As test_the_estimator_sees_the_command_with_the_compensation_in_it, with the rate bound
    binding: the first output is 0.01 Nm (not the unbounded 0.06), and that is what the
    estimator's model was commanded: F2 = F1 + a (0.1 + 0.01 - F1)."""
    spec = {**SLOW, "estimator_gain": 0.5, "estimator_friction_nm": 0.1,
            "estimator_inertia_kgm2": 2.4e-4, "estimator_delay_samples": 1}
    comp = make_compensator(spec, DT_S)
    a = 2 * math.pi * 20.0 * DT_S / (1 + 2 * math.pi * 20.0 * DT_S)
    assert comp.step(0.0, 0.0, 300.0, 0.1) == pytest.approx(0.01, rel=1e-12)
    first = a * (-2.4e-4 * 300.0 / DT_S)
    comp.step(0.0, 0.0, 300.0, 0.1)
    assert comp.estimator.friction_nm == pytest.approx(first + a * (0.1 + 0.01 - first),
                                                       rel=1e-12)


def test_no_compensation_inside_the_dead_band() -> None:
    """|w_hat| <= 1 rad/s (the dead band): the rack part is 0; outside it the band is taken
    off: (3 - 1) / 30 at 3 rad/s."""
    comp = make_compensator({**COULOMB, "rotor_torque_nm": 0.0}, DT_S)
    for w in (0.5, 1.0, -0.9, -1.0, 0.0):
        comp.reset()
        assert [comp.step(0.0, 0.0, w, 0.0) for _ in range(3)] == [0.0] * 3
    comp.reset()
    assert comp.step(0.0, 0.0, 3.0, 0.0) == pytest.approx(
        (0.05 + 0.02 / (1 + 1.5 ** 2)) * smooth_sign(2.0 / 30.0), rel=1e-12)


def test_the_measured_velocity_is_weighted_by_its_gain() -> None:
    """w_hat = g_w LP(w) + ...: g_w = 0.5, no filter, 10 rad/s, a constant reference: 5."""
    comp = make_compensator({**COULOMB, "measured_velocity_gain": 0.5}, DT_S)
    comp.step(0.3, 0.2, 10.0, 0.0)
    assert comp.velocity_estimate_radps == 5.0


def test_the_filters_and_rates_use_the_artifacts_sample_time() -> None:
    """At dt = 2 ms: a 10 Hz velocity filter's gain is 2 pi 10 0.002 / (1 + 2 pi 10 0.002),
    and a 0.01 Nm reference step is a 5 Nm/s rate (through the 20 Hz filter of that dt)."""
    spec = {**COULOMB, "velocity_filter_hz": 10.0, "error_rate_gain_rad_per_nm": 0.0}
    comp = make_compensator(spec, 2e-3)
    assert comp.dt_s == 2e-3
    comp.step(0.0, 0.0, 10.0, 0.0)
    wdt = 2 * math.pi * 10.0 * 2e-3
    a_w = wdt / (1 + wdt)
    assert comp.velocity_estimate_radps == pytest.approx(a_w * 10.0, rel=1e-12)
    comp.reset()
    comp.step(0.0, 0.0, 0.0, 0.0)
    comp.step(0.01, 0.0, 0.0, 0.0)
    rdt = 2 * math.pi * 20.0 * 2e-3
    assert comp.velocity_estimate_radps == pytest.approx(-1.24 * rdt / (1 + rdt) * 5.0,
                                                         rel=1e-9)


@pytest.mark.parametrize("where", [0, 1, 2])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_a_non_finite_input_leaves_the_state_untouched(where, bad) -> None:
    """The class notes: a non-finite input gives NaN and leaves the state as it was, so the
    run goes on as if that sample had not come (here the sample between two reference and
    torque ramp steps: the rates after it span both)."""
    rows = [(0.002 * k, 0.001 * k * k, 5.0 * math.sin(0.05 * k), 0.1) for k in range(120)]
    _assert_sample_skipped(lambda: make_compensator(ESTIMATED, DT_S), rows, 60, where, bad)


def _assert_sample_skipped(make, rows: list[tuple], k_bad: int, where: int, bad: float) -> None:
    """A compensator from ``make()`` fed ``rows`` with input ``where`` of row ``k_bad`` set to
    ``bad`` returns NaN there and then exactly what a fresh one fed the rows without that
    sample returns."""
    clean = make()
    expected = [clean.step(*row) for row in rows[:k_bad] + rows[k_bad + 1:]]
    comp = make()
    out = []
    for k, row in enumerate(rows):
        if k == k_bad:
            broken = list(row)
            broken[where] = bad
            assert math.isnan(comp.step(*broken))
            continue
        out.append(comp.step(*row))
    assert out == expected


def test_after_an_overflow_the_next_rate_starts_afresh() -> None:
    """A finite reference of 1e308 Nm overflows the rate (NaN, the safe hold) and the
    previous sample is forgotten: the next sample's rates are 0, so w_hat is 0 (rotor at
    rest), not k_ref LP(0.5 / dt) from the sample before the overflow."""
    comp = make_compensator(COULOMB, DT_S)
    for _ in range(5):
        comp.step(0.0, 0.0, 0.0, 0.0)
    assert math.isnan(comp.step(1e308, 0.0, 0.0, 0.0))
    comp.step(0.5, 0.0, 0.0, 0.0)
    assert comp.velocity_estimate_radps == 0.0


def test_the_guard_sees_the_filtered_reference_rate() -> None:
    """README: each reversal of the 20 Hz-filtered reference rate banks a credit. A dither of
    +-0.1 Nm/s (reference up and down 1e-4 Nm each sample) stays within +-0.012 Nm/s after
    that filter, inside the 0.05 Nm/s hysteresis: no credit, so the rotor's reversal while
    the reference (filtered) stands is cut."""
    comp = make_compensator(PLAIN, DT_S)
    _run(comp, [1e-4 * (k % 2) for k in range(100)], [5.0] * 50 + [-5.0] * 50)
    assert comp.guard.credit == 0 and comp.guard.cuts == 1


def test_the_guard_sees_the_velocity_estimate_not_the_raw_velocity() -> None:
    """The rotor at rest, the torque ramping up 5 Nm/s then down: with k_e = 1 rad/s per
    Nm/s the estimate w_hat reverses from +5 to -5 rad/s while the reference stands: cut."""
    comp = make_compensator({**PLAIN, "error_rate_gain_rad_per_nm": 1.0}, DT_S)
    torques = [0.005 * k for k in range(100)] + [0.5 - 0.005 * k for k in range(100)]
    for t in torques:
        comp.step(0.2, t, 0.0, 0.0)
    assert comp.velocity_estimate_radps == pytest.approx(-5.0, rel=1e-3)
    assert comp.guard.cuts == 1


def test_the_estimator_takes_the_measured_torque_and_velocity() -> None:
    """The residual u(k - 1) + k_T T - c theta - b w - J w' (theta = leak (theta + w dt),
    leak = 1 / (1 + 2 pi f_leak dt)) of two samples by hand, with the measured T = 0.3 Nm
    (not the reference 0.7) and the measured w = 2, 3 rad/s (not w_hat, which a 10 Hz filter
    holds at a fraction of it)."""
    from eps_rt.friction import lowpass_gain

    j, k_t, c, b = 2.4e-4, 0.051, 1.0, 0.01
    spec = {**COULOMB, "velocity_filter_hz": 10.0, "estimator_gain": 0.5,
            "estimator_friction_nm": 0.1, "estimator_inertia_kgm2": j,
            "estimator_torque_gain": k_t, "estimator_stiffness_nm_per_rad": c,
            "estimator_damping_nms_per_rad": b, "estimator_angle_leak_hz": 5.0,
            "estimator_delay_samples": 1}
    comp = make_compensator(spec, DT_S)
    leak = 1.0 / (1.0 + 2 * math.pi * 5.0 * DT_S)
    a = lowpass_gain(20.0, DT_S)
    f1 = comp.step(0.7, 0.3, 2.0, 0.1)
    theta1 = leak * 2.0 * DT_S
    first = a * (k_t * 0.3 - c * theta1 - b * 2.0 - j * 2.0 / DT_S)
    assert comp.estimator.friction_nm == pytest.approx(first, rel=1e-12)
    comp.step(0.7, 0.3, 3.0, 0.0)
    theta2 = leak * (theta1 + 3.0 * DT_S)
    residual = (0.1 + f1) + k_t * 0.3 - c * theta2 - b * 3.0 - j * 1.0 / DT_S
    assert comp.estimator.friction_nm == pytest.approx(first + a * (residual - first),
                                                       rel=1e-12)


def test_the_estimated_level_scales_the_output_in_the_sample_it_changes() -> None:
    """f = level x (the formula's f) in every sample, the level being this sample's (the
    estimator's update docstring): also in the samples where a reversal's sample moves it."""
    spec = {**COULOMB, "estimator_gain": 0.5, "estimator_friction_nm": 0.05,
            "estimator_inertia_kgm2": 1e-9, "estimator_delay_samples": 1}
    comp = make_compensator(spec, DT_S)
    levels = set()
    for w in [5.0] * 100 + [-5.0] * 100 + [5.0] * 100:
        f = comp.step(0.0, 0.0, w, 0.0)
        assert f == pytest.approx(comp.estimator.level * _coulomb_f(w), rel=1e-12)
        levels.add(comp.estimator.level)
    assert comp.estimator.samples == 2 and len(levels) == 3


def test_the_peak_check_counts_every_part_and_accepts_the_limit_itself() -> None:
    """T_c + T_s + T_rot may equal limit_nm (0.125 + 0.0625 + 0.0625 = 0.25 exactly) but not
    exceed it; the Stribeck part counts (0.05 + 0.15 + 0.01 = 0.21 > 0.2)."""
    edge = {**COULOMB, "coulomb_torque_nm": 0.125, "stribeck_torque_nm": 0.0625,
            "rotor_torque_nm": 0.0625, "limit_nm": 0.25}
    assert make_compensator(edge, DT_S).parameters["limit_nm"] == 0.25
    with pytest.raises(ArtifactError, match=r"= 0.21 exceeds limit_nm = 0.2$"):
        make_compensator({**COULOMB, "stribeck_torque_nm": 0.15}, DT_S)


def test_the_observer_output_moves_by_at_most_its_rate_bound() -> None:
    """A 10 Nm torsion-bar torque (k_T T = 0.51 Nm) against a resting rotor: -d_hat rises far
    faster than 0.01 Nm per sample (10 Nm/s), so the output is 0.01 k up to the 0.2 Nm limit."""
    spec = dict(OBSERVER, delay_samples=0, rate_limit_nm_per_s=10.0)
    comp = DisturbanceObserver(spec, DT_S)
    out = [comp.step(0.0, 10.0, 0.0, 0.0) for _ in range(25)]
    assert out == pytest.approx([0.01 * k for k in range(1, 21)] + [0.2] * 5, rel=1e-9)


def test_each_sample_of_observer_delay_delays_the_command_one_sample_more() -> None:
    """A 1 Nm command pulse (u_lti at the first step only) against a resting rotor with no
    other input: the observer's output leaves 0 first in the sample the pulse reaches its
    model, one sample later for each sample of delay_samples."""
    def first_response(delay: int) -> int:
        spec = dict(OBSERVER, delay_samples=delay, stiffness_nm_per_rad=0.0,
                    damping_nms_per_rad=0.0, torque_gain=0.0)
        comp = DisturbanceObserver(spec, DT_S)
        out = [comp.step(0.0, 0.0, 0.0, 1.0 if k == 0 else 0.0) for k in range(12)]
        return next(k for k, f in enumerate(out) if f != 0.0)

    lags = [first_response(d) for d in range(5)]
    assert lags == [lags[0] + d for d in range(5)]


def test_reset_gives_the_compensator_the_artifact_would_start_with() -> None:
    """reset: filters to rest, level 1 (guard and estimator), no previous sample, output 0.
    After a history that leaves every part of the state away from its start (the guard cut
    and owing, the estimator sampled, the filters moving, the reference and torque ramping),
    a reset compensator gives what a new one gives, output by output; its first sample has
    no rate (w_hat = a_w w, the 10 Hz filter's first step) and starts its rate bound from 0."""
    from eps_rt.friction import lowpass_gain

    spec = {**ESTIMATED, "velocity_filter_hz": 10.0, "rate_limit_nm_per_s": 10.0}
    history = ([(0.9, 0.4, 5.0, 0.1)] * 100 + [(0.9, 0.4, -5.0, 0.1)] * 100
               + [(0.9 - 0.001 * k, 0.4 + 0.002 * k, -5.0 if k < 20 else 5.0, 0.1)
                  for k in range(50)])
    later = [(0.2 + 0.003 * k, -0.1, 300.0 * math.cos(0.1 * k), 0.0) for k in range(150)]
    used = make_compensator(spec, DT_S)
    for row in history:
        used.step(*row)
    assert used.guard.cuts >= 1 and used.guard.debt >= 1 and used.estimator.samples >= 1
    used.reset()
    assert (used.guard.level, used.guard.credit, used.guard.debt, used.guard.cuts) == (1.0, 0, 0, 0)
    assert (used.estimator.estimate, used.estimator.samples) == (1.0, 0)
    fresh = make_compensator(spec, DT_S)
    first = used.step(*later[0])
    assert used.velocity_estimate_radps == pytest.approx(lowpass_gain(10.0, DT_S) * 300.0,
                                                         rel=1e-12)
    assert first == pytest.approx(0.01, rel=1e-12)
    assert fresh.step(*later[0]) == first
    assert [used.step(*row) for row in later[1:]] == [fresh.step(*row) for row in later[1:]]
    assert used.estimator.friction_nm == fresh.estimator.friction_nm


@pytest.mark.parametrize("where", [1, 2, 3])
@pytest.mark.parametrize("bad", [math.nan, math.inf])
def test_a_non_finite_observer_input_leaves_its_state_untouched(where, bad) -> None:
    """The observer as the feed-forward: a non-finite torque, velocity or LTI command gives
    NaN and the run goes on as if that sample had not come (a NaN command recorded in the
    history would reach the model delay_samples + 1 samples later and hold every output)."""
    rows = [(0.0, 0.5 * math.sin(0.07 * k), 4.0 * math.cos(0.05 * k), 0.2 * math.sin(0.1 * k))
            for k in range(80)]
    _assert_sample_skipped(lambda: DisturbanceObserver(OBSERVER, DT_S), rows, 40, where, bad)


def test_huge_finite_rotor_speeds_do_not_poison_the_estimator() -> None:
    """+1e308 then -1e308 rad/s (finite; the 10 Hz velocity filter keeps w_hat finite) make
    the estimator's J w' overflow to inf; that sample is not taken into its state, so the run
    goes on: every later output is finite, the
    next reversal gives a sample (clipped, since the residual is still huge) and the level
    stays in [0, 1] (a stored inf residual would turn into NaN and hold every output)."""
    comp = make_compensator({**ESTIMATED, "velocity_filter_hz": 10.0}, DT_S)
    assert math.isfinite(comp.step(0.0, 0.0, 1e308, 0.0))
    assert math.isfinite(comp.step(0.0, 0.0, -1e308, 0.0))
    out = [comp.step(0.0, 0.0, w, 0.0) for w in [5.0] * 100 + [-5.0] * 100 + [5.0] * 100]
    assert all(math.isfinite(f) for f in out)
    assert comp.estimator.samples >= 1 and math.isfinite(comp.estimator.friction_nm)
    assert 0.0 <= comp.estimator.level <= 1.0
