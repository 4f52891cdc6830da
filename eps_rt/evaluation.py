"""Requirement figures (the paper's Table 2 and the disturbance figures) from time series.

Plain numpy over plain arrays, so the design simulations, HIL logs, replays and reports all
measure with the same code. Time ``t_s`` is seconds since the manoeuvre's start (the instants
of :mod:`eps_rt.manoeuvres`), ``ref_nm`` the reference and ``torque_nm`` the measured steering
(torsion-bar) torque, all shape (n,).

Definitions (DESIGN.md, Requirements):

- overshoot ``Omax``: largest excursion of the torque beyond the final reference after the step
  [Nm] (0 when the response never passes it);
- rise time ``tris``: from the step until the torque first reaches 90 % of the step [s];
- settling time ``tset``: from the step until the error stays within +-5 % of the step
  (0.05 Nm for 1 Nm) [s]; ``inf`` if it is still outside at the end of the record;
- sine deviation: max |reference - torque| after the first period [Nm];
- amplitude ratio: per stepped-sine segment, the fundamental's amplitude of the torque over
  that of the reference (least-squares fit of sin, cos and offset over whole periods); the band
  edge is the frequency where the ratio first leaves 1 +- 0.2: the ratio interpolated
  linearly in log frequency between the last measured frequency inside and the first outside
  (an estimate between grid points, not a conservative bound: the true ratio between them
  is not measured);
- disturbances: peak |torque - reference| after the onset [Nm], and the recovery time from the
  onset until the error stays within 0.05 Nm [s].

Crossing instants are interpolated linearly between samples, so the figures do not jump by a
sample period with the log rate.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from eps_rt.errors import EpsRtError
from eps_rt.manoeuvres import (
    DriverAngleStep,
    RackForceStep,
    ReferenceSine,
    ReferenceStep,
    SineSteering,
    SteppedSine,
    get_manoeuvre,
)

#: Error band of the settling and recovery times [Nm] (5 % of the 1 Nm step).
BAND_NM = 0.05
#: Allowed relative deviation of the amplitude ratio from 1.
RATIO_TOLERANCE = 0.2


class EvaluationError(EpsRtError, ValueError):
    """Time series that cannot be evaluated (shapes, non-finite values, too short)."""


@dataclass(frozen=True)
class Requirement:
    """One target: ``figure`` of ``manoeuvre`` must be ``<= bound`` (``at_most``) or ``>=``."""

    manoeuvre: str
    figure: str
    bound: float
    at_most: bool = True

    def met_by(self, value: float) -> bool:
        """True if ``value`` meets the bound (NaN never does)."""
        if math.isnan(value):
            return False
        return value <= self.bound if self.at_most else value >= self.bound

    @property
    def text(self) -> str:
        """The target as written in a table, e.g. ``<= 0.100``."""
        return ("<= " if self.at_most else ">= ") + format_value(self.figure, self.bound)


@dataclass(frozen=True)
class Figure:
    """One measured figure, with its target when a requirement set names it.

    ``passed`` is None when no requirement applies (e.g. the disturbance figures, which the
    paper reports without targets).
    """

    manoeuvre: str
    name: str
    value: float
    unit: str
    target: Requirement | None = None
    passed: bool | None = None
    note: str = ""


UNITS = {"overshoot_nm": "Nm", "rise_time_s": "s", "settling_time_s": "s",
         "sine_max_deviation_nm": "Nm", "bandwidth_hz": "Hz", "amplitude_ratio_min": "1",
         "amplitude_ratio_max": "1", "peak_deviation_nm": "Nm", "recovery_time_s": "s",
         "max_deviation_nm": "Nm", "rms_deviation_nm": "Nm"}

_SINES = ("sine_0.2hz", "sine_1hz", "sine_3hz")

#: The paper's Table 2 (DESIGN.md, Requirements).
TABLE2: tuple[Requirement, ...] = (
    Requirement("step_1nm", "overshoot_nm", 0.1),
    Requirement("step_1nm", "rise_time_s", 0.1),
    Requirement("step_1nm", "settling_time_s", 0.2),
    *(Requirement(m, "sine_max_deviation_nm", 0.2) for m in _SINES),
    Requirement("frequency_response", "bandwidth_hz", 16.0, at_most=False),
)

#: The issue's goal figures for the modified H-infinity controller (tighter than the paper's).
GOALS: tuple[Requirement, ...] = (
    Requirement("step_1nm", "overshoot_nm", 0.03),
    Requirement("step_1nm", "rise_time_s", 0.033),
    Requirement("step_1nm", "settling_time_s", 0.05),
    *(Requirement(m, "sine_max_deviation_nm", 0.1) for m in _SINES),
    Requirement("frequency_response", "bandwidth_hz", 20.0, at_most=False),
)


def _check(t_s: np.ndarray, *signals: np.ndarray,
           names: Sequence[str] = ("ref_nm", "torque_nm")) -> tuple[np.ndarray, ...]:
    t = np.asarray(t_s, dtype=float)
    if t.ndim != 1 or t.size < 2:
        raise EvaluationError(f"t_s must be a 1-D array of >= 2 samples, got shape {t.shape}")
    if not np.all(np.diff(t) > 0):
        raise EvaluationError("t_s must be strictly increasing")
    out = [t]
    for name, s in zip(names, signals, strict=True):
        a = np.asarray(s, dtype=float)
        if a.shape != t.shape:
            raise EvaluationError(f"{name} has shape {a.shape}, t_s has {t.shape}")
        bad = np.flatnonzero(~np.isfinite(a))
        if bad.size:
            k = int(bad[0])
            raise EvaluationError(f"{name} contains NaN or inf ({bad.size} samples, the first "
                                  f"at t = {t[k]:.4f} s)")
        out.append(a)
    return tuple(out)


def _first_crossing(t: np.ndarray, x: np.ndarray, level: float) -> float:
    """First instant x reaches ``level`` from below (interpolated), inf if never."""
    idx = np.flatnonzero(x >= level)
    if idx.size == 0:
        return math.inf
    k = int(idx[0])
    if k == 0:
        return float(t[0])
    x0, x1 = x[k - 1], x[k]
    return float(t[k - 1] + (level - x0) / (x1 - x0) * (t[k] - t[k - 1]))


def _stays_within(t: np.ndarray, err: np.ndarray, band: float) -> float:
    """Instant after which ``|err| <= band`` holds to the end (interpolated); inf if it does
    not hold at the last sample; ``t[0]`` if it always holds."""
    a = np.abs(err)
    outside = np.flatnonzero(a > band)
    if outside.size == 0:
        return float(t[0])
    k = int(outside[-1])
    if k == a.size - 1:
        return math.inf
    a0, a1 = a[k], a[k + 1]
    return float(t[k] + (a0 - band) / (a0 - a1) * (t[k + 1] - t[k]))


def step_figures(t_s: np.ndarray, ref_nm: np.ndarray, torque_nm: np.ndarray,
                 t_step_s: float, band_fraction: float = BAND_NM) -> dict[str, float]:
    """Overshoot [Nm], rise time (90 %) [s] and settling time (+-band) [s] of a step.

    Parameters
    ----------
    t_s, ref_nm, torque_nm : ndarray, shape (n,)
        Time [s], reference [Nm] and measured torque [Nm].
    t_step_s : float
        Instant of the reference step [s].
    band_fraction : float
        Settling band as a fraction of the step height (0.05: +-0.05 Nm for 1 Nm).
    """
    t, r, y = _check(t_s, ref_nm, torque_nm)
    before, after = t < t_step_s, t >= t_step_s
    if not after.any():
        raise EvaluationError(f"no samples after the step at {t_step_s} s")
    r0 = float(r[before][-1]) if before.any() else 0.0
    y0 = float(y[before][-1]) if before.any() else float(y[0])
    r1 = float(r[-1])
    height = r1 - r0
    if height == 0.0:
        raise EvaluationError("the reference does not step (equal start and end values)")
    sign = math.copysign(1.0, height)
    ta, ya = t[after], sign * (y[after] - y0)
    overshoot = max(0.0, float(np.max(sign * (y[after] - r1))))
    rise = _first_crossing(ta, ya, 0.9 * abs(height)) - t_step_s
    settle = _stays_within(ta, y[after] - r1, band_fraction * abs(height)) - t_step_s
    return {"overshoot_nm": overshoot, "rise_time_s": rise,
            "settling_time_s": max(settle, 0.0)}


def sine_max_deviation(t_s: np.ndarray, ref_nm: np.ndarray, torque_nm: np.ndarray,
                       frequency_hz: float, t_start_s: float = 0.0) -> float:
    """Max |reference - torque| [Nm] after the first period (from ``t_start_s + 1/f``)."""
    t, r, y = _check(t_s, ref_nm, torque_nm)
    keep = t >= t_start_s + 1.0 / frequency_hz
    if not keep.any():
        raise EvaluationError(f"record ends before the first {frequency_hz} Hz period is over")
    return float(np.max(np.abs(r[keep] - y[keep])))


def _fundamental(t: np.ndarray, x: np.ndarray, f_hz: float) -> complex:
    w = 2.0 * math.pi * f_hz
    basis = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones_like(t)])
    (a, b, _), *_ = np.linalg.lstsq(basis, x, rcond=None)
    return complex(a, b)


def amplitude_ratios(t_s: np.ndarray, ref_nm: np.ndarray, torque_nm: np.ndarray,
                     segments: Sequence[tuple[float, float, float]]
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Amplitude ratio and phase of the torque over the reference per frequency.

    Parameters
    ----------
    segments : sequence of (f_hz, t_from_s, t_to_s)
        Measurement windows, each a whole number of periods of ``f_hz``.

    Returns
    -------
    frequency_hz, ratio, phase_deg : ndarray, shape (m,)
        Phase is that of the torque relative to the reference (negative: lagging).
    """
    t, r, y = _check(t_s, ref_nm, torque_nm)
    f_out, ratio, phase = [], [], []
    for f, t0, t1 in segments:
        w = (t >= t0) & (t < t1)
        if np.count_nonzero(w) < 8:
            raise EvaluationError(f"fewer than 8 samples in the {f} Hz window {t0}-{t1} s")
        cr, cy = _fundamental(t[w], r[w], f), _fundamental(t[w], y[w], f)
        if abs(cr) == 0.0:
            raise EvaluationError(f"the reference has no {f} Hz component in {t0}-{t1} s")
        h = cy / cr
        f_out.append(f)
        ratio.append(abs(h))
        # a sin + b cos = A sin(wt + phi) with a + jb = A exp(j phi): h's angle is the phase.
        phase.append(math.degrees(math.atan2(h.imag, h.real)))
    return np.array(f_out), np.array(ratio), np.array(phase)


