"""``RingOffEnv``: the beyond-sight ring-off task as a gymnasium environment (20 Hz control, 48 kHz stereo audio)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from . import scene
from .acoustics import SPEED_OF_SOUND, Room, Source, StereoRenderer
from .errors import SimError
from .scenarios import ALL_SETTINGS, Scenario, check_region, sample_scenario
from .sounds import FS, ClockSound, WavLibrary, synthesise

CONTROL_RATE = 20.0
BLOCK = int(FS / CONTROL_RATE)  # 2400 samples of audio per step
MAX_EPISODE_STEPS = 280  # 14 s
CLOCK_LEVEL = 0.2  # amplitude gain at 1 m of the clock (signals are normalised to RMS 0.25)
STATE_NAMES = ["ee_x", "ee_y", "ee_z", "press"]
ACTION_NAMES = ["dx", "dy", "dz"]
RESET_OPTIONS = ("scenario", "clock_side")


class RingOffEnv(gym.Env):
    """Find the ringing alarm clock beyond the wrist camera's view by ear, then press its top (ideally its red tag).

    Observation (a dict): ``image`` uint8 [H, W, 3] from the wrist camera; ``state`` float32 [4] = end-effector
    x, y, z (m, world) and press state (1 while pushing down on a surface); ``audio`` float32 [2, 2400] = the last
    50 ms of stereo audio at 48 kHz, channel 0 the left microphone, channel 1 the right.
    Action: float32 [3], the end effector's relative translation (dx, dy, dz) in metres for this step, each in
    [-max_step, max_step]. Pressing is moving down onto the clock's top.
    The episode terminates when the clock is pressed (info ``success``; ``precise_success`` when the tip is on the
    red tag) and is truncated after ``max_episode_steps`` (280 = 14 s) of free movement.

    In the memory settings the clock stops (or beeps once) and the arm is *held*: for the first
    :attr:`hold_steps` steps actions are ignored and the tip stays where it is (info ``held``), until the clock has
    been silent for the scenario's ``hold_silence_s``; the time limit counts from the release.

    ``setting`` picks the scenario distribution a reset draws from when no scenario is passed; pass
    ``options={"scenario": s}`` for a fixed one (see :mod:`soundact.sim.scenarios`).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": int(CONTROL_RATE)}

    def __init__(
        self,
        setting: str = "in_distribution",
        image_size: int = 224,
        *,
        render_mode: str | None = None,
        max_step: float = 0.025,
        max_episode_steps: int = MAX_EPISODE_STEPS,
        room_size: tuple[float, float, float] = (6.0, 5.0, 3.0),
        room_absorption: float = 0.35,
        reverb: bool = True,
        shadow: bool = True,
        mic_spacing: float = scene.MIC_SPACING,
        mic_noise: float = 1e-4,
        ambient_level: float = 5e-4,
        clock_region=None,
        distractor_dir: str | None = None,
        render_image: bool = True,
        compute_audio: bool = True,
    ):
        """One function on purpose: each argument checked, then the scene built, in order."""
        if setting not in ALL_SETTINGS:
            raise SimError(f"setting must be one of {', '.join(ALL_SETTINGS)}, got {setting!r}")
        if isinstance(image_size, bool) or not isinstance(image_size, (int, np.integer)) or not 16 <= image_size <= 640:
            raise SimError(f"image_size must be an int in [16, 640] (pixels, square), got {image_size!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise SimError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if not (0.001 <= float(max_step) <= 0.05):
            raise SimError(f"max_step must be in [0.001, 0.05] m per step, got {max_step!r}")
        if isinstance(max_episode_steps, bool) or not isinstance(max_episode_steps, (int, np.integer)) or max_episode_steps < 1:
            raise SimError(f"max_episode_steps must be a positive int, got {max_episode_steps!r}")
        if not (0.04 <= float(mic_spacing) <= 0.4):
            raise SimError(f"mic_spacing must be in [0.04, 0.4] m, got {mic_spacing!r}")
        for name, v in (("mic_noise", mic_noise), ("ambient_level", ambient_level)):
            if not (0.0 <= float(v) <= 0.1):
                raise SimError(f"{name} must be in [0, 0.1] (RMS, full scale = 1), got {v!r}")
        self.setting = setting
        self.image_size = int(image_size)
        self.render_mode = render_mode
        self.max_step = float(max_step)
        self.max_episode_steps = int(max_episode_steps)
        self.room = Room.around_table(room_size, room_absorption, scene.TABLE_HEIGHT)
        if not self.room.contains(np.array([[scene.TABLE_X[0], scene.TABLE_Y[0], -scene.TABLE_HEIGHT],
                                            [scene.TABLE_X[1], scene.TABLE_Y[1], 0.6]]), margin=0.0).all():
            raise SimError(
                f"room_size {self.room.size} is too small for the table (it stands 1 m from the back wall and needs "
                f"about {scene.TABLE_X[1] + 1.0:.1f} x {scene.TABLE_Y[1] - scene.TABLE_Y[0]:.1f} x "
                f"{scene.TABLE_HEIGHT + 0.6:.2f} m)"
            )
        self.reverb, self.shadow = bool(reverb), bool(shadow)
        self.mic_spacing = float(mic_spacing)
        self.mic_noise, self.ambient_level = float(mic_noise), float(ambient_level)
        self.clock_region = check_region(clock_region) if clock_region is not None else None
        self.wav_library = WavLibrary(distractor_dir, FS) if distractor_dir is not None else None
        self.render_image, self.compute_audio = bool(render_image), bool(compute_audio)

        lo, hi = scene.WORKSPACE_LOW, scene.WORKSPACE_HIGH
        self.observation_space = spaces.Dict(
            {
                "image": spaces.Box(0, 255, (self.image_size, self.image_size, 3), np.uint8),
                "state": spaces.Box(
                    np.array([lo[0], lo[1], lo[2], 0.0], np.float32), np.array([hi[0], hi[1], hi[2], 1.0], np.float32)
                ),
                "audio": spaces.Box(-1.0, 1.0, (2, BLOCK), np.float32),
            }
        )
        self.action_space = spaces.Box(-self.max_step, self.max_step, (3,), np.float32)
        self._scene = scene.Scene()
        self._mic_offsets = scene.mic_offsets(self.mic_spacing)
        self._renderer: StereoRenderer | None = None
        self._scenario: Scenario | None = None
        self._tip = np.array(scene.WORKSPACE_LOW, dtype=float)
        self._steps = 0
        self._done = True

    # -- privileged access (the scripted expert and the tests use it; a policy must not) -------------------------------
    @property
    def scenario(self) -> Scenario:
        if self._scenario is None:
            raise RuntimeError("RingOffEnv: call reset() first")
        return self._scenario

    @property
    def tip(self) -> np.ndarray:
        return self._tip.copy()

    @property
    def presses(self) -> list[str]:
        """What the tip pushed on so far this episode, one entry per pressing step ("clock", "decoy", ...)."""
        return list(self._presses)

    @property
    def steps(self) -> int:
        return self._steps

    @property
    def hold_steps(self) -> int:
        """Steps at the episode's start during which the arm is held still (0 outside the memory settings)."""
        return self._hold_steps

    @property
    def sound_end_step(self) -> int | None:
        """Privileged: the last step whose observation carries the clock's direct sound (None: it never stops)."""
        return self._sound_end_step

    @property
    def clock_onset_step(self) -> int:
        """Privileged: the first step whose observation carries the clock's sound (0 = already in the reset
        observation). The clock beeps in groups with silent gaps, so an episode can start in a gap; a listener
        cannot know the side before this step, and the scripted expert does not move before it either."""
        return self._clock_onset_step

    def clock_in_view(self, xy=None, margin_px: float = 0.0) -> bool:
        return scene.clock_in_view(self._tip, self.scenario.clock_xy if xy is None else xy, margin_px, self.image_size)

    @property
    def obstacles(self) -> scene.Obstacles:
        return self._obstacles

    # -- the gymnasium API ------------------------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = sorted(set(options) - set(RESET_OPTIONS))
        if unknown:
            raise SimError(f"reset options {unknown} are not known; allowed: {', '.join(RESET_OPTIONS)}")
        scenario = options.get("scenario")
        if scenario is not None:
            if not isinstance(scenario, Scenario):
                raise SimError(f"reset option 'scenario' must be a soundact.sim.scenarios.Scenario, got {type(scenario).__name__}")
            if "clock_side" in options:
                raise SimError("reset options 'scenario' and 'clock_side' exclude each other (the scenario fixes the side)")
        else:
            side = options.get("clock_side")
            if side is not None and side not in ("left", "right"):
                raise SimError(f"reset option 'clock_side' must be 'left' or 'right', got {side!r}")
            scenario_seed = int(self.np_random.integers(0, 2**31 - 1))
            scenario = sample_scenario(self.setting, scenario_seed, side=side, region=self.clock_region)
        scenario.validate()
        self._setup(scenario)
        obs = self._observation(self._audio_start(), pressed=False)
        return obs, self._info(success=False, precise=False, pressed=None)

    def step(self, action):
        if self._done:
            raise RuntimeError("RingOffEnv.step() called on an episode that has ended (terminated or truncated); call reset()")
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (3,):
            raise SimError(f"action must have 3 values (dx, dy, dz in metres), got shape {np.shape(action)}")
        if not np.all(np.isfinite(a)):
            raise SimError(f"action must be finite, got {a.tolist()}")
        a = np.clip(a, -self.max_step, self.max_step)  # a real arm's velocity limit, not an error
        held = self._steps < self._hold_steps
        if held:
            a = np.zeros(3)  # the arm is held: the policy is asked, the tip does not move
        tip_before = self._tip
        self._tip, pushed = scene.move_tip(self._tip, a, self._obstacles)
        self._steps += 1
        surface, k = self._obstacles.surface(self._tip)
        in_contact = self._tip[2] <= surface + scene.TIP_RADIUS + 1e-6
        pressed = bool(pushed and in_contact)
        owner = self._obstacles.owner[k] if (pressed and k >= 0) else (scene.TABLE if pressed else None)
        success = pressed and owner == scene.CLOCK
        precise = success and bool(np.all(np.abs(self._tip[:2] - np.asarray(self.scenario.clock_xy)) <= scene.TAG_HALF[:2]))
        if pressed and owner is not None:  # a press always has an owner (the table at least)
            self._presses.append(owner)
        self._scene.set_tip(self._tip)
        audio = self._audio_step(tip_before, mute_clock=success)
        obs = self._observation(audio, pressed)
        terminated = bool(success)
        truncated = bool(not terminated and self._steps >= self.max_episode_steps + self._hold_steps)
        self._done = terminated or truncated
        reward = (1.0 + (0.5 if precise else 0.0)) if success else 0.0
        return obs, reward, terminated, truncated, self._info(success, precise, owner, held)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        return self._scene.render("overview", (480, 640))

    def close(self):
        self._scene.close()
        self._renderer = None

    # -- internals -----------------------------------------------------------------------------------------------------
    def _setup(self, s: Scenario) -> None:
        self._scenario = s
        self._tip = np.array(s.ee_start, dtype=float)
        self._steps = 0
        self._done = False
        self._presses: list[str] = []
        self._obstacles = scene.Obstacles.build(s.clock_xy, s.decoy_xy, s.clutter)
        self._scene.configure(s.clock_xy, s.decoy_xy, s.clutter)
        self._scene.set_tip(self._tip)
        self._clock_onset_step = 0
        self._sound_end_step: int | None = None
        self._hold_steps = 0
        if self.compute_audio:
            self._renderer = self._build_audio(s)
        elif s.clock_stop_s is not None or s.beep_s is not None:
            # no audio rendered, but the hold (which is part of the task) still follows the clock's timeline
            clock, clock_pos = self._clock_signal(s)
            self._clock_onset_step = self._onset_step(clock, clock_pos, s.ee_start)
            self._set_hold(s, clock, clock_pos)

    def _n_blocks(self, s: Scenario) -> int:
        """Audio blocks an episode can need: the time limit, plus the hold of a memory setting (at most the
        sound, its onset and the silence: bounded by the scenario's fields)."""
        extra = 0
        if s.hold_silence_s:
            sound = s.clock_stop_s if s.clock_stop_s is not None else (s.beep_onset_s + (s.beep_s or 0.0))
            extra = int(np.ceil((sound + s.hold_silence_s + 2.0) * CONTROL_RATE))  # + the alarm's longest gap
        return self.max_episode_steps + 1 + extra

    def _clock_signal(self, s: Scenario) -> tuple[np.ndarray, np.ndarray]:
        """The clock's mono signal (in the renderer's source time) and its position. The memory settings stop it
        (a 3 ms fade, as the beeps have) or replace it by one beep; the paper's settings leave it ringing."""
        need = StereoRenderer.required_length(self.room, FS, BLOCK, self._n_blocks(s))
        rng = np.random.default_rng(np.random.SeedSequence([s.seed, 0xA0D10]))
        sound = ClockSound.sample(rng)
        clock_pos = np.array([s.clock_xy[0], s.clock_xy[1], scene.SOUND_HEIGHT])
        if s.beep_s is not None:
            # source sample i reaches the output at i - offset + delay: put the beep's start at beep_onset_s of
            # the episode's audio (delay aside), one beep in a pattern longer than the episode
            offset = StereoRenderer.delay_pad(self.room, FS) + BLOCK
            period = need / FS + 1.0
            start = (offset + int(round(s.beep_onset_s * FS))) / FS
            single = ClockSound(sound.freq, 1, float(s.beep_s), period, period - start).render(need, FS)
            alarm = sound.render(need, FS)  # the beep is as loud as the alarm's beeps (not scaled to its RMS)
            return (single * (np.abs(alarm).max() / max(float(np.abs(single).max()), 1e-12))).astype(np.float32), clock_pos
        clock = sound.render(need, FS)
        if s.clock_stop_s is not None:
            loud = np.flatnonzero(np.abs(clock) > 0.05 * float(np.max(np.abs(clock))))
            stop = int(loud[0]) + int(round(s.clock_stop_s * FS)) if len(loud) else 0
            fade = int(0.003 * FS)
            clock = clock.copy()
            clock[stop:stop + fade] *= np.linspace(1.0, 0.0, len(clock[stop:stop + fade]), dtype=clock.dtype)
            clock[stop + fade:] = 0.0
        return clock, clock_pos

    def _set_hold(self, s: Scenario, clock: np.ndarray, clock_pos: np.ndarray) -> None:
        """The last step with the clock's direct sound, and the hold: until it has been silent hold_silence_s."""
        loud = np.flatnonzero(np.abs(clock) > 1e-4)
        if not len(loud):
            return
        self._sound_end_step = self._arrival_step(int(loud[-1]), clock_pos, s.ee_start)
        if s.hold_silence_s:
            self._hold_steps = self._sound_end_step + int(np.ceil(s.hold_silence_s * CONTROL_RATE))

    def _build_audio(self, s: Scenario) -> StereoRenderer:
        n_blocks = self._n_blocks(s)
        clock, clock_pos = self._clock_signal(s)
        need = len(clock)
        self._clock_onset_step = self._onset_step(clock, clock_pos, s.ee_start)
        if s.clock_stop_s is not None or s.beep_s is not None:
            self._set_hold(s, clock, clock_pos)
        level = CLOCK_LEVEL * 10 ** (s.clock_level_db / 20)
        sources = [Source(clock, clock_pos, level, "clock")]
        for i, d in enumerate(s.distractors):
            drng = np.random.default_rng(np.random.SeedSequence([s.seed, 0xD157, i]))
            x = self.wav_library.clip(d.kind, need, drng) if self.wav_library is not None else synthesise(d.kind, need, FS, drng)
            pos = np.asarray(d.position, dtype=float)
            if not self.room.contains(pos[None], margin=0.05)[0]:
                raise SimError(
                    f"scenario {s.name or s.seed!r}: distractors[{i}].position {pos.tolist()} is outside the room "
                    f"(room {self.room.size} m with the table origin at {self.room.table_origin})"
                )
            sources.append(Source(x, pos, level * 10 ** (d.level_db / 20), d.kind))
        # the noise generators follow the env's seeded np_random, so reset(seed=...) fixes them too
        noise_rng = np.random.default_rng(self.np_random.integers(0, 2**63 - 1))
        return StereoRenderer(
            sources, self.room, self._mic_offsets, fs=FS, block=BLOCK, n_blocks=n_blocks, reverb=self.reverb,
            shadow=self.shadow, mic_noise=self.mic_noise, ambient_level=self.ambient_level, rng=noise_rng,
            ref_tip=s.ee_start, table=(scene.TABLE_X, scene.TABLE_Y),
        )

    def _onset_step(self, clock: np.ndarray, clock_pos: np.ndarray, tip) -> int:
        loud = np.flatnonzero(np.abs(clock) > 0.05 * float(np.max(np.abs(clock))))
        if len(loud) == 0:
            return 0
        return self._arrival_step(int(loud[0]), clock_pos, tip)

    def _arrival_step(self, source_sample: int, clock_pos: np.ndarray, tip) -> int:
        """The step whose observation carries the clock's ``source_sample`` at the nearer microphone. Output
        sample s reads the source at offset + s - delay (StereoRenderer's time base); observation k >= 1 holds
        samples [(k - 1) * BLOCK, k * BLOCK), observation 0 the block before the start."""
        offset = StereoRenderer.delay_pad(self.room, FS) + BLOCK
        mics = np.asarray(tip, dtype=float)[None] + self._mic_offsets
        delay = float(np.min(np.linalg.norm(mics - clock_pos, axis=1))) * FS / SPEED_OF_SOUND
        s_out = source_sample - offset + delay
        return max(0, int(np.floor(s_out / BLOCK)) + 1)

    def _audio_start(self) -> np.ndarray:
        if self._renderer is None:
            return np.zeros((2, BLOCK), np.float32)
        return self._renderer.start(self._tip)

    def _audio_step(self, tip_before: np.ndarray, mute_clock: bool) -> np.ndarray:
        if self._renderer is None:
            return np.zeros((2, BLOCK), np.float32)
        return self._renderer.step(self._tip, mute=[0] if mute_clock else None)

    def _observation(self, audio: np.ndarray, pressed: bool) -> dict[str, np.ndarray]:
        if self.render_image:
            image = self._scene.render("wrist", self.image_size)
        else:
            image = np.zeros((self.image_size, self.image_size, 3), np.uint8)
        state = np.array([*self._tip, 1.0 if pressed else 0.0], dtype=np.float32)
        return {"image": image, "state": state, "audio": audio}

    def _info(self, success: bool, precise: bool, pressed: str | None, held: bool = False) -> dict[str, Any]:
        s = self.scenario
        return {
            "success": bool(success),
            "precise_success": bool(precise),
            "clock_side": s.clock_side,
            "time": self._steps / CONTROL_RATE,
            "step": self._steps,
            "pressed": pressed,  # what the tip pushed on this step: "clock", "decoy", "clutter", "table" or None
            "setting": s.setting,
            "scenario": s.name or str(s.seed),
            "clock_in_view": self.clock_in_view(),
            "held": bool(held),  # this step's action was ignored: the arm is held (memory settings)
        }



def record_held_start(setting: str, scenario) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What the microphones hear while a memory setting holds the arm still: the stereo audio up to the release
    ``[2, n]`` at the simulator's rate, each step's end sample in it ``[steps]``, and the tip's position (it does not
    move). Probes of the memory (a claims test, ``bench/memory_doa.py``) read the latch from this without a policy."""
    env = RingOffEnv(setting=setting, image_size=32, render_image=False)
    try:
        obs, _ = env.reset(seed=scenario.seed, options={"scenario": scenario})
        blocks = [obs["audio"]]
        while len(blocks) <= env.hold_steps:
            obs, *_ = env.step(np.zeros(3))
            blocks.append(obs["audio"])
        tip = np.asarray(env.tip, dtype=float)
    finally:
        env.close()
    return np.concatenate(blocks, axis=1), np.cumsum([b.shape[1] for b in blocks]), tip
