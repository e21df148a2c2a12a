"""Gymnasium environments: the robot as a hop-level control problem.

`hopper/Hop-v0`: one step is one hop. The action is the next hop's control (by default the PWM
duty cycle with stroke-based pressurisation, which spans apex heights from 0 to 0.22 m); the
observation is [measured apex height m, set-point m, last control, previous apex m]; the reward is
minus the absolute height error (m) of the hop. An episode ends (terminated) when the robot stops
hopping, with the reward of staying on the ground for the rest of the episode (minus the set-point
times the hops left, so that stalling never pays), and is truncated after `max_hops` hops.
`reset(seed=...)` draws the set-point from `setpoint_range_m` and seeds the sensor noise, so
episodes are reproducible; `reset(options={"setpoint_m": h})` fixes it instead (the only option).
Set-points lie in (0, 1] m, the range the observation represents, and `max_hops` is an integer >= 1;
a bad argument, option or `render_mode` is a `hopper.ParameterError` naming it.
With `render_mode="rgb_array"` (the default is None, no rendering), `render()` returns a small
image (240 x 320 x 3, uint8, drawn with matplotlib's Agg backend) of the episode's last 50 apex
heights against the set-point.
`examples/rl_sb3.py` trains SAC on it (15,000 hops, about 3 minutes: 12.7 mm mean apex error,
against 0.7 mm for a tuned PD and for the shipped Neuro-PD).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from . import _core
from ._checks import MAX_THREADS, all_finite, choice, integer, real, real_array
from ._checks import params as checked_params
from ._checks import sensors as checked_sensors
from .control import Sensors, control_limits
from .errors import ParameterError, UsageError

ENV_IDS = ("hopper/Hop-v0", "hopper/VectorHop-v0")
RENDER_MODES = ("rgb_array",)
# The observation's bound on heights (m): set-points must lie in (0, SETPOINT_MAX_M].
SETPOINT_MAX_M = 1.0
_OPTIONS = ("setpoint_m",)
_RENDER_HOPS = 50  # hops shown by render()
_RENDER_SIZE = (3.2, 2.4)  # inches, at 100 dpi: 320 x 240 pixels
_NO_RENDER_MODE = (
    'render() was called without a render mode: make the environment with render_mode="rgb_array"'
)


def _setpoint(value: Any, name: str) -> float:
    """A set-point (m) the observation can hold: finite, in (0, SETPOINT_MAX_M]."""
    try:
        height = real(name, value, finite=True)
    except ParameterError:
        height = math.nan
    if not 0.0 < height <= SETPOINT_MAX_M:
        raise ParameterError(
            f"{name} must be a finite height in (0, {SETPOINT_MAX_M}] m, got {value!r}", name
        )
    return height


def _controls(value: Any, n: int, name: str) -> np.ndarray:
    """`n` finite controls from an action (any array-like of `n` real numbers, e.g. shape (n,) or
    (n, 1)): NaN, an infinity, the wrong count, a bool or a non-number is a ParameterError naming it."""
    a = real_array(name, value).reshape(-1)
    if a.size != n:
        raise ParameterError(f"{name} must hold {n} value(s), got {a.size}", name)
    return all_finite(name, a)


def _hop_info(record: dict[str, Any] | None) -> dict[str, Any]:
    """A step's info: the hop's record without its NaN fields (events that did not happen in
    this hop), or {"stalled": True}."""
    if record is None:
        return {"stalled": True}
    return {k: v for k, v in record.items() if v == v}


def _render_mode(value: Any) -> str | None:
    """None (no rendering) or one of `RENDER_MODES`."""
    return None if value is None else choice("render_mode", value, RENDER_MODES)


class HopEnv(gymnasium.Env[np.ndarray, np.ndarray]):
    """One hop per step; see the module docs.

    `setpoint_range_m` (lo, hi) bounds the set-points `reset` draws (0 < lo <= hi <= 1 m);
    `max_hops` (>= 1) is the episode length; `render_mode` is None or "rgb_array"."""

    # About the hop rate of the default robot (a hop lasts about 0.37 s); one frame per hop.
    metadata: dict[str, Any] = {"render_modes": list(RENDER_MODES), "render_fps": 3}

    def __init__(
        self,
        params: _core.Params | None = None,
        *,
        control_variable: str = "duty",
        setpoint_range_m: tuple[float, float] = (0.05, 0.21),
        max_hops: int = 30,
        sensors: Sensors | None = None,
        render_mode: str | None = None,
    ) -> None:
        self.render_mode = _render_mode(render_mode)
        self.max_hops = integer("max_hops", max_hops, minimum=1)
        try:
            lo_m, hi_m = setpoint_range_m
        except (TypeError, ValueError):
            raise ParameterError(
                f"setpoint_range_m must be a pair (lo, hi) of heights in m, got {setpoint_range_m!r}",
                "setpoint_range_m",
            ) from None
        lo_m, hi_m = _setpoint(lo_m, "setpoint_range_m"), _setpoint(hi_m, "setpoint_range_m")
        if lo_m > hi_m:
            raise ParameterError(
                f"setpoint_range_m must have lo <= hi, got {setpoint_range_m!r}", "setpoint_range_m"
            )
        self.setpoint_range_m = (lo_m, hi_m)
        self.params = _core.Params.default() if params is None else checked_params(params)
        self.control_variable = control_variable
        lo, hi = control_limits(self.params, control_variable)
        self._actions = spaces.Box(np.float32(lo), np.float32(hi), shape=(1,), dtype=np.float32)
        high = np.array([SETPOINT_MAX_M, SETPOINT_MAX_M, max(hi, 1.0), SETPOINT_MAX_M], dtype=np.float32)
        self._observations = spaces.Box(-high, high, dtype=np.float32)
        self.action_space = self._actions
        self.observation_space = self._observations
        checked_sensors(sensors)
        self.sensors = sensors
        self._sim: Any = None
        self._setpoint = 0.0
        self._hops = 0
        self._last = np.zeros(4, dtype=np.float32)
        self._apexes: deque[float] = deque(maxlen=_RENDER_HOPS)  # true apex heights, for render()
        self._figure: Any = None

    def _observe(self, apex: float, control: float, previous: float) -> np.ndarray:
        obs = np.array([apex, self._setpoint, control, previous], dtype=np.float32)
        return np.clip(obs, self._observations.low, self._observations.high)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        # Checked before anything changes, so a bad call leaves the episode as it was.
        setpoint = None
        if options is not None:
            if not isinstance(options, Mapping):
                raise ParameterError(f"options must be a dict, got {options!r}", "options")
            unknown = sorted(str(k) for k in options if k not in _OPTIONS)
            if unknown:
                raise ParameterError(
                    f"unknown reset options {unknown}; the only option is 'setpoint_m'", "options"
                )
            if "setpoint_m" in options:
                setpoint = _setpoint(options["setpoint_m"], "setpoint_m")
        if seed is not None:
            seed = integer("seed", seed, minimum=0)
        super().reset(seed=seed)
        # Drawn even when fixed by the options, so that the noise seed follows `seed` alone.
        self._setpoint = float(self.np_random.uniform(*self.setpoint_range_m))
        if setpoint is not None:
            self._setpoint = setpoint
        noise_seed = int(self.np_random.integers(0, 2**63))
        self._sim = _core.Simulator(
            self.params,
            control_variable=self.control_variable,
            sensors=checked_sensors(self.sensors),
            seed=noise_seed,
        )
        self._hops = 0
        self._apexes.clear()
        self._last = self._observe(0.0, float(self._actions.low[0]), 0.0)
        return self._last.copy(), {"setpoint_m": self._setpoint}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._sim is None:
            raise UsageError("call reset() first")
        control = float(
            np.clip(_controls(action, 1, "action")[0], self._actions.low[0], self._actions.high[0])
        )
        record = self._sim.hop(control)
        obs, reward, terminated, truncated = self._after_hop(control, record)
        return obs, reward, terminated, truncated, _hop_info(record)

    def _after_hop(
        self, control: float, record: dict[str, Any] | None
    ) -> tuple[np.ndarray, float, bool, bool]:
        """Observation, reward, terminated, truncated after a hop run elsewhere (shared with the
        vector environment)."""
        self._hops += 1
        previous = float(self._last[0])
        if record is None:
            self._apexes.append(0.0)
            self._last = self._observe(0.0, control, previous)
            hops_left = max(self.max_hops - self._hops, 0) + 1
            return self._last.copy(), -abs(self._setpoint) * hops_left, True, False
        apex = float(record["apex_foot_height_m"])
        self._apexes.append(apex)
        self._last = self._observe(float(record["measured_apex_m"]), float(record["control"]), previous)
        reward = -abs(apex - self._setpoint)
        return self._last.copy(), reward, False, self._hops >= self.max_hops

    def render(self) -> np.ndarray | None:
        """With `render_mode="rgb_array"`, the last apex heights (true, m) and the set-point as an
        H x W x 3 uint8 image; None (with a warning) without a render mode."""
        if self.render_mode is None:
            gymnasium.logger.warn(_NO_RENDER_MODE)
            return None
        if self._figure is None:
            # The figure and its canvas are built once and redrawn; no pyplot, no global backend.
            from matplotlib.backends.backend_agg import FigureCanvasAgg
            from matplotlib.figure import Figure

            fig = Figure(figsize=_RENDER_SIZE, dpi=100)
            FigureCanvasAgg(fig)
            ax = fig.add_subplot()
            (apex_line,) = ax.plot([], [], "o-", ms=3, lw=1, color="C0", label="apex")
            setpoint_line = ax.axhline(0.0, ls="--", lw=1, color="C1", label="set-point")
            ax.set_xlabel("hop", fontsize=8)
            ax.set_ylabel("apex height [m]", fontsize=8)
            ax.tick_params(labelsize=7)
            ax.legend(loc="lower right", fontsize=7)
            title = ax.set_title("hop 0, set-point 0 mm", fontsize=8)  # sized by tight_layout
            fig.tight_layout()
            self._figure = (fig, ax, apex_line, setpoint_line, title)
        fig, ax, apex_line, setpoint_line, title = self._figure
        first = self._hops - len(self._apexes)
        apexes = np.array(self._apexes)
        apex_line.set_data(np.arange(first, self._hops), apexes)
        setpoint_line.set_ydata([self._setpoint, self._setpoint])
        ax.set_xlim(first - 0.5, first + _RENDER_HOPS - 0.5)
        top = max(self._setpoint, float(apexes.max()) if apexes.size else 0.0)
        ax.set_ylim(0.0, max(0.25, 1.1 * top))
        title.set_text(f"hop {self._hops}, set-point {1000 * self._setpoint:.0f} mm")
        fig.canvas.draw()
        return np.asarray(fig.canvas.buffer_rgba())[:, :, :3].copy()

    def close(self) -> None:
        self._figure = None
        super().close()


class VectorHopEnv(VectorEnv):
    """`num_envs` robots, each an independent `HopEnv`, stepped together: one call advances every
    robot by one hop in parallel in Rust (`hopper._core.hop_many`). Ended episodes restart on
    the next step (Gymnasium's next-step autoreset), with the `options` of the last `reset` (a
    set-point fixed there stays fixed for every later episode).

    `num_envs` is an integer >= 1, `threads` in [0, 1024] (0: one per core); the other arguments,
    including `render_mode`, are `HopEnv`'s; `render()` returns one frame per robot. `info` holds
    what each robot's `HopEnv` reports (its hop record or `stalled`, the new `setpoint_m` on an
    autoreset), as arrays over the robots, each with its `_key` mask of the robots that report
    it: Gymnasium's vector convention, as `SyncVectorEnv` gives it."""

    metadata: dict[str, Any] = {
        "autoreset_mode": AutoresetMode.NEXT_STEP,
        "render_modes": HopEnv.metadata["render_modes"],
        "render_fps": HopEnv.metadata["render_fps"],
    }

    def __init__(
        self, num_envs: int = 8, threads: int = 0, *, render_mode: str | None = None, **kwargs: Any
    ) -> None:
        num_envs = integer("num_envs", num_envs, minimum=1)
        self.threads = integer("threads", threads, maximum=MAX_THREADS)
        self.render_mode = _render_mode(render_mode)
        self.envs = [HopEnv(render_mode=render_mode, **kwargs) for _ in range(num_envs)]
        self.num_envs = num_envs
        self.single_observation_space = self.envs[0].observation_space
        self.single_action_space = self.envs[0].action_space
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self._done = np.zeros(num_envs, dtype=bool)
        self._reset_options: dict[str, Any] | None = None

    def reset(
        self, *, seed: int | list[int] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        if isinstance(seed, np.ndarray):
            seed = seed.tolist() if seed.ndim else seed.item()
        if isinstance(seed, (list, tuple)):
            if len(seed) != self.num_envs:
                raise ParameterError(
                    f"seed must be one int or a list of {self.num_envs}, got {seed!r}", "seed"
                )
            seeds: list[int | None] = [None if s is None else integer("seed", s) for s in seed]
        else:
            base = None if seed is None else integer("seed", seed)
            seeds = [None if base is None else base + i for i in range(self.num_envs)]
        obs = np.zeros((self.num_envs, 4), dtype=np.float32)
        infos: dict[str, Any] = {}
        for i, (env, s) in enumerate(zip(self.envs, seeds, strict=True)):
            obs[i], info = env.reset(seed=s, options=options)
            infos = self._add_info(infos, info, i)
        self._done[:] = False
        self._reset_options = None if options is None else dict(options)
        return obs, infos

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if any(env._sim is None for env in self.envs):
            raise UsageError("call reset() first")
        actions = _controls(actions, self.num_envs, "actions")
        obs = np.zeros((self.num_envs, 4), dtype=np.float32)
        rewards = np.zeros(self.num_envs)
        terminated = np.zeros(self.num_envs, dtype=bool)
        truncated = np.zeros(self.num_envs, dtype=bool)
        infos: dict[str, Any] = {}
        live = [i for i in range(self.num_envs) if not self._done[i]]
        for j in np.flatnonzero(self._done):
            obs[j], info = self.envs[j].reset(options=self._reset_options)
            infos = self._add_info(infos, info, int(j))
        controls = [
            float(np.clip(actions[i], self.envs[i]._actions.low[0], self.envs[i]._actions.high[0]))
            for i in live
        ]
        records = _core.hop_many([self.envs[i]._sim for i in live], controls, self.threads)
        for k, control, record in zip(live, controls, records, strict=True):
            obs[k], rewards[k], terminated[k], truncated[k] = self.envs[k]._after_hop(control, record)
            infos = self._add_info(infos, _hop_info(record), k)
        self._done = terminated | truncated
        return obs, rewards, terminated, truncated, infos

    def render(self) -> tuple[np.ndarray, ...] | None:
        """One frame per robot (see `HopEnv.render`); None (with a warning) without a render mode."""
        if self.render_mode is None:
            gymnasium.logger.warn(_NO_RENDER_MODE)
            return None
        return tuple(frame for env in self.envs if (frame := env.render()) is not None)

    def close_extras(self, **kwargs: Any) -> None:
        for env in self.envs:
            env.close()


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
