"""eps_rt.reportdrops by hand: cycle records missing per manoeuvre window, counted on tables
whose holes are placed by hand (cycle k at t = k ms), and the words the report and the check
line use for them."""

from __future__ import annotations

import itertools

import numpy as np

from eps_rt.logread import Table
from eps_rt.reportdrops import LogDrops, drop_notes, drops_text, log_drops
from eps_rt.segments import Segment


def _cycles(numbers, t=None, **columns) -> Table:
    """/eps/cycle with these cycle numbers; t = cycle ms unless given; more columns by name."""
    numbers = np.asarray(numbers, dtype=float)
    t = numbers / 1000.0 if t is None else np.asarray(t, dtype=float)
    cols = {"cycle": numbers, "t": t, **{k: np.asarray(v, dtype=float) for k, v in columns.items()}}
    return Table("/eps/cycle", np.arange(numbers.size, dtype=np.int64), cols)


def _seg(name: str, first_ms: int, last_ms: int) -> Segment:
    return Segment(name, first_ms / 1000.0, last_ms / 1000.0, "events")


def _present(*missing_runs: range, last: int) -> list[int]:
    gone = {k for run in missing_runs for k in run}
    return [k for k in range(last + 1) if k not in gone]


def test_holes_straddling_window_bounds_are_split_at_them() -> None:
    """Cycles 10-14 and 30-33 never logged (9 records, 2 gaps). Window step_1nm holds cycles
    5-12: 10, 11, 12 of the first gap; sine_1hz 31-38: 31, 32, 33 of the second; sine_0_2hz
    16-20 none. Outside: 13, 14 and 30."""
    numbers = _present(range(10, 15), range(30, 34), last=40)
    ld = np.cumsum([0] + [int(b - a - 1) for a, b in itertools.pairwise(numbers)])
    cycles = _cycles(numbers, log_drops=ld)
    segments = [_seg("step_1nm", 5, 12), _seg("sine_0_2hz", 16, 20), _seg("sine_1hz", 31, 38)]
    drops = log_drops(cycles, segments)
    assert drops == LogDrops(cycle_records=9, gaps=2, first_after_t_s=0.009,
                             by_manoeuvre=(("step_1nm", 3), ("sine_0_2hz", 0), ("sine_1hz", 3)),
                             outside=3, log_records=9, countable=True)
    assert drops.in_window("step_1nm") == 3 and drops.in_window("sine_0_2hz") == 0
    assert drops.window_text(0) == "3 cycle records dropped by the logger in its window"
    assert drops.window_text(1) == ""
    assert drop_notes(drops) == [
        "9 cycle records missing in 2 gaps (dropped by the logger, first after t = 0.009 s)",
        "3 of them outside every manoeuvre window: no figure uses them"]
    assert drops_text(drops) == (
        "logger dropped 9 cycle records (3 in step_1nm, 3 in sine_1hz, 3 outside the "
        "manoeuvres), 9 log records in all (log_drops)")


def test_a_hole_across_two_windows_leaves_one_record_outside() -> None:
    """Cycles 10-14 missing; step_1nm ends at 11, sine_1hz starts at 13: 2 + 2 in the
    windows, cycle 12 outside both."""
    cycles = _cycles(_present(range(10, 15), last=20))
    drops = log_drops(cycles, [_seg("step_1nm", 2, 11), _seg("sine_1hz", 13, 20)])
    assert drops.by_manoeuvre == (("step_1nm", 2), ("sine_1hz", 2))
    assert drops.outside == 1 and drops.cycle_records == 5 and drops.log_records is None
    assert drop_notes(drops)[1] == "1 of them outside every manoeuvre window: no figure uses them"
    assert drops_text(drops) == ("logger dropped 5 cycle records (2 in step_1nm, 2 in sine_1hz, "
                                 "1 outside the manoeuvres)")


def test_deadlines_skipped_in_a_gap_give_each_window_at_most_the_records_dropped() -> None:
    """Cycle 9, then 15: 5 cycles without a record, 3 of them deadlines the loop skipped
    (overruns 0 -> 3), so 2 records dropped. Window step_1nm (5-12) may hold both, sine_1hz
    (13-20) both too; none is left for outside."""
    numbers = _present(range(10, 15), last=20)
    overruns = [0 if k < 15 else 3 for k in numbers]
    drops = log_drops(_cycles(numbers, overruns=overruns),
                      [_seg("step_1nm", 5, 12), _seg("sine_1hz", 13, 20)])
    assert drops.cycle_records == 2 and drops.gaps == 1
    assert drops.by_manoeuvre == (("step_1nm", 2), ("sine_1hz", 2)) and drops.outside == 0


