"""eps_rt.benchreport from hand-made rows: each figure in its column, each bound on its side.

Rows are built from given samples (LatencyStats of 1 us bins, PhaseResult.row), as the bench
makes them, so no phase runs here.
"""

from __future__ import annotations

from eps_rt.benchphase import PhaseResult
from eps_rt.benchreport import SIM_TARGETS, format_table, host_floor, target_line, targets_check
from eps_rt.timing import LatencyStats


def _stats(values_us: list[float]) -> LatencyStats:
    out = LatencyStats()
    for v in values_us:
        out.add(round(v * 1000))
    return out


def _cells(line: str) -> list[str]:
    """A table line's figures: the fields after the 28-character configuration column."""
    return line[28:].split()


def test_each_figure_of_the_table_is_in_its_own_column() -> None:
    """2000 cycles: p50 4 us, p99 41 us, p99.9 701 us (a bin's top edge) and max 900 us are
    four different figures, so a column showing another's figure is seen (before this test,
    p99 and p99.9, p50 and max, compute p50/p99, missed and cycles could swap unnoticed);
    steal is a percentage (0.24 is '24 %') and 0 log drops is '0', not the blank of 'not
    measured'."""
    late = _stats([3.2] * 1800 + [40.5] * 190 + [700.0] * 9 + [900.0])
    compute = _stats([20.3] * 1800 + [60.4] * 190 + [95.0] * 10)
    result = PhaseResult("service", late, missed=7, compute=compute, log_drops=0)
    result.steal, result.load = 0.24, 1.5
    row = result.row()
    assert (row["p50_us"], row["p99_us"], row["p999_us"], row["max_us"]) == (4.0, 41.0, 701.0,
                                                                             900.0)
    assert (row["compute_p50_us"], row["compute_p99_us"]) == (21.0, 61.0)
    lines = format_table([row]).splitlines()
    assert lines[0].split() == ["configuration", "cycles", "p50", "p99", "p99.9", "max",
                                "missed", "compute", "p50/p99", "log", "drops", "steal",
                                "load"]
    assert lines[2].startswith("eps-rt run, logging on ")
    assert _cells(lines[2]) == ["2000", "4", "41", "701", "900", "7", "21/61", "0", "24", "%",
                                "1.5"]
    # each figure's right edge under its heading's right edge
    for heading, cell in (("cycles", "2000"), ("p99.9", "701"), ("max", "900"),
                          ("missed", "7"), ("drops", "0"), ("steal", "%"), ("load", "1.5")):
        assert lines[0].index(heading) + len(heading) == lines[2].rindex(cell) + len(cell)


def test_a_figure_a_phase_did_not_measure_is_blank_in_the_table() -> None:
    """A C loop's row: no compute, no log, no steal or load read: those columns are blank,
    where a service row's 0 log drops reads 0."""
    row = PhaseResult("c", _stats([2.2] * 980 + [30.0] * 15 + [80.0] * 5), missed=0).row()
    line = format_table([row]).splitlines()[2]
    assert line.startswith("C clock_nanosleep loop ")
    assert _cells(line) == ["1000", "3", "31", "80", "80", "0"]
    drops = PhaseResult("service", _stats([2.2] * 1000), missed=0, log_drops=0).row()
    assert _cells(format_table([drops]).splitlines()[2]) == ["1000", "2", "2", "2", "2", "0",
                                                           "0"]


def test_a_c_loop_exactly_at_every_lateness_bound_sets_no_floor() -> None:
    """The targets are '<=': a C loop at p99 50 us, p99.9 500 us and 1 missed of 10000
    deadlines meets all three (as targets_check says), so the host is not said to miss
    them; one deadline more is over the ratio, and only that is named."""
    at = PhaseResult("c_rt", _stats([1.0] * 9890 + [49.5] * 99 + [500.0] * 10), missed=1).row()
    assert (at["p99_us"], at["p999_us"], at["missed_ratio"]) == (50.0, 500.0, 1e-4)
    assert all(met for _, _, met in targets_check(at).values())
    assert host_floor({"c_rt": at}) is None
    over = PhaseResult("c_rt", _stats([1.0] * 9890 + [49.5] * 99 + [500.0] * 10),
                       missed=2).row()
    line = host_floor({"c_rt": over})
    assert line is not None and "(missed deadlines 0.0002 > 0.0001):" in line
    assert "lateness" not in line.split(" misses too ")[1]


