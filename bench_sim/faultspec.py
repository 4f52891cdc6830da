"""What a fault is: :class:`FaultSpec`, read from scenario files and the command line.

Each :class:`FaultSpec` names one kind of fault (:data:`FAULT_KINDS`), the messages it hits,
and when: a time window ``[t_start_s, t_end_s)`` of simulation time (default the whole run)
and, inside it, a probability ``rate`` per frame (default 1: every frame).

Specs come from scenario files (``[[faults]]`` tables, :func:`specs_from_list`) or from the
command line (``--fault KIND[:key=value,...]``, see :func:`parse_fault`), checked against the
DBC. Two faults of one kind on one message whose settings differ may not overlap in time
(:func:`check_overlaps`).

Kept apart from the injector (:mod:`bench_sim.faults`, which also says what each kind does to
a frame) because scenario files and ``eps-sim run --fault`` read and check specs without a
bus, a packer or the random draws.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from eps_rt.codec import load_dbc
from eps_rt.errors import ConfigError, beyond_float, shown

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
        Probability per frame inside the window, in (0, 1] (default 1: every frame).
    t_start_s, t_end_s : float
        Window of simulation time [s] (seconds since the scenario started); default the whole
        run. ``t_end_s`` is exclusive.
    delay_s : float
        ``delay``: how long a hit frame is held [s] (default 5 ms), > 0. The ECU sends only at
        the start of its periods, so a held frame leaves with the first period at or after
        it: the delay is rounded up to whole periods (0.5 ms at 1 kHz is 1 ms).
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
            raise ConfigError(f"fault {self.kind}: rate = {self.rate!r} outside (0, 1]")
        if self.rate == 0.0:    # accepted, logged as a fault window, and never hit a frame
            raise ConfigError(f"fault {self.kind}: rate = 0 hits no frame (give a rate in "
                              "(0, 1], or leave the fault out)")
        if self.t_start_s < 0.0:
            # scenario time starts at 0; before an on_reference start the ECU tests faults at
            # t = -1, so start <= -1 acted before the scenario began and -1 < start < 0 not
            raise ConfigError(f"fault {self.kind}: window start {self.t_start_s:g} s is before "
                              "the scenario's start (scenario time counts from 0)")
        if not self.t_start_s < self.t_end_s:
            raise ConfigError(f"fault {self.kind}: window [{self.t_start_s}, {self.t_end_s}) "
                              "is empty")
        if self.delay_s < 0.0 or not math.isfinite(self.delay_s):
            raise ConfigError(f"fault {self.kind}: delay_s = {self.delay_s!r} must be >= 0")
        if self.kind == "delay" and self.delay_s == 0.0:   # counted as hits, changed nothing
            raise ConfigError("fault delay: delay_s = 0 delays nothing (a delay is held for "
                              "whole ECU periods, at least one: give delay_ms > 0)")
        if self.value is not None and not math.isfinite(self.value):
            raise ConfigError(f"fault {self.kind}: value = {self.value!r} must be finite")
        if self.dlc is not None and not 0 <= self.dlc <= 8:
            raise ConfigError(f"fault {self.kind}: dlc = {shown(self.dlc)} outside 0..8")
        if not self.messages:
            raise ConfigError(f"fault {self.kind}: no message named")

    def active(self, t_s: float) -> bool:
        """True inside the window."""
        return self.t_start_s <= t_s < self.t_end_s

    def hits(self, name: str, t_s: float) -> bool:
        """True if message ``name`` at ``t_s`` falls under this fault (before the rate draw)."""
        return self.active(t_s) and (self.kind == "bus_silence" or name in self.messages)


_FLOAT_KEYS = ("rate", "t_start_s", "t_end_s", "delay_s", "value")
_SETTING_OF = {"delay_s": ("delay",), "value": ("stuck_sensor", "out_of_range"),
               "dlc": ("wrong_dlc",)}
"""The kinds each setting acts on: on any other kind it would be read and never used."""


def fault_from_mapping(values: Mapping[str, object], source: str = "fault") -> FaultSpec:
    """A :class:`FaultSpec` from a scenario file's ``[[faults]]`` table.

    Keys: ``kind`` (required), ``messages`` (list of names; not for ``bus_silence``, which
    silences every message), ``rate``, ``t_start_s``, ``t_end_s``, and the settings of their
    own kinds only: ``delay_s`` (delay), ``value`` (stuck_sensor, out_of_range), ``dlc``
    (wrong_dlc).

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
    for key in data:    # a setting of another kind, or messages on bus_silence, did nothing
        if key in _SETTING_OF and kind in FAULT_KINDS and kind not in _SETTING_OF[key]:
            name = "delay_s (delay_ms)" if key == "delay_s" else key
            raise ConfigError(f"{source}: '{name}' is a setting of "
                              f"{' and '.join(_SETTING_OF[key])}, not of {kind}")
        if key == "messages" and kind == "bus_silence":
            raise ConfigError(f"{source}: 'messages' does not apply to bus_silence, which "
                              "silences every message the ECU sends (drop hits chosen ones)")
    for key, raw in data.items():
        if key == "messages":
            names = [raw] if isinstance(raw, str) else raw
            if not isinstance(names, list | tuple) or not all(isinstance(n, str) for n in names):
                raise ConfigError(f"{source}: 'messages' must be a list of DBC message names")
            kwargs["messages"] = tuple(names)
        elif key in _FLOAT_KEYS:
            if isinstance(raw, bool) or not isinstance(raw, int | float):
                raise ConfigError(f"{source}: '{key}' must be a number, got {shown(raw)}")
            if beyond_float(raw):       # math.isnan and float() raised OverflowError
                raise ConfigError(f"{source}: '{key}' = {beyond_float(raw)}")
            if key in ("t_start_s", "t_end_s") and math.isnan(raw):
                raise ConfigError(f"{source}: '{key}' must be a number, got {raw!r}")
            kwargs[key] = float(raw)
        elif key == "dlc":
            if isinstance(raw, bool) or not isinstance(raw, int):
                raise ConfigError(f"{source}: 'dlc' must be an integer, got {shown(raw)}")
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
                sent = raw_value(limits, spec.value) * limits.scale + limits.offset
                if must_fit or not limits.minimum <= sent <= limits.maximum:
                    continue
                # the raw field rounds or saturates it back into the range: a valid frame
                raise ConfigError(
                    f"{source}: out_of_range value = {spec.value:g} is sent as {sent:g} in "
                    f"{name}.{signal} (its raw field holds "
                    f"{raw_value(limits, -math.inf) * limits.scale + limits.offset:g} to "
                    f"{raw_value(limits, math.inf) * limits.scale + limits.offset:g} in steps "
                    f"of {limits.scale:g}), inside the DBC range [{limits.minimum:g}, "
                    f"{limits.maximum:g}]: the frames would be valid")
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


