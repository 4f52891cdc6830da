"""eps_rt.canbus: the console names the bus a command runs on, and a bad interface its source."""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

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


@pytest.mark.netns
@pytest.mark.parametrize(("channel", "reason"), [
    ("10.0.0.1", "could not create or configure socket (Invalid argument): 10.0.0.1 is no "
                 "multicast group (IPv4 224.0.0.0/4 or IPv6 ff00::/8, e.g. 239.74.163.2)"),
    ("ff02::1", "could not create or configure socket (No such device)"),
])
def test_a_udp_multicast_channel_that_is_no_group_is_one_line_with_its_reason(
        netns, channel: str, reason: str) -> None:
    # helper-62's audit: the refusal said only 'could not create or configure socket', and
    # python-can's 'UdpMulticastBus was not properly shut down' followed as a second line
    for module, argv in (("eps_rt.cli", ["run", "--no-rt"]), ("bench_sim.cli", ["run"])):
        out = netns.run([sys.executable, "-m", module, *argv, "--duration", "0.05", "-i",
                         "udp_multicast", "-c", channel], capture_output=True, text=True,
                        timeout=60, check=False)
        assert out.returncode == 1
        assert out.stderr.splitlines() == [
            f"error: cannot open the CAN bus (interface udp_multicast, channel {channel}): "
            f"{reason}"], module


@pytest.mark.parametrize("where", ["file", "env", "file, empty CAN_INTERFACE"])
def test_an_unknown_interface_from_the_config_file_or_environment_is_named(
        capsys, tmp_path, monkeypatch, where: str) -> None:
    # before: one in ~/.canrc said "no interface given (-i/--interface, CAN_INTERFACE or
    # python-can's config file)", pointing the user away from the file that had it wrong.
    # An empty CAN_INTERFACE (CAN_INTERFACE= cmd) gives python-can no interface: the file's
    # is the one named
    from eps_rt.cli import main

    if where.startswith("file"):
        if Path("/etc/can.conf").exists():
            pytest.skip("/etc/can.conf gives python-can an interface")
        (tmp_path / ".canrc").write_text("[default]\ninterface = socketcann\n")
        monkeypatch.delenv("CAN_INTERFACE", raising=False)
        if where != "file":
            monkeypatch.setenv("CAN_INTERFACE", "")
        source = ("python-can's config file (~/can.conf, /etc/can.conf, ~/.can, ~/.canrc)")
    else:
        monkeypatch.setenv("CAN_INTERFACE", "socketcann")
        source = "CAN_INTERFACE"
    monkeypatch.setenv("HOME", str(tmp_path))
    assert main(["run", "--controller", "pid", "--no-rt", "--duration", "0.05"]) == 1
    assert capsys.readouterr().err == (f"error: cannot open the CAN bus: Unknown interface type "
                                       f"\"socketcann\", from {source}\n")


def test_print_config_shows_the_bus_python_can_will_open(capsys, tmp_path, monkeypatch) -> None:
    # before: --print-config left the bus out, so a [bus] table, -c and CAN_* could not be
    # checked together before a run
    import json

    from eps_rt.cli import main

    if Path("/etc/can.conf").exists():
        pytest.skip("/etc/can.conf gives python-can an interface")
    monkeypatch.setenv("HOME", str(tmp_path))
    for name in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE"):
        monkeypatch.delenv(name, raising=False)
    config = tmp_path / "bench.toml"
    config.write_text('[bus]\ninterface = "socketcan"\nchannel = "can0"\nbitrate = 500000\n')
    assert main(["run", "--config", str(config), "-c", "vcan0", "--print-config"]) == 0
    assert json.loads(capsys.readouterr().out)["bus"] == {
        "interface": "socketcan", "channel": "vcan0", "bitrate": 500000}
    assert main(["run", "--print-config"]) == 0
    assert json.loads(capsys.readouterr().out)["bus"] == {"interface": None}
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    assert main(["run", "--config", str(config), "--print-config"]) == 0
    assert json.loads(capsys.readouterr().out)["bus"] == {
        "interface": "virtual", "channel": "can0", "bitrate": 500000}


