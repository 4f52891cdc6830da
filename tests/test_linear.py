"""Tests of the linear four-mass and three-mass models (bench_sim.linear)."""

from __future__ import annotations

import numpy as np
import pytest

from bench_sim.linear import (
    FOUR_MASS_INPUTS,
    four_mass_matrices,
    four_mass_model,
    frequency_response,
    natural_frequencies_hz,
    three_mass_matrices,
    three_mass_model,
)
from bench_sim.params import load_params


@pytest.fixture(scope="module")
def p():
    return load_params()


def test_four_mass_modes_are_8_54_81_hz_and_one_rigid_body_mode(p) -> None:
    M, _, K = four_mass_matrices(p)
    freqs, shapes = natural_frequencies_hz(M, K)
    assert freqs[0] < 1e-3
    assert freqs[1:] == pytest.approx([8.0, 54.0, 81.0], rel=0.05)
    # rigid-body mode: every mass moves with the transmissions (phi = i x)
    rigid = shapes[:, 0] / shapes[1, 0]
    ip, ib, ie = p.i_pin_rad_per_m, p.i_bsd_rad_per_m, p.i_bel
    assert rigid == pytest.approx([ip, 1.0, ib, ib * ie], rel=1e-6)
    # the 8 Hz mode twists the torsion bar most: the wheel against the rest (paper 3.1)
    s = shapes[:, 1]
    kinetic = np.diag(M) * s**2
    assert np.argmax(kinetic) == 0


def test_matrices_are_symmetric_and_k_has_the_rigid_mode_in_its_null_space(p) -> None:
    _, D, K = four_mass_matrices(p)
    assert np.allclose(D, D.T) and np.allclose(K, K.T)
    ip, ib, ie = p.i_pin_rad_per_m, p.i_bsd_rad_per_m, p.i_bel
    rigid = np.array([ip, 1.0, ib, ib * ie])
    assert np.abs(K @ rigid).max() < 1e-9 * np.abs(K).max()
    assert np.abs(D @ rigid - np.array([p.b_swh_nms_per_rad * ip, p.b_rac_ns_per_m,
                                        p.b_bnu_nms_per_rad * ib,
                                        p.b_rot_nms_per_rad * ib * ie])).max() < 1e-6


def test_three_mass_keeps_8_and_54_hz_and_has_no_81_hz_mode(p) -> None:
    M, _, K = three_mass_matrices(p)
    freqs, _ = natural_frequencies_hz(M, K)
    assert freqs.shape == (3,)
    assert freqs[0] < 1e-3
    assert freqs[1:] == pytest.approx([8.0, 54.0], rel=0.10)
    assert np.all(np.abs(freqs - 81.0) > 0.1 * 81.0)


def test_state_space_names_and_shapes(p) -> None:
    m = four_mass_model(p)
    assert m.input_names == list(FOUR_MASS_INPUTS)
    assert m.output_names[:2] == ["torque_nm", "rotor_velocity_radps"]
    assert m.A.shape == (9, 9) and m.B.shape == (9, 7)
    assert m.C.shape == (len(m.output_names), 9)
    m3 = three_mass_model(p)
    assert "d_bnu_nm" not in m3.input_names and m3.A.shape == (7, 7)
    assert four_mass_model(p, motor_pt1=False).A.shape == (8, 8)


def test_with_driver_and_tyre_the_plant_is_asymptotically_stable(p) -> None:
    for model in (four_mass_model(p), three_mass_model(p)):
        assert np.linalg.eigvals(model.A).real.max() < 0.0


