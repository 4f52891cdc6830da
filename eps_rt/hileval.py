"""Evaluate the log of an ``eps-rt hil`` run (:mod:`eps_rt.hil`).

Kept apart from the runner, which needs the bus and signal handling, because ``eps-rt
report`` evaluates HIL logs too and needs neither.

Evaluation (:func:`evaluate_log`) works on the log alone, with
:func:`eps_rt.evaluation.evaluate`, the code of the design toolchain and ``eps-rt report``:
the torque is every valid EPS_TorqueSensor frame received (decoded and checked with the
codec's parser), the reference is the last one sent before each torque frame arrived, time is
measured from the manoeuvre_start event: the deadline of the first reference frame (log time,
monotonic ns). Frame k carries r(k T) and leaves at deadline k; a deadline the runner missed
is skipped, never sent late with a stale sample, so the manoeuvre keeps its time base. The
service's state over the manoeuvre comes from its EPS_ControllerStatus frames: a service that
was not ACTIVE (or DEGRADED) for the whole manoeuvre after ``arm_s``, or whose status frames
stop for more than ``STATUS_SILENCE_S`` (it went away while the ECU ran on), makes the run
invalid, whatever the figures. A manoeuvre that did not run to its end (an ``interrupted``
event before it, or a log that stops short of it) is incomplete: neither a pass nor a miss,
its figures are not judged, and silences are measured only up to the interruption or the
last logged record, not to the manoeuvre's nominal end.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from eps_rt.errors import LogError
from eps_rt.hil import ANGLE_ID, REFERENCE_ID, SENSOR_ID, STATUS_ID

SETTLE_END_S = 0.1
"""The end of the settle time whose deviation says whether the loop had settled [s]."""
STATUS_SILENCE_S = 0.050
"""Longest silence of EPS_ControllerStatus (100 Hz) in a valid run [s]: five status periods."""
RUNNING_STATES = (1, 2)
"""EPS_ControllerStatus.State values of a closed loop: ACTIVE, DEGRADED."""
STOPPED_STATES = (3, 4)
"""EPS_ControllerStatus.State values of a stopped service: SAFE_STOP, FAULT."""
RACK_FORCE_ID = 0x3A0
"""EPS_RackForce (dbc/eps.dbc): the bench's load on the rack, for the rack force step."""
PERFORMED_SHARE = 0.5
"""A disturbance manoeuvre's run is invalid when the bench's frames show less than this share
of its disturbance (the steering angle's step or sine amplitude, the rack force step): the
simulator was started without the manoeuvre's scenario."""
STALL_S = 0.010
"""Longest silence of EPS_TorqueSensor in the log that still leaves a valid run [s]: the
service's default sensor timeout (a silence that long on the bus stops it), and at least five
reference periods. Frames are logged when the runner drains them, so a longer silence means
the runner (or the bus) stalled and the frames after it carry late times."""


@dataclass
class HilSeries:
    """The manoeuvre's time series as recovered from a HIL log.

    Attributes
    ----------
    manoeuvre : str
    t_s, ref_nm, torque_nm : ndarray, shape (n,)
        Time since the first reference frame [s], reference in effect [Nm], torque [Nm].
    state_t_s, state : ndarray, shape (m,)
        EPS_ControllerStatus frames: time [s] and State.
    steering_angle_rad : ndarray, shape (p,)
        EPS_SteeringAngle values during the manoeuvre (the bench's driver), may be empty.
    rack_force_n : ndarray, shape (q,)
        EPS_RackForce values during the manoeuvre (the bench's load), may be empty.
    rejected_torque_frames : int
        EPS_TorqueSensor frames the parser refused (CRC, counter, DLC, range), from the
        manoeuvre's settle time (or t = 0) on, up to the next run's in a shared log.
    notes : list of str
        Why the run may be invalid (service not active, no disturbance seen, incomplete).
    missing_s : float
        How much of the manoeuvre did not run [s]: 0 for a complete run.
    incomplete : str
        Why the run is incomplete (interrupted, or the log stops short); "" if complete.
        Also the first of ``notes`` then, as "incomplete, not judged: ...".
    settle_s : float
        The settle time before t = 0 (`eps_rt.hil.SETTLE_S`) [s]; 0 if none.
    settle_peak_nm, settle_end_nm : float
        Largest |torque - reference| during the settle time, and during its last
        `SETTLE_END_S` [Nm] (the activation bump, and whether the loop had settled when the
        manoeuvre began); NaN without a settle time. Reported, not judged.
    log_drops : int or None
        Records the runner's logger dropped before its writer got them (the writer's
        closing metadata, `eps_rt.logread.EpsLog.writer_drops`); a count above 0 is a note
        (`drops_note`). None when the log does not say (its writer was killed, or older).
    """

    manoeuvre: str
    t_s: np.ndarray
    ref_nm: np.ndarray
    torque_nm: np.ndarray
    state_t_s: np.ndarray
    state: np.ndarray
    steering_angle_rad: np.ndarray
    rejected_torque_frames: int
    notes: list[str] = field(default_factory=list)
    missing_s: float = 0.0
    incomplete: str = ""
    settle_s: float = 0.0
    settle_peak_nm: float = math.nan
    settle_end_nm: float = math.nan
    log_drops: int | None = None
    rack_force_n: np.ndarray = field(default_factory=lambda: np.zeros(0))


