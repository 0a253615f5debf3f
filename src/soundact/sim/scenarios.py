"""Episode scenarios: where the clock, the robot, the distractor sounds, the decoy and the clutter are.

A :class:`Scenario` is plain data, fully determined by its fields; its ``seed`` also seeds the sound synthesis, so
``env.reset(seed=s.seed, options={"scenario": s})`` gives the same episode every time. The four evaluation settings
of the paper are fixed, named sets of ten (:func:`scenario_set`); training scenarios come from
:func:`sample_training_scenario` (the in-distribution distribution) and any setting's distribution from
:func:`sample_scenario`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from ..settings import ALL_SETTINGS, HOLD_SILENCE_S, MEMORY_SETTINGS
from . import scene
from .errors import SimError
from .sounds import DISTRACTOR_KINDS

SIDES = ("left", "right")

# The paper: the clock is uniformly placed in a 40 cm x 20 cm region on the left or the right, outside the camera's
# initial view. Here 40 cm along x (depth) and 20 cm across, starting 30 cm to the side of the start pose: the
# camera's view at the start ends 26 cm to the side, so the clock starts unseen and comes into view as soon as the
# arm has moved across to it, whatever its depth.
CLOCK_REGION_X = (0.32, 0.72)
CLOCK_REGION_ABS_Y = (0.30, 0.50)
EE_START = (0.42, 0.0, 0.25)
# random initial poses: 15 cm (x) by 80 cm (y), as in the paper
RANDOM_INIT_X = (0.30, 0.45)
RANDOM_INIT_Y = (-0.40, 0.40)

_SET_BASE_SEEDS = {"in_distribution": 1_000_000, "unseen_distractors": 2_000_000, "clutter_decoy": 3_000_000,
                   "random_init": 4_000_000, "sound_stops_0.5s": 5_000_000, "sound_stops_1s": 5_100_000,
                   "sound_stops_2s": 5_200_000, "single_beep": 5_300_000, "stops_with_distractor": 5_400_000}
# the memory settings' sounds: how long the alarm rings before it stops, and the single beep's length and onset
SOUND_STOPS_S = {"sound_stops_0.5s": 0.5, "sound_stops_1s": 1.0, "sound_stops_2s": 2.0, "stops_with_distractor": 1.0}
SINGLE_BEEP_S = (0.15, 0.30)
SINGLE_BEEP_ONSET_S = (0.0, 0.4)  # uniform within one executed action chunk (8 steps at 20 Hz)


@dataclass(frozen=True)
class Distractor:
    """A sound source other than the clock: one of the synthetic kinds (or a WAV clip for it), placed in the room."""

    kind: str
    position: tuple[float, float, float]
    level_db: float = 0.0  # relative to the clock's level


@dataclass(frozen=True)
class ClutterObject:
    """A visual distractor on the table: a box (half sizes x, y, z) or a cylinder (radius, unused, half height)."""

    shape: str
    position: tuple[float, float]
    size: tuple[float, float, float]
    rgba: tuple[float, float, float, float]


@dataclass(frozen=True)
class Scenario:
    seed: int
    setting: str
    clock_xy: tuple[float, float]
    ee_start: tuple[float, float, float] = EE_START
    distractors: tuple[Distractor, ...] = ()
    decoy_xy: tuple[float, float] | None = None
    clutter: tuple[ClutterObject, ...] = ()
    clock_level_db: float = 0.0
    name: str = ""
    notes: tuple[str, ...] = field(default=())
    # beyond the paper (the memory settings): the alarm goes silent this long after its first beep reaches the
    # microphones; or it sounds one beep of beep_s seconds, beep_onset_s into the episode; and the arm is held still
    # until the clock has been silent for hold_silence_s (0: no hold, the paper's settings)
    clock_stop_s: float | None = None
    beep_s: float | None = None
    beep_onset_s: float = 0.0
    hold_silence_s: float = 0.0

    @property
    def clock_side(self) -> str:
        return "left" if self.clock_xy[1] > 0 else "right"

    def validate(self) -> Scenario:
        """Raise SimError naming the field that is wrong; return self when all is well. One function on purpose:
        one check per field, in the fields' order."""
        where = f"scenario {self.name or self.seed!r}"
        if not isinstance(self.seed, (int, np.integer)) or isinstance(self.seed, bool) or self.seed < 0:
            raise SimError(f"{where}: seed must be a non-negative int, got {self.seed!r}")
        if self.setting not in ALL_SETTINGS:
            raise SimError(f"{where}: setting must be one of {', '.join(ALL_SETTINGS)}, got {self.setting!r}")
        if self.clock_stop_s is not None and not (0.05 <= self.clock_stop_s <= 10.0):
            raise SimError(f"{where}: clock_stop_s must be in [0.05, 10] s, got {self.clock_stop_s!r}")
        if self.beep_s is not None and not (0.02 <= self.beep_s <= 1.0):
            raise SimError(f"{where}: beep_s must be in [0.02, 1] s, got {self.beep_s!r}")
        if not (0.0 <= self.beep_onset_s <= 5.0):
            raise SimError(f"{where}: beep_onset_s must be in [0, 5] s, got {self.beep_onset_s!r}")
        if self.beep_s is not None and self.clock_stop_s is not None:
            raise SimError(f"{where}: beep_s (one beep) and clock_stop_s (an alarm that stops) exclude each other")
        if not (0.0 <= self.hold_silence_s <= 10.0):
            raise SimError(f"{where}: hold_silence_s must be in [0, 10] s, got {self.hold_silence_s!r}")
        if self.hold_silence_s and self.clock_stop_s is None and self.beep_s is None:
            raise SimError(f"{where}: hold_silence_s needs a sound that ends (clock_stop_s or beep_s)")
        _check_on_table(self.clock_xy, scene.CLOCK_HALF, f"{where}: clock_xy")
        if abs(self.clock_xy[1]) < 1e-6:
            raise SimError(f"{where}: clock_xy y must be left (> 0) or right (< 0) of the centre line, got 0")
        p = np.asarray(self.ee_start, dtype=float)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise SimError(f"{where}: ee_start must be (x, y, z) in metres, got {self.ee_start!r}")
        lo, hi = scene.WORKSPACE_LOW, scene.WORKSPACE_HIGH
        if np.any(p < lo) or np.any(p > hi) or p[2] < scene.CLUTTER_MAX_HEIGHT + 0.05:
            raise SimError(
                f"{where}: ee_start {p.tolist()} is outside the start workspace x {lo[0]}..{hi[0]}, y {lo[1]}..{hi[1]}, "
                f"z {scene.CLUTTER_MAX_HEIGHT + 0.05:.2f}..{hi[2]} m"
            )
        for i, d in enumerate(self.distractors):
            if d.kind not in DISTRACTOR_KINDS:
                raise SimError(
                    f"{where}: distractors[{i}].kind must be one of {', '.join(DISTRACTOR_KINDS)}, got {d.kind!r}"
                )
            pos = np.asarray(d.position, dtype=float)
            if pos.shape != (3,) or not np.all(np.isfinite(pos)):
                raise SimError(f"{where}: distractors[{i}].position must be (x, y, z) in metres, got {d.position!r}")
            if not (-40.0 <= d.level_db <= 20.0):
                raise SimError(f"{where}: distractors[{i}].level_db must be in [-40, 20] dB, got {d.level_db!r}")
        if self.decoy_xy is not None:
            _check_on_table(self.decoy_xy, scene.CLOCK_HALF, f"{where}: decoy_xy")
            if _overlap(self.decoy_xy, scene.CLOCK_HALF[:2], self.clock_xy, scene.CLOCK_HALF[:2]):
                raise SimError(f"{where}: decoy_xy {self.decoy_xy} overlaps the clock at {self.clock_xy}")
        n_box = sum(o.shape == "box" for o in self.clutter)
        n_cyl = sum(o.shape == "cylinder" for o in self.clutter)
        if n_box > scene.N_CLUTTER_BOXES or n_cyl > scene.N_CLUTTER_CYLINDERS:
            raise SimError(
                f"{where}: clutter has {n_box} boxes and {n_cyl} cylinders; the scene has slots for "
                f"{scene.N_CLUTTER_BOXES} and {scene.N_CLUTTER_CYLINDERS}"
            )
        for i, o in enumerate(self.clutter):
            if o.shape not in ("box", "cylinder"):
                raise SimError(f"{where}: clutter[{i}].shape must be 'box' or 'cylinder', got {o.shape!r}")
            if len(o.size) != 3 or min(o.size) <= 0 or 2 * o.size[2] > scene.CLUTTER_MAX_HEIGHT:
                raise SimError(
                    f"{where}: clutter[{i}].size must be three positive half sizes, at most "
                    f"{scene.CLUTTER_MAX_HEIGHT / 2} high, got {o.size!r}"
                )
            _check_on_table(o.position, o.size[:2], f"{where}: clutter[{i}].position")
            if _overlap(o.position, _half_xy(o), self.clock_xy, scene.CLOCK_HALF[:2] + 0.02):
                raise SimError(f"{where}: clutter[{i}] at {o.position} overlaps the clock at {self.clock_xy}")
        return self


