"""MCAP log contract of eps-rt: topics, JSON Schemas, metadata, attachments, and the writer.

Every eps-rt log is one MCAP file with JSON message encoding and JSON Schema schemas, so
Foxglove opens it as it is. The same topics are written by the service's logger process
(:mod:`eps_rt.logger`), by ``eps-rt convert`` (foreign logs) and by the simulator
(``/sim/state``); the reader (:mod:`eps_rt.logread`) decodes against the schemas here.

Topics (one message per ...):

========== ============================= =====================================================
topic      one message per               fields
========== ============================= =====================================================
/can/rx    received frame (every frame,  ``timestamp`` (s, bus clock), ``id``, ``extended``,
           also rejected and error ones) ``fd``, ``dlc``, ``data`` (lowercase hex), and
                                         ``error_frame``, ``remote_frame``, ``brs``
/can/tx    sent frame                    same as /can/rx
/eps/cycle loop cycle                    see :data:`CYCLE_SCHEMA`: the core's inputs as used
                                         (values and ages), the safety state, the faults and
                                         the command: everything replay needs to re-execute
/eps/event state change, fault, drops    ``t``, ``kind``, ``detail`` (and ``cycle``, ``state``)
/sim/state simulator step or frame       ``t`` and the model's true states and inputs
========== ============================= =====================================================

Times: the MCAP ``log_time`` and ``publish_time`` of every message are the host's monotonic
clock in integer nanoseconds (``time.monotonic_ns()``); ``t`` fields are seconds since the
service started (the scheduled deadline for cycles); ``timestamp`` is the bus's own clock
(python-can's ``Message.timestamp``; wall clock on SocketCAN). Attachments have the same
monotonic ``log_time`` (when the writer added them), so they sit on the messages' timeline,
and the wall clock as ``create_time``.

Metadata record ``eps_rt`` (:func:`build_metadata`): versions, the service config as JSON,
controller name and sha256 of the artifact file, DBC sha256. Attachments: the controller
artifact as ``controller.json`` and the DBC as ``eps.dbc``.

Crash safety: :class:`LogWriter` closes (compresses and writes) the open chunk at least every
``flush_interval_s`` (default 0.5 s), by monotonic time, through mcap's ``Writer.flush()``;
the chunk size limit stays as a second, size-based trigger. A process killed with SIGKILL
therefore loses at most the open chunk; such a file has no footer, so ``make_reader`` refuses
it, but ``mcap.stream_reader.StreamReader`` or ``NonSeekingReader(log_time_order=False)``
read it up to the last closed chunk. :meth:`LogWriter.close` writes the summary and index.
"""

from __future__ import annotations

import hashlib
import json
import math
import platform
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO

from eps_rt.errors import LogError

PROFILE = ""
"""MCAP profile: none (JSON messages are profile-free)."""
MESSAGE_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"
METADATA_NAME = "eps_rt"
DROPS_METADATA_NAME = "eps_rt.log_drops"
"""Metadata record the writer process adds as it finishes: records the loop could not hand
it (its ring full), per ring (``cycles``, ``frames``, ``events``, ``floats``), as decimal
strings. Absent in a log whose writer was killed, and in logs written before it existed."""
ATTACHMENT_CONTROLLER = "controller.json"
ATTACHMENT_DBC = "eps.dbc"

TOPIC_CAN_RX = "/can/rx"
TOPIC_CAN_TX = "/can/tx"
TOPIC_CYCLE = "/eps/cycle"
TOPIC_EVENT = "/eps/event"
TOPIC_SIM_STATE = "/sim/state"

_NUM = {"type": "number"}
_NUM_OR_NULL = {"type": ["number", "null"]}
_INT = {"type": "integer"}
_INT_OR_NULL = {"type": ["integer", "null"]}
_BOOL = {"type": "boolean"}
_STR = {"type": "string"}

