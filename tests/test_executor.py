"""Controller executor: state-space stepping, limits, anti-windup, bumpless start, NaN hold."""

from __future__ import annotations

import math
from typing import ClassVar

import numpy as np
import pytest
import scipy.linalg
from hypothesis import given, settings
from hypothesis import strategies as st

from eps_rt import friction
from eps_rt.artifact import Artifact, artifact_to_dict, dumps_artifact, parse_artifact
from eps_rt.errors import ArtifactError, ConfigError
from eps_rt.executor import ControllerExecutor, observer_gain

DT_S = 0.001
KP, KI_PER_S, KW = 2.0, 50.0, 0.01  # PI on e = r - T, plus rotor-velocity damping


def _artifact(A, B, C, D, friction_compensation=None) -> Artifact:
    doc = artifact_to_dict(name="test", dt_s=DT_S, A=A, B=B, C=C, D=D, design={},
                           friction_compensation=friction_compensation)
    return parse_artifact(dumps_artifact(doc))


def _pi(**kwargs) -> Artifact:
    return _artifact([[1.0]], [[DT_S * KI_PER_S, -DT_S * KI_PER_S, 0.0]], [[1.0]],
                     [[KP, -KP, -KW]], **kwargs)


def _random_matrices(seed: int, n: int, integrator: bool, radius: float = 0.95):
    rng = np.random.default_rng(seed)
    m = n - 1 if integrator and n > 1 else n
    A = rng.normal(size=(m, m))
    A *= radius / max(abs(np.linalg.eigvals(A)))
    if integrator:
        A = np.block([[np.ones((1, 1)), np.zeros((1, m))], [rng.normal(size=(m, 1)), A]])[:n, :n]
        T = np.eye(n) + 0.3 * rng.normal(size=(n, n))  # hide it in general coordinates
        A = T @ A @ np.linalg.inv(T)
    B = rng.normal(size=(n, 3))
    C = rng.normal(size=(1, n))
    D = rng.normal(size=(1, 3))
    return A, B, C, D


def _reference_commands(A, B, C, D, inputs) -> list[float]:
    """The state-space equations of DESIGN.md, in numpy, without limits."""
    x = np.zeros(A.shape[0])
    commands = []
    for y in inputs:
        commands.append(float(C[0] @ x + D[0] @ y))
        x = A @ x + B @ y
    return commands


@pytest.mark.parametrize("implementation", ["python", "numpy"])
@pytest.mark.parametrize(("n", "integrator"), [(1, False), (4, True), (10, True), (13, False)])
def test_unlimited_commands_follow_the_state_space_equations(
    implementation: str, n: int, integrator: bool
) -> None:
    A, B, C, D = _random_matrices(n, n, integrator)
    inputs = np.random.default_rng(99).normal(size=(300, 3))
    executor = ControllerExecutor(_artifact(A, B, C, D), torque_limit_nm=1e12,
                                  rate_limit_nm_per_s=math.inf, implementation=implementation)
    got = [executor.step(*y) for y in inputs]
    expected = _reference_commands(A, B, C, D, inputs)
    scale = max(abs(v) for v in expected)
    assert np.max(np.abs(np.array(got) - expected)) <= 1e-12 * scale


def test_python_stepping_is_bit_reproducible() -> None:
    A, B, C, D = _random_matrices(3, 8, True)
    artifact = _artifact(A, B, C, D)
    inputs = np.random.default_rng(5).normal(scale=3.0, size=(500, 3)).tolist()
    runs = []
    for _ in range(2):
        executor = ControllerExecutor(artifact, torque_limit_nm=2.0, rate_limit_nm_per_s=500.0)
        runs.append(([executor.step(*y) for y in inputs], executor.state.tobytes()))
    assert runs[0] == runs[1]


@pytest.mark.parametrize("anti_windup", [False, True])
def test_saturation_and_rate_limit_exact_steps(anti_windup: bool) -> None:
    executor = ControllerExecutor(_pi(), torque_limit_nm=3.0, rate_limit_nm_per_s=1000.0,
                                  anti_windup=anti_windup)
    up = [executor.step(5.0, 0.0, 0.0) for _ in range(5)]  # 1 Nm per 1 ms sample, then 3 Nm
    assert up == [1.0, 2.0, 3.0, 3.0, 3.0]
    assert executor.last_unlimited_nm > 3.0
    down = [executor.step(-5.0, 0.0, 0.0) for _ in range(20)]
    steps = np.diff([3.0, *down])
    assert np.all(steps >= -1.0 - 1e-15) and down[-1] == -3.0
    if not anti_windup:  # the limiter alone: full rate down to the limit
        assert down[:7] == [2.0, 1.0, 0.0, -1.0, -2.0, -3.0, -3.0]


