"""Jobs page in a real browser: a job started from the form runs on a real worker process,
its progress bar is seen moving in the page, it reaches done, and cancel/retry work; number
fields keep what is typed (0.05 stays 0.05), and a value the kind's schema refuses is a
notification naming the field and its range, with nothing queued."""

from __future__ import annotations

import time

import numpy as np
import pytest

import app.cli.main  # noqa: F401 - first: app.cli.serve alone hits an import cycle via ros.py
from app.cli.serve import WorkerProcess
from tests.browser import RunningUI, open_browser, screenshot, wait_until

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def ui(tmp_path_factory):
    from labeling.store import Store

    db = tmp_path_factory.mktemp("ui_jobs") / "ui.db"
    s = Store.open(db)
    rng = np.random.default_rng(0)
    for _ in range(8):
        s.images.add(rng.integers(0, 255, (120, 160, 3), dtype=np.uint8), split="val",
                    source="synthetic")
    s.close()
    r = RunningUI(db, live=False, refresh_s=0.2)
    worker = WorkerProcess(db, ["--poll", "0.2"])
    yield r
    worker.stop()
    r.stop()


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    yield from open_browser(tmp_path_factory)


def _progress_values(page) -> list[float]:
    return page.locator("[role=progressbar]").evaluate_all(
        "els => els.filter(e => e.offsetParent !== null)"
        ".map(e => parseFloat(e.getAttribute('aria-valuenow') || '0'))"
    )


def test_job_from_form_runs_with_visible_progress(ui, browser):
    page, cid, cs = ui.connect(browser, name="carol")
    page.get_by_role("tab", name="Jobs").click()
    jobs = cs.pages.jobs
    jobs.gui.kind.value = "sleep"
    wait_until(lambda: jobs.gui.folders["sleep"].visible, what="sleep form shown")
    jobs.gui.forms["sleep"]["steps"].value = 25
    jobs.gui.forms["sleep"]["step_s"].value = 0.12
    store = ui.ui.state.store
    n_before = len(store.jobs.find())
    page.get_by_role("button", name="Start job").click()
    job = wait_until(lambda: len(store.jobs.find()) > n_before and store.jobs.find()[0], what="job queued")
    assert job["kind"] == "sleep" and job["params"]["steps"] == 25
    seen: set[float] = set()
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        vals = _progress_values(page)
        if vals:
            seen.add(vals[0])
        if store.jobs.get(job["id"])["state"] == "done":
            break
        page.wait_for_timeout(150)
    assert store.jobs.get(job["id"])["state"] == "done"
    wait_until(lambda: _progress_values(page) and _progress_values(page)[0] == 100.0,
               what="bar at 100%")
    partial = {v for v in seen if 0.0 < v < 100.0}
    assert len(partial) >= 2, f"progress never seen moving in the browser: {sorted(seen)}"
    page.get_by_text("done").first.wait_for(timeout=10_000)
    screenshot(page, "jobs")


def test_cancel_and_retry_from_the_page(ui, browser):
    page, cid, cs = ui.connect(browser, name="carol")
    page.get_by_role("tab", name="Jobs").click()
    store = ui.ui.state.store
    jid = store.jobs.enqueue("sleep", {"steps": 200, "step_s": 0.05})
    wait_until(lambda: store.jobs.get(jid)["state"] == "running", what="long job running")
    jobs = cs.pages.jobs
    wait_until(lambda: jobs.gui.rows[0].job_id == jid, what="row shows the job")
    page.get_by_role("button", name="Cancel").first.click()
    wait_until(lambda: store.jobs.get(jid)["state"] == "cancelled", what="job cancelled")
    page.get_by_role("button", name="Retry").first.click()
    wait_until(lambda: store.jobs.get(jid)["state"] in ("queued", "running"), what="job retried")
    store.jobs.cancel(jid)


def test_a_bad_form_value_becomes_a_notification_not_a_crash(ui, browser):
    page, cid, cs = ui.connect(browser, name="carol")
    page.get_by_role("tab", name="Jobs").click()
    jobs = cs.pages.jobs
    store = ui.ui.state.store
    n = len(store.jobs.find(limit=1000))
    jobs.gui.extra.value = "{not json"
    page.get_by_role("button", name="Start job").click()
    page.get_by_text("extra params are not JSON").first.wait_for(timeout=20_000)
    assert len(store.jobs.find(limit=1000)) == n  # nothing queued
    jobs.gui.extra.value = ""


def _input(page, handle):
    """The <input> of a viser GUI handle (viser gives it the handle's uuid as its id)."""
    return page.locator(f"[id='{handle._impl.uuid}']")


def _show_form(page, jobs, kind: str) -> None:
    jobs.gui.kind.value = kind
    wait_until(lambda: jobs.gui.folders[kind].visible, what=f"{kind} form shown")
    _input(page, next(iter(jobs.gui.forms[kind].values()))).first.wait_for(timeout=20_000)


def test_number_fields_keep_the_decimals_their_meaning_needs(ui, browser):
    """A score threshold typed as 0.05 used to become 0 (one decimal, from the 0.5 default)."""
    page, cid, cs = ui.connect(browser, name="carol")
    page.get_by_role("tab", name="Jobs").click()
    jobs = cs.pages.jobs
    _show_form(page, jobs, "detect")
    thr = jobs.gui.forms["detect"]["score_thresh"]
    box = _input(page, thr)
    box.fill("0.05")
    box.press("Tab")
    wait_until(lambda: thr.value == 0.05, what=f"score_thresh 0.05 (is {thr.value})")
    assert box.input_value() == "0.05"
    _show_form(page, jobs, "finetune")
    budget = jobs.gui.forms["finetune"]["budget_minutes"]
    box = _input(page, budget)
    box.fill("2.5")
    box.press("Tab")
    wait_until(lambda: budget.value == 2.5, what=f"budget 2.5 (is {budget.value})")
    assert (budget.step, budget.min) == (0.5, 0.5)
    epochs = jobs.gui.forms["finetune"]["epochs"]
    assert (epochs.step, epochs.min, epochs.max) == (1, 1, 1000)


