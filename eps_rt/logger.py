"""Non-blocking MCAP logging: shared-memory rings on the loop's side, a writer process.

The loop's thread only packs fixed-size binary records into rings in shared memory
(``struct.pack_into``, about a microsecond each); a separate process (``python -m
eps_rt.logger``, its own interpreter, so it never holds the loop's GIL) drains the rings,
builds the JSON records of :mod:`eps_rt.mcaplog` and writes the MCAP file with
:class:`~eps_rt.mcaplog.LogWriter` (chunks closed at least every ``flush_interval_s``).

Rings (:mod:`eps_rt.ring`: single producer, single consumer, one file in /dev/shm each,
unlinked by the writer as soon as it has mapped it, so nothing leaks whatever is killed):
when a ring is full the producer drops the record and counts it; it never waits. Extra
topics such as ``/sim/state`` carry up to 32 named floats per record.

The writer process drops the real-time policy it may inherit (SCHED_OTHER, nice 0: a niced
writer starved on a loaded machine and fell seconds behind) and leaves the loop's CPU where
the machine has CPUs to spare (3 or more).
It ignores SIGINT and SIGTERM (which reach the whole process group on Ctrl-C or a systemd
stop) and stops when the producer sets the stop flag (drain, summary and index: a complete
file) or when its parent dies (drain, complete file): a killed loop loses nothing that
reached a ring. If the writer itself is killed, the loop carries on: its records are dropped
and counted. Counted exactly: after each chunk it closes, the writer marks in each ring how
many of its records are now in the file (``Ring.set_committed``), so once the writer is found dead
(:meth:`LogClient.alive` returning False, or :meth:`LogClient.close`), every record pushed but
not committed (still in the ring, or taken out but in the chunk that died with the writer)
counts as dropped: records in the file + :attr:`LogClient.drops` = records pushed or refused.
"""

from __future__ import annotations

import base64
import contextlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from eps_rt.errors import LogError
from eps_rt.ring import (
    CYCLE_FIELDS,
    EVENT_FIELDS,
    FLAG_BRS,
    FLAG_ERR,
    FLAG_EXT,
    FLAG_FD,
    FLAG_RTR,
    FLAG_TX,
    FLOATS_FIELDS,
    FRAME_FIELDS,
    MAX_FLOATS,
    STATE_NAMES,
    Ring,
)


def _attachment(name: str, media_type: str, content: str | bytes) -> dict[str, str]:
    if isinstance(content, bytes | bytearray):
        return {"name": name, "media_type": media_type,
                "b64": base64.b64encode(bytes(content)).decode()}
    return {"name": name, "media_type": media_type, "path": str(content)}


RINGS = ("cycles", "frames", "events", "floats")
_RING_FIELDS = {"cycles": CYCLE_FIELDS, "frames": FRAME_FIELDS, "events": EVENT_FIELDS,
                "floats": FLOATS_FIELDS}