FRAME_SCHEMA: dict[str, Any] = {
    "title": "eps_rt.CanFrame",
    "description": "One CAN or CAN FD frame as seen on the bus.",
    "type": "object",
    "properties": {
        "timestamp": {**_NUM, "description": "bus timestamp of the frame [s] (python-can)"},
        "id": {**_INT, "description": "arbitration id"},
        "extended": {**_BOOL, "description": "29-bit identifier"},
        "fd": {**_BOOL, "description": "CAN FD frame"},
        "brs": {**_BOOL, "description": "CAN FD bit-rate switch"},
        "error_frame": {**_BOOL, "description": "error frame (SocketCAN: bits of the id)"},
        "remote_frame": {**_BOOL, "description": "remote transmission request"},
        "dlc": {**_INT, "description": "data length code (payload bytes for classic CAN)"},
        "data": {**_STR, "description": "payload as lowercase hex, two digits per byte"},
    },
    "required": ["timestamp", "id", "extended", "fd", "dlc", "data"],
}

CYCLE_SCHEMA: dict[str, Any] = {
    "title": "eps_rt.Cycle",
    "description": "One control-loop cycle: the core's inputs as used, state and command "
                   "(re-executable by eps_rt.core.ControlCore, see eps-rt replay).",
    "type": "object",
    "properties": {
        "cycle": {**_INT, "description": "cycle number, 0 at start"},
        "t": {**_NUM, "description": "scheduled deadline [s] since start"},
        "lateness_us": {**_NUM, "description": "wake-up time minus deadline [us]"},
        "compute_us": {**_NUM, "description": "time of this cycle's rx, decode, control, "
                                              "encode, tx and frame-log hand-off [us]"},
        "torque_ref_nm": {**_NUM_OR_NULL,
                          "description": "steering-torque reference as used [Nm] (null: none)"},
        "torque_nm": {**_NUM_OR_NULL,
                      "description": "newest valid torsion-bar torque [Nm] (null: none yet)"},
        "rotor_velocity_radps": {**_NUM_OR_NULL,
                                 "description": "newest valid rotor velocity [rad/s]"},
        "torque_age_ticks": {**_INT_OR_NULL, "description": "age of torque_nm [cycles]"},
        "velocity_age_ticks": {**_INT_OR_NULL,
                               "description": "age of rotor_velocity_radps [cycles]"},
        "reference_age_ticks": {**_INT_OR_NULL, "description": "age of the reference [cycles]"},
        "input_faults": {**_INT, "description": "faults seen by the I/O layer this cycle "
                                                "(eps_rt.safety.Fault bits): core input"},
        "rx_rejected": {**_INT, "description": "frames rejected by the codec this cycle"},
        "controller_torque_nm": {**_NUM_OR_NULL,
                                 "description": "executor output before the safety ramp [Nm]"},
        "motor_torque_cmd_nm": {**_NUM, "description": "commanded motor torque as sent [Nm]"},
        "control_active": {**_BOOL, "description": "ControlActive bit as sent"},
        "state": {**_STR, "description": "safety state after this cycle (eps_rt.safety.State)"},
        "faults": {**_INT, "description": "latched fault bits (eps_rt.safety.Fault)"},
        "overruns": {**_INT, "description": "missed deadlines so far"},
        "log_drops": {**_INT, "description": "log records dropped so far (ring full)"},
    },
    "required": ["cycle", "t", "lateness_us", "compute_us", "torque_ref_nm", "torque_nm",
                 "rotor_velocity_radps", "motor_torque_cmd_nm", "state", "faults"],
}

EVENT_SCHEMA: dict[str, Any] = {
    "title": "eps_rt.Event",
    "description": "A state change, a fault, a refused real-time setting, dropped log records.",
    "type": "object",
    "properties": {
        "t": {**_NUM, "description": "time [s] since start"},
        "cycle": {**_INT, "description": "cycle in which it happened (-1: outside the loop)"},
        "kind": {**_STR, "description": "e.g. state, fault, rt, log_drop, bus, stop"},
        "detail": {**_STR, "description": "one line, human readable"},
        "state": {**_STR, "description": "safety state at the time"},
    },
    "required": ["t", "kind", "detail"],
}

SIM_STATE_SCHEMA: dict[str, Any] = {
    "title": "eps_rt.SimState",
    "description": "Simulator step: the model's true states and inputs (SI units, names "
                   "carry them: *_nm, *_rad, *_radps, *_n, *_m, *_mps).",
    "type": "object",
    "properties": {"t": {**_NUM, "description": "simulation time [s]"}},
    "additionalProperties": {"type": ["number", "boolean", "string", "null", "array"]},
    "required": ["t"],
}

