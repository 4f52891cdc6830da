"""``eps-design compare``: the paper's Table 3 for every controller on three plant models.

Models: the linear four-mass model (exact ZOH), the nonlinear four-mass model with tanh
friction and the driver arm (``bench_sim.nonlinear.FourMassPlant``) and the detailed model
with friction and backlash on (``bench_sim.detailed.DetailedPlant``). Every controller runs
every manoeuvre through the runtime's executor (:func:`controllers.simulate.simulate`); the
figures come from ``eps_rt.evaluation``, so they are the ones a HIL log would give.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bench_sim.params import EpsParams
from controllers.checks import requirement_figures
from controllers.simulate import loop_limits
from eps_rt.evaluation import GOALS, TABLE2, Figure, format_value
from eps_rt.manoeuvres import TABLE2_MANOEUVRES

MODELS = ("linear", "nonlinear", "detailed")
MANOEUVRES = (*TABLE2_MANOEUVRES, "steer_step_20deg", "rack_force_500n",
              "sine_steering_0.5hz_80kph")
#: Columns of Table 3: (manoeuvre, figure, header).
COLUMNS = (("step_1nm", "overshoot_nm", "Omax [Nm]"), ("step_1nm", "rise_time_s", "tris [s]"),
           ("step_1nm", "settling_time_s", "tset [s]"),
           ("sine_0.2hz", "sine_max_deviation_nm", "sine 0.2 Hz [Nm]"),
           ("sine_1hz", "sine_max_deviation_nm", "sine 1 Hz [Nm]"),
           ("sine_3hz", "sine_max_deviation_nm", "sine 3 Hz [Nm]"),
           ("frequency_response", "bandwidth_hz", "band [Hz]"))
DISTURBANCE_COLUMNS = (("steer_step_20deg", "peak_deviation_nm", "20 deg: peak [Nm]"),
                       ("steer_step_20deg", "recovery_time_s", "20 deg: recovery [s]"),
                       ("rack_force_500n", "peak_deviation_nm", "500 N: peak [Nm]"),
                       ("rack_force_500n", "recovery_time_s", "500 N: recovery [s]"),
                       ("sine_steering_0.5hz_80kph", "max_deviation_nm", "Fig. 12: max [Nm]"))


#: The paper's Table 3 step figures (Dannöhl et al. 2012: its plant, its controllers), for
#: reading beside ours: ``{controller: (Omax [Nm], tris [s], tset [s])}``, None where it has
#: no value; keyed by the artifact that implements the paper's controller.
PAPER_TABLE3 = {"hinf_modified": (0.032, 0.033, 0.050), "lqg": (None, 0.044, 0.072),
                "pid": (0.039, 0.016, 0.164), "cascade": (0.058, 0.202, 0.255),
                "hinf_sksT": (0.094, 0.093, 0.236)}
PAPER_NAMES = {"hinf_modified": "modified robust", "lqg": "state controller", "pid": "PID",
               "cascade": "cascade", "hinf_sksT": "S/KS/T"}


def paper_table3() -> str:
    """The paper's Table 3 step figures as a markdown table (its plant, not ours)."""
    rows = [[f"{name} ({PAPER_NAMES[name]})",
             *("-" if v is None else f"{v:.3f}" for v in values)]
            for name, values in PAPER_TABLE3.items()]
    return _table(["paper's controller", "Omax [Nm]", "tris [s]", "tset [s]"], rows, "markdown")


def make_plant(model: str, p: EpsParams, dt_s: float) -> Any:
    """A fresh plant of one of :data:`MODELS`."""
    if model == "linear":
        from controllers.simulate import LinearPlant

        return LinearPlant(p, dt_s)
    if model == "nonlinear":
        from bench_sim.nonlinear import FourMassPlant

        return FourMassPlant(p, friction=True)
    from bench_sim.detailed import DetailedPlant

    return DetailedPlant(p, friction=True, backlash=True)


@dataclass
class Comparison:
    """Figures and series of every controller on every model."""

    figures: dict[tuple[str, str], list[Figure]] = field(default_factory=dict)
    series: dict[tuple[str, str], dict[str, dict[str, np.ndarray]]] = field(
        default_factory=dict)
    orders: dict[str, int] = field(default_factory=dict)
    limits: dict[str, dict[str, float]] = field(default_factory=dict)
    """``{name: controllers.simulate.loop_limits(design)}``: the executor limits each ran at."""
    files: dict[str, dict[str, str]] = field(default_factory=dict)
    """``{name: {file, sha256, design_file}}`` of each artifact loaded from a file: which
    one a row is (a scratch build and the committed artifact share a name)."""


