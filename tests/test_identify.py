"""System identification: recovery of perturbed parameters from simulated logs, identifiability
flags, clear errors for bad logs, replay consistency, and the CLI."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import hopper
from hopper.identify import Identification, RunLog, identify, read_log, record_log, write_log
from hopper.identify.replay import Replayer

START = hopper.Params.default()
# The plant: friction, damping and contact stiffness 30 % off the start values (the dry
# friction levels move together so that static >= dynamic holds).
TRUTH = START.replace(
    static_friction_n=4.0 * 1.3,
    dynamic_friction_n=3.0 * 1.3,
    viscous_friction_n_s_m=2.0 * 0.7,
    stop_damping_n_s_m=125.0 * 1.3,
    ground_damping_n_s_m=125.0 * 0.7,
    ground_stiffness_n_m=15000.0 * 1.3,
)
FREE = [
    "static_friction_n",
    "dynamic_friction_n",
    "viscous_friction_n_s_m",
    "stop_damping_n_s_m",
    "ground_damping_n_s_m",
    "ground_stiffness_n_m",
]


@pytest.fixture(scope="module")
def drop_log() -> RunLog:
    return record_log(TRUTH, "drop", seed=11, duration_s=5.0, height_m=0.3)


@pytest.fixture(scope="module")
def hops_log() -> RunLog:
    return record_log(TRUTH, "hops", seed=12, duration_s=20.0, controls=[0.13, 0.12, 0.14])


def _errors(result: Identification) -> dict[str, float]:
    return {
        n: abs(v / float(getattr(TRUTH, n)) - 1.0) for n, v in zip(result.free, result.values, strict=True)
    }


def test_a_fit_prints_as_its_values_and_cost_not_its_arrays(drop_log) -> None:
    result = identify([drop_log], ["stop_damping_n_s_m"], START)
    text = repr(result)
    assert text.startswith(f"Identification(stop_damping_n_s_m={result.values[0]:.6g}; identifiable ")
    assert f"cost {result.start_cost:.4g} -> {result.cost:.4g}" in text and "leg_mass_kg" not in text


@pytest.fixture(scope="module")
def drop_and_hops_fit(drop_log: RunLog, hops_log: RunLog) -> Identification:
    """The six-parameter fit of a drop test and open-loop hops together (about 10 s): shared by
    the tests of its values and of its standard errors."""
    return identify([drop_log, hops_log], FREE, START)


def test_drop_and_hops_recover_the_identifiable_parameters_within_5_percent(
    drop_and_hops_fit: Identification,
) -> None:
    result = drop_and_hops_fit
    errors = _errors(result)
    flagged = dict(zip(result.free, result.identifiable, strict=True))
    for name in ("dynamic_friction_n", "stop_damping_n_s_m", "ground_damping_n_s_m", "ground_stiffness_n_m"):
        assert flagged[name], f"{name} should be identifiable from a drop test and open-loop hops"
    for name, ok in flagged.items():
        if ok:
            assert errors[name] < 0.05, f"{name}: {errors[name]:.3%} off although flagged identifiable"
    # Static friction only acts while the leg is stuck: these logs cannot pin it down.
    assert not flagged["static_friction_n"]
    assert "relative standard error" in result.reasons[FREE.index("static_friction_n")]
    assert result.cost < 0.05 * result.start_cost
    assert result.warnings == [], result.warnings
    fitted = hopper.Params.from_toml_str(result.to_toml())
    assert fitted.ground_damping_n_s_m == pytest.approx(result.values[FREE.index("ground_damping_n_s_m")])


def test_hops_alone_cannot_tell_dry_from_viscous_friction(hops_log) -> None:
    result = identify([hops_log], FREE, START)
    flagged = dict(zip(result.free, result.identifiable, strict=True))
    errors = _errors(result)
    assert not flagged["static_friction_n"]
    assert not flagged["dynamic_friction_n"] and not flagged["viscous_friction_n_s_m"]
    pairs = {(a, b) for a, b, _ in result.correlated_pairs}
    assert ("dynamic_friction_n", "viscous_friction_n_s_m") in pairs
    for name in ("stop_damping_n_s_m", "ground_damping_n_s_m", "ground_stiffness_n_m"):
        assert flagged[name] and errors[name] < 0.05, (name, errors[name])
    corr = result.correlation
    assert np.allclose(corr, corr.T, equal_nan=True) and np.allclose(np.diag(corr), 1.0)


def test_the_fit_depends_neither_on_the_clock_origin_nor_on_the_thread_count() -> None:
    plant = START.replace(dynamic_friction_n=3.9, stop_damping_n_s_m=162.5)
    log = record_log(plant, "drop", seed=4, duration_s=1.5)
    free = ["dynamic_friction_n", "stop_damping_n_s_m"]
    base = identify([log], free, START, threads=1)
    shifted = RunLog(log.t_s + 123.4, log.stroke_m, log.body_height_m, log.valve)
    np.testing.assert_allclose(identify([shifted], free, START, threads=2).values, base.values, rtol=1e-6)
    np.testing.assert_array_equal(identify([log], free, START, threads=2).values, base.values)
    np.testing.assert_allclose(base.values, [3.9, 162.5], rtol=0.05)


def test_a_log_of_the_physical_valve_state_is_read_with_valve_physical() -> None:
    plant = START.replace(ground_damping_n_s_m=87.5)
    log = record_log(plant, "hops", seed=6, duration_s=4.0)
    lag = round(plant.valve_delay_s / log.interval_s)
    # The valve's physical state: the command, `valve_delay_s` (a whole number of rows) later.
    valve = np.concatenate([np.full(lag, log.valve[0]), log.valve[:-lag]])
    physical = RunLog(log.t_s, log.stroke_m, log.body_height_m, valve)
    free = ["ground_damping_n_s_m", "ground_stiffness_n_m"]
    result = identify([physical], free, START, valve="physical")
    np.testing.assert_allclose(result.values, [87.5, 15000.0], rtol=0.02)
    assert result.params.valve_delay_s == START.valve_delay_s, "the fitted set keeps the valve delay"
    with pytest.raises(hopper.ParameterError, match="valve_delay_s"):
        identify([physical], ["valve_delay_s"], START, valve="physical")


def test_missing_samples_are_tolerated() -> None:
    plant = START.replace(dynamic_friction_n=3.9, stop_damping_n_s_m=162.5)
    log = record_log(plant, "drop", seed=3, duration_s=2.0, dropout=0.05)
    assert np.isnan(log.stroke_m).sum() > 50 and np.isnan(log.body_height_m).sum() > 50
    result = identify([log], ["dynamic_friction_n", "stop_damping_n_s_m"], START)
    assert all(np.isfinite(result.values)) and all(result.identifiable)
    np.testing.assert_allclose(result.values, [3.9, 162.5], rtol=0.05)


@pytest.mark.parametrize(("experiment", "duration_s"), [("hops", 6.0), ("drop", 2.0)])
def test_random_dropouts_keep_the_restarts_and_the_fit(experiment: str, duration_s: float) -> None:
    """Readings lost at random (NaN in either sensor, so about one foot height in five at 10 %)
    leave every flight whole: the same apex restarts as without dropouts, and the fit and its
    standard errors (which include the restarts' errors) hardly change."""
    plant = START.replace(dynamic_friction_n=3.9, ground_damping_n_s_m=87.5)
    free = ["dynamic_friction_n", "ground_damping_n_s_m"]
    whole = record_log(plant, experiment, seed=1, duration_s=duration_s)
    reference = identify([whole], free, START)
    restarts = Replayer(whole, START).segments.restart_times_s
    assert restarts.size >= (10 if experiment == "hops" else 2)
    for dropout in (0.1, 0.2):
        log = record_log(plant, experiment, seed=1, duration_s=duration_s, dropout=dropout)
        assert np.isnan(log.body_height_m).mean() > 0.5 * dropout
        times = Replayer(log, START).segments.restart_times_s
        assert times.size == restarts.size, (dropout, times, restarts)
        np.testing.assert_allclose(times, restarts, rtol=0, atol=1e-3)
        result = identify([log], free, START)
        assert len(result.restart_times[0]) == restarts.size
        np.testing.assert_allclose(result.values, reference.values, rtol=0.02)
        np.testing.assert_allclose(result.std_errors, reference.std_errors, rtol=0.3)
        assert result.warnings == [], result.warnings


def test_a_gap_that_hides_a_stance_is_not_bridged() -> None:
    """A gap from 30 ms before a touchdown to 30 ms after the lift-off hides the whole stance:
    the flights on its two sides stay apart and keep their restarts (bridged, they would make
    one run that no free-fall parabola fits, and both restarts would be lost)."""
    log = record_log(START, "hops", seed=2, duration_s=4.0)
    restarts = Replayer(log, START).segments.restart_times_s
    foot = log.body_height_m - START.body_cog_offset_m - log.stroke_m
    down = np.flatnonzero((foot[:-1] > 0.01) & (foot[1:] <= 0.01) & (log.t_s[:-1] > 1.0))[0]
    up = down + np.flatnonzero((foot[down:-1] <= 0.01) & (foot[down + 1 :] > 0.01))[0]
    gap = (log.t_s > log.t_s[down] - 0.03) & (log.t_s < log.t_s[up] + 0.03)
    assert log.t_s[up] - log.t_s[down] > 0.05
    stroke, body = log.stroke_m.copy(), log.body_height_m.copy()
    stroke[gap] = body[gap] = np.nan
    times = Replayer(RunLog(log.t_s, stroke, body, log.valve), START).segments.restart_times_s
    assert times.size == restarts.size, (times, restarts)
    np.testing.assert_allclose(times, restarts, rtol=0, atol=1e-3)


def test_a_fit_that_does_not_follow_the_log_is_reported() -> None:
    # Ground damping 30 % off but held fixed: the free parameters cannot make up for it.
    log = record_log(START.replace(ground_damping_n_s_m=87.5), "hops", seed=8, duration_s=3.0)
    result = identify([log], ["dynamic_friction_n"], START)
    assert result.warnings and "times the encoder's noise" in result.warnings[0]
    assert "warning:" in result.table()


@settings(max_examples=6, deadline=None)
@given(
    height=st.floats(0.05, 0.5),
    seed=st.integers(0, 2**32),
    control=st.floats(0.12, 0.145),
)
def test_replaying_a_log_with_its_plant_reproduces_the_encoder(
    height: float, seed: int, control: float
) -> None:
    """Invariant: the log's own plant, replaying its valve commands from its true initial state,
    gives the encoder reading to within half an encoder step at every sample (the loop commands
    on its ticks, and the replay applies each command at its row's time)."""
    for log, initial_m in (
        (record_log(TRUTH, "drop", seed=seed, duration_s=1.5, height_m=height), height),
        (record_log(TRUTH, "hops", seed=seed, duration_s=2.0, controls=[control]), 0.0),
    ):
        replayer = Replayer(log, TRUTH, restarts=False)
        assert replayer.segments.initial_foot_height_m == pytest.approx(initial_m, abs=2e-3)
        replayer.segments.initial_foot_height_m = initial_m
        response = replayer.responses([TRUTH])[0]
        assert response.error is None
        assert np.max(np.abs(response.stroke_m - log.stroke_m)) <= 0.5e-4 + 1e-6


@pytest.mark.parametrize("suffix", [".parquet", ".csv"])
def test_logs_round_trip(tmp_path, suffix: str) -> None:
    log = record_log(TRUTH, "hops", seed=5, duration_s=1.0, dropout=0.02)
    back = read_log(write_log(log, tmp_path / f"run{suffix}"))
    for name in ("t_s", "stroke_m", "body_height_m", "valve"):
        np.testing.assert_array_equal(getattr(back, name), getattr(log, name))
    if suffix == ".parquet":
        assert back.params() == TRUTH


def _write(tmp_path, name: str, columns: dict[str, list[float]]):
    path = tmp_path / name
    if name.endswith(".csv"):
        lines = [",".join(columns)] + [",".join(map(str, row)) for row in zip(*columns.values(), strict=True)]
        path.write_text("\n".join(lines) + "\n")
    else:
        pq.write_table(pa.table({k: pa.array(v, type=pa.float64()) for k, v in columns.items()}), path)
    return path


def _good(n: int = 50) -> dict[str, list[float]]:
    t = [0.002 * k for k in range(n)]
    return {"t_s": t, "stroke_m": [0.15] * n, "body_height_m": [0.8] * n, "valve": [0.0] * n}


@pytest.mark.parametrize("suffix", [".parquet", ".csv"])
@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda c: {k: [] for k in c}, "empty"),
        (lambda c: {**c, "t_s": c["t_s"][:10] + [c["t_s"][5]] + c["t_s"][11:]}, "not strictly increasing"),
        (lambda c: {**c, "t_s": [1000 * t for t in c["t_s"]]}, "milliseconds"),
        (
            lambda c: {**c, "stroke_m": [1000 * s for s in c["stroke_m"]]},
            r"stroke_m .* looks like millimetres",
        ),
        (
            lambda c: {**c, "body_height_m": [1000 * s for s in c["body_height_m"]]},
            r"body_height_m .* looks like millimetres",
        ),
        (lambda c: {k: v for k, v in c.items() if k != "valve"}, r"lacks column\(s\) valve"),
        (lambda c: {**c, "stroke_m": [float("nan")] * len(c["stroke_m"])}, "no valid sample"),
        (lambda c: {**c, "valve": [7.0] * len(c["valve"])}, "valve"),
        # 256 to 258 would wrap to 0 to 2 in the int8 column, 1.5 truncate to 1.
        (lambda c: {**c, "valve": [0.0] * 20 + [257.0] * 30}, r"valve .* codes 257 \(first at row 20\)"),
        (lambda c: {**c, "valve": [256.0, 258.0] * 25}, "valve .* codes 256, 258"),
        (lambda c: {**c, "valve": [0.0] * 49 + [1.5]}, "valve .* codes 1.5"),
        (lambda c: {**c, "valve": [-1.0] * 50}, "valve .* codes -1"),
        (lambda c: {**c, "stroke_m": [0.15] * 7 + [float("inf")] * 43}, r"stroke_m .* infinite at row 7"),
    ],
    ids=[
        "empty",
        "non-monotonic",
        "ms",
        "stroke-mm",
        "height-mm",
        "missing-column",
        "all-nan",
        "bad-valve",
        "valve-257",
        "valve-256-258",
        "valve-fraction",
        "valve-negative",
        "stroke-inf",
    ],
)
def test_bad_logs_name_the_problem(tmp_path, suffix: str, change, message: str) -> None:
    path = _write(tmp_path, "bad" + suffix, change(_good()))
    with pytest.raises(ValueError, match=message) as info:
        read_log(path)
    assert str(path) in str(info.value)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("t_s,stroke_m,body_height_m,valve,t_s\n0,0,0.5,2,0\n", "column.s. t_s twice"),
        ("t_s,stroke_m,body_height_m,valve\n0,0,0.5,2\n0.002,0\n", "line 3 has 2 field.s., its header 4"),
        ("t_s,stroke_m,body_height_m,valve\n0,0,0.5,2,9\n", "line 2 has 5 field"),
        ("t_s,stroke_m,body_height_m,valve\n0,0,0.5,2\n0.002,abc,0.5,2\n", "stroke_m at line 3 is 'abc'"),
        ("t_s,stroke_m,body_height_m,valve\n2026-01-01T00:00:00,0,0.5,2\n", "t_s at line 2 .* seconds"),
    ],
    ids=["duplicate-column", "short-row", "long-row", "text-reading", "datetime"],
)
def test_a_malformed_csv_log_names_the_line(tmp_path, text: str, message: str) -> None:
    """A CSV log that a spreadsheet or a script mangled: the error names the line or the column,
    not a length mismatch of columns, and a reading that is not a number is not taken as missing."""
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(hopper.ParameterError, match=message) as info:
        read_log(path)
    assert str(path) in str(info.value)


