"""HIL evaluation of a log that holds several manoeuvres (one logger shared by several
runners): each manoeuvre is measured from its own manoeuvre_start event, with its own settle
time, interruption and end."""

from __future__ import annotations

import math
import uuid
from pathlib import Path

import numpy as np
import pytest
from test_hil import _ecu_stand_in

from eps_rt.codec import Packer
from eps_rt.errors import LogError
from eps_rt.hileval import evaluate_log, series_from_log
from eps_rt.manoeuvres import get_manoeuvre
from eps_rt.mcaplog import LogWriter, build_metadata, frame_record

STEP_START_NS = 5_000_000_000
SINE_START_NS = 6_000_000_000
"""t = 0 of the two runs: the step (0.6 s and a 0.1 s tail) is over before the sine's 0.2 s
settle time begins."""
SETTLE_S = 0.2
ANSWER_NS = 300_000
"""The ECU's torque frame follows each reference frame by 0.3 ms."""


def _step_response(t_s: float) -> float:
    return 0.0 if t_s < 0.1 else 1.0 - math.exp(-(t_s - 0.1) / 0.02)


def _sine_response(t_s: float) -> float:
    return 0.9 * math.sin(2.0 * math.pi * 3.0 * (t_s - 0.01)) if t_s >= 0.01 else 0.0


def _write_run(log: LogWriter, ecu: Packer, name: str, start_ns: int, torque, *,
               killed_s: float | None = None, state=lambda t_s: 1, status_every: int = 10,
               angle=None, reference=None, strip: bool = False, force=None) -> None:
    """One runner's run as eps-rt hil logs it: a settle time at r(0), the reference every
    1 ms (its own Packer, as each runner has), the ECU's torque 0.3 ms after each and its
    status every 10 ms, the events with the runner's details, a 0.1 s tail of
    ReferenceValid = 0; ``killed_s``: the log of this run stops there; ``state(t)``: the
    service's EPS_ControllerStatus.State (ACTIVE throughout by default; None: no status
    frame then), sent every ``status_every`` ms; ``angle(t)``: the bench's EPS_SteeringAngle
    [rad] with each torque frame (none by default), ``force(t)`` its EPS_RackForce [N]
    likewise; ``torque(t)`` None: no torque frame
    then; ``reference(t)``: sent instead of the manoeuvre's (the runner's bug, for tests);
    ``strip``: log the ECU's payloads without their trailing zero bytes (DLC intact), as
    this version's logger did."""
    m = get_manoeuvre(name)
    runner = Packer()
    n_settle = round(SETTLE_S * 1000)
    n_ref = math.floor(m.duration_s / 0.001 + 1e-9) + 1
    r0 = float(m.reference_nm(0.0))
    log.write("/eps/event", start_ns - n_settle * 1_000_000,
              {"t": -SETTLE_S, "kind": "settle_start",
               "detail": f"{name}: {SETTLE_S:g} s at {r0:g} Nm"})
    for k in range(-n_settle, n_ref + 100):
        t = k * 0.001
        t_ns = start_ns + k * 1_000_000
        if killed_s is not None and t >= killed_s - 1e-9:
            return
        if k == 0:
            log.write("/eps/event", t_ns, {"t": 0.0, "kind": "manoeuvre_start", "detail": name})
        if k == n_ref:
            log.write("/eps/event", t_ns, {"t": t, "kind": "manoeuvre_end", "detail": name})
        valid = int(k < n_ref)
        ref = runner.pack("EPS_TorqueReference", {
            "SteeringTorqueReference": (float((reference or m.reference_nm)(max(t, 0.0)))
                                        if valid else 0.0),
            "ReferenceValid": valid})
        log.write("/can/tx", t_ns, frame_record(t, ref.arbitration_id, bytes(ref.data)))
        frames = [] if torque(t) is None else [
            ecu.pack("EPS_TorqueSensor", {"TorsionBarTorque": round(torque(t), 3),
                                          "TorqueSensorStatus": 0})]
        if angle is not None:
            frames.append(ecu.pack("EPS_SteeringAngle", {"SteeringWheelAngle": angle(t),
                                                         "SteeringWheelVelocity": 0.0}))
        if force is not None:
            frames.append(ecu.pack("EPS_RackForce", {"RackForce": force(t)}))
        if k % status_every == 0 and state(t) is not None:
            frames.append(ecu.pack("EPS_ControllerStatus", {"State": state(t), "FaultCode": 0,
                                                            "LoopOverruns": 0}))
        for frame in frames:
            data = bytes(frame.data)
            log.write("/can/rx", t_ns + ANSWER_NS,
                      frame_record(t, frame.arbitration_id,
                                   data.rstrip(b"\0") if strip else data, dlc=len(data)))


