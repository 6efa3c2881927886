"""The Annotate editing state machine (app/annotate/editor.py) on a real SQLite store, without
a browser: select, two-click and drag boxes, corner resize, move, delete, class, undo/redo,
a second editor's stale edit refused, and sync with others' edits."""

from __future__ import annotations

import numpy as np
import pytest

from app.annotate.editor import MIN_BOX_PX, STRIPE, Dirty, Editor


@pytest.fixture
def seeded(store):
    """Two 640x480 images; image 1 has a seed box (20, 30, 120, 140) of the first class."""
    for i in range(2):
        store.images.add(np.full((480, 640, 3), 80 + 40 * i, np.uint8), split="train",
                        source="synthetic", name=f"f{i}.png")
    names = store.classes.names()
    seed = store.boxes.add(1, names[0], 20, 30, 120, 140, author="seed", occlusion="medium")
    return store, names, seed


def editor(store, author: str = "alice") -> Editor:
    ed = Editor(store, author=author)
    ed.open(1)
    return ed


def test_open_loads_the_image_and_its_boxes(seeded):
    store, names, seed = seeded
    ed = Editor(store, author="alice")
    up = ed.step(+1)
    assert up.dirty & Dirty.IMAGE
    assert (ed.image_id, ed.width, ed.height) == (1, 640, 480)
    assert [b["id"] for b in ed.boxes] == [seed]
    assert ed.step(+1).dirty & Dirty.IMAGE and ed.image_id == 2
    up = ed.step(+1)
    assert up.notice and up.notice[0] == "No more images" and ed.image_id == 2
    assert ed.step(-1).dirty & Dirty.IMAGE and ed.image_id == 1


def test_select_by_click_and_the_class_follows(seeded):
    store, names, seed = seeded
    ed = editor(store)
    ed.set_class(names[2])
    ed.set_tool("Select")
    up = ed.click(60, 80)
    assert up.dirty & Dirty.SELECTION and ed.selected == seed
    assert ed.draw_class == names[0]
    ed.click(400, 400)
    assert ed.selected is None


def test_two_clicks_make_a_box_of_the_draw_class(seeded):
    store, names, _ = seeded
    ed = editor(store)
    ed.set_class(names[1])
    up = ed.click(200, 150)
    assert ed.first_corner == (200.0, 150.0) and ed.pending() is not None
    assert up.dirty == Dirty.PENDING
    up = ed.click(330, 260)
    b = up.box
    assert b is not None and ed.first_corner is None and ed.pending() is None
    row = store.boxes.get(b["id"])
    assert (row["x1"], row["y1"], row["x2"], row["y2"]) == (200, 150, 330, 260)
    assert row["class_name"] == names[1] and row["author"] == "alice"
    assert ed.selected == b["id"]


def test_drag_makes_a_box_and_a_tiny_one_is_refused(seeded):
    store, _, _ = seeded
    ed = editor(store)
    ed.drag_start(560, 420)
    ed.drag_move(500, 350)
    assert ed.pending() == (500, 350, 560, 420)
    up = ed.drag_end(420, 300)
    assert (up.box["x1"], up.box["y1"], up.box["x2"], up.box["y2"]) == (420, 300, 560, 420)
    n = len(store.boxes.of_image(1))
    ed.drag_start(10, 10)
    up = ed.drag_end(10 + MIN_BOX_PX / 2, 12)
    assert up.notice and up.notice[0] == "Box too small" and len(store.boxes.of_image(1)) == n


def test_drag_past_the_edge_is_clipped_to_the_image(seeded):
    store, _, _ = seeded
    ed = editor(store)
    ed.drag_start(600, 400)
    up = ed.drag_end(700, 900)
    assert (up.box["x2"], up.box["y2"]) == (640, 480)


