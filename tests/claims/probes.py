"""The measurements the claim tests make, at toy scale (importable: ``from claims.probes import ...``).

The side probe asks what a spec's perception (its encoders and fusion, built from the spec, with its augmentations
in training mode) knows about the clock's side before the robot has moved: a linear readout on the fused token is
trained, together with the perception, on the windows of simulated demonstrations between the clock's first beep
and the expert's first move (so neither the images nor the state can give the side away), then scored on
held-out episodes. The state history is left out of the readout on purpose: it would leak the side once the arm
moves, and the claim is about what the encoders hear.
"""

from __future__ import annotations

import torch

from soundact.data.store import EpisodeStore
from soundact.data.windows import ObservationWindows
from soundact.policy import SoundActPolicy

_STILL: dict = {}  # (store, observation, action, silent) -> (obs, sides): several claims read the same windows


def still_windows(store: EpisodeStore, spec) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
    """Observations of every step from the clock's onset until the expert's reaction ends, and their side
    (1: left). At those steps the arm is still at its start pose and the clock is out of view. Read once per
    store and observation layout; callers must not change the tensors in place."""
    silent = spec.audio_encoder is None
    key = (str(store.path), spec.observation.model_dump_json(), spec.action.model_dump_json(), silent)
    if key not in _STILL:
        _STILL[key] = _still_windows(store, spec, silent)
    return _STILL[key]


def _still_windows(store: EpisodeStore, spec, silent: bool) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
    windows = ObservationWindows(store, spec.observation, spec.action, in_memory=True, silent_audio=silent)
    where = {windows.index(i): i for i in range(len(windows))}
    items, sides = [], []
    for e in range(store.num_episodes):
        info = store.episode_info(e)
        onset, reaction = int(info["clock_onset_step"]), int(info["expert_style"]["reaction"])
        for t in range(onset, onset + reaction + 1):
            if (e, t) in where:
                items.append(where[(e, t)])
                sides.append(info["clock_side"] == "left")
    batch = [windows[i] for i in items]
    obs = {k: torch.stack([b[k] for b in batch]) for k in ("image", "state", "audio") if k in batch[0]}
    return obs, torch.tensor(sides, dtype=torch.float32)


def built_policy(spec, store: EpisodeStore, seed: int) -> SoundActPolicy:
    """The spec's policy as built (seeded, random weights), in eval mode, its normaliser fitted on ``store``."""
    torch.manual_seed(seed)
    policy = SoundActPolicy(spec).eval()
    windows = ObservationWindows(store, spec.observation, spec.action, in_memory=False,
                                 silent_audio=spec.audio_encoder is None)
    policy.normalizer.fit({k: torch.from_numpy(v) for k, v in windows.lowdim_arrays().items()})
    return policy


def balanced_accuracy(logits: torch.Tensor, left: torch.Tensor) -> float:
    """The mean of the per-side hit rates (the stores need not hold as many left as right episodes)."""
    pred = logits > 0
    rates = [float((pred[left == s] == bool(s)).float().mean()) for s in (0.0, 1.0) if (left == s).any()]
    return sum(rates) / len(rates)


def side_probe(spec, train_store, test_store, *, seed: int, steps: int = 100, lr: float = 1e-3,
               variants: dict | None = None) -> dict:
    """Train the spec's perception plus a linear readout to tell the clock's side; balanced accuracy on the
    training and held-out windows, and on the held-out windows passed through each of ``variants``
    (name -> a function of the observation dict)."""
    torch.manual_seed(seed)
    policy = SoundActPolicy(spec)
    width = spec.width
    readout = torch.nn.Linear(width, 1)
    train_obs, train_left = still_windows(train_store, spec)
    test_obs, test_left = still_windows(test_store, spec)
    # the normaliser only touches the state, which the readout drops; fitted so encode() runs as in training
    policy.normalizer.fit({"state": train_obs["state"].flatten(0, 1), "action": torch.zeros(2, spec.action.dim)})
    params = [p for p in policy.parameters() if p.requires_grad] + list(readout.parameters())
    opt = torch.optim.Adam(params, lr=lr)
    gen = torch.Generator().manual_seed(seed)
    n = len(train_left)
    for _ in range(steps):
        policy.train()
        idx = torch.randint(n, (min(n, 32),), generator=gen)
        fused = policy.encode({k: v[idx] for k, v in train_obs.items()})[:, :width]
        loss = torch.nn.functional.binary_cross_entropy_with_logits(readout(fused).squeeze(1), train_left[idx])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    policy.eval()
    with torch.no_grad():
        out = {name: balanced_accuracy(readout(policy.encode(obs)[:, :width]).squeeze(1), left)
               for name, obs, left in (("train", train_obs, train_left), ("heldout", test_obs, test_left))}
        for name, change in (variants or {}).items():
            out[name] = balanced_accuracy(readout(policy.encode(change(test_obs))[:, :width]).squeeze(1), test_left)
    out["items"] = (n, len(test_left))
    return out
