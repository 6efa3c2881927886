"""The worker: claims jobs from the store's queue and runs their kind functions.

Concurrency N means N worker PROCESSES (`python -m app.jobs.worker`), each running one job at a
time, supervised by the parent, which restarts a child that died and forwards SIGTERM. Processes
rather than threads because the heavy kinds are torch training and inference: separate
interpreters do not fight over the GIL, a crash (segfault, OOM kill) takes down one job instead
of every job, and each child's torch thread pool can be sized on its own. Concurrency 1 runs in
the calling process.

Inside one process: the job runs in the calling thread on the worker's store connection, and a
HeartbeatThread on its own connection renews the lease and writes progress. A job whose worker
vanished (SIGKILL, power cut) is re-queued by whichever worker next calls `requeue_expired()`
after the lease runs out, until it has used `max_attempts`; then it is failed with the reason.

Failures: an exception escaping a kind fails the attempt (error = the exception's last line, the
full traceback goes to the job's log) and the job is re-queued while attempts remain; except a
HazardnavError (JobFailed, ImportFormatError, UnknownClasses, ...): those name bad input that a
retry cannot fix, so the job fails at once.

Signals: the first SIGTERM/SIGINT asks the current job to stop at its next progress report and
hands it back to the queue (not counted as an attempt); a second one interrupts it at once.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import socket
import sqlite3
import subprocess
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from app.jobs.context import (
    HeartbeatThread,
    JobCancelled,
    JobContext,
    JobFailed,
    WorkerStopping,
)
from labeling.errors import HazardnavError
from labeling.media_gc import prune_finished_job

log = logging.getLogger("hazardnav.worker")


class _HardStop(BaseException):
    """Raised in the main thread by a second stop signal, to interrupt a job mid-call."""


def default_worker_id() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def open_store(db_path: str | Path, create: bool = True) -> Any:
    from labeling.store import Store

    return Store.open(Path(db_path), create=create)


def job_work_dir(store: Any, job_id: int) -> Path:
    """`<media_dir>/jobs/<id>/`: the same folder on every attempt, so a retry can resume."""
    return Path(store.media_dir) / "jobs" / str(int(job_id))


def _error_line(e: BaseException) -> str:
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[-1] if text else ''}".rstrip(": ").strip()


class Worker:
    """Runs queued jobs from the store at `db_path`.

    `kinds` limits which job kinds this worker claims (None: every registered kind). In the
    main thread it handles SIGTERM/SIGINT itself; in another thread (e.g. beside the UI in one
    process) end it with `stop()`: the current job is handed back at its next progress report.
    """

    def __init__(
        self,
        db_path: str | Path,
        *,
        worker_id: str | None = None,
        concurrency: int = 1,
        lease_s: float = 30.0,
        poll_s: float = 0.5,
        kinds: Iterable[str] | None = None,
        heartbeat_min_interval_s: float = 0.1,
        parent_pid: int | None = None,
    ) -> None:
        if concurrency < 1:
            raise HazardnavError(f"worker concurrency must be >= 1, got {concurrency}")
        if lease_s <= 0:
            raise HazardnavError(f"worker lease must be > 0 seconds, got {lease_s}")
        self.db_path = Path(db_path)
        self.worker_id = worker_id or default_worker_id()
        self.concurrency = int(concurrency)
        self.lease_s = float(lease_s)
        self.poll_s = float(poll_s)
        self.kinds = list(kinds) if kinds is not None else None
        self.heartbeat_min_interval_s = heartbeat_min_interval_s
        self.parent_pid = parent_pid  # a supervised child stops when its parent is gone
        self._stop = threading.Event()
        self._signals = 0
        self._store: Any = None
        self._hb_store: Any = None  # the heartbeat threads' own connection, one job at a time
        self._kind_fns: dict[str, Any] | None = None  # loaded before the first claim
        self.processed = 0

    # -- lifecycle -----------------------------------------------------------------------------

    @property
    def store(self) -> Any:
        if self._store is None:
            self._store = open_store(self.db_path)
        return self._store

    def _heartbeat_store(self) -> Any:
        if self._hb_store is None:
            self._hb_store = open_store(self.db_path, create=False)
        return self._hb_store

    def close(self) -> None:
        for name in ("_store", "_hb_store"):
            s = getattr(self, name)
            if s is not None:
                s.close()
                setattr(self, name, None)

    def stop(self) -> None:
        """Ask the worker to stop after (or by releasing) its current job."""
        self._stop.set()

    def _on_signal(self, signum: int, _frame: Any) -> None:
        self._signals += 1
        self._stop.set()
        if self._signals == 1:
            log.info("worker %s: %s received, stopping after releasing the current job",
                     self.worker_id, signal.Signals(signum).name)
        else:
            raise _HardStop()

    def _install_signals(self) -> Callable[[], None]:
        if threading.current_thread() is not threading.main_thread():
            return lambda: None
        old = {s: signal.signal(s, self._on_signal) for s in (signal.SIGTERM, signal.SIGINT)}

        def restore() -> None:
            for s, h in old.items():
                signal.signal(s, h)

        return restore

    # -- the loop ------------------------------------------------------------------------------

    def run_forever(self) -> int:
        """Run until stopped by a signal or `stop()`. Returns the number of jobs processed."""
        return self._run(until_idle=False)

    def run_until_idle(self) -> int:
        """Run until no job is queued or running (jobs of a dead worker are waited for until
        their lease expires and then run here). Returns the number of jobs processed."""
        return self._run(until_idle=True)

    def _run(self, until_idle: bool) -> int:
        if self.concurrency > 1:
            return self._supervise(until_idle)
        self.load_kinds()
        restore = self._install_signals()
        if self.parent_pid is not None:
            threading.Thread(target=self._watch_parent, name="watch-parent", daemon=True).start()
        try:
            while not self._stop.is_set():
                try:
                    ran = self.run_one()
                except sqlite3.OperationalError as e:  # locked by a long writer: poll again
                    log.warning("worker %s: database busy (%s); retrying", self.worker_id, e)
                    ran = None
                except HazardnavError:
                    raise
                except Exception:  # a bug of ours must not kill a long-running worker
                    log.exception("worker %s: unexpected error; continuing", self.worker_id)
                    ran = None
                if ran is not None:
                    continue
                if until_idle and self._idle():
                    break
                self._stop.wait(self.poll_s)
        except _HardStop:
            pass
        finally:
            restore()
            self.close()
        return self.processed

    def _watch_parent(self) -> None:
        while not self._stop.is_set():
            if os.getppid() != self.parent_pid:
                log.warning("worker %s: supervisor %s is gone; stopping", self.worker_id,
                            self.parent_pid)
                self._stop.set()
                return
            self._stop.wait(1.0)

    def _idle(self) -> bool:
        counts = self.store.job_counts()
        return counts["queued"] == 0 and counts["running"] == 0

    def load_kinds(self) -> dict[str, Any]:
        """Import the kind modules this worker needs, once, BEFORE it claims anything: an
        import of torch can take longer than a lease, and must not happen while holding one."""
        if self._kind_fns is None:
            from app.jobs.queue import load_kinds

            self._kind_fns, _errors = load_kinds(self.kinds)  # errors are logged there
        return self._kind_fns

    def _kind_fn(self, name: str) -> Any:
        fn = self.load_kinds().get(name)
        if fn is None:
            from app.jobs.queue import find_kind

            fn = find_kind(name)  # a module added since start; else UnknownJobKind
        return fn

    def run_one(self) -> int | None:
        """Re-queue expired jobs, then claim and run one job. Returns its id (None: no job)."""
        self.load_kinds()
        store = self.store
        n = store.requeue_expired()
        if n:
            log.info("worker %s: re-queued/failed %d job(s) whose lease expired", self.worker_id, n)
        if self._stop.is_set():
            return None
        job = store.claim_job(self.worker_id, lease_s=self.lease_s, kinds=self.kinds)
        if job is None:
            return None
        self._run_job(job)
        self.processed += 1
        return int(job["id"])

    def _run_job(self, job: dict) -> None:
        store = self.store
        job_id = int(job["id"])
        work_dir = job_work_dir(store, job_id)
        work_dir.mkdir(parents=True, exist_ok=True)
        params = job["params"] if job["params"] is not None else {}
        ctx = JobContext(
            store, job_id, self.worker_id, int(job["attempts"]),
            params if isinstance(params, dict) else {}, work_dir, stop_event=self._stop,
        )
        hb = HeartbeatThread(
            ctx, self._heartbeat_store, self.lease_s,
            min_interval_s=self.heartbeat_min_interval_s, close_queue=False,
        )
        log.info("worker %s: job %d (%s) attempt %d/%d started", self.worker_id, job_id,
                 job["kind"], job["attempts"], job["max_attempts"])
        t0 = time.monotonic()
        outcome: tuple[str, Any]
        hb.start()
        try:
            if not isinstance(params, dict):
                raise JobFailed(f"params of job {job_id} are not a JSON object: {params!r:.80}")
            fn = self._kind_fn(job["kind"])  # unknown: UnknownJobKind, failed without retry
            result = fn(ctx, ctx.params)
            if result is None:
                result = {}
            if not isinstance(result, dict):
                result = {"value": result}
            outcome = ("done", result)
        except JobCancelled as e:
            outcome = ("lost", e) if hb.lease_lost.is_set() else ("cancelled", e)
        except (WorkerStopping, _HardStop) as e:
            outcome = ("release", e)
        except HazardnavError as e:  # JobFailed, bad input (ImportFormatError, ...): no retry
            ctx.log(traceback.format_exc().rstrip())
            outcome = ("fail", (_error_line(e), False))
        except Exception as e:  # a bug or a transient failure in the kind: retry it
            ctx.log(traceback.format_exc().rstrip())
            outcome = ("fail", (_error_line(e), True))
        finally:
            hb.stop()
            hb.join()
        if store.db.conn.in_transaction:  # a kind that left a transaction open loses it
            store.db.conn.rollback()
        self._settle(store, ctx, job, outcome, hb, time.monotonic() - t0)
        if outcome[0] == "release" and isinstance(outcome[1], _HardStop):
            raise outcome[1]

    def _settle(
        self, store: Any, ctx: JobContext, job: dict, outcome: tuple[str, Any],
        hb: HeartbeatThread, elapsed: float,
    ) -> None:
        from labeling.store_jobs import JobLeaseLost

        job_id = int(job["id"])
        what = outcome[0]
        try:
            if hb.lease_lost.is_set() or what == "lost":
                raise JobLeaseLost(str(hb.error))
            ctx.flush(store, self.lease_s)  # the last progress/log values, always written
            if what == "done":
                store.finish_job(job_id, self.worker_id, outcome[1])
                prune_finished_job(ctx.work_dir, ctx.params)  # keeps best.pt, last.pt
            elif what == "cancelled":
                store.mark_job_cancelled(job_id, self.worker_id)
            elif what == "release":
                store.release_job(job_id, self.worker_id, f"worker {self.worker_id} stopped")
            else:
                error, retry = outcome[1]
                state = store.fail_job(job_id, self.worker_id, error, retry=retry)
                what = f"failed ({error}); now {state}"
        except JobLeaseLost as e:
            log.warning("worker %s: job %d lost its lease while running; its result is "
                        "dropped (%s)", self.worker_id, job_id, e)
            return
        log.info("worker %s: job %d (%s) %s after %.2fs", self.worker_id, job_id, job["kind"],
                 what, elapsed)

    # -- N processes ---------------------------------------------------------------------------

    def _child_cmd(self, index: int, until_idle: bool) -> list[str]:
        cmd = [sys.executable, "-m", "app.jobs.worker", "--db", str(self.db_path),
               "--worker-id", f"{self.worker_id}.{index}", "--lease", str(self.lease_s),
               "--poll", str(self.poll_s), "--parent-pid", str(os.getpid())]
        if until_idle:
            cmd.append("--until-idle")
        if self.kinds is not None:
            cmd += ["--kinds", ",".join(self.kinds)]
        return cmd

    def _supervise(self, until_idle: bool) -> int:
        """Run `concurrency` child workers; restart any that dies; forward stop signals.

        Returns 0: the children count their own jobs (see their log lines)."""
        self.store.requeue_expired()  # creates/migrates the file once, before the children race
        self.close()
        repo = str(Path(__file__).resolve().parents[2])
        env = dict(os.environ)
        env["PYTHONPATH"] = repo + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        children: dict[int, subprocess.Popen] = {}
        started: dict[int, float] = {}
        quick_deaths = 0

        def spawn(i: int) -> None:
            children[i] = subprocess.Popen(self._child_cmd(i, until_idle), env=env,
                                           start_new_session=True)
            started[i] = time.monotonic()

        def forward(signum: int, _frame: Any) -> None:
            self._signals += 1
            self._stop.set()
            for p in children.values():
                if p.poll() is None:
                    p.send_signal(signal.SIGTERM)

        old = {}
        if threading.current_thread() is threading.main_thread():
            old = {s: signal.signal(s, forward) for s in (signal.SIGTERM, signal.SIGINT)}
        try:
            for i in range(self.concurrency):
                spawn(i)
            while children:
                for i, p in list(children.items()):
                    rc = p.poll()
                    if rc is None:
                        continue
                    del children[i]
                    if rc != 0 and not self._stop.is_set():
                        # a child that dies at once every time (bad install) is not restarted
                        # forever; one killed by its job (crash, OOM) is, so the queue goes on
                        quick_deaths = quick_deaths + 1 if time.monotonic() - started[i] < 2 else 0
                        if quick_deaths >= 5:
                            raise HazardnavError(
                                f"worker processes keep exiting at start (last exit code {rc}); "
                                f"run `python -m app.jobs.worker --db {self.db_path}` to see why")
                        log.warning("worker %s.%d exited with %s; restarting it",
                                    self.worker_id, i, rc)
                        time.sleep(0.2 * quick_deaths)
                        spawn(i)
                time.sleep(0.1)
        finally:
            for s, h in old.items():
                signal.signal(s, h)
            for p in children.values():
                if p.poll() is None:
                    p.send_signal(signal.SIGTERM)
            for p in children.values():
                try:
                    p.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    p.kill()
        return self.processed


def main(argv: list[str] | None = None) -> int:
    """`python -m app.jobs.worker`: one worker process (what `hazardnav worker` spawns)."""
    ap = argparse.ArgumentParser(prog="python -m app.jobs.worker")
    ap.add_argument("--db", required=True)
    ap.add_argument("--worker-id", default=None)
    ap.add_argument("--lease", type=float, default=30.0)
    ap.add_argument("--poll", type=float, default=0.5)
    ap.add_argument("--until-idle", action="store_true")
    ap.add_argument("--kinds", default=None, help="comma-separated kinds to claim")
    ap.add_argument("--concurrency", type=int, default=1)
    ap.add_argument("--parent-pid", type=int, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s", stream=sys.stderr)
    worker = Worker(
        args.db, worker_id=args.worker_id, concurrency=args.concurrency, lease_s=args.lease,
        poll_s=args.poll, kinds=args.kinds.split(",") if args.kinds else None,
        parent_pid=args.parent_pid,
    )
    try:
        if args.until_idle:
            worker.run_until_idle()
        else:
            worker.run_forever()
    except HazardnavError as e:
        print(f"Error: {e}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
