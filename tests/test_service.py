"""Service in lockstep with a scripted ECU on python-can's virtual bus (the real codec)."""

from __future__ import annotations

import contextlib
import itertools
import json
import math
import signal
import threading
import time
from pathlib import Path

import can
import pytest
from can.interfaces.virtual import VirtualBus
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from eps_rt.artifact import load_artifact, write_artifact
from eps_rt.codec import CAN_ERR_BUSOFF, Packer
from eps_rt.config import load_config
from eps_rt.core import CoreInputs
from eps_rt.peer import ScriptedEcu
from eps_rt.safety import Fault, State
from eps_rt.service import Service, build_core, open_log

DT = 1e-3
NS = 1_000_000
LIMIT, RATE = 4.0, 1000.0
_channel = iter(range(1_000_000))


@pytest.fixture(scope="module")
def artifact(pi_test_artifact):
    return pi_test_artifact


def config(**given):
    base = {"service.reference": "step", "limits.torque_limit_nm": LIMIT,
            "limits.rate_limit_nm_per_s": RATE}
    base.update(given)
    return load_config(base, env={})


class Rig:
    """Service and scripted ECU on one virtual channel, stepped together."""

    def __init__(self, artifact, cfg=None, log=None, service_bus=None) -> None:
        channel = f"svc-{next(_channel)}"
        self.bus = service_bus(channel) if service_bus else can.Bus(interface="virtual",
                                                                    channel=channel)
        self.peer_bus = can.Bus(interface="virtual", channel=channel)
        self.ecu = ScriptedEcu(self.peer_bus)
        self.service = Service(cfg or config(), self.bus, artifact, log=log)
        self.k = 0

    def step(self, n: int = 1):
        record = None
        for _ in range(n):
            self.ecu.send()
            record = self.service.cycle(self.k * NS)
            self.ecu.receive()
            self.ecu.advance()
            self.k += 1
        return record

    def close(self) -> None:
        self.bus.shutdown()
        self.peer_bus.shutdown()


@pytest.fixture
def rig(artifact):
    r = Rig(artifact)
    yield r
    r.close()


@contextlib.contextmanager
def thread_peer(prefix: str, make_service, sleep_s: float):
    """A service on a fresh virtual channel and a scripted ECU answering it from a thread
    (receive, advance, send, sleep ``sleep_s``); yields ``(service, ecu)`` with the thread
    running, and stops, joins and shuts both buses down afterwards."""
    channel = f"{prefix}-{next(_channel)}"
    bus = can.Bus(interface="virtual", channel=channel)
    peer = can.Bus(interface="virtual", channel=channel)
    ecu = ScriptedEcu(peer)
    service = make_service(bus)
    done = threading.Event()

    def peer_loop() -> None:
        while not done.is_set():
            ecu.receive()
            ecu.advance()
            ecu.send()
            time.sleep(sleep_s)

    thread = threading.Thread(target=peer_loop)
    thread.start()
    try:
        yield service, ecu
    finally:
        done.set()
        thread.join()
        ecu.receive()
        bus.shutdown()
        peer.shutdown()


def run_stopped_at(service: Service, at_s: float, stop) -> dict:
    """``service.run()`` with ``stop()`` called from a timer ``at_s`` after the start."""
    timer = threading.Timer(at_s, stop)
    timer.start()
    try:
        return service.run()
    finally:
        timer.cancel()


def test_tracks_the_step_with_status_at_100_hz(rig: Rig) -> None:
    record = rig.step(1500)
    assert record.state is State.ACTIVE and record.control_active
    assert record.torque_ref_nm == 1.0
    assert abs(rig.ecu.torque_nm - 1.0) < 0.02            # the PI's integrator removes the error
    assert len(rig.ecu.status) == 150                     # every 10th of 1500 cycles
    assert rig.ecu.status[-1] == {"State": 1, "FaultCode": 0, "LoopOverruns": 0}
    assert all(active == 1 for _, active in rig.ecu.commands)
    # every cycle's cost is counted twice: on the wall clock and as the thread's CPU time,
    # which never runs ahead of the wall clock
    summary = rig.service.summary()
    assert summary["compute"]["n"] == summary["compute_cpu"]["n"] == 1500
    assert 0 < summary["compute_cpu"]["p50_us"] <= summary["compute"]["p50_us"] + 1


def test_compute_is_split_into_its_phases_and_they_add_up(artifact, tmp_path: Path) -> None:
    """Where each cycle's time goes: every phase of PHASES ran, the log's only with a log, and
    the phases plus the loop's own rest are the measured compute, cycle for cycle."""
    from eps_rt.service import PHASES

    for log in (None, open_log(config(), artifact, str(tmp_path / "phases.mcap"))):
        rig = Rig(artifact, log=log)
        try:
            rig.step(400)
        finally:
            rig.close()
        if log is not None:
            assert log.close() == 0
        summary = rig.service.summary()
        phases = summary["compute_phases_us"]
        assert list(phases) == [*PHASES, "other"]
        for name in ("receive", "decode", "control", "encode", "send"):
            assert phases[name] > 0.0, name
        assert (phases["log"] > 0.0) is (log is not None)
        assert sum(phases.values()) == pytest.approx(summary["compute"]["mean_us"], rel=1e-9)


def test_the_zero_command_after_the_loop_is_not_in_the_cycle_phases(artifact) -> None:
    """run_loop sends the last zero command and status (send_zero, which may wait for a full
    queue) after the last cycle and before the summary: that is no cycle's compute, so the
    phases, means per cycle, stay as the cycles left them."""
    rig = Rig(artifact)
    try:
        rig.step(50)
        before = rig.service.summary()["compute_phases_us"]
        rig.service.send_zero()
        after = rig.service.summary()["compute_phases_us"]
        sent = list(iter(lambda: rig.peer_bus.recv(0), None))
    finally:
        rig.close()
    assert after == before
    assert sent[-2].arbitration_id == rig.service.packer.frame_id("EPS_MotorTorqueCmd")


