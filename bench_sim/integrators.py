"""Fixed-step integrators for the EPS plants: explicit RK4 and L-stable SDIRK2 (numba).

The nonlinear four-mass (and three-mass) plant has the form

    x' = f(x) = A x + c + G d(x),    d_j(x) = -F_j tanh(k_j x[v_j]),   k_j = 2 / v96_j

a linear part (masses, springs, dampers, driver arm, tyre, PT1 motor; ``c = B u`` holds the
inputs, constant over one call) plus tanh Coulomb friction at some velocity states (paper
eq. 7), entering through the disturbance columns G of the linear model's B.

Steps and their limits (documented here, tested in tests/test_integrators.py):

- ``rk4``: classical Runge-Kutta, 4 evaluations per step. Its stability interval on the
  negative real axis is about ``h |lambda| < 2.78``. The friction law acts near zero speed
  like a damper ``2 F / v96``; at the rack (200 N, v96 = 1 mm/s, 61 kg) that is
  ``|lambda| = 6.6e3 1/s``, so ``h = 0.1 ms`` gives ``h |lambda| = 0.66``: stable and accurate.
  :func:`rk4_growth_factor` computes the largest RK4 amplification ``|R(h lambda)|`` over the
  Jacobian's eigenvalues so a plant can refuse an unstable step instead of blowing up (a bound
  on ``h |lambda|`` alone is not enough: RK4's stability region is not a half-disc, its
  boundary comes in to ``|h lambda| = 2.62`` at about 123 degrees, inside 2.785).
- ``sdirk2``: two-stage, stiffly accurate, L-stable SDIRK of order 2 (gamma = 1 - 1/sqrt 2),
  simplified Newton iterations with the analytic Jacobian ``A + G diag(d'(x)) S`` at the
  step start (one LU per step, shared by both stages). It stays stable for
  any v96 (v96 = 0.1 mm/s at 0.1 ms, where RK4 would need 10 us) at the cost of accuracy in
  the stick phase, where it damps the unresolved fast dynamics as the tanh law demands.

All kernels are compiled with ``numba.njit(cache=True)``: the first call in a fresh
environment compiles (a few seconds, cached afterwards in ``__pycache__``). The entry points
run with ``nogil=True``, so a plant stepping in one thread does not hold up a control loop in
another thread of the same process.
"""

from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path

import numpy as np

if "NUMBA_CACHE_DIR" not in os.environ and not os.access(Path(__file__).parent, os.W_OK):
    # installed read-only (a VM's 9p root, a system package): cache compiled kernels in /tmp
    os.environ["NUMBA_CACHE_DIR"] = str(Path(tempfile.gettempdir()) / "eps-rt-numba-cache")

from numba import njit  # (after NUMBA_CACHE_DIR: numba reads it at import)

from eps_rt.errors import ModelError

SDIRK2_GAMMA = 1.0 - 1.0 / math.sqrt(2.0)
RK4_STABILITY_LIMIT = 2.785  # |h lambda| on the negative real axis


def plant_step_s(dt_s: float | None, default_s: float) -> float:
    """A plant's integration step [s]: ``dt_s``, or ``default_s`` when None.

    Raises
    ------
    ModelError
        The step is not a positive finite number.
    """
    dt = default_s if dt_s is None else float(dt_s)
    if not (dt > 0.0 and math.isfinite(dt)):
        raise ModelError(f"plant step dt_s must be positive, got {dt_s}")
    return dt


def substeps(period_s: float, dt_s: float) -> int:
    """Equal steps of at most ``dt_s`` that cover ``period_s``: ``ceil(period_s / dt_s)``, >= 1.

    A relative 1e-9 is taken off before rounding up, so a period that is a whole number of
    steps but for rounding (1 ms in steps of 0.1 ms) is not given one step more.
    """
    return max(1, math.ceil(period_s / dt_s - 1e-9))


@njit(cache=True)
def _rhs(x, A, c, G, vel_idx, amp, kslope, out):
    n = x.shape[0]
    for i in range(n):
        acc = c[i]
        for j in range(n):
            acc += A[i, j] * x[j]
        out[i] = acc
    for k in range(vel_idx.shape[0]):
        d = -amp[k] * math.tanh(kslope[k] * x[vel_idx[k]])
        for i in range(n):
            out[i] += G[i, k] * d


TINY = 1e-200


@njit(cache=True)
def _flush_tiny(x):
    """Set states below 1e-200 (in any SI unit: nothing physical) to 0.

    A state decaying to rest (the PT1 motor torque, a stuck mass) otherwise reaches subnormal
    floats, which the CPU computes with about ten times slower.
    """
    for i in range(x.shape[0]):
        if abs(x[i]) < TINY:
            x[i] = 0.0


