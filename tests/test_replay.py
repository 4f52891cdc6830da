"""Replay: bit-exact re-execution, a changed artifact found at its cycle, open-loop comparison,
frames back on a virtual bus with their original timing, counters re-stamped only when asked."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import uuid
from pathlib import Path

import can
import numpy as np
import pytest
from can.interfaces.virtual import VirtualBus

from eps_rt.artifact import parse_artifact
from eps_rt.codec import Packer, Parser
from eps_rt.config import load_config
from eps_rt.logread import read_log
from eps_rt.mcaplog import LogWriter, build_metadata, message_to_record
from eps_rt.playback import IdFilter, load_frames, parse_id_filter, play
from eps_rt.replay import reexecute, write_comparison
from eps_rt.synthlog import pi_artifact_bytes, write_lockstep_log

STEP_CYCLE = 300
"""Cycle of the reference step: before it every input is 0, so any controller commands 0."""


def _reference(t_s: float) -> float:
    return 1.0 if t_s >= STEP_CYCLE * 1e-3 - 1e-12 else 0.0


@pytest.fixture(scope="module")
def lockstep_log(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    path = tmp_path_factory.mktemp("replay") / "lockstep.mcap"
    run = write_lockstep_log(path, pi_artifact_bytes(), _reference, 2000,
                             events=[(0.2, "manoeuvre_start", "step_1nm"),
                                     (0.8, "manoeuvre_end", "step_1nm")], chunk_size=64_000)
    return path, run


@pytest.fixture(scope="module")
def service_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A log of the real service in lockstep with a scripted ECU on a virtual bus: 600
    cycles tracking a step, then the ECU falls silent (DEGRADED, SAFE_STOP, stop ramp)."""
    return _service_session(tmp_path_factory.mktemp("service"), silent_from=600)


@pytest.fixture(scope="module")
def stopped_service_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The same session, stopped at cycle 450 the way SIGINT does (Service.request_stop)."""
    return _service_session(tmp_path_factory.mktemp("stopped"), stop_at=450)


def _service_session(tmp: Path, *, silent_from: int = 10**9, stop_at: int = 10**9,
                     missed_before: dict[int, int] | None = None,
                     writer_stopped: tuple[int, int] | None = None,
                     ring_cycles: int = 8192, reference: str = "step") -> Path:
    """``missed_before[k] = m``: the loop wakes m deadlines late before grid index k, as the
    real loop does on an overrun (it skips them: the cycle numbers jump, nothing is lost).
    ``writer_stopped = (a, b)``: the writer process is stopped (SIGSTOP) from loop pass a to
    b, so the ring of ``ring_cycles`` fills and the loop drops records (each pass is one
    cycle)."""
    from eps_rt.peer import ScriptedEcu
    from eps_rt.service import Service, open_log

    artifact_path = tmp / "pi_service.json"
    artifact_path.write_bytes(pi_artifact_bytes("pi_service", kp=0.6, ki_per_s=20.0, kd_w=0.0))
    from eps_rt.artifact import load_artifact

    artifact = load_artifact(artifact_path)
    cfg = load_config({"service.reference": reference, "limits.torque_limit_nm": 4.0,
                       "limits.rate_limit_nm_per_s": 1000.0, "log.ring_cycles": ring_cycles},
                      env={})
    path = tmp / "service.mcap"
    log = open_log(cfg, artifact, str(path))
    channel = f"svc-replay-{uuid.uuid4().hex}"
    missed_before = missed_before or {}
    index = 0
    with can.Bus(interface="virtual", channel=channel) as bus, \
            can.Bus(interface="virtual", channel=channel) as peer_bus:
        ecu = ScriptedEcu(peer_bus)
        service = Service(cfg, bus, artifact, log=log)
        for k in range(900):
            if writer_stopped and k == writer_stopped[0]:
                _wait_for_writer(log)        # the ring is empty when the writer stops
                log.process.send_signal(signal.SIGSTOP)
            if writer_stopped and k == writer_stopped[1]:
                log.process.send_signal(signal.SIGCONT)
                _wait_for_writer(log)        # and again before the loop goes on
            ecu.silent = k >= silent_from
            if k == stop_at:
                service.request_stop()
            missed = missed_before.get(k, 0)
            index += missed
            ecu.send()
            service.cycle(index * 1_000_000, index, index * 1_000_000, missed)
            index += 1
            ecu.receive()
            ecu.advance()
    assert log.close() == 0
    return path


def _wait_for_writer(log, timeout_s: float = 20.0) -> None:
    """Until the writer process has taken every record out of the rings."""
    import time

    deadline = time.monotonic() + timeout_s
    while any(r.written < r.pushed for r in log.rings.values()):
        assert time.monotonic() < deadline, "the log writer did not drain its rings"
        time.sleep(0.005)


def test_service_log_is_reproduced_bit_for_bit(service_log: Path) -> None:
    log = read_log(service_log)
    result = reexecute(log)
    assert result.cycles == 900
    assert result.exact, result.describe()
    states = log.table("/eps/cycle")["state"].tolist()
    assert states[1] == "ACTIVE" and states[-1] == "SAFE_STOP"     # both paths were replayed
    assert np.max(np.abs(result.command_nm)) > 0.1 and result.command_nm[-1] == 0.0


def test_service_log_with_a_shutdown_is_reproduced(stopped_service_log: Path) -> None:
    log = read_log(stopped_service_log)
    result = reexecute(log)
    assert result.exact, result.describe()
    states = log.table("/eps/cycle")["state"].tolist()
    assert states[449] == "ACTIVE" and states[450] == "SAFE_STOP"
    assert "shutdown requested before cycle 450" in result.describe()


def test_changed_artifact_on_a_service_log_is_found_at_the_reference_step(
        service_log: Path) -> None:
    log = read_log(service_log)
    cycles = log.table("/eps/cycle")
    delta = 1e-2          # 10 mNm at the 1 Nm step: ten steps of the command's 1 mNm grid
    changed = parse_artifact(pi_artifact_bytes("pi_service", kp=0.6 + delta, ki_per_s=20.0,
                                               kd_w=0.0))
    result = reexecute(log, changed)
    # Until the reference steps every input the controller sees is 0 (no command was sent,
    # so the ECU's torque and velocity are 0) and both controllers command 0. At the step
    # the proportional term is kp * (r - y) (0.6 Nm, below the 1 Nm per cycle rate limit).
    ref = np.nan_to_num(cycles["torque_ref_nm"])
    step = int(np.flatnonzero(ref != 0.0)[0])
    assert 0 < step < 600
    m = result.command_mismatch
    assert m is not None and m.index == step
    error = ref[step] - cycles["torque_nm"][step]
    assert m.replayed - m.logged == pytest.approx(delta * error, abs=0.5e-3)


def test_service_frames_come_back_on_the_bus_as_the_ecu_sent_them(service_log: Path) -> None:
    frames = load_frames(service_log, "rx")
    assert len(frames) == 1200
    received, result = _play_and_receive(frames, speed=0.0)
    assert result.sent == 1200
    parser = Parser()
    decoded = [parser.feed(m, 0) for m in received]
    # the ECU's frames were all valid when they were sent: so must the replayed ones be
    assert all(d is not None for d in decoded), parser.health


def test_logged_session_is_reproduced_bit_for_bit(lockstep_log: tuple[Path, dict]) -> None:
    path, run = lockstep_log
    result = reexecute(read_log(path))
    assert result.cycles == 2000
    assert result.exact, result.describe()
    assert result.describe().startswith("reproduced exactly: 2000 cycles of toy_pi")
    # the commands are not trivially zero: the loop did respond to the step
    assert np.ptp(result.command_nm) > 0.5
    logged = np.array(run["commands"])
    assert np.array_equal(result.command_nm.view(np.int64), logged.view(np.int64))
    assert result.state[:2] == ["INIT", "ACTIVE"]


def test_changed_artifact_is_detected_at_the_step_cycle(lockstep_log: tuple[Path, dict]
                                                        ) -> None:
    path, run = lockstep_log
    delta = 5e-3          # 5 mNm at the 1 Nm step: five steps of the command's 1 mNm grid
    changed = parse_artifact(pi_artifact_bytes(kp=0.6 + delta))
    result = reexecute(read_log(path), changed)
    assert not result.exact
    m = result.command_mismatch
    assert m is not None
    # every input is exactly 0 before the step, so the first difference is at the step,
    # where the reference term of the command is kp * (1 Nm - 0 Nm)
    assert m.cycle == STEP_CYCLE
    assert m.logged == run["commands"][STEP_CYCLE]
    assert m.replayed - m.logged == pytest.approx(delta * 1.0, abs=0.5e-3)
    assert f"first differs at cycle {STEP_CYCLE}" in result.describe()


def test_a_change_below_the_bus_grid_shows_in_the_controller_output(
        lockstep_log: tuple[Path, dict]) -> None:
    """kp + 1e-9 moves the command by 1e-9 Nm, far below the 1 mNm the bus carries: the
    commands are the same, the controller's own output is not, and replay says where."""
    path, _ = lockstep_log
    delta = 1e-9
    result = reexecute(read_log(path), parse_artifact(pi_artifact_bytes(kp=0.6 + delta)))
    assert not result.exact
    m = result.controller_mismatch
    assert m is not None and m.cycle == STEP_CYCLE
    assert m.replayed - m.logged == pytest.approx(delta * 1.0, rel=1e-6)
    assert "controller_torque_nm" in result.describe()


