"""Plain helpers for the tests (importable: pytest puts tests/ on sys.path)."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SPECS = ROOT / "specs"
CPU_PROFILE = SPECS / "profiles" / "cpu.yaml"


def write_distribution(root: Path, name: str, version: str, entry_points: dict[str, dict[str, str]]) -> Path:
    """A ``.dist-info`` folder that importlib.metadata discovers like an installed package's."""
    info = root / f"{name.replace('-', '_')}-{version}.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: {version}\n")
    lines = []
    for group, eps in entry_points.items():
        lines.append(f"[{group}]")
        lines += [f"{k} = {v}" for k, v in eps.items()]
    (info / "entry_points.txt").write_text("\n".join(lines) + "\n")
    return info


# the shipped test-size profile (src/soundact/spec_files/profiles/tiny.yaml), on top of the CPU one; a name is an
# overlay wherever one is taken (load_spec, run_matrix)
TINY = "tiny"


def tiny_spec(name: str = "ours", **training):
    """A Table I spec with the CPU and tiny profiles (plus training overrides, e.g. ``lr=5e-4``)."""
    from soundact.specs import load_spec

    return load_spec(SPECS / f"{name}.yaml", "cpu", TINY, *([{"training": training}] if training else []))


def synthetic_store(path, episodes: int = 3, steps: int = 12, image: int = 24, audio_rate: int = 16000, seed: int = 0,
                    info_of=None):
    """A small episode store whose action depends on which channel is louder (a learnable audio cue); ``info_of(e)``
    adds to episode ``e``'s info."""
    import numpy as np

    from soundact.data.store import EpisodeStore

    rng = np.random.default_rng(seed)
    store = EpisodeStore.create(path, {"control_rate": 20.0, "audio_rate": audio_rate, "source": "synthetic"})
    per_step = audio_rate // 20
    for e in range(episodes):
        side = 1.0 if e % 2 else -1.0
        t = np.arange(steps * per_step) / audio_rate
        tone = np.sin(2 * np.pi * 1000 * t).astype(np.float32)
        gains = (0.8, 0.2) if side < 0 else (0.2, 0.8)
        audio = np.stack([gains[0] * tone, gains[1] * tone]) + 0.01 * rng.standard_normal((2, t.size)).astype(np.float32)
        store.append_episode(
            image=rng.integers(0, 255, (steps, image, image, 3), dtype=np.uint8),
            state=rng.standard_normal((steps, 4)).astype(np.float32),
            action=np.tile([[0.0, 0.02 * side, 0.0]], (steps, 1)).astype(np.float32),
            timestamp=np.arange(steps) / 20.0,
            audio=audio.astype(np.float32),
            audio_index=(np.arange(steps) + 1) * per_step,
            info={"side": "left" if side < 0 else "right", **(info_of(e) if info_of else {})},
        )
    return store


def train_until(spec, data, run_dir, *, max_steps: int, stop_after: int, **kwargs):
    """A ``max_steps`` run stopped after ``stop_after`` steps with a checkpoint there, as an interrupted run leaves
    it: what a resume with the same budget continues (a resume with another budget is refused)."""
    from soundact.train.trainer import Trainer

    class _Stops(Trainer):
        def batches(self):
            for item in super().batches():
                if self.steps_done >= stop_after:
                    self.checkpoint()
                    return
                yield item

    return _Stops(spec, data, run_dir, max_steps=max_steps, **kwargs).run()
