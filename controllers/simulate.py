"""Closed loops of a discrete controller (the runtime's executor) with the plant models.

:func:`simulate` runs one manoeuvre: at every sample ``t_k = k dt`` it reads the plant's
torque and rotor velocity, lets the executor compute the command from them and the reference,
and applies that command from ``t_{k+1}`` on (one sample of computation delay, as the real loop
has it: the frame with the command leaves after the sensor frames of the same cycle arrived,
and the ECU applies it at its next cycle). Driver angle and rack force are held over each
period. The executor is the runtime's own ``eps_rt.executor.ControllerExecutor``, so the
design sees exactly the code that runs live.

Plants need ``reset()``, ``advance(period_s, motor_torque_req_nm, driver_angle_rad,
rack_force_n)`` and the properties ``torque_nm`` and ``rotor_velocity_radps`` (optionally
``steering_angle_rad``): :class:`LinearPlant` here, ``bench_sim.nonlinear.FourMassPlant`` and
``bench_sim.detailed.DetailedPlant``.
"""

from __future__ import annotations

import tempfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from bench_sim.linear import four_mass_model, three_mass_model, zoh_discretise
from bench_sim.params import EpsParams
from eps_rt.errors import DesignError
from eps_rt.manoeuvres import Manoeuvre, get_manoeuvre

#: Executor limits of design simulations for an artifact that records none (``design.loop_limits``);
#: the service's defaults (eps_rt config) match.
TORQUE_LIMIT_NM = 4.0
RATE_LIMIT_NM_PER_S = 1000.0


class Plant(Protocol):
    """What :func:`simulate` needs of a plant model."""

    torque_nm: float
    rotor_velocity_radps: float

    def reset(self) -> None: ...

    def advance(self, period_s: float, motor_torque_req_nm: float, driver_angle_rad: float,
                rack_force_n: float) -> None: ...


@dataclass
class DiscreteController:
    """A candidate controller before it is an artifact (same fields as the artifact)."""

    name: str
    dt_s: float
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    design: dict = field(default_factory=dict)


class LinearPlant:
    """The linear model, discretised exactly (ZOH) at the simulation period.

    Parameters
    ----------
    p : EpsParams
    period_s : float
        The only period ``advance`` accepts [s] (the matrices are computed once for it).
    model : str
        ``"four_mass"`` or ``"three_mass"``.
    """

    def __init__(self, p: EpsParams, period_s: float = 1e-3, model: str = "four_mass"):
        lin = (four_mass_model if model == "four_mass" else three_mass_model)(p)
        sub = lin.select(["motor_torque_req_nm", "driver_angle_rad", "rack_force_n"],
                         ["torque_nm", "rotor_velocity_radps", "steering_angle_rad"])
        self._Ad, self._Bd = zoh_discretise(sub.A, sub.B, period_s)
        self._C = sub.C
        self.period_s = period_s
        self.reset()

    def reset(self) -> None:
        """Back to rest (all states 0)."""
        self._x = np.zeros(self._Ad.shape[0])
        self._y = np.zeros(3)

    def advance(self, period_s: float, motor_torque_req_nm: float, driver_angle_rad: float,
                rack_force_n: float) -> None:
        """Advance one period with the inputs held."""
        if abs(period_s - self.period_s) > 1e-12:
            raise ValueError(f"LinearPlant was discretised for {self.period_s} s, "
                             f"got {period_s} s")
        u = np.array([motor_torque_req_nm, driver_angle_rad, rack_force_n])
        self._x = self._Ad @ self._x + self._Bd @ u
        self._y = self._C @ self._x

    @property
    def torque_nm(self) -> float:
        return float(self._y[0])

    @property
    def rotor_velocity_radps(self) -> float:
        return float(self._y[1])

    @property
    def steering_angle_rad(self) -> float:
        return float(self._y[2])


def loop_limits(design: Mapping[str, Any] | None, of: str = "") -> dict[str, float]:
    """The executor limits a design was made for: ``torque_limit_nm`` [Nm] and
    ``rate_limit_nm_per_s`` [Nm/s] of its ``design["loop_limits"]`` (the ``[loop]`` table of
    the design file it was built from; read by `eps_rt.artifact.designed_limits`, as the
    service reads it), each missing one the service default.

    Raises
    ------
    DesignError
        A malformed record (a hand-edited design), named with ``of`` (the artifact's name).
    """
    from eps_rt.artifact import designed_limits
    from eps_rt.errors import ArtifactError

    try:
        recorded = designed_limits(dict(design or {}), f"artifact {of}" if of else "design")
    except ArtifactError as error:
        raise DesignError(str(error)) from None
    return {"torque_limit_nm": recorded.get("torque_limit_nm", TORQUE_LIMIT_NM),
            "rate_limit_nm_per_s": recorded.get("rate_limit_nm_per_s", RATE_LIMIT_NM_PER_S)}


