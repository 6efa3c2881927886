"""One job in its own process: `python -m app.jobs.job_process --db DB --job-id N ...`, what
the worker (app/jobs/worker.py) starts for every job it claims.

The process runs the job's kind with a JobContext and a HeartbeatThread (progress, log, the
cancel flag, lease renewal) at the priority and torch thread count the worker asked for (a
training kind: nice +10, fewer threads, so the UI stays responsive), checks the params against the
kind's schema once more (cleaned values: 2000.0 from a form is the count 2000), and records the
outcome itself: done, failed (retried or not), cancelled or handed back at a progress report.

SIGTERM from the worker raises JobInterrupted in the job wherever it is, so `finally` blocks run
(a torchrun group is killed, a detect run is marked failed) and an open transaction rolls back.
The process then exits with EXIT_INTERRUPTED without recording an outcome: the worker knows why
it stopped the job (a cancel, the time budget, a shutdown) and records that. If the worker
itself vanishes (SIGKILL), the process notices within a second and hands its job back.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
import time
import traceback
from pathlib import Path
from typing import Any

from app.jobs.context import HeartbeatThread, JobCancelled, JobContext, JobFailed, WorkerStopping
from app.jobs.worker import (
    EXIT_INTERRUPTED,
    EXIT_NOT_OURS,
    EXIT_SETTLED,
    _error_line,
    _settle,
    job_work_dir,
    open_store,
)
from labeling.errors import HazardnavError

log = logging.getLogger("hazardnav.worker")
EXIT_ORPHANED = 76  # the worker vanished and the job did not unwind in time


class JobInterrupted(BaseException):
    """SIGTERM: stop the job now (BaseException: a kind's `except Exception` lets it pass)."""


_armed = {"sigterm": False}


def _on_sigterm(_signum: int, _frame: Any) -> None:
    """Raise once; while the job unwinds, and after it ended, SIGTERM is ignored (the worker
    follows with SIGKILL if unwinding takes too long)."""
    if _armed["sigterm"]:
        _armed["sigterm"] = False
        raise JobInterrupted()


class _SupervisorWatch(threading.Thread):
    """Notices that the worker that started this process is gone (SIGKILL, crash): the job is
    then stopped and handed back instead of running on unsupervised."""

    def __init__(self, supervisor_pid: int | None, stop: threading.Event, grace_s: float) -> None:
        super().__init__(name="watch-worker", daemon=True)
        self.supervisor_pid = supervisor_pid
        self.stop_job = stop
        self.grace_s = grace_s
        self.fired = False
        self._done = threading.Event()

    def close(self) -> None:
        self._done.set()

    def run(self) -> None:
        if self.supervisor_pid is None:
            return
        while not self._done.wait(0.5):
            if os.getppid() == self.supervisor_pid:
                continue
            log.warning("job process %d: worker %d is gone; handing the job back", os.getpid(),
                        self.supervisor_pid)
            self.fired = True
            self.stop_job.set()  # WorkerStopping at the job's next progress report
            os.kill(os.getpid(), signal.SIGTERM)  # and JobInterrupted now
            if not self._done.wait(self.grace_s + 2.0):
                os._exit(EXIT_ORPHANED)  # stuck: the lease runs out and the job is re-queued
            return


def _run_kind(ctx: JobContext, job: dict, lease_lost: threading.Event) -> tuple[str, Any]:
    """Run the job's kind; its outcome as worker._settle takes it."""
    from app.jobs.queue import find_kind
    from app.jobs.submit import validate_params

    try:
        raw = job["params"] if job["params"] is not None else {}
        if not isinstance(raw, dict):
            raise JobFailed(f"params of job {job['id']} are not a JSON object: {raw!r:.80}")
        fn = find_kind(job["kind"])  # imports the kind's module (torch: seconds), leased
        ctx.params = validate_params(job["kind"], raw)
        result = fn(ctx, ctx.params)
        if result is None:
            result = {}
        if not isinstance(result, dict):
            result = {"value": result}
        return ("done", result)
    except JobCancelled as e:
        return ("lost", e) if lease_lost.is_set() else ("cancelled", "cancelled")
    except WorkerStopping as e:
        return ("release", str(e))
    except HazardnavError as e:  # JobFailed, JobParamError, bad input: no retry will help
        ctx.log(traceback.format_exc().rstrip())
        return ("fail", (_error_line(e), False))
    except Exception as e:  # a bug or a transient failure in the kind: retry it
        ctx.log(traceback.format_exc().rstrip())
        return ("fail", (_error_line(e), True))


def run_job(
    db: str | Path, job_id: int, worker_id: str, *, lease_s: float = 30.0,
    supervisor_pid: int | None = None, heartbeat_min_interval_s: float = 0.1,
    grace_s: float = 3.0,
) -> int:
    """Run job `job_id`, claimed by `worker_id`; returns the process exit code."""
    _armed["sigterm"] = True
    signal.signal(signal.SIGTERM, _on_sigterm)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C goes to the worker, which stops us
    t0 = time.monotonic()
    store = open_store(db, create=False)
    try:
        job = store.jobs.get(job_id)
        if job["state"] != "running" or job["worker_id"] != worker_id:
            return EXIT_NOT_OURS
        work_dir = job_work_dir(store, job_id)
        work_dir.mkdir(parents=True, exist_ok=True)
        stop = threading.Event()
        ctx = JobContext(store, job_id, worker_id, int(job["attempts"]), {}, work_dir,
                         stop_event=stop)
        hb = HeartbeatThread(ctx, lambda: open_store(db, create=False), lease_s,
                             min_interval_s=heartbeat_min_interval_s)
        watch = _SupervisorWatch(supervisor_pid, stop, grace_s)
        hb.start()
        watch.start()
        outcome: tuple[str, Any] | None
        try:
            outcome = _run_kind(ctx, job, hb.lease_lost)
            _armed["sigterm"] = False
        except JobInterrupted:
            outcome = ("release", f"worker {worker_id} gone") if watch.fired else None
        finally:
            hb.stop()
            hb.join(10.0)
        if store.db.conn.in_transaction:  # a kind that left a transaction open loses it
            store.db.conn.rollback()
        try:
            if outcome is None:  # stopped by the worker, which records why
                try:
                    ctx.flush(store, lease_s)  # the log up to the stop
                except HazardnavError:
                    pass
                return EXIT_INTERRUPTED
            if hb.lease_lost.is_set():
                outcome = ("lost", hb.error)
            _settle(store, worker_id, job, outcome, time.monotonic() - t0, ctx=ctx,
                    lease_s=lease_s)
            return EXIT_SETTLED
        finally:
            watch.close()
    finally:
        store.close()


def limit_threads(n: int) -> None:
    """Run torch (and the OpenMP / BLAS pools under it, here and in any torchrun child) on `n`
    threads: set before torch is imported, so its pools start that size; a job's own `threads`
    param still calls torch.set_num_threads later and wins."""
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        os.environ[var] = str(int(n))
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(int(n))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m app.jobs.job_process",
                                 description="Run one claimed job (started by the worker).")
    ap.add_argument("--db", required=True)
    ap.add_argument("--job-id", type=int, required=True)
    ap.add_argument("--worker-id", required=True)
    ap.add_argument("--lease", type=float, default=30.0)
    ap.add_argument("--supervisor-pid", type=int, default=None)
    ap.add_argument("--nice", type=int, default=0)
    ap.add_argument("--heartbeat-interval", type=float, default=0.1)
    ap.add_argument("--grace", type=float, default=3.0)
    ap.add_argument("--threads", type=int, default=None,
                    help="torch / OpenMP threads (training kinds: fewer than the cores)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s", stream=sys.stderr)
    if args.nice > 0:
        try:
            os.nice(args.nice)  # below the UI: people label while a model trains
        except OSError as e:
            log.warning("job process: could not lower its priority (%s)", e)
    if args.threads is not None and args.threads >= 1:
        limit_threads(args.threads)
    try:
        return run_job(args.db, args.job_id, args.worker_id, lease_s=args.lease,
                       supervisor_pid=args.supervisor_pid,
                       heartbeat_min_interval_s=args.heartbeat_interval, grace_s=args.grace)
    except JobInterrupted:
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