def band_edge_hz(frequency_hz: np.ndarray, ratio: np.ndarray,
                 tolerance: float = RATIO_TOLERANCE) -> tuple[float, bool]:
    """Frequency where the ratio first leaves ``1 +- tolerance`` [Hz].

    Returns ``(edge_hz, reached)``: the edge interpolated in log frequency between the last
    frequency inside and the first outside; if it never leaves, the highest frequency measured
    and ``reached = False`` (the true edge lies beyond it). 0 if the first one is outside.
    """
    r = np.asarray(ratio, dtype=float)
    f = np.asarray(frequency_hz, dtype=float)
    if f.ndim != 1 or f.size == 0 or r.shape != f.shape:
        raise EvaluationError(f"band edge needs equal 1-D arrays of >= 1 frequency and ratio, "
                              f"got shapes {f.shape} and {r.shape}")
    if not (np.all(np.isfinite(f)) and np.all(f > 0.0) and np.all(np.diff(f) > 0.0)):
        raise EvaluationError("band edge: the frequencies must be finite, > 0 Hz and "
                              "increasing")
    if not np.all(np.isfinite(r)):
        # a NaN compares as inside the band: it would pass a frequency that was not measured
        k = int(np.flatnonzero(~np.isfinite(r))[0])
        raise EvaluationError(f"band edge: the amplitude ratio at {f[k]:g} Hz is not finite")
    out = np.flatnonzero(np.abs(r - 1.0) > tolerance)
    if out.size == 0:
        return float(f[-1]), False
    k = int(out[0])
    if k == 0:
        return 0.0, True
    # the ratio (not |ratio - 1|, which bends at 1) is interpolated: it leaves through the
    # bound beyond which r[k] lies, crossed once on the line from r[k - 1] (inside)
    bound = 1.0 + tolerance if r[k] > 1.0 else 1.0 - tolerance
    frac = (bound - r[k - 1]) / (r[k] - r[k - 1])
    return float(math.exp(math.log(f[k - 1]) + frac * (math.log(f[k]) - math.log(f[k - 1])))), True


