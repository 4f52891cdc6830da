"""Friction study (docs/FRICTION.md): which friction hurts, and which compensator helps.

Usage::

    python scripts/friction_study.py [--base controllers/artifacts/hinf_modified.json]

Prints three tables, every figure from ``eps_rt.evaluation`` on closed-loop runs of the
runtime executor with one sample of delay (``controllers.simulate``):

1. the base LTI controller with each friction element alone (nonlinear four-mass model);
2. compensator variants at nominal friction: share of the Coulomb torque, smooth-sign width,
   with/without the measured velocity and the reference-rate prediction, velocity filter,
   and the motor-side disturbance observer;
3. the friction sweep (0-150 %) of the base and of the compensated artifact built from
   ``controllers/data/friction.toml``.
A full run takes about two minutes on this machine.

``--adaptation`` prints instead the tables of docs/FRICTION.md section 10 (about four minutes):
the reversals of the velocity estimate against the reference's without adaptation, the level
adaptation's settings one at a time, and the friction sweep of both artifacts.

``--dither`` prints the tables of docs/FRICTION.md section 11 (about ten minutes): a periodic
torque added to the motor command (`Dither`, a study prototype, not a runtime kind) beside both
artifacts, every Table 2 figure, the torque ripple it leaves, the rack's velocity at the dither
frequency, at 0-150 % friction and on the detailed model, and `choose_default`'s rule for each.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import sys
import tempfile
from pathlib import Path

from bench_sim.params import load_params
from controllers.friction_design import (
    build_compensated,
    default_rule,
    design_friction_compensation,
    load_settings,
)
from controllers.friction_sweep import STEERING, evaluate_point, friction_sweep, markdown_table
from eps_rt.artifact import dumps_artifact, load_artifact, parse_artifact

QUICK = ("step_1nm", "sine_0.2hz", "sine_1hz", "sine_3hz", "frequency_response", STEERING)
KEYS = ("step_1nm:overshoot_nm", "step_1nm:settling_time_s", "sine_0.2hz:sine_max_deviation_nm",
        "sine_1hz:sine_max_deviation_nm",
        "sine_3hz:sine_max_deviation_nm", "frequency_response:bandwidth_hz",
        f"{STEERING}:max_deviation_nm", "discontinuity_nm")


def _line(name: str, row: dict) -> str:
    return f"| {name} | " + " | ".join(f"{row[k]:.3f}" for k in KEYS) + " |"


def _head() -> str:
    return "| case | " + " | ".join(KEYS) + " |\n|" + "---|" * (len(KEYS) + 1)


def with_spec(base, spec):
    doc = base.to_dict()
    doc.pop("friction_compensation", None)
    if spec is not None:
        doc["friction_compensation"] = spec
    return parse_artifact(dumps_artifact(doc))


def reversals(x, hysteresis: float) -> int:
    """Sign reversals of the series ``x`` with a hysteresis band of +-``hysteresis``."""
    state, count = 0, 0
    for v in x:
        if (v > hysteresis and state <= 0) or (v < -hysteresis and state >= 0):
            count += state != 0
            state = 1 if v > 0 else -1
    return count


def count_reversals(artifact, model: str, p, manoeuvre: str) -> tuple[int, int]:
    """(reversals of the compensator's w_hat, of the reference rate) in one closed-loop run."""
    import numpy as np

    from controllers.friction_sweep import make_plant
    from controllers.simulate import executor_for
    from eps_rt.manoeuvres import get_manoeuvre

    plant, ex = make_plant(model, p), executor_for(artifact)
    comp = ex._friction  # the study reads the compensator's own estimate
    m = get_manoeuvre(manoeuvre)
    t = m.time_grid(1e-3)
    ref, drv, rack = m.reference_nm(t), m.driver_angle_rad(t), m.rack_force_n(t)
    plant.reset()
    ex.reset(float(ref[0]), plant.torque_nm, plant.rotor_velocity_radps, 0.0)
    w_hat, applied = np.zeros(t.size), 0.0
    for k in range(t.size):
        u = ex.step(float(ref[k]), plant.torque_nm, plant.rotor_velocity_radps)
        w_hat[k] = comp.velocity_estimate_radps
        plant.advance(1e-3, applied, float(drv[k]), float(rack[k]))
        applied = u
    rate = np.diff(ref, prepend=ref[0]) / 1e-3
    return reversals(w_hat, 2.0), reversals(rate, 0.05)


def print_sweep(p, base, settings) -> None:
    """The friction sweep of ``base`` and its compensated artifact, as a markdown table."""
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / f"{base.name}.json").write_bytes(base.raw)
        comp = build_compensated(p, tmp, settings, base_name=base.name)
        rows = friction_sweep([str(Path(tmp) / f"{base.name}.json"), str(comp)],
                              progress=lambda s: print(s, file=sys.stderr, flush=True))
    for r in rows:
        r["artifact"] = Path(r["artifact"]).stem
    print(markdown_table(rows))


