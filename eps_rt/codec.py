"""CAN codec of the eps-rt contract: a packer and a parser with E2E protection.

`load_dbc` (from `eps_rt.dbc`, the contract as a model) is re-exported here.

Split by direction as opendbc does: `Packer` turns physical values into frames and fills the
``AliveCounter`` and ``CRC`` of every message in one place; `Parser` checks every received frame
(unknown ID, remote/error frame, DLC, CRC, counter, DBC range) and hands on only frames that pass
them all, counting each rejection per message and kind in `MessageHealth`. Both are pure: no bus
I/O, so the same code runs live, in lockstep simulation and on a replayed log. Encoding and
decoding go through cantools.

E2E rule (``dbc/eps.dbc``): the ``CRC`` byte is CRC-8/SAE-J1850 over the frame ID as two bytes,
little-endian, then every payload byte except the CRC byte (`eps_rt.crc.e2e_crc`); the 4-bit
``AliveCounter`` advances by one per frame, modulo 16.

Counter policy of the parser (AUTOSAR E2E's MaxDeltaCounter, ``max_counter_jump``): with
``delta = (counter - previous) mod 16``, ``delta == 0`` is a repeated frame (a stuck or replaying
sender) and is rejected; ``1 <= delta <= max_counter_jump`` is accepted (``delta - 1`` frames are
counted as lost); a larger jump is rejected as ``counter_jumps`` and the parser re-synchronises
on it, so the next frame in sequence is accepted again. ``lost_frames`` adds ``delta - 1`` for
a rejected jump too (dropped frames are what a jump usually means); a 4-bit counter cannot tell
14 lost frames from one late, reordered frame (delta 15), so a reordering counts 14. The default
``max_counter_jump = 1`` rejects every jump: after a loss, one frame in sequence is needed
before values flow again, which costs one sample of age and never a stream of rejections. Each
repeated frame counts once in ``counter_repeats`` (a stuck counter: one per frame). The first
frame of a message, and the first after `Parser.reset`, is accepted with any counter; the parser
knows no clock, so the first frame after a silence is checked against the last one before it
(a sender that restarted its counter costs one rejected frame).

Hot path: `Packer` validates the value signals itself (present, real numbers, finite, inside
the DBC range) and then encodes with cantools ``strict=False``; that is the same check as
``strict=True`` for these flat messages at about a third of the cost (see
``scripts/bench_codec.py``). Values are rounded to the nearest raw value (cantools' ``round``),
never truncated. Range checks are exact in raw units (`eps_rt.dbc.raw_limits`): the parser
accepts exactly the raw values inside the DBC range, and the packer, which refuses a value
beyond the range, sends one inside it as a raw value inside it even where a limit lies between
two LSBs (for the shipped DBC, whose limits are whole LSBs, that is plain rounding).
"""

from __future__ import annotations

import numbers
import operator
import sys
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, field
from typing import NamedTuple

import can
import cantools

from eps_rt.crc import e2e_crc
from eps_rt.dbc import (
    CAN_ERR_BUSOFF,
    COUNTER_MODULO,
    COUNTER_SIGNAL,
    CRC_SIGNAL,
    MessageSpec,
    load_dbc,
    message_specs,
)
from eps_rt.errors import CodecError

__all__ = [
    "CAN_ERR_BUSOFF",
    "COUNTER_MODULO",
    "COUNTER_SIGNAL",
    "CRC_SIGNAL",
    "BusHealth",
    "CodecError",
    "DecodedFrame",
    "MessageHealth",
    "Packer",
    "Parser",
    "load_dbc",
]