def test_loop_overruns_saturate_where_a_narrow_dbc_signal_ends(artifact, tmp_path: Path
                                                                ) -> None:
    """A user DBC whose LoopOverruns has 8 bits but keeps the stated range 0..65535: the
    status frame saturates at 255 (the packer refuses 300 rather than clamp it), so 300
    missed deadlines do not stop the service with a CodecError in the middle of a run."""
    from eps_rt.codec import Parser, load_dbc
    from eps_rt.resources import dbc_path

    line = ' SG_ LoopOverruns : 24|16@1+ (1,0) [0|65535] "" SUPERVISOR,EPS_ECU'
    text = dbc_path().read_text()
    assert line in text
    path = tmp_path / "narrow_status.dbc"
    path.write_text(text.replace(line, line.replace("24|16@1+", "24|8@1+")))
    rig = Rig(artifact, cfg=config(**{"service.dbc": str(path)}))
    try:
        rig.ecu.send()
        rig.service.cycle(0, missed=300)
        parser = Parser(load_dbc(path), messages=["EPS_ControllerStatus"])
        frames = [parser.feed(msg, 0) for msg in iter(lambda: rig.peer_bus.recv(0), None)]
    finally:
        rig.close()
    status = [f.values for f in frames if f is not None]
    assert rig.service.overruns == 300
    assert [v["LoopOverruns"] for v in status] == [255]


def test_status_at_100_hz_when_cycles_skip_grid_indices(rig: Rig) -> None:
    """A loop that overruns every other deadline (or --sync behind an ECU at half the rate)
    runs only odd grid indices: the status frame is due once per 10-index slot, not only on
    multiples of 10, which such a loop never reaches."""
    for j in range(300):                                  # indices 1, 3, ..., 599
        k = 2 * j + 1
        rig.ecu.send()
        rig.service.cycle(k * NS, k, k * NS, 1 if j else 0)
        rig.ecu.receive()
        rig.ecu.advance()
    assert len(rig.ecu.status) == 60                      # one per 10 ms slot, 0..59
    assert rig.ecu.status[-1]["LoopOverruns"] == 295     # sent at index 591: 295 skipped


@pytest.mark.parametrize(("rate_hz", "status_cycles"), [
    (1250.0, [0, 13, 25, 38, 50]), (1100.0, [0, 11, 22, 33, 44]),
    (550.0, [0, 6, 11, 17, 22])])
def test_status_at_100_hz_at_a_loop_rate_that_is_no_multiple_of_it(tmp_path: Path,
                                                                    rate_hz: float,
                                                                    status_cycles) -> None:
    """One status frame per 10 ms slot at any loop rate: at 1250 Hz a slot is 12.5 cycles,
    so the frames go at cycles ceil(12.5 n) and a second of cycles holds exactly 100 of
    them. Before, the slot was rounded to whole cycles: 105 frames a second at 1250 Hz
    (12 cycles, 104.2 Hz), 92 at 550 Hz (6 cycles, 91.7 Hz)."""
    dt = 1.0 / rate_hz
    path = tmp_path / "pi_rate.json"
    write_artifact(path, name="pi_rate", dt_s=dt, A=[[1.0]], B=[[dt, -dt, 0.0]], C=[[20.0]],
                   D=[[2.0, -2.0, 0.0]], design={"method": "test PI"})
    cfg = config(**{"service.rate_hz": rate_hz})
    rig = Rig(load_artifact(path), cfg)
    period_ns = cfg.period_ns
    sent = []
    try:
        for k in range(round(rate_hz)):                    # one second of cycles
            rig.ecu.send()
            before = len(rig.ecu.status)
            rig.service.cycle(k * period_ns, k, k * period_ns)
            rig.ecu.receive()
            rig.ecu.advance()
            if len(rig.ecu.status) > before:
                sent.append(k)
    finally:
        rig.close()
    assert len(sent) == 100
    assert sent[:5] == status_cycles


def test_sensor_timeout_ramps_to_zero_with_control_inactive(rig: Rig) -> None:
    rig.step(1000)
    u0 = rig.ecu.command_nm
    assert u0 > 1.0
    rig.ecu.silent = True
    rig.ecu.commands.clear()
    rig.step(300)
    cmds = rig.ecu.commands
    stop = next(i for i, (_, active) in enumerate(cmds) if not active)
    assert stop == 10                                     # age 11 > timeout_ticks 10
    ramp = [u for u, _ in cmds[stop:]]
    assert all(b <= a for a, b in itertools.pairwise(ramp))
    reach = next(i for i, u in enumerate(ramp) if u == 0.0)
    assert reach <= 100                                    # 4 Nm / 0.1 s slope, u0 < 4 Nm
    assert all(u == 0.0 and a == 0 for u, a in cmds[stop + reach:])
    assert rig.service.core.state is State.SAFE_STOP
    assert rig.ecu.status[-1]["State"] == 3 and rig.ecu.status[-1]["FaultCode"] == 1


def test_corrupted_frames_are_counted_and_never_used(rig: Rig) -> None:
    rig.step(200)
    packer = Packer()
    for _ in range(3):                                   # 3 < 5 rejects: DEGRADED, not stopped
        bad = packer.pack("EPS_TorqueSensor", {"TorsionBarTorque": 15.0,
                                               "TorqueSensorStatus": 0})
        bad.data[0] ^= 0xFF                              # CRC broken
        rig.peer_bus.send(bad)
        record = rig.step(1)
        assert record.torque_nm != 15.0
    assert record.state is State.DEGRADED
    health = rig.service.parser.health["EPS_TorqueSensor"]
    assert health.crc_errors == 3
    assert rig.step(20).state is State.ACTIVE


def test_bus_off_error_frame_latches_fault(rig: Rig) -> None:
    rig.step(200)
    rig.peer_bus.send(can.Message(arbitration_id=CAN_ERR_BUSOFF, is_error_frame=True, dlc=8,
                                  data=bytes(8)))
    assert rig.step(1).state is State.FAULT
    rig.step(500)
    assert rig.service.core.state is State.FAULT and rig.ecu.command_nm == 0.0
    assert rig.ecu.status[-1] == {"State": 4, "FaultCode": 7, "LoopOverruns": 0}


