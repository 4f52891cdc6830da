"""bench_sim.analysis mode tables and damped poles (what ``eps-sim modes`` prints), against
answers from kinematics and the PT1: written for hand mutations that test_linear let through
(the rotor's rack-equivalent taken as phi_rot i_bel / i_bsd, a kinetic share without the
masses, damping ratios with the wrong sign)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench_sim.analysis import damped_poles, mode_tables
from bench_sim.params import load_params


@pytest.fixture(scope="module")
def p():
    return load_params()


def test_the_rigid_body_mode_moves_every_mass_as_one_rack_displacement(p) -> None:
    """At 0 Hz the chain turns as one: phi_swh = i_pin x, phi_bnu = i_bsd x, phi_rot =
    i_bsd i_bel x, so each rack-equivalent displacement is 1, and the kinetic energy shares
    are the masses reflected to the rack, J i^2 over their sum."""
    reflected = {"four-mass": [p.j_swh_kgm2 * p.i_pin_rad_per_m**2, p.m_rac_kg,
                               p.j_bnu_kgm2 * p.i_bsd_rad_per_m**2,
                               p.j_rot_kgm2 * (p.i_bsd_rad_per_m * p.i_bel)**2],
                 "three-mass": [p.j_swh_kgm2 * p.i_pin_rad_per_m**2,
                                p.m_rac_kg + p.j_bnu_kgm2 * p.i_bsd_rad_per_m**2,
                                p.j_rot_kgm2 * (p.i_bsd_rad_per_m * p.i_bel)**2]}
    for table in mode_tables(p):
        assert table.freqs_hz[0] < 1e-3
        assert table.rack_equivalent[:, 0] == pytest.approx(np.ones(len(table.coords)),
                                                            rel=1e-6)
        masses = np.array(reflected[table.model])
        assert table.kinetic_share[:, 0] == pytest.approx(masses / masses.sum(), rel=1e-6)


def test_the_damped_poles_are_stable_and_include_the_motor_pt1(p) -> None:
    """A passive chain: every damping ratio in (0, 1]; the PT1 motor is the real pole
    1 / tau (zeta = 1) at 1 / (2 pi tau) Hz."""
    for name, poles in damped_poles(p).items():
        assert all(0.0 < zeta <= 1.0 + 1e-9 for _, zeta in poles), name
        pt1 = 1.0 / (2.0 * math.pi * p.tau_motor_s)
        assert any(f == pytest.approx(pt1, rel=1e-6) and zeta == pytest.approx(1.0, rel=1e-9)
                   for f, zeta in poles), name
