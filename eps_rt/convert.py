"""Logs of other CAN tools (python-can's .asc, .blf, .csv, candump .log, .trc) into MCAP.

The frames go onto ``/can/rx`` of an eps-rt MCAP log (the same topic and schema the service
writes), with the source's own timestamps as ``timestamp`` and as MCAP log time, so sessions
recorded with Vector tools, candump or python-can's ``can.logger`` open in Foxglove and in
``eps-rt report``/``eps-rt replay --to-bus`` like the service's own logs. Reading is python-can's
``can.LogReader`` (the suffix picks the format; ``.gz`` compressed files too).

python-can's readers pass over what they do not understand without a word (an ``.asc``
statistics or chip-status line, a ``.trc`` error-frame or status line, a ``.blf`` object of
another type, the first line of a ``.csv``, taken for its header), so a conversion counts the
lines (``.blf``: objects) that stand for a frame (:func:`frame_lines`) and reports those that
gave none as ``skipped``.
"""

from __future__ import annotations

import contextlib
import gzip
import locale
import math
import re
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from eps_rt.errors import SPECIAL_FILE, LogError, is_special_file

#: Input suffixes ``can.LogReader`` reads without optional packages.
SUFFIXES = (".asc", ".blf", ".csv", ".log", ".trc")


@dataclass(frozen=True)
class ConvertResult:
    """What a conversion wrote.

    Attributes
    ----------
    source, output : Path
    frames : int
        Frames written to ``topic``.
    error_frames : int
        Of those, error frames.
    first_timestamp_s, last_timestamp_s : float
        Timestamp span of the source [s] (NaN when empty).
    skipped : int or None
        Lines (``.blf``: objects) of the source that stand for a frame (:func:`frame_lines`)
        but gave none: python-can's reader passed over them. None when not known (a ``.blf``
        whose header counts no objects or fewer than were read, as a killed recording's).
    topic : str
        ``/can/rx`` or ``/can/tx``.
    truncated : tuple of int, optional
        ``(bytes, header_bytes)`` of a ``.blf`` shorter than the file size its header gives
        (:func:`blf_truncation`): the objects after ``bytes`` are lost, and the header's
        object count, which includes them, says nothing about skipped ones.
    """

    source: Path
    output: Path
    frames: int
    error_frames: int
    first_timestamp_s: float
    last_timestamp_s: float
    skipped: int | None = None
    topic: str = "/can/rx"
    truncated: tuple[int, int] | None = None

    @property
    def duration_s(self) -> float:
        """Timestamp span of the frames [s] (0 when fewer than two)."""
        if self.frames < 2:
            return 0.0
        return self.last_timestamp_s - self.first_timestamp_s

    def summary_line(self) -> str:
        """The one-line summary of ``eps-rt convert``: frames, error frames, span, skipped."""
        unit = "objects" if _suffix(self.source) == ".blf" else "lines"
        reader = f"the {_suffix(self.source)} reader"
        skipped = (f"{self.skipped} {unit} skipped by {reader}" if self.skipped is not None
                   else f"skipped {unit} not known")
        if self.truncated is not None:
            have, header = self.truncated
            skipped = (f"the file is truncated ({have} of the {header} bytes its header "
                       f"gives): the {unit} after byte {have} are lost")
        return (f"{self.output}: {self.frames} frames on {self.topic} ({self.error_frames} error "
                f"frames), {self.duration_s:.3f} s; {skipped}")


def _suffix(path: Path) -> str:
    suffixes = [s.lower() for s in path.suffixes]
    if suffixes and suffixes[-1] == ".gz":
        suffixes = suffixes[:-1]
    return suffixes[-1] if suffixes else ""


#: The lines of an ``.asc`` file that are its structure, not events: comments, the header
#: (date, base, internal events), the trigger block's begin and end, start of measurement.
_ASC_STRUCTURE = re.compile(
    r"//|date\s|base\s+(hex|dec)\b|(no\s+)?internal\s+events\s+logged|begin\s+triggerblock"
    r"|end\s+triggerblock|\d+\.\d+\s+start\s+of\s+measurement", re.IGNORECASE)


