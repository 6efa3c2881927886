"""`hazardnav bench browser`: the UI as an operator feels it in a real Chromium, idle and while
a fine-tune job trains on the same cores.

Why a browser and a real job: the numbers users complained about (8-16 s from drag to box,
the Live map under 1 update/s) only appear when the browser, the UI server and a training
process share two cores. So this runs the real `HazardnavUI` (gateway, token, viser), Debian's
Chromium through Playwright, and for the busy phase a real `finetune` job run by a real
`hazardnav worker` child (which starts training at nice +10 on half the cores' threads,
exactly as `make demo` / `serve --with-worker` do).

Measured in the page (a script Playwright adds before viser loads listens to the Web Worker in
which viser reads its websocket, and to `requestAnimationFrame`; the UI itself is unchanged):

- **box drawn back**: a box dragged on the Annotate image with the mouse, from the browser's
  pointerup until the frame that renders the websocket message redrawing the boxes (the batch
  carrying the scene node `/annotate/boxes`) has finished, i.e. the second animation frame
  that starts after the message; median and worst of the drags, and the message's arrival
  alone (server + network, without the browser's rendering). Goal <= 0.3 s busy.
- **Live map updates/s**: websocket messages carrying the robot's node (`/live/robot`) per
  second with the Live map tab open, the simulated drive asked for 30 updates/s. Goals >= 10
  busy, >= 20 idle.
- **bytes per update** (every websocket byte the page received in the window / updates),
  **UI process CPU per update** (this process's CPU time over the window / updates: the UI
  server's threads, viser's encoder and sender, the gateway relay, and the simulated robot's
  frame pipeline, which runs in the UI process; `hazardnav bench livemap` times the Live map
  update alone), **browser frame time** (median and 95th percentile between animation
  frames; software WebGL here).

Default (under a minute): 2 drags and 2.5 s of Live map per phase, the busy phase from 5 s
into the job's start (torch's import and the model's build are single-threaded CPU work, as
a training step is). `--full`: 12 drags and 15 s per phase, the busy phase once the job's
training steps run.

`ratio` = busy / idle median box-drawn-back time (the named baseline: the same page, idle,
in the same run).
"""

from __future__ import annotations

import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

BOX_NODE = "/annotate/boxes"
ROBOT_NODE = "/live/robot"
LIVE_FPS = 30.0
GOALS = {"drawn_busy_s": 0.3, "live_busy_per_s": 10.0, "live_idle_per_s": 20.0}

# Added to the page before any of its scripts: logs every websocket message (arrival time,
# bytes, which watched node names it carries), every animation frame and every pointerup.
_PAGE_LOG = r"""
(() => {
  const now = () => performance.timeOrigin + performance.now();
  const watch = WATCH;
  const log = { msgs: [], frames: [], ups: [] };
  window.__hnBench = log;
  // viser reads its websocket in a Web Worker, which posts each decoded batch ({messages,
  // buffer: the websocket message}) to the page: log those as they reach the page.
  const NativeWorker = window.Worker;
  window.Worker = class extends NativeWorker {
    constructor(...args) {
      super(...args);
      this.addEventListener("message", (e) => {
        const d = e.data;
        if (!d || !Array.isArray(d.messages)) return;
        const names = new Set(d.messages.map((m) => m && m.name));
        log.msgs.push([now(), watch.map((w) => (names.has(w) ? 1 : 0))]);
      });
    }
  };
  let last = null;
  const frame = (ts) => {
    const t = performance.timeOrigin + ts;
    if (last !== null) log.frames.push([t, t - last]);
    last = t;
    requestAnimationFrame(frame);
  };
  requestAnimationFrame(frame);
  window.addEventListener("pointerup", () => log.ups.push(now()), true);
})();
""".replace("WATCH", f'["{BOX_NODE}", "{ROBOT_NODE}"]')


class BenchError(RuntimeError):
    """The benchmark cannot run here (no Chromium, no Playwright) or a step timed out."""