TOPICS: dict[str, dict[str, Any]] = {
    TOPIC_CAN_RX: FRAME_SCHEMA,
    TOPIC_CAN_TX: FRAME_SCHEMA,
    TOPIC_CYCLE: CYCLE_SCHEMA,
    TOPIC_EVENT: EVENT_SCHEMA,
    TOPIC_SIM_STATE: SIM_STATE_SCHEMA,
}
"""Topic name -> JSON Schema of every topic of the contract."""
SERVICE_TOPICS = (TOPIC_CAN_RX, TOPIC_CAN_TX, TOPIC_CYCLE, TOPIC_EVENT)
"""The channels of a service log (eps-rt run, hil, demo; the demo adds ``/sim/state``)."""
SIMULATOR_TOPICS = (TOPIC_EVENT, TOPIC_SIM_STATE)
"""The channels of a simulator log (``eps-sim run --log``)."""


def topics_of(names: tuple[str, ...]) -> dict[str, dict[str, Any]]:
    """``{topic: JSON Schema}`` of ``names`` (each one of :data:`TOPICS`), for
    :class:`LogWriter`: a log declares the channels it writes, not every topic there is."""
    return {name: TOPICS[name] for name in names}


def frame_record(timestamp_s: float, arbitration_id: int, data: bytes, *,
                 extended: bool = False, fd: bool = False, dlc: int | None = None,
                 brs: bool = False, error_frame: bool = False,
                 remote_frame: bool = False) -> dict[str, Any]:
    """The ``/can/rx`` or ``/can/tx`` record of one frame.

    Parameters
    ----------
    timestamp_s : float
        Bus timestamp [s] (python-can ``Message.timestamp``).
    arbitration_id : int
        Frame id.
    data : bytes
        Payload, 0..64 bytes.
    dlc : int, optional
        Data length code; default ``len(data)``.
    """
    return {"timestamp": float(timestamp_s), "id": int(arbitration_id),
            "extended": bool(extended), "fd": bool(fd), "brs": bool(brs),
            "error_frame": bool(error_frame), "remote_frame": bool(remote_frame),
            "dlc": len(data) if dlc is None else int(dlc), "data": bytes(data).hex()}


def message_to_record(msg: Any) -> dict[str, Any]:
    """The frame record of a ``can.Message`` (for convert and tests)."""
    return frame_record(msg.timestamp, msg.arbitration_id, bytes(msg.data),
                        extended=msg.is_extended_id, fd=msg.is_fd, dlc=msg.dlc,
                        brs=msg.bitrate_switch, error_frame=msg.is_error_frame,
                        remote_frame=msg.is_remote_frame)


def _clean(value: Any) -> Any:
    """NaN and inf are not JSON: they become null (the schemas allow null where it occurs)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    return value


def encode_record(record: Mapping[str, Any]) -> bytes:
    """JSON bytes of one record (compact; non-finite floats written as null).

    orjson when installed (several times faster than json, and it writes NaN and inf as
    null by itself); floats are written in their shortest exact form either way, so the
    doubles read back are the ones logged.
    """
    if _orjson is not None:
        try:
            return _orjson.dumps(record)
        except TypeError:
            pass                             # e.g. a non-str key: json below says why
    try:
        return json.dumps(record, separators=(",", ":"), allow_nan=False).encode()
    except ValueError:
        return json.dumps(_clean(dict(record)), separators=(",", ":")).encode()


try:
    import orjson as _orjson
except ImportError:                          # optional: the json module does the same, slower
    _orjson = None


def sha256_file(path: str | Path) -> str:
    """Hex sha256 of a file's bytes (the controller hash of the metadata)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def versions() -> dict[str, str]:
    """Versions of Python and the libraries whose behaviour the log depends on."""
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version()}
    for dist in ("eps-rt", "python-can", "cantools", "mcap", "numpy"):
        try:
            out[dist] = version(dist)
        except PackageNotFoundError:
            out[dist] = "unknown"
    return out