def _is_csv_row(line: str) -> bool:
    """Whether a line is a python-can ``.csv`` data row (seven fields, a number first)."""
    fields = line.split(",")
    if len(fields) != 7:
        return False
    try:
        float(fields[0])
    except ValueError:
        return False
    return True


def frame_lines(source: str | Path) -> int | None:
    """The lines (``.blf``: objects) of a log that each stand for one frame.

    What python-can's reader of each format passes over without a frame and without an error
    (read from its sources, python-can 4.6), and so what this counts:

    - ``.log`` (candump): the non-empty lines; the reader skips only empty ones, any other
      line is a frame or an error.
    - ``.csv``: the non-empty lines after the first, and the first when it is a data row: the
      reader skips the first line unread as the header.
    - ``.asc``: the non-empty lines but comments (``//``), the header (date, base, internal
      events logged), ``Begin/End TriggerBlock`` and ``Start of measurement``. The reader
      passes over every other line it does not understand: statistics, chip status, J1939,
      garbage; and, in a header without ``internal events logged``, the line after it.
    - ``.trc``: the non-empty lines that are not comments (``;``); the reader passes over
      other types than data frames (error frames, status, events) and short lines.
    - ``.blf``: the object count of the file header (python-can's and Vector's writers count
      the objects inside the log containers); the reader passes over other object types.

    Parameters
    ----------
    source : str or Path
        The log (``.gz`` compressed too), already readable by :func:`read_foreign_frames`.

    Returns
    -------
    int or None
        None for a format not listed or a ``.blf`` shorter than its header. (A ``.blf``
        header counts 0 objects when its writer was killed: fewer than the frames read.)
    """
    path = Path(source)
    suffix = _suffix(path)
    compressed = path.suffix.lower() == ".gz"
    if suffix == ".blf":
        from can.io.blf import FILE_HEADER_STRUCT

        with (gzip.open(path, "rb") if compressed else path.open("rb")) as file:
            header = file.read(FILE_HEADER_STRUCT.size)
        if len(header) < FILE_HEADER_STRUCT.size:
            return None
        return int(FILE_HEADER_STRUCT.unpack(header)[12])
    encoding = locale.getpreferredencoding(False)      # what python-can's text readers use
    with (gzip.open(path, "rt", encoding=encoding, errors="replace") if compressed
          else path.open(encoding=encoding, errors="replace")) as text:
        lines = (line.strip() for line in text)
        if suffix == ".log":
            return sum(1 for line in lines if line)
        if suffix == ".csv":
            first = next(lines, "")
            return int(_is_csv_row(first)) + sum(1 for line in lines if line)
        if suffix == ".asc":
            return sum(1 for line in lines if line and not _ASC_STRUCTURE.match(line))
        if suffix == ".trc":
            return sum(1 for line in lines if line and not line.startswith(";"))
    return None


def blf_truncation(source: str | Path) -> tuple[int, int] | None:
    """``(bytes, header_bytes)`` when a ``.blf`` (``.gz`` compressed too) is shorter than the
    file size its header gives, else None.

    A finished recording's header holds the file's size; python-can's reader stops without a
    word where a cut file ends (a copy or download that broke off, a full disk), so without
    this the header's object count made every lost object look skipped by the reader. A
    killed recording's header still has the size of the header alone (the writer updates it
    when it stops): shorter than the file, not a truncation.
    """
    from can.io.blf import FILE_HEADER_STRUCT

    path = Path(source)
    compressed = path.suffix.lower() == ".gz"
    with (gzip.open(path, "rb") if compressed else path.open("rb")) as file:
        header = file.read(FILE_HEADER_STRUCT.size)
        if len(header) < FILE_HEADER_STRUCT.size:
            return None
        have = file.seek(0, 2) if compressed else path.stat().st_size
    size = int(FILE_HEADER_STRUCT.unpack(header)[10])
    return (int(have), size) if size > have else None


