"""Benchmark: offline re-execution of a 10-minute 1 kHz log (target: under 30 s).

Makes a log the shape of a service log (every cycle in /eps/cycle, two received and one sent
frame per cycle, metadata and attachments) with ``eps_rt.synthlog`` in lockstep, then times
``eps-rt replay``'s two phases, reading (``eps_rt.logread.read_log``) and re-execution
(``eps_rt.replay.reexecute``), and checks that the commands are reproduced bit for bit.

    python scripts/bench_replay.py [--minutes 10] [--keep FILE.mcap] [--controller NAME]

The machine is shared: run it when it is quiet, or read the figures as upper bounds.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0, help="log length [min]")
    parser.add_argument("--keep", metavar="FILE.mcap",
                        help="write the log here and reuse it if it exists")
    parser.add_argument("--controller", metavar="NAME|PATH",
                        help="controller artifact to run (default: a one-state toy PI; a "
                             "real H-infinity artifact costs more per cycle)")
    args = parser.parse_args()

    from eps_rt.logread import read_log
    from eps_rt.manoeuvres import get_manoeuvre
    from eps_rt.replay import REPLAY_FIELDS, reexecute
    from eps_rt.synthlog import pi_artifact_bytes, write_lockstep_log

    n = round(args.minutes * 60 * 1000)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(args.keep) if args.keep else Path(tmp) / "bench.mcap"
        if not path.exists():
            sine = get_manoeuvre("sine_1hz")
            t_make = time.perf_counter()
            print(f"making a {args.minutes:g}-minute 1 kHz log ({n} cycles) ...",
                  file=sys.stderr, flush=True)
            if args.controller:
                from eps_rt.artifact import load_artifact

                raw = load_artifact(args.controller).raw
            else:
                raw = pi_artifact_bytes()
            write_lockstep_log(path, raw,
                               lambda t: float(sine.reference_nm(t % 3.0)), n, frames=True)
            print(f"  made in {time.perf_counter() - t_make:.1f} s, "
                  f"{path.stat().st_size / 1e6:.1f} MB", file=sys.stderr)
        c0, t0 = time.process_time(), time.perf_counter()
        log = read_log(path, ["/eps/cycle", "/eps/event"], fields={"/eps/cycle": REPLAY_FIELDS})
        t1 = time.perf_counter()
        result = reexecute(log)
        t2, c2 = time.perf_counter(), time.process_time()
    total = t2 - t0
    print(f"log: {log.recovery.describe()}")
    print(f"read {t1 - t0:.2f} s, re-execute {t2 - t1:.2f} s "
          f"({(t2 - t1) / max(result.cycles, 1) * 1e6:.1f} us/cycle), total {total:.2f} s "
          f"for {result.cycles} cycles (target < 30 s: {'met' if total < 30 else 'MISSED'}); "
          f"CPU time of this process {c2 - c0:.2f} s (wall minus what the shared machine "
          f"took elsewhere)")
    print(result.describe())
    return 0 if result.exact and math.isfinite(total) else 1


if __name__ == "__main__":
    sys.exit(main())
