"""Loading pretrained weights from a local file the user gives: never from a hub.

safetensors files load as they are; other files go through ``torch.load(weights_only=True)``, which refuses
anything but tensors (a pickled checkpoint cannot run code).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Callable

import torch
from torch import nn

from ..errors import SoundactError

log = logging.getLogger(__name__)


class WeightsError(SoundactError, ValueError):
    pass


def read_state_dict(path: str | Path) -> dict[str, torch.Tensor]:
    p = Path(path).expanduser()
    if not p.is_file():
        raise WeightsError(f"weights file {str(p)!r} does not exist")
    try:
        if p.suffix == ".safetensors":
            from safetensors.torch import load_file

            sd = load_file(str(p))
        else:
            sd = torch.load(str(p), map_location="cpu", weights_only=True)
    except Exception as exc:
        raise WeightsError(f"cannot read weights file {str(p)!r}: {type(exc).__name__}: {exc}") from None
    for key in ("state_dict", "model", "module"):  # common checkpoint wrappers
        if isinstance(sd, dict) and key in sd and isinstance(sd[key], dict):
            sd = sd[key]
    if not isinstance(sd, dict):
        raise WeightsError(f"weights file {str(p)!r} holds a {type(sd).__name__}, not a state dict")
    return sd


def load_weights(
    module: nn.Module,
    path: str | Path | None,
    what: str,
    convert: Callable[[dict, nn.Module], dict] | None = None,
    strict: bool = True,
) -> None:
    """Load ``path`` into ``module``, or log that it stays randomly initialised."""
    if path is None:
        log.info("%s: no weights file given, randomly initialised", what)
        return
    sd = read_state_dict(path)
    if convert is not None:
        sd = convert(sd, module)
    own = module.state_dict()
    wrong = [k for k in own.keys() & sd.keys() if own[k].shape != sd[k].shape]
    if wrong:
        k = sorted(wrong)[0]
        raise WeightsError(
            f"{what}: weights file {str(path)!r} does not fit the architecture: {len(wrong)} tensors have other "
            f"shapes (e.g. {k}: model {list(own[k].shape)}, file {list(sd[k].shape)})"
        )
    result = module.load_state_dict(sd, strict=False)
    if strict and (result.missing_keys or result.unexpected_keys):
        raise WeightsError(
            f"{what}: weights file {str(path)!r} does not fit the architecture: "
            f"{len(result.missing_keys)} missing keys (e.g. {result.missing_keys[:3]}), "
            f"{len(result.unexpected_keys)} unexpected keys (e.g. {result.unexpected_keys[:3]})"
        )
    log.info("%s: loaded weights from %s", what, path)
