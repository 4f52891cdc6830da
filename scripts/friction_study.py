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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--base", default="controllers/artifacts/hinf_modified.json",
                    help="LTI artifact to study (path)")
    args = ap.parse_args()
    p = load_params()
    base = load_artifact(args.base)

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
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / f"{base.name}.json").write_bytes(base.raw)
        comp = build_compensated(p, tmp, settings, base_name=base.name)
        rows = friction_sweep([str(Path(tmp) / f"{base.name}.json"), str(comp)],
                              progress=lambda s: print(s, file=sys.stderr, flush=True))
    for r in rows:
        r["artifact"] = Path(r["artifact"]).stem
    print(markdown_table(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
