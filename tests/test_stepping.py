"""Stepping a robot yourself (`hopper.Simulator`) and the Gymnasium environment built on it."""

from __future__ import annotations

import gymnasium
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
    from gymnasium.utils.env_checker import check_env

    from hopper import gym as hopper_gym

    assert hopper_gym.ENV_IDS == ("hopper/Hop-v0", "hopper/VectorHop-v0")
    env = gymnasium.make("hopper/Hop-v0").unwrapped
    check_env(env, skip_render_check=True)


def test_the_gym_environment_is_reproducible_and_rewards_accuracy() -> None:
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
    # The reward is minus the distance of the true apex (in the step's info) from the set-point.
    for _, reward, _, _, step_info in a:
        assert reward == -abs(step_info["apex_foot_height_m"] - info["setpoint_m"])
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


def test_the_vector_environment_keeps_a_fixed_set_point_across_autoresets() -> None:
    from hopper.gym import VectorHopEnv

    env = VectorHopEnv(num_envs=3, max_hops=2)
    obs, info = env.reset(seed=4, options={"setpoint_m": 0.15})
    np.testing.assert_array_equal(info["setpoint_m"], [0.15] * 3)
    actions = np.full((3, 1), 0.9, dtype=np.float32)
    for _ in range(2):
        obs, _, _, truncated, _ = env.step(actions)
    assert truncated.all()
    obs, *_ = env.step(actions)
    np.testing.assert_array_equal(obs[:, 1], np.float32(0.15))
    # A reset without options draws set-points again, and the autoresets follow it.
    obs, info = env.reset(seed=4)
    assert not np.any(info["setpoint_m"] == 0.15)
    drawn = obs[:, 1].copy()
    for _ in range(3):
        obs, *_ = env.step(actions)
    assert not np.any(obs[:, 1] == np.float32(0.15)) and not np.array_equal(obs[:, 1], drawn)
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


def test_the_gym_environment_renders_rgb_arrays() -> None:
    from gymnasium.utils.env_checker import check_env

    import hopper.gym  # noqa: F401 - registers the environments

    env = gymnasium.make("hopper/Hop-v0", render_mode="rgb_array", max_hops=5)
    assert env.render_mode == "rgb_array"
    env.reset(seed=0, options={"setpoint_m": 0.15})
    first = env.render()
    assert isinstance(first, np.ndarray) and first.dtype == np.uint8
    assert first.ndim == 3 and first.shape[2] == 3 and first.shape[0] > 0 and first.shape[1] > 0
    for _ in range(3):
        env.step(np.array([0.8], dtype=np.float32))
    later = env.render()
    assert later.shape == first.shape and not np.array_equal(later, first), "the frame shows the hops"
    env.close()
    # The checker's render checks too: every declared mode is made through the spec and rendered.
    check_env(gymnasium.make("hopper/Hop-v0").unwrapped)
    check_env(gymnasium.make("hopper/Hop-v0", render_mode="rgb_array").unwrapped)


def test_the_gym_environment_rejects_unsupported_render_modes() -> None:
    import warnings

    from hopper.gym import HopEnv, VectorHopEnv

    assert HopEnv.metadata["render_modes"] == ["rgb_array"]
    for mode in ("human", "ansi", "rgb", ""):
        with pytest.raises(hopper.ParameterError, match="render_mode") as caught:
            HopEnv(render_mode=mode)
        assert caught.value.name == "render_mode"
        with pytest.raises(hopper.ParameterError, match="render_mode") as caught:
            VectorHopEnv(num_envs=2, render_mode=mode)
        assert caught.value.name == "render_mode"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # gymnasium.make warns of the undeclared mode first
        with pytest.raises(hopper.ParameterError, match="render_mode"):
            gymnasium.make("hopper/Hop-v0", render_mode="ansi")
    # Without a render mode, render() follows Gymnasium: a warning and None.
    env = HopEnv()
    env.reset(seed=0)
    assert env.render_mode is None
    with pytest.warns(UserWarning, match="render mode"):
        assert env.render() is None


