"""Turning an eps-rt log into requirement figures, timing statistics, a timeline and plots.

:func:`analyse` computes everything from a log that :func:`eps_rt.logread.read_log` read;
:func:`write_report` renders it as a markdown report with PNG plots (and optionally every topic
as CSV). The requirement figures come from :func:`eps_rt.evaluation.evaluate`, the same code
the design simulations and the HIL runner use, on the logged reference (as the service used it)
and the logged measured torque of each manoeuvre, with time measured from the manoeuvre start.

Where the manoeuvres are, and their series, is :mod:`eps_rt.segments`; the output folders
and the CSV export are :mod:`eps_rt.export`.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from eps_rt.errors import ConfigError, EpsRtError, LogError
from eps_rt.export import check_output_folder, export_csv, output_folder
from eps_rt.logread import EpsLog, Table, frame_payload, read_log
from eps_rt.mcaplog import TOPIC_CAN_RX, TOPIC_CAN_TX, TOPIC_CYCLE, TOPIC_EVENT
from eps_rt.reportdrops import LogDrops, drop_notes, log_drops
from eps_rt.segments import Segment, find_manoeuvres, segment_series

#: Percentiles of the timing statistics.
PERCENTILES = (50.0, 99.0, 99.9)


@dataclass(frozen=True)
class TimingStats:
    """Distribution of a per-cycle time [us]: p50, p99, p99.9, max over ``n`` cycles."""

    name: str
    n: int
    p50_us: float
    p99_us: float
    p999_us: float
    max_us: float
    mean_us: float


@dataclass
class ReportData:
    """Everything the report shows, as numbers (see :func:`analyse`)."""

    log: EpsLog
    segments: list[Segment]
    figures: list[Any] = field(default_factory=list)
    not_evaluated: list[tuple[str, str]] = field(default_factory=list)
    incomplete: list[tuple[str, str, list[Any]]] = field(default_factory=list)
    """``(manoeuvre, why, figures)`` of each manoeuvre cut short or with cycle records the
    logger dropped in its window (``drops``): its figures over the records logged, judged
    neither pass nor fail (they are not in ``figures``)."""
    drops: LogDrops = field(default_factory=LogDrops)
    """Records the logger dropped (:mod:`eps_rt.reportdrops`), of a service log; none counted
    in other logs (a HIL log's writer count makes its run invalid instead:
    :func:`eps_rt.hileval.drops_note`)."""
    invalid: list[tuple[str, str]] = field(default_factory=list)
    """``(manoeuvre, why)`` of each manoeuvre of a HIL log whose run was invalid (the service
    not active throughout, a stall: :mod:`eps_rt.hileval`): its figures are shown, but
    ``eps-rt hil`` and ``eps-rt report --check`` judge none of them."""
    series: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=dict)
    frequency_response: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    timing: list[TimingStats] = field(default_factory=list)
    e2e: dict[str, dict[str, int | None]] = field(default_factory=dict)
    bus: dict[str, int] = field(default_factory=dict)
    states: list[tuple[float, float, str, int]] = field(default_factory=list)
    events: list[tuple[float, str, str]] = field(default_factory=list)
    counters: dict[str, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    kind: str = "service"
    """``service`` (a log with /eps/cycle), ``hil`` (frames and events of ``eps-rt hil``) or
    ``frames`` (bus frames only, e.g. converted by ``eps-rt convert``)."""


def timing_stats(name: str, values_us: np.ndarray) -> TimingStats:
    """p50/p99/p99.9/max/mean of the finite values [us]."""
    v = np.asarray(values_us, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return TimingStats(name, 0, *(math.nan,) * 5)
    p = np.percentile(v, PERCENTILES)
    return TimingStats(name, int(v.size), float(p[0]), float(p[1]), float(p[2]),
                       float(v.max()), float(v.mean()))


def _e2e(log: EpsLog) -> tuple[dict[str, dict[str, int | None]], dict[str, int]]:
    """Re-check every received frame with the codec's Parser (CRC, counter, DLC, range)."""
    import tempfile

    from eps_rt.codec import Parser, load_dbc

    if not log.has(TOPIC_CAN_RX):
        return {}, {}
    db = None
    if "eps.dbc" in log.attachments:
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "eps.dbc"
            path.write_bytes(log.attachments["eps.dbc"])
            try:
                db = load_dbc(path)
            except EpsRtError:
                db = None
    parser = Parser(db if db is not None else load_dbc())
    rx = log.table(TOPIC_CAN_RX)
    n = len(rx)
    err = rx["error_frame"].tolist() if "error_frame" in rx else [False] * n
    rtr = rx["remote_frame"].tolist() if "remote_frame" in rx else [False] * n
    # the frame format as the service's parser saw it (a CAN FD DBC's frames are FD)
    fd = rx["fd"].tolist() if "fd" in rx else [False] * n
    feed = parser.feed_data
    error_frames = 0
    rx.check_numeric(("id", "dlc"), str(log.path))
    for k, (fid, ext, dlc, data, is_err, is_rtr, is_fd, t_ns) in enumerate(zip(
            rx["id"].tolist(), rx["extended"].tolist(), rx["dlc"].tolist(),
            rx["data"].tolist(), err, rtr, fd, rx.log_time_ns.tolist(), strict=True)):
        if is_err:
            error_frames += 1
            continue
        payload = frame_payload(data, f"{log.path}: {TOPIC_CAN_RX} message {k}")
        feed(fid, payload, t_ns, is_extended_id=ext, is_remote_frame=is_rtr, dlc=dlc,
             is_fd=bool(is_fd))
    health = {name: h.as_dict() for name, h in parser.health.items() if h.frames}
    bus = {"rx_frames": n, "error_frames": error_frames,
           "unknown_id_frames": parser.bus_health.unknown_frames,
           "tx_frames": log.message_counts.get(TOPIC_CAN_TX, 0)}
    return health, bus


