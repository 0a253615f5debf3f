"""The robot kit: rig files with one field made absurd (infinite, NaN, out of any range, the wrong type, unknown,
missing), rig files that are not rig files, and ``soundact run`` / ``record`` on a sim rig with bad flags or over
the user's files; plus valid sim-rig runs and recordings that must work (and record a store that verifies)."""

from __future__ import annotations

import copy
from collections.abc import Callable
from pathlib import Path

import numpy as np
import yaml

from .harness import Case, cli
from .runs import TrainedRun
from .stores import Pristine, user_folder

REAL = {
    "kind": "real", "name": "fr3-bench",
    "audio": {"kind": "two_devices", "left": {"device": "USB PnP", "channel": 1},
              "right": {"device": "AT2020USB", "channel": 1, "offset_s": 0.0}, "sample_rate": 48000,
              "block_size": 480, "drift_window_s": 10},
    "camera": {"kind": "realsense", "device": "130322270123", "width": 640, "height": 480, "fps": 30, "timeout_s": 0.5},
    "arm": {"kind": "franka", "host": "172.16.0.2", "dynamics_factor": 0.1, "gripper": True},
    "sync": {"control_rate": 20, "latency": {"video": 0.17, "audio": 0.23, "pose": 0.0, "gripper": 0.0},
             "audio_rate": 48000, "image_size": [224, 224]},
    "workspace": {"low": [0.30, -0.35, 0.03], "high": [0.75, 0.35, 0.45]},
    "limits": {"max_speed": 0.25, "max_axis_speed": None, "max_rotation_speed": 0.5, "on_limit": "clamp"},
    "startup_timeout_s": 5,
}
INTERFACE = {"kind": "interface", "device": "UMC404HD", "channels": [1, 2], "sample_rate": 48000}
SIM = {"kind": "sim", "sim": {"setting": "in_distribution", "episodes": 1, "max_steps": 6, "image_size": None,
                              "realtime": False}}
# values no numeric field may take, whatever its range
ABSURD = [float("inf"), float("-inf"), float("nan"), 1e12, -1e12, "fast", [1, 2], {"value": 1}]


def _numeric_leaves(doc, prefix=()) -> list[tuple]:
    out = []
    if isinstance(doc, dict):
        for k, v in doc.items():
            out += _numeric_leaves(v, prefix + (k,))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            out += _numeric_leaves(v, prefix + (i,))
    elif isinstance(doc, (int, float)) and not isinstance(doc, bool):
        out.append(prefix)
    return out


def _set(doc, path, value):
    node = doc
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value


def _delete(doc, path):
    node = doc
    for k in path[:-1]:
        node = node[k]
    del node[path[-1]]


def _field_name(path) -> str:
    """How the message names the field: the last named key (a list index names its list)."""
    named = [str(k) for k in path if not isinstance(k, int)]
    return named[-1]


def _load(path: Path) -> Callable[[], object]:
    def call():
        from soundact.robot.rig import load_rig

        return load_rig(path)

    return call


def _write(folder: Path, doc, name: str = "rig.yaml") -> Path:
    path = folder / name
    path.write_text(yaml.safe_dump(doc) if not isinstance(doc, str) else doc)
    return path


