"""The virtual device: the simulated robot behind the serial protocol on a pseudo-terminal, with the
device's semantics (boot to exhaust, arm/disarm, watchdog, clamps) and telemetry in real time."""

from __future__ import annotations

import errno
import os
import select
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .. import _core
from .._checks import integer, real
from ..control import Sensors
from ..errors import ParameterError
from . import messages as m
from .log import RunLog
from .robot import SimulatedRobot

OUT_BUFFER_BYTES = 8192


@dataclass
class DeviceStats:
    """What the virtual device counted: frames in (good, rejected, refused), frames out, the
    telemetry frames it dropped because nobody read them, faults."""

    rx_frames: int = 0
    rx_rejected: int = 0
    rx_refused: int = 0
    tx_frames: int = 0
    tx_dropped: int = 0
    telemetry: int = 0
    hops: int = 0
    faults: list[int] = field(default_factory=list)


class VirtualDevice:
    """The device side of the protocol on file descriptor `fd` (a pty master, or any byte
    stream), running `robot` on a clock `speed` times faster than the wall clock (`speed` lies in
    [MIN_SPEED, MAX_SPEED] = [1e-3, 1e3]). The watchdog counts wall-clock milliseconds (the link's
    time). `rate_hz` and `watchdog_ms` are integers (clamped to the protocol's ranges), `hold_ms`
    a finite number >= 0: the longest wall-clock wait after an apex report for the next hop's
    command, the device clock paused (the robot flies on in any case and takes a later command
    during the descent, as a physical device does; 0 never waits). `device_id` is an integer in
    [0, 2^32) (the HELLO field). `run()` loops until `stop()` or `duration_s` of device time."""

    MIN_SPEED: float = 1e-3
    MAX_SPEED: float = 1e3

    def __init__(
        self,
        fd: int,
        robot: SimulatedRobot,
        *,
        rate_hz: int = 500,
        watchdog_ms: int = 200,
        speed: float = 1.0,
        hold_ms: float = 50.0,
        device_id: int = 0x0D0E,
        log: RunLog | None = None,
    ) -> None:
        fd = integer("fd", fd, minimum=0, maximum=2**31 - 1)  # an open file descriptor
        if not isinstance(robot, SimulatedRobot):
            raise ParameterError(f"robot must be a hopper.hil.robot.SimulatedRobot, got {robot!r}", "robot")
        if log is not None and not isinstance(log, RunLog):
            raise ParameterError(f"log must be a hopper.hil.log.RunLog or None, got {log!r}", "log")
        rate_hz = integer("rate_hz", rate_hz)
        watchdog_ms = integer("watchdog_ms", watchdog_ms)
        speed = real("speed", speed, finite=True)
        if not self.MIN_SPEED <= speed <= self.MAX_SPEED:
            message = f"speed must lie in [{self.MIN_SPEED:g}, {self.MAX_SPEED:g}], got {speed:g}"
            raise ParameterError(message, "speed")
        hold_ms = real("hold_ms", hold_ms, finite=True)
        if hold_ms < 0:
            raise ParameterError(f"hold_ms must be >= 0, got {hold_ms}", "hold_ms")
        device_id = integer("device_id", device_id, minimum=0, maximum=2**32 - 1)
        self.fd = fd
        self.robot = robot
        lo, hi = robot.limits
        self.hard_limits = {"stroke": (m.to_micro(lo), m.to_micro(hi)), "duty": (0, 1_000_000)}
        dlo, dhi = (m.to_micro(robot.params.duty_cycle_min), m.to_micro(robot.params.duty_cycle_max))
        self.hard_limits["duty"] = (max(0, dlo), min(1_000_000, dhi))
        self.config = self._clamp_config(
            {
                "telemetry_rate_hz": rate_hz,
                "watchdog_ms": watchdog_ms,
                "control_variable": m.CONTROL_VARIABLES.index(robot.control_variable),
                "control_min": self.hard_limits[robot.control_variable][0],
                "control_max": self.hard_limits[robot.control_variable][1],
            }
        )[0]
        self.speed = speed
        self.hold_s = hold_ms * 1e-3
        self.device_id = device_id
        self.log = log
        self.stats = DeviceStats()
        self.armed = False
        self.fault: int | None = None
        self.hop_index = 0
        self._pending: dict[str, int] | None = None
        self._current: dict[str, int] | None = None
        self._paused_s = 0.0  # wall-clock time the device clock was paused (hold_ms)
        self._last_sample_us: int | None = None  # device time (us, unwrapped) of the last sample
        self._decoder = _core.FrameDecoder()
        self._out = bytearray()
        self._seq = 0
        self._stop = threading.Event()
        self._last_frame_wall = time.monotonic()
        os.set_blocking(fd, False)

    # -- configuration and clamps ---------------------------------------------------------------
    def _clamp_config(self, c: dict[str, int]) -> tuple[dict[str, int], bool]:
        out = dict(c)
        rate = c["telemetry_rate_hz"]
        out["telemetry_rate_hz"] = 0 if rate == 0 else min(m.MAX_TELEMETRY_HZ, max(m.MIN_TELEMETRY_HZ, rate))
        out["watchdog_ms"] = m.applied_watchdog_ms(c["watchdog_ms"])
        lo, hi = self.hard_limits[m.CONTROL_VARIABLES[c["control_variable"]]]
        a, b = (min(hi, max(lo, c["control_min"])), min(hi, max(lo, c["control_max"])))
        out["control_min"], out["control_max"] = min(a, b), max(a, b)
        return out, out != c

    @property
    def period_s(self) -> float:
        """The device's tick (the telemetry period, 2 ms when telemetry is off)."""
        rate = self.config["telemetry_rate_hz"]
        return 1.0 / rate if rate else 0.002

    # -- output ---------------------------------------------------------------------------------
    def send(self, kind: int, *, droppable: bool = False, **fields: int) -> None:
        """Queues one frame; a droppable one (telemetry) is dropped while the output is backed up."""
        seq = self._seq
        self._seq = (seq + 1) & 0xFFFF
        if droppable and len(self._out) > OUT_BUFFER_BYTES:
            self.stats.tx_dropped += 1
            return
        self._out += m.frame(kind, seq, **fields)
        self.stats.tx_frames += 1
        self._flush()

    def _flush(self) -> None:
        while self._out:
            try:
                n = os.write(self.fd, self._out)
            except BlockingIOError:
                return
            except OSError as err:
                if err.errno in (errno.EIO, errno.EAGAIN):
                    return
                raise
            del self._out[:n]

    # -- input ----------------------------------------------------------------------------------
    def _ack(self, kind: int, seq: int, status: int) -> None:
        if status not in (m.STATUS_OK, m.STATUS_CLAMPED):
            self.stats.rx_refused += 1
        self.send(m.ACK, acked_kind=kind, status=status, acked_seq=seq)

    def handle(self, kind: int, seq: int, payload: bytes) -> None:
        """One valid frame from the host (the watchdog was fed by it)."""
        try:
            f = _core.decode_message(kind, payload)
        except ValueError:
            unknown = kind not in m.KIND_NAMES
            self._ack(kind, seq, m.STATUS_UNKNOWN_KIND if unknown else m.STATUS_BAD_PAYLOAD)
            return
        if kind == m.HELLO:
            self.send(
                m.HELLO,
                protocol_version=1,
                role=m.ROLE_DEVICE,
                software_major=m.SOFTWARE_VERSION[0],
                software_minor=m.SOFTWARE_VERSION[1],
                device_id=self.device_id,
            )
        elif kind == m.CONFIGURE:
            if self.armed:
                self._ack(kind, seq, m.STATUS_BUSY)
                return
            config, clamped = self._clamp_config(f)
            if config["control_variable"] != self.config["control_variable"]:
                self.robot.set_control_variable(m.CONTROL_VARIABLES[config["control_variable"]])
            self.config = config
            self._ack(kind, seq, m.STATUS_CLAMPED if clamped else m.STATUS_OK)
        elif kind == m.ARM:
            if self.fault is not None or self.robot.vented:
                self.robot.reset()  # a fresh robot standing at rest
            self.fault = None
            self.armed = True
            self._ack(kind, seq, m.STATUS_OK)
        elif kind == m.DISARM:
            self._safe()
            self._ack(kind, seq, m.STATUS_OK)
        elif kind == m.HEARTBEAT:
            pass
        elif kind == m.COMMAND:
            if not self.armed or self.fault is not None:
                self._ack(kind, seq, m.STATUS_NOT_ARMED)
                return
            lo, hi = self.config["control_min"], self.config["control_max"]
            control = min(hi, max(lo, f["control"]))
            self._pending = dict(f, control=control)
            self._ack(kind, seq, m.STATUS_CLAMPED if control != f["control"] else m.STATUS_OK)
        else:  # a device message sent to the device
            self._ack(kind, seq, m.STATUS_UNKNOWN_KIND)

    def _read(self) -> None:
        try:
            data = os.read(self.fd, 4096)
        except BlockingIOError:
            return
        except OSError as err:
            if err.errno == errno.EIO:  # no host has the port open
                return
            raise
        before_bad = self._decoder.bad
        frames = self._decoder.feed(data)
        self.stats.rx_rejected += self._decoder.bad - before_bad
        for kind, seq, payload in frames:
            self.stats.rx_frames += 1
            self._last_frame_wall = time.monotonic()
            self.handle(kind, seq, payload)

    # -- the device loop ------------------------------------------------------------------------
    def _safe(self) -> None:
        """Valve to exhaust, disarmed."""
        self.armed = False
        self._pending = None
        self.robot.vent()

    def _raise_fault(self, code: int, detail: int = 0) -> None:
        self._safe()
        self.fault = code
        self.stats.faults.append(code)
        self.send(m.FAULT, code=code, valve=m.VALVE_EXHAUST, t_us=m.time_us(self.robot.time_s), detail=detail)

    def _flags(self) -> int:
        flags = m.FLAG_ARMED if self.armed else 0
        if self.fault is not None:
            flags |= m.FLAG_FAULT
        if self.robot.ground_contact:
            flags |= m.FLAG_GROUND
        if self.robot.hopping:
            flags |= m.FLAG_IN_HOP
        return flags

    def _take(self, command: dict[str, int]) -> None:
        self._pending = None
        self._current = command
        self.hop_index = command["hop_index"]

    def _apply(self, command: dict[str, int]) -> bool:
        """Makes `command` the hop in progress's if the robot has not touched down yet."""
        if self.robot.set_control(m.from_micro(command["control"])) is None:
            return False
        self._take(command)
        return True

    def _next_hop(self) -> None:
        """At an apex, as the reference firmware begins a hop: the robot, stopped there, has
        begun the next hop with the last control, which the pending command (if any) replaces;
        a command for the hop just flown, or an earlier one, came too late for it and is the
        next one's, with the next index (indices never repeat or go back). Without one the hop
        index advances, and the device waits for the command (`hold_ms`)."""
        pending = self._pending
        if pending is not None:
            ahead = (pending["hop_index"] - self.hop_index) & 0xFFFF  # wrap-safe, as the firmware
            if not 0 < ahead < 0x8000:
                pending = dict(pending, hop_index=(self.hop_index + 1) & 0xFFFF)
            self._pending = pending
            if self._apply(pending):  # the descent has not begun: always
                return
        assert self._current is not None
        self._current = dict(self._current, hop_index=(self.hop_index + 1) & 0xFFFF)
        self.hop_index = self._current["hop_index"]
        if self.hold_s > 0:
            self._hold_for_command()

    def _hold_for_command(self) -> None:
        """After an apex report, with the robot stopped at the apex: waits up to `hold_ms` of
        wall clock for the next hop's command, the device clock paused (run() shifts it by the
        wait), so that a host's answering time does not change the motion. A silent host ends
        the wait when the watchdog runs out (the loop then trips it), a disarm or a fault at
        once; a command for another hop does not end it."""
        start = time.monotonic()
        deadline = start + self.hold_s
        while self.armed and self.fault is None and not self._stop.is_set():
            pending = self._pending
            if pending is not None and pending["hop_index"] == self.hop_index and self._apply(pending):
                break
            watchdog_end = self._last_frame_wall + self.config["watchdog_ms"] * 1e-3
            wait = min(deadline, watchdog_end) - time.monotonic()
            if wait <= 0:
                break
            readable, writable, _ = select.select([self.fd], [self.fd] if self._out else [], [], wait)
            if readable:
                self._read()
            if writable:
                self._flush()
        self._paused_s += time.monotonic() - start

    def tick(self, t_s: float) -> None:
        """One device tick at device time `t_s`: the hop cycle, then a telemetry sample (and one
        at each change of the commanded valve since the last tick, a command or a PWM edge, at
        its own time, as the reference firmware sends one)."""
        while (record := self.robot.advance(t_s)) is not None:  # again after an apex: fly on
            if "command" in record:
                self._telemetry(record["time_s"], before_us=round(t_s * 1e6))
                continue
            if record.get("stalled"):
                self._raise_fault(m.FAULT_STALLED)
                break
            self._report_hop(record)
            if self.hold_s > 0:
                # The host reads the log through the apex before it answers: the sample of the
                # robot stopped there goes out before the device waits for that answer.
                self._telemetry(record["apex_time_s"], before_us=round(t_s * 1e6))
            self._next_hop()
        if self.armed and self._pending is not None:
            command = self._pending
            if not self.robot.hopping:  # standing: the first command starts a hop from the ground
                self._take(command)
                self.robot.begin(m.from_micro(command["control"]))
            elif command["hop_index"] == self.hop_index:
                # The answer to an apex report, for the hop in progress: it applies if it comes
                # before the touchdown (later, it waits for the next apex).
                self._apply(command)
        self._telemetry(t_s)

    def _telemetry(self, t_s: float, before_us: int | None = None) -> None:
        """A telemetry sample at device time `t_s`, if telemetry is on. One between two ticks
        (`before_us`: the next tick's time) goes at least 1 us after the last sample; in the
        tick's own microsecond it is left to the tick's sample, which shows it."""
        if not self.config["telemetry_rate_hz"]:
            return
        t_us = round(t_s * 1e6)  # unwrapped; the message wraps it
        last = self._last_sample_us
        if before_us is not None:
            if last is not None:
                t_us = max(t_us, last + 1)
            if t_us % m.TIME_WRAP_US == m.MISSING_U32:
                t_us += 1  # sent as MISSING - 1, it would repeat the sample before
            if t_us >= before_us:
                return
            t_s = t_us * 1e-6
        dt_s = self.period_s if last is None else max(1e-6, (t_us - last) * 1e-6)
        self._last_sample_us = t_us
        stroke, body = self.robot.measure(dt_s)
        valve = self.robot.valve
        self.send(
            m.TELEMETRY,
            droppable=True,
            t_us=m.time_us(t_s),
            stroke_um=m.to_micro(stroke),
            body_height_um=m.to_micro(body),
            valve=valve,
            flags=self._flags(),
            hop_index=self.hop_index,
        )
        self.stats.telemetry += 1
        if self.log is not None:
            self.log.sample(t_s, stroke, body, valve, self.hop_index, (self._seq - 1) & 0xFFFF)

    def _report_hop(self, record: dict[str, Any]) -> None:
        command = self._current or {"hop_index": self.hop_index, "setpoint_um": m.MISSING_I32}
        self.stats.hops += 1
        self.send(
            m.HOP,
            hop_index=command["hop_index"],
            control=m.to_micro(record["control"]),
            setpoint_um=command["setpoint_um"],
            measured_apex_um=m.to_micro(record["measured_apex_m"]),
            apex_t_us=m.time_us(record["apex_time_s"]),
            touchdown_t_us=m.time_us(record["touchdown_time_s"]),
            liftoff_t_us=m.time_us(record["liftoff_time_s"]),
        )
        if self.log is not None:
            self.log.hop(
                {
                    "index": command["hop_index"],
                    "control": record["control"],
                    "setpoint_m": m.from_micro(command["setpoint_um"]),
                    "measured_apex_m": record["measured_apex_m"],
                    "apex_time_s": record["apex_time_s"],
                    "touchdown_time_s": record["touchdown_time_s"],
                    "liftoff_time_s": record["liftoff_time_s"],
                }
            )

    def stop(self) -> None:
        """Ends `run()` (from another thread or a signal handler)."""
        self._stop.set()

    def run(self, duration_s: float | None = None) -> DeviceStats:
        """The device loop: boots disarmed with the valve exhausted, then ticks in real time
        (times `speed`), answering frames between ticks, until `stop()` or `duration_s` (None:
        no end; otherwise a finite number of seconds >= 0)."""
        if duration_s is not None:
            duration_s = real("duration_s", duration_s, finite=True)
            if duration_s < 0:
                raise ParameterError(f"duration_s must be >= 0 or None, got {duration_s}", "duration_s")
        self.robot.vent()
        wall0 = time.monotonic()
        self._last_frame_wall = wall0
        t_anchor, k, period = 0.0, 0, self.period_s
        while not self._stop.is_set():
            if self.period_s != period:  # reconfigured: the clock goes on, ticking at the new rate
                t_anchor, k, period = t_anchor + k * period, 0, self.period_s
            t_dev = t_anchor + k * period
            if duration_s is not None and t_dev > duration_s:
                break
            wait = wall0 + t_dev / self.speed - time.monotonic()
            while wait > 0:
                readable, writable, _ = select.select([self.fd], [self.fd] if self._out else [], [], wait)
                if readable:
                    self._read()
                if writable:
                    self._flush()
                wait = wall0 + t_dev / self.speed - time.monotonic()
            self._read()
            silent_ms = (time.monotonic() - self._last_frame_wall) * 1e3
            if self.armed and silent_ms > self.config["watchdog_ms"]:
                self._raise_fault(m.FAULT_WATCHDOG, min(65535, int(silent_ms)))
            self.tick(t_dev)
            wall0, self._paused_s = wall0 + self._paused_s, 0.0
            k += 1
        return self.stats


