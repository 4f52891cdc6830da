"""Two-degree-of-freedom reference path by model following, folded into the artifact.

The feedback part of a controller with inputs ``(r, y, w)`` (torque reference, measured torque,
rotor velocity) keeps its ``y`` and ``w`` columns; its ``r`` column is replaced by a reference
generator that runs inside the same state space::

    u_ff = F(z) r                    F = Tustin(M(s) / G_T(s)): a stable inverse of the plant
    [y_m; w_m] = G_d(z) u_ff         G_d: the sampled plant with one sample of delay
    u = u_ff + K_yw(z) [y - y_m; w - w_m]

``G_T`` is the linear four-mass plant from the motor-torque request to the torsion-bar torque
(minimum phase here: zeros at the driver-arm/hand-wheel mode, about 3.5 Hz, and two far left
zeros, which are dropped as their gain), ``M`` a Bessel low-pass of the same relative degree,
so ``M / G_T`` is proper and stable, ``G_d`` the exact zero-order-hold model of the loop (the
same as :func:`controllers.plants.discrete_loop_plant`). On the linear plant the feedback
sees ``y - y_m = 0`` and the torque follows ``G_d F r``, close to ``M r`` delayed by one
sample; on the plant with friction the feedback acts on what the model does not explain.

Why this shape (docs/FRICTION.md, section "Two-degree-of-freedom base"): the closed loop's
own reference path lagged 19 degrees at 3 Hz (0.333 Nm on the linear plant), and no stable
prefilter in front of the controller's ``r`` input could remove that lag without gain peaks
that broke the step. Stability of the feedback loop, with the nominal plant and with each
stuck-friction linearisation, is unchanged: the closed loop's poles are those of the feedback
loop plus the generator's own (stable) poles, and the build checks them all.

The combined state is ``[x_K; z]`` (``z``: F's states, then the model's), so the artifact stays
one discrete state space with the inputs ``(torque_ref_nm, torque_nm, rotor_velocity_radps)``
and the runtime's executor, replay and report run it unchanged.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import control as ct
import numpy as np
from scipy import signal

from bench_sim.params import EpsParams
from controllers.plants import discrete_loop_plant, linear_model
from controllers.simulate import DiscreteController
from eps_rt.errors import DesignError


def plant_inverse(p: EpsParams, settings: Mapping, where: str) -> ct.StateSpace:
    """Continuous ``F = M / G_T``: motor torque [Nm] per torque reference [Nm].

    Settings: ``model_hz`` (cut-off of the Bessel model ``M``, magnitude normalised),
    ``drop_zeros_above_hz`` and ``keep_poles_below_hz`` (plant zeros faster than the first and
    poles faster than the second are replaced by their DC gain, so ``F`` inverts only the slow
    part of the plant).

    Raises
    ------
    DesignError
        A kept plant zero is not in the open left half plane (the inverse would be unstable).
    """
    lin = linear_model(p, "four_mass")
    sub = lin.select(["motor_torque_req_nm"], ["torque_nm"])
    gt = ct.tf(ct.ss(sub.A, sub.B, sub.C, sub.D))
    num = np.trim_zeros(np.asarray(gt.num[0][0], dtype=float), "f")
    den = np.asarray(gt.den[0][0], dtype=float)
    zeros, poles = np.roots(num), np.roots(den)
    gain = num[0] / den[0]
    fast = np.abs(zeros) > 2.0 * math.pi * float(settings.get("drop_zeros_above_hz", 300.0))
    gain *= float(np.real(np.prod(-zeros[fast])))
    zeros = zeros[~fast]
    # poles faster than keep_poles_below_hz (the belt/screw modes, the motor lag) stay in the
    # loop: inverting them needs kilo-newton-metre kicks on a reference step (the command is
    # limited to 4 Nm and 1000 Nm/s); they count with their DC gain
    slow = np.abs(poles) < 2.0 * math.pi * float(settings.get("keep_poles_below_hz", 1e9))
    gain /= float(np.real(np.prod(-poles[~slow])))
    poles = poles[slow]
    if np.any(zeros.real >= 0.0):
        raise DesignError(f"{where}: the plant has a zero at {zeros[zeros.real >= 0][0]:.3g} "
                          f"rad/s in the right half plane; its inverse would be unstable")
    # extra_order > 0: M rolls off faster than the plant, so F is strictly proper and a
    # reference step gives no jump in the command (the executor's rate limit is 1 Nm/ms)
    order = len(poles) - len(zeros) + int(settings.get("extra_order", 0))
    wc = 2.0 * math.pi * float(settings["model_hz"])
    b, a = signal.bessel(order, wc, analog=True, norm="mag")
    F = ct.tf(b, a) * ct.tf(np.real(np.poly(poles)), np.real(gain * np.poly(zeros)))
    return ct.ss(ct.minreal(F, verbose=False))


def reference_generator(p: EpsParams, settings: Mapping, dt_s: float, where: str
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Discrete ``r -> (u_ff, y_m, w_m)``: matrices ``(Ag, Bg, Cg, Dg)``, shapes (n, n), (n, 1),
    (3, n), (3, 1). F by Tustin prewarped at ``prewarp_hz``, the model exact (ZOH + delay)."""
    Fc = plant_inverse(p, settings, where)
    Fd = ct.c2d(Fc, dt_s, "tustin",
                prewarp_frequency=2.0 * math.pi * float(settings.get("prewarp_hz", 60.0)))
    Af, Bf = np.atleast_2d(Fd.A), np.asarray(Fd.B).reshape(-1, 1)
    Cf, Df = np.asarray(Fd.C).reshape(1, -1), np.asarray(Fd.D).reshape(1, 1)
    Am, Bm, Cm = discrete_loop_plant(p, dt_s)
    nf, nm = Af.shape[0], Am.shape[0]
    Ag = np.block([[Af, np.zeros((nf, nm))], [Bm @ Cf, Am]])
    Bg = np.vstack([Bf, Bm @ Df])
    Cg = np.vstack([np.hstack([Cf, np.zeros((1, nm))]), np.hstack([np.zeros((2, nf)), Cm])])
    Dg = np.vstack([Df, np.zeros((2, 1))])
    if np.max(np.abs(np.linalg.eigvals(Ag))) >= 1.0:
        raise DesignError(f"{where}: the reference generator is not stable; lower model_hz")
    return Ag, Bg, Cg, Dg


def fold(c: DiscreteController, p: EpsParams, settings: Mapping, where: str
         ) -> DiscreteController:
    """``c`` with its ``r`` column replaced by the model-following reference path.

    Returns a new controller of order ``c.order + n_generator`` with the same inputs and
    output; ``design["model_following"]`` records the settings and the generator's order.
    """
    Ag, Bg, Cg, Dg = reference_generator(p, settings, c.dt_s, where)
    n, ng = c.A.shape[0], Ag.shape[0]
    Byw, Dyw = c.B[:, 1:3], c.D[:, 1:3]
    Cu, Cyw = Cg[:1], Cg[1:3]
    Du, Dyw_g = Dg[:1], Dg[1:3]
    A = np.block([[c.A, -Byw @ Cyw], [np.zeros((ng, n)), Ag]])
    B = np.block([[-Byw @ Dyw_g, Byw], [Bg, np.zeros((ng, 2))]])
    C = np.hstack([c.C, Cu - Dyw @ Cyw])
    D = np.hstack([Du - Dyw @ Dyw_g, Dyw])
    design = dict(c.design)
    design["model_following"] = {**{k: v for k, v in settings.items()},
                                 "generator_order": ng, "feedback_order": n}
    return DiscreteController(c.name, c.dt_s, A, B, C, D, design)