def _events(log: EpsLog) -> list[tuple[float, str, str]]:
    """``(t_s, kind, detail)`` of every ``/eps/event`` record; empty when the log has none."""
    if not log.has(TOPIC_EVENT):
        return []
    ev = log.table(TOPIC_EVENT)
    return [(float(t), str(k), str(d)) for t, k, d in zip(
        ev["t"].tolist(), ev["kind"].tolist(), ev["detail"].tolist(), strict=True)]


def _state_timeline(cycles: Table) -> list[tuple[float, float, str, int]]:
    """Runs of equal (state, faults): ``(t_from_s, t_to_s, state, faults)``."""
    if "state" not in cycles:
        return []
    t = cycles["t"]
    states = cycles["state"].astype(str)
    faults = (np.asarray(cycles["faults"], dtype=float) if "faults" in cycles
              else np.zeros(len(t)))
    change = np.flatnonzero((states[1:] != states[:-1]) | (faults[1:] != faults[:-1])) + 1
    starts = np.concatenate([[0], change])
    ends = np.concatenate([change, [len(t)]])
    return [(float(t[a]), float(t[b - 1]), str(states[a]),
             int(faults[a]) if np.isfinite(faults[a]) else 0)
            for a, b in zip(starts, ends, strict=True)]


def analyse(log: EpsLog, *, scenario: str | None = None,
            t_start_s: float | None = None) -> ReportData:
    """Compute every number of the report from a read log.

    Parameters
    ----------
    log : EpsLog
        From :func:`eps_rt.logread.read_log` (needs ``/eps/cycle``; ``/eps/event`` and
        ``/can/rx`` are used when present).
    scenario : str, optional
        Evaluate the log as this one manoeuvre instead of detecting them.
    t_start_s : float, optional
        Start of ``scenario`` [s, cycle time]; default the first ACTIVE cycle.
    """
    if (empty := log.empty_reason()) is not None:
        raise LogError(f"{log.path}: {empty}")
    if not log.has(TOPIC_CYCLE) and _hil_manoeuvres(log, scenario):
        if t_start_s is not None:   # was ignored without a word
            raise ConfigError(f"{log.path}: --t-start is for a service log's cycles; an "
                              f"eps-rt hil log's manoeuvres start at their own "
                              f"manoeuvre_start events (give --scenario alone)")
        return _analyse_hil(log, scenario)
    if not log.has(TOPIC_CYCLE) and scenario is None and (settled := _settle_only(log)):
        return _analyse_settle_only(log, settled)
    if not log.has(TOPIC_CYCLE) and scenario is None and (
            log.has(TOPIC_CAN_RX) or log.has(TOPIC_CAN_TX)):
        return _analyse_frames(log)
    cycles = log.table(TOPIC_CYCLE)
    cycles.check_numeric(("cycle", "t", "torque_ref_nm", "torque_nm", "rotor_velocity_radps",
                          "motor_torque_cmd_nm", "lateness_us", "compute_us", "faults",
                          "rx_rejected", "overruns", "log_drops"), str(log.path))
    segments, not_played = find_manoeuvres(log, scenario, t_start_s)
    data = ReportData(log, segments, not_evaluated=not_played,
                      drops=log_drops(cycles, segments))
    for i, seg in enumerate(data.segments):
        # a window with records the logger dropped is not judged: the peak may be in the hole
        dropped = data.drops.window_text(i)
        if seg.complete and not dropped:
            _evaluate_into(data, seg.name, *segment_series(cycles, seg))
        else:
            why = "; ".join(text for text in (seg.incomplete, dropped) if text)
            _not_judged_into(data, seg.name, why, *segment_series(cycles, seg))
    data.notes += drop_notes(data.drops)
    for name in ("lateness_us", "compute_us"):
        if name in cycles:
            data.timing.append(timing_stats(name, cycles[name]))
    data.e2e, data.bus = _e2e(log)
    data.states = _state_timeline(cycles)
    data.events = _events(log)
    for name, how in (("rx_rejected", "sum"), ("overruns", "last"), ("log_drops", "last")):
        if name in cycles and len(cycles):
            v = np.nan_to_num(np.asarray(cycles[name], dtype=float))
            data.counters[name] = int(v.sum() if how == "sum" else v[-1])
    data.counters["cycles"] = len(cycles)
    return data


