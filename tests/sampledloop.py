"""The sampled loop of a controller with the linear four-mass plant, built here from scratch.

The tests that check a controller's discrete stability (the committed artifacts, the build's
recorded radius, ``controllers.checks.discrete_stability``) compare against this loop, built
without the toolchain's code: the plant by the matrix exponential (zero-order hold), one
sample of computation delay, the controller on the measured torque and rotor velocity.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from bench_sim.linear import four_mass_model

DT_S = 1e-3


def sampled_loop_poles(p, A, B, C, D, dt_s: float = DT_S) -> np.ndarray:
    """Poles of the sampled loop of the controller ``(A, B, C, D)`` (the artifact's inputs
    ``torque_ref_nm, torque_nm, rotor_velocity_radps``; the reference, column 0 of B and D,
    does not enter the loop) with ``four_mass_model(p)`` (motor PT1, driver arm, tyre).

    States: plant x, the held command u_prev, controller xk::

        x+ = Ad x + Bd u_prev,  u_prev+ = Ck xk + Dk y,  xk+ = Ak xk + Bk y,  y = Cy x

    A controller without states (``A`` of shape (0, 0)) is a static feedback.
    """
    m = four_mass_model(p).select(["motor_torque_req_nm"], ["torque_nm", "rotor_velocity_radps"])
    n = m.A.shape[0]
    big = np.zeros((n + 1, n + 1))
    big[:n, :n], big[:n, n:] = m.A * dt_s, m.B * dt_s
    e = scipy.linalg.expm(big)
    Ad, Bd = e[:n, :n], e[:n, n:]
    A, B, C, D = (np.asarray(x, dtype=float) for x in (A, B, C, D))
    Bk, Dk = B[:, 1:], D[:, 1:]
    nk = A.shape[0]
    loop = np.vstack([np.hstack([Ad, Bd, np.zeros((n, nk))]),
                      np.hstack([Dk @ m.C, np.zeros((1, 1)), C]),
                      np.hstack([Bk @ m.C, np.zeros((nk, 1)), A])])
    return np.linalg.eigvals(loop)


def sampled_loop_rho(p, A, B, C, D, dt_s: float = DT_S) -> float:
    """Spectral radius of :func:`sampled_loop_poles` (< 1: stable)."""
    return float(np.max(np.abs(sampled_loop_poles(p, A, B, C, D, dt_s))))
