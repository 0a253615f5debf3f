"""``AsyncPolicyRunner``: the next chunk is predicted in the background while the current one executes.

On a robot the control loop calls :meth:`select_action` at the control rate and must not wait for the policy.
When the action queue falls to ``threshold`` steps, a snapshot of the latest observation history is handed to
one worker thread, which predicts a chunk while the queue keeps draining. The chunk was conditioned on the
observation of the step it was requested at (its step 0 is that step); when it arrives ``m`` control steps
later, its first ``m`` steps are dropped (their time has passed) and the next ``n_action_steps`` (as many as the
horizon holds) replace the queue. So a forward shorter than ``n_action_steps / control_rate`` never leaves the
queue empty once the threshold has learnt the latency. The threshold,
unless fixed, follows the measured latency: ``ceil(latency * control_rate) + margin_steps`` with the latency the
largest of the last few chunks', so a request is made early enough for the chunk to arrive before the queue runs
dry. Time is counted in control steps (calls of :meth:`select_action`), so the loop must call it at the control
rate for the threshold to mean what it says.

**Real-time chunking** (``real_time_chunking``, on by default where the head can inpaint, i.e. the diffusion and
flow heads; after Black, Galliker and Levine 2025). Without it, the arriving chunk was sampled independently of the
queue it replaces, and the arm jumps from one plan to another at the seam. With it, the request hands the policy
the actions already committed: the one executed at the request's step and the whole queue behind it. The chunk is
sampled with those held fixed (inpainted at every solver step) and continues from them. However many control
steps pass before it arrives (counted as they are consumed, never estimated from a latency), the steps it takes
over from are ones it was given, so the switch is seamless, and the new observation shapes everything after them.
The committed steps are always kept exactly: the queue is frozen whole, not only the steps the delay will
consume, because how many that is is known only when the chunk arrives. ``rtc_mask`` says what else the chunk
is given. ``"hard"`` (the default): nothing; the sample is free after the committed steps. ``"soft"``: also the
previous chunk's plan beyond the queue (the steps it predicted but the queue never held), followed with weights
that fall towards 0 as in the paper's soft mask, ``c (e^c - 1) / (e - 1)`` with ``c`` falling linearly over those
steps. So the new chunk leaves the old plan gradually instead of at the step after the queue: smoother seams,
but the old plan then covers most of the steps the new chunk executes, so it may react later to what it sees
(measured with a 200 ms delay: smoother seams, success within noise of the hard mask's;
docs/results/real-time-chunking.md). The soft steps are inpainted with those weights at every solver step (soft
inpainting, see :func:`~soundact.heads.unet_head.blend_prefix`), not steered by the gradient guidance the paper
uses: that needs a backward pass through the network per step, which would double a CPU's chunk time.

``delay_steps`` injects an inference delay measured in control steps: a chunk requested at step ``s`` is taken at
step ``s + delay_steps`` (waited for there if not ready), never earlier. It is for a simulated loop, which does not
run in real time: it makes a given delay (200 ms at 20 Hz: 4 steps) deterministic, however fast the CPU.

The policy only ever runs in the worker thread (one forward at a time, the runner's generator used there alone);
observations are copied when taken and when snapshotted, so the caller may reuse its buffers. An error of the
worker (an :class:`~.errors.UnsafeActionError` for a NaN chunk, say) is raised by the next :meth:`select_action`.
"""

from __future__ import annotations

import math
import time
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from .errors import RunnerClosedError, RunnerConfigError
from .runner import ChunkRecord, PolicyRunner

RTC_MASKS = ("hard", "soft")


def soft_mask(n: int) -> np.ndarray:
    """The weights of ``n`` steps of a previous plan handed to the next chunk: ``c (e^c - 1) / (e - 1)`` with
    ``c = (n - j) / (n + 1)`` for step ``j`` (Black, Galliker and Levine 2025's soft mask over the overlap), so
    they fall from the first step (0.63 for 5 steps, 0.96 for 40) to nearly 0 at the plan's end."""
    c = (n - np.arange(n)) / (n + 1.0)
    return (c * np.expm1(c) / math.expm1(1.0)).astype(np.float32)


@dataclass
class _Pending:
    future: Future
    step: int  # the control step whose observation the chunk is conditioned on
    t_request: float
    committed: int = 0  # its leading steps given as already committed (real-time chunking)
    guided: int = 0  # then the steps given as the previous plan, followed softly


