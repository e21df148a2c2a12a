"""The frame codec: documented test vectors, agreement with an independent implementation, and
rejection of garbled, truncated and random input."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from protocol_reference import crc16
from protocol_reference import encode_frame as reference_encode

from hopper import _core

DOC = Path(__file__).resolve().parents[1] / "docs" / "protocol.md"


def vectors() -> list[tuple[int, int, bytes, bytes]]:
    rows = re.findall(
        r"^\| (0x[0-9a-f]+) \| (\S+) \| (\S+|\(empty\)) \| `([0-9a-f]+)` \|$", DOC.read_text(), re.M
    )
    out = []
    for kind, seq, payload, frame in rows:
        data = b"" if payload == "(empty)" else bytes.fromhex(payload.strip("`"))
        out.append((int(kind, 16), int(seq, 0), data, bytes.fromhex(frame)))
    assert len(out) >= 4
    return out


def test_crc_is_ccitt_false() -> None:
    assert crc16(b"123456789") == 0x29B1


def test_documented_vectors_match_both_implementations() -> None:
    for kind, seq, payload, frame in vectors():
        assert _core.encode_frame(kind, seq, payload) == frame
        assert reference_encode(kind, seq, payload) == frame
        decoder = _core.FrameDecoder()
        assert decoder.feed(frame) == [(kind, seq, payload)]


@settings(max_examples=300, deadline=None)
@given(kind=st.integers(0, 255), seq=st.integers(0, 65535), payload=st.binary(max_size=64))
def test_rust_and_python_encoders_agree(kind: int, seq: int, payload: bytes) -> None:
    frame = _core.encode_frame(kind, seq, payload)
    assert frame == reference_encode(kind, seq, payload)
    assert frame.count(0) == 1 and frame.endswith(b"\x00")


def test_garbled_truncated_and_random_input_is_rejected_and_counted() -> None:
    good = _core.encode_frame(6, 10, b"\x01\x02\x03")
    garbled = bytearray(good)
    garbled[2] ^= 0x40
    truncated = good[:-3] + b"\x00"
    rng = np.random.default_rng(0)
    noise = rng.integers(0, 256, size=20_000, dtype=np.uint8).tobytes()
    decoder = _core.FrameDecoder()
    frames = decoder.feed(bytes(garbled) + truncated + noise + b"\x00" + good)
    assert frames[-1] == (6, 10, b"\x01\x02\x03")
    assert decoder.bad >= 3 and decoder.good == len(frames)
    assert decoder.last_error is not None
