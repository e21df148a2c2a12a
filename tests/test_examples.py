"""The tutorials in examples/ run as a user runs them (`python examples/...` in a fresh folder)
and leave the results they announce."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import matplotlib.image
import pytest

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def _run(name: str, cwd: Path, *args: str) -> str:
    out = subprocess.run(
        [sys.executable, str(EXAMPLES / name), *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout


def _a_real_plot(path: Path) -> None:
    image = matplotlib.image.imread(path)
    assert image.shape[0] > 200 and image.shape[1] > 300, image.shape
    assert image.std() > 0.05, f"{path} is blank"


@pytest.mark.slow
def test_the_sweep_tutorial(tmp_path: Path) -> None:
    stdout = _run("tutorial_sweep.py", tmp_path)
    assert re.search(r"^9000 hops in ", stdout, re.M), stdout
    rows = re.findall(r"apex (\d\.\d+) \+- (\d\.\d+) m", stdout)
    assert len(rows) == 12 and all(0 < float(mean) < 1 for mean, _ in rows), stdout
    _a_real_plot(tmp_path / "tutorial-sweep" / "sizing.png")


@pytest.mark.slow
def test_the_training_tutorial(tmp_path: Path) -> None:
    stdout = _run("tutorial_train.py", tmp_path)
    assert (tmp_path / "tutorial-train").is_dir()
    assert list((tmp_path / "tutorial-train").glob("*.safetensors")), "the trained net is saved"
    settle = re.findall(r"^(.+): hops to settle after each step \[(.*)\]$", stdout, re.M)
    assert len(settle) == 2, stdout
    for _, counts in settle:
        assert all(c.strip().isdigit() for c in counts.split(",")), f"a step never settled: {stdout}"


@pytest.mark.slow
def test_the_control_tutorial_on_the_virtual_device(tmp_path: Path) -> None:
    stdout = _run("tutorial_control.py", tmp_path)
    assert "status ok, " in stdout, stdout
    apexes = [float(h) for h in re.findall(r"^hop +\d+: apex (\d\.\d+) m", stdout, re.M)]
    assert len(apexes) == 20, stdout
    assert abs(apexes[-1] - 0.15) < 0.01, "the last set-point is held"
    _a_real_plot(tmp_path / "tutorial-control" / "apex.png")
    assert (tmp_path / "tutorial-control" / "run.parquet").stat().st_size > 10_000


@pytest.mark.slow
def test_the_reinforcement_learning_example_compares_its_policy_with_pd_and_neuro_pd(tmp_path: Path) -> None:
    """A short SAC run (300 hops, not the 15,000 of the documented result): the table it prints
    has a finite error for each controller, and the two model-based ones track their set-points."""
    stdout = _run("rl_sb3.py", tmp_path, "--steps", "300")
    rows = dict(re.findall(r"^\| (SAC|PD|Neuro-PD)[^|]*\| (\d+\.\d) \|$", stdout, re.M))
    assert set(rows) == {"SAC", "PD", "Neuro-PD"}, stdout
    assert float(rows["PD"]) < 5 and float(rows["Neuro-PD"]) < 5, stdout
