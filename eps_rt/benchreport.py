"""What ``eps-rt bench``'s results say: the targets, each one's line, the verdict and exit
status, the table and the picture.

Kept apart from :mod:`eps_rt.bench` (which runs the phases) because all of it is judging and
showing figures already measured: pure functions of :class:`~eps_rt.benchphase.PhaseResult`
rows, the same for a live run and for a test's hand-made histograms.
"""

from __future__ import annotations

from typing import Any

from eps_rt.benchphase import LABELS, PhaseResult

TARGETS = {"p99_us": 50.0, "p999_us": 500.0, "missed_ratio": 1e-4, "compute_p99_us": 100.0,
           "log_drops": 0}
SIM_TARGETS = {"p99_us": 200.0}
TARGET_NAMES = {"p99_us": ("wake-up lateness p99", " us"),
                "p999_us": ("wake-up lateness p99.9", " us"),
                "missed_ratio": ("missed deadlines", ""),
                "compute_p99_us": ("per-cycle compute p99", " us"),
                "log_drops": ("log records dropped", "")}
"""What each target key measures, and its unit as printed after the number."""

EXIT_MET = 0
"""Exit status of ``eps-rt bench``: every target of the ``service`` phase met, or no
``service`` phase run (nothing judged; the verdict line says so)."""
EXIT_MISSED = 3
"""Exit status of ``eps-rt bench``: a target of the ``service`` phase missed (as
``eps-rt report --check`` and ``eps-rt hil`` say 3 for a missed target). The simulator's own
send target does not count: the peer stands in for the ECU hardware, not for this PC's
service."""


def targets_check(row: dict[str, Any],
                  targets: dict[str, float] | None = None) -> dict[str, tuple[float, float, bool]]:
    """Each target (default: the service's, ``TARGETS``) of ``row``: (value, target, met)."""
    out = {}
    for key, target in (TARGETS if targets is None else targets).items():
        value = row.get(key)
        if value is None:
            continue
        out[key] = (value, target, value <= target)
    return out


def target_line(key: str, value: float, target: float, met: bool, row: dict[str, Any],
                name: str | None = None) -> str:
    """One verdict line of a target: what it measures, the value with its unit, the bound.

    ``row`` (from :meth:`PhaseResult.row`) gives the missed-deadline counts behind the ratio;
    ``name`` replaces the measure's name of :data:`TARGET_NAMES` (the peer's send lateness).
    """
    measure, unit = TARGET_NAMES.get(key, (key, ""))
    name = measure if name is None else name
    bound = f"{target:g}{unit}"
    if key == "missed_ratio":       # '1 in 10003' against '1 in 10000', not 0.0001 twice
        shown = (f"{row['missed']} of {row['cycles'] + row['missed']} deadlines"
                 + (f" (1 in {_apart(1 / value, 1 / target)})" if value > 0 and target > 0
                    else f" (1 in {1 / value:.0f})" if value > 0 else ""))
        bound = f"1 in {1 / target:.0f}" if target > 0 else "0"
    elif key == "log_drops":
        shown = f"{int(value)}"
    else:
        shown = f"{_apart(value, target)}{unit}"
    return (f"target {name}: {shown} (target <= {bound}): "
            f"{'met' if met else 'MISSED'}")


def _apart(x: float, bound: float) -> str:
    """``x`` whole, unless that reads as ``bound`` whole while the two differ (3 of 29999
    deadlines and 3 of 30001 are both '1 in 10000', over and under 1 in 10000; a p99 of
    50.3 us reads '50 us' against 'target <= 50 us'): then with the decimals (up to 3) that
    tell which side of it ``x`` is on ('1 in 9999.7', '50.3 us')."""
    digits = 0
    if x != bound:
        while digits < 3 and f"{x:.{digits}f}" == f"{bound:.{digits}f}":
            digits += 1
    return f"{x:.{digits}f}"


def verdict(results: dict[str, Any]) -> tuple[int, str]:
    """The exit status (:data:`EXIT_MET`, :data:`EXIT_MISSED`) and the closing verdict line.

    Only the ``service`` phase (``eps-rt run`` with logging on, the configuration issue 4's
    targets are for) is judged.
    """
    targets = results.get("targets") or {}
    rate = f"{results['rate_hz']:g} Hz"
    if not targets:
        return EXIT_MET, ("verdict: nothing judged (the targets are the service phase's, "
                          "which did not run)")
    missed = [TARGET_NAMES.get(k, (k, ""))[0] for k, (_, _, met) in targets.items() if not met]
    if not missed:
        return EXIT_MET, f"verdict: this PC holds {rate}: every target met"
    return EXIT_MISSED, (f"verdict: this PC does not hold {rate}: {len(missed)} of "
                         f"{len(targets)} targets missed ({', '.join(missed)})")


