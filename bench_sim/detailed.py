"""Detailed six-coordinate EPS model (paper section 2.3.2, eqs. 9-20), each effect switchable.

Coordinates ``q = (phi_swh, x_rac, phi_rac, x_bnu, phi_bnu, phi_rot)``: steering wheel, rack
translation and rotation, ball-nut translation and rotation, rotor. The torsion bar, driver
arm, tyre, belt, PT1 motor, dampers and per-mass friction act as in the four-mass model
(:mod:`bench_sim.linear`, same signs). The ball screw is a force element (eqs. 9-11), with
``c = cos(gamma)``, ``s = sin(gamma)``, gamma the helix angle, ``tan(gamma) = 1 / (i_bsd r_m)``:

    g_n  = c (x_rac - x_bnu) + r_m s (phi_rac - phi_bnu)
    F_bsd = c_det g_n + b_det g_n',   c_det = c_bsd / c^2,  b_det = b_bsd / c^2

so that with the nut held axially and the rack held in rotation it is exactly the four-mass
spring ``c_bsd (x_rac - phi_bnu / i_bsd)`` (energy equivalence). ``F_bsd`` pushes the rack
with ``-F_bsd (c, r_m s)`` and the nut with ``+F_bsd (c, r_m s)`` in (x, phi).

Two typos of the print are corrected (PAPER.md notes):

- eq. (12): the tangential direction must be orthogonal to the normal one ``(c, s)`` in the
  plane ``(x, r_m phi)``, so ``g_t' = s (x_rac' - x_bnu') - r_m c (phi_rac' - phi_bnu')`` (one
  minus sign; the orientation is chosen so the rack rows of eq. 20 keep their printed signs);
- eq. (20): the contact friction ``F_f = -mu tanh(2 g_t' / v96_bsd) |F_bsd|`` (eq. 13) acts
  between rack and nut, so by action = reaction the rack gets ``F_f (s, -r_m c)`` and the nut
  ``-F_f (s, -r_m c)``; its power ``F_f g_t'`` is then never positive.

A third sign of the print is read as physics demands, not as printed: eq. (20) puts
``-F_displ`` on the nut's axial row, but eq. (15)'s ``P(x_pre - x) - P(x_pre + x)`` is already
negative for ``x > 0`` (the restoring force), so ``-F_displ`` would push the nut away from
centre. The nut gets ``+F_displ`` of eq. (15) (:func:`bearing_force_n`, restoring).

Effects (each on its own switch; off gives the four-mass behaviour):

- ``backlash``: elastic two-flank backlash (eq. 16 in its usual two-flank form): no force in
  ``|g_n| < u_bsd / 2``, the spring and damper act on ``g_n -+ u_bsd / 2`` outside, never
  pulling (the contact force does not change sign while in contact).
- ``rack_torsion``: rack rotation free, restored by the characteristic curve (soft up to the
  knee, stiff beyond); off: the rack is held in rotation (phi_rac = 0).
- ``bearing``: ball-nut translation free on its preloaded bearing, eq. (15) with the fifth-order
  polynomial P (linear extrapolation beyond 8 x_pre, the fit range); off: the nut is held.
- ``belt``: belt stiffness from the look-up table (tangent stiffness against twist, linear
  interpolation, torque by exact integration); off: constant ``c_bel``.
- ``friction``: tanh friction at each mass (eq. 7) and the ball-contact friction (13).

Integrated with RK4 at ``dt_s``, default 50 us: the stiffest mode is the nut on its preloaded
bearing (about 1.5e8-2.1e8 N/m on 0.6 kg, 2.5-3 kHz), ``h w`` = 0.8-0.93 there, a factor three
inside RK4's stability limit 2.83; against a 2 us reference the steering torque differs by
about 2e-5 Nm (tests/test_detailed.py). A step that RK4 cannot keep stable at the elements'
stiffest point (:func:`rk4_growth_factor`; above about 0.16 ms with the default set) is
refused with a ModelError instead of running into NaN.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from bench_sim.integrators import (  # numba, cache directory set up there
    _flush_tiny,
    njit,
    plant_step_s,
    rk4_amplification,
    substeps,
)
from bench_sim.params import EpsParams
from eps_rt.errors import ModelError

DEFAULT_DT_S = 5.0e-5
STATE_NAMES = ("steering_angle_rad", "rack_position_m", "rack_angle_rad", "ball_nut_position_m",
               "ball_nut_angle_rad", "rotor_angle_rad", "steering_velocity_radps",
               "rack_velocity_mps", "rack_angular_velocity_radps", "ball_nut_velocity_mps",
               "ball_nut_velocity_radps", "rotor_velocity_radps", "motor_torque_nm")

# index of each scalar in the packed parameter vector
_PV = ("j_swh", "m_rac", "j_rac", "m_bnu", "j_bnu", "j_rot", "i_pin", "i_bel", "cg", "sg",
       "r_m", "c_tse", "b_tse", "b_swh", "b_rac", "b_bnu", "b_rot", "c_det", "b_det", "c_bel",
       "b_bel", "c_arm", "b_arm", "c_tyre", "b_tyre", "tau", "f_swh", "f_rac", "f_bnu", "f_rot",
       "k_swh", "k_rac", "k_bnu", "k_rot", "mu_bsd", "k_bsd", "half_gap", "t_soft", "t_stiff",
       "t_knee", "b_rrot", "x_pre", "b_brg")
(J_SWH, M_RAC, J_RAC, M_BNU, J_BNU, J_ROT, I_PIN, I_BEL, CG, SG, R_M, C_TSE, B_TSE, B_SWH,
 B_RAC, B_BNU, B_ROT, C_DET, B_DET, C_BEL, B_BEL, C_ARM, B_ARM, C_TYRE, B_TYRE, TAU, F_SWH,
 F_RAC, F_BNU, F_ROT, K_SWH, K_RAC, K_BNU, K_ROT, MU_BSD, K_BSD, HALF_GAP, T_SOFT, T_STIFF,
 T_KNEE, B_RROT, X_PRE, B_BRG) = range(len(_PV))
# effect flags
(FL_FRICTION, FL_BACKLASH, FL_TORSION, FL_BEARING, FL_BELT, FL_DRIVER, FL_TYRE) = range(7)
_FIT_RANGE = 8.0  # bearing polynomial fitted on 0..8 x_pre


@njit(cache=True)
def _poly(a, u):
    """P(u) = sum a_k u^k (k = 1..5) and dP/du, linear beyond the fit range."""
    v = min(u, _FIT_RANGE)
    val = 0.0
    der = 0.0
    for k in range(4, -1, -1):
        val = val * v + a[k]
        der = der * v + (k + 1) * a[k]
    val *= v
    if u > _FIT_RANGE:
        val += der * (u - _FIT_RANGE)
    return val, der


@njit(cache=True)
def bearing_force_n(x, x_pre, a):
    """Ball-nut bearing force [N] on the nut at axial displacement x [m] (paper eq. 15)."""
    if abs(x) <= x_pre:
        return _poly(a, (x_pre - x) / x_pre)[0] - _poly(a, (x_pre + x) / x_pre)[0]
    return -_poly(a, (x_pre + abs(x)) / x_pre)[0] * (1.0 if x > 0 else -1.0)


@njit(cache=True)
def belt_torque_nm(twist, tw, ks):
    """Belt torque [Nm] at twist [rad] from the tangent-stiffness table (tw, ks)."""
    a = abs(twist)
    torque = 0.0
    n = tw.shape[0]
    for i in range(n - 1):
        if a <= tw[i]:
            break
        seg = min(a, tw[i + 1]) - tw[i]
        slope = (ks[i + 1] - ks[i]) / (tw[i + 1] - tw[i])
        torque += ks[i] * seg + 0.5 * slope * seg * seg
    if a > tw[n - 1]:
        torque += ks[n - 1] * (a - tw[n - 1])
    return torque if twist >= 0 else -torque


@njit(cache=True)
def _rhs(x, pv, fl, poly, tw, ks, u0, u1, u2, out):
    # x: 6 positions, 6 velocities, motor torque
    ps, xr, pr, xb, pb, pm = x[0], x[1], x[2], x[3], x[4], x[5]
    ws, vr, wr, vb, wb, wm = x[6], x[7], x[8], x[9], x[10], x[11]
    tmot = x[12]
    cg, sg, rm = pv[CG], pv[SG], pv[R_M]
    # torsion bar
    t_tb = pv[C_TSE] * (ps - pv[I_PIN] * xr) + pv[B_TSE] * (ws - pv[I_PIN] * vr)
    h_s = -t_tb - pv[B_SWH] * ws
    h_xr = pv[I_PIN] * t_tb - pv[B_RAC] * vr - u2
    h_pr = 0.0
    h_xb = 0.0
    h_pb = -pv[B_BNU] * wb
    h_pm = tmot - pv[B_ROT] * wm
    if fl[FL_DRIVER]:
        h_s += pv[C_ARM] * (u1 - ps) - pv[B_ARM] * ws
    if fl[FL_TYRE]:
        h_xr -= pv[C_TYRE] * xr + pv[B_TYRE] * vr
    # ball screw normal force (eqs. 9-11, 16)
    gn = cg * (xr - xb) + rm * sg * (pr - pb)
    gnd = cg * (vr - vb) + rm * sg * (wr - wb)
    if fl[FL_BACKLASH]:
        hg = pv[HALF_GAP]
        if gn > hg:
            fb = max(0.0, pv[C_DET] * (gn - hg) + pv[B_DET] * gnd)
        elif gn < -hg:
            fb = min(0.0, pv[C_DET] * (gn + hg) + pv[B_DET] * gnd)
        else:
            fb = 0.0
    else:
        fb = pv[C_DET] * gn + pv[B_DET] * gnd
    h_xr -= fb * cg
    h_pr -= fb * rm * sg
    h_xb += fb * cg
    h_pb += fb * rm * sg
    # belt between phi_bnu and phi_rot / i_bel
    twist = pb - pm / pv[I_BEL]
    if fl[FL_BELT]:
        t_bel = belt_torque_nm(twist, tw, ks)
    else:
        t_bel = pv[C_BEL] * twist
    t_bel += pv[B_BEL] * (wb - wm / pv[I_BEL])
    h_pb -= t_bel
    h_pm += t_bel / pv[I_BEL]
    # rack rotation and nut bearing
    if fl[FL_TORSION]:
        a = abs(pr)
        if a <= pv[T_KNEE]:
            tt = pv[T_SOFT] * a
        else:
            tt = pv[T_SOFT] * pv[T_KNEE] + pv[T_STIFF] * (a - pv[T_KNEE])
        h_pr += -tt * (1.0 if pr >= 0 else -1.0) - pv[B_RROT] * wr
    if fl[FL_BEARING]:
        h_xb += bearing_force_n(xb, pv[X_PRE], poly) - pv[B_BRG] * vb
    # friction (eq. 7 at each mass, eq. 13 in the ball contact)
    if fl[FL_FRICTION]:
        h_s -= pv[F_SWH] * math.tanh(pv[K_SWH] * ws)
        h_xr -= pv[F_RAC] * math.tanh(pv[K_RAC] * vr)
        h_pb -= pv[F_BNU] * math.tanh(pv[K_BNU] * wb)
        h_pm -= pv[F_ROT] * math.tanh(pv[K_ROT] * wm)
        gtd = sg * (vr - vb) - rm * cg * (wr - wb)
        ff = -pv[MU_BSD] * math.tanh(pv[K_BSD] * gtd) * abs(fb)
        h_xr += ff * sg
        h_pr -= ff * rm * cg
        h_xb -= ff * sg
        h_pb += ff * rm * cg
    for i in range(6):
        out[i] = x[6 + i]
    out[6] = h_s / pv[J_SWH]
    out[7] = h_xr / pv[M_RAC]
    out[8] = h_pr / pv[J_RAC] if fl[FL_TORSION] else 0.0
    out[9] = h_xb / pv[M_BNU] if fl[FL_BEARING] else 0.0
    out[10] = h_pb / pv[J_BNU]
    out[11] = h_pm / pv[J_ROT]
    out[12] = (u0 - tmot) / pv[TAU]
    return fb


@njit(cache=True, nogil=True)
def _rk4_detailed(x, pv, fl, poly, tw, ks, u0, u1, u2, h, n_steps):
    n = x.shape[0]
    k1 = np.empty(n)
    k2 = np.empty(n)
    k3 = np.empty(n)
    k4 = np.empty(n)
    tmp = np.empty(n)
    for _ in range(n_steps):
        _rhs(x, pv, fl, poly, tw, ks, u0, u1, u2, k1)
        for i in range(n):
            tmp[i] = x[i] + 0.5 * h * k1[i]
        _rhs(tmp, pv, fl, poly, tw, ks, u0, u1, u2, k2)
        for i in range(n):
            tmp[i] = x[i] + 0.5 * h * k2[i]
        _rhs(tmp, pv, fl, poly, tw, ks, u0, u1, u2, k3)
        for i in range(n):
            tmp[i] = x[i] + h * k3[i]
        _rhs(tmp, pv, fl, poly, tw, ks, u0, u1, u2, k4)
        for i in range(n):
            x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])
        _flush_tiny(x)


def _bearing_max_stiffness_n_per_m(p: EpsParams) -> float:
    """Largest tangent stiffness -dF/dx [N/m] of the bearing law over 0..8 x_pre and beyond."""
    a = np.array(p.bearing_poly_n)
    x_pre = p.bearing_pretension_m
    xs = np.linspace(0.0, (_FIT_RANGE + 1.0) * x_pre, 1801)
    force = np.array([bearing_force_n(x, x_pre, a) for x in xs])
    return float(max(0.0, -(np.diff(force) / np.diff(xs)).min()))


def rk4_growth_factor(p: EpsParams, fl: np.ndarray, h: float) -> float:
    """Largest RK4 amplification ``|R(h lambda)|`` of the detailed model at its stiffest.

    The Jacobian at rest (numerical, from the right-hand side), with every nonlinear element
    at its largest tangent stiffness: the ball screw in contact (backlash closed), the rack
    torsion on its stiff branch, the belt at the table's largest stiffness, the nut bearing
    at its stiffest point, the tanh frictions at zero speed (their steepest). Above 1, RK4 at
    ``h`` seconds diverges once the state gets there.
    """
    stiff = dataclasses.replace(
        p, torsion_soft_nm_per_rad=max(p.torsion_soft_nm_per_rad, p.torsion_stiff_nm_per_rad),
        c_bel_nm_per_rad=max(p.c_bel_nm_per_rad, *p.belt_stiffness_nm_per_rad))
    pv = _pack(stiff)
    flags = fl.copy()
    flags[FL_BACKLASH] = False
    flags[FL_BELT] = False
    poly = np.array(p.bearing_poly_n)
    tw, ks = np.array(p.belt_twist_rad), np.array(p.belt_stiffness_nm_per_rad)
    n = len(STATE_NAMES)
    scale = np.array([1e-6, 1e-9, 1e-6, 1e-10, 1e-6, 1e-6] * 2 + [1e-6])
    J = np.empty((n, n))
    up, down = np.empty(n), np.empty(n)
    for j in range(n):
        x = np.zeros(n)
        x[j] = scale[j]
        _rhs(x, pv, flags, poly, tw, ks, 0.0, 0.0, 0.0, up)
        _rhs(-x, pv, flags, poly, tw, ks, 0.0, 0.0, 0.0, down)
        J[:, j] = (up - down) / (2.0 * scale[j])
    if fl[FL_BEARING]:
        k0 = 2.0 * sum((k + 1) * c for k, c in enumerate(p.bearing_poly_n)) / \
            p.bearing_pretension_m
        J[9, 3] -= (_bearing_max_stiffness_n_per_m(p) - k0) / p.m_bnu_kg
    return float(rk4_amplification(h * np.linalg.eigvals(J)).max())


def _pack(p: EpsParams) -> np.ndarray:
    g = p.helix_angle_rad
    cg, sg = math.cos(g), math.sin(g)
    values = dict(
        j_swh=p.j_swh_kgm2, m_rac=p.m_rac_kg, j_rac=p.j_rac_kgm2, m_bnu=p.m_bnu_kg,
        j_bnu=p.j_bnu_kgm2, j_rot=p.j_rot_kgm2, i_pin=p.i_pin_rad_per_m, i_bel=p.i_bel, cg=cg,
        sg=sg, r_m=p.r_m_m, c_tse=p.c_tse_nm_per_rad, b_tse=p.b_tse_nms_per_rad,
        b_swh=p.b_swh_nms_per_rad, b_rac=p.b_rac_ns_per_m, b_bnu=p.b_bnu_nms_per_rad,
        b_rot=p.b_rot_nms_per_rad, c_det=p.c_bsd_n_per_m / cg**2, b_det=p.b_bsd_ns_per_m / cg**2,
        c_bel=p.c_bel_nm_per_rad, b_bel=p.b_bel_nms_per_rad, c_arm=p.c_arm_nm_per_rad,
        b_arm=p.b_arm_nms_per_rad, c_tyre=p.c_tyre_n_per_m, b_tyre=p.b_tyre_ns_per_m,
        tau=p.tau_motor_s, f_swh=p.fric_swh_nm, f_rac=p.fric_rac_n, f_bnu=p.fric_bnu_nm,
        f_rot=p.fric_rot_nm, k_swh=2.0 / p.v96_swh_radps, k_rac=2.0 / p.v96_rac_mps,
        k_bnu=2.0 / p.v96_bnu_radps, k_rot=2.0 / p.v96_rot_radps, mu_bsd=p.mu_bsd,
        k_bsd=2.0 / p.v96_bsd_mps, half_gap=0.5 * p.backlash_bsd_m,
        t_soft=p.torsion_soft_nm_per_rad, t_stiff=p.torsion_stiff_nm_per_rad,
        t_knee=p.torsion_knee_rad, b_rrot=p.b_rac_rot_nms_per_rad, x_pre=p.bearing_pretension_m,
        b_brg=p.b_bearing_ns_per_m)
    return np.array([values[name] for name in _PV])


class DetailedPlant:
    """Detailed EPS plant (paper 2.3.2) on the :class:`bench_sim.nonlinear.Plant` protocol.

    Parameters
    ----------
    p : EpsParams
    friction, backlash, rack_torsion, bearing, belt : bool
        Switch each nonlinear effect on its own (module docstring); all off is the linear
        four-mass model with the ball screw as a six-coordinate force element.
    dt_s : float, optional
        RK4 step [s], default 5e-5.
    driver, tyre : bool
        Driver arm and tyre load models.
    """

    def __init__(self, p: EpsParams, *, friction: bool = True, backlash: bool = True,
                 rack_torsion: bool = True, bearing: bool = True, belt: bool = True,
                 dt_s: float | None = None, driver: bool = True, tyre: bool = True) -> None:
        dt = plant_step_s(dt_s, DEFAULT_DT_S)
        self.params = p
        self.dt_s = dt
        self.effects = {"friction": friction, "backlash": backlash,
                        "rack_torsion": rack_torsion, "bearing": bearing, "belt": belt}
        self._pv = _pack(p)
        self._fl = np.array([friction, backlash, rack_torsion, bearing, belt, driver, tyre],
                            dtype=np.bool_)
        growth = rk4_growth_factor(p, self._fl, dt)
        if growth > 1.0 + 1e-9:
            raise ModelError(
                f"parameter set '{p.name}': detailed model: RK4 at dt_s={dt:g} is unstable at "
                f"the stiffest point of its elements (growth {growth:.3f} per step > 1): a "
                f"mode too fast for the step the command-line tools use (default "
                f"{DEFAULT_DT_S:g} s: a stiffness, or tau_motor_s); in Python, a smaller "
                f"dt_s")
        self._poly = np.array(p.bearing_poly_n)
        self._tw = np.array(p.belt_twist_rad)
        self._ks = np.array(p.belt_stiffness_nm_per_rad)
        self.state_names = list(STATE_NAMES)
        self.x = np.zeros(len(STATE_NAMES))
        self.t_s = 0.0
        self._u = (0.0, 0.0, 0.0)
        self._scratch = np.empty(len(STATE_NAMES))
        self._last_period = -1.0
        self._n_steps = 1
        self.reset()

    def reset(self) -> None:
        """To rest at zero, with the preloaded bearing and backlash centred; time to 0."""
        self.x[:] = 0.0
        self.t_s = 0.0
        self._u = (0.0, 0.0, 0.0)

    def advance(self, period_s: float, motor_torque_req_nm: float, driver_angle_rad: float,
                rack_force_n: float) -> None:
        """Integrate ``period_s`` seconds, inputs held, in ``ceil(period_s / dt_s)`` RK4 steps."""
        if period_s <= 0.0:
            return
        if period_s != self._last_period:
            self._last_period = period_s
            self._n_steps = substeps(period_s, self.dt_s)
        n = self._n_steps
        u = (float(motor_torque_req_nm), float(driver_angle_rad), float(rack_force_n))
        self._u = u
        _rk4_detailed(self.x, self._pv, self._fl, self._poly, self._tw, self._ks, u[0], u[1],
                      u[2], period_s / n, n)
        self.t_s += period_s

    @property
    def torque_nm(self) -> float:
        """Torsion-bar torque [Nm], ``c_tse (phi_swh - i_pin x_rac)``."""
        p = self.params
        return float(p.c_tse_nm_per_rad * (self.x[0] - p.i_pin_rad_per_m * self.x[1]))

    @property
    def rotor_velocity_radps(self) -> float:
        """Motor rotor velocity [rad/s]."""
        return float(self.x[11])

    @property
    def steering_angle_rad(self) -> float:
        """Steering-wheel angle [rad]."""
        return float(self.x[0])

    @property
    def rack_position_m(self) -> float:
        """Rack position [m]."""
        return float(self.x[1])

    @property
    def rack_load_force_n(self) -> float:
        """Total load on the rack [N]: tyre stiffness and damping plus ``rack_force_n``."""
        p = self.params
        tyre = p.c_tyre_n_per_m * self.x[1] + p.b_tyre_ns_per_m * self.x[7] if self._fl[6] else 0.0
        return float(tyre + self._u[2])

    @property
    def motor_torque_nm(self) -> float:
        """Actual motor torque [Nm] after the PT1."""
        return float(self.x[12])

    def ball_screw_force_n(self) -> float:
        """Normal force of the ball-screw element [N] (eq. 9 with backlash when on)."""
        return float(_rhs(self.x, self._pv, self._fl, self._poly, self._tw, self._ks,
                          *self._u, self._scratch))

    def true_state(self) -> dict[str, float]:
        """Every state, the held inputs and the ball-screw force, for /sim/state logging."""
        state = {name: float(v) for name, v in zip(self.state_names, self.x, strict=True)}
        state["t_s"] = self.t_s
        state["torque_nm"] = self.torque_nm
        state["motor_torque_req_nm"], state["driver_angle_rad"], state["rack_force_n"] = self._u
        state["rack_load_force_n"] = self.rack_load_force_n
        state["ball_screw_force_n"] = self.ball_screw_force_n()
        return state
