"""Closed-loop checks and requirement runs shared by ``build`` and ``compare``.

- :func:`discrete_stability`: spectral radius of the sampled loop (ZOH plant, one sample of
  computation delay, the discrete controller) for the nominal linear plant and for every
  friction linearisation (:func:`controllers.plants.stuck_params`: a mass that sticks is a
  stiff damper; a loop that is unstable there limit-cycles whenever that mass sticks);
- :func:`requirement_figures`: every Table 2 manoeuvre (or any list) simulated with the
  runtime's executor on one plant and evaluated with ``eps_rt.evaluation``;
- :func:`figures_record`: those figures as the artifact's ``design.requirements``;
- :func:`write_round_trip`: the artifact written to a temporary file, loaded back into the
  runtime's executor, its commands checked against the design's own numbers, then renamed
  into place (nothing is left in place of the artifact when the check fails).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import control as ct
import numpy as np

from bench_sim.params import EpsParams
from controllers.plants import discrete_loop_plant, stuck_combinations, stuck_params
from controllers.reduction import discrete_closed_loop_poles
from controllers.simulate import simulate
from eps_rt.errors import DesignError
from eps_rt.evaluation import TABLE2, Figure, Requirement, evaluate
from eps_rt.manoeuvres import TABLE2_MANOEUVRES


def discrete_stability(p: EpsParams, Kd: ct.StateSpace, dt_s: float, robust: bool = True
                       ) -> tuple[float, float, str]:
    """Spectral radii of the sampled loops.

    Returns
    -------
    nominal_rho : float
        Largest |pole| with the nominal linear plant (< 1: stable).
    worst_rho : float
        Largest |pole| over the 16 friction linearisations (nominal included), or
        ``nominal_rho`` if ``robust`` is False.
    worst_case : str
        The linearisation that gave ``worst_rho`` (e.g. ``"stuck: rac+rot"``).
    """
    nominal = float(np.max(np.abs(discrete_closed_loop_poles(
        *discrete_loop_plant(p, dt_s), Kd))))
    if not robust:
        return nominal, nominal, "nominal"
    worst, case = nominal, "nominal"
    for combo in stuck_combinations()[1:]:
        rho = float(np.max(np.abs(discrete_closed_loop_poles(
            *discrete_loop_plant(stuck_params(p, combo), dt_s), Kd))))
        if rho > worst:
            worst, case = rho, "stuck: " + "+".join(combo)
    return nominal, worst, case


def requirement_figures(controller: Any, plant: Any, dt_s: float,
                        manoeuvres: Sequence[str] = TABLE2_MANOEUVRES,
                        requirements: Sequence[Requirement] = TABLE2,
                        keep_series: bool = False,
                        on_done: Callable[[str], None] | None = None,
                        limits: Mapping[str, float] | None = None
                        ) -> tuple[list[Figure], dict[str, dict[str, np.ndarray]]]:
    """Simulate and evaluate each manoeuvre.

    ``limits``: the executor's ``torque_limit_nm`` and ``rate_limit_nm_per_s`` (default
    :mod:`controllers.simulate`'s, the service's defaults).

    Returns
    -------
    figures : list of Figure
        In manoeuvre order. A run that diverged (stopped early) yields NaN figures, which fail.
    series : dict
        ``{manoeuvre: simulate(...) output}`` if ``keep_series``, else empty.
    """
    figures: list[Figure] = []
    series: dict[str, dict[str, np.ndarray]] = {}
    for name in manoeuvres:
        run = simulate(controller, plant, name, dt_s, **dict(limits or {}))
        if keep_series:
            series[name] = run
        figures += _evaluate_run(name, run, requirements, dt_s)
        if on_done is not None:
            on_done(name)
    return figures, series


def _evaluate_run(name: str, run: dict[str, np.ndarray],
                  requirements: Sequence[Requirement], dt_s: float) -> list[Figure]:
    from eps_rt.manoeuvres import get_manoeuvre

    m = get_manoeuvre(name)
    t = m.time_grid(dt_s)
    if run["t_s"].size < t.size:
        # diverged (the simulation stopped early): every figure NaN, so it fails its target
        nan = evaluate(name, t, m.reference_nm(t), m.reference_nm(t), requirements)
        return [Figure(f.manoeuvre, f.name, float("nan"), f.unit, f.target,
                       None if f.target is None else False, "diverged") for f in nan]
    return evaluate(name, run["t_s"], run["torque_ref_nm"], run["torque_nm"], requirements)


def figures_record(figures: Sequence[Figure]) -> dict:
    """``{"manoeuvre.figure": {value, unit, target, passed}}`` (a non-finite value: None)."""
    return {f"{f.manoeuvre}.{f.name}": {"value": None if not math.isfinite(f.value)
                                         else f.value, "unit": f.unit,
                                         "target": f.target.text if f.target else None,
                                         "passed": f.passed} for f in figures}


def write_round_trip(path: Path, *, name: str, dt_s: float, A: np.ndarray, B: np.ndarray,
                     C: np.ndarray, D: np.ndarray, design: Mapping[str, Any],
                     friction_compensation: Mapping[str, Any] | None = None,
                     n_steps: int = 200) -> Path:
    """Write an artifact through a temporary file checked in the runtime's executor.

    The file is loaded back (``eps_rt.artifact.load_artifact``): its A, B, C, D must equal the
    design's bit for bit, and a ``ControllerExecutor`` with limits out of reach must command,
    on a seeded test signal, what the design's ``A, B, C, D`` give (``x[k+1] = A x + B y``,
    ``u = C x + D y``) plus, with ``friction_compensation``, a compensator made from the
    in-memory spec (rel. 1e-9). Only then is it renamed to ``path``.

    Raises
    ------
    DesignError
        If the matrices read back or the executor's commands differ (the temporary file is
        removed, ``path`` untouched).
    """
    from eps_rt.artifact import load_artifact, write_artifact
    from eps_rt.executor import ControllerExecutor
    from eps_rt.friction import make_compensator

    path = Path(path)
    tmp = path.with_name(f".{path.stem}.check.json")
    write_artifact(tmp, name=name, dt_s=dt_s, A=A, B=B, C=C, D=D, design=dict(design),
                   friction_compensation=(None if friction_compensation is None
                                          else dict(friction_compensation)))
    try:
        art = load_artifact(tmp, expected_dt_s=dt_s)
        ex = ControllerExecutor(art, torque_limit_nm=1e6, rate_limit_nm_per_s=1e9)
        ex.reset(0.0, 0.0, 0.0, 0.0)
        comp = (None if friction_compensation is None
                else make_compensator(dict(friction_compensation), dt_s))
        A, B, C, D = (np.asarray(M, dtype=float) for M in (A, B, C, D))
        for key, want in (("A", A), ("B", B), ("C", C), ("D", D)):
            if not np.array_equal(getattr(art, key), want):  # JSON floats round-trip exactly
                raise DesignError(f"{name}: the artifact's {key} read back differs from the "
                                  f"design's")
        rng = np.random.default_rng(0)
        x = np.zeros(A.shape[0])
        for k in range(n_steps):
            y = rng.normal(size=3) * np.array([0.01, 0.01, 0.5])
            u_lti = float((C @ x + D @ y)[0])
            want = u_lti + (comp.step(*y, u_lti) if comp is not None else 0.0)
            got = ex.step(*y)
            x = A @ x + B @ y
            if not math.isclose(got, want, rel_tol=1e-9, abs_tol=1e-12):
                raise DesignError(f"{name}: the executor loaded from the artifact commands "
                                  f"{got!r} Nm where the design gives {want!r} Nm (step {k})")
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)
    return path
