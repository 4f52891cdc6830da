"""Closed-loop simulation through the runtime executor, Monte Carlo sampling, comparison."""

import numpy as np
import pytest

from bench_sim.linear import four_mass_model
from bench_sim.params import load_params
from controllers.compare import run_comparison, table3
from controllers.montecarlo import TOLERANCED, sample_params
from controllers.simulate import DiscreteController, LinearPlant, simulate


@pytest.fixture(scope="module")
def params():
    return load_params()


def static_gain(k_ref: float) -> DiscreteController:
    """u = k_ref * r, no state: an open-loop feedforward."""
    return DiscreteController("ff", 1e-3, np.zeros((0, 0)), np.zeros((0, 3)),
                              np.zeros((1, 0)), np.array([[k_ref, 0.0, 0.0]]))


def test_the_command_acts_one_sample_after_it_is_computed(params) -> None:
    run = simulate(static_gain(-0.05), LinearPlant(params), "step_1nm")
    k = int(np.flatnonzero(run["torque_ref_nm"] > 0.5)[0])
    assert run["motor_torque_cmd_nm"][k] == pytest.approx(-0.05)
    # the torque at k+1 has seen no command yet; at k+2 the motor has started
    assert run["torque_nm"][k + 1] == 0.0
    assert run["torque_nm"][k + 2] != 0.0


def test_a_controller_runs_at_its_own_sample_time_and_refuses_another(params) -> None:
    from eps_rt.errors import DesignError

    slow = DiscreteController("ff2ms", 2e-3, np.zeros((0, 0)), np.zeros((0, 3)),
                              np.zeros((1, 0)), np.array([[-0.05, 0.0, 0.0]]))
    # default: the controller's 2 ms, so the one-sample delay is 2 ms and the grid 2 ms
    run = simulate(slow, LinearPlant(params, 2e-3), "step_1nm")
    assert np.allclose(np.diff(run["t_s"]), 2e-3)
    k = int(np.flatnonzero(run["torque_ref_nm"] > 0.5)[0])
    assert run["torque_nm"][k + 1] == 0.0 and run["torque_nm"][k + 2] != 0.0
    # a 2 ms design run at 1 kHz would be another controller: refused, not run silently
    with pytest.raises(DesignError, match=r"ff2ms: discretised for dt = 0\.002 s, cannot run "
                                          r"at 0\.001 s"):
        simulate(slow, LinearPlant(params, 1e-3), "step_1nm", 1e-3)


def test_linear_plant_settles_at_the_model_static_gain(params) -> None:
    m = four_mass_model(params).select(["motor_torque_req_nm"], ["torque_nm"])
    dc = float((-m.C @ np.linalg.solve(m.A, m.B))[0, 0])
    plant = LinearPlant(params)
    for _ in range(20000):
        plant.advance(1e-3, 0.05, 0.0, 0.0)
    assert plant.torque_nm == pytest.approx(0.05 * dc, rel=1e-6)
    with pytest.raises(ValueError, match="discretised"):
        plant.advance(2e-3, 0.0, 0.0, 0.0)


def test_monte_carlo_samples_are_seeded_and_within_20_percent(params) -> None:
    a = sample_params(params, 50, 0.2, seed=7)
    b = sample_params(params, 50, 0.2, seed=7)
    assert a == b and a != sample_params(params, 50, 0.2, seed=8)
    for q in a:
        for name in TOLERANCED:
            ratio = getattr(q, name) / getattr(params, name)
            assert 0.8 <= ratio <= 1.2
        # the environment (driver arm, tyre) and the geometry are not toleranced
        assert q.c_arm_nm_per_rad == params.c_arm_nm_per_rad
        assert q.i_pin_rad_per_m == params.i_pin_rad_per_m
    spread = np.array([[getattr(q, n) / getattr(params, n) for n in TOLERANCED] for q in a])
    assert spread.min() < 0.85 and spread.max() > 1.15


def test_comparison_table_marks_each_target(params) -> None:
    from eps_rt.artifact import load_artifact

    comp = run_comparison({"pid": load_artifact("pid")}, params, models=("linear",),
                          manoeuvres=("step_1nm",))
    text = table3(comp, "linear", style="plain")
    lines = text.splitlines()
    assert lines[0].startswith("controller") and "Omax [Nm]" in lines[0]
    row = next(line for line in lines if line.startswith("pid"))
    figs = {f.name: f for f in comp.figures[("pid", "linear")]}
    rise = figs["rise_time_s"]
    assert f"{rise.value:.3f} {'ok' if rise.passed else 'FAIL'}" in row
    assert "<= 0.100" in text


def test_unstable_runs_stop_and_are_reported_as_failures(params) -> None:
    from controllers.checks import _evaluate_run
    from eps_rt.evaluation import TABLE2

    # the plant's static gain is negative, so u = -5 y is positive feedback: it runs away
    bad = DiscreteController("bad", 1e-3, np.zeros((0, 0)), np.zeros((0, 3)),
                             np.zeros((1, 0)), np.array([[-0.05, -5.0, 0.0]]))
    run = simulate(bad, LinearPlant(params), "step_1nm", torque_limit_nm=1e9,
                   rate_limit_nm_per_s=1e12)
    assert run["t_s"].size < 601 and abs(run["torque_nm"][-1]) > 100.0
    figs = _evaluate_run("step_1nm", run, TABLE2, 1e-3)
    assert [f.passed for f in figs] == [False, False, False]
    assert all(np.isnan(f.value) and f.note == "diverged" for f in figs)


