"""The performance paths, in one place, kept out of the model: memory layouts (:mod:`.layouts`), packed bf16 and
int8 copies of the diffusion head's convolution weights (:mod:`.packed_conv`) and the compiled denoising step.

The model (:class:`soundact.policy.SoundActPolicy`) stays plain modules; what a caller does to run it fast on a
device is :func:`prepare_for_inference` (``load_policy`` calls it with the defaults). Each path changes speed, not
what the policy computes beyond the rounding of the precision it runs in; docs/performance.md has the
measurements behind every default and docs/heads.md the options.
"""

from __future__ import annotations

import logging
from typing import Any, Literal

import torch

from ..errors import PolicyConfigError
from .layouts import channels_last_encoders, prepare_for_cpu_inference, prepare_for_cpu_training

__all__ = ["channels_last_encoders", "compile_head", "prepare_for_cpu_inference", "prepare_for_cpu_training",
           "prepare_for_inference", "set_head_weights"]

log = logging.getLogger(__name__)
HEAD_WEIGHTS = ("auto", "fp32", "int8")


def prepare_for_inference(policy: Any, device: str | torch.device, *, precision: str | None = None,
                          head_weights: Literal["auto", "fp32", "int8"] | None = None, compile: bool = False) -> float:
    """Make ``policy`` run fast on ``device``, as evaluation and ``soundact run`` do: the CPU layouts, then the
    head's weight copies (``head_weights``; None leaves them as they are), then (``compile``) its compiled
    denoising step, warmed up under the precision inference will use (``precision``: the command-line flag, None
    for the spec's). Returns the seconds compiling took (0 without ``compile``)."""
    if torch.device(device).type == "cpu":
        prepare_for_cpu_inference(policy)
    if head_weights is not None:
        set_head_weights(policy, head_weights)
    return compile_head(policy, device, precision) if compile else 0.0


def set_head_weights(policy: Any, kind: str) -> None:
    """Which weight copies the diffusion head's large convolutions use on a CPU: ``auto`` (bf16 copies under bf16 on
    a native-bf16 CPU), ``fp32`` or ``int8`` (:mod:`.packed_conv`). A head without packed weights is left as it
    is."""
    if kind not in HEAD_WEIGHTS:
        raise PolicyConfigError(f"head weights must be auto, fp32 or int8, got {kind!r}")
    if hasattr(policy.head, "cpu_weights"):
        setattr(policy.head, "cpu_weights", kind)  # noqa: B010 - any head class that has the switch
    elif kind != "auto":
        log.info("the %s head has no packed weights; %s leaves it as it is", policy.spec.head.name, kind)


def compile_head(policy: Any, device: str | torch.device = "cpu", precision: str | None = None) -> float:
    """The head's compiled denoising step (``compile_denoiser`` of the UNet heads), warmed up under the precision
    evaluation and the runner will use; returns the seconds the compilation took. A head without a compiled path
    is left as it is (0 s). The encoders run once per chunk and are compute bound, so they stay eager."""
    from ..precision import inference_precision

    compile_denoiser = getattr(policy.head, "compile_denoiser", None)
    if compile_denoiser is None:
        log.info("the %s head has no compiled path; it runs eagerly", policy.spec.head.name)
        return 0.0
    device = torch.device(device)
    choice = inference_precision(policy.spec.training.precision, device, precision)
    with torch.autocast(device.type, dtype=torch.bfloat16, enabled=choice.bf16):
        seconds = compile_denoiser()
    if getattr(policy.head, "is_compiled", False):
        log.info("denoising step compiled in %.1f s", seconds)
    return seconds