def test_the_simulators_line_names_the_send_lateness_not_the_services_wake_up() -> None:
    """The bench prints the peer's p99 with name='simulator's send lateness p99': the line
    must say that, not 'wake-up lateness p99' (the service's own measure)."""
    row = PhaseResult("sim", _stats([20.0] * 980 + [56.5] * 15 + [300.0] * 5), missed=0).row()
    (key, check), = targets_check(row, SIM_TARGETS).items()
    assert (key, check) == ("p99_us", (57.0, 200.0, True))
    assert target_line(key, *check, row, name="simulator's send lateness p99") == (
        "target simulator's send lateness p99: 57 us (target <= 200 us): met")


def test_the_host_floor_line_names_the_loops_settings_and_a_measured_zero_steal() -> None:
    """The line names the settings the C loop ran with when given, and no empty '()' when
    not; a steal measured at 0 reads '0 % steal' (the hypervisor took nothing: the floor is
    this host's own), only an unmeasured one is left out."""
    result = PhaseResult("c_rt", _stats([2.0] * 980 + [80.0] * 20), missed=0)
    result.steal = 0.0
    row = result.row()
    assert host_floor({"c_rt": row}) == (
        "host: the C loop with the service's real-time settings misses too (wake-up "
        "lateness p99 80 us > 50 us, 0 % steal): this machine sets the floor; judge the "
        "service on a quieter one")
    line = host_floor({"c_rt": row}, "SCHED_FIFO 80, CPU 1")
    assert line is not None and line.startswith(
        "host: the C loop with the service's real-time settings (SCHED_FIFO 80, CPU 1) "
        "misses too (")
    row["steal"] = None
    assert ", 0 % steal" not in (host_floor({"c_rt": row}) or "")


def test_a_missed_ratio_near_its_bound_never_reads_as_the_bound_itself() -> None:
    """3 missed of 29999 deadlines is over 1 in 10000 and 3 of 30001 is under; both were
    printed '(1 in 10000)' beside the bound's '1 in 10000', one MISSED and one met (a 60 s
    bench holds 60000 deadlines, so 6 of 59999 read so too). Where the whole number is the
    bound's, the line shows the decimals that tell which side it is on."""
    def line(missed: int, deadlines: int) -> str:
        row = PhaseResult("service", _stats([1.0] * (deadlines - missed)), missed=missed,
                          log_drops=0).row()
        return target_line("missed_ratio", *targets_check(row)["missed_ratio"], row)

    assert line(3, 29_999) == ("target missed deadlines: 3 of 29999 deadlines (1 in 9999.7) "
                               "(target <= 1 in 10000): MISSED")
    assert line(3, 30_001) == ("target missed deadlines: 3 of 30001 deadlines (1 in 10000.3) "
                               "(target <= 1 in 10000): met")
    assert line(2, 20_001) == ("target missed deadlines: 2 of 20001 deadlines (1 in 10000.5) "
                               "(target <= 1 in 10000): met")
    assert line(6, 59_999).endswith("(1 in 9999.8) (target <= 1 in 10000): MISSED")
    # exactly at the bound, and away from it, the whole number as before
    assert line(3, 30_000).endswith("(1 in 10000) (target <= 1 in 10000): met")
    assert line(1, 10_003).endswith("(1 in 10003) (target <= 1 in 10000): met")
    assert line(32, 5_032).endswith("(1 in 157) (target <= 1 in 10000): MISSED")


def test_a_c_loop_just_over_a_bound_does_not_read_as_the_bound() -> None:
    """host_floor printed 4 significant digits: a C loop at 3 missed of 29999 deadlines and
    a p99 of 50.001 us (its largest value, capping its bin) read 'p99 50 us > 50 us' and
    'missed deadlines 0.0001 > 0.0001'. It shows the digits that make the '>' true; 4 where
    they do (1200 us, 0.002991 in the test of the busy host)."""
    row = PhaseResult("c_rt", _stats([1.0] * 29_000 + [50.001] * 996), missed=3).row()
    assert (row["p99_us"], row["p999_us"], row["missed_ratio"]) == (50.001, 50.001,
                                                                    3 / 29_999)
    assert host_floor({"c_rt": row}) == (
        "host: the C loop with the service's real-time settings misses too (wake-up "
        "lateness p99 50.001 us > 50 us, missed deadlines 0.000100003 > 0.0001): this "
        "machine sets the floor; judge the service on a quieter one")