def raw_value(signal: object, value: float) -> int:
    """The raw integer that carries physical ``value`` in ``signal`` (a cantools signal):
    rounded to its scale and saturated to its bit field, as ``out_of_range`` encodes it."""
    bits = signal.length
    top = (1 << (bits - 1)) - 1 if signal.is_signed else (1 << bits) - 1
    bottom = -top - 1 if signal.is_signed else 0
    if math.isinf(value):
        return top if value > 0 else bottom
    return max(bottom, min(top, round((value - signal.offset) / signal.scale)))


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
            if a.kind == "freeze_counter" and a.rate < 1.0 and b.rate < 1.0:
                continue    # at a rate each hit repeats the frame before: the same either way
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
        if key == "window" and "-" not in raw:    # "'1' is not a number" said not the form
            raise ConfigError(f"--fault {text!r}: window = {raw!r} must be START-END in s of "
                              f"scenario time, e.g. window=2.0-2.5")
        try:
            if key == "window":
                # at the first '-' that is no sign: of the start, or of an exponent (1e-3)
                cut = next((i for i in range(1, len(raw))
                            if raw[i] == "-" and raw[i - 1] not in "eE"), 0)
                start, end = (raw[:cut], raw[cut + 1:]) if cut else (raw, "")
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
            what = "an integer" if key == "dlc" else "a number"     # 3.5 is a number
            raise ConfigError(f"--fault {text!r}: {key} = {raw!r} is not {what}") from None
    return fault_from_mapping(values, f"--fault {text!r}")


def specs_from_list(items: Iterable[Mapping[str, object]], source: str) -> tuple[FaultSpec, ...]:
    """Every ``[[faults]]`` table of a scenario file."""
    specs = tuple(fault_from_mapping(item, f"{source} faults[{k}]")
                  for k, item in enumerate(items))
    check_overlaps(specs, [f"faults[{k}]" for k in range(len(specs))], source)
    return specs
