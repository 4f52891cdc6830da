"""Reading eps-rt MCAP logs: complete files by index, truncated ones up to the last chunk.

A complete log (it has a footer and a summary) is read through mcap's ``SeekingReader``: its
summary gives the channels, the chunk index and the metadata and attachment indexes, and only
the chunks holding the wanted topics are read. A log whose writer was killed has no footer;
``make_reader`` refuses it, so it is walked record by record from the start and read up to
the last *complete* record (in practice the last closed chunk), and :class:`Recovery` says how
much that was. Anything else (not MCAP at all, a chunk whose CRC does not match, an MCAP
without the ``eps_rt`` metadata record) is a :class:`~eps_rt.errors.LogError` with a one-line
message naming the file.

The record-level part is :mod:`eps_rt.mcapscan`: chunks are decompressed and split into
messages there rather than by mcap's ``breakup_chunk`` (which builds a record object per
message), and unwanted messages are never touched, which keeps a 10-minute 1 kHz log (about
2 million messages) within seconds.

Messages of a topic are returned column-wise (:class:`Table`): one numpy array per JSON field,
float64 for numbers (``null`` becomes NaN), int64 for integers, bool, and object arrays
otherwise. JSON floats round-trip exactly, so replay compares logged commands bit for bit.
"""

from __future__ import annotations

import json
import operator
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from eps_rt.errors import LogError
from eps_rt.mcaplog import DROPS_METADATA_NAME, METADATA_NAME
from eps_rt.mcapscan import Recovery, scan

__all__ = ["EpsLog", "Recovery", "Table", "frame_payload", "iter_messages", "read_log",
           "records_missing"]

_BLOCK_ROWS = 8192

try:  # about 3x faster than the standard library on the batches below; same doubles
    from orjson import loads as _loads
except ImportError:  # pragma: no cover - orjson is a dependency, json the fallback
    _loads = json.loads


@dataclass
class Table:
    """The messages of one topic, column-wise.

    Attributes
    ----------
    topic : str
    log_time_ns : ndarray of int64, shape (n,)
        MCAP log time of each message [ns].
    columns : dict of str -> ndarray, shape (n,)
        One array per JSON field.
    """

    topic: str
    log_time_ns: np.ndarray
    columns: dict[str, np.ndarray]

    def __len__(self) -> int:
        return int(self.log_time_ns.shape[0])

    def __contains__(self, name: str) -> bool:
        return name in self.columns

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.columns[name]
        except KeyError:
            raise LogError(f"topic {self.topic} has no field {name!r} "
                           f"(fields: {', '.join(self.columns) or 'none'})") from None

    @property
    def fields(self) -> tuple[str, ...]:
        """Field names in the order first seen."""
        return tuple(self.columns)

    def check_numeric(self, names: Iterable[str], source: str) -> None:
        """Refuse a log whose ``names`` fields (those present) hold anything but numbers.

        Raises
        ------
        LogError
            Naming ``source``, the topic, the field and one offending value.
        """
        for name in names:
            column = self.columns.get(name)
            if column is None or column.dtype.kind in "biuf":
                continue
            bad = next((v for v in column.tolist() if not _is_number(v)), column[0])
            raise LogError(f"{source}: {self.topic} field {name!r} holds {bad!r}, not a number")


def frame_payload(data: Any, where: str) -> bytes:
    """The payload of a logged frame from its ``data`` field (hex text, as the logger writes).

    Parameters
    ----------
    data : Any
        The field as read; a forged or corrupted log may hold anything there.
    where : str
        The record, for the message (e.g. ``"run.mcap: /can/rx message 7"``).

    Raises
    ------
    LogError
        ``data`` is not a string of hex bytes: ``"{where}: data '...' is not hex bytes"``.
    """
    try:
        return bytes.fromhex(data)
    except (TypeError, ValueError):
        raise LogError(f"{where}: data {data!r} is not hex bytes") from None