def test_a_figure_just_over_its_target_does_not_read_as_the_target() -> None:
    """The service's p99 of 50.3 us (the largest value, capping its bin) was printed '50 us
    (target <= 50 us): MISSED', and a compute p99 of 100.2 us '100 us (target <= 100 us):
    MISSED'. Where the whole number is the target's, the line shows the decimals that tell
    which side it is on; whole elsewhere, as before."""
    row = PhaseResult("service", _stats([5.0] * 9_850 + [50.3] * 150), missed=0, log_drops=0,
                      compute=_stats([20.0] * 9_850 + [100.2] * 150)).row()
    assert (row["p99_us"], row["p999_us"], row["compute_p99_us"]) == (50.3, 50.3, 100.2)
    checks = targets_check(row)
    assert target_line("p99_us", *checks["p99_us"], row) == (
        "target wake-up lateness p99: 50.3 us (target <= 50 us): MISSED")
    assert target_line("compute_p99_us", *checks["compute_p99_us"], row) == (
        "target per-cycle compute p99: 100.2 us (target <= 100 us): MISSED")
    assert target_line("p999_us", *checks["p999_us"], row) == (
        "target wake-up lateness p99.9: 50 us (target <= 500 us): met")
    at = PhaseResult("service", _stats([5.0] * 9_850 + [50.0] * 150), missed=0).row()
    assert target_line("p99_us", *targets_check(at)["p99_us"], at) == (
        "target wake-up lateness p99: 50 us (target <= 50 us): met")


# --------------------------------------------------------------------------------------
# The picture (plot_distributions): what each panel draws, read back from the Figure
# --------------------------------------------------------------------------------------

_FIGURES: list = []


def _keep(figure) -> None:
    """matplotlib's ``figure.hooks`` callable: each figure pyplot makes, kept to be read."""
    _FIGURES.append(figure)


def _drawn(results: list[PhaseResult], tmp_path, title: str = "bench t"):
    """The Figure plot_distributions drew (and wrote: the PNG exists)."""
    import matplotlib

    from eps_rt.benchreport import plot_distributions

    _FIGURES.clear()
    with matplotlib.rc_context({"figure.hooks": [f"{__name__}:_keep"]}):
        path = plot_distributions(results, str(tmp_path / "bench.png"), title)
    assert (tmp_path / "bench.png").stat().st_size > 0 and path == str(tmp_path / "bench.png")
    assert len(_FIGURES) == 1
    return _FIGURES[0]


def _curves(ax) -> list[tuple[str, list[float], list[float], str]]:
    """(label, x, y, colour) of each exceedance curve (a post step) of an axes."""
    from matplotlib.colors import to_hex

    return [(line.get_label(), list(line.get_xdata()), list(line.get_ydata()),
             to_hex(line.get_color())) for line in ax.get_lines()
            if line.get_drawstyle() == "steps-post"]


def _marks(ax) -> list[tuple[str, float, float]]:
    """(label, x, share) of each target mark (a triangle) of an axes."""
    return [(line.get_label(), float(line.get_xdata()[0]), float(line.get_ydata()[0]))
            for line in ax.get_lines() if line.get_marker() == "v"]


def _share(x_us: range, runs: list[tuple[int, float]]) -> list[float]:
    """The exceedance by hand: ``runs`` of (last bin x, share up to it)."""
    out = []
    for x in x_us:
        out.append(next(share for last, share in runs if x <= last))
    return out


def _bench_phases() -> list[PhaseResult]:
    # service: 90 cycles at 3 us, 9 at 40 us, one at 700 us late; compute 80 at 20, 20 at 60 us
    service = PhaseResult("service", _stats([3.2] * 90 + [40.5] * 9 + [700.0]), missed=3,
                          compute=_stats([20.3] * 80 + [60.4] * 20), log_drops=0)
    c = PhaseResult("c", _stats([1.5] * 50 + [10.2] * 50), missed=0)
    quiet = PhaseResult("sleep", _stats([0.4] * 10), missed=0)   # all below 1 us: no curve
    return [service, c, quiet]


