"""The paper's vision encoder: a CLIP ViT-B/16, one [CLS] token (768) per frame.

Two backends build the same architecture. ``timm`` (default): ``vit_base_patch16_clip_224``; a local weights
file may be a timm checkpoint or an OpenAI / open_clip CLIP checkpoint, which timm's converter maps onto the
model. ``open_clip`` (extra ``soundact[clip]``): ``ViT-B-16``'s visual tower, loading an open_clip checkpoint
file. Without a file the model is randomly initialised and a log line says so. Nothing is downloaded.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Literal

import timm
from pydantic import Field
from timm.models.vision_transformer import checkpoint_filter_fn
from torch import nn

from ...specs import ComponentParams
from ..weights import WeightsError, load_weights
from .base import VisionEncoder
from .frames import CLIP_MEAN, CLIP_STD, normalise, per_frame

log = logging.getLogger(__name__)
DEFAULT_ARCHITECTURE = {"timm": "vit_base_patch16_clip_224", "open_clip": "ViT-B-16"}


class ClipViTParams(ComponentParams):
    backend: Literal["timm", "open_clip"] = Field("timm", description="library that builds the ViT")
    architecture: str | None = Field(None, description="model name in the backend; None: its ViT-B/16 CLIP")
    weights: str | None = Field(None, description="local weights file (.safetensors, .pt/.bin); None = random")
    freeze: bool = Field(False, description="keep the backbone fixed (only the projection trains)")


def _timm_vit(name: str, image_size: int, weights: str | None) -> nn.Module:
    try:
        vit = timm.create_model(name, pretrained=False, num_classes=0, img_size=image_size, global_pool="token")
    except RuntimeError as exc:
        raise ValueError(f"vision_encoder.params.architecture: timm cannot build {name!r}: {exc}") from None
    load_weights(vit, weights, "clip_vit", convert=checkpoint_filter_fn)
    return vit


def _open_clip_vit(name: str, image_size: int, weights: str | None) -> nn.Module:
    try:
        import open_clip
    except ImportError:
        raise ValueError("vision_encoder.params.backend is 'open_clip' but open_clip is not installed "
                         "(pip install 'soundact[clip]')") from None
    if weights is not None and not Path(weights).expanduser().is_file():
        raise WeightsError(f"weights file {weights!r} does not exist")
    if name not in open_clip.list_models():
        raise ValueError(f"vision_encoder.params.architecture: open_clip has no model {name!r}")
    model = open_clip.create_model(name, pretrained=weights, force_image_size=image_size, weights_only=True)
    if weights is None:
        log.info("clip_vit: no weights file given, randomly initialised")
    visual = model.visual
    visual.proj = None  # the [CLS] token itself (768), not CLIP's joint-embedding projection
    visual.num_features = visual.transformer.width
    return visual


class ClipViTEncoder(VisionEncoder):
    """CLIP ViT-B/16 [CLS] token per frame (timm or open_clip), projected to the policy width if needed."""

    Params = ClipViTParams

    def __init__(self, params: ClipViTParams, **context):
        super().__init__(params, **context)
        name = params.architecture or DEFAULT_ARCHITECTURE[params.backend]
        build = _timm_vit if params.backend == "timm" else _open_clip_vit
        self.vit = build(name, self.image_size, params.weights)
        if params.freeze:
            self.vit.requires_grad_(False)
        width = self.vit.num_features
        self.project = nn.Identity() if width == self.out_dim else nn.Linear(width, self.out_dim)

    def forward(self, images):
        return per_frame(lambda x: self.project(self.vit(normalise(x, CLIP_MEAN, CLIP_STD))), images)
