"""report --check on logs the real logger wrote with holes: cycle records its ring dropped.

Every log here goes through :class:`eps_rt.logger.LogClient` (shared-memory rings, the writer
process, MCAP read back), pushed as the service pushes: one ``/eps/cycle`` record per cycle
with the client's own ``drops`` as ``log_drops``. A drop is made the way it happens on a loaded
machine, the writer not keeping up: it is stopped (SIGSTOP) while the loop's side pushes more
records than the ring holds, then continued. Outside the stalls the pushes wait for the writer
whenever the ring is half full (the test pushes far faster than a 1 kHz loop: without that a
ring this small would drop records everywhere). Which records are lost is then known: with the
ring drained before the stall, the first ``capacity`` records pushed during it are kept and
the rest refused, and the logger's own count (``Ring.drops``) must say the same.
"""

from __future__ import annotations

import math
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest
from test_report import _lowpass, _report_check, _segment_series

from eps_rt.evaluation import TABLE2, evaluate
from eps_rt.logger import LogClient
from eps_rt.logread import read_log
from eps_rt.mcaplog import build_metadata
from eps_rt.report import analyse
from eps_rt.reportcheck import (
    EXIT_INCOMPLETE,
    EXIT_MET,
    EXIT_MISSED,
    EXIT_NOT_JUDGED,
    check,
)

RING = 64
"""Capacity of the cycle (and frame) ring [records]: the records a stalled writer leaves room
for."""
PLAN = [("step_1nm", 0.5), ("sine_1hz", 1.5)]
"""(manoeuvre, start [s]) of every session here: the step ends at 1.1 s, the sine at 4.5 s."""
N_TARGETS = {name: sum(q.manoeuvre == name for q in TABLE2) for name, _ in PLAN}


def _drained(ring, timeout_s: float = 30.0) -> None:
    """Wait until the writer has taken every pushed record out of ``ring``."""
    deadline = time.monotonic() + timeout_s
    while ring.written < ring.pushed:
        assert time.monotonic() < deadline, "the log writer did not drain its ring"
        time.sleep(0.002)


def _rows(plan: list[tuple[str, float]], cutoff_hz: float, bump: tuple[float, float, float]
          ) -> list[tuple[float, float, float]]:
    """``(t_s, reference, measured)`` of every cycle at 1 kHz: zeros between the manoeuvres,
    each manoeuvre's reference and low-pass 'measured' torque (test_report's), plus
    ``bump = (from_s, to_s, Nm)`` added to the measured torque (a disturbance)."""
    rows, k0 = [], 0
    for name, t_start in plan:
        t, r, _ = _segment_series(name)
        y = _lowpass(r, cutoff_hz)
        k_start = round(t_start * 1000)
        rows += [((k0 + i) / 1000.0, 0.0, 0.0) for i in range(k_start - k0)]
        rows += [((k_start + i) / 1000.0, float(r[i]), float(y[i])) for i in range(t.size)]
        k0 = k_start + t.size
    lo, hi, extra = bump
    return [(t, r, y + extra if lo <= t < hi else y) for t, r, y in rows]


