"""Review page: a detection run's outputs over the human ground truth, one image at a time.

What it shows: pick a run (detect, pre-annotate or evaluate); its detections drawn over the
ground truth coloured TP (green) / FP (red) / FN (orange) / wrong class (purple), with their
masks (a mask head's, a miss's ground truth) filled in the same colour; filters by class, score range, error type and
occlusion level; accept a detection (it becomes a human box), reject it, or accept it with a
corrected class; a per-class metrics table and plots (P-R curve, confusion matrix, score
histogram) for the whole run; the run's images ranked by their errors (FP, FN, wrong class, low
IoU) under the same filters, most first, in a table that Previous / Next walk, the way
FiftyOne's evaluation view sorts samples by their mistakes (Order: "image id" walks them in id
order instead); "send misses to annotation" flags the images with FN / FP so the
Annotate page's "needs review" filter brings them up. The matching and the statistics are
plain functions in app/ui/review_stats.py.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import viser

from app.ui import scene as sn
from app.ui.notify import guarded, notify
from app.ui.render import REVIEW_COLOURS, box_segments, plot_curve, plot_matrix
from app.ui.review_stats import (
    ERROR_TYPES,
    IOU_MATCH,
    KINDS,
    OCCLUSION,
    ORDERS,
    iou,
    item_kinds,
    item_passes,
    match_detections,
    metrics_markdown,
    rank_by_errors,
    ranking_markdown,
    run_statistics,
)
from app.ui.state import AppState, ClientState
from labeling.masks import to_bitmap

__all__ = ["ERROR_TYPES", "IOU_MATCH", "OCCLUSION", "ReviewPage", "build", "iou",
           "match_detections", "metrics_markdown", "run_statistics"]
RUN_KINDS = ("detect", "pre-annotate", "evaluate")  # the runs the Run list offers
MASK_ALPHA = 90  # of 255: a reviewed mask's fill


@dataclass
class ReviewState:
    """Which run and image one browser's Review tab shows, and the item it selected."""

    run_id: int | None = None
    image_id: int | None = None
    matches: list[dict] = field(default_factory=list)
    selected: int | None = None  # index into matches


@dataclass
class ReviewHandles:
    """The Review tab's widgets of one browser."""

    run: viser.GuiDropdownHandle
    reload: viser.GuiButtonHandle
    info: viser.GuiMarkdownHandle
    nav: viser.GuiButtonGroupHandle
    order: viser.GuiDropdownHandle
    ranking: viser.GuiMarkdownHandle
    class_filter: viser.GuiDropdownHandle
    score: viser.GuiMultiSliderHandle
    error: viser.GuiDropdownHandle
    occlusion: viser.GuiDropdownHandle
    item: viser.GuiDropdownHandle
    new_class: viser.GuiDropdownHandle
    verdict: viser.GuiButtonGroupHandle
    misses: viser.GuiButtonHandle
    metrics: viser.GuiMarkdownHandle
    pr: viser.GuiImageHandle
    cm: viser.GuiImageHandle
    hist: viser.GuiImageHandle


