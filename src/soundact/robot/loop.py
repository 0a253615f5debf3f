"""The control loop, ``run_policy`` and ``record_demonstrations``.

One loop serves both: at every tick of the control rate it takes the aligned observation of the live streams
(:class:`~.streams.LiveStreams`), asks a policy runner (or a demonstrator) for an action, sends it through
:class:`~.arm.SafeArm`, and sleeps until the next tick. Whatever ends it early (a device error, an unsafe action,
Ctrl-C) stops the arm first, then closes the streams, then propagates.

Recording taps the raw streams (every frame, audio block and pose with its host stamp) and, at the end of each
episode, turns them into an episode through the synchroniser (:func:`soundact.data.sync.synchronize`, with the
rig's ``sync`` config) and appends it to the store, whose commit protocol keeps every finished episode. An episode
cut short by a failure or Ctrl-C is **saved as partial**, flagged ``partial: true`` with the ``stop_reason`` in its
info, when it synchronises (at least two control steps of every stream), else discarded with a log line;
``discard_partial=True`` drops it always.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .arm import ArmState, SafeArm
from .clock import RealClock, SimClock
from .errors import DeviceError, NotReady, RigError
from .rig import latencies, rig_source, sync_config, workspace_box
from .streams import LiveStreams

if TYPE_CHECKING:
    from ..experiments.evaluate import EvalReport

log = logging.getLogger(__name__)


@dataclass
class RigDevices:
    # duck-typed devices: a real or fake camera, capture and clock (see camera.py, audio.py)
    camera: Any
    audio: Any
    arm: SafeArm
    clock: Any
    sim: Any = None  # the SimArm of a sim rig, None for a real one
    pump: Callable[[], None] | None = None  # advances fake devices (tests), called while waiting


def open_rig(rig, *, control_rate: float, image_size: int = 224, clock=None, audio_backend=None) -> RigDevices:
    """Open every device of ``rig`` (checked against the rig: unknown device, wrong rate or channels -> RigError)."""
    where = rig_source(rig)
    low, high = workspace_box(rig)
    lim = rig.limits
    if rig.kind == "sim":
        from .sim_rig import build_sim

        clock = clock or (RealClock() if rig.sim.realtime else SimClock())
        sim_arm, camera, audio = build_sim(rig, image_size=image_size, clock=clock, control_rate=control_rate)
        arm, sim = sim_arm, sim_arm
    else:
        from .arm import open_arm
        from .audio import open_audio
        from .camera import open_camera

        clock = clock or RealClock()
        try:
            audio = open_audio(rig.audio, backend=audio_backend, clock=clock.now, where=where)
            camera = open_camera(rig.camera, clock=clock.now, where=where)
            arm, sim = open_arm(rig.arm, where=where), None
        except RigError as exc:  # every refusal names the rig file (a missing library does not know it)
            if str(exc).startswith(where):
                raise
            raise RigError(f"{where}: {exc}") from None
    safe = SafeArm(arm, low, high, control_rate=control_rate, max_speed=lim.max_speed,
                   max_axis_speed=lim.max_axis_speed, max_rotation_speed=lim.max_rotation_speed,
                   on_limit=lim.on_limit, where=where)
    pump = getattr(audio_backend, "advance", None)
    return RigDevices(camera, audio, safe, clock, sim, pump)


class StopLoop(Exception):
    """Internal: the episode ended normally."""


@dataclass
class LoopStats:
    steps: int = 0
    overruns: int = 0  # ticks that started late (the previous one took longer than the period)
    not_ready_waits: int = 0


class ControlLoop:
    def __init__(self, devices: RigDevices, *, rate: float, state_dim: int, latency: dict, tap=None,
                 startup_timeout_s: float = 5.0):
        self.dev = devices
        self.rate, self.period = float(rate), 1.0 / float(rate)
        self.streams = LiveStreams(devices.camera, devices.audio, devices.arm, latency, state_dim=state_dim, tap=tap)
        self.startup_timeout_s = startup_timeout_s
        self.stats = LoopStats()

    def _observe(self, first: bool) -> dict:
        clock = self.dev.clock
        deadline = clock.now() + (self.startup_timeout_s if first else self.period)
        while True:
            if self.dev.pump is not None:
                self.dev.pump()
            now = clock.now()
            try:
                obs, _ = self.streams.observe(now)
                return obs
            except NotReady as exc:
                if now >= deadline:
                    raise DeviceError(f"the streams did not reach the step's time ({exc}): "
                                      f"{self.streams.describe(now)}; is a latency in the rig too small?") from None
                self.stats.not_ready_waits += 1
                clock.wait(0.002)

    def episode(self, act: Callable[[dict], np.ndarray | None], max_steps: int) -> int:
        """Run one episode: ``act(obs)`` gives an action (or None: nothing sent, e.g. while teleoperated)."""
        clock, arm = self.dev.clock, self.dev.arm
        steps = 0
        t_next = clock.now()
        while steps < max_steps and not getattr(self.dev.sim, "done", False):
            obs = self._observe(first=steps == 0)
            action = act(obs)
            if action is not None:
                a = np.asarray(action, dtype=np.float64).reshape(-1)
                arm.move_relative(a[:3], a[3:6] if a.size >= 6 else None)
            steps += 1
            t_next += self.period
            now = clock.now()
            if now > t_next + 1e-9 and not isinstance(clock, SimClock):
                self.stats.overruns += 1
                t_next = now  # do not try to catch up: a burst of steps would be a burst of motion
            clock.sleep_until(t_next)
        if self.streams.tap is not None:  # a recording keeps what arrived after the last step's move too
            self.streams.flush(clock.now())
        self.stats.steps += steps
        return steps


def safe_stop(devices: RigDevices, reason: str) -> None:
    """Stop the arm (first: it is what can hurt), then the streams."""
    log.warning("stopping the arm: %s", reason)
    try:
        devices.arm.stop()
    except Exception as exc:  # noqa: BLE001 - a failed stop must not hide why we stopped
        log.error("arm.stop() failed: %s", exc)


def _check_action_dim(dim: int) -> None:
    if dim not in (3, 6):
        raise RigError(f"the policy's action has {dim} values; the arm protocol takes 3 (a translation) or 6 "
                       "(translation + rotation vector)")


@dataclass
class RunResult:
    episodes: list[dict] = field(default_factory=list)
    report: EvalReport | None = None  # for a sim rig
    stats: LoopStats = field(default_factory=LoopStats)
    runner_stats: list = field(default_factory=list)
    clamped: int = 0  # commands SafeArm clamped


def run_policy(policy, rig, *, use_async: bool = False, device: str = "cpu", episodes: int | None = None,
               max_steps: int | None = None, scenarios: list | None = None, clock=None, audio_backend=None,
               devices: RigDevices | None = None, prompt: Callable[[int], None] | None = None,
               precision: str | None = None) -> RunResult:
    """Drive ``rig``'s arm with ``policy`` at the spec's control rate.

    A sim rig plays the setting's fixed scenarios (``episodes``: the first N) and returns an ``EvalReport`` like
    ``evaluate``; a real rig plays ``episodes`` (default 1) of ``max_steps`` (default one minute), calling
    ``prompt(i)`` before each (e.g. to wait for the operator to reset the scene).
    """
    from ..precision import inference_precision
    from ..runtime import AsyncPolicyRunner, PolicyRunner

    spec = policy.spec
    rate = float(spec.observation.control_rate)
    _check_action_dim(spec.action.dim)
    if abs(rig.sync.control_rate - rate) > 1e-9:
        log.warning("the rig's sync.control_rate is %s Hz, the policy runs at %s Hz", rig.sync.control_rate, rate)
    dev = devices or open_rig(rig, control_rate=rate, image_size=spec.observation.image_size, clock=clock,
                              audio_backend=audio_backend)
    plan, report, n_episodes, max_steps = _episode_plan(rig, scenarios, episodes, max_steps, rate)
    choice = inference_precision(spec.training.precision, device, precision)
    cls = AsyncPolicyRunner if use_async else PolicyRunner
    kwargs: dict[str, Any] = {"control_rate": rate} if use_async else {}
    runner = cls(policy, audio_rate=dev.audio.rate, device=device, autocast_bf16=choice.bf16, **kwargs)
    loop = ControlLoop(dev, rate=rate, state_dim=spec.observation.state_dim, latency=latencies(rig),
                       startup_timeout_s=getattr(rig, "startup_timeout_s", 5.0))
    result = RunResult(report=report, stats=loop.stats)
    act = lambda obs: runner.select_action(obs, audio_rate=dev.audio.rate)  # noqa: E731
    try:
        loop.streams.start()
        for i in range(n_episodes):
            loop.streams.reset_episode()
            runner.reset()
            if dev.sim is not None:
                dev.sim.begin(plan.scenario(i))
            elif prompt is not None:
                prompt(i)
            steps = loop.episode(act, max_steps)
            dev.arm.stop()  # at rest between episodes
            outcome: dict[str, Any] = {"episode": i, "steps": steps}
            if dev.sim is not None:
                assert report is not None  # a sim rig's run has its report
                outcome.update(_sim_outcome(dev, plan.scenario(i), steps, report))
            result.episodes.append(outcome)
            result.runner_stats.append(runner.stats().as_dict())
            log.info("episode %d: %s", i, outcome)
    except BaseException as exc:
        safe_stop(dev, f"{type(exc).__name__}: {exc}")
        raise
    finally:
        result.clamped = dev.arm.stats.clamped_speed + dev.arm.stats.clamped_workspace
        if hasattr(runner, "close"):
            runner.close()
        _close(dev, loop)
    return result


def _episode_plan(rig, scenarios: list | None, episodes: int | None, max_steps: int | None, rate: float):
    """(the sim rig's episodes or None, its report or None, how many episodes, the step limit of each)."""
    if rig.kind != "sim":
        return None, None, episodes or 1, max_steps or int(60 * rate)
    from ..experiments.evaluate import EvalReport
    from ..sim.scenarios import scenario_set
    from .sim_rig import SimEpisodes

    scenarios = list(scenario_set(rig.sim.setting) if scenarios is None else scenarios)
    n = episodes or rig.sim.episodes
    scenarios = scenarios[:n] if n else scenarios
    # the env's own limit ends a sim episode
    return SimEpisodes(rig.sim.setting, scenarios), EvalReport(rig.sim.setting), len(scenarios), max_steps or (1 << 30)


def _sim_outcome(dev: RigDevices, scenario, steps: int, report) -> dict[str, Any]:
    """A sim episode's record, added to ``report``; returns what the run's outcome line shows of it."""
    from ..experiments.evaluate import episode_outcome

    watch = dev.sim.watch
    record = episode_outcome(dev.sim.env, scenario, dev.sim.info, steps, watch.first_in_view_step, watch.first_side)
    report.episodes.append(record)
    return {"scenario": record.scenario, "seed": record.seed, "success": record.success,
            "precise_success": record.precise_success}


def _close(dev: RigDevices, loop: ControlLoop) -> None:
    """The streams, then the arm; an arm that fails to close is logged, not raised over the run's own error."""
    loop.streams.close()
    try:
        dev.arm.close()
    except Exception as exc:  # noqa: BLE001
        log.error("closing the arm: %s", exc)


# -- recording -----------------------------------------------------------------------------------------------------
class EpisodeRecorder:
    """Taps every raw item of the streams for one episode; :meth:`synchronized` makes it an episode."""

    def __init__(self):
        self.clear()

    def clear(self) -> None:
        self.frames: list[tuple[float, np.ndarray]] = []
        self.blocks: list[tuple[float, np.ndarray]] = []
        self.poses: list[tuple[float, ArmState]] = []

    def frame(self, t, image) -> None:
        self.frames.append((t, np.asarray(image)))

    def audio(self, t, block) -> None:
        self.blocks.append((t, np.asarray(block, np.float32)))

    def pose(self, t, state) -> None:
        if self.poses and t <= self.poses[-1][0]:
            return  # several reads in one tick (a step that waited): the synchroniser needs increasing stamps
        self.poses.append((t, state))

    def synchronized(self, cfg, rate: int):
        from ..data.sync import AudioBlocks, Stream, synchronize

        if not (self.frames and self.blocks and self.poses):
            from ..data.sync import SyncError

            raise SyncError("nothing recorded yet")
        ts = np.array([t for t, _ in self.poses])
        quat = self.poses[0][1].orientation is not None
        pose = np.stack([np.concatenate([p.position, p.orientation]) if quat else np.asarray(p.position, np.float64)
                         for _, p in self.poses])
        grip = np.array([p.gripper for _, p in self.poses], np.float64)
        return synchronize(
            video=Stream(np.array([t for t, _ in self.frames]), np.stack([f for _, f in self.frames])),
            audio=AudioBlocks(np.array([t for t, _ in self.blocks]), [b for _, b in self.blocks], int(rate)),
            pose=Stream(ts, pose), gripper=Stream(ts, grip), config=cfg,
        )


@dataclass
class RecordResult:
    saved: list[int] = field(default_factory=list)  # store indices of the episodes written
    partial: int | None = None  # the store index of a partial episode, if one was saved
    discarded: bool = False


def _store_meta(rig, rate: int, image_size, quat: bool) -> dict:
    pose = ["ee_x", "ee_y", "ee_z"] + (["ee_qx", "ee_qy", "ee_qz", "ee_qw"] if quat else [])
    meta = {"control_rate": float(rig.sync.control_rate), "audio_rate": int(rate), "audio_channels": 2,
            "state_names": pose + ["gripper" if rig.kind == "real" else "press"],
            "action_names": ["dx", "dy", "dz"] + (["drx", "dry", "drz"] if quat else []),
            "source": "robot" if rig.kind == "real" else "sim-rig", "rig": rig.name,
            "latency": latencies(rig)}
    if image_size:
        meta["image_size"] = list(image_size)
    return meta


def record_demonstrations(rig, out, *, episodes: int = 1, scripted: bool = False, max_steps: int | None = None,
                          seed: int = 0, discard_partial: bool = False, clock=None, audio_backend=None,
                          devices: RigDevices | None = None, prompt: Callable[[int], None] | None = None,
                          after_episode: Callable[[int, RigDevices], None] | None = None) -> RecordResult:
    """Record ``episodes`` demonstrations into the store at ``out`` (created, or appended to).

    Teleoperated (default): nothing is sent to the arm; it is moved by hand or by a teleoperation device while the
    streams are recorded. ``scripted``: the simulator's scripted expert drives a sim rig (a real rig's scripted
    motions are task-specific: pass your own through the loop's Python API). An episode stopped by an error
    (Ctrl-C too) is saved as partial unless ``discard_partial``; the raised exception carries the
    :class:`RecordResult` as ``record_result``.
    """
    cfg = _recording_sync_config(rig)
    rate_ctrl = float(cfg.control_rate)
    if scripted and rig.kind != "sim":
        raise RigError(f"{rig_source(rig)}: --scripted drives the simulator's expert; a real rig records "
                       "teleoperated demonstrations")
    image_size = rig.sim.image_size or 224 if rig.kind == "sim" else None
    dev = devices or open_rig(rig, control_rate=rate_ctrl, image_size=image_size or 224, clock=clock,
                              audio_backend=audio_backend)
    quat = rig.kind == "real"  # real arms report an orientation; the simulated tip has none
    out = Path(out)
    store = _open_store(out, rig, int(cfg.audio_rate or dev.audio.rate), cfg.image_size or image_size, quat)
    rec = EpisodeRecorder()
    loop = ControlLoop(dev, rate=rate_ctrl, state_dim=7 if quat else 3, latency=latencies(rig), tap=rec,
                       startup_timeout_s=getattr(rig, "startup_timeout_s", 5.0))
    if max_steps is None:
        max_steps = (1 << 30) if rig.kind == "sim" else int(30 * rate_ctrl)
    episode = _RecordedEpisode(rig, dev, loop, rec, cfg, store, scripted, seed)
    result = RecordResult()
    i = 0
    try:
        loop.streams.start()
        for i in range(episodes):
            result.saved.append(episode.record(i, max_steps, prompt))
            log.info("episode %d saved as store episode %d", i, result.saved[-1])
            if after_episode is not None:
                after_episode(i, dev)
    except BaseException as exc:
        reason = f"{type(exc).__name__}: {exc}"
        safe_stop(dev, reason)
        _keep_partial(episode, result, i, reason, discard_partial, out)
        exc.record_result = result  # type: ignore[attr-defined]  # what was kept, for the caller that catches (any exception, Ctrl-C too)
        raise
    finally:
        _close(dev, loop)
    return result


def _recording_sync_config(rig):
    """The rig's sync settings, with the pose and gripper gaps widened to a tick and a half: the loop reads the
    pose once per tick, so a gap of one tick (plus jitter) is no dropout."""
    cfg = sync_config(rig)
    rate_ctrl = float(cfg.control_rate)
    gaps = {"video": 0.1, "pose": 0.05, "gripper": 0.2, **cfg.max_gap}
    cfg.max_gap = {**gaps, **{k: max(gaps[k], 1.5 / rate_ctrl) for k in ("pose", "gripper")}}
    return cfg


def _open_store(out: Path, rig, audio_rate: int, image_size, quat: bool):
    from ..data.store import EpisodeStore

    if out.exists():
        return EpisodeStore.open(out, mode="a")
    size = tuple(image_size) if isinstance(image_size, (list, tuple)) else (
        (image_size, image_size) if image_size is not None else None)
    return EpisodeStore.create(out, _store_meta(rig, audio_rate, size, quat))


class _RecordedEpisode:
    """One demonstration at a time: the scene set up (a sim rig's scenario), the loop run, the episode saved."""

    def __init__(self, rig, dev: RigDevices, loop: ControlLoop, rec: EpisodeRecorder, cfg, store, scripted: bool,
                 seed: int):
        from .sim_rig import SimEpisodes

        self.rig, self.dev, self.loop, self.rec, self.cfg, self.store = rig, dev, loop, rec, cfg, store
        self.expert = None
        if scripted:
            from ..sim.expert import ScriptedExpert

            self.expert = ScriptedExpert()
        self.plan = SimEpisodes(rig.sim.setting, seed=seed) if rig.kind == "sim" else None

    def record(self, i: int, max_steps: int, prompt: Callable[[int], None] | None) -> int:
        """Episode ``i``, recorded and saved; returns its index in the store. ``prompt(i)`` (a real rig) waits for
        the operator once the streams are reset."""
        dev, expert = self.dev, self.expert
        self.loop.streams.reset_episode()
        self.rec.clear()
        info: dict[str, Any] = {"rig": self.rig.name, "partial": False}
        if dev.sim is not None:
            assert self.plan is not None  # a sim rig's episodes come from its plan
            sc = self.plan.scenario(i)
            dev.sim.begin(sc)
            info.update(seed=int(sc.seed), scenario=sc.name or str(sc.seed), clock_side=sc.clock_side)
            if expert is not None:
                expert.reset(sc.seed)
        elif prompt is not None:
            prompt(i)
        act = (lambda obs: expert.act(dev.sim.env)) if expert is not None else (lambda obs: None)
        steps = self.loop.episode(act, max_steps)
        dev.arm.stop()
        if dev.sim is not None:
            info.update(success=bool(dev.sim.info.get("success")), env_steps=steps)
        return self.save(info)

    def save(self, info: dict) -> int:
        ep = self.rec.synchronized(self.cfg, self.dev.audio.rate)
        ep.info.update(info)
        return ep.append_to(self.store)


def _keep_partial(episode: _RecordedEpisode, result: RecordResult, i: int, reason: str, discard: bool,
                  out: Path) -> None:
    """After an error in episode ``i``: save what it recorded as a partial episode, or discard it."""
    from ..data.sync import SyncError

    if discard:
        result.discarded = True
        log.warning("episode %d discarded (discard_partial); %d finished episode(s) are in %s", i,
                    len(result.saved), out)
        return
    try:
        result.partial = episode.save({"rig": episode.rig.name, "partial": True, "stop_reason": reason})
        log.warning("episode %d saved as partial (store episode %d)", i, result.partial)
    except SyncError as sync_exc:
        result.discarded = True
        log.warning("episode %d discarded: too little recorded to synchronise (%s)", i, sync_exc)
