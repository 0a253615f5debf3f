"""The heads' parameters: plain pydantic models, importable without torch or diffusers (spec validation needs
neither)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, PositiveInt, field_validator, model_validator

from ..specs import MAX_WIDTH, ComponentParams


class UnetParams(ComponentParams):
    """The FiLM UNet's shape: shared by every head built on it (diffusion, flow)."""

    down_dims: list[int] = Field(
        default_factory=lambda: [256, 512, 1024],
        min_length=1,
        max_length=8,  # the time axis halves between levels: 8 levels already need a horizon of 128
        description="UNet channel widths per level, input side first; the time axis halves between levels",
    )
    kernel_size: PositiveInt = Field(5, le=255, description="temporal kernel of every conv block (odd)")
    n_groups: PositiveInt = Field(8, description="GroupNorm groups; must divide every entry of down_dims")
    step_embed_dim: PositiveInt = Field(128, le=MAX_WIDTH,
                                        description="width of the sinusoidal diffusion-step embedding (even)")

    @field_validator("down_dims")
    @classmethod
    def _positive_dims(cls, v: list[int]) -> list[int]:
        if any(not 1 <= d <= MAX_WIDTH for d in v):
            raise ValueError(f"down_dims entries must be positive channel counts, at most {MAX_WIDTH}, got {v}")
        return v

    @field_validator("kernel_size")
    @classmethod
    def _odd_kernel(cls, v: int) -> int:
        if v % 2 == 0:
            raise ValueError("kernel_size must be odd so convolutions keep the trajectory length")
        return v

    @field_validator("step_embed_dim")
    @classmethod
    def _even_embed(cls, v: int) -> int:
        if v % 2:
            raise ValueError("step_embed_dim must be even (half sine, half cosine)")
        return v

    @model_validator(mode="after")
    def _groups_divide(self) -> UnetParams:
        bad = [d for d in self.down_dims if d % self.n_groups]
        if bad:
            raise ValueError(
                f"n_groups ({self.n_groups}) must divide every entry of down_dims {self.down_dims}; "
                f"it does not divide {bad}"
            )
        return self


class DiffusionUnetParams(UnetParams):
    scheduler: Literal["ddim", "ddpm", "dpm_solver"] = Field(
        "ddim", description="diffusers sampler used at inference: DDIM, DDPM (ancestral) or DPM-Solver++ (multistep)"
    )
    num_train_timesteps: PositiveInt = Field(50, le=10000, description="diffusion steps of the training noise schedule")
    num_inference_steps: PositiveInt = Field(16, description="denoising steps when sampling (<= num_train_timesteps)")
    beta_schedule: Literal["squaredcos_cap_v2", "linear", "scaled_linear"] = Field(
        "squaredcos_cap_v2", description="noise schedule; squaredcos_cap_v2 is the cosine schedule of Diffusion Policy"
    )
    beta_start: float = Field(1e-4, gt=0, lt=1, description="first beta (linear schedules only)")
    beta_end: float = Field(0.02, gt=0, lt=1, description="last beta (linear schedules only)")
    clip_sample: bool = Field(True, description="clip each step's predicted clean trajectory to [-1, 1]")
    prediction_type: Literal["epsilon", "sample"] = Field(
        "epsilon", description="what the UNet predicts: the added noise or the clean trajectory"
    )

    @model_validator(mode="after")
    def _consistent(self) -> DiffusionUnetParams:
        if self.num_inference_steps > self.num_train_timesteps:
            raise ValueError(
                f"num_inference_steps ({self.num_inference_steps}) cannot exceed "
                f"num_train_timesteps ({self.num_train_timesteps})"
            )
        if self.beta_schedule != "squaredcos_cap_v2" and self.beta_end <= self.beta_start:
            raise ValueError(f"beta_end ({self.beta_end}) must be greater than beta_start ({self.beta_start})")
        return self


MAX_FLOW_STEPS = 100


class FlowUnetParams(UnetParams):
    num_inference_steps: PositiveInt = Field(
        2, le=MAX_FLOW_STEPS, description="solver steps from noise to the trajectory when sampling (a call may ask "
                                          "for another count); network evaluations: this, or twice it for midpoint")
    solver: Literal["euler", "midpoint"] = Field(
        "euler", description="ODE solver of the sampling path: Euler (one evaluation a step) or the explicit "
                             "midpoint rule (two, second order)")
    time_sampling: Literal["u_shaped", "uniform", "beta"] = Field(
        "u_shaped", description="training distribution of the path time t (0 noise, 1 data): u_shaped puts weight "
                                "at both ends, where few-step sampling spends its evaluations (Lee et al. 2024); "
                                "beta favours the noisy end (pi0); uniform is plain rectified flow")
    u_shape: float = Field(4.0, gt=0, le=20, description="steepness a of the u_shaped density, "
                                                          "proportional to cosh(a (t - 1/2))")
    clip_sample: bool = Field(True, description="clip the sampled trajectory to [-1, 1] (the normalised range)")


class MlpParams(ComponentParams):
    hidden_dims: list[int] = Field(
        default_factory=lambda: [512, 512],
        description="widths of the hidden layers; an empty list is a single linear map",
    )
    activation: Literal["relu", "gelu", "mish", "silu", "tanh"] = Field("mish", description="hidden-layer activation")
    dropout: float = Field(0.0, ge=0.0, lt=1.0, description="dropout after every hidden activation (training only)")
    layer_norm: bool = Field(False, description="LayerNorm after every hidden linear layer")

    @field_validator("hidden_dims")
    @classmethod
    def _positive_dims(cls, v: list[int]) -> list[int]:
        if len(v) > 64 or any(not 1 <= d <= MAX_WIDTH for d in v):
            raise ValueError(
                f"hidden_dims entries must be positive widths, at most {MAX_WIDTH}, and at most 64 layers"
            )
        return v