def test_interface_gone_stops_without_raising(rig: Rig) -> None:
    rig.step(200)
    rig.bus.shutdown()                           # recv and send raise CanOperationError now
    for k in range(200, 205):
        rig.service.cycle(k * NS)
    assert rig.service.core.state is State.SAFE_STOP
    assert rig.service.core.monitor.first_fault == Fault.BUS_ERROR
    assert rig.service.tx_errors >= 5 and rig.service.rx_errors >= 3


class FullTxBus(VirtualBus):
    """A virtual bus whose transmit queue is full after ``fill`` sends (SocketCAN's error)."""

    fill = 300

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.fill -= 1
        if self.fill < 0:
            raise can.CanOperationError("Transmit buffer full")
        super().send(msg, timeout)


def test_full_transmit_buffer_stops(artifact) -> None:
    rig = Rig(artifact, service_bus=lambda ch: FullTxBus(channel=ch))
    try:
        rig.step(400)
        assert rig.service.core.state is State.SAFE_STOP
        assert rig.service.core.monitor.first_fault == Fault.TX_BUFFER_FULL
    finally:
        rig.close()


class EnobufsTxBus(VirtualBus):
    """A virtual bus that fails as python-can's SocketCAN send does when the kernel's queue
    is full: CanOperationError("Failed to transmit: No buffer space available", ENOBUFS),
    whose text says no 'buffer full'."""

    fill = 300

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.fill -= 1
        if self.fill < 0:
            raise can.CanOperationError("Failed to transmit: No buffer space available", 105)
        super().send(msg, timeout)


def test_a_full_socketcan_queue_is_a_full_tx_buffer_not_a_bus_error(artifact) -> None:
    """ENOBUFS is told by its error code (the only sign SocketCAN gives): TX_BUFFER_FULL,
    as the 'Transmit buffer full' of a send that timed out."""
    rig = Rig(artifact, service_bus=lambda ch: EnobufsTxBus(channel=ch))
    try:
        rig.step(400)
        assert rig.service.core.state is State.SAFE_STOP
        assert rig.service.core.monitor.first_fault == Fault.TX_BUFFER_FULL
    finally:
        rig.close()


def test_fault_code_stays_the_first_fault_when_later_ones_join(rig: Rig) -> None:
    """FaultCode is the first fault latched (eps_rt.safety), not the lowest bit of every
    fault since: bus-off (code 7) latches, then the sensors go silent (SENSOR_TIMEOUT, code 1,
    joins the faults): the status frame still says 7."""
    rig.step(200)
    rig.peer_bus.send(can.Message(arbitration_id=CAN_ERR_BUSOFF, is_error_frame=True, dlc=8,
                                  data=bytes(8)))
    rig.step(20)
    rig.ecu.silent = True
    rig.step(100)
    assert rig.service.core.monitor.faults & Fault.SENSOR_TIMEOUT
    assert rig.ecu.status[-1] == {"State": 4, "FaultCode": 7, "LoopOverruns": 0}


def test_a_failing_send_is_counted_in_the_send_phase(artifact) -> None:
    """Every send raises (the queue full from the start): the time python-can's send took
    to fail is the send phase's, not the loop's 'other'."""
    rig = Rig(artifact, service_bus=lambda ch: type("NoRoomBus", (FullTxBus,),
                                                    {"fill": 0})(channel=ch))
    try:
        rig.step(50)
    finally:
        rig.close()
    assert rig.service.tx_errors >= 50
    assert rig.service.summary()["compute_phases_us"]["send"] > 0.0


class CongestedTxBus(VirtualBus):
    """A transmit queue that stays full for non-blocking sends, as SocketCAN's does on a busy
    bus (10 frames of txqueuelen), while a blocking send finds room once the queue drains."""

    full = False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self.full and not timeout:
            raise can.CanOperationError("Transmit buffer full")
        super().send(msg, timeout)


def test_last_zero_command_is_sent_even_when_the_tx_queue_is_full(artifact) -> None:
    """send_zero runs after the loop, where waiting is allowed: with a congested queue it
    waits for room instead of losing the one frame that says ControlActive = 0."""
    rig = Rig(artifact, service_bus=lambda ch: CongestedTxBus(channel=ch))
    try:
        rig.step(300)
        assert rig.ecu.commands[-1][1] == 1 and rig.ecu.command_nm > 0.5
        rig.bus.full = True
        rig.service.send_zero()                  # e.g. after a second SIGINT: no ramp ran
        rig.ecu.receive()
        assert rig.ecu.commands[-1] == (0.0, 0)
        assert rig.ecu.status[-1]["State"] == 1
    finally:
        rig.close()


frames = st.one_of(
    st.builds(lambda u, s: ("EPS_TorqueSensor", {"TorsionBarTorque": u,
                                                 "TorqueSensorStatus": s}),
              st.floats(-20, 20), st.sampled_from([0, 0, 0, 1, 3])),
    st.builds(lambda w: ("EPS_RotorVelocity", {"RotorVelocity": w, "RotorVelocityStatus": 0}),
              st.floats(-300, 300)),
    st.builds(lambda r, v: ("EPS_TorqueReference", {"SteeringTorqueReference": r,
                                                    "ReferenceValid": v}),
              st.floats(-10, 10), st.sampled_from([0, 1, 1])),
    st.builds(lambda i, d: ("raw", (i, d)), st.integers(0, 0x7FF), st.binary(max_size=8)),
    st.just(("error", None)), st.just(("silence", None)))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                               HealthCheck.function_scoped_fixture])
@given(st.lists(st.lists(frames, max_size=4), min_size=20, max_size=250),
       st.sampled_from(["can", "sine:5"]))
def test_command_on_the_bus_never_exceeds_limits_whatever_arrives(artifact, stream,
                                                                  reference) -> None:
    """Random frame streams through the real codec: the commands sent stay within limits."""
    channel = f"prop-{next(_channel)}"
    bus = can.Bus(interface="virtual", channel=channel)
    peer = can.Bus(interface="virtual", channel=channel)
    packer = Packer()
    ecu = ScriptedEcu(peer)
    service = Service(config(**{"service.reference": reference}), bus, artifact)
    try:
        for k, cycle_frames in enumerate(stream):
            for kind, payload in cycle_frames:
                if kind == "raw":
                    peer.send(can.Message(arbitration_id=payload[0], data=payload[1],
                                          is_extended_id=False))
                elif kind == "error":
                    peer.send(can.Message(arbitration_id=0x4, is_error_frame=True))
                elif kind != "silence":
                    peer.send(packer.pack(kind, {n: round(v, 3) if isinstance(v, float) else v
                                                 for n, v in payload.items()}))
            service.cycle(k * NS)
            ecu.receive()
        previous = 0.0
        for u, _ in ecu.commands:
            assert abs(u) <= LIMIT
            assert abs(u - previous) <= RATE * DT + 1.5e-3     # + the DBC's 1 mNm resolution
            previous = u
        assert len(ecu.commands) == len(stream)
    finally:
        bus.shutdown()
        peer.shutdown()


