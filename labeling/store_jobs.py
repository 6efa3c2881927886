"""The `jobs` table, `store.jobs`: the job queue's rows (owned by the jobs feature).

The queue lives in the dataset's SQLite file so a dataset, its models and the work done on them
travel together, and so the UI, the CLI and every worker see one truth without a broker.

Concurrency model: every state change is ONE UPDATE statement (with RETURNING where the caller
needs the row), its own transaction, so SQLite's single-writer lock is what makes a claim
atomic: two processes can never both move the same row from 'queued' to 'running'. A worker owns
a running job through (worker_id, lease_expires); every later write by a worker names its
worker_id and is refused (JobLeaseLost) when the job has since been handed to someone else.

Times are float UNIX seconds (time.time()).
"""

from __future__ import annotations

import json
import sqlite3
import time
from collections.abc import Iterable
from typing import Any

from labeling.errors import NotFound, StoreError
from labeling.store_core import TableBase, where_equal

JOB_STATES = ("queued", "running", "done", "failed", "cancelled")
TERMINAL_STATES = ("done", "failed", "cancelled")
LOG_MAX_CHARS = 1_000_000  # keep the newest part of a job's log; a chatty job can't bloat the DB


class JobLeaseLost(StoreError):
    """A worker wrote to a job it no longer owns (its lease expired and the job moved on)."""


class JobStateError(StoreError):
    """A job is not in a state that allows the requested change (e.g. cancel a finished job)."""


_JSON_FIELDS = ("params", "result")


def _row_dict(cursor: sqlite3.Cursor, row: tuple) -> dict[str, Any]:
    job = {d[0]: v for d, v in zip(cursor.description, row, strict=True)}
    for key in _JSON_FIELDS:
        if isinstance(job.get(key), str):
            try:
                job[key] = json.loads(job[key])
            except json.JSONDecodeError:  # written by hand? keep the text; the worker refuses it
                pass
    if "cancel_requested" in job:
        job["cancel_requested"] = bool(job["cancel_requested"])
    return job


