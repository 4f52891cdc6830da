"""eps_rt.playback by hand: which frames a log gives, what play() counts and says.

Every log here is written with the real writer (:class:`eps_rt.mcaplog.LogWriter`, or
python-can's ASC writer) with contents chosen for the test, and every frame goes out on a
python-can virtual bus. The schedule is judged on a scripted monotonic clock (``clock=``),
never on the wall clock: its readings are known, so are the offsets, stalls and progress
calls that play() must report.
"""

from __future__ import annotations

import math
import os
import uuid
from pathlib import Path

import can
import numpy as np
import pytest

from eps_rt.codec import Packer, Parser
from eps_rt.errors import BusError, ConfigError, LogError
from eps_rt.mcaplog import LogWriter, build_metadata, frame_record
from eps_rt.playback import (
    SPIN_S,
    IdFilter,
    PlaybackResult,
    load_frames,
    parse_id_filter,
    play,
)


def _log(path: Path, rx: list[dict] = (), tx: list[dict] = ()) -> Path:
    """An eps-rt log with these /can/rx and /can/tx records (log times 1 us apart)."""
    with LogWriter(path) as log:
        log.add_metadata("eps_rt", build_metadata({}, controller_name="", controller_sha256=""))
        for topic, records in (("/can/rx", rx), ("/can/tx", tx)):
            for k, record in enumerate(records):
                log.write(topic, 10**9 + 1000 * k, record)
    return path


def _channel() -> str:
    return f"playback-{uuid.uuid4().hex}"


def _play(frames: list[can.Message], **kwargs) -> tuple[list[can.Message], PlaybackResult]:
    channel = _channel()
    with can.Bus(interface="virtual", channel=channel) as rx, \
            can.Bus(interface="virtual", channel=channel) as tx:
        result = play(tx, frames, **kwargs)
        received = []
        while (msg := rx.recv(0)) is not None:
            received.append(msg)
    return received, result


class _Clock:
    """Monotonic clock [s] advancing ``step_s`` per read, plus ``jumps``: ``{read: s}`` (the
    n-th read, from 1, comes that much later: the thread did not run) and ``after``:
    ``[(reading, s)]`` (the first read at or past ``reading`` comes that much later)."""

    def __init__(self, step_s: float, jumps: dict[int, float] | None = None,
                 after: list[tuple[float, float]] | None = None) -> None:
        self.now_s, self.step_s, self.reads = 50.0, step_s, 0
        self.jumps, self.after = dict(jumps or {}), list(after or [])

    def __call__(self) -> float:
        self.reads += 1
        self.now_s += self.step_s + self.jumps.pop(self.reads, 0.0)
        for item in list(self.after):
            if self.now_s >= item[0]:
                self.now_s += item[1]
                self.after.remove(item)
        return self.now_s


def _frame(t: float, fid: int = 0x10, data: bytes = b"\x01", **kwargs) -> can.Message:
    return can.Message(timestamp=t, arbitration_id=fid, data=data,
                       is_extended_id=kwargs.pop("is_extended_id", False), **kwargs)


# ------------------------------------------------------------------------- ID filters


def test_an_id_filter_without_a_mask_compares_all_29_bits() -> None:
    """IdFilter(id) is an exact match, as parse_id_filter('id') is: a 29-bit ID with the same
    low 11 bits is another frame."""
    exact = IdFilter(0x0A4)
    assert exact.matches(0x0A4)
    assert not exact.matches(0x0A4 | 1 << 11) and not exact.matches(0x0A4 | 1 << 28)


def test_the_largest_29_bit_id_is_a_filter() -> None:
    assert parse_id_filter("1fffffff") == IdFilter(0x1FFFFFFF, 0x1FFFFFFF)
    assert parse_id_filter("0:1fffffff") == IdFilter(0, 0x1FFFFFFF)


def test_frames_pass_when_they_match_any_filter() -> None:
    """Two filters: a frame matching either is sent; the rest are counted as filtered out."""
    ids = [0x10, 0x20, 0x30, 0x10, 0x40]
    frames = [_frame(k * 1e-3, fid) for k, fid in enumerate(ids)]
    received, result = _play(frames, speed=0.0, filters=[IdFilter(0x10), IdFilter(0x30)])
    assert [m.arbitration_id for m in received] == [0x10, 0x30, 0x10]
    assert (result.sent, result.filtered_out) == (3, 2)
    assert "sent 3 frames" in result.describe() and "(2 filtered out)" in result.describe()


