"""What the loss claim measures: a spec's policy fitted to a fixed handful of windows (``from claims.learning ...``)."""

from __future__ import annotations

import torch

from soundact.data.windows import ObservationWindows
from soundact.policy import SoundActPolicy

EVAL_SEED = 1234  # the diffusion noise and timesteps of the before/after loss: the same draw both times


def fixed_batch(store, spec, n: int = 8) -> dict[str, torch.Tensor]:
    """``n`` windows spread evenly over the store (always the same ones)."""
    windows = ObservationWindows(store, spec.observation, spec.action, in_memory=True,
                                 silent_audio=spec.audio_encoder is None)
    items = [windows[i] for i in torch.linspace(0, len(windows) - 1, n).long().tolist()]
    policy = SoundActPolicy(spec)  # only for the key list
    keys = ["image", "state", "audio", "action"] if policy.audio is not None else ["image", "state", "action"]
    return {k: torch.stack([b[k] for b in items]) for k in keys if k in items[0]}, windows


def held_loss(policy, batch, draws: int = 4) -> float:
    """The loss on ``batch`` in eval mode (no augmentation) under fixed draws of noise and timestep."""
    policy.eval()
    state = torch.get_rng_state()
    try:
        with torch.no_grad():
            out = []
            for k in range(draws):
                torch.manual_seed(EVAL_SEED + k)
                out.append(float(policy.compute_loss(batch)))
    finally:
        torch.set_rng_state(state)
    return sum(out) / len(out)


def fit_steps(spec, store, *, seed: int, steps: int, lr: float = 1e-3) -> tuple[float, float]:
    """The held loss before and after ``steps`` Adam steps on the fixed batch (augmentations on while training)."""
    torch.manual_seed(seed)
    batch, windows = fixed_batch(store, spec)
    policy = SoundActPolicy(spec)
    policy.normalizer.fit({k: torch.from_numpy(v) for k, v in windows.lowdim_arrays().items()})
    before = held_loss(policy, batch)
    opt = torch.optim.Adam([p for p in policy.parameters() if p.requires_grad], lr=lr)
    for _ in range(steps):
        policy.train()
        loss = policy.compute_loss(batch)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    return before, held_loss(policy, batch)
