"""The rig's latency offsets applied to the live streams: each step sees every stream at the same event time."""

from __future__ import annotations

import numpy as np
import pytest

from soundact.robot.arm import FakeArm
from soundact.robot.audio import FedAudio
from soundact.robot.camera import FakeCamera
from soundact.robot.errors import CameraTimeoutError, NotReady
from soundact.robot.streams import LiveStreams

FS, BLOCK, DT = 1000, 50, 0.05


def drive(latency, ticks=21, camera_stops_at=None):
    """Frames show their event index; audio samples are their event index / 1e4; the arm moves 1 mm per tick."""
    cam, mic, arm = FakeCamera(timeout_s=0.3), FedAudio(FS), FakeArm((0.3, 0.0, 0.2))
    s = LiveStreams(cam, mic, arm, latency, state_dim=3)
    s.start()
    seen = {}
    for k in range(ticks):
        now = k * DT
        # what has arrived by now: frame j happened at j * DT and arrives latency['video'] later
        for j in range(k + 1):
            if (camera_stops_at is None or j < camera_stops_at) and j * DT + latency.get("video", 0) <= now + 1e-9 \
                    and j not in seen.setdefault("frames", set()):
                seen["frames"].add(j)
                cam.push(j * DT + latency.get("video", 0), np.full((2, 2, 3), j, np.uint8))
        for b in range(k + 1):
            t_first = b * DT + latency.get("audio", 0)  # host stamp of the block's first sample
            if t_first + (BLOCK - 1) / FS <= now + 1e-9 and b not in seen.setdefault("blocks", set()):
                seen["blocks"].add(b)
                i = b * BLOCK + np.arange(BLOCK)
                mic.push(t_first, np.stack([i, i]) / 1e4)
        arm.position = np.array([0.3 + 0.001 * k, 0.0, 0.2])
        try:
            obs, t_ref = s.observe(now)
        except NotReady:
            continue
        yield k, now, t_ref, obs


def test_every_stream_is_read_at_the_same_corrected_time():
    lat = {"video": 0.1, "audio": 0.2}
    steps = list(drive(lat))
    assert steps, "never ready"
    first_ready = steps[0][0]
    assert first_ready * DT >= 0.2  # nothing before the slowest stream has caught up
    heard = []
    for _k, now, t_ref, obs in steps:
        assert t_ref == pytest.approx(now - 0.2)
        j = int(obs["image"][0, 0, 0])
        assert j == int(np.floor(t_ref / DT + 1e-9))  # the latest frame whose event time is <= t_ref
        last = obs["audio"][0, -1] * 1e4
        assert last == pytest.approx(round(t_ref * FS) - 1)  # audio up to (not including) t_ref
        heard.append(obs["audio"][0] * 1e4)
        # the pose at t_ref: read when now was t_ref (the arm's own latency is 0)
        assert obs["state"][0] == pytest.approx(0.3 + 0.001 * round(t_ref / DT), abs=1e-6)
    # consecutive steps' blocks join without a gap or an overlap
    joined = np.concatenate(heard)
    assert np.allclose(np.diff(joined), 1.0, atol=1e-2) and joined[0] == 0


def test_without_latency_the_newest_items_are_used():
    steps = list(drive({}))
    k, now, t_ref, obs = steps[-1]
    assert t_ref == now and int(obs["image"][0, 0, 0]) == k


def test_a_camera_that_stops_delivering_times_out():
    with pytest.raises(CameraTimeoutError, match=r"delivered no frame for 0.350 s \(timeout 0.3 s\)"):
        for _ in drive({}, ticks=30, camera_stops_at=10):
            pass
