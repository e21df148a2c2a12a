"""Ctrl-C during a long run stops it promptly and keeps the hops finished."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

from ctrl_c import default_ctrl_c

SCRIPT = r"""
import json, sys, time
import hopper
print("ready", flush=True)
start = time.monotonic()
try:
    hopper.simulate(hopper.Params.default(), hops=5_000_000, control=0.12)
except hopper.InterruptedRun as err:
    res = err.result
    print(json.dumps({"hops": res.n_hops, "status": res.status, "caught_at": time.monotonic() - start,
                      "finite": bool((res.hops["apex_foot_height_m"] > 0).all())}), flush=True)
    sys.exit(0)
sys.exit(3)
"""


def test_ctrl_c_stops_a_long_run_and_keeps_what_it_finished() -> None:
    proc = subprocess.Popen(
        [sys.executable, "-c", SCRIPT],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=default_ctrl_c,
    )
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(1.5)
        sent = time.monotonic()
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    finally:
        proc.kill()  # a run that did not stop must not go on loading the machine
        proc.wait()
    stopped_after = time.monotonic() - sent
    assert proc.returncode == 0, err
    data = json.loads(out.strip().splitlines()[-1])
    assert data["status"] == "interrupted"
    assert data["hops"] > 10 and data["finite"]
    assert stopped_after < 1.5, f"took {stopped_after:.2f} s to stop"
