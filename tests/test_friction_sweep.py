"""The friction sweep measures with the same code as Table 2 (eps_rt.evaluation)."""

from __future__ import annotations

from pathlib import Path

import pytest

from bench_sim.nonlinear import FourMassPlant
from bench_sim.params import load_params, scale_friction
from controllers.friction_sweep import add_to_report, friction_sweep, markdown_table
from controllers.simulate import simulate
from eps_rt.artifact import write_artifact
from eps_rt.evaluation import evaluate

MANOEUVRES = ("step_1nm", "sine_3hz", "sine_steering_0.5hz_80kph")


@pytest.fixture(scope="module")
def pi_artifact(tmp_path_factory) -> Path:
    """A slow discrete PI on the torque error (stable on this plant, integrator at z = 1)."""
    dt, kp, ki = 1e-3, 0.01, 1.0
    return write_artifact(tmp_path_factory.mktemp("art") / "pi_slow.json", name="pi_slow",
                          dt_s=dt, A=[[1.0]], B=[[dt, -dt, 0.0]], C=[[-ki]],
                          D=[[-kp, kp, 0.0]], design={"method": "test PI"})


@pytest.fixture(scope="module")
def rows(pi_artifact):
    return friction_sweep([str(pi_artifact)], levels=(0.0, 1.0), models=("nonlinear",),
                          manoeuvres=MANOEUVRES)


def test_row_at_nominal_equals_direct_evaluation(pi_artifact, rows):
    row = next(r for r in rows if r["level"] == 1.0)
    plant = FourMassPlant(scale_friction(load_params(), 1.0))
    for name in MANOEUVRES:
        data = simulate(str(pi_artifact), plant, name)
        for f in evaluate(name, data["t_s"], data["torque_ref_nm"], data["torque_nm"]):
            assert row[f"{name}:{f.name}"] == f.value  # bit for bit: one code path
    assert row["passed"] is (not row["misses"])


def test_zero_friction_has_no_bump_and_levels_differ(rows):
    free = next(r for r in rows if r["level"] == 0.0)
    nominal = next(r for r in rows if r["level"] == 1.0)
    assert free["discontinuity_nm"] == 0.0  # the plant without friction is the reference run
    assert nominal["discontinuity_nm"] > 0.0
    assert free["sine_3hz:sine_max_deviation_nm"] != nominal["sine_3hz:sine_max_deviation_nm"]


def test_report_table_and_plot(tmp_path, rows):
    text = add_to_report(tmp_path, rows)
    assert text.startswith("## Friction sweep")
    assert (tmp_path / "friction_sweep.png").stat().st_size > 10_000
    table = markdown_table(rows)
    assert table.count("\n") == 1 + len(rows)
    lines = table.splitlines()
    nominal = next(r for r in rows if r["level"] == 1.0)
    cell = f"{nominal['step_1nm:rise_time_s']:.3f}"
    assert cell in lines[3]


@pytest.mark.slow
def test_compare_adds_the_friction_sweep_to_its_report(tmp_path, pi_artifact, capsys):
    from controllers.cli import main

    out = tmp_path / "cmp"
    assert main(["compare", str(pi_artifact), "--quick", "--models", "nonlinear",
                 "--samples", "0", "--out", str(out)]) == 0
    text = (out / "compare.md").read_text()
    section = text[text.index("## Friction sweep"):]
    rows = [line for line in section.splitlines() if line.startswith("| ")
            and "| nonlinear |" in line]
    # --quick: 0 and 100 % of nominal friction on the first sweep model only
    assert [line.split("|")[3].strip() for line in rows] == ["0", "100"]
    assert (out / "friction_sweep.png").stat().st_size > 10_000
    assert "friction sweep:" in capsys.readouterr().err
    # the text said "0, 50, 100 and 150 %" whatever levels ran
    assert ("Every friction amplitude of the parameter set scaled to 0 and 100 % of nominal, "
            "on the nonlinear model; figures from") in section


def test_the_report_text_names_the_levels_and_models_that_ran(tmp_path, rows) -> None:
    full = [dict(rows[1], model=model, level=level)
            for model in ("nonlinear", "detailed") for level in (0.0, 0.5, 1.0, 1.5)]
    text = add_to_report(tmp_path, full)
    assert ("scaled to 0, 50, 100 and 150 % of nominal, on the nonlinear and detailed models;"
            in text)


