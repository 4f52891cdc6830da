"""Linear four-mass and three-mass EPS models (paper eqs. 1-6 and 8) as state space.

Coordinates and sign conventions
--------------------------------
Four-mass: ``q = (phi_swh [rad], x_rac [m], phi_bnu [rad], phi_rot [rad])``, all positive in
the same steering direction, ``M q'' + D q' + K q = h`` with M, D, K of paper eqs. (3)-(5).
The generalised force vector is paper eq. (6) with these conventions:

- ``T_driver`` acts on the steering wheel in +phi_swh. The driver arm (a spring-damper from
  the driver's commanded angle ``driver_angle_rad`` to the wheel) gives
  ``T_driver = c_arm (phi_drv - phi_swh) - b_arm phi_swh'``. The damper acts on the wheel's
  own velocity (the hand's muscle damping against the body), not on ``phi_drv'``: a step of the
  commanded angle then has no torque impulse, and the input needs no derivative.
- ``F_load`` acts against +x_rac (paper: ``h_2 = -F_load``). The rack load model is
  ``F_load = c_tyre x_rac + b_tyre x_rac' + rack_force_n``: tyre self-aligning stiffness and
  damping from the rack to ground, plus the external input ``rack_force_n`` (the 500 N
  disturbance step). So a positive ``rack_force_n`` pushes the rack towards -x_rac.
- ``T_mot`` acts on the rotor in +phi_rot. With the PT1 (paper eq. 8) it is a state,
  ``tau T_mot' = T_req - T_mot``; without it ``T_mot = motor_torque_req_nm``.
- ``d_swh_nm, d_rac_n, d_bnu_nm, d_rot_nm`` are unknown generalised forces at each mass, in the
  positive direction of its coordinate (friction is ``d = -T_f``).
- ``torque_nm``, the measured steering torque, is the torsion-bar torque
  ``c_tse (phi_swh - i_pin x_rac)``: positive when the driver turns the wheel ahead of the
  pinion (the sensor measures twist, so no damping term).

Three-mass (paper 2.3.1): the ball nut is merged into the rack by a rigid screw,
``phi_bnu = i_bsd x_rac``; ``q = (phi_swh, x_rac, phi_rot)``; the rack gains
``J_bnu i_bsd^2`` of mass and the belt acts between ``i_bsd x_rac`` and ``phi_rot / i_bel``.

The modal fit of the parameter set (8 / 54 / 81 Hz) is for the undamped free four-mass
oscillator, driver and tyre off, as the paper's section 3.1 (:func:`natural_frequencies_hz`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from bench_sim.params import EpsParams

FOUR_MASS_COORDS = ("steering_angle_rad", "rack_position_m", "ball_nut_angle_rad",
                    "rotor_angle_rad")
FOUR_MASS_RATES = ("steering_velocity_radps", "rack_velocity_mps", "ball_nut_velocity_radps",
                   "rotor_velocity_radps")
FOUR_MASS_INPUTS = ("motor_torque_req_nm", "driver_angle_rad", "rack_force_n",
                    "d_swh_nm", "d_rac_n", "d_bnu_nm", "d_rot_nm")
THREE_MASS_INPUTS = ("motor_torque_req_nm", "driver_angle_rad", "rack_force_n",
                     "d_swh_nm", "d_rac_n", "d_rot_nm")


@dataclass
class LinearModel:
    """Continuous-time state space ``x' = A x + B u``, ``y = C x + D u``.

    Attributes
    ----------
    A, B, C, D : ndarray
        Shapes (n, n), (n, m), (p, n), (p, m).
    state_names, input_names, output_names : list of str
        Signal names with units; ``input_names`` and ``output_names`` index B/D columns and
        C/D rows.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    state_names: list[str] = field(default_factory=list)
    input_names: list[str] = field(default_factory=list)
    output_names: list[str] = field(default_factory=list)

    def input_index(self, name: str) -> int:
        """Column of input ``name`` in B and D."""
        return self.input_names.index(name)

    def output_index(self, name: str) -> int:
        """Row of output ``name`` in C and D."""
        return self.output_names.index(name)

    def select(self, inputs: list[str], outputs: list[str]) -> LinearModel:
        """Sub-model with the named inputs and outputs (same states)."""
        iu = [self.input_index(n) for n in inputs]
        iy = [self.output_index(n) for n in outputs]
        return LinearModel(self.A, self.B[:, iu], self.C[iy, :], self.D[np.ix_(iy, iu)],
                           list(self.state_names), list(inputs), list(outputs))


