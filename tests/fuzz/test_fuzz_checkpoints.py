"""Fuzzed checkpoints: random bytes, a truncated file, a broken length prefix, a header whose metadata (format,
embedded spec, extra) or tensor entries (dtype, shape, offsets) are bad, NaN/Inf weights, through load_policy
and ``soundact eval``. Each case must be a CheckpointError naming the file; loading changes nothing on disk."""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from hypothesis import assume, given
from hypothesis import strategies as st
from safetensors.torch import load_file, save_file

from fuzz.fuzz_common import assert_cli_refused, fuzz, refused, snapshot
from fuzz.fuzz_common import join_safetensors as _join
from fuzz.fuzz_common import split_safetensors as _split
from helpers import tiny_spec
from soundact.checkpoint import CheckpointError, load_policy, save_policy


@pytest.fixture(scope="module")
def good(tmp_path_factory) -> Path:
    from soundact.policy import SoundActPolicy

    path = save_policy(tmp_path_factory.mktemp("good") / "model.safetensors", SoundActPolicy(tiny_spec("audio_only")))
    load_policy(path)  # the undamaged file loads: every refusal below is the damage's
    return path


@dataclass
class Bogus:
    how: str
    arg: Any = None

    def __repr__(self) -> str:  # a short one: some arguments are kilobytes long
        return f"Bogus({self.how!r}, {self.arg!r:.80})"

    def make(self, good: Path) -> bytes:
        raw = good.read_bytes()
        if self.how == "random":
            return self.arg
        if self.how == "truncate":
            return raw[: int(len(raw) * self.arg)]
        if self.how == "prefix":  # the header length is the first 8 bytes
            return struct.pack("<Q", self.arg) + raw[8:]
        header, body = _split(raw)
        if self.how == "metadata":
            key, value = self.arg
            meta = header["__metadata__"]
            if value is None:
                meta.pop(key)
            else:
                meta[key] = value
            return _join(header, body)
        if self.how == "raw_metadata":  # a metadata block safetensors itself must refuse
            header["__metadata__"] = self.arg
            return _join(header, body)
        if self.how == "tensor":  # (index of a tensor entry, field, value)
            i, field, value = self.arg
            names = sorted(k for k in header if k != "__metadata__")
            header[names[i % len(names)]][field] = value
            return _join(header, body)
        raise ValueError(self.how)  # pragma: no cover


def _nonfinite(good: Path, folder: Path, index: int, value: float) -> Path:
    from safetensors import safe_open

    with safe_open(str(good), framework="pt") as fh:
        meta = fh.metadata()
    tensors = load_file(str(good))
    floats = sorted(k for k, v in tensors.items() if v.is_floating_point() and v.numel())
    t = tensors[floats[index % len(floats)]]
    t.view(-1)[index % t.numel()] = value
    path = folder / "nonfinite.safetensors"
    save_file(tensors, str(path), metadata=meta)
    return path


SPEC_TEXTS = st.sampled_from([
    "", "name: [unclosed", "a: !!int abc", "!!python/object/apply:os.system ['echo hi']", "42", "- a", "name: x",
    "[" * 5000 + "]" * 5000, "a: " + "{b: " * 100 + "1" + "}" * 100, "width: 1.0e13", "{}",
])
bogus = st.one_of(
    st.builds(Bogus, st.just("random"), st.binary(max_size=2000)),
    st.builds(Bogus, st.just("truncate"), st.floats(0.0, 0.999)),
    st.builds(Bogus, st.just("prefix"), st.one_of(st.integers(0, 2**64 - 1), st.integers(0, 4000))),
    st.builds(Bogus, st.just("metadata"), st.one_of(
        st.tuples(st.just("format"), st.sampled_from(["soundact-policy/0", "", "other", None])),
        st.tuples(st.just("spec"), st.one_of(SPEC_TEXTS, st.just(None), st.text(max_size=200))),
        st.tuples(st.just("extra"), st.sampled_from(["{", "[1]", "null", "\"x\"", "[" * 5000 + "]" * 5000, ""])),
    )),
    st.builds(Bogus, st.just("raw_metadata"), st.sampled_from([7, [1], {"spec": 3}, {"format": None}, "x"])),
    st.builds(Bogus, st.just("tensor"), st.tuples(
        st.integers(0, 10**6),
        st.sampled_from(["dtype", "shape", "data_offsets"]),
        st.sampled_from(["F16", "BF16", "I32", "I64", "BOOL", "U8", "F64", "XX", None, [1], [0, 10**12], [-1, 4],
                         [10**9, 1], "abc", [3, 3, 3]]),
    )),
)


@given(bogus)
@fuzz(90)
def test_a_bogus_checkpoint_is_a_checkpoint_error_naming_the_file(good, tmp_path_factory, case):
    path = tmp_path_factory.mktemp("bogus") / "model.safetensors"
    content = case.make(good)
    if content == good.read_bytes():
        return  # e.g. a field set to the value it had: not bogus (hypothesis does not count on it)
    path.write_bytes(content)
    before = snapshot(path)
    err = refused(lambda: load_policy(path), f"load_policy of {case!r:.120}", CheckpointError)
    assert str(path) in str(err), err
    assert snapshot(path) == before


@given(st.integers(0, 10**6), st.sampled_from([float("nan"), float("inf"), float("-inf")]))
@fuzz(20)
def test_non_finite_weights_are_refused_naming_the_tensor(good, tmp_path_factory, index, value):
    path = _nonfinite(good, tmp_path_factory.mktemp("nan"), index, value)
    err = refused(lambda: load_policy(path), "load_policy of non-finite weights", CheckpointError)
    assert "non-finite" in str(err) and str(path) in str(err)


