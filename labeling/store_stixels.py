"""The `stixels` table, `store.stixels`: per image and source, the obstacle row of each stripe.

Each stripe row carries a `version`; set_stripe with expected_version raises VersionConflict
when the stripe changed meanwhile, and replace() bumps only the stripes it changes (an upsert
whose version expression sqlite-utils' upsert cannot state, so it is written out).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from labeling.errors import NotFound, ValidationError, VersionConflict
from labeling.records import SPLITS
from labeling.store_core import TableBase
from labeling.validate import _check_choice, _check_stixel_row, _now


class Stixels(TableBase):
    """Methods on the `stixels` table."""

    name = "stixels"

    def _image_size(self, image_id: int) -> tuple[int, int]:
        img = self._core.row("SELECT width, height FROM images WHERE id = ?", (image_id,))
        if img is None:
            raise NotFound(f"no image with id {image_id}")
        return img["width"], img["height"]

    def replace(self, image_id: int, rows: Sequence[int | None], *, stripe_width: int = 20,
                    source: str = "human", author: str | None = None) -> None:
        """Replace the image's stixels for `source`: rows[k] is the obstacle row of stripe k
        (pixels [k*w, (k+1)*w)), None = free. Versions of changed stripes go up by one."""
        w, h = self._image_size(image_id)
        if int(stripe_width) <= 0:
            raise ValidationError(f"stripe_width must be > 0, got {stripe_width}")
        max_stripes = -(-w // int(stripe_width))
        if not 1 <= len(rows) <= max_stripes:
            raise ValidationError(
                f"image {image_id} is {w} px wide: {stripe_width}-px stripes give at most "
                f"{max_stripes} rows, got {len(rows)}"
            )
        vals = [_check_stixel_row(r, h, f"image {image_id} stripe {k}")
                for k, r in enumerate(rows)]
        now = _now()
        with self._core.atomic():
            self._core.executemany(
                "INSERT INTO stixels (image_id, stripe, stripe_width, row, source, version, "
                "author, updated) VALUES (?,?,?,?,?,1,?,?) "
                "ON CONFLICT (image_id, stripe, source) DO UPDATE SET "
                "version = stixels.version + (stixels.row IS NOT excluded.row "
                "OR stixels.stripe_width IS NOT excluded.stripe_width), "
                "row = excluded.row, stripe_width = excluded.stripe_width, "
                "author = excluded.author, updated = excluded.updated",
                [(image_id, k, int(stripe_width), v, source, author, now)
                 for k, v in enumerate(vals)],
            )
            self._core.execute(
                "DELETE FROM stixels WHERE image_id = ? AND source = ? AND stripe >= ?",
                (image_id, source, len(vals)))

    def set_stripe(self, image_id: int, stripe: int, row: int | None, *,
                   expected_version: int | None = None, source: str = "human",
                   author: str | None = None, stripe_width: int | None = None) -> int:
        """Change one stripe; returns its new version. With expected_version, a stripe that
        changed meanwhile raises VersionConflict (0 = "I expect it not to exist yet")."""
        w, h = self._image_size(image_id)
        val = _check_stixel_row(row, h, f"image {image_id} stripe {stripe}")
        with self._core.atomic():
            cur = self._core.row("SELECT version, stripe_width FROM stixels WHERE image_id = ? "
                            "AND stripe = ? AND source = ?", (image_id, stripe, source))
            have = 0 if cur is None else cur["version"]
            if expected_version is not None and have != expected_version:
                raise VersionConflict(
                    f"stixel stripe {stripe} of image {image_id} is at version {have}, not "
                    f"{expected_version}: someone else changed it; reload and retry"
                )
            if cur is None:
                sw = int(stripe_width or self._core.scalar(
                    "SELECT stripe_width FROM stixels WHERE image_id = ? AND source = ? "
                    "LIMIT 1", (image_id, source)) or 20)
                if not 0 <= int(stripe) < -(-w // sw):
                    raise ValidationError(f"image {image_id}: stripe {stripe} is outside the "
                                          f"{w}-px image with {sw}-px stripes")
                self.table.insert({"image_id": image_id, "stripe": int(stripe),
                                   "stripe_width": sw, "row": val, "source": source,
                                   "version": 1, "author": author, "updated": _now()})
                return 1
            self._core.execute("UPDATE stixels SET row = ?, author = ?, updated = ?, "
                               "version = version + 1 WHERE image_id = ? AND stripe = ? AND source = ?",
                               (val, author, _now(), image_id, stripe, source))
            return int(have) + 1

    def of_image(self, image_id: int, source: str = "human") -> list[int | None] | None:
        """Obstacle row per stripe (None = free), or None when the image has no stixels from
        this source. Missing stripes in the middle read as None."""
        rows = self.stripes(image_id, source)
        if not rows:
            return None
        out: list[int | None] = [None] * (rows[-1]["stripe"] + 1)
        for r in rows:
            out[r["stripe"]] = r["row"]
        return out

    def stripes(self, image_id: int, source: str = "human") -> list[dict]:
        """Per-stripe rows with versions (for editors that do optimistic updates)."""
        return self._core.rows(
            "SELECT stripe, stripe_width, row, source, version, author, updated FROM stixels "
            "WHERE image_id = ? AND source = ? ORDER BY stripe", (image_id, source))

    def image_ids(self, source: str = "human", split: str | None = None) -> list[int]:
        """Images that have stixels from `source` (training sets for the stixel model)."""
        sql = ("SELECT DISTINCT s.image_id FROM stixels s JOIN images i ON i.id = s.image_id "
               "WHERE s.source = ?")
        params: list[Any] = [source]
        if split is not None:
            sql += " AND i.split = ?"
            params.append(_check_choice(split, SPLITS, "split"))
        return [int(i) for i in self._core.column(sql + " ORDER BY s.image_id", params)]
