"""The paper's vision encoder: a CLIP ViT-B/16, one [CLS] token (768) per frame.

Two backends build the same architecture: ``timm`` (default, ``vit_base_patch16_clip_224``) and ``open_clip``
(extra ``soundact[clip]``, ``ViT-B-16``'s visual tower). Either loads a local weights file in any of the three
layouts CLIP weights come in:

- OpenAI's: ``visual.*`` plus the text tower, and the entries ``input_resolution``, ``context_length``,
  ``vocab_size`` that OpenAI's own files carry (``torch.jit.load(f).state_dict()`` of their TorchScript file);
- open_clip's: the same names without those three entries (or the visual tower alone, unprefixed);
- timm's: ``cls_token``, ``blocks.N.*``, ``head.*``.

Only the image tower is kept: CLIP's joint-embedding projection (``visual.proj`` / timm's ``head``) is dropped on
purpose, since the policy uses the [CLS] token itself, and the text tower is never built; an INFO line lists what
was dropped. Anything else missing or unexpected is an error. OpenAI trained CLIP with QuickGELU; its own files
are recognised by the three entries above and refused unless the spec asks for QuickGELU (``quick_gelu: true`` or
a ``quickgelu`` architecture), so a policy's architecture never depends on what file happens to be present. Files
that timm or open_clip re-saved from OpenAI's weights carry no such mark: set ``quick_gelu: true`` for those too.
Without a file the model is randomly initialised and a warning says so. Nothing is downloaded.
"""

from __future__ import annotations

import contextlib
import logging
import re
from pathlib import Path
from typing import Any, cast

import timm
import torch
from timm.layers import resample_abs_pos_embed
from timm.models.vision_transformer import VisionTransformer, checkpoint_filter_fn
from torch import nn

from ..weights import (
    WeightsError,
    keys_shown,
    load_state_checked,
    pretrained_weights_skipped,
    read_state_dict,
    resolve_weights_file,
    warn_random,
)
from .base import VisionEncoder
from .frames import CLIP_MEAN, CLIP_STD, normalise, per_frame
from .params import ClipViTParams

log = logging.getLogger(__name__)
DEFAULT_ARCHITECTURE = {"timm": "vit_base_patch16_clip_224", "open_clip": "ViT-B-16"}
OPENAI_MARKERS = ("input_resolution", "context_length", "vocab_size")  # only in OpenAI's own checkpoints
WHAT = "clip_vit"


# --- reading a checkpoint into one of two namings: open_clip's visual tower ("clip") or timm's ViT ("timm") ---


def _visual_tower(sd: dict[str, torch.Tensor], file: Path) -> tuple[str, dict[str, torch.Tensor], str]:
    """(naming, image-tower tensors, layout label), the projection and any text tower left out and logged."""
    dropped: list[str] = []
    if "visual.class_embedding" in sd:  # a whole CLIP model, OpenAI's or open_clip's
        label = "OpenAI" if any(k in sd for k in OPENAI_MARKERS) else "open_clip"
        tower = {k[len("visual."):]: v for k, v in sd.items() if k.startswith("visual.")}
        text = [k for k in sd if not k.startswith("visual.") and k not in OPENAI_MARKERS]
        if text:
            dropped.append(f"the text tower and logit scale ({len(text)} keys: {keys_shown(text)})")
        markers = [k for k in OPENAI_MARKERS if k in sd]
        if markers:
            dropped.append(f"OpenAI's size entries ({', '.join(markers)})")
        naming = "clip"
    elif "class_embedding" in sd and "conv1.weight" in sd:  # open_clip's visual tower saved alone
        label, tower, naming = "open_clip (image tower)", dict(sd), "clip"
    elif "cls_token" in sd and "patch_embed.proj.weight" in sd:
        label, tower, naming = "timm", dict(sd), "timm"
    else:
        raise WeightsError(
            f"{WHAT}: weights file {str(file)!r} is not a CLIP ViT in OpenAI, open_clip or timm layout (expected "
            f"visual.class_embedding, class_embedding + conv1.weight, or cls_token + patch_embed.proj.weight); "
            f"its keys: {keys_shown(sd)}"
        )
    projection = ["proj"] if naming == "clip" else ["head.weight", "head.bias"]
    gone = [k for k in projection if tower.pop(k, None) is not None]
    if gone:
        prefix = "visual." if label in ("OpenAI", "open_clip") else ""
        dropped.insert(0, f"the joint-embedding projection ({', '.join(prefix + k for k in gone)})")
    if dropped:
        log.info("%s: %s-layout weights %s: dropped %s; the [CLS] token is used", WHAT, label, file.name,
                 " and ".join(dropped))
    return naming, tower, label


