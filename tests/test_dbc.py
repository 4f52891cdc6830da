"""A DBC other than the shipped one (``service.dbc``): range limits that are no exact float.

The shipped DBC's limits are whole numbers of LSBs whose products come out exact in floats
(tests/test_contract.py checks every one). A user's DBC for another ECU need not: with a factor
of 0.1, the raw value 73 decodes to ``73 * 0.1 = 7.300000000000001``, beyond a stated maximum of
7.3, and a limit of 2.27 is no multiple of 0.1 at all. Whatever the limits, a frame the packer
emits must pass the parser of the same DBC, and a raw value at the stated limit must pass.
"""

from __future__ import annotations

from pathlib import Path

import can
import numpy as np
import pytest

from eps_rt.codec import CodecError, Packer, Parser, load_dbc
from eps_rt.crc import crc8_sae_j1850
from eps_rt.resources import dbc_path

SENSOR_LINE = ' SG_ TorsionBarTorque : 16|16@1- (0.001,0) [-20|20] "Nm" EPS_RT'
REQUEST_LINE = ' SG_ MotorTorqueRequest : 16|16@1- (0.001,0) [-10|10] "Nm" EPS_ECU'


@pytest.fixture(scope="module")
def user_dbc(tmp_path_factory: pytest.TempPathFactory) -> Path:
    text = dbc_path().read_text()
    assert SENSOR_LINE in text and REQUEST_LINE in text
    text = text.replace(SENSOR_LINE, SENSOR_LINE.replace("(0.001,0) [-20|20]",
                                                         "(0.1,0) [-7.3|7.3]"))
    text = text.replace(REQUEST_LINE, REQUEST_LINE.replace("(0.001,0) [-10|10]",
                                                           "(0.1,0) [-2.27|2.27]"))
    path = tmp_path_factory.mktemp("dbc") / "user.dbc"
    path.write_text(text)
    return path


def _sensor_frame(raw: int, counter: int = 0) -> can.Message:
    body = bytes([counter]) + raw.to_bytes(2, "little", signed=True)
    crc = crc8_sae_j1850(bytes([0xA0, 0x00]) + body)
    return can.Message(arbitration_id=0x0A0, is_extended_id=False, data=bytes([crc]) + body)


@pytest.mark.parametrize("raw", [73, -73])
def test_a_raw_value_at_the_stated_limit_passes_the_parser(user_dbc: Path, raw: int) -> None:
    parser = Parser(load_dbc(user_dbc), messages=["EPS_TorqueSensor"])
    got = parser.feed(_sensor_frame(raw), 1)
    assert parser.health["EPS_TorqueSensor"].range_errors == 0
    assert got is not None and got.values["TorsionBarTorque"] == pytest.approx(raw * 0.1)


@pytest.mark.parametrize("raw", [74, -74, 32767, -32768])
def test_one_lsb_beyond_the_stated_limit_is_still_a_range_error(user_dbc: Path,
                                                                raw: int) -> None:
    parser = Parser(load_dbc(user_dbc), messages=["EPS_TorqueSensor"])
    assert parser.feed(_sensor_frame(raw), 1) is None
    assert parser.health["EPS_TorqueSensor"].range_errors == 1


def test_every_value_the_packer_accepts_passes_the_parser_of_the_same_dbc(user_dbc: Path) -> None:
    db = load_dbc(user_dbc)
    packer, parser = Packer(db), Parser(db)
    for value in [*np.linspace(-7.3, 7.3, 1461), -7.3, 7.3]:
        msg = packer.pack("EPS_TorqueSensor", {"TorsionBarTorque": float(value),
                                               "TorqueSensorStatus": 0})
        got = parser.feed(msg, 1)
        assert got is not None, value
        assert abs(got.values["TorsionBarTorque"] - value) <= 0.05 + 1e-9
    for value in [*np.linspace(-2.27, 2.27, 455), -2.27, 2.27]:
        msg = packer.pack("EPS_MotorTorqueCmd", {"MotorTorqueRequest": float(value),
                                                 "ControlActive": 1})
        got = parser.feed(msg, 1)
        assert got is not None, value
        # a limit between two LSBs: the command goes out as the nearest raw value inside it
        assert -2.27 <= got.values["MotorTorqueRequest"] <= 2.27
        assert abs(got.values["MotorTorqueRequest"] - value) < 0.1
    assert sum(h.rejected for h in parser.health.values()) == 0


