"""The augmentations as registered components: entry points, Params models, spec validation."""

from __future__ import annotations

import pytest
import torch
from pydantic import BaseModel, ValidationError

from soundact.augment.base import Augmentation
from soundact.registry import get_component
from soundact.specs import ComponentParams, ComponentSpec, validate_params

EXPECTED = {
    "spatial_noise": ("SpatialNoise", "audio"),
    "background_noise": ("BackgroundNoise", "audio"),
    "random_crop": ("RandomCrop", "vision"),
    "color_jitter": ("ColorJitter", "vision"),
}


def all_fields(model: type[BaseModel], prefix: str = ""):
    for name, info in model.model_fields.items():
        yield f"{prefix}{name}", info
        ann = info.annotation
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            yield from all_fields(ann, f"{prefix}{name}.")


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_registered_and_documented(name):
    cls = get_component("augmentation", name)
    assert cls.__name__ == EXPECTED[name][0] and issubclass(cls, Augmentation)
    assert cls.modality == EXPECTED[name][1]
    assert issubclass(cls.Params, ComponentParams)
    undocumented = [f for f, info in all_fields(cls.Params) if not info.description]
    assert not undocumented, f"{name}: fields without a description: {undocumented}"
    # defaults build, dump to JSON-able data and validate back to the same params
    prm = cls.Params()
    again = cls.Params.model_validate(prm.model_dump(mode="json"))
    assert again == prm
    aug = cls(prm, sample_rate=16000, image_size=32)
    assert aug.training  # nn.Module default; eval() switches it


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_unknown_params_are_errors_with_a_suggestion(name):
    field = next(iter(get_component("augmentation", name).Params.model_fields))
    params, problems = validate_params("augmentation", ComponentSpec(name=name, params={field + "x": 1}), "augmentations.0")
    assert params is None
    assert problems[0][0] == f"augmentations.0.params.{field}x"
    assert f"Did you mean {field!r}?" in problems[0][1]


def test_nested_noise_typo_names_the_path():
    _, problems = validate_params(
        "augmentation", ComponentSpec(name="spatial_noise", params={"noise": {"kind": "folder", "foldr": "x"}}), "augmentations.1"
    )
    paths = [p for p, _ in problems]
    assert "augmentations.1.params.noise.foldr" in paths


def test_level_range_follows_the_level_and_is_written_out():
    cls = get_component("augmentation", "spatial_noise")
    assert cls.Params().level_range == (-5.0, 15.0)
    assert cls.Params(level="gain").level_range == (0.25, 1.0)
    assert cls.Params(level="gain_db").level_range == (-12.0, 0.0)
    assert cls.Params(level="gain", level_range=(1.0, 1.0)).model_dump()["level_range"] == (1.0, 1.0)


@pytest.mark.parametrize(
    "params,match",
    [
        ({"level_range": (5.0, 1.0)}, r"low <= high, got \[5.0, 1.0\]"),
        ({"level": "gain", "level_range": (-1.0, 1.0)}, "linear gain range cannot be negative"),
        ({"level_range": (0.0, float("inf"))}, "must be finite"),
        ({"p": 1.5}, "less than or equal to 1"),
        ({"mode": "mono"}, "complementary"),
        ({"level": "snr"}, "snr_db"),
        ({"noise": {"kind": "folder"}}, "folder is required"),
    ],
)
def test_bad_noise_params(params, match):
    with pytest.raises(ValidationError, match=match):
        get_component("augmentation", "spatial_noise").Params.model_validate(params)


def test_a_missing_noise_folder_fails_at_build_naming_it(tmp_path):
    cls = get_component("augmentation", "background_noise")
    prm = cls.Params(noise={"kind": "folder", "folder": str(tmp_path / "ESC-50")})
    with pytest.raises(FileNotFoundError, match=r"ESC-50 does not exist"):
        cls(prm, sample_rate=16000, image_size=224)


def test_background_params_have_no_mode():
    with pytest.raises(ValidationError, match="Extra inputs are not permitted"):
        get_component("augmentation", "background_noise").Params(mode="complementary")


@pytest.mark.parametrize("name,shape", [("random_crop", (2, 2, 3, 16, 16)), ("color_jitter", (2, 2, 3, 16, 16)),
                                        ("spatial_noise", (2, 2, 800)), ("background_noise", (2, 2, 800))])
def test_forward_through_the_interface(name, shape):
    cls = get_component("augmentation", name)
    aug = cls(cls.Params(), sample_rate=16000, image_size=16)
    x = torch.rand(shape)
    assert aug(x, torch.Generator().manual_seed(0)).shape == x.shape
    assert aug(x).shape == x.shape  # no generator: torch's global one
