"""Logged frames back onto a CAN bus with their original timing (like can-utils' canplayer).

Frames come from an eps-rt MCAP log (``/can/rx``, ``/can/tx`` or both, merged by timestamp)
or from any log python-can reads (.asc, .blf, .csv, candump .log, .trc). Frame ``k`` is sent
at ``t0 + (timestamp_k - timestamp_0) / speed`` on the monotonic clock, by a sleep that wakes
two milliseconds early and a spin to the instant, so a frame leaves within tens of
microseconds of its schedule on an idle PC. Counters and CRCs are sent as logged (a replay
shows exactly what was on the bus, E2E errors included); ``restamp=True`` re-encodes every frame
of a DBC message through :class:`eps_rt.codec.Packer`, which fills fresh rolling counters and
CRCs, for a receiver that must accept the replayed stream after its own restart.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from eps_rt.errors import BusError, ConfigError, LogError

#: How early the sleep wakes before a frame's instant; the rest is spun [s].
SPIN_S = 0.002
#: Under SCHED_FIFO (``realtime=True``) the spin is at most this share of the gap since the
#: previous frame's instant: with frames closer than ``SPIN_S`` (a 1 kHz log has two every
#: millisecond) the thread would never sleep, and the kernel throttles a real-time thread
#: that does not (``sched_rt_runtime_us``: 950 ms of every second by default; 30-50 ms
#: stalls once a second were measured here with a 2 ms spin).
SPIN_RT_SHARE = 0.5
#: SCHED_FIFO priority of the sender (``realtime=True``): below ``eps-rt run``'s default 49.
PLAYBACK_PRIORITY = 40
#: A gap between two clock reads of the spin loop longer than this, or a wake-up this long
#: after the frame's instant, is a stall [s]: the thread was not running (another real-time
#: task, or the hypervisor took the vCPU).
STALL_S = 0.0002


@dataclass(frozen=True)
class IdFilter:
    """Pass a frame when ``(frame_id & mask) == (can_id & mask)`` (python-can's can_filters)."""

    can_id: int
    mask: int = 0x1FFFFFFF

    def matches(self, frame_id: int) -> bool:
        return (frame_id & self.mask) == (self.can_id & self.mask)


def parse_id_filter(text: str) -> IdFilter:
    """``ID`` or ``ID:MASK`` in hex (``0x`` optional, as candump's filters); ConfigError if bad."""
    head, _, tail = text.partition(":")
    try:
        can_id = int(head, 16)
        mask = int(tail, 16) if tail else 0x1FFFFFFF
    except ValueError:
        raise ConfigError(f"bad ID filter {text!r} (expected hex ID or ID:MASK, "
                          f"e.g. 0a4 or 0a0:7f0)") from None
    if not (0 <= can_id <= 0x1FFFFFFF and 0 <= mask <= 0x1FFFFFFF):
        raise ConfigError(f"ID filter {text!r} outside the 29-bit range")
    return IdFilter(can_id, mask)


def load_frames(path: str | Path, which: str = "rx",
                progress: Callable[[int, int], None] | None = None) -> list[Any]:
    """The frames to play, as ``can.Message`` sorted by timestamp (stable).

    Parameters
    ----------
    path : str or Path
        An eps-rt ``.mcap`` log, or a python-can readable log (.asc, .blf, .csv, .log, .trc).
    which : {"rx", "tx", "both"}
        For MCAP logs: the topics to play (``/can/rx``, ``/can/tx``, both merged).
        Ignored for other formats (they hold one stream).
    progress : callable(bytes_read, file_bytes), optional
        For MCAP logs: told every few seconds while the log is read.

    Raises
    ------
    LogError
        Unreadable log, or one without frames on the chosen topics.
    """
    import can

    path = Path(path)
    if which not in ("rx", "tx", "both"):
        raise ConfigError(f"frames to play must be rx, tx or both, not {which!r}")
    if path.suffix.lower() != ".mcap":
        from eps_rt.convert import read_foreign_frames

        frames = list(read_foreign_frames(path))
        for k, msg in enumerate(frames):
            _check_frame(msg, f"{path}: frame {k}")
    else:
        from eps_rt.logread import frame_payload, read_log
        from eps_rt.mcaplog import TOPIC_CAN_RX, TOPIC_CAN_TX

        topics = {"rx": [TOPIC_CAN_RX], "tx": [TOPIC_CAN_TX],
                  "both": [TOPIC_CAN_RX, TOPIC_CAN_TX]}[which]
        log = read_log(path, topics, progress=progress)
        frames = []
        for topic in topics:
            if not log.has(topic):
                continue
            table = log.table(topic)
            n = len(table)

            def col(name: str, default: Any, table: Any = table, n: int = n) -> list[Any]:
                return table[name].tolist() if name in table else [default] * n

            for name in ("timestamp", "id", "data"):  # a frame without them is no frame
                table[name]
            table.check_numeric(("timestamp", "id", "dlc"), str(path))
            for k, (ts, fid, ext, fd, brs, err, rtr, dlc, data) in enumerate(zip(
                    col("timestamp", 0.0), col("id", 0), col("extended", False),
                    col("fd", False), col("brs", False), col("error_frame", False),
                    col("remote_frame", False), col("dlc", 0), col("data", ""), strict=True)):
                where = f"{path}: {topic} message {k}"
                payload = frame_payload(data, where)
                msg = can.Message(
                    timestamp=ts, arbitration_id=fid, is_extended_id=ext, is_fd=fd,
                    bitrate_switch=brs, is_error_frame=err, is_remote_frame=rtr, dlc=dlc,
                    data=payload, check=False, is_rx=topic == TOPIC_CAN_RX)
                _check_frame(msg, where)
                frames.append(msg)
        if not frames:
            raise LogError(f"{path}: no frames on {' or '.join(topics)}")
    frames.sort(key=lambda m: m.timestamp)
    return frames


def _check_frame(msg: Any, where: str) -> None:
    """Refuse a logged frame no bus can carry (a forged or corrupted log), before sending."""
    fid = msg.arbitration_id
    if isinstance(fid, bool) or not isinstance(fid, int):
        raise LogError(f"{where}: id {fid!r} is not an integer")
    id_max = 0x1FFFFFFF if msg.is_extended_id else 0x7FF
    if not 0 <= fid <= id_max:
        raise LogError(f"{where}: id 0x{fid:x} outside the {'29' if msg.is_extended_id else '11'}"
                       f"-bit range")
    if not (isinstance(msg.timestamp, int | float) and math.isfinite(msg.timestamp)):
        raise LogError(f"{where}: timestamp {msg.timestamp!r} is not a finite number")
    if len(msg.data) > (64 if msg.is_fd else 8):
        raise LogError(f"{where}: {len(msg.data)} data bytes, more than a "
                       f"{'CAN FD' if msg.is_fd else 'classic CAN'} frame carries")


@dataclass
class PlaybackResult:
    """What a playback did.

    Attributes
    ----------
    rt_refused : dict of str to str
        Real-time settings the OS refused (``realtime=True``).
    stalls, longest_stall_s : int, float
        Times the sender did not run for more than :data:`STALL_S` (while spinning, or
        waking up after the instant), and the longest [s]; on a VM these are the
        hypervisor's, and no setting inside the guest avoids them.
    sent, filtered_out : int
        Frames sent; frames the ID filter dropped.
    restamped, kept_as_logged : int
        With ``restamp``: frames re-encoded by the Packer; frames sent unchanged (no DBC
        message, extended or error frames, a payload not of the DBC message's length, or
        values the Packer refuses).
    send_error_s : ndarray, shape (sent,)
        Actual minus scheduled send instant of each frame [s] (monotonic clock); empty for
        speed 0 (back to back: no schedule).
    duration_s : float
        Wall time of the playback [s].
    """

    sent: int = 0
    filtered_out: int = 0
    restamped: int = 0
    kept_as_logged: int = 0
    send_error_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    duration_s: float = 0.0
    rt_refused: dict[str, str] = field(default_factory=dict)
    stalls: int = 0
    longest_stall_s: float = 0.0

    def describe(self) -> str:
        """One line: counts and the schedule error."""
        err = np.abs(self.send_error_s) * 1e6
        timing = (f"; send vs schedule p50 {np.percentile(err, 50):.0f} us, "
                  f"p99 {np.percentile(err, 99):.0f} us, max {err.max():.0f} us"
                  if err.size else "")
        stamp = (f", {self.restamped} re-stamped ({self.kept_as_logged} as logged)"
                 if self.restamped or self.kept_as_logged else "")
        stalls = (f"; {self.stalls} stalls of the sender (longest "
                  f"{self.longest_stall_s * 1e3:.1f} ms)" if self.stalls else "")
        return (f"sent {self.sent} frames in {self.duration_s:.3f} s "
                f"({self.filtered_out} filtered out){stamp}{timing}{stalls}")


class _Restamper:
    """Re-encode frames of DBC messages through the Packer (fresh counters and CRCs)."""

    def __init__(self) -> None:
        from eps_rt.codec import COUNTER_SIGNAL, CRC_SIGNAL, Packer, load_dbc

        db = load_dbc()
        self._packer = Packer(db)
        self._skip = (COUNTER_SIGNAL, CRC_SIGNAL)
        self._by_id = {m.frame_id: m for m in db.messages if not m.is_extended_frame}

    def __call__(self, msg: Any) -> Any | None:
        """The re-stamped copy of ``msg``, or None to send it as logged."""
        import can

        from eps_rt.errors import CodecError

        spec = None if msg.is_extended_id or msg.is_error_frame else self._by_id.get(
            msg.arbitration_id)
        if spec is None or len(msg.data) != spec.length:
            # not the DBC's message, or not its length (a wrong-DLC fault or a remote frame,
            # as logged): cantools refuses a short payload and cuts a long one to the DBC's
            return None
        try:
            decoded = spec.decode(bytes(msg.data), decode_choices=False, scaling=True)
            values = {k: v for k, v in decoded.items() if k not in self._skip}
            frame_id, data = self._packer.pack_data(spec.name, values)
        except (CodecError, ValueError, KeyError, IndexError):
            return None
        return can.Message(timestamp=msg.timestamp, arbitration_id=frame_id,
                           is_extended_id=False, is_fd=msg.is_fd, data=data, check=False)


def play(bus: Any, frames: Sequence[Any], *, speed: float = 1.0,
         filters: Sequence[IdFilter] = (), restamp: bool = False,
         progress: Callable[[float, float, int], None] | None = None,
         realtime: bool = False,
         clock: Callable[[], float] = time.perf_counter) -> PlaybackResult:
    """Send ``frames`` on ``bus`` with their original spacing.

    Parameters
    ----------
    bus : can.BusABC
        An open python-can bus (not closed here).
    frames : sequence of can.Message
        Sorted by timestamp (:func:`load_frames`).
    speed : float
        Time scale: 2 plays twice as fast, 0.5 at half speed; 0 sends back to back.
    filters : sequence of IdFilter
        Send only frames matching one of them (all frames when empty).
    restamp : bool
        Re-encode DBC frames with fresh AliveCounters and CRCs (see the module docstring).
    progress : callable(played_s, total_s, sent), optional
        Called about every 5 s of playback.
    realtime : bool
        Send from a real-time thread (:class:`eps_rt.rt.RealTime`: SCHED_FIFO at
        :data:`PLAYBACK_PRIORITY`, not pinned, mlockall, 1 ns timer slack, gc frozen; the
        spin at most :data:`SPIN_RT_SHARE` of each gap between frames, so it sleeps);
        settings the OS refuses are skipped and listed in ``PlaybackResult.rt_refused``. On a
        loaded PC this is what keeps frames within a millisecond of their instants.
    clock : callable returning s
        Monotonic clock of the schedule.

    Raises
    ------
    ConfigError
        For a negative or non-finite speed.
    BusError
        When the bus refuses a frame.
    """
    import can

    if not (speed >= 0.0 and np.isfinite(speed)):
        raise ConfigError(f"speed factor must be >= 0, got {speed!r}")
    result = PlaybackResult()
    chosen = [m for m in frames if not filters or any(f.matches(m.arbitration_id)
                                                      for f in filters)]
    result.filtered_out = len(frames) - len(chosen)
    if restamp:
        stamp = _Restamper()
        out = []
        for m in chosen:
            new = stamp(m)
            result.restamped += new is not None
            result.kept_as_logged += new is None
            out.append(m if new is None else new)
        chosen = out
    if not chosen:
        return result
    ts0 = chosen[0].timestamp
    offsets = [(m.timestamp - ts0) / speed if speed > 0 else 0.0 for m in chosen]
    errors = np.zeros(len(chosen))
    total_s = offsets[-1]
    sleep, send = time.sleep, bus.send
    rt = None
    if realtime:
        from eps_rt.rt import RealTime, RtConfig

        # Below the service's loop (49) and the IRQ threads (50), so a playback on the bench
        # PC never delays either; not pinned, so the RT scheduler finds it a free CPU.
        rt = RealTime(RtConfig(priority=PLAYBACK_PRIORITY, cpu=-2))
        rt.apply_process()
        rt.enter_loop()
        result.rt_refused = dict(rt.refused)
    fifo = rt is not None and "sched_fifo" in rt.applied
    t0 = clock() + 0.01
    previous = -math.inf          # the first frame gets the whole SPIN_S
    next_report = 5.0
    k, msg = 0, chosen[0]
    try:
        for k, (msg, offset) in enumerate(zip(chosen, offsets, strict=True)):
            deadline = t0 + offset
            spin_s = min(SPIN_S, SPIN_RT_SHARE * (offset - previous)) if fifo else SPIN_S
            previous = offset
            remaining = deadline - clock()
            if remaining > spin_s:
                sleep(remaining - spin_s)
                now = clock()
                if now - deadline > STALL_S:   # woke up after the instant: not scheduled
                    result.stalls += 1
                    result.longest_stall_s = max(result.longest_stall_s,
                                                 now - (deadline - spin_s))
            now = clock()
            while now < deadline:
                before, now = now, clock()
                if now - before > STALL_S:   # the thread did not run: a host (vCPU) stall
                    result.stalls += 1
                    result.longest_stall_s = max(result.longest_stall_s, now - before)
            send(msg)
            errors[k] = now - deadline
            if progress is not None and offset >= next_report:
                progress(offset, total_s, k + 1)
                next_report += 5.0
    except can.CanError as error:
        raise BusError(f"bus refused frame {k} (id 0x{msg.arbitration_id:x}): {error}") from error
    finally:
        if rt is not None:
            rt.restore()
    result.sent = len(chosen)
    # back to back (speed 0) there is no schedule: the "errors" would be the time since start
    result.send_error_s = errors if speed > 0 else np.zeros(0)
    result.duration_s = clock() - t0
    return result
