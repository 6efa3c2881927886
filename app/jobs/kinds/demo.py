"""Demo kinds: `sleep` and `count`. They exercise the queue end to end (tests, the UI's Jobs tab,
`hazardnav jobs submit sleep --param steps=20`) without needing a dataset or a model.

`sleep` can be told to fail (raise, retried) on chosen attempts, to fail for good, or to crash
its whole worker process with SIGKILL, which is how the tests and the demo show lease expiry
and re-queueing. It checkpoints its step in `ctx.work_dir`, so a re-queued run resumes.
"""

from __future__ import annotations

import json
import os
import signal
import time

from app.jobs.context import JobContext, JobFailed
from app.jobs.registry import job_kind


def _int(params: dict, key: str, default: int | None) -> int | None:
    v = params.get(key, default)
    if v is None:
        return None
    try:
        return int(v)
    except (TypeError, ValueError) as e:
        raise JobFailed(f"param '{key}' must be an integer, got {v!r}") from e


def _applies(params: dict, key: str, attempt: int) -> bool:
    """`<key>_attempts: n` limits a failure mode to the first n attempts (default: all)."""
    limit = _int(params, f"{key}_attempts", None)
    return limit is None or attempt <= limit


@job_kind("sleep")
def sleep_job(ctx: JobContext, params: dict) -> dict:
    """Sleep `steps` x `step_s` seconds, reporting progress after each step.

    Params: steps (10), step_s (0.1), fail_at (step: raise RuntimeError), permanent (fail_at
    raises JobFailed: not retried), crash_at (step: SIGKILL the worker process), and
    fail_attempts / crash_attempts (only on attempts <= n), resume (True: continue from the
    checkpointed step after a re-queue).
    """
    steps = _int(params, "steps", 10) or 0
    try:
        step_s = float(params.get("step_s", 0.1))
    except (TypeError, ValueError) as e:
        raise JobFailed(f"param 'step_s' must be a number, got {params.get('step_s')!r}") from e
    if steps < 0 or step_s < 0:
        raise JobFailed(f"steps and step_s must be >= 0, got {steps}, {step_s}")
    fail_at = _int(params, "fail_at", None)
    crash_at = _int(params, "crash_at", None)
    checkpoint = ctx.work_dir / "sleep_checkpoint.json"
    start = 0
    if params.get("resume", True) and checkpoint.is_file():
        start = int(json.loads(checkpoint.read_text())["done"])
        ctx.log(f"attempt {ctx.attempt}: resuming after step {start}")
    t0 = time.monotonic()
    for i in range(start, steps):
        if crash_at is not None and i == crash_at and _applies(params, "crash", ctx.attempt):
            # written straight away: the heartbeat thread dies with the process
            ctx.store.append_job_log(ctx.job_id, f"attempt {ctx.attempt}: crashing the worker "
                                                 f"at step {i}")
            os.kill(os.getpid(), signal.SIGKILL)
        if fail_at is not None and i == fail_at and _applies(params, "fail", ctx.attempt):
            if params.get("permanent"):
                raise JobFailed(f"demo permanent failure at step {i}")
            raise RuntimeError(f"demo failure at step {i} (attempt {ctx.attempt})")
        time.sleep(step_s)
        checkpoint.write_text(json.dumps({"done": i + 1}))
        ctx.log(f"step {i + 1}/{steps}")
        ctx.progress((i + 1) / steps if steps else 1.0, f"step {i + 1}/{steps}")
    return {"steps": steps, "attempt": ctx.attempt, "resumed_from": start,
            "slept_s": round(time.monotonic() - t0, 3)}


@job_kind("count")
def count_job(ctx: JobContext, params: dict) -> dict:
    """Count to `n` as fast as possible, reporting progress on every number: shows that a job
    may report progress freely (the DB sees at most ~10 writes a second)."""
    n = _int(params, "n", 1000) or 0
    total = 0
    for i in range(n):
        total += i
        ctx.progress((i + 1) / n, f"{i + 1}/{n}")
        if (i + 1) % max(1, n // 10) == 0:
            ctx.log(f"counted {i + 1}")
    return {"n": n, "sum": total}