def drops_note(count: int) -> str:
    """The invalid-run note of a HIL log whose logger dropped ``count`` records: frames may
    be missing anywhere in it, the peak among them (``eps-rt hil`` and ``eps-rt report``)."""
    return (f"{count} log records dropped (the log writer fell behind): the figures come "
            "from an incomplete log")


def settle_text(series: HilSeries) -> str:
    """One line on the settle time before ``series``'s t = 0, "" without one: the
    activation as the bench saw it, reported, not judged (``eps-rt hil`` and ``eps-rt
    report`` of its log)."""
    if not series.settle_s:
        return ""
    return (f"settle time {series.settle_s:.3f} s before t = 0 (not judged): peak |torque - "
            f"reference| {series.settle_peak_nm:.3f} Nm, {series.settle_end_nm:.3f} Nm in its "
            f"last {SETTLE_END_S:g} s")


def _events(log: Any, kind: str, manoeuvre: str | None = None) -> list[tuple[int, str]]:
    """(log time [ns], detail) of the ``kind`` events, of ``manoeuvre`` only if given."""
    if not log.has("/eps/event"):
        return []
    ev = log.table("/eps/event")
    return [(int(t), str(d)) for t, k, d in zip(ev.log_time_ns.tolist(), ev["kind"].tolist(),
                                                ev["detail"].tolist(), strict=True)
            if str(k) == kind
            and (manoeuvre is None or event_manoeuvre(str(k), str(d)) == manoeuvre)]


def event_manoeuvre(kind: str, detail: str) -> str:
    """The manoeuvre a runner's event names: the runner (:mod:`eps_rt.hil`) writes it as the
    whole detail of ``manoeuvre_start`` and ``manoeuvre_end``, as ``"NAME: ..."`` in
    ``settle_start`` and ``"SIGNAL during NAME"`` in ``interrupted`` ("" if that names
    none). One logger shared by several runners holds the events of each."""
    if kind == "settle_start":
        return detail.split(":")[0]
    if kind == "interrupted":
        return detail.rsplit(" during ", 1)[1] if " during " in detail else ""
    return detail


def _padded(data: bytes, dlc: int) -> bytes:
    """A logged frame's payload (``logread.frame_payload``), padded with zero bytes to its DLC
    (classic CAN).

    The logger of this version drops trailing zero bytes of a payload (numpy's fixed-size
    bytes strip them); the DLC field is intact, so padding restores the frame exactly.
    """
    return data.ljust(dlc, b"\0") if 0 <= dlc <= 8 else data


