"""controllers.montecarlo.sample_params: what varies, by how much, and the default spread."""

from __future__ import annotations

import numpy as np

from bench_sim.params import load_params
from controllers.montecarlo import sample_params

#: The four-mass steering model's own parameters (README's plant: steering wheel, rack,
#: ball-nut, rotor): 4 inertias/masses, 3 stiffnesses, 7 dampings, 4 Coulomb frictions.
STEERING = ("j_swh_kgm2", "m_rac_kg", "j_bnu_kgm2", "j_rot_kgm2",
            "c_tse_nm_per_rad", "c_bsd_n_per_m", "c_bel_nm_per_rad",
            "b_swh_nms_per_rad", "b_tse_nms_per_rad", "b_rac_ns_per_m", "b_bsd_ns_per_m",
            "b_bnu_nms_per_rad", "b_bel_nms_per_rad", "b_rot_nms_per_rad",
            "fric_swh_nm", "fric_rac_n", "fric_bnu_nm", "fric_rot_nm")
ENVIRONMENT = ("c_arm_nm_per_rad", "b_arm_nms_per_rad", "c_tyre_n_per_m", "b_tyre_ns_per_m",
               "i_pin_rad_per_m", "i_bsd_rad_per_m", "i_bel", "v96_rac_mps", "tau_motor_s")


def test_the_default_spread_is_20_percent_on_every_steering_parameter() -> None:
    """Without a spread given (as run_montecarlo and eps-design compare call it), each of the
    18 steering parameters is drawn within +-20 % and, over 200 samples, reaches beyond
    +-18 % both ways; the driver arm, tyre, ratios and motor lag stay nominal."""
    p = load_params()
    samples = sample_params(p, 200, seed=3)
    ratios = np.array([[getattr(q, k) / getattr(p, k) for k in STEERING] for q in samples])
    assert ratios.min() >= 0.8 and ratios.max() <= 1.2
    assert np.all(ratios.min(axis=0) < 0.82) and np.all(ratios.max(axis=0) > 1.18)
    for q in samples:
        assert all(getattr(q, k) == getattr(p, k) for k in ENVIRONMENT)
    # independent draws: no two parameters move together
    corr = np.corrcoef(ratios.T)
    assert np.max(np.abs(corr - np.eye(len(STEERING)))) < 0.3
    assert sample_params(p, 5, seed=3) == samples[:5]          # seeded: a prefix of the same
    assert sample_params(p, 5, seed=4) != samples[:5]