def test_bumpless_start_holds_the_torque_it_takes_over() -> None:
    executor = ControllerExecutor(_pi(), torque_limit_nm=5.0, rate_limit_nm_per_s=100.0)
    executor.reset(1.2, 1.2, 0.0, motor_torque_nm=2.5)  # zero error: a steady state exists
    commands = [executor.step(1.2, 1.2, 0.0) for _ in range(100)]
    assert commands == pytest.approx([2.5] * 100, abs=1e-12)


@pytest.mark.parametrize(("seed", "n", "integrator"), [(1, 2, False), (2, 6, True), (3, 10, True)])
def test_bumpless_first_command_equals_the_applied_torque(
    seed: int, n: int, integrator: bool
) -> None:
    A, B, C, D = _random_matrices(seed, n, integrator)
    executor = ControllerExecutor(_artifact(A, B, C, D), torque_limit_nm=10.0,
                                  rate_limit_nm_per_s=1e6)
    executor.reset(0.8, 0.3, -12.0, motor_torque_nm=-1.7)
    x0 = executor.state
    assert float(C[0] @ x0 + D[0] @ [0.8, 0.3, -12.0]) == pytest.approx(-1.7, abs=1e-9)
    assert executor.step(0.8, 0.3, -12.0) == pytest.approx(-1.7, abs=1e-9)


@pytest.mark.parametrize("name", ["hinf_modified", "hinf_modified_fc", "hinf_sksT", "lqg",
                                  "pid", "cascade"])
def test_the_precomputed_bumpless_map_is_the_bumpless_state(name: str) -> None:
    """The executor restarts with a map computed when it is built (no SVD in the loop); for
    each committed artifact it gives the least-squares bumpless state, which holds the
    command it takes over."""
    from eps_rt.artifact import load_artifact
    from eps_rt.executor import bumpless_map, bumpless_state

    a = load_artifact(name)
    G, g = bumpless_map(a.A, a.B, a.C, a.D)
    rng = np.random.default_rng(7)
    for _ in range(5):
        y = rng.normal(size=3) * [1.0, 1.0, 20.0]
        u = float(rng.uniform(-3.0, 3.0))
        direct = bumpless_state(a.A, a.B, a.C, a.D, y, u)
        mapped = G @ y + g * u
        assert np.allclose(mapped, direct, rtol=1e-9, atol=1e-9 * np.max(np.abs(direct)))
        assert float(a.C[0] @ mapped + a.D[0] @ y) == pytest.approx(u, abs=1e-9)


def test_nonfinite_input_holds_state_and_ramps_to_zero() -> None:
    executor = ControllerExecutor(_pi(), torque_limit_nm=3.0, rate_limit_nm_per_s=1000.0)
    executor.reset(1.0, 0.0, 0.0, motor_torque_nm=2.5)
    state = executor.state
    held = [executor.step(1.0, bad, 0.0) for bad in (math.nan, math.inf, -math.inf, math.nan)]
    assert held == [1.5, 0.5, 0.0, 0.0]
    assert np.array_equal(executor.state, state) and executor.nonfinite_steps == 4
    assert math.isnan(executor.last_unlimited_nm)
    # finite again: continues from the held state, from 0 Nm within the rate limit
    assert executor.step(1.0, 0.0, 0.0) == 1.0


@st.composite
def _stable_artifacts(draw):
    n = draw(st.integers(1, 8))
    matrices = _random_matrices(draw(st.integers(0, 2**31)), n, draw(st.booleans()),
                                radius=draw(st.floats(0.0, 0.999)))
    scale = draw(st.sampled_from([1e-3, 1.0, 1e3]))
    A, B, C, D = matrices
    return _artifact(A, B * scale, C, D * scale)


_inputs = st.one_of(
    st.floats(-30.0, 30.0),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308]),
)


@settings(max_examples=120, deadline=None)
@given(
    artifact=_stable_artifacts(),
    torque_limit_nm=st.floats(0.1, 10.0),
    rate_limit_nm_per_s=st.one_of(st.floats(1.0, 1e5), st.just(math.inf)),
    anti_windup=st.booleans(),
    start_nm=st.one_of(st.none(), st.floats(-20.0, 20.0), st.just(math.nan)),
    inputs=st.lists(st.tuples(_inputs, _inputs, _inputs), min_size=1, max_size=150),
)
def test_command_never_leaves_the_limits(
    artifact, torque_limit_nm, rate_limit_nm_per_s, anti_windup, start_nm, inputs
) -> None:
    executor = ControllerExecutor(artifact, torque_limit_nm=torque_limit_nm,
                                  rate_limit_nm_per_s=rate_limit_nm_per_s,
                                  anti_windup=anti_windup)
    previous = 0.0
    if start_nm is not None:
        executor.reset(*inputs[0], motor_torque_nm=start_nm)
        previous = executor.last_command_nm
    du_max = rate_limit_nm_per_s * DT_S
    for y in inputs:
        command = executor.step(*y)
        assert math.isfinite(command)
        assert abs(command) <= torque_limit_nm
        # the rate limit, up to the rounding of prev +- du (a few ulps of 10 Nm)
        assert abs(command - previous) <= du_max + 1e-14
        previous = command
        assert np.all(np.isfinite(executor.state))


