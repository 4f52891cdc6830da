"""What the host can do on its own: the bench's baseline loops and its load and steal probes.

The ``sleep`` phase (a plain Python ``time.sleep`` loop) and the ``c``/``c_rt`` phases (the C
loop of ``eps_rt/data/cloop.c`` on absolute ``clock_nanosleep``, compiled here with ``cc``)
measure the machine without the service; :func:`load_average`, :func:`cpu_times` and
:func:`steal_fraction` say how busy it was. Kept apart from :mod:`eps_rt.bench` (the phases,
table and targets) because none of it involves the service, the peer or a bus.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import time
from collections.abc import Callable
from pathlib import Path

from eps_rt.benchphase import BenchError, PhaseResult
from eps_rt.rt import RtConfig
from eps_rt.timing import LatencyStats


def load_average() -> tuple[float, float, float]:
    """The 1, 5 and 15 minute load averages."""
    return os.getloadavg()


def cpu_times() -> list[int]:
    """The first line of /proc/stat: user nice system idle iowait irq softirq steal (jiffies)."""
    try:
        with open("/proc/stat") as f:
            return [int(v) for v in f.readline().split()[1:9]]
    except (OSError, ValueError):
        return []


def steal_fraction(before: list[int], after: list[int]) -> float | None:
    """Share of CPU time the hypervisor took (steal) between two :func:`cpu_times`."""
    if len(before) < 8 or len(after) < 8:
        return None
    delta = [b - a for a, b in zip(before, after, strict=True)]
    total = sum(delta)
    return delta[7] / total if total > 0 else None


def sleep_loop(period_ns: int, duration_s: float,
               progress: Callable[[float], None] | None = None) -> PhaseResult:
    """A plain Python loop sleeping to absolute deadlines (no real-time settings)."""
    stats = LatencyStats()
    n = int(duration_s * 1e9 / period_ns)
    deadline = time.monotonic_ns() + 10 * period_ns
    missed = 0
    k = 0
    next_report = time.monotonic() + 5
    while k < n:
        delay = deadline - time.monotonic_ns()
        if delay > 0:
            time.sleep(delay * 1e-9)
        late = time.monotonic_ns() - deadline
        stats.add(late)
        skip = min(max(0, late) // period_ns, n - 1 - k)
        missed += skip
        k += 1 + skip
        deadline += (1 + skip) * period_ns
        if progress is not None and time.monotonic() > next_report:
            progress(k / n)
            next_report += 5
    return PhaseResult("sleep", stats, missed)


def build_c_loop(workdir: Path) -> Path:
    """Compile ``eps_rt/data/cloop.c`` with the machine's ``cc``."""
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        raise BenchError("no C compiler (cc) found: install gcc or skip the c phases")
    source = Path(__file__).resolve().parent / "data" / "cloop.c"
    binary = workdir / "cloop"
    # its temp files in workdir, which the bench removes: a cc killed by a stopped bench
    # (subprocess.run's SIGKILL) leaves its ccXXXXXX.s and .o in $TMPDIR
    run = subprocess.run([cc, "-O2", "-o", str(binary), str(source)], capture_output=True,
                         text=True, env={**os.environ, "TMPDIR": str(workdir)})
    if run.returncode:
        raise BenchError(f"cc failed on {source}: {run.stderr.strip().splitlines()[-1]}")
    return binary


def c_loop_args(rt: RtConfig | None, cpu: int) -> list[str]:
    """The C loop's PRIORITY CPU MLOCKALL SLACK_NS arguments (``eps_rt/data/cloop.c``).

    ``rt``: the service's effective real-time settings (the ``c_rt`` phase: SCHED_FIFO at
    ``rt.priority`` where ``rt.sched_fifo``, mlockall where ``rt.mlockall``, the timer slack
    ``rt.timer_slack_ns``, 0 leaving the default); None: none of them (the plain ``c`` phase).
    ``cpu``: the CPU both phases pin to (-1: not pinned). ``rt.gc_freeze`` and ``rt.spin_us``
    have no C counterpart: the C loop has no collector, and it only sleeps (it measures the
    wake-up a spin must cover).
    """
    if rt is None:
        return ["0", str(cpu), "0", "0"]
    return [str(rt.priority if rt.sched_fifo else 0), str(cpu), "1" if rt.mlockall else "0",
            str(rt.timer_slack_ns)]


def c_loop_settings(rt: RtConfig | None, cpu: int) -> str:
    """What :func:`c_loop_args` asks of the kernel, in words: ``SCHED_FIFO 49, CPU 1,
    mlockall, timer slack 1 ns``."""
    if rt is None:
        rt = RtConfig.off()
    return ", ".join([f"SCHED_FIFO {rt.priority}" if rt.sched_fifo else "SCHED_OTHER",
                      f"CPU {cpu}" if cpu >= 0 else "not pinned",
                      "mlockall" if rt.mlockall else "no mlockall",
                      f"timer slack {rt.timer_slack_ns} ns" if rt.timer_slack_ns
                      else "default timer slack"])


def c_loop(binary: Path, period_ns: int, duration_s: float, rt: RtConfig | None, cpu: int,
           progress: Callable[[float], None] | None = None,
           report_every_s: float = 5.0) -> PhaseResult:
    """Run the C loop; parse its JSON.

    ``rt``: the real-time settings to run with (phase ``c_rt``; the service's effective ones
    in ``eps-rt bench``), None for the plain loop (phase ``c``); ``cpu``: the CPU to pin to
    (-1: none); see :func:`c_loop_args`. The result's ``settings`` is what the kernel said the
    loop ran with, and the settings it refused (``refused``, a list). ``progress`` is told
    the share of ``duration_s`` done every ``report_every_s`` [s] while the loop runs (a 60 s
    phase is not silent for a minute).
    """
    proc = subprocess.Popen([str(binary), str(period_ns), str(duration_s),
                             *c_loop_args(rt, cpu)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    start = time.monotonic()
    limit_s = duration_s * 3 + 30
    try:
        while True:
            try:
                stdout, stderr = proc.communicate(timeout=report_every_s)
                break
            except subprocess.TimeoutExpired:     # retrying communicate loses no output
                elapsed = time.monotonic() - start
                if elapsed > limit_s:
                    raise BenchError(f"C loop did not end {limit_s:.0f} s after its start "
                                     f"({duration_s:g} s asked): stopped") from None
                if progress is not None:
                    progress(min(1.0, elapsed / duration_s))
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    if proc.returncode:
        raise BenchError(f"C loop failed ({proc.returncode}): {stderr.strip()}")
    data = json.loads(stdout)
    stats = LatencyStats.from_histogram(data["hist"], data["max_ns"] / 1000.0)
    result = PhaseResult("c" if rt is None else "c_rt", stats, int(data["missed"]))
    result.settings = {**data["in_effect"], "refused": data["refused"].split()}
    if rt is not None:
        result.notes.append(f"settings: {c_loop_settings(rt, cpu)}")
    if data["refused"].strip():
        result.notes.append(f"refused: {data['refused'].strip()}")
    return result
