"""Classes (the label vocabulary) in the store. Composed into `Store` (labeling/store.py).

A class has a unique name, a '#rrggbb' colour (picked from a palette when not given) and an
optional hotkey; detector label k (1-based) is classes()[k - 1]. Renames and merges bump the
version of every box they touch, so editors holding those boxes notice.
"""

from __future__ import annotations

from labeling import media
from labeling.errors import ValidationError
from labeling.store_part import StorePart
from labeling.validate import _check_class_name, _check_colour, _now

_PALETTE = (
    "#4363d8", "#bfef45", "#469990", "#dcbeff", "#9a6324", "#fffac8", "#800000", "#aaffc3",
    "#808000", "#ffd8b1", "#000075", "#fabed4", "#808080",
)


def _hash_colour(name: str) -> str:
    h = int(media.sha256(name.encode())[:6], 16)
    return f"#{h:06x}"


class ClassesMixin(StorePart):
    """Methods on the `classes` table."""

    def classes(self) -> list[dict]:
        """All classes in id order; detector label k (1-based) is classes()[k - 1]."""
        return self._rows("SELECT id, name, colour, hotkey FROM classes ORDER BY id")

    def class_names(self) -> list[str]:
        return [c["name"] for c in self.classes()]

    def class_id(self, name: str) -> int:
        cid = self._scalar("SELECT id FROM classes WHERE name = ?", (name,))
        if cid is None:
            raise ValidationError(
                f"unknown class {name!r}: known classes are {', '.join(self.class_names())}"
            )
        return int(cid)

    def add_class(self, name: str, colour: str | None = None, hotkey: str | None = None) -> int:
        name = _check_class_name(name)
        with self.atomic():
            if self._scalar("SELECT 1 FROM classes WHERE name = ?", (name,)):
                raise ValidationError(f"class {name!r} already exists")
            if colour is None:
                used = {r["colour"].lower() for r in self.classes()}
                colour = next((c for c in _PALETTE if c not in used), None) or _hash_colour(name)
            _check_colour(colour)
            return int(self._exec(
                "INSERT INTO classes (name, colour, hotkey) VALUES (?, ?, ?)",
                (name, colour, None if hotkey is None else str(hotkey)),
            ).lastrowid)

    def update_class(self, name: str, *, colour: str | None = None,
                     hotkey: str | None = None) -> None:
        cid = self.class_id(name)
        with self.atomic():
            if colour is not None:
                _check_colour(colour)
                self._exec("UPDATE classes SET colour = ? WHERE id = ?", (colour, cid))
            if hotkey is not None:
                self._exec("UPDATE classes SET hotkey = ? WHERE id = ?", (str(hotkey), cid))

    def rename_class(self, old: str, new: str) -> int:
        """Rename a class; every box keeps its class (and gets a version bump, so open
        editors notice). Returns the number of boxes touched. Use merge_classes to fold
        one class into an existing one."""
        new = _check_class_name(new)
        with self.atomic():
            cid = self.class_id(old)
            if old == new:
                return 0
            if self._scalar("SELECT 1 FROM classes WHERE name = ?", (new,)):
                raise ValidationError(
                    f"cannot rename {old!r} to {new!r}: {new!r} exists (merge the classes instead)"
                )
            self._exec("UPDATE classes SET name = ? WHERE id = ?", (new, cid))
            return self._exec(
                "UPDATE boxes SET version = version + 1, updated = ? WHERE class_id = ?",
                (_now(), cid),
            ).rowcount

    def merge_classes(self, source: str, target: str) -> int:
        """Move every box (and detection) of `source` to `target`, then drop `source`.
        One transaction; returns the number of boxes moved."""
        with self.atomic():
            sid, tid = self.class_id(source), self.class_id(target)
            if sid == tid:
                raise ValidationError(f"cannot merge class {source!r} into itself")
            n = self._exec(
                "UPDATE boxes SET class_id = ?, version = version + 1, updated = ? "
                "WHERE class_id = ?", (tid, _now(), sid),
            ).rowcount
            self._exec("UPDATE detections SET class_id = ? WHERE class_id = ?", (tid, sid))
            self._exec("DELETE FROM classes WHERE id = ?", (sid,))
            return n

    def delete_class(self, name: str) -> None:
        """Remove a class no box uses (merge it first otherwise)."""
        with self.atomic():
            cid = self.class_id(name)
            n = self._scalar("SELECT COUNT(*) FROM boxes WHERE class_id = ?", (cid,))
            if n:
                raise ValidationError(f"class {name!r} still has {n} boxes: merge it instead")
            self._exec("UPDATE detections SET class_id = NULL WHERE class_id = ?", (cid,))
            self._exec("DELETE FROM classes WHERE id = ?", (cid,))