def adaptation_study(p, base) -> None:
    """The tables of docs/FRICTION.md section 10."""
    from bench_sim.params import scale_friction

    settings = load_settings()
    keys = [k for k in settings["coulomb_feedforward"] if k.startswith(("adaptation_",
                                                                      "estimator_"))]
    fixed = copy.deepcopy(settings)
    for k in keys:
        del fixed["coulomb_feedforward"][k]

    def artifact(doc):
        with tempfile.TemporaryDirectory() as tmp:
            (Path(tmp) / f"{base.name}.json").write_bytes(base.raw)
            return load_artifact(build_compensated(p, tmp, doc, base_name=base.name))

    print("## 10a. Reversals of w_hat / of the reference rate, fixed share (no adaptation)\n")
    mans = ("step_1nm", "sine_0.2hz", "sine_1hz", "sine_3hz", "frequency_response", STEERING)
    print("| model | friction % | " + " | ".join(mans) + " |\n|" + "---|" * (len(mans) + 2))
    fixed_artifact = artifact(fixed)
    for model in ("nonlinear", "detailed"):
        for lv in (0.0, 0.5, 1.0, 1.5):
            cells = [count_reversals(fixed_artifact, model, scale_friction(p, lv), m)
                     for m in mans]
            print(f"| {model} | {100 * lv:.0f} | "
                  + " | ".join(f"{a} / {b}" for a, b in cells) + " |", flush=True)

    print("\n## 10b. Level adaptation one setting at a time (Omax, tset, 0.2/1/3 Hz, band, "
          "bump)\n")
    variants = {
        "fixed share (no adaptation)": None,
        "chosen (friction.toml)": {},
        "guard only (estimator gain 0)": {"estimator_gain": 0.0},
        "cut 0.5": {"adaptation_cut": 0.5},
        "recovery 10 s": {"adaptation_recovery_s": 10.0},
        "recovery 100 s": {"adaptation_recovery_s": 100.0},
        "velocity hysteresis 2 rad/s": {"adaptation_velocity_radps": 2.0},
        "window 0 s": {"adaptation_window_s": 0.0},
        "estimator gain 0.25": {"estimator_gain": 0.25},
        "estimator gain 1.0": {"estimator_gain": 1.0},
        "estimator settle 0.03 s": {"estimator_settle_s": 0.03},
        "guard off (estimator only)": {"adaptation_cut": 0.0},
        "share 0 (the base with the prefilter)": {"coulomb_fraction": 0.0},
        "oracle: share x 0.5 and the guard": "half guard",
        "oracle: share x 0.5, no adaptation": "half",
    }
    points = (("nonlinear", 0.0), ("nonlinear", 0.5), ("nonlinear", 1.0), ("detailed", 0.5),
              ("detailed", 1.0))
    short = {"step_1nm:overshoot_nm": "Omax", "step_1nm:settling_time_s": "tset",
             "sine_0.2hz:sine_max_deviation_nm": "0.2Hz", "sine_1hz:sine_max_deviation_nm":
             "1Hz", "sine_3hz:sine_max_deviation_nm": "3Hz", "step_1nm:rise_time_s": "tris",
             "frequency_response:bandwidth_hz": "band"}
    cols = ("step_1nm:overshoot_nm", "step_1nm:settling_time_s",
            "sine_0.2hz:sine_max_deviation_nm", "sine_1hz:sine_max_deviation_nm",
            "sine_3hz:sine_max_deviation_nm", "frequency_response:bandwidth_hz",
            "discontinuity_nm")
    print("| case | model | friction % | " + " | ".join(short.get(c, "bump") for c in cols)
          + " | misses |\n|" + "---|" * (len(cols) + 4))
    for name, change in variants.items():
        doc = copy.deepcopy(fixed if change in (None, "half") else settings)
        if change in ("half", "half guard"):
            doc["coulomb_feedforward"]["coulomb_fraction"] *= 0.5
            if change == "half guard":
                doc["coulomb_feedforward"]["estimator_gain"] = 0.0
        elif isinstance(change, dict):
            doc["coulomb_feedforward"].update(change)
        a = artifact(doc)
        for model, lv in points:
            r = evaluate_point(a, model, scale_friction(p, lv))
            misses = ", ".join(short.get(m, m) for m in r["misses"])
            print(f"| {name} | {model} | {100 * lv:.0f} | "
                  + " | ".join(f"{r[c]:.3f}" for c in cols) + f" | {misses} |", flush=True)

    print("\n## 10c. Friction sweep, base and compensated (friction.toml)\n")
    print_sweep(p, base, settings)


