"""Train a hop-to-hop policy with stable-baselines3 (SAC, or PPO) on `hopper/Hop-v0` and compare it
with PD and the shipped Neuro-PD on the same 50 random set-points.

    pip install ".[train,gym]" stable-baselines3
    python examples/rl_sb3.py                        # SAC, 15,000 hops: about 3 minutes on 2 cores
    python examples/rl_sb3.py --algo ppo --steps 60000

The result is a table of the mean absolute apex error (mm) over hops 5-30. Measured here (2 cores,
shared): SAC 15,000 hops (199 s) 12.7 mm, PPO 60,000 hops (74 s) 42.1 mm, PD 0.7 mm, Neuro-PD
0.7 mm (the shipped net).
"""

from __future__ import annotations

import argparse
import time

import gymnasium
import numpy as np
from stable_baselines3 import PPO, SAC

import hopper
import hopper.gym  # noqa: F401  (registers the environments)
from hopper.control import PD, NeuroPD


def evaluate_policy(model: PPO | SAC, setpoints: np.ndarray) -> float:
    env = gymnasium.wrappers.RescaleAction(gymnasium.make("hopper/Hop-v0"), np.float32(-1), np.float32(1))
    errors = []
    for i, sp in enumerate(setpoints):
        obs, _ = env.reset(seed=1000 + i, options={"setpoint_m": float(sp)})
        heights = []
        for _ in range(30):
            action, _ = model.predict(obs, deterministic=True)
            obs, _, terminated, truncated, info = env.step(action)
            heights.append(info.get("apex_foot_height_m", 0.0))
            if terminated or truncated:
                break
        heights += [0.0] * (30 - len(heights))
        errors.append(np.mean(np.abs(np.array(heights[4:]) - sp)))
    return float(np.mean(errors)) * 1000


def evaluate_law(make, setpoints: np.ndarray) -> float:
    params = hopper.Params.default()
    errors = []
    for sp in setpoints:
        h = hopper.simulate(params, hops=30, control=make(float(sp)), control_variable="duty").hops
        heights = np.r_[h["apex_foot_height_m"], np.zeros(30 - h["hop"].size)]
        errors.append(np.mean(np.abs(heights[4:] - sp)))
    return float(np.mean(errors)) * 1000


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=15000, help="environment steps (hops) of training")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--algo", choices=["ppo", "sac"], default="sac")
    args = ap.parse_args()
    # PPO's Gaussian policy works in [-1, 1]: rescale the duty cycle's [0, 1] to it.
    env = gymnasium.wrappers.RescaleAction(gymnasium.make("hopper/Hop-v0"), np.float32(-1), np.float32(1))
    if args.algo == "sac":
        model = SAC("MlpPolicy", env, seed=args.seed, gamma=0.9, learning_starts=1000, verbose=0)
    else:
        model = PPO("MlpPolicy", env, seed=args.seed, n_steps=1024, batch_size=256, gamma=0.9, verbose=0)
    start = time.perf_counter()
    model.learn(total_timesteps=args.steps)
    seconds = time.perf_counter() - start
    setpoints = np.random.default_rng(7).uniform(0.05, 0.21, 50)
    rows = {
        f"{args.algo.upper()}, {args.steps} hops of training ({seconds:.0f} s)": evaluate_policy(
            model, setpoints
        ),
        "PD (kp 2, kd 2)": evaluate_law(lambda sp: PD(setpoint=sp, kp=2.0, kd=2.0, initial=0.5), setpoints),
        "Neuro-PD (shipped net)": evaluate_law(
            lambda sp: NeuroPD(setpoint=sp, kp=1.0, kd=0.5, initial=0.5), setpoints
        ),
    }
    print("| controller | mean abs apex error, hops 5-30 (mm) |")
    print("|---|---|")
    for name, err in rows.items():
        print(f"| {name} | {err:.1f} |")


if __name__ == "__main__":
    main()
