"""Design toolchain: weights, H-infinity bisection, reduction, discretisation, build errors."""

import math
import subprocess
import sys
import tomllib

import control as ct
import numpy as np
import pytest

from bench_sim.params import load_params
from controllers.build import DEFAULT_DESIGN, build_one, load_design
from controllers.hinf import _try, lower_lft, synthesize
from controllers.plants import modified_plant, reference_model, stuck_combinations, stuck_params
from controllers.reduction import discretise, reduce
from controllers.weights import weight
from eps_rt.errors import DesignError


def gain(tf, f_hz: float) -> float:
    return float(abs(tf(2j * math.pi * f_hz)))


def test_lowpass_weight_has_its_dc_and_high_frequency_bounds_at_every_order() -> None:
    for order in (1, 2, 3):
        w = weight({"kind": "lowpass", "m": 2.0, "a": 1e-3, "f_hz": 10.0, "order": order}, "t")
        assert gain(w, 1e-5) == pytest.approx(1e3, rel=1e-3)
        assert gain(w, 1e6) == pytest.approx(0.5, rel=1e-3)
    # steeper in between: at 1 Hz the order-2 weight is larger than the order-1 one
    w1 = weight({"kind": "lowpass", "m": 2.0, "a": 1e-3, "f_hz": 10.0}, "t")
    w2 = weight({"kind": "lowpass", "m": 2.0, "a": 1e-3, "f_hz": 10.0, "order": 2}, "t")
    assert gain(w2, 1.0) > gain(w1, 1.0)


def test_highpass_pt1_constant_and_bad_tables() -> None:
    w = weight({"kind": "highpass", "m": 2.0, "a": 0.1, "f_hz": 50.0}, "t")
    assert gain(w, 1e-4) == pytest.approx(0.5, rel=1e-3)
    assert gain(w, 1e7) == pytest.approx(10.0, rel=1e-3)
    p = weight({"kind": "pt1", "gain": 200.0, "f_hz": 10.0}, "t")
    assert gain(p, 10.0) == pytest.approx(200.0 / math.sqrt(2.0), rel=1e-6)
    with pytest.raises(DesignError, match=r"w_s.*'kind'"):
        weight({"kind": "bandpass"}, "design.toml [x.w_s]")
    with pytest.raises(DesignError, match="'f_hz' must be > 0"):
        weight({"kind": "pt1", "gain": 1.0, "f_hz": -1.0}, "t")
    with pytest.raises(DesignError, match="a < 1/m"):
        weight({"kind": "lowpass", "m": 2.0, "a": 0.9, "f_hz": 1.0}, "t")


def test_pt2_weight_and_the_reference_model_with_its_delay() -> None:
    t = weight({"kind": "pt2", "f_hz": 40.0, "zeta": 0.5}, "t")
    assert gain(t, 1e-3) == pytest.approx(1.0, rel=1e-6)
    assert gain(t, 40.0) == pytest.approx(1.0 / (2 * 0.5), rel=1e-6)  # 1/(2 zeta) at f0
    m = reference_model({"kind": "pt2", "f_hz": 40.0, "zeta": 0.5, "delay_s": 0.0015},
                        "t", "r", "ri")
    w = 2 * math.pi * 1.0
    resp = complex(np.squeeze(m(1j * w)))
    # at 1 Hz: the Pade delay's phase (about -w tau) plus the pt2's (about -2 zeta w / w0)
    assert abs(resp) == pytest.approx(1.0, abs=1e-3)
    assert -np.angle(resp) == pytest.approx(w * 0.0015 + 2 * 0.5 * w / (2 * math.pi * 40.0),
                                            rel=0.02)


