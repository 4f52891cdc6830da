"""The verdict of ``eps-rt report --check``: did the log meet the Table 2 targets it can judge?

Kept apart from :mod:`eps_rt.report`, which computes and renders the figures, because this is
the gate a CI pipeline reads: one exit status and one line, from the figures the report
already judged. A figure is judged when its manoeuvre ran to its end (a manoeuvre cut short
stays "not judged", :attr:`eps_rt.segments.Segment.incomplete`), it evaluated, it has a Table 2
target, and, for a log of ``eps-rt hil``, the run was valid (:mod:`eps_rt.hileval`: the
service active throughout, no stall), as ``eps-rt hil`` itself decides (but for log records
its writer dropped, which ``eps-rt hil`` counts and the log cannot show). The exit statuses are
those of ``eps-rt hil``: 1 stays the error of every command (an unreadable log, a bad
value; 2 argparse's usage error), so a gate can tell a missed target from a broken pipeline.
"""

from __future__ import annotations

from dataclasses import dataclass

from eps_rt.evaluation import format_value
from eps_rt.report import ReportData

EXIT_MET = 0
"""Every judged Table 2 target met (and at least one judged)."""
EXIT_MISSED = 3
"""A judged Table 2 target missed (``eps-rt hil``'s status for a miss)."""
EXIT_NOT_JUDGED = 4
"""Nothing could be judged: no complete, valid manoeuvre with a Table 2 target in the log
(``eps-rt hil``'s status for a run that cannot be judged)."""


@dataclass(frozen=True)
class Verdict:
    """Outcome of the check.

    Attributes
    ----------
    exit_status : int
        :data:`EXIT_MET`, :data:`EXIT_MISSED` or :data:`EXIT_NOT_JUDGED`.
    line : str
        One line for the user, starting with ``check:``.
    judged, missed : int
        Table 2 targets judged and, of those, missed.
    """

    exit_status: int
    line: str
    judged: int
    missed: int


def _not_judged(data: ReportData, invalid: dict[str, str], judged_names: set[str], *,
                why: bool) -> list[str]:
    """Every manoeuvre of the log whose targets were not judged, with the kind of reason
    (``why``: and the reason itself)."""
    def item(name: str, kind: str, reason: str) -> str:
        return f"{name} ({kind}: {reason})" if why else f"{name} ({kind})"

    out = [item(name, "incomplete", reason) for name, reason, _ in data.incomplete]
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
        Missed when any judged target is missed; met when all judged ones are met; not judged
        when there is none (the line says why, per manoeuvre).
    """
    invalid = dict(data.invalid)
    judged = [f for f in data.figures if f.passed is not None and f.manoeuvre not in invalid]
    names = list(dict.fromkeys(f.manoeuvre for f in judged))
    rest = _not_judged(data, invalid, set(names), why=not judged)
    tail = f"; not judged: {', '.join(rest)}" if rest and judged else ""
    if not judged:
        if rest:
            why = "; ".join(rest)
        elif data.kind == "frames":
            why = "a log of bus frames only has no requirement figures"
        else:
            why = "no manoeuvre found in the log (try --scenario NAME)"
        return Verdict(EXIT_NOT_JUDGED, f"check: nothing judged: no complete manoeuvre with a "
                                        f"Table 2 target: {why}", 0, 0)
    missed = [f for f in judged if not f.passed]
    if missed:
        what = ", ".join(f"{f.manoeuvre} {f.name} {format_value(f.name, f.value)} {f.unit} "
                         f"(target {f.target.text})" for f in missed)
        return Verdict(EXIT_MISSED, f"check: MISS, {len(missed)} of {len(judged)} judged "
                                    f"Table 2 targets missed: {what}{tail}",
                       len(judged), len(missed))
    return Verdict(EXIT_MET, f"check: pass, all {len(judged)} judged Table 2 targets met "
                             f"({', '.join(names)}){tail}", len(judged), 0)
