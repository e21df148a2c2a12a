"""One control loop for the simulator and a serial device: the same controller, one command per
hop, every telemetry sample and hop logged."""

from __future__ import annotations

import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any, Protocol, TypeVar

import numpy as np

from .. import _core
from .._checks import integer, real
from ..control import Sensors
from ..errors import HopperError, InterruptedRun, ParameterError, UsageError
from . import messages as m
from .controllers import setpoint_of
from .driver import CommandRefused, DeviceConfig, DeviceDriver, DeviceFault, LinkError, Telemetry
from .log import HOP_COLUMNS, RunLog
from .robot import TICK_LOOKAHEAD_S, SimulatedRobot

SampleSink = Callable[[float, float, float, int, int, int], None]
T = TypeVar("T")


class Stalled(HopperError):
    """The robot stopped hopping (no apex): a simulated plant's hop ended without one."""


class Plant(Protocol):
    """What the loop drives: `start(sink)`, then `run_hop(index, control, setpoint_m)` per hop
    (returns the hop's record, with the HOP_COLUMNS keys; its `index` may be later than `index`
    when reports were lost, and the loop goes on after it), then `stop()`. A plant that must be
    serviced while the controller computes may also have `serviced(fn)`: calls `fn()` and
    returns its result, keeping the plant alive meanwhile (`SerialPlant`)."""

    source: str

    def start(self, sink: SampleSink) -> None: ...
    def run_hop(self, index: int, control: float, setpoint_m: float) -> dict[str, Any]: ...
    def stop(self) -> None: ...


class SimPlant:
    """The simulated robot of the virtual device, stepped directly (as fast as it computes) at the
    telemetry rate, with the same sensor models: the reference for a serial run."""

    source = "sim"

    def __init__(
        self,
        params: _core.Params,
        *,
        control_variable: str = "stroke",
        seed: int = 0,
        rate_hz: float = 500.0,
        sensors: Sensors | None = None,
    ) -> None:
        rate = real("rate_hz", rate_hz, finite=True)
        if not 0 < rate <= m.MAX_TELEMETRY_HZ:
            # The protocol's telemetry range; a rate without bound would never finish a hop.
            raise ParameterError(
                f"rate_hz must lie in (0, {m.MAX_TELEMETRY_HZ}] Hz, got {rate_hz!r}", "rate_hz"
            )
        self.robot = SimulatedRobot(params, control_variable=control_variable, sensors=sensors, seed=seed)
        self.period_s = 1.0 / rate
        self._k = 0  # the next sample tick
        self._samples = 0  # samples taken, ticks and commands
        self._last_sample_s = -self.period_s  # as if a sample came a period before the first
        self._sink: SampleSink | None = None

    def start(self, sink: SampleSink) -> None:
        self._sink = sink

    def _sample(self, t_s: float, index: int) -> None:
        stroke, body = self.robot.measure(t_s - self._last_sample_s)
        self._last_sample_s = t_s
        if self._sink is not None:
            self._sink(t_s, stroke, body, self.robot.valve, index, self._samples & 0xFFFF)
        self._samples += 1

    def run_hop(self, index: int, control: float, setpoint_m: float) -> dict[str, Any]:
        if self._k == 0:
            # The robot at rest before the first command, as a device logs it from boot; the
            # command is taken at the next tick, as a device takes it, so that a replay (hopper
            # identify) sees when it came.
            self._sample(0.0, index)
            self._k = 1
            self.robot.advance(self.period_s)
        if not self.robot.hopping:
            self.robot.begin(control)
        elif self.robot.set_control(control) is None:  # the robot waits at the apex it reported
            raise RuntimeError(f"hop {index}: the robot touched down before its control came")
        while True:
            t_s = self._k * self.period_s
            record = self.robot.advance(t_s)
            if record is not None and "command" in record:
                # A sample at each change of the commanded valve (a command, a PWM edge), as a
                # device sends one: the log shows it at its time (one on the tick shows in the
                # tick's sample).
                if self._last_sample_s < record["time_s"] < t_s - TICK_LOOKAHEAD_S:
                    self._sample(record["time_s"], index)
                continue
            if record is not None:
                if record.get("stalled"):
                    raise Stalled(f"the robot stalled in hop {index}")
                # Stopped at the apex: the sample at t_s is taken once the next control is set.
                out = {k: float(record.get(k, math.nan)) for k in HOP_COLUMNS[1:]}
                return dict(out, index=index, setpoint_m=setpoint_m)
            self._sample(t_s, index)
            self._k += 1

    def stop(self) -> None:
        pass