def test_model_matching_plant_weights_the_error_against_the_ideal_response() -> None:
    doc = load_design()
    section = dict(doc["hinf_modified"])
    section["t_ideal"] = {"kind": "pt2", "f_hz": 50.0, "zeta": 0.7}
    P = modified_plant(load_params(), section, "t")
    # inputs (r, d1, d2, d3, n1, n2, u), outputs (z1, z2, z3, r, ym1, ym2); with u = 0 the
    # torque does not depend on r, so r -> z1 is W_S T_ideal and r -> r is 1
    f = 5.0
    H = np.asarray(P(2j * math.pi * f))
    ws = gain(weight(section["w_s"], "w_s"), f)
    ti = gain(weight(section["t_ideal"], "t"), f)
    assert abs(H[0, 0]) == pytest.approx(ws * ti, rel=1e-6)
    assert abs(H[3, 0]) == pytest.approx(1.0, rel=1e-9)


def mixed_sensitivity_plant() -> ct.StateSpace:
    """S/KS on G = 1/(s + 1): z1 = W_S (r - G u), z2 = 0.1 u, y = r - G u."""
    s = ct.tf("s")
    g = ct.ss(1 / (s + 1), inputs="u", outputs="y")
    ws = ct.ss((s / 2 + 10) / (s + 0.01), inputs="e", outputs="z1")
    err = ct.summing_junction(["r", "-y"], "e")
    wk = ct.ss([], [], [], [[0.1]], inputs="u", outputs="z2")
    return ct.interconnect([g, ws, err, wk], inplist=["r", "u"], outlist=["z1", "z2", "e"])


def test_gamma_bisection_finds_the_boundary_and_a_stabilising_controller() -> None:
    P = mixed_sensitivity_plant()
    res = synthesize(P, 1, 1, gamma_factor=1.2, rel_tol=1e-3)
    assert res.gamma == pytest.approx(1.2 * res.gamma_min)
    # just below the accepted gamma no admissible controller exists
    assert _try(P, 1, 1, 0.99 * res.gamma_min) is None
    Acl = lower_lft(P, res.K, 1, 1)[0]
    assert np.max(np.linalg.eigvals(Acl).real) < 0.0
    # the closed loop meets the gamma it was designed for
    assert res.closed_loop_norm <= res.gamma * 1.001


def test_gamma_search_tries_gamma_max_itself() -> None:
    # the S/KS problem above with every z scaled by 20: gamma_min = 20 x 1.066 = 21.3. The
    # search went 1, 10, 100 and, 100 being above gamma_max = 50, declared the weights
    # infeasible without ever trying a gamma between 10 and 50
    P = mixed_sensitivity_plant()
    P20 = ct.ss(P.A, P.B, np.vstack([20.0 * P.C[:2], P.C[2:]]),
                np.vstack([20.0 * P.D[:2], P.D[2:]]))
    res = synthesize(P20, 1, 1, gamma_factor=1.2, gamma_max=50.0, rel_tol=1e-3)
    assert res.gamma_min == pytest.approx(20.0 * synthesize(P, 1, 1, rel_tol=1e-3).gamma_min,
                                          rel=3e-3)
    with pytest.raises(DesignError, match=r"infeasible weights: .* up to 20 "):
        synthesize(P20, 1, 1, gamma_max=20.0)


