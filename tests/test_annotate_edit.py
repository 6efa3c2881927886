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
    for k in ("id", "class_name", "x1", "y1", "x2", "y2", "occlusion", "source", "review",
              "author"):
        assert back[k] == before[k], k
    assert ed.selected == back["id"] == seed
    ed.redo()
    assert store.boxes.of_image(1) == []
    ed.undo()
    assert [b["id"] for b in store.boxes.of_image(1)] == [seed]
    assert ed.delete_selected().dirty & Dirty.BOXES  # the restored box is selected


def test_undoing_a_delete_brings_back_the_same_id_and_one_history(seeded):
    store, names, seed = seeded
    later = store.boxes.add(1, names[1], 300, 200, 400, 300, author="bob")  # seed is not the last
    ed = editor(store)
    ed.select(seed)
    ed.delete_selected()
    ed.undo()
    assert sorted(b["id"] for b in store.boxes.of_image(1)) == [seed, later]
    ed.select(seed)
    ed.set_class(names[2])  # the restored box is the same box: its history stays one thread
    actions = [h["action"] for h in store.boxes.history(1) if h["box_id"] == seed]
    assert actions == ["add", "delete", "add", "update"]


def test_undoing_a_delete_whose_id_was_taken_meanwhile_gives_a_new_id(seeded):
    store, names, seed = seeded
    ed = editor(store)
    ed.select(seed)
    ed.delete_selected()
    other = store.boxes.add(2, names[1], 10, 10, 50, 50, author="bob")  # takes the freed id
    assert other == seed
    ed.undo()
    (back,) = store.boxes.of_image(1)
    assert back["id"] != seed and (back["x1"], back["occlusion"]) == (20.0, "medium")
    assert store.boxes.get(other)["image_id"] == 2  # bob's box is untouched
    ed.redo()
    assert store.boxes.of_image(1) == [] and store.boxes.get(other)["class_name"] == names[1]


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


# ---- the mask tool (app/annotate/masking.py, polygon.py, assist.py) -------------------------
SQUARE = [(300.0, 200.0), (400.0, 200.0), (400.0, 300.0), (300.0, 300.0)]


def _draw_polygon(ed: Editor, pts, close_by_click: bool = True):
    ed.set_tool("Polygon")
    for u, v in pts:
        ed.click(u, v)
    if close_by_click:
        return ed.click(pts[0][0] + 2, pts[0][1] - 2)  # near the first vertex closes it
    return ed.close_polygon()


def _ring(store, box_id):
    return store.boxes.get(box_id)["mask"]["polygons"][0]


def test_polygon_clicks_make_a_masked_box_that_follows_the_polygon(seeded):
    store, names, seed = seeded
    ed = editor(store)
    ed.set_class(names[1])
    ed.set_tool("Polygon")
    ed.click(300, 200)
    ed.click(400, 200)
    assert ed.polygon_view().draft == [(300, 200), (400, 200)]
    assert ed.close_polygon().notice[0] == "Polygon needs 3 vertices"
    ed.click(400, 300)
    up = ed.click(301, 199)  # the first vertex: closes
    b = store.boxes.get(up.box["id"])
    assert b["mask"] == {"polygons": [[300, 200, 400, 200, 400, 300]]}
    assert (b["x1"], b["y1"], b["x2"], b["y2"]) == (300, 200, 400, 300)
    assert b["class_name"] == names[1] and ed.selected == b["id"] and ed.draft == []
    ed.undo()
    assert len(store.boxes.of_image(1)) == 1
    ed.redo()
    (again,) = [x for x in store.boxes.of_image(1) if x["id"] != seed]
    assert again["mask"] == b["mask"]


def test_enter_closes_and_a_selected_box_without_mask_takes_the_polygon(seeded):
    store, _, seed = seeded
    ed = editor(store)
    ed.select(seed)
    _draw_polygon(ed, [(30, 40), (110, 40), (100, 130), (25, 120)], close_by_click=False)
    row = store.boxes.get(seed)
    assert row["mask"]["polygons"] == [[30, 40, 110, 40, 100, 130, 25, 120]]
    assert (row["x1"], row["y1"], row["x2"], row["y2"]) == (25, 40, 110, 130)  # follows it
    assert len(store.boxes.of_image(1)) == 1
    ed.undo()  # one edit: mask and box together
    row = store.boxes.get(seed)
    assert row["mask"] is None and (row["x1"], row["x2"]) == (20, 120)


