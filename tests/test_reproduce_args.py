"""`hopper.reproduce`: bad arguments are `ParameterError`s naming them, raised before any work."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import hopper
from hopper import reproduce

P = hopper.Params.default()


def _calls(out: str) -> list[tuple[Any, str]]:
    return [
        (lambda: reproduce.run(None), "out"),  # type: ignore[arg-type]
        (lambda: reproduce.run(5), "out"),  # type: ignore[arg-type]
        (lambda: reproduce.run(out, runs=0), "runs"),
        (lambda: reproduce.run(out, runs=1.5), "runs"),  # type: ignore[arg-type]
        (lambda: reproduce.run(out, runs=2, seed=-1), "seed"),
        (lambda: reproduce.run(out, runs=2, seed="x"), "seed"),  # type: ignore[arg-type]
        (lambda: reproduce.fig4_vibration(P, None), "out"),  # type: ignore[arg-type]
        (lambda: reproduce.fig3_pid(P, out, None), "hop_map"),  # type: ignore[arg-type]
        (lambda: reproduce.fig5_p_vs_pd(P, out, None), "zn"),  # type: ignore[arg-type]
        (lambda: reproduce.fig7_setpoint_steps(P, out, None), "hop_map"),  # type: ignore[arg-type]
        (lambda: reproduce.monte_carlo(P, out, 2, 0, None), "zn"),  # type: ignore[arg-type]
        (lambda: reproduce.monte_carlo(P, None, 2, 0, None), "out"),  # type: ignore[arg-type]
        (lambda: reproduce.step_monte_carlo(P, out, 0, 0), "runs"),
        (lambda: reproduce.step_monte_carlo(P, out, "x", 0), "runs"),  # type: ignore[arg-type]
        (lambda: reproduce.step_monte_carlo(P, out, 1, -1), "seed"),
    ]


@pytest.mark.parametrize("index", range(len(_calls("."))))
def test_bad_reproduce_arguments_are_named_before_any_work(tmp_path: Path, index: int) -> None:
    out = str(tmp_path / "figures")
    call, name = _calls(out)[index]
    start = time.monotonic()
    with pytest.raises(hopper.ParameterError, match=name) as info:
        call()
    assert info.value.name == name
    assert time.monotonic() - start < 5.0
    assert not Path(out).exists()  # nothing made


def test_fig4_takes_a_str_folder(tmp_path: Path) -> None:
    result = reproduce.fig4_vibration(P, str(tmp_path))
    assert (tmp_path / "fig4_stroke_vibration.png").is_file()
    assert result["reversals_stroke"] >= 0


def test_fig4_of_a_robot_that_does_not_hop_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(hopper.ParameterError, match="does not hop") as info:
        reproduce.fig4_vibration(P.replace(supply_pressure_pa=1.05e5), tmp_path)
    assert info.value.name == "params"
    assert not (tmp_path / "fig4_stroke_vibration.png").exists()


def test_run_takes_a_str_folder(tmp_path: Path) -> None:
    # Two robots only: the whole report in a few seconds.
    report = reproduce.run(str(tmp_path / "out"), runs=2)
    assert report == tmp_path / "out" / "report.md" and report.is_file()


def test_fig4_variations_ring_with_the_end_stop_not_the_timing() -> None:
    rows = {row["robot"]: row for row in reproduce.fig4_variations(P)}
    assert list(rows) == [name for name, _ in reproduce.FIG4_VARIATIONS]
    preset, soft = rows["the preset"], rows["end-stop damping / 4"]
    for timing in ("touchdown", "stroke"):
        # A less damped top stop rings longer after lift-off, whichever the timing.
        assert soft[f"{timing}_flight"] > 2 * preset[f"{timing}_flight"] >= 2, timing
    # Stroke timing is compared at a stroke of the actuator's range.
    assert P.control_stroke_min_m <= preset["stroke_control_m"] <= P.control_stroke_max_m
    tally = reproduce._fig4_tally(list(rows.values()))
    assert tally["louder"] == 0 and tally["compared"] >= 7


def test_fig4_tally_counts_robots_that_hop_under_both_timings() -> None:
    def row(td: float, st: float) -> dict[str, float]:
        return {"touchdown_stance": 1.0, "touchdown_flight": td, "stroke_stance": 1.0, "stroke_flight": st}

    rows = [row(5, 5), row(6, 5), row(2, 9), row(8, 1), row(float("nan"), 3), row(4, float("nan"))]
    assert reproduce._fig4_tally(rows) == {"compared": 4, "louder": 2, "same": 1, "quieter": 1}


def test_fig4_variations_of_a_robot_that_does_not_hop_are_nan_not_an_error() -> None:
    rows = reproduce.fig4_variations(P.replace(supply_pressure_pa=1.05e5))
    preset = rows[0]
    assert np.isnan(preset["stroke_control_m"]) and np.isnan(preset["stroke_flight"])
    assert np.isnan(preset["touchdown_apex_m"])
    assert reproduce._fig4_tally(rows)["compared"] < len(rows)
