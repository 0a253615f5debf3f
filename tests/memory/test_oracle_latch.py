"""The oracle memory (simulation only): it latches the true source position while the source is heard and tells the
policy where it is from the arm; it reads that ground truth from each episode's info in training and from
``reset(privileged=...)`` in the runner, and says clearly where it is missing."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from helpers import synthetic_store, tiny_spec
from soundact.errors import DatasetError
from soundact.memory.features import LEVEL, N_FEATURES
from soundact.policy import SoundActPolicy
from soundact.runtime import PolicyRunner
from soundact.runtime.errors import RunnerConfigError
from soundact.specs import load_spec


def _policy(**params):
    spec = load_spec(tiny_spec("ours").model_dump(), {"memory": {"name": "oracle_latch", "params": params}})
    torch.manual_seed(0)
    policy = SoundActPolicy(spec)
    policy.normalizer.fit({"state": torch.randn(32, 4), "action": 0.01 * torch.randn(32, 3)})
    return policy.eval()


def _features(level_db, xy):
    f = torch.zeros(1, N_FEATURES + 2)
    f[0, LEVEL] = level_db / 60.0
    f[0, N_FEATURES:] = torch.tensor(xy)
    return f


def test_it_knows_nothing_before_the_sound_and_the_true_offset_after():
    memory = _policy().memory
    state, pose = memory.initial_state(1), torch.tensor([[0.1, -0.2, 0.3]])
    state = memory.step(state, _features(-80.0, (0.5, 0.4)), pose)  # silent: nothing learnt, not even the position
    assert memory.summary(state, pose)[0, :3].tolist() == [0.0, 0.0, 0.0]
    state = memory.step(state, _features(-20.0, (0.5, 0.4)), pose)  # heard
    for _ in range(10):  # silence again: the latch keeps it, and the offset follows the arm
        state = memory.step(state, _features(-80.0, (9.0, 9.0)), pose)
    moved = torch.tensor([[0.3, 0.1, 0.3]])
    summary = memory.summary(state, moved)
    assert summary[0, 0] == 1.0
    torch.testing.assert_close(summary[0, 1:3], torch.tensor([0.2, 0.3]) * 5.0)
    assert summary[0, 3] == pytest.approx(10 / (10.0 * memory.control_rate))


def test_training_reads_the_source_from_each_episode_s_info(tmp_path):
    from soundact.data.windows import ObservationWindows

    data = tmp_path / "ds.zarr"
    synthetic_store(data, episodes=2, steps=10, audio_rate=48000, info_of=lambda e: {"clock_xy": [0.4 + e, -0.1]})
    policy = _policy(history_steps=6)
    windows = ObservationWindows(data, policy.spec.observation, policy.spec.action)
    windows.attach_memory(policy.memory)
    item = windows[12]  # episode 1
    assert item["history"].shape == (6, N_FEATURES + 2)
    assert item["history"][-1, N_FEATURES:].tolist() == pytest.approx([1.4, -0.1])
    from soundact.train.trainer import train

    result = train(policy.spec, data, tmp_path / "run", max_steps=2, progress=False)
    assert result.steps == 2 and np.isfinite(result.final_loss)

    bare = tmp_path / "bare.zarr"
    synthetic_store(bare, episodes=1, steps=10, audio_rate=48000)
    windows = ObservationWindows(bare, policy.spec.observation, policy.spec.action)
    with pytest.raises(DatasetError, match=r"bare.zarr: episode 0's info: .*reads the simulator's 'clock_xy'"):
        windows.attach_memory(policy.memory)


def test_the_runner_needs_the_ground_truth_and_refuses_a_bad_one():
    policy = _policy()
    obs = {"image": np.zeros((40, 40, 3), np.uint8), "state": np.array([0.4, 0.0, 0.25, 0.0], np.float32),
           "audio": np.zeros((2, 2400), np.float32)}
    runner = PolicyRunner(policy, audio_rate=48000)
    with pytest.raises(RunnerConfigError, match=r"reads privileged ground truth \(clock_xy\).*a robot cannot run it"):
        runner.select_action(obs)
    with pytest.raises(RunnerConfigError, match=r"reset\(privileged=...\): .*got \[0.1\]"):
        runner.reset(privileged={"clock_xy": [0.1]})
    runner.reset(privileged={"clock_xy": (0.5, 0.2)})
    action = runner.select_action(obs)
    assert np.isfinite(action).all()
    # the runner's features carry it at every step
    frame = runner.audio.latest(policy.memory.frame)[None, :2]
    assert policy.memory.step_features(frame, runner.privileged)[0, N_FEATURES:].tolist() == pytest.approx([0.5, 0.2])


def test_the_bearing_cue_tells_the_true_direction_from_where_it_was_heard_and_no_distance():
    memory = _policy(cue="bearing").memory
    heard_at = torch.tensor([[0.1, -0.2, 0.3]])
    state = memory.step(memory.initial_state(1), _features(-20.0, (0.4, 0.2)), heard_at)
    moved = torch.tensor([[0.2, 0.0, 0.3]])
    summary = memory.summary(state, moved)
    assert summary.shape == (1, 6) and summary[0, 0] == 1.0
    torch.testing.assert_close(summary[0, 1:3], torch.tensor([0.6, 0.8]))  # (0.3, 0.4) / 0.5: a unit vector
    torch.testing.assert_close(summary[0, 3:5], torch.tensor([-0.1, -0.2]) * 5.0)  # where it was heard, from here
    farther = memory.step(memory.initial_state(1), _features(-20.0, (0.7, 0.6)), heard_at)  # twice as far
    torch.testing.assert_close(memory.summary(farther, moved)[0, 1:3], summary[0, 1:3])


def test_evaluation_gives_the_oracle_each_scenario_s_clock(monkeypatch):
    from soundact.experiments.evaluate import evaluate
    from soundact.sim.scenarios import scenario_set

    policy = _policy()
    given: list = []
    original = PolicyRunner.reset

    def spy(self, privileged=None):
        given.append(privileged)
        return original(self, privileged)

    monkeypatch.setattr(PolicyRunner, "reset", spy)
    report = evaluate(policy, "sound_stops_1s", image_size=32, max_episodes=2, max_episode_steps=6, progress=False)
    assert len(report.episodes) == 2
    clocks = [[float(v) for v in sc.clock_xy] for sc in scenario_set("sound_stops_1s")[:2]]
    assert [g for g in given if g is not None] == [{"clock_xy": xy} for xy in clocks]


def test_the_lateral_cue_is_what_a_perfect_microphone_pair_measures_and_no_more():
    from soundact.sim import scene

    memory = _policy(cue="lateral").memory
    heard_at = np.array([0.35, 0.1, 0.25])
    clock = (0.6, 0.45)
    state = memory.step(memory.initial_state(1), _features(-20.0, clock), torch.tensor([heard_at], dtype=torch.float32))
    moved = torch.tensor([[0.5, 0.3, 0.2]])
    summary = memory.summary(state, moved)
    assert summary.shape == (1, 5) and summary[0, 0] == 1.0
    # the simulator's own rig: the difference of the paths to the two microphones over their spacing
    left, right = heard_at + scene.mic_offsets()
    source = np.array([clock[0], clock[1], scene.SOUND_HEIGHT])
    tdoa_cos = (np.linalg.norm(source - right) - np.linalg.norm(source - left)) / scene.MIC_SPACING
    assert float(summary[0, 1]) == pytest.approx(tdoa_cos, abs=0.02)
    torch.testing.assert_close(summary[0, 2:4], torch.tensor([-0.15, -0.2]) * 5.0)  # where it was heard, from here
    # no front/back: the source mirrored through the microphones' plane gives the same cue
    center_x = heard_at[0] + memory.params.mic_center[0]
    mirrored = memory.step(memory.initial_state(1), _features(-20.0, (2 * center_x - clock[0], clock[1])),
                           torch.tensor([heard_at], dtype=torch.float32))
    assert float(memory.summary(mirrored, moved)[0, 1]) == pytest.approx(float(summary[0, 1]), abs=1e-6)
    # and it keeps the cosine from where it was heard, not from where the arm is now
    later = memory.step(state, _features(-80.0, (9.0, 9.0)), moved)
    assert float(memory.summary(later, moved)[0, 1]) == pytest.approx(float(summary[0, 1]), abs=1e-6)