def test_undo_while_drafting_takes_back_vertices_and_escape_drops_the_draft(seeded):
    store, _, _ = seeded
    ed = editor(store)
    ed.set_tool("Polygon")
    for p in SQUARE[:3]:
        ed.click(*p)
    ed.undo()
    assert ed.draft == SQUARE[:2]
    ed.delete_vertex()  # Backspace
    assert ed.draft == SQUARE[:1]
    assert ed.discard().dirty & Dirty.PENDING and ed.draft == []
    assert len(store.boxes.of_image(1)) == 1


def test_vertex_drag_insert_delete_each_saved_and_undone(seeded):
    store, _, _ = seeded
    ed = editor(store)
    box_id = _draw_polygon(ed, SQUARE).box["id"]
    ed.drag_start(401, 301)  # the bottom-right vertex
    assert ed.drag.mode == "vertex" and ed.pending() is None
    ed.drag_move(450, 350)
    assert ed.polygon_view().rings[0][4:6] == [450, 350]  # shown live, not stored yet
    assert store.boxes.get(box_id)["version"] == 1
    ed.drag_end(450, 350)
    row = store.boxes.get(box_id)
    assert row["mask"]["polygons"][0] == [300, 200, 400, 200, 450, 350, 300, 300]
    assert (row["x2"], row["y2"]) == (450, 350)
    ed.click(350, 201)  # on the top edge: a new vertex between 0 and 1
    assert _ring(store, box_id) == [300, 200, 350, 200, 400, 200, 450, 350, 300, 300]
    assert ed.vertex == (0, 1)
    ed.click(300, 300)  # a vertex: it becomes the active one
    assert ed.vertex == (0, 4)
    ed.delete_vertex()
    assert _ring(store, box_id) == [300, 200, 350, 200, 400, 200, 450, 350]
    ed.click(350, 200, shift=True)  # shift-click deletes a vertex
    assert _ring(store, box_id) == [300, 200, 400, 200, 450, 350]
    ed.click(400, 200)
    assert ed.delete_vertex().notice[0].startswith("A polygon keeps 3")
    for expected in ([300, 200, 350, 200, 400, 200, 450, 350],
                     [300, 200, 350, 200, 400, 200, 450, 350, 300, 300],
                     [300, 200, 400, 200, 450, 350, 300, 300]):
        ed.undo()
        assert _ring(store, box_id) == expected
    ed.undo()
    assert _ring(store, box_id) == [300, 200, 400, 200, 400, 300, 300, 300]
    assert store.boxes.get(box_id)["y2"] == 300
    ed.redo()
    assert _ring(store, box_id)[4:6] == [450, 350]


def test_moving_or_resizing_a_masked_box_carries_its_polygon(seeded):
    store, _, _ = seeded
    ed = editor(store)
    box_id = _draw_polygon(ed, SQUARE).box["id"]
    ed.set_tool("Select")
    ed.drag_start(350, 250)
    ed.drag_end(360, 270)  # moved by (10, 20)
    assert _ring(store, box_id) == [310, 220, 410, 220, 410, 320, 310, 320]
    ed.drag_start(410, 320)  # bottom-right corner: twice as wide and high
    ed.drag_end(510, 420)
    assert _ring(store, box_id) == [310, 220, 510, 220, 510, 420, 310, 420]
    ed.clear_mask()
    assert store.boxes.get(box_id)["mask"] is None
    ed.undo()
    assert store.boxes.get(box_id)["mask"] is not None


