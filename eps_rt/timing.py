"""Fixed-rate timing on absolute deadlines of the monotonic clock: sleep, then spin.

Deadline ``k`` is ``start_ns + k * period_ns``, fixed at start: a late cycle never shifts the
later ones (no drift); only ``--sync`` moves the grid (:meth:`Ticker.shift`), slowly, to follow
the ECU's phase. :meth:`Ticker.wait` sleeps until ``spin_ns`` before the deadline
(``time.sleep``, whose wake-up is late by the timer slack and the scheduler's latency) and
busy-waits the last stretch on ``time.monotonic_ns``, so the wake-up lands within a
microsecond of the deadline when the sleep was on time. When the loop wakes after the *next*
deadline as well, the deadlines it missed are skipped and counted as overruns; the tick
index keeps counting grid deadlines, so ages in ticks stay ages in time.

:class:`LatencyStats` keeps lateness and compute-time histograms with fixed 1 µs bins (no
allocation per cycle) for the summary and ``eps-rt bench``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from fractions import Fraction

import numpy as np


@dataclass(slots=True)
class Tick:
    """One wake-up.

    Attributes
    ----------
    index : int
        Grid index ``k`` of the deadline (skips over missed deadlines).
    deadline_ns : int
        ``start_ns + k * period_ns`` [ns, monotonic].
    wake_ns : int
        When the wait returned [ns, monotonic].
    missed : int
        Deadlines skipped before this one (0 when on time).
    """

    index: int
    deadline_ns: int
    wake_ns: int
    missed: int

    @property
    def lateness_ns(self) -> int:
        """Wake-up time minus deadline [ns]."""
        return self.wake_ns - self.deadline_ns


class Ticker:
    """Absolute-deadline ticker.

    Parameters
    ----------
    period_ns : int
        Loop period [ns] (1_000_000 for 1 kHz).
    spin_ns : int, optional
        Busy-wait stretch before each deadline [ns]; 0 sleeps all the way. Default: the
        service's (``rt.spin_us = -1``, :func:`eps_rt.rt.default_spin_us`: 45 % of the
        period, at most 450 µs).
    start_ns : int, optional
        Deadline 0 [ns, monotonic]; default one period after construction.
    clock : callable returning int ns
        Monotonic clock.
    sleep : callable taking seconds
        Sleep function.
    """

    def __init__(self, period_ns: int, spin_ns: int | None = None, start_ns: int | None = None,
                 clock: Callable[[], int] = time.monotonic_ns,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        if period_ns <= 0:
            raise ValueError(f"period_ns = {period_ns}: must be > 0")
        self.period_ns = int(period_ns)
        if spin_ns is None:
            from eps_rt.rt import default_spin_us

            spin_ns = default_spin_us(self.period_ns * 1e-9) * 1000
        self.spin_ns = max(0, min(int(spin_ns), self.period_ns))
        self._clock = clock
        self._sleep = sleep
        self.start_ns = clock() + self.period_ns if start_ns is None else int(start_ns)
        self.next_index = 0
        self.overruns = 0
        """Deadlines missed so far."""

    def deadline_ns(self, index: int) -> int:
        """Deadline of grid index ``index`` [ns]."""
        return self.start_ns + index * self.period_ns

    def wait(self) -> Tick:
        """Wait for the next deadline; skip (and count) deadlines already passed."""
        clock = self._clock
        index = self.next_index
        deadline = self.start_ns + index * self.period_ns
        now = clock()
        missed = 0
        if now >= deadline + self.period_ns:        # woke after the next deadline too
            missed = (now - deadline) // self.period_ns
            index += missed
            deadline += missed * self.period_ns
            self.overruns += missed
        else:
            sleep_ns = deadline - self.spin_ns - now
            if sleep_ns > 0:
                self._sleep(sleep_ns * 1e-9)
            now = clock()
            while now < deadline:
                now = clock()
        self.next_index = index + 1
        return Tick(index, deadline, now, missed)

    def shift(self, delta_ns: int) -> None:
        """Move the whole grid by ``delta_ns`` [ns] (``--sync`` following the ECU's phase)."""
        self.start_ns += int(delta_ns)

    def skip_to(self, index: int) -> None:
        """Continue at grid index ``index`` (external triggers, ``--sync``)."""
        self.next_index = max(self.next_index, index)


class LatencyStats:
    """Histogram of a latency in 1 µs bins up to ``max_us`` (the rest in one overflow bin).

    Parameters
    ----------
    max_us : int
        Range of the fine bins [µs].
    """

    def __init__(self, max_us: int = 20_000) -> None:
        self._counts = [0] * (max_us + 1)      # a list: ~5x cheaper per add than numpy
        self.max_us = max_us
        self.n = 0
        self.max_seen_us = 0.0
        self.sum_us = 0.0

    def add(self, value_ns: int) -> None:
        """Count one value [ns] (negative values count as 0, in the mean too)."""
        us = value_ns / 1000.0
        b = int(us)
        if us < 0.0:
            us = 0.0
            b = 0
        elif b > self.max_us:
            b = self.max_us
        self._counts[b] += 1
        self.n += 1
        self.sum_us += us
        if us > self.max_seen_us:
            self.max_seen_us = us

    @property
    def counts(self) -> np.ndarray:
        """Counts per 1 µs bin, shape (max_us + 1,) (a copy)."""
        return np.array(self._counts, dtype=np.int64)

    def percentile_us(self, q: float) -> float:
        """Upper bound of quantile ``q`` (0..100) [µs]: the upper edge of the bin holding it,
        or the largest value seen where that is lower (the top bin's edge lies above every
        value: a p99 of 3 µs beside a max of 2.4 µs); NaN when empty."""
        if self.n == 0:
            return float("nan")
        # the rank of q's decimal value, exactly: in doubles 99.9 / 100 * 60000 (a minute at
        # 1 kHz) is 59940.00000000001, which made p99.9 the next value, one rank too high
        share = Fraction(repr(float(q)))
        rank = -(-share.numerator * self.n // (share.denominator * 100))
        cum = np.cumsum(self._counts)
        b = int(np.searchsorted(cum, max(rank, 1), side="left"))
        return min(float(b + 1), self.max_seen_us) if b < self.max_us else self.max_seen_us

    def summary(self) -> dict[str, float]:
        """n, mean, p50, p99, p99.9, max [µs]."""
        return {"n": self.n, "mean_us": self.sum_us / self.n if self.n else float("nan"),
                "p50_us": self.percentile_us(50), "p99_us": self.percentile_us(99),
                "p999_us": self.percentile_us(99.9), "max_us": self.max_seen_us}

    def histogram(self) -> dict[str, int]:
        """Sparse histogram ``{"bin_us": count}`` (the last bin holds everything beyond)."""
        return {str(b): c for b, c in enumerate(self._counts) if c}

    @classmethod
    def from_histogram(cls, histogram: dict[str, int], max_seen_us: float,
                       max_us: int = 20_000) -> LatencyStats:
        """Rebuild from :meth:`histogram` (``eps-rt bench`` collecting other processes).

        Parameters
        ----------
        histogram : dict
            ``{"bin_us": count}``; bins beyond ``max_us`` count in the last one.
        max_seen_us : float
            The largest value counted [µs].
        max_us : int
            Range of the fine bins [µs], as the histogram was made.

        Notes
        -----
        The mean is estimated: a value is known only to lie in its bin, the largest one
        exactly, so each counts at the middle of what is known of it. A value of fine bin b
        at b + 0.5 µs (at most 0.5 µs off); the largest at ``max_seen_us``, the others of its
        bin at the middle of [b, max_seen_us]: for the open last bin, whose values can be
        anything from ``max_us`` up, that is the middle of [max_us, max_seen_us], not
        max_us + 0.5 (a single 50 ms stall beyond a 20 ms histogram counts 50 ms).
        """
        stats = cls(max_us)
        for b, count in histogram.items():
            stats._counts[min(max(int(b), 0), max_us)] += int(count)
        stats.n = sum(stats._counts)
        stats.max_seen_us = float(max_seen_us)
        counts = stats._counts
        stats.sum_us = sum((b + 0.5) * c for b, c in enumerate(counts) if c)
        top = max((b for b, c in enumerate(counts) if c), default=-1)
        known = stats.max_seen_us >= top if top == max_us else top <= stats.max_seen_us < top + 1
        if top >= 0 and known:      # the largest value is known: it and the rest of its bin
            c = counts[top]
            stats.sum_us += (stats.max_seen_us + (c - 1) * 0.5 * (top + stats.max_seen_us)
                             - (top + 0.5) * c)
        return stats


def next_slot_start(k: int, periods_per_slot: Fraction) -> int:
    """First period index of the slot after the one period ``k`` is in.

    Slots of a slower periodic frame, ``periods_per_slot`` periods each (an exact fraction,
    at least 1: 12.5 for a 10 ms frame at 1250 Hz), slot n starting at ceil(n p): the frame
    goes out at the first period a loop runs at or after that index, so it keeps its rate
    at any loop rate, and a loop that skips indices (missed deadlines) skips no slot. Used
    by the service's status frame and the simulated ECU's 10 ms messages.
    """
    num, den = periods_per_slot.numerator, periods_per_slot.denominator
    return -(-((k * den) // num + 1) * num // den)
