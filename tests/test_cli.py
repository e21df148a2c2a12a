"""The command line: the demo job, JSON output, and user errors as one line with exit status 2."""

from __future__ import annotations

import json
import platform
import subprocess
import sys
import time
from pathlib import Path

import matplotlib.image
import pytest
from ctrl_c import interrupt

import hopper

ROOT = Path(__file__).resolve().parents[1]


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "hopper.cli", *args], capture_output=True, text=True, timeout=300
    )


def test_demo_prints_a_table_and_saves_a_plot(tmp_path) -> None:
    out = run("demo", "--hops", "12", "--out", str(tmp_path))
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    rows = [line.split() for line in lines if line.split()[:1] and line.split()[0].isdigit()]
    assert [int(r[0]) for r in rows] == list(range(12)), out.stdout
    assert abs(float(rows[-1][4]) - 0.2) < 0.005, "the demo reaches its 0.2 m set-point"
    assert "settled after" in out.stdout
    for name in ("demo.png", "apex.png"):
        image = matplotlib.image.imread(tmp_path / name)
        assert image.shape[0] > 300 and image.shape[1] > 400
        assert image.std() > 0.05, "the plot is not blank"


def test_the_demo_says_when_the_robot_stops_hopping(tmp_path) -> None:
    """The `paper` preset (Table 1 with only the fixes that make it usable) stalls from rest."""
    out = run("demo", "--params", "paper", "--out", str(tmp_path))
    assert out.returncode == 0, out.stderr
    assert "status: stalled after 1 hop: the robot stopped hopping" in out.stdout, out.stdout
    assert "settled after" not in out.stdout


def test_simulate_json_is_machine_readable() -> None:
    out = run("simulate", "--hops", "3", "--control", "0.12", "--json")
    assert out.returncode == 0, out.stderr
    # Strict JSON: a missing value (no set-point) is null, never the bare NaN of Python's json.
    data = json.loads(out.stdout, parse_constant=lambda name: pytest.fail(f"{name} in the JSON"))
    assert data["status"] == "completed"
    assert len(data["hops"]["apex_foot_height_m"]) == 3
    assert data["hops"]["setpoint_m"] == [None, None, None]
    assert data["hops"]["hop"] == [0, 1, 2], "the hop index is an integer"


def test_simulate_picks_the_control_of_its_timing() -> None:
    # Touchdown timing's control is a duty cycle: the stroke timing's 0.14 m read as 14 % duty
    # used to stall the robot at once.
    out = run("simulate", "--timing", "touchdown", "--hops", "2", "--json")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert data["status"] == "completed" and data["hops"]["control"] == [1.0, 1.0]
    refused = run("simulate", "--timing", "closed", "--control", "0.3")
    assert refused.returncode == 2 and "takes no --control" in refused.stderr


def test_a_params_path_that_is_not_there_is_named_as_a_file(tmp_path) -> None:
    for spec in (str(tmp_path / "robot.toml"), "./default", "robot.txt"):
        out = run("params", spec)
        assert out.returncode == 2
        assert "No such file or directory" in out.stderr and "unknown preset" not in out.stderr, out.stderr
    out = run("simulate", "--params", str(tmp_path))
    assert out.returncode == 2 and "Is a directory" in out.stderr, out.stderr


def test_a_closed_pipe_ends_the_output_quietly() -> None:
    # 3000 rows are more than a pipe holds: the writer meets the closed pipe.
    command = f"{sys.executable} -m hopper.cli simulate --hops 3000 | head -n 1"
    out = subprocess.run(command, shell=True, capture_output=True, text=True, timeout=300)
    assert out.stdout.startswith(" hop"), out.stdout
    assert out.stderr == "", out.stderr


def test_user_errors_are_one_line_and_exit_2() -> None:
    for args in (
        ("simulate", "--set", "leg_mass_kg=-1"),
        ("simulate", "--params", "no-such-preset"),
        ("params", "--set", "bogus=1"),
    ):
        out = run(*args)
        assert out.returncode == 2, (args, out.stdout, out.stderr)
        assert out.stderr.count("\n") == 1 and out.stderr.startswith("hopper: error:"), out.stderr
        assert "Traceback" not in out.stderr


