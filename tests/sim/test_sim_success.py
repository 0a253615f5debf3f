"""Success (the clock pressed from above) and precise success (on the red tag); contact with everything else."""

from __future__ import annotations

import numpy as np
import pytest

import soundact.sim as sim
from soundact.sim import scene
from soundact.sim.scenarios import Scenario, scenario_set

CLOCK = (0.52, 0.40)


@pytest.fixture(scope="module")
def env():
    e = sim.RingOffEnv(render_image=False, compute_audio=False)
    yield e
    e.close()


def _press_at(env, xy, decoy=None, steps=20):
    """Start 5 cm above ``xy`` and push straight down; returns the info of the last step."""
    s = Scenario(5, "clutter_decoy" if decoy else "in_distribution", CLOCK, ee_start=(xy[0], xy[1], 0.19), decoy_xy=decoy)
    env.reset(seed=5, options={"scenario": s})
    for _ in range(steps):
        obs, r, term, trunc, info = env.step(np.array([0.0, 0.0, -0.02], np.float32))
        if term:
            break
    return obs, r, term, info


def test_press_on_the_red_tag_is_precise_success(env):
    obs, r, term, info = _press_at(env, (CLOCK[0] + 0.01, CLOCK[1] - 0.01))
    assert term and info["success"] and info["precise_success"] and r > 1.0
    assert info["pressed"] == "clock" and obs["state"][3] == 1.0
    assert obs["state"][2] == pytest.approx(scene.TAG_TOP + scene.TIP_RADIUS, abs=1e-6)


def test_press_on_the_clock_top_off_the_tag_is_success_only(env):
    obs, r, term, info = _press_at(env, (CLOCK[0] + 0.03, CLOCK[1] + 0.02))
    assert term and info["success"] and not info["precise_success"] and r == 1.0
    assert obs["state"][2] == pytest.approx(scene.CLOCK_TOP + scene.TIP_RADIUS, abs=1e-6)


def test_pressing_beside_the_clock_or_on_the_decoy_is_no_success(env):
    obs, r, term, info = _press_at(env, (CLOCK[0], CLOCK[1] - 0.12))
    assert not term and not info["success"] and info["pressed"] == "table" and r == 0.0
    assert obs["state"][2] == pytest.approx(scene.TIP_RADIUS, abs=1e-6)  # on the table top, not through it
    obs, r, term, info = _press_at(env, (0.5, 0.15), decoy=(0.5, 0.15))
    assert not term and not info["success"] and info["pressed"] == "decoy"


def test_hovering_on_the_top_without_pushing_is_no_press(env):
    z = scene.TAG_TOP + scene.TIP_RADIUS
    s = Scenario(5, "in_distribution", CLOCK, ee_start=(CLOCK[0], CLOCK[1], 0.19))
    env.reset(seed=5, options={"scenario": s})
    # come down to 1 mm above the tag in steps that stop short of it, then move sideways along it
    obs, _, term, _, info = env.step(np.array([0, 0, -(0.19 - z - 0.001) / 5], np.float32))
    for _ in range(4):
        obs, _, term, _, info = env.step(np.array([0, 0, -(0.19 - z - 0.001) / 5], np.float32))
    assert not term and not info["success"] and obs["state"][3] == 0.0
    obs, _, term, _, info = env.step(np.array([0.002, 0, 0], np.float32))
    assert not term and not info["success"]
    obs, _, term, _, info = env.step(np.array([0, 0, -0.002], np.float32))  # now push: it presses
    assert term and info["precise_success"]


def test_the_tip_cannot_enter_the_clock_from_the_side(env):
    s = Scenario(5, "in_distribution", CLOCK, ee_start=(CLOCK[0], CLOCK[1] - 0.15, 0.19))
    env.reset(seed=5, options={"scenario": s})
    for _ in range(8):
        env.step(np.array([0, 0, -0.025], np.float32))  # down to the table beside the clock
    for _ in range(10):
        obs, *_ = env.step(np.array([0, 0.02, 0], np.float32))  # then push sideways into it
    face = CLOCK[1] - scene.CLOCK_HALF[1] - scene.TIP_RADIUS
    assert obs["state"][1] <= face + 1e-6 and obs["state"][2] < scene.CLOCK_TOP


def test_reward_and_termination_are_only_for_the_ringing_clock():
    e = sim.RingOffEnv(render_image=False, compute_audio=False)
    s = scenario_set("clutter_decoy")[0]
    e.reset(seed=s.seed, options={"scenario": s})
    # press every clutter object and the decoy: none ends the episode
    targets = [s.decoy_xy] + [o.position for o in s.clutter]
    for xy in targets:
        sc = Scenario(s.seed, s.setting, s.clock_xy, (xy[0], xy[1], 0.25), decoy_xy=s.decoy_xy, clutter=s.clutter)
        e.reset(seed=s.seed, options={"scenario": sc})
        for _ in range(15):
            _, r, term, _, info = e.step(np.array([0, 0, -0.025], np.float32))
            assert not term and r == 0.0
        assert info["pressed"] in ("decoy", "clutter")
    e.close()