def _open_loop_saturated_state(anti_windup: bool, steps: int) -> tuple[float, float]:
    """PI with limit 1 Nm and a constant 1 Nm error it cannot remove: final and max |x|."""
    executor = ControllerExecutor(_pi(), torque_limit_nm=1.0, rate_limit_nm_per_s=math.inf,
                                  anti_windup=anti_windup)
    peak = 0.0
    for _ in range(steps):
        executor.step(1.0, 0.0, 0.0)
        peak = max(peak, abs(float(executor.state[0])))
    return float(executor.state[0]), peak


def test_anti_windup_keeps_the_state_bounded_under_sustained_saturation() -> None:
    # Riccati for A = C = 1, Q = R = 1: P^2 - P - 1 = 0, L = P / (P + 1) = (sqrt 5 - 1) / 2
    gain = (math.sqrt(5.0) - 1.0) / 2.0
    assert observer_gain(np.array([[1.0]]), np.array([[1.0]]))[0] == pytest.approx(gain)
    # fixed point of x = x + dt ki e + L (u_sat - x - kp e) with e = 1, u_sat = 1
    x_fixed = 1.0 - KP + DT_S * KI_PER_S / gain
    final, peak = _open_loop_saturated_state(True, 5000)
    assert final == pytest.approx(x_fixed, abs=1e-9) and peak <= 1.0
    # without anti-windup the integrator ramps by dt ki e per sample: 250 after 5 s
    final, peak = _open_loop_saturated_state(False, 5000)
    assert final == pytest.approx(5000 * DT_S * KI_PER_S, rel=1e-9)


def _saturation_episode(
    artifact: Artifact, anti_windup: bool, saturated_s: float = 1.0
) -> tuple[float, float]:
    """Closed loop on a first-order torque plant (gain 1, 20 ms lag), limit 2 Nm: a 5 Nm
    reference for ``saturated_s`` (unreachable), then 0.5 Nm. Returns the recovery time (until
    |T - 0.5| <= 0.05 Nm for good), s, and the peak state norm during the saturation."""
    executor = ControllerExecutor(artifact, torque_limit_nm=2.0, rate_limit_nm_per_s=1000.0,
                                  anti_windup=anti_windup)
    lag = math.exp(-DT_S / 0.02)
    torque_nm, last_outside, peak = 0.0, saturated_s, 0.0
    for k in range(round((saturated_s + 3.0) / DT_S)):
        t_s = k * DT_S
        reference = 5.0 if t_s < saturated_s else 0.5
        command = executor.step(reference, torque_nm, 0.0)
        torque_nm = lag * torque_nm + (1.0 - lag) * command
        if t_s < saturated_s:
            peak = max(peak, float(np.linalg.norm(executor.state)))
        elif abs(torque_nm - 0.5) > 0.05:
            last_outside = t_s
    return last_outside + DT_S - saturated_s, peak


def _recovery_time_s(artifact: Artifact, anti_windup: bool) -> float:
    return _saturation_episode(artifact, anti_windup)[0]


def _pi_with_lead_in_general_coordinates() -> Artifact:
    """PI plus a filtered derivative (3 states with a lag), under a random similarity."""
    a_f = math.exp(-DT_S / 0.005)
    A = np.diag([1.0, a_f, 0.5])
    B = np.array([[DT_S * KI_PER_S, -DT_S * KI_PER_S, 0.0],
                  [1 - a_f, -(1 - a_f), 0.0],
                  [0.0, 0.0, 0.1]])
    C = np.array([[1.0, -0.2, -0.05]])
    D = np.array([[KP + 0.2, -(KP + 0.2), 0.0]])
    T = np.eye(3) + 0.4 * np.random.default_rng(11).normal(size=(3, 3))
    Ti = np.linalg.inv(T)
    return _artifact(T @ A @ Ti, T @ B, C @ Ti, D)


@pytest.mark.parametrize("make", [_pi, _pi_with_lead_in_general_coordinates])
def test_anti_windup_recovers_faster_after_saturation(make) -> None:
    artifact = make()
    with_aw = _recovery_time_s(artifact, True)
    without = _recovery_time_s(artifact, False)
    assert with_aw < without
    assert with_aw <= 0.2  # DESIGN's settling-time target, met after a saturation episode
    assert without > 1.0  # the wound-up integrator needs seconds to unwind