def test_log_has_every_topic_and_replays_bit_exact(artifact, tmp_path: Path) -> None:
    cfg = config()
    path = tmp_path / "svc.mcap"
    log = open_log(cfg, artifact, str(path))
    rig = Rig(artifact, cfg, log=log)
    try:
        rig.step(600)
        rig.ecu.silent = True
        rig.step(150)
    finally:
        rig.close()
    assert log.close() == 0
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        counts = {c.topic: summary.statistics.channel_message_counts.get(i, 0)
                  for i, c in summary.channels.items()}
        meta = {m.name: m.metadata for m in reader.iter_metadata()}["eps_rt"]
        attachments = {a.name: a.data for a in reader.iter_attachments()}
        cycles = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/eps/cycle"])]
        events = [json.loads(m.data) for _, _, m in reader.iter_messages(topics=["/eps/event"])]
    assert counts["/eps/cycle"] == 750 and counts["/can/rx"] == 1200
    assert counts["/can/tx"] == 750 + 75
    assert [e["detail"] for e in events] == ["INIT -> ACTIVE",
                                             "ACTIVE -> DEGRADED (SENSOR_TIMEOUT)",
                                             "DEGRADED -> SAFE_STOP (SENSOR_TIMEOUT)"]
    assert [e["cycle"] for e in events] == [0, 600 + 3, 600 + 10]   # stale > 3, timeout > 10
    assert meta["controller.sha256"] == artifact.sha256
    assert json.loads(meta["config"])["limits"]["torque_limit_nm"] == LIMIT
    assert attachments["controller.json"] == artifact.raw
    core = build_core(cfg, artifact)                     # replay: same inputs, same commands
    for c in cycles:
        def val(x):
            return math.nan if x is None else x

        def age(a):
            return -1 if a is None else a

        out = core.step(c["cycle"], CoreInputs(
            val(c["torque_ref_nm"]), val(c["torque_nm"]), val(c["rotor_velocity_radps"]),
            age(c["torque_age_ticks"]), age(c["velocity_age_ticks"]),
            age(c["reference_age_ticks"]), c["reference_valid"], c["input_faults"],
            c["rx_rejected"]))
        assert out.motor_torque_cmd_nm.hex() == float(c["motor_torque_cmd_nm"]).hex()
        assert out.state.name == c["state"]


def test_sample_age_beyond_int32_cycles_is_logged_not_fatal(artifact, tmp_path: Path) -> None:
    """A sensor lost for 2**31 cycles (24.9 days at 1 kHz in SAFE_STOP, waiting for SIGTERM):
    its age no longer fits 32 bits; the cycle record must still be handed to the logger."""
    cfg = config()
    path = tmp_path / "age.mcap"
    log = open_log(cfg, artifact, str(path))
    rig = Rig(artifact, cfg, log=log)
    try:
        rig.step(50)                                     # last sensor sample at cycle 49
        rig.ecu.silent = True
        rig.step(20)
        k = 2**31 + 100
        record = rig.service.cycle(k * NS, k, k * NS, k - 70)
        assert record.state is State.SAFE_STOP and record.motor_torque_cmd_nm == 0.0
    finally:
        rig.close()
    assert log.close() == 0
    with open(path, "rb") as f:
        last = [json.loads(m.data) for _, _, m in
                make_reader(f).iter_messages(topics=["/eps/cycle"])][-1]
    assert last["cycle"] == k and last["torque_age_ticks"] == k - 49
    assert last["velocity_age_ticks"] == k - 49 and last["overruns"] == k - 70


def test_killed_log_writer_does_not_stop_the_loop(artifact, tmp_path: Path) -> None:
    cfg = config(**{"log.ring_cycles": 256, "log.ring_frames": 256})
    log = open_log(cfg, artifact, str(tmp_path / "k.mcap"))
    rig = Rig(artifact, cfg, log=log)
    try:
        rig.step(100)
        log.process.send_signal(signal.SIGKILL)
        log.process.wait(timeout=10)
        record = rig.step(2000)
        assert record.state is State.ACTIVE and rig.service.cycles == 2100
        assert log.drops > 1000 and rig.service._log_dead
        assert rig.service.summary()["log_drops"] == log.drops
    finally:
        rig.close()
        log.close()


def test_log_drops_are_events_when_they_start_once_a_second_and_when_they_end(
        artifact, tmp_path: Path) -> None:
    """A writer stopped for 3 s of loop time (SIGSTOP) with small rings: the loop drops and
    says so at the start, once a second while it goes on, and when it ends; not once per
    status period (300 events)."""
    cfg = config(**{"log.ring_cycles": 256, "log.ring_frames": 256})
    path = tmp_path / "drops.mcap"
    log = open_log(cfg, artifact, str(path))
    rig = Rig(artifact, cfg, log=log)
    try:
        rig.step(100)
        time.sleep(0.5)                                  # the writer has caught up
        log.process.send_signal(signal.SIGSTOP)
        rig.step(3000)
        log.process.send_signal(signal.SIGCONT)
        time.sleep(1.0)                                  # it drains the rings
        rig.step(100)
        drops = log.drops
    finally:
        log.process.send_signal(signal.SIGCONT)
        rig.close()
    assert log.close() == 0
    assert drops > 2000
    with open(path, "rb") as f:
        events = [json.loads(m.data) for _, _, m in
                  make_reader(f).iter_messages(topics=["/eps/event"])]
    details = [e["detail"] for e in events if e["kind"] == "log_drop"]
    assert details[0].startswith("log records dropped (ring full)")
    assert details[-1].startswith("log records no longer dropped")
    assert details[-1].endswith(f"{drops} in this episode, {drops} in all")
    middle = details[1:-1]
    assert len(middle) in (2, 3) and all(d.startswith("log records still dropped")
                                         for d in middle), details


