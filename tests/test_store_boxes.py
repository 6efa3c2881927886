"""Boxes and stixels: validation, optimistic concurrency between two clients, class edits."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from labeling.errors import NotFound, ValidationError, VersionConflict
from labeling.store import Store


@pytest.fixture
def two_clients(tmp_path: Path):
    a = Store.open(tmp_path / "shared.db")
    b = Store.open(tmp_path / "shared.db")
    yield a, b
    a.close()
    b.close()


def _img(store: Store, w: int = 100, h: int = 80, seed: int = 0) -> int:
    return store.images.add(np.random.default_rng(seed).integers(0, 255, (h, w, 3), np.uint8))


@pytest.mark.parametrize(
    ("args", "kwargs", "needle"),
    [
        (("person", 10, 10, 5, 20), {}, "x1=10 must be < x2=5"),
        (("person", 10, 30, 20, 30), {}, "y1=30 must be < y2=30"),
        (("person", -5, 10, 20, 20), {}, "outside the 100x80 image"),
        (("person", 10, 10, 20, 81), {}, "outside the 100x80 image"),
        (("person", 10, 10, float("nan"), 20), {}, "finite"),
        (("sofa", 10, 10, 20, 20), {}, "'sofa'"),
        (("person", 10, 10, 20, 20), {"occlusion": "partial"}, "'partial'"),
        (("person", 10, 10, 20, 20), {"review": "maybe"}, "'maybe'"),
        (("person", 10, 10, 20, 20), {"source": "robot"}, "'robot'"),
        (("person", 10, 10, 20, 20), {"occlusion_fraction": 1.5}, "occlusion_fraction"),
    ],
)
def test_box_validation_names_the_value(store: Store, args, kwargs, needle) -> None:
    i = _img(store)
    with pytest.raises(ValidationError) as e:
        store.boxes.add(i, *args, **kwargs)
    assert needle in str(e.value)
    assert store.boxes.of_image(i) == []


def test_box_fields_and_edges(store: Store) -> None:
    i = _img(store)
    b = store.boxes.add(i, "glass_door", 0, 0, 100, 80, occlusion="high",
                      occlusion_fraction=0.7, author="ann")
    row = store.boxes.get(b)
    assert row["class_name"] == "glass_door" and row["version"] == 1
    assert (row["x1"], row["y1"], row["x2"], row["y2"]) == (0, 0, 100, 80)
    assert (row["occlusion"], row["occlusion_fraction"], row["author"]) == ("high", 0.7, "ann")
    # Float round-off just past the edge is clamped, not refused.
    b2 = store.boxes.add(i, "person", 10, 10, 100.001, 50)
    assert store.boxes.get(b2)["x2"] == 100.0
    with pytest.raises(NotFound):
        store.boxes.add(999, "person", 1, 1, 2, 2)
    m = store.boxes.add(i, "person", 1, 1, 5, 5, source="model:3", score=0.4)
    assert [x["id"] for x in store.boxes.of_image(i, source="model")] == [m]
    assert [x["id"] for x in store.boxes.of_image(i, source="human")] == [b, b2]


def test_update_bumps_version_and_validates(store: Store) -> None:
    i = _img(store)
    b = store.boxes.add(i, "person", 10, 10, 20, 20)
    row = store.boxes.update(b, 1, x2=30, class_name="furniture", review="corrected")
    assert (row["version"], row["x2"], row["class_name"], row["review"]) == (
        2, 30, "furniture", "corrected")
    with pytest.raises(ValidationError, match="outside"):
        store.boxes.update(b, 2, x2=300)
    with pytest.raises(ValidationError, match="colour"):
        store.boxes.update(b, 2, colour="red")
    assert store.boxes.get(b)["version"] == 2  # failed updates change nothing
    with pytest.raises(NotFound):
        store.boxes.update(12345, 1, x1=0)


def test_version_conflict_between_two_clients(two_clients) -> None:
    a, b = two_clients
    i = _img(a)
    box = a.boxes.add(i, "person", 10, 10, 20, 20)
    v = b.boxes.get(box)["version"]
    a.boxes.update(box, v, x1=12)  # client A saves first
    with pytest.raises(VersionConflict) as e:
        b.boxes.update(box, v, x1=15)  # client B still holds version 1
    assert "version 2" in str(e.value)
    assert a.boxes.get(box)["x1"] == 12
    with pytest.raises(VersionConflict):
        b.boxes.delete(box, v)
    b.boxes.delete(box, 2)
    assert a.boxes.of_image(i) == []
    with pytest.raises(NotFound):
        a.boxes.update(box, 2, x1=1)


def test_rename_and_merge_classes(store: Store) -> None:
    i = _img(store)
    b1 = store.boxes.add(i, "person", 1, 1, 5, 5)
    b2 = store.boxes.add(i, "furniture", 1, 1, 6, 6)
    assert store.classes.rename("person", "pedestrian") == 1
    assert store.boxes.get(b1)["class_name"] == "pedestrian"
    assert store.boxes.get(b1)["version"] == 2
    with pytest.raises(ValidationError, match="merge"):
        store.classes.rename("pedestrian", "furniture")
    assert store.classes.merge("pedestrian", "furniture") == 1
    assert "pedestrian" not in store.classes.names()
    assert {store.boxes.get(b)["class_name"] for b in (b1, b2)} == {"furniture"}
    assert store.info()["boxes_per_class"]["furniture"] == 2
    with pytest.raises(ValidationError, match="still has"):
        store.classes.delete("furniture")
    store.classes.add("unused")
    store.classes.delete("unused")
    assert "unused" not in store.classes.names()


def test_add_class_validation(store: Store) -> None:
    cid = store.classes.add("trolley", hotkey="9")
    assert store.classes.all()[-1] == {"id": cid, "name": "trolley",
                                   "colour": store.classes.all()[-1]["colour"], "hotkey": "9"}
    with pytest.raises(ValidationError, match="already exists"):
        store.classes.add("trolley")
    with pytest.raises(ValidationError, match="colour"):
        store.classes.add("cart", colour="blue")
    with pytest.raises(ValidationError):
        store.classes.add("  ")


def test_bulk_review(store: Store) -> None:
    i = _img(store)
    ids = [store.boxes.add(i, "person", 1, 1, 5 + k, 5, source="model:1", score=0.5)
           for k in range(3)]
    assert store.images.count(needs_review=True) == 1
    assert store.boxes.set_review(ids, "rejected") == 3
    assert store.images.count(needs_review=True) == 0
    assert {b["version"] for b in store.boxes.of_image(i)} == {2}


def test_stixels_set_get_and_versions(store: Store) -> None:
    i = _img(store, w=100, h=80)
    store.stixels.replace(i, [None, 40, 79, 10, None])
    assert store.stixels.of_image(i) == [None, 40, 79, 10, None]
    assert store.stixels.of_image(i, source="model:2") is None
    rows = store.stixels.stripes(i)
    assert [r["version"] for r in rows] == [1] * 5 and rows[0]["stripe_width"] == 20
    store.stixels.replace(i, [None, 41, 79, 10, None])  # only stripe 1 changed
    assert [r["version"] for r in store.stixels.stripes(i)] == [1, 2, 1, 1, 1]
    assert store.stixels.set_stripe(i, 0, 50, expected_version=1) == 2
    with pytest.raises(VersionConflict, match="version 2"):
        store.stixels.set_stripe(i, 0, 55, expected_version=1)
    assert store.stixels.of_image(i)[0] == 50
    store.stixels.replace(i, [1, 2], source="model:2")
    assert store.stixels.of_image(i, source="model:2") == [1, 2]
    assert store.stixels.image_ids(source="model:2") == [i]


@pytest.mark.parametrize(("rows", "needle"), [
    ([80], "outside 0..79"), ([-1], "outside"), ([1.5], "outside"), (["x"], "integer"),
    ([None] * 6, "at most 5"), ([], "at most 5"),
])
def test_stixel_validation(store: Store, rows, needle) -> None:
    i = _img(store, w=100, h=80)
    with pytest.raises(ValidationError, match=needle):
        store.stixels.replace(i, rows)
    assert store.stixels.of_image(i) is None


def test_concurrent_threads_share_one_store(store: Store) -> None:
    from concurrent.futures import ThreadPoolExecutor

    i = _img(store)

    def work(k: int) -> int:
        b = store.boxes.add(i, "person", 1, 1, 2 + k % 50, 3)
        store.boxes.update(b, 1, review="accepted")
        return len(store.boxes.of_image(i))

    with ThreadPoolExecutor(8) as ex:
        list(ex.map(work, range(200)))
    assert len(store.boxes.of_image(i)) == 200
    assert {b["version"] for b in store.boxes.of_image(i)} == {2}


def test_accepted_suggestions_are_labels_for_training_and_export(store: Store) -> None:
    """A model box an operator accepted or corrected (Annotate's Suggest, Review) is a label:
    the training loader and the export keep it; unreviewed or rejected model boxes are not."""
    iid = _img(store)
    human = store.boxes.add(iid, "person", 1, 1, 10, 10)
    kept = {human}
    for review in ("accepted", "corrected", "unreviewed", "rejected"):
        bid = store.boxes.add(iid, "person", 20, 20, 30, 30, source="model:1", score=0.8,
                              review=review)
        if review in ("accepted", "corrected"):
            kept.add(bid)
    assert {b["id"] for b in store.boxes.for_images([iid], source="labelled")[iid]} == kept
    recs = store.export_records()
    assert len(recs.images[0].boxes) == 3
    assert sorted(b.source for b in recs.images[0].boxes) == ["human", "model:1", "model:1"]
    assert len(store.export_records(human_only=False).images[0].boxes) == 5
