"""The manoeuvres of an eps-rt log: where each starts and ends, and its series.

Kept apart from the report because replay (``eps-rt replay``, its comparison per manoeuvre)
needs the same segments without the analysis, the E2E re-check and the plots of
:mod:`eps_rt.report`. :func:`detect_manoeuvres` finds the :class:`Segment` s;
:func:`segment_series` cuts the logged reference and measured torque of one from the
``/eps/cycle`` table, with time measured from the manoeuvre start.

Where the manoeuvres are (in this order of precedence):

1. ``scenario`` given by the caller (``eps-rt report --scenario NAME``): one manoeuvre starting
   at ``t_start_s``, default the first ACTIVE cycle;
2. ``/eps/event`` records whose ``kind`` starts with ``manoeuvre`` and whose ``detail`` names a
   manoeuvre of :mod:`eps_rt.manoeuvres` (``{"kind": "manoeuvre_start", "detail": "step_1nm"}``,
   ``{"kind": "manoeuvre_end", ...}``; ``end`` or ``stop`` in kind or detail ends it; without an
   end it lasts the manoeuvre's ``duration_s``);
3. the ``eps_rt`` metadata key ``manoeuvres``: a JSON list of ``{"name", "t_start_s"}``, or
   key ``scenario`` with one name (starting at the first ACTIVE cycle);
4. the logged config's ``service.reference`` when it names a manoeuvre (``eps-rt run
   --reference step_1nm``): that manoeuvre from the first ACTIVE cycle, where the service
   starts playing it.

A manoeuvre whose log ends before its nominal end (an interrupted session, a killed process),
or whose end event comes early, is a segment with ``missing_s > 0`` and an ``incomplete``
text: its figures would come from part of it, so the report judges none of them.

A manoeuvre that starts at the first ACTIVE cycle (1, 3 and 4 without ``t_start_s``) in a log
whose service never went ACTIVE never played: it is no segment, and :func:`find_manoeuvres`
says why instead.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass

import numpy as np

from eps_rt.errors import ConfigError, LogError
from eps_rt.logread import EpsLog, Table
from eps_rt.mcaplog import TOPIC_CYCLE, TOPIC_EVENT


@dataclass(frozen=True)
class Segment:
    """One manoeuvre in the log: ``name`` from ``t_start_s`` to ``t_end_s`` (cycle ``t``, s).

    ``missing_s`` is how much of the manoeuvre the segment lacks [s]: 0 when it runs to the
    manoeuvre's nominal end (within half a sample), else the log ended (or an end event came)
    that long before it; ``incomplete`` then says so in words ("" for a complete one).
    """

    name: str
    t_start_s: float
    t_end_s: float
    source: str
    missing_s: float = 0.0
    incomplete: str = ""

    @property
    def complete(self) -> bool:
        """True when the segment holds the whole manoeuvre."""
        return self.missing_s == 0.0


def _first_active_t(cycles: Table) -> float | None:
    """The ``t`` of the first ACTIVE cycle [s]; the first cycle's for a log without states;
    None when the log has states but none is ACTIVE."""
    t = cycles["t"]
    if "state" in cycles:
        active = np.flatnonzero(cycles["state"].astype(str) == "ACTIVE")
        return float(t[active[0]]) if active.size else None
    return float(t[0])


def _states_text(cycles: Table) -> str:
    """The states of the log in order of appearance: ``state INIT throughout`` or
    ``states INIT, FAULT``."""
    states = np.asarray(cycles["state"]).astype(str)
    unique, first = np.unique(states, return_index=True)
    seen = unique[np.argsort(first)].tolist()
    return f"state {seen[0]} throughout" if len(seen) == 1 else "states " + ", ".join(seen)


def detect_manoeuvres(log: EpsLog, scenario: str | None = None,
                      t_start_s: float | None = None) -> list[Segment]:
    """The manoeuvres in the log (see the module docstring for where they come from); those
    that never played are left out (:func:`find_manoeuvres` says why).

    Raises
    ------
    ConfigError
        For an unknown ``scenario`` name.
    """
    return find_manoeuvres(log, scenario, t_start_s)[0]


def find_manoeuvres(log: EpsLog, scenario: str | None = None, t_start_s: float | None = None
                    ) -> tuple[list[Segment], list[tuple[str, str]]]:
    """The manoeuvres in the log, and ``(name, why)`` of those it names that never played.

    A manoeuvre that would start at the first ACTIVE cycle of a log whose service never went
    ACTIVE never played: it is not a segment (no row claiming it started at the log's first
    cycle), and ``why`` names the states the log has instead.

    Raises
    ------
    ConfigError
        For an unknown ``scenario`` name.
    """
    from eps_rt.manoeuvres import MANOEUVRES, get_manoeuvre

    cycles = log.table(TOPIC_CYCLE)
    t_end_log = float(cycles["t"][-1])
    # A manoeuvre's time grid (``Manoeuvre.time_grid``) ends at the sample nearest to its
    # duration, which may lie up to half a sample beyond it (or before it).
    half_sample_s = 0.5 * float(np.median(np.diff(cycles["t"]))) if len(cycles) > 1 else 0.0

    def segment(name: str, t0: float, source: str, t_end: float | None = None) -> Segment:
        """The segment from ``t0``: to ``t_end`` (an end event) or, without one, to the
        manoeuvre's end or the log's, whichever comes first; incomplete when that is more
        than half a sample before the manoeuvre's end."""
        duration_s = MANOEUVRES[name].duration_s
        nominal_end = t0 + duration_s
        stop = min(nominal_end + half_sample_s, t_end_log) if t_end is None else t_end
        missing_s = nominal_end - stop
        if missing_s <= half_sample_s + 1e-9:
            return Segment(name, t0, stop, source)
        run = f"{stop - t0:.3f} of {duration_s:g} s"
        if t_end is not None:
            why = (f"its end event came {missing_s:.3f} s before the manoeuvre's end "
                   f"({run} run)")
        else:
            why = (f"the log ends {missing_s:.3f} s before the manoeuvre's end ({run} logged"
                   + (", no manoeuvre_end event)" if source == "event" else ")"))
        return Segment(name, t0, stop, source, missing_s, why)

    def from_start(name: str, source: str, hint: str = ""
                   ) -> tuple[list[Segment], list[tuple[str, str]]]:
        """``name`` from ``t_start_s``, or from the first ACTIVE cycle (none: not played)."""
        if t_start_s is not None:
            t0 = float(t_start_s)
            t_first_log = float(cycles["t"][0])
            if not t_first_log <= t0 < t_end_log:  # NaN too
                raise ConfigError(f"{log.path}: manoeuvre start {t0:g} s (--t-start) outside "
                                  f"the logged cycles, {t_first_log:.3f}..{t_end_log:.3f} s")
            return [segment(name, t0, source)], []
        first_active = _first_active_t(cycles)
        if first_active is None:
            return [], [(name, f"the service was never ACTIVE in this log "
                               f"({_states_text(cycles)}), so the manoeuvre never played"
                         + hint)]
        return [segment(name, first_active, source)], []

    if scenario is not None:
        return from_start(get_manoeuvre(scenario).name, "--scenario",
                          " (--t-start evaluates it from a time you give)")
    names = sorted(MANOEUVRES, key=len, reverse=True)
    pattern = re.compile("|".join(re.escape(n) for n in names))
    segments: list[Segment] = []
    open_: dict[str, float] = {}
    if log.has(TOPIC_EVENT):
        events = log.table(TOPIC_EVENT)
        event_cycles = (np.nan_to_num(np.asarray(events["cycle"], dtype=float), nan=-1.0)
                        .astype(np.int64).tolist() if "cycle" in events else [-1] * len(events))
        numbers = np.asarray(cycles["cycle"], dtype=float) if "cycle" in cycles else None
        for t, kind, detail, cycle in zip(events["t"].tolist(), events["kind"].tolist(),
                                          events["detail"].tolist(), event_cycles, strict=True):
            kind, detail = str(kind), str(detail)
            if not kind.startswith("manoeuvre"):
                continue
            if cycle >= 0 and numbers is not None:
                # the cycle's own scheduled time, so the segment starts exactly at that sample
                at = int(np.searchsorted(numbers, cycle))
                if at < numbers.size and numbers[at] == cycle:
                    t = float(cycles["t"][at])
            found = pattern.search(detail)
            if found is None:
                continue
            name = found.group(0)
            words = set(re.split(r"[\s_:]+", (kind + " " + detail.replace(name, "")).lower()))
            if words & {"end", "stop", "done", "finished"}:
                if name in open_:
                    segments.append(segment(name, open_.pop(name), "event", float(t)))
            else:
                open_[name] = float(t)
    for name, t0 in open_.items():
        segments.append(segment(name, t0, "event"))
    if not segments:
        text = log.info.get("manoeuvres")
        if text:
            try:
                items = json.loads(text)
                for item in items:
                    m = get_manoeuvre(str(item["name"]))
                    segments.append(segment(m.name, float(item["t_start_s"]), "metadata"))
            except (ValueError, TypeError, KeyError) as error:
                raise LogError(f"{log.path}: metadata 'manoeuvres' is not a list of "
                               f"{{name, t_start_s}} ({error})") from error
        elif log.info.get("scenario") in MANOEUVRES:
            return from_start(log.info["scenario"], "--scenario")
        elif _logged_reference(log) in MANOEUVRES:
            # eps-rt run --reference NAME: the service plays the manoeuvre's reference from
            # its first ACTIVE cycle on, where --scenario starts too
            return from_start(str(_logged_reference(log)), "config service.reference")
    return sorted(segments, key=lambda s: s.t_start_s), []


def _logged_reference(log: EpsLog) -> str | None:
    """The ``service.reference`` of the logged config (None if absent or unreadable)."""
    try:
        service = log.config.get("service")
    except LogError:
        return None
    reference = service.get("reference") if isinstance(service, dict) else None
    return reference if isinstance(reference, str) else None


def segment_series(cycles: Table, segment: Segment
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(t_s, ref_nm, torque_nm)`` of a segment: time from its start, finite samples only.

    The time since the start is rounded to whole nanoseconds (the resolution of the log's
    clock), so that a sample logged at ``t0 + 0.1`` s is at 0.1 s of the manoeuvre and not
    one rounding error before it (where a step would seem to happen a sample early).
    """
    t = cycles["t"]
    r = np.asarray(cycles["torque_ref_nm"], dtype=float)
    y = np.asarray(cycles["torque_nm"], dtype=float)
    keep = (t >= segment.t_start_s) & (t <= segment.t_end_s) & np.isfinite(r) & np.isfinite(y)
    return np.round((t[keep] - segment.t_start_s) * 1e9) / 1e9, r[keep], y[keep]
