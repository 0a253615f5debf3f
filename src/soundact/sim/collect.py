"""Expert demonstrations written to an episode store (``docs/dataset-format.md``), resumable.

Episode ``i`` always comes from seed ``seed + i`` (scenario, sound, noise and the expert's style), so a rerun with
the same output folder continues at the store's episode count and yields exactly what an uninterrupted run would
have: nothing duplicated, nothing lost. With ``sides="alternate"`` (the default) episode ``i``'s clock is on the
left for even ``i`` and on the right for odd ones, so the demonstrations are balanced; ``"random"`` lets each
seed draw its side, as stores written before the option did: that left the demo's 80 episodes at 36 left and 44
right, and its policy leaning right before it had heard the clock (docs/results.md). An episode is appended only
once complete; the store's own commit protocol keeps the earlier episodes readable if the process dies mid-append.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any, cast

import numpy as np

from ..settings import MEMORY_SETTINGS, SETTINGS
from . import scene
from .env import ACTION_NAMES, BLOCK, CONTROL_RATE, STATE_NAMES, RingOffEnv
from .errors import SimError
from .expert import MEMORY_SEARCHES, ScriptedExpert, run_episode
from .scenarios import SIDES, sample_scenario
from .sounds import FS

FORMAT_KEY = "sim"
MAX_ATTEMPTS = 3  # expert retries (new style, same scenario) before an episode is kept as a failure
SIDE_MODES = ("alternate", "random")


class CollectError(SimError):
    """The output folder cannot be used for this collection; the message says why."""


def dataset_meta(image_size: int, seed: int, setting: str, env_kwargs: dict, sides: str = "alternate",
                 memory_mix: float = 0.0, memory_search: str = "privileged") -> dict:
    env_kwargs = json.loads(json.dumps(env_kwargs))  # as it will read back from the store (tuples become lists)
    return {
        "control_rate": CONTROL_RATE,
        "audio_rate": FS,
        "audio_channels": 2,
        "image_size": [image_size, image_size],
        "state_names": list(STATE_NAMES),
        "action_names": list(ACTION_NAMES),
        "mic_layout": scene.mic_layout_camera_frame(env_kwargs.get("mic_spacing", scene.MIC_SPACING)),
        "mic_layout_frame": "camera (x right, y up, z backwards), metres from the camera; channel 0 = left",
        "units": {"state": "m (x, y, z world) and 0/1 press", "action": "m per step (relative translation)", "audio": "full scale = 1"},
        "source": "sim",
        FORMAT_KEY: {"task": "ring-off", "setting": setting, "seed": int(seed), "env": dict(env_kwargs), "expert": "ScriptedExpert",
                     "sides": sides, **({"memory_mix": float(memory_mix)} if memory_mix else {}),
                     **({"memory_search": memory_search} if memory_search != "privileged" else {})},
    }


def episode_setting(setting: str, seed: int, index: int, memory_mix: float) -> str:
    """The setting episode ``index`` is drawn from: ``setting``, or with probability ``memory_mix`` one of the
    memory settings (each equally likely), by a draw of its own so the mix does not move the other episodes."""
    if not memory_mix:
        return setting
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(index), 0x4E40]))
    if rng.random() >= memory_mix:
        return setting
    return MEMORY_SETTINGS[int(rng.integers(0, len(MEMORY_SETTINGS)))]


def _check_compatible(path: Path, meta: dict, want: dict) -> None:
    have = meta.get(FORMAT_KEY)
    if not isinstance(have, dict):
        raise CollectError(f"{path}: holds a dataset that was not written by 'soundact sim collect'; choose another --out")
    have = {"sides": "random", "memory_mix": 0.0, "memory_search": "privileged", **have}  # before these options
    want = {**want, FORMAT_KEY: {"memory_mix": 0.0, "memory_search": "privileged", **want[FORMAT_KEY]}}
    for key in ("setting", "seed", "env", "sides", "memory_mix", "memory_search"):
        if have.get(key) != want[FORMAT_KEY][key]:
            hint = " (`soundact sim collect --sides random` continues a dataset whose sides were drawn at random)" \
                if key == "sides" else ""
            raise CollectError(
                f"{path}: was collected with {key}={have.get(key)!r}, this run asks for {want[FORMAT_KEY][key]!r}; "
                f"resume with the same options or choose another --out{hint}"
            )
    if list(meta.get("image_size", [])) != want["image_size"]:
        raise CollectError(
            f"{path}: holds {meta.get('image_size')} images, this run asks for {want['image_size']}; "
            "resume with the same --image-size or choose another --out"
        )


def record_episode(env: RingOffEnv, expert: ScriptedExpert, seed: int, setting: str,
                   side: str | None = None) -> tuple[dict, dict]:
    """One expert episode from seed ``seed`` (the clock on ``side``, or where the seed puts it) as store arrays,
    plus its info. Retries with a new style on failure."""
    scenario = sample_scenario(setting, seed, side=side)
    for attempt in range(MAX_ATTEMPTS):
        info, steps, _ = run_episode(
            env, expert, seed=seed, options={"scenario": scenario}, expert_seed=seed * MAX_ATTEMPTS + attempt, record=True
        )
        if info["success"]:
            break
    t = len(steps)
    arrays = dict(
        image=np.stack([o["image"] for o, _ in steps]),
        state=np.stack([o["state"] for o, _ in steps]).astype(np.float32),
        action=np.stack([a for _, a in steps]).astype(np.float32),
        timestamp=np.arange(t, dtype=np.float64) / CONTROL_RATE,
        # the stream of the blocks each observation carried: step t's window ends after block t
        audio=np.concatenate([o["audio"] for o, _ in steps], axis=1),
        audio_index=(np.arange(t, dtype=np.int64) + 1) * BLOCK,
    )
    ep_info = {
        "seed": int(seed),
        "scenario": scenario.name or str(scenario.seed),
        "clock_xy": [float(v) for v in scenario.clock_xy],
        "clock_side": scenario.clock_side,
        "clock_onset_step": int(cast(RingOffEnv, env.unwrapped).clock_onset_step),
        "setting": scenario.setting,
        "hold_steps": int(cast(RingOffEnv, env.unwrapped).hold_steps),
        "ee_start": [float(v) for v in scenario.ee_start],
        "success": bool(info["success"]),
        "precise_success": bool(info["precise_success"]),
        "steps": t,
        "expert_attempts": attempt + 1,
        "expert_style": {"speed": expert.speed, "cruise_z": expert.cruise_z, "reaction": expert.reaction},
    }
    return arrays, ep_info


def collect(
    out: str | Path,
    episodes: int = 80,
    *,
    image_size: int = 224,
    seed: int = 0,
    setting: str = "in_distribution",
    env_kwargs: dict | None = None,
    progress: bool = True,
    after_episode: Callable[[int], None] | None = None,
    sides: str = "alternate",
    memory_mix: float = 0.0,
    memory_search: str = "privileged",
):
    """Write (or complete) ``episodes`` expert episodes at ``out``; returns the store. ``memory_mix``: the share of
    episodes drawn from the memory settings instead of ``setting`` (0: none, today's data). ``sides``: ``alternate``
    (left, right, left, ...: balanced) or ``random`` (each seed draws its side). ``memory_search``: the expert's
    path in the memory settings' episodes (:class:`ScriptedExpert`; the default is the privileged one)."""
    _check_collect_args(episodes, seed, setting, sides, memory_mix)
    if memory_search not in MEMORY_SEARCHES:
        raise CollectError(f"memory_search must be one of {', '.join(MEMORY_SEARCHES)}, got {memory_search!r}")
    env_kwargs = dict(env_kwargs or {})
    out = Path(out)
    meta = dataset_meta(image_size, seed, setting, env_kwargs, sides, memory_mix, memory_search)
    # build the env first: bad options fail before anything is written
    env = RingOffEnv(setting=setting, image_size=image_size, **env_kwargs)
    store = _open_or_create(out, meta)
    start = store.num_episodes
    if start >= episodes:
        env.close()
        return store
    expert = ScriptedExpert(memory_search=memory_search)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=episodes, initial=start, unit="episode", desc=f"collect {out.name}")
    try:
        for i in range(start, episodes):
            side = SIDES[i % 2] if sides == "alternate" else None
            arrays, info = record_episode(env, expert, seed + i, episode_setting(setting, seed, i, memory_mix), side)
            store.append_episode(**arrays, info=info)
            if bar is not None:
                bar.update(1)
                bar.set_postfix(steps=info["steps"], ok=info["success"])
            if after_episode is not None:
                after_episode(i)
    finally:
        if bar is not None:
            bar.close()
        env.close()
    return store


