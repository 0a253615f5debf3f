"""A policy assembled from a spec: encoders -> (memory) -> fusion -> (+ state) -> head.

``SoundActPolicy(spec)`` looks every component up in its registry, validates its params with the
component's own model and builds it with the sizes the spec implies. The normaliser of state and actions
lives inside the policy (so it is saved in every checkpoint), as in Diffusion Policy.
"""

from __future__ import annotations

import logging
from numbers import Integral
from typing import TYPE_CHECKING, Any

import torch
from pydantic import ValidationError
from torch import nn

from .errors import PolicyConfigError, SoundactError
from .finite import all_finite
from .normalizer import Normalizer
from .registry import RegistryError, get_component
from .specs import ComponentSpec, PolicySpec, SpecError, component_failure, validate_params

if TYPE_CHECKING:
    from .encoders.audio.base import AudioEncoder
    from .encoders.vision.base import VisionEncoder
    from .fusion.base import Fusion
    from .heads.base import ActionHead
    from .memory.base import AudioMemory

log = logging.getLogger(__name__)

VISION, AUDIO, MEMORY = 0, 1, 2  # modality ids of the fusion's tokens


def build_component(kind: str, cs: ComponentSpec, path: str, **context) -> Any:  # an instance of the registered class
    """Build one component; a problem with its params or sizes is a SpecError naming ``path``.

    The contract is a ``ValueError`` naming the field; anything else a constructor raises (a plugin's
    ``TypeError`` or ``RuntimeError``) is reported the same way, naming the component's class and the exception,
    so one broken plugin breaks only the specs that use it. The original exception stays chained for debugging.
    """
    params, problems = validate_params(kind, cs, path)
    if problems:
        raise SpecError(f"{kind} {cs.name!r}", problems)
    cls = get_component(kind, cs.name)
    try:
        return cls(params, **context)
    except ValueError as exc:  # the contract (a WeightsError too: it is a ValueError)
        raise SpecError(f"{kind} {cs.name!r}", [(path, str(exc))]) from None
    except SoundactError:
        raise  # says what is wrong already (a nested component's registry lookup)
    except Exception as exc:  # noqa: BLE001 - a component's own bug, reported against its slot
        raise SpecError(f"{kind} {cs.name!r}",
                        [(path, component_failure(kind, cs.name, cls, "being built", exc))]) from exc


class ObservationError(SoundactError, ValueError):
    """An observation batch that does not fit the policy's spec."""


