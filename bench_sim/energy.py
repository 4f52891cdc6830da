"""Energy of the plant states: kinetic plus every spring's potential, for physics checks.

Every force element of the models is conservative (springs, the bearing, the belt, the rack
torsion curve) or dissipative (dampers, friction, the backlash contact that never pulls), so
without input the total energy here must never rise; the tests hold the models to that.
"""

from __future__ import annotations

import numpy as np

from bench_sim.detailed import (
    _FIT_RANGE,
    C_DET,
    CG,
    FL_BACKLASH,
    FL_BEARING,
    FL_BELT,
    FL_DRIVER,
    FL_TORSION,
    FL_TYRE,
    HALF_GAP,
    R_M,
    SG,
    DetailedPlant,
    _poly,
)
from bench_sim.linear import four_mass_matrices
from bench_sim.params import EpsParams


def mechanical_energy_j(p: EpsParams, x: np.ndarray, *, driver_angle_rad: float = 0.0,
                        driver: bool = True, tyre: bool = True) -> float:
    """Kinetic plus spring energy [J] of a four-mass state (first 8 entries of ``x``).

    Includes the driver-arm spring to ``driver_angle_rad`` and the tyre spring when on.
    """
    M, _, K = four_mass_matrices(p)
    q, v = np.asarray(x[:4]), np.asarray(x[4:8])
    energy = 0.5 * v @ M @ v + 0.5 * q @ K @ q
    if driver:
        energy += 0.5 * p.c_arm_nm_per_rad * (driver_angle_rad - q[0]) ** 2
    if tyre:
        energy += 0.5 * p.c_tyre_n_per_m * q[1] ** 2
    return float(energy)


def _poly_integral(a: tuple[float, ...], u: float) -> float:
    """Q(u) = integral of P from 0 to u (P in units of x_pre), with P's linear extension."""
    def q(v: float) -> float:
        return sum(c * v ** (k + 2) / (k + 2) for k, c in enumerate(a))
    if u <= _FIT_RANGE:
        return q(u)
    arr = np.array(a)
    p8, d8 = _poly(arr, _FIT_RANGE)
    du = u - _FIT_RANGE
    return q(_FIT_RANGE) + p8 * du + 0.5 * d8 * du * du


def bearing_energy_j(x: float, x_pre: float, a: tuple[float, ...]) -> float:
    """Potential [J] of the preloaded bearing, ``-integral of F_displ`` from 0 to x (eq. 15)."""
    u = abs(x) / x_pre
    if u <= 1.0:
        return x_pre * (_poly_integral(a, 1 - u) + _poly_integral(a, 1 + u)
                        - 2 * _poly_integral(a, 1.0))
    return x_pre * (_poly_integral(a, 1 + u) - 2 * _poly_integral(a, 1.0))


def belt_energy_j(twist: float, tw: tuple[float, ...], ks: tuple[float, ...]) -> float:
    """Potential [J] of the belt: integral of the table torque from 0 to |twist|."""
    a = abs(twist)
    energy = torque = 0.0
    for i in range(len(tw) - 1):
        if a <= tw[i]:
            break
        seg = min(a, tw[i + 1]) - tw[i]
        slope = (ks[i + 1] - ks[i]) / (tw[i + 1] - tw[i])
        energy += torque * seg + 0.5 * ks[i] * seg**2 + slope * seg**3 / 6.0
        torque += ks[i] * seg + 0.5 * slope * seg * seg
    if a > tw[-1]:
        seg = a - tw[-1]
        energy += torque * seg + 0.5 * ks[-1] * seg**2
    return energy


def detailed_energy_j(plant: DetailedPlant, x: np.ndarray | None = None,
                      driver_angle_rad: float = 0.0) -> float:
    """Kinetic plus potential energy [J] of a detailed-model state, with the plant's switches.

    For checks (every force element must be conservative or dissipative), not the hot path.
    """
    p, fl = plant.params, plant._fl
    x = plant.x if x is None else np.asarray(x)
    pv = plant._pv
    masses = np.array([p.j_swh_kgm2, p.m_rac_kg, p.j_rac_kgm2, p.m_bnu_kg, p.j_bnu_kgm2,
                       p.j_rot_kgm2])
    energy = 0.5 * float(masses @ x[6:12] ** 2)
    ps, xr, pr, xb, pb, pm = x[:6]
    energy += 0.5 * p.c_tse_nm_per_rad * (ps - p.i_pin_rad_per_m * xr) ** 2
    if fl[FL_DRIVER]:
        energy += 0.5 * p.c_arm_nm_per_rad * (driver_angle_rad - ps) ** 2
    if fl[FL_TYRE]:
        energy += 0.5 * p.c_tyre_n_per_m * xr**2
    gn = pv[CG] * (xr - xb) + pv[R_M] * pv[SG] * (pr - pb)
    if fl[FL_BACKLASH]:
        energy += 0.5 * pv[C_DET] * max(abs(gn) - pv[HALF_GAP], 0.0) ** 2
    else:
        energy += 0.5 * pv[C_DET] * gn**2
    twist = pb - pm / p.i_bel
    if fl[FL_BELT]:
        energy += belt_energy_j(twist, p.belt_twist_rad, p.belt_stiffness_nm_per_rad)
    else:
        energy += 0.5 * p.c_bel_nm_per_rad * twist**2
    if fl[FL_TORSION]:
        a, knee = abs(pr), p.torsion_knee_rad
        c1, c2 = p.torsion_soft_nm_per_rad, p.torsion_stiff_nm_per_rad
        if a <= knee:
            energy += 0.5 * c1 * a * a
        else:
            energy += 0.5 * c1 * knee**2 + c1 * knee * (a - knee) + 0.5 * c2 * (a - knee) ** 2
    if fl[FL_BEARING]:
        energy += bearing_energy_j(xb, p.bearing_pretension_m, p.bearing_poly_n)
    return float(energy)
