"""bench_sim.runner: what the run loops do with the frames on the bus, counted by hand.

Written for hand mutations of runner.py that test_sim_runner and test_ecu let through
(helper-68): frames already on the bus when a period begins (a command the real-time loop
must apply in that period; an extended or error frame with the command's ID, or a reference,
that lockstep must not take as the period's command; a reference that came with the
command), stop() during a lockstep wait, the exact number of periods of a duration, missed
deadlines advancing the plant, the summary's counters, and the simulator log's events.
Every bus is a python-can virtual bus; no expectation depends on how fast the machine is."""

from __future__ import annotations

import json
import uuid
from pathlib import Path

import can
import pytest
from mcap.reader import make_reader

from bench_sim.ecu import EcuConfig, SimulatedEcu, make_plant
from bench_sim.faultspec import FaultSpec
from bench_sim.runner import SimStateLog, run_lockstep, run_realtime
from bench_sim.scenarios import Scenario, constant
from eps_rt.codec import Packer

QUIET = EcuConfig(torque_noise_nm=0.0, torque_resolution_nm=0.0, velocity_noise_radps=0.0,
                  velocity_resolution_radps=0.0)
TORQUE_ID = 0x0A0
COMMAND_ID = 0x0A4


def _channel() -> str:
    return f"runner-mutants-{uuid.uuid4().hex[:8]}"


def _command(packer: Packer, torque_nm: float, active: int = 1) -> can.Message:
    return packer.pack("EPS_MotorTorqueCmd", {"MotorTorqueRequest": torque_nm,
                                              "ControlActive": active})


def _run_with_frames_waiting(frames: list[can.Message], run, ecu: SimulatedEcu, **kwargs):
    """``run(ecu, bus, **kwargs)`` with ``frames`` already received by the ECU's bus."""
    channel = _channel()
    with can.Bus(interface="virtual", channel=channel) as bus, \
            can.Bus(interface="virtual", channel=channel) as peer:
        for frame in frames:
            peer.send(frame)
        return run(ecu, bus, **kwargs)


# ---------------------------------------------------------------- real time

@pytest.mark.parametrize(("active", "applied", "inactive"), [(1, 1.0, 0), (0, 0.0, 1)])
def test_realtime_applies_a_command_received_before_the_deadline_in_that_period(
        active: int, applied: float, inactive: int) -> None:
    """A command waiting on the bus at the first deadline is fed in, latched and applied in
    period 0 (the summary: one valid command, no timeout period); with ControlActive 0 it is
    counted as inactive and 0 Nm is applied. Latched before the drain it waited a period
    more; never latched or never fed it was not applied at all."""
    ecu = SimulatedEcu(make_plant("linear"), config=QUIET)
    result = _run_with_frames_waiting([_command(Packer(), 1.0, active)], run_realtime, ecu,
                                      duration_s=0.001)
    assert result.periods == 1
    assert ecu.stats.max_abs_motor_torque_req_nm == applied
    assert result.stats["commands_valid"] == 1
    assert result.stats["commands_inactive"] == inactive
    assert result.stats["command_timeout_periods"] == 0


def test_realtime_sends_each_tick_s_frames_from_period_0_on() -> None:
    """One EPS_TorqueSensor frame per tick (wake), the first at period 0: AliveCounter 0, 1,
    2, ... for as many ticks as the run woke (missed deadlines advance the plant, not the
    frames). Not sending the frames built before the loop lost period 0's."""
    channel = _channel()
    ecu = SimulatedEcu(make_plant("linear"), config=QUIET)
    with can.Bus(interface="virtual", channel=channel) as bus, \
            can.Bus(interface="virtual", channel=channel) as sniffer:
        result = run_realtime(ecu, bus, duration_s=0.02)
        counters = []
        while (msg := sniffer.recv(timeout=0.0)) is not None:
            if msg.arbitration_id == TORQUE_ID:
                counters.append(msg.data[1] & 0x0F)
    ticks = result.wake_lateness.n
    assert result.periods == 20 and 1 <= ticks <= 20
    assert counters == [k % 16 for k in range(ticks)]


def _slow_stop(ecu: SimulatedEcu, stall_from: int):
    """A stop check that takes 5 ms (a loaded loop), and 20 ms once when ``stall_from``
    periods have run (a late wake-up of 20 periods or more near the end)."""
    import time

    stalled = []

    def stop() -> bool:
        if ecu.period_index >= stall_from and not stalled:
            stalled.append(ecu.period_index)
            time.sleep(0.020)
        time.sleep(0.005)
        return False

    return stop


