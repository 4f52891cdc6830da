"""Real-time set-up: applied and restored on the calling thread; refusals reported once."""

from __future__ import annotations

import gc
import math
import os
from pathlib import Path

import pytest

from eps_rt.errors import ConfigError
from eps_rt.rt import (
    RealTime,
    RtConfig,
    RtError,
    check_fifo_spin,
    current_settings,
    enter_realtime,
    fifo_spin_limit_us,
    spin_us_argument,
)

needs_root = pytest.mark.skipif(os.geteuid() != 0, reason="SCHED_FIFO and mlockall need root")


@needs_root
def test_settings_apply_and_restore() -> None:
    before = current_settings()
    reports: list[tuple[str, str]] = []
    rt = RealTime(RtConfig(priority=10, cpu=-1, timer_slack_ns=1),
                  report=lambda s, r: reports.append((s, r)))
    with rt:
        rt.enter_loop()
        inside = current_settings()
        assert rt.applied == ["sched_fifo", "affinity", "mlockall", "timer_slack", "gc"]
    after = current_settings()
    assert inside["policy"] == os.SCHED_FIFO and inside["priority"] == 10
    assert inside["affinity"] == [max(before["affinity"])]
    assert inside["timer_slack_ns"] in (0, 1)      # recent kernels give RT tasks no slack
    assert inside["gc_enabled"] is False
    assert after == before and reports == []
    assert gc.get_freeze_count() == 0


@needs_root
def test_enter_realtime_pins_to_the_cpu_asked_and_restores() -> None:
    """What ``eps-sim run --rt --cpu N`` and ``eps-rt hil --rt --cpu N`` apply."""
    before = current_settings()
    said: list[str] = []
    cpu = min(before["affinity"])
    rt = enter_realtime(0, cpu, said.append)
    try:
        inside = current_settings()
        assert inside["policy"] == os.SCHED_FIFO and inside["affinity"] == [cpu]
        assert inside["gc_enabled"] is False and rt.config.spin_us == 0
    finally:
        rt.restore()
    assert current_settings() == before and said == []


@needs_root
def test_timer_slack_of_a_normal_thread() -> None:
    before = current_settings()["timer_slack_ns"]
    with RealTime(RtConfig(sched_fifo=False, cpu=-2, mlockall=False, timer_slack_ns=1,
                           gc_freeze=False)) as rt:
        assert rt.applied == ["timer_slack"]
        assert current_settings()["timer_slack_ns"] == 1
    assert current_settings()["timer_slack_ns"] == before


@needs_root
def test_refused_setting_is_reported_once_and_fatal_only_when_required() -> None:
    reports: list[tuple[str, str]] = []
    cpu = os.cpu_count() + 7                                   # no such CPU: EINVAL
    with RealTime(RtConfig(sched_fifo=False, cpu=cpu, mlockall=False,
                                           timer_slack_ns=0, gc_freeze=False),
                  report=lambda s, r: reports.append((s, r))) as rt:
        assert rt.applied == [] and list(rt.refused) == ["affinity"]
    assert len(reports) == 1 and reports[0][0] == "affinity"
    assert f"sched_setaffinity({{{cpu}}})" in reports[0][1]
    allowed = sorted(os.sched_getaffinity(0))
    cpus = f"{allowed[0]}-{allowed[-1]}" if len(allowed) > 1 else f"{allowed[0]}"
    if allowed == list(range(allowed[0], allowed[-1] + 1)):   # contiguous, as here
        # the reason names the CPUs that exist for it, not only EINVAL (a typo'd rt.cpu)
        assert reports[0][1] == (f"sched_setaffinity({{{cpu}}}): Invalid argument (this "
                                 f"process may run on CPUs {cpus})")
    before = current_settings()
    strict = RealTime(RtConfig(sched_fifo=True, priority=5, cpu=cpu, mlockall=False,
                               timer_slack_ns=0, gc_freeze=False, required=("affinity",)))
    with pytest.raises(RtError, match=r"required real-time setting affinity refused"):
        strict.apply_process()
    assert current_settings() == before                     # what was applied is undone