def test_params_prints_toml() -> None:
    out = run("params", "paper")
    assert out.returncode == 0
    # The shipped file with the comments on each fix of Table 1.
    assert "static_friction_n = 21.0" in out.stdout and "# printed K_x = 500 N/m" in out.stdout
    changed = run("params", "paper", "--set", "body_mass_kg=1.4")
    assert changed.returncode == 0 and "body_mass_kg = 1.4" in changed.stdout
    assert hopper.Params.from_toml_str(out.stdout) == hopper.Params.preset("paper")


def test_reproduce_writes_every_figure_and_the_report(tmp_path) -> None:
    out = run("reproduce", "--out", str(tmp_path), "--runs", "20")
    assert out.returncode == 0, out.stderr
    for name in (
        "fig3_pid_duty.png",
        "fig4_stroke_vibration.png",
        "fig5_p_vs_pd.png",
        "fig7_setpoint_steps.png",
        "montecarlo_settling.png",
    ):
        image = matplotlib.image.imread(tmp_path / name)
        assert image.std() > 0.05, name
    report = (tmp_path / "report.md").read_text()
    assert "| Fig 5: P vs PD" in report and "| PID, duty, 0.15 m |" in report
    assert "nan" not in report.lower()


def test_bench_prints_speed_beside_accuracy(capsys: pytest.CaptureFixture[str]) -> None:
    from hopper.cli import main

    assert main(["bench", "--runs", "4", "--hops", "3", "--threads", "1", "--repeats", "2", "--json"]) == 0
    (row,) = json.loads(capsys.readouterr().out)
    assert row["hops"] == 12 and row["hops_per_s"] > 0 and row["method"] == "auto"
    assert row["repeats"] == 2 and row["hops_per_s"] == pytest.approx(12 / row["seconds"])
    assert 0 < row["max_apex_error_m"] < 1e-4
    # Which build of the stepping loop ran, for the report (the CPU's flags decide it).
    cpuinfo = Path("/proc/cpuinfo")
    flags = cpuinfo.read_text().split() if cpuinfo.exists() else []
    if platform.machine() == "x86_64" and flags:
        assert row["stepping_loop"] == ("avx2+fma" if {"avx2", "fma"} <= set(flags) else "portable")
    else:
        assert row["stepping_loop"] in ("avx2+fma", "portable")
    args = ["bench", "--runs", "2", "--hops", "2", "--threads", "1", "--method", "rodas5p", "tsit5", "--json"]
    assert main(args) == 0
    assert [r["method"] for r in json.loads(capsys.readouterr().out)] == ["rodas5p", "tsit5"]


def test_bench_rejects_empty_work(capsys: pytest.CaptureFixture[str]) -> None:
    from hopper.cli import main

    for args in (["--runs", "0"], ["--repeats", "0"]):
        with pytest.raises(SystemExit) as exit_:
            main(["bench", *args])  # argparse: usage and one error line
        assert exit_.value.code == 2
        assert "must be an integer in [1, 10^9], got 0" in capsys.readouterr().err
    assert main(["bench", "--method", "euler"]) == 2
    assert "--method must be among" in capsys.readouterr().err


BAD_VALUES = {
    "0",
    "-3",
    "nan",
    "-1",
    "99999999999999999999999",
    "-0.1",
    "1.5",
    "1e300",
    "100000",
    "2000000000000",
}