def executor_for(controller: Any, *, torque_limit_nm: float | None = None,
                 rate_limit_nm_per_s: float | None = None) -> Any:
    """The runtime executor for a :class:`DiscreteController`, an artifact, a name or path of
    an artifact, or an executor (returned as it is).

    A :class:`DiscreteController` goes through ``write_artifact``/``load_artifact`` in a
    temporary directory, so a design candidate runs exactly as its artifact will. A limit not
    given is the one the design records (:func:`loop_limits`), so a design file's ``[loop]``
    limits hold in every simulation of what it built: compare, sweep, Monte Carlo.
    """
    from eps_rt.artifact import load_artifact, write_artifact
    from eps_rt.executor import ControllerExecutor

    if hasattr(controller, "step") and hasattr(controller, "reset"):
        return controller
    if isinstance(controller, DiscreteController):
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / f"{controller.name}.json"
            write_artifact(path, name=controller.name, dt_s=controller.dt_s, A=controller.A,
                           B=controller.B, C=controller.C, D=controller.D,
                           design=controller.design)
            controller = load_artifact(path)
    elif isinstance(controller, str | Path):
        controller = load_artifact(controller)
    limits = loop_limits(getattr(controller, "design", None), getattr(controller, "name", ""))
    if torque_limit_nm is not None:
        limits["torque_limit_nm"] = torque_limit_nm
    if rate_limit_nm_per_s is not None:
        limits["rate_limit_nm_per_s"] = rate_limit_nm_per_s
    return ControllerExecutor(controller, **limits)


def simulate(artifact_or_executor: Any, plant: Plant, manoeuvre: Manoeuvre | str,
             dt_s: float | None = None, *, torque_limit_nm: float | None = None,
             rate_limit_nm_per_s: float | None = None) -> dict[str, np.ndarray]:
    """Run one manoeuvre in closed loop.

    Parameters
    ----------
    artifact_or_executor
        See :func:`executor_for`.
    plant : Plant
        Reset before the run.
    manoeuvre : Manoeuvre or str
    dt_s : float, optional
        Loop period [s]; default the controller's ``dt``. Another period is refused: the
        discrete controller only means what it was designed for at its own sample time.

    Returns
    -------
    dict of str to ndarray, each shape (n,)
        ``t_s``, ``torque_ref_nm``, ``torque_nm``, ``rotor_velocity_radps``,
        ``motor_torque_cmd_nm`` (computed at t_k, applied from t_{k+1}),
        ``driver_angle_rad``, ``rack_force_n``, and ``steering_angle_rad`` if the plant has it.
        A run whose torque leaves +-1e3 Nm or turns non-finite (unstable loop) stops early;
        the series then end there.

    Raises
    ------
    DesignError
        If ``dt_s`` is not the controller's ``dt``.
    """
    m = get_manoeuvre(manoeuvre) if isinstance(manoeuvre, str) else manoeuvre
    ex = executor_for(artifact_or_executor, torque_limit_nm=torque_limit_nm,
                      rate_limit_nm_per_s=rate_limit_nm_per_s)
    own_dt_s = float(ex.artifact.dt_s)
    if dt_s is None:
        dt_s = own_dt_s
    elif abs(dt_s - own_dt_s) > 1e-9 * own_dt_s:
        raise DesignError(f"{ex.artifact.name}: discretised for dt = {own_dt_s:g} s, "
                          f"cannot run at {dt_s:g} s")
    plant.reset()
    t = m.time_grid(dt_s)
    ref, drv, rack = m.reference_nm(t), m.driver_angle_rad(t), m.rack_force_n(t)
    ex.reset(float(ref[0]), plant.torque_nm, plant.rotor_velocity_radps, 0.0)
    n = t.size
    y1, y2, u, ang = (np.zeros(n) for _ in range(4))
    has_angle = hasattr(plant, "steering_angle_rad")
    applied = 0.0
    k_end = n
    for k in range(n):
        y1[k], y2[k] = plant.torque_nm, plant.rotor_velocity_radps
        if has_angle:
            ang[k] = plant.steering_angle_rad
        if not (abs(y1[k]) < 1e3 and np.isfinite(y2[k])):
            k_end = k
            break
        u[k] = ex.step(float(ref[k]), float(y1[k]), float(y2[k]))
        plant.advance(dt_s, applied, float(drv[k]), float(rack[k]))
        applied = u[k]
    out = {"t_s": t, "torque_ref_nm": ref, "torque_nm": y1, "rotor_velocity_radps": y2,
           "motor_torque_cmd_nm": u, "driver_angle_rad": drv, "rack_force_n": rack}
    if has_angle:
        out["steering_angle_rad"] = ang
    return {key: v[:k_end] for key, v in out.items()}