def test_a_csv_log_ignores_text_in_its_other_columns(tmp_path) -> None:
    path = tmp_path / "notes.csv"
    path.write_text("t_s,stroke_m,body_height_m,valve,note\n0,0.0,0.5,2,rest\n0.002,0.0,0.5,2,\n")
    assert len(read_log(path)) == 2


def test_a_log_with_a_few_missing_readings_reads(tmp_path) -> None:
    columns = _good()
    columns["stroke_m"][7] = float("nan")
    log = read_log(_write(tmp_path, "gappy.csv", columns))
    assert np.isnan(log.stroke_m[7]) and len(log) == 50


def test_bad_free_names_are_parameter_errors(drop_log) -> None:
    with pytest.raises(hopper.ParameterError, match="friction_static"):
        identify([drop_log], ["friction_static"], START)
    with pytest.raises(ValueError, match="at least one"):
        identify([drop_log], [], START)


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "hopper.cli", "identify", *args], capture_output=True, text=True, timeout=300
    )


def test_cli_makes_a_log_fits_it_and_plots(tmp_path) -> None:
    log = tmp_path / "drop.parquet"
    made = run(
        "--make-log",
        str(log),
        "--duration",
        "2",
        "--perturb",
        "dynamic_friction_n=+30%,static_friction_n=+30%",
    )
    assert made.returncode == 0, made.stderr
    out, png = tmp_path / "fitted.toml", tmp_path / "fit.png"
    fit = run(
        str(log),
        "--free",
        "dynamic_friction_n,stop_damping_n_s_m",
        "--out",
        str(out),
        "--plot",
        str(png),
        "--json",
    )
    assert fit.returncode == 0, fit.stderr
    data = json.loads(fit.stdout)
    assert data["identifiable"] == [True, True]
    assert data["values"][0] == pytest.approx(3.9, rel=0.05)
    assert hopper.Params.from_toml(out).dynamic_friction_n == pytest.approx(data["values"][0])
    import matplotlib.image

    assert matplotlib.image.imread(png).std() > 0.05