def test_the_vector_environment_renders_one_frame_per_robot() -> None:
    import hopper.gym  # noqa: F401 - registers the environments

    env = gymnasium.make_vec(
        "hopper/VectorHop-v0", num_envs=3, vectorization_mode="vector_entry_point", render_mode="rgb_array"
    )
    assert env.render_mode == "rgb_array"
    env.reset(seed=0)
    env.step(np.full((3, 1), 0.8, dtype=np.float32))
    frames = env.render()
    assert isinstance(frames, tuple) and len(frames) == 3
    assert all(f.dtype == np.uint8 and f.ndim == 3 and f.shape[2] == 3 for f in frames)
    env.close()
    plain = gymnasium.make_vec("hopper/VectorHop-v0", num_envs=2, vectorization_mode="vector_entry_point")
    plain.reset(seed=0)
    with pytest.warns(UserWarning, match="render mode"):
        assert plain.render() is None
    plain.close()
    # Gymnasium's own vectorisation of the single environment renders too.
    synced = gymnasium.make_vec(
        "hopper/Hop-v0", num_envs=2, vectorization_mode="sync", render_mode="rgb_array"
    )
    synced.reset(seed=0)
    assert [f.shape[2] for f in synced.render()] == [3, 3]
    synced.close()


@pytest.mark.parametrize("setpoint", [float("nan"), float("inf"), -float("inf"), 5.0, 1.0001, 0.0, -0.1])
def test_the_gym_environment_rejects_set_points_it_cannot_observe(setpoint: float) -> None:
    from hopper.gym import HopEnv

    env = HopEnv(max_hops=5)
    env.reset(seed=0, options={"setpoint_m": 0.15})
    env.step(np.array([0.8], dtype=np.float32))
    with pytest.raises(hopper.ParameterError, match="setpoint_m") as caught:
        env.reset(seed=1, options={"setpoint_m": setpoint})
    assert caught.value.name == "setpoint_m"
    # The rejected reset changed nothing: the episode goes on at its set-point.
    obs, reward, terminated, truncated, _ = env.step(np.array([0.8], dtype=np.float32))
    assert obs[1] == np.float32(0.15) and env._hops == 2 and np.isfinite(reward)


def test_the_gym_environment_checks_its_reset_options() -> None:
    from hopper.gym import HopEnv, VectorHopEnv

    env = HopEnv()
    for bad in (True, "0.1", None, [0.1]):
        with pytest.raises(hopper.ParameterError, match="setpoint_m") as caught:
            env.reset(options={"setpoint_m": bad})
        assert caught.value.name == "setpoint_m"
    for options in ({"setpoint": 0.1}, {"setpoint_m": 0.1, "max_hops": 3}):
        with pytest.raises(hopper.ParameterError, match="unknown reset options") as caught:
            env.reset(options=options)
        assert caught.value.name == "options"
    # The edges of the observable range are fine, and the observation shows the set-point the
    # reward uses.
    for setpoint in (1.0, 1e-3, np.float32(0.12), 0.21):
        obs, info = env.reset(seed=0, options={"setpoint_m": setpoint})
        assert obs[1] == np.float32(setpoint) and info["setpoint_m"] == float(setpoint)
        assert env.observation_space.contains(obs)
        obs, reward, *_ = env.step(np.array([0.8], dtype=np.float32))
        assert env.observation_space.contains(obs)
        assert obs[1] == np.float32(setpoint) and reward <= 0.0
    env.reset(options={})  # no options, drawn set-point
    vector = VectorHopEnv(num_envs=2)
    with pytest.raises(hopper.ParameterError, match="setpoint_m"):
        vector.reset(options={"setpoint_m": float("nan")})
    with pytest.raises(hopper.ParameterError, match="options"):
        vector.reset(options={"set_point": 0.1})


