"""all_finite is torch.isfinite(t).all() in one pass, for every dtype the library checks."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from soundact.finite import all_finite

SPECIAL = [float("nan"), float("inf"), float("-inf"), 3.4e38, -3.4e38, 0.0, 1.0]


@settings(max_examples=200, deadline=None)
@given(st.lists(st.sampled_from(SPECIAL) | st.floats(-1e6, 1e6), min_size=1, max_size=40),
       st.sampled_from([torch.float32, torch.bfloat16, torch.float16, torch.float64]))
def test_it_agrees_with_the_elementwise_check(values, dtype):
    t = torch.tensor(values, dtype=torch.float64).to(dtype)
    assert all_finite(t) == bool(torch.isfinite(t).all())


@pytest.mark.parametrize("special", [float("nan"), float("inf"), float("-inf")])
def test_one_bad_value_in_a_training_batch_is_found(special):
    audio = torch.randn(4, 2, 32000)
    assert all_finite(audio)
    audio[3, 1, 31999] = special
    assert not all_finite(audio)


def test_opposite_infinities_and_huge_finite_values():
    assert not all_finite(torch.tensor([float("inf"), float("-inf")]))
    assert all_finite(torch.full((100_000,), 3.4e38))  # would overflow a float32 sum
    assert all_finite(torch.tensor([1e308, 1e308], dtype=torch.float64))  # their sum would overflow: elementwise
    assert all_finite(torch.tensor(np.arange(10)))  # integers are finite