def test_a_stale_mask_edit_is_a_conflict_and_keeps_the_others(seeded):
    store, _, _ = seeded
    alice, bob = editor(store, "alice"), editor(store, "bob")
    box_id = _draw_polygon(alice, SQUARE).box["id"]
    bob.sync()
    bob.select(box_id)
    bob.set_tool("Polygon")
    alice.drag_start(300, 300)
    alice.drag_end(280, 320)  # bob has not synced since
    bob.drag_start(400, 300)
    up = bob.drag_end(420, 330)
    assert up.conflict and "version" in up.conflict
    assert _ring(store, box_id) == [300, 200, 400, 200, 400, 300, 280, 320]
    assert bob.edited_rings()[0] == _ring(store, box_id)  # bob took the newest polygon
    bob.drag_start(400, 300)
    bob.drag_end(420, 330)
    assert _ring(store, box_id) == [300, 200, 400, 200, 420, 330, 280, 320]


def _object_image(store):
    """Image 2 made into a textured grey picture with a red disc at (320, 240), r = 60, and a
    depth frame: the disc at 2 m in front of a wall at 5 m."""
    rng = np.random.default_rng(0)
    img = rng.integers(90, 140, (480, 640, 3), dtype=np.uint8)
    yy, xx = np.mgrid[:480, :640]
    disc = (xx - 320) ** 2 + (yy - 240) ** 2 <= 60 ** 2
    img[disc] = (200, 40, 40)
    depth = np.where(disc, 2000, 5000).astype(np.uint16)
    iid = store.images.add(img, split="train", source="synthetic", depth=depth, name="disc.png")
    return iid, disc


def test_propose_mask_by_grabcut_then_accept_it(seeded):
    from labeling.masks import to_bitmap

    store, names, _ = seeded
    iid, disc = _object_image(store)
    bid = store.boxes.add(iid, names[0], 250, 170, 390, 310)
    ed = Editor(store, author="alice")
    ed.open(iid)
    assert ed.propose_mask().notice[0] == "Nothing selected"
    ed.select(bid)
    ed.propose_mask()
    p = ed.proposal
    assert p is not None and p.box_id == bid and p.source == "grabcut+depth"
    assert ed.tool == "Polygon" and store.boxes.get(bid)["mask"] is None  # not stored yet
    got = to_bitmap({"polygons": p.rings}, 480, 640)
    assert (got & disc).sum() / (got | disc).sum() > 0.9
    ed.close_polygon()  # Enter accepts
    row = store.boxes.get(bid)
    assert row["mask"] is not None and ed.proposal is None
    assert abs(row["x1"] - 260) <= 3 and abs(row["x2"] - 380) <= 3  # the box hugs the disc


def test_a_proposal_is_edited_before_accepting_and_discard_drops_it(seeded):
    store, names, _ = seeded
    iid, _ = _object_image(store)
    bid = store.boxes.add(iid, names[0], 250, 170, 390, 310)
    ed = Editor(store, author="alice")
    ed.open(iid)
    ed.select(bid)
    ed.propose_mask()
    x, y = ed.proposal.rings[0][:2]
    ed.drag_start(x, y)
    ed.drag_end(x - 5, y - 5)
    assert ed.proposal.rings[0][:2] == [round(x - 5, 1), round(y - 5, 1)]
    assert store.boxes.get(bid)["version"] == 1
    ed.discard()
    assert ed.proposal is None and store.boxes.get(bid)["mask"] is None


def test_propose_prefers_the_active_models_mask(seeded):
    from labeling.masks import from_bitmap

    store, names, _ = seeded
    iid, disc = _object_image(store)
    model = store.models.add("detector", "context", "mobilenet_v3", names, None, name="m")
    store.models.activate(model)
    square = np.zeros((480, 640), bool)
    square[200:280, 280:360] = True
    store.boxes.add(iid, names[0], 280, 200, 360, 280, source=f"model:{model}", score=0.9,
                    mask=from_bitmap(square))
    bid = store.boxes.add(iid, names[0], 275, 195, 365, 285)
    ed = Editor(store, author="alice")
    ed.open(iid)
    ed.select(bid)
    ed.propose_mask()
    assert ed.proposal.source == f"model:{model}"
    ed.accept_proposal()
    row = store.boxes.get(bid)
    got = (row["x1"], row["y1"], row["x2"], row["y2"])
    assert np.allclose(got, (280, 200, 360, 280), atol=1.0), got  # traced to half a pixel