class AsyncPolicyRunner(PolicyRunner):
    def __init__(
        self,
        policy,
        audio_rate: int = 48000,
        n_action_steps: int | None = None,
        *,
        control_rate: float | None = None,
        threshold: int | None = None,
        margin_steps: int = 1,
        latency_window: int = 5,
        real_time_chunking: bool | None = None,
        rtc_mask: str = "hard",
        delay_steps: int | None = None,
        **kwargs,
    ):
        """``control_rate`` (Hz) defaults to the spec's; ``threshold`` fixes the queue length that triggers a
        request (in ``[0, n_action_steps - 1]``), else it is chosen from the measured latency (or from
        ``delay_steps``). ``real_time_chunking``: None (default) is on where the policy's head can take committed
        actions, off otherwise; True where it cannot is an error. ``rtc_mask``: ``"hard"`` or ``"soft"`` (see
        the module docstring)."""
        super().__init__(policy, audio_rate=audio_rate, n_action_steps=n_action_steps, **kwargs)
        rate = self.obs_spec.control_rate if control_rate is None else control_rate
        if isinstance(rate, bool) or not isinstance(rate, (int, float, np.integer, np.floating)) \
                or not math.isfinite(rate) or rate <= 0:
            raise RunnerConfigError(f"control_rate must be a positive number of Hz, got {control_rate!r}")
        self.control_rate = float(rate)
        hi = self.n_action_steps - 1
        if threshold is not None and (isinstance(threshold, bool) or not isinstance(threshold, (int, np.integer))
                                      or not 0 <= threshold <= hi):
            raise RunnerConfigError(f"threshold must be an int in [0, n_action_steps - 1 = {hi}], got {threshold!r}")
        for name, v, lo in (("margin_steps", margin_steps, 0), ("latency_window", latency_window, 1)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                raise RunnerConfigError(f"{name} must be an int >= {lo}, got {v!r}")
        takes = bool(getattr(policy, "takes_prefix", False))
        if real_time_chunking and not takes:
            raise RunnerConfigError(f"real_time_chunking needs a head that can continue committed actions (diffusion "
                                    f"or flow); this policy's is {self.policy.spec.head.name!r}")
        self.real_time_chunking = takes if real_time_chunking is None else bool(real_time_chunking)
        if rtc_mask not in RTC_MASKS:
            raise RunnerConfigError(f"rtc_mask must be one of {list(RTC_MASKS)}, got {rtc_mask!r}")
        self.rtc_mask = rtc_mask
        if delay_steps is not None and (isinstance(delay_steps, bool) or not isinstance(delay_steps, (int, np.integer))
                                        or not 0 <= delay_steps <= self.action_spec.horizon):
            raise RunnerConfigError(f"delay_steps must be an int in [0, horizon = {self.action_spec.horizon}], "
                                    f"got {delay_steps!r}")
        self.delay_steps = None if delay_steps is None else int(delay_steps)
        self.fixed_threshold = None if threshold is None else int(threshold)
        self.margin_steps, self.latency_window = int(margin_steps), int(latency_window)
        self._executor: ThreadPoolExecutor | None = ThreadPoolExecutor(max_workers=1, thread_name_prefix="soundact-policy")

    # -- lifecycle -------------------------------------------------------------------------------------
    def _drain(self) -> None:
        """Wait for an in-flight forward and forget it (it must not touch the next episode's generator)."""
        pending = getattr(self, "_pending", None)
        self._pending: _Pending | None = None
        if pending is not None:
            try:
                pending.future.result()
            except Exception:  # a failed chunk of an episode being abandoned is of no use to anyone
                pass

    def reset(self, privileged: dict | None = None) -> None:
        if getattr(self, "_closed", False):
            raise RunnerClosedError("AsyncPolicyRunner was closed; build a new one")
        self._drain()
        super().reset(privileged)
        self._plan_tail = np.zeros((0, self.action_spec.dim), np.float32)  # the current chunk's plan beyond the queue

    def close(self) -> None:
        """Stop the worker thread (after any forward in flight)."""
        self._drain()
        if self._executor is not None:
            self._executor.shutdown(wait=True)
            self._executor = None
        self._closed = True  # its queue too: an action from before close() must not reach an arm after it

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- the queue -------------------------------------------------------------------------------------
    def _threshold(self) -> int:
        if self.fixed_threshold is not None:
            return self.fixed_threshold
        if self.delay_steps is not None:
            return max(0, min(self.delay_steps + self.margin_steps, self.n_action_steps - 1))
        recent = [r.latency_s for r in self.records[-self.latency_window:]]
        if not recent:
            return self.n_action_steps - 1  # nothing measured yet: ask as early as possible
        k = math.ceil(max(recent) * self.control_rate) + self.margin_steps
        return max(0, min(k, self.n_action_steps - 1))

    def _work(self, snap: dict, committed: np.ndarray | None = None,
              weight: np.ndarray | None = None) -> tuple[np.ndarray, float]:
        chunk = self._predict(snap, committed, weight)
        return chunk, time.perf_counter()  # ready time taken here: the main thread may notice it later

    def _request(self, step: int, executed: np.ndarray | None = None) -> None:
        """Ask for the chunk of ``step``; ``executed``: the action already sent for that step (its chunk index 0),
        which with the queue behind it is what real-time chunking commits the chunk to."""
        if self._executor is None:
            raise RunnerClosedError("AsyncPolicyRunner was closed; build a new one")
        t_request = time.perf_counter()  # before the snapshot, which runs the memory's queued steps: they count
        snap = self.snapshot()
        given, weight, n_committed, n_guided = None, None, 0, 0
        if self.real_time_chunking and executed is not None:
            room = self.action_spec.horizon - 1
            committed = np.stack([executed, *self._actions])[:room]
            guided = self._plan_tail[: room - len(committed)] if self.rtc_mask == "soft" else committed[:0]
            given = np.concatenate([committed, guided]).astype(np.float32)
            n_committed, n_guided = len(committed), len(guided)
            if n_guided:
                weight = np.concatenate([np.ones(n_committed, np.float32), soft_mask(n_guided)])
        self._pending = _Pending(self._executor.submit(self._work, snap, given, weight), step, t_request,
                                 n_committed, n_guided)

    def _ready(self, step: int) -> bool:
        """Whether the pending chunk is taken at ``step``: as soon as it is done, or, with an injected delay, at
        exactly ``delay_steps`` after its request."""
        pending = self._pending
        if pending is None:
            return False
        if self.delay_steps is not None:
            return step - pending.step >= self.delay_steps
        return pending.future.done()

    def _integrate(self, step: int) -> None:
        """Take the pending chunk (waiting for it if need be); its steps before ``step`` are dropped."""
        pending, self._pending = self._pending, None
        assert pending is not None  # called only while a request is in flight
        chunk, t_ready = pending.future.result()  # re-raises the worker's error here, in the control loop
        m = step - pending.step
        rec = ChunkRecord(index=len(self.records), requested_at_step=pending.step,
                          latency_s=t_ready - pending.t_request, committed_steps=pending.committed,
                          guided_steps=pending.guided)
        self.records.append(rec)
        # n_action_steps from the step that is now: the actions are as far ahead of their observation as in a
        # synchronous loop that waited for the chunk; the chunk's later steps are its plan for those times
        rest = chunk[m: m + self.n_action_steps]
        if len(rest) == 0:  # every step of the chunk is in the past
            self._discarded += 1
            return
        rec.used_from_step, rec.dropped_steps = step, m
        self._actions = deque(self.check_bounds(rest, rec.index, m))
        self._plan_tail = chunk[m + self.n_action_steps:].astype(np.float32)  # its plan for the steps after those

    def predict_chunk(self) -> np.ndarray:
        """A chunk for the current history, predicted in the worker thread (waits for it)."""
        self._drain()
        if self._executor is None:
            raise RunnerClosedError("AsyncPolicyRunner was closed; build a new one")
        t0 = time.perf_counter()
        chunk, t_ready = self._executor.submit(self._work, self.snapshot()).result()
        self.records.append(ChunkRecord(index=len(self.records), requested_at_step=max(self.steps - 1, 0),
                                        latency_s=t_ready - t0))
        return chunk

    def select_action(self, obs: dict, audio_rate: int | None = None) -> np.ndarray:
        """Take this step's observation -> one action, without waiting for the policy unless the queue is empty."""
        if getattr(self, "_closed", False):
            raise RunnerClosedError("AsyncPolicyRunner was closed; build a new one")
        self._push(obs, audio_rate)
        step = self.steps - 1
        if self._ready(step):
            self._integrate(step)
        if not self._actions:
            t0 = time.perf_counter()
            while not self._actions:
                if self._pending is None:
                    self._request(step)
                self._integrate(step)
            if step > 0:  # the episode's first step always waits for its first chunk; later ones should not
                self._stalls += 1
                self._stall_wait += time.perf_counter() - t0
        action = self._actions.popleft()
        if self._pending is None and len(self._actions) <= self._threshold():
            self._request(step, action)
        return action
