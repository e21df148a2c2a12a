"""`hopper reproduce`: the paper's experiments in simulation, as PNG figures and a Markdown report."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from . import _core, analysis
from ._checks import integer
from .batch import simulate_many
from .control import DEFAULT_BAND, PD, PID, RLS, InverseMapPD, NeuroPD, step_responses
from .errors import ParameterError
from .plot import _hop_axis, _legend_right, _pyplot, _setpoint_stairs, output_path
from .plot import _save as _write
from .simulate import SimulationResult, simulate

#: Set-point steps of the Fig 7 experiment (hop, foot elevation m): seven changes on the fly.
FIG7_SCHEDULE = [(0, 0.12), (8, 0.18), (16, 0.15), (24, 0.20), (32, 0.10), (40, 0.17), (48, 0.13)]


#: The most runs the Monte-Carlo stages take (as the CLI's counts).
MAX_RUNS = 10**9


def _out_dir(out: Any) -> Path:
    """`out` (a folder for the figures: a str or an os.PathLike) as a Path, else a `ParameterError`."""
    if isinstance(out, os.PathLike):
        out = os.fspath(out)
    if not isinstance(out, str) or out == "":
        raise ParameterError(f"out must be a folder path (a str or an os.PathLike), got {out!r:.80}", "out")
    return Path(out)


def _runs(runs: Any) -> int:
    return integer("runs", runs, 1, MAX_RUNS)


def _seed(seed: Any) -> int:
    return integer("seed", seed, 0)


def _hop_map(hop_map: Any) -> analysis.OneHopMap:
    if not isinstance(hop_map, analysis.OneHopMap):
        message = f"hop_map must be a hopper.analysis.OneHopMap (see duty_map), got {hop_map!r:.80}"
        raise ParameterError(message, "hop_map")
    return hop_map


def _zn(zn: Any) -> analysis.ZieglerNichols:
    if not isinstance(zn, analysis.ZieglerNichols):
        message = f"zn must be a hopper.analysis.ZieglerNichols (see stroke_tuning), got {zn!r:.80}"
        raise ParameterError(message, "zn")
    return zn


def _settle(res: SimulationResult) -> int | None:
    return step_responses(res.hops).hops_to_settle[0]


def _fmt(n: int | float | None) -> str:
    if n is None or (isinstance(n, float) and not np.isfinite(n)):
        return "not settled"
    return f"{n:.0f}"


def _save(fig: Any, ax: Any, path: Path) -> None:
    """The common finish of a report figure: grid, legend beside the axes (clear of the data),
    layout, PNG; the figure is closed."""
    out = output_path(path)
    ax.grid(alpha=0.3)
    _legend_right(ax)
    fig.tight_layout()
    _finish(fig, out)


def _finish(fig: Any, path: Path) -> None:
    try:
        _write(fig, path)
    finally:
        _pyplot().close(fig)


def _grouped_hist(ax: Any, series: dict[str, np.ndarray], bins: np.ndarray) -> None:
    """Counts per bin of each series as bars side by side within the bin, so that equal counts
    of two series show as two bars rather than one line hiding the other."""
    width = 0.84 / max(len(series), 1) * float(np.min(np.diff(bins)))
    centres = (bins[:-1] + bins[1:]) / 2
    for i, (label, values) in enumerate(series.items()):
        counts, _ = np.histogram(values, bins=bins)
        offset = (i - (len(series) - 1) / 2) * width
        ax.bar(centres + offset, counts, width=width, color=f"C{i}", label=label)


def duty_map(params: _core.Params) -> analysis.OneHopMap:
    """The one-hop map on the duty cycle that Figs 3 and 7 share."""
    return analysis.one_hop_map(params, np.linspace(0, 0.3, 16), np.linspace(0, 1, 21), "duty")


def _apex_axes(ax: Any, res: SimulationResult, label: str, style: str = "o-") -> None:
    """One run's apex heights against the hop, numbered from 0 as in the hop tables."""
    ax.plot(res.hops["hop"], res.hops["apex_foot_height_m"], style, ms=4, label=label)
    _hop_axis(ax)


