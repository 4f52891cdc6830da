"""Where the closed-loop phases of ``eps-rt bench`` run: a private network namespace or a bus.

By default the service and its peer talk python-can's ``udp_multicast`` inside a network
namespace the bench creates (:class:`NetNamespace`: loopback only, never the host's
network); with ``-i/-c`` they open that bus directly (:class:`DirectBus`: a bench PC's
``socketcan`` ``vcan0`` or the CAN adapter), refused by :func:`check_bus` where the processes
could not meet on it. Kept apart from :mod:`eps_rt.bench` (what the phases measure) because
it is process and network set-up, the same for every closed-loop phase. Both places start
the phase's processes (``popen``) and stop them (``stop_all``, ``close``) the same one way.
The test suite's ``netns`` fixture (tests/conftest.py) uses the same :class:`NetNamespace`.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import uuid
from collections.abc import Sequence
from types import TracebackType
from typing import Any

from eps_rt.benchphase import BenchError

MULTICAST_GROUP = "239.74.163.9"
"""The udp_multicast group of the bench's namespace (administratively scoped IPv4)."""


def netns_unavailable() -> str | None:
    """Why this process cannot create a network namespace (no iproute2, not root), or None.

    The test suite skips its namespace tests on this; :class:`NetNamespace` itself only
    needs ``ip`` and lets ``ip netns add`` decide about the privileges.
    """
    if shutil.which("ip") is None:
        return "iproute2 ('ip') not installed"
    if os.geteuid() != 0:
        return "creating a network namespace needs root"
    return None


def _one_line(text: str) -> str:
    return "; ".join(line.strip() for line in text.splitlines() if line.strip())


class _Place:
    """Where a phase's processes run, and the one way to stop them.

    Every process of a closed-loop phase (the peer, ``eps-rt run``) and of a ``netns`` test
    starts through :meth:`popen`, in its own process group, and ends through
    :meth:`stop_all` (also from ``close``): none is left behind, on any exit path.
    """

    processes: list[subprocess.Popen]

    def command(self, argv: Sequence[str]) -> list[str]:
        """``argv`` as it runs here."""
        raise NotImplementedError

    def popen(self, argv: Sequence[str], **kwargs: Any) -> subprocess.Popen:
        """Start a command here, in its own process group (``subprocess.Popen``
        arguments); :meth:`stop_all` ends it."""
        kwargs.setdefault("start_new_session", True)
        proc = subprocess.Popen(self.command(argv), **kwargs)
        self.processes.append(proc)
        return proc

    def stop_all(self, timeout_s: float = 5.0) -> None:
        """SIGINT, then after ``timeout_s`` [s] SIGKILL, every process group still alive that
        :meth:`popen` started."""
        for proc in self.processes:
            if proc.poll() is None:
                _signal_group(proc, signal.SIGINT)
        for proc in self.processes:
            try:
                proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                _signal_group(proc, signal.SIGKILL)
                proc.wait(timeout=timeout_s)