def test_static_gains_follow_from_the_spring_chain(p) -> None:
    # 1 Nm motor torque, driver holding (phi_drv = 0) and tyre on: the rack force
    # T i_bel i_bsd splits between tyre and the series of torsion bar and arm.
    m = four_mass_model(p)
    gain = -m.C @ np.linalg.solve(m.A, m.B) + m.D
    ip = p.i_pin_rad_per_m
    k_swh = 1.0 / (1.0 / (p.c_tse_nm_per_rad * ip**2) + 1.0 / (p.c_arm_nm_per_rad * ip**2))
    force = p.i_bel * p.i_bsd_rad_per_m
    x = force / (k_swh + p.c_tyre_n_per_m)
    torque = -k_swh * x / ip  # rack moves +, wheel is held: the bar is twisted negatively
    iu = m.input_index("motor_torque_req_nm")
    assert gain[m.output_index("torque_nm"), iu] == pytest.approx(torque, rel=1e-9)
    assert gain[m.output_index("rack_position_m"), iu] == pytest.approx(x, rel=1e-9)
    # a 500 N rack force pushes the rack to -x
    iu = m.input_index("rack_force_n")
    assert gain[m.output_index("rack_position_m"), iu] * 500.0 == pytest.approx(
        -500.0 / (k_swh + p.c_tyre_n_per_m), rel=1e-9)
    # a driver angle with the motor off: the bar carries the arm torque
    iu = m.input_index("driver_angle_rad")
    k_total = k_swh + p.c_tyre_n_per_m
    arm_share = 1.0 - k_swh / (p.c_arm_nm_per_rad * ip**2)
    # arm torque c_arm (phi_drv - phi_swh); rack force = c_tyre x = torque i_pin
    phi_drv = 1.0
    x_r = p.c_arm_nm_per_rad * ip * phi_drv * k_swh / (p.c_arm_nm_per_rad * ip**2) / k_total
    assert gain[m.output_index("torque_nm"), iu] == pytest.approx(
        p.c_tyre_n_per_m * x_r / ip, rel=1e-9)
    assert 0.0 < arm_share < 1.0


def test_motor_to_torque_response_peaks_near_8_hz_like_figure_4(p) -> None:
    m = four_mass_model(p, driver=False, tyre=False)
    freqs = np.linspace(2.0, 40.0, 3801)
    h = np.abs(frequency_response(m, "motor_torque_req_nm", "torque_nm", freqs))
    assert freqs[np.argmax(h)] == pytest.approx(8.0, rel=0.05)


def test_pt1_motor_lags_by_tau(p) -> None:
    m = four_mass_model(p)
    f = 1.0 / (2 * np.pi * p.tau_motor_s)  # corner frequency
    h = frequency_response(m, "motor_torque_req_nm", "motor_torque_nm", np.array([f]))[0]
    assert abs(h) == pytest.approx(1.0 / np.sqrt(2.0), rel=1e-9)
    assert np.angle(h, deg=True) == pytest.approx(-45.0, abs=1e-6)


def test_three_mass_has_the_four_mass_static_gain(p) -> None:
    # The rigid screw only removes the ball-screw compliance, which is in series with the
    # tyre (80 kN/m against 13 MN/m): the quasi-static gain may change by well under 1 %.
    m4, m3 = four_mass_model(p), three_mass_model(p)
    f = np.array([0.05])
    h4 = frequency_response(m4, "motor_torque_req_nm", "torque_nm", f)
    h3 = frequency_response(m3, "motor_torque_req_nm", "torque_nm", f)
    assert abs(h3[0] / h4[0] - 1.0) < 0.01


def test_modes_cli_prints_both_models_and_refuses_a_bad_file(p, tmp_path, capsys) -> None:
    from bench_sim.cli import main

    assert main(["modes"]) == 0
    text = capsys.readouterr().out
    assert "four-mass model" in text and "three-mass model" in text
    M, _, K = four_mass_matrices(p)
    for f in natural_frequencies_hz(M, K)[0][1:]:
        assert f"{f:8.2f}" in text
    assert main(["modes", "--json"]) == 0
    import json

    doc = json.loads(capsys.readouterr().out)
    assert doc["undamped_free"]["four-mass"]["freqs_hz"][1:] == pytest.approx(
        [8.0, 54.0, 81.0], rel=0.05)
    assert len(doc["undamped_free"]["three-mass"]["freqs_hz"]) == 3
    bad = tmp_path / "bad.toml"
    bad.write_text("[inertia]\nj_swh_kgm2 = 0.04\n")
    assert main(["modes", "--params", str(bad)]) == 1
    assert "missing parameter" in capsys.readouterr().err
