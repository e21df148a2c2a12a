"""An independent Python implementation of the v1 frame format (test code): CRC-16/CCITT-FALSE
from binascii, COBS written out, for checking the Rust codec and the documented test vectors."""

from __future__ import annotations

import binascii
import struct


def crc16(data: bytes) -> int:
    return binascii.crc_hqx(data, 0xFFFF)


def cobs_encode(data: bytes) -> bytes:
    out = bytearray()
    block = bytearray()
    for byte in data:
        if byte == 0:
            out += bytes([len(block) + 1]) + block
            block = bytearray()
        else:
            block.append(byte)
            if len(block) == 254:
                out += b"\xff" + block
                block = bytearray()
    out += bytes([len(block) + 1]) + block
    return bytes(out)


def encode_frame(kind: int, seq: int, payload: bytes) -> bytes:
    raw = struct.pack("<BBH", 1, kind, seq) + payload
    raw += struct.pack("<H", crc16(raw))
    return cobs_encode(raw) + b"\x00"


# Message payloads v1 (docs/protocol.md): kind -> (struct format, field names).
MESSAGES: dict[int, tuple[str, tuple[str, ...]]] = {
    0x01: ("<BBBBI", ("protocol_version", "role", "software_major", "software_minor", "device_id")),
    0x02: ("<HHBii", ("telemetry_rate_hz", "watchdog_ms", "control_variable", "control_min", "control_max")),
    0x03: ("<", ()),
    0x04: ("<", ()),
    0x05: ("<I", ("host_time_ms",)),
    0x06: ("<Hii", ("hop_index", "control", "setpoint_um")),
    0x07: ("<IiiBBH", ("t_us", "stroke_um", "body_height_um", "valve", "flags", "hop_index")),
    0x08: (
        "<HiiiIII",
        (
            "hop_index",
            "control",
            "setpoint_um",
            "measured_apex_um",
            "apex_t_us",
            "touchdown_t_us",
            "liftoff_t_us",
        ),
    ),
    0x09: ("<BBIH", ("code", "valve", "t_us", "detail")),
    0x0A: ("<BBH", ("acked_kind", "status", "acked_seq")),
}


def pack_message(kind: int, fields: dict[str, int]) -> bytes:
    fmt, names = MESSAGES[kind]
    return struct.pack(fmt, *(fields[n] for n in names))


def unpack_message(kind: int, payload: bytes) -> dict[str, int]:
    fmt, names = MESSAGES[kind]
    return dict(zip(names, struct.unpack(fmt, payload), strict=True))
