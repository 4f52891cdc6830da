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

from eps_rt.errors import DesignError, beyond_float, shown

#: Weight tables each method's generalized plant reads (``w_d``: a table of three tables).
WEIGHTS = {"hinf_modified": ("w_s", "w_t", "w_ks", "w_n1", "w_n2", "w_d"),
           "hinf_sksT": ("w_s", "w_t", "w_ks"),
           "lqg": (), "pid": (), "cascade": ()}
#: Methods whose design plant needs ``model`` (``four_mass`` or ``three_mass``).
_WITH_MODEL = ("hinf_modified", "hinf_sksT", "lqg")

#: Keys of the shared tables of a design file, and the tables a design file may have.
COMMON_KEYS = {"loop": ("dt_s", "torque_limit_nm", "rate_limit_nm_per_s"),
               "plant": ("params",),
               "acceptance": ("robust_stability",),
               "reduction": ("velocity_scale_radps", "slow_hz", "prewarp_hz")}
CONTROLLER_TABLES = ("hinf_modified", "hinf_sksT", "pid", "cascade", "lqg")
_EVERY_METHOD = ("method", "delay_s", "robust_stability", "model_following")
_SYNTHESIS = ("model", "pade_order", "min_order", "max_order")
_GAMMA = ("gamma_factor", "gamma_max")
#: Every key a controller table of each method may hold: what the build reads for it
#: (:mod:`controllers.build`, :mod:`controllers.plants`, :mod:`controllers.classic`,
#: :mod:`controllers.lqg`). Any other key is a typo that would silently give the default.
SECTION_KEYS = {
    "hinf_modified": (*_EVERY_METHOD, *_SYNTHESIS, *_GAMMA, *WEIGHTS["hinf_modified"],
                      "w_r", "t_ideal"),
    "hinf_sksT": (*_EVERY_METHOD, *_SYNTHESIS, *_GAMMA, *WEIGHTS["hinf_sksT"]),
    "lqg": (*_EVERY_METHOD, *_SYNTHESIS, "q_torque", "q_integral", "r_u", "q_ltr",
            "friction_sizes", "noise_torque_nm", "noise_velocity_radps"),
    "pid": (*_EVERY_METHOD, "kp", "ki", "kd", "tf_s"),
    "cascade": (*_EVERY_METHOD, "kp_torque", "ki_torque", "kp_velocity", "kd_velocity",
                "tf_s"),
}
#: The disturbance weights of ``w_d`` (``controllers.plants.DISTURBANCES``).
W_D_KEYS = ("d_swh_nm", "d_rac_n", "d_rot_nm")


def check_known_keys(table: Mapping, known: tuple[str, ...], where: str,
                     what: str = "key") -> None:
    """Refuse a key of ``table`` that is not in ``known``: a misspelt key is otherwise never
    read, and the build would quietly use its default (``torque_limit = 2`` for
    ``torque_limit_nm`` left the design simulations at 4 Nm).

    Raises
    ------
    DesignError
        Naming the first unknown key and the known ones.
    """
    unknown = sorted(set(table) - set(known))
    if unknown:
        raise DesignError(f"{where}: unknown {what} '{unknown[0]}' (known: "
                          f"{', '.join(known)})")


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
    if beyond_float(value):     # TOML integers have any length: isfinite raised OverflowError
        raise DesignError(f"{where}: '{key}' = {beyond_float(value)}")
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise DesignError(f"{where}: '{key}' must be a finite number, got {shown(value)}")
    if value < minimum or (value == minimum and not inclusive):
        raise DesignError(f"{where}: '{key}' must be {'>=' if inclusive else '>'} {minimum:g}, "
                          f"got {shown(value)}")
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
    """The tables of a design file and the keys of ``[loop]``, ``[plant]``, ``[reduction]``
    and ``[acceptance]`` (``where``: the file's name).

    Raises
    ------
    DesignError
        An unknown table or key (a typo), a missing ``dt_s``, or a key of the wrong type or
        sign (``[plant] params`` not a string).
    """
    check_known_keys({k: v for k, v in doc.items() if not k.startswith("_")},
                     (*COMMON_KEYS, *CONTROLLER_TABLES), where, "table")
    for table, keys in COMMON_KEYS.items():
        if table in doc:
            if not isinstance(doc[table], Mapping):
                raise DesignError(f"{where}: {table} must be a table [{table}], got "
                                  f"{doc[table]!r}")
            check_known_keys(doc[table], keys, f"{where} [{table}]")
    loop, red = doc["loop"], doc["reduction"]
    number(loop, "dt_s", f"{where} [loop]", required=True)
    for key in ("torque_limit_nm", "rate_limit_nm_per_s"):
        number(loop, key, f"{where} [loop]")
    for key in ("velocity_scale_radps", "slow_hz"):
        number(red, key, f"{where} [reduction]")
    prewarp = number(red, "prewarp_hz", f"{where} [reduction]", inclusive=True)
    nyquist = 0.5 / float(loop["dt_s"])
    if prewarp is not None and prewarp >= nyquist:  # refused only after the synthesis before
        raise DesignError(f"{where} [reduction]: 'prewarp_hz' must be below the Nyquist "
                          f"frequency {nyquist:g} Hz of dt_s = {loop['dt_s']:g} s, got {prewarp:g}")
    flag(doc.get("acceptance", {}), "robust_stability", f"{where} [acceptance]")
    params = doc.get("plant", {}).get("params", "")
    if not isinstance(params, str):   # a number reached Path() deep in the build: a traceback
        raise DesignError(f"{where} [plant]: 'params' must be a path string (\"\": the shipped "
                          f"bench_sim/data/eps_default.toml), got {params!r}")