def test_cli_plan_and_errors(tmp_path) -> None:
    plan = run("--plan")
    assert plan.returncode == 0 and "drop test" in plan.stdout and "open-loop hops" in plan.stdout
    assert json.loads(run("--plan", "--json").stdout)[0]["name"] == "drop"
    bad = _write(tmp_path, "bad.csv", {**_good(), "t_s": [1000 * t for t in _good()["t_s"]]})
    err = run(str(bad), "--free", "dynamic_friction_n", "--out", str(tmp_path / "x.toml"))
    assert err.returncode == 2 and "milliseconds" in err.stderr and len(err.stderr.splitlines()) == 1
    err = run(str(bad), "--out", str(tmp_path / "x.toml"))
    assert err.returncode == 2 and "--free" in err.stderr


@pytest.mark.parametrize(
    ("option", "value", "name"),
    [
        ("threads", -2, "threads"),
        ("ir_cutoff_hz", -5.0, "ir_cutoff_hz"),
        ("ir_cutoff_hz", float("nan"), "ir_cutoff_hz"),
        ("max_rse", -1.0, "max_rse"),
        ("max_rse", float("nan"), "max_rse"),
        ("rtol", 0.0, "rtol"),
    ],
)
def test_bad_fit_options_are_parameter_errors(option: str, value: float, name: str) -> None:
    log = record_log(START, "drop", seed=1, duration_s=0.5)
    with pytest.raises(hopper.ParameterError, match=name) as info:
        identify([log], ["dynamic_friction_n"], START, **{option: value})
    assert info.value.name == name


def test_an_ir_cutoff_of_zero_means_no_filter() -> None:
    from hopper.identify.segments import filter_alpha

    assert filter_alpha(0.0, 0.002) == 1.0
    assert 0.0 < filter_alpha(30.0, 0.002) < 1.0


