"""Where the ablation matrix's tasks run: in this process (``local``, the default) or on a Ray cluster (``ray``).

A task is one (spec, seed) of the matrix: train the run if its ``done.json`` is missing (resuming an interrupted
run), then evaluate every setting the matrix pairs the spec with whose result file is missing or stale
(:func:`soundact.experiments.tasks.run_task`). Tasks share nothing but the files they write under their own run
folder, so any engine that runs functions in parallel can run them; both executors here return the tasks' results
in the order given and write the same files.

``ray``: one Ray task per (spec, seed) that still has work, each asking for ``cpus_per_task`` CPUs (and
``gpus_per_task`` GPUs) and setting torch's thread count to its CPUs, so that tasks packed on one node do not
oversubscribe it. Tasks whose outputs are all on disk are read here, not submitted. On a cluster of several
machines the dataset and the output folder must be on a filesystem every node sees at the same path, and soundact
must be installed on every node (``pip install "soundact[ray]"``).
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from typing import TYPE_CHECKING

from ..errors import SoundactError

if TYPE_CHECKING:  # pragma: no cover
    from .tasks import MatrixTask, TaskResult

log = logging.getLogger(__name__)

EXECUTORS = ("local", "ray")


class ExecutorError(SoundactError, RuntimeError):
    """An executor that cannot run here (e.g. Ray not installed) or a task that failed on it."""


def _run_with_threads(task: MatrixTask, threads: int | None) -> TaskResult:
    import torch

    from .tasks import run_task

    if threads is not None:
        torch.set_num_threads(threads)
    return run_task(task)


class LocalExecutor:
    """The tasks one after another in this process (``threads``: torch's thread count for them; None leaves it)."""

    name = "local"

    def __init__(self, threads: int | None = None):
        if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int) or threads < 1):
            raise ExecutorError(f"local executor: threads must be an int >= 1 or None, got {threads!r}")
        self.threads = threads

    def map(self, tasks: Iterable[MatrixTask]) -> list[TaskResult]:
        import torch

        before = torch.get_num_threads()
        try:
            return [_run_with_threads(t, self.threads) for t in tasks]
        finally:
            torch.set_num_threads(before)


def _ray_task(task: MatrixTask, threads: int) -> TaskResult:
    # runs in a Ray worker: a fresh process whose torch thread count is its own
    return _run_with_threads(task, threads)


class RayExecutor:
    """One Ray task per (spec, seed) with work left. ``address``: a running cluster (``ray start --head`` prints
    it; "auto" finds one on this machine); None starts a local one for this run. ``init_kwargs`` go to
    ``ray.init`` (e.g. ``num_cpus`` for a local cluster).

    A task whose worker dies (killed, out of memory, its node lost) is run again, on whichever node has room, up to
    ``MAX_RETRIES`` times: training resumes from the run folder's last checkpoint, so a rerun repeats only the steps
    since then. A task's own error is not retried (it would fail the same way); it is reported, and a rerun of the
    matrix does only the failed tasks. Every node must see the matrix's output folder at the same path (one
    machine, or a shared filesystem): tasks write their run folders there and the driver reads them back."""

    name = "ray"
    MAX_RETRIES = 2

    def __init__(self, address: str | None = None, *, cpus_per_task: int = 1, gpus_per_task: float = 0.0,
                 init_kwargs: dict | None = None):
        if isinstance(cpus_per_task, bool) or not isinstance(cpus_per_task, int) or cpus_per_task < 1:
            raise ExecutorError(f"ray executor: cpus_per_task must be an int >= 1, got {cpus_per_task!r}")
        if not gpus_per_task >= 0:
            raise ExecutorError(f"ray executor: gpus_per_task must be >= 0, got {gpus_per_task!r}")
        self.address = address
        self.cpus_per_task = cpus_per_task
        self.gpus_per_task = float(gpus_per_task)
        self.init_kwargs = dict(init_kwargs or {})

    @staticmethod
    def _ray():
        try:
            import ray
        except ImportError as e:
            raise ExecutorError(
                "--executor ray needs Ray, which is not installed: pip install \"soundact[ray]\" (or ray)"
            ) from e
        return ray

    def map(self, tasks: Iterable[MatrixTask]) -> list[TaskResult]:
        from .tasks import run_task, task_is_done

        tasks = list(tasks)
        results: list = [None] * len(tasks)
        pending = {}
        started_here = False
        for i, t in enumerate(tasks):
            if task_is_done(t):
                results[i] = run_task(t)  # only reads its files
        todo = [i for i, r in enumerate(results) if r is None]
        if not todo:
            return results  # nothing to run: no cluster needed
        ray = self._ray()
        if not ray.is_initialized():
            kwargs = {"include_dashboard": False, "log_to_driver": True, **self.init_kwargs}
            if self.address:
                kwargs["address"] = self.address
            try:
                ray.init(**kwargs)
            except Exception as e:  # noqa: BLE001 - Ray raises several kinds; the message says which
                where = f"the cluster at {self.address}" if self.address else "a local Ray cluster"
                raise ExecutorError(f"ray executor: could not connect to {where}: {e}") from e
            started_here = not self.address
        try:
            remote = ray.remote(num_cpus=self.cpus_per_task, num_gpus=self.gpus_per_task, max_retries=self.MAX_RETRIES,
                                retry_exceptions=False)(_ray_task)
            for i in todo:
                pending[remote.remote(tasks[i], self.cpus_per_task)] = i
            log.info("ray executor: %d task(s) submitted, %d already done", len(todo), len(tasks) - len(todo))
            errors = []
            while pending:
                ready, _ = ray.wait(list(pending), num_returns=1)
                i = pending.pop(ready[0])
                try:
                    results[i] = ray.get(ready[0])
                except Exception as e:  # noqa: BLE001 - a task's own error, wrapped by Ray
                    errors.append(f"{tasks[i].spec_name} seed {tasks[i].seed}: {e}")
            if errors:
                # the other tasks' files are on disk: a rerun does only the failed ones
                raise ExecutorError(f"ray executor: {len(errors)} task(s) failed:\n" + "\n".join(errors))
        finally:
            if started_here:
                ray.shutdown()
        return results


def make_executor(name: str = "local", *, address: str | None = None, cpus_per_task: int | None = None,
                  gpus_per_task: float = 0.0):
    """The executor called ``name`` ("local" or "ray")."""
    if name == "local":
        if address:
            raise ExecutorError("--ray-address is for --executor ray")
        return LocalExecutor(threads=cpus_per_task)
    if name == "ray":
        return RayExecutor(address, cpus_per_task=cpus_per_task or 1, gpus_per_task=gpus_per_task)
    raise ExecutorError(f"unknown executor {name!r}; expected one of {', '.join(EXECUTORS)}")