def check_section(section: Mapping, where: str) -> None:
    """The keys every method shares: model, delay, gamma settings, flags, weight tables.

    Raises
    ------
    DesignError
        A key the method does not read (:data:`SECTION_KEYS`, a typo), a missing ``model``
        or weight table, or a key of the wrong type or sign.
    """
    method = section["method"]
    check_known_keys(section, SECTION_KEYS[method], f"{where} (method {method})")
    if isinstance(section.get("w_d"), Mapping):
        check_known_keys(section["w_d"], W_D_KEYS, f"{where}.w_d", "disturbance")
    if method in _WITH_MODEL and section.get("model") not in ("four_mass", "three_mass"):
        # any string passed here, and the plant's own line named neither file nor table
        raise DesignError(f"{where}: 'model' must be 'four_mass' or 'three_mass', got "
                          f"{section.get('model')!r}")
    if method in _WITH_MODEL:
        number(section, "delay_s", where, required=True, inclusive=True)
    else:
        number(section, "delay_s", where, inclusive=True)
    pade = section.get("pade_order", 1)
    if isinstance(pade, bool) or not isinstance(pade, int) or not 1 <= pade <= 10:
        raise DesignError(f"{where}: 'pade_order' must be an integer 1 to 10, got "
                          f"{shown(pade)}")
    number(section, "gamma_factor", where, minimum=1.0, inclusive=True)
    number(section, "gamma_max", where)
    flag(section, "robust_stability", where)
    if "model_following" in section:
        check_model_following(section["model_following"], f"{where}.model_following")
    for key in WEIGHTS[method]:
        table = section.get(key)
        if key == "w_d" and not isinstance(table, Mapping):
            # not one weight but one per disturbance: the weight-table hint was wrong here
            raise DesignError(f"{where}: 'w_d' must be a table of the disturbance weights "
                              f"([{where.rsplit('[', 1)[-1].rstrip(']')}.w_d] with "
                              f"{', '.join(f'{d} = {{ kind = ..., ... }}' for d in W_D_KEYS)}"
                              f"), got {table!r}")
        if not isinstance(table, Mapping):
            raise DesignError(f"{where}: '{key}' must be a weight table "
                              f"({key} = {{ kind = ..., ... }}), got {table!r}")


#: Keys of a ``model_following`` table (:mod:`controllers.model_following`).
MODEL_FOLLOWING_KEYS = ("model_hz", "drop_zeros_above_hz", "keep_poles_below_hz",
                        "extra_order", "prewarp_hz")


def check_model_following(table: object, where: str) -> None:
    """A controller's ``model_following`` table: known keys, ``model_hz`` required, every
    frequency a positive number, ``extra_order`` an integer >= 0 (a negative ``model_hz`` or a
    number instead of the table ended in a scipy ValueError or AttributeError traceback).

    Raises
    ------
    DesignError
        Naming ``where`` and the key.
    """
    if not isinstance(table, Mapping):
        raise DesignError(f"{where}: must be a table ({{ model_hz = ..., ... }}), got "
                          f"{table!r}")
    check_known_keys(table, MODEL_FOLLOWING_KEYS, where)
    number(table, "model_hz", where, required=True)
    for key in ("drop_zeros_above_hz", "keep_poles_below_hz", "prewarp_hz"):
        number(table, key, where)
    extra = table.get("extra_order", 0)
    if isinstance(extra, bool) or not isinstance(extra, int) or extra < 0:
        raise DesignError(f"{where}: 'extra_order' must be an integer >= 0, got "
                          f"{shown(extra)}")
