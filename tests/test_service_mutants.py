"""Service.cycle's accounting and stopping, pinned down by helper-70's hand mutants of
eps_rt/service.py, loop.py and core.py (each test says which defect it catches).

The service runs in lockstep with a scripted ECU on python-can's virtual bus (the real codec).
Where a test checks which phase a piece of work is timed in, the service's phase clock
(``eps_rt.service._pc`` and ``eps_rt.servicerx._pc``, ``time.perf_counter_ns`` in a run) is a
counter that moves only when a known operation runs (a send moves it 1 ms, a pack 10 us, the
core's step 100 ns, ...), so every phase total is a sum worked out by hand and no figure
depends on how fast this machine is.
"""

from __future__ import annotations

import itertools

import can
import pytest
from can.interfaces.virtual import VirtualBus

import eps_rt.service
import eps_rt.servicerx
from eps_rt.config import load_config
from eps_rt.peer import ScriptedEcu
from eps_rt.service import Service, open_log
from eps_rt.servicestats import CONTROL, DECODE, ENCODE, LOG, RECEIVE, SEND

NS = 1_000_000
_channel = itertools.count()

SEND_NS, PACK_NS, STEP_NS, EVENT_NS, FRAME_LOG_NS = 1_000_000, 10_000, 100, 10**9, 10**7


@pytest.fixture(scope="module")
def artifact(pi_test_artifact):
    return pi_test_artifact


class PhaseClock:
    """The phase clock: stands still except where an operation moves it."""

    def __init__(self) -> None:
        self.t = 0

    def __call__(self) -> int:
        return self.t


@pytest.fixture
def clock(monkeypatch: pytest.MonkeyPatch) -> PhaseClock:
    c = PhaseClock()
    monkeypatch.setattr(eps_rt.service, "_pc", c)
    monkeypatch.setattr(eps_rt.servicerx, "_pc", c)
    return c


def _config(**given):
    return load_config({"service.reference": "step", **given}, env={})


class _Timed(VirtualBus):
    """A virtual bus whose send takes SEND_NS on the phase clock (and fails if told to)."""

    clock: PhaseClock
    fail: Exception | None = None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.clock.t += SEND_NS
        if self.fail is not None:
            raise self.fail
        super().send(msg, timeout)


class _EventTimed(Service):
    """Each event (a state change, ...) takes EVENT_NS: no cycle phase's time."""

    def event(self, *args, **kwargs):
        self.clock.t += EVENT_NS
        return super().event(*args, **kwargs)


def _lockstep(artifact, clock, n, *, fail=None, log=None, steps=None):
    channel = f"mut-{next(_channel)}"
    bus = type("Timed", (_Timed,), {"clock": clock, "fail": fail})(channel=channel)
    peer = can.Bus(interface="virtual", channel=channel)
    ecu = ScriptedEcu(peer)
    service = type("S", (_EventTimed,), {"clock": clock})(_config(), bus, artifact, log=log)
    pack, step = service.packer.pack, service.core.step

    def timed_pack(*a, **kw):
        clock.t += PACK_NS
        return pack(*a, **kw)

    def timed_step(*a, **kw):
        clock.t += STEP_NS
        return step(*a, **kw)

    service.packer.pack = timed_pack
    service.core.step = timed_step
    if log is not None:
        frame = log.frame

        def timed_frame(*a, **kw):
            clock.t += FRAME_LOG_NS
            return frame(*a, **kw)

        log.frame = timed_frame
    try:
        for k in range(n):
            ecu.send()
            service.cycle(k * NS)
            ecu.receive()
            ecu.advance()
            if steps is not None:
                steps.append(list(service.phase_ns))
    finally:
        bus.shutdown()
        peer.shutdown()
    return service, ecu