def disturbance_figures(t_s: np.ndarray, ref_nm: np.ndarray, torque_nm: np.ndarray,
                        t_onset_s: float, band_nm: float = BAND_NM) -> dict[str, float]:
    """Peak |torque - reference| after the onset [Nm] and recovery time into ``band_nm`` [s]."""
    t, r, y = _check(t_s, ref_nm, torque_nm)
    after = t >= t_onset_s
    if not after.any():
        raise EvaluationError(f"no samples after the disturbance onset at {t_onset_s} s")
    err = y[after] - r[after]
    recovery = _stays_within(t[after], err, band_nm) - t_onset_s
    return {"peak_deviation_nm": float(np.max(np.abs(err))),
            "recovery_time_s": max(recovery, 0.0)}


def _raw_figures(name: str, t: np.ndarray, r: np.ndarray, y: np.ndarray
                 ) -> tuple[dict[str, float], dict[str, str]]:
    m = get_manoeuvre(name)
    notes: dict[str, str] = {}
    if isinstance(m, ReferenceStep):
        return step_figures(t, r, y, m.t_step_s), notes
    if isinstance(m, ReferenceSine):
        return {"sine_max_deviation_nm": sine_max_deviation(t, r, y, m.frequency_hz)}, notes
    if isinstance(m, SteppedSine):
        # a window [t1, t2) is complete when the record reaches the last sample before t2:
        # a manoeuvre's grid ends at the sample nearest to its duration (at 500 Hz, 19.744 s
        # for the 19.74420 s stepped sine), which may lie before the last segment's end
        period = float(np.median(np.diff(t)))
        seg = [(f, t1, t2) for f, _, t1, t2 in m.segments() if t2 <= t[-1] + period]
        if not seg:
            raise EvaluationError("record ends before the first stepped-sine segment is over")
        f, ratio, _ = amplitude_ratios(t, r, y, seg)
        edge, reached = band_edge_hz(f, ratio)
        if not reached:
            notes["bandwidth_hz"] = f"within 1 +- {RATIO_TOLERANCE} up to the highest frequency"
        return {"bandwidth_hz": edge, "amplitude_ratio_min": float(ratio.min()),
                "amplitude_ratio_max": float(ratio.max())}, notes
    if isinstance(m, DriverAngleStep | RackForceStep):
        return disturbance_figures(t, r, y, m.t_step_s), notes
    if isinstance(m, SineSteering):
        keep = t >= 1.0 / m.frequency_hz
        if not keep.any():
            raise EvaluationError(f"record ends before the first {m.frequency_hz:g} Hz period "
                                  "of the sine steering is over")
        e = r[keep] - y[keep]
        return {"max_deviation_nm": float(np.max(np.abs(e))),
                "rms_deviation_nm": float(np.sqrt(np.mean(e**2)))}, notes
    raise EvaluationError(f"manoeuvre {name!r} has no evaluation")  # pragma: no cover


