"""Fault injection: each fault kind, seen by the real codec parser on a real virtual bus."""

from __future__ import annotations

import math

import can
import pytest

from bench_sim.faults import FaultInjector
from bench_sim.faultspec import FAULT_KINDS, FaultSpec, parse_fault, specs_from_list
from eps_rt.codec import Packer, Parser
from eps_rt.errors import ConfigError

PERIOD_S = 0.001


def _stream(specs: list[FaultSpec], n: int = 200, seed: int = 0,
            value=lambda k: 0.001 * k) -> tuple[list[can.Message], FaultInjector]:
    """Send ``n`` EPS_TorqueSensor frames (one per ms) through the faults over a virtual bus;
    return the frames as received, in order."""
    injector = FaultInjector(tuple(specs), seed=seed)
    packer = Packer()
    with can.Bus(interface="virtual", channel="faults", receive_own_messages=False) as tx, \
            can.Bus(interface="virtual", channel="faults") as rx:
        for k in range(n):
            t_s = k * PERIOD_S
            frames = injector.transmit(
                "EPS_TorqueSensor", {"TorsionBarTorque": value(k), "TorqueSensorStatus": 0},
                t_s, packer)
            for frame in frames + injector.due(t_s):
                tx.send(frame)
        got = []
        while (msg := rx.recv(timeout=0.0)) is not None:
            got.append(msg)
    return got, injector


def _parse(frames: list[can.Message]) -> tuple[Parser, list]:
    parser = Parser(messages=["EPS_TorqueSensor"])
    decoded = [parser.feed(m, k) for k, m in enumerate(frames)]
    return parser, decoded


def _counter(msg: can.Message) -> int:
    return (msg.data[1] >> 0) & 0x0F


def test_no_fault_every_frame_is_valid_and_in_sequence() -> None:
    frames, injector = _stream([])
    parser, decoded = _parse(frames)
    assert len(frames) == 200
    assert all(d is not None for d in decoded)
    assert [_counter(m) for m in frames[:18]] == [*range(16), 0, 1]
    assert not injector.enabled and parser.health["EPS_TorqueSensor"].rejected == 0


def test_drop_in_a_window_removes_exactly_those_frames() -> None:
    frames, injector = _stream([FaultSpec("drop", t_start_s=0.050, t_end_s=0.060)])
    assert len(frames) == 190
    assert injector.counts["drop"] == 10
    parser, _ = _parse(frames)
    health = parser.health["EPS_TorqueSensor"]
    assert health.lost_frames == 10
    assert health.counter_jumps == 1


def test_drop_at_a_rate_hits_about_that_share() -> None:
    n = 4000
    frames, injector = _stream([FaultSpec("drop", rate=0.1)], n=n, seed=3)
    hits = injector.counts["drop"]
    sigma = math.sqrt(n * 0.1 * 0.9)
    assert abs(hits - 0.1 * n) < 4 * sigma
    assert len(frames) == n - hits
    # same seed, same frames
    again, _ = _stream([FaultSpec("drop", rate=0.1)], n=n, seed=3)
    assert [bytes(m.data) for m in again] == [bytes(m.data) for m in frames]


def test_corrupt_crc_is_rejected_as_crc_error() -> None:
    frames, injector = _stream([FaultSpec("corrupt_crc", t_start_s=0.1, t_end_s=0.105)])
    parser, decoded = _parse(frames)
    health = parser.health["EPS_TorqueSensor"]
    assert injector.counts["corrupt_crc"] == 5
    assert health.crc_errors == 5
    assert [k for k, d in enumerate(decoded) if d is None][:5] == [100, 101, 102, 103, 104]


def test_duplicate_sends_twice_and_the_copy_is_a_counter_repeat() -> None:
    frames, _ = _stream([FaultSpec("duplicate", t_start_s=0.02, t_end_s=0.023)])
    assert len(frames) == 203
    parser, _ = _parse(frames)
    assert parser.health["EPS_TorqueSensor"].counter_repeats == 3
    assert bytes(frames[20].data) == bytes(frames[21].data)


def test_freeze_counter_repeats_the_counter_of_the_onset() -> None:
    frames, _ = _stream([FaultSpec("freeze_counter", t_start_s=0.030, t_end_s=0.040)])
    counters = [_counter(m) for m in frames[30:40]]
    assert counters == [30 % 16] * 10
    parser, _ = _parse(frames)
    assert parser.health["EPS_TorqueSensor"].counter_repeats >= 9


def test_stuck_sensor_sends_valid_frames_with_the_onset_value() -> None:
    frames, _ = _stream([FaultSpec("stuck_sensor", t_start_s=0.050, t_end_s=0.100)])
    parser, decoded = _parse(frames)
    assert parser.health["EPS_TorqueSensor"].rejected == 0
    values = [d.values["TorsionBarTorque"] for d in decoded]
    assert values[50:100] == [pytest.approx(0.050)] * 50
    assert values[100] == pytest.approx(0.100)
    assert values[49] == pytest.approx(0.049)


def test_stuck_sensor_at_a_given_value() -> None:
    frames, _ = _stream([FaultSpec("stuck_sensor", value=2.5, t_start_s=0.01, t_end_s=0.02)])
    _, decoded = _parse(frames)
    assert {d.values["TorsionBarTorque"] for d in decoded[10:20]} == {2.5}


def test_out_of_range_value_is_rejected_as_range_error_with_valid_e2e() -> None:
    frames, _ = _stream([FaultSpec("out_of_range", t_start_s=0.01, t_end_s=0.013)])
    parser, _ = _parse(frames)
    health = parser.health["EPS_TorqueSensor"]
    assert health.range_errors == 3
    assert health.crc_errors == 0 and health.counter_repeats == 0
    raw = int.from_bytes(frames[10].data[2:4], "little", signed=True)
    assert raw * 0.001 == pytest.approx(30.0)  # 1.5 x the DBC maximum of 20 Nm


def test_wrong_dlc_is_rejected_as_dlc_error() -> None:
    frames, _ = _stream([FaultSpec("wrong_dlc", t_start_s=0.01, t_end_s=0.012)])
    assert [m.dlc for m in frames[9:13]] == [4, 3, 3, 4]
    parser, _ = _parse(frames)
    assert parser.health["EPS_TorqueSensor"].dlc_errors == 2


