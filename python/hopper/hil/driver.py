"""The host driver of a valve controller: handshake, configuration, heartbeats, per-hop commands,
hop and fault reports, reconnects, and a clean stop that leaves the valve exhausted."""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import serial

from ..errors import HopperError, ParameterError
from . import messages as m
from .link import Link, LinkStats


class LinkError(HopperError):
    """The device did not answer as the protocol says (no hello, a refused arm, a timeout)."""


class DeviceLost(LinkError):
    """The port went away and no reconnect succeeded within the reconnect time."""


@dataclass(frozen=True)
class DeviceConfig:
    """What the host configures: telemetry rate (Hz), watchdog (ms), the control variable
    ("stroke" or "duty") and the command limits in its unit (m or duty), None: the device's own."""

    telemetry_rate_hz: int = 500
    watchdog_ms: int = 200
    control_variable: str = "stroke"
    limits: tuple[float, float] | None = None

    def fields(self) -> dict[str, int]:
        if self.control_variable not in m.CONTROL_VARIABLES:
            raise ParameterError(
                f"control_variable must be one of {m.CONTROL_VARIABLES}, got {self.control_variable!r}",
                "control_variable",
            )
        lo, hi = self.limits if self.limits is not None else (-2000.0, 2000.0)  # clamped on the device
        return {
            "telemetry_rate_hz": self.telemetry_rate_hz,
            "watchdog_ms": self.watchdog_ms,
            "control_variable": m.CONTROL_VARIABLES.index(self.control_variable),
            "control_min": m.to_micro(lo),
            "control_max": m.to_micro(hi),
        }


@dataclass
class Telemetry:
    """One telemetry sample in SI units (device time in s, unwrapped)."""

    t_s: float
    stroke_m: float
    body_height_m: float
    valve: int
    flags: int
    hop_index: int
    seq: int


@dataclass
class DriverEvents:
    """What the driver has seen besides telemetry: faults, clamped commands, refused frames."""

    faults: list[dict[str, float]] = field(default_factory=list)
    clamped_commands: int = 0
    refused: list[tuple[int, int]] = field(default_factory=list)


