"""Per-step cost of the controller executor at orders 2..12: compiled floats vs numpy vs loops.

Usage: python scripts/bench_executor.py [--orders 2-12] [--number N] [--repeat R]
       python scripts/bench_executor.py --artifacts   # every committed artifact as shipped

For each order a random stable controller with an integrator is stepped with varying inputs.
Columns (us per step, min of R repeats of N steps):
  step/python  ControllerExecutor.step, compiled straight-line floats (the default up to order 14)
  step/numpy   ControllerExecutor.step with implementation="numpy" (matmul per step)
  kern/compil  the compiled u = Cx + Dy and x = Ax + By + Le calls alone
  kern/loops   the same products as plain Python for-loops over rows
  kern/numpy   the same with numpy arrays (C @ x + D @ y, A @ x + B @ y)
With ``--artifacts``: ``ControllerExecutor.step`` of each committed artifact (its friction
compensation included: ``hinf_modified_fc`` runs the Coulomb feed-forward, reversal guard and
level estimator) on a 1 Nm 3 Hz sine reference with plausible torque and rotor velocity, at
the service's limits (4 Nm, 1000 Nm/s), against the 1 ms loop period.
Timing on a shared machine is noisy: compare columns of one run.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from functools import partial

import numpy as np

from eps_rt.artifact import artifact_to_dict, dumps_artifact, parse_artifact
from eps_rt.executor import ControllerExecutor

DT_S = 0.001


def _controller(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(n - 1, n - 1))
    a *= 0.95 / max(abs(np.linalg.eigvals(a)))
    A = np.block([[np.ones((1, 1)), np.zeros((1, n - 1))], [rng.normal(size=(n - 1, 1)), a]])
    B, C, D = rng.normal(size=(n, 3)), rng.normal(size=(1, n)), rng.normal(size=(1, 3))
    doc = artifact_to_dict(name=f"bench{n}", dt_s=DT_S, A=A, B=B, C=C, D=D, design={})
    return parse_artifact(dumps_artifact(doc))


def _kernel_compiled(out, update, n: int, inputs: list) -> None:
    x = (0.0,) * n
    for r, t, w in inputs:
        u = out(*x, r, t, w)
        x = update(*x, r, t, w, 0.0 * u)


def _kernel_loops(ab: list, cd: list, gain: list, n: int, inputs: list) -> None:
    x = [0.0] * n
    for r, t, w in inputs:
        z = [*x, r, t, w]
        u = 0.0
        for k, v in zip(cd, z, strict=True):
            u += k * v
        e = 0.0 * u
        nxt = []
        for row, g in zip(ab, gain, strict=True):
            s = 0.0
            for k, v in zip(row, z, strict=True):
                s += k * v
            nxt.append(s + g * e)
        x = nxt


def _kernel_numpy(artifact, gain: np.ndarray, inputs: np.ndarray) -> None:
    a, b, c, d = artifact.A, artifact.B, artifact.C[0], artifact.D[0]
    x = np.zeros(artifact.order)
    for y in inputs:
        u = c @ x + d @ y
        x = a @ x + b @ y + gain * (0.0 * u)


def _best_us(run: Callable[[], None], number: int, repeat: int) -> float:
    best = float("inf")
    for _ in range(repeat):
        start = time.perf_counter_ns()
        run()
        best = min(best, (time.perf_counter_ns() - start) / number / 1000.0)
    return best


def _parse_orders(text: str) -> list[int]:
    low, _, high = text.partition("-")
    return list(range(int(low), int(high or low) + 1))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--orders", default="2-12", help="range of orders, e.g. 2-12")
    parser.add_argument("--number", type=int, default=5000, help="steps per repeat")
    parser.add_argument("--repeat", type=int, default=5, help="repeats (min shown)")
    parser.add_argument("--artifacts", action="store_true",
                        help="time each committed artifact (compensation included) instead")
    args = parser.parse_args(argv)
    number = args.number
    if args.artifacts:
        return _bench_artifacts(number, args.repeat)
    inputs = np.random.default_rng(1).normal(scale=0.5, size=(number, 3)).tolist()

    print(f"executor per-step cost, us (min of {args.repeat} x {number} steps)")
    print(f"{'order':>5} {'step/python':>12} {'step/numpy':>11} {'kern/compil':>12}"
          f" {'kern/loops':>11} {'kern/numpy':>11}")
    for n in _parse_orders(args.orders):
        artifact = _controller(n)
        figures = []
        for implementation in ("python", "numpy"):
            executor = ControllerExecutor(artifact, torque_limit_nm=5.0,
                                          rate_limit_nm_per_s=1e4,
                                          implementation=implementation)
            step = executor.step

            def run(step=step) -> None:
                for r, t, w in inputs:
                    step(r, t, w)

            figures.append(_best_us(run, number, args.repeat))

        compiled = ControllerExecutor(artifact, torque_limit_nm=5.0, rate_limit_nm_per_s=1e4)
        kern_compiled = partial(_kernel_compiled, compiled._out, compiled._update, n, inputs)
        kern_loops = partial(
            _kernel_loops,
            [list(row) for row in np.hstack([artifact.A, artifact.B])],
            list(np.concatenate([artifact.C[0], artifact.D[0]])),
            list(compiled.observer_gain), n, inputs,
        )
        kern_numpy = partial(_kernel_numpy, artifact, compiled.observer_gain, np.array(inputs))
        figures.append(_best_us(kern_compiled, number, args.repeat))
        figures.append(_best_us(kern_loops, number, args.repeat))
        figures.append(_best_us(kern_numpy, number, args.repeat))
        print(f"{n:>5} {figures[0]:>12.2f} {figures[1]:>11.2f} {figures[2]:>12.2f}"
              f" {figures[3]:>11.2f} {figures[4]:>11.2f}", flush=True)
    return 0


def _bench_artifacts(number: int, repeat: int) -> int:
    """us per ``step`` of every committed artifact, as the service runs it."""
    import math

    from eps_rt.artifact import load_artifact
    from eps_rt.resources import artifacts_dir

    t = np.arange(number) * DT_S
    ref = np.sin(2 * math.pi * 3.0 * t)
    inputs = np.column_stack([ref, 0.8 * np.sin(2 * math.pi * 3.0 * t - 0.4),
                              25.0 * np.cos(2 * math.pi * 3.0 * t - 0.4)]).tolist()
    print(f"executor step per committed artifact, us (min of {repeat} x {number} steps; "
          f"budget 1000 us per cycle)")
    print(f"{'artifact':<18} {'order':>5} {'compensation':<22} {'us/step':>8}")
    for path in sorted(artifacts_dir().glob("*.json")):
        art = load_artifact(path)
        executor = ControllerExecutor(art, torque_limit_nm=4.0, rate_limit_nm_per_s=1000.0)
        step = executor.step

        def run(step=step, executor=executor) -> None:
            executor.reset(0.0, 0.0, 0.0, 0.0)
            for r, y, w in inputs:
                step(r, y, w)

        kind = (art.friction_compensation or {}).get("kind", "-")
        print(f"{art.name:<18} {art.order:>5} {kind:<22} {_best_us(run, number, repeat):>8.2f}",
              flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
