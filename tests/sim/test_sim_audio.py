"""The stereo cue: the louder channel faces the source, the difference grows with its angle; delays, 1/r, no clicks."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import butter, lfilter

import soundact.sim as sim
from soundact.sim import scene
from soundact.sim.acoustics import SPEED_OF_SOUND, Room, Source, StereoRenderer, shadow_alpha
from soundact.sim.scenarios import Scenario, scenario_set
from soundact.sim.sounds import ClockSound

FS = 48_000
TIP = np.array([0.42, 0.0, 0.25])


def _noise_source(pos, seed=0, level=0.2):
    room = Room.around_table()
    n = StereoRenderer.required_length(room, n_blocks=40)
    # band-limited to 10 kHz: the cubic fractional delay is flat there (it dulls the top octave, like any
    # short interpolator, which would bias broadband levels by the fractional part of each delay)
    b, a = butter(6, 10_000 / (FS / 2))
    x = lfilter(b, a, np.random.default_rng(seed).standard_normal(n)).astype(np.float32) * 0.25
    return Source(x, np.asarray(pos, float), level, "noise"), room


def _levels(src, room, tip=TIP, blocks=10, **kw):
    kw = {"mic_noise": 0.0, "ambient_level": 0.0, "table": (scene.TABLE_X, scene.TABLE_Y), **kw}
    r = StereoRenderer([src], room, scene.mic_offsets(), n_blocks=40, **kw)
    r.start(tip)
    x = np.concatenate([r.step(tip) for _ in range(blocks)], axis=1).astype(np.float64)
    return 10 * np.log10(np.mean(x**2, axis=1)), x


def _ild_at_angle(deg, dist=0.6, **kw):
    """Left-minus-right level (dB) of a broadband source at ``deg`` to the left of straight ahead, same height."""
    mic_centre = TIP + scene.CAMERA_OFFSET
    a = np.radians(deg)
    pos = mic_centre + dist * np.array([np.cos(a), np.sin(a), 0.0])
    src, room = _noise_source(pos)
    lv, _ = _levels(src, room, **kw)
    return lv[0] - lv[1]


@pytest.mark.parametrize("room_kw", [dict(), dict(reverb=False)])
def test_louder_channel_faces_the_source_and_difference_grows_with_angle(room_kw):
    angles = [0, 15, 30, 60, 90]
    left = [_ild_at_angle(a, **room_kw) for a in angles]
    right = [_ild_at_angle(-a, **room_kw) for a in angles]
    assert abs(left[0]) < 1.0  # straight ahead: no difference to speak of
    assert all(v > 0.5 for v in left[1:]) and all(v < -0.5 for v in right[1:])
    assert np.all(np.diff(left) > 0), left  # grows with the angle
    assert np.all(np.diff(right) < 0), right
    assert left[-1] > 3.0  # and is strong at the side


def test_no_shadow_no_room_leaves_only_the_distance_difference():
    # with shadowing, the walls, the table and the tail off, the level difference is 20 log10(r_far / r_near)
    src, _ = _noise_source([0.42 - 0.02, 0.6, 0.41])
    room = Room.around_table(absorption=1.0)
    lv, _ = _levels(src, room, shadow=False, reverb=False, table=None)
    mics = TIP + scene.mic_offsets()
    r = np.linalg.norm(mics - src.position, axis=1)
    assert lv[0] - lv[1] == pytest.approx(20 * np.log10(r[1] / r[0]), abs=0.3)


def test_level_falls_6_db_per_doubling_of_distance_anechoic():
    room = Room.around_table(absorption=1.0)
    out = []
    centre = TIP + scene.CAMERA_OFFSET
    for d in (0.3, 0.6):
        src, _ = _noise_source(centre + [d, 0.0, 0.0])
        lv, _ = _levels(src, room, shadow=False, reverb=False, table=None)
        out.append(lv.mean())
    assert out[0] - out[1] == pytest.approx(6.0, abs=0.5)


def test_interaural_delay_matches_the_geometry():
    room = Room.around_table(absorption=1.0)
    centre = TIP + scene.CAMERA_OFFSET
    src, _ = _noise_source(centre + [0.0, 0.8, 0.0])  # straight to the left
    _, x = _levels(src, room, shadow=False, reverb=False, blocks=4, table=None)
    xc = np.correlate(x[1], x[0], mode="full")  # right vs left
    lag = int(np.argmax(xc)) - (x.shape[1] - 1)
    mics = TIP + scene.mic_offsets()
    r = np.linalg.norm(mics - src.position, axis=1)
    expected = (r[1] - r[0]) / SPEED_OF_SOUND * FS  # the right microphone hears it later
    assert lag == pytest.approx(expected, abs=1.0) and lag > 15


def test_shadow_shelf_is_plus_6_db_facing_and_deep_behind():
    assert shadow_alpha(np.array(1.0)) == pytest.approx(2.0)
    assert shadow_alpha(np.cos(np.radians(150.0))) == pytest.approx(0.1)


def _boundary_ratio(interpolate: bool, reverb: bool) -> float:
    """Largest sample step at block joins over the 99.9th percentile inside blocks, arm moving at full speed."""
    room = Room.around_table()
    n = StereoRenderer.required_length(room, n_blocks=40)
    # a pure 1 kHz tone: the per-sample step inside a block is small, so a jump at a join stands out
    tone = (0.3 * np.sin(2 * np.pi * 1000.0 * np.arange(n) / FS)).astype(np.float32)
    src = Source(tone, np.array([0.52, 0.40, 0.05]), 0.2)
    r = StereoRenderer([src], room, scene.mic_offsets(), n_blocks=40, mic_noise=0.0, ambient_level=0.0, reverb=reverb,
                       interpolate=interpolate, table=(scene.TABLE_X, scene.TABLE_Y))
    tip = TIP.copy()
    blocks = [r.start(tip)]
    for _ in range(28):  # 0 -> 0.70 m across, past the clock, at 0.5 m/s
        tip = tip + [0.0, 0.025, 0.0]
        blocks.append(r.step(tip))
    x = np.concatenate(blocks, axis=1).astype(np.float64)
    d = np.abs(np.diff(x, axis=1))
    joins = np.arange(1, len(blocks)) * 2400 - 1  # diff index spanning the last sample of one block and the next
    inside = np.delete(d, joins, axis=1)
    return float(d[:, joins].max() / np.percentile(inside, 99.9))


@pytest.mark.parametrize("reverb", [True, False])
def test_blocks_join_without_clicks_while_the_arm_moves(reverb):
    assert _boundary_ratio(interpolate=True, reverb=reverb) < 1.0


def test_the_click_check_catches_a_renderer_that_jumps_at_block_joins():
    # geometry switched at block boundaries instead of interpolated: the same measure sees the clicks
    assert _boundary_ratio(interpolate=False, reverb=False) > 1.8


def _band_ild(audio, freq):
    spec = np.abs(np.fft.rfft(audio * np.hanning(audio.shape[1]), axis=1)) ** 2
    f = np.fft.rfftfreq(audio.shape[1], 1 / FS)
    band = (f > freq * 0.95) & (f < freq * 1.05)
    return 10 * np.log10(spec[0, band].sum() / spec[1, band].sum())


def test_in_the_env_the_clock_side_is_the_louder_channel():
    # over the first second while the arm starts across towards the clock (as the expert does), every episode of
    # the in-distribution set has the louder channel at the clock's fundamental on the clock's side
    env = sim.RingOffEnv(render_image=False)
    for s in scenario_set("in_distribution"):
        obs, _ = env.reset(seed=s.seed, options={"scenario": s})
        toward = np.array([0.0, 0.01 if s.clock_side == "left" else -0.01, 0.0], np.float32)
        blocks = [obs["audio"]] + [env.step(toward)[0]["audio"] for _ in range(19)]
        freq = ClockSound.sample(np.random.default_rng(np.random.SeedSequence([s.seed, 0xA0D10]))).freq
        ild = _band_ild(np.concatenate(blocks, axis=1), freq)
        assert (ild > 1.0) if s.clock_side == "left" else (ild < -1.0), (s.name, ild)
    env.close()


def test_the_clock_falls_silent_when_pressed():
    env = sim.RingOffEnv(render_image=False, reverb=False, mic_noise=0.0, ambient_level=0.0)
    s = Scenario(9, "in_distribution", (0.52, 0.40), ee_start=(0.52, 0.40, 0.19))
    env.reset(seed=9, options={"scenario": s})
    for _ in range(20):
        obs, _, term, _, _ = env.step(np.array([0, 0, -0.02], np.float32))
        if term:
            break
    assert term
    # the renderer fades the clock out over the pressing block; the next block would be silent
    nxt = env._renderer.step(env.tip)
    assert np.abs(nxt).max() < 1e-6
    env.close()
