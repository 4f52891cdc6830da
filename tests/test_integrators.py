"""Tests of the fixed-step integrators (bench_sim.integrators) and the plants' documented step."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import scipy.linalg

from bench_sim import integrators
from bench_sim.energy import mechanical_energy_j
from bench_sim.linear import four_mass_model
from bench_sim.nonlinear import FourMassPlant
from bench_sim.params import load_params, scale_friction
from eps_rt.errors import ModelError


@pytest.fixture(scope="module")
def p():
    return load_params()


def _empty_friction(n: int):
    return (np.zeros((n, 0)), np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0))


def _oscillator_error(method, h: float) -> float:
    # undamped oscillator at 50 Hz, integrated over 0.1 s
    w = 2 * math.pi * 50.0
    A = np.array([[0.0, 1.0], [-w * w, 0.0]])
    G, idx, amp, k = _empty_friction(2)
    x = np.array([1.0, 0.0])
    n = round(0.1 / h)
    method(x, A, np.zeros(2), G, idx, amp, k, h, n)
    exact = scipy.linalg.expm(A * 0.1) @ np.array([1.0, 0.0])
    return float(np.abs(x - exact).max())


def test_rk4_is_fourth_order_and_sdirk2_second_order() -> None:
    e1 = _oscillator_error(integrators.rk4_lin_tanh, 2e-4)
    e2 = _oscillator_error(integrators.rk4_lin_tanh, 1e-4)
    assert math.log2(e1 / e2) == pytest.approx(4.0, abs=0.3)
    s1 = _oscillator_error(integrators.sdirk2_lin_tanh, 2e-4)
    s2 = _oscillator_error(integrators.sdirk2_lin_tanh, 1e-4)
    assert math.log2(s1 / s2) == pytest.approx(2.0, abs=0.2)


def test_sdirk2_step_has_the_l_stable_amplification_factor() -> None:
    # one step of x' = lam x must give R(z) = (1 + (1 - 2 g) z) / (1 - g z)^2, z = h lam
    g = integrators.SDIRK2_GAMMA
    G, idx, amp, k = _empty_friction(1)
    for z in (-0.1, -2.0, -50.0, -1e6):
        x = np.array([1.0])
        integrators.sdirk2_lin_tanh(x, np.array([[z / 1e-4]]), np.zeros(1), G, idx, amp, k,
                                    1e-4, 1)
        assert x[0] == pytest.approx((1 + (1 - 2 * g) * z) / (1 - g * z) ** 2, rel=1e-9)
    # L-stability: the factor goes to 0 for z -> -inf (stiff modes are damped, not kept)
    assert abs((1 + (1 - 2 * g) * -1e6) / (1 + g * 1e6) ** 2) < 1e-5


def test_rk4_conserves_energy_without_damping_to_its_theoretical_bound(p) -> None:
    # all damping and friction off: RK4's amplification |R(i w h)|^2 = 1 - (w h)^6 / 72 + ...
    # loses at most N (w_max h)^6 / 72 of the energy in N steps, w_max the 81 Hz mode.
    zero_b = {f.name: 0.0 for f in dataclasses.fields(p) if f.name.startswith("b_")}
    q = dataclasses.replace(scale_friction(p, 0.0), **zero_b)
    plant = FourMassPlant(q, friction=False)
    plant.x[:8] = [0.05, 2e-4, 0.1, 0.4, 1.0, 0.01, 5.0, 20.0]
    e0 = mechanical_energy_j(q, plant.x)
    for _ in range(2000):
        plant.advance(1e-3, 0.0, 0.0, 0.0)
    e1 = mechanical_energy_j(q, plant.x)
    w_max_h = 2 * math.pi * 81.5 * plant.dt_s
    bound = 20000 * w_max_h**6 / 72
    assert e1 <= e0
    assert (e0 - e1) / e0 <= bound
    assert bound < 1e-5  # the stated tolerance: 1e-5 of the energy over 2 s at 0.1 ms


def _run(plant, seconds: float = 0.5) -> np.ndarray:
    out = []
    for k in range(round(seconds * 1000)):
        plant.advance(1e-3, 2.0 * math.sin(2 * math.pi * 3.0 * k * 1e-3), 0.0,
                      300.0 if k > 250 else 0.0)
        out.append(plant.torque_nm)
    return np.array(out)


def test_default_step_is_accurate_against_a_fine_reference(p) -> None:
    # RK4 at the documented 0.1 ms against RK4 at 5 us, friction on, v96 = 1 mm/s
    coarse = _run(FourMassPlant(p))
    fine = _run(FourMassPlant(p, dt_s=5e-6))
    assert np.abs(coarse - fine).max() < 1e-3  # Nm, a fiftieth of the 0.05 Nm settling band


def _v96_scaled(p, factor: float):
    return dataclasses.replace(p, v96_rac_mps=p.v96_rac_mps * factor,
                               v96_swh_radps=p.v96_swh_radps * factor,
                               v96_bnu_radps=p.v96_bnu_radps * factor,
                               v96_rot_radps=p.v96_rot_radps * factor)


def test_small_v96_needs_sdirk2_which_stays_accurate_at_0_1_ms(p) -> None:
    q = _v96_scaled(p, 0.1)  # v96 = 0.1 mm/s
    with pytest.raises(ModelError, match="unstable"):
        FourMassPlant(q, integrator="rk4", dt_s=1e-4)
    coarse = _run(FourMassPlant(q, integrator="sdirk2", dt_s=1e-4))
    fine = _run(FourMassPlant(q, integrator="rk4", dt_s=5e-6))
    assert np.abs(coarse - fine).max() < 5e-3  # Nm, a tenth of the 0.05 Nm settling band


def test_stiffness_ratio_matches_the_friction_damper_estimate(p) -> None:
    m = four_mass_model(p, driver=False, tyre=False)
    G = m.B[:, [m.input_index("d_rac_n")]]
    idx = np.array([m.state_names.index("rack_velocity_mps")], dtype=np.int64)
    amp, k = np.array([p.fric_rac_n]), np.array([2.0 / p.v96_rac_mps])
    ratio = integrators.rk4_stiffness_ratio(np.zeros_like(m.A), G, idx, amp, k, 1e-4)
    assert ratio == pytest.approx(1e-4 * 2 * p.fric_rac_n / p.v96_rac_mps / p.m_rac_kg,
                                  rel=1e-9)


def test_bad_step_and_integrator_are_refused(p) -> None:
    with pytest.raises(ModelError, match="dt_s"):
        FourMassPlant(p, dt_s=0.0)
    with pytest.raises(ModelError, match="integrator"):
        FourMassPlant(p, integrator="euler")


def test_rk4_growth_factor_is_the_true_per_step_growth_where_h_lambda_alone_misleads() -> None:
    # RK4's stability region is not a half-disc: at 123 degrees its boundary is at
    # |h lambda| = 2.62, inside the real-axis limit 2.785. A damped mode there with
    # |h lambda| = 2.70 passes a |h lambda| bound yet grows 11 % per step; the guard must
    # use |R(h lambda)|. (The other way round, a lightly damped mode at |h lambda| = 2.80,
    # near the imaginary axis where the boundary is at 2 sqrt 2, was refused though stable.)
    # Scaled-rotation A is normal, so one step scales |x| by exactly |R|.
    h = 1e-4
    G, idx, amp, k = _empty_friction(2)
    for angle_deg, radius, grows in ((123.0, 2.70, True), (180.0, 2.70, False),
                                     (91.0, 2.80, False)):
        z = radius * complex(math.cos(math.radians(angle_deg)), math.sin(math.radians(angle_deg)))
        lam = z / h
        A = np.array([[lam.real, lam.imag], [-lam.imag, lam.real]])
        ratio = integrators.rk4_stiffness_ratio(A, G, idx, amp, k, h)
        assert ratio == pytest.approx(radius, rel=1e-12)
        growth = integrators.rk4_growth_factor(A, G, idx, amp, k, h)
        x = np.array([1.0, 0.0])
        integrators.rk4_lin_tanh(x, A, np.zeros(2), G, idx, amp, k, h, 1)
        assert growth == pytest.approx(float(np.linalg.norm(x)), rel=1e-12)
        assert (growth > 1.0) is grows
    # the boundary radius along 123 degrees, found from R itself (bisection)
    lo, hi = 1.0, 3.0
    direction = complex(math.cos(math.radians(123.0)), math.sin(math.radians(123.0)))
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if integrators.rk4_amplification(mid * direction) <= 1.0 else (lo, mid)
    assert lo == pytest.approx(2.616, abs=2e-3)


def test_default_plants_pass_the_rk4_guard_with_margin(p) -> None:
    plant = FourMassPlant(p)
    growth = integrators.rk4_growth_factor(plant._A, plant._G, plant._vel_idx, plant._amp,
                                           plant._kslope, plant.dt_s)
    assert growth < 1.0


_PURE_PYTHON_RUN = """
import json, math, sys
from bench_sim.params import load_params
from bench_sim.nonlinear import FourMassPlant
from bench_sim.detailed import DetailedPlant
p = load_params()
out = {}
for name, plant in (("rk4", FourMassPlant(p)), ("sdirk2", FourMassPlant(p, integrator="sdirk2")),
                    ("detailed", DetailedPlant(p))):
    for k in range(40):
        plant.advance(1e-3, 2.0 * math.sin(2 * math.pi * 5.0 * k * 1e-3), 0.01, 100.0)
    out[name] = [float(v) for v in plant.x]