def _write_log(path: Path, runs: list[tuple]) -> Path:
    """``runs``: (manoeuvre, t = 0 [ns], torque(t), killed_s) in order, one ECU, one log."""
    ecu = Packer()
    with LogWriter(path) as log:
        log.add_metadata("eps_rt", build_metadata({}, controller_name="",
                                                  controller_sha256=""))
        for name, start_ns, torque, killed_s in runs:
            _write_run(log, ecu, name, start_ns, torque, killed_s=killed_s)
    return path


STEP = ("step_1nm", STEP_START_NS, _step_response, None)
SINE = ("sine_3hz", SINE_START_NS, _sine_response, None)


def test_the_second_manoeuvre_is_measured_from_its_own_start(tmp_path: Path) -> None:
    """Before, t = 0 of every manoeuvre was the log's first manoeuvre_start: the sine of a
    shared log was 'measured' on the step's frames (reference 0 and 1 Nm), and its settle
    time ran from the step's settle_start (1.2 s)."""
    shared = _write_log(tmp_path / "shared.mcap", [STEP, SINE])
    alone = _write_log(tmp_path / "alone.mcap", [SINE])
    m = get_manoeuvre("sine_3hz")
    series = series_from_log(shared, "sine_3hz")
    assert series.manoeuvre == "sine_3hz" and not series.notes and not series.incomplete
    # the first torque frame of the sine answers its first reference, 0.3 ms after t = 0
    assert series.t_s[0] == pytest.approx(ANSWER_NS * 1e-9, abs=1e-12)
    # the last one before the manoeuvre's end (the frame at 2.0003 s is after it)
    assert series.t_s[-1] == pytest.approx(m.duration_s - 0.001 + ANSWER_NS * 1e-9, abs=1e-9)
    # the reference in effect at each torque frame is the sine's of that deadline (1 mNm
    # grid of SteeringTorqueReference)
    expected = m.reference_nm(series.t_s - ANSWER_NS * 1e-9)
    assert np.max(np.abs(series.ref_nm - expected)) <= 0.5e-3 + 1e-12
    assert series.settle_s == pytest.approx(SETTLE_S, abs=1e-12)
    # the same run logged by itself gives the same series and the same figures
    by_itself = series_from_log(alone, "sine_3hz")
    assert np.array_equal(series.t_s, by_itself.t_s)
    assert np.array_equal(series.ref_nm, by_itself.ref_nm)
    assert np.array_equal(series.torque_nm, by_itself.torque_nm)
    assert series.settle_peak_nm == by_itself.settle_peak_nm
    figures = {f.name: f.value for f in evaluate_log(shared, "sine_3hz")[0]}
    assert figures == {f.name: f.value for f in evaluate_log(alone, "sine_3hz")[0]}
    # 0.9 sin(w (t - 10 ms)) against sin(w t): |1 - 0.9 e^{-j w 10 ms}| = 0.2044 Nm at most
    w = 2.0 * math.pi * 3.0
    assert figures["sine_max_deviation_nm"] == pytest.approx(
        abs(1.0 - 0.9 * complex(math.cos(w * 0.01), -math.sin(w * 0.01))), abs=2e-3)
    # and the first manoeuvre still from its own start
    step = series_from_log(shared, "step_1nm")
    assert step.t_s[0] == pytest.approx(ANSWER_NS * 1e-9, abs=1e-12)
    assert step.t_s[-1] < 0.6 + 1e-3 and not step.notes
    assert series_from_log(shared).manoeuvre == "step_1nm"          # default: the first


def test_a_later_manoeuvre_cut_short_is_incomplete_despite_the_first_ones_end(
        tmp_path: Path) -> None:
    """The log stops 1.0 s into the sine; the step's manoeuvre_end made it complete before."""
    path = _write_log(tmp_path / "killed.mcap", [STEP, (*SINE[:3], 1.0)])
    series = series_from_log(path, "sine_3hz")
    assert series.incomplete == ("the log ends 1.001 s before the manoeuvre's end (0.999 of 2 s "
                                  "logged, no manoeuvre_end event)")
    assert series.missing_s == pytest.approx(2.0 - 0.999 - ANSWER_NS * 1e-9, abs=1e-9)
    figures, _ = evaluate_log(path, "sine_3hz")
    assert figures == []                                      # not judged
    assert not series_from_log(path, "step_1nm").incomplete


