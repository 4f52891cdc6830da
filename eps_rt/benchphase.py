"""One phase of ``eps-rt bench``: its name and label, its result, and the bench's error.

Kept apart as the vocabulary the bench's modules share: the phases (:mod:`eps_rt.bench`), the
places they run (:mod:`eps_rt.benchbus`) and the host's baselines (:mod:`eps_rt.benchhost`)
all report a :class:`PhaseResult` or raise :class:`BenchError`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from eps_rt.errors import EpsRtError
from eps_rt.timing import LatencyStats

PHASES = ("service", "service_nolog", "sleep", "c", "c_rt")
LABELS = {"service": "eps-rt run, logging on", "service_nolog": "eps-rt run, logging off",
          "sim": "eps-sim run, send (peer)",
          "sleep": "Python time.sleep loop", "c": "C clock_nanosleep loop",
          "c_rt": "C loop + FIFO/mlock/slack"}


class BenchError(EpsRtError):
    """The benchmark could not run a phase (no cc, no netns, a process failed)."""


@dataclass
class PhaseResult:
    """Timing of one phase."""

    name: str
    lateness: LatencyStats
    missed: int
    compute: LatencyStats | None = None
    log_drops: int | None = None
    notes: list[str] = field(default_factory=list)
    steal: float | None = None
    """Share of CPU time stolen by the hypervisor during the phase."""
    load: float | None = None
    """1-minute load average at the end of the phase."""
    peer: PhaseResult | None = None
    """The simulator's own send timing in a service phase (row ``sim``)."""
    settings: dict[str, Any] | None = None
    """A C loop's settings as the kernel reported them (policy, priority, cpu, mlocked,
    timer_slack_ns: ``eps_rt/data/cloop.c``'s ``in_effect``) and those it refused
    (``refused``, a list of names)."""

    @property
    def cycles(self) -> int:
        return self.lateness.n

    def row(self) -> dict[str, Any]:
        late = self.lateness.summary()
        out = {"phase": self.name, "label": LABELS.get(self.name, self.name),
               "cycles": self.cycles, "p50_us": late["p50_us"], "p99_us": late["p99_us"],
               "p999_us": late["p999_us"], "max_us": late["max_us"], "missed": self.missed,
               "missed_ratio": self.missed / max(1, self.cycles + self.missed),
               "compute_p50_us": self.compute.percentile_us(50) if self.compute else None,
               "compute_p99_us": self.compute.percentile_us(99) if self.compute else None,
               "log_drops": self.log_drops, "steal": self.steal,
               "load_average": self.load, "notes": self.notes}
        return out
