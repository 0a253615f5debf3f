"""Training: checkpoints that rebuild the policy alone, resuming, kills, and mismatches."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time

import pytest
import torch

from helpers import ROOT, synthetic_store, tiny_spec, train_until
from soundact.checkpoint import CheckpointError, load_policy, load_train_state, read_policy_file, save_policy
from soundact.specs import dump_spec
from soundact.train.trainer import train


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "episodes.zarr"
    synthetic_store(path)
    return path


def test_training_writes_a_self_contained_checkpoint(dataset, tmp_path):
    spec = tiny_spec("ours")
    result = train(spec, dataset, tmp_path / "run", max_steps=3, progress=False, log_every=1)
    assert result.steps == 3
    run = tmp_path / "run"
    assert (run / "spec.yaml").read_text() == dump_spec(spec)
    with open(run / "metrics.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["step"]) for r in rows] == [1, 2, 3]
    assert all(float(r["loss"]) > 0 for r in rows)
    # the checkpoint alone rebuilds the policy, normaliser included
    policy = load_policy(run / "model.safetensors")
    assert policy.spec == spec
    assert bool(policy.normalizer.fitted)
    assert torch.allclose(policy.normalizer.action_max, torch.tensor([0.0, 0.02, 0.0]))
    o = spec.observation
    obs = {"image": torch.rand(1, 2, 3, o.image_size, o.image_size), "state": torch.zeros(1, 2, 4),
           "audio": torch.zeros(1, 2, o.audio_samples)}
    actions = policy.predict_action_chunk(obs)
    assert actions.shape == (1, spec.action.horizon, 3)


def test_a_flow_head_trains_checkpoints_and_samples_in_the_steps_asked(dataset, tmp_path):
    spec = tiny_spec("ours_flow")
    assert spec.head.name == "flow_unet"
    train(spec, dataset, tmp_path / "run", max_steps=3, progress=False, log_every=1)
    policy = load_policy(tmp_path / "run")
    assert policy.spec == spec and policy.head.params.num_inference_steps == 2
    o = spec.observation
    obs = {"image": torch.rand(1, 2, 3, o.image_size, o.image_size), "state": torch.zeros(1, 2, 4),
           "audio": torch.zeros(1, 2, o.audio_samples)}
    calls = []
    policy.head.unet.final.register_forward_hook(lambda *_: calls.append(1))
    policy.set_inference_steps(1)
    assert policy.predict_action_chunk(obs).shape == (1, spec.action.horizon, 3) and len(calls) == 1
    with pytest.raises(ValueError, match="0 inference steps for the flow_unet head"):
        policy.set_inference_steps(0)


def test_resuming_continues_from_the_last_checkpoint(dataset, tmp_path):
    spec = tiny_spec("audio_only")
    run = tmp_path / "run"
    train_until(spec, dataset, run, max_steps=4, stop_after=2, progress=False, log_every=1)
    first = read_policy_file(run)[2]["step"]
    result = train(spec, dataset, run, max_steps=4, progress=False, log_every=1)
    assert (first, result.steps) == (2, 4)
    with open(run / "metrics.csv") as fh:
        assert [int(r["step"]) for r in csv.DictReader(fh)] == [1, 2, 3, 4]


def test_resuming_with_another_spec_is_refused(dataset, tmp_path):
    run = tmp_path / "run"
    train(tiny_spec("audio_only"), dataset, run, max_steps=1, progress=False)
    with pytest.raises(ValueError, match="different spec"):
        train(tiny_spec("audio_only", lr=5e-4), dataset, run, max_steps=2, progress=False)


def test_a_checkpoint_whose_spec_does_not_match_its_weights_is_refused(dataset, tmp_path):
    from soundact.policy import SoundActPolicy

    small, other = tiny_spec("audio_only"), tiny_spec("ours")
    policy = SoundActPolicy(small)
    policy.spec = other  # a file claiming one spec but holding another's weights
    save_policy(tmp_path / "bad.safetensors", policy)
    with pytest.raises(CheckpointError, match="does not match the model its spec builds"):
        load_policy(tmp_path / "bad.safetensors")
    (tmp_path / "junk.safetensors").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a readable safetensors file"):
        load_policy(tmp_path / "junk.safetensors")
    with pytest.raises(CheckpointError, match="does not exist"):
        load_policy(tmp_path / "absent.safetensors")


def test_a_spec_the_dataset_cannot_serve_fails_up_front(dataset, tmp_path):
    from soundact.data.store import DatasetError

    spec = tiny_spec("ours")
    spec = spec.model_copy(update={"observation": spec.observation.model_copy(update={"audio_channels": 4})})
    with pytest.raises(DatasetError, match="4 audio channels"):
        train(spec, dataset, tmp_path / "run", max_steps=1, progress=False)
    assert not (tmp_path / "run").exists()


KILL_SCRIPT = """
import sys, time
sys.path.insert(0, {tests!r})
from helpers import tiny_spec
from soundact.train.trainer import train
import soundact.train.trainer as T
real_save = T.save_train_state
def slow_save(path, state):  # make each checkpoint take a while, so the kill can land during a write
    real_save(path, state); print("CKPT", state["step"], flush=True); time.sleep(0.3)
T.save_train_state = slow_save
train(tiny_spec("audio_only", checkpoint_every=1), {data!r}, {run!r}, max_steps=50, progress=False)
"""


def test_killing_training_loses_only_the_steps_since_the_last_checkpoint(dataset, tmp_path):
    run = tmp_path / "run"
    code = KILL_SCRIPT.format(tests=str(ROOT / "tests"), data=str(dataset), run=str(run))
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True,
                            env=dict(os.environ, OMP_NUM_THREADS="1"))
    seen = []
    deadline = time.time() + 120
    while len(seen) < 3 and time.time() < deadline:
        line = proc.stdout.readline()
        if line.startswith("CKPT"):
            seen.append(int(line.split()[1]))
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert len(seen) >= 3, "training never reached its third checkpoint"
    # the checkpoint on disk is intact and at least as new as the last one announced
    step = read_policy_file(run)[2]["step"]
    assert step >= seen[-1] - 1
    assert load_train_state(run / "train_state.pt")["step"] >= step
    planned = json.loads((run / "run.json").read_text())["total_steps"]  # the killed run's budget (its epochs)
    result = train(tiny_spec("audio_only", checkpoint_every=1), dataset, run, max_steps=50, progress=False)
    assert result.steps == planned and planned > step


def test_two_process_ddp_training_on_cpu_with_gloo(dataset, tmp_path):
    run = tmp_path / "run"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
           str(ROOT / "tests" / "ddp_worker.py"), str(dataset), str(run)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300,
                          env=dict(os.environ, OMP_NUM_THREADS="1"))
    assert proc.returncode == 0, proc.stderr[-3000:]
    sums = sorted((run / f"rank{r}.txt").read_text() for r in (0, 1))
    assert sums[0] == sums[1], "the two processes ended with different weights"
    assert read_policy_file(run)[2]["step"] == 3
