"""`eps-sim run --fault` against `eps-rt run`, two processes on udp_multicast in a netns.

The in-process tests (tests/test_faults.py) give every fault kind's reaction with the
simulated ECU and the service stepped together; here the same reaction comes through both
console scripts as a bench user runs them: the fault given on eps-sim's command line, the
service's state, event and counter read from its own log and --summary-json, its commands
from its log. The simulator runs in lockstep (one period per command), so the scenario time
of the fault window is reached whatever the host's load; the service's sensor timeout is
raised to 1 s so that a host stall (10-60 ms seen on this VM, tests/test_netns.py) cannot stop
it first: the frame-level faults under test do not depend on it.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from eps_rt.codec import Parser
from eps_rt.logread import read_log

pytestmark = [pytest.mark.netns, pytest.mark.slow]

TORQUE_LIMIT_NM = 4.0           # the service's default limits.torque_limit_nm
RAMP_S = 0.1                    # and safety.ramp_time_s
WINDOW = "1.0-1.1"              # s of scenario time

# (fault kind, the parser counter of EPS_TorqueSensor that counts it)
KINDS = [("corrupt_crc", "crc_errors"), ("wrong_dlc", "dlc_errors"),
         ("out_of_range", "range_errors")]


@pytest.mark.parametrize(("kind", "counter"), KINDS, ids=[k for k, _ in KINDS])
def test_a_fault_injected_by_eps_sim_stops_eps_rt_run(netns, tmp_path: Path, kind: str,
                                                      counter: str) -> None:
    bus = ["-i", "udp_multicast", "-c", netns.udp_channel]
    sim_log, service_log = tmp_path / "sim.mcap", tmp_path / "service.mcap"
    summary_path = tmp_path / "service.json"
    service = netns.popen(
        [sys.executable, "-m", "eps_rt.cli", "run", *bus, "--no-rt", "--reference", "step:0.5",
         "--log", str(service_log), "--summary-json", str(summary_path), "--progress", "0",
         "--set", "safety.timeout_ticks=1000", "--set", "safety.stale_ticks=1000"],
        stderr=subprocess.PIPE, text=True)
    sim = netns.popen(
        [sys.executable, "-m", "bench_sim.cli", "run", *bus, "--lockstep", "--model", "linear",
         "--duration", "1.5", "--fault", f"{kind}:window={WINDOW}", "--log", str(sim_log)],
        stderr=subprocess.PIPE, text=True)
    _, sim_err = sim.communicate(timeout=180)         # 1.5 s of scenario time, then it ends
    assert sim.returncode == 0, sim_err
    service.send_signal(signal.SIGTERM)
    _, service_err = service.communicate(timeout=60)
    assert service.returncode == 0, service_err
    assert f"'{kind}': 200" in sim_err                # both sensor messages, 100 periods

    # counter and state: the service's own summary
    summary = json.loads(summary_path.read_text())
    assert summary["rx"]["EPS_TorqueSensor"][counter] > 0, summary["rx"]
    assert summary["first_fault"] == "E2E_ERRORS", service_err
    assert summary["state"] == "SAFE_STOP"
    # event: the stop named E2E_ERRORS, after the simulator opened the window (one clock)
    log = read_log(service_log)
    events = log.table("/eps/event")
    stops = [i for i, (k, d) in enumerate(zip(events["kind"], events["detail"], strict=True))
             if k == "state" and str(d).endswith("-> SAFE_STOP (E2E_ERRORS)")]
    assert len(stops) == 1, list(events["detail"])
    stop_ns = int(events.log_time_ns[stops[0]])
    sim_events = read_log_events(sim_log)
    (fault_on_ns,) = [t for t, kind_ in sim_events if kind_ == "fault_on"]
    assert stop_ns >= fault_on_ns
    # the torque limit held on every cycle; from the stop on ControlActive 0, and 0 Nm
    # from ramp_time_s after the stop on, in loop periods (the grid index): the ramp keeps its
    # wall time on a loop that misses deadlines
    cycles = log.table("/eps/cycle")
    command = np.asarray(cycles["motor_torque_cmd_nm"], dtype=float)
    assert np.max(np.abs(command)) <= TORQUE_LIMIT_NM
    first = int(np.argmax(np.asarray(cycles.log_time_ns) >= stop_ns))
    assert str(cycles["state"][first]) == "SAFE_STOP"
    assert not np.any(np.asarray(cycles["control_active"], dtype=bool)[first:])
    ramp_periods = round(RAMP_S * 1000)
    grid = np.asarray(cycles["cycle"], dtype=np.int64)
    after = grid >= grid[first] + ramp_periods
    assert np.any(after) and np.all(command[after] == 0.0)
    # and the last command on the bus: 0 Nm with ControlActive 0
    parser = Parser(messages=["EPS_MotorTorqueCmd"])
    tx = log.table("/can/tx")
    sent = [parser.feed_data(int(i), bytes.fromhex(str(d)), 0)
            for i, d in zip(tx["id"], tx["data"], strict=True) if int(i) == 0x0A4]
    last = [f for f in sent if f is not None][-1].values
    assert last["MotorTorqueRequest"] == 0.0 and last["ControlActive"] == 0


def read_log_events(path: Path) -> list[tuple[int, str]]:
    """(log time [ns], kind) of the simulator log's /eps/event records."""
    from mcap.reader import make_reader

    with open(path, "rb") as handle:
        return [(m.log_time, json.loads(m.data)["kind"]) for _, _, m in
                make_reader(handle).iter_messages(topics=["/eps/event"])]
