"""The worker: claims jobs from the store's queue and runs each one in its own process, which it
supervises (`hazardnav worker`, and the UI's embedded worker).

Why a process per job: a job must stop when the user cancels it, when it overruns its time
budget, or when the worker shuts down, whatever it is doing: mid-epoch, in a long native call,
in a loop that never reports progress. A job in the worker's own thread can only be asked to
stop at its next progress report, and a stuck one blocked every later job. A process can always
be stopped. So the worker claims a job, checks its params against the kind's schema (a bad row
fails once, naming the field, without starting anything), and starts
`python -m app.jobs.job_process` for it at a lower CPU priority (nice 10 by default: people
label in the UI on the same machine while a model trains); training kinds (schema
`background=True`) at nice 10 at least whatever `nice` is, on half the cores' torch threads. The child runs the kind with the
JobContext / HeartbeatThread machinery (progress, log, cancel flag, lease renewal) and records
the outcome itself. The worker watches the job's row and the child:

- cancel requested: SIGTERM to the child (the job unwinds where it is: `finally` blocks run, an
  open transaction rolls back), SIGKILL to its process group `stop_grace_s` later; the job is
  marked cancelled.
- over its time limit (from the schema: the budget plus a grace to save and register, or the
  kind's maximum run time): stopped the same way and failed without retry, "exceeded its time
  budget of 5 min".
- the child died without recording an outcome (segfault, out-of-memory kill): the attempt fails
  at once and the job is retried while attempts remain.
- SIGTERM / SIGINT to the worker, or `stop()`: every child is stopped the same way and its job
  handed back to the queue (not counted as an attempt); the worker exits within seconds. A
  second signal kills the children at once.

Leases: the worker renews the leases of its children's jobs, and each child's heartbeat does
too, so a job importing torch or stuck in native code keeps its lease while its worker lives.
A SIGKILLed worker's children notice within a second and hand their jobs back; after a power
cut the lease runs out and whichever worker next calls `requeue_expired()` re-queues the job,
until it has used `max_attempts`. Concurrency N is N job slots of this one process.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import sqlite3
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from app.jobs.context import JobContext, JobFailed
from app.jobs.schema import TRAIN_NICE, Schema, default_train_threads, finite_json
from inference.environment import child_env
from labeling.errors import HazardnavError
from labeling.media_gc import prune_finished_job

log = logging.getLogger("hazardnav.worker")

EXIT_SETTLED, EXIT_NOT_OURS, EXIT_INTERRUPTED = 0, 3, 75  # app/jobs/job_process.py's exits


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


def describe_exit(rc: int) -> str:
    """How a job process ended, for a job's error: "killed by SIGKILL", "exited with code 1"."""
    if rc < 0:
        try:
            return f"killed by {signal.Signals(-rc).name}"
        except ValueError:
            return f"killed by signal {-rc}"
    if rc == EXIT_INTERRUPTED:
        return "interrupted by a SIGTERM that did not come from its worker"
    return f"exited with code {rc}"


def _settle(
    store: Any, worker_id: str, job: dict, outcome: tuple[str, Any], elapsed: float, *,
    ctx: JobContext | None = None, lease_s: float = 30.0,
) -> str | None:
    """Record how a job ended: ("done", result), ("cancelled", message), ("release", message),
    ("fail", (error, retry)) or ("lost", reason).

    Called by the job's own process when the kind returned or raised, and by the worker when it
    stopped the process or the process died. A result's NaN / infinity become null (named in
    the log), so the stored result is valid JSON. Returns what happened, or None when the job
    was no longer this worker's (someone else records it)."""
    from labeling.errors import StoreError
    from labeling.store_jobs import JobLeaseLost

    job_id = int(job["id"])
    what = outcome[0]
    try:
        if what == "lost":
            raise JobLeaseLost(str(outcome[1]))
        result = None
        if what == "done":
            result, replaced = finite_json(outcome[1])
            if replaced and ctx is not None:
                ctx.log("result: not a finite number, stored as null: " + ", ".join(replaced))
        if ctx is not None:
            ctx.flush(store, lease_s)  # the last progress/log values, always written
        if what == "done":
            try:
                store.jobs.finish(job_id, worker_id, result)
            except JobLeaseLost:
                raise
            except StoreError as e:  # a result JSON cannot hold: the same every time
                state = store.jobs.fail(job_id, worker_id, _error_line(e), retry=False)
                what = f"failed ({e}); now {state}"
            else:
                if ctx is not None:
                    prune_finished_job(ctx.work_dir, ctx.params)  # keeps best.pt, last.pt
        elif what == "cancelled":
            store.jobs.mark_cancelled(job_id, worker_id, outcome[1] or "cancelled")
        elif what == "release":
            store.jobs.release(job_id, worker_id, outcome[1])
        else:
            error, retry = outcome[1]
            state = store.jobs.fail(job_id, worker_id, error, retry=retry)
            what = f"failed ({error}); now {state}"
    except JobLeaseLost as e:
        log.info("worker %s: job %d is no longer this worker's; nothing recorded (%s)",
                 worker_id, job_id, e)
        return None
    log.info("worker %s: job %d (%s) %s after %.2fs", worker_id, job_id, job["kind"], what,
             elapsed)
    return what


