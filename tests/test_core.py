"""ControlCore: limits and rate limit whatever the inputs, stop ramp, bumpless start, replay."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from eps_rt.artifact import load_artifact, write_artifact
from eps_rt.core import ControlCore, CoreInputs
from eps_rt.errors import ConfigError
from eps_rt.executor import ControllerExecutor
from eps_rt.safety import Fault, SafetyConfig, State

DT = 1e-3
LIMIT, RATE = 4.0, 1000.0


@pytest.fixture(scope="module")
def pi_artifact(tmp_path_factory: pytest.TempPathFactory):
    """A PI controller on e = r - y (gains large enough to saturate): u = 2 e + 200 sum(e dt)."""
    path = tmp_path_factory.mktemp("art") / "pi.json"
    write_artifact(path, name="pi_test", dt_s=DT, A=[[1.0]], B=[[DT, -DT, 0.0]], C=[[200.0]],
                   D=[[2.0, -2.0, 0.0]], design={"method": "test PI"})
    return load_artifact(path)


def make_core(artifact, **safety) -> ControlCore:
    executor = ControllerExecutor(artifact, torque_limit_nm=LIMIT, rate_limit_nm_per_s=RATE)
    return ControlCore(executor, dt_s=DT, torque_limit_nm=LIMIT, rate_limit_nm_per_s=RATE,
                       safety=SafetyConfig(**safety))


def ok(r: float = 1.0, y: float = 0.0, w: float = 0.0, **kw) -> CoreInputs:
    return CoreInputs(r, y, w, kw.pop("a_t", 0), kw.pop("a_v", 0), kw.pop("a_r", 0), **kw)


values = st.one_of(st.floats(-1e6, 1e6), st.just(math.nan), st.just(math.inf),
                   st.just(-math.inf), st.floats(-2, 2))
ages = st.one_of(st.just(0), st.just(-1), st.integers(0, 20))
cycle_inputs = st.builds(
    CoreInputs, values, values, values, ages, ages, ages, st.booleans(),
    st.sampled_from([0, int(Fault.BUS_ERROR), int(Fault.TX_BUFFER_FULL),
                     int(Fault.SENSOR_STATUS), int(Fault.LOOP_OVERRUN), int(Fault.BUS_OFF)]),
    st.integers(0, 3))


@settings(max_examples=150, deadline=None)
@given(st.lists(st.one_of(cycle_inputs, st.just(None)), min_size=1, max_size=300),
       st.sampled_from(["never", "auto"]))
def test_command_never_exceeds_limit_or_rate_whatever_the_inputs(pi_artifact, stream,
                                                                 recovery) -> None:
    core = make_core(pi_artifact, recovery=recovery, recovery_ticks=5)
    previous = 0.0
    for k, inputs in enumerate(stream):
        out = core.step(k, inputs if inputs is not None else ok())
        u = out.motor_torque_cmd_nm
        assert math.isfinite(u)
        assert abs(u) <= LIMIT
        assert abs(u - previous) <= RATE * DT * (1 + 1e-12)
        if out.state not in (State.ACTIVE, State.DEGRADED):
            assert not out.control_active
        previous = u


_SATURATE_THEN_STALL = [(CoreInputs(2.0, 0.0, 0.0, 0, 0, 0), 1)] * 6 + [
    (CoreInputs(2.0, 0.0, 0.0, 50, 50, 0), 30)] * 3
"""4 Nm, then a sensor timeout whose ramp cycles come 30 periods apart (a ramp step of 1.2 Nm
that only a clamp widened by the gap would send)."""


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(st.one_of(cycle_inputs, st.just(None)), st.integers(1, 40)),
                min_size=1, max_size=200),
       st.sampled_from(["never", "auto"]))
@example(_SATURATE_THEN_STALL, "never")
def test_limits_hold_per_cycle_run_whatever_the_deadlines_missed(pi_artifact, stream,
                                                                 recovery) -> None:
    """Cycles that run after missed deadlines (grid gaps of 1-40 periods, as a stalled loop
    gives): the limit and one period's rate step per cycle run still hold (the stop ramp
    counts the periods, 0a7489a, but never past the rate clamp), and outside ACTIVE and
    DEGRADED the command only moves towards 0."""
    core = make_core(pi_artifact, recovery=recovery, recovery_ticks=5)
    previous, k = 0.0, 0
    for inputs, gap in stream:
        out = core.step(k, inputs if inputs is not None else ok())
        u = out.motor_torque_cmd_nm
        assert math.isfinite(u) and abs(u) <= LIMIT
        assert abs(u - previous) <= RATE * DT * (1 + 1e-12)
        if out.state not in (State.ACTIVE, State.DEGRADED):
            assert not out.control_active
            assert abs(u) <= abs(previous) and u * previous >= 0.0
        previous = u
        k += gap


def test_timeout_ramps_to_zero_within_ramp_time_with_control_inactive(pi_artifact) -> None:
    core = make_core(pi_artifact, ramp_time_s=0.1)
    k = 0
    while core.command_nm < LIMIT:                       # saturate: large error, integrator
        core.step(k, ok(r=2.0))
        k += 1
    stop_k = k
    outs = []
    for k in range(stop_k, stop_k + 200):                # sensors go silent
        outs.append(core.step(k, ok(r=2.0, a_t=k - stop_k + 11, a_v=k - stop_k + 11)))
    assert outs[0].state is State.SAFE_STOP and outs[0].stop == Fault.SENSOR_TIMEOUT
    assert not any(o.control_active for o in outs)
    cmds = [o.motor_torque_cmd_nm for o in outs]
    assert cmds[99] == 0.0 and cmds[98] > 0.0             # 0.1 s at 1 kHz from 4 Nm
    assert all(c == 0.0 for c in cmds[99:])
    assert all(b <= a for a, b in itertools.pairwise(cmds))


def test_stop_ramp_keeps_its_wall_time_when_cycles_run_late(pi_artifact) -> None:
    """Deadlines missed during a stop: the ramp counts periods, not cycles run, so the
    command is 0 within ramp_time_s of wall time (at a third of the cycles, 4 Nm took 3x
    the 0.1 s before); the change per cycle stays within the rate limit."""
    core = make_core(pi_artifact, ramp_time_s=0.1)
    k = 0
    while core.command_nm < LIMIT:
        core.step(k, ok(r=2.0))
        k += 1
    stop_k = k
    cmds, ks = [], []
    for k in range(stop_k, stop_k + 300, 3):             # every third deadline runs
        out = core.step(k, ok(r=2.0, a_t=k - stop_k + 11, a_v=k - stop_k + 11))
        assert out.state is State.SAFE_STOP
        cmds.append(out.motor_torque_cmd_nm)
        ks.append(k)
    zero = ks[cmds.index(0.0)] - stop_k                  # periods from the stop to 0 Nm
    assert 97 <= zero <= 100                             # 0.1 s at 1 kHz (step of 3 periods)
    assert all(abs(b - a) <= RATE * DT for a, b in itertools.pairwise([LIMIT, *cmds]))


def test_bumpless_start_first_command_is_the_current_one(pi_artifact) -> None:
    core = make_core(pi_artifact)
    out = core.step(0, ok(r=0.5, y=0.2))                 # INIT -> ACTIVE with an error of 0.3
    assert out.previous_state is State.INIT and out.state is State.ACTIVE
    assert abs(out.motor_torque_cmd_nm) < 1e-12
    assert core.step(1, ok(r=0.5, y=0.2)).motor_torque_cmd_nm == pytest.approx(0.3 * 200 * DT)


def test_nan_controller_output_latches_fault(pi_artifact) -> None:
    core = make_core(pi_artifact)
    core.step(0, ok())
    out = core.step(1, ok(y=math.nan))
    assert out.state is State.FAULT and out.faults & Fault.NAN_VALUE
    assert all(core.step(k, ok()).state is State.FAULT for k in range(2, 2000))


def test_overflow_inside_the_controller_stops_like_a_nan(pi_artifact) -> None:
    """Finite inputs whose error overflows (1e308 - -1e308 = inf): the executor holds its
    state and ramps, and the safety layer must hear of it: NaN fault, ControlActive = 0."""
    core = make_core(pi_artifact)
    for k in range(50):
        core.step(k, ok(r=1.0, y=0.9))
    last = core.command_nm
    assert last > 0.0
    out = core.step(50, ok(r=1e308, y=-1e308))
    assert out.state is State.FAULT and out.stop == Fault.NAN_VALUE
    assert not out.control_active and math.isnan(out.controller_torque_nm)
    assert out.motor_torque_cmd_nm == pytest.approx(max(0.0, last - LIMIT / 0.1 * DT))
    assert all(not core.step(k, ok()).control_active for k in range(51, 300))
    assert core.command_nm == 0.0


def test_same_inputs_give_bitwise_identical_commands(pi_artifact) -> None:
    """Replay's premise: the core is deterministic given the logged inputs."""
    stream = [ok(r=math.sin(k * 0.01), y=0.3 * math.sin(k * 0.013 + 1), w=0.1 * k % 3,
                 a_t=k % 5, rx_rejected=int(k % 97 == 0)) for k in range(3000)]
    a, b = make_core(pi_artifact), make_core(pi_artifact)
    ua = [a.step(k, x).motor_torque_cmd_nm for k, x in enumerate(stream)]
    ub = [b.step(k, x).motor_torque_cmd_nm for k, x in enumerate(stream)]
    assert [u.hex() for u in ua] == [u.hex() for u in ub]
    assert max(map(abs, ua)) > 0.1


