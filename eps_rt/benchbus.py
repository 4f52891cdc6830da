"""Where the closed-loop phases of ``eps-rt bench`` run: a private network namespace or a bus.

By default the service and its peer talk python-can's ``udp_multicast`` inside a network
namespace the bench creates (:class:`NetNamespace`: loopback only, never the host's
network); with ``-i/-c`` they open that bus directly (:class:`DirectBus`: a bench PC's
``socketcan`` ``vcan0`` or the CAN adapter), refused by :func:`check_bus` where the processes
could not meet on it. Kept apart from :mod:`eps_rt.bench` (what the phases measure) because
it is process and network set-up, the same for every closed-loop phase.
"""

from __future__ import annotations

import shutil
import subprocess
import uuid

from eps_rt.benchphase import BenchError

MULTICAST_GROUP = "239.74.163.9"


class NetNamespace:
    """A private network namespace with a multicast loopback (DESIGN.md's recipe)."""

    def __init__(self) -> None:
        if shutil.which("ip") is None:
            raise BenchError("iproute2 ('ip') is needed for the closed-loop phases")
        self.name = f"epsrt-bench-{uuid.uuid4().hex[:6]}"
        self._run(["ip", "netns", "add", self.name])
        try:
            for cmd in (["ip", "link", "set", "lo", "up"],
                        ["ip", "link", "set", "lo", "multicast", "on"],
                        ["ip", "route", "add", "224.0.0.0/4", "dev", "lo"]):
                self._run(self.command(cmd))
        except BenchError:
            self.close()
            raise

    @staticmethod
    def _run(cmd: list[str]) -> None:
        run = subprocess.run(cmd, capture_output=True, text=True)
        if run.returncode:
            raise BenchError(f"{' '.join(cmd)}: {run.stderr.strip()} (needs root)")

    def command(self, argv: list[str]) -> list[str]:
        return ["ip", "netns", "exec", self.name, *argv]

    def close(self) -> None:
        subprocess.run(["ip", "netns", "delete", self.name], capture_output=True)


def check_bus(interface: str | None, channel: str | None) -> None:
    """Refuse a bus the closed-loop phases cannot use (raises BenchError, one line)."""
    if (interface is None) != (channel is None) or channel == "":
        raise BenchError("give -i/--interface and -c/--channel together (e.g. -i socketcan "
                         "-c vcan0), or neither for udp_multicast in a private namespace")
    if interface == "udp_multicast":
        raise BenchError("-i udp_multicast: the bench runs udp_multicast in its own network "
                         "namespace; leave -i and -c out")
    if interface == "virtual":
        raise BenchError("-i virtual: python-can's virtual bus does not cross processes; use "
                         "socketcan (vcan0 or the adapter), or leave -i and -c out")


class DirectBus:
    """A bus the processes open directly (``socketcan`` ``vcan0``, a CAN adapter): no namespace."""

    def __init__(self, interface: str, channel: str) -> None:
        check_bus(interface, channel)
        self.interface, self.channel = interface, channel

    @staticmethod
    def command(argv: list[str]) -> list[str]:
        return argv

    def bus_args(self) -> list[str]:
        return ["-i", self.interface, "-c", self.channel]

    def close(self) -> None:
        """Nothing to tear down: the bus belongs to the machine."""


def bus_args(place: NetNamespace | DirectBus) -> list[str]:
    """The ``-i``/``-c`` arguments both processes get for ``place``."""
    return place.bus_args() if isinstance(place, DirectBus) else \
        ["-i", "udp_multicast", "-c", MULTICAST_GROUP]
