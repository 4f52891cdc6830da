"""Tests of the parameter set loader (bench_sim.params)."""

from __future__ import annotations

import dataclasses
import re

import pytest

from bench_sim.params import (
    DEFAULT_PARAMS_PATH,
    EpsParams,
    load_params,
    params_sha256,
    scale_friction,
)
from eps_rt.errors import ModelError

SOURCE_KINDS = ("[data sheet]", "[literature]", "[fit]", "[assumption]")


def test_default_file_loads_every_field_with_si_values() -> None:
    p = load_params()
    assert isinstance(p, EpsParams)
    assert p.name == "eps_default"
    # transmissions match the documented geometry: 50 mm/rev pinion, 7 mm lead
    assert p.i_pin_rad_per_m == pytest.approx(2 * 3.141592653589793 / 0.050, rel=1e-4)
    assert p.i_bsd_rad_per_m == pytest.approx(2 * 3.141592653589793 / 0.007, rel=1e-4)
    # v96 are the same 1 mm/s rack-equivalent speed at every mass
    assert p.v96_swh_radps == pytest.approx(p.v96_rac_mps * p.i_pin_rad_per_m, rel=1e-3)
    assert p.v96_bnu_radps == pytest.approx(p.v96_rac_mps * p.i_bsd_rad_per_m, rel=1e-3)
    assert p.v96_rot_radps == pytest.approx(
        p.v96_rac_mps * p.i_bsd_rad_per_m * p.i_bel, rel=1e-3)


def test_every_number_in_the_default_file_names_its_source() -> None:
    missing = []
    for line in DEFAULT_PARAMS_PATH.read_text().splitlines():
        if re.match(r"^\s*[a-z0-9_]+\s*=\s*[-\[0-9.]", line):
            comment = line.split("#", 1)[1] if "#" in line else ""
            if not any(kind in comment for kind in SOURCE_KINDS) or len(comment) < 30:
                missing.append(line)
    assert missing == []


def test_every_field_is_in_the_default_file() -> None:
    text = DEFAULT_PARAMS_PATH.read_text()
    for f in dataclasses.fields(EpsParams):
        assert re.search(rf"^{f.name}\s*=", text, re.M), f.name


def _write(tmp_path, text: str):
    path = tmp_path / "p.toml"
    path.write_text(text)
    return path


def test_missing_key_is_named(tmp_path) -> None:
    text = DEFAULT_PARAMS_PATH.read_text().replace("c_tse_nm_per_rad = 76.0", "")
    with pytest.raises(ModelError, match="missing parameter 'c_tse_nm_per_rad'"):
        load_params(_write(tmp_path, text))


def test_unknown_key_is_named(tmp_path) -> None:
    text = DEFAULT_PARAMS_PATH.read_text() + "\n[extra]\nc_typo_n_per_m = 3.0\n"
    with pytest.raises(ModelError, match="unknown parameter 'c_typo_n_per_m'"):
        load_params(_write(tmp_path, text))


def test_negative_mass_and_text_value_are_refused(tmp_path) -> None:
    text = DEFAULT_PARAMS_PATH.read_text().replace("m_rac_kg = 61.0", "m_rac_kg = -61.0")
    with pytest.raises(ModelError, match="'m_rac_kg' must be positive"):
        load_params(_write(tmp_path, text))
    text = DEFAULT_PARAMS_PATH.read_text().replace("fric_rac_n = 200.0", 'fric_rac_n = "x"')
    with pytest.raises(ModelError, match="'fric_rac_n' must be a number"):
        load_params(_write(tmp_path, text))


def test_bad_file_is_a_model_error(tmp_path) -> None:
    with pytest.raises(ModelError, match="not found"):
        load_params(tmp_path / "nope.toml")
    with pytest.raises(ModelError, match="not valid TOML"):
        load_params(_write(tmp_path, "a = = 1"))


def test_hash_depends_on_values_only() -> None:
    p = load_params()
    q = load_params(DEFAULT_PARAMS_PATH)
    assert params_sha256(p) == params_sha256(q)
    assert len(params_sha256(p)) == 64
    r = dataclasses.replace(p, c_tse_nm_per_rad=p.c_tse_nm_per_rad * 1.01)
    assert params_sha256(r) != params_sha256(p)


def test_scale_friction_scales_every_amplitude_and_keeps_v96() -> None:
    p = load_params()
    q = scale_friction(p, 0.5)
    assert q.fric_swh_nm == pytest.approx(0.15)
    assert q.fric_rac_n == pytest.approx(100.0)
    assert q.fric_bnu_nm == pytest.approx(0.005)
    assert q.fric_rot_nm == pytest.approx(0.01)
    assert q.mu_bsd == pytest.approx(0.003)
    assert q.v96_rac_mps == p.v96_rac_mps
    assert q.c_tse_nm_per_rad == p.c_tse_nm_per_rad
    zero = scale_friction(p, 0.0)
    assert zero.fric_rac_n == 0.0
    with pytest.raises(ModelError, match="factor"):
        scale_friction(p, -1.0)


@pytest.mark.parametrize(("old", "new", "line"), [
    # a zero mass would divide by zero in the models
    ("j_rot_kgm2 = ", "j_rot_kgm2 = 0.0 #", "'j_rot_kgm2' must be positive, got 0.0"),
    ("fric_rot_nm = ", "fric_rot_nm = -0.01 #", "'fric_rot_nm' must be >= 0, got -0.01"),
    ("belt_twist_rad = [0.0, 0.02,", "belt_twist_rad = [0.0, 0.0,",
     "'belt_twist_rad' must start at 0 and increase"),
])
def test_out_of_range_values_are_refused_by_name(tmp_path, old: str, new: str,
                                                 line: str) -> None:
    text = DEFAULT_PARAMS_PATH.read_text()
    assert text.count(old) == 1
    with pytest.raises(ModelError, match=re.escape(line)):
        load_params(_write(tmp_path, text.replace(old, new)))


def test_a_key_given_in_two_sections_is_refused(tmp_path) -> None:
    text = DEFAULT_PARAMS_PATH.read_text() + "\n[again]\nm_rac_kg = 5.0\n"
    with pytest.raises(ModelError, match="parameter 'm_rac_kg' given twice"):
        load_params(_write(tmp_path, text))
