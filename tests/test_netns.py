"""Separate processes over python-can's udp_multicast inside a private network namespace."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

pytestmark = pytest.mark.netns

RECEIVER = textwrap.dedent("""
    import can, sys
    with can.Bus(interface="udp_multicast", channel=sys.argv[1]) as bus:
        print("ready", flush=True)
        got = []
        while len(got) < 5:
            msg = bus.recv(timeout=10.0)
            if msg is None:
                sys.exit("timeout")
            got.append(msg)
        print(" ".join(f"{m.arbitration_id:x}:{m.data.hex()}" for m in got), flush=True)
""")

SENDER = textwrap.dedent("""
    import can, sys
    with can.Bus(interface="udp_multicast", channel=sys.argv[1]) as bus:
        for i in range(5):
            bus.send(can.Message(arbitration_id=0x1A0 + i, data=bytes([i, 0xFF]),
                                 is_extended_id=False))
""")


def test_namespace_has_only_a_multicast_loopback(netns) -> None:
    links = netns.run(["ip", "-o", "link", "show"], capture_output=True, text=True).stdout
    assert [line.split(":")[1].strip() for line in links.splitlines()] == ["lo"]
    assert "MULTICAST" in links and "UP" in links
    routes = netns.run(["ip", "route", "show"], capture_output=True, text=True).stdout
    assert "224.0.0.0/4 dev lo" in routes


def test_frames_cross_processes_over_udp_multicast(netns) -> None:
    receiver = netns.popen([sys.executable, "-c", RECEIVER, netns.udp_channel],
                           stdout=subprocess.PIPE, text=True)
    assert receiver.stdout is not None
    assert receiver.stdout.readline().strip() == "ready"
    netns.run([sys.executable, "-c", SENDER, netns.udp_channel], timeout=30)
    out, _ = receiver.communicate(timeout=30)
    assert receiver.returncode == 0
    assert out.split() == [f"{0x1A0 + i:x}:{i:02x}ff" for i in range(5)]