@njit(cache=True)
def rk4_lin_tanh(x, A, c, G, vel_idx, amp, kslope, h, n_steps):
    """Advance ``x`` in place by ``n_steps`` RK4 steps of ``h`` seconds.

    Parameters
    ----------
    x : ndarray, shape (n,)
        State, overwritten.
    A : ndarray, shape (n, n)
    c : ndarray, shape (n,)
        Constant input term ``B u``.
    G : ndarray, shape (n, m)
        Columns where the friction forces enter.
    vel_idx : ndarray of int64, shape (m,)
        State index of the velocity each friction force depends on.
    amp, kslope : ndarray, shape (m,)
        Friction amplitude ``F_j`` and slope ``k_j = 2 / v96_j``.
    h : float
        Step [s].
    n_steps : int
    """
    n = x.shape[0]
    k1 = np.empty(n)
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    tmp = np.empty(n)
    for _ in range(n_steps):
        _rhs(x, A, c, G, vel_idx, amp, kslope, k1)
        for i in range(n):
            tmp[i] = x[i] + 0.5 * h * k1[i]
        _rhs(tmp, A, c, G, vel_idx, amp, kslope, k2)
        for i in range(n):
            tmp[i] = x[i] + 0.5 * h * k2[i]
        _rhs(tmp, A, c, G, vel_idx, amp, kslope, k3)
        for i in range(n):
            tmp[i] = x[i] + h * k3[i]
        _rhs(tmp, A, c, G, vel_idx, amp, kslope, k4)
        for i in range(n):
            x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        _flush_tiny(x)


@njit(cache=True)
def _lu_factor(W, piv):
    """In-place LU with partial pivoting of W (shape (n, n)); row swaps recorded in piv."""
    n = W.shape[0]
    for col in range(n):
        p = col
        best = abs(W[col, col])
        for r in range(col + 1, n):
            if abs(W[r, col]) > best:
                best = abs(W[r, col])
                p = r
        piv[col] = p
        if p != col:
            for j in range(n):
                t = W[col, j]
                W[col, j] = W[p, j]
                W[p, j] = t
        inv = 1.0 / W[col, col]
        for r in range(col + 1, n):
            f = W[r, col] * inv
            W[r, col] = f
            if f != 0.0:
                for j in range(col + 1, n):
                    W[r, j] -= f * W[col, j]


@njit(cache=True)
def _lu_solve(W, piv, b):
    """Solve with the factors of :func:`_lu_factor`; b is overwritten by the solution."""
    n = b.shape[0]
    for i in range(n):
        p = piv[i]
        if p != i:
            t = b[i]
            b[i] = b[p]
            b[p] = t
    for i in range(n):
        acc = b[i]
        for j in range(i):
            acc -= W[i, j] * b[j]
        b[i] = acc
    for i in range(n - 1, -1, -1):
        acc = b[i]
        for j in range(i + 1, n):
            acc -= W[i, j] * b[j]
        b[i] = acc / W[i, i]


@njit(cache=True)
def _stage(base, X, A, c, G, vel_idx, amp, kslope, hg, f, W, piv, res):
    """Solve ``X = base + hg f(X)`` by simplified Newton (W = LU of I - hg J) from X."""
    n = X.shape[0]
    for _it in range(8):
        _rhs(X, A, c, G, vel_idx, amp, kslope, f)
        for i in range(n):
            res[i] = base[i] + hg * f[i] - X[i]
        _lu_solve(W, piv, res)
        norm = 0.0
        scale = 0.0
        for i in range(n):
            X[i] += res[i]
            norm += res[i] * res[i]
            scale += X[i] * X[i]
        if norm <= 1e-18 * scale or norm == 0.0:
            break
    # f(X) from the stage equation itself (exact at convergence; saves an evaluation)
    for i in range(n):
        f[i] = (X[i] - base[i]) / hg


