"""The figures: output paths are written exactly as given (a folder, a missing or unknown
extension is a ParameterError before anything is drawn), legends stand clear of the data, map
axes carry units, runs with 0 or 1 hop give a readable figure, and hops are numbered as in the
tables."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.image  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.patches import StepPatch  # noqa: E402

import hopper  # noqa: E402
from hopper import analysis, plot, reproduce  # noqa: E402
from hopper.control import PID  # noqa: E402
from hopper.hil.log import HOP_COLUMNS  # noqa: E402
from hopper.hil.loop import ControlRun, plot_apex  # noqa: E402
from hopper.identify import identify, record_log  # noqa: E402
from hopper.identify.plot import fit_response  # noqa: E402

PARAMS = hopper.Params.default()
#: Too little supply pressure to leave the ground: the run stalls before its first apex.
WEAK = PARAMS.replace(supply_pressure_pa=1.1e5)


def _demo(params: hopper.Params = PARAMS, hops: int = 6) -> hopper.SimulationResult:
    law = PID(setpoint=0.2, kp=3.0, ki=2.0, initial=0.8)
    return hopper.simulate(params, hops=hops, control=law, control_variable="duty", record=True)


@pytest.fixture(scope="module")
def demo() -> hopper.SimulationResult:
    return _demo()


@pytest.fixture(scope="module")
def stalled() -> hopper.SimulationResult:
    result = _demo(WEAK, hops=3)
    assert result.n_hops == 0 and result.status == "stalled"
    return result


@pytest.fixture(scope="module")
def one_hop() -> hopper.SimulationResult:
    result = _demo(hops=1)
    assert result.n_hops == 1
    return result


@pytest.fixture(scope="module")
def fitted() -> Any:
    truth = PARAMS.replace(dynamic_friction_n=3.9)
    log = record_log(truth, "drop", seed=1, duration_s=1.5, height_m=0.3)
    return identify([log], ["dynamic_friction_n"], PARAMS)


@pytest.fixture(autouse=True)
def _close_figures() -> Any:
    yield
    plt.close("all")


def _sensitivity() -> analysis.Sensitivity:
    return analysis.Sensitivity(["supply_pressure_pa", "leg_mass_kg"], np.array([2.0, -1.5]), 0.2)


def _sizing_map() -> analysis.Map2D:
    ps, us = np.array([1.8e5, 2.4e5, 3.0e5]), np.array([0.12, 0.13, 0.14])
    apex = 0.1 + 0.2 * (ps[:, None] - 1.8e5) / 1.2e5 - 0.5 * (us[None, :] - 0.12)
    return analysis.Map2D("supply_pressure_pa", ps, "stroke", us, apex)


def _control_run(n: int, status: str = "ok") -> ControlRun:
    hops = {c: np.linspace(0.17, 0.2, n) for c in HOP_COLUMNS}
    hops["index"] = np.arange(n, dtype=np.int64)
    hops["setpoint_m"] = np.full(n, 0.2)
    return ControlRun(hops=hops, status=status, samples=10 * n)


#: Every function that saves a figure, as (name, call with a path).
SAVERS = {
    "trajectory": lambda path: plot.trajectory(_demo(hops=2), path),
    "apex_heights": lambda path: plot.apex_heights(_demo(hops=2), path, setpoint_m=0.2),
    "map2d": lambda path: plot.map2d(_sizing_map(), path),
    "sensitivity": lambda path: plot.sensitivity(_sensitivity(), path),
    "plot_apex": lambda path: plot_apex(_control_run(3), path),
    "reproduce": lambda path: reproduce._save(*_line_figure(), Path(path)),
}


def _line_figure() -> tuple[Any, Any]:
    fig, ax = plt.subplots()
    ax.plot([0, 1, 2], [0.1, 0.2, 0.15], label="data")
    return fig, ax


def _assert_png(path: Path) -> None:
    assert path.is_file(), f"{path} was not written"
    image = matplotlib.image.imread(path)
    assert image.std() > 0.05, f"{path} is blank"


# --- 1. output paths -----------------------------------------------------------------------


@pytest.mark.parametrize("saver", sorted(SAVERS))
def test_an_existing_folder_is_a_parameter_error_and_nothing_is_written(tmp_path, saver) -> None:
    folder = tmp_path / "figures"
    folder.mkdir()
    with pytest.raises(hopper.ParameterError, match="is a folder") as err:
        SAVERS[saver](folder)
    assert err.value.name == "plot"
    assert str(folder) in str(err.value)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["figures"], "nothing may be written beside it"
    assert not any(folder.iterdir())


@pytest.mark.parametrize("saver", sorted(SAVERS))
def test_a_path_without_extension_is_a_parameter_error_not_silently_png(tmp_path, saver) -> None:
    target = tmp_path / "noext"
    with pytest.raises(hopper.ParameterError, match="no file extension") as err:
        SAVERS[saver](target)
    assert err.value.name == "plot" and str(target) in str(err.value)
    assert not list(tmp_path.iterdir()), "matplotlib's noext.png must not appear"


@pytest.mark.parametrize("saver", sorted(SAVERS))
def test_a_valid_path_is_written_exactly_as_given(tmp_path, saver) -> None:
    target = tmp_path / "figure.png"
    SAVERS[saver](target)
    assert [p.name for p in tmp_path.iterdir()] == ["figure.png"]
    _assert_png(target)


def test_unknown_extensions_and_missing_folders_are_parameter_errors(tmp_path) -> None:
    result = _demo(hops=2)
    with pytest.raises(hopper.ParameterError, match="'.xyz'"):
        plot.trajectory(result, tmp_path / "run.xyz")
    with pytest.raises(hopper.ParameterError, match="does not exist"):
        plot.apex_heights(result, tmp_path / "missing" / "apex.png")
    with pytest.raises(hopper.ParameterError, match="is a folder"):
        plot.trajectory(result, "")
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize(
    ("call", "name"),
    [
        (lambda: plot.output_path(None), "plot"),  # type: ignore[arg-type]
        (lambda: plot.output_path(5), "plot"),  # type: ignore[arg-type]
        (lambda: plot.trajectory(None), "result"),  # type: ignore[arg-type]
        (lambda: plot.apex_heights({"hops": {}}), "result"),  # type: ignore[arg-type]
        (lambda: plot.map2d(None), "result"),
        (lambda: plot.sensitivity(None), "result"),
    ],
)
def test_plots_name_what_they_cannot_draw(call, name: str) -> None:
    with pytest.raises(hopper.ParameterError, match=name) as caught:
        call()
    assert caught.value.name == name


def test_sensitivity_plot_checks_top() -> None:
    sens = analysis.sensitivity(
        hopper.Params.default(), 0.13, fields=["leg_mass_kg", "gravity_m_s2"], hops=10
    )
    for top in (0, "x", True, 1.5):
        with pytest.raises(hopper.ParameterError, match="top"):
            plot.sensitivity(sens, top=top)
    fig = plot.sensitivity(sens, top=1)
    assert len(fig.axes[0].patches) == 1
    plt.close(fig)


def test_the_extension_picks_the_format_in_any_case(tmp_path) -> None:
    pdf, svg = tmp_path / "run.PDF", tmp_path / "run.svg"
    plot.trajectory(_demo(hops=2), pdf)
    plot.map2d(_sizing_map(), svg)
    assert pdf.read_bytes().startswith(b"%PDF")
    assert b"<svg" in svg.read_bytes()[:1000]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.PDF", "run.svg"]


def test_plot_apex_returns_the_path_it_wrote(tmp_path) -> None:
    target = tmp_path / "apex.png"
    assert plot_apex(_control_run(4), str(target)) == target
    _assert_png(target)


def test_fit_response_checks_its_path_and_writes_it(tmp_path, fitted) -> None:
    with pytest.raises(hopper.ParameterError, match="is a folder"):
        fit_response(fitted, tmp_path)
    with pytest.raises(hopper.ParameterError, match="no file extension"):
        fit_response(fitted, tmp_path / "fit")
    assert not list(tmp_path.iterdir())
    fit_response(fitted, tmp_path / "fit.png")
    _assert_png(tmp_path / "fit.png")


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "hopper.cli", *args], capture_output=True, text=True, cwd=cwd, timeout=120
    )


def test_cli_refuses_a_folder_or_a_bare_name_in_one_line(tmp_path) -> None:
    (tmp_path / "existing").mkdir()
    for target in ("existing", "noext", ""):
        out = _cli("simulate", "--hops", "2", "--plot", target, cwd=tmp_path)
        assert out.returncode == 2, out.stderr
        lines = out.stderr.strip().splitlines()
        assert len(lines) == 1 and (target or "(empty)") in lines[0], out.stderr
        # Refused before the run: no table printed, no plot written.
        assert "plot saved" not in out.stdout and "apex" not in out.stdout
    assert sorted(p.name for p in tmp_path.iterdir()) == ["existing"]
    assert not any((tmp_path / "existing").iterdir())


def test_cli_writes_the_plot_it_reports(tmp_path) -> None:
    out = _cli("simulate", "--hops", "2", "--plot", "run.png", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "plot saved to run.png" in out.stdout
    _assert_png(tmp_path / "run.png")


# --- 2. legends clear of the data ----------------------------------------------------------


def _assert_legend_clear(fig: Any, ax: Any) -> None:
    """The legend of `ax` lies outside the axes (so it covers no data) and inside the figure."""
    legend = ax.get_legend()
    assert legend is not None
    fig.canvas.draw()
    box, area = legend.get_window_extent(), ax.get_window_extent()
    assert not box.overlaps(area), f"legend {box} overlaps the axes {area}"
    page = fig.bbox
    assert page.x0 - 1 <= box.x0 and box.x1 <= page.x1 + 1, "legend cut off at the side"
    assert page.y0 - 1 <= box.y0 and box.y1 <= page.y1 + 1, "legend cut off at the top or bottom"


def test_trajectory_legend_does_not_cover_the_traces(tmp_path, demo) -> None:
    fig = plot.trajectory(demo, tmp_path / "demo.png", title="hopper demo")
    _assert_legend_clear(fig, fig.axes[0])
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert labels == ["foot", "body centre of mass", "apex (foot)"]


def test_apex_heights_legend_does_not_cover_the_points(demo) -> None:
    fig = plot.apex_heights(demo, setpoint_m=demo.hops["setpoint_m"])
    _assert_legend_clear(fig, fig.axes[0])


def test_fit_response_legends_do_not_cover_the_traces(fitted) -> None:
    fig = fit_response(fitted)
    grid = np.array(fig.axes).reshape(4, len(fitted.logs))
    for row in range(3):
        _assert_legend_clear(fig, grid[row, -1])
    assert "fitted rms" in grid[2, 0].get_title(loc="right")


def test_report_figures_keep_their_legend_beside_the_axes(tmp_path) -> None:
    fig, ax = _line_figure()
    reproduce._save(fig, ax, tmp_path / "f.png")
    _assert_legend_clear(fig, ax)
    _assert_png(tmp_path / "f.png")


def _bars_disjoint(ax: Any) -> None:
    spans = sorted((r.get_x(), r.get_x() + r.get_width()) for c in ax.containers for r in c)
    for (_, right), (left, _) in zip(spans, spans[1:], strict=False):
        assert right <= left + 1e-9, "two series' bars overlap"


def test_grouped_histogram_shows_equal_series_side_by_side() -> None:
    fig, ax = plt.subplots()
    same = np.array([1.0, 1.0, 2.0, 3.0])
    reproduce._grouped_hist(ax, {"a": same, "b": same.copy(), "c": np.array([5.0])}, np.arange(0.5, 9.5))
    heights = {c.get_label(): [r.get_height() for r in c] for c in ax.containers}
    assert heights["a"] == heights["b"] and sum(heights["a"]) == 4 and sum(heights["c"]) == 1
    _bars_disjoint(ax)


def test_step_monte_carlo_shows_every_controller(tmp_path, monkeypatch) -> None:
    figures: list[Any] = []
    finish = reproduce._finish

    def keep(fig: Any, path: Path) -> None:
        figures.append(fig)
        finish(fig, path)

    monkeypatch.setattr(reproduce, "_finish", keep)
    out = reproduce.step_monte_carlo(PARAMS, tmp_path, runs=3, seed=0)
    _assert_png(tmp_path / "montecarlo_steps.png")
    ax = figures[0].axes[0]
    names = [c.get_label() for c in ax.containers]
    assert names == list(out["counts"])
    for container, counts in zip(ax.containers, out["counts"].values(), strict=True):
        assert sum(r.get_height() for r in container) == counts.size, "every reachable step counted"
    _bars_disjoint(ax)
    _assert_legend_clear(figures[0], ax)
    assert ax.get_xticklabels()[-1].get_text() == "not\nsettled"


# --- 3. map axes with units ----------------------------------------------------------------


def test_map2d_axes_carry_units_and_display_values() -> None:
    m = _sizing_map()
    assert m.axis("x")[0] == "supply pressure [kPa abs]"
    np.testing.assert_allclose(m.axis("x")[1], [180.0, 240.0, 300.0])
    assert m.axis("y")[0] == "pressurisation stroke [cm]"
    np.testing.assert_allclose(m.axis("y")[1], [12.0, 13.0, 14.0])
    np.testing.assert_allclose(m.x, [1.8e5, 2.4e5, 3.0e5])  # the stored values stay SI
    ax = plot.map2d(m).axes[0]
    assert ax.get_xlabel() == "pressurisation stroke [cm]"
    assert ax.get_ylabel() == "supply pressure [kPa abs]"
    lo, hi = ax.get_ylim()
    assert 100 <= lo < hi <= 400, "pressure ticks in kPa, not Pa"
    with pytest.raises(hopper.ParameterError):
        m.axis("z")


def test_analysis_maps_name_quantities_with_labels() -> None:
    sizing = analysis.actuator_sizing(PARAMS, [2.0e5, 2.4e5], [0.12, 0.13], hops=6)
    timing = analysis.timing_map(PARAMS, [0.11, 0.12], [0.0, 0.03], hops=6)
    duty = analysis.actuator_sizing(PARAMS, [2.4e5], [0.5], control_variable="duty", hops=6)
    assert timing.axis("x")[0] == "pressurisation stroke [cm]"
    assert timing.axis("y")[0] == "exhaust delay after lift-off [ms]"
    np.testing.assert_allclose(timing.axis("y")[1], [0.0, 30.0])
    assert duty.axis("y") == ("PWM duty cycle [%]", pytest.approx([50.0]))
    for m in (sizing, timing, duty):
        for which in ("x", "y"):
            label = m.axis(which)[0]
            assert "[" in label and "_" not in label, label
    ax = plot.map2d(timing).axes[0]
    assert ax.get_xlabel() == "exhaust delay after lift-off [ms]"


def test_an_unknown_map_quantity_keeps_its_name() -> None:
    m = analysis.Map2D("my_knob", np.array([1.0, 2.0]), "stroke", np.array([0.1]), np.ones((2, 1)))
    assert m.axis("x") == ("my_knob", pytest.approx([1.0, 2.0]))
    fig = plot.map2d(m)  # a constant map: no contour lines, but a figure
    assert fig.axes[0].get_ylabel() == "my_knob"


def test_map2d_says_where_the_robot_stalled() -> None:
    m = _sizing_map()
    apex = m.apex_m.copy()
    apex[0, 0] = np.nan
    fig = plot.map2d(analysis.Map2D(m.x_name, m.x, m.y_name, m.y, apex))
    assert "stalled" in fig.axes[1].get_ylabel()


# --- 4. runs with 0 or 1 hop, hop numbering ------------------------------------------------


def test_a_run_without_hops_says_so(stalled, tmp_path) -> None:
    fig = plot.apex_heights(stalled, tmp_path / "apex.png", setpoint_m=0.2)
    ax = fig.axes[0]
    assert [t.get_text() for t in ax.texts] == ["no hop finished (status: stalled)"]
    assert len(ax.get_xticks()) == 0 and len(ax.get_yticks()) == 0, "no meaningless ticks"
    _assert_png(tmp_path / "apex.png")
    fig = plot.trajectory(stalled, tmp_path / "demo.png", title="hopper demo")
    assert "no hop finished (status: stalled)" in fig._suptitle.get_text()
    labels = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert "apex (foot)" not in labels, "no legend entry for markers that are not there"


def test_a_stalled_run_with_hops_says_so_in_the_title() -> None:
    result = _demo(hopper.Params.preset("paper"), hops=10)  # the `hopper demo --params paper` run
    assert result.status == "stalled" and 0 < result.n_hops < 10
    s = "" if result.n_hops == 1 else "s"
    assert f"stalled after {result.n_hops} hop{s}" in plot.apex_heights(result).axes[0].get_title()
    assert "stalled" in plot.trajectory(result)._suptitle.get_text()


def test_a_completed_run_has_no_status_note(demo) -> None:
    assert "stalled" not in plot.trajectory(demo)._suptitle.get_text()
    assert plot.apex_heights(demo).axes[0].get_title() == "apex height per hop"


def _setpoint_patch(ax: Any) -> StepPatch:
    patches = [p for p in ax.patches if isinstance(p, StepPatch) and p.get_label() == "set-point"]
    assert len(patches) == 1
    return patches[0]


def test_a_single_hop_shows_its_set_point(one_hop) -> None:
    ax = plot.apex_heights(one_hop, setpoint_m=one_hop.hops["setpoint_m"]).axes[0]
    data = _setpoint_patch(ax).get_data()
    np.testing.assert_allclose(data.values, [0.2])
    np.testing.assert_allclose(data.edges, [-0.5, 0.5])  # a segment over the hop, not a point
    lo, hi = ax.get_xlim()
    assert lo < -0.5 and hi > 0.5, "the segment lies within the view"
    lo, hi = ax.get_ylim()
    assert lo < 0.2 < hi
    ticks = [t for t in ax.get_xticks() if ax.get_xlim()[0] <= t <= ax.get_xlim()[1]]
    assert ticks == [0.0], "integer hop ticks only"


def test_the_set_point_follows_a_schedule_hop_by_hop(demo) -> None:
    setpoint = np.array([0.1, 0.1, 0.2, 0.2, 0.15, 0.15])
    data = _setpoint_patch(plot.apex_heights(demo, setpoint_m=setpoint).axes[0]).get_data()
    np.testing.assert_allclose(data.values, setpoint)
    np.testing.assert_allclose(data.edges, np.arange(-0.5, 6.0))


def test_plots_number_hops_as_the_table(demo) -> None:
    first_row = demo.table().splitlines()[1].split()
    ax = plot.apex_heights(demo).axes[0]
    x = ax.get_lines()[0].get_xdata()
    np.testing.assert_array_equal(x, demo.hops["hop"])
    assert x[0] == int(first_row[0]) == 0
    assert "from 0" in ax.get_xlabel()
    fig, ax = plt.subplots()
    reproduce._apex_axes(ax, demo, "run")
    np.testing.assert_array_equal(ax.get_lines()[0].get_xdata(), demo.hops["hop"])


def test_plot_apex_with_no_or_one_hop(tmp_path, monkeypatch) -> None:
    figures: list[Any] = []
    save = plot._save

    def keep(fig: Any, path: Path, dpi: int = 110) -> Path:
        figures.append(fig)
        return save(fig, path, dpi)

    monkeypatch.setattr(plot, "_save", keep)
    empty = plot_apex(_control_run(0, "stalled: no lift-off"), tmp_path / "none.png", title="pd on sim")
    single = plot_apex(_control_run(1), tmp_path / "one.png")
    _assert_png(empty)
    _assert_png(single)
    ax0, ax1 = figures[0].axes[0], figures[1].axes[0]
    assert [t.get_text() for t in ax0.texts] == ["no hop finished (status: stalled: no lift-off)"]
    assert len(ax0.get_xticks()) == 0
    np.testing.assert_allclose(_setpoint_patch(ax1).get_data().edges, [-0.5, 0.5])
    np.testing.assert_array_equal(ax1.get_lines()[0].get_xdata(), [0.0])
    assert "[m]" in ax1.get_ylabel()


def test_plot_arguments_are_parameter_errors_naming_them(tmp_path: Path) -> None:
    result = hopper.simulate(PARAMS, hops=3, control=0.13)
    for setpoint in ([0.1, 0.2, 0.3, 0.4], "a", [[0.2]]):
        with pytest.raises(hopper.ParameterError, match="setpoint_m") as info:
            plot.apex_heights(result, tmp_path / "a.png", setpoint_m=setpoint)
        assert info.value.name == "setpoint_m"
    with pytest.raises(hopper.ParameterError, match="record=True") as info:
        plot.trajectory(result, tmp_path / "t.png")
    assert info.value.name == "result"
    assert not list(tmp_path.iterdir()), "nothing is written for a bad call"


def test_a_map_that_stalls_everywhere_says_so(tmp_path: Path) -> None:
    nowhere = np.full((2, 2), np.nan)
    stalled = analysis.Map2D("supply_pressure_pa", [2e5, 3e5], "stroke", [0.12, 0.13], nowhere)
    fig = plot.map2d(stalled, tmp_path / "m.png")
    texts = [t.get_text() for t in fig.axes[0].texts]
    assert texts == ["the robot stalls everywhere on this grid"]
    assert len(fig.axes) == 1, "no colour bar for a map without a value"
    plt.close(fig)
