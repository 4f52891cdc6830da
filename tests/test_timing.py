"""Ticker on absolute deadlines (fake clock: no timing assertions) and the latency histogram."""

from __future__ import annotations

import math

import numpy as np
import pytest

from eps_rt.timing import LatencyStats, Ticker

PERIOD = 1_000_000


class FakeClock:
    """Monotonic ns clock that advances by ``step_ns`` per read and jumps on sleep."""

    def __init__(self, start_ns: int = 0, step_ns: int = 1_000) -> None:
        self.now = start_ns
        self.step_ns = step_ns
        self.sleeps: list[float] = []
        self.oversleep_ns = 0

    def __call__(self) -> int:
        self.now += self.step_ns
        return self.now

    def sleep(self, seconds: float) -> None:
        self.sleeps.append(seconds)
        self.now += int(seconds * 1e9) + self.oversleep_ns


def test_sleeps_until_spin_window_then_spins_to_the_deadline() -> None:
    clock = FakeClock()
    ticker = Ticker(PERIOD, spin_ns=200_000, start_ns=PERIOD, clock=clock, sleep=clock.sleep)
    tick = ticker.wait()
    assert (tick.index, tick.deadline_ns, tick.missed) == (0, PERIOD, 0)
    assert 0 <= tick.lateness_ns <= clock.step_ns          # spun to within one clock read
    assert clock.sleeps[0] == pytest.approx((PERIOD - 200_000 - 1_000) * 1e-9)


def test_deadlines_stay_on_the_grid_after_a_late_cycle() -> None:
    clock = FakeClock()
    ticker = Ticker(PERIOD, spin_ns=100_000, start_ns=PERIOD, clock=clock, sleep=clock.sleep)
    ticker.wait()
    clock.now += 700_000                                    # a slow cycle, inside the period
    tick = ticker.wait()
    assert tick.deadline_ns == 2 * PERIOD and tick.missed == 0
    clock.now += 3_500_000                                  # a stall of 3.5 periods
    tick = ticker.wait()
    assert tick.missed == 2 and ticker.overruns == 2
    assert tick.index == 4 and tick.deadline_ns == 5 * PERIOD  # skipped 3 and 4, runs late
    tick = ticker.wait()
    assert (tick.index, tick.deadline_ns) == (5, 6 * PERIOD)   # back on the grid: no drift


def test_a_late_sleep_is_lateness_not_drift() -> None:
    clock = FakeClock()
    clock.oversleep_ns = 300_000                            # the OS wakes us 300 us late
    ticker = Ticker(PERIOD, spin_ns=100_000, start_ns=PERIOD, clock=clock, sleep=clock.sleep)
    ticks = [ticker.wait() for _ in range(50)]
    assert [t.deadline_ns for t in ticks] == [PERIOD * (k + 1) for k in range(50)]
    assert all(199_000 <= t.lateness_ns <= 201_000 for t in ticks)
    assert ticker.overruns == 0


