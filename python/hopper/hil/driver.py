"""The host driver of a valve controller: handshake, configuration, heartbeats, per-hop commands,
hop and fault reports, reconnects, and a clean stop that leaves the valve exhausted."""

from __future__ import annotations

import errno
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import serial

from .._checks import real
from ..errors import HopperError, ParameterError
from . import messages as m
from .link import Link, LinkStats


class LinkError(HopperError):
    """The device did not answer as the protocol says (no hello, a refused arm, a timeout)."""


class DeviceLost(LinkError):
    """The port went away and no reconnect succeeded within the reconnect time."""


class DeviceFault(LinkError):
    """The device reported a fault (valve exhausted, fault latched until the next arm): `code`
    (1 watchdog, 2 stalled, 3 sensor, 4 overrun; 0 when only telemetry's fault flag arrived, the
    report lost), `detail` and the device time `t_s` (the log's clock). Raised by `wait_hop`, so
    that a loop ends at once instead of waiting out a timeout."""

    def __init__(self, code: int, detail: int, t_s: float) -> None:
        if code == 0:  # telemetry shows the fault flag, the fault report was lost
            text = f"the device latched a fault by t = {t_s:.3f} s (its report was lost); valve exhausted"
        else:
            name = m.FAULT_NAMES.get(code, "unknown")
            what = f"{detail} ms without a valid frame" if code == m.FAULT_WATCHDOG else f"detail {detail}"
            text = f"device fault {code} ({name}) at t = {t_s:.3f} s ({what}); valve exhausted"
        super().__init__(text)
        self.code = code
        self.detail = detail
        self.t_s = t_s


class CommandRefused(LinkError):
    """The device refused a hop's command (ack `status`: 2 not armed or fault latched, 3 bad
    payload). Raised by `wait_hop`."""

    def __init__(self, hop_index: int, status: int) -> None:
        name = m.STATUS_NAMES.get(status, "unknown")
        super().__init__(f"the device refused the command of hop {hop_index}: {name} (status {status})")
        self.hop_index = hop_index
        self.status = status


def _positive_s(name: str, value: float) -> float:
    """A duration in seconds: finite and > 0 (a NaN timeout would wait for ever)."""
    seconds = real(name, value, finite=True)
    if seconds <= 0:
        raise ParameterError(f"{name} must be > 0 s, got {value!r}", name)
    return seconds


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
    """What the driver has seen besides telemetry: faults (`t_s` on the log's clock), clamped
    commands, refused frames as (kind, status), device resets (the device rebooted with the port
    open and was armed again) and hops skipped (hops whose report the loop did not get in time:
    lost on the link, or overtaken by a later hop's)."""

    faults: list[dict[str, float]] = field(default_factory=list)
    clamped_commands: int = 0
    refused: list[tuple[int, int]] = field(default_factory=list)
    device_resets: int = 0
    hops_skipped: int = 0