def test_a_filter_that_matches_nothing_sends_nothing() -> None:
    received, result = _play([_frame(0.0), _frame(0.001)], speed=1.0, filters=[IdFilter(0x7)])
    assert received == [] and (result.sent, result.filtered_out) == (0, 2)
    assert result.send_error_s.size == 0


# ------------------------------------------------------------------------- load_frames


def test_an_upper_case_mcap_suffix_is_an_mcap_log(tmp_path: Path) -> None:
    path = _log(tmp_path / "SESSION.MCAP", rx=[frame_record(1.0, 0x123, b"\1")])
    assert [(m.arbitration_id, bytes(m.data)) for m in load_frames(path)] == [(0x123, b"\1")]


def test_the_ids_at_the_ends_of_both_ranges_play(tmp_path: Path) -> None:
    """0 and 0x7FF are standard IDs, 0x1FFFFFFF an extended one: none is refused."""
    path = _log(tmp_path / "ends.mcap", rx=[
        frame_record(1.0, 0x000, b"\1"), frame_record(1.001, 0x7FF, b"\2"),
        frame_record(1.002, 0x1FFFFFFF, b"\3", extended=True)])
    frames = load_frames(path)
    assert [(m.arbitration_id, m.is_extended_id) for m in frames] == [
        (0, False), (0x7FF, False), (0x1FFFFFFF, True)]


def test_both_topics_are_merged_by_timestamp_not_by_id(tmp_path: Path) -> None:
    """IDs fall while the timestamps rise: the merge follows the timestamps."""
    path = _log(tmp_path / "merge.mcap",
                rx=[frame_record(1.000, 0x300, b"\1"), frame_record(1.002, 0x100, b"\3")],
                tx=[frame_record(1.001, 0x200, b"\2"), frame_record(1.003, 0x050, b"\4")])
    assert [m.arbitration_id for m in load_frames(path, "both")] == [0x300, 0x200, 0x100, 0x050]
    assert [m.is_rx for m in load_frames(path, "both")] == [True, False, True, False]


def test_both_topics_of_a_log_with_tx_frames_only(tmp_path: Path) -> None:
    """A log with no /can/rx message: 'both' plays its /can/tx frames."""
    path = _log(tmp_path / "tx.mcap", tx=[frame_record(1.0, 0xA4, b"\1"),
                                          frame_record(1.001, 0xA4, b"\2")])
    assert [bytes(m.data) for m in load_frames(path, "both")] == [b"\1", b"\2"]
    with pytest.raises(LogError, match=r"no frames on /can/rx$"):
        load_frames(path, "rx")


def test_frames_to_play_must_be_rx_tx_or_both(tmp_path: Path) -> None:
    path = _log(tmp_path / "rx.mcap", rx=[frame_record(1.0, 0x1, b"\1")])
    with pytest.raises(ConfigError, match="frames to play must be rx, tx or both, not 'all'"):
        load_frames(path, "all")


@pytest.mark.parametrize(("change", "message"), [
    ({"dlc": "eight"}, r"dlc"),
    # the writer writes a non-finite float as null, read back as NaN
    ({"timestamp": math.inf}, r"/can/rx message 1: timestamp nan is not a finite number"),
    ({"data": "00" * 9}, r"/can/rx message 1: 9 data bytes, more than a classic CAN frame"),
])
def test_a_forged_frame_field_is_refused_naming_the_message(tmp_path: Path, change: dict,
                                                            message: str) -> None:
    forged = {**frame_record(1.001, 0x10, b"\2"), **change}
    path = _log(tmp_path / "forged.mcap", rx=[frame_record(1.0, 0x10, b"\1"), forged])
    with pytest.raises(LogError, match=message):
        load_frames(path)


def test_an_id_that_is_a_json_boolean_is_refused(tmp_path: Path) -> None:
    """id: true (a forged log) is no frame ID, not ID 1."""
    path = _log(tmp_path / "bool.mcap", rx=[{**frame_record(1.0, 0x10, b"\1"), "id": True}])
    with pytest.raises(LogError, match=r"/can/rx message 0: id True is not an integer"):
        load_frames(path)


def test_a_record_without_the_optional_flags_is_a_classic_standard_frame(tmp_path: Path
                                                                        ) -> None:
    """Only timestamp, id and data are needed: no extended, fd, brs, error_frame,
    remote_frame or dlc field means a classic data frame with a standard ID."""
    path = _log(tmp_path / "bare.mcap", rx=[{"timestamp": 1.0, "id": 0x123, "data": "0102"}])
    (msg,) = load_frames(path)
    assert (msg.arbitration_id, bytes(msg.data), msg.timestamp) == (0x123, b"\1\2", 1.0)
    assert not (msg.is_extended_id or msg.is_fd or msg.bitrate_switch or msg.is_error_frame
                or msg.is_remote_frame)