def test_truncated_log_replays_exactly_as_far_as_it_goes(lockstep_log: tuple[Path, dict],
                                                         tmp_path: Path) -> None:
    path, run = lockstep_log
    data = path.read_bytes()
    cut = tmp_path / "killed.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    log = read_log(cut)
    result = reexecute(log)
    n = len(log.table("/eps/cycle"))
    assert 0 < n < 2000 and result.cycles == n
    assert result.exact
    assert np.array_equal(result.command_nm, run["commands"][:n])
    out = subprocess.run([sys.executable, "-m", "eps_rt.cli", "replay", str(cut)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0
    assert "warning: truncated (no footer): recovered" in out.stderr
    assert f"reproduced exactly: {n} cycles" in out.stdout


def test_replay_command_exit_codes(lockstep_log: tuple[Path, dict], tmp_path: Path) -> None:
    path, _ = lockstep_log
    out = subprocess.run([sys.executable, "-m", "eps_rt.cli", "replay", str(path)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "reproduced exactly" in out.stdout
    other = tmp_path / "other_pi.json"
    other.write_bytes(pi_artifact_bytes("other_pi", kp=0.3, ki_per_s=10.0))
    out = subprocess.run([sys.executable, "-m", "eps_rt.cli", "replay", str(path),
                          "--controller", str(other), "--out", str(tmp_path / "cmp")],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    text = (tmp_path / "cmp" / "comparison.md").read_text()
    assert "Open-loop comparison" in text and "other_pi" in text
    assert (tmp_path / "cmp" / "commands.png").read_bytes()[:4] == b"\x89PNG"


def test_bus_that_cannot_open_is_a_one_line_error(service_log: Path) -> None:
    out = subprocess.run([sys.executable, "-m", "eps_rt.cli", "replay", str(service_log),
                          "--to-bus",
                          "--frames", "both", "-i", "serial", "-c", "/nonexistent/ttyEPS"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 1 and "Traceback" not in out.stderr
    last = out.stderr.strip().splitlines()[-1]
    assert last.startswith("error: cannot open the CAN bus (interface serial, channel "
                           "/nonexistent/ttyEPS): ")


def test_open_loop_comparison_table(lockstep_log: tuple[Path, dict], tmp_path: Path) -> None:
    path, run = lockstep_log
    log = read_log(path)
    kp, ki = 0.3, 10.0
    result = reexecute(log, parse_artifact(pi_artifact_bytes("other_pi", kp=kp, ki_per_s=ki)))
    write_comparison(log, result, tmp_path)
    rows = {r["span"]: r for r in json.loads((tmp_path / "comparison.json").read_text())}
    assert set(rows) == {"whole log", "step_1nm"}
    # At the step cycle the integrator of both is still 0 and the plant has not moved, so
    # each command is kp * 1 Nm: the other one's is 0.3 Nm where the logged one is 0.6 Nm.
    assert result.command_nm[STEP_CYCLE] == pytest.approx(kp)
    assert run["commands"][STEP_CYCLE] == pytest.approx(0.6)
    d = result.command_nm - np.array(run["commands"])
    assert rows["whole log"]["max_abs_diff_nm"] == pytest.approx(np.max(np.abs(d)))
    assert rows["whole log"]["cycles"] == 2000
    assert rows["step_1nm"]["cycles"] == 601


def _frames_log(path: Path, frames: list[can.Message]) -> None:
    with LogWriter(path) as log:
        log.add_metadata("eps_rt", build_metadata({}, controller_name="", controller_sha256=""))
        for msg in frames:
            log.write("/can/rx", round(msg.timestamp * 1e9), message_to_record(msg))


def _irregular_frames(n: int = 60) -> list[can.Message]:
    rng = np.random.default_rng(7)
    t = 1000.0 + np.cumsum(rng.uniform(0.0005, 0.012, n))
    ids = [0xA0, 0xA1, 0x123]
    return [can.Message(timestamp=float(ts), arbitration_id=ids[k % 3], is_extended_id=False,
                        data=bytes([k % 256, 2, 3, 4])) for k, ts in enumerate(t)]


def _play_and_receive(frames: list[can.Message], **kwargs) -> tuple[list[can.Message], object]:
    """Play on a fresh virtual channel; what a second bus on it received (its queue keeps
    every frame with the instant it was sent, so no receiving thread competes for the GIL)."""
    channel = f"replay-{uuid.uuid4().hex}"
    received: list[can.Message] = []
    with can.Bus(interface="virtual", channel=channel) as rx, \
            can.Bus(interface="virtual", channel=channel) as tx:
        result = play(tx, frames, **kwargs)
        while (msg := rx.recv(0)) is not None:
            received.append(msg)
    return received, result


class _FakeClock:
    """Monotonic clock [s] that advances ``step_s`` per read (the real sleeps of play() do
    not move it), so the schedule is judged without any wall-clock timing."""

    def __init__(self, step_s: float = 1e-5) -> None:
        self.now_s = 50.0
        self.step_s = step_s

    def __call__(self) -> float:
        self.now_s += self.step_s
        return self.now_s


class _StampingBus(VirtualBus):
    """A real virtual bus that notes the fake clock's time of each send."""

    def __init__(self, clock: _FakeClock, **kwargs) -> None:
        super().__init__(**kwargs)
        self.clock = clock
        self.sent_at_s: list[float] = []

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent_at_s.append(self.clock.now_s)
        super().send(msg, timeout)


@pytest.mark.parametrize("speed", [1.0, 2.0])
def test_to_bus_keeps_the_original_schedule(tmp_path: Path, speed: float) -> None:
    """Each frame leaves at its logged offset divided by the speed, to one clock read, in
    order and unchanged (before: wall-clock errors of 1 ms were asserted, skipped when the
    hypervisor stole time; the real-time figure is a benchmark's, not a test's)."""
    frames = _irregular_frames()
    path = tmp_path / "frames.mcap"
    _frames_log(path, frames)
    loaded = load_frames(path, "rx")
    assert [m.timestamp for m in loaded] == [m.timestamp for m in frames]
    original = (np.array([m.timestamp for m in frames]) - frames[0].timestamp) / speed
    clock = _FakeClock()
    channel = f"replay-{uuid.uuid4().hex}"
    with can.Bus(interface="virtual", channel=channel) as rx, \
            _StampingBus(clock, channel=channel) as tx:
        result = play(tx, loaded, speed=speed, realtime=True, clock=clock)
        received = []
        while (msg := rx.recv(0)) is not None:
            received.append(msg)
    assert [bytes(m.data) for m in received] == [bytes(m.data) for m in frames]
    assert [m.arbitration_id for m in received] == [m.arbitration_id for m in frames]
    assert result.sent == len(frames) and result.stalls == 0
    sent = np.array(tx.sent_at_s) - tx.sent_at_s[0]
    assert np.max(np.abs(sent - original)) <= 2 * clock.step_s
    assert np.all(result.send_error_s >= 0.0) and np.all(result.send_error_s <= clock.step_s)


def test_id_filter_and_restamping(tmp_path: Path) -> None:
    packer = Packer()
    stale = packer.pack("EPS_TorqueSensor", {"TorsionBarTorque": 0.5, "TorqueSensorStatus": 0},
                        counter=3)
    frames = []
    for k in range(20):   # the same counter and CRC twenty times: a replay of one frame
        msg = can.Message(timestamp=k * 1e-3, arbitration_id=stale.arbitration_id,
                          is_extended_id=False, data=stale.data)
        frames.append(msg)
        frames.append(can.Message(timestamp=k * 1e-3 + 2e-4, arbitration_id=0x7FF,
                                  is_extended_id=False, data=b"\x01"))
    as_logged, res = _play_and_receive(frames, speed=0.0, filters=[parse_id_filter("0a0")])
    assert res.filtered_out == 20 and res.sent == 20
    assert all(bytes(m.data) == bytes(stale.data) for m in as_logged)
    parser = Parser()
    for m in as_logged:
        parser.feed(m, 0)
    assert parser.health["EPS_TorqueSensor"].counter_repeats == 19
    restamped, res = _play_and_receive(frames, speed=0.0, filters=[IdFilter(0xA0, 0x7FF)],
                                       restamp=True)
    assert res.restamped == 20
    parser = Parser()
    decoded = [parser.feed(m, 0) for m in restamped]
    assert all(d is not None for d in decoded)
    assert [d.counter for d in decoded] == [k % 16 for k in range(20)]
    assert all(d.values["TorsionBarTorque"] == pytest.approx(0.5, abs=1e-3) for d in decoded)


def test_rx_tx_or_both_merged_by_timestamp(tmp_path: Path) -> None:
    path = tmp_path / "both.mcap"
    with LogWriter(path) as log:
        log.add_metadata("eps_rt", build_metadata({}, controller_name="", controller_sha256=""))
        for k in range(10):
            topic = "/can/rx" if k % 3 else "/can/tx"
            msg = can.Message(timestamp=100.0 + k * 1e-3, arbitration_id=0x100 + k,
                              is_extended_id=False, data=bytes([k]))
            log.write(topic, 10**9 + k, message_to_record(msg))
    rx, tx, both = (load_frames(path, which) for which in ("rx", "tx", "both"))
    assert [m.arbitration_id for m in tx] == [0x100, 0x103, 0x106, 0x109]
    assert len(rx) == 6
    assert [m.arbitration_id for m in both] == [0x100 + k for k in range(10)]


def test_python_can_logs_play_to_the_bus(tmp_path: Path) -> None:
    frames = _irregular_frames(12)
    asc = tmp_path / "session.asc"
    with can.ASCWriter(str(asc)) as writer:
        for msg in frames:
            writer.on_message_received(msg)
    loaded = load_frames(asc)
    received, _ = _play_and_receive(loaded, speed=4.0)
    assert [(m.arbitration_id, bytes(m.data)) for m in received] == [
        (m.arbitration_id, bytes(m.data)) for m in frames]


def _rewrite_log(src: Path, dst: Path, *, cycle=None,
                 attachments: dict[str, bytes] | None = None, info=None) -> None:
    """Copy an MCAP log record for record (a forged or corrupted log): each /eps/cycle record
    through ``cycle(index, record)``, the attachments named in ``attachments`` with the
    bytes given there, and the ``eps_rt`` metadata through ``info(dict) -> dict``."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    attachments = attachments or {}
    with open(src, "rb") as handle, open(dst, "wb") as out:
        reader = make_reader(handle)
        writer = Writer(out)
        writer.start(library="eps-rt")
        summary = reader.get_summary()
        schemas = {sid: writer.register_schema(s.name, s.encoding, s.data)
                   for sid, s in summary.schemas.items()}
        channels = {cid: writer.register_channel(c.topic, c.message_encoding,
                                                 schemas[c.schema_id], c.metadata)
                    for cid, c in summary.channels.items()}
        k = 0
        for _, channel, msg in reader.iter_messages(log_time_order=False):
            data = msg.data
            if cycle is not None and channel.topic == "/eps/cycle":
                data = json.dumps(cycle(k, json.loads(data))).encode()
                k += 1
            writer.add_message(channels[channel.id], msg.log_time, data, msg.publish_time)
        for record in reader.iter_metadata():
            writer.add_metadata(record.name, info(dict(record.metadata))
                                if info is not None and record.name == "eps_rt"
                                else record.metadata)
        for record in reader.iter_attachments():
            writer.add_attachment(record.create_time, record.log_time, record.name,
                                  record.media_type, attachments.get(record.name, record.data))
        writer.finish()


def _rewrite_cycles(src: Path, dst: Path, change) -> None:
    """Copy a log, passing each /eps/cycle record through ``change(index, record)``."""
    _rewrite_log(src, dst, cycle=change)


def test_a_forged_cycle_number_is_refused_not_truncated(lockstep_log: tuple[Path, dict],
                                                        tmp_path: Path) -> None:
    """cycle = 50.5 read as 50 replayed 'exactly'; a null cycle became -2**63 (a gap)."""
    from eps_rt.errors import LogError

    path, _ = lockstep_log
    for value in (50.5, None):
        forged = tmp_path / "forged.mcap"
        _rewrite_cycles(path, forged, lambda k, r, v=value: {**r, "cycle": v} if k == 50 else r)
        with pytest.raises(LogError, match=rf"record 50 has cycle = {value or 'nan'}"):
            reexecute(read_log(forged))
    edited = tmp_path / "edited.mcap"       # an edited input: found at its cycle
    _rewrite_cycles(path, edited, lambda k, r: {**r, "torque_nm": r["torque_nm"] + 1e-3}
                    if k == 1500 else r)
    result = reexecute(read_log(edited))
    assert result.command_mismatch is not None and result.command_mismatch.cycle == 1500


def _replay_cli(path: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "eps_rt.cli", "replay", str(path)],
                          capture_output=True, text=True, timeout=120)


def test_overrun_skips_are_no_gap_and_replay_goes_on(tmp_path: Path) -> None:
    """The real loop skips the deadlines it missed, so its cycle numbers jump by 1 + missed
    without a record lost. Replay took the first such jump for dropped records and stopped
    there: 100 of 900 cycles checked, exit 0, "dropped records" (a --no-rt run here had 365
    overruns in 4.4 s, and its replay checked 50 of 2733 cycles)."""
    path = _service_session(tmp_path, missed_before={100: 2, 350: 1, 620: 5}, silent_from=700)
    log = read_log(path)
    cycles = log.table("/eps/cycle")
    numbers = cycles["cycle"].tolist()
    assert len(numbers) == 900 and numbers[-1] == 899 + 8
    assert numbers[99:101] == [99, 102] and cycles["overruns"].tolist()[-1] == 8
    result = reexecute(log)
    assert result.cycles == 900 and result.complete and result.gap_at_cycle is None
    assert result.exact, result.describe()
    assert "ACTIVE" in result.state and result.state[-1] == "SAFE_STOP"
    out = _replay_cli(path)
    assert out.returncode == 0, out.stdout + out.stderr
    assert out.stdout.startswith("reproduced exactly: 900 cycles")


def test_dropped_records_end_the_replay_there_with_exit_4(tmp_path: Path) -> None:
    """A writer stopped for 300 cycles with a 256-record ring: the loop drops 44 cycle
    records (counted), and replay stops after the last record before them, says how many
    are missing, and exits 4 (before: exit 0, "reproduced exactly")."""
    path = _service_session(tmp_path, missed_before={100: 2}, writer_stopped=(300, 600),
                            ring_cycles=256)
    log = read_log(path)
    numbers = log.table("/eps/cycle")["cycle"].tolist()
    assert len(numbers) == 900 - 44                           # 300 passes, 256 fit
    # passes 0-555 are logged, 556-599 lost; pass k runs cycle k + 2 from pass 100 on (the
    # 2 deadlines missed before it)
    first_lost = 556 + 2
    assert numbers[555] == first_lost - 1 and numbers[556] == first_lost + 44
    assert log.table("/eps/cycle")["log_drops"].tolist()[-1] == 44
    result = reexecute(log)
    assert result.exact and not result.complete
    assert result.cycles == 556 and result.gap_at_cycle == first_lost - 1
    assert result.missing_records == 44
    out = _replay_cli(path)
    assert out.returncode == 4, out.stdout + out.stderr
    assert f"INCOMPLETE: 44 records missing after cycle {first_lost - 1}" in out.stdout
    assert "the logger counted 44 dropped records in all" in out.stdout


def test_the_replay_command_compares_the_controller_output(lockstep_log: tuple[Path, dict]
                                                           ) -> None:
    """The CLI reads only REPLAY_FIELDS of /eps/cycle; controller_torque_nm was not among
    them, so the comparison below the 1 mNm bus grid never ran in `eps-rt replay`."""
    from eps_rt.replay import REPLAY_FIELDS

    path, _ = lockstep_log
    as_the_cli_reads = read_log(path, ["/eps/cycle", "/eps/event"],
                                fields={"/eps/cycle": REPLAY_FIELDS})
    result = reexecute(as_the_cli_reads, parse_artifact(pi_artifact_bytes(kp=0.6 + 1e-9)))
    assert result.command_mismatch is None           # the grid hides it from the command
    assert result.controller_mismatch is not None and not result.exact
    assert result.controller_mismatch.cycle == STEP_CYCLE


def test_an_attachment_that_is_not_the_logged_controller_is_found(
        lockstep_log: tuple[Path, dict], tmp_path: Path) -> None:
    """The metadata names the controller by sha256; an attachment with other bytes (here
    the same numbers under another design note, so every command still matches) is not the
    controller that ran, and replay must not call the log reproduced by it."""
    path, _ = lockstep_log
    doc = json.loads(pi_artifact_bytes())
    doc["design"]["method"] = "edited after the run"
    swapped = tmp_path / "swapped.mcap"
    _rewrite_log(path, swapped, attachments={"controller.json": json.dumps(doc).encode()})
    log = read_log(swapped)
    result = reexecute(log)
    assert not result.mismatches                     # same numbers: same commands
    assert not result.exact and result.artifact_mismatch is not None
    named = log.info["controller.sha256"]
    assert named[:12] in result.artifact_mismatch
    out = _replay_cli(swapped)
    assert out.returncode == 3
    assert "is not the controller the log's metadata names" in out.stdout


def test_control_active_and_faults_are_compared(service_log: Path, tmp_path: Path) -> None:
    """Replay claims every output of the core; a logged ControlActive bit or fault word that
    the core does not produce is a difference, at its cycle."""
    edited = tmp_path / "edited.mcap"
    _rewrite_cycles(service_log, edited, lambda k, r: {**r, "control_active": False}
                    if k == 200 else r)
    result = reexecute(read_log(edited))
    assert result.active_mismatch is not None and result.active_mismatch.cycle == 200
    assert result.active_mismatch.logged is False and result.active_mismatch.replayed is True
    _rewrite_cycles(service_log, edited, lambda k, r: {**r, "faults": r["faults"] | 1 << 20}
                    if k == 650 else r)
    result = reexecute(read_log(edited))
    assert result.faults_mismatch is not None and result.faults_mismatch.cycle == 650
    assert not result.exact and "faults first differs at cycle 650" in result.describe()


@pytest.mark.parametrize("name", ["overruns", "log_drops", "controller_torque_nm"])
def test_a_forged_counter_or_output_is_a_one_line_error(service_log: Path, tmp_path: Path,
                                                       name: str) -> None:
    """Fields replay reads besides the inputs must be numbers too: a string there was a
    ValueError traceback from numpy."""
    from eps_rt.errors import LogError

    forged = tmp_path / "forged.mcap"
    _rewrite_cycles(service_log, forged, lambda k, r: {**r, name: "lots"} if k == 3 else r)
    with pytest.raises(LogError, match=rf"/eps/cycle field '{name}' holds 'lots', not a number"):
        reexecute(read_log(forged))
    out = _replay_cli(forged)
    assert out.returncode == 1 and "Traceback" not in out.stderr


def test_an_open_loop_comparison_says_where_records_are_missing(tmp_path: Path) -> None:
    """--controller on a log with dropped records compared the cycles before them only and
    said nothing about it."""
    path = _service_session(tmp_path, writer_stopped=(300, 600), ring_cycles=256)
    other = tmp_path / "other_pi.json"
    other.write_bytes(pi_artifact_bytes("pi_service", kp=0.3, ki_per_s=20.0, kd_w=0.0))
    out = subprocess.run([sys.executable, "-m", "eps_rt.cli", "replay", str(path),
                          "--controller", str(other), "--out", str(tmp_path / "cmp")],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "warning: compared up to cycle 555 only: 44 cycle records missing" in out.stderr
    assert "**Incomplete.** 44 cycle records are missing after cycle 555" in (
        tmp_path / "cmp" / "comparison.md").read_text()


def test_back_to_back_playback_claims_no_schedule_error() -> None:
    """--speed 0 has no schedule; the time since the start was reported as each frame's
    "send vs schedule" error (a p50 of 1362 us for 2723 frames here)."""
    frames = [can.Message(timestamp=k * 1e-3, arbitration_id=0x10, is_extended_id=False,
                          data=bytes([k % 256])) for k in range(500)]
    received, result = _play_and_receive(frames, speed=0.0)
    assert len(received) == 500 and result.sent == 500
    assert result.send_error_s.size == 0 and "send vs schedule" not in result.describe()
    _, timed = _play_and_receive(frames[:20], speed=4.0)
    assert timed.send_error_s.size == 20 and "send vs schedule" in timed.describe()


def test_id_filters_parse_as_candump_and_match_under_their_mask() -> None:
    """``ID`` or ``ID:MASK`` in hex, 0x optional; a frame passes when its ID equals the
    filter's under the mask (python-can's can_filters rule)."""
    from eps_rt.errors import ConfigError

    group = parse_id_filter("0a0:7f0")
    assert group == IdFilter(0x0A0, 0x7F0)
    assert [i for i in range(0x090, 0x0C0) if group.matches(i)] == list(range(0x0A0, 0x0B0))
    exact = parse_id_filter("0x0A4")
    assert exact == IdFilter(0x0A4, 0x1FFFFFFF)
    assert exact.matches(0x0A4) and not exact.matches(0x0A5)
    assert not exact.matches(0x0A4 | 1 << 20)             # a 29-bit ID with those low bits
    for bad, message in (("zz", "bad ID filter 'zz'"), ("0a0:xyz", "bad ID filter"),
                         ("20000000", "outside the 29-bit range"),
                         ("0a0:20000000", "outside the 29-bit range")):
        with pytest.raises(ConfigError, match=message):
            parse_id_filter(bad)


def test_a_one_ulp_command_a_lost_controller_output_and_a_state_are_differences(
        service_log: Path, tmp_path: Path) -> None:
    """Bit for bit means bit for bit: a logged command one ulp off is a command mismatch, a
    controller output logged as null (NaN) where the core computes a number is a controller
    mismatch, and a state the core did not reach is a state mismatch, each at its cycle."""
    import math

    k = 300
    record = read_log(service_log).table("/eps/cycle")
    assert record["state"][k] == "ACTIVE" and record["motor_torque_cmd_nm"][k] != 0.0
    assert reexecute(read_log(service_log)).exact
    edited = tmp_path / "edited.mcap"
    for change, attribute, logged in (
            (lambda r: {**r, "motor_torque_cmd_nm": math.nextafter(r["motor_torque_cmd_nm"],
                                                                   math.inf)},
             "command_mismatch", None),
            (lambda r: {**r, "controller_torque_nm": None}, "controller_mismatch", "nan"),
            (lambda r: {**r, "state": "DEGRADED"}, "state_mismatch", "DEGRADED")):
        _rewrite_cycles(service_log, edited, lambda i, r, change=change: change(r) if i == k
                        else r)
        result = reexecute(read_log(edited))
        mismatch = getattr(result, attribute)
        assert mismatch is not None and mismatch.cycle == k, attribute
        assert not result.exact
        if logged == "nan":
            assert math.isnan(mismatch.logged) and math.isfinite(mismatch.replayed)
        elif logged is not None:
            assert (mismatch.logged, mismatch.replayed) == (logged, "ACTIVE")


def test_a_log_made_with_a_users_dbc_replays_from_its_attachment(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Recorded with ``service.dbc`` = a user's DBC (the command at 0.002 Nm resolution), then
    replayed where that file is gone: the log's attached DBC is the contract it sent with.
    The replay leaves nothing in the temp folder: it wrote the attachment there as
    eps-rt-dbc-<sha>.dbc and never removed it."""
    import os
    import tempfile

    from eps_rt.replay import log_config
    from eps_rt.resources import dbc_path

    shipped = '16|16@1- (0.001,0) [-10|10] "Nm" EPS_ECU'
    text = dbc_path().read_text()
    assert shipped in text
    user_dbc = tmp_path / "bench.dbc"
    user_dbc.write_text(text.replace(shipped, '16|16@1- (0.002,0) [-10|10] "Nm" EPS_ECU'))
    path = tmp_path / "custom.mcap"
    run = write_lockstep_log(path, pi_artifact_bytes(), _reference, 600,
                             config_given={"service.dbc": str(user_dbc)})
    # the coarser resolution reached the commands (whole 2 mNm steps)
    steps = np.asarray(run["commands"]) / 0.002
    assert np.allclose(steps, np.round(steps)) and np.max(np.abs(run["commands"])) > 0.1
    user_dbc.unlink()
    temp = tmp_path / "temp"
    temp.mkdir()
    # in a fresh process: this one has the file's DBC cached from the recording
    out = subprocess.run([sys.executable, "-m", "eps_rt.cli", "replay", str(path)],
                         capture_output=True, text=True, timeout=120,
                         env={**os.environ, "TMPDIR": str(temp)})
    assert out.returncode == 0, out.stderr
    assert "reproduced exactly: 600 cycles of toy_pi" in out.stdout, out.stdout
    assert list(temp.iterdir()) == []
    # and in this one, the config and the re-execution read from the attachment
    monkeypatch.setattr(tempfile, "tempdir", str(temp))
    assert log_config(read_log(path))["service.dbc"].startswith(f"{temp}{os.sep}")
    result = reexecute(read_log(path))
    assert result.exact and result.cycles == 600, result.describe()
    assert list(temp.iterdir()) == []


def _with_behaviour(value: str | None):
    """An ``info`` rewrite: ``executor.behaviour`` set to ``value`` (None: removed, as in a
    log written before eps-rt logged it)."""
    from eps_rt.provenance import BEHAVIOUR_KEY

    def rewrite(info: dict) -> dict:
        info.pop(BEHAVIOUR_KEY)
        return info if value is None else {**info, BEHAVIOUR_KEY: value}
    return rewrite


def _command_edit(at: int, by_nm: float = 1e-3):
    """A ``cycle`` rewrite: the logged command of record ``at`` moved by ``by_nm`` (the
    difference a log of another executor shows there)."""
    return lambda k, r: {**r, "motor_torque_cmd_nm": r["motor_torque_cmd_nm"] + by_nm} \
        if k == at else r


def test_a_log_names_the_executor_behaviour_that_recorded_it(
        lockstep_log: tuple[Path, dict], service_log: Path) -> None:
    """The real logger's and the lockstep writer's logs carry the executor's behaviour, and
    replay with the same one says nothing of it."""
    from eps_rt.executor import BEHAVIOUR_VERSION
    from eps_rt.provenance import BEHAVIOUR_KEY

    for path in (lockstep_log[0], service_log):
        log = read_log(path)
        assert log.info[BEHAVIOUR_KEY] == str(BEHAVIOUR_VERSION)
        result = reexecute(log)
        assert result.exact and result.log_behaviour == BEHAVIOUR_VERSION
        assert result.behaviour_note is None and "behaviour" not in result.describe()


def test_every_executor_behaviour_has_its_words() -> None:
    from eps_rt.executor import BEHAVIOUR_VERSION
    from eps_rt.provenance import BEHAVIOURS, UNLOGGED_UP_TO

    assert sorted(BEHAVIOURS) == list(range(1, BEHAVIOUR_VERSION + 1))
    assert 1 <= UNLOGGED_UP_TO <= BEHAVIOUR_VERSION


def test_another_executor_behaviour_explains_a_difference_which_is_still_one(
        lockstep_log: tuple[Path, dict], tmp_path: Path) -> None:
    """A log recorded by behaviour 3 (5cabd8b's bumpless start) whose command differs after
    the first activation (cycle 1): the difference is shown, one line beside it says the
    executor changed, and the exit status is still 3."""
    from eps_rt.executor import BEHAVIOUR_VERSION

    path, _ = lockstep_log
    older = tmp_path / "behaviour3.mcap"
    _rewrite_log(path, older, cycle=_command_edit(500), info=_with_behaviour("3"))
    result = reexecute(read_log(older))
    assert not result.exact and result.log_behaviour == 3
    assert result.command_mismatch is not None and result.command_mismatch.cycle == 500
    line = (f"the log was recorded by executor behaviour 3 (5cabd8b's at-rest bumpless "
            f"start), this replay runs {BEHAVIOUR_VERSION} (the stop ramp counted in loop "
            f"periods): commands are expected to differ from the first activation (cycle 1) "
            f"on")
    assert result.behaviour_note == line
    out = _replay_cli(older)
    assert out.returncode == 3, out.stdout + out.stderr
    lines = out.stdout.splitlines()
    assert lines[0] == "NOT reproduced (2000 cycles of toy_pi):"
    assert lines[1].startswith("motor_torque_cmd_nm first differs at cycle 500")
    assert line in lines


def test_another_executor_behaviour_that_gave_the_same_commands_is_said(
        lockstep_log: tuple[Path, dict], tmp_path: Path) -> None:
    """The toy log arms on exactly zero inputs, where every bumpless start so far gives the
    zero state: recorded by behaviour 1, it still replays exactly (exit 0), and says so."""
    path, _ = lockstep_log
    older = tmp_path / "behaviour1.mcap"
    _rewrite_log(path, older, info=_with_behaviour("1"))
    result = reexecute(read_log(older))
    assert result.exact and result.log_behaviour == 1
    out = _replay_cli(older)
    assert out.returncode == 0, out.stdout + out.stderr
    assert out.stdout.splitlines()[1] == (
        "the log was recorded by executor behaviour 1 (be80008's bumpless start, solved at "
        "each reset), this replay runs 5 (the stop ramp counted in loop periods): on this log "
        "both gave the same commands")


def test_a_log_without_the_behaviour_gets_the_before_line(lockstep_log: tuple[Path, dict],
                                                          tmp_path: Path) -> None:
    """A log written before eps-rt logged the behaviour (any of 1 to 4): a difference after
    the first activation may be the executor's, if the log predates d72072a; no line when it
    replays exactly."""
    path, _ = lockstep_log
    unnamed = tmp_path / "unnamed.mcap"
    _rewrite_log(path, unnamed, info=_with_behaviour(None))
    result = reexecute(read_log(unnamed))
    assert result.exact and result.log_behaviour is None and result.behaviour_note is None
    differing = tmp_path / "unnamed_differing.mcap"
    _rewrite_log(path, differing, cycle=_command_edit(500), info=_with_behaviour(None))
    out = _replay_cli(differing)
    assert out.returncode == 3, out.stdout + out.stderr
    assert ("the log names no executor behaviour (written before eps-rt logged it, by one of "
            "1-4); this replay runs 5 (the stop ramp counted in loop periods): if it was "
            "recorded before d72072a, commands are expected to differ from the first "
            "activation (cycle 1) on; if by 4, that does not explain it (the first "
            "difference (cycle 500) is not in a stop ramp whose cycles ran late)"
            ) in out.stdout.splitlines()


def test_a_log_of_behaviour_4_may_differ_only_in_a_late_stop_ramp(
        lockstep_log: tuple[Path, dict], tmp_path: Path) -> None:
    """Behaviour 5 changed only the stop ramp after missed deadlines: a behaviour-4 lockstep
    log (no deadline missed) whose command differs at an ACTIVE cycle is told that the
    executor change does not explain it, not that the difference was expected."""
    path, _ = lockstep_log
    older = tmp_path / "behaviour4.mcap"
    _rewrite_log(path, older, cycle=_command_edit(500), info=_with_behaviour("4"))
    note = reexecute(read_log(older)).behaviour_note
    assert note == ("the log was recorded by executor behaviour 4 (d72072a's least-squares "
                    "bumpless start), this replay runs 5 (the stop ramp counted in loop "
                    "periods), but those differ only in a stop ramp whose cycles ran late "
                    "(missed deadlines) and the first difference (cycle 500) is not in a "
                    "stop ramp whose cycles ran late, so that does not explain it")


def test_a_difference_the_executor_behaviour_does_not_explain(lockstep_log: tuple[Path, dict],
                                                              tmp_path: Path) -> None:
    """Behaviour 3 in the log, but the command differs at cycle 0, before the executor ever
    ran; and the same behaviour as this replay's: neither is called the executor's."""
    path, _ = lockstep_log
    early = tmp_path / "early.mcap"
    _rewrite_log(path, early, cycle=_command_edit(0), info=_with_behaviour("3"))
    result = reexecute(read_log(early))
    assert result.command_mismatch is not None and result.command_mismatch.cycle == 0
    assert result.behaviour_note.endswith(
        ", but the first difference (cycle 0) comes before the first activation (cycle 1), "
        "so that does not explain it")
    same = tmp_path / "same.mcap"
    _rewrite_log(path, same, cycle=_command_edit(500))
    result = reexecute(read_log(same))
    assert not result.exact
    assert result.behaviour_note == ("the log was recorded by executor behaviour 5, the one "
                                     "this replay runs: the executor's numbers do not explain "
                                     "the difference")
    assert result.behaviour_note in result.describe().splitlines()


@pytest.mark.parametrize("value", ["x", "0", "-2", "2.5"])
def test_a_malformed_executor_behaviour_is_a_one_line_error(
        lockstep_log: tuple[Path, dict], tmp_path: Path, value: str) -> None:
    from eps_rt.errors import LogError

    path, _ = lockstep_log
    forged = tmp_path / "forged.mcap"
    _rewrite_log(path, forged, info=_with_behaviour(value))
    with pytest.raises(LogError, match=rf"metadata 'executor.behaviour' is '{value}', not an "
                                       r"executor behaviour \(a positive integer\)$"):
        reexecute(read_log(forged))
    out = _replay_cli(forged)
    assert out.returncode == 1 and "Traceback" not in out.stderr


def test_a_comparison_controller_of_another_rate_is_refused_naming_the_logs_rate(
        tmp_path: Path, capsys) -> None:
    """replay --controller OTHER on a 500 Hz log with a 1 kHz artifact: the refusal said
    'does not match the loop period 0.002 s (500 Hz)', with no word that the period was the
    log's (this machine runs no loop); now it says the log was recorded at 500 Hz."""
    from eps_rt.cli import main

    log = tmp_path / "slow.mcap"
    write_lockstep_log(log, pi_artifact_bytes(dt_s=0.002), _reference, 100,
                       config_given={"service.rate_hz": 500.0})
    other = tmp_path / "fast_pi.json"
    other.write_bytes(pi_artifact_bytes("fast_pi"))
    assert main(["replay", str(log), "--controller", str(other), "--out",
                 str(tmp_path / "cmp")]) == 1
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        f"error: {other}: dt = 0.001 s does not match the loop period 0.002 s (500 Hz): "
        f"{log} was recorded at 500 Hz, and the comparison runs on its logged cycles")
    assert not (tmp_path / "cmp").exists()


def test_a_comparison_folder_that_cannot_be_made_is_refused_before_the_log_is_read(
        lockstep_log: tuple[Path, dict], tmp_path: Path, capsys) -> None:
    """--controller with --out naming a file: the log was read and re-executed (a 10-minute
    log takes a while) and only then 'cannot create comparison folder'. Refused first now."""
    from eps_rt.cli import main

    path, _ = lockstep_log
    other = tmp_path / "other_pi.json"
    other.write_bytes(pi_artifact_bytes("other_pi", kp=0.7))
    taken = tmp_path / "taken"
    taken.write_text("a file")
    assert main(["replay", str(path), "--controller", str(other), "--out", str(taken)]) == 1
    err = capsys.readouterr().err
    assert err.strip().splitlines() == [f"error: cannot create comparison folder {taken}: "
                                        f"File exists"]


def test_a_logged_real_time_setting_the_config_now_refuses_still_replays(
        lockstep_log: tuple[Path, dict], tmp_path: Path) -> None:
    """Replay re-validates the logged config, and rt.spin_us >= one period is refused since
    ec4576b: a log of 'eps-rt run --no-rt --spin-us 5000' made before then ended in 'the
    logged config is invalid: rt.spin_us = 5000 ...', exit 1, though the re-execution uses
    no real-time setting (the loop's thread is not re-run)."""
    src, _ = lockstep_log

    def slow_spin(info: dict) -> dict:
        config = json.loads(info["config"])
        config.setdefault("rt", {}).update(spin_us=5000, sched_fifo=False)
        return {**info, "config": json.dumps(config)}

    path = tmp_path / "spin.mcap"
    _rewrite_log(src, path, info=slow_spin)
    assert read_log(path).config["rt"]["spin_us"] == 5000
    out = _replay_cli(path)
    assert out.returncode == 0, out.stderr
    assert "reproduced exactly" in out.stdout


def test_a_null_fault_word_is_a_difference_not_a_fault_free_cycle(
        lockstep_log: tuple[Path, dict], tmp_path: Path) -> None:
    """A logged fault word of null (a damaged record) is not the 0 the core gives: read as
    0 it would let the replay call the log reproduced exactly."""
    path, _ = lockstep_log
    edited = tmp_path / "null_faults.mcap"
    _rewrite_cycles(path, edited, lambda k, r: {**r, "faults": None} if k == 700 else r)
    result = reexecute(read_log(edited))
    assert result.faults_mismatch is not None and result.faults_mismatch.cycle == 700
    assert result.faults_mismatch.replayed == 0
    assert not result.exact


def test_a_controller_of_another_rate_than_the_log_is_refused(
        lockstep_log: tuple[Path, dict], tmp_path: Path) -> None:
    """The lockstep log's pi controller has dt = 1 ms; the same log claiming a 500 Hz loop
    (dt 2 ms, 1 ms off) is not one the service could have run, and must not be replayed as
    if it were (a tolerance in absolute seconds let it through)."""
    from eps_rt.errors import LogError

    path, _ = lockstep_log

    def at_500_hz(info: dict) -> dict:
        config = json.loads(info["config"])
        config.setdefault("service", {})["rate_hz"] = 500.0
        return {**info, "config": json.dumps(config)}

    edited = tmp_path / "500hz.mcap"
    _rewrite_log(path, edited, info=at_500_hz)
    with pytest.raises(LogError, match=r"dt = 0\.001 s, but the logged loop ran at 500 Hz"):
        reexecute(read_log(edited))


def test_a_cycle_number_that_repeats_stops_the_replay_with_no_negative_count(
        lockstep_log: tuple[Path, dict], tmp_path: Path) -> None:
    """Record 500 carrying cycle 499 again (a log out of order): re-execution stops after
    record 499, and says why: it printed '0 records missing after cycle 499 (dropped by the
    logger)', where none was missing or dropped (and a count of -1 with a mutation)."""
    path, _ = lockstep_log
    edited = tmp_path / "repeat.mcap"
    _rewrite_cycles(path, edited, lambda k, r: {**r, "cycle": 499} if k == 500 else r)
    result = reexecute(read_log(edited))
    assert result.cycles == 500 and not result.complete and result.gap_at_cycle == 499
    assert result.missing_records == 0
    text = result.describe()
    assert "-1 records" not in text and "dropped by the logger" not in text
    assert ("INCOMPLETE: the record after cycle 499 has a cycle number that does not "
            "increase") in text


def test_a_log_without_reference_valid_replays_as_valid_throughout(
        lockstep_log: tuple[Path, dict], tmp_path: Path) -> None:
    """An older log has no reference_valid field; its reference was valid (this run's is,
    every cycle), so replay takes it so and reproduces every command."""
    path, _ = lockstep_log
    assert all(read_log(path).table("/eps/cycle")["reference_valid"].tolist())
    edited = tmp_path / "no_valid.mcap"
    _rewrite_cycles(path, edited, lambda k, r: {f: v for f, v in r.items()
                                                if f != "reference_valid"})
    result = reexecute(read_log(edited))
    assert result.exact, result.describe()
    assert "the log has no reference_valid field: taken as valid" in result.notes


def test_comparison_rows_by_hand() -> None:
    """Differences 3 and 4 Nm at t = 1 and 2 s of four samples: max 4 at 2 s, RMS
    sqrt(25 / 4) = 2.5 (not the mean absolute difference, 1.75); the span [1, 2] s holds
    both ends (RMS sqrt(25 / 2))."""
    from eps_rt.replay import compare_rows

    t = np.array([0.0, 1.0, 2.0, 3.0])
    logged = np.array([1.0, 1.0, 1.0, 1.0])
    other = np.array([1.0, 4.0, 5.0, 1.0])
    whole, span = compare_rows(t, logged, other, [("mid", 1.0, 2.0)])
    assert (whole.span, whole.cycles, whole.max_abs_diff_nm, whole.t_max_s) == (
        "whole log", 4, 4.0, 2.0)
    assert whole.rms_diff_nm == 2.5 and whole.rms_logged_nm == 1.0
    assert whole.rms_other_nm == pytest.approx(np.sqrt((1 + 16 + 25 + 1) / 4))
    assert (span.span, span.cycles, span.max_abs_diff_nm) == ("mid", 2, 4.0)
    assert span.rms_diff_nm == pytest.approx(np.sqrt(12.5))


def test_a_mismatch_line_gives_replayed_minus_logged() -> None:
    from eps_rt.replay import Mismatch

    line = Mismatch(3, 1203, 1.203, "motor_torque_cmd_nm", 1.0, 1.25).describe()
    assert line == ("motor_torque_cmd_nm first differs at cycle 1203 (t = 1.2030 s): logged "
                    "1.0, replayed 1.25, difference +2.500e-01")


def test_a_difference_in_an_on_time_stop_ramp_is_not_put_down_to_behaviour_5(
        service_log: Path, tmp_path: Path) -> None:
    """Behaviour 5 changed the stop ramp of cycles that ran late only. A log of behaviour 4
    whose first difference is in a stop ramp whose cycles all ran on time (consecutive
    cycle numbers) is not explained by it (taking a step of one cycle for a late one said
    'commands are expected to differ')."""
    log = read_log(service_log)
    cycles = log.table("/eps/cycle")
    k = 650
    assert cycles["state"][k] not in ("ACTIVE", "DEGRADED")
    assert cycles["cycle"][k] - cycles["cycle"][k - 1] == 1
    edited = tmp_path / "b4.mcap"
    _rewrite_log(service_log, edited,
                 cycle=lambda i, r: {**r, "motor_torque_cmd_nm": r["motor_torque_cmd_nm"] + 1e-3}
                 if i == k else r,
                 info=lambda info: {**info, "executor.behaviour": "4"})
    result = reexecute(read_log(edited))
    assert result.command_mismatch is not None and result.command_mismatch.index == k
    assert result.log_behaviour == 4
    assert result.behaviour_note is not None
    assert "not explain it" in result.behaviour_note, result.behaviour_note


def test_an_id_filter_masks_its_own_id_too() -> None:
    """As python-can's can_filters: 0a4:7f0 passes 0a0-0aF (the ID's low bits are masked
    off like the frame's), nothing else."""
    f = parse_id_filter("0a4:7f0")
    assert [i for i in range(0x800) if f.matches(i)] == list(range(0xA0, 0xB0))


def test_a_standard_frame_with_a_29_bit_id_is_refused(tmp_path: Path) -> None:
    """id 0x800 on a standard (11-bit) frame is no frame a bus carries: refused before
    playing, naming the message; the same id extended is played."""
    from eps_rt.errors import LogError
    from eps_rt.mcaplog import frame_record

    for extended in (False, True):
        path = tmp_path / f"ids_{extended}.mcap"
        with LogWriter(path) as log:
            log.add_metadata("eps_rt", build_metadata({}, controller_name="",
                                                      controller_sha256=""))
            log.write("/can/rx", 10**9, frame_record(1.0, 0x123, b"\1"))
            log.write("/can/rx", 10**9 + 1, frame_record(1.001, 0x800, b"\2",
                                                         extended=extended))
        if extended:
            assert [m.arbitration_id for m in load_frames(path)] == [0x123, 0x800]
        else:
            with pytest.raises(LogError, match=r"/can/rx message 1: id 0x800 outside the "
                                               r"11-bit range"):
                load_frames(path)


def test_an_open_loop_comparison_says_where_a_cycle_number_repeats(
        lockstep_log: tuple[Path, dict], tmp_path: Path) -> None:
    """comparison.md said '0 cycle records are missing after cycle 499 (dropped by the
    logger)' for a log whose record 500 repeats cycle 499."""
    path, _ = lockstep_log
    edited = tmp_path / "repeat.mcap"
    _rewrite_cycles(path, edited, lambda k, r: {**r, "cycle": 499} if k == 500 else r)
    log = read_log(edited)
    result = reexecute(log, parse_artifact(pi_artifact_bytes("other_pi", kp=0.3,
                                                             ki_per_s=10.0)))
    text = write_comparison(log, result, tmp_path / "cmp").read_text()
    assert ("**Incomplete.** The record after cycle 499 has a cycle number that does not "
            "increase") in text and "covers the 500 cycles before it only" in text
    assert "dropped by the logger" not in text


def test_the_open_loop_warning_says_a_cycle_number_repeats(lockstep_log: tuple[Path, dict],
                                                          tmp_path: Path) -> None:
    """``--controller OTHER`` on a log whose record 500 repeats cycle 499: the warning said
    'compared up to cycle 499 only: 0 cycle records missing after it (dropped by the logger)',
    a count of none and a cause that was not it (helper-52; 147f8e8 fixed the re-execution's
    text, not this line of the command)."""
    path, _ = lockstep_log
    edited = tmp_path / "repeat.mcap"
    _rewrite_cycles(path, edited, lambda k, r: {**r, "cycle": 499} if k == 500 else r)
    out = subprocess.run([sys.executable, "-m", "eps_rt.cli", "replay", str(edited),
                          "--controller", "pid", "--out", str(tmp_path / "cmp")],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    warning = [line for line in out.stderr.splitlines() if line.startswith("warning: ")]
    assert warning == ["warning: compared up to cycle 499 only: the next record's cycle number "
                       "does not increase (a log out of order or edited, no record dropped)"]