def _evaluate_into(data: ReportData, name: str, t: np.ndarray, r: np.ndarray,
                   y: np.ndarray) -> None:
    """Figures (and the stepped sine's amplitude ratios) of one manoeuvre into ``data``."""
    from eps_rt.evaluation import EvaluationError, amplitude_ratios, evaluate
    from eps_rt.manoeuvres import SteppedSine, get_manoeuvre

    data.series[name] = (t, r, y)
    if t.size < 2:
        # (evaluation's own message, about array shapes, means nothing to the reader here)
        data.not_evaluated.append((name, f"{t.size} cycles in it with both a reference and a "
                                         f"measured torque logged; it needs 2 or more"))
        return
    try:
        data.figures.extend(evaluate(name, t, r, y))
        m = get_manoeuvre(name)
        if isinstance(m, SteppedSine) and data.frequency_response is None:
            # complete windows by evaluation's rule: the record reaches the last sample
            # before t2 (a manoeuvre's grid ends at the sample nearest to its duration, which
            # may lie before the last window's end)
            period = float(np.median(np.diff(t))) if t.size > 1 else 0.0
            windows = [(f, t1, t2) for f, _, t1, t2 in m.segments() if t2 <= t[-1] + period]
            data.frequency_response = amplitude_ratios(t, r, y, windows)
    except EvaluationError as error:
        data.not_evaluated.append((name, str(error)))


def _not_judged_into(data: ReportData, name: str, why: str, t: np.ndarray, r: np.ndarray,
                     y: np.ndarray) -> None:
    """A manoeuvre cut short into ``data.incomplete``: its figures over the part that ran
    (none when that part is too short to evaluate), without pass or fail, and no Bode data."""
    from eps_rt.evaluation import EvaluationError, evaluate

    data.series[name] = (t, r, y)
    try:
        figures = evaluate(name, t, r, y)
    except EvaluationError:
        figures = []
    data.incomplete.append((name, why, figures))