def test_ramp_steeper_than_the_rate_limit_is_refused(pi_artifact, tmp_path: Path) -> None:
    executor = ControllerExecutor(pi_artifact, torque_limit_nm=4.0, rate_limit_nm_per_s=10.0)
    with pytest.raises(ConfigError, match=r"safety.ramp_time_s = 0.1 s needs a slope of 40"):
        ControlCore(executor, dt_s=DT, torque_limit_nm=4.0, rate_limit_nm_per_s=10.0,
                    safety=SafetyConfig(ramp_time_s=0.1))
    # the boundary: a rate limit of the ramp's own 40 Nm/s is accepted, one a hair below not
    at_slope = ControllerExecutor(pi_artifact, torque_limit_nm=4.0, rate_limit_nm_per_s=40.0)
    ControlCore(at_slope, dt_s=DT, torque_limit_nm=4.0, rate_limit_nm_per_s=40.0,
                safety=SafetyConfig(ramp_time_s=0.1))
    below = ControllerExecutor(pi_artifact, torque_limit_nm=4.0, rate_limit_nm_per_s=39.9)
    with pytest.raises(ConfigError, match=r"needs a slope of 40 Nm/s, above .* = 39.9"):
        ControlCore(below, dt_s=DT, torque_limit_nm=4.0, rate_limit_nm_per_s=39.9,
                    safety=SafetyConfig(ramp_time_s=0.1))


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(-50.0, 50.0), min_size=1, max_size=200),
       st.sampled_from([(3.9995, 333.3333), (2.0004, 1000.0), (2.0006, 1000.0),
                        (4.0, 1000.0)]))