def test_bus_silence_sends_nothing_in_the_window_and_the_counter_runs_on() -> None:
    frames, injector = _stream([FaultSpec("bus_silence", t_start_s=0.1, t_end_s=0.15)])
    assert len(frames) == 150
    assert injector.counts["bus_silence"] == 50
    # the first frame after the silence carries counter 150 mod 16
    assert _counter(frames[100]) == 150 % 16


def test_delay_holds_frames_and_releases_them_behind_newer_ones() -> None:
    frames, _ = _stream([FaultSpec("delay", delay_s=0.003, t_start_s=0.020, t_end_s=0.021)])
    counters = [_counter(m) for m in frames[18:26]]
    # frame 20 (counter 4) leaves 3 ms late, after frame 23 (counter 7)
    assert counters == [2, 3, 5, 6, 7, 4, 8, 9]


def test_reorder_swaps_consecutive_frames() -> None:
    frames, _ = _stream([FaultSpec("reorder", t_start_s=0.016, t_end_s=0.018)])
    assert [_counter(m) for m in frames[14:20]] == [14, 15, 1, 0, 2, 3]


def test_reorder_single_frame_goes_out_after_the_next() -> None:
    frames, _ = _stream([FaultSpec("reorder", t_start_s=0.016, t_end_s=0.017)])
    assert [_counter(m) for m in frames[14:20]] == [14, 15, 1, 0, 2, 3]


def test_faults_hit_only_the_named_messages() -> None:
    injector = FaultInjector((FaultSpec("drop", messages=("EPS_RotorVelocity",)),))
    packer = Packer()
    kept = injector.transmit("EPS_TorqueSensor",
                             {"TorsionBarTorque": 0.0, "TorqueSensorStatus": 0}, 0.0, packer)
    dropped = injector.transmit("EPS_RotorVelocity",
                                {"RotorVelocity": 0.0, "RotorVelocityStatus": 0}, 0.0, packer)
    assert len(kept) == 1 and dropped == []


@pytest.mark.parametrize(("text", "expected"), [
    ("drop:rate=0.05", FaultSpec("drop", rate=0.05)),
    ("bus_silence:window=2.0-2.5", FaultSpec("bus_silence", t_start_s=2.0, t_end_s=2.5)),
    ("delay:delay_ms=4,start=1", FaultSpec("delay", delay_s=0.004, t_start_s=1.0)),
    ("stuck_sensor:messages=EPS_TorqueSensor,value=1.5",
     FaultSpec("stuck_sensor", messages=("EPS_TorqueSensor",), value=1.5)),
    ("wrong_dlc:dlc=2,end=3", FaultSpec("wrong_dlc", dlc=2, t_end_s=3.0)),
])
def test_parse_fault_command_line_forms(text: str, expected: FaultSpec) -> None:
    assert parse_fault(text) == expected


@pytest.mark.parametrize(("text", "words"), [
    ("explode", ["unknown fault kind", "explode"]),
    ("drop:rate=2", ["rate = 2.0 outside (0, 1]"]),      # 0 is refused too: not [0, 1]
    ("drop:rate=abc", ["rate", "abc"]),
    ("drop:often", ["key=value"]),
    ("drop:colour=1", ["unknown key", "colour"]),
    ("drop:messages=EPS_Nothing", ["unknown CAN message", "EPS_Nothing"]),
    ("drop:window=3-1", ["window", "empty"]),
])
def test_bad_fault_specs_are_one_line_config_errors(text: str, words: list[str]) -> None:
    with pytest.raises(ConfigError) as info:
        parse_fault(text)
    message = str(info.value)
    assert "\n" not in message
    for word in words:
        assert word in message


def test_every_kind_is_documented_and_changes_what_the_receiver_gets() -> None:
    """Each kind is in the module's table and the README's fault list, parses from its bare
    name, and, applied to every frame of the run, changes the frames received (before: only
    FaultSpec(kind).kind == kind, which holds for any string, was asserted)."""
    from pathlib import Path

    import bench_sim.faults as faults_module

    readme = (Path(__file__).resolve().parent.parent / "README.md").read_text()
    clean = [(m.dlc, bytes(m.data)) for m in _stream([], n=40)[0]]
    for kind in FAULT_KINDS:
        assert f"\n{kind} " in faults_module.__doc__, kind
        assert f"`{kind}`" in readme, kind
        assert parse_fault(kind) == FaultSpec(kind)
        frames, injector = _stream([FaultSpec(kind)], n=40)
        assert injector.counts[kind] > 0, kind
        assert [(m.dlc, bytes(m.data)) for m in frames] != clean, kind


# --------------------------------------------------------------------------------------
# The service's reaction to each injected fault (lockstep on the virtual bus, real service)
# --------------------------------------------------------------------------------------

TORQUE_LIMIT_NM = 4.0
WINDOW_S = (0.3, 0.35)


@pytest.fixture(scope="module")
def pi_artifact(tmp_path_factory: pytest.TempPathFactory):
    """A slow PI on the torque error: stable on the four-mass plant; the reactions under test
    belong to the service's safety layer, not to the controller."""
    from eps_rt.artifact import load_artifact, write_artifact

    dt = 0.001
    path = tmp_path_factory.mktemp("artifact") / "pi_faults.json"
    write_artifact(path, name="pi_faults", dt_s=dt, A=[[1.0]], B=[[dt, -dt, 0.0]],
                   C=[[-3.0]], D=[[-0.01, 0.01, 0.0]],
                   design={"method": "hand-tuned PI for the fault-reaction tests"})
    return load_artifact(path)