def test_an_earlier_manoeuvre_cut_short_is_incomplete_despite_the_later_runs_records(
        tmp_path: Path) -> None:
    """The step's runner stopped 0.3 s into its 0.6 s (no interrupted or manoeuvre_end
    event), then the sine ran into the same logger: before, the sine's records made the log
    reach past the step's end, so the step's first 0.3 s were judged as the whole step."""
    path = _write_log(tmp_path / "first_cut.mcap", [(*STEP[:3], 0.3), SINE])
    step = series_from_log(path, "step_1nm")
    last_s = 0.299 + ANSWER_NS * 1e-9            # its last torque frame answers t = 0.299 s
    assert step.missing_s == pytest.approx(0.6 - last_s, abs=1e-9)
    assert step.incomplete == ("its records end (a later run follows) 0.301 s before the "
                               "manoeuvre's end (0.299 of 0.6 s logged, no manoeuvre_end "
                               "event)")
    assert evaluate_log(path, "step_1nm")[0] == []                  # not judged
    sine = series_from_log(path, "sine_3hz")
    assert not sine.incomplete and not sine.notes


def test_a_later_manoeuvre_stopped_in_its_settle_time_ran_none_of_it(tmp_path: Path) -> None:
    """Killed 0.1 s into the sine's settle time: before, the step's manoeuvre_start was its
    t = 0 and the step's frames its figures."""
    path = _write_log(tmp_path / "settle.mcap", [STEP, (*SINE[:3], -0.1)])
    with pytest.raises(LogError, match=r"the run stopped during the settle time before the "
                                       r"manoeuvre \(sine_3hz: 0.2 s at 0 Nm\)"):
        series_from_log(path, "sine_3hz")


def test_a_manoeuvre_the_log_did_not_start_is_a_one_line_error(tmp_path: Path) -> None:
    path = _write_log(tmp_path / "two.mcap", [STEP, SINE])
    with pytest.raises(LogError) as raised:
        series_from_log(path, "sine_1hz")
    message = str(raised.value)
    assert "\n" not in message
    assert message == (f"{path}: no manoeuvre_start event of sine_1hz (the log's manoeuvres: "
                       f"step_1nm, sine_3hz)")


def test_another_manoeuvre_of_a_log_stopped_in_its_settle_time_is_an_error(
        tmp_path: Path) -> None:
    """The step's run stopped 0.1 s into its settle time; asked for sine_3hz (eps-rt report
    --scenario sine_3hz), the log's events name another manoeuvre: before, the step's settle
    frames (reference 0) were measured as a sine 'cut short after 0.099 s'."""
    path = _write_log(tmp_path / "settle.mcap", [(*STEP[:3], -0.1)])
    with pytest.raises(LogError) as raised:
        series_from_log(path, "sine_3hz")
    assert str(raised.value) == (f"{path}: no manoeuvre_start event of sine_3hz (the log's "
                                 f"manoeuvres: step_1nm)")
    with pytest.raises(LogError, match=r"stopped during the settle time before the manoeuvre "
                                       r"\(step_1nm: 0.2 s at 0 Nm\)"):
        series_from_log(path, "step_1nm")


def test_a_manoeuvre_run_twice_in_one_log_is_judged_run_by_run(tmp_path: Path) -> None:
    """The step twice into one logger: the first run's loop is fast (tau 20 ms), the second's
    slow (tau 80 ms: rise time, the step to 90 %, tau ln 10 = 0.184 s, past the 0.1 s
    target). Before, every
    step_1nm of the log was measured from its first manoeuvre_start, so the report judged the
    fast run twice and report --check passed the log (0) whose second run missed."""
    from eps_rt.logread import read_log
    from eps_rt.report import analyse
    from eps_rt.reportcheck import EXIT_MISSED, check

    def slow(t_s: float) -> float:
        return 0.0 if t_s < 0.1 else 1.0 - math.exp(-(t_s - 0.1) / 0.08)

    path = _write_log(tmp_path / "twice.mcap", [STEP, ("step_1nm", SINE_START_NS, slow, None)])
    first = {f.name: f.value for f in evaluate_log(path, "step_1nm")[0]}
    second = {f.name: f.value for f in evaluate_log(path, "step_1nm", run=1)[0]}
    assert first["rise_time_s"] == pytest.approx(0.02 * math.log(10), abs=2e-3)
    assert second["rise_time_s"] == pytest.approx(0.08 * math.log(10), abs=2e-3)
    assert series_from_log(path, "step_1nm", run=1).t_s[0] == pytest.approx(
        ANSWER_NS * 1e-9, abs=1e-12)
    verdict = check(analyse(read_log(path)))
    assert verdict.exit_status == EXIT_MISSED
    assert "step_1nm rise_time_s 0.184 s (target <= 0.100)" in verdict.line
    with pytest.raises(LogError, match=r"run 2 of step_1nm asked for; the log's events start "
                                       r"it 2 time\(s\)"):
        series_from_log(path, "step_1nm", run=2)