@example([50.0] * 100, (2.0006, 1000.0))
def test_command_on_the_bus_stays_within_limits_that_are_off_its_grid(pi_artifact, refs,
                                                                      limits) -> None:
    """The value the ECU decodes, not only the core's float: MotorTorqueRequest has 1 mNm
    resolution, so a limit of 3.9995 Nm clamped before the bus's rounding went out as
    4.000 Nm, and a 0.3333 Nm step as 0.334 Nm. 2.0006 Nm is rounded down to 2.000 Nm, not
    to the nearer 2.001 Nm beyond it."""
    from eps_rt.codec import Packer, Parser
    from eps_rt.config import load_config
    from eps_rt.core import build_core

    limit, rate = limits
    cfg = load_config({"limits.torque_limit_nm": limit, "limits.rate_limit_nm_per_s": rate,
                       "service.reference": "step"}, env={})
    core = build_core(cfg, pi_artifact)
    packer, parser = Packer(), Parser(messages=["EPS_MotorTorqueCmd"])
    sent_before = 0.0
    for k, r in enumerate([*refs, *([0.0] * 20)]):
        out = core.step(k, ok(r=r))
        frame = parser.feed(packer.pack("EPS_MotorTorqueCmd", {
            "MotorTorqueRequest": out.motor_torque_cmd_nm, "ControlActive": 1}), k)
        sent = frame.values["MotorTorqueRequest"]
        assert sent == pytest.approx(out.motor_torque_cmd_nm, abs=1e-12)   # sent as computed
        assert abs(sent) <= limit + 1e-12
        assert abs(sent - sent_before) <= rate * DT + 1e-12
        sent_before = sent


def test_a_rate_step_below_the_command_resolution_is_refused(pi_artifact) -> None:
    executor = ControllerExecutor(pi_artifact, torque_limit_nm=0.05, rate_limit_nm_per_s=0.5)
    with pytest.raises(ConfigError, match="below the command resolution"):
        ControlCore(executor, dt_s=DT, torque_limit_nm=0.05, rate_limit_nm_per_s=0.5,
                    safety=SafetyConfig(ramp_time_s=0.5), resolution_nm=1e-3)


