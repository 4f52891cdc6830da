"""Shared fixtures: a private network namespace for udp_multicast across processes.

python-can's ``udp_multicast`` interface serves several processes, but it must never talk on
the host's network: ``netns`` creates a namespace of its own with only a multicast-capable
loopback (DESIGN.md's recipe) and runs processes inside it with ``ip netns exec``. It is
removed, with every process started through it, whatever the test does.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import uuid
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import pytest

UDP_MULTICAST_CHANNEL = "239.74.163.2"
"""An IPv4 multicast group of the administratively scoped range (python-can's default too)."""


@dataclass
class NetNamespace:
    """A network namespace created for one test; run commands inside it.

    Attributes
    ----------
    name : str
        The namespace name (``ip netns list`` shows it while the test runs).
    udp_channel : str
        The multicast group to pass as python-can's ``channel`` for ``udp_multicast``.
    processes : list of subprocess.Popen
        Every process started with :meth:`popen`; the fixture ends those still alive.
    """

    name: str
    udp_channel: str = UDP_MULTICAST_CHANNEL
    processes: list[subprocess.Popen] = field(default_factory=list)

    def command(self, argv: Sequence[str]) -> list[str]:
        """``argv`` prefixed so it runs inside the namespace."""
        return ["ip", "netns", "exec", self.name, *argv]

    def run(self, argv: Sequence[str], **kwargs) -> subprocess.CompletedProcess:
        """Run a command inside the namespace to completion (``subprocess.run`` arguments)."""
        kwargs.setdefault("check", True)
        return subprocess.run(self.command(argv), **kwargs)

    def popen(self, argv: Sequence[str], **kwargs) -> subprocess.Popen:
        """Start a command inside the namespace, in its own process group."""
        kwargs.setdefault("start_new_session", True)
        proc = subprocess.Popen(self.command(argv), **kwargs)
        self.processes.append(proc)
        return proc

    def stop_all(self, timeout_s: float = 5.0) -> None:
        """SIGINT, then SIGKILL, every process group still alive that this namespace started."""
        for proc in self.processes:
            if proc.poll() is None:
                _signal_group(proc, signal.SIGINT)
        for proc in self.processes:
            try:
                proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                _signal_group(proc, signal.SIGKILL)
                proc.wait(timeout=timeout_s)


def _signal_group(proc: subprocess.Popen, sig: int) -> None:
    try:
        os.killpg(proc.pid, sig)
    except ProcessLookupError:
        pass


def _netns_unavailable() -> str | None:
    if shutil.which("ip") is None:
        return "iproute2 ('ip') not installed"
    if os.geteuid() != 0:
        return "creating a network namespace needs root"
    return None


@pytest.fixture
def netns() -> Iterator[NetNamespace]:
    """A fresh network namespace with loopback up, multicast on and 224.0.0.0/4 routed to lo.

    Skips when not root or without iproute2. Everything started through it is stopped and the
    namespace is deleted afterwards, also when the test fails.
    """
    reason = _netns_unavailable()
    if reason:
        pytest.skip(reason)
    name = f"epsrt-{uuid.uuid4().hex[:8]}"
    subprocess.run(["ip", "netns", "add", name], check=True)
    ns = NetNamespace(name)
    try:
        ns.run(["ip", "link", "set", "lo", "up"])
        ns.run(["ip", "link", "set", "lo", "multicast", "on"])
        ns.run(["ip", "route", "add", "224.0.0.0/4", "dev", "lo"])
        yield ns
    finally:
        ns.stop_all()
        subprocess.run(["ip", "netns", "delete", name], check=False)


@pytest.fixture
def design_with(tmp_path: Path):
    """``design_with(table, old, new)``: the shipped design file with ``old`` replaced by
    ``new`` once inside ``[table]``, written to tmp_path (for design-file error tests)."""
    from controllers.build import DEFAULT_DESIGN

    def make(table: str, old: str, new: str) -> Path:
        text = DEFAULT_DESIGN.read_text()
        i = text.index(f"[{table}]")
        j = text.find("\n[", i + 1)
        j = len(text) if j < 0 else j
        assert old in text[i:j]
        path = tmp_path / "design.toml"
        path.write_text(text[:i] + text[i:j].replace(old, new, 1) + text[j:])
        return path

    return make
