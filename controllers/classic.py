"""The classical comparison controllers of the paper (section 4.2): PID and cascade.

Both are written as continuous three-input controllers ``u = K(s) (r, y, w)`` with r the torque
reference [Nm], y the measured torque [Nm] and w the rotor velocity [rad/s], the artifact's
input order, so they are discretised and executed like the H-infinity controllers.

Signs: a positive motor torque moves the rack in +x and *lowers* the torsion-bar torque
(``c_tse (phi_swh - i_pin x_rac)``, the plant's static gain is negative), so a positive torque
error asks for a negative motor torque: ``u = -PID(s) e``.
"""

from __future__ import annotations

from collections.abc import Mapping

import control as ct

from eps_rt.errors import DesignError


def _gain(settings: Mapping, key: str, where: str, positive: bool = False) -> float:
    value = settings.get(key)
    if not isinstance(value, int | float) or isinstance(value, bool):
        raise DesignError(f"{where}: '{key}' must be a number, got {value!r}")
    if value < 0.0 or (positive and value == 0.0):
        raise DesignError(f"{where}: '{key}' must be {'> 0' if positive else '>= 0'}, "
                          f"got {value}")
    return float(value)


def _pid_tf(kp: float, ki: float, kd: float, tf_s: float) -> ct.TransferFunction:
    s = ct.tf("s")
    out = kp + kd * s / (1.0 + tf_s * s)
    if ki > 0.0:
        out = out + ki / s
    return ct.tf(out)


def _three_input(k_r: ct.TransferFunction, k_y: ct.TransferFunction,
                 k_w: ct.TransferFunction) -> ct.StateSpace:
    """Minimal state space of the 1x3 row ``(k_r, k_y, k_w)``."""
    row = ct.tf([[k_r.num[0][0], k_y.num[0][0], k_w.num[0][0]]],
                [[k_r.den[0][0], k_y.den[0][0], k_w.den[0][0]]])
    return ct.minreal(ct.ss(row), verbose=False)


def pid(settings: Mapping, where: str = "pid") -> ct.StateSpace:
    """PID on the torque error with a filtered derivative.

    ``u = -(kp + ki/s + kd s / (1 + tf_s s)) (r - y)``; keys ``kp`` [Nm/Nm], ``ki`` [Nm/(Nm s)],
    ``kd`` [Nm s/Nm], ``tf_s`` [s] (derivative filter time constant).
    """
    c = _pid_tf(_gain(settings, "kp", where), _gain(settings, "ki", where),
                _gain(settings, "kd", where), _gain(settings, "tf_s", where, positive=True))
    zero = ct.tf([0.0], [1.0])
    return _three_input(-c, c, zero)


def cascade(settings: Mapping, where: str = "cascade") -> ct.StateSpace:
    """Cascade: PI on the steering torque outside, PD on the rotor velocity inside.

    Outer: ``w_ref = -(kp_torque + ki_torque/s) (r - y)`` [rad/s]; inner:
    ``u = (kp_velocity + kd_velocity s / (1 + tf_s s)) (w_ref - w)`` [Nm].
    """
    outer = _pid_tf(_gain(settings, "kp_torque", where), _gain(settings, "ki_torque", where),
                    0.0, 1.0)
    inner = _pid_tf(_gain(settings, "kp_velocity", where), 0.0,
                    _gain(settings, "kd_velocity", where),
                    _gain(settings, "tf_s", where, positive=True))
    through = ct.tf(inner * outer)
    return _three_input(-through, through, -inner)