def _logged_session(path: Path, *, stalls: tuple[tuple[int, int], ...] = (),
                    frame_stall: tuple[int, int] | None = None, cutoff_hz: float = 25.0,
                    bump: tuple[float, float, float] = (0.0, 0.0, 0.0),
                    missed: frozenset[int] = frozenset()) -> dict[str, int]:
    """Log :data:`PLAN` through the real logger; returns the logger's own drop counts.

    ``stalls``: ``(cycle, n)``: the writer stops before that cycle's record and ``n`` cycle
    records are pushed before it continues (``n - RING`` of them refused). ``frame_stall``:
    ``(cycle, n)``: the same with ``n`` frames pushed after that cycle's record, no cycle
    record (``n - RING`` frames refused, every cycle record kept). ``missed``: cycles whose
    deadline the loop missed and skipped: no record, ``overruns`` one more (no drop).
    """
    import can

    client = LogClient(path, build_metadata({}, controller_name="test",
                                            controller_sha256="0" * 64),
                       ring_cycles=RING, ring_frames=RING, flush_interval_s=0.1)
    cycles = client.rings["cycles"]
    starts = {round(t_start * 1000): name for name, t_start in PLAN}
    stall_at = dict(stalls)
    resume_at: int | None = None
    overruns = 0
    try:
        for k, (t, r, y) in enumerate(_rows(PLAN, cutoff_hz, bump)):
            t_ns = 10**9 + k * 10**6
            if k in stall_at:
                _drained(cycles)
                os.kill(client.process.pid, signal.SIGSTOP)
                resume_at = k + stall_at[k]
            if k == resume_at:
                os.kill(client.process.pid, signal.SIGCONT)
                resume_at = None
                _drained(cycles)
            if resume_at is None and cycles.pushed - cycles.written >= RING // 2:
                _drained(cycles)        # the loop's pace: a writer that is not stalled keeps up
            if k in starts:
                client.event(t_ns, t, k, "manoeuvre_start", starts[k], "ACTIVE")
            if k in missed:
                overruns += 1
                continue
            state = 0 if k < 10 else 1
            client.cycle(t_ns, k, t, 5.0, 40.0, r, y, 10.0 * y, 0, 0, 0, 0, 0, True, state == 1,
                         state, 0, y / 2, y / 2, 0, overruns, client.drops)
            if frame_stall is not None and k == frame_stall[0]:
                _drained(client.rings["frames"])
                os.kill(client.process.pid, signal.SIGSTOP)
                frame = can.Message(arbitration_id=0xA0, data=bytes(8), is_extended_id=False,
                                    timestamp=t)
                for _ in range(frame_stall[1]):
                    client.frame(t_ns, frame, tx=False)
                os.kill(client.process.pid, signal.SIGCONT)
    finally:
        if resume_at is not None:
            os.kill(client.process.pid, signal.SIGCONT)
        assert client.close() == 0
    return {name: ring.drops for name, ring in client.rings.items()}


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, dict[str, int]]]:
    """The sessions of this module, each logged once."""
    folder = tmp_path_factory.mktemp("drops")
    plans = {
        # cycles 2664-2899 lost (t 2.664-2.899 s, inside sine_1hz), where the measured torque
        # has a 0.3 Nm disturbance from 2.70 to 2.85 s: the records logged hide it
        "hole_over_peak": {"stalls": ((2600, 300),), "bump": (2.70, 2.85, 0.3)},
        # cycles 164-399 lost: before the step starts at 0.5 s, while the service settles;
        # the loop skipped cycles 3000-3001 and 3500 (overruns, no record ever: not drops)
        "settle": {"stalls": ((100, 300),), "missed": frozenset({3000, 3001, 3500})},
        # cycles 464-699 lost: 36 before the step's start at 0.5 s, 200 within it
        "straddle": {"stalls": ((400, 300),)},
        # a hole in each manoeuvre: 0.7-0.8 s (step) and 3.0-3.1 s (sine)
        "both": {"stalls": ((636, 164), (2936, 164))},
        # the 2 Hz loop misses the step's rise and settling time; a hole in the sine
        "miss": {"stalls": ((2600, 300),), "cutoff_hz": 2.0},
        # 236 frames refused at 2.6 s, no cycle record
        "frames": {"frame_stall": (2600, 300)},
    }
    return {name: (folder / f"{name}.mcap", _logged_session(folder / f"{name}.mcap", **kw))
            for name, kw in plans.items()}


def _cycle_numbers(path: Path) -> np.ndarray:
    return np.asarray(read_log(path).table("/eps/cycle")["cycle"], dtype=np.int64)


def test_the_logger_dropped_exactly_the_records_pushed_into_a_full_ring(logs) -> None:
    """The stall is a real drop: the cycle numbers in the file jump over the refused records,
    which the logger counted (``Ring.drops``) and logged as ``log_drops``."""
    path, drops = logs["hole_over_peak"]
    numbers = _cycle_numbers(path)
    lost = sorted(set(range(int(numbers[-1]) + 1)) - set(numbers.tolist()))
    assert lost == list(range(2600 + RING, 2900)) and drops["cycles"] == 300 - RING
    log_drops = np.asarray(read_log(path).table("/eps/cycle")["log_drops"])
    assert log_drops[numbers == 2900][0] == 300 - RING and log_drops[-1] == 300 - RING
    path, drops = logs["frames"]
    assert np.array_equal(_cycle_numbers(path), np.arange(4501))
    assert drops == {"cycles": 0, "frames": 300 - RING, "events": 0, "floats": 0}


