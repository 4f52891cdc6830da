"""H-infinity synthesis: gamma bisection on SLICOT SB10FD with a closed-loop stability check.

``control.hinfsyn`` (SB10AD) returns the gamma-optimal controller, whose poles are absurdly
fast (about -8e9 seen), and refused gamma below about 201 on these plants (DESIGN.md facts).
So: bisect gamma with ``slycot.sb10fd`` (the central controller at a given gamma), accept a
gamma only if SB10FD succeeds *and* the closed loop is stable, then compute the controller at
``gamma_factor`` times the smallest accepted gamma, which is better conditioned.

Convention as hinfsyn's: the controller closes the loop as ``u = +K y``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import control as ct
import numpy as np
import slycot

from eps_rt.errors import DesignError


@dataclass
class HinfResult:
    """A synthesised controller and how it was found.

    Attributes
    ----------
    K : control.StateSpace
        Controller, ``nmeas`` inputs, ``ncon`` outputs, ``u = +K y``.
    gamma_min : float
        Smallest gamma accepted by the bisection (within ``rel_tol``).
    gamma : float
        The gamma of the returned controller (``gamma_factor * gamma_min``).
    closed_loop_norm : float
        H-infinity norm of the closed loop from w to z, estimated on a frequency grid.
    """

    K: ct.StateSpace
    gamma_min: float
    gamma: float
    closed_loop_norm: float


def lower_lft(P: ct.StateSpace, K: ct.StateSpace, nmeas: int, ncon: int
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Closed loop ``F_l(P, K)`` with ``u = +K y``: matrices (A, B, C, D) from w to z."""
    A, B, C, D = (np.asarray(M, dtype=float) for M in (P.A, P.B, P.C, P.D))
    nw, nz = B.shape[1] - ncon, C.shape[0] - nmeas
    B1, B2 = B[:, :nw], B[:, nw:]
    C1, C2 = C[:nz], C[nz:]
    D11, D12, D21, D22 = D[:nz, :nw], D[:nz, nw:], D[nz:, :nw], D[nz:, nw:]
    Ak, Bk, Ck, Dk = (np.asarray(M, dtype=float).reshape(s) for M, s in
                      ((K.A, (K.nstates, K.nstates)), (K.B, (K.nstates, nmeas)),
                       (K.C, (ncon, K.nstates)), (K.D, (ncon, nmeas))))
    # y = C2 x + D21 w + D22 u, u = Ck xk + Dk y  ->  u = R (Ck xk + Dk C2 x + Dk D21 w)
    R = np.linalg.inv(np.eye(ncon) - Dk @ D22)
    Ux, Uk, Uw = R @ Dk @ C2, R @ Ck, R @ Dk @ D21
    Yx, Yk, Yw = C2 + D22 @ Ux, D22 @ Uk, D21 + D22 @ Uw
    Acl = np.block([[A + B2 @ Ux, B2 @ Uk], [Bk @ Yx, Ak + Bk @ Yk]])
    Bcl = np.vstack([B1 + B2 @ Uw, Bk @ Yw])
    Ccl = np.hstack([C1 + D12 @ Ux, D12 @ Uk])
    Dcl = D11 + D12 @ Uw
    return Acl, Bcl, Ccl, Dcl


#: SB10FD's INFO codes that no gamma changes: the generalized plant breaks a rank condition
#: of the solver (1-4) or an SVD of its matrices failed (5). 6-9 are "gamma too small".
STRUCTURAL_INFO = (1, 2, 3, 4, 5)


def _try(P: ct.StateSpace, nmeas: int, ncon: int, gamma: float,
         reasons: list[tuple[int | None, str]] | None = None) -> ct.StateSpace | None:
    """SB10FD's central controller at ``gamma``, or None if the solver refuses it or the
    closed loop is unstable; each refusal is appended to ``reasons`` as ``(INFO or None,
    one-line text)``."""
    n, m, p = P.nstates, P.ninputs, P.noutputs
    try:
        Ak, Bk, Ck, Dk, _ = slycot.sb10fd(n, m, p, ncon, nmeas, gamma, P.A, P.B, P.C, P.D)
    except (slycot.exceptions.SlycotError, ValueError, ArithmeticError) as error:
        if reasons is not None:
            text = " ".join(str(error).split()) or type(error).__name__
            reasons.append((getattr(error, "info", None), f"SB10FD: {text}"))
        return None
    K = ct.ss(Ak, Bk, Ck, Dk)
    Acl = lower_lft(P, K, nmeas, ncon)[0]
    if not np.all(np.isfinite(Acl)) or np.max(np.linalg.eigvals(Acl).real) >= 0.0:
        if reasons is not None:
            reasons.append((None, "the central controller does not stabilise the closed loop"))
        return None
    return K