class _LinkService:
    """A thread that polls `driver` while the loop's thread is busy in a call (`call(fn)`) that
    lasts longer than `delay_s`; a quick call never waits for it."""

    def __init__(self, driver: DeviceDriver, delay_s: float) -> None:
        self.driver = driver
        self.delay_s = delay_s
        self.error: BaseException | None = None
        self._busy = threading.Event()  # the loop's thread is in a call
        self._idle = threading.Event()  # ... and is out of it again
        self._idle.set()
        self._polling = threading.Lock()  # held by the worker while it uses the driver
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="hopper-link-service", daemon=True)
        self._thread.start()

    def call(self, fn: Callable[[], T]) -> T:
        self.error = None
        self._idle.clear()
        self._busy.set()
        try:
            result = fn()
        finally:
            self._busy.clear()
            self._idle.set()
            with self._polling:  # a poll in progress ends before this thread uses the driver
                pass
        if self.error is not None:
            raise self.error
        return result

    def _run(self) -> None:
        while True:
            self._busy.wait()
            if self._closed:
                return
            if self._idle.wait(self.delay_s):
                continue  # a quick call: nothing to do
            while True:
                with self._polling:
                    if not self._busy.is_set() or self._closed:
                        break
                    try:
                        self.driver.poll(0.005)
                    except BaseException as err:  # raised in the loop's thread after the call
                        self.error = err
                        break
            self._idle.wait()

    def close(self) -> None:
        self._closed = True
        self._busy.set()
        self._idle.set()
        self._thread.join(timeout=10.0)


class SerialPlant:
    """A device on a serial port (or the virtual device on a pty) through `DeviceDriver`."""

    source = "serial"

    def __init__(
        self,
        url: str,
        config: DeviceConfig | None = None,
        *,
        timeout_s: float = 1.0,
        hop_timeout_s: float = 5.0,
        reconnect_timeout_s: float = 2.0,
        baudrate: int = 115200,
        connect_timeout_s: float = 3.0,
    ) -> None:
        self.driver = DeviceDriver(
            url,
            config,
            timeout_s=timeout_s,
            connect_timeout_s=connect_timeout_s,
            reconnect_timeout_s=reconnect_timeout_s,
            on_telemetry=self._sample,
            baudrate=baudrate,
        )
        self.hop_timeout_s = hop_timeout_s
        self._sink: SampleSink | None = None
        self._service: _LinkService | None = None

    def _sample(self, s: Telemetry) -> None:
        if self._sink is not None:
            self._sink(s.t_s, s.stroke_m, s.body_height_m, s.valve, s.hop_index, s.seq)

    def start(self, sink: SampleSink) -> None:
        self._sink = sink
        self.driver.connect()
        self._service = _LinkService(self.driver, min(0.02, self.driver.heartbeat_s / 2))

    def run_hop(self, index: int, control: float, setpoint_m: float) -> dict[str, Any]:
        self.driver.command(index, control, setpoint_m)
        return self.driver.wait_hop(index, self.hop_timeout_s)

    def serviced(self, fn: Callable[[], T]) -> T:
        """Calls `fn()` (the controller, the loop's `on_hop`) in this thread while the link stays
        serviced: when the call takes longer than a moment, a worker reads telemetry, hop
        reports and faults and sends the heartbeats until it returns, so that a slow controller
        does not trip the device's watchdog. `fn` must not use the driver itself. The worker's
        error (a lost device) is raised after `fn` returns. `fn` stays in the calling thread
        (GUI callbacks, Ctrl-C); one native call that holds the GIL for longer than the watchdog
        can still starve the worker."""
        if self._service is None:
            return fn()
        return self._service.call(fn)

    def stop(self) -> None:
        if self._service is not None:
            self._service.close()
            self._service = None
        self.driver.stop()


@dataclass
class ControlRun:
    """A finished loop: the hop records as columns, why it ended ("ok", "device lost: ...",
    "stalled: ..."), the telemetry samples seen, and the link's counters (serial plants).

    `status` is "ok"; "device lost: ..." (the port went and did not come back, or no report
    within the hop timeout); "fault: ..." (the device reported a fault: its code and name, e.g.
    watchdog); "stalled: ..." (the robot stopped hopping: the simulator's, or the device's fault
    code 2); "refused: ..." (the device refused a command, with its status); "error: ..." (any
    other hopper error, e.g. a NaN control); or "interrupted" (Ctrl-C: `run_control` raises
    `InterruptedRun` with this run as its `result`)."""

    hops: dict[str, np.ndarray]
    status: str
    samples: int
    stats: dict[str, Any] = field(default_factory=dict)

    @property
    def n_hops(self) -> int:
        return int(self.hops["index"].size)


def _serviced(plant: Plant, fn: Callable[[], T]) -> T:
    serviced = getattr(plant, "serviced", None)
    if not callable(serviced):
        return fn()
    result: T = serviced(fn)
    return result


def _status(err: HopperError) -> str:
    if isinstance(err, DeviceFault):
        return f"{'stalled' if err.code == m.FAULT_STALLED else 'fault'}: {err}"
    if isinstance(err, CommandRefused):
        return f"refused: {err}"
    if isinstance(err, LinkError):
        return f"device lost: {err}"
    if isinstance(err, Stalled):
        return f"stalled: {err}"
    return f"error: {err}"


