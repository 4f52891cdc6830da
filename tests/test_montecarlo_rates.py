"""controllers.montecarlo's rates from each sample's own run, and a run that diverges.

The product's default (hinf_modified) over 4 samples of seed 1: every sampled loop stable,
the overshoot met by one sample of four; its rate must be that sample's own run, not the
first sample's figures given to all. A runaway loop (positive feedback, limits out of the
way) diverges in the batch as in a single run, and a diverged sample fails every target
without stopping the Monte Carlo.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bench_sim.nonlinear import FourMassPlant
from bench_sim.params import load_params
from controllers.montecarlo import batch_simulate, run_montecarlo, sample_params
from controllers.simulate import simulate
from eps_rt.artifact import load_artifact, write_artifact
from eps_rt.evaluation import TABLE2, evaluate


def _runaway(folder: Path):
    """u = -0.05 r - 5 y: the plant's static gain is negative, so this is positive feedback;
    recorded loop limits of 1e9 Nm and 1e12 Nm/s let it run away (the 4 Nm limit would
    hold it near 60 Nm)."""
    path = write_artifact(folder / "runaway.json", name="runaway", dt_s=1e-3,
                          A=np.zeros((0, 0)), B=np.zeros((0, 3)), C=np.zeros((1, 0)),
                          D=np.array([[-0.05, -5.0, 0.0]]),
                          design={"method": "test", "loop_limits": {
                              "torque_limit_nm": 1e9, "rate_limit_nm_per_s": 1e12}})
    return load_artifact(path)


def test_the_rates_are_each_samples_own_figures() -> None:
    p = load_params()
    art = load_artifact("hinf_modified")
    (res,) = run_montecarlo({"hinf_modified": art}, p, 4, seed=1)
    assert res.stable.tolist() == [True] * 4 and res.stability_rate == 1.0
    assert res.passed.tolist() == [False] * 4 and res.pass_rate == 0.0  # 3 Hz, band: never
    over = []
    for q in sample_params(p, 4, seed=1):
        run = simulate(art, FourMassPlant(q, friction=True), "step_1nm")
        figs = evaluate("step_1nm", run["t_s"], run["torque_ref_nm"], run["torque_nm"], TABLE2)
        over.append(next(f.passed for f in figs if f.name == "overshoot_nm"))
    assert sum(over) == 1                                     # the case this checks
    assert res.target_pass == {
        "step_1nm.overshoot_nm": np.mean(over), "step_1nm.rise_time_s": 1.0,
        "step_1nm.settling_time_s": 1.0, "sine_0.2hz.sine_max_deviation_nm": 1.0,
        "sine_1hz.sine_max_deviation_nm": 1.0, "sine_3hz.sine_max_deviation_nm": 0.0,
        "frequency_response.bandwidth_hz": 0.0}
    assert res.target_pass["step_1nm.overshoot_nm"] == 0.25


def test_a_diverging_row_is_nan_from_the_cycle_its_single_run_stops(tmp_path: Path) -> None:
    """batch_simulate's rows as simulate()'s runs: the same torque while |torque| < 1e3 Nm,
    NaN from the cycle simulate() stops at, each row at its own cycle."""
    art = _runaway(tmp_path)
    samples = sample_params(load_params(), 2, seed=1)
    t, _, y = batch_simulate(art, samples, "step_1nm")
    stops = []
    for i, q in enumerate(samples):
        one = simulate(art, FourMassPlant(q, friction=True), "step_1nm")
        k = one["t_s"].size
        assert k < t.size and abs(one["torque_nm"][-1]) < 1e3
        assert np.array_equal(y[i, :k], one["torque_nm"])
        assert np.isnan(y[i, k:]).all()
        stops.append(k)
    assert stops[0] != stops[1]                 # each row its own cycle
    assert stops == [191, 188]


def test_a_diverged_sample_meets_no_target_and_the_run_goes_on(tmp_path: Path) -> None:
    (res,) = run_montecarlo({"runaway": _runaway(tmp_path)}, load_params(), 2, seed=1)
    assert res.stable.tolist() == [False, False]
    assert res.passed.tolist() == [False, False]
    assert res.target_pass == {f"{q.manoeuvre}.{q.figure}": 0.0 for q in TABLE2}
    assert res.stability_rate == res.pass_rate == 0.0

