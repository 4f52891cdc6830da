"""`eps-rt run` through the real console script, across processes on udp_multicast in a netns.

A scripted ECU (``python -m eps_rt.peer``) and the service run as separate processes inside a
network namespace of their own (the ``netns`` fixture); the peer records every frame it sees.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Message
from mcap.stream_reader import StreamReader

from eps_rt.codec import Parser
from eps_rt.safety import Fault

pytestmark = pytest.mark.netns
DT = 1e-3
EPS_RT = [sys.executable, "-m", "eps_rt.cli", "run"]


@pytest.fixture(scope="module")
def pi_path(pi_test_path) -> str:
    return str(pi_test_path)


def start_peer(netns, record: Path, *extra: str) -> subprocess.Popen:
    # The ECU is a real-time device: SCHED_FIFO keeps its 1 kHz frames coming on a loaded
    # machine (a stalled peer would be a sensor timeout, which is another test).
    rt = ["chrt", "-f", "20"] if shutil.which("chrt") else []
    proc = netns.popen([*rt, sys.executable, "-m", "eps_rt.peer", "-i", "udp_multicast", "-c",
                        netns.udp_channel, "--record", str(record), *extra],
                       stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "peer ready"
    return proc


def recorded(record: Path) -> list[dict]:
    """The frames the running peer has recorded so far: its complete lines only (the peer
    writes while this reads, so the last line may be half written)."""
    text = record.read_text() if record.exists() else ""
    text = text[:text.rfind("\n") + 1]
    return [json.loads(line) for line in text.splitlines() if line.strip()]


def settled_commands(record: Path, last: tuple[float, int], timeout_s: float = 10.0
                     ) -> list[tuple[float, int]]:
    """:func:`commands` once the peer has recorded ``last`` as the newest command (or
    ``timeout_s`` passed): the service's final frames may still be on their way to the
    peer, and from it to the file, when the service has exited."""
    deadline = time.monotonic() + timeout_s
    while (cmds := commands(record))[-1:] != [last] and time.monotonic() < deadline:
        time.sleep(0.05)
    return cmds


def commands(record: Path) -> list[tuple[float, int]]:
    parser = Parser(messages=["EPS_MotorTorqueCmd"])
    out = []
    for frame in recorded(record):
        decoded = parser.feed_data(frame["id"], bytes.fromhex(frame["data"]), 0)
        if decoded is not None:
            out.append((decoded.values["MotorTorqueRequest"], decoded.values["ControlActive"]))
    return out


def bus_args(netns) -> list[str]:
    return ["-i", "udp_multicast", "-c", netns.udp_channel]


@pytest.mark.parametrize(("args", "message"), [
    (["--set", "service.rat_hz=5"], "error: --set: unknown config key 'service.rat_hz'"),
    (["--set", "bus.bitrate=500000"],
     "error: --set bus.bitrate: the bus is python-can's: give -b/--bitrate"),
    (["--rate", "50"], "error: service.rate_hz = 50.0 (from flag): must be within 500..2000 Hz"),
    (["--controller", "/nonexistent/c.json"],
     "error: controller artifact /nonexistent/c.json does not exist"),
    (["--reference", "sine:x"], "error: reference 'sine:x': frequency 'x' is not a number"),
    (["--config", "/nonexistent.toml"], "error: config file '/nonexistent.toml' not found"),
])
def test_bad_input_is_one_line_before_any_frame(netns, tmp_path: Path, pi_path: str,
                                                args: list[str], message: str) -> None:
    record = tmp_path / "frames.jsonl"
    start_peer(netns, record, "--silent")
    run = netns.run([*EPS_RT, "--controller", pi_path, *bus_args(netns), "--no-rt", *args],
                    capture_output=True, text=True, timeout=60, check=False)
    assert run.returncode == 1
    assert run.stderr.strip().splitlines() == [run.stderr.strip()]
    assert run.stderr.strip().startswith(message)
    time.sleep(0.3)
    assert recorded(record) == []


def test_invalid_artifact_is_refused_before_any_frame(netns, tmp_path: Path) -> None:
    bad = tmp_path / "unstable.json"
    bad.write_text(json.dumps({"format": "eps-rt-controller/1", "name": "unstable", "dt": DT,
                               "inputs": ["torque_ref_nm", "torque_nm", "rotor_velocity_radps"],
                               "outputs": ["motor_torque_nm"], "A": [[1.5]],
                               "B": [[1.0, 0.0, 0.0]], "C": [[1.0]], "D": [[0.0, 0.0, 0.0]],
                               "design": {}}))
    record = tmp_path / "frames.jsonl"
    start_peer(netns, record, "--silent")
    run = netns.run([*EPS_RT, "--controller", str(bad), *bus_args(netns), "--no-rt"],
                    capture_output=True, text=True, timeout=60, check=False)
    assert run.returncode == 1 and "Traceback" not in run.stderr
    assert run.stderr.startswith("error: ") and len(run.stderr.strip().splitlines()) == 1
    assert "unstable" in run.stderr
    time.sleep(0.3)
    assert recorded(record) == []


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGHUP])
def test_sigterm_ramps_to_zero_inactive_and_finalises_the_log(netns, tmp_path: Path,
                                                              pi_path: str, sig: int) -> None:
    record = tmp_path / "frames.jsonl"
    log = tmp_path / "run.mcap"
    start_peer(netns, record)
    service = netns.popen([*EPS_RT, "--controller", pi_path, "--reference", "step",
                           "--log", str(log), *bus_args(netns), "--no-rt", "--progress", "0"],
                          stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and not any(a for _, a in commands(record)[-50:]):
        time.sleep(0.1)
    time.sleep(0.5)
    # the group: the log writer sees it too (SIGHUP, a closed terminal, reaches the
    # foreground group so; its default action ended both with no zero command, no footer)
    os.killpg(service.pid, sig)
    _, stderr = service.communicate(timeout=30)
    assert service.returncode == 0, stderr
    cmds = settled_commands(record, (0.0, 0))
    assert any(active for _, active in cmds), f"the service never became ACTIVE:\n{stderr}"
    assert cmds[-1] == (0.0, 0)
    with open(log, "rb") as f:                       # summary and index written
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic for c in summary.channels.values()}
        counts = summary.statistics.channel_message_counts
        events = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/eps/event"])]
        last = json.loads(list(reader.iter_messages(topics=["/eps/cycle"]))[-1][2].data)
    assert {"/can/rx", "/can/tx", "/eps/cycle", "/eps/event"} <= topics
    assert all(counts.get(c.id, 0) > 0 for c in summary.channels.values()
               if c.topic != "/sim/state")
    assert events[-1]["kind"] == "stop"
    assert last["faults"] & Fault.SHUTDOWN and last["motor_torque_cmd_nm"] == 0.0
    assert last["state"] in ("SAFE_STOP", "FAULT") and last["control_active"] is False
    assert "SAFE_STOP" in stderr


def test_sighup_with_the_terminal_gone_still_stops_cleanly(netns, tmp_path: Path,
                                                          pi_path: str) -> None:
    """SIGHUP because the terminal closed: the console writes then fail (EIO on a tty; here
    EPIPE, the read ends of stdout and stderr closed first). The service still ramps to zero,
    sends ControlActive = 0 and finishes its log, exit 0, instead of a traceback on the way."""
    record = tmp_path / "frames.jsonl"
    log = tmp_path / "hup.mcap"
    start_peer(netns, record)
    service = netns.popen([*EPS_RT, "--controller", pi_path, "--reference", "step",
                           "--log", str(log), *bus_args(netns), "--no-rt", "--progress", "0.2"],
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and not any(a for _, a in commands(record)[-50:]):
        time.sleep(0.1)
    service.stdout.close()
    service.stderr.close()
    time.sleep(0.5)                                  # progress lines now fail to be written
    os.killpg(service.pid, signal.SIGHUP)
    assert service.wait(timeout=30) == 0
    assert settled_commands(record, (0.0, 0))[-1] == (0.0, 0)
    with open(log, "rb") as f:
        reader = make_reader(f)
        assert reader.get_summary() is not None
        events = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/eps/event"])]
    assert events[-1]["kind"] == "stop"


def test_sigkill_loses_at_most_the_last_second(netns, tmp_path: Path, pi_path: str) -> None:
    record = tmp_path / "frames.jsonl"
    log = tmp_path / "killed.mcap"
    start_peer(netns, record)
    service = netns.popen([*EPS_RT, "--controller", pi_path, "--reference", "sine:1",
                           "--log", str(log), *bus_args(netns), "--no-rt", "--quiet"])
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and len(commands(record)) < 2500:
        time.sleep(0.1)
    kill_ns = time.monotonic_ns()
    os.killpg(service.pid, signal.SIGKILL)           # the service and its log writer
    service.wait(timeout=10)
    times = []
    with open(log, "rb") as f:
        try:
            for rec in StreamReader(f, skip_magic=False).records:
                if isinstance(rec, Message):
                    times.append(rec.log_time)
        except EndOfFile:
            pass
    assert len(times) > 1000
    assert (kill_ns - max(times)) / 1e9 <= 1.0


def test_a_writer_killed_just_before_the_stop_counts_in_the_summarys_drops(
        netns, tmp_path: Path, pi_path: str) -> None:
    """The loop looks for a dead writer once a second; one that dies just before the stop is
    found by the log's close, and `run` reports (and writes in --summary-json) the drops
    counted after it: the records since the file's last closed chunk."""
    record = tmp_path / "frames.jsonl"
    summary_path = tmp_path / "summary.json"
    start_peer(netns, record)
    service = netns.popen([*EPS_RT, "--controller", pi_path, "--reference", "sine:1",
                           "--log", str(tmp_path / "k.mcap"), *bus_args(netns), "--no-rt",
                           "--quiet", "--summary-json", str(summary_path)],
                          stderr=subprocess.PIPE, text=True)
    children = Path(f"/proc/{service.pid}/task/{service.pid}/children")
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and len(commands(record)) < 1500:
        time.sleep(0.05)
    (writer,) = [int(pid) for pid in children.read_text().split()]
    os.kill(writer, signal.SIGKILL)
    os.kill(service.pid, signal.SIGTERM)             # before the loop's next look
    _, stderr = service.communicate(timeout=30)
    assert service.returncode == 0, stderr
    summary = json.loads(summary_path.read_text())
    assert "log writer exited with -9" in stderr
    assert summary["log_drops"] > 0
    assert f"{summary['log_drops']} records dropped" in stderr