def run_control(
    plant: Plant,
    controller: Any,
    hops: int,
    *,
    log: RunLog | None = None,
    on_hop: Callable[[dict[str, Any]], None] | None = None,
) -> ControlRun:
    """Runs `controller` (any object with `control(index, last_hop)`) on `plant` for `hops`
    hops. A link or plant failure ends the run early with its reason in `status`; the plant is
    always stopped (a serial device is disarmed: valve to exhaust) and the log keeps every sample
    and hop up to that moment.

    The controller and `on_hop` run while the plant stays serviced (`SerialPlant.serviced`:
    heartbeats go on). A hop whose report was lost is skipped: the loop continues after the
    newest hop the plant reports, so the run ends after hop `hops - 1` with fewer records.
    Ctrl-C stops the plant too and raises `InterruptedRun`, whose `result` is the run so far
    (status "interrupted")."""
    hops = integer("hops", hops, minimum=1)
    if not callable(getattr(controller, "control", None)):
        raise ParameterError(
            f"controller must have a control(index, last_hop) method, got {controller!r}", "controller"
        )
    if not callable(getattr(plant, "run_hop", None)):
        raise ParameterError(f"plant must be a SimPlant, a SerialPlant or a Plant, got {plant!r}", "plant")
    records: list[dict[str, Any]] = []
    record: dict[str, Any] | None = None
    count = [0]
    # A log may carry rows of earlier runs: this run's are those beyond its counts now.
    hops_before, samples_before = (0, 0) if log is None else (log.n_hops, log.n_samples)

    def sink(t_s: float, stroke_m: float, body_m: float, valve: int, hop: int, seq: int) -> None:
        # Without a log, the samples seen; with one, the summary takes the log's own count.
        if log is None or log.sample(t_s, stroke_m, body_m, valve, hop, seq):
            count[0] += 1

    def decide(index: int, last: dict[str, Any] | None) -> tuple[float, float]:
        return setpoint_of(controller, index), float(controller.control(index, last))

    status = "ok"
    try:
        plant.start(sink)
        last: dict[str, Any] | None = None
        i = 0
        while i < hops:
            setpoint, control = _serviced(plant, partial(decide, i, last))
            record = plant.run_hop(i, control, setpoint)
            index = max(i, int(record.get("index", i)))
            record["index"] = index
            record["setpoint_m"] = setpoint if index == i else setpoint_of(controller, index)
            if log is not None:
                log.hop(record)  # here, not while the plant is serviced: it flushes the samples
            records.append(record)
            if on_hop is not None:
                _serviced(plant, partial(on_hop, record))
            last = record
            i = index + 1
    except KeyboardInterrupt:
        status = "interrupted"
        if log is not None and record is not None and log.n_hops - hops_before == len(records) + 1:
            records.append(record)  # logged, then interrupted before it was counted
    except UsageError:
        raise  # a call in the wrong order is a bug to see, not an outcome of the run
    except HopperError as err:
        status = _status(err)
    finally:
        plant.stop()
    stats: dict[str, Any] = {}
    if isinstance(plant, SerialPlant):
        stats.update(plant.driver.stats.as_dict())
        stats["faults"] = plant.driver.events.faults
        stats["clamped_commands"] = plant.driver.events.clamped_commands
        stats["device_resets"] = plant.driver.events.device_resets
        stats["hops_skipped"] = plant.driver.events.hops_skipped
    columns = {c: np.array([r.get(c, math.nan) for r in records], dtype=float) for c in HOP_COLUMNS}
    columns["index"] = columns["index"].astype(np.int64)
    # The log is what a Ctrl-C between logging a sample and counting it leaves authoritative.
    run = ControlRun(columns, status, count[0] if log is None else log.n_samples - samples_before, stats)
    if status == "interrupted":
        interrupted = InterruptedRun(f"interrupted after {run.n_hops} hops")
        interrupted.result = run
        raise interrupted
    return run


def plot_apex(run: ControlRun, path: str | Path, title: str = "") -> Path:
    """Saves the measured apex height of each hop against its set-point as a PNG; returns the
    path written, which is `path` exactly (format from its extension). A folder, a path without
    an extension or with one matplotlib does not write, or one in a missing folder is a
    `ParameterError` naming `plot`, raised before drawing. Hops are numbered from 0, as the
    `hopper control` table; a run without a hop shows its status instead of empty axes."""
    from .. import plot as figures

    out = figures.output_path(path)
    plt = figures._pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    hop = np.asarray(run.hops["index"], dtype=np.float64)
    note = figures._status_note(int(hop.size), run.status)
    ax.set_ylabel("foot elevation at apex [m]")
    if hop.size == 0:
        figures._no_hops(ax, note)
        ax.set_xlabel(figures.HOP_LABEL)
    else:
        ax.plot(hop, run.hops["measured_apex_m"], "o-", label="measured apex")
        figures._setpoint_stairs(ax, hop, run.hops["setpoint_m"])
        figures._hop_axis(ax)
        ax.set_xlim(hop[0] - 0.6, hop[-1] + 0.6)
        ax.grid(alpha=0.3)
        figures._legend_right(ax)
    # The default title names the status; a given one gets the note of a stalled or lost run.
    ax.set_title(f"{title}\n{note}" if title and note else title or f"apex heights ({run.status})")
    fig.tight_layout()
    try:
        return figures._save(fig, out)
    finally:
        plt.close(fig)