def open_pty(link: str | None = None) -> tuple[int, int, str]:
    """A raw pseudo-terminal: (master fd, slave fd, slave path); `link` makes a symlink to the
    slave path (a stable name across restarts). POSIX only."""
    import tty

    if link is not None and not isinstance(link, (str, os.PathLike)):
        raise ParameterError(f"link must be a path (str or os.PathLike) or None, got {link!r}", "link")
    if isinstance(link, os.PathLike) and not isinstance(os.fspath(link), str):
        raise ParameterError(f"link must be a text path, got {link!r}", "link")

    master, slave = os.openpty()
    tty.setraw(slave)
    path = os.ttyname(slave)
    if link is not None:
        target = Path(link)
        if target.exists() and not target.is_symlink():
            os.close(master)
            os.close(slave)
            message = f"--pty-link {link} exists and is not a symbolic link: not replaced"
            raise ParameterError(message, "pty_link")
        if target.is_symlink():
            target.unlink()  # a link left by an earlier device
        target.symlink_to(path)
    return master, slave, path


def make_robot(
    params: _core.Params, control_variable: str, seed: int, sensors: Sensors | None = None
) -> SimulatedRobot:
    """The robot a virtual device simulates (the same one as the `sim` plant's). `seed` is an
    integer in [-2^63, 2^64), taken mod 2^64 (as `hopper.simulate` does)."""
    return SimulatedRobot(params, control_variable=control_variable, sensors=sensors, seed=seed)
