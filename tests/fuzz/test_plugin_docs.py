"""docs/plugins.md followed to the letter: its complete encoder example and its test snippet run as written."""

from __future__ import annotations

import re  # the blocks are compiled with dont_inherit: this file's __future__ import must not reach them

import pytest

from helpers import ROOT

DOC = (ROOT / "docs" / "plugins.md").read_text()
BLOCKS = re.findall(r"```python\n(.*?)```", DOC, flags=re.S)


def _block(marker: str) -> str:
    found = [b for b in BLOCKS if marker in b]
    assert len(found) == 1, f"docs/plugins.md: expected one python block with {marker!r}, found {len(found)}"
    return found[0]


@pytest.fixture(scope="module")
def example() -> dict:
    namespace: dict = {"__name__": "plugins_md_example"}
    exec(compile(_block("class LevelEncoder"), "docs/plugins.md", "exec", dont_inherit=True), namespace)
    return namespace


def test_the_complete_encoder_example_runs_as_written(example):
    example["test_level_encoder_in_a_policy"]()
    from soundact.registry import registry

    assert "level_encoder" not in registry("audio_encoder").names()  # the injection ended with the test


def test_the_injection_snippet_runs_with_the_example_encoder(example):
    namespace = {"MyEncoder": example["LevelEncoder"]}
    exec(compile(_block("def test_my_encoder_in_a_spec"), "docs/plugins.md", "exec", dont_inherit=True), namespace)
    namespace["test_my_encoder_in_a_spec"]()


def test_the_example_refuses_a_short_window_only_when_built(example):
    from soundact.policy import SoundActPolicy
    from soundact.registry import registry
    from soundact.specs import SpecError, load_spec

    overlay = {"audio_encoder": {"name": "level_encoder", "params": {"stft": {"n_fft": 4096, "win_length": 400}}}}
    with registry("audio_encoder").injected("level_encoder", example["LevelEncoder"]):
        spec = load_spec("audio_only", "cpu", "tiny", overlay, "observation.audio_seconds=0.1")  # validates
        with pytest.raises(SpecError, match=r"audio_encoder: level_encoder needs at least n_fft \(4096\) samples"):
            SoundActPolicy(spec)