def test_polygon_geometry():
    from app.annotate import polygon as pg

    rings = [[0.0, 0.0, 100.0, 0.0, 100.0, 100.0, 0.0, 100.0]]
    assert pg.nearest_vertex(rings, 95, 3) == (0, 1)
    assert pg.nearest_vertex(rings, 50, 50) is None and pg.nearest_edge(rings, 50, 50) is None
    assert pg.nearest_edge(rings, 50, 104) == (0, 2, (50.0, 100.0))
    assert pg.area(rings[0]) == 10000
    assert pg.extent(pg.insert_vertex(rings, 0, 3, -4, 50)) == (-4, 0, 100, 100)
    assert pg.delete_vertex([[0, 0, 1, 0, 0, 1]], 0, 1) is None
    assert pg.refit(rings, (0, 0, 100, 100), (5, 5, 25, 15)) == [[5, 5, 25, 5, 25, 15, 5, 15]]


# ---- model-assisted labelling (app/annotate/suggest.py) ------------------------------------
def _detector(store, active: bool = True) -> int:
    """A model row (no checkpoint needed while its runs are stored), active."""
    names = store.classes.names()
    model = store.models.add("detector", "baseline", "mobilenet_v3", names, "none.pt", name="m")
    if active:
        store.models.activate(model)
    return model


def _pre_annotate_run(store, model: int, image_id: int, dets: list[dict]) -> int:
    run = store.runs.add(model, "pre-annotate", name="pre-annotate", params={"split": None})
    store.detections.add(run, image_id, dets)
    store.runs.finish(run, {"suggestions": len(dets)})
    return run


def _ring_mask(x1, y1, x2, y2):
    from labeling.masks import from_bitmap

    bm = np.zeros((480, 640), bool)
    bm[int(y1) + 2:int(y2) - 2, int(x1) + 2:int(x2) - 2] = True
    return from_bitmap(bm)  # an RLE, as a model's mask head stores it


def test_suggestions_from_the_pre_annotate_run_accept_reject_threshold(seeded):
    store, names, seed = seeded
    model = _detector(store)
    _pre_annotate_run(store, model, 1, [
        {"class_name": names[1], "x1": 300, "y1": 100, "x2": 400, "y2": 220, "score": 0.9,
         "mask": _ring_mask(300, 100, 400, 220)},
        {"class_name": names[0], "x1": 450, "y1": 300, "x2": 520, "y2": 380, "score": 0.6},
        {"class_name": names[0], "x1": 100, "y1": 300, "x2": 160, "y2": 360, "score": 0.35},
        {"class_name": names[0], "x1": 21, "y1": 31, "x2": 119, "y2": 141, "score": 0.8},
    ])
    n_boxes = store.core.scalar("SELECT COUNT(*) FROM boxes")
    ed = editor(store)
    up = ed.suggest(threshold=0.5)
    assert up.dirty & Dirty.SUGGESTIONS
    # the one repeating the seed box is hidden; the 0.35 one is under the threshold
    assert [s["score"] for s in ed.visible_suggestions()] == [0.9, 0.6]
    ed.set_threshold(0.3)
    assert len(ed.visible_suggestions()) == 3
    ed.set_threshold(0.5)
    assert store.core.scalar("SELECT COUNT(*) FROM boxes") == n_boxes  # nothing written yet
    # click a suggestion with the Select tool, then accept it (Enter)
    ed.set_tool("Select")
    ed.click(350, 150)
    assert ed.selected_suggestion()["score"] == 0.9 and ed.selected is None
    up = ed.accept_suggestion()
    box = store.boxes.get(up.box["id"])
    assert box["source"] == f"model:{model}" and box["score"] == pytest.approx(0.9)
    assert box["review"] == "accepted" and box["class_name"] == names[1] and box["mask"]
    assert box["author"] == "alice" and ed.selected == box["id"]
    # reject the other: nothing stored, and it does not come back
    ed.click(480, 340)
    ed.reject_suggestion()
    assert store.core.scalar("SELECT COUNT(*) FROM boxes") == n_boxes + 1
    assert ed.visible_suggestions() == []
    ed.suggest()
    assert ed.visible_suggestions() == []  # accepted and rejected ones stay gone
    ed.open(2)
    ed.open(1)
    ed.suggest(threshold=0.3)
    assert [s["score"] for s in ed.visible_suggestions()] == [0.35]
    # undo takes the accepted box back
    ed.undo()


