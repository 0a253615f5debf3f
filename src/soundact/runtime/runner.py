"""``PolicyRunner``: one call per control step, like LeRobot's ``select_action``.

It keeps the last ``n_obs_steps`` images and states (the first observation is repeated to fill the queue at
an episode's start), a :class:`StereoRingBuffer` of the audio, and a queue of planned actions. When the action
queue is empty it predicts a chunk of ``horizon`` steps and queues the first ``n_action_steps``.

An observation is checked whole before anything is stored: a refused one (:class:`ObservationError`) leaves
the runner as it was. A predicted chunk with NaN/Inf, or with an action beyond the range the policy was trained on
(the normaliser's range widened by :data:`ACTION_MARGIN` of itself on each side), is refused
(:class:`UnsafeActionError`) and never queued.
This runner predicts in the caller's thread (evaluation uses it); :class:`~.async_runner.AsyncPolicyRunner`
predicts in the background so a robot's control loop does not stall.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field

import numpy as np
import torch

from ..data.checks import VALUE_LIMIT
from ..data.images import to_policy_images
from .audio_buffer import StereoRingBuffer, check_sample_rate
from .errors import ObservationError, RunnerConfigError, UnsafeActionError

# How far beyond the trained action range a predicted action may go before it is refused, as a fraction of the
# range on each side. The diffusion heads clip to the range itself; an MLP head may extrapolate a little. A policy
# whose actions leave this band is broken (a damaged normaliser, a diverged head), not exploring.
ACTION_MARGIN = 0.25
# With an audio memory, a step whose position jumps further than this (m) is taken for a new episode that was not
# reset: the simulator's arm moves at most 2.5 cm a step, a real arm under the rig's limits far less.
MAX_POSE_JUMP = 0.2


@dataclass
class ChunkRecord:
    """One predicted chunk: when it was asked for and used (control steps of the episode), how long it took."""

    index: int
    requested_at_step: int
    used_from_step: int | None = None  # None: discarded (it arrived after all its steps had passed)
    latency_s: float = float("nan")  # from the request to the chunk being ready
    dropped_steps: int = 0  # leading steps of the chunk whose time had already passed when it arrived
    committed_steps: int = 0  # leading steps given to it as already committed (real-time chunking), kept as they were
    guided_steps: int = 0  # steps after those given as the previous chunk's plan, followed softly (rtc_mask="soft")


@dataclass
class RunnerStats:
    chunks: int
    latency_median_s: float
    latency_max_s: float
    stalls: int  # control steps after an episode's first that found the action queue empty and waited
    stall_wait_s: float  # total time those steps waited
    dropped_steps: int
    discarded_chunks: int
    threshold: int | None = None  # async only: queue length at which the next chunk is requested
    records: list[ChunkRecord] = field(default_factory=list, repr=False)

    def as_dict(self) -> dict:
        d = asdict(self)
        d.pop("records")
        return d


@dataclass
class _Observation:
    """A checked observation, ready to be stored."""

    state: np.ndarray
    image: np.ndarray | None
    audio: np.ndarray | None


def _numeric_array(key: str, value, what: str) -> np.ndarray:
    try:
        x = np.array(value)  # a copy: a camera or driver may reuse its buffer after the call
    except (ValueError, TypeError) as exc:
        raise ObservationError(f"observation {key!r} is not an array ({exc}); expected {what}") from None
    if x.dtype.kind not in "biuf":
        raise ObservationError(f"observation {key!r}: expected {what}, got dtype {x.dtype}")
    return x


class PolicyRunner:
    def __init__(
        self,
        policy,
        audio_rate: int = 48000,
        n_action_steps: int | None = None,
        device: str | torch.device = "cpu",
        seed: int | None = 0,
        autocast_bf16: bool = False,
    ):
        from ..devices import usable_device

        spec = policy.spec
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer))
                                 or not 0 <= seed < 2**63):
            raise RunnerConfigError(f"seed must be None or an int in [0, 2**63), got {seed!r}")
        device = usable_device(str(device))  # a device this process cannot use: said before anything moves
        self.policy = policy.to(device).eval()
        self.device = torch.device(device)
        self.obs_spec, self.action_spec = spec.observation, spec.action
        horizon = spec.action.horizon
        if n_action_steps is None:
            n_action_steps = spec.action.n_action_steps
        if isinstance(n_action_steps, bool) or not isinstance(n_action_steps, (int, np.integer)) \
                or not 1 <= n_action_steps <= horizon:
            raise RunnerConfigError(f"n_action_steps must be in [1, {horizon}], got {n_action_steps!r}")
        self.n_action_steps = int(n_action_steps)
        self.audio = StereoRingBuffer(
            self.obs_spec.audio_channels, check_sample_rate("PolicyRunner audio_rate", audio_rate),
            self.obs_spec.audio_seconds, self.obs_spec.audio_rate,
        )
        self.uses_vision = policy.vision is not None
        self.uses_audio = policy.audio is not None
        self.autocast_bf16 = autocast_bf16
        self.seed = seed
        self.memory = getattr(policy, "memory", None)  # an audio memory: its state is carried step to step
        norm = getattr(policy, "normalizer", None)  # a stand-in policy (tests, a user's wrapper) may have none
        self.action_bounds = norm.bounds("action", ACTION_MARGIN) if norm is not None and norm.is_fitted else None
        self.reset()

    def reset(self, privileged: dict | None = None) -> None:
        """Start an episode: empty histories and queue, the seed's generator, fresh stats. ``privileged``: the
        episode's ground truth for a memory that reads some (an oracle, in simulation; ``soundact eval`` gives it)."""
        self.privileged = self._check_privileged(privileged)
        self._images: deque = deque(maxlen=self.obs_spec.n_obs_steps)
        self._states: deque = deque(maxlen=self.obs_spec.n_obs_steps)
        self._actions: deque = deque()
        self.audio.reset()
        self.generator = torch.Generator(device="cpu")
        if self.seed is not None:
            self.generator.manual_seed(self.seed)
        self.chunks_predicted = 0
        self.steps = 0  # observations taken this episode; the current one is step ``steps - 1``
        self.records: list[ChunkRecord] = []
        self._stalls = 0
        self._stall_wait = 0.0
        self._discarded = 0
        # the memory starts each episode empty: what it heard in the last one must not steer this one
        self._memory_state = self.memory.initial_state(1, self.device) if self.memory is not None else None
        self._memory_pending: list[tuple[int, np.ndarray]] = []  # steps it has not heard yet: (audio end, pose)

    def _check_privileged(self, privileged: dict | None) -> dict | None:
        needs = getattr(self.memory, "privileged", ())
        if not needs or privileged is None:
            return None  # (a missing value is refused at the first step: the constructor resets without one)
        try:
            self.memory.check_privileged(privileged)  # type: ignore[union-attr]
        except ValueError as exc:
            raise RunnerConfigError(f"reset(privileged=...): {exc}") from exc
        return {name: privileged[name] for name in needs}

    # -- observations ----------------------------------------------------------------------------------
    def check_observation(self, obs, audio_rate: int | None = None) -> _Observation:
        """Check every part of ``obs`` and return it converted; nothing of the runner changes."""
        if not isinstance(obs, Mapping):
            raise ObservationError(f"observation must be a dict with 'state' (and 'image', 'audio'), got {type(obs).__name__}")
        d = self.obs_spec.state_dim
        if "state" not in obs:
            raise ObservationError(f"observation has no 'state' (it has: {', '.join(sorted(map(str, obs))) or 'nothing'})")
        state = _numeric_array("state", obs["state"], f"[{d}] numbers").astype(np.float32)
        if state.shape != (d,):
            raise ObservationError(f"observation 'state': expected [{d}], got {list(state.shape)}")
        if not np.isfinite(state).all():
            raise ObservationError(f"observation 'state' contains NaN or Inf values: {state.tolist()}")
        if np.abs(state).max(initial=0.0) > VALUE_LIMIT:
            raise ObservationError(
                f"observation 'state' has a value of {float(np.abs(state).max()):.3g}, beyond +-{VALUE_LIMIT:g} of any "
                f"unit a dataset may hold (metres, radians, widths): {state.tolist()}"
            )
        if self.memory is not None and self._states:
            jump = float(np.linalg.norm(state[:3] - self._states[-1][:3]))
            if jump > MAX_POSE_JUMP:
                raise ObservationError(
                    f"observation 'state': the arm moved {jump:.2f} m since the last step (more than {MAX_POSE_JUMP} m "
                    "in one step): a new episode? Call reset() first, or this policy's audio memory carries the last "
                    "episode's sound into it"
                )

        image = None
        if self.uses_vision:
            if obs.get("image") is None:
                raise ObservationError("this policy sees images, but the observation has no 'image'")
            image = _numeric_array("image", obs["image"], "uint8 [H, W, 3] RGB")
            if image.ndim != 3 or image.shape[-1] != 3 or 0 in image.shape:
                raise ObservationError(f"observation 'image': expected uint8 [H, W, 3] RGB, got shape {list(image.shape)}")
            if image.dtype != np.uint8:
                raise ObservationError(
                    f"observation 'image': expected uint8 [H, W, 3] (0-255), got dtype {image.dtype}; pass uint8 "
                    "(a float image in [0, 1] would be read as 0-255 and seen as black: convert it with "
                    "(img * 255).round().astype(np.uint8))"
                )
            if self._images and self._images[-1].shape != image.shape:
                raise ObservationError(
                    f"observation 'image': shape {list(image.shape)} differs from the previous frame's "
                    f"{list(self._images[-1].shape)} (the camera's size must not change within an episode)"
                )

        block = None
        if self.uses_audio:
            if "audio" not in obs or obs["audio"] is None:
                raise ObservationError(
                    "this policy hears audio, but the observation has no 'audio' (pass the block recorded since the "
                    "last step, [channels, n]; without it the policy would hear silence)"
                )
            rate = self.audio.input_rate if audio_rate is None else audio_rate
            block = self.audio.check_block(obs["audio"], rate)
        elif audio_rate is not None:
            check_sample_rate("select_action audio_rate", audio_rate)
        return _Observation(state, image, block)

    def _commit(self, o: _Observation) -> None:
        if o.audio is not None:
            if self.memory is not None:
                self._make_room_for(o.audio.shape[1])
            self.audio.append(o.audio)
        if not self._states:  # fill the history with the first observation, as the training windows do
            for _ in range(self.obs_spec.n_obs_steps - 1):
                self._states.append(o.state)
                self._images.append(o.image)
        self._states.append(o.state)
        self._images.append(o.image)
        self.steps += 1
        if self.memory is not None:
            self._queue_memory_step(o.state)

    # -- the audio memory --------------------------------------------------------------------------------
    # The memory hears every control step, not only those a chunk is predicted at. Its steps are queued (where the
    # step's audio ends in the ring buffer, and the arm's position) and run together when the state is next read
    # (a chunk's request): one resampling, one batch of features and one scan per chunk instead of one of each per
    # step, the same numbers as step by step (a test checks) at a fraction of the per-step overhead.
    @property
    def memory_state(self) -> torch.Tensor | None:
        """The memory's state after every step taken so far (``None`` for a policy without a memory). Reading it
        runs the queued steps, so read it from the thread that calls ``select_action``, as the runners do."""
        self._flush_memory()
        return self._memory_state

    def _queue_memory_step(self, state: np.ndarray) -> None:
        memory = self.memory
        assert memory is not None  # called only for a policy with a memory
        if memory.privileged and self.privileged is None:
            raise RunnerConfigError(
                f"this policy's {type(memory).__name__} reads privileged ground truth ({', '.join(memory.privileged)}) "
                "that only a simulation has: call reset(privileged={...}) before each episode (`soundact eval` "
                "does); a robot cannot run it")
        self._memory_pending.append((self.audio.written, state[:3].copy()))

    def _make_room_for(self, samples: int) -> None:
        """Run the queued steps before a block of ``samples`` pushes the oldest one's audio out of the buffer."""
        if self._memory_pending:
            end = self._memory_pending[0][0]
            assert self.memory is not None
            if (self.audio.written + samples) - end > self.audio.capacity - self.audio.tail_input_samples(self.memory.frame):
                self._flush_memory()

    @torch.no_grad()
    def _flush_memory(self) -> None:
        if not self._memory_pending:
            return
        memory = self.memory
        assert memory is not None and self._memory_state is not None
        ends = [end for end, _ in self._memory_pending]
        poses = torch.from_numpy(np.stack([pose for _, pose in self._memory_pending]))[None].to(self.device)
        frames = self.audio.frames_ending_at(ends, memory.frame)[:, :2].to(self.device)  # [steps, 2, frame]
        with torch.autocast(self.device.type, enabled=False):  # fp32, as training computes it, whatever the caller's
            features = memory.step_features(frames, self.privileged)[None]  # [1, steps, F]
            mask = torch.ones(features.shape[:2], dtype=torch.bool, device=self.device)
            self._memory_state = memory.scan(features, poses, mask, state=self._memory_state)
        self._memory_pending.clear()

    def _push(self, obs: dict, audio_rate: int | None) -> None:
        self._commit(self.check_observation(obs, audio_rate))

    def snapshot(self) -> dict[str, np.ndarray]:
        """Copies of what the next chunk is conditioned on (cheap; safe to hand to another thread)."""
        snap = {"state": np.stack(self._states)}
        if self.uses_vision:
            snap["image"] = np.stack(self._images)  # [T, H, W, 3] uint8
        if self.uses_audio:
            snap["audio"] = self.audio.snapshot()
        if self.memory_state is not None:
            # the state at the request (a copy), for a background chunk
            snap["memory_state"] = self.memory_state.detach().cpu().numpy().copy()
        return snap

    def batch_from(self, snap: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
        batch = {"state": torch.from_numpy(snap["state"])[None]}
        if "image" in snap:
            batch["image"] = to_policy_images(torch.from_numpy(snap["image"]), self.obs_spec.image_size)[None]
        if "audio" in snap:
            batch["audio"] = self.audio.window_of(snap["audio"])[None]
        if "memory_state" in snap:
            batch["memory_state"] = torch.from_numpy(snap["memory_state"])
        return {k: v.to(self.device) for k, v in batch.items()}

    def observation_batch(self) -> dict[str, torch.Tensor]:
        return self.batch_from(self.snapshot())

    # -- prediction ------------------------------------------------------------------------------------
    def _predict(self, snap: dict[str, np.ndarray], committed: np.ndarray | None = None,
                 weight: np.ndarray | None = None) -> np.ndarray:
        """One chunk ``[horizon, dim]`` from a snapshot, checked before anyone can execute it; ``committed``
        [d, dim]: its first ``d`` actions, already committed to the arm or planned (real-time chunking), each kept
        as firmly as ``weight`` [d] says (all exactly without one)."""
        batch = self.batch_from(snap)
        kwargs = {}
        if committed is not None and len(committed):
            kwargs["prefix"] = torch.from_numpy(np.asarray(committed, np.float32))[None].to(self.device)
            if weight is not None:
                kwargs["prefix_weight"] = torch.from_numpy(np.asarray(weight, np.float32))
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.autocast_bf16):
            actions = self.policy.predict_action_chunk(batch, generator=self.generator, **kwargs)
        index = self.chunks_predicted
        self.chunks_predicted += 1
        chunk = torch.as_tensor(actions)[0].float().cpu().numpy()
        a = self.action_spec
        if chunk.shape != (a.horizon, a.dim):
            raise UnsafeActionError(
                f"chunk {index}: the policy predicted shape {list(chunk.shape)}, expected [{a.horizon}, {a.dim}]"
            )
        bad = ~np.isfinite(chunk).all(axis=1)
        if bad.any():
            raise UnsafeActionError(
                f"chunk {index}: the policy predicted NaN/Inf actions at steps {np.flatnonzero(bad).tolist()} of "
                f"{a.horizon}; nothing was sent to the arm (check the checkpoint's weights and normaliser)"
            )
        return chunk

    def check_bounds(self, actions: np.ndarray, index: int, first_step: int = 0) -> np.ndarray:
        """Refuse (:class:`UnsafeActionError`) any of ``actions`` (the steps of chunk ``index`` about to be queued,
        from its step ``first_step``) outside the trained range widened by :data:`ACTION_MARGIN`. Only the steps
        that will run are judged: a chunk's far end, which is never executed, may extrapolate."""
        if self.action_bounds is None:
            return actions
        lo, hi = self.action_bounds
        out = (actions < lo) | (actions > hi)
        if out.any():
            step, d = (int(i) for i in np.argwhere(out)[0])
            raise UnsafeActionError(
                f"chunk {index}: step {first_step + step} predicts action[{d}] = {actions[step, d]:.4g}, outside "
                f"[{lo[d]:.4g}, {hi[d]:.4g}] (the trained range widened by {ACTION_MARGIN:.0%} each side); "
                f"{int(out.any(axis=1).sum())} of the {len(actions)} steps to run are out of range, nothing was sent "
                "to the arm (check the checkpoint's normaliser and the data it was trained on)"
            )
        return actions

    def predict_chunk(self) -> np.ndarray:
        """A chunk for the current observation history, in this thread (its latency is recorded)."""
        rec = ChunkRecord(index=len(self.records), requested_at_step=max(self.steps - 1, 0))
        t0 = time.perf_counter()
        chunk = self._predict(self.snapshot())
        rec.latency_s = time.perf_counter() - t0
        self.records.append(rec)
        return chunk

    def select_action(self, obs: dict, audio_rate: int | None = None) -> np.ndarray:
        """Take this step's observation (image HxWx3 uint8, state [D], audio block [C, n]) -> one action."""
        self._push(obs, audio_rate)
        if not self._actions:
            t0 = time.perf_counter()
            chunk = self.predict_chunk()
            self.records[-1].used_from_step = self.steps - 1
            if self.steps > 1:  # the loop waited for this chunk mid-episode
                self._stalls += 1
                self._stall_wait += time.perf_counter() - t0
            self._actions.extend(self.check_bounds(chunk[: self.n_action_steps], self.records[-1].index))
        return self._actions.popleft()

    # -- stats -----------------------------------------------------------------------------------------
    def _threshold(self) -> int | None:
        return None

    def stats(self) -> RunnerStats:
        """Latency and stall figures of this episode (since the last :meth:`reset`)."""
        lat = [r.latency_s for r in self.records if np.isfinite(r.latency_s)]
        return RunnerStats(
            chunks=len(self.records),
            latency_median_s=float(np.median(lat)) if lat else float("nan"),
            latency_max_s=float(np.max(lat)) if lat else float("nan"),
            stalls=self._stalls,
            stall_wait_s=self._stall_wait,
            dropped_steps=sum(r.dropped_steps for r in self.records),
            discarded_chunks=self._discarded,
            threshold=self._threshold(),
            records=list(self.records),
        )
