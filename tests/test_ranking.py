"""Label what matters next: labeling/ranking.py's usefulness score on a real store, and
`store.images.next/prev(order="useful")` stepping through it."""

from __future__ import annotations

import numpy as np
import pytest

from labeling.errors import ValidationError
from labeling.ranking import latest_suggestion_run, rank_images


def _det(c, x1, y1, x2, y2, score):
    return {"class_name": c, "x1": x1, "y1": y1, "x2": x2, "y2": y2, "score": score}


@pytest.fixture
def ranked_store(store):
    """Four images: 1 agrees with its label confidently, 2 is unlabelled with two suggestions,
    3 has a label the model misses (no suggestion), 4 agrees but unsure (0.55)."""
    n = store.classes.names()
    ids = [store.images.add(np.full((60, 80, 3), 10 * k, np.uint8), split="train",
                            source="synthetic") for k in range(4)]
    store.boxes.add(ids[0], n[0], 10, 10, 40, 40)
    store.boxes.add(ids[2], n[1], 5, 5, 30, 30)
    store.boxes.add(ids[3], n[0], 10, 10, 40, 40)
    model = store.models.add("detector", "context", "mobilenet_v3", n, None)
    store.models.activate(model)
    run = store.runs.add(model, "pre-annotate", name="pre-annotate")
    store.detections.add(run, ids[0], [_det(n[0], 11, 10, 40, 41, 0.95)])
    store.detections.add(run, ids[1], [_det(n[0], 1, 1, 20, 20, 0.8),
                                       _det(n[2], 40, 30, 70, 55, 0.3)])
    store.detections.add(run, ids[3], [_det(n[0], 10, 10, 40, 40, 0.55)])
    store.runs.finish(run)
    return store, ids, run


def test_usefulness_numbers_and_order(ranked_store):
    store, ids, run = ranked_store
    ranks = rank_images(store, run, image_ids=ids)
    assert [r.image_id for r in ranks] == [ids[1], ids[2], ids[3], ids[0]]
    by = {r.image_id: r for r in ranks}
    assert by[ids[1]].usefulness == pytest.approx(0.2 + 2)  # unsure 0.2 + 2 unlabelled objects
    assert by[ids[1]].unmatched_suggestions == 2 and by[ids[1]].unmatched_labels == 0
    assert by[ids[2]].usefulness == pytest.approx(1.0 + 1)  # nothing found, one missed label
    assert by[ids[2]].max_score is None and by[ids[2]].unmatched_labels == 1
    assert by[ids[3]].usefulness == pytest.approx(0.45)
    assert by[ids[0]].usefulness == pytest.approx(0.05)
    # default candidates: only the images the run has suggestions on; limit keeps the head
    assert [r.image_id for r in rank_images(store, run)] == [ids[1], ids[3], ids[0]]
    assert [r.image_id for r in rank_images(store, run, image_ids=ids, limit=2)] == ids[1:3]
    # a wrong class does not match: image 1's suggestion of another class is a disagreement
    assert rank_images(store, run, score_min=0.5, image_ids=[ids[1]])[0].suggestions == 1


def test_labelling_an_image_lowers_its_rank(ranked_store):
    store, ids, run = ranked_store
    n = store.classes.names()
    store.boxes.add(ids[1], n[0], 1, 1, 20, 20)
    store.boxes.add(ids[1], n[2], 40, 30, 70, 55)
    r = {x.image_id: x for x in rank_images(store, run, image_ids=ids)}[ids[1]]
    assert r.unmatched_suggestions == 0 and r.usefulness == pytest.approx(0.2)
    # a pending model box is not a label; an accepted one is
    store.boxes.add(ids[2], n[1], 50, 30, 70, 50, source="model:1")
    assert {x.image_id: x for x in rank_images(store, run, image_ids=ids)}[ids[2]] \
        .unmatched_labels == 1


def test_latest_suggestion_run(ranked_store):
    store, _ids, run = ranked_store
    assert latest_suggestion_run(store) == run
    model = store.models.active("detector")["id"]
    running = store.runs.add(model, "pre-annotate")  # not finished: not used
    assert latest_suggestion_run(store) == run
    store.runs.finish(running)
    assert latest_suggestion_run(store, model) == running
    store.models.deactivate("detector")
    assert latest_suggestion_run(store) is None


def test_next_and_prev_by_usefulness(ranked_store):
    store, ids, run = ranked_store
    first = store.images.next(order="useful")
    assert first["id"] == ids[1]
    seen = [first["id"]]
    while (nxt := store.images.next(seen[-1], order="useful", skip=seen)) is not None:
        seen.append(nxt["id"])
    assert seen == [ids[1], ids[2], ids[3], ids[0]]
    assert store.images.prev(ids[3], order="useful", run_id=run)["id"] == ids[2]
    assert store.images.prev(ids[1], order="useful") is None
    assert store.images.prev(order="useful")["id"] == ids[0]
    # filters still apply; id order stays the default
    assert store.images.next(order="useful", unlabeled=True)["id"] == ids[1]
    assert store.images.next(order="useful", unlabeled=False)["id"] == ids[2]
    assert store.images.next()["id"] == ids[0]
    with pytest.raises(ValidationError, match="unknown image order"):
        store.images.next(order="random")
    with pytest.raises(ValidationError, match="unknown image filter"):
        store.images.next(order="useful", colour="red")
    store.models.deactivate("detector")
    with pytest.raises(ValidationError, match="pre-annotate"):
        store.images.next(order="useful")
    assert store.images.next(order="useful", run_id=run)["id"] == ids[1]
