"""The benchmark scripts run at small sizes and print finite numbers with their accuracy (their
timings are printed, never asserted on)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

BENCHES = Path(__file__).resolve().parents[1] / "benches"
NUMBER = r"([0-9][0-9,]*\.?[0-9]*(?:e[-+]?[0-9]+)?)"

pytestmark = pytest.mark.benchmark


# bench_scipy.py at a small size: 20 hopper hops, 2 LSODA hops, one timing, a loose reference.
SMALL_SCIPY = (
    "--hops",
    "20",
    "--scipy-hops",
    "2",
    "--repeats",
    "1",
    "--methods",
    "LSODA",
    "--ref-rtol",
    "1e-8",
)


def _run(script: str, *args: str) -> str:
    done = subprocess.run(
        [sys.executable, str(BENCHES / script), *args], capture_output=True, text=True, timeout=300
    )
    assert done.returncode == 0, done.stderr
    return done.stdout


def _number(text: str) -> float:
    return float(text.replace(",", ""))


def test_bench_scipy_prints_rates_and_errors_of_both_sides() -> None:
    out = _run("bench_scipy.py", *SMALL_SCIPY)
    rows = {
        m.group(1): m.groups()[1:]
        for m in re.finditer(
            rf"^(hopper \(Rust, auto\)|scipy solve_ivp LSODA)\s+\d+\s+{NUMBER}\s+{NUMBER}"
            rf"\s+{NUMBER}\s+{NUMBER}\s+{NUMBER}",
            out,
            re.M,
        )
    }
    assert set(rows) == {"hopper (Rust, auto)", "scipy solve_ivp LSODA"}, out
    for _, rate, ratio, foot_err, body_err in rows.values():
        assert _number(rate) > 0 and _number(ratio) > 0
        # Both solvers at rtol 1e-6 against LSODA at 1e-8: errors of the order of the tolerance.
        assert 0 <= _number(foot_err) < 1e-4 and 0 <= _number(body_err) < 1e-4
    assert _number(rows["hopper (Rust, auto)"][2]) == 1.0  # the ratio column is relative to hopper


def test_bench_scipy_work_precision_prints_ratios_at_equal_error_and_saves_a_plot(tmp_path: Path) -> None:
    plot = tmp_path / "wp.png"
    out = _run("bench_scipy.py", *SMALL_SCIPY, "--work-precision", "1e-5,1e-6", "--plot", str(plot))
    rows = re.findall(
        rf"^(hopper auto|hopper rodas5p|scipy LSODA)\s+(1e-0[56])\s+{NUMBER}\s+{NUMBER}\s+(.*)$", out, re.M
    )
    assert sorted((name, rtol) for name, rtol, *_ in rows) == sorted(
        (name, rtol)
        for name in ("hopper auto", "hopper rodas5p", "scipy LSODA")
        for rtol in ("1e-05", "1e-06")
    ), out
    for name, _, rate, err, ratio in rows:
        assert _number(rate) > 0 and 0 <= _number(err) < 1e-3
        if name.startswith("hopper"):
            assert ratio.strip() == "-"
        else:  # a ratio, or a scipy error outside the range hopper's two runs span
            assert re.fullmatch(NUMBER, ratio.strip()) or ratio.strip() == "outside hopper's range", ratio
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_equal_error_rate_interpolates_the_fastest_envelope_log_log() -> None:
    sys.path.insert(0, str(BENCHES))
    from bench_scipy import equal_error_rate

    points = sorted([(1e-6, 1000.0), (1e-4, 4000.0), (1e-5, 1500.0), (1e-5, 2000.0)])
    # Between (1e-6, 1000) and the faster of the two at 1e-5 (2000): half way in log error.
    assert equal_error_rate(points, 10**-5.5) == pytest.approx(10 ** ((3 + np.log10(2000)) / 2))
    assert equal_error_rate(points, 1e-4) == pytest.approx(4000.0)
    assert equal_error_rate(points, 1e-7) is None and equal_error_rate(points, 1e-3) is None
    # A slower point at a larger error never lowers the envelope.
    assert equal_error_rate(sorted([*points, (5e-5, 100.0)]), 5e-5) > 2000.0


def test_bench_sweep_prints_speed_up_accuracy_and_memory() -> None:
    out = _run("bench_sweep.py", "--hops", "2000", "--batch-runs", "20")
    batch = re.search(
        rf"1 thread {NUMBER} hops/s, 2 threads {NUMBER} hops/s, speed-up {NUMBER}; "
        rf"medians {NUMBER} and {NUMBER} hops/s; max apex error vs rtol 1e-10 {NUMBER} m",
        out,
    )
    assert batch, out
    assert all(_number(v) > 0 for v in batch.groups()[:5])
    assert _number(batch.group(6)) < 1e-4
    scipy = re.search(rf"pool of 2 processes: {NUMBER} hops/s, max apex error {NUMBER} m", out)
    assert scipy and _number(scipy.group(1)) > 0 and _number(scipy.group(2)) < 1e-4, out
    parquet = re.search(rf"2,000 hops in {NUMBER} s .* peak memory {NUMBER} MB", out)
    assert parquet and 0 < _number(parquet.group(2)) < 2000, out


def test_bench_lm_races_scipy_to_the_same_error() -> None:
    out = _run(
        "bench_lm.py", "--samples", "2000", "--race-samples", "2000", "--epochs", "2", "--scipy-limit-s", "30"
    )
    assert re.search(rf"2,000 samples: {NUMBER} s \(median of \d+; MSE {NUMBER}\)", out), out
    assert re.search(rf"hopper LM\s+2 epochs\s+{NUMBER} s", out), out
    assert re.search(r"scipy lm\s+(reached it after|did not reach it)", out), out


def test_bench_identify_recovers_the_parameters() -> None:
    out = _run("bench_identify.py", "--duration", "3")
    rows = re.findall(r"^\s+0\s+(?:1|all)\s+[0-9.]+\s+\d+\s+(.*)$", out, re.M)
    assert len(rows) == 2, out
    errors = [float(v) for v in re.findall(r"([-+][0-9.]+)%", rows[0])]
    assert len(errors) == 4 and max(abs(e) for e in errors) < 10, rows[0]
    assert rows[0] == rows[1], "1 thread and all cores fit the same values"
