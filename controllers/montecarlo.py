"""Robustness over production tolerances: a seeded Monte Carlo of the plant parameters.

Every mass/inertia, stiffness, damping and friction parameter of the steering system itself
(not the driver arm or the tyre, which are the environment) is drawn independently and
uniformly within ``+-spread`` of its nominal value. For every sample and controller:

- stability: the sampled loop with the sample's linear plant (one sample of computation
  delay) has all poles inside the unit circle;
- requirements: every Table 2 manoeuvre on the sample's nonlinear four-mass model with
  friction (``bench_sim.nonlinear.FourMassBatch``, all samples side by side), each sample
  with its own runtime executor; a sample passes if it meets every Table 2 target.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from bench_sim.params import EpsParams
from controllers.plants import discrete_loop_plant
from controllers.reduction import discrete_closed_loop_poles
from controllers.simulate import executor_for
from eps_rt.errors import DesignError
from eps_rt.evaluation import TABLE2, Figure, evaluate
from eps_rt.manoeuvres import TABLE2_MANOEUVRES, get_manoeuvre

#: The parameters varied: the steering system's masses, stiffnesses, dampings and frictions.
TOLERANCED = ("j_swh_kgm2", "m_rac_kg", "j_bnu_kgm2", "j_rot_kgm2",
              "c_tse_nm_per_rad", "c_bsd_n_per_m", "c_bel_nm_per_rad",
              "b_swh_nms_per_rad", "b_tse_nms_per_rad", "b_rac_ns_per_m", "b_bsd_ns_per_m",
              "b_bnu_nms_per_rad", "b_bel_nms_per_rad", "b_rot_nms_per_rad",
              "fric_swh_nm", "fric_rac_n", "fric_bnu_nm", "fric_rot_nm")


def sample_params(p: EpsParams, n: int, spread: float = 0.2, seed: int = 1
                  ) -> list[EpsParams]:
    """``n`` parameter sets, each :data:`TOLERANCED` field times ``U(1 - spread, 1 + spread)``."""
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        factors = rng.uniform(1.0 - spread, 1.0 + spread, size=len(TOLERANCED))
        changes = {k: getattr(p, k) * float(f) for k, f in zip(TOLERANCED, factors, strict=True)}
        out.append(dataclasses.replace(p, name=f"{p.name}#mc{i}", **changes))
    return out


@dataclass
class MonteCarloResult:
    """Per-controller outcome over the samples."""

    controller: str
    n_samples: int
    stable: np.ndarray            # shape (n,), bool
    passed: np.ndarray            # shape (n,), bool: stable, and every Table 2 target met
    target_pass: dict[str, float] = field(default_factory=dict)  # per target: pass fraction
    # (of the stable samples that meet it, over all samples)

    @property
    def stability_rate(self) -> float:
        return float(np.mean(self.stable))

    @property
    def pass_rate(self) -> float:
        return float(np.mean(self.passed))


def batch_simulate(controller: Any, samples: Sequence[EpsParams], manoeuvre: str,
                   dt_s: float | None = None, progress: Callable[[str], None] | None = None,
                   every_s: float = 10.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One manoeuvre on every sample at once (as :func:`controllers.simulate.simulate`).

    ``progress`` gets a line every ``every_s`` of wall time [s] (the stepped sine of 100
    samples takes about a minute on this machine).

    Returns
    -------
    t_s : ndarray, shape (k,)
    ref_nm : ndarray, shape (k,)
    torque_nm : ndarray, shape (n_samples, k)
        Rows that diverge (|torque| > 1e3 Nm or non-finite) are NaN from then on.
    """
    from bench_sim.nonlinear import FourMassBatch

    m = get_manoeuvre(manoeuvre)
    plant = FourMassBatch(list(samples), friction=True)
    plant.reset()
    exs = [executor_for(controller) for _ in samples]  # at the design's own loop limits
    dt_s = _own_dt(exs[0].artifact, dt_s)
    t = m.time_grid(dt_s)
    ref, drv, rack = m.reference_nm(t), m.driver_angle_rad(t), m.rack_force_n(t)
    b = len(samples)
    for ex in exs:
        ex.reset(float(ref[0]), 0.0, 0.0, 0.0)
    y = np.zeros((b, t.size))
    applied = np.zeros(b)
    command = np.zeros(b)
    alive = np.ones(b, dtype=bool)
    steps = [ex.step for ex in exs]
    next_s = time.monotonic() + every_s
    for k in range(t.size):
        if progress is not None and time.monotonic() >= next_s:
            next_s += every_s
            progress(f"monte carlo {exs[0].artifact.name}: {manoeuvre} {t[k]:.1f} of "
                     f"{t[-1]:.1f} s simulated ({b} samples)")
        y1, y2 = plant.torque_nm, plant.rotor_velocity_radps
        bad = ~(np.abs(y1) < 1e3) | ~np.isfinite(y2)
        if bad.any():
            alive &= ~bad
            plant.x[bad] = 0.0
            y1, y2 = np.where(bad, 0.0, y1), np.where(bad, 0.0, y2)
        y[:, k] = np.where(alive, y1, np.nan)
        r = float(ref[k])
        for i in range(b):
            command[i] = steps[i](r, float(y1[i]), float(y2[i]))
        plant.advance(dt_s, applied, float(drv[k]), float(rack[k]))
        applied = command.copy()
    return t, ref, y


