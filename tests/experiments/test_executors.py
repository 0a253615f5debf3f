"""The ablation matrix's executors: local (in process) and Ray (a local cluster here) give the same table."""

from __future__ import annotations

import json

import pytest

from soundact.experiments.ablate import matrix_tasks, run_matrix, task_is_done
from soundact.experiments.executors import ExecutorError, LocalExecutor, RayExecutor, make_executor


def test_make_executor_names_and_refusals():
    assert isinstance(make_executor("local"), LocalExecutor)
    assert isinstance(make_executor("ray", address="auto", cpus_per_task=2), RayExecutor)
    with pytest.raises(ExecutorError, match="unknown executor 'slurm'; expected one of local, ray"):
        make_executor("slurm")
    with pytest.raises(ExecutorError, match="--ray-address is for --executor ray"):
        make_executor("local", address="10.0.0.1:6379")
    with pytest.raises(ExecutorError, match="cpus_per_task must be an int >= 1, got 0"):
        RayExecutor(cpus_per_task=0)


def test_the_matrix_is_one_task_per_spec_and_seed(sim_data, tmp_path, matrix_kwargs):
    tasks = matrix_tasks(sim_data, tmp_path, **matrix_kwargs())
    # seed by seed, so a matrix stopped part-way has every spec at the same seeds
    assert [(t.spec_name, t.seed) for t in tasks] == [("audio_only", 0), ("vision_only", 0), ("audio_only", 1),
                                                       ("vision_only", 1)]
    assert all(t.spec.training.seed == t.seed for t in tasks)
    assert [j.file for j in tasks[0].jobs] == ["eval-in_distribution.json", "eval-in_distribution-fresh.json"]
    assert not any(task_is_done(t) for t in tasks)


def test_ray_gives_the_local_table_and_skips_finished_tasks(sim_data, tmp_path, matrix_kwargs):
    ray = pytest.importorskip("ray", reason="Ray is not installed (pip install \"soundact[ray]\")")
    local = run_matrix(sim_data, tmp_path / "local", executor=LocalExecutor(threads=1), **matrix_kwargs())
    executor = RayExecutor(cpus_per_task=1, init_kwargs={"num_cpus": 2})
    remote = run_matrix(sim_data, tmp_path / "ray", executor=executor, **matrix_kwargs())
    assert remote == local  # same seeds, one thread each: the same numbers
    assert not ray.is_initialized()  # the local cluster it started is shut down
    for spec, seed in (("audio_only", 1), ("vision_only", 0)):
        a = json.loads((tmp_path / f"local/runs/{spec}-seed{seed}/eval-in_distribution-fresh.json").read_text())
        b = json.loads((tmp_path / f"ray/runs/{spec}-seed{seed}/eval-in_distribution-fresh.json").read_text())
        assert a == b
    # everything is on disk now: a second run submits nothing (no cluster is even started) and reads the files
    tasks = matrix_tasks(sim_data, tmp_path / "ray", **matrix_kwargs())
    assert all(task_is_done(t) for t in tasks)
    stamp = {p: p.stat().st_mtime_ns for p in (tmp_path / "ray").rglob("*.json")}

    class NoCluster(RayExecutor):
        @staticmethod
        def _ray():
            raise AssertionError("a finished matrix must not need Ray")

    assert run_matrix(sim_data, tmp_path / "ray", executor=NoCluster(), **matrix_kwargs()) == local
    assert stamp == {p: p.stat().st_mtime_ns for p in (tmp_path / "ray").rglob("*.json")}


def test_ray_missing_is_a_clear_error(monkeypatch, sim_data, tmp_path, matrix_kwargs):
    import builtins

    real = builtins.__import__

    def no_ray(name, *args, **kwargs):
        if name == "ray":
            raise ImportError("No module named 'ray'")
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_ray)
    with pytest.raises(ExecutorError, match=r"needs Ray, which is not installed: pip install \"soundact\[ray\]\""):
        run_matrix(sim_data, tmp_path, executor=RayExecutor(), **matrix_kwargs())


def test_ablate_claims_runs_the_claims_suite(capsys):
    # the entry point runs pytest -m claims on tests/claims (here only collecting, so it stays fast)
    from soundact.cli import main

    assert main(["ablate", "--claims", "--", "--collect-only", "-q"]) == 0
    assert "-m claims" in capsys.readouterr().out