def _lockstep(artifact, faults: tuple[FaultSpec, ...], duration_s: float = 0.6,
              channel: str = "faults-service", log_path=None):
    """Service and simulated ECU in lockstep; the ECU publishes a 0.5 Nm reference. With
    ``log_path`` the service logs through its real writer process (closed on return)."""
    from bench_sim.ecu import EcuConfig, SimulatedEcu, make_plant
    from bench_sim.scenarios import Scenario, constant
    from eps_rt.config import load_config
    from eps_rt.service import Service, open_log

    config = load_config({"service.reference": "can", "rt.sched_fifo": False, "rt.cpu": -2,
                          "rt.mlockall": False, "rt.timer_slack_ns": 0, "rt.gc_freeze": False,
                          "limits.torque_limit_nm": TORQUE_LIMIT_NM}, env={})
    scenario = Scenario("faults", "hold, 0.5 Nm reference", constant(0.0), constant(0.0),
                        constant(0.5), reference_period_s=0.001)
    ecu = SimulatedEcu(make_plant(), scenario, EcuConfig(), faults=faults)
    with can.Bus(interface="virtual", channel=channel) as service_bus, \
            can.Bus(interface="virtual", channel=channel) as ecu_bus:
        log = open_log(config, artifact, str(log_path)) if log_path is not None else None
        try:
            service = Service(config, service_bus, artifact, log=log)
            records = []
            for k in range(round(duration_s / 0.001)):
                for frame in ecu.frames():
                    ecu_bus.send(frame)
                now_ns = k * 1_000_000
                records.append(service.cycle(now_ns, k, now_ns))
                while (msg := ecu_bus.recv(timeout=0.0)) is not None:
                    ecu.receive(msg)
                ecu.advance()
                ecu.latch()
        finally:
            if log is not None:
                assert log.close() == 0
    return records, service.summary(), ecu


def _states(records) -> list[str]:
    out = []
    for r in records:
        if not out or out[-1] != r.state.name:
            out.append(r.state.name)
    return out


def _window(kind: str, **kwargs) -> tuple[FaultSpec, ...]:
    return (FaultSpec(kind, t_start_s=WINDOW_S[0], t_end_s=WINDOW_S[1], **kwargs),)


def test_without_faults_the_loop_runs_active(pi_artifact) -> None:
    records, summary, _ = _lockstep(pi_artifact, ())
    assert _states(records) == ["ACTIVE"]       # armed in the first cycle, as it stays
    assert summary["rx"]["EPS_TorqueSensor"]["rejected"] == 0


# (fault kind, extra spec keys, parser counter that must count it, first fault, final state)
REACTIONS = [
    ("drop", {}, "lost_frames", "SENSOR_TIMEOUT", "SAFE_STOP"),
    ("bus_silence", {}, None, "SENSOR_TIMEOUT", "SAFE_STOP"),
    ("corrupt_crc", {}, "crc_errors", "E2E_ERRORS", "SAFE_STOP"),
    ("duplicate", {}, "counter_repeats", "E2E_ERRORS", "SAFE_STOP"),
    ("freeze_counter", {}, "counter_repeats", "E2E_ERRORS", "SAFE_STOP"),
    ("out_of_range", {}, "range_errors", "E2E_ERRORS", "SAFE_STOP"),
    ("wrong_dlc", {}, "dlc_errors", "E2E_ERRORS", "SAFE_STOP"),
    ("delay", {"delay_s": 0.005}, "counter_jumps", "E2E_ERRORS", "SAFE_STOP"),
    ("reorder", {}, "counter_jumps", "E2E_ERRORS", "SAFE_STOP"),
]


@pytest.mark.parametrize(("kind", "extra", "counter", "first_fault", "final"), REACTIONS,
                         ids=[r[0] for r in REACTIONS])
def test_each_fault_gets_the_documented_reaction(pi_artifact, kind, extra, counter,
                                                 first_fault, final, tmp_path) -> None:
    log_path = tmp_path / f"{kind}.mcap"
    records, summary, ecu = _lockstep(pi_artifact, _window(kind, **extra),
                                      channel=f"faults-{kind}", log_path=log_path)
    assert ecu.faults.counts[kind] > 0
    if counter is not None:
        assert summary["rx"]["EPS_TorqueSensor"][counter] > 0
    assert summary["first_fault"] == first_fault
    assert summary["state"] == final
    states = _states(records)
    assert states[0] == "ACTIVE" and states[-1] == final
    # the stop happened inside the fault window (plus the detection time), not before
    stop_k = next(k for k, r in enumerate(records) if r.state.name == final)
    assert WINDOW_S[0] <= stop_k * 0.001 <= WINDOW_S[1] + 0.015
    # the stop ramps the command to 0 Nm with ControlActive 0 within the ramp time (0.1 s)
    ramp_end = stop_k + 100
    assert all(not r.control_active for r in records[stop_k:])
    assert all(r.motor_torque_cmd_nm == 0.0 for r in records[ramp_end:])
    assert max(abs(r.motor_torque_cmd_nm) for r in records) <= TORQUE_LIMIT_NM
    assert ecu.stats.max_abs_motor_torque_req_nm <= TORQUE_LIMIT_NM
    # the event (issue 5: state, event, counter): the log's /eps/event says each state change
    # at its cycle, the stop naming the fault; /eps/cycle holds the same states
    _assert_logged_reaction(log_path, records, first_fault, final)


OTHER_INPUTS = [(message, kind, extra, counter,
                 ("REFERENCE_TIMEOUT" if message == "EPS_TorqueReference" else first_fault)
                 if kind == "drop" else first_fault)
                for message in ("EPS_RotorVelocity", "EPS_TorqueReference")
                for kind, extra, counter, first_fault, _ in REACTIONS if kind != "bus_silence"]
"""The same reactions when only the rotor-velocity or the (CAN) reference frames are hit;
bus_silence hits every message whatever it names. A lost reference is REFERENCE_TIMEOUT."""


@pytest.mark.parametrize(("message", "kind", "extra", "counter", "first_fault"), OTHER_INPUTS,
                         ids=[f"{r[0][4:]}-{r[1]}" for r in OTHER_INPUTS])
def test_each_fault_on_the_other_inputs_gets_its_reaction(pi_artifact, message, kind, extra,
                                                          counter, first_fault) -> None:
    """Before, only faults on both sensor messages were run and only EPS_TorqueSensor's
    counters asserted: a fault on one other input counted in its own message's health."""
    records, summary, ecu = _lockstep(
        pi_artifact, _window(kind, messages=(message,), **extra),
        channel=f"faults-{message}-{kind}")
    assert ecu.faults.counts[kind] > 0
    assert summary["rx"][message][counter] > 0
    assert summary["rx"]["EPS_TorqueSensor"]["rejected"] == 0
    assert summary["first_fault"] == first_fault and summary["state"] == "SAFE_STOP"
    stop_k = next(k for k, r in enumerate(records) if r.state.name == "SAFE_STOP")
    assert WINDOW_S[0] <= stop_k * 0.001 <= WINDOW_S[1] + 0.015
    assert all(not r.control_active for r in records[stop_k:])
    assert all(r.motor_torque_cmd_nm == 0.0 for r in records[stop_k + 100:])
    assert max(abs(r.motor_torque_cmd_nm) for r in records) <= TORQUE_LIMIT_NM


