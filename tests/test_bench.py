"""eps-rt bench building blocks: the C loop compiles and accounts for every deadline."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from eps_rt.bench import peer_result, wait_service
from eps_rt.benchhost import build_c_loop, c_loop, sleep_loop
from eps_rt.benchphase import BenchError, PhaseResult
from eps_rt.benchreport import SIM_TARGETS, format_table, host_floor, targets_check
from eps_rt.timing import LatencyStats


@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")
def test_c_loop_counts_every_deadline(tmp_path: Path) -> None:
    binary = build_c_loop(tmp_path)
    result = c_loop(binary, period_ns=1_000_000, duration_s=0.3, rt=None, cpu=-1)
    assert result.cycles + result.missed == 300            # run or missed, never lost
    # (before: p50_us >= 1.0, which the 1 us bins' upper edge makes true of any run)
    # a missed deadline means some cycle woke at least a period late
    assert result.missed == 0 or result.lateness.summary()["max_us"] >= 1000.0
    assert result.notes == []                               # nothing asked, nothing refused


@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")
def test_c_loop_misses_exactly_the_deadlines_its_lateness_covers(tmp_path: Path) -> None:
    """The C loop's own JSON: every cycle is in the histogram, and a cycle that woke L late
    skipped floor(L / period) deadlines, so the missed count follows from the histogram's
    1 us bins (floor(L/1 ms) = floor(bin/1000)); only the run's last cycle may have its skip
    cut at the end of the run, and the last bin (>= 20 ms) is bounded by max_ns."""
    import json
    import subprocess

    binary = build_c_loop(tmp_path)
    period_ns = 1_000_000
    out = subprocess.run([str(binary), str(period_ns), "0.3", "0", "-1", "0", "0"],
                         capture_output=True, text=True, timeout=60, check=True)
    data = json.loads(out.stdout)
    hist = {int(b): int(c) for b, c in data["hist"].items()}
    assert sum(hist.values()) == data["cycles"]
    assert data["cycles"] + data["missed"] == 300
    last_bin = 20_000
    max_skip = data["max_ns"] // period_ns
    covered = sum(c * (b * 1000 // period_ns) for b, c in hist.items() if b < last_bin)
    overflow = hist.get(last_bin, 0)
    assert covered + overflow * 20 - max_skip <= data["missed"] <= covered + overflow * max_skip
    assert max(hist) * 1000 <= data["max_ns"] < (max(hist) + 1) * 1000 or overflow


def test_sleep_loop_counts_every_deadline() -> None:
    result = sleep_loop(period_ns=2_000_000, duration_s=0.2)
    assert result.cycles + result.missed == 100


def test_table_and_targets() -> None:
    stats = LatencyStats()
    for v in [1_000] * 990 + [80_000] * 10:                 # 1 us, and 1 % at 80 us
        stats.add(v)
    row = PhaseResult("service", stats, missed=1, compute=stats, log_drops=0).row()
    # p99.9 in the top bin: its upper edge 81 us lies above every value, the max 80 us bounds it
    assert row["p99_us"] == 2.0 and row["p999_us"] == 80.0 and row["missed_ratio"] == 1 / 1001
    checks = targets_check(row)
    assert checks["p99_us"] == (2.0, 50.0, True)
    assert checks["missed_ratio"][2] is False              # 1e-3 > 1e-4
    assert "eps-rt run, logging on" in format_table([row])


def test_host_floor_names_what_the_c_loop_itself_misses() -> None:
    def phase(name: str, late_us: list[float], missed: int) -> dict:
        stats = LatencyStats()
        for v in late_us:
            stats.add(round(v * 1000))
        result = PhaseResult(name, stats, missed=missed)
        result.steal = 0.24
        return result.row()

    quiet = phase("c_rt", [2.0] * 1000, 0)
    assert host_floor({"c_rt": quiet}) is None
    assert host_floor({}) is None                          # no C phase run: nothing to say
    busy = phase("c_rt", [2.0] * 980 + [1200.0] * 20, 3)   # p99 1.2 ms, 3 of 1003 missed
    line = host_floor({"c_rt": busy})
    # p99 in the top bin: bounded by the largest value, 1200 us
    assert line is not None and "wake-up lateness p99 1200 us > 50 us" in line
    assert "24 % steal" in line
    assert "missed deadlines 0.002991 > 0.0001" in line and "p99.9 1200 us > 500 us" in line


def test_the_simulators_send_lateness_is_a_row_with_its_own_target() -> None:
    # a hand-made eps-sim --summary-json: 990 sends returned within 56 us, 10 at 300 us
    summary = {"mode": "realtime", "overruns": 2, "commands_valid": 1000,
               "wake_lateness_us": {"p99_us": 3.0},
               "send_lateness_us": {"p99_us": 57.0, "max_us": 300.4},
               "send_lateness_histogram_us": {"56": 990, "300": 10}}
    result = peer_result(summary)
    assert result is not None and result.name == "sim"
    row = result.row()
    assert (row["cycles"], row["missed"]) == (1000, 2)
    # p99.9 in the top bin (300 us): no higher than the largest send, 300.4 us
    assert (row["p99_us"], row["p999_us"], row["max_us"]) == (57.0, 300.4, 300.4)
    assert targets_check(row, SIM_TARGETS) == {"p99_us": (57.0, 200.0, True)}
    assert "eps-sim run, send (peer)" in format_table([row])
    assert peer_result({"mode": "lockstep", "overruns": 0}) is None   # no wall clock: no row


@pytest.mark.parametrize(("argv", "needle"), [
    (["-i", "virtual", "-c", "x"], "virtual bus does not cross processes"),
    (["-i", "udp_multicast", "-c", "239.0.0.1"], "its own network namespace"),
    (["-i", "socketcan"], "-i/--interface and -c/--channel together"),
    (["-c", "vcan0"], "-i/--interface and -c/--channel together"),
])
def test_bench_refuses_a_bus_its_closed_loop_cannot_use(argv, needle, capsys) -> None:
    from eps_rt.cli import main

    assert main(["bench", *argv, "--duration", "1", "--plot", ""]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and needle in err[0]


def test_direct_bus_passes_its_interface_to_both_processes(tmp_path: Path) -> None:
    from eps_rt.bench import _peer_command
    from eps_rt.benchbus import DirectBus, bus_args

    place = DirectBus("socketcan", "can1")
    bus = bus_args(place)
    assert bus == ["-i", "socketcan", "-c", "can1"]
    cmd, _ = _peer_command("scripted", 1.0, 0, tmp_path / "s.json", bus)
    assert place.command(cmd) == cmd                  # no namespace around it
    assert cmd[cmd.index("-i") + 1] == "socketcan" and cmd[cmd.index("-c") + 1] == "can1"


def test_bench_refuses_a_bad_run_config_before_any_phase(tmp_path: Path, capsys) -> None:
    """A bench PC's config with a bad key is refused at once, not by the first phase's
    service after the peer has started."""
    from eps_rt.cli import main

    bad = tmp_path / "pc.toml"
    bad.write_text("[rt]\nspin_us = -5\n")
    assert main(["bench", "--config", str(bad), "--duration", "1", "--plot", ""]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "spin_us" in err[0], err
    assert not any(line.startswith("bench:") for line in err)      # no phase started


def test_a_service_that_does_not_end_is_a_bench_error_not_a_hang() -> None:
    proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        with pytest.raises(BenchError, match="did not end 1 s after its start"):
            wait_service(proc, duration_s=0.5, limit_s=1.0)
        assert proc.poll() is None           # the caller stops it, as service_phase does
    finally:
        proc.kill()
        proc.wait()


def test_a_service_that_ends_returns_with_progress_reported() -> None:
    seen: list[float] = []
    proc = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(5.6)"])
    wait_service(proc, duration_s=5.0, limit_s=60.0, progress=seen.append)
    assert proc.returncode == 0
    assert len(seen) == 1 and 0.6 < seen[0] <= 1.0     # one report at 5 s of 5 + 2 s


@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")
def test_c_loop_reports_progress_while_it_runs(tmp_path: Path) -> None:
    binary = build_c_loop(tmp_path)
    seen: list[float] = []
    result = c_loop(binary, period_ns=1_000_000, duration_s=1.0, rt=None, cpu=-1,
                    progress=seen.append, report_every_s=0.3)
    assert result.cycles + result.missed == 1000
    assert len(seen) >= 2 and all(0.0 < f <= 1.0 for f in seen)
    assert seen == sorted(seen)


def _row(name: str, late_us: list[float], missed: int = 0, log_drops: int | None = None,
         compute_us: list[float] | None = None) -> dict:
    def stats(values: list[float]) -> LatencyStats:
        out = LatencyStats()
        for v in values:
            out.add(round(v * 1000))
        return out

    return PhaseResult(name, stats(late_us), missed=missed, log_drops=log_drops,
                       compute=None if compute_us is None else stats(compute_us)).row()


def test_each_target_line_names_what_it_measures_with_value_and_unit() -> None:
    from eps_rt.benchreport import target_line

    # 5000 cycles: 1 % woke 642.5 us late (p99 642.5 us, the largest value, printed 642), 32
    # deadlines missed; every compute 80.2 us (p99 80.2, printed 80)
    row = _row("service", [0.5] * 4949 + [642.5] * 51, missed=32, log_drops=0,
               compute_us=[80.2] * 5000)
    checks = targets_check(row)
    lines = [target_line(k, *v, row) for k, v in checks.items()]
    assert lines == [
        "target wake-up lateness p99: 642 us (target <= 50 us): MISSED",
        "target wake-up lateness p99.9: 642 us (target <= 500 us): MISSED",
        "target missed deadlines: 32 of 5032 deadlines (1 in 157) (target <= 1 in 10000): "
        "MISSED",
        "target per-cycle compute p99: 80 us (target <= 100 us): met",
        "target log records dropped: 0 (target <= 0): met",
    ]


def test_a_missed_ratio_at_its_bound_reads_which_side_it_is_on() -> None:
    """1 missed of 10003 is met and 1 of 9999 is not; as decimals both printed 0.0001 beside
    the target's 0.0001 (seen in a bench run)."""
    from eps_rt.benchreport import target_line

    lines = []
    for cycles in (10_002, 9_998):
        row = _row("service", [1.0] * cycles, missed=1, log_drops=0)
        lines.append(target_line("missed_ratio", *targets_check(row)["missed_ratio"], row))
    assert lines == [
        "target missed deadlines: 1 of 10003 deadlines (1 in 10003) (target <= 1 in 10000): met",
        "target missed deadlines: 1 of 9999 deadlines (1 in 9999) (target <= 1 in 10000): "
        "MISSED"]
    row = _row("service", [1.0] * 500, log_drops=0)
    assert target_line("missed_ratio", *targets_check(row)["missed_ratio"], row) == (
        "target missed deadlines: 0 of 500 deadlines (target <= 1 in 10000): met")


