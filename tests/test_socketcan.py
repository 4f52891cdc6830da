"""Tests on a real SocketCAN vcan0: inside the VM of deploy/vm/, or on a bench PC.

The service (``eps-rt run``) and the simulator (``eps-sim run --lockstep --model linear``:
it answers every command, so the emulated guest's slowness shows as fewer cycles, not as stale
samples; the exactly discretised linear plant needs no numba, whose import and kernels would
take minutes in the emulated guest) run as separate processes on vcan0, with candump from
can-utils capturing the traffic. The capture is decoded with the DBC and checked; cansend
injects bad frames; vcan0 is taken down while the service runs. Skipped where there is no
vcan0 (the host of the VM).
"""

from __future__ import annotations

import itertools
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import can
import pytest

from eps_rt.codec import Packer, load_dbc
from eps_rt.crc import e2e_crc

pytestmark = pytest.mark.socketcan

CHANNEL = "vcan0"
TORQUE_LIMIT_NM = 4.0
STARTUP_S = 300.0
"""How long a process may take to start (Python imports over 9p in an emulated guest)."""
CANDUMP_LINE = re.compile(r"^\((\d+\.\d+)\)\s+(\S+)\s+([0-9A-Fa-f]+)#([0-9A-Fa-f]*)\s*$")


def _have_vcan0() -> bool:
    return Path(f"/sys/class/net/{CHANNEL}").exists()


@pytest.fixture(autouse=True)
def _need_vcan0() -> None:
    if not _have_vcan0():
        pytest.skip(f"no {CHANNEL} here (run deploy/vm/run_socketcan_tests.py)")
    if shutil.which("candump") is None or shutil.which("cansend") is None:
        pytest.skip("can-utils not installed (apt-get install can-utils)")


@dataclass
class Frame:
    t_s: float
    frame_id: int
    data: bytes


def read_candump(path: Path) -> list[Frame]:
    """Frames of a ``candump -L`` log."""
    frames = []
    for line in path.read_text().splitlines():
        match = CANDUMP_LINE.match(line)
        if match:
            frames.append(Frame(float(match.group(1)), int(match.group(3), 16),
                                bytes.fromhex(match.group(4))))
    return frames


def test_python_can_frames_reach_candump(tmp_path: Path) -> None:
    log = tmp_path / "dump.log"
    with open(log, "w") as out:
        dump = subprocess.Popen(["candump", "-L", CHANNEL], stdout=out)
    try:
        with can.Bus(interface="socketcan", channel=CHANNEL) as tx, \
                can.Bus(interface="socketcan", channel=CHANNEL) as rx:
            time.sleep(0.5)
            sent = [can.Message(arbitration_id=0x123, data=bytes([i, 0xAA, 0x55]),
                                is_extended_id=False) for i in range(5)]
            for message in sent:
                tx.send(message)
            got = [rx.recv(timeout=2.0) for _ in sent]
            time.sleep(0.5)
    finally:
        dump.terminate()
        dump.wait(timeout=5)
    assert [m.data for m in got if m is not None] == [m.data for m in sent]
    assert [f.data for f in read_candump(log) if f.frame_id == 0x123] == [m.data for m in sent]


@pytest.mark.parametrize("own", [False, True])
def test_echoes_own_frames_tells_what_vcan0_hands_back(own: bool) -> None:
    """SocketCAN returns a node's own frames only with receive_own_messages=True; the service
    must know which, or it takes its own commands for another node's frames."""
    from eps_rt.echo import echoes_own_frames

    with can.Bus(interface="socketcan", channel=CHANNEL, receive_own_messages=own) as bus:
        while bus.recv(timeout=0.05) is not None:          # other tests' leftovers
            pass
        bus.send(can.Message(arbitration_id=0x7E1, data=b"echo", is_extended_id=False))
        back = bus.recv(timeout=1.0)
        echoed = back is not None and back.arbitration_id == 0x7E1 and back.data == b"echo"
        assert echoed is own
        assert echoes_own_frames(bus) is own