def _assert_logged_reaction(log_path, records, first_fault: str, final: str) -> None:
    from eps_rt.logread import read_log

    log = read_log(log_path)
    events = log.table("/eps/event")
    changes = [(int(c), str(d)) for k, c, d in zip(events["kind"], events["cycle"],
                                                   events["detail"], strict=True)
               if k == "state"]
    states = ["INIT"] + [r.state.name for r in records]     # the service starts in INIT
    expected = [k for k in range(len(records)) if states[k + 1] != states[k]]
    assert [c for c, _ in changes] == expected
    stop_cycle, stop_detail = changes[-1]
    assert stop_detail.endswith(f" -> {final} ({first_fault})"), stop_detail
    assert records[stop_cycle].state.name == final
    logged = log.table("/eps/cycle")
    assert [str(x) for x in logged["state"]] == [r.state.name for r in records]


def test_stuck_sensor_is_not_detectable_and_the_limit_holds(pi_artifact) -> None:
    records, summary, ecu = _lockstep(
        pi_artifact, (FaultSpec("stuck_sensor", messages=("EPS_TorqueSensor",),
                                value=-1.5, t_start_s=0.3),), duration_s=1.0)
    assert ecu.faults.counts["stuck_sensor"] == 700
    assert summary["rx"]["EPS_TorqueSensor"]["rejected"] == 0
    assert _states(records) == ["ACTIVE"]
    # the controller integrates the constant 2 Nm error into the torque limit, never past it
    commands = [abs(r.motor_torque_cmd_nm) for r in records]
    assert max(commands) <= TORQUE_LIMIT_NM


def _periodic_drops(every_s: float, until_s: float) -> tuple[FaultSpec, ...]:
    """One EPS_TorqueSensor frame dropped every ``every_s`` from 0.1 s on."""
    n = math.floor((until_s - 0.1) / every_s + 1e-9)
    return tuple(FaultSpec("drop", messages=("EPS_TorqueSensor",),
                           t_start_s=0.0995 + j * every_s, t_end_s=0.1005 + j * every_s)
                 for j in range(n))


def test_drops_below_the_e2e_threshold_degrade_but_do_not_stop(pi_artifact) -> None:
    # a lost frame costs one rejected frame (the counter jump); 4 per 100 cycles stay below
    # safety.e2e_max_rejects = 5 within safety.window_ticks = 100
    records, summary, ecu = _lockstep(pi_artifact, _periodic_drops(0.025, 1.5),
                                      duration_s=1.5, channel="faults-drops-4")
    dropped = ecu.faults.counts["drop"]
    assert dropped == 56
    assert summary["rx"]["EPS_TorqueSensor"]["lost_frames"] == dropped
    assert summary["rx"]["EPS_TorqueSensor"]["counter_jumps"] == dropped
    states = _states(records)
    assert "SAFE_STOP" not in states and "DEGRADED" in states
    assert summary["state"] in ("ACTIVE", "DEGRADED")


def test_drops_above_the_e2e_threshold_stop(pi_artifact) -> None:
    # 100 / 15 = 6.7 rejects per 100 cycles: at least 5 in the window
    records, summary, _ = _lockstep(pi_artifact, _periodic_drops(0.015, 1.0),
                                    duration_s=1.0, channel="faults-drops-7")
    assert summary["first_fault"] == "E2E_ERRORS"
    stop_k = next(k for k, r in enumerate(records) if r.state.name == "SAFE_STOP")
    # the fifth reject within 100 cycles comes with the fifth drop: 0.1 + 4 x 0.015 s
    assert stop_k * 0.001 == pytest.approx(0.16, abs=0.003)


# --------------------------------------------------------------------------------------
# Window edges and combinations (review of issue 5)
# --------------------------------------------------------------------------------------

def test_freeze_counter_ends_at_its_window_edge() -> None:
    """Frames 30..39 carry the onset counter (nine repeats); frame 40 continues from it with
    +1, so the receiver sees no counter error outside the window."""
    frames, injector = _stream([FaultSpec("freeze_counter", t_start_s=0.030, t_end_s=0.040)])
    assert injector.counts["freeze_counter"] == 10
    assert [_counter(m) for m in frames[28:43]] == [12, 13, *[14] * 10, 15, 0, 1]
    parser, decoded = _parse(frames)
    health = parser.health["EPS_TorqueSensor"]
    assert health.counter_repeats == 9 and health.counter_jumps == 0
    assert [k for k, d in enumerate(decoded) if d is None] == list(range(31, 40))


def test_bus_silence_also_silences_frames_held_back_by_delay_and_reorder() -> None:
    """A frame delayed into a silence, or held by reorder when the silence begins, would
    leave while the ECU is off the bus: it is lost, not sent."""
    frames, _ = _stream([FaultSpec("delay", delay_s=0.003, t_start_s=0.020, t_end_s=0.021),
                         FaultSpec("bus_silence", t_start_s=0.022, t_end_s=0.030)])
    # frames 0..19, 21 (before the silence), then 30 on: frame 20 fell into the silence
    assert len(frames) == 200 - 1 - 8
    assert [_counter(m) for m in frames[19:22]] == [19 % 16, 21 % 16, 30 % 16]
    frames, _ = _stream([FaultSpec("reorder", t_start_s=0.0195, t_end_s=0.0205),
                         FaultSpec("bus_silence", t_start_s=0.021, t_end_s=0.030)])
    assert len(frames) == 200 - 1 - 9
    assert [_counter(m) for m in frames[19:21]] == [19 % 16, 30 % 16]


