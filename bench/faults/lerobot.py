"""The LeRobot bridge: a LeRobot v3.0 folder damaged once (info.json, the frame table, the episode table, the
WAVs, the video) through ``soundact data import-lerobot``; imports and exports over the user's folders (with and
without ``--overwrite``, failing midway); bad flags; and random stores round-tripped export -> import, which must
give back every array exactly (images through lossless PNG frames)."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .harness import Case, cli
from .stores import Pristine, make_store, user_folder


class Exported:
    """The small store exported once (video and PNG frames), copied per case."""

    def __init__(self, pristine: Pristine, root: Path):
        self.pristine, self.root = pristine, root
        self._made: dict[str, Path] = {}

    def get(self, kind: str) -> Path:
        if kind not in self._made:
            out = self.root / f"lerobot-{kind}"
            flags = ("--images",) if kind == "png" else ()
            result = cli("data", "export-lerobot", self.pristine.get("small"), out, *flags)
            assert result.code == 0, result.err
            self._made[kind] = out
        return self._made[kind]

    def copy(self, kind: str, folder: Path) -> Path:
        dest = folder / "lr"
        shutil.copytree(self.get(kind), dest)
        return dest


def _info(root: Path, edit: Callable[[dict], object]) -> None:
    path = root / "meta" / "info.json"
    doc = json.loads(path.read_text())
    edit(doc)
    path.write_text(json.dumps(doc))


def _table(path: Path, edit: Callable[[object], object]) -> None:
    import pyarrow.parquet as pq

    table = pq.read_table(path)
    pq.write_table(edit(table), path)


def _replace_column(table, name: str, values):
    import pyarrow as pa

    i = table.schema.get_field_index(name)
    return table.set_column(i, name, pa.array(values))


def _damage(rng: np.random.Generator, root: Path, kind: str) -> tuple[str, tuple[str, ...]]:
    data = root / "data" / "chunk-000" / "file-000.parquet"
    episodes = root / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
    wavs = sorted((root / "audio").glob("*.wav"))
    if kind == "fps":
        v = [0, -20, "20", None, 1e9, float("nan")][int(rng.integers(0, 6))]
        _info(root, lambda d: d.__setitem__("fps", v))
        return f"info.json fps = {v!r}", ("fps",)
    if kind == "version":
        v = ["v2.1", "v1.6", 3, None][int(rng.integers(0, 4))]
        _info(root, lambda d: d.__setitem__("codebase_version", v))
        return f"codebase_version = {v!r}", ("codebase_version",)
    if kind == "feature gone":
        key = ["observation.state", "action", "observation.images.wrist"][int(rng.integers(0, 3))]
        _info(root, lambda d: d["features"].pop(key))
        return f"info.json features: {key} removed", (key,) if "images" not in key else ("image",)
    if kind == "feature shape":
        key = ["observation.state", "action"][int(rng.integers(0, 2))]
        shape = [[7], [0], [2, 2], "4"][int(rng.integers(0, 4))]
        _info(root, lambda d: d["features"][key].__setitem__("shape", shape))
        return f"{key} shape = {shape!r}", (key,)
    if kind == "audio entry":
        field = ["sample_rate", "channels", "path", "index_column", "sample_format"][int(rng.integers(0, 5))]
        bad = {"sample_rate": [0, -1, 1e300, "48k"], "channels": [0, 3, "2"], "path": ["../../etc/{x}.wav", 7],
               "index_column": ["no_such_column", 3], "sample_format": ["mp3", "pcm_f64le", 16]}[field]
        v = bad[int(rng.integers(0, len(bad)))]
        _info(root, lambda d: d["audio"].__setitem__(field, v))
        return f"info.json audio.{field} = {v!r}", (field,)
    if kind == "info garbage":
        (root / "meta" / "info.json").write_bytes(rng.bytes(int(rng.integers(1, 200))))
        return "info.json random bytes", ("info.json",)
    if kind == "total_episodes":
        v = [0, 7, -1, "3"][int(rng.integers(0, 4))]
        _info(root, lambda d: d.__setitem__("total_episodes", v))
        return f"total_episodes = {v!r}", ("episode",)
    if kind == "column gone":
        name = ["observation.state", "action", "episode_index", "frame_index", "timestamp", "audio_index"][
            int(rng.integers(0, 6))]
        _table(data, lambda t: t.drop_columns([name]))
        return f"frame table: column {name} dropped", (name,)
    if kind == "strings":
        name = ["observation.state", "action"][int(rng.integers(0, 2))]
        _table(data, lambda t: _replace_column(t, name, ["x"] * t.num_rows))
        return f"frame table: {name} as strings", (name,)
    if kind == "nan value":
        name = ["observation.state", "action"][int(rng.integers(0, 2))]
        row = int(rng.integers(0, 38))
        v = [float("nan"), float("inf"), 1e30][int(rng.integers(0, 3))]

        def edit(t, name=name, row=row, v=v):
            values = [list(x) for x in t.column(name).to_pylist()]
            values[row][0] = v
            return _replace_column(t, name, values)

        _table(data, edit)
        return f"frame table: {name}[{row}][0] = {v}", (name,)
    if kind == "timestamps":
        row = int(rng.integers(1, 38))
        col = ["timestamp", "soundact.timestamp"][int(rng.integers(0, 2))]

        def edit(t, row=row, col=col):
            values = t.column(col).to_pylist()
            values[row] = values[row - 1] - 1.0
            return _replace_column(t, col, values)

        _table(data, edit)
        return f"frame table: {col}[{row}] goes back", ("timestamp",)
    if kind == "rows gone":
        k = int(rng.integers(1, 6))
        _table(data, lambda t: t.slice(0, t.num_rows - k))
        return f"frame table: last {k} rows dropped", ("rows", "episode")
    if kind == "episode index":
        row = int(rng.integers(0, 38))

        def edit(t, row=row):
            values = t.column("episode_index").to_pylist()
            values[row] = 9
            return _replace_column(t, "episode_index", values)

        _table(data, edit)
        return f"frame table: episode_index[{row}] = 9", ("episode",)
    if kind == "episode table":
        col = ["length", "dataset_from_index", "dataset_to_index"][int(rng.integers(0, 3))]

        def edit(t, col=col):
            values = t.column(col).to_pylist()
            values[0] = values[0] + 5
            return _replace_column(t, col, values)

        _table(episodes, edit)
        return f"episode table: {col}[0] + 5", ("episode",)
    if kind == "wav gone":
        victim = wavs[int(rng.integers(0, len(wavs)))]
        victim.unlink()
        return f"{victim.name} deleted", (victim.name,)
    if kind == "wav bytes":
        victim = wavs[int(rng.integers(0, len(wavs)))]
        raw = victim.read_bytes()
        how = ["truncate header", "garbage", "empty", "truncate data"][int(rng.integers(0, 4))]
        raw = {"truncate header": raw[:20], "garbage": rng.bytes(500), "empty": b"",
               "truncate data": raw[: len(raw) // 3]}[how]
        victim.write_bytes(raw)
        return f"{victim.name}: {how}", (victim.name,)
    if kind == "wav content":
        from soundact.data.bridges.wav import write_wav

        victim = wavs[int(rng.integers(0, len(wavs)))]
        how = ["mono", "other rate", "nan", "four channels"][int(rng.integers(0, 4))]
        n = 16000
        audio = {"mono": np.zeros((1, n)), "other rate": np.zeros((2, n)), "four channels": np.zeros((4, n)),
                 "nan": np.full((2, 12 * 800), np.nan)}[how].astype(np.float32)
        write_wav(victim, audio, 44100 if how == "other rate" else 16000)
        return f"{victim.name}: {how}", (victim.name,)
    if kind == "video":
        video = next((root / "videos").rglob("*.mp4"))
        how = ["deleted", "truncated", "garbage"][int(rng.integers(0, 3))]
        if how == "deleted":
            video.unlink()
        elif how == "truncated":
            video.write_bytes(video.read_bytes()[:300])
        else:
            video.write_bytes(rng.bytes(2000))
        return f"the video {how}", ("mp4",)
    raise KeyError(kind)


KINDS = ["fps", "version", "feature gone", "feature shape", "audio entry", "info garbage", "total_episodes",
         "column gone", "strings", "nan value", "timestamps", "rows gone", "episode index", "episode table",
         "wav gone", "wav bytes", "wav content", "video"]


def _identity(store_path: Path, back_path: Path) -> None:
    from soundact.data.store import EpisodeStore

    a, b = EpisodeStore.open(store_path), EpisodeStore.open(back_path)
    assert a.num_episodes == b.num_episodes, (a.num_episodes, b.num_episodes)
    for i in range(a.num_episodes):
        ea, eb = a.episode(i), b.episode(i)
        for name in ("image", "state", "action", "timestamp", "audio", "audio_index"):
            x, y = getattr(ea, name), getattr(eb, name)
            assert x.shape == y.shape and np.array_equal(x, y), f"episode {i} {name} differs"
    assert a.meta["audio_rate"] == b.meta["audio_rate"] and a.meta["control_rate"] == b.meta["control_rate"]


def _round_trip(folder: Path, rng: np.random.Generator) -> Callable[[], object]:
    lengths = [int(x) for x in rng.integers(1, 30, size=int(rng.integers(1, 5)))]
    seed = int(rng.integers(0, 2**31))
    offset = float(rng.choice([0.0, 0.5, 1.25, 3.0]))

    def call():
        from soundact.data.store import EpisodeStore

        src = folder / "src.zarr"
        make_store(src, lengths, seed=seed, image=int(rng.choice([8, 16, 24])))
        if offset:  # episodes whose clock did not start at 0: the timestamps must survive
            store = EpisodeStore.open(src)
            moved = folder / "moved.zarr"
            dst = EpisodeStore.create(moved, dict(store.meta))
            for i in range(store.num_episodes):
                ep = store.episode(i)
                dst.append_episode(image=ep.image, state=ep.state, action=ep.action, timestamp=ep.timestamp + offset,
                                   audio=ep.audio, audio_index=ep.audio_index, info=ep.info)
            src = moved
        r1 = cli("data", "export-lerobot", src, folder / "lr", "--images")
        if r1.code:
            return r1
        r2 = cli("data", "import-lerobot", folder / "lr", "--out", folder / "back.zarr")
        if r2.code:
            return r2
        return src, folder / "back.zarr"

    call.description = f"lengths {lengths}, timestamp offset {offset} s"  # type: ignore[attr-defined]
    return call


def cases(rng: np.random.Generator, pristine: Pristine, new_dir: Callable[[], Path], count: int) -> list[Case]:
    out: list[Case] = []
    exported = Exported(pristine, new_dir())
    n_damage = max(count - 30, len(KINDS))
    for i in range(n_damage):
        kind = KINDS[i % len(KINDS)]
        folder = new_dir()
        root = exported.copy("png" if i % 3 == 0 else "video", folder)
        if kind == "video" and not any((root / "videos").rglob("*.mp4")):
            root = exported.copy("video", new_dir())
        what, names = _damage(rng, root, kind)
        out.append(Case("lerobot", f"import: {what}",
                        lambda root=root, folder=folder: cli("data", "import-lerobot", root, "--out", folder / "s.zarr"),
                        names, watch=(root,)))
    # a failing import over the user's existing store, with --overwrite: the old store must survive whole
    for i in range(5):
        folder = new_dir()
        root = exported.copy("video", folder)
        what, names = _damage(rng, root, ["wav gone", "wav bytes", "nan value", "video", "strings"][i])
        old = pristine.copy("small", folder, "mine.zarr")
        out.append(Case("lerobot", f"import --overwrite over the user's store, failing: {what}",
                        lambda root=root, old=old: cli("data", "import-lerobot", root, "--out", old, "--overwrite"),
                        names, watch=(old, root)))
    folder = new_dir()
    root = exported.copy("video", folder)
    old = pristine.copy("small", folder, "mine.zarr")
    out.append(Case("lerobot", "import over an existing store without --overwrite",
                    lambda: cli("data", "import-lerobot", root, "--out", old), ("mine.zarr",), watch=(old, root)))
    folder = new_dir()
    root = exported.copy("video", folder)
    plain = user_folder(folder / "plain", ["notes.txt"])
    out.append(Case("lerobot", "import --overwrite onto a folder that is not a store",
                    lambda: cli("data", "import-lerobot", root, "--out", plain, "--overwrite"), ("plain",),
                    watch=(plain,)))
    # exports over the user's folders
    for overwrite in (False, True):
        folder = new_dir()
        target = user_folder(folder / "theirs", ["README.md"])
        flags = ("--overwrite",) if overwrite else ()
        out.append(Case("lerobot", f"export onto a folder that is not a LeRobot dataset {' '.join(flags)}",
                        lambda target=target, flags=flags: cli("data", "export-lerobot", pristine.get("small"),
                                                               target, *flags),
                        ("theirs",), watch=(target,)))
    folder = new_dir()
    damaged = pristine.copy("small", folder)
    import zarr

    zarr.open_group(str(damaged), mode="r+")["data/state"][3, 1] = np.nan
    earlier = exported.copy("video", folder)
    out.append(Case("lerobot", "export --overwrite of a damaged store over an earlier export",
                    lambda: cli("data", "export-lerobot", damaged, earlier, "--overwrite"), ("data/state",),
                    watch=(earlier, damaged)))
    # flags
    for flags, name in [(("--audio-offset", "nan"), "--audio-offset"), (("--audio-offset", "-1e9"), "--audio-offset"),
                        (("--audio-offset", "inf"), "--audio-offset"),
                        (("--audio-pattern", "{nope}.wav"), "nope"), (("--audio-pattern", "../../x.wav"), "audio"),
                        (("--image-key", "observation.images.none"), "observation.images.none"),
                        (("--state-key", "observation.nothing"), "observation.nothing"),
                        (("--action-key", "timestamp"), "timestamp")]:
        folder = new_dir()
        root = exported.copy("video", folder)
        extra = ("--audio-dir", root / "audio") if flags[0] in ("--audio-offset", "--audio-pattern") else ()
        out.append(Case("lerobot", f"import {' '.join(flags)}",
                        lambda root=root, folder=folder, flags=flags, extra=extra: cli(
                            "data", "import-lerobot", root, "--out", folder / "s.zarr", *extra, *flags),
                        (name,), watch=(root,)))
    for flags, name in [(("--crf", "-1"), "--crf"), (("--crf", "99"), "--crf"), (("--codec", "no_such_codec"), "codec"),
                        (("--pix-fmt", "nonsense"), "nonsense"), (("--audio-format", "mp3"), "--audio-format")]:
        folder = new_dir()
        out.append(Case("lerobot", f"export {' '.join(flags)}",
                        lambda folder=folder, flags=flags: cli("data", "export-lerobot", pristine.get("small"),
                                                               folder / "lr", *flags),
                        (name,)))
    # round trips: the identity on every array
    while len(out) < count + 10:
        folder = new_dir()
        call = _round_trip(folder, rng)
        out.append(Case("lerobot", f"round trip: {call.description}", call, expect="accept",  # type: ignore[attr-defined]
                        check=lambda r: _identity(*r) if isinstance(r, tuple) else None))
    return out