def _hil_manoeuvres(log: EpsLog, scenario: str | None) -> list[str]:
    """Manoeuvres of an ``eps-rt hil`` log (its manoeuvre_start events), or ``scenario``."""
    from eps_rt.manoeuvres import MANOEUVRES

    if not (log.has(TOPIC_CAN_RX) and log.has(TOPIC_CAN_TX)):
        return []
    if scenario is not None:
        return [scenario]
    if not log.has(TOPIC_EVENT):
        return []
    ev = log.table(TOPIC_EVENT)
    return [str(d) for k, d in zip(ev["kind"].tolist(), ev["detail"].tolist(), strict=True)
            if str(k) == "manoeuvre_start" and str(d) in MANOEUVRES]


def _analyse_hil(log: EpsLog, scenario: str | None) -> ReportData:
    """A log of ``eps-rt hil`` (frames and events, no /eps/cycle): the series of each
    manoeuvre as :func:`eps_rt.hileval.series_from_log` recovers it from the frames."""
    from eps_rt.hileval import series_from_log, settle_text
    from eps_rt.manoeuvres import get_manoeuvre

    names = _hil_manoeuvres(log, scenario)
    data = ReportData(log, [], kind="hil")
    states = ("INIT", "ACTIVE", "DEGRADED", "SAFE_STOP", "FAULT")
    runs: dict[str, int] = {}
    for name in names:      # a shared log may hold a manoeuvre twice: each run on its own
        runs[name] = runs.get(name, -1) + 1
        series = series_from_log(log.path, name, run=runs[name])
        duration_s = get_manoeuvre(name).duration_s
        data.segments.append(Segment(name, 0.0, duration_s - series.missing_s, "hil log",
                                     series.missing_s, series.incomplete))
        if series.incomplete:        # interrupted or cut short: shown, not judged
            _not_judged_into(data, name, series.incomplete, series.t_s, series.ref_nm,
                             series.torque_nm)
        else:
            _evaluate_into(data, name, series.t_s, series.ref_nm, series.torque_nm)
            if series.notes:
                data.invalid.append((name, series.notes[0]))
        data.notes += [f"{name}: {note}" for note in series.notes       # (said above)
                       if not (series.incomplete and series.incomplete in note)]
        if settled := settle_text(series):   # the activation before t = 0: not judged
            data.notes.append(f"{name}: {settled}")
        if series.state.size and not data.states:
            change = np.flatnonzero(np.diff(series.state) != 0) + 1
            starts, ends = np.r_[0, change], np.r_[change, series.state.size]
            data.states = [(float(series.state_t_s[a]), float(series.state_t_s[b - 1]),
                            states[series.state[a]] if 0 <= series.state[a] < 5
                            else str(series.state[a]), 0) for a, b in zip(starts, ends,
                                                                           strict=True)]
    data.notes.append("a HIL log holds the bus frames only: the service's lateness and "
                      "compute times are in its own log (eps-rt run --log)")
    data.e2e, data.bus = _e2e(log)
    data.events = _events(log)
    return data


def _settle_only(log: EpsLog) -> str | None:
    """The manoeuvre of an ``eps-rt hil`` log that stopped in its settle time (a
    ``settle_start`` event, no ``manoeuvre_start``), or None."""
    from eps_rt.hileval import event_manoeuvre
    from eps_rt.manoeuvres import MANOEUVRES

    events = _events(log)
    if not (log.has(TOPIC_CAN_RX) and log.has(TOPIC_CAN_TX)) or any(
            kind == "manoeuvre_start" for _, kind, _ in events):
        return None
    names = [event_manoeuvre(kind, detail) for _, kind, detail in events
             if kind == "settle_start"]
    return names[0] if names and names[0] in MANOEUVRES else None


