"""Checkpoints: a trained policy is one safetensors file that carries its own resolved spec.

``model.safetensors`` holds the (EMA) weights, the normaliser included, and the resolved spec as metadata, so
``load_policy(path)`` needs nothing else. ``train_state.pt`` holds what resuming needs (raw weights, EMA,
optimizer, schedule, step, RNG) and is read with ``torch.load(weights_only=True)``: tensors and plain data only.
Both are written to a temporary file and renamed into place, so a kill at any moment leaves the previous
checkpoint intact, and both carry BLAKE2b digests of their tensors, compared on load: neither format checks its
bytes, and a changed byte inside a weight reads as another plausible number.
"""

from __future__ import annotations

import json
import operator
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save_file

from .devices import usable_device
from .errors import SoundactError
from .specs import PolicySpec, SpecError, dump_spec, resolve_spec

if TYPE_CHECKING:
    from .policy import SoundActPolicy  # imported at run time only where it is built (load_policy)

MODEL_FILE = "model.safetensors"
STATE_FILE = "train_state.pt"
FORMAT = "soundact-policy/1"


# metadata key of the weights' digests (JSON, tensor name -> hex): a flipped byte inside a weight reads as another
# plausible number, which no other check sees (safetensors keeps no checksum). Files written before it have none.
DIGEST_KEY = "weights_blake2b"


class CheckpointError(SoundactError, ValueError):
    """A checkpoint or training state that cannot be used; the message names the file and what is wrong."""


def weights_digests(tensors: dict[str, torch.Tensor]) -> dict[str, str]:
    """BLAKE2b (16 bytes) of each tensor: its dtype, shape and bytes."""
    import hashlib

    out = {}
    for name in sorted(tensors):
        h = hashlib.blake2b(digest_size=16)
        _hash_tensor(h, "", tensors[name])
        out[name] = h.hexdigest()
    return out


def _hash_tensor(h: Any, label: str, t: torch.Tensor) -> None:
    """Feed ``label``, the tensor's dtype, its shape and its bytes (any dtype, bf16 included) to ``h``."""
    t = t.detach().cpu().contiguous()
    h.update(f"{label}{t.dtype}|{list(t.shape)}|".encode())
    h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")


def _check_digests(tensors: dict[str, torch.Tensor], meta: dict[str, str], where: str) -> None:
    raw = meta.get(DIGEST_KEY)
    if raw is None:
        return
    try:
        want = json.loads(raw)
    except (json.JSONDecodeError, RecursionError):
        want = None
    if not isinstance(want, dict):
        raise CheckpointError(f"{where}: its {DIGEST_KEY} metadata is not a JSON object of digests")
    have = weights_digests({k: t for k, t in tensors.items() if k in want})
    changed = [k for k in have if have[k] != want[k]]
    if changed:
        shown = ", ".join(repr(k) for k in changed[:3]) + (" ..." if len(changed) > 3 else "")
        raise CheckpointError(
            f"{where}: {len(changed)} weight tensor(s) do not match the digests written with them ({shown}): "
            "their dtype, shape or bytes changed after the file was saved (a damaged or edited file). Use the "
            "run's train_state.pt or a copy; a policy changed on purpose is saved with "
            "soundact.checkpoint.save_policy, which writes new digests"
        )


def _temp_name(path: Path, pid: int | str) -> Path:
    return path.with_name(f".{path.name}.tmp-{pid}")


def _atomic(path: Path, write) -> None:
    tmp = _temp_name(path, os.getpid())
    try:
        write(tmp)
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def remove_stale_temps(run_dir: str | Path) -> list[Path]:
    """Delete the half-written checkpoint files a killed run left (its ``finally`` never ran); the files they
    were to replace are intact. Call it only where no other process is writing into ``run_dir``."""
    stale = [p for name in (STATE_FILE, MODEL_FILE) for p in Path(run_dir).glob(_temp_name(Path(name), "*").name)]
    for p in stale:
        p.unlink(missing_ok=True)
    return stale


