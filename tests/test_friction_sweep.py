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


# ---- helper-71's mutation round: what the sweep's rows, table and plot must say ----------

#: The sweep's columns as DESIGN.md names them (Table 2, both figures of each disturbance, the
#: sine steering of Figure 12 and its bump), written out here, not read from COLUMNS.
LABEL_KEYS = {"Omax Nm": "step_1nm:overshoot_nm", "tris s": "step_1nm:rise_time_s",
              "tset s": "step_1nm:settling_time_s",
              "0.2 Hz Nm": "sine_0.2hz:sine_max_deviation_nm",
              "1 Hz Nm": "sine_1hz:sine_max_deviation_nm",
              "3 Hz Nm": "sine_3hz:sine_max_deviation_nm",
              "band Hz": "frequency_response:bandwidth_hz",
              "20deg peak Nm": "steer_step_20deg:peak_deviation_nm",
              "20deg recovery s": "steer_step_20deg:recovery_time_s",
              "500N peak Nm": "rack_force_500n:peak_deviation_nm",
              "500N recovery s": "rack_force_500n:recovery_time_s",
              "steer max Nm": "sine_steering_0.5hz_80kph:max_deviation_nm",
              "bump Nm": "discontinuity_nm"}


def test_make_plant_gives_each_model_its_plant_with_friction_switched() -> None:
    from bench_sim.detailed import DetailedPlant
    from controllers.friction_sweep import make_plant
    from eps_rt.errors import DesignError

    p = load_params()
    assert type(make_plant("nonlinear", p)) is FourMassPlant
    assert type(make_plant("detailed", p)) is DetailedPlant
    assert make_plant("nonlinear", p, friction=False).friction is False
    assert make_plant("nonlinear", p).friction is True
    assert make_plant("detailed", p, friction=False).effects["friction"] is False
    assert make_plant("detailed", p).effects["friction"] is True
    with pytest.raises(DesignError, match="unknown model 'linear'"):
        make_plant("linear", p)


def test_the_default_manoeuvres_are_table_2_the_disturbances_and_the_steering() -> None:
    from controllers.friction_sweep import MANOEUVRES, STEERING

    assert STEERING == "sine_steering_0.5hz_80kph"
    assert sorted(MANOEUVRES) == sorted(
        ["step_1nm", "sine_0.2hz", "sine_1hz", "sine_3hz", "frequency_response",
         "steer_step_20deg", "rack_force_500n", "sine_steering_0.5hz_80kph"])


def test_the_misses_are_the_table_2_figures_beyond_their_bounds(rows) -> None:
    # Table 2 written out (DESIGN.md), not taken from eps_rt.evaluation
    bounds = {"step_1nm:overshoot_nm": 0.1, "step_1nm:rise_time_s": 0.1,
              "step_1nm:settling_time_s": 0.2, "sine_3hz:sine_max_deviation_nm": 0.2}
    for row in rows:
        want = sorted(k for k, b in bounds.items() if not row[k] <= b)
        assert sorted(row["misses"]) == want
        assert row["passed"] is (not want)
    # the disturbance and steering figures have no target: never a miss
    assert all(m.split(":")[0] in ("step_1nm", "sine_3hz") for r in rows for m in r["misses"])


def test_the_bump_is_the_largest_difference_to_the_friction_free_loop_after_one_period(
        pi_artifact, rows) -> None:
    import numpy as np

    nominal = next(r for r in rows if r["level"] == 1.0)
    p = load_params()
    name = "sine_steering_0.5hz_80kph"
    rough = simulate(str(pi_artifact), FourMassPlant(p), name)
    free = simulate(str(pi_artifact), FourMassPlant(p, friction=False), name)
    keep = rough["t_s"] >= 2.0             # the first period of 0.5 Hz is 2 s
    want = float(np.max(np.abs(rough["torque_nm"][keep] - free["torque_nm"][keep])))
    assert nominal["discontinuity_nm"] == pytest.approx(want, rel=1e-12)
    # the first period is left out: there the difference is larger (the start-up)
    assert float(np.max(np.abs(rough["torque_nm"] - free["torque_nm"]))) >= want