def test_the_request_at_a_limit_between_two_lsbs_is_the_largest_raw_inside(
        user_dbc: Path) -> None:
    packer = Packer(load_dbc(user_dbc))
    for value, raw in [(2.27, 22), (2.26, 22), (2.24, 22), (2.2, 22), (-2.27, -22), (0.0, 0)]:
        data = packer.pack("EPS_MotorTorqueCmd", {"MotorTorqueRequest": value,
                                                  "ControlActive": 1}).data
        assert int.from_bytes(data[2:4], "little", signed=True) == raw, value
    with pytest.raises(CodecError, match="outside its DBC range"):
        packer.pack("EPS_MotorTorqueCmd", {"MotorTorqueRequest": 2.2700001, "ControlActive": 1})


def test_a_value_beyond_what_the_bits_carry_is_refused_not_clamped(tmp_path: Path) -> None:
    """A user DBC stating +-10 Nm on 12 signed bits (raw -2048..2047, so +-2.048 Nm at 1 mNm):
    3 Nm is inside the stated range but not sendable; the packer refuses it rather than send
    2.047 Nm as if it were 3. Within one LSB of the bits' end it still rounds onto the grid."""
    text = dbc_path().read_text()
    path = tmp_path / "narrow.dbc"
    path.write_text(text.replace(REQUEST_LINE, REQUEST_LINE.replace("16|16@1-", "16|12@1-")))
    packer, parser = Packer(load_dbc(path)), Parser(load_dbc(path))
    for value in (3.0, -3.0, 2.048, -2.0495, 9.999):
        with pytest.raises(CodecError, match=r"beyond what its bits carry \[-2.048, 2.047\]"):
            packer.pack("EPS_MotorTorqueCmd", {"MotorTorqueRequest": value, "ControlActive": 1})
    for value, sent in ((2.047, 2.047), (2.0475, 2.047), (-2.048, -2.048), (-2.0484, -2.048)):
        got = parser.feed(packer.pack("EPS_MotorTorqueCmd", {"MotorTorqueRequest": value,
                                                             "ControlActive": 1}), 1)
        assert got is not None and got.values["MotorTorqueRequest"] == pytest.approx(sent)


def _fd_dbc(tmp_path: Path) -> Path:
    """The shipped DBC with every message a CAN FD frame (VFrameFormat StandardCAN_FD)."""
    text = dbc_path().read_text()
    cycle_def = 'BA_DEF_ BO_  "GenMsgCycleTime" INT 0 65535;'
    cycle_default = 'BA_DEF_DEF_  "GenMsgCycleTime" 0;'
    assert cycle_def in text and cycle_default in text
    formats = ",".join(['"StandardCAN"', '"ExtendedCAN"', '"reserved"', '"J1939PG"',
                        *['"reserved"'] * 10, '"StandardCAN_FD"', '"ExtendedCAN_FD"'])
    text = text.replace(cycle_def, f'{cycle_def}\nBA_DEF_ BO_  "VFrameFormat" ENUM  {formats};')
    text = text.replace(cycle_default, f'{cycle_default}\nBA_DEF_DEF_  "VFrameFormat" '
                                       f'"StandardCAN_FD";')
    path = tmp_path / "fd.dbc"
    path.write_text(text)
    return path