def evaluate(manoeuvre_name: str, t_s: np.ndarray, ref_nm: np.ndarray, torque_nm: np.ndarray,
             requirements: Sequence[Requirement] = TABLE2) -> list[Figure]:
    """Every figure of one manoeuvre, with pass/fail against ``requirements``.

    Parameters
    ----------
    manoeuvre_name : str
        A name of :data:`eps_rt.manoeuvres.MANOEUVRES`.
    t_s : ndarray, shape (n,)
        Time since the manoeuvre's start [s], strictly increasing.
    ref_nm, torque_nm : ndarray, shape (n,)
        Reference and measured steering torque [Nm].
    requirements : sequence of Requirement
        :data:`TABLE2` (default) or :data:`GOALS`; figures without a requirement get
        ``passed=None``.

    Returns
    -------
    list of Figure
        In the order of the manoeuvre's ``figures``.

    Raises
    ------
    EvaluationError
        For arrays of the wrong shape, non-finite values or records too short to evaluate.
    ConfigError
        For an unknown manoeuvre name.
    """
    t, r, y = _check(t_s, ref_nm, torque_nm)
    raw, notes = _raw_figures(manoeuvre_name, t, r, y)
    targets = {(q.manoeuvre, q.figure): q for q in requirements}
    out = []
    for key in get_manoeuvre(manoeuvre_name).figures:
        value = raw[key]
        req = targets.get((manoeuvre_name, key))
        out.append(Figure(manoeuvre_name, key, value, UNITS[key], req,
                          None if req is None else req.met_by(value), notes.get(key, "")))
    return out


