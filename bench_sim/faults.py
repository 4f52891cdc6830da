"""Fault injection on the simulated ECU's transmit path.

:class:`FaultInjector` applies :class:`~bench_sim.faultspec.FaultSpec` s (what a fault is,
and how scenario files and ``--fault`` give one: :mod:`bench_sim.faultspec`) where a real
fault would happen:

============== ============================================================ ==================
kind           what happens to a hit frame                                  receiver sees
============== ============================================================ ==================
drop           not sent                                                     lost frames (counter)
delay          sent ``delay_s`` later, rounded up to whole ECU periods      counter jumps/repeats
               (after the newer frames of that period)
duplicate      sent twice                                                   counter repeat
reorder        held back and sent after the next frame of its message      counter jump, repeat
corrupt_crc    CRC byte inverted                                            CRC error
freeze_counter AliveCounter stays at its value when the fault began; the    counter repeats
               first frame after the window continues from it with +1;
               at a rate below 1 each hit frame repeats the counter of the
               frame before it (the counter does not advance on it)
stuck_sensor   value signal frozen at its value when the fault began (or    nothing: valid frames
               ``value``), with valid counter and CRC                       (plausibility only)
out_of_range   value signal set to ``value`` (outside the DBC range,        range error
               default 1.5 x the maximum), encoded raw, valid counter, CRC
wrong_dlc      payload cut (or padded) to ``dlc`` bytes                     DLC error
bus_silence    nothing at all is sent by the ECU (delayed or reordered      timeouts
               frames due inside the silence are lost); at a rate, one
               draw per period silences all of that period's frames
============== ============================================================ ==================

Several faults on one frame combine the same way whatever their order in the list: the
content faults (stuck_sensor, out_of_range, freeze_counter, corrupt_crc, wrong_dlc) change the
frame, each kind once; then its fate: ``drop`` wins over everything, else ``duplicate`` makes
two copies that share the rest of the fate, ``delay`` (before ``reorder``) decides when they
leave. ``bus_silence`` wins over all. Two faults of one kind on one message whose settings
differ may not overlap in time (:func:`bench_sim.faultspec.check_overlaps` refuses them).

Random choices come from one seeded generator, so a run is reproducible. The injector counts
every frame it hit, per kind (``counts``), for the simulator's log and the tests.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import can
import cantools
import numpy as np

from bench_sim.faultspec import FAULT_KINDS, VALUE_SIGNALS, FaultSpec, raw_value
from eps_rt.codec import COUNTER_SIGNAL, CRC_SIGNAL, Packer, load_dbc
from eps_rt.crc import e2e_crc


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
        self._silence_draws: dict[int, tuple[float, bool]] = {}
        self._order = 0

    @property
    def enabled(self) -> bool:
        """True if any fault is configured."""
        return bool(self.specs)

    def _draw(self, spec: FaultSpec) -> bool:
        return spec.rate >= 1.0 or (spec.rate > 0.0 and self._rng.random() < spec.rate)

    def _hit(self, index: int, spec: FaultSpec, t_s: float) -> bool:
        """The rate draw of ``spec`` for a frame at ``t_s``: one per frame, but one per
        instant for ``bus_silence`` (the ECU is off the bus for every frame of that period;
        a draw per frame silenced the torque frame and sent the velocity frame beside it)."""
        if spec.kind != "bus_silence" or spec.rate >= 1.0:
            return self._draw(spec)
        last = self._silence_draws.get(index)
        if last is None or last[0] != t_s:
            last = self._silence_draws[index] = (t_s, self._draw(spec))
        return last[1]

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
        hits = [(k, s) for k, s in enumerate(self.specs)
                if s.hits(name, t_s) and self._hit(k, s, t_s)]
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
                if spec.rate < 1.0:
                    # a random hit: the counter does not advance on this frame (a repeat of
                    # the one before). The onset counter of a window, carried by scattered
                    # hits after the counter had run on, was a jump back, not a repeat
                    counter = (packer.next_counter(name) - 1) % 16
                elif key in self._frozen_counter:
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
        raw[signal] = raw_value(message.get_signal_by_name(signal), value)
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
        silences = [(k, s) for k, s in enumerate(self.specs)
                    if s.kind == "bus_silence" and s.active(t_s)]
        out = []
        for held in ready:      # released into a bus silence: the ECU is off the bus, lost
            if any(self._hit(k, s, t_s) for k, s in silences):
                self.counts["bus_silence"] += 1
            else:
                out.append(held.msg)
        return out
