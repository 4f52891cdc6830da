"""Checks of the design file (``controllers/data/design.toml``) before anything is computed.

Every key that the build reads as a number, a flag, a name or a weight table is checked here,
so a typo in the file is a one-line :class:`~eps_rt.errors.DesignError` that names the file,
the table and the key, never a ``KeyError``/``ValueError`` traceback from deep inside the
synthesis (and a string such as ``robust_stability = "no"`` is not silently truthy).
The method-specific gains (PID, cascade, LQG weights) and the weight tables' own keys are
checked where they are read (:mod:`controllers.classic`, :mod:`controllers.lqg`,
:mod:`controllers.weights`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

from eps_rt.errors import DesignError

#: Weight tables each method's generalized plant reads (``w_d``: a table of three tables).
WEIGHTS = {"hinf_modified": ("w_s", "w_t", "w_ks", "w_n1", "w_n2", "w_d"),
           "hinf_sksT": ("w_s", "w_t", "w_ks"),
           "lqg": (), "pid": (), "cascade": ()}
#: Methods whose design plant needs ``model`` (``four_mass`` or ``three_mass``).
_WITH_MODEL = ("hinf_modified", "hinf_sksT", "lqg")


def number(table: Mapping, key: str, where: str, *, minimum: float = 0.0,
           inclusive: bool = False, required: bool = False) -> float | None:
    """``table[key]`` as a finite float above ``minimum`` (``>=`` if ``inclusive``).

    Returns None when the key is absent and not ``required``.
    """
    if key not in table:
        if required:
            raise DesignError(f"{where}: missing key '{key}'")
        return None
    value = table[key]
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise DesignError(f"{where}: '{key}' must be a finite number, got {value!r}")
    if value < minimum or (value == minimum and not inclusive):
        raise DesignError(f"{where}: '{key}' must be {'>=' if inclusive else '>'} {minimum:g}, "
                          f"got {value}")
    return float(value)


def flag(table: Mapping, key: str, where: str) -> bool | None:
    """``table[key]`` as a TOML boolean, None when absent."""
    if key not in table:
        return None
    value = table[key]
    if not isinstance(value, bool):
        raise DesignError(f"{where}: '{key}' must be true or false, got {value!r}")
    return value


def check_common(doc: Mapping, where: str) -> None:
    """``[loop]``, ``[reduction]`` and ``[acceptance]`` of a design file (``where``: its name).

    Raises
    ------
    DesignError
        A missing ``dt_s``, or a key of the wrong type or sign.
    """
    loop, red = doc["loop"], doc["reduction"]
    number(loop, "dt_s", f"{where} [loop]", required=True)
    for key in ("torque_limit_nm", "rate_limit_nm_per_s"):
        number(loop, key, f"{where} [loop]")
    for key in ("velocity_scale_radps", "slow_hz"):
        number(red, key, f"{where} [reduction]")
    number(red, "prewarp_hz", f"{where} [reduction]", inclusive=True)
    acceptance = doc.get("acceptance", {})
    if not isinstance(acceptance, Mapping):
        raise DesignError(f"{where}: acceptance must be a table [acceptance], got "
                          f"{acceptance!r}")
    flag(acceptance, "robust_stability", f"{where} [acceptance]")


def check_section(section: Mapping, where: str) -> None:
    """The keys every method shares: model, delay, gamma settings, flags, weight tables.

    Raises
    ------
    DesignError
        A missing ``model`` or weight table, or a key of the wrong type or sign.
    """
    method = section["method"]
    if method in _WITH_MODEL and not isinstance(section.get("model"), str):
        raise DesignError(f"{where}: 'model' must be 'four_mass' or 'three_mass', got "
                          f"{section.get('model')!r}")
    if method in _WITH_MODEL:
        number(section, "delay_s", where, required=True, inclusive=True)
    else:
        number(section, "delay_s", where, inclusive=True)
    pade = section.get("pade_order", 1)
    if isinstance(pade, bool) or not isinstance(pade, int) or not 1 <= pade <= 10:
        raise DesignError(f"{where}: 'pade_order' must be an integer 1 to 10, got {pade!r}")
    number(section, "gamma_factor", where, minimum=1.0, inclusive=True)
    number(section, "gamma_max", where)
    flag(section, "robust_stability", where)
    for key in WEIGHTS[method]:
        table = section.get(key)
        if not isinstance(table, Mapping):
            raise DesignError(f"{where}: '{key}' must be a weight table "
                              f"({key} = {{ kind = ..., ... }}), got {table!r}")