def test_a_newer_run_repeating_a_rejected_suggestion_keeps_it_hidden(seeded):
    store, names, _ = seeded
    model = _detector(store)
    det = {"class_name": names[0], "x1": 300, "y1": 100, "x2": 400, "y2": 220, "score": 0.9}
    _pre_annotate_run(store, model, 1, [det])
    ed = editor(store)
    ed.suggest()
    ed.reject_all()
    _pre_annotate_run(store, model, 1, [{**det, "x1": 302, "score": 0.95},
                                        {**det, "x1": 500, "x2": 600, "score": 0.7}])
    ed.suggest()
    assert [s["x1"] for s in ed.visible_suggestions()] == [500.0]
    ed.accept_all()
    assert [b["source"] for b in store.boxes.of_image(1)][-1] == f"model:{model}"
    assert ed.visible_suggestions() == []


def test_edit_a_suggestion_then_accept_it_as_corrected(seeded):
    store, names, _ = seeded
    model = _detector(store)
    _pre_annotate_run(store, model, 1, [
        {"class_name": names[0], "x1": 300, "y1": 100, "x2": 400, "y2": 220, "score": 0.9,
         "mask": _ring_mask(300, 100, 400, 220)}])
    ed = editor(store)
    ed.suggest()
    ed.set_tool("Select")
    ed.click(350, 150)
    ed.set_class(names[2])  # the class dropdown edits the selected suggestion
    ed.drag_start(400, 220)  # its bottom-right corner
    ed.drag_end(450, 260)
    s = ed.selected_suggestion()
    assert (s["class_name"], s["x2"], s["y2"]) == (names[2], 450.0, 260.0)
    assert store.core.scalar("SELECT COUNT(*) FROM boxes WHERE source != 'human'") == 0
    box = store.boxes.get(ed.accept_suggestion().box["id"])
    assert (box["class_name"], box["x2"], box["review"]) == (names[2], 450.0, "corrected")
    assert box["mask"]["polygons"]  # the mask followed the new corner
    assert store.detections.of_run(1)[0]["review"] == "corrected"


def test_suggest_runs_the_model_live_once_and_a_reject_persists(seeded):
    from tests.test_pre_annotate import _tiny_active_detector

    store, names, _ = seeded
    import torch

    torch.manual_seed(0)
    model = _tiny_active_detector(store)
    ed = editor(store)
    assert ed.suggest(threshold=0.0).dirty & Dirty.SUGGESTIONS
    (run,) = store.runs.find(kind="suggest")
    assert run["model_id"] == model and run["params"]["image_ids"] == [1]
    n = len(ed.suggestions)
    assert n == len(store.detections.of_run(run["id"], 1))
    assert store.core.scalar("SELECT COUNT(*) FROM boxes WHERE source != 'human'") == 0
    from labeling.ranking import latest_suggestion_run

    assert latest_suggestion_run(store) is None  # a one-image run does not rank images
    if n:
        ed.reject_suggestion(ed.suggestions[0]["id"])
    ed.open(1)
    ed.suggest(threshold=0.0)
    assert len(store.runs.find(kind="suggest")) == 1  # read back, not run again
    assert len(ed.suggestions) == max(n - 1, 0)


def test_suggest_without_an_active_detector_says_so(seeded):
    store, _, _ = seeded
    ed = editor(store)
    up = ed.suggest()
    assert up.notice[0] == "No active detector" and ed.suggestions == []
    assert ed.accept_suggestion().notice[0] == "No suggestion"


