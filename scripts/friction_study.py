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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default="controllers/artifacts/hinf_modified.json",
                    help="LTI artifact to study (path)")
    ap.add_argument("--adaptation", action="store_true",
                    help="only the level adaptation's tables (docs/FRICTION.md section 10)")
    args = ap.parse_args()
    p = load_params()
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
