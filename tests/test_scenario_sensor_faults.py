"""The shipped scenario sensor_faults against the service, in lockstep on python-can's virtual
bus: each of its windows gets the reaction its file documents (state, event, counter).

Before, its 1 % drops and 1 % bad CRCs stopped the service on E2E_ERRORS 67 ms after
activation, so its bus-silence window at 3 s never met an ACTIVE service.
"""

from __future__ import annotations

from pathlib import Path

import can
import pytest

from bench_sim.scenarios import load_scenario

SENSORS = ("EPS_TorqueSensor", "EPS_RotorVelocity")
SILENCE_K = 3000            # the bus silence starts at 3.0 s: cycle 3000 at 1 kHz
DURATION_S = 3.4


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory):
    """The service (default controller, built-in 1 Nm step reference) and the simulated ECU
    (default nonlinear plant, default fault seed) with the shipped scenario, cycle by cycle
    as in tests/test_faults.py; the service logs through its real writer process."""
    from bench_sim.ecu import EcuConfig, SimulatedEcu, make_plant
    from eps_rt.artifact import load_artifact
    from eps_rt.config import load_config
    from eps_rt.service import Service, open_log

    config = load_config({"service.reference": "step", "rt.sched_fifo": False, "rt.cpu": -2,
                          "rt.mlockall": False, "rt.timer_slack_ns": 0, "rt.gc_freeze": False},
                         env={})
    artifact = load_artifact(config["service.controller"])
    ecu = SimulatedEcu(make_plant(), load_scenario("sensor_faults"), EcuConfig())
    log_path = tmp_path_factory.mktemp("sensor_faults") / "run.mcap"
    channel = "scenario-sensor-faults"
    with can.Bus(interface="virtual", channel=channel) as service_bus, \
            can.Bus(interface="virtual", channel=channel) as ecu_bus:
        log = open_log(config, artifact, str(log_path))
        try:
            service = Service(config, service_bus, artifact, log=log)
            records = []
            counts_at_silence = {}
            for k in range(round(DURATION_S / 0.001)):
                if k == SILENCE_K:
                    counts_at_silence = dict(ecu.faults.counts)
                for frame in ecu.frames():
                    ecu_bus.send(frame)
                now_ns = k * 1_000_000
                records.append(service.cycle(now_ns, k, now_ns))
                while (msg := ecu_bus.recv(timeout=0.0)) is not None:
                    ecu.receive(msg)
                ecu.advance()
                ecu.latch()
        finally:
            assert log.close() == 0
    return records, service.summary(), ecu, counts_at_silence, log_path


def _runs(records, start: int = 0, end: int | None = None) -> list[tuple[int, str]]:
    """(first cycle, state) of each run of one state in records[start:end]."""
    out: list[tuple[int, str]] = []
    for k, r in enumerate(records[start:end], start):
        if not out or out[-1][1] != r.state.name:
            out.append((k, r.state.name))
    return out


def test_random_drops_and_bad_crcs_degrade_and_recover_without_a_stop(run) -> None:
    records, summary, _, counts, _ = run
    # both kinds were injected before the silence, and the service counted what it rejected
    assert counts["drop"] > 0 and counts["corrupt_crc"] > 0
    rx = {name: summary["rx"][name] for name in SENSORS}
    assert sum(h["crc_errors"] for h in rx.values()) > 0
    assert sum(h["lost_frames"] for h in rx.values()) > 0
    assert sum(h["counter_jumps"] for h in rx.values()) > 0
    # armed in the first cycle; before the silence only ACTIVE and DEGRADED, several
    # DEGRADED episodes, each back to ACTIVE, and ACTIVE when the silence begins
    runs = _runs(records, 0, SILENCE_K)
    assert runs[0] == (0, "ACTIVE")
    assert {state for _, state in runs} == {"ACTIVE", "DEGRADED"}
    degraded = [k for k, state in runs if state == "DEGRADED"]
    assert len(degraded) >= 3
    assert runs[-1][1] == "ACTIVE"
    # each DEGRADED episode is an E2E reject (fault bit E2E_ERRORS), shorter than a stop
    from eps_rt.safety import Fault

    for k in degraded:
        assert records[k].faults & Fault.E2E_ERRORS
        assert not records[k].faults & Fault.SENSOR_TIMEOUT
    assert all(r.control_active for r in records[:SILENCE_K])


def test_the_bus_silence_stops_on_sensor_timeout_and_ramps_to_zero(run) -> None:
    records, summary, ecu, counts, _ = run
    assert ecu.faults.counts["bus_silence"] > counts.get("bus_silence", 0) == 0
    assert summary["first_fault"] == "SENSOR_TIMEOUT" and summary["state"] == "SAFE_STOP"
    from eps_rt.safety import Fault

    runs = _runs(records, SILENCE_K)
    assert [state for _, state in runs] == ["ACTIVE", "DEGRADED", "SAFE_STOP"]
    (stale_k, _), (stop_k, _) = runs[1:]
    # the samples age past stale_ticks = 3 cycles (DEGRADED, control on the held samples),
    # then past timeout_ticks = 10: the stop comes 10-11 cycles in
    assert SILENCE_K + 3 <= stale_k <= SILENCE_K + 4
    assert SILENCE_K + 10 <= stop_k <= SILENCE_K + 11
    assert records[stop_k].faults & Fault.SENSOR_TIMEOUT
    assert all(r.control_active for r in records[stale_k:stop_k])
    # the ramp: ControlActive 0 from the stop on, 0 Nm after the ramp time (0.1 s), and the
    # service stays stopped when the frames come back at 3.2 s (safety.recovery = never)
    assert all(not r.control_active for r in records[stop_k:])
    assert all(r.motor_torque_cmd_nm == 0.0 for r in records[stop_k + 100:])
    assert records[-1].state.name == "SAFE_STOP"


def test_the_log_names_each_reaction(run) -> None:
    """/eps/event: a DEGRADED entry and its return for each episode, the stop last, naming
    SENSOR_TIMEOUT; every change at the cycle the records show it."""
    from eps_rt.logread import read_log

    records, _, _, _, log_path = run
    events = read_log(Path(log_path)).table("/eps/event")
    changes = [(int(c), str(d)) for kind, c, d in zip(events["kind"], events["cycle"],
                                                     events["detail"], strict=True)
               if kind == "state"]
    states = ["INIT"] + [r.state.name for r in records]
    assert [c for c, _ in changes] == [k for k in range(len(records))
                                       if states[k + 1] != states[k]]
    degradations = [d for c, d in changes if c < SILENCE_K and "-> DEGRADED" in d]
    assert degradations and all(d == "ACTIVE -> DEGRADED (E2E_ERRORS)" for d in degradations)
    assert all(d == "DEGRADED -> ACTIVE" for c, d in changes
               if c < SILENCE_K and "-> ACTIVE" in d and "INIT" not in d)
    silence = [(c - SILENCE_K, d) for c, d in changes if c >= SILENCE_K]
    # stale samples are the soft form of SENSOR_TIMEOUT (DEGRADED), timed-out ones the stop
    assert [d for _, d in silence] == ["ACTIVE -> DEGRADED (SENSOR_TIMEOUT)",
                                       "DEGRADED -> SAFE_STOP (SENSOR_TIMEOUT)"]
    assert 3 <= silence[0][0] <= 4 and 10 <= silence[1][0] <= 11
