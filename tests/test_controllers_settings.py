"""The design file's keys: a misspelt table or key is refused, naming it, before any synthesis.

Before, a key that nothing reads was ignored and the build used its default: ``torque_limit =
2.0`` (for ``torque_limit_nm``) built a controller checked at 4 Nm and wrote the artifact.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import pytest

from bench_sim.params import load_params
from controllers import settings
from controllers.build import build_one, load_design
from controllers.cli import main as design_main
from eps_rt.errors import DesignError


def test_every_key_of_the_shipped_design_file_is_one_the_build_reads() -> None:
    doc = load_design()
    for name in settings.CONTROLLER_TABLES:
        settings.check_section(doc[name], name)
        assert set(doc[name]) <= set(settings.SECTION_KEYS[doc[name]["method"]])


def test_a_misspelt_loop_key_stops_the_build_before_anything_is_written(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], design_with) -> None:
    design = design_with("loop", "torque_limit_nm = 4.0", "torque_limit = 2.0")
    assert tomllib.loads(design.read_text())["loop"]["torque_limit"] == 2.0
    out = tmp_path / "art"
    assert design_main(["build", "pid", "--design", str(design), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert err.strip() == (f"error: design file '{design}' [loop]: unknown key 'torque_limit' "
                           f"(known: dt_s, torque_limit_nm, rate_limit_nm_per_s)")
    assert not out.exists()


@pytest.mark.parametrize(("table", "old", "new", "line"), [
    ("reduction", "velocity_scale_radps = 15.0", "velocity_scale = 15.0",
     " [reduction]: unknown key 'velocity_scale' (known: velocity_scale_radps, slow_hz, "
     "prewarp_hz)"),
    ("acceptance", "robust_stability = true", "robust_stabilty = true",
     " [acceptance]: unknown key 'robust_stabilty' (known: robust_stability)"),
    ("plant", 'params = ""', 'param = ""', " [plant]: unknown key 'param' (known: params)"),
    ("pid", "[pid]", "[pid_fast]", ": unknown table 'pid_fast' (known: loop, plant, acceptance, "
     "reduction, hinf_modified, hinf_sksT, pid, cascade, lqg)"),
])
def test_misspelt_shared_tables_and_keys_are_refused_on_loading(tmp_path: Path, table: str,
                                                                old: str, new: str,
                                                                line: str, design_with) -> None:
    design = design_with(table, old, new)
    with pytest.raises(DesignError) as info:
        load_design(design)
    assert str(info.value) == f"design file '{design}'{line}"


@pytest.mark.parametrize(("name", "old", "new", "line"), [
    # the three misspellings a retune makes: a gamma setting, an order bound, a weight
    ("hinf_modified", "gamma_factor = 1.2", "gamma_factr = 1.2",
     "[hinf_modified] (method hinf_modified): unknown key 'gamma_factr'"),
    ("hinf_sksT", "min_order = 3", "min_ordr = 3",
     "[hinf_sksT] (method hinf_sksT): unknown key 'min_ordr'"),
    ("hinf_modified", "w_n1 = {", "w_n = {",
     "[hinf_modified] (method hinf_modified): unknown key 'w_n'"),
    ("hinf_modified.w_d", "d_rot_nm = {", "d_rotor_nm = {",
     "[hinf_modified].w_d: unknown disturbance 'd_rotor_nm' (known: d_swh_nm, d_rac_n, "
     "d_rot_nm)"),
    # a key of another method is never read by this one
    ("pid", "kd = 0.002", "kd_velocity = 0.002",
     "[pid] (method pid): unknown key 'kd_velocity'"),
    ("lqg", "r_u = 1.0", "r_u = 1.0\ngamma_factor = 1.2",
     "[lqg] (method lqg): unknown key 'gamma_factor'"),
])
def test_a_misspelt_controller_key_is_refused_before_any_synthesis(tmp_path: Path, name: str,
                                                                  old: str, new: str,
                                                                  line: str, design_with) -> None:
    design = design_with(name, old, new)
    doc = load_design(design)
    with pytest.raises(DesignError) as info:
        build_one(name.split(".")[0], doc, load_params(), nonlinear_plant=None)
    assert str(info.value).startswith(f"{design} {line}")
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("value", ["5", "true", '["a.toml"]'])
def test_a_plant_params_that_is_no_path_is_one_line(tmp_path: Path, value: str, design_with,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    # a number here went to Path() inside the build: TypeError traceback, exit 1
    design = design_with("plant", 'params = ""', f"params = {value}")
    out = tmp_path / "art"
    assert design_main(["build", "pid", "--design", str(design), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert err.strip() == (f"error: design file '{design}' [plant]: 'params' must be a path "
                           f"string (\"\": the shipped bench_sim/data/eps_default.toml), got "
                           f"{tomllib.loads(f'x = {value}')['x']!r}")
    assert "Traceback" not in err and not out.exists()


def test_a_plant_params_path_that_is_not_found_says_it_came_from_the_design_file(
        tmp_path: Path, design_with, capsys: pytest.CaptureFixture[str],
        monkeypatch: pytest.MonkeyPatch) -> None:
    # a retuned copy elsewhere: the line named a file the user never typed, and not how a
    # relative path is resolved
    design = design_with("plant", 'params = ""', 'params = "bench_sim/data/eps_default.toml"')
    monkeypatch.chdir(tmp_path)
    assert design_main(["build", "pid", "--design", str(design), "--out", "art"]) == 1
    assert capsys.readouterr().err.strip() == (
        f"error: design file '{design}' [plant] params: parameter file "
        f"'bench_sim/data/eps_default.toml' not found (a relative path is taken from the "
        f"current directory, {tmp_path})")
    assert not (tmp_path / "art").exists()


@pytest.mark.parametrize(("name", "table", "old", "new", "line"), [
    # tracebacks before: scipy ValueError, AttributeError, numpy ValueError
    ("hinf_modified", "hinf_modified", "max_order = 12",
     "max_order = 12\nmodel_following = { model_hz = -20.0 }",
     "[hinf_modified].model_following: 'model_hz' must be > 0, got -20.0"),
    ("hinf_modified", "hinf_modified", "max_order = 12", "max_order = 12\nmodel_following = 3",
     "[hinf_modified].model_following: must be a table ({ model_hz = ..., ... }), got 3"),
    ("hinf_modified", "hinf_modified", "max_order = 12",
     "max_order = 12\nmodel_following = { model_hz = 20.0, model_hzz = 30.0 }",
     "[hinf_modified].model_following: unknown key 'model_hzz' (known: model_hz, "
     "drop_zeros_above_hz, keep_poles_below_hz, extra_order, prewarp_hz)"),
    ("hinf_modified", "hinf_modified", "max_order = 12",
     'max_order = 12\nt_ideal = { kind = "pt2", f_hz = 40.0, delay_s = "x" }',
     "[hinf_modified].t_ideal: 'delay_s' must be a number >= 0, got 'x'"),
    ("lqg", "lqg", "friction_sizes = [0.3, 200.0, 0.024]", 'friction_sizes = "big"',
     "[lqg]: 'friction_sizes' needs 3 numbers > 0 (swh Nm, rack N, rotor Nm), got 'big'"),
    # accepted silently before: int(2.5) = 2, a key nothing reads, true as 1.0
    ("hinf_modified", "hinf_modified", "f_hz = 12.5 }", "f_hz = 12.5, order = 2.5 }",
     "[hinf_modified].w_s: 'order' must be an integer 1 to 4, got 2.5"),
    ("hinf_modified", "hinf_modified", "f_hz = 12.5 }", "f_hz = 12.5, q = 3 }",
     "[hinf_modified].w_s: unknown key 'q' for kind lowpass (known: kind, m, a, f_hz, order)"),
    ("lqg", "lqg", "friction_sizes = [0.3, 200.0, 0.024]", "friction_sizes = [0.3, true, 0.024]",
     "[lqg]: 'friction_sizes' needs 3 numbers > 0 (swh Nm, rack N, rotor Nm), got "
     "[0.3, True, 0.024]"),
    # no file or table named before
    ("hinf_modified", "hinf_modified", 'model = "four_mass"', 'model = "five_mass"',
     "[hinf_modified]: 'model' must be 'four_mass' or 'three_mass', got 'five_mass'"),
])
def test_bad_controller_settings_are_one_line_naming_the_table(
        tmp_path: Path, design_with, capsys: pytest.CaptureFixture[str], name: str,
        table: str, old: str, new: str, line: str) -> None:
    design = design_with(table, old, new)
    out = tmp_path / "art"
    assert design_main(["build", name, "--design", str(design), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert err.strip().splitlines()[-1] == f"error: {design} {line}"
    assert not list(out.glob("*.json"))


def test_a_prewarp_beyond_nyquist_is_refused_before_any_synthesis(
        design_with, capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    # refused only after the synthesis, without file or table
    design = design_with("reduction", "prewarp_hz = 0.0", "prewarp_hz = 900.0")
    assert design_main(["build", "pid", "--design", str(design), "--out",
                        str(tmp_path / "art")]) == 1
    assert capsys.readouterr().err.strip() == (
        f"error: design file '{design}' [reduction]: 'prewarp_hz' must be below the Nyquist "
        f"frequency 500 Hz of dt_s = 0.001 s, got 900")


def test_the_loop_limits_of_the_design_file_act_in_the_design_simulations() -> None:
    # [loop] torque_limit_nm and rate_limit_nm_per_s were checked and never passed on: the
    # figures of every build were those of 4 Nm / 1000 Nm/s whatever the file said
    from bench_sim.nonlinear import FourMassPlant

    p = load_params()
    plant = FourMassPlant(p, friction=True)

    def figures(loop_changes: dict) -> dict[str, float]:
        doc = load_design()
        doc["loop"] = dict(doc["loop"], **loop_changes)
        res = build_one("pid", doc, p, plant)
        return {f"{f.manoeuvre}.{f.name}": f.value for f in res.figures}

    shipped = figures({})
    assert shipped["sine_3hz.sine_max_deviation_nm"] == pytest.approx(0.777, abs=0.002)
    assert shipped["step_1nm.rise_time_s"] == pytest.approx(0.106, abs=0.002)
    assert figures({"torque_limit_nm": 4.0, "rate_limit_nm_per_s": 1000.0}) == shipped
    # 0.02 Nm of motor torque cannot move 1 Nm at the torsion bar (plant gain ~15)
    assert figures({"torque_limit_nm": 0.02})["step_1nm.rise_time_s"] == math.inf
    # 1 Nm/s: the step's command ramps, the rise takes more than twice as long
    assert figures({"rate_limit_nm_per_s": 1.0})["step_1nm.rise_time_s"] > 0.2


def test_a_controller_table_without_a_method_says_so(design_with) -> None:
    # it said "[hinf_sksT] method must be one of ..., got None"
    design = design_with("hinf_sksT", 'method = "hinf_sksT"\n', "")
    with pytest.raises(DesignError) as info:
        load_design(design)
    assert str(info.value) == (f"design file '{design}': [hinf_sksT] has no 'method' (one of "
                               f"hinf_modified, hinf_sksT, pid, cascade, lqg)")


def test_a_missing_disturbance_weight_table_is_named_as_a_table_of_three(
        tmp_path: Path) -> None:
    """[hinf_modified.w_d] left out: the error said "'w_d' must be a weight table (w_d =
    { kind = ..., ... })", but w_d is one weight per disturbance, and a w_d written that way
    is refused as an unknown disturbance 'kind'."""
    from controllers.build import DEFAULT_DESIGN

    lines = DEFAULT_DESIGN.read_text().splitlines(keepends=True)
    start = lines.index("[hinf_modified.w_d]\n")
    end = next(i for i in range(start, len(lines)) if lines[i].startswith("d_rot_nm = "))
    design = tmp_path / "design.toml"
    design.write_text("".join(lines[:start] + lines[end + 1:]))
    doc = load_design(design)
    assert "w_d" not in doc["hinf_modified"]
    with pytest.raises(DesignError) as info:
        build_one("hinf_modified", doc, load_params(), nonlinear_plant=None)
    assert str(info.value) == (
        f"{design} [hinf_modified]: 'w_d' must be a table of the disturbance weights "
        f"([hinf_modified.w_d] with d_swh_nm = {{ kind = ..., ... }}, d_rac_n = {{ kind = "
        f"..., ... }}, d_rot_nm = {{ kind = ..., ... }}), got None")


HUGE = "1" + "0" * 400          # TOML loads an integer of any length


@pytest.mark.parametrize(("table", "old", "name", "line"), [
    ("loop", "torque_limit_nm = 4.0", "pid",
     " [loop]: 'torque_limit_nm' = an integer of 401 digits, beyond the float64 range"),
    ("reduction", "slow_hz = 0.5", "pid",
     " [reduction]: 'slow_hz' = an integer of 401 digits, beyond the float64 range"),
    ("hinf_modified", "w_s = { kind = \"lowpass\", m = 2.2,", "hinf_modified",
     "'m' = an integer of 401 digits, beyond the float64 range"),
    ("lqg", "q_torque = 1.0", "lqg",
     " [lqg]: 'q_torque' = an integer of 401 digits, beyond the float64 range"),
    ("lqg", "friction_sizes = [0.3, 200.0, 0.024]", "lqg",
     " [lqg]: 'friction_sizes' needs 3 numbers > 0 (swh Nm, rack N, rotor Nm), got [0.3, an "
     "integer of 401 digits, 0.024]"),
])
def test_a_huge_integer_in_the_design_file_is_one_line(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], design_with, table: str, old: str,
        name: str, line: str) -> None:
    """A 400-digit number in the design file ended eps-design build in an OverflowError
    traceback (math.isfinite, float()); it is now one line naming the key, and nothing is
    written."""
    key = old.split(" = ")[0]
    value = f"[0.3, {HUGE}, 0.024]" if key == "friction_sizes" else HUGE
    design = design_with(table, old, old.replace("m = 2.2", f"m = {HUGE}") if key == "w_s"
                         else f"{key} = {value}")
    out = tmp_path / "art"
    assert design_main(["build", name, "--design", str(design), "--out", str(out)]) == 1
    err = capsys.readouterr().err
    last = err.strip().splitlines()[-1]      # after the build's progress lines, if any
    assert "Traceback" not in err and last.startswith("error: "), err
    assert line in last and len(last) < 300, err
    assert not out.exists()
