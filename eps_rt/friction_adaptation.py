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
the time constant ``recovery_s`` (backward-Euler first order). The compensator multiplies its
whole output by the level before its own bounds, so the level never raises the output above
what the artifact's own parameters allow.

Cases the guard does not see (measured, section 10): over-compensation that does not hunt
(the detailed model at 50 % friction tracks the 1 Hz sine 0.025 Nm worse than the LTI base
with no extra reversal), and reversals the driver causes while the reference stands (read as
hunting: the level drops, which leaves the LTI base's behaviour, never a larger output).

Only ``+ - * /`` and comparisons on floats: deterministic, bit-exact on replay; the state is
reset to level 1, no credit (the artifact's values) by `ReversalGuard.reset`.
"""

from __future__ import annotations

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
                if self.credit > 0:
                    self.credit -= 1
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