@pytest.mark.slow
def test_two_real_runners_sharing_one_logger(tmp_path: Path) -> None:
    """The real runner, twice (step_1nm, then sine_3hz), into one logger process on a virtual
    bus, in real time (about 3.2 s): the sine's series starts at its own manoeuvre_start
    and carries its own references and settle time."""
    import can

    from eps_rt.hil import SENSOR_ID, HilRunner, open_hil_log
    from eps_rt.logread import read_log

    path = tmp_path / "shared_hil.mcap"
    channel = f"hileval-{uuid.uuid4().hex}"
    with can.Bus(interface="virtual", channel=channel) as bus, _ecu_stand_in(channel):
        log = open_hil_log(path, "step_1nm", {})
        try:
            for name in ("step_1nm", "sine_3hz"):
                runner = HilRunner(bus, name, log=log, spin_us=0, settle_s=0.1)
                runner.probe(0.05)
                runner.run()
        finally:
            assert log.close() == 0
    read = read_log(path)
    events = read.table("/eps/event")
    kinds = events["kind"].tolist()
    assert kinds == ["settle_start", "manoeuvre_start", "manoeuvre_end"] * 2
    sine_start_ns = int(events.log_time_ns[4])
    rx = read.table("/can/rx")
    series = series_from_log(path, "sine_3hz")
    m = get_manoeuvre("sine_3hz")
    times = np.asarray(rx.log_time_ns, dtype=np.int64)
    torque_times = times[(np.asarray(rx["id"]) == SENSOR_ID) & (times >= sine_start_ns)]
    assert series.t_s[0] == pytest.approx((torque_times.min() - sine_start_ns) * 1e-9,
                                          abs=1e-12)
    assert series.t_s[-1] == pytest.approx(m.duration_s, abs=0.01)
    # the reference in effect is the sine's: within one 1 ms reference step (18.8 mNm at
    # most) for most frames, whatever the scheduling jitter of a loaded machine
    deviation = np.abs(series.ref_nm - m.reference_nm(series.t_s))
    assert np.median(deviation) < 0.02
    assert series.settle_s == pytest.approx(0.1, abs=1e-9)


def _write_one(path: Path, state=lambda t_s: 1, killed_s: float | None = None, *,
               name: str = "step_1nm", torque=_step_response, **options) -> Path:
    """One run alone (the step by default), with the service's State ``state(t)``;
    ``killed_s`` and ``options`` as in _write_run."""
    ecu = Packer()
    with LogWriter(path) as log:
        log.add_metadata("eps_rt", build_metadata({}, controller_name="",
                                                  controller_sha256=""))
        _write_run(log, ecu, name, STEP_START_NS, torque, killed_s=killed_s, state=state,
                   **options)
    return path


def test_a_log_that_stops_less_than_a_reference_period_short_is_complete(
        tmp_path: Path) -> None:
    """_run_end: incomplete only when the log stops more than one reference period (1 ms)
    short of the manoeuvre's end. Killed at 0.6 s (its last frames answer t = 0.599 s, 0.7 ms
    short) the step is whole and judged: the 20 ms lag rises in tau ln 10 plus the ECU's
    0.3 ms; killed at 0.599 s (1.7 ms short) it is not."""
    whole = _write_one(tmp_path / "whole.mcap", killed_s=0.6)
    figures, series = evaluate_log(whole)
    assert not series.incomplete and not series.notes
    rise = {f.name: f.value for f in figures}["rise_time_s"]
    assert rise == pytest.approx(0.02 * math.log(10) + ANSWER_NS * 1e-9, abs=2e-4)
    short = series_from_log(_write_one(tmp_path / "short.mcap", killed_s=0.599))
    assert short.incomplete.startswith("the log ends 0.002 s before the manoeuvre's end")


