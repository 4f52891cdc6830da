"""Offline re-execution of a logged session: the service's own per-cycle code on logged inputs.

As openpilot's process replay: the live loop (:mod:`eps_rt.service`) computes each command with
:class:`eps_rt.core.ControlCore` from one cycle's decoded inputs, and every cycle's inputs are
logged in ``/eps/cycle`` as exact doubles. Feeding them, in logged order, into a fresh core
built from the log's own config (metadata ``config``) and controller (attachment
``controller.json``) must give the logged ``motor_torque_cmd_nm`` bit for bit; where it does not,
:class:`ReplayResult` names the first differing cycle and by how much (a changed artifact, a
different executor version, a non-deterministic code path, a corrupted log).

With another controller (``--controller OTHER``) the same inputs give what that controller
*would have commanded*: an open-loop comparison. The plant did not react to those commands, so
the measured torque is still the one the logged controller caused; it says how two controllers
differ on the same data, never how the other one would have performed.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from eps_rt.errors import ConfigError, LogError
from eps_rt.logread import EpsLog, Table, records_missing
from eps_rt.mcaplog import ATTACHMENT_CONTROLLER, ATTACHMENT_DBC, TOPIC_CYCLE
from eps_rt.provenance import behaviour_note, log_behaviour

#: Fields of /eps/cycle the core reads (beyond these the logged values are outputs).
INPUT_FIELDS = ("torque_ref_nm", "torque_nm", "rotor_velocity_radps", "torque_age_ticks",
                "velocity_age_ticks", "reference_age_ticks")
#: Every /eps/cycle field re-execution uses: inputs, the outputs it compares, the clock.
REPLAY_FIELDS = (*INPUT_FIELDS, "reference_valid", "input_faults", "rx_rejected", "cycle",
                 "t", "motor_torque_cmd_nm", "controller_torque_nm", "control_active", "state",
                 "faults", "overruns", "log_drops")


@dataclass(frozen=True)
class Mismatch:
    """The first cycle whose replayed value differs from the logged one."""

    index: int
    cycle: int
    t_s: float
    field: str
    logged: Any
    replayed: Any

    def describe(self) -> str:
        if isinstance(self.logged, float) and isinstance(self.replayed, float):
            diff = self.replayed - self.logged
            return (f"{self.field} first differs at cycle {self.cycle} (t = {self.t_s:.4f} s): "
                    f"logged {self.logged!r}, replayed {self.replayed!r}, "
                    f"difference {diff:+.3e}")
        return (f"{self.field} first differs at cycle {self.cycle} (t = {self.t_s:.4f} s): "
                f"logged {self.logged!r}, replayed {self.replayed!r}")


@dataclass
class ReplayResult:
    """Outcome of a re-execution.

    Attributes
    ----------
    controller : str
        Name of the controller that was re-executed.
    cycles : int
        Cycles re-executed (up to a gap in the cycle numbers, if any).
    command_nm : ndarray, shape (cycles,)
        Replayed commands [Nm].
    logged_command_nm : ndarray, shape (cycles,)
        Logged commands [Nm].
    state : list of str
        Replayed states.
    command_mismatch, state_mismatch : Mismatch or None
        First difference of the command (bitwise) and of the state.
    active_mismatch, faults_mismatch : Mismatch or None
        First difference of the ControlActive bit and of the latched fault bits.
    controller_mismatch : Mismatch or None
        First difference of the controller's own output before the limits and the bus's
        1 mNm grid (bitwise; NaN where it did not run): a change too small to move the
        command still shows here.
    gap_at_cycle : int or None
        The last cycle before the first missing records (cycles the loop ran whose record
        the logger dropped; a jump the logged overruns explain is no gap): re-execution
        stops there, since the core's state after a lost cycle is unknown.
    missing_records : int
        Records missing at that gap.
    artifact_mismatch : str or None
        The attached controller is not the one the metadata names (its sha256 differs).
    log_behaviour : int or None
        The executor behaviour that recorded the log (None: not logged, an older log).
    behaviour_note : str or None
        :func:`eps_rt.provenance.behaviour_note`: whether another executor behaviour explains
        a difference.
    elapsed_s : float
        Wall time of the re-execution [s].
    """

    controller: str
    cycles: int
    command_nm: np.ndarray
    logged_command_nm: np.ndarray
    state: list[str]
    command_mismatch: Mismatch | None = None
    state_mismatch: Mismatch | None = None
    controller_mismatch: Mismatch | None = None
    active_mismatch: Mismatch | None = None
    faults_mismatch: Mismatch | None = None
    gap_at_cycle: int | None = None
    missing_records: int = 0
    artifact_mismatch: str | None = None
    log_behaviour: int | None = None
    behaviour_note: str | None = None
    elapsed_s: float = 0.0
    notes: list[str] = field(default_factory=list)

    @property
    def mismatches(self) -> list[Mismatch]:
        """The first difference of each compared output (empty when all match)."""
        return [m for m in (self.command_mismatch, self.controller_mismatch,
                            self.active_mismatch, self.state_mismatch, self.faults_mismatch)
                if m is not None]

    @property
    def exact(self) -> bool:
        """Every command, controller output, ControlActive bit, state and fault word
        reproduced exactly, by the controller the log names."""
        return not self.mismatches and self.artifact_mismatch is None

    @property
    def complete(self) -> bool:
        """Every logged cycle was re-executed (no records missing in the middle)."""
        return self.gap_at_cycle is None

    def describe(self) -> str:
        """One line (or a few) for the terminal."""
        if self.exact:
            text = (f"reproduced exactly: {self.cycles} cycles of {self.controller}, commands "
                    f"bit for bit ({self.elapsed_s:.2f} s)")
        else:
            lines = [m.describe() for m in self.mismatches]
            if self.artifact_mismatch is not None:
                lines.insert(0, self.artifact_mismatch)
            if self.behaviour_note is not None and self.mismatches:
                lines.append(self.behaviour_note)
            text = f"NOT reproduced ({self.cycles} cycles of {self.controller}):\n" + "\n".join(
                lines)
        if self.gap_at_cycle is not None and self.missing_records:
            text += (f"\nINCOMPLETE: {self.missing_records} records missing after cycle "
                     f"{self.gap_at_cycle} (dropped by the logger): re-executed up to there "
                     f"only; the cycles after it were not checked")
        elif self.gap_at_cycle is not None:     # no record missing: a number that repeats
            text += (f"\nINCOMPLETE: the record after cycle {self.gap_at_cycle} has a cycle "
                     f"number that does not increase (a log out of order or edited, no record "
                     f"dropped): re-executed up to there only; the cycles after it were not "
                     f"checked")
        if self.behaviour_note is not None and not self.mismatches:
            text += f"\n{self.behaviour_note}"
        return "\n".join([text, *self.notes])


def attached_artifact(log: EpsLog) -> Any:
    """The controller artifact attached to the log (``controller.json``), validated."""
    from eps_rt.artifact import parse_artifact

    raw = log.attachments.get(ATTACHMENT_CONTROLLER)
    if raw is None:
        raise LogError(f"{log.path}: no {ATTACHMENT_CONTROLLER} attachment, so the logged "
                       f"controller is unknown (compare with --controller NAME instead)")
    return parse_artifact(raw, source=f"{log.path}:{ATTACHMENT_CONTROLLER}")


def _attached_dbc_file(raw: bytes, stack: ExitStack) -> Path:
    """The log's attached DBC as a file, for as long as ``stack`` is open: a temporary folder
    it then removes.

    A log recorded with a user's ``service.dbc`` carries that DBC; replayed on a machine
    without the file, the attachment is the contract the service sent with. It was written
    once per content to the temp folder (``eps-rt-dbc-<sha>.dbc``) and never removed: every
    replayed DBC stayed there.
    """
    import tempfile

    folder = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="eps-rt-replay-")))
    path = folder / ATTACHMENT_DBC
    path.write_bytes(raw)
    return path


def log_config(log: EpsLog) -> Any:
    """The service config of the log (metadata ``config``) as an ``eps_rt.config.Config``.

    Keys the log does not give (older logs) take their defaults; keys this version does not
    know are ignored, and so are the real-time ``rt.*`` keys (no live loop is re-run).
    A logged ``service.dbc`` that is gone is the log's attached DBC, written to a temporary
    file for the config's checks and removed on return (the config names it;
    ``eps_rt.dbc.load_dbc`` has it cached; :func:`reexecute` keeps the file while it builds
    the core).
    """
    with ExitStack() as stack:
        return _log_config(log, stack)


def _log_config(log: EpsLog, stack: ExitStack) -> Any:
    """:func:`log_config`; an attached DBC it needs stays on disk until ``stack`` closes."""
    from eps_rt.config import KEYS, load_config

    nested = log.config
    flat: dict[str, Any] = {}
    for section, values in nested.items():
        if isinstance(values, dict):
            flat.update({f"{section}.{k}": v for k, v in values.items()})
        elif any(key.startswith(f"{section}.") for key in KEYS):
            raise LogError(f"{log.path}: the logged config's {section!r} is {values!r}, not a "
                           f"table of keys")
        else:
            flat[section] = values
    dbc = flat.get("service.dbc")
    if dbc and not Path(dbc).is_file() and ATTACHMENT_DBC in log.attachments:
        flat["service.dbc"] = str(_attached_dbc_file(log.attachments[ATTACHMENT_DBC], stack))
    # rt.* is the live loop's thread (priority, CPU, spin): re-execution runs no such loop,
    # and a logged value a later version refuses (rt.spin_us >= one period) must not make
    # the log unreplayable; the defaults stand in
    try:
        return load_config({k: v for k, v in flat.items()
                            if k in KEYS and not k.startswith("rt.")}, env={})
    except ConfigError as error:  # its messages say "(from flag)": these values are logged
        raise LogError(f"{log.path}: the logged config is invalid: "
                       f"{str(error).replace(' (from flag)', '')}") from None


def build_core(config: Any, artifact: Any) -> Any:
    """A fresh ControlCore as the service builds it: same limits, safety config and dt.

    Uses ``eps_rt.service.build_core(config, artifact)`` when the service provides it, so the
    construction is the service's own; otherwise the same construction written out here.
    """
    try:
        from eps_rt.service import build_core as service_build_core
    except ImportError:
        service_build_core = None
    if service_build_core is not None:
        return service_build_core(config, artifact)
    from eps_rt.core import ControlCore
    from eps_rt.executor import ControllerExecutor

    torque_limit = float(config["limits.torque_limit_nm"])
    rate_limit = float(config["limits.rate_limit_nm_per_s"])
    executor = ControllerExecutor(artifact, torque_limit_nm=torque_limit,
                                  rate_limit_nm_per_s=rate_limit)
    return ControlCore(executor, dt_s=config.dt_s, torque_limit_nm=torque_limit,
                       rate_limit_nm_per_s=rate_limit, safety=config.safety())


def _ages(table: Table, name: str) -> list[int]:
    values = np.asarray(table[name], dtype=float)
    return np.where(np.isfinite(values), values, -1).astype(np.int64).tolist()


def _first_gap(cycles: np.ndarray, overruns: np.ndarray | None = None
               ) -> tuple[int | None, int]:
    """Index of the first record after missing records (:func:`records_missing`; a number
    that does not increase is a gap too), and how many are missing there."""
    missing = records_missing(cycles, overruns)
    bad = np.flatnonzero(missing != 0)
    if not bad.size:
        return None, 0
    k = int(bad[0])
    return k, max(int(missing[k]), 0)


def _first_mismatch(field: str, differ: np.ndarray, logged: Any, replayed: Any,
                    numbers: Any, t: np.ndarray) -> Mismatch | None:
    """The first cycle where ``differ`` (bool, shape (n,)) is set, with both values as plain
    Python scalars; None when nothing differs."""
    where = np.flatnonzero(differ)
    if not where.size:
        return None
    k = int(where[0])

    def plain(value: Any) -> Any:
        return value.item() if isinstance(value, np.generic) else value

    return Mismatch(k, int(numbers[k]), float(t[k]), field, plain(logged[k]),
                    plain(replayed[k]))


def reexecute(log: EpsLog, artifact: Any = None, *, config: Any = None,
              progress: Callable[[int, int], None] | None = None) -> ReplayResult:
    """Feed the logged inputs through a fresh core and compare with the logged outputs.

    Parameters
    ----------
    log : EpsLog
        Read with at least ``/eps/cycle``.
    artifact : Artifact, optional
        Controller to run; default the attached one (then the commands must match exactly).
    config : eps_rt.config.Config, optional
        Default :func:`log_config`.
    progress : callable(done, total), optional
        Called every 100 000 cycles.

    Returns
    -------
    ReplayResult
    """
    from eps_rt.core import CoreInputs

    if (empty := log.empty_reason()) is not None:
        raise LogError(f"{log.path}: {empty}")
    if not log.has(TOPIC_CYCLE):
        present = ", ".join(t for t, n in log.message_counts.items() if n) or "none"
        frames = any(log.message_counts.get(t) for t in ("/can/rx", "/can/tx"))
        raise LogError(f"{log.path}: no {TOPIC_CYCLE} messages (topics: {present}), nothing to "
                       f"re-execute" + ("; --to-bus plays its frames" if frames else ""))
    cycles = log.table(TOPIC_CYCLE)
    missing = [n for n in (*INPUT_FIELDS, "motor_torque_cmd_nm", "cycle", "t")
               if n not in cycles]
    if missing:
        raise LogError(f"{log.path}: /eps/cycle lacks {', '.join(missing)}, which replay needs")
    cycles.check_numeric((*INPUT_FIELDS, "input_faults", "rx_rejected", "cycle", "t",
                          "motor_torque_cmd_nm", "controller_torque_nm", "faults", "overruns",
                          "log_drops"), str(log.path))
    with ExitStack() as stack:      # the log's attached DBC, if used, until the core is built
        config = _log_config(log, stack) if config is None else config
        artifact_mismatch = None
        own_controller = artifact is None
        logged_behaviour = log_behaviour(log) if own_controller else None  # bad: refused now
        if artifact is None:  # the service refused any other dt: a log with one is not its own
            artifact = attached_artifact(log)
            named = log.info.get("controller.sha256", "")
            if named and named != artifact.sha256:
                artifact_mismatch = (f"the attached {ATTACHMENT_CONTROLLER} (sha256 "
                                     f"{artifact.sha256[:12]}...) is not the controller the "
                                     f"log's metadata names "
                                     f"({log.info.get('controller.name', '?')}, "
                                     f"sha256 {named[:12]}...)")
            if abs(artifact.dt_s - config.dt_s) > 1e-9 * config.dt_s:
                raise LogError(f"{log.path}: the attached controller has dt = "
                               f"{artifact.dt_s:g} s, but the logged loop ran at "
                               f"{config.rate_hz:g} Hz")
        core = build_core(config, artifact)
    raw_numbers = np.asarray(cycles["cycle"], dtype=float)
    odd = np.flatnonzero(~np.isfinite(raw_numbers) | (raw_numbers != np.round(raw_numbers)))
    if odd.size:    # cast to int, 50.5 would pass as 50 and a null as a huge negative number
        k = int(odd[0])
        raise LogError(f"{log.path}: /eps/cycle record {k} has cycle = "
                       f"{float(raw_numbers[k])!r}, not a cycle number")
    numbers = raw_numbers.astype(np.int64)
    overruns = (np.asarray(cycles["overruns"], dtype=float) if "overruns" in cycles else None)
    gap, missing = _first_gap(numbers, overruns)
    n = len(cycles) if gap is None else gap
    notes = []
    if gap is not None and "log_drops" in cycles:
        drops = np.nan_to_num(np.asarray(cycles["log_drops"], dtype=float))
        notes.append(f"the logger counted {int(drops[-1])} dropped records in all "
                     f"(log_drops of the last cycle)")
    if n and numbers[0] != 0:
        notes.append(f"the log starts at cycle {numbers[0]}, not 0: the core starts fresh there")
    col = {name: np.asarray(cycles[name], dtype=float)[:n].tolist()
           for name in ("torque_ref_nm", "torque_nm", "rotor_velocity_radps")}
    ages = {name: _ages(cycles, name)[:n] for name in INPUT_FIELDS[3:]}
    n_rows = len(cycles)
    valid = (cycles["reference_valid"].tolist() if "reference_valid" in cycles
             else [True] * n_rows)[:n]
    in_faults = (np.nan_to_num(np.asarray(cycles["input_faults"], dtype=float)).astype(
        np.int64).tolist() if "input_faults" in cycles else [0] * n_rows)[:n]
    rejected = (np.nan_to_num(np.asarray(cycles["rx_rejected"], dtype=float)).astype(
        np.int64).tolist() if "rx_rejected" in cycles else [0] * n_rows)[:n]
    if "reference_valid" not in cycles:
        notes.append("the log has no reference_valid field: taken as valid")
    # A shutdown (SIGINT/SIGTERM: core.request_stop()) is an input of the core that is not in
    # input_faults; it shows as the SHUTDOWN bit of the latched faults from the cycle whose
    # update saw it on, so the request is replayed just before that cycle.
    shutdown_at = -1
    if "faults" in cycles:
        from eps_rt.safety import Fault

        latched = np.nan_to_num(np.asarray(cycles["faults"], dtype=float)).astype(np.int64)[:n]
        hits = np.flatnonzero(latched & int(Fault.SHUTDOWN))
        if hits.size:
            shutdown_at = int(hits[0])
            notes.append(f"shutdown requested before cycle {int(numbers[shutdown_at])} "
                         f"(SHUTDOWN in the logged faults): replayed there")
    out = np.empty(n)
    out_controller = np.empty(n)
    out_active = np.empty(n, dtype=bool)
    out_faults = np.empty(n, dtype=np.int64)
    raw_states: list[Any] = []
    keep_state = raw_states.append
    step = core.step
    t_start = time.perf_counter()
    for k, (cycle, r, y, w, a_t, a_v, a_r, ok, f_in, rej) in enumerate(zip(
            numbers[:n].tolist(), col["torque_ref_nm"], col["torque_nm"],
            col["rotor_velocity_radps"], ages["torque_age_ticks"], ages["velocity_age_ticks"],
            ages["reference_age_ticks"], valid, in_faults, rejected, strict=True)):
        if k == shutdown_at:
            core.request_stop()
        result = step(cycle, CoreInputs(r, y, w, a_t, a_v, a_r, bool(ok), f_in, rej))
        out[k] = result.motor_torque_cmd_nm
        out_controller[k] = result.controller_torque_nm
        out_active[k] = result.control_active
        out_faults[k] = result.faults
        keep_state(result.state)
        if progress is not None and (k + 1) % 100_000 == 0:
            progress(k + 1, n)
    elapsed = time.perf_counter() - t_start
    names = {state: state.name for state in set(raw_states)}
    states = [names[state] for state in raw_states]
    logged = np.asarray(cycles["motor_torque_cmd_nm"], dtype=float)[:n]
    result = ReplayResult(artifact.name, n, out, logged, states, gap_at_cycle=(
        None if gap is None else int(numbers[gap - 1])), missing_records=missing,
        artifact_mismatch=artifact_mismatch, elapsed_s=elapsed, notes=notes)
    t = np.asarray(cycles["t"], dtype=float)
    def first(field: str, differ: np.ndarray, logged_values: Any, replayed: Any
              ) -> Mismatch | None:
        return _first_mismatch(field, differ, logged_values, replayed, numbers, t)

    result.command_mismatch = first("motor_torque_cmd_nm",
                                    out.view(np.int64) != logged.view(np.int64), logged, out)
    if "controller_torque_nm" in cycles:
        logged_u = np.asarray(cycles["controller_torque_nm"], dtype=float)[:n]
        both_nan = np.isnan(logged_u) & np.isnan(out_controller)
        result.controller_mismatch = first(
            "controller_torque_nm",
            (out_controller.view(np.int64) != logged_u.view(np.int64)) & ~both_nan,
            logged_u, out_controller)
    if "control_active" in cycles:
        logged_active = cycles["control_active"][:n].tolist()
        result.active_mismatch = first(
            "control_active", np.array([a is not b for a, b in zip(
                logged_active, out_active.tolist(), strict=True)], dtype=bool),
            logged_active, out_active)
    if "faults" in cycles:
        logged_faults = np.nan_to_num(np.asarray(cycles["faults"], dtype=float),
                                      nan=-1.0)[:n].astype(np.int64)
        result.faults_mismatch = first("faults", logged_faults != out_faults, logged_faults,
                                       out_faults)
    if "state" in cycles:
        logged_states = cycles["state"].astype(str)[:n]
        result.state_mismatch = first("state", logged_states != np.asarray(states, dtype=str),
                                      logged_states, states)
    if own_controller:
        _explain_by_behaviour(result, logged_behaviour, numbers)
    return result


def _explain_by_behaviour(result: ReplayResult, logged: int | None, numbers: np.ndarray
                          ) -> None:
    """Set the result's log_behaviour and behaviour_note (a re-execution of the log's own
    controller: with another one the commands differ anyway)."""
    from eps_rt.executor import BEHAVIOUR_VERSION

    result.log_behaviour = logged
    running = [k for k, state in enumerate(result.state) if state in ("ACTIVE", "DEGRADED")]
    first = min((m.index for m in result.mismatches), default=None)
    # where behaviour 5 acts: a stop-ramp cycle (not ACTIVE/DEGRADED) that ran after missed
    # deadlines (its grid index more than one past the record before)
    late_ramp = (first is not None and first > 0 and int(numbers[first]) - int(
        numbers[first - 1]) > 1 and result.state[first] not in ("ACTIVE", "DEGRADED"))
    result.behaviour_note = behaviour_note(
        result.log_behaviour, BEHAVIOUR_VERSION,
        first_difference=None if first is None else int(numbers[first]),
        first_activation=int(numbers[running[0]]) if running else None,
        late_ramp=late_ramp)


@dataclass(frozen=True)
class ComparisonRow:
    """Differences of the other controller's commands from the logged ones in one span."""

    span: str
    cycles: int
    max_abs_diff_nm: float
    t_max_s: float
    rms_diff_nm: float
    rms_logged_nm: float
    rms_other_nm: float