def test_the_sweep_runs_an_artifact_at_its_own_sample_time(tmp_path):
    # a 2 ms artifact: the sweep ran it at 1 kHz (another controller) before
    from controllers.friction_sweep import evaluate_point

    dt, kp, ki = 2e-3, 0.01, 1.0
    art = write_artifact(tmp_path / "pi_2ms.json", name="pi_2ms", dt_s=dt, A=[[1.0]],
                         B=[[dt, -dt, 0.0]], C=[[-ki]], D=[[-kp, kp, 0.0]],
                         design={"method": "test PI"})
    p = load_params()
    row = evaluate_point(str(art), "nonlinear", p, ("step_1nm",))
    data = simulate(str(art), FourMassPlant(p), "step_1nm")
    assert abs(data["t_s"][1] - dt) < 1e-12
    for f in evaluate("step_1nm", data["t_s"], data["torque_ref_nm"], data["torque_nm"]):
        assert row[f"step_1nm:{f.name}"] == f.value


def test_the_default_sweep_is_0_50_100_and_150_percent_on_both_models() -> None:
    """README and docs/FRICTION.md section 4: the sweep of eps-design compare (without
    --quick) runs 0, 50, 100 and 150 % of nominal friction on the nonlinear and the
    detailed model; friction_sweep's defaults are those."""
    import inspect

    from controllers.friction_sweep import LEVELS, MODELS

    assert LEVELS == (0.0, 0.5, 1.0, 1.5)
    assert MODELS == ("nonlinear", "detailed")
    defaults = inspect.signature(friction_sweep).parameters
    assert defaults["levels"].default == LEVELS and defaults["models"].default == MODELS


def test_the_plot_marks_the_never_and_unstable_figures_the_table_prints() -> None:
    # Before: the plot turned inf ('never' in the table) and NaN ('unstable') into gaps, so
    # compare --quick's pid at 0 % (20deg recovery 'never') and lqg at 100 % (tset 'never')
    # had no point in the plot while the table named them, the worst figures of the sweep.
    import math

    import matplotlib.pyplot as plt

    from controllers.friction_sweep import COLUMNS, sweep_figure, sweep_table

    key = "step_1nm:settling_time_s"
    rec = "steer_step_20deg:recovery_time_s"
    rows = [{"artifact": "a", "model": "nonlinear", "level": lv, "passed": False, "misses": [],
             key: v, rec: w}
            for lv, v, w in ((0.0, 0.05, math.inf), (0.5, 0.10, 0.3), (1.0, math.inf, math.nan))]
    table = sweep_table(rows).splitlines()
    assert "never" in table[1] and "never" in table[3] and "unstable" in table[3]
    fig = sweep_figure(rows)
    labels = [label for _, label in COLUMNS]
    ax = fig.axes[labels.index("tset s")]
    low, high = ax.get_ylim()
    marks = [(list(line.get_xdata()), list(line.get_ydata()), line.get_marker())
             for line in ax.get_lines() if line.get_marker() in ("^", "x")]
    assert marks == [([100.0], [high], "^")]           # the 100 % 'never' on the top edge
    assert high > 0.10 > 0.05 > low                    # the finite points stay in view
    ax = fig.axes[labels.index("20deg recovery s")]
    low, high = ax.get_ylim()
    marks = sorted((line.get_xdata()[0], line.get_ydata()[0] == high, line.get_marker())
                   for line in ax.get_lines() if line.get_marker() in ("^", "x"))
    assert marks == [(0.0, True, "^"), (100.0, False, "x")]
    # a figure not in the row (its manoeuvre was not run) is neither: '-', and no mark
    assert all(line.split()[3 + labels.index("3 Hz Nm")] == "-" for line in table[1:])
    ax = fig.axes[labels.index("3 Hz Nm")]
    assert not [line for line in ax.get_lines() if line.get_marker() in ("^", "x")]
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert legend[-2:] == ["never (table: never), on the top edge",
                           "unstable (table: unstable), on the bottom edge"]
    plt.close(fig)


def test_the_table_prints_the_band_as_table_3_does() -> None:
    # Before: compare --quick printed pid's nonlinear band at 100 % friction as 3.187 in the
    # sweep and 3.2 in Table 3 (one run, one figure), and a band that reached the top of the
    # stepped sine's grid lost the '>= ' Table 3 puts in front (the true band is higher).
    from controllers.friction_sweep import COLUMNS, sweep_table

    key = "frequency_response:bandwidth_hz"
    rows = [{"artifact": "a", "model": "nonlinear", "level": 1.0, "passed": True, "misses": [],
             key: 3.187, "step_1nm:overshoot_nm": 0.0834},
            {"artifact": "b", "model": "nonlinear", "level": 0.0, "passed": True, "misses": [],
             key: 40.0, "notes": {key: "within 1 +- 0.2 up to the highest frequency"}}]
    lines = sweep_table(rows, "markdown").splitlines()[2:]
    at = [label for _, label in COLUMNS].index("band Hz")
    cells = [[c.strip() for c in line.strip("|").split("|")][3:] for line in lines]
    assert [c[at] for c in cells] == ["3.2", ">= 40.0"]
    assert cells[0][0] == "0.083"            # the other figures as before: 3 decimals