def _quantile(values: np.ndarray, q: float) -> float:
    """The inverted-CDF quantile (the smallest value with at least q % of the values at or
    below it) of q's decimal value: numpy's method="inverted_cdf" takes q / 100 * n in
    doubles, one rank high where that is 1998.0000000000002 for 99.9 % of 2000."""
    from fractions import Fraction

    rank = -(-Fraction(str(q)) * len(values) // 100)
    return float(np.sort(values)[max(int(rank), 1) - 1])


def test_histogram_percentiles_match_numpy_to_the_bin() -> None:
    rng = np.random.default_rng(1)
    values_ns = rng.exponential(20_000.0, 20_000).astype(np.int64)   # mean 20 us
    stats = LatencyStats(max_us=1000)
    for v in values_ns:
        stats.add(int(v))
    s = stats.summary()
    for key, q in (("p50_us", 50), ("p99_us", 99), ("p999_us", 99.9)):
        exact = _quantile(values_ns / 1000.0, q)
        assert exact <= s[key] <= exact + 1.0 + 1e-9          # upper edge of a 1 us bin
    assert s["max_us"] == pytest.approx(values_ns.max() / 1000.0)
    assert s["n"] == 20_000


def test_histogram_overflow_reports_the_true_maximum() -> None:
    stats = LatencyStats(max_us=100)
    for v in (5_000, 7_000, 2_500_000):                     # 5 us, 7 us, 2.5 ms
        stats.add(v)
    assert stats.percentile_us(100) == pytest.approx(2500.0)
    assert stats.percentile_us(50) == 8.0


def _sync_run(arrivals_ns: list[int], timeout_ns: int = 10**12) -> tuple[list, int]:
    """eps_rt.loop's --sync decisions on given sensor-frame arrival times (no clock): per
    cycle, frames before its slot are kept for it, the first one in its slot runs it, none
    by deadline + timeout runs it on the clock. Returns the sensor ticks and the number of
    clock fallbacks."""
    from eps_rt.loop import sensor_tick, sync_trigger

    ticker = Ticker(PERIOD, start_ns=0, clock=lambda: 0)
    ticks, fallbacks, locked, i, n = [], 0, False, 0, len(arrivals_ns)
    while i < n:
        index = ticker.next_index
        limit = ticker.deadline_ns(index) + timeout_ns
        while i < n and arrivals_ns[i] < limit and not sync_trigger(
                ticker, index, arrivals_ns[i], locked):
            i += 1                                       # kept for this cycle
        if i < n and arrivals_ns[i] < limit:
            ticks.append(sensor_tick(ticker, index, arrivals_ns[i], locked))
            locked = True
            i += 1
        else:
            ticker.skip_to(index + 1)                    # the clock ran it (timeout < period)
            fallbacks += 1
    return ticks, fallbacks


@pytest.mark.parametrize("ppm", [-100.0, 100.0])
def test_sync_grid_follows_an_ecu_clock_a_little_off(ppm: float) -> None:
    """ECU crystals differ from the host's by tens of ppm: the grid follows the frames'
    phase, so over 20 s every frame runs a cycle in its own slot and no deadline counts as
    missed (a fixed grid let the frames drift through the slots: deadlines missed at one
    half-period edge, frames taken for the next slot at the other)."""
    rng = np.random.default_rng(7)
    n = 20_000
    period_ecu = PERIOD * (1 - ppm * 1e-6)
    jitter = rng.uniform(-0.05, 0.05, n) * PERIOD
    arrivals = [int(0.45 * PERIOD + i * period_ecu + j) for i, j in enumerate(jitter)]
    ticks, fallbacks = _sync_run(arrivals)
    assert len(ticks) == n and fallbacks == 0
    assert sum(t.missed for t in ticks) == 0


def test_sync_frame_later_than_the_timeout_does_not_shift_the_next_cycles() -> None:
    """A frame later than sync_timeout (its cycle already ran on the clock) is kept for the
    next cycle but does not run it: the next frames still run their own slots at once."""
    arrivals = [i * PERIOD for i in range(200)]
    arrivals[100] += PERIOD // 4                         # 250 us late, timeout 200 us
    ticks, fallbacks = _sync_run(arrivals, timeout_ns=PERIOD // 5)
    assert fallbacks == 1 and len(ticks) == 199
    assert [t.index for t in ticks] == [i for i in range(200) if i != 100]
    assert all(t.wake_ns == arrivals[t.index] for t in ticks)     # none waited
    assert sum(t.missed for t in ticks) == 0


def test_sync_runs_at_most_one_cycle_per_period_behind_a_faster_ecu() -> None:
    """An ECU at 2.5 times the loop rate: one cycle per period (SYNC_SLEW aside), not one
    per frame."""
    from eps_rt.loop import SYNC_SLEW

    arrivals = [int(i * 0.4 * PERIOD) for i in range(10_000)]        # 4000 periods
    ticks, _ = _sync_run(arrivals)
    elapsed_periods = (ticks[-1].wake_ns - ticks[0].wake_ns) / PERIOD
    assert len(ticks) <= elapsed_periods / (1 - SYNC_SLEW) + 2
    assert len(ticks) >= 0.99 * elapsed_periods


def test_waking_exactly_one_period_late_misses_that_deadline() -> None:
    """At deadline + period the next deadline has come: the late one is skipped and counted,
    and the tick is the next one, on time (not the old one a whole period late)."""
    ticker = Ticker(PERIOD, spin_ns=0, start_ns=PERIOD, clock=lambda: 2 * PERIOD,
                    sleep=lambda s: None)
    tick = ticker.wait()
    assert (tick.index, tick.deadline_ns, tick.missed, tick.lateness_ns) == (1, 2 * PERIOD, 1, 0)
    assert ticker.overruns == 1 and ticker.next_index == 2


def test_skip_to_never_rewinds_the_grid() -> None:
    ticker = Ticker(PERIOD, start_ns=0, clock=lambda: 0)
    ticker.skip_to(5)
    ticker.skip_to(3)                                   # a stale trigger: no index twice
    assert ticker.next_index == 5


@pytest.mark.parametrize("spin_ns", [-100_000, 5 * PERIOD])
def test_a_spin_outside_0_to_one_period_is_clamped(spin_ns: int) -> None:
    """A negative spin would sleep past the deadline (100 us late here); one longer than the
    period is one period."""
    clock = FakeClock()
    ticker = Ticker(PERIOD, spin_ns=spin_ns, start_ns=PERIOD, clock=clock, sleep=clock.sleep)
    assert ticker.spin_ns == (0 if spin_ns < 0 else PERIOD)
    tick = ticker.wait()
    assert 0 <= tick.lateness_ns <= clock.step_ns


def test_negative_latencies_count_in_the_first_bin() -> None:
    """LatencyStats.add: negative values count as 0 (a clock read before the deadline)."""
    stats = LatencyStats(max_us=100)
    stats.add(-5_000)
    stats.add(-1)
    assert stats.counts[0] == 2 and stats.counts[1:].sum() == 0
    assert stats.percentile_us(100) == 0.0 and stats.histogram() == {"0": 2}


def test_mean_from_a_histogram_by_hand() -> None:
    """from_histogram knows each value only to its bin, and the largest exactly: each value
    counts at the middle of what is known of it. Bins of 1 us up to max_us = 10, the last one
    open (10 us and beyond), max_seen_us = 25: the two values beyond 10 us are 25 us and one
    somewhere in [10, 25] us (17.5); the fine bins count at their mid-points.
    (2 * 0.5 + 3.5 + 3 * 7.5 + 25 + 17.5) / 8 = 69.5 / 8 = 8.6875 us."""
    stats = LatencyStats.from_histogram({"0": 2, "3": 1, "7": 3, "10": 2}, 25.0, max_us=10)
    s = stats.summary()
    assert s["n"] == 8 and s["max_us"] == 25.0
    assert s["mean_us"] == pytest.approx(69.5 / 8, abs=1e-12)
    # one 2.5 ms stall beyond a 1 ms histogram is 2500 us, not the 1000.5 of an open bin's edge
    stall = LatencyStats.from_histogram({"5": 99, "1000": 1}, 2500.0, max_us=1000)
    assert stall.summary()["mean_us"] == pytest.approx((99 * 5.5 + 2500.0) / 100, abs=1e-12)
    # the largest value in a fine bin: 5.75 us, and the other one of its bin in [5, 5.75] us
    fine = LatencyStats.from_histogram({"2": 1, "5": 2}, 5.75, max_us=10)
    assert fine.summary()["mean_us"] == pytest.approx((2.5 + 5.75 + 5.375) / 3, abs=1e-12)
    assert fine.percentile_us(100) == 5.75 and stall.percentile_us(100) == 2500.0


def test_mean_from_a_histogram_is_the_live_mean_to_half_a_bin() -> None:
    """Values below max_us: the rebuilt mean is within 0.5 us of the exact one; a negative
    value counts as 0 in the mean as in its bin (as the C loop of eps-rt bench clamps it)."""
    rng = np.random.default_rng(7)
    live = LatencyStats(max_us=500)
    for v in rng.exponential(40_000.0, 2000).astype(np.int64).clip(0, 499_000):
        live.add(int(v))
    rebuilt = LatencyStats.from_histogram(live.histogram(), live.max_seen_us, max_us=500)
    assert abs(rebuilt.summary()["mean_us"] - live.summary()["mean_us"]) <= 0.5
    negative = LatencyStats(max_us=100)
    negative.add(-5_000)
    negative.add(3_000)
    assert negative.summary()["mean_us"] == pytest.approx(1.5)


@pytest.mark.parametrize(("period_ns", "spin_ns"), [
    (1_000_000, 450_000), (2_000_000, 450_000), (500_000, 225_000)])
def test_the_default_spin_is_the_services(period_ns: int, spin_ns: int) -> None:
    """A Ticker made without a spin spins as eps-rt run does by default (rt.spin_us = -1);
    before, 200 us, the old default that missed this VM's wake-up latency (p99 130 us late
    against 1 us at 450 us, deploy/REALTIME.md)."""
    assert Ticker(period_ns, start_ns=0, clock=lambda: 0).spin_ns == spin_ns


def test_next_slot_start_by_hand_for_12_5_periods_per_slot() -> None:
    """A 10 ms frame at 1250 Hz: slots of 12.5 periods, slot n starting at ceil(12.5 n):
    0, 13, 25, 38, 50. The next slot after period k starts at the first of those beyond k's
    slot; at a whole number of periods (10) it is plain multiples."""
    from fractions import Fraction

    from eps_rt.timing import next_slot_start

    p = Fraction(25, 2)
    assert [next_slot_start(k, p) for k in (0, 12, 13, 24, 25, 37, 38, 49)] == [
        13, 13, 25, 25, 38, 38, 50, 50]
    assert [next_slot_start(k, Fraction(10)) for k in (0, 9, 10, 19, 20)] == [10, 10, 20, 20, 30]


def test_the_first_deadline_is_one_period_after_construction_by_default() -> None:
    ticker = Ticker(PERIOD, spin_ns=0, clock=lambda: 5_000_000)
    assert ticker.start_ns == 5_000_000 + PERIOD and ticker.deadline_ns(3) == 5_000_000 + 4 * PERIOD


def test_the_0th_percentile_is_the_smallest_values_bin() -> None:
    stats = LatencyStats(max_us=100)
    for value_ns in (5_200, 7_900, 7_100):
        stats.add(value_ns)
    assert stats.percentile_us(0) == 6.0 and stats.percentile_us(100) == 7.9
    # rank 1.5: the second value's bin, 7 us, whose top 8 us lies above the largest value
    assert stats.percentile_us(50) == 7.9


def test_a_negative_bin_of_a_histogram_counts_in_the_first() -> None:
    """from_histogram clamps bins as add does values: a bin "-3" (a C loop's clamp missed)
    is the 0 us bin, not the third from the end."""
    stats = LatencyStats.from_histogram({"-3": 2, "4": 1}, 4.5, max_us=10)
    assert stats.counts[0] == 2 and stats.counts[4] == 1 and stats.counts[-3] == 0
    assert stats.n == 3 and stats.percentile_us(50) == 1.0


def test_a_percentile_is_an_upper_bound_no_higher_than_the_largest_value() -> None:
    """The top of the bin holding the quantile, but never above the maximum: a short run
    printed "lateness p50 1 us, p99 3 us, max 2 us" (the 2 us bin's top beside a 2.4 us max)."""
    rng = np.random.default_rng(11)
    for n in (3, 50, 2_000):
        values_ns = np.round(rng.lognormal(1.0, 1.0, n) * 1000).astype(int)
        stats = LatencyStats(max_us=100)
        for v in values_ns:
            stats.add(int(v))
        top = float(values_ns.max()) / 1000.0
        for q in (0.0, 50.0, 99.0, 99.9, 100.0):
            p = stats.percentile_us(q)
            exact = _quantile(values_ns / 1000.0, q)
            assert exact <= p <= top
    short = LatencyStats()
    for v in (1_200, 2_400, 2_100):
        short.add(v)
    assert short.summary()["p99_us"] == 2.4 == short.summary()["max_us"]


def test_a_wait_shorter_than_the_spin_window_still_sleeps_to_its_start() -> None:
    """Woken 300 us before the deadline with a 200 us spin: it sleeps the 100 us to the
    spin window and spins only the last 200 us (busy-waiting the whole 300 us takes that CPU
    time from the ECU simulator and the log writer on a 2-CPU bench PC)."""
    clock = FakeClock(start_ns=PERIOD - 300_000 - 1_000)
    ticker = Ticker(PERIOD, spin_ns=200_000, start_ns=PERIOD, clock=clock, sleep=clock.sleep)
    tick = ticker.wait()
    assert clock.sleeps == [pytest.approx(100_000 * 1e-9)]
    assert (tick.index, tick.missed) == (0, 0) and 0 <= tick.lateness_ns <= clock.step_ns


def test_the_overflow_bin_survives_the_round_trip_to_eps_rt_bench() -> None:
    """eps-rt run's summary carries histogram() and eps-rt bench rebuilds it with
    from_histogram: values beyond max_us are in the last bin's key, so the rebuilt n, the
    percentiles and the mean count them (a 50 ms stall is not left out of the bench's table).
    Mean: 3.5 for the 3 us value; 12 us somewhere in [10, 50] (30); 50 exactly: 83.5 / 3."""
    live = LatencyStats(max_us=10)
    for value_ns in (3_000, 12_000, 50_000):
        live.add(value_ns)
    assert live.histogram() == {"3": 1, "10": 2}
    rebuilt = LatencyStats.from_histogram(live.histogram(), live.max_seen_us, max_us=10)
    s = rebuilt.summary()
    assert s["n"] == 3 and s["max_us"] == 50.0 and s["p50_us"] == 50.0
    assert rebuilt.percentile_us(33) == 4.0
    assert s["mean_us"] == pytest.approx(83.5 / 3, abs=1e-12)


def test_histogram_keys_that_clamp_to_one_bin_add_up() -> None:
    """A C loop's histogram may hold bins below 0 or beyond max_us; each clamps into the first
    or the last bin, which then holds all of them, not the last key read."""
    stats = LatencyStats.from_histogram({"-1": 2, "0": 1, "10": 1, "12": 3, "4": 1}, 20.0,
                                        max_us=10)
    assert stats.counts[0] == 3 and stats.counts[10] == 4 and stats.counts[4] == 1
    assert stats.n == 8 and stats.percentile_us(25) == 1.0 and stats.percentile_us(50) == 5.0
    assert stats.percentile_us(75) == 20.0


def test_the_mean_of_a_histogram_whose_values_are_all_below_1_us() -> None:
    """Two values in the 0 us bin, the largest 0.4 us: it counts at 0.4 and the other at the
    middle of [0, 0.4]: mean (0.4 + 0.2) / 2 = 0.3 us, not the bin's middle 0.5 us, which
    lies above the largest value."""
    stats = LatencyStats.from_histogram({"0": 2}, 0.4, max_us=10)
    assert stats.summary()["mean_us"] == pytest.approx(0.3, abs=1e-12)
    assert stats.percentile_us(100) == 0.4


def test_an_empty_histogram_has_no_figures_not_zeros() -> None:
    """No value counted (a phase that ran no cycle): mean and percentiles are NaN, 'nan' in
    eps-rt bench's table; a p99 of 0 us would read as a phase meeting every target."""
    for stats in (LatencyStats(), LatencyStats.from_histogram({}, 0.0)):
        s = stats.summary()
        assert s["n"] == 0 and s["max_us"] == 0.0
        assert all(math.isnan(s[key]) for key in ("mean_us", "p50_us", "p99_us", "p999_us"))


def test_p99_9_of_a_round_number_of_cycles_is_not_one_rank_too_high() -> None:
    """p99.9 of 60,000 cycles (a minute at 1 kHz) is the 59,940th value: 99.9 / 100 * 60000
    in doubles is 59940.00000000001, which made it the 59,941st, here a tail value 35 us
    higher. The rank is q's decimal value times n, exactly."""
    stats = LatencyStats()
    for value_ns in [5_000] * 59_940 + [40_000] + [80_000] * 59:
        stats.add(value_ns)
    assert stats.n == 60_000 and stats.percentile_us(99.9) == 6.0
    assert stats.percentile_us(99.95) == 80.0 and stats.percentile_us(99.91) == 80.0
    short = LatencyStats()                      # 2,000: the 1,998th value, 40 us
    for value_ns in [5_000] * 1997 + [40_000, 80_000, 120_000]:
        short.add(value_ns)
    assert short.summary()["p999_us"] == 41.0 and short.percentile_us(99.95) == 81.0
    assert short.percentile_us(99.9001) == 81.0   # above 1998 by a hair: the next value
