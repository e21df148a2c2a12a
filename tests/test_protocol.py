"""The frame codec: documented test vectors, agreement with an independent implementation, and
rejection of garbled, truncated and random input."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from protocol_reference import MESSAGES, crc16, pack_message, unpack_message
from protocol_reference import encode_frame as reference_encode

from hopper import _core
from hopper.hil import messages as m
from hopper.hil.driver import DeviceConfig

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


def message_vectors() -> list[tuple[str, int, int, bytes, bytes]]:
    section = DOC.read_text().split("## Message test vectors")[1]
    rows = re.findall(r"^\| ([^|]+) \| (0x[0-9a-f]+) \| (\d+) \| (\S+) \| `([0-9a-f]+)` \|$", section, re.M)
    out = []
    for name, kind, seq, payload, frame in rows:
        data = b"" if payload == "(empty)" else bytes.fromhex(payload.strip("`"))
        out.append((name, int(kind, 16), int(seq), data, bytes.fromhex(frame)))
    return out


def test_documented_message_vectors_match_rust_and_python() -> None:
    vectors = message_vectors()
    assert sorted(kind for _, kind, *_ in vectors) == list(range(1, 11))
    for name, kind, seq, payload, frame in vectors:
        fields = _core.decode_message(kind, payload)
        assert fields == unpack_message(kind, payload), name
        assert _core.encode_message(kind, fields) == payload == pack_message(kind, fields), name
        assert reference_encode(kind, seq, payload) == _core.encode_frame(kind, seq, payload) == frame, name
        assert _core.FrameDecoder().feed(frame) == [(kind, seq, payload)], name


def _fields(kind: int) -> st.SearchStrategy[dict[str, int]]:
    fmt, names = MESSAGES[kind]
    ranges = {"B": (0, 255), "H": (0, 65535), "I": (0, 2**32 - 1), "i": (-(2**31), 2**31 - 1)}
    enums = {"role": (0, 1), "control_variable": (0, 1), "valve": (0, 2), "code": (1, 4), "status": (0, 5)}
    return st.fixed_dictionaries(
        {n: st.integers(*enums.get(n, ranges[c])) for n, c in zip(names, fmt[1:], strict=True)}
    )


@settings(max_examples=400, deadline=None)
@given(data=st.data(), kind=st.integers(1, 10))
def test_rust_and_python_message_codecs_agree(data: st.DataObject, kind: int) -> None:
    fields = data.draw(_fields(kind))
    payload = pack_message(kind, fields)
    assert _core.encode_message(kind, fields) == payload
    assert _core.decode_message(kind, payload) == fields


def test_bad_message_payloads_are_rejected_with_the_field_named() -> None:
    with pytest.raises(ValueError, match="payload: 3 bytes"):
        _core.decode_message(0x0A, b"\x01\x02\x03")
    with pytest.raises(ValueError, match="kind: 0x20"):
        _core.decode_message(0x20, b"")
    with pytest.raises(ValueError, match="undefined value at byte 12"):
        _core.decode_message(0x07, bytes(12) + b"\x03" + bytes(3))
    # A fault code (1-4) or an ack status (0-5) that v1 does not define.
    for code in (0, 5, 7):
        with pytest.raises(ValueError, match="undefined value at byte 0 of kind 0x09"):
            _core.decode_message(0x09, bytes([code, 2]) + bytes(6))
    with pytest.raises(ValueError, match="undefined value at byte 1 of kind 0x0a"):
        _core.decode_message(0x0A, bytes([6, 9, 4, 0]))
    with pytest.raises(ValueError, match="hop_index: 70000"):
        _core.encode_message(0x06, {"hop_index": 70000, "control": 0, "setpoint_um": 0})
    with pytest.raises(ValueError, match="control: missing"):
        _core.encode_message(0x06, {"hop_index": 1})


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: _core.encode_frame(256, 0, b""), r"kind must be an integer in \[0, 255\], got 256"),
        (lambda: _core.encode_frame(6, 65536, b""), r"seq must be an integer in \[0, 65535\], got 65536"),
        (lambda: _core.encode_frame(6, -1, b""), r"seq must be an integer in \[0, 65535\], got -1"),
        (lambda: _core.encode_frame(6, 0, bytes(65)), "too long"),
        (lambda: _core.decode_message(300, b""), r"kind must be an integer in \[0, 255\]"),
        (lambda: _core.encode_message(-1, {}), r"kind must be an integer in \[0, 255\]"),
        (lambda: _core.encode_frame(2**70, 0, b""), r"kind must be an integer in \[0, 255\]"),
        (lambda: _core.decode_message(2**63, b""), r"kind must be an integer in \[0, 255\]"),
    ],
)
def test_codec_arguments_out_of_range_are_value_errors_naming_them(call, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        call()


def test_micro_units_clamp_to_the_wire_range_and_never_read_back_as_missing() -> None:
    """A finite value beyond the 32-bit range of micro-units goes out as the nearest one on the wire:
    never as MISSING (read back as NaN, "unknown"), which is reserved for a NaN."""
    lowest = m.MISSING_I32 + 1
    assert m.to_micro(-1e4) == m.to_micro(-2147.483648) == m.to_micro(-1e300) == lowest
    assert m.to_micro(1e4) == m.to_micro(1e300) == 2**31 - 1
    assert m.from_micro(m.to_micro(-1e4)) == m.from_micro(m.to_micro(-2147.483647)) == -2147.483647
    assert m.to_micro(math.nan) == m.MISSING_I32 and math.isnan(m.from_micro(m.MISSING_I32))
    # A command and a configuration with such values encode, and decode as the clamped values.
    payload = _core.encode_message(m.COMMAND, {"hop_index": 0, "control": m.to_micro(-1e4), "setpoint_um": 0})
    assert _core.decode_message(m.COMMAND, payload)["control"] == lowest
    fields = DeviceConfig(limits=(-1e4, 1e4)).fields()
    assert (fields["control_min"], fields["control_max"]) == (lowest, 2**31 - 1)
    assert _core.decode_message(m.CONFIGURE, _core.encode_message(m.CONFIGURE, fields)) == fields
