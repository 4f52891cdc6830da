"""The linear four-mass plant stepped exactly: zero-order-hold discretisation, no friction.

``eps-sim run --model linear`` uses it: the linear model of :mod:`bench_sim.linear` (PT1
motor, driver arm, tyre) with inputs held over each ECU period, as the ECU holds them, is
advanced by ``x_{k+1} = Ad x_k + Bd u_k`` with ``[Ad Bd; 0 I] = expm([A B; 0 0] T)`` (Van
Loan), computed once per period length. Exact for piecewise-constant inputs and a 9 x 9
matrix product per period, it needs neither numba nor a small integration step: the plant for
machines where compiling kernels costs more than the run (the emulated VM of the SocketCAN
tests) and for the linear reference of the friction studies. It follows the plant protocol of
:class:`bench_sim.nonlinear.Plant`.
"""

from __future__ import annotations

import numpy as np

from bench_sim.linear import four_mass_model, zoh_discretise
from bench_sim.params import EpsParams
from eps_rt.errors import ModelError

_INPUTS = ("motor_torque_req_nm", "driver_angle_rad", "rack_force_n")


class ZohLinearPlant:
    """Linear four-mass plant (no friction), exact zero-order-hold steps.

    Parameters
    ----------
    p : EpsParams
        Plant parameters.
    """

    def __init__(self, p: EpsParams) -> None:
        self.params = p
        self.model = four_mass_model(p)
        model = self.model
        self._B = model.B[:, [model.input_index(n) for n in _INPUTS]]
        self._i = {name: k for k, name in enumerate(model.state_names)}
        self._c_torque = model.C[model.output_index("torque_nm")].copy()
        self._steps: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self.x = np.zeros(model.A.shape[0])
        self.t_s = 0.0
        self._u = np.zeros(3)

    def _discrete(self, period_s: float) -> tuple[np.ndarray, np.ndarray]:
        step = self._steps.get(period_s)
        if step is None:
            step = zoh_discretise(self.model.A, self._B, period_s)
            self._steps[period_s] = step
        return step

    def reset(self) -> None:
        """At rest, time 0, inputs 0."""
        self.x[:] = 0.0
        self.t_s = 0.0
        self._u[:] = 0.0

    def advance(self, period_s: float, motor_torque_req_nm: float, driver_angle_rad: float,
                rack_force_n: float) -> None:
        """Advance ``period_s`` with the inputs held (exact)."""
        if period_s <= 0.0:
            return
        ad, bd = self._discrete(period_s)
        self._u[:] = (motor_torque_req_nm, driver_angle_rad, rack_force_n)
        self.x = ad @ self.x + bd @ self._u
        if not np.all(np.isfinite(self.x)):
            raise ModelError("linear plant state became non-finite")
        self.t_s += period_s

    @property
    def torque_nm(self) -> float:
        """Torsion-bar torque [Nm]."""
        return float(self._c_torque @ self.x)

    @property
    def rotor_velocity_radps(self) -> float:
        """Motor rotor velocity [rad/s]."""
        return float(self.x[self._i["rotor_velocity_radps"]])

    @property
    def steering_angle_rad(self) -> float:
        """Steering-wheel angle [rad]."""
        return float(self.x[self._i["steering_angle_rad"]])

    @property
    def rack_position_m(self) -> float:
        """Rack position [m]."""
        return float(self.x[self._i["rack_position_m"]])

    @property
    def rack_load_force_n(self) -> float:
        """Total load on the rack [N]: tyre spring and damper plus the external force."""
        p = self.params
        return float(p.c_tyre_n_per_m * self.x[self._i["rack_position_m"]]
                     + p.b_tyre_ns_per_m * self.x[self._i["rack_velocity_mps"]] + self._u[2])

    @property
    def motor_torque_nm(self) -> float:
        """Actual motor torque after the PT1 [Nm]."""
        return float(self.x[self._i["motor_torque_nm"]])

    def true_state(self) -> dict[str, float]:
        """Every state, the held inputs, time: the ``/sim/state`` record."""
        state = {name: float(v) for name, v in zip(self.model.state_names, self.x, strict=True)}
        state["t_s"] = self.t_s
        state["torque_nm"] = self.torque_nm
        state.update(zip(_INPUTS, (float(u) for u in self._u), strict=True))
        state["rack_load_force_n"] = self.rack_load_force_n
        return state
