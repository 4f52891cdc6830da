"""EPS plant parameter set: one frozen dataclass in SI units, loaded from TOML.

The default set ``bench_sim/data/eps_default.toml`` records beside every number where it
comes from (data-sheet range, literature, fit to the paper's modes, or an assumption with its
reason). The TOML sections only group keys for the reader; every key is a field of
:class:`EpsParams`, and a field name carries its unit.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
from dataclasses import dataclass
from pathlib import Path

from eps_rt.errors import ModelError, beyond_float, shown
from eps_rt.tomlfile import load_toml

DEFAULT_PARAMS_PATH = Path(__file__).with_name("data") / "eps_default.toml"

_TUPLE_FIELDS = ("bearing_poly_n", "belt_twist_rad", "belt_stiffness_nm_per_rad")
_NONNEGATIVE_PREFIXES = ("b_", "fric_", "mu_", "backlash_")


@dataclass(frozen=True)
class EpsParams:
    """Physical parameters of a rack-assisted EPS (paper sections 2.2 and 2.3), SI units.

    Coordinates of the four-mass model: ``q = (phi_swh [rad], x_rac [m], phi_bnu [rad],
    phi_rot [rad])``; transmissions ``i_pin = phi_pin / x_rac``, ``i_bsd = phi_bnu / x_rac``,
    ``i_bel = phi_rot / phi_bnu`` (paper eq. 1). Friction fields are Coulomb amplitudes
    ``mu * F_n`` of the tanh law (paper eq. 7) and ``v96_*`` its regularisation speeds, each in
    the unit of its own coordinate. See the default TOML for the source of every value.
    """

    name: str
    description: str
    # inertia
    j_swh_kgm2: float
    m_rac_kg: float
    j_bnu_kgm2: float
    j_rot_kgm2: float
    # transmission
    i_pin_rad_per_m: float
    i_bsd_rad_per_m: float
    i_bel: float
    # stiffness
    c_tse_nm_per_rad: float
    c_bsd_n_per_m: float
    c_bel_nm_per_rad: float
    # damping
    b_swh_nms_per_rad: float
    b_tse_nms_per_rad: float
    b_rac_ns_per_m: float
    b_bsd_ns_per_m: float
    b_bnu_nms_per_rad: float
    b_bel_nms_per_rad: float
    b_rot_nms_per_rad: float
    # friction
    fric_swh_nm: float
    fric_rac_n: float
    fric_bnu_nm: float
    fric_rot_nm: float
    v96_rac_mps: float
    v96_swh_radps: float
    v96_bnu_radps: float
    v96_rot_radps: float
    # motor, driver arm, tyre
    tau_motor_s: float
    c_arm_nm_per_rad: float
    b_arm_nms_per_rad: float
    c_tyre_n_per_m: float
    b_tyre_ns_per_m: float
    # detailed model
    r_m_m: float
    m_bnu_kg: float
    j_rac_kgm2: float
    b_rac_rot_nms_per_rad: float
    torsion_soft_nm_per_rad: float
    torsion_stiff_nm_per_rad: float
    torsion_knee_rad: float
    mu_bsd: float
    v96_bsd_mps: float
    bearing_pretension_m: float
    bearing_poly_n: tuple[float, ...]
    b_bearing_ns_per_m: float
    belt_twist_rad: tuple[float, ...]
    belt_stiffness_nm_per_rad: tuple[float, ...]
    backlash_bsd_m: float

    @property
    def helix_angle_rad(self) -> float:
        """Ball-screw helix angle gamma [rad], from ``tan(gamma) = 1 / (i_bsd r_m)``."""
        return math.atan(1.0 / (self.i_bsd_rad_per_m * self.r_m_m))


def _numeric_fields() -> list[str]:
    return [f.name for f in dataclasses.fields(EpsParams) if f.name not in ("name", "description")]


def _validate(p: EpsParams, source: str) -> None:
    for name in _numeric_fields():
        value = getattr(p, name)
        values = value if name in _TUPLE_FIELDS else (value,)
        for v in values:
            if not math.isfinite(v):
                raise ModelError(f"{source}: '{name}' must be finite, got {v}")
            if name.startswith(_NONNEGATIVE_PREFIXES) or name in ("belt_twist_rad",
                                                                  "bearing_poly_n"):
                continue
            if v <= 0.0:
                raise ModelError(f"{source}: '{name}' must be positive, got {v}")
        if name.startswith(_NONNEGATIVE_PREFIXES) and value < 0.0:
            raise ModelError(f"{source}: '{name}' must be >= 0, got {value}")
    if len(p.bearing_poly_n) != 5:
        raise ModelError(f"{source}: 'bearing_poly_n' needs 5 coefficients (fifth-order "
                         f"polynomial), got {len(p.bearing_poly_n)}")
    twist, stiff = p.belt_twist_rad, p.belt_stiffness_nm_per_rad
    if len(twist) != len(stiff) or len(twist) < 2:
        raise ModelError(f"{source}: 'belt_twist_rad' and 'belt_stiffness_nm_per_rad' need the "
                         f"same length >= 2, got {len(twist)} and {len(stiff)}")
    if twist[0] != 0.0 or any(b <= a for a, b in itertools.pairwise(twist)):
        raise ModelError(f"{source}: 'belt_twist_rad' must start at 0 and increase, got {twist}")


def params_from_mapping(values: dict, source: str = "parameters") -> EpsParams:
    """Build and validate :class:`EpsParams` from a flat ``{field: value}`` mapping.

    Raises
    ------
    ModelError
        On a missing, unknown, non-numeric or out-of-range key (the message names it).
    """
    fields = {f.name for f in dataclasses.fields(EpsParams)}
    unknown = sorted(set(values) - fields)
    if unknown:
        raise ModelError(f"{source}: unknown parameter '{unknown[0]}'")
    missing = [f for f in (f.name for f in dataclasses.fields(EpsParams)) if f not in values]
    if missing:
        raise ModelError(f"{source}: missing parameter '{missing[0]}'")
    clean: dict = {}
    for name, value in values.items():
        if name in ("name", "description"):
            if not isinstance(value, str):
                raise ModelError(f"{source}: '{name}' must be a string, got {shown(value)}")
            clean[name] = value
        elif name in _TUPLE_FIELDS:
            if not isinstance(value, list | tuple) or not all(
                    isinstance(v, int | float) and not isinstance(v, bool) for v in value):
                raise ModelError(f"{source}: '{name}' must be a list of numbers, got "
                                 f"{shown(value)}")
            huge = next((beyond_float(v) for v in value if beyond_float(v)), "")
            if huge:
                raise ModelError(f"{source}: '{name}' must be finite, got {huge}")
            clean[name] = tuple(float(v) for v in value)
        else:
            if not isinstance(value, int | float) or isinstance(value, bool):
                raise ModelError(f"{source}: '{name}' must be a number, got {shown(value)}")
            if beyond_float(value):
                raise ModelError(f"{source}: '{name}' must be finite, got {beyond_float(value)}")
            clean[name] = float(value)
    p = EpsParams(**clean)
    _validate(p, source)
    return p


def load_params(path: str | Path | None = None) -> EpsParams:
    """Load a parameter set from TOML.

    Parameters
    ----------
    path : str or Path, optional
        The TOML file; ``None`` loads :data:`DEFAULT_PARAMS_PATH`. Sections (``[inertia]``...)
        group keys for the reader and are flattened; every key must be unique.

    Returns
    -------
    EpsParams

    Raises
    ------
    ModelError
        If the file is missing or not TOML, or a key is missing, unknown, duplicated across
        sections or has a bad value (the message names the file and the key).
    """
    file = Path(path) if path is not None else DEFAULT_PARAMS_PATH
    doc = load_toml(file, "parameter file", ModelError)
    flat: dict = {}
    for key, value in doc.items():
        items = value.items() if isinstance(value, dict) else [(key, value)]
        for sub_key, sub_value in items:
            if sub_key in flat:
                raise ModelError(f"{file}: parameter '{sub_key}' given twice")
            flat[sub_key] = sub_value
    return params_from_mapping(flat, source=str(file))


def params_to_dict(p: EpsParams) -> dict:
    """The parameter set as a flat JSON-friendly dict (tuples as lists)."""
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(p).items()}


def params_sha256(p: EpsParams) -> str:
    """SHA-256 (hex) of the canonical JSON of the parameter values, for artifact provenance.

    Covers every field, name and description included; equal fields give equal hashes
    whatever file or key order they came from.
    """
    text = json.dumps(params_to_dict(p), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def scale_friction(p: EpsParams, factor: float) -> EpsParams:
    """Copy of ``p`` with every friction amplitude (and ``mu_bsd``) times ``factor``.

    The ``v96_*`` speeds stay: the sweep changes how strong friction is, not how sharp.

    Raises
    ------
    ModelError
        If ``factor`` is negative or not finite.
    """
    if not math.isfinite(factor) or factor < 0.0:
        raise ModelError(f"friction scale factor must be finite and >= 0, got {factor}")
    return dataclasses.replace(
        p, fric_swh_nm=p.fric_swh_nm * factor, fric_rac_n=p.fric_rac_n * factor,
        fric_bnu_nm=p.fric_bnu_nm * factor, fric_rot_nm=p.fric_rot_nm * factor,
        mu_bsd=p.mu_bsd * factor, name=f"{p.name}*fric{factor:g}")