def limits_text(limits: dict[str, dict[str, float]]) -> str:
    """The executor limits of a comparison in words: one pair when all artifacts share it."""
    def pair(lim: dict[str, float]) -> str:
        return (f"motor torque limit {lim['torque_limit_nm']:g} Nm, rate limit "
                f"{lim['rate_limit_nm_per_s']:g} Nm/s")

    distinct = {tuple(sorted(lim.items())) for lim in limits.values()}
    if len(distinct) <= 1:
        lim = next(iter(limits.values()), loop_limits(None))
        return f"{pair(lim)} (as each artifact's design records; the service defaults if none)"
    return "; ".join(f"{name}: {pair(lim)}" for name, lim in limits.items()) + \
        " (as each artifact's design records)"


def _design_file_text(design: Any) -> str:
    """``PATH (sha256 0123...)`` of the artifact's ``design.design_file``; a record that is no
    such object (a hand-edited artifact: it is provenance, nothing runs on it) is shown as
    it is."""
    made = design.get("design_file") if isinstance(design, dict) else None
    if not made:
        return "not recorded"
    if not isinstance(made, dict):
        return f"{made!r} (not a {{path, sha256}} record)"
    return f"{made.get('path')} (sha256 {str(made.get('sha256'))[:16]})"


def run_comparison(artifacts: dict[str, Any], p: EpsParams, dt_s: float = 1e-3,
                   models: Sequence[str] = MODELS, manoeuvres: Sequence[str] = MANOEUVRES,
                   progress: Callable[[str], None] = lambda s: None) -> Comparison:
    """Simulate every artifact on every model through every manoeuvre."""
    out = Comparison()
    for name, art in artifacts.items():
        out.orders[name] = int(art.A.shape[0])
        out.limits[name] = loop_limits(getattr(art, "design", None), name)
        if getattr(art, "sha256", None):
            out.files[name] = {"file": str(Path(art.source).resolve()), "sha256": art.sha256,
                               "design_file": _design_file_text(art.design)}
        for model in models:
            plant = make_plant(model, p, dt_s)
            figs, series = requirement_figures(art, plant, dt_s, manoeuvres, TABLE2,
                                               keep_series=True)
            out.figures[(name, model)] = figs
            out.series[(name, model)] = series
            passed = sum(1 for f in figs if f.passed)
            total = sum(1 for f in figs if f.passed is not None)
            progress(f"{name} on {model}: {passed}/{total} Table 2 targets met")
    return out


def _cell(figs: Sequence[Figure], manoeuvre: str, figure: str, mark: bool = True) -> str:
    for f in figs:
        if f.manoeuvre == manoeuvre and f.name == figure:
            if not mark or f.passed is None:
                return format_value(f.name, f.value, f.note)
            return f"{_marked_value(f)} {'ok' if f.passed else 'FAIL'}"
    return "-"


def _marked_value(f: Figure) -> str:
    """``format_value``'s text, with more decimals where its rounding would contradict the
    mark (0.2004 against <= 0.2 is '0.200' there: here '0.2004 FAIL', not '0.200 FAIL')."""
    text = format_value(f.name, f.value, f.note)
    q = f.target
    if q is None or f.note or not math.isfinite(f.value):
        return text
    digits = 1 if f.name.endswith("_hz") else 3
    while digits < 9 and q.met_by(round(f.value, digits)) != f.passed:
        digits += 1
    return f"{f.value:.{digits}f}"


def _targets_row(requirements: Sequence = TABLE2) -> list[str]:
    by = {(q.manoeuvre, q.figure): q.text for q in requirements}
    return [by.get((m, f), "-") for m, f, _ in COLUMNS]


def table3(comp: Comparison, model: str, style: str = "markdown",
           disturbances: bool = False) -> str:
    """Table 3 on one model: a row per controller, pass/fail per target."""
    cols = DISTURBANCE_COLUMNS if disturbances else COLUMNS
    head = ["controller", "order", *[c[2] for c in cols]]
    rows = []
    if not disturbances:
        rows.append(["Table 2 target", "-", *_targets_row()])
        rows.append(["goal (issue)", "<= 10", *_targets_row(GOALS)])
    for (name, m), figs in comp.figures.items():
        if m != model:
            continue
        rows.append([name, str(comp.orders[name]),
                     *[_cell(figs, man, fig, not disturbances) for man, fig, _ in cols]])
    return _table(head, rows, style)


