"""Table II (beyond the paper): the audio memories against the memoryless policy and the oracles, in distribution
and in the five memory settings where the clock falls silent before it can be seen (docs/memory.md).

The same matrix machinery as Table I (:mod:`.ablate`): every (spec, seed) trains once on a memory-mix dataset
(``soundact sim collect --memory-mix 0.5``) and is evaluated on every row's setting, the ten fixed episodes plus
fresh ones per seed. The oracle rows read the simulator's ground truth: they bound what a memory can do and are
never a result.
"""

from __future__ import annotations

from ..settings import MEMORY_SETTINGS
from .ablate import Row
from .claims import Claim

OURS, LATCH, GRU = "ours", "memory/ours+bearing_latch", "memory/ours+gru"
LATERAL, ORACLE = "memory/ours+oracle_lateral", "memory/ours+oracle_latch"
METHODS = (
    ("Ours, no memory", OURS),
    ("bearing_latch", LATCH),
    ("gru", GRU),
    ("Oracle: a perfect microphone pair (privileged)", LATERAL),
    ("Oracle: the true position (privileged)", ORACLE),
)
TABLE_II_SETTINGS = ("in_distribution", *MEMORY_SETTINGS)
TABLE_II = [Row(setting, label, spec, setting, None) for setting in TABLE_II_SETTINGS for label, spec in METHODS]

# the targets docs/memory.md sets and the orderings a memory should show, checked as Table I's are (intervals
# apart)
MEMORY_CLAIMS = [
    Claim("(m) 1", "bearing_latch, sound stops after 1 s: SR >= 0.8", "sr", "sound_stops_1s", LATCH, ">=", 0.8),
    Claim("(m) 2", "bearing_latch, single beep: SR >= 0.7", "sr", "single_beep", LATCH, ">=", 0.7),
    *[Claim(f"(m) {3 + i}", f"bearing_latch > no memory in SR, {s}", "sr", s, LATCH, ">", OURS)
      for i, s in enumerate(MEMORY_SETTINGS)],
    *[Claim(f"(m) {8 + i}", f"gru > no memory in SR, {s}", "sr", s, GRU, ">", OURS)
      for i, s in enumerate(MEMORY_SETTINGS)],
    Claim("(m) 13", "in distribution: bearing_latch >= no memory in SR", "sr", "in_distribution", LATCH, ">=", OURS),
]
TITLE = "Table II on the simulator (beyond the paper): audio memory"
CLAIMS_TITLE = "What a memory should show, checked"