def fig3_pid(params: _core.Params, out: Path, hop_map: analysis.OneHopMap) -> dict[str, Any]:
    """PID on the PWM duty cycle to 0.2 m (Fig 3), with stroke-based pressurisation, and the
    same PID with the paper's touchdown timing."""
    out, hop_map = _out_dir(out), _hop_map(hop_map)
    law = PID(setpoint=0.2, kp=3.0, ki=2.0, initial=0.8)
    stroke = simulate(params, hops=20, control=law, control_variable="duty")
    # From the standing start the touchdown timing needs full duty to leave the ground at all.
    touchdown = simulate(
        params, hops=20, control=PID(setpoint=0.2, kp=3.0, ki=2.0, initial=1.0), timing="touchdown"
    )
    bound = analysis.fewest_hops(hop_map, 0.0, 0.2)
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(9.5, 4))
    _apex_axes(ax, stroke, "PID on duty, stroke-based pressurisation")
    _apex_axes(ax, touchdown, "PID on duty, pressurised at touchdown", "s--")
    ax.axhline(0.2, color="k", ls=":", label="set-point 0.2 m")
    ax.set(ylabel="foot elevation at apex [m]", title="Fig 3: PID on the PWM duty cycle")
    _save(fig, ax, out / "fig3_pid_duty.png")
    return {
        "settle_stroke": _settle(stroke),
        "settle_touchdown": _settle(touchdown),
        "touchdown_last_m": float(touchdown.hops["apex_foot_height_m"][-1]),
        "touchdown_duty": float(touchdown.hops["control"][-1]),
        "bound": bound,
        "overshoot_m": float(stroke.hops["apex_foot_height_m"].max() - 0.2),
    }


def _stroke_reversals(res: SimulationResult, phase: str = "hop") -> float:
    """Reversals of the stroke's direction per hop (from the second hop on), counted in the
    stance (touchdown to lift-off), the flight after it (lift-off to apex) or both ("hop")."""
    tr = res.trajectory
    assert tr is not None
    t, x = tr["time_s"], tr["stroke_m"]
    start, end = {
        "hop": ("touchdown_time_s", "apex_time_s"),
        "stance": ("touchdown_time_s", "liftoff_time_s"),
        "flight": ("liftoff_time_s", "apex_time_s"),
    }[phase]
    counts = []
    for i in range(1, res.n_hops):
        inside = (t >= res.hops[start][i]) & (t <= res.hops[end][i])
        v = np.diff(x[inside]) / np.maximum(np.diff(t[inside]), 1e-12)
        s = np.sign(v[np.abs(v) > 1e-3])
        counts.append(np.count_nonzero(np.diff(s) != 0))
    return float(np.mean(counts)) if counts else float("nan")


#: Robots on which Fig 4's comparison is repeated: is the finding an accident of one parameter set?
FIG4_VARIATIONS: tuple[tuple[str, dict[str, float]], ...] = (
    ("the preset", {}),
    ("ground damping / 4", {"ground_damping_n_s_m": 1 / 4}),
    ("ground stiffness x 4", {"ground_stiffness_n_m": 4.0}),
    ("end-stop damping / 4", {"stop_damping_n_s_m": 1 / 4}),
    ("end-stop stiffness / 10", {"stop_stiffness_n_m": 0.1}),
    ("friction x 2.5", {"static_friction_n": 2.5, "dynamic_friction_n": 2.5}),
    ("leg mass / 2", {"leg_mass_kg": 0.5}),
    ("valve delay x 2.5", {"valve_delay_s": 2.5}),
    ("supply pressure x 1.4", {"supply_pressure_pa": 1.4}),
)


#: The lowest apex (m) at which a run counts as hopping in Fig 4's comparison.
FIG4_MIN_APEX_M = 0.01


