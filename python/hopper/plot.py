"""Figures of a run: the trajectory over time and the apex heights per hop (matplotlib, PNG)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from ._checks import real_array, writable_folder
from .errors import ParameterError
from .simulate import SimulationResult

VALVE_NAMES = {0: "closed", 1: "supply", 2: "exhaust"}

#: The x-axis label of every per-hop figure: hops are numbered from 0, as in the hop tables.
HOP_LABEL = "hop (numbered from 0, as in the hop table)"


def _pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _formats() -> list[str]:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    return sorted(FigureCanvasAgg.get_supported_filetypes())


def output_path(path: str | Path, name: str = "plot") -> Path:
    """`path` as a Path a figure can be written to exactly as given, checked before any work:
    not an existing folder, in an existing folder, with a suffix naming a format matplotlib
    writes (`.png`, `.pdf`, `.svg`...). Else a `ParameterError` naming the path and `name`;
    matplotlib itself would silently append `.png` to a path without a suffix. A file or
    folder this process may not write is a `ParameterError` too."""
    if not isinstance(path, (str, Path)):
        raise ParameterError(f"{name}: the path must be a str or a Path, got {path!r}", name)
    p = Path(path)
    formats = _formats()
    if str(path) == "" or p.is_dir():
        raise ParameterError(
            f"{name}: {str(path) or '(empty)'} is a folder, not a file: give a file name such as "
            f"{p / 'plot.png'}",
            name,
        )
    if not p.suffix:
        raise ParameterError(
            f"{name}: {p} has no file extension: give one matplotlib writes, e.g. {p}.png",
            name,
        )
    if p.suffix[1:].lower() not in formats:
        raise ParameterError(
            f"{name}: {p} has the extension {p.suffix!r}, which matplotlib does not write; use one of "
            f"{', '.join('.' + f for f in formats)}",
            name,
        )
    if not p.parent.is_dir():
        raise ParameterError(f"{name}: the folder of {p} ({p.parent}) does not exist", name)
    if p.exists() and not os.access(p, os.W_OK):
        raise ParameterError(f"{name}: {p} cannot be written (no permission)", name)
    writable_folder(p.parent, name)
    return p


def _save(fig: Any, path: Path, dpi: int = 110) -> Path:
    """Writes `fig` to `path` (checked by `output_path`) exactly as named; returns the path."""
    fig.savefig(path, dpi=dpi, format=path.suffix[1:].lower())
    return path


def _result(value: Any, kind: type | str, what: str) -> Any:
    """`value` if it is the result a plot draws (a class, or a class name from hopper.analysis,
    imported lazily), else a `ParameterError` naming `result`."""
    ok = isinstance(value, kind) if isinstance(kind, type) else type(value).__name__ == kind
    if not ok:
        raise ParameterError(f"result must be {what}, got {value!r}", "result")
    return value


def _status_note(n_hops: int, status: str) -> str:
    """'' for a completed run with hops, else what went wrong, for a figure's title."""
    if n_hops == 0:
        return f"no hop finished (status: {status})"
    if status in ("completed", "ok"):
        return ""
    after = f"after {n_hops} hop{'s' if n_hops != 1 else ''}"
    return f"{status} ({after})" if ":" in status else f"{status} {after}"


def _no_hops(ax: Any, note: str) -> None:
    """An apex axes without a hop: the note, centred, instead of meaningless ticks."""
    ax.text(0.5, 0.5, note, transform=ax.transAxes, ha="center", va="center", fontsize=12, color="C3")
    ax.set_xticks([])
    ax.set_yticks([])


def _hop_axis(ax: Any) -> None:
    """Integer hop ticks, numbered as in the tables."""
    from matplotlib.ticker import MaxNLocator

    ax.xaxis.set_major_locator(MaxNLocator(integer=True, min_n_ticks=1))
    ax.set_xlabel(HOP_LABEL)