@dataclass
class ReviewPage:
    client: viser.ClientHandle
    app: AppState
    cs: ClientState
    gui: ReviewHandles | None = None
    rv: ReviewState = field(default_factory=ReviewState)
    image: Any = None
    masks: Any = None  # scene ImageHandle: the items' masks, translucent in their kind's colour
    images: list[int] = field(default_factory=list)
    items: list[dict] = field(default_factory=list)  # filtered matches on the current image
    class_names: list[str] = field(default_factory=list)
    stats: dict | None = None
    ranked: list[dict] = field(default_factory=list)  # the images by errors, filtered
    quiet: bool = False  # set while the page itself changes its controls
    known_runs: list[int] = field(default_factory=list)  # the runs the list shows
    label_handles: dict[int, Any] = field(default_factory=dict)  # scene labels by position
    label_texts: list[str] = field(default_factory=list)  # what they say, to skip redraws
    label_pos: list[tuple[float, float]] = field(default_factory=list)  # and where

    def runs(self) -> list[dict]:
        return [r for r in self.app.store.runs.find() if r.get("kind") in RUN_KINDS]

    def refresh_runs(self) -> None:
        runs = self.runs()
        self.known_runs = [int(r["id"]) for r in runs]
        opts = [f"{r['id']}: {r.get('name') or r['kind']}" for r in runs] or ["(no runs yet)"]
        self.quiet = True
        try:
            self.gui.run.options = opts
            self.refresh_runs_value()
        finally:
            self.quiet = False
        if self.rv.run_id is None and runs:
            self.open_run(int(runs[-1]["id"]), focus=False)

    def open_run(self, run_id: int, focus: bool = True) -> None:
        store = self.app.store
        self.rv.run_id = run_id
        self.quiet = True
        try:
            self.refresh_runs_value()
        finally:
            self.quiet = False
        self.stats = run_statistics(store, run_id, self.class_names)
        self.rerank()
        self.gui.metrics.content = metrics_markdown(self.stats)
        self._plots()
        if self.images:
            self.show_image(self.images[0], focus=focus)
        else:
            self.gui.info.content = f"Run {run_id} has no detections."

    def refresh_runs_value(self) -> None:
        if self.rv.run_id is None:
            return
        for o in self.gui.run.options:
            if o.split(":")[0] == str(self.rv.run_id):
                if self.gui.run.value != o:
                    self.gui.run.value = o
                return

    def _plots(self) -> None:
        s = self.stats
        pr = plot_curve([s["pr_recall"]], [s["pr_precision"]], ["all classes"], "P-R curve",
                        "recall", "precision")
        names = self.class_names + ["(none)"]
        cm = plot_matrix(s["confusion"], names, "confusion (rows: truth)")
        bins = np.linspace(0, 1, 21)
        h_tp = np.histogram(s["scores_tp"], bins)[0]
        h_fp = np.histogram(s["scores_fp"], bins)[0]
        peak = max(int(max(h_tp.max(initial=0), h_fp.max(initial=0))), 1)
        hist = plot_curve([bins[:-1], bins[:-1]], [h_tp, h_fp], ["TP", "FP"], "score histogram",
                          "score", "count", ylim=(0, peak))
        self.gui.pr.image, self.gui.cm.image, self.gui.hist.image = pr, cm, hist

    def _filters(self) -> dict:
        g = self.gui
        lo, hi = g.score.value
        return {"class_name": g.class_filter.value, "occlusion": g.occlusion.value,
                "error": g.error.value, "score": (float(lo), float(hi))}

    def filtered(self, matches: list[dict]) -> list[dict]:
        f = self._filters()
        return [m for m in matches if item_passes(m, **f)]

    def rerank(self) -> None:
        """The run's images by their errors under the filters: the table, Previous / Next."""
        if self.rv.run_id is None:
            return
        self.ranked = rank_by_errors(self.app.store, self.rv.run_id, order=self.gui.order.value,
                                     **self._filters())
        self.images = [int(r["image_id"]) for r in self.ranked]
        self.gui.ranking.content = ranking_markdown(self.ranked, self.rv.image_id)

    def refilter(self) -> None:
        """Filters or order changed: rank again; stay on the image if it still passes."""
        if self.rv.run_id is None:
            return
        self.rerank()
        if self.rv.image_id in self.images:
            self.show_image(self.rv.image_id, focus=False)
        elif self.images:
            self.show_image(self.images[0], focus=False)
        elif self.rv.image_id is not None:
            self.show_image(self.rv.image_id, focus=False)  # nothing passes: an empty list

    def show_image(self, image_id: int, focus: bool = True) -> None:
        store = self.app.store
        rgb = store.images.load_rgb(image_id)
        h, w = rgb.shape[:2]
        self.rv.image_id = image_id
        dets = store.detections.of_run(self.rv.run_id, image_id)
        gts = store.boxes.of_image(image_id, source="human")
        self.items = self.filtered(match_detections(dets, gts))
        self.rv.selected = None
        if self.image is None:
            self.image = self.client.scene.add_image(
                sn.REVIEW_IMAGE, rgb, w * sn.PX, h * sn.PX, format="jpeg", wxyz=sn.PLANE_WXYZ,
                position=tuple(sn.REVIEW_ORIGIN), cast_shadow=False, receive_shadow=False)
        else:
            self.image.image = rgb
        self.rv.matches = self.items
        self._draw(w, h, gts)
        counts = {k: sum(1 for m in self.items if k in item_kinds(m)) for k in KINDS}
        pos = self.images.index(image_id) + 1 if image_id in self.images else "?"
        self.gui.info.content = (f"**Run {self.rv.run_id}**, image {image_id} ({pos}/"
                                    f"{len(self.images)})  \n" + legend(counts))
        self.quiet = True
        try:
            self.gui.item.options = ["(none)"] + [self._label(i, m)
                                                     for i, m in enumerate(self.items)]
            self.gui.item.value = "(none)"
        finally:
            self.quiet = False
        self.gui.ranking.content = ranking_markdown(self.ranked, image_id)
        if focus:
            self.focus()

    def _label(self, i: int, m: dict) -> str:
        d = m["det"] or m["gt"]
        sc = f" {m['det'].get('score') or 0:.2f}" if m["det"] else ""
        return f"{i}: {m['kind'].upper()} {d['class_name']}{sc}"

    def _draw(self, w: int, h: int, gts: list[dict]) -> None:
        boxes, cols = [], []
        for g in gts:
            boxes.append([g["x1"], g["y1"], g["x2"], g["y2"]])
            cols.append(REVIEW_COLOURS["gt"])
        for i, m in enumerate(self.items):
            b = m["det"] or m["gt"]
            boxes.append([b["x1"], b["y1"], b["x2"], b["y2"]])
            cols.append((255, 255, 255) if i == self.rv.selected else REVIEW_COLOURS[m["kind"]])
        segs, col = box_segments(sn.REVIEW_ORIGIN, w, h, boxes, cols)
        if not len(segs):
            segs, col = np.zeros((1, 2, 3), np.float32), np.zeros((1, 2, 3), np.uint8)
        self.client.scene.add_line_segments(sn.REVIEW_BOXES, segs, col, thickness=2.5,
                                            thickness_units="screen")
        self._draw_masks(w, h)
        self._draw_labels(w, h)

    def _draw_labels(self, w: int, h: int) -> None:
        """Each item says what it is at its box's top-left corner ("FP person 0.81"): a
        colour alone does not tell a miss from a wrong class when a hundred boxes overlap.
        The first sn.MAX_LABELS items (the filters narrow them); old labels are removed."""
        want = []
        for i, m in enumerate(self.items[:sn.MAX_LABELS]):
            b = m["det"] or m["gt"]
            want.append((float(b["x1"]), float(b["y1"]), self._label(i, m).split(": ", 1)[1]))
        texts, pos = [t for *_, t in want], [(u, v) for u, v, _ in want]
        if texts == self.label_texts and pos == self.label_pos:
            return
        sn.place_labels(self.client.scene, sn.REVIEW_LABELS, sn.REVIEW_ORIGIN, w, h,
                        self.label_handles, want)
        self.label_texts, self.label_pos = texts, pos

    def _draw_masks(self, w: int, h: int) -> None:
        """Each item's mask (the detection's, a miss's ground truth) filled in its kind's
        colour, so a mask head's output is reviewed as it is, not only its box."""
        masked = [(m, (m["det"] or m["gt"]).get("mask")) for m in self.items]
        masked = [(m, mask) for m, mask in masked if mask]
        if not masked:
            if self.masks is not None:
                self.masks.visible = False
            return
        rgba = np.zeros((h, w, 4), np.uint8)
        for m, mask in masked:
            area = to_bitmap(mask, h, w)
            rgba[area, :3] = REVIEW_COLOURS[m["kind"]]
            rgba[area, 3] = MASK_ALPHA
        self.masks = self.client.scene.add_image(
            sn.REVIEW_MASKS, rgba, w * sn.PX, h * sn.PX, format="png", wxyz=sn.PLANE_WXYZ,
            position=tuple(sn.REVIEW_ORIGIN - np.array([0, 0.0015, 0])), cast_shadow=False,
            receive_shadow=False)

    def focus(self) -> None:
        try:
            look = np.asarray(self.client.camera.look_at)
        except AssertionError:
            return
        if np.linalg.norm(look - sn.REVIEW_ORIGIN) > 20.0:
            pos, look, up = sn.plane_camera(sn.REVIEW_ORIGIN, 640, 480)
            cam = self.client.camera
            cam.up_direction, cam.position, cam.look_at = tuple(up), tuple(pos), tuple(look)
            cam.fov = float(sn.PLANE_FOV)

    def step(self, direction: int) -> None:
        if not self.images:
            return
        cur = self.rv.image_id
        i = self.images.index(cur) if cur in self.images else -1
        j = min(max(i + direction, 0), len(self.images) - 1)
        self.show_image(self.images[j])

    def selected(self) -> dict | None:
        s = self.rv.selected
        return self.items[s] if s is not None and 0 <= s < len(self.items) else None

    def verdict(self, action: str) -> None:
        """Accept, Reject, or Correct class (accept as the class chosen in the dropdown).

        A verdict on a detection that matched a human box acts on that box (its class becomes
        the accepted one); only a false positive that no human box covers adds a box: the
        ground truth never gets a second box beside the one it already has."""
        m = self.selected()
        if m is None or m["det"] is None:
            notify(self.client, "Pick a detection", "Select a TP/FP/wrong-class item first.",
                   "gray", 3.0)
            return
        store = self.app.store
        d = m["det"]
        if action == "Reject":
            store.detections.update(int(d["id"]), review="rejected")
            notify(self.client, "Rejected", f"detection {d['id']}", "gray", 2.0)
        else:
            cls = d["class_name"] if action == "Accept" else self.gui.new_class.value
            title, text = self._apply_verdict(store, d, m["gt"], cls)
            store.detections.update(int(d["id"]), review="accepted" if action == "Accept"
                                   else "corrected")
            notify(self.client, title, text, "green", 3.0)
        refresh_run_views(self.app, self.rv.run_id)

    def _apply_verdict(self, store: Any, d: dict, gt: dict | None, cls: str) -> tuple[str, str]:
        """The human box a verdict leaves: the matched one (class corrected), an existing box
        that covers a false positive (left alone), or a new box for a real miss."""
        if gt is None:
            human = store.boxes.of_image(int(d["image_id"]), source="human")
            overlaps = (iou([[d["x1"], d["y1"], d["x2"], d["y2"]]],
                            [[h["x1"], h["y1"], h["x2"], h["y2"]] for h in human])[0]
                        if human else [])
            cover = [h for h, o in zip(human, overlaps, strict=True) if o >= IOU_MATCH]
            if cover:
                return "Already labelled", f"box {cover[0]['id']} ({cover[0]['class_name']}) " \
                                           "already covers this detection; nothing added"
            box_id = store.boxes.add(int(d["image_id"]), cls, d["x1"], d["y1"], d["x2"], d["y2"],
                                   source="human", author=self.cs.author, review="accepted",
                                   mask=d.get("mask"))
            return "Added as a human box", f"box {box_id} ({cls})"
        if gt["class_name"] == cls:
            return "Accepted", f"box {gt['id']} already is {cls}"
        store.boxes.update(int(gt["id"]), int(gt["version"]), class_name=cls,
                         author=self.cs.author, review="accepted")
        return "Class corrected", f"box {gt['id']}: {gt['class_name']} -> {cls}"

    def reload_run(self) -> None:
        """Statistics, metrics, plots and the current image again (after anyone's verdict)."""
        if self.rv.run_id is None:
            return
        self.stats = run_statistics(self.app.store, self.rv.run_id, self.class_names)
        self.rerank()
        self.gui.metrics.content = metrics_markdown(self.stats)
        self._plots()
        if self.rv.image_id is not None:
            self.show_image(self.rv.image_id, focus=False)

    def send_misses(self) -> int:
        """Flag every image of the run with a miss or false alarm: the annotation queue."""
        store = self.app.store
        n = 0
        for iid in self.stats["images"] if self.stats else self.images:
            items = match_detections(store.detections.of_run(self.rv.run_id, iid),
                                     store.boxes.of_image(iid, source="human"))
            if any(m["kind"] != "tp" for m in items):
                store.images.set_flag(iid, True)
                n += 1
        notify(self.client, "Sent to annotation", f"{n} images flagged: Annotate's 'Needs review "
               "only' filter shows them.", "green")
        return n