class Jobs(TableBase):
    """Methods on the `jobs` table: every change is one statement (see the module docstring)."""

    name = "jobs"

    def _write(self, sql: str, params: Iterable[Any] = ()) -> list[dict[str, Any]]:
        """Run ONE writing statement and return the rows of its RETURNING clause.

        Every queue change is a single UPDATE/INSERT, and a single statement on an autocommit
        connection is its own transaction: SQLite takes the write lock before the statement
        reads anything (the busy timeout waits for it), so the statement sees the latest
        committed state and no other writer can interleave -- the guarantee BEGIN IMMEDIATE
        gives, without two extra round trips per call. Inside a caller's `atomic()` the
        statement simply joins that transaction.
        """
        with self._core.lock:
            conn = self._core.conn
            if conn.isolation_level is not None and not conn.in_transaction:
                with self._core.atomic():  # a connection with implicit BEGINs: be explicit
                    cur = conn.execute(sql, tuple(params))
                    return [_row_dict(cur, r) for r in cur.fetchall()] if cur.description else []
            cur = conn.execute(sql, tuple(params))
            return [_row_dict(cur, r) for r in cur.fetchall()] if cur.description else []

    def _read(self, sql: str, params: Iterable[Any] = ()) -> list[dict[str, Any]]:
        with self._core.lock:
            cur = self._core.conn.execute(sql, tuple(params))
            return [_row_dict(cur, r) for r in cur.fetchall()]

    # -- producer side -------------------------------------------------------------------------

    def enqueue(
        self,
        kind: str,
        params: dict | None = None,
        *,
        max_attempts: int = 3,
        priority: int = 0,
    ) -> int:
        """Queue a job; higher priority runs first, then oldest first. Returns the job id."""
        if not kind or not isinstance(kind, str):
            raise StoreError(f"job kind must be a non-empty string, got {kind!r}")
        if int(max_attempts) < 1:
            raise StoreError(f"max_attempts must be >= 1, got {max_attempts}")
        try:  # allow_nan=False: NaN / Infinity are not JSON, and no job can use them
            params_json = json.dumps(params or {}, allow_nan=False)
        except (TypeError, ValueError) as e:
            raise StoreError(f"job params for '{kind}' are not JSON-serialisable (NaN and "
                             f"infinity are not JSON either): {e}") from e
        now = time.time()
        rows = self._write(
            "INSERT INTO jobs (kind, params, state, progress, message, log, attempts,"
            " max_attempts, cancel_requested, priority, created, updated)"
            " VALUES (?, ?, 'queued', 0.0, '', '', 0, ?, 0, ?, ?, ?) RETURNING id",
            (kind, params_json, int(max_attempts), int(priority), now, now),
        )
        return int(rows[0]["id"])

    def get(self, job_id: int) -> dict[str, Any]:
        """One job row with `params` and `result` parsed from JSON."""
        rows = self._read("SELECT * FROM jobs WHERE id = ?", (int(job_id),))
        if not rows:
            raise NotFound(f"no job with id {job_id}")
        return rows[0]

    def find(
        self,
        state: str | None = None,
        kind: str | None = None,
        limit: int = 100,
        *,
        log_chars: int | None = None,
    ) -> list[dict[str, Any]]:
        """Newest jobs first, optionally filtered by state and kind.

        `log_chars`: return only the last N characters of each log (a page that polls the list
        every second should not pull megabytes of logs each time); None: the whole log.
        """
        if state is not None and state not in JOB_STATES:
            raise StoreError(f"unknown job state '{state}'; one of {', '.join(JOB_STATES)}")
        where, args = where_equal(state=state, kind=kind)
        cols, col_args = "*", []
        if log_chars is not None:
            names = [r["name"] for r in self._read("PRAGMA table_info(jobs)")]
            cols = ", ".join(n if n != "log" else "substr(COALESCE(log, ''), ?) AS log"
                             for n in names)
            col_args = [-max(1, int(log_chars))]
        sql = f"SELECT {cols} FROM jobs" + where
        return self._read(sql + " ORDER BY id DESC LIMIT ?", (*col_args, *args, int(limit)))

    def counts(self) -> dict[str, int]:
        """How many jobs are in each state (every state present, zeros included)."""
        counts = dict.fromkeys(JOB_STATES, 0)
        for row in self._read("SELECT state, COUNT(*) AS n FROM jobs GROUP BY state"):
            counts[row["state"]] = row["n"]
        return counts

    def cancel(self, job_id: int) -> str:
        """Cancel: a queued job at once; a running one is flagged, and its worker stops the
        job's process within seconds and marks it cancelled. Returns the state afterwards."""
        now = time.time()
        rows = self._write(
            "UPDATE jobs SET"
            " state = CASE WHEN state = 'queued' THEN 'cancelled' ELSE state END,"
            " finished = CASE WHEN state = 'queued' THEN ? ELSE finished END,"
            " cancel_requested = CASE WHEN state = 'running' THEN 1 ELSE cancel_requested END,"
            " message = CASE WHEN state = 'queued' THEN 'cancelled before it started'"
            "   WHEN state = 'running' THEN 'cancel requested' ELSE message END,"
            " updated = ?"
            " WHERE id = ? AND state IN ('queued', 'running', 'cancelled') RETURNING state",
            (now, now, int(job_id)),
        )
        if not rows:
            state = self.get(job_id)["state"]  # raises NotFound
            raise JobStateError(f"job {job_id} is already {state}; nothing to cancel")
        return rows[0]["state"]

    def retry(self, job_id: int) -> None:
        """Put a failed or cancelled job back in the queue with a fresh attempt budget."""
        now = time.time()
        rows = self._write(
            "UPDATE jobs SET state = 'queued', attempts = 0, cancel_requested = 0, progress = 0.0,"
            " message = 'retry requested', error = NULL, result = NULL, worker_id = NULL,"
            " lease_expires = NULL, started = NULL, finished = NULL, updated = ?"
            " WHERE id = ? AND state IN ('failed', 'cancelled') RETURNING id",
            (now, int(job_id)),
        )
        if not rows:
            state = self.get(job_id)["state"]
            raise JobStateError(f"job {job_id} is {state}; only failed or cancelled jobs retry")

    # -- worker side ---------------------------------------------------------------------------

    def states(self, job_ids: Iterable[int]) -> dict[int, dict[str, Any]]:
        """{id: {state, worker_id, cancel_requested}} for these jobs (missing ids left out):
        what a worker watching its running jobs reads a few times a second, without logs."""
        ids = [int(i) for i in job_ids]
        if not ids:
            return {}
        rows = self._read(
            "SELECT id, state, worker_id, cancel_requested FROM jobs"
            f" WHERE id IN ({', '.join('?' * len(ids))})", ids)
        return {int(r["id"]): r for r in rows}

    def renew_leases(self, owners: dict[int, str], lease_s: float = 30.0) -> set[int]:
        """Extend the leases of running jobs {job id: worker id} in one write; returns the ids
        renewed (a job missing from it is no longer running for that worker)."""
        if not owners:
            return set()
        now = time.time()
        pairs = [(int(j), str(w)) for j, w in owners.items()]
        values = ", ".join("(?, ?)" for _ in pairs)
        rows = self._write(
            "UPDATE jobs SET lease_expires = ?"
            f" WHERE state = 'running' AND (id, worker_id) IN (VALUES {values}) RETURNING id",
            (now + float(lease_s), *[x for p in pairs for x in p]),
        )
        return {int(r["id"]) for r in rows}

    def claim(
        self, worker_id: str, *, lease_s: float = 30.0, kinds: Iterable[str] | None = None
    ) -> dict[str, Any] | None:
        """Atomically take the next queued job (highest priority, then oldest) for `worker_id`.

        The nested MAX(priority) lookup lets SQLite answer from the (state, priority, id) index
        with two seeks instead of sorting every queued row.
        """
        now = time.time()
        kind_sql, kind_args = "", []
        if kinds is not None:
            kinds = list(kinds)
            if not kinds:
                return None
            kind_sql = f" AND kind IN ({', '.join('?' * len(kinds))})"
            kind_args = kinds
        rows = self._write(
            "UPDATE jobs SET state = 'running', worker_id = ?, attempts = attempts + 1,"
            " started = ?, lease_expires = ?, updated = ?, progress = 0.0,"
            " message = 'started'"
            " WHERE id = (SELECT id FROM jobs WHERE state = 'queued'" + kind_sql + " AND priority ="
            "   (SELECT MAX(priority) FROM jobs WHERE state = 'queued'" + kind_sql + ")"
            "   ORDER BY id LIMIT 1)"
            " AND state = 'queued' RETURNING *",
            (worker_id, now, now + float(lease_s), now, *kind_args, *kind_args),
        )
        return rows[0] if rows else None

    def heartbeat(
        self,
        job_id: int,
        worker_id: str,
        *,
        progress: float | None = None,
        message: str | None = None,
        log: str | None = None,
        lease_s: float = 30.0,
    ) -> bool:
        """Renew the lease (and record progress / message / new log text) in one write.

        Returns whether a cancel was requested. Raises JobLeaseLost when the job is no longer
        running for this worker, so a worker that lost its lease stops instead of racing.
        """
        now = time.time()
        if progress is not None:
            progress = min(1.0, max(0.0, float(progress)))
        rows = self._write(
            "UPDATE jobs SET lease_expires = ?, updated = ?,"
            " progress = COALESCE(?, progress), message = COALESCE(?, message),"
            " log = CASE WHEN ? IS NULL THEN log ELSE substr(COALESCE(log, '') || ?, ?) END"
            " WHERE id = ? AND worker_id = ? AND state = 'running' RETURNING cancel_requested",
            (now + float(lease_s), now, progress, message, log, log, -LOG_MAX_CHARS,
             int(job_id), worker_id),
        )
        if not rows:
            raise JobLeaseLost(f"job {job_id} is no longer running for worker {worker_id}")
        return bool(rows[0]["cancel_requested"])

    def append_log(self, job_id: int, lines: str | Iterable[str]) -> None:
        """Append lines to a job's log (the newest LOG_MAX_CHARS characters are kept)."""
        text = lines if isinstance(lines, str) else "\n".join(lines)
        if not text:
            return
        if not text.endswith("\n"):
            text += "\n"
        rows = self._write(
            "UPDATE jobs SET log = substr(COALESCE(log, '') || ?, ?), updated = ?"
            " WHERE id = ? RETURNING id",
            (text, -LOG_MAX_CHARS, time.time(), int(job_id)),
        )
        if not rows:
            raise NotFound(f"no job with id {job_id}")

    def finish(self, job_id: int, worker_id: str, result: dict | None = None) -> None:
        """Mark the job done with its result; only the worker holding it may do this."""
        try:  # allow_nan=False: a bare NaN in the column would not be JSON for any reader
            result_json = json.dumps(result if result is not None else {}, allow_nan=False)
        except (TypeError, ValueError) as e:
            raise StoreError(f"job {job_id} result is not JSON-serialisable (NaN and infinity "
                             f"are not JSON either): {e}") from e
        now = time.time()
        rows = self._write(
            "UPDATE jobs SET state = 'done', result = ?, progress = 1.0, finished = ?,"
            " updated = ?, lease_expires = NULL, error = NULL,"
            " message = CASE WHEN message IN ('', 'started') THEN 'done' ELSE message END"
            " WHERE id = ? AND worker_id = ? AND state = 'running' RETURNING id",
            (result_json, now, now, int(job_id), worker_id),
        )
        if not rows:
            raise JobLeaseLost(f"job {job_id} is no longer running for worker {worker_id}")

    def fail(
        self, job_id: int, worker_id: str, error: str, *, retry: bool = True
    ) -> str:
        """Record a failure: back to the queue while attempts remain (and `retry`), else failed.

        Returns the job's new state ('queued' or 'failed').
        """
        now = time.time()
        rows = self._write(
            "UPDATE jobs SET"
            " state = CASE WHEN ? AND attempts < max_attempts THEN 'queued' ELSE 'failed' END,"
            " finished = CASE WHEN ? AND attempts < max_attempts THEN NULL ELSE ? END,"
            " message = CASE WHEN ? AND attempts < max_attempts"
            "   THEN 'attempt ' || attempts || ' failed; re-queued' ELSE 'failed' END,"
            " error = ?, worker_id = NULL, lease_expires = NULL, updated = ?"
            " WHERE id = ? AND worker_id = ? AND state = 'running' RETURNING state",
            (int(retry), int(retry), now, int(retry), str(error), now, int(job_id), worker_id),
        )
        if not rows:
            raise JobLeaseLost(f"job {job_id} is no longer running for worker {worker_id}")
        return rows[0]["state"]

    def mark_cancelled(self, job_id: int, worker_id: str, message: str = "cancelled") -> None:
        """The worker's acknowledgement that a running job stopped because it was cancelled."""
        now = time.time()
        rows = self._write(
            "UPDATE jobs SET state = 'cancelled', finished = ?, updated = ?, message = ?,"
            " worker_id = NULL, lease_expires = NULL"
            " WHERE id = ? AND worker_id = ? AND state = 'running' RETURNING id",
            (now, now, message, int(job_id), worker_id),
        )
        if not rows:
            raise JobLeaseLost(f"job {job_id} is no longer running for worker {worker_id}")

    def release(self, job_id: int, worker_id: str, message: str = "worker stopped") -> None:
        """Hand a running job back to the queue without spending an attempt (worker shutdown:
        not the job's fault)."""
        now = time.time()
        self._write(
            "UPDATE jobs SET"
            " state = CASE WHEN cancel_requested THEN 'cancelled' ELSE 'queued' END,"
            " finished = CASE WHEN cancel_requested THEN ? ELSE NULL END,"
            " attempts = MAX(attempts - 1, 0), worker_id = NULL, lease_expires = NULL,"
            " message = ?, updated = ?"
            " WHERE id = ? AND worker_id = ? AND state = 'running'",
            (now, message, now, int(job_id), worker_id),
        )

    def requeue_expired(self, now: float | None = None) -> int:
        """Give back running jobs whose worker stopped heartbeating (e.g. it was SIGKILLed).

        A job with attempts left goes back to the queue; one that used them all is failed with
        the reason; one that was being cancelled becomes cancelled. Returns how many changed.
        """
        now = time.time() if now is None else float(now)
        # Every worker calls this on every loop: a read answers the usual "nothing expired"
        # without the write lock; the UPDATE re-checks the condition itself.
        if not self._read("SELECT 1 AS x FROM jobs WHERE state = 'running'"
                               " AND lease_expires < ? LIMIT 1", (now,)):
            return 0
        rows = self._write(
            "UPDATE jobs SET"
            " state = CASE WHEN cancel_requested THEN 'cancelled'"
            "   WHEN attempts < max_attempts THEN 'queued' ELSE 'failed' END,"
            " error = CASE WHEN cancel_requested THEN error"
            "   WHEN attempts < max_attempts THEN error"
            "   ELSE 'worker lost (lease expired) after ' || attempts || ' attempts' END,"
            " message = CASE WHEN cancel_requested THEN 'cancelled (worker lost)'"
            "   WHEN attempts < max_attempts"
            "   THEN 'worker ' || COALESCE(worker_id, '?') || ' lost on attempt ' || attempts"
            "     || '; re-queued'"
            "   ELSE 'failed: worker lost' END,"
            " finished = CASE WHEN cancel_requested OR attempts >= max_attempts THEN ?"
            "   ELSE NULL END,"
            " worker_id = NULL, lease_expires = NULL, updated = ?"
            " WHERE state = 'running' AND lease_expires < ? RETURNING id",
            (now, now, now),
        )
        return len(rows)
