"""Tutorial: control a robot over a serial line, here the virtual device (run it with python).

1. Start the virtual device: the simulator in real time behind the serial protocol on a pty
   (with a real robot: the firmware in `firmware/` on the valve controller, and its port).
2. Connect, pick a controller from the registry (P, PD, PID, Neuro-PD) and run 20 hops.
3. Every telemetry sample and hop goes to a log (log format v1), flushed as it runs.
4. Plot the apex heights against the set-point.
5. Try `hopper identify` on the log: its flags say what a closed-loop log cannot pin down (the
   commands fall between samples); record the experiments of `hopper identify --plan` for a fit.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import hopper
from hopper.hil import RunLog, SerialPlant, make_controller, run_control
from hopper.hil.driver import DeviceConfig
from hopper.hil.loop import plot_apex

out = Path("tutorial-control")
out.mkdir(exist_ok=True)
params = hopper.Params.default()

# 1. The virtual device, 4x faster than real time; its first line is the port.
device = subprocess.Popen(
    [sys.executable, "-m", "hopper.cli", "hil", "--pty", "--speed", "4"], stdout=subprocess.PIPE, text=True
)
assert device.stdout is not None
port = device.stdout.readline().strip()
print(f"virtual device on {port}")
try:
    # 2. and 3. The paper's Neuro-PD on the duty cycle, three set-points, logged.
    schedule = [(0, 0.12), (8, 0.18), (14, 0.15)]
    law = make_controller("neuro-pd", params, schedule, "duty", {"kp": 1.0, "kd": 0.5, "initial": 0.5})
    plant = SerialPlant(port, DeviceConfig(control_variable="duty"))
    with RunLog(out / "run.parquet", source="serial") as log:
        run = run_control(plant, law, 20, log=log)
    print(f"status {run.status}, {run.samples} telemetry samples, link {run.stats}")
    for i, (h, sp) in enumerate(zip(run.hops["measured_apex_m"], run.hops["setpoint_m"], strict=True)):
        print(f"hop {i:2d}: apex {h:.3f} m (set-point {sp:.2f} m)")
    # 4. The plot.
    plot_apex(run, out / "apex.png", title="Neuro-PD on the virtual device")
    print(f"plot saved to {out / 'apex.png'}")
finally:
    device.terminate()
    device.wait(timeout=10)

# 5. Identification from the log (the same command reads a log of the real robot).
subprocess.run(
    [sys.executable, "-m", "hopper.cli", "identify", str(out / "run.parquet"), "--free",
     "ground_damping_n_s_m,stop_damping_n_s_m", "--out", str(out / "fitted.toml")],
    check=False,
)  # fmt: skip
