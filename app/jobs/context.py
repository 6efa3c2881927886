"""What a running job sees: its store, its params, its folder, and a way to report progress.

A job function never writes its own job row. It calls `ctx.progress()` / `ctx.log()`, which only
record the newest values in memory; the worker's heartbeat thread (its own DB connection) writes
them at most ~10 times a second together with the lease renewal, and always writes the last
values when the job ends. Two reasons: a job may be inside a long store transaction (an import)
when it reports progress, and a second connection must not block the job's own work; and a
progress loop called a million times must not cost a million commits.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from labeling.errors import HazardnavError


class JobCancelled(HazardnavError):
    """Raised inside a job at its next progress report after someone cancelled it."""


class JobFailed(HazardnavError):
    """A job kind's way to fail for good: no retry will help (bad params, missing file)."""


class WorkerStopping(HazardnavError):
    """Raised inside a job when its worker is shutting down (SIGTERM): the job is re-queued."""


@dataclass
class _Pending:
    """Progress/log not yet written to the job row (guarded by JobContext._lock)."""

    progress: float | None = None
    message: str | None = None
    log_lines: list[str] = field(default_factory=list)
    dirty: bool = False


class JobContext:
    """Per-run handle passed to a job kind as `fn(ctx, params)`."""

    def __init__(
        self,
        store: Any,
        job_id: int,
        worker_id: str,
        attempt: int,
        params: dict,
        work_dir: Path,
        *,
        stop_event: threading.Event | None = None,
    ) -> None:
        self.store = store
        self.job_id = int(job_id)
        self.worker_id = worker_id
        self.attempt = int(attempt)
        self.params = params
        self.work_dir = Path(work_dir)
        self._lock = threading.Lock()
        self._pending = _Pending()
        self._cancel = threading.Event()
        self._stop = stop_event or threading.Event()
        self._wake = threading.Event()  # asks the heartbeat thread to write now
        self.last_progress = 0.0

    # -- used by job kinds ---------------------------------------------------------------------

    def progress(self, fraction: float, message: str = "") -> None:
        """Report how far the job is (0-1). Raises JobCancelled once a cancel was requested,
        WorkerStopping once the worker was asked to stop."""
        fraction = min(1.0, max(0.0, float(fraction)))
        with self._lock:
            self._pending.progress = fraction
            if message:
                self._pending.message = str(message)
            self._pending.dirty = True
            self.last_progress = fraction
        self._wake.set()
        self.check()

    def log(self, line: str) -> None:
        """Append one line (or several, newline-separated) to the job's log."""
        with self._lock:
            self._pending.log_lines.append(str(line).rstrip("\n"))
            self._pending.dirty = True
        self._wake.set()

    def check(self) -> None:
        """Raise if the job should stop now; for loops that want to stop without reporting."""
        if self._cancel.is_set():
            raise JobCancelled(f"job {self.job_id} was cancelled")
        if self._stop.is_set():
            raise WorkerStopping(f"worker {self.worker_id} is stopping")

    # -- used by the worker --------------------------------------------------------------------

    def take_pending(self) -> tuple[float | None, str | None, str | None]:
        """Hand the unwritten progress/message/log to the writer and clear them."""
        with self._lock:
            p = self._pending
            if not p.dirty:
                return None, None, None
            log = "\n".join(p.log_lines) + "\n" if p.log_lines else None
            out = (p.progress, p.message, log)
            self._pending = _Pending()
            return out

    def restore_pending(self, progress: float | None, message: str | None, log: str | None) -> None:
        """Put back values a failed write did not store (newer values win)."""
        with self._lock:
            p = self._pending
            if p.progress is None:
                p.progress = progress
            if p.message is None:
                p.message = message
            if log:
                p.log_lines.insert(0, log.rstrip("\n"))
            p.dirty = p.dirty or progress is not None or message is not None or bool(log)

    def flush(self, queue: Any, lease_s: float) -> bool:
        """Write pending progress/log and renew the lease through `queue` (a store whose
        connection this thread owns). Returns whether a cancel was requested."""
        progress, message, log = self.take_pending()
        try:
            cancel = queue.jobs.heartbeat(
                self.job_id, self.worker_id, progress=progress, message=message, log=log,
                lease_s=lease_s,
            )
        except BaseException:
            self.restore_pending(progress, message, log)
            raise
        if cancel:
            self._cancel.set()
        return cancel


class HeartbeatThread(threading.Thread):
    """Keeps a running job's lease alive and writes its progress, on its own connection.

    `open_queue()` is called in the thread and gives the store to write through (a connection
    the job does not use); `close_queue=False` leaves it open for the next job.

    Writes when there is something new (at most every `min_interval_s`) and otherwise every
    lease_s / 3, so the lease survives a job that goes quiet for a while (a long epoch). A
    write that finds the DB locked (the job holding a long import transaction) is retried on
    the next tick; nothing is lost.
    """

    def __init__(
        self,
        ctx: JobContext,
        open_queue: Any,
        lease_s: float,
        *,
        min_interval_s: float = 0.1,
        close_queue: bool = True,
    ) -> None:
        super().__init__(name=f"heartbeat-job-{ctx.job_id}", daemon=True)
        self.ctx = ctx
        self.open_queue = open_queue
        self.close_queue = close_queue
        self.lease_s = float(lease_s)
        self.min_interval_s = float(min_interval_s)
        self.renew_every_s = max(0.05, self.lease_s / 3.0)
        self._done = threading.Event()
        self.lease_lost = threading.Event()
        self.error: BaseException | None = None

    def stop(self) -> None:
        self._done.set()
        self.ctx._wake.set()

    def run(self) -> None:
        queue = None
        while queue is None:
            try:
                queue = self.open_queue()
            except Exception as e:  # e.g. the file is locked by a long migration: retry
                self.error = e
                if self._done.wait(0.2):
                    return
        try:
            last = time.monotonic()
            while not self._done.is_set():
                self.ctx._wake.wait(timeout=self.renew_every_s)
                if self._done.is_set():
                    break
                now = time.monotonic()
                wait = self.min_interval_s - (now - last)
                if wait > 0 and now - last < self.renew_every_s:
                    if self._done.wait(wait):
                        break
                self.ctx._wake.clear()
                try:
                    self.ctx.flush(queue, self.lease_s)
                    last = time.monotonic()
                except HazardnavError as e:  # JobLeaseLost: the job moved on without us
                    self.error = e
                    self.lease_lost.set()
                    self.ctx._cancel.set()
                    return
                except Exception as e:  # database locked, ...: try again next tick
                    self.error = e
                    time.sleep(min(self.min_interval_s, 0.1))
        finally:
            close = getattr(queue, "close", None)
            if self.close_queue and close is not None:
                close()