def _table(head: list[str], rows: list[list[str]], style: str) -> str:
    if style == "markdown":
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])
    widths = [max(len(x) for x in col) for col in zip(head, *rows, strict=True)]
    return "\n".join("  ".join(x.ljust(w) for x, w in zip(r, widths, strict=True)).rstrip()
                     for r in (head, *rows))


def montecarlo_table(results: Sequence, style: str = "markdown") -> str:
    """Stability and requirement pass rates per controller, and the pass rate per target."""
    if not results:
        return ""
    keys = list(results[0].target_pass)
    head = ["controller", "samples", "stable", "all Table 2", *[k.replace("frequency_response",
                                                                          "freq") for k in keys]]
    rows = [[r.controller, str(r.n_samples), _rate(r.stability_rate, r.n_samples),
             _rate(r.pass_rate, r.n_samples),
             *[_rate(r.target_pass[k], r.n_samples) for k in keys]] for r in results]
    return _table(head, rows, style)


def _rate(fraction: float, n: int) -> str:
    """A fraction of ``n`` samples in per cent, with the decimals ``n`` needs so that only 0
    of ``n`` reads ``0 %`` and only ``n`` of ``n`` reads ``100 %`` (none up to 100 samples,
    one up to 1000: 199 of 200 is ``99.5 %``, not ``100 %``)."""
    digits = max(0, math.ceil(math.log10(n)) - 2) if n > 0 else 0
    return f"{100 * fraction:.{digits}f} %"


def write_report(comp: Comparison, mc: Sequence, out_dir: Path, figures: dict[str, str],
                 params_text: str, commands: str, sections: Sequence[str] = (),
                 dt_s: float = 1e-3) -> Path:
    """The markdown report ``compare.md`` beside the PNG figures; ``sections`` are markdown
    blocks (e.g. the friction sweep's) appended after the Monte Carlo table; ``dt_s`` is the
    artifacts' sample time [s]."""
    lines = ["# Controller comparison (eps-design compare)", "",
             f"Plant: {params_text}. Loop: {1.0 / dt_s:g} Hz, one sample of computation delay, "
             f"{limits_text(comp.limits)}. Every run uses the runtime's executor on the "
             "artifacts compared (a name is the committed one in controllers/artifacts, a "
             "path the file given).", "",
             f"Command: `{commands}`", ""]
    if comp.files:   # a row's name did not say which file it was, nor which build
        lines += ["Artifacts compared:", "",
                  _table(["controller", "file", "sha256", "built from design file"],
                         [[name, f["file"], f["sha256"], f["design_file"]]
                          for name, f in comp.files.items()], "markdown"), ""]
    titles = {"linear": "Linear four-mass model",
              "nonlinear": "Nonlinear four-mass model (tanh friction, driver arm)",
              "detailed": "Detailed model (friction and backlash on)"}
    for model in MODELS:
        if not any(m == model for _, m in comp.figures):
            continue
        lines += [f"## Table 3: {titles[model]}", "", table3(comp, model), "",
                  "Disturbances and the sine steering manoeuvre (reported, no targets):", "",
                  table3(comp, model, disturbances=True), ""]
    lines += ["## The paper's Table 3, for comparison", "",
              "Dannöhl, Müller and Ulbrich (2012), Table 3: the step of Table 2 on the "
              "paper's own plant and test bench with its own controllers; the rows are named "
              "by the artifact that implements each here. Not a target.", "",
              paper_table3(), ""]
    if mc:
        lines += ["## Monte Carlo over production tolerances", "",
                  f"{mc[0].n_samples} samples, every mass, stiffness, damping and friction "
                  "parameter of the steering system uniform within +-20 % (seeded); stability "
                  "of the sampled linear loop, Table 2 on the nonlinear model with friction "
                  "(a sample with an unstable sampled loop meets no target).",
                  "", montecarlo_table(mc), ""]
    for block in sections:
        lines += [block.rstrip("\n"), ""]
    for title, fn in figures.items():
        lines += [f"## {title}", "", f"![{title}]({fn})", ""]
    path = out_dir / "compare.md"
    path.write_text("\n".join(lines))
    return path