def test_the_gym_environment_checks_its_arguments() -> None:
    from hopper.gym import HopEnv, VectorHopEnv

    for max_hops in (0, -1, 2.5, True, "3", None):
        with pytest.raises(hopper.ParameterError, match="max_hops") as caught:
            HopEnv(max_hops=max_hops)  # type: ignore[arg-type]
        assert caught.value.name == "max_hops"
    with pytest.raises(hopper.ParameterError, match="max_hops"):
        gymnasium.make("hopper/Hop-v0", max_hops=0)
    with pytest.raises(hopper.ParameterError, match="max_hops"):
        VectorHopEnv(num_envs=2, max_hops=-1)
    for bad_range in ((float("nan"), 0.1), (0.2, 0.1), (0.05, 5.0), (0.0, 0.1), (0.1,), 0.1, None):
        with pytest.raises(hopper.ParameterError, match="setpoint_range_m") as caught:
            HopEnv(setpoint_range_m=bad_range)  # type: ignore[arg-type]
        assert caught.value.name == "setpoint_range_m"
    for num_envs in (0, -2, 1.5):
        with pytest.raises(hopper.ParameterError, match="num_envs"):
            VectorHopEnv(num_envs=num_envs)  # type: ignore[arg-type]
    with pytest.raises(hopper.ParameterError, match="threads"):
        VectorHopEnv(num_envs=2, threads=-1)
    # One hop is the shortest episode; a fixed set-point range is allowed.
    env = HopEnv(max_hops=1, setpoint_range_m=(0.12, 0.12))
    obs, info = env.reset(seed=4)
    assert info["setpoint_m"] == 0.12
    *_, terminated, truncated, _ = env.step(np.array([0.8], dtype=np.float32))
    assert truncated and not terminated


@pytest.mark.parametrize(
    ("action", "message"),
    [
        ([np.inf], "finite"),
        ([np.nan], "finite"),
        ([0.5, 0.6], "1 value"),
        ([], "1 value"),
        ("x", "numbers"),
    ],
)
def test_the_gym_environment_rejects_actions_it_would_have_to_guess(action, message: str) -> None:
    from hopper.gym import HopEnv

    env = HopEnv()
    obs, _ = env.reset(seed=0)
    with pytest.raises(hopper.ParameterError, match=message) as caught:
        env.step(np.asarray(action) if not isinstance(action, str) else action)
    assert caught.value.name == "action"
    # The episode goes on as if the bad step had not been tried.
    after, *_ = env.step(np.array([0.13], dtype=np.float32))
    fresh = HopEnv()
    fresh.reset(seed=0)
    np.testing.assert_array_equal(after, fresh.step(np.array([0.13], dtype=np.float32))[0])


def test_the_vector_environment_checks_actions_seeds_and_order() -> None:
    from hopper.gym import HopEnv, VectorHopEnv

    envs = VectorHopEnv(num_envs=2)
    with pytest.raises(RuntimeError, match="reset"):
        envs.step(np.full((2, 1), 0.13))
    envs.reset(seed=0)
    for actions, message in ((np.zeros((2, 3)), "2 value"), (np.array([0.13, np.inf]), "finite")):
        with pytest.raises(hopper.ParameterError, match=message):
            envs.step(actions)
    first = envs.reset(seed=[3, 4])[0]
    for same in ((3, 4), np.array([3, 4]), 3):
        np.testing.assert_array_equal(envs.reset(seed=same)[0], first)
    for seed in ([1], "x", -1):
        with pytest.raises(hopper.ParameterError, match="seed"):
            envs.reset(seed=seed)
    with pytest.raises(hopper.ParameterError, match="seed"):
        HopEnv().reset(seed=-1)
    for kwargs, name in (({"sensors": "x"}, "sensors"), ({"params": "x"}, "params")):
        with pytest.raises(hopper.ParameterError, match=name):
            HopEnv(**kwargs)


@pytest.mark.parametrize("action", [np.array([True]), [True], np.array([[False]])])
def test_the_gym_environment_refuses_bool_actions(action) -> None:
    # np.asarray(True, dtype=float) is 1.0: before the shared check a bool was a full-duty hop.
    from hopper.gym import HopEnv

    env = HopEnv()
    env.reset(seed=0)
    with pytest.raises(hopper.ParameterError, match="action must be real numbers") as caught:
        env.step(action)
    assert caught.value.name == "action"


