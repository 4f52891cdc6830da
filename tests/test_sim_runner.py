"""bench_sim.runner: lockstep and real-time stepping against a scripted peer on a virtual bus.

Written for hand mutations of runner.py that test_ecu let through: in lockstep the latched
command applied in the period it answers (no computation delay), a foreign frame or a copy
of the last command taken as the period's answer, the copies not counted; in real time no
command ever latched."""

from __future__ import annotations

import json
from pathlib import Path

import can
import pytest
from mcap.reader import make_reader
from peers import ServicePeer, constant, counting, lockstep_against

from bench_sim.ecu import EcuConfig, SimulatedEcu, make_plant
from bench_sim.runner import run_realtime

QUIET = EcuConfig(torque_noise_nm=0.0, torque_resolution_nm=0.0, velocity_noise_radps=0.0,
                  velocity_resolution_radps=0.0)


def test_lockstep_applies_command_k_in_period_k_plus_1_and_waits_past_other_frames(
        tmp_path: Path) -> None:
    """The peer answers sensor frame k with command k (k mNm). On frame 21 it first sends a
    copy of command 20 and a reference frame (neither is period 21's answer), and command
    21 only 20 ms later. Period k applies command k - 1 throughout: the records, logged
    before each step, hold the request applied in the period before (command k - 2)."""
    reference = ("EPS_TorqueReference", {"SteeringTorqueReference": 0.0, "ReferenceValid": 0})
    ecu = SimulatedEcu(make_plant("linear"), config=QUIET)
    result, _ = lockstep_against(counting(late_at=21, before_late=[reference]), ecu,
                                 tmp_path / "sim.mcap")
    assert result.lockstep_wait_timeouts == 0
    assert result.lockstep_duplicates == 1
    with open(tmp_path / "sim.mcap", "rb") as handle:
        records = [json.loads(m.data) for _, _, m in make_reader(handle).iter_messages(
            topics=["/sim/state"])]
    assert len(records) == 40
    assert [round(r["command_nm"] * 1000) for r in records[1:]] == list(range(39))
    applied = [round(r["motor_torque_req_nm"] * 1000) for r in records]
    assert applied == [0, 0, *range(38)]


def test_realtime_commands_reach_the_motor() -> None:
    """A peer answering every torque frame with 1 Nm: after 0.2 s the PT1 motor (tau of a
    few ms) gives 1 Nm. Without the latch of the commands drained each period it gave 0."""
    ecu = SimulatedEcu(make_plant("linear"), config=QUIET)
    with ServicePeer(constant(1.0)) as peer, \
            can.Bus(interface="virtual", channel=peer.channel) as bus:
        result = run_realtime(ecu, bus, duration_s=0.2)
    assert result.periods == 200
    assert ecu.stats.commands_valid > 0
    assert ecu.state_record()["command_nm"] == 1.0
    assert ecu.plant.motor_torque_nm == pytest.approx(1.0, abs=0.05)