def test_a_hole_over_the_peak_is_not_judged_and_the_gate_does_not_pass(logs, tmp_path,
                                                                        capsys) -> None:
    """The records logged of sine_1hz would pass (0.15 Nm from the 25 Hz loop alone) where
    the run did not (the 0.3 Nm disturbance lies in the hole): before, --check exited 0 on
    them. Now sine_1hz is incomplete and the gate exits 5 with the count; the step, without
    a hole, is judged as before."""
    path, drops = logs["hole_over_peak"]
    rows = np.array(_rows(PLAN, 25.0, (2.70, 2.85, 0.3)))
    sine = rows[1500:4501]
    (truth,) = evaluate("sine_1hz", sine[:, 0] - 1.5, sine[:, 1], sine[:, 2])
    assert truth.value > 0.2 and truth.passed is False      # what the run really did
    data = analyse(read_log(path))
    ((name, why, (shown,)),) = data.incomplete
    assert (name, why) == ("sine_1hz", f"{drops['cycles']} cycle records dropped by the "
                                       f"logger in its window")
    assert shown.value < 0.2                                 # what the holed log would say
    status, out = _report_check(capsys, path, tmp_path / "r", "--check")
    assert status == EXIT_INCOMPLETE == 5
    assert out[1:] == [f"check: INCOMPLETE, 1 manoeuvre with Table 2 targets not judged: "
                       f"sine_1hz (incomplete: 236 cycle records dropped by the logger in its "
                       f"window); all {N_TARGETS['step_1nm']} judged Table 2 targets met "
                       f"(step_1nm); logger dropped 236 cycle records (236 in sine_1hz), 236 "
                       f"log records in all (log_drops)"]
    report = (tmp_path / "r" / "report.md").read_text()
    assert "- **sine_1hz** incomplete, not judged: 236 cycle records dropped" in report
    assert "| sine_1hz | " not in report.split("## Requirements")[1].split("- **")[0]


def test_drops_outside_the_manoeuvres_are_counted_not_judged(logs, tmp_path, capsys) -> None:
    """Records lost in the settle time before the step leave both manoeuvres whole: the
    verdict is the complete log's (0), the line counts the drops and says where. The cycles
    the loop skipped in the sine (their numbers missing too, with ``overruns`` up by 3) are
    no drops."""
    path, drops = logs["settle"]
    assert drops["cycles"] == 236
    assert {3000, 3001, 3500}.isdisjoint(_cycle_numbers(path).tolist())
    status, out = _report_check(capsys, path, tmp_path / "r", "--check")
    n = N_TARGETS["step_1nm"] + N_TARGETS["sine_1hz"]
    assert (status, out[1:]) == (EXIT_MET, [
        f"check: pass, all {n} judged Table 2 targets met (step_1nm, sine_1hz); logger "
        f"dropped 236 cycle records (236 outside the manoeuvres), 236 log records in all "
        f"(log_drops)"])
    data = analyse(read_log(path))
    assert data.notes == ["236 cycle records missing in 1 gaps (dropped by the logger, first "
                          "after t = 0.163 s)",
                          "236 of them outside every manoeuvre window: no figure uses them"]


def test_every_manoeuvre_with_a_hole_is_incomplete_not_nothing_judged(logs) -> None:
    """A hole in each manoeuvre: nothing is judged, and the gate says the log is incomplete
    (5), not the 'nothing judged' of a log without manoeuvres (4)."""
    path, drops = logs["both"]
    verdict = check(analyse(read_log(path)))
    lost = 164 - RING
    assert drops["cycles"] == 2 * lost
    assert verdict.exit_status == EXIT_INCOMPLETE != EXIT_NOT_JUDGED
    assert verdict.line == (
        f"check: INCOMPLETE, 2 manoeuvres with Table 2 targets not judged: step_1nm "
        f"(incomplete: {lost} cycle records dropped by the logger in its window), sine_1hz "
        f"(incomplete: {lost} cycle records dropped by the logger in its window); no other "
        f"Table 2 target judged; logger dropped {2 * lost} cycle records ({lost} in step_1nm, "
        f"{lost} in sine_1hz), {2 * lost} log records in all (log_drops)")
    assert (verdict.judged, verdict.missed) == (0, 0)


