"""Figure of a fit: measured versus simulated stroke and body height per log (PNG)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from ..plot import _legend_right, _pyplot, _save, output_path
from .fit import Identification


def fit_response(result: Identification, path: str | Path | None = None, title: str = "") -> Any:
    """Measured (grey) versus simulated stroke and IR body height of every log, at the start
    values (dotted) and fitted (coloured), the stroke error over time and the valve, the
    restart instants marked; saved to `path` as PNG if given. Returns the matplotlib figure.

    The legends stand to the right of the last log's panels, clear of the data. `path` is
    written exactly as given (format from its extension); a folder, a path without an extension
    or with one matplotlib does not write, or one in a missing folder is a `ParameterError`
    naming `plot`, raised before the figure is drawn."""
    out = output_path(path) if path is not None else None
    plt = _pyplot()
    n = len(result.logs)
    fig, axes = plt.subplots(
        4, n, figsize=(7 * n + 3, 10), sharex="col", squeeze=False, height_ratios=[3, 3, 2, 1]
    )
    for k, log in enumerate(result.logs):
        t = log.t_s
        fit, start = result.responses[k], result.start_responses[k]
        ax_s, ax_b, ax_r, ax_v = axes[0, k], axes[1, k], axes[2, k], axes[3, k]
        ax_s.plot(t, log.stroke_m * 100, ".", color="0.55", ms=2, label="measured (encoder)")
        ax_s.plot(t, start.stroke_m * 100, ":", color="C1", lw=1, label="start")
        ax_s.plot(t, fit.stroke_m * 100, color="C0", lw=1, label="fitted")
        ax_s.set_ylabel("stroke [cm]")
        ax_s.set_title(Path(log.source).name if log.source else f"log {k}", fontsize=10)
        ax_b.plot(t, log.body_height_m, ".", color="0.55", ms=2, label="measured (IR)")
        ax_b.plot(t, start.body_height_m, ":", color="C1", lw=1, label="start")
        ax_b.plot(t, fit.body_height_m, color="C3", lw=1, label="fitted")
        ax_b.set_ylabel("body height [m]")
        ax_r.plot(t, (start.stroke_m - log.stroke_m) * 1e3, ":", color="C1", lw=0.8, label="start")
        ax_r.plot(t, (fit.stroke_m - log.stroke_m) * 1e3, color="C0", lw=0.8, label="fitted")
        ax_r.set_ylabel("stroke error [mm]")
        error = (fit.stroke_m - log.stroke_m)[np.isfinite(fit.stroke_m - log.stroke_m)]
        # NaN where the replay failed: no limits from it.
        fitted_rms = float(np.sqrt(np.mean(error**2))) * 1e3 if error.size else math.nan
        limit = max(5 * fitted_rms, 0.5) if math.isfinite(fitted_rms) else 0.5
        ax_r.set_ylim(-limit, limit)
        ax_r.set_title(f"stroke error, fitted rms {fitted_rms:.3f} mm", fontsize=8, loc="right")
        ax_v.step(t, log.valve, where="post", color="C4")
        ax_v.set_yticks([0, 1, 2], ["closed", "supply", "exhaust"])
        ax_v.set_xlabel("time [s]")
        restarts = result.restart_times[k] if k < len(result.restart_times) else np.zeros(0)
        for a in (ax_s, ax_b, ax_r, ax_v):
            a.grid(alpha=0.3)
            for tr in restarts:
                a.axvline(tr, color="0.8", lw=0.6, zorder=0)
    for row in range(3):  # the same series in every column: one legend per row, outside
        _legend_right(axes[row, -1], markerscale=4)
    fitted = ", ".join(
        f"{name} {v:.4g}{'' if ok else ' (?)'}"
        for name, v, ok in zip(result.free, result.values, result.identifiable, strict=True)
    )
    fig.suptitle(title or f"hopper identify: {fitted}", fontsize=9)
    fig.tight_layout()
    if out is not None:
        _save(fig, out)
    return fig
