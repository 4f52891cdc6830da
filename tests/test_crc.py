"""CRC-8/SAE-J1850 table and the E2E checksum rule of the DBC."""

from __future__ import annotations

import pytest
from crccheck.crc import Crc8SaeJ1850
from hypothesis import given
from hypothesis import strategies as st

from eps_rt.crc import (
    CRC8_SAE_J1850_CHECK,
    CRC8_SAE_J1850_TABLE,
    crc8_sae_j1850,
    e2e_crc,
)


def _bitwise_crc8(data: bytes) -> int:
    """Textbook shift-register CRC-8/SAE-J1850, one bit at a time (independent of the table)."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def test_catalogue_check_value() -> None:
    assert CRC8_SAE_J1850_CHECK == 0x4B
    assert crc8_sae_j1850(b"123456789") == 0x4B


@pytest.mark.parametrize(
    ("hex_data", "expected"),
    [  # AUTOSAR SWS CRC Library, CRC8 (SAE-J1850) check values
        ("00000000", 0x59),
        ("F20183", 0x37),
        ("0FAA0055", 0x79),
        ("00FF5511", 0xB8),
        ("3322 55AABBCCDDEEFF".replace(" ", ""), 0xCB),
        ("926B55", 0x8C),
        ("FFFFFFFF", 0x74),
    ],
)
def test_autosar_check_values(hex_data: str, expected: int) -> None:
    assert crc8_sae_j1850(bytes.fromhex(hex_data)) == expected


def test_table_has_256_entries_matching_the_polynomial() -> None:
    assert len(CRC8_SAE_J1850_TABLE) == 256
    assert CRC8_SAE_J1850_TABLE[0] == 0x00
    assert CRC8_SAE_J1850_TABLE[1] == 0x1D  # one shifted through = the polynomial
    # by hand: 0x80 -> 1D 3A 74 E8 CD 87 13 26 (eight shifts, xor 0x1D when the MSB falls out)
    assert CRC8_SAE_J1850_TABLE[0x80] == 0x26
    for byte in range(256):  # table[b] = b(x) * x^8 mod (x^8 + x^4 + x^3 + x^2 + 1)
        remainder = byte << 8
        for bit in range(15, 7, -1):
            if remainder & (1 << bit):
                remainder ^= 0x11D << (bit - 8)
        assert CRC8_SAE_J1850_TABLE[byte] == remainder


@given(st.binary(max_size=64))
def test_agrees_with_crccheck_and_bitwise(data: bytes) -> None:
    assert crc8_sae_j1850(data) == Crc8SaeJ1850.calc(data) == _bitwise_crc8(data)


@given(
    frame_id=st.integers(0, 0x7FF),
    data=st.binary(min_size=1, max_size=8),
    index=st.integers(0, 7),
)
def test_e2e_crc_covers_id_le_then_payload_without_crc_byte(
    frame_id: int, data: bytes, index: int
) -> None:
    index %= len(data)
    protected = bytes([frame_id & 0xFF, frame_id >> 8]) + data[:index] + data[index + 1 :]
    assert e2e_crc(frame_id, data, index) == Crc8SaeJ1850.calc(protected)
    # the CRC byte's own content does not matter
    altered = bytearray(data)
    altered[index] ^= 0xFF
    assert e2e_crc(frame_id, altered, index) == e2e_crc(frame_id, data, index)


def test_e2e_crc_depends_on_the_frame_id() -> None:
    data = bytes([0, 0x10, 0xDC, 0x05])
    assert e2e_crc(0x0A4, data, 0) != e2e_crc(0x0A5, data, 0)
    assert e2e_crc(0x0A4, data, 0) != e2e_crc(0x1A4, data, 0)  # the high ID byte counts too


@given(st.binary(max_size=32), st.binary(max_size=32))
def test_a_computation_continues_from_an_intermediate_register(head: bytes, tail: bytes) -> None:
    """``crc`` is the register before the final xor: the CRC of ``head`` xor 0xFF continues
    into ``tail`` as if both had been one run."""
    register = crc8_sae_j1850(head) ^ 0xFF
    assert crc8_sae_j1850(tail, crc=register) == crc8_sae_j1850(head + tail)
    assert crc8_sae_j1850(tail, crc=register) == Crc8SaeJ1850.calc(head + tail)
