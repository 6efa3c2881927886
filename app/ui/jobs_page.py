"""Jobs page: forms that queue work, and a live list of the newest jobs.

What it shows: one form per job kind, built from the kind's schema (app/jobs/schema.py): its
key settings as fields, each number with the step and bounds its meaning needs (a threshold in
[0, 1] by 0.01, a count by 1 from 1, a learning rate by 0.0001 above 0), so the browser never
rounds a value away; plus a JSON box for any other field the schema accepts. Start checks the
params against the schema (`submit_job`, as the CLI does): a refusal is a notification naming
the field and its range, and nothing is queued. Below, a fixed number of job rows, each with
state, a progress bar, elapsed time, the last log lines, cancel and retry, and a link to the
result (a run opens in Review). Cancel stops a running job within seconds: its worker ends the
job's process.

Why fixed rows: the list is refreshed twice a second for every browser; updating the props of
existing rows (only those that changed) costs a few small messages, while rebuilding the list
would re-send the whole panel and make the buttons flicker under the pointer.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from typing import Any

import viser

from app.jobs.schema import Field, JobParamError, Schema
from app.ui.notify import guarded, notify
from app.ui.state import AppState, ClientState

ROWS = 6
LOG_LINES = 4
# Kinds in this order first on the Kind dropdown; any other registered kind after them.
KIND_ORDER = ("finetune", "detect", "evaluate", "distance", "stixels", "stixel_finetune",
              "synthesize", "sleep", "count", "spin")
NOT_SET = "(not set)"  # the dropdown entry of a choice field without a default


def available_kinds() -> list[str]:
    try:
        from app.jobs.registry import load_all_kinds

        registered = set(load_all_kinds())
    except Exception:  # noqa: BLE001 - a broken kind module must not hide the page
        registered = set()
    ordered = [k for k in KIND_ORDER if k in registered]
    return ordered + sorted(registered - set(ordered))


def kind_schema(kind: str) -> Schema:
    from app.jobs.queue import find_schema

    return find_schema(kind)


def _unset_by_zero(f: Field) -> bool:
    """A number without a default shows 0 on the form, meaning "not given" (the active model,
    all images): the kind then uses its own default."""
    return f.type in ("int", "float", "ref") and f.default is None and f.form_value is None


def number_props(f: Field) -> dict[str, Any]:
    """add_number's initial value, min, max and step for a schema field: the step its meaning
    needs (viser shows as many decimals as the step, value and bounds have, so 0.05 with step
    0.01 stays 0.05), bounds from the schema (an open minimum starts one step above it)."""
    step = f.step if f.step is not None else (1 if f.type in ("int", "ref") else 0.01)
    if _unset_by_zero(f):
        return {"initial_value": 0, "min": 0, "max": f.max, "step": step}
    lo = f.min
    if lo is not None and f.min_open:
        lo = lo + step
    initial = f.form_value if f.form_value is not None else f.default
    return {"initial_value": initial, "min": lo, "max": f.max, "step": step}


def _hint(f: Field) -> str:
    return f"{f.help}. {f.expects()}" if f.help else f.expects()


def start_value(f: Field) -> Any:
    """What the form shows for a field before anyone touches it."""
    if f.type in ("int", "float", "ref"):
        return number_props(f)["initial_value"]
    v = f.form_value if f.form_value is not None else f.default
    if f.type == "choice":
        return NOT_SET if v is None else str(v)
    if f.type == "bool":
        return bool(v)
    return "" if v is None else str(v)


def form_defaults(kind: str) -> tuple[tuple[str, Any], ...]:
    """(field, starting value) of a kind's form, in order: what an untouched form sends."""
    return tuple((f.name, start_value(f)) for f in kind_schema(kind).form_fields())


def add_field(gui: Any, f: Field) -> Any:
    """The viser input of one schema field."""
    if f.type == "bool":
        return gui.add_checkbox(f.name, start_value(f), hint=_hint(f))
    if f.type == "choice":
        options = [str(c) for c in f.choices]
        if f.default is None:
            options = [NOT_SET, *options]
        return gui.add_dropdown(f.name, options, initial_value=start_value(f), hint=_hint(f))
    if f.type in ("int", "float", "ref"):
        return gui.add_number(f.name, hint=_hint(f), **number_props(f))
    return gui.add_text(f.name, start_value(f), hint=_hint(f))