def series_from_log(path: str | Path, manoeuvre: str | None = None,
                    arm_s: float = 0.05, *, run: int = 0) -> HilSeries:
    """Recover the manoeuvre's series from a HIL log (module docstring).

    Parameters
    ----------
    path : str or Path
        The log ``eps-rt hil`` wrote.
    manoeuvre : str, optional
        Which manoeuvre (default: the log's first ``manoeuvre_start`` event). t = 0 is that
        manoeuvre's own ``manoeuvre_start`` event (and its settle time, interruption and end
        its own events), also in a log that one logger shared between several runners.
    arm_s : float
        Time the service may take to become ACTIVE after t = 0 [s].
    run : int
        Which run of ``manoeuvre`` in a shared log that holds it more than once (0: the
        first, in the order of its ``manoeuvre_start`` events).

    Raises
    ------
    LogError
        Not a HIL log (no manoeuvre_start event, no reference or torque frames), or one
        whose events start other manoeuvres but not ``manoeuvre``.
    """
    from eps_rt.codec import Parser
    from eps_rt.logread import frame_payload, read_log
    from eps_rt.manoeuvres import get_manoeuvre

    log = read_log(path, topics=["/can/rx", "/can/tx", "/eps/event"])
    any_start = _events(log, "manoeuvre_start")
    any_settle = _events(log, "settle_start")
    if manoeuvre is None:
        if any_settle and not any_start:
            raise LogError(f"{path}: the run stopped during the settle time before the "
                           f"manoeuvre ({any_settle[0][1]}): none of the manoeuvre ran")
        if not any_start:
            raise LogError(f"{path}: no manoeuvre_start event: not an eps-rt hil log")
        manoeuvre = any_start[0][1]
    m = get_manoeuvre(manoeuvre)
    # t = 0 of this manoeuvre, not of the first one in a log that several runners shared
    starts = _events(log, "manoeuvre_start", m.name)
    settles = _events(log, "settle_start", m.name)
    if settles and not starts:
        raise LogError(f"{path}: the run stopped during the settle time before the manoeuvre "
                       f"({settles[0][1]}): none of the manoeuvre ran")
    if (any_start or any_settle) and not starts:    # the log's runs are of other manoeuvres
        named = ([d for _, d in any_start]
                 + [event_manoeuvre("settle_start", d) for _, d in any_settle])
        raise LogError(f"{path}: no manoeuvre_start event of {m.name} (the log's manoeuvres: "
                       f"{', '.join(dict.fromkeys(named))})")
    if starts and not 0 <= run < len(starts):
        raise LogError(f"{path}: run {run} of {m.name} asked for; the log's events start it "
                       f"{len(starts)} time(s)")
    t0: int | None = starts[run][0] if starts else None
    before = [t_ns for t_ns, _ in settles if t0 is not None and t_ns < t0]
    settle_t0 = before[-1] if before else t0       # this manoeuvre's own settle time
    # this run's frames only: from its settle time to the next run's (a runner's E2E
    # counters are its own, and another run's rejected frames are not this one's)
    run_from_ns = -math.inf if settle_t0 is None else settle_t0
    later = [t_ns for kind in ("settle_start", "manoeuvre_start")
             for t_ns, _ in _events(log, kind) if t0 is not None and t_ns > t0]
    run_until_ns = min(later, default=math.inf)
    tx = log.table("/can/tx")
    ref_t, ref_v = [], []
    parser = Parser(messages=["EPS_TorqueReference"])
    for i, (t_ns, fid, data, dlc) in enumerate(zip(
            tx.log_time_ns.tolist(), tx["id"].tolist(), tx["data"].tolist(),
            tx["dlc"].tolist(), strict=True)):
        if fid != REFERENCE_ID or not run_from_ns <= t_ns < run_until_ns:
            continue
        payload = _padded(frame_payload(data, f"{path}: /can/tx message {i}"), dlc)
        frame = parser.feed_data(fid, payload, t_ns)
        if frame is not None and frame.values["ReferenceValid"] == 1:
            ref_t.append(t_ns)
            ref_v.append(frame.values["SteeringTorqueReference"])
    if not ref_t:
        raise LogError(f"{path}: no valid EPS_TorqueReference sent: not an eps-rt hil log")
    if t0 is None:                # no events: t = 0 is the first frame's deadline
        t0 = settle_t0 = ref_t[0]
    ref_t_arr = np.asarray(ref_t, dtype=np.int64)
    ref_v_arr = np.asarray(ref_v, dtype=float)
    rx = log.table("/can/rx")
    rx_parser = Parser(messages=["EPS_TorqueSensor", "EPS_ControllerStatus",
                                 "EPS_SteeringAngle", "EPS_RackForce"])
    torque_t, torque_v, state_t, state_v, angle_v, force_v = [], [], [], [], [], []
    settle_t, settle_v = [], []
    period_ns = float(np.median(np.diff(ref_t_arr))) if ref_t_arr.size > 1 else 1e6
    end_ns, missing_s, incomplete = _run_end(log, m, t0, period_ns, run_until_ns)
    # each frame in the format it was logged in, as the service's parser saw it (a CAN FD
    # frame of a classic message is refused there, so it is no torque sample here either)
    fd = rx["fd"].tolist() if "fd" in rx else [False] * len(rx)
    for i, (t_ns, fid, data, dlc, is_fd) in enumerate(zip(
            rx.log_time_ns.tolist(), rx["id"].tolist(), rx["data"].tolist(),
            rx["dlc"].tolist(), fd, strict=True)):
        if (fid not in (SENSOR_ID, STATUS_ID, ANGLE_ID, RACK_FORCE_ID)
                or not run_from_ns <= t_ns < run_until_ns):
            continue
        payload = _padded(frame_payload(data, f"{path}: /can/rx message {i}"), dlc)
        frame = rx_parser.feed_data(fid, payload, t_ns, is_fd=bool(is_fd))
        if frame is not None and fid == SENSOR_ID and settle_t0 <= t_ns < t0:
            settle_t.append(t_ns)
            settle_v.append(frame.values["TorsionBarTorque"])
        if frame is None or not t0 <= t_ns <= end_ns:
            continue
        if fid == SENSOR_ID:
            torque_t.append(t_ns)
            torque_v.append(frame.values["TorsionBarTorque"])
        elif fid == STATUS_ID:
            state_t.append(t_ns)
            state_v.append(int(frame.values["State"]))
        elif fid == ANGLE_ID:
            angle_v.append(frame.values["SteeringWheelAngle"])
        else:
            force_v.append(frame.values["RackForce"])
    # fewer than 2 torque frames (an ECU that went silent before t = 0, killed in the settle
    # time) is the silence _check_silence notes: an invalid run, not an unreadable log
    tt = np.asarray(torque_t, dtype=np.int64)
    index = np.searchsorted(ref_t_arr, tt, side="right") - 1
    ref_at = ref_v_arr[np.clip(index, 0, None)]
    series = HilSeries(m.name, (tt - t0) * 1e-9, ref_at, np.asarray(torque_v, dtype=float),
                       (np.asarray(state_t, dtype=np.int64) - t0) * 1e-9,
                       np.asarray(state_v, dtype=np.int64), np.asarray(angle_v, dtype=float),
                       rx_parser.health["EPS_TorqueSensor"].rejected,
                       missing_s=missing_s, incomplete=incomplete,
                       rack_force_n=np.asarray(force_v, dtype=float))
    if settle_t:
        st = np.asarray(settle_t, dtype=np.int64)
        deviation = np.abs(np.asarray(settle_v) - ref_v_arr[
            np.clip(np.searchsorted(ref_t_arr, st, side="right") - 1, 0, None)])
        series.settle_s = (t0 - settle_t0) * 1e-9
        series.settle_peak_nm = float(deviation.max())
        end = st >= t0 - SETTLE_END_S * 1e9
        series.settle_end_nm = float(deviation[end].max()) if end.any() else math.nan
    stalled = _check_silence(series, tt, t0, end_ns, period_ns)
    _check_run(series, m, arm_s, status_gaps=not stalled, end_s=(end_ns - t0) * 1e-9)
    drops = log.writer_drops
    if drops is not None:
        series.log_drops = sum(drops.values())
        if series.log_drops:
            series.notes.append(drops_note(series.log_drops))
    if incomplete:
        series.notes.insert(0, f"incomplete, not judged: {incomplete}")
    return series


