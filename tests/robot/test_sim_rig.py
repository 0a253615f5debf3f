"""The simulator as a rig: `soundact run` scores like `soundact eval`; `soundact record` writes synchronised
episodes; a camera that stops mid-recording stops the arm and loses no finished episode."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from soundact.cli import main
from soundact.experiments.evaluate import evaluate
from soundact.robot.errors import CameraTimeoutError
from soundact.robot.loop import open_rig, record_demonstrations, run_policy
from soundact.robot.rig import parse_rig

SIM = {"kind": "sim", "sim": {"max_steps": 12, "image_size": 32, "episodes": 2}}


def test_soundact_run_on_the_sim_rig_reports_what_eval_reports(checkpoint, write_rig, tmp_path, capsys):
    from soundact.checkpoint import load_policy

    rig = write_rig(SIM, "sim.yaml")
    assert main(["run", str(checkpoint), "--rig", str(rig), "--out", str(tmp_path / "out")]) == 0
    printed = capsys.readouterr().out
    got = json.loads((tmp_path / "out" / "run-in_distribution.json").read_text())
    want = evaluate(load_policy(checkpoint), "in_distribution", image_size=32, max_episodes=2, max_episode_steps=12,
                    progress=False).to_json()
    assert got == want
    assert f"in_distribution: SR {want['sr']:.2f}  PSR {want['psr']:.2f}  (2 episodes)" in printed
    assert all(e["steps"] <= 12 for e in got["episodes"])  # stopped at each episode's end


def test_a_policy_that_succeeds_sometimes_scores_the_same_as_evaluate(tiny_policy):
    # a policy that always steps down: it presses the clock where the clock is below the start, not elsewhere
    from soundact.sim.scenarios import Scenario

    policy = tiny_policy(down=True)
    scenarios = [Scenario(seed=11, setting="in_distribution", clock_xy=(0.5, 0.1), ee_start=(0.5, 0.1, 0.25)),
                 Scenario(seed=12, setting="in_distribution", clock_xy=(0.5, 0.4), ee_start=(0.5, -0.3, 0.25))]
    rig = parse_rig({"kind": "sim", "sim": {"max_steps": 20, "image_size": 32}})
    got = run_policy(policy, rig, scenarios=scenarios)
    want = evaluate(policy, "in_distribution", image_size=32, max_episode_steps=20, scenarios=scenarios, progress=False)
    assert got.report.sr == want.sr == 0.5
    assert got.report.to_json() == want.to_json()
    assert got.episodes[0]["steps"] < 20  # ended at the press, not at the time limit


def test_the_report_says_where_each_episode_ended(tiny_policy):
    """What the tip pressed on and its final distance to the clock and the decoy: what tells a timeout near the
    decoy from a miss to the wrong side."""
    from soundact.sim.scenarios import Scenario

    policy = tiny_policy(down=True)  # always steps down: presses whatever is below the start
    scenarios = [Scenario(seed=11, setting="clutter_decoy", clock_xy=(0.5, 0.1), decoy_xy=(0.5, 0.4),
                          ee_start=(0.5, 0.4, 0.25)),
                 Scenario(seed=12, setting="in_distribution", clock_xy=(0.5, 0.1), ee_start=(0.5, 0.1, 0.25))]
    r = evaluate(policy, "in_distribution", image_size=32, max_episode_steps=20, scenarios=scenarios, progress=False)
    on_decoy, on_clock = r.to_json()["episodes"]
    assert not on_decoy["success"] and on_decoy["presses"][0] == "decoy"
    assert on_decoy["tip_to_decoy_m"] < 0.02 and abs(on_decoy["tip_to_clock_m"] - 0.3) < 0.02
    # the decoy is 30 cm to the clock's left: the miss is across the table (+y), not in depth
    dx, dy = on_decoy["tip_from_clock_xy_m"]
    assert abs(dx) < 0.02 and abs(dy - 0.3) < 0.02 and math.hypot(dx, dy) == pytest.approx(on_decoy["tip_to_clock_m"], abs=1e-3)
    assert on_clock["success"] and on_clock["presses"] == ["clock"] and on_clock["tip_to_decoy_m"] is None
    assert on_clock["tip_to_clock_m"] < 0.02


def test_async_runner_drives_the_sim_rig_too(tiny_policy):
    rig = parse_rig({**SIM, "sim": {**SIM["sim"], "episodes": 1}})
    res = run_policy(tiny_policy(), rig, use_async=True)
    assert len(res.report.episodes) == 1 and res.episodes[0]["steps"] == 12
    assert res.runner_stats[0]["chunks"] >= 2


def test_record_scripted_demonstrations_through_the_synchroniser(tmp_path):
    from soundact.data.store import EpisodeStore

    rig = parse_rig({"kind": "sim", "sim": {"image_size": 32, "max_steps": 40}})
    res = record_demonstrations(rig, tmp_path / "demos.zarr", episodes=2, scripted=True, max_steps=25)
    store = EpisodeStore.open(tmp_path / "demos.zarr")
    assert store.num_episodes == 2 and res.saved == [0, 1]
    ep = store.episode(0)
    assert ep.image.shape[1:] == (32, 32, 3) and ep.state.shape[1] == 4 and ep.action.shape[1] == 3
    assert not ep.info["partial"] and ep.info["seed"] == 0
    # the stored action is the tip's motion between steps, as the synchroniser computes it
    assert np.allclose(ep.action[:-1], np.diff(ep.state[:, :3], axis=0), atol=1e-6)
    assert store.meta["source"] == "sim-rig" and store.audio_rate == 48000
    assert np.abs(ep.audio).max() > 0 and ep.audio_index[-1] <= ep.audio.shape[1]


@pytest.mark.parametrize("discard", [False, True])
def test_camera_timeout_mid_recording_stops_the_arm_and_keeps_finished_episodes(tmp_path, discard):
    from soundact.data.store import EpisodeStore

    rig = parse_rig({"kind": "sim", "sim": {"image_size": 32, "max_steps": 60}})
    dev = open_rig(rig, control_rate=20.0, image_size=32)
    stops = []
    real_stop = dev.arm.stop
    dev.arm.stop = lambda: (stops.append(dev.sim.steps), real_stop())

    def after(i, devices):  # the camera delivers 5 more frames, then nothing
        devices.camera.fail_after = devices.camera.delivered + 5

    out = tmp_path / "demos.zarr"
    with pytest.raises(CameraTimeoutError, match="delivered no frame"):
        record_demonstrations(rig, out, episodes=3, scripted=True, max_steps=20, devices=dev, after_episode=after,
                              discard_partial=discard)
    assert len(stops) == 2 and stops[-1] > 5  # stopped after episode 0, then at the failure mid-episode 1
    store = EpisodeStore.open(out)
    first = store.episode(0)
    assert not first.info["partial"] and len(first) == 19  # 20 steps of the grid, one action fewer
    if discard:
        assert store.num_episodes == 1
    else:
        assert store.num_episodes == 2
        part = store.episode(1)
        assert part.info["partial"] and "CameraTimeoutError" in part.info["stop_reason"]
        assert 2 <= len(part) <= 6  # cut where the video stopped


def test_help_for_the_robot_commands_loads_nothing_heavy():
    import subprocess
    import sys

    code = ("import sys\nfrom soundact.cli import main\n"
            "for c in (['run', '--help'], ['record', '--help']):\n"
            "    try:\n        main(c)\n    except SystemExit:\n        pass\n"
            "print('LOADED=' + ','.join(m for m in ('torch', 'mujoco', 'sounddevice', 'cv2') if m in sys.modules))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert "--rig" in out and "--scripted" in out and "--async" in out
    assert out.rsplit("LOADED=", 1)[1].strip() == ""