def _half_xy(o: ClutterObject) -> np.ndarray:
    return np.array([o.size[0], o.size[0]]) if o.shape == "cylinder" else np.array(o.size[:2])


def _overlap(a_xy, a_half, b_xy, b_half) -> bool:
    return bool(np.all(np.abs(np.asarray(a_xy) - np.asarray(b_xy)) < np.asarray(a_half) + np.asarray(b_half)))


def _check_on_table(xy, half, what: str) -> None:
    xy = np.asarray(xy, dtype=float)
    if xy.shape != (2,) or not np.all(np.isfinite(xy)):
        raise SimError(f"{what} must be (x, y) in metres, got {xy.tolist()!r}")
    (x0, x1), (y0, y1) = scene.TABLE_X, scene.TABLE_Y
    if xy[0] - half[0] < x0 or xy[0] + half[0] > x1 or xy[1] - half[1] < y0 or xy[1] + half[1] > y1:
        raise SimError(f"{what} {xy.tolist()} puts it (partly) off the table (x {x0}..{x1}, y {y0}..{y1} m)")
    lo, hi = scene.WORKSPACE_LOW, scene.WORKSPACE_HIGH
    if not (lo[0] <= xy[0] <= hi[0] and lo[1] <= xy[1] <= hi[1]):
        raise SimError(f"{what} {xy.tolist()} is outside the arm's reach (x {lo[0]}..{hi[0]}, y {lo[1]}..{hi[1]} m)")


