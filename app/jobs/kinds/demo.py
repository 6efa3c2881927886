"""Demo kinds: `sleep`, `count` and `spin`. They exercise the queue end to end (tests, the UI's
Jobs tab, `hazardnav jobs submit sleep --param steps=20`) without needing a dataset or a model.

`sleep` can be told to fail (raise, retried) on chosen attempts, to fail for good, or to crash
its job process with SIGKILL, which is how the tests and the demo show a crashed job being
retried. It checkpoints its step in `ctx.work_dir`, so a re-queued run resumes. `spin` is a job
that is stuck: it busy-loops without ever reporting progress (and, if asked, ignores SIGTERM,
as a job deep in native code would), which is what proves that cancel and time budgets stop a
job whatever it is doing.
"""

from __future__ import annotations

import json
import os
import signal
import time

from app.jobs.context import JobContext
from app.jobs.registry import job_kind
from app.jobs.schema import Field, Schema

SLEEP = Schema("sleep", (
    Field("steps", "int", 10, min=0, max=1_000_000, step=1, form=True, help="steps to sleep"),
    Field("step_s", "float", 0.1, min=0, max=3600, step=0.01, form=True,
          help="seconds per step"),
    Field("fail_at", "int", min=0, help="step at which to raise RuntimeError (retried)"),
    Field("permanent", "bool", False, help="fail_at fails for good (JobFailed: no retry)"),
    Field("crash_at", "int", min=0, help="step at which the job process SIGKILLs itself"),
    Field("fail_attempts", "int", min=1, help="fail_at applies to attempts <= n only"),
    Field("crash_attempts", "int", min=1, help="crash_at applies to attempts <= n only"),
    Field("resume", "bool", True, help="continue from the checkpointed step after a re-queue"),
), max_minutes=24 * 60.0)

COUNT = Schema("count", (
    Field("n", "int", 1000, min=0, max=10**10, step=1, form=True, help="count to n"),
), max_minutes=60.0)

SPIN = Schema("spin", (
    Field("seconds", "float", 60.0, min=0, max=24 * 3600, step=1, form=True,
          help="how long to busy-loop"),
    Field("budget_minutes", "float", min=0, min_open=True, max=24 * 60, step=0.5, form=True,
          help="the worker stops the job after this (0 on the form: no budget)"),
    Field("ignore_sigterm", "bool", False,
          help="ignore SIGTERM, as a job stuck in native code does: only SIGKILL stops it"),
    Field("nan_result", "bool", False,
          help="return NaN and infinity in the result (results are stored as valid JSON)"),
), budget_field="budget_minutes", max_minutes=24 * 60.0, grace_s=0.5, grace_fraction=0.0)


def _applies(params: dict, key: str, attempt: int) -> bool:
    """`<key>_attempts: n` limits a failure mode to the first n attempts (default: all)."""
    limit = params.get(f"{key}_attempts")
    return limit is None or attempt <= limit


def _read_checkpoint(path) -> int:
    """The last finished step; a checkpoint that cannot be read counts as none."""
    try:
        return int(json.loads(path.read_text())["done"])
    except (OSError, ValueError, KeyError, TypeError):
        return 0


def _write_checkpoint(path, done: int) -> None:
    """Atomically (temp file + rename): a job killed mid-write leaves the previous file."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps({"done": done}))
    os.replace(tmp, path)


@job_kind("sleep", schema=SLEEP)
def sleep_job(ctx: JobContext, params: dict) -> dict:
    """Sleep `steps` x `step_s` seconds, reporting progress after each step (see SLEEP)."""
    from app.jobs.context import JobFailed

    steps = params.get("steps", 10)
    step_s = params.get("step_s", 0.1)
    fail_at = params.get("fail_at")
    crash_at = params.get("crash_at")
    checkpoint = ctx.work_dir / "sleep_checkpoint.json"
    start = 0
    if params.get("resume", True) and checkpoint.is_file():
        start = _read_checkpoint(checkpoint)
        ctx.log(f"attempt {ctx.attempt}: resuming after step {start}")
    t0 = time.monotonic()
    for i in range(start, steps):
        if crash_at is not None and i == crash_at and _applies(params, "crash", ctx.attempt):
            # written straight away: the heartbeat thread dies with the process
            ctx.store.jobs.append_log(ctx.job_id, f"attempt {ctx.attempt}: crashing the job "
                                                 f"process at step {i}")
            os.kill(os.getpid(), signal.SIGKILL)
        if fail_at is not None and i == fail_at and _applies(params, "fail", ctx.attempt):
            if params.get("permanent"):
                raise JobFailed(f"demo permanent failure at step {i}")
            raise RuntimeError(f"demo failure at step {i} (attempt {ctx.attempt})")
        time.sleep(step_s)
        _write_checkpoint(checkpoint, i + 1)
        ctx.log(f"step {i + 1}/{steps}")
        ctx.progress((i + 1) / steps if steps else 1.0, f"step {i + 1}/{steps}")
    return {"steps": steps, "attempt": ctx.attempt, "resumed_from": start,
            "slept_s": round(time.monotonic() - t0, 3)}


@job_kind("count", schema=COUNT)
def count_job(ctx: JobContext, params: dict) -> dict:
    """Count to `n` as fast as possible, reporting progress on every number: shows that a job
    may report progress freely (the DB sees at most ~10 writes a second)."""
    n = params.get("n", 1000)
    total = 0
    for i in range(n):
        total += i
        ctx.progress((i + 1) / n, f"{i + 1}/{n}")
        if (i + 1) % max(1, n // 10) == 0:
            ctx.log(f"counted {i + 1}")
    return {"n": n, "sum": total}


@job_kind("spin", schema=SPIN)
def spin_job(ctx: JobContext, params: dict) -> dict:
    """Busy-loop for `seconds` without reporting progress or looking for a cancel (see SPIN)."""
    if params.get("ignore_sigterm"):
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
    seconds = params.get("seconds", 60.0)
    ctx.log(f"spinning for {seconds:g} s" + (", ignoring SIGTERM" if params.get("ignore_sigterm")
                                            else ""))
    deadline = time.monotonic() + seconds
    loops = 0
    while time.monotonic() < deadline:
        loops += 1
    result = {"loops": loops, "seconds": seconds}
    if params.get("nan_result"):
        result.update(ratio=float("nan"), peak=float("inf"), nested={"low": float("-inf")})
    return result
