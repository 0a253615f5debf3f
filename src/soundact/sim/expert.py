"""A scripted demonstrator with privileged state, varied the way a teleoperator varies.

It knows where the ringing clock is but behaves like someone who has only heard it: it stays put until the clock's
first beep reaches the microphones (an episode can start in a silent gap of the alarm's pattern, and nobody can tell
the side before hearing anything), then, after its reaction time, it first moves across towards
the sound, mostly sideways, and only commits to the clock's depth once the clock is in the wrist camera's view
(then it may hesitate a moment); it approaches above the red tag and presses down. Per episode it draws a cruise
speed, a cruise height, a reaction time and an aim point on the tag; per step its velocity carries smooth
(Ornstein-Uhlenbeck) path noise and, now and then, a short pause. It never looks at the decoy, which it can tell
apart only because it is privileged; a policy must use the sound.

``memory_search = "across_first"`` changes the path in the memory settings' episodes only (where the arm is held
while the clock sounds): the expert first goes straight across at the depth ``SEARCH_X`` until it is level with
the clock, and only then along x to it, whether or not it has seen the clock on the way. A policy with a memory
knows the side it heard but not the depth (a left-right pair of microphones heard from one place tells neither
distance nor front from back), and it predicts chunks of actions ahead of what it sees. Imitating the default
paths, diagonal towards the clock once seen and forwards for most clocks, it drifts forwards before it sees the
clock and never sees one behind its start. An L-shaped path depends on the depth only once the camera can show
it. From ``SEARCH_X`` the camera's view spans the clock region's depth. In-distribution episodes keep their
default paths.
"""

from __future__ import annotations

import numpy as np

from . import scene
from .scenarios import CLOCK_REGION_X

# the tip's x from which the wrist camera, at the expert's cruise heights, sees a clock at the region's near edge
# (it sees from about 8 cm behind the tip to 30 cm ahead; a test checks)
SEARCH_X = CLOCK_REGION_X[0] + 0.08
LEVEL_Y = 0.02  # "level with the clock" for the across-first path, m
MEMORY_SEARCHES = ("privileged", "across_first")


