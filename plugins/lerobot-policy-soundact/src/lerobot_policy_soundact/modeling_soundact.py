"""The LeRobot policy: ``soundact.policy.SoundActPolicy`` behind LeRobot's ``PreTrainedPolicy`` interface.

- ``forward(batch)`` -> ``(loss, info)``: soundact's training loss on the batch (:mod:`.batch` converts it, the audio
  window read from the dataset's WAVs by frame), under bf16 autocast where the spec's precision resolves to it.
- ``select_action`` / ``predict_action_chunk`` / ``reset``: LeRobot's queues (the last ``n_obs_steps`` states and
  frames, the first observation repeated at an episode's start; ``n_action_steps`` actions per predicted chunk).
- the normaliser is soundact's, inside the model, fitted from the dataset's stats (min / max): LeRobot's processors
  are identity (see ``processor_soundact``), so nothing is normalised twice.
- ``save_pretrained`` writes config.json (the resolved spec inside) and model.safetensors in soundact's checkpoint
  format (the spec in its metadata, the EMA weights): ``soundact eval`` takes the folder as it is.
"""

from __future__ import annotations

import logging
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
import torch
from lerobot.policies.pretrained import PreTrainedPolicy

from soundact.accel import prepare_for_cpu_training
from soundact.checkpoint import load_state_strict, read_policy_file, save_policy
from soundact.encoders.weights import pretrained_weights_replaced
from soundact.policy import SoundActPolicy as CorePolicy
from soundact.precision import choose_precision, inference_precision
from soundact.specs import dump_spec

from .audio_windows import AudioWindows
from .batch import AUDIO_KEY, soundact_batch
from .configuration_soundact import SoundActConfig
from .dataset_audio import audio_layout, check_audio
from .dataset_frames import FrameTable
from .spec_mapping import ACTION_KEY, STATE_KEY, PluginConfigError, check_control_rate

log = logging.getLogger(__name__)
MODEL_FILE = "model.safetensors"


