"""Markdown rendering of :class:`eps_rt.report.ReportData`, with its PNG plots.

Kept apart from the analysis so that the numbers (:mod:`eps_rt.report`) can be tested and
reused without matplotlib, and the layout changed without touching them.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from eps_rt.mcaplog import TOPIC_CYCLE
from eps_rt.report import ReportData

#: Longest event list printed in full; the rest is counted.
MAX_EVENTS = 200


def _fmt(value: float, digits: int = 1) -> str:
    return "-" if value is None or (isinstance(value, float) and math.isnan(value)) \
        else f"{value:.{digits}f}"


def _table(head: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(str(x) for x in row) + " |" for row in rows]
    return "\n".join(lines)


def _figures_text(figures: list) -> str:
    """``name value unit, ...`` of figures that are not judged (no target, no result)."""
    from eps_rt.evaluation import format_value

    return ", ".join(f"{f.name} {format_value(f.name, f.value)} {f.unit}" for f in figures)


def _what_remains(data: ReportData, name: str) -> str:
    """What an incomplete manoeuvre's figures come from: the records the logger kept (holes
    in its window), or the part that ran (cut short)."""
    return "records logged" if data.drops.in_window(name) else "part that ran"


def _dropped_cell(data: ReportData, index: int) -> str:
    """The segment table's note on records the logger dropped in segment ``index``."""
    n = data.drops.by_manoeuvre[index][1] if index < len(data.drops.by_manoeuvre) else 0
    return f"; {n} cycle records dropped" if n else ""


def _plots(data: ReportData, out: Path) -> dict[str, str]:
    """Draw every plot; returns name -> file name relative to ``out``."""
    from eps_rt import plots
    from eps_rt.evaluation import RATIO_TOLERANCE

    files: dict[str, str] = {}
    for seg_name, (ts, r, y) in data.series.items():
        if ts.size:
            plots.plot_lines(out / f"manoeuvre_{seg_name}.png", ts,
                             [("reference", r), ("measured", y)],
                             title=f"{seg_name}: reference vs measured torque",
                             ylabel="torque [Nm]", xlabel="time since manoeuvre start [s]")
            files[f"manoeuvre_{seg_name}"] = f"manoeuvre_{seg_name}.png"
    if data.frequency_response is not None:
        f, ratio, _ = data.frequency_response
        plots.plot_bode_magnitude(out / "bode_magnitude.png", f, ratio,
                                  title="Frequency response (stepped sine): amplitude ratio",
                                  tolerance=RATIO_TOLERANCE, target_hz=16.0)
        files["bode"] = "bode_magnitude.png"
    if not data.log.has(TOPIC_CYCLE):
        return files
    cycles = data.log.table(TOPIC_CYCLE)
    t = cycles["t"]
    spans = [(s.t_start_s, s.t_end_s, s.name) for s in data.segments]

    def col(name: str) -> np.ndarray:
        return (np.asarray(cycles[name], dtype=float) if name in cycles
                else np.full(len(t), np.nan))

    plots.plot_lines(out / "torque.png", t, [("reference", col("torque_ref_nm")),
                                             ("measured", col("torque_nm"))],
                     title="Steering torque: reference vs measured", ylabel="torque [Nm]",
                     spans=spans)
    files["torque"] = "torque.png"
    series = [("command (sent)", col("motor_torque_cmd_nm"))]
    if "controller_torque_nm" in cycles:
        series.append(("controller output", col("controller_torque_nm")))
    plots.plot_lines(out / "motor_command.png", t, series, title="Motor torque command",
                     ylabel="motor torque [Nm]", spans=spans)
    files["motor_command"] = "motor_command.png"
    plots.plot_lines(out / "rotor_velocity.png", t, [("rotor velocity",
                                                      col("rotor_velocity_radps"))],
                     title="Rotor velocity", ylabel="rotor velocity [rad/s]", spans=spans)
    files["rotor_velocity"] = "rotor_velocity.png"
    for stats in data.timing:
        marks = [(f"p50 {stats.p50_us:.1f} us", stats.p50_us),
                 (f"p99 {stats.p99_us:.1f} us", stats.p99_us),
                 (f"p99.9 {stats.p999_us:.1f} us", stats.p999_us)] if stats.n else []
        name = stats.name.removesuffix("_us")
        plots.plot_histogram(out / f"{name}_histogram.png", col(stats.name),
                             title=f"{name.capitalize()} per cycle ({stats.n} cycles)",
                             xlabel=f"{name} [us]", marks=marks)
        files[f"{name}_histogram"] = f"{name}_histogram.png"
    return files


