"""A real `hazardnav worker` subprocess on a real store file, each job in its own process:
leases, crashes, retries, cancel and time budgets that stop a job whatever it is doing, SIGTERM
hand-back, bad rows that fail once, results stored as valid JSON, priority, concurrency."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from labeling.store import Store

REPO = Path(__file__).resolve().parents[1]
_SCRIPT = Path(sys.executable).parent / "hazardnav"
HAZARDNAV = ([str(_SCRIPT)] if _SCRIPT.exists() else
             [sys.executable, "-c", "import sys; from app.cli.main import main; sys.exit(main())"])


def start_worker(db: Path, *args: str, lease: float = 1.0,
                 kinds: str = "sleep,count,spin") -> subprocess.Popen:
    """`hazardnav worker` on `db`; `--kinds` keeps it from importing kinds that pull in torch."""
    log = open(db.with_suffix(f".worker{time.monotonic_ns()}.log"), "w")  # noqa: SIM115
    return subprocess.Popen(
        [*HAZARDNAV, "--db", str(db), "worker", "--lease", str(lease), "--poll", "0.1",
         "--kinds", kinds, *args],
        stdout=log, stderr=subprocess.STDOUT, cwd=REPO,
    )


def wait_for(pred: Callable[[], Any], timeout: float, what: str) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = pred()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout}s waiting for {what}")


def finish(p: subprocess.Popen, timeout: float = 60) -> int:
    try:
        return p.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        raise


@pytest.fixture
def db(tmp_path: Path) -> Path:
    path = tmp_path / "jobs.db"
    Store.open(path).close()
    return path


@pytest.fixture
def queue(db: Path):
    s = Store.open(db, create=False)
    yield s
    s.close()


def _job_processes(db: Path) -> list[int]:
    """Pids of the job processes (app.jobs.job_process) working on `db`."""
    return _procs(db, b"app.jobs.job_process")


def test_power_cut_job_is_requeued_after_lease_and_completes_elsewhere(db, queue):
    """Worker and job process SIGKILLed together (a power cut): nobody hands the job back,
    so its lease runs out and the next worker re-queues it; it resumes from its checkpoint."""
    jid = queue.jobs.enqueue("sleep", {"steps": 20, "step_s": 0.1})
    first = start_worker(db)
    seen: list[float] = []

    def moved_on() -> bool:
        job = queue.jobs.get(jid)
        if job["state"] == "running" and (not seen or job["progress"] != seen[-1]):
            seen.append(job["progress"])
        return len(seen) >= 3 and seen[-1] > 0

    wait_for(moved_on, 30, "progress to move")
    assert seen == sorted(seen) and 0 < seen[-1] < 1  # progress observed climbing
    children = _job_processes(db)
    assert len(children) == 1
    first.send_signal(signal.SIGKILL)
    for pid in children:
        os.kill(pid, signal.SIGKILL)
    first.wait(10)
    dead = queue.jobs.get(jid)
    assert dead["state"] == "running" and dead["attempts"] == 1  # nobody knows yet

    second = start_worker(db, "--until-idle")
    assert finish(second) == 0
    job = queue.jobs.get(jid)
    assert job["state"] == "done", job
    assert job["attempts"] == 2 and job["worker_id"] != dead["worker_id"]
    assert job["result"]["attempt"] == 2
    assert job["result"]["resumed_from"] > 0  # same work_dir: resumed from its checkpoint
    assert "resuming after step" in job["log"]


def test_job_that_keeps_crashing_its_process_fails_promptly_with_reason(db, queue):
    """A job process that dies (here SIGKILL, as the OOM killer does) fails the attempt at
    once, not after its 30 s lease; retried, then failed with the reason. --concurrency 2:
    the other slot's job is not held up."""
    jid = queue.jobs.enqueue("sleep", {"steps": 5, "step_s": 0.05, "crash_at": 1},
                            max_attempts=2)
    ok = queue.jobs.enqueue("count", {"n": 10})
    t0 = time.monotonic()
    p = start_worker(db, "--concurrency", "2", "--until-idle", lease=30.0)
    assert finish(p, 90) == 0
    assert time.monotonic() - t0 < 30  # two lease expiries would take over 60 s
    job = queue.jobs.get(jid)
    assert job["state"] == "failed" and job["attempts"] == 2
    assert job["error"] == "job process killed by SIGKILL"
    assert job["log"].count("crashing the job process") == 2
    assert queue.jobs.get(ok)["state"] == "done"


