"""Benchmark of ``eps-design build``: wall and CPU time per controller and in all.

Builds every controller into a temporary folder (the committed artifacts are not touched),
prints a table and, with ``--png FILE``, a bar chart. The target is under 60 s for all five on
this 2-core machine; the machine is shared, so compare CPU with wall time (a wall time far
above the CPU time means other processes had the cores).

    python scripts/bench_design.py [--repeat N] [--png build_times.png]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

NAMES = ("hinf_modified", "hinf_sksT", "pid", "cascade", "lqg")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=1, help="builds per controller (best kept)")
    parser.add_argument("--png", type=Path, help="write a bar chart of the wall times")
    args = parser.parse_args(argv)

    from controllers.build import build

    wall: dict[str, float] = {}
    cpu: dict[str, float] = {}
    fc_w = fc_c = 0.0
    with tempfile.TemporaryDirectory() as tmp:
        for name in NAMES:
            best_w, best_c = float("inf"), float("inf")
            for _ in range(args.repeat):
                w0, c0 = time.perf_counter(), time.process_time()
                _, errors = build([name], None, tmp, compensate=False)
                w, c = time.perf_counter() - w0, time.process_time() - c0
                if errors:
                    print(f"error: {errors[0]}", file=sys.stderr)
                    return 1
                best_w, best_c = min(best_w, w), min(best_c, c)
            wall[name], cpu[name] = best_w, best_c
            print(f"{name:<14} wall {best_w:6.2f} s   cpu {best_c:6.2f} s", flush=True)
            if name == "hinf_modified":
                # the friction-compensated twin and DEFAULT, which `eps-design build` adds
                # after hinf_modified; timed apart, outside the five controllers' target
                from bench_sim.params import load_params
                from controllers.friction_design import update_compensated

                w0, c0 = time.perf_counter(), time.process_time()
                update_compensated(load_params(), tmp)
                fc_w, fc_c = time.perf_counter() - w0, time.process_time() - c0
                print(f"{'+ _fc/DEFAULT':<14} wall {fc_w:6.2f} s   cpu {fc_c:6.2f} s",
                      flush=True)
    total_w, total_c = sum(wall.values()), sum(cpu.values())
    verdict = "within" if total_w < 60.0 else "ABOVE"
    print(f"{'all five':<14} wall {total_w:6.2f} s   cpu {total_c:6.2f} s   "
          f"({verdict} the 60 s target)")
    print(f"{'with _fc':<14} wall {total_w + fc_w:6.2f} s   cpu {total_c + fc_c:6.2f} s   "
          "(what eps-design build takes)")
    if args.png:
        from controllers.figures import plot_build_times

        plot_build_times(wall, args.png)
        print(f"chart: {args.png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
