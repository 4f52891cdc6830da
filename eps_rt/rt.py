"""Real-time set-up of the loop's thread: SCHED_FIFO, CPU affinity, mlockall, timer slack, gc.

Each setting is on by default and switchable (config ``[rt]``, flags of ``eps-rt run``). One
the OS refuses (no CAP_SYS_NICE, RLIMIT_MEMLOCK, a container's cgroup) is reported once and
the service carries on, unless it is listed in ``required``: then :class:`RtError` stops the
start, before any frame is sent. :class:`RealTime` is a context manager that restores the
previous policy, affinity, memory locking, timer slack and gc on exit, so the in-process
demo and the tests leave the interpreter as they found it.

Measured on this 2-core VM (DESIGN.md): sleep-then-spin with SCHED_FIFO, mlockall and a 1 ns
timer slack gave a wake-up lateness p99 of 8 µs against 236 µs for a plain ``time.sleep``.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from types import TracebackType
from typing import Any

from eps_rt.errors import ConfigError, EpsRtError

MCL_CURRENT = 1
MCL_FUTURE = 2
PR_SET_TIMERSLACK = 29
PR_GET_TIMERSLACK = 30
SETTINGS = ("sched_fifo", "affinity", "mlockall", "timer_slack", "gc")

FIFO_SPIN_SHARE = 0.5
"""Largest spin before a deadline under SCHED_FIFO, as a share of the period. A real-time
thread busy for more than ``sched_rt_runtime_us`` of each ``sched_rt_period_us`` (950 ms of
every second by default) is stopped by the kernel for the rest of that second; spin plus the
cycle's work must stay well below that (measured here: ``eps-rt replay --to-bus`` spinning
through its frames stalled 30-50 ms once a second). Half a period leaves the work the other
half."""


DEFAULT_SPIN_SHARE = 0.45
DEFAULT_SPIN_MAX_US = 450
"""The default spin: 45 % of the period, at most 450 µs (see :func:`default_spin_us`)."""


def default_spin_us(period_s: float) -> int:
    """The default busy-wait before each deadline [µs] of a loop of ``period_s`` [s].

    A loop meets its deadline by spinning only if it wakes from its sleep before the spin
    begins; the spin must cover the host's wake-up latency. On this project's 2-core VM the C
    ``clock_nanosleep`` loop with SCHED_FIFO, mlockall and 1 ns slack wakes p99 336-384 /
    p99.9 488-536 µs late (``eps-rt bench``), and the service at 1 kHz, 60 s, logging on,
    measured lateness p99 130 / p99.9 256 µs with a 200 µs spin, p99 1 / p99.9 8 µs with
    450 µs. 45 % of the period stays below the half period a SCHED_FIFO loop may spin
    (:data:`FIFO_SPIN_SHARE`); 450 µs bounds it at slower rates, where the latency to cover
    is the same. The cost is a core's time: on a bench PC with a PREEMPT_RT kernel (wake-up
    latency of tens of µs) a shorter ``rt.spin_us`` serves as well.
    """
    return int(min(DEFAULT_SPIN_MAX_US, math.floor(DEFAULT_SPIN_SHARE * period_s * 1e6)))


def spin_us_argument(spin_us: int | None, period_s: float) -> int:
    """``--spin-us`` of ``eps-sim run`` and ``eps-rt hil`` [µs]: None or -1 is the default
    (:func:`default_spin_us` of ``period_s``), as ``rt.spin_us = -1`` is in ``eps-rt run``.

    Raises
    ------
    ConfigError
        Below -1, or a whole period or more (the loop would never sleep and spin a core flat
        out; with SCHED_FIFO :func:`check_fifo_spin` bounds it lower).
    """
    if spin_us is None or spin_us == -1:
        return default_spin_us(period_s)
    if spin_us < 0:
        raise ConfigError(f"--spin-us {spin_us}: must be >= 0 us, or -1 for the default")
    if spin_us >= period_s * 1e6:
        raise ConfigError(f"--spin-us {spin_us}: must be below the period ({period_s * 1e6:g} "
                          f"us): a spin of a whole period never sleeps")
    return int(spin_us)


def fifo_spin_limit_us(period_s: float) -> float:
    """The longest spin [us] a SCHED_FIFO loop of ``period_s`` [s] may have: half the period
    where the kernel throttles real-time threads, unbounded (inf) where it does not
    (``/proc/sys/kernel/sched_rt_runtime_us = -1``)."""
    try:
        with open("/proc/sys/kernel/sched_rt_runtime_us") as f:
            throttled = int(f.read().strip()) >= 0
    except (OSError, ValueError):
        throttled = True                # not Linux, or unreadable: assume the default
    return FIFO_SPIN_SHARE * period_s * 1e6 if throttled else float("inf")


def check_fifo_spin(spin_us: int, period_s: float, period_name: str = "period") -> None:
    """Refuse ``--spin-us`` beyond :func:`fifo_spin_limit_us` for a tool run with ``--rt``.

    Raises
    ------
    ConfigError
        One line naming the flag, the bound and why.
    """
    limit = fifo_spin_limit_us(period_s)
    if spin_us > limit:
        raise ConfigError(f"--spin-us {spin_us}: must be <= {limit:g} us (half the "
                          f"{period_name}) with --rt: a real-time thread that hardly sleeps "
                          f"is throttled by the kernel for 50 ms of each second")


class RtError(EpsRtError):
    """A real-time setting listed as required was refused by the OS."""


@dataclass(frozen=True)
class RtConfig:
    """Real-time settings (config section ``[rt]``).

    Attributes
    ----------
    sched_fifo : bool
        Run the loop's thread under SCHED_FIFO at ``priority``.
    priority : int
        SCHED_FIFO priority, 1..99 (below the kernel's threaded IRQs at 50 is usual for
        user loops that must not starve the CAN driver's IRQ thread: default 49).
    cpu : int
        CPU to pin the loop's thread to; -1 picks the last allowed CPU, -2 leaves it alone.
    mlockall : bool
        Lock current and future pages (no page faults in the loop).
    timer_slack_ns : int
        prctl(PR_SET_TIMERSLACK) [ns]; 0 leaves it alone (the default slack is 50 µs).
    gc_freeze : bool
        gc.freeze() and gc.disable() while the loop runs (no collector pauses).
    spin_us : int
        Busy-wait before each deadline [µs] (see :mod:`eps_rt.timing`).
    required : tuple of str
        Settings (from :data:`SETTINGS`) whose refusal is fatal.
    """

    sched_fifo: bool = True
    priority: int = 49
    cpu: int = -1
    mlockall: bool = True
    timer_slack_ns: int = 1
    gc_freeze: bool = True
    spin_us: int = DEFAULT_SPIN_MAX_US
    required: tuple[str, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        if not 1 <= self.priority <= 99:
            raise ConfigError(f"rt.priority = {self.priority}: must be within 1..99")
        if self.cpu < -2:
            raise ConfigError(f"rt.cpu = {self.cpu}: a CPU number, -1 (auto) or -2 (leave)")
        if self.timer_slack_ns < 0:
            raise ConfigError(f"rt.timer_slack_ns = {self.timer_slack_ns}: must be >= 0")
        if self.spin_us < 0:
            raise ConfigError(f"rt.spin_us = {self.spin_us}: must be >= 0")
        bad = [r for r in self.required if r not in SETTINGS]
        if bad:
            raise ConfigError(f"rt.required: unknown setting {bad[0]!r} "
                              f"(known: {', '.join(SETTINGS)})")

    @classmethod
    def off(cls) -> RtConfig:
        """Every setting off (tests, lockstep simulation)."""
        return cls(sched_fifo=False, cpu=-2, mlockall=False, timer_slack_ns=0,
                   gc_freeze=False)


def _libc() -> ctypes.CDLL:
    return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)


def loop_cpu(cpu: int) -> int | None:
    """The CPU the loop is pinned to for a config value (None: not pinned)."""
    if cpu == -2:
        return None
    allowed = sorted(os.sched_getaffinity(0))
    return allowed[-1] if cpu == -1 else cpu


def _cpu_list(cpus: set[int]) -> str:
    """``{0, 1, 2, 5}`` as ``0-2,5`` (the kernel's cpulist format)."""
    runs: list[list[int]] = []
    for cpu in sorted(cpus):
        if runs and cpu == runs[-1][1] + 1:
            runs[-1][1] = cpu
        else:
            runs.append([cpu, cpu])
    return ",".join(f"{a}" if a == b else f"{a}-{b}" for a, b in runs)


class RealTime:
    """Apply :class:`RtConfig` to the calling thread; restore on :meth:`restore`.

    Attributes
    ----------
    applied : list of str
        Settings in effect.
    refused : dict of str to str
        Setting -> one-line reason, each reported once through ``report``.
    """

    def __init__(self, config: RtConfig, report=None) -> None:
        self.config = config
        self.applied: list[str] = []
        self.refused: dict[str, str] = {}
        self.cpu: int | None = None
        """The CPU the process was pinned to (None: not pinned)."""
        self._report = report or (lambda setting, reason: None)
        self._saved: dict[str, object] = {}

    def _refuse(self, setting: str, reason: str) -> None:
        self.refused[setting] = reason
        self._report(setting, reason)
        if setting in self.config.required:
            self.restore()
            raise RtError(f"required real-time setting {setting} refused: {reason}")

    def apply_process(self) -> None:
        """Settings of the process and its thread: policy, affinity, memory, slack."""
        cfg = self.config
        if cfg.sched_fifo:
            try:
                self._saved["sched"] = (os.sched_getscheduler(0), os.sched_getparam(0))
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(cfg.priority))
                self.applied.append("sched_fifo")
            except OSError as error:
                self._refuse("sched_fifo", f"sched_setscheduler(SCHED_FIFO, {cfg.priority}): "
                                           f"{error.strerror}")
        cpu = loop_cpu(cfg.cpu)
        if cpu is not None:
            try:
                self._saved["affinity"] = os.sched_getaffinity(0)
                os.sched_setaffinity(0, {cpu})
                self.applied.append("affinity")
                self.cpu = cpu
            except OSError as error:
                self._refuse("affinity", f"sched_setaffinity({{{cpu}}}): {error.strerror} "
                                         f"(this process may run on CPUs "
                                         f"{_cpu_list(os.sched_getaffinity(0))})")
        libc = _libc()
        if cfg.mlockall:
            if libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0:
                self._saved["mlockall"] = True
                self.applied.append("mlockall")
            else:
                self._refuse("mlockall", f"mlockall: {os.strerror(ctypes.get_errno())}")
        if cfg.timer_slack_ns:
            old = libc.prctl(PR_GET_TIMERSLACK, 0, 0, 0, 0)
            if libc.prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(cfg.timer_slack_ns), 0, 0, 0) == 0:
                self._saved["timer_slack"] = old
                self.applied.append("timer_slack")
            else:
                self._refuse("timer_slack", f"prctl(PR_SET_TIMERSLACK): "
                                            f"{os.strerror(ctypes.get_errno())}")

    def enter_loop(self) -> None:
        """Just before the loop: freeze and disable the garbage collector."""
        if self.config.gc_freeze:
            self._saved["gc"] = gc.isenabled()
            gc.collect()
            gc.freeze()
            gc.disable()
            self.applied.append("gc")

    def restore(self) -> None:
        """Undo what was applied (idempotent). A step the OS refuses (the cpuset shrank under
        the saved affinity, say) is reported and the others still run: the service is
        stopping, and a traceback here would hide its summary."""
        saved, self._saved = self._saved, {}
        if "gc" in saved:
            gc.unfreeze()
            if saved["gc"]:
                gc.enable()
        libc = None
        steps = []
        if "timer_slack" in saved:
            libc = libc or _libc()
            steps.append(("timer_slack", lambda: libc.prctl(
                PR_SET_TIMERSLACK, ctypes.c_ulong(int(saved["timer_slack"])), 0, 0, 0)))
        if "mlockall" in saved:
            libc = libc or _libc()
            steps.append(("mlockall", lambda: libc.munlockall()))
        if "affinity" in saved:
            steps.append(("affinity", lambda: os.sched_setaffinity(
                0, saved["affinity"])))  # type: ignore[arg-type]
        if "sched" in saved:
            policy, param = saved["sched"]  # type: ignore[misc]
            steps.append(("sched_fifo", lambda: os.sched_setscheduler(0, policy, param)))
        for setting, undo in steps:
            try:
                undo()
            except OSError as error:
                self._report(f"restoring {setting}", error.strerror or str(error))
        self.applied.clear()

    def __enter__(self) -> RealTime:
        self.apply_process()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.restore()