def check_region(region) -> tuple[tuple[float, float], tuple[float, float]]:
    """Validate a clock region ((x0, x1), (|y|0, |y|1)): mirrored left/right, on the table and in reach."""
    try:
        (x0, x1), (y0, y1) = region
        x0, x1, y0, y1 = (float(v) for v in (x0, x1, y0, y1))
    except (TypeError, ValueError):
        raise SimError(f"clock_region must be ((x_min, x_max), (abs_y_min, abs_y_max)) in metres, got {region!r}") from None
    if not (x0 < x1 and 0 < y0 < y1) or not all(math.isfinite(v) for v in (x0, x1, y0, y1)):
        raise SimError(f"clock_region needs x_min < x_max and 0 < abs_y_min < abs_y_max, got {region!r}")
    for x in (x0, x1):
        for y in (y0, y1, -y0, -y1):
            _check_on_table((x, y), scene.CLOCK_HALF, f"clock_region {region!r}: its corner")
    return (x0, x1), (y0, y1)


# -- sampling ----------------------------------------------------------------------------------------------------------
def _rng(seed: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), 0x51A7]))


def _clock_xy(rng, side: str, region) -> tuple[float, float]:
    (x0, x1), (y0, y1) = region
    sign = 1.0 if side == "left" else -1.0
    return (float(rng.uniform(x0, x1)), sign * float(rng.uniform(y0, y1)))


def _level(rng) -> float:
    return float(rng.uniform(-3.0, 3.0))  # clocks differ in loudness; absolute level must not be the cue


def sample_training_scenario(seed: int, side: str | None = None, region=None) -> Scenario:
    """An in-distribution episode (the training distribution): clock left or right in the region, nominal start."""
    rng = _rng(seed)
    side = side or SIDES[int(rng.integers(0, 2))]
    region = check_region(region) if region is not None else (CLOCK_REGION_X, CLOCK_REGION_ABS_Y)
    x, y, z = (float(v) for v in np.asarray(EE_START) + [rng.uniform(-0.01, 0.01), rng.uniform(-0.01, 0.01), 0.0])
    start = (x, y, z)
    return Scenario(int(seed), "in_distribution", _clock_xy(rng, side, region), start, clock_level_db=_level(rng))


def _distractor_position(rng, side: str) -> tuple[float, float, float]:
    """Off to one side: on the far part of the table, at a desk beside it, or a person standing there."""
    sign = 1.0 if side == "left" else -1.0
    return (float(rng.uniform(0.2, 1.2)), sign * float(rng.uniform(0.55, 1.2)), float(rng.uniform(0.0, 0.5)))