def test_the_bump_of_a_compensated_artifact_is_against_its_lti_part() -> None:
    """hinf_modified_fc at 0 % friction: the loop with the compensator against its LTI part
    (the same A, B, C, D, no compensator) on the friction-free plant. The compensator acts
    without friction too, so the bump is what it adds, not 0 (the compensated loop against
    itself)."""
    import numpy as np

    from controllers.friction_sweep import _lti_part, evaluate_point
    from eps_rt.artifact import load_artifact

    name = "sine_steering_0.5hz_80kph"
    fc = load_artifact("hinf_modified_fc")
    lti = _lti_part(fc)
    assert lti.friction_compensation is None
    for key in "ABCD":
        assert np.array_equal(getattr(lti, key), getattr(fc, key))
    p = scale_friction(load_params(), 0.0)
    row = evaluate_point(fc, "nonlinear", p, (name,))
    with_fc = simulate(fc, FourMassPlant(p), name)
    plain = simulate(lti, FourMassPlant(p, friction=False), name)
    keep = with_fc["t_s"] >= 2.0
    want = float(np.max(np.abs(with_fc["torque_nm"][keep] - plain["torque_nm"][keep])))
    assert want > 1e-3
    assert row["discontinuity_nm"] == pytest.approx(want, rel=1e-12)


@pytest.fixture(scope="module")
def unstable_artifact(tmp_path_factory) -> Path:
    """u = -0.05 r - 5 y: positive feedback (the plant's static gain is negative), with
    limits out of reach recorded, so the loop runs away."""
    return write_artifact(tmp_path_factory.mktemp("art") / "unstable.json", name="unstable",
                          dt_s=1e-3, A=[], B=[], C=[], D=[[-0.05, -5.0, 0.0]],
                          design={"method": "test: unstable", "loop_limits": {
                              "torque_limit_nm": 1e9, "rate_limit_nm_per_s": 1e12}})


def test_a_diverged_run_is_unstable_in_every_figure_and_misses_its_targets(
        unstable_artifact) -> None:
    import math

    from controllers.friction_sweep import evaluate_point, sweep_table

    p = load_params()
    data = simulate(str(unstable_artifact), FourMassPlant(p), "step_1nm")
    assert data["t_s"].size < 601         # by hand: the run stopped early (diverged)
    man = ("step_1nm", "steer_step_20deg", "sine_steering_0.5hz_80kph")
    row = evaluate_point(str(unstable_artifact), "nonlinear", p, man)
    for key in ("step_1nm:overshoot_nm", "step_1nm:rise_time_s", "step_1nm:settling_time_s",
                "steer_step_20deg:peak_deviation_nm", "steer_step_20deg:recovery_time_s",
                "sine_steering_0.5hz_80kph:max_deviation_nm", "discontinuity_nm"):
        assert math.isnan(row[key]), key
    # the Table 2 figures are missed; the disturbance and steering ones have no target
    assert sorted(row["misses"]) == ["step_1nm:overshoot_nm", "step_1nm:rise_time_s",
                                     "step_1nm:settling_time_s"]
    assert row["passed"] is False
    line = sweep_table([dict(row, artifact="u", model="nonlinear", level=1.0)]).splitlines()[1]
    assert line.split()[3:6] == ["unstable"] * 3


@pytest.mark.slow
def test_each_row_is_the_model_and_the_parameter_set_it_names(pi_artifact) -> None:
    """Two models, one level, the given parameter set (half the nominal friction at 100 %):
    each row's figures are those of a run on the plant it names, made here directly."""
    from bench_sim.detailed import DetailedPlant

    p = scale_friction(load_params(), 0.5)
    got = friction_sweep([str(pi_artifact)], levels=(1.0,), models=("detailed", "nonlinear"),
                         params=p, manoeuvres=("step_1nm",))
    assert [(r["model"], r["level"]) for r in got] == [("detailed", 1.0), ("nonlinear", 1.0)]
    for row, plant in zip(got, (DetailedPlant(p), FourMassPlant(p)), strict=True):
        data = simulate(str(pi_artifact), plant, "step_1nm")
        for f in evaluate("step_1nm", data["t_s"], data["torque_ref_nm"], data["torque_nm"]):
            assert row[f"step_1nm:{f.name}"] == f.value, (row["model"], f.name)
    assert got[0]["step_1nm:overshoot_nm"] != got[1]["step_1nm:overshoot_nm"]


def _hand_rows() -> list[dict]:
    """Two models, the levels out of order, a distinct value in every column."""
    rows = []
    for model, base in (("detailed", 2.0), ("nonlinear", 1.0)):
        for level in (1.0, 0.0, 0.5):
            row = {"artifact": "a", "model": model, "level": level, "passed": level == 0.0,
                   "misses": [] if level == 0.0 else
                   ["step_1nm:settling_time_s", "sine_3hz:sine_max_deviation_nm"]}
            for i, key in enumerate(LABEL_KEYS.values()):
                row[key] = base + 0.01 * i + 0.1 * level
            rows.append(row)
    return rows