def test_the_verdict_is_the_exit_status_a_ci_job_reads() -> None:
    from eps_rt.benchreport import EXIT_MET, EXIT_MISSED, verdict

    good = _row("service", [1.0] * 10_000, log_drops=0, compute_us=[40.0] * 10_000)
    late = _row("service", [1.0] * 9_800 + [60.0] * 200, log_drops=0,
                compute_us=[40.0] * 10_000)
    for row, status, line in [
        (good, EXIT_MET, "verdict: this PC holds 1000 Hz: every target met"),
        (late, EXIT_MISSED, "verdict: this PC does not hold 1000 Hz: 1 of 5 targets missed "
                            "(wake-up lateness p99)"),
    ]:
        results = {"rate_hz": 1000.0, "targets": targets_check(row)}
        assert verdict(results) == (status, line)
    assert EXIT_MISSED == 3                 # as report --check and hil say for a missed target
    # no service phase (the C loops alone): nothing judged, and the line says so
    assert verdict({"rate_hz": 1000.0, "targets": {}}) == (
        EXIT_MET, "verdict: nothing judged (the targets are the service phase's, which did "
                  "not run)")


def test_bench_prints_its_verdict_last_and_exits_with_it(capsys, tmp_path: Path) -> None:
    from eps_rt.cli import main

    status = main(["bench", "--phases", "sleep", "--duration", "0.1", "--plot", ""])
    out = capsys.readouterr().out.strip().splitlines()
    assert status == 0 and out[-1].startswith("verdict: nothing judged")


def test_baseline_phases_at_another_rate_need_no_controller(capsys) -> None:
    """The time.sleep and C phases run no controller: at 1250 Hz the 1 ms DEFAULT artifact
    does not stop them (it was refused on its dt before any phase ran)."""
    from eps_rt.cli import main

    status = main(["bench", "--phases", "sleep", "--rate", "1250", "--duration", "0.1",
                   "--plot", ""])
    captured = capsys.readouterr()
    assert status == 0, captured.err
    assert "1250 Hz" in captured.out.splitlines()[0]
    assert captured.out.strip().splitlines()[-1].startswith("verdict: nothing judged")


