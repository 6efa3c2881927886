"""JobContext + HeartbeatThread in-process: throttled progress writes, cancel, lost lease; and a
Worker object in this process running demo kinds (each job in its own process)."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from app.jobs.context import HeartbeatThread, JobCancelled, JobContext
from app.jobs.worker import Worker, job_work_dir
from labeling.store import Store


class CountingQueue:
    """The real store, counting how often the heartbeat thread writes through it."""

    def __init__(self, store: Store) -> None:
        self.store = store
        self.writes = 0
        self.jobs = self  # the heartbeat thread writes through queue.jobs.heartbeat(...)

    def heartbeat(self, *args, **kwargs):
        self.writes += 1
        return self.store.jobs.heartbeat(*args, **kwargs)

    def close(self) -> None:
        self.store.close()


def _running(db: Path, kind: str = "k") -> tuple[Store, int]:
    store = Store.open(db)
    jid = store.jobs.enqueue(kind)
    store.jobs.claim("w", lease_s=30)
    return store, jid


def test_progress_writes_are_throttled_and_last_value_kept(tmp_path):
    db = tmp_path / "c.db"
    store, jid = _running(db)
    ctx = JobContext(store, jid, "w", 1, {}, tmp_path)
    spy = CountingQueue(Store.open(db))
    hb = HeartbeatThread(ctx, lambda: spy, lease_s=30.0, min_interval_s=0.1)
    hb.start()
    t0 = time.monotonic()
    n = 0
    while time.monotonic() - t0 < 0.6:
        n += 1
        ctx.progress(min(0.999, n / 1e6), f"n={n}")
        if n % 50 == 0:
            ctx.log(f"line {n}")
        time.sleep(0.0002)
    hb.stop()
    hb.join(5)
    elapsed = time.monotonic() - t0
    assert n > 200
    assert 1 <= spy.writes <= elapsed * 10 + 3  # ~10 writes/s, not one per call
    ctx.flush(store, 30.0)  # what the worker does at the end: the last values always land
    job = store.jobs.get(jid)
    assert job["message"] == f"n={n}"
    assert job["progress"] == pytest.approx(min(0.999, n / 1e6))
    assert job["log"].splitlines() == [f"line {k}" for k in range(50, n + 1, 50)]
    store.close()


def test_cancel_is_raised_at_a_progress_report(tmp_path):
    db = tmp_path / "c.db"
    store, jid = _running(db)
    ctx = JobContext(store, jid, "w", 1, {}, tmp_path)
    hb = HeartbeatThread(ctx, lambda: Store.open(db), lease_s=30.0)
    hb.start()
    ctx.progress(0.1)
    Store.open(db).jobs.cancel(jid)
    with pytest.raises(JobCancelled):
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:
            ctx.progress(0.2)
            time.sleep(0.02)
    hb.stop()
    hb.join(5)
    assert not hb.lease_lost.is_set()
    store.close()


def test_lost_lease_stops_the_job(tmp_path):
    db = tmp_path / "c.db"
    store, jid = _running(db)
    other = Store.open(db)
    other.jobs.requeue_expired(now=time.time() + 100)  # as if our lease had run out
    other.jobs.claim("someone-else")
    ctx = JobContext(store, jid, "w", 1, {}, tmp_path)
    hb = HeartbeatThread(ctx, lambda: Store.open(db), lease_s=30.0)
    hb.start()
    with pytest.raises(JobCancelled):
        for _ in range(200):
            ctx.progress(0.5)
            time.sleep(0.02)
    hb.join(5)
    assert hb.lease_lost.is_set()
    assert other.jobs.get(jid)["worker_id"] == "someone-else"  # untouched by the old owner
    other.close()
    store.close()


def test_worker_object_runs_until_idle(tmp_path):
    db = tmp_path / "w.db"
    store = Store.open(db)
    a = store.jobs.enqueue("count", {"n": 3000})
    b = store.jobs.enqueue("sleep", {"steps": 3, "step_s": 0.01}, priority=1)
    worker = Worker(db, worker_id="inproc", lease_s=5, poll_s=0.05, kinds=["count", "sleep"])
    assert worker.run_until_idle() == 2
    assert store.jobs.get(a)["result"] == {"n": 3000, "sum": 3000 * 2999 // 2}
    job = store.jobs.get(b)
    assert job["state"] == "done" and job["worker_id"] == "inproc"
    assert job["started"] <= store.jobs.get(a)["started"]  # priority 1 ran first
    wd = job_work_dir(store, b)
    assert wd.is_dir() and (wd / "sleep_checkpoint.json").is_file()
    store.close()


def test_worker_fails_a_job_with_unreadable_params_and_goes_on(tmp_path):
    import sqlite3

    db = tmp_path / "w.db"
    store = Store.open(db)
    bad = store.jobs.enqueue("count", {"n": 1})
    good = store.jobs.enqueue("count", {"n": 2})
    raw = sqlite3.connect(db)  # as if someone edited the file by hand
    with raw:
        raw.execute("UPDATE jobs SET params = '{broken' WHERE id = ?", (bad,))
    raw.close()
    assert Worker(db, lease_s=5, poll_s=0.05, kinds=["count"]).run_until_idle() == 2
    job = store.jobs.get(bad)
    assert job["state"] == "failed" and job["attempts"] == 1
    assert "not a JSON object" in job["error"]
    assert store.jobs.get(good)["state"] == "done"
    store.close()


def test_worker_in_a_thread_stops_and_hands_the_job_back(tmp_path):
    import threading

    db = tmp_path / "w.db"
    store = Store.open(db)
    jid = store.jobs.enqueue("sleep", {"steps": 100, "step_s": 0.05})
    worker = Worker(db, lease_s=30, poll_s=0.05, kinds=["sleep"])
    t = threading.Thread(target=worker.run_forever)
    t.start()
    deadline = time.monotonic() + 20
    while store.jobs.get(jid)["progress"] == 0 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert store.jobs.get(jid)["state"] == "running"
    worker.stop()
    t.join(10)
    assert not t.is_alive()
    job = store.jobs.get(jid)
    assert job["state"] == "queued" and job["attempts"] == 0 and job["worker_id"] is None
    store.close()


def test_find_kind_imports_only_the_module_that_declares_it():
    """A `--kinds sleep` worker must not pay for modules that import torch."""
    import subprocess
    import sys

    code = ("import sys; from app.jobs.queue import find_kind, declared_kinds; "
            "fn = find_kind('sleep'); "
            "mods = [m for m in sys.modules if m.startswith('app.jobs.kinds.')]; "
            "print(fn.__name__, sorted(mods), 'count' in declared_kinds())")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=Path(__file__).resolve().parents[1], timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["sleep_job", "['app.jobs.kinds.demo']", "True"]


def test_unknown_kind_names_the_known_ones():
    from app.jobs.queue import UnknownJobKind, find_kind

    with pytest.raises(UnknownJobKind, match=r"unknown job kind 'nope'; known: .*count.*sleep"):
        find_kind("nope")