def _run_end(log: Any, m: Any, t0_ns: int, period_ns: float,
             until_ns: float = math.inf) -> tuple[int, float, str]:
    """Where the run ends [ns, log time], how much of the manoeuvre is missing [s] and why
    ("" if nothing): at the manoeuvre's end; at an ``interrupted`` event before it; or at
    the last logged record when the log stops more than a reference period short of it
    without a ``manoeuvre_end`` event (a killed runner). ``until_ns``: where the next run of
    a shared log begins; its records and events are not this run's."""
    end_ns = t0_ns + round(m.duration_s * 1e9)
    for t_ns, detail in _events(log, "interrupted", m.name):
        if t0_ns <= t_ns < min(end_ns, until_ns):
            missing_s = (end_ns - t_ns) * 1e-9
            return t_ns, missing_s, (
                f"run interrupted at t = {(t_ns - t0_ns) * 1e-9:.3f} s ({detail}), "
                f"{missing_s:.3f} s before the manoeuvre's end")
    times = [np.asarray(log.table(topic).log_time_ns, dtype=np.int64) for topic in
             ("/can/rx", "/can/tx", "/eps/event") if log.has(topic)]
    last_ns = max(int(t[t < until_ns].max()) for t in times if np.any(t < until_ns))
    if (any(t0_ns <= t_ns < until_ns for t_ns, _ in _events(log, "manoeuvre_end", m.name))
            or last_ns >= end_ns - period_ns):
        return end_ns, 0.0, ""
    missing_s = (end_ns - last_ns) * 1e-9
    where = "the log ends" if math.isinf(until_ns) else "its records end (a later run follows)"
    return last_ns, missing_s, (
        f"{where} {missing_s:.3f} s before the manoeuvre's end "
        f"({(last_ns - t0_ns) * 1e-9:.3f} of {m.duration_s:g} s logged, no manoeuvre_end "
        "event)")


