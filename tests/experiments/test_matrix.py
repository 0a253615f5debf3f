"""The ablation matrix as a test: every Table I spec, at CPU scale, builds, learns and samples."""

from __future__ import annotations

import pytest
import torch

from helpers import CPU_PROFILE, SPECS
from soundact.policy import ObservationError, SoundActPolicy
from soundact.specs import load_spec

SPEC_FILES = sorted(SPECS.glob("*.yaml"))


def random_batch(spec, batch=2, generator=None):
    o, a = spec.observation, spec.action
    g = generator or torch.Generator().manual_seed(0)
    return {
        "image": torch.rand(batch, o.n_obs_steps, 3, o.image_size, o.image_size, generator=g),
        "state": torch.randn(batch, o.n_obs_steps, o.state_dim, generator=g),
        "audio": 0.1 * torch.randn(batch, o.audio_channels, o.audio_samples, generator=g),
        "action": 0.01 * torch.randn(batch, a.horizon, a.dim, generator=g),
    }


def fitted_policy(spec):
    policy = SoundActPolicy(spec)
    o, a = spec.observation, spec.action
    policy.normalizer.fit({"state": torch.randn(64, o.state_dim), "action": 0.01 * torch.randn(64, a.dim)})
    return policy


@pytest.mark.parametrize("path", SPEC_FILES, ids=[p.stem for p in SPEC_FILES])
def test_spec_trains_and_samples_at_cpu_scale(path):
    torch.manual_seed(0)
    spec = load_spec(path, profile=CPU_PROFILE)
    policy = fitted_policy(spec)
    batch = random_batch(spec)
    policy.train()
    loss = policy.compute_loss(batch)
    assert loss.dim() == 0 and torch.isfinite(loss)
    loss.backward()
    trainable = [(n, p) for n, p in policy.named_parameters() if p.requires_grad]
    assert trainable
    missing = [n for n, p in trainable if p.grad is None]
    assert not missing, f"no gradient reaches: {missing[:5]}"
    bad = [n for n, p in trainable if not torch.isfinite(p.grad).all()]
    assert not bad, f"non-finite gradients: {bad[:5]}"
    # every encoder the spec names takes part in the loss
    for part in ("audio", "vision"):
        module = getattr(policy, part)
        if getattr(spec, f"{part}_encoder") is None:
            assert module is None
        else:
            assert sum(p.grad.abs().sum() for p in module.parameters() if p.grad is not None) > 0
    policy.eval()
    actions = policy.predict_action_chunk({k: v for k, v in batch.items() if k != "action"})
    assert actions.shape == (2, spec.action.horizon, spec.action.dim)
    assert torch.isfinite(actions).all()


def test_a_batch_that_does_not_fit_the_spec_is_refused_clearly():
    spec = load_spec(SPECS / "ours.yaml", profile=CPU_PROFILE)
    policy = fitted_policy(spec).eval()
    batch = random_batch(spec)
    mono = dict(batch, audio=batch["audio"][:, :1])
    with pytest.raises(ObservationError, match=r"'audio': expected shape \[batch, channels=2, samples=32000"):
        policy.predict_action_chunk(mono)
    short = dict(batch, audio=batch["audio"][..., :16000])
    with pytest.raises(ObservationError, match="got \\[2, 2, 16000\\]"):
        policy.predict_action_chunk(short)
    nan = dict(batch, audio=batch["audio"].clone())
    nan["audio"][0, 0, 5] = float("nan")
    with pytest.raises(ObservationError, match="NaN or Inf"):
        policy.predict_action_chunk(nan)
    with pytest.raises(ObservationError, match="has no 'image'"):
        policy.predict_action_chunk({k: v for k, v in batch.items() if k != "image"})
