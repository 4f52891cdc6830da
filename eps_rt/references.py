"""Reference input of ``eps-rt run``: ``can``, ``step``, ``sine:F``, ``chirp``, a manoeuvre, a CSV.

``--reference`` takes:

=========================== ==================================================================
spec                        reference torque r(t) [Nm], t from the first ACTIVE cycle
=========================== ==================================================================
``can``                     EPS_TorqueReference frames of the supervisor (ReferenceValid, age)
``step[:A]``                ``A`` (default 1 Nm) from t = 0.1 s (manoeuvre ``step_1nm``'s shape)
``sine:F[:A]``              ``A sin(2 pi F t)``, F in Hz (``eps_rt.manoeuvres.ReferenceSine``)
``chirp[:F0:F1:T[:A]]``     linear sweep ``F0``..``F1`` Hz over ``T`` s (default 0.1..20 Hz,
                            20 s, 1 Nm), then 0
a manoeuvre name            its ``reference_nm`` (``step_1nm``, ``frequency_response``, ...)
``FILE.csv``                two columns ``t_s, torque_nm`` (header optional, t increasing,
                            at least two rows), linear interpolation, last value held after
                            the end
=========================== ==================================================================

Built-in profiles are evaluated on the loop's grid, ``t = k * dt``, vectorised one block of
cycles at a time (one numpy call per second of profile, not per cycle), so a cycle only
indexes an array. Before the service becomes ACTIVE the profile holds ``r(0)``; the value as
used is logged in every ``/eps/cycle`` record, so replay does not need the profile.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Callable
from pathlib import Path

import numpy as np

from eps_rt import manoeuvres
from eps_rt.errors import SPECIAL_FILE, ConfigError, is_special_file

REFERENCE_LIMIT_NM = 10.0
"""Range of SteeringTorqueReference in the DBC [Nm]: a profile beyond it is refused."""

_BLOCK = 1024


class Profile:
    """A built-in reference profile r(t) sampled on the loop's grid.

    Parameters
    ----------
    function : callable, ndarray of t [s] -> ndarray of r [Nm]
        Vectorised profile.
    dt_s : float
        Loop period [s].
    name : str
        The ``--reference`` spec (for logs).
    """

    is_can = False

    def __init__(self, function: Callable[[np.ndarray], np.ndarray], dt_s: float,
                 name: str) -> None:
        self._function = function
        self.dt_s = dt_s
        self.name = name
        self._block_start = -1
        self._block = np.empty(0)
        self._check()

    def _check(self) -> None:
        # 60 s of the profile: finite and inside the DBC's reference range.
        t = np.arange(0, int(60.0 / self.dt_s)) * self.dt_s
        r = np.asarray(self._function(t), dtype=float)
        if not np.all(np.isfinite(r)):
            raise ConfigError(f"reference {self.name}: not finite at t = "
                              f"{t[~np.isfinite(r)][0]:g} s")
        peak = float(np.max(np.abs(r))) if r.size else 0.0
        if peak > REFERENCE_LIMIT_NM:
            raise ConfigError(f"reference {self.name}: peak {peak:g} Nm beyond the "
                              f"+-{REFERENCE_LIMIT_NM:g} Nm of SteeringTorqueReference")

    def at_tick(self, k: int) -> float:
        """r(k * dt) [Nm] for cycle ``k >= 0`` since activation."""
        if k < 0:
            k = 0
        offset = k - self._block_start
        if self._block_start < 0 or not 0 <= offset < _BLOCK:
            self._block_start = k
            t = (np.arange(_BLOCK) + k) * self.dt_s
            self._block = np.asarray(self._function(t), dtype=float)
            offset = 0
        return float(self._block[offset])

    def at(self, t_s: float) -> float:
        """r(t) [Nm] at any time (not on the hot path)."""
        return float(np.asarray(self._function(np.array([max(t_s, 0.0)])), dtype=float)[0])


class CanReference:
    """Marker: the reference comes from EPS_TorqueReference frames."""

    is_can = True
    name = "can"


def _chirp(f0_hz: float, f1_hz: float, duration_s: float,
           amplitude_nm: float) -> Callable[[np.ndarray], np.ndarray]:
    rate = (f1_hz - f0_hz) / duration_s

    def function(t: np.ndarray) -> np.ndarray:
        phase = 2.0 * math.pi * (f0_hz * t + 0.5 * rate * t * t)
        return np.where(t < duration_s, amplitude_nm * np.sin(phase), 0.0)

    return function


def _floats(spec: str, parts: list[str], names: tuple[str, ...]) -> list[float]:
    if len(parts) > len(names):
        raise ConfigError(f"reference {spec!r}: too many fields (at most {len(names)})")
    out = []
    for name, text in zip(names, parts, strict=False):
        try:
            value = float(text)
        except ValueError:
            raise ConfigError(f"reference {spec!r}: {name} {text!r} is not a number") from None
        if not math.isfinite(value):
            raise ConfigError(f"reference {spec!r}: {name} must be finite")
        out.append(value)
    return out


def load_csv(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Time [s] and torque [Nm] columns of a reference CSV (header line optional).

    Returns two arrays of shape (n,), ``n >= 2``, the time strictly increasing.

    Raises
    ------
    ConfigError
        Unreadable or non-text file, a row without two numbers, fewer than two data rows,
        NaN or inf, a time that does not increase (the message names the file).
    """
    if is_special_file(path):
        raise ConfigError(f"reference file {path}: {SPECIAL_FILE}")
    try:
        with open(path, newline="") as f:
            reader = csv.reader(f)
            # each row with its line in the file (an error names the line the user opens,
            # not the row's index after the header, comments and blank lines)
            rows = [(reader.line_num, r) for r in reader
                    if r and not r[0].lstrip().startswith("#")]
    except OSError as error:
        raise ConfigError(f"reference file {path}: {error.strerror}") from error
    except (UnicodeDecodeError, csv.Error) as error:
        raise ConfigError(f"reference file {path}: not a CSV text file ({error})") from None
    if rows and rows[0][1][0].strip():
        try:
            float(rows[0][1][0])
        except ValueError:
            rows = rows[1:]                      # header (a named first column)
    t, r = [], []
    for line, row in rows:
        if len(row) < 2:
            raise ConfigError(f"reference file {path}: line {line} needs two columns t_s, "
                              f"torque_nm")
        try:
            t.append(float(row[0]))
            r.append(float(row[1]))
        except ValueError:
            raise ConfigError(f"reference file {path}: line {line} is not numeric: "
                              f"{','.join(row)}") from None
    if len(t) < 1:
        raise ConfigError(f"reference file {path}: no data rows")
    if len(t) < 2:  # one row is a value, not a profile: np.interp would hold it for ever
        raise ConfigError(f"reference file {path}: {len(t)} data row; a profile needs at least "
                          f"2 (t_s, torque_nm) rows spanning a time")
    t_s, r_nm = np.array(t), np.array(r)
    if not (np.all(np.isfinite(t_s)) and np.all(np.isfinite(r_nm))):
        raise ConfigError(f"reference file {path}: NaN or inf in the data")
    if np.any(np.diff(t_s) <= 0):
        raise ConfigError(f"reference file {path}: time column must increase strictly")
    return t_s, r_nm


