"""A live plot of the apex heights of a running control loop: a window, a PNG rewritten each hop, or both."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..plot import output_path


class LiveApexPlot:
    """Call it with each hop record (the `on_hop` of `run_control`): the measured apex and the
    set-point so far are redrawn in a window (`window=True`, needs an interactive matplotlib
    backend and a display) and/or rewritten to `png` after every hop, for watching a headless run
    (an image viewer that reloads the file)."""

    def __init__(self, png: str | Path | None = None, *, window: bool = False, title: str = "") -> None:
        import matplotlib

        if not window:
            matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        if window and not _interactive(matplotlib.get_backend()):
            raise RuntimeError(
                f"no display for a live window (matplotlib backend {matplotlib.get_backend()!r}); "
                "set MPLBACKEND (e.g. TkAgg) or use --plot PNG"
            )
        self.png = None if png is None else output_path(png)
        self.window = window
        self._plt = plt
        self.fig, self.ax = plt.subplots(figsize=(7, 4))
        (self.measured,) = self.ax.plot([], [], "o-", label="measured apex")
        (self.setpoint,) = self.ax.step([], [], "k--", where="mid", label="set-point")
        self.ax.set(xlabel="hop", ylabel="foot elevation at apex (m)", title=title or "apex heights (live)")
        self.ax.grid(alpha=0.3)
        self.ax.legend(loc="lower right")
        self.hops: list[float] = []
        self.heights: list[float] = []
        self.setpoints: list[float] = []
        if window:
            plt.ion()
            plt.show(block=False)

    def __call__(self, record: dict[str, Any]) -> None:
        self.hops.append(float(record.get("index", len(self.hops))))  # numbered from 0, as the tables
        self.heights.append(float(record.get("measured_apex_m", np.nan)))
        self.setpoints.append(float(record.get("setpoint_m", np.nan)))
        self.measured.set_data(self.hops, self.heights)
        self.setpoint.set_data(self.hops, self.setpoints)
        self.ax.relim()
        self.ax.autoscale_view()
        if self.png is not None:
            self.fig.savefig(self.png, dpi=100)
        if self.window:
            self.fig.canvas.draw_idle()
            self._plt.pause(0.001)

    def close(self) -> None:
        self._plt.close(self.fig)


def _interactive(backend: str) -> bool:
    return backend.lower() not in {
        "agg",
        "pdf",
        "ps",
        "svg",
        "cairo",
        "template",
        "module://matplotlib_inline.backend_inline",
    }