# --- section 11: dither on the motor torque command ------------------------------------------

class Dither:
    """A periodic torque added after the friction compensator (or alone), before the limits.

    The pattern is a function of the sample count only (``+A`` for ``n // 2`` samples, ``0``
    once if ``n`` is odd, ``-A`` for ``n // 2``: zero mean, peak ``A``, period ``n`` samples),
    so a replay would reproduce it bit for bit; the executor's torque and rate limits apply
    after it. Prototype of docs/FRICTION.md section 11, installed as the executor's
    compensator (the study reaches into ``_friction``); not adopted as a runtime kind.
    """

    def __init__(self, inner, period_samples: int, amplitude_nm: float) -> None:
        h = period_samples // 2
        self.inner = inner
        self.pattern = [amplitude_nm] * h + [0.0] * (period_samples % 2) + [-amplitude_nm] * h
        self.reset()

    def reset(self) -> None:
        self.k = 0
        if self.inner is not None:
            self.inner.reset()

    def step(self, r: float, t: float, w: float, u_lti: float) -> float:
        f = self.inner.step(r, t, w, u_lti) if self.inner is not None else 0.0
        d = self.pattern[self.k]
        self.k = self.k + 1 if self.k + 1 < len(self.pattern) else 0
        return f + d


class DitheredArtifact:
    """What `evaluate_point` needs of an artifact: a fresh dithered executor per run."""

    def __init__(self, artifact, period_samples: int, amplitude_nm: float) -> None:
        self.artifact, self.n, self.amplitude_nm = artifact, period_samples, amplitude_nm

    def executor(self):
        from controllers.simulate import executor_for
        ex = executor_for(self.artifact)
        if self.amplitude_nm > 0.0:
            ex._friction = Dither(ex._friction, self.n, self.amplitude_nm)
        return ex


