"""Normalizer: exact [-1, 1] mapping, flat dims, errors before fitting, and it travels in a state dict."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from soundact.data.store import EpisodeStore
from soundact.data.windows import ObservationWindows
from soundact.normalizer import Normalizer, NormalizerError
from soundact.specs import ActionSpec, ObservationSpec


def fitted():
    state = np.array([[0.0, -2.0, 5.0, 1.0], [1.0, 2.0, 5.0, 0.0], [0.5, 0.0, 5.0, 1.0]], np.float32)
    action = np.array([[-0.01, 0.0, 0.02], [0.01, 0.04, -0.02]], np.float32)
    return Normalizer({"state": 4, "action": 3}).fit({"state": state, "action": action}), state, action


def test_maps_range_to_minus_one_one_and_back():
    n, state, action = fitted()
    y = n.normalize("state", state)
    assert torch.equal(y[:, 0], torch.tensor([-1.0, 1.0, 0.0]))
    assert torch.equal(y[:, 1], torch.tensor([-1.0, 1.0, 0.0]))
    assert torch.equal(y[:, 3], torch.tensor([1.0, -1.0, 1.0]))
    torch.testing.assert_close(n.normalize("action", action), torch.tensor([[-1.0, -1.0, 1.0], [1.0, 1.0, -1.0]]))
    torch.testing.assert_close(n.unnormalize("state", y), torch.from_numpy(state))
    # any leading shape: [B, horizon, A]
    x = torch.from_numpy(action)[None].expand(5, 2, 3)
    assert n.normalize("action", x).shape == (5, 2, 3)


def test_flat_dimension_maps_its_value_to_zero_with_unit_scale():
    n, state, _ = fitted()
    y = n.normalize("state", torch.tensor([[0.5, 0.0, 5.0, 1.0], [0.5, 0.0, 6.5, 1.0]]))
    assert torch.equal(y[:, 2], torch.tensor([0.0, 1.5]))
    assert torch.equal(n.unnormalize("state", y)[:, 2], torch.tensor([5.0, 6.5]))


def test_errors():
    n = Normalizer({"state": 4, "action": 3})
    with pytest.raises(NormalizerError, match="not fitted"):
        n.normalize("state", torch.zeros(4))
    n, _, _ = fitted()
    with pytest.raises(NormalizerError, match="unknown normaliser key 'audio'"):
        n.normalize("audio", torch.zeros(4))
    with pytest.raises(NormalizerError, match=r"state: expected a last dimension of 4, got shape \[2, 3\]"):
        n.normalize("state", torch.zeros(2, 3))
    with pytest.raises(NormalizerError, match=r"no data for \['action'\]"):
        Normalizer({"state": 4, "action": 3}).fit({"state": np.zeros((2, 4))})
    with pytest.raises(NormalizerError, match="non-finite"):
        Normalizer({"state": 1}).fit({"state": np.array([[np.nan]])})


def test_state_dict_round_trip_into_a_fresh_normalizer(tmp_path):
    from safetensors.torch import load_file, save_file

    n, state, _ = fitted()
    sd = n.state_dict()
    assert set(sd) == {"state_min", "state_max", "action_min", "action_max", "fitted"}
    save_file(sd, str(tmp_path / "n.safetensors"))
    fresh = Normalizer.from_specs(ObservationSpec(), ActionSpec())
    assert not fresh.is_fitted
    fresh.load_state_dict(load_file(str(tmp_path / "n.safetensors")))
    assert fresh.is_fitted
    assert torch.equal(fresh.normalize("state", state), n.normalize("state", state))

    class Policy(torch.nn.Module):  # inside a policy, it is part of the policy's state dict
        def __init__(self):
            super().__init__()
            self.normalizer = Normalizer({"state": 4, "action": 3})

    p = Policy()
    p.load_state_dict({f"normalizer.{k}": v for k, v in sd.items()})
    assert torch.equal(p.normalizer.state_max, torch.tensor([1.0, 2.0, 5.0, 1.0]))


def test_fit_on_a_store_and_on_windows(tmp_path):
    store = EpisodeStore.create(tmp_path / "a.zarr", {"control_rate": 20.0, "audio_rate": 16000})
    for e, T in enumerate((4, 6)):
        t = np.arange(T, dtype=np.float32)
        store.append_episode(
            image=np.zeros((T, 16, 16, 3), np.uint8),
            state=np.stack([t + 10 * e, -t, t * 0, t], 1),
            action=np.stack([t, 2 * t, 3 * t + e], 1),
            timestamp=t / 20.0,
            audio=np.zeros((2, T * 800), np.float32),
            audio_index=(np.arange(T) + 1) * 800,
        )
    n = Normalizer().fit(store)
    assert torch.equal(n.state_min, torch.tensor([0.0, -5.0, 0.0, 0.0]))
    assert torch.equal(n.state_max, torch.tensor([15.0, 0.0, 0.0, 5.0]))
    ds = ObservationWindows(store, ObservationSpec(image_size=16, state_dim=2), ActionSpec(), episodes=[0],
                            silent_audio=True)  # this store has no sound; the normaliser does not need any
    n = Normalizer({"state": 2, "action": 3}).fit(ds)  # only the selected episodes, only the spec's dims
    assert torch.equal(n.state_max, torch.tensor([3.0, 0.0]))
    assert torch.equal(n.action_max, torch.tensor([3.0, 6.0, 9.0]))


@settings(max_examples=50, deadline=None)
@given(arrays(np.float32, st.tuples(st.integers(1, 20), st.just(3)), elements=st.floats(-1e3, 1e3, width=32)))
def test_fitted_data_lands_in_range_and_round_trips(x):
    n = Normalizer({"action": 3}).fit({"action": x})
    y = n.normalize("action", x)
    flat = (x.max(0) - x.min(0)) < 1e-4
    assert torch.all(y[:, ~torch.from_numpy(flat)].abs() <= 1 + 1e-5)
    assert torch.all(y[:, torch.from_numpy(flat)].abs() <= 1e-4)
    torch.testing.assert_close(n.unnormalize("action", y), torch.from_numpy(x), atol=1e-3, rtol=1e-5)


def test_normalising_reads_no_value_back_from_the_device(monkeypatch):
    """On a GPU, reading a buffer's value (.item()) waits for the device's queue: the fitted flag is kept on the
    host, set by fit() and by loading a state dict, so normalize/unnormalize never read one."""
    n, state, _ = fitted()
    fresh = Normalizer({"state": n.dims["state"], "action": n.dims["action"]})
    fresh.load_state_dict(n.state_dict())

    def no_reads(self):
        raise AssertionError("a value was read back from a tensor")

    monkeypatch.setattr(torch.Tensor, "item", no_reads)
    for norm in (n, fresh):
        x = norm.normalize("state", torch.as_tensor(state[:4], dtype=torch.float32))
        norm.unnormalize("state", x)


def test_the_fitted_flag_follows_every_kind_of_load():
    n, _, _ = fitted()
    unfitted = Normalizer({"state": n.dims["state"], "action": n.dims["action"]})
    target = Normalizer({"state": n.dims["state"], "action": n.dims["action"]})
    target.load_state_dict(n.state_dict())
    assert target.is_fitted
    target.load_state_dict(unfitted.state_dict())  # an unfitted state over a fitted one
    assert not target.is_fitted
    target.load_state_dict({k: v.clone() for k, v in n.state_dict().items()}, assign=True)
    assert target.is_fitted
    partial = {k: v for k, v in unfitted.state_dict().items() if k != "fitted"}
    target.load_state_dict(partial, strict=False)  # no flag in it: the flag stays
    assert target.is_fitted
    bad_flag = {**n.state_dict(), "fitted": torch.tensor([False, False])}
    with pytest.raises(RuntimeError, match="size mismatch"):
        target.load_state_dict(bad_flag)
    assert target.is_fitted and bool(target.fitted)  # a flag that could not load changed nothing
    wrong = {**unfitted.state_dict(), "state_min": torch.zeros(n.dims["state"] + 1)}
    with pytest.raises(RuntimeError, match="size mismatch"):
        target.load_state_dict(wrong)
    assert target.is_fitted == bool(target.fitted) is False  # torch loads the other keys: the flag says so too
    with torch.device("meta"):
        meta = Normalizer({"state": n.dims["state"], "action": n.dims["action"]})
    meta.load_state_dict(n.state_dict(), assign=True)
    assert meta.is_fitted
