"""One control loop for the simulator and a serial device: the same controller, one command per
hop, every telemetry sample and hop logged."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from .. import _core
from ..control import Sensors
from ..errors import HopperError
from .controllers import setpoint_of
from .driver import DeviceConfig, DeviceDriver, LinkError, Telemetry
from .log import HOP_COLUMNS, RunLog
from .robot import SimulatedRobot

SampleSink = Callable[[float, float, float, int, int, int], None]


class Plant(Protocol):
    """What the loop drives: `start(sink)`, then `run_hop(index, control, setpoint_m)` per hop
    (returns the hop's record, with the HOP_COLUMNS keys), then `stop()`."""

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
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz}")
        self.robot = SimulatedRobot(params, control_variable=control_variable, sensors=sensors, seed=seed)
        self.period_s = 1.0 / rate_hz
        self._k = 0
        self._sink: SampleSink | None = None

    def start(self, sink: SampleSink) -> None:
        self._sink = sink

    def run_hop(self, index: int, control: float, setpoint_m: float) -> dict[str, Any]:
        self.robot.begin(control)
        while True:
            self._k += 1
            t_s = self._k * self.period_s
            record = self.robot.advance(t_s)
            stroke, body = self.robot.measure(self.period_s)
            if self._sink is not None:
                self._sink(t_s, stroke, body, self.robot.valve, index, self._k & 0xFFFF)
            if record is not None:
                if record.get("stalled"):
                    raise HopperError(f"the robot stalled in hop {index}")
                out = {k: float(record.get(k, math.nan)) for k in HOP_COLUMNS[1:]}
                return dict(out, index=index, setpoint_m=setpoint_m)

    def stop(self) -> None:
        pass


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
    ) -> None:
        self.driver = DeviceDriver(
            url,
            config,
            timeout_s=timeout_s,
            reconnect_timeout_s=reconnect_timeout_s,
            on_telemetry=self._sample,
            baudrate=baudrate,
        )
        self.hop_timeout_s = hop_timeout_s
        self._sink: SampleSink | None = None

    def _sample(self, s: Telemetry) -> None:
        if self._sink is not None:
            self._sink(s.t_s, s.stroke_m, s.body_height_m, s.valve, s.hop_index, s.seq)

    def start(self, sink: SampleSink) -> None:
        self._sink = sink
        self.driver.connect()

    def run_hop(self, index: int, control: float, setpoint_m: float) -> dict[str, Any]:
        self.driver.command(index, control, setpoint_m)
        return self.driver.wait_hop(index, self.hop_timeout_s)

    def stop(self) -> None:
        self.driver.stop()


@dataclass
class ControlRun:
    """A finished loop: the hop records as columns, why it ended ("ok", "device lost: ...",
    "stalled: ..."), the telemetry samples seen, and the link's counters (serial plants)."""

    hops: dict[str, np.ndarray]
    status: str
    samples: int
    stats: dict[str, Any] = field(default_factory=dict)

    @property
    def n_hops(self) -> int:
        return int(self.hops["index"].size)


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
    and hop up to that moment."""
    if hops < 1:
        raise ValueError(f"hops must be at least 1, got {hops}")
    records: list[dict[str, Any]] = []
    count = [0]

    def sink(t_s: float, stroke_m: float, body_m: float, valve: int, hop: int, seq: int) -> None:
        count[0] += 1
        if log is not None:
            log.sample(t_s, stroke_m, body_m, valve, hop, seq)

    status = "ok"
    try:
        plant.start(sink)
        last: dict[str, Any] | None = None
        for i in range(hops):
            setpoint = setpoint_of(controller, i)
            control = float(controller.control(i, last))
            record = plant.run_hop(i, control, setpoint)
            record["setpoint_m"] = setpoint
            records.append(record)
            if log is not None:
                log.hop(record)
            if on_hop is not None:
                on_hop(record)
            last = record
    except LinkError as err:
        status = f"device lost: {err}"
    except HopperError as err:
        status = f"stalled: {err}"
    finally:
        plant.stop()
    stats: dict[str, Any] = {}
    if isinstance(plant, SerialPlant):
        stats.update(plant.driver.stats.as_dict())
        stats["faults"] = plant.driver.events.faults
        stats["clamped_commands"] = plant.driver.events.clamped_commands
    columns = {c: np.array([r.get(c, math.nan) for r in records], dtype=float) for c in HOP_COLUMNS}
    columns["index"] = columns["index"].astype(np.int64)
    return ControlRun(columns, status, count[0], stats)


def plot_apex(run: ControlRun, path: str | Path, title: str = "") -> None:
    """Saves the measured apex height of each hop against its set-point as a PNG."""
    import matplotlib
    import matplotlib.ticker

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    hop = run.hops["index"] + 1
    ax.plot(hop, run.hops["measured_apex_m"], "o-", label="measured apex")
    ax.step(hop, run.hops["setpoint_m"], "k--", where="mid", label="set-point")
    ax.xaxis.set_major_locator(matplotlib.ticker.MaxNLocator(integer=True))
    ax.set_xlabel("hop")
    ax.set_ylabel("foot elevation at apex (m)")
    ax.set_title(title or f"apex heights ({run.status})")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