def test_a_judged_miss_is_still_a_miss_beside_a_hole(logs) -> None:
    """The 2 Hz loop's step (no hole) misses rise and settling time: 3 whatever the holes
    elsewhere, and the line lists the sine as not judged, with its count."""
    path, _ = logs["miss"]
    verdict = check(analyse(read_log(path)))
    assert verdict.exit_status == EXIT_MISSED
    head, rest = verdict.line.split("; not judged: ")
    assert head.startswith("check: MISS, 2 of 3 judged Table 2 targets missed: step_1nm "
                           "rise_time_s ")
    rise_s = 2e-3 + math.log(10) / (2 * math.pi * 2.0)
    assert float(head.split("rise_time_s ")[1].split()[0]) == pytest.approx(rise_s, abs=2e-3)
    assert rest == ("sine_1hz (incomplete: 236 cycle records dropped by the logger in its "
                    "window); logger dropped 236 cycle records (236 in sine_1hz), 236 log "
                    "records in all (log_drops)")


def test_dropped_frames_leave_the_figures_judged(logs) -> None:
    """log_drops rises by 236 inside sine_1hz, but every cycle record is there (the frame
    ring overflowed): the figures come from complete data and are judged; the line counts
    the frames the logger refused."""
    path, drops = logs["frames"]
    data = analyse(read_log(path))
    assert not data.incomplete and data.drops.log_records == drops["frames"] == 236
    verdict = check(data)
    n = N_TARGETS["step_1nm"] + N_TARGETS["sine_1hz"]
    assert (verdict.exit_status, verdict.line) == (EXIT_MET, (
        f"check: pass, all {n} judged Table 2 targets met (step_1nm, sine_1hz); logger "
        f"dropped 0 cycle records, 236 log records in all (log_drops)"))


def test_a_hole_across_a_manoeuvre_start_is_split_at_it(logs) -> None:
    """The 236 lost records run from cycle 464 to 699: 36 before the step's start at 0.5 s
    (the settle time), 200 within the step, which is therefore not judged."""
    path, drops = logs["straddle"]
    assert drops["cycles"] == 236
    data = analyse(read_log(path))
    assert (data.drops.by_manoeuvre, data.drops.outside) == (
        (("step_1nm", 200), ("sine_1hz", 0)), 36)
    verdict = check(data)
    assert verdict.exit_status == EXIT_INCOMPLETE
    assert verdict.line == (
        "check: INCOMPLETE, 1 manoeuvre with Table 2 targets not judged: step_1nm (incomplete: "
        f"200 cycle records dropped by the logger in its window); all {N_TARGETS['sine_1hz']} "
        "judged Table 2 targets met (sine_1hz); logger dropped 236 cycle records (200 in "
        "step_1nm, 36 outside the manoeuvres), 236 log records in all (log_drops)")


def test_without_cycle_numbers_a_rise_of_log_drops_is_not_judged(logs, tmp_path) -> None:
    """A damaged record without a cycle number leaves the gaps uncountable; the window in
    which log_drops rose (by the 236 records lost in sine_1hz) is then not judged, and the
    step, where it did not rise, is."""
    from test_replay import _rewrite_cycles

    forged = tmp_path / "forged.mcap"
    _rewrite_cycles(logs["hole_over_peak"][0], forged,
                    lambda k, r: {**r, "cycle": None} if k == 5 else r)
    data = analyse(read_log(forged))
    assert not data.drops.countable and data.drops.by_manoeuvre == (("step_1nm", 0),
                                                                    ("sine_1hz", 236))
    verdict = check(data)
    assert verdict.exit_status == EXIT_INCOMPLETE
    assert verdict.line == (
        "check: INCOMPLETE, 1 manoeuvre with Table 2 targets not judged: sine_1hz (incomplete: "
        "236 log records dropped by the logger in its window (log_drops; without cycle "
        "numbers the cycle records among them cannot be counted)); all 3 judged Table 2 "
        "targets met (step_1nm); cycle records without cycle numbers: dropped ones not "
        "counted, 236 log records in all (log_drops)")


