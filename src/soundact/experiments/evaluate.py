"""Closed-loop evaluation of a policy on the simulator's evaluation settings: SR and PSR.

Each setting is a fixed, seeded list of scenarios (see :mod:`soundact.sim.scenarios`), so two policies are
always compared on the same episodes. The policy runs through :class:`PolicyRunner`, exactly as on a robot.
"""

from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from ..precision import inference_precision
from ..runtime.runner import PolicyRunner

log = logging.getLogger(__name__)

from ..settings import SETTINGS  # noqa: F401  (re-exported: callers import it from here)


@dataclass
class EpisodeOutcome:
    scenario: str
    seed: int
    success: bool
    precise_success: bool
    steps: int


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


def _scenario_label(s) -> str:
    return str(getattr(s, "name", None) or getattr(s, "label", None) or s)


def save_gif(frames: list[np.ndarray], path: Path, fps: int = 20) -> None:
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    images = [Image.fromarray(f) for f in frames]
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)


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
) -> EvalReport:
    """Run ``policy`` on every scenario of ``setting``; ``video`` saves the first episode's wrist view (GIF).

    ``max_episode_steps`` shortens the time limit (tests only: the paper's limit is the env's 280 steps).
    ``scenarios`` replaces the setting's fixed list (e.g. more episodes drawn like the training ones, for a
    tighter estimate than the paper's ten); the setting still names the report and configures the env.
    """
    from ..sim import RingOffEnv
    from ..sim.scenarios import scenario_set
    from ..sim.sounds import FS as SIM_AUDIO_RATE

    if setting not in SETTINGS:
        raise ValueError(f"unknown evaluation setting {setting!r}; settings: {', '.join(SETTINGS)}")
    scenarios = scenario_set(setting) if scenarios is None else list(scenarios)
    if max_episodes is not None:
        scenarios = scenarios[:max_episodes]
    env_kwargs = {"max_episode_steps": max_episode_steps} if max_episode_steps else {}
    choice = inference_precision(policy.spec.training.precision, device, precision)
    log.info("eval %s: %s", setting, choice.describe())
    env = RingOffEnv(setting=setting, image_size=image_size or policy.spec.observation.image_size, **env_kwargs)
    runner = PolicyRunner(policy, audio_rate=SIM_AUDIO_RATE, n_action_steps=n_action_steps, device=device,
                          autocast_bf16=choice.bf16)
    report = EvalReport(setting)
    try:
        for i, sc in enumerate(tqdm(scenarios, desc=f"eval {setting}", disable=not progress, unit="ep")):
            obs, info = env.reset(seed=sc.seed, options={"scenario": sc})
            runner.reset()
            frames = [obs["image"]] if (video and i == 0) else None
            steps, done = 0, False
            while not done:
                obs, _, terminated, truncated, info = env.step(runner.select_action(obs))
                steps += 1
                done = terminated or truncated
                if frames is not None:
                    frames.append(obs["image"])
            report.episodes.append(EpisodeOutcome(_scenario_label(sc), int(sc.seed), bool(info["success"]),
                                                  bool(info["precise_success"]), steps))
            if frames is not None:
                save_gif(frames, Path(video))
    finally:
        env.close()
    return report


def write_report(report: EvalReport, path: str | Path) -> None:
    Path(path).write_text(json.dumps(report.to_json(), indent=2))