@pytest.mark.parametrize("make", [_pi, _pi_with_lead_in_general_coordinates])
def test_state_stays_bounded_however_long_the_saturation(make) -> None:
    artifact = make()
    _, peak_1s = _saturation_episode(artifact, True, saturated_s=1.0)
    _, peak_3s = _saturation_episode(artifact, True, saturated_s=3.0)
    assert peak_3s == pytest.approx(peak_1s, rel=1e-6)  # settles: no growth with duration
    _, wound_1s = _saturation_episode(artifact, False, saturated_s=1.0)
    _, wound_3s = _saturation_episode(artifact, False, saturated_s=3.0)
    assert wound_3s > 2.5 * wound_1s and wound_1s > 10 * peak_1s  # grows with duration


def test_observer_gain_is_the_riccati_predictor_gain() -> None:
    A, _, C, _ = _random_matrices(21, 7, True)
    gain = observer_gain(A, C)
    P = scipy.linalg.solve_discrete_are(A.T, C.T, np.eye(7), C @ C.T)
    expected = (A @ P @ C.T / (C @ P @ C.T + C @ C.T)).ravel()
    assert np.allclose(gain, expected, rtol=1e-8, atol=1e-12)
    assert max(abs(np.linalg.eigvals(A - np.outer(gain, C)))) < 1.0


def test_anti_windup_refused_when_an_integrator_is_invisible() -> None:
    artifact = _artifact(np.diag([1.0, 0.5]), np.ones((2, 3)), [[0.0, 1.0]], np.zeros((1, 3)))
    with pytest.raises(ArtifactError, match="anti-windup: no stabilising observer gain"):
        ControllerExecutor(artifact, torque_limit_nm=1.0, rate_limit_nm_per_s=1.0)
    ControllerExecutor(artifact, torque_limit_nm=1.0, rate_limit_nm_per_s=1.0, anti_windup=False)


@pytest.mark.parametrize(("A", "C"), [
    # two integrators and a 0.5 pole: C sees x1 - x2 and x3, not x1 + x2; the observer's
    # Riccati step went singular (a numpy LinAlgError traceback from eps-rt run)
    (np.diag([1.0, 1.0, 0.5]), [[2.0, -2.0, 0.5]]),
    # the same hidden x1 + x2 beside an e^-0.1 pole: rounding put the observer's radius at
    # 0.9999999999999993 < 1, so it was taken (and refused in other coordinates)
    (np.diag([1.0, 1.0, math.exp(-0.1)]), [[2.0, -2.0, 1.0]]),
    (np.diag([1.0, 1.0, 0.5]), [[2.0, -2.0, 1.0]]),
])
def test_a_hidden_integrator_is_refused_whatever_the_rounding(A, C) -> None:
    """helper-72's review: an integrator C does not see got a traceback, an acceptance or
    the refusal depending on the other modes' rounding. The PBH test ([z I - A; c] losing
    rank at a unit-circle z) refuses each; a similarity transform changes nothing."""
    T = np.array([[1.0, 0.3, -0.2], [0.1, 1.0, 0.4], [0.0, -0.5, 1.0]])
    Ti = np.linalg.inv(T)
    for a, c in ((A, np.asarray(C)), (T @ A @ Ti, np.asarray(C) @ Ti)):
        artifact = _artifact(a, np.ones((3, 3)), c, np.zeros((1, 3)))
        with pytest.raises(ArtifactError, match="anti-windup: no stabilising observer gain"):
            ControllerExecutor(artifact, torque_limit_nm=1.0, rate_limit_nm_per_s=1.0)


