"""Design plants and the generalized plants of the H-infinity problems (paper eqs. 22 and 26).

The design plant is the linear model of ``bench_sim.linear`` (four-mass or the three-mass
reduction, with the PT1 motor, the driver arm and the tyre) with the loop's latency in front of
the motor input: one sample of computation delay plus the zero-order hold's half sample,
``delay_s = 1.5 dt``, as a Padé approximant. A design that ignores it is 0.15 Nm worse in the
step overshoot (DESIGN.md facts).

Generalized plants are built with ``control.interconnect`` from named blocks (not ``augw``,
which warns and cannot express eq. 26).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping

import control as ct
import numpy as np

from bench_sim.linear import LinearModel, four_mass_model, three_mass_model
from bench_sim.params import EpsParams
from controllers.weights import weight
from eps_rt.errors import DesignError

#: Disturbance inputs of the reduced model's three masses (steering wheel, rack, rotor).
DISTURBANCES = ("d_swh_nm", "d_rac_n", "d_rot_nm")


def linear_model(p: EpsParams, model: str) -> LinearModel:
    """The ``four_mass`` or ``three_mass`` linear model with motor PT1, driver arm and tyre."""
    if model == "four_mass":
        return four_mass_model(p, motor_pt1=True, driver=True, tyre=True)
    if model == "three_mass":
        return three_mass_model(p, motor_pt1=True, driver=True, tyre=True)
    raise DesignError(f"design model must be 'four_mass' or 'three_mass', got {model!r}")


def as_ss(m: LinearModel, inputs: list[str], outputs: list[str], name: str) -> ct.StateSpace:
    """The named channels of a :class:`LinearModel` as a named ``control.StateSpace``."""
    sub = m.select(inputs, outputs)
    return ct.ss(sub.A, sub.B, sub.C, sub.D, inputs=inputs, outputs=outputs, name=name)


def delay(delay_s: float, order: int, inp: str, out: str) -> ct.StateSpace:
    """Padé approximant of a pure delay, ``inp -> out``; a unit gain if ``delay_s == 0``."""
    if delay_s <= 0.0:
        return ct.ss([], [], [], [[1.0]], inputs=[inp], outputs=[out], name="delay")
    num, den = ct.pade(delay_s, order)
    return ct.ss(ct.tf(num, den), inputs=[inp], outputs=[out], name="delay")


def design_plant(p: EpsParams, model: str, delay_s: float, pade_order: int = 1
                 ) -> ct.StateSpace:
    """Plant ``(u, d_swh, d_rac, d_rot) -> (y1 torque_nm, y2 rotor_velocity_radps)`` with the
    loop latency on ``u`` (the motor torque request [Nm])."""
    lin = linear_model(p, model)
    g = as_ss(lin, ["motor_torque_req_nm", *DISTURBANCES],
              ["torque_nm", "rotor_velocity_radps"], "G")
    dl = delay(delay_s, pade_order, "u", "motor_torque_req_nm")
    ins, outs = ["u", *DISTURBANCES], ["torque_nm", "rotor_velocity_radps"]
    return ct.interconnect([dl, g], inplist=ins, outlist=outs, inputs=ins, outputs=outs,
                           name="Gd")


def _siso(tf: ct.TransferFunction, inp: str, out: str, name: str) -> ct.StateSpace:
    return ct.ss(tf, inputs=[inp], outputs=[out], name=name)


def sks_t_plant(p: EpsParams, settings: Mapping, where: str) -> ct.StateSpace:
    """Generalized plant of the S/KS/T problem (paper eq. 22).

    Inputs ``(r, u)``; outputs ``(z1, z2, z3, e)`` with ``z1 = W_S e``, ``z2 = W_T y``,
    ``z3 = W_KS u`` and the measurement ``e = r - y`` (y the steering torque).
    """
    g = design_plant(p, settings["model"], settings["delay_s"], settings.get("pade_order", 1))
    g = _interconnect([g], inplist=["u"], outlist=["torque_nm"], inputs=["u"],
                      outputs=["torque_nm"], name="G1")
    err = ct.summing_junction(["r", "-torque_nm"], "e", name="err")
    blocks = [g, err,
              _siso(weight(settings["w_s"], f"{where}.w_s"), "e", "z1", "WS"),
              _siso(weight(settings["w_t"], f"{where}.w_t"), "torque_nm", "z2", "WT"),
              _siso(weight(settings["w_ks"], f"{where}.w_ks"), "u", "z3", "WKS")]
    return _interconnect(blocks, inplist=["r", "u"], outlist=["z1", "z2", "z3", "e"],
                         name="P_sksT")


def modified_plant(p: EpsParams, settings: Mapping, where: str) -> ct.StateSpace:
    """Generalized plant of the modified robust problem (paper eq. 26).

    Inputs ``(r, d1, d2, d3, n1, n2, u)``; outputs ``(z1, z2, z3, r, ym1, ym2)`` with
    ``d_i`` the normalised unknown forces at the three masses (scaled by ``W_d,i``), ``n1, n2``
    the normalised noises of the torque and rotor-velocity sensors (``W_n1, W_n2``),
    ``ym1 = y1 + W_n1 n1``, ``ym2 = y2 + W_n2 n2``, ``z1 = W_S (r - ym1)``, ``z2 = W_T y1``,
    ``z3 = W_KS u``. With a ``t_ideal`` table the error is ``T_ideal r - ym1`` (model
    matching, :func:`reference_model`) instead of ``r - ym1``. An optional ``w_r`` (the
    expected reference spectrum) filters the exogenous reference before it reaches the error
    and the controller's ``r`` input. The controller sees ``(r, ym1, ym2)``: a
    two-degree-of-freedom law on the reference, the measured torque and the rotor velocity.
    """
    g = design_plant(p, settings["model"], settings["delay_s"], settings.get("pade_order", 1))
    wd = settings["w_d"]
    blocks = [g]
    for i, dname in enumerate(DISTURBANCES, start=1):
        if dname not in wd:
            raise DesignError(f"{where}.w_d: missing table '{dname}'")
        blocks.append(_siso(weight(wd[dname], f"{where}.w_d.{dname}"), f"d{i}", dname,
                            f"Wd{i}"))
    blocks += [
        _siso(weight(settings["w_n1"], f"{where}.w_n1"), "n1", "nt", "Wn1"),
        _siso(weight(settings["w_n2"], f"{where}.w_n2"), "n2", "nv", "Wn2"),
        ct.summing_junction(["torque_nm", "nt"], "ym1", name="sum1"),
        ct.summing_junction(["rotor_velocity_radps", "nv"], "ym2", name="sum2"),
        _siso(weight(settings["w_s"], f"{where}.w_s"), "e", "z1", "WS"),
        _siso(weight(settings["w_t"], f"{where}.w_t"), "torque_nm", "z2", "WT"),
        _siso(weight(settings["w_ks"], f"{where}.w_ks"), "u", "z3", "WKS"),
    ]
    # the reference reaches the error and the controller through W_r (the expected reference
    # spectrum; absent: a unit gain, as in eq. 26)
    wr = weight(settings["w_r"], f"{where}.w_r") if "w_r" in settings else ct.tf([1.0], [1.0])
    blocks += [_siso(wr, "r", "r_meas", "Wr")]
    if "t_ideal" in settings:
        # model matching (two-degree-of-freedom): the error is measured against the ideal
        # response T_ideal r, not r itself, so the reference path may invert the plant up to
        # T_ideal (its delay included) without asking the feedback for the impossible
        blocks += [reference_model(settings["t_ideal"], f"{where}.t_ideal", "r_meas",
                                   "r_ideal"),
                   ct.summing_junction(["r_ideal", "-ym1"], "e", name="err")]
    else:
        blocks.append(ct.summing_junction(["r_meas", "-ym1"], "e", name="err"))
    return _interconnect(blocks, inplist=["r", "d1", "d2", "d3", "n1", "n2", "u"],
                         outlist=["z1", "z2", "z3", "r_meas", "ym1", "ym2"],
                         name="P_modified")


def reference_model(table: Mapping, where: str, inp: str, out: str) -> ct.StateSpace:
    """The ideal reference response ``T_ideal`` of a model-matching design, ``inp -> out``.

    ``table``: a weight table (``controllers.weights``, e.g. ``kind = "pt2"``: a well damped
    second order at ``f_hz``) and optionally ``delay_s`` with ``pade_order`` (default 1), the
    latency the real loop cannot avoid (one sample of computation delay and the hold).
    """
    if not isinstance(table, Mapping):
        raise DesignError(f"{where}: must be a table ({{ kind = ..., ... }}), got {table!r}")
    shape = ct.ss(weight({k: v for k, v in table.items() if k not in ("delay_s", "pade_order")},
                         where))
    # float()/int() of a string gave a ValueError traceback, and int(1.5) a silent 1
    delay_s = table.get("delay_s", 0.0)
    if isinstance(delay_s, bool) or not isinstance(delay_s, int | float) or not (
            math.isfinite(delay_s) and delay_s >= 0.0):
        raise DesignError(f"{where}: 'delay_s' must be a number >= 0, got {delay_s!r}")
    pade = table.get("pade_order", 1)
    if isinstance(pade, bool) or not isinstance(pade, int) or not 1 <= pade <= 10:
        raise DesignError(f"{where}: 'pade_order' must be an integer 1 to 10, got {pade!r}")
    if delay_s > 0.0:
        num, den = ct.pade(float(delay_s), pade)
        shape = ct.series(ct.ss(ct.tf(num, den)), shape)
    return ct.ss(shape.A, shape.B, shape.C, shape.D, inputs=[inp], outputs=[out],
                 name="Tideal")


def _interconnect(blocks: list, **kwargs) -> ct.StateSpace:
    # outputs of the plant block that a problem does not use (e.g. the rotor velocity in
    # S/KS/T) are expected; python-control warns about each
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Unused", category=UserWarning)
        return ct.interconnect(blocks, **kwargs)


def discrete_loop_plant(p: EpsParams, dt_s: float, model: str = "four_mass"
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ZOH discretisation of ``u -> (torque_nm, rotor_velocity_radps)`` with one sample of
    computation delay (an extra state holding last cycle's command).

    Returns
    -------
    Ad, Bd, Cd : ndarray
        ``x[k+1] = Ad x[k] + Bd u[k]``, ``y[k] = Cd x[k]``; shapes (n+1, n+1), (n+1, 1),
        (2, n+1). The command computed at sample k acts from sample k+1 on.
    """
    lin = linear_model(p, model)
    sub = lin.select(["motor_torque_req_nm"], ["torque_nm", "rotor_velocity_radps"])
    sysd = ct.c2d(ct.ss(sub.A, sub.B, sub.C, sub.D), dt_s, method="zoh")
    n = sysd.nstates
    Ad = np.zeros((n + 1, n + 1))
    Ad[:n, :n] = sysd.A
    Ad[:n, n:] = sysd.B
    Bd = np.zeros((n + 1, 1))
    Bd[n, 0] = 1.0
    Cd = np.hstack([sysd.C, np.zeros((2, 1))])
    return Ad, Bd, Cd