@pytest.mark.parametrize("field", ["y", "w", "r"])
def test_a_nan_sample_latches_a_fault_even_before_the_controller_runs(pi_artifact,
                                                                      field: str) -> None:
    """In INIT (another sample has not arrived yet) the controller does not run, so only the
    core's own input check can see a NaN sample: it is a NAN_VALUE fault, latched, as in
    ACTIVE (where the executor's safe hold would also catch it)."""
    core = make_core(pi_artifact)
    missing = {"a_t": -1} if field == "w" else {"a_v": -1}
    waiting = ok(**missing, **{field: math.nan})
    out = core.step(0, waiting)
    assert out.state is State.FAULT and out.stop & Fault.NAN_VALUE
    assert not out.control_active and out.motor_torque_cmd_nm == 0.0
    # a missing sample (age -1) whose placeholder is NaN is no fault
    core = make_core(pi_artifact)
    assert core.step(0, ok(w=math.nan, a_v=-1)).state is State.INIT


def test_auto_recovery_waits_for_the_ramp_and_restarts_the_controller(pi_artifact) -> None:
    """recovery = auto, recovery_ticks 5: after a sensor timeout from the 4 Nm limit the core
    stays in SAFE_STOP until its ramp (0.1 s at 40 Nm/s) reached 0 Nm, however clean the
    inputs are, and the controller re-armed then starts from its bumpless state: its first
    command is the 0 Nm it takes over, not its wound-up integrator's."""
    core = make_core(pi_artifact, recovery="auto", recovery_ticks=5, ramp_time_s=0.1)
    k = 0
    while core.command_nm < LIMIT:
        core.step(k, ok(r=2.0))
        k += 1
    assert core.step(k, ok(r=2.0, a_t=11)).state is State.SAFE_STOP
    states, commands = [], []
    for j in range(1, 130):
        out = core.step(k + j, ok(r=2.0))
        states.append(out.state)
        commands.append(out.motor_torque_cmd_nm)
    first_zero = commands.index(0.0)
    rearm = states.index(State.INIT)
    assert all(s is State.SAFE_STOP for s in states[:rearm])
    assert rearm > first_zero >= 98                     # 4 Nm at 0.04 Nm per cycle
    assert states[rearm + 1] is State.ACTIVE
    assert commands[rearm + 1] == pytest.approx(0.0, abs=1e-12)
    assert commands[rearm + 2] == pytest.approx(2.0 * 200 * DT, abs=1e-3)  # the PI from 0


def test_degraded_and_back_run_the_controller_on_without_a_restart(pi_artifact) -> None:
    """The bumpless reset is for entering the closed loop (INIT -> ACTIVE, a re-arm), not
    for ACTIVE <-> DEGRADED, where the same controller runs on: the PI's command keeps rising
    by 200 x 0.3 Nm x 1 ms = 0.06 Nm per cycle through a stale sample (DEGRADED) and the
    recovery 10 clean cycles later. A reset there would hold the command for a cycle."""
    core = make_core(pi_artifact)
    states, commands = [], []
    for k in range(25):
        out = core.step(k, ok(r=0.5, y=0.2, a_t=4 if k == 6 else 0))
        states.append(out.state)
        commands.append(out.motor_torque_cmd_nm)
    assert states[6] is State.DEGRADED and states[16] is State.ACTIVE
    assert states[7:16] == [State.DEGRADED] * 9
    steps = [b - a for a, b in itertools.pairwise(commands[1:])]
    assert steps == pytest.approx([0.3 * 200 * DT] * len(steps), abs=1e-12)


# ---- helper-70's mutants of core.py (each test names what it pins down)

def _stiff_pi(tmp_path: Path, dt: float):
    """u = 2 e + 1e5 sum(e dt): its integrator alone moves the command by far more than any
    rate step, so the clamps decide every command."""
    path = tmp_path / f"pi_{round(1 / dt)}.json"
    write_artifact(path, name="pi_rate", dt_s=dt, A=[[1.0]], B=[[dt, -dt, 0.0]], C=[[1e5]],
                   D=[[2.0, -2.0, 0.0]], design={"method": "test PI"})
    return load_artifact(path)


