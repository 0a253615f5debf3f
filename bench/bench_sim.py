"""Simulator speed: ``python bench/bench_sim.py`` is ``soundact sim bench`` (table -> bench/sim_speed.md)."""

from __future__ import annotations

import os
import sys

os.environ.setdefault("OMP_NUM_THREADS", "1")

if __name__ == "__main__":
    from soundact.cli import main

    sys.exit(main(["sim", "bench", *sys.argv[1:]]))
