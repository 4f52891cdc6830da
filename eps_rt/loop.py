"""The real-time loop around :meth:`eps_rt.service.Service.cycle`.

Clock mode (default): absolute deadlines ``start + k * period`` with sleep-then-spin
(:class:`eps_rt.timing.Ticker`); a cycle that wakes after the next deadline skips the missed
ones and counts them as overruns, so there is no drift.

``--sync`` mode: the loop blocks in ``bus.recv(timeout)`` until an EPS_TorqueSensor frame
arrives and runs the cycle at once (lower latency when the ECU sends in step); a frame that
comes more than half a period before the cycle's deadline is kept for it but does not run it
(at most one cycle per period, whatever the ECU sends); the grid follows the ECU's phase
slowly (an ECU clock off by up to 0.1 % stays in step). When no frame has come by the clock
deadline plus ``service.sync_timeout_us``, or the receive fails, the cycle runs on the clock
(a *sync fallback*, counted). Frames received while waiting are processed by that cycle.
A logged cycle's ``t_s`` is then its wake time, and its grid deadline is ``start_ns + k *
period`` plus the grid's move: a ``sync`` event at the first sensor-triggered cycle says how
far the grid moved onto the ECU's phase (up to the two periods of the set-up margin), and the
summary's ``sync_grid_moved_us`` how far in all (the slews after it add at most
``SYNC_SLEW`` of a period per cycle).

Shutdown (:meth:`Service.stop`, from SIGINT/SIGTERM or at the end of ``duration_s``): the
core ramps the command to 0 Nm with ControlActive = 0 (at most ``safety.ramp_time_s``), the
loop then sends a last zero command and a status frame and returns the summary. A second
stop request ``safety.ramp_time_s`` or more after the first ends the loop at once (still
sending the zero command); one sooner is the same request twice and keeps the ramp.

Start: frames queued before the loop (the ECU sends while the service starts up) are dropped
unparsed (:meth:`Service.discard_backlog`, an ``rx`` event says how many), and the deadline
grid starts after the real-time set-up, so the first cycle is neither late nor long.

Real-time settings (:mod:`eps_rt.rt`) are applied when the loop starts and restored when it
returns; gc is frozen and disabled only while the loop runs.
"""

from __future__ import annotations

import time
from typing import Any

import can

from eps_rt.rt import RealTime
from eps_rt.timing import Tick, Ticker

SYNC_SLEW = 1e-3
"""--sync: largest grid shift per sensor-triggered cycle, as a fraction of the period."""


def _sync_wait(service: Any, ticker: Ticker, timeout_ns: int, sensor_id: int,
               counters: dict[str, int]) -> Tick:
    """Wait for EPS_TorqueSensor (or the clock deadline + timeout); the tick to run.

    A sensor frame that arrives in the next cycle's slot or later (:func:`sync_trigger`)
    runs that cycle at once. One that arrives earlier (an ECU sending faster than the loop
    rate, frames bunched by its transmit queue, a late frame whose cycle already ran on the
    clock) triggers nothing: it is kept for the next cycle. So the loop runs at most one
    cycle per slot, as the controller's dt and the per-cycle rate limit assume. The grid
    follows the ECU's phase slowly (:func:`sensor_tick`). A receive error (the interface
    gone) falls back to the clock like a timeout: the cycle still waits for its deadline.
    """
    clock = time.monotonic_ns
    index = ticker.next_index
    limit = ticker.deadline_ns(index) + timeout_ns
    bus = service.bus
    locked = counters.setdefault("sensor_ticks", 0) > 0
    while True:
        now = clock()
        if now >= limit:
            break
        try:
            msg = bus.recv(timeout=(limit - now) * 1e-9)
        except can.CanError:            # the cycle's own drain reports the error
            break
        if msg is None:
            continue
        service._pending_rx.append(msg)
        if msg.arbitration_id == sensor_id and not msg.is_error_frame:
            now = clock()
            if sync_trigger(ticker, index, now, locked):
                counters["sensor_ticks"] += 1
                return sensor_tick(ticker, index, now, locked)
    counters["sync_fallbacks"] += 1
    return ticker.wait()                # on the clock: sleeps if before the deadline


def sync_trigger(ticker: Ticker, index: int, arrival_ns: int, locked: bool = True) -> bool:
    """Whether a sensor frame arriving at ``arrival_ns`` runs cycle ``index``.

    Yes from half a period before its deadline on (the frame rounds to that slot or a later
    one), and always for the first sensor frame (``locked`` False: the grid aligns to it).
    """
    return not locked or arrival_ns >= ticker.deadline_ns(index) - ticker.period_ns // 2