class SoundActPolicy(PreTrainedPolicy):
    config_class = SoundActConfig
    name = "soundact"

    def __init__(self, config: SoundActConfig, dataset_stats: dict | None = None, dataset_meta: Any = None, **kwargs):
        super().__init__(config)
        config.validate_features()
        self.config: SoundActConfig = config
        spec = config.soundact_spec()
        self.model = CorePolicy(spec)
        self._ema: Any = None
        self._bf16: bool | None = None  # decided at the first training step, on its device
        self.audio: AudioWindows | None = None
        self.frames: FrameTable | None = None
        if dataset_stats is not None:
            self._fit_normalizer(dataset_stats)
        if dataset_meta is not None:
            self._attach_dataset(dataset_meta)
        self.reset()

    # -- the dataset -----------------------------------------------------------------------------------------------
    def _fit_normalizer(self, stats: dict) -> None:
        """soundact's min-max normaliser from LeRobot's per-feature min / max (the same numbers ``soundact train`` fits
        on: every frame's state and action; the first ``state_dim`` state dims)."""
        spec = self.model.spec
        arrays = {}
        for name, key, dim in (("state", STATE_KEY, spec.observation.state_dim), ("action", ACTION_KEY, spec.action.dim)):
            ft = stats.get(key) or {}
            if "min" not in ft or "max" not in ft:
                raise PluginConfigError([(f"dataset stats {key!r}", "need min and max (meta/stats.json) to fit soundact's "
                                                                    "normaliser")])
            lo = np.asarray(torch.as_tensor(ft["min"]).cpu(), dtype=np.float64).reshape(-1)[:dim]
            hi = np.asarray(torch.as_tensor(ft["max"]).cpu(), dtype=np.float64).reshape(-1)[:dim]
            arrays[name] = np.stack([lo, hi])
        self.model.normalizer.fit(arrays)

    def _attach_dataset(self, meta: Any) -> None:
        """What the policy reads from the dataset itself: each frame's audio window (LeRobot loads no audio) and which
        frames are targets (soundact's held starts). Checked against the spec here, before the first step."""
        spec, cfg = self.model.spec, self.config
        info = dict(meta.info)
        check_control_rate(spec, float(meta.fps))
        layout = None
        if spec.audio_encoder is not None:
            layout = audio_layout(meta.root, info, int(meta.total_episodes), audio_dir=cfg.audio_dir,
                                  audio_pattern=cfg.audio_pattern, audio_offset_s=cfg.audio_offset_s)
            check_audio(spec, layout, meta.root)
        self.frames = FrameTable.from_dataset(meta.root, info, layout)
        if layout is not None:
            self.audio = AudioWindows(layout, self.frames, spec.observation)
            log.info("soundact: audio from %s (%d Hz, %d channels -> %d Hz, %d channels)", layout.source,
                     layout.sample_rate, layout.channels, spec.observation.audio_rate, spec.observation.audio_channels)
        if torch.device(cfg.device or "cpu").type == "cpu":
            self._precision(torch.device("cpu"))
            prepare_for_cpu_training(self.model, bool(self._bf16))  # channels-last ResNets in fp32 on x86, as soundact

    # -- training --------------------------------------------------------------------------------------------------
    def get_optim_params(self) -> list[torch.nn.Parameter]:
        return [p for p in self.model.parameters() if p.requires_grad]

    def _precision(self, device: torch.device) -> bool:
        """bf16 autocast in training where the spec's precision resolves to it on ``device`` (``auto``: where the
        device runs bf16 natively; ``soundact train`` also times the step before taking bf16 on a CPU)."""
        if self._bf16 is None:
            choice = choose_precision(self.model.spec.training.precision, device)
            log.info("soundact: training %s", choice.describe())
            self._bf16 = choice.bf16
        return self._bf16

    def forward(self, batch: dict[str, torch.Tensor], reduction: str = "mean") -> tuple[torch.Tensor, dict]:
        if reduction != "mean":
            raise PluginConfigError([("reduction", f"{reduction!r}: the soundact loss is a batch mean only (no "
                                                   "per-sample weighting such as RA-BC)")])
        obs = soundact_batch(batch, self.model.spec, image_key=self.config.image_key, audio=self.audio, with_action=True)
        keep = None
        if self.frames is not None and "index" in batch:
            target = torch.from_numpy(self.frames.is_target(batch["index"].detach().cpu().numpy()))
            if not bool(target.all()):
                keep = target.to(obs["state"].device)
        if keep is not None:
            obs = {k: v[keep] for k, v in obs.items()}
        device = obs["state"].device
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=self._precision(device)):
            if obs["state"].shape[0] == 0:  # every item a held step: nothing to learn from this batch
                loss = torch.stack([p.sum() for p in self.get_optim_params()]).sum() * 0.0
            else:
                loss = self.model.compute_loss(obs)
        return loss, {"targets": int(obs["state"].shape[0])}

    def update(self) -> None:
        """After each optimizer step (LeRobot calls it): soundact's EMA of the weights (diffusers' EMAModel with the
        spec's warm-up), made at the first step, once the parameters are on their device."""
        if not self.config.use_ema:
            return
        if self._ema is None:
            from soundact.train.step import make_ema

            self._ema = make_ema(self.get_optim_params(), self.model.spec.training)
        self._ema.step(self.get_optim_params())

    # -- inference -------------------------------------------------------------------------------------------------
    def reset(self) -> None:
        n = self.config.n_obs_steps
        self._queues: dict[str, deque] = {STATE_KEY: deque(maxlen=n), ACTION_KEY: deque(maxlen=self.config.n_action_steps)}
        if self.config.image_key is not None:
            self._queues[self.config.image_key] = deque(maxlen=n)

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, torch.Tensor], **kwargs: Any) -> torch.Tensor:
        """``[B, horizon, A]`` in the dataset's units, from a batch with the ``n_obs_steps`` frames (``[B, T, ...]``;
        one frame ``[B, ...]`` is repeated) and, for a spec that hears, ``observation.audio`` ``[B, C, S]`` at the
        spec's rate."""
        obs = soundact_batch(batch, self.model.spec, image_key=self.config.image_key, audio=None, with_action=False)
        device = obs["state"].device
        bf16 = inference_precision(self.model.spec.training.precision, device).bf16
        with torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
            return self.model.predict_action_chunk(obs)

    @torch.no_grad()
    def select_action(self, batch: dict[str, torch.Tensor], **kwargs: Any) -> torch.Tensor:
        """One action ``[B, A]``: a new chunk when the queue of ``n_action_steps`` is empty."""
        for key, queue in self._queues.items():
            if key == ACTION_KEY or key not in batch:
                continue
            while len(queue) < (queue.maxlen or 1) - 1:  # an episode's first step: its frame fills the history
                queue.append(batch[key])
            queue.append(batch[key])
        if not self._queues[ACTION_KEY]:
            stacked = {k: torch.stack(list(q), dim=1) for k, q in self._queues.items() if k != ACTION_KEY and q}
            if AUDIO_KEY in batch:
                stacked[AUDIO_KEY] = batch[AUDIO_KEY]
            chunk = self.predict_action_chunk(stacked)
            self._queues[ACTION_KEY].extend(chunk[:, : self.config.n_action_steps].transpose(0, 1))
        return self._queues[ACTION_KEY].popleft()

    # -- saving and loading ----------------------------------------------------------------------------------------
    def _save_pretrained(self, save_directory: Path) -> None:
        """config.json, then model.safetensors as a soundact checkpoint (the EMA weights when there is an EMA)."""
        self.config._save_pretrained(save_directory)
        params = self.get_optim_params()
        if self._ema is not None:
            self._ema.store(params)
            self._ema.copy_to(params)
        try:
            save_policy(Path(save_directory) / MODEL_FILE, self.model,
                        extra={"lerobot": True, "ema": self._ema is not None,
                               "ema_steps": int(getattr(self._ema, "optimization_step", 0) or 0)})
        finally:
            if self._ema is not None:
                self._ema.restore(params)

    @classmethod
    def from_pretrained(cls, *args: Any, **kwargs: Any):
        # every weight comes from the checkpoint: the spec's pretrained-weights files (a CLIP file) are not needed
        with pretrained_weights_replaced():
            return super().from_pretrained(*args, **kwargs)

    @classmethod
    def _load_as_safetensor(cls, model: SoundActPolicy, model_file: str, map_location: str, strict: bool):
        """soundact's own reader: every problem (not a soundact checkpoint, NaN weights, a weight the spec does not
        build) is an error naming the file, never a silently half-loaded model."""
        spec, tensors, _ = read_policy_file(model_file)
        if dump_spec(spec) != dump_spec(model.model.spec):
            log.info("soundact: %s was saved with another spec than its config.json's; the weights load into the config's",
                     model_file)
        load_state_strict(model.model, tensors, model_file)
        model.to(map_location)
        return model
