"""Design of the ``friction_compensation`` object that joins an LTI controller artifact.

The compensator's physical numbers come from the plant parameter set, never from tuning:

- Coulomb torque referred to the rotor: ``T_c = fric_rot + fric_bnu / i_bel
  + fric_rac / (i_bsd i_bel)`` [Nm] (the column friction acts on the hand wheel, which the
  motor cannot reach without passing through the torsion bar, so it is left to the LTI loop);
- reference-rate gain: while the driver's arm holds the wheel, a torsion-bar torque ``T`` needs
  the wheel at ``-T / c_arm`` and the rack at ``-T (1/c_arm + 1/c_tse) / i_pin``, so the rotor
  moves at ``k_ref dr/dt`` with ``k_ref = -i_bsd i_bel (1/c_arm + 1/c_tse) / i_pin`` [rad per Nm];
- for the observer: the rigid-screw model referred to the rotor (inertia, torque gain
  ``i_pin / (i_bsd i_bel)``, tyre stiffness, damping).

The compensator's own choices (share of ``T_c``, smooth-sign width, filters, limits) are the
settings of ``controllers/data/friction.toml``, each with its reason there.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from bench_sim.params import EpsParams, params_sha256
from controllers.checks import write_round_trip
from controllers.friction_settings import (  # noqa: F401 (the settings' API, re-exported)
    COULOMB_SETTINGS,
    DEFAULT_SETTINGS_PATH,
    OBSERVER_SETTINGS,
    check_settings,
    load_settings,
)
from eps_rt.artifact import Artifact, load_artifact
from eps_rt.errors import DesignError, EpsRtError, beyond_float, shown
from eps_rt.friction import (
    ADAPTATION_PARAMETERS,
    COULOMB_FEEDFORWARD,
    DISTURBANCE_OBSERVER,
    make_compensator,
)

ELEMENTS = ("rotor", "ball_nut", "rack")


def coulomb_torque_at_rotor_nm(p: EpsParams, elements: tuple[str, ...] = ELEMENTS) -> float:
    """Coulomb friction of the motor-side ``elements`` referred to the rotor [Nm].

    ``rotor``: ``fric_rot``; ``ball_nut``: ``fric_bnu / i_bel``; ``rack``:
    ``fric_rac / (i_bsd i_bel)``.
    """
    parts = {"rotor": p.fric_rot_nm, "ball_nut": p.fric_bnu_nm / p.i_bel,
             "rack": p.fric_rac_n / (p.i_bsd_rad_per_m * p.i_bel)}
    unknown = [e for e in elements if e not in parts]
    if unknown:
        raise DesignError(f"friction settings: unknown element {unknown[0]!r} (use "
                          f"{', '.join(ELEMENTS)})")
    return sum(parts[e] for e in elements)


def reference_rate_gain_rad_per_nm(p: EpsParams) -> float:
    """Rotor velocity per reference-torque rate with the wheel held by the driver's arm.

    ``-i_bsd i_bel (1/c_arm + 1/c_tse) / i_pin`` [rad/s per Nm/s], negative: a rising
    torsion-bar torque needs the rack (and rotor) to move towards -x.
    """
    compliance = 1.0 / p.c_arm_nm_per_rad + 1.0 / p.c_tse_nm_per_rad
    return -p.i_bsd_rad_per_m * p.i_bel * compliance / p.i_pin_rad_per_m


def error_rate_gain_rad_per_nm(p: EpsParams) -> float:
    """Rotor velocity per rate of the torque error ``T - r`` [rad/s per Nm/s].

    Kinematics of the torsion bar, ``T = c_tse (phi_swh - i_pin x_rac)``: whatever the wheel
    does (held by the arm or steered by the driver), the rack velocity that makes ``T`` follow
    ``r`` is ``x' + (T' - r') / (c_tse i_pin)``, so the rotor's is ``w + k_e (T' - r')`` with
    ``k_e = i_bsd i_bel / (c_tse i_pin)``. It knows the new direction while the rack sticks.
    """
    return p.i_bsd_rad_per_m * p.i_bel / (p.c_tse_nm_per_rad * p.i_pin_rad_per_m)


def rigid_screw_model_at_rotor(p: EpsParams) -> dict[str, float]:
    """Inertia, torque gain, stiffness and damping of the rigid-screw model at the rotor."""
    ratio = p.i_bsd_rad_per_m * p.i_bel
    return {
        "inertia_kgm2": p.j_rot_kgm2 + p.j_bnu_kgm2 / p.i_bel**2 + p.m_rac_kg / ratio**2,
        "torque_gain": p.i_pin_rad_per_m / ratio,
        "stiffness_nm_per_rad": p.c_tyre_n_per_m / ratio**2,
        "damping_nms_per_rad": (p.b_rot_nms_per_rad + p.b_bnu_nms_per_rad / p.i_bel**2
                                + (p.b_rac_ns_per_m + p.b_tyre_ns_per_m
                                   + p.b_tse_nms_per_rad * p.i_pin_rad_per_m**2) / ratio**2),
    }


def _setting(table: Mapping[str, Any], key: str, where: str) -> float:
    value = table.get(key)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise DesignError(f"friction settings [{where}]: '{key}' must be a number, got "
                          f"{shown(value)}")
    if beyond_float(value):     # TOML integers have any length: float() raised OverflowError
        raise DesignError(f"friction settings [{where}]: '{key}' = {beyond_float(value)}")
    return float(value)


def params_hash(p: EpsParams) -> str:
    """SHA-256 of the parameter set, for provenance: `bench_sim.params.params_sha256`, the
    hash the artifact's ``design.plant_params_sha256`` records too (one parameter set, one
    hash in one artifact)."""
    return params_sha256(p)


def design_friction_compensation(params: EpsParams, artifact: Artifact,
                                 settings: Mapping[str, Any]) -> dict:
    """The ``friction_compensation`` object for ``artifact`` on the plant ``params``.

    Parameters
    ----------
    params : EpsParams
        Plant parameter set: the source of every physical number.
    artifact : Artifact
        The LTI controller the compensator joins (its ``dt_s`` sets the filters).
    settings : mapping
        The document of ``controllers/data/friction.toml`` (`load_settings`).

    Returns
    -------
    dict
        ``{"kind": ..., parameters..., "design": {...provenance...}}``, validated by
        `eps_rt.friction.make_compensator` for ``artifact.dt_s``.

    Raises
    ------
    DesignError
        Unknown kind, a missing or non-numeric setting, or a spec the runtime would refuse.
    """
    check_settings(settings)
    kind = settings.get("compensation", {}).get("kind")
    table = settings.get(kind) if isinstance(kind, str) else None
    if not isinstance(table, Mapping):
        raise DesignError(f"friction settings: kind {kind!r} has no settings table")
    tc = coulomb_torque_at_rotor_nm(params)
    provenance = {"params": params.name, "params_sha256": params_hash(params),
                  "coulomb_torque_at_rotor_nm": tc, "base_artifact": artifact.name,
                  "base_sha256": artifact.sha256}
    if kind == COULOMB_FEEDFORWARD:
        s = {k: _setting(table, k, kind) for k in COULOMB_SETTINGS}
        elements = table.get("elements", ["rack"])
        if not isinstance(elements, list) or not all(isinstance(e, str) for e in elements):
            raise DesignError(f"friction settings [{kind}]: 'elements' must be a list of "
                              f"names, got {elements!r}")
        tc_ff = coulomb_torque_at_rotor_nm(params, tuple(elements))
        tc_rot = coulomb_torque_at_rotor_nm(params, ("rotor", "ball_nut"))
        k_ref = reference_rate_gain_rad_per_nm(params)
        k_e = error_rate_gain_rad_per_nm(params)
        spec: dict[str, Any] = {
            "kind": kind,
            "coulomb_torque_nm": s["coulomb_fraction"] * tc_ff,
            "stribeck_torque_nm": s["stribeck_torque_nm"],
            "stribeck_velocity_radps": s["stribeck_velocity_radps"],
            "velocity_scale_radps": s["velocity_scale_radps"],
            "velocity_deadband_radps": s["velocity_deadband_radps"],
            "measured_velocity_gain": s["measured_velocity_gain"],
            "velocity_filter_hz": s["velocity_filter_hz"],
            "reference_rate_gain_rad_per_nm": s["reference_rate_weight"] * k_ref,
            "reference_rate_filter_hz": s["reference_rate_filter_hz"],
            "error_rate_gain_rad_per_nm": s["error_rate_weight"] * k_e,
            "error_rate_filter_hz": s["error_rate_filter_hz"],
            "rotor_torque_nm": s["rotor_fraction"] * tc_rot,
            "rotor_velocity_scale_radps": s["rotor_velocity_scale_radps"],
            "limit_nm": max(s["limit_factor"] * tc, s["coulomb_fraction"] * tc_ff
                            + s["stribeck_torque_nm"] + s["rotor_fraction"] * tc_rot),
            "rate_limit_nm_per_s": s["rate_limit_nm_per_s"],
        }
        # the level adaptation (eps_rt.friction_adaptation): design choices, copied as they are
        guard = {k: _setting(table, k, kind) for k in ADAPTATION_PARAMETERS if k in table}
        spec.update(guard)
        s.update(guard)
        if guard.get("estimator_gain", 0.0) > 0.0:
            # the level estimator's physics: the rigid-screw model at the rotor and the whole
            # motor-side Coulomb torque (what its residual measures), from the parameter set
            model = rigid_screw_model_at_rotor(params)
            spec.update({"estimator_friction_nm": tc,
                         "estimator_inertia_kgm2": model["inertia_kgm2"],
                         "estimator_torque_gain": model["torque_gain"],
                         "estimator_stiffness_nm_per_rad": model["stiffness_nm_per_rad"],
                         "estimator_damping_nms_per_rad": model["damping_nms_per_rad"]})
        provenance.update(settings=s, elements=list(elements), coulomb_torque_fed_nm=tc_ff,
                          reference_rate_gain_model_rad_per_nm=k_ref,
                          error_rate_gain_model_rad_per_nm=k_e)
    elif kind == DISTURBANCE_OBSERVER:
        s = {k: _setting(table, k, kind) for k in OBSERVER_SETTINGS}
        spec = {"kind": kind, **rigid_screw_model_at_rotor(params),
                "angle_leak_hz": s["angle_leak_hz"], "filter_hz": s["filter_hz"],
                "delay_samples": s["delay_samples"], "limit_nm": s["limit_factor"] * tc,
                "rate_limit_nm_per_s": s["rate_limit_nm_per_s"]}
        provenance.update(settings=s)
    else:
        raise DesignError(f"friction settings: unknown kind {kind!r} (use {COULOMB_FEEDFORWARD}"
                          f" or {DISTURBANCE_OBSERVER})")
    spec["design"] = provenance
    try:
        make_compensator(spec, artifact.dt_s)
    except EpsRtError as error:
        raise DesignError(f"designed friction compensation is invalid: {error}") from None
    return spec


def build_compensated(params: EpsParams, artifacts_dir: str | Path,
                      settings: Mapping[str, Any] | None = None,
                      base_name: str | None = None, name: str | None = None,
                      settings_file: Mapping[str, str] | None = None) -> Path:
    """Write ``NAME.json``: the LTI ``base_name`` artifact plus its friction compensation.

    Parameters
    ----------
    params : EpsParams
    artifacts_dir : str or Path
        Directory holding ``base_name.json``; the result is written beside it.
    settings : mapping, optional
        `load_settings` document; default ``controllers/data/friction.toml``.
    base_name, name : str, optional
        Default ``[compensation] base_artifact`` and ``name`` of the settings.
    settings_file : mapping, optional
        ``{"path", "sha256"}`` of the file ``settings`` came from, recorded as
        ``design.friction_settings_file`` (the base's ``design.design_file`` names the design
        file; this one the friction settings, so the twin alone can be built again).

    Returns
    -------
    Path
        The written artifact: the base's A, B, C, D with the reference prefilter folded in,
        its dt, ``friction_compensation``, and the base's ``design`` provenance with this
        artifact's own ``order`` (``order_base``: the base's), sampled-loop radii and
        Table 2 figures (``requirements``, ``requirements_linear``: compensation running);
        ``design.friction_compensation_of`` names the base. Written only after the checks of
        ``eps-design build`` (sampled loop stable, executor round trip).

    Raises
    ------
    DesignError, ArtifactError
        Bad settings, a missing or invalid base artifact, an unstable sampled loop or an
        executor that does not reproduce the design's commands.
    """
    doc = load_settings() if settings is None else settings
    comp = doc["compensation"]
    base_name = base_name or comp.get("base_artifact", "hinf_modified")
    name = name or comp.get("name", f"{base_name}_fc")
    folder = Path(artifacts_dir)
    base = load_artifact(folder / f"{base_name}.json")
    if base.friction_compensation is not None:
        raise DesignError(f"{base_name}: already has a friction_compensation; use the LTI one")
    spec = design_friction_compensation(params, base, doc)
    # the base's provenance, but not its claims: the order, the sampled-loop radii and the
    # requirement figures below are this artifact's own (its A has the prefilter's states,
    # its commands the compensation)
    design = {k: v for k, v in base.design.items() if k not in _BASE_ONLY}
    if "order_selection" in base.design:
        design["base_order_selection"] = base.design["order_selection"]
    design["friction_compensation_of"] = {"artifact": base_name, "sha256": base.sha256}
    if settings_file is not None:
        design["friction_settings_file"] = dict(settings_file)
    A, B, C, D = base.A, base.B, base.C, base.D
    prefilter = comp.get("reference_prefilter")
    if prefilter is not None:
        A, B, C, D = fold_reference_prefilter(A, B, C, D, prefilter, base.dt_s,
                                              "friction settings [compensation]"
                                              ".reference_prefilter")
        design["reference_prefilter"] = {**prefilter, "order": A.shape[0] - base.A.shape[0]}
    design.update(order=A.shape[0], order_base=base.A.shape[0])
    design.update(_checked_figures(name, params, A, B, C, D, base.dt_s, spec, design))
    return write_round_trip(folder / f"{name}.json", name=name, dt_s=base.dt_s, A=A, B=B,
                            C=C, D=D, design=design, friction_compensation=spec)


#: Keys of the base's ``design`` that describe the base alone (its order choice, its figures).
_BASE_ONLY = ("order_selection", "requirements", "requirements_linear",
              "requirements_full_order", "discrete_loop_rho", "worst_linearisation",
              "worst_linearisation_rho")


def _checked_figures(name: str, params: EpsParams, A: np.ndarray, B: np.ndarray,
                     C: np.ndarray, D: np.ndarray, dt_s: float, spec: Mapping[str, Any],
                     design: Mapping[str, Any]) -> dict[str, Any]:
    """The pre-write checks of ``eps-design build`` for the compensated artifact: its LTI
    part's sampled loop stable with the linear plant and every friction linearisation, and
    its own Table 2 figures (compensation running) on the nonlinear and the linear model.

    Raises
    ------
    DesignError
        If a sampled loop is unstable (nothing is written).
    """
    import control as ct

    from bench_sim.nonlinear import FourMassPlant
    from controllers.checks import discrete_stability, figures_record, requirement_figures
    from controllers.simulate import LinearPlant

    rho_n, rho_w, case = discrete_stability(params, ct.ss(A, B, C, D, dt_s), dt_s)
    if rho_n >= 1.0 or rho_w >= 1.0:
        raise DesignError(f"{name}: the sampled loop of its LTI part is unstable (nominal "
                          f"|z| {rho_n:.4f}, {case} |z| {rho_w:.4f}); not written")
    from eps_rt.artifact import artifact_to_dict, dumps_artifact, parse_artifact

    doc = artifact_to_dict(name=name, dt_s=dt_s, A=A, B=B, C=C, D=D, design=dict(design),
                           friction_compensation=dict(spec))
    candidate = parse_artifact(dumps_artifact(doc), source=f"{name} (before writing)")
    nl, _ = requirement_figures(candidate, FourMassPlant(params, friction=True), dt_s)
    lin, _ = requirement_figures(candidate, LinearPlant(params, dt_s), dt_s)
    return {"discrete_loop_rho": rho_n, "worst_linearisation": case,
            "worst_linearisation_rho": rho_w, "requirements": figures_record(nl),
            "requirements_linear": figures_record(lin)}


def fold_reference_prefilter(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray,
                             table: Mapping[str, Any], dt_s: float, where: str
                             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The controller ``(A, B, C, D)`` with a low-pass ``Q`` in front of its reference input.

    ``Q`` is the weight ``table`` (`controllers.weights`, e.g. ``kind = "pt2"``), discretised
    by Tustin at ``dt_s``; it acts on the first input (``torque_ref_nm``) only, so the feedback
    from torque and rotor velocity, and with it every closed-loop pole of the feedback loop,
    is unchanged (the loop gains Q's own stable poles). Returned shapes: (n + nq, n + nq),
    (n + nq, 3), (1, n + nq), (1, 3).

    Raises
    ------
    DesignError
        A bad weight table, or a ``Q`` without unit DC gain (it would move the set point).
    """
    import control as ct

    from controllers.weights import weight

    qd = ct.c2d(ct.ss(weight(table, where)), dt_s, "tustin")
    if not math.isclose(float(np.real(qd.dcgain())), 1.0, rel_tol=1e-9):
        raise DesignError(f"{where}: the reference prefilter must have unit DC gain")
    aq = np.atleast_2d(np.asarray(qd.A, dtype=float))
    bq = np.asarray(qd.B, dtype=float).reshape(-1, 1)
    cq = np.asarray(qd.C, dtype=float).reshape(1, -1)
    dq = float(np.asarray(qd.D, dtype=float).reshape(()))
    n, nq = A.shape[0], aq.shape[0]
    b_r, d_r = B[:, :1], D[:, :1]
    A2 = np.block([[A, b_r @ cq], [np.zeros((nq, n)), aq]])
    B2 = np.block([[b_r * dq, B[:, 1:]], [bq, np.zeros((nq, 2))]])
    C2 = np.hstack([C, d_r @ cq])
    D2 = np.hstack([d_r * dq, D[:, 1:]])
    return A2, B2, C2, D2