def test_what_python_can_logs_while_a_bus_fails_to_open_is_in_the_one_error_line() -> None:
    # before: python-can's own "Kvaser canlib is unavailable." came as a second stderr line,
    # and the error line gave only the NameError that follows from it
    import ctypes.util

    if ctypes.util.find_library("canlib"):
        pytest.skip("Kvaser canlib is installed here")
    out = subprocess.run([sys.executable, "-m", "eps_rt.cli", "run", "-i", "kvaser", "-c", "0",
                          "--no-rt", "--controller", "pid", "--duration", "0.05"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 1
    lines = out.stderr.splitlines()
    assert len(lines) == 1, out.stderr
    assert lines[0].startswith("error: cannot open the CAN bus (interface kvaser, channel 0): ")
    assert lines[0].endswith(" (python-can: Kvaser canlib is unavailable.)")


def test_the_can_logger_is_left_as_it_was_after_a_failed_open(caplog) -> None:
    import logging

    from eps_rt.errors import BusError

    with pytest.raises(BusError, match=r"interface kvaser, channel 0"):
        open_bus(_args(["-i", "kvaser", "-c", "0"]))
    logger = logging.getLogger("can")
    assert logger.propagate
    assert not [h for h in logger.handlers if type(h).__name__ == "_CanWarnings"]
    with caplog.at_level(logging.WARNING, logger="can"):
        logger.warning("bus-off on can0")
    assert [r.getMessage() for r in caplog.records] == ["bus-off on can0"]


@pytest.mark.parametrize("value", ["0", "", "yes", "true"])
def test_only_allow_udp_multicast_1_lifts_the_isolation_check(monkeypatch, value) -> None:
    """EPS_RT_ALLOW_UDP_MULTICAST must be exactly 1: '0' (a user turning it off), an empty
    value or another word keeps the refusal in a namespace with interfaces besides lo.
    This process's own namespace decides which outcome is right; nothing is opened."""
    import socket

    from eps_rt.canbus import check_network_isolation
    from eps_rt.errors import BusError

    others = [name for _, name in socket.if_nameindex() if name != "lo"]
    monkeypatch.setenv("EPS_RT_ALLOW_UDP_MULTICAST", value)
    if others:
        with pytest.raises(BusError, match=f"besides lo \\({', '.join(others)}\\)"):
            check_network_isolation("udp_multicast")
    else:
        check_network_isolation("udp_multicast")
    monkeypatch.setenv("EPS_RT_ALLOW_UDP_MULTICAST", "1")
    check_network_isolation("udp_multicast")                 # allowed on purpose
    monkeypatch.delenv("EPS_RT_ALLOW_UDP_MULTICAST")
    check_network_isolation("virtual")                       # only udp_multicast is checked


@pytest.mark.parametrize("flags", [[], ["-i", "virtual", "-c", "x"]])
def test_a_config_file_that_is_no_ini_file_is_one_line_naming_it(tmp_path: Path,
                                                                  flags: list[str]) -> None:
    """python-can reads ~/can.conf whatever the flags; one that configparser cannot read was a
    MissingSectionHeaderError traceback from every bus command."""
    import os

    (tmp_path / "can.conf").write_text("not ini\n")
    env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    out = subprocess.run([sys.executable, "-m", "eps_rt.cli", "run", "--print-config", *flags],
                         capture_output=True, text=True, timeout=60, env={**env,
                                                                          "HOME": str(tmp_path)})
    assert out.returncode == 1
    assert out.stderr.strip() == (
        f"error: cannot read python-can's config file: File contains no section headers.; "
        f"file: '{tmp_path / 'can.conf'}', line: 1; 'not ini\\n'")


@pytest.mark.parametrize(("env", "flags", "line"), [
    ({"CAN_BITRATE": "abc"}, [], "bitrate 'abc' from CAN_BITRATE"),
    ({}, ["-b", "-5"], "bitrate -5 from -b/--bitrate"),
    ({}, ["-b", "0"], "bitrate 0 from -b/--bitrate"),       # 0 bit/s is not a bitrate either
])
def test_a_bitrate_that_is_no_positive_integer_is_refused_naming_its_source(
        env: dict, flags: list[str], line: str) -> None:
    """python-can makes a number of a numeric CAN_BITRATE and passes 'abc' on as it is:
    --print-config showed "bitrate": "abc" and the run went on."""
    import os

    base = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    out = subprocess.run([sys.executable, "-m", "eps_rt.cli", "run", "--print-config", "-i",
                          "virtual", "-c", "x", *flags], capture_output=True, text=True,
                         timeout=60, env={**base, **env})
    assert out.returncode == 1
    assert out.stderr.strip() == (f"error: cannot open the CAN bus: {line}: not a positive "
                                  f"whole number of bit/s")


def test_an_unknown_interface_from_the_bus_table_names_the_table(tmp_path: Path) -> None:
    """The [bus] table of eps-rt's config file is a source of its own in the refusal."""
    import os

    config = tmp_path / "bench.toml"
    config.write_text('[bus]\ninterface = "nosuch"\n')
    env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    out = subprocess.run([sys.executable, "-m", "eps_rt.cli", "run", "--config", str(config),
                          "--print-config"], capture_output=True, text=True, timeout=60,
                         env={**env, "HOME": str(tmp_path)})
    assert out.returncode == 1
    assert out.stderr.strip() == ('error: cannot open the CAN bus: Unknown interface type '
                                  '"nosuch", from the [bus] table of the config file')


@pytest.mark.parametrize(("argv", "where"), [
    (["-i", "kvaser", "-c", "0"], "interface kvaser, channel 0"),
    (["-i", "kvaser", "-c", ""], "interface kvaser"),           # an empty channel is none
])
def test_the_error_line_gives_python_cans_reason_not_its_namespace_dump(
        argv: list[str], where: str) -> None:
    """python-can raises an ArgumentError 'Unable to instantiate bus from arguments {...}'
    around the real reason; the one line gives the reason."""
    import ctypes.util

    from eps_rt.errors import BusError

    if ctypes.util.find_library("canlib"):
        pytest.skip("Kvaser canlib is installed here")
    with pytest.raises(BusError) as caught:
        open_bus(_args(argv))
    wrapped = caught.value.__cause__
    assert isinstance(wrapped, argparse.ArgumentError) and wrapped.__cause__ is not None
    text = str(caught.value)
    assert text.startswith(f"cannot open the CAN bus ({where}): {wrapped.__cause__}")
    assert "Unable to instantiate" not in text and "{'interface'" not in text


def test_what_python_can_logs_while_a_bus_opens_is_handed_on_once_it_opened(caplog) -> None:
    """_CanWarnings holds the can logger's warnings while a bus opens (for the error line of
    a failed open); once the bus is open they reach the can logger's handling as ever."""
    import logging

    from eps_rt.canbus import _CanWarnings

    logger = logging.getLogger("can")
    with caplog.at_level(logging.WARNING, logger="can"):
        with _CanWarnings() as said:
            logger.warning("bitrate ignored by this interface")
            logger.info("not collected")
            assert caplog.records == []           # held back while the bus opens
        assert [r.getMessage() for r in said.records] == ["bitrate ignored by this interface"]
        assert [r.getMessage() for r in caplog.records] == ["bitrate ignored by this interface"]


def test_flags_win_over_defaults_and_a_none_default_is_no_default(monkeypatch) -> None:
    """resolved_bus_config: -i/-c first, then the keyword defaults (a [bus] table), then
    python-can's own sources; a default of None leaves the key to those sources."""
    from eps_rt.canbus import resolved_bus_config

    for name in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(name, raising=False)
    config = resolved_bus_config(_args(["-i", "virtual", "-c", "flag"]), interface="socketcan",
                                 channel="table", bitrate=500000)
    assert (config["interface"], config["channel"], config["bitrate"]) == ("virtual", "flag",
                                                                            500000)
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "env")
    config = resolved_bus_config(_args([]), interface=None, channel=None)
    assert (config["interface"], config["channel"]) == ("virtual", "env")


@pytest.mark.netns
def test_udp_multicast_from_can_interface_is_refused_like_the_flag(netns, tmp_path) -> None:
    """open_bus checks the interface python-can will open, wherever it comes from: with
    CAN_INTERFACE=udp_multicast and no -i, a check of the -i flag alone let eps-sim run open
    udp_multicast beside other interfaces. A namespace of the test's own with one more
    interface (a bridge, down) stands in for a host's network: nothing leaves even if the
    refusal failed."""
    import os

    netns.run(["ip", "link", "add", "epsqa_br", "type", "bridge"])
    env = {k: v for k, v in os.environ.items()
           if k != "EPS_RT_ALLOW_UDP_MULTICAST" and not k.startswith("CAN_")}
    env |= {"CAN_INTERFACE": "udp_multicast", "CAN_CHANNEL": netns.udp_channel,
            "HOME": str(tmp_path)}
    out = netns.run([sys.executable, "-m", "bench_sim.cli", "run", "--duration", "0.1"],
                    capture_output=True, text=True, timeout=60, check=False, env=env)
    assert out.returncode == 1, out.stderr
    assert out.stderr.strip().splitlines()[-1] == (
        "error: refusing udp_multicast: this network namespace has interfaces besides lo "
        "(epsqa_br), so its multicast would leave this machine; run it in a namespace of "
        "its own (ip netns add ...; ip netns exec ...) or set EPS_RT_ALLOW_UDP_MULTICAST=1")


def test_a_config_file_with_a_repeated_section_is_one_line_naming_it(tmp_path: Path) -> None:
    """Every configparser error of python-can's config file is the one line, not only a
    missing section header: a [default] given twice was a DuplicateSectionError."""
    import os

    conf = tmp_path / "can.conf"
    conf.write_text("[default]\ninterface = virtual\n[default]\nchannel = x\n")
    env = {k: v for k, v in os.environ.items() if not k.startswith("CAN_")}
    out = subprocess.run([sys.executable, "-m", "eps_rt.cli", "run", "--print-config", "-i",
                          "virtual", "-c", "x"], capture_output=True, text=True, timeout=60,
                         env={**env, "HOME": str(tmp_path)})
    assert out.returncode == 1
    assert out.stderr.strip() == (f"error: cannot read python-can's config file: While reading "
                                  f"from '{conf}' [line  3]: section 'default' already exists")


def test_print_config_shows_the_fd_flag(capsys, tmp_path, monkeypatch) -> None:
    """--fd is one of the bus keys python-can is given: --print-config shows it with the rest."""
    import json

    from eps_rt.cli import main

    monkeypatch.setenv("HOME", str(tmp_path))
    for name in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(name, raising=False)
    assert main(["run", "-i", "virtual", "-c", "x", "--fd", "--print-config"]) == 0
    assert json.loads(capsys.readouterr().out)["bus"] == {"interface": "virtual", "channel": "x",
                                                          "fd": True}