def folded_ripple(x, n: int) -> float:
    """Peak-to-peak of the mean waveform of ``x`` folded with period ``n`` samples, after a
    quadratic detrend: the part of ``x`` at the dither frequency and its harmonics."""
    import numpy as np

    m = (x.size // n) * n
    if n < 2 or m == 0:
        return 0.0
    x = x[-m:]
    k = np.arange(m)
    x = x - np.polyval(np.polyfit(k, x, 2), k)
    wave = x.reshape(-1, n).mean(axis=0)
    return float(wave.max() - wave.min())


def hold_ripple(dithered: DitheredArtifact, model: str, p) -> dict:
    """Hold at 0 Nm (driver holds the wheel, 1 s, last 0.5 s measured), the loop of
    `controllers.simulate.simulate` (one sample of delay): torque ripple [Nm] and the rack's
    velocity at the dither frequency [m/s], both peak-to-peak of the folded waveform."""
    import numpy as np

    from controllers.friction_sweep import make_plant

    plant, ex = make_plant(model, p), dithered.executor()
    plant.reset()
    ex.reset(0.0, plant.torque_nm, plant.rotor_velocity_radps, 0.0)
    torque, rack_v, applied = np.zeros(1000), np.zeros(1000), 0.0
    for k in range(1000):
        torque[k], rack_v[k] = plant.torque_nm, plant.true_state()["rack_velocity_mps"]
        u = ex.step(0.0, plant.torque_nm, plant.rotor_velocity_radps)
        plant.advance(1e-3, applied, 0.0, 0.0)
        applied = u
    n = dithered.n
    return {"ripple_nm": folded_ripple(torque[500:], n), "hold_pp_nm": float(np.ptp(torque[500:])),
            "rack_velocity_pp_mps": folded_ripple(rack_v[500:], n)}


def dither_point(dithered: DitheredArtifact, model: str, p) -> dict:
    """`evaluate_point` with the dither plus `hold_ripple`. One dithered executor serves every
    run (`simulate` resets it, and with it the compensator and the dither's count); the bump
    is measured against the undithered LTI part on the friction-free plant, as for every
    compensator."""
    row = evaluate_point(dithered.executor(), model, p)
    row.update(hold_ripple(dithered, model, p))
    return row


DITHER_COLS = (("step_1nm:overshoot_nm", "Omax"), ("step_1nm:rise_time_s", "tris"),
               ("step_1nm:settling_time_s", "tset"), ("sine_0.2hz:sine_max_deviation_nm",
                                                      "0.2Hz"),
               ("sine_1hz:sine_max_deviation_nm", "1Hz"), ("sine_3hz:sine_max_deviation_nm",
                                                           "3Hz"),
               ("frequency_response:bandwidth_hz", "band"), ("discontinuity_nm", "bump"),
               ("ripple_nm", "ripple mNm"), ("rack_velocity_pp_mps", "rack v pp mm/s"))


def _dither_line(label: str, row: dict) -> str:
    from controllers.friction_sweep import _fmt

    cells = [f"{1e3 * row[k]:.2f}" if k in ("ripple_nm", "rack_velocity_pp_mps") else
             _fmt(row[k]) for k, _ in DITHER_COLS]
    short = dict(DITHER_COLS)
    misses = ", ".join(short.get(m, m.split(":")[0]) for m in row["misses"]) or "none"
    return f"| {label} | " + " | ".join(cells) + f" | {misses} |"


def dither_transmission(p) -> None:
    """Linear four-mass model (PT1 motor included): what a dither pattern of period n samples
    and amplitude 1 Nm does at its fundamental, with the rack free and with the rack held by
    its friction's slope at standstill (a damper 2 F_rac / v96, the tanh law below v96)."""
    import dataclasses

    import numpy as np

    from bench_sim.linear import four_mass_model

    stuck = dataclasses.replace(p, b_rac_ns_per_m=p.b_rac_ns_per_m
                                + 2.0 * p.fric_rac_n / p.v96_rac_mps)
    print("\n## 11d. Transmission of a 1 Nm dither pattern (linear four-mass model, PT1 "
          "included)\n\n| period samples | Hz | fundamental Nm | rack velocity free mm/s | "
          "rack velocity stuck mm/s | rotor velocity rad/s | torque free mNm | torque stuck mNm"
          " | A for a stuck-rack velocity of v96 Nm |\n|" + "---|" * 9)
    for n in (2, 3, 4, 5, 8, 10, 12, 16, 20):
        h = n // 2
        pattern = np.array([1.0] * h + [0.0] * (n % 2) + [-1.0] * h)
        # fundamental of the zero-order-held pattern (the motor sees a staircase): twice the
        # DFT bin 1 times the hold's sinc; 4/pi for a square wave
        c1 = abs(np.sum(pattern * np.exp(-2j * np.pi * np.arange(n) / n))) / n
        c1 *= 2.0 * abs(np.sinc(1.0 / n))
        s = 2j * np.pi * 1e3 / n
        out = []
        for q in (p, stuck):
            m = four_mass_model(q)
            iu = list(m.input_names).index("motor_torque_req_nm")
            y = m.C @ np.linalg.solve(s * np.eye(m.A.shape[0]) - m.A, m.B[:, iu]) + m.D[:, iu]
            out.append({k: c1 * abs(y[i]) for i, k in enumerate(m.output_names)})
        free, held = out
        need = p.v96_rac_mps / held["rack_velocity_mps"]
        print(f"| {n} | {1e3 / n:.0f} | {c1:.3f} | {1e3 * free['rack_velocity_mps']:.4f} | "
              f"{1e3 * held['rack_velocity_mps']:.4f} | {held['rotor_velocity_radps']:.2f} | "
              f"{1e3 * free['torque_nm']:.3f} | {1e3 * held['torque_nm']:.4f} | {need:.3g} |")


def dither_study(p) -> None:
    """The tables of docs/FRICTION.md section 11."""
    from bench_sim.params import scale_friction

    arts = {n: load_artifact(f"controllers/artifacts/{n}.json")
            for n in ("hinf_modified", "hinf_modified_fc")}
    head = ("| controller | Hz | A Nm | " + " | ".join(c for _, c in DITHER_COLS)
            + " | misses |\n|" + "---|" * (len(DITHER_COLS) + 4))

    def grid(title, periods, amplitudes, model="nonlinear", level=1.0):
        print(f"\n## {title}\n\n{head}")
        for name, a in arts.items():
            print(_dither_line(f"{name} | - | 0", dither_point(
                DitheredArtifact(a, 2, 0.0), model, scale_friction(p, level))), flush=True)
            for n in periods:
                for amp in amplitudes:
                    row = dither_point(DitheredArtifact(a, n, amp), model, scale_friction(p, level))
                    print(_dither_line(f"{name} | {1e3 / n:.0f} | {amp:g}", row), flush=True)

    dither_transmission(p)
    grid("11a. Nonlinear four-mass model, nominal friction", (2, 3, 4, 5),
         (0.02, 0.05, 0.1, 0.2, 0.3))
    grid("11b. Below the brief's range (at the belt and ball-screw modes)", (8, 10, 12, 16, 20),
         (0.05, 0.1, 0.3))
    print("\n## 11c. Friction levels and the detailed model; choose_default's rule against "
          "hinf_modified\n\n| controller | Hz | A Nm | model | friction % | "
          + " | ".join(c for _, c in DITHER_COLS) + " | misses |\n|"
          + "---|" * (len(DITHER_COLS) + 6))
    points = [(m, lv) for m in ("nonlinear", "detailed") for lv in (0.0, 0.5, 1.0, 1.5)]
    rows, verdicts = {}, []
    settings_ = [(2, 0.0)] + [(n, amp) for n in (2, 3, 4, 5) for amp in (0.1, 0.3)]
    for name, a in arts.items():
        for n, amp in settings_:
            key = f"{name} | {1e3 / n:.0f} | {amp:g}" if amp else f"{name} | - | 0"
            for model, lv in points:
                rows[(key, model, lv)] = r = dither_point(DitheredArtifact(a, n, amp), model,
                                                          scale_friction(p, lv))
                print(_dither_line(f"{key} | {model} | {100 * lv:.0f}", r), flush=True)
            verdicts.append(key)
    base = "hinf_modified | - | 0"
    print("\n| candidate (controller, Hz, A Nm) | keeps | gains | bump | robust | detailed |"
          " better |\n|---|---|---|---|---|---|---|")
    for key in verdicts:
        if key != base:
            v = default_rule(rows, base, key)
            print(f"| {key} | " + " | ".join("yes" if v[c] else "no" for c in v)
                  + f" | {'yes' if all(v.values()) else 'no'} |", flush=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default="controllers/artifacts/hinf_modified.json",
                    help="LTI artifact to study (path)")
    ap.add_argument("--adaptation", action="store_true",
                    help="only the level adaptation's tables (docs/FRICTION.md section 10)")
    ap.add_argument("--dither", action="store_true",
                    help="only the dither tables (docs/FRICTION.md section 11)")
    args = ap.parse_args()
    p = load_params()
    if args.dither:
        dither_study(p)
        return 0
    base = load_artifact(args.base)
    if args.adaptation:
        adaptation_study(p, base)
        return 0

    print("## 1. Each friction element alone (nonlinear, base controller)\n")
    print(_head())
    zero = {"fric_swh_nm": 0.0, "fric_rac_n": 0.0, "fric_bnu_nm": 0.0, "fric_rot_nm": 0.0}
    cases = {"none": zero, "all (nominal)": {},
             "column 0.3 Nm": {**zero, "fric_swh_nm": p.fric_swh_nm},
             "rack 200 N": {**zero, "fric_rac_n": p.fric_rac_n},
             "ball nut + rotor": {**zero, "fric_bnu_nm": p.fric_bnu_nm,
                                  "fric_rot_nm": p.fric_rot_nm}}
    for name, change in cases.items():
        print(_line(name, evaluate_point(base, "nonlinear", dataclasses.replace(p, **change),
                                         QUICK)), flush=True)

    print("\n## 2. One setting at a time, nominal friction (nonlinear; detailed below)\n")
    settings = load_settings()
    # one setting at a time around the chosen one (friction.toml), plus earlier candidates
    variants = {
        "chosen (friction.toml)": {},
        "coulomb_fraction 1.0": {"coulomb_fraction": 1.0},
        "coulomb_fraction 0.5": {"coulomb_fraction": 0.5},
        "velocity_scale 2 rad/s": {"velocity_scale_radps": 2.0},
        "velocity_scale 10 rad/s": {"velocity_scale_radps": 10.0},
        "velocity_scale 30 rad/s": {"velocity_scale_radps": 30.0},
        "velocity_filter 0 (none)": {"velocity_filter_hz": 0.0},
        "velocity_filter 5 Hz": {"velocity_filter_hz": 5.0},
        "velocity_filter 10 Hz": {"velocity_filter_hz": 10.0},
        "velocity_filter 40 Hz": {"velocity_filter_hz": 40.0},
        "velocity_deadband 1 rad/s": {"velocity_deadband_radps": 1.0},
        "velocity_deadband 3 rad/s": {"velocity_deadband_radps": 3.0},
        "error_rate_weight 0": {"error_rate_weight": 0.0},
        "error_rate_weight 0.6": {"error_rate_weight": 0.6},
        "error_rate_weight 1.0": {"error_rate_weight": 1.0},
        "reference_rate_weight 1.0": {"reference_rate_weight": 1.0},
        "measured velocity off, reference rate 1.0": {"measured_velocity_gain": 0.0,
                                                      "reference_rate_weight": 1.0},
        "rotor_fraction 1.0": {"rotor_fraction": 1.0},
        "elements rack + ball nut + rotor": {"elements": ["rack", "ball_nut", "rotor"]},
        "full model: share 1, width 1.2, no filter, no rates": {
            "elements": ["rack", "ball_nut", "rotor"], "coulomb_fraction": 1.0,
            "velocity_scale_radps": 1.2, "velocity_filter_hz": 0.0, "error_rate_weight": 0.0},
    }
    specs: dict[str, dict | None] = {"no compensation": None}
    for name, change in variants.items():
        doc = copy.deepcopy(settings)
        doc["compensation"]["kind"] = "coulomb_feedforward"
        doc["coulomb_feedforward"].update(change)
        specs[name] = design_friction_compensation(p, base, doc)
    for fq in (10.0, 30.0):
        doc = copy.deepcopy(settings)
        doc["compensation"]["kind"] = "disturbance_observer"
        doc["disturbance_observer"]["filter_hz"] = fq
        specs[f"disturbance observer {fq:g} Hz"] = design_friction_compensation(p, base, doc)
    for model in ("nonlinear", "detailed"):
        print(f"\n{model} model:\n\n{_head()}")
        for name, spec in specs.items():
            print(_line(name, evaluate_point(with_spec(base, spec), model, p, QUICK)),
                  flush=True)

    print("\n## 3. Friction sweep, base and compensated (friction.toml)\n")
    print_sweep(p, base, settings)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
