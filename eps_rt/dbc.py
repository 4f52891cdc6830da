"""The CAN contract as a model: loading ``dbc/eps.dbc`` and the E2E layout of each message.

`load_dbc` loads the DBC with cantools' strict checks and refuses a message without the E2E
signals of the contract (an 8-bit byte-aligned ``CRC``, a 4-bit ``AliveCounter`` inside one
byte). `MessageSpec` holds the per-message constants the packer and the parser use on the hot
path (opendbc's ``dbc.py``; `eps_rt.codec` has the packer and the parser).
"""

from __future__ import annotations

import functools
import math
from pathlib import Path

import cantools

from eps_rt.errors import CodecError
from eps_rt.resources import dbc_path

COUNTER_SIGNAL = "AliveCounter"
CRC_SIGNAL = "CRC"
COUNTER_MODULO = 16
CAN_ERR_BUSOFF = 0x00000040
"""Bit of an error frame's ID that SocketCAN sets on bus-off (linux/can/error.h)."""


@functools.lru_cache(maxsize=8)
def _load_cached(path: str) -> cantools.database.Database:
    try:
        db = cantools.database.load_file(path, database_format="dbc", strict=True)
    except OSError as error:
        raise CodecError(f"cannot read DBC {path}: {error.strerror or error}") from error
    except Exception as error:  # cantools raises several unrelated types on bad files
        raise CodecError(f"invalid DBC {path}: {error}") from error
    for message in db.messages:
        MessageSpec(message)  # raises CodecError when the E2E layout is broken
    return db


def load_dbc(path: str | Path | None = None) -> cantools.database.Database:
    """Load the CAN contract with cantools' strict checks (cached per path).

    Parameters
    ----------
    path : str or Path, optional
        DBC file; default the shipped ``eps.dbc`` (`eps_rt.resources.dbc_path`).

    Returns
    -------
    cantools.database.Database
        The database; shared between callers, treat it as read-only.

    Raises
    ------
    CodecError
        The file is unreadable, not a valid DBC, or a message lacks the E2E signals
        (an 8-bit byte-aligned ``CRC`` and a 4-bit ``AliveCounter`` inside one byte).
    """
    resolved = Path(path) if path is not None else dbc_path()
    return _load_cached(str(resolved.resolve()))


class MessageSpec:
    """Per-message constants of the hot path, derived once from the cantools message.

    Raises CodecError when the message does not follow the E2E layout of the contract.
    """

    __slots__ = (
        "counter_byte",
        "counter_mask",
        "counter_shift",
        "crc_index",
        "cycle_time_ns",
        "frame_id",
        "is_fd",
        "length",
        "lsb",
        "message",
        "name",
        "signal_names",
        "value_signals",
    )

    def __init__(self, message: cantools.database.can.Message) -> None:
        self.message = message
        self.name: str = message.name
        self.frame_id: int = message.frame_id
        self.length: int = message.length
        self.is_fd: bool = bool(message.is_fd)
        """The DBC's frame format (VFrameFormat): a frame in the other format is refused."""
        if message.is_extended_frame or message.is_container or message.is_multiplexed():
            raise CodecError(f"DBC message {message.name}: must be a plain standard-ID frame")
        try:
            crc = message.get_signal_by_name(CRC_SIGNAL)
            counter = message.get_signal_by_name(COUNTER_SIGNAL)
        except KeyError as error:
            raise CodecError(f"DBC message {message.name}: missing E2E signal {error}") from None
        if crc.length != 8 or crc.start % 8 or crc.byte_order != "little_endian":
            raise CodecError(f"DBC message {message.name}: CRC must be one whole byte")
        if (
            counter.length != 4
            or counter.byte_order != "little_endian"
            or counter.start // 8 != (counter.start + 3) // 8
        ):
            raise CodecError(f"DBC message {message.name}: AliveCounter must be 4 bits in a byte")
        self.crc_index: int = crc.start // 8
        self.counter_byte: int = counter.start // 8
        self.counter_shift: int = counter.start % 8
        self.counter_mask: int = COUNTER_MODULO - 1
        self.value_signals: tuple[tuple[str, float, float, float, float], ...] = tuple(
            (s.name, minimum, maximum, *raw_limits(s, minimum, maximum))
            for s in message.signals
            if s.name not in (CRC_SIGNAL, COUNTER_SIGNAL)
            for minimum, maximum in [(-math.inf if s.minimum is None else float(s.minimum),
                                      math.inf if s.maximum is None else float(s.maximum))]
        )
        """Per value signal ``(name, minimum, maximum, lowest, highest)``: the DBC range, and
        the decoded values of the smallest and the largest raw value inside it (`raw_limits`);
        the packer refuses what is outside both ``[minimum, maximum]`` and ``[lowest,
        highest]`` and sends the rest inside ``[lowest, highest]``, the parser accepts
        ``[lowest, highest]``."""
        self.signal_names = frozenset(entry[0] for entry in self.value_signals)
        self.lsb: dict[str, float] = {
            s.name: 0.0 if s.conversion.is_float else abs(float(s.scale))
            for s in message.signals if s.name in self.signal_names}
        """Per value signal, its resolution in physical units (0 for a float signal): how far
        beyond ``[lowest, highest]`` the packer still rounds onto the grid."""
        cycle_time_ms = message.cycle_time or 0
        self.cycle_time_ns: int = int(cycle_time_ms) * 1_000_000


