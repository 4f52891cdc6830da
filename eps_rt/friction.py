"""Friction compensation run beside the LTI controller (artifact key ``friction_compensation``).

An artifact may carry a ``friction_compensation`` object ``{"kind": KIND, ...parameters}``.
`make_compensator` turns it into a `FrictionCompensator`; `eps_rt.executor.ControllerExecutor`
calls its `~FrictionCompensator.step` every sample, adds the returned torque to the LTI output
and only then applies saturation, rate limit and anti-windup, so no compensator can push the
command past the limits. The kinds live in `KINDS` (kind name -> factory); an unknown kind is
refused when the artifact is loaded, before any frame is sent.

Kind ``coulomb_feedforward`` (`CoulombFeedforward`, README "Friction compensation"):
a model-based Coulomb/Stribeck torque in the direction the rotor moves, or is about to move::

    w_hat = g_w LP(w_meas) + k_ref LP(dr/dt) + k_e LP(d(T - r)/dt)   [rad/s]
    f     = (T_c + T_s / (1 + (w_hat / w_st)^2)) * sgn_s(dz(w_hat) / w_s)
            + T_rot * sgn_s(w_meas / w_rot)                           [Nm]

``LP`` a first-order low-pass, ``dr/dt`` the backward difference of the reference, ``k_ref``
the rotor velocity per reference rate when the driver holds the wheel (negative for this
plant), ``k_e`` the rotor velocity per rate of the torque error (torsion-bar kinematics), so
that ``w_hat`` knows the direction before the rack breaks away; ``sgn_s(x) = x / sqrt(1 +
x^2)`` the smooth sign, ``dz`` a dead band of ``velocity_deadband_radps``. ``T_c`` is meant for
the rack (through the filtered estimate), ``T_rot`` for what turns with the rotor (rotor and
ball nut, on the raw rotor velocity); docs/FRICTION.md has the measurements behind the
design's choice (rack only: more made the detailed model limit-cycle). ``f`` is clamped to
``+-limit_nm`` and moves by at most ``rate_limit_nm_per_s * dt`` per sample. With the optional
``adaptation_*`` keys (`eps_rt.friction_adaptation.GUARD_PARAMETERS`, off unless
``adaptation_cut > 0``), ``f`` is first multiplied by the level of a `ReversalGuard` in
``[floor, 1]``, cut when the velocity estimate reverses without the reference (hunting).

Kind ``disturbance_observer`` (`DisturbanceObserver`): a motor-side observer on the
rigid-screw model referred to the rotor, output ``-d_hat`` within its own bounds (studied; not
used by the design, see docs/FRICTION.md).

Only ``+ - * /`` and ``sqrt`` are used (all correctly rounded in IEEE 754), no libm
transcendental, so a replay reproduces every output bit for bit on any machine.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any, Protocol, runtime_checkable

from eps_rt.errors import ArtifactError, beyond_float, shown
from eps_rt.friction_adaptation import (
    ESTIMATOR_PARAMETERS,
    GUARD_PARAMETERS,
    FrictionLevelEstimator,
    ReversalGuard,
)

#: Every optional key of ``coulomb_feedforward``: the level adaptation's.
ADAPTATION_PARAMETERS = {**GUARD_PARAMETERS, **ESTIMATOR_PARAMETERS}
#: Of those, the ones that must be integers.
_INTEGER_KEYS = ("adaptation_credit_max", "estimator_delay_samples")


@runtime_checkable
class FrictionCompensator(Protocol):
    """A causal, deterministic compensator stepped once per controller sample."""

    def reset(self) -> None:
        """Forget all internal state (called by the executor's ``reset``)."""

    def step(
        self,
        torque_ref_nm: float,
        torque_nm: float,
        rotor_velocity_radps: float,
        u_lti_nm: float,
    ) -> float:
        """Compensation torque for this sample.

        Parameters
        ----------
        torque_ref_nm : float
            Steering-torque reference, Nm.
        torque_nm : float
            Measured torsion-bar torque, Nm.
        rotor_velocity_radps : float
            Measured rotor velocity, rad/s.
        u_lti_nm : float
            This sample's output of the LTI part, Nm (before limits).

        Returns
        -------
        float
            Additive motor-torque compensation, Nm. Must be finite for finite inputs; the
            executor treats a non-finite result like a non-finite input (safe hold).
        """
        ...


CompensatorFactory = Callable[[Mapping[str, Any], float], FrictionCompensator]

KINDS: dict[str, CompensatorFactory] = {}
"""Registered kinds: ``kind`` -> factory ``(spec, dt_s) -> FrictionCompensator``.

A factory validates its parameters and raises `ArtifactError` naming the bad key."""


def make_compensator(spec: Mapping[str, Any] | None, dt_s: float) -> FrictionCompensator | None:
    """Build the compensator an artifact describes.

    Parameters
    ----------
    spec : mapping or None
        The artifact's ``friction_compensation`` object; None for a pure LTI controller.
    dt_s : float
        Controller sample time, s.

    Returns
    -------
    FrictionCompensator or None
        None when ``spec`` is None.

    Raises
    ------
    ArtifactError
        ``spec`` is not an object with a string ``kind``, the kind is not supported, or its
        parameters are invalid.
    """
    if spec is None:
        return None
    if not isinstance(spec, Mapping):
        raise ArtifactError("friction_compensation must be an object with a 'kind'")
    kind = spec.get("kind")
    if not isinstance(kind, str):
        raise ArtifactError("friction_compensation has no string 'kind'")
    factory = KINDS.get(kind)
    if factory is None:
        known = ", ".join(sorted(KINDS)) or "none yet"
        raise ArtifactError(f"unsupported friction_compensation kind {shown(kind)} "
                            f"(supported: {known})")
    return factory(spec, dt_s)


#: Largest accepted ``limit_nm`` [Nm]: the +-10 Nm DBC range of
#: EPS_MotorTorqueCmd.MotorTorqueRequest (dbc/eps.dbc), the bound ``limits.torque_limit_nm``
#: is held to as well. The executor's torque limit would clip a larger compensation, but such
#: an artifact was designed for a command no frame can carry.
MOTOR_TORQUE_REQUEST_MAX_NM = 10.0

#: The output bounds every kind has: name -> (lower bound, inclusive, meaning).
OUTPUT_BOUNDS: dict[str, tuple[float, bool, str]] = {
    "limit_nm": (0.0, False, "bound of the compensator output, Nm"),
    "rate_limit_nm_per_s": (0.0, False, "bound of the output's rate, Nm/s"),
}


def _bounded(f: float, previous: float, step: float, limit: float) -> float:
    """``f`` clamped to ``+-limit`` and to ``previous +- step`` (the output's rate bound)."""
    low, high = previous - step, previous + step
    if low < -limit:
        low = -limit
    if high > limit:
        high = limit
    return low if f < low else high if f > high else f


# --- kind "coulomb_feedforward" ---------------------------------------------------------------

COULOMB_FEEDFORWARD = "coulomb_feedforward"

#: Parameters of ``coulomb_feedforward``: name -> (lower bound, lower bound inclusive, meaning).
COULOMB_PARAMETERS: dict[str, tuple[float, bool, str]] = {
    "coulomb_torque_nm": (0.0, True, "Coulomb friction torque referred to the rotor, Nm"),
    "stribeck_torque_nm": (0.0, True, "extra breakaway torque at standstill, Nm"),
    "stribeck_velocity_radps": (0.0, False, "rotor speed where the Stribeck part halves, rad/s"),
    "velocity_scale_radps": (0.0, False, "width of the smooth sign, rad/s"),
    "velocity_deadband_radps": (0.0, True, "no compensation while |w_hat| is below this, rad/s"),
    "velocity_filter_hz": (0.0, True, "low-pass of the measured rotor velocity, Hz (0: none)"),
    "measured_velocity_gain": (0.0, True, "weight of the measured rotor velocity in w_hat, 1"),
    "reference_rate_gain_rad_per_nm": (-math.inf, False,
                                       "rotor velocity per reference rate, rad/s per Nm/s"),
    "reference_rate_filter_hz": (0.0, False, "low-pass of the reference rate, Hz"),
    "error_rate_gain_rad_per_nm": (-math.inf, False,
                                   "rotor velocity per rate of (T - r), rad/s per Nm/s"),
    "error_rate_filter_hz": (0.0, False, "low-pass of the rate of (torque - reference), Hz"),
    "rotor_torque_nm": (0.0, True, "Coulomb torque on the raw rotor velocity's sign, Nm"),
    "rotor_velocity_scale_radps": (0.0, False, "width of that smooth sign, rad/s"),
    **OUTPUT_BOUNDS,
}


def smooth_sign(x: float) -> float:
    """``x / sqrt(1 + x^2)``: odd, in (-1, 1), slope 1 at 0, 0.95 at ``|x| = 3``.

    Algebraic instead of ``tanh`` so that only correctly rounded IEEE operations are used.
    Large ``|x|`` is evaluated as ``sign(x) / sqrt(1 + 1/x^2)`` to avoid overflow.
    """
    if -1.0 <= x <= 1.0:
        return x / math.sqrt(1.0 + x * x)
    inv = 1.0 / x
    return math.copysign(1.0, x) / math.sqrt(1.0 + inv * inv)


def lowpass_gain(f_hz: float, dt_s: float) -> float:
    """Gain ``a`` of ``y <- y + a (x - y)``: the backward-Euler first-order low-pass at f_hz.

    ``a = w dt / (1 + w dt)`` with ``w = 2 pi f``; 1 (no filter) for ``f_hz = 0``.
    """
    if f_hz == 0.0:
        return 1.0
    wdt = 2.0 * math.pi * f_hz * dt_s
    return wdt / (1.0 + wdt)


def _parameter(spec: Mapping[str, Any], key: str, table: Mapping[str, tuple[float, bool, str]],
               kind: str) -> float:
    """One validated number of a kind's spec (ArtifactError naming the kind and key)."""
    low, inclusive, meaning = table[key]
    if key not in spec:
        raise ArtifactError(f"friction_compensation ({kind}): missing '{key}' ({meaning})")
    value = spec[key]
    if beyond_float(value):                                   # math.isfinite would overflow
        raise ArtifactError(f"friction_compensation ({kind}): '{key}' = {beyond_float(value)}")
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ArtifactError(f"friction_compensation ({kind}): '{key}' must be a finite number,"
                            f" got {shown(value)}")
    if value < low or (value == low and not inclusive):
        relation = ">=" if inclusive else ">"
        raise ArtifactError(f"friction_compensation ({kind}): '{key}' must be {relation}"
                            f" {low:g}, got {shown(value)}")
    return float(value)


def _optional_parameters(spec: Mapping[str, Any], kind: str) -> dict[str, float]:
    """The adaptation's optional numbers (`ADAPTATION_PARAMETERS`), defaults where absent."""
    v = {}
    for key, (default, low, inclusive, high, meaning) in ADAPTATION_PARAMETERS.items():
        if key not in spec:
            v[key] = default
            continue
        v[key] = _parameter(spec, key, {key: (low, inclusive, meaning)}, kind)
        if high is not None and v[key] > high:
            raise ArtifactError(f"friction_compensation ({kind}): '{key}' must be <= {high:g},"
                                f" got {shown(spec[key])}")
    for key in _INTEGER_KEYS:
        if v[key] != int(v[key]):
            raise ArtifactError(f"friction_compensation ({kind}): '{key}' must be an integer,"
                                f" got {shown(spec[key])}")
    return v


def _parameters(spec: Mapping[str, Any], dt_s: float, kind: str,
                table: Mapping[str, tuple[float, bool, str]],
                filter_keys: tuple[str, ...],
                optional: tuple[str, ...] = ()) -> dict[str, float]:
    """Every number of a kind's spec, validated, after the checks all kinds share.

    Refuses (ArtifactError) a key outside ``table`` and ``optional`` (besides ``kind``,
    ``note``, ``design``),
    a ``dt_s`` that is not a positive finite number, any parameter `_parameter` refuses, a
    ``limit_nm`` above `MOTOR_TORQUE_REQUEST_MAX_NM`, and a
    filter frequency among ``filter_keys`` [Hz] at or above the Nyquist frequency ``0.5 /
    dt_s``. Returns ``{key: value}`` in the order of ``table``.
    """
    allowed = {"kind", "note", "design", *table, *optional}
    unknown = sorted(set(spec) - allowed)
    if unknown:
        raise ArtifactError(f"friction_compensation ({kind}): unknown key '{unknown[0]}'")
    if not (isinstance(dt_s, int | float) and math.isfinite(dt_s) and dt_s > 0.0):
        raise ArtifactError(f"friction_compensation: dt {dt_s!r} must be positive")
    v = {key: _parameter(spec, key, table, kind) for key in table}
    if v["limit_nm"] > MOTOR_TORQUE_REQUEST_MAX_NM:
        raise ArtifactError(f"friction_compensation ({kind}): 'limit_nm' = {v['limit_nm']:g} Nm"
                            f" beyond the +-{MOTOR_TORQUE_REQUEST_MAX_NM:g} Nm of"
                            f" MotorTorqueRequest (dbc/eps.dbc)")
    nyquist_hz = 0.5 / dt_s
    for key in filter_keys:
        if v[key] >= nyquist_hz:
            raise ArtifactError(f"friction_compensation ({kind}): '{key}' ="
                                f" {v[key]:g} Hz must be below Nyquist, {nyquist_hz:g} Hz")
    return v


class CoulombFeedforward:
    """Coulomb/Stribeck feed-forward from a smooth sign of the estimated rotor velocity.

    Parameters
    ----------
    spec : mapping
        ``{"kind": "coulomb_feedforward", ...}`` with every key of `COULOMB_PARAMETERS` (units
        in the names) and optional ``"note"`` and ``"design"`` (provenance, not used here).
    dt_s : float
        Controller sample time, s (> 0).

    Raises
    ------
    ArtifactError
        A key is missing, unknown, not a finite number or out of range; a filter frequency is
        not below the Nyquist frequency; ``coulomb_torque_nm + stribeck_torque_nm`` exceeds
        ``limit_nm``.

    Notes
    -----
    The output is always within ``+-limit_nm`` and changes by at most
    ``rate_limit_nm_per_s * dt_s`` per step, whatever the inputs; a non-finite input gives a
    non-finite output (the executor's safe hold) and leaves the state untouched.
    """

    def __init__(self, spec: Mapping[str, Any], dt_s: float) -> None:
        v = _parameters(spec, dt_s, COULOMB_FEEDFORWARD, COULOMB_PARAMETERS,
                        ("velocity_filter_hz", "reference_rate_filter_hz", "error_rate_filter_hz"),
                        tuple(ADAPTATION_PARAMETERS))
        v.update(_optional_parameters(spec, COULOMB_FEEDFORWARD))
        peak_nm = v["coulomb_torque_nm"] + v["stribeck_torque_nm"] + v["rotor_torque_nm"]
        if peak_nm > v["limit_nm"]:
            raise ArtifactError(f"friction_compensation ({COULOMB_FEEDFORWARD}): coulomb_torque"
                                f"_nm + stribeck_torque_nm + rotor_torque_nm = {peak_nm:g}"
                                f" exceeds limit_nm = {v['limit_nm']:g}")
        self.dt_s = float(dt_s)
        self.parameters = v
        self._tc = v["coulomb_torque_nm"]
        self._ts = v["stribeck_torque_nm"]
        self._inv_wst = 1.0 / v["stribeck_velocity_radps"]
        self._inv_ws = 1.0 / v["velocity_scale_radps"]
        self._w0 = v["velocity_deadband_radps"]
        self._t_rot = v["rotor_torque_nm"]
        self._inv_ws_rot = 1.0 / v["rotor_velocity_scale_radps"]
        self._a_w = lowpass_gain(v["velocity_filter_hz"], dt_s)
        self._a_r = lowpass_gain(v["reference_rate_filter_hz"], dt_s)
        self._k_ref = v["reference_rate_gain_rad_per_nm"]
        self._g_w = v["measured_velocity_gain"]
        self._k_e = v["error_rate_gain_rad_per_nm"]
        self._a_e = lowpass_gain(v["error_rate_filter_hz"], dt_s)
        self._inv_dt = 1.0 / dt_s
        self._limit = v["limit_nm"]
        self._df = v["rate_limit_nm_per_s"] * dt_s
        self.guard = ReversalGuard(v, dt_s)
        """The level adaptation (`eps_rt.friction_adaptation`); off when adaptation_cut = 0."""
        self.estimator = FrictionLevelEstimator(v, dt_s)
        """The friction-level estimate; off when estimator_gain = 0."""
        self.reset()

    def reset(self) -> None:
        """Filters to rest, level 1; the next step takes its reference as the previous one."""
        self.guard.reset()
        self.estimator.reset()
        self._w_f = 0.0
        self._rate_f = 0.0
        self._r_prev = math.nan
        self._t_prev = math.nan
        self._e_rate_f = 0.0
        self._out = 0.0
        self.velocity_estimate_radps = 0.0
        """``w_hat`` of the last step, rad/s (for logs and tests)."""

    def step(self, torque_ref_nm: float, torque_nm: float, rotor_velocity_radps: float,
             u_lti_nm: float) -> float:
        """Compensation torque for this sample, Nm (see the class notes for its bounds)."""
        r, t, w = torque_ref_nm, torque_nm, rotor_velocity_radps
        if not (r - r == 0.0 and t - t == 0.0 and w - w == 0.0):
            return math.nan
        r_prev = self._r_prev if self._r_prev == self._r_prev else r
        t_prev = self._t_prev if self._t_prev == self._t_prev else t
        dr = r - r_prev
        rate = dr * self._inv_dt
        rate_f = self._rate_f + self._a_r * (rate - self._rate_f)
        e_rate = ((t - t_prev) - dr) * self._inv_dt
        e_rate_f = self._e_rate_f + self._a_e * (e_rate - self._e_rate_f)
        w_f = self._w_f + self._a_w * (w - self._w_f)
        w_hat = self._g_w * w_f + self._k_ref * rate_f + self._k_e * e_rate_f
        if w_hat - w_hat != 0.0:  # overflow of huge but finite inputs: forget the previous
            self._r_prev = self._t_prev = math.nan  # sample, the next rate starts afresh
            return math.nan
        self._r_prev, self._t_prev, self._rate_f, self._w_f = r, t, rate_f, w_f
        self._e_rate_f = e_rate_f
        self.velocity_estimate_radps = w_hat
        amplitude = self._tc
        if self._ts > 0.0:
            x = w_hat * self._inv_wst
            amplitude += self._ts / (1.0 + x * x) if -1e150 < x < 1e150 else 0.0
        excess = w_hat - self._w0 if w_hat > self._w0 else (
            w_hat + self._w0 if w_hat < -self._w0 else 0.0)
        f = amplitude * smooth_sign(excess * self._inv_ws)
        if self._t_rot > 0.0:
            f += self._t_rot * smooth_sign(w * self._inv_ws_rot)
        if self.guard.enabled:
            f *= self.guard.update(w_hat, rate_f)
        estimator = self.estimator
        if estimator.enabled:
            f *= estimator.update(t, w)
        f = _bounded(f, self._out, self._df, self._limit)
        if estimator.enabled:
            estimator.record_command(u_lti_nm + f)
        self._out = f
        return f


KINDS[COULOMB_FEEDFORWARD] = CoulombFeedforward


# --- kind "disturbance_observer" --------------------------------------------------------------

DISTURBANCE_OBSERVER = "disturbance_observer"

#: Parameters of ``disturbance_observer``: name -> (lower bound, inclusive, meaning).
OBSERVER_PARAMETERS: dict[str, tuple[float, bool, str]] = {
    "inertia_kgm2": (0.0, False, "rigid rack + nut + rotor inertia referred to the rotor, kgm2"),
    "torque_gain": (-math.inf, False, "rotor torque per torsion-bar torque, i_pin/(i_bsd i_bel)"),
    "stiffness_nm_per_rad": (0.0, True, "load stiffness referred to the rotor, Nm/rad"),
    "damping_nms_per_rad": (0.0, True, "viscous damping referred to the rotor, Nms/rad"),
    "angle_leak_hz": (0.0, False, "corner of the leaky rotor-angle integrator, Hz"),
    "filter_hz": (0.0, False, "bandwidth of the observer's low-pass Q, Hz"),
    "delay_samples": (0.0, True, "samples from a command to its torque on the rotor beyond "
                                 "the backward difference's one (u(k - 1 - delay)), integer"),
    **OUTPUT_BOUNDS,
}


class DisturbanceObserver:
    """Disturbance observer on the motor side: estimates and cancels the unknown rotor torque.

    Model (the rigid-screw, three-mass reduction referred to the rotor, driver side replaced by
    the measured torsion-bar torque ``T``)::

        J w' = u(k - 1 - delay) + k_T T - c theta - b w + d

    The estimate ``d_hat = Q [J w' - u(k - 1 - delay) - k_T T + c theta + b w]`` with ``w'``
    the backward difference ``(w_k - w_(k-1)) / dt`` of the measured rotor velocity (the mean
    acceleration over the last sample, which the command of that sample's start drives:
    hence the 1; ``delay`` = ``delay_samples`` counts the samples beyond it, so the shipped
    2 pairs it with ``u(k - 3)``, unlike ``estimator_delay_samples`` of the friction-level
    estimator, which counts from ``k``), ``theta`` a leaky integral of it and ``Q`` a
    first-order low-pass at ``filter_hz``; the output is ``-d_hat``, clamped to
    ``+-limit_nm`` and rate-limited. ``u`` is this compensator's record of ``u_lti + f`` (the
    executor's limits are not seen here; they bind only when the command saturates).

    Parameters, errors and the bounds of the output as `CoulombFeedforward`.
    """

    def __init__(self, spec: Mapping[str, Any], dt_s: float) -> None:
        v = _parameters(spec, dt_s, DISTURBANCE_OBSERVER, OBSERVER_PARAMETERS,
                        ("filter_hz", "angle_leak_hz"))
        delay = v["delay_samples"]
        if delay != int(delay) or delay > 8:
            raise ArtifactError(f"friction_compensation ({DISTURBANCE_OBSERVER}): "
                                f"'delay_samples' must be an integer 0-8, got "
                                f"{shown(spec['delay_samples'])}")
        self.dt_s = float(dt_s)
        self.parameters = v
        self._j_dt = v["inertia_kgm2"] / dt_s
        self._k_t = v["torque_gain"]
        self._c = v["stiffness_nm_per_rad"]
        self._b = v["damping_nms_per_rad"]
        self._leak = 1.0 - lowpass_gain(v["angle_leak_hz"], dt_s)
        self._a = lowpass_gain(v["filter_hz"], dt_s)
        self._delay = int(delay)
        self._limit = v["limit_nm"]
        self._df = v["rate_limit_nm_per_s"] * dt_s
        self.reset()

    def reset(self) -> None:
        """Estimate, angle and command history to zero; the next step starts the difference."""
        self._w_prev = math.nan
        self._theta = 0.0
        self._d_hat = 0.0
        self._out = 0.0
        self._u_hist = [0.0] * (self._delay + 1)

    def step(self, torque_ref_nm: float, torque_nm: float, rotor_velocity_radps: float,
             u_lti_nm: float) -> float:
        """Compensation torque for this sample, Nm, within ``+-limit_nm`` and the rate bound."""
        t, w, u = torque_nm, rotor_velocity_radps, u_lti_nm
        if not (t - t == 0.0 and w - w == 0.0 and u - u == 0.0):
            return math.nan
        w_prev = self._w_prev if self._w_prev == self._w_prev else w
        w_mid = 0.5 * (w + w_prev)
        theta = self._leak * self._theta + w_mid * self.dt_s
        u_applied = self._u_hist[0]
        raw = (self._j_dt * (w - w_prev) - u_applied - self._k_t * t + self._c * theta
               + self._b * w_mid)
        d_hat = self._d_hat + self._a * (raw - self._d_hat)
        if d_hat - d_hat != 0.0 or theta - theta != 0.0:
            return math.nan
        f = _bounded(-d_hat, self._out, self._df, self._limit)
        self._w_prev, self._theta, self._d_hat, self._out = w, theta, d_hat, f
        hist = self._u_hist
        del hist[0]
        hist.append(u + f)
        return f


KINDS[DISTURBANCE_OBSERVER] = DisturbanceObserver