def _over(value: float, target: float) -> str:
    """``value`` (> ``target``) in 4 significant digits, or in as many more (up to 9) as it
    takes not to read as the target's own ``:g`` (3 of 29999 missed is 0.000100003, not the
    '0.0001 > 0.0001' of 4 digits)."""
    digits = 4
    while digits < 9 and f"{value:.{digits}g}" == f"{target:g}":
        digits += 1
    return f"{value:.{digits}g}"


def host_floor(by_phase: dict[str, dict[str, Any]], settings: str = "") -> str | None:
    """A line saying the machine misses the lateness targets on its own, or None.

    The C loop with the service's real-time settings (phase ``c_rt``) is the best any loop
    can do here: when it misses a lateness target (p99, p99.9, missed ratio), so must the
    service, and its figures measure the host, not the code (a busy hypervisor, as on this
    project's 2-core VM). ``settings``: what that loop ran with, in words
    (:func:`eps_rt.bench.c_rt_settings`: the priority, CPU, mlockall and timer slack it was
    given, what was refused, the spin it does not take), named in the line.
    """
    c = by_phase.get("c_rt")
    if c is None:
        return None
    missed = [f"{TARGET_NAMES[key][0]} {_over(c[key], TARGETS[key])}{TARGET_NAMES[key][1]} > "
              f"{TARGETS[key]:g}{TARGET_NAMES[key][1]}"
              for key in ("p99_us", "p999_us", "missed_ratio") if c[key] > TARGETS[key]]
    if not missed:
        return None
    steal = "" if c.get("steal") is None else f", {100 * c['steal']:.0f} % steal"
    given = f" ({settings})" if settings else ""
    return (f"host: the C loop with the service's real-time settings{given} misses too ("
            + ", ".join(missed)
            + f"{steal}): this machine sets the floor; judge the service on a quieter one")


def format_table(rows: list[dict[str, Any]]) -> str:
    """The results as a fixed-width text table."""
    head = (f"{'configuration':28s} {'cycles':>7s} {'p50':>7s} {'p99':>7s} {'p99.9':>8s} "
            f"{'max':>8s} {'missed':>7s} {'compute p50/p99':>15s} {'log drops':>9s} "
            f"{'steal':>6s} {'load':>5s}")
    lines = [head, "-" * len(head)]
    for r in rows:
        comp = ("" if r["compute_p99_us"] is None
                else f"{r['compute_p50_us']:.0f}/{r['compute_p99_us']:.0f}")
        drops = "" if r["log_drops"] is None else str(r["log_drops"])
        steal = "" if r.get("steal") is None else f"{100 * r['steal']:.0f} %"
        load = "" if r.get("load_average") is None else f"{r['load_average']:.1f}"
        lines.append(f"{r['label']:28s} {r['cycles']:7d} {r['p50_us']:7.0f} {r['p99_us']:7.0f} "
                     f"{r['p999_us']:8.0f} {r['max_us']:8.0f} {r['missed']:7d} {comp:>15s} "
                     f"{drops:>9s} {steal:>6s} {load:>5s}")
    return "\n".join(lines)


def plot_distributions(results: list[PhaseResult], path: str, title: str) -> str:
    """The phases' lateness and the service's compute as exceedance curves, one PNG.

    Each curve is the share of cycles at least x late (or x long) over x, log-log, from the
    1 us histograms; a target "p99 <= 50 us" is the point (50 us, 1 %) that its curve must
    pass on or below, so the verdict is seen, not read. Missed deadlines (no cycle, no
    lateness) are counted in each phase's legend entry.
    """
    from eps_rt.plots import plot_exceedance

    def label(result: PhaseResult) -> str:
        name = LABELS.get(result.name, result.name)
        return name + (f" ({result.missed} missed)" if result.missed else "")

    lateness = [(label(r), r.lateness.counts) for r in results]
    compute = [(LABELS.get(r.name, r.name), r.compute.counts) for r in results
               if r.compute is not None]
    panels = [("wake-up lateness" + (" (sim: send lateness)" if any(r.name == "sim"
                                                                    for r in results) else ""),
               "lateness [us]", lateness,
               [(f"target p99 <= {TARGETS['p99_us']:g} us", TARGETS["p99_us"], 1e-2),
                (f"target p99.9 <= {TARGETS['p999_us']:g} us", TARGETS["p999_us"], 1e-3)])]
    if compute:
        panels.append(("per-cycle compute (eps-rt run)", "compute [us]", compute,
                       [(f"target p99 <= {TARGETS['compute_p99_us']:g} us",
                         TARGETS["compute_p99_us"], 1e-2)]))
    plot_exceedance(path, panels, title=title)
    return path