@dataclass
class EpsLog:
    """An eps-rt log as read: metadata, attachments, topics column-wise, and what was lost.

    Attributes
    ----------
    path : Path
    metadata : dict of str -> dict of str -> str
        Every metadata record by name (``eps_rt`` among them).
    attachments : dict of str -> bytes
        Attachment data by name (``controller.json``, ``eps.dbc``).
    tables : dict of str -> Table
        The topics that were asked for and are present.
    message_counts : dict of str -> int
        Messages per topic in the part of the file that was read.
    recovery : Recovery
    library : str
        The MCAP header's ``library`` (who wrote the file).
    """

    path: Path
    metadata: dict[str, dict[str, str]]
    attachments: dict[str, bytes]
    tables: dict[str, Table]
    message_counts: dict[str, int]
    recovery: Recovery
    library: str = ""
    schemas: dict[str, str] = field(default_factory=dict)

    @property
    def info(self) -> dict[str, str]:
        """The ``eps_rt`` metadata record (empty if the log has none)."""
        return self.metadata.get(METADATA_NAME, {})

    @property
    def config(self) -> dict[str, Any]:
        """The service config stored in the metadata (``{}`` if absent)."""
        text = self.info.get("config")
        if not text:
            return {}
        try:
            value = json.loads(text)
        except json.JSONDecodeError as error:
            raise LogError(f"{self.path}: metadata 'config' is not JSON ({error})") from error
        if not isinstance(value, dict):  # a forged or foreign record: not the service's
            raise LogError(f"{self.path}: metadata 'config' is not a JSON object of sections")
        return value

    @property
    def writer_drops(self) -> dict[str, int] | None:
        """Records the loop dropped before the writer got them, per ring (``cycles``,
        ``frames``, ``events``, ``floats``), from the writer's closing metadata record; None
        when the log has none (its writer was killed, or it is older than the record)."""
        record = self.metadata.get(DROPS_METADATA_NAME)
        if record is None:
            return None
        try:
            counts = {name: int(value) for name, value in record.items()}
        except ValueError:
            raise LogError(f"{self.path}: metadata {DROPS_METADATA_NAME!r} holds a count that "
                           f"is not an integer: {dict(record)}") from None
        if any(n < 0 for n in counts.values()):
            raise LogError(f"{self.path}: metadata {DROPS_METADATA_NAME!r} holds a negative "
                           f"count: {dict(record)}")
        return counts

    def empty_reason(self) -> str | None:
        """Why the log holds no message at all (None when it holds some): what a truncated
        file recovered (its writer killed before it closed a chunk), or that the complete
        file is empty (a run that never started). ``replay`` and ``report`` say this instead
        of the topic they looked for first, which such a log lacks like every other."""
        if any(self.message_counts.values()) or self.recovery.messages:
            return None
        if not self.recovery.complete:
            return f"no messages in it: {self.recovery.describe()}"
        source = self.info.get("source") or self.library or "an unknown writer"
        return f"no messages in it: the file is complete but empty (written by {source})"

    def has(self, topic: str) -> bool:
        """True if ``topic`` was read and holds at least one message."""
        return topic in self.tables and len(self.tables[topic]) > 0

    def table(self, topic: str) -> Table:
        """The messages of ``topic``; LogError naming the file if it has none."""
        table = self.tables.get(topic)
        if table is None or len(table) == 0:
            present = ", ".join(t for t, n in self.message_counts.items() if n) or "none"
            raise LogError(f"{self.path}: no {topic} messages in the log (topics: {present})")
        return table


# ---------------------------------------------------------------------------- decoding


def _is_number(value: Any) -> bool:
    if value is None or isinstance(value, bool | int | float):
        return True
    try:  # a column that mixed numbers and strings was turned into strings by numpy
        float(value)
    except (TypeError, ValueError):
        return False
    return isinstance(value, str)


def _column(values: list[Any]) -> np.ndarray:
    """One JSON field of many messages as an array (numbers: float/int, null: NaN)."""
    try:
        array = np.asarray(values)
    except (ValueError, TypeError):
        array = None
    if array is not None and array.ndim == 1 and array.dtype.kind in "biufU":
        return array
    if all(v is None or (isinstance(v, int | float) and not isinstance(v, bool)) for v in values):
        return np.array([np.nan if v is None else v for v in values], dtype=float)
    out = np.empty(len(values), dtype=object)
    for i, v in enumerate(values):
        out[i] = v
    return out


