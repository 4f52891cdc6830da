"""What a service says about itself: console lines, /eps/event records, and the housekeeping.

:class:`Reporter` prints console lines from a thread, so the loop never writes to stderr.
:class:`Housekeeping` is a part of :class:`eps_rt.service.Service` (a base class, not an object
of its own, so its state is the service's own attributes, as before this was split out): the
service's events (:meth:`Housekeeping.event`: logged as /eps/event and printed), and the work
done once per status period, never in the other cycles: the progress line, the log-drop
events (start, once a second while they go on, end) and the one event for a dead log writer.
"""

from __future__ import annotations

import queue
import sys
import threading
import time
from typing import Any


class Reporter:
    """Prints one-line console messages from a thread, so the loop never writes to stderr."""

    def __init__(self, stream: Any = None, quiet: bool = False) -> None:
        self._queue: queue.SimpleQueue[str | None] = queue.SimpleQueue()
        self._stream = stream
        self._quiet = quiet
        self._thread = threading.Thread(target=self._run, name="eps-rt-reporter", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while (line := self._queue.get()) is not None:
            if not self._quiet:
                try:
                    print(line, file=self._stream or sys.stderr, flush=True)
                except OSError:     # a closed terminal (SIGHUP): the run goes on without it
                    pass

    def say(self, line: str) -> None:
        self._queue.put(line)

    def close(self) -> None:
        self._queue.put(None)
        self._thread.join(timeout=5)


class Housekeeping:
    """Events and the once-per-status-period work of a :class:`~eps_rt.service.Service`.

    Uses the service's ``config``, ``core``, ``log``, ``start_ns``, ``status_every``, and the
    ``overruns`` and ``lateness`` of :class:`~eps_rt.servicestats.RunStatistics`.
    """

    config: Any
    core: Any
    log: Any
    start_ns: int | None
    status_every: int
    overruns: int
    lateness: Any

    def _init_housekeeping(self, reporter: Reporter | None, progress_s: float) -> None:
        """Set the reporter (default a quiet one), the progress period (``progress_s`` [s],
        0 never, rounded to whole status periods) and the drop-episode state (none yet)."""
        self.reporter = reporter or Reporter(quiet=True)
        # whole status periods of the exact slot length: at 550 Hz a slot is 5.5 cycles, so
        # 1 s is 100 slots, 550 cycles (6 x 92 = 552 with the rounded one: the lines drifted)
        period = self._status_period_k
        self.progress_every = round(max(0, round(progress_s * self.config.rate_hz / period))
                                    * period)
        self._status_slots = 0
        self._next_progress_k = self.progress_every
        self._reported_drops = 0
        self._drops_seen = 0                # log.drops at the previous status slot
        self._drop_episode_from = -1        # drops before the running episode (-1: none)
        self._next_drop_report_k = 0
        self._log_dead = False

    def event(self, kind: str, detail: str, cycle: int = -1, now_ns: int | None = None,
              say: bool = True) -> None:
        """Log (and print) an event; cheap enough for the loop (rare)."""
        now_ns = time.monotonic_ns() if now_ns is None else now_ns
        t_s = (now_ns - self.start_ns) * 1e-9 if self.start_ns is not None else 0.0
        state = self.core.state.name
        if self.log is not None:
            self.log.event(now_ns, t_s, cycle, kind, detail, state)
        if say:
            self.reporter.say(f"eps-rt: {kind}: {detail}")

    def _housekeeping(self, k: int, now_ns: int) -> None:
        """Every status period: progress line, log drops and a dead writer (once)."""
        self._status_slots += 1
        if self.progress_every and k >= self._next_progress_k:
            self._next_progress_k = (k // self.progress_every + 1) * self.progress_every
            late = self.lateness
            self.reporter.say(
                f"eps-rt: t {k * self.config.dt_s:.0f} s, {self.core.state.name}, "
                f"{self.overruns} overruns, lateness max {late.max_seen_us:.0f} us"
                + (f", {self.log.drops} log drops" if self.log is not None else ""))
        log = self.log
        if log is None:
            return
        self._report_drops(k, now_ns, log.drops)
        if not self._log_dead and self._status_slots % 100 == 1 and not log.alive():
            self._log_dead = True
            self.event("log", f"log writer exited ({log.process.returncode}); the loop goes "
                       f"on, records are dropped and counted", k, now_ns)

    def _report_drops(self, k: int, now_ns: int, drops: int) -> None:
        """/eps/event for log drops: when they start, once a second while they go on, and
        when they end (a status slot without a new drop), so a writer that stays behind
        for minutes writes a few events, not one per status period."""
        new, self._drops_seen = drops > self._drops_seen, drops
        if new and self._drop_episode_from < 0:
            self._drop_episode_from = self._reported_drops
            self.event("log_drop", f"log records dropped (ring full): "
                       f"{drops - self._reported_drops}, {drops} in all", k, now_ns,
                       say=self._reported_drops == 0)
        elif new and k >= self._next_drop_report_k:
            self.event("log_drop", f"log records still dropped: {drops - self._reported_drops} "
                       f"more, {drops} in all", k, now_ns, say=False)
        elif not new and self._drop_episode_from >= 0:
            self.event("log_drop", f"log records no longer dropped: "
                       f"{drops - self._drop_episode_from} in this episode, {drops} in all",
                       k, now_ns, say=False)
            self._drop_episode_from = -1
        else:
            return
        self._reported_drops = drops
        self._next_drop_report_k = k + round(self.config.rate_hz)
