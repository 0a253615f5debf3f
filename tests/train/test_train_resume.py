"""Exact resume: training killed with SIGKILL at random moments (once in the middle of a checkpoint write) and
resumed each time ends with the weights of an uninterrupted run, bit for bit; no checkpoint on disk is ever
unreadable. Also: the random states a checkpoint holds, and validation on held-out episodes.

Bit-identity is a promise on one machine: the killed runs and the reference run here, side by side. The same
seed on another CPU kind (another vendor or instruction set) rounds differently and gives other weights, so no
test compares weights against values written elsewhere."""

from __future__ import annotations

import csv
import os
import random
import signal
import time

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from helpers import synthetic_store, tiny_spec
from soundact.checkpoint import load_train_state, read_policy_file
from soundact.train.trainer import rng_state, set_rng_state, train, validation_episodes

# "ours": augmentations and diffusion noise draw from the global generators, so a checkpoint that missed a
# random state would show; two DataLoader workers in the killed runs (none in the reference), so the loaders
# must not draw from the global generator either
TRAINING = {"epochs": 4, "checkpoint_every": 2, "warmup_steps": 2}
STEPS = 24


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "episodes.zarr"
    synthetic_store(path)
    return path


class Segment:
    """One training process, forked from this one (the imports are already done: a fresh interpreter would spend
    most of the test importing torch), and killed with SIGKILL like any other process. It reports on a pipe."""

    def __init__(self, dataset, run, workers, pause=0.0):
        read, write = os.pipe()
        self.pid = os.fork()
        if self.pid == 0:  # the child: train, never return into pytest
            os.close(read)
            code = 1
            try:
                self._train(dataset, run, workers, pause, os.fdopen(write, "w", buffering=1))
                code = 0
            except BaseException:  # noqa: BLE001 - reported to the parent through stderr and the exit code
                import traceback

                traceback.print_exc()
            finally:
                os._exit(code)
        os.close(write)
        self.out = os.fdopen(read)

    @staticmethod
    def _train(dataset, run, workers, pause, out):
        import soundact.checkpoint as C

        torch.set_num_threads(1)  # the same arithmetic in every segment
        if pause:  # widen the moment between a checkpoint's temporary file and its rename, so a kill lands there
            real = C._atomic

            def slow(path, write):
                def write_then_wait(tmp):
                    write(tmp)
                    print("WRITING", path.name, file=out)
                    time.sleep(pause)
                real(path, write_then_wait)
            C._atomic = slow
        train(tiny_spec("ours", **TRAINING), dataset, run, max_steps=STEPS, progress=False, log_every=1,
              num_workers=workers, tensorboard=False)
        print("DONE", file=out)

    def poll(self):
        pid, status = os.waitpid(self.pid, os.WNOHANG)
        return None if pid == 0 else status

    def kill(self):
        os.kill(self.pid, signal.SIGKILL)
        os.waitpid(self.pid, 0)

    def finish(self, timeout=120):
        deadline = time.time() + timeout
        while (status := self.poll()) is None:
            if time.time() > deadline:
                self.kill()
                pytest.fail("a training segment did not finish in time")
            time.sleep(0.05)
        assert os.waitstatus_to_exitcode(status) == 0, "a training segment failed (its traceback is above)"
        assert "DONE" in self.out.read()


def _losses(run):
    with open(run / "metrics.csv", newline="") as fh:
        return {int(r["step"]): r["loss"] for r in csv.DictReader(fh)}


def _last_step(run):
    try:
        steps = list(_losses(run))
    except (FileNotFoundError, KeyError, ValueError):
        return 0
    return steps[-1] if steps else 0


def _check_readable(run):
    """Every checkpoint file on disk loads (the checks raise on a truncated or corrupt one)."""
    state = load_train_state(run / "train_state.pt")
    _, _, extra = read_policy_file(run / "model.safetensors")
    return int(state["step"]), int(extra["step"])


def _kill_at_step(seg, run, target, deadline):
    while _last_step(run) < target:
        if seg.poll() is not None:
            pytest.fail(f"training ended before step {target}")
        if time.time() > deadline:
            seg.kill()
            pytest.fail(f"training never reached step {target}")
        time.sleep(0.01)
    seg.kill()