def test_the_gym_environments_take_exact_and_nested_actions() -> None:
    from fractions import Fraction

    from hopper.gym import HopEnv, VectorHopEnv

    runs = []
    for action in (np.array([0.5], dtype=np.float32), [Fraction(1, 2)], np.array([[0.5]]), np.float64(0.5)):
        env = HopEnv()
        env.reset(seed=0)
        runs.append(env.step(action)[0])
    for obs in runs[1:]:
        np.testing.assert_array_equal(obs, runs[0])
    envs = VectorHopEnv(num_envs=2)
    envs.reset(seed=0)
    with pytest.raises(hopper.ParameterError, match="actions must be real numbers") as caught:
        envs.step(np.array([[True], [False]]))
    assert caught.value.name == "actions"
    with pytest.raises(hopper.ParameterError, match="actions must be finite, got nan at index 1"):
        envs.step([0.5, float("nan")])


@pytest.mark.parametrize("mode", ["human", 1, b"rgb_array"])
def test_a_bad_render_mode_lists_the_modes(mode) -> None:
    from hopper.gym import HopEnv

    with pytest.raises(hopper.ParameterError, match="render_mode must be one of 'rgb_array'") as caught:
        HopEnv(render_mode=mode)
    assert caught.value.name == "render_mode"
    assert HopEnv(render_mode=None).render_mode is None


@pytest.mark.parametrize(
    ("call", "name"),
    [
        (lambda: hopper.Simulator(PARAMS, seed=True), "seed"),
        (lambda: hopper.Simulator(PARAMS, seed=1.5), "seed"),
        (lambda: hopper.Simulator(PARAMS).hop(True), "control"),
        (lambda: hopper.Simulator(PARAMS).begin_hop("0.13"), "control"),
        (lambda: hopper.Simulator(PARAMS).begin_hop(np.True_), "control"),
        (lambda: hopper.Simulator(PARAMS, seed=np.False_), "seed"),
        (lambda: PARAMS.replace(body_mass_kg=np.True_), "body_mass_kg"),
    ],
    ids=[
        "bool seed",
        "fractional seed",
        "bool control",
        "str control",
        "numpy bool control",
        "numpy bool seed",
        "numpy bool parameter",
    ],
)
def test_the_simulator_refuses_bools_and_non_numbers_naming_the_argument(call, name: str) -> None:
    with pytest.raises(hopper.ParameterError, match=name) as err:
        call()
    assert err.value.name == name


def test_the_simulator_takes_the_seeds_and_numbers_simulate_takes() -> None:
    from fractions import Fraction

    from hopper.control import Sensors

    ref = hopper.simulate(PARAMS, hops=1, control=0.13, sensors=Sensors(), seed=None)
    for seed in (None, 0):
        sim = hopper.Simulator(PARAMS, sensors=Sensors(), seed=seed)
        assert sim.hop(0.13)["measured_apex_m"] == ref.hops["measured_apex_m"][0]
    wrapped = hopper.Simulator(PARAMS, sensors=Sensors(), seed=-1).hop(np.float64(0.13))
    same = hopper.Simulator(PARAMS, sensors=Sensors(), seed=2**64 - 1).hop(Fraction(13, 100))
    assert wrapped["measured_apex_m"] == same["measured_apex_m"]


def test_a_simulator_that_failed_raises_its_failure_again() -> None:
    sim = hopper.Simulator(PARAMS, max_steps_per_hop=20)
    with pytest.raises(hopper.SolverError) as first:
        sim.hop(0.13)
    assert sim.failed and not hopper.Simulator(PARAMS).failed
    kind = type(first.value)
    for call in (
        sim.finish_hop,
        lambda: sim.hop(0.13),
        lambda: sim.begin_hop(0.13),
        lambda: sim.set_control(0.13),
        lambda: sim.advance_to(1.0),
        lambda: sim.set_valve_now(2),
        lambda: hopper._core.hop_many([sim], [0.13]),
    ):
        with pytest.raises(kind, match="failed earlier") as again:
            call()
        assert again.value.t == first.value.t
        assert again.value.state == first.value.state


def test_advance_to_takes_times_only() -> None:
    sim = hopper.Simulator(PARAMS)
    sim.begin_hop(0.13)
    assert sim.advance_to(0.1) == ("time", None)
    # A time already passed leaves the robot where it is.
    assert sim.advance_to(0.05) == ("time", None) and sim.time_s == 0.1
    for bad in (float("nan"), float("-inf"), True, "0.2", None):
        with pytest.raises(hopper.ParameterError, match="t_s") as info:
            sim.advance_to(bad)
        assert info.value.name == "t_s"
    assert sim.time_s == 0.1 and sim.in_hop