def test_visible_integrators_still_get_a_stabilising_gain() -> None:
    """Two integrators that C sees through a 2x2 Jordan-free coupling (A = [[1, 1e-3], [0,
    0.9]]: one integrator and a lag feeding it), and a PI: a gain whose loop A - L C is
    Schur stable, by eigenvalues computed here."""
    from eps_rt.executor import observer_gain

    for A, C in ((np.array([[1.0, 1e-3], [0.0, 0.9]]), np.array([[1.0, 0.0]])),
                 (np.array([[1.0]]), np.array([[2.0]]))):
        gain = observer_gain(A, C)
        assert max(abs(np.linalg.eigvals(A - np.outer(gain, C.ravel())))) < 1.0


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"torque_limit_nm": 0.0, "rate_limit_nm_per_s": 1.0}, "torque_limit_nm = 0.0"),
        ({"torque_limit_nm": math.nan, "rate_limit_nm_per_s": 1.0}, "torque_limit_nm = nan"),
        ({"torque_limit_nm": 1.0, "rate_limit_nm_per_s": -1.0}, "rate_limit_nm_per_s = -1.0"),
        ({"torque_limit_nm": 1.0, "rate_limit_nm_per_s": 1.0, "implementation": "c"},
         "implementation = 'c'"),
    ],
)
def test_bad_limits_are_config_errors(kwargs: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        ControllerExecutor(_pi(), **kwargs)


class _Offset:
    """A real (trivial) compensator kind: a constant torque, with a NaN switch."""

    def __init__(self, spec, dt_s: float) -> None:
        self.offset_nm = float(spec["offset_nm"])
        self.resets = 0

    def reset(self) -> None:
        self.resets += 1

    def step(self, torque_ref_nm, torque_nm, rotor_velocity_radps, u_lti_nm) -> float:
        return math.nan if torque_ref_nm == 99.0 else self.offset_nm


def test_friction_compensation_is_added_before_the_limits(monkeypatch) -> None:
    monkeypatch.setitem(friction.KINDS, "test_offset", _Offset)
    assert friction.make_compensator(None, DT_S) is None
    executor = ControllerExecutor(_pi(friction_compensation={"kind": "test_offset",
                                                             "offset_nm": 0.25}),
                                  torque_limit_nm=1.0, rate_limit_nm_per_s=math.inf)
    assert isinstance(executor._friction, friction.FrictionCompensator)
    executor.reset(0.0, 0.0, 0.0)
    assert executor._friction.resets == 1
    assert executor.step(0.1, 0.0, 0.0) == pytest.approx(KP * 0.1 + 0.25)
    assert executor.last_friction_nm == 0.25
    assert executor.step(99.0, 0.0, 0.0) == 0.0  # a NaN compensation is a safe hold
    big = ControllerExecutor(_pi(friction_compensation={"kind": "test_offset",
                                                        "offset_nm": 100.0}),
                             torque_limit_nm=1.0, rate_limit_nm_per_s=math.inf)
    assert big.step(0.0, 0.0, 0.0) == 1.0


class _Scripted:
    """A compensator kind replaying drawn outputs (NaN, inf and huge values included)."""

    outputs: tuple[float, ...] = ()

    def __init__(self, spec, dt_s: float) -> None:
        self._index = 0

    def reset(self) -> None:
        self._index = 0

    def step(self, torque_ref_nm, torque_nm, rotor_velocity_radps, u_lti_nm) -> float:
        value = self.outputs[self._index % len(self.outputs)]
        self._index += 1
        return value


@settings(max_examples=60, deadline=None)
@given(
    outputs=st.lists(_inputs, min_size=1, max_size=20),
    inputs=st.lists(st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.floats(-100, 100)),
                    min_size=1, max_size=80),
)
def test_no_compensator_output_can_break_the_limits(outputs: list, inputs: list) -> None:
    _Scripted.outputs = tuple(outputs)
    friction.KINDS["test_scripted"] = _Scripted
    try:
        executor = ControllerExecutor(_pi(friction_compensation={"kind": "test_scripted"}),
                                      torque_limit_nm=2.0, rate_limit_nm_per_s=300.0)
    finally:
        del friction.KINDS["test_scripted"]
    previous = 0.0
    for y in inputs:
        command = executor.step(*y)
        assert math.isfinite(command) and abs(command) <= 2.0
        assert abs(command - previous) <= 0.3 + 1e-14
        previous = command


def _fc_executor(rate_limit_nm_per_s: float = 100.0) -> ControllerExecutor:
    """The committed friction-compensated H-infinity artifact, after 0.3 s of a 1 Nm 3 Hz
    sine with the rotor moving (30 rad/s amplitude), so its compensator is at work."""
    from eps_rt.artifact import load_artifact

    executor = ControllerExecutor(load_artifact("hinf_modified_fc"), torque_limit_nm=4.0,
                                  rate_limit_nm_per_s=rate_limit_nm_per_s)
    executor.reset(0.0, 0.0, 0.0)
    for k in range(300):
        phase = 2.0 * math.pi * 3.0 * k * executor.dt_s
        executor.step(math.sin(phase), 0.8 * math.sin(phase), 30.0 * math.cos(phase))
    return executor


def test_a_safe_hold_has_no_lti_or_friction_part() -> None:
    """A held step commands neither C x + D y nor the compensator's torque: last_lti_nm,
    last_friction_nm and so last_unlimited_nm are NaN then (not 0 Nm, which would read as
    'the compensator gave nothing', nor the previous step's parts, which were not applied).
    Both ways a step is held here: a NaN input (the compensator is not stepped) and a huge
    finite torque (the compensator's torque-error rate, 1e308 Nm in 1 ms, overflows: NaN; a
    1e308 rad/s rotor velocity is no hold, its command is only saturated). The command
    goes 0.1 Nm (100 Nm/s * 1 ms) towards 0, the state stays, and the next finite step has
    both parts again, adding up to the unlimited command."""
    executor = _fc_executor()
    assert math.isfinite(executor.last_friction_nm) and executor.last_friction_nm != 0.0
    assert executor.last_unlimited_nm == executor.last_lti_nm + executor.last_friction_nm
    for inputs in ((0.5, math.nan, 1.0), (0.5, 1e308, 1.0)):
        before, state = executor.last_command_nm, executor.state
        held = executor.nonfinite_steps
        command = executor.step(*inputs)
        assert abs(before) > 0.1 and command == math.copysign(abs(before) - 0.1, before)
        assert executor.nonfinite_steps == held + 1
        assert np.array_equal(executor.state, state)
        assert math.isnan(executor.last_lti_nm) and math.isnan(executor.last_friction_nm)
        assert math.isnan(executor.last_unlimited_nm)
    executor.step(0.5, 0.4, 10.0)
    assert math.isfinite(executor.last_lti_nm) and math.isfinite(executor.last_friction_nm)
    assert executor.last_unlimited_nm == executor.last_lti_nm + executor.last_friction_nm