class LogClient:
    """The loop's side: start the writer process, push records, stop.

    Parameters
    ----------
    path : str or Path
        MCAP file to write.
    metadata : mapping str -> str
        The ``eps_rt`` metadata record (:func:`eps_rt.mcaplog.build_metadata`).
    attachments : sequence of (name, media type, file path or bytes)
        Files the writer attaches (paths are read by the writer process, not the loop).
    extra_topics : mapping topic -> field names
        Float topics written with :meth:`floats` (e.g. ``{"/sim/state": ["t", "torque_nm"]}``).
    ring_cycles, ring_frames : int
        Ring capacities [records]; events and floats rings get ``ring_cycles``.
    compression, flush_interval_s :
        Passed to :class:`~eps_rt.mcaplog.LogWriter`.
    avoid_cpu : int, optional
        The loop's CPU, which the writer leaves.
    start_timeout_s : float
        How long to wait for the writer to create the file.
    shm_dir : str, optional
        Folder of the ring files (default /dev/shm, or the temporary folder without it).

    Raises
    ------
    LogError
        The writer could not start or create the file (reported before the loop starts).
    """

    def __init__(self, path: str | Path, metadata: Mapping[str, str] | None = None, *,
                 attachments: Sequence[tuple[str, str, str | bytes]] = (),
                 extra_topics: Mapping[str, Sequence[str]] | None = None,
                 ring_cycles: int = 8192, ring_frames: int = 32768,
                 compression: str = "zstd", flush_interval_s: float = 0.5,
                 avoid_cpu: int | None = None, start_timeout_s: float = 30.0,
                 shm_dir: str | None = None) -> None:
        self.path = str(path)
        self.extra_topics = {t: list(f) for t, f in (extra_topics or {}).items()}
        for topic, names in self.extra_topics.items():
            if len(names) > MAX_FLOATS:
                raise LogError(f"extra topic {topic}: {len(names)} fields, at most {MAX_FLOATS}")
        self._topic_index = {t: i for i, t in enumerate(self.extra_topics)}
        if shm_dir is None:
            shm_dir = "/dev/shm" if os.path.isdir("/dev/shm") else tempfile.gettempdir()
        stem = f"eps-rt-log-{os.getpid()}-{time.monotonic_ns()}"
        caps = {"cycles": ring_cycles, "frames": ring_frames, "events": 1024,
                "floats": ring_cycles}
        self.rings: dict[str, Ring] = {}
        try:
            for name in RINGS:
                self.rings[name] = Ring(os.path.join(shm_dir, f"{stem}-{name}"),
                                        _RING_FIELDS[name], caps[name], create=True)
        except OSError as error:
            self._unlink()
            raise LogError(f"cannot create the log ring in {shm_dir}: {error.strerror}") from error
        except LogError:                      # a fenced ring without libatomic (eps_rt.ring)
            self._unlink()
            raise
        rings = {n: [r.path, r.capacity] for n, r in self.rings.items()}
        spec = {"path": self.path, "rings": rings,
                "metadata": dict(metadata or {}),
                "attachments": [_attachment(*a) for a in attachments],
                "extra_topics": self.extra_topics, "compression": compression,
                "flush_interval_s": flush_interval_s, "avoid_cpu": avoid_cpu,
                "parent_pid": os.getpid()}
        try:
            self.process = subprocess.Popen(
                [sys.executable, "-m", "eps_rt.logger"], stdin=subprocess.PIPE,
                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, close_fds=True)
        except OSError as error:          # e.g. a venv under /root run as another user
            self._unlink()
            raise LogError(f"cannot start the log writer ({sys.executable} -m eps_rt.logger): "
                           f"{error.strerror or error}") from None
        try:
            self.process.stdin.write(json.dumps(spec))
            self.process.stdin.close()
            line = self._readline(start_timeout_s)
        except BaseException:
            # interrupted while the writer starts (SIGINT, or SIGTERM in eps-rt run's
            # start-up): no writer outlives the start that was given up (one blocked on
            # opening its file stayed behind, reparented to init), no ring file either
            self.process.kill()
            self.process.wait()
            self._unlink()
            raise
        if line.strip() != "ready":
            self.process.kill()
            err = self.process.stderr.read().strip().splitlines()
            self.process.wait()
            self._unlink()
            reason = err[-1] if err else line.strip() or "no answer"
            reason = reason.removeprefix("error: ")      # the writer's own one-line error
            raise LogError(f"log writer for {self.path} did not start: {reason}")
        self._cycles = self.rings["cycles"]
        self._frames = self.rings["frames"]
        self._events = self.rings["events"]
        self._floats = self.rings["floats"]
        self._closed = False
        self._dead = False

    def _readline(self, timeout_s: float) -> str:
        import selectors

        sel = selectors.DefaultSelector()
        sel.register(self.process.stdout, selectors.EVENT_READ)
        try:
            if not sel.select(timeout_s):
                return ""
            return self.process.stdout.readline()
        finally:
            sel.close()

    def _unlink(self) -> None:
        for ring in self.rings.values():
            with contextlib.suppress(FileNotFoundError):
                os.unlink(ring.path)

    # hot path -----------------------------------------------------------------------------
    def cycle(self, *values: Any) -> bool:
        """Push one ``/eps/cycle`` record, values in :data:`CYCLE_FIELDS` order."""
        return self._cycles.push(*values)

    def frame(self, log_time_ns: int, msg: Any, tx: bool) -> bool:
        """Push one received (``tx=False``) or sent frame (a ``can.Message``)."""
        flags = ((FLAG_TX if tx else 0) | (FLAG_EXT if msg.is_extended_id else 0)
                 | (FLAG_FD if msg.is_fd else 0) | (FLAG_BRS if msg.bitrate_switch else 0)
                 | (FLAG_ERR if msg.is_error_frame else 0)
                 | (FLAG_RTR if msg.is_remote_frame else 0))
        data = bytes(msg.data)[:64]     # a CAN FD frame's most; struct would raise past 255
        return self._frames.push(log_time_ns, msg.timestamp or 0.0,
                                 msg.arbitration_id & 0xFFFFFFFF, flags, msg.dlc & 0xFF,
                                 len(data), 0, data)

    def event(self, log_time_ns: int, t_s: float, cycle: int, kind: str, detail: str,
              state: str = "") -> bool:
        """Push one ``/eps/event`` record."""
        return self._events.push(log_time_ns, t_s, cycle, kind.encode()[:16],
                                 state.encode()[:16], detail.encode()[:200])

    def floats(self, topic: str, log_time_ns: int, values: Sequence[float]) -> bool:
        """Push one record of an extra topic, values in the order of its field names."""
        n = len(values)
        padded = list(values) + [0.0] * (MAX_FLOATS - n)
        return self._floats.push(log_time_ns, self._topic_index[topic], n, 0, *padded)

    @property
    def drops(self) -> int:
        """Records dropped: refused by a full ring (the writer behind), and, once the writer
        is known to be dead, every record it had not committed to a closed chunk."""
        refused = sum(r.drops for r in self.rings.values())
        if self._dead:
            refused += sum(r.pushed - r.committed for r in self.rings.values())
        return refused

    @property
    def committed(self) -> int:
        """Records the writer has put in closed chunks of the file (what a SIGKILL keeps)."""
        return sum(r.committed for r in self.rings.values())

    @property
    def written(self) -> int:
        """Records the writer has taken out of the rings."""
        return sum(r.written for r in self.rings.values())

    def alive(self) -> bool:
        """The writer process is running (one waitpid(WNOHANG)); from its death on,
        :attr:`drops` counts the records it never wrote."""
        running = self.process.poll() is None
        if not running and self.process.returncode != 0:
            self._dead = True
        return running

    def close(self, timeout_s: float = 30.0) -> int:
        """Stop the writer: it drains the rings and writes summary and index.

        Returns
        -------
        int
            The writer's exit code (0: complete file; negative: killed by that signal).
        """
        if self._closed:
            return self.process.returncode
        self._closed = True
        for ring in self.rings.values():
            ring.request_stop()
        try:
            self.process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
        if self.process.returncode != 0:
            self._dead = True
        self._unlink()
        for ring in self.rings.values():
            ring.close()
        return self.process.returncode

    def error_output(self) -> str:
        """The writer's stderr (after :meth:`close`)."""
        try:
            return self.process.stderr.read()
        except (ValueError, OSError):
            return ""


