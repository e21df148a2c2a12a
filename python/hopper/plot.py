"""Figures of a run: the trajectory over time and the apex heights per hop (matplotlib, PNG)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .simulate import SimulationResult

VALVE_NAMES = {0: "closed", 1: "supply", 2: "exhaust"}


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def trajectory(result: SimulationResult, path: str | Path | None = None, title: str = "") -> Any:
    """Heights, stroke, pressure and valve state over time (needs `record=True`); saved to
    `path` as PNG if given. Returns the matplotlib figure."""
    if result.trajectory is None:
        raise ValueError("the result has no trajectory: simulate with record=True")
    plt = _pyplot()
    tr = result.trajectory
    t = tr["time_s"]
    fig, axes = plt.subplots(4, 1, figsize=(9, 9), sharex=True, height_ratios=[3, 2, 2, 1])
    ax = axes[0]
    ax.plot(t, tr["foot_height_m"], label="foot")
    ax.plot(t, tr["body_height_m"], label="body centre of mass")
    apex_t = result.hops["apex_time_s"]
    ax.plot(apex_t, result.hops["apex_foot_height_m"], "v", color="C0", ms=5, label="apex (foot)")
    ax.axhline(0.0, color="0.3", lw=0.8)
    ax.set_ylabel("height [m]")
    ax.legend(loc="upper right", fontsize=8)
    axes[1].plot(t, tr["stroke_m"] * 100.0, color="C2")
    axes[1].set_ylabel("stroke [cm]")
    axes[2].plot(t, tr["pressure_pa"] / 1e3, color="C3")
    axes[2].set_ylabel("pressure [kPa abs]")
    axes[3].step(t, tr["valve"], where="post", color="C4")
    axes[3].set_yticks(list(VALVE_NAMES), list(VALVE_NAMES.values()))
    axes[3].set_ylabel("valve")
    axes[3].set_xlabel("time [s]")
    for a in axes:
        a.grid(alpha=0.3)
    fig.suptitle(title or f"hopper run: {result.n_hops} hops, timing {result.timing}")
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig


def apex_heights(
    result: SimulationResult,
    path: str | Path | None = None,
    setpoint_m: float | np.ndarray | None = None,
    title: str = "",
) -> Any:
    """Foot apex height per hop, with the set-point if given; saved to `path` as PNG if given."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    hops = result.hops["hop"] + 1
    ax.plot(hops, result.hops["apex_foot_height_m"], "o-", label="apex foot height")
    if setpoint_m is not None:
        ax.plot(hops, np.broadcast_to(setpoint_m, hops.shape), "k--", label="set-point")
    ax.set_xlabel("hop")
    ax.set_ylabel("foot elevation at apex [m]")
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title(title or "apex height per hop")
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig


def map2d(result: Any, path: str | Path | None = None, title: str = "") -> Any:
    """A steady-apex map from `hopper.analysis` (actuator sizing, timing) as contour lines."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 5))
    x, y, z = result.x, result.y, result.apex_m
    mesh = ax.pcolormesh(y, x, z, shading="nearest", cmap="viridis")
    contours = ax.contour(y, x, z, colors="w", linewidths=0.8)
    ax.clabel(contours, fmt="%.2f", fontsize=8)
    fig.colorbar(mesh, ax=ax, label="steady apex foot height [m]")
    ax.set(xlabel=result.y_name, ylabel=result.x_name, title=title or "steady apex height")
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig


def sensitivity(result: Any, path: str | Path | None = None, top: int = 15) -> Any:
    """Elasticities of the apex height per parameter, largest first (`hopper.analysis.sensitivity`)."""
    plt = _pyplot()
    names, e = result.names[:top][::-1], result.elasticities[:top][::-1]
    fig, ax = plt.subplots(figsize=(7, 0.35 * len(names) + 1.2))
    ax.barh(names, e, color=["C3" if v < 0 else "C0" for v in e])
    ax.axvline(0, color="k", lw=0.8)
    ax.set(
        xlabel="elasticity d ln H / d ln p", title=f"what moves the apex height (H = {result.apex_m:.3f} m)"
    )
    ax.grid(alpha=0.3, axis="x")
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
    return fig
