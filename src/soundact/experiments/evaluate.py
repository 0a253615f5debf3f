"""Closed-loop evaluation of a policy on the simulator's evaluation settings: SR and PSR.

Each setting is a fixed, seeded list of scenarios (see :mod:`soundact.sim.scenarios`), so two policies are
always compared on the same episodes. The policy runs through :class:`PolicyRunner`, exactly as on a robot.
"""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from ..precision import inference_precision
from ..runtime.runner import PolicyRunner
from ..settings import ALL_SETTINGS, SETTINGS  # noqa: F401  (SETTINGS re-exported: callers import it from here)

log = logging.getLogger(__name__)


@dataclass
class EpisodeOutcome:
    scenario: str
    seed: int
    success: bool
    precise_success: bool
    steps: int
    # where a miss ended (empty for reports written before these were recorded, and for real rigs): what the tip
    # pressed on, in order with repeats collapsed, and its final distance to the clock and to the decoy
    presses: list[str] = field(default_factory=list)
    tip_to_clock_m: float | None = None
    tip_to_decoy_m: float | None = None
    # the memory settings' timeline, in control steps (None where it does not apply): the arm's release, the last
    # step with the clock's direct sound, the first step with the clock in the camera's view; the silence the
    # policy had to bridge is first_in_view_step - sound_end_step
    hold_steps: int = 0
    sound_end_step: int | None = None
    first_in_view_step: int | None = None
    # the side (left / right) the tip first moved FIRST_SIDE_M towards across the table; None if it never did.
    # In the memory settings it says whether the policy chose the clock's side, apart from reaching it
    first_side: str | None = None
    # where the tip ended relative to the clock, (x, y) in m: x along the table away from the robot (the camera's
    # depth at the start pose), y across it (+: left). Says whether a miss was in depth or to the side
    tip_from_clock_xy_m: list[float] | None = None


FIRST_SIDE_M = 0.05


class EpisodeWatch:
    """What an episode's record notes along the way, for the evaluation and a sim rig alike: the first step the
    clock is in the camera's view, and the side the tip first moved ``FIRST_SIDE_M`` towards (+y is the left)."""

    def __init__(self, env, info: dict):
        self.start_y = float(env.tip[1])
        self.first_in_view_step: int | None = 0 if info["clock_in_view"] else None
        self.first_side: str | None = None

    def step(self, env, info: dict, steps: int) -> None:
        if self.first_in_view_step is None and info["clock_in_view"]:
            self.first_in_view_step = steps
        y = float(env.tip[1])
        if self.first_side is None and abs(y - self.start_y) > FIRST_SIDE_M:
            self.first_side = "left" if y > self.start_y else "right"


@dataclass
class EvalReport:
    setting: str
    episodes: list[EpisodeOutcome] = field(default_factory=list)

    @property
    def sr(self) -> float:
        return float(np.mean([e.success for e in self.episodes])) if self.episodes else float("nan")

    @property
    def psr(self) -> float:
        return float(np.mean([e.precise_success for e in self.episodes])) if self.episodes else float("nan")

    def to_json(self) -> dict:
        return {"setting": self.setting, "sr": self.sr, "psr": self.psr, "episodes": [asdict(e) for e in self.episodes]}


def _where_it_ended(env, scenario) -> tuple[list[str], float, float | None]:
    pressed = env.presses
    presses = [p for i, p in enumerate(pressed) if i == 0 or p != pressed[i - 1]]
    tip = env.tip[:2]

    def dist(xy) -> float:
        return round(float(np.linalg.norm(tip - np.asarray(xy))), 4)

    return presses, dist(scenario.clock_xy), None if scenario.decoy_xy is None else dist(scenario.decoy_xy)


def _scenario_label(s) -> str:
    return str(getattr(s, "name", None) or getattr(s, "label", None) or s)


def episode_outcome(env, scenario, info: dict, steps: int, first_in_view_step: int | None,
                    first_side: str | None = None) -> EpisodeOutcome:
    """One episode's record from the env at its end (its final ``info``): the evaluation and a sim rig's run
    (``soundact run --rig sim.yaml``) write the same record."""
    offset = [round(float(v), 4) for v in np.asarray(env.tip[:2]) - np.asarray(scenario.clock_xy)]
    return EpisodeOutcome(_scenario_label(scenario), int(scenario.seed), bool(info["success"]),
                          bool(info["precise_success"]), steps, *_where_it_ended(env, scenario),
                          env.hold_steps, env.sound_end_step, first_in_view_step, first_side,
                          tip_from_clock_xy_m=offset)


def save_gif(frames: list[np.ndarray], path: Path, fps: int = 20) -> None:
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    images = [Image.fromarray(f) for f in frames]
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)


# -- episode video with its sound -----------------------------------------------------------------------------
METER_FLOOR_DB = -60.0  # the bottom of the level meters (dBFS)
VIDEO_MIN_HEIGHT = 256  # the wrist view is scaled up (nearest) to at least this, so the meters are readable