def open_log(config: Any, artifact: Any, path: str, *,
             extra_topics: dict[str, list[str]] | None = None, avoid_cpu: int | None = None,
             extra_metadata: dict[str, str] | None = None) -> Any:
    """Start the logger process for a service run: metadata ``eps_rt`` and attachments.

    The metadata holds the whole config (limits, rate, ramp time, ...), the controller's name
    and sha256 and the DBC's sha256; the artifact's bytes and the DBC are attached, so a log
    is re-executable on its own (``eps-rt replay``).

    Raises
    ------
    LogError
        The writer process could not start or create ``path``.
    """
    from eps_rt import mcaplog
    from eps_rt.resources import dbc_path

    dbc = config["service.dbc"] or str(dbc_path())
    from eps_rt.executor import BEHAVIOUR_VERSION

    metadata = mcaplog.build_metadata(
        config.as_dict(), controller_name=artifact.name, controller_sha256=artifact.sha256,
        dbc_sha256=mcaplog.sha256_file(dbc), executor_behaviour=BEHAVIOUR_VERSION,
        extra={"controller.source": artifact.source, **(extra_metadata or {})})
    return LogClient(path, metadata, attachments=[
        (mcaplog.ATTACHMENT_CONTROLLER, "application/json", artifact.raw),
        (mcaplog.ATTACHMENT_DBC, "text/plain", dbc)],
        extra_topics=extra_topics, ring_cycles=config["log.ring_cycles"],
        ring_frames=config["log.ring_frames"], compression=config["log.compression"],
        flush_interval_s=config["log.flush_interval_s"], avoid_cpu=avoid_cpu)