def test_each_piece_of_a_cycle_is_timed_in_its_own_phase(artifact, clock) -> None:
    """20 cycles, the status frame at cycles 0 and 10: 22 sends (1 ms each) are the send
    phase's 22 ms, 22 packs (10 us each) the encode phase's, 20 core steps (100 ns) the
    control phase's, and nothing else moved the clock: receive, decode and log are 0. The
    INIT -> ACTIVE event (1 s) is in none of them."""
    service, ecu = _lockstep(artifact, clock, 20)
    assert len(ecu.status) == 2 and len(ecu.commands) == 20
    assert service.core.state.name == "ACTIVE"
    assert clock.t == 22 * SEND_NS + 22 * PACK_NS + 20 * STEP_NS + EVENT_NS
    phases = service.phase_ns
    assert phases[SEND] == 22 * SEND_NS
    assert phases[ENCODE] == 22 * PACK_NS
    assert phases[CONTROL] == 20 * STEP_NS
    assert phases[RECEIVE] == phases[DECODE] == phases[LOG] == 0


def test_a_failed_send_is_timed_in_the_send_phase(artifact, clock) -> None:
    """Every send fails (CanOperationError 'Transmit buffer full', then a bare CanError):
    each failed send's 1 ms is still the send phase's, counted in tx_errors (2 sends per
    status cycle, 1 else), and its fault (TX_BUFFER_FULL, BUS_ERROR) reaches the core."""
    from eps_rt.safety import Fault

    for fail, fault in ((can.CanOperationError("Transmit buffer full"), Fault.TX_BUFFER_FULL),
                        (can.CanError("gone"), Fault.BUS_ERROR)):
        clock.t = 0
        service, _ = _lockstep(artifact, clock, 12, fail=fail)
        assert service.phase_ns[SEND] == 14 * SEND_NS
        assert service.tx_errors == 14
        assert service.core.monitor.faults & fault


def test_a_logged_frame_is_timed_in_the_log_phase(artifact, clock, tmp_path) -> None:
    """With a log and log.frames: every frame handed to the log (the ECU's two a cycle
    received, the service's command and status sent) takes 10 ms in the log phase, not in
    send or receive: 5 cycles, 10 received, 5 commands and 1 status sent = 16 hand-offs.
    The cycle record's own hand-off is timed on the real clock, in the log phase too (so the
    log phase is at least that), and the control phase keeps exactly its 5 core steps."""
    log = open_log(_config(), artifact, str(tmp_path / "phases.mcap"))
    try:
        service, ecu = _lockstep(artifact, clock, 5, log=log)
    finally:
        assert log.close() == 0
    assert len(ecu.commands) == 5 and len(ecu.status) == 1
    phases = service.phase_ns
    assert phases[SEND] == 6 * SEND_NS
    assert phases[CONTROL] == 5 * STEP_NS
    assert phases[ENCODE] == 6 * PACK_NS
    assert phases[LOG] >= 16 * FRAME_LOG_NS         # + the 5 records' real hand-off time


# ---- the cycle's bookkeeping, on the real clock (no figure of it is a duration)

def _rig(artifact, cfg=None, bus_cls=None, log=None):
    channel = f"mut-{next(_channel)}"
    bus = (bus_cls or VirtualBus)(channel=channel)
    peer = can.Bus(interface="virtual", channel=channel)
    service = Service(cfg or _config(), bus, artifact, log=log)
    inputs = []
    step = service.core.step

    def recorded_step(k, x):
        inputs.append((k, x))
        return step(k, x)

    service.core.step = recorded_step
    return service, bus, peer, inputs


def _close(*buses) -> None:
    for bus in buses:
        bus.shutdown()


def test_the_default_index_rounds_the_wake_to_the_grid_and_never_repeats(artifact) -> None:
    """No index given: the grid index is the wake time rounded to the period, and at least
    the last cycle's + 1. Wakes at 0, 0.4 and 2.6 ms are cycles 0, 1 (0.4 rounds to 0, one
    was run) and 3 (2.6 rounds to 3)."""
    service, bus, peer, _ = _rig(artifact)
    try:
        cycles = [service.cycle(t).cycle for t in (0, 400_000, 2_600_000)]
    finally:
        _close(bus, peer)
    assert cycles == [0, 1, 3]


