"""Datasets: a valid store damaged once (a value, an index, a boundary, a rate, a chunk, a codec), read through
``EpisodeStore.verify``, ``soundact data verify`` and ``soundact train``. Reading must not write to the store."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .harness import Case, cli
from .stores import PER_STEP, Pristine

SPEC = Path(__file__).resolve().parents[2] / "specs" / "ours.yaml"
TRAIN = ("--profile", "cpu", "--profile", "tiny", "--max-steps", "1", "--no-progress", "--no-tensorboard",
         "--device", "cpu")


def _zarr_write(path: Path, name: str, index, value) -> None:
    import zarr

    zarr.open_group(str(path), mode="r+")[name][index] = value


def _read(path: Path, name: str):
    import zarr

    return zarr.open_group(str(path), mode="r")[name][...]


def _edit_json(file: Path, edit: Callable[[dict], None]) -> None:
    doc = json.loads(file.read_text())
    edit(doc)
    file.write_text(json.dumps(doc))


def _chunks(path: Path, array: str) -> list[Path]:
    return sorted((path / array / "c").rglob("*"), key=str)


def _damage(rng: np.random.Generator, path: Path, kind: str) -> tuple[str, tuple[str, ...]]:
    """Damage the store at ``path``; (what was done, what a refusal must name)."""
    ends = _read(path, "meta/episode_ends")
    aends = _read(path, "meta/audio_episode_ends")
    e = int(rng.integers(0, len(ends)))
    lo = 0 if e == 0 else int(ends[e - 1])
    hi = int(ends[e])
    k = int(rng.integers(1, hi - lo))
    a_lo = 0 if e == 0 else int(aends[e - 1])
    if kind in ("state", "action"):
        d = int(rng.integers(0, 4 if kind == "state" else 3))
        v = float(rng.choice([np.nan, np.inf, -np.inf, 1e30, -3e38, 2e7]))
        _zarr_write(path, f"data/{kind}", (lo + k, d), v)
        return f"data/{kind}[{lo + k}, {d}] = {v}", (f"data/{kind}", f"episode {e}")
    if kind == "audio sample":
        c, s = int(rng.integers(0, 2)), a_lo + int(rng.integers(0, int(aends[e]) - a_lo))
        v = float(rng.choice([np.nan, np.inf, -np.inf]))
        _zarr_write(path, "data/audio", (c, s), v)
        return f"audio[{c}, {s}] = {v}", ("audio", f"episode {e}")
    if kind == "audio scaled":
        import zarr

        arr = zarr.open_group(str(path), mode="r+")["data/audio"]
        scale = float(rng.choice([1e30, 1e6, 3e3]))
        arr[:, a_lo:int(aends[e])] = arr[:, a_lo:int(aends[e])] * scale
        return f"episode {e}'s audio x {scale:g}", ("audio", f"episode {e}")
    if kind == "audio silent":
        _zarr_write(path, "data/audio", (slice(None), slice(a_lo, int(aends[e]))), 0.0)
        return f"episode {e}'s audio all zeros", ("audio", f"episode {e}")
    if kind == "audio_index":
        how = str(rng.choice(["before", "past", "decreasing", "negative"]))
        n = int(aends[e]) - a_lo
        value = {"before": a_lo - int(rng.integers(1, PER_STEP)) if a_lo else -1,
                 "past": int(aends[e]) + int(rng.integers(1, 10**6)),
                 "decreasing": a_lo + k * PER_STEP - int(rng.integers(PER_STEP + 1, 2 * PER_STEP)),
                 "negative": -int(rng.integers(1, 10**9))}[how]
        value = max(value, -10**9) if how != "decreasing" else max(value, a_lo) if k > 1 else a_lo + n + 5
        _zarr_write(path, "data/audio_index", lo + k, value)
        return f"audio_index[{lo + k}] = {value} ({how})", ("audio_index", f"episode {e}")
    if kind == "timestamp":
        how = str(rng.choice(["nan", "back", "same", "inf"]))
        t = _read(path, "data/timestamp")
        value = {"nan": np.nan, "inf": np.inf, "back": float(t[lo + k - 1]) - 0.5, "same": float(t[lo + k - 1])}[how]
        _zarr_write(path, "data/timestamp", lo + k, value)
        return f"timestamp[{lo + k}] = {value} ({how})", ("timestamp", f"episode {e}")
    if kind == "episode_ends":
        shift = int(rng.choice([-3, -2, -1, 1, 2, 3]))
        i = int(rng.integers(0, len(ends) - 1))  # not the last: that one must equal the array length
        _zarr_write(path, "meta/episode_ends", i, int(ends[i]) + shift)
        return f"episode_ends[{i}] {shift:+d}", ("episode",)
    if kind == "audio_episode_ends":
        shift = int(rng.choice([-PER_STEP * 3, -PER_STEP, -7, 7, PER_STEP, PER_STEP * 2]))
        i = int(rng.integers(0, len(aends) - 1))
        _zarr_write(path, "meta/audio_episode_ends", i, int(aends[i]) + shift)
        return f"audio_episode_ends[{i}] {shift:+d}", ("episode",)
    if kind == "rate":
        field = str(rng.choice(["audio_rate", "control_rate"]))
        value = (rng.choice([48000, 8000, 44100, 1e300, 0, -16000, "16k"]) if field == "audio_rate"
                 else rng.choice([60.0, 5.0, 0.0, float("nan"), 1e9, "20"]))
        value = value.item() if hasattr(value, "item") else value

        def edit(doc):
            doc["attributes"]["meta"][field] = value

        _edit_json(path / "zarr.json", edit)
        return f"meta.{field} = {value!r}", (field,)
    if kind == "byte order":
        name = str(rng.choice(["state", "action", "timestamp", "audio", "audio_index"]))

        def flip(doc):
            doc["codecs"][0]["configuration"]["endian"] = "big"

        _edit_json(path / "data" / name / "zarr.json", flip)
        return f"data/{name} read big-endian", (f"data/{name}",)
    if kind == "dtype":
        name = str(rng.choice(["state", "action", "timestamp", "audio", "audio_index", "image"]))
        new = str(rng.choice(["float16", "int32", "uint32", "float64", "int16"]))

        def retype(doc):
            doc["data_type"] = new

        _edit_json(path / "data" / name / "zarr.json", retype)
        return f"data/{name} relabelled {new}", (f"data/{name}",)
    if kind == "swap chunks":
        name = str(rng.choice(["state", "action", "audio", "image", "timestamp", "audio_index"]))
        files = _chunks(path, f"data/{name}")
        files = [f for f in files if f.is_file()]
        i, j = rng.choice(len(files), size=2, replace=False)
        a, b = files[int(i)], files[int(j)]
        tmp = a.with_name(a.name + ".swap")
        a.rename(tmp)
        b.rename(a)
        tmp.rename(b)
        return f"data/{name}: chunks {a.relative_to(path)} <-> {b.relative_to(path)}", (f"data/{name}",)
    if kind == "chunk gone":
        name = str(rng.choice(["state", "action", "audio", "image", "timestamp", "audio_index"]))
        files = [f for f in _chunks(path, f"data/{name}") if f.is_file()]
        victim = files[int(rng.integers(0, len(files)))]
        victim.unlink()
        if rng.random() < 0.5:
            _edit_json(path / "zarr.json", lambda doc: doc["attributes"].pop("every_chunk_written", None))
            return f"{victim.relative_to(path)} deleted, completeness attribute removed", (f"data/{name}",)
        return f"{victim.relative_to(path)} deleted", (f"data/{name}",)
    if kind == "chunk bytes":
        name = str(rng.choice(["state", "action", "audio", "image", "timestamp", "audio_index"]))
        files = [f for f in _chunks(path, f"data/{name}") if f.is_file()]
        victim = files[int(rng.integers(0, len(files)))]
        data = bytearray(victim.read_bytes())
        how = str(rng.choice(["truncate", "flip", "zeros"]))
        if how == "truncate":
            data = data[: int(len(data) * rng.uniform(0.1, 0.9))]
        elif how == "flip":
            at = int(rng.integers(len(data) // 2, len(data)))
            data[at] ^= 0xFF
        else:
            data = bytearray(len(data))
        victim.write_bytes(bytes(data))
        return f"{victim.relative_to(path)}: {how}", (f"data/{name}",)
    if kind == "image edit":
        t = int(rng.integers(lo, hi))
        _zarr_write(path, "data/image", (t, slice(0, 4), slice(0, 4)), int(rng.integers(0, 255)))
        return f"image {t}: a patch repainted", ("data/image", f"episode {e}")
    if kind == "audio edit":  # plausible values: only a checksum tells
        s = a_lo + int(rng.integers(0, int(aends[e]) - a_lo - 200))
        _zarr_write(path, "data/audio", (int(rng.integers(0, 2)), slice(s, s + 200)), 0.25)
        return f"audio {s}..{s + 200}: a plausible click written", ("data/audio", f"episode {e}")
    if kind == "state edit":  # plausible values again
        _zarr_write(path, "data/state", (lo + k, 0), float(rng.standard_normal()))
        return f"data/state[{lo + k}, 0] rewritten (plausible)", ("data/state", f"episode {e}")
    if kind == "info":
        def garble(doc):
            info = doc["attributes"]["episode_info"]
            # (one entry too many is the format's orphan tail of an interrupted append: valid by design)
            if rng.random() < 0.5:
                info.pop()
            else:
                info[int(rng.integers(0, len(info)))] = str(rng.choice(["not a mapping", "", "[]"]))

        _edit_json(path / "meta" / "zarr.json", garble)
        return "episode_info garbled", ("episode_info",)
    raise KeyError(kind)


KINDS_SMALL = ["state", "action", "audio sample", "audio scaled", "audio silent", "audio_index", "timestamp",
               "episode_ends", "audio_episode_ends", "rate", "byte order", "dtype", "chunk gone", "chunk bytes",
               "image edit", "audio edit", "state edit", "info"]
KINDS_LONG = ["swap chunks", "chunk gone", "state", "audio_index", "chunk bytes"]


def cases(rng: np.random.Generator, pristine: Pristine, new_dir: Callable[[], Path], count: int) -> list[Case]:
    out: list[Case] = []
    for i in range(count):
        long = i % 5 == 4
        kind = str(rng.choice(KINDS_LONG if long else KINDS_SMALL))
        folder = new_dir()
        path = pristine.copy("long" if long else "small", folder)
        what, names = _damage(rng, path, kind)
        route = ["api", "api", "cli", "train"][i % 4] if not long else "api"
        names = names + (("ds.zarr",) if route != "train" else ())
        if route == "api":
            def call(p=path):
                from soundact.data.store import EpisodeStore

                return EpisodeStore.open(p).verify()
        elif route == "cli":
            def call(p=path):
                return cli("data", "verify", p)
        else:
            def call(p=path, run=folder / "run"):
                result = cli("train", SPEC, "--data", p, "--out", run, *TRAIN)
                if result.code == 0 and not (run / "model.safetensors").exists():
                    result.err += "\n(no model written, but exit 0)"
                return result
        out.append(Case("datasets", f"{kind} via {route}: {what}", call, names, watch=(path,)))
    # two valid edge cases: a one-step episode and a store whose audio is silent where the caller allows it
    folder = new_dir()
    p = folder / "one.zarr"
    from .stores import make_store

    make_store(p, [1, 5], seed=3)

    def one_step(p=p):
        from soundact.data.store import EpisodeStore

        EpisodeStore.open(p).verify()
        return "verified"

    out.append(Case("datasets", "a one-step episode is valid", one_step, expect="accept", watch=(p,)))
    return out