def test_a_held_step_reaches_the_service_only_as_a_stop() -> None:
    """What of a safe hold the service sends, logs and replays: ControlCore (built as the
    service builds it) never reads the executor's NaN parts; it sees the hold counted and
    stops with NAN_VALUE, logs the controller output as NaN (null in /eps/cycle) by its own
    rule, and sends a finite command one rate step at most from the last one."""
    from eps_rt.artifact import load_artifact
    from eps_rt.config import load_config
    from eps_rt.core import CoreInputs, build_core
    from eps_rt.safety import Fault, State

    config = load_config({"limits.rate_limit_nm_per_s": 100.0}, env={})
    core = build_core(config, load_artifact("hinf_modified_fc"))
    out = None
    for k in range(300):
        phase = 2.0 * math.pi * 3.0 * k * config.dt_s
        out = core.step(k, CoreInputs(math.sin(phase), 0.8 * math.sin(phase),
                                      30.0 * math.cos(phase), 0, 0, 0))
    assert out.state == State.ACTIVE and math.isfinite(out.controller_torque_nm)
    last = out.motor_torque_cmd_nm
    out = core.step(300, CoreInputs(0.5, 1e308, 1.0, 0, 0, 0))   # finite: no input fault
    assert math.isnan(core.executor.last_friction_nm)
    assert out.stop & Fault.NAN_VALUE and out.faults & Fault.NAN_VALUE
    assert out.state not in (State.ACTIVE, State.DEGRADED) and not out.control_active
    assert math.isnan(out.controller_torque_nm)
    assert math.isfinite(out.motor_torque_cmd_nm)
    assert abs(out.motor_torque_cmd_nm - last) <= 100.0 * config.dt_s + 1e-12


def test_numpy_stepping_equals_python_stepping_under_both_limits() -> None:
    """The numpy path (orders above PYTHON_MAX_ORDER) is the same controller as the compiled
    one: with the limits biting (so anti-windup's L (u_cmd - u) is not 0) both give the same
    commands and states to rounding. The unlimited test cannot tell a numpy path that left
    out the observer term."""
    A, B, C, D = _random_matrices(4, 6, True)
    artifact = _artifact(A, B, C, D)
    inputs = np.random.default_rng(8).normal(scale=5.0, size=(400, 3))
    runs = {}
    for implementation in ("python", "numpy"):
        executor = ControllerExecutor(artifact, torque_limit_nm=0.5, rate_limit_nm_per_s=200.0,
                                      implementation=implementation)
        commands = [executor.step(*y) for y in inputs]
        runs[implementation] = (np.array(commands), executor.state)
    (u_py, x_py), (u_np, x_np) = runs["python"], runs["numpy"]
    assert np.count_nonzero(np.abs(u_py) == 0.5) > 50          # the limit bites
    assert np.max(np.abs(u_np - u_py)) <= 1e-12
    assert np.allclose(x_np, x_py, rtol=1e-10, atol=1e-12)


def test_auto_compiles_up_to_order_14_and_steps_numpy_above() -> None:
    for n, expected in ((14, "python"), (15, "numpy")):
        A, B, C, D = _random_matrices(n, n, False)
        executor = ControllerExecutor(_artifact(A, B, C, D), torque_limit_nm=1.0,
                                      rate_limit_nm_per_s=1.0)
        assert executor.implementation == expected, n


