"""Ctrl-C during a long run stops it promptly and keeps the hops finished."""

from __future__ import annotations

import json
import subprocess
import sys
import time

from ctrl_c import interrupt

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
    data, stopped_after = _interrupt(SCRIPT)
    assert data["status"] == "interrupted"
    assert data["hops"] > 10 and data["finite"]
    assert stopped_after < 1.5, f"took {stopped_after:.2f} s to stop"


def _interrupt(script: str, wait_s: float = 1.5) -> tuple[dict, float]:
    """Runs `script` in a child, sends SIGINT `wait_s` after it prints "ready"; returns the JSON
    line it prints last and how long it took to stop."""

    def ready(proc: subprocess.Popen[str]) -> None:
        assert proc.stdout is not None
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(wait_s)

    child = interrupt([sys.executable, "-c", script], ready)
    assert child.returncode == 0, child.err
    return json.loads(child.out.strip().splitlines()[-1]), child.stopped_after_s


PYTHON_CONTROLLER = r"""
import json, sys
import hopper

class Fixed:
    def control(self, index, last_hop):
        return 0.13

print("ready", flush=True)
try:
    hopper.simulate(hopper.Params.default(), hops=5_000_000, control=Fixed())
except hopper.InterruptedRun as err:
    print(json.dumps({"hops": err.result.n_hops, "status": err.result.status}), flush=True)
    sys.exit(0)
sys.exit(3)
"""


def test_ctrl_c_keeps_the_hops_of_a_python_controller() -> None:
    data, stopped_after = _interrupt(PYTHON_CONTROLLER)
    assert data["status"] == "interrupted" and data["hops"] > 10
    assert stopped_after < 1.5, f"took {stopped_after:.2f} s to stop"


ONE_LONG_HOP = r"""
import json, sys
import hopper

# One hop that takes minutes: a stiff ground forces an explicit method to tiny steps.
params = hopper.Params.default().replace(ground_stiffness_n_m=1e9)
print("ready", flush=True)
try:
    hopper.simulate(params, hops=1, timing="closed", method="tsit5", hop_timeout_s=1e4,
                    max_steps_per_hop=10**12)
except hopper.InterruptedRun as err:
    print(json.dumps({"hops": err.result.n_hops, "status": err.result.status}), flush=True)
    sys.exit(0)
sys.exit(3)
"""


def test_ctrl_c_stops_a_single_long_hop() -> None:
    data, stopped_after = _interrupt(ONE_LONG_HOP)
    assert data == {"hops": 0, "status": "interrupted"}
    assert stopped_after < 1.5, f"took {stopped_after:.2f} s to stop"


BATCH = r"""
import json, sys
import hopper

print("ready", flush=True)
try:
    hopper.simulate_many([hopper.Params.default()] * 2, hops=5_000_000, control=0.13, threads=2)
except hopper.InterruptedRun as err:
    runs = err.result
    print(json.dumps({"types": sorted({type(r).__name__ for r in runs}),
                      "statuses": sorted({r.status for r in runs}),
                      "hops": [int(r.hops["hop"].size) for r in runs]}), flush=True)
    sys.exit(0)
sys.exit(3)
"""


def test_ctrl_c_on_a_batch_keeps_the_hops_of_the_runs_in_progress() -> None:
    data, stopped_after = _interrupt(BATCH)
    assert data["types"] == ["BatchRun"] and data["statuses"] == ["interrupted"]
    assert min(data["hops"]) > 0, data["hops"]
    assert stopped_after < 1.5, f"took {stopped_after:.2f} s to stop"


STOPPING_SIMULATOR = r"""
import json, sys
import hopper

# Duty 0.05 stalls the robot under its PWM: a command stop every 1 to 19 ms of simulated time until
# the step limit ends the hop, about 0.3 s of work.
sim = hopper.Simulator(hopper.Params.default(), control_variable="duty", stop_on_command=True,
                       hop_timeout_s=86400.0)
sim.begin_hop(0.05)
print("ready", flush=True)
try:
    sim.finish_hop()
except KeyboardInterrupt as err:
    print(json.dumps({"message": str(err), "in_hop": sim.in_hop, "t_s": sim.time_s}), flush=True)
    sys.exit(0)
sys.exit(3)
"""


def test_ctrl_c_stops_a_hop_that_stops_at_every_pwm_edge() -> None:
    """finish_hop goes past the command stops in one call: Ctrl-C stops it within the hop, not
    only once the hop is over (each stop used to return before any check of the signal)."""
    data, stopped_after = _interrupt(STOPPING_SIMULATOR, wait_s=0.05)
    assert "still in progress" in data["message"] and data["in_hop"], data
    assert stopped_after < 1.0, f"took {stopped_after:.2f} s to stop"


SWALLOWING_LOOP = r"""
import json, sys
import hopper
print("ready", flush=True)
failures = 0
try:
    for _ in range(1000):
        try:  # a sweep loop that skips robots whose run fails
            hopper.simulate(hopper.Params.default(), hops=5_000_000, control=0.12)
        except Exception:
            failures += 1
except hopper.InterruptedRun as err:
    print(json.dumps({"failures": failures, "hops": err.result.n_hops}), flush=True)
    sys.exit(0)
sys.exit(3)
"""


def test_ctrl_c_is_not_swallowed_by_a_loop_that_catches_exceptions() -> None:
    # InterruptedRun is a KeyboardInterrupt, not an Exception: the loop above used to count the
    # Ctrl-C as a failure and start the next run.
    data, stopped_after = _interrupt(SWALLOWING_LOOP, wait_s=0.5)
    assert data["failures"] == 0 and data["hops"] > 0
    assert stopped_after < 1.5


def test_calls_in_the_wrong_order_are_usage_errors() -> None:
    import pytest

    import hopper

    sim = hopper.Simulator(hopper.Params.default())
    for call in (sim.finish_hop, lambda: sim.advance_to(0.1), lambda: sim.set_control(0.12)):
        with pytest.raises(hopper.UsageError, match="no hop in progress"):
            call()
    sim.begin_hop(0.12)
    with pytest.raises(hopper.UsageError, match="in progress") as info:
        sim.begin_hop(0.12)
    assert isinstance(info.value, hopper.HopperError) and isinstance(info.value, RuntimeError)
