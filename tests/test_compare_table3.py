"""controllers.compare's Table 3 on hand-made figures: each header over its own figure, the
Table 2 and goal rows, a mark per target; the plants it names; the Monte Carlo section."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from controllers.compare import Comparison, make_plant, table3, write_report
from eps_rt.evaluation import TABLE2, Figure


def _fig(manoeuvre: str, name: str, value: float) -> Figure:
    q = next((q for q in TABLE2 if (q.manoeuvre, q.figure) == (manoeuvre, name)), None)
    return Figure(manoeuvre, name, value, "", q, None if q is None else q.met_by(value))


def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip("|").split("|")]


def _comparison() -> Comparison:
    comp = Comparison()
    comp.orders["k"] = 7
    comp.figures[("k", "linear")] = [
        _fig("step_1nm", "overshoot_nm", 0.012), _fig("step_1nm", "rise_time_s", 0.034),
        _fig("step_1nm", "settling_time_s", 0.25), _fig("sine_0.2hz", "sine_max_deviation_nm",
                                                        0.021),
        _fig("sine_1hz", "sine_max_deviation_nm", 0.105),
        _fig("sine_3hz", "sine_max_deviation_nm", 0.664),
        _fig("frequency_response", "bandwidth_hz", 12.04),
        _fig("steer_step_20deg", "peak_deviation_nm", 0.41),
        _fig("steer_step_20deg", "recovery_time_s", 0.52),
        _fig("rack_force_500n", "peak_deviation_nm", 0.33),
        _fig("rack_force_500n", "recovery_time_s", 0.27),
        _fig("sine_steering_0.5hz_80kph", "max_deviation_nm", 0.066)]
    comp.figures[("k", "detailed")] = [_fig("step_1nm", "overshoot_nm", 0.5)]
    return comp


def test_each_table_3_column_is_its_header_s_figure_against_its_target() -> None:
    """A header over another figure's column (Omax over the rise time) or the Table 2 targets
    in the goal row would give a table whose every cell is right and which reads wrong; a
    settling time of 0.25 s against <= 0.200 and a 3 Hz sine of 0.664 are misses, marked so,
    and the detailed model's row is not the linear one's."""
    lines = table3(_comparison(), "linear").splitlines()
    assert _cells(lines[0]) == ["controller", "order", "Omax [Nm]", "tris [s]", "tset [s]",
                                "sine 0.2 Hz [Nm]", "sine 1 Hz [Nm]", "sine 3 Hz [Nm]",
                                "band [Hz]"]
    assert _cells(lines[2]) == ["Table 2 target", "-", "<= 0.100", "<= 0.100", "<= 0.200",
                                "<= 0.200", "<= 0.200", "<= 0.200", ">= 16.0"]
    assert _cells(lines[3]) == ["goal (issue)", "<= 10", "<= 0.030", "<= 0.033", "<= 0.050",
                                "<= 0.100", "<= 0.100", "<= 0.100", ">= 20.0"]
    assert _cells(lines[4]) == ["k", "7", "0.012 ok", "0.034 ok", "0.250 FAIL", "0.021 ok",
                                "0.105 ok", "0.664 FAIL", "12.0 FAIL"]
    assert len(lines) == 5
    detailed = table3(_comparison(), "detailed").splitlines()
    assert _cells(detailed[4]) == ["k", "7", "0.500 FAIL", "-", "-", "-", "-", "-", "-"]


def test_the_disturbance_table_reports_its_figures_without_marks() -> None:
    lines = table3(_comparison(), "linear", disturbances=True).splitlines()
    assert _cells(lines[0]) == ["controller", "order", "20 deg: peak [Nm]",
                                "20 deg: recovery [s]", "500 N: peak [Nm]",
                                "500 N: recovery [s]", "Fig. 12: max [Nm]"]
    assert [_cells(x) for x in lines[2:]] == [["k", "7", "0.410", "0.520", "0.330", "0.270",
                                               "0.066"]]


def test_the_models_are_the_ones_the_report_names(tmp_path: Path) -> None:
    """'nonlinear four-mass model (tanh friction, driver arm)', 'detailed model (friction and
    backlash on)': a plant without its friction or backlash would give Table 3 figures of
    another model under the same title."""
    from bench_sim.detailed import DetailedPlant
    from bench_sim.nonlinear import FourMassPlant
    from bench_sim.params import load_params

    p = load_params()
    nonlinear = make_plant("nonlinear", p, 1e-3)
    assert type(nonlinear) is FourMassPlant and nonlinear.friction is True
    detailed = make_plant("detailed", p, 1e-3)
    assert type(detailed) is DetailedPlant
    assert detailed.effects == {"friction": True, "backlash": True, "rack_torsion": True,
                                "bearing": True, "belt": True}


def test_the_monte_carlo_section_gives_the_samples_and_each_rate(tmp_path: Path) -> None:
    """20 samples: 15 stable, 12 of them meeting every target, the overshoot met by 14: the
    report says 20 samples and 75 %, 60 %, 70 % in the columns of those names."""
    from controllers.montecarlo import MonteCarloResult

    stable = np.arange(20) < 15
    passed = np.arange(20) < 12
    res = MonteCarloResult("k", 20, stable, passed, {"step_1nm.overshoot_nm": 0.7,
                                                     "frequency_response.bandwidth_hz": 0.65})
    text = write_report(Comparison(), [res], tmp_path, {}, "eps_default", "x").read_text()
    section = text[text.index("## Monte Carlo over production tolerances"):]
    assert section.splitlines()[2].startswith("20 samples, every mass, stiffness, damping")
    table = [line for line in section.splitlines() if line.startswith("| ")]
    assert _cells(table[0]) == ["controller", "samples", "stable", "all Table 2",
                                "step_1nm.overshoot_nm", "freq.bandwidth_hz"]
    assert _cells(table[1]) == ["k", "20", "75 %", "60 %", "70 %", "65 %"]


def test_the_report_has_a_table_3_for_each_model_compared_only(tmp_path: Path) -> None:
    # eps-design compare --models linear: no empty nonlinear or detailed tables under titles
    # that say they were measured
    comp = _comparison()
    del comp.figures[("k", "detailed")]
    text = write_report(comp, [], tmp_path, {}, "eps_default", "x").read_text()
    titles = [line for line in text.splitlines() if line.startswith("## Table 3")]
    assert titles == ["## Table 3: Linear four-mass model"]


def test_the_progress_counts_the_targets_met() -> None:
    """run_comparison's line per controller and model: the targets met out of those that
    have one; pid's step on the linear model meets the rise time (0.0925 s) and misses the
    overshoot (0.1309 Nm) and the settling time (0.4591 s): 1 of 3, not 3 of 3."""
    from bench_sim.params import load_params
    from controllers.compare import run_comparison
    from eps_rt.artifact import load_artifact

    lines: list[str] = []
    comp = run_comparison({"pid": load_artifact("pid")}, load_params(), models=("linear",),
                          manoeuvres=("step_1nm",), progress=lines.append)
    figs = comp.figures[("pid", "linear")]
    assert [(f.name, round(f.value, 4), f.passed) for f in figs] == [
        ("overshoot_nm", 0.1309, False), ("rise_time_s", 0.0925, True),
        ("settling_time_s", 0.4591, False)]
    assert lines == ["pid on linear: 1/3 Table 2 targets met"]


def test_a_bound_and_a_never_keep_their_words_beside_the_mark() -> None:
    # a band that reaches the frequency grid's top is a lower bound ('>= 40.0'), a step that
    # never settles 'never': with the mark beside them they read as such, not as '40.0 ok'
    q_band = next(q for q in TABLE2 if q.figure == "bandwidth_hz")
    comp = Comparison()
    comp.orders["j"] = 2
    comp.figures[("j", "linear")] = [
        _fig("step_1nm", "settling_time_s", float("inf")),
        Figure("frequency_response", "bandwidth_hz", 40.0, "Hz", q_band, True,
               note="reaches the top of the frequency grid")]
    cells = _cells(table3(comp, "linear").splitlines()[-1])
    assert cells == ["j", "2", "-", "-", "never FAIL", "-", "-", "-", ">= 40.0 ok"]
