"""Friction sweep: every controller at 0, 50, 100 and 150 % of nominal friction (issue 7).

For each artifact, plant model (``nonlinear``: `bench_sim.nonlinear.FourMassPlant`;
``detailed``: `bench_sim.detailed.DetailedPlant`) and friction level (a factor on every friction
amplitude of the parameter set, `bench_sim.params.scale_friction`), every manoeuvre of
`MANOEUVRES` is run in closed loop with the runtime's executor (`controllers.simulate.simulate`,
one sample of computation delay) and measured with `eps_rt.evaluation.evaluate`, the code
that measures Table 2 everywhere else. A row holds the figures as ``"manoeuvre:figure"`` keys.

One figure is added that is not in Table 2: ``discontinuity_nm``, the friction's torque bump
in the sine-steering manoeuvre (paper section 3.2, Figure 12): the largest difference, after
the first period, between the torque on the friction plant and the torque of the LTI part of
the same controller (its friction compensation removed) on the friction-free plant of the
same model: how far friction, compensated or not, pushes the loop from the linear design.
The ``max_deviation_nm`` of that manoeuvre also contains the tracking lag of the linear loop;
the difference isolates what friction adds.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from bench_sim.params import EpsParams, load_params, scale_friction
from eps_rt.errors import DesignError
from eps_rt.evaluation import TABLE2, evaluate
from eps_rt.manoeuvres import get_manoeuvre

LEVELS = (0.0, 0.5, 1.0, 1.5)
MODELS = ("nonlinear", "detailed")
STEERING = "sine_steering_0.5hz_80kph"
#: Manoeuvres of the sweep: Table 2, the two disturbances, and the sine steering of Figure 12.
MANOEUVRES = ("step_1nm", "sine_0.2hz", "sine_1hz", "sine_3hz", "frequency_response",
              "steer_step_20deg", "rack_force_500n", STEERING)
#: Columns of the markdown table and the plot (figure key, short label): Table 2, both figures
#: of each disturbance (DESIGN.md: peak deviation and recovery time), the sine steering.
COLUMNS = (("step_1nm:overshoot_nm", "Omax Nm"), ("step_1nm:rise_time_s", "tris s"),
           ("step_1nm:settling_time_s", "tset s"),
           ("sine_0.2hz:sine_max_deviation_nm", "0.2 Hz Nm"),
           ("sine_1hz:sine_max_deviation_nm", "1 Hz Nm"),
           ("sine_3hz:sine_max_deviation_nm", "3 Hz Nm"),
           ("frequency_response:bandwidth_hz", "band Hz"),
           ("steer_step_20deg:peak_deviation_nm", "20deg peak Nm"),
           ("steer_step_20deg:recovery_time_s", "20deg recovery s"),
           ("rack_force_500n:peak_deviation_nm", "500N peak Nm"),
           ("rack_force_500n:recovery_time_s", "500N recovery s"),
           (f"{STEERING}:max_deviation_nm", "steer max Nm"),
           ("discontinuity_nm", "bump Nm"))

Progress = Callable[[str], None]


def make_plant(model: str, p: EpsParams, friction: bool = True) -> Any:
    """The plant of ``model`` (``nonlinear`` or ``detailed``) for parameter set ``p``."""
    if model == "nonlinear":
        from bench_sim.nonlinear import FourMassPlant
        return FourMassPlant(p, friction=friction)
    if model == "detailed":
        from bench_sim.detailed import DetailedPlant
        return DetailedPlant(p, friction=friction)
    raise DesignError(f"friction sweep: unknown model {model!r} (use {', '.join(MODELS)})")


def _executor(artifact: Any) -> Any:
    from controllers.simulate import executor_for
    return executor_for(artifact)


def evaluate_point(artifact: Any, model: str, p: EpsParams,
                   manoeuvres: Sequence[str] = MANOEUVRES) -> dict[str, Any]:
    """Every figure of ``manoeuvres`` for one controller on one plant.

    Parameters
    ----------
    artifact
        Artifact, name or path (`controllers.simulate.executor_for`); a fresh executor per run.
    model : str
        ``nonlinear`` or ``detailed``.
    p : EpsParams
        The parameter set (friction already scaled).

    Returns
    -------
    dict
        ``"manoeuvre:figure" -> value`` (NaN when a run went unstable and stopped early),
        ``"passed"``: Table 2 all met, ``"misses"``: list of the missed ``manoeuvre:figure``.
    """
    from controllers.simulate import simulate

    row: dict[str, Any] = {}
    misses: list[str] = []
    targets = {(q.manoeuvre, q.figure) for q in TABLE2}
    for name in manoeuvres:
        ex = _executor(artifact)
        data = simulate(ex, make_plant(model, p), name)  # at the artifact's own dt
        complete = data["t_s"].size == get_manoeuvre(name).time_grid(ex.artifact.dt_s).size
        figures = evaluate(name, data["t_s"], data["torque_ref_nm"], data["torque_nm"]) \
            if complete else []
        for f in figures:
            row[f"{name}:{f.name}"] = f.value
            if f.note:  # e.g. a band that reaches the grid's top: the true value is higher
                row.setdefault("notes", {})[f"{name}:{f.name}"] = f.note
            if f.passed is False:
                misses.append(f"{name}:{f.name}")
        if not complete:
            for key in get_manoeuvre(name).figures:
                row[f"{name}:{key}"] = math.nan
                if (name, key) in targets:
                    misses.append(f"{name}:{key}")
        if name == STEERING:
            row["discontinuity_nm"] = _bump(artifact, model, p, data) if complete else math.nan
    row["passed"] = not misses
    row["misses"] = misses
    return row


def _lti_part(artifact: Any) -> Any:
    """The artifact without its friction compensation (the loop friction compensation aims at)."""
    from controllers.simulate import executor_for
    from eps_rt.artifact import dumps_artifact, parse_artifact

    a = executor_for(artifact).artifact
    if a.friction_compensation is None:
        return a
    doc = a.to_dict()
    del doc["friction_compensation"]
    return parse_artifact(dumps_artifact(doc), source=f"{a.source} (LTI part)")


def _bump(artifact: Any, model: str, p: EpsParams, data: dict[str, np.ndarray]) -> float:
    from controllers.simulate import simulate

    free = simulate(_executor(_lti_part(artifact)), make_plant(model, p, friction=False),
                    STEERING)
    if free["t_s"].size != data["t_s"].size:
        return math.nan
    keep = data["t_s"] >= 1.0 / get_manoeuvre(STEERING).frequency_hz
    return float(np.max(np.abs(data["torque_nm"][keep] - free["torque_nm"][keep])))


def friction_sweep(artifact_names: Sequence[str], levels: Sequence[float] = LEVELS,
                   models: Sequence[str] = MODELS, *, params: EpsParams | None = None,
                   manoeuvres: Sequence[str] = MANOEUVRES,
                   progress: Progress = lambda s: None) -> list[dict[str, Any]]:
    """Figures of every controller on every model at every friction level.

    Parameters
    ----------
    artifact_names : sequence of str
        Artifact names (``controllers/artifacts/NAME.json``) or paths.
    levels : sequence of float
        Friction factors (1.0 = nominal).
    models : sequence of str
        ``nonlinear`` and/or ``detailed``.
    params : EpsParams, optional
        Nominal parameter set; default ``bench_sim/data/eps_default.toml``.

    Returns
    -------
    list of dict
        One row per (artifact, model, level): ``artifact``, ``model``, ``level`` and the keys
        of `evaluate_point`.
    """
    from controllers.simulate import executor_for

    p0 = params if params is not None else load_params()
    rows = []
    for name in artifact_names:
        artifact = executor_for(name).artifact  # load once; fails early on a bad artifact
        for model in models:
            for level in levels:
                progress(f"friction sweep: {name} on {model} at {100 * level:.0f} %")
                row = {"artifact": name, "model": model, "level": float(level)}
                row.update(evaluate_point(artifact, model, scale_friction(p0, level), manoeuvres))
                rows.append(row)
    return rows


def _fmt(value: Any, key: str = "", note: str = "") -> str:
    """A sweep cell: ``unstable`` for NaN, ``never`` for inf; a figure ``key`` of Table 3
    (``manoeuvre:figure``) as Table 3 prints it (`eps_rt.evaluation.format_value`: 1 decimal
    for a frequency, ``>= `` where ``note`` says the true value is higher)."""
    if not isinstance(value, float):
        return str(value)
    if math.isnan(value):
        return "unstable"
    if math.isinf(value):
        return "never"
    if key.endswith("_hz") or note:
        from eps_rt.evaluation import format_value

        return format_value(key.rsplit(":", 1)[-1], value, note)
    return f"{value:.3f}" if abs(value) < 10 else f"{value:.1f}"


def markdown_table(rows: Sequence[dict[str, Any]]) -> str:
    """The sweep as a markdown table: one line per row, the `COLUMNS` and Table 2 pass/miss."""
    return sweep_table(rows, "markdown")


def sweep_table(rows: Sequence[dict[str, Any]], style: str = "plain") -> str:
    """The sweep as a table (``"markdown"`` or ``"plain"``, the console's aligned columns)."""
    from controllers.compare import _table

    head = ["controller", "model", "friction %", *(label for _, label in COLUMNS), "Table 2"]
    body = []
    for r in rows:
        verdict = "met" if r["passed"] else "miss: " + ", ".join(
            m.split(":")[0] + " " + m.split(":")[1] for m in r["misses"])
        body.append([r["artifact"], r["model"], f"{100 * r['level']:.0f}",
                     *(_fmt(r[key], key, r.get("notes", {}).get(key, "")) if key in r else "-"
                       for key, _ in COLUMNS), verdict])
    return _table(head, body, style)


def sweep_figure(rows: Sequence[dict[str, Any]]) -> Any:
    """The figure of `plot` (matplotlib ``Figure``; an axes per `COLUMNS` entry, in order).

    A figure the table prints as ``never`` (inf: e.g. a recovery that never comes) is drawn as
    a triangle on its panel's top edge, one it prints as ``unstable`` (NaN) as a cross on the
    bottom edge, each in its series' colour: a line would have no point there, so the worst
    cases of the table would be the ones the plot leaves out.
    """
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    keys = [(k, label) for k, label in COLUMNS]
    ncol = 4
    nrow = math.ceil(len(keys) / ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4 * ncol, 3 * nrow), squeeze=False)
    series: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in rows:
        series.setdefault((r["artifact"], r["model"]), []).append(r)
    bounds = {f"{q.manoeuvre}:{q.figure}": q.bound for q in TABLE2}
    edge_marks = False
    for ax, (key, label) in zip(axes.flat, keys, strict=False):
        edges = []   # (x, colour, top?) of the figures a line cannot show
        for (name, model), rs in series.items():
            rs = sorted(rs, key=lambda r: r["level"])
            xs = [100 * r["level"] for r in rs]
            raw = [r.get(key, math.nan) for r in rs]
            values = [v if math.isfinite(v) else math.nan for v in raw]
            line, = ax.plot(xs, values, "o-" if model == "nonlinear" else "s--",
                            label=f"{name} ({model})")
            edges += [(x, line.get_color(), math.isinf(v))   # a key not there: not run
                      for x, v, r in zip(xs, raw, rs, strict=True)
                      if key in r and not math.isfinite(v)]
        if key in bounds:
            ax.axhline(bounds[key], color="k", lw=0.8, ls=":", label="Table 2")
        if edges:
            edge_marks = True
            low, high = ax.get_ylim()
            if not any(math.isfinite(r.get(key, math.nan)) for r in rows) and key not in bounds:
                low, high = 0.0, 1.0
            seen: dict[tuple[float, bool], int] = {}
            for x, colour, top in edges:  # several at one point: nested, the first largest
                k = seen[(x, top)] = seen.get((x, top), -1) + 1
                ax.plot([x], [high if top else low], "^" if top else "x", color=colour,
                        ms=max(11.0 - 3.0 * k, 3.0), clip_on=False, zorder=5 + k)
            ax.set_ylim(low, high)
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("friction [% of nominal]", fontsize=8)
        ax.grid(True, alpha=0.3)
    for ax in list(axes.flat)[len(keys):]:
        ax.axis("off")
    handles, labels = axes.flat[0].get_legend_handles_labels()
    if edge_marks:
        handles += [Line2D([], [], marker="^", ls="", color="0.3", ms=8),
                    Line2D([], [], marker="x", ls="", color="0.3", ms=8)]
        labels += ["never (table: never), on the top edge",
                   "unstable (table: unstable), on the bottom edge"]
    fig.legend(handles, labels, loc="lower right", fontsize=8)
    fig.tight_layout()
    return fig


