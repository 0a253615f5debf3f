"""Which torch device a process can use: one check for training, evaluation, running a policy and the bench.

A name this process cannot use is a :class:`DeviceError` that says why (not a device name, a torch built without
CUDA, no visible GPU, an index past the visible ones), raised before anything is loaded onto it.
"""

from __future__ import annotations

import os

import torch

from .errors import TrainingError


class DeviceError(TrainingError):
    """A device this process cannot use (a TrainingError, as training's device errors were before)."""


def usable_device(name: str | None, local_rank: int = 0, distributed: bool = False) -> torch.device:
    """The device ``name`` names, checked: ``cuda`` with no index under torchrun becomes this process's own GPU
    (``cuda:LOCAL_RANK``); None is this process's GPU where CUDA is available, else the CPU."""
    if name is None:
        name = "cuda" if torch.cuda.is_available() else "cpu"
    try:
        dev = torch.device(name)
    except (RuntimeError, TypeError) as exc:
        raise DeviceError(f"--device {name!r} is not a device name (expected cpu, cuda or cuda:N)") from exc
    if dev.type != "cuda":
        return dev  # cpu, or another backend torch names (mps, ...): torch says at first use if it is missing
    if torch.version.cuda is None:
        raise DeviceError(f"--device {name}: this torch ({torch.__version__}) was built without CUDA; install a "
                          "CUDA build of torch")
    if not torch.cuda.is_available():
        hidden = os.environ.get("CUDA_VISIBLE_DEVICES")
        raise DeviceError(f"--device {name}: this torch ({torch.__version__}) sees no CUDA device"
                          + (f" (CUDA_VISIBLE_DEVICES={hidden!r} hides them)" if hidden is not None else
                             " (no GPU, or no driver that this torch can use)"))
    count = torch.cuda.device_count()
    if dev.index is None:
        # one GPU visible per process (a scheduler's CUDA_VISIBLE_DEVICES): that one, whatever the local rank
        index = (local_rank if count > 1 else 0) if distributed else torch.cuda.current_device()
        dev = torch.device("cuda", index)
    if dev.index is not None and dev.index >= count:
        raise DeviceError(f"--device {dev}: this process sees {count} CUDA device(s) (cuda:0 .. cuda:{count - 1})"
                          + (f"; LOCAL_RANK is {local_rank}" if distributed else ""))
    return dev
