"""Logger: shared-memory rings, the writer process, drops instead of waiting, killed processes."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import can
import numpy as np
import pytest
from mcap.reader import make_reader

from eps_rt.errors import LogError
from eps_rt.logger import CYCLE_FIELDS, LogClient, Ring
from eps_rt.ring import _Atomics, fenced_default


def _messages(path: Path) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
            out.setdefault(channel.topic, []).append(json.loads(message.data))
    return out


def _cycle_values(k: int) -> tuple:
    # log_time, cycle, t, lateness, compute, ref, torque, velocity, ages(3), input_faults,
    # rx_rejected, ref_valid, active, state, pad, controller, command, faults, overruns, drops
    return (1_000_000 * k, k, k * 1e-3, 1.5, 20.25, math.sin(k) / 3, 0.1 * k, math.nan,
            0, 1, -1, 0, 0, 1, 1, 1, 0, 0.7 / 3, 1 / 3, 0, 0, 0)


@pytest.mark.parametrize("fenced", [False, True], ids=["plain", "fenced"])
def test_ring_wraps_and_drops_when_full(tmp_path: Path, fenced: bool) -> None:
    path = str(tmp_path / "ring")
    producer = Ring(path, CYCLE_FIELDS, 8, create=True, fenced=fenced)
    consumer = Ring(path, CYCLE_FIELDS, 8, create=False, fenced=fenced)
    assert producer.fenced is fenced and consumer.fenced is fenced
    for k in range(6):
        assert producer.push(*_cycle_values(k))
    assert list(consumer.pop_all()["cycle"]) == list(range(6))
    for k in range(6, 20):                      # 8 fit, 6 are dropped
        producer.push(*_cycle_values(k))
    assert producer.drops == 6
    rows = consumer.pop_all()
    assert list(rows["cycle"]) == list(range(6, 14))     # wrapped around the end
    assert rows["torque_ref_nm"][0] == math.sin(6) / 3    # doubles stay bit-exact
    assert consumer.pop_all().size == 0 and producer.written == 14



@pytest.mark.parametrize("fenced", [False, True], ids=["plain", "fenced"])
def test_a_wrap_that_leaves_one_record_at_the_start_keeps_it(tmp_path: Path,
                                                             fenced: bool) -> None:
    """Tail at slot 3 of 8 and six records pushed: five up to the end, one at slot 0. The
    read must join both parts; leaving out a wrapped part of one record lost it while the
    written count still said six."""
    path = str(tmp_path / "ring")
    producer = Ring(path, CYCLE_FIELDS, 8, create=True, fenced=fenced)
    consumer = Ring(path, CYCLE_FIELDS, 8, create=False, fenced=fenced)
    for k in range(3):
        producer.push(*_cycle_values(k))
    assert list(consumer.pop_all()["cycle"]) == [0, 1, 2]
    for k in range(3, 9):
        assert producer.push(*_cycle_values(k))
    rows = consumer.pop_all()
    assert list(rows["cycle"]) == [3, 4, 5, 6, 7, 8]
    assert list(rows["log_time_ns"]) == [1_000_000 * k for k in range(3, 9)]
    assert producer.written == 9 and producer.drops == 0


@pytest.mark.parametrize("fenced", [False, True], ids=["plain", "fenced"])
def test_the_consumer_sees_the_drops_and_the_stop_flag_apart(tmp_path: Path,
                                                               fenced: bool) -> None:
    """The writer process reads the loop's drops (producer_drops, the log's
    eps_rt.log_drops metadata) and its stop flag from the shared header, fenced (ARM's
    default) as plain: every dropped record published, and the stop flag in its own slot,
    not mistaken for a drop count."""
    path = str(tmp_path / "ring")
    producer = Ring(path, CYCLE_FIELDS, 4, create=True, fenced=fenced)
    consumer = Ring(path, CYCLE_FIELDS, 4, create=False, fenced=fenced)
    assert [producer.push(*_cycle_values(k)) for k in range(7)] == [True] * 4 + [False] * 3
    assert producer.drops == 3 and consumer.producer_drops == 3
    assert not consumer.stop_requested()
    producer.request_stop()
    assert consumer.stop_requested() and consumer.producer_drops == 3
    assert list(consumer.pop_all()["cycle"]) == [0, 1, 2, 3]


def test_committed_is_the_count_the_consumer_set_not_what_it_took(tmp_path: Path) -> None:
    """set_committed(records): records in a closed chunk, fewer than those taken out while a
    chunk is open; the producer counts the difference as lost if the writer dies, so the
    count must be the one given, before and after close."""
    path = str(tmp_path / "ring")
    producer = Ring(path, CYCLE_FIELDS, 8, create=True)
    consumer = Ring(path, CYCLE_FIELDS, 8, create=False)
    for k in range(5):
        producer.push(*_cycle_values(k))
    assert consumer.pop_all().size == 5
    consumer.set_committed(2)
    assert (producer.written, producer.committed) == (5, 2)
    producer.close()
    assert (producer.written, producer.committed) == (5, 2)
    consumer.close()


def test_a_ring_is_never_created_over_an_existing_file(tmp_path: Path) -> None:
    """/dev/shm is shared by every user: a file already at a ring's path (a stale ring of a
    dead process whose pid came back, or one planted there) is refused, not reused with its
    old head, tail and stop flag, and left as it was."""
    path = tmp_path / "ring"
    stale = Ring(str(path), CYCLE_FIELDS, 8, create=True)
    stale.push(*_cycle_values(0))
    stale.request_stop()
    stale.close()
    before = path.read_bytes()
    with pytest.raises(FileExistsError):
        Ring(str(path), CYCLE_FIELDS, 8, create=True)
    assert path.read_bytes() == before

def test_fenced_ring_between_processes_keeps_every_record_whole(tmp_path: Path) -> None:
    """The fenced ring (the default on ARM) across two processes: a consumer process pops
    while this one pushes 20,000 records into 64 slots; every record it got is whole and in
    order, and taken plus dropped is what was pushed. (x86 cannot show a reordering; this
    checks the fenced path's counters and slot reuse under a live consumer.)"""
    path = str(tmp_path / "ring")
    producer = Ring(path, CYCLE_FIELDS, 64, create=True, fenced=True)
    consumer = textwrap.dedent(f"""
        import sys, time
        import numpy as np
        from eps_rt.ring import Ring, CYCLE_FIELDS
        ring = Ring({path!r}, CYCLE_FIELDS, 64, create=False, fenced=True)
        print("ready", flush=True)
        cycles = []
        bad = 0
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            rows = ring.pop_all()
            bad += int(np.count_nonzero(rows["log_time_ns"] != 1000 * rows["cycle"]))
            bad += int(np.count_nonzero(rows["t"] != rows["cycle"] * 0.5))
            cycles += rows["cycle"].tolist()
            if cycles and cycles[-1] == 19999:
                break
        ordered = all(b > a for a, b in zip(cycles, cycles[1:]))
        print(len(cycles), bad, ordered, flush=True)
    """)
    proc = subprocess.Popen([sys.executable, "-c", consumer], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        pushed = 0
        for k in range(20_000):
            values = list(_cycle_values(k))
            values[0], values[2] = 1000 * k, k * 0.5
            while not producer.push(*values):     # keep the last record: the consumer's end
                if k < 19_999:
                    break
                time.sleep(0.001)
            else:
                pushed += 1
        count, bad, ordered = proc.communicate(timeout=90)[0].split()
    finally:
        proc.kill()
        proc.wait()
    assert int(bad) == 0 and ordered == "True"
    assert int(count) == pushed and pushed + producer.drops >= 20_000
    assert producer.written == pushed
    producer.close()


def test_a_closed_fenced_ring_refuses_calls_as_the_plain_one_does(tmp_path: Path) -> None:
    """After close, every call on a ring is a ValueError (the released mapping), fenced or
    not; before, the fenced ring's libatomic calls went to the unmapped address and killed
    the interpreter with SIGSEGV (hence a child process here)."""
    script = textwrap.dedent(f"""
        from eps_rt.ring import CYCLE_FIELDS, Ring
        for fenced in (False, True):
            ring = Ring({str(tmp_path)!r} + f"/ring{{fenced}}", CYCLE_FIELDS, 8, create=True,
                        fenced=fenced)
            ring.close()
            for call in (lambda: ring.push(*[0] * len(CYCLE_FIELDS)), ring.pop_all,
                         ring.stop_requested, ring.request_stop):
                try:
                    call()
                except ValueError:
                    print(fenced, "ValueError", flush=True)
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, (out.returncode, out.stderr)
    assert out.stdout.splitlines() == ["False ValueError"] * 4 + ["True ValueError"] * 4


def test_ring_ordering_by_cpu() -> None:
    assert not fenced_default("x86_64") and not fenced_default("AMD64")
    assert fenced_default("aarch64") and fenced_default("armv7l") and fenced_default("riscv64")


def test_fenced_ring_without_libatomic_is_a_one_line_error() -> None:
    with pytest.raises(LogError, match=r"needs libno-such-atomic-lib .* apt-get install"):
        _Atomics("no-such-atomic-lib")


def test_a_log_client_without_libatomic_leaves_no_ring_file(tmp_path: Path,
                                                            monkeypatch: pytest.MonkeyPatch
                                                            ) -> None:
    """An ARM host without libatomic (simulated: its lookup is the real _Atomics with a name
    no system has): the one-line error, and no ring file left in the shm folder; before,
    each refused start left the cycle ring's file (1.1 MB at the default size) behind."""
    import eps_rt.ring

    monkeypatch.setattr(eps_rt.ring, "fenced_default", lambda machine=None: True)
    monkeypatch.setattr(eps_rt.ring, "_atomics", None)
    monkeypatch.setattr(eps_rt.ring, "_get_atomics", lambda: _Atomics("no-such-atomic-lib"))
    shm = tmp_path / "shm"
    shm.mkdir()
    with pytest.raises(LogError, match=r"needs libno-such-atomic-lib"):
        LogClient(tmp_path / "log.mcap", shm_dir=str(shm))
    assert list(shm.iterdir()) == []
    assert not (tmp_path / "log.mcap").exists()


def test_a_writer_that_cannot_start_is_a_one_line_error(tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch
                                                         ) -> None:
    """The writer's interpreter cannot be run (seen: a venv under /root, the service run as
    another user): one LogError naming it and the reason, and no ring file left behind;
    before, Popen's PermissionError reached the user as a traceback."""
    import sys

    python = tmp_path / "python3"
    python.write_text("")
    python.chmod(0o644)                             # not executable, for root too
    monkeypatch.setattr(sys, "executable", str(python))
    shm = tmp_path / "shm"
    shm.mkdir()
    with pytest.raises(LogError) as info:
        LogClient(tmp_path / "log.mcap", shm_dir=str(shm))
    assert str(info.value) == (f"cannot start the log writer ({python} -m eps_rt.logger): "
                               f"Permission denied")
    assert list(shm.iterdir()) == []


def test_writer_process_logs_every_topic_exactly(tmp_path: Path) -> None:
    path = tmp_path / "log.mcap"
    artifact = tmp_path / "controller.json"
    artifact.write_text('{"name": "x"}')
    log = LogClient(path, {"config": "{}"}, attachments=[("controller.json", "application/json",
                                                          str(artifact))],
                    extra_topics={"/sim/state": ["t", "torque_nm"]})
    msg = can.Message(arbitration_id=0xA0, data=b"\x12\x34\x00\x00", is_extended_id=False,
                      timestamp=5.25)                      # trailing zero bytes are data too
    err = can.Message(arbitration_id=0x40, is_error_frame=True, dlc=8, data=bytes(8))
    for k in range(300):
        log.frame(1_000_000 * k, msg, tx=False)
        log.cycle(*_cycle_values(k))
    log.frame(400_000_000, err, tx=False)
    log.frame(400_000_001, msg, tx=True)
    remote = can.Message(arbitration_id=0xA1, is_extended_id=False, is_remote_frame=True, dlc=4)
    log.frame(400_000_002, remote, tx=False)
    log.event(500_000_000, 0.5, 500, "state", "ACTIVE -> SAFE_STOP (SENSOR_TIMEOUT)", "SAFE_STOP")
    log.floats("/sim/state", 600_000_000, [0.6, -0.25])
    assert log.close() == 0
    assert log.drops == 0 and log.written == 300 + 300 + 3 + 1 + 1
    topics = _messages(path)
    assert len(topics["/eps/cycle"]) == 300 and len(topics["/can/rx"]) == 302
    c = topics["/eps/cycle"][7]
    assert c["torque_ref_nm"] == math.sin(7) / 3 and c["motor_torque_cmd_nm"] == 1 / 3
    assert c["rotor_velocity_radps"] is None and c["reference_age_ticks"] is None
    # an age of 0 (a sample of this cycle) is 0, not "none yet"
    assert (c["torque_age_ticks"], c["velocity_age_ticks"]) == (0, 1)
    assert topics["/can/rx"][-1] == {"timestamp": 0.0, "id": 0xA1, "extended": False,
                                     "fd": False, "brs": False, "error_frame": False,
                                     "remote_frame": True, "dlc": 4, "data": ""}
    assert c["state"] == "ACTIVE" and c["control_active"] is True
    assert topics["/can/rx"][0]["data"] == "12340000"
    assert topics["/can/rx"][-2]["error_frame"] is True and topics["/can/rx"][-2]["id"] == 0x40
    assert topics["/can/tx"] == [{"timestamp": 5.25, "id": 0xA0, "extended": False, "fd": False,
                                  "brs": False, "error_frame": False, "remote_frame": False,
                                  "dlc": 4, "data": "12340000"}]
    # the whole record: kind and state are both 16-byte texts, so swapped names in the
    # ring layout would only show here
    assert topics["/eps/event"] == [{"t": 0.5, "cycle": 500, "kind": "state",
                                     "detail": "ACTIVE -> SAFE_STOP (SENSOR_TIMEOUT)",
                                     "state": "SAFE_STOP"}]
    assert topics["/sim/state"] == [{"t": 0.6, "torque_nm": -0.25}]
    from eps_rt.logread import read_log

    assert read_log(path, require_eps_rt=False).writer_drops == dict.fromkeys(
        ("cycles", "frames", "events", "floats"), 0)
    with open(path, "rb") as f:
        reader = make_reader(f)
        assert [a.data for a in reader.iter_attachments()] == [b'{"name": "x"}']
    assert not list(Path("/dev/shm").glob(f"eps-rt-log-{os.getpid()}-*"))


def test_killed_writer_does_not_stop_the_producer(tmp_path: Path) -> None:
    log = LogClient(tmp_path / "k.mcap", ring_cycles=256)
    log.process.send_signal(signal.SIGKILL)
    log.process.wait(timeout=10)
    assert not log.alive()
    pushed = sum(log.cycle(*_cycle_values(k)) for k in range(1000))
    assert pushed == 256                               # the ring fills, then drops, no wait
    assert log.drops == 1000          # the 256 in the ring too: the dead writer never takes them
    assert log.close() == -signal.SIGKILL


def test_orphaned_writer_completes_the_file(tmp_path: Path) -> None:
    """The loop's process dies with SIGKILL: the writer drains what reached the ring."""
    path = tmp_path / "orphan.mcap"
    script = textwrap.dedent(f"""
        import os, signal
        from eps_rt.logger import LogClient
        log = LogClient({str(path)!r})
        for k in range(2000):
            log.cycle(k * 1000000, k, k * 1e-3, 0.0, 0.0, 0.0, 0.0, 0.0, 0, 0, 0, 0, 0,
                      1, 1, 1, 0, 0.0, 0.0, 0, 0, 0)
        print(log.process.pid, flush=True)
        os.kill(os.getpid(), signal.SIGKILL)
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == -signal.SIGKILL
    writer_pid = int(proc.stdout.split()[0])
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and os.path.exists(f"/proc/{writer_pid}"):
        time.sleep(0.05)
    cycles = _messages(path)["/eps/cycle"]                # make_reader: summary written
    assert [c["cycle"] for c in cycles] == list(range(2000))
    from eps_rt.logread import read_log

    assert read_log(path, require_eps_rt=False).writer_drops["cycles"] == 0


def test_writer_that_cannot_create_the_file_fails_before_the_loop(tmp_path: Path) -> None:
    with pytest.raises(LogError, match=r"did not start: .*cannot create log file"):
        LogClient(tmp_path / "no" / "such" / "dir" / "x.mcap")


def test_frame_dtype_round_trips_fd_payloads(tmp_path: Path) -> None:
    log = LogClient(tmp_path / "fd.mcap")
    data = bytes(np.arange(64, dtype=np.uint8))
    log.frame(1, can.Message(arbitration_id=0x1ABCDE, data=data, is_fd=True,
                             bitrate_switch=True, is_extended_id=True), tx=False)
    assert log.close() == 0
    (rx,) = _messages(tmp_path / "fd.mcap")["/can/rx"]
    assert rx["data"] == data.hex() and rx["fd"] and rx["brs"] and rx["extended"]
    assert rx["dlc"] == 64 and rx["id"] == 0x1ABCDE


def _wait(condition, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.005)


def test_killed_writer_counts_every_record_it_never_wrote(tmp_path: Path) -> None:
    """Records in the file + drops = records handed to the log, exactly, when the writer is
    SIGKILLed: the records still in the ring and those it had taken out but not yet closed in
    a chunk are drops. Before, only a full ring counted: an `eps-rt run` whose writer was
    killed 2 s into a 4.4 s run reported "0 records dropped" with 2273 cycles missing."""
    from eps_rt.logread import read_log

    path = tmp_path / "killed.mcap"
    log = LogClient(path, ring_cycles=512, flush_interval_s=1.0)
    for k in range(100):
        log.cycle(*_cycle_values(k))
    _wait(lambda: log.committed == 100)               # in a closed chunk: safe in the file
    for k in range(100, 150):
        log.cycle(*_cycle_values(k))
    _wait(lambda: log.written == 150)                 # taken out, most likely in the open chunk
    log.process.send_signal(signal.SIGSTOP)
    committed = log.committed
    pushed = sum(log.cycle(*_cycle_values(k)) for k in range(150, 1150))
    assert pushed == 512                              # the ring's room, the rest refused
    log.process.send_signal(signal.SIGKILL)
    assert log.close() == -signal.SIGKILL
    read = read_log(path, require_eps_rt=False)
    in_file = len(read.tables["/eps/cycle"])
    assert in_file == committed >= 100
    assert read.writer_drops is None                  # a killed writer wrote no count
    assert in_file + log.drops == 1150
    assert log.drops == 488 + 512 + (150 - committed)


def test_slow_writer_drops_are_counted_exactly(tmp_path: Path) -> None:
    """A writer that falls behind (stopped): full rings drop and count, never wait; every
    record is either in the file or counted, per topic."""
    from eps_rt.logread import read_log

    path = tmp_path / "slow.mcap"
    log = LogClient(path, ring_cycles=256, ring_frames=256)
    msg = can.Message(arbitration_id=0x10, data=b"\x01\x02")
    _wait(lambda: log.committed == 0 and log.alive())
    log.process.send_signal(signal.SIGSTOP)
    for k in range(700):                               # 256 of each fit while it is stopped
        log.cycle(*_cycle_values(k))
        log.frame(1_000_000 * k, msg, tx=True)
    log.process.send_signal(signal.SIGCONT)
    _wait(lambda: log.written == 512)
    for k in range(700, 1000):                         # a writer that keeps up: no drops
        log.cycle(*_cycle_values(k))
        log.frame(1_000_000 * k, msg, tx=True)
        if k % 100 == 99:                              # its pace: 100 at a time
            _wait(lambda k=k: log.written == 512 + 2 * (k - 699))
    assert log.close() == 0
    assert log.rings["cycles"].drops == 444 and log.rings["frames"].drops == 444
    read = read_log(path, require_eps_rt=False)
    tables = read.tables
    cycles = tables["/eps/cycle"]["cycle"].tolist()
    assert cycles == list(range(256)) + list(range(700, 1000))
    assert len(tables["/can/tx"]) == 256 + 300
    assert len(cycles) + log.rings["cycles"].drops == 1000 and log.drops == 888
    # the log itself says so (a log of frames only has no log_drops field to show it)
    assert read.writer_drops == {"cycles": 444, "frames": 444, "events": 0, "floats": 0}


def test_frames_longer_than_a_can_fd_payload_are_cut_not_raised(tmp_path: Path) -> None:
    """python-can builds a Message of any length with check=False (a virtual-bus peer can send
    one): 300 bytes made struct.pack_into raise in the loop's thread, 100 bytes logged the next
    frame's bytes as this one's payload."""
    path = tmp_path / "long.mcap"
    log = LogClient(path)
    for k, n in enumerate((100, 300, 3)):
        data = bytes((k * 16 + i) & 0xFF for i in range(n))
        log.frame(k, can.Message(arbitration_id=0x20 + k, data=data, is_fd=True, check=False),
                  tx=False)
    log.frame(4, can.Message(arbitration_id=2**33 + 5, data=b"\x07", check=False), tx=False)
    assert log.close() == 0 and log.drops == 0
    rx = _messages(path)["/can/rx"]
    assert [len(bytes.fromhex(r["data"])) for r in rx] == [64, 64, 3, 1]
    assert rx[0]["data"] == bytes(range(64)).hex()
    assert rx[2]["data"] == "202122" and rx[3]["id"] == 5


def test_a_write_error_in_the_writer_is_one_line(tmp_path: Path) -> None:
    """A full disk (/dev/full answers ENOSPC) ends the writer with one line on stderr, which
    `eps-rt run` prints as its warning; it was a Python traceback."""
    from eps_rt.logger import _RING_FIELDS, RINGS

    rings = {name: Ring(str(tmp_path / name), _RING_FIELDS[name], 256, create=True)
             for name in RINGS}
    spec = {"path": "/dev/full", "rings": {n: [r.path, 256] for n, r in rings.items()},
            "metadata": {"config": "{}"}, "attachments": [], "extra_topics": {},
            "compression": "zstd", "flush_interval_s": 0.5, "avoid_cpu": None,
            "parent_pid": os.getpid()}
    out = subprocess.run([sys.executable, "-m", "eps_rt.logger"], input=json.dumps(spec),
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 1
    assert out.stderr.strip().splitlines() == [
        "error: writing the log failed: No space left on device"]


@pytest.fixture
def tiny_tmpfs(tmp_path: Path):
    """A 64 KiB tmpfs: a full /dev/shm in miniature (needs root for mount)."""
    folder = tmp_path / "shm"
    folder.mkdir()
    mount = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(folder)],
                           capture_output=True, text=True)
    if mount.returncode != 0:        # not root, or root without CAP_SYS_ADMIN (a container)
        pytest.skip(f"cannot mount a tmpfs here: {mount.stderr.strip() or mount.returncode}")
    try:
        yield folder
    finally:
        subprocess.run(["umount", str(folder)], capture_output=True)


def test_a_full_shm_refuses_the_log_before_the_loop(tiny_tmpfs: Path) -> None:
    """A ring only sized (ftruncate) on a full tmpfs mapped fine, and the loop's process died
    of SIGBUS when a push first touched a page the file system could not back: mid-run, with
    no zero command sent. Reserved at creation, it is a one-line LogError before the loop."""
    script = textwrap.dedent(f"""
        from eps_rt.logger import CYCLE_FIELDS, Ring
        try:
            ring = Ring({str(tiny_tmpfs / "ring")!r}, CYCLE_FIELDS, 8192, create=True)
        except OSError as error:
            print("refused:", error.strerror)
        else:
            for k in range(8192):
                ring.push(*([0] * 22))
            print("pushed")
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, f"killed by signal {-out.returncode}"
    assert out.stdout.strip() == "refused: No space left on device"
    assert not list(tiny_tmpfs.iterdir())                     # nothing left behind
    with pytest.raises(LogError, match=rf"cannot create the log ring in {tiny_tmpfs}: No "
                                       rf"space left on device"):
        LogClient(tiny_tmpfs.parent / "x.mcap", shm_dir=str(tiny_tmpfs))
    assert not list(tiny_tmpfs.iterdir())