def test_run_loop_ticks_on_sensor_frames_in_sync_mode_and_stops_with_the_ramp(artifact) -> None:
    """The real-time loop (rt settings off): --sync, then a stop request ends it at 0 Nm."""
    cfg = config(**{"service.sync": True, "service.sync_timeout_us": 5000.0,
                    "rt.sched_fifo": False, "rt.cpu": -2, "rt.mlockall": False,
                    "rt.timer_slack_ns": 0, "rt.gc_freeze": False})
    with thread_peer("sync", lambda bus: Service(cfg, bus, artifact), 0.002) as (service, ecu):
        summary = run_stopped_at(service, 0.6, service.stop)
    assert summary["state"] == "SAFE_STOP" and "SHUTDOWN" in summary["faults"]
    assert summary["cycles"] > 50 and summary["sync_fallbacks"] < summary["cycles"]
    assert ecu.commands[-1] == (0.0, 0)
    assert any(active for _, active in ecu.commands)


def _sync_config(**given):
    return config(**{"service.sync": True, "service.sync_timeout_us": 5000.0,
                     "rt.sched_fifo": False, "rt.cpu": -2, "rt.mlockall": False,
                     "rt.timer_slack_ns": 0, "rt.gc_freeze": False, **given})


def test_sync_mode_runs_no_cycle_before_its_slot_when_the_ecu_sends_faster(
        tmp_path: Path) -> None:
    """--sync at 500 Hz behind an ECU that sends sensor frames more often (misconfigured at a
    higher rate, or frames bunched by its transmit queue): one cycle per grid slot at most.
    Each frame used to run a cycle at once: the controller (dt = 2 ms) and the per-cycle
    rate limit ran 2-3 times per period, the grid index running ahead of the clock (172
    cycles, grid 342 ms, in 70 ms)."""
    write_artifact(tmp_path / "pi2.json", name="pi_2ms", dt_s=2e-3, A=[[1.0]],
                   B=[[2e-3, -2e-3, 0.0]], C=[[20.0]], D=[[2.0, -2.0, 0.0]],
                   design={"method": "test PI"})
    period_ns = 2 * NS
    cfg = _sync_config(**{"service.duration_s": 0.3, "service.rate_hz": 500.0})
    pi = load_artifact(tmp_path / "pi2.json")
    # a sensor frame every 0.2-0.7 ms
    with thread_peer("sync-fast", lambda bus: Service(cfg, bus, pi), 0.0002) as (service, ecu):
        summary = service.run()
        end_ns = time.monotonic_ns()
    last = service.last
    # a sync cycle k runs no earlier than half a period before its grid deadline. --sync
    # moves the grid: onto the first sensor frame, which comes at most the two periods of
    # the loop's set-up margin before service.start_ns (its first deadline), then by at most
    # SYNC_SLEW of a period per sensor-triggered cycle. Taken as start_ns + k * period, the
    # deadline failed the test in a CI run whose first frame came 4 ms early (cycle 170, run
    # 338.7 ms after start_ns)
    from eps_rt.loop import SYNC_SLEW

    moved_ns = 2 * period_ns + summary["cycles"] * max(1, int(period_ns * SYNC_SLEW))
    assert service.start_ns + last.cycle * period_ns - moved_ns <= end_ns + period_ns // 2
    assert summary["cycles"] <= last.cycle + 1
    assert ecu.commands[-1] == (0.0, 0)


def test_sync_mode_logs_how_far_the_grid_moved_onto_the_ecu(artifact, tmp_path: Path) -> None:
    """--sync moves the deadline grid onto the first sensor frame, so a cycle's t_s is not
    cycle * dt; the log used to say nothing of the move. The ``sync`` event at the first
    sensor-triggered cycle k says it: that cycle's wake is its new deadline, so the move is
    t_s - k * dt exactly (from the event's own fields), and the first frame comes at most the
    set-up's two periods early or half a period late. The summary's total differs from it
    by the slews only (at most SYNC_SLEW of a period per cycle)."""
    from eps_rt.loop import SYNC_SLEW

    path = tmp_path / "sync.mcap"
    cfg = _sync_config(**{"service.duration_s": 0.3})
    log = open_log(cfg, artifact, str(path))
    with thread_peer("sync-move", lambda bus: Service(cfg, bus, artifact, log=log),
                     0.001) as (service, _):
        summary = service.run()
    assert log.close() == 0
    with open(path, "rb") as f:
        events = [json.loads(m.data) for _, _, m in
                  make_reader(f).iter_messages(topics=["/eps/event"])]
    sync = [e for e in events if e["kind"] == "sync"]
    assert len(sync) == 1, sync
    detail = sync[0]["detail"]
    assert detail.startswith("grid locked to EPS_TorqueSensor, moved ")
    moved_us = float(detail.split("moved ")[1].split(" us")[0])
    assert moved_us == pytest.approx(sync[0]["t"] * 1e6 - sync[0]["cycle"] * 1e3, abs=0.2)
    assert -2000.0 - 0.1 <= moved_us <= 500.0 + 0.1
    slews_us = summary["cycles"] * max(1, int(NS * SYNC_SLEW)) * 1e-3
    assert abs(summary["sync_grid_moved_us"] - moved_us) <= slews_us + 0.1


def test_sync_mode_with_a_failing_receive_falls_back_to_the_clock(artifact) -> None:
    """recv raising (interface gone) in --sync: the fallback waits for the clock deadline;
    it used to run the cycle at once, so the loop spun through its cycles (and the stop
    ramp) as fast as the CPU went, every cycle ahead of its deadline."""
    bus = can.Bus(interface="virtual", channel=f"sync-dead-{next(_channel)}")
    service = Service(_sync_config(**{"service.duration_s": 0.05}), bus, artifact)
    bus.shutdown()                                # recv and send raise CanOperationError
    summary = service.run()
    end_ns = time.monotonic_ns()
    last = service.last
    assert summary["state"] == "SAFE_STOP" and summary["first_fault"] == "BUS_ERROR"
    assert service.start_ns + last.cycle * NS <= end_ns      # no cycle before its deadline
    assert summary["sync_fallbacks"] == summary["cycles"] > 0   # every cycle on the clock


