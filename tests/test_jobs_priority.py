"""Training below the UI: the worker starts a training kind's process (finetune) at nice +10
or more and with fewer torch threads, whatever its own `nice`, while other kinds keep the
worker's nice; checked on the running process with os.getpriority."""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import pytest

from app.jobs.job_process import limit_threads
from app.jobs.schema import default_train_threads
from app.jobs.worker import Worker

pytestmark = pytest.mark.skipif(not Path("/proc/self/cmdline").exists(), reason="needs /proc")


def _running_process(worker: Worker, job_id: int, timeout: float = 60.0) -> int:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for s in worker._slots:
            if s is not None and int(s.job["id"]) == job_id and s.proc.poll() is None:
                return s.proc.pid
        time.sleep(0.05)
    raise AssertionError(f"job {job_id} never ran")


def _nice_becomes(pid: int, want: int, timeout: float = 30.0) -> int:
    """The process's nice once it has applied its own (it does so first thing)."""
    deadline = time.monotonic() + timeout
    got = os.getpriority(os.PRIO_PROCESS, pid)
    while got != want and time.monotonic() < deadline:
        time.sleep(0.05)
        got = os.getpriority(os.PRIO_PROCESS, pid)
    return got


def _serve(worker: Worker):
    t = threading.Thread(target=worker.run_forever, daemon=True)
    t.start()
    return t


def test_a_training_job_runs_niced_with_fewer_threads(store) -> None:
    from tests.test_detector_jobs import TINY, _fill

    _fill(store)
    params = {k: v for k, v in TINY.items() if k != "threads"}
    train = store.jobs.enqueue("finetune", {"arch": "baseline", "backbone": "mobilenet_v3",
                                            "epochs": 50, "warmup_iters": 1, **params})
    base = os.getpriority(os.PRIO_PROCESS, 0)
    worker = Worker(store.path, nice=0, lease_s=60, kinds=["finetune"], train_threads=1)
    t = _serve(worker)
    try:
        pid = _running_process(worker, train)
        assert _nice_becomes(pid, min(19, base + 10)) == min(19, base + 10)
        cmd = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        assert cmd[cmd.index(b"--threads") + 1] == b"1"
    finally:
        worker.stop()
        t.join(60)
    assert not t.is_alive()
    assert store.jobs.get(train)["state"] == "queued"  # handed back on stop, not failed


def test_other_kinds_keep_the_workers_nice(store) -> None:
    job = store.jobs.enqueue("sleep", {"steps": 200, "step_s": 0.05})
    base = os.getpriority(os.PRIO_PROCESS, 0)
    worker = Worker(store.path, nice=0, lease_s=60, kinds=["sleep"])
    t = _serve(worker)
    try:
        pid = _running_process(worker, job)
        deadline = time.monotonic() + 30
        while store.jobs.get(job)["progress"] <= 0 and time.monotonic() < deadline:
            time.sleep(0.05)  # the job runs: its process has long set its priority
        assert os.getpriority(os.PRIO_PROCESS, pid) == base
        assert b"--threads" not in Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    finally:
        worker.stop()
        t.join(60)


def test_thread_limit_and_defaults(monkeypatch) -> None:
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        monkeypatch.delenv(var, raising=False)
    import torch

    n = torch.get_num_threads()
    try:
        limit_threads(1)
        assert os.environ["OMP_NUM_THREADS"] == "1" and torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(n)
    assert 1 <= default_train_threads() <= max(1, os.cpu_count() or 1)
    assert Worker("x.db", nice=15).train_nice == 10
    cmd = Worker("x.db", nice=15, train_threads=2)._child_cmd("w", {"id": 1}, background=True)
    assert cmd[cmd.index("--nice") + 1] == "15" and cmd[cmd.index("--threads") + 1] == "2"
    cmd = Worker("x.db", nice=3)._child_cmd("w", {"id": 1}, background=True)
    assert cmd[cmd.index("--nice") + 1] == "10"
    from app.jobs.queue import find_schema

    assert find_schema("finetune").background and not find_schema("detect").background
