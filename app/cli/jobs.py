"""`hazardnav worker` and `hazardnav jobs ...`: run, list, follow, submit, cancel, retry jobs,
and show what a kind accepts (`jobs params KIND`).

Thin on purpose: each command opens the store, calls one queue method, prints the answer.
`jobs submit` goes through app.jobs.submit.submit_job, as the UI does: params are checked
against the kind's schema and a refusal names the field and its range; nothing is queued.
Commands take the CliContext through `click.pass_obj` rather than `pass_ctx`: under
`python -m app.cli.main` (how `hazardnav serve` starts its worker) main.py runs as `__main__`,
so its CliContext class differs from `app.cli.main.CliContext` and `pass_ctx` finds nothing.
"""

from __future__ import annotations

import json
import logging
import sys
import time
from typing import Any

import click

_TERMINAL = ("done", "failed", "cancelled")


def _age(seconds: float | None) -> str:
    if seconds is None:
        return "-"
    s = max(0.0, seconds)
    for unit, size in (("d", 86400), ("h", 3600), ("m", 60)):
        if s >= size:
            return f"{s / size:.0f}{unit}"
    return f"{s:.0f}s"


def _table(rows: list[list[str]], header: list[str]) -> str:
    widths = [max(len(str(r[i])) for r in [header, *rows]) for i in range(len(header))]
    lines = ["  ".join(str(c).ljust(w) for c, w in zip(header, widths, strict=True)).rstrip()]
    for r in rows:
        lines.append("  ".join(str(c).ljust(w) for c, w in zip(r, widths, strict=True)).rstrip())
    return "\n".join(lines)


def _parse_params(pairs: tuple[str, ...], params_json: str | None) -> dict[str, Any]:
    params: dict[str, Any] = {}
    if params_json:
        try:
            params = json.loads(params_json)
        except json.JSONDecodeError as e:
            raise click.BadParameter(f"not JSON: {e}", param_hint="--params-json") from e
        if not isinstance(params, dict):
            raise click.BadParameter("must be a JSON object", param_hint="--params-json")
    for pair in pairs:
        key, sep, raw = pair.partition("=")
        if not sep or not key:
            raise click.BadParameter(f"'{pair}' is not KEY=VALUE", param_hint="--param")
        try:  # numbers, true/false, null, lists come through typed; anything else is a string
            params[key] = json.loads(raw)
        except json.JSONDecodeError:
            params[key] = raw
    return params


def _follow(store: Any, job_id: int, poll_s: float = 0.2) -> None:
    """Show a job's progress bar and new log lines until it ends; failure -> exit code 1."""
    from app.cli.progress import bar as progress_bar

    job = store.jobs.get(job_id)
    shown = 0
    with progress_bar(total=100, desc=f"job {job_id} {job['kind']}", unit="%", percent=True,
                      bar_format="{desc}: {percentage:3.0f}%|{bar}| {elapsed}{postfix}") as bar:
        while True:
            job = store.jobs.get(job_id)
            log = job.get("log") or ""
            if len(log) > shown:
                for line in log[shown:].splitlines():
                    bar.write(line, file=sys.stderr)
                shown = len(log)
            bar.n = round(100 * float(job["progress"] or 0.0), 1)
            bar.set_postfix_str(f"{job['state']} {job.get('message') or ''}".strip())
            if job["state"] in _TERMINAL:
                break
            time.sleep(poll_s)
    if job["state"] == "done":
        click.echo(json.dumps(job.get("result") or {}))
        return
    reason = job.get("error") or job.get("message") or job["state"]
    raise click.ClickException(f"job {job_id} {job['state']}: {reason}")


