"""The real-time loop around :meth:`eps_rt.service.Service.cycle`.

Clock mode (default): absolute deadlines ``start + k * period`` with sleep-then-spin
(:class:`eps_rt.timing.Ticker`); a cycle that wakes after the next deadline skips the missed
ones and counts them as overruns, so there is no drift.

``--sync`` mode: the loop blocks in ``bus.recv(timeout)`` until an EPS_TorqueSensor frame
arrives and runs the cycle at once (lower latency when the ECU sends in step), but not before
half a period ahead of its grid deadline (at most one cycle per period, whatever the ECU
sends); when none has come by the clock deadline plus ``service.sync_timeout_us``, or the
receive fails, the cycle runs on the clock (a *sync fallback*, counted). Frames received
while waiting are processed by that cycle.

Shutdown (:meth:`Service.stop`, from SIGINT/SIGTERM or at the end of ``duration_s``): the
core ramps the command to 0 Nm with ControlActive = 0 (at most ``safety.ramp_time_s``), the
loop then sends a last zero command and a status frame and returns the summary. A second
stop request ends the loop at once (still sending the zero command).

Real-time settings (:mod:`eps_rt.rt`) are applied when the loop starts and restored when it
returns; gc is frozen and disabled only while the loop runs.
"""

from __future__ import annotations

import time
from typing import Any

import can

from eps_rt.rt import RealTime
from eps_rt.timing import Tick, Ticker


def _sync_wait(service: Any, ticker: Ticker, timeout_ns: int, sensor_id: int,
               counters: dict[str, int]) -> Tick:
    """Wait for EPS_TorqueSensor (or the clock deadline + timeout); the tick to run.

    A sensor frame runs grid index ``k`` (its arrival rounded to the grid) at once, but
    never before ``deadline(k) - period / 2``: a frame that comes earlier (an ECU sending
    faster than the loop rate, frames bunched by its transmit queue) is kept for that cycle,
    which runs when its slot opens. So the loop runs at most one cycle per period, as the
    controller's dt and the per-cycle rate limit assume. A receive error (the interface
    gone) falls back to the clock like a timeout: the cycle still waits for its deadline.
    """
    clock = time.monotonic_ns
    index = ticker.next_index
    deadline = ticker.deadline_ns(index)
    earliest = deadline - ticker.period_ns // 2
    limit = deadline + timeout_ns
    bus = service.bus
    early = False                       # a sensor frame came before index's slot opened
    while True:
        now = clock()
        if early and now >= earliest:
            return _sensor_tick(ticker, index, now)
        if now >= limit:
            break
        try:
            msg = bus.recv(timeout=((earliest if early else limit) - now) * 1e-9)
        except can.CanError:
            break                               # the cycle's own drain reports the error
        if msg is None:
            continue
        service._pending_rx.append(msg)
        if msg.arbitration_id == sensor_id and not msg.is_error_frame:
            now = clock()
            if now >= earliest:
                return _sensor_tick(ticker, index, now)
            early = True
    counters["sync_fallbacks"] += 1
    return ticker.wait()                        # on the clock: sleeps if before the deadline


def _sensor_tick(ticker: Ticker, index: int, now: int) -> Tick:
    """The tick of a sensor frame at ``now``: its grid index, ``index`` or later (missed)."""
    k = max(index, (now - ticker.start_ns + ticker.period_ns // 2) // ticker.period_ns)
    ticker.skip_to(k + 1)
    return Tick(k, now, now, k - index)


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
    ticker = Ticker(period_ns, rt_config.spin_us * 1000,
                    start_ns=time.monotonic_ns() + 2 * period_ns)
    service.start_ns = ticker.start_ns
    end_index = round(duration_s * cfg.rate_hz) if duration_s else None
    sync = bool(cfg["service.sync"])
    sync_timeout_ns = int(cfg["service.sync_timeout_us"] * 1000)
    sensor_id = service.packer.frame_id("EPS_TorqueSensor")
    counters = {"sync_fallbacks": 0}
    stopping = False
    stop_index = -1          # the loop ends only after a cycle has seen the stop request
    service.event("start", f"{cfg.rate_hz:g} Hz, controller {service.artifact.name}, "
                  f"reference {service.reference.name}" + (", sync" if sync else ""), say=False)
    rt.enter_loop()
    try:
        while not service._abort:
            if not stopping and (service._stop_requested
                                 or (end_index is not None and ticker.next_index >= end_index)):
                stopping = True
                service.request_stop()
                stop_index = service.last.cycle if service.last is not None else -1
            if stopping and service.stopped and (service.last is None
                                                 or service.last.cycle > stop_index):
                break
            if sync:
                tick = _sync_wait(service, ticker, sync_timeout_ns, sensor_id, counters)
            else:
                tick = ticker.wait()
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
    if sync:
        summary["sync_fallbacks"] = counters["sync_fallbacks"]
    service.event("stop", f"{summary['cycles']} cycles, {summary['overruns']} overruns, "
                  f"state {summary['state']}", say=False)
    return summary

