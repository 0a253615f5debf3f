"""A LeRobot batch (after its preprocessor) -> the observation / training batch ``SoundActPolicy`` takes. No LeRobot.

======================================  ==============================================================================
LeRobot (``delta_timestamps`` from the   soundact (``soundact.data.windows``)
config's delta indices)
======================================  ==============================================================================
image ``[B, T, 3, H, W]`` float [0, 1]  ``image`` ``[B, T, 3, s, s]``: the antialiased resize to s of soundact's
                                        ``to_policy_images`` (LeRobot's floats are the uint8 frame / 255, its input)
``observation.state`` ``[B, T, D]``     ``state`` ``[B, T, state_dim]`` (the first dims)
``action`` ``[B, horizon, A]``          ``action``, steps past the episode's end (``action_is_pad``) set to 0 ("stay",
                                        soundact's padding of relative actions; LeRobot repeats the last one)
``index``                               ``audio`` ``[B, C, S]``: :class:`.audio_windows.AudioWindows` reads the window
``observation.audio`` ``[B, C, S]``     ``audio`` as it is (live audio at the spec's rate, e.g. from a robot)
======================================  ==============================================================================

Both sides repeat the first frame before an episode's start.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
import torch.nn.functional as F

from soundact.data.images import to_policy_images
from soundact.specs import PolicySpec

from .audio_windows import AudioWindows
from .spec_mapping import ACTION_KEY, STATE_KEY, PluginConfigError

AUDIO_KEY = "observation.audio"


def _with_time(x: torch.Tensor, dims: int, key: str, n_obs: int) -> torch.Tensor:
    """``[B, T, ...]``; a single frame ``[B, ...]`` is repeated ``n_obs`` times, as at an episode's start."""
    if x.dim() == dims:
        return x.unsqueeze(1).expand(-1, n_obs, *x.shape[1:])
    if x.dim() != dims + 1:
        raise PluginConfigError([(f"batch {key!r}", f"expected [batch, {n_obs} frames, ...] ({dims + 1} dims), got "
                                                    f"shape {list(x.shape)}")])
    return x


def policy_images(x: torch.Tensor, size: int, key: str, n_obs: int) -> torch.Tensor:
    """LeRobot frames ``[B, T, 3, H, W]`` -> soundact's ``[B, T, 3, size, size]``, the values ``to_policy_images``
    gives the same frames in training. LeRobot's float frames are the uint8 ones divided by 255 (its PNG and video
    decoders both), which is where ``to_policy_images`` starts, so they are resized as they are (no round trip
    through uint8); uint8 frames go through ``to_policy_images`` itself."""
    x = _with_time(x, 4, key, n_obs)
    b, t = x.shape[:2]
    if x.shape[2] != 3:
        raise PluginConfigError([(f"batch {key!r}", f"expected RGB frames [batch, T, 3, H, W], got {list(x.shape)}")])
    if x.dtype == torch.uint8:
        out = to_policy_images(x.flatten(0, 1).permute(0, 2, 3, 1), size)
        return out.view(b, t, *out.shape[1:])
    y = x.flatten(0, 1).float()
    if tuple(y.shape[-2:]) != (size, size):  # as to_policy_images resizes
        y = F.interpolate(y, size=(size, size), mode="bilinear", antialias=True, align_corners=False)
    return y.clamp(0.0, 1.0).view(b, t, 3, size, size)


def soundact_batch(batch: Mapping[str, torch.Tensor], spec: PolicySpec, *, image_key: str | None,
                   audio: AudioWindows | None, with_action: bool) -> dict[str, torch.Tensor]:
    """The batch ``SoundActPolicy.compute_loss`` (``with_action``) or ``predict_action_chunk`` takes."""
    o = spec.observation
    out: dict[str, torch.Tensor] = {}
    if STATE_KEY not in batch:
        raise PluginConfigError([(f"batch {STATE_KEY!r}", f"missing (the batch has: {', '.join(sorted(batch))})")])
    state = _with_time(batch[STATE_KEY], 2, STATE_KEY, o.n_obs_steps)
    out["state"] = state[..., : o.state_dim].float()
    device = state.device
    if spec.vision_encoder is not None:
        if image_key is None or image_key not in batch:
            raise PluginConfigError([(f"batch {image_key!r}", f"missing (the batch has: {', '.join(sorted(batch))})")])
        out["image"] = policy_images(batch[image_key], o.image_size, image_key, o.n_obs_steps)
    if spec.audio_encoder is not None:
        if AUDIO_KEY in batch:
            out["audio"] = batch[AUDIO_KEY].float()
        elif audio is not None and "index" in batch:
            out["audio"] = audio.windows(batch["index"]).to(device, non_blocking=True)
        else:
            raise PluginConfigError([(f"batch {AUDIO_KEY!r}", "missing, and the policy has no dataset audio to read it "
                                                              "from (it is read by the batch's 'index' when the policy "
                                                              "is built on a dataset with audio)")])
    if with_action:
        if ACTION_KEY not in batch:
            raise PluginConfigError([(f"batch {ACTION_KEY!r}", "missing: a training batch needs the action chunk")])
        action = batch[ACTION_KEY].float()
        pad = batch.get(f"{ACTION_KEY}_is_pad")
        if pad is not None:
            action = action.masked_fill(pad.to(torch.bool).unsqueeze(-1), 0.0)
        out["action"] = action
    return out