def _wait_for_line(proc: subprocess.Popen, needle: str, timeout_s: float,
                   seen: list[str]) -> None:
    """Read ``proc``'s stderr until a line contains ``needle``, never blocking past the
    timeout (the emulated guest can be very slow to start Python). Reads the raw pipe with
    os.read and splits lines here: a buffered readline() after select() can leave lines in
    Python's buffer that select() no longer reports."""
    import selectors

    assert proc.stderr is not None
    fd = proc.stderr.fileno()
    pending = _PENDING.setdefault(fd, [b""])
    end = time.monotonic() + timeout_s
    with selectors.DefaultSelector() as selector:
        selector.register(fd, selectors.EVENT_READ)
        while True:
            while b"\n" in pending[0]:
                raw, pending[0] = pending[0].split(b"\n", 1)
                line = raw.decode("utf-8", "replace") + "\n"
                seen.append(line)
                print(f"[{proc.args[2]}] {line.rstrip()}", file=sys.stderr, flush=True)
                if needle in line:
                    return
            remaining = end - time.monotonic()
            if remaining <= 0:
                break
            if not selector.select(timeout=min(1.0, remaining)):
                if proc.poll() is not None:
                    break
                continue
            chunk = os.read(fd, 65536)
            if not chunk:
                break
            pending[0] += chunk
    raise AssertionError(f"no {needle!r} within {timeout_s} s: {''.join(seen)[-2000:]}")


_PENDING: dict[int, list[bytes]] = {}
"""Bytes read from a process's stderr after its last complete line, per file descriptor."""


def _rest(proc: subprocess.Popen, timeout_s: float) -> str:
    """Everything ``proc`` still writes to stderr until it exits (after the lines read)."""
    proc.wait(timeout=timeout_s)
    assert proc.stderr is not None
    fd = proc.stderr.fileno()
    data = _PENDING.pop(fd, [b""])[0]
    while chunk := os.read(fd, 65536):
        data += chunk
    return data.decode("utf-8", "replace")


def _wait_for_sim_commands(proc: subprocess.Popen, count: int, timeout_s: float,
                           seen: list[str]) -> None:
    """Wait until the simulator's progress line reports at least ``count`` commands received.

    Counted in commands, not simulation time: while the service starts (its imports take
    tens of seconds in the emulated guest) the lockstep simulator advances a period per
    lockstep timeout without a command, so its clock says nothing about the closed loop.
    """
    end = time.monotonic() + timeout_s
    pattern = re.compile(r"commands (\d+)")
    while time.monotonic() < end:
        _wait_for_line(proc, "commands ", end - time.monotonic(), seen)
        match = pattern.search(seen[-1])
        if match and int(match.group(1)) >= count:
            return
    raise AssertionError(f"{count} commands not reached within {timeout_s} s")


def _service_settings() -> list[str]:
    """In the emulated guest a 1 kHz loop gets tens of cycles per second: the safety layer's
    sample timeouts and its error-counting window (in ticks of the wall clock, so a window of
    100 ticks holds only a couple of the guest's cycles) are stretched there, so that the
    tests check frames, codec and reactions rather than the guest's speed. On a bench PC the
    defaults apply."""
    sync = ["--sync"]        # tick on the ECU's torque frame: service and lockstep ECU pace
    if not os.environ.get("EPS_RT_IN_VM"):           # each other over the bus
        return sync
    return [*sync, "--set", "service.sync_timeout_us=1000000",
            "--set", "safety.stale_ticks=100000", "--set", "safety.timeout_ticks=200000",
            "--set", "safety.window_ticks=100000"]


def _bad_frames() -> list[str]:
    """cansend specs: a torque frame with a wrong CRC, one of 2 bytes, one of an unknown ID."""
    good = Packer().pack("EPS_TorqueSensor", {"TorsionBarTorque": 0.5, "TorqueSensorStatus": 0})
    data = bytearray(good.data)
    data[0] ^= 0x5A
    return [f"0A0#{bytes(data).hex().upper()}", "0A0#0102", "123#DEADBEEF"]


