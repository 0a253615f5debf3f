"""The LeRobot policy plugin (plugins/lerobot-policy-soundact): its modules without LeRobot are tested here, in
soundact's own environment, where LeRobot is not installed; the tests that need LeRobot skip with the reason.

The plugin is not installed in soundact's environment (it depends on lerobot, whose torch pin would replace
soundact's), so its source folder is put on sys.path, as an editable install would; without LeRobot its package
registers nothing and only the LeRobot-free modules are used.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

PLUGIN_SRC = Path(__file__).resolve().parents[2] / "plugins" / "lerobot-policy-soundact" / "src"
assert (PLUGIN_SRC / "lerobot_policy_soundact" / "__init__.py").is_file(), f"the plugin's source is missing: {PLUGIN_SRC}"
if str(PLUGIN_SRC) not in sys.path:
    sys.path.insert(0, str(PLUGIN_SRC))

CONTROL_RATE = 20.0


def _tone_store(path: Path, *, audio_rate: int = 16000, episodes: int = 2, steps: int = 12, channels: int = 2,
                left_only: bool = True, hold_steps: int = 0, seed: int = 0):
    """A store whose audio is a 440 Hz tone on the left channel and exact silence (0.0) on the others, with audio
    running past the last step and a first frame whose audio starts late (so windows are zero-padded)."""
    from soundact.data.store import EpisodeStore

    rng = np.random.default_rng(seed)
    store = EpisodeStore.create(path, {"control_rate": CONTROL_RATE, "audio_rate": audio_rate, "source": "test"})
    per = int(audio_rate / CONTROL_RATE)
    for e in range(episodes):
        t = steps + e  # episodes of different lengths
        n = t * per + 37
        tone = (0.5 * np.sin(2 * np.pi * 440.0 * np.arange(n) / audio_rate) * (1 + 0.1 * e)).astype(np.float32)
        audio = np.zeros((channels, n), np.float32)
        audio[0] = tone
        if not left_only:
            audio[1:] = 0.25 * rng.standard_normal((channels - 1, n)).astype(np.float32)
        info = {"side": "left"} | ({"hold_steps": hold_steps} if hold_steps else {})
        store.append_episode(image=rng.integers(0, 255, (t, 24, 24, 3), dtype=np.uint8),
                             state=rng.standard_normal((t, 4)).astype(np.float32),
                             action=rng.standard_normal((t, 3)).astype(np.float32),
                             timestamp=np.arange(t) / CONTROL_RATE, audio=audio,
                             audio_index=np.arange(t) * per + per // 2, info=info)
    return EpisodeStore.open(path)


@pytest.fixture(scope="session")
def plugin_src() -> Path:
    return PLUGIN_SRC


@pytest.fixture
def tone_store():
    """``tone_store(path, audio_rate=..., ...)``: see :func:`_tone_store`."""
    return _tone_store


@pytest.fixture
def exported(tmp_path, tone_store):
    """``exported(audio_rate=..., **store_kw)`` -> (store, LeRobot folder): the store exported by soundact's bridge
    with PNG frames (lossless), float32 WAVs."""
    pytest.importorskip("pyarrow")

    def make(audio_rate: int = 16000, name: str = "tone", **kw):
        from soundact.data.bridges.lerobot import export_lerobot

        store = tone_store(tmp_path / f"{name}.zarr", audio_rate=audio_rate, **kw)
        return store, export_lerobot(store, tmp_path / f"{name}_lerobot", video=False)

    return make


def tiny_spec(*extra):
    """ours with the CPU and tiny profiles (32 px, 0.5 s of 16 kHz stereo, 2 frames, horizon 16)."""
    from soundact.specs import load_spec

    return load_spec("ours", "cpu", "tiny", *extra)


@pytest.fixture
def spec():
    return tiny_spec()
