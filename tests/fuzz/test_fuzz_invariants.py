"""The dataset's rules by property: in a random valid store, one broken value anywhere (a random array, episode,
step, channel or dimension, and a random bad value) is refused by ``verify()``, and the message names the array
and the episode (and the step or sample) where it is. The example cases are in tests/data/test_data_invariants.py.
"""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from soundact.data.store import DatasetError, EpisodeStore

RATE, CONTROL = 16000, 20.0
PER_STEP = int(RATE / CONTROL)
SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def make_store(path, lengths: list[int], seed: int) -> EpisodeStore:
    rng = np.random.default_rng(seed)
    store = EpisodeStore.create(path, {"control_rate": CONTROL, "audio_rate": RATE})
    for t in lengths:
        store.append_episode(image=rng.integers(0, 255, (t, 8, 8, 3), dtype=np.uint8),
                             state=rng.standard_normal((t, 4)).astype(np.float32),
                             action=(0.01 * rng.standard_normal((t, 3))).astype(np.float32),
                             timestamp=np.arange(t) / CONTROL,
                             audio=(0.1 * rng.standard_normal((2, t * PER_STEP))).astype(np.float32),
                             audio_index=(np.arange(t) + 1) * PER_STEP)
    return store


def write(path, name: str, index, value) -> None:
    import zarr

    zarr.open_group(str(path), mode="r+")[name][index] = value


BAD_VALUES = st.sampled_from([np.nan, np.inf, -np.inf, 3e7, -1e30, 3e38])


@st.composite
def corruption(draw):
    """(lengths, what to break, the array, its index, the value, the message it must give)."""
    lengths = draw(st.lists(st.integers(6, 12), min_size=2, max_size=4))
    e = draw(st.integers(0, len(lengths) - 1))
    start = sum(lengths[:e])
    k = draw(st.integers(1, lengths[e] - 1))
    g = start + k
    a0 = start * PER_STEP  # the episode's first audio sample
    kind = draw(st.sampled_from(["state", "action", "audio", "index outside", "index decreasing", "timestamp"]))
    if kind in ("state", "action"):
        d = draw(st.integers(0, 3 if kind == "state" else 2))
        return lengths, f"data/{kind}", (g, d), draw(BAD_VALUES), rf"data/{kind}\[{g}, {d}\] \(episode {e}, step {k}\)"
    if kind == "audio":
        c = draw(st.integers(0, 1))
        s = a0 + draw(st.integers(0, lengths[e] * PER_STEP - 1))
        value = draw(st.sampled_from([np.nan, np.inf, -np.inf]))
        return lengths, "data/audio", (c, s), value, rf"channel {c}, sample {s} \(episode {e}\)"
    if kind == "index outside":
        n = lengths[e] * PER_STEP
        value = draw(st.one_of(st.integers(0, a0 - 1) if a0 else st.nothing(), st.integers(a0 + n + 1, a0 + n + 10**6)))
        return lengths, "data/audio_index", g, value, rf"episode {e} .*audio_index at step {k} is {value}, outside"
    if kind == "index decreasing":
        previous = a0 + k * PER_STEP  # the index at step k - 1
        value = draw(st.integers(a0, previous - 1))
        return lengths, "data/audio_index", g, value, rf"episode {e} .*audio_index decreases from {previous} at step {k - 1}"
    value = draw(st.floats(-1.0, (k - 1) / CONTROL))  # not after the step before
    return lengths, "data/timestamp", g, value, rf"episode {e} .*timestamp goes from .* at step {k - 1}"


@SETTINGS
@given(case=corruption(), seed=st.integers(0, 2**16))
def test_one_broken_value_anywhere_is_refused_naming_where(tmp_path_factory, case, seed):
    lengths, name, index, value, where = case
    path = tmp_path_factory.mktemp("store") / "ds.zarr"
    make_store(path, lengths, seed).verify()  # the store is valid before the corruption
    write(path, name, index, value)
    with pytest.raises(DatasetError) as err:
        EpisodeStore.open(path).verify()
    message = str(err.value)
    assert str(path) in message
    assert re.search(where, message), f"{name}[{index}] = {value!r}: {message}"


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(lengths=st.lists(st.integers(3, 12), min_size=1, max_size=4), seed=st.integers(0, 2**16))
def test_a_valid_random_store_keeps_every_rule(tmp_path_factory, lengths, seed):
    path = tmp_path_factory.mktemp("store") / "ds.zarr"
    make_store(path, lengths, seed)
    EpisodeStore.open(path).verify()