def test_next_by_most_useful_skips_visited_and_needs_a_run(seeded):
    store, names, _ = seeded
    store.images.add(np.full((480, 640, 3), 200, np.uint8), split="train", source="synthetic")
    ed = Editor(store, author="alice")
    up = ed.step(+1, order="useful")
    assert up.notice[0] == "Cannot order by usefulness" and ed.image_id is None
    model = _detector(store)
    run = store.runs.add(model, "pre-annotate", name="pre-annotate")
    store.detections.add(run, 3, [{"class_name": names[0], "x1": 10, "y1": 10, "x2": 90,
                                   "y2": 90, "score": 0.4},
                                  {"class_name": names[0], "x1": 200, "y1": 10, "x2": 290,
                                   "y2": 90, "score": 0.4}])
    store.runs.finish(run, {})
    from labeling.ranking import rank_images

    ranked = [r.image_id for r in rank_images(store, run, image_ids=store.images.ids())]
    seen = []
    for _ in range(3):
        assert ed.step(+1, order="useful").dirty & Dirty.IMAGE
        seen.append(ed.image_id)
    assert seen == ranked and sorted(seen) == [1, 2, 3]
    assert ed.step(+1, order="useful").notice[0] == "No more images"
    assert ed.step(-1, order="useful").dirty & Dirty.IMAGE and ed.image_id == ranked[1]


def test_review_accept_of_a_missed_detection_keeps_its_mask(seeded):
    """Review's accept path (app/ui/review.py) adds the model's mask with the box."""
    from types import SimpleNamespace

    from app.ui.review import ReviewPage

    store, names, _ = seeded
    model = _detector(store)
    run = store.runs.add(model, "detect")
    store.detections.add(run, 1, [{"class_name": names[1], "x1": 300, "y1": 100, "x2": 400,
                                   "y2": 220, "score": 0.9,
                                   "mask": _ring_mask(300, 100, 400, 220)}])
    (d,) = store.detections.of_run(run)
    page = SimpleNamespace(cs=SimpleNamespace(author="rev"))
    title, _ = ReviewPage._apply_verdict(page, store, d, None, names[1])
    assert title == "Added as a human box"
    box = store.boxes.of_image(1)[-1]
    assert box["source"] == "human" and box["mask"] and box["author"] == "rev"


def test_history_credits_each_edit_to_the_operator_who_made_it(seeded):
    """A box another operator made, deleted from this page, is recorded as this operator's
    delete (the history says who changed which box), and its undo as this operator's add,
    while the restored box keeps its own author."""
    store, _, seed = seeded
    ed = editor(store, author="bob")
    ed.delete_box(seed)
    ed.undo()
    rows = store.boxes.history(1)
    assert [(r["action"], r["author"]) for r in rows] == [("add", "seed"), ("delete", "bob"),
                                                          ("add", "bob")]
    assert rows[1]["before"]["id"] == seed and rows[2]["after"]["author"] == "seed"


def test_undo_of_an_accepted_suggestion_brings_the_suggestion_back(seeded):
    store, names, _ = seeded
    model = _detector(store)
    run = _pre_annotate_run(store, model, 1, [
        {"class_name": names[1], "x1": 300, "y1": 100, "x2": 400, "y2": 220, "score": 0.9}])
    ed = editor(store)
    ed.suggest(threshold=0.5)
    n_boxes = store.core.scalar("SELECT COUNT(*) FROM boxes")
    up = ed.accept_suggestion(ed.visible_suggestions()[0]["id"])
    assert ed.visible_suggestions() == [] and up.box["source"] == f"model:{model}"
    up = ed.undo()
    assert up.dirty & Dirty.SUGGESTIONS
    assert store.core.scalar("SELECT COUNT(*) FROM boxes") == n_boxes
    assert [s["score"] for s in ed.visible_suggestions()] == [0.9]
    assert store.detections.of_run(run, 1)[0]["review"] == "unreviewed"
    ed.suggest()  # and a fresh Suggest shows it too (it is not taken as accepted)
    assert [s["score"] for s in ed.visible_suggestions()] == [0.9]
    ed.redo()
    assert ed.visible_suggestions() == [] and store.detections.of_run(run, 1)[0]["review"] == \
        "accepted"
    assert store.core.scalar("SELECT COUNT(*) FROM boxes") == n_boxes + 1


def test_a_class_change_keeps_the_box_selected(seeded):
    store, names, seed = seeded
    ed = editor(store)
    ed.select(seed)
    ed.set_class(names[3])
    assert ed.selected == seed and store.boxes.get(seed)["class_name"] == names[3]
    ed.set_occlusion("high")
    assert ed.selected == seed and store.boxes.get(seed)["occlusion"] == "high"