@pytest.mark.parametrize("scenario_s", [None, 0.05])
def test_realtime_missed_deadlines_advance_the_plant_and_are_counted(scenario_s) -> None:
    """A loop that takes 5 ms a tick (its stop check) at 1 kHz misses at least 4 deadlines
    each tick: 200 periods of simulation time in at most 41 ticks (5 periods or more each),
    every missed deadline counted (ticks + overruns >= 200), and the 20 ms stall after 190
    periods does not run the plant past the duration (exactly 200). A scenario that ends at
    50 ms (not --until-scenario-end) caps nothing: the physics goes on at the same pace."""
    scenario = None if scenario_s is None else Scenario(
        "short", "ends before the run", constant(0.0), constant(0.0), duration_s=scenario_s)
    ecu = SimulatedEcu(make_plant("linear"), scenario, QUIET)
    result = _run_with_frames_waiting([], run_realtime, ecu, duration_s=0.2,
                                      stop=_slow_stop(ecu, 190))
    ticks = result.wake_lateness.n
    assert result.periods == 200 and ecu.period_index == 200
    assert ticks <= 41
    assert ticks + result.overruns >= 200
    assert result.summary()["overruns"] == result.overruns


# ---------------------------------------------------------------- lockstep

def test_lockstep_applies_a_command_in_the_period_after_it_answers() -> None:
    """One command on the bus, two periods: period 0 takes it as its answer (no wait
    timeout) and applies nothing yet (none latched: a timeout period); period 1 waits in
    vain (one wait timeout) and applies it. Summary: 2 periods, 1 valid command, 1 timeout
    period of the command, 1 wait timeout."""
    ecu = SimulatedEcu(make_plant("linear"), config=QUIET)
    result = _run_with_frames_waiting([_command(Packer(), 1.0)], run_lockstep, ecu,
                                      duration_s=0.002, wait_timeout_s=0.2)
    assert result.periods == 2
    assert result.lockstep_wait_timeouts == 1
    assert result.stats["commands_valid"] == 1
    assert result.stats["command_timeout_periods"] == 1
    assert ecu.stats.max_abs_motor_torque_req_nm == 1.0
    summary = result.summary()
    assert summary["lockstep_wait_timeouts"] == 1 and summary["lockstep_duplicates"] == 0


def _not_a_command(kind: str) -> can.Message:
    packer = Packer()
    good = _command(packer, 1.0)
    if kind == "extended":      # the command's ID and bytes, but a 29-bit frame
        return can.Message(arbitration_id=COMMAND_ID, is_extended_id=True, data=good.data)
    if kind == "error":
        return can.Message(arbitration_id=COMMAND_ID, is_extended_id=False,
                           is_error_frame=True, data=bytes(8))
    return packer.pack("EPS_TorqueReference", {"SteeringTorqueReference": 0.0,
                                               "ReferenceValid": 0})


@pytest.mark.parametrize("kind", ["extended", "error", "reference"])
def test_lockstep_does_not_take_another_frame_for_the_period_s_command(kind: str) -> None:
    """An extended frame with ID 0x0A4, an error frame with that ID, or a reference frame is
    not EPS_MotorTorqueCmd: the period waits for its command and times out (1 wait timeout,
    no valid command)."""
    ecu = SimulatedEcu(make_plant("linear"), config=QUIET)
    result = _run_with_frames_waiting([_not_a_command(kind)], run_lockstep, ecu,
                                      duration_s=0.001, wait_timeout_s=0.2)
    assert result.periods == 1
    assert result.lockstep_wait_timeouts == 1
    assert result.stats["commands_valid"] == 0


def test_lockstep_feeds_the_frames_that_came_with_the_command_in_its_period() -> None:
    """A command and, behind it, the supervisor's first valid reference: both belong to
    period 0, so an on_reference scenario starts there (scenario time 1 ms after the
    period). Left for the next period's wait, it had not started when the run ended."""
    scenario = Scenario("waits", "starts on the reference", constant(0.0), constant(0.0),
                        start="on_reference")
    ecu = SimulatedEcu(make_plant("linear"), scenario, QUIET)
    packer = Packer()
    reference = packer.pack("EPS_TorqueReference", {"SteeringTorqueReference": 0.0,
                                                    "ReferenceValid": 1})
    result = _run_with_frames_waiting([_command(packer, 0.5), reference], run_lockstep, ecu,
                                      duration_s=0.001, wait_timeout_s=0.2)
    assert result.periods == 1 and result.lockstep_wait_timeouts == 0
    assert ecu.scenario_t_s == 0.001