_TIMM_TO_CLIP = [  # timm ViT names -> open_clip visual-tower names (the inverse of timm's own CLIP converter)
    (r"^patch_embed\.proj\.", "conv1."),
    (r"^norm_pre\.", "ln_pre."),
    (r"^norm\.", "ln_post."),
    (r"^blocks\.(\d+)\.norm1\.", r"transformer.resblocks.\1.ln_1."),
    (r"^blocks\.(\d+)\.norm2\.", r"transformer.resblocks.\1.ln_2."),
    (r"^blocks\.(\d+)\.attn\.qkv\.(weight|bias)$", r"transformer.resblocks.\1.attn.in_proj_\2"),
    (r"^blocks\.(\d+)\.attn\.proj\.", r"transformer.resblocks.\1.attn.out_proj."),
    (r"^blocks\.(\d+)\.mlp\.fc1\.", r"transformer.resblocks.\1.mlp.c_fc."),
    (r"^blocks\.(\d+)\.mlp\.fc2\.", r"transformer.resblocks.\1.mlp.c_proj."),
]


def _timm_to_clip(tower: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    out = {}
    for k, v in tower.items():
        if k == "cls_token":
            k, v = "class_embedding", v.reshape(-1)
        elif k == "pos_embed":
            k, v = "positional_embedding", v.reshape(v.shape[-2], v.shape[-1])
        else:
            for pattern, repl in _TIMM_TO_CLIP:
                k = re.sub(pattern, repl, k)
        out[k] = v  # a name that maps to nothing stays, and the strict load reports it
    return out


# --- the two backends ---


def _check_activation(label: str, quick: bool, name: str, file: Path) -> None:
    if label == "OpenAI" and not quick:
        raise WeightsError(
            f"{WHAT}: weights file {str(file)!r} is OpenAI's CLIP checkpoint, trained with QuickGELU, but the encoder "
            f"is built with GELU ({name!r}); set vision_encoder.params.quick_gelu: true so they match"
        )
    if quick:
        log.info("%s: QuickGELU activations (%s-layout weights)", WHAT, label)
    else:  # re-saved OpenAI weights carry no mark, so say what would be wrong
        log.info("%s: GELU activations (%s-layout weights; if these are OpenAI's CLIP weights, set quick_gelu: true)",
                 WHAT, label)


def _timm_vit(name: str, image_size: int, quick: bool, weights: str | None) -> nn.Module:
    extra: dict[str, Any] = {"act_layer": "quick_gelu"} if quick else {}  # what timm's *_clip_quickgelu_* models set
    try:
        vit = timm.create_model(
            name, pretrained=False, num_classes=0, img_size=image_size, global_pool="token", **extra
        )
    except (RuntimeError, TypeError) as exc:
        raise ValueError(f"vision_encoder.params.architecture: timm cannot build {name!r}: {exc}") from None
    if weights is not None:
        file = resolve_weights_file(weights)
        naming, tower, label = _visual_tower(read_state_dict(file), file)
        _check_activation(label, quick, name, file)
        if naming == "clip":  # timm's converter, which expects the whole model's "visual." names
            tower = {f"visual.{k}": v for k, v in tower.items()}
        # also resamples the position embeddings to this image size
        tower = checkpoint_filter_fn(tower, cast(VisionTransformer, vit))
        load_state_checked(vit, tower, WHAT, file)
        log.info("%s: loaded weights from %s", WHAT, file)
    return vit


@contextlib.contextmanager
def _quiet_open_clip_notice():
    """open_clip warns "initialized randomly" for every model it builds without its own weights; soundact
    loads them itself afterwards (or says so in its own warning), so that notice would only mislead."""

    class Drop(logging.Filter):
        def filter(self, record):
            return "initialized randomly" not in record.getMessage()

    logger, f = logging.getLogger("open_clip.factory"), Drop()
    logger.addFilter(f)
    try:
        yield
    finally:
        logger.removeFilter(f)


def _open_clip_vit(name: str, image_size: int, quick: bool, weights: str | None) -> nn.Module:
    try:
        import open_clip
    except ImportError:
        raise ValueError("vision_encoder.params.backend is 'open_clip' but open_clip is not installed "
                         "(pip install 'soundact[clip]')") from None
    if name not in open_clip.list_models():
        raise ValueError(f"vision_encoder.params.architecture: open_clip has no model {name!r}")
    file = None
    if weights is not None:  # read before building, so a bad file fails fast
        file = resolve_weights_file(weights)
        naming, tower, label = _visual_tower(read_state_dict(file), file)
        _check_activation(label, quick, name, file)
    with _quiet_open_clip_notice():
        model = open_clip.create_model(name, pretrained=None, force_image_size=image_size, force_quick_gelu=quick)
    visual = model.visual
    visual.proj = None  # the [CLS] token itself (768), not CLIP's joint-embedding projection
    visual.num_features = visual.transformer.width
    if file is not None:
        if naming == "timm":
            tower = _timm_to_clip(tower)
        pos = tower.get("positional_embedding")
        own = visual.positional_embedding
        if pos is not None and pos.ndim == 2 and pos.shape[-1] == own.shape[-1] and pos.shape[0] != own.shape[0]:
            grid = visual.grid_size if isinstance(visual.grid_size, tuple) else (visual.grid_size,) * 2
            tower["positional_embedding"] = resample_abs_pos_embed(
                pos[None], new_size=list(grid), num_prefix_tokens=1
            )[0].to(pos.dtype)
        load_state_checked(visual, tower, WHAT, file)
        log.info("%s: loaded weights from %s", WHAT, file)
    return visual


class ClipViTEncoder(VisionEncoder):
    """CLIP ViT-B/16 [CLS] token per frame (timm or open_clip; OpenAI, open_clip or timm weights, projection dropped)."""

    Params = ClipViTParams

    def __init__(self, params: ClipViTParams, **context):
        super().__init__(params, **context)
        name = params.architecture or DEFAULT_ARCHITECTURE[params.backend]
        quick = params.quick_gelu or "quickgelu" in name.lower()
        weights = params.weights
        if pretrained_weights_skipped():  # rebuilt from a policy checkpoint, whose weights replace these
            if weights is not None:
                log.debug("%s: pretrained weights %s not read, the caller's checkpoint replaces them", WHAT, weights)
            weights = None
        elif weights is None:
            warn_random(WHAT)
        build = _timm_vit if params.backend == "timm" else _open_clip_vit
        self.vit = build(name, self.image_size, quick, weights)
        if params.freeze:
            self.vit.requires_grad_(False)
        width = cast(int, self.vit.num_features)  # timm's and open_clip's towers both set it
        self.project = nn.Identity() if width == self.out_dim else nn.Linear(width, self.out_dim)

    def forward(self, images):
        return per_frame(lambda x: self.project(self.vit(normalise(x, CLIP_MEAN, CLIP_STD))), images)