class NetNamespace(_Place):
    """A private network namespace with a multicast loopback (DESIGN.md's recipe), and the
    processes started in it.

    ``ip netns add``, then inside it ``lo`` up, multicast on and 224.0.0.0/4 routed to ``lo``:
    udp_multicast between processes there never reaches the host's network. Used by the
    bench's closed-loop phases and by the test suite's ``netns`` fixture; :meth:`close` (or
    leaving the ``with`` block) ends every process :meth:`popen` started and deletes the
    namespace.

    Parameters
    ----------
    prefix : str
        Start of the namespace's name (a random suffix follows; ``ip netns list`` shows it).
    udp_channel : str
        The multicast group to pass as python-can's ``channel`` for ``udp_multicast``.

    Raises
    ------
    BenchError
        No iproute2, or a step of the recipe failed (one line with ``ip``'s own message;
        usually not root). A namespace half made is deleted first.
    """

    def __init__(self, prefix: str = "epsrt-bench", udp_channel: str = MULTICAST_GROUP
                 ) -> None:
        if shutil.which("ip") is None:
            raise BenchError("iproute2 ('ip') is needed for a network namespace "
                             "(udp_multicast between processes)")
        self.name = f"{prefix}-{uuid.uuid4().hex[:8]}"
        self.udp_channel = udp_channel
        self.processes: list[subprocess.Popen] = []
        self._setup(["ip", "netns", "add", self.name], " (needs root)")
        try:
            for cmd in (["ip", "link", "set", "lo", "up"],
                        ["ip", "link", "set", "lo", "multicast", "on"],
                        ["ip", "route", "add", "224.0.0.0/4", "dev", "lo"]):
                self._setup(self.command(cmd))
        except BenchError:
            self.close()
            raise

    def __repr__(self) -> str:
        return (f"NetNamespace(name={self.name!r}, udp_channel={self.udp_channel!r}, "
                f"processes={self.processes!r})")

    @staticmethod
    def _setup(cmd: list[str], hint: str = "") -> None:
        run = subprocess.run(cmd, capture_output=True, text=True)
        if run.returncode:
            raise BenchError(f"{' '.join(cmd)}: {_one_line(run.stderr) or 'failed'}{hint}")

    def command(self, argv: Sequence[str]) -> list[str]:
        """``argv`` prefixed so it runs inside the namespace."""
        return ["ip", "netns", "exec", self.name, *argv]

    def run(self, argv: Sequence[str], **kwargs: Any) -> subprocess.CompletedProcess:
        """Run a command inside the namespace to completion (``subprocess.run`` arguments;
        ``check`` defaults to True)."""
        kwargs.setdefault("check", True)
        return subprocess.run(self.command(argv), **kwargs)

    def close(self) -> None:
        """Stop the processes started here and delete the namespace (also when stopping
        fails: a namespace left behind would outlive the run)."""
        try:
            self.stop_all()
        finally:
            subprocess.run(["ip", "netns", "delete", self.name], capture_output=True,
                           check=False)

    def __enter__(self) -> NetNamespace:
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None,
                 traceback: TracebackType | None) -> None:
        self.close()


def _signal_group(proc: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(proc.pid, sig)
    except ProcessLookupError:
        pass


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


VIRTUAL_CHANNEL_PREFIXES = ("vcan", "vxcan")
"""SocketCAN channels that are virtual by name: no ECU can be on them."""


def check_real_bus(interface: str | None, channel: str | None, real_bus: bool) -> None:
    """Refuse a bus that may have a real ECU on it unless the user said it has none.

    The closed-loop phases send motor-torque commands with ControlActive = 1 and simulated
    sensor frames for minutes: on a bus with the EPS ECU (a CAN adapter wired to the bench)
    the ECU would act on them. Only socketcan's virtual channels (vcan*, vxcan*) and the
    default private namespace pass without ``real_bus``; raises BenchError (one line).
    """
    if interface is None or real_bus:
        return
    if interface == "socketcan" and str(channel).startswith(VIRTUAL_CHANNEL_PREFIXES):
        return
    raise BenchError(f"-i {interface} -c {channel}: may be a real CAN bus, and the bench sends "
                     f"motor-torque commands (ControlActive=1) and simulated sensor frames "
                     f"on it; with no ECU connected (a second adapter or a terminated stub), "
                     f"add --real-bus")


class DirectBus(_Place):
    """A bus the processes open directly (``socketcan`` ``vcan0``, a CAN adapter): no namespace.

    :meth:`close` (or leaving the ``with`` block) ends every process :meth:`popen` started.
    """

    def __init__(self, interface: str, channel: str) -> None:
        check_bus(interface, channel)
        self.interface, self.channel = interface, channel
        self.processes: list[subprocess.Popen] = []

    def __repr__(self) -> str:
        return (f"DirectBus(interface={self.interface!r}, channel={self.channel!r}, "
                f"processes={self.processes!r})")

    def command(self, argv: Sequence[str]) -> list[str]:
        """``argv`` unchanged: the processes open the bus themselves."""
        return list(argv)

    def bus_args(self) -> list[str]:
        return ["-i", self.interface, "-c", self.channel]

    def close(self) -> None:
        """Stop the processes started here (the bus itself belongs to the machine)."""
        self.stop_all()

    def __enter__(self) -> DirectBus:
        return self

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None,
                 traceback: TracebackType | None) -> None:
        self.close()


def bus_args(place: NetNamespace | DirectBus) -> list[str]:
    """The ``-i``/``-c`` arguments both processes get for ``place``."""
    return place.bus_args() if isinstance(place, DirectBus) else \
        ["-i", "udp_multicast", "-c", place.udp_channel]