def sensor_tick(ticker: Ticker, index: int, now_ns: int, locked: bool = True) -> Tick:
    """The tick of a sensor frame that arrived at ``now_ns`` and runs at once.

    Its grid index is ``now_ns`` rounded to the grid, ``index`` (the next one) at least;
    indices skipped count as missed. Then the grid moves towards the frame's phase
    (``now - deadline``): by all of it on the first sensor frame (``locked`` False), later
    by at most ``SYNC_SLEW`` of a period, so jitter barely moves it, an ECU clock a little
    off stays in step, and the ECU's phase stays away from the half-period edges where
    rounding flips between indices (spurious overruns, frames taken for the next slot).
    """
    period = ticker.period_ns
    k = max(index, (now_ns - ticker.start_ns + period // 2) // period)
    error = now_ns - ticker.deadline_ns(k)
    if locked:
        slew = max(1, int(period * SYNC_SLEW))
        error = -slew if error < -slew else slew if error > slew else error
    ticker.shift(error)
    ticker.skip_to(k + 1)
    return Tick(k, now_ns, now_ns, k - index)


def run_loop(service: Any, *, duration_s: float | None = None,
             realtime: RealTime | None = None) -> dict[str, Any]:
    """Run ``service`` in real time until stopped; returns :meth:`Service.summary`.

    Parameters
    ----------
    service : Service
        The service (its ``start_ns`` is set here).
    duration_s : float, optional
        Stop (with the ramp) after this long; default ``service.duration_s`` (0: until
        stopped).
    realtime : RealTime, optional
        Real-time set-up; default from the config's ``[rt]`` section.

    Raises
    ------
    RtError
        A setting listed in ``rt.required`` was refused (before any frame is sent).
    """
    cfg = service.config
    if duration_s is None:
        duration_s = cfg["service.duration_s"]
    rt_config = cfg.rt()
    rt = realtime or RealTime(
        rt_config, report=lambda setting, reason: service.event(
            "rt", f"{setting} refused: {reason}"))
    rt.apply_process()
    if rt.applied:
        service.event("rt", "applied: " + ", ".join(rt.applied), say=False)
    period_ns = service.period_ns
    end_index = round(duration_s * cfg.rate_hz) if duration_s else None
    sync = bool(cfg["service.sync"])
    sync_timeout_ns = int(cfg["service.sync_timeout_us"] * 1000)
    sensor_id = service.packer.frame_id("EPS_TorqueSensor")
    counters = {"sync_fallbacks": 0}
    stopping = False
    stop_index = -1          # the loop ends only after a cycle has seen the stop request
    rt.enter_loop()
    backlog = service.discard_backlog()
    # the grid starts after the set-up: enter_loop's gc.collect takes milliseconds, which
    # made the first deadlines missed before the loop had run a cycle
    ticker = Ticker(period_ns, rt_config.spin_us * 1000,
                    start_ns=time.monotonic_ns() + 2 * period_ns)
    service.start_ns = ticker.start_ns
    grid0_ns = ticker.start_ns
    lock_logged = False
    service.event("start", f"{cfg.rate_hz:g} Hz, controller {service.artifact.name}, "
                  f"reference {service.reference.name}" + (", sync" if sync else ""), say=False)
    if backlog:
        service.event("rx", f"{backlog} frames queued before the loop started dropped "
                      f"unparsed (stale)", say=False)

    def begin_stop() -> None:
        nonlocal stopping, stop_index
        stopping = True
        service.request_stop()
        stop_index = service.last.cycle if service.last is not None else -1

    try:
        while not service._abort:
            if not stopping and service._stop_requested:
                begin_stop()
            if stopping and service.stopped and (service.last is None
                                                 or service.last.cycle > stop_index):
                break
            if sync:
                tick = _sync_wait(service, ticker, sync_timeout_ns, sensor_id, counters)
                if not lock_logged and counters.get("sensor_ticks", 0):
                    lock_logged = True
                    service.event("sync", "grid locked to EPS_TorqueSensor, moved "
                                  f"{(ticker.start_ns - grid0_ns) * 1e-3:+.1f} us from "
                                  "the clock's", cycle=tick.index, now_ns=tick.wake_ns,
                                  say=False)
            else:
                tick = ticker.wait()
            if not stopping and end_index is not None and tick.index >= end_index:
                # the duration's end: decided on the tick, so a wake-up late past the end
                # index runs no cycle that has not seen the stop
                begin_stop()
            service.cycle(tick.wake_ns, tick.index, tick.deadline_ns, tick.missed)
    finally:
        applied = list(rt.applied)
        try:
            service.send_zero()         # first: the last command must go out whatever fails
        finally:
            rt.restore()
    summary = service.summary()
    summary["rt_applied"] = applied
    summary["rt_refused"] = dict(rt.refused)
    summary["spin_us"] = rt_config.spin_us
    summary["rt_priority"] = rt_config.priority if "sched_fifo" in applied else None
    summary["rt_cpu"] = rt.cpu
    if sync:
        summary["sync_fallbacks"] = counters["sync_fallbacks"]
        summary["sync_grid_moved_us"] = round((ticker.start_ns - grid0_ns) * 1e-3, 1)
    service.event("stop", f"{summary['cycles']} cycles, {summary['overruns']} overruns, "
                  f"state {summary['state']}", say=False)
    return summary