@pytest.mark.parametrize(("argv", "needle"), [
    # before: the phases ran, then matplotlib's ValueError reached the user as a traceback
    (["--plot", "bench.txt"], "--plot {tmp}/bench.txt: must end in .png"),
    # before: every phase ran 0 cycles and the table and the targets read nan
    (["--duration", "0.05"], "--duration 0.05: a phase needs at least 100 cycles for a p99 "
                             "(0.1 s at 1000 Hz)"),
    # before: a PI stood in for the misspelt controller and the bench exited 0
    (["--controller", "hinf_modifed"], "no controller artifact 'hinf_modifed'"),
])
def test_bench_refuses_before_any_phase(argv, needle, capsys, tmp_path: Path,
                                        monkeypatch) -> None:
    from eps_rt.cli import main

    monkeypatch.chdir(tmp_path)
    argv = [a.replace("bench.txt", str(tmp_path / "bench.txt")) for a in argv]
    assert main(["bench", "--phases", "sleep", "--duration", "0.1", *argv]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err
    assert needle.format(tmp=tmp_path) in err[0]
    assert list(tmp_path.iterdir()) == []                  # no plot, nothing else written


def test_exceedance_agrees_with_the_tables_percentiles() -> None:
    """The plot's curve and the table's percentiles come from the same bins: pq <= x exactly
    where the share of cycles at least x is <= 1 - q/100, so a target mark (x, 1 - q/100)
    above the curve is a met target."""
    from fractions import Fraction

    from eps_rt.plots import exceedance

    counts = np.zeros(101, dtype=np.int64)
    counts[0], counts[3], counts[80] = 985, 5, 10         # 1000 values: 0.x, 3.x, 80.x us
    x_us, share = exceedance(counts)
    assert x_us[0] == 1.0 and x_us[-1] == 80.0
    assert share[x_us == 1.0] == 0.015 and share[x_us == 4.0] == 0.010
    assert share[x_us == 80.0] == 0.010
    rng = np.random.default_rng(7)
    stats = LatencyStats(max_us=2000)
    for v in rng.lognormal(3.0, 1.2, 20_000):
        stats.add(round(v * 1000))
    x_us, share = exceedance(stats.counts)
    n = stats.n
    for q in (50.0, 99.0, 99.9):
        p = stats.percentile_us(q)
        # values at least x, against n (1 - q/100) exactly: 1 - 99.9/100 in doubles is
        # 0.00099999999999989, below the 20 of 20,000 values that p99.9 leaves above it
        beyond = n * (1 - Fraction(str(q)) / 100)
        assert round(share[x_us == p][0] * n) <= beyond < round(share[x_us == p - 1][0] * n)
    assert [a.size for a in exceedance(np.array([7, 0, 0]))] == [0, 0]  # all < 1 us


def test_the_picture_has_a_compute_panel_where_a_phase_measured_compute(tmp_path: Path) -> None:
    import matplotlib.image

    from eps_rt.benchreport import plot_distributions

    stats = LatencyStats()
    for v in (1_000, 2_000, 70_000):
        stats.add(v)
    service = PhaseResult("service", stats, missed=1, compute=stats, log_drops=0)
    c = PhaseResult("c", stats, missed=0)
    widths = []
    for phases, name in (([service, c], "both.png"), ([c], "c.png")):
        image = matplotlib.image.imread(plot_distributions(phases, str(tmp_path / name), "t"))
        widths.append(image.shape[1])
    assert widths[0] == 2 * widths[1]                       # two panels, then one


def test_the_c_loops_run_on_the_cpu_the_service_phases_pin_to(tmp_path: Path,
                                                              monkeypatch) -> None:
    """A bench PC's config that names the loop's CPU (an isolated one, say) moves the C loops
    there too; before, they ran on the last allowed CPU whatever the service used."""
    import os

    from eps_rt.bench import c_loop_cpu

    monkeypatch.delenv("EPS_RT_RT_CPU", raising=False)
    allowed = sorted(os.sched_getaffinity(0))
    assert c_loop_cpu(None) == allowed[-1]                    # the service's default, -1
    pinned = tmp_path / "pc.toml"
    pinned.write_text(f"[rt]\ncpu = {allowed[0]}\n")
    assert c_loop_cpu(str(pinned)) == allowed[0]
    free = tmp_path / "free.toml"
    free.write_text("[rt]\ncpu = -2\n")
    assert c_loop_cpu(str(free)) == -1                        # the service does not pin
    monkeypatch.setenv("EPS_RT_RT_CPU", "-2")                 # the service sees it too
    assert c_loop_cpu(str(pinned)) == -1


def test_the_c_loops_follow_the_environment_without_a_config(tmp_path: Path,
                                                             monkeypatch) -> None:
    """Without --config the service phases still read EPS_RT_RT_CPU and $EPS_RT_CONFIG (they
    inherit the bench's environment): the C loops must follow them. Before, no --config gave
    the last allowed CPU whatever the environment said (allowed[-1], not allowed[0])."""
    import os

    from eps_rt.bench import c_loop_cpu

    allowed = sorted(os.sched_getaffinity(0))
    monkeypatch.delenv("EPS_RT_CONFIG", raising=False)
    monkeypatch.setenv("EPS_RT_RT_CPU", str(allowed[0]))
    assert c_loop_cpu(None) == allowed[0]
    monkeypatch.setenv("EPS_RT_RT_CPU", "-2")
    assert c_loop_cpu(None) == -1
    monkeypatch.delenv("EPS_RT_RT_CPU")
    pinned = tmp_path / "pc.toml"
    pinned.write_text(f"[rt]\ncpu = {allowed[0]}\n")
    monkeypatch.setenv("EPS_RT_CONFIG", str(pinned))
    assert c_loop_cpu(None) == allowed[0]


def test_the_c_loop_cpu_reads_the_config_at_the_benchs_rate(tmp_path: Path,
                                                           monkeypatch) -> None:
    """The service phases run at --rate and check the config there: a 600 us spin is valid
    at 500 Hz (half the period is 1000 us), so the C loops' CPU must be read at that rate
    too. Before, the config was checked at the default 1000 Hz and refused (ConfigError)
    after eps-rt bench had accepted it at its rate."""
    import os

    from eps_rt.bench import c_loop_cpu

    monkeypatch.delenv("EPS_RT_RT_CPU", raising=False)
    monkeypatch.delenv("EPS_RT_CONFIG", raising=False)
    allowed = sorted(os.sched_getaffinity(0))
    pc = tmp_path / "pc.toml"
    pc.write_text(f"[rt]\ncpu = {allowed[0]}\nspin_us = 600\n")
    assert c_loop_cpu(str(pc), 500.0) == allowed[0]


def test_the_help_states_the_targets_the_verdict_judges(capsys) -> None:
    from eps_rt.benchreport import EXIT_MISSED, TARGETS
    from eps_rt.cli import main

    with pytest.raises(SystemExit):
        main(["bench", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert f"wake-up lateness p99 <= {TARGETS['p99_us']:g} us" in text
    assert f"p99.9 <= {TARGETS['p999_us']:g} us" in text
    import re

    ratio = re.search(r"missed deadlines <= ([0-9.e-]+),", text)
    assert ratio is not None and float(ratio.group(1)) == TARGETS["missed_ratio"]
    assert f"per-cycle compute p99 <= {TARGETS['compute_p99_us']:g} us" in text
    assert "no log record dropped" in text and TARGETS["log_drops"] == 0
    assert f"{EXIT_MISSED} a target missed" in text


@pytest.mark.parametrize(("argv", "refused"), [
    (["-i", "socketcan", "-c", "can0"], True),
    (["-i", "pcan", "-c", "PCAN_USBBUS1"], True),
    (["-i", "socketcan", "-c", "can0", "--real-bus"], False),
    (["-i", "socketcan", "-c", "vcan0"], False),
    ([], False),
])
def test_a_bus_that_may_hold_the_ecu_needs_real_bus(argv, refused, capsys) -> None:
    """Before, 'eps-rt bench -i socketcan -c can0' on an adapter wired to the EPS ECU sent it
    minutes of motor-torque commands with ControlActive=1 (the help only advised against it)."""
    from eps_rt.cli import main

    status = main(["bench", *argv, "--phases", "sleep", "--duration", "0.1", "--plot", ""])
    err = capsys.readouterr().err.strip().splitlines()
    if refused:
        assert status == 1 and len(err) == 1, err
        assert err[0].startswith(f"error: -i {argv[1]} -c {argv[3]}: may be a real CAN bus")
        assert err[0].endswith("add --real-bus")
    else:
        assert status == 0, err


def test_a_peer_that_died_stops_the_phase_with_its_last_words(tmp_path: Path) -> None:
    from eps_rt.bench import check_peer_alive

    err = tmp_path / "peer.stderr"
    with err.open("w") as out:
        proc = subprocess.Popen([sys.executable, "-c", "import sys; sys.stderr.write("
                                 "'starting\\nerror: cannot open the CAN bus\\n'); sys.exit(1)"],
                                stderr=out)
    proc.wait()
    with pytest.raises(BenchError) as info:
        check_peer_alive(proc, "eps-sim run (nonlinear plant)", err)
    assert str(info.value) == ("the peer (eps-sim run (nonlinear plant)) exited (1) before "
                               "eps-rt run started: error: cannot open the CAN bus")
    alive = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        check_peer_alive(alive, "scripted peer", err)            # running: no error
    finally:
        alive.kill()
        alive.wait()
    # killed mid-phase (the state the phase checks after eps-rt run ends)
    with pytest.raises(BenchError) as info:
        check_peer_alive(alive, "scripted peer", err, when="during the service phase")
    assert str(info.value) == ("the peer (scripted peer) exited (-9) during the service "
                               "phase: error: cannot open the CAN bus")


def test_a_loop_that_never_closed_is_no_result(tmp_path: Path) -> None:
    """Without a single valid sensor frame the service idled in INIT: its lateness and
    compute are an idle loop's, and on a fast PC every target would read met (exit 0)."""
    from eps_rt.bench import check_loop_closed

    err = tmp_path / "peer.stderr"
    err.write_text("eps-sim: step 1 ...\nModuleNotFoundError: No module named 'numba'\n")
    idle = {"rx": {"EPS_TorqueSensor": {"valid": 0, "rejected": 0}}}
    with pytest.raises(BenchError, match=r"^service: no valid EPS_TorqueSensor frame reached "
                                         r"eps-rt run, so the loop never closed .*No module "
                                         r"named 'numba'\)$"):
        check_loop_closed("service", idle, "eps-sim run", err)
    check_loop_closed("service", {"rx": {"EPS_TorqueSensor": {"valid": 9983}}}, "x", err)


def test_a_measure_a_phase_did_not_take_is_not_judged() -> None:
    """A row without compute or log figures (None: not measured) has only its lateness
    targets judged; counting the missing ones as 0, i.e. met, made an unmeasured compute
    or log a 'met' line and a passing verdict."""
    from eps_rt.benchreport import verdict

    row = _row("service", [1.0] * 10_000)
    checks = targets_check(row)
    assert set(checks) == {"p99_us", "p999_us", "missed_ratio"}
    status, line = verdict({"rate_hz": 1000.0, "targets": checks})
    assert (status, line) == (0, "verdict: this PC holds 1000 Hz: every target met")
    late = _row("service", [1.0] * 9_000 + [600.0] * 1_000, log_drops=3)
    assert {k: v[2] for k, v in targets_check(late).items()} == {
        "p99_us": False, "p999_us": False, "missed_ratio": True, "log_drops": False}


def test_the_compute_target_is_judged_on_the_99th_percentile() -> None:
    """95 % of cycles compute in 10 us, 5 % in 200 us: p99 is 200 us (its bin's top 201 us,
    bounded by the largest value), over the 100 us target; p90 (10 us) would have met it."""
    row = _row("service", [1.0] * 1000, log_drops=0, compute_us=[10.0] * 950 + [200.0] * 50)
    assert row["compute_p50_us"] == 11.0 and row["compute_p99_us"] == 200.0
    assert targets_check(row)["compute_p99_us"] == (200.0, 100.0, False)


def test_a_peer_summary_with_half_the_send_figures_gives_no_row() -> None:
    """A simulator summary with send_lateness_us but no histogram (or the other way round)
    cannot make a row: None, as for a lockstep run, not a KeyError mid-bench."""
    base = {"overruns": 0, "wake_lateness_us": {"p99_us": 3.0}}
    assert peer_result({**base, "send_lateness_us": {"p99_us": 5.0, "max_us": 9.0}}) is None
    assert peer_result({**base, "send_lateness_histogram_us": {"5": 10}}) is None


@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")
def test_the_c_loops_maximum_is_in_microseconds_inside_its_top_bin(tmp_path: Path) -> None:
    """The C loop reports max_ns; the row's max [us] lies in the highest 1 us bin the loop
    filled (it read 1000 times too large when taken as us)."""
    binary = build_c_loop(tmp_path)
    result = c_loop(binary, period_ns=1_000_000, duration_s=0.2, rt=None, cpu=-1)
    top = max(b for b, c in enumerate(result.lateness.counts) if c)
    row = result.row()
    assert top <= row["max_us"] < top + 1 or top == len(result.lateness.counts) - 1
    assert row["max_us"] <= 0.2e6 + 1e3                     # no wake-up later than the run


def test_steal_is_the_eighth_field_of_proc_stat() -> None:
    """/proc/stat's cpu line: user nice system idle iowait irq softirq steal. 10 jiffies of
    steal in 105 (softirq, the seventh field, is 5 here and must not be read)."""
    from eps_rt.benchhost import steal_fraction

    before = [100, 0, 50, 1000, 0, 0, 0, 0]
    after = [130, 0, 60, 1050, 0, 0, 5, 10]
    assert steal_fraction(before, after) == pytest.approx(10 / 105)
    assert steal_fraction(before, before) is None and steal_fraction([], after) is None


def test_cpu_times_reads_the_eight_counters_of_proc_stat() -> None:
    """This machine's /proc/stat: the first line's 8 counters after the 'cpu' label
    (reading the label too made every cpu_times() empty and every phase's steal unknown)."""
    from eps_rt.benchhost import cpu_times

    with open("/proc/stat") as f:
        first = f.readline().split()
    assert first[0] == "cpu"
    times = cpu_times()
    assert len(times) == 8 and all(v >= 0 for v in times) and times[3] > 0     # idle


def _c_loops_in(folder: Path) -> list[int]:
    """Pids of the C loops running from a bench temp folder under ``folder``."""
    pids = []
    for entry in Path("/proc").iterdir():
        try:
            program = (entry / "cmdline").read_bytes().split(b"\0")[0].decode()
        except (OSError, UnicodeDecodeError):
            continue
        if entry.name.isdigit() and program.startswith(f"{folder}/") and \
                program.endswith("/cloop"):
            pids.append(int(entry.name))
    return pids


@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")
@pytest.mark.parametrize(("name", "status"), [("SIGTERM", 143), ("SIGHUP", 129)])
def test_a_bench_stopped_by_sigterm_stops_its_phase_and_removes_its_files(
        tmp_path: Path, name: str, status: int) -> None:
    """`timeout 600 eps-rt bench`, a CI job cancelled, `kill PID`: SIGTERM; the ssh session
    of the bench PC dropped: SIGHUP. Before, Python's default action ended the bench at once,
    with no clean-up: the C loop (and in a service phase the peer, eps-rt run sending torque
    commands, and the network namespace) ran on without it, and its temp folder stayed. Now
    the phase is stopped as on Ctrl-C, the folder removed, one line said and 128 + the
    signal's number returned."""
    import os
    import signal
    import time

    proc = subprocess.Popen([sys.executable, "-m", "eps_rt.cli", "bench", "--phases", "c",
                             "--duration", "600", "--plot", ""],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "TMPDIR": str(tmp_path)})
    try:
        give_up = time.monotonic() + 120
        while not _c_loops_in(tmp_path):      # the C loop runs from the temp folder
            assert proc.poll() is None and time.monotonic() < give_up, proc.communicate()
            time.sleep(0.1)
        proc.send_signal(getattr(signal, name))
        out, err = proc.communicate(timeout=60)
        assert proc.returncode == status, err
        assert err.strip().splitlines()[-1] == (
            f"error: stopped by {name} before the bench ended: no result (the phase's "
            f"processes were stopped and its files removed)")
        assert out == ""
        assert _c_loops_in(tmp_path) == []
        assert list(tmp_path.iterdir()) == []
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        for pid in _c_loops_in(tmp_path):     # before the fix: the orphaned C loop
            os.kill(pid, signal.SIGKILL)


@pytest.mark.netns
def test_the_logging_off_phase_logs_nothing_whatever_the_config_says(netns, tmp_path: Path,
                                                                      monkeypatch) -> None:
    """A bench PC's run config (or EPS_RT_SERVICE_LOG) that names a log file: before, the
    'logging off' phase passed no --log, so the file's service.log won and that phase logged
    too (its compute line showed the log hand-off, and an MCAP file appeared where the config
    said): the ratio logging on over off compared two logging runs."""
    from eps_rt.bench import service_phase

    config = tmp_path / "pc.toml"
    config.write_text(f'[service]\nlog = "{tmp_path}/from-file-{{time}}.mcap"\n')
    monkeypatch.setenv("EPS_RT_SERVICE_LOG", str(tmp_path / "from-env.mcap"))
    workdir = tmp_path / "work"
    workdir.mkdir()
    result = service_phase(netns, controller="default", duration_s=0.5, rate_hz=1000.0,
                           log=False, peer="scripted", workdir=workdir, peer_priority=0,
                           config=str(config))
    assert result.log_drops is None and result.cycles >= 500
    assert sorted(p.name for p in tmp_path.glob("*.mcap")) == []
    assert not list(workdir.glob("*.mcap"))
    phases = next(n for n in result.notes if n.startswith("compute mean per cycle"))
    assert ", log 0.0, " in phases, phases


def test_the_help_states_the_status_of_a_malformed_command_line(capsys) -> None:
    """argparse refuses '--duration abc' with 2, which the help did not list (only 0, 3, 1,
    130): a CI job gating on 'exit 1 = bad input' took it for something else."""
    from eps_rt.cli import main

    with pytest.raises(SystemExit) as refused:
        main(["bench", "--duration", "abc"])
    assert refused.value.code == 2
    capsys.readouterr()
    with pytest.raises(SystemExit):
        main(["bench", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "2 a malformed command line" in text


@pytest.mark.parametrize(("words", "error"), [
    (["--duration", "abc", "--json"], "argument --duration: invalid float value: 'abc'"),
    (["--js", "--peer", "ecu"],
     "argument --peer: invalid choice: 'ecu' (choose from 'auto', 'sim', 'scripted')"),
    (["--json", "--phases"], "argument --phases: expected one argument"),
    (["--json", "--durations", "5"], "unrecognized arguments: --durations 5"),
])
def test_a_json_bench_with_a_malformed_command_line_prints_its_json_too(
        capsys, words: list[str], error: str) -> None:
    """`eps-rt bench --json` in CI with a malformed command line: argparse exited 2 before
    the bench ran and stdout was empty, so the job's json.loads failed on '' (the gap the
    last closing note named). Now stdout carries {exit_status: 2, error: argparse's line},
    and stderr argparse's usage and 'eps-rt bench: error: ...' as without --json."""
    import json

    from eps_rt.cli import main

    with pytest.raises(SystemExit) as refused:
        main(["bench", *words])
    assert refused.value.code == 2
    captured = capsys.readouterr()
    assert json.loads(captured.out) == {"exit_status": 2, "error": error}
    lines = captured.err.strip().splitlines()
    assert lines[0].startswith("usage: eps-rt bench ")
    assert lines[-1] == f"eps-rt bench: error: {error}"
    with pytest.raises(SystemExit) as refused:           # without --json: stdout stays empty
        main(["bench", *(w for w in words if w not in ("--json", "--js"))])
    assert refused.value.code == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.strip().splitlines()[-1] == f"eps-rt bench: error: {error}"


@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")
def test_a_bench_started_with_sighup_ignored_runs_through_a_hang_up(tmp_path: Path) -> None:
    """`nohup eps-rt bench ...` over ssh: SIGHUP was ignored on purpose, and the bench's
    own SIGHUP handler must not undo that; the phase runs to its end and the verdict comes."""
    import os
    import signal
    import time

    proc = subprocess.Popen([sys.executable, "-m", "eps_rt.cli", "bench", "--phases", "c",
                             "--duration", "2", "--plot", ""],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "TMPDIR": str(tmp_path)},
                            preexec_fn=lambda: signal.signal(signal.SIGHUP, signal.SIG_IGN))
    try:
        give_up = time.monotonic() + 120
        while not _c_loops_in(tmp_path):
            assert proc.poll() is None and time.monotonic() < give_up, proc.communicate()
            time.sleep(0.1)
        proc.send_signal(signal.SIGHUP)
        out, err = proc.communicate(timeout=120)
        assert proc.returncode == 0, err
        assert out.strip().splitlines()[-1].startswith("verdict: nothing judged")
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def test_a_missing_c_compiler_is_refused_before_the_first_phase(tmp_path: Path) -> None:
    """A bench PC without gcc: before, the service and sleep phases ran first (minutes at
    the default 60 s each) and only the first C phase said 'no C compiler', exit 1, with
    every figure measured so far thrown away. The C loop is now built before any phase."""
    import os

    done = subprocess.run([sys.executable, "-m", "eps_rt.cli", "bench", "--phases", "sleep,c",
                           "--duration", "0.2", "--plot", ""], capture_output=True, text=True,
                          env={**os.environ, "PATH": str(tmp_path)}, timeout=120)
    assert done.returncode == 1
    assert done.stderr.strip().splitlines() == [
        "error: no C compiler (cc) found: install gcc or skip the c phases"]
    assert done.stdout == ""


@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")
def test_the_compilers_temp_files_go_into_the_benchs_folder(tmp_path: Path,
                                                            monkeypatch) -> None:
    """A bench stopped while cc runs kills cc (subprocess.run's SIGKILL), and a gcc killed
    so leaves its ccXXXXXX.s/.o in $TMPDIR: /tmp, before. cc now gets the bench's own temp
    folder as TMPDIR, which the bench removes whatever happens. The cc on PATH here records
    the TMPDIR it was given and runs the real compiler."""
    real_cc = shutil.which("cc")
    bin_dir, record = tmp_path / "bin", tmp_path / "tmpdir.txt"
    bin_dir.mkdir()
    wrapper = bin_dir / "cc"
    wrapper.write_text(f'#!/bin/sh\nprintf %s "$TMPDIR" > {record}\nexec {real_cc} "$@"\n')
    wrapper.chmod(0o755)
    monkeypatch.setenv("PATH", f"{bin_dir}:{Path(real_cc).parent}")
    monkeypatch.setenv("TMPDIR", str(tmp_path / "elsewhere"))
    workdir = tmp_path / "work"
    workdir.mkdir()
    binary = build_c_loop(workdir)
    assert binary == workdir / "cloop" and binary.exists()
    assert record.read_text() == str(workdir)


def test_the_json_help_names_every_key_the_json_has(capsys, tmp_path: Path) -> None:
    """A CI job reads --json: the help named only 'the verdict and the exit status', so the
    keys of the phases' rows and of the targets had to be guessed from one run's output."""
    import json
    import re

    from eps_rt.cli import main

    with pytest.raises(SystemExit):
        main(["bench", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    described = text[text.index("--json print the results as JSON"):]
    before, _, after = described.partition("rows (")
    inside, _, after = after.partition(")")
    top = set(re.findall(r"\b([a-z][a-z0-9_]+)\b", before + " rows " + after))
    row = set(re.findall(r"\b([a-z][a-z0-9_]+)\b", inside))
    status = main(["bench", "--phases", "sleep", "--duration", "0.1", "--json",
                   "--plot", str(tmp_path / "b.png")])
    results = json.loads(capsys.readouterr().out)
    assert status == results["exit_status"] == 0
    assert set(results) <= top, sorted(set(results) - top)
    assert set(results["rows"][0]) <= row, sorted(set(results["rows"][0]) - row)
    assert "[value, target, met]" in described


@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")
def test_the_c_loop_runs_with_the_real_time_settings_it_is_given(tmp_path: Path) -> None:
    """The C loop reads back from the kernel what it ran with (sched_getscheduler/-param,
    its affinity, VmLck of /proc/self/status, PR_GET_TIMERSLACK). Before, it knew only 'RT
    or not', and with RT always took SCHED_FIFO 49, mlockall and a 1 ns slack, whatever the
    service's [rt] said."""
    import os

    from eps_rt.rt import RtConfig

    binary = build_c_loop(tmp_path)
    cpu = sorted(os.sched_getaffinity(0))[0]
    plain = c_loop(binary, 1_000_000, 0.2, None, -1).settings
    assert plain is not None
    assert (plain["policy"], plain["priority"], plain["mlocked"], plain["refused"]) == (
        "other", 0, 0, [])
    # no SCHED_FIFO (the kernel gives a real-time thread no timer slack at all since 6.7, so
    # the slack shows only under SCHED_OTHER), mlockall on, a 5 us slack, pinned
    other = c_loop(binary, 1_000_000, 0.2,
                   RtConfig(sched_fifo=False, mlockall=True, timer_slack_ns=5000), cpu)
    assert {k: other.settings[k] for k in ("policy", "cpu", "mlocked", "timer_slack_ns")} == {
        "policy": "other", "cpu": cpu, "mlocked": 1, "timer_slack_ns": 5000}
    assert other.notes[0] == f"settings: SCHED_OTHER, CPU {cpu}, mlockall, timer slack 5000 ns"
    if os.geteuid() != 0:
        pytest.skip("SCHED_FIFO needs root (or CAP_SYS_NICE)")
    fifo = c_loop(binary, 1_000_000, 0.2, RtConfig(priority=30, mlockall=False), cpu)
    assert {k: fifo.settings[k] for k in ("policy", "priority", "cpu", "mlocked", "refused")} == {
        "policy": "fifo", "priority": 30, "cpu": cpu, "mlocked": 0, "refused": []}
    assert fifo.notes == [f"settings: SCHED_FIFO 30, CPU {cpu}, no mlockall, timer slack 1 ns"]


@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")
def test_the_benchs_c_rt_loop_takes_the_configs_real_time_settings(tmp_path: Path,
                                                                   monkeypatch) -> None:
    """`eps-rt bench --config pc.toml` with [rt] priority = 30, no mlockall, a 20 us slack:
    the c_rt loop gets exactly those (before: SCHED_FIFO 49, mlockall, 1 ns, while the host
    line said 'the same real-time settings'), and the host line names them, what the OS
    refused and the spin the C loop does not take."""
    import os

    from eps_rt.bench import run_bench

    for name in ("EPS_RT_CONFIG", "EPS_RT_RT_CPU", "EPS_RT_RT_PRIORITY", "EPS_RT_RT_MLOCKALL",
                 "EPS_RT_RT_TIMER_SLACK_NS", "EPS_RT_RT_SPIN_US", "EPS_RT_RT_SCHED_FIFO"):
        monkeypatch.delenv(name, raising=False)
    cpu = sorted(os.sched_getaffinity(0))[0]
    pc = tmp_path / "pc.toml"
    pc.write_text(f"[rt]\npriority = 30\ncpu = {cpu}\nmlockall = false\n"
                  f"timer_slack_ns = 20000\nspin_us = 300\n")
    results = run_bench(duration_s=0.2, rate_hz=1000.0, phases=("c_rt",), controller="default",
                        peer="auto", plot=None, say=lambda line: None, config=str(pc))
    row = results["rows"][0]
    assert row["phase"] == "c_rt" and row["cycles"] + row["missed"] == 200
    refused = "" if os.geteuid() == 0 else "sched_fifo"
    assert row["notes"] == [f"settings: SCHED_FIFO 30, CPU {cpu}, no mlockall, timer slack "
                            f"20000 ns", *([f"refused: {refused}"] if refused else [])]
    from eps_rt.bench import c_rt_settings, service_config

    settings = c_rt_settings(service_config(str(pc), 1000.0), cpu, refused)
    assert settings == (f"SCHED_FIFO 30, CPU {cpu}, no mlockall, timer slack 20000 ns"
                        + (f"; refused: {refused}" if refused else "")
                        + "; it does not spin, the service spins 300 us before each deadline")
    busy = _row("c_rt", [2.0] * 980 + [1200.0] * 20, missed=3)
    assert host_floor({"c_rt": busy}, settings) == (
        f"host: the C loop with the service's real-time settings ({settings}) misses too "
        f"(wake-up lateness p99 1200 us > 50 us, wake-up lateness p99.9 1200 us > 500 us, "
        f"missed deadlines 0.002991 > 0.0001): this machine sets the floor; judge the "
        f"service on a quieter one")
    # the defaults: what the service runs with when no [rt] is given
    monkeypatch.setenv("EPS_RT_RT_CPU", "-2")
    assert c_rt_settings(service_config(None, 1000.0), -1) == (
        "SCHED_FIFO 49, not pinned, mlockall, timer slack 1 ns; it does not spin, the service "
        "spins 450 us before each deadline")


def _two_ms_controller(folder: Path) -> Path:
    """The shipped pid artifact with its dt set to 2 ms: a controller a 500 Hz service may
    load (every shipped artifact is for 1 kHz). Its figures do not matter to a timing bench."""
    import json

    from eps_rt.resources import artifacts_dir

    data = json.loads((artifacts_dir() / "pid.json").read_text())
    data["dt"] = 0.002
    path = folder / "pid_2ms.json"
    path.write_text(json.dumps(data))
    return path


def _bench_pc_at_500_hz(folder: Path, monkeypatch) -> Path:
    for name in ("EPS_RT_CONFIG", "EPS_RT_SERVICE_RATE_HZ", "EPS_RT_SERVICE_CONTROLLER"):
        monkeypatch.delenv(name, raising=False)
    pc = folder / "eps-rt.toml"
    pc.write_text(f'[service]\nrate_hz = 500.0\ncontroller = "{_two_ms_controller(folder)}"\n')
    return pc


def test_an_unset_rate_and_controller_come_from_the_config(tmp_path: Path, capsys,
                                                          monkeypatch) -> None:
    """`eps-rt bench --config /etc/eps-rt/eps-rt.toml` (deploy/REALTIME.md) of a 500 Hz
    service: before, the bench's own --rate 1000 and --controller default won over the file
    without a word, so it benched another rate and controller than the service runs. Unset,
    they now come from the file and are printed with their source; given, the flags win."""
    import json

    from eps_rt.cli import main

    pc = _bench_pc_at_500_hz(tmp_path, monkeypatch)
    controller = str(tmp_path / "pid_2ms.json")
    base = ["bench", "--phases", "sleep", "--duration", "0.4", "--plot", "", "--config", str(pc)]
    assert main([*base, "--json"]) == 0
    results = json.loads(capsys.readouterr().out)
    assert (results["rate_hz"], results["controller"]) == (500.0, controller)
    assert results["rate_hz_from"] == f"service.rate_hz of {pc}"
    assert results["controller_from"] == f"service.controller of {pc}"
    row = results["rows"][0]
    assert row["cycles"] + row["missed"] == 200                 # 0.4 s at 500 Hz, not 400
    assert main([*base, "--rate", "1000", "--controller", "pid", "--json"]) == 0
    results = json.loads(capsys.readouterr().out)
    assert (results["rate_hz"], results["controller"]) == (1000.0, "pid")
    assert (results["rate_hz_from"], results["controller_from"]) == ("--rate", "--controller")
    assert results["rows"][0]["cycles"] + results["rows"][0]["missed"] == 400
    assert main(base) == 0
    captured = capsys.readouterr()
    assert captured.out.startswith(f"eps-rt bench: 500 Hz (service.rate_hz of {pc}), 0.4 s "
                                   f"per phase, ")
    assert captured.err.splitlines()[0] == f"bench: 500 Hz (service.rate_hz of {pc})"
    # the file's controller is checked at the file's rate: the 2 ms one at --rate 1000 is not
    # the controller the service runs, and is refused before any phase
    assert main([*base, "--rate", "1000"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "does not match the loop period 0.001 s" in err[0], err
    # the default controller is named by the artifact DEFAULT names
    from eps_rt.bench import service_config
    from eps_rt.cli.bench import _controller_used
    from eps_rt.resources import default_controller_name

    assert _controller_used(service_config(), "default") == (
        f"{default_controller_name()} (the default: controllers/artifacts/DEFAULT)")
    assert _controller_used(service_config(str(pc), 1000.0, "default"), "default") == (
        f"{default_controller_name()} (default, from --controller)")


@pytest.mark.netns
def test_the_service_phase_runs_at_the_rate_and_controller_of_the_config(
        tmp_path: Path, capsys, monkeypatch) -> None:
    """The service phase of a bench of a 500 Hz config: eps-rt run at 500 Hz with the file's
    2 ms controller (before: at 1000 Hz with the 1 ms default), and the first line says so."""
    import json

    from eps_rt.benchbus import netns_unavailable
    from eps_rt.cli import main

    if netns_unavailable():
        pytest.skip(netns_unavailable())
    pc = _bench_pc_at_500_hz(tmp_path, monkeypatch)
    status = main(["bench", "--phases", "service_nolog", "--peer", "scripted", "--duration",
                   "1", "--plot", "", "--config", str(pc), "--json"])
    captured = capsys.readouterr()
    assert status in (0, 3), captured.err
    (row,) = json.loads(captured.out)["rows"]
    # 1 s at 500 Hz, and the stop ramp's cycles after it (0.1 s: 50); 1000 Hz gave >= 1000
    assert 500 <= row["cycles"] + row["missed"] <= 560, row
    assert captured.err.splitlines()[0] == (
        f"bench: 500 Hz (service.rate_hz of {pc}), controller {tmp_path / 'pid_2ms.json'} "
        f"(service.controller of {pc})")


def test_a_bench_that_cannot_run_prints_its_json_too(capsys, tmp_path: Path) -> None:
    """The README: --json carries the verdict and status, for CI. A bench that could not run
    (exit 1) printed nothing on stdout, so a CI job's json.loads failed on an empty string
    instead of reading the status and the reason. Bad input and a phase that cannot run now
    print {exit_status, error} on stdout, and the one error line on stderr as before."""
    import json
    import os

    from eps_rt.cli import main

    assert main(["bench", "--phases", "sleep", "--duration", "0.05", "--json"]) == 1
    captured = capsys.readouterr()
    error = "--duration 0.05: a phase needs at least 100 cycles for a p99 (0.1 s at 1000 Hz)"
    assert json.loads(captured.out) == {"exit_status": 1, "error": error}
    assert captured.err.strip().splitlines() == [f"error: {error}"]
    done = subprocess.run([sys.executable, "-m", "eps_rt.cli", "bench", "--phases", "c",
                           "--duration", "0.2", "--plot", "", "--json"], capture_output=True,
                          text=True, env={**os.environ, "PATH": str(tmp_path)}, timeout=120)
    assert done.returncode == 1
    assert json.loads(done.stdout) == {
        "exit_status": 1, "error": "no C compiler (cc) found: install gcc or skip the c phases"}
    assert done.stderr.strip().splitlines() == [
        "error: no C compiler (cc) found: install gcc or skip the c phases"]


@pytest.mark.skipif(shutil.which("cc") is None, reason="no C compiler")
@pytest.mark.parametrize(("name", "status", "message"), [
    ("SIGTERM", 143, "stopped by SIGTERM before the bench ended: no result (the phase's "
                     "processes were stopped and its files removed)"),
    ("SIGINT", 130, "interrupted"),
])
def test_a_json_bench_stopped_prints_its_status_as_json(tmp_path: Path, name: str,
                                                       status: int, message: str) -> None:
    """`timeout 600 eps-rt bench --json` in CI, or Ctrl-C: the stopped bench's status and
    reason on stdout, as JSON (before: nothing)."""
    import json
    import os
    import signal
    import time

    proc = subprocess.Popen([sys.executable, "-m", "eps_rt.cli", "bench", "--phases", "c",
                             "--duration", "600", "--plot", "", "--json"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "TMPDIR": str(tmp_path)})
    try:
        give_up = time.monotonic() + 120
        while not _c_loops_in(tmp_path):
            assert proc.poll() is None and time.monotonic() < give_up, proc.communicate()
            time.sleep(0.1)
        proc.send_signal(getattr(signal, name))
        out, err = proc.communicate(timeout=60)
        assert proc.returncode == status, err
        assert json.loads(out) == {"exit_status": status, "error": message}
        assert err.strip().splitlines()[-1] == (message if status == 130 else
                                                f"error: {message}")
        assert _c_loops_in(tmp_path) == [] and list(tmp_path.iterdir()) == []
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        for pid in _c_loops_in(tmp_path):
            os.kill(pid, signal.SIGKILL)


@pytest.mark.parametrize("peer", ["sim", "scripted"])
def test_the_peer_sends_at_the_rate_the_service_is_benched_at(tmp_path: Path, peer: str) -> None:
    """A 500 Hz bench started its peer at the peer's own 1 kHz: the service got 2084 sensor
    frames in 2 s (helper-50), two of each kind per cycle to receive and drop."""
    from eps_rt.bench import _peer_command

    for rate_hz in (500.0, 2000.0):
        cmd, _ = _peer_command(peer, 1.0, 0, tmp_path / "s.json", ["-i", "virtual"], rate_hz)
        assert cmd[cmd.index("--rate") + 1] == f"{rate_hz:g}"
