"""The verdict of ``eps-rt report --check``: did the log meet the Table 2 targets it can judge?

Kept apart from :mod:`eps_rt.report`, which computes and renders the figures, because this
is the gate a CI pipeline reads: one exit status and one line, from the figures the report
already judged. A figure is judged when its manoeuvre ran to its end (a manoeuvre cut short
stays "not judged", :attr:`eps_rt.segments.Segment.incomplete`), it evaluated, it has a
Table 2 target, and, for a log of ``eps-rt hil``, the run was valid (:mod:`eps_rt.hileval`:
the service active throughout, no stall, no record dropped by its writer), as ``eps-rt hil``
itself decides. In a service log the figures of a manoeuvre whose window lost cycle records
to the logger (a full ring: :mod:`eps_rt.reportdrops`) are not judged either. The gate does
not pass a log with a manoeuvre with targets left unjudged for either reason (cut short, or
holes), nor a truncated file: exit :data:`EXIT_INCOMPLETE`, unless a judged target was
missed. The exit statuses 3
and 4 are those of ``eps-rt hil`` (which counts its own writer's drops as an invalid run, 4;
a service log shows which manoeuvre lost records, and 5 tells a gate that the log, not the
controller, failed: run again with the logger keeping up); 1 stays the error of every
command (an unreadable log, a bad value; 2 argparse's usage error), so a gate can tell a
missed target from a broken pipeline.
"""

from __future__ import annotations

from dataclasses import dataclass

from eps_rt.evaluation import TABLE2, format_value
from eps_rt.report import ReportData
from eps_rt.reportdrops import drops_text

EXIT_MET = 0
"""Every judged Table 2 target met (and at least one judged)."""
EXIT_MISSED = 3
"""A judged Table 2 target missed (``eps-rt hil``'s status for a miss)."""
EXIT_NOT_JUDGED = 4
"""Nothing could be judged: no complete, valid manoeuvre with a Table 2 target in the log
(``eps-rt hil``'s status for a run that cannot be judged); but see :data:`EXIT_INCOMPLETE`."""
EXIT_INCOMPLETE = 5
"""An incomplete log: a manoeuvre with Table 2 targets is not judged because its record is
incomplete, or the file is truncated (no footer; but a truncated converted recording of bus
frames only, which could hold nothing to judge, stays :data:`EXIT_NOT_JUDGED`), and no
judged target was missed (a miss is 3 whatever else). Incomplete: the logger dropped cycle
records in its window (its peak may be in the hole), or the log or the run ended before the
manoeuvre did (a Ctrl-C, a killed session, a HIL run interrupted in its settle time). Also
when that leaves nothing judged: the gate was asked about a manoeuvre it could not see
whole, so it does not pass the log. Drops outside every such window only count in the line."""


HIL_SOURCE = "eps-rt hil"
"""Metadata ``source`` of a log of ``eps-rt hil`` (:func:`eps_rt.hil.open_hil_log`)."""

_TARGETED = frozenset(q.manoeuvre for q in TABLE2)
"""The manoeuvres with a Table 2 target: a hole in another's window gates nothing."""


@dataclass(frozen=True)
class Verdict:
    """Outcome of the check.

    Attributes
    ----------
    exit_status : int
        :data:`EXIT_MET`, :data:`EXIT_MISSED`, :data:`EXIT_NOT_JUDGED` or
        :data:`EXIT_INCOMPLETE`.
    line : str
        One line for the user, starting with ``check:``.
    judged, missed : int
        Table 2 targets judged and, of those, missed.
    """

    exit_status: int
    line: str
    judged: int
    missed: int


def _holed(data: ReportData) -> list[tuple[str, str]]:
    """``(manoeuvre, why)`` of each manoeuvre with Table 2 targets left unjudged because its
    record is incomplete: the logger dropped cycle records in its window
    (:mod:`eps_rt.reportdrops`), or the log or the run ended before the manoeuvre did."""
    return [(name, why) for name, why, _ in data.incomplete if name in _TARGETED]