@pytest.mark.parametrize(
    ("args", "option"),
    [
        (["--threads", "-2"], "--threads"),
        (["--ir-cutoff-hz", "-5"], "--ir-cutoff-hz"),
        (["--ir-cutoff-hz", "nan"], "--ir-cutoff-hz"),
        (["--max-rse", "-1"], "--max-rse"),
        (["--max-rse", "0"], "--max-rse"),
    ],
)
def test_cli_rejects_bad_fit_options_naming_them(tmp_path, capsys, args: list[str], option: str) -> None:
    from hopper.cli import main

    log = tmp_path / "drop.csv"
    record_log(START, "drop", seed=1, duration_s=0.5, path=log)
    out = tmp_path / "fitted.toml"
    try:
        code = main(["identify", str(log), "--free", "dynamic_friction_n", "--out", str(out), *args])
    except SystemExit as exit_:  # a number argparse's own type check refuses: usage and one error line
        code = exit_.code
        err = capsys.readouterr().err
        assert f"error: argument {option}:" in err and err.count("error:") == 1, err
    else:
        err = capsys.readouterr().err
        assert err.startswith(f"hopper: error: {option}:") and len(err.splitlines()) == 1, err
    assert code == 2
    assert not out.exists()


# Input validation: a bad argument is a ParameterError naming it, never a TypeError from deep
# inside or a silent NaN result.


@pytest.fixture(scope="module")
def short_log() -> RunLog:
    return record_log(START, "drop", seed=1, duration_s=0.5)


@pytest.mark.parametrize(
    "horizons",
    [(float("nan"),), (float("inf"),), (2.0,), (0.0,), (-0.1,), (0.5, 1.5), (), "x", None, 0.5, ("a",)],
)
def test_bad_horizons_are_named(short_log: RunLog, horizons) -> None:
    with pytest.raises(hopper.ParameterError, match="horizons") as info:
        identify([short_log], ["dynamic_friction_n"], START, max_nfev=2, horizons=horizons)
    assert info.value.name == "horizons"


def test_one_log_and_one_free_name_need_no_list(short_log: RunLog) -> None:
    one = identify(short_log, "dynamic_friction_n", START, max_nfev=2, horizons=[1.0])
    listed = identify([short_log], ["dynamic_friction_n"], START, max_nfev=2, horizons=(1.0,))
    assert one.free == ["dynamic_friction_n"]
    np.testing.assert_array_equal(one.values, listed.values)
    assert all(np.isfinite(v) for v in one.rms.values())


@pytest.mark.parametrize(
    ("args", "kwargs", "name"),
    [
        (("LOG", ["dynamic_friction_n"], None), {}, "params"),
        (("LOG", ["dynamic_friction_n"], "default"), {}, "params"),
        ((None, ["dynamic_friction_n"], START), {}, "logs"),
        (([None], ["dynamic_friction_n"], START), {}, "logs"),
        (([], ["dynamic_friction_n"], START), {}, "logs"),
        (("LOG", 3, START), {}, "free"),
        (("LOG", [3], START), {}, "free"),
        (("LOG", ["dynamic_friction_n"], START), {"max_nfev": float("nan")}, "max_nfev"),
        (("LOG", ["dynamic_friction_n"], START), {"max_nfev": 0}, "max_nfev"),
        (("LOG", ["dynamic_friction_n"], START), {"max_nfev": "x"}, "max_nfev"),
        (("LOG", ["dynamic_friction_n"], START), {"max_rse": "x"}, "max_rse"),
        (("LOG", ["dynamic_friction_n"], START), {"f_scale": float("nan")}, "f_scale"),
        (("LOG", ["dynamic_friction_n"], START), {"f_scale": 0.0}, "f_scale"),
        (("LOG", ["dynamic_friction_n"], START), {"loss": "quadratic"}, "loss"),
        (("LOG", ["dynamic_friction_n"], START), {"threads": "x"}, "threads"),
        (("LOG", ["dynamic_friction_n"], START), {"rtol": "x"}, "rtol"),
        (("LOG", ["dynamic_friction_n"], START), {"ir_cutoff_hz": "x"}, "ir_cutoff_hz"),
        (("LOG", ["dynamic_friction_n"], START), {"restart_uncertainty": "no"}, "restart_uncertainty"),
        (("LOG", ["dynamic_friction_n"], START), {"valve": None}, "valve"),
    ],
)
def test_bad_identify_arguments_are_named(short_log: RunLog, args: tuple, kwargs: dict, name: str) -> None:
    args = tuple(short_log if a == "LOG" else a for a in args)
    with pytest.raises(hopper.ParameterError, match=name) as info:
        identify(*args, **{"max_nfev": 2, **kwargs})
    assert info.value.name == name


def _log(**columns) -> RunLog:
    base = {"t_s": [0.0, 0.002, 0.004], "stroke_m": [0.1] * 3, "body_height_m": [0.3] * 3, "valve": [0, 0, 0]}
    return RunLog(**{**base, **columns})


@pytest.mark.parametrize(
    ("columns", "match", "name"),
    [
        ({"stroke_m": [0.1, float("inf"), 0.1]}, r"stroke_m is infinite at row 1", "stroke_m"),
        (
            {"body_height_m": [0.3, 0.3, -float("inf")]},
            r"body_height_m is infinite at row 2",
            "body_height_m",
        ),
        ({"valve": [0.5, 0.0, 0.0]}, r"valve has codes 0\.5 \(first at row 0\)", "valve"),
        ({"valve": [0, 1, 3]}, r"valve has codes 3 \(first at row 2\)", "valve"),
        ({"valve": [0.0, float("nan"), 0.0]}, r"valve is missing at row 1", "valve"),
        ({"t_s": [[0.0, 0.002, 0.004]]}, "t_s must be one-dimensional", "t_s"),
        ({"stroke_m": [0.1, 0.1]}, "column stroke_m", "stroke_m"),
    ],
)
def test_validate_rejects_infinite_readings_and_unknown_valve_codes(
    columns: dict, match: str, name: str
) -> None:
    from hopper.identify import validate

    with pytest.raises(hopper.ParameterError, match=match) as info:
        validate(_log(**columns))
    assert info.value.name == name


def test_a_log_built_from_lists_holds_arrays_and_validates() -> None:
    from hopper.identify import validate

    log = validate(_log(stroke_m=[0.1, float("nan"), 0.1]))  # NaN: a missing reading
    assert isinstance(log.t_s, np.ndarray) and log.t_s.dtype == np.float64
    assert isinstance(log.valve, np.ndarray) and len(log) == 3
    assert log.valve_changes()[0].size == 0


@pytest.mark.parametrize(
    ("columns", "name"),
    [
        ({"t_s": None}, "t_s"),
        ({"stroke_m": ["a", "b", "c"]}, "stroke_m"),
        ({"valve": [True, False, True]}, "valve"),
    ],
)
def test_a_log_column_that_is_not_numbers_is_named(columns: dict, name: str) -> None:
    with pytest.raises(hopper.ParameterError, match=name) as info:
        _log(**columns)
    assert info.value.name == name