def save_policy(path: str | Path, policy: SoundActPolicy, extra: dict[str, Any] | None = None) -> Path:
    """Write ``policy``'s weights and resolved spec to ``path`` (a .safetensors file) atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().cpu().contiguous() for k, v in policy.state_dict().items()}
    meta = {"format": FORMAT, "spec": dump_spec(policy.spec), "extra": json.dumps(extra or {}),
            DIGEST_KEY: json.dumps(weights_digests(tensors))}
    _atomic(path, lambda tmp: save_file(tensors, str(tmp), metadata=meta))
    return path


def read_policy_file(path: str | Path) -> tuple[PolicySpec, dict[str, torch.Tensor], dict[str, Any]]:
    """The embedded spec, the weights and the ``extra`` metadata of a policy checkpoint, each checked.

    Every way the file can be unusable (absent, truncated, not safetensors, no or broken embedded spec,
    NaN/Inf weights) is a :class:`CheckpointError` naming the file and what is wrong.
    """
    import yaml

    path = Path(path)
    if path.is_dir():
        path = path / MODEL_FILE
    where = f"checkpoint {str(path)!r}"
    if not path.is_file():
        raise CheckpointError(f"{where} does not exist")
    try:
        from safetensors import safe_open

        with safe_open(str(path), framework="pt") as fh:
            meta = fh.metadata() or {}
        tensors = load_file(str(path))
    except (SafetensorError, OSError, ValueError, RuntimeError) as exc:
        # a truncated file fails here too: its header promises more bytes than there are
        raise CheckpointError(f"{where} is not a readable safetensors file (truncated or corrupt?): {exc}") from None
    if meta.get("format") != FORMAT or "spec" not in meta:
        raise CheckpointError(f"{where} is not a soundact policy (no embedded spec)")
    try:
        data = yaml.safe_load(meta["spec"])
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise CheckpointError(
            f"{where}: its embedded spec is not valid YAML{at}: {getattr(exc, 'problem', None) or exc}"
        ) from None
    except (ValueError, TypeError, OverflowError, RecursionError) as exc:  # a bad explicit scalar, deep nesting
        raise CheckpointError(f"{where}: its embedded spec is not valid YAML: {type(exc).__name__}: {exc}") from None
    try:
        spec = resolve_spec(data, f"{path} (embedded spec)")
    except SpecError as exc:
        raise CheckpointError(f"{where}: its embedded spec is not a valid spec here:\n{exc}") from None
    _check_finite(tensors, where)
    _check_normaliser_ranges(tensors, where)
    _check_digests(tensors, meta, where)
    try:
        extra = json.loads(meta.get("extra", "{}"))
    except (json.JSONDecodeError, RecursionError) as exc:  # RecursionError: nested deeper than json can read
        raise CheckpointError(f"{where}: its 'extra' metadata is not valid JSON: {exc}") from None
    if not isinstance(extra, dict):
        raise CheckpointError(f"{where}: its 'extra' metadata must be a JSON object, got {type(extra).__name__}")
    return spec, tensors, extra


def _check_finite(tensors: dict[str, torch.Tensor], where: str) -> None:
    """NaN/Inf weights would load silently and send NaN actions to an arm: refuse them here."""
    bad = [k for k, t in tensors.items() if t.is_floating_point() and not bool(torch.isfinite(t).all())]
    if bad:
        k = bad[0]
        t = tensors[k]
        n_nan, n_inf = int(torch.isnan(t).sum()), int(torch.isinf(t).sum())
        raise CheckpointError(
            f"{where}: {len(bad)} weight tensor(s) hold non-finite values (e.g. {k!r}: {n_nan} NaN, {n_inf} Inf "
            f"of {t.numel()}); the training that wrote it diverged or the file is damaged"
        )


def _check_normaliser_ranges(tensors: dict[str, torch.Tensor], where: str) -> None:
    """The normaliser's ranges bound every action the policy sends (the runners refuse actions far outside them):
    a range that is inverted or beyond any physical unit would make that bound meaningless, so refuse it here."""
    from .data.checks import VALUE_LIMIT

    for name, lo in tensors.items():
        if not (name.startswith("normalizer.") and name.endswith("_min")):
            continue
        hi = tensors.get(name[: -len("_min")] + "_max")
        if hi is None or hi.shape != lo.shape:
            continue  # the strict load names what is missing
        if bool((lo.abs() > VALUE_LIMIT).any() or (hi.abs() > VALUE_LIMIT).any()):
            raise CheckpointError(
                f"{where}: normaliser range {name[len('normalizer.'):-len('_min')]!r} reaches "
                f"{max(float(lo.abs().max()), float(hi.abs().max())):.3g}, beyond +-{VALUE_LIMIT:g} of any unit "
                "a dataset may hold: the file is damaged or was edited"
            )
        if bool((lo > hi).any()):
            d = int(torch.nonzero(lo > hi)[0, 0])
            raise CheckpointError(f"{where}: normaliser range {name[len('normalizer.'):-len('_min')]!r} is inverted in dimension {d} "
                                  f"(min {float(lo[d]):.6g} > max {float(hi[d]):.6g})")


def load_policy(path: str | Path, device: str | torch.device = "cpu"):
    """Rebuild a policy from a checkpoint file (or a run folder holding ``model.safetensors``)."""
    from .accel import prepare_for_inference
    from .encoders.weights import pretrained_weights_replaced
    from .policy import SoundActPolicy

    device = usable_device(str(device))  # a device this process cannot use: said before anything is built
    spec, tensors, _ = read_policy_file(path)
    with pretrained_weights_replaced():  # the checkpoint holds every weight: its spec's CLIP file is not needed
        policy = SoundActPolicy(spec)
    load_state_strict(policy, tensors, str(path))
    policy = policy.to(device).eval()
    prepare_for_inference(policy, device)  # on a CPU, channels-last ResNets where they are faster
    return policy


def load_state_strict(policy: torch.nn.Module, tensors: dict[str, torch.Tensor], where: str) -> None:
    """Load weights, explaining any mismatch between the checkpoint and the model its spec builds."""
    own = policy.state_dict()
    missing = sorted(set(own) - set(tensors))
    unexpected = sorted(set(tensors) - set(own))
    wrong = sorted(k for k in set(own) & set(tensors) if own[k].shape != tensors[k].shape)
    # load_state_dict casts silently: integers or flags read into a float weight would load as garbage
    kinds = sorted(k for k in set(own) & set(tensors) if _kind(own[k]) != _kind(tensors[k]))
    if missing or unexpected or wrong or kinds:
        parts = []
        if missing:
            parts.append(f"{len(missing)} weights missing (e.g. {missing[:3]})")
        if unexpected:
            parts.append(f"{len(unexpected)} unexpected weights (e.g. {unexpected[:3]})")
        if wrong:
            k = wrong[0]
            parts.append(f"{len(wrong)} with other shapes (e.g. {k}: model {list(own[k].shape)}, "
                         f"checkpoint {list(tensors[k].shape)})")
        if kinds:
            k = kinds[0]
            parts.append(f"{len(kinds)} of another kind of dtype (e.g. {k}: model {own[k].dtype}, checkpoint "
                         f"{tensors[k].dtype})")
        raise CheckpointError(f"checkpoint {where} does not match the model its spec builds: " + "; ".join(parts))
    policy.load_state_dict(tensors)


def _kind(t: torch.Tensor) -> str:
    return "bool" if t.dtype == torch.bool else "complex" if t.is_complex() else "float" if t.is_floating_point() else "int"


STATE_DIGEST_KEY = "tensors_blake2b"  # the training state's digest of every tensor in it (train_state.pt has no checksum)


def _state_digest(state: Any) -> str:
    """BLAKE2b (16 bytes) of every tensor in a nested state, with its path, in the state's own order (which
    ``torch.save`` / ``torch.load`` keep)."""
    import hashlib

    h = hashlib.blake2b(digest_size=16)
    stack: list[tuple[str, Any]] = [("", state)]
    while stack:
        where, x = stack.pop()
        if isinstance(x, dict):
            stack.extend((f"{where}.{k}", v) for k, v in reversed(list(x.items())) if k != STATE_DIGEST_KEY)
        elif isinstance(x, (list, tuple)):
            stack.extend((f"{where}.{i}", v) for i, v in reversed(list(enumerate(x))))
        elif isinstance(x, torch.Tensor):
            _hash_tensor(h, f"{where}|", x)
    return h.hexdigest()


def save_train_state(path: str | Path, state: dict[str, Any]) -> None:
    path = Path(path)
    state = {**state, STATE_DIGEST_KEY: _state_digest(state)}
    _atomic(path, lambda tmp: torch.save(state, tmp))


def load_train_state(path: str | Path) -> dict[str, Any]:
    """Read ``train_state.pt`` (tensors and plain data only); a missing, truncated or foreign file is a
    :class:`CheckpointError` naming it."""
    path = Path(path)
    where = f"training state {str(path)!r}"
    if not path.is_file():
        raise CheckpointError(f"{where} does not exist")
    try:
        state = torch.load(str(path), map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - torch raises many kinds here (RuntimeError, EOFError, pickle errors)
        raise CheckpointError(
            f"{where} cannot be read (truncated or corrupt? delete it to restart the run, or train into a new "
            f"--out): {type(exc).__name__}: {exc}"
        ) from None
    if not isinstance(state, dict):
        raise CheckpointError(f"{where} is not a soundact training state: a {type(state).__name__}, not a dict")
    missing = [k for k in ("spec", "step", "model") if k not in state]
    if missing:
        raise CheckpointError(f"{where} is not a soundact training state: no {', '.join(missing)}")
    want = state.pop(STATE_DIGEST_KEY, None)  # (a state from before the digest has none: not compared)
    if want is not None and want != _state_digest(state):
        raise CheckpointError(
            f"{where}: its tensors do not match the digest written with them ({STATE_DIGEST_KEY}): a changed byte "
            "inside a weight or the optimizer's state reads as another plausible number, and resuming from it would "
            "not continue the run. Restore it from a copy, or train into a new --out (--overwrite starts afresh there)"
        )
    step = state["step"]
    try:
        ok = not isinstance(step, bool) and operator.index(step) >= 0
    except TypeError:
        ok = False
    if not ok:
        raise CheckpointError(f"{where}: step must be an int >= 0, got {step!r}")
    model = state["model"]
    if isinstance(model, dict):
        _check_finite({k: v for k, v in model.items() if isinstance(v, torch.Tensor)}, where)
    shadow = state.get("ema", {}).get("shadow_params", []) if isinstance(state.get("ema"), dict) else []
    _check_finite({f"ema.shadow_params.{i}": v for i, v in enumerate(shadow) if isinstance(v, torch.Tensor)}, where)
    return state


