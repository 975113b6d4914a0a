"""Wire format of one CAN frame in one Zenoh sample (version 1).

Every sample published on ``<key_prefix>/<channel>`` carries exactly one frame, little-endian::

    offset size type  field
    0      1    u8    version (= 1)
    1      1    u8    flags: 0x01 extended id, 0x02 remote, 0x04 error frame, 0x08 CAN FD,
                             0x10 bit-rate switch, 0x20 error-state indicator (bits 6-7 zero)
    2      4    u32   arbitration id (11 or 29 significant bits)
    6      1    u8    dlc (for CAN FD: the data length in bytes, as python-can stores it)
    7      8    f64   timestamp, seconds since the Unix epoch (sender's clock at send)
    15     8    u64   sender id (random per bus instance; used to suppress own frames)
    23     4    u32   sequence number per sender, from 0, wrapping at 2**32
    27     n    bytes data (n = sample length - 27; 0..8 classic, 0..64 FD)

A receiver drops (and counts) samples that are shorter than the header, carry another version or
set reserved flag bits. A new incompatible layout gets a new version number.

Control messages (queries to ``<key>/flush/<bus id>`` and their replies), little-endian::

    query: u8 version (= 1), u8 kind (0 hello, 1 flush, 2 bye), u64 asking bus id,
           u32 sequence number of the asker's last frame (flush, bye)
    reply: u8 version (= 1), u8 1 if any frame of the asker was received, u64 answering bus id,
           u32 sequence number of the last frame received from the asker
"""

from __future__ import annotations

import struct
from enum import IntEnum
from typing import NamedTuple

import can
from can.typechecking import Channel

WIRE_VERSION = 1

FLAG_EXTENDED = 0x01
FLAG_REMOTE = 0x02
FLAG_ERROR = 0x04
FLAG_FD = 0x08
FLAG_BRS = 0x10
FLAG_ESI = 0x20
_FLAGS_KNOWN = FLAG_EXTENDED | FLAG_REMOTE | FLAG_ERROR | FLAG_FD | FLAG_BRS | FLAG_ESI

_HEADER = struct.Struct("<BBIBdQI")
HEADER_SIZE = _HEADER.size  # 27 bytes
MAX_DATA_CLASSIC = 8
MAX_DATA_FD = 64
_SEQ_MASK = 0xFFFFFFFF


_CONTROL = struct.Struct("<BBQI")
CONTROL_SIZE = _CONTROL.size  # 14 bytes


class ControlKind(IntEnum):
    """What a control query asks: route check at open, delivery check, or departure notice."""

    HELLO = 0
    FLUSH = 1
    BYE = 2


class Control(NamedTuple):
    """A decoded control query (``flag``: its kind) or reply (``flag``: 1 if any frame seen)."""

    flag: int
    bus_id: int
    sequence: int


class WireFormatError(ValueError):
    """A sample is not a version-1 frame, or a frame cannot be encoded."""


class DecodedFrame(NamedTuple):
    """A received frame with its transport metadata."""

    message: can.Message
    sender_id: int
    sequence: int


def encode_frame(msg: can.Message, timestamp_s: float, sender_id: int, sequence: int) -> bytes:
    """Encode ``msg`` with the given send time (s since epoch), sender id and sequence number."""
    data = bytes(msg.data) if msg.data is not None else b""
    limit = MAX_DATA_FD if msg.is_fd else MAX_DATA_CLASSIC
    if len(data) > limit:
        raise WireFormatError(f"frame data is {len(data)} bytes; at most {limit} allowed")
    if not 0 <= msg.arbitration_id <= 0x1FFFFFFF:
        raise WireFormatError(f"arbitration id {msg.arbitration_id:#x} is outside 0..0x1FFFFFFF")
    if not 0 <= msg.dlc <= 0xFF:
        raise WireFormatError(f"dlc {msg.dlc} is outside 0..255")
    flags = (
        (FLAG_EXTENDED if msg.is_extended_id else 0)
        | (FLAG_REMOTE if msg.is_remote_frame else 0)
        | (FLAG_ERROR if msg.is_error_frame else 0)
        | (FLAG_FD if msg.is_fd else 0)
        | (FLAG_BRS if msg.bitrate_switch else 0)
        | (FLAG_ESI if msg.error_state_indicator else 0)
    )
    header = _HEADER.pack(
        WIRE_VERSION,
        flags,
        msg.arbitration_id,
        msg.dlc,
        timestamp_s,
        sender_id,
        sequence & _SEQ_MASK,
    )
    return header + data


