"""The environment's API: gymnasium's checker, spaces, determinism, truncation, and clear errors for bad input."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import soundact.sim as sim
from soundact.sim import scene
from soundact.sim.scenarios import Distractor, Scenario, sample_scenario, scenario_set


@pytest.fixture(scope="module")
def env():
    e = sim.RingOffEnv(image_size=64)
    yield e
    e.close()


def test_gymnasium_env_checker_passes():
    e = gym.make(sim.ENV_ID, image_size=48, render_mode="rgb_array")  # made through the registry: it has a spec
    check_env(e.unwrapped, skip_render_check=False)
    e.close()


def test_registered_id_makes_the_env():
    e = gym.make(sim.ENV_ID, image_size=32)
    obs, info = e.reset(seed=3)
    assert isinstance(e.unwrapped, sim.RingOffEnv)
    assert obs["image"].shape == (32, 32, 3)
    e.close()


def test_observation_layout(env):
    obs, info = env.reset(seed=1)
    assert obs["image"].dtype == np.uint8 and obs["image"].shape == (64, 64, 3)
    assert obs["state"].dtype == np.float32 and obs["state"].shape == (4,)
    assert obs["audio"].dtype == np.float32 and obs["audio"].shape == (2, 2400)
    np.testing.assert_allclose(obs["state"][:3], env.scenario.ee_start, atol=1e-6)
    assert obs["state"][3] == 0.0
    assert np.abs(obs["audio"]).max() > 1e-3  # the clock is already ringing at reset
    assert set(["success", "precise_success", "clock_side", "time"]) <= set(info)
    assert env.action_space.shape == (3,) and 0.02 <= env.action_space.high[0] <= 0.03


def test_action_moves_the_end_effector_by_the_translation(env):
    obs, _ = env.reset(seed=2)
    before = obs["state"][:3].copy()
    obs, *_ = env.step(np.array([0.01, -0.02, 0.005], np.float32))
    np.testing.assert_allclose(obs["state"][:3] - before, [0.01, -0.02, 0.005], atol=1e-6)
    obs2, *_ = env.step(np.array([0.5, 0.0, 0.0], np.float32))  # beyond the limit: clipped like a velocity limit
    assert obs2["state"][0] - obs["state"][0] == pytest.approx(env.max_step, abs=1e-6)


def _rollout(env, seed, options=None, n=15):
    obs, _ = env.reset(seed=seed, options=options)
    out = [obs]
    rng = np.random.default_rng(0)
    for _ in range(n):
        obs, *_ = env.step(rng.uniform(-0.02, 0.02, 3).astype(np.float32))
        out.append(obs)
    return out


def test_same_seed_same_episode_different_seed_different(env):
    a, b, c = _rollout(env, 11), _rollout(env, 11), _rollout(env, 12)
    for x, y in zip(a, b):
        for k in x:
            np.testing.assert_array_equal(x[k], y[k])
    assert not np.array_equal(a[0]["audio"], c[0]["audio"])


def test_scenario_option_is_deterministic(env):
    s = scenario_set("unseen_distractors")[0]
    a = _rollout(env, s.seed, {"scenario": s}, n=5)
    b = _rollout(env, s.seed, {"scenario": s}, n=5)
    assert env.scenario is s
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x["audio"], y["audio"])
        np.testing.assert_array_equal(x["image"], y["image"])


def test_scenario_sets_are_fixed_and_shaped_like_the_paper():
    for name in sim.SETTINGS:
        a, b = scenario_set(name), scenario_set(name)
        assert a == b and len(a) == 10
        for s in a:
            s.validate()
    ind = scenario_set("in_distribution")
    assert [s.clock_side for s in ind] == ["left"] * 5 + ["right"] * 5
    dis = scenario_set("unseen_distractors")
    kinds = [(s.distractors[0].kind, "left" if s.distractors[0].position[1] > 0 else "right") for s in dis]
    assert sorted(kinds) == sorted((k, side) for k in ("music", "conversation", "keyboard", "alarm", "beep") for side in ("left", "right"))
    for s in scenario_set("clutter_decoy"):
        assert s.decoy_xy is not None and len(s.clutter) >= 8
        # the decoy lies on the way: between the start and the clock, across
        assert 0 < s.decoy_xy[1] / s.clock_xy[1] < 1
    starts = np.array([s.ee_start for s in scenario_set("random_init")])
    assert np.ptp(starts[:, 0]) <= 0.15 + 1e-9 and np.ptp(starts[:, 1]) <= 0.80 + 1e-9


def test_clock_starts_out_of_view_in_distribution():
    e = sim.RingOffEnv(image_size=96, compute_audio=False)
    for s in scenario_set("in_distribution") + [sample_scenario("in_distribution", i) for i in range(10)]:
        obs, info = e.reset(seed=s.seed, options={"scenario": s})
        img = obs["image"].astype(int)
        red = (img[..., 0] > 150) & (img[..., 1] < 60) & (img[..., 2] < 60)
        assert red.sum() == 0 and not info["clock_in_view"], s
    e.close()


def test_random_init_has_in_sight_and_straight_ahead_starts():
    sets = scenario_set("random_init")
    in_sight = [s for s in sets if "in_sight start" in s.notes]
    ahead = [s for s in sets if "straight_ahead start" in s.notes]
    assert in_sight and ahead
    for s in in_sight:
        assert scene.clock_in_view(np.array(s.ee_start), s.clock_xy)
    for s in ahead:
        assert not scene.clock_in_view(np.array(s.ee_start), s.clock_xy)
        assert abs(s.ee_start[1] - s.clock_xy[1]) < 0.05 and s.clock_xy[0] - s.ee_start[0] > 0.3


def test_truncated_at_280_steps():
    e = sim.RingOffEnv(render_image=False, compute_audio=False)
    e.reset(seed=0)
    for k in range(1, 281):
        _, _, term, trunc, info = e.step(np.zeros(3, np.float32))
        assert not term
        assert trunc == (k == 280)
    assert info["time"] == pytest.approx(14.0)
    with pytest.raises(RuntimeError, match="has ended"):
        e.step(np.zeros(3, np.float32))


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(setting="outdoors"), "setting must be one of"),
        (dict(image_size=8), "image_size must be an int in"),
        (dict(clock_region=((0.3, 0.7), (0.5, 0.95))), "off the table"),
        (dict(clock_region=((0.7, 0.3), (0.3, 0.5))), "x_min < x_max"),
        (dict(room_size=(1.6, 1.6, 1.6)), "too small for the table"),
        (dict(room_size=(4, 3)), "three lengths"),
        (dict(room_absorption=0.0), "room_absorption"),
        (dict(distractor_dir="/nonexistent/sounds"), "is not a folder"),
        (dict(max_step=0.5), "max_step"),
    ],
)
def test_bad_constructor_options_fail_clearly(kwargs, match):
    with pytest.raises((ValueError, FileNotFoundError), match=match):
        sim.RingOffEnv(**kwargs)


def test_bad_reset_options_and_actions_fail_clearly(env):
    with pytest.raises(ValueError, match="not known; allowed"):
        env.reset(options={"scenarios": None})
    with pytest.raises(ValueError, match="clock_side"):
        env.reset(options={"clock_side": "up"})
    with pytest.raises(ValueError, match="must be a soundact.sim.scenarios.Scenario"):
        env.reset(options={"scenario": {"clock_xy": (0.5, 0.4)}})
    s = scenario_set("in_distribution")[0]
    with pytest.raises(ValueError, match="distractors\\[0\\].kind must be one of"):
        env.reset(options={"scenario": Scenario(1, "unseen_distractors", s.clock_xy, distractors=(Distractor("drums", (0.5, 0.8, 0.2)),))})
    with pytest.raises(ValueError, match="off the table"):
        env.reset(options={"scenario": Scenario(1, "in_distribution", (0.5, 0.9))})
    with pytest.raises(ValueError, match="outside the room"):
        env.reset(options={"scenario": Scenario(1, "unseen_distractors", s.clock_xy, distractors=(Distractor("beep", (0.5, 9.0, 0.2)),))})
    env.reset(seed=0, options={"clock_side": "left"})
    assert env.scenario.clock_side == "left"
    with pytest.raises(ValueError, match="3 values"):
        env.step(np.zeros(2, np.float32))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0, 0], np.float32))