def fig4_variations(params: _core.Params) -> list[dict[str, Any]]:
    """Fig 4's comparison on `params` and on the robots of `FIG4_VARIATIONS` (each factor
    multiplies a field of `params`): stroke reversals per hop in the stance and after lift-off,
    touchdown timing at duty 1 against stroke timing at the pressurisation stroke (of six across
    the actuator's range) whose apex comes closest to touchdown timing's. A timing under which
    a robot makes fewer than 3 hops, or whose last apex is below `FIG4_MIN_APEX_M`, has NaN
    counts and apex there (and NaN `stroke_control_m` when no stroke run hops at all)."""
    rows = []
    for name, factors in FIG4_VARIATIONS:
        robot = params.replace(**{field: getattr(params, field) * f for field, f in factors.items()})
        touchdown = simulate(robot, hops=6, control=1.0, timing="touchdown", record=True)
        target = touchdown.hops["apex_foot_height_m"][-1] if touchdown.n_hops else 0.0
        strokes = [
            (float(c), simulate(robot, hops=6, control=float(c), record=True))
            for c in np.linspace(robot.control_stroke_min_m, robot.control_stroke_max_m, 6)
        ]
        hopping = [(c, r) for c, r in strokes if r.n_hops]
        control, stroke = (
            min(hopping, key=lambda cr: abs(cr[1].hops["apex_foot_height_m"][-1] - target))
            if hopping
            else (float("nan"), strokes[0][1])
        )
        row: dict[str, Any] = {"robot": name, "stroke_control_m": control}
        for timing, res in (("touchdown", touchdown), ("stroke", stroke)):
            apex = float(res.hops["apex_foot_height_m"][-1]) if res.n_hops else float("nan")
            hopped = res.n_hops >= 3 and apex >= FIG4_MIN_APEX_M
            for phase in ("stance", "flight"):
                row[f"{timing}_{phase}"] = _stroke_reversals(res, phase) if hopped else float("nan")
            row[f"{timing}_apex_m"] = apex if hopped else float("nan")
        rows.append(row)
    return rows


def _fig4_tally(rows: list[dict[str, Any]]) -> dict[str, int]:
    """Of `fig4_variations`' robots that hop under both timings (`compared`), how many ring more
    (reversals per hop), as much and less with touchdown timing than with stroke timing."""

    def total(t: str) -> np.ndarray:
        return np.array([r[f"{t}_stance"] + r[f"{t}_flight"] for r in rows], dtype=float)

    touchdown, stroke = total("touchdown"), total("stroke")
    both = np.isfinite(touchdown) & np.isfinite(stroke)
    td, st = touchdown[both], stroke[both]
    return {
        "compared": int(both.sum()),
        "louder": int(np.count_nonzero(td > st)),
        "same": int(np.count_nonzero(td == st)),
        "quieter": int(np.count_nonzero(td < st)),
    }


def _fig4_table(rows: list[dict[str, Any]]) -> str:
    lines = [
        "| robot | touchdown timing: stance / after lift-off (apex) "
        "| stroke timing: stance / after lift-off (apex) |",
        "|---|---|---|",
    ]
    for row in rows:
        cells = [
            f"{row[f'{t}_stance']:.1f} / {row[f'{t}_flight']:.1f} ({row[f'{t}_apex_m']:.3f} m)"
            if np.isfinite(row[f"{t}_apex_m"])
            else "does not hop"
            for t in ("touchdown", "stroke")
        ]
        if np.isfinite(row["stroke_apex_m"]):
            cells[1] += f", at {row['stroke_control_m']:.3f} m"
        lines.append(f"| {row['robot']} | {cells[0]} | {cells[1]} |")
    return "\n".join(lines)


def fig4_vibration(params: _core.Params, out: Path) -> dict[str, Any]:
    """The stroke over a hop with touchdown/lift-off timing and with stroke-based timing (Fig 4).
    The figure shows the fourth hop: a robot (`params`) that makes fewer is a `ParameterError`."""
    out = _out_dir(out)
    touchdown = simulate(params, hops=6, control=1.0, timing="touchdown", record=True)
    stroke = simulate(params, hops=6, control=0.12, record=True)
    for res, name in ((touchdown, "touchdown"), (stroke, "stroke")):
        if res.n_hops < 4 or not np.all(np.isfinite(res.hops["touchdown_time_s"][:4])):
            message = (
                f"params: the robot does not hop enough for Fig 4 (it needs 4 hops with {name} timing, "
                f"made {res.n_hops})"
            )
            raise ParameterError(message, "params")
    plt = _pyplot()
    fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for ax, res, name in (
        (axes[0], touchdown, "touchdown / lift-off timing"),
        (axes[1], stroke, "stroke timing"),
    ):
        tr = res.trajectory
        assert tr is not None
        t0 = res.hops["touchdown_time_s"][3]
        inside = (tr["time_s"] > t0 - 0.02) & (tr["time_s"] < t0 + 0.25)
        ax.plot(tr["time_s"][inside] - t0, tr["stroke_m"][inside] * 100, color="C2")
        ax.set_ylabel("stroke [cm]")
        ax.set_title(name, fontsize=10)
        ax.grid(alpha=0.3)
        twin = ax.twinx()
        twin.plot(tr["time_s"][inside] - t0, tr["pressure_pa"][inside] / 1e3, color="C3", lw=0.8)
        twin.set_ylabel("pressure [kPa]", color="C3")
    axes[1].set_xlabel("time after touchdown [s]")
    fig.suptitle("Fig 4: stroke during a hop")
    fig.tight_layout()
    _finish(fig, output_path(out / "fig4_stroke_vibration.png"))
    return {
        "reversals_touchdown": _stroke_reversals(touchdown),
        "reversals_stroke": _stroke_reversals(stroke),
        "min_stroke_touchdown_cm": float(touchdown.hops["min_stroke_m"][3] * 100),
        "min_stroke_stroke_cm": float(stroke.hops["min_stroke_m"][3] * 100),
    }


