"""Sweeps: validation before work, determinism across threads and chunks, resume after a kill, Dask."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from ctrl_c import default_ctrl_c

import hopper
from hopper import sweep
from hopper.errors import ParameterError

SPEC = {
    "base": "default",
    "hops": 4,
    "seed": 9,
    "controls": [0.125, 0.14],
    "initial_foot_height_m": [0.0],
    "samples": 3,
    "chunk_runs": 5,
    "grid": {"supply_pressure_pa": [2.2e5, 2.5e5]},
    "random": {
        "body_mass_kg": {"dist": "relative", "width": 0.1},
        "static_friction_n": {"dist": "uniform", "low": 3.5, "high": 4.5},
    },
}


def rows(path: Path) -> dict[str, np.ndarray]:
    table = sweep.read(path)
    return {name: table.column(name).to_numpy() for name in table.column_names if name != "status"}


def assert_same(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def test_spec_counts_runs_and_draws_per_run() -> None:
    spec = sweep.SweepSpec.from_dict(SPEC)
    assert spec.n_runs == 2 * 2 * 1 * 3 and spec.n_chunks == 3
    params, control, height, values = spec.run(7)
    # Run 7 = grid point 1, control 0, sample 1.
    assert values["supply_pressure_pa"] == 2.5e5 and control == 0.125 and height == 0.0
    assert params.supply_pressure_pa == 2.5e5
    assert abs(values["body_mass_kg"] / 1.3 - 1.0) <= 0.1
    assert spec.run(7) == spec.run(7)
    assert spec.run(7)[3] != spec.run(8)[3]


def test_loguniform_and_normal_draws_follow_their_distributions() -> None:
    """Many runs of a seeded spec (only the draws, nothing simulated): a log-uniform parameter over
    two decades is uniform in its logarithm, a normal one has the spec's mean and std and stays in
    its +-6 std support. Tolerances are 5 standard errors of n = 10,000 independent draws."""
    n = 10_000
    low, high, mean, std = 1e-3, 1e-1, 1.3, 0.05
    spec = sweep.SweepSpec.from_dict(
        {
            "hops": 1,
            "seed": 5,
            "controls": [0.13],
            "samples": n,
            "random": {
                "valve_delay_s": {"dist": "loguniform", "low": low, "high": high},
                "body_mass_kg": {"dist": "normal", "mean": mean, "std": std},
            },
        }
    )
    assert spec.n_runs == n
    runs = [spec.run(i) for i in range(n)]
    delay = np.array([values["valve_delay_s"] for _, _, _, values in runs])
    mass = np.array([values["body_mass_kg"] for _, _, _, values in runs])
    assert runs[7][0].valve_delay_s == delay[7] and runs[7][0].body_mass_kg == mass[7]  # applied
    assert np.all((low <= delay) & (delay <= high))
    # ln(delay) is uniform over a width w = ln(100): its sample median has a standard error of
    # w / (2 sqrt(n)), so the median is sqrt(low high) = 0.01 within a factor exp(5 w / (2 sqrt(n)))
    # = 1.12, nowhere near the uniform's (low + high) / 2 = 0.0505.
    width = math.log(high / low)
    assert abs(math.log(np.median(delay) / math.sqrt(low * high))) < 5 * width / (2 * math.sqrt(n))
    # Each decade holds half the draws (a uniform draw would put 9 % in the first): binomial
    # standard error sqrt(0.25 / n).
    assert abs(np.mean(delay < 1e-2) - 0.5) < 5 * math.sqrt(0.25 / n)
    # Normal: the mean within 5 standard errors std / sqrt(n), the sample std within 5 of its
    # standard error std / sqrt(2 (n - 1)); never beyond the 6-std clip.
    assert abs(mass.mean() - mean) < 5 * std / math.sqrt(n)
    assert abs(mass.std(ddof=1) - std) < 5 * std / math.sqrt(2 * (n - 1))
    assert np.all(np.abs(mass - mean) <= 6 * std)


def test_results_do_not_depend_on_threads_or_chunks(tmp_path) -> None:
    sweep.run_sweep(SPEC, tmp_path / "a", threads=1, quiet=True)
    sweep.run_sweep(SPEC, tmp_path / "b", threads=2, quiet=True)
    sweep.run_sweep({**SPEC, "chunk_runs": 12}, tmp_path / "c", threads=2, quiet=True)
    a = rows(tmp_path / "a")
    assert a["run"].size == 12 * 4
    assert_same(a, rows(tmp_path / "b"))
    assert_same(a, rows(tmp_path / "c"))
    # And equal to the runs done one by one.
    spec = sweep.SweepSpec.from_dict(SPEC)
    params, control, height, _ = spec.run(10)
    alone = hopper.simulate(params, hops=4, control=control, initial_foot_height_m=height)
    np.testing.assert_array_equal(a["apex_foot_height_m"][a["run"] == 10], alone.hops["apex_foot_height_m"])


def test_resume_completes_exactly_the_missing_chunks(tmp_path) -> None:
    full = tmp_path / "full"
    sweep.run_sweep(SPEC, full, quiet=True)
    part = tmp_path / "part"
    report = sweep.run_sweep(SPEC, part, quiet=True)
    (part / "part-000001.parquet").unlink()
    (part / "part-000002.parquet.tmp-123").write_bytes(b"half a file")  # an older version's name
    (part / ".part-000002.parquet.tmp-124").write_bytes(b"half a file")
    with pytest.raises(ParameterError, match="resume"):
        sweep.run_sweep(SPEC, part, quiet=True)
    report = sweep.run_sweep(SPEC, part, resume=True, quiet=True)
    assert report.chunks_run == 1 and report.chunks_skipped == 2
    assert_same(rows(full), rows(part))
    assert not [p.name for p in part.iterdir() if "tmp-" in p.name]
    with pytest.raises(ParameterError, match="different sweep"):
        sweep.run_sweep({**SPEC, "seed": 10}, part, resume=True, quiet=True)
    # The same sweep in other chunks is named as such, with the chunk size to resume with.
    chunk = SPEC.get("chunk_runs", 256)
    with pytest.raises(ParameterError, match=f"in chunks of {chunk} runs, not 7: resume it with") as info:
        sweep.run_sweep({**SPEC, "chunk_runs": 7}, part, resume=True, quiet=True)
    assert info.value.name == "out" and not str(info.value).startswith("sweep spec")


def test_reading_a_sweep_whose_last_partial_chunk_is_missing_says_it_is_unfinished(tmp_path) -> None:
    # 12 runs in chunks of 5: the third part holds 2 runs; without it the sweep is unfinished.
    report = sweep.run_sweep(SPEC, tmp_path / "out", quiet=True)
    assert report.runs == 12 and report.chunks_run == 3
    (tmp_path / "out" / "part-000002.parquet").unlink()
    with pytest.raises(ParameterError, match="1 of 3 parts are missing") as info:
        sweep.read(tmp_path / "out")
    assert info.value.name == "out"
    assert sorted(set(sweep.read(tmp_path / "out", allow_partial=True).column("run").to_pylist())) == list(
        range(10)
    )


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"grid": {"leg_mas_kg": [1.0]}}, "grid.leg_mas_kg"),
        ({"grid": {"body_mass_kg": []}}, "grid.body_mass_kg"),
        ({"random": {"body_mass_kg": {"dist": "relative", "width": -0.1}}}, "random.body_mass_kg"),
        ({"random": {"body_mass_kg": {"dist": "normal", "mean": 1.3, "std": 0.5}}}, "random.body_mass_kg"),
        (
            {"random": {"discharge_coefficient": {"dist": "uniform", "low": 0.5, "high": 1.2}}},
            "discharge_coefficient",
        ),
        ({"random": {"body_mass_kg": {"dist": "gamma"}}}, "random.body_mass_kg"),
        ({"hops": 0}, "hops"),
        ({"controls": [float("nan")]}, "controls"),
        ({"colour": "red"}, "colour"),
        ({"method": "euler"}, "method"),
        # Relations between fields, at a grid point inside the list or at a random support's end.
        ({"grid": {"polytropic_chamber": [1.2, 1.6, 1.3]}}, "grid.polytropic_chamber"),
        (
            {"random": {"static_friction_n": {"dist": "uniform", "low": 1.0, "high": 5.0}}},
            "random.static_friction_n",
        ),
        # Each end valid alone (static 3.2 N over the base's 3 N sliding, sliding 3.4 N under the
        # base's 4 N static), but not together: the pairs are checked too.
        (
            {
                "random": {
                    "static_friction_n": {"dist": "uniform", "low": 3.2, "high": 4.5},
                    "dynamic_friction_n": {"dist": "uniform", "low": 2.5, "high": 3.4},
                }
            },
            "random.",
        ),
        # Wrong types and sizes, named rather than a TypeError or a crash.
        ({"rtol": [1e-6]}, "rtol"),
        ({"rtol": "fast"}, "rtol"),
        ({"controls": ["0.13"]}, "controls"),
        ({"controls": [True]}, "controls"),
        ({"random": {"body_mass_kg": {"dist": "uniform", "low": [1], "high": 2}}}, "random.body_mass_kg.low"),
        ({"random": {"body_mass_kg": {"dist": "uniform", "low": "1", "high": 2}}}, "random.body_mass_kg.low"),
        ({"seed": 2**64}, "seed"),
        ({"hops": 10**12}, "hops"),
        ({"hops": 100_000, "chunk_runs": 1000}, "chunk_runs"),
        ({"initial_foot_height_m": [1e9]}, "initial_foot_height_m"),
        ({"initial_foot_height_m": {"dist": "uniform", "low": 0, "high": 1e9}}, "initial_foot_height_m"),
        ({"base": 3}, "base"),
        # A value listed twice would only repeat the same deterministic runs.
        ({"grid": {"body_mass_kg": [1.2, 1.3, 1.2]}}, "grid.body_mass_kg"),
        ({"controls": [0.13, 0.14, 0.13]}, "controls"),
        ({"initial_foot_height_m": [0.1, 0.1]}, "initial_foot_height_m"),
        # A relative spread of a parameter that is 0 in the base is 0 in every run.
        ({"random": {"duty_cycle_min": {"dist": "relative", "width": 0.1}}}, "random.duty_cycle_min"),
    ],
)
def test_bad_specs_are_rejected_before_any_work(tmp_path, change, field) -> None:
    with pytest.raises(ParameterError, match=field.replace(".", r"\.")):
        sweep.run_sweep({**SPEC, **change}, tmp_path / "never", quiet=True)
    assert not (tmp_path / "never").exists()


LONG_SPEC = textwrap.dedent(
    """
    base = "default"
    hops = 30
    seed = 4
    controls = [0.125, 0.13, 0.135, 0.14]
    samples = 60
    chunk_runs = 8
    [random.body_mass_kg]
    dist = "relative"
    width = 0.1
    """
)


def _sweep_process(spec: Path, out: Path, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "hopper.cli", "sweep", str(spec), "--out", str(out), "--quiet", *extra],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=default_ctrl_c,
    )


def _wait_for_parts(out: Path, n: int, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    while len(list(out.glob("part-*.parquet"))) < n:
        assert time.monotonic() < deadline, "the sweep wrote no parts"
        time.sleep(0.05)


@pytest.mark.slow
def test_the_spec_picks_the_integration_method(tmp_path) -> None:
    by_method = {}
    for method in ("auto", "rodas5p"):
        sweep.run_sweep({**SPEC, "method": method}, tmp_path / method, quiet=True)
        by_method[method] = sweep.read(tmp_path / method).column("apex_foot_height_m").to_numpy()
    # The same robots to within the tolerance, by different methods (not bit for bit).
    diff = np.abs(by_method["auto"] - by_method["rodas5p"])
    assert 0 < diff.max() < 1e-4, diff.max()
    many = hopper.simulate_many([hopper.Params.default()] * 2, hops=3, control=0.13, method="rodas5p")
    one = hopper.simulate(hopper.Params.default(), hops=3, control=0.13, method="rodas5p")
    np.testing.assert_array_equal(many[1].hops["apex_foot_height_m"], one.hops["apex_foot_height_m"])


@pytest.mark.parametrize("seed", [1, 2])
def test_a_killed_sweep_resumes_to_the_same_rows(tmp_path, seed: int) -> None:
    """Killed at a random point (seeded: after a drawn number of parts, plus a drawn delay that
    usually lands inside a chunk's write), the resumed sweep has exactly the reference rows."""
    spec = tmp_path / "spec.toml"
    # 150 chunks: long enough (a few seconds) that the kill comes before the end.
    spec.write_text(LONG_SPEC.replace("samples = 60", "samples = 300"))
    reference = tmp_path / "reference"
    sweep.run_sweep(sweep.SweepSpec.from_toml(spec), reference, quiet=True)
    out = tmp_path / "killed"
    proc = _sweep_process(spec, out)
    # Mid-sweep: the 150 chunks take seconds, far longer than the poll interval and the delay.
    draw = np.random.default_rng(seed)
    parts = int(draw.integers(2, 20))
    _wait_for_parts(out, parts)
    time.sleep(float(draw.uniform(0.0, 0.03)))
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=30)
    assert parts <= len(list(out.glob("part-*.parquet"))) < 150, "the kill came after the end"
    resumed = _sweep_process(spec, out, "--resume")
    _, err = resumed.communicate(timeout=300)
    assert resumed.returncode == 0, err
    assert_same(rows(reference), rows(out))


