"""eps_rt.loop's --sync wait on a real python-can virtual bus: which frame runs the cycle, when
the clock takes over (deadline + sync_timeout), what is kept for the cycle's drain.

The clock is the real one, but no assertion is on a duration: each case puts the deadline
far (0.5 s or more) on one side of "now", so what the wait decides does not depend on how
fast this machine runs the test.
"""

from __future__ import annotations

import itertools
import time
from types import SimpleNamespace

import can
import pytest

from eps_rt.loop import _sync_wait, sensor_tick, sync_trigger
from eps_rt.timing import Ticker

PERIOD = 1_000_000                      # 1 ms
SENSOR = 0x101
_channel = itertools.count()


@pytest.fixture
def buses():
    channel = f"loop-sync-{next(_channel)}"
    ecu = can.Bus(interface="virtual", channel=channel)
    service_bus = can.Bus(interface="virtual", channel=channel)
    yield ecu, service_bus
    ecu.shutdown()
    service_bus.shutdown()


def _wait(service_bus, deadline_from_now_ns: int, timeout_ns: int, sensor_ticks: int = 0):
    ticker = Ticker(PERIOD, spin_ns=0, start_ns=time.monotonic_ns() + deadline_from_now_ns)
    service = SimpleNamespace(bus=service_bus, _pending_rx=[])
    counters = {"sync_fallbacks": 0, "sensor_ticks": sensor_ticks}
    tick = _sync_wait(service, ticker, timeout_ns, SENSOR, counters)
    return tick, service, counters, ticker


def test_a_sensor_frame_before_deadline_plus_timeout_runs_the_cycle(buses) -> None:
    """Deadline 1 ms past, timeout 10 s: the queued sensor frame is inside the wait, so it
    runs cycle 0 at once (not the clock). Without the timeout in the limit the wait ended
    at the past deadline and fell back to the clock with the frame still queued."""
    ecu, service_bus = buses
    ecu.send(can.Message(arbitration_id=SENSOR, data=bytes(8), is_extended_id=False))
    tick, service, counters, _ = _wait(service_bus, -PERIOD, 10 * 10**9)
    assert counters == {"sync_fallbacks": 0, "sensor_ticks": 1}
    assert tick.missed == tick.index and tick.wake_ns == tick.deadline_ns  # the frame's time
    assert [m.arbitration_id for m in service._pending_rx] == [SENSOR]


def test_past_deadline_plus_timeout_the_clock_runs_the_cycle_and_leaves_the_frame(
        buses) -> None:
    """Deadline 0.5 s past, timeout 1 ms: the limit is long gone, so the wait receives
    nothing, counts a fallback and runs on the clock (cycles 0..499 missed). The sensor
    frame stays on the bus for the cycle's own drain."""
    ecu, service_bus = buses
    ecu.send(can.Message(arbitration_id=SENSOR, data=bytes(8), is_extended_id=False))
    tick, service, counters, _ = _wait(service_bus, -500 * PERIOD, PERIOD)
    assert counters == {"sync_fallbacks": 1, "sensor_ticks": 0}
    assert service._pending_rx == []
    assert tick.missed >= 499 and tick.index == tick.missed
    assert service_bus.recv(timeout=0).arbitration_id == SENSOR      # still queued


def test_only_a_sensor_data_frame_runs_the_cycle_and_every_frame_is_kept(buses) -> None:
    """A velocity frame and an error frame with the sensor's ID come first: neither runs the
    cycle, both are kept (in order) for the drain, then the sensor frame runs it."""
    ecu, service_bus = buses
    ecu.send(can.Message(arbitration_id=0x102, data=bytes(8), is_extended_id=False))
    ecu.send(can.Message(arbitration_id=SENSOR, is_error_frame=True, is_extended_id=False))
    ecu.send(can.Message(arbitration_id=SENSOR, data=b"\x01" * 8, is_extended_id=False))
    _, service, counters, _ = _wait(service_bus, -PERIOD, 10 * 10**9)
    assert counters == {"sync_fallbacks": 0, "sensor_ticks": 1}
    kept = service._pending_rx
    assert [(m.arbitration_id, m.is_error_frame) for m in kept] == [
        (0x102, False), (SENSOR, True), (SENSOR, False)]


def test_a_locked_grid_keeps_an_early_frame_and_falls_back_at_the_limit(buses) -> None:
    """Locked (a sensor frame already ran a cycle): a frame 0.5 s before the deadline is far
    earlier than half a period, so it runs nothing; it is kept and, with the limit 0.5 s
    ahead and nothing else arriving, the clock runs the cycle at its deadline."""
    ecu, service_bus = buses
    ecu.send(can.Message(arbitration_id=SENSOR, data=bytes(8), is_extended_id=False))
    tick, service, counters, ticker = _wait(service_bus, 500 * PERIOD, 0, sensor_ticks=1)
    assert counters == {"sync_fallbacks": 1, "sensor_ticks": 1}
    assert [m.arbitration_id for m in service._pending_rx] == [SENSOR]
    # the clock's tick: deadline 0 or, when the receive overslept the limit by a period or
    # more (a loaded machine), the deadline it woke after, the ones before it missed
    assert tick.index == tick.missed and tick.deadline_ns == ticker.deadline_ns(tick.index)
    assert tick.wake_ns >= tick.deadline_ns >= ticker.deadline_ns(0)
    assert ticker.next_index == tick.index + 1


