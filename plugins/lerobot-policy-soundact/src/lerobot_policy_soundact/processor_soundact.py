"""``make_soundact_pre_post_processors``: the factory LeRobot's ``make_pre_post_processors`` looks up for a third-party
policy (``processor_`` + the config module's suffix, ``make_<type>_pre_post_processors``).

LeRobot's usual steps, in its usual order, with the normaliser steps kept but identity for every feature (the
config refuses any other mode): soundact's normaliser is inside the policy, fitted from the same dataset stats,
so the state and action are normalised exactly once, and images reach the policy in [0, 1] as its encoders expect.
The steps stay in the pipeline so that LeRobot's resume, which overrides ``normalizer_processor`` and
``unnormalizer_processor`` by name, finds them.
"""

from __future__ import annotations

from typing import Any

import torch
from lerobot.processor import (
    AddBatchDimensionProcessorStep,
    DeviceProcessorStep,
    NormalizerProcessorStep,
    PolicyAction,
    PolicyProcessorPipeline,
    RenameObservationsProcessorStep,
    UnnormalizerProcessorStep,
)
from lerobot.processor.converters import policy_action_to_transition, transition_to_policy_action
from lerobot.utils.constants import POLICY_POSTPROCESSOR_DEFAULT_NAME, POLICY_PREPROCESSOR_DEFAULT_NAME

from .configuration_soundact import SoundActConfig
from .spec_mapping import check_normalization


def make_soundact_pre_post_processors(
    config: SoundActConfig, dataset_stats: dict[str, dict[str, torch.Tensor]] | None = None
) -> tuple[PolicyProcessorPipeline[dict[str, Any], dict[str, Any]], PolicyProcessorPipeline[PolicyAction, PolicyAction]]:
    check_normalization(config.normalization_mapping)  # never normalise twice
    features = {**(config.input_features or {}), **(config.output_features or {})}
    before = [
        RenameObservationsProcessorStep(rename_map={}),
        AddBatchDimensionProcessorStep(),
        DeviceProcessorStep(device=config.device),
        NormalizerProcessorStep(features=features, norm_map=config.normalization_mapping, stats=dataset_stats),
    ]
    after = [
        UnnormalizerProcessorStep(features=config.output_features or {}, norm_map=config.normalization_mapping,
                                  stats=dataset_stats),
        DeviceProcessorStep(device="cpu"),
    ]
    return (
        PolicyProcessorPipeline[dict[str, Any], dict[str, Any]](steps=before, name=POLICY_PREPROCESSOR_DEFAULT_NAME),
        PolicyProcessorPipeline[PolicyAction, PolicyAction](
            steps=after, name=POLICY_POSTPROCESSOR_DEFAULT_NAME,
            to_transition=policy_action_to_transition, to_output=transition_to_policy_action),
    )
