"""Each kind of log declares the channels it writes, no empty ones.

Before, every log declared all five topics of the contract: an ``eps-rt run`` log carried an
empty ``/sim/state`` channel (helper-47's audit: Foxglove lists it, a reader takes the file
for a simulator's), and an ``eps-sim run --log`` file empty ``/can/rx``, ``/can/tx`` and
``/eps/cycle`` channels.
"""

from __future__ import annotations

from pathlib import Path

import can
from mcap.reader import make_reader

from eps_rt.logger import LogClient


def _channels(path: Path) -> dict[str, int]:
    """``{topic: messages}`` of every channel the file declares."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    counts = summary.statistics.channel_message_counts
    return {ch.topic: counts.get(cid, 0) for cid, ch in summary.channels.items()}


def test_a_service_log_has_the_service_channels_only(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    log = LogClient(path, {"config": "{}"})
    log.frame(1_000_000, can.Message(arbitration_id=0xA0, data=b"\x01", is_extended_id=False),
              tx=False)
    log.event(2_000_000, 0.002, 2, "state", "INIT -> ACTIVE", "ACTIVE")
    assert log.close() == 0
    channels = _channels(path)
    assert set(channels) == {"/can/rx", "/can/tx", "/eps/cycle", "/eps/event"}
    assert channels["/can/rx"] == 1 and channels["/eps/event"] == 1


def test_the_demo_adds_its_sim_state_channel(tmp_path: Path) -> None:
    path = tmp_path / "demo.mcap"
    log = LogClient(path, {"config": "{}"}, extra_topics={"/sim/state": ["t", "torque_nm"]})
    log.floats("/sim/state", 1_000_000, [0.001, 0.5])
    assert log.close() == 0
    channels = _channels(path)
    assert set(channels) == {"/can/rx", "/can/tx", "/eps/cycle", "/eps/event", "/sim/state"}
    assert channels["/sim/state"] == 1


def test_a_simulator_log_has_its_own_two_channels(tmp_path: Path) -> None:
    from bench_sim.runner import SimStateLog

    path = tmp_path / "sim.mcap"
    log = SimStateLog(path)
    log.state(1_000_000, {"t": 0.001, "torque_nm": 0.25})
    log.event(2_000_000, "scenario_start", "hold", 0.002)
    log.close()
    assert _channels(path) == {"/eps/event": 1, "/sim/state": 1}


def test_a_synthetic_service_log_has_the_service_channels_only(tmp_path: Path) -> None:
    """eps_rt.synthlog writes lockstep logs 'as the service does' for the replay and report
    tests and scripts/bench_replay.py; it kept declaring every topic, an empty /sim/state
    among them, after the service's own logger stopped (51dc647)."""
    from eps_rt.synthlog import pi_artifact_bytes, write_lockstep_log

    path = tmp_path / "synth.mcap"
    write_lockstep_log(path, pi_artifact_bytes(), lambda t: 1.0, 200, frames=True)
    channels = _channels(path)
    assert set(channels) == {"/can/rx", "/can/tx", "/eps/cycle", "/eps/event"}
    assert channels["/eps/cycle"] == 200 and channels["/can/tx"] == 200