class _TableBuilder:
    """Collects decoded rows of one topic and turns them into columns block by block."""

    def __init__(self, topic: str, fields: frozenset[str] | None = None) -> None:
        self.topic = topic
        self.fields = fields
        self.rows: list[dict[str, Any]] = []
        self.times: list[int] = []
        self.blocks: list[tuple[int, dict[str, np.ndarray]]] = []
        self.time_blocks: list[np.ndarray] = []
        self.order: dict[str, None] = {}

    def add(self, times_ns: list[int], rows: list[dict[str, Any]]) -> None:
        self.rows.extend(rows)
        self.times.extend(times_ns)
        if len(self.rows) >= _BLOCK_ROWS:
            self._flush()

    def _flush(self) -> None:
        if not self.rows:
            return
        rows = self.rows
        keys = dict.fromkeys(rows[0])
        if set(map(len, rows)) != {len(keys)}:
            for r in rows:
                keys.update(dict.fromkeys(r))
        if self.fields is not None:
            keys = {k: None for k in keys if k in self.fields}
        self.order.update(keys)
        try:
            if not keys:        # messages that are empty objects (or hold none of ``fields``)
                values = []
            elif len(keys) == 1:
                values = [[r[k] for r in rows] for k in keys]
            else:   # C-level transpose: one tuple per row, then one tuple per field
                values = list(zip(*map(operator.itemgetter(*keys), rows), strict=True))
        except KeyError:
            values = [[r.get(k) for r in rows] for k in keys]
        self.blocks.append((len(rows), {k: _column(list(v))
                                        for k, v in zip(keys, values, strict=True)}))
        self.time_blocks.append(np.asarray(self.times, dtype=np.int64))
        self.rows, self.times = [], []

    def build(self) -> Table:
        self._flush()
        columns: dict[str, np.ndarray] = {}
        for key in self.order:
            parts = [b.get(key) for _, b in self.blocks]
            kinds = {p.dtype.kind for p in parts if p is not None}
            numeric = kinds <= set("biuf")
            filled = [p if p is not None else
                      (np.full(n, np.nan) if numeric else np.full(n, None, dtype=object))
                      for (n, _), p in zip(self.blocks, parts, strict=True)]
            columns[key] = np.concatenate(filled) if len(filled) > 1 else filled[0]
        times = (np.concatenate(self.time_blocks) if self.time_blocks
                 else np.zeros(0, dtype=np.int64))
        return Table(self.topic, times, columns)


def read_log(path: str | Path, topics: Iterable[str] | None = None, *,
             fields: Mapping[str, Iterable[str]] | None = None,
             require_eps_rt: bool = True,
             progress: Callable[[int, int], None] | None = None,
             progress_every_s: float = 5.0) -> EpsLog:
    """Read an eps-rt MCAP log, complete or truncated.

    Parameters
    ----------
    path : str or Path
        The ``.mcap`` file.
    topics : iterable of str, optional
        Topics to decode into tables (default: all). Others are counted, not decoded.
    fields : mapping of topic -> iterable of str, optional
        Keep only these fields of a topic (the others are parsed, not stored): saves a third
        of the time on a long log when replay needs 14 of the 21 cycle fields.
    require_eps_rt : bool
        Refuse a log without the ``eps_rt`` metadata record (a foreign MCAP).
    progress : callable(bytes_read, file_bytes), optional
        Called after a chunk at most every ``progress_every_s`` seconds of wall time.

    Returns
    -------
    EpsLog

    Raises
    ------
    LogError
        Not MCAP, corrupt, not an eps-rt log, or a message that is not a JSON object.
    """
    path = Path(path)
    wanted = None if topics is None else set(topics)
    builders: dict[str, _TableBuilder] = {}
    keep = {t: frozenset(f) for t, f in (fields or {}).items()}

    def on_batch(topic: str, times: list[int], payloads: list[bytes]) -> None:
        builder = builders.get(topic)
        if builder is None:
            builder = builders[topic] = _TableBuilder(topic, keep.get(topic))
        builder.add(times, _decode_batch(path, topic, payloads))

    reader, recovery, metadata, attachments, library = scan(path, wanted, on_batch, progress,
                                                            progress_every_s)
    if require_eps_rt and METADATA_NAME not in metadata and not recovery.complete:
        raise LogError(f"{path}: truncated after {recovery.recovered_bytes} bytes, before its "
                       f"{METADATA_NAME!r} metadata record: the writer was killed as it started, "
                       f"there is no log to read")
    if require_eps_rt and METADATA_NAME not in metadata:
        if "/sim/state" in reader.channel_topic.values():
            # eps-sim run --log writes through eps_rt.mcaplog too, so its library is eps-rt
            raise LogError(f"{path} is a simulator log (eps-sim run --log: /sim/state and "
                           f"/eps/event only), not a service log: give the log of eps-rt run, "
                           f"hil or demo")
        who = f" (written by {library!r})" if library else ""
        raise LogError(f"{path} is an MCAP file but not an eps-rt log: no {METADATA_NAME!r} "
                       f"metadata record{who}")
    if reader.foreign:
        topic, encoding = next(iter(reader.foreign.items()))
        raise LogError(f"{path}: topic {topic} is encoded as {encoding!r}; eps-rt logs use json")
    schemas = {t: reader.schema_names.get(reader.channel_schema.get(cid, 0), "")
               for cid, t in reader.channel_topic.items()}
    return EpsLog(path, metadata, attachments, {t: b.build() for t, b in builders.items()},
                  dict(reader.counts), recovery, library, schemas)