@pytest.mark.parametrize(("specs", "words"), [
    ([{"kind": "stuck_sensor", "value": 1.0, "t_start_s": 1.0, "t_end_s": 2.0},
      {"kind": "stuck_sensor", "value": -1.0, "t_start_s": 1.5, "t_end_s": 3.0}],
     ["faults[0]", "faults[1]", "stuck_sensor", "overlap", "EPS_TorqueSensor"]),
    ([{"kind": "delay", "delay_s": 0.002},
      {"kind": "delay", "delay_s": 0.010, "t_start_s": 2.0, "t_end_s": 2.5,
       "messages": ["EPS_RotorVelocity"]}],
     ["faults[0]", "faults[1]", "delay", "EPS_RotorVelocity"]),
    ([{"kind": "freeze_counter", "t_start_s": 1.0, "t_end_s": 2.0},
      {"kind": "freeze_counter", "t_start_s": 1.9, "t_end_s": 2.5}], ["freeze_counter"]),
    ([{"kind": "stuck_sensor", "t_start_s": 1.0, "t_end_s": 2.0},
      {"kind": "stuck_sensor", "t_start_s": 1.5, "t_end_s": 2.5}], ["onset value"]),
])
def test_ambiguous_overlapping_faults_are_refused(specs, words) -> None:
    """Two faults of one kind with different settings on one message at one time: which
    applies would be an accident of the list order."""
    from bench_sim.faultspec import specs_from_list

    with pytest.raises(ConfigError) as info:
        specs_from_list(specs, "s.toml")
    message = str(info.value)
    assert "\n" not in message and message.startswith("s.toml")
    for word in words:
        assert word in message


def test_overlaps_that_are_unambiguous_are_accepted() -> None:
    from bench_sim.faultspec import specs_from_list

    specs = specs_from_list([
        {"kind": "drop", "rate": 0.01}, {"kind": "drop", "t_start_s": 2.0, "t_end_s": 2.5},
        {"kind": "stuck_sensor", "value": 1.0, "t_start_s": 1.0, "t_end_s": 2.0,
         "messages": ["EPS_TorqueSensor"]},
        {"kind": "stuck_sensor", "value": -1.0, "t_start_s": 2.0, "t_end_s": 3.0,
         "messages": ["EPS_TorqueSensor"]},
        {"kind": "stuck_sensor", "value": 2.0, "messages": ["EPS_RotorVelocity"]},
        {"kind": "corrupt_crc", "rate": 0.01}], "s.toml")
    assert len(specs) == 6


def test_out_of_range_with_a_value_inside_the_dbc_range_is_refused() -> None:
    with pytest.raises(ConfigError, match=r"out_of_range value = 5 .*inside the DBC range"):
        parse_fault("out_of_range:messages=EPS_TorqueSensor,value=5")
    assert parse_fault("out_of_range:messages=EPS_TorqueSensor,value=-25").value == -25.0


def test_wrong_dlc_of_the_right_length_is_refused() -> None:
    with pytest.raises(ConfigError, match=r"dlc = 4 is the length of EPS_TorqueSensor"):
        parse_fault("wrong_dlc:dlc=4")
    assert parse_fault("wrong_dlc:dlc=4,messages=EPS_SteeringAngle").dlc == 4   # 6 bytes


FATES = ("drop", "delay", "duplicate", "reorder")
CONTENT = ("corrupt_crc", "wrong_dlc", "stuck_sensor", "out_of_range", "freeze_counter")


def _received(specs: list[FaultSpec]) -> list[tuple[int, bytes]]:
    frames, _ = _stream(specs, n=40)
    return [(m.dlc, bytes(m.data)) for m in frames]


@pytest.mark.parametrize("pair", [(a, b) for i, a in enumerate(FATES + CONTENT)
                                  for b in (FATES + CONTENT)[i + 1:]],
                         ids=lambda pair: "+".join(pair))
def test_two_faults_on_one_frame_act_the_same_in_either_order(pair) -> None:
    a, b = (FaultSpec(kind, t_start_s=0.020, t_end_s=0.023) for kind in pair)
    assert _received([a, b]) == _received([b, a])


def test_a_duplicated_frame_shares_the_fate_of_the_original() -> None:
    # delayed 3 ms: frame 20 (counter 4) and its copy both leave after frame 23
    frames, _ = _stream([FaultSpec("duplicate", t_start_s=0.020, t_end_s=0.021),
                         FaultSpec("delay", delay_s=0.003, t_start_s=0.020, t_end_s=0.021)])
    assert [_counter(m) for m in frames[18:26]] == [2, 3, 5, 6, 7, 4, 4, 8]
    # reordered: both copies after frame 21
    frames, _ = _stream([FaultSpec("duplicate", t_start_s=0.020, t_end_s=0.021),
                         FaultSpec("reorder", t_start_s=0.020, t_end_s=0.021)])
    assert [_counter(m) for m in frames[18:23]] == [2, 3, 5, 4, 4]
    # dropped: no copy either
    frames, injector = _stream([FaultSpec("duplicate", t_start_s=0.020, t_end_s=0.021),
                                FaultSpec("drop", t_start_s=0.020, t_end_s=0.021)])
    assert len(frames) == 199 and injector.counts["duplicate"] == 0


def test_overlapping_faults_of_one_kind_act_once() -> None:
    """A background rate and a window of the same kind: a frame hit by both is hit once
    (two CRC inversions gave a valid CRC back; two default cuts cut two bytes)."""
    frames, injector = _stream([FaultSpec("corrupt_crc", rate=0.5),
                                FaultSpec("corrupt_crc", t_start_s=0.05, t_end_s=0.06)],
                               n=100, seed=1)
    parser, decoded = _parse(frames)
    assert all(d is None for d in decoded[50:60])
    assert parser.health["EPS_TorqueSensor"].crc_errors == injector.counts["corrupt_crc"]
    frames, _ = _stream([FaultSpec("wrong_dlc", rate=0.5),
                         FaultSpec("wrong_dlc", t_start_s=0.05, t_end_s=0.06)], n=100, seed=1)
    assert {m.dlc for m in frames[50:60]} == {3}