def test_ctrl_c_stops_a_sweep_within_a_second_and_leaves_valid_parts(tmp_path) -> None:
    spec = tmp_path / "spec.toml"
    spec.write_text(LONG_SPEC.replace("samples = 60", "samples = 600"))
    out = tmp_path / "interrupted"
    proc = _sweep_process(spec, out)
    _wait_for_parts(out, 2)
    sent = time.monotonic()
    proc.send_signal(signal.SIGINT)
    try:
        _, err = proc.communicate(timeout=30)
    finally:
        proc.kill()
        proc.wait()
    assert time.monotonic() - sent < 1.5
    assert proc.returncode != 0, err
    # An unfinished sweep is not read as if it were the whole: only when asked.
    with pytest.raises(ParameterError, match="unfinished sweep") as info:
        sweep.read(out)
    assert info.value.name == "out"
    table = sweep.read(out, allow_partial=True)
    assert table.num_rows > 0
    assert np.all(np.isfinite(table.column("apex_foot_height_m").to_numpy()))


@pytest.mark.slow
def test_a_dask_cluster_gives_the_local_result(tmp_path) -> None:
    import distributed  # a declared test dependency (pyproject's test extra): a broken install fails

    local = tmp_path / "local"
    sweep.run_sweep(SPEC, local, quiet=True)
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        with distributed.Client(cluster) as client:
            assert len(client.scheduler_info()["workers"]) == 2
            report = sweep.run_sweep(SPEC, tmp_path / "dask", scheduler=cluster.scheduler_address, quiet=True)
            # Sweeps of the same spec at once into other folders, one with other chunks: Dask
            # runs a task key once per cluster, so the keys must not be shared.
            with ThreadPoolExecutor(3) as pool:
                jobs = [
                    pool.submit(sweep.run_sweep, spec, tmp_path / name, scheduler=client, quiet=True)
                    for name, spec in (("a", SPEC), ("b", SPEC), ("c", {**SPEC, "chunk_runs": 3}))
                ]
                reports = [job.result() for job in jobs]
    assert report.chunks_run == 3
    assert_same(rows(local), rows(tmp_path / "dask"))
    assert [r.chunks_run for r in reports] == [3, 3, 4]
    for name in "abc":
        assert_same(rows(local), rows(tmp_path / name))


