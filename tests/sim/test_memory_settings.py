"""The memory settings: the clock stops (or beeps once), the arm is held until the silence is longer than any audio
window, the time limit counts from the release, and the expert's demonstrations of them say "stay" while held."""

from __future__ import annotations

import numpy as np
import pytest

from soundact.settings import HOLD_SILENCE_S, MEMORY_SETTINGS, SETTINGS
from soundact.sim import RingOffEnv
from soundact.sim.env import CONTROL_RATE
from soundact.sim.expert import ScriptedExpert
from soundact.sim.scenarios import SINGLE_BEEP_S, SOUND_STOPS_S, sample_scenario, scenario_set


def _rms_db(block: np.ndarray) -> float:
    return float(20 * np.log10(np.sqrt(np.mean(np.square(block.astype(np.float64)))) + 1e-12))


def _play(setting, scenario, expert=True, **env_kwargs):
    """Run one episode; returns the env, each step's (obs, info) and the tips."""
    env = RingOffEnv(setting=setting, image_size=32, render_image=False, **env_kwargs)
    obs, info = env.reset(seed=scenario.seed, options={"scenario": scenario})
    agent = ScriptedExpert()
    agent.reset(scenario.seed)
    steps = [(obs, info)]
    tips = [env.tip]
    done = False
    while not done:
        action = agent.act(env) if expert else np.array([0.0, 0.02, 0.0])
        obs, _, terminated, truncated, info = env.step(action)
        steps.append((obs, info))
        tips.append(env.tip)
        done = terminated or truncated
    return env, steps, np.array(tips)


@pytest.mark.parametrize("setting", MEMORY_SETTINGS)
def test_each_memory_setting_has_ten_fixed_episodes_five_a_side(setting):
    fixed = scenario_set(setting)
    assert [s.clock_side for s in fixed] == ["left"] * 5 + ["right"] * 5
    assert len({s.seed for s in fixed}) == 10 and all(s.hold_silence_s == HOLD_SILENCE_S for s in fixed)
    if setting == "single_beep":
        assert all(SINGLE_BEEP_S[0] <= s.beep_s <= SINGLE_BEEP_S[1] and s.clock_stop_s is None for s in fixed)
    else:
        assert all(s.clock_stop_s == SOUND_STOPS_S[setting] and s.beep_s is None for s in fixed)
    if setting == "stops_with_distractor":
        assert all(len(s.distractors) == 1 and np.sign(s.distractors[0].position[1]) == -np.sign(s.clock_xy[1])
                   for s in fixed)  # the distractor on the other side
    assert not {s.seed for s in fixed} & {s.seed for other in SETTINGS for s in scenario_set(other)}


def test_the_alarm_stops_and_the_arm_is_held_until_the_silence_is_long_enough():
    sc = scenario_set("sound_stops_1s")[0]
    env, steps, tips = _play("sound_stops_1s", sc)
    onset, end, hold = env.clock_onset_step, env.sound_end_step, env.hold_steps
    assert end - onset == pytest.approx(1.0 * CONTROL_RATE, abs=2)  # rings for 1 s from its first beep
    assert hold == end + int(np.ceil(HOLD_SILENCE_S * CONTROL_RATE))
    levels = [_rms_db(o["audio"]) for o, _ in steps]
    assert max(levels[onset:end + 1]) > -30  # the clock is heard while it rings
    assert max(levels[end + 10:hold]) < -55  # half a second after it stops: only the microphones' noise
    np.testing.assert_array_equal(tips[:hold + 1], np.repeat(tips[:1], hold + 1, axis=0))  # held: not a move
    assert [i["held"] for _, i in steps[1:hold + 1]] == [True] * hold and not steps[hold + 1][1]["held"]
    assert np.linalg.norm(tips[-1] - tips[0]) > 0.1 and steps[-1][1]["success"]  # released, the expert finds it


def test_a_single_beep_lasts_its_length():
    sc = scenario_set("single_beep")[3]
    env, steps, _ = _play("single_beep", sc)
    assert 0 <= env.sound_end_step - env.clock_onset_step <= int(np.ceil(sc.beep_s * CONTROL_RATE)) + 1
    levels = [_rms_db(o["audio"]) for o, _ in steps]
    assert max(levels[env.clock_onset_step:env.sound_end_step + 1]) > -30
    assert max(levels[env.sound_end_step + 10:env.hold_steps]) < -55


def test_the_distractor_keeps_sounding_after_the_clock_stops():
    sc = scenario_set("stops_with_distractor")[0]
    env, steps, _ = _play("stops_with_distractor", sc)
    levels = [_rms_db(o["audio"]) for o, _ in steps]
    assert np.median(levels[env.sound_end_step + 10:env.hold_steps]) > -45


def test_the_time_limit_counts_from_the_release():
    sc = scenario_set("sound_stops_0.5s")[1]
    env, steps, _ = _play("sound_stops_0.5s", sc, expert=False, max_episode_steps=10)
    assert len(steps) - 1 == env.hold_steps + 10 and not steps[-1][1]["success"]


def test_a_hold_without_a_sound_that_ends_is_refused():
    from soundact.sim.errors import SimError

    base = sample_scenario("in_distribution", 3)
    from dataclasses import replace

    with pytest.raises(SimError, match="hold_silence_s needs a sound that ends"):
        replace(base, hold_silence_s=2.5).validate()
    with pytest.raises(SimError, match="exclude each other"):
        replace(base, setting="single_beep", beep_s=0.2, clock_stop_s=1.0).validate()