def build_metadata(config: Mapping[str, Any], *, controller_name: str,
                   controller_sha256: str, dbc_sha256: str = "",
                   executor_behaviour: int | None = None,
                   extra: Mapping[str, str] | None = None) -> dict[str, str]:
    """The ``eps_rt`` metadata record (MCAP metadata is str -> str).

    Parameters
    ----------
    config : mapping
        The effective service config (limits, rate, ramp time, ...), stored as JSON under
        ``config`` so replay re-creates the same core.
    controller_name, controller_sha256 : str
        Artifact name and sha256 of its file bytes.
    dbc_sha256 : str
        sha256 of the DBC used.
    executor_behaviour : int, optional
        :data:`eps_rt.executor.BEHAVIOUR_VERSION` of the executor that computed the log's
        commands, stored as ``executor.behaviour``; None (left out) when no executor ran in
        the process that writes the log (``eps-rt hil``, ``eps-rt convert``).
    extra : mapping, optional
        More str -> str entries (e.g. ``source`` for converted logs).

    Notes
    -----
    ``executor.behaviour`` (a decimal string): replay compares it with its own to say why an
    older log's commands differ; the package version does not change with the executor's
    numbers.
    """
    data = {f"version.{k}": v for k, v in versions().items()}
    if executor_behaviour is not None:
        data["executor.behaviour"] = str(int(executor_behaviour))
    data.update({
        "config": json.dumps(_clean(dict(config)), sort_keys=True),
        "controller.name": controller_name,
        "controller.sha256": controller_sha256,
        "dbc.sha256": dbc_sha256,
        "host": platform.node(),
        "start_wall_time": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "clock": "log_time = time.monotonic_ns()",
    })
    if extra:
        data.update({str(k): str(v) for k, v in extra.items()})
    return data