def test_a_hole_in_a_manoeuvre_without_targets_is_listed_not_gated(tmp_path) -> None:
    """rack_force_500n has no Table 2 target: the 50 cycle records missing within it (a log
    written with them left out, without log_drops) make it incomplete, listed with the
    count, and the gate decides on the step alone."""
    from test_report import _write_session

    path = tmp_path / "rack.mcap"
    _write_session(path, plan=[("step_1nm", 0.5), ("rack_force_500n", 1.5)],
                   missing=range(1700, 1750))
    verdict = check(analyse(read_log(path)))
    assert (verdict.exit_status, verdict.line) == (EXIT_MET, (
        f"check: pass, all {N_TARGETS['step_1nm']} judged Table 2 targets met (step_1nm); not "
        "judged: rack_force_500n (no Table 2 target; incomplete: 50 cycle records dropped by "
        "the logger in its window); logger dropped 50 cycle records (50 in rack_force_500n)"))


def test_a_gap_across_two_windows_with_skipped_deadlines_holes_both(tmp_path) -> None:
    """One gap, cycles 1064-1299 (the writer stalled), of which the loop skipped 1150-1199
    (overruns) and the logger dropped the other 186, among them 1281-1299. With two windows
    meeting in it, 1064-1280 and 1281-1299, the 186 may all lie in the first, but the second
    lost its 19 for certain: before, the first window took all 186 and the second got 0, so
    it would have been judged from a hole."""
    from eps_rt.reportdrops import log_drops
    from eps_rt.segments import Segment

    path = tmp_path / "two_windows.mcap"
    drops = _logged_session(path, stalls=((1000, 300),), missed=frozenset(range(1150, 1200)))
    assert drops["cycles"] == 300 - 50 - RING == 186
    cycles = read_log(path).table("/eps/cycle")
    segments = [Segment("step_1nm", 0.5, 1.2805, "test"), Segment("sine_1hz", 1.2805, 4.5,
                                                                   "test")]
    counted = log_drops(cycles, segments)
    assert counted.cycle_records == 186 and counted.gaps == 1
    assert counted.by_manoeuvre == (("step_1nm", 186), ("sine_1hz", 19))
    assert counted.outside == 0
    assert counted.window_text(1) == "19 cycle records dropped by the logger in its window"


# --------------------------------------------------------------------- check() by hand
# ReportData put together by hand (figures with known pass/fail, a log's metadata and
# recovery as given): the verdict and line follow from the rules of the module docstring.


def _hand(figures=(), *, kind: str = "service", complete: bool = True,
          source: str = "eps-rt run", incomplete=(), invalid=(), not_evaluated=(),
          drops=None):
    from eps_rt.logread import EpsLog
    from eps_rt.mcapscan import Recovery
    from eps_rt.report import ReportData
    from eps_rt.reportdrops import LogDrops

    recovery = Recovery(complete, 1000, 1000 if complete else 900, 3, 100, 10**9,
                        10**9 + 2_500_000_000)
    log = EpsLog(Path("hand.mcap"), {"eps_rt": {"source": source}}, {}, {}, {}, recovery)
    return ReportData(log, [], list(figures), list(not_evaluated), list(incomplete),
                      drops if drops is not None else LogDrops(), list(invalid), kind=kind)


def _fig(manoeuvre: str, name: str, value: float, passed):
    from eps_rt.evaluation import UNITS, Figure

    target = next((q for q in TABLE2 if (q.manoeuvre, q.figure) == (manoeuvre, name)), None)
    return Figure(manoeuvre, name, value, UNITS[name], target, passed)


TRUNCATED = ("the log is truncated (no footer: its writer did not finish; 2.500 s recovered), "
             "so the session may have run more than it shows")