ASC_FLAG_EDL = 0x1000
"""Bit 12 (EDL) of the Flags field of an ``.asc`` ``CANFD`` line: set for a CAN FD frame, clear
for a classic frame that a Vector tool logged on a CAN FD channel (python-can's ASCWriter sets
it the same way)."""


def asc_fd_line_edl(line: str) -> bool | None:
    """The EDL flag of a ``CANFD`` line of an ``.asc`` (from the channel on, as python-can's
    ASCReader splits it: ``channel dir id [name] brs esi dlc length data... duration
    bit-count flags ...``); None where the line has no Flags field."""
    try:
        _, _, rest = line.split(None, 2)
        _, name_or_brs, rest = rest.split(None, 2)
        fields = rest.split()
        if not name_or_brs.isdigit():       # a symbolic name, then BRS
            fields = fields[1:]
        index = 3 + int(fields[2]) + 2      # esi, dlc, length, data, duration, bit count
        return bool(int(fields[index], 16) & ASC_FLAG_EDL)
    except (ValueError, IndexError):
        return None


def _classic_frames_on_fd_channels(reader: Any) -> None:
    """python-can's ASCReader makes every ``CANFD`` line a CAN FD frame, also a classic frame
    on a CAN FD channel (EDL clear); such a frame is classic here, as on the bus, so the
    parser does not refuse it as a frame-format error (report, replay --to-bus)."""
    process = getattr(reader, "_process_fd_can_frame", None)
    if process is None:
        return

    def process_edl(line: str, msg_kwargs: dict[str, Any]) -> Any:
        msg = process(line, msg_kwargs)
        if (msg.is_fd and not msg.is_error_frame and len(msg.data) <= 8
                and asc_fd_line_edl(line) is False):
            msg.is_fd = False
            msg.bitrate_switch = False
            msg.error_state_indicator = False
        return msg

    reader._process_fd_can_frame = process_edl


def read_foreign_frames(source: str | Path) -> Iterator[Any]:
    """``can.Message`` objects of a python-can readable log, in file order.

    The timestamps must not decrease: none of these formats wraps its time (candump, .blf and
    python-can's .csv hold absolute times, .asc and .trc times since the start), so a frame
    earlier than the one before it is a merged or edited file, and sorting it silently would
    put frames on the bus, or in the MCAP log, in an order that never happened. An ``.asc``
    header ``timestamps relative`` (each time relative to the previous event) is refused too:
    python-can reads those times as absolute.

    Raises
    ------
    LogError
        Missing file, unknown suffix, a file the reader cannot parse, a timestamp earlier than
        the previous frame's (the message names both frames, counted from 0, and both times).
    """
    import can

    path = Path(source)
    if path.is_dir():
        raise LogError(f"{path} is a directory, not a log file")
    if is_special_file(path):        # /dev/null, a FIFO (would block), a socket
        raise LogError(f"{path} is not a log file: {SPECIAL_FILE}")
    if not path.is_file():
        raise LogError(f"no such log file: {path}")
    suffix = _suffix(path)
    if suffix not in SUFFIXES:
        raise LogError(f"{path}: unknown log format {suffix or '(no suffix)'!r} "
                       f"(eps-rt convert reads {', '.join(SUFFIXES)})")
    try:
        reader = can.LogReader(str(path))
    except Exception as error:  # python-can raises ValueError, OSError, struct.error, ...
        raise LogError(f"{path}: cannot open as {suffix} log ({error})") from error
    if isinstance(reader, can.ASCReader):
        _classic_frames_on_fd_channels(reader)
    count = 0
    previous_s = -math.inf
    try:
        with reader:
            for msg in reader:
                if count == 0 and getattr(reader, "timestamps_format", None) == "relative":
                    raise LogError(f"{path}: 'timestamps relative' (each time relative to "
                                   f"the previous event) is not supported: python-can reads "
                                   f"the times as absolute; export with absolute timestamps")
                if not math.isfinite(msg.timestamp):
                    raise LogError(f"{path}: frame {count}: timestamp {msg.timestamp!r} is "
                                   f"not a finite time")
                if msg.timestamp < previous_s:
                    raise LogError(f"{path}: timestamps go backwards: frame {count} at "
                                   f"{msg.timestamp:.6f} s is earlier than frame {count - 1} "
                                   f"at {previous_s:.6f} s (frames counted from 0; frames are "
                                   f"not reordered)")
                if not msg.is_fd and len(msg.data) > 8:
                    # python-can's .csv has no FD column: a frame of more than 8 data bytes
                    # was CAN FD (no classic frame carries them), and as classic it was
                    # written by convert and then refused by replay --to-bus
                    msg.is_fd = True
                previous_s = msg.timestamp
                count += 1
                yield msg
    except LogError:
        raise
    except Exception as error:  # a malformed line or block: name the file and where
        raise LogError(f"{path}: not a readable {suffix} log after {count} frames "
                       f"({type(error).__name__}: {error})") from error
    if count == 0:  # python-can's text readers skip every line they do not understand
        raise LogError(f"{path}: no CAN frames in it (empty, or no line the {suffix} reader "
                       f"understands)")


