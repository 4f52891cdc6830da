"""CRC-8/SAE-J1850 by table, and the E2E checksum of the eps-rt CAN contract.

CRC-8/SAE-J1850 in the Rocksoft model of the CRC catalogue: width 8, poly 0x1D, init 0xFF,
refin false, refout false, xorout 0xFF, check 0x4B (the CRC of ``b"123456789"``). It is the
CRC of AUTOSAR E2E profiles 1 and 2.

The E2E rule of ``dbc/eps.dbc`` (DESIGN.md): the CRC byte of a frame covers the frame ID as
two bytes, little-endian (low byte first), then every payload byte except the CRC byte itself,
in payload order.
"""

from __future__ import annotations

from collections.abc import Iterable

CRC8_SAE_J1850_POLY = 0x1D
CRC8_SAE_J1850_INIT = 0xFF
CRC8_SAE_J1850_XOROUT = 0xFF
CRC8_SAE_J1850_CHECK = 0x4B
"""Catalogue check value: ``crc8_sae_j1850(b"123456789")``."""


def _make_table(poly: int) -> tuple[int, ...]:
    """Return the 256-entry MSB-first (non-reflected) lookup table of an 8-bit CRC."""
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


CRC8_SAE_J1850_TABLE: tuple[int, ...] = _make_table(CRC8_SAE_J1850_POLY)
"""``table[b]`` is the CRC register after shifting the byte ``b`` through a zero register."""


def crc8_sae_j1850(data: Iterable[int], crc: int = CRC8_SAE_J1850_INIT) -> int:
    """CRC-8/SAE-J1850 of ``data``.

    Parameters
    ----------
    data : bytes-like or iterable of int (0..255)
        The bytes to protect, in transmission order.
    crc : int, default 0xFF
        Start register (the catalogue's init). Pass an intermediate *register* value (before
        the final xor) to continue a computation; normal callers leave it.

    Returns
    -------
    int
        The CRC, 0..255, final xor applied.
    """
    table = CRC8_SAE_J1850_TABLE
    for byte in data:
        crc = table[crc ^ byte]
    return crc ^ CRC8_SAE_J1850_XOROUT


def e2e_crc(frame_id: int, data: bytes | bytearray, crc_index: int) -> int:
    """E2E checksum of one frame of the eps-rt contract.

    Parameters
    ----------
    frame_id : int
        11-bit standard CAN identifier (0..0x7FF); the two ID bytes enter low byte first.
    data : bytes-like, shape (dlc,)
        The whole payload as sent, CRC byte included (its content is ignored).
    crc_index : int
        Index of the CRC byte inside ``data``; that byte is skipped.

    Returns
    -------
    int
        The value the CRC byte must hold, 0..255.
    """
    table = CRC8_SAE_J1850_TABLE
    crc = table[CRC8_SAE_J1850_INIT ^ (frame_id & 0xFF)]
    crc = table[crc ^ ((frame_id >> 8) & 0xFF)]
    for index, byte in enumerate(data):
        if index != crc_index:
            crc = table[crc ^ byte]
    return crc ^ CRC8_SAE_J1850_XOROUT
