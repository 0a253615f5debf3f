"""Rig files: unknown fields, bad values, and devices that do not match the rig, each a RigError naming the field."""

from __future__ import annotations

import pytest

from soundact import SoundactError
from soundact.robot.audio import FakeAudioBackend, FakeAudioDevice, open_audio
from soundact.robot.clock import SimClock
from soundact.robot.errors import RigError
from soundact.robot.rig import load_rig, parse_rig

REAL = {
    "kind": "real", "name": "bench",
    "audio": {"kind": "two_devices", "left": {"device": "USB Mic L"}, "right": {"device": "USB Mic R"}},
    "camera": {"kind": "opencv", "device": 0},
    "arm": {"kind": "franka", "host": "172.16.0.2"},
    "sync": {"latency": {"video": 0.17, "audio": 0.23}},
    "workspace": {"low": [0.3, -0.3, 0.02], "high": [0.7, 0.3, 0.4]},
}


def backend(rates=(48000,), channels=1):
    devs = [FakeAudioDevice("Built-in Output", 0), FakeAudioDevice("USB Mic L", channels, samplerates=rates),
            FakeAudioDevice("USB Mic R", channels, samplerates=rates)]
    return FakeAudioBackend(devs, SimClock())


def test_a_real_rig_loads_and_keeps_the_synchroniser_config(write_rig):
    rig = load_rig(write_rig(REAL))
    from soundact.data.sync import SyncConfig
    from soundact.robot.rig import latencies, sync_config

    cfg = sync_config(rig)
    assert type(cfg) is SyncConfig and cfg.latency["audio"] == 0.23
    assert latencies(rig) == {"video": 0.17, "audio": 0.23, "pose": 0.0, "gripper": 0.0}
    cap = open_audio(rig.audio, backend=backend(), clock=lambda: 0.0, where="rig.yaml")
    assert cap.rate == 48000


@pytest.mark.parametrize("change, match", [
    ({"camra": {}}, r"rig.yaml: camra: unknown field"),
    ({"audio": {"kind": "interface", "device": "UMC", "channels": [1, 1]}}, r"audio.channels: .*two different inputs"),
    ({"workspace": {"low": [0.7, 0, 0], "high": [0.3, 1, 1]}}, r"workspace: .*low must be below high"),
    ({"sync": {"latency": {"vidoe": 0.1}}}, r"sync.latency: unknown stream\(s\) \['vidoe'\]"),
    ({"sync": {"latncy": {}}}, r"sync.latncy: unknown field"),
    ({"arm": {"kind": "kuka", "host": "x"}}, r"arm.kind: .*'franka' or 'ur'.*got 'kuka'"),
    ({"kind": "moon"}, r"kind: expected 'real' or 'sim', got 'moon'"),
])
def test_bad_rig_files_name_the_field(write_rig, change, match):
    with pytest.raises(RigError, match=match) as info:
        load_rig(write_rig({**REAL, **change}))
    assert "rig.yaml" in str(info.value) and isinstance(info.value, SoundactError)


def test_sim_rig_refuses_latency_and_unknown_settings():
    with pytest.raises(RigError, match="no latency"):
        parse_rig({"kind": "sim", "sync": {"latency": {"audio": 0.1}}}, "sim.yaml")
    with pytest.raises(RigError, match=r"sim.yaml: sim.setting: .*in_distribution"):
        parse_rig({"kind": "sim", "sim": {"setting": "moon"}}, "sim.yaml")


def test_unknown_audio_device_lists_what_is_there(write_rig):
    rig = load_rig(write_rig({**REAL, "audio": {"kind": "two_devices", "left": {"device": "USB Mic L"},
                                                "right": {"device": "Rode"}}}))
    with pytest.raises(RigError, match=r"rig.yaml: audio.right.device: no input device 'Rode'; input devices: "
                                       r"1: 'USB Mic L' \(1 ch, 48000 Hz\); 2: 'USB Mic R'"):
        open_audio(rig.audio, backend=backend(), clock=lambda: 0.0, where="rig.yaml")