def _setpoint_stairs(ax: Any, hops: np.ndarray, setpoint_m: np.ndarray, **style: Any) -> None:
    """The set-point as a horizontal segment over each hop (+-0.5): visible for a single hop too,
    where a line through one point is not. Nothing for a run without a finite set-point."""
    sp = np.asarray(setpoint_m, dtype=np.float64)
    if hops.size == 0 or not np.isfinite(sp).any():
        return
    edges = np.append(hops - 0.5, hops[-1] + 0.5).astype(np.float64)
    style = {"color": "k", "ls": "--", "lw": 1.2, "label": "set-point", **style}
    ax.stairs(sp, edges, baseline=None, **style)


def _legend_above(ax: Any, ncol: int = 3, **kwargs: Any) -> Any:
    """A frameless legend in one row above the axes, where it covers no data."""
    return ax.legend(
        loc="lower center", bbox_to_anchor=(0.5, 1.0), ncol=ncol, frameon=False, fontsize=8, **kwargs
    )


def _legend_right(ax: Any, **kwargs: Any) -> Any:
    """A legend to the right of the axes, where it covers no data."""
    return ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, **kwargs)


def trajectory(result: SimulationResult, path: str | Path | None = None, title: str = "") -> Any:
    """Heights, stroke, pressure and valve state over time (needs `record=True`); saved to
    `path` as PNG if given. Returns the matplotlib figure.

    `path` is written exactly as given, its format from the extension (`.png`, `.pdf`,
    `.svg`...); a path that is a folder, has no extension or one matplotlib does not write, or
    lies in a missing folder is a `ParameterError` naming `plot`, raised before any drawing. A
    run that stalled or finished no hop says so in the title."""
    _result(result, SimulationResult, "a hopper.simulate result")
    out = output_path(path) if path is not None else None
    if result.trajectory is None:
        raise ParameterError("result has no trajectory: simulate with record=True", "result")
    plt = _pyplot()
    tr = result.trajectory
    t = tr["time_s"]
    fig, axes = plt.subplots(4, 1, figsize=(9, 9), sharex=True, height_ratios=[3, 2, 2, 1])
    ax = axes[0]
    ax.plot(t, tr["foot_height_m"], label="foot")
    ax.plot(t, tr["body_height_m"], label="body centre of mass")
    if result.n_hops:
        apex_t = result.hops["apex_time_s"]
        ax.plot(apex_t, result.hops["apex_foot_height_m"], "v", color="C0", ms=5, label="apex (foot)")
    ax.axhline(0.0, color="0.3", lw=0.8)
    ax.set_ylabel("height [m]")
    _legend_above(ax)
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
    note = _status_note(result.n_hops, result.status)
    heading = title or f"hopper run: {result.n_hops} hops, timing {result.timing}"
    fig.suptitle(f"{heading}\n{note}" if note else heading)
    fig.tight_layout()
    if out is not None:
        _save(fig, out)
    return fig


def apex_heights(
    result: SimulationResult,
    path: str | Path | None = None,
    setpoint_m: float | np.ndarray | None = None,
    title: str = "",
) -> Any:
    """Foot apex height per hop, with the set-point if given; saved to `path` as PNG if given.

    Hops are numbered from 0, as in `SimulationResult.table()`; the set-point is drawn as a
    segment over each hop, so that it shows for a single hop too; a run without a hop shows a
    note instead of empty axes. `path` is checked and written as in `trajectory`."""
    _result(result, SimulationResult, "a hopper.simulate result")
    out = output_path(path) if path is not None else None
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    hops = np.asarray(result.hops["hop"], dtype=np.float64)
    note = _status_note(result.n_hops, result.status)
    ax.set_ylabel("foot elevation at apex [m]")
    if result.n_hops == 0:
        _no_hops(ax, note)
        ax.set_xlabel(HOP_LABEL)
    else:
        ax.plot(hops, result.hops["apex_foot_height_m"], "o-", label="apex foot height")
        if setpoint_m is not None:
            _setpoint_stairs(ax, hops, _setpoints(setpoint_m, hops.size))
        _hop_axis(ax)
        ax.set_xlim(hops[0] - 0.6, hops[-1] + 0.6)
        ax.grid(alpha=0.3)
        _legend_right(ax)
    heading = title or "apex height per hop"
    ax.set_title(f"{heading}: {note}" if note and result.n_hops else heading)
    fig.tight_layout()
    if out is not None:
        _save(fig, out)
    return fig


