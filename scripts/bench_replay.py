"""Benchmark: offline re-execution of a 10-minute 1 kHz log (target: under 30 s).

Makes a log the shape of a service log (every cycle in /eps/cycle, two received and one sent
frame per cycle, metadata and attachments) with ``eps_rt.synthlog`` in lockstep, then times
``eps-rt replay``'s two phases, reading (``eps_rt.logread.read_log``) and re-execution
(``eps_rt.replay.reexecute``), and checks that the commands are reproduced bit for bit.
Then plays the log's first ``--to-bus`` seconds of received frames onto python-can's virtual
bus at their original timing (``eps_rt.playback.play``, as ``eps-rt replay --to-bus``) and
reports each frame's send instant minus its schedule (target: p99 within 1 ms).

    python scripts/bench_replay.py [--minutes 10] [--keep FILE.mcap] [--controller NAME]
                                   [--to-bus 10] [--no-rt]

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
    parser.add_argument("--to-bus", type=float, default=10.0, metavar="S",
                        help="seconds of frames to play onto a virtual bus at their original "
                             "timing (0: skip)")
    parser.add_argument("--no-rt", action="store_true",
                        help="play from a normal thread (default: a real-time one, SCHED_FIFO "
                             "and mlockall where permitted, as `eps-rt replay --to-bus`)")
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
        timing = _to_bus(path, args.to_bus, not args.no_rt) if args.to_bus > 0 else None
    total = t2 - t0
    print(f"log: {log.recovery.describe()}")
    print(f"read {t1 - t0:.2f} s, re-execute {t2 - t1:.2f} s "
          f"({(t2 - t1) / max(result.cycles, 1) * 1e6:.1f} us/cycle), total {total:.2f} s "
          f"for {result.cycles} cycles (target < 30 s: {'met' if total < 30 else 'MISSED'}); "
          f"CPU time of this process {c2 - c0:.2f} s (wall minus what the shared machine "
          f"took elsewhere)")
    print(result.describe())
    if timing is not None:
        print(timing)
    return 0 if result.exact and math.isfinite(total) else 1


def _to_bus(path: Path, seconds: float, realtime: bool) -> str:
    """Play the first ``seconds`` of received frames at speed 1; the send-timing line."""
    import can
    import numpy as np

    from eps_rt.playback import load_frames, play

    frames = load_frames(path, "rx")
    t0 = frames[0].timestamp
    frames = [m for m in frames if m.timestamp - t0 < seconds]
    print(f"playing {len(frames)} frames ({seconds:g} s) onto a virtual bus ...",
          file=sys.stderr, flush=True)
    with can.Bus(interface="virtual", channel=f"bench-replay-{time.monotonic_ns()}") as bus:
        played = play(bus, frames, speed=1.0, realtime=realtime)
    err = np.abs(played.send_error_s) * 1e6
    p99 = float(np.percentile(err, 99))
    refused = f"; rt refused: {', '.join(played.rt_refused)}" if played.rt_refused else ""
    return (f"to-bus{'' if realtime else ' --no-rt'}: {err.size} frames in "
            f"{played.duration_s:.2f} s, send vs schedule p50 "
            f"{np.percentile(err, 50):.0f} us, p99 {p99:.0f} us, max {err.max():.0f} us "
            f"(target p99 <= 1000 us: {'met' if p99 <= 1000 else 'MISSED'}){refused}")


if __name__ == "__main__":
    sys.exit(main())