def _wait(pred: Any, timeout: float, what: str) -> Any:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        v = pred()
        if v:
            return v
        time.sleep(0.02)
    raise BenchError(f"timed out after {timeout:.0f} s waiting for {what}")


def _store(db: Path, n_train: int = 8, n_val: int = 2) -> None:
    """Photos-like 640x480 frames with two boxes each: what Annotate shows and the job trains on."""
    from labeling.store import Store

    rng = np.random.default_rng(0)
    with Store.open(db) as s:
        names = s.classes.names()
        for i in range(n_train + n_val):
            img = rng.integers(0, 255, (60, 80, 3), dtype=np.uint8)
            img = np.ascontiguousarray(np.repeat(np.repeat(img, 8, 0), 8, 1))
            iid = s.images.add(img, split="train" if i < n_train else "val", name=f"f{i}.png")
            for b in range(2):
                x, y = 60 + 250 * b, 80 + 40 * b
                s.boxes.add(iid, names[(i + b) % len(names)], x, y, x + 160, y + 200)


class _Page:
    """One Chromium tab on the UI, with the page log."""

    def __init__(self, ui: Any, browser: Any) -> None:
        self.ui = ui
        before = set(ui.state.clients)
        self.page = browser.new_page()
        self.page.add_init_script(_PAGE_LOG)
        self.received = [0]  # websocket bytes the page received (Playwright's frame events)
        self.page.on("websocket", lambda ws: ws.on(
            "framereceived", lambda payload: self.received.__setitem__(
                0, self.received[0] + len(payload or b""))))
        self.page.goto(ui.url)
        self.page.get_by_role("tab", name="Annotate").wait_for(timeout=120_000)
        new = _wait(lambda: set(ui.state.clients) - before, 60, "the page to connect")
        self.cid = max(new)
        self.cs = ui.state.clients[self.cid]
        _wait(lambda: self.cs.pages.livemap is not None, 120, "the pages to be built")
        _wait(lambda: self._camera() is not None, 60, "the browser's camera")

    def _camera(self) -> Any:
        try:
            client = self.ui.server.get_clients()[self.cid]
            return client if client.camera.update_timestamp > 0 else None
        except (AssertionError, KeyError):
            return None

    def now(self) -> float:
        return float(self.page.evaluate("performance.timeOrigin + performance.now()"))

    def log(self, since: float = 0.0) -> dict:
        """The page log from `since` (page clock, ms) on: small, however long the run."""
        return self.page.evaluate(
            """(t) => { const L = window.__hnBench, k = (r) => r[0] >= t;
                        return {msgs: L.msgs.filter(k), frames: L.frames.filter(k),
                                ups: L.ups.filter((u) => u >= t)}; }""", since)

    def tab(self, name: str) -> None:
        self.page.get_by_role("tab", name=name).click()

    def drag_box(self, a: tuple[float, float], b: tuple[float, float]) -> None:
        from app.ui import scene as sn
        from app.ui.chromium import screen_point

        client = self._camera()
        p0 = screen_point(client, sn.pixel_to_world(sn.ANNOTATE_ORIGIN, 640, 480, *a))
        p1 = screen_point(client, sn.pixel_to_world(sn.ANNOTATE_ORIGIN, 640, 480, *b))
        mouse = self.page.mouse
        mouse.move(*p0)
        mouse.down()
        mouse.move(*p1, steps=5)  # five pointermoves in one call, as a hand drags
        mouse.up()