class SoundActPolicy(nn.Module):
    # what build_component returns for each slot (declared: nn.Module types its attributes as Tensor | Module)
    vision: VisionEncoder | None
    audio: AudioEncoder | None
    memory: AudioMemory | None
    fusion: Fusion
    head: ActionHead

    def __init__(self, spec: PolicySpec):
        super().__init__()
        self.spec = spec
        obs, act, width = spec.observation, spec.action, spec.width
        modality_ids: list[int] = []
        self.vision = self.audio = None
        if spec.vision_encoder is not None:
            self.vision = build_component(
                "vision_encoder", spec.vision_encoder, "vision_encoder",
                out_dim=width, image_size=obs.image_size, n_frames=obs.n_obs_steps,
            )
            modality_ids += [VISION] * self.vision.n_tokens
        if spec.audio_encoder is not None:
            self.audio = build_component(
                "audio_encoder", spec.audio_encoder, "audio_encoder",
                out_dim=width, sample_rate=obs.audio_rate, num_samples=obs.audio_samples,
                channels=obs.audio_channels,
            )
            modality_ids += [AUDIO] * self.audio.n_tokens
        self.memory = None
        if spec.memory is not None:
            memory = build_component(
                "memory", spec.memory, "memory", width=width, sample_rate=obs.audio_rate, state_dim=obs.state_dim,
                audio_channels=obs.audio_channels, control_rate=obs.control_rate, audio_seconds=obs.audio_seconds,
            )
            if memory.n_tokens:  # `none` adds nothing: the policy is the one without a memory
                if self.audio is None:
                    raise SpecError(f"memory {spec.memory.name!r}", [
                        ("memory", "needs an audio_encoder: a policy that does not hear has nothing to remember")])
                self.memory = memory
                modality_ids += [MEMORY] * memory.n_tokens
        self.register_buffer("modality_ids", torch.tensor(modality_ids, dtype=torch.long), persistent=False)
        # a fusion that sets ``wants_modality_ids`` is also told each token's modality when it is built
        try:
            layout = getattr(get_component("fusion", spec.fusion.name), "wants_modality_ids", False)
        except RegistryError:
            layout = False  # build_component reports the unknown name
        self.fusion = build_component(
            "fusion", spec.fusion, "fusion", width=width, n_tokens=len(modality_ids),
            n_modalities=3 if self.memory is not None else 2,
            **({"modality_ids": tuple(modality_ids)} if layout else {}),
        )
        self.cond_dim = width + obs.n_obs_steps * obs.state_dim
        self.head = build_component(
            "head", spec.head, "head", action_dim=act.dim, horizon=act.horizon, cond_dim=self.cond_dim
        )
        self.audio_augment = nn.ModuleList()
        self.vision_augment = nn.ModuleList()
        for i, cs in enumerate(spec.augmentations):
            aug = build_component(
                "augmentation", cs, f"augmentations.{i}", sample_rate=obs.audio_rate, image_size=obs.image_size
            )
            encoder = self.audio if aug.modality == "audio" else self.vision
            if encoder is None:
                raise SpecError(
                    f"augmentation {cs.name!r}",
                    [(f"augmentations.{i}", f"augments {aug.modality} but the spec has no {aug.modality}_encoder")],
                )
            (self.audio_augment if aug.modality == "audio" else self.vision_augment).append(aug)
        self.normalizer = Normalizer({"state": obs.state_dim, "action": act.dim})

    # -- observations ----------------------------------------------------------------------------------
    def check_observation(self, obs: dict[str, torch.Tensor]) -> None:
        """Refuse a batch whose shapes or values do not fit the spec, saying what was expected."""
        o = self.spec.observation
        expected: dict[str, tuple[int, ...]] = {"state": (o.n_obs_steps, o.state_dim)}
        if self.vision is not None:
            expected["image"] = (o.n_obs_steps, 3, o.image_size, o.image_size)
        if self.audio is not None:
            expected["audio"] = (o.audio_channels, o.audio_samples)
        batch: tuple[str, int] | None = None
        for key, shape in expected.items():
            if key not in obs:
                raise ObservationError(f"observation has no {key!r} (it has: {', '.join(sorted(obs))})")
            x = obs[key]
            if not isinstance(x, torch.Tensor):
                raise ObservationError(f"observation {key!r}: expected a torch.Tensor, got {type(x).__name__}")
            if x.dim() and batch is not None and x.shape[0] != batch[1]:
                raise ObservationError(
                    f"observation {key!r}: batch of {x.shape[0]}, but {batch[0]!r} has a batch of {batch[1]}"
                )
            if x.dim() and batch is None:
                batch = (key, int(x.shape[0]))
            if x.dim() != len(shape) + 1 or tuple(x.shape[1:]) != shape:
                what = {"audio": f"[batch, channels={shape[0]}, samples={shape[1]} ({o.audio_seconds} s at "
                                 f"{o.audio_rate} Hz)]"}.get(key, f"[batch, {', '.join(map(str, shape))}]")
                raise ObservationError(f"observation {key!r}: expected shape {what}, got {list(x.shape)}")
            if not all_finite(x):
                raise ObservationError(f"observation {key!r} contains NaN or Inf values")

    def encode(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """The conditioning vector: fused modality tokens joined with the normalised state history."""
        self.check_observation(obs)
        tokens = []
        if self.vision is not None:
            images = obs["image"]
            images = images.float() / 255.0 if images.dtype == torch.uint8 else images.float()
            for aug in self.vision_augment:
                images = aug(images)
            tokens.append(self.vision(images))
        if self.audio is not None:
            audio = obs["audio"].float()
            for aug in self.audio_augment:
                audio = aug(audio)
            tokens.append(self.audio(audio))
        if self.memory is not None:
            tokens.append(self.memory(self.memory_state(obs), obs["state"][:, -1].float()))
        fused = self.fusion(torch.cat(tokens, dim=1), self.modality_ids)
        state = self.normalizer.normalize("state", obs["state"].float()).flatten(1)
        return torch.cat([fused, state.to(fused.dtype)], dim=-1)

    def memory_state(self, obs: dict[str, torch.Tensor]) -> torch.Tensor:
        """The memory's state for this batch: given (``memory_state``, as a runner carries it), or unrolled over
        the window's history (``history``, ``history_state``, ``history_mask``, as training windows carry it)."""
        memory = self.memory
        assert memory is not None
        if "memory_state" in obs:
            state = obs["memory_state"]
            if state.dim() != 2 or state.shape[1] != memory.state_dim:
                raise ObservationError(f"observation 'memory_state': expected [batch, {memory.state_dim}], "
                                       f"got {list(state.shape)}")
            return state.float()
        if "history" not in obs:
            raise ObservationError(
                "this policy has an audio memory, whose state must be carried from step to step: run it through "
                "PolicyRunner / AsyncPolicyRunner (they update it at every step and reset it per episode), or pass "
                "'memory_state' (or, as training does, 'history', 'history_state' and 'history_mask')"
            )
        h = memory.history_steps
        feats, poses, mask = obs["history"], obs.get("history_state"), obs.get("history_mask")
        if poses is None or mask is None or feats.dim() != 3 or feats.shape[1] != h or mask.shape != feats.shape[:2]:
            raise ObservationError(
                f"observation 'history': expected [batch, {h}, features] with 'history_state' [batch, {h}, state] and "
                f"'history_mask' [batch, {h}]; got {list(feats.shape)}"
            )
        # in fp32 under a bf16 autocast too: the runner steps the state in fp32, and hundreds of bf16 steps drift
        with torch.autocast(feats.device.type, enabled=False):
            return memory.scan(feats.float(), poses.float(), mask.bool())

    # -- training and inference ------------------------------------------------------------------------
    def compute_loss(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        actions = batch["action"].float()
        a = self.spec.action
        if tuple(actions.shape[1:]) != (a.horizon, a.dim):
            raise ObservationError(f"batch 'action': expected [batch, {a.horizon}, {a.dim}], got {list(actions.shape)}")
        return self.head.compute_loss(self.encode(batch), self.normalizer.normalize("action", actions))

    def forward(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        """The training loss (so DistributedDataParallel can wrap the policy)."""
        return self.compute_loss(batch)

    @torch.no_grad()
    def predict_action_chunk(self, obs: dict[str, torch.Tensor], generator: torch.Generator | None = None,
                             prefix: torch.Tensor | None = None,
                             prefix_weight: torch.Tensor | None = None) -> torch.Tensor:
        """Actions ``[B, horizon, action_dim]`` in the dataset's units. ``prefix`` [B, d, action_dim] (dataset
        units): actions already committed for the chunk's first ``d`` steps, which it keeps and continues from
        (real-time chunking); only heads that can inpaint take one (:attr:`takes_prefix`). ``prefix_weight`` [d]
        in [0, 1]: how firmly each prefix step is kept (1 exactly; less: the previous plan, followed softly)."""
        cond = self.encode(obs)
        if prefix is None:
            if prefix_weight is not None:
                raise ObservationError("prefix_weight was given without a prefix")
            actions = self.head.sample(cond, generator=generator)
        elif not self.takes_prefix:
            raise PolicyConfigError(f"the {self.spec.head.name} head cannot continue a committed prefix (real-time "
                                    "chunking needs a diffusion or flow head); run without it")
        else:
            from .heads.unet_head import UnetHead

            assert isinstance(self.head, UnetHead)  # what takes_prefix says
            a = self.spec.action
            if not torch.is_tensor(prefix) or prefix.dim() != 3 or prefix.shape[0] != cond.shape[0] \
                    or prefix.shape[2] != a.dim or not 0 <= prefix.shape[1] < a.horizon:
                got = list(prefix.shape) if torch.is_tensor(prefix) else type(prefix).__name__
                raise ObservationError(f"prefix (the committed actions): expected [batch={cond.shape[0]}, d, "
                                       f"{a.dim}] with 0 <= d < horizon ({a.horizon}), got {got}")
            if not all_finite(prefix):
                raise ObservationError("prefix (the committed actions) contains NaN or Inf values")
            if prefix_weight is not None:
                w = torch.as_tensor(prefix_weight, dtype=torch.float32)
                if w.shape != (prefix.shape[1],) or not all_finite(w) or bool(((w < 0) | (w > 1)).any()):
                    raise ObservationError(f"prefix_weight: expected [d={prefix.shape[1]}] weights in [0, 1], got "
                                           f"shape {list(w.shape)} {w.flatten()[:8].tolist()}")
                prefix_weight = w
            held = self.normalizer.normalize("action", prefix.to(cond.device).float())
            actions = self.head.sample(cond, generator=generator, prefix=held, prefix_weight=prefix_weight)
        return self.normalizer.unnormalize("action", actions.float())

    @property
    def takes_prefix(self) -> bool:
        """Whether the head samples around committed actions (``sample(..., prefix=...)``): the UNet heads do."""
        from .heads.unet_head import UnetHead

        return isinstance(self.head, UnetHead)

    def warm_up_augmentations(self) -> int:
        """Fill the noise banks of the audio augmentations now rather than over the first training steps (a
        synthesised bank of 256 clips costs ~50 ms a step until it is full); returns the clips made. Benchmarks
        call it so that their few timed steps measure the steady state; training does not need to."""
        made = 0
        for aug in (*self.audio_augment, *self.vision_augment):
            source = getattr(aug, "noise_source", None)
            if source is not None:
                made += source.warm_up()
        return made

    def set_head_weights(self, kind: str) -> None:
        """The head's weight copies on a CPU: :func:`soundact.accel.set_head_weights`."""
        from .accel import set_head_weights

        set_head_weights(self, kind)

    def set_inference_steps(self, steps: int) -> None:
        """Sample the head in ``steps`` steps from now on (a diffusion or flow head; checked against its params'
        rules, e.g. at most the diffusion head's training timesteps). The checkpoint's spec is left as it was."""
        if isinstance(steps, bool) or not isinstance(steps, Integral):  # (numpy's ints are Integral too)
            raise PolicyConfigError(f"inference steps must be an int, got {steps!r}")
        steps = int(steps)
        params = getattr(self.head, "params", None)
        if params is None or "num_inference_steps" not in type(params).model_fields:
            raise PolicyConfigError(f"the {self.spec.head.name} head has no inference step count to set")
        try:
            self.head.params = type(params).model_validate({**params.model_dump(), "num_inference_steps": steps})
        except ValidationError as exc:
            problems = "; ".join(e["msg"] for e in exc.errors())
            raise PolicyConfigError(f"{steps} inference steps for the {self.spec.head.name} head: {problems}") from None

    def channels_last_encoders(self) -> int:
        """Channels-last ResNet encoders: :func:`soundact.accel.channels_last_encoders`."""
        from .accel import channels_last_encoders

        return channels_last_encoders(self)

    def compile_for_inference(self, device: str | torch.device = "cpu", precision: str | None = None) -> float:
        """The head's compiled denoising step: :func:`soundact.accel.compile_head`."""
        from .accel import compile_head

        return compile_head(self, device, precision)