def _own_dt(artifact: Any, dt_s: float | None) -> float:
    """The artifact's sample time; ``dt_s`` if given must equal it (DesignError)."""
    own = float(artifact.dt_s)
    if dt_s is not None and abs(dt_s - own) > 1e-9 * own:
        raise DesignError(f"{artifact.name}: discretised for dt = {own:g} s, cannot run at "
                          f"{dt_s:g} s")
    return own


def run_montecarlo(controllers: dict[str, Any], p: EpsParams, n: int, seed: int = 1,
                   spread: float = 0.2, dt_s: float | None = None,
                   progress: Callable[[str], None] = lambda s: None
                   ) -> list[MonteCarloResult]:
    """Stability and Table 2 pass rates of each controller over ``n`` seeded samples.

    Parameters
    ----------
    controllers : dict
        ``{name: artifact}`` (anything :func:`controllers.simulate.executor_for` accepts).
    dt_s : float, optional
        Loop period [s]; default each artifact's own ``dt`` (another one is refused).
    """
    import control as ct

    samples = sample_params(p, n, spread, seed)
    loops: dict[float, list] = {}
    results = []
    for name, art in controllers.items():
        art = executor_for(art).artifact
        dt = _own_dt(art, dt_s)
        if dt not in loops:
            loops[dt] = [discrete_loop_plant(s, dt) for s in samples]
        Kd = ct.ss(art.A, art.B, art.C, art.D, dt)
        stable = np.array([np.max(np.abs(discrete_closed_loop_poles(*lp, Kd))) < 1.0
                           for lp in loops[dt]])
        figs: list[list[Figure]] = [[] for _ in samples]
        for man in TABLE2_MANOEUVRES:
            t, ref, y = batch_simulate(art, samples, man, dt, progress)
            for i in range(n):
                if np.all(np.isfinite(y[i])):
                    figs[i] += evaluate(man, t, ref, y[i], TABLE2)
                else:
                    figs[i] += [Figure(man, q.figure, float("nan"), "", q, False)
                                for q in TABLE2 if q.manoeuvre == man]
            progress(f"monte carlo {name}: {man} done ({n} samples)")
        # a unit whose sampled loop is unstable meets no target, whatever its nonlinear run
        # gave: the 4 Nm limit and the friction can keep a run bounded that the next unit
        # moving faster (less friction) does not (lqg: 52 % of 100 samples stable, rise time
        # met by 100 %)
        passed = stable & np.array([all(f.passed is not False for f in fs) for fs in figs])
        keys = [(q.manoeuvre, q.figure) for q in TABLE2]
        target_pass = {f"{m}.{f}": float(np.mean([bool(ok) and any(
            g.passed for g in fs if (g.manoeuvre, g.name) == (m, f))
            for ok, fs in zip(stable, figs, strict=True)])) for m, f in keys}
        results.append(MonteCarloResult(name, n, stable, passed, target_pass))
    return results
