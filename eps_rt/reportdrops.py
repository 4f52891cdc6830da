"""Where the logger dropped ``/eps/cycle`` records, per manoeuvre window: what the report may
judge.

A manoeuvre's figures come from its cycle records (:func:`eps_rt.segments.segment_series`);
when the logger's ring was full some of them were never written, and a peak, the crossing of
a band or the settling may be in the hole. :mod:`eps_rt.report` therefore judges no figure of
a manoeuvre whose window lost cycle records, and :mod:`eps_rt.reportcheck` says so in its
exit status. The holes are found from the cycle numbers (:func:`eps_rt.logread.records_missing`,
the one gap detection, which tells the loop's skipped deadlines from dropped records by the
logged ``overruns``). The ``log_drops`` field counts the records of every topic the logger
refused (cycles, frames, events): a rise with no gap in the cycle numbers lost frames or
events, not figures, and is only counted. Records without a cycle number (a forged or damaged
log) leave the gaps uncountable; a window in which ``log_drops`` then rose is not judged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from eps_rt.logread import Table, records_missing
from eps_rt.segments import Segment

_T_TOLERANCE_S = 1e-9
"""Slack of the window bounds [s] (the times of a gap's cycles are interpolated)."""


@dataclass(frozen=True)
class LogDrops:
    """Records the logger dropped, as far as the log shows them.

    Attributes
    ----------
    cycle_records : int
        ``/eps/cycle`` records missing in the whole log (gaps in the cycle numbers that the
        logged ``overruns`` do not explain).
    gaps : int
        Runs of consecutive missing cycle records.
    first_after_t_s : float
        ``t`` of the last record before the first gap [s]; NaN without gaps.
    by_manoeuvre : tuple of (str, int)
        Missing cycle records within each manoeuvre's window ``[t_start_s, t_end_s]``, one
        per segment in segment order (0 for a window that lost none; when not ``countable``:
        the rise of ``log_drops`` over the window instead). Where the loop also skipped
        deadlines within a gap, each window counts the most of it that can be its own, so
        the counts may add up to more than ``cycle_records``.
    outside : int
        Missing cycle records outside every manoeuvre window (the settle time, between or
        after the manoeuvres): no figure uses them (at least these many, where the loop also
        skipped deadlines within a gap).
    log_records : int or None
        ``log_drops`` of the last cycle record: records of every topic refused so far; None
        when the log has no such field.
    countable : bool
        False when some records have no cycle number: missing cycle records not counted.
    """

    cycle_records: int = 0
    gaps: int = 0
    first_after_t_s: float = math.nan
    by_manoeuvre: tuple[tuple[str, int], ...] = ()
    outside: int = 0
    log_records: int | None = None
    countable: bool = True

    def in_window(self, name: str) -> int:
        """Cycle records missing within ``name``'s window(s); 0 when it lost none."""
        return sum(n for m, n in self.by_manoeuvre if m == name)

    def window_text(self, index: int) -> str:
        """Why segment ``index`` is not judged for drops, or "" when it lost none."""
        n = self.by_manoeuvre[index][1] if index < len(self.by_manoeuvre) else 0
        if not n:
            return ""
        if self.countable:
            return f"{n} cycle records dropped by the logger in its window"
        return (f"{n} log records dropped by the logger in its window (log_drops; without "
                f"cycle numbers the cycle records among them cannot be counted)")

    @property
    def seen(self) -> bool:
        """The log shows dropped records of any kind (or cannot count them)."""
        return bool(self.cycle_records or self.log_records or not self.countable)


def _log_drops_column(cycles: Table) -> np.ndarray | None:
    if "log_drops" not in cycles:
        return None
    return np.nan_to_num(np.asarray(cycles["log_drops"], dtype=float))


def _slots_within(t_a: float, t_b: float, step: int, lo: float, hi: float) -> int:
    """How many of the cycles between two records (``step - 1`` of them, evenly spaced in
    ``(t_a, t_b)``: the loop's deadlines are periodic) lie within ``[lo, hi]``."""
    if step < 2 or not t_b > t_a:
        return 0
    scale = step / (t_b - t_a)
    first = max(1, math.ceil((lo - t_a - _T_TOLERANCE_S) * scale))
    last = min(step - 1, math.floor((hi - t_a + _T_TOLERANCE_S) * scale))
    return max(0, last - first + 1)


def log_drops(cycles: Table, segments: list[Segment]) -> LogDrops:
    """Count the dropped records of a service log, in total and per manoeuvre window.

    A gap's missing records lie between its two records; one that straddles a window's bound
    is split by the times of its cycles. That split is exact unless the loop also skipped
    deadlines within the same gap (then which of its cycles were dropped and which never ran
    is unknown, and each window gets the most that can be in it, so a manoeuvre is never
    judged from a hole it may have, also where one gap spans two windows).

    Parameters
    ----------
    cycles : Table
        ``/eps/cycle`` (fields ``cycle``, ``t``; ``overruns`` and ``log_drops`` when logged).
    segments : list of Segment
        The manoeuvres found in the log (:func:`eps_rt.segments.find_manoeuvres`).
    """
    ld = _log_drops_column(cycles)
    total_ld = int(ld[-1]) if ld is not None and ld.size else None
    none = tuple((seg.name, 0) for seg in segments)
    if "cycle" not in cycles or len(cycles) < 2:
        return LogDrops(by_manoeuvre=none, log_records=total_ld)
    t = np.asarray(cycles["t"], dtype=float)
    numbers = np.asarray(cycles["cycle"], dtype=float)
    if not np.all(np.isfinite(numbers)):       # a forged or damaged log: no cycle numbers
        return LogDrops(by_manoeuvre=_rise_by_window(t, ld, segments), log_records=total_ld,
                        countable=False)
    overruns = np.asarray(cycles["overruns"], dtype=float) if "overruns" in cycles else None
    missing = records_missing(numbers, overruns)
    gaps = np.flatnonzero(missing > 0)
    if not gaps.size:
        return LogDrops(by_manoeuvre=none, log_records=total_ld)
    per_window = [0] * len(segments)
    outside = 0
    for g in gaps.tolist():
        m = int(missing[g])
        step = int(numbers[g] - numbers[g - 1])
        slots = [_slots_within(float(t[g - 1]), float(t[g]), step, seg.t_start_s,
                               seg.t_end_s) for seg in segments]
        # each window the most of the gap's records that can be in it (not what an earlier
        # window left: with skipped deadlines in the gap, either window may hold the hole)
        for i, n in enumerate(slots):
            per_window[i] += min(m, n)
        outside += max(0, m - sum(slots))       # those that cannot be in any window
    by = tuple((seg.name, n) for seg, n in zip(segments, per_window, strict=True))
    return LogDrops(int(missing[gaps].sum()), int(gaps.size), float(t[gaps[0] - 1]), by,
                    outside, total_ld)


def _rise_by_window(t: np.ndarray, ld: np.ndarray | None, segments: list[Segment]
                    ) -> tuple[tuple[str, int], ...]:
    """``log_drops`` rise over each window: from the last record before it to the first
    after it (a record's count includes drops up to its own push, so a dropped record of
    the window's last cycle shows in the next record)."""
    if ld is None:
        return tuple((seg.name, 0) for seg in segments)
    out = []
    for seg in segments:
        before = np.flatnonzero(t < seg.t_start_s)
        after = np.flatnonzero(t > seg.t_end_s)
        rise = int(ld[after[0] if after.size else -1] - ld[before[-1] if before.size else 0])
        out.append((seg.name, max(rise, 0)))
    return tuple(out)


def drop_notes(drops: LogDrops) -> list[str]:
    """The report's notes on the dropped records of the whole log."""
    if not drops.countable:
        return ["some /eps/cycle records have no cycle number: missing records not counted"]
    if not drops.cycle_records:
        return []
    notes = [f"{drops.cycle_records} cycle records missing in {drops.gaps} gaps (dropped "
             f"by the logger, first after t = {drops.first_after_t_s:.3f} s)"]
    if drops.outside:
        notes.append(f"{drops.outside} of them outside every manoeuvre window: no figure "
                     f"uses them")
    return notes


def drops_text(drops: LogDrops) -> str:
    """One clause for the check line: what the logger dropped and where, or "" for a log
    without drops."""
    if not drops.seen:
        return ""
    if drops.countable:
        where = [f"{n} in {name}" for name, n in drops.by_manoeuvre if n]
        if drops.outside:
            where.append(f"{drops.outside} outside the manoeuvres")
        text = f"logger dropped {drops.cycle_records} cycle records" + (
            f" ({', '.join(where)})" if where else "")
    else:
        text = "cycle records without cycle numbers: dropped ones not counted"
    if drops.log_records is not None:
        text += f", {drops.log_records} log records in all (log_drops)"
    return text