@dataclass
class Session:
    dump: list[Frame]
    injected_at: float
    down_at: float
    service_out: str
    sim_out: str
    service_summary: dict


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Session]:
    """Simulator, service and candump on vcan0; bad frames once the step response has
    settled; vcan0 down a second later, up again once the service reports SAFE_STOP.

    The service runs without an MCAP log: its logger process takes longer to start in the
    emulated guest than the service waits for it; its console summary has the counters.
    """
    if not _have_vcan0():
        pytest.skip(f"no {CHANNEL} here")
    tmp = tmp_path_factory.mktemp("socketcan")
    dump_path = tmp / "candump.log"
    summary_path = tmp / "service.json"
    bus = ["-i", "socketcan", "-c", CHANNEL]
    procs: list[subprocess.Popen] = []
    seen_sim: list[str] = []
    seen_svc: list[str] = []
    try:
        with open(dump_path, "w") as out:
            procs.append(subprocess.Popen(["candump", "-L", CHANNEL], stdout=out))
        sim = subprocess.Popen([sys.executable, "-m", "bench_sim.cli", "run", *bus,
                                "--lockstep", "--lockstep-timeout-ms", "200",
                                "--model", "linear"],
                               stderr=subprocess.PIPE, text=True)
        procs.append(sim)
        _wait_for_line(sim, "lockstep at", STARTUP_S, seen_sim)
        service = subprocess.Popen([sys.executable, "-m", "eps_rt.cli", "run", *bus,
                                    "--reference", "step", "--no-rt",
                                    "--torque-limit", str(TORQUE_LIMIT_NM), "--progress", "0",
                                    "--summary-json", str(summary_path),
                                    *_service_settings()],
                                   stderr=subprocess.PIPE, text=True)
        procs.append(service)
        _wait_for_line(service, "INIT -> ACTIVE", STARTUP_S, seen_svc)
        # the step (0.1 s after ACTIVE) has settled and the 200 samples the test looks at
        # come after it: 450 closed-loop periods
        _wait_for_sim_commands(sim, 450, STARTUP_S, seen_sim)
        injected_at = time.time()
        for spec in _bad_frames():
            subprocess.run(["cansend", CHANNEL, spec], check=True, timeout=60)
            time.sleep(0.05)
        time.sleep(1.0)
        down_at = time.time()
        subprocess.run(["ip", "link", "set", CHANNEL, "down"], check=True, timeout=30)
        _wait_for_line(service, "SAFE_STOP", STARTUP_S, seen_svc)
        subprocess.run(["ip", "link", "set", CHANNEL, "up"], check=True, timeout=30)
        service.send_signal(signal.SIGTERM)
        service_err = _rest(service, STARTUP_S)
        sim.send_signal(signal.SIGTERM)
        sim_err = _rest(sim, STARTUP_S)
        procs[0].send_signal(signal.SIGTERM)        # candump flushes its file as it exits
        procs[0].wait(timeout=30)
        yield Session(read_candump(dump_path), injected_at, down_at,
                      "".join(seen_svc) + service_err, "".join(seen_sim) + sim_err,
                      json.loads(summary_path.read_text()))
    finally:
        subprocess.run(["ip", "link", "set", CHANNEL, "up"], check=False, timeout=30)
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=30)


def _before(frames: list[Frame], t_s: float) -> list[Frame]:
    return [f for f in frames if f.t_s < t_s]


def test_capture_has_valid_e2e_and_advancing_counters(session: Session) -> None:
    db = load_dbc()
    by_id = {m.frame_id: m for m in db.messages}
    frames = _before(session.dump, session.down_at)
    injected = {bytes.fromhex(spec.split("#")[1]) for spec in _bad_frames()}
    assert set(by_id) >= {f.frame_id for f in frames if f.frame_id != 0x123}
    seen = {by_id[f.frame_id].name for f in frames if f.frame_id in by_id}
    # the control loop's four, and the simulator's own 100 Hz messages
    assert seen >= {"EPS_TorqueSensor", "EPS_RotorVelocity", "EPS_MotorTorqueCmd",
                    "EPS_ControllerStatus", "EPS_RackForce", "EPS_SteeringAngle",
                    "EPS_VehicleSpeed"}, seen
    for name in sorted(seen):
        message = db.get_message_by_name(name)
        crc_byte = message.get_signal_by_name("CRC").start // 8
        stream = [f for f in frames if f.frame_id == message.frame_id
                  and f.data not in injected]
        # 1 kHz frames come by the hundred even in the guest; 100 Hz ones by the ten
        assert len(stream) > (50 if message.cycle_time == 1 else 5), name
        for f in stream:
            assert len(f.data) == message.length
            assert f.data[crc_byte] == e2e_crc(f.frame_id, f.data, crc_byte), \
                (name, f.data.hex())
        counters = [int(message.decode(f.data, decode_choices=False)["AliveCounter"])
                    for f in stream]
        steps = {(b - a) % 16 for a, b in itertools.pairwise(counters)}
        assert steps == {1}, (name, steps)


def test_commands_stay_within_the_torque_limit_and_the_loop_closes(session: Session) -> None:
    db = load_dbc()
    cmd = db.get_message_by_name("EPS_MotorTorqueCmd")
    sensor = db.get_message_by_name("EPS_TorqueSensor")
    resolution_nm = cmd.get_signal_by_name("MotorTorqueRequest").scale
    # every command candump captured, not only those before the injection: settled, and
    # under the bad frames (DEGRADED)
    commands = [cmd.decode(f.data, decode_choices=False) for f in session.dump
                if f.frame_id == cmd.frame_id]
    assert max(abs(c["MotorTorqueRequest"]) for c in commands) <= TORQUE_LIMIT_NM
    assert any(c["ControlActive"] == 1 for c in commands)
    # the rate limit between commands of consecutive ticks (counter + 1; frames lost while
    # vcan0 was down leave a gap): the default 1000 Nm/s at the 1 kHz default rate
    max_step_nm = 1000.0 * 0.001 + resolution_nm
    pairs = [(a, b) for a, b in itertools.pairwise(commands)
             if (b["AliveCounter"] - a["AliveCounter"]) % 16 == 1]
    assert len(pairs) > 100
    for a, b in pairs:
        if b is commands[-1] and b["ControlActive"] == 0 and b["MotorTorqueRequest"] == 0.0:
            continue            # SIGTERM's zero with ControlActive = 0 (issue 4), if captured
        assert abs(b["MotorTorqueRequest"] - a["MotorTorqueRequest"]) <= max_step_nm, (a, b)
    frames = _before(session.dump, session.injected_at)
    torque = [sensor.decode(f.data, decode_choices=False)["TorsionBarTorque"] for f in frames
              if f.frame_id == sensor.frame_id]
    # the reference is the 1 Nm step (--reference step); the last 200 samples before the
    # injection track it
    tail = torque[-200:]
    assert abs(sum(tail) / len(tail) - 1.0) < 0.1


