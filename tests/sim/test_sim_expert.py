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


@pytest.fixture(scope="module")
def audio_env():
    e = sim.RingOffEnv(render_image=False)
    yield e
    e.close()


def _db(audio) -> float:
    return 10 * np.log10(float(np.mean(np.asarray(audio, dtype=np.float64) ** 2)) + 1e-20)


def test_clock_onset_step_is_the_first_observation_with_a_beep(audio_env):
    onsets = []
    for seed in range(12):
        obs, _ = audio_env.reset(seed=seed, options={"scenario": sample_training_scenario(seed)})
        k = audio_env.unwrapped.clock_onset_step
        onsets.append(k)
        levels = [_db(obs["audio"])]
        for _ in range(k + 1):
            obs, *_ = audio_env.step(np.zeros(3))
            levels.append(_db(obs["audio"]))
        # before the onset: only the room's hum and the microphones' noise; at it, the clock, far above them
        assert all(v < -50 for v in levels[:k]), (seed, k, levels)
        assert levels[k] > -40, (seed, k, levels)
    assert max(onsets) > 0 and min(onsets) == 0  # some episodes start in a silent gap, some mid-beep


def test_expert_does_not_move_before_it_could_have_heard_the_clock(audio_env):
    waited = 0
    for seed in range(12):
        s = sample_training_scenario(seed)
        _, steps, _ = run_episode(audio_env, ScriptedExpert(), seed=seed, options={"scenario": s}, record=True)
        k = audio_env.unwrapped.clock_onset_step
        before = np.stack([a for _, a in steps[:k]]) if k else np.zeros((0, 3))
        # a settling hand (about 1 mm a step), not the cruise (40..70 % of the arm's step limit)
        assert np.abs(before).max(initial=0.0) < 0.25 * audio_env.unwrapped.max_step, (seed, k)
        after = np.stack([a for _, a in steps[k : k + 14]])
        assert (1 if s.clock_side == "left" else -1) * after[:, 1].sum() > 0.05, (seed, k)
        waited += k > 0
    assert waited > 0
