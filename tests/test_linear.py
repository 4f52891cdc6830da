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


def _hessian(f, n: int) -> np.ndarray:
    # exact for a quadratic form: H_ij = f(e_i + e_j) - f(e_i) - f(e_j) + f(0)
    e = np.eye(n)
    zero = f(np.zeros(n))
    return np.array([[f(e[i] + e[j]) - f(e[i]) - f(e[j]) + zero for j in range(n)]
                     for i in range(n)])


def _chain_energies(p):
    # the four-mass chain's potential and Rayleigh function, written from the elements and
    # the transmissions of eq. (1): torsion bar on the twist phi_swh - i_pin x_rac, ball screw
    # on the axial deflection x_rac - phi_bnu / i_bsd, belt on phi_bnu - phi_rot / i_bel
    ip, ib, ie = p.i_pin_rad_per_m, p.i_bsd_rad_per_m, p.i_bel

    def potential(q):
        ps, xr, pb, pm = q
        return 0.5 * (p.c_tse_nm_per_rad * (ps - ip * xr) ** 2
                      + p.c_bsd_n_per_m * (xr - pb / ib) ** 2
                      + p.c_bel_nm_per_rad * (pb - pm / ie) ** 2)

    def rayleigh(v):
        ws, vr, wb, wm = v
        return 0.5 * (p.b_tse_nms_per_rad * (ws - ip * vr) ** 2
                      + p.b_bsd_ns_per_m * (vr - wb / ib) ** 2
                      + p.b_bel_nms_per_rad * (wb - wm / ie) ** 2
                      + p.b_swh_nms_per_rad * ws**2 + p.b_rac_ns_per_m * vr**2
                      + p.b_bnu_nms_per_rad * wb**2 + p.b_rot_nms_per_rad * wm**2)

    return potential, rayleigh


def test_k_and_d_are_the_hessians_of_the_chain_energies(p) -> None:
    potential, rayleigh = _chain_energies(p)
    K_own, D_own = _hessian(potential, 4), _hessian(rayleigh, 4)
    M, D, K = four_mass_matrices(p)
    assert np.abs(K - K_own).max() <= 1e-12 * np.abs(K).max()
    assert np.abs(D - D_own).max() <= 1e-12 * np.abs(D).max()
    assert np.allclose(M, np.diag([p.j_swh_kgm2, p.m_rac_kg, p.j_bnu_kgm2, p.j_rot_kgm2]))
    # K positive semi-definite with exactly one zero eigenvalue; D positive definite
    k_eig = np.linalg.eigvalsh(K_own / np.abs(K_own).max())
    assert abs(k_eig[0]) < 1e-12 and k_eig[1] > 1e-8
    assert np.linalg.eigvalsh(D_own).min() > 0.0


def test_modes_from_the_chain_energies_match_the_readme(p) -> None:
    # README: 7.9 / 53.8 / 81.0 Hz free (driver and tyre off), three-mass 8.3 / 54.5 Hz
    potential, _ = _chain_energies(p)
    K = _hessian(potential, 4)
    M = np.diag([p.j_swh_kgm2, p.m_rac_kg, p.j_bnu_kgm2, p.j_rot_kgm2])
    w2 = np.sort(np.linalg.eigvals(np.linalg.solve(M, K)).real)
    f = np.sqrt(np.clip(w2, 0.0, None)) / (2 * np.pi)
    assert f[0] < 1e-3
    assert np.round(f[1:], 1).tolist() == [7.9, 53.8, 81.0]
    # rigid screw (phi_bnu = i_bsd x_rac): the merged rack has m_rac + J_bnu i_bsd^2
    T = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, p.i_bsd_rad_per_m, 0], [0, 0, 1.0]])
    w2 = np.sort(np.linalg.eigvals(np.linalg.solve(T.T @ M @ T, T.T @ K @ T)).real)
    f3 = np.sqrt(np.clip(w2, 0.0, None)) / (2 * np.pi)
    assert np.round(f3[1:], 1).tolist() == [8.3, 54.5]
    # with the driver arm (20 Nm/rad on the wheel) and the tyre (80 kN/m on the rack) the
    # rigid-body mode becomes the hand-wheel/tyre mode near 2.1 Hz; the others move little
    K[0, 0] += p.c_arm_nm_per_rad
    K[1, 1] += p.c_tyre_n_per_m
    f_on = np.sqrt(np.sort(np.linalg.eigvals(np.linalg.solve(M, K)).real)) / (2 * np.pi)
    assert np.round(f_on, 1).tolist() == [2.1, 8.5, 53.8, 81.1]