def stroke_tuning(params: _core.Params) -> analysis.ZieglerNichols:
    """Ziegler-Nichols gains of the stroke laws, shared by Fig 5 and the Monte-Carlo."""
    return analysis.ziegler_nichols(params, 0.2, 0.14, 0.125)


def fig5_p_vs_pd(params: _core.Params, out: Path, zn: analysis.ZieglerNichols) -> dict[str, Any]:
    """P against PD on the pressurisation stroke, Ziegler-Nichols gains (Fig 5); `zn` is
    `stroke_tuning(params)`."""
    out, zn = _out_dir(out), _zn(zn)
    p_run = simulate(params, hops=30, control=zn.p)
    pd_run = simulate(params, hops=30, control=zn.pd)
    chr_ = analysis.ziegler_nichols(params, 0.2, 0.14, 0.125, rule="chr")
    chr_p = simulate(params, hops=30, control=chr_.p)
    chr_pd = simulate(params, hops=30, control=chr_.pd)
    tail = pd_run.hops["apex_foot_height_m"][-10:]
    hop_map = analysis.one_hop_map(params, np.linspace(0, 0.3, 16), np.linspace(0.12, 0.145, 6))
    bound = analysis.fewest_hops(hop_map, 0.0, 0.2)
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(9, 4))
    _apex_axes(ax, p_run, f"P (kp={zn.p.kp:.2f})")
    _apex_axes(ax, pd_run, f"PD (kp={zn.pd.kp:.2f}, kd={zn.pd.kd:.2f})", "s-")
    ax.axhline(0.2, color="k", ls=":", label="set-point")
    ax.fill_between([-0.5, 29.5], 0.19, 0.21, color="0.9", label="settling band +-1 cm")
    ax.set(ylabel="foot elevation at apex [m]", title="Fig 5: P vs PD on the stroke (Z-N gains)")
    _save(fig, ax, out / "fig5_p_vs_pd.png")
    return {
        "settle_p": _settle(p_run),
        "settle_pd": _settle(pd_run),
        "pd_cycle_cm": float((tail.max() - tail.min()) * 100),
        "settle_chr_p": _settle(chr_p),
        "settle_chr_pd": _settle(chr_pd),
        "bound": bound,
    }


def fig7_setpoint_steps(params: _core.Params, out: Path, hop_map: analysis.OneHopMap) -> dict[str, Any]:
    """Seven set-point steps on the fly on the duty cycle (Fig 7): the Neuro-PD with the shipped
    net, the same with RLS adaptation, the one-hop-map inverse + PD, and PD alone; `hop_map` is
    `duty_map(params)`."""
    out, hop_map = _out_dir(out), _hop_map(hop_map)
    hops = FIG7_SCHEDULE[-1][0] + 8
    runs = {
        "Neuro-PD (shipped net)": simulate(params, hops=hops, control=_neuro_pd(), control_variable="duty"),
        "inverse map + PD": simulate(
            params,
            hops=hops,
            control=InverseMapPD(hop_map, FIG7_SCHEDULE, kp=1.0, kd=0.5, sign=1.0, limits=(0.0, 1.0)),
            control_variable="duty",
        ),
        "PD alone": simulate(params, hops=hops, control=_pd_duty(), control_variable="duty"),
    }
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(11, 4))
    for (name, result), style in zip(runs.items(), ["o-", "^:", "s--"], strict=True):
        _apex_axes(ax, result, name, style)
    first = runs["PD alone"]
    _setpoint_stairs(ax, first.hops["hop"], first.hops["setpoint_m"], ls="-", lw=1)
    ax.set(ylabel="foot elevation at apex [m]", title="Fig 7: seven set-point steps on the fly")
    _save(fig, ax, out / "fig7_setpoint_steps.png")
    return {name: step_responses(r.hops).hops_to_settle for name, r in runs.items()}