def block_levels_db(block: np.ndarray) -> np.ndarray:
    """RMS level of each channel of an audio block ``[C, n]`` in dBFS, floored at :data:`METER_FLOOR_DB`."""
    rms = np.sqrt(np.mean(np.square(np.asarray(block, dtype=np.float64)), axis=-1))
    return np.maximum(20 * np.log10(np.maximum(rms, 1e-12)), METER_FLOOR_DB)


def _pyav() -> Any:
    """PyAV, or None where it is not installed (it comes with the bridges extra)."""
    try:
        import av
    except ImportError:
        return None
    return av


def draw_meters(frame: np.ndarray, levels_db: Sequence[float] | np.ndarray) -> np.ndarray:
    """The frame scaled up (nearest) with a panel of one vertical level bar per channel on its right
    (L, R: green, yellow above -12 dBFS, red above -3), marked every 12 dB; even sizes, as H.264 needs."""
    from PIL import Image, ImageDraw

    h, w = frame.shape[:2]
    k = max(1, -(-VIDEO_MIN_HEIGHT // h))
    img = np.repeat(np.repeat(np.asarray(frame, dtype=np.uint8), k, axis=0), k, axis=1)
    H, W = img.shape[:2]
    bar, gap = max(8, H // 16), max(4, H // 48)
    panel_w = len(levels_db) * (bar + gap) + gap
    out_w, out_h = W + panel_w + (W + panel_w) % 2, H + H % 2
    canvas = Image.new("RGB", (out_w, out_h), (16, 16, 16))
    canvas.paste(Image.fromarray(img), (0, 0))
    draw = ImageDraw.Draw(canvas)
    top, bottom = 14, H - 4  # room for the channel letters above the bars
    span = bottom - top
    y_of = lambda db: bottom - span * (db - METER_FLOOR_DB) / -METER_FLOOR_DB  # noqa: E731
    for i, db in enumerate(levels_db):
        x0 = W + gap + i * (bar + gap)
        draw.rectangle([x0, top, x0 + bar - 1, bottom], fill=(40, 40, 40))
        for lo, hi, colour in ((METER_FLOOR_DB, -12.0, (40, 200, 60)), (-12.0, -3.0, (230, 200, 40)),
                               (-3.0, 0.0, (230, 50, 40))):
            if db > lo:
                y_top = int(round(y_of(min(db, hi))))
                draw.rectangle([x0, y_top, x0 + bar - 1, int(round(y_of(lo)))], fill=colour)
        for mark in range(int(METER_FLOOR_DB) + 12, 0, 12):
            y = int(round(y_of(mark)))
            draw.line([x0, y, x0 + bar - 1, y], fill=(0, 0, 0))
        draw.text((x0 + bar // 2 - 3, 1), "LR"[i] if len(levels_db) == 2 else str(i), fill=(230, 230, 230))
    return np.asarray(canvas)


def save_video(
    frames: list[np.ndarray], path: str | Path, fps: float = 20, audio: list[np.ndarray] | None = None,
    audio_rate: int | None = None,
) -> Path:
    """Save an episode: an mp4 (H.264 and the stereo track as AAC, level meters on the frames) when PyAV is
    installed and ``path`` does not end in ``.gif``; else a GIF of the frames alone. Returns the file written
    (``path``, or ``path`` with a ``.gif`` suffix where PyAV is missing).

    ``audio``: one block ``[C, n]`` per frame, the sound that reached the microphones up to that frame (the
    simulator's observation blocks), at ``audio_rate``.
    """
    path = Path(path)
    if not frames:
        raise ValueError(f"no frames to save in {path}")
    if audio is not None and len(audio) != len(frames):
        raise ValueError(f"{len(frames)} frames but {len(audio)} audio blocks: one block per frame")
    av = _pyav()
    if path.suffix.lower() == ".gif" or av is None:
        if av is None and path.suffix.lower() != ".gif":
            path = path.with_suffix(".gif")
            log.warning("PyAV is not installed (pip install av): the episode is saved as a GIF without sound, %s",
                        path)
        save_gif(frames, path, fps=int(round(fps)))
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp-{os.getpid()}{path.suffix}")  # never a half-written video at path
    try:
        _write_mp4(av, frames, tmp, fps, audio, audio_rate)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def _write_mp4(av, frames, path: Path, fps: float, audio, audio_rate) -> None:
    from fractions import Fraction

    levels = [block_levels_db(b) for b in audio] if audio is not None else None
    first = draw_meters(frames[0], levels[0]) if levels else frames[0]
    h, w = first.shape[:2]
    with av.open(str(path), mode="w") as out:
        codec = "libx264" if "libx264" in av.codecs_available else "mpeg4"
        vs = out.add_stream(codec, rate=Fraction(fps).limit_denominator(1000))
        vs.width, vs.height, vs.pix_fmt = w + w % 2, h + h % 2, "yuv420p"
        if codec == "libx264":
            vs.options = {"crf": "18"}
        a_s = None
        if audio is not None:
            channels = int(np.asarray(audio[0]).shape[0])
            a_s = out.add_stream("aac", rate=int(audio_rate))
            a_s.layout = "stereo" if channels == 2 else "mono" if channels == 1 else f"{channels}c"
        for i, frame in enumerate(frames):
            img = draw_meters(frame, levels[i]) if levels else np.asarray(frame, dtype=np.uint8)
            if img.shape[0] % 2 or img.shape[1] % 2:
                img = np.pad(img, ((0, img.shape[0] % 2), (0, img.shape[1] % 2), (0, 0)))
            for packet in vs.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="rgb24")):
                out.mux(packet)
        for packet in vs.encode():
            out.mux(packet)
        if a_s is not None:
            track = np.clip(np.concatenate([np.asarray(b, dtype=np.float32) for b in audio], axis=1), -1.0, 1.0)
            step = 1024  # AAC's frame size
            for start in range(0, track.shape[1], step):
                chunk = np.ascontiguousarray(track[:, start:start + step])
                af = av.AudioFrame.from_ndarray(chunk, format="fltp", layout=a_s.layout.name)
                af.sample_rate, af.pts = int(audio_rate), start
                for packet in a_s.encode(af):
                    out.mux(packet)
            for packet in a_s.encode():
                out.mux(packet)


def evaluate(
    policy,
    setting: str,
    *,
    image_size: int | None = None,
    n_action_steps: int | None = None,
    max_episodes: int | None = None,
    video: str | Path | None = None,
    device: str = "cpu",
    progress: bool = True,
    precision: str | None = None,
    max_episode_steps: int | None = None,
    scenarios: list | None = None,
    runner: PolicyRunner | None = None,
) -> EvalReport:
    """Run ``policy`` on every scenario of ``setting``; ``video`` saves the first episode (:func:`save_video`:
    an mp4 with the stereo track and level meters, or a GIF of the wrist view for a ``.gif`` path or without PyAV).

    ``max_episode_steps`` shortens the time limit (tests only: the paper's limit is the env's 280 steps).
    ``scenarios`` replaces the setting's fixed list (e.g. more episodes drawn like the training ones, for a
    tighter estimate than the paper's ten); the setting still names the report and configures the env.
    ``runner`` replaces the synchronous :class:`PolicyRunner` built here (e.g. an ``AsyncPolicyRunner`` with an
    injected delay); it must run ``policy`` at the simulator's audio rate, and ``device`` and ``precision`` are
    then its own.
    """
    from ..sim import RingOffEnv
    from ..sim.scenarios import scenario_set
    from ..sim.sounds import FS as SIM_AUDIO_RATE

    if setting not in ALL_SETTINGS:
        raise ValueError(f"unknown evaluation setting {setting!r}; settings: {', '.join(ALL_SETTINGS)}")
    scenarios = scenario_set(setting) if scenarios is None else list(scenarios)
    if max_episodes is not None:
        scenarios = scenarios[:max_episodes]
    env_kwargs: dict[str, Any] = {"max_episode_steps": max_episode_steps} if max_episode_steps else {}
    choice = inference_precision(policy.spec.training.precision, device, precision)
    log.info("eval %s: %s", setting, choice.describe())
    env = RingOffEnv(setting=setting, image_size=image_size or policy.spec.observation.image_size, **env_kwargs)
    if runner is None:
        runner = PolicyRunner(policy, audio_rate=SIM_AUDIO_RATE, n_action_steps=n_action_steps, device=device,
                              autocast_bf16=choice.bf16)
    elif runner.policy is not policy:
        raise ValueError("evaluate: the runner given runs another policy than the one to evaluate")
    report = EvalReport(setting)
    try:
        for i, sc in enumerate(tqdm(scenarios, desc=f"eval {setting}", disable=not progress, unit="ep")):
            report.episodes.append(_play_episode(env, runner, sc, video if i == 0 else None))
    finally:
        env.close()
    return report


def _play_episode(env, runner: PolicyRunner, sc, video: str | Path | None):
    """One scenario to its end; its outcome. With ``video``, the episode is saved there: each frame with the
    audio block the policy heard with it."""
    from ..sim.env import CONTROL_RATE
    from ..sim.sounds import FS as SIM_AUDIO_RATE

    obs, info = env.reset(seed=sc.seed, options={"scenario": sc})
    if getattr(getattr(runner, "memory", None), "privileged", ()):  # an oracle memory: the scenario's ground truth
        runner.reset(privileged={"clock_xy": [float(v) for v in sc.clock_xy]})
    else:
        runner.reset()
    frames, sound = ([obs["image"]], [obs["audio"]]) if video else ([], [])
    steps, done = 0, False
    watch = EpisodeWatch(env, info)
    while not done:
        obs, _, terminated, truncated, info = env.step(runner.select_action(obs))
        steps += 1
        done = terminated or truncated
        watch.step(env, info, steps)
        if video:
            frames.append(obs["image"])
            sound.append(obs["audio"])
    outcome = episode_outcome(env, sc, info, steps, watch.first_in_view_step, watch.first_side)
    if video:
        written = save_video(frames, video, fps=CONTROL_RATE, audio=sound, audio_rate=SIM_AUDIO_RATE)
        log.info("episode video: %s", written)
    return outcome


def write_report(report: EvalReport, path: str | Path) -> None:
    Path(path).write_text(json.dumps(report.to_json(), indent=2))