def _no_gamma_error(name: str, gamma_max: float, reasons: list[tuple[int | None, str]],
                    weights: str = "w_s/w_t/w_ks") -> DesignError:
    """The one-line error when no gamma up to ``gamma_max`` gave a stabilising controller:
    a solver failure that no gamma changes is named as such, not as infeasible weights."""
    structural = [text for info, text in reasons if info in STRUCTURAL_INFO]
    if reasons and len(structural) == len(reasons):
        return DesignError(f"{name}: H-infinity synthesis failed at every gamma up to "
                           f"{gamma_max:g} ({structural[-1]}): the generalized plant breaks "
                           f"a rank condition of the solver, whatever gamma (every "
                           f"measurement needs its own noise weight, w_n1/w_n2; the "
                           f"control its w_ks)")
    last = f"; last: {reasons[-1][1]}" if reasons else ""
    return DesignError(f"{name}: infeasible weights: no stabilising H-infinity controller for "
                       f"gamma up to {gamma_max:g} (check {weights}{last})")


def hinf_norm_grid(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray,
                   f_hz: np.ndarray) -> float:
    """Largest singular value of ``C (jwI - A)^-1 B + D`` over the grid ``f_hz``."""
    eye = np.eye(A.shape[0])
    return max(float(np.linalg.norm(C @ np.linalg.solve(2j * math.pi * f * eye - A, B) + D, 2))
               for f in f_hz)


def synthesize(P: ct.StateSpace, nmeas: int, ncon: int, *, gamma_factor: float = 1.15,
               gamma_max: float = 1e6, rel_tol: float = 0.01, name: str = "controller",
               weights: str = "w_s/w_t/w_ks") -> HinfResult:
    """Suboptimal H-infinity controller of the generalized plant ``P``.

    Parameters
    ----------
    P : control.StateSpace
        Inputs ``(w, u)`` with ``u`` the last ``ncon``; outputs ``(z, y)`` with ``y`` the last
        ``nmeas``.
    gamma_factor : float
        The returned controller is computed at ``gamma_factor * gamma_min`` (>= 1).
    gamma_max : float
        Give up (infeasible weights) if no gamma up to this is accepted.
    rel_tol : float
        Relative width at which the bisection stops.
    weights : str
        The weights that shape ``P``, named in the infeasible-weights error.

    Raises
    ------
    DesignError
        If no stabilising controller exists up to ``gamma_max`` (the weights ask for the
        impossible, or the plant is not stabilisable/detectable through them), or SB10FD
        fails at every gamma for a reason no gamma changes (a rank condition: named as a
        synthesis failure, with the solver's reason).
    """
    if gamma_factor < 1.0:
        raise DesignError(f"{name}: gamma_factor must be >= 1, got {gamma_factor}")
    if not gamma_max > 0.0:
        raise DesignError(f"{name}: gamma_max must be > 0, got {gamma_max}")
    # decades 1, 10, 100, ... and gamma_max itself as the last candidate (a gamma_max of 50
    # must try 50, not stop after 10 because 100 is above it)
    lo, hi = 0.0, min(1.0, gamma_max)
    reasons: list[tuple[int | None, str]] = []
    while _try(P, nmeas, ncon, hi, reasons) is None:
        if hi >= gamma_max:
            raise _no_gamma_error(name, gamma_max, reasons, weights)
        lo, hi = hi, min(10.0 * hi, gamma_max)
    while hi - lo > rel_tol * hi:
        mid = math.sqrt(lo * hi) if lo > 0.0 else hi / 2.0
        if _try(P, nmeas, ncon, mid) is None:
            lo = mid
        else:
            hi = mid
    gamma = gamma_factor * hi
    K = _try(P, nmeas, ncon, gamma)
    if K is None:
        raise DesignError(f"{name}: SB10FD failed at gamma={gamma:.4g} although it succeeded "
                          f"at {hi:.4g}; try another gamma_factor")
    Acl, Bcl, Ccl, Dcl = lower_lft(P, K, nmeas, ncon)
    norm = hinf_norm_grid(Acl, Bcl, Ccl, Dcl, np.logspace(-2, 3.5, 300))
    return HinfResult(K, hi, gamma, norm)