class LogWriter:
    """MCAP writer of the eps-rt topics, with chunks closed by time as well as by size.

    Not for the control loop's thread (compression and file I/O block for milliseconds):
    used by the logger process, ``eps-rt convert`` and offline tools.

    Parameters
    ----------
    output : str, Path or binary stream
        File to create (or an open binary stream, which is not closed).
    topics : mapping topic -> JSON Schema, optional
        Channels to register; default :data:`TOPICS` (all of the contract). More can be added
        with :meth:`add_topic`.
    compression : {"zstd", "lz4", "none"}
        Chunk compression.
    chunk_size : int
        Size trigger of a chunk [bytes, uncompressed].
    flush_interval_s : float
        Longest time an open chunk stays open [s]; :meth:`write` and :meth:`poll` close it.
    clock : callable returning int ns
        Monotonic clock for the time trigger (injectable for tests).
    on_flush : callable, optional
        Called after each chunk is closed and flushed to the OS: every message written
        before it is then in the file (the logger process counts them as committed).

    Examples
    --------
    >>> with LogWriter("run.mcap") as log:                        # doctest: +SKIP
    ...     log.write("/eps/event", time.monotonic_ns(), {"t": 0.0, "kind": "start",
    ...                                                    "detail": "hello"})
    """

    def __init__(self, output: str | Path | BinaryIO,
                 topics: Mapping[str, Mapping[str, Any]] | None = None, *,
                 compression: str = "zstd", chunk_size: int = 4 * 1024 * 1024,
                 flush_interval_s: float = 0.5,
                 clock: Callable[[], int] = time.monotonic_ns,
                 on_flush: Callable[[], None] | None = None) -> None:
        from mcap.writer import CompressionType, Writer

        kinds = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                 "none": CompressionType.NONE}
        if compression not in kinds:
            raise LogError(f"unknown MCAP compression {compression!r} "
                           f"(choose from {', '.join(kinds)})")
        if isinstance(output, str | Path):
            try:
                self._stream: BinaryIO = open(output, "wb")  # closed in close()
            except OSError as error:
                raise LogError(f"cannot create log file {output}: {error.strerror}") from error
            self._owns_stream = True
        else:
            self._stream = output
            self._owns_stream = False
        # the size trigger is this class's (poll), not mcap's, so that every chunk is closed
        # here and on_flush knows which messages are in the file
        self._writer = Writer(self._stream, chunk_size=2**62, compression=kinds[compression])
        self._chunk_size = int(chunk_size)
        self._pending_bytes = 0
        self.on_flush = on_flush
        self._writer.start(profile=PROFILE, library="eps-rt")
        self._clock = clock
        self._flush_interval_ns = int(flush_interval_s * 1e9)
        self._last_flush_ns = clock()
        self._pending = 0
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self.message_count = 0
        self.chunks_closed = 0
        self._closed = False
        for topic, schema in (TOPICS if topics is None else topics).items():
            self.add_topic(topic, schema)

    def add_topic(self, topic: str, schema: Mapping[str, Any]) -> int:
        """Register a JSON channel ``topic`` with its JSON Schema; returns the channel id."""
        if topic in self._channels:
            return self._channels[topic]
        name = str(schema.get("title", topic))
        schema_id = self._schemas.get(name)
        if schema_id is None:
            schema_id = self._writer.register_schema(
                name=name, encoding=SCHEMA_ENCODING, data=json.dumps(schema).encode())
            self._schemas[name] = schema_id
        channel_id = self._writer.register_channel(
            topic=topic, message_encoding=MESSAGE_ENCODING, schema_id=schema_id)
        self._channels[topic] = channel_id
        return channel_id

    @property
    def topics(self) -> tuple[str, ...]:
        """Registered topics."""
        return tuple(self._channels)

    def write(self, topic: str, log_time_ns: int, record: Mapping[str, Any],
              publish_time_ns: int | None = None) -> None:
        """Write one record (a JSON object following the topic's schema).

        Parameters
        ----------
        topic : str
            A registered topic.
        log_time_ns : int
            Monotonic time of the record [ns]; publish time defaults to the same.
        record : mapping
            JSON-serialisable fields; non-finite floats become null.
        """
        self.write_encoded(topic, log_time_ns, encode_record(record), publish_time_ns)

    def write_encoded(self, topic: str, log_time_ns: int, data: bytes,
                      publish_time_ns: int | None = None) -> None:
        """Write one already JSON-encoded record."""
        channel_id = self._channels.get(topic)
        if channel_id is None:
            raise LogError(f"topic {topic!r} is not registered in this log "
                           f"(registered: {', '.join(self._channels)})")
        log_time_ns = int(log_time_ns)
        self._writer.add_message(
            channel_id=channel_id, log_time=log_time_ns, data=data,
            publish_time=log_time_ns if publish_time_ns is None else int(publish_time_ns),
            sequence=self.message_count & 0xFFFFFFFF)
        self.message_count += 1
        self._pending += 1
        self._pending_bytes += len(data) + 31        # the message record: 9 + 22 bytes of head
        self.poll()

    def poll(self, now_ns: int | None = None) -> bool:
        """Close the open chunk if it is older than the flush interval or larger than the
        chunk size; True if it did."""
        now_ns = self._clock() if now_ns is None else now_ns
        if (now_ns - self._last_flush_ns < self._flush_interval_ns
                and self._pending_bytes <= self._chunk_size):
            return False
        self.flush(now_ns)
        return True

    def flush(self, now_ns: int | None = None) -> None:
        """Close the open chunk (if it holds messages) and flush the file to the OS."""
        if self._pending:
            self._writer.flush()
            self.chunks_closed += 1
            self._pending = 0
            self._pending_bytes = 0
        else:
            self._stream.flush()
        self._last_flush_ns = self._clock() if now_ns is None else now_ns
        if self.on_flush is not None:
            self.on_flush()

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Write a metadata record (str -> str), e.g. :func:`build_metadata` as ``eps_rt``."""
        self._writer.add_metadata(name, {str(k): str(v) for k, v in data.items()})

    def add_attachment(self, name: str, media_type: str, data: bytes,
                       log_time_ns: int | None = None) -> None:
        """Attach a file (``controller.json``, ``eps.dbc``) with its media type.

        ``log_time_ns`` [ns, monotonic like every message's log_time] defaults to now;
        ``create_time`` is the wall clock.
        """
        t_ns = time.monotonic_ns() if log_time_ns is None else int(log_time_ns)
        self._writer.add_attachment(create_time=time.time_ns(), log_time=t_ns, name=name,
                                    media_type=media_type, data=bytes(data))

    def attach_file(self, name: str, path: str | Path, media_type: str) -> None:
        """Attach the bytes of ``path`` under ``name``."""
        try:
            data = Path(path).read_bytes()
        except OSError as error:
            raise LogError(f"cannot attach {path}: {error.strerror}") from error
        self.add_attachment(name, media_type, data)

    def close(self) -> None:
        """Close the last chunk, write summary and index (``make_reader`` works), close."""
        if self._closed:
            return
        self._closed = True
        self._writer.finish()
        self._stream.flush()
        if self._owns_stream:
            self._stream.close()
        if self.on_flush is not None:
            self.on_flush()

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