def test_lockstep_stop_ends_the_wait_for_a_command() -> None:
    """stop() (SIGINT/SIGTERM) is asked again while the period waits for its command: the
    second call says stop, so the run ends after that one period, long before the 20 s wait
    would have timed out (no wait timeout counted)."""
    calls = []

    def stop() -> bool:
        calls.append(None)
        return len(calls) >= 2

    ecu = SimulatedEcu(make_plant("linear"), config=QUIET)
    result = _run_with_frames_waiting([], run_lockstep, ecu, wait_timeout_s=20.0, stop=stop)
    assert result.periods == 1
    assert result.lockstep_wait_timeouts == 0
    assert result.wall_time_s < 10.0


@pytest.mark.parametrize("periods", [3, 9, 13, 40])
def test_lockstep_runs_exactly_the_periods_of_its_duration(periods: int) -> None:
    """--duration D runs D / 1 ms periods, not one more where periods x 1 ms is D exactly in
    floating point (40) and not one fewer where it lies just above (9, 13)."""
    ecu = SimulatedEcu(make_plant("linear"), config=QUIET)
    result = _run_with_frames_waiting([], run_lockstep, ecu, duration_s=periods / 1000,
                                      wait_timeout_s=0.001)
    assert result.periods == periods
    assert result.lockstep_wait_timeouts == periods


# ---------------------------------------------------------------- the simulator's log

def _log_records(path: Path, topic: str) -> list[dict]:
    with open(path, "rb") as handle:
        return [json.loads(m.data) for _, _, m in make_reader(handle).iter_messages(
            topics=[topic])]


def test_a_fault_window_from_0_opens_when_an_on_reference_scenario_starts(tmp_path: Path
                                                                          ) -> None:
    """drop at rate 0.25 in [0, 3) ms of scenario time, the scenario started in period 5:
    the log's fault_on is at 5 ms (not at period 0, while the scenario waited and nothing was
    dropped), names the rate, and fault_off is at 8 ms."""
    scenario = Scenario("late", "drop from the start", constant(0.0), constant(0.0),
                        start="on_reference",
                        faults=(FaultSpec("drop", messages=("EPS_TorqueSensor",), rate=0.25,
                                          t_end_s=0.003),))
    ecu = SimulatedEcu(make_plant("linear"), scenario, QUIET)
    log = SimStateLog(tmp_path / "late.mcap")
    try:
        for k in range(12):
            if k == 5:
                ecu.start_scenario()
            log.period(ecu, k * 1_000_000)
            ecu.frames()
            ecu.advance()
    finally:
        log.close()
    events = _log_records(tmp_path / "late.mcap", "/eps/event")
    assert [(e["kind"], round(e["t"], 6)) for e in events] == [
        ("scenario_start", 0.005), ("fault_on", 0.005), ("fault_off", 0.008)]
    assert events[1]["detail"] == "drop on EPS_TorqueSensor, rate 0.25"
    assert events[2]["detail"].startswith("drop on EPS_TorqueSensor: ")


def test_log_every_10_keeps_one_state_in_ten_periods(tmp_path: Path) -> None:
    ecu = SimulatedEcu(make_plant("linear"), config=QUIET)
    log = SimStateLog(tmp_path / "every.mcap", every=10)
    try:
        for k in range(100):
            log.period(ecu, k * 1_000_000)
            ecu.advance()
    finally:
        log.close()
    t_ms = [round(r["t"] * 1000) for r in _log_records(tmp_path / "every.mcap", "/sim/state")]
    assert t_ms == list(range(0, 100, 10))


def test_a_background_log_writes_every_record_handed_to_it(tmp_path: Path) -> None:
    """eps-sim run --log in real time writes in a child process fed in batches of 50; the
    last batch, shorter, is handed over at close. 30 records: all 30 in the file, in order
    (closing without handing it over lost them all)."""
    log = SimStateLog(tmp_path / "background.mcap", background=True)
    try:
        for k in range(30):
            log.state(k * 1_000_000, {"t": k * 1e-3, "k": k})
    finally:
        log.close()
    assert [r["k"] for r in _log_records(tmp_path / "background.mcap", "/sim/state")] == list(
        range(30))
