"""The classical controllers and the LQG/LTR one against their formulas, by hand at a
frequency: controllers.classic.pid and cascade, controllers.lqg.lqg_ltr's integrator."""

from __future__ import annotations

import cmath
import math

import numpy as np
import pytest

from bench_sim.params import load_params
from controllers.build import load_design
from controllers.classic import cascade, pid
from controllers.lqg import lqg_ltr
from controllers.plants import design_plant

F_HZ = (0.3, 3.0, 40.0)


def _row(K, f_hz: float) -> np.ndarray:
    return np.asarray(K(2j * math.pi * f_hz)).reshape(-1)


def test_pid_is_minus_the_pid_of_the_torque_error() -> None:
    """u = -(kp + ki/s + kd s/(1 + tf s)) (r - y), nothing from the rotor velocity (the
    plant's static gain is negative, so a positive error asks for a negative torque)."""
    kp, ki, kd, tf = 0.2, 5.0, 0.002, 0.001
    K = pid({"kp": kp, "ki": ki, "kd": kd, "tf_s": tf})
    for f in F_HZ:
        s = 2j * math.pi * f
        c = kp + ki / s + kd * s / (1 + tf * s)
        r, y, w = _row(K, f)
        assert r == pytest.approx(-c, rel=1e-9) and y == pytest.approx(c, rel=1e-9)
        assert abs(w) < 1e-12
    assert K.nstates == 2                     # the integrator and the derivative filter


def test_pid_without_integral_has_no_integrator() -> None:
    K = pid({"kp": 0.2, "ki": 0.0, "kd": 0.002, "tf_s": 0.001})
    assert K.nstates == 1
    assert _row(K, 1e-4)[0] == pytest.approx(-0.2, abs=1e-5)      # DC: -kp


def test_cascade_is_the_inner_pd_on_the_outer_pis_velocity_error() -> None:
    """w_ref = -(kpT + kiT/s)(r - y); u = (kpV + kdV s/(1 + tf s)) (w_ref - w)."""
    kpt, kit, kpv, kdv, tf = 50.0, 2000.0, 0.01, 1e-4, 0.001
    K = cascade({"kp_torque": kpt, "ki_torque": kit, "kp_velocity": kpv,
                 "kd_velocity": kdv, "tf_s": tf})
    for f in F_HZ:
        s = 2j * math.pi * f
        outer = kpt + kit / s
        inner = kpv + kdv * s / (1 + tf * s)
        r, y, w = _row(K, f)
        assert r == pytest.approx(-inner * outer, rel=1e-9)
        assert y == pytest.approx(inner * outer, rel=1e-9)
        assert w == pytest.approx(-inner, rel=1e-9)


def test_lqg_integrates_the_torque_error_and_stabilises_its_design_plant() -> None:
    """The shipped [lqg]: an exact integrator (a pole at 0) fed by r - y (its input row
    +1, -1, 0), so the gain from r grows as 1/f towards DC; the loop with its own design
    plant (four-mass, Pade delay) has every pole in the left half plane."""
    p = load_params()
    settings = load_design()["lqg"]
    K = lqg_ltr(p, settings)
    A, B = np.asarray(K.A), np.asarray(K.B)
    assert np.min(np.abs(np.linalg.eigvals(A))) < 1e-9
    assert B[-1].tolist() == [1.0, -1.0, 0.0]
    low = [abs(_row(K, f)[0]) for f in (1e-4, 1e-5)]
    assert low[1] / low[0] == pytest.approx(10.0, rel=1e-3)
    r1, y1, _ = _row(K, 1e-5)
    assert cmath.phase(r1 / -y1) == pytest.approx(0.0, abs=1e-3)  # r and -y alike at DC
    g = design_plant(p, settings["model"], settings["delay_s"], settings.get("pade_order", 1))
    Ga, Gb, Gc, Gd = (np.asarray(M) for M in (g.A, g.B, g.C, g.D))
    assert np.allclose(Gd[:, :1], 0.0)
    Bu = Gb[:, :1]
    Cy = Gc[:2]                                           # torque, rotor velocity
    Ak, Bk, Ck = A, B[:, 1:3], np.asarray(K.C)
    assert np.allclose(np.asarray(K.D), 0.0)
    loop = np.block([[Ga, Bu @ Ck], [Bk @ Cy, Ak]])
    assert np.max(np.linalg.eigvals(loop).real) < 0.0


def test_lqg_state_feedback_is_the_textbook_lqr_of_the_plant_with_the_error_integral() -> None:
    """The LQR gain of x' = A x + Bu u with the integral state xi' = -y1 (the torque), cost
    q_torque y1^2 + q_integral xi^2 + r_u u^2: K = R^-1 Ba' X from the algebraic Riccati
    equation (scipy), and the controller's output row is -K."""
    import scipy.linalg

    p = load_params()
    settings = load_design()["lqg"]
    g = design_plant(p, settings["model"], settings["delay_s"], settings.get("pade_order", 1))
    A, Bu, C1 = np.asarray(g.A), np.asarray(g.B)[:, :1], np.asarray(g.C)[:1]
    n = A.shape[0]
    Aa = np.block([[A, np.zeros((n, 1))], [-C1, np.zeros((1, 1))]])
    Ba = np.vstack([Bu, [[0.0]]])
    Q = np.zeros((n + 1, n + 1))
    Q[:n, :n] = settings["q_torque"] * C1.T @ C1
    Q[n, n] = settings["q_integral"]
    R = np.array([[settings["r_u"]]])
    X = scipy.linalg.solve_continuous_are(Aa, Ba, Q, R)
    K = np.linalg.solve(R, Ba.T @ X)
    assert np.asarray(lqg_ltr(p, settings).C) == pytest.approx(-K, rel=1e-6, abs=1e-9)
