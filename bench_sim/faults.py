"""Fault injection on the simulated ECU's transmit path.

Each :class:`FaultSpec` names one kind of fault, the messages it hits, and when: a time window
``[t_start_s, t_end_s)`` of simulation time (default the whole run) and, inside it, a
probability ``rate`` per frame (default 1: every frame). :class:`FaultInjector` applies them
where a real fault would happen:

============== ============================================================ ==================
kind           what happens to a hit frame                                  receiver sees
============== ============================================================ ==================
drop           not sent                                                     lost frames (counter)
delay          sent ``delay_s`` later (after newer frames)                  counter jumps/repeats
duplicate      sent twice                                                   counter repeat
reorder        held back and sent after the next frame of its message      counter jump, repeat
corrupt_crc    CRC byte inverted                                            CRC error
freeze_counter AliveCounter stays at its value when the fault began; the    counter repeats
               first frame after the window continues from it with +1
stuck_sensor   value signal frozen at its value when the fault began (or    nothing: valid frames
               ``value``), with valid counter and CRC                       (plausibility only)
out_of_range   value signal set to ``value`` (outside the DBC range,        range error
               default 1.5 x the maximum), encoded raw, valid counter, CRC
wrong_dlc      payload cut (or padded) to ``dlc`` bytes                     DLC error
bus_silence    nothing at all is sent by the ECU (delayed or reordered      timeouts
               frames due inside the silence are lost)
============== ============================================================ ==================

Several faults on one frame combine the same way whatever their order in the list: the
content faults (stuck_sensor, out_of_range, freeze_counter, corrupt_crc, wrong_dlc) change the
frame, each kind once; then its fate: ``drop`` wins over everything, else ``duplicate`` makes
two copies that share the rest of the fate, ``delay`` (before ``reorder``) decides when they
leave. ``bus_silence`` wins over all. Two faults of one kind on one message whose settings
differ may not overlap in time (:func:`check_overlaps`).

Random choices come from one seeded generator, so a run is reproducible. The injector counts
every frame it hit, per kind (``counts``), for the simulator's log and the tests.

Specs come from scenario files (``[[faults]]`` tables) or from the command line
(``--fault KIND[:key=value,...]``, see :func:`parse_fault`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace

import can
import cantools
import numpy as np

from eps_rt.codec import COUNTER_SIGNAL, CRC_SIGNAL, Packer, load_dbc
from eps_rt.crc import e2e_crc
from eps_rt.errors import ConfigError

FAULT_KINDS = ("drop", "delay", "duplicate", "reorder", "corrupt_crc", "freeze_counter",
               "stuck_sensor", "out_of_range", "wrong_dlc", "bus_silence")
SENSOR_MESSAGES = ("EPS_TorqueSensor", "EPS_RotorVelocity")
VALUE_SIGNALS = {"EPS_TorqueSensor": "TorsionBarTorque", "EPS_RotorVelocity": "RotorVelocity",
                 "EPS_RackForce": "RackForce", "EPS_SteeringAngle": "SteeringWheelAngle",
                 "EPS_VehicleSpeed": "VehicleSpeed",
                 "EPS_TorqueReference": "SteeringTorqueReference"}
"""The value signal that stuck_sensor and out_of_range act on, per message."""


@dataclass(frozen=True)
class FaultSpec:
    """One fault: kind, messages, time window and rate.

    Attributes
    ----------
    kind : str
        One of :data:`FAULT_KINDS`.
    messages : tuple of str
        DBC messages hit; default the two sensor messages. ``bus_silence`` silences every
        message whatever this says.
    rate : float
        Probability per frame inside the window, 0..1 (default 1: every frame).
    t_start_s, t_end_s : float
        Window of simulation time [s] (seconds since the scenario started); default the whole
        run. ``t_end_s`` is exclusive.
    delay_s : float
        ``delay``: how long a hit frame is held [s] (default 5 ms).
    value : float or None
        ``stuck_sensor``: the stuck value (default: the value when the fault began);
        ``out_of_range``: the value sent (default 1.5 x the signal's DBC maximum).
    dlc : int or None
        ``wrong_dlc``: the payload length sent (default the message length minus 1).
    """

    kind: str
    messages: tuple[str, ...] = SENSOR_MESSAGES
    rate: float = 1.0
    t_start_s: float = 0.0
    t_end_s: float = math.inf
    delay_s: float = 0.005
    value: float | None = None
    dlc: int | None = None

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ConfigError(f"unknown fault kind {self.kind!r} (known: {', '.join(FAULT_KINDS)})")
        if not 0.0 <= self.rate <= 1.0:
            raise ConfigError(f"fault {self.kind}: rate = {self.rate!r} outside [0, 1]")
        if not self.t_start_s < self.t_end_s:
            raise ConfigError(f"fault {self.kind}: window [{self.t_start_s}, {self.t_end_s}) "
                              "is empty")
        if self.delay_s < 0.0 or not math.isfinite(self.delay_s):
            raise ConfigError(f"fault {self.kind}: delay_s = {self.delay_s!r} must be >= 0")
        if self.value is not None and not math.isfinite(self.value):
            raise ConfigError(f"fault {self.kind}: value = {self.value!r} must be finite")
        if self.dlc is not None and not 0 <= self.dlc <= 8:
            raise ConfigError(f"fault {self.kind}: dlc = {self.dlc!r} outside 0..8")
        if not self.messages:
            raise ConfigError(f"fault {self.kind}: no message named")

    def active(self, t_s: float) -> bool:
        """True inside the window."""
        return self.t_start_s <= t_s < self.t_end_s

    def hits(self, name: str, t_s: float) -> bool:
        """True if message ``name`` at ``t_s`` falls under this fault (before the rate draw)."""
        return self.active(t_s) and (self.kind == "bus_silence" or name in self.messages)


_FLOAT_KEYS = ("rate", "t_start_s", "t_end_s", "delay_s", "value")


def fault_from_mapping(values: Mapping[str, object], source: str = "fault") -> FaultSpec:
    """A :class:`FaultSpec` from a scenario file's ``[[faults]]`` table.

    Keys: ``kind`` (required), ``messages`` (list of names), ``rate``, ``t_start_s``,
    ``t_end_s``, ``delay_s``, ``value``, ``dlc``.

    Raises
    ------
    ConfigError
        Unknown key, wrong type or value (the message names ``source`` and the key).
    """
    data = dict(values)
    kind = data.pop("kind", None)
    if not isinstance(kind, str):
        raise ConfigError(f"{source}: 'kind' must be one of {', '.join(FAULT_KINDS)}")
    kwargs: dict[str, object] = {}
    for key, raw in data.items():
        if key == "messages":
            names = [raw] if isinstance(raw, str) else raw
            if not isinstance(names, list | tuple) or not all(isinstance(n, str) for n in names):
                raise ConfigError(f"{source}: 'messages' must be a list of DBC message names")
            kwargs["messages"] = tuple(names)
        elif key in _FLOAT_KEYS:
            if isinstance(raw, bool) or not isinstance(raw, int | float) or (
                    key in ("t_start_s", "t_end_s") and math.isnan(raw)):
                raise ConfigError(f"{source}: '{key}' must be a number, got {raw!r}")
            kwargs[key] = float(raw)
        elif key == "dlc":
            if isinstance(raw, bool) or not isinstance(raw, int):
                raise ConfigError(f"{source}: 'dlc' must be an integer, got {raw!r}")
            kwargs["dlc"] = raw
        else:
            raise ConfigError(f"{source}: unknown key '{key}' (known: kind, messages, "
                              f"{', '.join(_FLOAT_KEYS)}, dlc)")
    try:
        spec = FaultSpec(kind, **kwargs)  # type: ignore[arg-type]
    except ConfigError as error:
        raise ConfigError(f"{source}: {error}") from None
    db = load_dbc()
    unknown = [n for n in spec.messages if n not in {m.name for m in db.messages}]
    if unknown:
        raise ConfigError(f"{source}: unknown CAN message {unknown[0]!r} (not in the DBC)")
    if spec.kind in ("stuck_sensor", "out_of_range") and spec.value is not None:
        # a stuck sensor sends valid frames, so its value must fit the DBC range; an
        # out-of-range value must not (it would send valid frames)
        must_fit = spec.kind == "stuck_sensor"
        for name in spec.messages:
            signal = VALUE_SIGNALS.get(name)
            if signal is None:
                continue
            limits = db.get_message_by_name(name).get_signal_by_name(signal)
            if (limits.minimum <= spec.value <= limits.maximum) == must_fit:
                continue
            where = (f"DBC range [{limits.minimum:g}, {limits.maximum:g}] of "
                     f"{name}.{signal}")
            raise ConfigError(
                f"{source}: stuck_sensor value = {spec.value:g} outside the {where} "
                f"(out_of_range sends such values)" if must_fit else
                f"{source}: out_of_range value = {spec.value:g} is inside the {where} "
                f"(stuck_sensor sends such values)")
    if spec.kind == "wrong_dlc" and spec.dlc is not None:
        for name in spec.messages:  # the right length would be a valid frame
            if db.get_message_by_name(name).length == spec.dlc:
                raise ConfigError(f"{source}: wrong_dlc dlc = {spec.dlc} is the length of "
                                  f"{name}, so its frames would be valid")
    return spec


_SETTING = {"delay": "delay_s", "stuck_sensor": "value", "out_of_range": "value",
            "wrong_dlc": "dlc", "freeze_counter": None}
"""Kinds whose overlap with another fault of the kind on one message is ambiguous when this
setting differs (freeze_counter, and stuck_sensor at its onset value: always, each freezes
its own onset)."""


def check_overlaps(specs: Iterable[FaultSpec], labels: Iterable[str], source: str) -> None:
    """Refuse two faults of one kind on one message at one time whose settings differ.

    Which of them would apply to a frame is an accident of the list order (the later stuck
    value, the earlier delay), so the configuration is refused instead. Faults that act the
    same either way (drop, duplicate, reorder, corrupt_crc, bus_silence, or equal settings) may
    overlap: a background rate and a window of the same kind is a normal set-up.

    Raises
    ------
    ConfigError
        Naming ``source``, both faults (``labels``), the message and the common window.
    """
    items = list(zip(specs, labels, strict=True))
    for i, (a, label_a) in enumerate(items):
        if a.kind not in _SETTING:
            continue
        setting = _SETTING[a.kind]
        for b, label_b in items[:i]:
            onset = a.kind == "stuck_sensor" and (a.value is None or b.value is None)
            if b.kind != a.kind or (setting is not None and not onset
                                    and getattr(a, setting) == getattr(b, setting)):
                continue
            common = [n for n in b.messages if n in a.messages]
            lo, hi = max(a.t_start_s, b.t_start_s), min(a.t_end_s, b.t_end_s)
            if not common or lo >= hi:
                continue
            why = ("each freezes its own onset counter" if setting is None else
                   "each freezes its own onset value" if onset else
                   f"{setting} {getattr(b, setting)!r} and {getattr(a, setting)!r}")
            raise ConfigError(f"{source}: {label_b} and {label_a}: two {a.kind} faults on "
                              f"{common[0]} overlap in [{lo:g}, {hi:g}) s ({why}; which one "
                              "applies would depend on their order): make the windows "
                              "disjoint or merge them")


def parse_fault(text: str) -> FaultSpec:
    """A :class:`FaultSpec` from the command-line form ``KIND[:key=value,...]``.

    Keys as in :func:`fault_from_mapping`, plus the short forms ``window=START-END`` [s],
    ``start``/``end`` [s], ``delay_ms`` and ``messages=A+B``. Examples:
    ``drop:rate=0.05``, ``bus_silence:window=2.0-2.5``,
    ``stuck_sensor:messages=EPS_TorqueSensor,start=1.0``.
    """
    kind, _, rest = text.partition(":")
    values: dict[str, object] = {"kind": kind.strip()}
    seen: set[str] = set()
    for item in filter(None, (part.strip() for part in rest.split(","))):
        key, sep, raw = item.partition("=")
        if not sep:
            raise ConfigError(f"--fault {text!r}: expected key=value, got {item!r}")
        key = key.strip()
        raw = raw.strip()
        targets = {"window": ("t_start_s", "t_end_s"), "start": ("t_start_s",),
                   "end": ("t_end_s",), "delay_ms": ("delay_s",)}.get(key, (key,))
        twice = [t for t in targets if t in seen]
        if twice:  # the last one would silently win
            raise ConfigError(f"--fault {text!r}: {key} sets {twice[0]} a second time")
        seen.update(targets)
        try:
            if key == "window":
                start, _, end = raw.partition("-")
                values["t_start_s"], values["t_end_s"] = float(start), float(end)
            elif key in ("start", "end"):
                values["t_start_s" if key == "start" else "t_end_s"] = float(raw)
            elif key == "delay_ms":
                values["delay_s"] = float(raw) / 1000.0
            elif key == "messages":
                values["messages"] = [n for n in raw.split("+") if n]
            elif key == "dlc":
                values["dlc"] = int(raw)
            else:
                values[key] = float(raw)
        except ValueError:
            raise ConfigError(f"--fault {text!r}: {key} = {raw!r} is not a number") from None
    return fault_from_mapping(values, f"--fault {text!r}")


@dataclass
class _Held:
    release_t_s: float
    order: int
    msg: can.Message


@dataclass
class FaultInjector:
    """Applies :class:`FaultSpec` s to the frames the simulated ECU sends.

    Parameters
    ----------
    specs : iterable of FaultSpec
    seed : int
        Seed of the random draws (``rate`` < 1).
    db : cantools Database, optional
        The contract (default the shipped DBC).

    Attributes
    ----------
    counts : dict of str to int
        Frames hit so far, per fault kind.
    """

    specs: tuple[FaultSpec, ...] = ()
    seed: int = 0
    db: cantools.database.Database | None = None
    counts: dict[str, int] = field(default_factory=lambda: dict.fromkeys(FAULT_KINDS, 0))

    def __post_init__(self) -> None:
        self.specs = tuple(self.specs)
        self.db = self.db if self.db is not None else load_dbc()
        self._rng = np.random.default_rng(self.seed)
        self._held: list[_Held] = []
        self._reorder: dict[str, list[can.Message]] = {}
        self._frozen_counter: dict[tuple[int, str], int] = {}
        self._stuck_value: dict[tuple[int, str], float] = {}
        self._order = 0

    @property
    def enabled(self) -> bool:
        """True if any fault is configured."""
        return bool(self.specs)

    def _draw(self, spec: FaultSpec) -> bool:
        return spec.rate >= 1.0 or (spec.rate > 0.0 and self._rng.random() < spec.rate)

    def transmit(self, name: str, values: Mapping[str, float], t_s: float,
                 packer: Packer) -> list[can.Message]:
        """Encode message ``name`` through the faults active at ``t_s``.

        Parameters
        ----------
        name : str
            DBC message name.
        values : mapping
            Its value signals, physical units, inside the DBC range.
        t_s : float
            Scenario time [s].
        packer : eps_rt.codec.Packer
            The ECU's packer (its rolling counters).

        Returns
        -------
        list of can.Message
            Frames to send now for this message: none, the frame (twice if duplicated),
            and after it the frames reorder held back; delayed frames come from :meth:`due`.
        """
        hits = [(k, s) for k, s in enumerate(self.specs) if s.hits(name, t_s) and self._draw(s)]
        if not hits:
            self._forget_onsets(name, t_s)
            # a frame held by reorder goes out after the newer one
            return [packer.pack(name, values), *self._reorder.pop(name, [])]
        kinds = {s.kind for _, s in hits}
        if "bus_silence" in kinds:
            self.counts["bus_silence"] += 1
            packer.pack(name, values)  # the sender's counter runs on while it is unheard
            self._reorder.pop(name, None)   # it would have left with this frame: lost too
            return []
        values = dict(values)
        counter = None
        raw_override = None
        applied: set[str] = set()
        for index, spec in hits:
            if spec.kind in applied:    # overlapping faults of one kind act once (equal settings)
                continue
            applied.add(spec.kind)
            signal = VALUE_SIGNALS.get(name)
            if spec.kind == "stuck_sensor" and signal in values:
                key = (index, name)
                stuck = self._stuck_value.setdefault(
                    key, values[signal] if spec.value is None else spec.value)
                values[signal] = stuck
                self.counts["stuck_sensor"] += 1
            elif spec.kind == "out_of_range" and signal in values:
                maximum = self.db.get_message_by_name(name).get_signal_by_name(signal).maximum
                raw_override = (signal, 1.5 * float(maximum) if spec.value is None
                                else spec.value)
                self.counts["out_of_range"] += 1
            elif spec.kind == "freeze_counter":
                key = (index, name)
                if key in self._frozen_counter:
                    counter = self._frozen_counter[key]
                else:   # the onset frame is sent as normal; its counter is then the frozen one
                    self._frozen_counter[key] = packer.next_counter(name)
                self.counts["freeze_counter"] += 1
        if raw_override is not None:
            msg = self._pack_raw(name, values, raw_override, packer, counter)
        else:
            msg = packer.pack(name, values, counter=counter)
        return self._frame_faults(name, msg, t_s, [s for _, s in hits])

    def _forget_onsets(self, name: str, t_s: float) -> None:
        """Outside a window, stuck values and frozen counters start afresh next time."""
        for index, spec in enumerate(self.specs):
            if not spec.active(t_s):
                self._stuck_value.pop((index, name), None)
                self._frozen_counter.pop((index, name), None)

    def _pack_raw(self, name: str, values: dict[str, float], override: tuple[str, float],
                  packer: Packer, counter: int | None) -> can.Message:
        """Encode with one signal outside its DBC range (cantools non-strict), valid E2E."""
        message = self.db.get_message_by_name(name)
        signal, value = override
        in_range = dict(values)
        in_range[signal] = 0.0
        good = packer.pack(name, in_range, counter=counter)  # advances the rolling counter
        crc_index = message.get_signal_by_name(CRC_SIGNAL).start // 8
        decoded = message.decode(bytes(good.data), decode_choices=False, scaling=False)
        raw = dict(decoded)
        scale = message.get_signal_by_name(signal)
        raw[signal] = round((value - scale.offset) / scale.scale)
        bits = scale.length
        limit = (1 << (bits - 1)) - 1 if scale.is_signed else (1 << bits) - 1
        raw[signal] = max(-limit - 1 if scale.is_signed else 0, min(limit, raw[signal]))
        raw[COUNTER_SIGNAL] = decoded[COUNTER_SIGNAL]
        data = bytearray(message.encode(raw, scaling=False, strict=False))
        data[crc_index] = e2e_crc(message.frame_id, data, crc_index)
        return can.Message(arbitration_id=message.frame_id, is_extended_id=False,
                           data=bytes(data), check=False)

    def _frame_faults(self, name: str, msg: can.Message, t_s: float,
                      hits: list[FaultSpec]) -> list[can.Message]:
        """The content faults on ``msg``, then its fate: order-independent (module docstring)."""
        kinds = {spec.kind: spec for spec in reversed(hits)}    # the first spec of each kind
        if "corrupt_crc" in kinds:         # once: a second inversion would restore the CRC
            crc_index = (self.db.get_message_by_name(name)
                         .get_signal_by_name(CRC_SIGNAL).start // 8)
            data = bytearray(msg.data)
            data[crc_index] ^= 0xFF
            msg.data = data
            self.counts["corrupt_crc"] += 1
        if "wrong_dlc" in kinds:           # once: the default dlc is relative to the length
            spec = kinds["wrong_dlc"]
            length = len(msg.data) - 1 if spec.dlc is None else spec.dlc
            msg.data = bytearray(bytes(msg.data[:length]).ljust(length, b"\x00"))
            msg.dlc = length
            self.counts["wrong_dlc"] += 1
        if "drop" in kinds:                 # a lost frame is lost, whatever else hit it
            self.counts["drop"] += 1
            return []
        frames = [msg]
        if "duplicate" in kinds:            # both copies then share the frame's fate
            self.counts["duplicate"] += 1
            frames.append(self._copy(msg))
        if "delay" in kinds:
            self.counts["delay"] += 1
            for frame in frames:
                self._hold(t_s + kinds["delay"].delay_s, frame)
            return []
        if "reorder" in kinds:
            self.counts["reorder"] += 1
            previous = self._reorder.pop(name, None)
            if previous is not None:    # two in a row: the newer first, then the older
                return [*frames, *previous]
            self._reorder[name] = frames
            return []
        return [*frames, *self._reorder.pop(name, [])]   # a held frame after the newer one

    @staticmethod
    def _copy(msg: can.Message) -> can.Message:
        return can.Message(arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                           data=bytes(msg.data), dlc=msg.dlc, check=False)

    def _hold(self, release_t_s: float, msg: can.Message) -> None:
        self._order += 1
        self._held.append(_Held(release_t_s, self._order, msg))

    def due(self, t_s: float) -> list[can.Message]:
        """Delayed frames whose release time has come by ``t_s``, oldest first."""
        if not self._held:
            return []
        ready = sorted((h for h in self._held if h.release_t_s <= t_s + 1e-12),
                       key=lambda h: (h.release_t_s, h.order))
        if ready:
            self._held = [h for h in self._held if h.release_t_s > t_s + 1e-12]
        silences = [s for s in self.specs if s.kind == "bus_silence" and s.active(t_s)]
        out = []
        for held in ready:      # released into a bus silence: the ECU is off the bus, lost
            if any(self._draw(s) for s in silences):
                self.counts["bus_silence"] += 1
            else:
                out.append(held.msg)
        return out


def with_window(spec: FaultSpec, t_start_s: float, t_end_s: float) -> FaultSpec:
    """A copy of ``spec`` restricted to ``[t_start_s, t_end_s)``."""
    return replace(spec, t_start_s=t_start_s, t_end_s=t_end_s)


def specs_from_list(items: Iterable[Mapping[str, object]], source: str) -> tuple[FaultSpec, ...]:
    """Every ``[[faults]]`` table of a scenario file."""
    specs = tuple(fault_from_mapping(item, f"{source} faults[{k}]")
                  for k, item in enumerate(items))
    check_overlaps(specs, [f"faults[{k}]" for k in range(len(specs))], source)
    return specs