def raw_limits(signal: cantools.database.can.Signal, minimum: float,
               maximum: float) -> tuple[float, float]:
    """Decoded values of the smallest and the largest raw value inside a signal's DBC range.

    A raw value is an integer, its physical value ``raw * factor + offset`` a float. Where a
    limit is a whole number of LSBs, the limit's raw value can still decode to a float a hair
    beyond it (factor 0.1, raw 73: ``7.300000000000001`` > 7.3), and where it is not (2.27 with
    factor 0.1), rounding a value inside the range can land on a raw value outside it (2.27 ->
    23 -> 2.3). Checking against these two decoded values instead of the stated limits makes
    the receive check exact in raw units and lets the packer keep every frame inside it.

    Parameters
    ----------
    signal : cantools.database.can.Signal
        An integer or float signal.
    minimum, maximum : float
        Its DBC range in physical units (-inf/inf where the DBC gives none).

    Returns
    -------
    lowest, highest : float
        Physical values, as cantools decodes them, of raw values the signal's bits can carry
        (an unbounded side ends where the bits do); ``(minimum, maximum)`` for a float signal
        or a range that holds no raw value.
    """
    conversion = signal.conversion
    scale, offset = float(signal.scale), float(signal.offset)
    if conversion.is_float or scale == 0.0:
        return minimum, maximum
    ends = sorted(((minimum - offset) / scale, (maximum - offset) / scale))
    # a hair of tolerance, so 7.3 / 0.1 = 72.99999999999999 counts as raw 73
    low = ends[0] if math.isinf(ends[0]) else math.ceil(ends[0] - max(1e-9, abs(ends[0]) * 1e-12))
    high = ends[1] if math.isinf(ends[1]) else math.floor(ends[1] + max(1e-9, abs(ends[1]) * 1e-12))
    # and no wider than the bits carry (a 12-bit signed signal holds -2048..2047, whatever
    # range the DBC states): beyond them cantools refuses the value with an OverflowError
    bits_low, bits_high = ((-(1 << (signal.length - 1)), (1 << (signal.length - 1)) - 1)
                           if signal.is_signed else (0, (1 << signal.length) - 1))
    low, high = max(low, bits_low), min(high, bits_high)
    if low > high:
        return minimum, maximum
    decoded = sorted(float(conversion.raw_to_scaled(raw, False)) for raw in (low, high))
    return decoded[0], decoded[1]


def message_specs(db: cantools.database.Database) -> dict[str, MessageSpec]:
    return {message.name: MessageSpec(message) for message in db.messages}
