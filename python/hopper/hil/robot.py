"""The simulated robot behind a device: the simulator stepped on the device's clock, measured
through the sensor models, flying on from each apex, vented on a fault."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .. import _core
from .._checks import params as checked_params
from .._checks import seed as checked_seed
from .._checks import sensors as checked_sensors
from ..control import Sensors, control_limits
from ..errors import ParameterError, UsageError

#: Pressurisation starts at a stroke for both control variables (with the duty cycle, at the
#: preset's `pressurise_stroke_m`), as in `simulate(control_variable=...)`: pressurised at
#: touchdown the robot cannot hold a height (Fig 3), and the shipped Neuro-PD nets use this timing.
TIMINGS = {"stroke": "stroke", "duty": "stroke"}

#: How far past a tick the robot moves for the tick's sample (s): a command within it is the
#: tick's, and shows in its sample.
TICK_LOOKAHEAD_S = 1e-9


class SimulatedRobot:
    """A robot for the virtual device and the `sim` plant. `begin(control)` starts the first hop
    from rest; `advance(t_s)` moves the device clock and returns the hop record when an apex
    passed (times on the device clock): the robot flies on into the next hop with the same
    control, which `set_control(control)` replaces until that hop's touchdown, as a device
    applies the command that answers an apex report. It also stops at each change of the
    commanded valve (the hop cycle's commands and the PWM's edges below duty 1), so that the
    caller samples there and its log shows the change at its time.
    `measure(dt_s)` gives one telemetry sample: the encoder stroke (quantised) and the IR body
    height (noise, first-order low-pass). `vent()` drops the robot with the valve vented
    (disarm, fault): it comes to rest by itself."""

    def __init__(
        self,
        params: _core.Params,
        *,
        control_variable: str = "stroke",
        sensors: Sensors | None = None,
        seed: int = 0,
    ) -> None:
        if control_variable not in TIMINGS:
            raise ParameterError(
                f"control_variable must be 'stroke' or 'duty', got {control_variable!r}", "control_variable"
            )
        checked_params(params)
        checked_sensors(sensors)
        self.params = params
        self.control_variable = control_variable
        self.sensors = sensors or Sensors()
        self.seed = checked_seed("seed", seed)  # as `hopper.simulate` takes it
        self._rng = np.random.default_rng([self.seed, 7])
        self.time_s = 0.0
        self.reset()

    @property
    def limits(self) -> tuple[float, float]:
        """The actuator limits of the control variable (the device's hard limits)."""
        return control_limits(self.params, self.control_variable)

    def reset(self) -> None:
        """The robot standing at rest, valve vented, no hop in progress."""
        self._sim = _core.Simulator(
            self.params,
            timing=TIMINGS[self.control_variable],
            control_variable=self.control_variable,
            sensors=self.sensors.as_tuple(),
            seed=self.seed,
            stop_on_command=True,
        )
        self._offset_s = self.time_s
        self._vented = False
        self._filtered: float | None = None
        self.hopping = False
        self._from_rest = False

    def set_control_variable(self, name: str) -> None:
        """Switches the control variable (robot at rest afterwards)."""
        if name not in TIMINGS:
            message = f"control_variable must be 'stroke' or 'duty', got {name!r}"
            raise ParameterError(message, "control_variable")
        self.control_variable = name
        self.reset()

    def begin(self, control: float) -> float:
        """Starts a hop from rest with `control` (the robot standing, or vented: it is reset to
        standing); returns the control applied (clamped). A hopping robot begins its hops
        itself: `set_control` changes the one in progress."""
        if self.hopping:
            raise UsageError("the robot is hopping: set_control() changes the hop in progress")
        if self._vented:
            self.reset()
        self._offset_s = self.time_s - self._sim.time_s
        applied = self._sim.begin_hop(control)
        self.hopping = True
        self._from_rest = True
        return applied

    def set_control(self, control: float) -> float | None:
        """Replaces the control of the hop in progress if it has not touched down (a command
        that arrives during the descent); returns the control applied (clamped), or None when it
        came too late for this hop (the caller keeps it for the next one)."""
        if not self.hopping:
            raise UsageError("no hop in progress: begin(control) first")
        return self._sim.set_control(control)

    def vent(self) -> None:
        """Valve to exhaust: the robot drops from its current foot height and settles."""
        height = max(0.0, self._sim.foot_height_m)
        self._sim = _core.Simulator(
            self.params, timing="closed", initial_foot_height_m=height, hop_timeout_s=1.0
        )
        # Vented: the chamber open to the atmosphere (no hop-cycle commands with timing
        # "closed"), so the robot comes to rest standing on its bottom stop, as a real one does;
        # sealed, it would rest on the trapped air, and the next arm's reset would jump.
        self._sim.set_valve_now(2)
        self._sim.begin_hop(0.0)
        self._offset_s = self.time_s
        self._vented = True
        self.hopping = False

    def _target(self, t_s: float) -> float:
        # Any slice end will do: the core steps onto it even a few ulp before a valve event
        # (tests/robustness.rs). A nanosecond beyond the tick: a command on the tick (a PWM edge
        # of a hop begun at a tick, which the offset rounds to either side) is in its sample.
        return t_s - self._offset_s + TICK_LOOKAHEAD_S

    def advance(self, t_s: float) -> dict[str, Any] | None:
        """Moves the device clock to `t_s` and the robot towards it; returns None once there.
        It stops earlier, and returns, at an apex: the hop record (times on the device clock),
        with the robot's next hop begun with the same control (`set_control` may change it, and
        the next `advance` flies on); and right after a change of the commanded valve (a command
        of the hop cycle, a PWM edge): `{"command": valve, "time_s": t}` (the commanded valve
        and the device time; sample there). Call it again with the same `t_s` to catch up,
        until it returns None. A robot that stops hopping ends the hop with `stalled`."""
        self.time_s = t_s
        if self._vented:
            if self._sim.in_hop:
                kind, _ = self._sim.advance_to(self._target(t_s))
                if kind == "hop":
                    self._sim.begin_hop(0.0)
            return None
        if not self.hopping:
            return None
        kind, record = self._sim.advance_to(self._target(t_s))
        if kind == "time":
            return None
        if kind == "command":
            return {"command": int(self._sim.commanded_valve), "time_s": self._sim.time_s + self._offset_s}
        if record is None:
            self.hopping = False
            return {"stalled": True}
        for key in ("start_time_s", "touchdown_time_s", "liftoff_time_s", "apex_time_s"):
            record[key] = record[key] + self._offset_s
        if self._from_rest:
            # A hop that starts on the ground has no touchdown (a device reports it missing).
            record["touchdown_time_s"] = math.nan
            self._from_rest = False
        # A robot does not wait at its apex: the next hop begins there, with the same control
        # (a device's last command) until the caller sets the next one.
        self._sim.begin_hop(record["control"])
        return record

    @property
    def vented(self) -> bool:
        """Whether the robot was vented (disarm, fault, boot) and has not begun a hop since."""
        return self._vented

    @property
    def valve(self) -> int:
        """The commanded valve (the device's output pin, which the log records; the valve
        follows it after its delay): the hop cycle's while hopping or standing, else exhaust."""
        return 2 if self._vented else int(self._sim.commanded_valve)

    @property
    def ground_contact(self) -> bool:
        return bool(self._sim.ground_contact)

    def measure(self, dt_s: float) -> tuple[float, float]:
        """One telemetry sample (stroke m, body height m) `dt_s` after the previous one."""
        # Called for every sample: a comparison, not a full check (NaN fails it too).
        try:
            ok = 0.0 < dt_s < math.inf
        except TypeError:
            ok = False
        if not ok:
            raise ParameterError(f"dt_s must be a finite number > 0, got {dt_s!r}", "dt_s")
        s = self.sensors
        stroke = float(self._sim.stroke_m)
        if s.encoder_resolution_m > 0:
            stroke = round(stroke / s.encoder_resolution_m) * s.encoder_resolution_m
        body = float(self._sim.state[2]) + s.ir_noise_m * float(self._rng.standard_normal())
        if self._filtered is None or s.ir_cutoff_hz <= 0:
            self._filtered = body
        else:
            alpha = 1.0 - math.exp(-2.0 * math.pi * s.ir_cutoff_hz * dt_s)
            self._filtered += alpha * (body - self._filtered)
        return stroke, self._filtered