def test_balanced_truncation_keeps_slow_poles_and_drops_weak_fast_states() -> None:
    # slow pole at -0.1, strong mode at -100, a barely visible mode at -2000
    A = np.diag([-0.1, -100.0, -2000.0])
    B = np.array([[1.0, 0.0, 0.0], [100.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    C = np.array([[1.0, 1.0, 1e-3]])
    K = ct.ss(A, B, C, np.zeros((1, 3)))
    Kr = reduce(K, 2, np.ones(3), slow_radps=1.0)
    poles = np.sort(np.linalg.eigvals(Kr.A).real)
    assert Kr.nstates == 2
    assert poles[-1] == pytest.approx(-0.1, rel=1e-6)
    assert gain(ct.ss(Kr.A, Kr.B[:, :1], Kr.C, Kr.D[:, :1]), 1.0) == pytest.approx(
        gain(ct.ss(A, B[:, :1], C, np.zeros((1, 1))), 1.0), rel=1e-3)
    with pytest.raises(DesignError, match="slow"):
        reduce(ct.ss(np.diag([-0.1, -0.2, -50.0]), np.ones((3, 3)), np.ones((1, 3)),
                     np.zeros((1, 3))), 1, np.ones(3), slow_radps=1.0)


def test_a_stable_controllers_weakly_coupled_slow_pole_is_kept_exactly() -> None:
    # A stable controller (as the H-infinity ones: their near-integrator is at -w_b A < 0)
    # with coupled states: a slow pole at -0.1 that the input barely reaches, and five fast
    # ones. Plain balanced truncation drops the slow pole (small Hankel singular value) or
    # moves it; the split at -slow_radps must keep it, exactly, at every order.
    rng = np.random.default_rng(3)
    T = rng.normal(size=(6, 6))
    Ti = np.linalg.inv(T)
    A = T @ np.diag([-0.1, -30.0, -80.0, -150.0, -400.0, -900.0]) @ Ti
    B = T @ np.vstack([[1e-3, 0.0, 0.0], 10.0 * rng.normal(size=(5, 3))])
    C = rng.normal(size=(1, 6)) @ Ti
    K = ct.ss(A, B, C, np.zeros((1, 3)))
    for order in (1, 2, 3, 4):
        Kr = reduce(K, order, np.ones(3), slow_radps=1.0)
        poles = np.linalg.eigvals(Kr.A)
        assert Kr.nstates == order
        assert np.min(np.abs(poles + 0.1)) < 1e-9, (order, poles)
    # order 1 keeps just the slow part: its residue equals the original slow mode's
    Kr1 = reduce(K, 1, np.ones(3), slow_radps=1.0)
    residue = float((C @ T)[0, 0] * (Ti @ B)[0, 0])
    assert float(Kr1.C[0, 0] * Kr1.B[0, 0]) == pytest.approx(residue, rel=1e-6)


def test_tustin_prewarp_matches_the_continuous_response_at_the_prewarp_frequency() -> None:
    s = ct.tf("s")
    k = ct.ss(ct.tf(2 * math.pi * 80 / (s + 2 * math.pi * 80)))
    kd = discretise(k, 1e-3, 80.0)
    w = 2 * math.pi * 80.0
    assert complex(kd(np.exp(1j * w * 1e-3))) == pytest.approx(complex(k(1j * w)), abs=1e-9)
    with pytest.raises(DesignError, match="prewarp"):
        discretise(k, 1e-3, 600.0)


def test_stuck_linearisation_adds_the_tanh_slope_as_damping() -> None:
    p = load_params()
    q = stuck_params(p, ("rac",))
    assert q.b_rac_ns_per_m == pytest.approx(p.b_rac_ns_per_m + 2 * p.fric_rac_n / p.v96_rac_mps)
    assert q.b_swh_nms_per_rad == p.b_swh_nms_per_rad
    assert len(stuck_combinations()) == 16 and stuck_combinations()[0] == ()


def test_design_file_has_a_table_per_controller() -> None:
    doc = load_design()
    for name in ("hinf_modified", "hinf_sksT", "pid", "cascade", "lqg"):
        assert doc[name]["method"] == name
    with open(DEFAULT_DESIGN, "rb") as fh:
        assert tomllib.load(fh)["loop"]["dt_s"] == 0.001


def test_infeasible_weights_give_one_line_and_no_artifact(tmp_path) -> None:
    # |S| <= 1e-3 up to high frequency: impossible with a strictly proper plant
    lines = DEFAULT_DESIGN.read_text().splitlines()
    start = lines.index("[hinf_modified]")
    k = next(i for i in range(start, len(lines)) if lines[i].startswith("w_s = "))
    lines[k] = 'w_s = { kind = "lowpass", m = 1.0e-3, a = 1.0e-4, f_hz = 10.0 }'
    design = tmp_path / "design.toml"
    design.write_text("\n".join(lines))
    assert tomllib.loads(design.read_text())["hinf_modified"]["w_s"]["m"] == 1e-3
    out = subprocess.run([sys.executable, "-m", "controllers.cli", "build", "hinf_modified",
                          "--design", str(design), "--out", str(tmp_path / "art")],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 1
    assert "error: hinf_modified: infeasible weights" in out.stderr
    assert "Traceback" not in out.stderr
    assert not list((tmp_path / "art").glob("*.json"))


def test_an_unstable_full_order_controller_is_named_as_such_not_as_an_unstable_loop() -> None:
    # |S| <= 1/1.01 up to 2 kHz: SB10FD finds a loop-stabilising controller (gamma about
    # 100) that is itself unstable (poles near +94 rad/s); the sampled loop is stable
    doc = load_design()
    doc["hinf_modified"] = dict(doc["hinf_modified"],
                                w_s={"kind": "lowpass", "m": 1.01, "a": 1e-3, "f_hz": 2000.0})
    with pytest.raises(DesignError) as info:
        build_one("hinf_modified", doc, load_params(), nonlinear_plant=None)
    text = str(info.value)
    assert "\n" not in text
    assert "full-order discrete controller is unstable" in text
    z_max = float(text.split("controller |z|max = ")[1].split(",")[0])
    assert z_max > 1.0


def test_a_reduction_limit_that_nothing_passes_is_a_design_error() -> None:
    doc = load_design()
    doc["hinf_modified"] = dict(doc["hinf_modified"], min_order=1, max_order=2)
    with pytest.raises(DesignError, match=r"hinf_modified: no order in 1\.\.2 passes"):
        build_one("hinf_modified", doc, load_params(), nonlinear_plant=None)


def test_order_limits_beyond_the_full_order_or_not_integers_are_one_line_errors() -> None:
    # lqg's continuous controller has 11 states: min_order 12 left no order to try, and the
    # final message indexed the empty list (IndexError traceback from eps-design build)
    doc = load_design()
    p = load_params()
    for changes, pattern in (({"min_order": 12, "max_order": 12},
                              r"\[lqg\]: min_order 12 is above the order 11"),
                             ({"min_order": 6, "max_order": 5}, r"min_order 6 > max_order 5"),
                             ({"min_order": "4"}, r"'min_order' must be an integer >= 1"),
                             ({"max_order": 4.5}, r"'max_order' must be an integer >= 1")):
        doc["lqg"] = dict(load_design()["lqg"], **changes)
        with pytest.raises(DesignError, match=pattern):
            build_one("lqg", doc, p, nonlinear_plant=None)


def test_the_closing_line_names_the_files_written(tmp_path) -> None:
    out = subprocess.run([sys.executable, "-m", "controllers.cli", "build", "pid", "--out",
                          str(tmp_path / "art")], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0
    last = out.stderr.strip().splitlines()[-1]
    assert last.startswith(f"wrote 1 artifact(s) to {tmp_path / 'art'} in ")
    assert last.endswith(" s (pid.json)")


def test_unknown_controller_name_is_refused() -> None:
    out = subprocess.run([sys.executable, "-m", "controllers.cli", "build", "fuzzy"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 1 and "unknown controller 'fuzzy'" in out.stderr


@pytest.mark.slow
def test_build_rebuilds_the_compensated_twin_and_default_from_the_new_base(tmp_path) -> None:
    from controllers.build import build
    from eps_rt.artifact import load_artifact

    lines: list[str] = []
    written: list = []
    results, errors = build(["hinf_modified"], None, tmp_path, lines.append, written=written)
    assert not errors and [r.controller.name for r in results] == ["hinf_modified"]
    # every file written, for eps-design build's closing line (it said "wrote 1 artifact(s)")
    assert written == [tmp_path / "hinf_modified.json", tmp_path / "hinf_modified_fc.json",
                       tmp_path / "DEFAULT"]
    base = load_artifact(tmp_path / "hinf_modified.json")
    twin = load_artifact(tmp_path / "hinf_modified_fc.json")
    assert twin.design["friction_compensation_of"]["sha256"] == base.sha256
    assert twin.friction_compensation["kind"] == "coulomb_feedforward"
    # the twin is the base's feedback unchanged, with the reference prefilter of friction.toml
    # (if any) in front of its torque_ref_nm input
    n = base.order
    assert np.array_equal(twin.A[:n, :n], base.A) and np.array_equal(twin.C[:, :n], base.C)
    assert np.array_equal(twin.B[:n, 1:], base.B[:, 1:])
    assert np.array_equal(twin.D[:, 1:], base.D[:, 1:])
    assert not np.any(twin.A[n:, :n]) and not np.any(twin.B[n:, 1:])
    default = (tmp_path / "DEFAULT").read_text().strip()
    assert default in ("hinf_modified", "hinf_modified_fc")
    assert any(f"DEFAULT = {default}" in line for line in lines)


def test_the_friction_compensation_records_the_same_parameter_hash_as_the_artifact() -> None:
    from bench_sim.params import params_sha256
    from controllers.friction_design import design_friction_compensation, load_settings
    from eps_rt.artifact import load_artifact

    p = load_params()
    spec = design_friction_compensation(p, load_artifact("hinf_modified"), load_settings())
    assert spec["design"]["params_sha256"] == params_sha256(p)


@pytest.mark.parametrize(("table", "old", "new", "pattern"), [
    ("loop", "dt_s = 0.001", "# dt_s", r"\[loop\]: missing key 'dt_s'"),
    ("loop", "dt_s = 0.001", 'dt_s = "1ms"', r"\[loop\]: 'dt_s' must be a finite number"),
    ("loop", "dt_s = 0.001", "dt_s = 0.0", r"\[loop\]: 'dt_s' must be > 0"),
    ("reduction", "slow_hz = 0.5", 'slow_hz = "x"', r"\[reduction\]: 'slow_hz' must be a"),
])
def test_bad_loop_and_reduction_keys_are_one_line_errors(tmp_path, table, old, new,
                                                         pattern, design_with) -> None:
    # before: KeyError, ValueError or ZeroDivisionError tracebacks from build_one
    with pytest.raises(DesignError, match=pattern):
        load_design(design_with(table, old, new))


@pytest.mark.parametrize(("name", "old", "new", "pattern"), [
    ("lqg", 'model = "four_mass"', "", r"\[lqg\]: 'model' must be 'four_mass'"),
    ("lqg", "delay_s = 0.0015", 'delay_s = "x"', r"'delay_s' must be a finite number"),
    ("lqg", "pade_order = 1", 'pade_order = "x"', r"'pade_order' must be an integer"),
    ("hinf_sksT", "gamma_factor = 1.2", 'gamma_factor = "x"', r"'gamma_factor' must be a"),
    ("hinf_sksT", "w_s = ", "# w_s = ", r"\[hinf_sksT\]: 'w_s' must be a weight table"),
    ("hinf_sksT", "robust_stability = false", 'robust_stability = "no"',
     r"'robust_stability' must be true or false"),
    ("hinf_modified.w_d", "d_rac_n = {", "d_rac_n = 3 # {",
     r"w_d\.d_rac_n: must be a weight table"),
])
def test_bad_controller_keys_are_one_line_errors_before_any_synthesis(tmp_path, name, old, new,
                                                                      pattern, design_with) -> None:
    doc = load_design(design_with(name, old, new))
    with pytest.raises(DesignError, match=pattern):
        build_one(name.split(".")[0], doc, load_params(), nonlinear_plant=None)