def encode_control(flag: int, bus_id: int, sequence: int) -> bytes:
    """A control query or reply (see the module docstring)."""
    return _CONTROL.pack(WIRE_VERSION, flag, bus_id, sequence & _SEQ_MASK)


def decode_control(payload: bytes) -> Control:
    """Decode a control query or reply; raise :class:`WireFormatError` if it is not one."""
    if len(payload) != CONTROL_SIZE:
        raise WireFormatError(f"control message of {len(payload)} bytes; expected {CONTROL_SIZE}")
    version, flag, bus_id, sequence = _CONTROL.unpack(payload)
    if version != WIRE_VERSION:
        raise WireFormatError(f"control version {version}; this build reads {WIRE_VERSION}")
    return Control(flag, bus_id, sequence)


_ORIGIN = struct.Struct("<Q I")  # sender id and sequence, at offset 15


def check_frame(payload: bytes) -> tuple[int, int]:
    """Validate a sample's header cheaply; return its (sender id, sequence number).

    Raises :class:`WireFormatError` for exactly the samples :func:`decode_frame` rejects."""
    n = len(payload)
    if n < HEADER_SIZE:
        raise WireFormatError(f"sample of {n} bytes is shorter than the header")
    version, flags = payload[0], payload[1]
    if version != WIRE_VERSION:
        raise WireFormatError(f"wire version {version}; this build reads {WIRE_VERSION}")
    if flags & ~_FLAGS_KNOWN:
        raise WireFormatError(f"reserved flag bits set: {flags:#04x}")
    if n - HEADER_SIZE > (MAX_DATA_FD if flags & FLAG_FD else MAX_DATA_CLASSIC):
        raise WireFormatError(f"frame data is {n - HEADER_SIZE} bytes")
    sender_id, sequence = _ORIGIN.unpack_from(payload, 15)
    return sender_id, sequence


def decode_frame(payload: bytes, channel: Channel | None = None) -> DecodedFrame:
    """Decode one sample payload; raise :class:`WireFormatError` if it is not a v1 frame."""
    if len(payload) < HEADER_SIZE:
        raise WireFormatError(f"sample of {len(payload)} bytes is shorter than the header")
    version, flags, arbitration_id, dlc, timestamp_s, sender_id, sequence = _HEADER.unpack_from(
        payload
    )
    if version != WIRE_VERSION:
        raise WireFormatError(f"wire version {version}; this build reads {WIRE_VERSION}")
    if flags & ~_FLAGS_KNOWN:
        raise WireFormatError(f"reserved flag bits set: {flags:#04x}")
    is_fd = bool(flags & FLAG_FD)
    data = payload[HEADER_SIZE:]
    if len(data) > (MAX_DATA_FD if is_fd else MAX_DATA_CLASSIC):
        raise WireFormatError(f"frame data is {len(data)} bytes")
    msg = can.Message(
        timestamp=timestamp_s,
        arbitration_id=arbitration_id,
        is_extended_id=bool(flags & FLAG_EXTENDED),
        is_remote_frame=bool(flags & FLAG_REMOTE),
        is_error_frame=bool(flags & FLAG_ERROR),
        channel=channel,
        dlc=dlc,
        data=data,
        is_fd=is_fd,
        is_rx=True,
        bitrate_switch=bool(flags & FLAG_BRS),
        error_state_indicator=bool(flags & FLAG_ESI),
        check=False,
    )
    return DecodedFrame(msg, sender_id, sequence)