def test_sample_ages_count_cycles_since_each_came_and_minus_1_before(artifact) -> None:
    """The ECU sends one torque frame in cycle 0 and nothing after: the core sees torque
    ages 0, 1, 2, 3 and the velocity's -1 (never came)."""
    from eps_rt.codec import Packer

    service, bus, peer, inputs = _rig(artifact)
    packer = Packer()
    try:
        peer.send(packer.pack("EPS_TorqueSensor", {"TorsionBarTorque": 0.25,
                                                   "TorqueSensorStatus": 0}))
        for k in range(4):
            service.cycle(k * NS)
    finally:
        _close(bus, peer)
    assert [x.torque_age_ticks for _, x in inputs] == [0, 1, 2, 3]
    assert [x.velocity_age_ticks for _, x in inputs] == [-1] * 4
    assert [x.torque_nm for _, x in inputs] == [0.25] * 4


def test_rx_rejected_is_this_cycles_rejects(artifact) -> None:
    """Two torque frames of the wrong length (DLC errors, no CRC error) in cycle 1, none in
    cycles 0 and 2: the core is told 0, 2, 0 rejects: the cycle's own, of any kind."""
    service, bus, peer, inputs = _rig(artifact)
    sensor = service.packer.frame_id("EPS_TorqueSensor")
    try:
        service.cycle(0)
        for _ in range(2):
            peer.send(can.Message(arbitration_id=sensor, data=bytes(3), is_extended_id=False))
        service.cycle(NS)
        service.cycle(2 * NS)
    finally:
        _close(bus, peer)
    assert [x.rx_rejected for _, x in inputs] == [0, 2, 0]


def test_a_can_reference_of_cycle_0_has_age_0(artifact) -> None:
    """The CAN reference, sensor and velocity all arrive in cycle 0: the reference's age is
    0 there (as the samples'), not 'none yet'."""
    from eps_rt.codec import Packer

    service, bus, peer, inputs = _rig(artifact, _config(**{"service.reference": "can"}))
    packer = Packer()
    try:
        peer.send(packer.pack("EPS_TorqueReference", {"SteeringTorqueReference": 0.5,
                                                      "ReferenceValid": 1}))
        service.cycle(0)
    finally:
        _close(bus, peer)
    (_, x), = inputs
    assert (x.reference_age_ticks, x.torque_ref_nm, x.reference_valid) == (0, 0.5, True)


def test_a_profile_waits_at_its_start_until_the_loop_is_active(artifact) -> None:
    """sine:5 (5 Hz, starts at 0): 50 cycles without the ECU (INIT), then it sends: until the
    first ACTIVE cycle the reference is the profile's value at its start, 0 Nm, not the
    value 50 ms into it (sin(pi/2) of the amplitude)."""
    service, bus, peer, _ = _rig(artifact, _config(**{"service.reference": "sine:5"}))
    ecu = ScriptedEcu(peer)
    try:
        records = [service.cycle(k * NS) for k in range(50)]
        for k in range(50, 53):
            ecu.send()
            records.append(service.cycle(k * NS))
    finally:
        _close(bus, peer)
    assert all(r.state.name == "INIT" for r in records[:50])
    assert [r.torque_ref_nm for r in records[:50]] == [0.0] * 50
    first = next(i for i, r in enumerate(records) if r.state.name == "ACTIVE")
    assert records[first].torque_ref_nm == 0.0


def test_the_status_frame_is_due_once_per_slot_when_it_lands_on_a_slots_last_cycle(
        artifact) -> None:
    """Cycles at 0, 9, 19, ..., 99 (9 deadlines missed each time): slot 0 (cycles 0-9) had
    its frame at 0; each later slot n (10 n .. 10 n + 9) has one at its last cycle 10 n + 9:
    10 frames for 10 slots. Counting the next slot from the cycle after, a frame at 19 made
    slot 2's cycle 29 wait for slot 3: 6 frames."""
    service, bus, peer, _ = _rig(artifact)
    ecu = ScriptedEcu(peer)
    try:
        for k in [0, *range(9, 100, 10)]:
            ecu.send()
            service.cycle(k * NS, k, k * NS, 0 if k == 0 else 9 if k > 9 else 8)
            ecu.receive()
    finally:
        _close(bus, peer)
    assert len(ecu.status) == 10


class _StatusFails(VirtualBus):
    """A bus whose status frames never go out (commands do)."""

    status_id = 0

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.arbitration_id == self.status_id:
            raise can.CanOperationError("Transmit buffer full")
        super().send(msg, timeout)


