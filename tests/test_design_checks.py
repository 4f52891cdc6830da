"""controllers.checks.discrete_stability against a sampled loop built here from scratch (ZOH
by the matrix exponential, one sample of computation delay), over every friction
linearisation: the worst radius is the largest of the 16, and a loop that is unstable is
reported as such (a check that passes an unstable loop is the worst defect there is)."""

from __future__ import annotations

import itertools

import control as ct
import numpy as np
import pytest
from sampledloop import sampled_loop_rho

from bench_sim.params import load_params
from controllers.checks import discrete_stability
from controllers.plants import stuck_params
from eps_rt.artifact import load_artifact
from eps_rt.resources import artifacts_dir

DT_S = 1e-3
FRICTION = ("swh", "rac", "bnu", "rot")


@pytest.fixture(scope="module")
def pid():
    return load_artifact(artifacts_dir() / "pid.json", expected_dt_s=DT_S)


def test_the_worst_linearisation_is_the_largest_radius_of_all_sixteen(pid) -> None:
    p = load_params()
    radii = {combo: sampled_loop_rho(stuck_params(p, combo), pid.A, pid.B, pid.C, pid.D)
             for k in range(5) for combo in itertools.combinations(FRICTION, k)}
    worst_combo = max(radii, key=radii.get)
    assert worst_combo != ()             # the case this checks: a stuck mass is the worst
    Kd = ct.ss(pid.A, pid.B, pid.C, pid.D, DT_S)
    nominal, worst, case = discrete_stability(p, Kd, DT_S)
    assert nominal == pytest.approx(radii[()], abs=1e-9)
    assert worst == pytest.approx(radii[worst_combo], abs=1e-9)
    assert case == "stuck: " + "+".join(worst_combo)
    assert discrete_stability(p, Kd, DT_S, robust=False) == (nominal, nominal, "nominal")


def test_a_loop_unstable_only_when_a_mass_sticks_is_reported_unstable(pid) -> None:
    """The PID's gain raised until the scratch-built loop is unstable in some stuck
    linearisation: discrete_stability's worst radius says > 1 where the scratch one does,
    and a gain that destabilises the nominal loop too gives nominal > 1."""
    p = load_params()
    for scale in (1.0, 1.5, 2.0, 3.0, 5.0, 8.0, 13.0, 20.0):
        C, D = scale * pid.C, scale * pid.D
        radii = [sampled_loop_rho(stuck_params(p, combo), pid.A, pid.B, C, D)
                 for k in range(5) for combo in itertools.combinations(FRICTION, k)]
        nominal, worst, _ = discrete_stability(p, ct.ss(pid.A, pid.B, C, D, DT_S), DT_S)
        assert (nominal >= 1.0) == (radii[0] >= 1.0), scale
        assert (worst >= 1.0) == (max(radii) >= 1.0), scale
        assert worst == pytest.approx(max(radii), abs=1e-9)
    assert max(radii) > 1.0                   # the scan reached an unstable loop


def test_the_round_trip_check_counts_the_friction_compensation(tmp_path) -> None:
    """write_round_trip with the shipped compensated artifact's compensator: the executor
    loaded from the file commands the LTI part plus the compensator, and the check expects
    exactly that (a check that left the compensator out refused every compensated
    artifact), and nothing but the artifact is left in the folder."""
    import json

    from controllers.checks import write_round_trip
    spec = json.loads((artifacts_dir() / "hinf_modified_fc.json").read_text())[
        "friction_compensation"]
    A, B, C, D = [[0.99]], [[1e-3, -1e-3, 0.0]], [[-0.5]], [[-0.05, 0.05, 0.0]]
    path = write_round_trip(tmp_path / "pi_fc.json", name="pi_fc", dt_s=DT_S, A=A, B=B, C=C,
                            D=D, design={"method": "test PI"}, friction_compensation=spec)
    art = load_artifact(path, expected_dt_s=DT_S)
    assert art.friction_compensation is not None
    assert [p.name for p in tmp_path.iterdir()] == ["pi_fc.json"]
    # the compensator acts in the seeded test signal: without it the commands differ
    from eps_rt.executor import ControllerExecutor

    with_fc = ControllerExecutor(art, torque_limit_nm=1e6, rate_limit_nm_per_s=1e9)
    with_fc.reset(0.0, 0.0, 0.0, 0.0)
    rng = np.random.default_rng(0)
    x, differs = np.zeros(1), 0
    for _ in range(200):
        y = rng.normal(size=3) * np.array([0.01, 0.01, 0.5])
        u_lti = float((np.array(C) @ x + np.array(D) @ y)[0])
        x = np.array(A) @ x + np.array(B) @ y
        differs += abs(with_fc.step(*y) - u_lti) > 1e-6
    assert differs > 100