def test_state_space_is_m_q_dd_plus_d_q_d_plus_k_q_equals_h(p) -> None:
    # own realisation: x = (q, q', T_mot), driver arm c_arm (phi_drv - phi_swh) - b_arm
    # phi_swh', tyre -c_tyre x - b_tyre x' and -rack_force_n on the rack, T_mot on the rotor,
    # tau T_mot' = T_req - T_mot; outputs torque c_tse (phi_swh - i_pin x_rac) and phi_rot'
    potential, rayleigh = _chain_energies(p)
    K, D = _hessian(potential, 4), _hessian(rayleigh, 4)
    K[0, 0] += p.c_arm_nm_per_rad
    D[0, 0] += p.b_arm_nms_per_rad
    K[1, 1] += p.c_tyre_n_per_m
    D[1, 1] += p.b_tyre_ns_per_m
    masses = np.array([p.j_swh_kgm2, p.m_rac_kg, p.j_bnu_kgm2, p.j_rot_kgm2])
    A = np.zeros((9, 9))
    A[:4, 4:8] = np.eye(4)
    A[4:8, :4] = -K / masses[:, None]
    A[4:8, 4:8] = -D / masses[:, None]
    A[7, 8] = 1.0 / p.j_rot_kgm2
    A[8, 8] = -1.0 / p.tau_motor_s
    B = np.zeros((9, 3))
    B[8, 0] = 1.0 / p.tau_motor_s
    B[4, 1] = p.c_arm_nm_per_rad / p.j_swh_kgm2
    B[5, 2] = -1.0 / p.m_rac_kg
    m = four_mass_model(p)
    cols = [m.input_index(n) for n in ("motor_torque_req_nm", "driver_angle_rad",
                                       "rack_force_n")]
    assert np.abs(m.A - A).max() <= 1e-13 * np.abs(A).max()
    assert np.abs(m.B[:, cols] - B).max() <= 1e-13 * np.abs(B).max()
    c_torque = np.zeros(9)
    c_torque[0], c_torque[1] = p.c_tse_nm_per_rad, -p.c_tse_nm_per_rad * p.i_pin_rad_per_m
    assert np.array_equal(m.C[m.output_index("torque_nm")], c_torque)
    assert np.array_equal(m.C[m.output_index("rotor_velocity_radps")], np.eye(9)[7])
    # static gain by hand, wheel held by the arm, tyre on, 1 Nm at the rotor: the rack sees
    # 1 Nm * i_bel * i_bsd = 2468.4 N; solve the two-spring balance for (phi_swh, x_rac)
    ip, c = p.i_pin_rad_per_m, p.c_tse_nm_per_rad
    ks = np.array([[c + p.c_arm_nm_per_rad, -c * ip], [-c * ip, c * ip**2 + p.c_tyre_n_per_m]])
    phi, x = np.linalg.solve(ks, [0.0, p.i_bel * p.i_bsd_rad_per_m])
    gain = -np.linalg.solve(A, B[:, 0])
    assert gain[0] == pytest.approx(phi, rel=1e-9) and gain[1] == pytest.approx(x, rel=1e-9)
    assert c * (phi - ip * x) == pytest.approx(-14.88, abs=0.01)  # Nm per Nm: assist sign


def test_without_the_pt1_the_motor_torque_is_the_request_and_with_it_a_first_order_lag(p
                                                                                        ) -> None:
    """Motor torque per request: 1 at every frequency without the PT1 (a direct feedthrough),
    1 / (1 + j w tau) with it (paper eq. 8)."""
    f = np.array([1.0, 20.0, 300.0])
    direct = frequency_response(four_mass_model(p, motor_pt1=False), "motor_torque_req_nm",
                                "motor_torque_nm", f)
    assert np.allclose(direct, 1.0, rtol=0, atol=1e-12)
    lag = frequency_response(four_mass_model(p), "motor_torque_req_nm", "motor_torque_nm", f)
    assert np.allclose(lag, 1.0 / (1.0 + 2j * np.pi * f * p.tau_motor_s), rtol=1e-9)


def test_without_the_driver_arm_the_driver_angle_moves_nothing(p) -> None:
    model = four_mass_model(p, driver=False)
    assert not model.B[:, model.input_index("driver_angle_rad")].any()
    # with the arm: the wheel is pulled by c_arm per radian, over J_swh
    arm = four_mass_model(p)
    accel_row = arm.state_names.index("steering_velocity_radps")
    assert arm.B[accel_row, arm.input_index("driver_angle_rad")] == pytest.approx(
        p.c_arm_nm_per_rad / p.j_swh_kgm2)


def test_zoh_discretisation_of_a_first_order_lag_is_exact() -> None:
    """x' = -a x + b u held over T: Ad = exp(-a T), Bd = b (1 - exp(-a T)) / a."""
    from bench_sim.linear import zoh_discretise

    a, b, period = 50.0, 3.0, 0.01
    Ad, Bd = zoh_discretise(np.array([[-a]]), np.array([[b]]), period)
    assert Ad[0, 0] == pytest.approx(np.exp(-a * period), rel=1e-12)
    assert Bd[0, 0] == pytest.approx(b * (1.0 - np.exp(-a * period)) / a, rel=1e-12)


def test_the_exact_linear_plant_counts_time_and_ignores_a_period_that_is_not_positive(p
                                                                                       ) -> None:
    from bench_sim.zohplant import ZohLinearPlant

    plant = ZohLinearPlant(p)
    for _ in range(3):
        plant.advance(1e-3, 1.0, 0.0, 0.0)
    before = plant.true_state()
    assert before["t_s"] == pytest.approx(0.003, rel=1e-12)
    plant.advance(-1e-3, 5.0, 0.3, 100.0)
    plant.advance(0.0, 5.0, 0.3, 100.0)
    assert plant.true_state() == before