def test_a_failing_status_send_is_the_next_cycles_fault_only(artifact) -> None:
    """Only the status frame's send fails (cycles 0, 10, 20): its TX_BUFFER_FULL reaches the
    next cycle's core (1, 11, 21) like a command's would, and only that cycle's: a send
    that works again clears it."""
    from eps_rt.codec import Packer
    from eps_rt.safety import Fault

    status_id = Packer().frame_id("EPS_ControllerStatus")
    cls = type("StatusFails", (_StatusFails,), {"status_id": status_id})
    service, bus, peer, inputs = _rig(artifact, bus_cls=cls)
    ecu = ScriptedEcu(peer)
    try:
        for k in range(25):
            ecu.send()
            service.cycle(k * NS)
            ecu.receive()
            ecu.advance()
    finally:
        _close(bus, peer)
    assert service.tx_errors == 3
    full = [k for k, x in inputs if x.input_faults & Fault.TX_BUFFER_FULL]
    assert full == [1, 11, 21]


def test_t_s_and_lateness_come_from_the_deadline(artifact) -> None:
    """Each cycle woken 0.3 ms after its deadline k ms: t_s is the deadline's k ms, and the
    lateness statistics hold 300 us for each (not 0: the wake minus the deadline). Without a
    deadline given, the wake is the deadline: lateness 0."""
    service, bus, peer, _ = _rig(artifact)
    service.start_ns = 0                                # deadline 0 is t = 0
    try:
        records = [service.cycle(k * NS + 300_000, k, k * NS) for k in range(5)]
        assert [r.t_s for r in records] == pytest.approx([k * 1e-3 for k in range(5)],
                                                         abs=1e-15)
        late = service.summary()["lateness"]
        assert (late["n"], late["mean_us"], late["max_us"]) == (5, 300.0, 300.0)
    finally:
        _close(bus, peer)
    service, bus, peer, _ = _rig(artifact)
    try:
        for t in (0, 1_300_000, 2_600_000):            # off the grid, no deadline given
            service.cycle(t)
        assert service.summary()["lateness"]["max_us"] == 0.0
    finally:
        _close(bus, peer)


def test_loop_overruns_saturate_at_65535_in_the_status_frame(artifact) -> None:
    """70000 deadlines missed: LoopOverruns (16 bits, 0..65535 in the shipped DBC) says
    65535, the counter itself 70000."""
    service, bus, peer, _ = _rig(artifact)
    ecu = ScriptedEcu(peer)
    try:
        ecu.send()
        service.cycle(0, 0, 0, missed=70000)
        ecu.receive()
    finally:
        _close(bus, peer)
    assert service.overruns == 70000
    assert [s["LoopOverruns"] for s in ecu.status] == [65535]


def test_the_first_status_frame_has_the_state_after_its_cycle(artifact) -> None:
    """Cycle 0 arms the loop (INIT -> ACTIVE) and sends the first status frame: State = 1
    (ACTIVE), the monitor's state after the cycle, not the INIT before it."""
    service, bus, peer, _ = _rig(artifact)
    ecu = ScriptedEcu(peer)
    try:
        ecu.send()
        record = service.cycle(0)
        ecu.receive()
    finally:
        _close(bus, peer)
    assert record.state.name == "ACTIVE"
    assert [s["State"] for s in ecu.status] == [1]


def test_stopped_means_a_requested_stop_that_reached_0_nm(artifact) -> None:
    """``stopped`` (what ends the loop): a sensor timeout alone (SAFE_STOP at 0 Nm, no
    request) is not stopped: the service may recover. Bus-off (FAULT) and a stop request:
    stopped once the command is 0 Nm, FAULT as SAFE_STOP."""
    service, bus, peer, _ = _rig(artifact)
    ecu = ScriptedEcu(peer)
    try:
        for k in range(300):
            if k == 100:
                ecu.silent = True
            ecu.send()
            service.cycle(k * NS)
            ecu.receive()
            ecu.advance()
        assert service.core.state.name == "SAFE_STOP" and service.core.command_nm == 0.0
        assert not service.stopped
    finally:
        _close(bus, peer)
    from eps_rt.codec import CAN_ERR_BUSOFF

    service, bus, peer, _ = _rig(artifact)
    ecu = ScriptedEcu(peer)
    try:
        for k in range(400):
            if k == 100:
                peer.send(can.Message(arbitration_id=CAN_ERR_BUSOFF, is_error_frame=True,
                                      dlc=8, data=bytes(8)))
            if k == 110:
                service.request_stop()
            ecu.send()
            service.cycle(k * NS)
            ecu.receive()
            ecu.advance()
        assert service.core.state.name == "FAULT" and service.core.command_nm == 0.0
        assert service.stopped
    finally:
        _close(bus, peer)