def test_the_first_sensor_frame_runs_a_cycle_however_early_and_aligns_the_grid(
        buses) -> None:
    """Unlocked (no sensor frame yet): a frame 0.5 s before deadline 0 runs cycle 0 at once
    and the grid moves onto it (deadline 0 is the frame's arrival), instead of being kept
    and the cycle left to the clock."""
    ecu, service_bus = buses
    ecu.send(can.Message(arbitration_id=SENSOR, data=bytes(8), is_extended_id=False))
    tick, _, counters, ticker = _wait(service_bus, 500 * PERIOD, 0)
    assert counters == {"sync_fallbacks": 0, "sensor_ticks": 1}
    assert (tick.index, tick.missed) == (0, 0)
    assert ticker.deadline_ns(0) == tick.wake_ns and ticker.next_index == 1


def test_sensor_tick_rounds_to_the_nearest_slot_and_counts_the_skipped_ones() -> None:
    """Unlocked, a frame 3.6 periods after deadline 0 rounds to slot 4 (not 3): 4 missed,
    the grid shifted by -0.4 period onto the frame, next index 5. Locked, a frame 0.3
    period late moves the grid by the slew bound (1 us of 1 ms) only."""
    ticker = Ticker(PERIOD, spin_ns=0, start_ns=0, clock=lambda: 0)
    tick = sensor_tick(ticker, 0, 3_600_000, locked=False)
    assert (tick.index, tick.missed, tick.wake_ns) == (4, 4, 3_600_000)
    assert ticker.start_ns == -400_000 and ticker.next_index == 5
    assert ticker.deadline_ns(4) == 3_600_000
    tick = sensor_tick(ticker, 5, ticker.deadline_ns(5) + 300_000, locked=True)
    assert (tick.index, tick.missed) == (5, 0)
    assert ticker.start_ns == -400_000 + 1_000 and ticker.next_index == 6
    tick = sensor_tick(ticker, 6, ticker.deadline_ns(6) - 300_000, locked=True)
    assert ticker.start_ns == -400_000 and ticker.next_index == 7


def test_sync_trigger_edge_is_half_a_period_before_the_deadline() -> None:
    ticker = Ticker(PERIOD, spin_ns=0, start_ns=0, clock=lambda: 0)
    d = ticker.deadline_ns(3)
    assert sync_trigger(ticker, 3, d - PERIOD // 2)
    assert not sync_trigger(ticker, 3, d - PERIOD // 2 - 1)
    assert sync_trigger(ticker, 3, 0, locked=False)


@pytest.fixture(scope="module")
def pi_artifact(pi_test_artifact):
    return pi_test_artifact


def _service(artifact, bus, cls=None, **given):
    from eps_rt.config import load_config
    from eps_rt.service import Service

    cls = cls or Service
    cfg = load_config({"service.reference": "step", "rt.sched_fifo": False, "rt.cpu": -2,
                       "rt.mlockall": False, "rt.timer_slack_ns": 0, "rt.gc_freeze": False,
                       **given}, env={})
    return cls(cfg, bus, artifact)


def test_sync_timeout_is_in_microseconds_each_fallback_waits_it_past_the_deadline(
        pi_artifact) -> None:
    """--sync with no ECU on the bus and service.sync_timeout_us = 5000: every cycle waits
    its deadline + 5 ms before the clock runs it, so each fallback finds at least 5 deadlines
    of 1 ms passed (missed, counted as overruns). With the timeout taken as 5000 ns the
    fallbacks came 5 us late and nothing was missed."""
    channel = f"loop-timeout-{next(_channel)}"
    bus = can.Bus(interface="virtual", channel=channel)
    try:
        service = _service(pi_artifact, bus, **{"service.sync": True,
                                                "service.sync_timeout_us": 5000.0,
                                                "service.duration_s": 0.05})
        summary = service.run()
    finally:
        bus.shutdown()
    assert summary["sync_fallbacks"] == summary["cycles"] > 0
    assert summary["overruns"] >= 5 * (summary["cycles"] - 1)


def test_the_duration_ends_the_loop_at_its_grid_index(pi_artifact) -> None:
    """service.duration_s = 0.05 at 1 kHz: the stop is requested once grid index 50 is next,
    and the loop ends after the one cycle that sees it: every cycle but the last ran at an
    index below 50, the last at 50 or (deadlines missed just then) later."""
    from eps_rt.service import Service

    indices: list[int] = []

    class Recorded(Service):
        def cycle(self, now_ns, index=None, deadline_ns=None, missed=0):
            indices.append(index)
            return super().cycle(now_ns, index, deadline_ns, missed)

    channel = f"loop-duration-{next(_channel)}"
    bus = can.Bus(interface="virtual", channel=channel)
    try:
        service = _service(pi_artifact, bus, Recorded,
                           **{"service.duration_s": 0.05, "rt.spin_us": 0})
        summary = service.run()
    finally:
        bus.shutdown()
    assert indices[-2] < 50 <= indices[-1] == service.last.cycle
    assert len(indices) == summary["cycles"]