def test_the_service_may_arm_within_arm_s_and_run_degraded(tmp_path: Path) -> None:
    """DEGRADED (2) is a running state like ACTIVE (1); INIT (0) is allowed only for the
    first arm_s = 0.05 s after t = 0 (the status frames at 0, 10, ..., 40 ms); INIT at
    50 ms makes the run invalid."""
    arming = _write_one(tmp_path / "arming.mcap",
                        state=lambda t: 0 if t < 0.045 else (2 if t >= 0.3 else 1))
    assert series_from_log(arming).notes == []
    late = _write_one(tmp_path / "late.mcap", state=lambda t: 0 if t < 0.055 else 1)
    assert series_from_log(late).notes == ["service not running at t = 0.050 s (State INIT)"]


def test_the_status_silence_limit_is_five_periods_of_a_slow_status(tmp_path: Path) -> None:
    """A service sending its status every 20 ms may be silent for 5 x 20 = 100 ms (more than
    STATUS_SILENCE_S = 50 ms) in a valid run: an 80 ms gap is within it, a 120 ms gap not."""
    within = _write_one(tmp_path / "within.mcap", status_every=20,
                        state=lambda t: None if 0.2 < t < 0.28 else 1)
    assert series_from_log(within).notes == []
    beyond = _write_one(tmp_path / "beyond.mcap", status_every=20,
                        state=lambda t: None if 0.2 < t < 0.32 else 1)
    assert series_from_log(beyond).notes == [
        "no EPS_ControllerStatus frame for 120 ms from t = 0.200 s (limit 100 ms): the service "
        "stopped answering during the manoeuvre"]


def test_a_steer_step_the_bench_did_not_perform_is_noted(tmp_path: Path) -> None:
    """steer_step_20deg: a steering angle that never reaches half the 20 deg step (6 deg
    seen) makes the run invalid; the whole 20 deg does not."""
    def decay(t_s: float) -> float:
        return 0.0 if t_s < 0.1 else 0.3 * math.exp(-(t_s - 0.1) / 0.02)

    def angle(peak_deg: float):
        return lambda t: math.radians(peak_deg) if t >= 0.11 else 0.0

    small = _write_one(tmp_path / "small.mcap", name="steer_step_20deg", torque=decay,
                       angle=angle(6.0))
    assert series_from_log(small).notes == [
        "the steering angle reached only 6.0 deg of the 20 deg step: did the bench perform "
        "it? (eps-sim run --scenario steer_step_20deg)"]
    whole = _write_one(tmp_path / "whole.mcap", name="steer_step_20deg", torque=decay,
                       angle=angle(20.0))
    assert series_from_log(whole).notes == []
    left = _write_one(tmp_path / "left.mcap", name="steer_step_20deg", torque=decay,
                      angle=angle(-20.0))                   # the bench's sign: the size counts
    assert series_from_log(left).notes == []


def test_the_second_run_of_a_manoeuvre_has_its_own_settle_time(tmp_path: Path) -> None:
    """The step twice in one log: the second run's settle time is its own 0.2 s before its
    t = 0 (from 5.8 s), not 1.2 s from the first run's settle_start at 4.8 s."""
    path = _write_log(tmp_path / "twice.mcap", [STEP, ("step_1nm", SINE_START_NS,
                                                       _step_response, None)])
    for run in (0, 1):
        series = series_from_log(path, "step_1nm", run=run)
        assert series.settle_s == pytest.approx(SETTLE_S, abs=1e-12), run


def test_a_valid_run_that_cannot_be_evaluated_is_an_error_not_an_empty_pass(
        tmp_path: Path) -> None:
    """A step_1nm log whose reference frames never step (all 0 Nm), its run otherwise valid:
    evaluate_log raises the EvaluationError. Swallowed, it returned no figures, and
    ``eps-rt hil`` judges an empty figure list as passed (exit 0)."""
    from eps_rt.evaluation import EvaluationError

    flat = _write_one(tmp_path / "flat.mcap", reference=lambda t: 0.0 * t)
    assert series_from_log(flat).notes == []
    with pytest.raises(EvaluationError, match="does not step"):
        evaluate_log(flat)


