"""`hazardnav bench jobs`: claim + complete cycles per second of the job queue.

On a fresh on-disk store (WAL, synchronous=NORMAL, as `Store.open` sets it up) we queue M jobs
and time a single in-process worker loop doing `claim_job` + `finish_job` with the real
JobsMixin methods (each one its own BEGIN IMMEDIATE transaction). Baseline, same file, same
table, same run: a bare sqlite3 connection doing the two UPDATEs a cycle needs at the least
(running, then done, by known id, each committed on its own) -- the floor any SQLite-backed queue
pays. `ratio` = ours / bare. Target: >= 2,000 cycles/s.

Durability of WAL + synchronous=NORMAL: a committed claim/finish survives a crash of the
process (SIGKILL) always; after an OS crash or power cut the last transactions before the most
recent WAL sync may be rolled back (never a corrupt file). For the queue that means a job
finished just before a power cut can run again -- the at-least-once contract the lease and
retry logic already assume.
"""

from __future__ import annotations

import sqlite3
import statistics
import tempfile
import time
from pathlib import Path

TARGET = 2000.0


def _ours(store, n: int, with_requeue: bool) -> float:
    wid = "bench:0"
    t0 = time.perf_counter()
    for _ in range(n):
        if with_requeue:
            store.jobs.requeue_expired()
        job = store.jobs.claim(wid, lease_s=30.0)
        if job is None:
            raise RuntimeError("the queue ran dry before the benchmark finished")
        store.jobs.finish(job["id"], wid, {"ok": True})
    return n / (time.perf_counter() - t0)


def _bare(conn: sqlite3.Connection, ids: list[int]) -> float:
    t0 = time.perf_counter()
    for i in ids:
        conn.execute("UPDATE jobs SET state = 'running', worker_id = 'bare' WHERE id = ?", (i,))
        conn.execute("UPDATE jobs SET state = 'done', result = '{}' WHERE id = ?", (i,))
    return len(ids) / (time.perf_counter() - t0)


def _worker_end_to_end(tmp: Path, n: int) -> float:
    """Whole jobs through the real Worker: claim, schema check, a job process per job (its
    Python start-up is most of a trivial job's cost), heartbeat thread, kind, finish."""
    from app.jobs.worker import Worker
    from labeling.store import Store

    db = tmp / "worker.db"
    with Store.open(db) as store:
        for _ in range(n):
            store.jobs.enqueue("count", {"n": 1})
    worker = Worker(db, worker_id="bench-worker", poll_s=0.01, kinds=["count"])
    worker.load_kinds()  # module imports are start-up cost, not per-job cost
    t0 = time.perf_counter()
    done = worker.run_until_idle()
    dt = time.perf_counter() - t0
    if done != n:
        raise RuntimeError(f"worker ran {done} jobs, expected {n}")
    return n / dt


def run(full: bool = False) -> dict:
    """Blocks of ours / bare / ours-with-requeue alternate, so load from other processes on a
    shared machine hits all three alike; the medians of the per-block rates are reported."""
    from labeling.store import Store

    blocks, per_block = (20, 1000) if full else (8, 500)
    m = blocks * per_block
    with tempfile.TemporaryDirectory(prefix="hazardnav-bench-jobs-") as tmp:
        db_path = Path(tmp) / "bench.db"
        store = Store.open(db_path)
        t0 = time.perf_counter()
        for i in range(2 * m):  # jobs 1..m for the queue under test, m+1..2m for the bare loop
            store.jobs.enqueue("count", {"n": i})
        enqueue_per_s = 2 * m / (time.perf_counter() - t0)
        ids = [j["id"] for j in store.core.rows("SELECT id FROM jobs ORDER BY id")]
        bare_ids = ids[m:]
        bare_conn = sqlite3.connect(str(db_path), isolation_level=None, timeout=30.0)
        bare_conn.execute("PRAGMA synchronous = NORMAL")
        ours_r, loop_r, bare_r = [], [], []
        half = per_block // 2
        for b in range(blocks):
            ours_r.append(_ours(store, half, with_requeue=False))
            bare_r.append(_bare(bare_conn, bare_ids[b * per_block:(b + 1) * per_block]))
            loop_r.append(_ours(store, per_block - half, with_requeue=True))
        left = store.jobs.counts()["queued"]
        bare_conn.close()
        store.close()
        worker_per_s = _worker_end_to_end(Path(tmp), 100 if full else 20)
    if left != 0:
        raise RuntimeError(f"{left} jobs still queued: claim skipped some")
    ours, loop, bare = (statistics.median(r) for r in (ours_r, loop_r, bare_r))
    rows = [
        ("enqueue_job", enqueue_per_s, "jobs/s"),
        ("claim_job + finish_job (ours)", ours, "cycles/s"),
        ("requeue_expired + claim + finish", loop, "cycles/s"),
        ("bare sqlite3 UPDATE + UPDATE", bare, "cycles/s"),
        ("Worker end to end, trivial jobs", worker_per_s, "jobs/s (one process each)"),
    ]
    print(f"job queue: {m} cycles in {blocks} alternating blocks, on-disk WAL store, "
          f"synchronous=NORMAL; medians of per-block rates")
    for name, value, unit in rows:
        print(f"  {name:<36} {value:>10,.0f} {unit}")
    ratio = ours / bare
    print(f"  ratio ours / bare = {ratio:.2f}; target >= {TARGET:,.0f} cycles/s: "
          f"{'met' if ours >= TARGET else 'NOT met'}")
    return {
        "jobs": m,
        "cycles_per_s": round(ours, 1),
        "worker_loop_cycles_per_s": round(loop, 1),
        "enqueue_per_s": round(enqueue_per_s, 1),
        "worker_jobs_per_s": round(worker_per_s, 1),
        "bare_sqlite_cycles_per_s": round(bare, 1),
        "ratio": round(ratio, 3),
        "baseline": "bare sqlite3 UPDATE+UPDATE per cycle by known id (autocommit, same table)",
        "target": TARGET,
        "meets_target": ours >= TARGET,
    }
