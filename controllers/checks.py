"""Closed-loop checks and requirement runs shared by ``build`` and ``compare``.

- :func:`discrete_stability`: spectral radius of the sampled loop (ZOH plant, one sample of
  computation delay, the discrete controller) for the nominal linear plant and for every
  friction linearisation (:func:`controllers.plants.stuck_params`: a mass that sticks is a
  stiff damper; a loop that is unstable there limit-cycles whenever that mass sticks);
- :func:`requirement_figures`: every Table 2 manoeuvre (or any list) simulated with the
  runtime's executor on one plant and evaluated with ``eps_rt.evaluation``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import control as ct
import numpy as np

from bench_sim.params import EpsParams
from controllers.plants import discrete_loop_plant, stuck_combinations, stuck_params
from controllers.reduction import discrete_closed_loop_poles
from controllers.simulate import simulate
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
                        on_done: Callable[[str], None] | None = None
                        ) -> tuple[list[Figure], dict[str, dict[str, np.ndarray]]]:
    """Simulate and evaluate each manoeuvre.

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
        run = simulate(controller, plant, name, dt_s)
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
