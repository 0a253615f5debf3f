"""``--policy.type soundact``: the LeRobot config of a soundact policy (a draccus choice of ``PreTrainedConfig``).

The policy is the soundact spec named by ``spec`` with ``overlays``; LeRobot's usual fields are checked against it
or filled in from it (:mod:`.spec_mapping` has the table and the rules, without LeRobot). The resolved spec is kept
in ``resolved_spec`` and so in the checkpoint's config.json: a saved policy is rebuilt from it, not from the files.
"""

from __future__ import annotations

import logging
from dataclasses import asdict, dataclass, field
from typing import Any

import torch
from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.types import NormalizationMode
from lerobot.optim.optimizers import AdamWConfig, OptimizerConfig
from lerobot.optim.schedulers import DiffuserSchedulerConfig

from soundact.specs import PolicySpec

from . import spec_mapping as sm

log = logging.getLogger(__name__)


class LayoutSafeAdamW(torch.optim.AdamW):
    """AdamW whose saved state is contiguous and whose loaded state takes its parameter's memory layout again.

    On an x86 CPU in fp32 the policy's ResNet encoders are laid out channels-last, as ``soundact train`` lays them
    out (``prepare_for_cpu_training``), and so are their Adam moments; LeRobot saves the optimizer state with
    safetensors, which refuses strided tensors, and the fused kernel would pair a state loaded in another layout
    with the wrong elements (``soundact.train.step.match_state_layouts`` puts them back)."""

    def state_dict(self) -> dict[str, Any]:
        sd = super().state_dict()
        sd["state"] = {k: {n: v.contiguous() if torch.is_tensor(v) else v for n, v in s.items()}
                       for k, s in sd["state"].items()}
        return sd

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        from soundact.train.step import match_state_layouts

        super().load_state_dict(state_dict)
        match_state_layouts(self)


@OptimizerConfig.register_subclass("soundact_adamw")
@dataclass
class SoundActAdamWConfig(AdamWConfig):
    """AdamW as ``soundact train`` builds it: torch's fused kernel where every parameter allows it (~10 % of a CPU
    step at the CPU profile's ~250 parameter tensors), the same update rule; saved and loaded layout-safely."""

    fused: bool = True

    def build(self, params: Any) -> torch.optim.Optimizer:
        params = list(params)
        kwargs = asdict(self)
        kwargs.pop("grad_clip_norm")
        tensors = [p for g in params for p in (g["params"] if isinstance(g, dict) else [g])]
        fused = kwargs.pop("fused") and bool(tensors) and all(
            p.device.type in ("cpu", "cuda") and p.is_floating_point() for p in tensors)
        return LayoutSafeAdamW(params, **kwargs, fused=fused or None)


def _identity_everywhere() -> dict[str, NormalizationMode]:
    return {"VISUAL": NormalizationMode.IDENTITY, "STATE": NormalizationMode.IDENTITY,
            "ACTION": NormalizationMode.IDENTITY}


@PreTrainedConfig.register_subclass("soundact")
@dataclass
class SoundActConfig(PreTrainedConfig):
    """A soundact policy inside LeRobot.

    ``spec``: a built-in spec name (``ours``, ``vision_only``, ...) or a spec YAML path; ``overlays``: built-in
    profiles (``cpu``, ``tiny``), YAML files or ``key.path=value`` strings, applied in order. ``n_obs_steps`` /
    ``chunk_size`` must match the spec when given; ``n_action_steps`` replaces the spec's. ``image_key``: the camera
    (default: the dataset's only one). ``audio_dir`` / ``audio_pattern`` / ``audio_offset_s``: WAV files of a dataset
    soundact did not export (see ``dataset_audio``). ``use_ema``: keep soundact's EMA of the weights and save it as
    the model (as ``soundact train`` does). ``resolved_spec``: filled in; a loaded config uses it as it is.
    """

    spec: str = "ours"
    overlays: list[str] = field(default_factory=list)
    n_obs_steps: int | None = None  # None: the spec's observation.n_obs_steps
    chunk_size: int | None = None  # the spec's action.horizon
    n_action_steps: int | None = None  # the spec's action.n_action_steps
    normalization_mapping: dict[str, NormalizationMode] = field(default_factory=_identity_everywhere)
    image_key: str | None = None
    audio_dir: str | None = None
    audio_pattern: str | None = None
    audio_offset_s: float | None = None
    use_ema: bool = True
    resolved_spec: str | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        try:
            spec = sm.compose_spec(self.spec, self.overlays, self.resolved_spec)
            sm.check_supported(spec)
            spec = sm.reconcile(spec, n_obs_steps=self.n_obs_steps, chunk_size=self.chunk_size,
                                n_action_steps=self.n_action_steps)
            sm.check_normalization(self.normalization_mapping)
        except sm.PluginConfigError as exc:
            # lerobot-train's parser (draccus) ends its traceback with "Couldn't instantiate class SoundActConfig";
            # the reason is said here, on its own, before that
            log.error("%s", exc)
            raise
        self.n_obs_steps = spec.observation.n_obs_steps
        self.chunk_size = spec.action.horizon
        self.n_action_steps = spec.action.n_action_steps
        self.resolved_spec = sm.spec_text(spec)
        self._spec = spec

    def soundact_spec(self) -> PolicySpec:
        """The resolved soundact spec the policy is built from."""
        return self._spec.model_copy(deep=True)

    # -- what LeRobot asks of a policy config ----------------------------------------------------------------------
    @property
    def observation_delta_indices(self) -> list[int]:
        return sm.delta_indices(self._spec)[0]

    @property
    def action_delta_indices(self) -> list[int]:
        return sm.delta_indices(self._spec)[1]

    @property
    def reward_delta_indices(self) -> None:
        return None

    def get_optimizer_preset(self) -> SoundActAdamWConfig:
        return SoundActAdamWConfig(**sm.optimizer_settings(self._spec))

    def get_scheduler_preset(self) -> DiffuserSchedulerConfig:
        return DiffuserSchedulerConfig(**sm.scheduler_settings(self._spec))

    def validate_features(self) -> None:
        """The dataset's features (set by ``make_policy``) against the spec; picks the camera."""
        def plain(features: dict | None) -> dict[str, dict]:
            return {k: {"type": getattr(ft.type, "value", ft.type), "shape": list(ft.shape)}
                    for k, ft in (features or {}).items()}

        self.image_key = sm.check_features(self._spec, plain(self.input_features), plain(self.output_features),
                                           self.image_key)
