"""The control loop on a real-kind rig with fake devices at the library boundary: Ctrl-C stops the arm first."""

from __future__ import annotations

import numpy as np
import pytest

from soundact.cli import main
from soundact.robot.arm import FakeArm, SafeArm
from soundact.robot.audio import FakeAudioBackend, FakeAudioDevice, InterfaceCapture
from soundact.robot.camera import FakeCamera
from soundact.robot.clock import SimClock
from soundact.robot.loop import RigDevices, run_policy
from soundact.robot.rig import parse_rig

RIG = {"kind": "real", "audio": {"kind": "interface", "device": "UMC404HD", "channels": [3, 4]},
       "camera": {"kind": "opencv"}, "arm": {"kind": "franka", "host": "10.0.0.2"},
       "sync": {"latency": {"video": 0.05, "audio": 0.1}},
       "workspace": {"low": [0.2, -0.4, 0.05], "high": [0.8, 0.4, 0.5]}}


def fake_devices(interrupt_after: int | None = None):
    clock = SimClock(10.0)
    backend = FakeAudioBackend([FakeAudioDevice("UMC404HD 192k", 4)], clock)
    rig = parse_rig(RIG, "rig.yaml")
    audio = InterfaceCapture(rig.audio, backend=backend, clock=clock.now)
    camera, arm = FakeCamera(), FakeArm((0.5, 0.0, 0.3))
    safe = SafeArm(arm, (0.2, -0.4, 0.05), (0.8, 0.4, 0.5), control_rate=20.0, max_speed=0.25)

    def pump():  # the drivers' threads: audio from the fake interface, a 30 fps camera
        if interrupt_after is not None and len(arm.commands) == interrupt_after:
            raise KeyboardInterrupt  # Ctrl-C arrives while the loop waits for the next observation
        backend.advance()
        t = clock.now()
        while pump.next_frame <= t:
            camera.push(pump.next_frame, np.full((40, 40, 3), 99, np.uint8))
            pump.next_frame += 1 / 30
    pump.next_frame = clock.now()
    return rig, RigDevices(camera, audio, safe, clock, None, pump), arm


def test_a_real_kind_rig_runs_with_fake_devices(tiny_policy):
    rig, dev, arm = fake_devices()
    res = run_policy(tiny_policy(), rig, devices=dev, episodes=1, max_steps=15)
    assert res.episodes[0]["steps"] == 15 and len(arm.commands) == 15
    assert arm.stops >= 1 and dev.camera.closed  # at rest after the episode, streams closed
    assert dev.audio._s.stream.closed


def test_ctrl_c_stops_the_arm_then_closes_the_streams(tiny_policy):
    rig, dev, arm = fake_devices(interrupt_after=5)
    with pytest.raises(KeyboardInterrupt):
        run_policy(tiny_policy(), rig, devices=dev, episodes=1, max_steps=100)
    assert arm.stops == 1 and len(arm.commands) == 5
    assert dev.camera.closed and dev.audio._s.stream.closed


def test_cli_bad_rig_is_one_line_exit_2(checkpoint, write_rig, capsys):
    rig = write_rig({**RIG, "arm": {"kind": "franka"}})
    assert main(["run", str(checkpoint), "--rig", str(rig)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "rig.yaml: arm.host: Field required" in err[0]
