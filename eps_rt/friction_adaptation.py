"""On-line adaptation of the friction compensation's level: the reversal guard.

A friction feed-forward along the sign of the estimated velocity is positive feedback of that
sign: while the plant's own friction is at least as large, the plant dissipates it; when the
friction is lower than the compensation assumes (0 or 50 % of nominal), or the rotor side can
swing against a stuck rack (the detailed model's belt/screw compliance and backlash), the
loop hunts: the estimated velocity reverses again and again while the reference asks for no
reversal (docs/FRICTION.md section 10: 48-267 reversals in the 0.2 Hz sine against the
reference's 4; none at nominal friction on the four-mass model).

`ReversalGuard` counts exactly that signature. Every reversal of the reference rate (sign
change with hysteresis ``reference_rate_nm_per_s``) banks one credit, up to ``credit_max``;
every reversal of the velocity estimate (hysteresis ``velocity_radps``) spends one. A velocity
reversal without credit is unexplained by the reference when the reference stands (``|rate|``
within its hysteresis), or when the reference moves but does not reverse within ``window_s``
(the rotor may turn first: in the sine steering the driver turns the wheel, and the
reference, which follows the lateral acceleration, reverses 60 ms after the rotor). Each
unexplained reversal cuts the level by the fraction ``cut`` (``level <- (1 - cut) level``, not
below ``floor``). Between cuts the level returns to 1 (the artifact's designed share) with
the time constant ``recovery_s`` (backward-Euler first order), and each velocity reversal
that spends a credit (the loop reversing as the reference asks) restores the share
``restore`` of the way back to 1: a loop that tracks a moving reference again gets its
compensation back within a few reversals, not after ``recovery_s`` (in one bench session a
cut made when one manoeuvre stopped would otherwise weaken the next; docs/FRICTION.md
section 10, "Session carry-over"). The compensator multiplies its
whole output by the level before its own bounds, so the level never raises the output above
what the artifact's own parameters allow.

Cases the guard does not see (measured, section 10): over-compensation that does not hunt
(that is the estimator's part, `FrictionLevelEstimator`, at the next reversal), and
reversals the driver or a rack force causes while the reference stands (read as hunting:
the level drops, which leaves the LTI base's behaviour, never a larger output).

Only ``+ - * /`` and comparisons on floats: deterministic, bit-exact on replay; the state is
reset to level 1, no credit (the artifact's values) by `ReversalGuard.reset`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

#: Optional parameters of the guard: name -> (default, lower bound, lower bound inclusive,
#: upper bound or None, meaning). ``adaptation_cut = 0`` (the default) turns the guard off.
GUARD_PARAMETERS: dict[str, tuple[float, float, bool, float | None, str]] = {
    "adaptation_cut": (0.0, 0.0, True, 1.0,
                       "fraction of the level removed at an unexplained reversal, 1 (0: off)"),
    "adaptation_recovery_s": (10.0, 0.0, False, None,
                              "time constant of the level's return to 1, s"),
    "adaptation_floor": (0.0, 0.0, True, 1.0, "lowest level, 1"),
    "adaptation_velocity_radps": (2.0, 0.0, False, None,
                                  "hysteresis of a velocity-estimate reversal, rad/s"),
    "adaptation_reference_rate_nm_per_s": (0.05, 0.0, False, None,
                                           "hysteresis of a reference-rate reversal, Nm/s"),
    "adaptation_credit_max": (2.0, 0.0, True, 16.0,
                              "reference reversals banked as credit, integer"),
    "adaptation_window_s": (0.0, 0.0, True, 1.0,
                            "time a velocity reversal may wait for its reference reversal, s"),
    "adaptation_restore": (0.0, 0.0, True, 1.0,
                           "share of the way back to 1 that a credited reversal restores, 1"),
}


class ReversalGuard:
    """Level in ``[floor, 1]`` of the friction compensation, lowered when the loop hunts.

    Parameters
    ----------
    values : mapping
        Every key of `GUARD_PARAMETERS` (already validated by the compensator's factory).
    dt_s : float
        Sample time, s (> 0).
    """

    def __init__(self, values: Mapping[str, Any], dt_s: float) -> None:
        self.enabled = values["adaptation_cut"] > 0.0
        self._keep = 1.0 - values["adaptation_cut"]
        wdt = dt_s / values["adaptation_recovery_s"]
        self._a_rec = wdt / (1.0 + wdt)
        self._floor = values["adaptation_floor"]
        self._h_w = values["adaptation_velocity_radps"]
        self._h_r = values["adaptation_reference_rate_nm_per_s"]
        self._credit_max = int(values["adaptation_credit_max"])
        self._window = round(values["adaptation_window_s"] / dt_s)
        self._restore = values["adaptation_restore"]
        self.reset()

    def reset(self) -> None:
        """Level 1 (the artifact's share), no credit, no debt, hysteresis states undecided."""
        self.level = 1.0
        """Current level, 1 (multiplies the compensation's amplitude)."""
        self.credit = 0
        """Reference reversals not yet spent by a velocity reversal."""
        self.debt = 0
        """Velocity reversals waiting (at most ``window``) for a reference reversal."""
        self.cuts = 0
        """Unexplained reversals since the last reset (for logs and tests)."""
        self._countdown = 0
        self._s_w = 0
        self._s_r = 0

    def update(self, velocity_estimate_radps: float, reference_rate_nm_per_s: float) -> float:
        """This sample's level from the velocity estimate and the (filtered) reference rate.

        Parameters
        ----------
        velocity_estimate_radps : float
            The compensator's ``w_hat``, rad/s (finite).
        reference_rate_nm_per_s : float
            The filtered reference rate, Nm/s (finite).

        Returns
        -------
        float
            The level in ``[floor, 1]``.
        """
        if not self.enabled:
            return 1.0
        level = self.level + self._a_rec * (1.0 - self.level)
        rate, h_r = reference_rate_nm_per_s, self._h_r
        if (rate > h_r and self._s_r <= 0) or (rate < -h_r and self._s_r >= 0):
            if self._s_r != 0:
                if self.debt > 0:
                    self.debt -= 1  # a velocity reversal of the last window explained
                elif self.credit < self._credit_max:
                    self.credit += 1
            self._s_r = 1 if rate > 0.0 else -1
        w, h_w = velocity_estimate_radps, self._h_w
        if (w > h_w and self._s_w <= 0) or (w < -h_w and self._s_w >= 0):
            if self._s_w != 0:
                if self.credit > 0:  # the loop reversed as the reference asked
                    self.credit -= 1
                    level += self._restore * (1.0 - level)
                elif -h_r <= rate <= h_r:  # the reference stands: nothing can explain it
                    self.cuts += 1
                    level *= self._keep
                    if level < self._floor:
                        level = self._floor
                else:  # the reference moves: it may reverse within the window
                    if self.debt == 0:
                        self._countdown = self._window
                    self.debt += 1
            self._s_w = 1 if w > 0.0 else -1
        if self.debt > 0:
            if self._countdown > 0:
                self._countdown -= 1
            else:  # the window passed without a reference reversal: hunting
                while self.debt > 0:
                    self.debt -= 1
                    self.cuts += 1
                    level *= self._keep
                if level < self._floor:
                    level = self._floor
        self.level = level
        return level


#: Optional parameters of the friction-level estimator: name -> (default, lower bound, lower
#: bound inclusive, upper bound or None, meaning). ``estimator_gain = 0`` (the default) turns
#: it off.
ESTIMATOR_PARAMETERS: dict[str, tuple[float, float, bool, float | None, str]] = {
    "estimator_gain": (0.0, 0.0, True, 1.0,
                       "share of each reversal's sample taken into the estimate, 1 (0: off)"),
    "estimator_friction_nm": (1.0, 0.0, False, None,
                              "nominal motor-side Coulomb torque at the rotor (level 1), Nm"),
    "estimator_inertia_kgm2": (1.0, 0.0, False, None,
                               "rigid rack + nut + rotor inertia at the rotor, kgm2"),
    "estimator_torque_gain": (0.0, -math.inf, False, None,
                              "rotor torque per torsion-bar torque, 1"),
    "estimator_stiffness_nm_per_rad": (0.0, 0.0, True, None,
                                       "load stiffness at the rotor, Nm/rad"),
    "estimator_damping_nms_per_rad": (0.0, 0.0, True, None,
                                      "viscous damping at the rotor, Nms/rad"),
    "estimator_angle_leak_hz": (0.01, 0.0, False, None,
                                "corner of the leaky rotor-angle integrator, Hz"),
    "estimator_filter_hz": (20.0, 0.0, False, 500.0, "low-pass of the torque residual, Hz"),
    "estimator_delay_samples": (2.0, 1.0, True, 8.0,
                                "samples from a command to its torque on the rotor, integer"),
    "estimator_sliding_radps": (2.0, 0.0, False, None,
                                "rotor speed above which the rotor slides, rad/s"),
    "estimator_level_max": (1.0, 0.0, True, 1.0, "largest level the estimate may give, 1"),
    "estimator_settle_s": (0.03, 0.0, True, 1.0,
                           "sliding time in the new direction before the sample is taken, s"),
}


#: Largest magnitude of one reversal's level sample (a residual step of 20 T_nom).
SAMPLE_LIMIT = 10.0


class FrictionLevelEstimator:
    """Friction level (1 = the artifact's nominal) from the torque step at each reversal.

    The rigid-screw model referred to the rotor, ``J w' = u(k - delay) + k_T T - c theta - b
    w - F``, gives the torque ``F`` the model does not explain as the residual ``F_hat =
    LP[u(k - delay) + k_T T - c theta - b w - J w']`` (``w'`` the backward difference of the
    measured rotor velocity, ``theta`` its leaky integral, ``LP`` a first-order low-pass).
    Besides the friction it holds every load the model lacks (the tyre's aligning force in the
    sine steering is +-0.4 Nm at the rotor, four times the friction), but those are continuous
    in time while the Coulomb friction steps by ``2 T_c`` when the rotor reverses. So at each
    reversal (the rotor sliding faster than ``sliding_radps`` one way, later the other way) the
    sample is ``(F_before - F_after) s / (2 T_nom)`` (``s`` the old direction, ``F_before`` the
    residual of the last sliding sample, ``F_after`` after ``settle_s`` of uninterrupted
    sliding in the new direction, so that the residual's filter has settled; a rotor that
    stops or turns back earlier gives no sample), and
    the estimate moves by ``gain`` of the difference. It starts at 1 (the artifact's friction)
    and holds between reversals; the level is the estimate clamped to ``[0, level_max]``.
    ``u`` is the command the compensator saw (``u_lti + f``; the executor's limits bind only
    when the command saturates).
    """

    def __init__(self, values: Mapping[str, Any], dt_s: float) -> None:
        self._g = values["estimator_gain"]
        self.enabled = self._g > 0.0
        self._inv_2tnom = 0.5 / values["estimator_friction_nm"]
        self._j_dt = values["estimator_inertia_kgm2"] / dt_s
        self._k_t = values["estimator_torque_gain"]
        self._c = values["estimator_stiffness_nm_per_rad"]
        self._b = values["estimator_damping_nms_per_rad"]
        wdt = 2.0 * math.pi * values["estimator_angle_leak_hz"] * dt_s
        self._leak = 1.0 / (1.0 + wdt)
        wdt = 2.0 * math.pi * values["estimator_filter_hz"] * dt_s
        self._a = wdt / (1.0 + wdt)
        self._delay = int(values["estimator_delay_samples"])
        self._w_slide = values["estimator_sliding_radps"]
        self._level_max = values["estimator_level_max"]
        self._settle = round(values["estimator_settle_s"] / dt_s)
        self.dt_s = float(dt_s)
        self.reset()

    def reset(self) -> None:
        """Level 1 (the artifact's friction), residual and history to zero, no direction."""
        self._pending = -1  # samples of sliding since a reversal (-1: none pending)
        self._f_pending = 0.0
        self._s_pending = 0
        self.estimate = 1.0
        """Estimated friction level, 1 (unclamped)."""
        self.samples = 0
        """Reversals measured since the last reset."""
        self.friction_nm = 0.0
        """Last filtered residual ``F_hat``, Nm."""
        self._f_before = 0.0
        self._s = 0
        self._w_prev = 0.0
        self._theta = 0.0
        self._u_hist = [0.0] * self._delay  # u(k - delay) ... u(k - 1)

    @property
    def level(self) -> float:
        """The estimate clamped to ``[0, level_max]``."""
        e = self.estimate
        return 0.0 if e < 0.0 else self._level_max if e > self._level_max else e

    def update(self, torque_nm: float, rotor_velocity_radps: float) -> float:
        """This sample's level from the torsion-bar torque [Nm] and rotor velocity [rad/s]."""
        w = rotor_velocity_radps
        theta = self._leak * (self._theta + w * self.dt_s)
        residual = (self._u_hist[0] + self._k_t * torque_nm - self._c * theta - self._b * w
                    - self._j_dt * (w - self._w_prev))
        f_hat = self.friction_nm + self._a * (residual - self.friction_nm)
        if f_hat - f_hat == 0.0 and theta - theta == 0.0:
            self._theta, self._w_prev, self.friction_nm = theta, w, f_hat
            new = 1 if w > self._w_slide else -1 if w < -self._w_slide else 0
            if new != 0 and new == -self._s:  # a reversal: wait for the new sliding to settle
                self._pending, self._f_pending, self._s_pending = 0, self._f_before, self._s
            if self._pending >= 0:
                if new != -self._s_pending:  # the rotor left its new sliding: no sample
                    self._pending = -1
                elif self._pending >= self._settle:
                    sample = (self._f_pending - f_hat) * self._s_pending * self._inv_2tnom
                    # a step of more than 20 T_nom is a glitch, not friction; the clip also
                    # keeps the estimate finite whatever the (finite) inputs were
                    sample = -SAMPLE_LIMIT if sample < -SAMPLE_LIMIT else (
                        SAMPLE_LIMIT if sample > SAMPLE_LIMIT else sample)
                    self.estimate += self._g * (sample - self.estimate)
                    self.samples += 1
                    self._pending = -1
                else:
                    self._pending += 1
            if new != 0:
                self._s = new
                self._f_before = f_hat
        return self.level

    def record_command(self, u_nm: float) -> None:
        """The command of this sample (``u_lti + f``, Nm): it reaches the rotor ``delay`` later."""
        hist = self._u_hist
        del hist[0]
        hist.append(u_nm if u_nm - u_nm == 0.0 else 0.0)