from bench_sim import detailed, integrators
out["compiled"] = [hasattr(integrators.rk4_lin_tanh, "py_func"),
                   hasattr(detailed._rk4_detailed, "py_func")]
json.dump(out, sys.stdout)
"""


def test_numba_kernels_equal_the_pure_python_path() -> None:
    # The same run with NUMBA_DISABLE_JIT=1 (every kernel as plain Python, float semantics
    # of CPython) and compiled: a typing or fastmath-like difference of the compiled kernels
    # would show here. 40 ms of a 5 Hz sine with friction on, every effect of the detailed one.
    import json
    import os
    import subprocess
    import sys

    runs = {}
    for jit in ("0", "1"):
        env = {**os.environ, "NUMBA_DISABLE_JIT": jit}
        done = subprocess.run([sys.executable, "-c", _PURE_PYTHON_RUN], env=env, check=True,
                              capture_output=True, text=True, timeout=300)
        runs[jit] = json.loads(done.stdout)
    assert runs["0"]["compiled"] == [True, True] and runs["1"]["compiled"] == [False, False]
    for name in ("rk4", "sdirk2", "detailed"):
        compiled, pure = np.array(runs["0"][name]), np.array(runs["1"][name])
        assert np.abs(compiled).max() > 0.0
        assert np.abs(compiled - pure).max() <= 1e-12 * np.abs(pure).max(), name


def test_substeps_forgives_rounding_but_not_a_longer_period() -> None:
    """ceil(period / dt) less a relative 1e-9: 1 ms a hair long (rounding) is 10 steps of
    0.1 ms, 1 ms and a millionth is 11, and no period gets fewer than one step."""
    assert integrators.substeps(1e-3 * (1.0 + 1e-12), 1e-4) == 10
    assert integrators.substeps(1e-3 * (1.0 + 1e-6), 1e-4) == 11
    assert integrators.substeps(1e-3, 1e-4) == 10
    assert integrators.substeps(1e-6, 1e-4) == 1


@pytest.mark.parametrize("dt_s", [math.inf, math.nan, 0.0, -1e-4])
def test_a_plant_step_that_is_not_positive_and_finite_is_refused(dt_s: float) -> None:
    with pytest.raises(ModelError, match="plant step dt_s must be positive"):
        integrators.plant_step_s(dt_s, 1e-4)


def test_only_states_below_1e_200_are_flushed_to_zero() -> None:
    """x' = -x from 1e-150 (tiny, but a number) and from 1e-250 (subnormal territory)."""
    A, c = np.array([[-1.0]]), np.zeros(1)
    G, vel_idx, amp, kslope = _empty_friction(1)
    for x0, expected in ((1e-150, 1e-150 * math.exp(-1e-4)), (1e-250, 0.0)):
        x = np.array([x0])
        integrators.rk4_lin_tanh(x, A, c, G, vel_idx, amp, kslope, 1e-4, 1)
        assert x[0] == pytest.approx(expected, rel=1e-12, abs=0.0)


def test_an_sdirk2_step_through_stiff_friction_solves_its_stage_equations() -> None:
    """A mass under 0.3 N against F = 1 N of friction with a steep slope (F k h g = 5.9):
    the step must equal the stage equations solved independently (brentq to 1e-15), which
    simplified Newton only reaches with the friction term in its Jacobian."""
    import scipy.optimize

    F, k, h, c0 = 1.0, 2e5, 1e-4, 0.3
    g = integrators.SDIRK2_GAMMA

    def f(v: float) -> float:
        return c0 - F * math.tanh(k * v)
    x1 = scipy.optimize.brentq(lambda v: v - h * g * f(v), -1.0, 1.0, xtol=1e-18)
    base = h * (1.0 - g) * f(x1)
    x2 = scipy.optimize.brentq(lambda v: v - base - h * g * f(v), -1.0, 1.0, xtol=1e-18)
    x = np.zeros(1)
    integrators.sdirk2_lin_tanh(x, np.zeros((1, 1)), np.array([c0]), np.ones((1, 1)),
                                np.zeros(1, dtype=np.int64), np.array([F]), np.array([k]), h, 1)
    assert x2 > 0.0
    assert x[0] == pytest.approx(x2, rel=1e-8)
