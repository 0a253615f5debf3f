"""Memory layouts for the CPU: channels-last ResNet encoders where oneDNN was measured to run them faster.

Values are unchanged, and so are checkpoints (``save_policy`` writes contiguous tensors). Where each default comes
from: docs/performance.md, "Where the CPU defaults come from".
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

#: the dispatch levels the layouts were measured on (x86); other CPUs (e.g. ARM) keep the default layout
MEASURED_CPUS = ("AVX2", "AVX512")


def channels_last_encoders(policy: Any) -> int:
    """Lay the 2-D convolution weights of the policy's encoders that ask for it (``channels_last_on_cpu``: the
    ResNet ones) out channels-last; returns how many layers changed. oneDNN then runs each convolution on NHWC
    activations instead of reordering at every layer. The large ResNet encoders gain the most, small ones
    little; a ViT gains nothing, so it does not ask."""
    changed = 0
    for encoder in (policy.vision, policy.audio):
        if encoder is None or not getattr(encoder, "channels_last_on_cpu", False):
            continue
        for layer in encoder.modules():
            if isinstance(layer, nn.Conv2d):
                layer.to(memory_format=torch.channels_last)
                changed += 1
    return changed


def prepare_for_cpu_inference(policy: Any) -> None:
    """What ``load_policy`` does to a policy that will run on this CPU: channels-last ResNet encoders on x86 CPUs
    (AVX2 or AVX512 dispatch), where oneDNN's NHWC convolutions were measured no slower and mostly faster. Other
    CPUs keep the default layout, not measured there; call :func:`channels_last_encoders` to try it."""
    if torch.backends.cpu.get_cpu_capability() in MEASURED_CPUS:
        channels_last_encoders(policy)


def prepare_for_cpu_training(policy: Any, bf16: bool) -> bool:
    """What the trainer does to a policy that trains on this CPU: channels-last ResNet encoders in fp32 on x86
    CPUs, where they trained no slower and mostly faster, but not under bf16 autocast, where oneDNN's bf16 NHWC
    convolutions trained slower. Returns whether any layer changed."""
    if bf16 or torch.backends.cpu.get_cpu_capability() not in MEASURED_CPUS:
        return False
    return channels_last_encoders(policy) > 0
