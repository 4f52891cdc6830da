"""Nonlinear four-mass EPS plant with tanh Coulomb friction at each mass (paper eq. 7).

The plant is the linear four-mass model of :mod:`bench_sim.linear` (PT1 motor, driver arm and
tyre included, same sign conventions) with the friction forces fed back into its disturbance
inputs: ``d_i = -F_i tanh(2 v_i / v96_i)`` at the steering wheel, rack, ball nut and rotor.
It is integrated with a fixed step (:mod:`bench_sim.integrators`): RK4 at 0.1 ms by default,
or the L-stable SDIRK2 for small v96. Inputs are held constant over each ``advance`` call
(zero-order hold, as the ECU's 1 kHz loop applies them).

Every plant class follows the :class:`Plant` protocol used by the simulated ECU and the
design simulations; :class:`FourMassBatch` runs many parameter sets side by side (Monte Carlo,
friction sweeps).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Protocol, runtime_checkable

import numpy as np

from bench_sim import integrators
from bench_sim.linear import LinearModel, four_mass_model, three_mass_model
from bench_sim.params import EpsParams
from eps_rt.errors import ModelError

DEFAULT_DT_S = 1.0e-4
_METHODS = {"rk4": 0, "sdirk2": 1}


@runtime_checkable
class Plant(Protocol):
    """What the simulated ECU and the design loops need from a plant."""

    def reset(self) -> None: ...

    def advance(self, period_s: float, motor_torque_req_nm: float, driver_angle_rad: float,
                rack_force_n: float) -> None: ...

    @property
    def torque_nm(self) -> float: ...

    @property
    def rotor_velocity_radps(self) -> float: ...

    @property
    def steering_angle_rad(self) -> float: ...

    @property
    def rack_position_m(self) -> float: ...

    @property
    def rack_load_force_n(self) -> float: ...

    @property
    def motor_torque_nm(self) -> float: ...

    def true_state(self) -> dict[str, float]: ...


def friction_force(amplitude: float, velocity: float, v96: float) -> float:
    """Friction force of paper eq. (7) opposing ``velocity``: ``-F tanh(2 v / v96)``.

    Bounded by ``amplitude`` (= mu F_n); at ``|v| = v96`` it reaches tanh(2) = 96.4 %.
    """
    return -amplitude * math.tanh(2.0 * velocity / v96)


def _friction_table(p: EpsParams, three_mass: bool) -> tuple[list[str], list[str],
                                                              np.ndarray, np.ndarray]:
    if three_mass:
        # the merged rack carries the ball-nut friction as a force (same 1 mm/s tanh argument)
        rack = p.fric_rac_n + p.fric_bnu_nm * p.i_bsd_rad_per_m
        return (["steering_velocity_radps", "rack_velocity_mps", "rotor_velocity_radps"],
                ["d_swh_nm", "d_rac_n", "d_rot_nm"],
                np.array([p.fric_swh_nm, rack, p.fric_rot_nm]),
                np.array([p.v96_swh_radps, p.v96_rac_mps, p.v96_rot_radps]))
    return (["steering_velocity_radps", "rack_velocity_mps", "ball_nut_velocity_radps",
             "rotor_velocity_radps"], ["d_swh_nm", "d_rac_n", "d_bnu_nm", "d_rot_nm"],
            np.array([p.fric_swh_nm, p.fric_rac_n, p.fric_bnu_nm, p.fric_rot_nm]),
            np.array([p.v96_swh_radps, p.v96_rac_mps, p.v96_bnu_radps, p.v96_rot_radps]))


class _LinearTanhPlant:
    """A linear model plus tanh friction at its velocity states, stepped by a fixed step."""

    def __init__(self, p: EpsParams, model: LinearModel, three_mass: bool, *, friction: bool,
                 dt_s: float | None, integrator: str, tyre: bool) -> None:
        if integrator not in _METHODS:
            raise ModelError(f"unknown integrator '{integrator}' (use one of {list(_METHODS)})")
        dt = integrators.plant_step_s(dt_s, DEFAULT_DT_S)
        self.params = p
        self.model = model
        self.friction = friction
        self.tyre = tyre
        self.integrator = integrator
        self.dt_s = dt
        vel_names, d_names, amp, v96 = _friction_table(p, three_mass)
        self._vel_idx = np.array([model.state_names.index(n) for n in vel_names], dtype=np.int64)
        self._G = np.ascontiguousarray(model.B[:, [model.input_index(n) for n in d_names]])
        self._amp = amp * (1.0 if friction else 0.0)
        self._kslope = 2.0 / v96
        self._A = np.ascontiguousarray(model.A)
        self._Bu = np.ascontiguousarray(model.B[:, :3])
        growth = integrators.rk4_growth_factor(self._A, self._G, self._vel_idx, self._amp,
                                               self._kslope, dt)
        if integrator == "rk4" and growth > 1.0 + 1e-9:
            ratio = integrators.rk4_stiffness_ratio(self._A, self._G, self._vel_idx, self._amp,
                                                    self._kslope, dt)
            # the command-line tools have no integrator or step option: name the set and
            # what in it is too steep, then the Python remedy
            raise ModelError(
                f"parameter set '{p.name}': RK4 at dt_s={dt:g} is unstable for this plant and "
                f"friction (growth {growth:.3f} per step > 1, h|lambda| = {ratio:.2f}): a "
                f"mode too fast for the step the command-line tools use (a stiffness, a "
                f"friction slope fric_* / v96_*, or tau_motor_s); in Python, "
                f"integrator='sdirk2' or a smaller dt_s")
        self._method = _METHODS[integrator]
        self._i = {n: k for k, n in enumerate(model.state_names)}
        self._y_torque = model.C[model.output_index("torque_nm")].copy()
        self._c_tse = p.c_tse_nm_per_rad
        self._ci_pin = p.c_tse_nm_per_rad * p.i_pin_rad_per_m
        self._iw = self._i["rotor_velocity_radps"]
        self._last_period = -1.0
        self._n_steps = 1
        self._h = dt
        self.x = np.zeros(model.A.shape[0])
        self.t_s = 0.0
        self._u = (0.0, 0.0, 0.0)

    def reset(self) -> None:
        """All states to zero (at rest, springs relaxed), time to 0, inputs to 0."""
        self.x[:] = 0.0
        self.t_s = 0.0
        self._u = (0.0, 0.0, 0.0)

    def advance(self, period_s: float, motor_torque_req_nm: float, driver_angle_rad: float,
                rack_force_n: float) -> None:
        """Integrate ``period_s`` seconds with the inputs held constant.

        The period is split into ``ceil(period_s / dt_s)`` equal steps of at most ``dt_s``.
        """
        if period_s <= 0.0:
            return
        if period_s != self._last_period:
            self._last_period = period_s
            self._n_steps = integrators.substeps(period_s, self.dt_s)
            self._h = period_s / self._n_steps
        u = (float(motor_torque_req_nm), float(driver_angle_rad), float(rack_force_n))
        self._u = u
        integrators.advance_lin_tanh(self._method, self.x, self._A, self._Bu, u[0], u[1], u[2],
                                     self._G, self._vel_idx, self._amp, self._kslope,
                                     self._h, self._n_steps)
        self.t_s += period_s

    # read-only measurements -------------------------------------------------------------
    @property
    def torque_nm(self) -> float:
        """Torsion-bar torque [Nm], ``c_tse (phi_swh - i_pin x_rac)``."""
        x = self.x
        return self._c_tse * float(x[0]) - self._ci_pin * float(x[1])

    @property
    def rotor_velocity_radps(self) -> float:
        """Motor rotor velocity [rad/s]."""
        return float(self.x[self._iw])

    @property
    def steering_angle_rad(self) -> float:
        """Steering-wheel angle [rad]."""
        return float(self.x[0])

    @property
    def rack_position_m(self) -> float:
        """Rack position [m]."""
        return float(self.x[1])

    @property
    def rack_load_force_n(self) -> float:
        """Total load on the rack [N]: ``c_tyre x + b_tyre v + rack_force_n`` (against +x).

        The tyre terms only when the tyre model is on (``tyre=False``: ``rack_force_n`` alone,
        the force that really acts).
        """
        p = self.params
        if not self.tyre:
            return float(self._u[2])
        v = self.x[self._i["rack_velocity_mps"]]
        tyre = p.c_tyre_n_per_m * self.x[1] + p.b_tyre_ns_per_m * v
        return float(tyre + self._u[2])

    @property
    def motor_torque_nm(self) -> float:
        """Actual motor torque [Nm] after the PT1."""
        return float(self.x[self._i["motor_torque_nm"]])

    def friction_forces(self) -> dict[str, float]:
        """Current friction force at each mass [Nm or N], signed as generalised forces."""
        out = {}
        for k, idx in enumerate(self._vel_idx):
            name = self.model.state_names[idx].replace("velocity_radps", "friction_nm")
            name = name.replace("velocity_mps", "friction_n")
            out[name] = -self._amp[k] * math.tanh(self._kslope[k] * self.x[idx])
        return out

    def true_state(self) -> dict[str, float]:
        """Every state, the held inputs and the friction forces, for /sim/state logging."""
        state = {name: float(v) for name, v in zip(self.model.state_names, self.x, strict=True)}
        state["t_s"] = self.t_s
        state["torque_nm"] = self.torque_nm
        state["motor_torque_req_nm"], state["driver_angle_rad"], state["rack_force_n"] = self._u
        state["rack_load_force_n"] = self.rack_load_force_n
        state.update(self.friction_forces())
        return state


class FourMassPlant(_LinearTanhPlant):
    """Nonlinear four-mass plant (paper eqs. 2-8): PT1 motor, driver arm, tyre, friction.

    Parameters
    ----------
    p : EpsParams
    friction : bool
        tanh Coulomb friction at the four masses (off: the linear model exactly).
    dt_s : float, optional
        Integration step [s]; default 1e-4 (0.1 ms).
    integrator : {"rk4", "sdirk2"}
        RK4 (default; refused with ModelError when unstable at dt_s, e.g. v96 = 0.1 mm/s) or
        the L-stable SDIRK2.
    driver, tyre : bool
        Driver arm and tyre load models (default on).

    Examples
    --------
    >>> plant = FourMassPlant(load_params())
    >>> plant.advance(1e-3, motor_torque_req_nm=1.0, driver_angle_rad=0.0, rack_force_n=0.0)
    """

    def __init__(self, p: EpsParams, *, friction: bool = True, dt_s: float | None = None,
                 integrator: str = "rk4", driver: bool = True, tyre: bool = True) -> None:
        super().__init__(p, four_mass_model(p, driver=driver, tyre=tyre), False,
                         friction=friction, dt_s=dt_s, integrator=integrator, tyre=tyre)


class ThreeMassPlant(_LinearTanhPlant):
    """Nonlinear three-mass plant (ball nut merged into the rack); arguments as FourMassPlant.

    The ball-nut friction torque acts on the merged rack as ``i_bsd fric_bnu`` newtons.
    """

    def __init__(self, p: EpsParams, *, friction: bool = True, dt_s: float | None = None,
                 integrator: str = "rk4", driver: bool = True, tyre: bool = True) -> None:
        super().__init__(p, three_mass_model(p, driver=driver, tyre=tyre), True,
                         friction=friction, dt_s=dt_s, integrator=integrator, tyre=tyre)


class FourMassBatch:
    """Many four-mass plants side by side, one parameter set per row (Monte Carlo, sweeps).

    Parameters
    ----------
    params : sequence of EpsParams, length b
    friction, dt_s, integrator, driver, tyre
        As :class:`FourMassPlant`, shared by every row.

    Attributes
    ----------
    x : ndarray, shape (b, 9)
        States of every row, in ``state_names`` order.
    """

    def __init__(self, params: Sequence[EpsParams], *, friction: bool = True,
                 dt_s: float | None = None, integrator: str = "rk4", driver: bool = True,
                 tyre: bool = True) -> None:
        if len(params) == 0:
            raise ModelError("FourMassBatch needs at least one parameter set")
        rows = [FourMassPlant(p, friction=friction, dt_s=dt_s, integrator=integrator,
                              driver=driver, tyre=tyre) for p in params]
        self.params = list(params)
        self.state_names = list(rows[0].model.state_names)
        self.dt_s = rows[0].dt_s
        self._method = rows[0]._method
        self._vel_idx = rows[0]._vel_idx
        self._A = np.stack([r._A for r in rows])
        self._Bu = np.stack([r._Bu for r in rows])
        self._G = np.stack([r._G for r in rows])
        self._amp = np.stack([r._amp for r in rows])
        self._kslope = np.stack([r._kslope for r in rows])
        self._y_torque = np.stack([r._y_torque for r in rows])
        self._iw = self.state_names.index("rotor_velocity_radps")
        self.x = np.zeros((len(rows), len(self.state_names)))
        self.t_s = 0.0

    def reset(self) -> None:
        """Every row to rest."""
        self.x[:] = 0.0
        self.t_s = 0.0

    def advance(self, period_s: float, motor_torque_req_nm: np.ndarray,
                driver_angle_rad: np.ndarray | float, rack_force_n: np.ndarray | float) -> None:
        """Integrate every row ``period_s`` seconds; inputs are arrays of shape (b,) or scalars."""
        b = self.x.shape[0]
        u = np.empty((b, 3))
        u[:, 0] = motor_torque_req_nm
        u[:, 1] = driver_angle_rad
        u[:, 2] = rack_force_n
        c = np.einsum("rij,rj->ri", self._Bu, u)
        n = integrators.substeps(period_s, self.dt_s)
        integrators.batch_lin_tanh(self._method, self.x, self._A, c, self._G, self._vel_idx,
                                   self._amp, self._kslope, period_s / n, n)
        self.t_s += period_s

    @property
    def torque_nm(self) -> np.ndarray:
        """Torsion-bar torque of every row [Nm], shape (b,)."""
        return np.einsum("ri,ri->r", self._y_torque, self.x)

    @property
    def rotor_velocity_radps(self) -> np.ndarray:
        """Rotor velocity of every row [rad/s], shape (b,)."""
        return self.x[:, self._iw].copy()

    @property
    def steering_angle_rad(self) -> np.ndarray:
        """Steering-wheel angle of every row [rad], shape (b,)."""
        return self.x[:, 0].copy()

    @property
    def rack_position_m(self) -> np.ndarray:
        """Rack position of every row [m], shape (b,)."""
        return self.x[:, 1].copy()

    @property
    def motor_torque_nm(self) -> np.ndarray:
        """Actual motor torque of every row [Nm] after the PT1, shape (b,)."""
        return self.x[:, self.state_names.index("motor_torque_nm")].copy()
