"""Table I's statistics and the verdicts on the paper's orderings, with made-up counts (fast)."""

from __future__ import annotations

import math

import pytest

from soundact.experiments.claims import CLAIMS, HOLDS, NOISE, NOT_RUN, REVERSED, Claim, Counts, compare, verdicts
from soundact.experiments.stats import sample_std, wilson


def test_sample_std_is_the_papers_ddof_1():
    assert sample_std([0.5, 0.7, 0.9]) == pytest.approx(0.20)  # the paper's PSR 0.70 ± 0.20
    assert sample_std([0.5, 0.7, 0.9]) != pytest.approx(0.1633, abs=1e-3)  # the population std
    assert sample_std([1.0, 1.0, 1.0]) == 0.0
    assert math.isnan(sample_std([0.9]))
    with pytest.raises(ValueError, match="no values"):
        sample_std([])


def test_wilson_matches_known_intervals():
    lo, hi = wilson(8, 10)
    assert (round(lo, 3), round(hi, 3)) == (0.490, 0.943)
    lo, hi = wilson(35, 40)
    assert (round(lo, 2), round(hi, 2)) == (0.74, 0.95)
    lo, hi = wilson(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)
    assert wilson(10, 10)[1] == 1.0 and wilson(10, 10)[0] == pytest.approx(0.7225, abs=1e-4)
    assert all(math.isnan(x) for x in wilson(0, 0))
    with pytest.raises(ValueError, match="k=5, n=4"):
        wilson(5, 4)


def test_compare_reads_apart_intervals_as_a_direction_and_overlap_as_noise():
    assert compare((0.6, 0.9), (0.1, 0.5)) == HOLDS
    assert compare((0.1, 0.5), (0.6, 0.9)) == REVERSED
    assert compare((0.4, 0.7), (0.6, 0.9)) == NOISE
    assert compare((0.91, 0.99), (0.9, 0.9)) == HOLDS and compare((0.85, 0.99), (0.9, 0.9)) == NOISE


def _cells(**rates):
    """(spec, setting) -> Counts from {"spec__setting": (successes, precise, n)}."""
    return {tuple(key.split("__")): Counts(n, k, p) for key, (k, p, n) in rates.items()}


def test_verdicts_with_made_up_counts():
    cells = _cells(ours__in_distribution=(148, 120, 150), audio_only__in_distribution=(60, 10, 150),
                   vision_only__in_distribution=(100, 70, 150), av_mono__in_distribution=(140, 100, 150))
    by_key = {v["claim"]: v for v in verdicts(cells)}
    assert by_key["(a) 1"]["verdict"] == HOLDS  # 0.99 against 0.40
    assert by_key["(a) 2"]["verdict"] == REVERSED  # audio-only 0.40, clearly below vision-only 0.67
    assert by_key["(b)"]["verdict"] == NOISE  # 0.99 against 0.93: intervals overlap
    assert by_key["(c)"]["verdict"] == HOLDS  # PSR 0.80 against 0.07
    assert by_key["(h)"]["verdict"] == HOLDS  # 148/150: the interval's floor is above 0.9
    assert by_key["(d) 1"]["verdict"] == NOT_RUN and by_key["(g)"]["verdict"] == NOT_RUN
    assert "ours 0.99 (148/150;" in by_key["(a) 1"]["left"] and by_key["(h)"]["right"] == "0.90"
    assert len(by_key) == len(CLAIMS)


def test_a_near_difference_is_noise_and_a_far_one_a_direction():
    # 60/150 against 75/150 overlap at 95 %; 30/150 against 75/150 do not: the verdict follows the counts
    near = _cells(audio_only__in_distribution=(60, 0, 150), vision_only__in_distribution=(75, 0, 150))
    far = _cells(audio_only__in_distribution=(30, 0, 150), vision_only__in_distribution=(75, 0, 150))
    claim = [c for c in CLAIMS if c.key == "(a) 2"]
    assert verdicts(near, claim)[0]["verdict"] == NOISE
    assert verdicts(far, claim)[0]["verdict"] == REVERSED


def test_a_threshold_claim_and_ge_claims_need_separation_too():
    below = _cells(ours__in_distribution=(120, 0, 150))  # 0.80, interval under 0.9
    near = _cells(ours__in_distribution=(137, 0, 150))  # 0.91, interval holds 0.9
    h = [c for c in CLAIMS if c.key == "(h)"]
    assert verdicts(below, h)[0]["verdict"] == REVERSED
    assert verdicts(near, h)[0]["verdict"] == NOISE
    ge = [Claim("x", "a >= b", "sr", "s", "a", ">=", "b")]
    assert verdicts(_cells(a__s=(6, 0, 10), b__s=(4, 0, 10)), ge)[0]["verdict"] == NOISE
    assert verdicts(_cells(a__s=(28, 0, 30), b__s=(5, 0, 30)), ge)[0]["verdict"] == HOLDS
    with pytest.raises(ValueError, match="metric must be 'sr' or 'psr'"):
        Counts(1, 1, 1).k("speed")


def test_fresh_episodes_avoid_the_datasets_seeds_and_differ_per_training_seed():
    from soundact.experiments.ablate import fresh_scenarios
    from soundact.sim.scenarios import scenario_set

    first = fresh_scenarios(6, 0)
    taken = {first[0].seed, first[2].seed}
    again = fresh_scenarios(6, 0, exclude=taken)
    assert len(again) == 6 and not taken & {s.seed for s in again}
    assert [s.clock_side for s in again] == ["left", "right"] * 3
    other = fresh_scenarios(6, 1)
    assert not {s.seed for s in first} & {s.seed for s in other}
    fixed = {s.seed for s in scenario_set("in_distribution")}
    assert not fixed & {s.seed for s in first}
    assert all(s.setting == "in_distribution" and s.name.startswith("in_distribution-fresh/") for s in first)
