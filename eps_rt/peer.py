"""A scripted ECU peer for tests and ``eps-rt bench``: answers commands with sensor frames.

Not a plant model (that is ``bench_sim``): the torsion-bar torque follows the motor torque
request through a first-order lag, ``tau dy/dt = gain * u - y``, the rotor velocity is its
derivative, so the closed loop with any sane controller settles. It exists so the runtime's
own tests and benchmark have a peer that needs nothing outside ``eps_rt``.

As a process (``python -m eps_rt.peer -i udp_multicast -c GROUP``) it answers every
EPS_MotorTorqueCmd it receives with one EPS_TorqueSensor and one EPS_RotorVelocity frame
(``--answer``, the benchmark's closed loop) or sends them on its own clock (``--rate HZ``),
and can record every frame it receives as JSON lines (``--record FILE``) for tests.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import time
from typing import Any

import can

from eps_rt.codec import Packer, Parser


class ScriptedEcu:
    """First-order torque response on a bus.

    Parameters
    ----------
    bus : can.BusABC
        The peer's bus handle.
    gain : float
        Static torsion-bar torque per motor torque [Nm/Nm].
    tau_s : float
        Time constant [s].
    dt_s : float
        Step [s].
    """

    def __init__(self, bus: can.BusABC, *, gain: float = 0.5, tau_s: float = 0.02,
                 dt_s: float = 1e-3) -> None:
        self.bus = bus
        self.packer = Packer()
        self.parser = Parser(messages=["EPS_MotorTorqueCmd", "EPS_ControllerStatus"])
        self.a = math.exp(-dt_s / tau_s)
        self.gain = gain
        self.dt_s = dt_s
        self.torque_nm = 0.0
        self.velocity_radps = 0.0
        self.command_nm = 0.0
        self.control_active = False
        self.commands: list[tuple[float, int]] = []
        self.status: list[dict[str, float]] = []
        self.frames: list[can.Message] | None = None
        """Every frame received, when set to a list (``--record``)."""
        self.silent = False
        """Send nothing (a sensor timeout)."""

    def receive(self, now_ns: int = 0) -> int:
        """Drain the bus; keep the newest command; the number of commands received."""
        n = 0
        while (msg := self.bus.recv(timeout=0)) is not None:
            n += self.feed(msg, now_ns)
        return n

    def feed(self, msg: can.Message, now_ns: int = 0) -> int:
        if self.frames is not None:
            self.frames.append(msg)
        frame = self.parser.feed(msg, now_ns)
        if frame is None:
            return 0
        if frame.name == "EPS_ControllerStatus":
            self.status.append(frame.values)
            return 0
        self.command_nm = frame.values["MotorTorqueRequest"]
        self.control_active = frame.values["ControlActive"] == 1
        self.commands.append((self.command_nm, int(self.control_active)))
        return 1

    def advance(self) -> None:
        """One step of the lag with the newest command."""
        previous = self.torque_nm
        self.torque_nm = self.a * previous + (1 - self.a) * self.gain * self.command_nm
        self.velocity_radps = (self.torque_nm - previous) / self.dt_s

    def send(self) -> None:
        """Send one sensor and one velocity frame (unless silent)."""
        if self.silent:
            return
        torque = min(max(round(self.torque_nm, 3), -20.0), 20.0)
        velocity = min(max(round(self.velocity_radps, 2), -300.0), 300.0)
        self.bus.send(self.packer.pack("EPS_TorqueSensor", {"TorsionBarTorque": torque,
                                                            "TorqueSensorStatus": 0}))
        self.bus.send(self.packer.pack("EPS_RotorVelocity", {"RotorVelocity": velocity,
                                                             "RotorVelocityStatus": 0}))


def main(argv: list[str] | None = None) -> int:
    """``python -m eps_rt.peer``: the peer as a process (SIGINT/SIGTERM end it)."""
    import can.cli

    from eps_rt.canbus import open_bus

    parser = argparse.ArgumentParser(prog="python -m eps_rt.peer", description=__doc__)
    parser.add_argument("--answer", action="store_true",
                        help="answer each EPS_MotorTorqueCmd (default: own clock)")
    parser.add_argument("--silent", action="store_true",
                        help="send nothing, only receive (and record)")
    parser.add_argument("--rate", type=float, default=1000.0, help="own clock rate [Hz]")
    parser.add_argument("--duration", type=float, default=0.0, help="stop after [s] (0: never)")
    parser.add_argument("--record", help="write every received frame as a JSON line here")
    can.cli.add_bus_arguments(parser)
    args = parser.parse_args(argv)
    stop = {"flag": False}

    def on_signal(signum: int, frame: Any) -> None:
        stop["flag"] = True

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    record = open(args.record, "w") if args.record else None  # closed below
    bus = open_bus(args)  # refuses udp_multicast on the host's network
    ecu = ScriptedEcu(bus, dt_s=1.0 / args.rate)
    ecu.silent = args.silent
    if record is not None:
        ecu.frames = []
    print("peer ready", flush=True)
    end = time.monotonic() + args.duration if args.duration else math.inf
    period = 1.0 / args.rate
    next_t = time.monotonic()
    try:
        while not stop["flag"] and time.monotonic() < end:
            if args.answer:
                msg = bus.recv(timeout=0.05)
                if msg is None or not ecu.feed(msg):
                    continue
            else:
                next_t += period
                time.sleep(max(0.0, next_t - time.monotonic()))
                ecu.receive()
            if record is not None and ecu.frames:
                for msg in ecu.frames:
                    record.write(json.dumps({"id": msg.arbitration_id,
                                             "data": bytes(msg.data).hex()}) + "\n")
                ecu.frames.clear()
                record.flush()
            ecu.commands.clear()
            ecu.advance()
            ecu.send()
    finally:
        bus.shutdown()
        if record is not None:
            record.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