@dataclass
class _Slot:
    """One running job and its process."""

    worker_id: str
    job: dict
    proc: subprocess.Popen
    started: float
    limit_s: float
    limit_text: str
    reason: str | None = None  # why the worker stops it: cancel, budget, shutdown, gone
    kill_at: float | None = None  # when SIGKILL follows the SIGTERM


class Worker:
    """Runs queued jobs from the store at `db_path`, each in a supervised process.

    `kinds` limits which job kinds this worker claims (None: every registered kind). In the
    main thread it handles SIGTERM/SIGINT itself; in another thread (e.g. beside the UI in one
    process) end it with `stop()`. `nice`: the CPU priority increment of job processes.
    `stop_grace_s`: how long a job process has to unwind after SIGTERM before SIGKILL.
    `train_nice` / `train_threads`: the least nice and the torch threads of a training kind's
    process (default: half the cores; a job's own `threads` param wins).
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
        nice: int = 10,
        stop_grace_s: float = 3.0,
        watch_s: float = 0.2,
        train_nice: int = TRAIN_NICE,
        train_threads: int | None = None,
    ) -> None:
        if concurrency < 1:
            raise HazardnavError(f"worker concurrency must be >= 1, got {concurrency}")
        if lease_s <= 0:
            raise HazardnavError(f"worker lease must be > 0 seconds, got {lease_s}")
        if not 0 <= nice <= 19:
            raise HazardnavError(f"worker nice must be in [0, 19], got {nice}")
        if not 0 <= train_nice <= 19 or (train_threads is not None and train_threads < 1):
            raise HazardnavError(f"worker train nice must be in [0, 19] and train threads >= 1,"
                                 f" got {train_nice} and {train_threads}")
        if stop_grace_s < 0:
            raise HazardnavError(f"worker stop grace must be >= 0 seconds, got {stop_grace_s}")
        self.db_path = Path(db_path)
        self.worker_id = worker_id or default_worker_id()
        self.concurrency = int(concurrency)
        self.lease_s = float(lease_s)
        self.poll_s = float(poll_s)
        self.kinds = list(kinds) if kinds is not None else None
        self.heartbeat_min_interval_s = heartbeat_min_interval_s
        self.nice = int(nice)
        self.train_nice = int(train_nice)
        self.train_threads = int(train_threads or default_train_threads())
        self.stop_grace_s = float(stop_grace_s)
        self.watch_s = float(watch_s)
        self._stop = threading.Event()
        self._hard = threading.Event()  # a second signal: kill the job processes now
        self._signals = 0
        self._store: Any = None
        self._kind_fns: dict[str, Any] | None = None  # loaded before the first claim
        self._slots: list[_Slot | None] = [None] * self.concurrency
        self._next_renew = 0.0
        self.processed = 0

    # -- lifecycle -----------------------------------------------------------------------------

    @property
    def store(self) -> Any:
        if self._store is None:
            self._store = open_store(self.db_path)
        return self._store

    def close(self) -> None:
        if self._store is not None:
            self._store.close()
            self._store = None

    def stop(self) -> None:
        """Ask the worker to stop: its running jobs are handed back to the queue."""
        self._stop.set()

    def _on_signal(self, signum: int, _frame: Any) -> None:
        self._signals += 1
        self._stop.set()
        if self._signals == 1:
            log.info("worker %s: %s received, handing the running jobs back and stopping",
                     self.worker_id, signal.Signals(signum).name)
        else:
            self._hard.set()

    def _install_signals(self) -> Callable[[], None]:
        if threading.current_thread() is not threading.main_thread():
            return lambda: None
        old = {s: signal.signal(s, self._on_signal) for s in (signal.SIGTERM, signal.SIGINT)}

        def restore() -> None:
            for s, h in old.items():
                signal.signal(s, h)

        return restore

    def load_kinds(self) -> dict[str, Any]:
        """Import the kind modules this worker serves, once, before it claims anything: their
        schemas check each job before it starts (an import of torch can take longer than a
        lease, and must not happen while holding one)."""
        if self._kind_fns is None:
            from app.jobs.queue import load_kinds

            self._kind_fns, _errors = load_kinds(self.kinds)  # errors are logged there
        return self._kind_fns

    def _schema(self, kind: str) -> Schema:
        from app.jobs.queue import find_schema

        self.load_kinds()
        return find_schema(kind)  # a module added since start; else UnknownJobKind

    # -- the loop ------------------------------------------------------------------------------

    def run_forever(self) -> int:
        """Run until stopped by a signal or `stop()`. Returns the number of jobs processed."""
        return self._run(until_idle=False)

    def run_until_idle(self) -> int:
        """Run until no job is queued or running (jobs of a dead worker are waited for until
        their lease expires and then run here). Returns the number of jobs processed."""
        return self._run(until_idle=True)

    def _run(self, until_idle: bool) -> int:
        self.load_kinds()
        restore = self._install_signals()
        try:
            while not self._stop.is_set():
                try:
                    self._watch()
                    claimed = self._fill()
                except sqlite3.OperationalError as e:  # locked by a long writer: poll again
                    log.warning("worker %s: database busy (%s); retrying", self.worker_id, e)
                    claimed = False
                except HazardnavError:
                    raise
                except Exception:  # a bug of ours must not kill a long-running worker
                    log.exception("worker %s: unexpected error; continuing", self.worker_id)
                    claimed = False
                busy = any(s is not None for s in self._slots)
                if not busy and not claimed and until_idle and self._idle():
                    break
                if not claimed:
                    self._stop.wait(self.watch_s if busy else self.poll_s)
        finally:
            try:
                self._shutdown()
            finally:
                restore()
                self.close()
        return self.processed

    def run_one(self) -> int | None:
        """Claim one job and run it to its end in its own process (tests, scripts). Returns
        its id (None: nothing was queued)."""
        self.load_kinds()
        if self._stop.is_set() or self._slots[0] is not None:
            return None
        store = self.store
        store.jobs.requeue_expired()
        wid = self._slot_id(0)
        job = store.jobs.claim(wid, lease_s=self.lease_s, kinds=self.kinds)
        if job is None:
            return None
        self._start(0, wid, job)
        try:
            while self._slots[0] is not None and not self._stop.is_set():
                self._watch()
                if self._slots[0] is not None:
                    time.sleep(self.watch_s)
        finally:
            self._shutdown()
        return int(job["id"])

    def _idle(self) -> bool:
        counts = self.store.jobs.counts()
        return counts["queued"] == 0 and counts["running"] == 0

    def _slot_id(self, index: int) -> str:
        return self.worker_id if self.concurrency == 1 else f"{self.worker_id}.{index}"

    def _fill(self) -> bool:
        """Claim jobs for the free slots; returns whether any was claimed."""
        free = [i for i, s in enumerate(self._slots) if s is None]
        if not free or self._stop.is_set():
            return False
        store = self.store
        n = store.jobs.requeue_expired()
        if n:
            log.info("worker %s: re-queued/failed %d job(s) whose lease expired", self.worker_id, n)
        claimed = False
        for i in free:
            if self._stop.is_set():
                break
            wid = self._slot_id(i)
            job = store.jobs.claim(wid, lease_s=self.lease_s, kinds=self.kinds)
            if job is None:
                break
            claimed = True
            self._start(i, wid, job)
        return claimed

    def _start(self, index: int, wid: str, job: dict) -> None:
        """Check the claimed job against its schema, then start its process in slot `index`.
        A job that cannot run as written (unknown kind, bad params) fails once, not retried."""
        try:
            params = job["params"] if job["params"] is not None else {}
            if not isinstance(params, dict):
                raise JobFailed(f"params of job {job['id']} are not a JSON object: {params!r:.80}")
            schema = self._schema(job["kind"])
            cleaned = schema.validate(params)
            limit_s, limit_text = schema.time_limit(cleaned)
        except HazardnavError as e:
            self.processed += 1
            _settle(self.store, wid, job, ("fail", (_error_line(e), False)), 0.0)
            return
        log.info("worker %s: job %d (%s) attempt %d/%d started", wid, job["id"], job["kind"],
                 job["attempts"], job["max_attempts"])
        try:
            proc = subprocess.Popen(self._child_cmd(wid, job, background=schema.background),
                                    env=child_env(), stdin=subprocess.DEVNULL, process_group=0)
        except OSError as e:  # no processes left, ...: not the job's fault
            self.processed += 1
            _settle(self.store, wid, job, ("fail", (f"could not start its process: {e}", True)),
                    0.0)
            return
        self._slots[index] = _Slot(wid, job, proc, time.monotonic(), limit_s, limit_text)

    def _child_cmd(self, wid: str, job: dict, background: bool = False) -> list[str]:
        """The job process's command line (a training kind: `background`)."""
        nice = max(self.nice, self.train_nice) if background else self.nice
        cmd = [sys.executable, "-m", "app.jobs.job_process", "--db", str(self.db_path),
               "--job-id", str(int(job["id"])), "--worker-id", wid, "--lease", str(self.lease_s),
               "--supervisor-pid", str(os.getpid()), "--nice", str(nice),
               "--heartbeat-interval", str(self.heartbeat_min_interval_s),
               "--grace", str(self.stop_grace_s)]
        if background:
            cmd += ["--threads", str(self.train_threads)]
        return cmd

    # -- watching the job processes ------------------------------------------------------------

    def _reap(self, now: float, kill_all: bool = False) -> list[_Slot]:
        """Record the processes that ended and SIGKILL those past their grace (every one with
        ``kill_all``); -> the slots left running untouched."""
        running = []
        for i, s in enumerate(self._slots):
            if s is None:
                continue
            rc = s.proc.poll()
            if rc is not None:
                self._ended(i, s, rc)
            elif kill_all or (s.kill_at is not None and now >= s.kill_at):
                self._kill(s)
            else:
                running.append(s)
        return running

    def _watch(self) -> None:
        """Reap ended processes; stop the cancelled, the overdue and the taken-away; renew."""
        now = time.monotonic()
        for s in self._reap(now):
            if s.reason is None and now - s.started > s.limit_s:
                self._halt(s, "budget")
        live = [s for s in self._slots if s is not None]
        watched = {int(s.job["id"]): s for s in live if s.reason is None}
        if watched:
            states = self.store.jobs.states(watched)
            for jid, s in watched.items():
                st = states.get(jid)
                if st is None or st["state"] != "running" or st["worker_id"] != s.worker_id:
                    # recorded by the child just now (it is exiting), or taken away
                    s.reason, s.kill_at = "gone", now + 10.0
                elif st["cancel_requested"]:
                    self._halt(s, "cancel")
        if live and now >= self._next_renew:
            owners = {int(s.job["id"]): s.worker_id for s in live if s.reason != "gone"}
            self.store.jobs.renew_leases(owners, self.lease_s)
            self._next_renew = now + self.lease_s / 3.0

    def _halt(self, s: _Slot, reason: str) -> None:
        """SIGTERM now (the job unwinds and cleans up), SIGKILL after the grace."""
        s.reason = reason
        s.kill_at = time.monotonic() + (0.0 if self._hard.is_set() else self.stop_grace_s)
        log.info("worker %s: stopping job %d (%s): %s", s.worker_id, s.job["id"], s.job["kind"],
                 reason)
        try:
            s.proc.send_signal(signal.SIGTERM)
        except ProcessLookupError:
            pass

    def _kill(self, s: _Slot) -> None:
        """SIGKILL the job's process group: the job process and whatever it started."""
        s.kill_at = None
        try:
            os.killpg(s.proc.pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            try:
                s.proc.kill()
            except ProcessLookupError:
                pass

    def _ended(self, index: int, s: _Slot, rc: int) -> None:
        """Record what the worker knows about a job whose process has exited."""
        self._slots[index] = None
        self.processed += 1
        elapsed = time.monotonic() - s.started
        jid = int(s.job["id"])
        outcome: tuple[str, Any] | None = None
        if s.reason == "cancel":
            outcome = ("cancelled", "cancelled (stopped by the worker)")
        elif s.reason == "budget":
            outcome = ("fail", (f"{s.job['kind']}: exceeded {s.limit_text} "
                                f"(stopped after {elapsed / 60:.1f} min)", False))
        elif s.reason == "shutdown":
            outcome = ("release", f"worker {self.worker_id} stopped")
        elif s.reason == "gone":
            outcome = None
        elif rc in (EXIT_SETTLED, EXIT_NOT_OURS):
            st = self.store.jobs.states([jid]).get(jid)
            if st and st["state"] == "running" and st["worker_id"] == s.worker_id:
                outcome = ("fail", ("job process exited without recording an outcome", True))
        else:
            outcome = ("fail", (f"job process {describe_exit(rc)}", True))
        if outcome is not None:
            _settle(self.store, s.worker_id, s.job, outcome, elapsed)

    def _shutdown(self, give_up_s: float = 30.0) -> None:
        """Stop every job process and hand its job back (one being cancelled ends cancelled)."""
        if not any(self._slots):
            return
        for s in self._slots:
            if s is not None and s.reason is None:
                self._halt(s, "shutdown")
        deadline = time.monotonic() + self.stop_grace_s + give_up_s
        while any(self._slots) and time.monotonic() < deadline:
            self._reap(time.monotonic(), kill_all=self._hard.is_set())
            time.sleep(0.05)
        for s in self._slots:  # unkillable (uninterruptible I/O): its lease will run out
            if s is not None:
                log.error("worker %s: job %d's process %d did not exit", s.worker_id,
                          s.job["id"], s.proc.pid)

