"""The ablation matrix on a Ray cluster started the way users start one: ``ray start --head`` and a second node
joining it by address (both on loopback here, each with its own temp folder), the driver connecting by address.

Where the run folders live: each task writes its run folder under the matrix's output folder, at the path the
driver gave, so every node must see that path (one machine here; on a real cluster a shared filesystem such as NFS,
or the same path synced). Results are not shipped back through Ray: the driver reads the tasks' files, which is
also what lets a stopped matrix resume anywhere without redoing finished work.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import threading
import time

import pytest

from soundact.experiments.ablate import matrix_tasks, run_matrix, task_is_done
from soundact.experiments.executors import LocalExecutor, RayExecutor

ray = pytest.importorskip("ray", reason="Ray is not installed (pip install \"soundact[ray]\")")
RAY = shutil.which("ray")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    if RAY is None:
        pytest.skip("the ray command is not on PATH")
    root = tmp_path_factory.mktemp("ray")
    address = f"127.0.0.1:{free_port()}"
    common = ["--num-cpus=1", "--disable-usage-stats"]
    subprocess.run([RAY, "start", "--head", f"--port={address.split(':')[1]}", "--include-dashboard=false",
                    f"--temp-dir={root / 'head'}", *common], check=True, capture_output=True)
    try:
        subprocess.run([RAY, "start", f"--address={address}", f"--temp-dir={root / 'node2'}", *common], check=True,
                       capture_output=True)
        yield address
    finally:
        if ray.is_initialized():
            ray.shutdown()
        subprocess.run([RAY, "stop", "--force"], capture_output=True)


@pytest.fixture(scope="module")
def local_table(sim_data, tmp_path_factory, matrix_kwargs):
    return run_matrix(sim_data, tmp_path_factory.mktemp("local"), executor=LocalExecutor(threads=1), **matrix_kwargs())


def test_two_nodes_joined_by_address(cluster):
    ray.init(address=cluster)
    try:
        assert len([n for n in ray.nodes() if n["Alive"]]) == 2
        assert ray.cluster_resources()["CPU"] == 2
    finally:
        ray.shutdown()


def test_the_cluster_gives_the_local_table_and_resumes_without_redoing_work(cluster, sim_data, local_table,
                                                                              tmp_path, matrix_kwargs):
    out = tmp_path / "cluster"
    half = {**matrix_kwargs(), "seeds": (0,)}  # a matrix stopped after its first seed
    run_matrix(sim_data, out, executor=RayExecutor(address=cluster), **half)
    stamp = {p: p.stat().st_mtime_ns for p in out.rglob("*.json")}
    assert stamp
    assert run_matrix(sim_data, out, executor=RayExecutor(address=cluster), **matrix_kwargs()) == local_table
    # the first seed's files were read, not rewritten
    assert all(p.stat().st_mtime_ns == t for p, t in stamp.items())
    assert all(task_is_done(t) for t in matrix_tasks(sim_data, out, **matrix_kwargs()))


def ray_task_pids() -> list[int]:
    """The worker processes running a matrix task (Ray names them after the task's function)."""
    out = subprocess.run(["pgrep", "-f", "ray::_ray_task"], capture_output=True, text=True).stdout.split()
    return [int(p) for p in out if int(p) != os.getpid()]


def test_a_task_killed_on_its_node_is_run_again(cluster, sim_data, local_table, tmp_path, matrix_kwargs):
    out = tmp_path / "killed"
    result: dict = {}
    thread = threading.Thread(target=lambda: result.setdefault(
        "table", run_matrix(sim_data, out, executor=RayExecutor(address=cluster), **matrix_kwargs())))
    thread.start()
    killed = None
    deadline = time.monotonic() + 120
    while killed is None and thread.is_alive() and time.monotonic() < deadline:
        pids = ray_task_pids()
        if pids:
            killed = pids[0]
            os.kill(killed, signal.SIGKILL)
        time.sleep(0.2)
    thread.join(300)
    if ray.is_initialized():
        ray.shutdown()
    assert killed is not None, "no task was seen running"
    assert result.get("table") == local_table