def test_a_refused_value_is_a_notification_naming_the_field_and_nothing_is_queued(ui, browser):
    page, cid, cs = ui.connect(browser, name="carol")
    page.get_by_role("tab", name="Jobs").click()
    jobs = cs.pages.jobs
    store = ui.ui.state.store
    n = len(store.jobs.find(limit=1000))
    _show_form(page, jobs, "finetune")
    jobs.gui.extra.value = '{"epochs": -3}'
    page.get_by_role("button", name="Start job").click()
    page.get_by_text("Job not queued").first.wait_for(timeout=20_000)
    page.get_by_text("finetune: field 'epochs' must be an integer in [1, 1000], got -3"
                     ).first.wait_for(timeout=20_000)
    jobs.gui.extra.value = '{"lr": 0}'
    page.get_by_role("button", name="Start job").click()
    page.get_by_text("finetune: field 'lr' must be a finite number in (0, 10], got 0"
                     ).first.wait_for(timeout=20_000)
    jobs.gui.extra.value = '{"epoch": 3}'
    page.get_by_role("button", name="Start job").click()
    page.get_by_text("finetune: unknown field 'epoch'").first.wait_for(timeout=20_000)
    assert len(store.jobs.find(limit=1000)) == n  # nothing queued
    jobs.gui.extra.value = ""
    screenshot(page, "jobs_refused")


def test_an_export_from_the_ui_writes_only_under_the_store_folder(ui, browser, tmp_path):
    """[safe]: the Jobs page refuses an export into a folder the server was not given (the
    operator sees why) and queues one under the store's folder."""
    page, cid, cs = ui.connect(browser, name="carol")  # the name this browser remembers
    page.get_by_role("tab", name="Jobs").click()
    jobs = cs.pages.jobs
    store = ui.ui.state.store
    n = len(store.jobs.find(limit=1000))
    _show_form(page, jobs, "export")
    form = jobs.gui.forms["export"]
    form["format"].value = "coco"
    outside = tmp_path / "not-the-store"
    form["out_dir"].value = str(outside)
    page.get_by_role("button", name="Start job").click()
    page.get_by_text("outside the folders this server may write into").first.wait_for(
        timeout=20_000)
    assert len(store.jobs.find(limit=1000)) == n and not outside.exists()
    inside = ui.ui.state.write_roots[0] / "exports" / "coco"
    form["out_dir"].value = str(inside)
    page.get_by_role("button", name="Start job").click()
    wait_until(lambda: len(store.jobs.find(limit=1000)) == n + 1, what="export queued")
    job = store.jobs.find(limit=1)[0]
    assert job["kind"] == "export" and job["params"]["out_dir"] == str(inside)


def _tiny_detector(store) -> int:
    """A real (randomly initialised) context detector checkpoint registered in the store."""
    from pathlib import Path

    import torch

    from inference.detection.builders import build_detector
    from inference.detection.checkpoint import save_checkpoint

    torch.set_num_threads(1)
    names = store.classes.names()
    config = {"arch": "context", "backbone": "mobilenet_v3", "num_classes": len(names) + 1,
              "min_size": 160, "max_size": 200, "box_score_thresh": 0.0}
    path = save_checkpoint(Path(store.media_dir) / "models" / "tiny.pt", build_detector(**config),
                           classes=names, config=config)
    return store.models.add("detector", "context", "mobilenet_v3", names, str(path), name="tiny")


def test_detect_job_from_the_form_and_its_run_opens_in_review(ui, browser):
    page, cid, cs = ui.connect(browser, name="carol")
    page.get_by_role("tab", name="Jobs").click()
    store = ui.ui.state.store
    mid = _tiny_detector(store)
    jobs = cs.pages.jobs
    jobs.gui.kind.value = "detect"
    wait_until(lambda: jobs.gui.folders["detect"].visible, what="detect form shown")
    jobs.gui.forms["detect"]["model"].value = mid
    jobs.gui.forms["detect"]["score_thresh"].value = 0.0
    jobs.gui.extra.value = '{"batch_size": 1, "threads": 1}'
    page.get_by_role("button", name="Start job").click()
    job = wait_until(lambda: store.jobs.find()[0]["kind"] == "detect" and store.jobs.find()[0],
                     what="detect job queued")
    done = wait_until(lambda: store.jobs.get(job["id"])["state"] in ("done", "failed") and
                      store.jobs.get(job["id"]), timeout=150, what="detect job finished")
    assert done["state"] == "done", done.get("error")
    seen = jobs.seen_progress.get(job["id"], [])
    assert any(0.0 < p < 1.0 for p in seen), f"progress never moved: {seen}"
    run_id = done["result"]["run_id"]
    wait_until(lambda: jobs.gui.rows[0].job_id == job["id"] and jobs.gui.rows[0].shown[1] == "done",
               what="row shows done")
    page.get_by_role("button", name="Result").first.click()
    wait_until(lambda: cs.pages.review.rv.run_id == run_id, what="run opened in Review")
    jobs.gui.extra.value = ""