def test_the_summary_names_the_cpu_priority_and_spin_it_applied(netns, tmp_path: Path,
                                                                  pi_path: str) -> None:
    """The real-time line says which CPU the loop was pinned to, at which SCHED_FIFO
    priority and with which spin, so a bench engineer tuning rt.cpu sees its effect (it said
    only 'sched_fifo, affinity, ...'); a refused setting is still named as refused."""
    cpu = min(os.sched_getaffinity(0))
    start_peer(netns, tmp_path / "frames.jsonl")
    done = netns.run([*EPS_RT, "--controller", pi_path, "--reference", "step",
                      *bus_args(netns), "--duration", "0.3", "--progress", "0",
                      "--cpu", str(cpu), "--priority", "7", "--spin-us", "300"],
                     capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    (line,) = [x for x in done.stderr.splitlines() if x.startswith("real-time: ")]
    if "sched_fifo refused" not in line:
        assert "sched_fifo (priority 7)" in line, line
    if "affinity refused" not in line:
        assert f"affinity (CPU {cpu})" in line, line
    assert "; spin 300 us" in line, line


def test_the_summary_of_a_sync_run_says_how_it_ticked(netns, tmp_path: Path,
                                                     pi_path: str) -> None:
    """--sync's closing summary counts the cycles the clock ran (no sensor frame in time)
    and says how far the deadline grid moved onto the ECU's phase; it said nothing of
    either, so a bench engineer could not tell a --sync run that ticked on the clock
    throughout from one that followed the ECU. The peer sends every 1 ms, so most cycles
    run on its frames (a slot whose frame rounds to the next one runs no cycle: fewer
    than 500 cycles on a loaded machine), and the first frame moves the grid by at most the
    two periods the loop waits before its first deadline (early) or half a period (late),
    plus the slews (1 us per cycle at most). A run without --sync has no such line."""
    start_peer(netns, tmp_path / "frames.jsonl")
    args = [*EPS_RT, "--controller", pi_path, "--reference", "step", *bus_args(netns),
            "--duration", "0.5", "--progress", "0", "--no-rt"]
    done = netns.run([*args, "--sync"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    (line,) = [x for x in done.stderr.splitlines() if x.startswith("sync: ")]
    match = re.fullmatch(r"sync: (\d+) of (\d+) cycles on the clock \(no EPS_TorqueSensor in "
                         r"time\), deadline grid moved ([+-]\d+\.\d) us onto the ECU's phase",
                         line)
    assert match, line
    fallbacks, cycles, moved_us = int(match[1]), int(match[2]), float(match[3])
    # 500 slots of the duration, then the stop ramp's (at most safety.ramp_time_s = 0.1 s:
    # 100 more) and the cycle that ends it
    assert 100 <= cycles <= 602 and fallbacks < cycles // 2, line
    assert -2000.0 - cycles <= moved_us <= 500.0 + cycles, line
    plain = netns.run(args, capture_output=True, text=True, timeout=60)
    assert plain.returncode == 0, plain.stderr
    assert not [x for x in plain.stderr.splitlines() if x.startswith("sync")], plain.stderr