def test_validate_and_the_log_functions_name_a_non_log() -> None:
    from hopper.identify import validate

    with pytest.raises(hopper.ParameterError, match="log must be") as info:
        validate(None)  # type: ignore[arg-type]
    assert info.value.name == "log"
    with pytest.raises(hopper.ParameterError, match="path"):
        read_log(None)  # type: ignore[arg-type]
    with pytest.raises(hopper.ParameterError, match="log must be"):
        write_log(None, "x.csv")  # type: ignore[arg-type]
    with pytest.raises(hopper.ParameterError, match="log must be"):
        Replayer(None, START)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"duration_s": "x"}, "duration_s"),
        ({"height_m": "x"}, "height_m"),
        ({"dropout": "x"}, "dropout"),
        ({"dropout": float("nan")}, "dropout"),
        ({"dropout": 1.0}, "dropout"),
        ({"controls": "x"}, "controls"),
        ({"controls": [0.13, float("nan")]}, "controls"),
        ({"controls": []}, "controls"),
        ({"seed": 2**70}, "seed"),
        ({"seed": -(2**63) - 1}, "seed"),
        ({"seed": 1.5}, "seed"),
        ({"sensors": "x"}, "sensors"),
        ({"path": 3}, "path"),
        ({"experiment": "jump"}, "experiment"),
        ({"experiment": 1}, "experiment"),
        ({"params": None}, "params"),
    ],
)
def test_bad_record_log_arguments_are_named(kwargs: dict, name: str) -> None:
    args = {"params": START, "experiment": "hops", "duration_s": 0.1, **kwargs}
    with pytest.raises(hopper.ParameterError, match=name) as info:
        record_log(**args)
    assert info.value.name == name


def test_record_log_takes_the_seeds_simulate_takes() -> None:
    # As hopper.simulate: an integer in [-2^63, 2^64), taken modulo 2^64.
    a = record_log(START, "drop", seed=-1, duration_s=0.2, dropout=0.1)
    b = record_log(START, "drop", seed=2**64 - 1, duration_s=0.2, dropout=0.1)
    np.testing.assert_array_equal(a.stroke_m, b.stroke_m)
    assert record_log(START, "drop", seed=-(2**63), duration_s=0.1).t_s.size > 0
    one = record_log(START, "hops", seed=3, duration_s=1.0, controls=0.13)
    listed = record_log(START, "hops", seed=3, duration_s=1.0, controls=np.array([0.13]))
    np.testing.assert_array_equal(one.stroke_m, listed.stroke_m)


@pytest.mark.parametrize("column", ["t_s", "stroke_m", "body_height_m", "valve"])
def test_write_log_refuses_an_extra_column_overwriting_a_standard_one(tmp_path, column: str) -> None:
    log = _log()
    with pytest.raises(hopper.ParameterError, match="extra") as info:
        write_log(log, tmp_path / "run.csv", extra={column: np.zeros(3)})
    assert info.value.name == "extra"
    assert not (tmp_path / "run.csv").exists()


@pytest.mark.parametrize("extra", ["x", [1, 2, 3], 5, {1: np.zeros(3)}, {"hop": np.zeros(2)}])
def test_write_log_checks_its_extra_columns(tmp_path, extra) -> None:
    with pytest.raises(hopper.ParameterError, match="extra") as info:
        write_log(_log(), tmp_path / "run.csv", extra=extra)
    assert info.value.name == "extra"


def test_write_log_still_appends_a_new_extra_column(tmp_path) -> None:
    path = write_log(_log(), tmp_path / "run.csv", extra={"hop": np.array([0, 0, 1], dtype=np.int64)})
    assert path.read_text().splitlines()[0] == "t_s,stroke_m,body_height_m,valve,hop"
    np.testing.assert_array_equal(read_log(path).t_s, [0.0, 0.002, 0.004])


# Regressions from review.


def test_a_drop_from_between_one_and_two_centimetres_fits() -> None:
    # No reading clears 2 cm: the release height falls back to the first readings (it crashed in
    # lowpass of an empty array).
    from hopper.identify.replay import lowpass

    assert lowpass(np.zeros(0), 0.5).shape == (0,)
    # record_log refuses drops under 2 cm; a device's log may still start there.
    from hopper import _core
    from hopper.control import Sensors

    raw = _core.record_experiment(
        START, "drop", duration_s=1.0, height_m=0.015, controls=[0.13], sensors=Sensors().as_tuple(), seed=1
    )
    log = RunLog(raw["t_s"], raw["stroke_m"], raw["body_height_m"], raw["valve"], source="d15.csv")
    result = identify(log, ["ground_damping_n_s_m"], START, max_nfev=5, horizons=(1.0,))
    assert np.all(np.isfinite(result.values))
    assert Replayer(log, START).segments.initial_foot_height_m == pytest.approx(0.015, abs=3e-3)


def test_record_log_takes_a_numpy_integer_seed() -> None:
    log = record_log(START, "drop", seed=np.int64(3), duration_s=0.5)
    assert json.loads(log.metadata["experiment"])["seed"] == 3


def test_write_log_csv_keeps_extra_float_columns_and_nan(tmp_path) -> None:
    path = write_log(_log(), tmp_path / "run.csv", extra={"x": [0.5, float("nan"), 2.0], "n": [1, 2, 3]})
    rows = path.read_text().splitlines()
    assert rows[1].endswith(",0.5,1") and rows[2].endswith(",nan,2"), rows


def test_a_fit_stopped_by_max_nfev_is_warned(short_log: RunLog) -> None:
    result = identify(short_log, ["dynamic_friction_n"], START.replace(dynamic_friction_n=4.0), max_nfev=1)
    assert any("max_nfev" in w for w in result.warnings), result.warnings


def test_the_cli_prints_the_solver_message(tmp_path, capsys) -> None:
    from hopper.cli import main

    log = tmp_path / "drop.csv"
    record_log(START, "drop", seed=1, duration_s=0.5, path=log)
    assert (
        main(["identify", str(log), "--free", "dynamic_friction_n", "--out", str(tmp_path / "f.toml")]) == 0
    )
    assert "solver: " in capsys.readouterr().out


def test_a_log_the_start_cannot_replay_is_named(short_log: RunLog, monkeypatch) -> None:
    import hopper.identify.fit as fit_module
    from hopper.identify.replay import Response

    class Failing(Replayer):
        def responses(self, params_list, motion_each=None, initial_heights_m=None):  # type: ignore[no-untyped-def]
            out = super().responses(params_list, motion_each, initial_heights_m)
            if self.log.source == "broken.csv":
                nan = np.full(len(self.log), np.nan)
                return [Response(nan, nan, nan, "diverged") for _ in out]
            return out

    broken = record_log(START, "drop", seed=2, duration_s=0.5)
    broken.source = "broken.csv"
    monkeypatch.setattr(fit_module, "Replayer", Failing)
    with pytest.raises(hopper.ParameterError, match="broken.csv") as info:
        identify([short_log, broken], ["dynamic_friction_n"], START, max_nfev=2)
    assert info.value.name == "logs"