def test_a_can_fd_dbc_packs_fd_frames_its_parser_accepts(tmp_path: Path) -> None:
    """A DBC whose messages are CAN FD: the packer sends them as FD frames, so the parser of
    the same DBC (the service's, the simulator's) accepts every one; the same payload as a
    classic frame is still a format error. The shipped DBC's frames stay classic."""
    db = load_dbc(_fd_dbc(tmp_path))
    assert all(message.is_fd for message in db.messages)
    packer, parser = Packer(db), Parser(db)
    values = {"EPS_TorqueSensor": {"TorsionBarTorque": 1.25, "TorqueSensorStatus": 0},
              "EPS_RotorVelocity": {"RotorVelocity": -3.5, "RotorVelocityStatus": 0},
              "EPS_MotorTorqueCmd": {"MotorTorqueRequest": 0.5, "ControlActive": 1},
              "EPS_TorqueReference": {"SteeringTorqueReference": 1.0, "ReferenceValid": 1},
              "EPS_ControllerStatus": {"State": 1, "FaultCode": 0, "LoopOverruns": 7}}
    for name, signals in values.items():
        msg = packer.pack(name, signals)
        assert msg.is_fd, name
        got = parser.feed(msg, 1)
        assert got is not None and got.name == name, parser.health[name].as_dict()
        for signal, value in signals.items():
            assert got.values[signal] == pytest.approx(value), (name, signal)
    classic = packer.pack("EPS_TorqueSensor", values["EPS_TorqueSensor"])
    classic.is_fd = False
    assert parser.feed(classic, 2) is None
    assert parser.health["EPS_TorqueSensor"].format_errors == 1
    assert not Packer().pack("EPS_TorqueSensor", values["EPS_TorqueSensor"]).is_fd


def test_the_core_clamped_to_a_whole_lsb_limit_sends_without_an_error(tmp_path: Path) -> None:
    """A user DBC with the request at 0.1 Nm in [-7.3, 7.3] and a torque limit of 7.3 Nm
    (accepted by the config check): the core clamps a saturated command to 73 steps of 0.1,
    7.300000000000001 in floats, a hair beyond the stated 7.3. It is raw 73, inside the range:
    the packer sends it and the parser reads 7.3, rather than the service stopping on a
    CodecError in the middle of a run."""
    from eps_rt.artifact import load_artifact, write_artifact
    from eps_rt.config import load_config
    from eps_rt.core import CoreInputs, build_core

    path = tmp_path / "coarse.dbc"
    path.write_text(dbc_path().read_text().replace(
        REQUEST_LINE, REQUEST_LINE.replace("(0.001,0) [-10|10]", "(0.1,0) [-7.3|7.3]")))
    config = load_config({"service.reference": "step", "service.dbc": str(path),
                          "limits.torque_limit_nm": 7.3, "limits.rate_limit_nm_per_s": 1000.0},
                         env={})
    artifact_path = tmp_path / "p.json"
    write_artifact(artifact_path, name="p_test", dt_s=1e-3, A=[[0.0]], B=[[0.0, 0.0, 0.0]],
                   C=[[0.0]], D=[[100.0, -100.0, 0.0]], design={"method": "test P"})
    core = build_core(config, load_artifact(artifact_path))
    packer, parser = Packer(load_dbc(path)), Parser(load_dbc(path))
    sent = []
    for k in range(40):
        r = 1.0 if k < 20 else -1.0
        out = core.step(k, CoreInputs(r, 0.0, 0.0, 0, 0, 0))
        frame = parser.feed(packer.pack("EPS_MotorTorqueCmd", {
            "MotorTorqueRequest": out.motor_torque_cmd_nm, "ControlActive": 1}), k)
        assert frame is not None, parser.health["EPS_MotorTorqueCmd"].as_dict()
        sent.append(frame.values["MotorTorqueRequest"])
    assert max(sent) == pytest.approx(7.3) and min(sent) == pytest.approx(-7.3)


def test_sendable_range_is_the_raw_values_inside_the_stated_one(user_dbc: Path) -> None:
    """MotorTorqueRequest of the user DBC: factor 0.1, stated [-2.27, 2.27]: the values a frame
    can carry inside it are the raw -22..22, so +-2.2 Nm,
    not the stated +-2.27 that no raw value has."""
    packer = Packer(load_dbc(user_dbc))
    low, high = packer.sendable_range("EPS_MotorTorqueCmd", "MotorTorqueRequest")
    assert (low, high) == pytest.approx((-2.2, 2.2), abs=1e-12)
    assert Packer().sendable_range("EPS_MotorTorqueCmd", "MotorTorqueRequest") == (-10.0, 10.0)
    with pytest.raises(CodecError, match="EPS_MotorTorqueCmd: no value signal 'CRC'"):
        packer.sendable_range("EPS_MotorTorqueCmd", "CRC")