def test_hop_many_names_bad_controls_threads_and_repeated_robots() -> None:
    a, b = hopper.Simulator(PARAMS), hopper.Simulator(PARAMS)
    for args, name in (
        (([a, b], [True, 0.13]), "controls"),
        (([a, b], [0.13, "x"]), "controls"),
        (([a, b], [0.13, 0.13], -1), "threads"),
        (([a, a], [0.13, 0.13]), "simulators"),
    ):
        with pytest.raises(hopper.ParameterError, match=name) as info:
            hopper._core.hop_many(*args)
        assert info.value.name == name
    assert a.time_s == b.time_s == 0.0


def test_the_vector_environment_reports_what_the_sync_vector_environment_does() -> None:
    from hopper.gym import VectorHopEnv

    kwargs = {"max_hops": 2, "setpoint_range_m": (0.1, 0.2)}
    ours = VectorHopEnv(num_envs=2, **kwargs)
    sync = gymnasium.vector.SyncVectorEnv(
        [lambda: gymnasium.make("hopper/Hop-v0", **kwargs) for _ in range(2)],
        autoreset_mode=gymnasium.vector.AutoresetMode.NEXT_STEP,
    )
    # One robot stalls on its first hop (duty 0), the other hops: both kinds of info.
    actions = np.array([[0.0], [0.9]], dtype=np.float32)

    def same(a: dict, b: dict) -> None:
        assert sorted(a) == sorted(b)
        for key in a:
            np.testing.assert_array_equal(a[key], b[key], err_msg=key)

    same(ours.reset(seed=3)[1], sync.reset(seed=3)[1])
    for _ in range(4):  # across the autoresets of both robots
        got, want = ours.step(actions), sync.step(actions)
        np.testing.assert_array_equal(got[0], want[0])
        same(got[4], want[4])
    assert "stalled" in got[4] or "setpoint_m" in got[4]
    ours.close()
    sync.close()


def test_the_vector_environment_checks_threads_when_made() -> None:
    from hopper.gym import VectorHopEnv

    with pytest.raises(hopper.ParameterError, match="threads") as info:
        VectorHopEnv(num_envs=2, threads=5000)
    assert info.value.name == "threads"


def test_the_simulator_takes_the_run_options_simulate_takes() -> None:
    options = {
        "method": "rodas5p",
        "atol": [1e-8, 1e-5, 1e-8, 1e-5, 0.01],
        "initial_foot_height_m": 0.05,
        "initial_stroke_m": 0.1,
        "exhaust_delay_after_liftoff_s": 0.01,
        "max_events_per_instant": 8,
    }
    expected = hopper.simulate(PARAMS, hops=3, control=0.13, **options).hops
    sim = hopper.Simulator(PARAMS, **options)
    apexes = [sim.hop(0.13)["apex_foot_height_m"] for _ in range(3)]
    np.testing.assert_array_equal(apexes, expected["apex_foot_height_m"])
    default = hopper.simulate(PARAMS, hops=3, control=0.13).hops["apex_foot_height_m"]
    assert not np.allclose(apexes, default, rtol=0, atol=1e-6), "the options change the run"
    for bad, name in (
        ({"max_steps_per_hop": 0}, "max_steps_per_hop"),
        ({"max_events_per_instant": 2**40}, "max_events_per_instant"),
        ({"atol": [1e-8, 1e-5]}, "atol"),
        ({"atol": "x"}, "atol"),
        ({"method": "bdf"}, "method"),
        ({"initial_stroke_m": 1.0}, "initial_stroke_m"),
        ({"exhaust_delay_after_liftoff_s": -1.0}, "exhaust_delay_after_liftoff_s"),
        # Bools and non-numbers, as simulate refuses them (they were taken as 1 and 0).
        ({"max_steps_per_hop": True}, "max_steps_per_hop"),
        ({"max_steps_per_hop": 1e5}, "max_steps_per_hop"),
        ({"max_events_per_instant": 2**70}, "max_events_per_instant"),
        ({"initial_stroke_m": False}, "initial_stroke_m"),
        ({"rtol": True}, "rtol"),
        ({"hop_timeout_s": None}, "hop_timeout_s"),
        ({"stop_on_command": "yes"}, "stop_on_command"),
    ):
        with pytest.raises(hopper.ParameterError, match=name) as info:
            hopper.Simulator(PARAMS, **bad)
        assert info.value.name == name