def test_corner_drag_resizes_and_move_keeps_the_size(seeded):
    store, _, seed = seeded
    ed = editor(store)
    ed.set_tool("Select")
    ed.select(seed)
    ed.drag_start(121, 139)  # near the bottom-right corner
    assert ed.drag.mode == "corner"
    ed.drag_end(150, 170)
    row = store.boxes.get(seed)
    assert (row["x1"], row["y1"], row["x2"], row["y2"]) == (20, 30, 150, 170)
    assert row["version"] == 2 and row["author"] == "alice"
    ed.drag_start(70, 90)  # inside, far from the corners
    assert ed.drag.mode == "move"
    ed.drag_end(100, 80)
    row = store.boxes.get(seed)
    assert (row["x1"], row["y1"], row["x2"], row["y2"]) == (50, 20, 180, 160)
    ed.drag_start(70, 90)
    ed.drag_end(-500, -500)  # a move stops at the image's edge
    row = store.boxes.get(seed)
    assert (row["x1"], row["y1"], row["x2"], row["y2"]) == (0, 0, 130, 140)


def test_drag_in_select_mode_outside_any_box_does_nothing(seeded):
    store, _, _ = seeded
    ed = editor(store)
    ed.set_tool("Select")
    ed.drag_start(500, 400)
    assert ed.drag is None
    assert ed.drag_end(550, 450).dirty == Dirty.NONE


def test_delete_then_undo_restores_the_same_box_data(seeded):
    store, names, seed = seeded
    ed = editor(store)
    ed.select(seed)
    before = store.boxes.get(seed)
    up = ed.delete_selected()
    assert up.dirty & Dirty.BOXES and ed.boxes == [] and ed.selected is None
    assert store.boxes.of_image(1) == []
    ed.undo()
    (back,) = store.boxes.of_image(1)
    for k in ("class_name", "x1", "y1", "x2", "y2", "occlusion", "source", "review", "author"):
        assert back[k] == before[k], k
    assert ed.selected == back["id"]
    ed.redo()
    assert store.boxes.of_image(1) == []
    ed.undo()
    assert len(store.boxes.of_image(1)) == 1
    assert ed.delete_selected().dirty & Dirty.BOXES  # the restored box is selected


def test_undo_redo_of_a_change_and_of_a_create(seeded):
    store, names, seed = seeded
    ed = editor(store)
    ed.change_box(seed, x1=25.0)
    ed.select(seed)
    ed.set_class(names[3])
    assert store.boxes.get(seed)["class_name"] == names[3]
    ed.undo()
    assert store.boxes.get(seed)["class_name"] == names[0] and store.boxes.get(seed)["x1"] == 25
    ed.undo()
    assert store.boxes.get(seed)["x1"] == 20
    assert ed.undo().notice[0] == "Nothing to undo"
    ed.redo()
    ed.redo()
    assert store.boxes.get(seed)["x1"] == 25 and store.boxes.get(seed)["class_name"] == names[3]
    assert ed.redo().notice[0] == "Nothing to redo"
    ed.create_box(300, 300, 400, 400)
    ed.undo()
    assert [b["id"] for b in store.boxes.of_image(1)] == [seed]
    ed.redo()
    assert len(store.boxes.of_image(1)) == 2 and ed.selected not in (None, seed)
    ed.change_box(seed, y2=150.0)
    assert ed.redo_stack == []  # a new edit drops what could be redone


def test_occlusion_of_the_selected_box(seeded):
    store, _, seed = seeded
    ed = editor(store)
    assert ed.set_occlusion("high").notice[0] == "Nothing selected"
    ed.select(seed)
    ed.set_occlusion("high")
    assert store.boxes.get(seed)["occlusion"] == "high"
    ed.undo()
    assert store.boxes.get(seed)["occlusion"] == "medium"


def test_a_second_editors_stale_delete_is_a_conflict_and_it_catches_up(seeded):
    store, _, seed = seeded
    alice, bob = editor(store, "alice"), editor(store, "bob")
    bob.select(seed)
    alice.change_box(seed, x1=25.0)  # bob has not synced since
    up = bob.delete_selected()
    assert up.conflict and "version" in up.conflict
    assert store.boxes.get(seed)["x1"] == 25  # alice's edit kept
    got = next(b for b in bob.boxes if b["id"] == seed)
    assert got["version"] == 2 and got["x1"] == 25
    assert bob.selected == seed  # still there, still selected
    assert bob.delete_selected().conflict is None  # now with the version he has seen
    assert store.boxes.of_image(1) == []


