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
from can.interfaces.virtual import VirtualBus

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
    """service.duration_s = 0.05 at 1 kHz: the stop is requested for the first cycle whose
    index is 50 or more, and the loop ends after that one cycle, which sees it: every cycle
    but the last ran at an index below 50, the last at 50 or (deadlines missed just then)
    later."""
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


# ---- helper-70's mutants of loop.py (each test says which defect it catches)

class _DeadBus(can.BusABC):
    """A bus whose receive fails (the interface gone); counts the calls."""

    def __init__(self) -> None:
        super().__init__(channel="dead")
        self.calls = 0

    def _recv_internal(self, timeout):
        self.calls += 1
        raise can.CanOperationError("interface gone")

    def send(self, msg, timeout=None) -> None:
        raise can.CanOperationError("interface gone")


def test_a_receive_error_ends_the_wait_at_once_for_the_clock() -> None:
    """recv raising: one call, then the clock's cycle (the drain reports the error). Retried
    instead, the wait called recv in a busy loop until deadline + timeout (here 2 s)."""
    bus = _DeadBus()
    ticker = Ticker(PERIOD, spin_ns=0, start_ns=time.monotonic_ns() - PERIOD)
    service = SimpleNamespace(bus=bus, _pending_rx=[])
    counters = {"sync_fallbacks": 0, "sensor_ticks": 1}
    tick = _sync_wait(service, ticker, 2 * 10**9, SENSOR, counters)
    assert bus.calls == 1
    assert counters == {"sync_fallbacks": 1, "sensor_ticks": 1}
    assert tick.index == tick.missed >= 1 and service._pending_rx == []


class _HandshakeBus(VirtualBus):
    """A virtual bus that tells a sender thread when the wait has begun to receive."""

    receiving = None

    def _recv_internal(self, timeout):
        self.receiving.set()
        return super()._recv_internal(timeout)


def test_the_frame_time_is_read_after_it_arrived(buses) -> None:
    """The first sensor frame runs the cycle at its arrival: the tick's wake (and the grid's
    new deadline) is the clock read after recv returned it, so it is no earlier than the
    moment the ECU sent it. The clock read before the wait began blocking (stale by the whole
    wait) put the grid before the frame."""
    import threading

    channel = f"loop-arrival-{next(_channel)}"
    ecu = can.Bus(interface="virtual", channel=channel)
    bus = type("Hs", (_HandshakeBus,), {"receiving": threading.Event()})(channel=channel)
    sent_ns = []

    def send_when_waiting() -> None:
        bus.receiving.wait(10)
        sent_ns.append(time.monotonic_ns())
        ecu.send(can.Message(arbitration_id=SENSOR, data=bytes(8), is_extended_id=False))

    thread = threading.Thread(target=send_when_waiting)
    thread.start()
    try:
        ticker = Ticker(PERIOD, spin_ns=0, start_ns=time.monotonic_ns() + 500 * PERIOD)
        service = SimpleNamespace(bus=bus, _pending_rx=[])
        counters = {"sync_fallbacks": 0, "sensor_ticks": 0}
        tick = _sync_wait(service, ticker, 10 * 10**9, SENSOR, counters)
    finally:
        thread.join()
        ecu.shutdown()
        bus.shutdown()
    assert counters == {"sync_fallbacks": 0, "sensor_ticks": 1}
    assert tick.wake_ns >= sent_ns[0] and ticker.deadline_ns(0) == tick.wake_ns


def test_a_locked_sensor_ticks_deadline_is_its_wake_time() -> None:
    """The loop's docstring: a sensor-triggered cycle's deadline is its wake time (a logged
    t_s is when the frame came), also when the slew bound leaves the grid's deadline off
    it: a frame 0.3 period after deadline 5 moves the grid 1 us only, the tick's deadline
    is the frame's time, not deadline 5 + 1 us."""
    ticker = Ticker(PERIOD, spin_ns=0, start_ns=0, clock=lambda: 0)
    ticker.skip_to(5)
    tick = sensor_tick(ticker, 5, 5 * PERIOD + 300_000, locked=True)
    assert (tick.index, tick.missed) == (5, 0)
    assert tick.deadline_ns == tick.wake_ns == 5 * PERIOD + 300_000
    assert ticker.deadline_ns(5) == 5 * PERIOD + 1_000


def test_the_clock_runs_the_cycle_at_its_own_deadline_plus_timeout() -> None:
    """No frame: the fallback ends at the waited cycle's deadline + sync_timeout. A period of
    1 s, deadline 0 20 ms ahead, timeout 0: the clock runs cycle 0 (not missed). A wait to
    the next deadline + timeout ran cycle 1 a second later, cycle 0 counted missed."""
    channel = f"loop-own-{next(_channel)}"
    bus = can.Bus(interface="virtual", channel=channel)
    try:
        ticker = Ticker(10**9, spin_ns=0, start_ns=time.monotonic_ns() + 20 * PERIOD)
        service = SimpleNamespace(bus=bus, _pending_rx=[])
        counters = {"sync_fallbacks": 0, "sensor_ticks": 1}
        tick = _sync_wait(service, ticker, 0, SENSOR, counters)
    finally:
        bus.shutdown()
    assert counters == {"sync_fallbacks": 1, "sensor_ticks": 1}
    assert (tick.index, tick.missed) == (0, 0) and ticker.next_index == 1