@given(st.one_of(bogus, st.just(Bogus("nonfinite"))))
@fuzz(8)
def test_soundact_eval_of_a_bogus_checkpoint_is_one_line(good, tmp_path_factory, capsys, case):
    folder = tmp_path_factory.mktemp("eval")
    if case.how == "nonfinite":
        path = _nonfinite(good, folder, 0, float("nan"))
    else:
        path = folder / "model.safetensors"
        path.write_bytes(case.make(good))
    err = assert_cli_refused(["eval", str(path), "--episodes", "1", "--no-progress"], capsys, "eval")
    assert str(path) in err or str(folder) in err
    assert sorted(p.name for p in folder.iterdir()) == [path.name]  # no report, no video written


def test_a_tensor_of_another_kind_of_dtype_is_refused(good, tmp_path):
    """An F32 weight relabelled I32 (same byte size) reads cleanly as integers; it must not load as weights."""
    header, body = _split(good.read_bytes())
    name = next(k for k, v in sorted(header.items()) if k != "__metadata__" and v["dtype"] == "F32")
    header[name]["dtype"] = "I32"
    path = tmp_path / "relabelled.safetensors"
    path.write_bytes(_join(header, body))
    err = refused(lambda: load_policy(path), "an F32 tensor relabelled I32", CheckpointError)
    assert name in str(err) and "dtype" in str(err)


# -- the digests: a changed byte inside a weight reads as another plausible number, only a digest tells ---------
@given(data=st.data())
@fuzz(25)
def test_any_changed_byte_inside_a_weight_is_refused_naming_the_tensor(good, tmp_path_factory, data):
    header, body = _split(good.read_bytes())
    names = sorted(k for k in header if k != "__metadata__")
    name = data.draw(st.sampled_from(names))
    lo, hi = header[name]["data_offsets"]
    assume(hi > lo)
    at = data.draw(st.integers(lo, hi - 1))
    flip = data.draw(st.integers(1, 255))
    changed = bytearray(body)
    changed[at] ^= flip
    path = tmp_path_factory.mktemp("flip") / "model.safetensors"
    path.write_bytes(_join(header, bytes(changed)))
    err = refused(lambda: load_policy(path), f"a byte of {name} flipped", CheckpointError)
    # a flip that makes the value non-finite, or the normaliser's range absurd, is refused by those checks first
    assert repr(name) in str(err) or "non-finite" in str(err) or "normaliser range" in str(err), str(err)


def test_a_checkpoint_from_before_the_digests_loads_and_a_resave_writes_them(good, tmp_path):
    from soundact.checkpoint import DIGEST_KEY

    header, body = _split(good.read_bytes())
    assert DIGEST_KEY in header["__metadata__"]
    del header["__metadata__"][DIGEST_KEY]
    old = tmp_path / "old.safetensors"
    old.write_bytes(_join(header, body))
    policy = load_policy(old)
    again = save_policy(tmp_path / "again.safetensors", policy)
    assert DIGEST_KEY in _split(again.read_bytes())[0]["__metadata__"]
    load_policy(again)


def _flip_inside_a_tensor(src: Path, dest: Path, pick: int, bit: int) -> None:
    """Flip one bit inside one of the tensor records of a torch.save zip (the zip's CRCs are not checked on load)."""
    import zipfile

    with zipfile.ZipFile(src) as z:
        records = [i for i in z.infolist() if "/data/" in i.filename and i.file_size >= 16]
    info = records[pick % len(records)]
    raw = bytearray(src.read_bytes())
    # the local header's name and extra lengths (torch pads the local extra field to align the data)
    name_len, extra_len = struct.unpack("<HH", raw[info.header_offset + 26: info.header_offset + 30])
    start = info.header_offset + 30 + name_len + extra_len
    raw[start + info.file_size // 2] ^= 1 << bit
    dest.write_bytes(bytes(raw))


@given(pick=st.integers(0, 10**6), bit=st.integers(0, 7))
@fuzz(15)
def test_a_changed_byte_inside_the_training_state_is_refused(trained_state, tmp_path_factory, pick, bit):
    from soundact.checkpoint import load_train_state

    path = tmp_path_factory.mktemp("state") / "train_state.pt"
    _flip_inside_a_tensor(trained_state, path, pick, bit)
    err = refused(lambda: load_train_state(path), "a bit flipped in train_state.pt", CheckpointError)
    assert "do not match the digest" in str(err) or "non-finite" in str(err), str(err)


def test_a_training_state_from_before_the_digest_loads(trained_state, tmp_path):
    import torch

    from soundact.checkpoint import STATE_DIGEST_KEY, load_train_state

    state = torch.load(trained_state, weights_only=True)
    assert STATE_DIGEST_KEY in state
    del state[STATE_DIGEST_KEY]
    torch.save(state, tmp_path / "old.pt")
    assert load_train_state(tmp_path / "old.pt")["step"] == state["step"]


@pytest.fixture(scope="module")
def trained_state(tmp_path_factory):
    from helpers import synthetic_store
    from soundact.train.trainer import train

    root = tmp_path_factory.mktemp("run")
    train(tiny_spec("audio_only"), synthetic_store(root / "ds.zarr").path, root / "run", max_steps=1, progress=False)
    return root / "run" / "train_state.pt"
