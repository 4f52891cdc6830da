"""eps_rt.canbus: the console names the bus a command runs on."""

from __future__ import annotations

import argparse
import sys

import can
import can.cli
import pytest

from eps_rt.canbus import open_bus


def _args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    can.cli.add_bus_arguments(parser)
    return parser.parse_args(argv)


def test_a_bus_that_names_itself_is_described_by_python_can() -> None:
    from eps_rt.canbus import describe_bus

    args = _args(["-i", "virtual", "-c", "qa-describe"])
    with open_bus(args) as bus:
        assert describe_bus(bus, args) == "Virtual bus channel qa-describe"


@pytest.mark.netns
@pytest.mark.parametrize("command", [
    ["bench_sim.cli", "run", "--duration", "0.05"],
    ["eps_rt.cli", "run", "--duration", "0.05", "--no-rt", "--controller", "pid"],
])
def test_udp_multicast_is_named_by_interface_and_channel(netns, command: list[str]) -> None:
    # before: python-can leaves udp_multicast's channel_info at 'unknown', and the start line
    # said "... at 1000 Hz on unknown, ..."
    module, *argv = command
    out = netns.run([sys.executable, "-m", module, *argv, "-i", "udp_multicast", "-c",
                     netns.udp_channel], capture_output=True, text=True, timeout=60,
                    check=False)
    assert out.returncode == 0, out.stderr
    start = next(line for line in out.stderr.splitlines() if " at 1000 Hz on " in line)
    assert f" on interface udp_multicast, channel {netns.udp_channel}, " in start
    assert "unknown" not in start
