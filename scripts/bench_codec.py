"""Per-call cost of the CAN codec: pack, parse (feed), and the cantools calls under them.

Usage: python scripts/bench_codec.py [--number N] [--repeat R]

Prints the best (min) and median of R repeats of N calls, in microseconds per call. Timing on a
shared machine is noisy: compare rows of one run, and re-run before quoting a figure.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable

from eps_rt.codec import Packer, Parser, load_dbc
from eps_rt.crc import e2e_crc


def _time_us(call: Callable[[], object], number: int, repeat: int) -> tuple[float, float]:
    runs = []
    for _ in range(repeat):
        start = time.perf_counter_ns()
        for _ in range(number):
            call()
        runs.append((time.perf_counter_ns() - start) / number / 1000.0)
    return min(runs), statistics.median(runs)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--number", type=int, default=20000, help="calls per repeat")
    parser.add_argument("--repeat", type=int, default=5, help="repeats (min and median shown)")
    args = parser.parse_args(argv)

    db = load_dbc()
    packer = Packer(db)
    name = "EPS_MotorTorqueCmd"
    values = {"MotorTorqueRequest": 1.234, "ControlActive": 1}
    message = db.get_message_by_name(name)
    full = dict(values, AliveCounter=3, CRC=0)
    sensor_values = {"TorsionBarTorque": 0.5, "TorqueSensorStatus": 0}
    frames = [packer.pack("EPS_TorqueSensor", sensor_values) for _ in range(args.number)]
    bad = packer.pack("EPS_TorqueSensor", sensor_values)
    bad.data[2] ^= 0x01  # CRC mismatch
    payload = bytes(frames[0].data)

    rx = Parser(db, messages=["EPS_TorqueSensor", "EPS_RotorVelocity", "EPS_TorqueReference"])
    index = [0]

    def feed_valid() -> object:
        i = index[0]
        index[0] = (i + 1) % len(frames)
        return rx.feed(frames[i], i)

    sensor = db.get_message_by_name("EPS_TorqueSensor")
    rows = [
        ("cantools encode strict=True", lambda: message.encode(full, strict=True)),
        ("cantools encode strict=False", lambda: message.encode(full, strict=False)),
        ("cantools decode", lambda: sensor.decode(payload, decode_choices=False)),
        ("e2e_crc (4-byte frame)", lambda: e2e_crc(0x0A0, payload, 0)),
        ("Packer.pack_data (checks + encode + CRC)", lambda: packer.pack_data(name, values)),
        ("Packer.pack -> can.Message", lambda: packer.pack(name, values)),
        ("Parser.feed valid frame", feed_valid),
        ("Parser.feed CRC-error frame (rejected)", lambda: rx.feed(bad, 0)),
    ]
    print(f"codec per-call cost, {args.repeat} x {args.number} calls (us: min / median)")
    for label, call in rows:
        best, median = _time_us(call, args.number, args.repeat)
        print(f"  {label:<44} {best:7.2f} / {median:7.2f}")
        sys.stdout.flush()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