def _neuro_pd(adapt: RLS | None = None) -> NeuroPD:
    return NeuroPD(setpoint=FIG7_SCHEDULE, kp=1.0, kd=0.5, initial=0.5, adapt=adapt)


def _pd_duty() -> PD:
    return PD(setpoint=FIG7_SCHEDULE, kp=2.0, kd=2.0, initial=0.5)


def step_monte_carlo(params: _core.Params, out: Path, runs: int, seed: int) -> dict[str, Any]:
    """Hops to settle after each of Fig 7's six set-point changes (the start from rest is left
    out), on `runs` robots with +-10 % on masses, friction, supply pressure and valve delay. A
    step whose set-point lies above what the robot reaches at full duty (less the band) can be
    settled by no controller: it is counted apart, not as a failure of the controllers.
    `runs` is an integer >= 1, `seed` an integer >= 0."""
    out, runs, seed = _out_dir(out), _runs(runs), _seed(seed)
    robots = analysis.perturbed(params, runs, 0.10, seed=seed)
    full = simulate_many(robots, hops=25, control=1.0, control_variable="duty")
    reach = np.array([r.hops["apex_foot_height_m"][-1] if r.hops["hop"].size == 25 else 0.0 for r in full])
    setpoints = [h for _, h in FIG7_SCHEDULE][1:]
    band = DEFAULT_BAND
    reachable = np.array(
        [[sp <= m - max(band.relative * sp, band.absolute_m) for sp in setpoints] for m in reach]
    ).ravel()
    hops = FIG7_SCHEDULE[-1][0] + 8
    controllers = {
        "Neuro-PD (paper)": _neuro_pd(),
        "Neuro-PD + RLS": _neuro_pd(RLS()),
        "net feed-forward + PD": NeuroPD(
            setpoint=FIG7_SCHEDULE, kp=2.0, kd=0.0, initial=0.5, mode="feedforward"
        ),
        "PD": _pd_duty(),
    }
    counts: dict[str, np.ndarray] = {}
    for name, controller in controllers.items():
        results = simulate_many(robots, hops=hops, control=controller, control_variable="duty")
        per_step = []
        for r in results:
            if r.hops["hop"].size < hops:
                per_step.extend([np.nan] * len(setpoints))
                continue
            settled = step_responses(r.hops).hops_to_settle[1:]
            per_step.extend(np.nan if n is None else n for n in settled)
        counts[name] = np.asarray(per_step, dtype=np.float64)[reachable]
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(10, 4))
    bins = np.arange(0.5, 9.5, 1.0)
    _grouped_hist(ax, {name: np.where(np.isfinite(h), h, 8) for name, h in counts.items()}, bins)
    ax.set_xticks(range(1, 9), [*map(str, range(1, 8)), "not\nsettled"])
    ax.set(
        xlabel="hops to settle after a set-point step (not settled: not within the step)",
        ylabel="steps",
        title=f"Fig 7 schedule on {runs} robots +-10 %: the {int(reachable.sum())} reachable steps",
    )
    _save(fig, ax, out / "montecarlo_steps.png")
    return {"counts": counts, "reachable": int(reachable.sum()), "steps": int(reachable.size)}


def _step_table(counts: dict[str, np.ndarray]) -> str:
    lines = ["| controller | median | 95th percentile | settled within the step |", "|---|---|---|---|"]
    for name, h in counts.items():
        filled = np.where(np.isfinite(h), h, np.inf)
        med, p95 = np.percentile(filled, 50), np.percentile(filled, 95)
        lines.append(f"| {name} | {_fmt(med)} | {_fmt(p95)} | {np.isfinite(h).mean():.1%} |")
    return "\n".join(lines)