class Packer:
    """Encode physical values into E2E-protected frames (one rolling counter per message).

    Parameters
    ----------
    db : cantools.database.Database, optional
        The contract; default `load_dbc()`.

    Examples
    --------
    >>> packer = Packer()
    >>> msg = packer.pack("EPS_MotorTorqueCmd", {"MotorTorqueRequest": 1.5, "ControlActive": 1})
    >>> hex(msg.arbitration_id), msg.dlc
    ('0xa4', 4)
    """

    def __init__(self, db: cantools.database.Database | None = None) -> None:
        self._specs = message_specs(db if db is not None else load_dbc())
        self._counters: dict[str, int] = dict.fromkeys(self._specs, 0)

    def frame_id(self, name: str) -> int:
        """Frame ID of message ``name`` (raises CodecError for an unknown name)."""
        return self._spec(name).frame_id

    def sendable_range(self, name: str, signal: str) -> tuple[float, float]:
        """The physical values [lowest, highest] that value signal ``signal`` of message
        ``name`` is sent within: the decoded extreme raw values inside its DBC range, no wider
        than its bits carry (`eps_rt.dbc.raw_limits`). CodecError for an unknown name."""
        for entry in self._spec(name).value_signals:
            if entry[0] == signal:
                return entry[3], entry[4]
        raise CodecError(f"{name}: no value signal {signal!r}")

    def next_counter(self, name: str) -> int:
        """The AliveCounter the next `pack` of ``name`` will use, 0..15."""
        self._spec(name)
        return self._counters[name]

    def reset_counters(self) -> None:
        """Restart every rolling counter at 0 (a sender restart)."""
        for name in self._counters:
            self._counters[name] = 0

    def _spec(self, name: str) -> MessageSpec:
        try:
            return self._specs[name]
        except KeyError:
            raise CodecError(f"unknown CAN message {name!r} (not in the DBC)") from None

    def pack_data(
        self, name: str, values: Mapping[str, float], *, counter: int | None = None
    ) -> tuple[int, bytes]:
        """Encode message ``name``; fill AliveCounter and CRC.

        Parameters
        ----------
        name : str
            DBC message name, e.g. ``"EPS_MotorTorqueCmd"``.
        values : mapping of str to float
            Every value signal of the message (all signals except AliveCounter and CRC), in
            physical units (Nm, rad/s, ...). Each must be finite and inside its DBC range.
        counter : int, optional
            Use this AliveCounter (0..15) instead of the rolling one, without advancing it
            (fault injection: repeated or jumping counters).

        Returns
        -------
        frame_id : int
            11-bit ID.
        data : bytes, shape (dlc,)
            The payload with counter and CRC filled.

        Raises
        ------
        CodecError
            Unknown message, a missing, extra, non-finite or out-of-range signal value, or a
            value more than one LSB beyond what the signal's bits carry.
        """
        spec = self._spec(name)
        if len(values) != len(spec.value_signals) or not spec.signal_names.issuperset(values):
            self._raise_signal_set(spec, values)
        data = dict(values)
        for signal, minimum, maximum, lowest, highest in spec.value_signals:
            value = data[signal]
            if type(value) is not float and type(value) is not int:
                # bool and numpy scalars (float32, int64, bool, ...): cantools encodes only
                # int and float (anything else ended in an AttributeError inside it); arrays,
                # strings and complex numbers are not a signal value
                if not isinstance(value, numbers.Real) and not _is_numpy_bool(value):
                    raise CodecError(f"{name}.{signal} = {value!r} is not a number")
                value = data[signal] = float(value)
            # written so that NaN fails too (every comparison with NaN is false); a hair
            # beyond a limit that is a whole LSB is the decoded value of the limit's own raw
            # value (factor 0.1: 73 * 0.1 = 7.300000000000001 > 7.3), as the core's clamp
            # computes it: sendable, and inside what the parser accepts
            if not minimum <= value <= maximum and not lowest <= value <= highest:
                raise CodecError(
                    f"{name}.{signal} = {value!r} outside its DBC range [{minimum:g}, {maximum:g}]"
                )
            # a limit between two LSBs: the nearest raw value inside it, not the one beyond
            # that rounding gives (never true for the shipped DBC, whose limits are whole LSBs);
            # more than one LSB beyond is a value the signal's bits cannot carry (a user DBC
            # whose stated range is wider than its bits): refused, not sent as another value
            if value > highest or value < lowest:
                bound = highest if value > highest else lowest
                # (a hair of tolerance: 2.048 - 2.047 is 0.000999... in floats)
                if abs(value - bound) >= spec.lsb[signal] * (1.0 - 1e-9):
                    raise CodecError(
                        f"{name}.{signal} = {value!r} beyond what its bits carry "
                        f"[{lowest:g}, {highest:g}] (its DBC range [{minimum:g}, {maximum:g}] "
                        f"is wider than the signal's length)")
                data[signal] = bound
        if counter is None:
            counter = self._counters[name]
            self._counters[name] = (counter + 1) % COUNTER_MODULO
        else:
            # an integer, numpy's too; a float such as 1.5 was rounded by cantools to another
            # counter than the one asked for, and a string escaped as a TypeError
            try:
                counter = operator.index(counter)
            except TypeError:
                raise CodecError(
                    f"{name}.{COUNTER_SIGNAL} = {counter!r} is not an integer") from None
            if not 0 <= counter < COUNTER_MODULO:
                raise CodecError(f"{name}.{COUNTER_SIGNAL} = {counter!r} outside [0, 15]")
        data[COUNTER_SIGNAL] = counter
        data[CRC_SIGNAL] = 0
        payload = bytearray(spec.message.encode(data, strict=False))
        payload[spec.crc_index] = e2e_crc(spec.frame_id, payload, spec.crc_index)
        return spec.frame_id, bytes(payload)

    def pack(
        self, name: str, values: Mapping[str, float], *, counter: int | None = None
    ) -> can.Message:
        """Encode message ``name`` as a `can.Message` (standard ID, in the DBC's frame format:
        CAN FD for a message whose VFrameFormat is FD, as the `Parser` requires); see
        `pack_data`."""
        frame_id, data = self.pack_data(name, values, counter=counter)
        return can.Message(
            arbitration_id=frame_id, is_extended_id=False, is_fd=self._specs[name].is_fd,
            data=data, check=False
        )

    @staticmethod
    def _raise_signal_set(spec: MessageSpec, values: Mapping[str, float]) -> None:
        missing = sorted(spec.signal_names - set(values))
        if missing:
            raise CodecError(f"{spec.name}: missing signal value(s) {', '.join(missing)}")
        extra = sorted(set(values) - spec.signal_names)
        filled = [s for s in extra if s in (COUNTER_SIGNAL, CRC_SIGNAL)]
        if filled:
            raise CodecError(f"{spec.name}: {', '.join(filled)} is filled by the packer")
        raise CodecError(f"{spec.name}: unknown signal(s) {', '.join(extra)}")


