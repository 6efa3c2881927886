"""Pre-annotation with a tiny (untrained, seconds to build) detector on a tiny store: the job
kind through the real worker and `hazardnav pre-annotate` both store the model's suggestions as
a pre-annotate run of that model, with progress, and write no box; ranking then reads the run."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from app.jobs.worker import Worker

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _tiny_active_detector(store) -> int:
    """A random-init Faster R-CNN at 64 px over the store's classes, registered and active."""
    from inference.detection.builders import build_detector
    from inference.detection.checkpoint import save_checkpoint

    names = store.classes.names()
    cfg = {"arch": "baseline", "backbone": "mobilenet_v3", "num_classes": len(names) + 1,
           "min_size": 64, "max_size": 96, "representation_size": 32,
           "rpn_pre_nms_top_n_test": 20, "rpn_post_nms_top_n_test": 20}
    path = save_checkpoint(Path(store.media_dir) / "models" / "tiny.pt", build_detector(**cfg),
                           classes=names, config=cfg)
    model = store.models.add("detector", "baseline", "mobilenet_v3", names, str(path),
                             name="tiny", config=cfg)
    store.models.activate(model)
    return model


def _images(store, n: int = 3, split: str = "train") -> list[int]:
    rng = np.random.default_rng(0)
    return [store.images.add(rng.integers(0, 255, (48, 64, 3), dtype=np.uint8), split=split,
                             source="synthetic") for _ in range(n)]


def test_pre_annotate_job_stores_suggestions_not_boxes(store) -> None:
    model = _tiny_active_detector(store)
    ids = _images(store, 3)
    _images(store, 1, split="val")
    n_boxes = store.core.scalar("SELECT COUNT(*) FROM boxes")
    job_id = store.jobs.enqueue("pre-annotate", {"split": "train", "score_min": 0.0,
                                                 "batch_size": 2, "threads": 1}, max_attempts=1)
    worker = Worker(store.path, lease_s=60)
    try:
        assert worker.run_one() == job_id
    finally:
        worker.close()
    job = store.jobs.get(job_id)
    assert job["state"] == "done", (job.get("error"), (job.get("log") or "")[-2000:])
    assert job["progress"] == pytest.approx(1.0) and "pre-annotated 3/3 images" in job["message"]
    result = job["result"]
    run = store.runs.get(result["run_id"])
    assert run["kind"] == "pre-annotate" and run["name"] == "pre-annotate"
    assert run["model_id"] == model and run["state"] == "done" and run["job_id"] == job_id
    rows = store.detections.of_run(run["id"])
    assert len(rows) == result["suggestions"] > 0
    assert {r["image_id"] for r in rows} <= set(ids)  # the train split only
    assert store.core.scalar("SELECT COUNT(*) FROM boxes") == n_boxes  # nothing became a box
    # the run is what "label what matters next" ranks by
    from labeling.ranking import latest_suggestion_run

    assert latest_suggestion_run(store) == run["id"]
    assert store.images.next(order="useful", split="train")["id"] in ids


def test_pre_annotate_cli(store, capsys) -> None:
    from app.cli.main import main

    _tiny_active_detector(store)
    ids = _images(store, 3)
    db = ["--db", str(store.path)]
    assert main([*db, "pre-annotate", "--images", str(ids[0]), "--images", str(ids[2]),
                 "--score-min", "0", "--threads", "1"]) == 0
    out = capsys.readouterr()
    assert "suggestions on 2 images" in out.out and "nothing written as boxes" in out.out
    assert "pre-annotate" in out.err  # the progress bar
    (run,) = store.runs.find(kind="pre-annotate")
    assert {r["image_id"] for r in store.detections.of_run(run["id"])} <= {ids[0], ids[2]}
    assert run["params"]["score_min"] == 0.0 and run["params"]["image_ids"] == [ids[0], ids[2]]
    assert store.core.scalar("SELECT COUNT(*) FROM boxes") == 0
    # a high threshold keeps fewer; no active model is a one-line error
    assert main([*db, "pre-annotate", "--split", "train", "--score-min", "0.99"]) == 0
    store.models.deactivate("detector")
    capsys.readouterr()
    assert main([*db, "pre-annotate", "--split", "train"]) == 1
    assert "no active detector" in capsys.readouterr().err
    assert main([*db, "pre-annotate", "--score-min", "2"]) == 2  # click refuses the range


def test_pre_annotate_is_on_the_jobs_page_from_its_schema() -> None:
    from app.jobs.schema import JobParamError
    from app.jobs.submit import validate_params
    from app.ui.jobs_page import available_kinds, kind_schema

    assert "pre-annotate" in available_kinds()
    form = [f.name for f in kind_schema("pre-annotate").form_fields()]
    assert form == ["model", "split", "score_min"]
    assert validate_params("pre-annotate", {"split": "train", "score_min": 0.5}) == {
        "split": "train", "score_min": 0.5}
    with pytest.raises(JobParamError, match="score_min"):
        validate_params("pre-annotate", {"score_min": 1.5})
    assert not kind_schema("pre-annotate").background  # not a training kind
