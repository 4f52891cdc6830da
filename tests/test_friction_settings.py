"""The friction settings file refuses keys nothing reads (``controllers.friction_settings``).

Before, a misspelt key was skipped without a word: ``adaptation_cutt = 0.7`` built the
compensated artifact with ``adaptation_cut`` absent, i.e. with the runtime's default 0, the
reversal guard off.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from bench_sim.params import load_params
from controllers.friction_design import design_friction_compensation
from controllers.friction_settings import DEFAULT_SETTINGS_PATH, load_settings
from eps_rt.artifact import load_artifact
from eps_rt.errors import DesignError


def _copy_with(tmp_path: Path, old: str, new: str) -> Path:
    text = DEFAULT_SETTINGS_PATH.read_text()
    assert text.count(old) == 1
    path = tmp_path / "friction.toml"
    path.write_text(text.replace(old, new))
    return path


def test_the_shipped_settings_hold_only_keys_that_are_read() -> None:
    doc = load_settings()
    spec = design_friction_compensation(load_params(), load_artifact("hinf_modified"), doc)
    assert spec["adaptation_cut"] == doc["coulomb_feedforward"]["adaptation_cut"] == 0.7


def test_a_misspelt_adaptation_key_is_refused_not_left_at_its_default(tmp_path: Path) -> None:
    path = _copy_with(tmp_path, "adaptation_cut = 0.7", "adaptation_cutt = 0.7")
    with pytest.raises(DesignError) as info:
        load_settings(path)
    text = str(info.value)
    assert "\n" not in text
    assert text.startswith(f"friction settings '{path}' [coulomb_feedforward]: unknown key "
                           "'adaptation_cutt' (known: ")
    assert "adaptation_cut," in text


@pytest.mark.parametrize(("old", "new", "message"), [
    ('kind = "coulomb_feedforward"', 'kind = "coulomb_feedforward"\nbase = "x"',
     r"\[compensation\]: unknown key 'base'"),
    ("[disturbance_observer]", "[disturbance_observr]", r"unknown table 'disturbance_observr'"),
    ("estimator_gain = 0.5", "estimator_gain = 0.5\nestimator_inertia_kgm2 = 1.0",
     r"'estimator_inertia_kgm2' comes from the plant parameter set"),
])
def test_unknown_tables_keys_and_physics_keys_are_refused(tmp_path: Path, old: str, new: str,
                                                          message: str) -> None:
    with pytest.raises(DesignError, match=message):
        load_settings(_copy_with(tmp_path, old, new))


def test_a_settings_document_built_in_code_is_checked_too() -> None:
    doc = load_settings()
    doc["coulomb_feedforward"] = {**doc["coulomb_feedforward"], "coulomb_fractoin": 0.5}
    with pytest.raises(DesignError, match=r"^friction settings \[coulomb_feedforward\]: "
                                          r"unknown key 'coulomb_fractoin'"):
        design_friction_compensation(load_params(), load_artifact("hinf_modified"), doc)


def test_a_huge_integer_in_the_friction_settings_is_one_line() -> None:
    """A 400-digit coulomb_fraction (TOML loads integers of any length) ended the
    compensated build in an OverflowError traceback from float(); it is refused naming the
    table and the key."""
    settings = load_settings()
    kind = settings["compensation"]["kind"]
    settings[kind]["coulomb_fraction"] = 10 ** 400
    with pytest.raises(DesignError) as caught:
        design_friction_compensation(load_params(), load_artifact("hinf_modified"), settings)
    assert str(caught.value) == (f"friction settings [{kind}]: 'coulomb_fraction' = an integer "
                                 "of 401 digits, beyond the float64 range")