def parse_reference(spec: str, dt_s: float) -> Profile | CanReference:
    """The reference object of a ``--reference`` spec (see the module docstring).

    Raises
    ------
    ConfigError
        Unknown spec, bad numbers, unreadable or invalid CSV, a profile out of range.
    """
    text = spec.strip()
    head, *parts = text.split(":")
    key = head.lower()
    if key == "can" and not parts:
        return CanReference()
    if key == "step":
        (amplitude,) = _floats(text, parts, ("amplitude",)) or [1.0]
        base = manoeuvres.get_manoeuvre("step_1nm")
        shape = manoeuvres.ReferenceStep(name="step", duration_s=math.inf, figures=(),
                                         description="", amplitude_nm=amplitude,
                                         t_step_s=base.t_step_s)
        return Profile(shape.reference_nm, dt_s, text)
    if key == "sine":
        if not parts:
            raise ConfigError(f"reference {text!r}: give the frequency, e.g. sine:1 (Hz)")
        values = _floats(text, parts, ("frequency", "amplitude"))
        f_hz, amplitude = values[0], values[1] if len(values) > 1 else 1.0
        if not 0 < f_hz < 0.5 / dt_s:
            raise ConfigError(f"reference {text!r}: frequency {f_hz:g} Hz outside "
                              f"(0, {0.5 / dt_s:g}) Hz (Nyquist of the loop)")
        shape = manoeuvres.ReferenceSine(name="sine", duration_s=math.inf, figures=(),
                                         description="", amplitude_nm=amplitude,
                                         frequency_hz=f_hz)
        return Profile(shape.reference_nm, dt_s, text)
    if key == "chirp":
        values = _floats(text, parts, ("f0", "f1", "duration", "amplitude"))
        if values and len(values) < 3:
            raise ConfigError(f"reference {text!r}: chirp:F0:F1:T[:A] needs F0, F1 and T")
        f0, f1, duration, amplitude = [*values, 1.0][:4] if values else (0.1, 20.0, 20.0, 1.0)
        if not (0 <= f0 < 0.5 / dt_s and 0 <= f1 < 0.5 / dt_s and duration > 0):
            raise ConfigError(f"reference {text!r}: need 0 <= F0, F1 < {0.5 / dt_s:g} Hz and "
                              f"T > 0 s")
        return Profile(_chirp(f0, f1, duration, amplitude), dt_s, text)
    if text in manoeuvres.MANOEUVRES and not parts:
        return Profile(manoeuvres.MANOEUVRES[text].reference_nm, dt_s, text)
    path = Path(text)
    if text and (path.suffix.lower() == ".csv" or path.exists()):
        t_s, r_nm = load_csv(path)
        # the whole file, not only the 60 s that Profile samples: a row past a minute
        # beyond the DBC's range would otherwise reach the controller as it is
        # (interpolation stays within the rows' extremes, so the rows decide)
        i = int(np.argmax(np.abs(r_nm)))
        if abs(r_nm[i]) > REFERENCE_LIMIT_NM:
            raise ConfigError(f"reference {text}: {r_nm[i]:g} Nm at t = {t_s[i]:g} s beyond "
                              f"the +-{REFERENCE_LIMIT_NM:g} Nm of SteeringTorqueReference")
        return Profile(lambda t: np.interp(t, t_s, r_nm), dt_s, text)
    known = ", ".join(["can", "step[:A]", "sine:F[:A]", "chirp[:F0:F1:T[:A]]", "FILE.csv",
                       *manoeuvres.MANOEUVRES])
    raise ConfigError(f"unknown reference {spec!r} (choose from {known})")
