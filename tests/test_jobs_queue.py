"""The job queue's store methods: claim order and atomicity, leases, failure, cancel, retry."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from labeling.errors import NotFound
from labeling.store import Store
from labeling.store_jobs import JobLeaseLost, JobStateError

REPO = Path(__file__).resolve().parents[1]

# A child process that claims jobs until the queue is empty and prints the ids it got.
_CLAIMER = """
import json, os, sys, time
from labeling.store import Store
db, wid, go = sys.argv[1], sys.argv[2], sys.argv[3]
s = Store.open(db, create=False)
while not os.path.exists(go):
    time.sleep(0.005)
got = []
while True:
    job = s.jobs.claim(wid, lease_s=60)
    if job is None:
        break
    got.append(job["id"])
    s.jobs.finish(job["id"], wid, {"by": wid})
print(json.dumps(got))
"""


def test_enqueue_claim_finish_roundtrip(store):
    jid = store.jobs.enqueue("sleep", {"steps": 3, "path": "/x"}, max_attempts=2)
    job = store.jobs.get(jid)
    assert job["state"] == "queued" and job["params"] == {"steps": 3, "path": "/x"}
    assert job["attempts"] == 0 and job["max_attempts"] == 2

    claimed = store.jobs.claim("w1", lease_s=5.0)
    assert claimed["id"] == jid and claimed["state"] == "running"
    assert claimed["attempts"] == 1 and claimed["worker_id"] == "w1"
    assert claimed["params"] == {"steps": 3, "path": "/x"}
    assert claimed["lease_expires"] == pytest.approx(time.time() + 5.0, abs=1.0)
    assert store.jobs.claim("w2") is None  # nothing else queued

    assert store.jobs.heartbeat(jid, "w1", progress=0.5, message="half", log="a\n") is False
    store.jobs.append_log(jid, ["b", "c"])
    store.jobs.finish(jid, "w1", {"answer": 42})
    job = store.jobs.get(jid)
    assert job["state"] == "done" and job["result"] == {"answer": 42}
    assert job["progress"] == 1.0 and job["log"] == "a\nb\nc\n" and job["finished"]


def test_claim_order_priority_then_oldest(store):
    a = store.jobs.enqueue("k")
    b = store.jobs.enqueue("k", priority=5)
    c = store.jobs.enqueue("k")
    d = store.jobs.enqueue("k", priority=5)
    order = [store.jobs.claim("w")["id"] for _ in range(4)]
    assert order == [b, d, a, c]


def test_claim_filters_by_kind(store):
    a = store.jobs.enqueue("train")
    b = store.jobs.enqueue("import")
    assert store.jobs.claim("w", kinds=["import"])["id"] == b
    assert store.jobs.claim("w", kinds=["export"]) is None
    assert store.jobs.claim("w", kinds=["train", "x"])["id"] == a


def test_claim_atomic_across_processes(tmp_path):
    """200 jobs, 4 processes claiming as fast as they can: every job exactly once."""
    db = tmp_path / "q.db"
    s = Store.open(db)
    ids = {s.jobs.enqueue("count", {"i": i}) for i in range(200)}
    s.close()
    go = tmp_path / "go"
    procs = [subprocess.Popen([sys.executable, "-c", _CLAIMER, str(db), f"p{i}", str(go)],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                              cwd=REPO) for i in range(4)]
    time.sleep(0.5)
    go.touch()
    claimed: list[int] = []
    for p in procs:
        out, err = p.communicate(timeout=120)
        assert p.returncode == 0, err
        claimed += json.loads(out)
    assert sorted(claimed) == sorted(ids)  # each exactly once: no duplicate, none missed
    s = Store.open(db)
    rows = s.jobs.find(limit=1000)
    assert all(r["state"] == "done" and r["attempts"] == 1 for r in rows)
    assert all(r["result"]["by"] == r["worker_id"] for r in rows)
    s.close()


def test_claim_atomic_across_threads(tmp_path):
    """Threads, each with its own connection, racing on one queue."""
    db = tmp_path / "q.db"
    s = Store.open(db)
    for i in range(200):
        s.jobs.enqueue("count", {"i": i})
    got: dict[str, list[int]] = {}
    barrier = threading.Barrier(4)

    def claimer(name: str) -> None:
        mine = Store.open(db, create=False)
        got[name] = []
        barrier.wait()
        while (job := mine.jobs.claim(name)) is not None:
            got[name].append(job["id"])
        mine.close()

    threads = [threading.Thread(target=claimer, args=(f"t{i}",)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    flat = [i for ids in got.values() for i in ids]
    assert len(flat) == 200 and len(set(flat)) == 200
    assert s.jobs.counts()["running"] == 200
    s.close()


def test_heartbeat_refused_for_other_worker_and_after_requeue(store):
    jid = store.jobs.enqueue("k")
    store.jobs.claim("w1", lease_s=1.0)
    with pytest.raises(JobLeaseLost):
        store.jobs.heartbeat(jid, "w2")
    # lease runs out; someone re-queues it and another worker takes it
    assert store.jobs.requeue_expired(now=time.time() + 5) == 1
    assert store.jobs.get(jid)["state"] == "queued"
    assert store.jobs.claim("w2")["attempts"] == 2
    for call in (lambda: store.jobs.heartbeat(jid, "w1"),
                 lambda: store.jobs.finish(jid, "w1", {}),
                 lambda: store.jobs.fail(jid, "w1", "x")):
        with pytest.raises(JobLeaseLost):
            call()
    store.jobs.finish(jid, "w2", {"ok": 1})
    assert store.jobs.get(jid)["result"] == {"ok": 1}


def test_heartbeat_extends_the_lease(store):
    jid = store.jobs.enqueue("k")
    store.jobs.claim("w", lease_s=1.0)
    store.jobs.heartbeat(jid, "w", lease_s=100.0)
    assert store.jobs.requeue_expired(now=time.time() + 50) == 0
    assert store.jobs.get(jid)["state"] == "running"


def test_requeue_expired_until_max_attempts_then_failed_with_reason(store):
    jid = store.jobs.enqueue("k", max_attempts=2)
    store.jobs.claim("w1", lease_s=1.0)
    assert store.jobs.requeue_expired(now=time.time() + 0.5) == 0  # not expired yet
    assert store.jobs.requeue_expired(now=time.time() + 2) == 1
    job = store.jobs.get(jid)
    assert job["state"] == "queued" and job["worker_id"] is None
    assert "lost on attempt 1" in job["message"]
    store.jobs.claim("w2", lease_s=1.0)
    assert store.jobs.requeue_expired(now=time.time() + 2) == 1
    job = store.jobs.get(jid)
    assert job["state"] == "failed"
    assert job["error"] == "worker lost (lease expired) after 2 attempts"
    assert store.jobs.claim("w3") is None


def test_fail_job_retries_then_fails(store):
    jid = store.jobs.enqueue("k", max_attempts=2)
    store.jobs.claim("w")
    assert store.jobs.fail(jid, "w", "ValueError: bad") == "queued"
    store.jobs.claim("w")
    assert store.jobs.fail(jid, "w", "ValueError: worse") == "failed"
    job = store.jobs.get(jid)
    assert job["state"] == "failed" and job["error"] == "ValueError: worse"
    assert job["attempts"] == 2

    jid2 = store.jobs.enqueue("k", max_attempts=5)
    store.jobs.claim("w")
    assert store.jobs.fail(jid2, "w", "JobFailed: no", retry=False) == "failed"


def test_cancel_queued_is_immediate(store):
    jid = store.jobs.enqueue("k")
    assert store.jobs.cancel(jid) == "cancelled"
    assert store.jobs.get(jid)["state"] == "cancelled"
    assert store.jobs.claim("w") is None
    assert store.jobs.cancel(jid) == "cancelled"  # idempotent


def test_cancel_running_is_flagged_and_seen_by_heartbeat(store):
    jid = store.jobs.enqueue("k")
    store.jobs.claim("w")
    assert store.jobs.heartbeat(jid, "w", progress=0.1) is False
    assert store.jobs.cancel(jid) == "running"
    job = store.jobs.get(jid)
    assert job["state"] == "running" and job["cancel_requested"] is True
    assert store.jobs.heartbeat(jid, "w", progress=0.2) is True
    store.jobs.mark_cancelled(jid, "w")
    assert store.jobs.get(jid)["state"] == "cancelled"


def test_cancel_finished_job_is_refused(store):
    jid = store.jobs.enqueue("k")
    store.jobs.claim("w")
    store.jobs.finish(jid, "w", {})
    with pytest.raises(JobStateError, match="already done"):
        store.jobs.cancel(jid)
    with pytest.raises(NotFound):
        store.jobs.cancel(9999)


def test_expired_job_that_was_being_cancelled_ends_cancelled(store):
    jid = store.jobs.enqueue("k")
    store.jobs.claim("w", lease_s=1)
    store.jobs.cancel(jid)
    store.jobs.requeue_expired(now=time.time() + 5)
    assert store.jobs.get(jid)["state"] == "cancelled"


def test_retry_resets_attempts(store):
    jid = store.jobs.enqueue("k", max_attempts=1)
    store.jobs.claim("w")
    store.jobs.fail(jid, "w", "boom")
    with pytest.raises(JobStateError):
        store.jobs.retry(store.jobs.enqueue("k"))  # a queued job cannot be retried
    store.jobs.retry(jid)
    job = store.jobs.get(jid)
    assert job["state"] == "queued" and job["attempts"] == 0 and job["error"] is None
    assert store.jobs.claim("w")["id"] == jid


def test_release_job_does_not_spend_an_attempt(store):
    jid = store.jobs.enqueue("k", max_attempts=1)
    store.jobs.claim("w")
    store.jobs.release(jid, "w")
    job = store.jobs.get(jid)
    assert job["state"] == "queued" and job["attempts"] == 0


def test_jobs_listing_filters_and_errors(store):
    a = store.jobs.enqueue("import")
    b = store.jobs.enqueue("export")
    store.jobs.cancel(a)
    assert [j["id"] for j in store.jobs.find()] == [b, a]
    assert [j["id"] for j in store.jobs.find(state="cancelled")] == [a]
    assert [j["id"] for j in store.jobs.find(kind="export")] == [b]
    assert store.jobs.counts() == {"queued": 1, "running": 0, "done": 0, "failed": 0,
                                  "cancelled": 1}
    with pytest.raises(NotFound):
        store.jobs.get(12345)
    with pytest.raises(Exception, match="not JSON-serialisable"):
        store.jobs.enqueue("k", {"x": object()})


def test_log_keeps_the_newest_part(store, monkeypatch):
    import labeling.store_jobs as sj

    monkeypatch.setattr(sj, "LOG_MAX_CHARS", 100)
    jid = store.jobs.enqueue("k")
    for i in range(50):
        store.jobs.append_log(jid, f"line {i:03d}")
    log = store.jobs.get(jid)["log"]
    assert len(log) == 100 and log.endswith("line 049\n")
    (listed,) = store.jobs.find(log_chars=9)
    assert listed["log"] == "line 049\n" and listed["id"] == jid and listed["kind"] == "k"


def test_claim_inside_callers_transaction_rolls_back_with_it(store):
    jid = store.jobs.enqueue("k")
    with pytest.raises(RuntimeError):
        with store.atomic():
            assert store.jobs.claim("w")["id"] == jid
            raise RuntimeError("abort")
    assert store.jobs.get(jid)["state"] == "queued"
