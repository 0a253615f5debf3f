"""Run folders, resume and train flags: bad flags and overrides, user files where a run would go, a finished or
interrupted run resumed with something changed or its files damaged, and kill -9 in the middle of training (the
resumed run must equal a straight one bit for bit: a promise on one machine)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .harness import Case, cli
from .stores import Pristine, make_store, user_folder

SPEC = Path(__file__).resolve().parents[2] / "specs" / "ours.yaml"
QUIET = ("--no-progress", "--no-tensorboard", "--device", "cpu")
TINY = ("--profile", "cpu", "--profile", "tiny")

BAD_FLAGS = [
    (("--max-steps", "0"), "--max-steps"), (("--max-steps", "-3"), "--max-steps"),
    (("--max-steps", "1e3"), "--max-steps"), (("--batch-size", "0"), "batch_size"),
    (("--batch-size", "-2"), "batch_size"), (("--batch-size", "100000"), "batch_size"),
    (("--batch-size", "500"), "batch"), (("--epochs", "0"), "epochs"), (("--epochs", "-1"), "epochs"),
    (("--seed", "-1"), "seed"), (("--seed", "x"), "--seed"), (("--workers", "-1"), "--workers"),
    (("--workers", "100000"), "--workers"), (("--device", "cuda"), "cuda"), (("--device", "cuda:3"), "cuda"),
    (("--device", "tpu"), "tpu"), (("--device", "cpu:x"), "cpu:x"),
    (("--set", "training.lr=-1"), "lr"), (("--set", "training.lr=.nan"), "lr"), (("--set", "training.lr=1e9"), "lr"),
    (("--set", "training.batch_size=abc"), "batch_size"), (("--set", "training.no_such=1"), "no_such"),
    (("--set", "head.params.down_dims=[0]"), "down_dims"), (("--set", "training.precision=fp8"), "precision"),
    (("--set", "observation.image_size=100000"), "image_size"), (("--set", "nokey"), "--set"),
    (("--set", "training.ema_decay=1.5"), "ema"), (("--set", "training.warmup_steps=-4"), "warmup_steps"),
    (("--profile", "no_such_profile"), "no_such_profile"), (("--set", "observation.audio_seconds=0"), "audio_seconds"),
]


def _train(spec, data, out, *extra) -> Callable[[], object]:
    return lambda: cli("train", spec, "--data", data, "--out", out, *TINY, *QUIET, *extra)


class TrainedRun:
    """One finished tiny run (2 steps) and one interrupted at 2 of 4 steps, built once and copied per case."""

    def __init__(self, pristine: Pristine, root: Path):
        self.pristine, self.root = pristine, root
        self._done: Path | None = None

    def finished(self) -> Path:
        if self._done is None:
            data = self.pristine.get("small")
            self._done = self.root / "finished"
            result = cli("train", SPEC, "--data", data, "--out", self._done, *TINY, *QUIET, "--max-steps", "2")
            assert result.code == 0, result.err
        return self._done

    def copy(self, folder: Path) -> Path:
        dest = folder / "run"
        shutil.copytree(self.finished(), dest)
        return dest


def _damage_run(rng, run: Path, kind: str) -> tuple[str, tuple[str, ...]]:
    if kind == "train_state garbage":
        (run / "train_state.pt").write_bytes(rng.bytes(int(rng.integers(1, 4000))))
        return "train_state.pt: random bytes", ("train_state.pt",)
    if kind == "train_state truncated":
        data = (run / "train_state.pt").read_bytes()
        (run / "train_state.pt").write_bytes(data[: int(len(data) * rng.uniform(0.05, 0.95))])
        return "train_state.pt truncated", ("train_state.pt",)
    if kind == "train_state nan":
        import torch

        state = torch.load(run / "train_state.pt", weights_only=True)
        tensors = [(k, v) for k, v in _flat(state) if isinstance(v, torch.Tensor) and v.is_floating_point()]
        key, t = tensors[int(rng.integers(0, len(tensors)))]
        t.view(-1)[0] = float("nan")
        torch.save(state, run / "train_state.pt")
        return f"train_state.pt: NaN in {key}", ("train_state.pt",)
    if kind == "train_state byte":  # inside a tensor's record: a plausible number, which only the digest tells
        import struct
        import zipfile

        path = run / "train_state.pt"
        with zipfile.ZipFile(path) as z:
            records = [i for i in z.infolist() if "/data/" in i.filename and i.file_size >= 16]
        info = records[int(rng.integers(0, len(records)))]
        raw = bytearray(path.read_bytes())
        name_len, extra_len = struct.unpack("<HH", raw[info.header_offset + 26: info.header_offset + 30])
        at = info.header_offset + 30 + name_len + extra_len + int(rng.integers(0, info.file_size))
        raw[at] ^= 1 << int(rng.integers(0, 8))
        path.write_bytes(bytes(raw))
        return f"train_state.pt: a bit flipped inside {info.filename.split('/')[-1]}", ("train_state.pt",)
    if kind == "run.json":
        how = str(rng.choice(["garbage", "digest", "format", "steps"]))
        doc = json.loads((run / "run.json").read_text())
        if how == "garbage":
            (run / "run.json").write_text("{not json")
            return "run.json garbled", ("run.json",)
        if how == "digest":
            doc["data"]["digest"] = "0" * 64
        elif how == "format":
            doc["format"] = "something-else/9"
        else:
            doc["total_steps"] = "many"
        (run / "run.json").write_text(json.dumps(doc))
        return f"run.json: {how} changed", ("run.json",)
    if kind == "model gone":
        (run / "model.safetensors").unlink()
        (run / "train_state.pt").unlink()
        return "model.safetensors and train_state.pt deleted, run.json kept", ("train_state.pt",)
    if kind == "spec.yaml":
        (run / "spec.yaml").write_text(str(rng.choice(["head: [", "name: 3\n", "- a\n- b\n"])))
        return "the run's spec.yaml garbled", ("spec.yaml",)
    raise KeyError(kind)


def _flat(state, prefix=""):
    if isinstance(state, dict):
        for k, v in state.items():
            yield from _flat(v, f"{prefix}{k}.")
    elif isinstance(state, (list, tuple)):
        for i, v in enumerate(state):
            yield from _flat(v, f"{prefix}{i}.")
    else:
        yield prefix.rstrip("."), state


def _straight_vs_killed(root: Path, seed: int) -> Callable[[], object]:
    """kill -9 a training process at a random moment, resume it, and compare every tensor with a straight run."""

    def call():
        import torch
        from safetensors.torch import load_file

        data = root / "ds.zarr"
        if not data.exists():
            make_store(data, [12, 14, 12], seed=5)
        args = [sys.executable, "-m", "soundact", "train", str(SPEC), "--data", str(data), *TINY, *QUIET,
                "--max-steps", "12", "--set", "training.checkpoint_every=2"]
        env = dict(os.environ, OMP_NUM_THREADS="1")
        straight = root / "straight"
        if not (straight / "model.safetensors").exists():
            subprocess.run(args + ["--out", str(straight)], env=env, check=True, capture_output=True)
        killed = root / f"killed{seed}"
        rng = np.random.default_rng(seed)
        proc = subprocess.Popen(args + ["--out", str(killed)], env=env, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL)
        time.sleep(float(rng.uniform(5.0, 14.0)))  # imports take ~5 s: kill during the steps or the writes
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        done = subprocess.run(args + ["--out", str(killed)], env=env, capture_output=True, text=True)
        assert done.returncode == 0, done.stderr[-800:]
        a, b = load_file(straight / "model.safetensors"), load_file(killed / "model.safetensors")
        diff = [k for k in a if not torch.equal(a[k], b[k])]
        sa = torch.load(straight / "train_state.pt", weights_only=True)
        sb = torch.load(killed / "train_state.pt", weights_only=True)
        opt = [k for (k, v), (_, w) in zip(_flat(sa["optimizer"]), _flat(sb["optimizer"]), strict=True)
               if isinstance(v, torch.Tensor) and not torch.equal(v, w)]
        return {"weights_differ": diff, "optimizer_differs": opt}

    return call


def _identical(result) -> None:
    assert not result["weights_differ"] and not result["optimizer_differs"], result


def cases(rng: np.random.Generator, pristine: Pristine, new_dir: Callable[[], Path], count: int) -> list[Case]:
    out: list[Case] = []
    trained = TrainedRun(pristine, new_dir())
    # 1. flags and overrides: refused before anything is written
    for flags, name in BAD_FLAGS:
        folder = new_dir()
        data = pristine.copy("small", folder)
        run = folder / "run"
        call = _train(SPEC, data, run, "--max-steps", "1", *flags) if "--max-steps" not in flags else \
            _train(SPEC, data, run, *flags)

        def no_run(call=call, run=run):
            result = call()
            if (run / "model.safetensors").exists():
                result.err += "\n(a model was written)"
            return result

        out.append(Case("runs", f"train {' '.join(flags)}", no_run, (name,), watch=(data,)))
    # 2. inputs that are not what they claim
    for what, make in [("spec missing", lambda f: (f / "none.yaml", None)),
                       ("spec is a folder", lambda f: (f, None)),
                       ("spec garbage", lambda f: (_write(f / "s.yaml", "head: [1,\n"), None)),
                       ("spec not a mapping", lambda f: (_write(f / "s.yaml", "- 1\n- 2\n"), None)),
                       ("data missing", lambda f: (SPEC, f / "none.zarr")),
                       ("data is a file", lambda f: (SPEC, _write(f / "d.zarr", "x"))),
                       ("data is a plain folder", lambda f: (SPEC, _mkdir(f / "d.zarr")))]:
        folder = new_dir()
        spec, data = make(folder)
        data = data or pristine.copy("small", folder)
        name = Path(spec).name if "spec" in what else Path(data).name
        out.append(Case("runs", f"train: {what}", _train(spec, data, folder / "run", "--max-steps", "1"), (name,)))
    # 3. user files where the run would go: refused with --overwrite or not; nothing of theirs changes
    for i in range(8):
        folder = new_dir()
        data = pristine.copy("small", folder)
        # at least one name a run writes (a folder with only other files is trained into, leaving them alone)
        names = list(rng.choice(["spec.yaml", "metrics.csv", "loss.png", "model.safetensors", "run.json"],
                                size=int(rng.integers(1, 3)), replace=False))
        names += ["notes.txt"] if rng.random() < 0.5 else []
        target = user_folder(folder / "mine", names)
        extra = ("--overwrite",) if i % 2 else ()
        out.append(Case("runs", f"train --out a folder of the user's ({', '.join(names)}) {' '.join(extra)}",
                        _train(SPEC, data, target, "--max-steps", "1", *extra), ("mine",), watch=(target,)))
    folder = new_dir()
    data = pristine.copy("small", folder)
    beside = user_folder(folder / "mine", ["notes.txt"])
    out.append(Case("runs", "train --out a folder holding only the user's notes.txt (valid: trained beside it)",
                    _train(SPEC, data, beside, "--max-steps", "1"), expect="accept",
                    check=lambda r, beside=beside: _trained_beside(r, beside), watch=(beside,)))
    folder = new_dir()
    spec_copy = folder / "spec.yaml"
    shutil.copy(SPEC, spec_copy)
    data = pristine.copy("small", folder)
    out.append(Case("runs", "train spec.yaml --out its own folder", _train(spec_copy, data, folder, "--max-steps", "1"),
                    (str(folder),), watch=(spec_copy,)))
    folder = new_dir()
    data = pristine.copy("small", folder)
    file_out = _write(folder / "out.txt", "mine\n")
    out.append(Case("runs", "train --out a file", _train(SPEC, data, file_out, "--max-steps", "1"), ("out.txt",),
                    watch=(file_out,)))
    # 4. a finished run resumed with something changed, or damaged
    changes = [(("--max-steps", "4"), "--max-steps"), (("--set", "training.lr=0.002"), "lr"),
               (("--batch-size", "2"), "batch_size"), (("--seed", "9"), "seed"),
               (("--set", "observation.image_size=24"), "image_size")]
    for flags, name in changes:
        folder = new_dir()
        run = trained.copy(folder)
        data = trained.pristine.get("small")
        steps = () if "--max-steps" in flags else ("--max-steps", "2")
        out.append(Case("runs", f"resume a finished run with {' '.join(flags)}",
                        _train(SPEC, data, run, *steps, *flags), (name,), watch=(run / "model.safetensors",)))
    folder = new_dir()
    run = trained.copy(folder)
    other = make_store(folder / "other.zarr", [12, 14, 12], seed=8)
    out.append(Case("runs", "resume with another dataset of the same shape",
                    _train(SPEC, other, run, "--max-steps", "2"), ("dataset",), watch=(run / "model.safetensors",)))
    kinds = ["train_state garbage", "train_state truncated", "train_state nan", "train_state byte", "run.json",
             "model gone", "spec.yaml"]
    for i in range(max(0, count - len(out) - 3)):
        kind = kinds[i % len(kinds)]
        folder = new_dir()
        run = trained.copy(folder)
        what, names = _damage_run(rng, run, kind)
        data = trained.pristine.get("small")
        watch = tuple(p for p in (run / "model.safetensors",) if p.exists())
        out.append(Case("runs", f"resume: {what}", _train(SPEC, data, run, "--max-steps", "2"), names, watch=watch))
    # 5. kill -9 and resume: bit-identical to a straight run
    root = new_dir()
    for k in range(3 if count >= 30 else 0):  # ~15 s each: a small round (the suite's) leaves them out
        out.append(Case("runs", f"kill -9 during training (draw {k}), then resume", _straight_vs_killed(root, k),
                        expect="accept", check=_identical))
    return out


def _trained_beside(result, folder: Path) -> None:
    assert result.code == 0, result.err[-500:]
    assert (folder / "model.safetensors").is_file() and (folder / "notes.txt").read_text() == "the user's own notes.txt\n"


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def _mkdir(path: Path) -> Path:
    path.mkdir()
    return path
