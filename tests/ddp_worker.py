"""Run by torchrun in test_train.py: train a tiny spec for 3 steps, then record a checksum of the weights."""

import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from helpers import tiny_spec  # noqa: E402
from soundact.train.trainer import train  # noqa: E402

data, run = sys.argv[1], Path(sys.argv[2])
result = train(tiny_spec("audio_only"), data, run, max_steps=3, progress=False, device="cpu")

policy_sum = sum(float(p.double().sum()) for p in result.policy.parameters())
(run / f"rank{os.environ['RANK']}.txt").write_text(f"{result.steps} {policy_sum:.10e}")