def _decode_batch(path: Path, topic: str, payloads: list[bytes]) -> list[dict[str, Any]]:
    """JSON objects of many messages, parsed as one JSON array (one C call, not n)."""
    try:
        rows = _loads(b"[" + b",".join(payloads) + b"]")
    except ValueError:   # orjson.JSONDecodeError is a ValueError too
        rows = None
    if rows is None or len(rows) != len(payloads):
        for i, data in enumerate(payloads):
            try:
                json.loads(data)
            except ValueError as error:
                raise LogError(f"{path}: {topic} message {i} of a chunk is not JSON "
                               f"({error})") from error
        raise LogError(f"{path}: {topic} messages of a chunk are not one JSON object each")
    for row in rows:
        if not isinstance(row, dict):
            raise LogError(f"{path}: a {topic} message is not a JSON object")
    return rows


def records_missing(cycles: np.ndarray, overruns: np.ndarray | None = None) -> np.ndarray:
    """Cycle records missing before each ``/eps/cycle`` record (records the logger dropped).

    The loop skips the deadlines it missed (an overrun), so cycle numbers jump by
    ``1 + missed`` with no record lost; the logged cumulative ``overruns`` tells those jumps
    from dropped records. Without it every jump counts as missing records.

    Parameters
    ----------
    cycles : ndarray, shape (n,)
        Logged cycle numbers, in file order.
    overruns : ndarray, shape (n,), optional
        Logged ``overruns`` (missed deadlines so far; NaN counts as 0).

    Returns
    -------
    ndarray of int64, shape (n,)
        0 for the first record; -1 where the number does not increase (a log out of order).
    """
    cycles = np.asarray(cycles, dtype=np.int64)
    out = np.zeros(cycles.size, dtype=np.int64)
    if cycles.size < 2:
        return out
    step = np.diff(cycles)
    skipped = step - 1
    if overruns is not None and np.shape(overruns) == cycles.shape:
        missed = np.diff(np.nan_to_num(np.asarray(overruns, dtype=float)).astype(np.int64))
        skipped = skipped - np.clip(missed, 0, None)
    out[1:] = np.where(step < 1, -1, np.clip(skipped, 0, None))
    return out


def iter_messages(path: str | Path, topics: Iterable[str] | None = None
                  ) -> Iterator[tuple[str, int, dict[str, Any]]]:
    """``(topic, log_time_ns, record)`` of every message, in log-time order (stable: messages
    of equal log time keep their order in the file).

    The whole file is read and decoded first (the reader hands messages on topic by topic
    within a chunk); use :func:`read_log` for column-wise access and the metadata.
    """
    path = Path(path)
    out: list[tuple[str, int, dict[str, Any]]] = []

    def on_batch(topic: str, times: list[int], payloads: list[bytes]) -> None:
        out.extend(zip([topic] * len(times), times, _decode_batch(path, topic, payloads),
                       strict=True))

    scan(path, None if topics is None else set(topics), on_batch)
    out.sort(key=operator.itemgetter(1))
    yield from out
