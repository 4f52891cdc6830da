"""Speed of the plant models: how many times faster than real time each runs on this machine.

Usage: ``python scripts/bench_models.py [--seconds S] [--json] [--cold]``

Each plant is advanced in 1 ms calls (the simulated ECU's loop period) with a 3 Hz motor-torque
sine and the two measurements read after every call, as the ECU does. The figure is simulated
seconds per wall-clock second (best of three repeats, to damp the noise of a shared machine).
``--cold`` also measures the first-call compile cost with an empty numba cache.
Targets (issue 2): nonlinear four-mass >= 50x at its step, detailed >= 10x.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import subprocess
import sys
import tempfile
import time

import numpy as np


def _loop(plant, seconds: float) -> float:
    n = round(seconds * 1000)
    plant.reset()
    start = time.perf_counter()
    for k in range(n):
        plant.advance(1e-3, 0.5 * math.sin(2 * math.pi * 3.0 * k * 1e-3), 0.0, 0.0)
        _ = plant.torque_nm, plant.rotor_velocity_radps
    return seconds / (time.perf_counter() - start)


def _best(make, seconds: float, repeats: int = 3) -> float:
    plant = make()
    plant.advance(1e-3, 0.0, 0.0, 0.0)  # compile / load the cached kernels
    return max(_loop(plant, seconds) for _ in range(repeats))


def _numpy_rk4(p, seconds: float) -> float:
    """Plain-numpy RK4 of the same four-mass model at 0.1 ms, for comparison."""
    from bench_sim.nonlinear import FourMassPlant

    ref = FourMassPlant(p)
    A, G, Bu = ref._A, ref._G, ref._Bu
    idx, amp, ks = ref._vel_idx, ref._amp, ref._kslope
    x = np.zeros(A.shape[0])
    n = round(seconds * 1000)
    start = time.perf_counter()
    for k in range(n):
        c = Bu @ np.array([0.5 * math.sin(2 * math.pi * 3.0 * k * 1e-3), 0.0, 0.0])

        def f(z, c=c):
            return A @ z + c + G @ (-amp * np.tanh(ks * z[idx]))

        for _ in range(10):
            k1 = f(x)
            k2 = f(x + 0.5e-4 * k1)
            k3 = f(x + 0.5e-4 * k2)
            k4 = f(x + 1e-4 * k3)
            x = x + 1e-4 / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return seconds / (time.perf_counter() - start)


def _cold_start_s() -> float:
    code = ("import time; t = time.perf_counter(); from bench_sim.params import load_params; "
            "from bench_sim.nonlinear import FourMassPlant; "
            "from bench_sim.detailed import DetailedPlant; p = load_params(); "
            "FourMassPlant(p).advance(1e-3, 0, 0, 0); "
            "FourMassPlant(p, integrator='sdirk2').advance(1e-3, 0, 0, 0); "
            "DetailedPlant(p).advance(1e-3, 0, 0, 0); print(time.perf_counter() - t)")
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                             text=True, check=True)
    return float(out.stdout.strip())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0,
                        help="simulated seconds per repeat (default 5)")
    parser.add_argument("--json", action="store_true", help="print JSON")
    parser.add_argument("--cold", action="store_true",
                        help="also measure compile cost with an empty numba cache")
    args = parser.parse_args(argv)

    from bench_sim.detailed import DetailedPlant
    from bench_sim.nonlinear import FourMassBatch, FourMassPlant, ThreeMassPlant
    from bench_sim.params import load_params, scale_friction

    p = load_params()
    small = dataclasses.replace(p, v96_rac_mps=p.v96_rac_mps / 10,
                                v96_swh_radps=p.v96_swh_radps / 10,
                                v96_bnu_radps=p.v96_bnu_radps / 10,
                                v96_rot_radps=p.v96_rot_radps / 10)
    s = args.seconds
    rows: list[tuple[str, str, float, float]] = []

    def add(name: str, step: str, factor: float, target: float = 0.0) -> None:
        rows.append((name, step, factor, target))
        print(f"  {name:<48} {step:>10} {factor:9.1f}x", file=sys.stderr, flush=True)

    print("measuring (simulated seconds per wall second, best of 3):", file=sys.stderr)
    add("four-mass nonlinear, RK4, v96 1 mm/s", "0.1 ms", _best(lambda: FourMassPlant(p), s), 50)
    add("four-mass nonlinear, SDIRK2, v96 0.1 mm/s", "0.1 ms",
        _best(lambda: FourMassPlant(small, integrator="sdirk2"), s))
    add("four-mass nonlinear, SDIRK2, v96 1 mm/s", "0.1 ms",
        _best(lambda: FourMassPlant(p, integrator="sdirk2"), s))
    add("three-mass nonlinear, RK4", "0.1 ms", _best(lambda: ThreeMassPlant(p), s))
    add("detailed, every effect on, RK4", "50 us", _best(lambda: DetailedPlant(p), s), 10)
    add("detailed, every effect off, RK4", "50 us",
        _best(lambda: DetailedPlant(p, friction=False, backlash=False, rack_torsion=False,
                                    bearing=False, belt=False), s))
    batch = FourMassBatch([scale_friction(p, f) for f in np.linspace(0.5, 1.5, 100)])
    batch.advance(1e-3, np.zeros(100), 0.0, 0.0)
    n = round(s * 200)
    start = time.perf_counter()
    for k in range(n):
        batch.advance(1e-3, np.full(100, 0.5 * math.sin(2 * math.pi * 3.0 * k * 1e-3)),
                      0.0, 0.0)
    add("four-mass batch, 100 rows (row-seconds per s)", "0.1 ms",
        100 * n * 1e-3 / (time.perf_counter() - start))
    add("four-mass, plain numpy RK4 (comparison)", "0.1 ms", _numpy_rk4(p, min(s, 1.0)))
    cold = _cold_start_s() if args.cold else None
    if cold is not None:
        print(f"  cold start (empty numba cache, compile 3 kernels): {cold:.1f} s",
              file=sys.stderr)

    if args.json:
        print(json.dumps({"rows": [dict(model=r[0], step=r[1], realtime_factor=r[2],
                                        target=r[3] or None) for r in rows],
                          "cold_start_s": cold, "load_average": os.getloadavg()}, indent=2))
    else:
        print(f"{'model':<48} {'step':>10} {'x real time':>12} {'target':>8}")
        for name, step, factor, target in rows:
            verdict = "" if not target else ("ok" if factor >= target else "MISS")
            tgt = f">= {target:g}x {verdict}" if target else ""
            print(f"{name:<48} {step:>10} {factor:11.1f}x {tgt:>8}")
        if cold is not None:
            print(f"cold start with an empty numba cache: {cold:.1f} s")
        print(f"load average during the run: {os.getloadavg()[0]:.2f} (2 cores, shared)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
