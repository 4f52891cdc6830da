"""The named requirement manoeuvres: reference torque, driver angle and rack force over time.

Every manoeuvre is a frozen dataclass whose signals are plain functions of the time since the
manoeuvre's start, ``t_s`` (scalar or array, seconds), so the design simulations, the simulator
on CAN, the HIL runner and the report all drive and evaluate exactly the same thing.

The driver holds the wheel during every manoeuvre: the commanded driver angle is the angle the
driver arm model (``bench_sim``) tries to hold, 0 rad unless the manoeuvre itself steers.

Names (fixed, used on the command line and in logs): ``step_1nm``, ``sine_0.2hz``,
``sine_1hz``, ``sine_3hz``, ``frequency_response``, ``steer_step_20deg``, ``rack_force_500n``,
``sine_steering_0.5hz_80kph``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from eps_rt.errors import ConfigError

ArrayLike = float | np.ndarray


def _zeros_like(t_s: ArrayLike) -> np.ndarray:
    return np.zeros_like(np.asarray(t_s, dtype=float))


def _smooth_step(t_s: ArrayLike, t_start_s: float, rise_s: float) -> np.ndarray:
    """0 before ``t_start_s``, 1 after ``t_start_s + rise_s``, raised cosine in between."""
    t = np.asarray(t_s, dtype=float)
    if rise_s <= 0.0:
        return (t >= t_start_s).astype(float)
    x = np.clip((t - t_start_s) / rise_s, 0.0, 1.0)
    return 0.5 - 0.5 * np.cos(math.pi * x)


@dataclass(frozen=True)
class Manoeuvre:
    """A manoeuvre: what the supervisor, the driver and the road do, as functions of time.

    Attributes
    ----------
    name : str
        Fixed name (see the module docstring).
    duration_s : float
        Length of the manoeuvre [s]; signals are defined on ``0 <= t_s <= duration_s``.
    figures : tuple of str
        Names of the figures ``eps_rt.evaluation.evaluate`` computes from its time series.
    description : str
        One line for reports and ``--help``.
    """

    name: str
    duration_s: float
    figures: tuple[str, ...]
    description: str

    def reference_nm(self, t_s: ArrayLike) -> np.ndarray:
        """Reference steering torque r(t) [Nm], same shape as ``t_s``."""
        return _zeros_like(t_s)

    def driver_angle_rad(self, t_s: ArrayLike) -> np.ndarray:
        """Steering-wheel angle the driver commands (holds) [rad], same shape as ``t_s``."""
        return _zeros_like(t_s)

    def rack_force_n(self, t_s: ArrayLike) -> np.ndarray:
        """External rack force from the road [N], same shape as ``t_s``."""
        return _zeros_like(t_s)

    def time_grid(self, dt_s: float) -> np.ndarray:
        """Sample instants ``0, dt_s, ...`` up to ``duration_s`` inclusive, shape (n,) [s]."""
        n = round(self.duration_s / dt_s)
        return np.arange(n + 1) * dt_s

    def signals(self, t_s: ArrayLike) -> dict[str, np.ndarray]:
        """All three input signals at ``t_s``: keys ``torque_ref_nm``, ``driver_angle_rad``,
        ``rack_force_n``."""
        return {"torque_ref_nm": self.reference_nm(t_s),
                "driver_angle_rad": self.driver_angle_rad(t_s),
                "rack_force_n": self.rack_force_n(t_s)}


@dataclass(frozen=True)
class ReferenceStep(Manoeuvre):
    """Reference torque step of ``amplitude_nm`` at ``t_step_s`` (an ideal step)."""

    amplitude_nm: float = 1.0
    t_step_s: float = 0.1

    def reference_nm(self, t_s: ArrayLike) -> np.ndarray:
        return self.amplitude_nm * _smooth_step(t_s, self.t_step_s, 0.0)


@dataclass(frozen=True)
class ReferenceSine(Manoeuvre):
    """Reference torque ``amplitude_nm * sin(2 pi f t)`` from t = 0 (continuous start)."""

    amplitude_nm: float = 1.0
    frequency_hz: float = 1.0

    def reference_nm(self, t_s: ArrayLike) -> np.ndarray:
        t = np.asarray(t_s, dtype=float)
        return self.amplitude_nm * np.sin(2.0 * math.pi * self.frequency_hz * t)


@dataclass(frozen=True)
class SteppedSine(Manoeuvre):
    """Stepped sine: at each frequency ``settle_periods`` + ``measure_periods`` whole periods.

    Each segment starts at phase 0, so the reference is continuous at the segment borders.
    The amplitude ratio is measured over the last ``measure_periods`` of each segment
    (:meth:`segments`), after the transient of the frequency change has decayed.
    """

    amplitude_nm: float = 1.0
    frequencies_hz: tuple[float, ...] = ()
    settle_periods: int = 2
    measure_periods: int = 3
    min_segment_s: float = 0.25

    def _periods(self, f_hz: float) -> int:
        base = self.settle_periods + self.measure_periods
        return max(base, math.ceil(self.min_segment_s * f_hz))

    def segments(self) -> list[tuple[float, float, float, float]]:
        """``(f_hz, t_segment_start_s, t_measure_start_s, t_end_s)`` per frequency."""
        out, t0 = [], 0.0
        for f in self.frequencies_hz:
            n = self._periods(f)
            t1 = t0 + n / f
            out.append((f, t0, t1 - self.measure_periods / f, t1))
            t0 = t1
        return out

    def reference_nm(self, t_s: ArrayLike) -> np.ndarray:
        t = np.asarray(t_s, dtype=float)
        r = np.zeros_like(t)
        for f, t0, _, t1 in self.segments():
            inside = (t >= t0) & (t < t1)
            r = np.where(inside, self.amplitude_nm * np.sin(2.0 * math.pi * f * (t - t0)), r)
        return r


@dataclass(frozen=True)
class DriverAngleStep(Manoeuvre):
    """The driver turns the wheel by ``amplitude_rad`` at ``t_step_s``, reference 0 Nm.

    A human hand cannot step an angle; the command rises as a raised cosine over
    ``rise_s`` (10 ms: 20 deg in 10 ms is already a peak rate of 55 rad/s), so the driver arm's
    damping sees a finite rate instead of an impulse.
    """

    amplitude_rad: float = math.radians(20.0)
    t_step_s: float = 0.1
    rise_s: float = 0.01

    def driver_angle_rad(self, t_s: ArrayLike) -> np.ndarray:
        return self.amplitude_rad * _smooth_step(t_s, self.t_step_s, self.rise_s)


@dataclass(frozen=True)
class RackForceStep(Manoeuvre):
    """External rack force step of ``amplitude_n`` at ``t_step_s``, reference 0 Nm."""

    amplitude_n: float = 500.0
    t_step_s: float = 0.1

    def rack_force_n(self, t_s: ArrayLike) -> np.ndarray:
        return self.amplitude_n * _smooth_step(t_s, self.t_step_s, 0.0)


@dataclass(frozen=True)
class SineSteering(Manoeuvre):
    """Sine steering at constant speed (the paper's Figure 12), from a simple vehicle model.

    The driver commands ``delta_swh(t) = amplitude_rad * sin(2 pi f t)``. The vehicle is a
    linear single-track model in its steady-state gain with a first-order lag:

    - lateral acceleration: ``a_y = G * delta_swh / i_steer`` with
      ``G = v^2 / (L + K_us v^2)`` [m/s^2 per rad road-wheel angle], lagged by ``tau_ay_s``
      (solved in closed form from rest, so there is no jump at t = 0);
    - reference torque (the steering-feel law of the supervisor): ``r = k_ref * a_y``
      [Nm per m/s^2];
    - rack force (rack load model: the front axle's share of the lateral force times the
      total trail, over the steering arm): ``F = -m l_r/L * n_trail/r_arm * a_y``; it acts
      against the steering direction (the self-aligning torque).

    With the defaults (30 deg at 0.5 Hz and 80 km/h) ``a_y`` peaks near 3.8 m/s^2, the
    reference near 0.77 Nm (the paper's Figure 12 shows about 0.8 Nm) and the rack force
    near 880 N (1500 kg x 0.5 x 0.04 m / 0.13 m = 231 N per m/s^2 of a_y).
    """

    amplitude_rad: float = math.radians(30.0)
    frequency_hz: float = 0.5
    speed_mps: float = 80.0 / 3.6
    wheelbase_m: float = 2.8
    understeer_rad_per_mps2: float = 0.0025
    steering_ratio: float = 16.0
    tau_ay_s: float = 0.1
    ref_nm_per_mps2: float = 0.2
    vehicle_mass_kg: float = 1500.0
    rear_axle_share: float = 0.5
    trail_m: float = 0.04
    steering_arm_m: float = 0.13

    def lateral_acceleration_mps2(self, t_s: ArrayLike) -> np.ndarray:
        """Lateral acceleration of the vehicle [m/s^2], same shape as ``t_s``."""
        t = np.asarray(t_s, dtype=float)
        v2 = self.speed_mps**2
        gain = v2 / (self.wheelbase_m + self.understeer_rad_per_mps2 * v2)
        a0 = gain * self.amplitude_rad / self.steering_ratio
        w, tau = 2.0 * math.pi * self.frequency_hz, self.tau_ay_s
        wt = w * tau
        # x' = (u - x)/tau, u = a0 sin(w t), x(0) = 0, solved exactly.
        return a0 / (1.0 + wt**2) * (np.sin(w * t) - wt * np.cos(w * t)
                                     + wt * np.exp(-np.maximum(t, 0.0) / tau))

    def driver_angle_rad(self, t_s: ArrayLike) -> np.ndarray:
        t = np.asarray(t_s, dtype=float)
        return self.amplitude_rad * np.sin(2.0 * math.pi * self.frequency_hz * t)

    def reference_nm(self, t_s: ArrayLike) -> np.ndarray:
        return self.ref_nm_per_mps2 * self.lateral_acceleration_mps2(t_s)

    def rack_force_n(self, t_s: ArrayLike) -> np.ndarray:
        per_ay = (self.vehicle_mass_kg * self.rear_axle_share
                  * self.trail_m / self.steering_arm_m)
        return -per_ay * self.lateral_acceleration_mps2(t_s)


STEP_FIGURES = ("overshoot_nm", "rise_time_s", "settling_time_s")
SINE_FIGURES = ("sine_max_deviation_nm",)
FREQUENCY_FIGURES = ("bandwidth_hz", "amplitude_ratio_min", "amplitude_ratio_max")
DISTURBANCE_FIGURES = ("peak_deviation_nm", "recovery_time_s")
STEERING_FIGURES = ("max_deviation_nm", "rms_deviation_nm")

#: Stepped-sine frequencies [Hz]: up to 40 Hz like the paper's 0.001-40 Hz sweep, dense around
#: the 16 Hz target and the 20 Hz goal, and from 2 to 6 Hz, where the hand wheel resonates on
#: the driver's arm (3.56 Hz): with 1, 2, 4, 6 Hz alone the interpolated band edge missed that
#: peak and overstated the linear band of PID (4.71 against 2.53 Hz), cascade (10.0 against
#: 4.5) and S/KS/T (3.40 against 2.44). The sines at 0.2, 1 and 3 Hz cover the low end.
FREQUENCIES_HZ = (1.0, 2.0, 2.5, 3.0, 3.5, 4.0, 5.0, 6.0, 8.0, 10.0, 12.0, 14.0, 16.0, 18.0, 20.0,
                  22.0, 25.0, 30.0, 35.0, 40.0)

_STEPPED = SteppedSine(
    name="frequency_response", duration_s=0.0, figures=FREQUENCY_FIGURES,
    description="1 Nm stepped sine, 1-40 Hz: amplitude ratio measured/reference",
    frequencies_hz=FREQUENCIES_HZ)

MANOEUVRES: dict[str, Manoeuvre] = {m.name: m for m in (
    ReferenceStep(name="step_1nm", duration_s=0.6, figures=STEP_FIGURES,
                  description="1 Nm reference step at 0.1 s"),
    ReferenceSine(name="sine_0.2hz", duration_s=10.0, figures=SINE_FIGURES,
                  description="1 Nm reference sine at 0.2 Hz, two periods", frequency_hz=0.2),
    ReferenceSine(name="sine_1hz", duration_s=3.0, figures=SINE_FIGURES,
                  description="1 Nm reference sine at 1 Hz, three periods", frequency_hz=1.0),
    ReferenceSine(name="sine_3hz", duration_s=2.0, figures=SINE_FIGURES,
                  description="1 Nm reference sine at 3 Hz, six periods", frequency_hz=3.0),
    SteppedSine(name=_STEPPED.name, duration_s=_STEPPED.segments()[-1][3],
                figures=_STEPPED.figures, description=_STEPPED.description,
                frequencies_hz=_STEPPED.frequencies_hz),
    DriverAngleStep(name="steer_step_20deg", duration_s=1.0, figures=DISTURBANCE_FIGURES,
                    description="driver steps the wheel angle by 20 deg at 0.1 s, reference 0"),
    RackForceStep(name="rack_force_500n", duration_s=1.0, figures=DISTURBANCE_FIGURES,
                  description="500 N rack force step at 0.1 s, reference 0"),
    SineSteering(name="sine_steering_0.5hz_80kph", duration_s=4.0, figures=STEERING_FIGURES,
                 description="driver steers a 30 deg sine at 0.5 Hz at 80 km/h (paper Fig. 12)"),
)}

#: The manoeuvres of the paper's Table 2, in table order.
TABLE2_MANOEUVRES = ("step_1nm", "sine_0.2hz", "sine_1hz", "sine_3hz", "frequency_response")


def get_manoeuvre(name: str) -> Manoeuvre:
    """The manoeuvre called ``name``.

    Raises
    ------
    ConfigError
        If no manoeuvre has that name (the message lists the known ones).
    """
    try:
        return MANOEUVRES[name]
    except KeyError:
        known = ", ".join(MANOEUVRES)
        raise ConfigError(f"unknown manoeuvre {name!r} (known: {known})") from None