def job_params(kind: str, fields: dict[str, Any], extra_json: str) -> dict:
    """Form values -> job params (not yet checked: `submit_job` does that). A 0 in a number
    without a default, an empty text and "(not set)" mean "not given"; dropdown strings become
    the schema's choices again; the JSON box adds or overrides any field."""
    schema = kind_schema(kind)
    params: dict[str, Any] = {}
    for name, value in fields.items():
        try:
            f = schema.field(name)
        except KeyError:
            params[name] = value  # not in the schema: submit_job names it
            continue
        if f.type in ("int", "float", "ref") and _unset_by_zero(f) and value == 0:
            continue
        if f.type in ("str", "path") and value == "":
            continue
        if f.type == "choice":
            if value == NOT_SET:
                continue
            value = next((c for c in f.choices if str(c) == value), value)
        params[name] = value
    extra = extra_json.strip()
    if extra:
        try:
            more = json.loads(extra)
        except json.JSONDecodeError as e:
            raise JobParamError(f"extra params are not JSON: {e.msg} at char {e.pos}") from e
        if not isinstance(more, dict):
            raise JobParamError("extra params must be a JSON object, like {\"seed\": 3}")
        params.update(more)
    return params


def fmt_elapsed(job: dict, now: float | None = None) -> str:
    start = job.get("started")
    if not start:
        return "-"
    end = job.get("finished") or (now or time.time())
    s = max(0.0, float(end) - float(start))
    return f"{s:.1f} s" if s < 120 else f"{s / 60:.1f} min"


def log_tail(job: dict, n: int = LOG_LINES) -> str:
    lines = [ln for ln in str(job.get("log") or "").splitlines() if ln.strip()]
    return "\n".join(lines[-n:])


def result_summary(job: dict) -> str:
    r = job.get("result")
    if not r:
        return ""
    if isinstance(r, str):
        try:
            r = json.loads(r)
        except json.JSONDecodeError:
            return r[:200]
    parts = []
    for k, v in list(r.items())[:8]:
        if isinstance(v, float):
            v = f"{v:.3g}"
        elif isinstance(v, dict | list):
            continue
        parts.append(f"{k}={v}")
    return ", ".join(parts)


@dataclass
class JobRow:
    folder: Any
    text: Any
    bar: Any
    log: Any
    buttons: Any
    job_id: int | None = None
    shown: tuple = ()


@dataclass
class JobsHandles:
    """The Jobs tab's widgets of one browser: the kind picker, one form (field name -> input)
    and folder per kind, the extra-params box, Start, the counts line and the job rows."""

    kind: viser.GuiDropdownHandle
    forms: dict[str, dict[str, Any]]
    folders: dict[str, viser.GuiFolderHandle]
    extra: viser.GuiTextHandle
    start: viser.GuiButtonHandle
    summary: viser.GuiMarkdownHandle
    rows: list[JobRow]


@dataclass
class JobsPage:
    client: viser.ClientHandle
    app: AppState
    cs: ClientState
    gui: JobsHandles | None = None
    seen_progress: dict[int, list[float]] = field(default_factory=dict)

    def submit(self) -> int | None:
        """Queue the form's job; a refusal (the field, its range) is a notification and
        nothing is queued. Returns the job id."""
        from app.jobs.submit import submit_job

        kind = self.gui.kind.value
        fields = {name: h.value for name, h in self.gui.forms.get(kind, {}).items()}
        try:
            params = job_params(kind, fields, self.gui.extra.value)
            job_id = submit_job(self.app.store, kind, params, write_roots=self.app.write_roots)
        except JobParamError as e:
            notify(self.client, "Job not queued", str(e), "red", 12.0)
            return None
        notify(self.client, f"Job {job_id} queued", f"{kind} {json.dumps(params)}", "green", 4.0)
        return job_id

    def update(self, jobs: list[dict], counts: dict | None) -> None:
        """Push only what changed since the last refresh."""
        now = time.time()
        if counts is not None:
            text = " · ".join(f"{k} {v}" for k, v in counts.items() if v)
            if self.gui.summary.content != (text or "no jobs yet"):
                self.gui.summary.content = text or "no jobs yet"
        for i, row in enumerate(self.gui.rows):
            job = jobs[i] if i < len(jobs) else None
            if job is None:
                if row.shown != ("hidden",):
                    row.folder.visible = False
                    row.job_id = None
                    row.shown = ("hidden",)
                continue
            jid = int(job["id"])
            state = job["state"]
            prog = float(job.get("progress") or 0.0)
            self.seen_progress.setdefault(jid, [])
            if not self.seen_progress[jid] or self.seen_progress[jid][-1] != prog:
                self.seen_progress[jid].append(prog)
            head = (f"**#{jid} {job['kind']}** · {state} · {fmt_elapsed(job, now)}"
                    f" · attempt {job.get('attempts', 0)}/{job.get('max_attempts', '?')}")
            msg = job.get("error") if state == "failed" else job.get("message")
            body = head + (f"  \n{msg}" if msg else "")
            res = result_summary(job) if state == "done" else ""
            if res:
                body += f"  \nresult: {res}"
            tail = log_tail(job)
            sig = (jid, state, round(prog, 3), body, tail)
            if sig == row.shown:
                continue
            row.job_id = jid
            if row.shown == ("hidden",) or not row.shown:
                row.folder.visible = True
            row.text.content = body
            row.bar.value = round(prog * 100.0, 1)
            row.bar.animated = state == "running"
            row.bar.color = {"done": "green", "failed": "red", "cancelled": "gray"}.get(state, "blue")
            row.log.content = f"```\n{tail}\n```" if tail else ""
            row.shown = sig

    def row_action(self, row: JobRow, action: str) -> None:
        if row.job_id is None:
            return
        store = self.app.store
        if action == "Cancel":
            state = store.jobs.cancel(row.job_id)
            notify(self.client, f"Job {row.job_id}",
                   "cancelled" if state == "cancelled" else "cancel requested: its worker "
                   "stops it within seconds", "gray", 4.0)
        elif action == "Retry":
            store.jobs.retry(row.job_id)
            notify(self.client, f"Job {row.job_id}", "queued again", "gray", 3.0)
        elif action == "Result":
            self.open_result(store.jobs.get(row.job_id))

    def open_result(self, job: dict) -> None:
        r = job.get("result") or {}
        if isinstance(r, str):
            r = json.loads(r)
        review = self.cs.pages.review
        run_id = r.get("run_id") if isinstance(r, dict) else None
        if run_id and review is not None:
            review.open_run(int(run_id))
            notify(self.client, "Run opened", f"Run {run_id} is in the Review tab.", "green", 4.0)
            return
        model_id = r.get("model_id") if isinstance(r, dict) else None
        if model_id:
            m = self.app.store.models.get(int(model_id))
            metrics = {k: v for k, v in (m.get("metrics") or {}).items()
                       if isinstance(v, int | float)}
            text = ", ".join(f"{k} {v:.3g}" for k, v in list(metrics.items())[:10])
            notify(self.client, f"Model {model_id} ({m.get('name') or m.get('arch')})",
                   (text or "no metrics recorded") + (" · active" if m.get("active") else ""),
                   "blue", 12.0)
            return
        notify(self.client, f"Job {job['id']} result", json.dumps(r, default=str)[:600], "blue",
               12.0)


