"""Weighting filters of the H-infinity designs, built from the entries of design.toml.

Every weight is a proper, stable, minimum-phase SISO transfer function with no pure
integrator: a pure integrator puts a zero of the generalized plant on the imaginary axis and
the Riccati solvers fail (DESIGN.md facts), so the "integral" weight is
``(s/M + w_b) / (s + w_b A)`` with a small ``A`` (1e-3 worked; 1e-4 made the Riccati equations
ill-conditioned).

Kinds (``kind = ...`` in a TOML table):

- ``lowpass``: ``(s/M + w_b) / (s + w_b A)``: gain ``1/A`` at DC, 1 at about ``w_b``, ``1/M`` at
  high frequency (the sensitivity weight W_S: bound |S| by ``A`` below and ``M`` above);
  with ``order = n`` (default 1) the n-th power of the same shape with ``M^(1/n)``, ``A^(1/n)``:
  the same DC and high-frequency bounds, a slope of n x 20 dB/decade in between (a steeper
  W_S asks for a small error at 3 Hz without pushing the crossover up);
- ``highpass``: ``(s + w_b/M) / (A s + w_b)``: ``1/M`` at DC, about 1 at ``w_b``, ``1/A`` at high
  frequency (W_T, W_KS roll-off);
- ``constant``: ``gain``;
- ``pt1``: ``gain * w_b / (s + w_b)`` (the expected spectrum of a disturbance or a noise);
- ``pt2``: ``gain * w_b^2 / (s^2 + 2 zeta w_b s + w_b^2)`` (``zeta`` default 0.7; an ideal
  reference response of a model-matching design).

Corner frequencies are given in Hz (``f_hz``) and converted with 2 pi.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import control as ct

from controllers.settings import number
from eps_rt.errors import DesignError

_KINDS = ("lowpass", "highpass", "constant", "pt1", "pt2")
_KEYS = {"constant": ("gain",), "pt1": ("gain", "f_hz"), "pt2": ("f_hz", "zeta", "gain"),
         "lowpass": ("m", "a", "f_hz", "order"), "highpass": ("m", "a", "f_hz")}
"""The keys each kind reads (besides ``kind``): any other is a typo that changed nothing."""


def _number(table: Mapping, key: str, where: str) -> float:
    """A weight's required positive, finite number (the design file's rule for numbers)."""
    value = number(table, key, where, required=True)
    assert value is not None                # required: absent is refused
    return value


def weight(table: Mapping, where: str) -> ct.TransferFunction:
    """One weight from its TOML table.

    Parameters
    ----------
    table : mapping
        ``{"kind": ..., ...}`` with the keys of that kind (module docstring).
    where : str
        Name for error messages, e.g. ``"design.toml [hinf_modified.w_s]"``.

    Raises
    ------
    DesignError
        For an unknown kind, a key the kind does not read, or a missing, non-numeric or
        non-positive key.
    """
    if not isinstance(table, Mapping):
        raise DesignError(f"{where}: must be a weight table ({{ kind = ..., ... }}), got "
                          f"{table!r}")
    kind = table.get("kind")
    if kind not in _KINDS:
        raise DesignError(f"{where}: 'kind' must be one of {', '.join(_KINDS)}, got {kind!r}")
    unknown = sorted(set(table) - {"kind", *_KEYS[kind]})
    if unknown:
        raise DesignError(f"{where}: unknown key '{unknown[0]}' for kind {kind} (known: kind, "
                          f"{', '.join(_KEYS[kind])})")
    s = ct.tf("s")
    if kind == "constant":
        return ct.tf([_number(table, "gain", where)], [1.0])
    wb = 2.0 * math.pi * _number(table, "f_hz", where)
    if kind == "pt1":
        return _number(table, "gain", where) * wb / (s + wb)
    if kind == "pt2":
        zeta = _number(table, "zeta", where) if "zeta" in table else 0.7
        gain = _number(table, "gain", where) if "gain" in table else 1.0
        return gain * wb**2 / (s**2 + 2.0 * zeta * wb * s + wb**2)
    M = _number(table, "m", where)
    A = _number(table, "a", where)
    if kind == "lowpass":
        if A >= 1.0 / M:
            raise DesignError(f"{where}: a lowpass needs a < 1/m (DC gain 1/a above the high-"
                              f"frequency gain 1/m), got a={A}, m={M}")
        n = table.get("order", 1)
        # int() made 2.5 a 2 and "2" a 2 silently, and "x" a ValueError traceback
        if isinstance(n, bool) or not isinstance(n, int) or n < 1 or n > 4:
            raise DesignError(f"{where}: 'order' must be an integer 1 to 4, got {n!r}")
        m_n, a_n = M ** (1.0 / n), A ** (1.0 / n)
        return ((s / m_n + wb) / (s + wb * a_n)) ** n
    if A >= M:
        raise DesignError(f"{where}: a highpass needs a < m, got a={A}, m={M}")
    return (s + wb / M) / (A * s + wb)