@njit(cache=True)
def sdirk2_lin_tanh(x, A, c, G, vel_idx, amp, kslope, h, n_steps):
    """Advance ``x`` in place by ``n_steps`` L-stable SDIRK2 steps (arguments as RK4).

    Stage 1: ``X1 = x + h g f(X1)``; stage 2: ``X2 = x + h (1 - g) f(X1) + h g f(X2)``;
    ``x_new = X2``; ``g = 1 - 1/sqrt(2)``. Both stages share the iteration matrix
    ``I - h g J(x)`` with the analytic Jacobian at the step start, factorised once per step;
    each stage iterates (at most 8) until the relative update is below 1e-9.
    """
    n = x.shape[0]
    g = 1.0 - 1.0 / math.sqrt(2.0)
    hg = g * h
    X = np.empty(n)
    f0 = np.empty(n)
    f1 = np.empty(n)
    f2 = np.empty(n)
    base = np.empty(n)
    W = np.empty((n, n))
    piv = np.empty(n, dtype=np.int64)
    res = np.empty(n)
    for _ in range(n_steps):
        for i in range(n):
            for j in range(n):
                W[i, j] = -hg * A[i, j]
            W[i, i] += 1.0
        for k in range(vel_idx.shape[0]):
            th = math.tanh(kslope[k] * x[vel_idx[k]])
            dd = -amp[k] * kslope[k] * (1.0 - th * th)
            for i in range(n):
                W[i, vel_idx[k]] -= hg * G[i, k] * dd
        _lu_factor(W, piv)
        _rhs(x, A, c, G, vel_idx, amp, kslope, f0)
        for i in range(n):
            base[i] = x[i]
            X[i] = x[i] + hg * f0[i]
        _stage(base, X, A, c, G, vel_idx, amp, kslope, hg, f1, W, piv, res)
        for i in range(n):
            base[i] = x[i] + (1.0 - g) * h * f1[i]
            X[i] = base[i] + hg * f1[i]
        _stage(base, X, A, c, G, vel_idx, amp, kslope, hg, f2, W, piv, res)
        for i in range(n):
            x[i] = X[i]
        _flush_tiny(x)


@njit(cache=True, nogil=True)
def advance_lin_tanh(method, x, A, Bu, u0, u1, u2, G, vel_idx, amp, kslope, h, n_steps):
    """One plant ``advance``: ``c = Bu (u0, u1, u2)`` then ``n_steps`` of RK4 (0) or SDIRK2 (1).

    Doing the input product here keeps the Python overhead of a 1 ms call to about 2 us.
    """
    n = x.shape[0]
    c = np.empty(n)
    for i in range(n):
        c[i] = Bu[i, 0] * u0 + Bu[i, 1] * u1 + Bu[i, 2] * u2
    if method == 0:
        rk4_lin_tanh(x, A, c, G, vel_idx, amp, kslope, h, n_steps)
    else:
        sdirk2_lin_tanh(x, A, c, G, vel_idx, amp, kslope, h, n_steps)


@njit(cache=True, nogil=True)
def batch_lin_tanh(method, X, A, C, G, vel_idx, amp, kslope, h, n_steps):
    """Advance every row of ``X`` (shape (b, n)) with its own ``A[r], C[r], G[r], amp[r]``.

    ``method`` 0 is RK4, 1 is SDIRK2; shapes gain a leading batch axis b.
    """
    for r in range(X.shape[0]):
        x = X[r]
        if method == 0:
            rk4_lin_tanh(x, A[r], C[r], G[r], vel_idx, amp[r], kslope[r], h, n_steps)
        else:
            sdirk2_lin_tanh(x, A[r], C[r], G[r], vel_idx, amp[r], kslope[r], h, n_steps)


def rk4_amplification(z: np.ndarray) -> np.ndarray:
    """RK4's amplification factor ``|R(z)|``, ``R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24``.

    One RK4 step of ``x' = lambda x`` multiplies ``x`` by ``R(h lambda)``; the step is stable
    for that mode when ``|R| <= 1``.
    """
    z = np.asarray(z, dtype=complex)
    return np.abs(1.0 + z * (1.0 + z * (0.5 + z * (1.0 / 6.0 + z / 24.0))))


def rk4_growth_factor(A: np.ndarray, G: np.ndarray, vel_idx: np.ndarray, amp: np.ndarray,
                      kslope: np.ndarray, h: float) -> float:
    """Largest ``|R(h lambda)|`` over the Jacobian's eigenvalues at zero velocity.

    The Jacobian is the one of :func:`rk4_stiffness_ratio` (the tanh friction at its steepest);
    above 1 the RK4 step of ``h`` seconds amplifies that mode every step and the plant must
    refuse it. Arguments as :func:`rk4_lin_tanh`.
    """
    J = A.copy()
    for k in range(len(vel_idx)):
        J[:, vel_idx[k]] += G[:, k] * (-amp[k] * kslope[k])
    return float(rk4_amplification(h * np.linalg.eigvals(J)).max())


def rk4_stiffness_ratio(A: np.ndarray, G: np.ndarray, vel_idx: np.ndarray, amp: np.ndarray,
                        kslope: np.ndarray, h: float) -> float:
    """``h |lambda|_max`` of the Jacobian at zero velocity (the stiffest point of tanh).

    Above :data:`RK4_STABILITY_LIMIT` explicit RK4 diverges whatever the eigenvalue's
    direction; below it, it can still diverge for a complex eigenvalue (the stability region's
    boundary comes in to 2.62), so the stability decision is :func:`rk4_growth_factor`'s.
    """
    J = A.copy()
    for k in range(len(vel_idx)):
        J[:, vel_idx[k]] += G[:, k] * (-amp[k] * kslope[k])
    return float(h * np.abs(np.linalg.eigvals(J)).max())