def choose_default(artifacts_dir: str | Path, base_name: str = "hinf_modified",
                   compensated_name: str = "hinf_modified_fc",
                   params: EpsParams | None = None,
                   other_levels: tuple[float, ...] = (0.5, 1.5),
                   progress: Callable[[str], None] = lambda s: None) -> tuple[str, dict]:
    """Measure both artifacts; write ``DEFAULT`` (one line: the product's default artifact).

    The compensated artifact becomes the default only when it is better on the measured
    figures: on the nonlinear four-mass model at nominal friction it meets every Table 2
    target the LTI one meets, at least one more (or all of them), and its sine-steering bump
    (`controllers.friction_sweep`) is not larger; at each of ``other_levels`` (friction
    factors) it misses no more Table 2 targets than the LTI one; and on the detailed model,
    at nominal friction and at each of ``other_levels``, it misses no target the LTI one
    meets (a compensator that limit-cycles on the more detailed plant, or when the friction
    is not what it was designed for, is not a product default).

    Returns
    -------
    name : str
        The name written to ``artifacts_dir/DEFAULT``.
    rows : dict
        ``{(name, model, level): sweep row}`` of both, for the report.

    Raises
    ------
    DesignError
        The compensated artifact was built from another version of the base (rebuild it with
        `build_compensated` first).
    """
    from bench_sim.params import load_params, scale_friction
    from controllers.friction_sweep import evaluate_point

    p = params if params is not None else load_params()
    folder = Path(artifacts_dir)
    names = [n for n in (base_name, compensated_name) if (folder / f"{n}.json").exists()]
    artifacts = {n: load_artifact(folder / f"{n}.json") for n in names}
    if len(names) == 2:
        of = artifacts[compensated_name].design.get("friction_compensation_of", {})
        if of.get("sha256") != artifacts[base_name].sha256:
            raise DesignError(f"{compensated_name} was built from another {base_name} "
                              f"(sha256 {str(of.get('sha256'))[:12]}...); run "
                              f"build_compensated first")
    points = [(model, lv) for model in ("nonlinear", "detailed") for lv in (1.0, *other_levels)]
    rows = {}
    for n in names:
        for model, lv in points:  # about 1.5 s each on the four-mass model, 3 s on the detailed
            progress(f"DEFAULT: measuring {n} on the {model} model at {100 * lv:.0f} % "
                     f"friction")
            rows[(n, model, lv)] = evaluate_point(artifacts[n], model, scale_friction(p, lv))
    choice = base_name
    if len(names) == 2:
        checks = default_rule(rows, base_name, compensated_name, other_levels)
        if all(checks.values()):
            choice = compensated_name
        progress(f"DEFAULT rule for {compensated_name} against {base_name}: "
                 + ", ".join(f"{k} {'ok' if v else 'FAILED'}" for k, v in checks.items())
                 + f" -> DEFAULT = {choice}")
    (folder / "DEFAULT").write_text(choice + "\n")
    return choice, rows