def _ramp_run(artifact, duration_s: float, stop_at_s: float, calls: int) -> list:
    """Run the loop against a thread peer; ``calls`` stop requests at ``stop_at_s``; the
    commands the peer received. A 3 Nm step (at 0.1 s) the scripted ECU (gain 0.5) cannot
    follow: the command rises at the 5 Nm/s rate limit, then ramps down at 2 Nm/s. The peer
    is a thread: no spin (it would hold the GIL), wide sample ages for its jitter."""
    cfg = config(**{"service.duration_s": duration_s, "service.reference": "step:3",
                    "limits.rate_limit_nm_per_s": 5.0, "safety.ramp_time_s": 2.0,
                    "safety.stale_ticks": 50, "safety.timeout_ticks": 200,
                    "rt.spin_us": 0, "rt.sched_fifo": False, "rt.cpu": -2,
                    "rt.mlockall": False, "rt.timer_slack_ns": 0, "rt.gc_freeze": False})
    with thread_peer("stop", lambda bus: Service(cfg, bus, artifact), 0.001) as (service, ecu):

        def stop() -> None:
            for _ in range(calls):
                service.stop()

        summary = run_stopped_at(service, stop_at_s, stop)
    assert summary["state"] == "SAFE_STOP" and "SHUTDOWN" in summary["faults"]
    assert ecu.commands[-1] == (0.0, 0)
    return [u for u, _ in ecu.commands]


def test_one_stop_request_during_the_duration_stop_ramp_keeps_the_ramp(artifact) -> None:
    """SIGINT (Service.stop) once, while the --duration stop is still ramping: the first
    request of the user, so it must not count as the second one that aborts the ramp (it
    did: the command jumped from about 1 Nm to 0 in one cycle, 200 times the rate limit)."""
    commands = _ramp_run(artifact, duration_s=0.5, stop_at_s=0.7, calls=1)
    assert max(commands) > 0.4                           # the ramp lasts > 0.2 s
    steps = [abs(b - a) for a, b in itertools.pairwise([0.0, *commands])]
    assert max(steps) <= 5.0 * DT + 1.5e-3               # + the DBC's 1 mNm resolution


def test_a_duplicated_signal_does_not_abort_the_stop_ramp(artifact) -> None:
    """One Ctrl-C often arrives twice: from the terminal to the whole process group and
    forwarded by a wrapper (a supervisor script, a runner). A second request within
    safety.ramp_time_s of the first keeps the ramp; it aborted it (a step to 0 Nm)."""
    commands = _ramp_run(artifact, duration_s=0.0, stop_at_s=0.5, calls=2)
    assert max(commands) > 0.4
    steps = [abs(b - a) for a, b in itertools.pairwise([0.0, *commands])]
    assert max(steps) <= 5.0 * DT + 1.5e-3


@pytest.mark.parametrize(("reference", "stopped"), [("step", False), ("can", True)])
def test_broken_reference_frames_matter_only_with_the_can_reference(artifact, reference,
                                                                    stopped) -> None:
    """Another node's EPS_TorqueReference frames with broken CRCs: E2E rejects that stop the
    service when it takes its reference from CAN, and frames it does not listen to when it
    runs a built-in profile (they counted toward the E2E stop before)."""
    rig = Rig(artifact, config(**{"service.reference": reference}))
    try:
        packer = Packer()
        for _ in range(20):
            good = packer.pack("EPS_TorqueReference", {"SteeringTorqueReference": 0.5,
                                                       "ReferenceValid": 1})
            rig.peer_bus.send(good)
            rig.step(1)
        for _ in range(10):
            bad = packer.pack("EPS_TorqueReference", {"SteeringTorqueReference": 0.5,
                                                      "ReferenceValid": 1})
            bad.data[0] ^= 0xFF                          # CRC broken
            rig.peer_bus.send(bad)
            record = rig.step(1)
        states = {rig.step(1).state for _ in range(5)}
        assert (State.SAFE_STOP in states or record.state is State.SAFE_STOP) is stopped
        if not stopped:
            assert states == {State.ACTIVE}
            assert rig.service.parser.bus_health.ignored >= 30
    finally:
        rig.close()


def test_frames_queued_before_the_loop_are_dropped_not_taken_as_fresh(artifact) -> None:
    """An ECU that sent while the service started up (here 300 torque frames, then fell
    silent): the loop drops the queue unparsed, so no sample from before the run counts as
    fresh (the service never goes ACTIVE on them) and the first cycle does not drain it."""
    channel = f"backlog-{next(_channel)}"
    bus = can.Bus(interface="virtual", channel=channel)
    peer = can.Bus(interface="virtual", channel=channel)
    ecu = ScriptedEcu(peer)
    service = Service(_sync_config(**{"service.sync": False, "service.duration_s": 0.05}),
                      bus, artifact)
    try:
        for _ in range(150):
            ecu.send()                       # torque and rotor velocity: 2 frames each
        summary = service.run()
    finally:
        bus.shutdown()
        peer.shutdown()
    assert summary["rx_backlog_discarded"] == 300
    assert summary["rx"]["EPS_TorqueSensor"]["frames"] == 0
    assert summary["state_cycles"]["ACTIVE"] == 0


def test_with_the_can_reference_the_service_waits_for_a_reference_frame(artifact) -> None:
    """--reference can: sensors alone never arm the loop (no reference yet is no reference
    of age 0); the first EPS_TorqueReference frames do."""
    rig = Rig(artifact, config(**{"service.reference": "can"}))
    try:
        for _ in range(100):
            record = rig.step(1)
            assert record.state is State.INIT and not record.control_active
        assert all(c == (0.0, 0) for c in rig.ecu.commands)
        packer = Packer()
        for _ in range(5):
            rig.peer_bus.send(packer.pack("EPS_TorqueReference", {
                "SteeringTorqueReference": 0.5, "ReferenceValid": 1}))
            record = rig.step(1)
        assert record.state is State.ACTIVE and record.torque_ref_nm == 0.5
    finally:
        rig.close()