def _not_judged(data: ReportData, invalid: dict[str, str], judged_names: set[str], *,
                why: bool, skip: frozenset[str] = frozenset()) -> list[str]:
    """Every manoeuvre of the log whose targets were not judged, but those in ``skip``, with
    the kind of reason (``why``: and the reason itself; always for a window with dropped
    records, whose count the gate's reader needs)."""
    def item(name: str, kind: str, reason: str) -> str:
        if data.drops.in_window(name):
            return (f"{name} ({kind}: {reason})" if name in _TARGETED
                    else f"{name} (no Table 2 target; {kind}: {reason})")
        return f"{name} ({kind}: {reason})" if why else f"{name} ({kind})"

    out = [item(name, "incomplete", reason) for name, reason, _ in data.incomplete
           if name not in skip]
    out += [item(name, "not evaluated", reason) for name, reason in data.not_evaluated]
    listed = {name for name, _ in data.not_evaluated}     # (an invalid run may not evaluate)
    out += [item(name, "invalid run", reason) for name, reason in invalid.items()
            if name not in listed]
    targetless = dict.fromkeys(f.manoeuvre for f in data.figures
                               if f.manoeuvre not in judged_names and f.manoeuvre not in invalid)
    out += [f"{name} (no Table 2 target)" for name in targetless]
    return out


def check(data: ReportData) -> Verdict:
    """Judge the report's figures against Table 2 (their ``passed``, set by evaluation).

    Parameters
    ----------
    data : ReportData
        From :func:`eps_rt.report.analyse` (judged against :data:`eps_rt.evaluation.TABLE2`).

    Returns
    -------
    Verdict
        Missed when any judged target is missed; else incomplete when a manoeuvre with
        targets is cut short or lost cycle records in its window, or the log is truncated
        (its writer did not finish: what it would have held after the end is unknown); else
        met when all judged ones are met, not judged when there is none (the line says why,
        per manoeuvre).
        Records the logger dropped anywhere are counted at the line's end.
    """
    invalid = dict(data.invalid)
    judged = [f for f in data.figures if f.passed is not None and f.manoeuvre not in invalid]
    names = list(dict.fromkeys(f.manoeuvre for f in judged))
    holed = _holed(data)
    dropped = drops_text(data.drops)
    recovery = data.log.recovery
    # a truncated recording of bus frames (a converted one) could hold nothing to judge;
    # a truncated eps-rt hil log recovered as frames only (cut before its first
    # manoeuvre_start or settle_start event) may have lost the run itself
    hil = data.log.info.get("source") == HIL_SOURCE
    truncated = (f"the log is truncated (no footer: its writer did not finish; "
                 f"{recovery.duration_s:.3f} s recovered), so the session may have run more "
                 f"than it shows" if not recovery.complete and (data.kind != "frames" or hil)
                 else "")
    dropped_end = f"; {dropped}" if dropped else ""
    end = dropped_end + (f"; {truncated}" if truncated else "")
    missed = [f for f in judged if not f.passed]
    if (holed or truncated) and not missed:
        rest = _not_judged(data, invalid, set(names), why=not judged,
                           skip=frozenset(name for name, _ in holed))
        met = (f"all {len(judged)} judged Table 2 targets met ({', '.join(names)})" if judged
               else "no other Table 2 target judged" if holed else "no Table 2 target judged")
        others = f"; not judged: {', '.join(rest)}" if rest else ""
        if holed:
            what = ", ".join(f"{name} (incomplete: {why})" for name, why in holed)
            plural = "s" if len(holed) > 1 else ""
            head = f"{len(holed)} manoeuvre{plural} with Table 2 targets not judged: {what}; "
        else:               # the truncation is the reason, said first rather than at the end
            head, end = f"{truncated}; ", dropped_end
        return Verdict(EXIT_INCOMPLETE, f"check: INCOMPLETE, {head}{met}{others}{end}",
                       len(judged), 0)
    rest = _not_judged(data, invalid, set(names), why=not judged)
    tail = (f"; not judged: {', '.join(rest)}" if rest and judged else "") + end
    if not judged:
        if rest:
            why = "; ".join(rest)
        elif data.kind == "frames" and hil:
            why = ("an eps-rt hil log with no run of a manoeuvre in it (no manoeuvre_start "
                   "or settle_start event)")
        elif data.kind == "frames":
            why = "a log of bus frames only has no requirement figures"
        else:
            why = "no manoeuvre found in the log (try --scenario NAME)"
        return Verdict(EXIT_NOT_JUDGED, f"check: nothing judged: no complete manoeuvre with a "
                                        f"Table 2 target: {why}{end}", 0, 0)
    if missed:
        what = ", ".join(f"{f.manoeuvre} {f.name} {format_value(f.name, f.value)} {f.unit} "
                         f"(target {f.target.text})" for f in missed)
        return Verdict(EXIT_MISSED, f"check: MISS, {len(missed)} of {len(judged)} judged "
                                    f"Table 2 targets missed: {what}{tail}",
                       len(judged), len(missed))
    return Verdict(EXIT_MET, f"check: pass, all {len(judged)} judged Table 2 targets met "
                             f"({', '.join(names)}){tail}", len(judged), 0)
