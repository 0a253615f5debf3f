"""Host clocks for the control loop: the real one (monotonic, sleeps) and a simulated one (jumps, never sleeps).

Every device stamps what it delivers with the loop's clock, so a fake device driven by the simulator and a real
one are read the same way.
"""

from __future__ import annotations

import time


class RealClock:
    """``time.monotonic``; ``sleep_until`` sleeps (a target in the past returns at once)."""

    def now(self) -> float:
        return time.monotonic()

    def sleep_until(self, t: float) -> None:
        dt = t - time.monotonic()
        if dt > 0:
            time.sleep(dt)

    def wait(self, seconds: float) -> None:
        time.sleep(max(0.0, seconds))


class SimClock:
    """Simulated time: ``sleep_until`` moves time forward instantly, so a simulated episode runs as fast as it can."""

    def __init__(self, start: float = 0.0):
        self.t = float(start)

    def now(self) -> float:
        return self.t

    def sleep_until(self, t: float) -> None:
        self.t = max(self.t, float(t))

    def wait(self, seconds: float) -> None:
        self.t += max(0.0, float(seconds))
