"""Checkpoints: a trained tiny policy's ``model.safetensors`` damaged once (a byte anywhere, truncation, the
header's JSON, the embedded spec, the normaliser, a tensor added, dropped, renamed or reshaped, NaN), read through
``load_policy``, ``soundact eval`` and ``soundact run``; plus files that are not checkpoints at all."""

from __future__ import annotations

import pickle
import shutil
import struct
from collections.abc import Callable
from pathlib import Path

import numpy as np

from fuzz.fuzz_common import join_safetensors as _join
from fuzz.fuzz_common import split_safetensors as _split

from .harness import Case, cli
from .runs import TrainedRun
from .stores import Pristine


def _tensor_names(header: dict) -> list[str]:
    return sorted(k for k in header if k != "__metadata__")


def _damage(rng: np.random.Generator, good: bytes, kind: str) -> tuple[bytes, str, tuple[str, ...]]:
    header, body = _split(good)
    names = _tensor_names(header)
    meta = header["__metadata__"]
    if kind == "byte in a weight":
        name = names[int(rng.integers(0, len(names)))]
        lo, hi = header[name]["data_offsets"]
        at = int(rng.integers(lo, hi))
        b = bytearray(body)
        b[at] ^= int(rng.integers(1, 256))
        return _join(header, bytes(b)), f"a byte of {name} flipped", ()
    if kind == "truncated":
        cut = int(rng.integers(1, len(good) - 1))
        return good[:cut], f"truncated at {cut} of {len(good)} bytes", ("model.safetensors",)
    if kind == "header length":
        n = int(rng.choice([0, 7, len(good) * 3, 2**62]))
        return struct.pack("<Q", n) + good[8:], f"header length field {n}", ("model.safetensors",)
    if kind == "offsets":
        name = names[int(rng.integers(0, len(names)))]
        lo, hi = header[name]["data_offsets"]
        header[name]["data_offsets"] = [lo, hi + int(rng.choice([4, 8, -4]))]
        return _join(header, body), f"{name}'s data offsets moved", ("model.safetensors",)
    if kind == "dtype":
        name = names[int(rng.integers(0, len(names)))]
        header[name]["dtype"] = str(rng.choice(["I32", "F16", "BF16", "U8", "F64", "BOOL"]))
        return _join(header, body), f"{name} relabelled {header[name]['dtype']}", ()
    if kind == "shape":
        name = names[int(rng.integers(0, len(names)))]
        shape = header[name]["shape"]
        header[name]["shape"] = list(reversed(shape)) if len(shape) > 1 and shape[0] != shape[-1] else shape + [1]
        return _join(header, body), f"{name} reshaped to {header[name]['shape']}", (name,)
    if kind == "tensor dropped":
        name = names[int(rng.integers(0, len(names)))]
        del header[name]
        return _join(header, body), f"{name} dropped (a hole in the data: the file is corrupt)", ()
    if kind == "tensor renamed":
        name = names[int(rng.integers(0, len(names)))]
        header[name + "_x"] = header.pop(name)
        return _join(header, body), f"{name} renamed", (name,)
    if kind == "spec":
        spec = meta["spec"]
        how = str(rng.choice(["garbage", "unknown component", "bad param", "empty", "deep"]))
        meta["spec"] = {"garbage": "head: [1,\n", "unknown component": spec.replace("diffusion_unet", "no_such_head"),
                        "bad param": spec.replace("horizon: 16", "horizon: -16"), "empty": "",
                        "deep": "a: " + "[" * 400 + "]" * 400}[how]
        return _join(header, body), f"embedded spec: {how}", ("spec",)
    if kind == "format":
        meta["format"] = str(rng.choice(["soundact-policy/9", "", "lerobot"]))
        return _join(header, body), f"metadata format {meta['format']!r}", ("soundact policy",)
    if kind == "extra":
        meta["extra"] = str(rng.choice(["{", "[1, 2]", "null", "[" * 5000]))
        return _join(header, body), f"extra metadata {meta['extra'][:10]!r}", ("extra",)
    if kind == "digests":
        meta["weights_blake2b"] = str(rng.choice(["{", "[]", "3"]))
        return _join(header, body), f"digest metadata {meta['weights_blake2b']!r}", ("weights_blake2b",)
    if kind == "normaliser":
        import torch
        from safetensors.torch import load, save

        tensors = load(good)
        keys = [k for k in tensors if k.startswith("normalizer.") and k.endswith(("_min", "_max"))]
        key = keys[int(rng.integers(0, len(keys)))]
        how = str(rng.choice(["scaled", "inverted"]))
        if how == "scaled":
            tensors[key] = tensors[key] * 1e20
        else:
            other = key[:-4] + ("_max" if key.endswith("_min") else "_min")
            tensors[key], tensors[other] = tensors[other].clone(), tensors[key].clone()
        tensors = {k: v.contiguous() for k, v in tensors.items()}
        raw = save(tensors, metadata={k: v for k, v in meta.items() if k != "weights_blake2b"})
        del torch
        return raw, f"normaliser {key} {how} (digests left out, as an editor would)", ("normaliser",)
    if kind == "nan":
        from safetensors.torch import load, save

        tensors = load(good)
        floats = [k for k, v in tensors.items() if v.is_floating_point() and v.numel()]
        key = floats[int(rng.integers(0, len(floats)))]
        tensors[key].view(-1)[int(rng.integers(0, tensors[key].numel()))] = float(rng.choice([np.nan, np.inf]))
        raw = save(tensors, metadata={k: v for k, v in meta.items() if k != "weights_blake2b"})
        return raw, f"a non-finite value in {key}", ("non-finite",)
    raise KeyError(kind)