def test_injected_bad_frames_are_rejected_and_counted_without_stopping(session) -> None:
    # the bad frames were on the bus (candump saw them) ...
    injected = [bytes.fromhex(spec.split("#")[1]) for spec in _bad_frames()]
    on_bus = [f.data for f in session.dump if f.t_s >= session.injected_at - 1.0]
    assert all(data in on_bus for data in injected)
    # ... the service's codec rejected the bad CRC and the short frame (its summary) ...
    match = re.search(r"rx EPS_TorqueSensor: (\d+) valid, (\d+) rejected", session.service_out)
    assert match is not None, session.service_out
    assert int(match.group(2)) >= 2
    # ... each as its kind: the CRC and the length on EPS_TorqueSensor, the ID on the bus
    rx = session.service_summary["rx"]["EPS_TorqueSensor"]
    assert rx["crc_errors"] >= 1 and rx["dlc_errors"] >= 1, rx
    assert session.service_summary["unknown_ids"].get(str(0x123), 0) == 1, \
        session.service_summary["unknown_ids"]
    # ... and did not stop for them: its only stop is the interface going down
    lines = session.service_out.splitlines()
    stops = [line for line in lines if "-> SAFE_STOP" in line]
    assert len(stops) == 1 and "BUS_ERROR" in stops[0], stops
    # a reject is a soft anomaly: DEGRADED, and back to ACTIVE once the frames are clean
    states = [line.split("state: ")[1] for line in lines if "state: " in line]
    first_e2e = states.index("ACTIVE -> DEGRADED (E2E_ERRORS)")
    assert states[first_e2e + 1] == "DEGRADED -> ACTIVE"


def test_interface_down_brings_the_service_to_safe_stop(session: Session) -> None:
    assert "SAFE_STOP" in session.service_out
    assert "BUS_ERROR" in session.service_out
    assert "final state SAFE_STOP" in session.service_out
    assert "Traceback" not in session.service_out
    assert "Traceback" not in session.sim_out
    # the simulator rode the interface out and stopped on SIGTERM
    assert "stopped after" in session.sim_out


def test_bench_closes_the_loop_on_vcan0(tmp_path: Path) -> None:
    """`eps-rt bench -i socketcan -c vcan0`: the bench a bench-PC user runs before a session,
    on the stack the service will use. The guest's timing means nothing (emulated); what is
    checked is that the closed loop runs over vcan0 and every deadline is accounted for, with
    the bench PC's own run config (--config) in the service."""
    duration_s, rate_hz = 20.0, 1000.0
    config = tmp_path / "bench-pc.toml"
    config.write_text("[rt]\nspin_us = 300\n")
    run = subprocess.run(
        [sys.executable, "-m", "eps_rt.cli", "bench", "-i", "socketcan", "-c", CHANNEL,
         "--phases", "service_nolog", "--peer", "scripted", "--duration", str(duration_s),
         "--config", str(config), "--plot", "", "--json"],
        capture_output=True, text=True, timeout=STARTUP_S + 4 * duration_s)
    assert run.returncode == 0, run.stderr[-2000:]
    results = json.loads(run.stdout)
    assert results["bus"] == f"socketcan {CHANNEL}"
    (row,) = [r for r in results["rows"] if r["phase"] == "service_nolog"]
    # every deadline of the run is either a cycle or a counted miss, however slow the guest
    assert row["cycles"] + row["missed"] >= 0.99 * duration_s * rate_hz
    notes = " ".join(row["notes"])
    assert f"bus: socketcan {CHANNEL}" in notes
    assert "spin 300 us" in notes, notes       # the file's setting ran, not the default
    valid = int(re.search(r"sensor frames valid (\d+)", notes).group(1))
    assert valid > 0, notes          # the scripted ECU's torque frames reached the service
