"""The scripted expert turns the clock off in every setting it was designed for, with human-like variation."""

from __future__ import annotations

import numpy as np
import pytest

import soundact.sim as sim
from soundact.sim.expert import ScriptedExpert, run_episode
from soundact.sim.scenarios import sample_training_scenario, scenario_set


@pytest.fixture(scope="module")
def env():
    # the expert reads privileged state only: no images or audio needed to test it
    e = sim.RingOffEnv(render_image=False, compute_audio=False)
    yield e
    e.close()


@pytest.mark.parametrize("setting", sim.SETTINGS)
def test_expert_succeeds_in_each_evaluation_setting(env, setting):
    results = [run_episode(env, ScriptedExpert(), seed=s.seed, options={"scenario": s}) for s in scenario_set(setting)]
    sr = np.mean([r["success"] for r in results])
    psr = np.mean([r["precise_success"] for r in results])
    assert sr >= 0.95 and psr >= 0.9, (setting, sr, psr)
    assert max(r["step"] for r in results) < sim.MAX_EPISODE_STEPS


def test_expert_succeeds_on_training_scenarios_and_varies_like_a_person(env):
    expert = ScriptedExpert()
    infos, lengths = [], []
    for i in range(40):
        info, steps, _ = run_episode(env, expert, seed=i, options={"scenario": sample_training_scenario(i)}, record=True)
        infos.append(info)
        lengths.append(len(steps))
    assert np.mean([r["success"] for r in infos]) >= 0.95
    assert np.std(lengths) > 3  # speed and timing vary between episodes


def test_expert_style_is_reproducible_from_its_seed(env):
    s = sample_training_scenario(3)

    def actions(expert_seed):
        _, steps, _ = run_episode(env, ScriptedExpert(), seed=3, options={"scenario": s}, expert_seed=expert_seed, record=True)
        return np.stack([a for _, a in steps])

    a, b, c = actions(1), actions(1), actions(2)
    np.testing.assert_array_equal(a, b)
    assert a.shape != c.shape or not np.allclose(a, c)


def test_expert_moves_across_first_and_goes_the_right_way(env):
    # before the clock is in view the motion is mostly sideways, towards the clock's side
    for s in scenario_set("in_distribution"):
        _, steps, _ = run_episode(env, ScriptedExpert(), seed=s.seed, options={"scenario": s}, record=True)
        a = np.stack([act for _, act in steps[:10]])
        sign = 1 if s.clock_side == "left" else -1
        assert sign * a[:, 1].sum() > 0.05
        assert np.abs(a[:, 0]).sum() < 0.5 * np.abs(a[:, 1]).sum()