@pytest.mark.parametrize(("torque", "rate", "name"), [
    (0.0, RATE, "limits.torque_limit_nm = 0.0"), (-1.0, RATE, "limits.torque_limit_nm = -1.0"),
    (math.inf, RATE, "limits.torque_limit_nm = inf"),
    (LIMIT, 0.0, "limits.rate_limit_nm_per_s = 0.0"),
    (LIMIT, math.inf, "limits.rate_limit_nm_per_s = inf"),
    (LIMIT, math.nan, "limits.rate_limit_nm_per_s = nan")])
def test_a_limit_that_is_not_a_positive_number_is_refused(pi_artifact, torque, rate,
                                                          name) -> None:
    """The docstring: a limit that is not positive (or not finite) is a ConfigError naming
    it, whoever builds the core (the config check is not the only caller)."""
    executor = ControllerExecutor(pi_artifact, torque_limit_nm=LIMIT, rate_limit_nm_per_s=RATE)
    with pytest.raises(ConfigError, match=name.replace(".", r"\.")):
        ControlCore(executor, dt_s=DT, torque_limit_nm=torque, rate_limit_nm_per_s=rate,
                    safety=SafetyConfig(ramp_time_s=0.1))


def test_at_1250_hz_the_rate_step_and_the_stop_ramp_are_per_0_8_ms(tmp_path: Path) -> None:
    """dt = 0.8 ms: the core's own rate clamp allows 1000 Nm/s x 0.8 ms = 0.8 Nm per cycle
    (not the 1 Nm of a 1 ms cycle), and the stop ramp goes down by 4 Nm / 0.1 s x 0.8 ms =
    0.032 Nm per cycle, so 4 Nm takes 125 cycles (0.1 s), not 100. The executor is given a
    much larger rate limit, so only the core's clamp can hold the step."""
    dt = 0.0008
    executor = ControllerExecutor(_stiff_pi(tmp_path, dt), torque_limit_nm=LIMIT,
                                  rate_limit_nm_per_s=1e6)
    core = ControlCore(executor, dt_s=dt, torque_limit_nm=LIMIT, rate_limit_nm_per_s=RATE,
                       safety=SafetyConfig(ramp_time_s=0.1), resolution_nm=1e-3)
    cmds = [core.step(k, ok(r=2.0)).motor_torque_cmd_nm for k in range(7)]
    assert cmds == pytest.approx([0.0, 0.8, 1.6, 2.4, 3.2, 4.0, 4.0], abs=1e-12)
    ramp = [core.step(7 + j, ok(r=2.0, a_t=11 + j, a_v=11 + j)).motor_torque_cmd_nm
            for j in range(130)]
    assert ramp[0] == pytest.approx(4.0 - 0.032, abs=1e-12)
    assert ramp.index(0.0) == 124 and ramp[123] == pytest.approx(0.032, abs=1e-12)


@pytest.mark.parametrize("resolution", [None, 1e-3])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_the_final_clamp_holds_whatever_the_executor_returns(tmp_path: Path, resolution,
                                                             sign) -> None:
    """An executor built with wider limits than the core's (100 Nm, 1e6 Nm/s) driven hard
    either way: the core's own clamp alone keeps the command within 4 Nm and 1000 Nm/s x
    1 ms = 1 Nm per cycle: 0, 1, 2, 3, 4, 4 Nm (or their negatives), with or without the
    bus's 1 mNm grid."""
    executor = ControllerExecutor(_stiff_pi(tmp_path, DT), torque_limit_nm=100.0,
                                  rate_limit_nm_per_s=1e6)
    core = ControlCore(executor, dt_s=DT, torque_limit_nm=LIMIT, rate_limit_nm_per_s=RATE,
                       safety=SafetyConfig(ramp_time_s=0.1), resolution_nm=resolution)
    cmds = [core.step(k, ok(r=50.0 * sign)).motor_torque_cmd_nm for k in range(6)]
    assert cmds == pytest.approx([sign * c for c in (0.0, 1.0, 2.0, 3.0, 4.0, 4.0)],
                                 abs=1e-12)


