"""The Python API: ``PolicyRunner`` / ``AsyncPolicyRunner`` built and fed badly (settings, observations of every
wrong shape, dtype and value, use after close), ``StereoRingBuffer`` settings, the policy's own setters and
``predict_action_chunk``, and ``load_spec`` overlays. A refused observation must leave the runner as it was."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from .harness import Case
from .runs import TrainedRun
from .stores import Pristine

AUDIO_RATE = 16000
PER_STEP = AUDIO_RATE // 20


class Policy:
    """The trained tiny policy, loaded once."""

    def __init__(self, trained: TrainedRun):
        self.trained = trained
        self._policy = None

    def get(self):
        if self._policy is None:
            from soundact.checkpoint import load_policy

            self._policy = load_policy(self.trained.finished())
        return self._policy


def _good_obs(rng: np.random.Generator, spec) -> dict:
    size = spec.observation.image_size
    return {"state": rng.standard_normal(spec.observation.state_dim).astype(np.float32),
            "image": rng.integers(0, 255, (size, size, 3), dtype=np.uint8),
            "audio": (0.1 * rng.standard_normal((2, PER_STEP))).astype(np.float32)}


def _bad_observations(rng: np.random.Generator, spec) -> list[tuple[str, Callable[[dict], dict], str]]:
    d = spec.observation.state_dim
    size = spec.observation.image_size
    return [
        ("not a dict", lambda o: [o["state"]], "dict"),
        ("no state", lambda o: {k: v for k, v in o.items() if k != "state"}, "state"),
        ("state too short", lambda o: {**o, "state": o["state"][:-1]}, "state"),
        ("state too long", lambda o: {**o, "state": np.zeros(d + 3)}, "state"),
        ("state NaN", lambda o: {**o, "state": np.full(d, np.nan)}, "state"),
        ("state Inf", lambda o: {**o, "state": np.r_[np.inf, np.zeros(d - 1)]}, "state"),
        ("state strings", lambda o: {**o, "state": ["a"] * d}, "state"),
        ("state None", lambda o: {**o, "state": None}, "state"),
        ("state 2-d", lambda o: {**o, "state": np.zeros((1, d))}, "state"),
        ("state complex", lambda o: {**o, "state": np.zeros(d, np.complex64)}, "state"),
        ("state 1e30", lambda o: {**o, "state": np.full(d, 1e30)}, "state"),
        ("no image", lambda o: {k: v for k, v in o.items() if k != "image"}, "image"),
        ("image float", lambda o: {**o, "image": o["image"] / 255.0}, "image"),
        ("image gray", lambda o: {**o, "image": o["image"][..., 0]}, "image"),
        ("image RGBA", lambda o: {**o, "image": np.zeros((size, size, 4), np.uint8)}, "image"),
        ("image empty", lambda o: {**o, "image": np.zeros((0, size, 3), np.uint8)}, "image"),
        ("image channels first", lambda o: {**o, "image": np.zeros((3, size, size + 1), np.uint8)}, "image"),
        ("image a string", lambda o: {**o, "image": "frame.png"}, "image"),
        # (any size is resized to the policy's; within an episode it must not change: the case runs warm)
        ("image of another size than the last frame", lambda o: {**o, "image": np.zeros((size + 8, size, 3), np.uint8)},
         "image"),
        ("no audio", lambda o: {k: v for k, v in o.items() if k != "audio"}, "audio"),
        ("audio mono", lambda o: {**o, "audio": o["audio"][:1]}, "audio"),
        ("audio 3 channels", lambda o: {**o, "audio": np.zeros((3, PER_STEP), np.float32)}, "audio"),
        ("audio 3-d", lambda o: {**o, "audio": o["audio"][None]}, "audio"),
        ("audio NaN", lambda o: {**o, "audio": np.full((2, PER_STEP), np.nan, np.float32)}, "audio"),
        ("audio Inf", lambda o: {**o, "audio": np.r_[o["audio"][:1], np.full((1, PER_STEP), np.inf)]}, "audio"),
        ("audio 1e30", lambda o: {**o, "audio": np.full((2, PER_STEP), 1e30, np.float32)}, "audio"),
        ("audio strings", lambda o: {**o, "audio": [["x"] * PER_STEP] * 2}, "audio"),
        ("audio time first", lambda o: {**o, "audio": o["audio"].T.copy()}, "audio"),
        ("audio object", lambda o: {**o, "audio": np.array([None, None], dtype=object)}, "audio"),
        ("audio too long a block", lambda o: {**o, "audio": np.zeros((2, AUDIO_RATE * 600), np.float32)}, "audio"),
    ]


def _runner(policy_of: Policy, **kwargs):
    from soundact.runtime.runner import PolicyRunner

    return PolicyRunner(policy_of.get(), **{"audio_rate": AUDIO_RATE, **kwargs})


def _runner_state(r) -> tuple:
    return (r.steps, len(r._states), len(r._images), r.audio.written, r.chunks_predicted, len(r._actions))


def cases(rng: np.random.Generator, pristine: Pristine, new_dir: Callable[[], Path], count: int) -> list[Case]:
    out: list[Case] = []
    policy_of = Policy(TrainedRun(pristine, new_dir()))
    from soundact.specs import load_spec

    spec = load_spec(Path(__file__).resolve().parents[2] / "specs" / "ours.yaml", "cpu", "tiny")
    obs_rng = np.random.default_rng(int(rng.integers(0, 2**31)))
    # 1. observations, after 0-3 good steps: refused, and the runner unchanged
    for what, bad, name in _bad_observations(rng, spec):
        warm = int(rng.integers(1 if "last frame" in what else 0, 4))

        def call(bad=bad, warm=warm):
            from soundact import SoundactError

            r = _runner(policy_of)
            for _ in range(warm):
                r.select_action(_good_obs(obs_rng, spec))
            before = _runner_state(r)
            try:
                r.select_action(bad(_good_obs(obs_rng, spec)))
            except SoundactError as exc:
                if _runner_state(r) != before:
                    raise AssertionError(f"refused, but the runner changed: {before} -> {_runner_state(r)}") from exc
                raise
            return "accepted"

        out.append(Case("api", f"select_action after {warm} steps: {what}", call, (name,)))
    # 2. runner settings
    for kwargs, name in [({"audio_rate": 0}, "rate"), ({"audio_rate": -16000}, "rate"), ({"audio_rate": 1e300}, "rate"),
                         ({"audio_rate": "48k"}, "rate"), ({"audio_rate": 44100.5}, "rate"),
                         ({"n_action_steps": 0}, "n_action_steps"), ({"n_action_steps": 99}, "n_action_steps"),
                         ({"n_action_steps": 1.5}, "n_action_steps"), ({"n_action_steps": True}, "n_action_steps"),
                         ({"device": "cuda:5"}, "cuda"), ({"device": "quantum"}, "quantum"),
                         ({"seed": -1}, "seed"), ({"seed": "x"}, "seed")]:
        out.append(Case("api", f"PolicyRunner({kwargs})", lambda kwargs=kwargs: _runner(policy_of, **kwargs), (name,)))
    for kwargs, name in [({"control_rate": 0}, "control_rate"), ({"control_rate": float("nan")}, "control_rate"),
                         ({"threshold": -1}, "threshold"), ({"threshold": 100}, "threshold"),
                         ({"margin_steps": -1}, "margin_steps"), ({"latency_window": 0}, "latency_window"),
                         ({"rtc_mask": "fuzzy"}, "rtc_mask"), ({"delay_steps": -2}, "delay_steps"),
                         ({"delay_steps": 1000}, "delay_steps"), ({"delay_steps": 2.5}, "delay_steps")]:
        def make(kwargs=kwargs):
            from soundact.runtime.async_runner import AsyncPolicyRunner

            r = AsyncPolicyRunner(policy_of.get(), audio_rate=AUDIO_RATE, **kwargs)
            r.close()
            return r

        out.append(Case("api", f"AsyncPolicyRunner({kwargs})", make, (name,)))

    def after_close():
        from soundact.runtime.async_runner import AsyncPolicyRunner

        r = AsyncPolicyRunner(policy_of.get(), audio_rate=AUDIO_RATE)
        r.select_action(_good_obs(obs_rng, spec))
        r.close()
        return r.select_action(_good_obs(obs_rng, spec))

    out.append(Case("api", "AsyncPolicyRunner.select_action after close()", after_close, ("close",)))

    def reset_after_close():
        from soundact.runtime.async_runner import AsyncPolicyRunner

        r = AsyncPolicyRunner(policy_of.get(), audio_rate=AUDIO_RATE)
        r.close()
        r.close()  # twice is fine
        return r.reset()

    out.append(Case("api", "AsyncPolicyRunner.reset after close()", reset_after_close, ("close",)))
    # 3. the ring buffer
    for args, name in [((0, 16000, 1.0, 16000), "channels"), ((2, 0, 1.0, 16000), "rate"),
                       ((2, 16000, 0.0, 16000), "seconds"), ((2, 16000, -1.0, 16000), "seconds"),
                       ((2, 16000, float("nan"), 16000), "seconds"), ((2, 16000, 1e9, 16000), "seconds"),
                       ((10**9, 16000, 1.0, 16000), "channels"), ((2, 16000, 1.0, 10**12), "rate"),
                       ((2.5, 16000, 1.0, 16000), "channels"), ((2, 16000, 1e-6, 16000), "no sample")]:
        def ring(args=args):
            from soundact.runtime.audio_buffer import StereoRingBuffer

            return StereoRingBuffer(*args)

        out.append(Case("api", f"StereoRingBuffer{args}", ring, (name,)))
    for block, rate, name in [(np.zeros((2, 10), np.float32), 8000, "rate"),
                              (np.zeros((2, 10), np.float64) + np.nan, 16000, "NaN"),
                              (np.zeros((2, 10), np.int64), 16000, "dtype"), (np.zeros(10, np.float32), 16000, "[")]:
        def push(block=block, rate=rate):
            from soundact.runtime.audio_buffer import StereoRingBuffer

            b = StereoRingBuffer(2, 16000, 1.0, 16000)
            return b.push(block, rate)

        out.append(Case("api", f"StereoRingBuffer.push({block.dtype} {list(block.shape)} at {rate} Hz)", push, (name,)))
    # 4. the policy's setters and its chunk
    for value in [0, -1, 10**9, "4", 1.5, True, None]:
        out.append(Case("api", f"policy.set_inference_steps({value!r})",
                        lambda value=value: policy_of.get().set_inference_steps(value), ("steps",)))
    for value in ["int4", "", None, 8]:
        out.append(Case("api", f"policy.set_head_weights({value!r})",
                        lambda value=value: policy_of.get().set_head_weights(value), ("weights",)))

    def chunk(edit):
        import torch

        policy = policy_of.get()
        o = spec.observation
        batch = {"image": torch.zeros(1, o.n_obs_steps, 3, o.image_size, o.image_size),
                 "state": torch.zeros(1, o.n_obs_steps, o.state_dim),
                 "audio": torch.zeros(1, o.audio_channels, int(o.audio_seconds * o.audio_rate))}
        return policy.predict_action_chunk(edit(batch))

    for what, edit, name in [("no audio", lambda b: {k: v for k, v in b.items() if k != "audio"}, "audio"),
                             ("state NaN", lambda b: {**b, "state": b["state"] + float("nan")}, "state"),
                             ("image of another size", lambda b: {**b, "image": b["image"][..., :5]}, "image"),
                             ("audio mono", lambda b: {**b, "audio": b["audio"][:, :1]}, "audio"),
                             ("batch mismatch", lambda b: {**b, "state": b["state"].repeat(2, 1, 1)}, "batch"),
                             ("a numpy array", lambda b: {**b, "state": b["state"].numpy()}, "state"),
                             ("a prefix of the wrong width", None, "prefix")]:
        if edit is None:
            def call():
                import torch

                policy = policy_of.get()
                o = spec.observation
                batch = {"image": torch.zeros(1, o.n_obs_steps, 3, o.image_size, o.image_size),
                         "state": torch.zeros(1, o.n_obs_steps, o.state_dim),
                         "audio": torch.zeros(1, o.audio_channels, int(o.audio_seconds * o.audio_rate))}
                return policy.predict_action_chunk(batch, prefix=torch.zeros(1, 2, 7))
        else:
            call = lambda edit=edit: chunk(edit)  # noqa: E731
        out.append(Case("api", f"predict_action_chunk: {what}", call, (name,)))
    # 5. spec overlays through the API
    for overlay, name in [({"training": {"lr": "fast"}}, "lr"), ({"observation": {"n_obs_steps": 0}}, "n_obs_steps"),
                          ({"head": {"name": "no_such"}}, "no_such"), ({"width": -4}, "width"),
                          ({"action": {"horizon": 10**9}}, "horizon"), ({"fusion": {"params": {"heads": 3}}}, "heads"),
                          ("no_such_profile", "no_such_profile"), ({"observation": {"audio_rate": 1}}, "audio_rate")]:
        def load(overlay=overlay):  # built too: some rules (heads dividing the width) are the constructor's
            from soundact.policy import SoundActPolicy

            return SoundActPolicy(load_spec(Path(__file__).resolve().parents[2] / "specs" / "ours.yaml", "cpu",
                                            "tiny", overlay))

        out.append(Case("api", f"load_spec(ours, cpu, tiny, {overlay!r})", load, (name,)))
    # 6. valid uses that must work
    def ten_steps():
        r = _runner(policy_of)
        actions = [r.select_action(_good_obs(obs_rng, spec)) for _ in range(10)]
        return np.stack(actions)

    out.append(Case("api", "ten good steps give finite actions within the trained range", ten_steps, expect="accept",
                    check=lambda a: _bounded(a, policy_of.get())))
    return out[: max(count, len(out))]


def _bounded(actions: np.ndarray, policy) -> None:
    assert actions.shape[0] == 10 and np.isfinite(actions).all(), actions
    lo, hi = policy.normalizer.bounds("action", 0.25)
    assert (actions >= np.asarray(lo) - 1e-6).all() and (actions <= np.asarray(hi) + 1e-6).all(), (actions, lo, hi)