@needs_root
def test_a_restore_the_os_refuses_is_reported_and_the_rest_still_restored() -> None:
    """The saved affinity names a CPU that no longer exists (a cpuset shrunk during the
    run): the kernel refuses it; restore reports that and still undoes the scheduling."""
    before = current_settings()
    reports: list[tuple[str, str]] = []
    rt = RealTime(RtConfig(priority=10, cpu=-1, timer_slack_ns=1),
                  report=lambda s, r: reports.append((s, r)))
    rt.apply_process()
    rt.enter_loop()
    assert current_settings()["policy"] == os.SCHED_FIFO
    rt._saved["affinity"] = {4095}               # not a CPU of this machine
    rt.restore()                                 # no exception
    assert [s for s, _ in reports] == ["restoring affinity"]
    assert current_settings()["policy"] == before["policy"]      # the step after it ran
    os.sched_setaffinity(0, before["affinity"])


def test_cpu_lists_read_as_the_kernel_writes_them() -> None:
    from eps_rt.rt import _cpu_list

    assert _cpu_list({0}) == "0"
    assert _cpu_list({0, 1, 2, 5}) == "0-2,5"
    assert _cpu_list({3, 1, 7, 8, 9}) == "1,3,7-9"


def test_spin_argument_minus_one_is_the_default_spin() -> None:
    """--spin-us -1 (or none) is default_spin_us of the period, as rt.spin_us = -1 is: 450 us
    at 1 and 2 ms, 45 % of 0.5 ms; 0 is no spin; below -1 is refused in one line."""
    assert [spin_us_argument(v, 1e-3) for v in (None, -1, 0, 120)] == [450, 450, 0, 120]
    assert spin_us_argument(-1, 5e-4) == 225 and spin_us_argument(-1, 2e-3) == 450
    assert spin_us_argument(999, 1e-3) == 999
    with pytest.raises(ConfigError, match="--spin-us 1000: must be below the period"):
        spin_us_argument(1000, 1e-3)      # never sleeps: a core spun flat out
    with pytest.raises(ConfigError, match=r"--spin-us -2: must be >= 0 us, or -1"):
        spin_us_argument(-2, 1e-3)


def test_a_fifo_spin_beyond_half_the_period_is_refused_where_the_kernel_throttles() -> None:
    """Half the period (500 us at 1 kHz) where sched_rt_runtime_us >= 0 (the default), no
    bound where it is -1; the bound itself is allowed."""
    limit = fifo_spin_limit_us(1e-3)
    if math.isinf(limit):
        check_fifo_spin(10**6, 1e-3)
        return
    assert limit == 500.0
    check_fifo_spin(500, 1e-3)
    with pytest.raises(ConfigError, match=r"--spin-us 501: must be <= 500 us \(half the "):
        check_fifo_spin(501, 1e-3)


def test_rt_priority_is_1_to_99() -> None:
    assert RtConfig(priority=1).priority == 1 and RtConfig(priority=99).priority == 99
    for bad in (0, 100):
        with pytest.raises(ConfigError, match=rf"rt.priority = {bad}: must be within 1..99"):
            RtConfig(priority=bad)


def _locked_kib() -> int:
    """VmLck of this process [kB] (pages mlockall holds)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmLck:"):
            return int(line.split()[1])
    raise AssertionError("no VmLck in /proc/self/status")


@needs_root
def test_restore_unlocks_memory_and_leaves_a_disabled_collector_disabled() -> None:
    """restore undoes exactly what was applied: the pages mlockall locked are unlocked
    (VmLck back to its value before), and a collector that was off before the loop stays
    off (gc.enable only if it was enabled)."""
    before = _locked_kib()
    rt = RealTime(RtConfig(sched_fifo=False, cpu=-2, timer_slack_ns=0))
    gc.disable()
    try:
        rt.apply_process()
        rt.enter_loop()
        assert rt.applied == ["mlockall", "gc"] and _locked_kib() > before
        rt.restore()
        assert _locked_kib() == before
        assert gc.isenabled() is False and gc.get_freeze_count() == 0
    finally:
        gc.enable()
