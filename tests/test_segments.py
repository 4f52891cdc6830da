"""Where a log's manoeuvres are (eps_rt.segments): end events and the half-sample rule.

tests/test_report.py covers the segments through the report; these are the rules of
``find_manoeuvres`` that no report test reaches (hand mutations survived it): the words that
end a manoeuvre besides ``end``, and the half sample a complete segment may lack.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from eps_rt.logread import read_log
from eps_rt.segments import detect_manoeuvres
from eps_rt.synthlog import pi_artifact_bytes, write_lockstep_log


def _log(path: Path, n_cycles: int, events: list[tuple[float, str, str]]) -> Path:
    def reference(t_s: float) -> float:
        return 1.0 if t_s >= 0.3 else 0.0

    write_lockstep_log(path, pi_artifact_bytes(), reference, n_cycles, events=events)
    return path


@pytest.mark.parametrize(("kind", "detail"), [
    ("manoeuvre_stop", "step_1nm"), ("manoeuvre", "step_1nm done"),
    ("manoeuvre", "step_1nm finished"), ("manoeuvre_end", "step_1nm")])
def test_stop_done_and_finished_end_a_manoeuvre_as_end_does(tmp_path: Path, kind: str,
                                                             detail: str) -> None:
    """The module docstring: ``end`` or ``stop`` in kind or detail ends it (and ``done``,
    ``finished``). Ended 0.4 s into the 0.6 s step: the segment stops there, 0.2 s short."""
    log = _log(tmp_path / "ended.mcap", 1200,
               [(0.2, "manoeuvre_start", "step_1nm"), (0.6, kind, detail)])
    (segment,) = detect_manoeuvres(read_log(log))
    assert (segment.t_start_s, segment.t_end_s) == pytest.approx((0.2, 0.6), abs=1e-12)
    assert segment.missing_s == pytest.approx(0.2, abs=1e-9) and not segment.complete


@pytest.mark.parametrize(("n_cycles", "missing_s"), [(801, 0.0), (800, 0.001)])
def test_a_log_one_sample_short_of_the_manoeuvre_is_incomplete(tmp_path: Path,
                                                               n_cycles: int,
                                                               missing_s: float) -> None:
    """step_1nm from 0.2 s ends at 0.8 s. A 1 kHz log whose last cycle is at 0.800 s holds
    it; one whose last cycle is at 0.799 s lacks a whole sample (more than the half sample a
    grid may end early), so that segment is incomplete by 1 ms."""
    log = _log(tmp_path / "short.mcap", n_cycles, [(0.2, "manoeuvre_start", "step_1nm")])
    (segment,) = detect_manoeuvres(read_log(log))
    assert segment.t_start_s == pytest.approx(0.2, abs=1e-12)
    assert segment.missing_s == pytest.approx(missing_s, abs=1e-9)
    assert segment.complete is (missing_s == 0.0)


@pytest.mark.parametrize("t_start_s", [-0.5, 0.999, float("nan")])
def test_a_t_start_outside_the_logged_cycles_is_refused(tmp_path: Path,
                                                        t_start_s: float) -> None:
    """--t-start must lie in [first cycle, last cycle): before the log (-0.5 s), at its last
    cycle (0.999 s of a 1000-cycle log) or NaN is a one-line ConfigError naming the span."""
    from eps_rt.errors import ConfigError

    log = read_log(_log(tmp_path / "span.mcap", 1000, []))
    with pytest.raises(ConfigError, match=r"\(--t-start\) outside the logged cycles, "
                                          r"0\.000\.\.0\.999 s"):
        detect_manoeuvres(log, "step_1nm", t_start_s)
    (segment,) = detect_manoeuvres(log, "step_1nm", 0.0)
    assert (segment.t_start_s, segment.source) == (0.0, "--scenario")


def test_a_segment_starts_at_its_events_cycle_and_holds_that_sample(tmp_path: Path) -> None:
    """An event written at 0.2005 s is logged with the first cycle at or after it (0.201 s
    at 1 kHz) and that cycle number: the segment starts at the cycle's own time, so its
    series begins with that sample at exactly t = 0 (not 0.5 ms before it, which would move
    every instant of the manoeuvre, the step's sample to the wrong side of t_step)."""
    from eps_rt.mcaplog import TOPIC_CYCLE
    from eps_rt.segments import segment_series

    log = read_log(_log(tmp_path / "between.mcap", 1200,
                        [(0.2005, "manoeuvre_start", "step_1nm")]))
    (segment,) = detect_manoeuvres(log)
    assert segment.t_start_s == pytest.approx(0.201, abs=1e-12)
    t_s, _, _ = segment_series(log.table(TOPIC_CYCLE), segment)
    assert t_s[0] == 0.0 and t_s[1] == 0.001
    assert t_s.size == 601 and t_s[-1] == 0.6                  # 0..0.6 s inclusive


def test_segments_come_in_the_order_they_started(tmp_path: Path) -> None:
    """A step from 0.2 s without an end event (it lasts its 0.6 s) and a 1 Hz sine from
    1.0 s ended at 4.0 s: the ended one is found first, the list is still by start time."""
    log = _log(tmp_path / "order.mcap", 4500,
               [(0.2, "manoeuvre_start", "step_1nm"), (1.0, "manoeuvre_start", "sine_1hz"),
                (4.0, "manoeuvre_end", "sine_1hz")])
    segments = detect_manoeuvres(read_log(log))
    assert [(s.name, round(s.t_start_s, 9)) for s in segments] == [("step_1nm", 0.2),
                                                                    ("sine_1hz", 1.0)]