def test_reset_takes_over_at_most_the_torque_limit() -> None:
    """motor_torque_nm beyond the limit is clamped to it (reset's docstring): the restart
    holds 3 Nm, not the 10 Nm given (which the rate clamp around it would then keep sending
    beyond the limit); a non-finite torque counts as 0."""
    executor = ControllerExecutor(_pi(), torque_limit_nm=3.0, rate_limit_nm_per_s=100.0)
    executor.reset(1.2, 1.2, 0.0, motor_torque_nm=10.0)
    assert executor.last_command_nm == 3.0 and executor.last_lti_nm == 3.0
    commands = [executor.step(1.2, 1.2, 0.0) for _ in range(20)]
    assert commands == pytest.approx([3.0] * 20, abs=1e-12)
    executor.reset(1.2, 1.2, 0.0, motor_torque_nm=-10.0)
    assert executor.last_command_nm == -3.0
    assert executor.step(1.2, 1.2, 0.0) == pytest.approx(-3.0, abs=1e-12)
    executor.reset(1.2, 1.2, 0.0, motor_torque_nm=math.nan)
    assert executor.last_command_nm == 0.0
    assert executor.step(1.2, 1.2, 0.0) == pytest.approx(0.0, abs=1e-12)


# ---- rules that hand mutations of the executor showed no test held (helper-66) -------------

@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"torque_limit_nm": math.inf, "rate_limit_nm_per_s": 1.0},
         "torque_limit_nm = inf must be positive, finite"),
        ({"torque_limit_nm": 1.0, "rate_limit_nm_per_s": math.nan},
         "rate_limit_nm_per_s = nan must be positive"),
        ({"torque_limit_nm": 1.0, "rate_limit_nm_per_s": 0.0},
         "rate_limit_nm_per_s = 0.0 must be positive"),
    ],
)
def test_a_limit_that_clamps_nothing_or_freezes_the_command_is_refused(
    kwargs: dict, message: str
) -> None:
    """An infinite torque limit saturates nothing; a NaN rate limit makes both clamp bounds
    NaN, so every comparison with them is false and the unlimited command goes out; a rate
    limit of 0 freezes the command. The class refuses all three (a limit is > 0, the torque
    limit finite), as it does 0 Nm and a negative rate."""
    with pytest.raises(ConfigError, match=message):
        ControllerExecutor(_pi(), **kwargs)


def _pi_at(dt_s: float) -> Artifact:
    doc = artifact_to_dict(name="pi", dt_s=dt_s, A=[[1.0]],
                           B=[[dt_s * KI_PER_S, -dt_s * KI_PER_S, 0.0]], C=[[1.0]],
                           D=[[KP, -KP, -KW]], design={})
    return parse_artifact(dumps_artifact(doc))


def test_the_rate_step_is_the_rate_limit_times_the_artifacts_sample_time() -> None:
    """rate_limit_nm_per_s * artifact.dt_s per sample (the class docstring): a 2 ms artifact
    at 100 Nm/s moves at most 0.2 Nm a sample (0.1 Nm is a 1 ms sample's step), towards a
    10 Nm demand (KP * 5 Nm of error) and, in a safe hold, back towards 0."""
    executor = ControllerExecutor(_pi_at(0.002), torque_limit_nm=3.0, rate_limit_nm_per_s=100.0)
    up = [executor.step(5.0, 0.0, 0.0) for _ in range(3)]
    assert up == pytest.approx([0.2, 0.4, 0.6], abs=1e-12)
    assert executor.step(5.0, math.nan, 0.0) == pytest.approx(0.4, abs=1e-12)


def test_a_controller_whose_output_ignores_its_state_gets_a_zero_observer_gain() -> None:
    """observer_gain's docstring: zeros when C = 0 (the state cannot wind the command up), so
    anti-windup (the default) accepts such an artifact. Its command is D y alone: KP * 0.2 Nm
    of error. The bumpless start of C = 0 is the least-squares steady state for the inputs
    (bumpless_state): (1 - 0.5) x = 1 * 2 Nm gives x = 4; no state can hold the 1 Nm taken
    over, so the rate limit bounds the step from it (1 + 100 Nm/s * 1 ms)."""
    A = np.diag([0.5, 0.9])
    C = np.zeros((1, 2))
    assert np.array_equal(observer_gain(A, C), np.zeros(2))
    artifact = _artifact(A, [[1.0, 0.0, 0.0], [0.0, 0.0, 0.0]], C, [[KP, -KP, 0.0]])
    executor = ControllerExecutor(artifact, torque_limit_nm=3.0, rate_limit_nm_per_s=100.0)
    executor.reset(2.0, 0.0, 0.0, motor_torque_nm=1.0)
    assert executor.state == pytest.approx([4.0, 0.0], abs=1e-12)
    assert executor.step(2.0, 0.0, 0.0) == pytest.approx(1.1, abs=1e-12)
    free = ControllerExecutor(artifact, torque_limit_nm=3.0, rate_limit_nm_per_s=math.inf)
    assert free.step(0.3, 0.1, 0.0) == pytest.approx(KP * 0.2, abs=1e-12)