KINDS = ["byte in a weight", "truncated", "header length", "offsets", "dtype", "shape", "tensor dropped",
         "tensor renamed", "spec", "format", "extra", "digests", "normaliser", "nan"]


def _load(path: Path) -> Callable[[], object]:
    def call():
        from soundact.checkpoint import load_policy

        return load_policy(path)

    return call


def _cli(*argv) -> Callable[[], object]:
    return lambda: cli(*argv)


def cases(rng: np.random.Generator, pristine: Pristine, new_dir: Callable[[], Path], count: int) -> list[Case]:
    out: list[Case] = []
    trained = TrainedRun(pristine, new_dir())
    sim_rig = new_dir() / "sim.yaml"
    sim_rig.write_text("kind: sim\nsim: {episodes: 1, max_steps: 4}\n")
    good_path = lambda: trained.finished() / "model.safetensors"  # noqa: E731
    n = max(count - 10, len(KINDS))
    for i in range(n):
        kind = KINDS[i % len(KINDS)]
        raw, what, names = _damage(rng, good_path().read_bytes(), kind)
        folder = new_dir()
        path = folder / "model.safetensors"
        path.write_bytes(raw)
        route = ["api", "eval", "api", "run"][i % 4]
        names = names + ("model.safetensors",)
        if route == "api":
            call = _load(path)
        elif route == "eval":
            call = _cli("eval", path, "--episodes", "1", "--device", "cpu", "--out", folder / "eval")
        else:
            call = _cli("run", path, "--rig", sim_rig, "--device", "cpu")
        out.append(Case("checkpoints", f"{what} via {route}", call, names, watch=(path,)))
    # files that are not checkpoints
    folder = new_dir()
    evil = folder / "model.safetensors"
    evil.write_bytes(pickle.dumps({"a": 1}))
    out.append(Case("checkpoints", "a pickle named model.safetensors", _load(evil), ("model.safetensors",),
                    watch=(evil,)))
    folder = new_dir()
    empty = folder / "model.safetensors"
    empty.write_bytes(b"")
    out.append(Case("checkpoints", "an empty file", _load(empty), ("model.safetensors",)))
    folder = new_dir()
    out.append(Case("checkpoints", "a run folder without its model", _load(folder), ("model.safetensors",)))
    folder = new_dir()
    lone_state = folder / "run"
    shutil.copytree(trained.finished(), lone_state)
    (lone_state / "model.safetensors").unlink()
    out.append(Case("checkpoints", "eval of a run folder holding only train_state.pt",
                    lambda: cli("eval", lone_state, "--episodes", "1"), ("model.safetensors",)))
    folder = new_dir()
    out.append(Case("checkpoints", "load_policy on a device this machine lacks",
                    lambda: __import__("soundact.checkpoint", fromlist=["x"]).load_policy(good_path(), "cuda:3"),
                    ("cuda",)))
    for flags, name in [(("--episodes", "0"), "--episodes"), (("--inference-steps", "100000"), "inference"),
                        (("--image-size", "1000"), "image"), (("--setting", "mars"), "--setting"), (("--n-action-steps", "0"), "--n-action-steps"),
                        (("--precision", "fp4"), "--precision")]:
        folder = new_dir()
        out.append(Case("checkpoints", f"eval {' '.join(flags)}",
                        lambda flags=flags, folder=folder: cli("eval", good_path(), "--device", "cpu", "--out",
                                                               folder / "e", *flags), (name,)))
    folder = new_dir()
    report = folder / "e"
    out.append(Case("checkpoints", "eval of the good checkpoint, one episode (valid)",
                    lambda: cli("eval", good_path(), "--episodes", "1", "--device", "cpu", "--out", report),
                    expect="accept", check=lambda r: _evaluated(r, report)))
    return out


def _evaluated(result, report: Path) -> None:
    assert result.code == 0, result.err[-500:]
    assert list(report.glob("*.json")), f"no report in {report}"
