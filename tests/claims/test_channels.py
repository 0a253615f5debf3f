"""Claim: every stereo audio encoder of Table I keeps what tells the two channels apart (the premise of rows (a)
and (b): a representation that mixes the channels, or evens out their levels, cannot hear the clock's side).

Checked on each spec's own encoder as built (tiny profile, random initialisation, eval mode) on the held-out probe
windows (the clock ringing, the arm at rest: claims/probes.py), so it needs no training and covers every
representation, not only the one the side probe (test_side.py) trains. Each check changes the windows one way and
measures how far the encoder's output moves: the median distance between the outputs for x and for the changed x,
over the median distance between the outputs of two different windows.

- ``right`` / ``left``: that channel replaced by another window's, the other kept. A stereo encoder hears both;
  one that reads only the left microphone gives 0 for ``right`` (av_mono, the negative control). Measured minimum
  over the stereo specs 0.05 (log_mel, encoder seeds 0-2); threshold HEARS_MIN.
- ``mirror``: the channels swapped, and ``level``: the level difference exaggerated by 12 dB (left x2, right /2).
  These test invariances rather than sizes: an encoder of a symmetric function of the channels (their downmix,
  sum or maximum) is unchanged by the mirror, and one that normalises each channel by its own level is unchanged by
  the level change, both to float rounding (well under 1e-4: the last test plants both). A random encoder is
  invariant to neither: measured minimum 1e-3 (log_mel, whose log-mel offsets dwarf channel differences at
  initialisation). Threshold NOT_INVARIANT_MIN sits between the two.

Measured on a 2-core AMD EPYC (AVX-512), torch 2.14, tiny profile.
"""

from __future__ import annotations

import pytest
import torch

from claims.probes import still_windows
from helpers import SPECS, tiny_spec
from soundact.policy import SoundActPolicy

pytestmark = pytest.mark.claims

HEARS_MIN = 0.01
NOT_INVARIANT_MIN = 1e-4
STEREO_SPECS = sorted(p.stem for p in SPECS.glob("*.yaml")
                      if p.stem not in ("vision_only", "av_mono"))  # vision_only hears nothing; av_mono: one mic


@pytest.fixture(scope="module")
def clock_audio(demos):
    obs, left = still_windows(demos[1], tiny_spec("ours"))
    return obs["audio"].double(), left


def changes(x: torch.Tensor) -> dict[str, torch.Tensor]:
    other = x.roll(1, dims=0)  # another window: the rolled batch
    return {
        "right": torch.stack([x[:, 0], other[:, 1]], 1),
        "left": torch.stack([other[:, 0], x[:, 1]], 1),
        "mirror": x.flip(1),
        "level": x * torch.tensor([2.0, 0.5], dtype=x.dtype)[None, :, None],
    }


def sensitivities(name: str, audio: torch.Tensor, seed: int = 0) -> dict[str, float]:
    """How far spec ``name``'s audio encoder moves under each change (module docstring), relative to the spread."""
    torch.manual_seed(seed)
    encoder = SoundActPolicy(tiny_spec(name)).audio.eval()
    with torch.no_grad():
        def encode(x):
            return encoder(x.float()).flatten(1).double()

        base = encode(audio)
        spread = torch.cdist(base, base)[~torch.eye(len(base), dtype=torch.bool)].median()
        return {k: float((encode(v) - base).norm(dim=1).median() / spread) for k, v in changes(audio).items()}


def test_the_windows_hold_a_level_difference(clock_audio):
    # the level check means something only where the data has a level difference to keep
    audio, left = clock_audio
    p = audio.pow(2).mean(-1)
    ild = 10 * torch.log10(p[:, 0] / p[:, 1])
    assert float(ild[left == 1].median()) > 1.0 and float(ild[left == 0].median()) < -1.0


@pytest.mark.parametrize("name", STEREO_SPECS)
def test_the_encoder_hears_each_channel_and_their_difference(clock_audio, name):
    result = sensitivities(name, clock_audio[0])
    assert min(result["right"], result["left"]) >= HEARS_MIN, f"{name} does not hear one channel: {result}"
    assert result["mirror"] >= NOT_INVARIANT_MIN, f"{name} cannot tell the channels apart: {result}"
    assert result["level"] >= NOT_INVARIANT_MIN, f"{name} loses the level difference: {result}"


def test_the_check_fails_for_an_encoder_of_one_microphone(clock_audio):
    # av_mono reads the left microphone only: replacing the right one changes nothing
    result = sensitivities("av_mono", clock_audio[0])
    assert result["right"] < HEARS_MIN <= result["left"], result


def test_the_invariance_checks_fail_for_a_downmix_and_a_per_channel_normalisation(clock_audio, monkeypatch):
    # the two ways a representation loses the difference, applied in front of ours' own encoder
    from soundact.encoders.audio.stft_magnitude import StftMagnitudeEncoder

    forward = StftMagnitudeEncoder.forward
    audio = clock_audio[0]
    monkeypatch.setattr(StftMagnitudeEncoder, "forward", lambda self, x: forward(self, x.mean(1, keepdim=True).expand_as(x)))
    assert sensitivities("ours", audio)["mirror"] < NOT_INVARIANT_MIN

    def per_channel(self, x):
        return forward(self, x / x.pow(2).mean(-1, keepdim=True).sqrt().clamp(min=1e-12))

    monkeypatch.setattr(StftMagnitudeEncoder, "forward", per_channel)
    assert sensitivities("ours", audio)["level"] < NOT_INVARIANT_MIN