def test_a_change_to_a_box_deleted_by_someone_else_is_a_conflict(seeded):
    store, _, seed = seeded
    alice, bob = editor(store, "alice"), editor(store, "bob")
    alice.select(seed)
    alice.delete_selected()
    up = bob.change_box(seed, x1=30.0)
    assert up.conflict and bob.boxes == []


def test_sync_takes_others_edits_and_keeps_undo(seeded):
    store, names, seed = seeded
    alice, bob = editor(store, "alice"), editor(store, "bob")
    assert bob.sync().dirty == Dirty.NONE  # nothing changed: one signature read
    bob.change_box(seed, y1=35.0)
    made = store.boxes.add(1, names[1], 300, 200, 400, 300, author="cli")
    alice.select(seed)
    up = alice.sync()
    assert up.dirty & Dirty.BOXES
    assert {b["id"] for b in alice.boxes} == {seed, made}
    assert alice.selected == seed
    alice.change_box(seed, x2=130.0)  # alice's edit goes through on the newest version
    assert store.boxes.get(seed)["y1"] == 35 and store.boxes.get(seed)["x2"] == 130
    alice.undo()  # undoes only her field
    assert store.boxes.get(seed)["y1"] == 35 and store.boxes.get(seed)["x2"] == 120
    store.boxes.delete(made, 1)
    bob.select(made)
    bob.sync()
    assert bob.selected is None and [b["id"] for b in bob.boxes] == [seed]


def test_sync_waits_for_a_drag_to_end(seeded):
    store, names, seed = seeded
    ed = editor(store)
    ed.drag_start(300, 300)
    store.boxes.add(1, names[1], 300, 200, 400, 300)
    assert ed.sync().dirty == Dirty.NONE
    ed.drag_end(350, 350)
    assert len(ed.boxes) == 2  # its own new box, not yet the other one
    assert ed.sync().dirty & Dirty.BOXES  # its own write did not hide the other's
    assert len(ed.boxes) == 3


def test_stixels_click_sets_a_row_shift_frees_it_and_a_stale_one_conflicts(seeded):
    store, _, _ = seeded
    alice, bob = editor(store, "alice"), editor(store, "bob")
    for ed in (alice, bob):
        ed.set_mode("Stixels")
    alice.click(50, 300)  # stripe 2
    assert store.stixels.of_image(1)[2] == 300 and alice.stixels[2] == 300
    assert store.stixels.stripes(1)[0]["author"] == "alice"
    alice.click(50, 200, shift=True)
    assert store.stixels.of_image(1)[2] is None
    up = bob.click(55, 100)  # bob saw stripe 2 unlabelled
    assert up.conflict and store.stixels.of_image(1)[2] is None
    assert bob.stixel_versions[2] == 2  # read again
    bob.click(55, 100)
    assert store.stixels.of_image(1)[2] == 100
    assert len(alice.stixels) == 640 // STRIPE
    assert alice.drag_start(10, 10).dirty == Dirty.NONE  # no boxes drawn in stixel mode


def test_a_rejected_model_box_is_not_shown(seeded):
    store, names, seed = seeded
    model = store.models.add("detector", "context", "mobilenet_v3", names, None, name="m")
    store.boxes.add(1, names[0], 200, 200, 260, 260, source=f"model:{model}", score=0.8,
                  review="rejected")
    kept = store.boxes.add(1, names[0], 300, 300, 360, 360, source=f"model:{model}", score=0.7)
    ed = editor(store)
    assert [b["id"] for b in ed.boxes] == [seed, kept]


def test_author_may_be_a_function(seeded):
    store, _, _ = seeded
    who = ["anonymous"]
    ed = Editor(store, author=lambda: who[0])
    ed.open(1)
    who[0] = "carol"
    b = ed.create_box(300, 300, 350, 350).box
    assert store.boxes.get(b["id"])["author"] == "carol"