def _analyse_settle_only(log: EpsLog, name: str) -> ReportData:
    """An ``eps-rt hil`` log that stopped during the settle time before ``name``'s t = 0:
    the manoeuvre is incomplete with nothing of it run, not a log of bus frames only."""
    data = ReportData(log, [], kind="hil")
    data.e2e, data.bus = _e2e(log)
    data.events = _events(log)
    stop = [f"{kind} ({detail})" for _, kind, detail in data.events
            if kind == "interrupted"]
    data.incomplete.append((name, "the run stopped during the settle time before t = 0"
                            + (f", {stop[0]}" if stop else "") + ": none of the manoeuvre ran",
                            []))
    data.notes.append("a HIL log holds the bus frames only: the service's lateness and "
                      "compute times are in its own log (eps-rt run --log)")
    return data


def _analyse_frames(log: EpsLog) -> ReportData:
    """A log of bus frames only (``eps-rt convert`` of a candump, .asc or .blf recording):
    the E2E and bus counts and the events; no requirement figures or timing without the
    service's /eps/cycle."""
    data = ReportData(log, [], kind="frames")
    data.e2e, data.bus = _e2e(log)
    data.events = _events(log)
    data.notes.append("a log of bus frames only (no /eps/cycle): E2E and bus counts; the "
                      "requirement figures need the service's log (eps-rt run --log) or an "
                      "eps-rt hil log")
    return data


def write_report(log_path: str | Path, out_dir: str | Path, *, scenario: str | None = None,
                 t_start_s: float | None = None, csv_dir: str | Path | None = None,
                 progress: Callable[[str], None] | None = None) -> Path:
    """Read a log and write ``OUT/report.md`` with its PNG plots; returns the markdown path.

    :func:`report_log` with the same arguments, for a caller that wants the numbers too.
    """
    return report_log(log_path, out_dir, scenario=scenario, t_start_s=t_start_s,
                      csv_dir=csv_dir, progress=progress)[0]


def report_log(log_path: str | Path, out_dir: str | Path, *, scenario: str | None = None,
               t_start_s: float | None = None, csv_dir: str | Path | None = None,
               progress: Callable[[str], None] | None = None) -> tuple[Path, ReportData]:
    """Read a log and write ``OUT/report.md`` with its PNG plots.

    Returns the markdown path and the :class:`ReportData` it shows (``eps-rt report
    --check`` judges that, :mod:`eps_rt.reportcheck`).

    Parameters
    ----------
    log_path : str or Path
        An eps-rt MCAP log (complete or truncated).
    out_dir : str or Path
        Folder for ``report.md`` and the ``*.png`` plots (created after the log was read and
        analysed: nothing is created when either is refused).
    scenario, t_start_s
        See :func:`analyse`.
    csv_dir : str or Path, optional
        Also export every topic as CSV there.
    progress : callable(str), optional
        Told about each phase (reading, analysing, plotting).

    Raises
    ------
    LogError
        Unreadable, foreign or corrupt log, or one without ``/eps/cycle`` messages.
    ConfigError
        Unknown scenario.
    """
    from eps_rt.reportmd import render

    say = progress or (lambda _text: None)
    # the folders are checked first but created only once the log is read and analysed: a
    # refused log or --t-start leaves nothing behind
    check_output_folder(out_dir, "report folder")
    if csv_dir is not None:
        check_output_folder(csv_dir, "CSV folder")
    say(f"reading {log_path}")
    log = read_log(log_path, progress=lambda done, total: say(
        f"read {done / 1e6:.0f} of {total / 1e6:.0f} MB"))
    say(log.recovery.describe())
    say("analysing")
    data = analyse(log, scenario=scenario, t_start_s=t_start_s)
    out = output_folder(out_dir, "report folder")
    if csv_dir is not None:
        say(f"writing CSV to {csv_dir}")
        export_csv(log, csv_dir, progress=say)
    say("plotting")
    path = out / "report.md"
    path.write_text(render(data, out))
    return path, data


def print_progress(text: str) -> None:
    """Progress line on stderr."""
    print(f"  {text}", file=sys.stderr, flush=True)