def test_errors_are_retried_then_failed_with_the_message(db, queue):
    flaky = queue.jobs.enqueue("sleep", {"steps": 3, "step_s": 0.01, "fail_at": 1,
                                        "fail_attempts": 1})
    broken = queue.jobs.enqueue("sleep", {"steps": 3, "step_s": 0.01, "fail_at": 0},
                               max_attempts=2)
    permanent = queue.jobs.enqueue("sleep", {"steps": 3, "fail_at": 0, "permanent": True})
    unknown = queue.jobs.enqueue("no_such_kind")
    counted = queue.jobs.enqueue("count", {"n": 5000})
    assert finish(start_worker(db, "--until-idle", kinds="sleep,count,no_such_kind")) == 0

    job = queue.jobs.get(flaky)
    assert job["state"] == "done" and job["attempts"] == 2
    assert "RuntimeError: demo failure at step 1 (attempt 1)" in job["log"]

    job = queue.jobs.get(broken)
    assert job["state"] == "failed" and job["attempts"] == 2
    assert job["error"] == "RuntimeError: demo failure at step 0 (attempt 2)"
    assert job["log"].count("Traceback (most recent call last)") == 2

    job = queue.jobs.get(permanent)
    assert job["state"] == "failed" and job["attempts"] == 1  # JobFailed: no retry
    assert "permanent failure" in job["error"]

    job = queue.jobs.get(unknown)
    assert job["state"] == "failed" and job["attempts"] == 1
    assert "unknown job kind 'no_such_kind'" in job["error"]

    job = queue.jobs.get(counted)
    assert job["state"] == "done" and job["progress"] == 1.0
    assert job["result"] == {"n": 5000, "sum": 5000 * 4999 // 2}
    assert "counted 5000" in job["log"] and job["message"] == "5000/5000"


def test_cancel_running_job_stops_it_and_the_worker_goes_on(db, queue):
    jid = queue.jobs.enqueue("sleep", {"steps": 100, "step_s": 0.05})
    p = start_worker(db)
    try:
        wait_for(lambda: queue.jobs.get(jid)["progress"] > 0, 30, "the job to start")
        assert queue.jobs.cancel(jid) == "running"
        job = wait_for(lambda: (j := queue.jobs.get(jid))["state"] == "cancelled" and j, 10,
                       "the worker to stop the job")
        assert job["progress"] < 0.9 and job["attempts"] == 1
        # the worker survives a cancel and runs the next job
        nxt = queue.jobs.enqueue("count", {"n": 10})
        wait_for(lambda: queue.jobs.get(nxt)["state"] == "done", 30, "the next job")
        assert p.poll() is None
    finally:
        p.send_signal(signal.SIGTERM)
        assert finish(p, 30) == 0


def _spinning(queue, jid: int) -> None:
    wait_for(lambda: "spinning" in (queue.jobs.get(jid)["log"] or ""), 30, "the job to spin")


def test_cancel_stops_a_job_that_never_reports_progress_within_seconds(db, queue):
    """A job busy in a loop that never reports progress and ignores SIGTERM (as one deep in
    native code does) is still stopped within seconds of the cancel: SIGKILL after the grace.
    The queue goes on: a job queued behind it runs."""
    jid = queue.jobs.enqueue("spin", {"seconds": 120, "ignore_sigterm": True})
    behind = queue.jobs.enqueue("count", {"n": 10})
    p = start_worker(db)
    try:
        _spinning(queue, jid)
        assert queue.jobs.get(behind)["state"] == "queued"  # one slot: it waits for the spinner
        t0 = time.monotonic()
        assert queue.jobs.cancel(jid) == "running"
        job = wait_for(lambda: (j := queue.jobs.get(jid))["state"] == "cancelled" and j, 15,
                       "the spinning job to be stopped")
        assert time.monotonic() - t0 < 6.0  # 3 s grace, then SIGKILL
        assert job["attempts"] == 1 and "stopped by the worker" in job["message"]
        assert not _job_processes(db) or wait_for(lambda: not _job_processes(db), 5,
                                                   "the job process to be gone")
        wait_for(lambda: queue.jobs.get(behind)["state"] == "done", 30, "the job behind it")
    finally:
        p.send_signal(signal.SIGTERM)
        assert finish(p, 30) == 0


def test_a_job_over_its_time_budget_is_stopped_and_failed_without_retry(db, queue):
    jid = queue.jobs.enqueue("spin", {"seconds": 120, "budget_minutes": 0.02}, max_attempts=3)
    after = queue.jobs.enqueue("count", {"n": 10})
    t0 = time.monotonic()
    assert finish(start_worker(db, "--until-idle"), 60) == 0
    job = queue.jobs.get(jid)
    assert job["state"] == "failed" and job["attempts"] == 1, job  # no retry: same every time
    assert job["error"].startswith("spin: exceeded its time budget of 0.02 min (stopped after")
    assert time.monotonic() - t0 < 30
    assert queue.jobs.get(after)["state"] == "done"  # the queue went on


def test_sigterm_hands_the_running_job_back(db, queue):
    jid = queue.jobs.enqueue("sleep", {"steps": 30, "step_s": 0.05}, max_attempts=1)
    p = start_worker(db, lease=30.0)
    wait_for(lambda: queue.jobs.get(jid)["progress"] > 0, 30, "the job to start")
    p.send_signal(signal.SIGTERM)
    assert finish(p, 30) == 0
    job = queue.jobs.get(jid)
    assert job["state"] == "queued"  # handed back mid-way, not run to the end
    assert job["attempts"] == 0  # and its attempt is not spent: not the job's fault
    assert "stopped" in job["message"]
    # with its one attempt intact, the job runs to the end on the next worker
    assert finish(start_worker(db, "--until-idle")) == 0
    assert queue.jobs.get(jid)["state"] == "done"


def test_sigterm_mid_job_exits_within_seconds_even_if_the_job_ignores_it(db, queue):
    jid = queue.jobs.enqueue("spin", {"seconds": 120, "ignore_sigterm": True})
    p = start_worker(db, lease=30.0)
    _spinning(queue, jid)
    t0 = time.monotonic()
    p.send_signal(signal.SIGTERM)
    assert finish(p, 30) == 0
    assert time.monotonic() - t0 < 8.0  # 3 s grace for the job, then SIGKILL
    job = queue.jobs.get(jid)
    assert job["state"] == "queued" and job["attempts"] == 0 and job["worker_id"] is None
    assert not _job_processes(db)


def test_bad_params_written_into_the_database_fail_once_naming_the_field(db, queue):
    """Rows queued by an older version or by hand are checked before they run: a wrong type,
    NaN, a negative count fail at once (no retry, no process), and the next job runs."""
    ids = [queue.jobs.enqueue("sleep", {"steps": 1}) for _ in range(3)]
    good = queue.jobs.enqueue("count", {"n": 5})
    raw = sqlite3.connect(db)
    with raw:
        for jid, text in zip(ids, ('{"steps": "many"}', '{"step_s": NaN}', '{"steps": -3}'),
                             strict=True):
            raw.execute("UPDATE jobs SET params = ? WHERE id = ?", (text, jid))
    raw.close()
    assert finish(start_worker(db, "--until-idle")) == 0
    errors = []
    for jid in ids:
        job = queue.jobs.get(jid)
        assert job["state"] == "failed" and job["attempts"] == 1, job
        errors.append(job["error"])
    assert "sleep: field 'steps' must be an integer in [0, 1000000], got \"many\"" in errors[0]
    assert "field 'step_s' must be a finite number in [0, 3600], got NaN" in errors[1]
    assert "field 'steps' must be an integer in [0, 1000000], got -3" in errors[2]
    assert queue.jobs.get(good)["state"] == "done"


def test_a_result_with_nan_is_stored_as_valid_json(db, queue):
    jid = queue.jobs.enqueue("spin", {"seconds": 0, "nan_result": True})
    assert finish(start_worker(db, "--until-idle")) == 0
    raw = sqlite3.connect(db)
    text = raw.execute("SELECT result FROM jobs WHERE id = ?", (jid,)).fetchone()[0]
    raw.close()

    def refuse(name: str) -> None:
        raise ValueError(f"{name} is not JSON")

    result = json.loads(text, parse_constant=refuse)  # strict JSON: no bare NaN / Infinity
    assert result["ratio"] is None and result["peak"] is None
    assert result["nested"] == {"low": None} and result["seconds"] == 0
    job = queue.jobs.get(jid)
    assert job["state"] == "done"
    assert "not a finite number, stored as null: result.ratio (nan)" in job["log"]


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
def test_job_processes_run_at_lower_priority_than_the_worker(db, queue):
    jid = queue.jobs.enqueue("spin", {"seconds": 30})
    p = start_worker(db)
    try:
        _spinning(queue, jid)
        (child,) = _job_processes(db)

        def nice(pid: int) -> int:
            return int(Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[16])

        assert nice(child) == min(19, nice(p.pid) + 10)
    finally:
        p.send_signal(signal.SIGTERM)
        assert finish(p, 30) == 0


def test_heartbeat_keeps_a_quiet_job_leased(db, queue):
    """A job silent for 2x its lease is not taken away: the heartbeat thread renews it."""
    jid = queue.jobs.enqueue("sleep", {"steps": 1, "step_s": 3.0})
    p = start_worker(db, "--until-idle", lease=1.5)
    wait_for(lambda: queue.jobs.get(jid)["state"] == "running", 30, "the job to start")
    while p.poll() is None:
        assert queue.jobs.requeue_expired() == 0  # what any other worker would do meanwhile
        time.sleep(0.1)
    assert p.returncode == 0
    job = queue.jobs.get(jid)
    assert job["state"] == "done" and job["attempts"] == 1


@pytest.mark.skipif(os.cpu_count() == 1, reason="needs two cores to overlap")
def test_concurrency_runs_jobs_in_parallel_processes(db, queue):
    ids = [queue.jobs.enqueue("sleep", {"steps": 10, "step_s": 0.1}) for _ in range(4)]
    assert finish(start_worker(db, "--concurrency", "2", "--until-idle"), 90) == 0
    jobs = [queue.jobs.get(i) for i in ids]
    assert all(j["state"] == "done" and j["attempts"] == 1 for j in jobs)
    assert len({j["worker_id"] for j in jobs}) == 2
    spans = sorted((j["started"], j["finished"]) for j in jobs)
    assert any(b[0] < a[1] for a, b in zip(spans, spans[1:], strict=False))  # overlapped


def _procs(db: Path, module: bytes) -> list[int]:
    pids = []
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            cmd = (proc / "cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        if module in cmd and str(db).encode() in cmd:
            pids.append(int(proc.name))
    return pids


@pytest.mark.skipif(not Path("/proc/self/cmdline").exists(), reason="needs /proc")
def test_job_processes_release_their_job_when_the_worker_is_killed(db, queue):
    jid = queue.jobs.enqueue("sleep", {"steps": 60, "step_s": 0.1})
    p = start_worker(db, "--concurrency", "2", lease=30.0)
    wait_for(lambda: queue.jobs.get(jid)["progress"] > 0, 30, "the job to start")
    assert len(_job_processes(db)) == 1
    p.send_signal(signal.SIGKILL)
    p.wait(10)
    job = wait_for(lambda: (j := queue.jobs.get(jid))["state"] == "queued" and j, 15,
                   "the orphaned job process to hand its job back")
    assert job["attempts"] == 0  # released, not failed: the 30 s lease did not have to expire
    wait_for(lambda: not _job_processes(db), 15, "the job process to exit")
