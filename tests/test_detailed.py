"""Tests of the detailed six-coordinate model (bench_sim.detailed) and its analysis CLI."""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
import pytest

from bench_sim.analysis import Excitation, discontinuity_study
from bench_sim.detailed import DetailedPlant, bearing_force_n, belt_torque_nm
from bench_sim.energy import bearing_energy_j, belt_energy_j, detailed_energy_j, mechanical_energy_j
from bench_sim.nonlinear import FourMassPlant
from bench_sim.params import load_params

OFF = {"friction": False, "backlash": False, "rack_torsion": False, "bearing": False,
       "belt": False}


@pytest.fixture(scope="module")
def p():
    return load_params()


def _sine_run(plant, seconds: float, amplitude_nm: float = 2.0, f_hz: float = 2.0):
    out = []
    for k in range(round(seconds * 1000)):
        plant.advance(1e-3, amplitude_nm * math.sin(2 * math.pi * f_hz * k * 1e-3), 0.0,
                      200.0 if k > 300 else 0.0)
        out.append(plant.torque_nm)
    return np.array(out)


def test_every_effect_off_matches_the_four_mass_torque_response(p) -> None:
    four = _sine_run(FourMassPlant(p, friction=False), 0.6)
    detailed = _sine_run(DetailedPlant(p, **OFF), 0.6)
    assert np.abs(detailed - four).max() <= 1e-6 * np.abs(four).max()


def test_per_mass_friction_matches_the_four_mass_plant_without_contact_friction(p) -> None:
    q = dataclasses.replace(p, mu_bsd=0.0)
    four = _sine_run(FourMassPlant(q, friction=True), 0.6, amplitude_nm=0.3)
    detailed = _sine_run(DetailedPlant(q, **{**OFF, "friction": True}), 0.6, amplitude_nm=0.3)
    assert np.abs(detailed - four).max() <= 1e-4 * np.abs(four).max()


def _undamped(p):
    zero_b = {f.name: 0.0 for f in dataclasses.fields(p) if f.name.startswith("b_")}
    return dataclasses.replace(p, fric_swh_nm=0.0, fric_rac_n=0.0, fric_bnu_nm=0.0,
                               fric_rot_nm=0.0, **zero_b)


def test_ball_contact_friction_only_dissipates_and_its_absence_conserves_energy(p) -> None:
    # rack held in rotation and nut held axially: the potential is the four-mass one
    energies = {}
    for mu in (0.0, p.mu_bsd):
        q = dataclasses.replace(_undamped(p), mu_bsd=mu)
        plant = DetailedPlant(q, **{**OFF, "friction": True})
        plant.x[[0, 1, 4, 5, 7, 10]] = [0.02, 1e-4, 0.1, 0.3, 0.05, 20.0]
        four_state = lambda x: x[[0, 1, 4, 5, 6, 7, 10, 11]]  # noqa: E731
        e = [mechanical_energy_j(q, four_state(plant.x))]
        for _ in range(400):
            plant.advance(1e-3, 0.0, 0.0, 0.0)
            e.append(mechanical_energy_j(q, four_state(plant.x)))
        energies[mu] = np.array(e)
    lossless = energies[0.0]
    assert np.abs(lossless / lossless[0] - 1.0).max() < 1e-5
    lossy = energies[p.mu_bsd]
    assert np.all(np.diff(lossy) <= 1e-12 * lossy[0])
    assert lossy[-1] < 0.9 * lossy[0]


def _p_of(p, u: float) -> float:
    return float(sum(a * u ** (k + 1) for k, a in enumerate(p.bearing_poly_n)))