#: The friction elements, as (friction amplitude, regularisation speed, damping field).
_FRICTION = {"swh": ("fric_swh_nm", "v96_swh_radps", "b_swh_nms_per_rad"),
             "rac": ("fric_rac_n", "v96_rac_mps", "b_rac_ns_per_m"),
             "bnu": ("fric_bnu_nm", "v96_bnu_radps", "b_bnu_nms_per_rad"),
             "rot": ("fric_rot_nm", "v96_rot_radps", "b_rot_nms_per_rad")}


def stuck_params(p: EpsParams, stuck: tuple[str, ...]) -> EpsParams:
    """Parameters of the plant linearised at rest for the masses in ``stuck``.

    Near zero speed the tanh friction ``F_c tanh(2 v / v96)`` is a viscous damper of
    ``2 F_c / v96`` (400 kNs/m at the rack: the rack practically sticks). A controller must
    keep these linearisations stable too, or it limit-cycles whenever a mass sticks.
    """
    import dataclasses

    changes = {}
    for name in stuck:
        fric, v96, damp = _FRICTION[name]
        changes[damp] = getattr(p, damp) + 2.0 * getattr(p, fric) / getattr(p, v96)
    return dataclasses.replace(p, **changes)


def stuck_combinations() -> list[tuple[str, ...]]:
    """Every subset of the four friction elements (16, the empty one first)."""
    import itertools

    names = tuple(_FRICTION)
    return [c for k in range(len(names) + 1) for c in itertools.combinations(names, k)]
