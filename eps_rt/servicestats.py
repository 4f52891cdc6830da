"""The statistics of a service run: timing, phase accounting, state counts, and the summary.

:class:`RunStatistics` is a part of :class:`eps_rt.service.Service` (a base class, not an
object of its own): the 1 kHz cycle adds to these counters as the service's own attributes
(``self.compute``, ``self.phase_ns``, ...), as it did before this was split out, so the split
adds no attribute lookup or call to the hot path. :meth:`RunStatistics.summary` is what
``eps-rt run`` prints and writes to the log's end and ``eps-rt bench`` reads
(``--summary-json``); the phase indices are the slots of ``phase_ns`` the cycle, the receive
side (:mod:`eps_rt.servicerx`) and the send side add their time to.
"""

from __future__ import annotations

from typing import Any

from eps_rt.safety import State, fault_names
from eps_rt.timing import LatencyStats

PHASES = ("receive", "decode", "control", "encode", "send", "log")
"""The parts of a cycle's compute that `Service.summary` reports (``compute_phases_us``):
python-can's recv, the codec's checks and decoding, the core (safety, controller, limits),
the packer, python-can's send, and the hand-off of frames and the cycle record to the log;
what is left ("other") is the loop's own bookkeeping."""
RECEIVE, DECODE, CONTROL, ENCODE, SEND, LOG = range(len(PHASES))
"""Index of each of `PHASES` in ``phase_ns``."""


class RunStatistics:
    """The run's counters of a :class:`~eps_rt.service.Service` and its summary.

    The summary also reads the other parts' counters: the core's state and faults, the
    parser's health, the receive side's (:class:`~eps_rt.servicerx.ReceiveSide`) and the
    send side's error counts, the log's drops.
    """

    core: Any
    parser: Any
    echo: Any
    log: Any
    tx_errors: int
    rx_errors: int
    error_frames: int
    backlog_discarded: int

    def _init_statistics(self) -> None:
        """Set every counter to zero (no cycle yet)."""
        self.lateness = LatencyStats()
        self.compute = LatencyStats()
        self.compute_cpu = LatencyStats()
        """The cycle's CPU time (thread clock): ``compute`` without the time the thread was
        not scheduled (preempted by another task). A hypervisor's stolen time is left out only
        where the guest kernel accounts it; on this VM both clocks read alike at 43 % steal
        (p50 231/232 us), i.e. its vCPU was slow rather than descheduled."""
        self.phase_ns = [0] * len(PHASES)
        """Total time [ns] spent in each of `PHASES` over the run (one clock read at each
        boundary, about 0.1 us each): where the compute goes, not only how much."""
        self.cycles = 0
        self.state_cycles = [0] * len(State)
        """Cycles that ended in each state (index: State value)."""
        self.overruns = 0

    def summary(self) -> dict[str, Any]:
        """Counters of the run (printed by ``eps-rt run`` and written to the log's end)."""
        out: dict[str, Any] = {
            "cycles": self.cycles, "overruns": self.overruns,
            "lateness": self.lateness.summary(), "compute": self.compute.summary(),
            "compute_cpu": self.compute_cpu.summary(),
            "compute_phases_us": self.phase_means_us(),
            "state": self.core.state.name, "faults": fault_names(self.core.monitor.faults),
            "state_cycles": {s.name: self.state_cycles[s] for s in State},
            "first_fault": fault_names(self.core.monitor.first_fault),
            "tx_errors": self.tx_errors, "rx_errors": self.rx_errors,
            "error_frames": self.error_frames,
            "own_echoes": self.echo.echoes if self.echo is not None else 0,
            "rx": {name: h.as_dict() for name, h in self.parser.health.items()},
            "unknown_ids": dict(self.parser.bus_health.unknown_ids),
            "rx_backlog_discarded": self.backlog_discarded,
        }
        if self.log is not None:
            out["log_drops"] = self.log.drops
        return out

    def phase_means_us(self) -> dict[str, float]:
        """Mean time per cycle [us] in each of `PHASES`, and ``other`` (the rest of
        ``compute``); all 0 before the first cycle."""
        n = self.compute.n
        if not n:
            return dict.fromkeys((*PHASES, "other"), 0.0)
        out = {name: total / n * 1e-3 for name, total in zip(PHASES, self.phase_ns, strict=True)}
        out["other"] = max(0.0, self.compute.sum_us / n - sum(out.values()))
        return out