def test_one_missing_record_and_a_log_of_two_records() -> None:
    drops = log_drops(_cycles(_present(range(5, 6), last=9)), [_seg("step_1nm", 0, 9)])
    assert (drops.cycle_records, drops.gaps, drops.by_manoeuvre) == (1, 1, (("step_1nm", 1),))
    two = log_drops(_cycles([0, 3]), [_seg("step_1nm", 0, 3)])
    assert (two.cycle_records, two.by_manoeuvre, two.first_after_t_s) == (
        2, (("step_1nm", 2),), 0.0)


def test_a_manoeuvre_run_twice_adds_its_windows() -> None:
    cycles = _cycles(_present(range(5, 7), range(25, 28), last=40))
    drops = log_drops(cycles, [_seg("step_1nm", 0, 10), _seg("sine_1hz", 12, 18),
                               _seg("step_1nm", 20, 30)])
    assert drops.in_window("step_1nm") == 5 and drops.in_window("sine_1hz") == 0


def test_a_gap_between_records_with_the_same_time_is_counted_without_an_error() -> None:
    """A forged log: cycles 2 and 5 both at t = 2 ms. The 2 records are counted."""
    cycles = _cycles([0, 1, 2, 5, 6], t=[0.0, 0.001, 0.002, 0.002, 0.003])
    drops = log_drops(cycles, [_seg("step_1nm", 0, 6)])
    assert (drops.cycle_records, drops.gaps) == (2, 1)


def test_without_cycle_numbers_each_window_gets_the_rise_of_log_drops_over_it() -> None:
    """Cycle numbers lost in one record (NaN): the rise of log_drops from the last record
    before the window (t < start) to the first after it (t > end). Window 3-6 ms: 1 at t = 2
    ms, 5 at 7 ms: 4. Window 8-9 ms: 5 at 7 ms, 7 at 10 ms: 2."""
    numbers = [0, 1, 2, 3, 4, np.nan, 6, 7, 8, 9, 10]
    ld = [0, 0, 1, 2, 2, 3, 3, 5, 6, 6, 7]
    drops = log_drops(_cycles(numbers, t=np.arange(11) / 1000.0, log_drops=ld),
                      [_seg("step_1nm", 3, 6), _seg("sine_1hz", 8, 9)])
    assert not drops.countable and drops.cycle_records == 0 and drops.log_records == 7
    assert drops.by_manoeuvre == (("step_1nm", 4), ("sine_1hz", 2))
    assert drops.window_text(0).startswith("4 log records dropped by the logger in its window")
    assert drop_notes(drops) == [
        "some /eps/cycle records have no cycle number: missing records not counted"]
    assert drops_text(drops) == ("cycle records without cycle numbers: dropped ones not "
                                 "counted, 7 log records in all (log_drops)")


def test_a_log_drops_count_that_falls_is_no_drop_in_the_window() -> None:
    numbers = [0, 1, np.nan, 3, 4]
    drops = log_drops(_cycles(numbers, t=np.arange(5) / 1000.0, log_drops=[5, 5, 0, 0, 0]),
                      [_seg("step_1nm", 1, 3)])
    assert drops.by_manoeuvre == (("step_1nm", 0),)


def test_dropped_frames_only_and_uncountable_logs_are_seen() -> None:
    """No cycle record missing, but log_drops rose (frames or events dropped): said."""
    frames_only = log_drops(_cycles(range(10), log_drops=[0] * 5 + [4] * 5),
                            [_seg("step_1nm", 0, 9)])
    assert frames_only.seen and frames_only.by_manoeuvre == (("step_1nm", 0),)
    assert drops_text(frames_only) == ("logger dropped 0 cycle records, 4 log records in all "
                                       "(log_drops)")
    assert LogDrops(countable=False).seen
    assert drops_text(LogDrops(countable=False)) == ("cycle records without cycle numbers: "
                                                     "dropped ones not counted")
    assert not LogDrops().seen and drops_text(LogDrops()) == ""


def test_a_gap_with_a_zero_log_drops_column_still_says_the_column() -> None:
    """A log whose log_drops stayed 0 (a logger that did not count) with a gap: the line says
    both what the cycle numbers show and the logged 0."""
    drops = log_drops(_cycles(_present(range(3, 5), last=9), log_drops=[0] * 8),
                      [_seg("step_1nm", 0, 9)])
    assert drops_text(drops) == ("logger dropped 2 cycle records (2 in step_1nm), 0 log "
                                 "records in all (log_drops)")


def test_a_null_log_drops_value_counts_as_none_dropped() -> None:
    """A record whose log_drops is null (NaN when read), as the logger writes a non-finite
    value: the count goes on, as a NaN overruns counts as 0 in records_missing."""
    drops = log_drops(_cycles(_present(range(3, 5), last=9),
                              log_drops=[0, 0, 0, 2, 2, 2, 2, np.nan]), [_seg("step_1nm", 0, 9)])
    assert (drops.cycle_records, drops.by_manoeuvre, drops.log_records) == (
        2, (("step_1nm", 2),), 0)