def _check_silence(series: HilSeries, torque_t_ns: np.ndarray, t0_ns: int, end_ns: int,
                   period_ns: float) -> bool:
    """Note the longest EPS_TorqueSensor silence from ``t0_ns`` to ``end_ns`` (the
    manoeuvre's end, or where the run ended before it) if it exceeds `STALL_S` or five
    reference periods ``period_ns`` (True if so)."""
    limit_ns = max(STALL_S * 1e9, 5.0 * period_ns)
    gap_ns, from_ns = _longest_gap(torque_t_ns, t0_ns, end_ns)
    if gap_ns > limit_ns and from_ns + gap_ns >= end_ns:     # no frame after it
        series.notes.append(
            f"no EPS_TorqueSensor frame logged for {_over(gap_ns * 1e-6, limit_ns * 1e-6)} ms "
            f"from t = {(from_ns - t0_ns) * 1e-9:.3f} s to the manoeuvre's end (limit "
            f"{limit_ns * 1e-6:.0f} ms): the ECU (or the simulator) stopped sending, or the "
            "runner or the bus stalled")
        return True
    if gap_ns > limit_ns:
        series.notes.append(
            f"no EPS_TorqueSensor frame logged for {_over(gap_ns * 1e-6, limit_ns * 1e-6)} ms "
            f"from t = {(from_ns - t0_ns) * 1e-9:.3f} s (limit {limit_ns * 1e-6:.0f} ms): the "
            "runner or the bus stalled, so the frames after it carry late times")
        return True
    return False


def _over(value: float, limit: float) -> str:
    """``value`` (above ``limit``) in whole units where that shows it above the whole-unit
    ``limit``, else with the decimals that do: a 10.4 ms silence against a 10 ms limit is
    '10.4', not '10', which read as within it."""
    shown = f"{limit:.0f}"
    for decimals in range(7):
        text = f"{value:.{decimals}f}"
        if float(text) > float(shown):
            return text
    return f"{value:.6f}"


def _longest_gap(times: np.ndarray, start: float, end: float) -> tuple[float, float]:
    """The longest interval without a sample in ``[start, end]``: (its length, its start),
    in the units of ``times`` (shape (n,), sorted)."""
    edges = np.concatenate(([start], times, [end]))
    gaps = np.diff(edges)
    worst = int(np.argmax(gaps))
    return float(gaps[worst]), float(edges[worst])


