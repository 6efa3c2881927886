"""Property test: every filter combination of list/count/next/prev agrees with a brute-force
reading of the same rows, after random adds, edits, reviews, deletes and flags (which also
exercises the trigger-kept counters behind `unlabeled` and `needs_review`)."""

from __future__ import annotations

import itertools

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from labeling.store import Store

CLASSES = ["escalator", "person", "staircase"]
op = st.one_of(
    st.tuples(st.just("box"), st.integers(0, 7), st.sampled_from(CLASSES),
              st.sampled_from(["human", "model:1"])),
    st.tuples(st.just("review"), st.integers(0, 50), st.sampled_from(["accepted", "unreviewed"])),
    st.tuples(st.just("delete"), st.integers(0, 50)),
    st.tuples(st.just("flag"), st.integers(0, 7), st.booleans()),
    st.tuples(st.just("reclass"), st.integers(0, 50), st.sampled_from(CLASSES)),
)


def _truth(store: Store, ids: list[int]) -> dict[int, dict]:
    """What each image is, recomputed from the box rows (not from the counters)."""
    out = {}
    for i in ids:
        img, bxs = store.images.get(i), store.boxes.of_image(i)
        out[i] = {
            "split": img["split"],
            "classes": {b["class_name"] for b in bxs},
            "unlabeled": not bxs,
            "needs_review": img["flagged"] or any(
                b["review"] == "unreviewed" and b["source"].startswith("model:") for b in bxs),
        }
    return out


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.sampled_from(["train", "val"]), min_size=8, max_size=8),
       st.lists(op, max_size=40))
def test_filters_match_brute_force(splits: list[str], ops: list[tuple]) -> None:
    store = Store.memory()
    try:
        ids = [store.images.add(np.full((8, 8, 3), k, np.uint8), split=s)
               for k, s in enumerate(splits)]
        for o in ops:
            all_boxes = [b for i in ids for b in store.boxes.of_image(i)]
            if o[0] == "box":
                store.boxes.add(ids[o[1]], o[2], 1, 1, 4, 4, source=o[3])
            elif o[0] == "flag":
                store.images.set_flag(ids[o[1]], o[2])
            elif all_boxes:
                b = all_boxes[o[1] % len(all_boxes)]
                if o[0] == "review":
                    store.boxes.update(b["id"], b["version"], review=o[2])
                elif o[0] == "delete":
                    store.boxes.delete(b["id"], b["version"])
                else:
                    store.boxes.update(b["id"], b["version"], class_name=o[2])
        truth = _truth(store, ids)
        for split, cls, unl, rev in itertools.product(
                [None, "train", "val"], [None, *CLASSES], [None, True, False],
                [None, True, False]):
            f = {"split": split, "class_name": cls, "unlabeled": unl, "needs_review": rev}
            want = [i for i in ids
                    if (split is None or truth[i]["split"] == split)
                    and (cls is None or cls in truth[i]["classes"])
                    and (unl is None or truth[i]["unlabeled"] == unl)
                    and (rev is None or truth[i]["needs_review"] == rev)]
            assert [r["id"] for r in store.images.find(**f)] == want, f
            assert store.images.ids(**f) == want, f
            assert store.images.count(**f) == len(want), f
            nf = {k: v for k, v in f.items() if v is not None}
            for ref in (None, ids[2], ids[5]):
                after = [i for i in want if ref is None or i > ref]
                before = [i for i in want if ref is None or i < ref]
                nxt, prv = store.images.next(ref, **nf), store.images.prev(ref, **nf)
                assert (nxt and nxt["id"]) == (after[0] if after else None), (f, ref)
                assert (prv and prv["id"]) == (before[-1] if before else None), (f, ref)
    finally:
        store.close()