def test_to_dict_emits_null_for_non_finite_numbers(short_log: RunLog) -> None:
    result = identify(short_log, ["dynamic_friction_n"], START, max_nfev=2, horizons=(1.0,))
    result.rms = {k: float("nan") for k in result.rms}
    result.cost = float("inf")
    text = json.dumps(result.to_dict(), allow_nan=False)
    assert json.loads(text)["cost"] is None


def test_the_fit_plot_survives_a_failed_replay(short_log: RunLog, tmp_path) -> None:
    from hopper.identify.plot import fit_response
    from hopper.identify.replay import Response

    result = identify(short_log, ["dynamic_friction_n"], START, max_nfev=2, horizons=(1.0,))
    nan = np.full(len(short_log), np.nan)
    result.responses = [Response(nan, nan, nan, "failed")]
    fit_response(result, tmp_path / "fit.png")
    assert (tmp_path / "fit.png").stat().st_size > 0


@pytest.mark.parametrize(
    ("option", "make"),
    [
        ("--out", lambda d: ["--out", str(d / "missing" / "f.toml")]),
        ("--out", lambda d: ["--out", str(d)]),
        ("--plot", lambda d: ["--out", str(d / "f.toml"), "--plot", str(d / "missing" / "fit.png")]),
        ("--plot", lambda d: ["--out", str(d / "f.toml"), "--plot", str(d)]),
    ],
)
def test_cli_checks_out_and_plot_before_the_fit(tmp_path, capsys, monkeypatch, option: str, make) -> None:
    import hopper.identify.fit as fit_module
    from hopper.cli import main

    def no_fit(*args, **kwargs):  # type: ignore[no-untyped-def]
        raise AssertionError("the fit ran before the output paths were checked")

    monkeypatch.setattr(fit_module, "identify", no_fit)
    log = tmp_path / "drop.csv"
    record_log(START, "drop", seed=1, duration_s=0.5, path=log)
    code = main(["identify", str(log), "--free", "dynamic_friction_n", *make(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2 and "the fit ran" not in err, err
    assert err.startswith("hopper: error: --out:" if option == "--out" else "hopper: error: plot:"), err
    assert not (tmp_path / "f.toml").exists()


def test_the_log_must_start_with_both_readings(tmp_path) -> None:
    log = record_log(START, "drop", seed=1, duration_s=0.5)
    late = RunLog(log.t_s, log.stroke_m.copy(), log.body_height_m, log.valve, source="late.csv")
    late.stroke_m[:10] = np.nan  # 20 ms without the encoder
    with pytest.raises(hopper.ParameterError, match="late.csv: the log must start with both readings"):
        Replayer(late, START)
    Replayer(RunLog(log.t_s, np.r_[np.nan, log.stroke_m[1:]], log.body_height_m, log.valve), START)
    # The first readings put the foot under the ground (the encoder below its top stop).
    n = 200
    under = RunLog(
        0.002 * np.arange(n),
        np.r_[np.full(3, -0.05), np.zeros(n - 3)],
        np.full(n, START.body_cog_offset_m - 0.01),
        np.zeros(n, dtype=np.int8),
        source="under.csv",
    )
    with pytest.raises(hopper.ParameterError, match="under.csv: the log must start") as info:
        identify(under, ["dynamic_friction_n"], START, max_nfev=2)
    assert info.value.name == "log"


def test_record_log_refuses_a_drop_too_low_to_tell_from_standing() -> None:
    with pytest.raises(hopper.ParameterError, match="height_m") as info:
        record_log(START, "drop", duration_s=0.2, height_m=0.005)
    assert info.value.name == "height_m"
    record_log(START, "hops", duration_s=0.2, height_m=0.0)  # the height is a drop's only


def test_a_csv_log_with_a_byte_order_mark_reads(tmp_path) -> None:
    path = tmp_path / "excel.csv"
    columns = _good()
    lines = [",".join(columns)] + [",".join(map(str, row)) for row in zip(*columns.values(), strict=True)]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8-sig")
    assert len(read_log(path)) == 50


def test_the_table_prints_no_relative_error_at_a_bound(short_log: RunLog) -> None:
    result = identify(short_log, ["dynamic_friction_n"], START, max_nfev=2, horizons=(1.0,))
    result.values = np.zeros(1)
    result.identifiable, result.reasons = [False], ["at a bound of its physical range"]
    assert "n/a" in result.table() and "e+" not in result.table().splitlines()[1]


def test_a_parameter_held_by_a_relation_between_fields_is_not_identifiable(drop_log: RunLog) -> None:
    """The truth's dynamic friction (3.9 N) lies above the start's static friction (3.5 N), which
    the dynamic level may not pass: the fit ends against that relation, not at the optimum, and
    must not report a small standard error as an identified value."""
    start = START.replace(static_friction_n=3.5)
    result = identify(drop_log, ["dynamic_friction_n"], start)
    assert result.values[0] == pytest.approx(3.5, abs=0.01)
    assert result.identifiable == [False]
    assert "relation between fields" in result.reasons[0]
    assert "n/a" in result.table().splitlines()[1]


@pytest.mark.parametrize("control", [-1.0, 9.0, 0.1501])
def test_record_log_refuses_a_trigger_stroke_outside_the_cylinder(control: float) -> None:
    with pytest.raises(hopper.ParameterError, match="controls") as info:
        record_log(START, "hops", duration_s=0.2, controls=[0.13, control])
    assert info.value.name == "controls"


# In duty mode the first hop from rest reaches 1 cm: the noise of its measured apex state, which
# the next hop restarts from, leaves 5 times the encoder's noise in the residual.
@pytest.mark.parametrize(
    ("variable", "law", "setpoint_m", "rtol", "misfit"),
    [("stroke", "pd", 0.2, 5e-3, 4.0), ("duty", "pid", 0.15, 2e-2, 6.0)],
)
def test_a_closed_loop_log_of_the_sim_plant_gives_back_its_robot(
    tmp_path, variable: str, law: str, setpoint_m: float, rtol: float, misfit: float
) -> None:
    """The sim plant samples at each change of the commanded valve (the hop cycle's commands and
    the PWM's edges), as a device samples at the tick of each change, so its log shows them at
    their times: a fit of a closed-loop run recovers the plant's ground damping and valve delay,
    and the residual stays near the encoder's noise (sampled at the ticks alone, the stroke-mode
    fit was 2 % off and 26 times the noise, the duty-mode one 4 % and 31 times)."""
    from hopper.hil import RunLog as HilLog
    from hopper.hil import SimPlant, make_controller, run_control

    plant = START.replace(ground_damping_n_s_m=100.0, valve_delay_s=0.010)
    path = tmp_path / "run.parquet"
    with HilLog(path, source="sim") as log:
        controller = make_controller(law, plant, setpoint_m, variable)
        run = run_control(SimPlant(plant, control_variable=variable), controller, 12, log=log)
    assert run.status == "ok"
    result = identify([read_log(path)], ["ground_damping_n_s_m", "valve_delay_s"], START)
    np.testing.assert_allclose(result.values, [100.0, 0.010], rtol=rtol)
    assert not result.warnings, result.warnings
    assert result.rms["log0.stroke_m"] < misfit * 1e-4 / np.sqrt(12)


def test_the_reported_cost_is_the_objective_the_fit_minimised(hops_log) -> None:
    """With the robust loss, the plain sum of squares at the fit may exceed the start's (it did
    from the truth: 3776 -> 3777); the reported cost is the loss the fit minimised."""
    from scipy.optimize import least_squares

    from hopper.identify.fit import _objective

    rng = np.random.default_rng(0)
    r = rng.normal(0.0, 4.0, 500)
    for loss in ("linear", "soft_l1", "huber", "cauchy", "arctan"):
        # Residuals that do not depend on x: scipy's reported cost is its loss of r.
        expected = least_squares(lambda x: r + 0.0 * x[0], [0.0], loss=loss, f_scale=3.0, max_nfev=1).cost
        assert _objective(r, loss, 3.0) == pytest.approx(expected, rel=1e-12), loss
    result = identify([hops_log], ["ground_damping_n_s_m"], TRUTH)  # from the truth itself
    assert result.cost <= result.start_cost


@pytest.mark.parametrize("offset_m", [0.05, 0.5])
def test_a_log_that_puts_the_standing_foot_below_the_ground_is_refused(offset_m: float) -> None:
    # A wrong IR offset: taken as the robot standing, it was fitted to a stroke residual of
    # thousands of times the noise.
    log = record_log(TRUTH, "hops", seed=5, duration_s=1.0)
    shifted = RunLog(log.t_s, log.stroke_m, log.body_height_m - offset_m, log.valve)
    with pytest.raises(hopper.ParameterError, match="below the ground") as info:
        identify([shifted], ["ground_damping_n_s_m"], hopper.Params.default())
    assert info.value.name == "log"


def test_perturb_takes_choices_by_name_and_only_parameters() -> None:
    from hopper.identify.cli import parse_perturb

    p = hopper.Params.default()
    assert parse_perturb(p, ["hose_flow_regime=turbulent"]).to_dict()["hose_flow_regime"] == "turbulent"
    for spec, message in (
        ("replace=3", "unknown parameter 'replace'"),
        ("hose_flow_regime=+30%", "a choice"),
    ):
        with pytest.raises(ValueError, match=message):
            parse_perturb(p, [spec])


def test_output_paths_are_checked_before_the_work(tmp_path) -> None:
    from hopper.cli import main

    log = tmp_path / "drop.parquet"
    assert main(["identify", "--make-log", str(log), "--duration", "0.5"]) == 0
    for args in (
        ["identify", "--make-log", str(tmp_path / "nodir" / "x.parquet")],
        ["identify", "--make-log", str(tmp_path / "x.txt")],
        ["identify", str(log), "--free", "ground_damping_n_s_m", "--out", str(tmp_path / "fit.txt")],
        ["identify", str(log), "--free", "ground_damping_n_s_m", "--out", "/proc/fit.toml"],
    ):
        assert main(args) == 2, args
    with pytest.raises(IsADirectoryError, match="is a folder, not a log file"):
        read_log(tmp_path)


@pytest.mark.parametrize(
    "name", ["pwm_frequency_hz", "duty_cycle", "control_stroke_min_m", "pressurise_stroke_m"]
)
def test_a_setting_a_replay_does_not_use_is_not_fitted(name: str) -> None:
    # It used to be "fitted": unchanged, an infinite standard error, flagged "at a bound".
    log = record_log(TRUTH, "hops", seed=5, duration_s=1.0)
    with pytest.raises(hopper.ParameterError, match="a replay of logged valve commands does not use") as info:
        identify([log], [name], hopper.Params.default())
    assert info.value.name == "free"


# Standard errors, the Jacobian and the options that reach the fit (mutation-testing survivors).


def test_the_standard_errors_cover_the_truth_of_a_drop_and_hops_fit(
    drop_and_hops_fit: Identification,
) -> None:
    """Every identifiable parameter lies within 4 standard errors (in the parameter's own units,
    not the fit's scaled ones) of the plant's value."""
    result = drop_and_hops_fit
    assert sum(result.identifiable) >= 4
    for name, value, se, ok in zip(
        result.free, result.values, result.std_errors, result.identifiable, strict=True
    ):
        if ok:
            truth = float(getattr(TRUTH, name))
            assert abs(value - truth) < 4.0 * se, (
                f"{name}: {value:.6g} is {abs(value - truth) / se:.1f} se off"
            )


def test_the_standard_error_does_not_depend_on_the_start_value() -> None:
    """The fit works on parameters scaled by their start values; its standard error, reported in
    the parameter's units, must not change with a start 10 times larger (in scaled units it would
    be 10 times smaller)."""
    log = record_log(START.replace(ground_damping_n_s_m=87.5), "drop", seed=3, duration_s=1.5)
    near, far = (
        identify([log], ["ground_damping_n_s_m"], START.replace(ground_damping_n_s_m=start))
        for start in (62.5, 625.0)
    )
    np.testing.assert_allclose(far.values, near.values, rtol=1e-3)
    np.testing.assert_allclose(far.std_errors, near.std_errors, rtol=0.05)
    assert 0.5 < near.std_errors[0] < 20.0, near.std_errors  # units of N s/m, not of the start value


def _channels(*sizes: int) -> list:
    from hopper.identify.fit import Channel

    return [Channel(f"c{k}", 0, np.arange(n), np.zeros(n), 1.0) for k, n in enumerate(sizes)]


def test_the_covariance_inflates_each_channel_for_its_lag_one_autocorrelation() -> None:
    """f = (1 + rho)/(1 - rho): about 3 for residuals of an AR(1) process with rho = 0.5, 1 for
    white ones (and for negatively correlated ones, never below 1)."""
    from hopper.identify.fit import _covariance

    rng = np.random.default_rng(7)
    m = 20000
    J = rng.normal(size=(m, 1))
    white = rng.normal(size=m)
    ar = np.empty(m)
    ar[0] = white[0]
    for k in range(1, m):
        ar[k] = 0.5 * ar[k - 1] + np.sqrt(1.0 - 0.25) * white[k]

    def plain(r: np.ndarray) -> float:  # s^2 (J'J)^-1, no inflation
        return float(np.mean(r**2) * m / (m - 1) / (J[:, 0] @ J[:, 0]))

    correlated = _covariance(J, ar, _channels(m))[0][0, 0] / plain(ar)
    rho = float(ar[:-1] @ ar[1:] / (ar @ ar))
    assert rho == pytest.approx(0.5, abs=0.03)
    assert correlated == pytest.approx((1.0 + rho) / (1.0 - rho), rel=1e-9)
    assert 2.6 < correlated < 3.4
    assert _covariance(J, white, _channels(m))[0][0, 0] / plain(white) == pytest.approx(1.0, abs=0.05)
    alternating = np.where(np.arange(m) % 2 == 0, 1.0, -1.0)
    assert _covariance(J, alternating, _channels(m))[0][0, 0] == pytest.approx(plain(alternating), rel=1e-12)


def test_the_covariance_is_the_sandwich_of_each_channels_noise() -> None:
    """Two channels, each informing one parameter, with residual variances 4 and 1 (alternating
    signs: no inflation): the variances are each channel's s^2 / (J_c'J_c), not (J'J)^-1."""
    from hopper.identify.fit import _covariance

    rng = np.random.default_rng(3)
    m = 400
    J = np.zeros((2 * m, 2))
    J[:m, 0] = rng.normal(size=m)
    J[m:, 1] = 3.0 * rng.normal(size=m)
    signs = np.where(np.arange(m) % 2 == 0, 1.0, -1.0)
    r = np.concatenate([2.0 * signs, signs])
    cov, sv = _covariance(J, r, _channels(m, m))
    dof = 2 * m / (2 * m - 2)
    expected = np.diag([4.0 * dof / (J[:m, 0] @ J[:m, 0]), 1.0 * dof / (J[m:, 1] @ J[m:, 1])])
    np.testing.assert_allclose(cov, expected, rtol=1e-10, atol=1e-15)
    # Residuals twice as large: four times the variance.
    np.testing.assert_allclose(_covariance(J, 2.0 * r, _channels(m, m))[0], 4.0 * expected, rtol=1e-10)
    np.testing.assert_allclose(sv, [1.0, 1.0])


def test_a_parameter_pushed_against_its_upper_bound_is_not_identifiable() -> None:
    """The plant's valve port is twice the start's: with the port fixed, the discharge
    coefficient would need 1.64, above its physical maximum of 1 (which lies within 10 times the
    start value, so the fit keeps it as a bound). It ends there, flagged, even with a lax
    max_rse."""
    plant = START.replace(valve_port_area_m2=2.0 * START.valve_port_area_m2)
    log = record_log(plant, "hops", seed=7, duration_s=2.0)
    result = identify([log], ["discharge_coefficient"], START, max_rse=10.0)
    assert result.values[0] == pytest.approx(1.0, abs=1e-9)
    assert result.identifiable == [False]
    assert result.reasons == ["at a bound of its physical range"]
    assert "n/a" in result.table().splitlines()[1]


def _objective_of(log: RunLog, start: hopper.Params, free: list[str], restarts: bool = True):  # type: ignore[no-untyped-def]
    from hopper.identify.fit import _bounds, _Objective

    scale = np.array([abs(float(getattr(start, n))) for n in free])
    lo, hi = _bounds(free, scale)
    obj = _Objective([Replayer(log, start, restarts=restarts)], start, free, scale)
    return obj, np.ones(len(free)), lo, hi


def test_the_jacobian_differences_backwards_where_the_forward_step_breaks_a_relation(
    short_log: RunLog,
) -> None:
    """Dynamic friction equal to static: the forward step is an invalid set, so that column is
    the backward difference (f(x) - f(x - h)) / h, with its sign, and the others stay forward."""
    from hopper.identify.fit import FD_STEP

    start = START.replace(dynamic_friction_n=float(START.static_friction_n))
    free = ["dynamic_friction_n", "stop_damping_n_s_m"]
    obj, x, lo, hi = _objective_of(short_log, start, free)
    J = obj.jac(x, lo, hi)
    assert obj.one_sided == {0}
    base = obj.fun(x)
    back = obj.evaluate([x - FD_STEP * np.eye(2)[0]])[0]
    forward = obj.evaluate([x + FD_STEP * np.eye(2)[1]])[0]
    backward_column = (base - back) / FD_STEP
    assert np.linalg.norm(backward_column) > 1.0, "the drop's residuals must depend on dynamic friction"
    np.testing.assert_allclose(J[:, 0], backward_column, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(J[:, 1], (forward - base) / FD_STEP, rtol=1e-12, atol=1e-9)


def test_a_drops_release_height_error_reaches_the_covariance(short_log: RunLog) -> None:
    """With no apex restarts, a drop's only restart-state uncertainty is its release height:
    moved by its standard error, the replay changes, and so the covariance it adds is positive."""
    from hopper.identify.fit import _restart_covariance

    obj, x, lo, hi = _objective_of(short_log, START, ["ground_damping_n_s_m"], restarts=False)
    seg = obj.replayers[0].segments
    assert seg.restart_times_s.size == 0 and seg.initial_sigma_m > 0.0
    r = obj.fun(x)
    cov = _restart_covariance(obj, x, obj.jac(x, lo, hi), r)
    assert cov.shape == (1, 1) and cov[0, 0] > 0.0


def test_the_lowpass_starts_at_the_first_sample() -> None:
    from hopper.identify.replay import lowpass

    np.testing.assert_allclose(lowpass(np.full(10, 0.3), 0.2), 0.3, rtol=1e-12)
    x = np.array([[1.0, 1.0, 2.0], [-0.5, 0.0, 0.0]])
    expected = np.empty_like(x)
    expected[:, 0] = x[:, 0]
    for k in range(1, 3):
        expected[:, k] = expected[:, k - 1] + 0.2 * (x[:, k] - expected[:, k - 1])
    np.testing.assert_allclose(lowpass(x, 0.2), expected, rtol=1e-12)


def test_the_cli_passes_the_ir_cutoff_and_max_rse_to_the_fit(tmp_path, monkeypatch) -> None:
    import hopper.identify.fit as fit_module
    from hopper.cli import main

    real = fit_module.identify
    seen: list[dict] = []

    def spy(*args, **kwargs):  # type: ignore[no-untyped-def]
        seen.append(kwargs)
        return real(*args, **{**kwargs, "max_nfev": 2, "horizons": (1.0,)})

    monkeypatch.setattr(fit_module, "identify", spy)
    log = tmp_path / "drop.csv"
    record_log(START, "drop", seed=1, duration_s=0.5, path=log)
    out = tmp_path / "f.toml"
    args = ["identify", str(log), "--free", "dynamic_friction_n", "--out", str(out)]
    assert main([*args, "--ir-cutoff-hz", "0", "--max-rse", "0.5"]) == 0
    assert len(seen) == 1
    assert seen[0]["ir_cutoff_hz"] == 0.0 and seen[0]["max_rse"] == 0.5, seen[0]
    assert out.exists()