# writer process -------------------------------------------------------------------------

def _frame_records(rows: np.ndarray) -> list[tuple[int, str, dict]]:
    if rows.size == 0:
        return []
    payload = np.ascontiguousarray(rows["data"]).tobytes()     # one copy, sliced per row
    width = rows["data"].shape[1]
    out = []
    for i, (t_ns, stamp, frame_id, flags, dlc, n) in enumerate(zip(
            rows["log_time_ns"].tolist(), rows["timestamp"].tolist(), rows["id"].tolist(),
            rows["flags"].tolist(), rows["dlc"].tolist(), rows["length"].tolist(),
            strict=True)):
        start = i * width
        out.append((t_ns, "/can/tx" if flags & FLAG_TX else "/can/rx", {
            "timestamp": stamp, "id": frame_id, "extended": bool(flags & FLAG_EXT),
            "fd": bool(flags & FLAG_FD), "brs": bool(flags & FLAG_BRS),
            "error_frame": bool(flags & FLAG_ERR), "remote_frame": bool(flags & FLAG_RTR),
            "dlc": dlc, "data": payload[start:start + min(n, width)].hex()}))
    return out


def _nullable(x: float) -> float | None:
    return x if x == x and abs(x) != float("inf") else None


def _age(a: int) -> int | None:
    return None if a < 0 else a


def _cycle_records(rows: np.ndarray) -> list[tuple[int, str, dict]]:
    out = []
    for r in rows.tolist():   # tuples in CYCLE_FIELDS order, Python floats (exact doubles)
        (t_ns, cycle, t, late, comp, ref, torque, vel, a_t, a_v, a_r, in_f, rej, ref_ok,
         active, state, _, u_c, u, faults, overruns, drops) = r
        out.append((t_ns, "/eps/cycle", {
            "cycle": cycle, "t": t, "lateness_us": late, "compute_us": comp,
            "torque_ref_nm": _nullable(ref), "torque_nm": _nullable(torque),
            "rotor_velocity_radps": _nullable(vel), "torque_age_ticks": _age(a_t),
            "velocity_age_ticks": _age(a_v), "reference_age_ticks": _age(a_r),
            "reference_valid": bool(ref_ok), "input_faults": in_f, "rx_rejected": rej,
            "controller_torque_nm": _nullable(u_c), "motor_torque_cmd_nm": u,
            "control_active": bool(active),
            "state": STATE_NAMES[state] if state < len(STATE_NAMES) else str(state),
            "faults": faults, "overruns": overruns, "log_drops": drops}))
    return out


def _event_records(rows: np.ndarray) -> list[tuple[int, str, dict]]:
    def text(b: bytes) -> str:
        return bytes(b).rstrip(b"\0").decode("utf-8", "replace")

    return [(int(r["log_time_ns"]), "/eps/event",
             {"t": float(r["t"]), "cycle": int(r["cycle"]), "kind": text(r["kind"]),
              "detail": text(r["detail"]), "state": text(r["state"])}) for r in rows]


def _float_records(rows: np.ndarray, topics: list[tuple[str, list[str]]]
                   ) -> list[tuple[int, str, dict]]:
    out = []
    for r in rows:
        topic, names = topics[int(r["topic"])]
        values = r["values"][: int(r["count"])].tolist()
        out.append((int(r["log_time_ns"]), topic, dict(zip(names, values, strict=False))))
    return out


def _lower_priority(avoid_cpu: int | None) -> None:
    """SCHED_OTHER; off the loop's CPU when at least two others remain.

    On a 2-CPU machine the one other CPU also carries the ECU simulator (or the CAN IRQ
    thread); there the writer may use the loop's CPU too, where the loop (SCHED_FIFO)
    preempts it at once whenever it wakes: measured, a writer confined to the other CPU fell
    behind and dropped records under load.
    """
    with contextlib.suppress(OSError):
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    if avoid_cpu is not None:
        allowed = os.sched_getaffinity(0) - {avoid_cpu}
        if len(allowed) >= 2:
            with contextlib.suppress(OSError):
                os.sched_setaffinity(0, allowed)