def add_rt_arguments(parser: Any, while_: str = "") -> None:
    """``--rt`` and ``--cpu`` of the helper processes (``eps-sim run``, ``eps-rt hil``).

    ``parser``: an ``argparse`` parser or argument group; ``while_``: when the settings apply
    (help text), e.g. ``"while the manoeuvre runs"``. The service has its own, fuller set
    (``eps-rt run --no-rt --priority --cpu ...``).
    """
    parser.add_argument("--rt", action="store_true",
                        help="SCHED_FIFO, mlockall, timer slack 1 ns, gc frozen"
                             + (f" {while_}" if while_ else "")
                             + " (needs privileges; refusals are reported, not fatal)")
    parser.add_argument("--cpu", type=int, default=None, metavar="N",
                        help="with --rt: CPU to pin to; -1 the last allowed (where eps-rt run "
                             "pins by default: give another when both run here), -2 leave (-1)")


def rt_cpu(args: Any) -> int:
    """The CPU of :func:`add_rt_arguments`' ``--cpu`` (default -1); refuses it without ``--rt``.

    The process is pinned only with ``--rt``, so a ``--cpu`` alone would be dropped without a
    word; ``eps-rt run`` refuses ``--cpu`` with ``--no-rt`` likewise.

    Raises
    ------
    ConfigError
        ``--cpu`` given without ``--rt``.
    """
    if args.cpu is not None and not args.rt:
        raise ConfigError(f"--cpu {args.cpu} without --rt: the process is pinned only with --rt")
    return -1 if args.cpu is None else int(args.cpu)


def enter_realtime(spin_us: int, cpu: int, say: Callable[[str], None]) -> RealTime:
    """Apply the default real-time settings (pinned to ``cpu``) for a loop about to start;
    each refusal is said once through ``say``. Undo with :meth:`RealTime.restore`."""
    rt = RealTime(RtConfig(spin_us=spin_us, cpu=cpu),
                  report=lambda setting, why: say(f"real-time setting {setting} refused: {why}"))
    rt.apply_process()
    rt.enter_loop()
    return rt


def current_settings() -> dict[str, object]:
    """What is in effect for the calling thread (for tests and ``eps-rt bench``)."""
    libc = _libc()
    return {"policy": os.sched_getscheduler(0), "priority": os.sched_getparam(0).sched_priority,
            "affinity": sorted(os.sched_getaffinity(0)),
            "timer_slack_ns": libc.prctl(PR_GET_TIMERSLACK, 0, 0, 0, 0),
            "gc_enabled": gc.isenabled()}