def test_a_frame_of_a_python_can_log_no_bus_carries_is_refused(tmp_path: Path) -> None:
    """An .asc log with a standard frame of ID 0x800: refused before playing, like the same
    frame in an MCAP log."""
    asc = tmp_path / "forged.asc"
    with can.ASCWriter(str(asc)) as writer:
        writer.on_message_received(_frame(1.0, 0x123))
        writer.on_message_received(can.Message(timestamp=1.001, arbitration_id=0x800,
                                               is_extended_id=False, data=b"\2", check=False))
    with pytest.raises(LogError, match=r"forged.asc: frame 1: id 0x800 outside the 11-bit"):
        load_frames(asc)


# ------------------------------------------------------------------------- re-stamping


def _sensor_frame(t: float, **kwargs) -> can.Message:
    stale = Packer().pack("EPS_TorqueSensor", {"TorsionBarTorque": 0.5, "TorqueSensorStatus": 0},
                          counter=3)
    return can.Message(timestamp=t, arbitration_id=stale.arbitration_id, data=stale.data,
                       is_extended_id=kwargs.pop("is_extended_id", False), **kwargs)


def test_extended_and_error_frames_with_a_dbc_id_are_sent_as_logged() -> None:
    """The DBC's messages are standard frames: an extended frame or an error frame of the
    same ID is no such message and goes out unchanged. A CAN FD frame of the message is
    re-stamped and stays an FD frame."""
    frames = [_sensor_frame(0.0), _sensor_frame(0.001, is_extended_id=True),
              _sensor_frame(0.002, is_error_frame=True), _sensor_frame(0.003, is_fd=True)]
    received, result = _play(frames, speed=0.0, restamp=True)
    assert (result.restamped, result.kept_as_logged) == (2, 2)
    assert [m.is_extended_id for m in received] == [False, True, False, False]
    assert [m.is_error_frame for m in received] == [False, False, True, False]
    assert [m.is_fd for m in received] == [False, False, False, True]
    assert bytes(received[1].data) == bytes(frames[1].data)
    assert ", 2 re-stamped (2 as logged)" in result.describe()


def test_re_stamped_frames_keep_their_schedule() -> None:
    """Re-stamped frames leave at their logged offsets, as frames sent as logged do."""
    frames = [_sensor_frame(10.0), _sensor_frame(10.004), _sensor_frame(10.010)]
    clock = _Clock(1e-5)
    channel = _channel()
    sent_at: list[float] = []

    class Stamping(can.interfaces.virtual.VirtualBus):
        def send(self, msg, timeout=None):
            sent_at.append(clock.now_s)
            super().send(msg, timeout)

    with can.Bus(interface="virtual", channel=channel) as rx, Stamping(channel=channel) as tx:
        result = play(tx, frames, speed=1.0, restamp=True, clock=clock)
        decoded = [Parser().feed(rx.recv(0), 0) for _ in frames]
    assert result.restamped == 3 and all(d is not None for d in decoded)
    assert np.allclose(np.diff(sent_at), [0.004, 0.006], atol=2e-5)


def test_a_dbc_frame_of_the_wrong_length_is_sent_as_logged() -> None:
    """A frame with a DBC message's ID but not its length (the simulator's wrong_dlc fault,
    logged as received) is sent as logged: re-stamping a 2-byte EPS_TorqueSensor ended the
    playback in cantools' DecodeError, and a 6-byte one went out cut to 4 bytes (the fault
    replaced by a frame that never was on the bus)."""
    frames = [_sensor_frame(0.0),
              can.Message(timestamp=0.001, arbitration_id=0xA0, is_extended_id=False,
                          data=b"\x01\x02"),
              can.Message(timestamp=0.002, arbitration_id=0xA0, is_extended_id=False,
                          data=bytes(_sensor_frame(0.0).data) + b"\x00\x00")]
    received, result = _play(frames, speed=0.0, restamp=True)
    assert (result.restamped, result.kept_as_logged) == (1, 2)
    assert [bytes(m.data) for m in received[1:]] == [bytes(m.data) for m in frames[1:]]


# ------------------------------------------------------------------------- schedule


def test_an_infinite_speed_is_refused() -> None:
    with can.Bus(interface="virtual", channel=_channel()) as bus, \
            pytest.raises(ConfigError, match="speed factor must be >= 0, got inf"):
        play(bus, [_frame(0.0)], speed=math.inf)


