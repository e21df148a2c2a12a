"""Tutorial: a Monte-Carlo sweep in five steps (run it: `python examples/tutorial_sweep.py`).

1. Describe the sweep: a preset, a grid, random parameters, controls, hops per run, a seed.
2. Run it into a Parquet dataset (rayon in Rust, resumable; `scheduler=` for a Dask cluster).
3. Read the rows back (one row per hop, the run's sampled parameters alongside).
4. Reduce: the steady apex height per run.
5. Plot it and save a PNG.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from hopper import sweep

out = Path("tutorial-sweep")
shutil.rmtree(out, ignore_errors=True)

# 1. 4 supply pressures x 3 pressurisation strokes x 50 robots with +-10 % body mass: 600 runs.
spec = {
    "base": "default",
    "hops": 15,
    "seed": 1,
    "controls": [0.12, 0.13, 0.14],
    "samples": 50,
    "chunk_runs": 200,
    "grid": {"supply_pressure_pa": [2.0e5, 2.3e5, 2.6e5, 2.9e5]},
    "random": {"body_mass_kg": {"dist": "relative", "width": 0.1}},
}

# 2. Run (Ctrl-C keeps the finished chunks; run again with resume=True to finish).
report = sweep.run_sweep(spec, out, quiet=True)
print(f"{report.hops_written} hops in {report.seconds:.1f} s")

# 3. Read the rows.
table = sweep.read(out)
run = table.column("run").to_numpy()
apex = table.column("apex_foot_height_m").to_numpy()
supply = table.column("supply_pressure_pa").to_numpy()
control = table.column("run_control").to_numpy()

# 4. The steady apex of each run: the mean of its last 5 hops.
runs = np.unique(run)
steady = np.array([apex[run == r][-5:].mean() for r in runs])
first = np.searchsorted(run, runs)
for p in np.unique(supply):
    for u in np.unique(control):
        sel = (supply[first] == p) & (control[first] == u)
        mean, std = steady[sel].mean(), steady[sel].std()
        print(f"supply {p / 1e5:.1f} bar, stroke {u:.2f} m: apex {mean:.3f} +- {std:.3f} m")

# 5. Plot.
import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

fig, ax = plt.subplots(figsize=(6, 4))
for u in np.unique(control):
    sel = control[first] == u
    ax.scatter(supply[first][sel] / 1e5, steady[sel], s=8, label=f"stroke {u:.2f} m")
ax.set(xlabel="supply pressure [bar]", ylabel="steady apex foot height [m]", title="Actuator sizing")
ax.legend()
fig.savefig(out / "sizing.png", dpi=120, bbox_inches="tight")
print(f"plot saved to {out / 'sizing.png'}")