def test_a_built_in_profile_starts_at_the_first_active_cycle(artifact) -> None:
    """--reference step: the profile's time starts when the loop first becomes ACTIVE (here
    after 50 cycles without sensor frames), so the 1 Nm step comes 0.1 s after that, not
    0.1 s after the service started."""
    rig = Rig(artifact)
    try:
        rig.ecu.silent = True
        records = [rig.step(1) for _ in range(50)]
        rig.ecu.silent = False
        records += [rig.step(1) for _ in range(300)]
        active_k = next(r.cycle for r in records if r.state is State.ACTIVE)
        assert active_k >= 50
        refs = {r.cycle: r.torque_ref_nm for r in records}
        assert all(refs[k] == 0.0 for k in range(active_k, active_k + 100))
        assert all(refs[k] == 1.0 for k in range(active_k + 100, 350))
    finally:
        rig.close()


def test_a_built_in_profile_runs_on_through_degraded_and_back(artifact) -> None:
    """The profile's time runs from the first ACTIVE cycle only: a spell in DEGRADED (three
    corrupted sensor frames) and the return to ACTIVE do not restart it, so the 1 Nm step
    still comes 100 cycles after the first activation."""
    rig = Rig(artifact)
    try:
        records = [rig.step(1) for _ in range(30)]
        active_k = next(r.cycle for r in records if r.state is State.ACTIVE)
        bad = Packer().pack("EPS_TorqueSensor", {"TorsionBarTorque": 0.0,
                                                 "TorqueSensorStatus": 0})
        bad.data[0] ^= 0xFF                                  # CRC broken
        for _ in range(3):
            rig.peer_bus.send(bad)
            records.append(rig.step(1))
        assert records[-1].state is State.DEGRADED
        records += [rig.step(1) for _ in range(150)]
        back = next(r.cycle for r in records[33:] if r.state is State.ACTIVE)
        assert back < active_k + 100                         # ACTIVE again before the step
        refs = {r.cycle: r.torque_ref_nm for r in records}
        assert all(refs[k] == 0.0 for k in range(active_k, active_k + 100))
        assert all(refs[k] == 1.0 for k in range(active_k + 100, 183))
    finally:
        rig.close()


@pytest.mark.parametrize("spec", ["sine:2:0.5", "chirp:1:9:0.2:0.8", "CSV"])
def test_every_built_in_profile_is_the_commanded_reference_from_activation(
        artifact, tmp_path: Path, spec: str) -> None:
    """sine:F:A, chirp:F0:F1:T:A and a CSV file through the service: each cycle's reference
    is the profile's value at its time since the first ACTIVE cycle (only the step was run
    through the service before): A sin(2 pi F t); A sin(2 pi (F0 t + (F1 - F0) t^2 / 2T))
    for t < T, then 0; the CSV's straight lines, its last value held."""
    if spec == "CSV":
        path = tmp_path / "ref.csv"
        path.write_text("t_s,torque_nm\n0,0\n0.1,1.0\n0.2,-0.5\n")
        spec = str(path)

        def expected(t: float) -> float:
            return 10.0 * t if t <= 0.1 else 1.0 - 15.0 * (t - 0.1) if t <= 0.2 else -0.5
    elif spec.startswith("sine"):
        def expected(t: float) -> float:
            return 0.5 * math.sin(2 * math.pi * 2.0 * t)
    else:
        def expected(t: float) -> float:
            phase = 2 * math.pi * (1.0 * t + 0.5 * (9.0 - 1.0) / 0.2 * t * t)
            return 0.8 * math.sin(phase) if t < 0.2 else 0.0
    rig = Rig(artifact, config(**{"service.reference": spec}))
    try:
        rig.ecu.silent = True
        records = [rig.step(1) for _ in range(20)]
        rig.ecu.silent = False
        records += [rig.step(1) for _ in range(330)]
    finally:
        rig.close()
    active_k = next(r.cycle for r in records if r.state is State.ACTIVE)
    assert active_k >= 20
    for r in records:
        t = max(0, r.cycle - active_k) * DT
        assert r.torque_ref_nm == pytest.approx(expected(t), abs=1e-9), (spec, r.cycle)


def test_missed_deadlines_are_loop_overruns_that_stop_when_configured(artifact) -> None:
    """A cycle that wakes after skipping deadlines reports them as LOOP_OVERRUN to the
    safety layer: with safety.max_consecutive_overruns = 3 one cycle 5 deadlines late stops;
    they count into LoopOverruns either way."""
    rig = Rig(artifact, config(**{"safety.max_consecutive_overruns": 3}))
    try:
        assert rig.step(50).state is State.ACTIVE
        k = 56                                          # grid indices 50..55 skipped
        rig.ecu.send()
        record = rig.service.cycle(k * NS, k, k * NS, missed=6)
        rig.ecu.receive()
        assert record.state is State.SAFE_STOP
        assert rig.service.core.monitor.first_fault == Fault.LOOP_OVERRUN
        assert rig.service.overruns == 6
    finally:
        rig.close()


def test_a_sensor_frame_with_a_status_other_than_ok_is_not_used(rig: Rig) -> None:
    """TorqueSensorStatus 2 (DEGRADED) on a frame whose counter and CRC are right: its
    15 Nm is no sample (the cycle keeps the last OK one) and the fault is SENSOR_STATUS; a
    RotorVelocityStatus 3 likewise. Both were taken as valid samples by a drain that did not
    read the status."""
    rig.step(200)
    ecu = rig.ecu
    before = rig.step(1).torque_nm
    rig.peer_bus.send(ecu.packer.pack("EPS_TorqueSensor", {"TorsionBarTorque": 15.0,
                                                           "TorqueSensorStatus": 2}))
    rig.peer_bus.send(ecu.packer.pack("EPS_RotorVelocity", {"RotorVelocity": 250.0,
                                                            "RotorVelocityStatus": 3}))
    record = rig.service.cycle(rig.k * NS)
    assert record.torque_nm == before and record.rotor_velocity_radps != 250.0
    assert rig.service._torque_k == rig.k - 1 and rig.service._velocity_k == rig.k - 1
    assert Fault.SENSOR_STATUS in Fault(rig.service.core.monitor.faults)