class DeviceDriver:
    """Talks to one device at `url` (`/dev/ttyUSB0`, `/dev/pts/3`, `socket://host:port`,
    `loop://`...). `connect()` says hello, configures and arms; `poll()` must be called often
    (it reads, and sends a heartbeat every `heartbeat_s`, by default a quarter of the watchdog);
    `command()` sends one hop's control and `wait_hop()` returns its apex report. A lost port is
    reopened for up to `reconnect_timeout_s` (then `DeviceLost`); `stop()` disarms (valve to
    exhaust) and closes, and never raises.

    The heartbeat period follows the watchdog the device applies: the configured one clamped to
    50..2000 ms, as every protocol-v1 device clamps it (the ack does not carry the value). The
    driver also notices a device that rebooted with the port open (telemetry disarmed without a
    fault, or its clock going back): it continues the log's clock, arms it again and re-sends the
    pending command, as after a reconnect (counted in `events.device_resets`). `wait_hop` raises
    `DeviceFault` or `CommandRefused` as soon as the device reports one, and catches up when a hop
    report was lost (see there)."""

    def __init__(
        self,
        url: str,
        config: DeviceConfig | None = None,
        *,
        timeout_s: float = 1.0,
        connect_timeout_s: float = 3.0,
        reconnect_timeout_s: float = 2.0,
        heartbeat_s: float | None = None,
        on_telemetry: Callable[[Telemetry], None] | None = None,
        baudrate: int = 115200,
    ) -> None:
        if config is not None and not isinstance(config, DeviceConfig):
            raise ParameterError(f"config must be a DeviceConfig, got {config!r}", "config")
        self.config = config or DeviceConfig()
        self.config.fields()
        self.link = Link(url, baudrate=baudrate)
        self.timeout_s = _positive_s("timeout_s", timeout_s)
        self.connect_timeout_s = _positive_s("connect_timeout_s", connect_timeout_s)
        self.reconnect_timeout_s = _positive_s("reconnect_timeout_s", reconnect_timeout_s)
        applied_ms = m.applied_watchdog_ms(self.config.watchdog_ms)
        self.heartbeat_s = (
            applied_ms / 4000.0 if heartbeat_s is None else _positive_s("heartbeat_s", heartbeat_s)
        )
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
        self.fault: dict[str, float] | None = None  # the fault the device has latched, as reported
        self._armed = False  # the host armed the device and has not disarmed it
        self._reset_pending = False
        self._device_hop: int | None = None  # telemetry's hop index (u16) since the last (re)arm
        self._device_epoch = 0  # counts the times the device's clock and hop index may have restarted
        self._backlog = False  # connecting: telemetry before the device's hello is stale
        self._command_seq: int | None = None
        self._rx_seq: int | None = None  # the sequence number of the last message dispatched
        self._command_status: int | None = None
        self._rearmed_for_command = False  # the device was armed again for the pending command

    @property
    def stats(self) -> LinkStats:
        return self.link.stats

    # -- connection ---------------------------------------------------------------------------
    def connect(self) -> None:
        """Opens the port, exchanges hellos, configures and arms. Raises LinkError on a port
        that cannot be opened (missing, busy, not a serial port) and on a device that does not
        say hello within `connect_timeout_s` (a board that resets when its port opens, as an
        Arduino Uno does, boots for about a second first) or acknowledge within `timeout_s`."""
        try:
            self.link.open()
            self._handshake(first=True)
        except LinkError:
            self.link.close()
            raise
        except (OSError, serial.SerialException) as err:
            self.link.close()
            errnos = {getattr(e, "errno", None) for e in (err, err.__cause__, err.__context__)}
            not_a_tty = errno.ENOTTY in errnos or "Inappropriate ioctl" in str(err)
            hint = " (not a serial port?)" if not_a_tty else ""
            raise LinkError(f"cannot use {self.link.url or '(empty)'}: {err}{hint}") from err

    def _handshake(self, first: bool = False) -> None:
        self._acks.clear()
        self.device_hello = None
        # On the first connection, what arrives before the device's hello was queued before the
        # port opened (a device streams from boot): the partial frame the port opened in, and
        # the gap between that backlog and what the device sends now, are not losses of the run
        # (after a reconnect they are: the run's log has that gap). Its telemetry is not passed
        # on either: a log would start with a stretch of the past (a robot as the last run left
        # it) and a jump in time.
        self._backlog = first
        stats = self.link.stats
        before = (stats.seq_gaps, stats.frames_lost, stats.rx_rejected)
        # The first connection may meet a board that boots when its port opens; a reconnect
        # waits `timeout_s` (within `reconnect_timeout_s`, which bounds the whole attempt).
        hello_timeout_s = self.connect_timeout_s if first else self.timeout_s
        deadline = time.monotonic() + hello_timeout_s
        next_hello = 0.0
        while self.device_hello is None:
            if time.monotonic() >= next_hello:  # a hello every 50 ms, however fast replies come
                next_hello = time.monotonic() + 0.05
                self.link.send(
                    m.HELLO,
                    protocol_version=1,
                    role=m.ROLE_HOST,
                    software_major=m.SOFTWARE_VERSION[0],
                    software_minor=m.SOFTWARE_VERSION[1],
                    device_id=0,
                )
            self._read(0.01)
            if time.monotonic() > deadline and self.device_hello is None:
                raise LinkError(f"no hello from a device on {self.link.url} within {hello_timeout_s} s")
        if first:
            stats.seq_gaps, stats.frames_lost, stats.rx_rejected = before
        status = self._request(m.CONFIGURE, **self.config.fields())
        if status == m.STATUS_BUSY:
            self._request(m.DISARM)
            status = self._request(m.CONFIGURE, **self.config.fields())
        if status not in (m.STATUS_OK, m.STATUS_CLAMPED):
            raise LinkError(f"the device refused the configuration (status {status})")
        if self._request(m.ARM) != m.STATUS_OK:
            raise LinkError("the device refused to arm")

    def _request(self, kind: int, **fields: int) -> int:
        if kind == m.DISARM:
            self._armed = False  # telemetry may now show the device disarmed: not a reboot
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
                self._rx_seq = None
                # Before the handshake, whose replies come with telemetry: the device may have
                # restarted, and the log's time goes on from its last sample (no false wrap).
                self._new_device_clock()
                self._handshake()
                self.link.stats.reconnects += 1
                self._resend()
                return
            except (OSError, serial.SerialException, LinkError) as err:
                self.link.close()
                if time.monotonic() > deadline:
                    raise DeviceLost(f"lost {self.link.url} ({reason}); no reconnect: {err}") from err
                time.sleep(0.05)

    def _new_device_clock(self) -> None:
        """The device's clock and hop index may have restarted: the next sample continues the log."""
        self._last_t_us = None
        self._armed = False
        self._device_hop = None
        self._device_epoch += 1

    def _resend(self) -> None:
        if self._last_command is not None:
            self.command(*self._last_command)

    def _recover_reset(self) -> None:
        """The device rebooted with the port open: hello, configure and arm it again in place (a
        reopen could reset a USB board once more), then re-send the pending command."""
        self._reset_pending = False
        self.events.device_resets += 1
        try:
            self._handshake()
        except LinkError as err:
            self._reconnect(err)
            return
        self._resend()

    # -- traffic -------------------------------------------------------------------------------
    def poll(self, timeout_s: float = 0.005) -> None:
        """Reads what arrived (dispatching telemetry, hops, faults and acks) and sends a
        heartbeat when one is due; reconnects if the port is gone, and arms a device that
        rebooted again."""
        try:
            self._heartbeat_if_due()
            self._read(timeout_s)
            if self._reset_pending:
                self._recover_reset()
        except (OSError, serial.SerialException) as err:
            self._reconnect(err)

    def _heartbeat_if_due(self) -> None:
        now = time.monotonic()
        if self.heartbeats_enabled and now - self._last_heartbeat >= self.heartbeat_s:
            self._last_heartbeat = now
            self.link.send(m.HEARTBEAT, host_time_ms=int((now - self._t0) * 1000) & 0xFFFFFFFF)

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
            self._time_base_us += m.TIME_WRAP_US  # the device's 32-bit microseconds wrapped
        self._last_t_us = t_us
        return (t_us + self._time_base_us) / 1e6

    def _event_time_s(self, us: int) -> float:
        """A device time of an event (hop, fault) on the log's clock: the unwrapping nearest to the
        latest telemetry sample (the event may lie just before or just after a wrap)."""
        if us == m.MISSING_U32:
            return math.nan
        base = self._time_base_us
        if self._last_t_us is not None:
            if us > self._last_t_us + 2**31:
                base -= m.TIME_WRAP_US  # reported just before a wrap that telemetry already passed
            elif us < self._last_t_us - 2**31:
                base += m.TIME_WRAP_US  # after a wrap that telemetry has not shown yet
        return (us + base) / 1e6

    def _telemetry_restarted(self, t_us: int, flags: int) -> bool:
        """Whether this sample comes from a device that rebooted: armed by the host, it shows
        neither armed nor a fault (a device boots disarmed), or its clock went back by less than
        half the wrap (a wrap goes back by almost 2^32 us)."""
        if self._armed and not flags & (m.FLAG_ARMED | m.FLAG_FAULT):
            return True
        last = self._last_t_us
        return last is not None and 0 < last - t_us < 2**31

    def _rebooted(self, seq: int, prev_seq: int | None, *, rearm: bool) -> None:
        """The frame `seq` is the first of a device that rebooted: its clock, hop index and
        sequence numbers start again (the gap to `seq` is no loss); arm it again if `rearm`."""
        self._reset_pending = rearm
        self._new_device_clock()
        gap = 0 if prev_seq is None else (seq - prev_seq - 1) & 0xFFFF
        if gap:
            stats = self.link.stats
            stats.seq_gaps = max(0, stats.seq_gaps - 1)
            stats.frames_lost = max(0, stats.frames_lost - gap)

    def _dispatch(self, msg: m.Message) -> None:
        f = msg.fields
        prev_seq, self._rx_seq = self._rx_seq, msg.seq
        if self._backlog and msg.kind != m.HELLO:
            # Queued before this connection: an old run's telemetry, hop reports, acks (whose
            # sequence numbers a new link repeats) and the fault of a host that went away.
            return
        if msg.kind == m.TELEMETRY:
            if self._telemetry_restarted(f["t_us"], f["flags"]):
                self._rebooted(msg.seq, prev_seq, rearm=self._armed)
            t_s = self._device_time_s(f["t_us"])
            self._device_hop = f["hop_index"]
            if self._armed and f["flags"] & m.FLAG_FAULT:  # a fault whose report was lost
                self.fault = {"code": 0, "valve": f["valve"], "t_us": f["t_us"], "t_s": t_s, "detail": 0}
                self.events.faults.append(self.fault)
                self._armed = False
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
            fault = {
                "code": f["code"],
                "valve": f["valve"],
                "t_us": f["t_us"],
                "t_s": self._event_time_s(f["t_us"]),
                "detail": f["detail"],
            }
            self.events.faults.append(fault)
            self.fault = fault
            self._armed = False
        elif msg.kind == m.ACK:
            if f["status"] == m.STATUS_CLAMPED and f["acked_kind"] == m.COMMAND:
                self.events.clamped_commands += 1
            elif f["status"] not in (m.STATUS_OK, m.STATUS_CLAMPED):
                self.events.refused.append((f["acked_kind"], f["status"]))
            if f["acked_kind"] == m.ARM and f["status"] == m.STATUS_OK:
                self._armed = True
                self.fault = None  # arming clears the device's latched fault
                self._device_hop = None
                self._device_epoch += 1
            if f["acked_kind"] == m.COMMAND and f["acked_seq"] == self._command_seq:
                self._command_status = f["status"]
                rebooted = f["status"] == m.STATUS_NOT_ARMED and self._armed and self.fault is None
                if rebooted and not self._rearmed_for_command:
                    # Armed, no fault, yet "not armed": the device rebooted before its telemetry
                    # said so. Arm it again and re-send the command, once.
                    self._rearmed_for_command = True
                    self._rebooted(msg.seq, prev_seq, rearm=True)
            self._acks[f["acked_seq"]] = f
        elif msg.kind == m.HELLO and f["role"] == m.ROLE_DEVICE:
            if f["protocol_version"] != 1:
                raise LinkError(
                    f"the device on {self.link.url} speaks protocol version {f['protocol_version']}; "
                    "this host speaks version 1"
                )
            self.device_hello = f
            self._backlog = False

    def _hop_record(self, f: dict[str, int]) -> dict[str, Any]:
        t = self._event_time_s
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
        """Sends the control (m of stroke or duty) of hop `hop_index`. A NaN or infinite control
        raises ParameterError (the wire has no "no control"); a NaN set-point is sent as unknown."""
        if not math.isfinite(control):
            raise ParameterError(f"the control of hop {hop_index} must be finite, got {control}", "control")
        if self._last_command is None or self._last_command[0] != hop_index:
            self._rearmed_for_command = False
        self._last_command = (hop_index, control, setpoint_m)
        self._command_status = None
        try:
            self._command_seq = self.link.send(
                m.COMMAND,
                hop_index=hop_index & 0xFFFF,
                control=m.to_micro(control),
                setpoint_um=m.to_micro(setpoint_m),
            )
        except (OSError, serial.SerialException) as err:
            self._reconnect(err)

    def _raise_for_device(self, hop_index: int) -> None:
        """DeviceFault for a latched fault, CommandRefused for a refused command of this hop."""
        if self.fault is not None:
            fault = self.fault
            raise DeviceFault(int(fault["code"]), int(fault["detail"]), fault["t_s"])
        status = self._command_status
        if self._reset_pending:
            return  # re-armed and re-sent at the next poll
        if status is not None and status not in (m.STATUS_OK, m.STATUS_CLAMPED):
            raise CommandRefused(self._last_command[0] if self._last_command else hop_index, status)

    def _read_through(self, t_s: float, limit_s: float = 0.05) -> None:
        """Reads on (briefly) until telemetry reaches device time `t_s`: the sample of the tick that
        saw an apex follows its report, and belongs to the log before the loop goes on."""
        if not self.config.telemetry_rate_hz or not math.isfinite(t_s):
            return
        deadline = time.monotonic() + limit_s
        try:
            while self._last_t_s < t_s and time.monotonic() < deadline:
                self._heartbeat_if_due()  # a short watchdog must not run out while the host waits
                self._read(0.005)
        except (OSError, serial.SerialException):
            pass  # the next poll reconnects

    def wait_hop(self, hop_index: int, timeout_s: float = 5.0) -> dict[str, Any]:
        """Polls until the apex report of `hop_index` arrives and returns it; LinkError after
        `timeout_s`, DeviceFault or CommandRefused as soon as the device reports one.

        A lost report does not stall the loop: the device goes on hopping (it repeats the last
        control when no command comes), so when a later hop's report arrives, or telemetry shows
        the device past `hop_index` (in a later hop after it was seen in this one), the wait moves
        on to the newest hop and returns its report; its `index` says which hop it is, and the
        hops passed over are counted in `events.hops_skipped`."""
        target = hop_index  # the hop whose report is awaited (unwrapped)
        began = False  # telemetry showed the device in the target hop (since `epoch`)
        epoch = self._device_epoch
        deadline = time.monotonic() + timeout_s
        while True:
            newest: dict[str, Any] | None = None
            while self._hops:
                hop = self._hops.popleft()
                ahead = (hop["index"] - target) & 0xFFFF
                if ahead < 0x8000:  # the awaited hop, or a later one (the awaited report was lost)
                    target += ahead
                    hop["index"] = target
                    newest = hop
                # else: an earlier hop's report (a stale one, or repeated after a reconnect)
            if newest is not None:
                self.events.hops_skipped += newest["index"] - hop_index
                self._read_through(newest["apex_time_s"])
                return newest
            self._raise_for_device(target)
            if self._device_epoch != epoch:  # a reconnect or a reboot: telemetry's hop index restarts
                began, epoch = False, self._device_epoch
            if self._device_hop is not None:
                ahead = (self._device_hop - target) & 0xFFFF
                if ahead == 0:
                    began = True
                elif began and ahead < 0x8000:
                    # The device is in a later hop: the awaited report was lost on the link. Its
                    # reports come before the next hop's telemetry, so this one is gone for good.
                    target += ahead
                    deadline = time.monotonic() + timeout_s
            if time.monotonic() > deadline:
                raise LinkError(f"no apex report of hop {target} within {timeout_s} s")
            self.poll()

    def stop(self) -> None:
        """Disarms (the device exhausts the valve), waits briefly for the ack, closes the port.
        Never raises: use it in `finally`."""
        self._armed = False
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
