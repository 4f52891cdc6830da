"""Tests of the nonlinear four-mass plant with tanh friction (bench_sim.nonlinear)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import scipy.linalg

from bench_sim.energy import mechanical_energy_j
from bench_sim.nonlinear import FourMassBatch, FourMassPlant, ThreeMassPlant, friction_force
from bench_sim.params import load_params, scale_friction


@pytest.fixture(scope="module")
def p():
    return load_params()


def _exact_linear_steps(model, u: np.ndarray, period_s: float, n: int) -> np.ndarray:
    nx = model.A.shape[0]
    aug = np.zeros((nx + 1, nx + 1))
    aug[:nx, :nx] = model.A
    aug[:nx, nx] = model.B @ u
    phi = scipy.linalg.expm(aug * period_s)
    z = np.zeros(nx + 1)
    z[-1] = 1.0
    for _ in range(n):
        z = phi @ z
    return z[:nx]


def test_friction_off_matches_the_linear_model(p) -> None:
    plant = FourMassPlant(p, friction=False)
    u = np.array([0.5, 0.02, 100.0, 0.0, 0.0, 0.0, 0.0])
    for _ in range(300):
        plant.advance(1e-3, 0.5, 0.02, 100.0)
    exact = _exact_linear_steps(plant.model, u, 1e-3, 300)
    assert np.abs(plant.x - exact).max() <= 1e-7 * np.abs(exact).max()
    torque_exact = plant.model.C[0] @ exact
    assert plant.torque_nm == pytest.approx(torque_exact, rel=1e-7)


def test_small_friction_changes_the_torque_by_at_most_its_l1_gain_bound(p) -> None:
    # Friction at the motor only, tiny: the difference to the linear plant is the response to
    # a disturbance |d_rot| <= F, so it is bounded by F times the L1 norm of the impulse
    # response from d_rot to the torque (the exact peak-to-peak gain of the linear model).
    q = dataclasses.replace(scale_friction(p, 0.0), fric_rot_nm=1e-4)
    lin, nl = FourMassPlant(q, friction=False), FourMassPlant(q, friction=True)
    worst = 0.0
    for k in range(500):
        u = 0.2 * math.sin(2 * math.pi * 2.0 * k * 1e-3)
        lin.advance(1e-3, u, 0.0, 0.0)
        nl.advance(1e-3, u, 0.0, 0.0)
        worst = max(worst, abs(lin.torque_nm - nl.torque_nm))
    m = lin.model
    dt = 1e-4
    phi = scipy.linalg.expm(m.A * dt)
    x = m.B[:, m.input_index("d_rot_nm")].copy()
    l1 = 0.0
    for _ in range(50000):  # 5 s: the slowest mode has decayed by e^-12
        l1 += abs(m.C[0] @ x) * dt
        x = phi @ x
    assert 0.0 < worst <= 1e-4 * l1 * 1.01  # 1 % for the rectangle rule


def test_friction_law_is_bounded_and_smooth_through_zero() -> None:
    amp, v96 = 200.0, 1e-3
    v = np.linspace(-1.0, 1.0, 200001)
    f = np.array([friction_force(amp, x, v96) for x in v[::100]])
    assert np.abs(f).max() <= amp
    assert friction_force(amp, 10.0, v96) == pytest.approx(-amp, rel=1e-12)
    # 96 % of the amplitude at v96 (definition of v96)
    assert abs(friction_force(amp, v96, v96)) / amp == pytest.approx(0.964, abs=5e-4)
    # continuous and odd through zero, slope 2 F / v96 there
    assert friction_force(amp, 0.0, v96) == 0.0
    h = 1e-9
    slope = (friction_force(amp, h, v96) - friction_force(amp, -h, v96)) / (2 * h)
    assert slope == pytest.approx(-2 * amp / v96, rel=1e-6)


def test_below_breakaway_the_free_system_sticks_and_above_it_accelerates(p) -> None:
    ib, ie, ip = p.i_bsd_rad_per_m, p.i_bel, p.i_pin_rad_per_m
    ratio = ib * ie  # rotor angle per rack metre
    fric_at_rotor = (p.fric_rot_nm + p.fric_bnu_nm / ie + p.fric_rac_n / ratio
                     + p.fric_swh_nm * ip / ratio)
    mass_at_rack = (p.j_swh_kgm2 * ip**2 + p.m_rac_kg + p.j_bnu_kgm2 * ib**2
                    + p.j_rot_kgm2 * ratio**2)
    # below: half the breakaway torque -> creeps at well under v96
    plant = FourMassPlant(p, driver=False, tyre=False)
    for _ in range(500):
        plant.advance(1e-3, 0.5 * fric_at_rotor, 0.0, 0.0)
    assert abs(plant.x[5]) < p.v96_rac_mps
    # above: 3x breakaway -> the rigid body accelerates against the saturated friction and
    # the viscous dampers: v(t) = F / b (1 - exp(-t b / m)), all reflected to the rack
    damping_at_rack = (p.b_swh_nms_per_rad * ip**2 + p.b_rac_ns_per_m
                       + p.b_bnu_nms_per_rad * ib**2 + p.b_rot_nms_per_rad * ratio**2)
    plant.reset()
    torque = 3.0 * fric_at_rotor
    v = []
    for _ in range(1000):
        plant.advance(1e-3, torque, 0.0, 0.0)
        v.append(plant.x[5])
    force = (torque - fric_at_rotor) * ratio
    t = np.array([0.5, 1.0])
    expected = force / damping_at_rack * (1 - np.exp(-t * damping_at_rack / mass_at_rack))
    assert np.array(v)[[499, 999]] == pytest.approx(expected, rel=0.03)


def test_energy_never_rises_without_input(p) -> None:
    for friction in (False, True):
        plant = FourMassPlant(p, friction=friction)
        plant.x[:8] = [0.05, 2e-4, 0.1, 0.4, 1.0, 0.01, 5.0, 20.0]
        energies = [mechanical_energy_j(p, plant.x)]
        for _ in range(500):
            plant.advance(1e-3, 0.0, 0.0, 0.0)
            energies.append(mechanical_energy_j(p, plant.x))
        e = np.array(energies)
        assert np.all(np.diff(e) <= 1e-12 * e[0])
        assert e[-1] < 0.5 * e[0]


def test_true_state_and_measurements_are_consistent(p) -> None:
    plant = FourMassPlant(p)
    for _ in range(50):
        plant.advance(1e-3, 1.0, 0.01, 500.0)
    s = plant.true_state()
    assert s["torque_nm"] == pytest.approx(
        p.c_tse_nm_per_rad * (s["steering_angle_rad"] - p.i_pin_rad_per_m
                              * s["rack_position_m"]), rel=1e-12)
    assert s["rack_load_force_n"] == pytest.approx(
        p.c_tyre_n_per_m * s["rack_position_m"] + p.b_tyre_ns_per_m * s["rack_velocity_mps"]
        + 500.0, rel=1e-12)
    assert s["t_s"] == pytest.approx(0.05)
    assert plant.motor_torque_nm == pytest.approx(1.0 - math.exp(-0.05 / p.tau_motor_s),
                                                  rel=1e-6)
    assert abs(s["rack_friction_n"]) <= p.fric_rac_n
    plant.reset()
    assert plant.torque_nm == 0.0 and plant.t_s == 0.0


def test_batch_rows_equal_single_plants(p) -> None:
    sets = [p, scale_friction(p, 0.5), dataclasses.replace(p, c_tse_nm_per_rad=90.0)]
    batch = FourMassBatch(sets)
    singles = [FourMassPlant(q) for q in sets]
    torque = np.array([1.0, 0.5, -0.3])
    for _ in range(100):
        batch.advance(1e-3, torque, 0.0, 0.0)
        for plant, tq in zip(singles, torque, strict=True):
            plant.advance(1e-3, tq, 0.0, 0.0)
    for r, plant in enumerate(singles):
        assert np.abs(batch.x[r] - plant.x).max() <= 1e-12 * np.abs(plant.x).max()
        assert batch.torque_nm[r] == pytest.approx(plant.torque_nm, rel=1e-12)
    assert batch.rotor_velocity_radps.shape == (3,)
    assert batch.rack_position_m[1] == singles[1].rack_position_m
    assert batch.motor_torque_nm[2] == singles[2].motor_torque_nm
    assert batch.steering_angle_rad[0] == singles[0].steering_angle_rad


def test_three_mass_plant_runs_the_reduced_model(p) -> None:
    plant = ThreeMassPlant(p, friction=False)
    assert plant.model.A.shape == (7, 7)
    for _ in range(200):
        plant.advance(1e-3, 1.0, 0.0, 0.0)
    exact = _exact_linear_steps(plant.model, np.array([1.0, 0, 0, 0, 0, 0]), 1e-3, 200)
    assert np.abs(plant.x - exact).max() <= 1e-7 * np.abs(exact).max()


def test_every_plant_follows_the_plant_protocol(p) -> None:
    from bench_sim.detailed import DetailedPlant
    from bench_sim.nonlinear import Plant

    for plant in (FourMassPlant(p), ThreeMassPlant(p), DetailedPlant(p)):
        assert isinstance(plant, Plant)
        plant.advance(2e-3, 0.5, 0.01, 100.0)
        state = plant.true_state()
        assert state["t_s"] == pytest.approx(2e-3)
        assert state["motor_torque_req_nm"] == 0.5 and state["rack_force_n"] == 100.0
        assert 0.0 < plant.motor_torque_nm < 0.5


def test_rack_load_without_the_tyre_model_is_the_external_force_alone(p) -> None:
    # tyre=False removes the tyre spring and damper from the rack equation, so the load on the
    # rack is rack_force_n only; reporting c_tyre x + b_tyre v here (as before) was a force that
    # does not act, sent on CAN as EPS_RackForce and logged in /sim/state.
    rack_mass_kg = {FourMassPlant: p.m_rac_kg,  # the three-mass rack carries the ball nut
                    ThreeMassPlant: p.m_rac_kg + p.j_bnu_kgm2 * p.i_bsd_rad_per_m**2}
    for cls in (FourMassPlant, ThreeMassPlant):
        plant = cls(p, tyre=False)
        for _ in range(50):
            plant.advance(1e-3, 1.0, 0.0, 300.0)
        assert abs(plant.rack_position_m) > 1e-4  # the rack has moved: a tyre would load it
        assert plant.rack_load_force_n == 300.0
        assert plant.true_state()["rack_load_force_n"] == 300.0
        # the rack equation really has no tyre: its acceleration row has no c_tyre term
        m = plant.model
        row = m.state_names.index("rack_velocity_mps")
        col = m.state_names.index("rack_position_m")
        with_tyre = cls(p, tyre=True).model
        assert (m.A[row, col] - with_tyre.A[row, col]) * rack_mass_kg[cls] == pytest.approx(
            p.c_tyre_n_per_m, rel=1e-12)


def test_work_of_the_inputs_is_stored_or_dissipated_with_friction_on(p) -> None:
    # Energy balance over 0.5 s of sine inputs, every friction on: motor work (actual torque
    # after the PT1 times rotor speed) minus the external rack force's work equals the change
    # of kinetic + spring energy plus what the dampers (v' D v, arm, tyre) and the four tanh
    # frictions (F tanh(2 v / v96) v, each on its own coordinate) dissipated. Powers are
    # written out here from the paper's elements, not taken from the model's matrices.
    plant = FourMassPlant(p)
    ip, ib, ie = p.i_pin_rad_per_m, p.i_bsd_rad_per_m, p.i_bel
    fric = [(p.fric_swh_nm, p.v96_swh_radps), (p.fric_rac_n, p.v96_rac_mps),
            (p.fric_bnu_nm, p.v96_bnu_radps), (p.fric_rot_nm, p.v96_rot_radps)]

    def powers(x: np.ndarray, rack_force_n: float) -> tuple[float, float]:
        ws, vr, wb, wm = x[4:8]
        p_in = x[8] * wm - rack_force_n * vr
        p_damp = (p.b_tse_nms_per_rad * (ws - ip * vr) ** 2
                  + p.b_bsd_ns_per_m * (vr - wb / ib) ** 2
                  + p.b_bel_nms_per_rad * (wb - wm / ie) ** 2
                  + (p.b_swh_nms_per_rad + p.b_arm_nms_per_rad) * ws**2
                  + (p.b_rac_ns_per_m + p.b_tyre_ns_per_m) * vr**2
                  + p.b_bnu_nms_per_rad * wb**2 + p.b_rot_nms_per_rad * wm**2)
        p_fric = sum(f * math.tanh(2.0 * v / v96) * v
                     for (f, v96), v in zip(fric, (ws, vr, wb, wm), strict=True))
        return p_in, p_damp + p_fric

    dt, phi_drv = 1e-4, 0.05
    e0 = mechanical_energy_j(p, plant.x, driver_angle_rad=phi_drv)
    work = dissipated = friction_work = 0.0
    for n in range(5000):
        t = n * dt
        tm = 1.0 * math.sin(2 * math.pi * 2.0 * t) + 0.3
        fr = 300.0 * math.sin(2 * math.pi * 1.3 * t)
        a = powers(plant.x, fr)
        plant.advance(dt, tm, phi_drv, fr)
        b = powers(plant.x, fr)
        work += 0.5 * dt * (a[0] + b[0])
        dissipated += 0.5 * dt * (a[1] + b[1])
        friction_work += 0.5 * dt * sum(f * math.tanh(2 * v / v96) * v for (f, v96), v in
                                        zip(fric, plant.x[4:8], strict=True))
    delta_e = mechanical_energy_j(p, plant.x, driver_angle_rad=phi_drv) - e0
    assert friction_work > 1.0  # friction does matter in this run (about 9 J of 53 J)
    # trapezoid rule on 0.1 ms samples: 1e-5 relative is far above its error (about 1e-6)
    assert work - delta_e - dissipated == pytest.approx(0.0, abs=1e-5 * work)


@pytest.mark.parametrize(("model", "key", "value", "words"), [
    ("nonlinear", "v96_rac_mps", 1e-7, "a mode too fast for the step the command-line tools "
                                       "use (a stiffness, a friction slope fric_* / v96_*, or "
                                       "tau_motor_s)"),
    ("nonlinear", "tau_motor_s", 1e-7, "a mode too fast for the step the command-line tools "
                                       "use (a stiffness, a friction slope fric_* / v96_*, or "
                                       "tau_motor_s)"),
    ("detailed", "c_bsd_n_per_m", 1.3e11, "a mode too fast for the step the command-line "
                                          "tools use (default 5e-05 s: a stiffness, or "
                                          "tau_motor_s)"),
    ("detailed", "tau_motor_s", 1e-7, "a mode too fast for the step the command-line tools use "
                                      "(default 5e-05 s: a stiffness, or tau_motor_s)"),
])
def test_a_parameter_set_too_stiff_for_the_step_is_named_in_a_cli_line(
        tmp_path, capsys, model: str, key: str, value: float, words: str) -> None:
    # eps-sim run has no integrator or step option, and the line told its user to pass
    # integrator='sdirk2' without naming the parameter set
    from bench_sim.cli import main as sim_main
    from bench_sim.params import DEFAULT_PARAMS_PATH

    lines = DEFAULT_PARAMS_PATH.read_text().splitlines()
    text = "\n".join(f"{key} = {value!r}" if line.startswith(f"{key} ") else
                     'name = "too_sharp"' if line.startswith("name =") else line
                     for line in lines)
    path = tmp_path / "sharp.toml"
    path.write_text(text + "\n")
    assert sim_main(["run", "-i", "virtual", "-c", "h43-stiff", "--lockstep", "--model", model,
                     "--duration", "0.01", "--params", str(path)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: parameter set 'too_sharp': ") and words in err
    assert "\n" not in err


def test_the_three_mass_rack_slides_against_rack_and_ball_nut_friction(p) -> None:
    """Merged rack sliding at many v96: its friction is -(F_rac + i_bsd F_bnu) (ball-nut
    torque on a rigid screw acts on the rack as i_bsd newtons per Nm), against the motion."""
    plant = ThreeMassPlant(p, driver=False, tyre=False)
    for _ in range(50):
        plant.advance(1e-3, 0.0, 0.0, -3000.0)    # pushes the rack towards +x
    v = plant.true_state()["rack_velocity_mps"]
    assert v > 20.0 * p.v96_rac_mps
    expected = -(p.fric_rac_n + p.i_bsd_rad_per_m * p.fric_bnu_nm)
    assert plant.friction_forces()["rack_friction_n"] == pytest.approx(expected, rel=1e-6)


def test_rk4_is_refused_when_the_motor_lag_gives_growth_just_above_one(p) -> None:
    """h / tau = 3 on the negative real axis: |R(-3)| = 1 - 3 + 4.5 - 4.5 + 3.375 = 1.375."""
    from eps_rt.errors import ModelError

    with pytest.raises(ModelError, match=r"growth 1\.375 per step"):
        FourMassPlant(dataclasses.replace(p, tau_motor_s=1e-4 / 3.0))


def test_advancing_by_no_time_or_negative_time_changes_nothing(p) -> None:
    plant = FourMassPlant(p)
    plant.advance(1e-3, 1.0, 0.0, 0.0)
    before = plant.true_state()
    plant.advance(-1e-3, 5.0, 0.3, 100.0)
    plant.advance(0.0, 5.0, 0.3, 100.0)
    assert plant.true_state() == before


def test_batch_rows_take_their_driver_angle_and_rack_force(p) -> None:
    """As test_batch_rows_equal_single_plants, with each row's own driver angle and rack
    force (that test drove the motor only)."""
    sets = [p, scale_friction(p, 0.5)]
    batch = FourMassBatch(sets)
    singles = [FourMassPlant(q) for q in sets]
    angle, force = np.array([0.1, -0.2]), np.array([300.0, -150.0])
    for _ in range(100):
        batch.advance(1e-3, np.zeros(2), angle, force)
        for plant, a, f in zip(singles, angle, force, strict=True):
            plant.advance(1e-3, 0.0, a, f)
    for r, plant in enumerate(singles):
        assert abs(plant.steering_angle_rad) > 1e-3
        assert np.abs(batch.x[r] - plant.x).max() <= 1e-12 * np.abs(plant.x).max()