def test_a_can_reference_marked_invalid_never_arms_the_loop(artifact) -> None:
    """--reference can with EPS_TorqueReference frames of ReferenceValid 0 (the reference
    node says its value is not to be used): 100 cycles with fresh sensors stay INIT at 0 Nm;
    the same frames with ReferenceValid 1 arm it."""
    rig = Rig(artifact, config(**{"service.reference": "can"}))
    try:
        packer = Packer()
        for _ in range(100):
            rig.peer_bus.send(packer.pack("EPS_TorqueReference", {
                "SteeringTorqueReference": 0.5, "ReferenceValid": 0}))
            record = rig.step(1)
            assert record.state is State.INIT and not record.control_active
        for _ in range(5):
            rig.peer_bus.send(packer.pack("EPS_TorqueReference", {
                "SteeringTorqueReference": 0.5, "ReferenceValid": 1}))
            record = rig.step(1)
        assert record.state is State.ACTIVE
    finally:
        rig.close()


def test_frames_the_sync_wait_kept_are_drained_in_arrival_order(rig: Rig) -> None:
    """Two sensor frames the --sync wait received (eps_rt.loop puts them in _pending_rx):
    the drain takes them oldest first, so the sample kept is the newest (0.2 Nm) and the
    counters run forwards (taken newest first, the older frame was a counter going back)."""
    rig.step(200)
    ecu = rig.ecu
    pack = ecu.packer.pack
    rig.service._pending_rx = [
        pack("EPS_TorqueSensor", {"TorsionBarTorque": 0.1, "TorqueSensorStatus": 0}),
        pack("EPS_TorqueSensor", {"TorsionBarTorque": 0.2, "TorqueSensorStatus": 0})]
    record = rig.service.cycle(rig.k * NS)
    assert record.torque_nm == pytest.approx(0.2)
    assert rig.service.parser.health["EPS_TorqueSensor"].rejected == 0


def test_discarding_the_backlog_drops_the_kept_frames_too(rig: Rig) -> None:
    """discard_backlog before the loop: the frames queued on the bus (2 per ECU send) and
    any kept in _pending_rx are gone, so the first cycle sees none of them."""
    for _ in range(3):
        rig.ecu.send()
    rig.service._pending_rx = [rig.ecu.packer.pack(
        "EPS_TorqueSensor", {"TorsionBarTorque": 0.1, "TorqueSensorStatus": 0})]
    assert rig.service.discard_backlog() == 6
    assert rig.service._pending_rx == []
    assert rig.service.discard_backlog(max_frames=5) == 0
    for _ in range(4):
        rig.ecu.send()
    assert rig.service.discard_backlog(max_frames=5) == 5          # at most max_frames
    assert rig.service.backlog_discarded == 5


def test_error_frames_are_counted_and_only_bus_off_is_a_fault(rig: Rig) -> None:
    """Two error frames that are not bus-off (a controller-problem class) and one bus-off:
    the summary counts 3 error frames, and only the third latches BUS_OFF."""
    rig.step(200)
    for _ in range(2):
        rig.peer_bus.send(can.Message(arbitration_id=0x004, is_error_frame=True, dlc=8,
                                      data=bytes(8)))
    assert rig.step(1).state is State.ACTIVE
    assert rig.service.summary()["error_frames"] == 2
    rig.peer_bus.send(can.Message(arbitration_id=CAN_ERR_BUSOFF, is_error_frame=True, dlc=8,
                                  data=bytes(8)))
    assert rig.step(1).state is State.FAULT
    summary = rig.service.summary()
    assert summary["error_frames"] == 3 and summary["first_fault"] == "BUS_OFF"


def test_phase_means_are_the_totals_per_cycle_in_microseconds(rig: Rig) -> None:
    """phase_means_us by hand: 400 cycles with 400 000 ns of receive and 1.2 ms of decode in
    all are 1 us and 3 us a cycle; 'other' is the compute's mean less those (never below 0:
    phases that add up to more than the compute leave 0, not a negative rest)."""
    from eps_rt.servicestats import DECODE, PHASES, RECEIVE

    rig.step(400)
    service = rig.service
    assert service.compute.n == 400
    service.phase_ns = [0] * len(PHASES)
    service.phase_ns[RECEIVE], service.phase_ns[DECODE] = 400_000, 1_200_000
    means = service.phase_means_us()
    assert means["receive"] == pytest.approx(1.0) and means["decode"] == pytest.approx(3.0)
    assert means["control"] == 0.0
    assert means["other"] == pytest.approx(service.compute.sum_us / 400 - 4.0)
    service.phase_ns[RECEIVE] = int(400 * (service.compute.sum_us / 400 + 50.0) * 1000)
    assert service.phase_means_us()["other"] == 0.0


def test_progress_lines_come_every_progress_s_at_the_loop_rate(artifact, tmp_path) -> None:
    """progress_s = 0.1 at 500 Hz: a line at cycles 50, 100 and 150 of 200 (every 0.1 s of
    grid, counted in this loop's cycles, not 1 kHz ones), each naming its state."""
    import io

    from eps_rt.serviceevents import Reporter

    write_artifact(tmp_path / "pi2.json", name="pi_2ms", dt_s=2e-3, A=[[1.0]],
                   B=[[2e-3, -2e-3, 0.0]], C=[[20.0]], D=[[2.0, -2.0, 0.0]],
                   design={"method": "test PI"})
    stream = io.StringIO()
    reporter = Reporter(stream=stream)
    channel = f"progress-{next(_channel)}"
    bus = can.Bus(interface="virtual", channel=channel)
    try:
        service = Service(config(**{"service.rate_hz": 500.0}), bus,
                          load_artifact(tmp_path / "pi2.json"), reporter=reporter,
                          progress_s=0.1)
        for k in range(200):
            service.cycle(k * 2 * NS)
    finally:
        bus.shutdown()
        reporter.close()
    lines = [line for line in stream.getvalue().splitlines() if line.startswith("eps-rt: t ")]
    assert len(lines) == 3, lines
    assert all(", INIT, 0 overruns" in line for line in lines)