def plot(rows: Sequence[dict[str, Any]], path: str | Path) -> Path:
    """Each figure of `COLUMNS` against the friction level, a line per controller and model
    (`sweep_figure`), written to ``path``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = sweep_figure(rows)
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out


def add_to_report(out_dir: str | Path, rows: Sequence[dict[str, Any]]) -> str:
    """Write ``friction_sweep.png`` into ``out_dir`` and return the report's markdown section."""
    png = plot(rows, Path(out_dir) / "friction_sweep.png")
    # the levels and models that ran (compare --quick: 0 and 100 % on one model; the text
    # said "0, 50, 100 and 150 %" whatever ran)
    levels = sorted({float(r["level"]) for r in rows})
    models = list(dict.fromkeys(r["model"] for r in rows))
    said = ", ".join(f"{100 * lv:g}" for lv in levels[:-1])
    said = f"{said} and {100 * levels[-1]:g}" if said else f"{100 * levels[-1]:g}"
    return ("## Friction sweep\n\n"
            f"Every friction amplitude of the parameter set scaled to {said} % of nominal, on "
            f"the {' and '.join(models)} model{'s' if len(models) > 1 else ''}; figures from "
            "`eps_rt.evaluation` (Table 2 and the disturbances). "
            "`bump` is the torque the friction adds in the sine steering of the paper's "
            "Figure 12 (difference to the same loop without friction, after the first period)."
            f"\n\n{markdown_table(rows)}\n\n![friction sweep]({png.name})\n")
