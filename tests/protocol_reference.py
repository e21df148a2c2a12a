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
