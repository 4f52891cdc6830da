"""Dynamic prediction of the rack velocity for the friction feed-forward (docs/FRICTION.md 12).

Usage::

    python scripts/friction_predict.py [--phase] [--quick] [--sweep NAME ...] [--robust NAME ...]

Question: the committed ``coulomb_feedforward`` (``hinf_modified_fc``) flips the rack's Coulomb
torque on a smooth sign of ``w_hat = g_w LP(w) + k_ref LP(dr/dt) + k_e LP(d(T - r)/dt)``, with a
static ``k_ref`` (wheel held by a spring). At 3 Hz the hand wheel resonates on the driver's arm
(3.56 Hz), so the rack reverses about 75 deg after the reference's peak and the static
prediction flips too early. Does a dynamic prediction time the flip better?

Predictions of the rotor velocity the reference needs, each a causal filter of ``r`` at the
artifact's 1 ms (`ArmPrediction`, `ClosedLoopPrediction`):

- ``arm``: the required rack motion ``x_req = (phi_req - r / c_tse) / i_pin`` with
  ``phi_req = -(1 + s b_tse / c_tse) r / (J_swh s^2 + (b_arm + b_swh) s + c_arm)`` (the wheel on
  the driver's arm, driven by the torsion-bar torque ``r``, the column friction left out), the
  rotor velocity ``i_bsd i_bel x_req'``; the rate ``dr/dt`` is the backward difference through
  the compensator's own 20 Hz low-pass (the CAN reference is a 10 ms staircase), the arm part
  discretised by Tustin. At DC it is the static ``k_ref``. Arm parameters from the parameter
  set, optionally scaled (robustness: the real driver is not the model);
- ``loop``: the rotor velocity of the closed loop's linear model: the linear four-mass plant
  (PT1 included, ZOH at 1 ms, driver arm holding the wheel) with the compensated artifact's
  LTI part (prefilter included) and the loop's one sample of delay, driven by ``r``,
  optionally some samples ahead (``lead``), or that model's rack velocity referred to the
  rotor (``output = rack``).

`PredictiveFeedforward` is `eps_rt.friction.CoulombFeedforward` (the committed spec of
``hinf_modified_fc``, adaptation included) with ``g_p w_pred`` added to ``w_hat``; the study
installs it as the executor's compensator (a scratch prototype, not a runtime kind). Every
figure from `controllers.friction_sweep.evaluate_point` (`controllers.simulate` closed loops of
the runtime executor with one sample of delay, `eps_rt.evaluation`), the rule from
`controllers.friction_design.default_rule`.

``--phase``: where the predictions, the rack and the compensation reverse in the 3 Hz sine.
``--quick``: the variants at nominal friction on the four-mass model (Table 2 and the bump),
and a few of them on the base's LTI part without the compensated artifact's reference
prefilter.
``--sweep NAME``: base, committed fc and the named variants at 50/100/150 % on both models,
then `default_rule` for each. ``--robust NAME``: the named variants with each arm parameter of
the prediction off by +-20 %, and, the other way round, the plant's arm off by +-20 % with
the nominal prediction (base and fc on the same plants beside them).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from collections.abc import Callable

import numpy as np

from bench_sim.linear import four_mass_model, zoh_discretise
from bench_sim.params import EpsParams, load_params, scale_friction
from controllers.friction_design import ELEMENTS, coulomb_torque_at_rotor_nm, default_rule
from controllers.friction_sweep import STEERING, _lti_part, evaluate_point
from controllers.simulate import executor_for
from eps_rt.artifact import Artifact, dumps_artifact, load_artifact, parse_artifact
from eps_rt.friction import CoulombFeedforward, _bounded, lowpass_gain, smooth_sign

#: Table 2 manoeuvres and the sine steering (the rule's figures and the bump; the two
#: disturbance manoeuvres of the sweep count for no target).
MANOEUVRES = ("step_1nm", "sine_0.2hz", "sine_1hz", "sine_3hz", "frequency_response", STEERING)
COLS = (("step_1nm:overshoot_nm", "Omax"), ("step_1nm:rise_time_s", "tris"),
        ("step_1nm:settling_time_s", "tset"), ("sine_0.2hz:sine_max_deviation_nm", "0.2Hz"),
        ("sine_1hz:sine_max_deviation_nm", "1Hz"), ("sine_3hz:sine_max_deviation_nm", "3Hz"),
        ("frequency_response:bandwidth_hz", "band"), ("discontinuity_nm", "bump"))
SHORT = {"step_1nm:overshoot_nm": "Omax", "step_1nm:settling_time_s": "tset",
         "step_1nm:rise_time_s": "tris", "sine_0.2hz:sine_max_deviation_nm": "0.2Hz",
         "sine_1hz:sine_max_deviation_nm": "1Hz", "sine_3hz:sine_max_deviation_nm": "3Hz",
         "frequency_response:bandwidth_hz": "band"}


class ArmPrediction:
    """Rotor velocity [rad/s] the reference needs with the wheel on the driver's arm.

    Parameters
    ----------
    p : EpsParams
        Source of J_swh, c_arm, b_arm (+ b_swh), c_tse, b_tse and the ratios.
    dt_s : float
        Sample time, s.
    rate_filter_hz : float
        Corner of the first-order low-pass on the reference's backward difference, Hz.
    scale : dict, optional
        Factors on ``j_swh``, ``c_arm``, ``b_arm`` of the prediction model (not the plant).
    """

    def __init__(self, p: EpsParams, dt_s: float, rate_filter_hz: float = 20.0,
                 scale: dict | None = None) -> None:
        s = {"j_swh": 1.0, "c_arm": 1.0, "b_arm": 1.0, **(scale or {})}
        j = p.j_swh_kgm2 * s["j_swh"]
        c = p.c_arm_nm_per_rad * s["c_arm"]
        b = p.b_arm_nms_per_rad * s["b_arm"] + p.b_swh_nms_per_rad
        tau = p.b_tse_nms_per_rad / p.c_tse_nm_per_rad
        self.gain = p.i_bsd_rad_per_m * p.i_bel / p.i_pin_rad_per_m
        self.direct = -1.0 / p.c_tse_nm_per_rad
        # Tustin of -(1 + s tau) / (j s^2 + b s + c): H(z) = (n0 + n1 z^-1 + n2 z^-2) /
        # (1 + d1 z^-1 + d2 z^-2), s = k (1 - z^-1) / (1 + z^-1), k = 2 / dt
        k = 2.0 / dt_s
        a0, a1, a2 = j * k * k + b * k + c, 2.0 * (c - j * k * k), j * k * k - b * k + c
        m0, m1, m2 = -(1.0 + tau * k), -2.0, -(1.0 - tau * k)
        self.n = (m0 / a0, m1 / a0, m2 / a0)
        self.d = (a1 / a0, a2 / a0)
        self.a_r = lowpass_gain(rate_filter_hz, dt_s)
        self.inv_dt = 1.0 / dt_s
        self.reset()

    def reset(self) -> None:
        self.r_prev = math.nan
        self.rate_f = 0.0
        self.x1 = self.x2 = 0.0   # transposed direct form II states

    def step(self, r: float) -> float:
        r_prev = self.r_prev if self.r_prev == self.r_prev else r
        self.r_prev = r
        self.rate_f += self.a_r * ((r - r_prev) * self.inv_dt - self.rate_f)
        u = self.rate_f
        n0, n1, n2 = self.n
        d1, d2 = self.d
        y = n0 * u + self.x1
        self.x1 = n1 * u - d1 * y + self.x2
        self.x2 = n2 * u - d2 * y
        return self.gain * (y + self.direct * u)


class ClosedLoopPrediction:
    """Rotor velocity [rad/s] of the closed loop's linear model, driven by the reference.

    Plant: `bench_sim.linear.four_mass_model` (PT1, driver arm holding the wheel), ZOH at
    ``dt_s``; controller: the artifact's A, B, C, D (inputs r, T, w); the command applied one
    sample later, as in `controllers.simulate.simulate`. ``lead_samples``: the model's rotor
    velocity that many samples ahead with the reference held (a command computed now acts on
    the rotor from the next sample on, behind the 1 ms PT1: 2 samples is the loop's own lag).
    """

    def __init__(self, p: EpsParams, artifact: Artifact, scale: dict | None = None,
                 lead_samples: int = 0, output: str = "rotor") -> None:
        s = {"j_swh": 1.0, "c_arm": 1.0, "b_arm": 1.0, **(scale or {})}
        q = dataclasses.replace(p, j_swh_kgm2=p.j_swh_kgm2 * s["j_swh"],
                                c_arm_nm_per_rad=p.c_arm_nm_per_rad * s["c_arm"],
                                b_arm_nms_per_rad=p.b_arm_nms_per_rad * s["b_arm"])
        lin = four_mass_model(q).select(["motor_torque_req_nm"],
                                        ["torque_nm", "rotor_velocity_radps",
                                         "rack_velocity_mps"])
        ad, bd = zoh_discretise(lin.A, lin.B, artifact.dt_s)
        cp = np.asarray(lin.C)[:2]
        # the predicted output: the rotor velocity, or the rack's referred to the rotor
        c_out = (np.asarray(lin.C)[1] if output == "rotor" else
                 np.asarray(lin.C)[2] * p.i_bsd_rad_per_m * p.i_bel)
        ac, bc, cc, dc = artifact.A, artifact.B, artifact.C, artifact.D
        n_p, n_c = ad.shape[0], ac.shape[0]
        n = n_p + n_c + 1
        a = np.zeros((n, n))
        b = np.zeros(n)
        a[:n_p, :n_p] = ad
        a[:n_p, -1] = bd[:, 0]
        a[n_p:n_p + n_c, :n_p] = bc[:, 1:] @ cp
        a[n_p:n_p + n_c, n_p:n_p + n_c] = ac
        b[n_p:n_p + n_c] = bc[:, 0]
        a[-1, :n_p] = (dc[:, 1:] @ cp)[0]
        a[-1, n_p:n_p + n_c] = cc[0]
        b[-1] = dc[0, 0]
        if np.max(np.abs(np.linalg.eigvals(a))) >= 1.0:
            raise SystemExit("closed-loop prediction model is unstable")
        self.a, self.b = a, b
        # output d samples ahead with the reference held: c A^d x + c (sum_{i<d} A^i) b r
        c_full = np.zeros(n)
        c_full[:n_p] = c_out
        power, acc = np.eye(n), np.zeros((n, n))
        for _ in range(int(lead_samples)):
            acc += power
            power = power @ a
        self.c, self.c_r = c_full @ power, float(c_full @ acc @ b)
        self.reset()

    def reset(self) -> None:
        self.x = np.zeros(self.a.shape[0])

    def step(self, r: float) -> float:
        w = float(self.c @ self.x) + self.c_r * r
        self.x = self.a @ self.x + self.b * r
        return w


class PredictiveFeedforward(CoulombFeedforward):
    """`CoulombFeedforward` with ``g_p w_pred`` added to its velocity estimate ``w_hat``."""

    def __init__(self, spec: dict, dt_s: float, predictor, prediction_gain: float,
                 split_torque_nm: float = 0.0) -> None:
        self.predictor = predictor
        self.prediction_gain = float(prediction_gain)
        self.split_torque_nm = float(split_torque_nm)
        super().__init__(spec, dt_s)
        if self._ts or self._w0 or self._t_rot:
            raise SystemExit("the study's copy of step has no Stribeck, dead band or rotor path")

    def reset(self) -> None:
        super().reset()
        self.predictor.reset()

    def step(self, torque_ref_nm: float, torque_nm: float, rotor_velocity_radps: float,
             u_lti_nm: float) -> float:
        """As `CoulombFeedforward.step` (a copy) with the prediction term in ``w_hat``."""
        r, t, w = torque_ref_nm, torque_nm, rotor_velocity_radps
        if not (r - r == 0.0 and t - t == 0.0 and w - w == 0.0):
            return math.nan
        w_pred = self.predictor.step(r)
        r_prev = self._r_prev if self._r_prev == self._r_prev else r
        t_prev = self._t_prev if self._t_prev == self._t_prev else t
        dr = r - r_prev
        rate_f = self._rate_f + self._a_r * (dr * self._inv_dt - self._rate_f)
        e_rate = ((t - t_prev) - dr) * self._inv_dt
        e_rate_f = self._e_rate_f + self._a_e * (e_rate - self._e_rate_f)
        w_f = self._w_f + self._a_w * (w - self._w_f)
        w_hat = self._g_w * w_f + self._k_ref * rate_f + self._k_e * e_rate_f
        if self.split_torque_nm == 0.0:
            w_hat += self.prediction_gain * w_pred
        self._r_prev, self._t_prev, self._rate_f, self._w_f = r, t, rate_f, w_f
        self._e_rate_f = e_rate_f
        self.velocity_estimate_radps = w_hat
        f = self._tc * smooth_sign(w_hat * self._inv_ws)
        if self.split_torque_nm > 0.0:  # a second, pure feed-forward channel on w_pred alone
            f += self.split_torque_nm * smooth_sign(self.prediction_gain * w_pred * self._inv_ws)
        if self.guard.enabled:
            f *= self.guard.update(w_hat, rate_f)
        if self.estimator.enabled:
            f *= self.estimator.update(t, w)
        f = _bounded(f, self._out, self._df, self._limit)
        if self.estimator.enabled:
            self.estimator.record_command(u_lti_nm + f)
        self._out = f
        return f


def variant_executor(fc: Artifact, p_model: EpsParams, how: dict):
    """A fresh executor of ``fc`` whose compensator is the predictive variant ``how``.

    ``how``: ``pred`` (``arm`` or ``loop``), ``gain`` g_p, optional ``g_w`` and ``k_e_factor``
    (multiply the committed measured-velocity gain and error-rate gain), ``rate_hz`` (arm
    prediction's rate filter), ``scale`` (arm parameters of the prediction model), ``tc``
    (``rack``: the full rack Coulomb torque at the rotor instead of the committed share 0.53
    of it; ``all``: rack, ball nut and rotor, the whole motor-side Coulomb torque), ``split``
    (``rack`` or ``all``: the committed channel unchanged, and what the committed share leaves
    of that Coulomb torque in a second channel on the sign of ``w_pred`` alone).
    """
    ex = executor_for(fc)
    spec = dict(fc.friction_compensation)
    if "tc" in how:  # the parameter set's Coulomb torque, not a share of it
        elements = {"rack": ("rack",), "all": ELEMENTS}[how["tc"]]
        spec["coulomb_torque_nm"] = coulomb_torque_at_rotor_nm(p_model, elements)
    spec["measured_velocity_gain"] = spec["measured_velocity_gain"] * how.get("g_w", 1.0)
    spec["error_rate_gain_rad_per_nm"] = (spec["error_rate_gain_rad_per_nm"]
                                          * how.get("k_e_factor", 1.0))
    if how["pred"] == "arm":
        pred = ArmPrediction(p_model, fc.dt_s, how.get("rate_hz", 20.0), how.get("scale"))
    else:
        pred = ClosedLoopPrediction(p_model, _lti_part(fc), how.get("scale"), how.get("lead", 0),
                                    how.get("output", "rotor"))
    split = 0.0
    if "split" in how:  # the rest of the parameter set's Coulomb torque on w_pred's sign
        elements = {"rack": ("rack",), "all": ELEMENTS}[how["split"]]
        split = coulomb_torque_at_rotor_nm(p_model, elements) - spec["coulomb_torque_nm"]
    ex._friction = PredictiveFeedforward(spec, fc.dt_s, pred, how["gain"], split)
    return ex


#: Variants of the quick table: label -> how.
VARIANTS: dict[str, dict] = {
    "arm, g_p 0.25": {"pred": "arm", "gain": 0.25},
    "arm, g_p 0.5": {"pred": "arm", "gain": 0.5},
    "arm, g_p 1": {"pred": "arm", "gain": 1.0},
    "arm, g_p 1, rate filter 60 Hz": {"pred": "arm", "gain": 1.0, "rate_hz": 60.0},
    "arm alone (g_w 0, k_e 0), g_p 1": {"pred": "arm", "gain": 1.0, "g_w": 0.0,
                                        "k_e_factor": 0.0},
    "arm + error rate (g_w 0), g_p 1": {"pred": "arm", "gain": 1.0, "g_w": 0.0},
    "loop, g_p 0.5": {"pred": "loop", "gain": 0.5},
    "loop, g_p 1": {"pred": "loop", "gain": 1.0},
    "loop alone (g_w 0, k_e 0), g_p 1": {"pred": "loop", "gain": 1.0, "g_w": 0.0,
                                         "k_e_factor": 0.0},
    "loop + error rate (g_w 0), g_p 1": {"pred": "loop", "gain": 1.0, "g_w": 0.0},
    "arm alone, full rack T_c": {"pred": "arm", "gain": 1.0, "g_w": 0.0, "k_e_factor": 0.0,
                                 "tc": "rack"},
    "arm alone, full motor-side T_c": {"pred": "arm", "gain": 1.0, "g_w": 0.0,
                                       "k_e_factor": 0.0, "tc": "all"},
    "loop alone, full rack T_c": {"pred": "loop", "gain": 1.0, "g_w": 0.0, "k_e_factor": 0.0,
                                  "tc": "rack"},
    "loop alone, full motor-side T_c": {"pred": "loop", "gain": 1.0, "g_w": 0.0,
                                        "k_e_factor": 0.0, "tc": "all"},
    **{f"loop alone, full rack T_c, lead {d}": {"pred": "loop", "gain": 1.0, "g_w": 0.0,
                                                 "k_e_factor": 0.0, "tc": "rack", "lead": d}
       for d in (2, 5, 10)},
    **{f"loop g_p 1, lead {d}": {"pred": "loop", "gain": 1.0, "lead": d} for d in (2, 5, 10)},
    **{f"split {pr}{f', lead {d}' if d else ''}, rest of {rest}": {
        "pred": pr, "gain": 1.0, "split": rest, "lead": d}
       for pr, d in (("arm", 0), ("loop", 0), ("loop", 5), ("loop", 10))
       for rest in ("rack", "all")},
    **{f"loop rack velocity, g_p 1, lead {d}": {"pred": "loop", "gain": 1.0, "lead": d,
                                                 "output": "rack"} for d in (0, 5)},
    **{f"loop rack velocity alone, full rack T_c, lead {d}": {
        "pred": "loop", "gain": 1.0, "g_w": 0.0, "k_e_factor": 0.0, "tc": "rack", "lead": d,
        "output": "rack"} for d in (0, 5, 10)},
    "arm g_p 1, full rack T_c": {"pred": "arm", "gain": 1.0, "tc": "rack"},
    "loop g_p 1, full rack T_c": {"pred": "loop", "gain": 1.0, "tc": "rack"},
}


#: Variants also measured on the base's LTI part without the reference prefilter.
ON_BASE = ("arm, g_p 1", "loop g_p 1, lead 5", "arm alone, full rack T_c",
           "loop alone, full rack T_c, lead 10")


def _fmt(v: float) -> str:
    if not math.isfinite(v):
        return "inf" if v == math.inf else "nan"
    return f"{v:.1f}" if v >= 10.0 else f"{v:.3f}"


def line(label: str, row: dict) -> str:
    misses = ", ".join(SHORT.get(m, m) for m in row["misses"]) or "none"
    return f"| {label} | " + " | ".join(_fmt(row[k]) for k, _ in COLS) + f" | {misses} |"


def head(first: str) -> str:
    return (f"| {first} | " + " | ".join(c for _, c in COLS) + " | misses |\n|"
            + "---|" * (len(COLS) + 2 + first.count("|")))


def point(make: Callable[[], object], model: str, p: EpsParams) -> dict:
    """`evaluate_point` on a fresh executor (``simulate`` resets it for every manoeuvre)."""
    return evaluate_point(make(), model, p, MANOEUVRES)


def crossings_deg(x: np.ndarray, t_s: np.ndarray, f_hz: float, t_from_s: float) -> list[int]:
    """Reference phases [deg] at which ``x`` crosses zero after ``t_from_s`` (sine reference)."""
    k = np.nonzero((x[1:] * x[:-1] <= 0.0) & (x[1:] != x[:-1]) & (t_s[1:] >= t_from_s))[0] + 1
    return [round((t_s[i] * f_hz * 360.0) % 360.0) for i in k]


def phase_table(p: EpsParams, fc: Artifact) -> None:
    """Where each prediction, and the rack and the committed compensation on the friction
    plant, reverse in the 3 Hz sine (last second; reference peak at 90 deg)."""
    from bench_sim.nonlinear import FourMassPlant
    from eps_rt.manoeuvres import get_manoeuvre

    m = get_manoeuvre("sine_3hz")
    t = m.time_grid(fc.dt_s)
    ref = m.reference_nm(t)
    t_from = t[-1] - 1.0
    print("## 12d. Reversals in the 3 Hz sine, reference phase deg (peak at 90)\n\n"
          "| signal | reversals |\n|---|---|")
    preds = {"arm prediction (friction-free, linear)": ArmPrediction(p, fc.dt_s)}
    for d in (0, 5, 10):
        preds[f"loop prediction, lead {d}"] = ClosedLoopPrediction(p, _lti_part(fc),
                                                                    lead_samples=d)
    for label, pred in preds.items():
        pred.reset()
        w = np.array([pred.step(float(r)) for r in ref])
        print(f"| {label} | {crossings_deg(w, t, 3.0, t_from)} |")
    ratio = p.i_bsd_rad_per_m * p.i_bel
    for label, make in (("hinf_modified_fc", lambda: executor_for(fc)),
                        ("loop g_p 1, lead 5", lambda: variant_executor(
                            fc, p, VARIANTS["loop g_p 1, lead 5"])),
                        ("arm alone, full rack T_c", lambda: variant_executor(
                            fc, p, VARIANTS["arm alone, full rack T_c"]))):
        plant, ex = FourMassPlant(p), make()
        plant.reset()
        ex.reset(float(ref[0]), plant.torque_nm, plant.rotor_velocity_radps, 0.0)
        rack, comp, applied = np.zeros(t.size), np.zeros(t.size), 0.0
        stuck = np.zeros(t.size, dtype=bool)
        for k in range(t.size):
            v = plant.true_state()["rack_velocity_mps"]
            rack[k], stuck[k] = v * ratio, abs(v) < p.v96_rac_mps
            u = ex.step(float(ref[k]), plant.torque_nm, plant.rotor_velocity_radps)
            comp[k] = ex.last_friction_nm
            plant.advance(fc.dt_s, applied, 0.0, 0.0)
            applied = u
        last = t >= t_from
        print(f"| {label}: rack velocity | {crossings_deg(rack, t, 3.0, t_from)} |")
        print(f"| {label}: compensation torque | {crossings_deg(comp, t, 3.0, t_from)} |")
        print(f"| {label}: time with rack below v96, ms per reversal |"
              f" {1e3 * fc.dt_s * np.count_nonzero(stuck & last) / 6:.0f} |")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="variants at nominal friction")
    ap.add_argument("--sweep", nargs="*", default=[], metavar="NAME",
                    help="variants (labels of VARIANTS) for the sweep and default_rule")
    ap.add_argument("--robust", nargs="*", default=[], metavar="NAME",
                    help="variants for the +-20 %% arm-parameter robustness table")
    ap.add_argument("--phase", action="store_true",
                    help="reversal phases of the predictions and the rack in the 3 Hz sine")
    ap.add_argument("--base", default="controllers/artifacts/hinf_modified.json")
    ap.add_argument("--fc", default="controllers/artifacts/hinf_modified_fc.json")
    args = ap.parse_args()
    p = load_params()
    base, fc = load_artifact(args.base), load_artifact(args.fc)
    t0 = time.monotonic()

    def say(s: str) -> None:
        print(s, flush=True)
        print(f"  [{time.monotonic() - t0:.0f} s]", file=sys.stderr, flush=True)

    if args.phase:
        phase_table(p, fc)
    if args.quick:
        print("## 12a. Variants, nonlinear four-mass model, nominal friction\n")
        print(head("case"))
        say(line("hinf_modified", point(lambda: executor_for(base), "nonlinear", p)))
        say(line("hinf_modified_fc (committed)", point(lambda: executor_for(fc), "nonlinear",
                                                       p)))
        for label, how in VARIANTS.items():
            say(line(label, point(lambda how=how: variant_executor(fc, p, how), "nonlinear",
                                  p)))
        # the same compensators on the base's LTI part without the 40 Hz reference prefilter
        doc = base.to_dict()
        doc["friction_compensation"] = dict(fc.friction_compensation)
        bare = parse_artifact(dumps_artifact(doc), source="hinf_modified + fc spec")
        say(line("hinf_modified + committed compensation (no prefilter)",
                 point(lambda: executor_for(bare), "nonlinear", p)))
        for label in ON_BASE:
            say(line(f"{label}, no prefilter",
                     point(lambda how=VARIANTS[label]: variant_executor(bare, p, how),
                           "nonlinear", p)))
    if args.sweep:
        print("\n## 12b. Friction levels and the detailed model\n")
        print(head("controller | model | friction %"))
        makers: dict[str, Callable[[], object]] = {
            "hinf_modified": lambda: executor_for(base),
            "hinf_modified_fc": lambda: executor_for(fc)}
        for name in args.sweep:
            makers[name] = lambda how=VARIANTS[name]: variant_executor(fc, p, how)
        rows = {}
        for name, make in makers.items():
            for model in ("nonlinear", "detailed"):
                for lv in (1.0, 0.5, 1.5):
                    rows[(name, model, lv)] = r = point(make, model, scale_friction(p, lv))
                    say(line(f"{name} | {model} | {100 * lv:.0f}", r))
        print("\n| candidate | keeps | gains | bump | robust | detailed | better |\n"
              "|---|---|---|---|---|---|---|")
        for name in list(makers)[1:]:
            v = default_rule(rows, "hinf_modified", name)
            print(f"| {name} | " + " | ".join("yes" if v[c] else "no" for c in v)
                  + f" | {'yes' if all(v.values()) else 'no'} |", flush=True)
    if args.robust:
        print("\n## 12c. Arm parameters off by +-20 % (nonlinear, nominal friction)\n")
        print(head("controller | prediction model | plant"))
        for key in ("c_arm", "b_arm", "j_swh"):
            for f in (0.8, 1.2):
                for name in args.robust:
                    how = {**VARIANTS[name], "scale": {key: f}}
                    say(line(f"{name} | {key} x {f:g} | nominal",
                             point(lambda how=how: variant_executor(fc, p, how), "nonlinear",
                                   p)))
        attr = {"c_arm": "c_arm_nm_per_rad", "b_arm": "b_arm_nms_per_rad",
                "j_swh": "j_swh_kgm2"}
        for key in ("c_arm", "b_arm", "j_swh"):
            for f in (0.8, 1.2):
                q = dataclasses.replace(p, **{attr[key]: getattr(p, attr[key]) * f})
                say(line(f"hinf_modified | - | {key} x {f:g}",
                         point(lambda: executor_for(base), "nonlinear", q)))
                say(line(f"hinf_modified_fc | - | {key} x {f:g}",
                         point(lambda: executor_for(fc), "nonlinear", q)))
                for name in args.robust:
                    say(line(f"{name} | nominal | {key} x {f:g}",
                             point(lambda how=VARIANTS[name]: variant_executor(fc, p, how),
                                   "nonlinear", q)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