@pytest.mark.parametrize(
    "args",
    [
        ("demo", "--hops", "0"),
        ("simulate", "--hops", "-3"),
        ("simulate", "--rtol", "nan"),
        ("reproduce", "--seed", "-1"),
        ("identify", "--make-log", "x.parquet", "--seed", "-1"),
        ("control", "--seed", "99999999999999999999999"),
        ("hil", "--pty", "--duration-s", "nan"),
        ("hil", "--pty", "--watchdog-ms", "-1"),
        ("dataset", "--randomise", "-0.1", "--out", "never"),
        ("dataset", "--randomise", "1.5", "--out", "never"),
        ("control", "--rate-hz", "1e300"),
        ("sweep", "examples/sweep.toml", "--out", "never", "--threads", "100000"),
        ("bench", "--runs", "2000000000000"),
    ],
)
def test_bad_numbers_are_argparse_errors(args: tuple[str, ...], tmp_path) -> None:
    out = subprocess.run(
        [sys.executable, "-m", "hopper.cli", *args], capture_output=True, text=True, timeout=60, cwd=ROOT
    )
    assert out.returncode == 2, (args, out.stderr)
    assert "Traceback" not in out.stderr and "error:" in out.stderr
    # The error names the offending option: the first one given a bad value in each case.
    bad = next(a for a, v in zip(args, args[1:], strict=False) if a.startswith("--") and v in BAD_VALUES)
    assert f"argument {bad}" in out.stderr, (args, out.stderr)


def test_ctrl_c_is_exit_130_with_one_line() -> None:
    child = interrupt(
        [sys.executable, "-m", "hopper.cli", "simulate", "--hops", "100000000"], lambda _: time.sleep(2.0)
    )
    assert child.returncode == 130, child.err
    assert child.err.startswith("hopper: interrupted") and child.err.count("\n") == 1, child.err


def test_a_pty_link_never_replaces_a_regular_file(tmp_path) -> None:
    precious = tmp_path / "robot.toml"
    precious.write_text("body_mass_kg = 1.3\n")
    out = run("hil", "--pty", "--pty-link", str(precious), "--duration-s", "0.1")
    assert out.returncode == 2, out.stderr
    assert "not a symbolic link" in out.stderr
    assert precious.read_text() == "body_mass_kg = 1.3\n"
    link = tmp_path / "device"
    out = run("hil", "--pty", "--pty-link", str(link), "--duration-s", "0.1", "--speed", "10")
    assert out.returncode == 0, out.stderr
    assert not link.is_symlink(), "the link goes with the device"


def test_a_broken_pipe_that_is_not_stdout_is_an_error(monkeypatch, capsys) -> None:
    import hopper.cli as cli

    def broken(args: object) -> int:
        raise BrokenPipeError(32, "Broken pipe (a socket)")

    monkeypatch.setattr(cli, "cmd_params", broken)
    assert cli.main(["params"]) == 2
    assert "Broken pipe (a socket)" in capsys.readouterr().err


def test_simulate_passes_its_height_and_tolerance_on(capsys: pytest.CaptureFixture[str]) -> None:
    import math

    from hopper.cli import main

    args = ["simulate", "--hops", "3", "--control", "0.13", "--height", "0.1", "--rtol", "1e-4", "--json"]
    assert main(args) == 0
    data = json.loads(capsys.readouterr().out)
    p = hopper.Params.default()
    want = hopper.simulate(p, hops=3, control=0.13, initial_foot_height_m=0.1, rtol=1e-4)
    assert data["status"] == want.status == "completed"
    assert sorted(data["hops"]) == sorted(want.hops)
    for name, values in want.hops.items():
        expected = [None if isinstance(v, float) and math.isnan(v) else v for v in values.tolist()]
        assert data["hops"][name] == expected, name
    # Both options change the hops: a command that dropped either would print other numbers.
    for other in ({"rtol": 1e-4}, {"initial_foot_height_m": 0.1}):
        hops = hopper.simulate(p, hops=3, control=0.13, **other).hops["apex_foot_height_m"].tolist()
        assert hops != data["hops"]["apex_foot_height_m"], other


def test_dataset_stores_its_seed_and_randomisation(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    from hopper import neural
    from hopper.cli import main

    out = tmp_path / "D"
    args = ["dataset", "--runs", "2", "--hops", "2", "--seed", "5", "--randomise", "0.1", "--out", str(out)]
    assert main([*args, "--threads", "1", "--quiet", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["runs"] == 2 and summary["hops"] == 4
    stored = json.loads((out / "_spec.json").read_text())["spec"]
    want = neural.dataset_spec(2, hops=2, seed=5, randomise=0.1)
    assert stored["seed"] == 5
    assert stored["random"] == want["random"] and stored["random"], "domain randomisation of +-10 %"
    assert {r["width"] for r in stored["random"].values()} == {0.1}
