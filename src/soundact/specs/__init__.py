"""Specs: a policy as data. :mod:`.models` holds the models and their validation, :mod:`.compose` reads YAML,
applies overlays and dumps the resolved spec. Import from here: ``from soundact.specs import load_spec``."""

from __future__ import annotations

from .compose import (
    BUILTIN_SPECS,
    apply_profile,
    builtin_names,
    dump_spec,
    find_spec_file,
    load_spec,
    load_yaml_text,
    masked_problems,
    parse_assignment,
    read_overlay,
    read_yaml,
    same_spec,
)
from .models import (
    COMPONENT_SLOTS,
    MAX_AUDIO_CHANNELS,
    MAX_AUDIO_RATE,
    MAX_AUDIO_SECONDS,
    MAX_DEPTH,
    MAX_FILE_BYTES,
    MAX_IMAGE_SIZE,
    MAX_WIDTH,
    ActionSpec,
    ComponentParams,
    ComponentSpec,
    ObservationSpec,
    PolicySpec,
    SpecError,
    StrictModel,
    TrainingSpec,
    check_structure,
    component_failure,
    explain_error,
    resolve_spec,
    validate_params,
)

__all__ = [
    "BUILTIN_SPECS", "COMPONENT_SLOTS", "MAX_AUDIO_CHANNELS", "MAX_AUDIO_RATE", "MAX_AUDIO_SECONDS", "MAX_DEPTH",
    "MAX_FILE_BYTES", "MAX_IMAGE_SIZE",
    "MAX_WIDTH", "ActionSpec", "ComponentParams", "ComponentSpec", "ObservationSpec", "PolicySpec", "SpecError",
    "StrictModel", "TrainingSpec", "apply_profile", "builtin_names", "check_structure", "component_failure",
    "dump_spec", "explain_error", "find_spec_file", "load_spec", "load_yaml_text", "masked_problems",
    "parse_assignment", "read_overlay", "read_yaml", "resolve_spec", "same_spec", "validate_params",
]