def cases(rng: np.random.Generator, pristine: Pristine, new_dir: Callable[[], Path], count: int) -> list[Case]:
    out: list[Case] = []
    bases = [("real", REAL), ("interface", {**REAL, "audio": INTERFACE}), ("sim", SIM)]
    leaves = {name: _numeric_leaves(doc) for name, doc in bases}
    # 1. one numeric field made absurd
    n_fields = max(count - 30, 20)
    for i in range(n_fields):
        name, base = bases[i % 3] if i % 5 else bases[2]
        path = leaves[name][int(rng.integers(0, len(leaves[name])))]
        value = ABSURD[int(rng.integers(0, len(ABSURD)))]
        doc = copy.deepcopy(base)
        _set(doc, path, value)
        folder = new_dir()
        file = _write(folder, doc)
        out.append(Case("robot", f"{name} rig: {'.'.join(map(str, path))} = {value!r}", _load(file),
                        (_field_name(path), "rig.yaml"), watch=(file,)))
    # 2. structure
    structural = [
        ("unknown field", lambda d: d["camera"].__setitem__("exposure", 3), "exposure"),
        ("unknown top-level field", lambda d: d.__setitem__("speed", 1), "speed"),
        ("missing camera", lambda d: d.pop("camera"), "camera"),
        ("missing arm host", lambda d: d["arm"].pop("host"), "host"),
        ("unknown kind", lambda d: d.__setitem__("kind", "hologram"), "kind"),
        ("kind a list", lambda d: d.__setitem__("kind", ["real"]), "kind"),
        ("kind a mapping", lambda d: d.__setitem__("kind", {"a": 1}), "kind"),
        ("unknown audio kind", lambda d: d["audio"].__setitem__("kind", "bluetooth"), "audio"),
        ("workspace low above high", lambda d: d["workspace"].__setitem__("low", [0.8, 0.4, 0.5]), "workspace"),
        ("workspace of two axes", lambda d: d["workspace"].__setitem__("high", [0.7, 0.3]), "high"),
        ("on_limit unknown", lambda d: d["limits"].__setitem__("on_limit", "explode"), "on_limit"),
        ("same channel twice", lambda d: d.__setitem__("audio", {**INTERFACE, "channels": [2, 2]}), "channels"),
        ("latency of an unknown stream", lambda d: d["sync"]["latency"].__setitem__("smell", 0.1), "smell"),
        ("negative latency", lambda d: d["sync"]["latency"].__setitem__("video", -0.1), "video"),
        ("image_mode unknown", lambda d: d["sync"].__setitem__("image_mode", "future"), "image_mode"),
        ("image_size of one number", lambda d: d["sync"].__setitem__("image_size", [224]), "image_size"),
        ("control_rate zero", lambda d: d["sync"].__setitem__("control_rate", 0), "control_rate"),
        ("audio_rate zero", lambda d: d["sync"].__setitem__("audio_rate", 0), "audio_rate"),
        ("camera timeout zero", lambda d: d["camera"].__setitem__("timeout_s", 0), "timeout_s"),
        ("sim setting unknown", None, "setting"),
        ("sim latency", None, "latency"),
    ]
    for what, edit, name in structural:
        doc = copy.deepcopy(REAL)
        if what == "sim setting unknown":
            doc = copy.deepcopy(SIM)
            doc["sim"]["setting"] = "on_the_moon"
        elif what == "sim latency":
            doc = {**copy.deepcopy(SIM), "sync": {"latency": {"video": 0.1}}}
        else:
            edit(doc)
        file = _write(new_dir(), doc)
        out.append(Case("robot", f"rig: {what}", _load(file), (name,), watch=(file,)))
    for what, text, name in [("not a mapping", "- a\n- b\n", "mapping"), ("YAML syntax", "kind: [real\n", "rig.yaml"),
                             ("empty", "", "rig.yaml"), ("binary", "\x00\xff\xfe", "rig.yaml"),
                             ("alias bomb", "a: &a [1,1,1,1,1,1,1,1,1]\nb: &b [*a,*a,*a,*a,*a,*a,*a,*a,*a]\n"
                              "c: &c [*b,*b,*b,*b,*b,*b,*b,*b,*b]\nd: &d [*c,*c,*c,*c,*c,*c,*c,*c,*c]\n"
                              "e: [*d,*d,*d,*d,*d,*d,*d,*d,*d]\n", "rig.yaml")]:
        folder = new_dir()
        file = folder / "rig.yaml"
        file.write_bytes(text.encode("latin-1"))
        out.append(Case("robot", f"rig file: {what}", _load(file), (name,), watch=(file,)))
    folder = new_dir()
    out.append(Case("robot", "rig file missing", _load(folder / "none.yaml"), ("none.yaml",)))
    # 3. run / record on a sim rig
    trained = TrainedRun(pristine, new_dir())
    sim_folder = new_dir()
    sim_rig = _write(sim_folder, SIM, "sim.yaml")

    def run(*flags, rig=sim_rig) -> Callable[[], object]:
        return lambda: cli("run", trained.finished(), "--rig", rig, "--device", "cpu", *flags)

    for flags, name in [(("--episodes", "-1"), "--episodes"), (("--episodes", "0"), "--episodes"),
                        (("--max-steps", "0"), "--max-steps"), (("--max-steps", "-5"), "--max-steps"),
                        (("--inference-steps", "0"), "--inference-steps"), (("--device", "cuda"), "cuda"),
                        (("--head-weights", "int4"), "--head-weights"), (("--precision", "fp8"), "--precision")]:
        out.append(Case("robot", f"run {' '.join(flags)}", run(*flags), (name,), watch=(sim_rig,)))
    out.append(Case("robot", "run with a real rig whose devices are absent",
                    run(rig=_write(new_dir(), REAL)), ("rig.yaml",)))
    folder = new_dir()
    report = folder / "reports"
    out.append(Case("robot", "run a sim rig (valid: one short episode, its report written)",
                    lambda: cli("run", trained.finished(), "--rig", sim_rig, "--device", "cpu", "--out", report),
                    expect="accept", check=lambda r: _ran(r, report)))

    def record(out_path, *flags) -> Callable[[], object]:
        return lambda: cli("record", "--rig", sim_rig, "--out", out_path, "--scripted", "--no-prompt", *flags)

    for flags, name in [(("--episodes", "-2"), "--episodes"), (("--max-steps", "0"), "--max-steps"),
                        (("--seed", "-1"), "--seed")]:
        folder = new_dir()
        out.append(Case("robot", f"record {' '.join(flags)}", record(folder / "r.zarr", *flags), (name,)))
    folder = new_dir()
    file = folder / "mine.zarr"
    file.write_text("not a store")
    out.append(Case("robot", "record --out an existing file", record(file, "--episodes", "1"), ("mine.zarr",),
                    watch=(file,)))
    folder = new_dir()
    theirs = user_folder(folder / "theirs", ["notes.txt"])
    out.append(Case("robot", "record --out a folder of the user's", record(theirs, "--episodes", "1"), ("theirs",),
                    watch=(theirs,)))
    folder = new_dir()
    store = pristine.copy("small", folder)
    out.append(Case("robot", "record into a store of other shapes (appending)", record(store, "--episodes", "1"),
                    ("ds.zarr",), watch=(store,)))
    folder = new_dir()
    new_store = folder / "rec.zarr"
    out.append(Case("robot", "record one scripted sim episode (valid: a store that verifies)",
                    record(new_store, "--episodes", "1", "--max-steps", "8"), expect="accept",
                    check=lambda r: _recorded(r, new_store)))
    return out


def _ran(result, report: Path) -> None:
    assert result.code == 0, result.err[-500:]
    assert list(report.glob("run-*.json")), f"no report in {report}"


def _recorded(result, path: Path) -> None:
    from soundact.data.store import EpisodeStore

    assert result.code == 0, result.err[-500:]
    store = EpisodeStore.open(path)
    store.verify()
    assert store.num_episodes == 1, store.num_episodes
