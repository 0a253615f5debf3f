"""``PolicyRunner``: one call per control step, like LeRobot's ``select_action``.

It keeps the last ``n_obs_steps`` images and states (the first observation is repeated to fill the queue at
an episode's start), a :class:`StereoRingBuffer` of the audio, and a queue of planned actions. When the action
queue is empty it predicts a chunk of ``horizon`` steps and queues the first ``n_action_steps``.
"""

from __future__ import annotations

from collections import deque

import numpy as np
import torch

from ..data.images import to_policy_images
from .audio_buffer import StereoRingBuffer


class PolicyRunner:
    def __init__(
        self,
        policy,
        audio_rate: int = 48000,
        n_action_steps: int | None = None,
        device: str | torch.device = "cpu",
        seed: int | None = 0,
        autocast_bf16: bool = False,
    ):
        spec = policy.spec
        self.policy = policy.to(device).eval()
        self.device = torch.device(device)
        self.obs_spec, self.action_spec = spec.observation, spec.action
        self.n_action_steps = n_action_steps or spec.action.n_action_steps
        if not 1 <= self.n_action_steps <= spec.action.horizon:
            raise ValueError(f"n_action_steps must be in [1, {spec.action.horizon}], got {self.n_action_steps}")
        self.audio = StereoRingBuffer(
            self.obs_spec.audio_channels, audio_rate, self.obs_spec.audio_seconds, self.obs_spec.audio_rate
        )
        self.uses_vision = policy.vision is not None
        self.uses_audio = policy.audio is not None
        self.autocast_bf16 = autocast_bf16
        self.seed = seed
        self.reset()

    def reset(self) -> None:
        self._images: deque = deque(maxlen=self.obs_spec.n_obs_steps)
        self._states: deque = deque(maxlen=self.obs_spec.n_obs_steps)
        self._actions: deque = deque()
        self.audio.reset()
        self.generator = torch.Generator(device="cpu")
        if self.seed is not None:
            self.generator.manual_seed(self.seed)
        self.chunks_predicted = 0

    def _push(self, obs: dict, audio_rate: int | None) -> None:
        if "audio" in obs:
            self.audio.push(obs["audio"], audio_rate or self.audio.input_rate)
        state = np.asarray(obs["state"], dtype=np.float32)
        if state.shape != (self.obs_spec.state_dim,):
            raise ValueError(f"observation 'state': expected [{self.obs_spec.state_dim}], got {list(state.shape)}")
        image = obs.get("image")
        if self.uses_vision and image is None:
            raise ValueError("this policy sees images, but the observation has no 'image'")
        if not self._states:  # fill the history with the first observation, as the training windows do
            for _ in range(self.obs_spec.n_obs_steps - 1):
                self._states.append(state)
                self._images.append(image)
        self._states.append(state)
        self._images.append(image)

    def observation_batch(self) -> dict[str, torch.Tensor]:
        batch = {"state": torch.from_numpy(np.stack(self._states))[None]}
        if self.uses_vision:
            frames = np.stack(self._images)  # [T, H, W, 3] uint8
            batch["image"] = to_policy_images(torch.from_numpy(frames), self.obs_spec.image_size)[None]
        if self.uses_audio:
            batch["audio"] = self.audio.window()[None]
        return {k: v.to(self.device) for k, v in batch.items()}

    def predict_chunk(self) -> np.ndarray:
        batch = self.observation_batch()
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.autocast_bf16):
            actions = self.policy.predict_action_chunk(batch, generator=self.generator)
        self.chunks_predicted += 1
        return actions[0].float().cpu().numpy()

    def select_action(self, obs: dict, audio_rate: int | None = None) -> np.ndarray:
        """Take this step's observation (image HxWx3 uint8, state [D], audio block [C, n]) -> one action."""
        self._push(obs, audio_rate)
        if not self._actions:
            self._actions.extend(self.predict_chunk()[: self.n_action_steps])
        return self._actions.popleft()