def test_bearing_force_follows_eq_15_with_pretension(p) -> None:
    x_pre, a = p.bearing_pretension_m, np.array(p.bearing_poly_n)
    assert bearing_force_n(0.0, x_pre, a) == 0.0
    for x in (0.3 * x_pre, 0.9 * x_pre, 2.0 * x_pre, 5.0 * x_pre):
        f = bearing_force_n(x, x_pre, a)
        assert bearing_force_n(-x, x_pre, a) == pytest.approx(-f, rel=1e-12)
        if x <= x_pre:
            expected = _p_of(p, (x_pre - x) / x_pre) - _p_of(p, (x_pre + x) / x_pre)
        else:
            expected = -_p_of(p, (x_pre + x) / x_pre)
        assert f == pytest.approx(expected, rel=1e-9)
        assert f < 0.0  # restoring
    # continuous where one row unloads, stiffness 2 P'(1) / x_pre at the centre
    assert bearing_force_n(x_pre * (1 - 1e-9), x_pre, a) == pytest.approx(
        bearing_force_n(x_pre * (1 + 1e-9), x_pre, a), rel=1e-6)
    dp1 = sum((k + 1) * c for k, c in enumerate(p.bearing_poly_n))
    h = 1e-3 * x_pre
    k0 = -(bearing_force_n(h, x_pre, a) - bearing_force_n(-h, x_pre, a)) / (2 * h)
    assert k0 == pytest.approx(2 * dp1 / x_pre, rel=1e-5)


def test_belt_torque_integrates_the_stiffness_table(p) -> None:
    tw, ks = np.array(p.belt_twist_rad), np.array(p.belt_stiffness_nm_per_rad)
    for twist in (0.001, 0.05, 0.2, 0.5):
        grid = np.linspace(0.0, twist, 20001)
        expected = np.trapezoid(np.interp(grid, tw, ks), grid)
        assert belt_torque_nm(twist, tw, ks) == pytest.approx(expected, rel=1e-6)
        assert belt_torque_nm(-twist, tw, ks) == pytest.approx(-expected, rel=1e-6)
    assert belt_torque_nm(1e-4, tw, ks) == pytest.approx(ks[0] * 1e-4, rel=1e-9)


def test_backlash_band_carries_no_force_and_contact_never_pulls(p) -> None:
    plant = DetailedPlant(p, **{**OFF, "backlash": True})
    cg = math.cos(p.helix_angle_rad)
    half = 0.5 * p.backlash_bsd_m
    c_det = p.c_bsd_n_per_m / cg**2
    for gn in (-0.9 * half, 0.0, 0.5 * half):
        plant.x[:] = 0.0
        plant.x[1] = gn / cg  # g_n = cos(gamma) x_rac with everything else at rest
        assert plant.ball_screw_force_n() == 0.0
    plant.x[1] = 3 * half / cg
    assert plant.ball_screw_force_n() == pytest.approx(c_det * 2 * half, rel=1e-9)
    plant.x[7] = -1.0  # separating fast: the damper would pull, the contact does not
    assert plant.ball_screw_force_n() == 0.0


def test_default_step_is_accurate_against_a_fine_reference(p) -> None:
    coarse = _sine_run(DetailedPlant(p), 0.4)
    fine = _sine_run(DetailedPlant(p, dt_s=2.5e-6), 0.4)
    assert np.abs(coarse - fine).max() < 1e-3  # Nm, a fiftieth of the 0.05 Nm settling band


@pytest.mark.slow
def test_discontinuity_study_reproduces_the_papers_ranking(p) -> None:
    study = discontinuity_study(p, Excitation(amplitude_nm=0.5, frequency_hz=1.0,
                                              duration_s=2.0))
    m = study["metrics"]
    # paper 3.2: friction is the main cause, then backlash; belt and bearing change little
    assert m["friction"]["max_dev_nm"] > 5 * m["backlash"]["max_dev_nm"]
    assert m["backlash"]["max_dev_nm"] > m["bearing"]["max_dev_nm"]
    assert m["backlash"]["max_dev_nm"] > m["belt"]["max_dev_nm"]
    # backlash effect grows with its size from 50 % to 250 %
    dev = [m[f"backlash_{pct}pct"]["max_dev_nm"] for pct in (50, 100, 150, 200, 250)]
    assert all(b > a for a, b in itertools.pairwise(dev))