def test_the_lateness_panel_draws_each_phases_exceedance_and_the_two_targets(tmp_path) -> None:
    """The picture's curves and marks against the phases given: a panel that drew another
    phase's histogram, the compute instead of the lateness, a target at the wrong share
    (p99.9 at 1 % was a surviving mutant) or lost a phase's missed count passed before."""
    figure = _drawn(_bench_phases(), tmp_path, "eps-rt bench, 1000 Hz")
    assert figure.get_suptitle() == "eps-rt bench, 1000 Hz"
    late = figure.axes[0]
    assert late.get_title() == "wake-up lateness"
    assert late.get_xlabel() == "lateness [us] (1 us bins)"
    assert late.get_ylabel() == "share of cycles at least x"
    assert (late.get_xscale(), late.get_yscale()) == ("log", "log")
    curves = _curves(late)
    assert [label for label, *_ in curves] == ["eps-rt run, logging on (3 missed)",
                                               "C clock_nanosleep loop"]
    (_, x0, y0, colour0), (_, x1, y1, colour1) = curves
    assert x0 == list(range(1, 701))
    assert y0 == _share(range(1, 701), [(3, 1.0), (40, 0.1), (700, 0.01)])
    assert x1 == list(range(1, 11)) and y1 == _share(range(1, 11), [(1, 1.0), (10, 0.5)])
    assert (colour0, colour1) == ("#1f77b4", "#ff7f0e")          # C0, C1: one per phase
    assert _marks(late) == [("target p99 <= 50 us", 50.0, 0.01),
                            ("target p99.9 <= 500 us", 500.0, 0.001)]
    dotted = sorted(float(line.get_xdata()[0]) for line in late.get_lines()
                    if line.get_linestyle() == ":")
    assert dotted == [50.0, 500.0]
    # the lowest share shown (a target's, 0.1 %) stays inside the axes, a third above the floor
    assert late.get_ylim() == (0.001 / 3, 1.5)
    legend = [text.get_text() for text in late.get_legend().get_texts()]
    assert legend == ["eps-rt run, logging on (3 missed)", "C clock_nanosleep loop",
                      "target p99 <= 50 us", "target p99.9 <= 500 us"]


def test_the_compute_panel_draws_only_the_phases_that_measured_compute(tmp_path) -> None:
    figure = _drawn(_bench_phases(), tmp_path)
    assert len(figure.axes) == 2
    compute = figure.axes[1]
    assert compute.get_title() == "per-cycle compute (eps-rt run)"
    assert compute.get_xlabel() == "compute [us] (1 us bins)"
    assert (compute.get_xscale(), compute.get_yscale()) == ("log", "log")
    # the service's compute histogram, labelled without the missed count (a lateness figure)
    ((label, x, y, _),) = _curves(compute)
    assert label == "eps-rt run, logging on"
    assert x == list(range(1, 61)) and y == _share(range(1, 61), [(20, 1.0), (60, 0.2)])
    assert _marks(compute) == [("target p99 <= 100 us", 100.0, 0.01)]
    assert compute.get_ylim() == (0.01 / 3, 1.5)


def test_without_compute_there_is_one_panel_and_the_sim_phase_names_its_lateness(
        tmp_path) -> None:
    sim = PhaseResult("sim", _stats([5.0] * 20 + [100.0] * 2), missed=0)
    c = PhaseResult("c", _stats([2.0] * 1000 + [3000.0]), missed=1)
    figure = _drawn([c, sim], tmp_path)
    assert len(figure.axes) == 1
    (late,) = figure.axes
    assert late.get_title() == "wake-up lateness (sim: send lateness)"
    curves = _curves(late)
    assert [label for label, *_ in curves] == ["C clock_nanosleep loop (1 missed)",
                                               "eps-sim run, send (peer)"]
    assert curves[0][1][-1] == 3000 and curves[0][2][-1] == 1 / 1001
    assert curves[1][1] == list(range(1, 101))
    assert curves[1][2] == _share(range(1, 101), [(5, 1.0), (100, 2 / 22)])
    # the floor follows the lowest curve where it lies below every target
    assert late.get_ylim() == ((1 / 1001) / 3, 1.5)