def _setpoints(value: Any, n_hops: int) -> np.ndarray:
    """The set-point of each hop: one height or one per hop (NaN: none), else a `ParameterError`
    naming `setpoint_m`."""
    heights = real_array("setpoint_m", value)
    if heights.ndim > 1 or heights.size not in (1, n_hops):
        raise ParameterError(
            f"setpoint_m must be one height or one per hop ({n_hops}), got shape {heights.shape}",
            "setpoint_m",
        )
    return np.broadcast_to(heights.reshape(-1), (n_hops,))


def map2d(result: Any, path: str | Path | None = None, title: str = "") -> Any:
    """A steady-apex map from `hopper.analysis` (actuator sizing, timing) as contour lines.

    The axes show `Map2D.axis` labels with units, the values scaled for display (kPa, cm, ms);
    cells where the robot stalled are left blank. `path` is checked and written as in
    `trajectory`."""
    _result(result, "Map2D", "a hopper.analysis map (actuator_sizing, timing_map)")
    out = output_path(path) if path is not None else None
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(7, 5))
    (x_label, x), (y_label, y) = _map_axis(result, "x"), _map_axis(result, "y")
    z = result.apex_m
    mesh = ax.pcolormesh(y, x, z, shading="nearest", cmap="viridis")
    if np.isfinite(z).sum() >= 4 and np.nanmax(z) > np.nanmin(z):
        contours = ax.contour(y, x, z, colors="w", linewidths=0.8)
        ax.clabel(contours, fmt="%.2f", fontsize=8)
    stalled = " (blank: stalled)" if not np.isfinite(z).all() else ""
    if np.isfinite(z).any():
        fig.colorbar(mesh, ax=ax, label=f"steady apex foot height [m]{stalled}")
    else:
        ax.text(0.5, 0.5, "the robot stalls everywhere on this grid", transform=ax.transAxes, ha="center")
    ax.set(xlabel=y_label, ylabel=x_label, title=title or "steady apex height")
    fig.tight_layout()
    if out is not None:
        _save(fig, out)
    return fig


def _map_axis(result: Any, which: str) -> tuple[str, np.ndarray]:
    """Label and display values of a map's axis: `Map2D.axis` where the map has it, else its name."""
    if hasattr(result, "axis"):
        label, values = result.axis(which)
        return str(label), np.asarray(values, dtype=np.float64)
    return str(getattr(result, f"{which}_name")), np.asarray(getattr(result, which), dtype=np.float64)


def sensitivity(result: Any, path: str | Path | None = None, top: int = 15) -> Any:
    """Elasticities of the apex height per parameter, largest first (`hopper.analysis.sensitivity`).

    `path` is checked and written as in `trajectory`."""
    _result(result, "Sensitivity", "a hopper.analysis.sensitivity result")
    if isinstance(top, bool) or not isinstance(top, int) or top < 1:
        raise ParameterError(f"top must be an integer >= 1, got {top!r}", "top")
    out = output_path(path) if path is not None else None
    plt = _pyplot()
    names, e = result.names[:top][::-1], result.elasticities[:top][::-1]
    fig, ax = plt.subplots(figsize=(7, 0.35 * len(names) + 1.2))
    ax.barh(names, e, color=["C3" if v < 0 else "C0" for v in e])
    ax.axvline(0, color="k", lw=0.8)
    shown = f"\nthe {len(names)} largest of {len(result.names)}" if len(names) < len(result.names) else ""
    ax.set(
        xlabel="elasticity d ln H / d ln p",
        title=f"what moves the apex height (H = {result.apex_m:.3f} m){shown}",
    )
    ax.grid(alpha=0.3, axis="x")
    fig.tight_layout()
    if out is not None:
        _save(fig, out)
    return fig
