"""The design file's keys: a misspelt table or key is refused, naming it, before any synthesis.

Before, a key that nothing reads was ignored and the build used its default: ``torque_limit =
2.0`` (for ``torque_limit_nm``) built a controller checked at 4 Nm and wrote the artifact.
"""

from __future__ import annotations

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