def refresh_run_views(app: AppState, run_id: int | None) -> None:
    """Every open Review page showing `run_id` (any browser) reloads it."""
    with app.lock:
        pages = [cs.pages.review for cs in app.clients.values()]
    for page in pages:
        if page is not None and page.rv.run_id == run_id:
            guarded(page.client)(page.reload_run)()


def refresh_runs_all(app: AppState) -> None:
    """New detection runs (a detect job that just finished) reach every Review page's list
    without "Reload runs": called by the server's refresh loop."""
    runs = [int(r["id"]) for r in app.store.runs.find() if r.get("kind") in RUN_KINDS]
    with app.lock:
        pages = [cs.pages.review for cs in app.clients.values()]
    for page in pages:
        if page is not None and page.known_runs != runs:
            guarded(page.client)(page.refresh_runs)()


# the picture's colours (app/ui/render.py REVIEW_COLOURS) as the info line names them
SWATCHES = {"tp": "🟩", "fp": "🟥", "fn": "🟧", "wrong_class": "🟪", "low_iou": "🟩"}
NAMES = {"tp": "TP", "fp": "FP", "fn": "miss (FN)", "wrong_class": "wrong class",
         "low_iou": "low IoU"}


def legend(counts: dict[str, int]) -> str:
    """The info line under the run: each kind's colour swatch, name and count on this image,
    then the ground truth's white outline, so the picture can be read without the docs."""
    parts = [f"{SWATCHES.get(k, '')} {NAMES.get(k, k)} {v}" for k, v in counts.items()]
    return " · ".join([*parts, "⬜ ground truth"])


