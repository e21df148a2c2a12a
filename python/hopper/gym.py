"""Gymnasium environments: the robot as a hop-level control problem.

`hopper/Hop-v0`: one step is one hop. The action is the next hop's control (by default the PWM
duty cycle with stroke-based pressurisation, which spans apex heights from 0 to 0.22 m); the
observation is [measured apex height m, set-point m, last control, previous apex m]; the reward is
minus the absolute height error (m) of the hop. An episode ends (terminated) when the robot stops
hopping, and is truncated after `max_hops` hops. `reset(seed=...)` draws the set-point and seeds
the sensor noise, so episodes are reproducible.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from . import _core
from .control import Sensors

ENV_IDS = ("hopper/Hop-v0",)


class HopEnv(gymnasium.Env[np.ndarray, np.ndarray]):
    """One hop per step; see the module docs."""

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(
        self,
        params: _core.Params | None = None,
        *,
        control_variable: str = "duty",
        setpoint_range_m: tuple[float, float] = (0.05, 0.21),
        max_hops: int = 30,
        sensors: Sensors | None = None,
    ) -> None:
        self.params = params or _core.Params.default()
        self.control_variable = control_variable
        if control_variable == "duty":
            lo, hi = self.params.duty_cycle_min, self.params.duty_cycle_max
        else:
            lo, hi = self.params.control_stroke_min_m, self.params.control_stroke_max_m
        self._actions = spaces.Box(np.float32(lo), np.float32(hi), shape=(1,), dtype=np.float32)
        high = np.array([1.0, 1.0, max(hi, 1.0), 1.0], dtype=np.float32)
        self._observations = spaces.Box(-high, high, dtype=np.float32)
        self.action_space = self._actions
        self.observation_space = self._observations
        self.setpoint_range_m = setpoint_range_m
        self.max_hops = max_hops
        self.sensors = sensors
        self._sim: Any = None
        self._setpoint = 0.0
        self._hops = 0
        self._last = np.zeros(4, dtype=np.float32)

    def _observe(self, apex: float, control: float, previous: float) -> np.ndarray:
        obs = np.array([apex, self._setpoint, control, previous], dtype=np.float32)
        return np.clip(obs, self._observations.low, self._observations.high)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self._setpoint = float(self.np_random.uniform(*self.setpoint_range_m))
        if options and "setpoint_m" in options:
            self._setpoint = float(options["setpoint_m"])
        noise_seed = int(self.np_random.integers(0, 2**63))
        self._sim = _core.Simulator(
            self.params,
            control_variable=self.control_variable,
            sensors=None if self.sensors is None else self.sensors.as_tuple(),
            seed=noise_seed,
        )
        self._hops = 0
        self._last = self._observe(0.0, float(self._actions.low[0]), 0.0)
        return self._last.copy(), {"setpoint_m": self._setpoint}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._sim is None:
            raise RuntimeError("call reset() first")
        control = float(
            np.clip(
                np.asarray(action, dtype=np.float64).reshape(-1)[0],
                self._actions.low[0],
                self._actions.high[0],
            )
        )
        record = self._sim.hop(control)
        self._hops += 1
        previous = float(self._last[0])
        if record is None:
            obs = self._observe(0.0, control, previous)
            self._last = obs
            return obs.copy(), -abs(self._setpoint), True, False, {"stalled": True}
        apex = float(record["measured_apex_m"])
        obs = self._observe(apex, float(record["control"]), previous)
        self._last = obs
        reward = -abs(float(record["apex_foot_height_m"]) - self._setpoint)
        truncated = self._hops >= self.max_hops
        # The record without its NaN fields (events that did not happen in this hop).
        info = {k: v for k, v in record.items() if v == v}
        return obs.copy(), reward, False, truncated, info


def register() -> None:
    """Registers the environments with Gymnasium (done on import of `hopper.gym`)."""
    if "hopper/Hop-v0" not in gymnasium.registry:
        gymnasium.register(id="hopper/Hop-v0", entry_point="hopper.gym:HopEnv")


register()
