"""Own-frame echoes (eps_rt.echo): consumed once each, other nodes' frames pass."""

from __future__ import annotations

import can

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
    foreign = Packer()
    foreign.next_counter("EPS_MotorTorqueCmd")
    assert not echo.is_echo(_cmd(foreign, -1.0))
    assert echo.is_echo(first) and echo.is_echo(second)
    assert not echo.is_echo(first)          # its echo was already consumed
    assert echo.echoes == 2


def test_only_the_last_depth_frames_are_remembered() -> None:
    packer, echo = Packer(), EchoFilter(depth=4)
    frames = [_cmd(packer, 0.1 * i) for i in range(6)]
    for frame in frames:
        echo.sent(frame)
    assert [echo.is_echo(f) for f in frames] == [False, False, True, True, True, True]


def test_which_interfaces_echo() -> None:
    with can.Bus(interface="virtual", channel="echo-test", receive_own_messages=False) as bus:
        assert not echoes_own_frames(bus)