def all_passed(figures: Sequence[Figure]) -> bool:
    """True if every figure with a target meets it."""
    return all(f.passed is not False for f in figures)


def format_value(name: str, value: float, note: str = "") -> str:
    """A figure's value as the tables print it: ``never`` for inf, 1 decimal for a frequency
    (``*_hz``), 3 otherwise; ``>= `` in front where ``note`` says the true value is higher."""
    if math.isinf(value):
        return "never"
    if math.isnan(value):
        return "nan"
    text = f"{value:.1f}" if name.endswith("_hz") else f"{value:.3f}"
    return (">= " + text) if note else text


def format_table(figures: Sequence[Figure], style: str = "markdown", judged: bool = True
                 ) -> str:
    """The figures as a table: manoeuvre, figure, value, unit, target, result.

    ``style`` is ``"markdown"`` (a pipe table for reports) or ``"plain"`` (aligned columns for
    a terminal). ``judged=False`` (the figures of an invalid run) puts ``not judged`` in the
    result column of every figure with a target, instead of pass or FAIL.
    """
    head = ("manoeuvre", "figure", "value", "unit", "target", "result")

    def result(f: Figure) -> str:
        if f.passed is None:
            return "-"
        if not judged:
            return "not judged"
        return "pass" if f.passed else "FAIL"

    rows = [(f.manoeuvre, f.name, format_value(f.name, f.value, f.note), f.unit,
             f.target.text if f.target else "-", result(f)) for f in figures]
    if style == "markdown":
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        lines += ["| " + " | ".join(row) + " |" for row in rows]
        return "\n".join(lines)
    if style == "plain":
        widths = [max(len(x) for x in col) for col in zip(head, *rows, strict=True)]
        return "\n".join("  ".join(x.ljust(w) for x, w in zip(row, widths, strict=True)).rstrip()
                         for row in (head, *rows))
    raise EvaluationError(f"unknown table style {style!r} (markdown, plain)")