def test_true_state_names_every_coordinate(p) -> None:
    plant = DetailedPlant(p)
    plant.advance(0.01, 1.0, 0.0, 100.0)
    s = plant.true_state()
    for name in ("steering_angle_rad", "rack_angle_rad", "ball_nut_position_m",
                 "ball_screw_force_n", "rack_load_force_n", "motor_torque_nm", "t_s"):
        assert name in s
    assert s["torque_nm"] == pytest.approx(plant.torque_nm)
    assert plant.motor_torque_nm == pytest.approx(1 - math.exp(-0.01 / p.tau_motor_s), rel=1e-5)


def test_discontinuities_cli_writes_plots_and_summary(tmp_path, capsys) -> None:
    from bench_sim.cli import main

    out = tmp_path / "disc"
    assert main(["discontinuities", "--out", str(out), "--frequency-hz", "1",
                 "--duration-s", "2"]) == 0
    for name in ("effects_time.png", "effects_hysteresis.png", "backlash_sweep.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    summary = (out / "summary.md").read_text()
    assert "Largest effect: **friction**" in summary
    assert "| backlash_250pct |" in summary
    captured = capsys.readouterr()
    assert "[discontinuities] backlash 250 % of nominal" in captured.err


def test_discontinuities_cli_refuses_bad_input_with_one_line(tmp_path, capsys) -> None:
    from bench_sim.cli import main

    assert main(["discontinuities", "--out", str(tmp_path), "--params",
                 str(tmp_path / "missing.toml")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("error: parameter file") and "missing.toml" in err[-1]
    assert main(["discontinuities", "--out", str(tmp_path), "--duration-s", "1"]) == 1
    assert "under two periods" in capsys.readouterr().err


def test_energy_never_rises_without_input_with_every_effect_on(p) -> None:
    # checks the signs of every force element (ball screw, contact friction, backlash,
    # bearing, rack torsion, belt): without input, none of them may create energy
    plant = DetailedPlant(p)
    plant.x[[0, 1, 2, 3, 4, 5]] = [0.05, 3e-4, 0.01, 2e-5, 0.27, 0.8]
    plant.x[[6, 7, 10, 11]] = [1.0, 0.02, 15.0, 40.0]
    e = [detailed_energy_j(plant)]
    for _ in range(300):
        plant.advance(1e-3, 0.0, 0.0, 0.0)
        e.append(detailed_energy_j(plant))
    e = np.array(e)
    assert np.all(np.diff(e) <= 1e-12 * e[0])
    assert e[-1] < 0.2 * e[0]


def test_bearing_and_belt_potentials_are_the_integrals_of_their_forces(p) -> None:
    x_pre, a = p.bearing_pretension_m, np.array(p.bearing_poly_n)
    tw, ks = np.array(p.belt_twist_rad), np.array(p.belt_stiffness_nm_per_rad)
    for x in (0.4 * x_pre, -1.7 * x_pre, 12.0 * x_pre):  # inside, beyond x_pre, beyond the fit
        grid = np.linspace(0.0, x, 20001)
        work = np.trapezoid([bearing_force_n(v, x_pre, a) for v in grid], grid)
        assert bearing_energy_j(x, x_pre, p.bearing_poly_n) == pytest.approx(-work, rel=1e-6)
    for twist in (0.01, -0.1, 0.5):
        grid = np.linspace(0.0, twist, 20001)
        work = np.trapezoid([belt_torque_nm(v, tw, ks) for v in grid], grid)
        assert belt_energy_j(twist, p.belt_twist_rad, p.belt_stiffness_nm_per_rad) == (
            pytest.approx(work, rel=1e-6))


def _rhs_of(plant, x: np.ndarray, u=(0.0, 0.0, 0.0)) -> np.ndarray:
    from bench_sim.detailed import _rhs

    out = np.empty(len(x))
    _rhs(np.asarray(x, dtype=float), plant._pv, plant._fl, plant._poly, plant._tw, plant._ks,
         *u, out)
    return out


def test_linearisation_is_the_hessian_of_the_six_coordinate_energy(p) -> None:
    # own K_det (eq. 19): torsion bar, ball screw 1/2 c_n g_n^2 with the normal stiffness
    # c_n = c_bsd / cos^2(gamma) (so the held-nut, held-rack-rotation axial stiffness is the
    # four-mass c_bsd), belt, arm, tyre, soft rack torsion, bearing 2 P'(1) / x_pre at centre
    g = p.helix_angle_rad
    c, s, rm = math.cos(g), math.sin(g), p.r_m_m
    ip, ie = p.i_pin_rad_per_m, p.i_bel
    dp1 = sum((k + 1) * a for k, a in enumerate(p.bearing_poly_n))

    def potential(q):
        ps, xr, pr, xb, pb, pm = q
        gn = c * (xr - xb) + rm * s * (pr - pb)
        return 0.5 * (p.c_tse_nm_per_rad * (ps - ip * xr) ** 2
                      + p.c_bsd_n_per_m / c**2 * gn**2
                      + p.c_bel_nm_per_rad * (pb - pm / ie) ** 2
                      + p.c_arm_nm_per_rad * ps**2 + p.c_tyre_n_per_m * xr**2
                      + p.torsion_soft_nm_per_rad * pr**2
                      + 2.0 * dp1 / p.bearing_pretension_m * xb**2)

    e = np.eye(6)
    K_own = np.array([[potential(e[i] + e[j]) - potential(e[i]) - potential(e[j])
                       for j in range(6)] for i in range(6)])
    # the paper's (2,5) entry -c_bsd c s r_m (in its c_bsd) is -c_bsd / i_bsd here
    assert K_own[1, 4] == pytest.approx(-p.c_bsd_n_per_m / p.i_bsd_rad_per_m, rel=1e-9)
    plant = DetailedPlant(p, friction=False, backlash=False, belt=False)
    masses = np.array([p.j_swh_kgm2, p.m_rac_kg, p.j_rac_kgm2, p.m_bnu_kg, p.j_bnu_kgm2,
                       p.j_rot_kgm2])
    K_num = np.zeros((6, 6))
    steps = [1e-7, 1e-10, 1e-7, 1e-10, 1e-7, 1e-7]  # well inside the knee and x_pre
    for j in range(6):
        x = np.zeros(13)
        x[j] = steps[j]
        K_num[:, j] = -masses * (_rhs_of(plant, x) - _rhs_of(plant, -x))[6:12] / (2 * steps[j])
    assert np.abs(K_num - K_own).max() <= 1e-9 * np.abs(K_own).max()


def test_ball_contact_friction_is_tangential_and_sized_by_the_normal_force(p) -> None:
    # Friction-only run (per-mass friction off): the friction generalised forces are the
    # difference of the right-hand side with and without mu_bsd. Along the ideal screw motion
    # (g_n' = 0) the balls slip at x_rac' / sin(gamma); along the normal direction they do
    # not slip, so there is no friction (the printed eq. 12 with two plus signs would give
    # friction there). The rack gets F_f (s, -r_m c) in (x, phi), the nut the opposite.
    g = p.helix_angle_rad
    c, s, rm = math.cos(g), math.sin(g), p.r_m_m
    q = dataclasses.replace(p, fric_swh_nm=0.0, fric_rac_n=0.0, fric_bnu_nm=0.0, fric_rot_nm=0.0)
    on = DetailedPlant(q, backlash=False, belt=False)
    off = DetailedPlant(dataclasses.replace(q, mu_bsd=0.0), backlash=False, belt=False)
    masses = np.array([q.m_rac_kg, q.j_rac_kgm2, q.m_bnu_kg, q.j_bnu_kgm2])
    x = np.zeros(13)
    x[1] = 2e-5  # normal deflection: F_bsd = c_n c x_rac
    f_n = q.c_bsd_n_per_m / c**2 * c * x[1]
    v = 2e-3
    for direction, slip in (((v, 0.0, 0.0, v * c / (rm * s)), v / s),  # ideal screw
                            ((v * c, v * s / rm, 0.0, 0.0), 0.0)):  # normal (c, s) in (x, r_m phi)
        x[[7, 8, 9, 10]] = direction
        gnd = c * (x[7] - x[9]) + rm * s * (x[8] - x[10])
        force = (_rhs_of(on, x) - _rhs_of(off, x))[[7, 8, 9, 10]] * masses
        f_f = -q.mu_bsd * math.tanh(2.0 * slip / q.v96_bsd_mps) * abs(
            f_n + q.b_bsd_ns_per_m / c**2 * gnd)
        assert force == pytest.approx([f_f * s, -f_f * rm * c, -f_f * s, f_f * rm * c],
                                      rel=1e-9, abs=1e-12)
        # power along the motion: the rack-equivalent friction of the ideal screw is
        # mu F_n / sin(gamma), a loss mu / (sin g cos g) = 7.6 % of the axial force F_n cos g
        # (efficiency 0.92 at mu 0.006, inside the data-sheet 0.90-0.95 of the TOML)
        power = float(np.dot(force, direction))
        assert power == pytest.approx(f_f * slip, rel=1e-9, abs=1e-15)


def test_work_of_the_inputs_is_stored_or_dissipated_with_every_effect_on(p) -> None:
    # 1 s of sine inputs, every effect on. Dissipation written out from the elements: every
    # damper, the four tanh frictions, the ball-contact friction mu tanh(.)|F_bsd| g_t' and
    # the contact damper's share of F_bsd g_n' (the ball-screw force minus its spring part).
    g = p.helix_angle_rad
    c, s, rm = math.cos(g), math.sin(g), p.r_m_m
    ip, ie = p.i_pin_rad_per_m, p.i_bel
    c_n, half = p.c_bsd_n_per_m / c**2, 0.5 * p.backlash_bsd_m
    plant = DetailedPlant(p)
    fric = ((p.fric_swh_nm, p.v96_swh_radps, 6), (p.fric_rac_n, p.v96_rac_mps, 7),
            (p.fric_bnu_nm, p.v96_bnu_radps, 10), (p.fric_rot_nm, p.v96_rot_radps, 11))

    def powers(rack_force_n: float) -> tuple[float, float]:
        _, xr, pr, xb, pb, _, ws, vr, wr, vb, wb, wm, tm = plant.x
        p_damp = (p.b_tse_nms_per_rad * (ws - ip * vr) ** 2
                  + (p.b_swh_nms_per_rad + p.b_arm_nms_per_rad) * ws**2
                  + (p.b_rac_ns_per_m + p.b_tyre_ns_per_m) * vr**2
                  + p.b_bnu_nms_per_rad * wb**2 + p.b_rot_nms_per_rad * wm**2
                  + p.b_bel_nms_per_rad * (wb - wm / ie) ** 2
                  + p.b_rac_rot_nms_per_rad * wr**2 + p.b_bearing_ns_per_m * vb**2)
        gn = c * (xr - xb) + rm * s * (pr - pb)
        gnd = c * (vr - vb) + rm * s * (wr - wb)
        f_bsd = plant.ball_screw_force_n()
        spring = c_n * (gn - math.copysign(half, gn)) if abs(gn) > half else 0.0
        p_damp += (f_bsd - spring) * gnd
        p_fric = sum(f * math.tanh(2 * plant.x[i] / v96) * plant.x[i] for f, v96, i in fric)
        gtd = s * (vr - vb) - rm * c * (wr - wb)
        p_fric += p.mu_bsd * math.tanh(2 * gtd / p.v96_bsd_mps) * abs(f_bsd) * gtd
        return tm * wm - rack_force_n * vr, p_damp + p_fric

    dt, phi_drv = 5e-5, 0.03
    e0 = detailed_energy_j(plant, driver_angle_rad=phi_drv)
    work = dissipated = 0.0
    for n in range(20000):
        t = n * dt
        u = (0.8 * math.sin(2 * math.pi * 1.5 * t) + 0.2, phi_drv,
             200.0 * math.sin(2 * math.pi * 0.7 * t))
        plant._u = u  # ball_screw_force_n() evaluates with the held inputs
        a = powers(u[2])
        plant.advance(dt, *u)
        b = powers(u[2])
        work += 0.5 * dt * (a[0] + b[0])
        dissipated += 0.5 * dt * (a[1] + b[1])
    delta_e = detailed_energy_j(plant, driver_angle_rad=phi_drv) - e0
    assert work > 10.0 and dissipated > 10.0  # about 61 J in, 46 J dissipated
    assert work - delta_e - dissipated == pytest.approx(0.0, abs=1e-5 * work)


def test_a_step_rk4_cannot_keep_stable_is_refused_not_run_into_nan(p) -> None:
    from bench_sim.detailed import _rk4_detailed
    from eps_rt.errors import ModelError

    # at 0.2 ms the nut on its preloaded bearing (1.47e8 N/m at rest on 0.6 kg, 2.5 kHz)
    # has h w = 3.1 > 2 sqrt 2: the kernel itself diverges from a tiny disturbance ...
    plant = DetailedPlant(p)
    x = np.zeros(13)
    x[3] = 1e-9
    _rk4_detailed(x, plant._pv, plant._fl, plant._poly, plant._tw, plant._ks, 0.0, 0.0, 0.0,
                  2e-4, 200)
    assert not np.all(np.isfinite(x)) or np.abs(x).max() > 1.0
    # ... so the plant refuses that step (it used to return NaN torques), names dt_s
    with pytest.raises(ModelError, match=r"dt_s=0\.0002"):
        DetailedPlant(p, dt_s=2e-4)
    with pytest.raises(ModelError, match="unstable"):
        DetailedPlant(p, dt_s=1e-3)
    # 0.1 ms with everything on is accepted and stays finite
    ok = DetailedPlant(p, dt_s=1e-4)
    for k in range(200):
        ok.advance(1e-3, 2.0 * math.sin(2 * math.pi * 2.0 * k * 1e-3), 0.0, 0.0)
    assert math.isfinite(ok.torque_nm)


def test_the_ball_screw_backlash_has_no_force_in_its_gap_and_a_spring_beyond_either_flank(
        p) -> None:
    """Rack displaced alone (no velocities): the normal gap is g_n = cos(helix) x_rac. Inside
    half the backlash no force; beyond it c_bsd / cos^2(helix) times the overlap, negative
    on the negative flank (eq. 16, two-flank form)."""
    plant = DetailedPlant(p)
    cg = math.cos(p.helix_angle_rad)
    half, c_det = 0.5 * p.backlash_bsd_m, p.c_bsd_n_per_m / cg**2
    overlap = 0.25 * half
    for gn, expected in ((0.9 * half, 0.0), (-0.9 * half, 0.0),
                         (half + overlap, c_det * overlap), (-half - overlap, -c_det * overlap)):
        plant.reset()
        plant.x[1] = gn / cg
        assert plant.ball_screw_force_n() == pytest.approx(expected, rel=1e-9, abs=1e-9)


def test_the_detailed_rack_load_has_the_tyre_damper(p) -> None:
    """At x_rac = 0 moving at 0.01 m/s, no external force: the load is b_tyre 0.01 N."""
    plant = DetailedPlant(p)
    plant.x[7] = 0.01
    assert plant.rack_load_force_n == pytest.approx(p.b_tyre_ns_per_m * 0.01, rel=1e-12)


def test_the_detailed_rk4_is_refused_when_the_motor_lag_gives_growth_just_above_one(p) -> None:
    """h / tau = 3 at the default 5e-5 s: |R(-3)| = 1 - 3 + 4.5 - 4.5 + 3.375 = 1.375."""
    from eps_rt.errors import ModelError

    with pytest.raises(ModelError, match=r"growth 1\.375 per step"):
        DetailedPlant(dataclasses.replace(p, tau_motor_s=5e-5 / 3.0))


def test_the_detailed_plant_counts_time_resets_and_ignores_a_period_that_is_not_positive(
        p) -> None:
    plant = DetailedPlant(p)
    for _ in range(3):
        plant.advance(1e-3, 1.0, 0.1, 100.0)
    before = plant.true_state()
    assert before["t_s"] == pytest.approx(0.003, rel=1e-12)
    assert before["rotor_velocity_radps"] != 0.0
    plant.advance(-1e-3, 5.0, 0.3, 100.0)
    plant.advance(0.0, 5.0, 0.3, 100.0)
    assert plant.true_state() == before
    plant.reset()
    assert not plant.x.any() and plant.t_s == 0.0
