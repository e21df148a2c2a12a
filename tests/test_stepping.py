"""Stepping a robot yourself (`hopper.Simulator`) and the Gymnasium environment built on it."""

from __future__ import annotations

import numpy as np
import pytest

import hopper

PARAMS = hopper.Params.default()


def test_hop_by_hop_matches_simulate() -> None:
    sim = hopper.Simulator(PARAMS)
    heights = [sim.hop(0.12)["apex_foot_height_m"] for _ in range(4)]
    ref = hopper.simulate(PARAMS, hops=4, control=0.12)
    np.testing.assert_array_equal(heights, ref.hops["apex_foot_height_m"])


def test_real_time_stepping_agrees_within_the_tolerance() -> None:
    """Advancing in 2 ms slices (a 500 Hz device loop) cuts the steps at the slice ends: the hop
    agrees with the one-shot run to the integration tolerance."""
    sim = hopper.Simulator(PARAMS)
    sim.begin_hop(0.12)
    t, kinds = 0.0, set()
    while True:
        t += 0.002
        kind, record = sim.advance_to(t)
        kinds.add(kind)
        if kind == "time":
            assert sim.time_s == pytest.approx(t, abs=1e-12)
            continue
        break
    assert kind == "hop" and kinds == {"time", "hop"}
    ref = hopper.simulate(PARAMS, hops=1, control=0.12)
    assert abs(record["apex_foot_height_m"] - ref.hops["apex_foot_height_m"][0]) < 1e-5
    assert not sim.in_hop
    with pytest.raises(RuntimeError, match="begin_hop"):
        sim.advance_to(t + 1.0)


def test_a_stalled_robot_reports_it() -> None:
    sim = hopper.Simulator(PARAMS, timing="closed", hop_timeout_s=0.5)
    assert sim.hop(0.0) is None
    assert sim.ground_contact and sim.valve == 0


def test_the_gym_environment_passes_the_checker() -> None:
    gymnasium = pytest.importorskip("gymnasium")
    from gymnasium.utils.env_checker import check_env

    from hopper import gym as hopper_gym

    assert hopper_gym.ENV_IDS == ("hopper/Hop-v0", "hopper/VectorHop-v0")
    env = gymnasium.make("hopper/Hop-v0").unwrapped
    check_env(env, skip_render_check=True)


def test_the_gym_environment_is_reproducible_and_rewards_accuracy() -> None:
    pytest.importorskip("gymnasium")
    from hopper.control import Sensors
    from hopper.gym import HopEnv

    env = HopEnv(sensors=Sensors())
    obs_a, info = env.reset(seed=3)
    a = [env.step(np.array([0.8], dtype=np.float32)) for _ in range(5)]
    obs_b, _ = env.reset(seed=3)
    b = [env.step(np.array([0.8], dtype=np.float32)) for _ in range(5)]
    np.testing.assert_array_equal(obs_a, obs_b)
    for (oa, ra, *_), (ob, rb, *_) in zip(a, b, strict=True):
        np.testing.assert_array_equal(oa, ob)
        assert ra == rb
    # Holding the apex at the set-point earns more than a fixed, wrong control.
    env.reset(seed=0, options={"setpoint_m": 0.15})
    law = hopper.control.PID(setpoint=0.15, kp=3.0, ki=2.0, initial=0.8)
    tracked = sum(
        env.step(np.array([c], dtype=np.float32))[1]
        for c in hopper.simulate(PARAMS, hops=15, control=law, control_variable="duty").hops["control"]
    )
    env.reset(seed=0, options={"setpoint_m": 0.15})
    fixed = sum(env.step(np.array([1.0], dtype=np.float32))[1] for _ in range(15))
    assert tracked > fixed


def test_hop_many_equals_hopping_one_by_one() -> None:
    robots = [hopper.Params.default().replace(body_mass_kg=m) for m in (1.2, 1.3, 1.4)]
    together = [hopper.Simulator(p) for p in robots]
    alone = [hopper.Simulator(p) for p in robots]
    for _ in range(3):
        records = hopper._core.hop_many(together, [0.12, 0.13, 0.14], 2)
        for sim, record, control in zip(alone, records, [0.12, 0.13, 0.14], strict=True):
            expected = sim.hop(control)
            assert record is not None and expected is not None
            np.testing.assert_equal(record, expected)  # NaN fields compare equal here
    with pytest.raises(ValueError, match="controls"):
        hopper._core.hop_many(together, [0.12], 1)


def test_the_vector_environment_steps_every_robot_and_autoresets() -> None:
    gymnasium = pytest.importorskip("gymnasium")
    from hopper.gym import HopEnv

    env = gymnasium.make_vec(
        "hopper/VectorHop-v0", num_envs=4, vectorization_mode="vector_entry_point", max_hops=3
    )
    obs, info = env.reset(seed=10)
    assert obs.shape == (4, 4)
    single = HopEnv(max_hops=3)
    single_obs, _ = single.reset(seed=12)
    np.testing.assert_array_equal(obs[2], single_obs)
    actions = np.full((4, 1), 0.9, dtype=np.float32)
    for _ in range(3):
        obs, rewards, terminated, truncated, _ = env.step(actions)
        expected = single.step(actions[2])
        np.testing.assert_array_equal(obs[2], expected[0])
        assert rewards[2] == expected[1]
    assert truncated.all(), "max_hops=3 truncates every episode"
    obs, rewards, terminated, truncated, _ = env.step(actions)
    assert not truncated.any() and np.all(rewards == 0.0), "the next step resets the ended episodes"
    env.close()


def test_stalling_never_pays_in_the_gym_environment() -> None:
    from hopper.gym import HopEnv

    env = HopEnv(max_hops=10)
    env.reset(seed=1, options={"setpoint_m": 0.15})
    total, terminated = 0.0, False
    while not terminated:
        _, reward, terminated, truncated, _ = env.step(np.array([0.0], dtype=np.float32))
        total += reward
        assert not truncated
    # A stall at hop k costs the set-point for each of the hops left: as bad as 0 m to the end.
    assert total <= -0.15 * 10 + 1e-9


def test_a_hop_cannot_begin_while_one_is_in_progress() -> None:
    sim = hopper.Simulator(hopper.Params.default())
    sim.begin_hop(0.13)
    assert sim.advance_to(0.2)[0] == "time" and sim.in_hop
    with pytest.raises(RuntimeError, match="in progress"):
        sim.begin_hop(0.14)
    with pytest.raises(RuntimeError, match="in progress"):
        hopper._core.hop_many([sim], [0.14])
    record = sim.finish_hop()
    assert record is not None and record["control"] == 0.13


def test_hop_many_checks_every_input_before_moving_any_robot() -> None:
    sims = [hopper.Simulator(hopper.Params.default()) for _ in range(3)]
    with pytest.raises(hopper.ParameterError, match=r"controls\[1\]"):
        hopper._core.hop_many(sims, [0.13, float("nan"), 0.13])
    with pytest.raises(hopper.ParameterError, match="threads"):
        hopper._core.hop_many(sims, [0.13] * 3, 100_000)
    assert [s.time_s for s in sims] == [0.0, 0.0, 0.0]
    records = hopper._core.hop_many(sims, [0.13] * 3)
    assert all(r is not None for r in records)
