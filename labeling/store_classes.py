"""The `classes` table (the label vocabulary): `store.classes`.

A class has a unique name, a '#rrggbb' colour (picked from a palette when not given) and an
optional hotkey; detector label k (1-based) is all()[k - 1]. Renames and merges bump the
version of every box they touch, so editors holding those boxes notice. Boxes, images and
detections resolve class names through this object.
"""

from __future__ import annotations

import numpy as np

from labeling import media
from labeling.errors import ValidationError
from labeling.store_core import TableBase
from labeling.validate import _check_class_name, _check_colour, _now

_PALETTE = (
    "#4363d8", "#bfef45", "#469990", "#dcbeff", "#9a6324", "#fffac8", "#800000", "#aaffc3",
    "#808000", "#ffd8b1", "#000075", "#fabed4", "#808080",
)


def _hash_colour(name: str) -> str:
    h = int(media.sha256(name.encode())[:6], 16)
    return f"#{h:06x}"


class Classes(TableBase):
    """Methods on the `classes` table."""

    name = "classes"

    def all(self) -> list[dict]:
        """All classes in id order; detector label k (1-based) is all()[k - 1]."""
        return self._core.rows("SELECT id, name, colour, hotkey FROM classes ORDER BY id")

    def names(self) -> list[str]:
        return [c["name"] for c in self.all()]

    def id_of(self, name: str) -> int:
        """The id of the class called `name` (ValidationError naming the known ones)."""
        cid = self._core.scalar("SELECT id FROM classes WHERE name = ?", (name,))
        if cid is None:
            raise ValidationError(
                f"unknown class {name!r}: known classes are {', '.join(self.names())}"
            )
        return int(cid)

    def resolve(self, cls: str | int) -> int:
        """A class id from a name, or from an id (checked to exist)."""
        if isinstance(cls, (int, np.integer)) and not isinstance(cls, bool):
            if self._core.scalar("SELECT 1 FROM classes WHERE id = ?", (int(cls),)) is None:
                raise ValidationError(f"unknown class id {cls}")
            return int(cls)
        return self.id_of(str(cls))

    def add(self, name: str, colour: str | None = None, hotkey: str | None = None) -> int:
        name = _check_class_name(name)
        with self._core.atomic():
            if self._core.scalar("SELECT 1 FROM classes WHERE name = ?", (name,)):
                raise ValidationError(f"class {name!r} already exists")
            if colour is None:
                used = {r["colour"].lower() for r in self.all()}
                colour = next((c for c in _PALETTE if c not in used), None) or _hash_colour(name)
            _check_colour(colour)
            self.table.insert({"name": name, "colour": colour,
                               "hotkey": None if hotkey is None else str(hotkey)})
            return int(self.table.last_rowid or 0)

    def update(self, name: str, *, colour: str | None = None,
               hotkey: str | None = None) -> None:
        cid = self.id_of(name)
        changes: dict[str, str] = {}
        if colour is not None:
            _check_colour(colour)
            changes["colour"] = colour
        if hotkey is not None:
            changes["hotkey"] = str(hotkey)
        with self._core.atomic():
            self.table.update(cid, changes)

    def rename(self, old: str, new: str) -> int:
        """Rename a class; every box keeps its class (and gets a version bump, so open
        editors notice). Returns the number of boxes touched. Use merge() to fold one class
        into an existing one."""
        new = _check_class_name(new)
        with self._core.atomic():
            cid = self.id_of(old)
            if old == new:
                return 0
            if self._core.scalar("SELECT 1 FROM classes WHERE name = ?", (new,)):
                raise ValidationError(
                    f"cannot rename {old!r} to {new!r}: {new!r} exists (merge the classes instead)"
                )
            self.table.update(cid, {"name": new})
            return self._core.execute(
                "UPDATE boxes SET version = version + 1, updated = ? WHERE class_id = ?",
                (_now(), cid),
            ).rowcount

    def merge(self, source: str, target: str) -> int:
        """Move every box (and detection) of `source` to `target`, then drop `source`.
        One transaction; returns the number of boxes moved."""
        with self._core.atomic():
            sid, tid = self.id_of(source), self.id_of(target)
            if sid == tid:
                raise ValidationError(f"cannot merge class {source!r} into itself")
            n = self._core.execute(
                "UPDATE boxes SET class_id = ?, version = version + 1, updated = ? "
                "WHERE class_id = ?", (tid, _now(), sid),
            ).rowcount
            self._core.execute("UPDATE detections SET class_id = ? WHERE class_id = ?",
                               (tid, sid))
            self.table.delete(sid)
            return n

    def delete(self, name: str) -> None:
        """Remove a class no box uses (merge it first otherwise)."""
        with self._core.atomic():
            cid = self.id_of(name)
            n = self._core.scalar("SELECT COUNT(*) FROM boxes WHERE class_id = ?", (cid,))
            if n:
                raise ValidationError(f"class {name!r} still has {n} boxes: merge it instead")
            self._core.execute("UPDATE detections SET class_id = NULL WHERE class_id = ?",
                               (cid,))
            self.table.delete(cid)