def _is_numpy_bool(value: object) -> bool:
    """numpy's bool scalar (``x > 0`` of numpy values): not a `numbers.Real` as Python's bool
    is, but the same 0/1. numpy is loaded whenever such a value exists, so it is not imported
    here."""
    numpy = sys.modules.get("numpy")
    return numpy is not None and isinstance(value, numpy.bool_)


class DecodedFrame(NamedTuple):
    """One received frame that passed every check (a named tuple: cheap to create).

    Attributes
    ----------
    name : str
        DBC message name.
    frame_id : int
        11-bit ID.
    values : dict of str to float
        Value signals in physical units (AliveCounter and CRC left out); enumerated signals
        as their integer codes.
    t_ns : int
        Receive time given to `Parser.feed` (monotonic ns).
    counter : int
        The frame's AliveCounter.
    lost_frames : int
        Frames missing before this one according to the counter (0 when in sequence).
    """

    name: str
    frame_id: int
    values: dict[str, float]
    t_ns: int
    counter: int
    lost_frames: int = 0


@dataclass(slots=True)
class MessageHealth:
    """Receive statistics of one message; each rejection counted by kind.

    ``rejected`` is the sum of every rejection kind; ``consecutive_rejects`` restarts at 0 with
    each valid frame (the safety layer thresholds it as "repeated E2E failures").
    """

    frames: int = 0
    valid: int = 0
    rejected: int = 0
    consecutive_rejects: int = 0
    dlc_errors: int = 0
    crc_errors: int = 0
    counter_repeats: int = 0
    counter_jumps: int = 0
    lost_frames: int = 0
    range_errors: int = 0
    remote_frames: int = 0
    format_errors: int = 0
    """CAN FD frames of a message the DBC defines as classic CAN (or classic of an FD one)."""
    last_valid_t_ns: int | None = None

    def as_dict(self) -> dict[str, int | None]:
        """The counters as a plain dict (for logs and reports)."""
        return asdict(self)