def build(client: viser.ClientHandle, app: AppState, cs: ClientState) -> JobsPage:
    gui = client.gui
    page = JobsPage(client=client, app=app, cs=cs)
    kinds = available_kinds() or ["sleep"]
    forms: dict[str, dict[str, Any]] = {}
    folders: dict[str, viser.GuiFolderHandle] = {}
    with gui.add_folder("New job"):
        kind = gui.add_dropdown("Kind", kinds, initial_value=kinds[0])
        for k in kinds:
            folders[k] = gui.add_folder(k, visible=(k == kinds[0]))
            with folders[k]:
                forms[k] = {f.name: add_field(gui, f) for f in kind_schema(k).form_fields()}
        extra = gui.add_text("Extra params (JSON)", "")
        start = gui.add_button("Start job", icon=viser.Icon.PLAYER_PLAY, color="green")
    summary = gui.add_markdown("no jobs yet")
    rows = []
    for i in range(ROWS):
        folder = gui.add_folder(f"Job slot {i + 1}", visible=False)
        with folder:
            text = gui.add_markdown("")
            bar = gui.add_progress_bar(0.0, animated=False)
            log = gui.add_markdown("")
            buttons = gui.add_button_group("Actions", ("Cancel", "Retry", "Result"))
        row = JobRow(folder=folder, text=text, bar=bar, log=log, buttons=buttons)
        rows.append(row)

        @buttons.on_click
        @guarded(client)
        def _(event, row=row) -> None:
            page.row_action(row, event.target.value)

    g = page.gui = JobsHandles(kind=kind, forms=forms, folders=folders, extra=extra,
                               start=start, summary=summary, rows=rows)

    @g.kind.on_update
    @guarded(client)
    def _(_e) -> None:
        for k, folder in g.folders.items():
            folder.visible = k == g.kind.value

    @g.start.on_click
    @guarded(client)
    def _(_e) -> None:
        page.submit()
        refresh_page(page)

    refresh_page(page)
    return page


def refresh_page(page: JobsPage) -> None:
    store = page.app.store
    page.update(store.jobs.find(limit=ROWS), store.jobs.counts())


def refresh_all(server: viser.ViserServer, app: AppState) -> None:
    """One store read for all browsers, then per-browser prop updates."""
    with app.lock:
        pages = [cs.pages.jobs for cs in app.clients.values()]
    pages = [p for p in pages if p is not None]
    if not pages:
        return
    store = app.store
    jobs = store.jobs.find(limit=ROWS)
    counts = store.jobs.counts()
    for p in pages:
        try:
            p.update(jobs, counts)
        except Exception:  # noqa: BLE001 - a client that just left
            continue