def writer_main(spec: Mapping[str, Any]) -> int:
    """The writer process: rings -> JSON -> MCAP until stopped or orphaned."""
    from eps_rt import mcaplog

    # SIGINT/SIGTERM reach the whole process group (Ctrl-C, systemd stop, kill -TERM -PGID),
    # SIGHUP too (the terminal or ssh session closed): the writer outlives them and finishes
    # the file when the loop says so or dies.
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(sig, signal.SIG_IGN)
    _lower_priority(spec.get("avoid_cpu"))
    rings = {name: Ring(path, _RING_FIELDS[name], capacity, create=False)
             for name, (path, capacity) in spec["rings"].items()}
    for ring in rings.values():                  # mapped: the names are no longer needed
        with contextlib.suppress(FileNotFoundError):
            os.unlink(ring.path)
    extra = list(spec["extra_topics"].items())
    # the service's channels, and the extra ones it writes (the demo's /sim/state); an
    # empty /sim/state channel in every run's log showed up as a topic in Foxglove
    topics = mcaplog.topics_of(mcaplog.SERVICE_TOPICS)
    for topic, _ in extra:
        topics.setdefault(topic, mcaplog.SIM_STATE_SCHEMA)
    done = dict.fromkeys(RINGS, 0)      # records of each ring handed to the MCAP writer

    def commit() -> None:               # a chunk was closed: those records are in the file
        for name, ring in rings.items():
            ring.set_committed(done[name])

    writer = mcaplog.LogWriter(spec["path"], topics, compression=spec["compression"],
                               flush_interval_s=spec["flush_interval_s"], on_flush=commit)
    if spec["metadata"]:
        writer.add_metadata(mcaplog.METADATA_NAME, spec["metadata"])
    for item in spec["attachments"]:
        if "b64" in item:
            writer.add_attachment(item["name"], item["media_type"], base64.b64decode(item["b64"]))
        else:
            writer.attach_file(item["name"], item["path"], item["media_type"])
    writer.flush()
    print("ready", flush=True)
    parent = spec["parent_pid"]
    encode = mcaplog.encode_record
    ring_of = {mcaplog.TOPIC_CAN_RX: "frames", mcaplog.TOPIC_CAN_TX: "frames",
               mcaplog.TOPIC_CYCLE: "cycles", mcaplog.TOPIC_EVENT: "events"}
    while True:
        stop = rings["cycles"].stop_requested() or os.getppid() != parent
        batch = (_frame_records(rings["frames"].pop_all())
                 + _cycle_records(rings["cycles"].pop_all())
                 + _event_records(rings["events"].pop_all())
                 + _float_records(rings["floats"].pop_all(), extra))
        batch.sort(key=lambda item: item[0])
        for t_ns, topic, record in batch:
            done[ring_of.get(topic, "floats")] += 1   # before: the write may close the chunk
            writer.write_encoded(topic, t_ns, encode(record))
        writer.poll()
        if stop:
            break
        if not batch:
            time.sleep(0.005)
    # the loop's drop counts, final now that it asked to stop: a log of frames and events
    # only (eps-rt hil) has no per-cycle log_drops field to show them
    writer.add_metadata(mcaplog.DROPS_METADATA_NAME,
                        {name: str(ring.producer_drops) for name, ring in rings.items()})
    writer.close()
    return 0


def main() -> int:
    """Entry of ``python -m eps_rt.logger`` (spec as JSON on stdin)."""
    try:
        spec = json.loads(sys.stdin.read())
        return writer_main(spec)
    except LogError as error:
        print(f"error: {error}", file=sys.stderr, flush=True)
        return 1
    except OSError as error:    # the disk full or gone while writing: one line, not a trace
        print(f"error: writing the log failed: {error.strerror or error}", file=sys.stderr,
              flush=True)
        return 1


if __name__ == "__main__":
    sys.exit(main())
