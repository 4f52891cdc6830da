"""controllers.montecarlo.sample_params: what varies, by how much, and the default spread."""

from __future__ import annotations

import numpy as np
import pytest

from bench_sim.params import load_params
from controllers.montecarlo import sample_params

#: The four-mass steering model's own parameters (README's plant: steering wheel, rack,
#: ball-nut, rotor): 4 inertias/masses, 3 stiffnesses, 7 dampings, 4 Coulomb frictions.
STEERING = ("j_swh_kgm2", "m_rac_kg", "j_bnu_kgm2", "j_rot_kgm2",
            "c_tse_nm_per_rad", "c_bsd_n_per_m", "c_bel_nm_per_rad",
            "b_swh_nms_per_rad", "b_tse_nms_per_rad", "b_rac_ns_per_m", "b_bsd_ns_per_m",
            "b_bnu_nms_per_rad", "b_bel_nms_per_rad", "b_rot_nms_per_rad",
            "fric_swh_nm", "fric_rac_n", "fric_bnu_nm", "fric_rot_nm")
ENVIRONMENT = ("c_arm_nm_per_rad", "b_arm_nms_per_rad", "c_tyre_n_per_m", "b_tyre_ns_per_m",
               "i_pin_rad_per_m", "i_bsd_rad_per_m", "i_bel", "v96_rac_mps", "tau_motor_s")


def test_the_default_spread_is_20_percent_on_every_steering_parameter() -> None:
    """Without a spread given (as run_montecarlo and eps-design compare call it), each of the
    18 steering parameters is drawn within +-20 % and, over 200 samples, reaches beyond
    +-18 % both ways; the driver arm, tyre, ratios and motor lag stay nominal."""
    p = load_params()
    samples = sample_params(p, 200, seed=3)
    ratios = np.array([[getattr(q, k) / getattr(p, k) for k in STEERING] for q in samples])
    assert ratios.min() >= 0.8 and ratios.max() <= 1.2
    assert np.all(ratios.min(axis=0) < 0.82) and np.all(ratios.max(axis=0) > 1.18)
    for q in samples:
        assert all(getattr(q, k) == getattr(p, k) for k in ENVIRONMENT)
    # independent draws: no two parameters move together
    corr = np.corrcoef(ratios.T)
    assert np.max(np.abs(corr - np.eye(len(STEERING)))) < 0.3
    assert sample_params(p, 5, seed=3) == samples[:5]          # seeded: a prefix of the same
    assert sample_params(p, 5, seed=4) != samples[:5]


def test_the_batch_run_of_a_sample_is_the_single_run_of_it() -> None:
    """batch_simulate (all samples side by side, each with its own executor) gives for each
    sample the torque that controllers.simulate.simulate gives on that sample's own
    FourMassPlant: same one-sample command delay, same limits. Applying the command in the
    cycle it was computed (the batch's command array aliased as the applied one) changed
    the step response."""
    from bench_sim.nonlinear import FourMassPlant
    from controllers.montecarlo import batch_simulate
    from controllers.simulate import simulate
    from eps_rt.artifact import load_artifact

    p = load_params()
    art = load_artifact("pid")
    samples = sample_params(p, 2, seed=5)
    t, _, y = batch_simulate(art, samples, "step_1nm")
    for i, q in enumerate(samples):
        one = simulate(art, FourMassPlant(q), "step_1nm")
        assert one["t_s"].size == t.size
        assert np.max(np.abs(y[i] - one["torque_nm"])) < 1e-6 * max(1.0, np.max(np.abs(y[i])))


def test_a_sample_passes_only_if_it_meets_every_target() -> None:
    """run_montecarlo's pass rate can be no higher than the rate of its hardest target (a
    sample passes when it meets all of them); the shipped LQG on 3 samples of seed 1 misses
    some targets on the nonlinear model, so 'any target met' would count passes it has not."""
    from controllers.montecarlo import run_montecarlo
    from eps_rt.artifact import load_artifact

    (res,) = run_montecarlo({"lqg": load_artifact("lqg")}, load_params(), 3, seed=1)
    assert res.pass_rate <= min(res.target_pass.values()) + 1e-12
    assert min(res.target_pass.values()) < 1.0        # the case this checks


def test_a_sample_with_an_unstable_loop_meets_no_target() -> None:
    """Sample 0 of seed 1 has an unstable sampled loop with the shipped LQG; its nonlinear
    run stays bounded (the 4 Nm limit, the friction) and its rise time and 0.2 / 1 Hz sines
    meet their targets, which counted it as meeting them: rates above the stability rate
    (helper-53: lqg 52 % stable over 100 samples, rise time met by 100 %). A unit that goes
    unstable meets no requirement, so no rate may exceed the stability rate."""
    from bench_sim.nonlinear import FourMassPlant
    from controllers.montecarlo import run_montecarlo
    from controllers.simulate import simulate
    from eps_rt.artifact import load_artifact
    from eps_rt.evaluation import TABLE2, evaluate

    p = load_params()
    art = load_artifact("lqg")
    (res,) = run_montecarlo({"lqg": art}, p, 3, seed=1)
    assert all(rate <= res.stability_rate + 1e-12 for rate in res.target_pass.values())
    assert not res.passed[~res.stable].any()
    # the rise time by hand: each sample's own run, counted only where its loop is stable
    rise_met = []
    for q in sample_params(p, 3, seed=1):
        run = simulate(art, FourMassPlant(q, friction=True), "step_1nm")
        figs = evaluate("step_1nm", run["t_s"], run["torque_ref_nm"], run["torque_nm"], TABLE2)
        rise_met.append(next(f.passed for f in figs if f.name == "rise_time_s"))
    assert not res.stable[0] and rise_met[0]                 # the case this checks
    assert res.target_pass["step_1nm.rise_time_s"] == pytest.approx(
        np.mean(res.stable & np.array(rise_met)))


def test_the_table_never_rounds_a_miss_to_100_percent() -> None:
    """With 200 samples, one unstable sample is 199/200 = 99.5 % stable and one passing sample
    0.5 %: before, '.0f' printed them as '100 %' and '0 %', the figures a reader takes for
    'every sample' and 'none'. Up to 100 samples the rates stay whole per cent as before."""
    from controllers.compare import montecarlo_table
    from controllers.montecarlo import MonteCarloResult

    def result(n: int, unstable: int, passing: int) -> MonteCarloResult:
        stable = np.arange(n) >= unstable
        passed = np.arange(n) < passing
        return MonteCarloResult("k", n, stable, passed,
                                {"step_1nm.overshoot_nm": float(np.mean(stable)),
                                 "sine_3hz.sine_max_deviation_nm": float(np.mean(passed))})

    def cells(res: MonteCarloResult) -> list[str]:
        line = montecarlo_table([res]).splitlines()[2]
        return [c.strip() for c in line.strip("|").split("|")][2:]

    assert cells(result(200, 1, 1)) == ["99.5 %", "0.5 %", "99.5 %", "0.5 %"]
    assert cells(result(20, 1, 1)) == ["95 %", "5 %", "95 %", "5 %"]
    assert cells(result(100, 0, 100)) == ["100 %", "100 %", "100 %", "100 %"]
    assert cells(result(1000, 999, 0)) == ["0.1 %", "0.0 %", "0.1 %", "0.0 %"]