def test_a_second_stop_aborts_the_ramp_only_a_ramp_time_after_the_first(artifact) -> None:
    """Service.stop: a second call safety.ramp_time_s or more after the first aborts (the
    ramp should have ended), a sooner one is the same request twice. ramp_time_s = 5 s: a
    second call 20 ms after the first keeps the ramp; ramp_time_s = 0.05 s: a second call
    60 ms after the first aborts. (Each margin is seconds or a sleep's own floor, never a
    race with this machine's speed.)"""
    import time

    service, bus, peer, _ = _rig(artifact, _config(**{"safety.ramp_time_s": 5.0}))
    try:
        service.stop()
        time.sleep(0.02)
        service.stop()
        assert service._stop_requested and not service._abort
    finally:
        _close(bus, peer)
    service, bus, peer, _ = _rig(artifact, _config(**{"safety.ramp_time_s": 0.05}))
    try:
        service.stop()
        time.sleep(0.06)
        service.stop()
        assert service._abort
        service.stop()                                  # and stays aborted
        assert service._abort
    finally:
        _close(bus, peer)


def _manual_frames(peer, packer, k, *, velocity=True, torque_status=0):
    peer.send(packer.pack("EPS_TorqueSensor", {"TorsionBarTorque": 0.0,
                                               "TorqueSensorStatus": torque_status}))
    if velocity:
        peer.send(packer.pack("EPS_RotorVelocity", {"RotorVelocity": 0.0,
                                                    "RotorVelocityStatus": 0}))


def test_a_degraded_cycle_sends_control_active(artifact) -> None:
    """DEGRADED runs the controller on held samples (ControlActive 1 on the bus and in the
    cycle's record): the velocity frames stop at cycle 10, so its sample is older than
    stale_ticks (3) from cycle 13 and below timeout_ticks (10) until 20."""
    from eps_rt.codec import Packer

    service, bus, peer, _ = _rig(artifact)
    ecu = ScriptedEcu(peer)                  # receives only: the frames are sent by hand
    packer = Packer()
    records = []
    try:
        for k in range(16):
            _manual_frames(peer, packer, k, velocity=k < 10)
            records.append(service.cycle(k * NS))
            ecu.receive()
    finally:
        _close(bus, peer)
    assert [r.state.name for r in records[12:16]] == ["ACTIVE", "DEGRADED", "DEGRADED",
                                                      "DEGRADED"]
    assert all(r.control_active for r in records)
    assert [a for _, a in ecu.commands] == [1] * 16


def test_a_state_event_names_the_faults_that_caused_the_stop(artifact) -> None:
    """The torque sensor reports a bad status from cycle 10 on: DEGRADED (SENSOR_STATUS),
    and with no usable sample its age passes timeout_ticks (10) at cycle 20: SAFE_STOP. The
    stop's event names what stopped it, SENSOR_TIMEOUT, not every fault seen since; and,
    the sensor good again from cycle 25, a bus-off in SAFE_STOP (FAULT) is said as BUS_OFF,
    though the monitor still holds the timeout."""
    from eps_rt.codec import Packer

    events = []

    class Said(Service):
        def event(self, kind, detail, *args, **kwargs):
            events.append((kind, detail))
            return super().event(kind, detail, *args, **kwargs)

    channel = f"mut-{next(_channel)}"
    bus = can.Bus(interface="virtual", channel=channel)
    peer = can.Bus(interface="virtual", channel=channel)
    service = Said(_config(), bus, artifact)
    packer = Packer()
    from eps_rt.codec import CAN_ERR_BUSOFF

    try:
        for k in range(30):
            _manual_frames(peer, packer, k, torque_status=1 if 10 <= k < 25 else 0)
            if k == 27:                         # bus-off in SAFE_STOP: latched, FAULT
                peer.send(can.Message(arbitration_id=CAN_ERR_BUSOFF, is_error_frame=True,
                                      dlc=8, data=bytes(8)))
            service.cycle(k * NS)
    finally:
        _close(bus, peer)
    states = [d for kind, d in events if kind == "state"]
    assert states[0] == "INIT -> ACTIVE"
    assert states[1].startswith("ACTIVE -> DEGRADED (") and "SENSOR_STATUS" in states[1]
    assert states[2] == "DEGRADED -> SAFE_STOP (SENSOR_TIMEOUT)"
    # the sensor is back from cycle 25 (SAFE_STOP holds its timeout: no auto recovery): the
    # FAULT's event names the bus-off that latched it, not the timeout still held too
    assert states[3:] == ["SAFE_STOP -> FAULT (BUS_OFF)"]


