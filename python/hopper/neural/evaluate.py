"""How well a net controls the simulator: the apex reached with its control, over the reachable range."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import _core
from .._checks import MAX_THREADS, integer, real_vector
from .._checks import params as checked_params
from ..batch import simulate_many
from ..control import control_limits
from ..errors import ParameterError
from .network import Network

#: The inputs known when a robot is released at an apex: the rest of the history is not.
RELEASE_INPUTS = frozenset({"apex_m", "apex_change_m", "target_apex_m"})
#: The inputs `closed_loop_error` can give a net: those of a robot that has held its start apex.
HOLD_INPUTS = RELEASE_INPUTS | {"previous_apex_m", "previous_control"}


def _hold_and_reach(
    params: _core.Params, heights_m: np.ndarray, control_variable: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """From the one-hop map over 201 controls within the limits: the control that keeps each
    apex height (the first crossing with the diagonal, interpolated; NaN where none does) and the
    lowest and highest apex one hop reaches from it."""
    from ..analysis import one_hop_map

    lo, hi = control_limits(params, control_variable)
    controls = np.linspace(lo, hi, 201)
    hop_map = one_hop_map(params, heights_m, controls, control_variable)
    hold = np.full(len(heights_m), np.nan)
    for i, h in enumerate(hop_map.heights_m):
        g = hop_map.next_m[i] - h
        cross = np.nonzero(np.isfinite(g[:-1]) & np.isfinite(g[1:]) & (np.sign(g[:-1]) != np.sign(g[1:])))[0]
        if cross.size:
            j = cross[0]
            hold[i] = controls[j] - g[j] * (controls[j + 1] - controls[j]) / (g[j + 1] - g[j])
    return hold, np.nanmin(hop_map.next_m, axis=1), np.nanmax(hop_map.next_m, axis=1)


@dataclass(frozen=True)
class ClosedLoopError:
    """One hop from each start apex to each target with the net's control: the reached apex
    minus the target (m), NaN where the target is out of one hop's reach from the start (and,
    for a net that reads the last hop, where no control holds the start)."""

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


def _heights(name: str, values: np.ndarray | None) -> np.ndarray:
    """Apex heights (m): nine from 0.05 to 0.22 m when None, else a non-empty 1-D array of finite
    real heights >= 0 (not bools)."""
    if values is None:
        return np.linspace(0.05, 0.22, 9)
    heights = real_vector(name, values, min_len=1, finite=True)
    if np.any(heights < 0.0):
        raise ParameterError(f"{name} must be heights >= 0 m, got {values!r:.80}", name)
    return heights


def closed_loop_error(
    network: Network,
    params: _core.Params,
    starts_m: np.ndarray | None = None,
    targets_m: np.ndarray | None = None,
    threads: int = 0,
) -> ClosedLoopError:
    """Applies the net's control for each (start apex, target) pair in the simulator, the robot
    released from the start apex (the state at an apex: leg at full stroke, chamber exhausted),
    and measures the reached apex. The net sees a robot that has held the start apex: apex
    change 0 and, for a net that reads the last hop, previous apex = start and previous control
    = the control that holds it (from the one-hop map). The error is NaN for a target out of one
    hop's reach from its start (per the one-hop map at 201 controls) and for a start no control
    holds. `starts_m` and `targets_m` are 1-D arrays of finite heights >= 0 (default: nine from
    0.05 to 0.22 m); a bad argument is a `ParameterError` naming it."""
    if not isinstance(network, Network):
        raise ParameterError(f"network must be a hopper.neural.Network, got {network!r:.80}", "network")
    checked_params(params)
    starts = _heights("starts_m", starts_m)
    targets = _heights("targets_m", targets_m)
    threads = integer("threads", threads, 0, MAX_THREADS)
    unknown = [name for name in network.inputs if name not in HOLD_INPUTS]
    if unknown:
        raise ParameterError(f"closed_loop_error: the inputs {unknown} are not known at a release", "network")
    s, t = np.meshgrid(starts, targets, indexing="ij")
    values = {"apex_m": s.ravel(), "apex_change_m": np.zeros(s.size), "target_apex_m": t.ravel()}
    hold, lowest, highest = _hold_and_reach(params, starts, network.control_variable)
    inside = ((t >= lowest[:, None]) & (t <= highest[:, None])).ravel()
    if not set(network.inputs) <= RELEASE_INPUTS:
        inside &= np.repeat(np.isfinite(hold), targets.size)
        values["previous_apex_m"] = s.ravel()
        values["previous_control"] = np.repeat(np.nan_to_num(hold), targets.size)
    u = network.predict(values)
    lo, hi = control_limits(params, network.control_variable)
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