def test_a_closed_timing_hop_takes_no_control_as_simulate_does() -> None:
    # simulate ignores the control under closed timing; the Simulator takes None there too.
    runs = [hopper.Simulator(PARAMS, timing="closed", initial_foot_height_m=0.2) for _ in range(2)]
    none, zero = runs[0].hop(None), runs[1].hop(0.0)
    assert none is not None and zero is not None
    assert none["apex_foot_height_m"] == zero["apex_foot_height_m"]
    with pytest.raises(hopper.ParameterError, match="control") as info:
        hopper.Simulator(PARAMS).hop(None)
    assert info.value.name == "control"


def test_a_fixed_set_point_leaves_the_sensor_noise_to_the_seed() -> None:
    """The set-point is drawn even when the options fix it: the noise seed follows `seed` alone."""
    from hopper.control import Sensors
    from hopper.gym import HopEnv

    env = HopEnv(sensors=Sensors())
    measured = []
    for options in (None, {"setpoint_m": 0.1}):
        env.reset(seed=3, options=options)
        steps = [env.step(np.array([0.8], dtype=np.float32)) for _ in range(3)]
        measured.append([(float(obs[0]), info["measured_apex_m"]) for obs, *_, info in steps])
    assert measured[0] == measured[1]
    # The noise is there: the measured apex is not the true one.
    assert steps[0][4]["measured_apex_m"] != steps[0][4]["apex_foot_height_m"]


def test_an_explicit_reset_of_the_vector_environment_clears_the_ended_episodes() -> None:
    """After truncation an explicit reset() starts new episodes: the next step hops every robot
    instead of autoresetting them again."""
    from hopper.gym import VectorHopEnv

    env = VectorHopEnv(num_envs=2, max_hops=2)
    env.reset(seed=0)
    actions = np.full((2, 1), 0.9, dtype=np.float32)
    for _ in range(2):
        _, _, terminated, truncated, _ = env.step(actions)
    assert truncated.all() and not terminated.any()
    _, info = env.reset(seed=1)
    assert "setpoint_m" in info
    _, rewards, terminated, truncated, info = env.step(actions)
    assert np.all(rewards != 0.0) and not (terminated | truncated).any()
    assert "setpoint_m" not in info and "_setpoint_m" not in info, "no autoreset after a reset"
    assert info["_hop"].all()
    np.testing.assert_array_equal(info["hop"], [0, 0])
    env.close()


def test_a_stall_keeps_the_previous_apex_in_the_observation() -> None:
    from hopper.gym import HopEnv

    env = HopEnv(max_hops=10)
    env.reset(seed=1)
    hopped, *_ = env.step(np.array([0.9], dtype=np.float32))
    assert hopped[0] > 0.05
    stalled, _, terminated, truncated, info = env.step(np.array([0.0], dtype=np.float32))
    assert terminated and not truncated and info == {"stalled": True}
    # [measured apex, set-point, last control, previous apex]: no apex now, the last one before.
    assert stalled[0] == 0.0 and stalled[2] == 0.0
    assert stalled[3] == hopped[0]
    assert stalled[1] == hopped[1]


@pytest.mark.parametrize("control_variable", ["duty", "stroke"])
def test_the_reset_observation_holds_the_lowest_control(control_variable: str) -> None:
    from hopper.gym import HopEnv

    env = HopEnv(control_variable=control_variable)
    obs, info = env.reset(seed=2)
    low, high = env.action_space.low[0], env.action_space.high[0]
    assert low < high
    # [measured apex, set-point, last control, previous apex]
    assert obs[2] == low
    np.testing.assert_array_equal(obs[[0, 3]], [0.0, 0.0])
    assert obs[1] == np.float32(info["setpoint_m"])
