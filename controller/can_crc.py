"""Checksums used on the powerctl CAN bus.

* ``crc8_sae_j1850``: CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF, not reflected;
  check value 0x4B for ASCII "123456789"). powerctl's ``PowerLimits`` and ``MotorLimits``
  frames carry it in byte 7, computed over data bytes 0..6 (which include the rolling counter).
* ``orion_checksum``: the Orion BMS 2 checksum byte, (frame ID + DLC + sum of the other
  data bytes) mod 256, carried in the last byte of Orion's 0x6B0/0x6B1-style frames.

The CRC is table-driven (table precomputed at import); neither allocates per call.
"""

from __future__ import annotations

CRC8_SAE_J1850_POLY = 0x1D
CRC8_SAE_J1850_INIT = 0xFF
CRC8_SAE_J1850_XOROUT = 0xFF


def _build_table(poly: int) -> tuple[int, ...]:
    """MSB-first CRC-8 lookup table for ``poly`` (256 entries)."""
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_CRC8_SAE_J1850_TABLE: tuple[int, ...] = _build_table(CRC8_SAE_J1850_POLY)


def crc8_sae_j1850(data: bytes | bytearray | memoryview) -> int:
    """CRC-8/SAE-J1850 of ``data`` (0..255)."""
    table = _CRC8_SAE_J1850_TABLE
    crc = CRC8_SAE_J1850_INIT
    for byte in data:
        crc = table[crc ^ byte]
    return crc ^ CRC8_SAE_J1850_XOROUT


def orion_checksum(frame_id: int, data: bytes | bytearray | memoryview) -> int:
    """Orion BMS 2 checksum for a frame whose last byte is the checksum.

    ``(frame_id + len(data) + sum(data[:-1])) & 0xFF``; ``data`` is the whole payload
    including the checksum byte itself (which is excluded from the sum).
    """
    length = len(data)
    if length == 0:
        raise ValueError("orion_checksum needs at least the checksum byte")
    return (frame_id + length + sum(data[:-1])) & 0xFF


def with_crc8_in_byte7(payload_le: int) -> bytes:
    """The 8-byte frame of ``payload_le`` (bytes 0..6 as a little-endian integer, byte 7 zero)
    with CRC-8/SAE-J1850 over bytes 0..6 in byte 7 (the powerctl frame layout; unrolled)."""
    d = payload_le.to_bytes(8, "little")
    t = _CRC8_SAE_J1850_TABLE
    c = t[t[t[t[t[t[t[CRC8_SAE_J1850_INIT ^ d[0]] ^ d[1]] ^ d[2]] ^ d[3]] ^ d[4]] ^ d[5]] ^ d[6]]
    return (payload_le | ((c ^ CRC8_SAE_J1850_XOROUT) << 56)).to_bytes(8, "little")