def convert_log(source: str | Path, output: str | Path, *, topic: str = "/can/rx",
                progress: Callable[[int], None] | None = None) -> ConvertResult:
    """Convert a foreign CAN log into an eps-rt MCAP log.

    Parameters
    ----------
    source : str or Path
        ``.asc``, ``.blf``, ``.csv`` (python-can's format), ``.log`` (candump -l), ``.trc``.
    output : str or Path
        The ``.mcap`` file to write (overwritten).
    topic : str
        ``/can/rx`` (default) or ``/can/tx``.
    progress : callable(frames), optional
        Called every 100 000 frames.

    Returns
    -------
    ConvertResult
        With ``skipped``: the lines (``.blf``: objects) that stand for a frame but gave none
        (:func:`frame_lines` minus the frames read); ``summary_line()`` says it in one line.

    Raises
    ------
    LogError
        Unreadable source (nothing is left at ``output`` then), or an unwritable output.
    """
    from eps_rt.mcaplog import (
        FRAME_SCHEMA,
        METADATA_NAME,
        TOPIC_CAN_RX,
        TOPIC_CAN_TX,
        LogWriter,
        build_metadata,
        message_to_record,
    )

    if topic not in (TOPIC_CAN_RX, TOPIC_CAN_TX):
        raise LogError(f"convert writes {TOPIC_CAN_RX} or {TOPIC_CAN_TX}, not {topic!r}")
    source, output = Path(source), Path(output)
    frames = iter(read_foreign_frames(source))
    first = next(frames, None)  # read the first frame before creating the output
    n = errors = 0
    t_first = t_last = math.nan
    try:
        with LogWriter(output, topics={topic: FRAME_SCHEMA}) as writer:
            writer.add_metadata(METADATA_NAME, build_metadata(
                {}, controller_name="", controller_sha256="",
                extra={"source": str(source), "source_format": _suffix(source),
                       "converted_by": "eps-rt convert"}))
            msg = first
            while msg is not None:
                record = message_to_record(msg)
                writer.write(topic, max(0, round(msg.timestamp * 1e9)), record)
                n += 1
                errors += bool(msg.is_error_frame)
                t_first = msg.timestamp if n == 1 else t_first
                t_last = msg.timestamp
                if progress is not None and n % 100_000 == 0:
                    progress(n)
                msg = next(frames, None)
    except BaseException:                    # a LogError, Ctrl-C or anything unforeseen:
        with contextlib.suppress(OSError):   # a half-written log is worse than none
            output.unlink(missing_ok=True)
        raise
    expected = frame_lines(source)
    skipped = expected - n if expected is not None and expected >= n else None
    truncated = blf_truncation(source) if _suffix(source) == ".blf" else None
    if truncated is not None:
        skipped = None            # the header's count includes the objects cut off
    return ConvertResult(source, output, n, errors, t_first, t_last, skipped, topic,
                         truncated)


def print_progress(frames: int) -> None:
    """Progress line on stderr."""
    print(f"  {frames} frames", file=sys.stderr, flush=True)