def _recorded(artifact, bus, stop_at: int | None = None, late_at: int | None = None,
              abort: bool = False, **given):
    """A service that records each cycle's (index, record, shutdown requested) and its
    events; it calls stop() itself once a cycle of index ``stop_at`` or later has run (with
    ``abort`` a second time, ``safety.ramp_time_s`` later: the abort), and overruns after
    the first cycle of index ``late_at`` or later (it sleeps 12 periods: the next wake is
    11 or more deadlines later, whatever this machine's speed)."""
    from eps_rt.service import Service

    class Recorded(Service):
        def __init__(self, *args, **kwargs) -> None:
            self.ran: list = []
            self.seen_stop: list = []
            self.overran = False
            self.events: list = []
            super().__init__(*args, **kwargs)

        def cycle(self, now_ns, index=None, deadline_ns=None, missed=0):
            record = super().cycle(now_ns, index, deadline_ns, missed)
            self.ran.append((index, record))
            self.seen_stop.append(self.core.monitor.shutdown_requested)
            if late_at is not None and index >= late_at and not self.overran:
                self.overran = True
                time.sleep(12 * self.period_ns * 1e-9)
            if stop_at is not None and index >= stop_at and not self._stop_calls:
                self.stopped_at = index
                self.stop()
                if abort:                       # a second request a ramp time later
                    time.sleep(self.config["safety.ramp_time_s"] + 0.01)
                    self.stop()
            return record

        def event(self, kind, detail, *args, **kwargs):
            self.events.append((kind, detail))
            return super().event(kind, detail, *args, **kwargs)

    return _service(artifact, bus, Recorded, **given)


def test_a_clock_cycles_t_s_is_its_grid_deadline(pi_artifact) -> None:
    """Clock mode: cycle k's t_s is its deadline since the grid's start, k * 1 ms exactly,
    whenever the cycle woke. With the service's start taken from its first cycle's wake, or
    the wake passed as the deadline, every t_s was off by a lateness."""
    bus = can.Bus(interface="virtual", channel=f"loop-ts-{next(_channel)}")
    try:
        service = _recorded(pi_artifact, bus, **{"service.duration_s": 0.03, "rt.spin_us": 0})
        service.run()
    finally:
        bus.shutdown()
    assert len(service.ran) >= 2
    for index, record in service.ran:
        assert record.cycle == index
        assert record.t_s == pytest.approx(index * 1e-3, abs=1e-12)


def test_duration_0_runs_until_stopped(pi_artifact) -> None:
    """service.duration_s = 0 is 'until stopped' (README): the loop runs on until stop(),
    called here once cycle 30 has run, then ends after the stop cycles. Taken as a duration
    of 0 s, the loop stopped at its first cycle."""
    bus = can.Bus(interface="virtual", channel=f"loop-d0-{next(_channel)}")
    try:
        service = _recorded(pi_artifact, bus, stop_at=30, **{"service.duration_s": 0.0,
                                                              "rt.spin_us": 0})
        service.run()
    finally:
        bus.shutdown()
    indices = [i for i, _ in service.ran]
    assert indices[-1] > 30 and max(indices[:-1]) >= 30


def test_a_stop_in_safe_stop_at_0_nm_still_runs_a_cycle_that_sees_it(pi_artifact) -> None:
    """The interface gone (receive and send fail): BUS_ERROR, SAFE_STOP at 0 Nm from the
    first cycle on. stop() after cycle 20 (or the first after it the machine ran): the core
    is already 'stopped' once the request is made, yet the loop ends only after a cycle has
    seen the request (run_loop's stop_index): exactly one more cycle."""
    bus = can.Bus(interface="virtual", channel=f"loop-stopidx-{next(_channel)}")
    service = _recorded(pi_artifact, bus, stop_at=20, **{"service.duration_s": 0.0,
                                                          "rt.spin_us": 0})
    bus.shutdown()
    summary = service.run()
    indices = [i for i, _ in service.ran]
    assert summary["state"] == "SAFE_STOP" and summary["first_fault"] == "BUS_ERROR"
    assert indices[-2] == service.stopped_at < indices[-1] and service.stopped_at >= 20


def test_one_stale_frame_before_the_loop_is_an_rx_event(pi_artifact) -> None:
    """A single frame queued before the loop started is dropped unparsed and said (an 'rx'
    event with its count), as any number of them."""
    channel = f"loop-backlog-{next(_channel)}"
    bus = can.Bus(interface="virtual", channel=channel)
    peer = can.Bus(interface="virtual", channel=channel)
    try:
        service = _recorded(pi_artifact, bus, **{"service.duration_s": 0.01, "rt.spin_us": 0})
        peer.send(can.Message(arbitration_id=SENSOR, data=bytes(8), is_extended_id=False))
        service.run()
    finally:
        bus.shutdown()
        peer.shutdown()
    assert ("rx", "1 frames queued before the loop started dropped unparsed (stale)") in \
        service.events


