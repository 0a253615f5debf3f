"""One task of the ablation matrix: one (spec, seed) trained and evaluated, whichever executor runs it.

What a worker needs travels in a :class:`MatrixTask` (picklable, nothing to look up); :func:`run_task` trains the
run unless it is done and evaluates what is missing, reading what is already on disk, so a rerun or a second
executor does only what is left. :mod:`.ablate` makes the tasks and the table; :mod:`.executors` runs them.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from ..checkpoint import load_policy
from ..specs import PolicySpec
from ..train.trainer import train, training_device
from .evaluate import evaluate


@dataclass(frozen=True)
class EvalJob:
    """One evaluation of a task: ``scenarios`` of ``setting``, results in the run folder's ``file``."""

    setting: str
    file: str
    scenarios: tuple
    fresh: bool


@dataclass(frozen=True)
class MatrixTask:
    """One (spec, seed) of the matrix: everything a worker needs, nothing it must look up (picklable)."""

    spec_name: str
    seed: int
    spec: PolicySpec  # resolved, training.seed set
    data: str
    run_dir: str
    jobs: tuple[EvalJob, ...]
    device: str | None
    max_steps: int | None
    eval_kwargs: dict
    progress: bool


@dataclass(frozen=True)
class TaskResult:
    spec_name: str
    seed: int
    steps: int
    # outcomes[setting] = [(success, precise, side, fresh), ...] over the task's jobs of that setting
    outcomes: dict[str, list[tuple[bool, bool, str, bool]]]


def _result_is_current(path: Path, job: EvalJob):
    """The stored result of ``job`` if it is there and from the same episodes, else None."""
    res = json.loads(path.read_text()) if path.exists() else None
    if res is None or [e["seed"] for e in res["episodes"]] != [s.seed for s in job.scenarios]:
        return None  # missing, or from another episode count
    return res


def task_is_done(task: MatrixTask) -> bool:
    """Whether every output of ``task`` is on disk (then :func:`run_task` only reads them)."""
    run_dir = Path(task.run_dir)
    return (run_dir / "done.json").exists() and all(
        _result_is_current(run_dir / j.file, j) is not None for j in task.jobs)


def run_task(task: MatrixTask) -> TaskResult:
    """Train the task's run unless it is done, evaluate what is missing, and return its outcomes."""
    run_dir = Path(task.run_dir)
    done = run_dir / "done.json"
    # decided here, where the task runs (a worker of its own under ray): its GPU when it has one, as training
    # does by default, so evaluation runs on the device the run trained on
    device = str(training_device(task.device, local_rank=0, distributed=False))
    if not done.exists():
        result = train(task.spec, task.data, run_dir, device=device, max_steps=task.max_steps,
                       progress=task.progress)
        done.write_text(json.dumps({"steps": result.steps, "final_loss": result.final_loss}))
    steps = int(json.loads(done.read_text())["steps"])
    policy = None
    outcomes: dict[str, list[tuple[bool, bool, str, bool]]] = {}
    for job in task.jobs:
        res_file = run_dir / job.file
        res = _result_is_current(res_file, job)
        if res is None:
            policy = policy or load_policy(run_dir, device=device)
            res = evaluate(policy, job.setting, scenarios=list(job.scenarios),
                           **{**task.eval_kwargs, "device": device}).to_json()
            res_file.write_text(json.dumps(res, indent=2))
        side = {s.seed: s.clock_side for s in job.scenarios}
        outcomes.setdefault(job.setting, []).extend(
            (bool(e["success"]), bool(e["precise_success"]), side[e["seed"]], job.fresh) for e in res["episodes"])
    return TaskResult(task.spec_name, task.seed, steps, outcomes)
