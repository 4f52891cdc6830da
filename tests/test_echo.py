"""Own-frame echoes (eps_rt.echo): consumed once each, other nodes' frames pass."""

from __future__ import annotations

import sys
import textwrap

import can
import pytest

from eps_rt.codec import Packer
from eps_rt.echo import EchoFilter, echoes_own_frames


def _cmd(packer: Packer, torque_nm: float) -> can.Message:
    return packer.pack("EPS_MotorTorqueCmd", {"MotorTorqueRequest": torque_nm,
                                              "ControlActive": 1})


def test_each_sent_frame_is_consumed_once_and_only_its_own_payload() -> None:
    packer, echo = Packer(), EchoFilter()
    first, second = _cmd(packer, 0.5), _cmd(packer, 0.5)    # same value, next counter
    echo.sent(first)
    echo.sent(second)
    # another node sending the same ID with another payload is traffic, not an echo
    assert not echo.is_echo(_cmd(Packer(), -1.0))
    assert echo.is_echo(first) and echo.is_echo(second)
    assert not echo.is_echo(first)          # its echo was already consumed
    assert echo.echoes == 2


def test_identical_frames_sent_twice_have_two_echoes() -> None:
    """A zero command repeats its payload every 16 frames (counter and CRC wrap): two such
    frames in flight are two echoes, and a third copy is another node's frame."""
    packer, echo = Packer(), EchoFilter()
    frames = [_cmd(packer, 0.0) for _ in range(17)]
    assert bytes(frames[0].data) == bytes(frames[16].data)
    for frame in frames:
        echo.sent(frame)
    assert echo.is_echo(frames[0]) and echo.is_echo(frames[16])
    assert not echo.is_echo(frames[0])
    assert echo.echoes == 2


def test_only_the_last_depth_frames_are_remembered() -> None:
    packer, echo = Packer(), EchoFilter(depth=4)
    frames = [_cmd(packer, 0.1 * i) for i in range(6)]
    for frame in frames:
        echo.sent(frame)
    assert [echo.is_echo(f) for f in frames] == [False, False, True, True, True, True]


def _echo_arrives(bus: can.BusABC) -> bool:
    """Send one frame on ``bus`` and say whether its own ``recv`` hands it back (measured on
    the real interface, the behaviour echoes_own_frames must predict)."""
    frame = can.Message(arbitration_id=0x7E1, data=b"\xe5\x01", is_extended_id=False)
    bus.send(frame)
    got = bus.recv(0.5)
    return got is not None and got.arbitration_id == 0x7E1 and bytes(got.data) == b"\xe5\x01"


def test_which_interfaces_echo_is_what_the_virtual_bus_does() -> None:
    """The answer must be the bus's behaviour: a virtual bus without receive_own_messages
    gives nothing back (before: only this False was asserted, so a function that always said
    False passed)."""
    with can.Bus(interface="virtual", channel="echo-test-off",
                 receive_own_messages=False) as bus:
        assert _echo_arrives(bus) is False
        assert echoes_own_frames(bus) is False


def test_a_virtual_bus_with_receive_own_messages_is_said_to_echo() -> None:
    with can.Bus(interface="virtual", channel="echo-test-on",
                 receive_own_messages=True) as bus:
        assert _echo_arrives(bus) is True
        assert echoes_own_frames(bus) is True


UDP_ECHO = textwrap.dedent("""
    import can, sys
    from eps_rt.echo import echoes_own_frames
    with can.Bus(interface="udp_multicast", channel=sys.argv[1]) as bus:
        bus.send(can.Message(arbitration_id=0x7E1, data=b"\\xe5\\x01", is_extended_id=False))
        got = bus.recv(2.0)
        echoed = (got is not None and got.arbitration_id == 0x7E1
                  and bytes(got.data) == b"\\xe5\\x01")
        print(type(bus).__name__, echoed, echoes_own_frames(bus))
""")


@pytest.mark.netns
def test_udp_multicast_echoes_and_is_said_to(netns) -> None:
    """On a real udp_multicast bus (one process, in a private namespace) the sent frame comes
    back to the sender, and echoes_own_frames says so."""
    out = netns.run([sys.executable, "-c", UDP_ECHO, netns.udp_channel], capture_output=True,
                    text=True, timeout=60)
    assert out.stdout.split() == ["UdpMulticastBus", "True", "True"], out.stderr


def test_a_service_on_an_echoing_bus_logs_and_counts_its_echoes_apart(tmp_path,
                                                                     pi_test_artifact) -> None:
    """A service on a virtual bus opened with receive_own_messages=True (each frame it sends
    comes back to its recv, as on udp_multicast), in lockstep with a scripted ECU for 320
    cycles, and a stranger sending five frames with the command's ID and its own payload: the
    MCAP log's /can/rx holds the ECU's and the stranger's frames and none of the service's
    352 (320 commands, 32 status frames at 100 Hz); 351 echoes are counted (the last
    command's is still queued), and the stranger's frames are not echoes."""
    import numpy as np

    from eps_rt.config import load_config
    from eps_rt.logger import open_log
    from eps_rt.logread import read_log
    from eps_rt.peer import ScriptedEcu
    from eps_rt.service import Service

    artifact = pi_test_artifact
    cfg = load_config({"service.reference": "step"}, env={})
    path = tmp_path / "echo.mcap"
    log = open_log(cfg, artifact, str(path))
    bus = can.Bus(interface="virtual", channel="echo-service", receive_own_messages=True)
    peer = can.Bus(interface="virtual", channel="echo-service")
    try:
        ecu = ScriptedEcu(peer)
        service = Service(cfg, bus, artifact, log=log)
        assert service.echo is not None
        for k in range(320):
            ecu.send()
            if 100 <= k < 105:
                peer.send(can.Message(arbitration_id=0x0A4, data=bytes([0xEE, k - 100, 0, 0]),
                                      is_extended_id=False))
            service.cycle(k * 1_000_000)
            ecu.receive()
            ecu.advance()
        summary = service.summary()
    finally:
        bus.shutdown()
        peer.shutdown()
        status = log.close()
    assert status == 0
    assert summary["own_echoes"] == 351
    table = read_log(path, topics=["/can/rx", "/can/tx"])
    rx_ids = np.asarray(table.table("/can/rx")["id"])
    tx_ids = np.asarray(table.table("/can/tx")["id"])
    assert (np.count_nonzero(tx_ids == 0x0A4), np.count_nonzero(tx_ids == 0x1A0)) == (320, 32)
    assert np.count_nonzero(rx_ids == 0x1A0) == 0                # no status came back
    assert sorted(table.table("/can/rx")["data"][rx_ids == 0x0A4].tolist()) == [
        f"ee{i:02x}0000" for i in range(5)]                       # the stranger's five only
    assert len(rx_ids) == 2 * 320 + 5                             # the ECU's two a cycle
