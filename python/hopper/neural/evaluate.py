"""How well a net controls the simulator: the apex reached with its control, over the reachable range."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import _core
from ..batch import simulate_many
from ..control import control_limits
from .network import Network

#: The inputs known when a robot is released at an apex: the rest of the history is not.
RELEASE_INPUTS = frozenset({"apex_m", "apex_change_m", "target_apex_m"})


@dataclass(frozen=True)
class ClosedLoopError:
    """One hop from each start apex to each target with the net's control: the reached apex
    minus the target (m), NaN where the control was clamped (the target out of one hop's reach)."""

    starts_m: np.ndarray
    targets_m: np.ndarray
    error_m: np.ndarray

    def summary(self) -> dict[str, float]:
        e = np.abs(self.error_m[np.isfinite(self.error_m)])
        if e.size == 0:
            return {"reachable": 0.0, "median_abs_m": float("nan"), "p95_abs_m": float("nan")}
        return {
            "reachable": float(e.size / self.error_m.size),
            "median_abs_m": float(np.median(e)),
            "p95_abs_m": float(np.percentile(e, 95)),
            "max_abs_m": float(e.max()),
        }


def closed_loop_error(
    network: Network,
    params: _core.Params,
    starts_m: np.ndarray | None = None,
    targets_m: np.ndarray | None = None,
    threads: int = 0,
) -> ClosedLoopError:
    """Applies the net's control for each (start apex, target) pair in the simulator, the robot
    released from the start apex (the state at an apex: leg at full stroke, chamber exhausted),
    and measures the reached apex. Needs a net whose inputs are known at a release
    (`apex_m`, `apex_change_m` taken as 0, `target_apex_m`)."""
    starts = np.linspace(0.05, 0.22, 9) if starts_m is None else np.asarray(starts_m, dtype=np.float64)
    targets = np.linspace(0.05, 0.22, 9) if targets_m is None else np.asarray(targets_m, dtype=np.float64)
    s, t = np.meshgrid(starts, targets, indexing="ij")
    values = {"apex_m": s.ravel(), "apex_change_m": np.zeros(s.size), "target_apex_m": t.ravel()}
    unknown = [name for name in network.inputs if name not in RELEASE_INPUTS]
    if unknown:
        raise ValueError(f"closed_loop_error: the inputs {unknown} are not known at a release")
    u = network.predict(values)
    lo, hi = control_limits(params, network.control_variable)
    inside = (u > lo) & (u < hi)
    runs = simulate_many(
        [params] * s.size,
        hops=1,
        control=np.clip(u, lo, hi)[:, None],
        control_variable=network.control_variable,
        initial_foot_height_m=s.ravel().tolist(),
        threads=threads,
    )
    reached = np.array([r.hops["apex_foot_height_m"][0] if r.hops["hop"].size else np.nan for r in runs])
    error = np.where(inside, reached - t.ravel(), np.nan).reshape(s.shape)
    return ClosedLoopError(starts_m=starts, targets_m=targets, error_m=error)