def _kill_during_write(seg, file_name):
    for line in seg.out:
        if line.split() == ["WRITING", file_name]:
            seg.kill()  # its temporary file is written, the rename not done
            return
    seg.kill()
    pytest.fail(f"no checkpoint write of {file_name} seen")


def _weights(run):
    return load_file(str(run / "model.safetensors")), load_train_state(run / "train_state.pt")["model"]


def test_sigkilled_and_resumed_training_is_bit_identical_to_an_uninterrupted_run(dataset, tmp_path):
    reference, killed = tmp_path / "reference", tmp_path / "killed"
    Segment(dataset, reference, workers=0).finish()

    rng = random.Random()  # the moments are random; printed so a failure can be replayed by hand
    # one kill in each third of the run: kills closer than a checkpoint interval (plus the log row written just before
    # a checkpoint) would all resume from the same checkpoint and test less
    thirds = [(3, 8), (10, 15), (17, STEPS - 2)]
    targets = [rng.randrange(lo, hi) for lo, hi in thirds]
    write_kill = rng.choice(["train_state.pt", "model.safetensors"])
    print("kill steps", targets, "and during a write of", write_kill)
    deadline = time.time() + 120
    seen = []
    for i, target in enumerate(targets):
        _kill_at_step(Segment(dataset, killed, workers=2 if i == 0 else 0), killed, target, deadline)
        seen.append(_check_readable(killed))
        if i == 0:  # then once in the middle of a checkpoint write
            _kill_during_write(Segment(dataset, killed, workers=0, pause=0.3), write_kill)
            assert list(killed.glob(f".{write_kill}.tmp-*")), "the kill did not land between write and rename"
            seen.append(_check_readable(killed))
    states = [s for s, _ in seen]
    assert len(set(states)) >= 3, f"the kills all landed at the same checkpoint: {seen}"
    assert all(m <= s for s, m in seen)  # the policy file is never ahead of the training state

    Segment(dataset, killed, workers=2).finish()
    assert not list(killed.glob(".*.tmp-*")), "half-written checkpoints of the killed runs were left behind"

    (model_a, raw_a), (model_b, raw_b) = _weights(reference), _weights(killed)
    assert model_a.keys() == model_b.keys() and raw_a.keys() == raw_b.keys()
    assert [k for k in model_a if not torch.equal(model_a[k], model_b[k])] == [], "EMA weights differ"
    assert [k for k in raw_a if not torch.equal(raw_a[k], raw_b[k])] == [], "raw weights differ"
    # the steps recomputed after each resume gave the same losses, and the log has each step once
    assert _losses(killed) == _losses(reference) and list(_losses(reference)) == list(range(1, STEPS + 1))


def test_the_random_states_round_trip_through_a_weights_only_load(tmp_path):
    dev = torch.device("cpu")
    random.seed(1), np.random.seed(2), torch.manual_seed(3)
    np.random.standard_normal()  # leaves a cached Gaussian in NumPy's state
    state = rng_state(dev)
    torch.save(state, tmp_path / "rng.pt")
    expected = (random.random(), np.random.standard_normal(3).tolist(), torch.rand(3).tolist())
    random.seed(9), np.random.seed(9), torch.manual_seed(9)
    set_rng_state(torch.load(tmp_path / "rng.pt", weights_only=True), dev)
    assert (random.random(), np.random.standard_normal(3).tolist(), torch.rand(3).tolist()) == expected


def test_validation_episodes_are_spread_and_never_all_of_the_dataset():
    assert validation_episodes("auto", 9) == []
    assert validation_episodes("auto", 80) == [13, 40, 66]
    assert validation_episodes(2, 4) == [1, 3]
    assert validation_episodes(0, 80) == []
    with pytest.raises(ValueError, match="val_episodes = 3 leaves no episode to train on"):
        validation_episodes(3, 3)