def test_the_paper_settings_have_no_hold():
    for setting in SETTINGS:
        sc = scenario_set(setting)[0]
        env = RingOffEnv(setting=setting, image_size=32, render_image=False)
        env.reset(seed=sc.seed, options={"scenario": sc})
        assert env.hold_steps == 0 and env.sound_end_step is None
        env.close()


def test_collect_mixes_memory_episodes_and_the_expert_stays_while_held(tmp_path):
    from soundact.data.store import EpisodeStore
    from soundact.sim.collect import CollectError, collect

    store = collect(tmp_path / "mix", 3, image_size=32, seed=0, progress=False, memory_mix=1.0)
    assert store.meta["sim"]["memory_mix"] == 1.0
    EpisodeStore.open(tmp_path / "mix").verify()  # the dataset's own rules hold
    for e in range(3):
        info, ep = store.episode_info(e), store.episode(e)
        assert info["setting"] in MEMORY_SETTINGS and info["hold_steps"] > 40 and info["success"]
        held = ep.action[: info["hold_steps"]]
        assert np.abs(held).max() < 0.005  # the operator's hand settling, not a move
        np.testing.assert_allclose(ep.state[: info["hold_steps"], :3], np.repeat(ep.state[:1, :3], info["hold_steps"], 0))
    with pytest.raises(CollectError, match="memory_mix"):
        collect(tmp_path / "mix", 4, image_size=32, seed=0, progress=False)  # another mix: refused
    plain = collect(tmp_path / "plain", 2, image_size=32, seed=0, progress=False)
    assert "memory_mix" not in plain.meta["sim"]
    assert [plain.episode_info(e)["setting"] for e in range(2)] == ["in_distribution"] * 2


def _path_after_release(setting, scenario, memory_search):
    """The tip's (x, y) at each step after the release, the expert's actions, and the outcome."""
    from soundact.sim.expert import ScriptedExpert

    env = RingOffEnv(setting=setting, image_size=32, render_image=False, compute_audio=False)
    expert = ScriptedExpert(memory_search=memory_search)
    env.reset(seed=scenario.seed, options={"scenario": scenario})
    expert.reset(scenario.seed)
    path, actions, done, info = [], [], False, {}
    while not done:
        action = expert.act(env)
        actions.append(action)
        if env.steps > env.hold_steps:
            path.append(np.array(env.tip[:2], dtype=float))
        _, _, terminated, truncated, info = env.step(action)
        done = terminated or truncated
    env.close()
    return np.array(path), np.array(actions), bool(info["success"])


def test_the_across_first_path_keeps_its_depth_until_level_with_the_clock_and_still_succeeds():
    from soundact.sim.expert import LEVEL_Y, SEARCH_X

    forward = next(sc for sc in scenario_set("sound_stops_1s") if sc.clock_xy[0] > 0.6)
    path, _, ok = _path_after_release("sound_stops_1s", forward, "across_first")
    default, _, ok_default = _path_after_release("sound_stops_1s", forward, "privileged")
    assert ok and ok_default
    across = np.abs(path[:, 1] - forward.clock_xy[1]) > LEVEL_Y + 0.01
    assert np.abs(path[across, 0] - SEARCH_X).max() < 0.03  # across at the search depth (plus path noise)...
    assert path[~across, 0].max() > forward.clock_xy[0] - 0.02  # ...then along x to the clock
    halfway = np.abs(default[:, 1]) > 0.5 * abs(forward.clock_xy[1])
    assert default[halfway, 0][0] > SEARCH_X + 0.05  # the default path is diagonal: well forward by halfway across
    for sc in scenario_set("single_beep"):  # every fixed episode still succeeds, the clock behind the start too
        assert _path_after_release("single_beep", sc, "across_first")[2], sc.name


def test_the_across_first_path_leaves_the_paper_settings_alone_and_sees_the_whole_region_s_depth():
    from soundact.sim import scene
    from soundact.sim.expert import SEARCH_X, ScriptedExpert
    from soundact.sim.scenarios import CLOCK_REGION_X

    sc = scenario_set("in_distribution")[0]
    a = _path_after_release("in_distribution", sc, "across_first")[1]
    b = _path_after_release("in_distribution", sc, "privileged")[1]
    np.testing.assert_array_equal(a, b)
    for z in (0.21, 0.27):  # the expert's cruise heights
        assert scene.clock_in_view(np.array([SEARCH_X, 0.4, z]), (CLOCK_REGION_X[0], 0.4), margin_px=8, image_size=224)
    with pytest.raises(ValueError, match="memory_search must be one of privileged, across_first, got 'blind'"):
        ScriptedExpert(memory_search="blind")


def test_collect_records_the_memory_search_and_refuses_to_mix_two(tmp_path):
    from soundact.sim.collect import CollectError, collect

    store = collect(tmp_path / "s", 1, image_size=32, seed=0, progress=False, memory_mix=1.0,
                    memory_search="across_first")
    assert store.meta["sim"]["memory_search"] == "across_first" and store.episode_info(0)["success"]
    with pytest.raises(CollectError, match=r"memory_search='across_first', this run asks for 'privileged'"):
        collect(tmp_path / "s", 2, image_size=32, seed=0, progress=False, memory_mix=1.0)
    with pytest.raises(CollectError, match="memory_search must be one of"):
        collect(tmp_path / "t", 1, image_size=32, progress=False, memory_search="nope")