def test_the_report_states_the_loop_rate_of_the_artifacts(tmp_path) -> None:
    from controllers.compare import Comparison, write_report

    text = write_report(Comparison(), [], tmp_path, {}, "eps_default", "eps-design compare",
                        dt_s=2e-3).read_text()
    assert "Loop: 500 Hz" in text and "1 kHz" not in text
    assert "torque limit 4 Nm, rate limit 1000 Nm/s" in text
    # compare also takes artifact paths: "on the committed artifacts" was not always true
    assert ("executor on the artifacts compared (a name is the committed one in "
            "controllers/artifacts, a path the file given)") in text


def _python_control_loop_radius(p, art) -> float:
    """Spectral radius of the sampled loop built with python-control alone: ZOH plant,
    a one-sample delay block and the artifact's controller, joined by signal names."""
    import control as ct

    dt = art.dt_s
    sub = four_mass_model(p).select(["motor_torque_req_nm"], ["torque_nm", "rotor_velocity_radps"])
    g = ct.c2d(ct.ss(sub.A, sub.B, sub.C, sub.D), dt, "zoh")
    g = ct.ss(g.A, g.B, g.C, g.D, dt, inputs=["u_applied"], outputs=["y1", "y2"])
    delay = ct.ss([[0.0]], [[1.0]], [[1.0]], [[0.0]], dt, inputs=["u"], outputs=["u_applied"])
    k = ct.ss(art.A, art.B, art.C, art.D, dt, inputs=["r", "y1", "y2"], outputs=["u"])
    loop = ct.interconnect([g, delay, k], inplist=["r"], outlist=["y1"])
    return float(np.max(np.abs(loop.poles())))


@pytest.mark.slow
def test_monte_carlo_stability_is_that_of_each_samples_sampled_loop(params) -> None:
    from controllers.montecarlo import run_montecarlo
    from eps_rt.artifact import load_artifact

    art = load_artifact("lqg")  # with seed 1: sample 0 unstable (|z| 1.017), 1 and 2 stable
    (res,) = run_montecarlo({"lqg": art}, params, 3, seed=1)
    expected = [_python_control_loop_radius(q, art) < 1.0 for q in sample_params(params, 3)]
    assert res.stable.tolist() == expected
    assert expected.count(False) >= 1 and expected.count(True) >= 1  # the check discriminates
    assert res.stability_rate == pytest.approx(np.mean(expected))


def test_monte_carlo_refuses_a_loop_period_that_is_not_the_artifacts(params, tmp_path) -> None:
    # before: run_montecarlo's dt_s defaulted to 1 ms and was used for the plant and the
    # controller whatever the artifact's dt: a 2 ms design was judged as a 1 kHz loop
    from controllers.montecarlo import run_montecarlo
    from eps_rt.artifact import load_artifact, write_artifact
    from eps_rt.errors import DesignError

    path = write_artifact(tmp_path / "g2ms.json", name="g2ms", dt_s=2e-3, A=np.zeros((0, 0)),
                          B=np.zeros((0, 3)), C=np.zeros((1, 0)),
                          D=np.array([[-0.05, 0.05, 0.0]]), design={"method": "test gain"})
    with pytest.raises(DesignError, match=r"g2ms: discretised for dt = 0\.002 s"):
        run_montecarlo({"g2ms": load_artifact(path)}, params, 1, dt_s=1e-3)


def test_linear_rows_equal_python_controls_closed_loop_of_the_same_controller(params) -> None:
    """simulate() on the linear plant against forced_response and the frequency response of
    the loop python-control builds itself (ZOH plant, one-sample delay block, controller)."""
    import control as ct

    from eps_rt.artifact import load_artifact
    from eps_rt.evaluation import amplitude_ratios
    from eps_rt.manoeuvres import get_manoeuvre

    art = load_artifact("hinf_modified")
    dt = art.dt_s
    sub = four_mass_model(params).select(["motor_torque_req_nm"],
                                         ["torque_nm", "rotor_velocity_radps"])
    g = ct.c2d(ct.ss(sub.A, sub.B, sub.C, sub.D), dt, "zoh")
    g = ct.ss(g.A, g.B, g.C, g.D, dt, inputs=["u_applied"], outputs=["y1", "y2"])
    delay = ct.ss([[0.0]], [[1.0]], [[1.0]], [[0.0]], dt, inputs=["u"], outputs=["u_applied"])
    k = ct.ss(art.A, art.B, art.C, art.D, dt, inputs=["r", "y1", "y2"], outputs=["u"])
    loop = ct.interconnect([g, delay, k], inplist=["r"], outlist=["y1"])
    step = get_manoeuvre("step_1nm")
    t = step.time_grid(dt)
    want = ct.forced_response(loop, T=t, U=step.reference_nm(t)).outputs
    run = simulate(art, LinearPlant(params, dt), step, torque_limit_nm=1e9,
                   rate_limit_nm_per_s=1e12)
    assert np.max(np.abs(run["torque_nm"] - want)) < 1e-9
    sweep = get_manoeuvre("frequency_response")
    run = simulate(art, LinearPlant(params, dt), sweep, torque_limit_nm=1e9,
                   rate_limit_nm_per_s=1e12)
    seg = [(f, t1, t2) for f, _, t1, t2 in sweep.segments()[::5]]
    f, ratio, phase = amplitude_ratios(run["t_s"], run["torque_ref_nm"], run["torque_nm"], seg)
    h = np.array([complex(np.squeeze(loop(np.exp(2j * np.pi * fi * dt)))) for fi in f])
    assert np.allclose(ratio, np.abs(h), atol=2e-3)
    assert np.allclose(phase, np.degrees(np.angle(h)), atol=0.2)