def test_the_duration_rounds_to_the_nearest_cycle(tmp_path) -> None:
    """service.duration_s = 0.0464 at 1250 Hz is 58 cycles (0.0464 x 1250 is
    57.99999999999999 in doubles): the stop is requested for the first cycle at index 58 or
    more, the last one (as 0.05 s at 1 kHz ends at 50); truncated, it came at 57."""
    from eps_rt.artifact import load_artifact, write_artifact

    dt = 0.0008
    write_artifact(tmp_path / "pi.json", name="pi_1250", dt_s=dt, A=[[1.0]],
                   B=[[dt, -dt, 0.0]], C=[[20.0]], D=[[2.0, -2.0, 0.0]],
                   design={"method": "test PI"})
    bus = can.Bus(interface="virtual", channel=f"loop-round-{next(_channel)}")
    try:
        service = _recorded(load_artifact(tmp_path / "pi.json"), bus,
                            **{"service.duration_s": 0.0464, "service.rate_hz": 1250.0,
                               "rt.spin_us": 0})
        service.run()
    finally:
        bus.shutdown()
    indices = [i for i, _ in service.ran]
    assert indices[-2] < 58 <= indices[-1]


def test_a_late_wake_past_the_duration_runs_no_cycle_without_the_stop(pi_artifact) -> None:
    """service.duration_s = 0.05 at 1 kHz, and a cycle at index 40 or later (40 unless the
    machine made it skip some) overruns by 12 periods: the next wake lands 12 or more indices
    later, past the end index 50. That cycle must see the stop request (every cycle at index
    50 or later ran stopping; the loop ends after it). The stop was decided before the wait,
    on the index the loop expected next, so the late cycle ran on as if the duration had not
    ended and the stop came one cycle later."""
    bus = can.Bus(interface="virtual", channel=f"loop-late-{next(_channel)}")
    try:
        service = _recorded(pi_artifact, bus, late_at=40,
                            **{"service.duration_s": 0.05, "rt.spin_us": 0})
        service.run()
    finally:
        bus.shutdown()
    indices = [i for i, _ in service.ran]
    late = next(j for j, i in enumerate(indices) if i >= 40)
    assert indices[late + 1] >= 50
    after_end = [seen for i, seen in zip(indices, service.seen_stop, strict=True) if i >= 50]
    assert after_end == [True]


def test_an_aborting_second_stop_ends_the_loop_at_once_with_the_zero_command(
        pi_artifact) -> None:
    """stop() after cycle 20, and again safety.ramp_time_s (0.05 s) later: the abort. The
    loop runs no further cycle, and still sends the last zero command (ControlActive 0) and
    a status frame after it: one command frame more than the cycles run."""
    from eps_rt.codec import Parser

    channel = f"loop-abort-{next(_channel)}"
    bus = can.Bus(interface="virtual", channel=channel)
    peer = can.Bus(interface="virtual", channel=channel)
    try:
        service = _recorded(pi_artifact, bus, stop_at=20, abort=True,
                            **{"service.duration_s": 0.0, "safety.ramp_time_s": 0.05,
                               "rt.spin_us": 0})
        service.run()
        parser = Parser(messages=["EPS_MotorTorqueCmd", "EPS_ControllerStatus"])
        frames = [f for m in iter(lambda: peer.recv(0), None)
                  if (f := parser.feed(m, 0)) is not None]
    finally:
        bus.shutdown()
        peer.shutdown()
    indices = [i for i, _ in service.ran]
    assert service._abort and indices[-1] == service.stopped_at >= 20
    commands = [f.values for f in frames if f.name == "EPS_MotorTorqueCmd"]
    assert len(commands) == len(indices) + 1
    assert commands[-1] == {"MotorTorqueRequest": 0.0, "ControlActive": 0}
    assert frames[-1].name == "EPS_ControllerStatus"


def test_a_sync_loop_that_never_heard_the_ecu_says_no_sync(pi_artifact) -> None:
    """--sync with no ECU on the bus: every cycle is a clock fallback, the grid never locks
    onto a sensor frame, so there is no 'sync' event (it was said at the first fallback,
    claiming a lock of +0.0 us)."""
    bus = can.Bus(interface="virtual", channel=f"loop-nosync-{next(_channel)}")
    try:
        service = _recorded(pi_artifact, bus, **{"service.sync": True,
                                                 "service.sync_timeout_us": 100.0,
                                                 "service.duration_s": 0.02})
        summary = service.run()
    finally:
        bus.shutdown()
    assert summary["sync_fallbacks"] == summary["cycles"] > 0
    assert [kind for kind, _ in service.events if kind == "sync"] == []
    assert summary["sync_grid_moved_us"] == 0.0