def _check_collect_args(episodes: Any, seed: Any, setting: Any, sides: Any, memory_mix: Any) -> None:
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise CollectError(f"episodes must be a positive int, got {episodes!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise CollectError(f"seed must be a non-negative int, got {seed!r}")
    if setting not in SETTINGS:
        raise CollectError(f"setting must be one of {', '.join(SETTINGS)}, got {setting!r}")
    if sides not in SIDE_MODES:
        raise CollectError(f"sides must be one of {', '.join(SIDE_MODES)}, got {sides!r}")
    if isinstance(memory_mix, bool) or not isinstance(memory_mix, (int, float)) or not 0.0 <= memory_mix <= 1.0:
        raise CollectError(f"memory_mix must be a share in [0, 1], got {memory_mix!r}")


def _open_or_create(out: Path, meta: dict):
    """The store to complete (its meta must match this collection's), or a new one (an empty folder counts as none)."""
    from ..data.store import EpisodeStore

    if out.exists():
        if out.is_dir() and not any(out.iterdir()):
            out.rmdir()  # an empty folder: start a new store in it
            return EpisodeStore.create(out, meta)
        store = EpisodeStore.open(out, mode="a")
        _check_compatible(out, store.meta, meta)
        return store
    return EpisodeStore.create(out, meta)
