"""LQG state controller with loop transfer recovery and integral action (paper section 4.2).

Regulator: LQR on the design plant (linear model + loop latency) augmented with the integral
of the torque error ``x_i' = r - y``; cost ``q_torque y^2 + q_integral x_i^2 + r_u u^2``
(torque in Nm, its integral in Nm s, motor torque in Nm).

Observer: a Kalman filter on both measurements (torque, rotor velocity). Process noise: the
friction forces at the three masses (``W_d``-sized, as in the H-infinity design) plus the loop
transfer recovery term ``q_ltr^2 B B^T`` at the plant input (Doyle and Stein): raising
``q_ltr`` makes the loop broken at the input approach the LQR loop, recovering its margins.
``control.lqe`` takes no cross-covariance, which this construction does not need.

Controller (inputs r, y, w; output u)::

    xh' = (A - B Kx - L C) xh - B Ki x_i + L (y, w)
    x_i' = r - y
    u   = -Kx xh - Ki x_i
"""

from __future__ import annotations

from collections.abc import Mapping

import control as ct
import numpy as np

from bench_sim.params import EpsParams
from controllers.plants import DISTURBANCES, design_plant
from eps_rt.errors import DesignError, beyond_float, shown


def _positive(settings: Mapping, key: str, where: str) -> float:
    value = settings.get(key)
    if beyond_float(value):     # TOML integers have any length: float() raised OverflowError
        raise DesignError(f"{where}: '{key}' = {beyond_float(value)}")
    if not isinstance(value, int | float) or isinstance(value, bool) or value <= 0.0:
        raise DesignError(f"{where}: '{key}' must be a number > 0, got {shown(value)}")
    return float(value)


def lqg_ltr(p: EpsParams, settings: Mapping, where: str = "lqg") -> ct.StateSpace:
    """The continuous LQG/LTR controller, inputs ``(r, y, w)``, output ``u``.

    Keys: ``model``, ``delay_s``, ``q_torque``, ``q_integral``, ``r_u``, ``q_ltr``,
    ``friction_sizes`` (three numbers: swh [Nm], rack [N], rotor [Nm]),
    ``noise_torque_nm``, ``noise_velocity_radps``.

    Raises
    ------
    DesignError
        For a bad key, or if a Riccati equation has no stabilising solution.
    """
    g = design_plant(p, settings["model"], settings["delay_s"], settings.get("pade_order", 1))
    A, B = np.asarray(g.A), np.asarray(g.B)
    C = np.asarray(g.C)
    n = A.shape[0]
    Bu, Bd = B[:, :1], B[:, 1:1 + len(DISTURBANCES)]
    C1 = C[:1]
    Aa = np.block([[A, np.zeros((n, 1))], [-C1, np.zeros((1, 1))]])
    Ba = np.vstack([Bu, [[0.0]]])
    Q = np.zeros((n + 1, n + 1))
    Q[:n, :n] = _positive(settings, "q_torque", where) * (C1.T @ C1)
    Q[n, n] = _positive(settings, "q_integral", where)
    R = np.array([[_positive(settings, "r_u", where)]])
    raw = settings.get("friction_sizes", ())
    # np.asarray("big", dtype=float) was a ValueError traceback, and true a silent 1.0
    if not isinstance(raw, list | tuple) or not all(
            isinstance(v, int | float) and not isinstance(v, bool) and not beyond_float(v)
            and np.isfinite(v) for v in raw):
        raise DesignError(f"{where}: 'friction_sizes' needs {len(DISTURBANCES)} numbers > 0 "
                          f"(swh Nm, rack N, rotor Nm), got {shown(raw)}")
    sizes = np.asarray(raw, dtype=float)
    if sizes.shape != (len(DISTURBANCES),) or np.any(sizes <= 0.0):
        raise DesignError(f"{where}: 'friction_sizes' needs {len(DISTURBANCES)} numbers > 0")
    W = Bd @ np.diag(sizes**2) @ Bd.T + _positive(settings, "q_ltr", where) ** 2 * (Bu @ Bu.T)
    V = np.diag([_positive(settings, "noise_torque_nm", where) ** 2,
                 _positive(settings, "noise_velocity_radps", where) ** 2])
    try:
        Ka, _, _ = ct.lqr(Aa, Ba, Q, R)
        L, _, _ = ct.lqe(A, np.eye(n), C, W, V)
    except (ValueError, np.linalg.LinAlgError, ct.ControlArgument) as error:
        raise DesignError(f"{where}: Riccati equation failed ({error})") from error
    Ka, L = np.asarray(Ka), np.asarray(L)
    Kx, Ki = Ka[:, :n], Ka[:, n:]
    Ak = np.block([[A - Bu @ Kx - L @ C, -Bu @ Ki], [np.zeros((1, n)), np.zeros((1, 1))]])
    Bk = np.block([[np.zeros((n, 1)), L], [np.array([[1.0, -1.0, 0.0]])]])
    Ck = -Ka
    Dk = np.zeros((1, 3))
    return ct.ss(Ak, Bk, Ck, Dk)
