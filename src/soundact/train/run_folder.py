"""The run folder (``--out``): which files a run owns, when training may write there, and what a resume must keep.

Rules:
- A run folder is marked by ``run.json``, written before anything else of a fresh run. A folder is a run's if it
  holds ``run.json``, or a ``train_state.pt`` (runs made before the marker). Any other folder that already holds
  one of the names a run writes (``spec.yaml``, ``metrics.csv``, ...) is not trained into, with or without
  ``--overwrite``: those are the user's files, such as the very spec being trained (``soundact train spec.yaml
  --out .``), or a downloaded ``model.safetensors``.
- A resume continues exactly what a straight run would have done, or is refused with what differs: the spec,
  the dataset (its identity is recorded in ``run.json``) and the step budget (the cosine schedule is laid over
  it: a new budget would bend the learning rate mid-run).
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..checkpoint import MODEL_FILE, STATE_FILE, load_train_state
from ..errors import TrainingError

RUN_FILE = "run.json"
RUN_FORMAT = "soundact-run/1"
SPEC_FILE = "spec.yaml"
METRICS_FILE = "metrics.csv"
PLOT_FILE = "loss.png"
TENSORBOARD_DIR = "tensorboard"
RUN_FILES = (RUN_FILE, SPEC_FILE, METRICS_FILE, PLOT_FILE, TENSORBOARD_DIR, STATE_FILE, MODEL_FILE)


def is_run_folder(run_dir: Path) -> bool:
    """A run's folder: it holds the marker, or a training state (a run made before the marker). A bare
    ``model.safetensors`` does not make one: a downloaded checkpoint beside the user's own files is theirs; nor
    does a ``run.json`` that is not a soundact run record (the user's own file of that name)."""
    return (run_dir / STATE_FILE).exists() or _is_run_record(run_dir / RUN_FILE)


def _is_run_record(path: Path) -> bool:
    if not path.is_file():
        return False
    try:
        saved = json.loads(path.read_text())
    except (ValueError, UnicodeDecodeError, OSError):
        return False
    return isinstance(saved, dict) and saved.get("format") == RUN_FORMAT


def check_run_dir(
    run_dir: str | Path, spec_yaml: str, *, overwrite: bool = False, same: Callable[[str], bool] | None = None
) -> dict[str, Any] | None:
    """What training into ``run_dir`` would do: the training state to resume from, or None for a fresh run.

    Refuses (:class:`~soundact.errors.TrainingError`) a folder that is not a run's but holds a file a run would
    write (even with ``overwrite``: that file is the user's), a run of another spec, and a fresh start over a
    trained model whose training state is gone (that would silently replace it) unless ``overwrite``.
    ``same(saved_spec_yaml)`` says whether a saved run's spec is this one (default: the same YAML text).
    Changes nothing on disk: a run that then fails to start has lost nothing.
    """
    run_dir = Path(run_dir)
    if run_dir.exists() and not run_dir.is_dir():
        raise TrainingError(f"run folder {str(run_dir)!r} exists and is not a folder")
    if run_dir.is_dir() and not is_run_folder(run_dir):
        clash = [name for name in RUN_FILES if (run_dir / name).exists()]
        if clash:
            raise TrainingError(
                f"--out {str(run_dir)!r} is not a soundact run folder (no {RUN_FILE}), and training would write over "
                f"the {', '.join(clash)} in it; train into a new or empty folder (e.g. --out {run_dir / 'run'})"
            )
    if overwrite:
        return None
    state_path, model_path = run_dir / STATE_FILE, run_dir / MODEL_FILE
    if state_path.exists():
        state = load_train_state(state_path)
        if not (same(str(state["spec"])) if same else state["spec"] == spec_yaml):
            raise TrainingError(
                f"run folder {str(run_dir)!r} holds a run of a different spec, so it cannot be resumed with this one "
                f"({spec_difference(str(state['spec']), spec_yaml)}); train into a new --out, or pass --overwrite "
                "(overwrite=True) to replace that run"
            )
        return state
    if model_path.exists():
        raise TrainingError(
            f"run folder {str(run_dir)!r} holds a trained model ({MODEL_FILE}) but no {STATE_FILE} to resume from; "
            "refusing to train over it: train into a new --out, or pass --overwrite (overwrite=True) to replace it"
        )
    return None


def clear_run_dir(run_dir: str | Path) -> None:
    """Delete a previous run's files before a fresh run replaces it (``overwrite``); only a run's own names."""
    import shutil

    for name in RUN_FILES:
        path = Path(run_dir) / name
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        else:
            path.unlink(missing_ok=True)


def write_run_record(run_dir: Path, plan: dict[str, Any]) -> None:
    """``run.json``: the marker that makes ``run_dir`` a run folder, with the plan a resume must keep."""
    tmp = run_dir / f".{RUN_FILE}.tmp-{os.getpid()}"
    tmp.write_text(json.dumps({"format": RUN_FORMAT, **plan}, indent=2) + "\n")
    os.replace(tmp, run_dir / RUN_FILE)


def check_resume_plan(run_dir: Path, plan: dict[str, Any]) -> bool:
    """Refuse a resume whose dataset or step budget differs from the run's record. Returns False where the run
    has no record to compare with (a run made before ``run.json``), True where it was checked."""
    path = run_dir / RUN_FILE
    if not path.is_file():
        return False
    try:
        saved = json.loads(path.read_text())
    except ValueError as exc:
        raise TrainingError(f"{path}: not valid JSON ({exc}); it records what this run was trained on") from None
    if not isinstance(saved, dict) or saved.get("format") != RUN_FORMAT:
        raise TrainingError(f"{path}: not a soundact run record (format {RUN_FORMAT!r} expected)")
    old, new = saved.get("data") or {}, plan["data"]
    if old.get("digest") != new["digest"]:
        raise TrainingError(
            f"run folder {str(run_dir)!r} was trained on another dataset ({_describe(old)}) than --data "
            f"({_describe(new)}); its normaliser and validation split belong to that one. Resume with the same "
            "dataset, or train into a new --out"
        )
    if saved.get("total_steps") != plan["total_steps"]:
        raise TrainingError(
            f"run folder {str(run_dir)!r} was started for {saved.get('total_steps')} steps and this run asks for "
            f"{plan['total_steps']} (--max-steps, or training.epochs x steps per epoch, which depends on the number of "
            "processes under torchrun too); the learning-rate schedule "
            "is laid over the budget, so resuming with another would change the run mid-way. Keep the budget it "
            "started with, or train into a new --out"
        )
    return True


def _describe(identity: dict[str, Any]) -> str:
    if not identity:
        return "unknown"
    return (f"{identity.get('path')}: {identity.get('episodes')} episodes, {identity.get('steps')} steps, "
            f"digest {str(identity.get('digest'))[:12]}")


def spec_difference(old: str, new: str) -> str:
    """The first differing fields of two resolved specs (``training.lr: run 0.0001, this spec 0.0005``)."""
    import yaml

    def flat(node: Any, prefix: str = "") -> dict[str, Any]:
        if isinstance(node, dict):
            return {k: v for key, val in node.items() for k, v in flat(val, f"{prefix}{key}.").items()}
        if isinstance(node, list) and node and all(isinstance(x, dict) for x in node):
            return {k: v for i, val in enumerate(node) for k, v in flat(val, f"{prefix}{i}.").items()}
        return {prefix[:-1]: node}

    try:
        a, b = flat(yaml.safe_load(old)), flat(yaml.safe_load(new))
    except yaml.YAMLError:
        return "the run's saved spec is not valid YAML"
    skip = ("composed_from",)  # how a spec was put together is a record, not part of the policy
    keys = [k for k in dict.fromkeys([*a, *b]) if not k.startswith(skip) and a.get(k, "<unset>") != b.get(k, "<unset>")]
    shown = "; ".join(f"{k}: run {a.get(k, '<unset>')!r}, this spec {b.get(k, '<unset>')!r}" for k in keys[:4])
    return (shown + ("; ..." if len(keys) > 4 else "")) if keys else "the specs differ"