def monte_carlo(
    params: _core.Params, out: Path, runs: int, seed: int, zn: analysis.ZieglerNichols
) -> analysis.MonteCarloResult:
    """Hops to settle under +-10 % on masses, friction, supply pressure and valve delay; `zn` is
    `stroke_tuning(params)`, `runs` an integer >= 1, `seed` an integer >= 0."""
    out, runs, seed, zn = _out_dir(out), _runs(runs), _seed(seed), _zn(zn)
    controllers = {
        "P, stroke, 0.20 m": (zn.p, None),
        "PD, stroke, 0.20 m": (zn.pd, None),
        "PID, duty, 0.20 m": (PID(setpoint=0.2, kp=3.0, ki=2.0, initial=0.8), "duty"),
        "PID, duty, 0.15 m": (PID(setpoint=0.15, kp=3.0, ki=2.0, initial=0.8), "duty"),
    }
    hops = 30
    mc = analysis.closed_loop_monte_carlo(params, controllers, runs=runs, hops=hops, seed=seed)
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(11, 4))
    # The runs that never settle are a bar of their own, past the last hop: for the stroke laws
    # they are the half of the robots the figure is about.
    unsettled_x = hops + 2
    bins = np.append(np.arange(0.5, hops + 1.5, 1.0), [unsettled_x - 0.5, unsettled_x + 0.5])
    _grouped_hist(
        ax,
        {
            f"{name} ({np.isfinite(h).mean():.0%} settled)": np.where(np.isfinite(h), h, unsettled_x)
            for name, h in mc.hops_to_settle.items()
        },
        bins,
    )
    ticks = [1, 5, 10, 15, 20, 25, hops, unsettled_x]
    ax.set_xticks(ticks, [str(t) for t in ticks[:-1]] + ["not\nsettled"])
    ax.axvline(hops + 1, color="0.6", lw=0.8)
    ax.set(
        xlabel=f"hops to settle (+-5 % or +-1 cm, staying there to hop {hops})",
        ylabel="runs",
        title=f"Closed-loop Monte-Carlo, {runs} robots +-10 %",
    )
    _save(fig, ax, out / "montecarlo_settling.png")
    return mc