def test_every_cell_of_the_table_is_the_figure_its_column_names() -> None:
    from controllers.friction_sweep import sweep_table

    rows = _hand_rows()
    lines = sweep_table(rows, "markdown").splitlines()
    head = [c.strip() for c in lines[0].strip("|").split("|")]
    assert head == ["controller", "model", "friction %", *LABEL_KEYS, "Table 2"]
    for row, line in zip(rows, lines[2:], strict=True):
        cells = [c.strip() for c in line.strip("|").split("|")]
        assert cells[:3] == ["a", row["model"], f"{100 * row['level']:.0f}"]
        for label, key in LABEL_KEYS.items():
            want = f"{row[key]:.1f}" if key.endswith("_hz") else f"{row[key]:.3f}"
            assert cells[head.index(label)] == want, label
        assert cells[-1] == ("met" if row["level"] == 0.0 else
                             "miss: step_1nm settling_time_s, sine_3hz sine_max_deviation_nm")


def test_the_plot_draws_each_column_against_the_sorted_levels_per_model() -> None:
    import matplotlib.pyplot as plt

    from controllers.friction_sweep import sweep_figure

    rows = _hand_rows()
    fig = sweep_figure(rows)
    panels = fig.axes[:len(LABEL_KEYS)]
    assert [ax.get_title() for ax in panels] == list(LABEL_KEYS)
    assert all(ax.get_xlabel() == "friction [% of nominal]" for ax in panels)
    assert [ax.axison for ax in fig.axes[len(LABEL_KEYS):]] == [False] * 3  # 13 of 16 used
    # Table 2's targets (DESIGN.md) as dotted lines on their panels, none elsewhere
    targets = {"Omax Nm": 0.1, "tris s": 0.1, "tset s": 0.2, "0.2 Hz Nm": 0.2,
               "1 Hz Nm": 0.2, "3 Hz Nm": 0.2, "band Hz": 16.0}
    for ax, label in zip(panels, LABEL_KEYS, strict=True):
        lines = {line.get_label(): line for line in ax.get_lines()}
        for model, style, base in (("nonlinear", ("o", "-"), 1.0),
                                   ("detailed", ("s", "--"), 2.0)):
            line = lines[f"a ({model})"]
            assert (line.get_marker(), line.get_linestyle()) == style
            assert list(line.get_xdata()) == [0.0, 50.0, 100.0]
            i = list(LABEL_KEYS).index(label)
            assert list(line.get_ydata()) == pytest.approx(
                [base + 0.01 * i + 0.1 * lv for lv in (0.0, 0.5, 1.0)])
        if label in targets:
            assert list(lines["Table 2"].get_ydata()) == [targets[label]] * 2
        else:
            assert "Table 2" not in lines, label
    plt.close(fig)


def test_marks_at_one_point_are_nested_first_largest() -> None:
    import math

    import matplotlib.pyplot as plt

    from controllers.friction_sweep import sweep_figure

    key = "step_1nm:settling_time_s"
    rows = [{"artifact": name, "model": "nonlinear", "level": 1.0, "passed": False,
             "misses": [], key: math.inf} for name in ("a", "b", "c", "d", "e")]
    fig = sweep_figure(rows)
    ax = fig.axes[list(LABEL_KEYS).index("tset s")]
    marks = [line for line in ax.get_lines() if line.get_marker() == "^"]
    assert [m.get_markersize() for m in marks] == [11.0, 8.0, 5.0, 3.0, 3.0]
    colours = [line.get_color() for line in ax.get_lines()
               if line.get_label().endswith("(nonlinear)")]
    assert [m.get_color() for m in marks] == colours   # each in its series' colour
    plt.close(fig)


def test_the_bump_counts_a_negative_extreme() -> None:
    """lqg at nominal friction: the friction pulls the torque further below the friction-free
    loop's than above it (by hand: -min 0.16005 > max 0.15997 Nm), so the bump is -min."""
    import numpy as np

    from controllers.friction_sweep import evaluate_point

    name = "sine_steering_0.5hz_80kph"
    p = load_params()
    rough = simulate("lqg", FourMassPlant(p), name)
    free = simulate("lqg", FourMassPlant(p, friction=False), name)
    keep = rough["t_s"] >= 2.0
    d = rough["torque_nm"][keep] - free["torque_nm"][keep]
    assert -float(np.min(d)) > float(np.max(d)) * (1 + 1e-4)
    row = evaluate_point("lqg", "nonlinear", p, (name,))
    assert row["discontinuity_nm"] == pytest.approx(-float(np.min(d)), rel=1e-12)
