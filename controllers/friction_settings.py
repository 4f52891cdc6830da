"""The settings of the friction compensation (``controllers/data/friction.toml``): loading and
checking every table and key before anything is designed.

A key nothing reads is a typo that would leave the runtime's default in force: a misspelt
``adaptation_cutt`` built ``hinf_modified_fc`` without its reversal guard, without a word.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from eps_rt.errors import DesignError
from eps_rt.friction import ADAPTATION_PARAMETERS, COULOMB_FEEDFORWARD, DISTURBANCE_OBSERVER
from eps_rt.tomlfile import load_toml

DEFAULT_SETTINGS_PATH = Path(__file__).with_name("data") / "friction.toml"


def load_settings(path: str | Path | None = None) -> dict:
    """The friction-compensation settings (TOML), as a dict.

    Raises
    ------
    DesignError
        The file is missing or not TOML, or has no ``[compensation]`` table.
    """
    file = Path(path) if path is not None else DEFAULT_SETTINGS_PATH
    doc = load_toml(file, "friction settings", DesignError)
    if not isinstance(doc.get("compensation"), dict):
        raise DesignError(f"friction settings '{file}': missing table [compensation]")
    check_settings(doc, f"friction settings '{file}'")
    return doc


#: The settings each compensator kind reads (`design_friction_compensation`).
COULOMB_SETTINGS = (
    "coulomb_fraction", "stribeck_torque_nm", "stribeck_velocity_radps",
    "velocity_scale_radps", "velocity_deadband_radps", "measured_velocity_gain",
    "velocity_filter_hz", "reference_rate_weight", "reference_rate_filter_hz",
    "error_rate_weight", "error_rate_filter_hz", "rotor_fraction",
    "rotor_velocity_scale_radps", "limit_factor", "rate_limit_nm_per_s")
OBSERVER_SETTINGS = ("filter_hz", "delay_samples", "angle_leak_hz", "limit_factor",
                     "rate_limit_nm_per_s")
#: The level estimator's physics: computed from the parameter set, never a setting.
ESTIMATOR_PHYSICS = ("estimator_friction_nm", "estimator_inertia_kgm2",
                     "estimator_torque_gain", "estimator_stiffness_nm_per_rad",
                     "estimator_damping_nms_per_rad")
#: Every key each table of the settings may hold; any other is a typo that would leave the
#: runtime's default in force (``adaptation_cutt`` built a compensator without its guard).
SETTINGS_KEYS = {
    "compensation": ("kind", "base_artifact", "name", "reference_prefilter"),
    COULOMB_FEEDFORWARD: (*COULOMB_SETTINGS, "elements",
                          *(k for k in ADAPTATION_PARAMETERS if k not in ESTIMATOR_PHYSICS)),
    DISTURBANCE_OBSERVER: OBSERVER_SETTINGS,
}


def check_settings(doc: Mapping[str, Any], where: str = "friction settings") -> None:
    """Refuse a table or key of the friction settings that nothing reads.

    Raises
    ------
    DesignError
        Naming the first unknown table or key and the known ones (the estimator's physics
        keys are refused too: they come from the parameter set).
    """
    from controllers.settings import check_known_keys

    check_known_keys(doc, tuple(SETTINGS_KEYS), where, "table")
    for table, keys in SETTINGS_KEYS.items():
        if table in doc:
            if not isinstance(doc[table], Mapping):
                raise DesignError(f"{where}: {table} must be a table [{table}], got "
                                  f"{doc[table]!r}")
            physics = sorted(set(doc[table]) & set(ESTIMATOR_PHYSICS))
            if physics:
                raise DesignError(f"{where} [{table}]: '{physics[0]}' comes from the plant "
                                  f"parameter set, not from the settings; remove it")
            check_known_keys(doc[table], keys, f"{where} [{table}]")
