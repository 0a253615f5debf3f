"""Claim: what a policy hears and what it sees reach its actions. Every comparison in Table I assumes it: a fusion
that drops a modality, or a head that ignores its conditioning, turns "ours" into another row (or into an open-loop
trajectory) without any loss curve showing it.

Two checks per Table I spec (tiny profile, random initialisation, eval mode: no augmentation), on 16 windows
spread over the held-out demonstrations (their images differ; at rest they barely do):

- Sampling: the action chunk, sampled from the same noise every time, changes when only the audio, or only the
  images, are another window's. Measured as the median distance between the two chunks in normalised action units,
  over the chunk's RMS. A dropped modality, or a head that samples without its conditioning, gives 0 exactly.
  Measured over seeds 0-2: lowest 0.0095 (ours_tokens' audio), most specs 0.05-0.5. SAMPLED_MIN = 1e-3.
- Training: the loss's gradient reaches each encoder's tokens (|dL/dt| |t| / numel(t)). A head that trains without
  its conditioning, or a fusion that drops a modality in training only, gives 0 exactly (no gradient at all).
  Measured over seeds 0-2: lowest 2.4e-5 (ours_tokens' audio), most specs 2e-4 to 1e-3. GRADIENT_MIN = 1e-6.

Measured on a 2-core AMD EPYC (AVX-512), torch 2.14. Both checks are of structure, not of learning: a tiny
policy does not learn to act on the side within a suite's budget, so what a trained policy does with the side is
measured in closed loop by the evaluation (each episode's ``first_side``).
"""

from __future__ import annotations

import pytest
import torch

from claims.learning import fixed_batch
from claims.probes import built_policy
from helpers import SPECS, tiny_spec

pytestmark = pytest.mark.claims

SAMPLED_MIN = 1e-3
GRADIENT_MIN = 1e-6
SPEC_NAMES = sorted(p.stem for p in SPECS.glob("*.yaml"))
WINDOWS = 16


def modalities(name: str) -> list[str]:
    spec = tiny_spec(name)
    return [k for k, enc in (("audio", spec.audio_encoder), ("image", spec.vision_encoder)) if enc is not None]


@pytest.fixture(scope="module")
def probe_batch(demos):
    """16 windows (with their action chunks) spread over the held-out episodes and steps, and the training store."""
    batch, _ = fixed_batch(demos[1], tiny_spec("ours"), n=WINDOWS)
    return batch, demos[0]


def other_windows(obs: dict[str, torch.Tensor], key: str) -> dict[str, torch.Tensor]:
    """``obs`` with ``key`` taken from the next window (the batch rolled by one); every other key kept."""
    return {**obs, key: obs[key].roll(1, dims=0)}


def sampled_sensitivity(name: str, obs: dict, store, seed: int = 0) -> dict[str, float]:
    """For each modality of spec ``name``: how far the sampled chunk moves when only that modality changes."""
    spec = tiny_spec(name)
    policy = built_policy(spec, store, seed)
    if spec.audio_encoder is None:
        obs = {k: v for k, v in obs.items() if k != "audio"}

    def chunk(o):
        actions = policy.predict_action_chunk(o, generator=torch.Generator().manual_seed(seed))
        return policy.normalizer.normalize("action", actions).double()

    base = chunk(obs)
    rms = base.pow(2).mean().sqrt()
    return {key: float((chunk(other_windows(obs, key)) - base).flatten(1).norm(dim=1).median()
                       / (rms * base[0].numel() ** 0.5)) for key in modalities(name)}


@pytest.mark.parametrize("name", SPEC_NAMES)
def test_the_sampled_actions_follow_what_the_policy_hears_and_sees(probe_batch, name):
    batch, store = probe_batch
    result = sampled_sensitivity(name, {k: v for k, v in batch.items() if k != "action"}, store)
    assert min(result.values()) >= SAMPLED_MIN, f"{name}: {result}"


def loss_gradients(name: str, batch: dict, store, seed: int = 0) -> dict[str, float]:
    """How much the training loss depends on each encoder's tokens t: |dL/dt| |t| / numel(t), in eval mode (no
    augmentation). The tokens rather than the inputs: the STFT magnitude has no gradient at digital silence."""
    spec = tiny_spec(name)
    policy = built_policy(spec, store, seed)
    tokens: dict[str, torch.Tensor] = {}

    def keep(key):
        def hook(module, args, out):
            out.retain_grad()
            tokens[key] = out
        return hook

    for key in modalities(name):
        (policy.audio if key == "audio" else policy.vision).register_forward_hook(keep(key))
    obs = {k: v for k, v in batch.items() if k != "audio" or spec.audio_encoder is not None}
    policy.compute_loss(obs).backward()
    # no gradient at all (None) where a modality's tokens never reach the loss
    return {k: 0.0 if t.grad is None else float(t.grad.detach().norm() * t.detach().norm() / t.numel())
            for k, t in tokens.items()}


@pytest.mark.parametrize("name", SPEC_NAMES)
def test_the_training_loss_reaches_what_the_policy_hears_and_sees(probe_batch, name):
    # a head that trains without its conditioning, or a fusion that drops a modality in training, gives 0 exactly
    result = loss_gradients(name, *probe_batch)
    assert min(result.values()) >= GRADIENT_MIN, f"{name}: {result}"
