"""Loading pretrained weights from a local file the user gives: never from a hub.

``weights`` may name a file or a folder holding exactly one weights file (``.safetensors``, ``.pt``, ``.pth``,
``.bin``). safetensors files load as they are; the others go through ``torch.load(weights_only=True)``, which
refuses anything but tensors (a pickled checkpoint cannot run code), so TorchScript archives are refused too,
with the one-line conversion that turns them into a plain state dict.
"""

from __future__ import annotations

import contextlib
import contextvars
import logging
import zipfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import torch
from torch import nn

from ..errors import SoundactError

log = logging.getLogger(__name__)

WEIGHT_SUFFIXES = (".safetensors", ".pt", ".pth", ".bin")
MAX_KEYS_SHOWN = 5

# set while a policy is rebuilt from its own checkpoint: the checkpoint's weights replace any pretrained ones,
# so the pretrained file is neither read (it may not exist on this machine) nor reported as missing
_replaced = contextvars.ContextVar("soundact_pretrained_replaced", default=False)


class WeightsError(SoundactError, ValueError):
    pass


@contextlib.contextmanager
def pretrained_weights_replaced() -> Iterator[None]:
    """Within this block encoders skip their pretrained weights files: the caller loads every weight itself."""
    token = _replaced.set(True)
    try:
        yield
    finally:
        _replaced.reset(token)


def pretrained_weights_skipped() -> bool:
    return _replaced.get()


def warn_random(what: str) -> None:
    """The one visible line for a backbone that starts from random weights."""
    log.warning("%s is randomly initialised (no `weights` file in its params): it trains from scratch", what)


def keys_shown(keys) -> str:
    keys = sorted(keys)
    more = f" and {len(keys) - MAX_KEYS_SHOWN} more" if len(keys) > MAX_KEYS_SHOWN else ""
    return ", ".join(keys[:MAX_KEYS_SHOWN]) + more


def resolve_weights_file(path: str | Path) -> Path:
    """``path`` itself, or the one weights file inside the folder ``path``."""
    p = Path(path).expanduser()
    if p.is_dir():
        found = sorted(f for f in p.iterdir() if f.is_file() and f.suffix in WEIGHT_SUFFIXES)
        if not found:
            raise WeightsError(f"weights folder {str(p)!r} holds no weights file ({', '.join(WEIGHT_SUFFIXES)})")
        if len(found) > 1:
            raise WeightsError(
                f"weights folder {str(p)!r} holds {len(found)} weights files ({', '.join(f.name for f in found)}): "
                f"name one of them as `weights`"
            )
        log.info("weights folder %s: using %s", p, found[0].name)
        return found[0]
    if not p.is_file():
        raise WeightsError(f"weights file {str(p)!r} does not exist")
    return p


def _is_torchscript(p: Path) -> bool:
    if not zipfile.is_zipfile(p):
        return False
    with zipfile.ZipFile(p) as z:
        return any(n.endswith("/constants.pkl") for n in z.namelist())


def read_state_dict(path: str | Path) -> dict[str, torch.Tensor]:
    """The tensors of a weights file (or of the one file in a folder), checkpoint wrappers removed."""
    p = resolve_weights_file(path)
    if p.suffix != ".safetensors" and _is_torchscript(p):
        raise WeightsError(
            f"weights file {str(p)!r} is a TorchScript archive (as OpenAI's original CLIP files are); soundact reads "
            f"only plain tensors. Convert it once with: python -c \"import torch; from safetensors.torch import "
            f"save_file; save_file(torch.jit.load('{p.name}', map_location='cpu').state_dict(), "
            f"'{p.stem}.safetensors')\""
        )
    try:
        if p.suffix == ".safetensors":
            from safetensors.torch import load_file

            sd: Any = load_file(str(p))  # a state dict, or a wrapper of one (below)
        else:
            sd = torch.load(str(p), map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - safetensors and torch raise many kinds for a bad file
        raise WeightsError(f"cannot read weights file {str(p)!r}: {type(exc).__name__}: {exc}") from None
    for key in ("state_dict", "model", "module"):  # common checkpoint wrappers
        if isinstance(sd, dict) and key in sd and isinstance(sd[key], dict):
            sd = sd[key]
    if not isinstance(sd, dict):
        raise WeightsError(f"weights file {str(p)!r} holds a {type(sd).__name__}, not a state dict")
    not_tensors = [str(k) for k, v in sd.items() if not isinstance(v, torch.Tensor)]
    if not_tensors:
        raise WeightsError(f"weights file {str(p)!r} is not a state dict: non-tensor entries {keys_shown(not_tensors)}")
    if sd and all(k.startswith("module.") for k in sd):  # saved from a DistributedDataParallel wrapper
        sd = {k[len("module."):]: v for k, v in sd.items()}
    return sd


def load_state_checked(module: nn.Module, sd: dict[str, torch.Tensor], what: str, where: str | Path) -> None:
    """Load ``sd`` into ``module``: every key must match, shapes included, or a WeightsError names them."""
    own = module.state_dict()
    head = f"{what}: weights file {str(where)!r} does not fit the architecture"
    wrong = sorted(k for k in own.keys() & sd.keys() if own[k].shape != sd[k].shape)
    if wrong:
        shown = "; ".join(f"{k}: model {list(own[k].shape)}, file {list(sd[k].shape)}" for k in wrong[:MAX_KEYS_SHOWN])
        raise WeightsError(f"{head}: {len(wrong)} tensors have other shapes ({shown})")
    missing, unexpected = own.keys() - sd.keys(), sd.keys() - own.keys()
    if missing or unexpected:
        parts = []
        if missing:
            parts.append(f"{len(missing)} missing keys ({keys_shown(missing)})")
        if unexpected:
            parts.append(f"{len(unexpected)} unexpected keys ({keys_shown(unexpected)})")
        raise WeightsError(f"{head}: " + "; ".join(parts))
    module.load_state_dict(sd)


def load_weights(
    module: nn.Module,
    path: str | Path | None,
    what: str,
    convert: Callable[[dict, nn.Module], dict] | None = None,
) -> None:
    """Load ``path`` into ``module`` strictly, or say in one warning that it stays randomly initialised."""
    if pretrained_weights_skipped():
        log.debug("%s: pretrained weights not read, the caller's checkpoint replaces them", what)
        return
    if path is None:
        warn_random(what)
        return
    file = resolve_weights_file(path)
    sd = read_state_dict(file)
    if convert is not None:
        sd = convert(sd, module)
    load_state_checked(module, sd, what, file)
    log.info("%s: loaded weights from %s", what, file)
