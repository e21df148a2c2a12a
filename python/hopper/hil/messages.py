"""Protocol v1 message kinds, codes and unit conversions (the layouts live in the Rust codec)."""

from __future__ import annotations

import math
from typing import NamedTuple

from .. import _core

HELLO, CONFIGURE, ARM, DISARM, HEARTBEAT, COMMAND, TELEMETRY, HOP, FAULT, ACK = range(1, 11)
KIND_NAMES = {
    HELLO: "hello",
    CONFIGURE: "configure",
    ARM: "arm",
    DISARM: "disarm",
    HEARTBEAT: "heartbeat",
    COMMAND: "command",
    TELEMETRY: "telemetry",
    HOP: "hop",
    FAULT: "fault",
    ACK: "ack",
}
ROLE_HOST, ROLE_DEVICE = 0, 1
FLAG_ARMED, FLAG_FAULT, FLAG_GROUND, FLAG_IN_HOP = 0x01, 0x02, 0x04, 0x08
FAULT_WATCHDOG, FAULT_STALLED, FAULT_SENSOR, FAULT_OVERRUN = 1, 2, 3, 4
STATUS_OK, STATUS_CLAMPED, STATUS_NOT_ARMED, STATUS_BAD_PAYLOAD, STATUS_BUSY, STATUS_UNKNOWN_KIND = range(6)
VALVE_CLOSED, VALVE_SUPPLY, VALVE_EXHAUST = 0, 1, 2
MISSING_I32 = -(2**31)
MISSING_U32 = 2**32 - 1
TIME_WRAP_US = 2**32
WATCHDOG_MIN_MS, WATCHDOG_MAX_MS = 50, 2000
#: The telemetry rates a device applies (a configured rate is clamped into them; 0 is off), Hz.
MIN_TELEMETRY_HZ, MAX_TELEMETRY_HZ = 10, 1000
FAULT_NAMES = {
    FAULT_WATCHDOG: "watchdog",
    FAULT_STALLED: "stalled",
    FAULT_SENSOR: "sensor",
    FAULT_OVERRUN: "overrun",
}
STATUS_NAMES = {
    STATUS_OK: "ok",
    STATUS_CLAMPED: "clamped",
    STATUS_NOT_ARMED: "not armed or fault latched",
    STATUS_BAD_PAYLOAD: "bad payload",
    STATUS_BUSY: "busy",
    STATUS_UNKNOWN_KIND: "unknown kind",
}
CONTROL_VARIABLES = ("stroke", "duty")
SOFTWARE_VERSION = (0, 1)


class Message(NamedTuple):
    """A received message: kind, sequence number and its fields (integers, as on the wire)."""

    kind: int
    seq: int
    fields: dict[str, int]


def frame(kind: int, seq: int, **fields: int) -> bytes:
    """The frame on the wire for message `kind` with `fields` (checked by the Rust codec)."""
    return _core.encode_frame(kind, seq, _core.encode_message(kind, fields))


def to_micro(value: float) -> int:
    """A length (m), duty or control as micro-units on the wire; NaN becomes MISSING."""
    if not math.isfinite(value):
        return MISSING_I32
    return max(MISSING_I32 + 1, min(2**31 - 1, round(value * 1e6)))


def from_micro(value: int) -> float:
    """Micro-units from the wire as SI; MISSING becomes NaN."""
    # A division, not a product with 1e-6: 200000 reads as 0.2, not 0.19999999999999998.
    return math.nan if value == MISSING_I32 else value / 1e6


def time_us(t_s: float) -> int:
    """A device time (s) as microseconds wrapping at 2^32; NaN becomes MISSING. A time that lands
    exactly on MISSING (0xFFFFFFFF) is sent 1 us earlier, so that MISSING stays unambiguous."""
    if not math.isfinite(t_s):
        return MISSING_U32
    us = round(t_s * 1e6) % TIME_WRAP_US
    return MISSING_U32 - 1 if us == MISSING_U32 else us


def applied_watchdog_ms(requested_ms: int) -> int:
    """The watchdog (ms) a device applies for a configured `requested_ms` (clamped to 50..2000)."""
    return min(WATCHDOG_MAX_MS, max(WATCHDOG_MIN_MS, requested_ms))