def compare_rows(t_s: np.ndarray, logged_nm: np.ndarray, other_nm: np.ndarray,
                 spans: list[tuple[str, float, float]]) -> list[ComparisonRow]:
    """One row for the whole log and one per ``(name, t_from_s, t_to_s)`` span."""
    rows = []
    for name, t0, t1 in [("whole log", -math.inf, math.inf), *spans]:
        keep = (t_s >= t0) & (t_s <= t1)
        if not keep.any():
            continue
        a, b, t = logged_nm[keep], other_nm[keep], t_s[keep]
        d = b - a
        k = int(np.argmax(np.abs(d)))
        rows.append(ComparisonRow(name, int(keep.sum()), float(abs(d[k])), float(t[k]),
                                  float(np.sqrt(np.mean(d**2))), float(np.sqrt(np.mean(a**2))),
                                  float(np.sqrt(np.mean(b**2)))))
    return rows


def write_comparison(log: EpsLog, result: ReplayResult, out_dir: str | Path) -> Path:
    """``OUT/comparison.md`` and ``OUT/commands.png``: logged vs other controller, open loop."""
    from eps_rt import plots
    from eps_rt.export import output_folder
    from eps_rt.segments import detect_manoeuvres

    out = output_folder(out_dir, "comparison folder")
    cycles = log.table(TOPIC_CYCLE)
    t = np.asarray(cycles["t"], dtype=float)[:result.cycles]
    logged_name = log.info.get("controller.name", "logged controller")
    spans = [(s.name, s.t_start_s, s.t_end_s) for s in detect_manoeuvres(log)]
    rows = compare_rows(t, result.logged_command_nm, result.command_nm, spans)
    title = f"Open loop: {result.controller} on the inputs logged with {logged_name}"
    plots.plot_lines(out / "commands.png", t,
                     [(f"{logged_name} (logged)", result.logged_command_nm),
                      (f"{result.controller} (open loop)", result.command_nm)],
                     title=title, ylabel="motor torque command [Nm]",
                     spans=[(a, b, name) for name, a, b in spans])
    head = ("span", "cycles", "max abs diff [Nm]", "at t [s]", "RMS diff [Nm]",
            f"RMS {logged_name} [Nm]", f"RMS {result.controller} [Nm]")
    lines = [f"# {title}", "",
             "**Open-loop comparison.** The other controller's commands were computed from the "
             "inputs measured while the logged controller was in the loop; the plant never "
             "saw them. The table shows how the two controllers differ on the same data, not "
             "how the other one would have performed in closed loop.", "",
             f"Log: `{log.path}`; {log.recovery.describe()}.", "",
             *([f"**Incomplete.** {result.missing_records} cycle records are missing after "
                f"cycle {result.gap_at_cycle} (dropped by the logger): the comparison covers "
                f"the {result.cycles} cycles before them only.", ""]
               if not result.complete and result.missing_records else []),
             *([f"**Incomplete.** The record after cycle {result.gap_at_cycle} has a cycle "
                f"number that does not increase (a log out of order or edited, no record "
                f"dropped): the comparison covers the {result.cycles} cycles before it only.",
                ""] if not result.complete and not result.missing_records else []),
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += [f"| {r.span} | {r.cycles} | {r.max_abs_diff_nm:.4f} | {r.t_max_s:.3f} | "
              f"{r.rms_diff_nm:.4f} | {r.rms_logged_nm:.4f} | {r.rms_other_nm:.4f} |"
              for r in rows]
    lines += ["", "![commands](commands.png)", ""]
    path = out / "comparison.md"
    path.write_text("\n".join(lines))
    (out / "comparison.json").write_text(json.dumps([r.__dict__ for r in rows], indent=1))
    return path