def register(cli: click.Group) -> None:
    @cli.command("worker")
    @click.option("--concurrency", "-n", type=click.IntRange(min=1), default=1, show_default=True,
                  help="Jobs run at once (one process each).")
    @click.option("--until-idle", is_flag=True,
                  help="Exit once no job is queued or running (tests, scripts).")
    @click.option("--lease", "lease_s", type=click.FloatRange(min=0.1), default=30.0,
                  show_default=True,
                  help="Seconds a job stays ours without a heartbeat; after that another "
                       "worker re-queues it.")
    @click.option("--poll", "poll_s", type=click.FloatRange(min=0.01), default=0.5,
                  show_default=True, help="Seconds between looks at an empty queue.")
    @click.option("--kinds", default=None, help="Only these kinds (comma-separated).")
    @click.option("--nice", type=click.IntRange(0, 19), default=10, show_default=True,
                  help="CPU priority increment of job processes (0: as the worker; higher "
                       "leaves more CPU to the UI).")
    @click.option("--grace", "grace_s", type=click.FloatRange(min=0), default=3.0,
                  show_default=True,
                  help="Seconds a job has to stop after SIGTERM (cancel, budget, shutdown) "
                       "before it is killed.")
    @click.pass_obj  # the CliContext; pass_obj also works under `python -m app.cli.main`
    def worker_cmd(ctx, concurrency: int, until_idle: bool, lease_s: float, poll_s: float,
                   kinds: str | None, nice: int, grace_s: float) -> None:
        """Run queued jobs, each in its own process (Ctrl-C / SIGTERM: running jobs are
        handed back to the queue and the worker exits within seconds)."""
        from app.jobs.worker import Worker

        logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s",
                            stream=sys.stderr)
        worker = Worker(ctx.db_path, concurrency=concurrency, lease_s=lease_s, poll_s=poll_s,
                        kinds=kinds.split(",") if kinds else None, nice=nice,
                        stop_grace_s=grace_s)
        click.echo(f"worker {worker.worker_id} on {ctx.db_path} (concurrency {concurrency}, "
                   f"lease {lease_s:g}s, job processes at nice +{nice})", err=True)
        n = worker.run_until_idle() if until_idle else worker.run_forever()
        click.echo(f"worker {worker.worker_id} stopped after {n} job(s)", err=True)

    @cli.group("jobs", invoke_without_command=True)
    @click.option("--state", type=click.Choice(["queued", "running", "done", "failed",
                                                "cancelled"]), default=None,
                  help="Only jobs in this state.")
    @click.option("--kind", default=None, help="Only jobs of this kind.")
    @click.option("--limit", type=click.IntRange(min=1), default=30, show_default=True,
                  help="How many of the newest jobs to list.")
    @click.option("--follow", "follow_id", type=int, default=None, metavar="ID",
                  help="Follow job ID with a progress bar until it ends.")
    @click.option("--json", "as_json", is_flag=True, help="Print the rows as JSON.")
    @click.pass_context
    def jobs_cmd(cctx: click.Context, state: str | None, kind: str | None, limit: int,
                 follow_id: int | None, as_json: bool) -> None:
        """List jobs (newest first); subcommands submit, params, show, cancel, retry."""
        if cctx.invoked_subcommand is not None:
            return
        store = cctx.obj.open_store(create=False)
        try:
            if follow_id is not None:
                _follow(store, follow_id)
                return
            rows = store.jobs.find(state=state, kind=kind, limit=limit, log_chars=1)
            if as_json:
                for r in rows:
                    r.pop("log", None)
                click.echo(json.dumps(rows))
                return
            now = time.time()
            table = [[str(r["id"]), r["kind"], r["state"],
                      f"{100 * float(r['progress'] or 0):.0f}%",
                      f"{r['attempts']}/{r['max_attempts']}", _age(now - (r["created"] or now)),
                      (r.get("error") if r["state"] == "failed" else r.get("message")) or ""]
                     for r in rows]
            click.echo(_table(table, ["id", "kind", "state", "progress", "attempts", "age",
                                      "message"]) if table else "no jobs")
            counts = store.jobs.counts()
            click.echo(", ".join(f"{k} {v}" for k, v in counts.items()), err=True)
        finally:
            store.close()

    @jobs_cmd.command("submit")
    @click.argument("kind")
    @click.option("--param", "-p", "pairs", multiple=True, metavar="KEY=VALUE",
                  help="A parameter (VALUE parsed as JSON when it is, else a string).")
    @click.option("--params-json", default=None, help="All parameters as one JSON object.")
    @click.option("--priority", type=int, default=0, show_default=True,
                  help="Higher runs first; equal priorities run oldest first.")
    @click.option("--max-attempts", type=click.IntRange(min=1), default=3, show_default=True,
                  help="Runs (failures or lost workers) before the job is marked failed.")
    @click.option("--follow", is_flag=True, help="Then follow it (needs a running worker).")
    @click.pass_obj
    def submit_cmd(ctx, kind: str, pairs: tuple[str, ...], params_json: str | None,
                   priority: int, max_attempts: int, follow: bool) -> None:
        """Queue a job of KIND after checking its params (`jobs params KIND` lists them);
        prints its id."""
        from app.jobs.submit import submit_job, validate_params

        params = _parse_params(pairs, params_json)
        validate_params(kind, params)  # unknown kind or bad value: one line, before the store
        store = ctx.open_store()
        try:
            job_id = submit_job(store, kind, params, max_attempts=max_attempts,
                                priority=priority)
            click.echo(job_id)
            if follow:
                _follow(store, job_id)
        finally:
            store.close()

    @jobs_cmd.command("params")
    @click.argument("kind")
    @click.pass_obj
    def params_cmd(ctx, kind: str) -> None:
        """What a job of KIND accepts: each field's type, range and default."""
        from app.jobs.queue import find_schema

        schema = find_schema(kind)
        rows = [[f.name, f.describe(), f.help] for f in schema.fields]
        click.echo(_table(rows, ["field", "allowed", "meaning"]))
        limit = (f"stopped at {schema.budget_field} + {schema.grace_s:g} s + "
                 f"{100 * schema.grace_fraction:g}%, else " if schema.budget_field else "")
        click.echo(f"{kind} jobs run for at most: {limit}{schema.max_minutes:g} min", err=True)

    @jobs_cmd.command("show")
    @click.argument("job_id", type=int)
    @click.option("--json", "as_json", is_flag=True, help="The whole row as one JSON object.")
    @click.pass_obj
    def show_cmd(ctx, job_id: int, as_json: bool) -> None:
        """Everything about one job, its log included."""
        store = ctx.open_store(create=False)
        try:
            job = store.jobs.get(job_id)
        finally:
            store.close()
        if as_json:
            click.echo(json.dumps(job))
            return
        for key in ("id", "kind", "state", "progress", "message", "attempts", "max_attempts",
                    "priority", "worker_id", "error"):
            click.echo(f"{key:>13}: {job.get(key)}")
        for key in ("created", "started", "finished"):
            v = job.get(key)
            click.echo(f"{key:>13}: " + (time.strftime("%Y-%m-%d %H:%M:%S", time.localtime(v))
                                         if v else "-"))
        click.echo(f"{'params':>13}: {json.dumps(job.get('params'))}")
        click.echo(f"{'result':>13}: {json.dumps(job.get('result'))}")
        if job.get("log"):
            click.echo("log:")
            click.echo(job["log"].rstrip("\n"))

    @jobs_cmd.command("cancel")
    @click.argument("job_id", type=int)
    @click.pass_obj
    def cancel_cmd(ctx, job_id: int) -> None:
        """Cancel a queued job now, or a running one: its worker stops it within seconds."""
        store = ctx.open_store(create=False)
        try:
            state = store.jobs.cancel(job_id)
        finally:
            store.close()
        click.echo(f"job {job_id}: " + ("cancelled" if state == "cancelled" else
                                         "cancel requested (its worker stops it within seconds)"))

    @jobs_cmd.command("retry")
    @click.argument("job_id", type=int)
    @click.pass_obj
    def retry_cmd(ctx, job_id: int) -> None:
        """Queue a failed or cancelled job again, with a fresh attempt budget."""
        store = ctx.open_store(create=False)
        try:
            store.jobs.retry(job_id)
        finally:
            store.close()
        click.echo(f"job {job_id}: queued again")