def test_validation_loss_on_held_out_episodes_is_logged_and_plotted(tmp_path):
    data = tmp_path / "data.zarr"
    synthetic_store(data, episodes=4, steps=8)
    run = tmp_path / "run"
    spec = tiny_spec("audio_only", val_episodes=1, val_every=2)
    result = train(spec, data, run, max_steps=5, progress=False, log_every=100, tensorboard=False)
    with open(run / "metrics.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    val = {int(r["step"]): float(r["val_loss"]) for r in rows if r["val_loss"]}
    assert sorted(val) == [2, 4, 5]  # every val_every steps and at the end
    assert all(np.isfinite(v) and v > 0 for v in val.values()) and result.val_loss == pytest.approx(val[5], abs=1e-6)
    assert load_train_state(run / "train_state.pt")["val_episodes"] == [2]
    png = (run / "loss.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 2000
    # the same validation loss for the same weights: a fixed generator, and training's generators untouched
    from soundact.train.trainer import Trainer

    t = Trainer(spec, data, run, max_steps=5, progress=False, tensorboard=False)
    t.setup()
    # the held-out episode is not trained on: 3 episodes of 8 windows
    assert t.val_episodes == [2] and sorted(set(t.dataset.episodes)) == [0, 1, 3] and len(t.dataset) == 24
    before = torch.get_rng_state()
    assert t.validate() == pytest.approx(val[5], abs=1e-6) and t.validate() == t.validate()
    assert torch.equal(torch.get_rng_state(), before)
    t.finish(completed=False)


def test_tensorboard_events_beside_the_csv(dataset, tmp_path):
    pytest.importorskip("tensorboard")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run = tmp_path / "run"
    train(tiny_spec("audio_only"), dataset, run, max_steps=3, progress=False, log_every=1)
    acc = EventAccumulator(str(run / "tensorboard"))
    acc.Reload()
    assert [e.step for e in acc.Scalars("loss/train")] == [1, 2, 3]
    assert {"loss/train", "lr"} <= set(acc.Tags()["scalars"])
    with open(run / "metrics.csv", newline="") as fh:
        csv_losses = [float(r["loss"]) for r in csv.DictReader(fh)]
    assert [e.value for e in acc.Scalars("loss/train")] == pytest.approx(csv_losses, rel=1e-5)
    assert not (tmp_path / "off").exists()
    train(tiny_spec("audio_only"), dataset, tmp_path / "off", max_steps=1, progress=False, tensorboard=False)
    assert not (tmp_path / "off" / "tensorboard").exists()
    # the command line: on when installed, --no-tensorboard switches it off
    from soundact.cli import main
    from soundact.specs import dump_spec

    spec = tmp_path / "spec.yaml"
    spec.write_text(dump_spec(tiny_spec("audio_only")))
    for flag, expected in (([], True), (["--no-tensorboard"], False)):
        out = tmp_path / f"cli{len(flag)}"
        assert main(["train", str(spec), "--data", str(dataset), "--out", str(out), "--max-steps", "1",
                     "--no-progress", *flag]) == 0
        assert (out / "tensorboard").is_dir() == expected and (out / "loss.png").is_file()


def test_a_run_from_before_validation_and_full_random_states_resumes(dataset, tmp_path):
    """A train_state.pt written by the earlier trainer: no val_episodes in its spec or state, only torch's
    random state. It resumes (on every episode, as it started) instead of being refused as another spec."""
    run = tmp_path / "run"
    train(tiny_spec("audio_only"), dataset, run, max_steps=2, progress=False, tensorboard=False)
    state = load_train_state(run / "train_state.pt")
    old_spec = "".join(line for line in state["spec"].splitlines(keepends=True) if "  val_" not in line)
    assert old_spec != state["spec"]
    state.update(spec=old_spec, rng={"torch": state["rng"]["torch"]})
    del state["val_episodes"]
    torch.save(state, run / "train_state.pt")
    (run / "run.json").unlink()  # nor had its run folder a run record
    result = train(tiny_spec("audio_only"), dataset, run, max_steps=4, progress=False, tensorboard=False)
    assert result.steps == 4 and load_train_state(run / "train_state.pt")["val_episodes"] == []
    with pytest.raises(ValueError, match="different spec"):  # a real difference is still refused
        train(tiny_spec("audio_only", lr=5e-4), dataset, run, max_steps=5, progress=False)