def default_rule(rows: Mapping[tuple[str, str, float], Mapping[str, Any]], base: str,
                 candidate: str, other_levels: tuple[float, ...] = (0.5, 1.5)
                 ) -> dict[str, bool]:
    """The checks of `choose_default` (docs/FRICTION.md section 6), each by name.

    Parameters
    ----------
    rows : mapping
        ``{(name, model, level): row}`` with the keys of
        `controllers.friction_sweep.evaluate_point` (``misses``, ``discontinuity_nm``), for
        ``base`` and ``candidate`` on ``nonlinear`` at 1.0 and ``other_levels`` and on
        ``detailed`` at the same levels.
    base, candidate : str
        The names the rows are keyed by.

    Returns
    -------
    dict of str to bool
        ``keeps`` (nominal: no target missed that the base meets), ``gains`` (nominal: fewer
        misses, or none), ``bump`` (nominal sine-steering bump not larger), ``robust`` (no
        more misses at ``other_levels``), ``detailed`` (detailed model: no target missed that
        the base meets, at 1.0 and ``other_levels``). The candidate is better when all hold.
    """
    def misses(n: str, model: str, lv: float) -> set[str]:
        return set(rows[(n, model, lv)]["misses"])

    b, c = rows[(base, "nonlinear", 1.0)], rows[(candidate, "nonlinear", 1.0)]
    return {
        "keeps": misses(candidate, "nonlinear", 1.0) <= set(b["misses"]),
        "gains": len(c["misses"]) < len(b["misses"]) or not c["misses"],
        "bump": c["discontinuity_nm"] <= b["discontinuity_nm"],
        "robust": all(len(misses(candidate, "nonlinear", lv))
                      <= len(misses(base, "nonlinear", lv)) for lv in other_levels),
        "detailed": all(misses(candidate, "detailed", lv) <= misses(base, "detailed", lv)
                        for lv in (1.0, *other_levels)),
    }


def update_compensated(params: EpsParams, artifacts_dir: str | Path,
                       settings: Mapping[str, Any] | None = None,
                       progress: Callable[[str], None] = lambda s: None,
                       settings_file: Mapping[str, str] | None = None) -> tuple[Path, str]:
    """`build_compensated` then `choose_default`: what ``eps-design build`` runs after it has
    written the LTI artifacts. Returns the compensated artifact's path and the default's name;
    ``progress`` gets a line before each of the 12 measurements (about 30 s in all);
    ``settings_file`` as `build_compensated`'s."""
    path = build_compensated(params, artifacts_dir, settings, settings_file=settings_file)
    doc = load_settings() if settings is None else settings
    comp = doc["compensation"]
    base = comp.get("base_artifact", "hinf_modified")
    progress(f"wrote {path.name} (its checks passed); choosing DEFAULT")
    choice, _ = choose_default(artifacts_dir, base, comp.get("name", f"{base}_fc"), params,
                               progress=progress)
    return path, choice
