"""Fuzzed datasets: a small store (tests/helpers.synthetic_store) damaged at random (a chunk deleted, truncated,
emptied or replaced by garbage; an array's metadata deleted, garbled or given another dtype or shape; the
store's attributes given bad rates, formats or episode info) through ObservationWindows and ``soundact train``.
Each case must be a DatasetError; reading changes no file; a failed train writes no model."""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from fuzz.fuzz_common import assert_cli_refused, fuzz, refused, snapshot
from helpers import synthetic_store, tiny_spec
from soundact.data.store import DatasetError
from soundact.data.windows import ObservationWindows
from soundact.specs import ActionSpec, ObservationSpec, dump_spec

SPEC = (ObservationSpec(image_size=32, audio_seconds=0.5, audio_rate=16000), ActionSpec())


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    path = tmp_path_factory.mktemp("pristine") / "ds.zarr"
    synthetic_store(path, episodes=3, steps=12, image=24, audio_rate=16000)
    ObservationWindows(path, *SPEC)  # the undamaged store is accepted: every refusal below is the damage's
    return path


def _layout(root: Path) -> tuple[list[str], list[str]]:
    files = sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())
    chunks = [f for f in files if "/c/" in f]
    arrays = [f for f in files if f.endswith("/zarr.json") and f.count("/") == 2]  # data/<name>, meta/<name>
    return chunks, arrays


@dataclass
class Damage:
    target: str  # a file of the store, relative
    how: str
    arg: Any = None

    def apply(self, root: Path) -> bool:
        """Damage the store at ``root``; False if this damage changes nothing (a field set to its own value)."""
        f = root / self.target
        if self.how == "delete":
            f.unlink()
        elif self.how == "delete_array":
            shutil.rmtree(f.parent)
        elif self.how == "truncate":
            data = f.read_bytes()
            f.write_bytes(data[: int(len(data) * self.arg)])
        elif self.how == "garbage":
            f.write_bytes(self.arg)
        elif self.how == "json":  # (keys to a value inside the JSON document, new value)
            doc = json.loads(f.read_text())
            keys, value = self.arg
            node = doc
            for k in keys[:-1]:
                node = node[k]
            if node.get(keys[-1], _ABSENT) == value:
                return False
            node[keys[-1]] = value
            f.write_text(json.dumps(doc))
        else:  # pragma: no cover
            raise ValueError(self.how)
        return True


_ABSENT = object()


BAD_RATES = st.sampled_from(["abc", -1, 0, None, [16000], {"hz": 1}, True])
OTHER_DTYPES = st.sampled_from(["int8", "uint16", "float64", "int32", "bool", "complex64", "no_such_type"])


def damages(chunks: list[str], arrays: list[str]):
    garbage = st.binary(min_size=1, max_size=300)
    return st.one_of(
        st.builds(Damage, st.sampled_from(chunks), st.just("delete")),
        st.builds(Damage, st.sampled_from(chunks), st.just("truncate"), st.floats(0.0, 0.95)),
        st.builds(Damage, st.sampled_from(chunks), st.just("garbage"), garbage),
        st.builds(Damage, st.sampled_from(arrays), st.sampled_from(["delete", "delete_array"])),
        st.builds(Damage, st.sampled_from(arrays), st.just("garbage"), garbage),
        st.builds(Damage, st.sampled_from(arrays), st.just("json"),
                  st.tuples(st.just(("data_type",)), OTHER_DTYPES)),
        st.builds(Damage, st.sampled_from(arrays), st.just("json"),
                  st.tuples(st.just(("shape",)), st.sampled_from([[0], [1], [2, 2, 2, 2, 2], [], "x"]))),
        st.builds(Damage, st.just("zarr.json"), st.just("json"),
                  st.tuples(st.sampled_from([("attributes", "meta", "audio_rate"),
                                             ("attributes", "meta", "control_rate")]), BAD_RATES)),
        st.builds(Damage, st.just("zarr.json"), st.just("json"),
                  st.tuples(st.sampled_from([("attributes", "meta"), ("attributes", "format"),
                                             ("attributes", "version")]), st.sampled_from(["x", 7, None, [], {}]))),
        st.builds(Damage, st.just("meta/zarr.json"), st.just("json"),
                  st.tuples(st.just(("attributes", "episode_info")),
                            st.sampled_from(["abc", [], [1, 2, 3], [None] * 3, [[1]] * 3, {"a": 1}]))),
        st.builds(Damage, st.sampled_from(["zarr.json", "data/zarr.json", "meta/zarr.json"]),
                  st.sampled_from(["delete", "garbage"]), garbage),
    )


def _undetectable(d: Damage) -> bool:
    """Damage that is a valid store by design: fewer committed episode ends is an interrupted append's orphan tail."""
    return d.target == "meta/episode_ends/zarr.json" and d.how == "json" and d.arg == (("shape",), [1])


def _damaged_copy(pristine: Path, folder: Path, damage: Damage) -> Path:
    path = folder / "ds.zarr"
    shutil.copytree(pristine, path)
    assume(not _undetectable(damage) and damage.apply(path))
    return path


def _read_everything(path: Path) -> None:
    windows = ObservationWindows(path, *SPEC)
    for i in range(len(windows)):
        windows[i]


@pytest.fixture(scope="module")
def layout(pristine):
    return _layout(pristine)


def test_the_store_has_the_files_the_damage_strategies_pick_from(layout):
    chunks, arrays = layout
    assert any(c.startswith("data/image/c/") for c in chunks) and any(c.startswith("data/audio/c/") for c in chunks)
    assert {"data/image/zarr.json", "data/audio/zarr.json", "meta/episode_ends/zarr.json"} <= set(arrays)


@given(st.data())
@fuzz(60)
def test_a_damaged_dataset_is_a_dataset_error_and_reading_writes_nothing(pristine, layout, tmp_path_factory, data):
    damage = data.draw(damages(*layout))
    path = _damaged_copy(pristine, tmp_path_factory.mktemp("damaged"), damage)
    before = snapshot(path)
    err = refused(lambda: _read_everything(path), f"reading a store with {damage}", DatasetError)
    assert str(path) in str(err), err
    assert snapshot(path) == before


@given(st.data())
@fuzz(6)
def test_training_on_a_damaged_dataset_is_one_line_and_writes_no_model(pristine, layout, tmp_path_factory, capsys,
                                                                        data):
    damage = data.draw(damages(*layout))
    folder = tmp_path_factory.mktemp("train")
    path = _damaged_copy(pristine, folder, damage)
    spec = folder / "spec.yaml"
    spec.write_text(dump_spec(tiny_spec("audio_only")))
    before = snapshot(path)
    out = folder / "run"
    assert_cli_refused(["train", str(spec), "--data", str(path), "--out", str(out), "--max-steps", "1",
                        "--no-progress", "--no-tensorboard"], capsys, "train")
    assert not out.exists()  # no model, no state, no log
    assert snapshot(path) == before