def render(data: ReportData, out: Path) -> str:
    """The markdown report; writes its PNG plots into ``out``."""
    from eps_rt.evaluation import format_table
    from eps_rt.safety import fault_names

    log = data.log
    info = log.info
    files = _plots(data, out)
    rec = log.recovery
    lines = [f"# eps-rt report: {log.path.name}", ""]
    if not rec.complete:
        lines += [f"> **Truncated log.** {rec.describe()}. Every figure below is computed from "
                  f"the recovered part only.", ""]
    lines += [_table(["item", "value"], [
        ["log", f"`{log.path}`"], ["read", rec.describe()],
        ["controller", f"{info.get('controller.name') or '-'} "
                       f"(sha256 {(info.get('controller.sha256') or '-')[:16]})"],
        ["eps-rt", info.get("version.eps-rt", "-")],
        ["started", info.get("start_wall_time", "-")],
        ["cycles", str(data.counters.get("cycles", "-")) if data.kind == "service"
         else "- (a HIL log: bus frames and events)" if data.kind == "hil"
         else "- (bus frames only)"],
    ]), ""]
    lines += ["## Requirements", ""]
    if data.figures:
        lines += [format_table(data.figures, "markdown"), ""]
    if data.not_evaluated:
        lines += [f"- **{name}** not evaluated: {why}" for name, why in data.not_evaluated]
        lines.append("")
    if data.incomplete:
        lines += [f"- **{name}** incomplete, not judged: {why}"
                  + (f"; over the {_what_remains(data, name)}: {_figures_text(figures)}"
                     if figures else "")
                  for name, why, figures in data.incomplete]
        lines.append("")
    if data.notes:
        lines += [f"- {note}" for note in data.notes]
        lines.append("")
    if not data.segments and not data.not_evaluated and data.kind != "frames":
        lines += ["No manoeuvres found in the log (no `manoeuvre` events, no `manoeuvres` "
                  "metadata). Use `eps-rt report --scenario NAME`.", ""]
    elif data.segments:
        lines += [_table(["manoeuvre", "from [s]", "to [s]", "found by", "complete"],
                         [[s.name, _fmt(s.t_start_s, 3), _fmt(s.t_end_s, 3), s.source,
                           ("yes" if s.complete else f"no, {s.missing_s:.3f} s missing")
                           + _dropped_cell(data, i)]
                          for i, s in enumerate(data.segments)]), ""]
    if data.frequency_response is not None:
        f, ratio, phase = data.frequency_response
        lines += ["### Frequency response", "", f"![Bode magnitude]({files['bode']})", "",
                  _table(["frequency [Hz]", "amplitude ratio [1]", "phase [deg]"],
                         [[_fmt(a, 1), _fmt(b, 3), _fmt(c, 1)]
                          for a, b, c in zip(f, ratio, phase, strict=True)]), ""]
    for seg_name in data.series:
        key = f"manoeuvre_{seg_name}"
        if key in files:
            lines += [f"![{seg_name}]({files[key]})", ""]
    lines += ["## Timing", ""]
    if data.timing:
        lines += [_table(["per cycle", "cycles", "p50 [us]", "p99 [us]", "p99.9 [us]",
                          "max [us]", "mean [us]"],
                         [[s.name, str(s.n), _fmt(s.p50_us), _fmt(s.p99_us), _fmt(s.p999_us),
                           _fmt(s.max_us), _fmt(s.mean_us)] for s in data.timing]), ""]
        lines += [f"![{k}]({v})" for k, v in files.items() if k.endswith("_histogram")]
        lines += ["", f"Overruns: {data.counters.get('overruns', '-')}; log records dropped: "
                      f"{data.counters.get('log_drops', '-')}.", ""]
    else:
        lines += ["No per-cycle timing in this log.", ""]
    lines += ["## E2E and bus", ""]
    if data.e2e:
        keys = ["frames", "valid", "rejected", "crc_errors", "counter_repeats", "counter_jumps",
                "lost_frames", "dlc_errors", "range_errors", "format_errors", "remote_frames"]
        lines += [_table(["message", *keys],
                         [[name, *(str(h.get(k, 0)) for k in keys)]
                          for name, h in data.e2e.items()]), ""]
    lines += [", ".join(f"{k.replace('_', ' ')}: {v}" for k, v in data.bus.items())
              or "No /can/rx frames in the log.", "",
              f"Frames the service rejected (sum of rx_rejected): "
              f"{data.counters.get('rx_rejected', '-')}.", ""]
    lines += ["## State and fault timeline", "",
              _table(["from [s]", "to [s]", "state", "faults"],
                     [[_fmt(a, 3), _fmt(b, 3), s, fault_names(f) or "-"]
                      for a, b, s, f in data.states]), ""]
    if data.events:
        shown = data.events[:MAX_EVENTS]
        lines += ["### Events", "", _table(["t [s]", "kind", "detail"],
                                           [[_fmt(t, 3), k, d.replace("|", "/")]
                                            for t, k, d in shown]), ""]
        if len(data.events) > MAX_EVENTS:
            lines += [f"... and {len(data.events) - MAX_EVENTS} more events.", ""]
    if "torque" in files:
        lines += ["## Signals", "", f"![torque]({files['torque']})", "",
                  f"![motor command]({files['motor_command']})", "",
                  f"![rotor velocity]({files['rotor_velocity']})", ""]
    return "\n".join(lines)
