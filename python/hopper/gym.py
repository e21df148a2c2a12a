"""Gymnasium environments: the robot as a hop-level control problem.

`hopper/Hop-v0`: one step is one hop. The action is the next hop's control (by default the PWM
duty cycle with stroke-based pressurisation, which spans apex heights from 0 to 0.22 m); the
observation is [measured apex height m, set-point m, last control, previous apex m]; the reward is
minus the absolute height error (m) of the hop. An episode ends (terminated) when the robot stops
hopping, with the reward of staying on the ground for the rest of the episode (minus the set-point
times the hops left, so that stalling never pays), and is truncated after `max_hops` hops.
`reset(seed=...)` draws the set-point and seeds the sensor noise, so episodes are reproducible.
`examples/rl_sb3.py` trains SAC on it (15,000 hops, about 3 minutes: 10.4 mm mean apex error,
against 0.7 mm for a tuned PD).
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from . import _core
from .control import Sensors, control_limits

ENV_IDS = ("hopper/Hop-v0", "hopper/VectorHop-v0")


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
        lo, hi = control_limits(self.params, control_variable)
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
        obs, reward, terminated, truncated = self._after_hop(control, record)
        if record is None:
            return obs, reward, terminated, truncated, {"stalled": True}
        # The record without its NaN fields (events that did not happen in this hop).
        return obs, reward, terminated, truncated, {k: v for k, v in record.items() if v == v}

    def _after_hop(
        self, control: float, record: dict[str, Any] | None
    ) -> tuple[np.ndarray, float, bool, bool]:
        """Observation, reward, terminated, truncated after a hop run elsewhere (shared with the
        vector environment)."""
        self._hops += 1
        previous = float(self._last[0])
        if record is None:
            self._last = self._observe(0.0, control, previous)
            hops_left = max(self.max_hops - self._hops, 0) + 1
            return self._last.copy(), -abs(self._setpoint) * hops_left, True, False
        self._last = self._observe(float(record["measured_apex_m"]), float(record["control"]), previous)
        reward = -abs(float(record["apex_foot_height_m"]) - self._setpoint)
        return self._last.copy(), reward, False, self._hops >= self.max_hops


class VectorHopEnv(VectorEnv):
    """`num_envs` robots, each an independent `HopEnv`, stepped together: one call advances every
    robot by one hop in parallel in Rust (`hopper._core.hop_many`). Ended episodes restart on
    the next step (Gymnasium's next-step autoreset)."""

    metadata: dict[str, Any] = {"autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 8, threads: int = 0, **kwargs: Any) -> None:
        self.envs = [HopEnv(**kwargs) for _ in range(num_envs)]
        self.num_envs = num_envs
        self.threads = threads
        self.single_observation_space = self.envs[0].observation_space
        self.single_action_space = self.envs[0].action_space
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._done = np.zeros(num_envs, dtype=bool)

    def reset(
        self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        seeds = (
            seed
            if isinstance(seed, list)
            else [None if seed is None else seed + i for i in range(self.num_envs)]
        )
        obs = np.stack(
            [env.reset(seed=s, options=options)[0] for env, s in zip(self.envs, seeds, strict=True)]
        )
        self._done[:] = False
        return obs, {"setpoint_m": np.array([env._setpoint for env in self.envs])}

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        actions = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, -1)[:, 0]
        obs = np.zeros((self.num_envs, 4), dtype=np.float32)
        rewards = np.zeros(self.num_envs)
        terminated = np.zeros(self.num_envs, dtype=bool)
        truncated = np.zeros(self.num_envs, dtype=bool)
        live = [i for i in range(self.num_envs) if not self._done[i]]
        for j in np.flatnonzero(self._done):
            obs[j] = self.envs[j].reset()[0]
        controls = [
            float(np.clip(actions[i], self.envs[i]._actions.low[0], self.envs[i]._actions.high[0]))
            for i in live
        ]
        records = _core.hop_many([self.envs[i]._sim for i in live], controls, self.threads)
        for k, control, record in zip(live, controls, records, strict=True):
            obs[k], rewards[k], terminated[k], truncated[k] = self.envs[k]._after_hop(control, record)
        self._done = terminated | truncated
        return obs, rewards, terminated, truncated, {}


def register() -> None:
    """Registers the environments with Gymnasium (done on import of `hopper.gym`)."""
    if "hopper/Hop-v0" not in gymnasium.registry:
        gymnasium.register(id="hopper/Hop-v0", entry_point="hopper.gym:HopEnv")
    if "hopper/VectorHop-v0" not in gymnasium.registry:
        gymnasium.register(
            id="hopper/VectorHop-v0",
            entry_point="hopper.gym:HopEnv",
            vector_entry_point="hopper.gym:VectorHopEnv",
        )


register()
