"""Tutorial: train the inverse-dynamics net, use it in a Neuro-PD (`python examples/tutorial_train.py`).

1. Make training data: hops with random duty cycles from random release heights.
2. Turn the hops into samples (apex, apex change, target) -> control.
3. Train the paper's 3-15-1 net with Levenberg-Marquardt; save it as safetensors.
4. Check it in closed loop: one hop from each start to each target in the simulator.
5. Control the robot with it (Neuro-PD, Fig 7's set-point steps) against PD alone.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import hopper
from hopper import neural
from hopper.control import PD, NeuroPD, step_responses
from hopper.neural.evaluate import closed_loop_error
from hopper.neural.trainer import TrainSettings

out = Path("tutorial-train")
shutil.rmtree(out, ignore_errors=True)

# 1. 2,000 runs of 20 hops (40,000 hops, a few seconds).
spec = neural.dataset_spec(2000, hops=20, control_variable="duty", seed=1)
neural.make_dataset(out / "data", spec, quiet=True)

# 2. Samples.
data = neural.training_arrays(out / "data")
print(f"{len(data)} samples, inputs {data.inputs}, control {data.control_variable}")

# 3. Train (Ctrl-C keeps the best weights so far) and save.
model = neural.train(data, TrainSettings(epochs=300, seed=0))
print({k: model.metrics[k] for k in ("epochs", "stop_reason", "rmse_test")})
model.save(out / "net.safetensors")
net = neural.Network.load(out / "net.safetensors")

# 4. Closed-loop check.
print(closed_loop_error(net, hopper.Params.default()).summary())

# 5. Neuro-PD against PD on seven set-point steps.
steps = [(0, 0.12), (8, 0.18), (16, 0.15), (24, 0.20), (32, 0.10), (40, 0.17), (48, 0.13)]
params = hopper.Params.default()
for name, law in [
    ("Neuro-PD", NeuroPD(setpoint=steps, kp=1.0, kd=0.5, initial=0.5, model=net)),
    ("PD", PD(setpoint=steps, kp=2.0, kd=2.0, initial=0.5)),
]:
    run = hopper.simulate(params, hops=56, control=law, control_variable="duty")
    print(f"{name}: hops to settle after each step {step_responses(run.hops).hops_to_settle}")