@pytest.mark.parametrize("k", [-0.05, -2.0, 3.0])
def test_a_static_gain_controller_is_judged_with_its_feedback(k) -> None:
    """A controller without states (u = k y on the torque): the sampled loop's poles are
    the plant's with that feedback, not the open plant's (which are all inside the unit
    circle, so an unstable static loop was passed)."""
    p = load_params()
    A, B, C, D = np.zeros((0, 0)), np.zeros((0, 3)), np.zeros((1, 0)), np.array([[0.0, k, 0.0]])
    want = sampled_loop_rho(p, A, B, C, D)
    nominal, _, _ = discrete_stability(p, ct.ss([], [], [], D, DT_S), DT_S, robust=False)
    assert nominal == pytest.approx(want, abs=1e-9)


# ---- helper-71's mutation round ----------------------------------------------------------


def test_the_all_stuck_linearisation_counts_too() -> None:
    """u = -0.05 torque: of the 16 scratch-built loops the one with every mass stuck has
    the largest radius; discrete_stability must look at it as well (the last of the 16)."""
    p = load_params()
    A, B, C, D = np.zeros((0, 0)), np.zeros((0, 3)), np.zeros((1, 0)), np.array([[0.0, -0.05,
                                                                                  0.0]])
    radii = {combo: sampled_loop_rho(stuck_params(p, combo), A, B, C, D)
             for k in range(5) for combo in itertools.combinations(FRICTION, k)}
    assert max(radii, key=radii.get) == FRICTION
    _, worst, case = discrete_stability(p, ct.ss([], [], [], D, DT_S), DT_S)
    assert worst == pytest.approx(radii[FRICTION], abs=1e-9)
    assert case == "stuck: swh+rac+bnu+rot"


def _unstable(tmp_path):
    from eps_rt.artifact import write_artifact

    # u = -0.05 r - 5 y is positive feedback (the plant's static gain is negative); with
    # limits out of reach recorded the loop runs away
    return load_artifact(write_artifact(tmp_path / "u.json", name="u", dt_s=DT_S, A=[], B=[],
                                        C=[], D=[[-0.05, -5.0, 0.0]], design={
                                            "method": "t", "loop_limits": {
                                                "torque_limit_nm": 1e9,
                                                "rate_limit_nm_per_s": 1e12}}),
                         expected_dt_s=DT_S)


def test_a_diverged_run_fails_its_targets_with_nan_figures(tmp_path) -> None:
    import math

    from bench_sim.nonlinear import FourMassPlant
    from controllers.checks import requirement_figures
    from eps_rt.evaluation import Requirement

    only = [Requirement("step_1nm", "overshoot_nm", 0.5)]
    done: list[str] = []
    figs, series = requirement_figures(_unstable(tmp_path), FourMassPlant(load_params()),
                                       DT_S, ("step_1nm", "steer_step_20deg"), only,
                                       on_done=done.append)
    assert done == ["step_1nm", "steer_step_20deg"]
    assert series == {}
    got = {(f.manoeuvre, f.name): f for f in figs}
    assert sorted(got) == [("steer_step_20deg", "peak_deviation_nm"),
                           ("steer_step_20deg", "recovery_time_s"),
                           ("step_1nm", "overshoot_nm"), ("step_1nm", "rise_time_s"),
                           ("step_1nm", "settling_time_s")]
    assert all(math.isnan(f.value) and f.note == "diverged" for f in figs)
    over = got[("step_1nm", "overshoot_nm")]
    assert over.passed is False and over.target == only[0]
    # a figure the requirements given do not name has no target, diverged or not
    assert [f.passed for k, f in got.items() if k != ("step_1nm", "overshoot_nm")] == [None] * 4
    _, kept = requirement_figures(_unstable(tmp_path), FourMassPlant(load_params()), DT_S,
                                  ("step_1nm",), only, keep_series=True)
    assert list(kept) == ["step_1nm"] and kept["step_1nm"]["t_s"].size < 601