def test_cli_sweep_prints_a_summary(tmp_path) -> None:
    spec = tmp_path / "spec.toml"
    spec.write_text(LONG_SPEC.replace("samples = 60", "samples = 2"))
    out = subprocess.run(
        [sys.executable, "-m", "hopper.cli", "sweep", str(spec), "--out", str(tmp_path / "o"), "--json"],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ},
    )
    assert out.returncode == 0, out.stderr
    assert '"hops_written": 240' in out.stdout
    bad = subprocess.run(
        [sys.executable, "-m", "hopper.cli", "sweep", str(spec), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert bad.returncode == 2 and "resume" in bad.stderr


RANDOM_CONTROLS = {
    "base": "default",
    "hops": 6,
    "seed": 4,
    "samples": 12,
    "chunk_runs": 5,
    "random_controls": {"low": 0.12, "high": 0.145},
    "initial_foot_height_m": {"dist": "uniform", "low": 0.0, "high": 0.3},
}


def test_random_controls_and_heights_are_drawn_per_run_and_reproducible(tmp_path: Path) -> None:
    spec = sweep.SweepSpec.from_dict(RANDOM_CONTROLS)
    controls = spec.run_controls(3)
    assert len(controls) == 6 and len(set(controls)) == 6
    assert all(0.12 <= u <= 0.145 for u in controls)
    assert spec.run_controls(3) == controls and spec.run_controls(4) != controls
    heights = [spec.run(i)[2] for i in range(12)]
    assert all(0.0 <= h <= 0.3 for h in heights) and len(set(heights)) == 12
    sweep.run_sweep(spec, tmp_path / "one", threads=1, quiet=True)
    sweep.run_sweep({**RANDOM_CONTROLS, "chunk_runs": 7}, tmp_path / "two", threads=2, quiet=True)
    a, b = rows(tmp_path / "one"), rows(tmp_path / "two")
    assert_same(a, b)
    np.testing.assert_allclose(a["control"][a["run"] == 3], controls[: int((a["run"] == 3).sum())])


def test_random_controls_are_drawn_independently_of_the_heights_and_parameters() -> None:
    # The controls come from a stream of their own: drawn from the run's stream, the first control
    # would repeat the release height's draw (or the first parameter's) in every run.
    spec = sweep.SweepSpec.from_dict(
        {
            **RANDOM_CONTROLS,
            "samples": 200,
            "random": {"body_mass_kg": {"dist": "uniform", "low": 1.2, "high": 1.4}},
        }
    )
    first = np.array([(spec.run_controls(i)[0] - 0.12) / 0.025 for i in range(200)])
    heights = np.array([spec.run(i)[2] / 0.3 for i in range(200)])
    masses = np.array([(spec.run(i)[3]["body_mass_kg"] - 1.2) / 0.2 for i in range(200)])
    for draws in (heights, masses):
        assert abs(np.corrcoef(first, draws)[0, 1]) < 0.3
        assert not np.isclose(first, draws, atol=1e-9).any()


@pytest.mark.parametrize(
    "change, name",
    [
        ({"random_controls": {"low": 0.2, "high": 0.1}}, "random_controls"),
        ({"random_controls": [0.1, 0.2]}, "random_controls"),
        ({"controls": [0.13]}, "random_controls"),
        ({"initial_foot_height_m": {"dist": "uniform", "low": -0.1, "high": 0.3}}, "initial_foot_height_m"),
    ],
)
def test_bad_random_controls_are_named(change: dict, name: str) -> None:
    with pytest.raises(ParameterError, match=name):
        sweep.SweepSpec.from_dict({**RANDOM_CONTROLS, **change})


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs os.fork (POSIX)")
def test_parallel_batches_work_in_a_forked_child() -> None:
    """A rayon pool does not survive a fork (torch data loaders and multiprocessing fork): its
    threads are not copied. hopper caches one pool per thread count and process, so the parent's
    batch leaves a 2-thread pool cached; the forked child's batch of the same thread count must not
    reuse that copy (it would hang or crash) but build its own, and give the parent's results."""
    import warnings

    p = hopper.Params.default()
    parent = hopper.simulate_many([p] * 4, hops=3, control=0.14, threads=2)
    read, write = os.pipe()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # 3.12+: fork of a threaded process
        pid = os.fork()
    if pid == 0:  # the child: report the apexes through the pipe, never return into pytest
        code = 1
        try:
            runs = hopper.simulate_many([p] * 4, hops=3, control=0.14, threads=2)
            os.write(write, np.concatenate([r.hops["apex_foot_height_m"] for r in runs]).tobytes())
            code = 0
        finally:
            os._exit(code)
    os.close(write)
    deadline = time.monotonic() + 60
    while (done := os.waitpid(pid, os.WNOHANG))[0] == 0:
        if time.monotonic() > deadline:
            os.kill(pid, signal.SIGKILL)
            pytest.fail("the forked child hung")
        time.sleep(0.05)
    data = os.read(read, 1 << 16)
    os.close(read)
    assert os.waitstatus_to_exitcode(done[1]) == 0
    expected = np.concatenate([r.hops["apex_foot_height_m"] for r in parent])
    np.testing.assert_array_equal(np.frombuffer(data, dtype=np.float64), expected)


def test_runs_that_finish_no_hop_keep_a_row_with_their_status_and_error(tmp_path) -> None:
    spec = {
        "hops": 3,
        "controls": [0.13],
        "grid": {"supply_pressure_pa": [1.05e5, 2.4e5], "stop_stiffness_n_m": [1e-3, 1e5]},
    }
    report = sweep.run_sweep(spec, tmp_path / "out", quiet=True)
    table = sweep.read(tmp_path / "out")
    run, hop = table.column("run").to_numpy(), table.column("hop").to_numpy()
    # The report counts hops, not the rows that keep a hopless run's status.
    assert report.hops_written == (hop >= 0).sum() == 3 and table.num_rows == 6
    status, error = table.column("status").to_pylist(), table.column("error").to_pylist()
    assert sorted(set(run)) == [0, 1, 2, 3]
    by_run = {r: [i for i in range(len(run)) if run[i] == r] for r in range(4)}
    # Runs 0 and 2: standing on a soft stop, the body's weight leaves no chamber volume (refused
    # before the first step); 1: too little supply pressure.
    for r, expected in ((0, "failed"), (1, "stalled"), (2, "failed")):
        (i,) = by_run[r]
        assert hop[i] == -1 and status[i] == expected
        assert np.isnan(table.column("apex_foot_height_m")[i].as_py())
    assert "leaves no chamber" in error[by_run[0][0]] and error[by_run[1][0]] is None
    assert [hop[i] for i in by_run[3]] == [0, 1, 2]
    assert {status[i] for i in by_run[3]} == {"completed"} and {error[i] for i in by_run[3]} == {None}


def test_a_copied_spec_runs_its_own_fields(tmp_path) -> None:
    spec = sweep.SweepSpec.from_dict(SPEC)
    changed = replace(spec, hops=2, seed=99)
    assert changed.digest() != spec.digest()
    sweep.run_sweep(changed, tmp_path / "copy", quiet=True)
    sweep.run_sweep({**SPEC, "hops": 2, "seed": 99}, tmp_path / "dict", quiet=True)
    assert_same(rows(tmp_path / "copy"), rows(tmp_path / "dict"))
    with pytest.raises(ParameterError, match="max_in_flight"):
        sweep.run_sweep(SPEC, tmp_path / "never", scheduler="tcp://127.0.0.1:1", max_in_flight=0, quiet=True)


def test_the_digest_follows_the_base_files_values_not_its_path(tmp_path) -> None:
    first = tmp_path / "first"
    first.mkdir()
    (first / "robot.toml").write_text('base = "default"\nbody_mass_kg = 1.4\n')
    (first / "spec.toml").write_text(
        'base = "robot.toml"\nhops = 2\ncontrols = [0.13]\nsamples = 4\nchunk_runs = 2\n'
    )
    out = first / "out"
    sweep.run_sweep(sweep.SweepSpec.from_toml(first / "spec.toml"), out, quiet=True)
    reference = rows(out)
    # The whole folder moved: the same sweep, so it resumes.
    moved = tmp_path / "moved"
    first.rename(moved)
    (moved / "out" / "part-000001.parquet").unlink()
    report = sweep.run_sweep(
        sweep.SweepSpec.from_toml(moved / "spec.toml"), moved / "out", resume=True, quiet=True
    )
    assert report.chunks_run == 1
    assert_same(reference, rows(moved / "out"))
    # The base file edited: a different sweep, refused.
    (moved / "out" / "part-000001.parquet").unlink()
    (moved / "robot.toml").write_text('base = "default"\nbody_mass_kg = 1.5\n')
    with pytest.raises(ParameterError, match="different sweep"):
        sweep.run_sweep(
            sweep.SweepSpec.from_toml(moved / "spec.toml"), moved / "out", resume=True, quiet=True
        )


def test_a_resume_after_an_upgrade_is_a_different_sweep(tmp_path, monkeypatch) -> None:
    """The digest holds the hopper version: a folder written by another version is not resumed, so
    one sweep never mixes the rows of two versions (the parts already there are left alone)."""
    out = tmp_path / "out"
    sweep.run_sweep(SPEC, out, quiet=True)
    (out / "part-000001.parquet").unlink()
    kept = sorted(p.name for p in out.glob("part-*"))
    spec = sweep.SweepSpec.from_dict(SPEC)
    before = spec.digest()
    # `digest` reads the version from the compiled core, as `sweep._core.__version__`.
    monkeypatch.setattr(sweep._core, "__version__", sweep._core.__version__ + ".post1")
    assert spec.digest() != before
    with pytest.raises(ParameterError, match="holds a different sweep") as refused:
        sweep.run_sweep(SPEC, out, resume=True, quiet=True)
    assert refused.value.name == "out"
    assert sorted(p.name for p in out.glob("part-*")) == kept
    # Back on the version that wrote it, the same folder resumes.
    monkeypatch.undo()
    assert spec.digest() == before
    assert sweep.run_sweep(SPEC, out, resume=True, quiet=True).chunks_run == 1


def test_a_sweep_that_cannot_start_leaves_no_folder_to_resume(tmp_path, monkeypatch) -> None:
    import distributed  # noqa: F401  (the scheduler path needs it; a declared test dependency)

    out = tmp_path / "out"
    with pytest.raises(ParameterError, match="threads"):
        sweep.run_sweep(SPEC, out, threads=100_000, quiet=True)
    monkeypatch.setattr(sweep, "CONNECT_TIMEOUT", "1s")
    with pytest.raises(ParameterError, match="scheduler"):
        sweep.run_sweep(SPEC, out, scheduler="tcp://127.0.0.1:1", quiet=True)
    assert not out.exists()
    sweep.run_sweep(SPEC, out, quiet=True)  # the corrected call starts afresh
    assert sweep.read(out).num_rows > 0


def test_an_output_path_that_is_a_file_or_under_one_is_named(tmp_path) -> None:
    a_file = tmp_path / "a_file"
    a_file.write_text("keep me")
    for out in (a_file, a_file / "sub"):
        with pytest.raises(ParameterError, match="out: ") as err:
            sweep.run_sweep(SPEC, out, quiet=True)
        assert err.value.name == "out"
    assert a_file.read_text() == "keep me"


def test_a_chunk_write_that_fails_midway_leaves_no_part_and_resumes(tmp_path, monkeypatch) -> None:
    """The writer of the 2nd part writes half a file to the path it was given, then fails (a full
    disk, a killed worker): the sweep raises, no part of that chunk exists (it went to a temporary
    name), the parts that exist are complete, and a resume gives the rows of an uninterrupted run."""
    import io

    import pyarrow.parquet as pq

    reference = tmp_path / "reference"
    sweep.run_sweep(SPEC, reference, quiet=True)
    real_write = pq.write_table
    calls: list[str] = []

    def half_then_fail(table, where, *args, **kwargs):
        calls.append(str(where))
        if len(calls) == 2:
            buffer = io.BytesIO()
            real_write(table, buffer, *args, **kwargs)
            data = buffer.getvalue()
            Path(where).write_bytes(data[: len(data) // 2])
            raise OSError(28, "No space left on device (simulated)")
        return real_write(table, where, *args, **kwargs)

    out = tmp_path / "out"
    monkeypatch.setattr(pq, "write_table", half_then_fail)
    with pytest.raises(OSError, match="simulated"):
        sweep.run_sweep(SPEC, out, quiet=True)
    monkeypatch.setattr(pq, "write_table", real_write)
    assert len(calls) == 2
    # The half file is gone at once, and was hidden while it lived (dataset readers skip dot
    # files): a reader of the folder never counts it.
    assert not [p.name for p in out.iterdir() if "tmp-" in p.name]
    assert all(Path(c).name.startswith(".part-") for c in calls), calls
    parts = sorted(p.name for p in out.glob("part-*.parquet"))
    assert parts == ["part-000000.parquet"], parts
    for part in out.glob("part-*.parquet"):
        pq.read_table(part)  # complete: reads back
    report = sweep.run_sweep(SPEC, out, resume=True, quiet=True)
    assert report.chunks_run == 2 and report.chunks_skipped == 1
    assert not list(out.glob("*.tmp-*"))
    assert_same(rows(reference), rows(out))


def test_a_dask_sweep_keeps_at_most_max_in_flight_tasks_per_worker(tmp_path, monkeypatch) -> None:
    """`max_in_flight` bounds the tasks outstanding per worker (docs/sweep.md): with one worker and
    `max_in_flight=1`, a sweep of 20 chunks never has more than one task submitted and not done.
    Every submit counts the futures submitted before it that are not yet done, plus itself."""
    import distributed

    spec = {**SPEC, "hops": 2, "controls": [0.13], "samples": 20, "chunk_runs": 1, "grid": {}}
    local = tmp_path / "local"
    sweep.run_sweep(spec, local, quiet=True)
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None
    ) as cluster:
        with distributed.Client(cluster) as client:
            real_submit = client.submit
            futures: list[distributed.Future] = []
            outstanding: list[int] = []

            def counting_submit(*args, **kwargs):
                outstanding.append(sum(not f.done() for f in futures) + 1)
                future = real_submit(*args, **kwargs)
                futures.append(future)
                return future

            monkeypatch.setattr(client, "submit", counting_submit)
            report = sweep.run_sweep(spec, tmp_path / "dask", scheduler=client, max_in_flight=1, quiet=True)
    assert report.chunks_run == 20 and len(futures) == 20
    assert max(outstanding) <= 1, outstanding
    assert_same(rows(local), rows(tmp_path / "dask"))


def test_a_corrupt_spec_marker_is_named(tmp_path) -> None:
    out = tmp_path / "out"
    sweep.run_sweep(SPEC, out, quiet=True)
    marker = next(p for p in out.iterdir() if p.suffix == ".json")
    marker.write_text(marker.read_text()[:20])  # a crash mid-write of the old, non-atomic marker
    with pytest.raises(ParameterError, match="not readable JSON") as err:
        sweep.run_sweep(SPEC, out, resume=True, quiet=True)
    assert err.value.name == "out"


# Input validation: a bad argument is a ParameterError naming it, never a KeyError from the
# Parquet schema, a "math domain error" or a silent run outside the sweep.


@pytest.mark.parametrize("chunk", [3, 5, 2**70, -1, 1.5, "x", True, None])
def test_a_chunk_outside_the_spec_is_named(tmp_path, chunk) -> None:
    spec = sweep.SweepSpec.from_dict(SPEC)
    assert spec.n_chunks == 3
    with pytest.raises(ParameterError, match="chunk") as info:
        sweep.run_chunk(spec.to_dict(inline_base=True), str(tmp_path), chunk)
    assert info.value.name == "chunk"
    assert not any(tmp_path.iterdir())


def test_run_chunk_writes_the_last_chunk(tmp_path) -> None:
    spec = sweep.SweepSpec.from_dict(SPEC)
    assert sweep.run_chunk(spec.to_dict(inline_base=True), str(tmp_path), spec.n_chunks - 1) == 2 * 4
    with pytest.raises(ParameterError, match="out"):
        sweep.run_chunk(spec.to_dict(inline_base=True), None, 0)  # type: ignore[arg-type]


@pytest.mark.parametrize("index", [-1, 12, 10**6, 1.5, "x", True])
def test_a_run_index_outside_the_spec_is_named(index) -> None:
    spec = sweep.SweepSpec.from_dict(SPEC)
    assert spec.n_runs == 12
    for method in (spec.run, spec.run_controls):
        with pytest.raises(ParameterError, match="index") as info:
            method(index)
        assert info.value.name == "index"
    assert spec.run(11)[1] == 0.14


@pytest.mark.parametrize(
    ("args", "kwargs", "name"),
    [
        (("loguniform", -1.0, 2.0), {}, "low"),
        (("loguniform", 0.0, 2.0), {}, "low"),
        (("uniform", 2.0, 1.0), {}, "low"),
        (("uniform", float("nan"), 1.0), {}, "low"),
        (("uniform", 0.0, "1"), {}, "high"),
        (("normal",), {"mean": 1.0, "std": 0.0}, "std"),
        (("normal",), {"mean": float("inf"), "std": 1.0}, "mean"),
        (("relative",), {"width": 1.5}, "width"),
        (("relative",), {}, "width"),
        (("gamma",), {}, "dist"),
    ],
)
def test_a_distribution_checks_its_own_parameters(args: tuple, kwargs: dict, name: str) -> None:
    with pytest.raises(ParameterError, match=name) as info:
        sweep.Distribution(*args, **kwargs)
    assert info.value.name == name


def test_the_spec_reports_a_distributions_check_under_its_label() -> None:
    bad = {"random": {"body_mass_kg": {"dist": "loguniform", "low": -1.0, "high": 2.0}}}
    with pytest.raises(ParameterError, match=r"random\.body_mass_kg: loguniform needs low > 0") as info:
        sweep.SweepSpec.from_dict({**SPEC, **bad})
    assert info.value.name == "random.body_mass_kg"
    draw = sweep.Distribution("loguniform", 1.0, 2.0).draw(np.random.default_rng(0), 0.0)
    assert 1.0 <= draw <= 2.0


@pytest.mark.parametrize(
    ("call", "name"),
    [
        (lambda out: sweep.run_sweep(None, out), "spec"),  # type: ignore[arg-type]
        (lambda out: sweep.run_sweep([1, 2], out), "spec"),  # type: ignore[arg-type]
        (lambda out: sweep.run_sweep(SPEC, None), "out"),  # type: ignore[arg-type]
        (lambda out: sweep.run_sweep(SPEC, out, scheduler=1), "scheduler"),  # type: ignore[arg-type]
        (lambda out: sweep.run_sweep(SPEC, out, scheduler=""), "scheduler"),
        (lambda out: sweep.run_sweep(SPEC, out, resume="x"), "resume"),  # type: ignore[arg-type]
        (lambda out: sweep.run_sweep(SPEC, out, quiet=None), "quiet"),  # type: ignore[arg-type]
        (lambda out: sweep.SweepSpec.from_dict(None), "spec"),  # type: ignore[arg-type]
        (lambda out: sweep.SweepSpec.from_toml(None), "path"),  # type: ignore[arg-type]
        (lambda out: sweep.read(None), "out"),  # type: ignore[arg-type]
        (lambda out: sweep.iter_runs(None), "spec"),  # type: ignore[arg-type]
    ],
)
def test_bad_sweep_arguments_are_named_before_any_work(tmp_path, call, name: str) -> None:
    out = tmp_path / "never"
    with pytest.raises(ParameterError, match=name) as info:
        call(out)
    assert info.value.name == name
    assert not out.exists()


def test_iter_runs_takes_a_spec_or_its_dict() -> None:
    spec = sweep.SweepSpec.from_dict(SPEC)
    from_dict = list(sweep.iter_runs(SPEC))
    assert len(from_dict) == spec.n_runs
    assert from_dict == list(sweep.iter_runs(spec))


def test_a_base_file_that_cannot_be_read_is_a_parameter_error_naming_base(tmp_path) -> None:
    with pytest.raises(ParameterError, match="No such file or directory") as info:
        sweep.SweepSpec.from_dict({"base": str(tmp_path / "nosuch.toml"), "hops": 5, "controls": [0.13]})
    assert info.value.name == "base"


def test_reading_a_folder_that_does_not_exist_says_so(tmp_path) -> None:
    with pytest.raises(FileNotFoundError, match="no folder"):
        sweep.read(tmp_path / "nosuch")


def test_a_spec_file_with_a_syntax_error_names_the_file(tmp_path) -> None:
    path = tmp_path / "spec.toml"
    path.write_text("hops = 5\ncontrols = [0.13\n")
    with pytest.raises(ParameterError, match=r"spec\.toml: Unclosed array"):
        sweep.SweepSpec.from_toml(path)


def test_a_sweep_of_more_parts_than_a_folder_should_hold_is_refused_before_any_file(tmp_path) -> None:
    # 3.9e9 parts: checking which were done took for ever, after the folder had been made.
    with pytest.raises(ParameterError, match="3,906,250,000 parts, more than 1,000,000") as info:
        sweep.run_sweep({"hops": 2, "samples": 10**12}, tmp_path / "out", quiet=True)
    assert info.value.name == "samples"
    assert not (tmp_path / "out").exists()


def test_each_part_says_where_it_came_from(tmp_path) -> None:
    import pyarrow.parquet as pq

    spec = {"hops": 2, "controls": [0.12, 0.13, 0.14], "chunk_runs": 2}
    sweep.run_sweep(spec, tmp_path / "out", quiet=True)
    digest = sweep.SweepSpec.from_dict(spec).digest()
    second = pq.read_schema(tmp_path / "out" / "part-000001.parquet").metadata
    assert second[b"hopper.sweep_digest"] == digest.encode()
    assert second[b"hopper.version"] == hopper.__version__.encode()
    assert (second[b"hopper.chunk"], second[b"hopper.runs"]) == (b"1", b"2-2")
    whole = sweep.read(tmp_path / "out").schema.metadata
    assert whole[b"hopper.sweep_digest"] == digest.encode() and b"hopper.runs" not in whole


def test_a_part_of_another_sweep_in_the_folder_is_named(tmp_path) -> None:
    import shutil

    spec = {"hops": 2, "controls": [0.12, 0.13], "chunk_runs": 1}
    sweep.run_sweep(spec, tmp_path / "a", quiet=True)
    sweep.run_sweep({**spec, "seed": 3, "controls": [0.13, 0.14]}, tmp_path / "b", quiet=True)
    shutil.copy(tmp_path / "b" / "part-000001.parquet", tmp_path / "a" / "part-000001.parquet")
    with pytest.raises(ParameterError, match=r"part-000001\.parquet is a part of another sweep") as info:
        sweep.read(tmp_path / "a", allow_partial=True)
    assert info.value.name == "out"