def test_a_device_at_another_rate_or_with_too_few_channels_is_refused():
    rig = parse_rig(REAL, "rig.yaml")
    with pytest.raises(RigError, match=r"audio.left.device: device 'USB Mic L' cannot record 1 channel\(s\) at 48000 Hz "
                                       r"\(its default rate is 44100 Hz"):
        open_audio(rig.audio, backend=backend(rates=(44100,)), clock=lambda: 0.0, where="rig.yaml")
    iface = parse_rig({**REAL, "audio": {"kind": "interface", "device": "USB Mic L", "channels": [1, 2]}}, "rig.yaml")
    with pytest.raises(RigError, match=r"audio.device: device 'USB Mic L' has 1 input channel\(s\), the rig needs input 2"):
        open_audio(iface.audio, backend=backend(), clock=lambda: 0.0, where="rig.yaml")
    ambiguous = parse_rig({**REAL, "audio": {"kind": "interface", "device": "USB", "channels": [1, 2]}}, "rig.yaml")
    with pytest.raises(RigError, match=r"'USB' matches several input devices"):
        open_audio(ambiguous.audio, backend=backend(channels=2), clock=lambda: 0.0, where="rig.yaml")


def test_missing_rig_file_and_bad_yaml(tmp_path):
    with pytest.raises(RigError, match="no such rig file"):
        load_rig(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("kind: [real\n")
    with pytest.raises(RigError, match="bad.yaml: not valid YAML"):
        load_rig(bad)


def test_the_rig_files_in_the_docs_are_valid():
    import re

    import yaml

    from helpers import ROOT

    text = (ROOT / "docs" / "robot.md").read_text()
    blocks = [yaml.safe_load(b) for b in re.findall(r"```yaml\n(.*?)```", text, re.S)]
    full = [b for b in blocks if "kind" in b]
    assert {b["kind"] for b in full} == {"real", "sim"}
    for b in full:
        parse_rig(b, "docs/robot.md")
    interface = next(b for b in blocks if "kind" not in b)  # the UMC404HD audio section
    parse_rig({**full[0], **interface}, "docs/robot.md")


SAFETY_OFF = [  # values that would switch a safety off or crash a loop; YAML spells infinity .inf
    ({"camera": {"kind": "opencv", "device": 0, "timeout_s": float("inf")}}, r"camera.timeout_s"),
    ({"camera": {"kind": "opencv", "device": 0, "timeout_s": 60}}, r"camera.timeout_s: .*less than or equal to 5"),
    ({"limits": {"max_speed": float("inf")}}, r"limits.max_speed"),
    ({"limits": {"max_axis_speed": float("inf")}}, r"limits.max_axis_speed"),
    ({"limits": {"max_rotation_speed": float("nan")}}, r"limits.max_rotation_speed"),
    ({"limits": {"max_speed": 40.0}}, r"limits.max_speed: .*less than or equal to 3"),
    ({"sync": {"control_rate": 0}}, r"sync: .*control_rate must be a finite number in \(0, 1000\], got 0"),
    ({"sync": {"control_rate": float("inf")}}, r"sync"),
    ({"sync": {"latency": {"audio": float("nan")}}}, r"sync"),
    ({"audio": {"kind": "two_devices", "left": {"device": "L", "offset_s": float("nan")}, "right": {"device": "R"}}},
     r"audio.two_devices.left.offset_s|audio.left.offset_s"),
    ({"startup_timeout_s": float("inf")}, r"startup_timeout_s"),
    ({"arm": {"kind": "ur", "host": "x", "speed": float("inf")}}, r"arm.*speed"),
]


@pytest.mark.parametrize("change, match", SAFETY_OFF)
def test_values_that_switch_a_safety_off_are_refused(write_rig, change, match):
    with pytest.raises(RigError, match=match) as info:
        load_rig(write_rig({**REAL, **change}))
    assert "rig.yaml" in str(info.value)


@pytest.mark.parametrize("sim, match", [({"image_size": 1000}, r"sim.image_size: .*640"),
                                        ({"max_steps": 0}, r"sim.max_steps"), ({"episodes": -1}, r"sim.episodes")])
def test_sim_rig_sizes_and_counts_have_ranges(sim, match):
    with pytest.raises(RigError, match=match):
        parse_rig({"kind": "sim", "sim": sim}, "sim.yaml")


@pytest.mark.parametrize("argv, flag", [
    (["run", "x.safetensors", "--rig", "r.yaml", "--episodes", "-1"], "--episodes"),
    (["run", "x.safetensors", "--rig", "r.yaml", "--max-steps", "0"], "--max-steps"),
    (["record", "--rig", "r.yaml", "--out", "o.zarr", "--episodes", "0"], "--episodes"),
    (["eval", "x.safetensors", "--image-size", "1000"], "--image-size"),
    (["eval", "x.safetensors", "--episodes", "0"], "--episodes"),
    (["train", "ours", "--data", "d.zarr", "--workers", "-1"], "--workers"),
    (["sim", "collect", "--out", "o.zarr", "--episodes", "0"], "--episodes"),
    (["data", "import-lerobot", "lr", "--out", "o.zarr", "--audio-offset", "nan"], "--audio-offset"),
])
def test_numeric_flags_out_of_range_are_one_line_errors_before_anything_runs(argv, flag, capsys, tmp_path,
                                                                             monkeypatch):
    from soundact.cli import main

    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as info:
        main(argv)
    err = capsys.readouterr().err
    assert info.value.code == 2 and f"argument {flag}: expected " in err and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


# -- values no rig can have, and files that are not rig files ------------------------------------------------
@pytest.mark.parametrize("kind", [["real"], {"a": 1}, 3])
def test_a_kind_that_is_not_a_name_is_refused(kind):
    with pytest.raises(RigError, match=r"kind: expected 'real' or 'sim', got"):
        parse_rig({**REAL, "kind": kind})


def test_a_rig_file_that_is_not_text_or_too_large_is_refused(tmp_path):
    binary = tmp_path / "bin.yaml"
    binary.write_bytes(b"\x00\xff\xfe")
    with pytest.raises(RigError, match=r"bin.yaml: not a text file \(not UTF-8"):
        load_rig(binary)
    bomb = tmp_path / "bomb.yaml"
    rows = ["a: &a [1,1,1,1,1,1,1,1,1,1]"] + [f"{c}: &{c} [{', '.join([f'*{p}'] * 10)}]"
                                               for p, c in zip("abcde", "bcdef")]
    bomb.write_text("\n".join(rows) + "\n")
    with pytest.raises(RigError, match=r"bomb.yaml: \(top level\): too large: .*a rig file holds"):
        load_rig(bomb)


@pytest.mark.parametrize("axis, value", [(0, -1e12), (2, 11.0)])
def test_a_workspace_beyond_any_arm_s_reach_is_refused(write_rig, axis, value):
    low = list(REAL["workspace"]["low"])
    low[axis] = value
    with pytest.raises(RigError, match=r"workspace: .*within 10 m of the arm's base"):
        load_rig(write_rig({**REAL, "workspace": {"low": low, "high": [20.0, 0.3, 20.0] if value > 0 else
                                                   REAL["workspace"]["high"]}}))


def test_opening_a_real_rig_without_its_libraries_names_the_rig_file(write_rig, monkeypatch):
    import soundact.robot.audio as audio_module
    from soundact.robot.loop import open_rig

    class NoLibrary:
        def __init__(self):
            raise RigError("audio capture needs sounddevice and PortAudio (No module named 'sounddevice')")

    monkeypatch.setattr(audio_module, "SoundDeviceBackend", NoLibrary)
    path = write_rig(REAL)
    with pytest.raises(RigError, match=rf"^{path}: audio capture needs sounddevice"):
        open_rig(load_rig(path), control_rate=20.0)


@pytest.mark.parametrize("audio", [
    {"kind": "two_devices", "left": {"device": "L"}, "right": {"device": "R", "channel": 10**12}},
    {"kind": "interface", "device": "UMC", "channels": [1, 10**6]}])
def test_an_input_number_beyond_any_device_is_refused(audio):
    with pytest.raises(RigError, match=r"audio\..*(less than or equal to 256|numbered from 1 to 256)"):
        parse_rig({**REAL, "audio": audio})


@pytest.mark.parametrize("size", [[224, -10**12], [10**12, 224], [0, 224], [224, 224, 3]])
def test_a_sync_image_size_outside_any_camera_is_refused(size):
    with pytest.raises(SoundactError, match=r"sync.*image_size"):
        parse_rig({**REAL, "sync": {**REAL["sync"], "image_size": size}})