def test_the_settle_end_deviation_is_the_largest_of_the_last_0_1_s(tmp_path: Path) -> None:
    """Torque during the 0.2 s settle at 0 Nm: 0.2 Nm for its first 50 ms, 0.03 Nm for
    10 ms inside its last 0.1 s, 0.01 Nm otherwise: peak 0.2, end 0.03 (the end's largest,
    not its smallest 0.01)."""
    def torque(t: float) -> float:
        if t < -0.15:
            return 0.2
        if -0.05 <= t < -0.04:
            return 0.03
        return 0.01 if t < 0.0 else _step_response(t)

    series = series_from_log(_write_one(tmp_path / "settle.mcap", torque=torque))
    assert series.settle_s == pytest.approx(SETTLE_S, abs=1e-12)
    assert (series.settle_peak_nm, series.settle_end_nm) == pytest.approx((0.2, 0.03),
                                                                          abs=1e-9)


def test_another_manoeuvres_interruption_does_not_cut_this_run(tmp_path: Path) -> None:
    """One logger, two runners at once: the sine's runner's 'SIGINT during sine_3hz' at
    0.3 s into the step is not the step's interruption; the step is complete and judged."""
    ecu = Packer()
    path = tmp_path / "overlap.mcap"
    with LogWriter(path) as log:
        log.add_metadata("eps_rt", build_metadata({}, controller_name="",
                                                  controller_sha256=""))
        _write_run(log, ecu, "step_1nm", STEP_START_NS, _step_response)
        log.write("/eps/event", STEP_START_NS + 300_000_000,
                  {"t": 0.3, "kind": "interrupted", "detail": "SIGINT during sine_3hz"})
    figures, series = evaluate_log(path, "step_1nm")
    assert not series.incomplete and series.missing_s == 0.0
    assert [f.name for f in figures] == ["overshoot_nm", "rise_time_s", "settling_time_s"]


def test_silences_at_the_start_of_the_manoeuvre_count(tmp_path: Path) -> None:
    """Silences are measured from t = 0, not from the first frame: torque frames that begin
    20 ms into the manoeuvre (the first at 20.3 ms) are a stall (limit 10 ms); status frames
    that begin at 80 ms (0.0803 s) a 80 ms status silence (limit 50 ms)."""
    late_torque = _write_one(tmp_path / "late_torque.mcap",
                             torque=lambda t: None if 0.0 <= t < 0.02 else _step_response(t))
    assert series_from_log(late_torque).notes == [
        "no EPS_TorqueSensor frame logged for 20 ms from t = 0.000 s (limit 10 ms): the "
        "runner or the bus stalled, so the frames after it carry late times"]
    late_status = _write_one(tmp_path / "late_status.mcap",
                             state=lambda t: None if 0.0 <= t < 0.08 else 1)
    assert series_from_log(late_status).notes == [
        "no EPS_ControllerStatus frame for 80 ms from t = 0.000 s (limit 50 ms): the service "
        "stopped answering during the manoeuvre"]


def test_payloads_logged_without_their_trailing_zero_bytes_are_padded_to_their_dlc(
        tmp_path: Path) -> None:
    """The logger dropped trailing zero bytes of a payload and kept the DLC: a torque frame
    of 0 Nm with status 0 ends in zeros. Padded back to the DLC every frame parses, and the
    series is the one of the log with whole payloads (none rejected)."""
    whole = series_from_log(_write_one(tmp_path / "whole.mcap"))
    stripped = series_from_log(_write_one(tmp_path / "stripped.mcap", strip=True))
    assert stripped.rejected_torque_frames == 0 and stripped.notes == []
    assert np.array_equal(stripped.t_s, whole.t_s)
    assert np.array_equal(stripped.torque_nm, whole.torque_nm)


STOPPED_HINT = ("; stopped through the whole manoeuvre: a service that stopped before it (a "
                "reference withdrawn by the last run, an ECU lost in the settle time) waits "
                "for a restart with recovery = never, the default: restart it, or run it "
                "with --recovery auto")


