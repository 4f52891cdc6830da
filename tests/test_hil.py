"""``eps-rt hil``: evaluation from the log it writes, and its command line."""

from __future__ import annotations

import contextlib
import math
import subprocess
import sys
from collections.abc import Collection
from pathlib import Path

import pytest

from eps_rt.codec import Packer
from eps_rt.hileval import evaluate_log, series_from_log
from eps_rt.manoeuvres import get_manoeuvre
from eps_rt.mcaplog import LogWriter, build_metadata, frame_record

TAU_S = 0.02
T0_NS = 5_000_000_000


def _write_hil_log(path: Path, manoeuvre: str, torque, *, state=lambda t: 1,
                   angle=lambda t: 0.0, first_late_ns: int = 0,
                   stall_s: tuple[float, float] | None = None,
                   status_until_s: float = math.inf, period_ms: int = 1,
                   status_ms: Collection[int] | None = None,
                   interrupted_s: float | None = None, killed_s: float | None = None,
                   settle_s: float = 0.0, fd_torque_at_ms: Collection[int] = ()) -> None:
    """A log as ``eps-rt hil`` writes it: the reference sent every ms, the ECU's torque
    frames (``torque(t)``) 0.3 ms after each reference, service status every 10 ms; the
    runner's first wake-up ``first_late_ns`` after its deadline (the manoeuvre_start event);
    ``stall_s = (start, end)``: the runner stalled then, so it logged the frames that arrived
    meanwhile when it drained them at ``end`` (and sent no reference); the service's status
    frames stop at ``status_until_s`` (the service went away, the ECU runs on); ``period_ms``:
    the reference (and the ECU's answer) every ``period_ms`` instead of every ms;
    ``status_ms``: the service's status frames with the reference frames of these instants
    [ms] instead of every 10 ms; ``interrupted_s``: Ctrl-C then, as the runner handles it
    (an ``interrupted`` event, then ReferenceValid = 0 for 100 ms while the ECU's frames go
    on, then nothing); ``killed_s``: the runner is killed then (the log just stops);
    ``settle_s``: a settle time before t = 0 (a ``settle_start`` event, the reference r(0)
    valid every ms and the ECU's ``torque(t)`` for negative t); ``fd_torque_at_ms``: at these
    instants [ms] an extra EPS_TorqueSensor of 5 Nm, well formed, but as a CAN FD frame."""
    m = get_manoeuvre(manoeuvre)
    packer = Packer()
    with LogWriter(path) as log:
        log.add_metadata("eps_rt", build_metadata({}, controller_name="",
                                                  controller_sha256=""))
        n_settle = round(settle_s * 1000)
        if n_settle:
            log.write("/eps/event", T0_NS - n_settle * 1_000_000,
                      {"t": -settle_s, "kind": "settle_start", "detail": manoeuvre})
        for k in range(-n_settle, 0):
            t, t_ns = k * 0.001, T0_NS + k * 1_000_000
            ref = packer.pack("EPS_TorqueReference", {
                "SteeringTorqueReference": float(m.reference_nm(0.0)), "ReferenceValid": 1})
            log.write("/can/tx", t_ns, frame_record(t, ref.arbitration_id, bytes(ref.data)))
            for frame in (packer.pack("EPS_TorqueSensor", {
                    "TorsionBarTorque": round(torque(t), 3), "TorqueSensorStatus": 0}),
                    packer.pack("EPS_ControllerStatus", {
                        "State": 1, "FaultCode": 0, "LoopOverruns": 0})):
                log.write("/can/rx", t_ns + 300_000,
                          frame_record(t, frame.arbitration_id, bytes(frame.data)))
        log.write("/eps/event", T0_NS, {"t": 0.0, "kind": "manoeuvre_start",
                                        "detail": manoeuvre})
        n = round(m.duration_s * 1000 / period_ms) + 1
        status_every = max(1, 10 // period_ms)
        withdrawn_until_s = math.inf
        for k in range(n + (100 if interrupted_s is not None else 0)):
            t = k * period_ms * 0.001
            t_ns = T0_NS + k * period_ms * 1_000_000
            killed = killed_s is not None and t >= killed_s - 1e-9
            if killed or t >= withdrawn_until_s - 1e-9:
                break
            valid = 1
            if interrupted_s is not None and t >= interrupted_s - 1e-9:     # withdraw
                if withdrawn_until_s == math.inf:
                    withdrawn_until_s = t + 0.1
                    log.write("/eps/event", t_ns, {"t": t, "kind": "interrupted",
                                                   "detail": f"SIGINT during {manoeuvre}"})
                valid = 0
            ref_ns = t_ns + (first_late_ns if k == 0 else 0)
            stalled = stall_s is not None and stall_s[0] <= t < stall_s[1]
            rx_ns = round(T0_NS + stall_s[1] * 1e9) + k if stalled else t_ns + 300_000
            ref = packer.pack("EPS_TorqueReference", {
                "SteeringTorqueReference": float(m.reference_nm(t)) if valid else 0.0,
                "ReferenceValid": valid})
            if not stalled:
                log.write("/can/tx", ref_ns,
                          frame_record(t, ref.arbitration_id, bytes(ref.data)))
            frames = [packer.pack("EPS_TorqueSensor", {
                "TorsionBarTorque": round(torque(t), 3), "TorqueSensorStatus": 0})]
            status = (k % status_every == 0 if status_ms is None
                      else k * period_ms in status_ms)
            if status and t < status_until_s:
                frames.append(packer.pack("EPS_ControllerStatus", {
                    "State": state(t), "FaultCode": 0, "LoopOverruns": 0}))
            if k % status_every == 0:
                frames.append(packer.pack("EPS_SteeringAngle", {
                    "SteeringWheelAngle": angle(t), "SteeringWheelVelocity": 0.0}))
            for frame in frames:
                log.write("/can/rx", rx_ns,
                          frame_record(t, frame.arbitration_id, bytes(frame.data)))
            if k * period_ms in fd_torque_at_ms:
                odd = packer.pack("EPS_TorqueSensor", {"TorsionBarTorque": 5.0,
                                                       "TorqueSensorStatus": 0})
                log.write("/can/rx", rx_ns + 1,
                          frame_record(t, odd.arbitration_id, bytes(odd.data), fd=True))


def _first_order(t: float) -> float:
    return 0.0 if t < 0.1 else 1.0 - math.exp(-(t - 0.1) / TAU_S)


def test_step_figures_from_the_log_match_the_response(tmp_path: Path) -> None:
    path = tmp_path / "hil.mcap"
    _write_hil_log(path, "step_1nm", _first_order)
    figures, series = evaluate_log(path)
    values = {f.name: f.value for f in figures}
    assert series.manoeuvre == "step_1nm" and not series.notes
    # a first-order lag: no overshoot, 90 % after tau ln 10, within 5 % after tau ln 20;
    # each torque frame arrives 0.3 ms after the reference of its instant, and the DBC
    # quantises to 1 mNm
    assert values["overshoot_nm"] == pytest.approx(0.0, abs=0.001)
    assert values["rise_time_s"] == pytest.approx(TAU_S * math.log(10) + 0.0003, abs=0.0012)
    assert values["settling_time_s"] == pytest.approx(TAU_S * math.log(20) + 0.0003,
                                                      abs=0.0012)
    assert all(f.passed for f in figures)
    assert series.t_s[0] == pytest.approx(0.0003)
    assert len(series.t_s) == 600       # the frame at 0.6003 s is after the manoeuvre


def test_a_late_first_wake_up_keeps_the_manoeuvre_time_base(tmp_path: Path) -> None:
    """The runner woke 2.5 ms late for its first frame (a stalled host): time still counts
    from that frame's deadline, so the step stays at 0.1 s and the figures are those of the
    on-time run (counted from the first frame, the step would appear 2.5 ms early and the
    reference would seem not to step at all)."""
    on_time, late = tmp_path / "on_time.mcap", tmp_path / "late.mcap"
    _write_hil_log(on_time, "step_1nm", _first_order)
    _write_hil_log(late, "step_1nm", _first_order, first_late_ns=2_500_000)
    expected = {f.name: f.value for f in evaluate_log(on_time)[0]}
    figures, series = evaluate_log(late)
    assert {f.name: f.value for f in figures} == expected
    assert series.t_s[0] == pytest.approx(0.0003)


def test_a_stalled_runner_makes_the_run_invalid_instead_of_misreading_it(
        tmp_path: Path) -> None:
    """Frames are logged when the runner drains them: after a 40 ms stall the frames of the
    stall carry its end time. That run is invalid (the note says where and how long), and a
    stall from before the step to past the manoeuvre's end, which leaves no frame after the
    step inside the manoeuvre, is an invalid run too, not an evaluation error."""
    short, long_ = tmp_path / "short.mcap", tmp_path / "long.mcap"
    _write_hil_log(short, "step_1nm", _first_order, stall_s=(0.2, 0.24))
    figures, series = evaluate_log(short)
    assert len(series.notes) == 1
    assert "for 41 ms from t = 0.199 s (limit 10 ms)" in series.notes[0]   # last frame 0.1993 s
    assert {f.name for f in figures} == {"overshoot_nm", "rise_time_s", "settling_time_s"}
    duration_s = get_manoeuvre("step_1nm").duration_s
    _write_hil_log(long_, "step_1nm", _first_order, stall_s=(0.05, duration_s + 0.1))
    figures, series = evaluate_log(long_)
    assert figures == []
    assert len(series.notes) == 1 and "from t = 0.049 s" in series.notes[0]
    on_time = tmp_path / "on_time.mcap"
    _write_hil_log(on_time, "step_1nm", _first_order)
    assert not series_from_log(on_time).notes      # 1 ms frames: no silence to report


def test_sine_deviation_from_the_log(tmp_path: Path) -> None:
    path = tmp_path / "hil.mcap"
    m = get_manoeuvre("sine_3hz")
    # a response lagging the reference by 10 ms: |r(t) - r(t - d)| <= 2 sin(pi f d)
    _write_hil_log(path, "sine_3hz", lambda t: float(m.reference_nm(max(t - 0.01, 0.0))))
    figures, _ = evaluate_log(path)
    (deviation,) = figures
    bound = 2 * math.sin(math.pi * 3.0 * 0.01)
    assert deviation.value == pytest.approx(bound, abs=0.003)
    assert deviation.passed is True     # 10 ms of lag alone costs 0.19 of the 0.2 Nm


def test_a_service_that_stops_makes_the_run_invalid(tmp_path: Path) -> None:
    path = tmp_path / "hil.mcap"
    _write_hil_log(path, "step_1nm", _first_order, state=lambda t: 1 if t < 0.3 else 3)
    series = series_from_log(path)
    assert len(series.notes) == 1
    assert "service not running at t = 0.300 s (State SAFE_STOP)" in series.notes[0]


def test_a_steering_step_the_bench_did_not_perform_is_reported(tmp_path: Path) -> None:
    path = tmp_path / "hil.mcap"
    _write_hil_log(path, "steer_step_20deg", lambda t: 0.0)
    series = series_from_log(path)
    assert any("did the bench perform it" in note for note in series.notes)
    done = tmp_path / "done.mcap"
    _write_hil_log(done, "steer_step_20deg", lambda t: 0.0,
                   angle=lambda t: math.radians(20.0) if t >= 0.11 else 0.0)
    assert not series_from_log(done).notes


def test_a_log_without_a_manoeuvre_is_refused(tmp_path: Path) -> None:
    from eps_rt.errors import LogError

    path = tmp_path / "other.mcap"
    with LogWriter(path) as log:
        log.add_metadata("eps_rt", build_metadata({}, controller_name="",
                                                  controller_sha256=""))
        log.write("/eps/event", T0_NS, {"t": 0.0, "kind": "start", "detail": "x"})
    with pytest.raises(LogError, match="not an eps-rt hil log"):
        series_from_log(path)


def test_cli_with_nothing_on_the_bus_says_what_to_start(tmp_path: Path) -> None:
    out = subprocess.run([sys.executable, "-m", "eps_rt.cli", "hil", "step_1nm", "-i",
                          "virtual", "-c", "hil-empty", "--probe", "0.2", "--log",
                          str(tmp_path / "h.mcap")],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 1
    assert "Traceback" not in out.stderr
    last = out.stderr.strip().splitlines()[-1]
    assert last.startswith("error: no EPS_TorqueSensor on the bus")
    assert "eps-sim run" in last
    # no run was made, so no log either: each attempt left an empty hil-*.mcap (0 messages)
    # beside the bench script, which 'eps-rt report' then refused
    assert not (tmp_path / "h.mcap").exists()


@pytest.mark.parametrize(("args", "words"), [
    (["steer_step_20deg", "--settle", "0.5"], ["--settle with steer_step_20deg",
                                               "on_reference"]),
    (["step_1nm", "--settle", "-1"], ["--settle -1", "0..60 s"]),
    (["no_such_manoeuvre"], ["invalid choice"]),
    (["step_1nm", "--reference-rate", "50"], ["reference period", "100 Hz"]),
])
def test_cli_bad_input(tmp_path: Path, args: list[str], words: list[str]) -> None:
    out = subprocess.run([sys.executable, "-m", "eps_rt.cli", "hil", *args, "-i", "virtual",
                          "-c", "hil-bad", "--probe", "0.1", "--log", str(tmp_path / "h.mcap")],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode in (1, 2)
    assert "Traceback" not in out.stderr
    for word in words:
        assert word in out.stderr


def test_a_service_that_goes_silent_mid_run_makes_the_run_invalid(tmp_path: Path) -> None:
    """The service process dies at 0.3 s: its status frames stop while the ECU's torque
    frames go on (the ECU holds 0 Nm after its command timeout). The figures of such a run
    measure no controller: invalid, not a miss."""
    path = tmp_path / "hil.mcap"
    _write_hil_log(path, "step_1nm", _first_order, status_until_s=0.3)
    series = series_from_log(path)
    assert len(series.notes) == 1
    assert "no EPS_ControllerStatus frame for 310 ms from t = 0.290 s" in series.notes[0]
    short = tmp_path / "short.mcap"      # the last status 10 ms before the end: fine
    _write_hil_log(short, "step_1nm", _first_order, status_until_s=0.595)
    assert not series_from_log(short).notes


def test_a_logged_payload_that_is_not_hex_is_one_line_naming_the_record(tmp_path: Path
                                                                         ) -> None:
    from eps_rt.errors import LogError

    path = tmp_path / "forged.mcap"
    packer = Packer()
    ref = packer.pack("EPS_TorqueReference", {"SteeringTorqueReference": 1.0,
                                              "ReferenceValid": 1})
    with LogWriter(path) as log:
        log.add_metadata("eps_rt", build_metadata({}, controller_name="",
                                                  controller_sha256=""))
        log.write("/eps/event", T0_NS, {"t": 0.0, "kind": "manoeuvre_start",
                                        "detail": "step_1nm"})
        log.write("/can/tx", T0_NS, frame_record(0.0, ref.arbitration_id, bytes(ref.data)))
        record = frame_record(0.0, ref.arbitration_id, bytes(ref.data))
        record["data"] = "zz" * 8                     # forged: not hex
        log.write("/can/tx", T0_NS + 1_000_000, record)
    with pytest.raises(LogError, match=r"/can/tx message 1: data 'z+' is not hex bytes"):
        series_from_log(path)


def test_the_stall_limit_is_five_periods_of_a_slow_reference(tmp_path: Path) -> None:
    """A 15 ms silence of the torque frames is a stall at the 1 ms reference period (limit
    10 ms) but less than five periods of a 4 ms one (limit 20 ms): no note then, the frames
    every 4 ms are the run's normal pace."""
    fast, slow = tmp_path / "fast.mcap", tmp_path / "slow.mcap"
    _write_hil_log(fast, "step_1nm", _first_order, stall_s=(0.3, 0.315))
    _write_hil_log(slow, "step_1nm", _first_order, stall_s=(0.3, 0.312), period_ms=4)
    notes = series_from_log(fast).notes
    assert len(notes) == 1 and "(limit 10 ms)" in notes[0]
    assert not series_from_log(slow).notes
    _write_hil_log(slow, "step_1nm", _first_order, stall_s=(0.3, 0.324), period_ms=4)
    notes = series_from_log(slow).notes
    assert len(notes) == 1 and "(limit 20 ms)" in notes[0]


def _status_floor_ms() -> int:
    """The status-silence floor from its documented rule: five periods of
    EPS_ControllerStatus, whose period is the DBC's GenMsgCycleTime [ms]."""
    from eps_rt.dbc import load_dbc

    return 5 * load_dbc().get_message_by_name("EPS_ControllerStatus").cycle_time


@pytest.mark.parametrize("status_period_ms", [10, 2])
def test_the_status_silence_floor_is_five_status_periods(tmp_path: Path,
                                                          status_period_ms: int) -> None:
    """Status frames every ``status_period_ms`` until 0.3 s, then one silence, then on again:
    a silence 1 ms longer than the floor (five 10 ms periods of the DBC: 50 ms) is noted, one
    1 ms shorter is not. At the DBC's 10 ms the floor and five measured periods coincide; a
    service sending every 2 ms (five periods: 10 ms) still gets the floor, not 10 ms."""
    from eps_rt.hileval import STATUS_SILENCE_S

    floor_ms = _status_floor_ms()
    assert STATUS_SILENCE_S == pytest.approx(floor_ms / 1000)
    duration_ms = round(get_manoeuvre("step_1nm").duration_s * 1000)
    for gap_ms, noted in ((floor_ms + 1, True), (floor_ms - 1, False)):
        resume_ms = 300 + gap_ms
        status = {*range(0, 301, status_period_ms),
                  *range(resume_ms, duration_ms + 1, status_period_ms)}
        path = tmp_path / f"gap_{gap_ms}_{status_period_ms}.mcap"
        _write_hil_log(path, "step_1nm", _first_order, status_ms=status)
        notes = series_from_log(path).notes
        if noted:
            assert notes == [f"no EPS_ControllerStatus frame for {gap_ms} ms from t = 0.300 s "
                             f"(limit {floor_ms} ms): the service stopped answering during "
                             f"the manoeuvre"]
        else:
            assert notes == []


def test_an_interrupted_run_is_incomplete_not_a_stall(tmp_path: Path) -> None:
    """Ctrl-C 0.25 s into the 0.6 s step: the runner logs an ``interrupted`` event and
    withdraws the reference for 100 ms. The evaluation said "no EPS_TorqueSensor frame logged
    for 250 ms ...: the runner or the bus stalled" (the silence after the stop, measured to
    the manoeuvre's nominal end); the run is now incomplete, with no figures to judge, and
    silences count only up to where it ended."""
    path = tmp_path / "interrupted.mcap"
    _write_hil_log(path, "step_1nm", _first_order, interrupted_s=0.25)
    figures, series = evaluate_log(path)
    why = ("run interrupted at t = 0.250 s (SIGINT during step_1nm), 0.350 s before the "
           "manoeuvre's end")
    assert figures == []
    assert series.incomplete == why
    assert series.missing_s == pytest.approx(0.35, abs=1e-9)
    assert series.notes == [f"incomplete, not judged: {why}"]
    assert series.t_s[-1] == pytest.approx(0.2493)     # no frame after the interruption
    killed = tmp_path / "killed.mcap"      # no event: the log just stops, its last record
    _write_hil_log(killed, "step_1nm", _first_order, killed_s=0.25)       # at 0.2493 s
    assert series_from_log(killed).notes == [
        "incomplete, not judged: the log ends 0.351 s before the manoeuvre's end (0.249 of "
        "0.6 s logged, no manoeuvre_end event)"]


def test_the_report_of_an_interrupted_hil_log_judges_nothing(tmp_path: Path) -> None:
    from eps_rt.logread import read_log
    from eps_rt.report import analyse, write_report

    path = tmp_path / "interrupted.mcap"
    _write_hil_log(path, "step_1nm", _first_order, interrupted_s=0.25)
    data = analyse(read_log(path))
    why = ("run interrupted at t = 0.250 s (SIGINT during step_1nm), 0.350 s before the "
           "manoeuvre's end")
    assert data.figures == [] and [i[:2] for i in data.incomplete] == [("step_1nm", why)]
    (segment,) = data.segments
    assert (segment.t_end_s, segment.missing_s) == pytest.approx((0.25, 0.35), abs=1e-9)
    assert [n for n in data.notes if n.startswith("step_1nm")] == []
    text = write_report(path, tmp_path / "rep").read_text()
    assert f"- **step_1nm** incomplete, not judged: {why}" in text
    assert "| step_1nm | 0.000 | 0.250 | hil log | no, 0.350 s missing |" in text
    assert "| 0.250 | interrupted | SIGINT during step_1nm |" in text



@contextlib.contextmanager
def _ecu_stand_in(channel: str):
    """A thread on the virtual bus ``channel`` that sends what a live bench has every 1 ms:
    EPS_TorqueSensor (0 Nm, valid) and EPS_ControllerStatus (ACTIVE), until the block ends.
    Yields an event set when the first EPS_TorqueReference reaches it: the runner's run
    (settle time or manoeuvre) has begun."""
    import threading
    import time

    import can

    from eps_rt.hil import REFERENCE_ID

    done, referenced = threading.Event(), threading.Event()
    with can.Bus(interface="virtual", channel=channel) as ecu_bus:
        def ecu() -> None:
            packer = Packer()
            while not done.is_set():
                ecu_bus.send(packer.pack("EPS_TorqueSensor", {"TorsionBarTorque": 0.0,
                                                              "TorqueSensorStatus": 0}))
                ecu_bus.send(packer.pack("EPS_ControllerStatus", {
                    "State": 1, "FaultCode": 0, "LoopOverruns": 0}))
                while (msg := ecu_bus.recv(timeout=0.0)) is not None:
                    if msg.arbitration_id == REFERENCE_ID:
                        referenced.set()
                time.sleep(0.001)

        thread = threading.Thread(target=ecu, daemon=True)
        thread.start()
        try:
            yield referenced
        finally:
            done.set()
            thread.join()


@contextlib.contextmanager
def _signal_in_the_run(referenced, signum: int, delay_s: float):
    """Send this process ``signum`` ``delay_s`` after the runner's first reference frame
    (``referenced``, from :func:`_ecu_stand_in`), from a thread, while the block runs.

    The delay counts from the run's first frame, not from when the test armed it: a fixed
    timer from the start let a slow start (the probe, the logger process starting on a
    loaded machine) move the signal before the run, where ``eps-rt hil`` exits 130 with a
    log of /can/rx only, or SIGTERM, before the runner's handler, kills the test session.
    No signal is sent once the block has ended, nor if no reference frame came in 60 s
    (the test then fails on what it asserts, instead of taking a stray Ctrl-C)."""
    import os
    import threading

    over = threading.Event()

    def fire() -> None:
        if referenced.wait(timeout=60) and not over.wait(timeout=delay_s):
            os.kill(os.getpid(), signum)

    thread = threading.Thread(target=fire, daemon=True)
    thread.start()
    try:
        yield
    finally:
        over.set()
        thread.join()


@pytest.fixture
def sigint_raises():
    """SIGINT raises KeyboardInterrupt in this test, as in a terminal: a test run started in
    the background of a shell (``.ci/run &``) inherits SIGINT ignored, and Python then never
    installs its handler."""
    import signal

    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, before)


@contextlib.contextmanager
def _live_runner(path: Path, manoeuvre: str, **kwargs):
    """The real runner and logger on a fresh virtual bus beside an ECU stand-in, probed:
    yields the runner (``kwargs`` to it; no spin) and the stand-in's event of the first
    reference frame; the log is closed, complete, after it."""
    import uuid

    import can

    from eps_rt.hil import HilRunner, open_hil_log

    channel = f"hil-live-{uuid.uuid4().hex}"
    with can.Bus(interface="virtual", channel=channel) as bus, \
            _ecu_stand_in(channel) as referenced:
        log = open_hil_log(path, manoeuvre, {})
        try:
            runner = HilRunner(bus, manoeuvre, log=log, spin_us=0, **kwargs)
            runner.probe(0.1)
            yield runner, referenced
        finally:
            assert log.close() == 0


def _sent_references(log) -> list[tuple[int, float, int]]:
    """Every EPS_TorqueReference the runner logged in /can/tx, decoded (each must be valid
    E2E): (log time [ns], SteeringTorqueReference [Nm], ReferenceValid)."""
    from eps_rt.codec import Parser
    from eps_rt.logread import frame_payload

    tx = log.table("/can/tx")
    parser = Parser(messages=["EPS_TorqueReference"])
    sent = []
    for i, (t_ns, fid, data, dlc) in enumerate(zip(tx.log_time_ns.tolist(), tx["id"].tolist(),
                                                   tx["data"].tolist(), tx["dlc"].tolist(),
                                                   strict=True)):
        frame = parser.feed_data(fid, frame_payload(data, f"tx {i}").ljust(dlc, b"\0"), t_ns)
        assert frame is not None
        sent.append((t_ns, frame.values["SteeringTorqueReference"],
                     frame.values["ReferenceValid"]))
    return sent


@pytest.mark.parametrize("signal_name", ["SIGINT", "SIGTERM"])
def test_the_runner_withdraws_the_reference_when_interrupted(tmp_path: Path, signal_name: str,
                                                             sigint_raises) -> None:
    """The real runner and logger on a virtual bus with an ECU stand-in; the signal comes
    0.4 s into sine_1hz (3 s). The runner logs ``interrupted``, sends ReferenceValid = 0 for
    its tail (100 frames at 1 ms) and raises KeyboardInterrupt (Terminated for SIGTERM); its
    SIGTERM handler is gone afterwards."""
    import signal

    from eps_rt.hil import Terminated
    from eps_rt.logread import read_log

    path = tmp_path / "hil.mcap"
    before = signal.getsignal(signal.SIGTERM)
    with _live_runner(path, "sine_1hz", settle_s=0.0) as (runner, referenced):
        with _signal_in_the_run(referenced, getattr(signal, signal_name), 0.4), \
                pytest.raises(KeyboardInterrupt) as raised:
            runner.run()
    assert isinstance(raised.value, Terminated) == (signal_name == "SIGTERM")
    assert signal.getsignal(signal.SIGTERM) is before
    read = read_log(path)
    events = read.table("/eps/event")
    assert events["kind"].tolist() == ["manoeuvre_start", "interrupted"]
    assert events["detail"].tolist()[1] == f"{signal_name} during sine_1hz"
    stop_ns = int(events.log_time_ns[1])
    after = [valid for t_ns, _, valid in _sent_references(read) if t_ns >= stop_ns]
    assert after == [0] * 100
    series = series_from_log(path)
    t_stop_s = float(events["t"][1])
    assert series.incomplete == (f"run interrupted at t = {t_stop_s:.3f} s ({signal_name} "
                                 f"during sine_1hz), {3.0 - t_stop_s:.3f} s before the "
                                 "manoeuvre's end")


def test_eps_rt_hil_interrupted_names_its_log_and_exits_130(tmp_path: Path, capsys,
                                                            sigint_raises) -> None:
    """``eps-rt hil`` Ctrl-C'd mid-manoeuvre: exit 130, and the user learns where the log of
    the run so far is and how to look at it (the log is closed, readable, with the event)."""
    import signal
    import uuid

    from eps_rt.cli import main as eps_rt_main
    from eps_rt.logread import read_log

    path = tmp_path / "hil.mcap"
    channel = f"hil-cli-int-{uuid.uuid4().hex}"
    with _ecu_stand_in(channel) as referenced, \
            _signal_in_the_run(referenced, signal.SIGINT, 0.4):
        code = eps_rt_main(["hil", "sine_1hz", "-i", "virtual", "-c", channel, "--probe",
                            "0.3", "--spin-us", "0", "--settle", "0", "--log", str(path)])
    assert code == 130
    err = capsys.readouterr().err.splitlines()
    assert err[-2:] == [f"eps-rt hil: interrupted: the log {path} holds the run up to here "
                        f"(`eps-rt report {path}`)", "interrupted"]
    assert read_log(path).table("/eps/event")["kind"].tolist() == ["manoeuvre_start",
                                                                   "interrupted"]


def test_the_settle_time_is_reported_and_the_manoeuvre_counts_from_its_end(
        tmp_path: Path) -> None:
    """A 0.5 s settle time in which the loop's activation bump (0.3 Nm, decaying with 50 ms)
    dies out before t = 0: the step's figures are those of a run without it, time counts from
    the manoeuvre_start event, and the bump is reported: its peak, and its largest value in
    the last 0.1 s (0.3 e^-8 at t = -0.1 s)."""
    def bump_then_step(t: float) -> float:
        return 0.3 * math.exp(-(t + 0.5) / 0.05) if t < 0.0 else _first_order(t)

    plain, settled = tmp_path / "plain.mcap", tmp_path / "settled.mcap"
    _write_hil_log(plain, "step_1nm", _first_order)
    _write_hil_log(settled, "step_1nm", bump_then_step, settle_s=0.5)
    figures, series = evaluate_log(settled)
    assert {f.name: f.value for f in figures} == {f.name: f.value
                                                 for f in evaluate_log(plain)[0]}
    assert series.t_s[0] == pytest.approx(0.0003) and not series.notes
    assert series.settle_s == pytest.approx(0.5)
    assert series.settle_peak_nm == pytest.approx(0.3, abs=0.001)
    assert series.settle_end_nm == pytest.approx(0.3 * math.exp(-0.4 / 0.05), abs=0.0006)
    # without a settle time there is nothing to report
    assert math.isnan(series_from_log(plain).settle_peak_nm)
    # and eps-rt report of the HIL log says the same
    from eps_rt.logread import read_log
    from eps_rt.report import analyse

    notes = analyse(read_log(settled)).notes
    assert ("step_1nm: settle time 0.500 s before t = 0 (not judged): peak |torque - "
            "reference| 0.300 Nm, 0.000 Nm in its last 0.1 s") in notes
    assert not [n for n in analyse(read_log(plain)).notes if "settle" in n]


def test_the_settle_time_of_each_kind_of_manoeuvre() -> None:
    from eps_rt.errors import ConfigError
    from eps_rt.hil import SETTLE_S, settle_time

    assert settle_time("step_1nm", None) == settle_time("sine_3hz", None) == SETTLE_S == 1.0
    assert settle_time("steer_step_20deg", None) == settle_time("rack_force_500n", None) == 0.0
    assert settle_time("frequency_response", 0.0) == 0.0
    assert settle_time("steer_step_20deg", 0.0) == 0.0
    with pytest.raises(ConfigError, match="steer_step_20deg: its disturbance comes from the "
                                          "ECU's scenario, whose clock starts at the first"):
        settle_time("steer_step_20deg", 0.5)
    for bad in (-0.1, math.nan, math.inf, 61.0):
        with pytest.raises(ConfigError, match="--settle"):
            settle_time("step_1nm", bad)


def test_the_runner_holds_the_initial_reference_for_the_settle_time(tmp_path: Path) -> None:
    """The real runner and logger on a virtual bus with an ECU stand-in: 0.2 s of settling,
    every reference frame of it valid at r(0) = 0 Nm, then the step from its own t = 0: the
    settle_start event 0.2 s (200 deadlines) before manoeuvre_start, and the series counts
    from the latter."""
    import numpy as np

    from eps_rt.hil import SENSOR_ID
    from eps_rt.logread import read_log

    path = tmp_path / "hil.mcap"
    with _live_runner(path, "step_1nm", settle_s=0.2) as (runner, _):
        result = runner.run()
    read = read_log(path)
    events = read.table("/eps/event")
    assert events["kind"].tolist() == ["settle_start", "manoeuvre_start", "manoeuvre_end"]
    start_ns, t0_ns = (int(t) for t in events.log_time_ns[:2])
    assert t0_ns - start_ns == 200 * 1_000_000
    sent = _sent_references(read)
    before = [(value, valid) for t_ns, value, valid in sent if t_ns < t0_ns]
    # one frame per deadline (a missed one is skipped, never sent late): at most 200 in the
    # settle time and 601 + 100 after it (step_1nm's 0.6 s and the 0.1 s tail, both ends
    # included), and one for every deadline of the 901 the runner did not count as missed
    # (its last wake-up may count a few past the end). How many a machine misses is its
    # load's: a loaded one missed 184 of the settle time's 200 deadlines
    assert len(before) <= 200 and set(before) == {(0.0, 1)}
    assert len(sent) - len(before) <= 601 + 100
    assert len(sent) == result.reference_frames
    assert result.reference_frames + result.overruns >= 200 + 601 + 100
    series = series_from_log(path)
    assert series.settle_s == pytest.approx(0.2) and series.settle_peak_nm == 0.0
    # t = 0 is manoeuvre_start: the first torque frame from then on, however late it came
    rx = read.table("/can/rx")
    times = np.asarray(rx.log_time_ns, dtype=np.int64)
    first_ns = times[(np.asarray(rx["id"]) == SENSOR_ID) & (times >= t0_ns)].min()
    assert series.t_s[0] == pytest.approx((first_ns - t0_ns) * 1e-9, abs=1e-12)


def test_a_can_fd_torque_frame_is_no_torque_sample(tmp_path: Path) -> None:
    """The service's parser refuses a CAN FD frame of the classic EPS_TorqueSensor (format
    error), so the HIL evaluation must not take it for the torque: a 5 Nm FD frame after the
    step would be a 4 Nm overshoot. The FD frame is in the ECU's counter sequence (only its
    format is wrong), so the evaluation before 710f57f took it (torque 5 Nm); refused, it is
    the one lost frame of the sequence, and the frame after it is refused for the counter
    jump, as the service refuses it (README: a lost frame costs one rejected frame)."""
    path = tmp_path / "fd.mcap"
    _write_hil_log(path, "step_1nm", _first_order, fd_torque_at_ms=(300,))
    figures, series = evaluate_log(path)
    assert series.torque_nm.max() < 1.01
    assert series.rejected_torque_frames == 2
    assert {f.name: f.value for f in figures}["overshoot_nm"] == pytest.approx(0.0, abs=0.001)


def test_report_of_a_run_interrupted_in_its_settle_time_says_so(tmp_path: Path,
                                                                sigint_raises) -> None:
    """SIGINT 0.2 s into a 5 s settle time: the log has settle_start and interrupted but no
    manoeuvre_start. eps-rt report calls it the HIL run of step_1nm that stopped before
    t = 0, incomplete and not judged, not 'a log of bus frames only' whose figures 'need an
    eps-rt hil log' (what it said of this eps-rt hil log before); report --check exits 5."""
    import signal

    from eps_rt.logread import read_log
    from eps_rt.report import analyse
    from eps_rt.reportcheck import EXIT_INCOMPLETE, check

    path = tmp_path / "hil.mcap"
    # 5 s, not 0.5 s: the signal must land in the settle time on a loaded machine too (the
    # run ends at the signal, so the test does not take longer)
    with _live_runner(path, "step_1nm", settle_s=5.0) as (runner, referenced):
        with _signal_in_the_run(referenced, signal.SIGINT, 0.2), \
                pytest.raises(KeyboardInterrupt):
            runner.run()
    data = analyse(read_log(path))
    assert data.kind == "hil" and not data.figures
    assert [(name, figures) for name, _, figures in data.incomplete] == [("step_1nm", [])]
    assert "settle time before t = 0" in data.incomplete[0][1]
    assert "interrupted (SIGINT during step_1nm)" in data.incomplete[0][1]
    assert not [note for note in data.notes if "bus frames only (no /eps/cycle)" in note]
    verdict = check(data)        # the gate was asked about a manoeuvre that never ran: 5
    assert verdict.exit_status == EXIT_INCOMPLETE
    assert verdict.line.startswith("check: INCOMPLETE, 1 manoeuvre with Table 2 targets not "
                                   "judged: step_1nm (incomplete: the run stopped during the "
                                   "settle time")


def test_a_stall_just_over_the_limit_is_not_printed_as_the_limit(tmp_path: Path) -> None:
    """A 10.2 ms silence against the 10 ms limit is invalid, and its note says 10.2 ms: in
    whole ms it read 'logged for 10 ms ... (limit 10 ms)', a stall that seemed within it."""
    path = tmp_path / "edge.mcap"
    # last frame before the stall at 0.2993 s, the stalled ones drained at 0.3095 s
    _write_hil_log(path, "step_1nm", _first_order, stall_s=(0.3, 0.3095))
    notes = series_from_log(path).notes
    assert len(notes) == 1
    assert "logged for 10.2 ms from t = 0.299 s (limit 10 ms)" in notes[0]


def test_a_probe_that_hears_the_service_but_no_ecu_asks_only_for_the_ecu(
        tmp_path: Path) -> None:
    """With the service on the bus (its EPS_ControllerStatus every 10 ms) and no ECU, the
    probe said to start the ECU 'and the service (eps-rt run --reference can)', which was
    running: the bench engineer restarted the wrong process."""
    import uuid

    import can

    from eps_rt.codec import Packer
    from eps_rt.errors import BusError
    from eps_rt.hil import HilRunner

    channel = f"hil-noecu-{uuid.uuid4().hex}"
    status = Packer().pack("EPS_ControllerStatus", {"State": 0, "FaultCode": 0,
                                                    "LoopOverruns": 0})
    with can.Bus(interface="virtual", channel=channel) as bus, \
            can.Bus(interface="virtual", channel=channel) as service:
        task = service.send_periodic(status, 0.01)
        try:
            with pytest.raises(BusError) as caught:
                HilRunner(bus, "step_1nm", spin_us=0).probe(0.2)
        finally:
            task.stop()
    assert str(caught.value) == (
        "no EPS_TorqueSensor on the bus within 0.2 s, though the service's "
        "EPS_ControllerStatus is: start the ECU or the simulator (eps-sim run)")


def test_a_probe_that_hears_another_supervisor_refuses_to_start() -> None:
    """An ECU and the service on the bus, and another node sending EPS_TorqueReference (the
    simulator with --scenario step_1nm_reference publishes its own step): the runner went
    ahead, the service took both streams, rejected their mixed AliveCounters (3368 rejects
    of 6193 over udp_multicast) and stopped on E2E_ERRORS, and the run was 'invalid:
    service not running' (exit 4, which a bench script retries, to the same end). The probe
    refuses it as a set-up error naming the other sender; the probe sends nothing."""
    import uuid

    import can

    from eps_rt.errors import BusError
    from eps_rt.hil import HilRunner

    channel = f"hil-tworefs-{uuid.uuid4().hex}"
    other = Packer().pack("EPS_TorqueReference", {"SteeringTorqueReference": 0.0,
                                                  "ReferenceValid": 1})
    with can.Bus(interface="virtual", channel=channel) as bus, _ecu_stand_in(channel), \
            can.Bus(interface="virtual", channel=channel) as supervisor:
        task = supervisor.send_periodic(other, 0.01)
        try:
            runner = HilRunner(bus, "step_1nm", spin_us=0)
            with pytest.raises(BusError) as caught:
                runner.probe(0.2)
        finally:
            task.stop()
    assert str(caught.value).startswith(
        "another node sends EPS_TorqueReference on the bus (")
    assert str(caught.value).endswith(
        " frames within 0.2 s, before this runner sent any): the service would take two "
        "references and stop on their mixed counters (E2E_ERRORS); stop the other "
        "supervisor (eps-sim run --scenario step_1nm_reference publishes its own: give the "
        "simulator another scenario)")
    assert runner.result.reference_frames == 0