def _clutter(rng, avoid: list[tuple[tuple[float, float], np.ndarray]], n: int) -> tuple[ClutterObject, ...]:
    colours = [(0.9, 0.8, 0.2, 1), (0.2, 0.7, 0.3, 1), (0.6, 0.3, 0.7, 1), (0.95, 0.55, 0.1, 1), (0.9, 0.9, 0.9, 1),
               (0.3, 0.3, 0.35, 1), (0.5, 0.35, 0.2, 1), (0.1, 0.6, 0.6, 1), (0.95, 0.6, 0.7, 1)]
    out: list[ClutterObject] = []
    n_box = n_cyl = 0
    for _ in range(400):
        if len(out) >= n:
            break
        shape = "box" if (rng.random() < 0.55 and n_box < scene.N_CLUTTER_BOXES) or n_cyl >= scene.N_CLUTTER_CYLINDERS else "cylinder"
        if shape == "box":
            size = (float(rng.uniform(0.015, 0.05)), float(rng.uniform(0.015, 0.05)), float(rng.uniform(0.01, 0.06)))
        else:
            r = float(rng.uniform(0.015, 0.04))
            size = (r, r, float(rng.uniform(0.02, 0.07)))
        xy = (float(rng.uniform(0.22, 0.85)), float(rng.uniform(-0.7, 0.7)))
        obj = ClutterObject(shape, xy, size, colours[int(rng.integers(0, len(colours)))])
        half = _half_xy(obj)
        if any(_overlap(xy, half, a_xy, a_half + 0.015) for a_xy, a_half in avoid):
            continue
        avoid.append((xy, half))
        out.append(obj)
        n_box += shape == "box"
        n_cyl += shape == "cylinder"
    return tuple(out)


def sample_scenario(setting: str, seed: int, side: str | None = None, region=None, distractor: str | None = None,
                    distractor_side: str | None = None, start: str | None = None) -> Scenario:
    """One episode of ``setting``'s distribution, determined by ``seed`` (and the optional choices)."""
    if setting not in ALL_SETTINGS:
        raise SimError(f"setting must be one of {', '.join(ALL_SETTINGS)}, got {setting!r}")
    base = sample_training_scenario(seed, side=side, region=region)
    rng = _rng(seed + 7_777_777)
    if setting == "in_distribution":
        return base
    if setting in MEMORY_SETTINGS:
        return _memory_scenario(base, setting, rng, distractor)
    if setting == "unseen_distractors":
        kind = distractor or DISTRACTOR_KINDS[int(rng.integers(0, len(DISTRACTOR_KINDS)))]
        if kind not in DISTRACTOR_KINDS:
            raise SimError(f"distractor must be one of {', '.join(DISTRACTOR_KINDS)}, got {kind!r}")
        dside = distractor_side or SIDES[int(rng.integers(0, 2))]
        if dside not in SIDES:
            raise SimError(f"distractor_side must be 'left' or 'right', got {dside!r}")
        d = Distractor(kind, _distractor_position(rng, dside), float(rng.uniform(-3.0, 3.0)))
        return replace(base, setting=setting, distractors=(d,), notes=(f"{kind} from the {dside}",))
    if setting == "clutter_decoy":
        cx, cy = base.clock_xy
        # the decoy sits between the start and the clock, where the arm passes on its way across
        frac = float(rng.uniform(0.40, 0.60))
        decoy = (float(np.clip(cx + rng.uniform(-0.08, 0.08), CLOCK_REGION_X[0], CLOCK_REGION_X[1])), cy * frac)
        if abs(decoy[1] - cy) < 2 * scene.CLOCK_HALF[1] + 0.04:
            decoy = (decoy[0], cy - math.copysign(2 * scene.CLOCK_HALF[1] + 0.04, cy))
        avoid = [(base.clock_xy, scene.CLOCK_HALF[:2] + 0.03), (decoy, scene.CLOCK_HALF[:2] + 0.02)]
        clutter = _clutter(rng, avoid, int(rng.integers(9, 14)))
        return replace(base, setting=setting, decoy_xy=decoy, clutter=clutter)
    # random_init: the start is anywhere over 15 cm x 80 cm
    kind = start or "random"
    cx, cy = base.clock_xy
    z = EE_START[2]
    if kind == "random":
        p = (float(rng.uniform(*RANDOM_INIT_X)), float(rng.uniform(*RANDOM_INIT_Y)), z)
    elif kind == "in_sight":
        # close enough that the clock is already in the image
        for _ in range(100):
            p = (float(rng.uniform(*RANDOM_INIT_X)), float(np.clip(cy - math.copysign(rng.uniform(0.05, 0.15), cy), *RANDOM_INIT_Y)), z)
            if scene.clock_in_view(np.array(p), base.clock_xy, margin_px=10):
                break
    elif kind == "straight_ahead":
        # the clock straight ahead (same y) but too far forward to be seen: the arm must move forward
        cx = float(rng.uniform(0.67, CLOCK_REGION_X[1]))
        cy = float(np.clip(cy, -RANDOM_INIT_Y[1], RANDOM_INIT_Y[1]))
        cy = math.copysign(max(abs(cy), CLOCK_REGION_ABS_Y[0]), cy)
        p = (RANDOM_INIT_X[0], float(np.clip(cy + rng.uniform(-0.02, 0.02), *RANDOM_INIT_Y)), z)
        base = replace(base, clock_xy=(cx, cy))
    else:
        raise SimError(f"start must be 'random', 'in_sight' or 'straight_ahead', got {kind!r}")
    return replace(base, setting=setting, ee_start=p, notes=(f"{kind} start",))