def test_figures_record_writes_a_non_finite_value_as_none() -> None:
    import math

    from controllers.checks import figures_record
    from eps_rt.evaluation import Figure, Requirement

    q = Requirement("step_1nm", "rise_time_s", 0.1)
    figs = [Figure("step_1nm", "rise_time_s", 0.05, "s", q, True),
            Figure("step_1nm", "settling_time_s", math.inf, "s", None, None),
            Figure("rack_force_500n", "peak_deviation_nm", math.nan, "Nm", None, None)]
    assert figures_record(figs) == {
        "step_1nm.rise_time_s": {"value": 0.05, "unit": "s", "target": "<= 0.100",
                                 "passed": True},
        "step_1nm.settling_time_s": {"value": None, "unit": "s", "target": None,
                                     "passed": None},
        "rack_force_500n.peak_deviation_nm": {"value": None, "unit": "Nm", "target": None,
                                              "passed": None}}


def test_the_round_trip_takes_a_full_matrix_and_commands_beyond_the_service_limits(
        tmp_path) -> None:
    """A 2-state controller with a non-symmetric A and a rotor-velocity gain of 20 Nm/(rad/s):
    the test signal's commands reach about 20 Nm (over the service's 4 Nm). A right design is
    written: the check compares x[k+1] = A x + B y, u = C x + D y, with limits out of reach."""
    from controllers.checks import write_round_trip

    A = [[0.9, 0.05], [-0.02, 0.8]]
    B = [[1e-3, -1e-3, 0.0], [0.0, 2e-3, 1e-3]]
    C = [[1.0, -2.0]]
    D = [[0.0, 0.0, 20.0]]
    path = write_round_trip(tmp_path / "k2.json", name="k2", dt_s=DT_S, A=A, B=B, C=C, D=D,
                            design={"method": "test"})
    assert np.array_equal(load_artifact(path, expected_dt_s=DT_S).A, np.array(A))
    assert [p.name for p in tmp_path.iterdir()] == ["k2.json"]


def test_a_file_the_executor_refuses_leaves_nothing_behind(tmp_path) -> None:
    """An integrator (z = 1) the output does not see, beside a seen mode at 0.5: the file is
    written and loads, but the runtime's executor cannot build its anti-windup observer for
    it (as the service refuses it). The check fails, the temporary file goes, and no
    artifact is put in place."""
    from controllers.checks import write_round_trip
    from eps_rt.errors import ArtifactError

    with pytest.raises(ArtifactError, match="anti-windup"):
        write_round_trip(tmp_path / "bad.json", name="bad", dt_s=DT_S,
                         A=[[1.0, 0.0], [0.0, 0.5]], B=[[1e-3, 0.0, 0.0], [1e-3, 0.0, 0.0]],
                         C=[[0.0, 1.0]], D=[[0.0, 0.0, 0.0]], design={"method": "test"})
    assert list(tmp_path.iterdir()) == []


def test_the_executor_limits_given_bound_the_simulated_commands(pid) -> None:
    from bench_sim.nonlinear import FourMassPlant
    from controllers.checks import requirement_figures

    plant = FourMassPlant(load_params())
    _, free = requirement_figures(pid, plant, DT_S, ("step_1nm",), keep_series=True)
    _, capped = requirement_figures(pid, plant, DT_S, ("step_1nm",), keep_series=True,
                                    limits={"torque_limit_nm": 0.02})
    assert np.max(np.abs(free["step_1nm"]["motor_torque_cmd_nm"])) > 0.1
    assert np.max(np.abs(capped["step_1nm"]["motor_torque_cmd_nm"])) <= 0.02 + 1e-12
