"""``soundact distill``: a trained diffusion policy into one that samples in one or two steps.

The method is reflow distillation (Liu, Gong and Liu 2022, "Flow straight and fast"): the student is a flow-matching
head (:mod:`soundact.heads.flow_unet`) trained on coupled pairs: a noise draw ``z`` and the teacher's own
deterministic sample from that very ``z`` (its spec's DDIM or DPM-Solver++ steps, or ``teacher_steps``). Flow
matching on independent pairs learns paths that cross and curve; on a deterministic coupling it learns the straight
line from each ``z`` to the teacher's answer for it, so one Euler step (``z + v(z, 0)``) lands near it.

Everything but the head's objective is the teacher's: the student starts as a copy of its weights (the flow head's
UNet is the diffusion head's, layer for layer) and its normaliser, and trains on the same observation windows with
the trainer's own loop, so a distillation resumes, logs and checkpoints like a training run, and writes an ordinary
checkpoint whose spec is the student's (``flow_unet`` in ``steps`` steps) with how it was made in ``composed_from``.
The encoders go on training with the head: the teacher's sample is computed from the teacher's own encoding of the
same batch, frozen, and the student's encoding follows the student's weights.

Cost: each step runs the teacher's sampler (its encoders once, its UNet ``teacher_steps`` times, no gradient) besides
the student's own step.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from ..errors import TrainingError
from ..heads.params import MAX_FLOW_STEPS
from ..specs import ComponentSpec, PolicySpec, SpecError, load_spec

UNET_FIELDS = ("down_dims", "kernel_size", "n_groups", "step_embed_dim")
DETERMINISTIC = ("ddim", "dpm_solver")


class DistillationError(TrainingError):
    """A teacher, a step count or a run folder that cannot be distilled from or into."""


def student_spec(teacher: PolicySpec, steps: int, made_from: str) -> PolicySpec:
    """The student's spec: the teacher's, with a ``flow_unet`` head of the same UNet sampling in ``steps`` steps."""
    if isinstance(steps, bool) or not isinstance(steps, int) or not 1 <= steps <= MAX_FLOW_STEPS:
        raise DistillationError(f"--steps must be an int in [1, {MAX_FLOW_STEPS}] (1 or 2 is the point), got {steps!r}")
    if teacher.head.name != "diffusion_unet":
        raise DistillationError(f"{made_from}: only a diffusion head can be distilled (this checkpoint's head is "
                                f"{teacher.head.name!r}); a flow head already samples in few steps: "
                                "`soundact eval --inference-steps N`")
    params = teacher.head.params
    head = ComponentSpec(name="flow_unet", params={**{k: params[k] for k in UNET_FIELDS if k in params},
                                                   "num_inference_steps": steps})
    data = teacher.model_dump(mode="json")
    data.update(name=f"{teacher.name}+distilled{steps}", head=head.model_dump(mode="json"),
                composed_from=[*teacher.composed_from, f"distilled from {made_from} in {steps} steps (reflow)"])
    try:
        return load_spec(data, source=f"{made_from} (distilled)")
    except SpecError as exc:  # pragma: no cover - a teacher's spec is valid, and so is its UNet in a flow head
        raise DistillationError(str(exc)) from None


def teacher_sampler_steps(teacher_head: Any, steps: int | None) -> int:
    """How many steps the teacher samples in; its sampler must be deterministic, so each noise has one answer."""
    p = teacher_head.params
    if p.scheduler not in DETERMINISTIC:
        raise DistillationError(f"the teacher samples with {p.scheduler!r}, which draws fresh noise at every step: a "
                                "noise draw would have no single answer to learn; set its head.params.scheduler to "
                                "ddim or dpm_solver (the same trained UNet samples with either)")
    n = p.num_inference_steps if steps is None else steps
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= p.num_train_timesteps:
        raise DistillationError(f"--teacher-steps must be an int in [1, {p.num_train_timesteps}], got {n!r}")
    return n


class ReflowObjective(nn.Module):
    """``forward(batch)``: the student's flow-matching loss on (noise, the teacher's sample from it) pairs."""

    def __init__(self, student: Any, teacher: Any, teacher_steps: int):  # SoundActPolicy both
        super().__init__()
        self.student, self.teacher_steps = student, int(teacher_steps)
        self.teacher = [teacher]  # not a submodule: its weights are neither trained nor saved with the student's

    def forward(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        teacher = self.teacher[0]
        student = self.student
        a = student.spec.action
        noise = torch.randn(batch["action"].shape[0], a.horizon, a.dim, device=batch["action"].device)
        with torch.no_grad():
            target = teacher.head.sample(teacher.encode(batch), noise=noise, num_inference_steps=self.teacher_steps)
        return student.head.pair_loss(student.encode(batch), noise, target)


def prepare_student(student: nn.Module, teacher: nn.Module, where: str) -> None:  # SoundActPolicy both
    """The student starts as the teacher: every weight and the normaliser (the UNet's names are the same)."""
    from ..checkpoint import load_state_strict

    teacher.eval()
    for p in teacher.parameters():
        p.requires_grad_(False)
    load_state_strict(student, teacher.state_dict(), where)
