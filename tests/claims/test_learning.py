"""Claim: every Table I spec's policy is trainable as built: on a fixed handful of simulated windows its loss falls
within a few steps (the matrix's numbers mean nothing for a row that cannot learn).

Eight windows spread over the claims suite's demonstrations; the loss before and after STEPS Adam steps (lr 1e-3,
augmentations on while training) is measured in eval mode under the same fixed draws of diffusion noise and
timestep, so the two numbers differ only by the training.

Measured ratio after / before over seeds 0-2 on an Intel Xeon (2 cores, shared), torch 2.14, tiny profile:
between 0.24 and 0.58 for every spec (worst seeds: log_mel 0.58, av_mono 0.56, ours 0.55, audio_only 0.53,
ours_tokens 0.52; vision_only 0.30-0.35). RATIO_MAX = 0.8 sits above every spec's worst seed; a policy whose gradients do not reach its weights
(the last test) stays at 1.0.
"""

from __future__ import annotations

import pytest

from claims.learning import fit_steps
from helpers import SPECS, tiny_spec

pytestmark = pytest.mark.claims

STEPS = 20
RATIO_MAX = 0.8
# a flow head regresses the velocity a - z, whose noise part no model can predict from x_t at small t: its loss starts
# near 1 + var(a) and falls slowly. Measured for ours_flow (seed 0, AMD EPYC): 1.27 -> 1.16 (0.91) in 20 steps
RATIO_MAX_FLOW = 0.95
SPEC_NAMES = sorted(p.stem for p in SPECS.glob("*.yaml"))


def test_every_table_i_spec_is_covered():
    from soundact.experiments.ablate import TABLE_I

    assert {r.spec for r in TABLE_I} <= set(SPEC_NAMES)


@pytest.mark.parametrize("name", SPEC_NAMES)
def test_the_policy_lowers_its_training_loss(demos, name):
    spec = tiny_spec(name)
    before, after = fit_steps(spec, demos[0], seed=0, steps=STEPS)
    ratio = RATIO_MAX_FLOW if spec.head.name == "flow_unet" else RATIO_MAX
    assert after <= ratio * before, f"{name}: loss {before:.4f} -> {after:.4f} in {STEPS} steps"


@pytest.mark.parametrize("name, ratio", [("ours", RATIO_MAX), ("ours_flow", RATIO_MAX_FLOW)])
def test_the_check_fails_for_a_policy_that_does_not_learn(demos, name, ratio):
    # lr 0: the steps move no weight (only normalisation statistics), so the ratio stays near 1
    before, after = fit_steps(tiny_spec(name), demos[0], seed=0, steps=STEPS, lr=0.0)
    assert not after <= ratio * before