def test_an_ecu_that_went_silent_makes_the_run_invalid_not_an_error(tmp_path: Path) -> None:
    """The simulator killed during the settle time (its last torque frame at -0.05 s) or
    0.3 s into the step (its last frame answers t = 0.299 s, at 0.2993 s): the service's
    status goes on (SAFE_STOP on SENSOR_TIMEOUT 10 ms later). The run was made and the ECU
    went silent in it: an invalid run (eps-rt hil exits 4, a bench script retries), with no
    figures, not the LogError 'fewer than 2 valid EPS_TorqueSensor frames' (exit 1, 'the
    set-up needs fixing', and `eps-rt report` refused the log). No frame follows the
    silence, so the note says so rather than 'the frames after it carry late times'."""
    def died(at_s: float):
        return lambda t: None if t >= at_s else _step_response(t)

    def state(at_s: float):
        return lambda t: 3 if t >= at_s + 0.01 else 1

    before = _write_one(tmp_path / "before.mcap", torque=died(-0.05), state=state(-0.05))
    figures, series = evaluate_log(before)
    assert figures == [] and series.torque_nm.size == 0
    assert series.notes == [
        "no EPS_TorqueSensor frame logged for 600 ms from t = 0.000 s to the manoeuvre's end "
        "(limit 10 ms): the ECU (or the simulator) stopped sending, or the runner "
        "or the bus stalled",
        "service not running at t = 0.050 s (State SAFE_STOP)" + STOPPED_HINT]
    during = _write_one(tmp_path / "during.mcap", torque=died(0.3), state=state(0.3))
    assert series_from_log(during).notes == [
        "no EPS_TorqueSensor frame logged for 301 ms from t = 0.299 s to the manoeuvre's end "
        "(limit 10 ms): the ECU (or the simulator) stopped sending, or the runner "
        "or the bus stalled",
        "service not running at t = 0.310 s (State SAFE_STOP)"]


def test_a_rack_force_step_or_steering_sine_the_bench_did_not_perform_is_noted(
        tmp_path: Path) -> None:
    """As for the steering step: eps-rt hil rack_force_500n or sine_steering_0.5hz_80kph
    against a simulator started without the manoeuvre's scenario (the default hold: 0 N, 0
    deg) was a valid run, exit 0, its figures those of an undisturbed loop. Less than half
    the disturbance in the bench's frames makes it invalid (here 200 N of the 500 N step, 12
    deg of the 30 deg sine); the whole of it, of either sign, does not."""
    def quiet(t_s: float) -> float:
        return 0.0

    def step(size_n: float):
        return lambda t: size_n if t >= 0.1 else 0.0

    def sine(peak_deg: float):
        return lambda t: math.radians(peak_deg) * math.sin(2.0 * math.pi * 0.5 * t)

    small = _write_one(tmp_path / "small.mcap", name="rack_force_500n", torque=quiet,
                       force=step(200.0))
    assert series_from_log(small).notes == [
        "the rack force reached only 200 N of the 500 N step: did the bench perform it? "
        "(eps-sim run --scenario rack_force_500n)"]
    for size_n in (500.0, -500.0):
        whole = _write_one(tmp_path / f"whole{size_n:+.0f}.mcap", name="rack_force_500n",
                           torque=quiet, force=step(size_n))
        assert series_from_log(whole).notes == []
    name = "sine_steering_0.5hz_80kph"
    m = get_manoeuvre(name)
    held = _write_one(tmp_path / "held.mcap", name=name, torque=m.reference_nm,
                      angle=sine(12.0))
    assert series_from_log(held).notes == [
        "the steering angle reached only 12.0 deg of the 30 deg sine: did the bench perform "
        "it? (eps-sim run --scenario sine_steering_0.5hz_80kph)"]
    steered = _write_one(tmp_path / "steered.mcap", name=name, torque=m.reference_nm,
                         angle=sine(-28.0))
    assert series_from_log(steered).notes == []


def test_a_service_stopped_before_the_run_is_told_how_to_recover(tmp_path: Path) -> None:
    """A second eps-rt hil against the same service: the first run withdrew its reference,
    the service stopped (SAFE_STOP, REFERENCE_TIMEOUT) and, with recovery = "never" (the
    default), waits for a restart. Every later run was 'service not running' (exit 4, which
    a bench script retries, to the same end) without a word of why (helper-62's audit)."""
    stopped = _write_one(tmp_path / "stopped.mcap", state=lambda t: 3)
    assert series_from_log(stopped).notes == [
        "service not running at t = 0.050 s (State SAFE_STOP)" + STOPPED_HINT]
    # a service that stops during the run is told as before: it was running
    during = _write_one(tmp_path / "during.mcap", state=lambda t: 3 if t >= 0.3 else 1)
    assert series_from_log(during).notes == ["service not running at t = 0.300 s (State "
                                             "SAFE_STOP)"]