def test_limits_are_rounded_down_onto_the_grid_and_one_on_it_stays(tmp_path: Path) -> None:
    """The 1 mNm grid: a torque limit of 1.001 Nm is on it (1001 steps, though 1.001 / 0.001
    is 1000.9999999999999 in doubles): the command saturates at 1.001, not 1.000. A rate
    limit of 1000.7 Nm/s is 1.0007 Nm per cycle, off the grid: rounded down to 1.000, never
    up to 1.001 (past the limit)."""
    executor = ControllerExecutor(_stiff_pi(tmp_path, DT), torque_limit_nm=100.0,
                                  rate_limit_nm_per_s=1e6)
    core = ControlCore(executor, dt_s=DT, torque_limit_nm=1.001, rate_limit_nm_per_s=RATE,
                       safety=SafetyConfig(ramp_time_s=0.1), resolution_nm=1e-3)
    cmds = [core.step(k, ok(r=50.0)).motor_torque_cmd_nm for k in range(4)]
    assert cmds == pytest.approx([0.0, 1.0, 1.001, 1.001], abs=1e-12)
    executor = ControllerExecutor(_stiff_pi(tmp_path, DT), torque_limit_nm=100.0,
                                  rate_limit_nm_per_s=1e6)
    core = ControlCore(executor, dt_s=DT, torque_limit_nm=LIMIT, rate_limit_nm_per_s=1000.7,
                       safety=SafetyConfig(ramp_time_s=0.1), resolution_nm=1e-3)
    cmds = [core.step(k, ok(r=-50.0)).motor_torque_cmd_nm for k in range(6)]
    assert cmds == pytest.approx([0.0, -1.0, -2.0, -3.0, -4.0, -4.0], abs=1e-12)


def test_the_output_faults_are_the_latched_ones(pi_artifact) -> None:
    """CoreOutput.faults is 'latched or current': bus-off in cycle 1 (latched: FAULT), then
    clean inputs: every later output still carries BUS_OFF, not just cycle 1's."""
    core = make_core(pi_artifact)
    core.step(0, ok())
    out = core.step(1, ok(input_faults=int(Fault.BUS_OFF)))
    assert out.state is State.FAULT and out.faults & Fault.BUS_OFF
    later = [core.step(k, ok()) for k in range(2, 20)]
    assert all(o.state is State.FAULT and o.faults & Fault.BUS_OFF for o in later)


def test_build_core_gives_the_executor_the_configs_limits(tmp_path: Path) -> None:
    """build_core constructs the executor with the same torque and rate limits as the core
    (ControlCore's contract): the controller's own output (controller_torque_nm, before the
    core's clamp) moves by at most 1000 Nm/s x 1 ms = 1 Nm per cycle and stays within 4 Nm
    when driven hard: 1, 2, 3, 4, 4 Nm after the bumpless start."""
    from eps_rt.config import load_config
    from eps_rt.core import build_core

    cfg = load_config({"limits.torque_limit_nm": LIMIT, "limits.rate_limit_nm_per_s": RATE,
                       "service.reference": "step"}, env={})
    core = build_core(cfg, _stiff_pi(tmp_path, DT))
    outs = [core.step(k, ok(r=50.0)) for k in range(6)]
    assert [o.controller_torque_nm for o in outs[1:]] == pytest.approx([1, 2, 3, 4, 4],
                                                                      abs=1e-9)


def test_build_core_takes_the_command_grid_from_the_configs_dbc(tmp_path: Path) -> None:
    """service.dbc with MotorTorqueRequest at 10 mNm (scale 0.01): the core's clamp works on
    that grid, so a rate step of 1005 Nm/s x 1 ms = 1.005 Nm goes out as 1.00 Nm (rounded
    down onto 0.01), not the 1.005 of the shipped DBC's 1 mNm grid."""
    from eps_rt.config import load_config
    from eps_rt.core import build_core
    from eps_rt.resources import dbc_path

    line = ' SG_ MotorTorqueRequest : 16|16@1- (0.001,0) [-10|10] "Nm" EPS_ECU'
    text = dbc_path().read_text()
    assert line in text
    path = tmp_path / "coarse.dbc"
    path.write_text(text.replace(line, line.replace("(0.001,0)", "(0.01,0)")))
    cfg = load_config({"limits.torque_limit_nm": LIMIT, "limits.rate_limit_nm_per_s": 1005.0,
                       "service.reference": "step", "service.dbc": str(path)}, env={})
    executor_art = _stiff_pi(tmp_path, DT)
    core = build_core(cfg, executor_art)
    cmds = [core.step(k, ok(r=50.0)).motor_torque_cmd_nm for k in range(3)]
    assert cmds == pytest.approx([0.0, 1.0, 2.0], abs=1e-12)