@dataclass(slots=True)
class BusHealth:
    """Frames that belong to no subscribed message."""

    error_frames: int = 0
    bus_off_frames: int = 0
    last_error_t_ns: int | None = None
    unknown_ids: dict[int, int] = field(default_factory=dict)
    """Count per ID of frames whose ID is not in the DBC (extended IDs keyed with bit 31 set)."""
    ignored: int = 0
    """Frames of DBC messages that this parser does not subscribe to."""

    @property
    def unknown_frames(self) -> int:
        """Total of `unknown_ids`."""
        return sum(self.unknown_ids.values())


class Parser:
    """Check and decode received frames; keep the newest valid sample of each message.

    Parameters
    ----------
    db : cantools.database.Database, optional
        The contract; default `load_dbc()`.
    messages : iterable of str, optional
        Messages this receiver subscribes to, at least one (CodecError, a ValueError, if none:
        `can_valid` would be True with nothing received); default every message of the DBC.
        Frames of other DBC messages are counted in ``bus_health.ignored`` and return None.
    timeouts_ns : mapping of str to int, optional
        Maximum sample age per message for `is_fresh`/`can_valid`; default 10 x the DBC's
        ``GenMsgCycleTime`` (10 ms for the 1 ms frames), 100 ms where the DBC gives none.
    max_counter_jump : int, default 1
        Largest accepted counter increment (AUTOSAR MaxDeltaCounter), 1..15; see the module
        docstring.

    Attributes
    ----------
    health : dict of str to MessageHealth
        Per subscribed message.
    bus_health : BusHealth
        Error frames, unknown IDs, ignored frames.
    """

    def __init__(
        self,
        db: cantools.database.Database | None = None,
        messages: Iterable[str] | None = None,
        *,
        timeouts_ns: Mapping[str, int] | None = None,
        max_counter_jump: int = 1,
    ) -> None:
        all_specs = message_specs(db if db is not None else load_dbc())
        names = list(all_specs) if messages is None else list(messages)
        unknown = [n for n in names if n not in all_specs]
        if unknown:
            raise CodecError(f"unknown CAN message(s) {', '.join(unknown)} (not in the DBC)")
        if not names:
            # can_valid() is all() of nothing, True for ever: a receiver that never heard a
            # frame would call its inputs valid
            raise CodecError("a Parser needs at least one message to subscribe to ("
                             + ("messages is empty" if messages is not None else
                                "the DBC has none") + "): with none, can_valid() is always True")
        if not 1 <= max_counter_jump < COUNTER_MODULO:
            raise CodecError(f"max_counter_jump = {max_counter_jump!r} outside [1, 15]")
        self.max_counter_jump = max_counter_jump
        self._by_id: dict[int, MessageSpec] = {all_specs[n].frame_id: all_specs[n] for n in names}
        self._known_ids = frozenset(s.frame_id for s in all_specs.values())
        timeouts = dict(timeouts_ns or {})
        bad = [n for n in timeouts if n not in names]
        if bad:
            raise CodecError(f"timeout given for unsubscribed message(s) {', '.join(bad)}")
        self.timeouts_ns: dict[str, int] = {
            n: int(timeouts.get(n, 10 * all_specs[n].cycle_time_ns or 100_000_000)) for n in names
        }
        self.health: dict[str, MessageHealth] = {n: MessageHealth() for n in names}
        self._health_by_id = {all_specs[n].frame_id: self.health[n] for n in names}
        self.bus_health = BusHealth()
        self._latest: dict[str, DecodedFrame | None] = dict.fromkeys(names)
        self._last_counter: dict[int, int | None] = dict.fromkeys(self._by_id)

    @property
    def messages(self) -> tuple[str, ...]:
        """Names of the subscribed messages."""
        return tuple(self.health)

    def reset(self) -> None:
        """Forget samples and counter history (not the statistics): the next frames resync."""
        for name in self._latest:
            self._latest[name] = None
        for frame_id in self._last_counter:
            self._last_counter[frame_id] = None

    def feed(self, msg: can.Message, t_ns: int) -> DecodedFrame | None:
        """Check one received frame; return it decoded only if it passes every check.

        Parameters
        ----------
        msg : can.Message
            As returned by ``bus.recv()``.
        t_ns : int
            Receive time on the caller's monotonic clock, ns (kept as the sample time).

        Returns
        -------
        DecodedFrame or None
            None for every rejected, ignored, unknown or error frame (counted).
        """
        if msg.is_error_frame:
            self.bus_health.error_frames += 1
            if msg.arbitration_id & CAN_ERR_BUSOFF:
                self.bus_health.bus_off_frames += 1
            self.bus_health.last_error_t_ns = t_ns
            return None
        return self.feed_data(
            msg.arbitration_id,
            msg.data,
            t_ns,
            is_extended_id=msg.is_extended_id,
            is_remote_frame=msg.is_remote_frame,
            dlc=msg.dlc,
            is_fd=msg.is_fd,
        )

    def feed_data(
        self,
        frame_id: int,
        data: bytes | bytearray,
        t_ns: int,
        *,
        is_extended_id: bool = False,
        is_remote_frame: bool = False,
        dlc: int | None = None,
        is_fd: bool = False,
    ) -> DecodedFrame | None:
        """`feed` for a frame given as ID and payload (replay of logged frames).

        ``dlc`` defaults to ``len(data)``; a frame whose ``dlc`` and payload length disagree
        is a DLC error; ``is_fd`` other than the DBC's frame format is a format error (on an
        FD bus a classic message sent as an FD frame is not the sender the contract names).
        """
        spec = None if is_extended_id else self._by_id.get(frame_id)
        if spec is None:
            if not is_extended_id and frame_id in self._known_ids:
                self.bus_health.ignored += 1
            else:
                key = frame_id | (1 << 31) if is_extended_id else frame_id
                self.bus_health.unknown_ids[key] = self.bus_health.unknown_ids.get(key, 0) + 1
            return None
        health = self._health_by_id[frame_id]
        health.frames += 1
        if is_remote_frame:
            health.remote_frames += 1
            return self._reject(health)
        if is_fd != spec.is_fd:
            health.format_errors += 1
            return self._reject(health)
        length = len(data)
        if length != spec.length or (dlc is not None and dlc != length):
            health.dlc_errors += 1
            return self._reject(health)
        if data[spec.crc_index] != e2e_crc(frame_id, data, spec.crc_index):
            health.crc_errors += 1
            return self._reject(health)
        counter = (data[spec.counter_byte] >> spec.counter_shift) & spec.counter_mask
        previous = self._last_counter[frame_id]
        self._last_counter[frame_id] = counter
        lost = 0
        if previous is not None:
            delta = (counter - previous) % COUNTER_MODULO
            if delta == 0:
                health.counter_repeats += 1
                return self._reject(health)
            lost = delta - 1
            health.lost_frames += lost
            if delta > self.max_counter_jump:
                health.counter_jumps += 1
                return self._reject(health)
        decoded = spec.message.decode(data, decode_choices=False, scaling=True)
        values = {}
        for signal, _, _, lowest, highest in spec.value_signals:
            value = decoded[signal]
            # in raw units: the decoded values of the extreme raw values inside the DBC range
            if not lowest <= value <= highest:
                health.range_errors += 1
                return self._reject(health)
            values[signal] = value
        frame = DecodedFrame(spec.name, frame_id, values, t_ns, counter, lost)
        health.valid += 1
        health.consecutive_rejects = 0
        health.last_valid_t_ns = t_ns
        self._latest[spec.name] = frame
        return frame

    @staticmethod
    def _reject(health: MessageHealth) -> None:
        health.rejected += 1
        health.consecutive_rejects += 1
        return None

    def latest(self, name: str) -> DecodedFrame | None:
        """Newest valid frame of message ``name`` (None before the first one)."""
        try:
            return self._latest[name]
        except KeyError:
            raise CodecError(f"CAN message {name!r} is not subscribed by this parser") from None

    def age_ns(self, name: str, now_ns: int) -> int | None:
        """Age of the newest valid sample of ``name`` at ``now_ns`` (None if none yet), ns."""
        frame = self.latest(name)
        return None if frame is None else now_ns - frame.t_ns

    def is_fresh(self, name: str, now_ns: int) -> bool:
        """True when ``name`` has a valid sample no older than its timeout."""
        age = self.age_ns(name, now_ns)
        return age is not None and age <= self.timeouts_ns[name]

    def can_valid(self, now_ns: int) -> bool:
        """True when every subscribed message has a fresh valid sample (opendbc's can_valid)."""
        return all(self.is_fresh(name, now_ns) for name in self._latest)