def run(out: str | os.PathLike[str], runs: int = 1000, seed: int = 0) -> Path:
    """Regenerates every figure and `report.md` in `out` (a folder: a str or an os.PathLike);
    returns the report's path. `runs` is an integer >= 1, `seed` an integer >= 0."""
    import sys

    from tqdm import tqdm

    out, runs, seed = _out_dir(out), _runs(runs), _seed(seed)
    out.mkdir(parents=True, exist_ok=True)
    params = _core.Params.default()
    bar = tqdm(total=8, unit="stage", disable=not sys.stderr.isatty(), leave=False)

    def stage(name: str, value: Any) -> Any:
        bar.set_description(name)
        bar.update(1)
        return value

    try:
        hop_map = stage("duty map", duty_map(params))
        zn = stage("Ziegler-Nichols", stroke_tuning(params))
        f3 = stage("Fig 3", fig3_pid(params, out, hop_map))
        f4 = stage("Fig 4", fig4_vibration(params, out))
        f4_rows = fig4_variations(params)
        tally = _fig4_tally(f4_rows)
        f5 = stage("Fig 5", fig5_p_vs_pd(params, out, zn))
        f7 = stage("Fig 7", fig7_setpoint_steps(params, out, hop_map))
        mc = stage("Monte-Carlo", monte_carlo(params, out, runs, seed, zn))
        steps = stage("step Monte-Carlo", step_monte_carlo(params, out, runs, seed))
    finally:
        bar.close()
    neuro = [n for n in f7["Neuro-PD (shipped net)"][1:] if n is not None]
    net_sizes = "-".join(map(str, _neuro_pd().network().layer_sizes))
    pred = [n for n in f7["inverse map + PD"][1:] if n is not None]
    pd = [n for n in f7["PD alone"][1:] if n is not None]
    lines = [
        "# The paper's experiments in simulation",
        "",
        f"hopper {_core.__version__}, preset `default`; settling: within +-5 % or +-1 cm of the set-point",
        "and staying there. The lower bound is the fewest hops any controller within the actuator limits",
        "needs, from the simulator's one-hop map. Regenerate with `hopper reproduce --out DIR`.",
        "",
        "| experiment | paper | hopper |",
        "|---|---|---|",
        "| Fig 3: PID on the duty cycle to 0.2 m foot elevation | about 5 hops, under-damped | "
        f"{_fmt(f3['settle_stroke'])} hops with stroke-based pressurisation, "
        + (f"overshoot {f3['overshoot_m'] * 100:.1f} cm" if f3["overshoot_m"] > 0 else "no overshoot")
        + f" (lower bound {_fmt(f3['bound'])}); pressurised at touchdown the robot cannot hold 0.2 m: at "
        f"duty {f3['touchdown_duty']:.2f} it decays to {f3['touchdown_last_m']:.3f} m |",
        "| Fig 4: stroke vibration with touchdown/lift-off timing | fast vibration; none with stroke timing "
        f"| not reproduced: {f4['reversals_touchdown']:.0f} vs {f4['reversals_stroke']:.0f} stroke "
        "reversals per hop (the same top-stop ring after lift-off in both); touchdown timing compresses "
        f"less ({f4['min_stroke_touchdown_cm']:.1f} vs {f4['min_stroke_stroke_cm']:.1f} cm) |",
        f"| Fig 5: P vs PD on the stroke, hops to settle | P 9, PD 5 | Z-N gains: P {_fmt(f5['settle_p'])}, "
        f"PD {_fmt(f5['settle_pd'])} (PD then cycles by {f5['pd_cycle_cm']:.1f} cm inside the band); "
        f"CHR gains: P {_fmt(f5['settle_chr_p'])}, PD {_fmt(f5['settle_chr_pd'])}; lower bound "
        f"{_fmt(f5['bound'])} |",
        "| Fig 7: seven set-point steps, Neuro-PD vs PD | Neuro-PD faster than PD | Neuro-PD (shipped "
        f"{net_sizes} net): median {np.median(neuro):g} hops per step (max {max(neuro)}); inverse map "
        f"+ PD: median {np.median(pred):g} (max {max(pred)}); PD alone: median {np.median(pd):g} (max "
        f"{max(pd)}); {len(neuro)} of 6 steps settled by the Neuro-PD |",
        "",
        "![Fig 3](fig3_pid_duty.png)",
        "![Fig 4](fig4_stroke_vibration.png)",
        "![Fig 5](fig5_p_vs_pd.png)",
        "![Fig 7](fig7_setpoint_steps.png)",
        "",
        "## Fig 4 on other robots",
        "",
        "Reversals of the stroke's direction per hop, in the stance and after lift-off, with touchdown",
        "timing (duty 1) and with stroke timing at the stroke of the actuator's range whose apex comes",
        "closest, each robot the preset with one change. Within that range the stroke-timed robot mostly",
        "cannot hop as low as the touchdown-timed one: its lift-off impact is the harder. If the paper's",
        "vibration came from pressurising at touchdown, touchdown timing would ring more; of the",
        f"{tally['compared']} robots that hop under both timings, it rings more on {tally['louder']}, as",
        f"much on {tally['same']} and less on {tally['quieter']}. The ring after lift-off is the top stop's",
        "impact, which both timings have: it follows the end stop's damping and stiffness, not the timing.",
        "",
        _fig4_table(f4_rows),
        "",
        "## Ziegler-Nichols tuning of the stroke laws",
        "",
        f"Step response of the apex to a stroke step 0.14 -> 0.125 m: gain {zn.gain:.3f} m/m, dead time "
        f"{zn.dead_hops:.2f} hops, time constant {zn.time_constant_hops:.2f} hops. Gains: P kp = "
        f"{zn.p.kp:.3f}; PD kp = {zn.pd.kp:.3f}, kd = {zn.pd.kd:.3f}.",
        "",
        f"## Closed-loop Monte-Carlo ({mc.runs} robots, +-10 % on masses, friction, supply, valve delay)",
        "",
        mc.table(),
        "",
        "The stroke alone moves the steady apex only between about 0.19 and 0.22 m at full duty, so a robot",
        "10 % off its nominal parameters often cannot reach 0.2 m with it; the duty cycle has the authority.",
        "",
        "![Monte-Carlo](montecarlo_settling.png)",
        "",
        f"## Set-point steps on {runs} robots +-10 % (Fig 7's schedule, the six changes after the start)",
        "",
        f"{steps['reachable']} of the {steps['steps']} steps are within reach (the set-point at least a band "
        "below the apex the robot reaches at full duty); the others no controller can settle.",
        "",
        _step_table(steps["counts"]),
        "",
        "![Monte-Carlo steps](montecarlo_steps.png)",
        "",
        "The Neuro-PD uses the net shipped with hopper (trained on `default` robots +-10 %, reading the",
        "last hop's control and apex, see docs/neural.md); the inverse-map controller uses the simulator's",
        "own one-hop map instead.",
    ]
    report = out / "report.md"
    report.write_text("\n".join(lines) + "\n")
    return report