def four_mass_matrices(p: EpsParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mass, damping and stiffness matrices of the four-mass model (paper eqs. 3-5).

    Returns
    -------
    M, D, K : ndarray, shape (4, 4)
        For ``q = (phi_swh, x_rac, phi_bnu, phi_rot)``; no driver arm and no tyre.
    """
    ip, ib, ie = p.i_pin_rad_per_m, p.i_bsd_rad_per_m, p.i_bel
    M = np.diag([p.j_swh_kgm2, p.m_rac_kg, p.j_bnu_kgm2, p.j_rot_kgm2])

    def chain(tse: float, bsd: float, bel: float, own: tuple[float, ...]) -> np.ndarray:
        return np.array([
            [tse + own[0], -tse * ip, 0.0, 0.0],
            [-tse * ip, own[1] + tse * ip**2 + bsd, -bsd / ib, 0.0],
            [0.0, -bsd / ib, own[2] + bsd / ib**2 + bel, -bel / ie],
            [0.0, 0.0, -bel / ie, bel / ie**2 + own[3]],
        ])

    D = chain(p.b_tse_nms_per_rad, p.b_bsd_ns_per_m, p.b_bel_nms_per_rad,
              (p.b_swh_nms_per_rad, p.b_rac_ns_per_m, p.b_bnu_nms_per_rad, p.b_rot_nms_per_rad))
    K = chain(p.c_tse_nm_per_rad, p.c_bsd_n_per_m, p.c_bel_nm_per_rad, (0.0, 0.0, 0.0, 0.0))
    return M, D, K


def three_mass_matrices(p: EpsParams) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """M, D, K of the three-mass model, ``q = (phi_swh, x_rac, phi_rot)`` (rigid ball screw).

    Obtained from the four-mass energy with ``phi_bnu = i_bsd x_rac``:
    ``T_r M4 T``, ``T_r D4 T``, ``T_r K4 T`` with the constraint map T (b_bsd, c_bsd drop out).
    """
    M4, D4, K4 = four_mass_matrices(p)
    T = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, p.i_bsd_rad_per_m, 0.0],
                  [0.0, 0.0, 1.0]])
    return T.T @ M4 @ T, T.T @ D4 @ T, T.T @ K4 @ T


def natural_frequencies_hz(M: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Undamped natural frequencies and mode shapes of ``M q'' + K q = 0``.

    Parameters
    ----------
    M, K : ndarray, shape (n, n)
        Symmetric; M positive definite, K positive semi-definite.

    Returns
    -------
    freqs_hz : ndarray, shape (n,)
        Ascending; a rigid-body mode shows as (numerically) 0 Hz.
    mode_shapes : ndarray, shape (n, n)
        Column k is mode k in the model's coordinates, scaled so its largest entry by
        absolute value is +1.
    """
    eigvals, vecs = scipy.linalg.eigh(K, M)
    order = np.argsort(eigvals)
    eigvals, vecs = eigvals[order], vecs[:, order]
    freqs = np.sqrt(np.clip(eigvals, 0.0, None)) / (2.0 * np.pi)
    idx = np.argmax(np.abs(vecs), axis=0)
    shapes = vecs / vecs[idx, np.arange(vecs.shape[1])]
    return freqs, shapes


def _state_space(p: EpsParams, M: np.ndarray, D: np.ndarray, K: np.ndarray,
                 coords: tuple[str, ...], rates: tuple[str, ...], rotor: int,
                 inputs: tuple[str, ...], d_rows: list[int], *, motor_pt1: bool,
                 driver: bool, tyre: bool) -> LinearModel:
    n = M.shape[0]
    D, K = D.copy(), K.copy()
    if driver:
        K[0, 0] += p.c_arm_nm_per_rad
        D[0, 0] += p.b_arm_nms_per_rad
    if tyre:
        K[1, 1] += p.c_tyre_n_per_m
        D[1, 1] += p.b_tyre_ns_per_m
    # generalised-force map h = H u_mech with u_mech = (T_mot, phi_drv, F_ext, d...)
    H = np.zeros((n, 3 + len(d_rows)))
    H[rotor, 0] = 1.0
    H[0, 1] = p.c_arm_nm_per_rad if driver else 0.0
    H[1, 2] = -1.0
    for j, row in enumerate(d_rows):
        H[row, 3 + j] = 1.0
    Minv = np.linalg.inv(M)
    nx = 2 * n + (1 if motor_pt1 else 0)
    A = np.zeros((nx, nx))
    A[:n, n:2 * n] = np.eye(n)
    A[n:2 * n, :n] = -Minv @ K
    A[n:2 * n, n:2 * n] = -Minv @ D
    B = np.zeros((nx, len(inputs)))
    B[n:2 * n, 1:] = Minv @ H[:, 1:]
    states = [*coords, *rates]
    if motor_pt1:
        A[n:2 * n, 2 * n] = Minv @ H[:, 0]
        A[2 * n, 2 * n] = -1.0 / p.tau_motor_s
        B[2 * n, 0] = 1.0 / p.tau_motor_s
        states.append("motor_torque_nm")
    else:
        B[n:2 * n, 0] = Minv @ H[:, 0]
    outputs = ["torque_nm", "rotor_velocity_radps", *coords, *rates, "motor_torque_nm"]
    C = np.zeros((len(outputs), nx))
    Dm = np.zeros((len(outputs), len(inputs)))
    C[0, 0] = p.c_tse_nm_per_rad
    C[0, 1] = -p.c_tse_nm_per_rad * p.i_pin_rad_per_m
    C[1, n + rotor] = 1.0
    C[2:2 + 2 * n, :2 * n] = np.eye(2 * n)
    if motor_pt1:
        C[-1, 2 * n] = 1.0
    else:
        Dm[-1, 0] = 1.0
    return LinearModel(A, B, C, Dm, states, list(inputs), outputs)


def four_mass_model(p: EpsParams, *, motor_pt1: bool = True, driver: bool = True,
                    tyre: bool = True) -> LinearModel:
    """Linear four-mass EPS model in state space (paper eqs. 2-6, 8).

    Parameters
    ----------
    p : EpsParams
    motor_pt1 : bool
        Include the PT1 of the current-controlled motor as a ninth state.
    driver : bool
        Include the driver arm spring-damper (else the wheel is free and ``driver_angle_rad``
        has no effect).
    tyre : bool
        Include the tyre stiffness and damping at the rack (else only ``rack_force_n``).

    Returns
    -------
    LinearModel
        States ``(phi_swh, x_rac, phi_bnu, phi_rot, their rates[, motor_torque_nm])``; inputs
        ``motor_torque_req_nm, driver_angle_rad, rack_force_n, d_swh_nm, d_rac_n, d_bnu_nm,
        d_rot_nm``; outputs ``torque_nm, rotor_velocity_radps``, the four positions, the four
        velocities and ``motor_torque_nm``. Sign conventions: module docstring.
    """
    M, D, K = four_mass_matrices(p)
    return _state_space(p, M, D, K, FOUR_MASS_COORDS, FOUR_MASS_RATES, 3, FOUR_MASS_INPUTS,
                        [0, 1, 2, 3], motor_pt1=motor_pt1, driver=driver, tyre=tyre)


def three_mass_model(p: EpsParams, *, motor_pt1: bool = True, driver: bool = True,
                     tyre: bool = True) -> LinearModel:
    """Reduced three-mass model (ball nut merged into the rack, paper 2.3.1).

    As :func:`four_mass_model` with ``q = (phi_swh, x_rac, phi_rot)`` and inputs without
    ``d_bnu_nm`` (a ball-nut torque ``T`` acts on the merged rack as ``i_bsd T``); outputs
    ``torque_nm, rotor_velocity_radps``, three positions, three velocities, ``motor_torque_nm``.
    """
    M, D, K = three_mass_matrices(p)
    return _state_space(p, M, D, K,
                        (FOUR_MASS_COORDS[0], FOUR_MASS_COORDS[1], FOUR_MASS_COORDS[3]),
                        (FOUR_MASS_RATES[0], FOUR_MASS_RATES[1], FOUR_MASS_RATES[3]), 2,
                        THREE_MASS_INPUTS, [0, 1, 2], motor_pt1=motor_pt1, driver=driver,
                        tyre=tyre)


def zoh_discretise(A: np.ndarray, B: np.ndarray, period_s: float
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation (Van Loan): ``[Ad Bd; 0 I] = expm([A B; 0 0] T)``.

    Parameters
    ----------
    A : ndarray, shape (n, n)
    B : ndarray, shape (n, m)
    period_s : float
        Hold period T [s].

    Returns
    -------
    Ad : ndarray, shape (n, n)
    Bd : ndarray, shape (n, m)
        ``x[k+1] = Ad x[k] + Bd u[k]`` for inputs held over each period.
    """
    n, m = B.shape
    block = np.zeros((n + m, n + m))
    block[:n, :n] = A * period_s
    block[:n, n:] = B * period_s
    phi = scipy.linalg.expm(block)
    return phi[:n, :n].copy(), phi[:n, n:].copy()


def frequency_response(model: LinearModel, input_name: str, output_name: str,
                       freqs_hz: np.ndarray) -> np.ndarray:
    """Complex frequency response from one input to one output.

    Parameters
    ----------
    freqs_hz : ndarray, shape (k,)

    Returns
    -------
    ndarray of complex, shape (k,)
        ``C (j w I - A)^-1 B + D`` for that channel, in output unit per input unit.
    """
    iu, iy = model.input_index(input_name), model.output_index(output_name)
    b, c, d = model.B[:, iu], model.C[iy, :], model.D[iy, iu]
    eye = np.eye(model.A.shape[0])
    return np.array([c @ np.linalg.solve(2j * np.pi * f * eye - model.A, b) + d
                     for f in np.asarray(freqs_hz, dtype=float)])
