"""Order reduction (balanced truncation, slow/unstable part kept) and Tustin discretisation.

Order matters: reduce the continuous controller first, then discretise. ``control.balred``
treats a discrete system as continuous without a word (DESIGN.md facts).

Reduction: the controller's inputs are scaled to their typical magnitudes first (1 Nm of
torque and ``velocity_scale_radps`` of rotor velocity), since balanced truncation ranks states
by their input-output energy and rad/s against Nm would otherwise decide which states survive.
The poles right of ``-slow_radps`` (near-integrators of W_S and any unstable ones) are split
off and kept whole (SLICOT AB09MD with ``alpha = -slow_radps``); only the fast stable part is
truncated. Without both, truncation below about 11 states destabilised most designs.
AB09MD is called directly: ``control.balred`` passes ``alpha`` on only when the system has a
pole with a non-negative real part, and reduces a stable controller (the H-infinity ones:
their near-integrator sits at ``-w_b A``) with AB09AD, which ignores ``alpha``: the slow pole
then moved (order 10: -0.078543 for -0.078540 rad/s) or, weakly coupled, was truncated away.
"""

from __future__ import annotations

import math

import control as ct
import numpy as np
import slycot

from eps_rt.errors import DesignError


def reduce(K: ct.StateSpace, order: int, input_scale: np.ndarray, slow_radps: float
           ) -> ct.StateSpace:
    """Balanced truncation of ``K`` to ``order`` states with the slow part kept.

    Parameters
    ----------
    K : control.StateSpace
        Continuous controller, inputs in physical units.
    order : int
        Total order of the result (kept slow part included); ``>= K.nstates`` returns ``K``.
    input_scale : ndarray, shape (n_inputs,)
        Typical magnitude of each input (e.g. ``[1, 1, 50]`` for Nm, Nm, rad/s).
    slow_radps : float
        Poles with real part ``> -slow_radps`` are kept unreduced [rad/s] (AB09MD's split:
        a pole on the boundary itself goes with the truncated part).

    Raises
    ------
    DesignError
        If ``order`` is below the number of kept slow poles.
    """
    if order >= K.nstates:
        return K
    scale = np.diag(np.asarray(input_scale, dtype=float))
    Ks = ct.ss(K.A, K.B @ scale, K.C, K.D @ scale)
    n_slow = int(np.sum(np.linalg.eigvals(K.A).real > -slow_radps))
    if order < n_slow:
        raise DesignError(f"order {order} is below the {n_slow} slow/unstable poles that are "
                          f"kept whole (slow_radps={slow_radps})")
    n, m, p = K.nstates, K.ninputs, K.noutputs
    try:
        nr, Ar, Br, Cr, _, _ = slycot.ab09md("C", "B", "N", n, m, p, np.asarray(Ks.A),
                                             np.asarray(Ks.B), np.asarray(Ks.C),
                                             alpha=-slow_radps, nr=order, tol=0.0)
    except (ValueError, ArithmeticError, slycot.exceptions.SlycotError) as error:
        raise DesignError(f"balanced truncation to order {order} failed: {error}") from error
    inv = np.linalg.inv(scale)
    Ar, Br, Cr = Ar[:nr, :nr], Br[:nr, :], Cr[:, :nr]
    return ct.ss(Ar, Br @ inv, Cr, np.asarray(Ks.D) @ inv)


def crossover_hz(loop: ct.StateSpace, f_min_hz: float = 0.5, f_max_hz: float = 400.0) -> float:
    """Highest frequency where the SISO loop gain ``|L|`` falls through 1 [Hz]."""
    f = np.logspace(math.log10(f_min_hz), math.log10(f_max_hz), 800)
    mag = np.abs(np.squeeze(loop(2j * math.pi * f)))
    above = np.flatnonzero(mag >= 1.0)
    if above.size == 0:
        return f_min_hz
    return float(f[min(int(above[-1]), f.size - 1)])


def discretise(K: ct.StateSpace, dt_s: float, prewarp_hz: float) -> ct.StateSpace:
    """Tustin discretisation of ``K`` at ``dt_s``, prewarped at ``prewarp_hz``."""
    nyquist = 0.5 / dt_s
    if not 0.0 < prewarp_hz < nyquist:
        raise DesignError(f"prewarp frequency {prewarp_hz} Hz must lie in (0, {nyquist}) Hz")
    return ct.c2d(K, dt_s, method="tustin", prewarp_frequency=2.0 * math.pi * prewarp_hz)


def discrete_closed_loop_poles(Ad: np.ndarray, Bd: np.ndarray, Cd: np.ndarray,
                               Kd: ct.StateSpace) -> np.ndarray:
    """Poles of the sampled loop of :func:`controllers.plants.discrete_loop_plant` with the
    discrete controller (inputs ``r, torque, rotor velocity``; r = 0 for stability).

    Returns
    -------
    ndarray of complex, shape (n_plant + n_controller,)
    """
    Ak, Bk, Ck, Dk = (np.atleast_2d(np.asarray(M, dtype=float)) for M in
                      (Kd.A, Kd.B, Kd.C, Kd.D))
    Bk, Dk = Bk[:, 1:3], Dk[:, 1:3]  # from the two measurements
    nk = Ak.shape[0]
    if nk == 0:
        return np.linalg.eigvals(Ad + Bd @ Dk @ Cd)
    A = np.block([[Ad + Bd @ Dk @ Cd, Bd @ Ck], [Bk @ Cd, Ak]])
    return np.linalg.eigvals(A)