class DeviceDriver:
    """Talks to one device at `url` (`/dev/ttyUSB0`, `/dev/pts/3`, `socket://host:port`,
    `loop://`...). `connect()` says hello, configures and arms; `poll()` must be called often
    (it reads, and sends a heartbeat every `heartbeat_s`, by default a quarter of the watchdog);
    `command()` sends one hop's control and `wait_hop()` returns its apex report. A lost port is
    reopened for up to `reconnect_timeout_s` (then `DeviceLost`); `stop()` disarms (valve to
    exhaust) and closes, and never raises."""

    def __init__(
        self,
        url: str,
        config: DeviceConfig | None = None,
        *,
        timeout_s: float = 1.0,
        reconnect_timeout_s: float = 2.0,
        heartbeat_s: float | None = None,
        on_telemetry: Callable[[Telemetry], None] | None = None,
        baudrate: int = 115200,
    ) -> None:
        self.config = config or DeviceConfig()
        self.config.fields()
        self.link = Link(url, baudrate=baudrate)
        self.timeout_s = timeout_s
        self.reconnect_timeout_s = reconnect_timeout_s
        self.heartbeat_s = self.config.watchdog_ms / 4000.0 if heartbeat_s is None else heartbeat_s
        self.on_telemetry = on_telemetry
        self.heartbeats_enabled = True
        self.device_hello: dict[str, int] | None = None
        self.events = DriverEvents()
        self._hops: deque[dict[str, Any]] = deque()
        self._acks: dict[int, dict[str, int]] = {}
        self._last_heartbeat = 0.0
        self._last_command: tuple[int, float, float] | None = None
        self._t0 = time.monotonic()
        self._time_base_us = 0
        self._last_t_us: int | None = None
        self._last_t_s = -math.inf
        self.telemetry_count = 0

    @property
    def stats(self) -> LinkStats:
        return self.link.stats

    # -- connection ---------------------------------------------------------------------------
    def connect(self) -> None:
        """Opens the port, exchanges hellos, configures and arms. Raises LinkError on a device
        that does not answer within `timeout_s`."""
        self.link.open()
        self._handshake()

    def _handshake(self) -> None:
        self._acks.clear()
        self.device_hello = None
        deadline = time.monotonic() + self.timeout_s
        while self.device_hello is None:
            self.link.send(
                m.HELLO,
                protocol_version=1,
                role=m.ROLE_HOST,
                software_major=m.SOFTWARE_VERSION[0],
                software_minor=m.SOFTWARE_VERSION[1],
                device_id=0,
            )
            self._read(0.05)
            if time.monotonic() > deadline and self.device_hello is None:
                raise LinkError(f"no hello from a device on {self.link.url} within {self.timeout_s} s")
        status = self._request(m.CONFIGURE, **self.config.fields())
        if status == m.STATUS_BUSY:
            self._request(m.DISARM)
            status = self._request(m.CONFIGURE, **self.config.fields())
        if status not in (m.STATUS_OK, m.STATUS_CLAMPED):
            raise LinkError(f"the device refused the configuration (status {status})")
        if self._request(m.ARM) != m.STATUS_OK:
            raise LinkError("the device refused to arm")

    def _request(self, kind: int, **fields: int) -> int:
        seq = self.link.send(kind, **fields)
        deadline = time.monotonic() + self.timeout_s
        while seq not in self._acks:
            if time.monotonic() > deadline:
                raise LinkError(f"no ack of {m.KIND_NAMES[kind]} within {self.timeout_s} s")
            self._read(0.01)
        return self._acks.pop(seq)["status"]

    def _reconnect(self, reason: Exception) -> None:
        self.link.close()
        deadline = time.monotonic() + self.reconnect_timeout_s
        while True:
            try:
                self.link.open()
                self._handshake()
                self.link.stats.reconnects += 1
                self._last_t_us = None  # the device may have restarted: keep the log's time going
                if self._last_command is not None:
                    self.command(*self._last_command)
                return
            except (OSError, serial.SerialException, LinkError) as err:
                self.link.close()
                if time.monotonic() > deadline:
                    raise DeviceLost(f"lost {self.link.url} ({reason}); no reconnect: {err}") from err
                time.sleep(0.05)

    # -- traffic -------------------------------------------------------------------------------
    def poll(self, timeout_s: float = 0.005) -> None:
        """Reads what arrived (dispatching telemetry, hops, faults and acks) and sends a
        heartbeat when one is due; reconnects if the port is gone."""
        try:
            now = time.monotonic()
            if self.heartbeats_enabled and now - self._last_heartbeat >= self.heartbeat_s:
                self._last_heartbeat = now
                self.link.send(m.HEARTBEAT, host_time_ms=int((now - self._t0) * 1000) & 0xFFFFFFFF)
            self._read(timeout_s)
        except (OSError, serial.SerialException) as err:
            self._reconnect(err)

    def _read(self, timeout_s: float) -> None:
        for msg in self.link.receive(timeout_s):
            self._dispatch(msg)

    def _device_time_s(self, t_us: int) -> float:
        if self._last_t_us is None:
            # First sample, or a new connection: continue the log's clock after the last sample.
            self._time_base_us = (
                0 if not math.isfinite(self._last_t_s) else round(self._last_t_s * 1e6) - t_us
            )
        elif t_us < self._last_t_us:
            self._time_base_us += 2**32  # the device's 32-bit microseconds wrapped
        self._last_t_us = t_us
        return (t_us + self._time_base_us) * 1e-6

    def _dispatch(self, msg: m.Message) -> None:
        f = msg.fields
        if msg.kind == m.TELEMETRY:
            t_s = self._device_time_s(f["t_us"])
            if t_s <= self._last_t_s:
                return
            self._last_t_s = t_s
            self.telemetry_count += 1
            if self.on_telemetry is not None:
                self.on_telemetry(
                    Telemetry(
                        t_s,
                        m.from_micro(f["stroke_um"]),
                        m.from_micro(f["body_height_um"]),
                        f["valve"],
                        f["flags"],
                        f["hop_index"],
                        msg.seq,
                    )
                )
        elif msg.kind == m.HOP:
            self._hops.append(self._hop_record(f))
        elif msg.kind == m.FAULT:
            self.events.faults.append(
                {"code": f["code"], "valve": f["valve"], "t_us": f["t_us"], "detail": f["detail"]}
            )
        elif msg.kind == m.ACK:
            if f["status"] == m.STATUS_CLAMPED and f["acked_kind"] == m.COMMAND:
                self.events.clamped_commands += 1
            elif f["status"] not in (m.STATUS_OK, m.STATUS_CLAMPED):
                self.events.refused.append((f["acked_kind"], f["status"]))
            self._acks[f["acked_seq"]] = f
        elif msg.kind == m.HELLO and f["role"] == m.ROLE_DEVICE:
            self.device_hello = f

    def _hop_record(self, f: dict[str, int]) -> dict[str, Any]:
        def t(us: int) -> float:
            if us == m.MISSING_U32:
                return math.nan
            base = self._time_base_us
            if self._last_t_us is not None and us > self._last_t_us + 2**31:
                base -= 2**32  # reported just before a wrap that telemetry already passed
            return (us + base) * 1e-6

        return {
            "index": f["hop_index"],
            "control": m.from_micro(f["control"]),
            "setpoint_m": m.from_micro(f["setpoint_um"]),
            "measured_apex_m": m.from_micro(f["measured_apex_um"]),
            "apex_time_s": t(f["apex_t_us"]),
            "touchdown_time_s": t(f["touchdown_t_us"]),
            "liftoff_time_s": t(f["liftoff_t_us"]),
        }

    def command(self, hop_index: int, control: float, setpoint_m: float = math.nan) -> None:
        """Sends the control (m of stroke or duty) of hop `hop_index`."""
        self._last_command = (hop_index, control, setpoint_m)
        try:
            self.link.send(
                m.COMMAND,
                hop_index=hop_index & 0xFFFF,
                control=m.to_micro(control),
                setpoint_um=m.to_micro(setpoint_m),
            )
        except (OSError, serial.SerialException) as err:
            self._reconnect(err)

    def wait_hop(self, hop_index: int, timeout_s: float = 5.0) -> dict[str, Any]:
        """Polls until the apex report of `hop_index` arrives; LinkError after `timeout_s`."""
        deadline = time.monotonic() + timeout_s
        while True:
            while self._hops:
                hop = self._hops.popleft()
                if hop["index"] == hop_index & 0xFFFF:
                    hop["index"] = hop_index
                    return hop
            if time.monotonic() > deadline:
                raise LinkError(f"no apex report of hop {hop_index} within {timeout_s} s")
            self.poll()

    def stop(self) -> None:
        """Disarms (the device exhausts the valve), waits briefly for the ack, closes the port.
        Never raises: use it in `finally`."""
        try:
            if self.link.is_open:
                seq = self.link.send(m.DISARM)
                deadline = time.monotonic() + min(self.timeout_s, 0.5)
                while seq not in self._acks and time.monotonic() < deadline:
                    self._read(0.01)
        except (OSError, serial.SerialException, LinkError):
            pass
        finally:
            self.link.close()
