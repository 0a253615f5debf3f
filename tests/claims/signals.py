"""Signal measurements for the augmentation claim (``from claims.signals import ...``)."""

from __future__ import annotations

import numpy as np
import torch

WINDOW = 16000  # 1 s at the simulator's 16 kHz
AFTER_ONSET = 20  # steps: the window ending here holds a second of the clock


def clock_windows(store) -> torch.Tensor:
    """One second of each episode's stereo audio, ending ``AFTER_ONSET`` steps after the clock's first beep
    (or at the episode's last step): [episodes, 2, WINDOW]."""
    out = []
    for e in range(store.num_episodes):
        info = store.episode_info(e)
        s0, s1 = store.episode_bounds(e)
        a0, _ = store.audio_bounds(e)
        index = store.read_steps("audio_index", s0, s1)  # global sample indices
        end = int(index[min(int(info["clock_onset_step"]) + AFTER_ONSET, s1 - s0 - 1)])
        w = np.asarray(store.read_audio(max(a0, end - WINDOW), end))
        out.append(np.pad(w, ((0, 0), (WINDOW - w.shape[1], 0))))
    return torch.tensor(np.stack(out), dtype=torch.float64)


def ild_db(x: torch.Tensor) -> torch.Tensor:
    """Inter-channel level difference, left over right, in dB, per window of ``x`` [B, 2, S] (> 0: left louder)."""
    p = x.pow(2).mean(-1).clamp(min=1e-20)
    return 10.0 * torch.log10(p[:, 0] / p[:, 1])


def augmentation_draws(aug, clean: torch.Tensor, draws: int, seed: int) -> dict[str, torch.Tensor]:
    """``draws`` passes of ``aug`` (forced to p = 1) over ``clean``. ``kept``: whether the augmented window's ILD
    still says the side the clean one says; ``balance``: the share of the added signal's power in the left
    channel (0.5: centred; measured on the signals, not read from the augmentation's own scales)."""
    aug = type(aug)(aug.params.model_copy(update={"p": 1.0}), sample_rate=aug.sample_rate,
                    image_size=aug.image_size, noise_source=aug.noise_source).train()
    g = torch.Generator().manual_seed(seed)
    kept, balance = [], []
    side = ild_db(clean) > 0
    for _ in range(draws):
        out = aug(clean, generator=g)
        added = (out - clean).pow(2).mean(-1)
        balance.append(added[:, 0] / added.sum(1).clamp(min=1e-30))
        kept.append((ild_db(out) > 0) == side)
    return {"kept": torch.cat(kept).double(), "balance": torch.cat(balance), "target_left": side.repeat(draws)}