def _memory_scenario(base: Scenario, setting: str, rng: np.random.Generator, distractor: str | None) -> Scenario:
    """A memory setting's episode: the training scenario whose clock stops (or beeps once), the arm held until the
    silence is longer than any audio window (:data:`~soundact.settings.HOLD_SILENCE_S`)."""
    if setting == "single_beep":
        beep = float(rng.uniform(*SINGLE_BEEP_S))
        onset = float(rng.uniform(*SINGLE_BEEP_ONSET_S))
        return replace(base, setting=setting, beep_s=beep, beep_onset_s=onset, hold_silence_s=HOLD_SILENCE_S,
                       notes=(f"one {beep * 1000:.0f} ms beep at {onset:.2f} s",))
    stop = SOUND_STOPS_S[setting]
    out = replace(base, setting=setting, clock_stop_s=stop, hold_silence_s=HOLD_SILENCE_S,
                  notes=(f"the alarm stops {stop:g} s after its first beep",))
    if setting == "stops_with_distractor":
        # a distractor on the other side that keeps sounding after the clock stops: the side the arm should go
        # is then the one where nothing can be heard any more
        kind = distractor or DISTRACTOR_KINDS[int(rng.integers(0, len(DISTRACTOR_KINDS)))]
        if kind not in DISTRACTOR_KINDS:
            raise SimError(f"distractor must be one of {', '.join(DISTRACTOR_KINDS)}, got {kind!r}")
        other = "right" if base.clock_side == "left" else "left"
        d = Distractor(kind, _distractor_position(rng, other), float(rng.uniform(-3.0, 3.0)))
        out = replace(out, distractors=(d,), notes=(*out.notes, f"{kind} from the {other}, sounding throughout"))
    return out


def scenario_set(name: str) -> list[Scenario]:
    """The ten fixed evaluation episodes of a setting (seeds disjoint from any training seed below 1 000 000)."""
    if name not in ALL_SETTINGS:
        raise SimError(f"scenario set must be one of {', '.join(ALL_SETTINGS)}, got {name!r}")
    base = _SET_BASE_SEEDS[name]
    out: list[Scenario] = []
    if name == "unseen_distractors":
        # five types x (from the left, from the right); the clock is on the same side for half of them
        for k, kind in enumerate(DISTRACTOR_KINDS):
            for j, dside in enumerate(SIDES):
                i = 2 * k + j
                side = SIDES[(k + j) % 2]
                s = sample_scenario(name, base + i, side=side, distractor=kind, distractor_side=dside)
                out.append(replace(s, name=f"{name}/{i:02d}-{kind}-{dside}"))
        return out
    for i in range(10):
        side = SIDES[i // 5]  # five left, five right
        if name == "random_init":
            start = {0: "in_sight", 1: "straight_ahead"}.get(i % 5, "random")
            s = sample_scenario(name, base + i, side=side, start=start)
        else:
            s = sample_scenario(name, base + i, side=side)
        out.append(replace(s, name=f"{name}/{i:02d}-{side}"))
    return out