def _box_edits(tab: _Page, store: Any, n: int) -> list[dict]:
    """Drag n boxes on image 1; per drag: pointerup -> boxes message -> next frame (s)."""
    tab.tab("Annotate")
    ann = tab.cs.pages.annotate
    ann.show_image(1)
    ann.focus(force=True)
    time.sleep(0.4)  # the camera move reaches the browser and is reported back
    out = []
    for k in range(n):
        count = len(store.boxes.of_image(1))
        since = tab.now()
        x, y = 40 + 110 * (k % 5), 300 + 30 * (k // 5 % 4)
        tab.drag_box((x, y), (x + 70, y + 60))
        stored = time.monotonic()
        _wait(lambda n=count: len(store.boxes.of_image(1)) > n, 60, "the dragged box stored")
        stored = time.monotonic() - stored
        log = _wait(lambda t=since: _drawn(tab.log(t)), 60, "the boxes to be drawn back")
        out.append({**log, "stored_after_s": stored})
        time.sleep(0.2)
    return out


def _drawn(log: dict) -> dict | None:
    """The newest drag's pointerup -> its boxes message -> the frame after, from the page log."""
    if not log["ups"]:
        return None
    up = log["ups"][-1]
    msg = next((m for m in log["msgs"] if m[0] >= up and m[1][0]), None)
    if msg is None:
        return None
    # the frame that starts after the message renders it; it is on screen when the next
    # frame starts (requestAnimationFrame stamps frame starts)
    after = [f for f in log["frames"] if f[0] >= msg[0]]
    if len(after) < 2:
        return None
    frame = after[1]
    return {"message_s": (msg[0] - up) / 1e3, "drawn_s": (frame[0] - up) / 1e3}


def _live(tab: _Page, seconds: float) -> dict:
    """The Live map tab open for `seconds`: updates/s, bytes and server CPU per update, frames."""
    tab.tab("Live map")
    time.sleep(0.5)
    t0, c0, b0 = tab.now(), time.process_time(), tab.received[0]
    tab.page.wait_for_timeout(seconds * 1e3)  # (Playwright delivers frame events meanwhile)
    t1, c1, b1 = tab.now(), time.process_time(), tab.received[0]
    log = tab.log(t0)
    msgs = [m for m in log["msgs"] if t0 <= m[0] < t1]
    updates = sum(m[1][1] for m in msgs)
    frames = [f[1] for f in log["frames"] if t0 <= f[0] < t1]
    span = (t1 - t0) / 1e3
    return {"updates_per_s": updates / span,
            "bytes_per_update": (b1 - b0) / max(updates, 1),
            "cpu_ms_per_update": (c1 - c0) * 1e3 / max(updates, 1),
            "frame_ms_median": statistics.median(frames) if frames else float("nan"),
            "frame_ms_p95": float(np.percentile(frames, 95)) if frames else float("nan")}


def _phase(tab: _Page, store: Any, edits: int, seconds: float) -> dict:
    rows = _box_edits(tab, store, edits)
    drawn = [r["drawn_s"] for r in rows]
    return {"drawn_median_s": statistics.median(drawn), "drawn_max_s": max(drawn),
            "message_median_s": statistics.median(r["message_s"] for r in rows),
            "stored_median_s": statistics.median(r["stored_after_s"] for r in rows),
            **_live(tab, seconds)}


def _start_training(store: Any, db: Path) -> tuple[int, Any]:
    """A real fine-tune job and a real worker process (`hazardnav worker`) to run it."""
    from app.cli.serve import WorkerProcess
    from app.jobs.submit import submit_job

    # the default detector users fine-tune (Lite0 Faster R-CNN); no validation passes or
    # anchor fitting, so its training steps start sooner
    job = submit_job(store, "finetune", {"arch": "baseline", "budget_minutes": 30.0,
                                         "batch_size": 2, "val_split": "",
                                         "fit_anchors": False})
    return job, WorkerProcess(db)


def _wait_training(store: Any, job: int, steps: bool) -> None:
    """Until the job's process runs (`steps`: until its training steps run, its progress
    moving; else 5 s into its start, which keeps a core as busy: torch's import and the
    model's build are single-threaded CPU work too)."""

    def running() -> bool:
        row = store.jobs.get(job)
        if row["state"] in ("failed", "done", "cancelled"):
            raise BenchError(f"the fine-tune job ended early ({row['state']}): "
                             f"{row.get('error') or ''}")
        return row["state"] == "running" and (not steps or float(row["progress"] or 0) > 0)

    _wait(running, 240, "the fine-tune job to " + ("start training" if steps else "start"))
    if not steps:
        time.sleep(5.0)


def _launch(tmp: Path) -> tuple[Any, Any]:
    from app.ui.chromium import CHROMIUM, CHROMIUM_ARGS, VIEWPORT

    if not CHROMIUM.is_file():
        raise BenchError(f"bench browser needs Chromium at {CHROMIUM} (make browser, or set "
                         "HAZARDNAV_CHROMIUM)")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        raise BenchError("bench browser needs Playwright (pip install -e '.[test]')") from None
    pw = sync_playwright().start()
    ctx = pw.chromium.launch_persistent_context(str(tmp / "profile"), executable_path=str(CHROMIUM),
                                                args=CHROMIUM_ARGS, headless=True,
                                                viewport=VIEWPORT)
    return pw, ctx


def run(full: bool = False) -> dict:
    from app.ui.server import HazardnavUI, UiOptions

    edits, seconds = (12, 15.0) if full else (2, 2.5)
    started = time.monotonic()
    tmp = Path(tempfile.mkdtemp(prefix="bench-browser-"))
    db = tmp / "ui.db"
    _store(db)
    ui = HazardnavUI(db, UiOptions(port=8700 + os.getpid() % 200, live_fps=LIVE_FPS,
                                   ask_name=False))
    pw, ctx = _launch(tmp)
    worker = None
    try:
        store = ui.state.store
        # busy first: the job's start (torch, the model) overlaps the page's first load
        job, worker = _start_training(store, db)
        tab = _Page(ui, ctx)
        marks = {"page": time.monotonic() - started}
        _wait_training(store, job, steps=full)
        marks["training"] = time.monotonic() - started
        busy = _phase(tab, store, edits, seconds)
        marks["busy"] = time.monotonic() - started
        store.jobs.cancel(job)  # the worker ends the job's process
        _wait(lambda: store.jobs.get(job)["state"] == "cancelled", 60, "the job cancelled")
        time.sleep(1.0)  # the cores quiet again
        idle = _phase(tab, store, edits, seconds)
        marks["idle"] = time.monotonic() - started
    finally:
        if worker is not None:
            worker.stop()
        ctx.close()
        pw.stop()
        ui.stop()
    rows = [("box drawn back, median (s)", "drawn_median_s", ".3f"),
            ("box drawn back, worst (s)", "drawn_max_s", ".3f"),
            ("  boxes message arrived (s)", "message_median_s", ".3f"),
            ("  box stored, seen by the bench (s)", "stored_median_s", ".3f"),
            ("Live map updates/s", "updates_per_s", ".1f"),
            ("  bytes per update", "bytes_per_update", ".0f"),
            ("  UI process CPU per update (ms)", "cpu_ms_per_update", ".2f"),
            ("browser frame time, median (ms)", "frame_ms_median", ".1f"),
            ("browser frame time, p95 (ms)", "frame_ms_p95", ".1f")]
    busy_is = "training" if full else "starting and training"
    print(f"UI in Chromium, {edits} dragged boxes and {seconds:g} s of Live map per phase "
          f"(asked {LIVE_FPS:g} updates/s); busy = a fine-tune job {busy_is} "
          f"({os.cpu_count()} cores)")
    print(f"{'':<38}{'idle':>10}{'busy':>10}")
    for label, key, fmt in rows:
        print(f"{label:<38}{format(idle[key], fmt):>10}{format(busy[key], fmt):>10}")
    met = {"drawn_busy": busy["drawn_median_s"] <= GOALS["drawn_busy_s"],
           "live_busy": busy["updates_per_s"] >= GOALS["live_busy_per_s"],
           "live_idle": idle["updates_per_s"] >= GOALS["live_idle_per_s"]}
    print("goals: box drawn back <= 0.3 s busy: " + ("met" if met["drawn_busy"] else "NOT met")
          + "; Live map >= 10/s busy: " + ("met" if met["live_busy"] else "NOT met")
          + "; >= 20/s idle: " + ("met" if met["live_idle"] else "NOT met"))
    return {"bench": "browser", "idle": idle, "busy": busy, "goals_met": met,
            "wall_s": time.monotonic() - started, "marks_s": marks,
            "baseline": "idle", "ratio": busy["drawn_median_s"] / idle["drawn_median_s"]}