def test_a_stalled_sender_is_counted_with_its_longest_stall() -> None:
    """Two stalls scripted on the clock. Frame 0 (instant t0 = first read + 10 ms): the sleep
    ends 12.5 ms after the schedule's second read, i.e. 2.52 ms after the instant (a wake-up
    stall of 2.52 + 2 ms spin = 4.52 ms since the sleep should have ended). Frame 1 (20 ms
    later): while it spins, one read comes 1.01 ms after the one before (a host stall)."""
    step = 1e-5
    t0 = 50.0 + step + 0.01
    clock = _Clock(step, jumps={3: 0.0125}, after=[(t0 + 0.019, 0.001)])
    _, result = _play([_frame(0.0), _frame(0.020)], speed=1.0, clock=clock)
    assert result.sent == 2 and result.stalls == 2
    assert result.longest_stall_s == pytest.approx(2 * step + 0.0125 - 0.01 + SPIN_S, abs=1e-9)
    assert result.send_error_s[0] == pytest.approx(3 * step + 0.0125 - 0.01, abs=1e-9)
    assert "; 2 stalls of the sender (longest 4.5 ms)" in result.describe()


def test_a_wake_up_on_time_is_no_stall() -> None:
    """The sleep ends 0.1 ms after the instant (read 3 comes 10.08 ms later): less than
    STALL_S late, no stall."""
    clock = _Clock(1e-5, jumps={3: 0.01008})
    _, result = _play([_frame(0.0)], speed=1.0, clock=clock)
    assert result.stalls == 0 and result.longest_stall_s == 0.0


def test_the_playback_takes_the_logs_time_on_its_clock() -> None:
    """Two frames 5 ms apart on a clock of 10 us per read: the playback lasts 5 ms and a
    few reads (from t0, 10 ms after its first read)."""
    _, result = _play([_frame(3.0), _frame(3.005)], speed=1.0, clock=_Clock(1e-5))
    assert result.duration_s == pytest.approx(0.005, abs=1e-4)


def test_progress_is_told_at_the_first_frame_of_each_5_s_of_playback() -> None:
    """Frames at 0, 7, 10 and 15.5 s; a clock that is always behind the schedule (100 s per
    read), so nothing sleeps. Marks at 5, 10, 15 s: told at 7 (2 sent), 10 (3), 15.5 (4)."""
    calls: list[tuple[float, float, int]] = []
    frames = [_frame(100.0 + t) for t in (0.0, 7.0, 10.0, 15.5)]
    _, result = _play(frames, speed=1.0, clock=_Clock(100.0),
                      progress=lambda *a: calls.append(a))
    assert result.sent == 4
    assert calls == [(7.0, 15.5, 2), (10.0, 15.5, 3), (15.5, 15.5, 4)]


def test_a_bus_that_refuses_a_frame_is_a_bus_error() -> None:
    bus = can.Bus(interface="virtual", channel=_channel())
    bus.shutdown()
    with pytest.raises(BusError, match=r"^bus refused frame 0 \(id 0x10\): "):
        play(bus, [_frame(0.0), _frame(0.001)], speed=0.0)


def test_the_real_time_setting_ends_with_the_playback() -> None:
    """play(realtime=True) puts the thread under SCHED_FIFO and takes it back afterwards."""
    before = os.sched_getscheduler(0)
    _, result = _play([_frame(0.0), _frame(0.001)], speed=1.0, realtime=True,
                      clock=_Clock(1e-5))
    if "sched_fifo" in result.rt_refused:
        pytest.skip(f"SCHED_FIFO refused here: {result.rt_refused['sched_fifo']}")
    assert os.sched_getscheduler(0) == before


def test_describe_gives_the_counts_and_percentiles_by_hand() -> None:
    """101 send errors of 0, -1, 2, ..., 100 us: p50 50, p99 99, max 100 us."""
    errors = np.array([(-1) ** k * k * 1e-6 for k in range(101)])
    result = PlaybackResult(sent=101, filtered_out=2, restamped=0, kept_as_logged=101,
                            send_error_s=errors, duration_s=1.5, stalls=2,
                            longest_stall_s=0.0031)
    assert result.describe() == (
        "sent 101 frames in 1.500 s (2 filtered out), 0 re-stamped (101 as logged); send vs "
        "schedule p50 50 us, p99 99 us, max 100 us; 2 stalls of the sender (longest 3.1 ms)")