def build(client: viser.ClientHandle, app: AppState, cs: ClientState) -> ReviewPage:
    gui = client.gui
    page = ReviewPage(client=client, app=app, cs=cs)
    page.class_names = [c["name"] for c in app.store.classes.all()]
    names = page.class_names or ["-"]
    run = gui.add_dropdown("Run", ["(no runs yet)"], initial_value="(no runs yet)")
    reload = gui.add_button("Reload runs", icon=viser.Icon.REFRESH)
    info = gui.add_markdown("Pick a detection run (made by a detect or pre-annotate job).")
    nav = gui.add_button_group("Image", ("Previous", "Next"))
    order = gui.add_dropdown("Order", ORDERS, initial_value=ORDERS[0])
    with gui.add_folder("Images by errors"):
        ranking = gui.add_markdown("")
    with gui.add_folder("Filters", expand_by_default=False):
        class_filter = gui.add_dropdown("Class", ["any"] + page.class_names, initial_value="any")
        score = gui.add_multi_slider("Score", min=0.0, max=1.0, step=0.05,
                                     initial_value=(0.0, 1.0))
        error = gui.add_dropdown("Error type", ERROR_TYPES, initial_value="all")
        occlusion = gui.add_dropdown("Occlusion", OCCLUSION, initial_value="any")
    with gui.add_folder("Verdict"):
        item = gui.add_dropdown("Item", ["(none)"], initial_value="(none)")
        new_class = gui.add_dropdown("Correct class", names, initial_value=names[0])
        verdict = gui.add_button_group("Verdict", ("Accept", "Reject", "Correct class"))
        misses = gui.add_button("Send misses to annotation", icon=viser.Icon.PENCIL)
    with gui.add_folder("Metrics", expand_by_default=False):
        metrics = gui.add_markdown("")
        blank = np.full((60, 200, 3), 255, np.uint8)
        pr = gui.add_image(blank, label="P-R curve")
        cm = gui.add_image(blank, label="Confusion matrix")
        hist = gui.add_image(blank, label="Score histogram")
    g = page.gui = ReviewHandles(
        run=run, reload=reload, info=info, nav=nav, order=order, ranking=ranking,
        class_filter=class_filter, score=score,
        error=error, occlusion=occlusion, item=item, new_class=new_class, verdict=verdict,
        misses=misses, metrics=metrics, pr=pr, cm=cm, hist=hist)

    @g.run.on_update
    @guarded(client)
    def _(_e) -> None:
        v = g.run.value
        if page.quiet:
            return
        if v[0].isdigit() and int(v.split(":")[0]) != page.rv.run_id:
            page.open_run(int(v.split(":")[0]))

    @g.reload.on_click
    @guarded(client)
    def _(_e) -> None:
        page.refresh_runs()
        if page.rv.run_id is not None:
            page.open_run(page.rv.run_id)

    @g.nav.on_click
    @guarded(client)
    def _(event) -> None:
        page.step(+1 if event.target.value == "Next" else -1)

    @guarded(client)
    def refilter(_e) -> None:
        page.refilter()

    for handle in (g.class_filter, g.score, g.error, g.occlusion, g.order):
        handle.on_update(refilter)

    @g.item.on_update
    @guarded(client)
    def _(_e) -> None:
        v = g.item.value
        if page.quiet:
            return
        page.rv.selected = None if v == "(none)" else int(v.split(":")[0])
        if page.rv.image_id is not None:
            img = page.app.store.images.get(page.rv.image_id)
            page._draw(img["width"], img["height"],
                       page.app.store.boxes.of_image(page.rv.image_id, source="human"))

    @g.verdict.on_click
    @guarded(client)
    def _(event) -> None:
        page.verdict(event.target.value)

    @g.misses.on_click
    @guarded(client)
    def _(_e) -> None:
        page.send_misses()

    guarded(client)(page.refresh_runs)()
    return page