class ScriptedExpert:
    """``act(env) -> action``; call ``reset(seed)`` per episode (or let the first ``act`` of an episode do it)."""

    def __init__(self, seed: int | None = None, noise: bool = True, memory_search: str = "privileged"):
        if memory_search not in MEMORY_SEARCHES:
            raise ValueError(f"memory_search must be one of {', '.join(MEMORY_SEARCHES)}, got {memory_search!r}")
        self.noise = noise
        self.memory_search = memory_search
        self._rng = np.random.default_rng(seed)
        self._episode = None  # the scenario object of the episode being played
        self._last_step = -1
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        """Draw the next episode's style; ``seed`` makes it reproducible (else the expert's own generator)."""
        if seed is not None:
            self._rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xE4E27]))
        r = self._rng
        n = self.noise
        self.speed = float(r.uniform(0.4, 0.7)) if n else 0.55  # fraction of max_step
        self.cruise_z = float(r.uniform(0.21, 0.27)) if n else 0.24
        self.reaction = int(r.integers(0, 5)) if n else 0
        self.aim = np.clip(r.normal(0.0, 0.004, 2), -0.008, 0.008) if n else np.zeros(2)
        self.descent = float(r.uniform(0.5, 0.9)) if n else 0.7
        self.hesitate = int(r.integers(0, 4)) if n else 0
        self._ou = np.zeros(2)
        self._pause = 0
        self._hold = 0
        self._seen = False
        self._fresh = True  # style drawn and not yet used

    def act(self, env) -> np.ndarray:
        """One function on purpose: the expert's phases (wait for the beep, the across-first leg, head to the
        sound, approach the seen clock, come down and press) read top to bottom as one script, each returning its
        action."""
        u = env.unwrapped
        if u.scenario is not self._episode or u.steps < self._last_step:
            # a new episode: keep a style drawn by reset() just before, else draw one
            if not self._fresh:
                self.reset()
            self._episode = u.scenario
        self._fresh = False
        self._last_step = u.steps
        max_step = u.max_step
        tip = u.tip
        target = np.asarray(u.scenario.clock_xy, dtype=float) + self.aim
        r = self._rng
        a = np.zeros(3)

        # the reaction time counts from the first beep the microphones pick up; while the arm is held (the memory
        # settings) the operator waits as well, so the recorded actions say "stay" rather than moves that did not happen
        if u.steps < max(u.clock_onset_step + self.reaction, getattr(u, "hold_steps", 0)):
            if self.noise:
                a[:2] = r.normal(0.0, 0.001, 2)  # the operator's hand settling on the controls
            return self._out(a, max_step)

        if self.noise:
            self._ou += -0.3 * self._ou + r.normal(0.0, 0.25, 2)  # smooth, mean-reverting path wobble
            if self._pause == 0 and r.random() < 0.015:
                self._pause = int(r.integers(1, 4))
        if self._pause > 0:
            self._pause -= 1
            return self._out(a, max_step)

        # judged on the nominal 224 px image, so that the expert acts the same whatever size the env renders
        if not self._seen and scene.clock_in_view(tip, u.scenario.clock_xy, margin_px=8, image_size=224):
            self._seen = True
            self._hold = self.hesitate
        if self._seen and self._hold > 0:
            self._hold -= 1
            a[:2] = 0.2 * self.speed * max_step * np.sign(target - tip[:2]) * (np.abs(target - tip[:2]) > 0.01)
            return self._out(a, max_step)

        v = self.speed * max_step
        err = target - tip[:2]
        dist = float(np.linalg.norm(err))
        if self.memory_search == "across_first" and getattr(u, "hold_steps", 0) > 0 and abs(err[1]) > LEVEL_Y:
            # across at the search depth until level with the clock (module docstring), seen or not
            err = np.array([SEARCH_X - tip[0], err[1]])
            heading = float(np.linalg.norm(err))
            a[:2] = min(v, 0.45 * heading + 0.002) * err / max(heading, 1e-9) + 0.08 * v * self._ou
            a[2] = np.clip(self.cruise_z - tip[2], -0.5 * v, 0.5 * v)
            return self._out(a, max_step)
        if not self._seen:
            # heard, not seen: head across to the sound; depth is only guessed until the clock is in view
            dy = err[1]
            dx = err[0] * (1.0 if abs(dy) < 0.1 else 0.3)
            d = np.array([dx, dy])
            n = float(np.linalg.norm(d))
            a[:2] = v * d / n if n > 1e-9 else 0.0
            a[:2] += 0.12 * v * self._ou
            a[2] = np.clip(self.cruise_z - tip[2], -0.5 * v, 0.5 * v)
            return self._out(a, max_step)

        surface = scene.TAG_TOP + scene.TIP_RADIUS
        if dist > 0.006 and tip[2] > surface + 0.03:
            # approach above the tag, slowing down as it gets close
            speed = min(v, 0.45 * dist + 0.002)
            a[:2] = speed * err / max(dist, 1e-9)
            if dist > 0.04:
                a[:2] += 0.08 * v * self._ou
            a[2] = np.clip(self.cruise_z - tip[2], -0.5 * v, 0.5 * v) if dist > 0.08 else -0.3 * v * (dist < 0.04)
            return self._out(a, max_step)

        # over the tag: come down (correcting x, y on the way) and push through the button's travel
        a[:2] = np.clip(0.6 * err, -v, v)
        height = tip[2] - surface
        down = self.descent * max_step
        a[2] = -min(down, height + 0.004) if height > 0.002 else -0.004
        return self._out(a, max_step)

    @staticmethod
    def _out(a: np.ndarray, max_step: float) -> np.ndarray:
        return np.clip(a, -max_step, max_step).astype(np.float32)


def run_episode(env, expert: ScriptedExpert, *, seed: int | None = None, options: dict | None = None,
                expert_seed: int | None = None, record: bool = False):
    """Run one expert episode. Returns the final info and, with ``record``, the per-step observations and actions."""
    obs, info = env.reset(seed=seed, options=options)
    expert.reset(expert_seed if expert_seed is not None else seed)
    steps = []
    while True:
        action = expert.act(env)
        if record:
            steps.append((obs, action))
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    return (info, steps, obs) if record else info
