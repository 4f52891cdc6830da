"""eps_rt.servicestats: each figure of a service's summary comes from its own counter.

A service in lockstep with a scripted ECU on python-can's virtual bus (the real codec); the
timing statistics are built from given samples, so no figure depends on this machine's clock.
"""

from __future__ import annotations

import itertools

import can
import pytest

from eps_rt.codec import CAN_ERR_BUSOFF
from eps_rt.config import load_config
from eps_rt.peer import ScriptedEcu
from eps_rt.service import Service
from eps_rt.servicestats import CONTROL, DECODE, ENCODE, LOG, PHASES, RECEIVE, SEND
from eps_rt.timing import LatencyStats

NS = 1_000_000
_channel = itertools.count()


@pytest.fixture(scope="module")
def artifact(pi_test_artifact):
    return pi_test_artifact


class Lockstep:
    """A service and a scripted ECU on one virtual channel, stepped together."""

    def __init__(self, artifact) -> None:
        channel = f"stats-{next(_channel)}"
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.peer_bus = can.Bus(interface="virtual", channel=channel)
        self.ecu = ScriptedEcu(self.peer_bus)
        self.service = Service(load_config({"service.reference": "step"}, env={}), self.bus,
                               artifact)
        self.k = 0

    def step(self, n: int) -> None:
        for _ in range(n):
            self.ecu.send()
            self.service.cycle(self.k * NS)
            self.ecu.receive()
            self.ecu.advance()
            self.k += 1

    def close(self) -> None:
        self.bus.shutdown()
        self.peer_bus.shutdown()


@pytest.fixture
def rig(artifact):
    r = Lockstep(artifact)
    yield r
    r.close()


def _stats(values_us: list[float]) -> LatencyStats:
    out = LatencyStats()
    for v in values_us:
        out.add(round(v * 1000))
    return out


def test_each_phase_index_is_the_slot_of_the_phase_it_names() -> None:
    """The cycle adds its time to phase_ns[CONTROL], phase_ns[SEND], ...; the summary names
    slot i PHASES[i]: a constant pointing at another's slot (CONTROL and ENCODE swapped, say)
    reported the packer's time as the controller's, and no other test saw it."""
    assert PHASES == ("receive", "decode", "control", "encode", "send", "log")
    assert [PHASES[i] for i in (RECEIVE, DECODE, CONTROL, ENCODE, SEND, LOG)] == list(PHASES)


def test_the_phase_means_are_each_slots_total_per_cycle(rig: Lockstep) -> None:
    """100 cycles with 100, 200, ... 600 us in the six slots are 1 ... 6 us a cycle, each
    under its own name; 'other' is the rest of a 50 us compute."""
    rig.step(100)
    service = rig.service
    service.compute = _stats([50.0] * 100)
    for slot, us in zip((RECEIVE, DECODE, CONTROL, ENCODE, SEND, LOG), range(1, 7),
                        strict=True):
        service.phase_ns[slot] = us * 100 * 1000
    means = service.summary()["compute_phases_us"]
    assert means == pytest.approx({"receive": 1.0, "decode": 2.0, "control": 3.0, "encode": 4.0,
                                   "send": 5.0, "log": 6.0, "other": 50.0 - 21.0})


def test_a_summary_before_the_first_cycle_has_every_key_at_zero(artifact) -> None:
    """Before any cycle (a run stopped at once) the phases read 0 under the same keys as
    after one, 'other' included, so a reader of --summary-json finds the key it reads."""
    with can.Bus(interface="virtual", channel=f"stats-{next(_channel)}") as bus:
        summary = Service(load_config({"service.reference": "step"}, env={}), bus,
                          artifact).summary()
    assert summary["compute_phases_us"] == dict.fromkeys((*PHASES, "other"), 0.0)
    assert summary["cycles"] == summary["overruns"] == summary["own_echoes"] == 0
    assert summary["state_cycles"] == {"INIT": 0, "ACTIVE": 0, "DEGRADED": 0, "SAFE_STOP": 0,
                                       "FAULT": 0}


def test_each_timing_figure_is_the_summary_of_its_own_samples(rig: Lockstep) -> None:
    """Lateness, compute (wall clock) and compute_cpu (thread clock) from three different
    sets of samples: each key shows its own (compute_cpu read compute's figures unnoticed,
    as both clocks read alike on a quiet machine)."""
    rig.step(10)
    service = rig.service
    service.lateness = _stats([2.0] * 9 + [700.0])
    service.compute = _stats([60.0] * 9 + [300.0])
    service.compute_cpu = _stats([40.0] * 9 + [90.0])
    summary = service.summary()
    assert summary["lateness"]["max_us"] == 700.0 and summary["lateness"]["p50_us"] == 3.0
    assert summary["compute"]["max_us"] == 300.0 and summary["compute"]["p50_us"] == 61.0
    assert summary["compute_cpu"]["max_us"] == 90.0 and summary["compute_cpu"]["p50_us"] == 41.0
    assert summary["compute_cpu"]["mean_us"] == pytest.approx(45.0)


def test_the_counts_of_a_run_are_each_in_their_own_key(rig: Lockstep) -> None:
    """200 cycles ACTIVE, the sensors silent for 50 (3 more ACTIVE while the samples age, 7
    DEGRADED, then SAFE_STOP), a bus-off error frame (FAULT), two frames of an unknown ID,
    and a cycle after 2 missed deadlines: each count where it belongs, every fault in
    'faults' and only the first in 'first_fault'."""
    rig.step(200)
    rig.ecu.silent = True
    rig.step(50)
    for _ in range(2):
        rig.peer_bus.send(can.Message(arbitration_id=0x7E1, data=b"\x01", is_extended_id=False))
    rig.peer_bus.send(can.Message(arbitration_id=CAN_ERR_BUSOFF, is_error_frame=True, dlc=8,
                                  data=bytes(8)))
    rig.step(10)
    rig.k += 2
    rig.step(1)                                 # after two missed deadlines
    service = rig.service
    service.tx_errors, service.rx_errors = 4, 5      # the send and receive sides' counts
    summary = service.summary()
    assert summary["cycles"] == 261 and summary["overruns"] == 0
    assert summary["state_cycles"] == {"INIT": 0, "ACTIVE": 203, "DEGRADED": 7,
                                       "SAFE_STOP": 40, "FAULT": 11}
    assert summary["state"] == "FAULT"
    assert summary["faults"] == "SENSOR_TIMEOUT|BUS_OFF"
    assert summary["first_fault"] == "SENSOR_TIMEOUT"
    assert summary["error_frames"] == 1
    assert (summary["tx_errors"], summary["rx_errors"]) == (4, 5)
    assert summary["unknown_ids"] == {0x7E1: 2}
    assert set(summary["rx"]) == {"EPS_TorqueSensor", "EPS_RotorVelocity"}
    assert summary["rx"]["EPS_TorqueSensor"]["frames"] == 200


def test_missed_deadlines_are_the_summarys_overruns(rig: Lockstep) -> None:
    """A cycle told it follows 3 missed deadlines, then one after 2 more: 5 overruns."""
    rig.step(20)
    service = rig.service
    service.cycle(23 * NS, missed=3)
    service.cycle(26 * NS, missed=2)
    summary = service.summary()
    assert (summary["cycles"], summary["overruns"]) == (22, 5)