def test_a_miss_in_a_truncated_log_is_a_miss_that_says_the_truncation() -> None:
    """A miss is 3 whatever else; the line still says the log is cut."""
    verdict = check(_hand([_fig("step_1nm", "overshoot_nm", 0.15, False),
                           _fig("step_1nm", "rise_time_s", 0.05, True)], complete=False))
    assert (verdict.exit_status, verdict.judged, verdict.missed) == (EXIT_MISSED, 2, 1)
    assert verdict.line.startswith("check: MISS, 1 of 2 judged Table 2 targets missed: "
                                   "step_1nm overshoot_nm ")
    assert verdict.line.endswith(f"; {TRUNCATED}")


def test_a_pass_counts_targets_and_lists_the_manoeuvres_without_targets() -> None:
    """A manoeuvre whose figures have no target (first in the report) is listed as such,
    and not among the manoeuvres whose targets were met."""
    verdict = check(_hand([_fig("load_pulse", "peak_deviation_nm", 0.3, None),
                           _fig("step_1nm", "overshoot_nm", 0.05, True),
                           _fig("step_1nm", "rise_time_s", 0.05, True),
                           _fig("step_1nm", "settling_time_s", 0.1, True)]))
    assert (verdict.exit_status, verdict.judged, verdict.missed) == (EXIT_MET, 3, 0)
    assert verdict.line == ("check: pass, all 3 judged Table 2 targets met (step_1nm); not "
                            "judged: load_pulse (no Table 2 target)")


def test_a_truncated_log_whose_judged_targets_are_met_is_incomplete_saying_so_once() -> None:
    verdict = check(_hand([_fig("step_1nm", "overshoot_nm", 0.05, True),
                           _fig("step_1nm", "rise_time_s", 0.05, True)], complete=False,
                          not_evaluated=[("sine_1hz", "record too short")]))
    assert (verdict.exit_status, verdict.judged, verdict.missed) == (EXIT_INCOMPLETE, 2, 0)
    assert verdict.line == (f"check: INCOMPLETE, {TRUNCATED}; all 2 judged Table 2 targets "
                            f"met (step_1nm); not judged: sine_1hz (not evaluated)")


def test_one_manoeuvre_cut_short_and_nothing_else_judged() -> None:
    verdict = check(_hand(incomplete=[("step_1nm", "the log ends 0.300 s before it does", [])]))
    assert (verdict.exit_status, verdict.judged) == (EXIT_INCOMPLETE, 0)
    assert verdict.line == ("check: INCOMPLETE, 1 manoeuvre with Table 2 targets not judged: "
                            "step_1nm (incomplete: the log ends 0.300 s before it does); no "
                            "other Table 2 target judged")


def test_a_truncated_recording_of_bus_frames_only_judges_nothing_with_status_4() -> None:
    """A converted recording (frames, not eps-rt hil) holds nothing to judge, cut or not."""
    verdict = check(_hand(kind="frames", complete=False, source="eps-rt convert"))
    assert verdict.exit_status == EXIT_NOT_JUDGED
    assert verdict.line == ("check: nothing judged: no complete manoeuvre with a Table 2 "
                            "target: a log of bus frames only has no requirement figures")


def test_nothing_judged_gives_every_manoeuvres_reason() -> None:
    verdict = check(_hand(not_evaluated=[("step_1nm", "record too short"),
                                         ("sine_1hz", "service never active")]))
    assert verdict.exit_status == EXIT_NOT_JUDGED
    assert verdict.line == ("check: nothing judged: no complete manoeuvre with a Table 2 "
                            "target: step_1nm (not evaluated: record too short); sine_1hz (not "
                            "evaluated: service never active)")


def test_an_invalid_hil_run_is_not_judged_and_not_called_targetless() -> None:
    verdict = check(_hand([_fig("step_1nm", "overshoot_nm", 0.5, False)], kind="hil",
                          source="eps-rt hil", invalid=[("step_1nm", "a stall of 40 ms")]))
    assert (verdict.exit_status, verdict.judged) == (EXIT_NOT_JUDGED, 0)
    assert verdict.line == ("check: nothing judged: no complete manoeuvre with a Table 2 "
                            "target: step_1nm (invalid run: a stall of 40 ms)")