def _check_status_silence(series: HilSeries, end_s: float) -> None:
    """Note a silence of EPS_ControllerStatus longer than `STATUS_SILENCE_S` (or five of its
    periods): the service went away while the ECU's frames went on, so the figures measure
    the ECU's command timeout, not the controller. Measured from t = 0 to ``end_s`` [s]:
    the manoeuvre's end, or where the run ended before it."""
    t = series.state_t_s
    period_s = float(np.median(np.diff(t))) if t.size > 1 else 0.0
    limit_s = max(STATUS_SILENCE_S, 5.0 * period_s)
    gap_s, from_s = _longest_gap(t, 0.0, end_s)
    if gap_s > limit_s:
        series.notes.append(
            f"no EPS_ControllerStatus frame for {_over(gap_s * 1e3, limit_s * 1e3)} ms from t = "
            f"{from_s:.3f} s (limit {limit_s * 1e3:.0f} ms): the service stopped "
            "answering during the manoeuvre")


def _check_run(series: HilSeries, m: Any, arm_s: float, status_gaps: bool = True,
               end_s: float | None = None) -> None:
    """Note a service that was not running; ``end_s``: where the run ended [s] (default
    the manoeuvre's end)."""
    from eps_rt.manoeuvres import DriverAngleStep, RackForceStep, SineSteering

    names = ("INIT", "ACTIVE", "DEGRADED", "SAFE_STOP", "FAULT")
    if series.state.size == 0:
        series.notes.append("no EPS_ControllerStatus frame during the manoeuvre: is the "
                            "service (eps-rt run --reference can) on the bus?")
    else:
        if status_gaps:     # (a stalled runner, already noted, silences every frame)
            _check_status_silence(series, m.duration_s if end_s is None else end_s)
        late = series.state_t_s >= arm_s
        bad = late & ~np.isin(series.state, RUNNING_STATES)
        if np.any(bad):
            first = int(np.flatnonzero(bad)[0])
            hint = ""
            if np.isin(series.state, STOPPED_STATES).all():
                # a service stopped before this run (the last run's withdrawn reference):
                # with recovery = "never", the default, it waits for a restart
                hint = ("; stopped through the whole manoeuvre: a service that stopped "
                        "before it (a reference withdrawn by the last run, an ECU lost in "
                        "the settle time) waits for a restart with recovery = never, the "
                        "default: restart it, or run it with --recovery auto")
            series.notes.append(f"service not running at t = {series.state_t_s[first]:.3f} s "
                                f"(State {names[series.state[first]]}){hint}")
    # the disturbance as the bench's frames show it (none logged: a bench without them)
    if isinstance(m, DriverAngleStep | SineSteering) and series.steering_angle_rad.size:
        seen = float(np.max(np.abs(series.steering_angle_rad)))
        if seen < PERFORMED_SHARE * abs(m.amplitude_rad):
            what = "step" if isinstance(m, DriverAngleStep) else "sine"
            series.notes.append(
                f"the steering angle reached only {math.degrees(seen):.1f} deg of the "
                f"{math.degrees(m.amplitude_rad):.0f} deg {what}: did the bench perform it? "
                f"(eps-sim run --scenario {m.name})")
    if isinstance(m, RackForceStep) and series.rack_force_n.size:
        seen = float(np.max(np.abs(series.rack_force_n)))
        if seen < PERFORMED_SHARE * abs(m.amplitude_n):
            series.notes.append(
                f"the rack force reached only {seen:.0f} N of the {m.amplitude_n:.0f} N step: "
                f"did the bench perform it? (eps-sim run --scenario {m.name})")


def evaluate_log(path: str | Path, manoeuvre: str | None = None, *,
                 requirements: Sequence[Any] | None = None, run: int = 0
                 ) -> tuple[list[Any], HilSeries]:
    """Figures of the HIL log (``eps_rt.evaluation.evaluate``) and the series they came from
    (``run``: as in :func:`series_from_log`).

    An incomplete run (``series.incomplete``, also a note) has no figures: they would judge
    part of the manoeuvre as if it were all of it.
    """
    from eps_rt.evaluation import TABLE2, EvaluationError, evaluate

    series = series_from_log(path, manoeuvre, run=run)
    if series.incomplete:
        return [], series
    try:
        figures = evaluate(series.manoeuvre, series.t_s, series.ref_nm, series.torque_nm,
                           TABLE2 if requirements is None else requirements)
    except EvaluationError:
        if not series.notes:
            raise
        figures = []            # an invalid run (the notes say why) may not even evaluate
    return figures, series