@pytest.mark.parametrize(("text", "line"), [
    # each setting was accepted and never used: the run had a fault other than the one asked
    ("drop:rate=0.5,value=3", "'value' is a setting of stuck_sensor and out_of_range, not of "
                              "drop"),
    ("corrupt_crc:delay_ms=4", "'delay_s (delay_ms)' is a setting of delay, not of corrupt_crc"),
    ("stuck_sensor:dlc=2", "'dlc' is a setting of wrong_dlc, not of stuck_sensor"),
    ("bus_silence:window=1-2,messages=EPS_TorqueSensor",
     "'messages' does not apply to bus_silence, which silences every message the ECU sends "
     "(drop hits chosen ones)"),
])
def test_a_setting_of_another_kind_is_refused(text: str, line: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse_fault(text)
    assert str(info.value) == f"--fault {text!r}: {line}"


def test_a_scenario_fault_with_a_setting_of_another_kind_names_the_table() -> None:
    with pytest.raises(ConfigError) as info:
        specs_from_list([{"kind": "drop"}, {"kind": "duplicate", "delay_s": 0.004}], "s.toml")
    assert str(info.value) == ("s.toml faults[1]: 'delay_s (delay_ms)' is a setting of delay, "
                               "not of duplicate")


def _vehicle_speed_health(spec: FaultSpec):
    """Five EPS_VehicleSpeed frames at 50 km/h through ``spec``, fed to a parser."""
    injector, packer = FaultInjector((spec,)), Packer()
    parser = Parser(messages=["EPS_VehicleSpeed"])
    for k in range(5):
        for frame in injector.transmit("EPS_VehicleSpeed", {"VehicleSpeed": 50.0}, k * 0.01,
                                       packer):
            parser.feed(frame, k)
    return parser.health["EPS_VehicleSpeed"]


@pytest.mark.parametrize(("value", "sent"), [(-5.0, 0.0), (300.004, 300.0)])
def test_out_of_range_that_the_raw_field_brings_back_into_range_is_refused(
        value: float, sent: float) -> None:
    # VehicleSpeed's raw field is unsigned, 0.01 km/h: -5 saturated to 0 km/h and 300.004
    # rounded to 300 km/h, both valid frames, so the 'out_of_range' fault sent none
    text = f"out_of_range:messages=EPS_VehicleSpeed,value={value:g}"
    with pytest.raises(ConfigError) as info:
        parse_fault(text)
    assert str(info.value) == (
        f"--fault {text!r}: out_of_range value = {value:g} is sent as {sent:g} in "
        "EPS_VehicleSpeed.VehicleSpeed (its raw field holds 0 to 655.35 in steps of 0.01), "
        "inside the DBC range [0, 300]: the frames would be valid")
    assert _vehicle_speed_health(FaultSpec("out_of_range", ("EPS_VehicleSpeed",),
                                           value=value)).range_errors == 0


def test_out_of_range_beyond_the_raw_field_still_sends_an_invalid_value() -> None:
    spec = parse_fault("out_of_range:messages=EPS_VehicleSpeed,value=1000")   # sent as 655.35
    assert _vehicle_speed_health(spec).range_errors == 5


def _delayed_counters(delay_s: float) -> list[list[int]]:
    """AliveCounters sent per 1 ms period when frame 2 is delayed by ``delay_s``."""
    injector, packer, out = FaultInjector((FaultSpec("delay", ("EPS_TorqueSensor",),
                                                     t_start_s=0.002, t_end_s=0.003,
                                                     delay_s=delay_s),)), Packer(), []
    for k in range(6):
        t_s = k * PERIOD_S
        frames = injector.transmit("EPS_TorqueSensor", {"TorsionBarTorque": 0.0,
                                                        "TorqueSensorStatus": 0}, t_s, packer)
        out.append([_counter(m) for m in frames + injector.due(t_s)])
    return out


def test_a_delay_is_rounded_up_to_whole_periods_as_the_help_says() -> None:
    # the ECU sends at the start of its periods: 0.5 ms is 1 ms, 1.5 ms is 2 ms
    assert _delayed_counters(0.0005) == [[0], [1], [], [3, 2], [4], [5]]
    assert _delayed_counters(0.001) == [[0], [1], [], [3, 2], [4], [5]]
    assert _delayed_counters(0.0015) == [[0], [1], [], [3], [4, 2], [5]]
    from bench_sim.cli.run import EPILOG

    assert "delay_ms (delay; rounded up to whole periods" in " ".join(EPILOG.split())


def test_a_delay_of_zero_is_refused() -> None:
    # it counted every frame as a 'delay' hit and sent each at once, in order
    with pytest.raises(ConfigError) as info:
        parse_fault("delay:delay_ms=0,window=1-2")
    assert str(info.value) == ("--fault 'delay:delay_ms=0,window=1-2': fault delay: delay_s = 0 "
                               "delays nothing (a delay is held for whole ECU periods, at least "
                               "one: give delay_ms > 0)")


@pytest.mark.parametrize(("text", "line"), [
    ("wrong_dlc:dlc=3.5", "dlc = '3.5' is not an integer"),   # said "is not a number"
    ("drop:window=1", "window = '1' must be START-END in s of scenario time, e.g. "
                      "window=2.0-2.5"),                      # said "'1' is not a number"
])
def test_a_malformed_setting_is_named_for_what_it_lacks(text: str, line: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse_fault(text)
    assert str(info.value) == f"--fault {text!r}: {line}"


def test_a_window_that_starts_before_the_scenario_is_refused() -> None:
    # before an on_reference scenario starts, the ECU looks faults up at t = -1: a window from
    # -2 s acted on the frames before the start, one from -0.5 s did not
    with pytest.raises(ConfigError) as info:
        parse_fault("drop:start=-2,end=1")
    assert str(info.value) == ("--fault 'drop:start=-2,end=1': fault drop: window start -2 s is "
                               "before the scenario's start (scenario time counts from 0)")


def test_freeze_counter_at_a_rate_repeats_the_counter_of_the_frame_before() -> None:
    # the hits at a rate carried the window's onset counter after the counter had run on:
    # the receiver saw jumps back (lost frames), not the documented counter repeats
    frames, injector = _stream([FaultSpec("freeze_counter", rate=0.3, t_start_s=0.010,
                                          t_end_s=0.150)])
    hits = injector.counts["freeze_counter"]
    assert 20 < hits < 70
    health = _parse(frames)[0].health["EPS_TorqueSensor"]
    assert health.counter_jumps == 0 and health.lost_frames == 0
    # a hit right after a hit repeats a counter that was itself a repeat: still no jump
    assert health.counter_repeats == hits and health.valid == len(frames) - hits


def test_bus_silence_at_a_rate_silences_whole_periods() -> None:
    # the draw was per frame: a 'silent' period sent the velocity frame beside a lost torque
    # frame, a drop on every message rather than an ECU off the bus
    injector, packer = FaultInjector((FaultSpec("bus_silence", rate=0.3),), seed=3), Packer()
    sent = []
    for k in range(300):
        t_s = k * PERIOD_S
        frames = injector.transmit("EPS_TorqueSensor", {"TorsionBarTorque": 0.0,
                                                        "TorqueSensorStatus": 0}, t_s, packer)
        frames += injector.transmit("EPS_RotorVelocity", {"RotorVelocity": 0.0,
                                                          "RotorVelocityStatus": 0}, t_s, packer)
        sent.append(len(frames + injector.due(t_s)))
    assert set(sent) == {0, 2}
    silent = sent.count(0)
    assert 60 < silent < 120 and injector.counts["bus_silence"] == 2 * silent


def test_two_freeze_counters_at_a_rate_may_overlap() -> None:
    # refused as 'each freezes its own onset counter', which c4b8807's rate semantics made
    # untrue: at a rate every hit repeats the frame before, whichever fault drew it
    specs = specs_from_list([{"kind": "freeze_counter", "rate": 0.01},
                             {"kind": "freeze_counter", "rate": 0.2, "t_start_s": 1.0,
                              "t_end_s": 2.0}], "s.toml")
    assert len(specs) == 2
    with pytest.raises(ConfigError, match="each freezes its own onset counter"):
        specs_from_list([{"kind": "freeze_counter", "rate": 0.01},
                         {"kind": "freeze_counter", "t_start_s": 1.0, "t_end_s": 2.0}],
                        "s.toml")


def test_a_rate_of_zero_is_refused() -> None:
    # it was accepted, its window logged as fault_on/fault_off, and it never hit a frame
    with pytest.raises(ConfigError) as info:
        parse_fault("corrupt_crc:rate=0,window=1-2")
    assert str(info.value) == ("--fault 'corrupt_crc:rate=0,window=1-2': fault corrupt_crc: "
                               "rate = 0 hits no frame (give a rate in (0, 1], or leave the fault "
                               "out)")


# --------------------------------------------------------------------------------------
# Hand mutations of bench_sim/faults.py that the tests above let through (helper-68)
# --------------------------------------------------------------------------------------

def test_the_fault_seed_chooses_the_draws() -> None:
    """A rate's hits are drawn from the seeded generator: one seed gives one run, another
    seed another (a seed that was ignored gave every seed the same frames)."""
    def lost(seed: int) -> list[int]:
        frames, injector = _stream([FaultSpec("drop", rate=0.5)], n=200, seed=seed)
        sent = {(m.data[1] & 0x0F, bytes(m.data)) for m in frames}
        assert len(frames) + injector.counts["drop"] == 200
        return sorted(sent)

    runs = {seed: lost(seed) for seed in (0, 1, 7)}
    assert runs[0] == lost(0)
    assert runs[0] != runs[1] and runs[0] != runs[7] and runs[1] != runs[7]


def test_two_bus_silences_at_a_rate_draw_each_for_itself() -> None:
    """Two bus_silence faults at rates 0.2 and 0.5: a period is silent when either draws it,
    1 - 0.8 x 0.5 = 0.6 of 2000 periods (sd 21.9, 4 sd bounds 1112..1288). With one draw
    shared, the silent share was the first fault's 0.2."""
    injector, packer = FaultInjector((FaultSpec("bus_silence", rate=0.2),
                                      FaultSpec("bus_silence", rate=0.5)), seed=5), Packer()
    sent = []
    for k in range(2000):
        t_s = k * PERIOD_S
        frames = injector.transmit("EPS_TorqueSensor", {"TorsionBarTorque": 0.0,
                                                        "TorqueSensorStatus": 0}, t_s, packer)
        frames += injector.transmit("EPS_RotorVelocity", {"RotorVelocity": 0.0,
                                                          "RotorVelocityStatus": 0}, t_s, packer)
        sent.append(len(frames))
    assert set(sent) == {0, 2}
    assert 1112 <= sent.count(0) <= 1288


def test_stuck_sensor_at_a_rate_repeats_the_value_of_its_onset() -> None:
    """stuck_sensor at rate 0.5 in [10, 100) ms: a hit frame carries the value of the first
    hit (the fault's onset), also after frames between hits went out with their own value;
    90 frames, 4 sd bounds of the hits 26..64. Forgetting the onset at a frame without a hit
    froze a new value after each gap."""
    frames, injector = _stream([FaultSpec("stuck_sensor", rate=0.5, t_start_s=0.010,
                                          t_end_s=0.100)], n=120, seed=4)
    _, decoded = _parse(frames)
    values = [round(d.values["TorsionBarTorque"], 6) for d in decoded]
    hits = injector.counts["stuck_sensor"]
    assert 26 <= hits <= 64
    off = [(k, v) for k, v in enumerate(values) if v != round(0.001 * k, 6)]
    assert all(10 < k < 100 for k, _ in off)
    onset = {v for _, v in off}
    assert len(onset) == 1 and 0.010 <= onset.pop() < 0.100
    assert len(off) == hits - 1         # the onset frame itself carries its own value


def test_adjacent_windows_of_one_kind_each_freeze_their_own_onset() -> None:
    """stuck_sensor [10, 20) and [20, 30) ms, both at their onset: frames 10..19 carry 10 mNm,
    20..29 carry 20 mNm. freeze_counter likewise: frames 10..19 carry counter 10, frame 20
    (the second window's onset) continues with 11, which 21..29 repeat; frame 30 goes on
    with 12. Keyed by message only, the second window kept the first one's onset."""
    frames, _ = _stream([FaultSpec("stuck_sensor", t_start_s=0.010, t_end_s=0.020),
                         FaultSpec("stuck_sensor", t_start_s=0.020, t_end_s=0.030)], n=40)
    _, decoded = _parse(frames)
    values = [round(d.values["TorsionBarTorque"], 6) for d in decoded]
    assert values[8:32] == [0.008, 0.009, *[0.010] * 10, *[0.020] * 10, 0.030, 0.031]
    frames, _ = _stream([FaultSpec("freeze_counter", t_start_s=0.010, t_end_s=0.020),
                         FaultSpec("freeze_counter", t_start_s=0.020, t_end_s=0.030)], n=40)
    assert [_counter(m) for m in frames[8:32]] == [8, 9, *[10] * 10, *[11] * 10, 12, 13]


def test_a_frozen_counter_holds_in_an_out_of_range_frame_too() -> None:
    """freeze_counter and out_of_range on frames 30..39: each carries 30 Nm (raw 30000, 1.5 x
    the 20 Nm maximum) and the onset counter 14 (30 mod 16), with a valid CRC; frame 40 goes
    on with 15. The out-of-range encoder ignored the frozen counter (15, 0, 1, ...)."""
    frames, _ = _stream([FaultSpec("freeze_counter", t_start_s=0.030, t_end_s=0.040),
                         FaultSpec("out_of_range", t_start_s=0.030, t_end_s=0.040)], n=45)
    assert [_counter(m) for m in frames[28:42]] == [12, 13, *[14] * 10, 15, 0]
    assert {int.from_bytes(m.data[2:4], "little", signed=True) for m in frames[30:40]} == {30000}
    parser, _ = _parse(frames)
    health = parser.health["EPS_TorqueSensor"]
    assert health.crc_errors == 0 and health.range_errors >= 1


def test_corrupt_crc_inverts_the_crc_byte_and_nothing_else() -> None:
    clean, _ = _stream([], n=30)
    frames, _ = _stream([FaultSpec("corrupt_crc", t_start_s=0.010, t_end_s=0.020)], n=30)
    for k, (good, bad) in enumerate(zip(clean, frames, strict=True)):
        flip = 0xFF if 10 <= k < 20 else 0x00
        assert bad.data[0] == good.data[0] ^ flip, k
        assert bytes(bad.data[1:]) == bytes(good.data[1:]), k


@pytest.mark.parametrize(("dlc", "payload"), [(8, lambda data: data + bytes(4)),
                                              (0, lambda data: b""),
                                              (2, lambda data: data[:2])])
def test_wrong_dlc_cuts_or_pads_the_payload_with_zeros(dlc: int, payload) -> None:
    clean, _ = _stream([], n=15)
    frames, _ = _stream([FaultSpec("wrong_dlc", dlc=dlc, t_start_s=0.010, t_end_s=0.012)], n=15)
    for k in (10, 11):
        assert frames[k].dlc == dlc and len(frames[k].data) == dlc
        assert bytes(frames[k].data) == payload(bytes(clean[k].data))
    assert frames[12].dlc == 4 and bytes(frames[12].data) == bytes(clean[12].data)
    parser, _ = _parse(frames)
    assert parser.health["EPS_TorqueSensor"].dlc_errors == 2


def test_a_delayed_frame_released_before_a_later_silence_is_sent() -> None:
    """Frame 20 delayed 3 ms leaves at 23 ms, before the silence of [40, 50) ms: 190 frames
    (the ten of the silence lost), the delayed one among them after frame 23. Released
    into a silence it is lost and counted with the silence's hits: [22, 30) loses frames
    22..29 and the delayed one, 9 bus_silence hits."""
    frames, injector = _stream([FaultSpec("delay", delay_s=0.003, t_start_s=0.020,
                                          t_end_s=0.021),
                                FaultSpec("bus_silence", t_start_s=0.040, t_end_s=0.050)])
    assert len(frames) == 190
    assert [_counter(m) for m in frames[19:25]] == [3, 5, 6, 7, 4, 8]
    assert injector.counts["bus_silence"] == 10 and injector.counts["delay"] == 1
    _, injector = _stream([FaultSpec("delay", delay_s=0.003, t_start_s=0.020, t_end_s=0.021),
                           FaultSpec("bus_silence", t_start_s=0.022, t_end_s=0.030)])
    assert injector.counts["bus_silence"] == 9


def test_a_delayed_frame_is_lost_only_in_a_silent_period_at_a_rate() -> None:
    """bus_silence at rate 0.3 everywhere; every torque frame delayed one period, velocity
    frames not. A period's velocity frame shows whether that period was silent; torque
    frame k is received exactly when period k was not silent (it was held, not silenced)
    and period k + 1 was not either (it left then). A silence at a rate lost every frame
    released while its window was open."""
    injector, packer = FaultInjector((FaultSpec("bus_silence", rate=0.3),
                                      FaultSpec("delay", ("EPS_TorqueSensor",), delay_s=0.001)),
                                     seed=11), Packer()
    silent, torque_received = [], []
    for k in range(300):
        t_s = k * PERIOD_S
        sent = injector.transmit("EPS_TorqueSensor", {"TorsionBarTorque": 0.001 * k,
                                                      "TorqueSensorStatus": 0}, t_s, packer)
        velocity = injector.transmit("EPS_RotorVelocity", {"RotorVelocity": 0.0,
                                                           "RotorVelocityStatus": 0}, t_s, packer)
        assert sent == []
        silent.append(velocity == [])
        for frame in injector.due(t_s):
            torque_received.append(round(Parser(messages=["EPS_TorqueSensor"]).feed(
                frame, 0).values["TorsionBarTorque"] / 0.001))
    expected = [k for k in range(299) if not silent[k] and not silent[k + 1]]
    assert 60 < sum(silent) < 120
    assert torque_received == expected


@pytest.mark.parametrize("delay_ms", [1, 3, 5])
def test_every_delayed_frame_leaves_its_delay_later_none_lost_to_rounding(delay_ms: int) -> None:
    """Every frame of 200 delayed by whole periods: frame k leaves in period k + delay, so
    the receiver gets frames 0 .. 199 - delay in order (the last ones are still held). The
    release time t_k + delay is a float sum that lies a hair above t_(k+delay) for some k
    (frames 34, 35, 36, ... at 3 ms); without the release check's tolerance such a frame was
    neither due nor held any more: lost."""
    frames, injector = _stream([FaultSpec("delay", delay_s=delay_ms / 1000)], n=200)
    assert injector.counts["delay"] == 200
    _, decoded = _parse(frames)
    assert [round(d.values["TorsionBarTorque"] / 0.001) for d in decoded] == list(
        range(200 - delay_ms))