def test_a_restart_beyond_the_limit_sets_the_state_of_the_clamped_torque() -> None:
    """reset clamps motor_torque_nm to the limit, and the state is the one of the clamped
    torque: the first step's unlimited output (C x + D y) is 3 Nm, not the 10 Nm given. With
    the state of 10 Nm the command would stay saturated at 3 Nm for as long as the
    controller takes to unwind 7 Nm."""
    executor = ControllerExecutor(_pi(), torque_limit_nm=3.0, rate_limit_nm_per_s=100.0)
    executor.reset(1.2, 1.2, 0.0, motor_torque_nm=10.0)
    executor.step(1.2, 1.2, 0.0)
    assert executor.last_unlimited_nm == pytest.approx(3.0, abs=1e-12)


def test_a_restart_on_inputs_that_overflow_the_state_starts_from_zero() -> None:
    """Finite inputs near the float64 limit make the bumpless state overflow to inf; reset
    sets the state to 0 then (its comment: an overflow is caught), so the next ordinary step
    is a normal one (KP * 0.5 Nm from a zero state), not a safe hold on an infinite state
    that would hold for ever."""
    executor = ControllerExecutor(_pi(), torque_limit_nm=3.0, rate_limit_nm_per_s=math.inf)
    executor.reset(1e308, -1e308, 1e308, motor_torque_nm=0.0)
    assert np.array_equal(executor.state, [0.0])
    assert executor.step(0.5, 0.0, 0.0) == pytest.approx(KP * 0.5, abs=1e-12)
    assert executor.nonfinite_steps == 0


@pytest.mark.parametrize("index", [0, 1, 2])
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_a_nonfinite_input_holds_even_where_the_controller_has_no_coefficient(
    index: int, bad: float
) -> None:
    """The module docstring: a NaN or inf input makes the step a safe hold. An artifact whose
    coefficients on that input are all zero (the compiled code skips zero terms, so the bad
    value would never reach the output) must hold all the same: the command goes 0.1 Nm
    (100 Nm/s * 1 ms) towards 0 from 0.5 Nm, the state stays, the hold is counted."""
    B = np.array([[0.01, -0.01, 0.001]])
    D = np.array([[0.5, -0.5, -0.01]])
    B[0, index] = D[0, index] = 0.0
    executor = ControllerExecutor(_artifact([[0.9]], B, [[1.0]], D), torque_limit_nm=3.0,
                                  rate_limit_nm_per_s=100.0)
    executor.reset(0.0, 0.0, 0.0, motor_torque_nm=0.5)
    state = executor.state
    inputs = [0.0, 0.0, 0.0]
    inputs[index] = bad
    assert executor.step(*inputs) == pytest.approx(0.4, abs=1e-12)
    assert executor.nonfinite_steps == 1
    assert np.array_equal(executor.state, state)


def test_an_output_that_overflows_is_a_safe_hold_without_anti_windup_too() -> None:
    """A torque of 1e308 Nm is finite, but KP times it overflows the output to -inf: a safe
    hold (module docstring: a non-finite output), so from -0.5 Nm the command goes 0.1 Nm
    towards 0. Without anti-windup no infinite correction reaches the state to show it, and
    taking the -inf to the clamp would command the rate-limited -0.6 Nm, away from 0."""
    executor = ControllerExecutor(_pi(), torque_limit_nm=3.0, rate_limit_nm_per_s=100.0,
                                  anti_windup=False)
    executor.reset(0.0, 0.0, 0.0, motor_torque_nm=-0.5)
    assert executor.step(0.0, 1e308, 0.0) == pytest.approx(-0.4, abs=1e-12)
    assert executor.nonfinite_steps == 1


class _Recording:
    """A compensator kind that records the u_lti_nm it is given and adds 0.1 Nm."""

    seen: ClassVar[list[float]] = []

    def __init__(self, spec, dt_s: float) -> None:
        pass

    def reset(self) -> None:
        pass

    def step(self, torque_ref_nm, torque_nm, rotor_velocity_radps, u_lti_nm) -> float:
        self.seen.append(u_lti_nm)
        return 0.1


def test_the_compensator_is_given_this_samples_lti_output(monkeypatch) -> None:
    """FrictionCompensator.step's u_lti_nm is this sample's output of the LTI part (before
    limits), C x + D y: for the PI at 0.1 Nm of error KP * 0.1 = 0.2 Nm from the zero state,
    then 0.2 + dt * KI * 0.1 = 0.205 Nm; not the command applied last (0, then 0.3 Nm)."""
    monkeypatch.setitem(friction.KINDS, "test_recording", _Recording)
    monkeypatch.setattr(_Recording, "seen", [])
    executor = ControllerExecutor(_pi(friction_compensation={"kind": "test_recording"}),
                                  torque_limit_nm=3.0, rate_limit_nm_per_s=math.inf)
    commands = [executor.step(0.1, 0.0, 0.0) for _ in range(2)]
    assert _Recording.seen == pytest.approx([0.2, 0.205], abs=1e-12)
    assert commands == pytest.approx([0.3, 0.305], abs=1e-12)