def test_the_cycle_record_logs_lateness_in_us_each_age_in_its_field_and_the_drops(
        artifact, tmp_path) -> None:
    """/eps/cycle, read back from the MCAP file: cycles woken 250 us after their deadlines
    log lateness_us 250; a torque frame in cycle 0 only: torque_age_ticks 0, 1, 2, 3 and
    velocity_age_ticks none (never came). Then the writer stopped (SIGSTOP) while 600
    cycles fill its 256-record rings: the records after that carry log_drops > 0, the drops
    so far (a record written at cycle k says how many were lost before it)."""
    import json
    import signal
    import time

    from mcap.reader import make_reader

    from eps_rt.codec import Packer

    cfg = _config(**{"log.ring_cycles": 256, "log.ring_frames": 256})
    path = tmp_path / "fields.mcap"
    log = open_log(cfg, artifact, str(path))
    service, bus, peer, _ = _rig(artifact, cfg, log=log)
    try:
        peer.send(Packer().pack("EPS_TorqueSensor", {"TorsionBarTorque": 0.25,
                                                     "TorqueSensorStatus": 0}))
        for k in range(4):
            service.cycle(k * NS + 250_000, k, k * NS)
        time.sleep(0.5)                                  # the writer has caught up
        log.process.send_signal(signal.SIGSTOP)
        for k in range(4, 604):
            service.cycle(k * NS, k, k * NS)
        log.process.send_signal(signal.SIGCONT)
        time.sleep(1.0)                                  # it drains the rings
        for k in range(604, 614):
            service.cycle(k * NS, k, k * NS)
        drops = log.drops
    finally:
        log.process.send_signal(signal.SIGCONT)
        _close(bus, peer)
    assert log.close() == 0
    assert drops > 0
    with open(path, "rb") as f:
        cycles = [json.loads(m.data) for _, _, m in
                  make_reader(f).iter_messages(topics=["/eps/cycle"])]
    first = cycles[:4]
    assert [c["cycle"] for c in first] == [0, 1, 2, 3]
    assert [c["lateness_us"] for c in first] == [250.0] * 4
    assert [c["torque_age_ticks"] for c in first] == [0, 1, 2, 3]
    assert [c["velocity_age_ticks"] for c in first] == [None] * 4
    assert cycles[-1]["cycle"] == 613 and 0 < cycles[-1]["log_drops"] <= drops


def test_the_cycle_statistics_include_the_records_log_hand_off(artifact, tmp_path) -> None:
    """The summary's compute is the cycle from its wake to the log hand-off of its record
    (issue 4's definition; the logged compute_us cannot hold its own hand-off). A hand-off
    made to take 20 ms (a sleep, which never returns early): every cycle's compute is 20 ms
    or more. Stopped before the hand-off, it was the cycle's 0.1 ms or so."""
    import time

    log = open_log(_config(), artifact, str(tmp_path / "handoff.mcap"))
    cycle = log.cycle

    def slow_cycle(*values):
        time.sleep(0.02)
        return cycle(*values)

    log.cycle = slow_cycle
    service, bus, peer, _ = _rig(artifact, log=log)
    try:
        for k in range(5):
            service.cycle(k * NS)
    finally:
        _close(bus, peer)
        assert log.close() == 0
    compute = service.summary()["compute"]
    assert compute["n"] == 5 and compute["p50_us"] >= 20_000.0
